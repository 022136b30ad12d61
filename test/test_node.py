"""The rc_verifier node in-process: verdicts and witnesses, latching, stale runs, bad input, parameters, worker death.

Each test gets its own rclpy Context (own domain id, discovery OFF: nothing leaves the process)
and its own executor thread (``rc_verifier.ros.harness.Session``), shut down at the end.
Timings: the lane-keeping runs used here take 0.05-0.6 s, except the deliberately long one
(eps=0.02, w in [-0.3, 0.3], kp=1, kd=1.2: several seconds), which is only ever cancelled.
"""

from __future__ import annotations

import ast
import math
import os
import signal
from pathlib import Path as FsPath
from typing import Any

import pytest
import yaml
from diagnostic_msgs.msg import DiagnosticStatus
from rc_verifier_msgs.msg import VerificationStatus
from rclpy.parameter import Parameter

from rc_verifier.ros import convert
from rc_verifier.ros.harness import Session, VerifierClient, wait_in_worker
from rc_verifier.ros.harness import start_verifier as start
from rc_verifier.ros.node import VerifierNode

REPO = FsPath(__file__).resolve().parents[1]
VERIFIED_BOX = {"disturbance.lower": [-0.3], "disturbance.upper": [0.3]}
#: several seconds of work: only used for runs that are cancelled or killed
LONG = {"eps": 0.02, **VERIFIED_BOX, "run_on_start": False}


def index_of(client: VerifierClient, msg: VerificationStatus) -> int:
    return next(i for i, m in enumerate(client.statuses) if m is msg)


def diag_for(client: VerifierClient, run_id: int, verdict: str) -> DiagnosticStatus:
    def find() -> DiagnosticStatus | None:
        for array in reversed(client.diagnostics):
            st = array.status[0]
            values = {kv.key: kv.value for kv in st.values}
            if values.get("run_id") == str(run_id) and values.get("verdict") == verdict:
                return st
        return None

    return client.wait_until(find, 5.0, f"diagnostics for run {run_id} {verdict}")


def test_running_then_verdict_with_witness(session: Session) -> None:
    """Start-up run (verified), then a falsifying bound and back: RUNNING first, then verdict, witness and path."""
    _, client = start(session, **VERIFIED_BOX)
    first = client.wait_final(run_id=1)
    assert first.verdict == VerificationStatus.VERIFIED, first.detail
    assert (first.params_seq, first.bounds_seq, first.problem) == (0, 0, "lane-keeping")
    assert list(first.param_names) == ["kp", "kd"] and list(first.param_values) == [1.0, 1.2]
    assert list(first.input_lower) == [-0.3] and list(first.input_upper) == [0.3]

    seq = client.send_bounds(["w"], [-1.0], [1.0], when=None)
    running = client.wait_running(bounds_seq=seq)
    falsified = client.wait_final(bounds_seq=seq)
    assert index_of(client, running) < index_of(client, falsified)
    assert running.run_id == falsified.run_id == 2
    assert falsified.verdict == VerificationStatus.FALSIFIED and falsified.verdict_label == "FALSIFIED"
    assert falsified.detail.startswith("falsified")
    assert list(falsified.input_lower) == [-1.0] and list(falsified.input_upper) == [1.0]
    assert falsified.eps == pytest.approx(0.2) and falsified.mode == "tree"
    assert falsified.compute_time > 0 and math.isfinite(falsified.rc_sigma) and math.isfinite(falsified.l_x)
    w = falsified.witness
    assert falsified.has_witness and w.genuine and w.g < 0 and falsified.robustness == pytest.approx(w.g)
    assert list(w.state_names) == ["e", "v"] and list(w.input_names) == ["w"]
    t = len(w.times)
    assert t > 1 and len(w.states) == 2 * t and len(w.inputs) == t
    assert max(abs(e) for e in w.states[0::2]) > 0.5  # it leaves the lane (|e| <= 0.5)
    kept = convert.path_samples(t, [w.states[0::2], w.states[1::2]])  # a display path: capped, extremes kept
    path = client.wait_until(lambda: [p for p in client.paths if len(p.poses) == len(kept)], 5.0, "the witness path")[-1]
    assert path.header.frame_id == "map" and kept[0] == 0 and kept[-1] == t - 1
    for j in (0, len(kept) // 2, len(kept) - 1):
        k = kept[j]
        assert path.poses[j].pose.position.x == w.states[2 * k]  # plot_xy = (e, v)
        assert path.poses[j].pose.position.y == w.states[2 * k + 1]
    assert diag_for(client, 2, "FALSIFIED").level == DiagnosticStatus.ERROR

    seq = client.send_bounds(["w"], [-0.3], [0.3])
    verified = client.wait_final(bounds_seq=seq)
    assert verified.verdict == VerificationStatus.VERIFIED and verified.run_id == 3
    assert not verified.has_witness and verified.rc_lhs < verified.rc_sigma
    assert 0 < verified.robustness and verified.segments > 0  # the proven lower bound of g
    client.wait_until(lambda: client.paths and len(client.paths[-1].poses) == 0, 5.0, "an empty path after VERIFIED")
    diag = diag_for(client, 3, "VERIFIED")
    values = {kv.key: kv.value for kv in diag.values}
    assert diag.level == DiagnosticStatus.OK
    assert float(values["last_run_duration_s"]) > 0 and values["log"].startswith("disabled")
    # a re-run keeps the last verdict's level and says so: never STALE (aggregators grey a STALE node out)
    rerun_after_verified, rerun_after_falsified = diag_for(client, 2, "RUNNING"), diag_for(client, 3, "RUNNING")
    assert rerun_after_verified.level == DiagnosticStatus.OK and rerun_after_falsified.level == DiagnosticStatus.ERROR
    assert rerun_after_falsified.message.startswith("re-verifying") and "last verdict FALSIFIED (run 2)" in rerun_after_falsified.message
    assert not [a for a in client.diagnostics if a.status[0].level == DiagnosticStatus.STALE]
    assert diag.hardware_id.endswith("/lane-keeping") and diag.hardware_id != "/lane-keeping"


def test_late_subscriber_gets_latched_verdict(session: Session) -> None:
    """A client that joins after the verdict receives it (and its path) from the latched topics."""
    _, client = start(session, **VERIFIED_BOX)
    seq = client.send_params(["kp", "kd"], [0.1, 0.1])
    client.send_bounds(["w"], [-1.5], [1.5])
    final = client.wait_final(params_seq=seq, bounds_seq=1)
    assert final.verdict == VerificationStatus.FALSIFIED, final.detail
    late = VerifierClient(session, name="late_client")
    got = late.wait_until(lambda: late.statuses and late.paths, 10.0, "the latched status and path")
    assert got
    assert len(late.statuses) == 1
    msg = late.statuses[0]
    assert (msg.run_id, msg.verdict, msg.detail, msg.params_seq, msg.bounds_seq) == (
        final.run_id,
        final.verdict,
        final.detail,
        final.params_seq,
        final.bounds_seq,
    )
    assert 0 < len(late.paths[-1].poses) <= len(final.witness.times)


def counts_of(client: VerifierClient, minimum: dict[str, int], what: str) -> dict[str, str]:
    """The first diagnostics values whose counters have reached ``minimum`` (what the node publishes, not its state)."""

    def find() -> dict[str, str] | None:
        for array in client.diagnostics:
            values = {kv.key: kv.value for kv in array.status[0].values}
            if all(key in values and int(values[key]) >= n for key, n in minimum.items()):
                return values
        return None

    return client.wait_until(find, 10.0, what)


def test_stale_run_is_cancelled_by_newer_input(session: Session) -> None:
    """A long run is superseded: the final status answers the newest seq, the stale verdict never appears."""
    node, client = start(session, **LONG)
    old = client.send_params(["kp", "kd"], [1.0, 1.2])  # several seconds at eps = 0.02
    running = wait_in_worker(node, client, old)
    # the executor stays responsive during the run: a bad input is answered while the long run is still the one in the worker
    bad = client.send_params(["kp"], [math.nan])
    refused = client.wait_final(params_seq=bad, timeout=5.0)
    assert refused.verdict == VerificationStatus.ERROR and node.active_run == running.run_id
    assert client.final(params_seq=old) is None  # answered before the long run ended
    new = client.send_params(["kp", "kd"], [0.0, -1.0])  # unstable: falsified by the probe in about 0.2 s
    final = client.wait_final(params_seq=new, timeout=15.0)
    assert final.verdict == VerificationStatus.FALSIFIED, final.detail
    assert list(final.param_values) == [0.0, -1.0] and final.run_id == running.run_id + 1
    # the newer input did not wait behind the stale run: that run stopped as cancelled (the engine's cancel hook),
    # not with a verdict, and nothing of it was published
    assert client.final(params_seq=old) is None, "the stale run's verdict must never be published"
    values = counts_of(client, {"cancelled": 1, "verdicts": 1}, "the stale run counted as cancelled, the new one as a verdict")
    assert (values["cancelled"], values["verdicts"], values["run_id"]) == ("1", "1", str(final.run_id))
    # a later, positive event proves the quiet period: a new input's RUNNING comes right after the final status
    probe = client.send_bounds(["w"], [-0.3], [0.3])
    probe_running = client.wait_running(bounds_seq=probe)
    assert client.statuses[index_of(client, probe_running) - 1] is final  # nothing between: no stale verdict was published


BAD_INPUTS: list[tuple[str, tuple[Any, ...], str]] = [
    ("params", (["kp"], [math.nan]), "ControllerParams.values[0] (kp)"),
    ("params", (["kp", "kd"], [1.0]), "ControllerParams.values: 1 values for 2 names"),
    ("params", (["kq"], [1.0]), "ControllerParams.names[0]: unknown parameter 'kq'"),
    ("params", ([], []), "ControllerParams: empty message"),
    ("params", (["kp", "kp"], [1.0, 2.0]), "ControllerParams.names[1]: parameter 'kp' appears twice"),
    ("params", (["kd"], [math.inf]), "ControllerParams.values[0] (kd)"),
    ("bounds", (["w"], [0.5], [-0.5]), "DisturbanceBounds.lower[0] (w): lower 0.5 > upper -0.5"),
    ("bounds", (["w"], [-1.0], [5.0]), "DisturbanceBounds.upper[0] (w): 5 leaves the declared box [-3, 3]"),
    ("bounds", (["w"], [math.nan], [1.0]), "DisturbanceBounds.lower[0] (w)"),
    ("bounds", (["w"], [-1.0, 0.0], [1.0]), "DisturbanceBounds.lower: 1 names but 2 lower"),
    ("bounds", (["gust"], [-1.0], [1.0]), "DisturbanceBounds.names[0]: unknown input 'gust'"),
    ("bounds", ([], [], []), "DisturbanceBounds: empty message"),
]


def test_bad_inputs_give_error_naming_the_field(session: Session) -> None:
    """Each bad message: ERROR naming the field, inputs unchanged; the node still answers the next good input."""
    node, client = start(session, **VERIFIED_BOX)
    good = client.wait_final(run_id=1)
    for kind, args, expected in BAD_INPUTS:
        if kind == "params":
            seq = client.send_params(*args)
            msg = client.wait_final(params_seq=seq, timeout=5.0)
        else:
            seq = client.send_bounds(*args)
            msg = client.wait_final(bounds_seq=seq, timeout=5.0)
        assert msg.verdict == VerificationStatus.ERROR and msg.verdict_label == "ERROR"
        assert expected in msg.detail, (expected, msg.detail)
        assert "problem 'lane-keeping'" in msg.detail or "ControllerParams" in msg.detail or "DisturbanceBounds" in msg.detail
        assert f"last verdict: VERIFIED (run {good.run_id})" in msg.detail  # the last good verdict is kept
        assert list(msg.param_values) == [1.0, 1.2] and list(msg.input_upper) == [0.3]  # the inputs still in use
    assert node.counts["input_errors"] == len(BAD_INPUTS) and node.counts["runs_started"] == 1
    seq = client.send_params(["kp", "kd"], [0.1, 0.1])
    answer = client.wait_final(params_seq=seq)
    assert answer.verdict != VerificationStatus.ERROR and answer.run_id == 2, answer.detail
    assert list(answer.param_values) == [0.1, 0.1]
    assert answer.bounds_seq == 0  # it answers the bounds in use: the defaults, every DisturbanceBounds was refused
    assert list(answer.input_upper) == [0.3]


def test_parameters_validated_and_trigger_runs(session: Session) -> None:
    """Bad parameter values are refused with a reason; eps/mode/problem changes start new runs."""
    node, client = start(session, **VERIFIED_BOX)
    client.wait_final(run_id=1)
    refused = {
        "eps": Parameter("eps", value=-1.0),
        "mode": Parameter("mode", value="fast"),
        "method": Parameter("method", value="fastest"),
        "search": Parameter("search", value="Tree"),
        "problem": Parameter("problem", value="no-such-problem"),
        "controller": Parameter("controller.names", value=["kq", "kd"]),
        "disturbance": Parameter("disturbance.upper", value=[4.0]),
    }
    for key, param in refused.items():
        (result,) = node.set_parameters([param])
        assert not result.successful and key in result.reason, result.reason
    (result,) = node.set_parameters([Parameter("log_dir", value="/tmp/x")])
    assert not result.successful  # read-only
    assert node.counts["runs_started"] == 1

    (result,) = node.set_parameters([Parameter("eps", value=0.1)])
    assert result.successful
    msg = client.wait_final(run_id=2)
    assert msg.eps == pytest.approx(0.1) and msg.verdict == VerificationStatus.VERIFIED, msg.detail
    (result,) = node.set_parameters([Parameter("search", value="grid")])
    msg = client.wait_final(run_id=3)
    assert result.successful and (msg.method, msg.mode) == ("uniform", "grid")
    (result,) = node.set_parameters([Parameter("budget", value=100.0)])
    msg = client.wait_final(run_id=4)
    assert result.successful and msg.verdict == VerificationStatus.OVER_BUDGET and "over budget" in msg.detail
    assert diag_for(client, 4, "OVER_BUDGET").level == DiagnosticStatus.WARN
    node.set_parameters([Parameter("budget", value=2e7)])
    client.wait_final(run_id=5)

    # switching the problem alone resets eps and the defaults to the new problem's (paper-2: no params, no inputs)
    (result,) = node.set_parameters([Parameter("problem", value="paper-2")])
    assert result.successful, result.reason
    msg = client.wait_final(run_id=6)
    assert msg.problem == "paper-2" and msg.verdict == VerificationStatus.VERIFIED, msg.detail
    assert list(msg.param_names) == [] and list(msg.input_names) == [] and msg.eps == pytest.approx(0.05)
    assert node.get_parameter("eps").value == pytest.approx(0.05)


def test_worker_killed_gives_error_and_restarts(session: Session) -> None:
    """SIGKILL of the worker mid-run: ERROR for that run, a fresh worker, the next input is answered."""
    node, client = start(session, **LONG)
    seq = client.send_params(["kp", "kd"], [1.0, 1.2])
    running = wait_in_worker(node, client, seq)
    old_pid = node.worker.pid
    assert old_pid is not None
    os.kill(old_pid, signal.SIGKILL)
    died = client.wait_final(params_seq=seq, timeout=5.0)
    assert died.verdict == VerificationStatus.ERROR and "worker process died" in died.detail, died.detail
    assert "lane-keeping" in died.detail and died.run_id == running.run_id
    assert node.worker.pid != old_pid and node.worker.restarts == 1
    seq = client.send_params(["kp", "kd"], [0.1, 0.1])
    answer = client.wait_final(params_seq=seq, timeout=20.0)
    assert answer.verdict == VerificationStatus.VERIFIED, answer.detail
    assert node.worker.info.get("rclpy_loaded") is False


def test_launch_file_and_params_yaml(session: Session) -> None:
    """The launch file parses and names the package's node; every YAML parameter is one the node declares."""
    source = (REPO / "launch_scripts" / "rc_verifier.launch.py").read_text(encoding="utf-8")
    tree = ast.parse(source)
    assert any(isinstance(n, ast.FunctionDef) and n.name == "generate_launch_description" for n in tree.body)
    keywords = {kw.arg: kw.value for n in ast.walk(tree) if isinstance(n, ast.Call) for kw in n.keywords}
    assert ast.literal_eval(keywords["package"]) == "rc_verifier" and ast.literal_eval(keywords["executable"]) == "node"
    assert "parameters" in keywords

    data = yaml.safe_load((REPO / "launch_scripts" / "rc_verifier.params.yaml").read_text(encoding="utf-8"))
    params = (data.get("/**") or data["rc_verifier"])["ros__parameters"]  # keyed /** (any name and namespace)

    def flatten(d: dict, prefix: str = "") -> dict[str, Any]:
        out: dict[str, Any] = {}
        for k, v in d.items():
            out.update(flatten(v, f"{prefix}{k}.") if isinstance(v, dict) else {f"{prefix}{k}": v})
        return out

    flat = flatten(params)
    node = VerifierNode(
        context=session.context,
        parameter_overrides=[Parameter(k, value=v) for k, v in flat.items() if k != "run_on_start"]
        + [Parameter("run_on_start", value=False)],
    )
    session.add(node)
    declared = set(node.list_parameters([], 0).names)
    assert set(flat) <= declared, set(flat) - declared
    for name, value in flat.items():
        if name != "run_on_start":
            assert node.get_parameter(name).value == value, name


def test_adaptive_method(session: Session) -> None:
    """method = 'adaptive': the same status topic carries the adaptive search's verified and falsified verdicts."""
    _, client = start(session, method="adaptive", **VERIFIED_BOX)
    first = client.wait_final(run_id=1)
    assert first.verdict == VerificationStatus.VERIFIED and (first.method, first.mode) == ("adaptive", "adaptive"), first.detail
    assert "proves g ≥ 0" in first.detail and "sensitivities" in first.detail
    seq = client.send_bounds(["w"], [-1.0], [1.0])
    falsified = client.wait_final(bounds_seq=seq)
    assert falsified.verdict == VerificationStatus.FALSIFIED and falsified.witness.genuine and falsified.witness.g < 0


def test_deprecated_mode_parameter_still_selects_the_method(session: Session) -> None:
    """mode = 'adaptive' (the old spelling) runs the adaptive method and says so in diagnostics; mode + a different method is refused."""
    node, client = start(session, mode="adaptive", **VERIFIED_BOX)
    first = client.wait_final(run_id=1)
    assert first.method == "adaptive" and first.verdict == VerificationStatus.VERIFIED, first.detail
    diag = diag_for(client, 1, "VERIFIED")
    values = {kv.key: kv.value for kv in diag.values}
    assert (values["method"], values["mode"]) == ("adaptive", "adaptive")
    (result,) = node.set_parameters([Parameter("method", value="reach")])
    assert not result.successful and "mode" in result.reason and "set only method" in result.reason


def test_anytime_status_of_an_adaptive_run() -> None:
    """An adaptive run's anytime RUNNING status: the certified fraction, the run's id, method and ε (rate: runs.Throttle)."""
    from rc_verifier.core.registry import get_problem
    from rc_verifier.inputs import Inputs
    from rc_verifier.ros.node import anytime_status
    from rc_verifier.ros.runs import Run
    from rc_verifier.ros.worker import RunJob
    from rc_verifier.runconfig import RunConfig

    config = RunConfig(get_problem("lane-keeping"), 0.2, "adaptive")
    fields = anytime_status(Run(RunJob(7, "{}"), config, Inputs(), "test"), 0.42, 1234)
    assert fields.verdict == VerificationStatus.RUNNING and fields.method == "adaptive" and fields.eps == 0.2
    assert "run 7, 42.00% of X_init × U certified so far, 1234 segments" in fields.detail
    for method in ("auto", "reach"):  # the long runs of the default method say how far they got too
        fields = anytime_status(Run(RunJob(8, "{}"), RunConfig(get_problem("lane-keeping"), 0.2, method), Inputs(), "test"), 0.5, 99)
        assert fields.verdict == VerificationStatus.RUNNING and fields.method == method
        assert f"running ({method}): run 8, 50.00% of the way through, 99 " in fields.detail


def test_main_keeps_the_users_discovery_environment(monkeypatch: pytest.MonkeyPatch) -> None:
    """main() must not set ROS_AUTOMATIC_DISCOVERY_RANGE: on a robot the controller may be on another host."""
    import rclpy

    from rc_verifier.ros import node as node_module

    seen: list[str | None] = []

    def fake_init(*_args: Any, **_kwargs: Any) -> None:  # stop before any DDS: record what rcl would read
        seen.append(os.environ.get("ROS_AUTOMATIC_DISCOVERY_RANGE"))
        raise RuntimeError("stop here")

    monkeypatch.setattr(rclpy, "init", fake_init)
    monkeypatch.delenv("ROS_AUTOMATIC_DISCOVERY_RANGE", raising=False)
    assert node_module.main([]) == 2
    assert seen == [None] and "ROS_AUTOMATIC_DISCOVERY_RANGE" not in os.environ
    monkeypatch.setenv("ROS_AUTOMATIC_DISCOVERY_RANGE", "SUBNET")
    assert node_module.main([]) == 2 and seen[-1] == "SUBNET"
