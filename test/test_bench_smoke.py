"""Smoke run of the benchmark suite at its smallest sizes (bench/run.py --quick).

It checks that the table and the JSON have their structure. It also checks the one claim
the baseline comparison rests on: the solve_ivp loop and the engine run the same search,
with the same number of segments, the same verdict and the same robustness within 1e-6.
"""

from __future__ import annotations

import importlib.util
import json
import math
import subprocess
import sys
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]


@pytest.fixture(scope="module")
def quick(tmp_path_factory: pytest.TempPathFactory) -> tuple[str, dict]:
    out = tmp_path_factory.mktemp("bench") / "results.json"
    proc = subprocess.run(
        [sys.executable, str(ROOT / "bench" / "run.py"), "--quick", "--out", str(out)],
        cwd=ROOT, capture_output=True, text=True, timeout=120, check=False,
    )
    assert proc.returncode == 0, proc.stdout[-3000:] + proc.stderr[-3000:]
    return proc.stdout, json.loads(out.read_text())


def test_table_printed(quick: tuple[str, dict]) -> None:
    stdout, _ = quick
    for header in ("section", "verdict", "segments", "RK steps", "wall s", "seg/s", "peak RSS MB", "Growth fits:", "Baseline:", "speed-up"):
        assert header in stdout
    for name in ("paper-1", "paper-2", "paper-3", "paper-4"):
        assert name in stdout


def test_json_structure(quick: tuple[str, dict]) -> None:
    _, data = quick
    assert data["quick"] is True and data["rss_source"]
    sections = {r["section"] for r in data["rows"]}
    assert {"paper", "scaling:horizon", "scaling:eps", "scaling:dim6"} <= sections
    for r in data["rows"]:
        for key in ("problem", "eps", "alpha_x", "alpha_u", "mode", "segments", "probe_segments", "rk_steps", "wall_s",
                    "segments_per_s", "peak_rss_mb", "verdict"):
            assert key in r, key
        assert r["wall_s"] > 0 and r["peak_rss_mb"] > 0
        assert r["integrated_columns"] >= r["segments_total"]
    paper = [r for r in data["rows"] if r["section"] == "paper" and r["problem"].startswith("paper")]
    assert len(paper) == 4 and all(r["verdict"] in {"verified", "falsified", "inconclusive", "over_budget"} for r in paper)
    for series in ("scaling:horizon", "scaling:eps", "scaling:dim6"):
        assert sum(r["section"] == series for r in data["rows"]) >= 3
    assert len(data["fits"]) == 3
    for fit in data["fits"]:
        assert all(math.isfinite(fit[k]) for k in ("segments_slope", "rk_steps_slope", "wall_slope"))
    horizon = next(f for f in data["fits"] if f["series"] == "scaling:horizon")
    assert horizon["segments_slope"] > 1.0  # the tree grows about M-fold per segment of horizon


def test_baseline_agrees_with_engine(quick: tuple[str, dict]) -> None:
    _, data = quick
    assert len(data["baseline"]) >= 2
    for b in data["baseline"]:
        assert b["segments_match"], b
        assert b["verdict_match"], b
        assert b["speedup"] > 0
        if b["baseline"].startswith("DOP853"):
            assert b["robustness_diff"] <= 1e-6, b


def test_limit_and_task_b(quick: tuple[str, dict]) -> None:
    _, data = quick
    assert data["verify_before_after"]["same_result"]
    if importlib.util.find_spec("numba") is None:
        assert data["limit"] == [] and data["limit_skipped"]
        return
    assert data["limit"] and data["integrate_before_after"]
    for r in data["limit"]:
        assert 0 < r["fraction_of_limit_1thread"]
        assert r["kernel_max_abs_dx"] < 1e-9 and r["kernel_hull_max_diff"] <= r["kernel_max_abs_dx"]
    assert all(t["bitwise_equal"] for t in data["integrate_before_after"])
