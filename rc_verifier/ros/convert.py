"""The rclpy adapters between the engine's data and the ROS messages (pure functions, no node).

Which field a number comes from is decided once, ROS-free, in ``rc_verifier.status_fields`` (the
replay's rosbags adapter uses the same mapping); here its :class:`StatusFields` become rclpy messages.
The validation of incoming messages lives in ``rc_verifier.inputs`` and is re-exported here.
"""

from __future__ import annotations

import math
from collections.abc import Mapping, Sequence
from typing import Any

import numpy as np
from builtin_interfaces.msg import Time
from geometry_msgs.msg import PoseStamped
from nav_msgs.msg import Path
from rc_verifier_msgs.msg import VerificationStatus, WitnessTrajectory
from std_msgs.msg import Header

from rc_verifier.inputs import NAN, InputFieldError, bounds_from_msg, params_from_msg, to_float
from rc_verifier.status_codes import VERDICT_CODES, VERDICT_LABELS
from rc_verifier.status_fields import StatusFields, WitnessFields, to_count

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
    "status_msg",
    "to_count",
    "to_float",
    "witness_msg",
    "witness_path",
]



# ------------------------------------------------------------------------------------------ stamps


def stamp_from_ns(ns: int) -> Time:
    return Time(sec=int(ns // 1_000_000_000), nanosec=int(ns % 1_000_000_000))


def ns_from_stamp(stamp: Time) -> int:
    return int(stamp.sec) * 1_000_000_000 + int(stamp.nanosec)


# ------------------------------------------------------------------------------------------ results


def witness_msg(witness: Mapping[str, Any] | WitnessFields) -> WitnessTrajectory:
    """A witness (``to_dict()`` form or WitnessFields) -> WitnessTrajectory with row-major flattened states and inputs."""
    fields = witness if isinstance(witness, WitnessFields) else WitnessFields.from_dict(witness)
    return WitnessTrajectory(**fields.message_fields())


def status_msg(fields: StatusFields, stamp: Time | None = None) -> VerificationStatus:
    """The VerificationStatus of ``fields`` (the one mapping, ``status_fields``), stamped ``stamp``."""
    msg = VerificationStatus(**fields.message_fields())
    msg.params_stamp, msg.bounds_stamp = stamp_from_ns(fields.params_stamp_ns), stamp_from_ns(fields.bounds_stamp_ns)
    if stamp is not None:
        msg.header.stamp = stamp
    if fields.witness is not None:
        msg.witness = witness_msg(fields.witness)
    return msg


def status_from_result(result: Any) -> VerificationStatus:
    """The verdict, numbers, inputs and witness of a run (a VerificationResult or its dict); the node fills the rest."""
    return status_msg(StatusFields.from_result(result))


def blank_status(verdict: int, problem: str, detail: str) -> VerificationStatus:
    """A status without run numbers (RUNNING, ERROR): every number NaN, so none is mistaken for a result."""
    return status_msg(StatusFields.blank(verdict, problem, detail))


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


#: most poses in a witness Path: rclpy builds every pose in Python (~30 µs each), and a 1,201-sample witness
#: blocked the node's only executor thread for 35-300 ms after its status, delaying the next input's callback
MAX_PATH_POSES = 256


def path_samples(count: int, columns: Sequence[Sequence[float]], limit: int = MAX_PATH_POSES) -> list[int]:
    """Indices of the samples a display Path keeps: every stride-th, the last, and each plotted column's extremes.

    The extremes are kept so that the drawn path still reaches the trajectory's farthest excursion (the point
    that matters in a falsification); the full witness stays in VerificationStatus.witness.
    """
    if count <= limit:
        return list(range(count))
    stride = math.ceil(count / limit)
    keep = set(range(0, count, stride))
    keep.add(count - 1)
    for col in columns:
        values = np.asarray(col[:count], dtype=float)
        if values.size and np.isfinite(values).any():
            keep.update((int(np.nanargmin(values)), int(np.nanargmax(values))))
    return sorted(keep)


def witness_path(witness: Mapping[str, Any] | None, plot_xy: tuple[str, str] | None, frame_id: str, stamp: Time) -> Path:
    """The witness in the plane ``plot_xy`` as nav_msgs/Path; pose k is stamped ``stamp + times[k]``.

    No witness gives an empty Path, so a latched subscriber never keeps showing an old trajectory. At most
    about MAX_PATH_POSES poses (see path_samples).
    """
    path = Path(header=Header(stamp=stamp, frame_id=frame_id))
    if not witness:
        return path
    cx, cy = plot_columns(witness.get("state_names", []), plot_xy)
    times, states = list(witness.get("times", [])), list(witness.get("states", []))
    count = min(len(times), len(states))
    columns = [[row[c] for row in states[:count]] for c in (cx, cy) if c is not None]
    base = ns_from_stamp(stamp)
    poses = []
    for k in path_samples(count, columns):
        t, row = float(times[k]), states[k]
        pose = PoseStamped()
        pose.header.frame_id = frame_id
        ns = base + int(t * 1e9)
        pose.header.stamp.sec, pose.header.stamp.nanosec = ns // 1_000_000_000, ns % 1_000_000_000
        pose.pose.position.x = t if cx is None else float(row[cx])
        pose.pose.position.y = 0.0 if cy is None else float(row[cy])
        pose.pose.orientation.w = 1.0
        poses.append(pose)
    path.poses = poses
    return path
