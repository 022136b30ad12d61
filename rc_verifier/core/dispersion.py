"""Choosing dispersions and transformations (§3.2 eq. 7–8, §4.2, §4.3).

Sample sets are cell-centred grids in the transformed coordinates: ⌊w/2α⌋ + 1 points per
axis give dispersion w/2N < α strictly (the paper's endpoint grid needs one more). The work
model counts segments: eq. (7) for the tree, eq. (8) capped by the tree's own count for the
grid (cells keyed by depth). Everything is done in logarithms so long horizons overflow
to +inf instead of to nonsense.
"""

from __future__ import annotations

import hashlib
import json
import math
import os
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from . import transform_search
from .cache import cache_dir
from .lipschitz import EntryBounds
from .problem import Problem, Transform
from .rc import RCCoefficients, rc_coefficients

#: the transformation search's bounds (kept here for the old spellings; the search is core/transform_search.py)
MAX_CONDITION = transform_search.MAX_CONDITION
#: the θ grid of the search's smooth objective
_THETAS_COARSE = transform_search.THETAS_COARSE

#: θ splits the RC budget between the state term (θ) and the input term (1 − θ).
_THETAS = 1.0 / (1.0 + np.exp(-np.linspace(-14.0, 14.0, 1201)))


@dataclass(frozen=True)
class SamplingPlan:
    """Dispersions, the sample counts they imply, and the predicted work."""

    mode: str
    alpha_x: float  # in the units of Theorem 3 (ᾱ_x = ‖T_x⁻¹‖ α_x in transformed coordinates)
    alpha_u: float
    cell_side: float  # grid cell side in transformed coordinates (0 for the tree)
    init_counts: tuple[int, ...]
    input_counts: tuple[int, ...]
    predicted_segments: float
    predicted_nodes: float
    predicted_cells: float
    notes: tuple[str, ...] = field(default=())

    @property
    def n_init(self) -> int:
        return int(np.prod(self.init_counts, dtype=object)) if self.init_counts else 1

    @property
    def n_inputs(self) -> int:
        return int(np.prod(self.input_counts, dtype=object)) if self.input_counts else 1


def _counts(widths: np.ndarray, alpha_bar: float) -> list[float]:
    """Points per axis for dispersion < alpha_bar (floats: may be astronomically large)."""
    out = []
    for w in widths:
        if w == 0:
            out.append(1.0)
        elif alpha_bar <= 0:
            out.append(math.inf)
        else:
            ratio = w / (2.0 * alpha_bar)
            out.append(math.floor(ratio) + 1.0 if math.isfinite(ratio) else math.inf)
    return out


def _log_sum_exp(values: np.ndarray, axis: int = 0) -> np.ndarray:
    peak = np.max(values, axis=axis)
    safe = np.where(np.isfinite(peak), peak, 0.0)
    with np.errstate(invalid="ignore", over="ignore"):
        out = safe + np.log(np.sum(np.exp(values - np.expand_dims(safe, axis)), axis=axis))
    return np.where(np.isfinite(peak), out, peak)


def log_work(
    problem: Problem, transform: Transform, log_ax_bar: np.ndarray, log_au_bar: np.ndarray, mode: str, smooth: bool = False
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """log of predicted segments, nodes and cells for arrays of transformed dispersions.

    ``smooth`` drops the floors (for the optimiser of the transformation).
    """
    tu = transform.tu if problem.m else np.zeros(0)
    return log_work_scaled(problem, list(transform.tx), list(tu), log_ax_bar, log_au_bar, mode, smooth)


def log_work_scaled(
    problem: Problem, tx: list, tu: list, log_ax_bar: np.ndarray, log_au_bar: np.ndarray, mode: str, smooth: bool = False,
    closed_form: bool = False,
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """:func:`log_work` for per-axis scales ``tx[i]``, ``tu[j]`` that are floats or arrays broadcasting against the dispersions.

    Why: the transformation search evaluates a whole batch of candidate T at once (``tx[i]`` of shape (B, 1)
    against dispersions (B, θ)); the one-transformation plan is the same code with float scales.
    ``closed_form`` sums the depths in closed form whatever the horizon (the search's objective).
    """
    w_init = [(float(w), s) for w, s in zip(problem.initial_box.widths, tx)]
    w_state = [(float(w), s) for w, s in zip(problem.state_box.widths, tx)]
    w_in = [(float(w), s) for w, s in zip(problem.input_box.widths, tu)] if problem.m else []
    with np.errstate(over="ignore", divide="ignore", invalid="ignore"):
        ax = np.exp(log_ax_bar)
        au = np.exp(log_au_bar)

        def axis_log_counts(widths: list, alpha: np.ndarray, cells: bool) -> np.ndarray:
            total = np.zeros_like(alpha)
            for raw, scale in widths:
                if raw == 0 and not cells:
                    continue
                w = raw / scale
                ratio = w / alpha if cells else w / (2.0 * alpha)
                count = ratio + (2.0 if cells else 1.0) if smooth else np.floor(ratio) + (2.0 if cells else 1.0)
                total = total + np.log(count)
            return total

        log_sx = axis_log_counts(w_init, ax, cells=False)
        log_su = axis_log_counts(w_in, au, cells=False)
        log_c = axis_log_counts(w_state, ax, cells=True)
        if closed_form or problem.horizon > EXACT_SUM_HORIZON:
            segments, nodes = _closed_form_work(log_sx, log_su, log_c if mode == "grid" else None, problem.horizon)
            return segments, nodes, log_c
        depth_shape = (-1,) + (1,) * log_sx.ndim
        k_seg = np.arange(problem.horizon, dtype=np.float64).reshape(depth_shape)
        k_node = np.arange(problem.horizon + 1, dtype=np.float64).reshape(depth_shape)
        per_depth_nodes = log_sx[None, ...] + k_node * log_su[None, ...]
        if mode == "grid":
            per_depth_nodes = np.minimum(per_depth_nodes, log_c[None, ...])
        nodes = _log_sum_exp(per_depth_nodes)
        expanded = per_depth_nodes[: len(k_seg)]
        segments = _log_sum_exp(expanded) + log_su
    return segments, nodes, log_c


#: horizons up to this sum the per-depth counts term by term (the plans of every shipped problem,
#: bit for bit); longer ones use the closed form, whose memory and time do not grow with K (a
#: horizon of 1e9 would otherwise allocate K × 1201 floats, 9.6 TB)
EXACT_SUM_HORIZON = 256


def _log_geometric(b: np.ndarray, count: np.ndarray) -> np.ndarray:
    """log Σ_{k=0}^{count−1} e^{b k} for b ≥ 0 (element-wise; −inf where count ≤ 0, inf where b is)."""
    b = np.asarray(b, dtype=np.float64)
    count = np.asarray(count, dtype=np.float64)
    with np.errstate(over="ignore", invalid="ignore", divide="ignore"):
        small = b < 1e-12
        bc = b * count
        direct = np.log(np.expm1(np.minimum(bc, 700.0)) / np.expm1(np.where(small, 1.0, b)))
        # e^{b N}(1 − e^{−bN}) / (e^{b}(1 − e^{−b})), for large b·N
        big = b * (count - 1) + np.log1p(-np.exp(-bc)) - np.log1p(-np.exp(-np.where(small, 1.0, b)))
        out = np.where(small, np.log(count), np.where(bc < 30.0, direct, big))
        out = np.where(count <= 0, -np.inf, out)
        return np.where(np.isinf(b) & (count > 1), np.inf, out)


def _closed_form_work(
    log_sx: np.ndarray, log_su: np.ndarray, log_c: np.ndarray | None, horizon: int
) -> tuple[np.ndarray, np.ndarray]:
    """log segments and log nodes of :func:`log_work` without a per-depth array.

    Depth k holds S_x·S_u^k nodes (tree), capped at the cell count C in the grid: the first
    k* + 1 depths (S_x S_u^k ≤ C) are a geometric sum, the rest C each.
    """
    a, b = log_sx, log_su
    with np.errstate(over="ignore", invalid="ignore", divide="ignore"):

        def total(depths: int) -> np.ndarray:
            if log_c is None:
                return a + _log_geometric(b, np.full_like(a, float(depths)))
            # depths 0..k* uncapped (a + k b ≤ c), the others capped at c
            room = np.where(b > 0, np.floor((log_c - a) / np.where(b > 0, b, 1.0)), np.where(a <= log_c, np.inf, -1.0))
            uncapped = np.clip(room + 1.0, 0.0, float(depths))
            uncapped = np.where(np.isnan(uncapped), 0.0, uncapped)
            head = np.where(uncapped > 0, np.minimum(a, log_c) + _log_geometric(b, uncapped), -np.inf)
            rest = float(depths) - uncapped
            tail = np.where(rest > 0, log_c + np.log(np.maximum(rest, 1.0)), -np.inf)
            return np.logaddexp(head, tail)

        nodes = total(horizon + 1)
        segments = total(horizon) + b
    return segments, nodes


def make_plan(problem: Problem, transform: Transform, alpha_x: float, alpha_u: float, mode: str) -> SamplingPlan:
    """Sample counts and achieved dispersions for requested ones (achieved ≤ requested)."""
    ax_bar = alpha_x * transform.tx_inv_norm
    au_bar = alpha_u * transform.tu_inv_norm
    w_init = problem.initial_box.widths / transform.tx
    w_in = problem.input_box.widths / transform.tu if problem.m else np.zeros(0)
    init_counts = _counts(w_init, ax_bar)
    input_counts = _counts(w_in, au_bar)
    notes: list[str] = []
    if mode == "grid":
        achieved_x = alpha_x
    else:
        spans = [w / (2 * c) for w, c in zip(w_init, init_counts) if w > 0 and math.isfinite(c)]
        achieved_x = (max(spans) / transform.tx_inv_norm) if spans else 0.0
        if not spans and np.all(w_init == 0):
            notes.append("X_init is a point: no state sampling, α_x = 0")
    spans_u = [w / (2 * c) for w, c in zip(w_in, input_counts) if w > 0 and math.isfinite(c)]
    achieved_u = (max(spans_u) / transform.tu_inv_norm) if spans_u else 0.0
    if problem.m and not spans_u:
        notes.append("U is a point: one input sample, α_u = 0")
    lax = np.array([math.log(ax_bar) if ax_bar > 0 else -math.inf])
    lau = np.array([math.log(au_bar) if au_bar > 0 else -math.inf])
    segs, nodes, cells = log_work(problem, transform, lax, lau, mode)
    to_float = lambda v: float(math.exp(v)) if v < 709 else math.inf  # noqa: E731
    return SamplingPlan(
        mode=mode,
        alpha_x=achieved_x,
        alpha_u=achieved_u,
        cell_side=ax_bar if mode == "grid" else 0.0,
        init_counts=tuple(int(c) if math.isfinite(c) else -1 for c in init_counts),
        input_counts=tuple(int(c) if math.isfinite(c) else -1 for c in input_counts),
        predicted_segments=to_float(float(segs[0])),
        predicted_nodes=to_float(float(nodes[0])),
        predicted_cells=to_float(float(cells[0])) if mode == "grid" else 0.0,
        notes=tuple(notes),
    )


def _split(
    problem: Problem, rc: RCCoefficients, target: float, mode: str, thetas: np.ndarray = _THETAS
) -> tuple[np.ndarray, np.ndarray]:
    """Candidate (log ᾱ_x / ‖T⁻¹‖-free) pairs on the line λ α_x + γ α_u = target."""
    degenerate_init = bool(np.all(problem.initial_box.widths == 0))
    no_inputs = problem.m == 0 or rc.gamma == 0 or bool(np.all(problem.input_box.widths == 0))
    log_t = math.log(target) if target > 0 else -math.inf
    if no_inputs and degenerate_init and mode == "tree":
        return np.array([-math.inf]), np.array([-math.inf])
    if no_inputs:
        return np.array([log_t - rc.log_lam]), np.array([-math.inf])
    if degenerate_init and mode == "tree":
        return np.array([-math.inf]), np.array([log_t - rc.log_gamma])
    return log_t + np.log(thetas) - rc.log_lam, log_t + np.log1p(-thetas) - rc.log_gamma


def best_log_work(
    problem: Problem, transform: Transform, rc: RCCoefficients, target: float, mode: str, smooth: bool = False
) -> tuple[float, float, float]:
    """(log segments, α_x, α_u) of the cheapest admissible split for one transformation."""
    lax, lau = _split(problem, rc, target, mode, _THETAS_COARSE if smooth else _THETAS)
    lax_bar = lax + math.log(transform.tx_inv_norm)
    lau_bar = lau + math.log(transform.tu_inv_norm)
    segs, _, _ = log_work(problem, transform, lax_bar, lau_bar, mode, smooth=smooth)
    i = int(np.argmin(segs))
    with np.errstate(under="ignore"):
        return float(segs[i]), float(np.exp(lax[i])), float(np.exp(lau[i]))


def choose_plan(problem: Problem, transform: Transform, rc: RCCoefficients, mode: str, reserve: float) -> SamplingPlan:
    """Dispersions on λα_x + γα_u = (1 − reserve)σ that minimise the predicted segments.

    Memoised on every input it reads (a warm run asks the same question 6 times, 2 ms each).
    """
    key = (
        mode, float(reserve), problem.horizon, problem.m, rc.sigma, rc.lam, rc.gamma, rc.log_lam, rc.log_gamma,
        transform.tx.tobytes(), transform.tu.tobytes(), float(transform.tc),
        problem.initial_box.widths.tobytes(), problem.state_box.widths.tobytes(), problem.input_box.widths.tobytes(),
    )
    plan = _PLAN_CACHE.get(key)
    if plan is None:
        target = rc.sigma * (1.0 - reserve)
        _, ax, au = best_log_work(problem, transform, rc, target, mode)
        plan = make_plan(problem, transform, ax, au, mode)
        if len(_PLAN_CACHE) >= 1024:
            _PLAN_CACHE.pop(next(iter(_PLAN_CACHE)))
        _PLAN_CACHE[key] = plan
    return plan


#: memo of choose_plan (SamplingPlan is frozen: sharing it is safe)
_PLAN_CACHE: dict[tuple, SamplingPlan] = {}


def search_transform(
    problem: Problem, bounds: EntryBounds, eps: float, l_b: float, mode: str, reserve: float, seed: int = 0, kind: str = "norm",
    deadline: float | None = None,
) -> Transform:
    """The diagonal transformation (Theorem 3) with the cheapest admissible dispersions.

    T_c is fixed to 1: a uniform scaling changes nothing (Corollary 1), and L_x̄ δt̄ does
    not depend on T_c, which only enters through max(T_c, ‖T_x‖). Past ``deadline``
    (time.perf_counter()) the best transformation so far is returned and not remembered
    (any diagonal T is sound; only the cost differs).
    """
    key = (
        kind, mode, float(eps), float(l_b), float(reserve), seed, problem.dt, problem.horizon,
        bounds.jx.tobytes(), bounds.jx_diag_hi.tobytes(), bounds.ju.tobytes(),
        problem.initial_box.widths.tobytes(), problem.state_box.widths.tobytes(), problem.input_box.widths.tobytes(),
    )
    cached = _TRANSFORM_CACHE.get(key)
    if cached is None:
        cached = _disk_get(key, problem.n, problem.m)
        if cached is None:
            cached, complete = _search_transform(problem, bounds, eps, l_b, mode, reserve, seed, kind, deadline)
            if not complete:
                return cached
            _disk_put(key, cached)
        if len(_TRANSFORM_CACHE) >= 256:
            _TRANSFORM_CACHE.pop(next(iter(_TRANSFORM_CACHE)))
        _TRANSFORM_CACHE[key] = cached
    return cached


#: memo of search_transform: the same inputs give the same transformation, found once
_TRANSFORM_CACHE: dict[tuple, Transform] = {}
#: set RC_VERIFIER_TRANSFORM_CACHE=0 to keep the search's results in memory only
DISK_CACHE_ENV = "RC_VERIFIER_TRANSFORM_CACHE"


def _disk_path(key: tuple) -> Path | None:
    """File of one search result in the cache directory (next to the compiled kernels).

    Why: the search was 80–90 % of a small problem's first run (0.1–0.45 s, Nelder–Mead; 5–40 ms batched) and gives
    the same transformation for the same inputs; a later process (a restarted node, the next CLI
    call) reads it instead. The key is every input of the search plus the source of the modules
    that compute it, so a code change never reuses an old answer. Any diagonal T is sound, so
    even a wrong file could only change the cost, never a verdict's soundness.
    """
    if os.environ.get(DISK_CACHE_ENV, "1") == "0":
        return None
    stamp = _code_stamp()
    if stamp is None:
        return None
    digest = hashlib.sha256(repr(key).encode() + stamp).hexdigest()[:32]  # stamp: a digest, hashed once
    return cache_dir() / "transforms" / f"{digest}.json"


def _code_stamp() -> bytes | None:
    """The source of the modules the search's result depends on (None where it cannot be read, e.g. a zip)."""
    if not _STAMP:
        here = Path(__file__).resolve().parent
        try:
            source = b"".join((here / name).read_bytes() for name in ("dispersion.py", "transform_search.py", "lipschitz.py", "rc.py", "problem.py"))
            # its digest, not the ≈100 kB source: every lookup (one per new gain) hashed the source again (≈2 ms)
            _STAMP.append(hashlib.sha256(source).digest())
        except OSError:
            _STAMP.append(None)
    return _STAMP[0]


_STAMP: list[bytes | None] = []


def _disk_get(key: tuple, n: int, m: int) -> Transform | None:
    path = _disk_path(key)
    if path is None:
        return None
    try:
        data = json.loads(path.read_text())
        t = Transform(np.array(data["tx"], dtype=np.float64).reshape(-1), np.array(data["tu"], dtype=np.float64).reshape(-1),
                      float(data["tc"]))
        values = np.concatenate([t.tx, t.tu, [t.tc]])
        if t.tx.size != n or t.tu.size != m or not np.all(np.isfinite(values)) or np.any(values <= 0):
            return None
        return t
    except (OSError, ValueError, KeyError, TypeError):
        return None


def _disk_put(key: tuple, t: Transform) -> None:
    path = _disk_path(key)
    if path is None:
        return
    try:
        path.parent.mkdir(parents=True, exist_ok=True)
        tmp = path.with_suffix(f".{os.getpid()}.tmp")
        tmp.write_text(json.dumps({"tx": t.tx.tolist(), "tu": t.tu.tolist(), "tc": t.tc}))
        os.replace(tmp, path)
    except OSError:
        pass  # a read-only or full cache only costs the next process the search again


def _search_transform(
    problem: Problem, bounds: EntryBounds, eps: float, l_b: float, mode: str, reserve: float, seed: int, kind: str,
    deadline: float | None = None,
) -> tuple[Transform, bool]:
    """The batched pattern search of :mod:`transform_search` (``seed``: part of the cache key only; it is deterministic)."""
    return transform_search.search(problem, bounds, eps, l_b, mode, reserve, kind, deadline)


def min_eps_for_budget(
    problem: Problem,
    transform: Transform,
    l_x: float,
    l_u: float,
    l_b: float,
    budget: float,
    mode: str,
    reserve: float,
    kind: str = "norm",
) -> float:
    """The smallest ε whose cheapest admissible dispersions fit ``budget`` segments (§4.2)."""
    if budget < 1:
        return math.inf

    def fits(eps: float) -> bool:
        rc = rc_coefficients(l_x, l_u, problem.dt, problem.horizon, transform, eps, l_b, problem.m > 0, kind)
        value, _, _ = best_log_work(problem, transform, rc, rc.sigma * (1.0 - reserve), mode)
        return value <= math.log(budget)

    lo, hi = -30.0, 30.0
    if not fits(math.exp(hi)):
        return math.inf
    if fits(math.exp(lo)):
        return math.exp(lo)
    for _ in range(80):
        mid = 0.5 * (lo + hi)
        if fits(math.exp(mid)):
            hi = mid
        else:
            lo = mid
    return round_up(math.exp(hi))


def round_up(value: float, digits: int = 3) -> float:
    """Round up to ``digits`` significant digits: a reported ε must never be too small."""
    if not math.isfinite(value) or value <= 0:
        return value
    exponent = math.floor(math.log10(value)) - digits + 1
    scale = 10.0**exponent
    rounded = math.ceil(value / scale) * scale
    return rounded if rounded >= value else rounded + scale
