"""The node as its own process in a test: start it in a leased DDS domain, stop it, clean up after it.

One copy of what test_node_process.py, test_colcon_build.py, test_reliability_faults.py and the stress
tests each wrote out before: a process that has to be SIGKILLed cannot remove its Fast DDS
shared-memory files, so whoever killed it removes the ones that appeared since the test began.
"""

from __future__ import annotations

import contextlib
import glob
import os
import signal
import subprocess
import time
from collections.abc import Callable, Iterable, Iterator, Mapping, Sequence
from dataclasses import dataclass
from pathlib import Path

import pytest

from rc_verifier.ros.harness import DomainLease, Session, lease_domain

#: how long a node may take to exit after SIGINT/SIGTERM before the test calls it hung; a hang guard only:
#: the shutdown times themselves are measured by test/stress/test_stress_signals.py (32 shutdowns a run)
EXIT_HANG_S = 10.0


def shm_files() -> set[str]:
    """The Fast DDS shared-memory files on this machine now."""
    return set(glob.glob("/dev/shm/fastrtps_*") + glob.glob("/dev/shm/sem.fastrtps_*"))


def remove_shm_left(before: set[str]) -> None:
    """Remove the shared-memory files that appeared since ``before`` (a SIGKILLed participant leaves its own)."""
    for path in shm_files() - before:
        with contextlib.suppress(OSError):
            os.unlink(path)


def kill_and_reap(procs: Iterable[subprocess.Popen]) -> bool:
    """SIGKILL those of ``procs`` still running and wait for all; True if any of them ended by SIGKILL."""
    killed = False
    for proc in procs:
        if proc.poll() is None:
            proc.kill()
        proc.wait()
        killed |= proc.returncode == -signal.SIGKILL
    return killed


def loopback_env(domain_id: int, base: Mapping[str, str] | None = None) -> dict[str, str]:
    """``base`` (default: this process's environment) with DDS on the loopback only, in ``domain_id``."""
    env = dict(os.environ if base is None else base)
    env.update(ROS_AUTOMATIC_DISCOVERY_RANGE="LOCALHOST", ROS_DOMAIN_ID=str(domain_id))
    return env


def stop(proc: subprocess.Popen, sig: int = signal.SIGINT, timeout: float = EXIT_HANG_S) -> int:
    """Send ``sig`` and wait: the exit code; a process still running ``timeout`` s later is killed and the test fails."""
    proc.send_signal(sig)
    try:
        return proc.wait(timeout=timeout)
    except subprocess.TimeoutExpired:
        proc.kill()
        proc.wait()
        pytest.fail(f"the process did not exit within {timeout:g} s of {signal.Signals(sig).name}")


def wait_for(predicate: Callable[[], object], timeout: float, what: str, proc: subprocess.Popen | None = None) -> None:
    """Poll ``predicate()`` until true; fail naming ``what`` after ``timeout`` s, or at once if ``proc`` exits."""
    deadline = time.monotonic() + timeout
    while not predicate():
        if proc is not None and proc.poll() is not None:
            pytest.fail(f"the process exited with {proc.returncode} while waiting for {what}")
        if time.monotonic() > deadline:
            pytest.fail(f"no {what} within {timeout:g} s")
        time.sleep(0.05)


@dataclass
class NodeProcess:
    """A started process, its output file, and the ROS session of the test in the same leased domain."""

    proc: subprocess.Popen
    session: Session
    lease: DomainLease
    output: Path

    def text(self) -> str:
        """What the process wrote to stdout and stderr so far."""
        return self.output.read_text(errors="replace")


@contextlib.contextmanager
def node_process(
    cmd: Sequence[str], output: Path, *, cwd: Path, env: Mapping[str, str] | None = None
) -> Iterator[NodeProcess]:
    """Start ``cmd`` (its output into the file ``output``) in a domain leased for it and a session of the test.

    On leaving, whatever happened: a process still running is SIGKILLed, the session is closed (which
    releases the lease), and shared-memory files left by a killed process are removed.
    """
    lease = lease_domain()  # the process and the session share it; released by session.close()
    shm_before = shm_files()
    with output.open("w") as out:
        proc = subprocess.Popen(list(cmd), env=loopback_env(lease.domain_id, env), stdout=out, stderr=subprocess.STDOUT, cwd=cwd)
    try:
        session = Session(lease, discovery="LOCALHOST")
    except BaseException:
        kill_and_reap([proc])
        lease.release()
        raise
    try:
        yield NodeProcess(proc, session, lease, output)
    finally:
        killed = kill_and_reap([proc])
        session.close()
        if killed:
            remove_shm_left(shm_before)
