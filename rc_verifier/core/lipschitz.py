"""Sound Lipschitz constants of the dynamics over a box (§4.1, eq. 13–14).

The paper tabulates the row sum of per-entry sups: L_x̄ = T_c max_i Σ_j sup|(T_x⁻¹ ∂f/∂x T_x)_ij|.
We enclose every Jacobian entry by interval arithmetic over X×U and bisect the box where the
enclosure is loose (compared with sampled values, which bound the true sup from below).
For a diagonal T the transformed constants follow from the entry-sup matrices alone, so the
transformation search costs no further interval work.

The bound is a replaceable piece: anything implementing :class:`GrowthBound` can stand in
(a logarithmic norm, local constants) without touching the search.
"""

from __future__ import annotations

from collections.abc import Mapping
from dataclasses import dataclass
from typing import Any, Protocol

import numpy as np
import sympy

from .dynamics import BlackBoxDynamics, SymbolicDynamics
from .errors import ProblemError
from .interval import IntervalFunction, UnsupportedExpression
from .problem import Box, Problem, Transform


@dataclass(frozen=True)
class EntryBounds:
    """Per-entry sups of |∂f/∂x|, |∂f/∂u| and |f| over a box, with how they were obtained."""

    jx: np.ndarray  # (n, n) sound upper bounds of sup |∂f_i/∂x_j|
    jx_diag_hi: np.ndarray  # (n,) sound upper bounds of sup ∂f_i/∂x_i (signed: for the logarithmic norm)
    ju: np.ndarray  # (n, m)
    rate: np.ndarray  # (n,) sound upper bounds of sup |f_i|
    jx_sampled: np.ndarray  # sampled lower bounds of the same sups
    ju_sampled: np.ndarray
    boxes: int  # sub-boxes the bound was taken over
    source: str
    box: Box  # the state box (the input box is the problem's U)


@dataclass(frozen=True)
class LipschitzConstants:
    """Constants of eq. (14) for one transformation, and what they rest on."""

    l_x: float  # L_x̄ = T_c sup‖T_x⁻¹ ∂f/∂x T_x‖∞
    l_u: float  # L_ū = T_c sup‖T_x⁻¹ ∂f/∂u T_u‖∞
    growth: float  # sup‖T_x⁻¹ ∂f/∂x T_x‖∞ (no T_c): error growth rate in transformed coordinates, per second
    rate: np.ndarray  # sup |f_i| per state (original coordinates)
    source: str
    sound: bool  # False when the constants are user-given
    kind: str = "norm"  # "norm": l_x is L_x̄ (Theorems 2–3); "lognorm": l_x is μ̄, the logarithmic norm


class GrowthBound(Protocol):
    """A replaceable bound on how fast trajectory differences grow."""

    name: str

    def constants(self, problem: Problem, transform: Transform, box: Box) -> LipschitzConstants:
        """Constants valid over ``box`` × the problem's input box."""
        ...


def transformed_lognorm(jx: np.ndarray, jx_diag_hi: np.ndarray, ju: np.ndarray, transform: Transform) -> tuple[float, float, float]:
    """(μ̄, L_ū, μ̄/T_c): μ∞(A) = max_i (a_ii + Σ_{j≠i} |a_ij|), bounded entrywise over the box.

    A diagonal T leaves the diagonal of T_x⁻¹ J T_x unchanged and scales the rest by a_j / a_i.
    """
    a = transform.tx
    n = jx.shape[0]
    if n == 0:
        return 0.0, 0.0, 0.0
    off = jx * (a[None, :] / a[:, None])
    np.fill_diagonal(off, 0.0)
    growth = float(np.max(jx_diag_hi + off.sum(axis=1)))
    _, lu, _ = transformed_norms(jx, ju, transform)
    return transform.tc * growth, lu, growth


def transformed_norms(jx: np.ndarray, ju: np.ndarray, transform: Transform) -> tuple[float, float, float]:
    """(L_x̄, L_ū, growth) from entry-sup matrices for a diagonal transformation."""
    a, b = transform.tx, transform.tu
    n = jx.shape[0]
    if n == 0:
        return 0.0, 0.0, 0.0
    mx = jx * (a[None, :] / a[:, None])
    growth = float(np.max(mx.sum(axis=1)))
    if ju.shape[1]:
        mu = ju * (b[None, :] / a[:, None])
        lu = float(np.max(mu.sum(axis=1)))
    else:
        lu = 0.0
    return transform.tc * growth, transform.tc * lu, growth


#: functions with jumps: sympy differentiates them into DiracDelta (sign, Heaviside) or leaves the derivative unevaluated
_JUMPS = (sympy.sign, sympy.Heaviside, sympy.floor, sympy.ceiling)


def check_lipschitz(problem: Problem, dyn: SymbolicDynamics) -> None:
    """Refuse, in one line per cause, dynamics that have no Lipschitz constant over X × U.

    abs, min and max are Lipschitz (their derivatives sign/Heaviside are bounded: interval slopes); sign,
    Heaviside, floor and ceiling jump, so their derivative holds DiracDelta (or stays an unevaluated
    Derivative) and no constant L with |f(x) − f(y)| ≤ L|x − y| exists across the jump.
    """
    n, m = len(dyn.states), len(dyn.inputs)
    jx, ju = dyn.jacobian_x, dyn.jacobian_u
    for i, state in enumerate(dyn.states):
        row = [jx[i, j] for j in range(n)] + [ju[i, j] for j in range(m)]
        if any(e.has(sympy.DiracDelta) or e.has(sympy.Derivative) for e in row):
            culprit = next((a for a in sympy.preorder_traversal(dyn.rhs[i]) if isinstance(a, _JUMPS)), None)
            if culprit is None:
                raise ProblemError(
                    f"dynamics {state}: {sympy.sstr(dyn.rhs[i])} has no symbolic derivative: no Lipschitz constant can be derived"
                )
            raise ProblemError(
                f"dynamics {state}: {sympy.sstr(culprit)} is discontinuous: no Lipschitz constant, the uniform search cannot "
                "verify it (the adaptive search certifies only cells whose trajectories stay off the jump: --method adaptive)"
            )


class IntervalLipschitzBound:
    """Entry-sup bound by interval arithmetic with adaptive bisection (sound)."""

    name = "interval"

    def __init__(self, rtol: float = 0.1, max_boxes: int = 4096, max_rounds: int = 24, seed: int = 0) -> None:
        self.rtol = rtol
        self.max_boxes = max_boxes
        self.max_rounds = max_rounds
        self.seed = seed
        self._cache: dict[tuple, EntryBounds] = {}

    def entry_bounds(self, problem: Problem, box: Box) -> EntryBounds:
        """Entry sups over ``box`` × U, cached per (dynamics, params, boxes)."""
        dyn = problem.dynamics
        if not isinstance(dyn, SymbolicDynamics):
            raise ProblemError(f"problem {problem.name!r}: interval bounds need symbolic dynamics")
        key = (
            id(dyn),
            tuple(sorted(problem.params.items())),
            box.lower.tobytes(),
            box.upper.tobytes(),
            problem.input_box.lower.tobytes(),
            problem.input_box.upper.tobytes(),
        )
        cached = self._cache.get(key)
        if cached is None:
            cached = self._compute(problem, dyn, box)
            if len(self._cache) > 64:
                self._cache.clear()
            self._cache[key] = cached
        return cached

    def constants(self, problem: Problem, transform: Transform, box: Box) -> LipschitzConstants:
        eb = self.entry_bounds(problem, box)
        lx, lu, growth = transformed_norms(eb.jx, eb.ju, transform)
        return LipschitzConstants(lx, lu, growth, eb.rate, eb.source, True)

    # ------------------------------------------------------------------ the bisection

    def _compute(self, problem: Problem, dyn: SymbolicDynamics, box: Box) -> EntryBounds:
        n, m = problem.n, problem.m
        entries = list(dyn.jacobian_x) + list(dyn.jacobian_u)
        exprs = entries + list(dyn.rhs)
        variables = dyn.states + dyn.inputs
        check_lipschitz(problem, dyn)
        try:
            fn = IntervalFunction(exprs, variables + dyn.params)
        except UnsupportedExpression as exc:
            raise ProblemError(f"problem {problem.name!r}: the Jacobian of the dynamics cannot be enclosed: {exc}") from None
        pvals = np.array([problem.params[str(p)] for p in dyn.params], dtype=np.float64)
        lo0 = np.concatenate([box.lower, problem.input_box.lower])
        hi0 = np.concatenate([box.upper, problem.input_box.upper])
        scale = np.where(hi0 > lo0, hi0 - lo0, 1.0)
        sampled = self._sampled(exprs[: len(entries)], variables, dyn.params, pvals, lo0, hi0)
        n_entries = len(entries)

        los, his = lo0[:, None].copy(), hi0[:, None].copy()
        rounds = 0
        while True:
            elo, ehi = self._enclose(fn, los, his, pvals)
            mags = np.maximum(np.abs(elo), np.abs(ehi))  # (entries + n, B)
            upper = mags.max(axis=1)
            if not np.all(np.isfinite(upper)):
                bad = [str(e) for e, u in zip(exprs, upper) if not np.isfinite(u)]
                raise ProblemError(f"problem {problem.name!r}: Jacobian or rate unbounded over the box: {bad[:3]}")
            ent_up = upper[:n_entries]
            tol = self.rtol * sampled + 1e-12 * max(1.0, float(ent_up.max(initial=0.0)))
            loose = ent_up > sampled + tol
            rounds += 1
            if not np.any(loose) or rounds >= self.max_rounds or los.shape[1] >= self.max_boxes:
                break
            # split every box that may hold a loose entry's sup
            thresh = (sampled + tol)[loose]
            split = np.any(mags[:n_entries][loose] > thresh[:, None], axis=0)
            budget = self.max_boxes - los.shape[1]
            idx = np.flatnonzero(split)[:budget]
            if idx.size == 0:
                break
            widths = (his[:, idx] - los[:, idx]) / scale[:, None]
            dim = np.argmax(widths, axis=0)
            if np.all(widths[dim, np.arange(idx.size)] == 0):
                break
            mid = 0.5 * (los[dim, idx] + his[dim, idx])
            new_lo, new_hi = los[:, idx].copy(), his[:, idx].copy()
            new_lo[dim, np.arange(idx.size)] = mid
            his[dim, idx] = mid
            los = np.concatenate([los, new_lo], axis=1)
            his = np.concatenate([his, new_hi], axis=1)

        jx = ent_up[: n * n].reshape(n, n)
        diag = np.arange(n) * (n + 1)
        jx_diag_hi = ehi[diag].max(axis=1) if n else np.zeros(0)
        ju = ent_up[n * n : n_entries].reshape(n, m)
        rate = upper[n_entries:]
        source = (
            f"sound: interval arithmetic on the symbolic Jacobian over X×U, {los.shape[1]} sub-box(es) "
            f"after {rounds} round(s) of bisection (stopping within {self.rtol:.0%} of sampled sups)"
        )
        return EntryBounds(
            jx=jx,
            jx_diag_hi=jx_diag_hi,
            ju=ju,
            rate=rate,
            jx_sampled=sampled[: n * n].reshape(n, n),
            ju_sampled=sampled[n * n : n_entries].reshape(n, m),
            boxes=int(los.shape[1]),
            source=source,
            box=box,
        )

    @staticmethod
    def _enclose(fn: IntervalFunction, los: np.ndarray, his: np.ndarray, pvals: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        b = los.shape[1]
        plo = np.repeat(pvals[:, None], b, axis=1)
        return fn(np.concatenate([los, plo]), np.concatenate([his, plo]))

    def _sampled(
        self,
        entries: list[sympy.Expr],
        variables: tuple[sympy.Symbol, ...],
        params: tuple[sympy.Symbol, ...],
        pvals: np.ndarray,
        lo: np.ndarray,
        hi: np.ndarray,
    ) -> np.ndarray:
        """Lower bounds of the entry sups: |J| at corners, centre and seeded random points."""
        if not entries:
            return np.zeros(0)
        points = _sample_points(lo, hi, self.seed)
        fn = _sampler(entries, variables + params)
        with np.errstate(all="ignore"):
            values = fn(*points, *pvals)
        out = np.empty(len(entries))
        for i, v in enumerate(values):
            arr = np.abs(np.broadcast_to(np.asarray(v, dtype=np.float64), (points.shape[1],)))
            arr = arr[np.isfinite(arr)]
            out[i] = float(arr.max()) if arr.size else 0.0
        return out


#: lambdified |J| samplers by their expressions: a gain update reuses it (lambdify costs 2–10 ms a call)
_SAMPLERS: dict[tuple, object] = {}
#: sample points of a box by (lower, upper, seed): the same for every gain of one problem
_POINTS: dict[tuple, np.ndarray] = {}


def _sampler(entries: list[sympy.Expr], symbols: tuple[sympy.Symbol, ...]) -> Any:
    """The numpy function of ``entries`` over ``symbols``, built once per process (the parameters are arguments)."""
    key = (tuple(entries), symbols)
    fn = _SAMPLERS.get(key)
    if fn is None:
        fn = sympy.lambdify(symbols, entries, modules="numpy", dummify=True)
        if len(_SAMPLERS) >= 64:
            _SAMPLERS.pop(next(iter(_SAMPLERS)))
        _SAMPLERS[key] = fn
    return fn


def _sample_points(lo: np.ndarray, hi: np.ndarray, seed: int) -> np.ndarray:
    """(k, P): seeded random points, the centre and (k ≤ 10) the corners of [lo, hi]; read-only, shared."""
    key = (lo.tobytes(), hi.tobytes(), seed)
    points = _POINTS.get(key)
    if points is None:
        rng = np.random.default_rng(seed)
        k = lo.size
        pts = [lo + (hi - lo) * rng.random((4096, k)), ((lo + hi) / 2)[None, :]]
        if k <= 10:
            corners = np.array(np.meshgrid(*[[a, b] for a, b in zip(lo, hi)], indexing="ij")).reshape(k, -1).T
            pts.append(corners)
        points = np.concatenate(pts).T
        points.setflags(write=False)
        if len(_POINTS) >= 64:
            _POINTS.pop(next(iter(_POINTS)))
        _POINTS[key] = points
    return points


def prepare_bounds(problem: Problem) -> None:
    """Build what the interval bound needs for this problem's dynamics and boxes, whatever its parameters.

    Called ahead of a run (core/warmup.py): the sampler and the sample points are then reused by every
    gain update; the bounds themselves depend on the parameters and are computed per run (they are the proof).
    """
    dyn = problem.dynamics
    if not isinstance(dyn, SymbolicDynamics):
        return
    entries = list(dyn.jacobian_x) + list(dyn.jacobian_u)
    if entries:
        _sampler(entries, dyn.states + dyn.inputs + dyn.params)
    _sample_points(
        np.concatenate([problem.state_box.lower, problem.input_box.lower]),
        np.concatenate([problem.state_box.upper, problem.input_box.upper]),
        0,
    )


class IntervalLogNormBound(IntervalLipschitzBound):
    """One-sided bound: the logarithmic norm μ∞ of the transformed Jacobian, sound by interval arithmetic."""

    name = "lognorm"

    def __init__(self, base: IntervalLipschitzBound | None = None) -> None:
        super().__init__()
        if base is not None:  # share the entry bounds (and their cache) with the norm bound
            self._cache = base._cache
            self.rtol, self.max_boxes, self.max_rounds, self.seed = base.rtol, base.max_boxes, base.max_rounds, base.seed

    def constants(self, problem: Problem, transform: Transform, box: Box) -> LipschitzConstants:
        eb = self.entry_bounds(problem, box)
        mu, lu, growth = transformed_lognorm(eb.jx, eb.jx_diag_hi, eb.ju, transform)
        source = eb.source.replace("sound: interval", "sound: logarithmic norm μ∞ by interval", 1)
        return LipschitzConstants(mu, lu, growth, eb.rate, source, True, kind="lognorm")


class UserLipschitzBound:
    """Constants that a black-box problem brings: the result says the guarantee rests on them."""

    name = "user-given"

    def constants(self, problem: Problem, transform: Transform, box: Box) -> LipschitzConstants:
        dyn = problem.dynamics
        if not isinstance(dyn, BlackBoxDynamics):
            raise ProblemError("user-given constants need black-box dynamics")
        if not transform.is_identity:
            raise ProblemError(f"problem {problem.name!r}: user-given Lipschitz constants hold only without a transformation")
        rate = np.asarray(dyn.max_rate, dtype=np.float64).reshape(-1)
        if rate.size == 1:
            rate = np.full(problem.n, float(rate[0]))
        return LipschitzConstants(
            dyn.lipschitz_x, dyn.lipschitz_u, dyn.lipschitz_x, rate,
            "user-given constants (not derived by the engine: the guarantee rests on them)", False,
        )


def default_bound(problem: Problem, cache: Mapping[str, GrowthBound] | None = None) -> GrowthBound:
    """Interval bound for symbolic problems, the user's constants for black-box ones."""
    if isinstance(problem.dynamics, SymbolicDynamics):
        return (cache or {}).get("interval") or IntervalLipschitzBound()
    return UserLipschitzBound()
