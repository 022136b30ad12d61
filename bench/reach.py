"""Benchmark of the reach method (rc_verifier/core/reach): every ARCH-COMP NLN verify problem and the
robot models of bench/models/, one table, written to bench/reach.json.

Published times are those the benchmark folder's README quotes (a secondary, unverified copy of one
year's ARCH tables); their machines differ from ours, so the ratio is indicative only.
The "cpu s" column is the process time: on a loaded shared machine it is closer to what the run takes
alone than the wall time. `--quick` runs only Laub–Loomis W = 0.01 (a smoke run); `--limit S` caps each ARCH run
(default 60 s), `--model-limit S` each robot-model run (default 30 s).
"""

from __future__ import annotations

import argparse
import copy
import json
import math
import sys
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

import yaml  # noqa: E402

from rc_verifier.core.problem import Problem  # noqa: E402
from rc_verifier.core.problem_file import load_problem_file, problem_from_config  # noqa: E402
from rc_verifier.core.reach import verify_reach  # noqa: E402

#: the ARCH-COMP NLN problem files, copied into the repository (bench/arch-nln/README.md says where from)
ARCH = ROOT / "bench" / "arch-nln" / "verify"
MODELS = ROOT / "bench" / "models"
SOURCE = "arch-nln/README.md (secondary copy of one year's ARCH tables: JuliaReach)"
#: (file, fastest published time s or None, options for reach)
CASES: list[tuple[Path, float | None, dict]] = [
    (ARCH / "lalo_W001.yaml", 1.1, {"max_step": 0.125, "refine": 0}),
    # lalo_W005 / W01 at the default max_step 0.02: 3 and 2 parts (at 0.0625: 12-13 and 16; docs/reach.md)
    (ARCH / "lalo_W005.yaml", 0.7, {"max_step": 0.02}),
    (ARCH / "lalo_W01.yaml", 0.9, {"max_step": 0.02}),
    (ARCH / "cvdp23.yaml", 0.4, {"max_step": 0.05}),
    (ARCH / "vdp1.yaml", None, {"max_step": 0.02}),
    # vdp2 needs about a hundred initial parts: at max_step 0.02 and max_parts 256, 120 parts and 95,957 steps (at 0.01
    # and 128: 72 parts, 102,498 steps); the default max_parts 64 is what stops it
    (ARCH / "vdp2.yaml", None, {"max_step": 0.02, "max_parts": 256}),
    # third order off where it measured no fewer steps and a dearer step (quad_D04: 0.98 s against 0.50-0.76 s)
    (ARCH / "quad_D01.yaml", None, {"max_step": 0.05, "refine": 0, "third": 0}),
    (ARCH / "quad_D04.yaml", None, {"max_step": 0.05, "refine": 0, "third": 0}),
    # lifted (reach/lift.py): reach's defaults for a lifted model (max_step 0.01, max_order 120) prove both at +10 %
    (MODELS / "cartpole.yaml", None, {}),
    (MODELS / "quadrotor_planar.yaml", None, {}),
    (MODELS / "quadrotor12.yaml", None, {"max_step": 0.0625, "third": 0}),
]


#: spec scale factors tried for the robot models (1.1 = the file's bound, 10 % above the simulated worst case)
FACTORS = (1.0, 1.1, 1.25, 1.5, 2.0, 3.0, 5.0)


def scaled_config(path: Path, factor: float) -> dict:
    """A robot model's configuration with its spec bound set to factor × the simulated worst case (the file has 1.1×)."""
    cfg = yaml.safe_load(path.read_text())
    spec = copy.deepcopy(cfg["spec"])
    atom = spec["always"]
    if "inside_box" in atom:
        atom["inside_box"]["half_width"] = [w / 1.1 * factor for w in atom["inside_box"]["half_width"]]
    else:  # "B - x3"
        bound, rest = atom["expr"].split(" - ", 1)
        atom["expr"] = f"{float(bound) / 1.1 * factor!r} - {rest}"
    cfg["spec"] = spec
    return cfg


def scaled(path: Path, factor: float) -> Problem:
    """The robot model with its spec bound set to factor × the simulated worst case (the file has 1.1×)."""
    return problem_from_config(scaled_config(path, factor), str(path))


def margins(path: Path, opts: dict, limit: float) -> tuple[float | None, list[dict]]:
    """The smallest factor (bound = factor × simulated worst) that reach verifies within ``limit`` s each."""
    tried = []
    best = None
    for factor in sorted(FACTORS, reverse=True):
        t = time.perf_counter()
        res = verify_reach(scaled(path, factor), 0.01, time_limit=limit, **opts)
        tried.append({"factor": factor, "verdict": res.verdict.value, "time_s": round(time.perf_counter() - t, 2),
                      "g_lower_bound": res.robustness, "message": res.message})
        if res.verdict.value != "verified":
            break
        best = factor
    return best, tried


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__)
    ap.add_argument("--quick", action="store_true")
    ap.add_argument("--only", nargs="*", default=None, help="problem file stems to run (default: all)")
    ap.add_argument("--limit", type=float, default=60.0, help="seconds per ARCH problem")
    ap.add_argument("--model-limit", type=float, default=30.0, help="seconds per robot model run (the issue's target)")
    ap.add_argument("--out", default=str(ROOT / "bench" / "reach.json"))
    args = ap.parse_args()
    cases = CASES[:1] if args.quick else CASES
    if args.only:
        cases = [c for c in cases if c[0].stem in args.only]
    rows = []
    print(f"{'problem':18} {'n':>3} {'m':>2} {'K':>4} {'verdict':13} {'ours s':>8} {'cpu s':>7} {'published s':>11} {'ratio':>7} {'g ≥':>9}  note")
    for path, published, opts in cases:
        prob = load_problem_file(path)
        # the same cap for all ARCH problems (the 10× target is judged from the times, not enforced); the robot
        # models' target is 30 s
        limit = args.model_limit if path.parent == MODELS else args.limit
        t, c = time.perf_counter(), time.process_time()
        res = verify_reach(prob, prob.default_eps or 0.05, time_limit=limit, **opts)
        wall, cpu = time.perf_counter() - t, time.process_time() - c
        ratio = wall / published if published else math.nan
        cov = res.coverage or {}
        row = {
            "problem": prob.name, "n": prob.n, "m": prob.m, "K": prob.horizon, "verdict": res.verdict.value,
            "time_s": round(wall, 3), "cpu_s": round(cpu, 3), "published_s": published, "published_source": SOURCE if published else None,
            "ratio": None if math.isnan(ratio) else round(ratio, 2), "g_lower_bound": res.robustness,
            "time_limit_s": limit, "options": opts, "steps": cov.get("steps"), "parts": cov.get("parts_total"),
            "tightest": cov.get("tightest"), "message": res.message,
        }
        if path.parent == MODELS:
            best, tried = margins(path, opts, limit)
            row["smallest_factor_verified"] = best
            row["factors_tried"] = tried
            print(f"  {prob.name}: smallest spec factor verified in {limit:g} s: {best} (1.1 = 10 % margin); tried "
                  + ", ".join(f"{t['factor']}:{t['verdict']}" for t in tried), flush=True)
        rows.append(row)
        pub = f"{published:g}" if published else "—"
        rat = f"{ratio:.1f}×" if published else "—"
        print(f"{prob.name:18} {prob.n:3d} {prob.m:2d} {prob.horizon:4d} {res.verdict.value:13} {wall:8.2f} {cpu:7.2f} {pub:>11} {rat:>7} "
              f"{res.robustness:9.4g}  {res.message[:90]}", flush=True)
    out = Path(args.out)
    if args.only and out.exists():  # a partial run replaces its rows in the existing table
        names = {r["problem"] for r in rows}
        old = [r for r in json.loads(out.read_text()).get("rows", []) if r["problem"] not in names]
        order = [load_problem_file(c[0]).name for c in CASES]
        rows = sorted(old + rows, key=lambda r: order.index(r["problem"]) if r["problem"] in order else len(order))
    out.write_text(json.dumps({"rows": rows, "note": "published times: other machines; ratio indicative only"},
                              indent=1, default=str))


if __name__ == "__main__":
    main()
