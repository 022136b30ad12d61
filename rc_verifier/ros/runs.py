"""Run tracking for the node, without rclpy: which runs are pending, which one the worker is on, and what ends them.

Why apart from the node: the rules that decide which verdict is published (the newest input wins, a
stale run is never current, a dead or hung worker answers its run ERROR and is replaced, the queued
runs still wanted are resubmitted) are the node's correctness; here they are testable with a fake
worker and a fake clock (test_node_units.py), with no context, DDS or process.

:class:`RunTracker` is driven by the node under its lock: :meth:`~RunTracker.submit`, then for each
worker reply :meth:`~RunTracker.handle`, and on each poll :meth:`~RunTracker.check`. They return
:class:`Ended` for every run that is over and must be answered (a topic run that is still the
current one, or a Verify goal); stale topic runs are only counted.
"""

from __future__ import annotations

import time
from collections.abc import Callable
from dataclasses import dataclass, field
from typing import Any, Protocol

from rc_verifier.inputs import Inputs, effective
from rc_verifier.runconfig import RunConfig

from .worker import SLOT_GOAL, SLOT_TOPIC, Reply, RunJob

#: a worker that died before it was ready is restarted after 0.5 s, 1 s, 2 s, ... at most this long
MAX_RESTART_BACKOFF_S = 30.0
#: counters the node reports in its diagnostics (and its log's summary)
COUNTERS = ("runs_started", "verdicts", "cancelled", "input_errors", "run_errors", "goals", "timeouts", "region_answers")


class Worker(Protocol):
    """What the tracker needs of the worker handle (``worker.WorkerHandle``; a fake in the tests)."""

    pid: int | None
    ready: bool

    def submit(self, job: RunJob) -> None: ...
    def cancel(self, slot: int) -> None: ...
    def wanted(self, slot: int) -> int: ...
    def restart(self) -> None: ...

    @property
    def exitcode(self) -> int | None: ...


@dataclass
class Run:
    """A submitted run: its job, configuration and the inputs it answers; ``goal``/``done`` for a Verify goal."""

    job: RunJob
    config: RunConfig
    inputs: Inputs
    reason: str
    started: float | None = None  # tracker clock time of the worker's 'started' reply
    stale_since: float | None = None
    goal: Any = None  # the goal handle (rclpy ServerGoalHandle) of a Verify goal
    done: Any = None  # a Future the goal's execute coroutine awaits (it gets the terminal Reply)

    @property
    def run_id(self) -> int:
        return self.job.run_id

    @property
    def slot(self) -> int:
        return self.job.slot

    @property
    def problem(self) -> str:
        return self.config.problem.name

    def effective(self) -> tuple[dict[str, float], list[str], list[float], list[float]]:
        """The run's parameters and input box (the one rule, ``inputs.effective``)."""
        return effective(self.config, self.inputs)


@dataclass(frozen=True)
class Ended:
    """A run that is over and must be answered: ``reply`` is its terminal reply (result, error or cancelled)."""

    run: Run
    reply: Reply


@dataclass
class RunTracker:
    """The node's runs and the worker's state; see the module docstring. Not thread-safe: the node's lock guards it."""

    log: Callable[[str, str], None] = lambda level, text: None  # (level 'info' | 'warning' | 'error', text)
    clock: Callable[[], float] = time.monotonic
    runs: dict[int, Run] = field(default_factory=dict)
    active: int | None = None  # the run the worker says it is working on
    next_run: int = 0  # the last run id given out
    counts: dict[str, int] = field(default_factory=lambda: dict.fromkeys(COUNTERS, 0))
    failed_starts: int = 0  # worker deaths in a row before it was ready
    restart_at: float = 0.0  # no restart of a dead worker before this (back-off)

    def new_run_id(self) -> int:
        self.next_run += 1
        return self.next_run

    def submit(self, worker: Worker, run: Run) -> None:
        """Track ``run`` and hand it to the worker: the previous run of its slot goes stale."""
        self.runs[run.run_id] = run
        worker.submit(run.job)
        if run.done is None and run.slot == SLOT_TOPIC:
            self.counts["runs_started"] += 1

    def clear(self) -> list[Run]:
        """Forget every run (the worker is gone); the goal runs among them, whose futures the caller answers."""
        goals = [run for run in self.runs.values() if run.done is not None]
        self.runs.clear()
        self.active = None
        return goals

    def handle(self, worker: Worker, reply: Reply) -> Run | Ended | None:
        """One worker reply: the Run a 'started'/'progress' reply is about, Ended for a run to answer, else None."""
        run = self.runs.get(reply.run_id)
        if reply.kind == "ready" or run is None:
            return None
        if reply.kind == "started":
            run.started = self.clock()
            self.active = reply.run_id
            return run
        if reply.kind == "progress":
            return run
        # a terminal reply: result, error or cancelled
        del self.runs[reply.run_id]
        if self.active == reply.run_id:
            self.active = None
        if run.done is not None:
            return Ended(run, reply)
        if reply.run_id != worker.wanted(SLOT_TOPIC):
            self.counts["cancelled"] += 1  # stale: superseded by newer input, never published as current
            return None
        if reply.kind == "result":
            self.counts["verdicts"] += 1
        else:
            self.counts["run_errors"] += 1
        return Ended(run, reply)

    def check(self, worker: Worker, *, alive: bool, cancel_grace: float, run_timeout: float) -> list[Ended]:
        """After the replies of one poll: a dead worker, a stale run that does not stop, a run past its time."""
        if not alive:
            if self.clock() < self.restart_at:  # back off when the worker cannot even start
                return []
            return self.worker_died(worker)
        self.check_stale(worker, cancel_grace)
        return self.check_deadline(worker, run_timeout)

    def _count_end(self, ended: Ended) -> Ended:
        if ended.run.done is None:
            self.counts["run_errors"] += 1
        return ended

    def worker_died(self, worker: Worker) -> list[Ended]:
        """ERROR for the run in flight, a fresh worker, and the still-wanted queued runs resubmitted."""
        code = worker.exitcode
        self.failed_starts = 0 if worker.ready else self.failed_starts + 1
        backoff = min(MAX_RESTART_BACKOFF_S, 0.5 * 2**self.failed_starts) if self.failed_starts else 0.0
        self.restart_at = self.clock() + backoff
        self.log("error", f"worker process {worker.pid} died (exit code {code}); restarting it")
        in_flight = self.runs.pop(self.active, None) if self.active is not None else None
        wanted = self.restart_worker(worker)
        if in_flight is None:
            return []
        text = (
            f"problem {in_flight.problem!r}: the worker process died (exit code {code}) during run "
            f"{in_flight.run_id}; a new worker was started, the next input is verified normally"
        )
        reply = Reply("error", in_flight.run_id, in_flight.slot, error=text)
        if in_flight.done is not None or in_flight.run_id == wanted[SLOT_TOPIC]:
            return [self._count_end(Ended(in_flight, reply))]
        return []

    def restart_worker(self, worker: Worker) -> dict[int, int]:
        """Replace the worker; queue again the pending runs that were still wanted, drop the others."""
        wanted = {slot: worker.wanted(slot) for slot in (SLOT_TOPIC, SLOT_GOAL)}
        self.active = None
        worker.restart()
        for run_id in sorted(self.runs):
            run = self.runs[run_id]
            if run_id == wanted[run.slot]:
                worker.submit(run.job)
            elif run.done is None:
                del self.runs[run_id]
                self.counts["cancelled"] += 1
        return wanted

    def check_stale(self, worker: Worker, cancel_grace: float) -> None:
        """A stale run the engine does not stop within ``cancel_grace`` s blocks newer input: restart the worker."""
        if self.active is None:
            return
        run = self.runs.get(self.active)
        if run is None or worker.wanted(run.slot) == run.run_id:
            return
        now = self.clock()
        if run.stale_since is None:
            run.stale_since = now
            return
        if now - run.stale_since > cancel_grace:
            self.log("warning", f"run {run.run_id} did not stop within cancel_grace; restarting the worker")
            del self.runs[run.run_id]
            self.counts["cancelled"] += 1
            self.restart_worker(worker)

    def check_deadline(self, worker: Worker, run_timeout: float) -> list[Ended]:
        """Watchdog: the wanted run in progress has worked longer than ``run_timeout`` s (0 = off): kill, answer ERROR.

        Why: a hung worker (a native call that never returns, a stopped process) would otherwise keep RUNNING
        published until newer input makes the run stale. Counted from the worker's 'started' reply, so a
        fresh worker's warm-up and a queue wait never count. Stale runs are cancel_grace's business.
        """
        if run_timeout <= 0 or self.active is None:
            return []
        run = self.runs.get(self.active)
        if run is None or run.started is None or worker.wanted(run.slot) != run.run_id:
            return []
        took = self.clock() - run.started
        if took <= run_timeout:
            return []
        self.log("error", f"run {run.run_id} exceeded run_timeout ({run_timeout:g} s); killing and restarting the worker")
        self.counts["timeouts"] += 1
        del self.runs[run.run_id]
        wanted = self.restart_worker(worker)
        text = (
            f"problem {run.problem!r}: run {run.run_id} exceeded run_timeout = {run_timeout:g} s (still running after "
            f"{took:.1f} s): the worker process was killed and restarted; the next input is verified normally"
        )
        reply = Reply("error", run.run_id, run.slot, error=text, wall_time=took)
        if run.done is not None or run.run_id == wanted[SLOT_TOPIC]:
            return [self._count_end(Ended(run, reply))]
        return []


@dataclass
class Throttle:
    """At most one event per ``period`` seconds (the anytime RUNNING statuses of long runs)."""

    period: float
    clock: Callable[[], float] = time.monotonic
    last: float = -float("inf")

    def ready(self) -> bool:
        now = self.clock()
        if now - self.last < self.period:
            return False
        self.last = now
        return True
