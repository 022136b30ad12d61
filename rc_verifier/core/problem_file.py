"""Declarative problem files (YAML): users add systems without writing engine code.

The format is documented in the README; the built-in problems in ``problems/*.yaml``
use it too. A Python module that exposes ``PROBLEM`` (a Problem) or ``problem()`` also works.

A problem file may come from anyone, so reading one is bounded before any key is looked
at: the file size, YAML aliases (a "billion laughs" bomb expands a kilobyte into gigabytes)
and anchors, duplicate keys (the last one would silently win), nesting depth, the number of
values, and non-finite numbers anywhere (``.inf``, ``.nan``, ``1.0e+400``). Each refusal is
one line naming the line or key path and the limit.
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
from .expressions import ExpressionBudget, make_symbols, parse_expression, shorten, shorten_path
from .problem import MAX_INPUTS, MAX_PARAMS, MAX_STATES, MODES, Box, Problem, Transform
from .spec import spec_from_config

KNOWN_KEYS = {
    "name", "description", "states", "initial", "inputs", "params", "dynamics", "dt", "horizon",
    "spec", "eps", "mode", "transform", "plot", "notes",
}

#: largest problem file read, in bytes (the built-ins are under 2 KB; a 10,000-node
#: expression for each of a few states fits easily)
MAX_FILE_BYTES = 1 << 20
#: deepest nesting of mappings and lists (a spec at MAX_SPEC_DEPTH needs about twice that);
#: PyYAML composes recursively, so this also keeps it far from Python's recursion limit
MAX_CONFIG_DEPTH = 100
#: most values (mappings, lists, scalars) in one problem configuration, counting a shared
#: object at each place it is used (so a mapping built with shared references is bounded too)
MAX_CONFIG_NODES = 100_000


class _StrictLoader(yaml.SafeLoader):
    """yaml.SafeLoader that refuses aliases, anchors, duplicate keys and deep nesting.

    Aliases and anchors are refused while composing, so a bomb never expands; duplicate
    keys while constructing, before problem_from_config looks at any key.
    """

    def __init__(self, stream: str) -> None:
        super().__init__(stream)
        self._depth = 0

    @staticmethod
    def _refuse(mark: Any, reason: str) -> ProblemError:
        line = f"line {mark.line + 1}: " if mark is not None else ""
        return ProblemError(f"{line}{reason}")

    def compose_node(self, parent: Any, index: Any) -> Any:
        event = self.peek_event()
        if isinstance(event, yaml.AliasEvent):
            raise self._refuse(event.start_mark, f"YAML alias *{shorten(str(event.anchor), 40)} is not allowed in a "
                                                 "problem file (aliases can expand a small file into gigabytes)")
        anchor = getattr(event, "anchor", None)
        if anchor is not None:
            raise self._refuse(event.start_mark, f"YAML anchor &{shorten(str(anchor), 40)} is not allowed in a "
                                                 "problem file (anchors and aliases can expand a small file into gigabytes)")
        self._depth += 1
        try:
            if self._depth > MAX_CONFIG_DEPTH:
                raise self._refuse(event.start_mark, f"the YAML nests deeper than the limit of {MAX_CONFIG_DEPTH} "
                                                     "levels (MAX_CONFIG_DEPTH)")
            return super().compose_node(parent, index)
        finally:
            self._depth -= 1

    def construct_mapping(self, node: Any, deep: bool = False) -> Any:
        seen: dict[Any, int] = {}
        if isinstance(node, yaml.MappingNode):
            for key_node, _ in node.value:
                if key_node.tag == "tag:yaml.org,2002:merge":
                    continue
                key = self.construct_object(key_node, deep=True)
                try:
                    first = seen.get(key)
                except TypeError:
                    raise self._refuse(key_node.start_mark, "a mapping key must be a plain value") from None
                if first is not None:
                    raise self._refuse(key_node.start_mark,
                                       f"duplicate key {shorten(repr(key), 60)} (first given on line {first})")
                seen[key] = key_node.start_mark.line + 1
        return super().construct_mapping(node, deep)


def load_yaml_text(text: str, source: str) -> Any:
    """Parse problem-file YAML with _StrictLoader; every refusal is one ProblemError naming ``source``."""
    if len(text) > MAX_FILE_BYTES:
        raise ProblemError(f"{source}: {len(text):,} characters exceed the limit of {MAX_FILE_BYTES:,} (MAX_FILE_BYTES)")
    try:
        return yaml.load(text, Loader=_StrictLoader)  # a SafeLoader subclass: no tags that run code
    except ProblemError as exc:
        raise ProblemError(f"{source}: {exc}") from None
    except RecursionError:  # a safety net: MAX_CONFIG_DEPTH keeps the composer far from the limit
        raise ProblemError(f"{source}: the YAML nests too deeply") from None
    except (yaml.YAMLError, UnicodeDecodeError, ValueError) as exc:
        first = str(exc).splitlines()[0] if str(exc) else type(exc).__name__
        raise ProblemError(f"{source}: not valid YAML: {first}") from None


def check_config(cfg: Any) -> None:
    """Walk a configuration (explicit stack): bounded depth and size, only finite numbers.

    Run on every configuration, from a file or not (a recorded bag, a Python module), before
    any key is interpreted; errors name the key path.
    """
    stack: list[tuple[Any, str, int]] = [(cfg, "", 0)]
    count = 0
    while stack:
        value, path, depth = stack.pop()
        count += 1
        if count > MAX_CONFIG_NODES:
            raise ProblemError(f"the configuration holds more than the limit of {MAX_CONFIG_NODES:,} values "
                               "(MAX_CONFIG_NODES)")
        if depth > MAX_CONFIG_DEPTH:
            raise ProblemError(f"{shorten_path(path)}: nests deeper than the limit of {MAX_CONFIG_DEPTH} levels "
                               "(MAX_CONFIG_DEPTH)")
        where = shorten_path(path) or "the top level"
        if isinstance(value, bool):
            continue
        if isinstance(value, float) and not math.isfinite(value):
            raise ProblemError(f"{where}: {value} is not a finite number (refused anywhere in a problem file)")
        if isinstance(value, int) and abs(value) > 1.7976931348623157e308:
            raise ProblemError(f"{where}: {shorten(str(value), 20)} overflows a double")
        if isinstance(value, Mapping):
            items = [(v, f"{path}.{shorten(str(k), 40)}" if path else shorten(str(k), 40)) for k, v in value.items()]
        elif isinstance(value, (list, tuple)):
            items = [(v, f"{path}[{i}]") for i, v in enumerate(value)]
        else:
            continue
        if count + len(items) > MAX_CONFIG_NODES:
            raise ProblemError(f"{where}: the configuration holds more than the limit of {MAX_CONFIG_NODES:,} values "
                               "(MAX_CONFIG_NODES)")
        stack.extend((v, p, depth + 1) for v, p in reversed(items))


def _number(value: Any, where: str) -> float:
    if isinstance(value, bool) or not isinstance(value, (int, float)):
        raise ProblemError(f"{where}: expected a number, got {shorten(repr(value))}")
    try:
        number = float(value)
    except OverflowError:
        raise ProblemError(f"{where}: {shorten(str(value), 20)} is not finite (overflows a double)") from None
    if not math.isfinite(number):
        raise ProblemError(f"{where}: {value} is not finite")
    return number


def _interval(value: Any, where: str) -> tuple[float, float]:
    if isinstance(value, (list, tuple)):
        if len(value) != 2:
            raise ProblemError(f"{where}: expected [lower, upper], got {shorten(repr(value))}")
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
    try:
        check_config(cfg)
    except ProblemError as exc:
        raise ProblemError(f"{source}: {exc}") from None
    unknown = [k for k in cfg if k not in KNOWN_KEYS]
    if unknown:
        names = sorted(shorten(repr(k), 40) if not isinstance(k, str) else repr(shorten(k, 40)) for k in unknown)
        raise ProblemError(f"{source}: unknown keys [{', '.join(names[:10])}]; known: {sorted(KNOWN_KEYS)}")
    try:
        return _build(cfg, source)
    except ProblemError as exc:
        raise ProblemError(f"{source}: {exc}") from None


def _build(cfg: Mapping[str, Any], source: str) -> Problem:
    name = cfg.get("name") or Path(source).stem
    states_cfg = _mapping(cfg, "states")
    if not states_cfg:
        raise ProblemError("states: at least one state is required")
    inputs_cfg = _mapping(cfg, "inputs", required=False)
    params_cfg = _mapping(cfg, "params", required=False)
    for key, given, limit, label in (("states", states_cfg, MAX_STATES, "MAX_STATES"),
                                     ("inputs", inputs_cfg, MAX_INPUTS, "MAX_INPUTS"),
                                     ("params", params_cfg, MAX_PARAMS, "MAX_PARAMS")):
        if len(given) > limit:
            raise ProblemError(f"{key}: {len(given)} entries exceed the limit of {limit} ({label})")
    states = make_symbols(states_cfg, "state")
    inputs = make_symbols(inputs_cfg, "input")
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
    budget = ExpressionBudget()
    rhs = tuple(parse_expression(dyn_cfg[k], symbols, f"dynamics.{k}", budget) for k in states_cfg)
    dynamics = SymbolicDynamics(tuple(states.values()), tuple(inputs.values()), tuple(params.values()), rhs)

    if "spec" not in cfg:
        raise ProblemError("missing required key 'spec'")
    spec = spec_from_config(cfg["spec"], states, budget=budget)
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
    """Load a YAML problem file (at most MAX_FILE_BYTES), or a Python module exposing PROBLEM or problem()."""
    p = Path(path)
    if not p.is_file():
        raise ProblemError(f"problem file {str(p)!r} does not exist")
    if p.suffix == ".py":
        return _load_python(p)
    try:
        with p.open("rb") as handle:
            data = handle.read(MAX_FILE_BYTES + 1)
    except OSError as exc:
        raise ProblemError(f"{p}: cannot read: {exc.strerror or exc}") from None
    if len(data) > MAX_FILE_BYTES:
        raise ProblemError(f"{p}: the file is larger than the limit of {MAX_FILE_BYTES:,} bytes (MAX_FILE_BYTES)")
    try:
        text = data.decode("utf-8")
    except UnicodeDecodeError as exc:
        raise ProblemError(f"{p}: not valid YAML: not UTF-8 text ({exc.reason} at byte {exc.start})") from None
    cfg = load_yaml_text(text, str(p))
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
        raise ProblemError(f"{path}: importing failed: {type(exc).__name__}: {shorten(str(exc))}") from None
    obj = getattr(module, "PROBLEM", None)
    if obj is None and callable(getattr(module, "problem", None)):
        try:
            obj = module.problem()
        except ProblemError as exc:
            raise ProblemError(f"{path}: problem(): {exc}") from None
        except Exception as exc:  # the user's code: report, do not crash
            raise ProblemError(f"{path}: problem() failed: {type(exc).__name__}: {shorten(str(exc))}") from None
    if isinstance(obj, Mapping):
        return problem_from_config(obj, str(path))
    if not isinstance(obj, Problem):
        raise ProblemError(f"{path}: expected PROBLEM (a Problem or a problem mapping) or problem()")
    return obj
