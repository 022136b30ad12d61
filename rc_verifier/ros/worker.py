"""The verification worker: one persistent process that runs the engine, so the node never blocks on it.

Why a process: a run is CPU-bound numpy/Python for up to seconds, which would starve the executor's
threads (GIL) and could not be stopped from outside. Why 'spawn': fork() after DDS threads exist can
hang, and the child must not load rclpy (this module imports nothing from ROS; see ``_bare_main``).

Protocol: the node puts :class:`RunJob` on the job queue and sets the job's slot of ``wanted`` (a
``multiprocessing.Value`` per slot) to the job's run_id; a run whose slot no longer holds its run_id
is stale and cancels itself the next time the engine calls the cancel hook. The worker answers with
:class:`Reply` records (ready, started, progress, result, error, cancelled) on the reply queue; a
result carries the typed :class:`~rc_verifier.core.result.VerificationResult` and the
:class:`~rc_verifier.status_fields.StatusFields` computed from it here, off the node's executor.

A job is the run's configuration as ``RunConfig`` JSON (a Problem does not pickle; the JSON carries a
problem file's definition too) plus the :class:`~rc_verifier.inputs.Inputs`: the worker applies the
same :func:`~rc_verifier.inputs.effective` rule as the node and the replay. At start-up the worker
prepares the node's configured problem (``core/warmup.py``) before it answers 'ready', so that the
first input pays no warm-up (and its run, whose preparation was not cancellable, can be cancelled).
"""

from __future__ import annotations

import contextlib
import json
import multiprocessing as mp
import os
import queue
import signal
import sys
import threading
import time
import traceback
import types
import warnings
from collections.abc import Callable, Iterator
from dataclasses import dataclass, field
from multiprocessing.sharedctypes import Synchronized
from typing import TYPE_CHECKING, Any

from rc_verifier.inputs import Inputs

if TYPE_CHECKING:
    from rc_verifier.core.result import VerificationResult
    from rc_verifier.runconfig import RunConfig
    from rc_verifier.status_fields import StatusFields

#: slot of ``wanted`` for runs driven by the topics (latest input wins)
SLOT_TOPIC = 0
#: slot of ``wanted`` for runs of Verify action goals (the latest accepted goal wins)
SLOT_GOAL = 1
SLOTS = (SLOT_TOPIC, SLOT_GOAL)
#: no run is wanted in a slot (run ids start at 1)
NO_RUN = 0
#: the worker sends at most this many progress replies per second (a queue put costs a pickle)
PROGRESS_RATE_HZ = 10.0
#: how often an idle worker checks that its parent still lives (it must not outlive a SIGKILLed node)
PARENT_CHECK_S = 0.5
#: how often the reply pump checks that the worker still lives while no reply comes
PUMP_TIMEOUT_S = 0.1
#: configurations the worker keeps parsed (by their JSON): the node's current one and a goal's or two
CONFIG_CACHE = 4


@dataclass(frozen=True)
class RunJob:
    """One run to do: the configuration (``RunConfig.to_json``) and the inputs in effect."""

    run_id: int
    config: str
    inputs: Inputs = field(default_factory=Inputs)
    slot: int = SLOT_TOPIC

    @property
    def problem(self) -> str:
        """The problem's name (for error texts; parses the JSON: not for hot paths)."""
        with contextlib.suppress(Exception):
            return str(json.loads(self.config)["problem"])
        return "?"


@dataclass(frozen=True)
class Job:
    """Deprecated: the old flat job (effective params and box, ``mode``); :meth:`WorkerHandle.submit` converts it."""

    run_id: int
    problem: str
    params: dict[str, float]
    input_names: list[str]
    lower: list[float]
    upper: list[float]
    eps: float | None
    mode: str | None
    budget: float
    slot: int = SLOT_TOPIC
    config: dict[str, Any] | None = None  # a problem file's mapping; None: registered ``problem``

    def run_job(self) -> RunJob:
        """The same run as a RunJob (its effective params and box become the configuration's defaults)."""
        from rc_verifier.core.problem_file import problem_from_config
        from rc_verifier.core.registry import get_problem
        from rc_verifier.core.spec_bounds import default_eps
        from rc_verifier.runconfig import RunConfig

        problem = get_problem(self.problem) if self.config is None else problem_from_config(self.config, f"job {self.run_id}")
        eps = self.eps if self.eps is not None else default_eps(problem)[0]
        bounds = {n: (float(lo), float(hi)) for n, lo, hi in zip(self.input_names, self.lower, self.upper)}
        config = RunConfig.from_mode(problem, eps, self.mode or "", self.budget, self.params, bounds)
        return RunJob(self.run_id, config.to_json(next_run_id=None, reason="job", starts_run=True), Inputs(), self.slot)


@dataclass(frozen=True)
class Reply:
    """What the worker sends back; ``kind`` says which fields mean something."""

    kind: str  # 'ready' | 'started' | 'progress' | 'result' | 'error' | 'cancelled'
    run_id: int = NO_RUN
    slot: int = SLOT_TOPIC
    result: VerificationResult | None = None  # for 'result'
    status: StatusFields | None = None  # for 'result': the VerificationStatus fields of ``result``
    error: str = ""  # for 'error': names the problem and the bad input
    fraction: float = 0.0
    segments: int = 0
    wall_time: float = 0.0
    info: dict[str, Any] = field(default_factory=dict)  # for 'ready': pid, modules loaded, warm_up_s, warm_up_error


# ---------------------------------------------------------------------------------------- child side


def _parent_alive() -> bool:
    parent = mp.parent_process()
    return parent is None or parent.is_alive()


#: configurations parsed in this worker, by their JSON (parsing a problem file's definition compiles it)
_CONFIGS: dict[str, RunConfig] = {}


def config_of(text: str) -> RunConfig:
    """The RunConfig of a job's JSON, parsed once (the registered problem when the definition is its own)."""
    from rc_verifier.runconfig import RunConfig

    config = _CONFIGS.get(text)
    if config is None:
        config, _ = RunConfig.from_json(text)
        if len(_CONFIGS) >= CONFIG_CACHE:
            _CONFIGS.clear()
        _CONFIGS[text] = config
    return config


def run_job(job: RunJob, cancel: Callable[[], bool], progress: Callable[[float, int], None]) -> VerificationResult:
    """Build the run of ``job`` and verify it; engine errors propagate (the caller words them)."""
    from rc_verifier.core.auto import ANYTIME_LIMIT_S, ANYTIME_MODES
    from rc_verifier.core.verify import verify
    from rc_verifier.inputs import effective

    config = config_of(job.config)
    params, names, lower, upper = effective(config, job.inputs)
    problem = config.problem.with_params(params)
    if names:
        problem = problem.with_input_box(lower, upper, names)
    time_limit = ANYTIME_LIMIT_S if config.run_method in ANYTIME_MODES else None
    return verify(problem, config.eps, config.method_object(), cancel=cancel, progress=progress, time_limit=time_limit)


def warm_up(warm: str) -> dict[str, Any]:
    """Prepare the node's configured problem (a RunConfig JSON, or a registered problem's name); what it took.

    Why: the first run of a fresh process built its per-dynamics helpers, imported the integrators and
    prepared its bounds itself (about 5 s on a loaded 2-core machine for lane-keeping), none of it
    cancellable: a stale first run then blocked newer input for seconds. ``core/warmup.py`` does it once.
    compile=False: only kernels already in the disk cache are loaded (a cold cache's 5-20 s compile is
    left to the runs that want it). An optimisation only: never raises, verdicts never depend on it.
    """
    started = time.perf_counter()
    try:
        from rc_verifier.core.warmup import warm_up as prepare

        if warm.lstrip().startswith("{"):
            from rc_verifier.inputs import effective

            config = config_of(warm)
            params, names, lower, upper = effective(config, Inputs())  # the problem of a run on the defaults
            problem = config.problem.with_params(params)
            if names:
                problem = problem.with_input_box(lower, upper, names)
            prepare(problem, eps=config.eps, mode=config.run_search or None, compile=False)
        else:
            from rc_verifier.core.registry import get_problem

            prepare(get_problem(warm), compile=False)
    except Exception as exc:
        return {"warm_up_s": time.perf_counter() - started, "warm_up_error": f"{type(exc).__name__}: {exc}"}
    return {"warm_up_s": time.perf_counter() - started, "warm_up_error": ""}


class _ProgressSender:
    """The engine's progress hook: forwards at most PROGRESS_RATE_HZ replies a second, and the last one."""

    def __init__(self, replies: Any, job: RunJob) -> None:
        self._replies, self._job, self._last = replies, job, 0.0

    def __call__(self, fraction: float, segments: int) -> None:
        now = time.perf_counter()
        if now - self._last >= 1.0 / PROGRESS_RATE_HZ or fraction >= 1.0:
            self._last = now
            self._replies.put(
                Reply("progress", self._job.run_id, self._job.slot, fraction=float(fraction), segments=int(segments))
            )


def worker_main(jobs: Any, replies: Any, wanted: tuple[Synchronized, ...], warm: str | None) -> None:
    """Process entry: warm up the engine, then answer jobs until a ``None`` job or the parent dies."""
    from rc_verifier.core.errors import Cancelled, RCVerifierError
    from rc_verifier.status_fields import StatusFields

    # Ctrl-C reaches the whole process group: the node decides when the worker stops, not the terminal
    signal.signal(signal.SIGINT, signal.SIG_IGN)
    # the warm-up comes before 'ready' and before any job: a job sent meanwhile waits for it (it would have done the
    # same preparation itself, uncancellable), and no run shares the CPU with it
    info: dict[str, Any] = {"pid": os.getpid(), **(warm_up(warm) if warm else {})}
    info["rclpy_loaded"] = "rclpy" in sys.modules
    replies.put(Reply("ready", info=info))
    while True:
        try:
            job = jobs.get(timeout=PARENT_CHECK_S)
        except queue.Empty:
            if not _parent_alive():
                return
            continue
        if job is None:
            return
        slot = wanted[job.slot]
        if slot.value != job.run_id:  # superseded while it waited in the queue
            replies.put(Reply("cancelled", job.run_id, job.slot))
            continue
        started = time.perf_counter()
        replies.put(Reply("started", job.run_id, job.slot))

        def cancel(slot: Synchronized = slot, run_id: int = job.run_id) -> bool:
            return slot.value != run_id or not _parent_alive()

        try:
            result = run_job(job, cancel, _ProgressSender(replies, job))
            status = StatusFields.from_result(result)
        except Cancelled:
            replies.put(Reply("cancelled", job.run_id, job.slot, wall_time=time.perf_counter() - started))
        except RCVerifierError as exc:
            text = f"problem {job.problem!r}: {type(exc).__name__}: {exc}"
            replies.put(Reply("error", job.run_id, job.slot, error=text, wall_time=time.perf_counter() - started))
        except Exception as exc:  # an engine bug must not take the worker down: report it, go on
            where = traceback.extract_tb(exc.__traceback__)[-1]
            text = (
                f"problem {job.problem!r}: internal error {type(exc).__name__}: {exc} "
                f"(at {os.path.basename(where.filename)}:{where.lineno})"
            )
            replies.put(Reply("error", job.run_id, job.slot, error=text, wall_time=time.perf_counter() - started))
        else:
            took = time.perf_counter() - started
            replies.put(Reply("result", job.run_id, job.slot, result=result, status=status, wall_time=took))


# --------------------------------------------------------------------------------------- parent side


@contextlib.contextmanager
def _bare_main() -> Iterator[None]:
    """Hide the parent's ``__main__`` while spawning.

    'spawn' re-imports the parent's main module in the child (``python -m rc_verifier.ros.node`` or a
    script that imports rclpy), which would load rclpy there; a bare module has nothing to re-import.
    """
    saved = sys.modules.get("__main__")
    sys.modules["__main__"] = types.ModuleType("__main__")
    try:
        yield
    finally:
        if saved is not None:
            sys.modules["__main__"] = saved


class WorkerHandle:
    """The node's handle on the worker process: submit, cancel, poll replies, notice death, restart.

    With ``notify``, a pump thread blocks on the reply queue and calls ``notify()`` (e.g. a guard
    condition's ``trigger``) whenever replies arrive or the process has died, so the node reacts at
    once instead of polling; :meth:`poll` then drains what the pump collected.
    """

    def __init__(self, warm: str | None = None, notify: Callable[[], None] | None = None) -> None:
        """``warm``: what the worker prepares at start-up (and at each restart): a RunConfig JSON or a problem name."""
        self._ctx = mp.get_context("spawn")
        self.warm = warm  # public: the node updates it when its settings change
        self._notify = notify
        self.restarts = 0
        self.pid: int | None = None
        self.info: dict[str, Any] = {}
        self._inbox: queue.SimpleQueue[Reply] = queue.SimpleQueue()
        self._pump: threading.Thread | None = None
        self._pump_stop = threading.Event()
        self._start()

    def _start(self) -> None:
        # fresh queues and values each time: a SIGKILLed child may die holding a queue's lock
        self._jobs = self._ctx.Queue()
        self._replies = self._ctx.Queue()
        self._wanted = tuple(self._ctx.Value("Q", NO_RUN) for _ in SLOTS)
        self._process = self._ctx.Process(
            target=worker_main,
            args=(self._jobs, self._replies, self._wanted, self.warm),
            name="rc_verifier-worker",
            daemon=True,
        )
        with _bare_main():
            self._process.start()
        self.pid = self._process.pid
        self.ready = False
        if self._notify is not None:
            self._pump_stop = threading.Event()
            self._pump = threading.Thread(
                target=self._pump_replies,
                args=(self._replies, self._process, self._pump_stop),
                name="rc_verifier-replies",
                daemon=True,
            )
            self._pump.start()

    def _pump_replies(self, replies: Any, process: Any, stop: threading.Event) -> None:
        """Thread: move replies into the inbox and notify; notify once more when the process is gone."""
        while not stop.is_set():
            try:
                reply = replies.get(timeout=PUMP_TIMEOUT_S)
            except queue.Empty:
                if process.is_alive():
                    continue
                reply = None
            except (EOFError, OSError, ValueError):  # closed by a restart, or a record torn by a kill
                reply = None
            if reply is not None:
                self._inbox.put(reply)
            if not stop.is_set():
                with contextlib.suppress(Exception):  # the node may be gone already
                    assert self._notify is not None
                    self._notify()
            if reply is None:
                return

    @property
    def sentinel(self) -> int:
        return self._process.sentinel

    def submit(self, job: RunJob | Job) -> None:
        """Queue ``job`` and make it the wanted run of its slot (an older run there goes stale)."""
        if isinstance(job, Job):
            warnings.warn("worker.Job is deprecated; submit a RunJob", DeprecationWarning, stacklevel=2)
            job = job.run_job()
        self._wanted[job.slot].value = job.run_id
        self._jobs.put(job)

    def cancel(self, slot: int) -> None:
        """Make the run in ``slot`` stale without starting another."""
        self._wanted[slot].value = NO_RUN

    def wanted(self, slot: int) -> int:
        return int(self._wanted[slot].value)

    def poll(self) -> list[Reply]:
        """Every reply that has arrived; never blocks. Once the process is dead this includes its last words."""
        sources: list[Any] = [self._inbox] if self._pump is not None else []
        if self._pump is None or not self._process.is_alive():
            sources.append(self._replies)  # what the pump has not moved yet
        out: list[Reply] = []
        for source in sources:
            while True:
                try:
                    reply = source.get_nowait()
                except queue.Empty:
                    break
                except (EOFError, OSError, ValueError):  # a child killed mid-put leaves a torn record
                    break
                if reply.kind == "ready":
                    self.ready = True
                    self.info = dict(reply.info)
                out.append(reply)
        return out

    def alive(self) -> bool:
        return self._process.is_alive()

    @property
    def exitcode(self) -> int | None:
        return self._process.exitcode

    def restart(self) -> None:
        """Replace a dead (or hung) worker by a fresh one."""
        self._kill()
        self.restarts += 1
        self._start()

    def _kill(self) -> None:
        self._pump_stop.set()
        if self._process.is_alive():
            self._process.kill()
        self._process.join(timeout=1.0)
        if self._pump is not None and self._pump is not threading.current_thread():
            self._pump.join(timeout=2 * PUMP_TIMEOUT_S)
        self._pump = None
        while True:  # replies of the old process that the pump collected are stale now
            try:
                self._inbox.get_nowait()
            except queue.Empty:
                break
        for q in (self._jobs, self._replies):
            q.cancel_join_thread()  # do not wait at exit to flush into a dead pipe
            q.close()

    def stop(self, timeout: float = 1.0) -> None:
        """Stop the worker: cancel what runs, ask it to quit, kill it if it does not within ``timeout``."""
        self._pump_stop.set()  # no more wake-ups: the node is going away
        for slot in SLOTS:
            self.cancel(slot)
        with contextlib.suppress(Exception):
            self._jobs.put(None)
        self._process.join(timeout=timeout)
        self._kill()
