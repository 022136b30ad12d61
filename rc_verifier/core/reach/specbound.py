"""Lower bounds of each spec predicate h(x, time) over a set enclosure and a time interval.

An affine predicate, or a Min/Max/Abs tree of affine pieces such as a box spec, is bounded by the pieces' support
functions (reach/piecewise.py); where that bound is exact it is the only one. Every other predicate gets the centred
form h(c) + ∇h(B)·(x − c) with the interval gradient over the enclosure's box B, intersected with (i.e. the larger
of it and) the natural interval extension over B, and with the pieces' bound where there is one.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import sympy

from ..errors import ProblemError
from ..interval import IntervalDomainError, IntervalFunction, UnsupportedExpression
from ..spec import TIME, Spec
from . import piecewise
from .piecewise import Piece, compile_piecewise
from .scalar import FastIntervalFunction
from .zonotope import Zonotope, safe_up

#: discontinuous functions: a predicate using one gets only the natural interval extension
JUMPS = (sympy.Piecewise, sympy.Heaviside, sympy.sign, sympy.floor, sympy.ceiling)


@dataclass
class PredicateBound:
    """Compiled pieces of one atom's predicate."""

    label: str
    kind: str
    value: FastIntervalFunction  # h over (x, time)
    grad: FastIntervalFunction | None  # h then ∇_x h over (x, time), one evaluator; None when not available
    coords: np.ndarray  # state indices h depends on
    #: a time-free affine h, or a Min/Max/Abs tree of affine pieces (a box spec): its bound by support functions
    #: (reach/piecewise.py, no evaluator call on every step), the only one used where it is exact; None otherwise
    pieces: Piece | None = None

    @property
    def affine(self) -> tuple[np.ndarray, np.ndarray, float] | None:
        """(a_mid, a_rad, b_lo) when h(x) = a·x + b, a ∈ a_mid ± a_rad, b ≥ b_lo (a time-free affine h), else None."""
        leaf = self.pieces
        if leaf is None or leaf.op != "leaf" or leaf.a_mid is None or leaf.a_rad is None:
            return None
        return leaf.a_mid, leaf.a_rad, leaf.b[0]


def compile_spec(spec: Spec, states: list[sympy.Symbol]) -> list[PredicateBound]:
    """One PredicateBound per atom, in the spec's atom order."""
    out = []
    symbols = [*list(states), TIME]
    for atom in spec.atoms:
        expr = atom.predicate.expr
        try:
            value = FastIntervalFunction(IntervalFunction([expr], symbols))
        except UnsupportedExpression as exc:
            raise ProblemError(f"spec {atom.describe()}: method reach cannot enclose it: {exc}") from None
        coords = np.array([i for i, s in enumerate(states) if s in expr.free_symbols], dtype=np.int64)
        grads = [sympy.diff(expr, s) for s in states]
        grad = None
        # the centred form is the mean-value theorem: valid for a Lipschitz h (Abs, Max, Min have interval
        # "gradients" that cover every a.e. gradient), not across a jump: no centred form then
        if not expr.atoms(*JUMPS):
            try:
                grad = FastIntervalFunction(IntervalFunction([expr, *grads], symbols))
            except UnsupportedExpression:
                grad = None
        out.append(PredicateBound(atom.predicate.label, atom.kind, value, grad, coords, compile_piecewise(expr, list(states))))
    return out


def _time_cols(lo: np.ndarray, hi: np.ndarray, t0: float, t1: float) -> tuple[np.ndarray, np.ndarray]:
    return (np.append(lo, np.nextafter(t0, -np.inf)).reshape(-1, 1),
            np.append(hi, np.nextafter(t1, np.inf)).reshape(-1, 1))


def fast_leaf(pb: PredicateBound) -> tuple[np.ndarray, np.ndarray, np.ndarray, float, bool] | None:
    """For an affine predicate whose pieces' bound is exact (lower_bound then returns it alone): its leaf's state
    indices, coefficients, their radii, b's lower end and whether the coefficients spread, as the compiled bound
    (stepjit.leaf_lower) takes them; None for any other predicate."""
    leaf = pb.pieces
    if leaf is None or leaf.op != "leaf" or not leaf.exact_lo or leaf.a_mid is None or leaf.a_rad is None \
            or leaf.idx is None:
        return None
    idx = np.ascontiguousarray(leaf.idx, dtype=np.int64)
    return (idx, np.ascontiguousarray(leaf.a_mid[idx], dtype=np.float64),
            np.ascontiguousarray(leaf.a_rad[idx], dtype=np.float64), float(leaf.b[0]), bool(leaf.spread))


def lower_bound(pb: PredicateBound, z: Zonotope, box_lo: np.ndarray, box_hi: np.ndarray, t0: float, t1: float) -> float:
    """A lower bound of h(x, τ) over x ∈ z ∩ [box_lo, box_hi], τ ∈ [t0, t1] (x-part only; n coordinates)."""
    zlo, zhi = z.box()
    lo = np.maximum(zlo, box_lo)
    hi = np.minimum(zhi, box_hi)
    if np.any(lo > hi):  # cannot happen for valid enclosures; stay sound by using the box alone
        lo, hi = box_lo, box_hi
    # the mean-value segment [c, x] must lie in the gradient's box: include the centre
    lo = np.minimum(lo, z.c)
    hi = np.maximum(hi, z.c)
    tree = -np.inf
    if pb.pieces is not None:
        tree = piecewise.lower(pb.pieces, z, lo, hi)
        if pb.pieces.exact_lo:
            return tree if np.isfinite(tree) else -np.inf
    try:
        if pb.grad is None:
            vlo, _ = pb.value(*_time_cols(lo, hi, t0, t1))
            best = float(vlo[0, 0])
        else:
            # column 0: the box (natural extension and gradient), column 1: the centre c
            c = z.c
            blo, bhi = _time_cols(lo, hi, t0, t1)
            plo, phi = _time_cols(c, c, t0, t1)
            elo, ehi = pb.grad(np.hstack([blo, plo]), np.hstack([bhi, phi]))
            best = float(elo[0, 0])
            glo, ghi = elo[1:, 0], ehi[1:, 0]
            if np.all(np.isfinite(glo)) and np.all(np.isfinite(ghi)):
                # centred form about c: h(x) ≥ h(c) + min_{x ∈ Z} gm·(x − c) − gr·|x − c|_box
                gm = 0.5 * (glo + ghi)
                gr = safe_up(np.maximum(ghi - gm, gm - glo))
                shifted = Zonotope(np.zeros_like(c), z.g)
                dev = safe_up(np.maximum(np.abs(hi - c), np.abs(c - lo)))
                centred = float(elo[0, 1]) + shifted.support_lower(gm) - float(safe_up(gr @ dev))
                best = max(best, float(np.nextafter(centred, -np.inf)))
    except (IntervalDomainError, ValueError):
        best = -np.inf
    best = max(best, tree)
    return best if np.isfinite(best) else -np.inf
