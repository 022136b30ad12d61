# Controller parameters under verification, as parallel name/value arrays.

std_msgs/Header header  # stamp = when the parameters were set; frame_id unused
string[] names          # parameter names, e.g. "k_p"; same length as values
float64[] values        # parameter values, values[i] belongs to names[i]
