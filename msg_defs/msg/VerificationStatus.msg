# Result (or progress) of one verification run of a controller against a disturbance set.

# verdict values
uint8 VERIFIED=0      # every trajectory is safe (resolution-complete bound holds)
uint8 FALSIFIED=1     # an unsafe trajectory was found (see witness)
uint8 INCONCLUSIVE=2  # neither verified nor falsified at the requested resolution
uint8 OVER_BUDGET=3   # stopped because the node/time budget ran out
uint8 RUNNING=4       # run in progress; numbers are partial
uint8 ERROR=5         # the run failed; see detail

std_msgs/Header header                   # stamp = when this status was produced
uint8 verdict                            # one of the verdict constants above
string verdict_label                     # verdict as text, e.g. "VERIFIED"
string problem                           # name of the verification problem
uint64 run_id                            # id of the run, increasing per node
uint64 params_seq                        # node-side sequence number of the ControllerParams used
builtin_interfaces/Time params_stamp     # header stamp of the ControllerParams used
uint64 bounds_seq                        # node-side sequence number of the DisturbanceBounds used
builtin_interfaces/Time bounds_stamp     # header stamp of the DisturbanceBounds used
string mode                              # verification mode used (engine-defined name)
float64 eps                              # resolution the run was asked for
float64 margin                           # robustness margin used by the verdict
float64 alpha_x                          # sampling dispersion reached in the state space
float64 alpha_u                          # sampling dispersion reached in the input space
float64 rc_lambda                        # resolution-completeness constant lambda
float64 rc_gamma                         # resolution-completeness constant gamma
float64 rc_sigma                         # resolution-completeness constant sigma
float64 rc_lhs                           # left-hand side of the resolution-completeness condition
float64 l_x                              # Lipschitz constant of the dynamics in the state
float64 l_u                              # Lipschitz constant of the dynamics in the input
string lipschitz_source                  # how l_x and l_u were obtained (engine-defined label)
float64 robustness                       # smallest robustness found over all samples
uint64 nodes                             # number of search nodes explored
uint64 segments                          # number of simulated trajectory segments
uint64 cells                             # number of cells (boxes of the cover) processed
float64 compute_time                     # wall-clock time of the run, seconds
string detail                            # human-readable detail or error message
string[] param_names                     # controller parameter names used for the run
float64[] param_values                   # controller parameter values used, same order
string[] input_names                     # disturbance input names
float64[] input_lower                    # lower bounds of the inputs, same order
float64[] input_upper                    # upper bounds of the inputs, same order
bool has_witness                         # true if witness holds a trajectory
WitnessTrajectory witness                # least-robust (or unsafe) trajectory; valid if has_witness
