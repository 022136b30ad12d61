"""The installed executable ``.venv/lib/rc_verifier/node`` as a separate process, over DDS on the loopback.

(The colcon-installed ``install/rc_verifier/lib/rc_verifier/node`` is started the same way, with a
namespace, in test_colcon_build.py, which owns the one colcon build.)

It runs with ROS_AUTOMATIC_DISCOVERY_RANGE=LOCALHOST and a domain id of its own, with the
installed parameter YAML; the test talks to it, sends SIGINT and checks that it exits with status 0
having finalized its MCAP log (test/node_process_helpers.py starts, stops and cleans up after it).
"""

from __future__ import annotations

import re
import signal
import sys
from pathlib import Path
from typing import Any

import pytest
import yaml
from mcap.reader import make_reader
from node_process_helpers import node_process, stop
from node_published import FIRST_RUN_S
from rc_verifier_msgs.msg import VerificationStatus
from rosbags.highlevel import AnyReader

from rc_verifier.ros.harness import VerifierClient

REPO = Path(__file__).resolve().parents[1]
EXE = Path(sys.prefix) / "lib" / "rc_verifier" / "node"
PARAMS = REPO / "launch_scripts" / "rc_verifier.params.yaml"


@pytest.mark.skipif(not EXE.exists(), reason="run `make setup` (scripts/build_msgs.sh installs the launcher)")
def test_executable_over_dds_and_sigint(tmp_path: Path) -> None:
    cmd = [str(EXE), "--ros-args", "--params-file", str(PARAMS), "-p", f"log_dir:={tmp_path}"]
    with node_process(cmd, tmp_path / "node.log", cwd=tmp_path) as node:
        client = VerifierClient(node.session)
        client.wait_connected(timeout=20.0)
        first = client.wait_final(run_id=1, timeout=FIRST_RUN_S)  # the YAML defaults: w in [-0.3, 0.3]
        assert first.verdict == VerificationStatus.VERIFIED, first.detail
        assert list(first.input_upper) == [0.3]
        seq = client.send_bounds(["w"], [-1.0], [1.0])
        falsified = client.wait_final(bounds_seq=seq)
        assert falsified.verdict == VerificationStatus.FALSIFIED and falsified.has_witness
        code = stop(node.proc, signal.SIGINT)  # how fast it exits is measured by test/stress/test_stress_signals.py
    log_text = node.text()
    assert code == 0, log_text

    (log,) = tmp_path.glob("rc_verifier_*.mcap")
    with log.open("rb") as f:
        summary = make_reader(f).get_summary()
    assert summary is not None and summary.statistics is not None, "the MCAP log was not finalized"
    with AnyReader([log]) as reader:
        statuses: list[Any] = [
            reader.deserialize(raw, c.msgtype) for c, _, raw in reader.messages() if c.topic == "/rc_verifier/status"
        ]
    # consecutive RUNNING statuses of one run are its progress (a run past ANYTIME_AFTER_S, e.g. a cold first run)
    labels = [(m.verdict_label, m.run_id) for m in statuses]
    collapsed = [pair for i, pair in enumerate(labels) if i == 0 or pair != labels[i - 1]]
    assert [label for label, _ in collapsed] == ["RUNNING", "VERIFIED", "RUNNING", "FALSIFIED"], labels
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
    cmd = [str(EXE), "--ros-args", "-r", "__ns:=/ns", "--params-file", str(params)]
    with node_process(cmd, tmp_path / "node.log", cwd=tmp_path) as node:
        client = VerifierClient(node.session, target="/ns/rc_verifier")
        client.wait_connected(timeout=20.0)
        first = client.wait_final(run_id=1, timeout=FIRST_RUN_S)
        assert first.eps == pytest.approx(eps), (first.eps, first.detail)
        assert first.verdict != VerificationStatus.ERROR, first.detail
        seq = client.send_bounds(["w"], [-1.0], [1.0])  # and it takes inputs on its namespaced topics
        falsified = client.wait_final(bounds_seq=seq)
        assert falsified.verdict == VerificationStatus.FALSIFIED and falsified.eps == pytest.approx(eps)
        code = stop(node.proc, signal.SIGINT)
    assert code == 0, node.text()
