"""The node's ~/config topic and the project's recorder: a recorded session replays offline to the same verdicts.

In-process (discovery OFF, a domain id of its own): the node, a BagRecorder and a client share one
Session. The node publishes its configuration latched at start and on each parameter change, and
logs it to its MCAP run log; the recorder writes a real rosbag2 bag that ``rc-verifier replay
--check`` accepts.
"""

from __future__ import annotations

import json
from pathlib import Path

import pytest
from rc_verifier_msgs.msg import ControllerParams, DisturbanceBounds, VerificationStatus
from rclpy.node import Node
from rclpy.parameter import Parameter
from std_msgs.msg import String

from rc_verifier.bagio import BagReader
from rc_verifier.cli import main
from rc_verifier.ros.harness import COLLECT, Session, VerifierClient
from rc_verifier.ros.node import VerifierNode
from rc_verifier.ros.recorder import BagRecorder, RecordedTopic


def test_config_topic_recorder_and_replay(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    bag = tmp_path / "session"
    session = Session()
    try:
        recorder = session.add(
            BagRecorder(
                bag,
                [
                    RecordedTopic("/rc_verifier/controller_params", ControllerParams),
                    RecordedTopic("/rc_verifier/disturbance_bounds", DisturbanceBounds),
                    RecordedTopic("/rc_verifier/status", VerificationStatus, latched=True),
                    RecordedTopic("/rc_verifier/config", String, latched=True),
                ],
                context=session.context,
            )
        )
        overrides = [
            Parameter("log_dir", value=str(tmp_path / "logs")),
            Parameter("disturbance.lower", value=[-0.3]),
            Parameter("disturbance.upper", value=[0.3]),
        ]
        node = session.add(VerifierNode(context=session.context, parameter_overrides=overrides))
        client = VerifierClient(session)
        configs: list[String] = []
        listener = session.add(Node("config_listener", context=session.context))
        listener.create_subscription(String, "/rc_verifier/config", configs.append, COLLECT)
        client.wait_connected()
        client.wait_until(lambda: client.params_pub.get_subscription_count() >= 2, 10.0, "the recorder to subscribe")
        assert client.wait_final(run_id=1).verdict == VerificationStatus.VERIFIED
        client.wait_final(bounds_seq=client.send_bounds(["w"], [-1.0], [1.0]))
        client.wait_final(params_seq=client.send_params(["kp"], [float("inf")]))
        node.set_parameters([Parameter("eps", value=0.3)])
        client.wait_until(lambda: len(configs) >= 2, 10.0, "the second configuration")
        client.wait_until(lambda: client.final(run_id=3), 20.0, "the run of the parameter change")
        # the recorder takes the same statuses in its own callback, maybe after the client's: wait for it
        client.wait_until(
            lambda: recorder.counts["/rc_verifier/status"] >= len(client.statuses), 10.0, "the recorder to write every status"
        )
        log_path = Path(node.log_path)
    finally:
        session.close()

    first, second = (json.loads(c.data) for c in configs[:2])
    assert first["problem"] == "lane-keeping" and first["eps"] == 0.2 and first["mode"] == "auto"  # mode kept for old readers
    assert (first["schema_version"], first["method"], first["search"]) == (2, "auto", "")  # method '' is auto: it is written
    assert first["controller"] == {"names": ["kp", "kd"], "values": [1.0, 1.2]}
    assert first["disturbance"] == {"names": ["w"], "lower": [-0.3], "upper": [0.3]}
    assert first["next_run_id"] == 1 and first["starts_run"] is True and first["reason"] == "start-up"
    assert list(first["problem_config"]["states"]) == ["e", "v"]
    assert second["eps"] == 0.3 and second["next_run_id"] == 3 and second["reason"] == "parameters eps changed"

    logged = BagReader(log_path)
    assert logged.topics["/rc_verifier/config"].count == 2
    assert [json.loads(logged.decode(r).data)["eps"] for r in logged.records if r.topic == "/rc_verifier/config"] == [0.2, 0.3]

    recorded = BagReader(bag)
    assert recorded.storage == "mcap" and not recorder.error
    assert recorded.topics["/rc_verifier/config"].count == 2 and recorded.topics["/rc_verifier/disturbance_bounds"].count == 1
    code = main(["replay", str(bag), "--check", "--out", str(tmp_path / "replayed")])
    out = capsys.readouterr().out
    assert code == 0, out
    assert "check: all 4 replayed verdicts match the recorded ones" in out
    assert "ControllerParams.values[0] (kp): inf is not a finite number" in out


def _my_lane_file(tmp_path: Path, eps: bool = True) -> Path:
    """lane-keeping under another name: a user's own system, not registered anywhere (``eps=False``: with no ε)."""
    import yaml

    from rc_verifier.core.registry import get_problem

    config = dict(get_problem("lane-keeping").config)
    config["name"] = "my-lane"
    if not eps:
        del config["eps"]
    path = tmp_path / "my_lane.yaml"
    path.write_text(yaml.safe_dump(config), encoding="utf-8")
    return path


def test_problem_file_parameter(session: Session, tmp_path: Path) -> None:
    """problem_file: a YAML problem read at start-up is the node's problem; its runs go to the worker by mapping."""
    path = _my_lane_file(tmp_path)
    node = session.add(
        VerifierNode(
            context=session.context,
            parameter_overrides=[
                Parameter("problem_file", value=str(path)),
                Parameter("disturbance.lower", value=[-0.3]),
                Parameter("disturbance.upper", value=[0.3]),
            ],
        )
    )
    client = VerifierClient(session)
    client.wait_connected()
    first = client.wait_final(run_id=1)
    assert first.problem == "my-lane" and first.verdict == VerificationStatus.VERIFIED, first.detail
    assert node.get_parameter("problem").value == "my-lane"
    unstable = client.wait_final(params_seq=client.send_params(["kp", "kd"], [0.0, -1.0]))
    assert unstable.problem == "my-lane" and unstable.verdict == VerificationStatus.FALSIFIED, unstable.detail


def test_problem_file_without_eps(session: Session, tmp_path: Path) -> None:
    """A problem file with no ε: the node's eps is 10 % of the spec's scale (|e| ≤ 0.5: 0.05), and its runs decide."""
    node = session.add(
        VerifierNode(
            context=session.context,
            parameter_overrides=[
                Parameter("problem_file", value=str(_my_lane_file(tmp_path, eps=False))),
                Parameter("disturbance.lower", value=[-0.3]),
                Parameter("disturbance.upper", value=[0.3]),
            ],
        )
    )
    assert node.get_parameter("eps").value == pytest.approx(0.05)
    client = VerifierClient(session)
    client.wait_connected()
    first = client.wait_final(run_id=1)
    assert first.verdict == VerificationStatus.VERIFIED and first.eps == pytest.approx(0.05), first.detail


@pytest.mark.parametrize(
    ("name", "text", "words"),
    [
        ("missing.yaml", None, "does not exist"),
        ("evil.py", "raise SystemExit('ran code')", "Python file"),
        ("broken.yaml", "name: [", "not valid YAML"),
    ],
)
def test_problem_file_errors(session: Session, tmp_path: Path, name: str, text: str | None, words: str) -> None:
    """A bad problem_file is a ConfigError naming the parameter (main prints one line, exit 2); a .py never runs."""
    from rc_verifier.ros.node import ConfigError

    path = tmp_path / name
    if text is not None:
        path.write_text(text, encoding="utf-8")
    with pytest.raises(ConfigError) as caught:
        VerifierNode(context=session.context, parameter_overrides=[Parameter("problem_file", value=str(path))])
    assert str(caught.value).startswith("parameter problem_file: ") and words in str(caught.value), caught.value
