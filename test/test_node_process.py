"""The installed executable ``.venv/lib/rc_verifier/node`` as a separate process, over DDS on the loopback.

It runs with ROS_AUTOMATIC_DISCOVERY_RANGE=LOCALHOST and a domain id of its own, with the
installed parameter YAML; the test talks to it, sends SIGINT and checks that it exits within 2 s
having finalized its MCAP log. Fast DDS shared-memory files left by a process we had to kill are
removed at the end.
"""

from __future__ import annotations

import contextlib
import glob
import os
import signal
import subprocess
import sys
import time
from pathlib import Path
from typing import Any

import pytest
from mcap.reader import make_reader
from rc_verifier_msgs.msg import VerificationStatus
from rosbags.highlevel import AnyReader

from rc_verifier.ros.harness import Session, VerifierClient, lease_domain

REPO = Path(__file__).resolve().parents[1]
EXE = Path(sys.prefix) / "lib" / "rc_verifier" / "node"
PARAMS = REPO / "launch_scripts" / "rc_verifier.params.yaml"


def _shm() -> set[str]:
    return set(glob.glob("/dev/shm/fastrtps_*") + glob.glob("/dev/shm/sem.fastrtps_*"))


@pytest.mark.skipif(not EXE.exists(), reason="run `make setup` (scripts/build_msgs.sh installs the launcher)")
def test_executable_over_dds_and_sigint(tmp_path: Path) -> None:
    lease = lease_domain()  # the node process and the session share it; released by session.close()
    domain = lease.domain_id
    env = dict(os.environ, ROS_AUTOMATIC_DISCOVERY_RANGE="LOCALHOST", ROS_DOMAIN_ID=str(domain))
    shm_before = _shm()
    out = (tmp_path / "node.log").open("w")
    cmd = [str(EXE), "--ros-args", "--params-file", str(PARAMS), "-p", f"log_dir:={tmp_path}"]
    proc = subprocess.Popen(cmd, env=env, stdout=out, stderr=subprocess.STDOUT, cwd=tmp_path)
    killed = False
    session = Session(lease, discovery="LOCALHOST")
    try:
        client = VerifierClient(session)
        client.wait_connected(timeout=20.0)
        first = client.wait_final(run_id=1, timeout=20.0)  # the YAML defaults: w in [-0.3, 0.3]
        assert first.verdict == VerificationStatus.VERIFIED, first.detail
        assert list(first.input_upper) == [0.3]
        seq = client.send_bounds(["w"], [-1.0], [1.0])
        falsified = client.wait_final(bounds_seq=seq)
        assert falsified.verdict == VerificationStatus.FALSIFIED and falsified.has_witness

        proc.send_signal(signal.SIGINT)
        sent = time.monotonic()
        try:
            code = proc.wait(timeout=5.0)
        except subprocess.TimeoutExpired:
            proc.kill()
            killed = True
            proc.wait()
            pytest.fail("the node did not exit within 5 s of SIGINT")
        took = time.monotonic() - sent
    finally:
        if proc.poll() is None:
            proc.kill()
            killed = True
            proc.wait()
        session.close()
        out.close()
        if killed:  # a SIGKILLed participant cannot remove its shared-memory files
            for path in _shm() - shm_before:
                with contextlib.suppress(OSError):
                    os.unlink(path)
    log_text = (tmp_path / "node.log").read_text()
    assert code == 0, log_text
    assert took < 2.0, f"exit took {took:.2f} s"

    (log,) = tmp_path.glob("rc_verifier_*.mcap")
    with log.open("rb") as f:
        summary = make_reader(f).get_summary()
    assert summary is not None and summary.statistics is not None, "the MCAP log was not finalized"
    with AnyReader([log]) as reader:
        statuses: list[Any] = [
            reader.deserialize(raw, c.msgtype) for c, _, raw in reader.messages() if c.topic == "/rc_verifier/status"
        ]
    labels = [m.verdict_label for m in statuses]
    assert labels == ["RUNNING", "VERIFIED", "RUNNING", "FALSIFIED"]
    assert f"run log {log}" in log_text
