# Box bounds on the disturbance inputs: lower[i] <= u_i(t) <= upper[i] for all t.

std_msgs/Header header  # stamp = when the bounds were set; frame_id unused
string[] names          # input (disturbance) names; same length as lower and upper
float64[] lower         # lower bound of each input, lower[i] <= upper[i]
float64[] upper         # upper bound of each input
