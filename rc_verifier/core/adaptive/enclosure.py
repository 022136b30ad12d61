"""Interval enclosures of f and its derivatives over boxes, and its Jacobians at points.

The local bound (bounds.py) takes μ, the remainder's forcing and |f| from these enclosures over each
cell's tube; the simulation (sensitivity.py) integrates Ṡ = J_x S + J_u with the point Jacobians.
"""

from __future__ import annotations

from collections.abc import Callable

import numpy as np
import sympy

from ..dynamics import SymbolicDynamics
from ..errors import InputError
from ..interval import IntervalDomainError, IntervalFunction, UnsupportedExpression
from ..problem import Problem

#: a batch that leaves f's domain is halved down to this many boxes to isolate the bad ones
DOMAIN_ISOLATE = 32

Enclosure = tuple[tuple[np.ndarray, np.ndarray, np.ndarray], tuple[np.ndarray, np.ndarray, np.ndarray], np.ndarray]


def without_dirac(exprs: list[sympy.Expr]) -> tuple[list[sympy.Expr], list[sympy.Expr], list[tuple[int, ...]]]:
    """(exprs with every DiracDelta set to 0, the distinct DiracDelta arguments, per expr the indices of its arguments).

    sympy differentiates abs, min, max, sign and Heaviside into sign/Heaviside (bounded) and, one order
    further, DiracDelta(g). DiracDelta(g) (and its derivatives) is 0 wherever g ≠ 0, so the cleaned
    expression is exact on every box over which the enclosure of g excludes 0; on a box where it holds 0
    the expression has no bound at all (the caller makes it ±inf there).
    """
    args: list[sympy.Expr] = []
    index: dict[sympy.Expr, int] = {}
    clean, uses = [], []
    for e in exprs:
        deltas = e.atoms(sympy.DiracDelta) if isinstance(e, sympy.Basic) else set()
        ids = []
        for d in sorted(deltas, key=sympy.default_sort_key):
            g = d.args[0]
            if g not in index:
                index[g] = len(args)
                args.append(g)
            ids.append(index[g])
        clean.append(e.xreplace({d: sympy.S.Zero for d in deltas}) if deltas else e)
        uses.append(tuple(sorted(set(ids))))
    return clean, args, uses


def touching(alo: np.ndarray, ahi: np.ndarray, uses: list[tuple[int, ...]]) -> np.ndarray | None:
    """(exprs, B) mask: the box may hold a zero of one of the expression's DiracDelta arguments; None if none can."""
    if not any(uses):
        return None
    hit = (alo <= 0) & (ahi >= 0)  # (args, B)
    out = np.zeros((len(uses), alo.shape[1]), dtype=bool)
    for i, ids in enumerate(uses):
        if ids:
            out[i] = np.any(hit[list(ids)], axis=0)
    return out


class Jacobians:
    """Interval enclosures of ∂f/∂x, ∂f/∂u and f over many boxes at once, and of the second derivatives of f.

    Non-smooth dynamics (abs, min, max: Lipschitz, with kinks): the first derivatives hold sign/Heaviside,
    whose enclosures ([−1, 1], [0, 1] on a box across the kink) contain every one-sided directional
    derivative, so they are interval slopes (they contain the Clarke Jacobian) and the mean-value
    argument holds. The second derivatives hold DiracDelta: on a box across a kink they are unbounded
    (+inf here) and the caller uses the first-order remainder instead. A discontinuous f (sign,
    Heaviside) has DiracDelta already in its first derivatives: a box across the discontinuity gets an
    unbounded Jacobian, so no cell whose tube reaches it is ever certified.
    """

    #: values (expressions × boxes) evaluated at once: bounds the memory of one enclosure call
    CHUNK_VALUES = 4_000_000

    def __init__(self, problem: Problem) -> None:
        dyn = problem.dynamics
        assert isinstance(dyn, SymbolicDynamics)
        self.n, self.m = problem.n, problem.m
        exprs = list(dyn.jacobian_x) + list(dyn.jacobian_u) + list(dyn.rhs)
        variables = dyn.states + dyn.inputs
        # second derivatives ∂²f_i/∂v_a∂v_b, v = (x, u): they bound how far J moves across a cell's cross-section
        hess = [sympy.diff(f, a, b) for f in dyn.rhs for a in variables for b in variables]
        first, self._first_args, self._first_uses = without_dirac(exprs)
        second, self._hess_args, self._hess_uses = without_dirac(hess)
        n = self.n
        rows = [i for i in range(n) if any(self._first_uses[i * n + j] for j in range(n))]
        rows += [i for i in range(n) if self.m and any(self._first_uses[n * n + i * self.m + j] for j in range(self.m))]
        #: states whose right-hand side jumps (DiracDelta in its first derivatives): nothing across the jump is certified
        self.discontinuous = [(str(dyn.states[i]), dyn.rhs[i]) for i in sorted(set(rows))]
        #: the second derivatives hold DiracDelta (kinks): where a box reaches one, the remainder is first-order
        self.kinks = any(self._hess_uses)
        self.n_first = len(first)
        self.n_args = len(self._first_args)
        symbols = variables + dyn.params
        try:
            self.fn = IntervalFunction(first + self._first_args + second + self._hess_args, symbols)
            self.second_order = True
            self.note = ""
        except UnsupportedExpression as exc:
            try:
                self.fn = IntervalFunction(first + self._first_args, symbols)
            except UnsupportedExpression as inner:
                raise InputError(f"problem {problem.name!r}: the adaptive search cannot enclose ∂f/∂x, ∂f/∂u: {inner}") from None
            self.second_order = False
            self.note = f"second derivatives of f not enclosable ({exc}): first-order remainder on every cell"
        self.pvals = np.array([problem.params[str(p)] for p in dyn.params], dtype=np.float64)
        #: the arguments g of the first derivatives' DiracDelta(g): f jumps where one of them is 0
        self.jump_fn = sympy.lambdify(dyn.all_symbols, self._first_args, modules="numpy", dummify=True) if self._first_args else None
        self.n_out = len(first) + len(self._first_args) + (len(second) + len(self._hess_args) if self.second_order else 0)

    def chunk(self) -> int:
        """Boxes per enclosure call, so that one call holds at most CHUNK_VALUES values."""
        return max(64, self.CHUNK_VALUES // max(1, self.n_out))

    def __call__(self, xlo: np.ndarray, xhi: np.ndarray, ulo: np.ndarray, uhi: np.ndarray) -> Enclosure:
        """Boxes as (B, n) and (B, m): jx (B, n, n), ju (B, n, m), f (B, n) as (lo, hi), and sup |∂²f_i/∂v_a∂v_b| (B, n, n+m, n+m).

        ±inf in jx/ju where a box reaches a discontinuity of f, +inf in the second derivatives where it
        reaches a kink (or where they cannot be enclosed at all).
        """
        b = xlo.shape[0]
        p = np.repeat(self.pvals[:, None], b, axis=1)
        lo = np.concatenate([xlo.T, ulo.T, p])
        hi = np.concatenate([xhi.T, uhi.T, p])
        elo, ehi = self.fn(lo, hi)
        n, m = self.n, self.m
        nn, nm = n * n, n * m
        first, a1 = self.n_first, self.n_first + self.n_args
        touch = touching(elo[first:a1], ehi[first:a1], self._first_uses)
        if touch is not None:
            elo[:first] = np.where(touch, -np.inf, elo[:first])
            ehi[:first] = np.where(touch, np.inf, ehi[:first])

        def split(e: np.ndarray):
            return e[:nn].T.reshape(b, n, n), e[nn : nn + nm].T.reshape(b, n, m), e[nn + nm : first].T.reshape(b, n)

        shape = (b, n, n + m, n + m)
        if self.second_order:
            h_end = a1 + len(self._hess_uses)
            hmag = np.maximum(np.abs(elo[a1:h_end]), np.abs(ehi[a1:h_end]))
            touch = touching(elo[h_end:], ehi[h_end:], self._hess_uses)
            if touch is not None:
                hmag = np.where(touch, np.inf, hmag)
            hessian = hmag.T.reshape(shape)
        else:
            hessian = np.full(shape, np.inf)
        return split(elo), split(ehi), hessian


    def safe(self, xlo: np.ndarray, xhi: np.ndarray, ulo: np.ndarray, uhi: np.ndarray, tick: Callable[[], None]) -> Enclosure:
        """The enclosures of :meth:`__call__`; unbounded (±inf) where a box leaves f's domain.

        A batch with a box outside the domain is halved until the bad boxes are isolated (down to
        DOMAIN_ISOLATE boxes), so that one bad box does not make a whole batch unbounded; ``tick``
        is called before each halving (the time limit).
        """
        try:
            return self(xlo, xhi, ulo, uhi)
        except IntervalDomainError:
            b, n, m = xlo.shape[0], self.n, self.m
            if b > DOMAIN_ISOLATE:
                tick()
                h = b // 2
                parts = [self.safe(xlo[:h], xhi[:h], ulo[:h], uhi[:h], tick), self.safe(xlo[h:], xhi[h:], ulo[h:], uhi[h:], tick)]

                def cat(side: int, i: int) -> np.ndarray:
                    return np.concatenate([p[side][i] for p in parts])

                return (cat(0, 0), cat(0, 1), cat(0, 2)), (cat(1, 0), cat(1, 1), cat(1, 2)), np.concatenate([p[2] for p in parts])
            jx, ju, f = np.full((b, n, n), np.inf), np.full((b, n, m), np.inf), np.full((b, n), np.inf)
            return (-jx, -ju, -f), (jx, ju, f), np.full((b, n, n + m, n + m), np.inf)


def point_jacobians(problem: Problem) -> Callable[[np.ndarray, np.ndarray, int], tuple[np.ndarray, np.ndarray]]:
    """J_x (n, n, N) and J_u (n, m, N) at a batch of points, compiled once from the symbolic Jacobians."""
    dyn = problem.dynamics
    assert isinstance(dyn, SymbolicDynamics)
    n, m = problem.n, problem.m
    # DiracDelta → 0: exact off a discontinuity of f; a centre whose tube reaches one is never certified
    entries, _, _ = without_dirac(list(dyn.jacobian_x) + list(dyn.jacobian_u))
    fn = sympy.lambdify(dyn.all_symbols, entries, modules="numpy", cse=True, dummify=True)
    pvals = [float(problem.params[str(p)]) for p in dyn.params]
    nn = n * n

    def jac(x: np.ndarray, u: np.ndarray, count: int) -> tuple[np.ndarray, np.ndarray]:
        out = np.empty((len(entries), count))
        for i, v in enumerate(fn(*x, *u, *pvals)):
            out[i] = v
        return out[:nn].reshape(n, n, count), out[nn:].reshape(n, m, count)

    return jac

