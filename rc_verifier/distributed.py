"""The Dask adapter: region box tasks on a LocalCluster (default) or an existing Dask cluster.

Dask's scheduler does the placement, retries and worker-loss recovery: a task whose worker dies is
rescheduled on another (up to ``distributed.scheduler.allowed-failures`` times), and since every task
is pure in its box (``region.decide_box``) the redone task gives the same answer. Tasks carry the
problem's JSON config, not pickled sympy objects; each worker process builds and caches the extended
problem once (``region._extended``, a small LRU cache).

Speed (bench/region.py, bench/README.md): every worker is warmed once before the timed run
(``region.warm``: the extended problem, the probe's scorer and the reach model, ≈ 1 s per worker,
reported apart); a box's children go to the scheduler the moment it is decided, with the parent's
cost as their priority (an expensive, undecided box tends to have expensive children: they start
first, so the tree's longest chain is not left for the end); a LocalCluster's workers run one
kernel thread each (one worker per core: numba's threads would only compete), and their own
background work (the 20 ms event-loop tick, profiling, the system monitor) is made rare, because
it runs in the worker's main thread and takes the GIL from the task thread. Dask's own cost, ≈ 10–15 ms
of client and scheduler CPU per task on the cores the workers use, is cut where it matters: the
children of a cheap box go as one task, and a LocalCluster's client reaches its in-process scheduler
over ``inproc://``.

Dask is optional (``pip install rc_verifier[distributed]``): ``available()`` says whether it imports.
"""

from __future__ import annotations

import hashlib
import json
import os
import time
from collections.abc import Callable
from typing import Any

from .core.errors import RCVerifierError
from .core.region import decide_box, decide_boxes, warm

#: environment variable naming an existing scheduler (like --scheduler)
SCHEDULER_ENV = "RC_VERIFIER_SCHEDULER"
#: seconds to wait for a scheduler before saying it cannot be reached
CONNECT_TIMEOUT = 10.0
#: a LocalCluster worker's environment: one thread for our kernel and for BLAS (a worker per core)
WORKER_ENV = {"RC_VERIFIER_THREADS": "1", "NUMBA_NUM_THREADS": "1", "OMP_NUM_THREADS": "1",
              "OPENBLAS_NUM_THREADS": "1", "MKL_NUM_THREADS": "1"}
#: a LocalCluster's Dask settings: the worker's own periodic work, which takes the GIL from the task
#: thread, made rare (defaults: a 20 ms tick, a 10 ms profiler, a 0.5 s system monitor)
WORKER_CONFIG = {"distributed.admin.tick.interval": "1s", "distributed.worker.profile.enabled": False,
                 "distributed.admin.system-monitor.interval": "5s", "distributed.worker.memory.monitor-interval": "1s"}
#: a box whose own task took less CPU than this (s) has its children shipped as one task (``decide_boxes``):
#: a box the probe falsifies costs ≈ 0.035 s, about twice Dask's cost per task here (≈ 15 ms of client and
#: scheduler CPU on a LocalCluster, plus the round trip); a dearer box's children go apart, to both workers
BATCH_BELOW_S = 0.1
#: a LocalCluster's scheduler listens on loopback TCP (for the worker processes, first) and in-process (for
#: the client, which lives in the scheduler's process: messages are passed, not serialised and sent)
LOCAL_SCHEDULER = {"protocol": ["tcp://", "inproc://"], "host": ["127.0.0.1", None], "port": [0, None]}


class SchedulerError(RCVerifierError):
    """The Dask scheduler cannot be reached, or the cluster cannot start."""


def available() -> bool:
    """True when dask.distributed imports (the ``distributed`` extra is installed)."""
    try:
        import distributed  # noqa: F401
    except ImportError:
        return False
    return True


def _key(task: dict[str, Any]) -> str:
    """A Dask key from the task's content: the same box gives the same key (Dask dedupes, never mixes)."""
    digest = hashlib.sha1(json.dumps(task, sort_keys=True).encode()).hexdigest()[:16]
    return f"rc-box-{task['path'] or 'root'}-{digest}"


class DaskRunner:
    """Runs box tasks on Dask; a context manager that owns the LocalCluster it starts (not a remote one)."""

    def __init__(self, scheduler: str | None = None, workers: int | None = None, connect_timeout: float = CONNECT_TIMEOUT,
                 threads_per_worker: int = 1, batch_below: float = BATCH_BELOW_S) -> None:
        if not available():
            raise SchedulerError("Dask is not installed: pip install 'rc_verifier[distributed]' (or run without --scheduler)")
        self.scheduler = scheduler or os.environ.get(SCHEDULER_ENV) or None
        self.workers = workers
        self.connect_timeout = connect_timeout
        self.threads_per_worker = threads_per_worker
        self.batch_below = batch_below
        self.dask_tasks = 0  # tasks submitted so far (fewer than boxes: cheap siblings go together)
        self.cluster: Any = None
        self.client: Any = None
        self.name = "dask"

    def __enter__(self) -> DaskRunner:
        import dask
        from distributed import Client, LocalCluster

        try:
            if self.scheduler:
                with dask.config.set({"distributed.comm.timeouts.connect": f"{self.connect_timeout}s"}):
                    self.client = Client(self.scheduler, timeout=f"{self.connect_timeout}s")
                self.name = f"dask scheduler {self.scheduler}"
            else:
                n = self.workers or max(1, os.cpu_count() or 1)
                # loopback only, no dashboard: nothing leaves this machine; the settings reach the workers
                # the scheduler also listens in-process (inproc://, no serialisation): it runs in this process,
                # so the client talks to it there; the workers use the loopback TCP listener (the first)
                with dask.config.set(WORKER_CONFIG):
                    self.cluster = LocalCluster(n_workers=n, threads_per_worker=self.threads_per_worker, processes=True,
                                                host="127.0.0.1", dashboard_address=None, silence_logs=50,
                                                env=WORKER_ENV, scheduler_kwargs=LOCAL_SCHEDULER)
                inproc = [a for a in (lst.contact_address for lst in self.cluster.scheduler.listeners)
                          if a.startswith("inproc://")]
                self.client = Client(inproc[0]) if inproc else Client(self.cluster)
                self.name = f"dask LocalCluster ({n} workers)"
        except (OSError, TimeoutError) as exc:
            self.close()
            where = self.scheduler or "LocalCluster"
            first = str(exc).splitlines()[0] if str(exc) else type(exc).__name__
            raise SchedulerError(f"cannot reach the Dask scheduler at {where}: {first}") from None
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()

    def close(self) -> None:
        for thing in (self.client, self.cluster):
            if thing is not None:
                try:
                    thing.close()
                except Exception:  # closing must not hide the run's own outcome
                    pass
        self.client = self.cluster = None

    def warm(self, task: dict[str, Any]) -> float:
        """Warm every worker there is now (``region.warm``) in parallel; returns the seconds it took."""
        if self.client is None:
            raise SchedulerError("the Dask runner is not started (use it as a context manager)")
        started = time.perf_counter()
        try:
            self.client.run(warm, task)
        except Exception:  # a worker lost while warming: its replacement warms on its first task
            pass
        return time.perf_counter() - started

    def run(self, tasks: list[dict[str, Any]], on_done: Callable[[dict[str, Any]], list[dict[str, Any]]]) -> None:
        """Submit the tasks; as each finishes, submit the children ``on_done`` returns, until none is left.

        Children get their parent's CPU time (ms) as priority: Dask starts higher ones first; the children
        of a cheap box (under ``batch_below`` s of CPU) go as one task. Neither order nor grouping changes
        an answer (each box is pure in its task; the paving is merged by path).
        """
        from distributed import as_completed

        if self.client is None:
            raise SchedulerError("the Dask runner is not started (use it as a context manager)")

        def submit(batch: list[dict[str, Any]], priority: int = 0) -> list[Any]:
            # one message to the scheduler for a box's children, not one each
            self.dask_tasks += len(batch)
            return self.client.map(decide_box, batch, key=[_key(t) for t in batch], pure=False, retries=2, priority=priority)

        def submit_together(batch: list[dict[str, Any]], priority: int) -> list[Any]:
            key = "rc-boxes-" + hashlib.sha1("".join(_key(t) for t in batch).encode()).hexdigest()[:16]
            self.dask_tasks += 1
            return [self.client.submit(decide_boxes, batch, key=key, pure=False, retries=2, priority=priority)]

        pending = as_completed(submit(tasks))
        live: set[Any] = set(pending.futures)
        try:
            for future in pending:
                live.discard(future)
                outcome = future.result()
                future.release()  # the result is ours now: the worker's memory is freed
                for result in outcome if isinstance(outcome, list) else [outcome]:
                    cpu = float(result.get("cpu_time", 0.0))
                    children = on_done(result)
                    if children:
                        cheap = cpu < self.batch_below and len(children) > 1
                        for f in (submit_together if cheap else submit)(children, int(1000 * cpu)):
                            live.add(f)
                            pending.add(f)
        except KeyboardInterrupt:
            for f in live:
                f.cancel()
            raise


__all__ = ["BATCH_BELOW_S", "CONNECT_TIMEOUT", "LOCAL_SCHEDULER", "SCHEDULER_ENV", "WORKER_CONFIG", "WORKER_ENV",
           "DaskRunner", "SchedulerError", "available"]
