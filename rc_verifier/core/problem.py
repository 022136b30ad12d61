"""The verification problem of §2: boxes, dynamics, spec, segment length and horizon."""

from __future__ import annotations

import math
from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass, field, replace
from functools import lru_cache, partial
from typing import Any

import numpy as np

from .dynamics import Dynamics, SymbolicDynamics
from .errors import InputError, ProblemError
from .interval import IntervalDomainError, IntervalFunction, UnsupportedExpression
from .methods import SEARCHES as MODES  # the uniform searches: defined once, in methods
from .spec import TIME, Spec

#: Most states, inputs and parameters of a problem. Resolution-complete sampling needs grids
#: over X_init and U whose size is exponential in n and m, and the sound Lipschitz bounds
#: enclose n·(n+m) Jacobian entries, so far fewer than 64 are ever decidable (the paper's
#: problems have at most 4 states, the bench 6); 64 is generous and still refuses a
#: 200-state file up front instead of letting it run without bound.
MAX_STATES = 64
MAX_INPUTS = 64
MAX_PARAMS = 256


@lru_cache(maxsize=512)
def _interval_function(expr: Any, symbols: tuple) -> IntervalFunction:
    """Compiled once per expression: validate() runs on every parameter change (the node's hot path)."""
    return IntervalFunction([expr], symbols)


@dataclass(frozen=True)
class Box:
    """An axis-aligned box [lower, upper] (degenerate dimensions allowed)."""

    lower: np.ndarray
    upper: np.ndarray

    @staticmethod
    def of(lower: Sequence[float], upper: Sequence[float]) -> Box:
        lo = np.asarray(lower, dtype=np.float64).reshape(-1)
        hi = np.asarray(upper, dtype=np.float64).reshape(-1)
        return Box(lo, hi)

    @property
    def dim(self) -> int:
        return int(self.lower.size)

    @property
    def widths(self) -> np.ndarray:
        return self.upper - self.lower

    def contains(self, other: Box) -> bool:
        return bool(np.all(other.lower >= self.lower) and np.all(other.upper <= self.upper))

    def union(self, other: Box) -> Box:
        return Box(np.minimum(self.lower, other.lower), np.maximum(self.upper, other.upper))

    def inflate(self, radius: float) -> Box:
        return Box(self.lower - radius, self.upper + radius)

    def check(self, names: Sequence[str], what: str) -> None:
        """Raise ProblemError naming the first bad coordinate."""
        if self.lower.size != len(names) or self.upper.size != len(names):
            raise ProblemError(f"{what}: expected {len(names)} bounds, got {self.lower.size}/{self.upper.size}")
        for i, name in enumerate(names):
            lo, hi = self.lower[i], self.upper[i]
            if not (math.isfinite(lo) and math.isfinite(hi)):
                raise ProblemError(f"{what}.{name}: bounds must be finite, got [{lo}, {hi}]")
            if lo > hi:
                raise ProblemError(f"{what}.{name}: lower {lo} > upper {hi}")

    def to_list(self) -> list[list[float]]:
        return [[float(a), float(b)] for a, b in zip(self.lower, self.upper)]


@dataclass(frozen=True)
class Transform:
    """Diagonal x = T_x x̄, u = T_u ū, t = T_c t̄ of §4.3 (Theorem 3)."""

    tx: np.ndarray
    tu: np.ndarray
    tc: float = 1.0

    @staticmethod
    def identity(n: int, m: int) -> Transform:
        return Transform(np.ones(n), np.ones(m), 1.0)

    @staticmethod
    def of(tx: Sequence[float], tu: Sequence[float], tc: float, n: int, m: int) -> Transform:
        t = Transform(np.asarray(tx, dtype=np.float64).reshape(-1), np.asarray(tu, dtype=np.float64).reshape(-1), float(tc))
        t.check(n, m)
        return t

    def check(self, n: int, m: int) -> None:
        if self.tx.size != n:
            raise InputError(f"--tx: expected {n} diagonal entries (one per state), got {self.tx.size}")
        if self.tu.size != m:
            raise InputError(f"--tu: expected {m} diagonal entries (one per input), got {self.tu.size}")
        for label, values in (("tx", self.tx), ("tu", self.tu), ("tc", np.array([self.tc]))):
            if not np.all(np.isfinite(values)) or np.any(values <= 0):
                raise InputError(f"--{label}: entries must be finite and > 0, got {values.tolist()}")

    @property
    def tx_norm(self) -> float:
        """‖T_x‖∞ for a diagonal matrix."""
        return float(np.max(self.tx)) if self.tx.size else 1.0

    @property
    def tx_inv_norm(self) -> float:
        """‖T_x⁻¹‖∞."""
        return float(1.0 / np.min(self.tx)) if self.tx.size else 1.0

    @property
    def tu_inv_norm(self) -> float:
        """‖T_u⁻¹‖∞ (1 when there are no inputs)."""
        return float(1.0 / np.min(self.tu)) if self.tu.size else 1.0

    @property
    def is_identity(self) -> bool:
        return bool(np.all(self.tx == 1.0) and np.all(self.tu == 1.0) and self.tc == 1.0)

    def to_dict(self) -> dict[str, Any]:
        return {"tx": self.tx.tolist(), "tu": self.tu.tolist(), "tc": self.tc}


@dataclass
class Problem:
    """Everything the engine needs to decide the ε-relaxed problem (§2, §4)."""

    name: str
    state_names: tuple[str, ...]
    state_box: Box
    initial_box: Box
    input_names: tuple[str, ...]
    input_box: Box
    params: dict[str, float]
    dynamics: Dynamics
    dt: float
    horizon: int
    spec: Spec
    description: str = ""
    default_eps: float | None = None
    default_mode: str = "grid"
    transform: Transform | None = None
    plot_xy: tuple[str, str] | None = None
    notes: str = ""
    #: the declared input box: run-time bounds must stay inside it
    declared_input_box: Box | None = None
    #: the problem file this came from (JSON-able), logged as the problem configuration
    config: dict[str, Any] | None = field(default=None, repr=False)

    def __post_init__(self) -> None:
        if self.declared_input_box is None:
            self.declared_input_box = self.input_box
        self.validate()

    @property
    def n(self) -> int:
        return len(self.state_names)

    @property
    def m(self) -> int:
        return len(self.input_names)

    @property
    def duration(self) -> float:
        """D_T = K δt."""
        return self.dt * self.horizon

    def validate(self) -> None:
        """Raise ProblemError on the first inconsistency, naming it."""
        where = f"problem {self.name!r}"
        self.state_box.check(self.state_names, f"{where}: states")
        self.initial_box.check(self.state_names, f"{where}: initial")
        self.input_box.check(self.input_names, f"{where}: inputs")
        assert self.declared_input_box is not None
        self.declared_input_box.check(self.input_names, f"{where}: declared inputs")
        if not self.declared_input_box.contains(self.input_box):
            raise ProblemError(f"{where}: the input box leaves the declared input range")
        if not self.state_box.contains(self.initial_box):
            outside = (self.initial_box.lower < self.state_box.lower) | (self.initial_box.upper > self.state_box.upper)
            bad = [n for n, o in zip(self.state_names, outside) if o]
            raise ProblemError(f"{where}: initial set leaves the state box in {bad}")
        if np.any(self.state_box.widths <= 0):
            bad = [n for i, n in enumerate(self.state_names) if self.state_box.widths[i] <= 0]
            raise ProblemError(f"{where}: the state box must have positive width in {bad}")
        if not (isinstance(self.dt, (int, float)) and math.isfinite(self.dt) and self.dt > 0):
            raise ProblemError(f"{where}: dt must be a positive number, got {self.dt}")
        if not isinstance(self.horizon, int) or self.horizon < 1:
            raise ProblemError(f"{where}: horizon K must be a positive integer, got {self.horizon}")
        if self.default_mode not in MODES:
            raise ProblemError(f"{where}: mode must be one of {MODES}, got {self.default_mode!r}")
        if self.default_eps is not None and not (math.isfinite(self.default_eps) and self.default_eps > 0):
            raise ProblemError(f"{where}: eps must be > 0, got {self.default_eps}")
        for key, value in self.params.items():
            if not math.isfinite(value):
                raise ProblemError(f"{where}: parameter {key} = {value} is not finite")
        for what, count, limit in (("states", self.n, MAX_STATES), ("inputs", self.m, MAX_INPUTS),
                                   ("parameters", len(self.params), MAX_PARAMS)):
            if count > limit:
                raise ProblemError(f"{where}: {count} {what} exceed the limit of {limit} (MAX_{what[:-1].upper()}S)")
        if isinstance(self.dynamics, SymbolicDynamics):
            names = tuple(str(s) for s in self.dynamics.states)
            if names != self.state_names:
                raise ProblemError(f"{where}: dynamics states {names} differ from {self.state_names}")
            missing = {str(p) for p in self.dynamics.params} - set(self.params)
            if missing:
                raise ProblemError(f"{where}: parameters without values: {sorted(missing)}")
            self._check_domains(where)
        if self.transform is not None:
            self.transform.check(self.n, self.m)
        if self.plot_xy is not None:
            for c in self.plot_xy:
                if c not in self.state_names:
                    raise ProblemError(f"{where}: plot coordinate {c!r} is not a state")

    def _check_domains(self, where: str) -> None:
        """Enclose f over X × U (parameters fixed) and each spec predicate over X × [0, D_T] once.

        Why: sqrt, log, asin/acos and non-integer powers of an argument that may leave their
        domain would otherwise surface deep inside a run as a traceback (or as nan). Interval
        arithmetic is conservative, so an expression refused here may be fine pointwise; the
        message says over which box, so the user can shrink it or rewrite the expression.
        """
        dyn = self.dynamics
        assert isinstance(dyn, SymbolicDynamics)
        kinds = {str(s): "the state box X" for s in dyn.states}
        kinds.update({str(s): "the input box U" for s in dyn.inputs})
        kinds.update({str(s): "the parameters" for s in dyn.params})
        kinds[str(TIME)] = "the horizon [0, D_T]"
        p_values = [float(self.params[str(s)]) for s in dyn.params]
        lo = np.concatenate([self.state_box.lower, self.input_box.lower, p_values])
        hi = np.concatenate([self.state_box.upper, self.input_box.upper, p_values])
        checks = [(f"dynamics.{name}", rhs) for name, rhs in zip(self.state_names, dyn.rhs)]
        for name, rhs in checks:
            self._enclose_once(where, partial(str, name), rhs, dyn.all_symbols, lo, hi, kinds)
        s_lo = np.append(self.state_box.lower, 0.0)
        s_hi = np.append(self.state_box.upper, self.duration)
        for atom in self.spec.atoms:
            def label(atom: Any = atom) -> str:
                text = f"spec {atom.describe()}"
                return text if len(text) <= 100 else text[:100] + "…"

            self._enclose_once(where, label, atom.predicate.expr, (*dyn.states, TIME), s_lo, s_hi, kinds)

    @staticmethod
    def _enclose_once(where: str, name: Callable[[], str], expr: Any, symbols: tuple, lo: np.ndarray,
                      hi: np.ndarray, kinds: Mapping[str, str]) -> None:
        """One interval evaluation of ``expr``; a domain error is re-raised naming ``name()`` and the box."""
        try:
            _interval_function(expr, symbols)(lo[:, None], hi[:, None])
        except IntervalDomainError as exc:
            parts = list(dict.fromkeys(kinds.get(v, v) for v in exc.box)) or ["X × U"]
            raise exc.located(f"{where}: {name()}", " and ".join(parts)) from None
        except UnsupportedExpression as exc:
            raise ProblemError(f"{where}: {name()}: {exc}") from None

    # ------------------------------------------------------------------ run-time changes

    def with_params(self, values: Mapping[str, float]) -> Problem:
        """A copy with some controller parameters changed; unknown names or non-finite values raise InputError."""
        merged = dict(self.params)
        for key, value in values.items():
            if key not in self.params:
                raise InputError(f"unknown parameter {key!r} for problem {self.name!r}; known: {sorted(self.params)}")
            try:
                number = float(value)
            except (TypeError, ValueError):
                raise InputError(f"parameter {key}: {value!r} is not a number") from None
            if not math.isfinite(number):
                raise InputError(f"parameter {key}: value {number} is not finite")
            merged[key] = number
        return replace(self, params=merged)

    def with_input_box(self, lower: Sequence[float], upper: Sequence[float], names: Sequence[str] | None = None) -> Problem:
        """A copy with new disturbance bounds, which must lie inside the declared box U."""
        names = list(self.input_names) if names is None else list(names)
        if len(lower) != len(names) or len(upper) != len(names):
            raise InputError(f"disturbance bounds: {len(names)} names but {len(lower)} lower and {len(upper)} upper values")
        lo = self.input_box.lower.copy()
        hi = self.input_box.upper.copy()
        seen: set[str] = set()
        for name, a, b in zip(names, lower, upper):
            if name not in self.input_names:
                raise InputError(f"unknown input {name!r} for problem {self.name!r}; known: {list(self.input_names)}")
            if name in seen:
                raise InputError(f"input {name!r} appears twice in the disturbance bounds")
            seen.add(name)
            a, b = float(a), float(b)
            if not (math.isfinite(a) and math.isfinite(b)):
                raise InputError(f"input {name}: bounds must be finite, got [{a}, {b}]")
            if a > b:
                raise InputError(f"input {name}: lower {a} > upper {b}")
            i = self.input_names.index(name)
            declared = self.declared_input_box
            assert declared is not None
            if a < declared.lower[i] or b > declared.upper[i]:
                raise InputError(
                    f"input {name}: bounds [{a}, {b}] leave the declared box [{declared.lower[i]}, {declared.upper[i]}]"
                )
            lo[i], hi[i] = a, b
        return replace(self, input_box=Box(lo, hi))

    def summary(self) -> dict[str, Any]:
        """The problem as JSON-able data (what a result says it answered)."""
        return {
            "name": self.name,
            "states": list(self.state_names),
            "state_box": self.state_box.to_list(),
            "initial_box": self.initial_box.to_list(),
            "inputs": list(self.input_names),
            "input_box": self.input_box.to_list(),
            "declared_input_box": self.declared_input_box.to_list() if self.declared_input_box else None,
            "params": dict(self.params),
            "dt": self.dt,
            "horizon": self.horizon,
            "spec": self.spec.describe(),
            "symbolic": bool(self.dynamics.symbolic),
        }
