"""The right-hand side ẋ = f(x, u; p), written once.

Symbolic dynamics (sympy) give both a vectorised batch simulator and the Jacobians
that the sound interval bounds need. Black-box dynamics (a numpy function) must bring
their own Lipschitz constants; results built on them say so.
"""

from __future__ import annotations

from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass, field
from typing import Protocol

import numpy as np
import sympy

from .errors import ProblemError

BatchRHS = Callable[[np.ndarray, np.ndarray], np.ndarray]
"""f(x, u) on a batch: x has shape (n, N), u shape (m, N); returns (n, N)."""


class Dynamics(Protocol):
    """What the engine needs from a right-hand side."""

    symbolic: bool

    def batch(self, params: Mapping[str, float]) -> BatchRHS:
        """Vectorised f(x, u) with the parameters fixed."""
        ...


@dataclass
class SymbolicDynamics:
    """ẋ = f(x, u; p) as sympy expressions over state, input and parameter symbols."""

    states: tuple[sympy.Symbol, ...]
    inputs: tuple[sympy.Symbol, ...]
    params: tuple[sympy.Symbol, ...]
    rhs: tuple[sympy.Expr, ...]
    symbolic: bool = True
    _fn: Callable[..., list] | None = field(default=None, init=False, repr=False)
    _jx: sympy.Matrix | None = field(default=None, init=False, repr=False)
    _ju: sympy.Matrix | None = field(default=None, init=False, repr=False)
    _expr_key: tuple | None = field(default=None, init=False, repr=False)
    _printable: tuple | None = field(default=None, init=False, repr=False)

    def __post_init__(self) -> None:
        if len(self.rhs) != len(self.states):
            raise ProblemError(f"dynamics: {len(self.rhs)} right-hand sides for {len(self.states)} states")
        known = set(self.states) | set(self.inputs) | set(self.params)
        for sym, expr in zip(self.states, self.rhs):
            unknown = expr.free_symbols - known
            if unknown:
                names = sorted(str(s) for s in unknown)
                raise ProblemError(f"dynamics of {sym}: unknown symbols {names}")

    @property
    def all_symbols(self) -> tuple[sympy.Symbol, ...]:
        """States, then inputs, then parameters: the argument order of every compiled function."""
        return self.states + self.inputs + self.params

    def printable(self) -> tuple[tuple[sympy.Symbol, ...], list[tuple[sympy.Symbol, sympy.Expr]], list[sympy.Expr]]:
        """(arguments, common subexpressions, reduced right-hand sides) in stable names (_s0, _i0, _p0, _c0).

        Computed once and printed twice, by lambdify's numpy printer (the numpy path) and by
        sympy's Python printer (the compiled kernel): the same CSE and the same names give the
        same order of operations, so both paths compute the same bits on polynomial dynamics.
        """
        if self._printable is None:
            names = {s: sympy.Symbol(f"_s{i}") for i, s in enumerate(self.states)}
            names.update({s: sympy.Symbol(f"_i{i}") for i, s in enumerate(self.inputs)})
            names.update({s: sympy.Symbol(f"_p{i}") for i, s in enumerate(self.params)})
            exprs = [sympy.sympify(e).xreplace(names) for e in self.rhs]
            common, reduced = sympy.cse(exprs, symbols=sympy.numbered_symbols("_c"))
            self._printable = (tuple(names[s] for s in self.all_symbols), list(common), list(reduced))
        return self._printable

    def _compiled(self) -> Callable[..., list]:
        if self._fn is None:
            args, common, reduced = self.printable()
            self._fn = sympy.lambdify(args, reduced, modules="numpy", cse=lambda _: (common, reduced))
        return self._fn

    def batch(self, params: Mapping[str, float]) -> BatchRHS:
        """Compile f once; parameters are bound as scalars so a gain change needs no recompilation."""
        return SymbolicRHS(self, tuple(float(params[str(p)]) for p in self.params))

    def expression_key(self) -> tuple:
        """The expressions in stable names, hashable: equal dynamics built twice get the same key (kernel memo)."""
        if self._expr_key is None:
            args, _, _ = self.printable()
            names = dict(zip(self.all_symbols, args))
            self._expr_key = (len(self.states), len(self.inputs), len(self.params),
                              tuple(sympy.srepr(sympy.sympify(e).xreplace(names)) for e in self.rhs))
        return self._expr_key

    @property
    def jacobian_x(self) -> sympy.Matrix:
        """∂f/∂x, derived once."""
        if self._jx is None:
            self._jx = sympy.Matrix(self.rhs).jacobian(sympy.Matrix(self.states))
        return self._jx

    @property
    def jacobian_u(self) -> sympy.Matrix:
        """∂f/∂u, derived once (an n×0 matrix when there are no inputs)."""
        if self._ju is None:
            if self.inputs:
                self._ju = sympy.Matrix(self.rhs).jacobian(sympy.Matrix(self.inputs))
            else:
                self._ju = sympy.zeros(len(self.states), 0)
        return self._ju


class SymbolicRHS:
    """f(x, u) of symbolic dynamics with the parameters bound; the compiled kernel reads ``dynamics``.

    ``out`` (n, N), if given, receives the result, so the integrator's stage buffers are reused
    instead of allocating a fresh array per call (six per RK step).
    """

    __slots__ = ("_fn", "dynamics", "n", "params")

    def __init__(self, dynamics: SymbolicDynamics, params: tuple[float, ...]) -> None:
        self.dynamics = dynamics
        self.params = params
        self.n = len(dynamics.states)
        self._fn = dynamics._compiled()

    def __call__(self, x: np.ndarray, u: np.ndarray, out: np.ndarray | None = None) -> np.ndarray:
        values = self._fn(*x, *u, *self.params)
        if out is None:
            out = np.empty((self.n, x.shape[1]), dtype=np.float64)
        for i, v in enumerate(values):
            out[i] = v
        return out


@dataclass
class BlackBoxDynamics:
    """A plain numpy right-hand side with user-given constants (the guarantee rests on them).

    ``fn(x, u, params)`` takes x of shape (n, N) and u of shape (m, N). ``lipschitz_x`` and
    ``lipschitz_u`` are sup‖∂f/∂x‖∞ and sup‖∂f/∂u‖∞ over X×U; ``max_rate`` bounds |f_i| per state.
    """

    fn: Callable[[np.ndarray, np.ndarray, Mapping[str, float]], np.ndarray]
    lipschitz_x: float
    lipschitz_u: float
    max_rate: Sequence[float]
    symbolic: bool = False

    def __post_init__(self) -> None:
        for label, value in (("lipschitz_x", self.lipschitz_x), ("lipschitz_u", self.lipschitz_u)):
            if not np.isfinite(value) or value < 0:
                raise ProblemError(f"black-box dynamics: {label} must be a finite number >= 0, got {value}")
        if not np.all(np.isfinite(np.asarray(self.max_rate, dtype=float))):
            raise ProblemError("black-box dynamics: max_rate must be finite")

    def batch(self, params: Mapping[str, float]) -> BatchRHS:
        """Bind the parameters."""
        frozen = dict(params)

        def rhs(x: np.ndarray, u: np.ndarray) -> np.ndarray:
            return np.asarray(self.fn(x, u, frozen), dtype=np.float64)

        return rhs
