"""The node's ``/diagnostics``: the verdict's level and summary, the run log's state, the followed controller.

Why apart from the node: the levels are a contract with aggregators (a routine re-run must not grey the
node out; FALSIFIED is ERROR; no proof yet is WARN); they are decided here from the statuses alone.
"""

from __future__ import annotations

import socket
from collections.abc import Mapping

from diagnostic_msgs.msg import DiagnosticArray, DiagnosticStatus, KeyValue
from rc_verifier_msgs.msg import VerificationStatus

from .follow import ControllerFollower

NODE_NAME = "rc_verifier"
#: diagnostics level of each final status; RUNNING keeps the level of the last run's outcome (see level_and_summary)
DIAG_LEVEL = {
    VerificationStatus.UNKNOWN: DiagnosticStatus.WARN,
    VerificationStatus.VERIFIED: DiagnosticStatus.OK,
    VerificationStatus.FALSIFIED: DiagnosticStatus.ERROR,
    VerificationStatus.INCONCLUSIVE: DiagnosticStatus.WARN,
    VerificationStatus.OVER_BUDGET: DiagnosticStatus.WARN,
    VerificationStatus.ERROR: DiagnosticStatus.ERROR,
}
#: diagnostics level while the first run is still going: not a proof yet, but not stale data either
NO_VERDICT_LEVEL = DiagnosticStatus.WARN
#: the longest diagnostic message (an aggregator's line, not a log)
MESSAGE_LIMIT = 300


def hardware_id(problem: str) -> str:
    """The host and problem the verdict is about: aggregators group statuses by hardware_id."""
    return f"{socket.gethostname()}/{problem}"


def verdict_level_and_summary(st: VerificationStatus | None, last_outcome: VerificationStatus | None) -> tuple[bytes, str]:
    """Level and message of the verification diagnostic from the last status and the last run's outcome.

    A run in flight keeps the level of the last run's outcome and says "re-verifying": a routine re-run
    must not grey the node out (STALE) in every aggregator; before the first outcome it is WARN (no proof yet).
    """
    if st is None:
        return NO_VERDICT_LEVEL, "NONE: no run yet"
    if st.verdict != VerificationStatus.RUNNING:
        return DIAG_LEVEL.get(st.verdict, DiagnosticStatus.ERROR), f"{st.verdict_label}: {st.detail}"
    if last_outcome is None:
        return NO_VERDICT_LEVEL, f"verifying (no verdict yet): {st.detail}"
    return (
        DIAG_LEVEL.get(last_outcome.verdict, DiagnosticStatus.ERROR),
        f"re-verifying: {st.detail}; last verdict {last_outcome.verdict_label} (run {last_outcome.run_id}): {last_outcome.detail}",
    )


def status(level: bytes, name: str, problem: str, message: str, values: Mapping[str, str]) -> DiagnosticStatus:
    return DiagnosticStatus(
        level=level,
        name=f"{NODE_NAME}: {name}",
        hardware_id=hardware_id(problem),
        message=message[:MESSAGE_LIMIT],
        values=[KeyValue(key=k, value=v) for k, v in values.items()],
    )


def log_status(problem: str, error: str, text: str, path: str, messages: int) -> DiagnosticStatus:
    """The run log: OK, or ERROR with its reason (the node keeps verifying without a log)."""
    level = DiagnosticStatus.ERROR if error else DiagnosticStatus.OK
    return status(level, "run log", problem, text, {"path": path, "messages": str(messages)})


def follow_status(follower: ControllerFollower, problem: str) -> DiagnosticStatus:
    """The followed controller: connected (OK), or waiting / lost / missing parameters (WARN), never a crash."""
    f = follower.state()
    text = {
        "waiting": "not found yet: waiting for it to appear (its gains are not followed meanwhile)",
        "reading": "found: reading its parameters",
        "connected": "connected: following its parameters",
        "lost": "lost (node gone or restarting): the last values stay in use until it is back",
    }[f.state]
    if f.missing:
        text += f"; it has no {', '.join(follower.mapping[m] for m in f.missing)}: the defaults apply"
    level = DiagnosticStatus.OK if f.state == "connected" and not f.missing else DiagnosticStatus.WARN
    values = {
        "controller_node": f.controller,
        "state": f.state,
        "followed": ", ".join(f"{ours}<-{theirs}" for ours, theirs in follower.mapping.items()),
        "values": ", ".join(f"{k}={v!r}" for k, v in f.values.items()),
        "missing": ", ".join(f.missing),
        "appearances": str(f.appearances),
        "parameter_events": str(f.events),
    }
    return status(level, "controller", problem, f"{f.controller}: {text}", values)


def array(statuses: list[DiagnosticStatus], stamp: object) -> DiagnosticArray:
    out = DiagnosticArray(status=statuses)
    out.header.stamp = stamp
    return out
