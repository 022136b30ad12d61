"""The Verify action of the rc_verifier node: result and feedback, a bad goal, cancellation.

In-process like test_node.py: a private Context (discovery OFF) and executor per test.
"""

from __future__ import annotations

from collections.abc import Iterator

import pytest
from action_msgs.msg import GoalStatus
from rc_verifier_msgs.action import Verify
from rc_verifier_msgs.msg import VerificationStatus
from rclpy.parameter import Parameter

from rc_verifier.ros.harness import Session, VerifierClient
from rc_verifier.ros.node import VerifierNode


@pytest.fixture
def client() -> Iterator[VerifierClient]:
    session = Session()
    overrides = [Parameter("disturbance.lower", value=[-0.3]), Parameter("disturbance.upper", value=[0.3])]
    session.add(VerifierNode(context=session.context, parameter_overrides=overrides))
    c = VerifierClient(session)
    c.wait_connected()
    c.wait_final(run_id=1)
    yield c
    session.close()


def test_goal_result_and_feedback(client: VerifierClient) -> None:
    """A goal overriding params and bounds succeeds with its verdict; the topic status is not touched."""
    before = len(client.statuses)
    goal = Verify.Goal(
        param_names=["kp", "kd"], param_values=[1.0, 1.2], input_names=["w"], input_lower=[-1.0], input_upper=[1.0]
    )
    code, result, feedback = client.verify_goal(goal)
    status = result.status
    assert code == GoalStatus.STATUS_SUCCEEDED
    assert status.verdict == VerificationStatus.FALSIFIED and status.has_witness, status.detail
    assert list(status.input_lower) == [-1.0] and list(status.param_values) == [1.0, 1.2]
    assert feedback and feedback[0].stage == "queued"
    assert (status.method, status.mode) == ("uniform", "tree")  # the node's method and the problem's search
    assert client.statuses[before:] == []  # goals answer the client, not ~/status


def test_goal_names_its_method(client: VerifierClient) -> None:
    """A goal's method (and the deprecated mode) choose the run's method; the node's own runs keep theirs."""
    code, result, _ = client.verify_goal(Verify.Goal(method="adaptive"))
    assert code == GoalStatus.STATUS_SUCCEEDED and result.status.method == "adaptive", result.status.detail
    assert result.status.verdict == VerificationStatus.VERIFIED and "sensitivities" in result.status.detail
    code, result, _ = client.verify_goal(Verify.Goal(mode="grid"))
    assert code == GoalStatus.STATUS_SUCCEEDED and (result.status.method, result.status.mode) == ("uniform", "grid")
    code, result, _ = client.verify_goal(Verify.Goal(method="adaptive", search="grid"))
    assert code == GoalStatus.STATUS_ABORTED and result.status.detail.startswith("Verify.Goal.search"), result.status.detail
    seq = client.send_params(["kp", "kd"], [1.0, 1.2])
    assert client.wait_final(params_seq=seq).method == "uniform"


def test_bad_goal_is_aborted_with_the_field(client: VerifierClient) -> None:
    code, result, _ = client.verify_goal(Verify.Goal(param_names=["kp"], param_values=[]))
    assert code == GoalStatus.STATUS_ABORTED
    assert result.status.verdict == VerificationStatus.ERROR
    assert "Verify.Goal.param_values" in result.status.detail, result.status.detail
    code, result, _ = client.verify_goal(Verify.Goal(mode="fastest"))
    assert code == GoalStatus.STATUS_ABORTED and "Verify.Goal.mode" in result.status.detail
    code, result, _ = client.verify_goal(Verify.Goal(method="fastest"))
    assert code == GoalStatus.STATUS_ABORTED and "Verify.Goal.method" in result.status.detail
    code, result, _ = client.verify_goal(Verify.Goal(problem="nope"))
    assert code == GoalStatus.STATUS_ABORTED and "Verify.Goal.problem" in result.status.detail


def test_goal_cancel(client: VerifierClient) -> None:
    """A long goal (eps = 0.02: seconds) cancelled after 0.5 s ends CANCELED (how fast is bench/node_latency's to measure)."""
    goal = Verify.Goal(eps=0.02, param_names=["kp", "kd"], param_values=[1.0, 1.2])
    code, result, _ = client.verify_goal(goal, timeout=30.0, cancel_after=0.5)
    assert code == GoalStatus.STATUS_CANCELED, result.status.detail
    assert "cancelled" in result.status.detail
