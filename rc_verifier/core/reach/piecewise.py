"""Bounds of piecewise-affine predicates (Min, Max and Abs of affine functions) over a zonotope.

A box spec is min_i (r_i − |x_i − c_i|): every affine piece's range over the zonotope is its support function,
exact up to rounding, and min and |·| of exact ranges are exact, so the bound needs no interval evaluator call and
is the best one possible (the centred form loses where a piece's range straddles a kink). Other trees (a Max, a sum
of two pieces) give a valid bound that :func:`specbound.lower_bound` intersects with its own. An affine
predicate is a single leaf (exact both ways).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
import sympy

from ..interval import UnsupportedExpression, constant_interval
from ..spec import TIME
from .zonotope import U, Zonotope, safe_up


@dataclass(frozen=True)
class Piece:
    """One node: an affine leaf a·x + b (a ∈ a_mid ± a_rad, b ∈ [b_lo, b_hi]), or an operation on its kids.

    ``exact_lo`` / ``exact_hi``: the node's lower / upper bound is the exact minimum / maximum over the set (up to
    outward rounding), so no other bound can be tighter.
    """

    op: str  # "leaf", "abs", "min", "max", "add", "scale"
    kids: tuple[Piece, ...] = ()
    a_mid: np.ndarray | None = None
    a_rad: np.ndarray | None = None
    b: tuple[float, float] = (0.0, 0.0)
    k: tuple[float, float] = (1.0, 1.0)  # the factor of "scale"
    idx: np.ndarray | None = None  # a leaf's coordinates with a non-zero coefficient
    spread: bool = False  # a leaf with an interval coefficient (a_rad > 0 somewhere)
    exact_lo: bool = True
    exact_hi: bool = True


def _number(expr: sympy.Basic) -> tuple[float, float] | None:
    if not expr.is_number:
        return None
    try:
        lo, hi = constant_interval(sympy.sympify(expr))
    except UnsupportedExpression:
        return None
    return (lo, hi) if math.isfinite(lo) and math.isfinite(hi) else None


def _leaf(expr: sympy.Expr, states: list[sympy.Symbol]) -> Piece | None:
    """expr as an affine leaf, when it is a·x + b with numeric a, b (a Float counts as its decimal too)."""
    if not expr.free_symbols <= set(states):
        return None
    try:
        if not expr.is_polynomial(*states) or sympy.Poly(expr, *states).total_degree() > 1:
            return None
    except sympy.PolynomialError:  # not a polynomial sympy can take apart: not a leaf (the centred form bounds it)
        return None
    lo, hi = np.zeros(len(states)), np.zeros(len(states))
    for i, s in enumerate(states):
        coeff = _number(sympy.diff(expr, s))
        if coeff is None:
            return None
        lo[i], hi[i] = coeff
    b = _number(expr.subs({s: 0 for s in states}))
    if b is None:
        return None
    mid = 0.5 * (lo + hi)
    rad = safe_up(np.maximum(hi - mid, mid - lo))
    idx = np.flatnonzero((mid != 0) | (lo != hi))
    return Piece("leaf", a_mid=mid, a_rad=rad, b=b, idx=idx, spread=bool(np.any(lo[idx] != hi[idx])))


def compile_piecewise(expr: sympy.Expr, states: list[sympy.Symbol]) -> Piece | None:
    """The tree of a time-free predicate built from affine leaves by Min, Max, Abs, sums and numeric factors,
    else None."""
    if TIME in expr.free_symbols:
        return None
    leaf = _leaf(expr, states)
    if leaf is not None:
        return leaf
    if isinstance(expr, sympy.Abs):
        kid = compile_piecewise(expr.args[0], states)
        if kid is None:
            return None
        exact = kid.exact_lo and kid.exact_hi
        return Piece("abs", (kid,), exact_lo=exact, exact_hi=exact)
    if isinstance(expr, (sympy.Min, sympy.Max)):
        kids = tuple(compile_piecewise(a, states) for a in expr.args)
        if any(k is None for k in kids):
            return None
        ks = tuple(k for k in kids if k is not None)
        single = len(ks) == 1
        if isinstance(expr, sympy.Min):  # min over the set of min_i f_i = min_i of min over the set of f_i
            return Piece("min", ks, exact_lo=all(k.exact_lo for k in ks), exact_hi=single and ks[0].exact_hi)
        return Piece("max", ks, exact_lo=single and ks[0].exact_lo, exact_hi=all(k.exact_hi for k in ks))
    if isinstance(expr, sympy.Add):
        is_leaf = [_leaf(a, states) is not None for a in expr.args]
        affine = [a for a, yes in zip(expr.args, is_leaf) if yes]
        rest = [a for a, yes in zip(expr.args, is_leaf) if not yes]
        kids_list = [compile_piecewise(a, states) for a in rest]
        if any(k is None for k in kids_list):
            return None
        ks = tuple(k for k in kids_list if k is not None)
        const = all(not a.free_symbols for a in affine)
        if affine:
            part = _leaf(sympy.Add(*affine), states)
            if part is None:
                return None
            ks = (part, *ks)
        # a constant plus one piece keeps its exactness; two pieces with states each lose the dependency
        one = len(rest) == 1 and const
        return Piece("add", ks, exact_lo=one and ks[-1].exact_lo, exact_hi=one and ks[-1].exact_hi)
    if isinstance(expr, sympy.Mul):
        nums = [a for a in expr.args if a.is_number]
        rest = [a for a in expr.args if not a.is_number]
        k = _number(sympy.Mul(*nums)) if nums else (1.0, 1.0)
        if k is None or len(rest) != 1:
            return None
        kid = compile_piecewise(rest[0], states)
        if kid is None:
            return None
        if k[0] >= 0:
            return Piece("scale", (kid,), k=k, exact_lo=kid.exact_lo, exact_hi=kid.exact_hi)
        if k[1] <= 0:
            return Piece("scale", (kid,), k=k, exact_lo=kid.exact_hi, exact_hi=kid.exact_lo)
        return Piece("scale", (kid,), k=k, exact_lo=False, exact_hi=False)
    return None


def bounds(node: Piece, z: Zonotope, lo: np.ndarray, hi: np.ndarray) -> tuple[float, float]:
    """[lower, upper] of the node's value over x ∈ z ∩ [lo, hi], outward rounded (nan-free: ±inf at worst)."""
    if node.op == "leaf":
        return _leaf_bounds(node, z, lo, hi)
    kids = [bounds(k, z, lo, hi) for k in node.kids]
    if node.op == "abs":
        low, high = kids[0]
        if low >= 0:
            return low, high
        if high <= 0:
            return -high, -low
        return 0.0, max(-low, high)
    if node.op == "min":
        return min(k[0] for k in kids), min(k[1] for k in kids)
    if node.op == "max":
        return max(k[0] for k in kids), max(k[1] for k in kids)
    if node.op == "add":
        low = high = 0.0
        for kl, kh in kids:  # one rounding per addition, covered by one ulp
            low = float(np.nextafter(low + kl, -np.inf))
            high = float(np.nextafter(high + kh, np.inf))
        return _clean(low, high)
    # scale: [k] · [kid]
    (low, high), (k0, k1) = kids[0], node.k
    prods = [k0 * low, k0 * high, k1 * low, k1 * high]
    if any(math.isnan(p) for p in prods):
        return -math.inf, math.inf
    return _clean(float(np.nextafter(min(prods), -np.inf)), float(np.nextafter(max(prods), np.inf)))


def _leaf_bounds(node: Piece, z: Zonotope, lo: np.ndarray, hi: np.ndarray, upper: bool = True) -> tuple[float, float]:
    """[lower, upper] of a'·x + b over x ∈ z ∩ [lo, hi] for every a' ∈ a_mid ± a_rad, b ∈ [b_lo, b_hi], on the
    leaf's k non-zero coordinates: a_mid·x is bounded by the tighter of the zonotope's support function (a·c and
    each a·g_j within (k + 2)·u·Σ|a_i|(|c_i| + Σ_j|g_ij|)) and the box's (its sums within (k + 2)·u·Σ|terms|),
    the coefficients' spread by a_rad·max(|lo|, |hi|), every sum rounded outward. ``upper`` False: +inf above."""
    assert node.a_mid is not None and node.a_rad is not None and node.idx is not None
    b_lo, b_hi = node.b
    idx = node.idx
    if idx.size == 0:
        return b_lo, b_hi
    a, rad = node.a_mid[idx], node.a_rad[idx]
    c, g, lo, hi = z.c[idx], z.g[idx], lo[idx], hi[idx]
    gamma = (idx.size + 2) * U
    centre = float(a @ c)
    spread = float(safe_up(np.abs(a @ g).sum()))
    err = float(safe_up(gamma * (np.abs(a) @ np.abs(c) + np.abs(a) @ np.abs(g).sum(axis=1))))
    wide = float(safe_up(rad @ np.maximum(np.abs(lo), np.abs(hi)))) if node.spread else 0.0
    t_lo = np.where(a > 0, a * lo, a * hi)
    sup_lo = float(np.nextafter(centre - spread - err, -np.inf))
    box_lo = float(np.nextafter(float(t_lo.sum()) - float(safe_up(gamma * np.abs(t_lo).sum())), -np.inf))
    low = float(np.nextafter(np.nextafter(max(sup_lo, box_lo) - wide, -np.inf) + b_lo, -np.inf))
    if not upper:
        return _clean(low, math.inf)
    t_hi = np.where(a > 0, a * hi, a * lo)
    sup_hi = float(np.nextafter(centre + spread + err, np.inf))
    box_hi = float(np.nextafter(float(t_hi.sum()) + float(safe_up(gamma * np.abs(t_hi).sum())), np.inf))
    high = float(np.nextafter(np.nextafter(min(sup_hi, box_hi) + wide, np.inf) + b_hi, np.inf))
    return _clean(low, high)


def lower(node: Piece, z: Zonotope, lo: np.ndarray, hi: np.ndarray) -> float:
    """The lower bound of :func:`bounds` (a leaf's upper side is not computed)."""
    if node.op == "leaf":
        return _leaf_bounds(node, z, lo, hi, upper=False)[0]
    return bounds(node, z, lo, hi)[0]


def _clean(low: float, high: float) -> tuple[float, float]:
    return (-math.inf if math.isnan(low) else low), (math.inf if math.isnan(high) else high)
