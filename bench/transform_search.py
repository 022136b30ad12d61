"""The search for the diagonal transformation, old (Nelder–Mead, bench/legacy_transform.py) and new (batched), side by side.

For each problem, bound (norm, lognorm) and search (tree, grid): the predicted work of the chosen T (log segments,
with the plan's 1,201-point θ scan and floors) and the time of each search, interleaved in one process, median of
``--repeats``. A new T predicting more work than the old is marked WORSE.

    .venv/bin/python bench/transform_search.py [--repeats 3]
"""

from __future__ import annotations

import argparse
import glob
import math
import statistics
import sys
import time
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from bench import cases
from bench.legacy_transform import search_transform_nelder_mead
from bench.measure import load_average
from rc_verifier.core import transform_search
from rc_verifier.core.dispersion import best_log_work
from rc_verifier.core.lipschitz import transformed_lognorm, transformed_norms
from rc_verifier.core.methods import DEFAULT_RESERVE
from rc_verifier.core.problem import Problem, Transform
from rc_verifier.core.problem_file import load_problem_file
from rc_verifier.core.rc import rc_coefficients
from rc_verifier.core.registry import get_problem
from rc_verifier.core.spec_bounds import spec_constants
from rc_verifier.core.verify import _SHARED_BOUND, _check_eps

HERE = Path(__file__).resolve().parent


def _work(problem: Problem, eb, eps: float, l_b: float, mode: str, kind: str, t: Transform) -> float:
    if kind == "lognorm":
        lx, lu, _ = transformed_lognorm(eb.jx, eb.jx_diag_hi, eb.ju, t)
    else:
        lx, lu, _ = transformed_norms(eb.jx, eb.ju, t)
    rc = rc_coefficients(lx, lu, problem.dt, problem.horizon, t, eps, l_b, problem.m > 0, kind)
    return best_log_work(problem, t, rc, eps / l_b * (1.0 - DEFAULT_RESERVE), mode)[0]


def problems() -> list[tuple[str, Problem]]:
    out = [(n, get_problem(n)) for n in ("paper-1", "paper-2", "paper-3", "paper-4", "lane-keeping")]
    out += [("lin2 K=8", cases.lin2(8)), ("lin2 K=30", cases.lin2(30)), ("quadrotor6", cases.quadrotor())]
    out += [(Path(f).stem, load_problem_file(f)) for f in sorted(glob.glob(str(HERE / "models" / "*.yaml")))]
    return out


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--repeats", type=int, default=3)
    args = parser.parse_args()
    print(f"transformation search, old (Nelder–Mead) vs new (batched), median of {args.repeats} [{load_average()}]")
    print(f"{'problem':22s} {'search':6s} {'bound':7s} {'old log seg':>11s} {'old ms':>7s} {'new log seg':>11s} {'new ms':>7s}  evals")
    totals = [0.0, 0.0]
    for name, p in problems():
        eps = _check_eps(None, p)
        eb = _SHARED_BOUND.entry_bounds(p, p.state_box)
        base = _SHARED_BOUND.constants(p, Transform.identity(p.n, p.m), p.state_box)
        l_b = spec_constants(p, p.state_box, base.rate).l_b
        for mode in ("tree", "grid"):
            for kind in ("norm", "lognorm"):
                old_s, new_s = [], []
                for _ in range(args.repeats):
                    t0 = time.perf_counter()
                    t_old, _ = search_transform_nelder_mead(p, eb, eps, l_b, mode, DEFAULT_RESERVE, 0, kind)
                    t1 = time.perf_counter()
                    stats = transform_search.SearchStats()
                    t_new, _ = transform_search.search(p, eb, eps, l_b, mode, DEFAULT_RESERVE, kind, stats=stats)
                    t2 = time.perf_counter()
                    old_s.append(t1 - t0)
                    new_s.append(t2 - t1)
                vo, vn = _work(p, eb, eps, l_b, mode, kind, t_old), _work(p, eb, eps, l_b, mode, kind, t_new)
                mo, mn = statistics.median(old_s), statistics.median(new_s)
                totals[0] += mo
                totals[1] += mn
                flag = "WORSE" if vn > vo + 1e-6 else ("better" if vn < vo - 1e-6 else "")
                print(f"{name:22s} {mode:6s} {kind:7s} {vo:11.3f} {1e3 * mo:7.1f} {vn:11.3f} {1e3 * mn:7.1f}  {stats.evaluations:5d} {flag}"
                      + ("" if math.isfinite(vo) else " (old: no finite plan)"))
    print(f"total of medians: old {totals[0]:.3f} s, new {totals[1]:.3f} s [{load_average()}]")


if __name__ == "__main__":
    main()
