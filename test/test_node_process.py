"""The installed executable ``.venv/lib/rc_verifier/node`` as a separate process, over DDS on the loopback.

(The colcon-installed ``install/rc_verifier/lib/rc_verifier/node`` is started the same way, with a
namespace, in test_colcon_build.py, which owns the one colcon build.)

It runs with ROS_AUTOMATIC_DISCOVERY_RANGE=LOCALHOST and a domain id of its own, with the
installed parameter YAML; the test talks to it, sends SIGINT and checks that it exits within 2 s
having finalized its MCAP log. Fast DDS shared-memory files left by a process we had to kill are
removed at the end.
"""

from __future__ import annotations

import contextlib
import glob
import os
import re
import signal
import subprocess
import sys
import time
from pathlib import Path
from typing import Any

import pytest
import yaml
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


@pytest.mark.skipif(not EXE.exists(), reason="run `make setup` (scripts/build_msgs.sh installs the launcher)")
def test_params_file_applies_under_a_namespace(tmp_path: Path) -> None:
    """``-r __ns:=/ns --params-file F``: the node answers on /ns/rc_verifier/* with F's ε, not the default.

    Why: a file keyed by the node's name (``rc_verifier:``) matches only /rc_verifier, so the launch
    file's namespace argument silently dropped every parameter; the installed file is keyed ``/**``.
    """
    eps = 0.25  # the node's default is 0.2: only the file can have set this
    text, n = re.subn(r"(?m)^(\s+eps:\s*)[0-9.eE+-]+", rf"\g<1>{eps}", PARAMS.read_text())
    assert n == 1 and yaml.safe_load(text)["/**"]["ros__parameters"]["eps"] == eps
    params = tmp_path / "params.yaml"
    params.write_text(text)
    lease = lease_domain()
    env = dict(os.environ, ROS_AUTOMATIC_DISCOVERY_RANGE="LOCALHOST", ROS_DOMAIN_ID=str(lease.domain_id))
    shm_before = _shm()
    out = (tmp_path / "node.log").open("w")
    cmd = [str(EXE), "--ros-args", "-r", "__ns:=/ns", "--params-file", str(params)]
    proc = subprocess.Popen(cmd, env=env, stdout=out, stderr=subprocess.STDOUT, cwd=tmp_path)
    killed = False
    session = Session(lease, discovery="LOCALHOST")
    try:
        client = VerifierClient(session, target="/ns/rc_verifier")
        client.wait_connected(timeout=20.0)
        first = client.wait_final(run_id=1, timeout=20.0)
        assert first.eps == pytest.approx(eps), (first.eps, first.detail)
        assert first.verdict != VerificationStatus.ERROR, first.detail
        seq = client.send_bounds(["w"], [-1.0], [1.0])  # and it takes inputs on its namespaced topics
        falsified = client.wait_final(bounds_seq=seq)
        assert falsified.verdict == VerificationStatus.FALSIFIED and falsified.eps == pytest.approx(eps)
        proc.send_signal(signal.SIGINT)
        code = proc.wait(timeout=5.0)
    finally:
        if proc.poll() is None:
            proc.kill()
            killed = True
            proc.wait()
        session.close()
        out.close()
        if killed:
            for path in _shm() - shm_before:
                with contextlib.suppress(OSError):
                    os.unlink(path)
    assert code == 0, (tmp_path / "node.log").read_text()
