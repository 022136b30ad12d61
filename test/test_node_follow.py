"""The node follows the user's own controller node: its ROS parameters, read at start-up, then /parameter_events.

A second node in the same session holds ``kp``/``kd`` as parameters, the way a real controller does;
``set_parameters`` on it (what ``ros2 param set`` does) must lead to a new verdict for those gains, a bad
value to ERROR naming the parameter, and the controller going away and coming back must be reported in
diagnostics (never a crash) and followed again. Each test has its own Context, nodes and executor.
"""

from __future__ import annotations

import math

from diagnostic_msgs.msg import DiagnosticStatus
from rc_verifier_msgs.msg import VerificationStatus
from rcl_interfaces.msg import ParameterDescriptor
from rclpy.node import Node
from rclpy.parameter import Parameter

from rc_verifier.ros.follow import parse_map
from rc_verifier.ros.harness import Session, VerifierClient, start_verifier

VERIFIED_BOX = {"disturbance.lower": [-0.3], "disturbance.upper": [0.3]}
#: kp=1, kd=1.2 verifies under |w| <= 0.3; kp=0, kd=-1 is unstable, falsified in about 0.2 s (test_node.py)
GOOD, BAD = (1.0, 1.2), (0.0, -1.0)


def controller(session: Session, gains: tuple[float, float], name: str = "lane_controller", names: tuple[str, str] = ("kp", "kd")) -> Node:
    """A stand-in for the user's controller: it only holds its gains as (dynamically typed) parameters."""
    node = Node(name, context=session.context)
    for pname, value in zip(names, gains):
        node.declare_parameter(pname, float(value), ParameterDescriptor(dynamic_typing=True))
    return session.add(node)


def controller_diag(client: VerifierClient, state: str, **values: str) -> DiagnosticStatus:
    """The latest controller diagnostic in ``state`` (and with these key/values)."""
    want = {"state": state, **values}

    def find() -> DiagnosticStatus | None:
        for array in reversed(client.diagnostics):
            for st in array.status:
                have = {kv.key: kv.value for kv in st.values}
                if st.name.endswith(": controller") and all(have.get(k) == v for k, v in want.items()):
                    return st
        return None

    return client.wait_until(find, 10.0, f"controller diagnostics in state {state!r}")


def gains_of(msg: VerificationStatus) -> dict[str, float]:
    return dict(zip(msg.param_names, msg.param_values))


def wait_gains(client: VerifierClient, gains: tuple[float, float]) -> VerificationStatus:
    """The final status for these gains: a controller declaring kp then kd is two inputs (the first goes stale)."""
    want = {"kp": gains[0], "kd": gains[1]}

    def find() -> VerificationStatus | None:
        msg = client.final()
        return msg if msg is not None and msg.run_id and gains_of(msg) == want else None

    return client.wait_until(find, 20.0, f"a verdict for {want}")


def test_follows_set_parameters_to_new_verdicts(session: Session) -> None:
    """Start-up read, then a set_parameters on the controller: RUNNING then the verdict for exactly those gains."""
    ctrl = controller(session, GOOD)
    _, client = start_verifier(session, controller_node="/lane_controller", run_on_start=False, **VERIFIED_BOX)
    first = client.wait_final(params_seq=1)
    assert first.verdict == VerificationStatus.VERIFIED and gains_of(first) == {"kp": 1.0, "kd": 1.2}, first.detail
    assert controller_diag(client, "connected").level == DiagnosticStatus.OK

    ctrl.set_parameters_atomically([Parameter("kp", value=BAD[0]), Parameter("kd", value=BAD[1])])  # one event
    running = client.wait_running(params_seq=2)
    falsified = client.wait_final(params_seq=2)
    assert client.statuses.index(running) < client.statuses.index(falsified)
    assert falsified.verdict == VerificationStatus.FALSIFIED and gains_of(falsified) == {"kp": 0.0, "kd": -1.0}
    assert "/lane_controller parameter event" in running.detail

    # set_parameters sets one at a time (two events): the latest wins, its verdict covers both gains
    ctrl.set_parameters([Parameter("kp", value=GOOD[0]), Parameter("kd", value=GOOD[1])])
    last = client.wait_final(params_seq=4)
    assert last.verdict == VerificationStatus.VERIFIED and gains_of(last) == {"kp": 1.0, "kd": 1.2}, last.detail
    assert client.final(params_seq=3) is None or gains_of(client.final(params_seq=3))["kp"] == 1.0


def test_bad_value_is_error_naming_the_parameter(session: Session) -> None:
    """NaN, or a string, on the controller: ERROR naming the controller's parameter; the last verdict stays in use."""
    ctrl = controller(session, GOOD)
    _, client = start_verifier(session, controller_node="lane_controller", run_on_start=False, **VERIFIED_BOX)
    assert client.wait_final(params_seq=1).verdict == VerificationStatus.VERIFIED

    ctrl.set_parameters([Parameter("kd", value=math.nan)])
    error = client.wait_final(params_seq=2)
    assert error.verdict == VerificationStatus.ERROR and error.run_id == 0
    assert "parameter 'kd' of /lane_controller" in error.detail and "not a finite number" in error.detail, error.detail
    assert "last verdict: VERIFIED" in error.detail

    ctrl.set_parameters([Parameter("kd", value="stiff")])
    error = client.wait_final(params_seq=3)
    assert error.verdict == VerificationStatus.ERROR and "'stiff' is not a number" in error.detail, error.detail

    ctrl.set_parameters([Parameter("kd", value=-1.0), Parameter("kp", value=0.0)])
    assert client.wait_final(params_seq=5).verdict == VerificationStatus.FALSIFIED


def test_controller_goes_away_and_comes_back(session: Session) -> None:
    """Missing at start-up (waiting), appears, goes away (lost, no crash), comes back with other gains (new verdict).

    run_on_start is on (the default): following a controller, the first run is still for the controller's gains.
    """
    node, client = start_verifier(session, controller_node="/lane_controller", **VERIFIED_BOX)
    waiting = controller_diag(client, "waiting")
    assert waiting.level == DiagnosticStatus.WARN and "/lane_controller" in waiting.message

    first = controller(session, GOOD)
    assert wait_gains(client, GOOD).verdict == VerificationStatus.VERIFIED
    assert client.statuses[0].params_seq >= 1, "no start-up run on the defaults while following a controller"
    session.remove(first)
    lost = controller_diag(client, "lost")
    assert lost.level == DiagnosticStatus.WARN and "lost" in lost.message

    controller(session, BAD)
    back = wait_gains(client, BAD)
    assert back.verdict == VerificationStatus.FALSIFIED
    assert controller_diag(client, "connected", appearances="2").level == DiagnosticStatus.OK
    assert node.worker.alive()


def test_controller_map_and_missing_gain(session: Session) -> None:
    """controller_map renames; a gain the controller lacks keeps its default and the diagnostics say so."""
    ctrl = Node("pd", context=session.context)
    ctrl.declare_parameter("gains.p", 0.1)
    session.add(ctrl)
    _, client = start_verifier(
        session, controller_node="/pd", controller_map=["kp:=gains.p", "kd:=gains.d"], run_on_start=False, **VERIFIED_BOX
    )
    msg = client.wait_final(params_seq=1)
    assert gains_of(msg) == {"kp": 0.1, "kd": 1.2}  # kd: the problem's default
    diag = controller_diag(client, "connected")
    assert diag.level == DiagnosticStatus.WARN and "has no gains.d" in diag.message
    ctrl.set_parameters([Parameter("gains.p", value=1.0)])
    assert gains_of(client.wait_final(params_seq=2)) == {"kp": 1.0, "kd": 1.2}


def test_parse_map() -> None:
    assert parse_map([], ["kp", "kd"]) == {"kp": "kp", "kd": "kd"}
    assert parse_map(["kd:=gains.d"], ["kp", "kd"]) == {"kp": "kp", "kd": "gains.d"}
    for bad, words in ((["kx:=a"], "unknown problem parameter 'kx'"), (["kp"], "is not"), (["kp:=a", "kp:=b"], "twice")):
        try:
            parse_map(bad, ["kp", "kd"])
        except ValueError as exc:
            assert words in str(exc)
        else:
            raise AssertionError(bad)


def test_shipped_example_controller_is_followed(session: Session) -> None:
    """The example controller of the quick start (kp=1, kd=1.2 as parameters) is followed without a map."""
    from rc_verifier.ros.example_controller import NODE_NAME, ExampleController

    ctrl = session.add(ExampleController(context=session.context))
    _, client = start_verifier(session, controller_node=f"/{NODE_NAME}", **VERIFIED_BOX)
    assert wait_gains(client, GOOD).verdict == VerificationStatus.VERIFIED
    assert ctrl.set_parameters_atomically([Parameter("kp", value=BAD[0]), Parameter("kd", value=BAD[1])]).successful
    assert wait_gains(client, BAD).verdict == VerificationStatus.FALSIFIED
    refused = ctrl.set_parameters([Parameter("kp", value=1000.0)])[0]  # outside the example's range: no event, no run
    assert not refused.successful
