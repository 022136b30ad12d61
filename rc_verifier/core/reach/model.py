"""The problem's right-hand side compiled once into interval evaluators: f, its Jacobian, its
Hessians (for the Lagrange remainder) and ż̈ = J f (for the time-interval enclosure).

The state of the reach method is z = (x, u): the segment's input is a constant extra coordinate
(u̇ = 0), so dependencies between x and u inside a segment are kept by the zonotope.
"""

from __future__ import annotations

from collections import OrderedDict
from dataclasses import dataclass, field

import numpy as np
import sympy

from ..dynamics import SymbolicDynamics
from ..errors import ProblemError
from ..interval import IntervalFunction, UnsupportedExpression
from ..problem import Problem
from .lift import Lift, lift
from .scalar import FastIntervalFunction


@dataclass
class Model:
    """Interval evaluators over z = (x, u) (N = n + m symbols)."""

    n: int
    m: int
    symbols: list[sympy.Symbol]
    f: FastIntervalFunction
    jac: FastIntervalFunction
    #: non-zero Hessian entries (i, a, b) with a ≤ b, and their evaluator
    hess_index: np.ndarray
    hess: FastIntervalFunction | None
    f2: FastIntervalFunction
    #: f then the Jacobian (row-major), in one evaluator: one pass at the linearisation point
    fj: FastIntervalFunction
    #: the Hessian entries, then J·f, then the Jacobian, in one evaluator: one pass over the step's box
    hf2: FastIntervalFunction
    #: float f (numpy) for choosing the linearisation point (not part of any bound)
    rhs: object = None
    exprs: list[sympy.Expr] = field(repr=False, default_factory=list)
    #: the Hessian entries as sympy expressions, in hess_index order (for the third derivatives)
    hess_exprs: list[sympy.Expr] = field(repr=False, default_factory=list)
    #: the third-order data, built on first use by :func:`third_order` (None: not built yet)
    third: ThirdOrder | None = field(repr=False, default=None)
    #: the lifted coordinates σ = K·x (reach/lift.py), states n_x .. n − 1; None: not lifted (n_x = n)
    lift: Lift | None = field(repr=False, default=None)
    #: the compiled step's arguments per ``third`` (reach/stepjit.prepared; built on first use, None: no program)
    step_args: dict[bool, tuple | None] = field(repr=False, default_factory=dict)

    @property
    def n_x(self) -> int:
        """The problem's own states (the first n_x of the n)."""
        return self.n - (self.lift.count if self.lift is not None else 0)

    @property
    def dim(self) -> int:
        return self.n + self.m


@dataclass
class ThirdOrder:
    """Evaluators for the third-order remainder (docs/reach.md, "Third-order remainder").

    ``index`` holds the non-zero third derivatives (i, a, b, c) with a ≤ b ≤ c; empty when every Hessian
    is constant (then the second-order form with H(z*) is already exact and this order is not used).
    """

    index: np.ndarray
    #: the multiplicity of each (a, b, c) among the ordered triples, over 6: the weight in (1/6) Σ ∂³f d d d
    weight: np.ndarray
    #: f, the Jacobian (row-major), then the Hessian entries: one pass at the linearisation point
    fjh: FastIntervalFunction | None
    #: the Hessian entries, J·f, the Jacobian, then the third derivatives: one pass over the step's box
    hf3: FastIntervalFunction | None


#: functions whose derivatives sympy gives only piecewise: Taylor's theorem with a Lagrange remainder (and
#: Picard–Lindelöf's uniqueness) need f ∈ C², so reach refuses them in the dynamics
NONSMOOTH = (sympy.Piecewise, sympy.Heaviside, sympy.sign, sympy.floor, sympy.ceiling, sympy.Abs, sympy.Max, sympy.Min)

#: keyed by the dynamics object's id; the value keeps the object alive so the id is never reused. Bounded
#: (least recently used out): a node following a controller builds one model per gain set, ~1.8 MB each for the
#: cart-pole, and kept every one (282 MB after 21 gain sets, +1.9 MB a set, under auto)
_CACHE: OrderedDict[tuple, tuple[object, Model]] = OrderedDict()
CACHE_SIZE = 8


def _remember(key: tuple, dyn: object, model: Model) -> None:
    _CACHE[key] = (dyn, model)
    _CACHE.move_to_end(key)
    while len(_CACHE) > CACHE_SIZE:
        _CACHE.popitem(last=False)


def _exact(value: float) -> sympy.Rational:
    """A parameter value as the exact rational of its binary64 (no decimal re-reading)."""
    return sympy.Rational(float(value))


def _fast(exprs: list[sympy.Expr], symbols: list[sympy.Symbol]) -> FastIntervalFunction:
    """interval.py's evaluator, with its op list generated as float code (reach/scalar.py) for one box at a time."""
    return FastIntervalFunction(IntervalFunction(exprs, symbols))


def build_model(problem: Problem, lifted: bool = False) -> Model:
    """Compile (cached per dynamics, parameters, names and ``lifted``) the interval evaluators; ``lifted``: with
    the affine arguments of nonlinear functions as extra coordinates (reach/lift.py), where the dynamics have any."""
    dyn = problem.dynamics
    if not isinstance(dyn, SymbolicDynamics):
        raise ProblemError(f"problem {problem.name!r}: method reach needs symbolic dynamics (sympy expressions)")
    key = (id(dyn), tuple(sorted(problem.params.items())), bool(lifted))
    hit = _CACHE.get(key)
    if hit is not None:
        _CACHE.move_to_end(key)
        return hit[1]
    subs = {p: _exact(problem.params[str(p)]) for p in dyn.params}
    exprs = [sympy.sympify(e).xreplace(subs) for e in dyn.rhs]
    for sym, e in zip(dyn.states, exprs):
        rough = [type(a).__name__ for a in e.atoms(*NONSMOOTH)]
        if rough:
            raise ProblemError(f"problem {problem.name!r}: method reach needs smooth (C²) dynamics; the right-hand side "
                               f"of {sym} uses {sorted(set(rough))}")
    states = list(dyn.states)
    lf: Lift | None = None
    if lifted:
        done = lift(exprs, states, {str(s) for s in [*states, *dyn.inputs, *dyn.params]})
        if done is None:  # nothing to lift: the lifted model is the plain one (built once, shared)
            model = build_model(problem, lifted=False)
            _remember(key, dyn, model)
            return model
        exprs, lf = done
        states = states + list(lf.symbols) + [v.symbol for v in lf.values]
    symbols = states + list(dyn.inputs)
    n, m = len(states), len(dyn.inputs)
    big = n + m
    try:
        jac = [[sympy.diff(e, s) for s in symbols] for e in exprs]
        hidx: list[tuple[int, int, int]] = []
        hexprs: list[sympy.Expr] = []
        for i in range(n):
            for a in range(big):
                if jac[i][a] == 0:
                    continue
                for b in range(a, big):
                    d = sympy.diff(jac[i][a], symbols[b])
                    if d != 0:
                        hidx.append((i, a, b))
                        hexprs.append(d)
        f2 = [sum((jac[i][j] * exprs[j] for j in range(n)), sympy.Integer(0)) for i in range(n)]
        model = Model(
            n=n, m=m, symbols=symbols,
            f=_fast(exprs, symbols),
            jac=_fast([d for row in jac for d in row], symbols),
            hess_index=np.array(hidx, dtype=np.int64).reshape(-1, 3),
            hess=_fast(hexprs, symbols) if hexprs else None,
            f2=_fast(f2, symbols),
            fj=_fast(exprs + [d for row in jac for d in row], symbols),
            hf2=_fast(hexprs + f2 + [d for row in jac for d in row], symbols),
            rhs=sympy.lambdify(symbols, exprs, modules="numpy"),
            exprs=exprs,
            hess_exprs=hexprs,
            lift=lf,
        )
    except UnsupportedExpression as exc:
        raise ProblemError(f"problem {problem.name!r}: method reach cannot enclose the dynamics: {exc}") from None
    _remember(key, dyn, model)
    return model


def third_order(model: Model) -> ThirdOrder:
    """The third derivatives of f (built once per model, on first use: sympy's cost is paid only by runs
    that use the third-order remainder)."""
    if model.third is not None:
        return model.third
    n, big = model.n, model.dim
    syms = model.symbols
    idx: list[tuple[int, int, int, int]] = []
    texprs: list[sympy.Expr] = []
    for (i, a, b), he in zip(model.hess_index.tolist(), model.hess_exprs):
        for c in range(b, big):
            d = sympy.diff(he, syms[c])
            if d != 0:
                idx.append((i, a, b, c))
                texprs.append(d)
    index = np.array(idx, dtype=np.int64).reshape(-1, 4)
    weight = np.array([{1: 1.0, 2: 3.0, 3: 6.0}[len({a, b, c})] / 6.0 for _i, a, b, c in idx])
    jac = [sympy.diff(e, s) for e in model.exprs for s in syms]
    f2 = [sum((sympy.diff(model.exprs[i], syms[j]) * model.exprs[j] for j in range(n)), sympy.Integer(0))
          for i in range(n)]
    try:
        fjh = _fast(list(model.exprs) + jac + list(model.hess_exprs), syms) if texprs else None
        hf3 = _fast(list(model.hess_exprs) + f2 + jac + texprs, syms) if texprs else None
    except UnsupportedExpression:
        fjh = hf3 = None
        index = index[:0]
        weight = weight[:0]
    model.third = ThirdOrder(index=index, weight=weight, fjh=fjh, hf3=hf3)
    return model.third
