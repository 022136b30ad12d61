"""The search of the diagonal transformation of Theorem 3 (§4.3), a whole pattern of candidates at a time.

Why batched: the objective (the log of the segments predicted for the cheapest admissible split of the RC
budget) is about thirty small numpy calls, 0.4–0.9 ms of interpreter overhead per candidate. Nelder–Mead asked
for 150–800 candidates one after the other, 0.1–0.45 s of a cold first run and most of a node's gain update.
Here a compass search (Torczon's pattern search) evaluates every move of one iteration, ±s along each log T
entry and, for small problems, along each pair of entries, as one array expression over the batch, and halves s
when no move improves. It is deterministic (same inputs, same T), and its evaluations are bounded.

Soundness does not depend on any of this: every diagonal T gives valid RC constants (Theorem 3); the search
only chooses which one predicts the least work. The chosen T is compared with the identity by the caller.
"""

from __future__ import annotations

import math
import time
from dataclasses import dataclass
from itertools import combinations

import numpy as np

from .lipschitz import EntryBounds
from .problem import Problem, Transform

#: largest condition number of a searched T_x (and T_u): rounding errors of the integration grow with it in the
#: transformed coordinates, and are then multiplied by λ.
MAX_CONDITION = 1.0e4
#: first step of the compass search in log T (a factor e per entry), as the first simplex of the earlier
#: Nelder–Mead run: these objectives are floor-shaped, small first steps only crawl
FIRST_STEP = 1.0
#: the search stops when the step falls below this (a factor 1 % per entry: below the 4 significant digits kept
#: is pointless, and the predicted work is flat at that scale)
LAST_STEP = 1.0e-2
#: the least improvement of the smooth objective (log segments) a move must bring: 0.1 % of the predicted work
#: (smaller ones crawl over flat regions, one batch each)
MIN_GAIN = 1.0e-3
#: step lengths polled in one batch (s, s/2, …)
SCALES_PER_BATCH = 4
#: up to this many diagonal entries (n + m) the pattern also moves pairs of entries together (the objective is a
#: max over rows: improving one row often needs two entries to move at once)
PAIR_MOVES_DIMS = 8
#: candidate evaluations one search may spend, per diagonal entry, up to PAIR_MOVES_DIMS entries
EVALS_PER_DIM = 400
#: elementary operations a search may spend beyond (each candidate costs ≈ dims² + |θ|·dims)
SEARCH_WORK = 4.0e7
#: beyond this horizon the smooth objective sums the depths in closed form (its transcendental functions cost more
#: than a short sum of depths, less than a long one)
CLOSED_FORM_HORIZON = 32
#: the largest batch evaluated at once, in candidate × θ × depth elements (memory: 8 bytes each, a few copies)
BATCH_ELEMENTS = 1 << 20

#: θ splits the RC budget between the state term (θ) and the input term (1 − θ): the search's coarse grid (every
#: 40th point of the plan's 1,201; 121 points found the same T on every shipped problem at twice the cost)
THETAS_COARSE = 1.0 / (1.0 + np.exp(-np.linspace(-14.0, 14.0, 31)))


class OutOfTime(Exception):
    """The transformation search's deadline passed."""


@dataclass
class SearchStats:
    """What one search spent (reported by the tests and the bench)."""

    evaluations: int = 0
    batches: int = 0
    iterations: int = 0


def search(
    problem: Problem,
    bounds: EntryBounds,
    eps: float,
    l_b: float,
    mode: str,
    reserve: float,
    kind: str,
    deadline: float | None = None,
    stats: SearchStats | None = None,
) -> tuple[Transform, bool]:
    """The diagonal T (T_c = 1) predicting the fewest segments; ``False`` with the best so far past ``deadline``."""
    objective = Objective(problem, bounds, eps, l_b, mode, reserve, kind)
    stats = stats if stats is not None else SearchStats()
    n, m = problem.n, problem.m
    dims = n + m
    row = bounds.jx.sum(axis=1) + 1e-9
    starts = np.array(
        [
            np.zeros(dims),
            np.concatenate([np.zeros(n), np.full(m, 2.0)]),
            # scale each state by the spread of its row, a Jacobi-like balancing
            np.concatenate([-0.5 * np.log(row / row.max()), np.zeros(m)]),
        ]
    )
    exact = objective.values(starts, smooth=False, stats=stats)
    pick = int(np.argmin(exact))  # first minimum: ties keep the earlier start
    best_z, best_exact = starts[pick], float(exact[pick])
    complete = True
    try:
        z = _compass(objective, best_z, dims, deadline, stats)
        final = float(objective.values(z[None, :], smooth=False, stats=stats)[0])
        if final < best_exact - 1e-9:
            best_z = z
    except OutOfTime:
        complete = False
    return _normalised(objective.transform_of(best_z), m), complete


def _normalised(t: Transform, m: int) -> Transform:
    """T_x scaled to max 1 and rounded to 4 significant digits, so reports are readable (any T is sound)."""
    tx = np.array([float(f"{v:.4g}") for v in t.tx / t.tx.max()])
    tu = np.array([float(f"{v:.4g}") for v in t.tu / t.tx.max()]) if m else t.tu
    return Transform(tx, tu, 1.0)


def evaluation_cap(dims: int) -> int:
    """Candidate evaluations one search may spend for ``dims`` = n + m diagonal entries."""
    if dims <= PAIR_MOVES_DIMS:
        return EVALS_PER_DIM * dims
    return max(4 * dims, int(SEARCH_WORK / (dims * dims + THETAS_COARSE.size * dims)))


def _directions(dims: int) -> np.ndarray:
    """The pattern: ±e_i, and ±e_i ± e_j for small problems."""
    eye = np.eye(dims)
    moves = [eye, -eye]
    if 2 <= dims <= PAIR_MOVES_DIMS:
        pairs = list(combinations(range(dims), 2))
        for si, sj in ((1.0, 1.0), (1.0, -1.0), (-1.0, 1.0), (-1.0, -1.0)):
            block = np.zeros((len(pairs), dims))
            for k, (i, j) in enumerate(pairs):
                block[k, i], block[k, j] = si, sj
            moves.append(block)
    return np.vstack(moves)


def _compass(objective: Objective, z0: np.ndarray, dims: int, deadline: float | None, stats: SearchStats) -> np.ndarray:
    """Pattern search on the smooth objective from ``z0``, several step lengths per batch.

    Each batch polls the pattern at SCALES_PER_BATCH step lengths s, s/2, s/4, … (one array expression costs
    about as much as one step length would: the interpreter's overhead dominates at these sizes), plus the
    Hooke–Jeeves move (the last success again). The best improving candidate is taken and the step set to twice
    its length (at most FIRST_STEP); with no improvement the step drops below the smallest one polled.

    It does not stop where the floored (exact) objective reaches its least value: among the T that tie there, the one
    deeper in the smooth objective leaves the most room in the RC budget, which a user-given α then needs (paper-3 tree
    at α_u = 4.5e-4: 9,330 segments; the first T at the floor gave 271,452).
    """
    if dims == 0:
        return z0
    pattern = _directions(dims)
    scales = SCALES_PER_BATCH if dims <= 3 else 1
    factors = 0.5 ** np.arange(scales)
    poll = (factors[:, None, None] * pattern[None, :, :]).reshape(-1, dims)
    lengths = np.repeat(factors, len(pattern))
    cap = evaluation_cap(dims)
    z = z0.copy()
    f = float(objective.values(z[None, :], smooth=True, stats=stats)[0])
    step = FIRST_STEP
    last_move: np.ndarray | None = None
    while step >= LAST_STEP and stats.evaluations + len(poll) <= cap:
        if deadline is not None and time.perf_counter() >= deadline:
            raise OutOfTime
        candidates = z + step * poll
        if last_move is not None:
            candidates = np.vstack([candidates, z + last_move])
        values = objective.values(candidates, smooth=True, stats=stats)
        stats.iterations += 1
        k = int(np.argmin(values))
        if values[k] < f - MIN_GAIN:
            last_move = candidates[k] - z
            z, f = candidates[k], float(values[k])
            if k < len(poll):
                step = min(FIRST_STEP, 2.0 * step * lengths[k])
        else:
            last_move = None
            step *= 0.5**scales
    return z


class Objective:
    """log predicted segments of the cheapest admissible split, for a batch of log-T vectors z (B, n + m).

    The same formulas as ``lipschitz.transformed_norms`` / ``transformed_lognorm``, ``rc.rc_coefficients`` and
    ``dispersion.best_log_work``, with the candidate as a leading axis.
    """

    def __init__(self, problem: Problem, bounds: EntryBounds, eps: float, l_b: float, mode: str, reserve: float, kind: str):
        self.problem, self.mode, self.kind = problem, mode, kind
        self.n, self.m = problem.n, problem.m
        self.jx = np.asarray(bounds.jx, dtype=np.float64)
        self.off = self.jx.copy()
        np.fill_diagonal(self.off, 0.0)
        self.jx_diag_hi = np.asarray(bounds.jx_diag_hi, dtype=np.float64)
        self.ju = np.asarray(bounds.ju, dtype=np.float64).reshape(self.n, self.m)
        self.target = eps / l_b * (1.0 - reserve)
        self.half_range = 0.5 * math.log(MAX_CONDITION)

    def transform_of(self, z: np.ndarray) -> Transform:
        """Every diagonal entry within [1/√C, √C]: cond(T) ≤ C keeps the transformed numerics sane."""
        zc = self.half_range * np.tanh(z / self.half_range)
        return Transform(np.exp(zc[: self.n]), np.exp(zc[self.n :]), 1.0)

    def values(self, z: np.ndarray, smooth: bool, stats: SearchStats | None = None) -> np.ndarray:
        """The objective of each row of ``z``, in chunks that keep memory bounded."""
        from .dispersion import _THETAS

        thetas = THETAS_COARSE if smooth else _THETAS
        closed = smooth and self.problem.horizon > CLOSED_FORM_HORIZON
        depth = 1 if closed else self.problem.horizon + 1
        chunk = max(1, BATCH_ELEMENTS // (thetas.size * depth))
        out = np.empty(len(z))
        for start in range(0, len(z), chunk):
            out[start : start + chunk] = self._values(z[start : start + chunk], thetas, smooth, closed)
            if stats is not None:
                stats.batches += 1
        if stats is not None:
            stats.evaluations += len(z)
        return out

    def _values(self, z: np.ndarray, thetas: np.ndarray, smooth: bool, closed: bool) -> np.ndarray:
        from .dispersion import log_work_scaled

        p, n, m = self.problem, self.n, self.m
        zc = self.half_range * np.tanh(z / self.half_range)
        a = np.exp(zc[:, :n])  # (B, n)
        b = np.exp(zc[:, n:])  # (B, m)
        ratio = a[:, None, :] / a[:, :, None]  # a_j / a_i
        with np.errstate(over="ignore", divide="ignore", invalid="ignore"):
            if self.kind == "lognorm":
                growth = np.max(self.jx_diag_hi[None, :] + (self.off[None, :, :] * ratio).sum(axis=2), axis=1)
            else:
                growth = np.max((self.jx[None, :, :] * ratio).sum(axis=2), axis=1)
            lu = np.max((self.ju[None, :, :] * (b[:, None, :] / a[:, :, None])).sum(axis=2), axis=1) if m else np.zeros(len(z))
            log_tx_inv = np.log(1.0 / np.min(a, axis=1))
            log_tu_inv = np.log(1.0 / np.min(b, axis=1)) if m else np.zeros(len(z))
            log_scale = np.log(np.maximum(1.0, np.max(a, axis=1)))
            log_lam, log_gamma = self._rc_logs(growth, lu, log_scale, log_tx_inv, log_tu_inv)
            lax, lau = self._split(log_lam, log_gamma, thetas)
            lax_bar = lax + log_tx_inv[:, None]
            lau_bar = lau + log_tu_inv[:, None]
            tx = [a[:, i : i + 1] for i in range(n)]
            tu = [b[:, j : j + 1] for j in range(m)]
            segs, _, _ = log_work_scaled(p, tx, tu, lax_bar, lau_bar, self.mode, smooth=smooth, closed_form=closed)
            has_nan = np.isnan(segs).any(axis=1)
            value = np.where(has_nan, np.nan, np.min(np.where(np.isnan(segs), np.inf, segs), axis=1))
        return np.where(np.isfinite(value), value, 1e6 + log_lam)

    def _rc_logs(
        self, growth: np.ndarray, lu: np.ndarray, log_scale: np.ndarray, log_tx_inv: np.ndarray, log_tu_inv: np.ndarray
    ) -> tuple[np.ndarray, np.ndarray]:
        """log λ and log γ of ``rc.rc_coefficients`` (T_c = 1), element-wise."""
        p = self.problem
        dt, horizon = p.dt, p.horizon
        c = growth * dt
        inputs = (p.m > 0) & (lu > 0)
        safe_lu = np.where(lu > 0, lu, 1.0)
        if self.kind == "lognorm":
            tiny = np.abs(c) < 1e-12
            big = c > 30.0
            safe_mu = np.where(tiny | (growth == 0), 1.0, growth)
            log_phi = np.where(
                tiny,
                math.log(dt),
                np.where(big, c + np.log1p(-np.exp(-np.where(big, c, 1.0))) - np.log(np.abs(safe_mu)), np.log(np.expm1(c) / safe_mu)),
            )
            grows = c >= 0
            big_lam = np.where(grows, _log_sum_powers(c, horizon + 1), np.log1p(np.exp(_log_sum_powers(c, horizon))))
            if horizon >= 2:
                gamma_sum = np.where(grows, _log_sum_powers(c, horizon), np.log1p(np.exp(_log_sum_powers(c, horizon - 1))))
            else:
                gamma_sum = np.where(grows, _log_sum_powers(c, horizon), 0.0)
            log_lam = log_scale + log_tx_inv + big_lam
            log_gamma = np.where(inputs, log_scale + log_tu_inv + np.log(safe_lu) + log_phi + gamma_sum, -np.inf)
        else:
            log_lam = log_scale + log_tx_inv + _log_geometric_sum(c, horizon + 1)
            log_gamma = np.where(
                inputs, log_scale + log_tu_inv + np.log(safe_lu * dt) + c + _log_geometric_sum(c, horizon), -np.inf
            )
        return log_lam, log_gamma

    def _split(self, log_lam: np.ndarray, log_gamma: np.ndarray, thetas: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """``dispersion._split`` for a batch: (B, θ) candidate log dispersions on λα_x + γα_u = target."""
        p = self.problem
        rows, cols = len(log_lam), thetas.size
        degenerate_init = bool(np.all(p.initial_box.widths == 0))
        log_t = math.log(self.target) if self.target > 0 else -math.inf
        # γ underflowing to 0 counts as no inputs, as in the one-transformation code (rc.gamma == 0)
        no_inputs = (p.m == 0) | (np.exp(log_gamma) == 0.0) | bool(np.all(p.input_box.widths == 0))
        no_inputs = np.broadcast_to(no_inputs, (rows,))
        lax = log_t + np.log(thetas)[None, :] - log_lam[:, None]
        lau = log_t + np.log1p(-thetas)[None, :] - log_gamma[:, None]
        only_x = np.broadcast_to((log_t - log_lam)[:, None], (rows, cols))
        lax = np.where(no_inputs[:, None], only_x, lax)
        lau = np.where(no_inputs[:, None], -np.inf, lau)
        if degenerate_init and self.mode == "tree":
            lax = np.full((rows, cols), -np.inf)
            only_u = np.broadcast_to((log_t - log_gamma)[:, None], (rows, cols))
            lau = np.where(no_inputs[:, None], -np.inf, only_u)
        return lax, lau


def _log_geometric_sum(c: np.ndarray, count: int) -> np.ndarray:
    """``rc.log_geometric_sum`` element-wise (c ≥ 0 in its use): dispersion's vectorised form of it."""
    from .dispersion import _log_geometric

    return _log_geometric(c, np.full_like(c, float(count)))


def _log_sum_powers(c: np.ndarray, count: int) -> np.ndarray:
    """``rc._log_sum_powers`` element-wise: log Σ_{i<count} e^{c i} for any sign of c."""
    if count <= 0:
        return np.full_like(c, -np.inf)
    with np.errstate(over="ignore", invalid="ignore", divide="ignore"):
        neg = np.where(c < 0, c, -1.0)
        shrinking = np.log(-np.expm1(neg * count)) - np.log(-np.expm1(neg))
        return np.where(c >= 0, _log_geometric_sum(np.where(c >= 0, c, 0.0), count), shrinking)
