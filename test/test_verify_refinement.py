"""The uniform search's refinement loop: an attempt redone with finer steps skips the cross-check, nothing else changes."""

from __future__ import annotations

import pytest

from rc_verifier.core import reference
from rc_verifier.core import verify as verify_module
from rc_verifier.core.registry import get_problem


def _run(monkeypatch: pytest.MonkeyPatch, skip: bool) -> tuple[object, list[int]]:
    calls: list[int] = []
    real = reference.segment_ends
    monkeypatch.setattr(verify_module.reference, "segment_ends", lambda *a, **k: calls.append(1) or real(*a, **k))
    if not skip:
        real_check = verify_module._search_and_check
        monkeypatch.setattr(
            verify_module, "_search_and_check", lambda *a, skip_check_if=None, **k: real_check(*a, skip_check_if=None, **k)
        )
    result = verify_module.verify(get_problem("paper-2"))
    monkeypatch.undo()
    return result, calls


def test_a_redone_attempt_skips_its_cross_check_and_changes_nothing(monkeypatch: pytest.MonkeyPatch) -> None:
    """paper-2 is integrated twice (8, then 64 steps per segment): one DOP853 check, on the attempt the verdict rests on."""
    skipped, calls_skipped = _run(monkeypatch, skip=True)
    full, calls_full = _run(monkeypatch, skip=False)
    assert len(calls_full) == 2 and len(calls_skipped) == 1, (calls_full, calls_skipped)
    assert skipped.verdict == full.verdict and skipped.verdict.value == "verified"
    assert skipped.margin.substeps == full.margin.substeps == 64
    assert skipped.margin.integration == full.margin.integration
    assert skipped.counts["segments"] == full.counts["segments"]
    assert [c for c in skipped.checks if "integration check" in c] == [c for c in full.checks if "integration check" in c]
