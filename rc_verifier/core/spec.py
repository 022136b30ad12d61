"""Specifications g(x̃): Lipschitz functionals of a trajectory, g < 0 is unsafe (§2).

A spec is a min/max tree (and/or) over temporal atoms; each atom applies ``always``
(min over time), ``eventually`` (max over time) or ``final`` (value at D_T) to a
predicate h(x, time) that is Lipschitz in the state under the infinity norm.
L_b of the spec is the largest predicate constant: min and max do not increase it.
"""

from __future__ import annotations

import builtins
import keyword
import math
from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass, field
from typing import Any

import numpy as np
import sympy

from .errors import ProblemError
from .expressions import ExpressionBudget, parse_expression, shorten_path

#: The trajectory's time in spec expressions (dynamics carry time as a state instead).
TIME = sympy.Symbol("time", real=True)

TEMPORAL_KINDS = ("always", "eventually", "final")
#: deepest all/any nesting of a spec: the tree is walked recursively (parse, combine, describe)
MAX_SPEC_DEPTH = 32
#: most temporal atoms in one spec: each is compiled and given its own sound constants
MAX_SPEC_ATOMS = 256
PredicateFn = Callable[[np.ndarray, float], np.ndarray]


def needs_dummies(symbols: Sequence[sympy.Symbol]) -> bool:
    """Whether lambdify must rename the arguments: a name that is not an identifier, or that would shadow a name the
    generated numpy code looks up (``exp`` as a state). Why not always: renaming rebuilds the expression, and a
    Max/Min is re-simplified on the way (40–50 ms per predicate of paper-4, a third of a cold first run)."""
    return any(not s.name.isidentifier() or keyword.iskeyword(s.name) or s.name in _RESERVED for s in symbols)


#: names the generated code may look up: numpy's, the builtins, and the modules lambdify imports
_RESERVED = frozenset(dir(np)) | frozenset(dir(builtins)) | {"numpy", "math", "mpmath", "scipy", "sympy", "_lambdifygenerated"}


@dataclass
class Predicate:
    """h(x, time) with its state Lipschitz constant (infinity norm) and how it was obtained."""

    expr: sympy.Expr
    label: str
    lipschitz: float | None = None  # None: derive by interval arithmetic over the state box
    lipschitz_source: str = "analytic"
    time_rate: float | None = None  # sup |∂h/∂time|; None: derive
    #: for moving shapes: dc_i/dtime, so sup|∂h/∂time| <= rate_scale * max_i sup|dc_i/dtime|
    center_rates: tuple[sympy.Expr, ...] = ()
    rate_scale: float = 1.0
    _fn: Callable[..., Any] | None = field(default=None, init=False, repr=False)

    def coords(self, states: Sequence[sympy.Symbol]) -> list[int]:
        """Indices of the state coordinates h depends on."""
        free = self.expr.free_symbols
        return [i for i, s in enumerate(states) if s in free]

    def compile(self, states: Sequence[sympy.Symbol]) -> PredicateFn:
        """Vectorised h: x of shape (n, N) and a scalar time give shape (N,)."""
        if self._fn is None:
            args = (*states, TIME)
            self._fn = sympy.lambdify(args, self.expr, modules="numpy", cse=True, dummify=needs_dummies(args))
        fn = self._fn

        def evaluate(x: np.ndarray, time: float) -> np.ndarray:
            value = fn(*x, time)
            return np.broadcast_to(np.asarray(value, dtype=np.float64), (x.shape[1],))

        return evaluate


@dataclass
class Atom:
    """A temporal operator applied to one predicate."""

    kind: str
    predicate: Predicate

    def describe(self) -> str:
        return f"{self.kind} {self.predicate.label}"


@dataclass
class Combination:
    """``all`` (min: every part must hold) or ``any`` (max: one part suffices)."""

    op: str
    children: list[Atom | Combination]

    def describe(self) -> str:
        inner = ", ".join(c.describe() for c in self.children)
        return f"{self.op}({inner})"


SpecNode = Atom | Combination


@dataclass
class Spec:
    """The whole specification: a tree whose leaves are the atoms, in a fixed order."""

    root: SpecNode
    atoms: list[Atom] = field(init=False)

    def __post_init__(self) -> None:
        self.atoms = []
        self._index: dict[int, int] = {}
        self._collect(self.root)

    def _collect(self, node: SpecNode) -> None:
        if isinstance(node, Atom):
            self._index[id(node)] = len(self.atoms)
            self.atoms.append(node)
        else:
            for child in node.children:
                self._collect(child)

    @property
    def lipschitz(self) -> float:
        """L_b: the largest predicate constant (min/max are 1-Lipschitz in each argument)."""
        values = [a.predicate.lipschitz for a in self.atoms]
        if any(v is None for v in values):
            raise ProblemError("spec: predicate Lipschitz constants are not derived yet")
        return max(float(v) for v in values)  # type: ignore[arg-type]

    def combine(self, values: np.ndarray) -> np.ndarray:
        """Combine per-atom values of shape (q, N) into g of shape (N,)."""
        return self._eval(self.root, values)

    def _eval(self, node: SpecNode, values: np.ndarray) -> np.ndarray:
        if isinstance(node, Atom):
            return values[self._index[id(node)]]
        parts = [self._eval(c, values) for c in node.children]
        reduce = np.minimum if node.op == "all" else np.maximum
        out = parts[0]
        for part in parts[1:]:
            out = reduce(out, part)
        return out

    def bounds(self, running: np.ndarray, final: bool) -> tuple[np.ndarray, np.ndarray]:
        """Interval [g_lo, g_hi] of every chain's final g given its running atom values.

        ``always`` can only go down, ``eventually`` only up, ``final`` is unknown until D_T.
        """
        lo = np.array(running, dtype=np.float64, copy=True)
        hi = np.array(running, dtype=np.float64, copy=True)
        if not final:
            for k, atom in enumerate(self.atoms):
                if atom.kind == "always":
                    lo[k] = -np.inf
                elif atom.kind == "eventually":
                    hi[k] = np.inf
                else:
                    lo[k] = -np.inf
                    hi[k] = np.inf
        return self.combine(lo), self.combine(hi)

    def initial_running(self, count: int) -> np.ndarray:
        """Running values before any sample: +inf for always, -inf for eventually, NaN for final."""
        out = np.empty((len(self.atoms), count), dtype=np.float64)
        for k, atom in enumerate(self.atoms):
            out[k] = {"always": np.inf, "eventually": -np.inf, "final": np.nan}[atom.kind]
        return out

    def describe(self) -> str:
        return self.root.describe()


# --------------------------------------------------------------------------- config parsing


def _vector(value: Any, length: int, where: str, symbols: Mapping[str, sympy.Symbol],
            budget: ExpressionBudget | None = None) -> list[sympy.Expr]:
    if not isinstance(value, (list, tuple)):
        value = [value] * length
    if len(value) != length:
        raise ProblemError(f"{where}: expected {length} values, got {len(value)}")
    return [parse_expression(v, symbols, where, budget) for v in value]


def _geometric(kind: str, cfg: Mapping[str, Any], states: Mapping[str, sympy.Symbol], where: str,
               budget: ExpressionBudget | None = None) -> Predicate:
    if not isinstance(cfg, Mapping):
        raise ProblemError(f"{where}: expected a mapping with coords/center/{'radius' if 'ball' in kind else 'half_width'}")
    coords = cfg.get("coords")
    if not isinstance(coords, (list, tuple)) or not coords:
        raise ProblemError(f"{where}.coords: expected a list of state names")
    for c in coords:
        if c not in states:
            raise ProblemError(f"{where}.coords: {c!r} is not a state; states are {list(states)}")
    k = len(coords)
    time_only = {"time": TIME}
    if len(coords) > len(states):
        raise ProblemError(f"{where}.coords: {len(coords)} coordinates for {len(states)} states")
    center = _vector(cfg.get("center", 0.0), k, f"{where}.center", time_only, budget)
    xs = [states[c] for c in coords]
    diffs = [x - c for x, c in zip(xs, center)]
    # sup |d center/d time| over the horizon is bounded later (time_rate None) unless constant.
    moving = any(c.has(TIME) for c in center)
    if kind.endswith("box"):
        half = _vector(cfg.get("half_width"), k, f"{where}.half_width", {}, budget)
        for h in half:
            if not h.is_number or float(h) <= 0:
                raise ProblemError(f"{where}.half_width: must be positive numbers")
        # max_i(|x_i - c_i| - r_i) is 1-Lipschitz in the infinity norm; < 0 exactly inside the box.
        outside = sympy.Max(*[sympy.Abs(d) - h for d, h in zip(diffs, half)]) if k > 1 else sympy.Abs(diffs[0]) - half[0]
        lipschitz = 1.0
        shape = f"box(coords={list(coords)}, center={[str(c) for c in center]}, half_width={[float(h) for h in half]})"
    else:
        radius = parse_expression(cfg.get("radius"), {}, f"{where}.radius", budget)
        if not radius.is_number or float(radius) <= 0:
            raise ProblemError(f"{where}.radius: must be a positive number")
        outside = sympy.sqrt(sum(d**2 for d in diffs)) - radius
        lipschitz = math.sqrt(k)  # ‖·‖₂ ≤ √k ‖·‖∞
        shape = f"ball(coords={list(coords)}, center={[str(c) for c in center]}, radius={float(radius)})"
    expr = outside if kind.startswith("outside") else -outside
    return Predicate(
        expr=expr,
        label=f"{kind.split('_')[0]} {shape}",
        lipschitz=lipschitz,
        lipschitz_source="analytic",
        time_rate=None if moving else 0.0,
        center_rates=tuple(sympy.diff(c, TIME) for c in center) if moving else (),
        rate_scale=1.0 if kind.endswith("box") else math.sqrt(k),
    )


def predicate_from_config(cfg: Any, states: Mapping[str, sympy.Symbol], where: str,
                          budget: ExpressionBudget | None = None) -> Predicate:
    """Parse one predicate: inside_box / outside_box / inside_ball / outside_ball / expr."""
    if not isinstance(cfg, Mapping) or len(cfg) != 1:
        raise ProblemError(f"{where}: expected exactly one of inside_box, outside_box, inside_ball, outside_ball, expr")
    (kind, body), = cfg.items()
    if kind in ("inside_box", "outside_box", "inside_ball", "outside_ball"):
        return _geometric(kind, body, states, f"{where}.{kind}", budget)
    if kind == "expr":
        if isinstance(body, Mapping):
            text, lip = body.get("expr"), body.get("lipschitz")
        else:
            text, lip = body, None
        symbols = dict(states)
        symbols["time"] = TIME
        expr = parse_expression(text, symbols, f"{where}.expr", budget)
        pred = Predicate(expr=expr, label=f"expr({text})", time_rate=None)
        if lip is not None:
            if isinstance(lip, bool) or not isinstance(lip, (int, float)) or not math.isfinite(lip) or lip <= 0:
                raise ProblemError(f"{where}.expr.lipschitz: must be a positive number")
            pred.lipschitz = float(lip)
            pred.lipschitz_source = "user-given"
        else:
            pred.lipschitz_source = "interval"
        return pred
    raise ProblemError(f"{where}: unknown predicate {kind!r}; use inside_box, outside_box, inside_ball, outside_ball or expr")


def spec_from_config(cfg: Any, states: Mapping[str, sympy.Symbol], where: str = "spec",
                     budget: ExpressionBudget | None = None) -> Spec:
    """Parse the spec tree of a problem file (at most MAX_SPEC_DEPTH deep, MAX_SPEC_ATOMS atoms)."""
    return Spec(_node(cfg, states, where, budget, 1, [0]))


def _node(cfg: Any, states: Mapping[str, sympy.Symbol], where: str, budget: ExpressionBudget | None,
          depth: int, atoms: list[int]) -> SpecNode:
    if depth > MAX_SPEC_DEPTH:
        raise ProblemError(
            f"{shorten_path(where)}: the spec nests deeper than the limit of {MAX_SPEC_DEPTH} levels of "
            "all/any/always/... (MAX_SPEC_DEPTH)"
        )
    if not isinstance(cfg, Mapping) or len(cfg) != 1:
        raise ProblemError(f"{where}: expected exactly one of always, eventually, final, all, any")
    (key, body), = cfg.items()
    if key in TEMPORAL_KINDS:
        atoms[0] += 1
        if atoms[0] > MAX_SPEC_ATOMS:
            raise ProblemError(f"{where}: the spec has more than the limit of {MAX_SPEC_ATOMS} temporal atoms (MAX_SPEC_ATOMS)")
        return Atom(kind=key, predicate=predicate_from_config(body, states, f"{where}.{key}", budget))
    if key in ("all", "any"):
        if not isinstance(body, list) or not body:
            raise ProblemError(f"{where}.{key}: expected a non-empty list")
        if len(body) > MAX_SPEC_ATOMS:
            raise ProblemError(
                f"{where}.{key}: {len(body):,} parts exceed the limit of {MAX_SPEC_ATOMS} temporal atoms (MAX_SPEC_ATOMS)"
            )
        children = [_node(c, states, f"{where}.{key}[{i}]", budget, depth + 1, atoms) for i, c in enumerate(body)]
        return Combination(op=key, children=children)
    raise ProblemError(f"{where}: unknown key {str(key)[:40]!r}; use always, eventually, final, all or any")
