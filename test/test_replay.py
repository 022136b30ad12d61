"""Offline replay (``rc-verifier replay``): the sample bags pass their own regression gate, and bad bags fail in one line.

The sample bags in ``bags/`` were recorded from the real node (``scripts/record_sample_bags.py``);
their recorded verdicts are the engine's at recording time, so ``--check`` on them is the gate that
an engine change keeps every verdict. Runs go through ``rc_verifier.cli.main`` in-process; one test
runs the replay in a subprocess with every ROS module blocked, to show that it needs none.
"""

from __future__ import annotations

import dataclasses
import json
import math
import os
import shutil
import subprocess
import sys
import time
from collections.abc import Callable
from pathlib import Path
from typing import Any

import numpy as np
import pytest
from replay_helpers import LANE, NODE_LOG, REPO, SQLITE, one_error_line, rewrite_mcap, run

from rc_verifier.bagio import STATUS_TYPE, BagReader, BagWriter, OutTopic, shipped_definitions, string_msg
from rc_verifier.replay import DEFAULT_TOPICS, Config, Inputs, ReplayError, config_text, effective
from rc_verifier.runconfig import RunConfig


def copy_bag(src: Path, dst: Path, *, drop: tuple[str, ...] = (), edit: Callable[[str, Any], Any] | None = None,
             extra: tuple[tuple[str, str, int, Any], ...] = ()) -> Path:
    """A copy of ``src`` as a new mcap bag without the ``drop`` topics; ``edit(topic, msg)`` may change decoded messages.

    Recorded topics keep their recorded definitions (the messages are encoded again with them); ``extra``
    messages (topic, type, time, message of our typestore) go on topics of our definitions.
    """
    reader = BagReader(src)
    writer = BagWriter(dst)
    for topic, info in reader.topics.items():
        if topic not in drop:
            writer.add_topic(OutTopic(topic, info.msgtype, info.qos, info.msgdef if info.msgdef_format == "ros2msg" else "", info.digest))
    for topic, msgtype, _, _ in extra:
        writer.add_topic(OutTopic(topic, msgtype))
    for record in reader.messages():
        if record.topic in drop:
            continue
        raw = reader.encode(edit(record.topic, reader.decode(record)), record.msgtype) if edit else record.raw
        writer.write_raw(record.topic, record.time_ns, raw)
    for topic, _, t, msg in extra:
        writer.write(topic, t, msg)
    writer.close()
    return dst


# ------------------------------------------------------------------------------------ sample bags


@pytest.mark.parametrize("bag", [LANE, NODE_LOG], ids=["mcap-bag", "bare-node-log"])
def test_sample_bags_pass_check(capsys: pytest.CaptureFixture[str], tmp_path: Path, bag: Path) -> None:
    code, out, err = run(capsys, "replay", str(bag), "--check", "--out", str(tmp_path / "out"))
    assert code == 0, out + err
    assert "check: all 8 replayed verdicts match the recorded ones" in out
    for verdict in ("VERIFIED", "FALSIFIED", "INCONCLUSIVE", "ERROR"):
        assert f" {verdict} " in out
    assert "ControllerParams.values[0] (kp): nan is not a finite number" in out
    assert "skipped: ControllerParams #3" in out and "superseded" in out
    assert "configuration change  eps=0.4" in out
    assert err == ""


def test_json_structure_and_output_bag(capsys: pytest.CaptureFixture[str], tmp_path: Path) -> None:
    out_bag = tmp_path / "replayed"
    code, out, _ = run(capsys, "replay", str(LANE), "--json", "--out", str(out_bag))
    assert code == 0
    data = json.loads(out)
    assert data["schema_version"] == 1 and data["storage"] == "mcap" and data["rule"] == "recorded verdicts"
    assert data["topics"] == DEFAULT_TOPICS and data["truncated"] is None and data["differences"] == []
    rows = data["rows"]
    assert [r["run_id"] for r in rows] == [1, 2, 3, 4, 0, 6, 7, 8]
    assert [r["source"] for r in rows] == ["start-up", "bounds", "params", "bounds", "params", "params", "config", "bounds"]
    for r in rows:
        assert set(r) >= {"time", "changed", "verdict", "robustness", "compute_time", "recorded", "match", "params", "input_box"}
        assert r["match"] is True and r["recorded"]["verdict"] == r["verdict"]
        assert r["time"] >= 0
    assert rows[1]["input_box"] == {"w": [-1.0, 1.0]} and rows[1]["params"] == {"kp": 1.0, "kd": 1.2}
    assert rows[4]["verdict"] == "ERROR" and (rows[4]["params_seq"], rows[4]["bounds_seq"]) == (2, 2)
    assert rows[6]["eps"] == 0.4 and rows[6]["config_index"] == 1
    assert [s["trigger"] for s in data["skipped"]] == ["ControllerParams #3"]
    assert rows[1]["verify_args"][:3] == ["lane-keeping", "--eps", "0.2"]
    # the output bag carries the inputs, the configurations and the replayed statuses, and replays to the same verdicts
    replayed = BagReader(out_bag)
    assert replayed.storage == "mcap" and replayed.topics["/rc_verifier/status"].count == len(rows)
    assert replayed.topics["/rc_verifier/controller_params"].count == 4 and replayed.topics["/rc_verifier/config"].count == 2
    code, out, _ = run(capsys, "replay", str(out_bag), "--check", "--out", str(tmp_path / "again"))
    assert code == 0 and "check: all 8 replayed verdicts match" in out


def test_all_reruns_the_superseded_input(capsys: pytest.CaptureFixture[str], tmp_path: Path) -> None:
    code, out, _ = run(capsys, "replay", str(LANE), "--all", "--json", "--out", str(tmp_path / "out"))
    assert code == 0
    data = json.loads(out)
    assert data["rule"] == "all" and data["skipped"] == []
    superseded = next(r for r in data["rows"] if r["trigger"] == "ControllerParams #3")
    assert superseded["params"] == {"kp": 0.1, "kd": 0.1} and superseded["recorded"] is None and superseded["run_id"] == 5
    assert superseded["verdict"] in ("VERIFIED", "FALSIFIED", "INCONCLUSIVE", "OVER_BUDGET")
    assert len(data["rows"]) == 9


def test_without_statuses_the_timing_rule_decides(
    capsys: pytest.CaptureFixture[str], tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    """The superseded input's run (kp = kd = 0.1) is made to outlast the gap to the next input, as it did on the robot."""
    import rc_verifier.core.verify as verify_module
    from rc_verifier.core.errors import Cancelled

    real = verify_module.verify

    def slow_for_kp_01(problem, *args, cancel=None, **kwargs):
        if problem.params.get("kp") == 0.1 and cancel is not None:
            while not cancel():  # a run longer than the gap: the replay's cancel hook fires
                time.sleep(0.005)
            raise Cancelled("cancelled")
        return real(problem, *args, cancel=cancel, **kwargs)

    monkeypatch.setattr(verify_module, "verify", slow_for_kp_01)
    bag = copy_bag(LANE, tmp_path / "no_status", drop=("/rc_verifier/status",))
    code, out, _ = run(capsys, "replay", str(bag), "--out", str(tmp_path / "out"))
    assert code == 0, out
    assert "no statuses in the bag" in out
    assert "skipped: ControllerParams #3" in out and "before the replayed run finished" in out
    assert out.count("\n   ") >= 8
    code, _, err = run(capsys, "replay", str(bag), "--check", "--out", str(tmp_path / "out"))
    assert code == 2 and "has no final VerificationStatus" in one_error_line(err)


def test_sqlite3_bag_replays_without_any_ros_module(tmp_path: Path) -> None:
    """The sqlite3 bag, in a subprocess where rclpy and every ROS message package fail to import."""
    blocked = ["rclpy", "rosidl_runtime_py", "rc_verifier_msgs", "std_msgs", "builtin_interfaces", "rpyutils", "rosidl_parser"]
    code = (
        "import sys\n"
        f"for name in {blocked!r}: sys.modules[name] = None\n"
        "from rc_verifier.cli import main\n"
        f"code = main(['replay', {str(SQLITE)!r}, '--check', '--out', {str(tmp_path / 'out')!r}])\n"
        f"loaded = [m for m in sys.modules if m.split('.')[0] in {blocked!r} and sys.modules[m] is not None]\n"
        "print('LOADED', loaded)\n"
        "sys.exit(code)\n"
    )
    proc = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=120, cwd=REPO)
    assert proc.returncode == 0, proc.stdout + proc.stderr
    assert "(sqlite3)" in proc.stdout and "check: all 7 replayed verdicts match" in proc.stdout
    assert "DisturbanceBounds.lower[0] (w): -4 leaves the declared box" in proc.stdout
    assert "LOADED []" in proc.stdout


def test_metadata_fallback_for_a_log_without_config_topic(capsys: pytest.CaptureFixture[str], tmp_path: Path) -> None:
    """A node log of before ~/config: the configuration comes from its rc_verifier.problem metadata."""
    out = rewrite_mcap(NODE_LOG, tmp_path / "old_log.mcap", keep=lambda topic, i: topic != "/rc_verifier/config")
    code, text, err = run(capsys, "replay", str(out), "--check", "--out", str(tmp_path / "out"))
    assert code == 0, text + err
    assert "configuration from MCAP metadata rc_verifier.problem (2 records)" in text
    assert "check: all 8 replayed verdicts match" in text


def test_problem_flag_for_a_bag_without_configuration(capsys: pytest.CaptureFixture[str], tmp_path: Path) -> None:
    bag = copy_bag(SQLITE, tmp_path / "no_config", drop=("/rc_verifier/config",))
    code, _, err = run(capsys, "replay", str(bag), "--out", str(tmp_path / "out"))
    assert code == 2 and "no configuration" in one_error_line(err) and "--problem NAME" in err
    code, out, err = run(capsys, "replay", str(bag), "--problem", "lane-keeping", "--eps", "0.2", "--check", "--out", str(tmp_path / "out2"))
    assert code == 0, out + err
    assert "configuration from command line (--problem)" in out and "check: all 7 replayed verdicts match" in out


# ------------------------------------------------------------------------------------ the gate


def test_check_fails_on_a_tampered_verdict(capsys: pytest.CaptureFixture[str], tmp_path: Path) -> None:
    def tamper(topic: str, msg: Any) -> Any:
        if topic == "/rc_verifier/status" and msg.run_id == 2 and msg.verdict_label == "FALSIFIED":
            return dataclasses.replace(msg, verdict=0, verdict_label="VERIFIED")
        return msg

    bag = copy_bag(LANE, tmp_path / "tampered", edit=tamper)
    code, out, err = run(capsys, "replay", str(bag), "--check", "--out", str(tmp_path / "out"))
    assert code == 1, out + err
    assert "check: 1 of 8 replayed verdicts differ from the recorded ones:" in out
    assert "differs: run 2 at" in out and "recorded VERIFIED, replayed FALSIFIED" in out
    assert "<< differs" in out
    code, out, _ = run(capsys, "replay", str(bag), "--out", str(tmp_path / "out"))
    assert code == 0  # without --check a difference is shown, not fatal


# ------------------------------------------------------------------------------------ errors


def test_missing_path(capsys: pytest.CaptureFixture[str], tmp_path: Path) -> None:
    code, _, err = run(capsys, "replay", str(tmp_path / "nope"))
    assert code == 2 and "no such file or directory" in one_error_line(err)


def make_corrupt(kind: str, d: Path) -> Path:
    """A file or directory that is not a readable bag."""
    if kind == "random-mcap":
        (d / "junk.mcap").write_bytes(os.urandom(4096))
        return d / "junk.mcap"
    if kind == "empty-mcap":
        (d / "empty.mcap").write_bytes(b"")
        return d / "empty.mcap"
    if kind == "corrupt-sqlite":
        (d / "x.db3").write_bytes(b"SQLite format 3\x00" + os.urandom(2000))
        return d / "x.db3"
    if kind == "corrupt-metadata":
        (d / "dir").mkdir()
        (d / "dir" / "metadata.yaml").write_text("rosbag2_bagfile_information: [")
        return d / "dir"
    (d / "notes.txt").write_text("hello")
    return d / "notes.txt"


@pytest.mark.parametrize("kind", ["random-mcap", "empty-mcap", "corrupt-sqlite", "corrupt-metadata", "not-a-bag"])
def test_corrupt_bags(capsys: pytest.CaptureFixture[str], tmp_path: Path, kind: str) -> None:
    path = make_corrupt(kind, tmp_path)
    code, out, err = run(capsys, "replay", str(path), "--out", str(tmp_path / "out"))
    assert code == 2 and out == ""
    assert str(path) in one_error_line(err)


def test_truncated_mcap_replays_the_complete_part(capsys: pytest.CaptureFixture[str], tmp_path: Path) -> None:
    data = NODE_LOG.read_bytes()
    cut = tmp_path / "torn.mcap"
    cut.write_bytes(data[: int(len(data) * 0.55)])
    code, out, err = run(capsys, "replay", str(cut), "--check", "--out", str(tmp_path / "out"))
    assert code == 2
    line = one_error_line(err)
    assert "is truncated" in line and "stopped after" in line and f"of {int(len(data) * 0.55)} bytes" in line
    assert "replayed the" in line and "runs before the cut" in line
    assert "check: all" in out and " VERIFIED " in out  # the complete part was replayed and agrees
    rows = [ln for ln in out.splitlines() if ln[:8].strip().replace(".", "").isdigit()]
    assert 1 <= len(rows) < 8
    code, out, err = run(capsys, "replay", str(cut), "--json", "--out", str(tmp_path / "out"))
    assert code == 2 and json.loads(out)["truncated"]["size"] == int(len(data) * 0.55)


def test_truncated_single_chunk_bag_says_nothing_survived(capsys: pytest.CaptureFixture[str], tmp_path: Path) -> None:
    bag = tmp_path / "torn_bag"
    shutil.copytree(LANE, bag)
    file = bag / "lane_tuning.mcap"
    file.write_bytes(file.read_bytes()[: file.stat().st_size // 2])  # rosbags writes one chunk per MiB: inside it
    code, _, err = run(capsys, "replay", str(bag), "--out", str(tmp_path / "out"))
    assert code == 2 and "truncated" in one_error_line(err) and "not one complete message" in err


def test_missing_topic(capsys: pytest.CaptureFixture[str], tmp_path: Path) -> None:
    code, _, err = run(capsys, "replay", str(LANE), "--params-topic", "/tuner/gains", "--out", str(tmp_path / "out"))
    assert code == 2 and "no topic /tuner/gains (--params-topic)" in one_error_line(err)
    inputs = ("/rc_verifier/config", "/rc_verifier/controller_params", "/rc_verifier/disturbance_bounds")
    bag = copy_bag(SQLITE, tmp_path / "only_status", drop=inputs)
    code, _, err = run(capsys, "replay", str(bag), "--out", str(tmp_path / "out"))
    assert code == 2 and "nothing to replay" in one_error_line(err)


def test_unknown_message_type(capsys: pytest.CaptureFixture[str], tmp_path: Path) -> None:
    params = "/rc_verifier/controller_params"
    bag = copy_bag(SQLITE, tmp_path / "wrong_type", drop=(params,), extra=((params, "std_msgs/msg/String", 1, string_msg("kp=2")),))
    code, _, err = run(capsys, "replay", str(bag), "--out", str(tmp_path / "out"))
    line = one_error_line(err)
    assert code == 2 and "unknown message type 'std_msgs/msg/String' on /rc_verifier/controller_params" in line
    assert "expected rc_verifier_msgs/msg/ControllerParams" in line


def test_existing_output_is_not_overwritten(capsys: pytest.CaptureFixture[str], tmp_path: Path) -> None:
    (tmp_path / "mine").mkdir()
    code, _, err = run(capsys, "replay", str(SQLITE), "--out", str(tmp_path / "mine"))
    assert code == 2 and "exists and is not an earlier replay output" in one_error_line(err)


# ------------------------------------------------------------------------------------ agreement with the node


def test_shipped_definitions_are_the_interface_package() -> None:
    shipped = shipped_definitions()
    for path in sorted((REPO / "msg_defs" / "msg").glob("*.msg")):
        assert shipped[f"rc_verifier_msgs/msg/{path.stem}"] == path.read_text(encoding="utf-8"), path.name
    assert len(shipped) == len(list((REPO / "msg_defs" / "msg").glob("*.msg")))


def test_effective_and_status_agree_with_the_node() -> None:
    """The replay's copies of the node's rules: effective() and the VerificationStatus of a result."""
    pytest.importorskip("rclpy")
    from rc_verifier.core.registry import get_problem
    from rc_verifier.core.verify import verify
    from rc_verifier.replay import Row, status_msg
    from rc_verifier.ros import convert
    from rc_verifier.ros import node as ros_node

    problem = get_problem("lane-keeping")
    run = RunConfig(problem, 0.2, "", "tree", 1e6, {"kd": 1.5}, {"w": (-1.0, 1.0)})
    config = Config(run, 0, "test")
    for params, bounds in (({}, {}), ({"kp": 2.0}, {}), ({"kp": 2.0, "kd": 0.5}, {"w": (-0.2, 0.1)})):
        node_in = ros_node.Inputs(params, 1, 0, bounds, 1, 0)
        assert effective(config, Inputs(params, 1, 0, bounds, 1, 0)) == ros_node.effective(run, node_in)
    result = verify(problem.with_params({"kp": 1.0, "kd": 1.2}).with_input_box([-1.0], [1.0]), 0.2).to_dict()
    row = Row(0, "bounds", "DisturbanceBounds #1", "", 0, 0, 1, config, Inputs(bounds={"w": (-1.0, 1.0)}, bounds_seq=1), run_id=2)
    row.result, row.verdict = result, str(result["verdict"]).upper()
    row.robustness, row.compute_time, row.detail = float(result["robustness"]), float(result["wall_time"]), result["message"]
    mine, theirs = status_msg(row, 0), convert.status_from_result(result)
    for name in theirs.get_fields_and_field_types():
        if name in ("header", "run_id", "params_seq", "params_stamp", "bounds_seq", "bounds_stamp"):
            continue
        a, b = getattr(mine, name), getattr(theirs, name)
        if name == "witness":
            assert list(a.times) == list(b.times) and list(a.states) == list(b.states) and a.g == b.g and a.genuine == b.genuine
        elif isinstance(b, float) and math.isnan(b):
            assert math.isnan(a), name
        else:
            assert (list(a) if hasattr(a, "__len__") and not isinstance(a, str) else a) == (
                list(b) if hasattr(b, "__len__") and not isinstance(b, str) else b
            ), name


def test_config_json_reads_back() -> None:
    """The ~/config JSON the node writes (RunConfig.to_json) and an old one (schema 1: mode, sorted keys) read back."""
    from rc_verifier.core.registry import get_problem
    from rc_verifier.replay import config_from_json

    problem = get_problem("paper-1")
    text = RunConfig(problem, 0.3, budget=5e6, bounds={"u": (6.0, 7.0)}).to_json(
        next_run_id=4, reason="parameters eps changed", starts_run=True
    )
    config = config_from_json(text, 10, "test", [])
    assert config.problem is not None and config.problem.state_names == problem.state_names  # order kept
    assert (config.eps, config.mode, config.budget, config.params, config.bounds) == (0.3, "auto", 5e6, {}, {"u": (6.0, 7.0)})
    assert (config.run.run_method, config.run.run_search, config.next_run_id, config.starts_run) == ("auto", "", 4, True)
    assert config.json() == text  # the recorded text is what the output bag carries
    old = json.loads(text)
    for key in ("method", "search"):
        del old[key]
    old.update(schema_version=1, mode="grid", next_run_id=None)
    config = config_from_json(json.dumps(old, sort_keys=True), 10, "test", [])
    assert (config.run.run_method, config.run.run_search, config.mode, config.next_run_id) == ("uniform", "grid", "grid", None)
    with pytest.warns(DeprecationWarning, match="config_text"):
        assert config_text(config) == config.json()
    with pytest.raises(ReplayError, match=r"^test: .*not an rc_verifier configuration"):
        config_from_json("[1, 2]", 10, "test", [])
    assert STATUS_TYPE == "rc_verifier_msgs/msg/VerificationStatus"


def test_problem_change_drops_the_inputs(capsys: pytest.CaptureFixture[str], tmp_path: Path) -> None:
    """A configuration for another problem: the node's inputs are dropped, the message seqs go on counting."""
    from rc_verifier.bagio import BOUNDS_TYPE, CONFIG_TYPE, PARAMS_TYPE, header_msg, msg_class
    from rc_verifier.core.registry import get_problem

    def config(name: str, eps: float, next_run: int) -> Any:
        return string_msg(Config(RunConfig(get_problem(name), eps, budget=1e6), 0, "test", next_run, True).json())

    params = msg_class(PARAMS_TYPE)(header=header_msg(0), names=["kp", "kd"], values=np.array([0.5, 0.5]))
    bounds = msg_class(BOUNDS_TYPE)(header=header_msg(0), names=["u"], lower=np.array([6.0]), upper=np.array([7.0]))
    bad = msg_class(PARAMS_TYPE)(header=header_msg(0), names=["kp"], values=np.array([1.0]))  # paper-1 has no kp
    s = 1_000_000_000
    writer = BagWriter(tmp_path / "switch")
    for topic, msgtype in ((DEFAULT_TOPICS["config"], CONFIG_TYPE), (DEFAULT_TOPICS["params"], PARAMS_TYPE), (DEFAULT_TOPICS["bounds"], BOUNDS_TYPE)):
        writer.add_topic(OutTopic(topic, msgtype))
    writer.write(DEFAULT_TOPICS["config"], 1 * s, config("lane-keeping", 0.2, 1))
    writer.write(DEFAULT_TOPICS["params"], 2 * s, params)
    writer.write(DEFAULT_TOPICS["config"], 3 * s, config("paper-1", 0.2, 3))
    writer.write(DEFAULT_TOPICS["params"], 4 * s, bad)
    writer.write(DEFAULT_TOPICS["bounds"], 5 * s, bounds)
    writer.close()
    code, out, err = run(capsys, "replay", str(tmp_path / "switch"), "--json", "--out", str(tmp_path / "out"))
    assert code == 0, err
    rows = json.loads(out)["rows"]
    assert [(r["problem"], r["source"], r["params_seq"], r["bounds_seq"]) for r in rows] == [
        ("lane-keeping", "start-up", 0, 0),
        ("lane-keeping", "params", 1, 0),
        ("paper-1", "config", 0, 0),  # inputs dropped
        ("paper-1", "params", 2, 0),  # a bad message: kp is no parameter of paper-1
        ("paper-1", "bounds", 0, 1),
    ]
    assert [r["run_id"] for r in rows] == [1, 2, 3, 0, 4]
    assert rows[3]["verdict"] == "ERROR" and "ControllerParams.names[0]: unknown parameter 'kp'" in rows[3]["detail"]
    assert rows[4]["input_box"] == {"u": [6.0, 7.0]} and rows[4]["verdict"] == "VERIFIED"
    assert rows[2]["changed"].startswith("problem=paper-1")


def test_module_entry_is_the_cli(tmp_path: Path) -> None:
    """``python -m rc_verifier.replay BAG`` is ``rc-verifier replay BAG``: the same exit code and one error line."""
    proc = subprocess.run([sys.executable, "-m", "rc_verifier.replay", str(tmp_path / "nope")], capture_output=True, text=True, timeout=120)
    assert proc.returncode == 2 and "no such file" in one_error_line(proc.stderr), proc.stderr


def test_reader_streams_in_order_and_inputs_keep_their_definitions(capsys: pytest.CaptureFixture[str], tmp_path: Path) -> None:
    """BagReader streams every message in log-time order (a topic filter keeps the same messages), metadata comes from
    the summary, and the replay's output bag carries the recorded inputs with the definitions they were recorded with."""
    params_topic = DEFAULT_TOPICS["params"]
    reader = BagReader(NODE_LOG)
    every = list(reader.messages())
    assert len(every) == sum(t.count for t in reader.topics.values()) and [r.index for r in every] == list(range(len(every)))
    assert [r.time_ns for r in every] == sorted(r.time_ns for r in every)
    assert (reader.start_ns, reader.end_ns) == (every[0].time_ns, every[-1].time_ns)
    assert [r.raw for r in reader.messages({params_topic})] == [r.raw for r in every if r.topic == params_topic]
    assert [name for name, _ in reader.metadata].count("rc_verifier.problem") == 2
    code, _, err = run(capsys, "replay", str(NODE_LOG), "--out", str(tmp_path / "out"))
    assert code == 0, err
    written = BagReader(tmp_path / "out")
    assert written.topics[params_topic].msgdef == reader.topics[params_topic].msgdef != ""
    assert [r.raw for r in written.messages({params_topic})] == [r.raw for r in every if r.topic == params_topic]
