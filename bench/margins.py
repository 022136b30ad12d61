"""Issue 13 §3, "report the smallest margin each method certifies in that time": for every robot model of
bench/models, each method (uniform, adaptive, reach, and the `auto` default) is given the issue's 30 s per run
on the model's spec scaled to factor × the simulated worst case, from the widest factor down; the smallest
factor it verifies before its first failure is its margin (1.1 = the issue's 10 %). In-process, so the times
are the method's own (no interpreter start-up). Writes bench/margins.json.
"""

from __future__ import annotations

import argparse
import json
import math
import sys
import time
from pathlib import Path
from typing import Any

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

from bench.measure import load_average  # noqa: E402
from bench.reach import scaled  # noqa: E402
from rc_verifier.core.verify import verify  # noqa: E402

MODELS = ROOT / "bench" / "models"
METHODS = ("uniform", "adaptive", "reach", "auto")
#: spec factors tried, widest first (bound = factor × the simulated worst case; the files hold 1.1)
FACTORS = (5.0, 2.0, 1.5, 1.25, 1.1)


def margin(path: Path, method: str, limit: float) -> dict[str, Any]:
    """The smallest factor ``method`` verifies within ``limit`` s a run, trying FACTORS from the widest down."""
    tried = []
    best = None
    for factor in FACTORS:
        problem = scaled(path, factor)
        t = time.perf_counter()
        try:
            res = verify(problem, problem.default_eps or 0.01, method, time_limit=limit)
            verdict, g, message = res.verdict.value, res.robustness, res.message
        except Exception as exc:  # a refused run (e.g. uniform over its memory cap) is this method's answer
            verdict, g, message = "error", -math.inf, f"{type(exc).__name__}: {exc}"
        tried.append({"factor": factor, "verdict": verdict, "time_s": round(time.perf_counter() - t, 2),
                      "g_lower_bound": g if verdict == "verified" else None, "message": message[:300]})
        if verdict != "verified":
            break
        best = factor
    return {"smallest_factor_verified": best, "tried": tried}


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__)
    ap.add_argument("--limit", type=float, default=30.0, help="seconds per run (the issue's target)")
    ap.add_argument("--methods", nargs="*", default=list(METHODS))
    ap.add_argument("--only", nargs="*", default=None, help="model file stems (default: all)")
    ap.add_argument("--out", default=str(ROOT / "bench" / "margins.json"))
    args = ap.parse_args()
    paths = sorted(MODELS.glob("*.yaml"))
    if args.only:
        paths = [p for p in paths if p.stem in args.only]
    rows = []
    print(load_average(), flush=True)
    print(f"{'model':18} {'method':9} {'margin':>8}  tried (factor:verdict s)")
    for path in paths:
        for method in args.methods:
            row = {"model": path.stem, "method": method, **margin(path, method, args.limit)}
            rows.append(row)
            best = row["smallest_factor_verified"]
            shown = "none" if best is None else f"{100 * (best - 1):+.0f} %"
            print(f"{path.stem:18} {method:9} {shown:>8}  "
                  + ", ".join(f"{t['factor']:g}:{t['verdict']} {t['time_s']:g}" for t in row["tried"]), flush=True)
    Path(args.out).write_text(json.dumps({"rows": rows, "limit_s": args.limit, "factors": FACTORS, "load": load_average(),
                                          "note": "margin = smallest factor verified before the first failure, "
                                                  "bound = factor x the simulated worst case"},
                                         indent=1, default=str))


if __name__ == "__main__":
    main()
