"""The adaptive search's (x, S) integration, numpy against the compiled kernel, side by side in one process.

    .venv/bin/python bench/adaptive_kernel.py [--repeats 5] [--runs 2] [--only segment|whole]

Two tables, each interleaved (numpy, kernel, numpy, kernel, ...) so that a noisy machine hits both
alike, median with min and max:
* ``segment``: re-simulating 81 split cells over every segment (Simulator.simulate), in µs per
  cell-segment, and the largest relative difference of the end states and sensitivities;
* ``whole``: verify_adaptive end to end on problems that finish, with the verdict, the cells and the
  proven lower bound of g of both (they must agree);
* ``progress`` (only with ``--only progress``, 2 × 30 s): issue 13's planar quadrotor (K = 2, spec
  |x|, |z| ≤ 1), which neither finishes in 120 s: segments integrated and cells certified in 30 s.
Everything else (the plain integrations of probes and witnesses) runs on numpy in both columns
(``RC_VERIFIER_KERNEL=numpy``); only the (x, S) integrator differs (sensitivity.FORCE). The kernel is
compiled or loaded before the first timed run. Writes bench/adaptive_kernel.json.
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import os
import statistics
import subprocess
import sys
import time
from pathlib import Path

HERE = Path(__file__).resolve().parent
ROOT = HERE.parent
sys.path.insert(0, str(ROOT))
os.environ["RC_VERIFIER_KERNEL"] = "numpy"  # the plain integrations stay on numpy in both columns

import numpy as np  # noqa: E402
import yaml  # noqa: E402

from rc_verifier.core import compiled  # noqa: E402
from rc_verifier.core.adaptive import sensitivity  # noqa: E402
from rc_verifier.core.adaptive.cells import split  # noqa: E402
from rc_verifier.core.adaptive.search import AdaptiveSearch, verify_adaptive  # noqa: E402
from rc_verifier.core.problem import Problem  # noqa: E402
from rc_verifier.core.problem_file import load_problem_file, problem_from_config  # noqa: E402

MODES = ("numpy", "numba")


def pendulum(horizon: int, half_width: float = 0.3) -> Problem:
    """test/test_adaptive_compiled.py's pendulum (tanh-saturated PD, torque gust) over ``horizon`` segments."""
    return problem_from_config({
        "name": f"pendulum K={horizon}",
        "states": {"th": [-2, 2], "om": [-4, 4]},
        "initial": {"th": [-0.1, 0.1], "om": [-0.1, 0.1]},
        "inputs": {"w": [-0.2, 0.2]},
        "params": {"c": 0.5},
        "dynamics": {"th": "om", "om": "-sin(th) - c*om + tanh(-2*th - om) + w"},
        "dt": 0.5, "horizon": horizon, "eps": 0.05,
        "spec": {"always": {"inside_box": {"coords": ["th"], "center": [0.0], "half_width": [half_width]}}},
    }, "bench")


def model(stem: str, horizon: int) -> Problem:
    p = load_problem_file(HERE / "models" / f"{stem}.yaml")
    return dataclasses.replace(p, horizon=horizon, name=f"{stem} K={horizon}")


def issue_quadrotor() -> Problem:
    """Issue 13's planar quadrotor: bench/models/quadrotor_planar.yaml over K = 2 segments, spec |x|, |z| <= 1."""
    cfg = yaml.safe_load((HERE / "models" / "quadrotor_planar.yaml").read_text())
    cfg["horizon"] = 2
    cfg["spec"]["always"]["inside_box"]["half_width"] = [1.0, 1.0]
    cfg["name"] = "quadrotor_planar |x|,|z|<=1 K=2"
    return problem_from_config(cfg, "bench")


def _force(mode: str) -> None:
    sensitivity.FORCE[0] = None if mode == "numpy" else "numba"


def segment_row(problem: Problem, repeats: int) -> dict:
    """µs per cell-segment of Simulator.simulate on 81 cells (4 rounds of random splits), both ways."""
    with np.errstate(all="ignore"):
        search = AdaptiveSearch(problem, problem.default_eps or 0.05)
        sim = search.sim
        cells, rng = search.root, np.random.default_rng(0)
        for _ in range(4):
            cells, _ = split(cells, rng.integers(0, sim.P, len(cells)), sim.n, sim.m)
        start = np.zeros(len(cells), dtype=np.int64)
        sim.use_kernel("numba")
        started = time.perf_counter()
        ready = sim._choose_kernel() is not None
        load_s = time.perf_counter() - started
        if not ready:
            return {"problem": problem.name, "error": "; ".join(compiled.ERRORS[-1:]) or "no kernel"}
        times: dict[str, list[float]] = {m: [] for m in MODES}
        out: dict[str, object] = {}
        for _ in range(repeats):
            for mode in MODES:
                c = cells.take(np.arange(len(cells)))
                sim.use_kernel(mode)
                t = time.perf_counter()
                sim.simulate(c, start)
                times[mode].append(time.perf_counter() - t)
                out[mode] = c
    a, b = out["numpy"], out["numba"]
    diff = {}
    for name in ("node_states", "node_sensitivities", "atom_linear_lower", "linear_hull_hi"):
        x, y = getattr(a, name), getattr(b, name)
        diff[name] = float(np.max(np.abs(x - y)) / max(float(np.max(np.abs(x))), 1e-300))
    per = len(cells) * problem.horizon
    med = {m: statistics.median(times[m]) / per * 1e6 for m in MODES}
    return {
        "problem": problem.name, "n": problem.n, "P": sim.P, "steps_per_segment": sim.steps, "cell_segments": per,
        "numpy_us": med["numpy"], "numpy_us_range": [min(times["numpy"]) / per * 1e6, max(times["numpy"]) / per * 1e6],
        "kernel_us": med["numba"], "kernel_us_range": [min(times["numba"]) / per * 1e6, max(times["numba"]) / per * 1e6],
        "speedup": med["numpy"] / med["numba"], "kernel_ready_s": load_s, "max_rel_diff": diff,
    }


def whole_row(problem: Problem, eps: float, runs: int, limit: float) -> dict:
    """verify_adaptive end to end, interleaved numpy / kernel, ``runs`` of each."""
    _force("numba")
    with np.errstate(all="ignore"):
        AdaptiveSearch(problem, eps).sim._choose_kernel()  # compile or load before timing
    walls: dict[str, list[float]] = {m: [] for m in MODES}
    last: dict[str, dict] = {}
    for _ in range(runs):
        for mode in MODES:
            _force(mode)
            t = time.perf_counter()
            r = verify_adaptive(problem, eps, time_limit=limit)
            walls[mode].append(time.perf_counter() - t)
            c = r.certificate
            last[mode] = {"verdict": r.verdict.value, "cells_certified": c.cells_certified, "g_lower_bound": c.g_lower_bound,
                          "segments": r.counts.get("segments")}
    _force("numpy")
    med = {m: statistics.median(walls[m]) for m in MODES}
    return {"problem": problem.name, "eps": eps, "numpy_s": med["numpy"], "numpy_s_range": [min(walls["numpy"]), max(walls["numpy"])],
            "kernel_s": med["numba"], "kernel_s_range": [min(walls["numba"]), max(walls["numba"])],
            "speedup": med["numpy"] / med["numba"], "numpy": last["numpy"], "kernel": last["numba"],
            "agree": last["numpy"] == last["numba"]}


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--repeats", type=int, default=5, help="interleaved repeats of each segment row")
    parser.add_argument("--runs", type=int, default=2, help="interleaved runs of each whole verify_adaptive row")
    parser.add_argument("--only", choices=("segment", "whole", "progress"), default=None)
    parser.add_argument("--out", type=Path, default=HERE / "adaptive_kernel.json")
    args = parser.parse_args(argv)
    if not compiled.available():
        print("numba is not installed: nothing to compare")
        return 0
    load_before = os.getloadavg()
    report: dict = {"date": time.strftime("%Y-%m-%d %H:%M:%S UTC", time.gmtime()),
                    "commit": subprocess.run(["git", "rev-parse", "--short", "HEAD"], cwd=ROOT, capture_output=True, text=True).stdout.strip(),
                    "load_before": load_before}
    if args.only in (None, "segment"):
        rows = []
        print(f"{'problem':22} {'n':>3} {'P':>3} {'steps':>5} {'numpy µs':>10} {'kernel µs':>10} {'speedup':>8}  max rel diff (x, S)")
        for problem in (pendulum(4), model("quadrotor_planar", 2), model("cartpole", 2), model("quadrotor12", 2)):
            row = segment_row(problem, args.repeats)
            rows.append(row)
            if "error" in row:
                print(f"{row['problem']:22} {row['error']}")
                continue
            d = row["max_rel_diff"]
            print(f"{row['problem']:22} {row['n']:3d} {row['P']:3d} {row['steps_per_segment']:5d} {row['numpy_us']:10.1f} "
                  f"{row['kernel_us']:10.1f} {row['speedup']:7.1f}x  {d['node_states']:.1e}, {d['node_sensitivities']:.1e}", flush=True)
        report["segment"] = rows
    if args.only in (None, "whole"):
        rows = []
        print(f"{'problem':22} {'numpy s':>9} {'kernel s':>9} {'speedup':>8}  verdict, cells certified, g bound (numpy = kernel?)")
        for problem, eps in ((pendulum(2), 0.05), (pendulum(4), 0.05)):
            row = whole_row(problem, eps, args.runs, 120.0)
            rows.append(row)
            a = row["numpy"]
            print(f"{row['problem']:22} {row['numpy_s']:9.2f} {row['kernel_s']:9.2f} {row['speedup']:7.2f}x  {a['verdict']}, "
                  f"{a['cells_certified']}, {a['g_lower_bound']:.6g} ({'same' if row['agree'] else 'DIFFER: ' + str(row['kernel'])})", flush=True)
        report["whole"] = rows
    if args.only == "progress":
        problem = issue_quadrotor()
        _force("numba")
        with np.errstate(all="ignore"):
            AdaptiveSearch(problem, 0.01).sim._choose_kernel()
        rows = []
        for mode in MODES:
            _force(mode)
            t = time.perf_counter()
            r = verify_adaptive(problem, 0.01, time_limit=30.0)
            c = r.certificate
            rows.append({"problem": problem.name, "integrator": mode, "wall_s": time.perf_counter() - t, "verdict": r.verdict.value,
                         "segments": r.counts.get("segments"), "cells_certified": c.cells_certified,
                         "certified_fraction": c.certified_fraction})
            print(f"{problem.name:22} {mode:6} {rows[-1]['wall_s']:6.1f} s {r.verdict.value:13} segments {rows[-1]['segments']}, "
                  f"cells certified {c.cells_certified}", flush=True)
        _force("numpy")
        report["progress"] = rows
    report["load_after"] = os.getloadavg()
    if args.only is not None and args.out.exists():  # keep the other table of an earlier full run
        old = json.loads(args.out.read_text())
        old.update(report)
        report = old
    args.out.write_text(json.dumps(report, indent=1) + "\n")
    print(f"load average {load_before[0]:.2f} before, {report['load_after'][0]:.2f} after; wrote {args.out}")
    return 0 if all(r.get("agree", True) for r in report.get("whole", [])) else 1


if __name__ == "__main__":
    raise SystemExit(main())
