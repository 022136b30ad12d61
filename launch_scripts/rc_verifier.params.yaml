# Parameters of the rc_verifier node (installed to share/rc_verifier/config/).
# Run: .venv/lib/rc_verifier/node --ros-args --params-file launch_scripts/rc_verifier.params.yaml
# or, after colcon: install/rc_verifier/lib/rc_verifier/node --ros-args -r __ns:=/ns --params-file ...
# The key /** matches the node under any name and namespace (a key `rc_verifier:` would match only
# the node /rc_verifier, so a namespace or a renamed node would silently get the defaults).
/**:
  ros__parameters:
    problem: lane-keeping          # a registered problem (rc-verifier problems)
    problem_file: ""               # or a YAML problem file of your own system, read at start-up ("" = use problem)
    eps: 0.2                       # resolution ε (> 0); the problem's default is 0.2
    method: ""                     # "" = auto (the default: it decides; uniform if search is set), or auto / uniform / adaptive / reach (docs/verdicts.md)
    search: ""                     # uniform only (also inside auto): "" = the problem's default (tree), or tree / grid
    mode: ""                       # deprecated alias of method/search (tree/grid = uniform + that search); leave ""
    budget: 2.0e+7                 # work budget in simulated segments
    # Defaults a ControllerParams / DisturbanceBounds message overrides (names it omits keep these).
    controller:
      names: [kp, kd]
      values: [1.0, 1.2]
    disturbance:
      names: [w]                   # crosswind, lateral acceleration in m/s^2 (declared box [-3, 3])
      lower: [-0.3]
      upper: [0.3]
    params_topic: "~/controller_params"    # topic names are read-only
    bounds_topic: "~/disturbance_bounds"
    status_topic: "~/status"
    frame_id: map                  # frame of ~/witness_path
    log_dir: ""                    # MCAP run log directory; "" = no log
    run_on_start: true             # verify the defaults above at start-up
    region_file: ""                # region map JSON (rc-verifier region --out): inputs in its verified boxes answered at once ("" = none)
    cancel_grace: 2.0              # s a stale run may take to stop before the worker is restarted
    run_timeout: 60.0              # s a run may take before the watchdog restarts the worker (0 = off)
    controller_node: ""            # follow this node's gains through its parameters, e.g. /lane_controller ("" = off)
    # controller_map: ["kp:=gains.p", "kd:=gains.d"]   # problem parameter := controller parameter (default: same names)
    autostart: true                # configure and activate at start-up; false: drive the lifecycle (ros2 lifecycle set)
