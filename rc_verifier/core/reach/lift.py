"""Lifting: an affine argument of a nonlinear function, such as the feedback ``K·x`` inside a saturation
``tanh(K·x / fmax)``, becomes an extra coordinate σ = K·x of the reach state.

Why: the Lagrange remainder of the linearisation is bounded over the enclosure's box, coordinate by
coordinate. A box in x loses how the states are correlated: the box range of K·x is Σ|K_i| r_i, while
over the zonotope (where a stabilising feedback keeps K·x small) it is the support function, often several
times smaller, and the remainder goes with its square or cube. With σ a coordinate of the zonotope, the
box of the lifted zonotope holds σ's own range, so the remainder of tanh(σ) is bounded over that range.

A saturation applied to exactly such a σ, φ(σ) = tanh(σ) (also sin, cos, atan), becomes one more coordinate
τ = φ(σ), with τ̇ = φ'(σ)·σ̇: the dynamics are then linear in τ, and after every step τ is re-enclosed from σ's
range by a Chebyshev-style affine form a·σ + b ± e with a rigorous e (affine arithmetic's min-range rule).
The linearisation's remainder of the saturation is then the error e of the best line over σ's range (a
quarter of the tangent's for a cubic-like φ), and it enters the state as one generator in the direction the
saturated force acts, not as an independent box in every row it appears in.

Soundness (docs/reach.md, "Lifting"): the lifted system is ẋ = F(x, σ, u), σ̇ = K·F(x, σ, u), where
F(x, K·x, φ(K·x), u) = f(x, u) identically (and τ̇ = φ'(σ) σ̇). For a solution x(t) of the original system, (x(t), K·x(t)) solves the
lifted one, and it is the only solution from (x0, K·x0) (F is C²). Every lifted enclosure of the set
{(x0, K·x0, φ(K·x0))} therefore holds (x(t), K·x(t), φ(K·x(t))), and its first n coordinates hold x(t).
After each step the lifted rows are replaced (:func:`relift`) by a zonotope that holds (x, K·x, φ(K·x)) for
every x the step's x-rows hold: K enclosed by interval arithmetic, a·σ + b ± e with e bounded by a mean-value
form on sub-intervals of σ's range, and every rounding added as a box (a superset again).
"""

from __future__ import annotations

from collections.abc import Callable, Sequence
from dataclasses import dataclass, field

import numpy as np
import sympy

from ..interval import IntervalFunction, constant_interval
from .zonotope import U, Zonotope, safe_up

#: at most this many lifted σ coordinates (each adds a row and a column to every step's matrices)
MAX_FEATURES = 8
#: saturations φ(σ) lifted as coordinates τ = φ(σ): smooth and defined on every real σ
VALUE_FUNCS = (sympy.tanh, sympy.sin, sympy.cos, sympy.atan)
#: σ's range is cut in this many pieces for the rigorous bound e of |φ(σ) − a·σ − b|
PIECES = 64
#: slopes tried (between the least and largest φ' on σ's range) when choosing a (a float choice, not a bound)
SLOPES = 33


class LiftFailure(ValueError):
    """A lifted coordinate cannot be re-enclosed (a non-finite range or value)."""


@dataclass(frozen=True)
class Value:
    """τ = φ(σ_j): one saturation of a lifted coordinate, and the evaluators that re-enclose it."""

    symbol: sympy.Symbol
    func: type
    sigma: int  # j
    bound: IntervalFunction  # [φ(s), φ'(s)] over boxes of s
    value: Callable[[np.ndarray], np.ndarray]  # float φ (numpy), for choosing the slope only


@dataclass(frozen=True)
class Lift:
    """The lifted coordinates, in the state after x: σ_j = Σ_i K_ji x_i, then τ_k = φ_k(σ_j(k))."""

    symbols: tuple[sympy.Symbol, ...]  # σ
    coefficients: tuple[tuple[sympy.Expr, ...], ...]  # K, row j = σ_j's coefficients over the states
    k_lo: np.ndarray  # (r, n) outward enclosure of K
    k_hi: np.ndarray
    values: tuple[Value, ...] = ()
    #: K's enclosure as midpoint ± radius (what every re-lift uses)
    k_mid: np.ndarray = field(init=False, repr=False)
    k_rad: np.ndarray = field(init=False, repr=False)

    def __post_init__(self) -> None:
        k_mid = 0.5 * (self.k_lo + self.k_hi)
        object.__setattr__(self, "k_mid", k_mid)
        object.__setattr__(self, "k_rad", safe_up(np.maximum(self.k_hi - k_mid, k_mid - self.k_lo)))

    @property
    def count(self) -> int:
        """Lifted coordinates, σ and τ together."""
        return len(self.symbols) + len(self.values)


def _linear_part(arg: sympy.Expr, states: list[sympy.Symbol]) -> tuple[tuple[sympy.Expr, ...], sympy.Expr] | None:
    """(coefficients over the states, rest) when ``arg`` is affine in the states with numeric coefficients
    over at least two of them (a single state is already a coordinate), else None."""
    if not arg.free_symbols & set(states):
        return None
    coefs = []
    for s in states:
        d = sympy.diff(arg, s)
        if d.free_symbols or not d.is_number:
            return None
        coefs.append(d)
    if sum(1 for c in coefs if c != 0) < 2:
        return None
    rest = sympy.expand(arg - sum((c * s for c, s in zip(coefs, states)), sympy.Integer(0)))
    if rest.free_symbols & set(states):
        return None
    return tuple(coefs), rest


def _candidates(expr: sympy.Expr) -> list[sympy.Expr]:
    """Arguments of nonlinear applications: functions (tanh, sin, exp, ...) and non-polynomial powers."""
    out = []
    for node in sympy.preorder_traversal(expr):
        if isinstance(node, sympy.Function) and len(node.args) == 1:
            out.append(node.args[0])
        elif isinstance(node, sympy.Pow) and not (node.exp.is_Integer and node.exp > 0):
            out.append(node.base)
    return out


def _fresh(name: str, taken: set[str]) -> sympy.Symbol:
    while name in taken:
        name = "_" + name
    taken.add(name)
    return sympy.Symbol(name, real=True)


def lift(exprs: list[sympy.Expr], states: list[sympy.Symbol], taken: set[str]) -> tuple[list[sympy.Expr], Lift] | None:
    """The lifted right-hand side [F; K·F; φ'(σ)·K·F] and the lift, or None when no argument qualifies.

    ``taken``: names in use (the new symbols avoid them).
    """
    taken = set(taken)
    found: dict[tuple[sympy.Expr, ...], sympy.Symbol] = {}
    for e in exprs:
        for arg in _candidates(e):
            part = _linear_part(arg, states)
            if part is None or part[0] in found or len(found) >= MAX_FEATURES:
                continue
            found[part[0]] = _fresh(f"_sigma{len(found)}", taken)
    if not found:
        return None
    rows = list(found)
    index = {row: j for j, row in enumerate(rows)}
    values: dict[tuple[type, int], sympy.Symbol] = {}

    def rewrite(node: sympy.Expr) -> sympy.Expr:
        if isinstance(node, sympy.Function) and len(node.args) == 1:
            part = _linear_part(node.args[0], states)
            if part is not None and part[0] in found:
                if node.func in VALUE_FUNCS and part[1] == 0:
                    key = (node.func, index[part[0]])
                    if key not in values:
                        values[key] = _fresh(f"_tau{len(values)}", taken)
                    return values[key]
                return node.func(found[part[0]] + part[1])
            return node.func(rewrite(node.args[0]))
        if isinstance(node, sympy.Pow) and not (node.exp.is_Integer and node.exp > 0):
            part = _linear_part(node.base, states)
            base = found[part[0]] + part[1] if part is not None and part[0] in found else rewrite(node.base)
            return sympy.Pow(base, node.exp)
        if node.args:
            return node.func(*[rewrite(a) for a in node.args])
        return node

    lifted = [rewrite(e) for e in exprs]
    sig = [sum((c * f for c, f in zip(row, lifted)), sympy.Integer(0)) for row in rows]
    s = sympy.Symbol("s", real=True)
    out_values = []
    tau = []
    for (func, j), sym in values.items():
        sj = found[rows[j]]
        dphi = sympy.diff(func(s), s)
        tau.append(dphi.subs(s, sj) * sig[j])
        out_values.append(Value(sym, func, j, IntervalFunction([func(s), dphi], [s]),
                                sympy.lambdify([s], func(s), modules="numpy")))
    k_lo = np.array([[constant_interval(c)[0] for c in row] for row in rows], dtype=np.float64)
    k_hi = np.array([[constant_interval(c)[1] for c in row] for row in rows], dtype=np.float64)
    return lifted + sig + tau, Lift(tuple(found[r] for r in rows), tuple(rows), k_lo, k_hi, tuple(out_values))


def _affine_fit(v: Value, lo: float, hi: float) -> tuple[float, float, float]:
    """(a, b, e) with |φ(s) − a·s − b| ≤ e for every s ∈ [lo, hi]: a and b chosen on a float grid (best of SLOPES
    slopes), e bounded rigorously by the mean-value form φ(m) + [φ'(piece)]·(s − m) on PIECES sub-intervals."""
    if not (np.isfinite(lo) and np.isfinite(hi)) or lo > hi:
        raise LiftFailure(f"the range of {v.func.__name__}'s argument is not finite")
    grid = np.linspace(lo, hi, 129)
    with np.errstate(all="ignore"):
        phi = np.asarray(v.value(grid), dtype=np.float64) * np.ones_like(grid)  # type: ignore[operator]
    edges = np.linspace(lo, hi, PIECES + 1)
    edges[0], edges[-1] = lo, hi
    p_lo, p_hi = edges[:-1], edges[1:]
    mid = 0.5 * (p_lo + p_hi)
    # one evaluation: columns 0..P-1 the midpoints (for φ(m)), P..2P-1 the pieces (for φ'(piece))
    elo, ehi = v.bound(np.concatenate([mid, p_lo])[None, :], np.concatenate([mid, p_hi])[None, :])
    fm_lo, fm_hi = elo[0, :PIECES], ehi[0, :PIECES]
    dp_lo, dp_hi = elo[1, PIECES:], ehi[1, PIECES:]
    if not (np.all(np.isfinite(fm_lo)) and np.all(np.isfinite(fm_hi)) and np.all(np.isfinite(dp_lo))
            and np.all(np.isfinite(dp_hi)) and np.all(np.isfinite(phi))):
        raise LiftFailure(f"{v.func.__name__} is not finite over its argument's range")
    if hi > lo:
        slopes = np.linspace(float(dp_lo.min()), float(dp_hi.max()), SLOPES)
        slopes = np.append(slopes, (phi[-1] - phi[0]) / (hi - lo))
        dev = phi[None, :] - slopes[:, None] * grid[None, :]
        spread = dev.max(axis=1) - dev.min(axis=1)
        best = int(np.argmin(spread))
        a = float(slopes[best])
        b = float(0.5 * (dev[best].max() + dev[best].min()))
    else:
        a = float(0.5 * (dp_lo[0] + dp_hi[0]))
        b = float(phi[0] - a * lo)
    # R(s) = φ(s) − a s − b over each piece ⊆ [φ(m)] − a m − b + ([φ'] − a)·[lo_p − m, hi_p − m]
    am = a * mid
    rnd = 4.0 * U * (np.abs(fm_lo) + np.abs(fm_hi) + np.abs(am) + abs(b))
    r_lo = fm_lo - am - b - rnd
    r_hi = fm_hi - am - b + rnd
    slope_dev = np.maximum(np.abs(dp_lo - a), np.abs(dp_hi - a))
    half = np.maximum(p_hi - mid, mid - p_lo)
    spread_p = slope_dev * half * (1 + 4 * U)
    e = float(np.max(np.maximum(np.abs(r_lo), np.abs(r_hi)) + spread_p))
    return a, b, float(safe_up(np.array([e]))[0])


def relift(lf: Lift, z: Zonotope, nx: int) -> Zonotope:
    """``z`` over (x, σ, τ, u), or over x alone, with its σ rows replaced by K·x over z's own generators and its τ
    rows by a·σ + b ± e (plus boxes for K's width and every rounding): it holds (x, K·x, φ(K·x), u) for every x, u z
    holds.

    Why: σ = K·x and τ = φ(σ) hold on every true trajectory, but a step adds its remainder to each row as an
    independent box, and in the lifted dynamics σ − K·x never decays (both rows use the same F), so those boxes
    would pile up step after step as a spurious force; τ's own remainder is also coarser than the affine form.
    """
    r, q = len(lf.symbols), len(lf.values)
    xs, us = slice(0, nx), slice(min(nx + r + q, z.dim), z.dim)
    m = z.dim - us.start
    k_mid, k_rad = lf.k_mid, lf.k_rad
    cx, gx = z.c[xs], z.g[xs]
    sc = k_mid @ cx
    sg = k_mid @ gx
    mag = np.abs(cx) + np.abs(gx).sum(axis=1)
    err = safe_up(k_rad @ mag + 4.0 * (nx + 2) * U * (np.abs(k_mid) @ mag + np.abs(sc)))
    # σ's rounding boxes as their own generators, so τ (a function of σ) shares them
    nz = np.flatnonzero(err > 0)
    box = np.zeros((r, nz.size))
    box[nz, np.arange(nz.size)] = err[nz]
    cols = gx.shape[1] + nz.size
    g_x = np.hstack([gx, np.zeros((nx, nz.size))])
    g_s = np.hstack([sg, box])
    tc = np.zeros(q)
    tg = np.zeros((q, cols))
    terr = np.zeros(q)
    if q:
        srad = safe_up(np.abs(g_s).sum(axis=1))
        s_lo, s_hi = np.nextafter(sc - srad, -np.inf), np.nextafter(sc + srad, np.inf)
        for k, v in enumerate(lf.values):
            a, b, e = _affine_fit(v, float(s_lo[v.sigma]), float(s_hi[v.sigma]))
            tc[k] = a * sc[v.sigma] + b
            tg[k] = a * g_s[v.sigma]
            terr[k] = e + 4.0 * U * (abs(a) * (abs(sc[v.sigma]) + np.abs(g_s[v.sigma]).sum()) + abs(b) + abs(tc[k]))
        terr = safe_up(terr)
    c = np.concatenate([cx, sc, tc, z.c[us]])
    g = np.vstack([g_x, g_s, tg, np.hstack([z.g[us], np.zeros((m, nz.size))])])
    return Zonotope(c, g).add_box(np.concatenate([np.zeros(nx + r), terr, np.zeros(m)])).drop_zero()


def describe_lift(lf: Lift | None, states: Sequence[str]) -> list[str]:
    """One line per lifted coordinate, for the certificate (empty when not lifted); ``states``: the problem's names."""
    if lf is None:
        return []
    out = []
    for sym, row in zip(lf.symbols, lf.coefficients):
        terms = " + ".join(f"{sympy.sstr(c, full_prec=False)}·{name}" for c, name in zip(row, states) if c != 0)
        out.append(f"{sym} = {terms}")
    for v in lf.values:
        out.append(f"{v.symbol} = {v.func.__name__}({lf.symbols[v.sigma]})")
    return out
