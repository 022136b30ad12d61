"""The node's process: entry points, signal handling and the ordered shutdown.

``main`` (``python -m rc_verifier.ros.node``, ``ros2 run rc_verifier node``) serves one VerifierNode in
the main thread until SIGINT/SIGTERM; ``run`` is the console script's entry (``rc_verifier.ros.node:run``
in setup.py, re-exported there). Shutdown (:func:`main`): SIGINT/SIGTERM only set an Event (rclpy's own
handlers are off); the main thread then stops taking input, cancels the run, stops the worker, finalizes
the log, waits for the executor's callbacks, destroys the node and shuts the context down, and exits 0.
"""

from __future__ import annotations

import contextlib
import multiprocessing.util
import os
import signal
import sys
import threading
import time
from collections.abc import Sequence
from concurrent.futures import ThreadPoolExecutor
from typing import TYPE_CHECKING, Any, NoReturn

import rclpy

# rclpy's exception for an entity used after its destruction; it is only exported from the private
# binding module. Needed by join_callbacks to tell that expected shutdown race from a real failure.
from rclpy._rclpy_pybind11 import InvalidHandle
from rclpy.executors import Executor, ExternalShutdownException, SingleThreadedExecutor
from rclpy.signals import SignalHandlerOptions
from rclpy.utilities import get_default_context

from rc_verifier.runconfig import ConfigError

if TYPE_CHECKING:
    from .node import VerifierNode

#: how long the main loop's spin_once waits for work: also the latency with which main() notices SIGINT/SIGTERM
SPIN_PERIOD_S = 0.05
#: after SIGINT/SIGTERM the ordered shutdown must be done by then, else the process exits at once (exit code 1)
SHUTDOWN_DEADLINE_S = 5.0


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
    # rclpy internals, read with getattr so a newer rclpy that drops them degrades to a no-op:
    # ``_executor`` is MultiThreadedExecutor's thread pool (the harness runs tests with threads > 1; the
    # node's own main() uses a SingleThreadedExecutor, which has none); ``_futures`` is the executor's
    # list of Tasks, the only place the unretrieved exceptions of finished callbacks can be reached.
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
            from .node import VerifierNode  # here: node.py re-exports this module's entry points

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
