# Result (or progress) of one verification run of a controller against a disturbance set.
#
# Units: g is the specification's robustness, in the units of the problem's spec (e.g. metres for a
# lane offset); eps, margin and robustness are in those units too. States and inputs are in the
# problem's own units (after its transform, if it declares one); times in seconds.

# verdict values. 0 is UNKNOWN so that a default-constructed (zeroed) message is never a proof.
uint8 UNKNOWN=0       # no verdict: a zeroed or default-constructed message; never a proof
uint8 VERIFIED=1      # proof: no relaxed falsifier and the RC inequality holds (Theorems 1-3)
uint8 FALSIFIED=2     # a genuine unsafe trajectory, confirmed by reference re-simulation (see witness)
uint8 INCONCLUSIVE=3  # only relaxed falsifiers (0 <= g < eps), or the RC inequality does not hold
uint8 OVER_BUDGET=4   # the dispersions eps demands exceed the work budget (detail gives the smallest eps it allows)
uint8 RUNNING=5       # run in progress; numbers are partial
uint8 ERROR=6         # bad input or a failed run; detail names the problem

std_msgs/Header header                   # stamp = when this status was produced
uint8 verdict                            # one of the verdict constants above
string verdict_label                     # verdict as text, e.g. "VERIFIED"; authoritative when reading old logs
string problem                           # name of the verification problem
uint64 run_id                            # id of the run, increasing per node
uint64 params_seq                        # node-side sequence number of the ControllerParams used
builtin_interfaces/Time params_stamp     # header stamp of the ControllerParams used
uint64 bounds_seq                        # node-side sequence number of the DisturbanceBounds used
builtin_interfaces/Time bounds_stamp     # header stamp of the DisturbanceBounds used
string method                            # method of the run: uniform, adaptive or reach (auto: the one that decided)
string mode                              # deprecated alias kept for old readers: the uniform search (tree, grid), else the method
float64 eps                              # relaxation ε of the run, in units of g (g < eps is a relaxed falsifier)
float64 margin                           # part of eps spent on numerical integration and time sampling, units of g
float64 alpha_x                          # state dispersion used by the run, in the state metric's units (Theorem 3)
float64 alpha_u                          # input dispersion used by the run, in the inputs' units (Theorem 3)
float64 rc_lambda                        # λ of the RC inequality (dimensionless growth factor of state errors)
float64 rc_gamma                         # γ of the RC inequality (state-metric units per input unit)
float64 rc_sigma                         # σ = eps / L_b, in the state metric's units (L_b: Lipschitz constant of g)
float64 rc_lhs                           # λ·alpha_x + γ·alpha_u + margin/L_b, state metric's units; verified needs rc_lhs < rc_sigma
float64 l_x                              # growth bound in the state, 1/s: L_x (uniform, bound norm), μ̄ (lognorm), largest local μ2 (adaptive); see lipschitz_source
float64 l_u                              # L_u: Lipschitz constant of the dynamics in the input, state units/s per input unit
string lipschitz_source                  # which bound l_x holds and how l_x and l_u were obtained (engine-defined label)
float64 robustness                       # least g over the explored chains, units of g (the witness's g when falsified)
uint64 nodes                             # number of search nodes explored
uint64 segments                          # number of simulated trajectory segments
uint64 cells                             # occupied grid cells (uniform search grid), 0 for the tree
float64 compute_time                     # wall-clock time of the run, seconds
string detail                            # human-readable detail or error message
string[] param_names                     # controller parameter names used for the run
float64[] param_values                   # controller parameter values used, same order
string[] input_names                     # disturbance input names
float64[] input_lower                    # lower bounds of the inputs, same order, inputs' units
float64[] input_upper                    # upper bounds of the inputs, same order, inputs' units
bool has_witness                         # true if witness holds a trajectory; false: ignore witness
WitnessTrajectory witness                # least-robust (or unsafe) trajectory; valid only if has_witness
