"""Declarative problem files (YAML): users add systems without writing engine code.

The format is documented in the README; the built-in problems in ``problems/*.yaml``
use it too. A Python module that exposes ``PROBLEM`` (a Problem) or ``problem()`` also works.
"""

from __future__ import annotations

import copy
import importlib.util
import math
from collections.abc import Mapping
from pathlib import Path
from typing import Any

import sympy
import yaml

from .dynamics import SymbolicDynamics
from .errors import ProblemError
from .expressions import make_symbols, parse_expression
from .problem import MODES, Box, Problem, Transform
from .spec import spec_from_config

KNOWN_KEYS = {
    "name", "description", "states", "initial", "inputs", "params", "dynamics", "dt", "horizon",
    "spec", "eps", "mode", "transform", "plot", "notes",
}


def _number(value: Any, where: str) -> float:
    if isinstance(value, bool) or not isinstance(value, (int, float)):
        raise ProblemError(f"{where}: expected a number, got {value!r}")
    if not math.isfinite(value):
        raise ProblemError(f"{where}: {value} is not finite")
    return float(value)


def _interval(value: Any, where: str) -> tuple[float, float]:
    if isinstance(value, (list, tuple)):
        if len(value) != 2:
            raise ProblemError(f"{where}: expected [lower, upper], got {value!r}")
        lo, hi = _number(value[0], where), _number(value[1], where)
    else:
        lo = hi = _number(value, where)
    if lo > hi:
        raise ProblemError(f"{where}: lower {lo} > upper {hi}")
    return lo, hi


def _mapping(cfg: Mapping[str, Any], key: str, required: bool = True) -> Mapping[str, Any]:
    value = cfg.get(key)
    if value is None:
        if required:
            raise ProblemError(f"missing required key {key!r}")
        return {}
    if not isinstance(value, Mapping):
        raise ProblemError(f"{key}: expected a mapping of name: value")
    return value


def problem_from_config(cfg: Mapping[str, Any], source: str = "<config>") -> Problem:
    """Build a Problem from a parsed problem file; every error names the key."""
    if not isinstance(cfg, Mapping):
        raise ProblemError(f"{source}: a problem file must be a mapping")
    unknown = set(cfg) - KNOWN_KEYS
    if unknown:
        raise ProblemError(f"{source}: unknown keys {sorted(unknown)}; known: {sorted(KNOWN_KEYS)}")
    try:
        return _build(cfg, source)
    except ProblemError as exc:
        raise ProblemError(f"{source}: {exc}") from None


def _build(cfg: Mapping[str, Any], source: str) -> Problem:
    name = cfg.get("name") or Path(source).stem
    states_cfg = _mapping(cfg, "states")
    if not states_cfg:
        raise ProblemError("states: at least one state is required")
    states = make_symbols(states_cfg, "state")
    inputs_cfg = _mapping(cfg, "inputs", required=False)
    inputs = make_symbols(inputs_cfg, "input")
    params_cfg = _mapping(cfg, "params", required=False)
    params = make_symbols(params_cfg, "parameter")
    clash = (set(states) & set(inputs)) | (set(states) & set(params)) | (set(inputs) & set(params))
    if clash or "time" in states or "time" in inputs or "time" in params:
        raise ProblemError(f"names must be unique across states, inputs and parameters, and not 'time': {sorted(clash or {'time'})}")

    state_box = [_interval(v, f"states.{k}") for k, v in states_cfg.items()]
    init_cfg = _mapping(cfg, "initial")
    missing = [k for k in states_cfg if k not in init_cfg]
    extra = [k for k in init_cfg if k not in states_cfg]
    if missing or extra:
        raise ProblemError(f"initial: every state needs a value or [lower, upper] (missing {missing}, unknown {extra})")
    init_box = [_interval(init_cfg[k], f"initial.{k}") for k in states_cfg]
    declared_box, input_box = [], []
    for k, v in inputs_cfg.items():
        if isinstance(v, Mapping):
            unknown_keys = set(v) - {"range", "default"}
            if unknown_keys or "range" not in v:
                raise ProblemError(f"inputs.{k}: expected [lower, upper] or {{range: [lower, upper], default: [lower, upper]}}")
            envelope = _interval(v["range"], f"inputs.{k}.range")
            default = _interval(v.get("default", v["range"]), f"inputs.{k}.default")
            if default[0] < envelope[0] or default[1] > envelope[1]:
                raise ProblemError(f"inputs.{k}.default: {list(default)} leaves the range {list(envelope)}")
        else:
            envelope = default = _interval(v, f"inputs.{k}")
        declared_box.append(envelope)
        input_box.append(default)
    param_values = {k: _number(v, f"params.{k}") for k, v in params_cfg.items()}

    dyn_cfg = _mapping(cfg, "dynamics")
    missing = [k for k in states_cfg if k not in dyn_cfg]
    extra = [k for k in dyn_cfg if k not in states_cfg]
    if missing or extra:
        raise ProblemError(f"dynamics: one expression per state (missing {missing}, unknown {extra})")
    symbols: dict[str, sympy.Symbol] = {**states, **inputs, **params}
    rhs = tuple(parse_expression(dyn_cfg[k], symbols, f"dynamics.{k}") for k in states_cfg)
    dynamics = SymbolicDynamics(tuple(states.values()), tuple(inputs.values()), tuple(params.values()), rhs)

    if "spec" not in cfg:
        raise ProblemError("missing required key 'spec'")
    spec = spec_from_config(cfg["spec"], states)
    dt = _number(cfg.get("dt"), "dt")
    horizon = cfg.get("horizon")
    if isinstance(horizon, bool) or not isinstance(horizon, int):
        raise ProblemError(f"horizon: expected a positive integer number of segments K, got {horizon!r}")
    eps = cfg.get("eps")
    mode = cfg.get("mode", "grid")
    if mode not in MODES:
        raise ProblemError(f"mode: expected one of {MODES}, got {mode!r}")
    transform = None
    if "transform" in cfg:
        t = _mapping(cfg, "transform")
        unknown_t = set(t) - {"tx", "tu", "tc"}
        if unknown_t:
            raise ProblemError(f"transform: unknown keys {sorted(unknown_t)}; use tx, tu, tc")
        tx = t.get("tx", [1.0] * len(states))
        tu = t.get("tu", [1.0] * len(inputs))
        for key, values, count in (("tx", tx, len(states)), ("tu", tu, len(inputs))):
            if not isinstance(values, (list, tuple)) or len(values) != count:
                raise ProblemError(f"transform.{key}: expected a list of {count} positive numbers")
            for v in values:
                if _number(v, f"transform.{key}") <= 0:
                    raise ProblemError(f"transform.{key}: entries must be > 0, got {v}")
        tc = _number(t.get("tc", 1.0), "transform.tc")
        if tc <= 0:
            raise ProblemError(f"transform.tc: must be > 0, got {tc}")
        transform = Transform.of(tx, tu, tc, len(states), len(inputs))
    plot = cfg.get("plot")
    if plot is not None and (not isinstance(plot, (list, tuple)) or len(plot) != 2):
        raise ProblemError("plot: expected [x_state, y_state]")
    in_box = Box.of([a for a, _ in input_box], [b for _, b in input_box])
    envelope_box = Box.of([a for a, _ in declared_box], [b for _, b in declared_box])
    return Problem(
        name=str(name),
        description=str(cfg.get("description", "")).strip(),
        state_names=tuple(states),
        state_box=Box.of([a for a, _ in state_box], [b for _, b in state_box]),
        initial_box=Box.of([a for a, _ in init_box], [b for _, b in init_box]),
        input_names=tuple(inputs),
        input_box=in_box,
        declared_input_box=envelope_box,
        params=param_values,
        dynamics=dynamics,
        dt=dt,
        horizon=horizon,
        spec=spec,
        default_eps=None if eps is None else _number(eps, "eps"),
        default_mode=mode,
        transform=transform,
        plot_xy=(str(plot[0]), str(plot[1])) if plot is not None else None,
        notes=str(cfg.get("notes", "")).strip(),
        config=copy.deepcopy(dict(cfg)),
    )


def load_problem_file(path: str | Path) -> Problem:
    """Load a YAML problem file, or a Python module exposing PROBLEM or problem()."""
    p = Path(path)
    if not p.is_file():
        raise ProblemError(f"problem file {str(p)!r} does not exist")
    if p.suffix == ".py":
        return _load_python(p)
    try:
        cfg = yaml.safe_load(p.read_text(encoding="utf-8"))
    except (yaml.YAMLError, UnicodeDecodeError) as exc:
        first = str(exc).splitlines()[0] if str(exc) else type(exc).__name__
        raise ProblemError(f"{p}: not valid YAML: {first}") from None
    return problem_from_config(cfg, str(p))


def _load_python(path: Path) -> Problem:
    """A user's own module, named explicitly on the command line (never received over a topic)."""
    spec = importlib.util.spec_from_file_location(f"rc_verifier_user_{path.stem}", path)
    if spec is None or spec.loader is None:
        raise ProblemError(f"{path}: cannot load as a Python module")
    module = importlib.util.module_from_spec(spec)
    try:
        spec.loader.exec_module(module)
    except Exception as exc:  # the user's code: report, do not crash
        raise ProblemError(f"{path}: importing failed: {type(exc).__name__}: {exc}") from None
    obj = getattr(module, "PROBLEM", None)
    if obj is None and callable(getattr(module, "problem", None)):
        obj = module.problem()
    if isinstance(obj, Mapping):
        return problem_from_config(obj, str(path))
    if not isinstance(obj, Problem):
        raise ProblemError(f"{path}: expected PROBLEM (a Problem or a problem mapping) or problem()")
    return obj
