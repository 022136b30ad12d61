"""The one table of VerificationStatus verdict codes (msg_defs/msg/VerificationStatus.msg), without ROS.

The node (rclpy), replay (rosbags) and the plots read the codes from here; a test checks that
they equal the constants of the generated message.
"""

from __future__ import annotations

#: engine verdict (Verdict.value, plus the node's "running" and "error") -> VerificationStatus constant
VERDICT_CODES: dict[str, int] = {
    "verified": 0,
    "falsified": 1,
    "inconclusive": 2,
    "over_budget": 3,
    "running": 4,
    "error": 5,
}
#: VerificationStatus constant -> verdict_label
VERDICT_LABELS: dict[int, str] = {code: name.upper() for name, code in VERDICT_CODES.items()}
RUNNING: int = VERDICT_CODES["running"]
