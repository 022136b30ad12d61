"""Validation of ControllerParams / DisturbanceBounds contents, without ROS.

Shared by the node (through ``rc_verifier.ros.convert``, which re-exports these names) and the
offline replay (``rc_verifier.replay``, which must run where ROS is not installed), so that a bad
message is refused with the same words in both. Errors name the message field
(``ControllerParams.values[1] (kd)``) because that is what the sender must fix.
"""

from __future__ import annotations

import math
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field
from typing import Any, Protocol

from rc_verifier.core.errors import InputError
from rc_verifier.core.problem import Problem

NAN = math.nan


class InputFieldError(InputError):
    """A received message is unusable; ``field`` names the offending field, e.g. ``ControllerParams.values[0]``."""

    def __init__(self, field: str, text: str) -> None:
        super().__init__(f"{field}: {text}")
        self.field = field


def to_float(value: Any) -> float:
    """A number from ``VerificationResult.to_dict()``: it writes NaN/inf as strings and absent ones as None."""
    if value is None:
        return NAN
    if isinstance(value, str):
        try:
            return float(value)  # 'nan', 'inf', '-inf'
        except ValueError:
            return NAN
    try:
        return float(value)
    except (TypeError, ValueError):
        return NAN


# ----------------------------------------------------------------------------------------- messages


def _finite(field: str, value: Any) -> float:
    number = to_float(value)
    if not math.isfinite(number):
        raise InputFieldError(field, f"{value!r} is not a finite number")
    return number


def _quote(name: str, limit: int = 64) -> str:
    """repr of a received name, cut to ``limit`` characters: a status must not echo a megabyte back."""
    return repr(name) if len(name) <= limit else f"{name[:limit]!r}… ({len(name)} characters)"


def _check_names(field: str, names: Sequence[str], known: Sequence[str], kind: str, problem: str) -> None:
    seen: set[str] = set()
    for i, name in enumerate(names):
        where = f"{field}[{i}]"
        if not name:
            raise InputFieldError(where, "empty name")
        if name not in known:
            raise InputFieldError(where, f"unknown {kind} {_quote(name)} for problem {problem!r}; known: {', '.join(known)}")
        if name in seen:
            raise InputFieldError(where, f"{kind} {_quote(name)} appears twice")
        seen.add(name)


def params_from_msg(
    names: Sequence[str],
    values: Sequence[float],
    known: Sequence[str],
    problem: str,
    *,
    what: str = "ControllerParams",
    fields: tuple[str, str] = ("names", "values"),
) -> dict[str, float]:
    """ControllerParams (or a goal's param_names/param_values) -> {name: value}; raises InputFieldError."""
    nf, vf = (f"{what}.{f}" for f in fields)
    names, values = list(names), list(values)
    if not names and not values:
        raise InputFieldError(what, f"empty message (no {fields[0]}, no {fields[1]}): nothing to verify")
    if len(names) != len(values):
        raise InputFieldError(vf, f"{len(values)} values for {len(names)} names; they must have the same length")
    _check_names(nf, names, known, "parameter", problem)
    return {name: _finite(f"{vf}[{i}] ({name})", v) for i, (name, v) in enumerate(zip(names, values))}


def bounds_from_msg(
    names: Sequence[str],
    lower: Sequence[float],
    upper: Sequence[float],
    known: Sequence[str],
    declared: Sequence[tuple[float, float]],
    problem: str,
    *,
    what: str = "DisturbanceBounds",
    fields: tuple[str, str, str] = ("names", "lower", "upper"),
) -> dict[str, tuple[float, float]]:
    """DisturbanceBounds -> {input: (lower, upper)}, each inside the problem's declared box ``declared``."""
    nf, lf, uf = (f"{what}.{f}" for f in fields)
    names, lower, upper = list(names), list(lower), list(upper)
    if not names and not lower and not upper:
        raise InputFieldError(what, f"empty message (no {fields[0]}, no bounds): nothing to verify")
    if not (len(names) == len(lower) == len(upper)):
        field = lf if len(lower) != len(names) else uf
        raise InputFieldError(
            field, f"{len(names)} names but {len(lower)} lower and {len(upper)} upper bounds; they must have the same length"
        )
    _check_names(nf, names, known, "input", problem)
    out: dict[str, tuple[float, float]] = {}
    for i, name in enumerate(names):
        lo = _finite(f"{lf}[{i}] ({name})", lower[i])
        hi = _finite(f"{uf}[{i}] ({name})", upper[i])
        if lo > hi:
            raise InputFieldError(f"{lf}[{i}] ({name})", f"lower {lo:g} > upper {hi:g}")
        dlo, dhi = declared[list(known).index(name)]
        if lo < dlo:
            raise InputFieldError(
                f"{lf}[{i}] ({name})", f"{lo:g} leaves the declared box [{dlo:g}, {dhi:g}] of problem {problem!r}"
            )
        if hi > dhi:
            raise InputFieldError(
                f"{uf}[{i}] ({name})", f"{hi:g} leaves the declared box [{dlo:g}, {dhi:g}] of problem {problem!r}"
            )
        out[name] = (lo, hi)
    return out


@dataclass(frozen=True)
class Inputs:
    """The last good ControllerParams / DisturbanceBounds (seq 0 and empty: none received yet)."""

    params: dict[str, float] = field(default_factory=dict)
    params_seq: int = 0
    params_stamp: int = 0  # ns
    bounds: dict[str, tuple[float, float]] = field(default_factory=dict)
    bounds_seq: int = 0
    bounds_stamp: int = 0


class RunDefaults(Protocol):
    """What a run configuration holds for :func:`effective` (runconfig.RunConfig, and the older shapes).

    Read-only properties: a frozen dataclass (RunConfig) satisfies them, plain attributes too.
    """

    @property
    def problem(self) -> Problem: ...

    @property
    def params(self) -> Mapping[str, float]: ...

    @property
    def bounds(self) -> Mapping[str, tuple[float, float]]: ...


def effective(config: RunDefaults, inputs: Inputs) -> tuple[dict[str, float], list[str], list[float], list[float]]:
    """Parameters and input box of a run: the problem's, overridden by the defaults, then by the last message.

    The one rule for the node and the replay, so that every verdict can be reproduced offline.
    """
    p = config.problem
    params = {**p.params, **config.params, **inputs.params}
    box = {name: (float(p.input_box.lower[i]), float(p.input_box.upper[i])) for i, name in enumerate(p.input_names)}
    box.update(config.bounds)
    box.update(inputs.bounds)
    names = list(p.input_names)
    return params, names, [box[n][0] for n in names], [box[n][1] for n in names]
