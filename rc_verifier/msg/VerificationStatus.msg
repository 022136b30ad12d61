# Result (or progress) of one verification run of a controller against a disturbance set.

# verdict values
uint8 VERIFIED=0      # proof: no relaxed falsifier and the RC inequality holds (Theorems 1-3)
uint8 FALSIFIED=1     # a genuine unsafe trajectory, confirmed by reference re-simulation (see witness)
uint8 INCONCLUSIVE=2  # only relaxed falsifiers (0 <= g < eps), or the RC inequality does not hold
uint8 OVER_BUDGET=3   # the dispersions eps demands exceed the work budget (detail gives the smallest eps it allows)
uint8 RUNNING=4       # run in progress; numbers are partial
uint8 ERROR=5         # bad input or a failed run; detail names the problem

std_msgs/Header header                   # stamp = when this status was produced
uint8 verdict                            # one of the verdict constants above
string verdict_label                     # verdict as text, e.g. "VERIFIED"
string problem                           # name of the verification problem
uint64 run_id                            # id of the run, increasing per node
uint64 params_seq                        # node-side sequence number of the ControllerParams used
builtin_interfaces/Time params_stamp     # header stamp of the ControllerParams used
uint64 bounds_seq                        # node-side sequence number of the DisturbanceBounds used
builtin_interfaces/Time bounds_stamp     # header stamp of the DisturbanceBounds used
string mode                              # search mode: tree or grid
float64 eps                              # relaxation epsilon of the run (g < eps is a relaxed falsifier)
float64 margin                           # part of eps spent on numerical integration and time sampling
float64 alpha_x                          # state dispersion (Theorem 3 units) used by the run
float64 alpha_u                          # input dispersion (Theorem 3 units) used by the run
float64 rc_lambda                        # lambda of the RC inequality
float64 rc_gamma                         # gamma of the RC inequality
float64 rc_sigma                         # sigma = eps / L_b
float64 rc_lhs                           # lambda*alpha_x + gamma*alpha_u + margin/L_b; verified needs rc_lhs < rc_sigma
float64 l_x                              # Lipschitz constant of the dynamics in the state
float64 l_u                              # Lipschitz constant of the dynamics in the input
string lipschitz_source                  # how l_x and l_u were obtained (engine-defined label)
float64 robustness                       # least g over the explored chains (the witness's g when falsified)
uint64 nodes                             # number of search nodes explored
uint64 segments                          # number of simulated trajectory segments
uint64 cells                             # occupied grid cells (grid mode), 0 for the tree
float64 compute_time                     # wall-clock time of the run, seconds
string detail                            # human-readable detail or error message
string[] param_names                     # controller parameter names used for the run
float64[] param_values                   # controller parameter values used, same order
string[] input_names                     # disturbance input names
float64[] input_lower                    # lower bounds of the inputs, same order
float64[] input_upper                    # upper bounds of the inputs, same order
bool has_witness                         # true if witness holds a trajectory
WitnessTrajectory witness                # least-robust (or unsafe) trajectory; valid if has_witness
