"""The rc_verifier node: re-verifies the controller whenever its parameters or the disturbance bounds change.

Inputs: ``~/controller_params`` (ControllerParams) and ``~/disturbance_bounds`` (DisturbanceBounds),
each message a complete statement relative to the configured defaults (names it does not list take
the ``controller.*`` / ``disturbance.*`` parameter values, then the problem's). Every valid message,
and every change of ``problem``/``eps``/``mode``/``budget``/defaults, starts a new run; the newest
input wins: an older run still going is cancelled and its result is never published as current.

Outputs (latched: RELIABLE + TRANSIENT_LOCAL, depth 1): ``~/status`` (VerificationStatus: RUNNING when
a run starts, then its verdict with every number and the witness), ``~/witness_path`` (nav_msgs/Path
of the witness in the problem's plot plane; empty when there is none), ``~/config`` (std_msgs/String,
JSON of the run configuration, see :func:`config_json`; at start-up and on every parameter change,
so that a recorded bag can be replayed offline), and ``/diagnostics``. A bad
message yields an ERROR status naming the field and changes nothing else. Runs go to a worker
process (``worker.py``) so the executor stays responsive; ``~/verify`` (Verify action) runs one-off
goals there too, queued behind the topic run in progress. One MCAP file per node run goes to
``log_dir`` (``mcap_log.py``).

Following the user's controller (``follow.py``): with ``controller_node`` (e.g. ``/lane_controller``) the
node reads that node's parameters (names mapped by ``controller_map``, identity by default) when it
appears, then follows ``/parameter_events``; each change is an input like a ControllerParams message
(logged as one on the params topic, so that replay reproduces it). A missing, lost or restarting
controller is a diagnostics state, never a crash.

Lifecycle: a managed node (``rclpy.lifecycle``): configure loads the problem and starts the worker and
the outputs, activate subscribes and verifies, deactivate pauses (the run in flight is answered UNKNOWN),
cleanup stops the worker. ``autostart`` (default true) configures and activates in the constructor.

Parameters (see the descriptors below): problem, problem_file (a YAML problem read at start-up), eps,
mode, budget, controller.names/values, disturbance.names/lower/upper, controller_node, controller_map,
log_dir, frame_id, run_on_start, autostart, cancel_grace, run_timeout, the topic names. Changing
``problem`` alone resets eps and the defaults to the new problem's (pre-set callback). The process
environment (ROS_DOMAIN_ID, ROS_AUTOMATIC_DISCOVERY_RANGE) is used as given: tests and demos set loopback.

Watchdog: a run still working after ``run_timeout`` seconds (default 60, 0 = off) gets the worker
killed and restarted and an ERROR status naming the timeout; the next input is answered normally.

Shutdown (:func:`main`): SIGINT/SIGTERM only set an Event (rclpy's own handlers are off); the main
thread then stops taking input, cancels the run, stops the worker, finalizes the log, waits for the
executor's callbacks, destroys the node and shuts the context down, and exits 0.
"""

from __future__ import annotations

import contextlib
import json
import math
import multiprocessing.util
import os
import signal
import socket
import sys
import threading
import time
from collections.abc import Callable, Sequence
from concurrent.futures import ThreadPoolExecutor
from dataclasses import dataclass, replace
from typing import Any, NoReturn

import rclpy
from diagnostic_msgs.msg import DiagnosticArray, DiagnosticStatus, KeyValue
from nav_msgs.msg import Path
from rc_verifier_msgs.action import Verify
from rc_verifier_msgs.msg import ControllerParams, DisturbanceBounds, VerificationStatus
from rcl_interfaces.msg import FloatingPointRange, ParameterDescriptor, SetParametersResult
from rclpy._rclpy_pybind11 import InvalidHandle
from rclpy.action import ActionServer, CancelResponse, GoalResponse
from rclpy.action.server import ServerGoalHandle
from rclpy.callback_groups import MutuallyExclusiveCallbackGroup, ReentrantCallbackGroup
from rclpy.context import Context
from rclpy.exceptions import ParameterException, ParameterUninitializedException
from rclpy.executors import Executor, ExternalShutdownException, SingleThreadedExecutor
from rclpy.lifecycle import LifecycleNode, LifecycleState, TransitionCallbackReturn
from rclpy.parameter import Parameter
from rclpy.qos import DurabilityPolicy, HistoryPolicy, QoSProfile, ReliabilityPolicy
from rclpy.signals import SignalHandlerOptions
from rclpy.task import Future
from rclpy.utilities import get_default_context
from std_msgs.msg import String

from rc_verifier import __version__
from rc_verifier.core import problem_file
from rc_verifier.core.errors import RCVerifierError
from rc_verifier.core.problem import MODES, Problem
from rc_verifier.core.registry import get_problem, problem_names
from rc_verifier.core.verify import DEFAULT_BUDGET
from rc_verifier.inputs import Inputs, effective

from . import convert
from .convert import InputFieldError
from .follow import ControllerFollower, FollowError, gain_value, parse_map
from .mcap_log import RunLog, qos_profile_yaml
from .worker import SLOT_GOAL, SLOT_TOPIC, Job, Reply, WorkerHandle

NODE_NAME = "rc_verifier"
#: latched outputs: a late subscriber gets the current verdict and witness
LATCHED = QoSProfile(
    history=HistoryPolicy.KEEP_LAST, depth=1, reliability=ReliabilityPolicy.RELIABLE, durability=DurabilityPolicy.TRANSIENT_LOCAL
)
#: inputs: volatile so that volatile and latched publishers both match, reliable so none is dropped
INPUTS = QoSProfile(
    history=HistoryPolicy.KEEP_LAST, depth=10, reliability=ReliabilityPolicy.RELIABLE, durability=DurabilityPolicy.VOLATILE
)
#: the worker's replies wake the node at once (guard condition); this timer only catches stale runs
CHECK_PERIOD_S = 0.1
#: default of the ``run_timeout`` watchdog (s): far above any run the default budget allows here, so it only catches a hung worker
DEFAULT_RUN_TIMEOUT_S = 60.0
#: how long the main loop's spin_once waits for work: also the latency with which main() notices SIGINT/SIGTERM
SPIN_PERIOD_S = 0.05
#: at shutdown the worker gets this long to quit by itself before it is killed (s)
WORKER_STOP_S = 0.15
#: after SIGINT/SIGTERM the ordered shutdown must be done by then, else the process exits at once (exit code 1)
SHUTDOWN_DEADLINE_S = 5.0
#: parameters whose change starts a new run
RUN_PARAMS = (
    "problem",
    "eps",
    "mode",
    "budget",
    "controller.names",
    "controller.values",
    "disturbance.names",
    "disturbance.lower",
    "disturbance.upper",
)
#: diagnostics level of each final status; RUNNING keeps the level of the last run's outcome (see diagnostics())
DIAG_LEVEL = {
    VerificationStatus.UNKNOWN: DiagnosticStatus.WARN,
    VerificationStatus.VERIFIED: DiagnosticStatus.OK,
    VerificationStatus.FALSIFIED: DiagnosticStatus.ERROR,
    VerificationStatus.INCONCLUSIVE: DiagnosticStatus.WARN,
    VerificationStatus.OVER_BUDGET: DiagnosticStatus.WARN,
    VerificationStatus.ERROR: DiagnosticStatus.ERROR,
}
#: diagnostics level while the first run is still going: not a proof yet, but not stale data either
NO_VERDICT_LEVEL = DiagnosticStatus.WARN


def qos_yaml(qos: QoSProfile) -> str:
    """A profile as the log's ``offered_qos_profiles`` (rosbag2's format): playback then re-latches ~/status."""
    return qos_profile_yaml(qos.history.name, qos.depth, qos.reliability.name, qos.durability.name)


class ConfigError(RCVerifierError):
    """A parameter value (at start-up or set at run time) is invalid; names the parameter."""


@dataclass(frozen=True)
class Settings:
    """The validated run configuration taken from the node's parameters."""

    problem: Problem
    eps: float
    mode: str  # '' = the problem's default
    budget: float
    params: dict[str, float]  # controller.* defaults (a subset of the problem's parameters)
    bounds: dict[str, tuple[float, float]]  # disturbance.* defaults


@dataclass
class Run:
    """A submitted run and the inputs it answers."""

    job: Job
    inputs: Inputs
    reason: str
    started: float | None = None  # monotonic time of the worker's 'started' reply
    stale_since: float | None = None
    goal: ServerGoalHandle | None = None
    done: Future | None = None  # a goal's execute coroutine awaits this (a Reply)

    @property
    def run_id(self) -> int:
        return self.job.run_id


def _descriptor(
    text: str, *, read_only: bool = False, lo: float | None = None, hi: float | None = None, constraints: str = ""
) -> ParameterDescriptor:
    d = ParameterDescriptor(description=text, read_only=read_only, additional_constraints=constraints)
    if lo is not None and hi is not None:
        d.floating_point_range = [FloatingPointRange(from_value=lo, to_value=hi, step=0.0)]
    return d


#: the values the ``mode`` parameter takes besides '' (the problem's default): the one place they are listed
MODE_CHOICES: tuple[str, ...] = (*MODES, "adaptive", "reach", "auto")
#: the ``mode`` parameter's default: '' = the problem's own default mode
DEFAULT_MODE = ""


def check_mode(mode: Any, what: str = "parameter mode") -> str:
    """A mode parameter (or goal field) value, checked; ConfigError names it. The one validation of the mode."""
    if mode not in ("", *MODE_CHOICES):
        raise ConfigError(f"{what}: must be '' (problem default) or one of {', '.join(MODE_CHOICES)}, got {mode!r}")
    return str(mode)


def load_problem_file(path: str) -> Problem:
    """The ``problem_file`` parameter's problem: YAML only, parsed by the problem-file whitelist (it cannot run code)."""
    if path.endswith(".py"):
        raise ConfigError(f"parameter problem_file: {path!r} is a Python file; the node reads YAML problem files only")
    try:
        return problem_file.load_problem_file(path)
    except RCVerifierError as exc:
        raise ConfigError(f"parameter problem_file: {exc}") from None


def _finite_positive(name: str, value: Any) -> float:
    try:
        number = float(value)
    except (TypeError, ValueError):
        raise ConfigError(f"parameter {name}: {value!r} is not a number") from None
    if not (math.isfinite(number) and number > 0):
        raise ConfigError(f"parameter {name}: must be a finite number > 0, got {value!r}")
    return number


def settings_from(values: dict[str, Any], lookup: Callable[[str], Problem] = get_problem) -> Settings:
    """Validate parameter values (name -> value) into Settings; ConfigError names the bad parameter.

    ``lookup`` finds a problem by name: the registry, or the node's problem file first (see VerifierNode._lookup).
    """
    name = values["problem"]
    try:
        problem = lookup(name)
    except RCVerifierError as exc:
        raise ConfigError(f"parameter problem: {exc}") from None
    eps = _finite_positive("eps", values["eps"])
    mode = check_mode(values["mode"])
    budget = _finite_positive("budget", values["budget"])
    names, vals = list(values["controller.names"]), list(values["controller.values"])
    params: dict[str, float] = {}
    bounds: dict[str, tuple[float, float]] = {}
    try:
        if names or vals:
            params = convert.params_from_msg(names, vals, list(problem.params), problem.name, what="controller")
        d_names, lower, upper = (list(values[f"disturbance.{k}"]) for k in ("names", "lower", "upper"))
        if d_names or lower or upper:
            declared = problem.declared_input_box
            assert declared is not None
            bounds = convert.bounds_from_msg(
                d_names,
                lower,
                upper,
                list(problem.input_names),
                list(zip(declared.lower, declared.upper)),
                problem.name,
                what="disturbance",
            )
    except InputFieldError as exc:
        raise ConfigError(f"parameter {exc}") from None
    return Settings(problem, eps, mode, budget, params, bounds)


#: version of the ~/config JSON
CONFIG_SCHEMA = 1


def config_json(settings: Settings, *, next_run_id: int, reason: str, starts_run: bool, node: str = "") -> str:
    """The ``~/config`` JSON: problem, eps, mode, budget, the controller/disturbance defaults and the problem file.

    ``next_run_id`` is the run id of the first run under this configuration (its statuses carry it),
    ``starts_run`` whether a run follows at once (start-up with run_on_start, every parameter change).
    """
    s = settings
    names = list(s.bounds)
    return json.dumps(
        {
            "schema_version": CONFIG_SCHEMA,
            "node": node,
            "problem": s.problem.name,
            "eps": s.eps,
            "mode": s.mode or s.problem.default_mode,
            "budget": s.budget,
            "controller": {"names": list(s.params), "values": [float(v) for v in s.params.values()]},
            "disturbance": {
                "names": names,
                "lower": [float(s.bounds[n][0]) for n in names],
                "upper": [float(s.bounds[n][1]) for n in names],
            },
            "problem_config": s.problem.config,
            "next_run_id": next_run_id,
            "reason": reason,
            "starts_run": starts_run,
        },
        default=str,  # not sorted: the problem file's order of states and inputs is part of the problem
    )


class VerifierNode(LifecycleNode):
    """Verifies the controller of one problem on every input change; see the module docstring.

    A managed (lifecycle) node: configure validates the parameters, loads the problem, opens the log, starts
    the worker and creates the outputs; activate subscribes to the inputs (and the followed controller) and
    verifies; deactivate stops taking input and cancels the topic run in flight; cleanup stops the worker and
    removes the outputs; shutdown closes everything. ``autostart`` (default true) runs configure and activate
    in the constructor, so that a plain ``ros2 run`` comes up active; a ConfigError then raises from it.
    """

    def __init__(
        self, *, context: Context | None = None, parameter_overrides: list[Parameter] | None = None, **kwargs: Any
    ) -> None:
        super().__init__(NODE_NAME, context=context, parameter_overrides=parameter_overrides, **kwargs)
        self._lock = threading.RLock()
        self._closed = False
        self._serving = False  # lifecycle 'active': inputs are taken and runs started
        self._configured = False
        self._transition_error: Exception | None = None
        self._settings: Settings | None = None  # type: ignore[assignment]  # set by configure
        self._log: RunLog | None = None  # type: ignore[assignment]  # opened by the first configure
        self._worker: WorkerHandle | None = None  # type: ignore[assignment]
        self._action: ActionServer | None = None
        self._follower: ControllerFollower | None = None
        self._outputs: list[tuple[Callable[[Any], Any], Any]] = []  # (destroy, entity) created by configure
        self._input_subs: list[Any] = []  # created by activate
        self._inputs = Inputs()
        self._params_rx = 0  # every ControllerParams received gets the next seq (bad ones too)
        self._bounds_rx = 0
        self._next_run = 0
        self._runs: dict[int, Run] = {}
        self._active: int | None = None  # run the worker says it is working on
        self._last_status: VerificationStatus | None = None
        self._last_verdict: VerificationStatus | None = None  # last run that ended in a verdict
        self._last_outcome: VerificationStatus | None = None  # last topic run's final status: verdict or run error
        self._last_duration = math.nan
        self._counts = {"runs_started": 0, "verdicts": 0, "cancelled": 0, "input_errors": 0, "run_errors": 0, "goals": 0, "timeouts": 0}
        self._progress = (0.0, 0)
        self._anytime_last = 0.0
        self._failed_starts = 0  # worker deaths in a row before it was ready
        self._restart_at = 0.0
        self._activations = 0
        try:
            self._setup()
        except BaseException:
            # a ConfigError, or a signal/shutdown raised into the constructor (a handler other than main()'s):
            # the worker process and the MCAP log may be open already; close them, then let the caller report it
            self._abandon()
            raise

    def _setup(self) -> None:
        """The constructor's body: parameters and their callbacks; with autostart, configure and activate."""
        try:
            self._declare_parameters()
        except ParameterException as exc:  # a start-up override of the wrong type or outside its range
            text, _, name = str(exc).rpartition(": ")  # rclpy formats it as "<message>: <parameter>"
            raise ConfigError(f"parameter {name}: {text or exc}") from None
        self._params_topic = self.resolve_topic_name(self._param("params_topic"))
        self._bounds_topic = self.resolve_topic_name(self._param("bounds_topic"))
        self.add_pre_set_parameters_callback(self._pre_set_parameters)
        self.add_on_set_parameters_callback(self._validate_parameters)
        self.add_post_set_parameters_callback(self._apply_parameters)
        if self._param("autostart"):
            for transition in (self.trigger_configure, self.trigger_activate):
                if transition() != TransitionCallbackReturn.SUCCESS:
                    error = self._transition_error
                    raise error if error is not None else ConfigError(f"lifecycle transition {transition.__name__} failed")

    # ------------------------------------------------------------------------------- lifecycle

    @property
    def lifecycle_state(self) -> str:
        """'unconfigured', 'inactive', 'active' or 'finalized' (the primary state's label)."""
        return str(self._state_machine.current_state[1])

    def on_configure(self, state: LifecycleState) -> TransitionCallbackReturn:
        return self._transition("configure", self._configure)

    def on_activate(self, state: LifecycleState) -> TransitionCallbackReturn:
        return self._transition("activate", self._activate)

    def on_deactivate(self, state: LifecycleState) -> TransitionCallbackReturn:
        return self._transition("deactivate", self._deactivate)

    def on_cleanup(self, state: LifecycleState) -> TransitionCallbackReturn:
        return self._transition("cleanup", self._cleanup)

    def on_shutdown(self, state: LifecycleState) -> TransitionCallbackReturn:
        self.close()
        return TransitionCallbackReturn.SUCCESS

    def on_error(self, state: LifecycleState) -> TransitionCallbackReturn:
        """A transition raised: undo what configure made, go back to unconfigured."""
        with contextlib.suppress(Exception):
            self._deactivate()
        with contextlib.suppress(Exception):
            self._cleanup()
        return TransitionCallbackReturn.SUCCESS

    def _transition(self, name: str, body: Callable[[], None]) -> TransitionCallbackReturn:
        """Run a transition's body; a ConfigError fails it (the node stays where it was), anything else is ERROR."""
        self._transition_error = None
        try:
            body()
        except ConfigError as exc:
            self._transition_error = exc
            self.get_logger().error(f"{name} failed: {exc}")
            if name == "configure":
                self._cleanup()
            return TransitionCallbackReturn.FAILURE
        except Exception as exc:
            self._transition_error = exc
            self.get_logger().error(f"{name} failed: {type(exc).__name__}: {exc}")
            return TransitionCallbackReturn.ERROR
        return TransitionCallbackReturn.SUCCESS

    def _own(self, entity: Any, destroy: Callable[[Any], Any]) -> Any:
        self._outputs.append((destroy, entity))
        return entity

    def _configure(self) -> None:
        """Validate the parameters into settings, open the log (once per node run), start the worker, create the outputs."""
        with self._lock:
            if self._closed:
                raise ConfigError("the node is shutting down")
            settings = settings_from(self._param_values(), self._lookup)  # ConfigError: the caller reports it
            controller = str(self._param("controller_node") or "")
            if controller:
                self._controller_map(settings.problem)
            self._settings = settings
            if self._log is None:
                self._log = RunLog(self._param("log_dir"), NODE_NAME)
                self._log.metadata(
                    "rc_verifier.node",
                    {
                        "node": self.get_fully_qualified_name(),
                        "version": __version__,
                        "pid": str(os.getpid()),
                        "started": time.strftime("%Y-%m-%dT%H:%M:%S%z"),
                    },
                )
                if self._log.error:
                    self.get_logger().error(self._log.error)
                elif self._log.path:
                    self.get_logger().info(f"run log: {self._log.path}")
            self._group = MutuallyExclusiveCallbackGroup()  # all state changes, in order
            # the worker's reply pump wakes the executor through this guard condition: no polling delay
            self._wake = self._own(self.create_guard_condition(self._poll, callback_group=self._group), self.destroy_guard_condition)
            warm = None if self._file_problem is not None else settings.problem.name  # a file problem is built per job
            self._worker = WorkerHandle(warm, notify=self._wake.trigger)
            self._goal_group = ReentrantCallbackGroup()  # goals wait on the worker, concurrently
            pub = self.destroy_publisher
            self._status_pub = self._own(self.create_publisher(VerificationStatus, self._param("status_topic"), LATCHED), pub)
            self._path_pub = self._own(self.create_publisher(Path, "~/witness_path", LATCHED), pub)
            self._config_pub = self._own(self.create_publisher(String, "~/config", LATCHED), pub)
            self._diag_pub = self._own(self.create_publisher(DiagnosticArray, "/diagnostics", 10), pub)
            self._action = ActionServer(
                self,
                Verify,
                "~/verify",
                execute_callback=self._execute_goal,
                goal_callback=self._on_goal,
                cancel_callback=self._on_cancel,
                callback_group=self._goal_group,
            )
            for topic, qos in (
                (self._status_pub.topic_name, LATCHED),
                (self._path_pub.topic_name, LATCHED),
                (self._config_pub.topic_name, LATCHED),
                (self._params_topic, INPUTS),
                (self._bounds_topic, INPUTS),
                (self._goal_topic, INPUTS),
            ):
                self._log.set_qos(topic, qos_yaml(qos))
            timer = self.destroy_timer
            self._own(self.create_timer(CHECK_PERIOD_S, self._poll, callback_group=self._group), timer)  # stale runs, a lost wake-up
            self._own(self.create_timer(1.0, self._publish_diagnostics, callback_group=self._group), timer)
            self._configured = True

    def _activate(self) -> None:
        """Subscribe to the inputs (and follow the controller), then verify the current configuration (run_on_start)."""
        with self._lock:
            if self._closed or not self._configured:
                raise ConfigError("the node is not configured")
            assert self._settings is not None
            self._input_subs = [
                self.create_subscription(ControllerParams, self._params_topic, self._on_params, INPUTS, callback_group=self._group),
                self.create_subscription(DisturbanceBounds, self._bounds_topic, self._on_bounds, INPUTS, callback_group=self._group),
            ]
            controller = str(self._param("controller_node") or "")
            if controller:
                self._follower = ControllerFollower(
                    self,
                    controller,
                    self._controller_map(self._settings.problem),
                    self._on_followed,
                    group=self._group,
                    on_state=self._publish_diagnostics,
                )
            self._serving = True
            self._activations += 1
            reason = "start-up" if self._activations == 1 else "activated"
            # following a controller, the first run is for its gains (read when it appears), never for the defaults:
            # a start-up verdict on defaults would look like a verdict on the controller that is running
            run = bool(self._param("run_on_start")) and self._follower is None
            self._log_config(reason, starts_run=run)
            if run:
                self._start_run(reason)
            else:
                self._publish_diagnostics()

    def _deactivate(self) -> None:
        """Pause: no input is taken, the followed controller is let go, the topic run in flight is cancelled.

        A cancelled run is answered UNKNOWN (no verdict, never a proof) so that the latched status does not keep
        saying RUNNING while the node is paused; the next activation verifies the inputs as they are then.
        """
        with self._lock:
            self._serving = False
            for sub in self._input_subs:
                with contextlib.suppress(Exception):
                    self.destroy_subscription(sub)
            self._input_subs = []
            if self._follower is not None:
                self._follower.destroy()
                self._follower = None
            if self._worker is None:
                return
            wanted = self._worker.wanted(SLOT_TOPIC)
            run = self._runs.get(wanted)
            if run is not None and run.done is None:
                self._worker.cancel(SLOT_TOPIC)
                msg = convert.blank_status(
                    VerificationStatus.UNKNOWN, run.job.problem, f"paused (deactivated): run {run.run_id} was cancelled; {self._kept()}"
                )
                self._fill(msg, run.job, run.inputs)
                self._publish_status(msg)

    def _cleanup(self) -> None:
        """Back to unconfigured: stop the worker (pending goals answered ERROR), remove the outputs."""
        pending: list[tuple[Future, int]] = []
        with self._lock:
            self._serving = False
            self._configured = False
            pending = [(run.done, run.run_id) for run in self._runs.values() if run.done is not None]
            self._runs.clear()
            self._active = None
            if self._worker is not None:
                self._worker.stop(timeout=WORKER_STOP_S)
                self._worker = None
            if self._action is not None:
                with contextlib.suppress(Exception):
                    self._action.destroy()
                self._action = None
            for destroy, entity in reversed(self._outputs):
                with contextlib.suppress(Exception):
                    destroy(entity)
            self._outputs = []
        for future, run_id in pending:
            if not future.done():
                future.set_result(Reply("error", run_id, SLOT_GOAL, error="the node was cleaned up (lifecycle)"))

    def _kept(self) -> str:
        last = self._last_verdict
        return f"last verdict: {last.verdict_label} (run {last.run_id}): {last.detail}" if last is not None else "no verdict yet"

    def _abandon(self) -> None:
        """Undo a constructor that raised: stop the worker, finalize the log, destroy the node (each if it exists)."""
        self._closed = True
        worker: WorkerHandle | None = getattr(self, "_worker", None)
        log: RunLog | None = getattr(self, "_log", None)
        if worker is not None:
            with contextlib.suppress(Exception):
                worker.stop(timeout=0.5)
        if log is not None:
            log.close()
        with contextlib.suppress(Exception):
            super().destroy_node()

    # ------------------------------------------------------------------------------ parameters

    def _declare_parameters(self) -> None:
        path = self.declare_parameter(
            "problem_file",
            "",
            _descriptor(
                "YAML problem file read at start-up (parsed by the problem-file whitelist: it cannot run code); "
                "its problem is the default of 'problem'. '' = none",
                read_only=True,
            ),
        ).value
        self._file_problem = load_problem_file(path) if path else None
        names = ", ".join(problem_names())
        problem = self.declare_parameter(
            "problem",
            self._file_problem.name if self._file_problem is not None else "lane-keeping",
            _descriptor("verification problem: a registered one, or the problem_file's", constraints=f"registered: {names}"),
        ).value
        try:
            base = self._lookup(problem)
        except RCVerifierError as exc:
            raise ConfigError(f"parameter problem: {exc}") from None
        self.declare_parameter(
            "eps",
            float(base.default_eps or 0.0),
            _descriptor("resolution ε of the ε-relaxed problem (> 0); defaults to the problem's", lo=0.0, hi=1.0e6),
        )
        self.declare_parameter(
            "mode", DEFAULT_MODE, _descriptor("search mode", constraints=f"'' (problem default) or one of {', '.join(MODE_CHOICES)}")
        )
        self.declare_parameter(
            "budget",
            float(DEFAULT_BUDGET),
            _descriptor("work budget in simulated segments; a run needing more ends OVER_BUDGET", lo=1.0, hi=1.0e13),
        )
        arrays = [
            (
                "controller.names",
                list(base.params),
                Parameter.Type.STRING_ARRAY,
                "default controller parameter names (a subset of the problem's); a ControllerParams message overrides them",
            ),
            (
                "controller.values",
                [float(v) for v in base.params.values()],
                Parameter.Type.DOUBLE_ARRAY,
                "values of controller.names, same order",
            ),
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
            (
                "disturbance.upper",
                [float(v) for v in base.input_box.upper],
                Parameter.Type.DOUBLE_ARRAY,
                "default upper bounds of disturbance.names",
            ),
        ]
        for name, value, kind, text in arrays:
            # an empty list would be declared as a byte array: declare the type, unset means empty
            self.declare_parameter(name, value if value else kind, _descriptor(text))
        for name, default, text in (
            ("params_topic", "~/controller_params", "ControllerParams input topic"),
            ("bounds_topic", "~/disturbance_bounds", "DisturbanceBounds input topic"),
            ("status_topic", "~/status", "VerificationStatus output topic (latched)"),
            ("log_dir", "", "directory for the MCAP run log (one file per node run); '' = no log"),
            ("frame_id", "map", "frame_id of the witness Path"),
        ):
            self.declare_parameter(name, default, _descriptor(text, read_only=True))
        self.declare_parameter(
            "run_on_start", True, _descriptor("verify the configured defaults at start-up (at each activation)", read_only=True)
        )
        self.declare_parameter(
            "autostart",
            True,
            _descriptor(
                "lifecycle: configure and activate in the constructor, so that a plain `ros2 run` comes up active; "
                "false: the node starts unconfigured and waits for a lifecycle manager",
                read_only=True,
            ),
        )
        self.declare_parameter(
            "controller_node",
            "",
            _descriptor(
                "controller node to follow (e.g. /lane_controller): its parameters are read at start-up, then followed on "
                "/parameter_events; each change is an input like a ControllerParams message. '' = none",
                read_only=True,
            ),
        )
        self.declare_parameter(
            "controller_map",
            Parameter.Type.STRING_ARRAY,
            _descriptor(
                "names of the problem's parameters on the controller node: 'problem_param:=controller_param' entries; "
                "unlisted parameters keep their names",
                read_only=True,
            ),
        )
        self.declare_parameter(
            "cancel_grace",
            2.0,
            _descriptor(
                "seconds a stale run may take to notice its cancellation before the worker is restarted", lo=0.1, hi=3600.0
            ),
        )
        self.declare_parameter(
            "run_timeout",
            DEFAULT_RUN_TIMEOUT_S,
            _descriptor(
                "watchdog: seconds the current run may take before the worker is killed and restarted and the run "
                "answered ERROR (0 = no limit)",
                lo=0.0,
                hi=1.0e6,
            ),
        )

    def _lookup(self, name: str) -> Problem:
        """A problem by name: the problem file's (a fresh copy), else the registry's."""
        file_problem = getattr(self, "_file_problem", None)
        if file_problem is not None and name == file_problem.name:
            return file_problem.with_params({})
        return get_problem(name)

    def _controller_map(self, problem: Problem) -> dict[str, str]:
        """The controller_map for ``problem``'s parameters; ConfigError names the bad entry."""
        try:
            return parse_map(list(self._param("controller_map")), list(problem.params))
        except ValueError as exc:
            raise ConfigError(f"parameter controller_map: {exc}") from None

    def _param(self, name: str) -> Any:
        try:
            value = self.get_parameter(name).value
        except ParameterUninitializedException:
            return []
        return [] if value is None else value

    def _param_values(self) -> dict[str, Any]:
        return {name: self._param(name) for name in RUN_PARAMS}

    def _pre_set_parameters(self, params: list[Parameter]) -> list[Parameter]:
        """Switching ``problem`` alone also resets eps and the defaults to the new problem's."""
        changed = {p.name: p for p in params}
        new = changed.get("problem")
        current = self._settings.problem.name if self._settings is not None else self._param("problem")
        if new is None or new.value == current:
            return params
        try:
            problem = self._lookup(new.value)
        except RCVerifierError:
            return params  # the on-set callback rejects it with the reason
        defaults = {
            "eps": float(problem.default_eps or 0.0),
            "controller.names": list(problem.params),
            "controller.values": [float(v) for v in problem.params.values()],
            "disturbance.names": list(problem.input_names),
            "disturbance.lower": [float(v) for v in problem.input_box.lower],
            "disturbance.upper": [float(v) for v in problem.input_box.upper],
        }
        kinds = {
            "eps": Parameter.Type.DOUBLE,
            "controller.names": Parameter.Type.STRING_ARRAY,
            "disturbance.names": Parameter.Type.STRING_ARRAY,
        }
        out = list(params)
        for name, value in defaults.items():
            if name not in changed:
                out.append(Parameter(name, kinds.get(name, Parameter.Type.DOUBLE_ARRAY), value))
        return out

    def _validate_parameters(self, params: list[Parameter]) -> SetParametersResult:
        proposed = self._param_values()
        for p in params:
            if p.name in proposed:
                proposed[p.name] = [] if p.value is None else p.value
        try:
            settings = settings_from(proposed, self._lookup)
            if self._param("controller_node"):
                self._controller_map(settings.problem)  # the map must fit the new problem's parameters
        except ConfigError as exc:
            return SetParametersResult(successful=False, reason=str(exc))
        return SetParametersResult(successful=True)

    def _apply_parameters(self, params: list[Parameter]) -> None:
        changed = sorted(p.name for p in params if p.name in RUN_PARAMS)
        if not changed:
            return
        with self._lock:
            if not self._configured or self._settings is None:
                return  # configure validates the parameters as they are then
            old = self._settings.problem.name
            self._settings = settings_from(self._param_values(), self._lookup)
            if self._settings.problem.name != old:
                # messages for the old problem do not apply to the new one; their seqs go on counting
                self._inputs = Inputs()
                if self._follower is not None:
                    self._follower.retarget(self._controller_map(self._settings.problem))
            reason = f"parameters {', '.join(changed)} changed"
            if self._serving:  # inactive: the next activation logs the configuration and verifies it
                self._log_config(reason, starts_run=True)
                self._start_run(reason)

    def _log_config(self, reason: str, *, starts_run: bool) -> None:
        """Publish (latched) and log the configuration of the runs that follow: ~/config and the MCAP metadata."""
        s = self._settings
        text = config_json(s, next_run_id=self._next_run + 1, reason=reason, starts_run=starts_run, node=self.get_fully_qualified_name())
        msg = String(data=text)
        self._publish(self._config_pub, msg)
        self._log.write(self._config_pub.topic_name, msg)
        params, names, lower, upper = effective(s, self._inputs)
        self._log.metadata(
            "rc_verifier.problem",
            {
                "problem": s.problem.name,
                "config": s.problem.config or {},
                "eps": repr(s.eps),
                "mode": s.mode or s.problem.default_mode,
                "budget": repr(s.budget),
                "params": params,
                "input_names": names,
                "input_lower": lower,
                "input_upper": upper,
                "next_run_id": str(self._next_run + 1),
            },
        )

    # ---------------------------------------------------------------------------------- inputs

    def _on_params(self, msg: ControllerParams) -> None:
        with self._lock:
            if self._closed or not self._serving:  # shutting down or paused: the input is not taken (nor answered)
                return
            self._params_rx += 1
            seq, stamp = self._params_rx, convert.ns_from_stamp(msg.header.stamp)
            self._take_params(msg, seq, stamp, f"ControllerParams #{seq}")

    def _take_params(self, msg: ControllerParams, seq: int, stamp: int, reason: str, *, source: str = "") -> None:
        """Log, validate and take a ControllerParams (received, or made from the followed controller's parameters)."""
        self._log.write(self._params_topic, msg, stamp)
        p = self._settings.problem
        try:
            values = {}
            if len(msg.names) or len(msg.values) or not source:  # followed: none of its gains set = the defaults
                values = convert.params_from_msg(msg.names, msg.values, list(p.params), p.name)
            p.with_params({**p.params, **self._settings.params, **values})  # the engine's own checks
        except RCVerifierError as exc:
            self._reject(RCVerifierError(f"{source}: {exc}") if source else exc, params=(seq, stamp))
            return
        self._inputs = replace(self._inputs, params=values, params_seq=seq, params_stamp=stamp)
        self._start_run(reason)

    def _on_followed(self, values: dict[str, Any], reason: str) -> None:
        """The followed controller's parameters changed (or were read): one input, like a ControllerParams message.

        The message is built here (and logged on the params topic, so that replay reproduces the run); a value
        that is no gain (a string, NaN) is answered ERROR naming the controller's parameter, and logged as NaN.
        """
        with self._lock:
            follower = self._follower
            if self._closed or follower is None or not self._serving:
                return
            self._params_rx += 1
            seq, stamp = self._params_rx, self.get_clock().now().nanoseconds
            mapping = follower.mapping
            gains: dict[str, float] = {}
            error: FollowError | None = None
            for ours, raw in values.items():
                try:
                    gains[ours] = gain_value(raw, follower.controller, mapping.get(ours, ours), ours)
                except FollowError as exc:
                    error = error or exc
                    gains[ours] = math.nan
            msg = ControllerParams(names=list(gains), values=list(gains.values()))
            msg.header.stamp = convert.stamp_from_ns(stamp)
            if error is not None:
                self._log.write(self._params_topic, msg, stamp)
                self._reject(error, params=(seq, stamp))
                return
            self._take_params(msg, seq, stamp, f"{reason} #{seq}", source=follower.controller)

    def _on_bounds(self, msg: DisturbanceBounds) -> None:
        with self._lock:
            if self._closed or not self._serving:  # shutting down or paused: the input is not taken (nor answered)
                return
            self._bounds_rx += 1
            seq, stamp = self._bounds_rx, convert.ns_from_stamp(msg.header.stamp)
            self._log.write(self._bounds_topic, msg, stamp)
            p = self._settings.problem
            declared = p.declared_input_box
            assert declared is not None
            try:
                values = convert.bounds_from_msg(
                    msg.names, msg.lower, msg.upper, list(p.input_names), list(zip(declared.lower, declared.upper)), p.name
                )
                _, names, lower, upper = effective(self._settings, Inputs(bounds=values))
                p.with_input_box(lower, upper, names)
            except RCVerifierError as exc:
                self._reject(exc, bounds=(seq, stamp))
                return
            self._inputs = replace(self._inputs, bounds=values, bounds_seq=seq, bounds_stamp=stamp)
            self._start_run(f"DisturbanceBounds #{seq}")

    def _reject(self, exc: Exception, *, params: tuple[int, int] | None = None, bounds: tuple[int, int] | None = None) -> None:
        """ERROR status for a bad message: it names the field; inputs, runs and the last verdict stay as they were."""
        self._counts["input_errors"] += 1
        i = self._inputs
        kept = f"input ignored; still using ControllerParams #{i.params_seq} and DisturbanceBounds #{i.bounds_seq}"
        last = self._last_verdict
        if last is not None:
            kept += f"; last verdict: {last.verdict_label} (run {last.run_id}): {last.detail}"
        msg = convert.blank_status(VerificationStatus.ERROR, self._settings.problem.name, f"{exc}; {kept}")
        answered = Inputs(
            i.params,
            params[0] if params else i.params_seq,
            params[1] if params else i.params_stamp,
            i.bounds,
            bounds[0] if bounds else i.bounds_seq,
            bounds[1] if bounds else i.bounds_stamp,
        )
        self._fill(msg, self._job_for(0, SLOT_TOPIC), answered, run_id=0)
        self.get_logger().warning(str(exc))
        self._publish_status(msg)

    # ------------------------------------------------------------------------------------ runs

    def _job_for(self, run_id: int, slot: int, settings: Settings | None = None, inputs: Inputs | None = None) -> Job:
        s = settings or self._settings
        params, names, lower, upper = effective(s, inputs or self._inputs)
        file_problem = self._file_problem
        config = s.problem.config if file_problem is not None and s.problem.name == file_problem.name else None
        return Job(
            run_id, s.problem.name, params, names, lower, upper, s.eps, s.mode or s.problem.default_mode, s.budget, slot, config
        )

    def _start_run(self, reason: str) -> None:
        """Submit a run of the current settings and inputs; the previous topic run goes stale."""
        with self._lock:
            if self._closed or not self._serving or self._worker is None:
                return
            self._next_run += 1
            job = self._job_for(self._next_run, SLOT_TOPIC)
            run = Run(job, self._inputs, reason)
            self._runs[job.run_id] = run
            self._worker.submit(job)
            self._counts["runs_started"] += 1
            self._progress = (0.0, 0)
            msg = convert.blank_status(VerificationStatus.RUNNING, job.problem, f"running ({reason}): run {job.run_id}")
            msg.eps = job.eps if job.eps is not None else math.nan
            msg.mode = job.mode or ""
            self._fill(msg, job, run.inputs)
            self._publish_status(msg)

    def _publish_anytime(self, run: Run, fraction: float, segments: int) -> None:
        """Adaptive runs: a RUNNING status that says how much is certified so far, at most twice a second."""
        now = time.monotonic()
        if now - self._anytime_last < 0.5:
            return
        self._anytime_last = now
        msg = convert.blank_status(
            VerificationStatus.RUNNING,
            run.job.problem,
            f"running (adaptive): run {run.job.run_id}, {fraction:.2%} of X_init × U certified so far, {segments} segments",
        )
        msg.eps = run.job.eps if run.job.eps is not None else math.nan
        msg.mode = "adaptive"
        self._fill(msg, run.job, run.inputs)
        self._publish_status(msg)

    def _fill(self, msg: VerificationStatus, job: Job, inputs: Inputs, run_id: int | None = None) -> None:
        """Header, run id, the inputs' seqs and stamps, and (when the result has none) the run's inputs."""
        msg.header.stamp = self.get_clock().now().to_msg()
        msg.run_id = job.run_id if run_id is None else run_id
        msg.params_seq, msg.params_stamp = inputs.params_seq, convert.stamp_from_ns(inputs.params_stamp)
        msg.bounds_seq, msg.bounds_stamp = inputs.bounds_seq, convert.stamp_from_ns(inputs.bounds_stamp)
        if not msg.param_names:
            msg.param_names, msg.param_values = list(job.params), [float(v) for v in job.params.values()]
        if not msg.input_names:
            msg.input_names, msg.input_lower, msg.input_upper = list(job.input_names), list(job.lower), list(job.upper)
        if self._log.error:
            msg.detail += f" [run log error: {self._log.error}]"

    def _status_for(self, run: Run, reply: Reply) -> VerificationStatus:
        if reply.kind == "result" and reply.result is not None:
            msg = convert.status_from_result(reply.result)
        elif reply.kind == "cancelled":
            msg = convert.blank_status(VerificationStatus.ERROR, run.job.problem, f"run {run.run_id} was cancelled")
        else:
            msg = convert.blank_status(VerificationStatus.ERROR, run.job.problem, reply.error or "run failed")
            msg.compute_time = reply.wall_time
        if reply.kind != "result":
            msg.eps = run.job.eps if run.job.eps is not None else math.nan
            msg.mode = run.job.mode or ""
        self._fill(msg, run.job, run.inputs)
        return msg

    def _poll(self) -> None:
        """Guard condition / timer: handle the worker's replies, notice its death or a stale run that does not stop."""
        finished: list[tuple[Future, Reply]] = []
        with self._lock:
            if self._closed or self._worker is None:
                return
            alive = self._worker.alive()  # before polling: a dead worker's last replies are read first
            for reply in self._worker.poll():
                done = self._handle(reply)
                if done is not None:
                    finished.append(done)
            if not alive:
                if time.monotonic() >= self._restart_at:  # back off when the worker cannot even start
                    finished += self._worker_died()
            else:
                self._check_stale()
                finished += self._check_deadline()
        for future, reply in finished:  # outside the lock: completing a future may run a goal's coroutine
            if not future.done():
                future.set_result(reply)

    def _handle(self, reply: Reply) -> tuple[Future, Reply] | None:
        if reply.kind == "ready":
            info = reply.info
            self.get_logger().info(f"worker ready (pid {info.get('pid')})")
            if info.get("rclpy_loaded"):
                self.get_logger().warning("the worker process loaded rclpy; it must not (see worker.py)")
            return None
        run = self._runs.get(reply.run_id)
        if run is None:
            return None
        if reply.kind == "started":
            run.started = time.monotonic()
            self._active = reply.run_id
            return None
        if reply.kind == "progress":
            if run.goal is not None:
                feedback = Verify.Feedback(stage="searching", fraction=reply.fraction, segments=reply.segments)
                with contextlib.suppress(Exception):  # a goal that just ended takes no feedback
                    run.goal.publish_feedback(feedback)
            elif run.run_id == self._worker.wanted(SLOT_TOPIC):
                self._progress = (reply.fraction, reply.segments)
                if run.job.mode == "adaptive":
                    self._publish_anytime(run, reply.fraction, reply.segments)
            return None
        # a terminal reply: result, error or cancelled
        del self._runs[reply.run_id]
        if self._active == reply.run_id:
            self._active = None
        if run.done is not None:
            return run.done, reply
        if reply.run_id != self._worker.wanted(SLOT_TOPIC):
            self._counts["cancelled"] += 1  # stale: superseded by newer input, never published as current
            return None
        self._finish(run, reply)
        return None

    def _finish(self, run: Run, reply: Reply) -> None:
        """Publish the verdict (or the run's error) of the current topic run, its witness and diagnostics."""
        msg = self._status_for(run, reply)
        self._last_duration = reply.wall_time
        self._last_outcome = msg
        witness = None
        if reply.kind == "result" and reply.result is not None:
            self._counts["verdicts"] += 1
            self._last_verdict = msg
            witness = reply.result.get("witness")
        else:
            self._counts["run_errors"] += 1
        plot_xy, frame = self._settings.problem.plot_xy, self._param("frame_id")
        self._publish_status(msg, path=lambda: convert.witness_path(witness, plot_xy, frame, msg.header.stamp))

    def _worker_died(self) -> list[tuple[Future, Reply]]:
        """ERROR for the run in flight, a fresh worker, and the still-wanted queued runs resubmitted."""
        code = self._worker.exitcode
        finished: list[tuple[Future, Reply]] = []
        self._failed_starts = 0 if self._worker.ready else self._failed_starts + 1
        self._restart_at = time.monotonic() + (min(30.0, 0.5 * 2**self._failed_starts) if self._failed_starts else 0.0)
        self.get_logger().error(f"worker process {self._worker.pid} died (exit code {code}); restarting it")
        in_flight = self._runs.pop(self._active, None) if self._active is not None else None
        wanted = self._restart_worker()
        if in_flight is not None:
            text = (
                f"problem {in_flight.job.problem!r}: the worker process died (exit code {code}) during run "
                f"{in_flight.run_id}; a new worker was started, the next input is verified normally"
            )
            reply = Reply("error", in_flight.run_id, in_flight.job.slot, error=text)
            if in_flight.done is not None:
                finished.append((in_flight.done, reply))
            elif in_flight.run_id == wanted[SLOT_TOPIC]:
                self._finish(in_flight, reply)
        return finished

    def _restart_worker(self) -> dict[int, int]:
        """Replace the worker; queue again the pending runs that were still wanted, drop the others."""
        wanted = {slot: self._worker.wanted(slot) for slot in (SLOT_TOPIC, SLOT_GOAL)}
        self._active = None
        self._worker.restart()
        for run_id in sorted(self._runs):
            run = self._runs[run_id]
            if run_id == wanted[run.job.slot]:
                self._worker.submit(run.job)
            elif run.done is None:
                del self._runs[run_id]
                self._counts["cancelled"] += 1
        return wanted

    def _check_stale(self) -> None:
        """A stale run the engine does not stop within cancel_grace blocks newer input: restart the worker."""
        if self._active is None:
            return
        run = self._runs.get(self._active)
        if run is None or self._worker.wanted(run.job.slot) == run.run_id:
            return
        now = time.monotonic()
        if run.stale_since is None:
            run.stale_since = now
            return
        if now - run.stale_since > float(self._param("cancel_grace")):
            self.get_logger().warning(f"run {run.run_id} did not stop within cancel_grace; restarting the worker")
            del self._runs[run.run_id]
            self._counts["cancelled"] += 1
            self._restart_worker()

    def _check_deadline(self) -> list[tuple[Future, Reply]]:
        """Watchdog: the wanted run in progress has worked longer than run_timeout: kill the worker, answer the run ERROR.

        Why: a hung worker (a native call that never returns, a stopped process) would otherwise keep RUNNING
        published until newer input makes the run stale. Counted from the worker's 'started' reply, so a
        fresh worker's warm-up and a queue wait never count. Stale runs are cancel_grace's business.
        """
        limit = float(self._param("run_timeout") or 0.0)
        if limit <= 0 or self._active is None:
            return []
        run = self._runs.get(self._active)
        if run is None or run.started is None or self._worker.wanted(run.job.slot) != run.run_id:
            return []
        took = time.monotonic() - run.started
        if took <= limit:
            return []
        self.get_logger().error(f"run {run.run_id} exceeded run_timeout ({limit:g} s); killing and restarting the worker")
        self._counts["timeouts"] += 1
        del self._runs[run.run_id]
        wanted = self._restart_worker()
        text = (
            f"problem {run.job.problem!r}: run {run.run_id} exceeded run_timeout = {limit:g} s (still running after "
            f"{took:.1f} s): the worker process was killed and restarted; the next input is verified normally"
        )
        reply = Reply("error", run.run_id, run.job.slot, error=text, wall_time=took)
        if run.done is not None:
            return [(run.done, reply)]
        if run.run_id == wanted[SLOT_TOPIC]:
            self._finish(run, reply)
        return []

    # ---------------------------------------------------------------------------------- output

    def _publish_status(self, msg: VerificationStatus, path: Callable[[], Path] | None = None) -> None:
        """Publish and log a status first (latency), then its witness path (built only now), then the diagnostics."""
        self._publish(self._status_pub, msg)
        self._last_status = msg
        self._log.write(self._status_pub.topic_name, msg, convert.ns_from_stamp(msg.header.stamp))
        if path is not None:
            witness_path = path()
            self._publish(self._path_pub, witness_path)
            self._log.write(self._path_pub.topic_name, witness_path, convert.ns_from_stamp(witness_path.header.stamp))
        self._publish_diagnostics()

    def _publish(self, publisher: Any, msg: Any) -> None:
        """Publish, except while shutting down (SIGINT shuts the context down under a running callback)."""
        try:
            publisher.publish(msg)
        except Exception:
            if self.context.ok() and not self._closed:
                raise

    def diagnostics(self) -> DiagnosticArray:
        """The node's DiagnosticArray: the verdict's level, last run duration, worker and log state."""
        with self._lock:
            st = self._last_status
            active = self._runs.get(self._active) if self._active is not None else None
            level, summary = self._diag_level_and_summary(st)
            s, i = self._settings, self._inputs
            values = {
                "verdict": st.verdict_label if st else "NONE",
                "run_id": str(st.run_id if st else 0),
                "problem": s.problem.name,
                "eps": f"{s.eps:g}",
                "mode": s.mode or s.problem.default_mode,
                "budget": f"{s.budget:g}",
                "params_seq": str(i.params_seq),
                "bounds_seq": str(i.bounds_seq),
                "last_run_duration_s": f"{self._last_duration:.4f}",
                "progress": f"{self._progress[0]:.3f} ({self._progress[1]} segments)",
                "running_for_s": f"{time.monotonic() - active.started:.2f}" if active and active.started else "",
                "last_verdict": f"{self._last_verdict.verdict_label} (run {self._last_verdict.run_id})"
                if self._last_verdict
                else "none",
                "lifecycle": self.lifecycle_state,
                "worker_pid": str(self._worker.pid) if self._worker is not None else "",
                "worker_restarts": str(self._worker.restarts) if self._worker is not None else "",
                "log": self._log.status,
                **{k: str(v) for k, v in self._counts.items()},
            }
            stamp = self.get_clock().now().to_msg()
            verification = DiagnosticStatus(
                level=level,
                name=f"{NODE_NAME}: verification",
                hardware_id=self._hardware_id(),
                message=summary[:300],
                values=[KeyValue(key=k, value=v) for k, v in values.items()],
            )
            log = DiagnosticStatus(
                level=DiagnosticStatus.ERROR if self._log.error else DiagnosticStatus.OK,
                name=f"{NODE_NAME}: run log",
                hardware_id=self._hardware_id(),
                message=self._log.status,
                values=[KeyValue(key="path", value=self._log.path), KeyValue(key="messages", value=str(self._log.messages))],
            )
            statuses = [verification, log]
            if self._follower is not None:
                statuses.append(self._follow_diagnostic())
        array = DiagnosticArray(status=statuses)
        array.header.stamp = stamp
        return array

    def _follow_diagnostic(self) -> DiagnosticStatus:
        """The followed controller: connected (OK), or waiting / lost / missing parameters (WARN), never a crash."""
        assert self._follower is not None
        f = self._follower.state()
        text = {
            "waiting": "not found yet: waiting for it to appear (its gains are not followed meanwhile)",
            "reading": "found: reading its parameters",
            "connected": "connected: following its parameters",
            "lost": "lost (node gone or restarting): the last values stay in use until it is back",
        }[f.state]
        if f.missing:
            text += f"; it has no {', '.join(self._follower.mapping[m] for m in f.missing)}: the defaults apply"
        level = DiagnosticStatus.OK if f.state == "connected" and not f.missing else DiagnosticStatus.WARN
        values = {
            "controller_node": f.controller,
            "state": f.state,
            "followed": ", ".join(f"{ours}<-{theirs}" for ours, theirs in self._follower.mapping.items()),
            "values": ", ".join(f"{k}={v!r}" for k, v in f.values.items()),
            "missing": ", ".join(f.missing),
            "appearances": str(f.appearances),
            "parameter_events": str(f.events),
        }
        return DiagnosticStatus(
            level=level,
            name=f"{NODE_NAME}: controller",
            hardware_id=self._hardware_id(),
            message=f"{f.controller}: {text}",
            values=[KeyValue(key=k, value=v) for k, v in values.items()],
        )

    def _diag_level_and_summary(self, st: VerificationStatus | None) -> tuple[bytes, str]:
        """Level and message of the verification diagnostic.

        A run in flight keeps the level of the last run's outcome and says "re-verifying": a routine re-run
        must not grey the node out (STALE) in every aggregator; before the first outcome it is WARN (no proof yet).
        """
        level, summary = self._verdict_level_and_summary(st)
        if self._configured and not self._serving:
            summary = f"{self.lifecycle_state} (lifecycle): inputs are not taken; {summary}"
        return level, summary

    def _verdict_level_and_summary(self, st: VerificationStatus | None) -> tuple[bytes, str]:
        if st is None:
            return NO_VERDICT_LEVEL, "NONE: no run yet"
        if st.verdict != VerificationStatus.RUNNING:
            return DIAG_LEVEL.get(st.verdict, DiagnosticStatus.ERROR), f"{st.verdict_label}: {st.detail}"
        last = self._last_outcome
        if last is None:
            return NO_VERDICT_LEVEL, f"verifying (no verdict yet): {st.detail}"
        return (
            DIAG_LEVEL.get(last.verdict, DiagnosticStatus.ERROR),
            f"re-verifying: {st.detail}; last verdict {last.verdict_label} (run {last.run_id}): {last.detail}",
        )

    def _hardware_id(self) -> str:
        """The host and problem the verdict is about: aggregators group statuses by hardware_id."""
        return f"{socket.gethostname()}/{self._settings.problem.name}"

    def _publish_diagnostics(self) -> None:
        if not self._closed and self._configured:
            self._publish(self._diag_pub, self.diagnostics())

    # ---------------------------------------------------------------------------- Verify action

    def _on_goal(self, goal: Verify.Goal) -> GoalResponse:
        # a bad goal gets an ERROR result naming the field, not a bare rejection; a paused node says so in it too
        return GoalResponse.ACCEPT

    def _on_cancel(self, goal_handle: ServerGoalHandle) -> CancelResponse:
        with self._lock:
            for run in self._runs.values():
                if run.goal is goal_handle and self._worker.wanted(SLOT_GOAL) == run.run_id:
                    self._worker.cancel(SLOT_GOAL)
        return CancelResponse.ACCEPT

    def _goal_job(self, goal: Verify.Goal, run_id: int) -> tuple[Job, Inputs]:
        """A goal's job: the node's current settings and inputs, overridden by the goal's fields."""
        s, inputs = self._settings, self._inputs
        if goal.problem and goal.problem != s.problem.name:
            try:
                problem = self._lookup(goal.problem)
            except RCVerifierError as exc:
                raise InputFieldError("Verify.Goal.problem", str(exc)) from None
            s = Settings(problem, float(problem.default_eps or 0.0), "", s.budget, {}, {})
            inputs = Inputs()
        if not (goal.eps <= 0) or math.isnan(goal.eps):  # NaN is not "<= 0": refuse it, do not default it
            if not math.isfinite(goal.eps):
                raise InputFieldError("Verify.Goal.eps", f"{goal.eps!r} is not a finite number")
            s = Settings(s.problem, float(goal.eps), s.mode, s.budget, s.params, s.bounds)
        if goal.mode:
            if goal.mode not in MODE_CHOICES:
                raise InputFieldError("Verify.Goal.mode", f"must be empty or one of {', '.join(MODE_CHOICES)}, got {goal.mode!r}")
            s = Settings(s.problem, s.eps, goal.mode, s.budget, s.params, s.bounds)
        p = s.problem
        params, bounds = dict(inputs.params), dict(inputs.bounds)
        if len(goal.param_names) or len(goal.param_values):
            params.update(
                convert.params_from_msg(
                    goal.param_names,
                    goal.param_values,
                    list(p.params),
                    p.name,
                    what="Verify.Goal",
                    fields=("param_names", "param_values"),
                )
            )
            inputs = Inputs(params, 0, 0, inputs.bounds, inputs.bounds_seq, inputs.bounds_stamp)
        if len(goal.input_names) or len(goal.input_lower) or len(goal.input_upper):
            declared = p.declared_input_box
            assert declared is not None
            bounds.update(
                convert.bounds_from_msg(
                    goal.input_names,
                    goal.input_lower,
                    goal.input_upper,
                    list(p.input_names),
                    list(zip(declared.lower, declared.upper)),
                    p.name,
                    what="Verify.Goal",
                    fields=("input_names", "input_lower", "input_upper"),
                )
            )
            inputs = Inputs(inputs.params, inputs.params_seq, inputs.params_stamp, bounds, 0, 0)
        job = self._job_for(run_id, SLOT_GOAL, s, inputs)
        p.with_params(job.params).with_input_box(job.lower, job.upper, job.input_names)  # the engine's own checks
        return job, inputs

    async def _execute_goal(self, goal_handle: ServerGoalHandle) -> Verify.Result:
        """Run the goal in the worker (a newer goal preempts it) and return its final status."""
        done: Future = Future()
        with self._lock:
            self._counts["goals"] += 1
            self._next_run += 1
            run_id = self._next_run
            try:
                if self._closed or not self._serving or self._worker is None:
                    raise RCVerifierError("the node is shutting down" if self._closed else f"the node is {self.lifecycle_state}, not active")
                job, inputs = self._goal_job(goal_handle.request, run_id)
            except RCVerifierError as exc:
                msg = convert.blank_status(
                    VerificationStatus.ERROR, goal_handle.request.problem or self._settings.problem.name, str(exc)
                )
                self._fill(msg, self._job_for(run_id, SLOT_GOAL), Inputs(), run_id=run_id)
                self._log.write(self._goal_topic, msg, convert.ns_from_stamp(msg.header.stamp))
                goal_handle.abort()
                return Verify.Result(status=msg)
            run = Run(job, inputs, "Verify goal", goal=goal_handle, done=done)
            self._runs[run_id] = run
            self._worker.submit(job)
        goal_handle.publish_feedback(Verify.Feedback(stage="queued", fraction=0.0, segments=0))
        reply: Reply = await done
        with self._lock:
            msg = self._status_for(run, reply)
            self._log.write(self._goal_topic, msg, convert.ns_from_stamp(msg.header.stamp))
        if reply.kind == "result":
            goal_handle.succeed()
        elif goal_handle.is_cancel_requested:
            msg.detail = f"run {run_id} cancelled on request"
            goal_handle.canceled()
        else:
            if reply.kind == "cancelled":
                msg.detail = f"run {run_id} preempted by a newer Verify goal"
            goal_handle.abort()
        return Verify.Result(status=msg)

    @property
    def _goal_topic(self) -> str:
        return f"{self.get_fully_qualified_name()}/verify/status"

    # -------------------------------------------------------------------------------- shutdown

    @property
    def active_run(self) -> int | None:
        """The run id the worker says it is working on (None when idle)."""
        return self._active

    @property
    def log_path(self) -> str:
        return self._log.path

    @property
    def worker(self) -> WorkerHandle | None:
        """The worker process handle; None while unconfigured."""
        return self._worker

    def close(self) -> int:
        """Ordered shutdown of what the node owns; idempotent, safe after rclpy shutdown; returns the goals it aborted.

        First no callback takes input or starts a run any more, then the runs are cancelled and the worker
        stopped (killed if it does not quit within WORKER_STOP_S), then the MCAP log gets its summary and footer.
        Pending Verify goals are answered last (outside the lock: that resumes their coroutines).
        """
        with self._lock:
            if self._closed:
                return 0
            self._closed = True
            self._serving = False
            pending = [(run.done, run.run_id) for run in self._runs.values() if run.done is not None]
            # cancels both slots and asks it to quit: an idle worker is gone in under 0.1 s; one mid-run is killed
            # then (its work is moot now, and a graceful exit mid-run took up to 0.9 s on a loaded machine)
            if self._worker is not None:
                self._worker.stop(timeout=WORKER_STOP_S)
            if self._log is not None:
                self._log.metadata("rc_verifier.summary", {k: str(v) for k, v in self._counts.items()})
                self._log.close()
        aborted = 0
        for future, run_id in pending:
            if not future.done():
                future.set_result(Reply("error", run_id, SLOT_GOAL, error="the node is shutting down"))
                aborted += 1
        return aborted

    def destroy_node(self) -> None:
        self.close()
        action = getattr(self, "_action", None)
        if action is not None:  # Node.destroy_node leaves waitables alone: an action server keeps the node's handle alive
            with contextlib.suppress(Exception):
                action.destroy()
        super().destroy_node()


class StopSignals:
    """SIGINT/SIGTERM handlers that only record the request; :func:`main` then shuts down in order.

    Why not rclpy's: those are live from ``rclpy.init`` on and shut the context down from a signal
    thread, under whatever runs: the node's constructor (RCLError or KeyboardInterrupt, a traceback,
    a log never finalized), or the executor mid-callback (about one shutdown in a hundred ended in
    RCLError 'context is not valid' or a SIGSEGV). Setting an Event raises nothing into the code it
    interrupts. Only the main thread may install handlers; elsewhere this does nothing.
    """

    SIGNALS = (signal.SIGINT, signal.SIGTERM)

    def __init__(self) -> None:
        self.event = threading.Event()
        self.received: int | None = None
        self._previous: dict[int, Any] = {}

    def install(self) -> StopSignals:
        if threading.current_thread() is threading.main_thread():
            for sig in self.SIGNALS:
                self._previous[sig] = signal.signal(sig, self._handle)
        return self

    def _handle(self, signum: int, _frame: Any) -> None:
        if self.received is None:
            self.received = signum
        self.event.set()

    def is_set(self) -> bool:
        return self.event.is_set()

    def restore(self) -> None:
        for sig, handler in self._previous.items():
            signal.signal(sig, handler)
        self._previous.clear()


def _exit_deadline(seconds: float) -> threading.Timer:
    """A timer that ends the process if the shutdown hangs (a stuck callback): exiting late beats never exiting."""

    def force() -> None:
        print(f"rc_verifier: shutdown did not finish within {seconds:g} s; exiting without waiting", file=sys.stderr, flush=True)
        os._exit(1)

    timer = threading.Timer(seconds, force)
    timer.daemon = True
    timer.start()
    return timer


def join_callbacks(executor: Executor) -> list[BaseException]:
    """Wait for the callbacks still running in the executor's threads; the unexpected exceptions they raised.

    rclpy 7.1's ``Executor.shutdown`` does not wait for them (its wait is skipped once ``_is_shutdown``
    is set) and MultiThreadedExecutor never stops its thread pool: destroying the node under a running
    callback is what must not happen. (A SingleThreadedExecutor runs callbacks in the spinning thread
    and leaves nothing to join: this is then a no-op.)

    A callback that ran into an entity destroyed during shutdown (``InvalidHandle``, "cannot use
    Destroyable") leaves its Task's exception unretrieved in the executor's list, and rclpy prints it
    when the Task is garbage-collected, into whatever runs then (a replay's stderr, a later test).
    That one is expected here and dropped; any other exception is returned for the caller to report.
    """
    pool = getattr(executor, "_executor", None)
    if isinstance(pool, ThreadPoolExecutor):
        pool.shutdown(wait=True, cancel_futures=True)
    unexpected: list[BaseException] = []
    for task in list(getattr(executor, "_futures", ())):
        if task.done():
            error = task.exception()  # marks it retrieved
            if error is not None and not isinstance(error, InvalidHandle):
                unexpected.append(error)
    return unexpected


def _shutdown(node: VerifierNode | None, executor: Executor | None) -> None:
    """Ordered: close the node (no more input, runs cancelled, worker stopped, log finalized), stop the executor
    and wait for its callbacks, destroy the node, then shut the context down."""
    log = ""
    if node is not None:
        aborted = node.close()
        log = node.log_path
        if executor is not None and aborted:  # let the aborted goals send their results
            until = time.monotonic() + 0.2
            while time.monotonic() < until:
                with contextlib.suppress(Exception):
                    executor.spin_once(timeout_sec=0.02)
    if executor is not None:
        executor.shutdown(timeout_sec=0.5)
        for error in join_callbacks(executor):
            print(f"rc_verifier: a callback failed during shutdown: {error!r}", file=sys.stderr)
    if node is not None:
        with contextlib.suppress(Exception):
            node.destroy_node()
        if log:
            print(f"rc_verifier: run log {log}", file=sys.stderr)
    rclpy.try_shutdown()
    with contextlib.suppress(Exception):  # frees the DDS participant (and its /dev/shm files) now, not at GC
        get_default_context().destroy()


def _serve(stop: StopSignals) -> int:
    """Construct the node and spin it in this (the main) thread until a stop signal; then shut down in order."""
    node: VerifierNode | None = None
    executor: Executor | None = None
    code = 0
    try:
        if not stop.is_set():  # a signal during rclpy.init: nothing to start
            node = VerifierNode()
            # One thread: every callback here is short and never blocks (runs go to the worker process, a
            # Verify goal is a coroutine awaiting its Future). rclpy 7.1's MultiThreadedExecutor re-queues
            # tasks still waiting in its pool and spins holding the GIL meanwhile (ros2/rclpy#1452, fixed
            # upstream in #1547 after Jazzy's 7.1): it delayed the input callbacks by up to 2 s, and the
            # latency's p95 went from 640 ms with it to 100 ms without (bench/README.md, node latency).
            executor = SingleThreadedExecutor()
            executor.add_node(node)
            while not stop.is_set() and rclpy.ok():
                executor.spin_once(timeout_sec=SPIN_PERIOD_S)
    except ConfigError as exc:
        print(f"rc_verifier: {exc}", file=sys.stderr)
        code = 2
    except (KeyboardInterrupt, ExternalShutdownException):  # only under handlers other than ours (embedded use)
        pass
    finally:
        deadline = _exit_deadline(SHUTDOWN_DEADLINE_S)
        try:
            _shutdown(node, executor)
        finally:
            deadline.cancel()
    return code


def main(argv: Sequence[str] | None = None) -> int:
    """Entry point (``python -m rc_verifier.ros.node``, ``ros2 run rc_verifier node``): serve until SIGINT/SIGTERM, exit 0.

    Exit codes: 0 after a signal (within 2 s, the MCAP log finalized), 2 for a bad configuration or
    unparsable ROS arguments (one line on stderr), 1 if the shutdown hangs past SHUTDOWN_DEADLINE_S.
    """
    # The environment is the user's: ROS_AUTOMATIC_DISCOVERY_RANGE / ROS_DOMAIN_ID are never changed here
    # (a robot's controller may run on another host). Tests, demos, benches and CI set loopback discovery.
    stop = StopSignals().install()  # before rclpy.init: from here on a signal only sets stop.event
    try:
        try:
            rclpy.init(args=list(argv) if argv is not None else None, signal_handler_options=SignalHandlerOptions.NO)
        except Exception as exc:  # unparsable --ros-args, a missing --params-file: rcl says so, we say it in one line
            first = str(exc).strip().splitlines()[0] if str(exc).strip() else type(exc).__name__
            print(f"rc_verifier: cannot start: {first}", file=sys.stderr)
            return 2
        return _serve(stop)
    finally:
        stop.restore()


def exit_now(code: int) -> NoReturn:
    """End the node process without the interpreter's teardown, once :func:`main` has shut everything down.

    Why: finalizing ~1,500 modules took 0.3 s here, and 2 s with four nodes exiting at once on two
    cores, which broke the 2 s exit promise. Nothing is lost: the log is finalized, the worker is gone,
    the context is shut down; multiprocessing's finalizers still run (they unregister the queues'
    semaphores, else its resource tracker reports them as leaked), the std streams are flushed.
    """
    with contextlib.suppress(Exception):
        multiprocessing.util._exit_function()  # type: ignore[attr-defined]
    for stream in (sys.stdout, sys.stderr):
        with contextlib.suppress(Exception):
            stream.flush()
    os._exit(code)


def run() -> NoReturn:
    """The console script's entry point (colcon's and pip's ``lib/rc_verifier/node``): main, then a fast exit.

    A console script ends with ``sys.exit(main())``, whose interpreter teardown took 1-2 s after SIGINT
    here; :func:`exit_now` keeps the 2 s exit promise for every install path.
    """
    exit_now(main())


if __name__ == "__main__":
    exit_now(main())
