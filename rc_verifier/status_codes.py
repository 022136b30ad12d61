"""The one table of VerificationStatus verdict codes (msg_defs/msg/VerificationStatus.msg), without ROS.

The node (rclpy), replay (rosbags) and the plots read the codes from here; a test checks that
they equal the constants of the generated message.
"""

from __future__ import annotations

#: engine verdict (Verdict.value, plus the node's "running" and "error") -> VerificationStatus constant
#: 0 is UNKNOWN: a zeroed or default-constructed message must never read as a proof
VERDICT_CODES: dict[str, int] = {
    "unknown": 0,
    "verified": 1,
    "falsified": 2,
    "inconclusive": 3,
    "over_budget": 4,
    "running": 5,
    "error": 6,
}
#: VerificationStatus constant -> verdict_label
VERDICT_LABELS: dict[int, str] = {code: name.upper() for name, code in VERDICT_CODES.items()}
RUNNING: int = VERDICT_CODES["running"]
UNKNOWN: int = VERDICT_CODES["unknown"]


def label_of(verdict: int, verdict_label: str = "") -> str:
    """The verdict of a recorded status as text: its ``verdict_label`` when it has one, else the code's name.

    Why: the codes were renumbered (UNKNOWN=0); a log recorded with the old numbers still says what it
    meant in ``verdict_label``, which every status the node ever published carries.
    """
    if verdict_label:
        return str(verdict_label)
    return VERDICT_LABELS.get(int(verdict), "UNKNOWN")


def is_running(verdict: int, verdict_label: str = "") -> bool:
    """Whether a recorded status is a RUNNING one (old and new numbering alike, see :func:`label_of`)."""
    return label_of(verdict, verdict_label) == "RUNNING"


def is_final(verdict: int, verdict_label: str = "") -> bool:
    """Whether a recorded status answers a run: not RUNNING, and not UNKNOWN (a run the lifecycle paused)."""
    return label_of(verdict, verdict_label) not in ("RUNNING", "UNKNOWN")
