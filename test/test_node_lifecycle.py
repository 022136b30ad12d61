"""The node as a managed (lifecycle) node: configure / activate / deactivate / cleanup through its ROS services.

Transitions are requested the way a lifecycle manager (or ``ros2 lifecycle set``) does it: the
``~/change_state`` service, answered in the node's executor. ``autostart`` (default true) makes a plain
``ros2 run`` come up active by itself; every other node test relies on that.
"""

from __future__ import annotations

import math
import threading
from typing import Any

import pytest
from lifecycle_msgs.msg import Transition
from lifecycle_msgs.srv import ChangeState, GetState
from rc_verifier_msgs.msg import VerificationStatus
from rclpy.node import Node
from rclpy.parameter import Parameter

from rc_verifier.ros.harness import Session, VerifierClient, start_verifier, wait_in_worker
from rc_verifier.ros.node import ConfigError, VerifierNode

VERIFIED_BOX = {"disturbance.lower": [-0.3], "disturbance.upper": [0.3]}


class Lifecycle:
    """A lifecycle manager's side: ChangeState / GetState clients of /rc_verifier."""

    def __init__(self, session: Session) -> None:
        self.node = session.add(Node("lifecycle_manager", context=session.context))
        self.change = self.node.create_client(ChangeState, "/rc_verifier/change_state")
        self.get = self.node.create_client(GetState, "/rc_verifier/get_state")

    def _call(self, client: Any, request: Any) -> Any:
        assert client.wait_for_service(timeout_sec=10.0), client.srv_name
        done = threading.Event()
        future = client.call_async(request)
        future.add_done_callback(lambda _f: done.set())
        assert done.wait(10.0), f"no answer from {client.srv_name}"
        return future.result()

    def set(self, transition: int) -> bool:
        return bool(self._call(self.change, ChangeState.Request(transition=Transition(id=transition))).success)

    def state(self) -> str:
        return str(self._call(self.get, GetState.Request()).current_state.label)


def unmanaged(session: Session, **params: Any) -> tuple[VerifierNode, VerifierClient, Lifecycle]:
    node = session.add(
        VerifierNode(context=session.context, parameter_overrides=[Parameter(k, value=v) for k, v in {"autostart": False, **params}.items()])
    )
    return node, VerifierClient(session), Lifecycle(session)


def test_autostart_off_waits_for_configure_and_activate(session: Session) -> None:
    """autostart=false: unconfigured, no worker, nothing published; configure makes the worker, activate verifies."""
    node, client, manager = unmanaged(session, **VERIFIED_BOX)
    assert manager.state() == "unconfigured" and node.worker is None
    assert manager.set(Transition.TRANSITION_CONFIGURE) and manager.state() == "inactive"
    assert node.worker is not None and node.worker.alive()
    assert not client.statuses  # configure publishes no status: only activation verifies
    assert manager.set(Transition.TRANSITION_ACTIVATE) and manager.state() == "active"
    client.wait_connected()
    running = client.wait_running(run_id=1)
    first = client.wait_final(run_id=1)
    assert client.statuses.index(running) < client.statuses.index(first)
    assert first.verdict == VerificationStatus.VERIFIED, first.detail
    assert "start-up" in running.detail


def test_deactivate_pauses_and_activate_verifies_what_changed(session: Session) -> None:
    """Deactivate cancels the run in flight (answered UNKNOWN, never a proof) and takes no input; a parameter set
    while paused is verified at the next activation; inputs then count on from where they were."""
    node, client = start_verifier(session, eps=0.02, run_on_start=False, **VERIFIED_BOX)
    manager = Lifecycle(session)
    seq = client.send_params(["kp", "kd"], [1.0, 1.2])  # several seconds at eps = 0.02
    running = wait_in_worker(node, client, seq)
    assert manager.set(Transition.TRANSITION_DEACTIVATE) and manager.state() == "inactive"
    paused = client.wait_until(
        lambda: next((m for m in client.statuses if m.verdict == VerificationStatus.UNKNOWN), None), 10.0, "the UNKNOWN pause status"
    )
    assert paused.run_id == running.run_id and paused.verdict_label == "UNKNOWN" and "paused" in paused.detail
    assert math.isnan(paused.robustness)
    assert client.params_pub.get_subscription_count() == 0  # not subscribed while paused

    result = node.set_parameters([Parameter("eps", value=0.2)])[0]
    assert result.successful
    assert manager.set(Transition.TRANSITION_ACTIVATE) and manager.state() == "active"
    client.wait_connected()
    # run_on_start is off: the activation runs nothing by itself; the next input is verified with eps 0.2
    seq2 = client.send_params(["kp", "kd"], [1.0, 1.2])
    final = client.wait_final(params_seq=seq2)
    assert seq2 == seq + 1 and final.run_id == running.run_id + 1
    assert final.verdict == VerificationStatus.VERIFIED and final.eps == pytest.approx(0.2), final.detail
    assert client.final(run_id=running.run_id) is None  # the cancelled run never published a verdict


def test_cleanup_stops_the_worker_and_configure_starts_a_new_one(session: Session) -> None:
    node, client = start_verifier(session, **VERIFIED_BOX)
    manager = Lifecycle(session)
    assert client.wait_final(run_id=1).verdict == VerificationStatus.VERIFIED
    worker = node.worker
    assert manager.set(Transition.TRANSITION_DEACTIVATE) and manager.set(Transition.TRANSITION_CLEANUP)
    assert manager.state() == "unconfigured" and node.worker is None and not worker.alive()
    assert manager.set(Transition.TRANSITION_CONFIGURE) and manager.set(Transition.TRANSITION_ACTIVATE)
    assert node.worker is not None and node.worker is not worker
    again = client.wait_final(run_id=2)  # run ids go on: a latched subscriber never sees one twice
    assert again.verdict == VerificationStatus.VERIFIED and "start-up" not in again.detail, again.detail


def test_configure_failure_keeps_unconfigured_and_autostart_raises(session: Session) -> None:
    """A bad configuration fails configure (the node stays unconfigured); under autostart it raises ConfigError."""
    bad = {"controller_node": "/lane_controller", "controller_map": ["kp=gains.p"]}
    node, _, manager = unmanaged(session, **bad)
    assert not manager.set(Transition.TRANSITION_CONFIGURE)
    assert manager.state() == "unconfigured" and node.worker is None
    with pytest.raises(ConfigError, match="parameter controller_map: entry \\[0\\]"):
        VerifierNode(context=session.context, parameter_overrides=[Parameter(k, value=v) for k, v in bad.items()])
