"""The node's parameters: declarations with their descriptors, and their validation into a RunConfig.

Why apart from the node: what a parameter means, its default and what makes it invalid are read by
users (``ros2 param describe``) and by the docs; the node only wires the callbacks. Validation itself
is ``runconfig.config_from_parameters`` (ROS-free, shared with the tests and the fuzzers).

``method`` (auto | uniform | adaptive | reach; '' = uniform when ``search`` is set, else the problem's own
method if it names one, else auto) and ``search`` (tree | grid, uniform only) are the vocabulary; ``mode``
is the deprecated alias (tree/grid -> uniform + that search, adaptive/reach/auto -> that method),
accepted with one warning line.
"""

from __future__ import annotations

import warnings
from collections.abc import Callable, Mapping
from typing import Any

from rcl_interfaces.msg import FloatingPointRange, ParameterDescriptor
from rclpy.exceptions import ParameterUninitializedException
from rclpy.node import Node
from rclpy.parameter import Parameter

from rc_verifier.core import problem_file
from rc_verifier.core.errors import RCVerifierError
from rc_verifier.core.problem import Problem
from rc_verifier.core.registry import problem_names
from rc_verifier.core.spec_bounds import default_eps
from rc_verifier.runconfig import (
    DEFAULT_BUDGET,
    METHOD_CHOICES,
    MODE_CHOICES,
    SEARCH_CHOICES,
    ConfigError,
    RunConfig,
    check_mode,
    config_from_parameters,
)

__all__ = [
    "DEFAULT_MODE",
    "DEFAULT_RUN_TIMEOUT_S",
    "MODE_CHOICES",
    "RUN_PARAMS",
    "ConfigError",
    "Settings",
    "check_mode",
    "declare_parameters",
    "load_problem_file",
    "mode_warning",
    "problem_defaults",
    "settings_from",
]

#: parameters whose change starts a new run
RUN_PARAMS = (
    "problem",
    "eps",
    "method",
    "search",
    "mode",
    "budget",
    "controller.names",
    "controller.values",
    "disturbance.names",
    "disturbance.lower",
    "disturbance.upper",
)
#: the ``mode`` parameter's default: '' = not used (method and search decide)
DEFAULT_MODE = ""
#: default of the ``run_timeout`` watchdog (s): far above any run the default budget allows here, so it only catches a hung worker
DEFAULT_RUN_TIMEOUT_S = 60.0


def descriptor(
    text: str, *, read_only: bool = False, lo: float | None = None, hi: float | None = None, constraints: str = ""
) -> ParameterDescriptor:
    d = ParameterDescriptor(description=text, read_only=read_only, additional_constraints=constraints)
    if lo is not None and hi is not None:
        d.floating_point_range = [FloatingPointRange(from_value=lo, to_value=hi, step=0.0)]
    return d


def load_problem_file(path: str) -> Problem:
    """The ``problem_file`` parameter's problem: YAML only, parsed by the problem-file whitelist (it cannot run code)."""
    if path.endswith(".py"):
        raise ConfigError(f"parameter problem_file: {path!r} is a Python file; the node reads YAML problem files only")
    try:
        return problem_file.load_problem_file(path)
    except RCVerifierError as exc:
        raise ConfigError(f"parameter problem_file: {exc}") from None


def settings_from(values: Mapping[str, Any], lookup: Callable[[str], Problem] | None = None) -> RunConfig:
    """The run parameters (name -> value) as a RunConfig; ConfigError names the bad parameter (``config_from_parameters``)."""
    return config_from_parameters(values, lookup)


def Settings(*args: Any, **kwargs: Any) -> RunConfig:  # the old class name, kept callable
    """Deprecated: the old run settings (problem, eps, mode, budget, params, bounds); see RunConfig.from_mode."""
    warnings.warn("rc_verifier.ros.node.Settings is deprecated; use rc_verifier.runconfig.RunConfig", DeprecationWarning, stacklevel=2)
    return RunConfig.from_mode(*args, **kwargs)


def mode_warning(values: Mapping[str, Any]) -> str:
    """The one warning line for a set ``mode`` parameter ('' when it is not set)."""
    mode = values.get("mode") or ""
    if not mode:
        return ""
    return f"parameter mode is deprecated: mode {mode!r} is read as {_meaning(mode)}; set method (and search) instead"


def _meaning(mode: str) -> str:
    return f"method 'uniform' with search {mode!r}" if mode in SEARCH_CHOICES else f"method {mode!r}"


def param_value(node: Node, name: str) -> Any:
    """A parameter's value; an unset (array) parameter reads as []."""
    try:
        value = node.get_parameter(name).value
    except ParameterUninitializedException:
        return []
    return [] if value is None else value


def problem_defaults(problem: Problem) -> dict[str, Parameter]:
    """The parameters a switch to ``problem`` resets (when the same change does not set them): eps and the defaults."""
    return {
        "eps": Parameter("eps", Parameter.Type.DOUBLE, default_eps(problem)[0]),
        "controller.names": Parameter("controller.names", Parameter.Type.STRING_ARRAY, list(problem.params)),
        "controller.values": Parameter("controller.values", Parameter.Type.DOUBLE_ARRAY, [float(v) for v in problem.params.values()]),
        "disturbance.names": Parameter("disturbance.names", Parameter.Type.STRING_ARRAY, list(problem.input_names)),
        "disturbance.lower": Parameter("disturbance.lower", Parameter.Type.DOUBLE_ARRAY, [float(v) for v in problem.input_box.lower]),
        "disturbance.upper": Parameter("disturbance.upper", Parameter.Type.DOUBLE_ARRAY, [float(v) for v in problem.input_box.upper]),
    }


def declare_parameters(node: Node, lookup: Callable[[str], Problem], file_problem: Callable[[Problem | None], None]) -> None:
    """Declare every parameter of the node with its descriptor; ConfigError for a bad problem_file or problem.

    ``file_problem`` receives the problem_file's problem (or None) before ``problem`` is declared, so that
    ``lookup`` finds it; ``lookup`` then gives the default problem whose values are the other defaults.
    """
    path = node.declare_parameter(
        "problem_file",
        "",
        descriptor(
            "YAML problem file read at start-up (parsed by the problem-file whitelist: it cannot run code); "
            "its problem is the default of 'problem'. '' = none",
            read_only=True,
        ),
    ).value
    loaded = load_problem_file(path) if path else None
    file_problem(loaded)
    names = ", ".join(problem_names())
    problem = node.declare_parameter(
        "problem",
        loaded.name if loaded is not None else "lane-keeping",
        descriptor("verification problem: a registered one, or the problem_file's", constraints=f"registered: {names}"),
    ).value
    try:
        base = lookup(problem)
    except RCVerifierError as exc:
        raise ConfigError(f"parameter problem: {exc}") from None
    node.declare_parameter(
        "eps",
        default_eps(base)[0],
        descriptor("resolution ε of the ε-relaxed problem (> 0); defaults to the problem's, else 10 % of its spec's scale", lo=0.0, hi=1.0e6),
    )
    node.declare_parameter(
        "method",
        "",
        descriptor(
            "verification method (docs/verdicts.md): auto (cheap uniform search, falsification probe, reach, adaptive "
            "until one decides; 30 s a run), uniform, adaptive or reach; '' = uniform if search is set, else the "
            "problem's own method if it names one, else auto (a problem's tree/grid is only the uniform search's default)",
            constraints=f"'' or one of {', '.join(METHOD_CHOICES)}",
        ),
    )
    node.declare_parameter(
        "search",
        "",
        descriptor(
            "search of the uniform method (also inside auto): tree or grid; set with method '', it selects uniform; "
            "'' = the problem's default", constraints=f"'' or one of {', '.join(SEARCH_CHOICES)}"
        ),
    )
    node.declare_parameter(
        "mode",
        DEFAULT_MODE,
        descriptor(
            "deprecated alias of method/search: tree/grid = method uniform with that search, adaptive/reach/auto = that method; "
            "'' = not used",
            constraints=f"'' or one of {', '.join(MODE_CHOICES)}",
        ),
    )
    node.declare_parameter(
        "budget",
        float(DEFAULT_BUDGET),
        descriptor("work budget in simulated segments; a run needing more ends OVER_BUDGET", lo=1.0, hi=1.0e13),
    )
    arrays = [
        (
            "controller.names",
            list(base.params),
            Parameter.Type.STRING_ARRAY,
            "default controller parameter names (a subset of the problem's); a ControllerParams message overrides them",
        ),
        ("controller.values", [float(v) for v in base.params.values()], Parameter.Type.DOUBLE_ARRAY, "values of controller.names, same order"),
        (
            "disturbance.names",
            list(base.input_names),
            Parameter.Type.STRING_ARRAY,
            "disturbance inputs with default bounds; a DisturbanceBounds message overrides them",
        ),
        (
            "disturbance.lower",
            [float(v) for v in base.input_box.lower],
            Parameter.Type.DOUBLE_ARRAY,
            "default lower bounds of disturbance.names (inside the problem's declared box)",
        ),
        ("disturbance.upper", [float(v) for v in base.input_box.upper], Parameter.Type.DOUBLE_ARRAY, "default upper bounds of disturbance.names"),
    ]
    for name, value, kind, text in arrays:
        # an empty list would be declared as a byte array: declare the type, unset means empty
        node.declare_parameter(name, value if value else kind, descriptor(text))
    for name, default, text in (
        ("params_topic", "~/controller_params", "ControllerParams input topic"),
        ("bounds_topic", "~/disturbance_bounds", "DisturbanceBounds input topic"),
        ("status_topic", "~/status", "VerificationStatus output topic (latched)"),
        ("log_dir", "", "directory for the MCAP run log (one file per node run); '' = no log"),
        ("frame_id", "map", "frame_id of the witness Path"),
    ):
        node.declare_parameter(name, default, descriptor(text, read_only=True))
    node.declare_parameter(
        "run_on_start", True, descriptor("verify the configured defaults at start-up (at each activation)", read_only=True)
    )
    node.declare_parameter(
        "region_file",
        "",
        descriptor(
            "region map JSON ('rc-verifier region --out', docs/region.md) read at configure: an input inside one of its "
            "verified boxes (same problem, eps, bounds inside the map's) is answered VERIFIED at once, citing the box, and "
            "then confirmed by the usual fresh run; '' = none",
            read_only=True,
        ),
    )
    node.declare_parameter(
        "autostart",
        True,
        descriptor(
            "lifecycle: configure and activate in the constructor, so that a plain `ros2 run` comes up active; "
            "false: the node starts unconfigured and waits for a lifecycle manager",
            read_only=True,
        ),
    )
    node.declare_parameter(
        "controller_node",
        "",
        descriptor(
            "controller node to follow (e.g. /lane_controller): its parameters are read at start-up, then followed on "
            "/parameter_events; each change is an input like a ControllerParams message. '' = none",
            read_only=True,
        ),
    )
    node.declare_parameter(
        "controller_map",
        Parameter.Type.STRING_ARRAY,
        descriptor(
            "names of the problem's parameters on the controller node: 'problem_param:=controller_param' entries; "
            "unlisted parameters keep their names",
            read_only=True,
        ),
    )
    node.declare_parameter(
        "cancel_grace",
        2.0,
        descriptor("seconds a stale run may take to notice its cancellation before the worker is restarted", lo=0.1, hi=3600.0),
    )
    node.declare_parameter(
        "run_timeout",
        DEFAULT_RUN_TIMEOUT_S,
        descriptor(
            "watchdog: seconds the current run may take before the worker is killed and restarted and the run "
            "answered ERROR (0 = no limit)",
            lo=0.0,
            hi=1.0e6,
        ),
    )
