"""Load on the node process from a second process (scripts/stress/load.py): >= 1,000 ControllerParams/s.

Each test writes its table to ``out/stress/`` (and prints it: ``pytest -s``). What must hold is
``load.check`` / ``load.check_kill``: the final status answers the last message received (the
node's MCAP log says which), its verdict is the engine's, parameter services and the latched status
stay within the latency bounds, RSS stays flat, SIGINT exits within 2 s with a finalized log; a
SIGKILL mid-flood leaves a log readable up to the cut and no orphaned worker.
"""

from __future__ import annotations

import importlib.util
import json
import sys
from pathlib import Path
from types import ModuleType

import pytest

REPO = Path(__file__).resolve().parents[2]
OUT = REPO / "out" / "stress"
pytestmark = [
    pytest.mark.stress,
    pytest.mark.skipif(not (Path(sys.prefix) / "lib" / "rc_verifier" / "node").exists(), reason="run `make setup` first"),
]


def _load() -> ModuleType:
    spec = importlib.util.spec_from_file_location("rc_verifier_stress_load", REPO / "scripts" / "stress" / "load.py")
    assert spec is not None and spec.loader is not None
    module = importlib.util.module_from_spec(spec)
    sys.modules[spec.name] = module  # dataclasses look their module up
    spec.loader.exec_module(module)
    return module


load = _load()


def _save(name: str, report: dict, text: str) -> None:
    OUT.mkdir(parents=True, exist_ok=True)
    (OUT / f"{name}.json").write_text(json.dumps(report, indent=1), encoding="utf-8")
    (OUT / f"{name}.md").write_text(text + "\n", encoding="utf-8")
    print(f"\n{name}\n{text}")


def test_flood_alternating_gains_10s() -> None:
    """10,000 messages in 10 s, verified/falsified gains alternating: the final verdict answers the last one."""
    report = load.run_load(rate=1000.0, duration=10.0, pattern="alternate")
    _save("load_alternate", report, load.table(report) + "\n\n" + load.rss_timeline(report))
    assert load.check(report) == []
    assert report["flood"]["sent"] >= 10_000
    assert report["log"]["summary"]["runs_started"] == str(report["log"]["running"])


def test_flood_with_bad_messages_and_bounds() -> None:
    """Every third message NaN, bounds changing too: ERRORs for the bad ones, the final verdict for the last good input."""
    report = load.run_load(rate=1000.0, duration=5.0, pattern="mixed")
    _save("load_mixed", report, load.table(report))
    assert load.check(report) == []
    log = report["log"]
    assert log["errors"] > 0 and log["summary"]["input_errors"] == str(log["errors"])
    assert report["final"]["input_upper"] == [report["expected"]["bounds"][1]]


def test_sigkill_mid_flood_leaves_a_readable_log() -> None:
    """SIGKILL 4 s into the flood: every complete record reads back without the summary; the worker exits by itself."""
    report = load.run_load(rate=1000.0, duration=6.0, pattern="alternate", kill_at=4.0)
    keys = ("log", "torn_readers", "worker_exit_after_kill_s", "exit_code")
    _save("load_sigkill", report, json.dumps({k: report.get(k) for k in keys}, indent=1))
    assert load.check_kill(report) == []
