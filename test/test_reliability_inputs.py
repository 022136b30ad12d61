"""Bad input that test_node.py does not try: over the parameter services, absurd costs, bursts, extreme and huge values.

In-process (``harness.Session``: own Context and domain, discovery OFF). Every case checks the
three promises: a clear refusal naming the field, the node still serving, and the next good input
answered correctly. Lane-keeping timings (this machine): 0.1 s at ε = 0.2; at ε = 0.02 kp = 1,
kd = 1.2 takes about 7 s (only ever superseded here) and kp = -1, kd = 0 is falsified in 0.25 s.
"""

from __future__ import annotations

import json
import math
import re
from collections.abc import Iterator
from pathlib import Path
from typing import Any

import pytest
from action_msgs.msg import GoalStatus
from node_published import FIRST_RUN_S, count, published_after
from rc_verifier_msgs.action import Verify
from rc_verifier_msgs.msg import VerificationStatus
from rclpy.parameter import Parameter
from rclpy.parameter_client import AsyncParameterClient

from rc_verifier.cli import main
from rc_verifier.core.registry import get_problem
from rc_verifier.core.verify import verify
from rc_verifier.ros.harness import FINAL, Session, VerifierClient, stamp, wait_in_worker
from rc_verifier.ros.harness import start_verifier as start
from rc_verifier.ros.node import VerifierNode

REPO = Path(__file__).resolve().parents[1]
VERIFIED_GAINS = [1.0, 1.2]  # |w| <= 0.3 (the default box): VERIFIED
FALSIFIED_GAINS = [-1.0, 0.0]  # unstable: FALSIFIED


@pytest.fixture(scope="module")
def shared() -> Iterator[tuple[VerifierNode, VerifierClient]]:
    """One node for the tests that only send bad input and check the answer (they leave its state as it was)."""
    s = Session()
    try:
        node, client = start(s)
        client.wait_final(run_id=1, timeout=FIRST_RUN_S)
        yield node, client
    finally:
        s.close()


def engine_verdict(params: list[float], box: tuple[float, float] = (-0.3, 0.3), eps: float | None = None) -> int:
    """The verdict constant the engine gives lane-keeping with these gains and bounds."""
    problem = get_problem("lane-keeping").with_params({"kp": params[0], "kd": params[1]}).with_input_box([box[0]], [box[1]])
    return getattr(VerificationStatus, verify(problem, eps).verdict.value.upper())


def wait(client: VerifierClient, future: Any, what: str) -> Any:
    return client._wait_future(future, 10.0, what)


def finals_after(client: VerifierClient, index: int) -> list[VerificationStatus]:
    return [m for m in client.statuses[index:] if m.verdict in FINAL]


# ---------------------------------------------------------------------------- parameters


REFUSED = [
    ("eps", 0.0, "eps"),
    ("eps", -0.0, "eps"),
    ("eps", math.nan, "eps"),
    ("eps", math.inf, "eps"),
    ("eps", -1e-300, "eps"),
    ("eps", "0.1", "type"),  # a string where a double is declared
    ("budget", 0.0, "budget"),
    ("budget", -5.0, "budget"),
    ("budget", math.nan, "budget"),
    ("budget", 1e14, "budget"),
    ("mode", "fastest", "mode"),
    ("problem", "no-such-problem", "problem"),
    ("problem", "", "problem"),
    ("controller.values", [math.nan, 1.2], "controller.values[0] (kp)"),
    ("controller.values", [1.0], "controller.values"),
    ("controller.names", ["kp", "kp"], "controller.names[1]"),
    ("disturbance.lower", [0.5], "lower 0.5 > upper 0.3"),
    ("disturbance.upper", [3.5], "disturbance.upper[0] (w)"),
    ("disturbance.lower", [math.inf], "disturbance.lower[0] (w)"),
    ("cancel_grace", 0.0, "cancel_grace"),
    ("log_dir", "/tmp/elsewhere", "read-only"),
]


def test_parameter_services_refuse_bad_values_with_a_reason(session: Session) -> None:
    """Over /rc_verifier/set_parameters, as a tuning client does it: every bad value is refused with a reason, nothing changes."""
    node, client = start(session)
    first = client.wait_final(run_id=1, timeout=FIRST_RUN_S)
    assert first.verdict == VerificationStatus.VERIFIED, first.detail
    remote = AsyncParameterClient(client.node, "/rc_verifier")
    assert remote.wait_for_services(timeout_sec=10.0)
    names = sorted({name for name, _, _ in REFUSED})
    before = [p.value for p in node.get_parameters(names)]
    for name, value, reason in REFUSED:
        (result,) = wait(client, remote.set_parameters([Parameter(name, value=value)]), f"set {name}").results
        assert not result.successful, (name, value)
        assert reason in result.reason or reason in result.reason.lower(), (name, value, result.reason)
    # atomically: one good and one bad value -> neither applies
    response = wait(client, remote.set_parameters_atomically([Parameter("eps", value=0.1), Parameter("budget", value=0.0)]), "atomic")
    assert not response.result.successful and "budget" in response.result.reason
    after = [p.value for p in node.get_parameters(names)]
    assert [repr(v) for v in after] == [repr(v) for v in before]  # repr: NaN-safe
    got = wait(client, remote.get_parameters(["eps", "budget", "problem"]), "get").values
    assert (got[0].double_value, got[1].double_value, got[2].string_value) == (0.2, 2e7, "lane-keeping")
    seq = client.send_params(["kp", "kd"], FALSIFIED_GAINS)
    answer = client.wait_final(params_seq=seq)
    assert answer.verdict == VerificationStatus.FALSIFIED and answer.eps == pytest.approx(0.2), answer.detail
    # no refused value started a run: the next input's run is the second one
    assert count(published_after(client, answer), "runs_started") == 2


# ------------------------------------------------------------------------- absurd costs


def _over_budget_numbers(detail: str) -> tuple[float, float]:
    m = re.search(r"needs about (\S+) segments \(budget (\S+)\); the smallest ε this budget can certify is (\S+)", detail)
    assert m is not None, detail
    return float(m.group(1)), float(m.group(3))


def test_hours_of_work_are_refused_up_front_with_the_smallest_eps(session: Session) -> None:
    """ε = 1e-4 needs ~1e12 segments: OVER_BUDGET at once, naming the cost; the smallest ε it names then runs within budget.

    Method uniform: the refusal is the uniform search's (auto, the default, goes on to the methods that need no ε-grid).
    """
    node, client = start(session, method="uniform")
    client.wait_final(run_id=1, timeout=FIRST_RUN_S)
    (result,) = node.set_parameters([Parameter("eps", value=1e-4)])
    assert result.successful
    msg = client.wait_final(run_id=2, timeout=10.0)  # hours of work would not answer within this
    assert msg.verdict == VerificationStatus.OVER_BUDGET and msg.verdict_label == "OVER_BUDGET", msg.detail
    assert msg.segments == 0, msg.segments  # refused before any segment was simulated
    needed, smallest = _over_budget_numbers(msg.detail)
    assert needed > 1e11 and 0 < smallest < 0.2

    # a small budget: the smallest ε it names is accepted and decided within that budget
    assert node.set_parameters_atomically([Parameter("budget", value=1e4), Parameter("eps", value=0.01)]).successful
    msg = client.wait_final(run_id=3, timeout=10.0)
    needed, smallest = _over_budget_numbers(msg.detail)
    assert msg.verdict == VerificationStatus.OVER_BUDGET and needed > 1e4
    (result,) = node.set_parameters([Parameter("eps", value=smallest)])
    assert result.successful
    msg = client.wait_final(run_id=4, timeout=20.0)
    assert msg.verdict == VerificationStatus.VERIFIED, msg.detail
    assert 0 < msg.segments <= 1e4
    (result,) = node.set_parameters([Parameter("eps", value=smallest * 0.9)])
    assert client.wait_final(run_id=5, timeout=10.0).verdict == VerificationStatus.OVER_BUDGET


@pytest.mark.timeout(60)  # the hang guard: 1.7e13 segments would take hours
def test_cli_refuses_a_horizon_of_hours_fast(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    """K = 8 segments of lane-keeping: 1.7e13 predicted segments: over_budget in about a second, exit 0, with the smallest ε."""
    text = (REPO / "rc_verifier" / "core" / "problems" / "lane-keeping.yaml").read_text(encoding="utf-8")
    path = tmp_path / "long.yaml"
    path.write_text(text.replace("horizon: 3", "horizon: 8").replace("name: lane-keeping", "name: lane-keeping-8"), encoding="utf-8")
    assert main(["verify", "--problem-file", str(path), "--json", "--method", "uniform"]) == 0
    data = json.loads(capsys.readouterr().out)
    assert data["verdict"] == "over_budget"
    assert data["counts"]["predicted_segments"] > 1e12 and math.isfinite(data["min_eps_for_budget"])
    assert f"{data['counts']['predicted_segments']:.3g}" in data["message"] and "smallest ε" in data["message"]


# -------------------------------------------------------------------------------- bursts


def test_burst_during_a_run_is_coalesced_to_the_newest_input(session: Session) -> None:
    """40 ControllerParams, 6 DisturbanceBounds and 3 bad messages while a 7 s run is in flight: one verdict, for the newest.

    A burst overflows the subscription's depth of 10 (KEEP_LAST): the node may not see every message,
    and numbers those it sees. So messages are told apart by their stamps (sec = 1000 + i): the
    answer must carry the stamps of the last ControllerParams and the last DisturbanceBounds sent.
    """
    node, client = start(session, eps=0.02, run_on_start=False)
    long_seq = client.send_params(["kp", "kd"], VERIFIED_GAINS)  # about 7 s at eps = 0.02
    wait_in_worker(node, client, long_seq)
    mark = len(client.statuses)
    bad: set[int] = set()
    for i in range(40):
        client.send_params(["kp", "kd"], VERIFIED_GAINS if i % 2 else FALSIFIED_GAINS, when=stamp(1000 + i))
        if i % 7 == 3:
            client.send_bounds(["w"], [-0.3], [0.3], when=stamp(1000 + i))
        if i in (10, 20):
            client.send_params(["kp"], [math.inf], when=stamp(2000 + i))
            bad.add(2000 + i)
        if i == 30:
            client.send_bounds(["w"], [1.0], [-1.0], when=stamp(2000 + i))
            bad.add(2000 + i)
    client.send_bounds(["w"], [-0.3], [0.3], when=stamp(1040))
    client.send_params(["kp", "kd"], FALSIFIED_GAINS, when=stamp(1041))

    def answer() -> VerificationStatus | None:
        for m in reversed(client.statuses):
            if m.verdict in FINAL and m.params_stamp.sec == 1041 and m.bounds_stamp.sec == 1040:
                return m
        return None

    final = client.wait_until(answer, 20.0, "the answer to the newest ControllerParams and DisturbanceBounds")
    assert final.verdict == VerificationStatus.FALSIFIED == engine_verdict(FALSIFIED_GAINS, eps=0.02), final.detail
    assert list(final.param_values) == FALSIFIED_GAINS and final.has_witness and final.witness.genuine
    values = published_after(client, final)
    assert (str(final.params_seq), str(final.bounds_seq)) == (values["params_seq"], values["bounds_seq"])  # the last received
    # nothing may come after the answer to the newest input: one more input, sent after it, must be answered next
    probe_seq = client.send_bounds(["w"], [-0.3], [0.3], when=stamp(1042))
    probe = client.wait_final(bounds_seq=probe_seq)
    after = client.statuses[client.statuses.index(final) + 1 : client.statuses.index(probe)]
    assert all(m.verdict == VerificationStatus.RUNNING and m.bounds_seq == probe_seq for m in after), [
        (m.verdict_label, m.params_seq, m.bounds_seq) for m in after
    ]
    finals = finals_after(client, mark)[: -1]  # without the probe's answer
    errors = [m for m in finals if m.verdict == VerificationStatus.ERROR]
    verdicts = [m for m in finals if m.verdict != VerificationStatus.ERROR]
    assert verdicts == [final], [(m.verdict_label, m.params_seq) for m in verdicts]
    assert all({m.params_stamp.sec, m.bounds_stamp.sec} & bad for m in errors), [m.detail for m in errors]
    assert client.final(params_seq=long_seq) is None  # the long run was never answered as current
    values = published_after(client, probe)
    assert len(errors) == count(values, "input_errors") <= len(bad), values
    assert count(values, "cancelled") >= 1, values  # the long run counted as cancelled
    assert count(values, "verdicts") == 2, values  # the newest input's and the probe's


# ---------------------------------------------------------------------- extreme values


def test_extreme_finite_values_get_an_answer_and_the_node_recovers(session: Session) -> None:
    """Finite but absurd gains: OVER_BUDGET (inf segments) or an ERROR naming the problem; then a good input is answered.

    Method uniform: these are its refusals (auto records such an error as one attempt and goes on).
    """
    node, client = start(session, method="uniform")
    client.wait_final(run_id=1, timeout=FIRST_RUN_S)
    seq = client.send_params(["kp", "kd"], [1e100, 1.2])  # 1e308 also works, but its interval bounds take 1.6 s
    msg = client.wait_final(params_seq=seq, timeout=20.0)
    assert msg.verdict == VerificationStatus.OVER_BUDGET and "needs about inf segments" in msg.detail, msg.detail
    seq = client.send_params(["kp", "kd"], [1e10, 1e10])
    msg = client.wait_final(params_seq=seq, timeout=20.0)
    assert msg.verdict == VerificationStatus.ERROR and "problem 'lane-keeping'" in msg.detail, msg.detail
    assert "non-finite" in msg.detail and list(msg.param_values) == [1e10, 1e10]
    seq = client.send_params(["kp", "kd"], [5e-324, -5e-324])  # denormals
    msg = client.wait_final(params_seq=seq, timeout=20.0)
    assert msg.verdict in (VerificationStatus.INCONCLUSIVE, VerificationStatus.FALSIFIED), msg.detail
    seq = client.send_bounds(["w"], [-0.0], [0.0])  # a degenerate box
    msg = client.wait_final(bounds_seq=seq, timeout=20.0)
    assert msg.verdict != VerificationStatus.ERROR, msg.detail
    seq = client.send_bounds(["w"], [-3.0], [3.0])  # exactly the declared box
    msg = client.wait_final(bounds_seq=seq, timeout=20.0)
    assert msg.verdict == VerificationStatus.FALSIFIED, msg.detail
    seq = client.send_params(["kp", "kd"], VERIFIED_GAINS)
    client.send_bounds(["w"], [-0.3], [0.3])
    msg = client.wait_final(params_seq=seq, bounds_seq=client.bounds_sent, timeout=20.0)
    assert msg.verdict == VerificationStatus.VERIFIED, msg.detail
    assert node.worker.restarts == 0 and count(published_after(client, msg), "run_errors") == 1


def test_huge_messages_are_refused_quickly(shared: tuple[VerifierNode, VerifierClient]) -> None:
    """100,000 duplicate names, 300,000 values for one name: an ERROR naming the field each, the node serves on."""
    _, client = shared
    good = next(m for m in reversed(client.statuses) if m.verdict in FINAL and m.verdict != VerificationStatus.ERROR)
    for names, values, field in (
        (["kp"] * 100_000, [1.0] * 100_000, "ControllerParams.names[1]: parameter 'kp' appears twice"),
        (["kp"], [1.0] * 300_000, "ControllerParams.values: 300000 values for 1 names"),
    ):
        seq = client.send_params(names, values)
        msg = client.wait_final(params_seq=seq, timeout=10.0)  # the hang guard
        assert msg.verdict == VerificationStatus.ERROR and field in msg.detail, msg.detail[:300]
        assert f"last verdict: VERIFIED (run {good.run_id})" in msg.detail and len(msg.detail) < 2000
    seq = client.send_params(["kp", "kd"], FALSIFIED_GAINS)
    assert client.wait_final(params_seq=seq).verdict == VerificationStatus.FALSIFIED


def test_error_detail_does_not_echo_a_megabyte_name(shared: tuple[VerifierNode, VerifierClient]) -> None:
    """A 1 MB name is quoted cut short, not echoed into the (latched, logged) status (found here, fixed in afa08ef)."""
    _, client = shared
    seq = client.send_params(["x" * 1_000_000], [1.0])
    msg = client.wait_final(params_seq=seq, timeout=10.0)
    assert msg.verdict == VerificationStatus.ERROR and "ControllerParams.names[0]" in msg.detail
    assert len(msg.detail) < 10_000, len(msg.detail)


def test_goal_with_nan_eps_is_refused(shared: tuple[VerifierNode, VerifierClient]) -> None:
    """NaN is not '<= 0' (Verify.action: the node's eps): an ERROR naming Verify.Goal.eps (found here, fixed in afa08ef)."""
    _, client = shared
    _, result, _ = client.verify_goal(Verify.Goal(eps=math.nan))
    assert result.status.verdict == VerificationStatus.ERROR and "Verify.Goal.eps" in result.status.detail, result.status.detail


def test_bad_goals_are_aborted_naming_the_field(shared: tuple[VerifierNode, VerifierClient]) -> None:
    """Goal fields test_node_action.py does not try: inf eps, NaN values, bounds outside U, reversed bounds, unknown names."""
    _, client = shared
    cases = [
        (Verify.Goal(eps=math.inf), "Verify.Goal.eps"),
        (Verify.Goal(param_names=["kp"], param_values=[math.nan]), "Verify.Goal.param_values[0] (kp)"),
        (Verify.Goal(param_names=["gain"], param_values=[1.0]), "Verify.Goal.param_names[0]"),
        (Verify.Goal(input_names=["w"], input_lower=[-4.0], input_upper=[1.0]), "Verify.Goal.input_lower[0] (w)"),
        (Verify.Goal(input_names=["w"], input_lower=[1.0], input_upper=[0.0]), "lower 1 > upper 0"),
        (Verify.Goal(input_names=["w", "w"], input_lower=[0.0, 0.0], input_upper=[0.1, 0.1]), "appears twice"),
    ]
    for goal, field in cases:
        code, result, _ = client.verify_goal(goal)
        assert code == GoalStatus.STATUS_ABORTED
        assert result.status.verdict == VerificationStatus.ERROR and field in result.status.detail, (field, result.status.detail)
    code, result, _ = client.verify_goal(Verify.Goal(param_names=["kp", "kd"], param_values=FALSIFIED_GAINS))
    assert code == GoalStatus.STATUS_SUCCEEDED and result.status.verdict == VerificationStatus.FALSIFIED, result.status.detail


# ------------------------------------------------------------------ start-up configuration

START_UP_OVERRIDES = [
    ("eps", 1, "an integer literal (-p eps:=1)"),
    ("eps", "abc", "a string"),
    ("budget", 0.0, "below the descriptor's range"),
    ("cancel_grace", 0.0, "below the descriptor's range"),
]


@pytest.mark.parametrize(("name", "value", "what"), START_UP_OVERRIDES)
def test_bad_start_up_override_is_a_config_error(session: Session, name: str, value: Any, what: str) -> None:
    """Wrong type or outside the descriptor's range at start-up: ConfigError naming it, so one line and exit 2 (fixed in afa08ef)."""
    from rc_verifier.ros.node import ConfigError

    with pytest.raises(ConfigError, match=rf"^parameter {name}"):
        VerifierNode(context=session.context, parameter_overrides=[Parameter(name, value=value)])


def test_good_start_up_values_refused_by_the_node_exit_2(session: Session) -> None:
    """What settings_from checks at start-up is a ConfigError naming the parameter (node.main: one line, exit 2)."""
    from rc_verifier.ros.node import ConfigError

    for name, value in (("eps", 0.0), ("mode", "fast"), ("controller.values", [math.nan, 1.0]), ("disturbance.upper", [9.0])):
        with pytest.raises(ConfigError, match=rf"^parameter {re.escape(name)}"):
            VerifierNode(context=session.context, parameter_overrides=[Parameter(name, value=value)])


@pytest.mark.parametrize("args", [["-p", "log_dir:="], ["--params-file", "/nonexistent/rc_verifier.yaml"]])
def test_unparsable_ros_args_exit_2_with_one_line(args: list[str], capsys: pytest.CaptureFixture[str]) -> None:
    """rcl cannot parse the arguments: one line, exit 2, no traceback (found here, fixed in afa08ef)."""
    code = main(["node", "--ros-args", *args])  # rclpy.init fails before any context or DDS participant exists
    err = capsys.readouterr().err.strip().splitlines()
    assert code == 2 and len(err) == 1, err
