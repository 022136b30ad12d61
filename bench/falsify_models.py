"""Falsification of the robot models (issue 13 §3): a −1 % violation must be falsified with a genuine witness
within 10 s by the default method, and the ARCH falsification problem (quad_D08) likewise.

Each robot model's file bounds its spec at 1.1 × the worst deviation found by simulation; here the bound is
set to ``factor`` × that worst case (0.99: the spec is violated by 1 % of its scale by some trajectory the
simulations found), and ``verify(problem, eps, method="auto")`` with no time limit (as the plain command runs it)
must answer ``falsified`` with a witness whose reference
re-simulation (DOP853, rtol 1e-11) has g < 0. Each problem runs ``--repeats`` times in fresh processes (the
probe's rounds depend on wall time), and the table gives the median [min–max] time. Writes
bench/falsify_models.json.
"""

from __future__ import annotations

import argparse
import json
import os
import subprocess
import sys
from pathlib import Path
from typing import Any

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

from bench.measure import load_average, spread  # noqa: E402

MODELS = ROOT / "bench" / "models"
ARCH_FALSIFY = ROOT / "bench" / "arch-nln" / "falsify"
#: the issue's target: a genuine witness within this many seconds
TARGET_S = 10.0

_ONE = """
import json, sys, time
sys.path.insert(0, {root!r})
t0 = time.perf_counter()
from rc_verifier.core.verify import verify
from rc_verifier.core.problem_file import load_problem_file
from bench.reach import scaled
path, factor = {path!r}, {factor!r}
problem = scaled(__import__('pathlib').Path(path), factor) if factor is not None else load_problem_file(path)
t1 = time.perf_counter()
r = verify(problem, problem.default_eps or 0.01, method="auto", time_limit={limit!r})  # None: auto's default
wall = time.perf_counter() - t1
w = r.witness
print(json.dumps({{"verdict": r.verdict.value, "wall_s": wall, "import_s": t1 - t0, "method": r.method,
                  "witness_g": None if w is None else float(w.g), "genuine": None if w is None else bool(w.g < 0),
                  "attempts": [(a["method"], a["verdict"], round(a["wall_time"], 3)) for a in (r.attempts or [])],
                  "message": r.message[:200]}}))
"""


def run_one(path: Path, factor: float | None, limit: float | None) -> dict[str, Any]:
    """One fresh process: load, scale, verify with auto; the JSON line it prints."""
    code = _ONE.format(root=str(ROOT), path=str(path), factor=factor, limit=limit)
    env = dict(os.environ, PYTHONPATH=str(ROOT))
    timeout = (limit or 120.0) + 120
    proc = subprocess.run([sys.executable, "-c", code], env=env, capture_output=True, text=True, timeout=timeout, check=False)
    if proc.returncode != 0:
        return {"verdict": "error", "message": proc.stderr[-400:]}
    return json.loads(proc.stdout.strip().splitlines()[-1])


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__)
    ap.add_argument("--factor", type=float, default=0.99, help="spec bound as a multiple of the simulated worst case")
    ap.add_argument("--limit", type=float, default=None, help="time limit given to verify (s; default none, as the plain command)")
    ap.add_argument("--repeats", type=int, default=3)
    ap.add_argument("--only", nargs="*", default=None, help="file stems to run (default: all)")
    ap.add_argument("--out", default=str(ROOT / "bench" / "falsify_models.json"))
    args = ap.parse_args()
    cases: list[tuple[Path, float | None]] = [(p, args.factor) for p in sorted(MODELS.glob("*.yaml"))]
    cases += [(p, None) for p in sorted(ARCH_FALSIFY.glob("*.yaml"))]
    if args.only:
        cases = [c for c in cases if c[0].stem in args.only]
    rows = []
    print(f"falsification, −{100 * (1 - args.factor):.3g} % violation of the robot models, ARCH falsify problems as given; "
          f"verify(method='auto', time_limit={args.limit}), target ≤ {TARGET_S:g} s, {args.repeats} fresh processes each [{load_average()}]")
    print(f"{'problem':18} {'falsified':>9} {'median s':>9} {'min–max s':>14} {'witness g (max)':>16}  decided by")
    for path, factor in cases:
        runs = [run_one(path, factor, args.limit) for _ in range(args.repeats)]
        ok = [r for r in runs if r.get("verdict") == "falsified" and r.get("genuine")]
        times = [r["wall_s"] for r in runs if "wall_s" in r]
        sp = spread(times) if times else {"median": float("nan"), "min": float("nan"), "max": float("nan"), "n": 0}
        gs = [r["witness_g"] for r in ok]
        row = {"problem": path.stem, "factor": factor, "falsified": len(ok), "runs": len(runs), "time_s": sp,
               "target_s": TARGET_S, "met": len(ok) == len(runs) and sp["max"] <= TARGET_S, "witness_g": gs, "detail": runs}
        rows.append(row)
        by = sorted({str(r.get("method")) for r in ok})
        print(f"{path.stem:18} {len(ok):>4}/{len(runs):<4} {sp['median']:9.3g} {sp['min']:6.3g}–{sp['max']:<7.3g} "
              f"{(max(gs) if gs else float('nan')):16.4g}  {', '.join(by) or runs[0].get('message', '')[:80]}", flush=True)
    Path(args.out).write_text(json.dumps({"rows": rows, "factor": args.factor, "limit_s": args.limit, "load": load_average()},
                                         indent=1, default=str))


if __name__ == "__main__":
    main()
