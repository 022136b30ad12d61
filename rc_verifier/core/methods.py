"""The methods ``verify()`` can run, each a small frozen object carrying its own options (as solve_ivp's ``method=``).

``verify(problem, eps, method="auto")`` takes a name with every option at its default, or an object:
``Uniform(search="grid", bound="lognorm")``, ``Adaptive(metric="lyapunov")``, ``Reach(max_step=0.125)``,
``Auto(budget=1e6)``. Run controls that every method honours (time_limit, cancel, progress, notice)
stay keyword arguments of ``verify()``. :func:`resolve` maps the flat keywords of the old API onto
these objects, with a DeprecationWarning where a keyword conflicts with the object or belongs to
another method.
"""

from __future__ import annotations

import math
import os
import sys
import warnings
from collections.abc import Iterator, Mapping
from dataclasses import dataclass, field, fields
from types import FrameType
from typing import Any, ClassVar, Union

from .errors import InputError

#: the work budget in integrated segments when none is given (uniform, adaptive, auto)
DEFAULT_BUDGET = 2.0e7
#: the share of ε reserved for the numerics (integration error, sampled spec checks)
DEFAULT_RESERVE = 0.1
#: most RK steps per segment any method takes (finer steps would not pay off in the margin)
MAX_STEPS = 8192

#: method names, in the order the docs list them
METHODS = ("auto", "uniform", "adaptive", "reach")
#: the uniform method's searches: tree (§3.1) or the state-space grid (§3.2); None/"" = the problem's default
SEARCHES = ("tree", "grid")
#: the uniform method's growth bounds: the paper's Lipschitz constant, the one-sided logarithmic norm, the cheaper
BOUNDS = ("norm", "lognorm", "auto")
#: old names of a bound
BOUND_ALIASES = {"paper": "norm"}
#: the adaptive search's norms
METRICS = ("auto", "identity", "scaled", "lyapunov")
#: old ``mode`` values that name a method rather than a search
MODE_METHODS = ("adaptive", "reach", "auto")
#: the method run when none is named (verify(), the CLI, the node, the action, replay): it decides where any method can
DEFAULT_METHOD = "auto"


def deprecated(text: str) -> None:
    """One line, once per call site (the caller's first frame outside the engine): the old spelling still works."""
    frame: FrameType | None = sys._getframe(1)
    level = 2  # stacklevel 2: the caller of deprecated()
    while frame is not None and _in_engine(frame):
        level, frame = level + 1, frame.f_back
    warnings.warn(text, DeprecationWarning, stacklevel=level)


_ENGINE = os.path.dirname(os.path.abspath(__file__))


def _in_engine(frame: FrameType) -> bool:
    """A frame of the engine, or a dataclass's generated __init__ (file "<string>") called by it."""
    name = frame.f_code.co_filename
    return name.startswith(_ENGINE) or (name.startswith("<") and frame.f_code.co_name == "__init__")


def _budget(value: Any, what: str = "budget") -> float:
    if isinstance(value, bool) or not isinstance(value, (int, float)) or not value > 0 or math.isnan(value):
        raise InputError(f"{what} must be a positive number of segments, got {value!r}")
    return float(value)


def bound_name(value: Any) -> Any:
    """``paper`` -> ``norm`` (with a deprecation notice); other names and GrowthBound objects unchanged."""
    if isinstance(value, str) and value in BOUND_ALIASES:
        deprecated(f"bound={value!r} is deprecated: use bound={BOUND_ALIASES[value]!r}")
        return BOUND_ALIASES[value]
    return value


@dataclass(frozen=True)
class Uniform:
    """The paper's search (§3) at the dispersions the RC inequality demands.

    ``search`` tree or grid (None: the problem's default), ``bound`` norm, lognorm or auto (the one
    predicting fewer segments), ``alpha_x``/``alpha_u`` dispersions (None: the cheapest admissible),
    ``transform`` a Transform, "auto" (searched, Theorem 3) or "identity", ``budget`` most segments,
    ``reserve`` the share of ε for the numerics, ``stop_at_first`` stop at the first genuine falsifier.
    """

    name: ClassVar[str] = "uniform"

    search: str | None = None
    bound: Any = "auto"  # a name of BOUNDS, or a GrowthBound
    alpha_x: float | None = None
    alpha_u: float | None = None
    transform: Any = "auto"  # a Transform, "auto", "identity" or None (identity)
    budget: float = DEFAULT_BUDGET
    reserve: float = DEFAULT_RESERVE
    stop_at_first: bool = True

    def __post_init__(self) -> None:
        object.__setattr__(self, "bound", bound_name(self.bound))
        if self.search not in (None, "", *SEARCHES):
            raise InputError(f"search must be one of {SEARCHES} (or None: the problem's default), got {self.search!r}")
        if isinstance(self.bound, str) and self.bound not in BOUNDS:
            raise InputError(f"bound must be one of {BOUNDS}, got {self.bound!r}")
        _budget(self.budget)
        if not (isinstance(self.reserve, (int, float)) and 0 < self.reserve < 1):
            raise InputError(f"reserve must be in (0, 1), got {self.reserve!r}")


@dataclass(frozen=True)
class Adaptive:
    """Local bounds and refinement (docs/adaptive.md): ``metric`` the norm deviations are measured in."""

    name: ClassVar[str] = "adaptive"

    metric: str = "auto"
    budget: float = DEFAULT_BUDGET
    stop_at_first: bool = True

    def __post_init__(self) -> None:
        if self.metric not in METRICS:
            raise InputError(f"metric must be one of {METRICS}, got {self.metric!r}")
        _budget(self.budget)


class Options(Mapping[str, Any]):
    """A read-only mapping of extra options, hashable where its values are (a frozen method stays a dict key)."""

    def __init__(self, items: Mapping[str, Any] | None = None) -> None:
        self._items = dict(items or {})

    def __getitem__(self, key: str) -> Any:
        return self._items[key]

    def __iter__(self) -> Iterator[str]:
        return iter(self._items)

    def __len__(self) -> int:
        return len(self._items)

    def __hash__(self) -> int:
        return hash(tuple(sorted(self._items.items())))

    def __eq__(self, other: object) -> bool:
        return isinstance(other, Mapping) and self._items == dict(other)

    def __repr__(self) -> str:
        return repr(self._items)


@dataclass(frozen=True)
class Reach:
    """Set-based reachability (docs/reach.md); None leaves an option at reach's default (core/reach DEFAULTS).

    ``budget`` is the most enclosure steps, all parts together (None: unlimited); ``extra`` passes
    further reach options by name.
    """

    name: ClassVar[str] = "reach"

    max_step: float | None = None  # largest time step (s)
    max_order: int | None = None  # generators per dimension kept by the order reduction
    max_parts: int | None = None  # most initial sub-boxes (splitting)
    max_halvings: int | None = None  # a step that cannot be validated is halved at most this often
    refine: int | None = None  # passes that tighten each step's box
    third: int | None = None  # 1: also bound the remainder by the third-order form and intersect (reach's default), 0: not
    budget: float | None = None
    extra: Mapping[str, Any] = field(default_factory=Options)

    def __post_init__(self) -> None:
        if not isinstance(self.extra, Mapping):
            raise InputError(f"reach extra options must be a mapping of option names to values, got {self.extra!r}")
        object.__setattr__(self, "extra", Options(self.extra))  # a copy: later changes to the caller's dict do not leak in
        if self.budget is not None:
            _budget(self.budget, "reach budget")

    def options(self) -> dict[str, Any]:
        """The options given (not None), as reach's keyword arguments."""
        named = {f.name: getattr(self, f.name) for f in fields(self) if f.name not in ("budget", "extra")}
        return {**{k: v for k, v in named.items() if v is not None}, **dict(self.extra)}

    @staticmethod
    def of(options: Mapping[str, Any] | None) -> Reach:
        """A Reach from the old ``reach_options`` dict."""
        known = {f.name for f in fields(Reach)} - {"budget", "extra"}
        given = dict(options or {})
        return Reach(**{k: v for k, v in given.items() if k in known}, extra={k: v for k, v in given.items() if k not in known})


@dataclass(frozen=True)
class Auto:
    """Probe, then the method that decides (core/auto.py); ``budget`` caps the uniform and adaptive attempts."""

    name: ClassVar[str] = "auto"

    budget: float = DEFAULT_BUDGET
    stop_at_first: bool = True

    def __post_init__(self) -> None:
        _budget(self.budget)


Method = Union[Uniform, Adaptive, Reach, Auto]  # noqa: UP007 (a runtime alias; py310 has | too, kept explicit)
_BY_NAME: dict[str, type] = {"uniform": Uniform, "adaptive": Adaptive, "reach": Reach, "auto": Auto}

#: the old flat keywords of verify(), and the method each belongs to
_OWNER = {
    "search": ("uniform",),
    "alpha_x": ("uniform",),
    "alpha_u": ("uniform",),
    "transform": ("uniform",),
    "bound": ("uniform",),
    "reserve": ("uniform",),
    "metric": ("adaptive",),
    "reach_options": ("reach",),
    "budget": ("uniform", "adaptive", "auto"),
    "stop_at_first": ("uniform", "adaptive", "auto"),
}


def default_for(flat: Mapping[str, Any]) -> str:
    """The method a call naming none runs: the one whose own options are given (as the CLI), else auto.

    Why not always auto: ``verify(p, eps, search="tree")`` or ``alpha_x=`` asks for the uniform search
    (those options mean nothing to the others), ``metric=`` for adaptive, ``reach_options=`` for reach.
    """
    given = {key for key, value in flat.items() if not (key == "search" and value in (None, ""))}
    for key_owner in ("uniform", "adaptive", "reach"):
        if any(_OWNER.get(key) == (key_owner,) for key in given):
            return key_owner
    return DEFAULT_METHOD


def resolve(method: str | Method | None, mode: str | None = None, **flat: Any) -> Method:
    """The method object for ``verify(method=..., mode=..., **flat)``; ``flat`` holds only the old keywords given.

    ``method`` None is :func:`default_for` the options given (auto when none names a method).
    ``mode`` tree/grid means Uniform with that search; adaptive/reach/auto names the method (both
    deprecated). A flat keyword of the chosen method sets that option (on a method object: only
    where it agrees, else the object's value stands, with a DeprecationWarning); one of another
    method is ignored, with a DeprecationWarning.
    """
    is_object = isinstance(method, (Uniform, Adaptive, Reach, Auto))
    if mode not in (None, ""):
        if mode in MODE_METHODS:
            deprecated(f"mode={mode!r} is deprecated: use method={mode!r}")
            if is_object and method.name != mode:  # type: ignore[union-attr]
                deprecated(f"mode={mode!r} conflicts with method {method.name!r}: mode is ignored")  # type: ignore[union-attr]
            elif not is_object:
                method = mode
        elif mode in SEARCHES:
            deprecated(f"mode={mode!r} is deprecated: use method=Uniform(search={mode!r})")
            if flat.get("search", mode) != mode:
                raise InputError(f"mode={mode!r} conflicts with search={flat['search']!r}")
            flat["search"] = mode
        else:
            raise InputError(f"mode must be one of {SEARCHES + MODE_METHODS}, got {mode!r}")
    if method is None:
        method = default_for(flat)
    if isinstance(method, str):
        if method not in _BY_NAME:
            raise InputError(f"method must be one of {METHODS}, got {method!r}")
        name, given = method, None
    elif isinstance(method, (Uniform, Adaptive, Reach, Auto)):
        name, given = method.name, method
    else:
        raise InputError(f"method must be a name of {METHODS} or a Uniform, Adaptive, Reach or Auto object, got {method!r}")
    options: dict[str, Any] = {}
    for key, value in flat.items():
        owners = _OWNER.get(key)
        if owners is None:
            raise InputError(f"unknown option {key!r}")
        if name not in owners:
            if not (key == "search" and value in (None, "")):
                deprecated(f"{key}= belongs to method {' or '.join(owners)}, not {name!r}: it is ignored")
            continue
        if key == "reach_options":
            options.update(Reach.of(value).options())
            continue
        options[key] = value
    if given is None:
        if name == "reach":
            return Reach.of(options)
        return _BY_NAME[name](**options)
    for key, value in options.items():
        current = getattr(given, key) if hasattr(given, key) else dict(getattr(given, "extra", {})).get(key)
        if key == "bound":
            value = bound_name(value)
        try:
            differs = bool(current != value)
        except (TypeError, ValueError):  # e.g. a Transform holding arrays
            differs = current is not value
        if differs:
            deprecated(f"{key}={value!r} conflicts with {given!r}: the method's {key}={current!r} is used")
    return given
