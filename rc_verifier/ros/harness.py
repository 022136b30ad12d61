"""In-process ROS plumbing shared by the tests, the demo and the latency benchmark.

Why it ships in the package (and not under test/): ``scripts/demo.py``, ``scripts/record_sample_bags.py``,
``scripts/stress/load.py`` and ``bench/node_latency.py`` drive a node with it from an installed tree,
where ``test/`` is not importable. It only runs when imported; the node never imports it.

:class:`Session` owns a private rclpy Context (its own domain id) and an executor spinning in a
thread, so several sessions can live in one process one after another and each shuts down cleanly.
:class:`VerifierClient` is the other side of the node: it publishes inputs and collects statuses,
witness paths and diagnostics, with waits that say what they were waiting for when they time out.
:func:`lease_domain` reserves a DDS domain id machine-wide (flock), so concurrent test runs never share one.
"""

from __future__ import annotations

import contextlib
import fcntl
import os
import signal
import subprocess
import sys
import threading
import time
from collections.abc import Callable, Sequence
from typing import IO, Any, TypeVar

import rclpy
from builtin_interfaces.msg import Time
from diagnostic_msgs.msg import DiagnosticArray
from nav_msgs.msg import Path
from rc_verifier_msgs.action import Verify
from rc_verifier_msgs.msg import ControllerParams, DisturbanceBounds, VerificationStatus
from rclpy._rclpy_pybind11 import InvalidHandle
from rclpy.action import ActionClient
from rclpy.context import Context
from rclpy.executors import (
    Executor,
    ExternalShutdownException,
    MultiThreadedExecutor,
    ShutdownException,
    SingleThreadedExecutor,
)
from rclpy.node import Node
from rclpy.parameter import Parameter
from rclpy.qos import DurabilityPolicy, HistoryPolicy, QoSProfile, ReliabilityPolicy
from rclpy.signals import SignalHandlerOptions

from .node import INPUTS, VerifierNode
from .process import join_callbacks

#: the client keeps every status (RUNNING included), and a late joiner still gets the latched one
COLLECT = QoSProfile(
    history=HistoryPolicy.KEEP_LAST,
    depth=200,
    reliability=ReliabilityPolicy.RELIABLE,
    durability=DurabilityPolicy.TRANSIENT_LOCAL,
)
NodeT = TypeVar("NodeT", bound=Node)
_ENV_LOCK = threading.Lock()
FINAL = frozenset(
    {
        VerificationStatus.VERIFIED,
        VerificationStatus.FALSIFIED,
        VerificationStatus.INCONCLUSIVE,
        VerificationStatus.OVER_BUDGET,
        VerificationStatus.ERROR,
    }
)


#: leased DDS domain ids: 0..232 are valid for Fast DDS; below 20 is left to hand-run nodes and demos
LEASE_RANGE = (20, 233)
#: where the lease files live: the same for every user and checkout of this machine (not $TMPDIR)
LEASE_DIR = "/tmp"


class DomainLease:
    """A DDS domain id reserved for this process: an exclusive flock on ``/tmp/rc_verifier_domain_<id>.lock``.

    Why: LOCALHOST participants of two concurrent test runs in one domain hear each other (cross-talk,
    wrong verdicts, discovery of the wrong node). The lock is held while the file is open, so a crashed
    or killed process frees its ids by itself; ``release`` (or leaving the ``with`` block) frees them now.
    """

    def __init__(self, domain_id: int, lock: IO[str]) -> None:
        self.domain_id = domain_id
        self._lock: IO[str] | None = lock

    @property
    def held(self) -> bool:
        return self._lock is not None

    def release(self) -> None:
        if self._lock is not None:
            self._lock.close()
            self._lock = None

    def __enter__(self) -> DomainLease:
        return self

    def __exit__(self, *exc: object) -> None:
        self.release()

    def __repr__(self) -> str:
        return f"DomainLease({self.domain_id}, {'held' if self.held else 'released'})"


def lease_domain(lo: int = LEASE_RANGE[0], hi: int = LEASE_RANGE[1]) -> DomainLease:
    """A domain id in [lo, hi) that no other process (or other lease of this one) holds; RuntimeError when none is free.

    The search starts at a pid-dependent id, so concurrent processes rarely try the same ids first.
    The id in ``ROS_DOMAIN_ID`` (``make``'s default for hand-run nodes, which take no lease) is skipped.
    """
    avoid = os.environ.get("ROS_DOMAIN_ID", "")
    first = (os.getpid() * 7) % (hi - lo)
    for k in range(hi - lo):
        domain = lo + (first + k) % (hi - lo)
        if str(domain) == avoid:
            continue
        try:
            lock = open(os.path.join(LEASE_DIR, f"rc_verifier_domain_{domain}.lock"), "a")  # kept open: it is the lease
        except OSError:  # another user's lock file: that id is theirs
            continue
        try:
            fcntl.flock(lock, fcntl.LOCK_EX | fcntl.LOCK_NB)
        except OSError:
            lock.close()
            continue
        return DomainLease(domain, lock)
    raise RuntimeError(f"no free DDS domain id in [{lo}, {hi}): {hi - lo} leases held on this machine")


#: leases taken by next_domain_id(), released by the Session of that domain (or at exit)
_HELD: dict[int, DomainLease] = {}


def next_domain_id() -> int:
    """A leased domain id (see :func:`lease_domain`) for callers that want a bare int; kept for older scripts.

    The lease is held until a :class:`Session` of that domain closes, or :func:`release_domain`, or the
    process ends. New code: ``Session()`` leases its own id, or ``with lease_domain() as lease``.
    """
    lease = lease_domain()
    with _ENV_LOCK:
        _HELD[lease.domain_id] = lease
    return lease.domain_id


def release_domain(domain_id: int) -> None:
    """Release the lease :func:`next_domain_id` took for ``domain_id`` (nothing if it took none)."""
    with _ENV_LOCK:
        lease = _HELD.pop(domain_id, None)
    if lease is not None:
        lease.release()


def node_command(params_file: str | None = None, log_dir: str | None = None, *extra: str) -> list[str]:
    """The command line of the node as its own process: the installed launcher, else ``python -m``."""
    launcher = os.path.join(sys.prefix, "lib", "rc_verifier", "node")
    cmd = [launcher] if os.access(launcher, os.X_OK) else [sys.executable, "-m", "rc_verifier.ros.node"]
    cmd.append("--ros-args")
    if params_file:
        cmd += ["--params-file", params_file]
    if log_dir is not None:
        cmd += ["-p", f"log_dir:={log_dir}"]
    return cmd + list(extra)


def start_node_process(domain_id: int, cmd: list[str], **popen: Any) -> subprocess.Popen:
    """Start the node with loopback-only discovery in ``domain_id``; it exits on SIGINT."""
    env = dict(os.environ, ROS_AUTOMATIC_DISCOVERY_RANGE="LOCALHOST", ROS_DOMAIN_ID=str(domain_id))
    return subprocess.Popen(cmd, env=env, **popen)


def stop_node_process(proc: subprocess.Popen, timeout: float = 5.0) -> tuple[int, float]:
    """SIGINT, then wait: (exit code, seconds it took); SIGKILL if it does not exit within ``timeout`` (code -9)."""
    sent = time.monotonic()
    if proc.poll() is None:
        proc.send_signal(signal.SIGINT)
    try:
        code = proc.wait(timeout=timeout)
    except subprocess.TimeoutExpired:
        proc.kill()
        code = proc.wait()
    return code, time.monotonic() - sent


class Session:
    """A private Context + an executor spinning in a background thread; ``close`` undoes all of it."""

    def __init__(
        self,
        domain: int | DomainLease | None = None,
        discovery: str = "OFF",
        *,
        signals: bool = False,
        args: list[str] | None = None,
        threads: int = 1,
    ) -> None:
        """``domain``: an id, a lease (released by ``close``), or None: lease one now (released by ``close``).

        ``threads``: 1 (a SingleThreadedExecutor, as the node's own ``main`` uses) unless a test needs
        callbacks to run concurrently. rclpy 7.1's MultiThreadedExecutor re-queues tasks waiting in its pool
        and spins holding the GIL (ros2/rclpy#1452): a core stays busy and callbacks start up to seconds late.
        """
        if discovery not in ("OFF", "LOCALHOST"):
            raise ValueError("DDS must not leave the loopback: discovery is OFF or LOCALHOST")
        self.lease = lease_domain() if domain is None else domain if isinstance(domain, DomainLease) else None
        domain_id = self.lease.domain_id if self.lease is not None else int(domain)  # type: ignore[arg-type]
        self.context = Context()
        with _ENV_LOCK:  # rcl reads the discovery range from the environment at init
            saved = os.environ.get("ROS_AUTOMATIC_DISCOVERY_RANGE")
            os.environ["ROS_AUTOMATIC_DISCOVERY_RANGE"] = discovery
            try:
                rclpy.init(
                    args=args,
                    context=self.context,
                    domain_id=domain_id,
                    signal_handler_options=SignalHandlerOptions.ALL if signals else SignalHandlerOptions.NO,
                )
            finally:
                if saved is None:
                    os.environ.pop("ROS_AUTOMATIC_DISCOVERY_RANGE", None)
                else:
                    os.environ["ROS_AUTOMATIC_DISCOVERY_RANGE"] = saved
        self.domain_id = domain_id
        self.executor: Executor = (
            SingleThreadedExecutor(context=self.context) if threads == 1 else MultiThreadedExecutor(num_threads=threads, context=self.context)
        )
        self.nodes: list[Node] = []
        self._spin_error: Exception | None = None
        self._closing = False
        self._thread = threading.Thread(target=self._spin, name=f"spin-{domain_id}", daemon=True)
        self._thread.start()

    def _spin(self) -> None:
        try:
            self.executor.spin()
        except (ExternalShutdownException, ShutdownException):  # the context went first
            pass
        except Exception as error:  # a callback raised: spinning stopped; close() reports it
            # except an entity that close() destroyed under the spin: expected then (a bug before)
            if not (self._closing and isinstance(error, InvalidHandle)):
                self._spin_error = error

    def add(self, node: NodeT) -> NodeT:
        self.nodes.append(node)
        self.executor.add_node(node)
        return node

    def remove(self, node: Node) -> None:
        self.executor.remove_node(node)
        self.nodes.remove(node)
        node.destroy_node()

    def close(self) -> None:
        """Close the nodes (a VerifierNode finalizes its log), stop the executor, shut the context down."""
        self._closing = True
        for node in self.nodes:
            close = getattr(node, "close", None)
            if close is not None:
                close()
        self.executor.shutdown(timeout_sec=2.0)
        self._thread.join(timeout=2.0)
        # rclpy's shutdown does not wait for a MultiThreadedExecutor's running callbacks (destroying a node
        # under one is what must not happen), and leaves the exceptions of the last ones unretrieved
        errors: list[BaseException] = [] if self._spin_error is None else [self._spin_error]
        errors += join_callbacks(self.executor)
        for node in self.nodes:
            with contextlib.suppress(Exception):
                node.destroy_node()
        self.nodes.clear()
        rclpy.try_shutdown(context=self.context)
        if self.lease is not None:
            self.lease.release()
        else:
            release_domain(self.domain_id)  # an id from next_domain_id()
        if errors:  # after the clean-up: a callback that failed is a bug to see, not to lose
            raise RuntimeError(f"{len(errors)} callback(s) failed before shutdown; the first: {errors[0]!r}") from errors[0]

    def __enter__(self) -> Session:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()


def start_verifier(session: Session, **params: Any) -> tuple[VerifierNode, VerifierClient]:
    """A VerifierNode in ``session`` with these parameter overrides, and a client connected to it (discovery done)."""
    node = VerifierNode(context=session.context, parameter_overrides=[Parameter(k, value=v) for k, v in params.items()])
    session.add(node)
    client = VerifierClient(session)
    client.wait_connected()
    return node, client


def wait_in_worker(node: VerifierNode, client: VerifierClient, params_seq: int, timeout: float = 30.0) -> VerificationStatus:
    """The RUNNING status of the run that answers ``params_seq``, once the node's worker has started it.

    The worker starts a run only after its warm-up (``worker.warm_up``): seconds on a loaded machine.
    """
    running = client.wait_running(params_seq=params_seq)
    client.wait_until(lambda: node.active_run == running.run_id, timeout, f"the worker to start run {running.run_id}")
    return running


def stamp(sec: int, nanosec: int = 0) -> Time:
    return Time(sec=sec, nanosec=nanosec)


class VerifierClient:
    """Publishes ControllerParams/DisturbanceBounds to the node and collects what it publishes."""

    def __init__(self, session: Session, name: str = "rc_verifier_client", target: str = "/rc_verifier") -> None:
        self.session = session
        self.target = target
        self.node = Node(name, context=session.context)
        self.params_pub = self.node.create_publisher(ControllerParams, f"{target}/controller_params", INPUTS)
        self.bounds_pub = self.node.create_publisher(DisturbanceBounds, f"{target}/disturbance_bounds", INPUTS)
        self.statuses: list[VerificationStatus] = []
        self.paths: list[Path] = []
        self.diagnostics: list[DiagnosticArray] = []
        self.received: list[float] = []  # time.monotonic() at which each status arrived
        self._cond = threading.Condition()
        self.node.create_subscription(VerificationStatus, f"{target}/status", self._on_status, COLLECT)
        self.node.create_subscription(Path, f"{target}/witness_path", self._collect(self.paths), COLLECT)
        self.node.create_subscription(DiagnosticArray, "/diagnostics", self._collect(self.diagnostics), 10)
        self._action: ActionClient | None = None
        self.params_sent = 0
        self.bounds_sent = 0
        session.add(self.node)

    def _on_status(self, msg: VerificationStatus) -> None:
        with self._cond:
            self.statuses.append(msg)
            self.received.append(time.monotonic())
            self._cond.notify_all()

    def _collect(self, into: list) -> Callable[[Any], None]:
        def callback(msg: Any) -> None:
            with self._cond:
                into.append(msg)
                self._cond.notify_all()

        return callback

    def wait_until(self, predicate: Callable[[], Any], timeout: float, what: str) -> Any:
        """Wait for ``predicate()`` to be truthy (checked on every message); TimeoutError says ``what``."""
        deadline = time.monotonic() + timeout
        with self._cond:
            while True:
                value = predicate()
                if value:
                    return value
                left = deadline - time.monotonic()
                if left <= 0:
                    last = self.statuses[-1] if self.statuses else None
                    seen = f"last status: {last.verdict_label} run {last.run_id}: {last.detail}" if last else "no status"
                    raise TimeoutError(f"timed out after {timeout:g} s waiting for {what} ({seen})")
                self._cond.wait(timeout=min(left, 0.05))

    def wait_connected(self, timeout: float = 10.0) -> None:
        """Wait until the node's subscriptions and the status publisher are matched (discovery done)."""
        self.wait_until(
            lambda: (
                self.params_pub.get_subscription_count() > 0
                and self.bounds_pub.get_subscription_count() > 0
                and self.node.count_publishers(f"{self.target}/status") > 0
            ),
            timeout,
            "the rc_verifier node to be discovered",
        )

    def send_params(self, names: Sequence[str], values: Sequence[float], when: Time | None = None) -> int:
        """Publish ControllerParams; returns the seq the node will give it (this client is its only sender)."""
        msg = ControllerParams(names=list(names), values=[float(v) for v in values])
        msg.header.stamp = when or self.node.get_clock().now().to_msg()
        self.params_sent += 1
        self.params_pub.publish(msg)
        return self.params_sent

    def send_bounds(self, names: Sequence[str], lower: Sequence[float], upper: Sequence[float], when: Time | None = None) -> int:
        msg = DisturbanceBounds(names=list(names), lower=[float(v) for v in lower], upper=[float(v) for v in upper])
        msg.header.stamp = when or self.node.get_clock().now().to_msg()
        self.bounds_sent += 1
        self.bounds_pub.publish(msg)
        return self.bounds_sent

    def final(
        self, *, params_seq: int | None = None, bounds_seq: int | None = None, run_id: int | None = None
    ) -> VerificationStatus | None:
        """The latest non-RUNNING status that answers the given seqs / run, if one has arrived."""
        with self._cond:
            for msg in reversed(self.statuses):
                if msg.verdict not in FINAL:
                    continue
                if params_seq is not None and msg.params_seq != params_seq:
                    continue
                if bounds_seq is not None and msg.bounds_seq != bounds_seq:
                    continue
                if run_id is not None and msg.run_id != run_id:
                    continue
                return msg
        return None

    def wait_final(self, timeout: float = 20.0, **seqs: int) -> VerificationStatus:
        return self.wait_until(lambda: self.final(**seqs), timeout, f"a final status for {seqs}")

    def wait_running(self, timeout: float = 10.0, **seqs: int) -> VerificationStatus:
        def find() -> VerificationStatus | None:
            for msg in reversed(self.statuses):
                if msg.verdict == VerificationStatus.RUNNING and all(getattr(msg, k) == v for k, v in seqs.items()):
                    return msg
            return None

        return self.wait_until(find, timeout, f"RUNNING for {seqs}")

    # ------------------------------------------------------------------------------------ action

    def verify_goal(
        self, goal: Verify.Goal, timeout: float = 20.0, cancel_after: float | None = None
    ) -> tuple[int, Verify.Result, list]:
        """Send a Verify goal and wait for its result: (GoalStatus code, result, feedback messages)."""
        if self._action is None:
            self._action = ActionClient(self.node, Verify, f"{self.target}/verify")
        if not self._action.wait_for_server(timeout_sec=timeout):
            raise TimeoutError("the Verify action server did not appear")
        feedback: list = []
        sent = self._action.send_goal_async(goal, feedback_callback=lambda fb: feedback.append(fb.feedback))
        handle = self._wait_future(sent, timeout, "the goal to be accepted")
        if cancel_after is not None:
            time.sleep(cancel_after)
            self._wait_future(handle.cancel_goal_async(), timeout, "the cancel response")
        response = self._wait_future(handle.get_result_async(), timeout, "the goal's result")
        return response.status, response.result, feedback

    @staticmethod
    def _wait_future(future: Any, timeout: float, what: str) -> Any:
        done = threading.Event()
        future.add_done_callback(lambda _f: done.set())
        if not done.wait(timeout):
            raise TimeoutError(f"timed out waiting for {what}")
        return future.result()
