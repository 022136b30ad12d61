"""The transformation search as it was before the batched one (one Nelder–Mead run from the best of three starts).

Kept verbatim (apart from its names) so that `bench/transform_search.py` can time old and new side by side in one
process and compare the predicted work of the transformations they choose; not used by the engine.
"""

from __future__ import annotations

import math
import time

import numpy as np
from scipy.optimize import minimize

from rc_verifier.core.dispersion import _split, best_log_work, log_work
from rc_verifier.core.lipschitz import EntryBounds, transformed_lognorm, transformed_norms
from rc_verifier.core.problem import Problem, Transform
from rc_verifier.core.rc import RCCoefficients, rc_coefficients

MAX_CONDITION = 1.0e4
FULL_SEARCH_DIMS = 16
SEARCH_EVALS_PER_DIM = 50
SIMPLEX_STEP = 1.0
TRANSFORM_SEARCH_WORK = 4.0e7
#: the old search's smooth θ grid (121 points; the batched search scans 31)
_THETAS_COARSE = 1.0 / (1.0 + np.exp(-np.linspace(-14.0, 14.0, 121)))


def _best(problem: Problem, t: Transform, rc: RCCoefficients, target: float, mode: str, smooth: bool) -> float:
    """dispersion.best_log_work as it was (its smooth grid of 121 θ)."""
    if not smooth:
        return best_log_work(problem, t, rc, target, mode)[0]
    lax, lau = _split(problem, rc, target, mode, _THETAS_COARSE)
    segs, _, _ = log_work(problem, t, lax + math.log(t.tx_inv_norm), lau + math.log(t.tu_inv_norm), mode, smooth=True)
    return float(np.min(segs))


class OutOfTime(Exception):
    """The transformation search's deadline passed."""


def search_transform_nelder_mead(
    problem: Problem, bounds: EntryBounds, eps: float, l_b: float, mode: str, reserve: float, seed: int, kind: str,
    deadline: float | None = None,
) -> tuple[Transform, bool]:
    n, m = problem.n, problem.m
    target = eps / l_b * (1.0 - reserve)
    half_range = 0.5 * math.log(MAX_CONDITION)

    def transform_of(z: np.ndarray) -> Transform:
        # every diagonal entry within [1/√C, √C]: cond(T) ≤ C keeps the transformed numerics sane
        z = half_range * np.tanh(z / half_range)
        return Transform(np.exp(z[:n]), np.exp(z[n:]), 1.0)

    def objective(z: np.ndarray, smooth: bool = True) -> float:
        if deadline is not None and smooth and time.perf_counter() >= deadline:
            raise OutOfTime
        t = transform_of(z)
        if kind == "lognorm":
            lx, lu, _ = transformed_lognorm(bounds.jx, bounds.jx_diag_hi, bounds.ju, t)
        else:
            lx, lu, _ = transformed_norms(bounds.jx, bounds.ju, t)
        rc = rc_coefficients(lx, lu, problem.dt, problem.horizon, t, eps, l_b, problem.m > 0, kind)
        value = _best(problem, t, rc, target, mode, smooth)
        return value if math.isfinite(value) else 1e6 + float(rc.log_lam)

    starts = [np.zeros(n + m)]
    starts.append(np.concatenate([np.zeros(n), np.full(m, 2.0)]))
    # heuristic start: scale each state by the spread of its row, a Jacobi-like balancing
    row = bounds.jx.sum(axis=1) + 1e-9
    starts.append(np.concatenate([-0.5 * np.log(row / row.max()), np.zeros(m)]))
    best_z, best_val = starts[0], objective(starts[0], smooth=False)
    dims = n + m
    # the deterministic starts, then one Nelder–Mead run from the best of them, its evaluations
    # bounded: per entry for a small problem, by a work model for a large one (each evaluation
    # costs ≈ dims² + |θ|·dims operations)
    for z0 in starts[1:3]:
        val = objective(z0, smooth=False)
        if val < best_val - 1e-9:
            best_z, best_val = z0, val
    if dims <= FULL_SEARCH_DIMS:
        evals = SEARCH_EVALS_PER_DIM * dims
    else:
        evals = int(TRANSFORM_SEARCH_WORK / (dims * dims + _THETAS_COARSE.size * dims))
    runs = [(best_z, evals, evals)] if evals > 2 * (dims + 1) else []
    complete = True
    for z0, maxiter, maxfev in runs:
        simplex = np.vstack([z0, z0 + SIMPLEX_STEP * np.eye(dims)])
        options = {"maxiter": maxiter, "maxfev": maxfev, "xatol": 1e-2, "fatol": 1e-3, "initial_simplex": simplex}
        try:
            res = minimize(objective, z0, method="Nelder-Mead", options=options)
        except OutOfTime:
            complete = False
            break
        val = objective(res.x, smooth=False)
        if val < best_val - 1e-9:
            best_z, best_val = res.x, val
    t = transform_of(best_z)
    # normalise: round to 4 significant digits so reports are readable (any T is sound)
    tx = np.array([float(f"{v:.4g}") for v in t.tx / t.tx.max()])
    tu = np.array([float(f"{v:.4g}") for v in t.tu / t.tx.max()]) if m else t.tu
    return Transform(tx, tu, 1.0), complete


