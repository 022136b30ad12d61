"""What a node under test publishes about itself, read as a user reads it (not from the node's private state).

The verification diagnostics (``/diagnostics``, once a second) carry the node's counts (runs_started,
verdicts, cancelled, input_errors, run_errors, timeouts, goals), its worker and its last verdict. A check
waits for the array that shows the event it is about (a verdict, a run in the worker), so what it reads
is ordered after that event.
"""

from __future__ import annotations

from collections.abc import Callable

from rc_verifier_msgs.msg import VerificationStatus

from rc_verifier.ros.harness import VerifierClient

#: the hang guard of a fresh node's first run: it includes the worker's warm-up (the compiled kernel is built
#: there when no cache exists yet, 15-20 s on a loaded 2-core machine); a run that hangs still fails
FIRST_RUN_S = 90.0


def diag_values(client: VerifierClient) -> dict[str, str]:
    """The key/values of the newest verification diagnostics ``client`` received."""
    array = client.diagnostics[-1]
    return {kv.key: kv.value for kv in array.status[0].values}


def published(client: VerifierClient, until: Callable[[dict[str, str]], object], what: str, timeout: float = 10.0) -> dict[str, str]:
    """The newest verification diagnostics once they satisfy ``until``; fails naming ``what`` after ``timeout`` s."""

    def find() -> dict[str, str] | None:
        if not client.diagnostics:
            return None
        values = diag_values(client)
        return values if until(values) else None

    return client.wait_until(find, timeout, what)


def published_after(client: VerifierClient, final: VerificationStatus, timeout: float = 10.0) -> dict[str, str]:
    """The diagnostics that name ``final`` as the node's last verdict: its counts include that run and all before it."""
    shown = f"{final.verdict_label} (run {final.run_id})"
    return published(client, lambda v: v.get("last_verdict") == shown, f"diagnostics showing {shown}", timeout)


def count(values: dict[str, str], key: str) -> int:
    """One of the node's counts from published diagnostics values."""
    return int(values[key])
