"""Faults: a killed or hung worker, SIGINT/SIGTERM/SIGKILL to the node process mid-run, a log that cannot be written, torn bags.

Node processes are the installed ``.venv/lib/rc_verifier/node`` on the loopback
(ROS_AUTOMATIC_DISCOVERY_RANGE=LOCALHOST, a domain id each); the four of them start together in a
module fixture, so their start-up (about 3 s each) overlaps. "Mid-run" means the worker reports the
run started (diagnostics ``running_for_s``) on lane-keeping at ε = 0.01, kp = 1, kd = 1.2 (1.6 M segments, 9–13 s;
ε = 0.02 took about 7 s until the kernel and the transformation search got faster, 2–4 s now, which a 1 Hz
diagnostics topic can miss).
Fast DDS shared-memory files left by SIGKILLed processes are removed at the end.
"""

from __future__ import annotations

import contextlib
import functools
import io
import os
import random
import resource
import shutil
import signal
import subprocess
import sys
import tempfile
import threading
import time
from collections.abc import Iterator
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import pytest
from action_msgs.msg import GoalStatus
from mcap.exceptions import EndOfFile
from mcap.reader import make_reader
from mcap.records import Channel, Chunk, Footer, Message
from mcap.stream_reader import StreamReader
from node_process_helpers import EXIT_HANG_S, kill_and_reap, remove_shm_left, shm_files, stop
from node_published import FIRST_RUN_S, diag_values, published, published_after
from rc_verifier_msgs.action import Verify
from rc_verifier_msgs.msg import VerificationStatus
from rclpy.parameter import Parameter
from rclpy.serialization import deserialize_message
from rosbags.highlevel import AnyReader

from rc_verifier.bagio import BagError, BagReader
from rc_verifier.ros.harness import DomainLease, Session, VerifierClient, lease_domain, wait_in_worker
from rc_verifier.ros.harness import start_verifier as start
from rc_verifier.ros.node import VerifierNode
from rc_verifier.status_codes import is_final

EXE = Path(sys.prefix) / "lib" / "rc_verifier" / "node"
LONG = ["-p", "eps:=0.01", "-p", "run_on_start:=false"]
#: RLIMIT_FSIZE of the "file too large" node: the start-up run fits, the first witness (about 44 kB) does not
FSIZE = 20_000
needs_exe = pytest.mark.skipif(not EXE.exists(), reason="run `make setup` (scripts/build_msgs.sh installs the launcher)")


def alive(pid: int) -> bool:
    try:
        os.kill(pid, 0)
    except ProcessLookupError:
        return False
    with contextlib.suppress(OSError):  # a zombie is dead for our purposes
        if Path(f"/proc/{pid}/stat").read_text().split(") ")[1].startswith("Z"):
            return False
    return True


def stopped(pid: int) -> bool:
    """Whether ``pid`` is stopped (SIGSTOP took effect: state T in /proc)."""
    with contextlib.suppress(OSError):
        return Path(f"/proc/{pid}/stat").read_text().split(") ")[1].startswith("T")
    return False


def wait_gone(pid: int, timeout: float) -> float:
    """Seconds until ``pid`` is gone; fails after ``timeout``."""
    start = time.monotonic()
    while alive(pid):
        if time.monotonic() - start > timeout:
            pytest.fail(f"process {pid} still alive {timeout} s later")
        time.sleep(0.02)
    return time.monotonic() - start


def log_messages(path: Path) -> list[tuple[str, bytes]]:
    """(topic, data) of every message record of an MCAP file, up to its end or the first torn record."""
    topics: dict[int, str] = {}
    messages: list[tuple[str, bytes]] = []
    with path.open("rb") as f, contextlib.suppress(EndOfFile):
        for record in StreamReader(f).records:
            if isinstance(record, Channel):
                topics[record.id] = record.topic
            if isinstance(record, Message):
                messages.append((topics[record.channel_id], record.data))
    return messages


def record_kinds(path: Path) -> list[str]:
    """Record types of an MCAP file up to its end or the first torn record (read without the summary)."""
    kinds: list[str] = []
    with path.open("rb") as f, contextlib.suppress(Exception):  # a cut inside a chunk fails in decompression
        for record in StreamReader(f).records:
            kinds.append(type(record).__name__)
    return kinds


def wait_active(client: VerifierClient, timeout: float = FIRST_RUN_S) -> dict[str, str]:
    """Diagnostics once the worker reports the run started (running_for_s set): the run is in flight."""

    def find() -> dict[str, str] | None:
        for array in reversed(client.diagnostics[-5:]):
            values = {kv.key: kv.value for kv in array.status[0].values}
            if values.get("running_for_s"):
                return values
        return None

    try:
        return client.wait_until(find, timeout, "the worker to start the run")
    except TimeoutError as exc:
        history = [(m.verdict_label, m.run_id, m.params_seq, list(m.param_values), m.eps) for m in client.statuses]
        raise TimeoutError(f"{exc}; statuses: {history}") from None


# ----------------------------------------------------------------------------- node processes


@dataclass
class NodeProc:
    """A node process in a domain of its own, with the monitoring session once connected."""

    name: str
    domain: int
    log_dir: Path
    proc: subprocess.Popen
    output: list[str] = field(default_factory=list)
    session: Session | None = None
    client: VerifierClient | None = None
    lease: DomainLease | None = None

    def connect(self) -> VerifierClient:
        self.session = Session(self.domain, discovery="LOCALHOST")
        self.client = VerifierClient(self.session, name=f"faults_{self.name}")
        self.client.wait_connected(timeout=FIRST_RUN_S)  # four processes start at once
        return self.client

    def log(self) -> Path:
        (path,) = self.log_dir.glob("rc_verifier_*.mcap")
        return path


#: subprocesses started by the ``procs`` fixture for other fixtures of this module, and the domain leases they hold
STARTED: dict[tuple[str], dict[tuple[str, str], tuple[subprocess.Popen, Path]]] = {}
LEASES: list[DomainLease] = []


def _drain(stream: Any, into: list[str]) -> None:
    for line in iter(stream.readline, ""):
        into.append(line)


def launch(name: str, root: Path, *extra: str, fsize: int | None = None) -> NodeProc:
    log_dir = root / name
    log_dir.mkdir()
    lease = lease_domain()
    domain = lease.domain_id
    env = dict(os.environ, ROS_AUTOMATIC_DISCOVERY_RANGE="LOCALHOST", ROS_DOMAIN_ID=str(domain), ROS_LOG_DIR=str(root / f"{name}_roslog"))

    def limit() -> None:
        if fsize is not None:
            resource.setrlimit(resource.RLIMIT_FSIZE, (fsize, fsize))

    cmd = [str(EXE), "--ros-args", "-p", f"log_dir:={log_dir}", *extra]
    # a pipe, not a file: RLIMIT_FSIZE would cut a file of the node's own output too
    proc = subprocess.Popen(cmd, env=env, stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True, preexec_fn=limit)
    node = NodeProc(name, domain, log_dir, proc, lease=lease)
    threading.Thread(target=_drain, args=(proc.stdout, node.output), daemon=True).start()
    return node


@pytest.fixture(scope="module")
def procs(tmp_path_factory: pytest.TempPathFactory) -> Iterator[dict[str, NodeProc]]:
    if not EXE.exists():
        pytest.skip("run `make setup` (scripts/build_msgs.sh installs the launcher)")
    root = tmp_path_factory.mktemp("faults")
    before = shm_files()  # a SIGKILLed participant cannot remove its own: removed at the end
    nodes = {
        "SIGINT": launch("sigint", root, *LONG),
        "SIGTERM": launch("sigterm", root, *LONG),
        "SIGKILL": launch("sigkill", root, *LONG),
    }
    if not can_mount_tmpfs():  # the full disk of test_full_disk_... needs a tmpfs; else a file size limit stands in
        nodes["fsize"] = launch("fsize", root, fsize=FSIZE)
    start_up = root / "startup"
    start_up.mkdir()
    STARTED[("start-up",)] = launch_start_up_cases(start_up)  # they run while the nodes start
    try:
        yield nodes
    finally:
        killed = kill_and_reap(node.proc for node in nodes.values())
        for node in nodes.values():
            if node.session is not None:
                node.session.close()
            if node.lease is not None:
                node.lease.release()
        start_ups = [proc for proc, _ in STARTED.pop(("start-up",), {}).values()]
        killed |= kill_and_reap(start_ups)
        for proc in start_ups:
            proc.communicate()
        while LEASES:
            LEASES.pop().release()
        if killed:
            remove_shm_left(before)


def _start_long_run(node: NodeProc) -> tuple[VerifierClient, int]:
    """Connect, start the long run (ε = 0.01), wait until the worker works on it; returns the client and the worker's pid."""
    client = node.connect()
    seq = client.send_params(["kp", "kd"], [1.0, 1.2])
    client.wait_running(params_seq=seq, timeout=FIRST_RUN_S)
    values = wait_active(client)
    return client, int(values["worker_pid"])


@needs_exe
@pytest.mark.parametrize("sig", ["SIGINT", "SIGTERM"])
def test_signal_mid_run_exits_with_a_finalized_log(procs: dict[str, NodeProc], sig: str) -> None:
    """SIGINT/SIGTERM while the worker runs: exit 0, no traceback, worker gone, the MCAP log finalized and readable.

    (test/stress/test_stress_signals.py repeats this 32 times per run, at random moments after RUNNING, and
    measures the exit times against the 2 s of docs/reliability.md; here only a hang fails.)
    """
    node = procs[sig]
    _, worker = _start_long_run(node)
    code = stop(node.proc, getattr(signal, sig))
    output = "".join(node.output)
    wait_gone(worker, EXIT_HANG_S)
    path = node.log()
    with path.open("rb") as f:
        reader = make_reader(f)
        summary = reader.get_summary()
        assert summary is not None and summary.statistics is not None, "not finalized"
        count = summary.statistics.message_count
        meta = {m.name: m.metadata for m in reader.iter_metadata()}
    assert meta["rc_verifier.summary"]["runs_started"] == "1"
    with AnyReader([path]) as bag:
        msgs: list[tuple[str, Any]] = [(c.topic, bag.deserialize(raw, c.msgtype)) for c, _, raw in bag.messages()]
    assert len(msgs) == count
    statuses = [m for topic, m in msgs if topic == "/rc_verifier/status"]
    # a long run's progress statuses are RUNNING of the same run (the node publishes them for auto, reach, adaptive)
    assert {(s.verdict_label, s.run_id) for s in statuses} == {("RUNNING", 1)} and statuses
    assert [list(m.values) for topic, m in msgs if topic == "/rc_verifier/controller_params"] == [[1.0, 1.2]]
    assert f"run log {path}" in output
    assert code == 0, f"exit code {code} after {sig}: {output[-2000:]}"
    assert "Traceback" not in output, output[-2000:]


@needs_exe
def test_sigkill_mid_run_leaves_every_complete_chunk(procs: dict[str, NodeProc]) -> None:
    """SIGKILL: no summary, but every record written reads back without it; the worker exits by itself."""
    node = procs["SIGKILL"]
    client, worker = _start_long_run(node)
    seq = client.send_params(["kp"], [float("nan")])  # one more status, answered at once
    client.wait_final(params_seq=seq, timeout=5.0)
    path = node.log()
    # a status is published first and logged right after: kill once the log on disk holds every status published
    published_n = len(client.statuses)
    client.wait_until(
        lambda: sum(topic == "/rc_verifier/status" for topic, _ in log_messages(path)) >= published_n, 10.0, "every status in the log"
    )
    node.proc.kill()
    node.proc.wait()
    wait_gone(worker, EXIT_HANG_S)  # an orphan: it notices its parent is gone (it checks every 0.5 s) and exits
    chunks, footer = 0, False
    with path.open("rb") as f, contextlib.suppress(EndOfFile):
        for record in StreamReader(f, emit_chunks=True).records:
            chunks += isinstance(record, Chunk)
            footer |= isinstance(record, Footer)
    messages = log_messages(path)
    assert not footer and chunks >= len(messages) >= 4
    statuses = [deserialize_message(d, VerificationStatus) for t, d in messages if t == "/rc_verifier/status"]
    seen = [(m.verdict_label, m.run_id, m.params_seq) for m in client.statuses]
    assert [(s.verdict_label, s.run_id, s.params_seq) for s in statuses] == seen  # every status published is in the log
    bag = BagReader(path)  # the project's reader of torn files
    assert len(bag.records) == len(messages) and bag.truncation is not None
    with pytest.raises(Exception, match="magic"):  # rosbags needs the footer: documented, not our bug
        with AnyReader([path]) as reader:
            list(reader.messages())


@needs_exe
def test_file_size_limit_disables_the_log_not_the_node(procs: dict[str, NodeProc]) -> None:
    """RLIMIT_FSIZE (ulimit -f) on the node process: EFBIG on the first big write; the node reports it and verifies on.

    The stand-in for the full disk where no tmpfs can be mounted (not root); with one, test_full_disk_... covers it.
    """
    if "fsize" not in procs:
        pytest.skip("a tmpfs can be mounted here: test_full_disk_disables_the_log_not_the_node fills a real one")
    node = procs["fsize"]
    client = node.connect()
    first = client.wait_final(run_id=1, timeout=FIRST_RUN_S)
    assert first.verdict == VerificationStatus.VERIFIED and "[run log error" not in first.detail, first.detail
    seq = client.send_params(["kp", "kd"], [-1.0, 0.0])
    assert client.wait_final(params_seq=seq).verdict == VerificationStatus.FALSIFIED  # its 44 kB witness overflows the limit
    seq = client.send_params(["kp", "kd"], [1.0, 1.2])
    msg = client.wait_final(params_seq=seq)
    assert msg.verdict == VerificationStatus.VERIFIED, msg.detail
    assert "[run log error: writing" in msg.detail and "File too large" in msg.detail, msg.detail

    def log_diag() -> Any:
        for array in reversed(client.diagnostics):
            if array.status[1].level == b"\x02":
                return array.status[1]
        return None

    diag = client.wait_until(log_diag, 5.0, "the run log's ERROR diagnostics")
    assert "File too large" in diag.message
    assert node.proc.poll() is None
    assert stop(node.proc, signal.SIGINT) == 0
    assert node.log().stat().st_size <= FSIZE
    assert record_kinds(node.log()).count("Message") >= 3  # config, the start-up RUNNING and VERIFIED before the cut


# --------------------------------------------------------------------------------- in-process


def test_worker_killed_idle_during_a_goal_and_mid_run(session: Session) -> None:
    """Three deaths in a row: idle (restarted quietly), under a Verify goal (it aborts naming it), mid-run (ERROR); then verdicts."""
    node, client = start(session)
    client.wait_final(run_id=1, timeout=FIRST_RUN_S)
    n = len(client.statuses)
    pid = node.worker.pid
    assert pid is not None
    os.kill(pid, signal.SIGKILL)
    client.wait_until(lambda: node.worker.pid != pid and node.worker.ready, FIRST_RUN_S, "a fresh worker")  # it warms up first
    assert len(client.statuses) == n  # nothing was running: no ERROR status
    seq = client.send_params(["kp", "kd"], [-1.0, 0.0])
    assert client.wait_final(params_seq=seq).verdict == VerificationStatus.FALSIFIED

    result: list[Any] = []
    goal = Verify.Goal(eps=0.01, param_names=["kp", "kd"], param_values=[1.0, 1.2])
    thread = threading.Thread(target=lambda: result.append(client.verify_goal(goal, timeout=20.0)))
    thread.start()
    values = published(client, lambda v: v.get("goals") == "1" and v.get("running_for_s"), "the goal's run in the worker")
    os.kill(int(values["worker_pid"]), signal.SIGKILL)
    thread.join(timeout=20.0)
    code, res, _ = result[0]
    assert code == GoalStatus.STATUS_ABORTED and "worker process died" in res.status.detail, res.status.detail
    seq = client.send_params(["kp", "kd"], [-1.0, 0.0])
    assert client.wait_final(params_seq=seq, timeout=FIRST_RUN_S).verdict == VerificationStatus.FALSIFIED  # a fresh worker
    assert node.worker.restarts == 2

    # the third death in a row, mid-run: an ERROR naming the problem and the run, no back-off for a worker that was ready
    before = max(m.run_id for m in client.statuses)
    node.set_parameters([Parameter("eps", value=0.02)])  # a new run (the goal's run ids are not on the status topic)
    client.wait_until(lambda: client.statuses[-1].run_id > before and is_final(client.statuses[-1].verdict), 20.0, "the eps run's verdict")
    seq = client.send_params(["kp", "kd"], [1.0, 1.2])
    running = wait_in_worker(node, client, seq)
    os.kill(node.worker.pid, signal.SIGKILL)  # type: ignore[arg-type]
    died = client.wait_final(params_seq=seq, timeout=10.0)
    assert died.verdict == VerificationStatus.ERROR and f"during run {running.run_id}" in died.detail, died.detail
    assert "problem 'lane-keeping'" in died.detail and node.worker.restarts == 3
    seq = client.send_params(["kp", "kd"], [-1.0, 0.0])
    assert client.wait_final(params_seq=seq, timeout=FIRST_RUN_S).verdict == VerificationStatus.FALSIFIED  # a fresh worker


def test_hung_worker_is_replaced_when_newer_input_arrives(session: Session) -> None:
    """SIGSTOP the worker mid-run: newer input makes the run stale; after cancel_grace the worker is replaced and the input answered."""
    node, client = start(session, eps=0.01, run_on_start=False, cancel_grace=0.5)
    seq = client.send_params(["kp", "kd"], [1.0, 1.2])
    wait_in_worker(node, client, seq)
    hung = node.worker.pid
    assert hung is not None
    os.kill(hung, signal.SIGSTOP)
    try:
        client.wait_until(lambda: stopped(hung), 5.0, "the worker stopped")
        seq = client.send_params(["kp", "kd"], [-1.0, 0.0])
        final = client.wait_final(params_seq=seq, timeout=30.0)  # the watchdog (run_timeout, default 60 s) is not due
        assert final.verdict == VerificationStatus.FALSIFIED, final.detail
        assert node.worker.restarts == 1
        values = published_after(client, final)
        assert values["timeouts"] == "0", values  # replaced as stale after cancel_grace, not by the watchdog
        assert values["worker_restarts"] == "1", values
        wait_gone(hung, EXIT_HANG_S)
    finally:
        with contextlib.suppress(ProcessLookupError):
            os.kill(hung, signal.SIGCONT)


def test_watchdog_replaces_a_hung_worker_without_newer_input(session: Session) -> None:
    """SIGSTOP the worker mid-run, send nothing: after run_timeout the node kills and restarts it, publishes ERROR naming
    the timeout, and answers the next input; diagnostics and the summary count the timeout."""
    node, client = start(session, eps=0.01, run_on_start=False, run_timeout=1.0)
    seq = client.send_params(["kp", "kd"], [1.0, 1.2])  # 9–13 s of work: far beyond the 1 s allowed
    running = wait_in_worker(node, client, seq)
    hung = node.worker.pid
    assert hung is not None
    os.kill(hung, signal.SIGSTOP)
    try:
        msg = client.wait_final(params_seq=seq, timeout=10.0)
        assert msg.verdict == VerificationStatus.ERROR and msg.run_id == running.run_id, msg.detail
        assert f"run {running.run_id} exceeded run_timeout = 1 s" in msg.detail and "restarted" in msg.detail, msg.detail
        assert node.worker.restarts == 1 and node.worker.pid != hung
        wait_gone(hung, EXIT_HANG_S)
        # the next run is a fresh worker's first (its warm-up included): not a hang
        assert node.set_parameters([Parameter("run_timeout", value=FIRST_RUN_S)])[0].successful
        seq = client.send_params(["kp", "kd"], [-1.0, 0.0])
        assert client.wait_final(params_seq=seq, timeout=FIRST_RUN_S).verdict == VerificationStatus.FALSIFIED
        client.wait_until(lambda: diag_values(client).get("timeouts") == "1", 5.0, "diagnostics counting the timeout")
    finally:
        with contextlib.suppress(ProcessLookupError):
            os.kill(hung, signal.SIGCONT)


def test_watchdog_off_and_quick_runs_untouched(session: Session) -> None:
    """run_timeout = 0 is off; a limit above the run's duration changes nothing (same verdicts, no restart)."""
    node, client = start(session, run_timeout=0.0)
    assert client.wait_final(run_id=1, timeout=FIRST_RUN_S).verdict == VerificationStatus.VERIFIED
    node.set_parameters([Parameter("run_timeout", value=30.0)])  # starts no run
    seq = client.send_params(["kp", "kd"], [-1.0, 0.0])
    final = client.wait_final(params_seq=seq)
    assert final.verdict == VerificationStatus.FALSIFIED
    values = published_after(client, final)
    assert node.worker.restarts == 0 and values["timeouts"] == "0" and values["worker_restarts"] == "0", values
    result = node.set_parameters([Parameter("run_timeout", value=-1.0)])[0]
    assert not result.successful


def test_exception_inside_the_constructor_closes_worker_and_log(session: Session, tmp_path: Path) -> None:
    """A BaseException inside VerifierNode() (here KeyboardInterrupt, what a signal under rclpy's own handlers raises)
    after the worker and the log were opened: the worker is stopped, the log finalized, the exception passes through."""
    opened: dict[str, Any] = {}

    class Interrupted(VerifierNode):
        def create_publisher(self, msg_type: Any, topic: str, *args: Any, **kwargs: Any) -> Any:
            if topic == "~/witness_path":
                opened.update(worker=self._worker.pid, log=self._log.path)
                raise KeyboardInterrupt
            return super().create_publisher(msg_type, topic, *args, **kwargs)

    with pytest.raises(KeyboardInterrupt):
        Interrupted(context=session.context, parameter_overrides=[Parameter("log_dir", value=str(tmp_path))])
    assert opened["worker"] is not None and opened["log"]
    wait_gone(opened["worker"], EXIT_HANG_S)
    assert finalized(tmp_path), "the MCAP log was not finalized"


@functools.cache
def can_mount_tmpfs() -> bool:
    """Whether this process may mount a tmpfs (root with CAP_SYS_ADMIN): tried once on a scratch directory."""
    where = Path(tempfile.mkdtemp(prefix="rc_verifier_tmpfs_probe_"))
    try:
        ok = subprocess.run(["mount", "-t", "tmpfs", "-o", "size=4k", "tmpfs", str(where)], capture_output=True).returncode == 0
        if ok:
            subprocess.run(["umount", str(where)], capture_output=True)
        return ok
    except OSError:
        return False
    finally:
        with contextlib.suppress(OSError):
            where.rmdir()


@contextlib.contextmanager
def tmpfs(path: Path, options: str) -> Iterator[None]:
    """A tmpfs mounted at ``path`` (root only); skips the test where mounting is not allowed."""
    path.mkdir(exist_ok=True)
    proc = subprocess.run(["mount", "-t", "tmpfs", "-o", options, "tmpfs", str(path)], capture_output=True, text=True)
    if proc.returncode != 0:
        pytest.skip(f"cannot mount a tmpfs here: {proc.stderr.strip()}")
    try:
        yield
    finally:
        subprocess.run(["umount", "-l", str(path)], capture_output=True)


def test_full_disk_disables_the_log_not_the_node(session: Session, tmp_path: Path) -> None:
    """A 16 kB tmpfs as log_dir: ENOSPC on the first witness; reported in diagnostics and every later status; verdicts go on."""
    disk = tmp_path / "disk"
    with tmpfs(disk, "size=16k"):
        node, client = start(session, log_dir=str(disk))
        assert client.wait_final(run_id=1, timeout=FIRST_RUN_S).verdict == VerificationStatus.VERIFIED
        seq = client.send_params(["kp", "kd"], [-1.0, 0.0])
        assert client.wait_final(params_seq=seq).verdict == VerificationStatus.FALSIFIED
        seq = client.send_bounds(["w"], [-0.2], [0.2])
        msg = client.wait_final(bounds_seq=seq)
        # the uniform search sees only relaxed falsifiers here; auto's probe then finds a genuine one (g ≈ -0.006)
        assert msg.verdict == VerificationStatus.FALSIFIED, msg.detail
        assert "[run log error: writing" in msg.detail and "No space left on device" in msg.detail, msg.detail
        client.wait_until(lambda: client.diagnostics and client.diagnostics[-1].status[1].level == b"\x02", 5.0, "log diagnostics")
        log_status = client.diagnostics[-1].status[1].message
        assert log_status.startswith("error: ") and "No space left" in log_status, log_status
        node.close()  # finalizing a broken log raises nothing
        assert record_kinds(Path(node.log_path)).count("Message") >= 3


def test_read_only_log_dir_is_reported_and_verification_goes_on(session: Session, tmp_path: Path) -> None:
    """A read-only file system (EROFS; root ignores file modes) as log_dir: ERROR diagnostics, the reason in each status."""
    ro = tmp_path / "ro"
    with tmpfs(ro, "ro,size=64k"):
        _, client = start(session, log_dir=str(ro / "logs"))
        msg = client.wait_final(run_id=1, timeout=FIRST_RUN_S)
        assert msg.verdict == VerificationStatus.VERIFIED
        assert "[run log error: opening the run log in" in msg.detail and "Read-only file system" in msg.detail, msg.detail
        seq = client.send_params(["kp", "kd"], [-1.0, 0.0])
        msg = client.wait_final(params_seq=seq)
        assert msg.verdict == VerificationStatus.FALSIFIED and "Read-only file system" in msg.detail
        diag = client.wait_until(lambda: [a for a in client.diagnostics if a.status[1].level == b"\x02"], 5.0, "log diagnostics")
        assert "Read-only file system" in diag[-1].status[1].message


# ------------------------------------------------------------------------------- torn bags


@pytest.fixture(scope="module")
def sample_log(tmp_path_factory: pytest.TempPathFactory) -> bytes:
    """A short node log: start-up VERIFIED, a FALSIFIED, a refused message (4 statuses that replay in about 0.3 s)."""
    root = tmp_path_factory.mktemp("replay")
    s = Session()
    try:
        node, client = start(s, log_dir=str(root))
        client.wait_final(run_id=1, timeout=FIRST_RUN_S)
        client.wait_final(params_seq=client.send_params(["kp", "kd"], [-1.0, 0.0]))
        client.wait_final(params_seq=client.send_params(["kp"], [float("nan")]))
        path = Path(node.log_path)
    finally:
        s.close()
    return path.read_bytes()


def _replay(tmp_path: Path, name: str, data: bytes | None = None) -> tuple[int, str, list[str]]:
    """``rc-verifier replay`` in-process on ``data`` (written as ``name``): (exit code, stdout, stderr lines)."""
    from rc_verifier.cli import main

    path = tmp_path / name
    if data is not None:
        path.write_bytes(data)
    out, err = io.StringIO(), io.StringIO()
    with contextlib.redirect_stdout(out), contextlib.redirect_stderr(err):
        code = main(["replay", str(path), "--out", str(tmp_path / f"{name}.replay")])
    return code, out.getvalue(), err.getvalue().splitlines()


def test_corrupted_bags_given_to_replay(sample_log: bytes, tmp_path: Path) -> None:
    """Torn, empty, garbage and bit-flipped logs: exit 2 with one line naming the file (or a normal replay), never a traceback."""
    pytest.importorskip("rc_verifier.replay", reason="replay not available yet")
    code, out, err = _replay(tmp_path, "intact.mcap", sample_log)
    assert code == 0 and err == [] and "FALSIFIED" in out, (out, err)

    code, out, err = _replay(tmp_path, "torn.mcap", sample_log[: len(sample_log) * 2 // 3])
    assert code == 2 and len(err) == 1 and "torn.mcap is truncated" in err[0] and "runs before the cut" in err[0], err
    assert "VERIFIED" in out  # what came before the cut was replayed

    cases = {
        "empty.mcap": b"",
        "ten-bytes.mcap": sample_log[:10],
        "garbage.mcap": random.Random(1).randbytes(4096),
        "magic-then-garbage.mcap": sample_log[:8] + random.Random(2).randbytes(4096),
        "huge-length.mcap": sample_log[:8] + b"\x01" + b"\xff" * 8 + sample_log[17:],
    }
    for name, data in cases.items():
        code, _, err = _replay(tmp_path, name, data)
        assert code == 2 and len(err) == 1 and err[0].startswith("rc-verifier: error: ") and name in err[0], (name, err)
    (tmp_path / "notabag").mkdir()
    (tmp_path / "notabag" / "metadata.yaml").write_text("rosbag2_bagfile_information: [unclosed\n")
    code, _, err = _replay(tmp_path, "notabag")
    assert code == 2 and len(err) == 1 and "notabag" in err[0], err

    rng = random.Random(3)
    for k in range(12):
        flipped = bytearray(sample_log)
        offset = rng.randrange(8, len(flipped))
        flipped[offset] ^= 1 << rng.randrange(8)
        code, _, err = _replay(tmp_path, f"flip{k}.mcap", bytes(flipped))
        assert code in (0, 1, 2) and not any("Traceback" in line for line in err), (offset, err)
        if code == 2:
            assert len(err) == 1 and err[0].startswith("rc-verifier: error: "), (offset, err)


def test_replay_output_is_not_overwritten_by_a_torn_rerun(sample_log: bytes, tmp_path: Path) -> None:
    """A foreign file where the replay would write: refused with exit 2, the file untouched."""
    pytest.importorskip("rc_verifier.replay", reason="replay not available yet")
    (tmp_path / "log.mcap").write_bytes(sample_log)
    victim = tmp_path / "log.mcap.replay"
    victim.mkdir()
    (victim / "precious.txt").write_text("keep me")
    code, _, err = _replay(tmp_path, "log.mcap")
    assert code == 2 and len(err) == 1, err
    assert (victim / "precious.txt").read_text() == "keep me"
    shutil.rmtree(victim)


# --------------------------------------------------------------------- signals during start-up

#: run in a subprocess: the node's own main(), with SIGINT/SIGTERM sent to itself at a fixed point of start-up
START_UP_SIGNAL = """
import os, signal, sys, time
import rclpy
import rc_verifier.ros.node as n
where, sig, log_dir = sys.argv[1], getattr(signal, sys.argv[2]), sys.argv[3]

def signal_and_wait():
    # wait until the signal has been handled, so that the case is deterministic: main()'s handler sets an Event
    # (rclpy's handlers, before the fix, shut the context down from their own thread)
    os.kill(os.getpid(), sig)
    stop = getattr(signal.getsignal(sig), "__self__", None)
    deadline = time.monotonic() + 5.0
    while rclpy.ok() and not (stop is not None and stop.event.is_set()) and time.monotonic() < deadline:
        time.sleep(0.001)

class Node(n.VerifierNode):
    def create_publisher(self, msg_type, topic, *args, **kwargs):
        if where == "during construction" and topic == "~/witness_path":
            signal_and_wait()
        return super().create_publisher(msg_type, topic, *args, **kwargs)

    def __init__(self, *args, **kwargs):
        super().__init__(*args, **kwargs)
        if where == "after construction":
            signal_and_wait()

n.VerifierNode = Node
sys.exit(n.main(["--ros-args", "-p", "log_dir:=" + log_dir]))
"""
#: a signal inside VerifierNode() (after the log and the worker are opened, before the publishers exist) and
#: right after it (before the executor exists); before the fix: RCLError out of the constructor (SIGTERM) or a
#: KeyboardInterrupt before `node` was bound (SIGINT), a traceback, and the MCAP log never finalized
START_UP_CASES = [(where, sig) for where in ("during construction", "after construction") for sig in ("SIGINT", "SIGTERM")]


def launch_start_up_cases(root: Path) -> dict[tuple[str, str], tuple[subprocess.Popen, Path]]:
    """Start the START_UP_CASES subprocesses (discovery OFF); the ``procs`` fixture starts them with the node processes."""
    runs = {}
    for k, (where, sig) in enumerate(START_UP_CASES):
        log_dir = root / f"case{k}"
        log_dir.mkdir()
        lease = lease_domain()  # discovery is OFF, but the id stays unique anyway; released in ``procs``
        LEASES.append(lease)
        env = dict(os.environ, ROS_AUTOMATIC_DISCOVERY_RANGE="OFF", ROS_DOMAIN_ID=str(lease.domain_id))
        cmd = [sys.executable, "-c", START_UP_SIGNAL, where, sig, str(log_dir)]
        runs[(where, sig)] = (subprocess.Popen(cmd, env=env, stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True), log_dir)
    return runs


@pytest.fixture(scope="module")
def start_up_signals(procs: dict[str, NodeProc]) -> dict[tuple[str, str], tuple[int, str, Path]]:
    """(exit code, output, log dir) of each start-up case (started in ``procs``, alongside the node processes)."""
    out = {}
    for key, (proc, log_dir) in STARTED[("start-up",)].items():
        text, _ = proc.communicate(timeout=60)
        out[key] = (proc.returncode, text, log_dir)
    return out


def finalized(log_dir: Path) -> bool:
    (path,) = log_dir.glob("rc_verifier_*.mcap")
    with path.open("rb") as f:
        try:
            return make_reader(f).get_summary() is not None
        except Exception:
            return False


@pytest.mark.parametrize(("where", "sig"), START_UP_CASES)
def test_signal_during_start_up_exits_cleanly_with_a_finalized_log(
    start_up_signals: dict[tuple[str, str], tuple[int, str, Path]], where: str, sig: str
) -> None:
    """A signal while the node starts: exit 0, no traceback, the log finalized (its summary counts the start-up run)."""
    code, text, log_dir = start_up_signals[(where, sig)]
    assert "Traceback" not in text, text[-1500:]
    assert code == 0, text[-1500:]
    assert finalized(log_dir), "the MCAP log was not finalized"
    assert "run log" in text, text[-1500:]


def _crc_ok(data: bytes) -> bool:
    try:
        for _ in StreamReader(io.BytesIO(data), validate_crcs=True).records:
            pass
    except EndOfFile:
        pass
    except Exception:
        return False
    return True


def _silent_flip(data: bytes, skip: int = 0) -> tuple[int, int] | None:
    """(offset, end of its chunk) of a bit flip inside a chunk (after the first ``skip`` message chunks) that decodes
    without error but changes a message: only the CRC check can catch it."""

    def decode(b: bytes) -> list[bytes]:
        return [bytes(r.data) for r in StreamReader(io.BytesIO(b)).records if isinstance(r, Message)]

    base = decode(data)
    f = io.BytesIO(data)
    start, chunks = 8, 0
    for record in StreamReader(f, emit_chunks=True).records:
        end = f.tell()
        if isinstance(record, Chunk) and start > 64:
            chunks += 1
            if chunks <= skip:
                start = end
                continue
            for offset in range(end - len(record.data), end):
                flipped = bytearray(data)
                flipped[offset] ^= 0x80
                try:
                    got = decode(bytes(flipped))
                except Exception:
                    continue
                if len(got) == len(base) and got != base and not _crc_ok(bytes(flipped)):
                    return offset, end  # silent without the CRC check, caught with it: what the fix must do
        start = end
    return None


def test_torn_reader_stops_at_a_corrupted_chunk(sample_log: bytes, tmp_path: Path) -> None:
    """A silent bit flip in a chunk of a torn log: the reader keeps the messages before that chunk, none after, and says
    where and why it stopped; in the first message chunk it refuses the file naming the CRC failure."""
    found = _silent_flip(sample_log, skip=3)
    if found is None:
        pytest.skip("no bit flip in this log decodes silently")
    offset, chunk_end = found
    flipped = bytearray(sample_log)
    flipped[offset] ^= 0x80
    path = tmp_path / "flipped-and-torn.mcap"
    path.write_bytes(bytes(flipped[: len(flipped) - 2000]))  # no summary: the torn-file path
    bag = BagReader(path)
    assert bag.truncation is not None and bag.truncation.offset < chunk_end, bag.truncation
    assert "fails its CRC check" in bag.truncation.reason and f"byte {bag.truncation.offset}" in bag.truncation.reason
    intact = [bytes(r.data) for r in StreamReader(io.BytesIO(sample_log)).records if isinstance(r, Message)]
    assert len(bag.records) >= 3  # the chunks before the corrupted one
    assert [r.raw for r in sorted(bag.records, key=lambda r: r.index)] == intact[: len(bag.records)]  # nothing corrupted kept
    assert "fails its CRC check" in bag.truncation.describe()

    first = _silent_flip(sample_log)
    assert first is not None
    flipped = bytearray(sample_log)
    flipped[first[0]] ^= 0x80
    path.write_bytes(bytes(flipped[: len(flipped) - 2000]))
    with pytest.raises(BagError, match=r"fails its CRC check.*not one complete message before the cut"):
        BagReader(path)
