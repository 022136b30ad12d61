"""Generated rc_verifier_msgs types: schema, constants and a CDR round trip.

Needs `bash scripts/build_msgs.sh .venv` (run by `make setup`). Only
rclpy.serialization is used: no context, no node, no DDS traffic.
"""

from __future__ import annotations

import array
import math
import os
from typing import Any

import pytest
from builtin_interfaces.msg import Time
from rc_verifier_msgs.action import Verify
from rc_verifier_msgs.msg import (
    ControllerParams,
    DisturbanceBounds,
    VerificationStatus,
    WitnessTrajectory,
)
from rclpy.serialization import deserialize_message, serialize_message
from std_msgs.msg import Header

# Nothing here starts DDS, but keep any rclpy use off the network all the same
# (rclpy reads these at init, not at import).
if os.environ.get("ROS_AUTOMATIC_DISCOVERY_RANGE") not in ("LOCALHOST", "OFF"):
    os.environ["ROS_AUTOMATIC_DISCOVERY_RANGE"] = "OFF"
os.environ.setdefault("ROS_DOMAIN_ID", str(100 + os.getpid() % 100))

U64_MAX = 2**64 - 1

EXPECTED_FIELDS: dict[type, dict[str, str]] = {
    ControllerParams: {
        "header": "std_msgs/Header",
        "names": "sequence<string>",
        "values": "sequence<double>",
    },
    DisturbanceBounds: {
        "header": "std_msgs/Header",
        "names": "sequence<string>",
        "lower": "sequence<double>",
        "upper": "sequence<double>",
    },
    WitnessTrajectory: {
        "state_names": "sequence<string>",
        "input_names": "sequence<string>",
        "times": "sequence<double>",
        "states": "sequence<double>",
        "inputs": "sequence<double>",
        "g": "double",
        "genuine": "boolean",
    },
    VerificationStatus: {
        "header": "std_msgs/Header",
        "verdict": "uint8",
        "verdict_label": "string",
        "problem": "string",
        "run_id": "uint64",
        "params_seq": "uint64",
        "params_stamp": "builtin_interfaces/Time",
        "bounds_seq": "uint64",
        "bounds_stamp": "builtin_interfaces/Time",
        "method": "string",
        "mode": "string",
        "eps": "double",
        "margin": "double",
        "alpha_x": "double",
        "alpha_u": "double",
        "rc_lambda": "double",
        "rc_gamma": "double",
        "rc_sigma": "double",
        "rc_lhs": "double",
        "l_x": "double",
        "l_u": "double",
        "lipschitz_source": "string",
        "robustness": "double",
        "nodes": "uint64",
        "segments": "uint64",
        "cells": "uint64",
        "compute_time": "double",
        "detail": "string",
        "param_names": "sequence<string>",
        "param_values": "sequence<double>",
        "input_names": "sequence<string>",
        "input_lower": "sequence<double>",
        "input_upper": "sequence<double>",
        "has_witness": "boolean",
        "witness": "rc_verifier_msgs/WitnessTrajectory",
    },
    Verify.Goal: {
        "problem": "string",
        "eps": "double",
        "method": "string",
        "search": "string",
        "mode": "string",
        "param_names": "sequence<string>",
        "param_values": "sequence<double>",
        "input_names": "sequence<string>",
        "input_lower": "sequence<double>",
        "input_upper": "sequence<double>",
    },
    Verify.Result: {"status": "rc_verifier_msgs/VerificationStatus"},
    Verify.Feedback: {
        "stage": "string",
        "fraction": "double",
        "segments": "uint64",
    },
}


def make_witness() -> WitnessTrajectory:
    """A 3-sample trajectory with n=2 states and m=1 input, every field non-default."""
    return WitnessTrajectory(
        state_names=["x", "v"],
        input_names=["w"],
        times=[0.0, 0.1, 0.2],
        states=[1.0, 0.0, 0.99, -0.1, 0.96, -0.2],
        inputs=[0.5, -0.25, 1e-300],
        g=-0.125,
        genuine=True,
    )


def make_status() -> VerificationStatus:
    """A VerificationStatus with every field set to a non-default value."""
    values: dict[str, Any] = {
        "header": Header(
            stamp=Time(sec=1_765_000_000, nanosec=999_999_999), frame_id="map"
        ),
        "verdict": VerificationStatus.FALSIFIED,
        "verdict_label": "FALSIFIED",
        "problem": "double_integrator",
        "run_id": U64_MAX,
        "params_seq": 7,
        "params_stamp": Time(sec=12, nanosec=34),
        "bounds_seq": 2**40 + 3,
        "bounds_stamp": Time(sec=56, nanosec=78),
        "method": "uniform",
        "mode": "falsify",
        "eps": 0.1,
        "margin": 1e-9,
        "alpha_x": 0.05,
        "alpha_u": 0.025,
        "rc_lambda": 1.5,
        "rc_gamma": 2.25,
        "rc_sigma": 3.125,
        "rc_lhs": -0.0625,
        "l_x": 4.0,
        "l_u": 0.75,
        "lipschitz_source": "interval-jacobian",
        "robustness": -0.125,
        "nodes": 123_456,
        "segments": 654_321,
        "cells": 42,
        "compute_time": 12.5,
        "detail": "unsafe witness confirmed (Δt = 1e-3, ü)",
        "param_names": ["k_p", "k_d"],
        "param_values": [2.0, -0.5],
        "input_names": ["w"],
        "input_lower": [-1.0],
        "input_upper": [math.pi],
        "has_witness": True,
        "witness": make_witness(),
    }
    assert set(values) == set(EXPECTED_FIELDS[VerificationStatus]), (
        "test must set every field"
    )
    return VerificationStatus(**values)


def round_trip(msg: Any) -> Any:
    """Serialize ``msg`` to CDR bytes and back to a new message of the same type."""
    data = serialize_message(msg)
    assert isinstance(data, bytes) and len(data) > 0
    return deserialize_message(data, type(msg))


def assert_fields_equal(a: Any, b: Any) -> None:
    """Compare two messages field by field, recursing into nested messages."""
    assert type(a) is type(b)
    for name in a.get_fields_and_field_types():
        va, vb = getattr(a, name), getattr(b, name)
        if hasattr(va, "get_fields_and_field_types"):
            assert_fields_equal(va, vb)
        elif isinstance(va, array.array) or hasattr(
            va, "tolist"
        ):  # array.array / numpy
            assert list(va) == list(vb), name
        else:
            assert va == vb, name


@pytest.mark.parametrize("msg_type", list(EXPECTED_FIELDS), ids=lambda t: t.__name__)
def test_schema(msg_type: type) -> None:
    """Field names, order and types are exactly the documented interface."""
    assert msg_type.get_fields_and_field_types() == EXPECTED_FIELDS[msg_type]
    assert list(msg_type.get_fields_and_field_types()) == list(
        EXPECTED_FIELDS[msg_type]
    )


def test_verdict_constants() -> None:
    """The verdict constants have their documented values; 0 is UNKNOWN, so a zeroed message is no proof."""
    expected = {
        "UNKNOWN": 0,
        "VERIFIED": 1,
        "FALSIFIED": 2,
        "INCONCLUSIVE": 3,
        "OVER_BUDGET": 4,
        "RUNNING": 5,
        "ERROR": 6,
    }
    for name, value in expected.items():
        assert getattr(VerificationStatus, name) == value, name
    # The message may be built with any of them.
    for value in expected.values():
        assert VerificationStatus(verdict=value).verdict == value
    assert VerificationStatus().verdict == VerificationStatus.UNKNOWN != VerificationStatus.VERIFIED


def test_status_codes_table_equals_message() -> None:
    """rc_verifier.status_codes (read by replay without ROS) is exactly the generated message's constants."""
    from rc_verifier import status_codes

    constants = {
        name: value for name, value in vars(VerificationStatus).items() if name.isupper() and isinstance(value, int)
    }
    constants = {k: v for k, v in constants.items() if not k.startswith("_")}
    assert {name.upper(): code for name, code in status_codes.VERDICT_CODES.items()} == constants
    assert status_codes.VERDICT_LABELS == {v: k for k, v in constants.items()}
    assert status_codes.RUNNING == VerificationStatus.RUNNING and status_codes.UNKNOWN == 0
    # a recorded label is authoritative: a log with the old numbering (RUNNING was 4) still reads right
    assert status_codes.label_of(4, "RUNNING") == "RUNNING" and status_codes.is_running(4, "RUNNING")
    assert not status_codes.is_running(VerificationStatus.RUNNING, "ERROR")
    assert status_codes.label_of(VerificationStatus.FALSIFIED) == "FALSIFIED" and status_codes.label_of(99) == "UNKNOWN"


def test_status_round_trip() -> None:
    """Every field of a VerificationStatus, nested witness included, survives CDR."""
    msg = make_status()
    out = round_trip(msg)
    assert out == msg
    assert_fields_equal(out, msg)
    assert out.run_id == U64_MAX
    assert out.header.stamp.nanosec == 999_999_999
    assert out.detail == "unsafe witness confirmed (Δt = 1e-3, ü)"
    assert out.input_upper[0] == math.pi
    w = out.witness
    assert w.genuine is True and w.g == -0.125
    assert len(w.times) * len(w.state_names) == len(w.states)
    assert len(w.times) * len(w.input_names) == len(w.inputs)
    assert list(w.inputs) == [0.5, -0.25, 1e-300]
    # A changed nested field must make the messages differ: equality is real.
    out.witness.states[3] = 7.0
    assert out != msg


def test_params_and_bounds_round_trip() -> None:
    """ControllerParams and DisturbanceBounds survive CDR."""
    params = ControllerParams(
        header=Header(stamp=Time(sec=3, nanosec=4), frame_id=""),
        names=["k_p", "k_i", "k_d"],
        values=[1.0, 0.01, -2.5],
    )
    bounds = DisturbanceBounds(
        header=Header(stamp=Time(sec=5, nanosec=6), frame_id="base"),
        names=["w1", "w2"],
        lower=[-1.0, -0.5],
        upper=[1.0, 0.5],
    )
    for msg in (params, bounds, make_witness()):
        out = round_trip(msg)
        assert out == msg
        assert_fields_equal(out, msg)


def test_verify_action_types() -> None:
    """The Verify action's goal, result and feedback types exist and survive CDR."""
    goal = Verify.Goal(
        problem="",
        eps=-1.0,
        method="adaptive",
        search="grid",
        mode="verify",
        param_names=["k_p"],
        param_values=[3.0],
        input_names=["w"],
        input_lower=[-0.1],
        input_upper=[0.2],
    )
    result = Verify.Result(status=make_status())
    feedback = Verify.Feedback(stage="sampling", fraction=0.5, segments=99)
    for msg in (goal, result, feedback):
        out = round_trip(msg)
        assert out == msg
        assert_fields_equal(out, msg)
    # The types rclpy's ActionServer/ActionClient use.
    impl = Verify.Impl
    send = impl.SendGoalService
    assert (
        send.Request.get_fields_and_field_types()["goal"]
        == "rc_verifier_msgs/Verify_Goal"
    )
    assert impl.GetResultService.Response.get_fields_and_field_types()["result"] == (
        "rc_verifier_msgs/Verify_Result"
    )
    fb_fields = impl.FeedbackMessage.get_fields_and_field_types()
    assert fb_fields == {
        "goal_id": "unique_identifier_msgs/UUID",
        "feedback": "rc_verifier_msgs/Verify_Feedback",
    }
    request = send.Request(goal=goal)
    request.goal_id.uuid = list(range(16))
    out = round_trip(request)
    assert out == request
    assert list(out.goal_id.uuid) == list(range(16))


def test_only_verdicts_are_final_statuses() -> None:
    """Replay compares final statuses: RUNNING and UNKNOWN (a run the lifecycle paused) answer no run."""
    from rc_verifier.status_codes import VERDICT_CODES, is_final

    assert not is_final(VERDICT_CODES["running"]) and not is_final(VERDICT_CODES["unknown"])
    assert not is_final(0, "UNKNOWN") and not is_final(4, "RUNNING")  # the recorded label wins (old numbering)
    for name in ("verified", "falsified", "inconclusive", "over_budget", "error"):
        assert is_final(VERDICT_CODES[name])
