# One sampled trajectory that witnesses the verdict (usually the least robust one found).
# With T samples, n states and m inputs the arrays are flattened row-major.

string[] state_names  # names of the n state variables (columns of states)
string[] input_names  # names of the m disturbance inputs (columns of inputs)
float64[] times       # T sample times, seconds from the start of the trajectory
float64[] states      # T*n state values, row-major: states[k*n + i] = x_i(times[k])
float64[] inputs      # T*m inputs, row-major: the disturbance applied on the segment containing sample k
float64 g             # robustness of this trajectory, in the units of the spec; g < 0 means unsafe
bool genuine          # true if re-simulated with a reference integrator and g < 0 confirmed
