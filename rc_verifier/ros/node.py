"""The rc_verifier node: re-verifies the controller whenever its parameters or the disturbance bounds change.

Inputs: ``~/controller_params`` (ControllerParams) and ``~/disturbance_bounds`` (DisturbanceBounds),
each message a complete statement relative to the configured defaults (names it does not list take
the ``controller.*`` / ``disturbance.*`` parameter values, then the problem's). Every valid message,
and every change of ``problem``/``eps``/``method``/``search``/``budget``/defaults, starts a new run; the newest
input wins: an older run still going is cancelled and its result is never published as current.

Outputs (latched: RELIABLE + TRANSIENT_LOCAL, depth 1): ``~/status`` (VerificationStatus: RUNNING when
a run starts, then its verdict with every number and the witness), ``~/witness_path`` (nav_msgs/Path
of the witness in the problem's plot plane; empty when there is none), ``~/config`` (std_msgs/String,
JSON of the run configuration, ``RunConfig.to_json``; at start-up and on every parameter change,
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

Parameters (``params.py``): problem, problem_file (a YAML problem read at start-up), eps, method,
search (mode: the deprecated alias), budget, controller.names/values, disturbance.names/lower/upper, controller_node, controller_map,
log_dir, frame_id, run_on_start, autostart, cancel_grace, run_timeout, the topic names. Changing
``problem`` alone resets eps and the defaults to the new problem's (pre-set callback). The process
environment (ROS_DOMAIN_ID, ROS_AUTOMATIC_DISCOVERY_RANGE) is used as given: tests and demos set loopback.

Watchdog: a run still working after ``run_timeout`` seconds (default 60, 0 = off) gets the worker
killed and restarted and an ERROR status naming the timeout; the next input is answered normally.

Modules: ``params.py`` (parameters and their validation), ``runs.py`` (run tracking: stale runs, worker
death, watchdog; no rclpy), ``goal.py`` (a Verify goal as a run), ``diagnostics.py``, ``process.py``
(``main``/``run``, signals and the ordered shutdown; re-exported here). This file keeps the wiring.
The run model (``RunConfig``, ``accept``) is ``rc_verifier/runconfig.py``, shared with the replay.
"""

from __future__ import annotations

import contextlib
import math
import os
import threading
import time
from collections.abc import Callable
from typing import Any

from diagnostic_msgs.msg import DiagnosticArray
from nav_msgs.msg import Path
from rc_verifier_msgs.action import Verify
from rc_verifier_msgs.msg import ControllerParams, DisturbanceBounds, VerificationStatus
from rcl_interfaces.msg import SetParametersResult
from rclpy.action import ActionServer, CancelResponse, GoalResponse
from rclpy.action.server import ServerGoalHandle
from rclpy.callback_groups import ReentrantCallbackGroup
from rclpy.context import Context
from rclpy.exceptions import ParameterException
from rclpy.lifecycle import LifecycleNode, LifecycleState, TransitionCallbackReturn
from rclpy.parameter import Parameter
from rclpy.qos import DurabilityPolicy, HistoryPolicy, QoSProfile, ReliabilityPolicy
from rclpy.task import Future
from std_msgs.msg import String

from rc_verifier import __version__
from rc_verifier.core.errors import RCVerifierError
from rc_verifier.core.problem import Problem
from rc_verifier.core.registry import get_problem
from rc_verifier.inputs import Inputs, effective
from rc_verifier.runconfig import CONFIG_SCHEMA, MODE_CHOICES, ConfigError, RunConfig, accept, check_mode
from rc_verifier.status_fields import StatusFields

from . import convert, diagnostics
from .convert import InputFieldError
from .diagnostics import DIAG_LEVEL, NO_VERDICT_LEVEL, NODE_NAME
from .follow import ControllerFollower, FollowError, gain_value, parse_map
from .goal import goal_run
from .mcap_log import RunLog, qos_profile_yaml
from .params import (
    DEFAULT_MODE,
    DEFAULT_RUN_TIMEOUT_S,
    RUN_PARAMS,
    Settings,
    declare_parameters,
    load_problem_file,
    mode_warning,
    param_value,
    problem_defaults,
    settings_from,
)
from .process import SHUTDOWN_DEADLINE_S, SPIN_PERIOD_S, StopSignals, _exit_deadline, _serve, _shutdown, exit_now, join_callbacks, main, run
from .region_gate import RegionGate
from .runs import Ended, Run, RunTracker, Throttle
from .worker import SLOT_GOAL, SLOT_TOPIC, Job, Reply, RunJob, WorkerHandle

__all__ = [
    "CONFIG_SCHEMA",
    "DEFAULT_MODE",
    "DEFAULT_RUN_TIMEOUT_S",
    "DIAG_LEVEL",
    "INPUTS",
    "LATCHED",
    "MODE_CHOICES",
    "NODE_NAME",
    "NO_VERDICT_LEVEL",
    "RUN_PARAMS",
    "SHUTDOWN_DEADLINE_S",
    "SPIN_PERIOD_S",
    "ConfigError",
    "InputFieldError",
    "Inputs",
    "Job",
    "Run",
    "Settings",
    "StopSignals",
    "VerifierNode",
    "_exit_deadline",
    "_serve",
    "_shutdown",
    "check_mode",
    "config_json",
    "effective",
    "exit_now",
    "join_callbacks",
    "load_problem_file",
    "main",
    "run",
    "settings_from",
]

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
#: at shutdown the worker gets this long to quit by itself before it is killed (s)
WORKER_STOP_S = 0.15
#: an adaptive run's anytime RUNNING status (certified fraction so far) at most this often (s)
ANYTIME_PERIOD_S = 0.5


def qos_yaml(qos: QoSProfile) -> str:
    """A profile as the log's ``offered_qos_profiles`` (rosbag2's format): playback then re-latches ~/status."""
    return qos_profile_yaml(qos.history.name, qos.depth, qos.reliability.name, qos.durability.name)


def config_json(settings: RunConfig, *, next_run_id: int, reason: str, starts_run: bool, node: str = "") -> str:
    """The ``~/config`` JSON (kept for callers of the old name): ``RunConfig.to_json``."""
    return settings.to_json(node=node, next_run_id=next_run_id, reason=reason, starts_run=starts_run)


def job_text(config: RunConfig) -> str:
    """A job's configuration JSON: no provenance, so that equal configurations give equal texts (the worker caches by it)."""
    return config.to_json(next_run_id=None, reason="", starts_run=True)


#: methods whose long runs publish RUNNING statuses with their progress (the uniform search answers in one go)
ANYTIME_PROGRESS = ("adaptive", "reach", "auto")
#: auto and reach publish them only once a run has been in flight this long: most of their runs (a gain update
#: the cheap uniform search or a coarse reach decides) end in tens of milliseconds, and get their one RUNNING and
#: their verdict, as before
ANYTIME_AFTER_S = 1.0


def anytime_status(run: Run, fraction: float, segments: int) -> StatusFields:
    """A long run's RUNNING status: how much an adaptive run has certified so far; how far reach (share of X_init
    proven, the current part's time) or auto (across its attempts) has got."""
    method = run.config.run_method
    if method == "adaptive":
        detail = f"running (adaptive): run {run.run_id}, {fraction:.2%} of X_init × U certified so far, {segments} segments"
    else:
        count = "steps" if method == "reach" else "steps or segments"
        detail = f"running ({method}): run {run.run_id}, {fraction:.2%} of the way through, {segments} {count} so far"
    return StatusFields.blank(VerificationStatus.RUNNING, run.problem, detail).replace(
        eps=run.config.eps, method=method, mode=run.config.legacy_mode)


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
        self._settings: RunConfig | None = None  # type: ignore[assignment]  # set by configure
        self._job_config = ""  # job_text(self._settings)
        self._log: RunLog | None = None  # type: ignore[assignment]  # opened by the first configure
        self._worker: WorkerHandle | None = None  # type: ignore[assignment]
        self._action: ActionServer | None = None
        self._follower: ControllerFollower | None = None
        self._file_problem: Problem | None = None
        self._outputs: list[tuple[Callable[[Any], Any], Any]] = []  # (destroy, entity) created by configure
        self._input_subs: list[Any] = []  # created by activate
        self._inputs = Inputs()
        self._params_rx = 0  # every ControllerParams received gets the next seq (bad ones too)
        self._bounds_rx = 0
        self._tracker = RunTracker(log=self._log_line)
        self._last_status: VerificationStatus | None = None
        self._last_verdict: VerificationStatus | None = None  # last run that ended in a verdict
        self._last_outcome: VerificationStatus | None = None  # last topic run's final status: verdict or run error
        self._last_duration = math.nan
        self._progress = (0.0, 0)
        self._anytime = Throttle(ANYTIME_PERIOD_S)
        self._activations = 0
        self._mode_warned = ""
        self._region: RegionGate | None = None  # the region_file's map, loaded at configure
        self._region_error = ""  # why the region_file was not loaded (diagnostics)
        self._region_answered: dict[int, str] = {}  # run id -> the map's answer, until the fresh run ends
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
            declare_parameters(self, self._lookup, self._set_file_problem)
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

    def _set_file_problem(self, problem: Problem | None) -> None:
        self._file_problem = problem

    def _log_line(self, level: str, text: str) -> None:
        getattr(self.get_logger(), level)(text)

    # ------------------------------------------------------------------------- read-only views

    @property
    def lifecycle_state(self) -> str:
        """'unconfigured', 'inactive', 'active' or 'finalized' (the primary state's label)."""
        return str(self._state_machine.current_state[1])

    @property
    def active_run(self) -> int | None:
        """The run id the worker says it is working on (None when idle)."""
        return self._tracker.active

    @property
    def counts(self) -> dict[str, int]:
        """The node's counters (as in its diagnostics and its log's summary): a copy."""
        with self._lock:
            return dict(self._tracker.counts)

    @property
    def settings(self) -> RunConfig | None:
        """The current run configuration (None while unconfigured)."""
        return self._settings

    @property
    def log_path(self) -> str:
        return self._log.path if self._log is not None else ""

    @property
    def worker(self) -> WorkerHandle | None:
        """The worker process handle; None while unconfigured."""
        return self._worker

    # ------------------------------------------------------------------------------- lifecycle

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

    def _use_settings(self, settings: RunConfig) -> None:
        """Make ``settings`` current: the jobs' configuration text and what a restarted worker prepares follow it."""
        self._settings = settings
        self._job_config = job_text(settings)
        if self._worker is not None:
            self._worker.warm = self._job_config
        warning = mode_warning(self._param_values())
        if warning and warning != self._mode_warned:  # one line per value of the deprecated parameter
            self.get_logger().warning(warning)
        self._mode_warned = warning

    def _configure(self) -> None:
        """Validate the parameters into settings, open the log (once per node run), start the worker, create the outputs."""
        with self._lock:
            if self._closed:
                raise ConfigError("the node is shutting down")
            settings = settings_from(self._param_values(), self._lookup)  # ConfigError: the caller reports it
            if self._param("controller_node"):
                self._controller_map(settings.problem)
            self._use_settings(settings)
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
            self._load_region_map(self._param("region_file"))
            # The topic callbacks, timers and the guard condition stay in the node's default (mutually exclusive)
            # group: under the single-threaded executor main() uses, a group of their own changed nothing.
            # The worker's reply pump wakes the executor through this guard condition: no polling delay.
            self._wake = self._own(self.create_guard_condition(self._poll), self.destroy_guard_condition)
            # prepares the configured problem before the first input (a restart prepares the current settings)
            self._worker = WorkerHandle(self._job_config, notify=self._wake.trigger)
            # Verify goals need a reentrant group: an execute callback is a coroutine that holds its group until
            # it returns, and it awaits the worker for the whole run; in a mutually exclusive group a second goal
            # (which preempts the first) could not even start, nor could the lifecycle and parameter services.
            self._goal_group = ReentrantCallbackGroup()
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
            self._own(self.create_timer(CHECK_PERIOD_S, self._poll), timer)  # stale runs, a lost wake-up
            self._own(self.create_timer(1.0, self._publish_diagnostics), timer)
            self._configured = True

    def _activate(self) -> None:
        """Subscribe to the inputs (and follow the controller), then verify the current configuration (run_on_start)."""
        with self._lock:
            if self._closed or not self._configured:
                raise ConfigError("the node is not configured")
            assert self._settings is not None
            self._input_subs = [
                self.create_subscription(ControllerParams, self._params_topic, self._on_params, INPUTS),
                self.create_subscription(DisturbanceBounds, self._bounds_topic, self._on_bounds, INPUTS),
            ]
            controller = str(self._param("controller_node") or "")
            if controller:
                self._follower = ControllerFollower(
                    self, controller, self._controller_map(self._settings.problem), self._on_followed, on_state=self._publish_diagnostics
                )
            self._serving = True
            self._activations += 1
            reason = "start-up" if self._activations == 1 else "activated"
            # following a controller, the first run is for its gains (read when it appears), never for the defaults:
            # a start-up verdict on defaults would look like a verdict on the controller that is running
            start = bool(self._param("run_on_start")) and self._follower is None
            self._log_config(reason, starts_run=start)
            if start:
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
            pending = self._tracker.runs.get(self._worker.wanted(SLOT_TOPIC))
            if pending is not None and pending.done is None:
                self._worker.cancel(SLOT_TOPIC)
                fields = StatusFields.blank(
                    VerificationStatus.UNKNOWN, pending.problem, f"paused (deactivated): run {pending.run_id} was cancelled; {self._kept()}"
                )
                self._publish_status(self._message(fields, pending))

    def _cleanup(self) -> None:
        """Back to unconfigured: stop the worker (pending goals answered ERROR), remove the outputs."""
        with self._lock:
            self._serving = False
            self._configured = False
            goals = self._tracker.clear()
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
        for goal in goals:
            if not goal.done.done():
                goal.done.set_result(Reply("error", goal.run_id, SLOT_GOAL, error="the node was cleaned up (lifecycle)"))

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

    def _lookup(self, name: str) -> Problem:
        """A problem by name: the problem file's (a fresh copy), else the registry's."""
        file_problem = self._file_problem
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
        return param_value(self, name)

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
        return list(params) + [p for name, p in problem_defaults(problem).items() if name not in changed]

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
            self._use_settings(settings_from(self._param_values(), self._lookup))
            assert self._settings is not None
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
        assert s is not None and self._log is not None
        following = self._tracker.next_run + 1
        msg = String(data=s.to_json(node=self.get_fully_qualified_name(), next_run_id=following, reason=reason, starts_run=starts_run))
        self._publish(self._config_pub, msg)
        self._log.write(self._config_pub.topic_name, msg)
        self._log.metadata("rc_verifier.problem", s.metadata(self._inputs, next_run_id=following))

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
        assert self._log is not None and self._settings is not None
        self._log.write(self._params_topic, msg, stamp)
        try:
            # followed (``source``): none of its gains set means the defaults
            inputs = accept(
                self._settings, self._inputs, param_names=msg.names, param_values=msg.values, params_at=(seq, stamp), empty_params_ok=bool(source)
            )
        except RCVerifierError as exc:
            self._reject(RCVerifierError(f"{source}: {exc}") if source else exc, params=(seq, stamp))
            return
        self._inputs = inputs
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
            assert self._log is not None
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
            assert self._log is not None and self._settings is not None
            self._bounds_rx += 1
            seq, stamp = self._bounds_rx, convert.ns_from_stamp(msg.header.stamp)
            self._log.write(self._bounds_topic, msg, stamp)
            try:
                inputs = accept(self._settings, self._inputs, input_names=msg.names, lower=msg.lower, upper=msg.upper, bounds_at=(seq, stamp))
            except RCVerifierError as exc:
                self._reject(exc, bounds=(seq, stamp))
                return
            self._inputs = inputs
            self._start_run(f"DisturbanceBounds #{seq}")

    def _reject(self, exc: Exception, *, params: tuple[int, int] | None = None, bounds: tuple[int, int] | None = None) -> None:
        """ERROR status for a bad message: it names the field; inputs, runs and the last verdict stay as they were."""
        assert self._settings is not None
        self._tracker.counts["input_errors"] += 1
        i = self._inputs
        kept = f"input ignored; still using ControllerParams #{i.params_seq} and DisturbanceBounds #{i.bounds_seq}"
        last = self._last_verdict
        if last is not None:
            kept += f"; last verdict: {last.verdict_label} (run {last.run_id}): {last.detail}"
        answered = Inputs(
            i.params,
            params[0] if params else i.params_seq,
            params[1] if params else i.params_stamp,
            i.bounds,
            bounds[0] if bounds else i.bounds_seq,
            bounds[1] if bounds else i.bounds_stamp,
        )
        fields = StatusFields.blank(VerificationStatus.ERROR, self._settings.problem.name, f"{exc}; {kept}")
        self.get_logger().warning(str(exc))
        self._publish_status(self._message(fields, None, config=self._settings, inputs=answered, run_id=0))

    # ------------------------------------------------------------------------------------ runs

    def _new_run(self, run_id: int, slot: int, config: RunConfig, inputs: Inputs, reason: str, **goal: Any) -> Run:
        text = self._job_config if config is self._settings else job_text(config)
        return Run(RunJob(run_id, text, inputs, slot), config, inputs, reason, **goal)

    def _start_run(self, reason: str) -> None:
        """Submit a run of the current settings and inputs; the previous topic run goes stale."""
        with self._lock:
            if self._closed or not self._serving or self._worker is None:
                return
            assert self._settings is not None
            run = self._new_run(self._tracker.new_run_id(), SLOT_TOPIC, self._settings, self._inputs, reason)
            self._tracker.submit(self._worker, run)
            self._progress = (0.0, 0)
            fields = StatusFields.blank(VerificationStatus.RUNNING, run.problem, f"running ({reason}): run {run.run_id}")
            fields = fields.replace(eps=run.config.eps, method=run.config.run_method, mode=run.config.legacy_mode)
            self._publish_status(self._message(fields, run))
            self._answer_from_region_map(run)

    def _load_region_map(self, path: str) -> None:
        """The region_file's map (once per configure); a bad file is one error line, and the node runs without it."""
        self._region, self._region_error = None, ""
        if not path:
            return
        try:
            self._region = RegionGate(path)
        except RCVerifierError as exc:
            self._region_error = str(exc)
            self.get_logger().error(f"{exc}; every input is verified by a fresh run")
            return
        self.get_logger().info(f"region map {path}: {self._region.verified} verified boxes of problem {self._region.problem!r}")

    def _answer_from_region_map(self, run: Run) -> None:
        """A VERIFIED status at once when a verified box of the region map covers the run's input (the run confirms it)."""
        if self._region is None:
            return
        config = run.config
        params, names, lower, upper = effective(config, run.inputs)
        hit = self._region.lookup(
            config.problem.name, config.problem.config, config.eps, params, {n: [a, b] for n, a, b in zip(names, lower, upper)}
        )
        if hit is None:
            return
        self._tracker.counts["region_answers"] += 1
        self._region_answered = {k: v for k, v in self._region_answered.items() if k in self._tracker.runs}
        self._region_answered[run.run_id] = hit.detail()
        detail = f"verified from the region map: {hit.detail()}; run {run.run_id} confirms it with a fresh verification"
        fields = StatusFields.blank(VerificationStatus.VERIFIED, run.problem, detail).replace(
            eps=config.eps, method=str(hit.box.get("method") or "region"), mode=config.legacy_mode
        )
        self._publish_status(self._message(fields, run))

    def _message(
        self,
        fields: StatusFields,
        run: Run | None,
        *,
        config: RunConfig | None = None,
        inputs: Inputs | None = None,
        run_id: int | None = None,
    ) -> VerificationStatus:
        """The status message: the run id, the inputs' seqs and stamps, (where the result has none) the run's inputs, a stamp."""
        config = config or (run.config if run is not None else self._settings)
        inputs = inputs if inputs is not None else run.inputs if run is not None else Inputs()
        assert config is not None and self._log is not None
        params, names, lower, upper = effective(config, inputs)
        ident = run_id if run_id is not None else run.run_id if run is not None else 0
        fields = fields.for_run(ident, inputs, params=params, input_names=names, lower=lower, upper=upper)
        if self._log.error:
            fields = fields.replace(detail=f"{fields.detail} [run log error: {self._log.error}]")
        return convert.status_msg(fields, self.get_clock().now().to_msg())

    def _status_for(self, run: Run, reply: Reply) -> VerificationStatus:
        if reply.kind == "result" and reply.status is not None:
            fields = reply.status
        else:
            text = f"run {run.run_id} was cancelled" if reply.kind == "cancelled" else reply.error or "run failed"
            fields = StatusFields.blank(VerificationStatus.ERROR, run.problem, text).replace(
                eps=run.config.eps, method=run.config.run_method, mode=run.config.legacy_mode
            )
            if reply.kind != "cancelled":
                fields = fields.replace(compute_time=reply.wall_time)
        return self._message(fields, run)

    def _poll(self) -> None:
        """Guard condition / timer: handle the worker's replies, notice its death or a stale run that does not stop."""
        finished: list[Ended] = []
        with self._lock:
            worker = self._worker
            if self._closed or worker is None:
                return
            alive = worker.alive()  # before polling: a dead worker's last replies are read first
            for reply in worker.poll():
                if reply.kind == "ready":
                    self._worker_ready(reply.info)
                    continue
                event = self._tracker.handle(worker, reply)
                if isinstance(event, Ended):
                    finished.append(event)
                elif event is not None and reply.kind == "progress":
                    self._on_progress(event, reply)
            finished += self._tracker.check(
                worker, alive=alive, cancel_grace=float(self._param("cancel_grace")), run_timeout=float(self._param("run_timeout") or 0.0)
            )
            goals = [e for e in finished if e.run.done is not None]
            for ended in finished:
                if ended.run.done is None:
                    self._finish(ended.run, ended.reply)
        for ended in goals:  # outside the lock: completing a future may run a goal's coroutine
            if not ended.run.done.done():
                ended.run.done.set_result(ended.reply)

    def _worker_ready(self, info: dict[str, Any]) -> None:
        self.get_logger().info(f"worker ready (pid {info.get('pid')}, warm-up {float(info.get('warm_up_s', 0.0)):.2f} s)")
        if info.get("warm_up_error"):
            self.get_logger().warning(f"worker warm-up failed (the runs prepare themselves): {info['warm_up_error']}")
        if info.get("rclpy_loaded"):
            self.get_logger().warning("the worker process loaded rclpy; it must not (see worker.py)")

    def _on_progress(self, run: Run, reply: Reply) -> None:
        assert self._worker is not None
        if run.goal is not None:
            feedback = Verify.Feedback(stage="searching", fraction=reply.fraction, segments=reply.segments)
            with contextlib.suppress(Exception):  # a goal that just ended takes no feedback
                run.goal.publish_feedback(feedback)
        elif run.run_id == self._worker.wanted(SLOT_TOPIC):
            self._progress = (reply.fraction, reply.segments)
            method = run.config.run_method
            long_enough = method == "adaptive" or (
                run.started is not None and self._tracker.clock() - run.started >= ANYTIME_AFTER_S)
            if method in ANYTIME_PROGRESS and long_enough and self._anytime.ready():
                self._publish_status(self._message(anytime_status(run, reply.fraction, reply.segments), run))

    def _finish(self, run: Run, reply: Reply) -> None:
        """Publish the verdict (or the run's error) of the current topic run, its witness and diagnostics."""
        assert self._settings is not None
        msg = self._status_for(run, reply)
        self._last_duration = reply.wall_time
        self._last_outcome = msg
        witness = None
        if reply.kind == "result" and reply.status is not None:
            self._last_verdict = msg
            witness = reply.status.witness.as_dict() if reply.status.witness is not None else None
        answered = self._region_answered.pop(run.run_id, None)
        if answered is not None and msg.verdict != VerificationStatus.VERIFIED:
            self.get_logger().error(
                f"run {run.run_id}: the fresh run says {msg.verdict_label} where the region map answered VERIFIED ({answered}); "
                "the map does not hold for this input"
            )
        plot_xy, frame = self._settings.problem.plot_xy, self._param("frame_id")
        self._publish_status(msg, path=lambda: convert.witness_path(witness, plot_xy, frame, msg.header.stamp))

    # ---------------------------------------------------------------------------------- output

    def _publish_status(self, msg: VerificationStatus, path: Callable[[], Path] | None = None) -> None:
        """Publish and log a status first (latency), then its witness path (built only now), then the diagnostics."""
        assert self._log is not None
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
            active = self._tracker.runs.get(self._tracker.active) if self._tracker.active is not None else None
            level, summary = diagnostics.verdict_level_and_summary(st, self._last_outcome)
            if self._configured and not self._serving:
                summary = f"{self.lifecycle_state} (lifecycle): inputs are not taken; {summary}"
            s, i = self._settings, self._inputs
            assert s is not None and self._log is not None
            values = {
                "verdict": st.verdict_label if st else "NONE",
                "run_id": str(st.run_id if st else 0),
                "problem": s.problem.name,
                "eps": f"{s.eps:g}",
                "method": s.run_method,
                "search": s.run_search,
                "mode": s.legacy_mode,
                "budget": f"{s.budget:g}",
                "params_seq": str(i.params_seq),
                "bounds_seq": str(i.bounds_seq),
                "last_run_duration_s": f"{self._last_duration:.4f}",
                "progress": f"{self._progress[0]:.3f} ({self._progress[1]} segments)",
                "running_for_s": f"{time.monotonic() - active.started:.2f}" if active and active.started else "",
                "last_verdict": f"{self._last_verdict.verdict_label} (run {self._last_verdict.run_id})" if self._last_verdict else "none",
                "lifecycle": self.lifecycle_state,
                "worker_pid": str(self._worker.pid) if self._worker is not None else "",
                "worker_restarts": str(self._worker.restarts) if self._worker is not None else "",
                "log": self._log.status,
                "region_map": self._region_error or (f"{self._region.file} ({self._region.verified} verified boxes)" if self._region else ""),
                **{k: str(v) for k, v in self._tracker.counts.items()},
            }
            name = s.problem.name
            statuses = [
                diagnostics.status(level, "verification", name, summary, values),
                diagnostics.log_status(name, self._log.error, self._log.status, self._log.path, self._log.messages),
            ]
            if self._follower is not None:
                statuses.append(diagnostics.follow_status(self._follower, name))
            stamp = self.get_clock().now().to_msg()
        return diagnostics.array(statuses, stamp)

    def _publish_diagnostics(self) -> None:
        if not self._closed and self._configured:
            self._publish(self._diag_pub, self.diagnostics())

    # ---------------------------------------------------------------------------- Verify action

    def _on_goal(self, goal: Verify.Goal) -> GoalResponse:
        # a bad goal gets an ERROR result naming the field, not a bare rejection; a paused node says so in it too
        return GoalResponse.ACCEPT

    def _on_cancel(self, goal_handle: ServerGoalHandle) -> CancelResponse:
        with self._lock:
            if self._worker is not None:
                for pending in self._tracker.runs.values():
                    if pending.goal is goal_handle and self._worker.wanted(SLOT_GOAL) == pending.run_id:
                        self._worker.cancel(SLOT_GOAL)
        return CancelResponse.ACCEPT

    async def _execute_goal(self, goal_handle: ServerGoalHandle) -> Verify.Result:
        """Run the goal in the worker (a newer goal preempts it) and return its final status."""
        done: Future = Future()
        with self._lock:
            self._tracker.counts["goals"] += 1
            run_id = self._tracker.new_run_id()
            try:
                if self._closed or not self._serving or self._worker is None or self._settings is None:
                    raise RCVerifierError("the node is shutting down" if self._closed else f"the node is {self.lifecycle_state}, not active")
                config, inputs = goal_run(self._settings, self._inputs, goal_handle.request, self._lookup)
            except RCVerifierError as exc:
                problem = goal_handle.request.problem or (self._settings.problem.name if self._settings is not None else "")
                msg = self._message(StatusFields.blank(VerificationStatus.ERROR, problem, str(exc)), None, inputs=Inputs(), run_id=run_id)
                assert self._log is not None
                self._log.write(self._goal_topic, msg, convert.ns_from_stamp(msg.header.stamp))
                goal_handle.abort()
                return Verify.Result(status=msg)
            run = self._new_run(run_id, SLOT_GOAL, config, inputs, "Verify goal", goal=goal_handle, done=done)
            self._tracker.submit(self._worker, run)
        goal_handle.publish_feedback(Verify.Feedback(stage="queued", fraction=0.0, segments=0))
        reply: Reply = await done
        with self._lock:
            msg = self._status_for(run, reply)
            assert self._log is not None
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
            pending = [(r.done, r.run_id) for r in self._tracker.runs.values() if r.done is not None]
            # cancels both slots and asks it to quit: an idle worker is gone in under 0.1 s; one mid-run is killed
            # then (its work is moot now, and a graceful exit mid-run took up to 0.9 s on a loaded machine)
            if self._worker is not None:
                self._worker.stop(timeout=WORKER_STOP_S)
            if self._log is not None:
                self._log.metadata("rc_verifier.summary", {k: str(v) for k, v in self._tracker.counts.items()})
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


if __name__ == "__main__":
    exit_now(main())
