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

    def _compiled(self) -> Callable[..., list]:
        if self._fn is None:
            self._fn = sympy.lambdify(self.all_symbols, list(self.rhs), modules="numpy", cse=True, dummify=True)
        return self._fn

    def batch(self, params: Mapping[str, float]) -> BatchRHS:
        """Compile f once; parameters are bound as scalars so a gain change needs no recompilation."""
        fn = self._compiled()
        pvals = [float(params[str(p)]) for p in self.params]
        n = len(self.states)

        def rhs(x: np.ndarray, u: np.ndarray) -> np.ndarray:
            values = fn(*x, *u, *pvals)
            out = np.empty((n, x.shape[1]), dtype=np.float64)
            for i, v in enumerate(values):
                out[i] = v
            return out

        return rhs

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
