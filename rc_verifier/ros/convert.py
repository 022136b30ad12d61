"""Pure conversions between the engine's data and the ROS messages, and validation of incoming messages.

Kept apart from the node so that every rule (which field a number comes from, what a bad message is
called) can be unit-tested without a context, a node or DDS. The validation of incoming messages lives
in ``rc_verifier.inputs`` (no ROS imports: the offline replay shares it) and is re-exported here.
"""

from __future__ import annotations

import math
from collections.abc import Mapping, Sequence
from typing import Any

from builtin_interfaces.msg import Time
from geometry_msgs.msg import Pose, PoseStamped
from nav_msgs.msg import Path
from rc_verifier_msgs.msg import VerificationStatus, WitnessTrajectory
from std_msgs.msg import Header

from rc_verifier.inputs import NAN, InputFieldError, bounds_from_msg, params_from_msg, to_float
from rc_verifier.status_codes import VERDICT_CODES, VERDICT_LABELS

__all__ = [
    "NAN",
    "VERDICT_CODES",
    "VERDICT_LABELS",
    "InputFieldError",
    "blank_status",
    "bounds_from_msg",
    "params_from_msg",
    "plot_columns",
    "status_from_result",
    "to_count",
    "to_float",
    "witness_msg",
    "witness_path",
]



# ------------------------------------------------------------------------------------------ numbers


def to_count(value: Any) -> int:
    """A uint64 field: counts the engine did not report (or reported as non-finite) become 0."""
    number = to_float(value)
    if not math.isfinite(number) or number < 0:
        return 0
    return int(number)


def stamp_from_ns(ns: int) -> Time:
    return Time(sec=int(ns // 1_000_000_000), nanosec=int(ns % 1_000_000_000))


def ns_from_stamp(stamp: Time) -> int:
    return int(stamp.sec) * 1_000_000_000 + int(stamp.nanosec)


# ------------------------------------------------------------------------------------------ results


def witness_msg(witness: Mapping[str, Any]) -> WitnessTrajectory:
    """Witness dict -> WitnessTrajectory with row-major flattened states and inputs."""
    states = [float(v) for row in witness.get("states", []) for v in row]
    inputs = [float(v) for row in witness.get("inputs", []) for v in row]
    return WitnessTrajectory(
        state_names=[str(s) for s in witness.get("state_names", [])],
        input_names=[str(s) for s in witness.get("input_names", [])],
        times=[float(t) for t in witness.get("times", [])],
        states=states,
        inputs=inputs,
        g=to_float(witness.get("g")),
        genuine=bool(witness.get("genuine", False)),
    )


def status_from_result(result: Mapping[str, Any]) -> VerificationStatus:
    """The verdict, numbers, inputs and witness of a run; the node fills header, run_id and input seqs."""
    counts = result.get("counts") or {}
    margin = result.get("margin") or {}
    summary = result.get("problem_summary") or {}
    params = result.get("params") or {}
    box = result.get("input_box") or []
    witness = result.get("witness")
    msg = VerificationStatus(
        verdict=VERDICT_CODES.get(str(result.get("verdict")), VerificationStatus.ERROR),
        problem=str(result.get("problem", "")),
        mode=str(result.get("mode", "")),
        eps=to_float(result.get("eps")),
        margin=to_float(margin.get("total")),
        alpha_x=to_float(result.get("alpha_x")),
        alpha_u=to_float(result.get("alpha_u")),
        rc_lambda=to_float(result.get("lambda")),
        rc_gamma=to_float(result.get("gamma")),
        rc_sigma=to_float(result.get("sigma")),
        rc_lhs=to_float(result.get("rc_lhs")),
        l_x=to_float(result.get("L_x")),
        l_u=to_float(result.get("L_u")),
        lipschitz_source=str(result.get("lipschitz_source", "")),
        robustness=to_float(result.get("robustness")),
        nodes=to_count(counts.get("nodes")),
        segments=to_count(counts.get("segments")),
        cells=to_count(counts.get("cells")),
        compute_time=to_float(result.get("wall_time")),
        detail=str(result.get("message", "")),
        param_names=[str(k) for k in params],
        param_values=[to_float(v) for v in params.values()],
        input_names=[str(s) for s in summary.get("inputs", [])][: len(box)],
        input_lower=[to_float(lo) for lo, _ in box],
        input_upper=[to_float(hi) for _, hi in box],
        has_witness=witness is not None,
    )
    msg.verdict_label = VERDICT_LABELS[msg.verdict]
    if witness is not None:
        msg.witness = witness_msg(witness)
    return msg


def blank_status(verdict: int, problem: str, detail: str) -> VerificationStatus:
    """A status without run numbers (RUNNING, ERROR): every number NaN, so none is mistaken for a result."""
    return VerificationStatus(
        verdict=verdict,
        verdict_label=VERDICT_LABELS[verdict],
        problem=problem,
        eps=NAN,
        margin=NAN,
        alpha_x=NAN,
        alpha_u=NAN,
        rc_lambda=NAN,
        rc_gamma=NAN,
        rc_sigma=NAN,
        rc_lhs=NAN,
        l_x=NAN,
        l_u=NAN,
        robustness=NAN,
        compute_time=NAN,
        detail=detail,
    )


def plot_columns(state_names: Sequence[str], plot_xy: tuple[str, str] | None) -> tuple[int | None, int | None]:
    """Column indices of (x, y) in the states; ``None`` stands for time (a 1-state problem plots x over t)."""
    names = list(state_names)
    if plot_xy is not None and all(c in names for c in plot_xy):
        return names.index(plot_xy[0]), names.index(plot_xy[1])
    if len(names) >= 2:
        return 0, 1
    if len(names) == 1:
        return None, 0
    return None, None


def witness_path(witness: Mapping[str, Any] | None, plot_xy: tuple[str, str] | None, frame_id: str, stamp: Time) -> Path:
    """The witness in the plane ``plot_xy`` as nav_msgs/Path; pose k is stamped ``stamp + times[k]``.

    No witness gives an empty Path, so a latched subscriber never keeps showing an old trajectory.
    """
    path = Path(header=Header(stamp=stamp, frame_id=frame_id))
    if not witness:
        return path
    cx, cy = plot_columns(witness.get("state_names", []), plot_xy)
    base = ns_from_stamp(stamp)
    poses = []
    for t, row in zip(witness.get("times", []), witness.get("states", [])):
        pose = Pose()
        pose.position.x = float(t) if cx is None else float(row[cx])
        pose.position.y = 0.0 if cy is None else float(row[cy])
        pose.orientation.w = 1.0
        poses.append(PoseStamped(header=Header(stamp=stamp_from_ns(base + int(float(t) * 1e9)), frame_id=frame_id), pose=pose))
    path.poses = poses
    return path
