"""The run model shared by the node, its worker, the Verify action and the offline replay (no ROS imports).

Why one model: the node's parameters, the ``~/config`` JSON a bag records, the MCAP metadata and the
replay's reading of them must describe a run in the same words, else a replayed verdict is not the
node's. :class:`RunConfig` holds what a run is configured with (problem, ε, method and its search,
budget, the controller and disturbance defaults); :class:`~rc_verifier.inputs.Inputs` holds the last
messages. :meth:`RunConfig.to_json` is the one writer of ``~/config``, :meth:`RunConfig.from_json` its
one reader (schema 1 logs too), :func:`config_from_parameters` the one validation of the node's
parameters and :func:`accept` the one acceptance of an input (topic message, followed controller,
action goal, replayed message).

Vocabulary (docs/verdicts.md): ``method`` is auto | uniform | adaptive | reach ('' = the default: uniform
when a search is named, else the problem's own method if it names one, else auto); ``search`` is tree | grid,
an option of the uniform method only ('' = the problem's ``default_mode``, also inside auto's uniform
attempts). The old ``mode`` (tree | grid | adaptive | reach | auto) stays readable as an alias.
"""

from __future__ import annotations

import json
import math
import warnings
from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass, field, replace
from typing import Any

from rc_verifier.core.errors import RCVerifierError
from rc_verifier.core.methods import DEFAULT_BUDGET, DEFAULT_METHOD, METHODS
from rc_verifier.core.problem import MODES, Problem
from rc_verifier.inputs import InputFieldError, Inputs, bounds_from_msg, effective, params_from_msg

__all__ = [
    "CONFIG_SCHEMA",
    "DEFAULT_BUDGET",
    "METHOD_CHOICES",
    "MODE_CHOICES",
    "SEARCH_CHOICES",
    "ConfigError",
    "MessageFields",
    "RunConfig",
    "accept",
    "check_method",
    "check_mode",
    "check_search",
    "config_from_parameters",
    "method_of_mode",
]

#: version of the ~/config JSON: 1 had ``mode`` only; 2 adds ``method`` and ``search`` (and keeps ``mode``)
CONFIG_SCHEMA = 2
#: the methods a run may name besides '' (the problem's default)
METHOD_CHOICES: tuple[str, ...] = tuple(METHODS)
#: the uniform method's searches besides '' (the problem's default_mode)
SEARCH_CHOICES: tuple[str, ...] = tuple(MODES)
#: the deprecated ``mode`` values besides '': a search (then the method is uniform) or a method
MODE_CHOICES: tuple[str, ...] = (*MODES, "adaptive", "reach", "auto")


def default_method(problem: Problem, search: str = "") -> str:
    """The method '' stands for: uniform when a search is named, else the problem's own method, else auto.

    Why a problem's ``mode: tree|grid`` does not pin uniform: every built-in problem names a search (the
    uniform search's default); auto runs that search first on them (≤ 4 states) with the same verdict,
    and on larger models it must be free to prove with reach. A problem that names a method keeps it.
    """
    if search:
        return "uniform"
    own = getattr(problem, "default_method", "") or ""
    return str(own) if own in METHODS else DEFAULT_METHOD


class ConfigError(RCVerifierError):
    """A run setting (a node parameter, a recorded configuration) is invalid; the message names it."""


# ------------------------------------------------------------------------------------ vocabulary


def check_method(method: Any, what: str = "parameter method") -> str:
    """A method value, checked ('' = the problem's default); ConfigError names ``what``."""
    if method not in ("", *METHOD_CHOICES):
        raise ConfigError(f"{what}: must be '' (problem default) or one of {', '.join(METHOD_CHOICES)}, got {method!r}")
    return str(method)


def check_search(search: Any, what: str = "parameter search") -> str:
    """A search value, checked ('' = the problem's default_mode); ConfigError names ``what``."""
    if search not in ("", *SEARCH_CHOICES):
        raise ConfigError(f"{what}: must be '' (problem default) or one of {', '.join(SEARCH_CHOICES)}, got {search!r}")
    return str(search)


def check_mode(mode: Any, what: str = "parameter mode") -> str:
    """A deprecated ``mode`` value, checked; ConfigError names ``what``."""
    if mode not in ("", *MODE_CHOICES):
        raise ConfigError(f"{what}: must be '' (problem default) or one of {', '.join(MODE_CHOICES)}, got {mode!r}")
    return str(mode)


def method_of_mode(mode: str) -> tuple[str, str]:
    """The (method, search) an old ``mode`` stands for: tree/grid -> uniform + that search, else that method."""
    if not mode:
        return "", ""
    if mode in MODES:
        return "uniform", mode
    return mode, ""


def merge_mode(method: str, search: str, mode: str, what: str = "parameter mode") -> tuple[str, str]:
    """(method, search) with the deprecated ``mode`` folded in; ConfigError when they say different things.

    Why refuse a conflict instead of picking one: a launch file with ``mode: grid`` and ``method: adaptive``
    has no single meaning, and guessing would verify something the user did not ask for.
    """
    m_method, m_search = method_of_mode(check_mode(mode, what))
    if not mode:
        return method, search
    if method and method != m_method:
        raise ConfigError(f"{what} (deprecated) is {mode!r}, which means method {m_method!r}, but method is {method!r}; set only method")
    if search and m_search and search != m_search:
        raise ConfigError(f"{what} (deprecated) is {mode!r} but search is {search!r}; set only search")
    return m_method, search or m_search


# ------------------------------------------------------------------------------------------ model


@dataclass(frozen=True)
class RunConfig:
    """What a run is configured with; with the last :class:`Inputs` it determines the run (see :func:`effective`)."""

    problem: Problem
    eps: float
    method: str = ""  # '' = default_method(problem, search): uniform with a search, else the problem's, else auto
    search: str = ""  # uniform only: '' = the problem's default_mode
    budget: float = DEFAULT_BUDGET
    params: dict[str, float] = field(default_factory=dict)  # controller defaults (a subset of the problem's parameters)
    bounds: dict[str, tuple[float, float]] = field(default_factory=dict)  # disturbance defaults

    def __post_init__(self) -> None:
        check_method(self.method, "method")
        check_search(self.search, "search")
        if self.search and self.method not in ("", "uniform"):
            raise ConfigError(f"search {self.search!r} belongs to the uniform method, not to method {self.method!r}")

    @classmethod
    def from_mode(
        cls,
        problem: Problem,
        eps: float,
        mode: str = "",
        budget: float = DEFAULT_BUDGET,
        params: Mapping[str, float] | None = None,
        bounds: Mapping[str, tuple[float, float]] | None = None,
    ) -> RunConfig:
        """A configuration from the old positional shape (problem, eps, mode, budget, params, bounds)."""
        method, search = method_of_mode(check_mode(mode, "mode"))
        return cls(problem, float(eps), method, search, float(budget), dict(params or {}), dict(bounds or {}))

    @property
    def run_method(self) -> str:
        """The method the engine runs: '' resolved by :func:`default_method`."""
        return self.method or default_method(self.problem, self.search)

    @property
    def run_search(self) -> str:
        """The uniform search the engine runs ('' for other methods): '' resolved to the problem's default_mode."""
        return (self.search or self.problem.default_mode) if self.run_method == "uniform" else ""

    @property
    def legacy_mode(self) -> str:
        """The old ``mode`` string of this configuration (for the ``mode`` key old readers of logs expect)."""
        return self.run_search if self.run_method == "uniform" else self.run_method

    @property
    def mode(self) -> str:
        """Deprecated: the old ``mode`` string; use ``method`` and ``search``."""
        warnings.warn("RunConfig.mode is deprecated; use method and search", DeprecationWarning, stacklevel=2)
        return self.legacy_mode

    def replace(self, **changes: Any) -> RunConfig:
        return replace(self, **changes)

    def method_object(self) -> Any:
        """The ``verify(method=...)`` object of this configuration: its method with its search and budget."""
        from rc_verifier.core import methods

        if self.run_method == "uniform":
            return methods.Uniform(search=self.run_search, budget=self.budget)
        if self.run_method == "adaptive":
            return methods.Adaptive(budget=self.budget)
        if self.run_method == "auto":
            return methods.Auto(budget=self.budget)
        return methods.Reach()  # reach has no segment budget (its own step limits bound it)

    # ------------------------------------------------------------------------------- ~/config

    def to_json(self, *, node: str = "", next_run_id: int | None, reason: str, starts_run: bool) -> str:
        """The ``~/config`` JSON; ``next_run_id`` is the run id of the first run under it, ``starts_run`` whether one follows.

        Keys are not sorted: the problem file's order of states and inputs is part of the problem.
        """
        names = list(self.bounds)
        return json.dumps(
            {
                "schema_version": CONFIG_SCHEMA,
                "node": node,
                "problem": self.problem.name,
                "eps": self.eps,
                "method": self.run_method,
                "search": self.run_search,
                "mode": self.legacy_mode,  # schema 1 readers
                "budget": self.budget,
                "controller": {"names": list(self.params), "values": [float(v) for v in self.params.values()]},
                "disturbance": {
                    "names": names,
                    "lower": [float(self.bounds[n][0]) for n in names],
                    "upper": [float(self.bounds[n][1]) for n in names],
                },
                "problem_config": self.problem.config,
                "next_run_id": next_run_id,
                "reason": reason,
                "starts_run": starts_run,
            },
            default=str,
        )

    @classmethod
    def from_json(cls, text: str, lookup: ProblemLookup | None = None) -> tuple[RunConfig, dict[str, Any]]:
        """A ``~/config`` JSON (schema 1 or 2) as a RunConfig and its provenance; ConfigError says what is wrong.

        ``lookup(name, problem_config)`` gives the problem (default: the recorded definition if there is one,
        else the registered problem). Provenance: schema_version, node, reason, next_run_id (None if absent),
        starts_run (default true).
        """
        find = lookup or _default_lookup
        try:
            data = json.loads(text)
            if not isinstance(data, dict):
                raise TypeError(f"a JSON {type(data).__name__}, not an object")
            problem = find(str(data["problem"]), data.get("problem_config"))
            method, search = str(data.get("method") or ""), str(data.get("search") or "")
            if "method" not in data:  # schema 1
                method, search = method_of_mode(check_mode(str(data.get("mode") or ""), "mode"))
            check_method(method, "method")
            check_search(search if method in ("", "uniform") else "", "search")
            if method not in ("", "uniform"):
                search = ""
            ctrl, dist = data.get("controller") or {}, data.get("disturbance") or {}
            params, bounds = _defaults(
                problem, ctrl.get("names", []), ctrl.get("values", []), dist.get("names", []), dist.get("lower", []), dist.get("upper", [])
            )
            config = cls(problem, float(data["eps"]), method, search, float(data.get("budget", DEFAULT_BUDGET)), params, bounds)
            nxt = data.get("next_run_id")
            provenance = {
                "schema_version": int(data.get("schema_version", 1)),
                "node": str(data.get("node", "")),
                "reason": str(data.get("reason", "")),
                "next_run_id": int(nxt) if nxt is not None else None,
                "starts_run": bool(data.get("starts_run", True)),
            }
        except RCVerifierError:
            raise
        except (ValueError, KeyError, TypeError, AttributeError) as exc:
            raise ConfigError(f"not an rc_verifier configuration (JSON with problem, eps, ...): {type(exc).__name__}: {exc}") from None
        return config, provenance

    # ------------------------------------------------------------------------------- metadata

    def metadata(self, inputs: Inputs | None = None, *, next_run_id: int) -> dict[str, str]:
        """The MCAP ``rc_verifier.problem`` metadata record: this configuration with the inputs in effect.

        Its params/bounds are the effective values (defaults overridden by ``inputs``), as the node has
        always written them; replay reads them as defaults when a log has no ~/config.
        """
        params, names, lower, upper = effective(self, inputs or Inputs())
        return {
            "problem": self.problem.name,
            "config": json.dumps(self.problem.config or {}, default=str),
            "eps": repr(float(self.eps)),
            "method": self.run_method,
            "search": self.run_search,
            "mode": self.legacy_mode,
            "budget": repr(float(self.budget)),
            "params": json.dumps({k: float(v) for k, v in params.items()}),
            "input_names": json.dumps(names),
            "input_lower": json.dumps(lower),
            "input_upper": json.dumps(upper),
            "next_run_id": str(next_run_id),
        }


#: finds a problem by name and, when a log recorded it, its definition (a problem file's mapping)
ProblemLookup = Callable[[str, Mapping[str, Any] | None], Problem]


def _default_lookup(name: str, problem_config: Mapping[str, Any] | None) -> Problem:
    """The registered problem when the recorded definition is its own (or none was recorded), else the recorded one."""
    from rc_verifier.core.problem_file import problem_from_config
    from rc_verifier.core.registry import get_problem

    registered: Problem | None = None
    try:
        registered = get_problem(name)
    except RCVerifierError:
        if not problem_config:
            raise
    canonical = json.dumps(problem_config, sort_keys=True, default=str)
    if registered is not None and (not problem_config or json.dumps(registered.config, sort_keys=True, default=str) == canonical):
        return registered
    assert problem_config is not None
    return problem_from_config(dict(problem_config), f"the recorded problem {name!r}")


def _defaults(
    problem: Problem, names: Sequence[Any], values: Sequence[Any], d_names: Sequence[Any], lower: Sequence[Any], upper: Sequence[Any]
) -> tuple[dict[str, float], dict[str, tuple[float, float]]]:
    """Recorded controller/disturbance defaults; names the problem does not have are a ConfigError."""
    params = dict(zip([str(n) for n in names], [float(v) for v in values]))
    bounds = {str(n): (float(lo), float(hi)) for n, lo, hi in zip(d_names, lower, upper)}
    unknown = [n for n in params if n not in problem.params] + [n for n in bounds if n not in problem.input_names]
    if unknown:
        raise ConfigError(f"the recorded defaults name {unknown}, which problem {problem.name!r} does not have")
    return params, bounds


# ------------------------------------------------------------------------------------- parameters


def _finite_positive(name: str, value: Any) -> float:
    try:
        number = float(value)
    except (TypeError, ValueError):
        raise ConfigError(f"parameter {name}: {value!r} is not a number") from None
    if not (math.isfinite(number) and number > 0):
        raise ConfigError(f"parameter {name}: must be a finite number > 0, got {value!r}")
    return number


def config_from_parameters(values: Mapping[str, Any], lookup: Callable[[str], Problem] | None = None) -> RunConfig:
    """The node's run parameters (name -> value) as a RunConfig; ConfigError names the bad parameter.

    ``values`` has problem, eps, budget, controller.names/values, disturbance.names/lower/upper, and any of
    method, search and the deprecated mode (absent = ''). ``lookup`` finds a problem by name (default:
    the registry; the node puts its problem file first).
    """
    if lookup is None:
        from rc_verifier.core.registry import get_problem

        lookup = get_problem
    try:
        problem = lookup(values["problem"])
    except RCVerifierError as exc:
        raise ConfigError(f"parameter problem: {exc}") from None
    eps = _finite_positive("eps", values["eps"])
    method = check_method(values.get("method", ""))
    search = check_search(values.get("search", ""))
    method, search = merge_mode(method, search, values.get("mode", "") or "")
    if search and method not in ("", "uniform"):
        raise ConfigError(f"parameter search: {search!r} belongs to the uniform method, not to method {method!r}; set search to ''")
    budget = _finite_positive("budget", values["budget"])
    names, vals = list(values["controller.names"]), list(values["controller.values"])
    params: dict[str, float] = {}
    bounds: dict[str, tuple[float, float]] = {}
    try:
        if names or vals:
            params = params_from_msg(names, vals, list(problem.params), problem.name, what="controller")
        d_names, lower, upper = (list(values[f"disturbance.{k}"]) for k in ("names", "lower", "upper"))
        if d_names or lower or upper:
            declared = problem.declared_input_box
            assert declared is not None
            bounds = bounds_from_msg(
                d_names, lower, upper, list(problem.input_names), list(zip(declared.lower, declared.upper)), problem.name, what="disturbance"
            )
    except InputFieldError as exc:
        raise ConfigError(f"parameter {exc}") from None
    return RunConfig(problem, eps, method, search, budget, params, bounds)


# ------------------------------------------------------------------------------------------ inputs


@dataclass(frozen=True)
class MessageFields:
    """How a source of inputs names its fields in errors: ``ControllerParams.values[1] (kd)``."""

    params: str = "ControllerParams"
    param_fields: tuple[str, str] = ("names", "values")
    bounds: str = "DisturbanceBounds"
    bound_fields: tuple[str, str, str] = ("names", "lower", "upper")


#: the input topics' messages
TOPICS = MessageFields()
#: a Verify action goal's override fields
GOAL = MessageFields("Verify.Goal", ("param_names", "param_values"), "Verify.Goal", ("input_names", "input_lower", "input_upper"))


def accept(
    config: RunConfig,
    inputs: Inputs | None = None,
    *,
    param_names: Sequence[str] | None = None,
    param_values: Sequence[float] | None = None,
    input_names: Sequence[str] | None = None,
    lower: Sequence[float] | None = None,
    upper: Sequence[float] | None = None,
    params_at: tuple[int, int] = (0, 0),
    bounds_at: tuple[int, int] = (0, 0),
    fields: MessageFields = TOPICS,
    merge: bool = False,
    empty_params_ok: bool = False,
) -> Inputs:
    """The one acceptance of an input: validate it against ``config`` and return the Inputs it makes current.

    Parameters (given when ``param_names`` or ``param_values`` is not None) and bounds (``input_names``,
    ``lower``, ``upper``) are checked field by field (InputFieldError names the field, per ``fields``),
    then the run they make is checked by the engine's own rules (``with_params``, ``with_input_box``).
    A message replaces the previous one of its kind (each is a complete statement relative to the
    defaults); ``merge`` (a goal's overrides) updates it instead. ``params_at``/``bounds_at`` are the
    (seq, stamp ns) the new Inputs record for the part given. ``empty_params_ok``: no names and no values
    means "the defaults" (a followed controller without any of the gains) instead of an error.
    """
    current = inputs or Inputs()
    p = config.problem
    new = current
    if param_names is not None or param_values is not None:
        names, values = list(param_names or []), list(param_values or [])
        got: dict[str, float] = {}
        if names or values or not empty_params_ok:
            got = params_from_msg(names, values, list(p.params), p.name, what=fields.params, fields=fields.param_fields)
        params = {**current.params, **got} if merge else got
        new = replace(new, params=params, params_seq=params_at[0], params_stamp=params_at[1])
    if input_names is not None or lower is not None or upper is not None:
        declared = p.declared_input_box
        assert declared is not None
        got_bounds = bounds_from_msg(
            list(input_names or []),
            list(lower or []),
            list(upper or []),
            list(p.input_names),
            list(zip(declared.lower, declared.upper)),
            p.name,
            what=fields.bounds,
            fields=fields.bound_fields,
        )
        bounds = {**current.bounds, **got_bounds} if merge else got_bounds
        new = replace(new, bounds=bounds, bounds_seq=bounds_at[0], bounds_stamp=bounds_at[1])
    # the engine's own checks, of the part given only (each rebuilds the problem: milliseconds on the node's executor)
    run_params, box_names, box_lower, box_upper = effective(config, new)
    given_params = param_names is not None or param_values is not None
    given_bounds = input_names is not None or lower is not None or upper is not None
    if given_params == given_bounds:  # a goal with both or neither: the whole run
        p.with_params(run_params).with_input_box(box_lower, box_upper, box_names)
    elif given_params:
        p.with_params(run_params)
    else:
        p.with_input_box(box_lower, box_upper, box_names)
    return new
