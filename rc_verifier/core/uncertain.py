"""Swept parameters as uncertain constants: extra states with zero derivative.

A proof over the extended problem covers every parameter value in the box at once, because a
parameter is then just one more initial-state coordinate that never moves: each trajectory of the
extended system, restricted to the original states, is a trajectory of the original system at the
parameter value it started with (and the original spec does not mention the parameter). A genuine
witness of the extended problem therefore names, in its initial state, a parameter point at which
the original problem is falsified.

Only the problem file (``Problem.config``, JSON-able) is rewritten; the engine sees an ordinary problem.
"""

from __future__ import annotations

import copy
from collections.abc import Mapping, Sequence
from dataclasses import replace
from typing import Any

import numpy as np

from .errors import InputError, ProblemError
from .problem import Box, Problem
from .problem_file import problem_from_config


def _config(problem_or_config: Problem | Mapping[str, Any]) -> dict[str, Any]:
    if isinstance(problem_or_config, Problem):
        if problem_or_config.config is None:
            raise ProblemError(
                f"problem {problem_or_config.name!r} has no problem file (it was built in Python): a region needs its "
                "configuration to treat parameters as uncertain constants"
            )
        return copy.deepcopy(dict(problem_or_config.config))
    return copy.deepcopy(dict(problem_or_config))


def uncertain_config(problem_or_config: Problem | Mapping[str, Any], ranges: Mapping[str, Sequence[float]]) -> dict[str, Any]:
    """The problem file with each parameter in ``ranges`` moved to ``states`` (box = initial = its range, dynamics 0).

    The new states come after the original ones, in the order of ``ranges``; a ``transform.tx``
    gets a 1 for each. Unknown names, clashes and empty ranges raise InputError.
    """
    cfg = _config(problem_or_config)
    params = dict(cfg.get("params") or {})
    states = dict(cfg.get("states") or {})
    initial = dict(cfg.get("initial") or {})
    dynamics = dict(cfg.get("dynamics") or {})
    if not ranges:
        raise InputError("a region needs at least one swept parameter (--param NAME=LO:HI)")
    for name, bounds in ranges.items():
        if name not in params:
            raise InputError(f"unknown parameter {name!r}; known: {sorted(params)}")
        lo, hi = (float(b) for b in bounds)
        if not (np.isfinite(lo) and np.isfinite(hi)) or not lo < hi:
            raise InputError(f"parameter {name}: the range must be finite with lower < upper, got [{lo}, {hi}]")
        del params[name]
        states[name] = [lo, hi]
        initial[name] = [lo, hi]
        dynamics[name] = "0"
    cfg["params"] = params
    cfg["states"] = states
    cfg["initial"] = initial
    cfg["dynamics"] = dynamics
    transform = cfg.get("transform")
    if isinstance(transform, Mapping) and "tx" in transform:
        t = dict(transform)
        t["tx"] = list(t["tx"]) + [1.0] * len(ranges)
        cfg["transform"] = t
    return cfg


def uncertain_problem(problem_or_config: Problem | Mapping[str, Any], ranges: Mapping[str, Sequence[float]]) -> Problem:
    """The extended Problem (see uncertain_config); its name says which parameters are uncertain."""
    cfg = uncertain_config(problem_or_config, ranges)
    base = str(cfg.get("name", "problem"))
    return problem_from_config(cfg, f"{base} with uncertain {', '.join(ranges)}")


#: the state box X of a parameter state is its range widened by this fraction of its width on each
#: side: set-based enclosures of a constant are slightly wider than the constant's interval, and
#: would otherwise "leave X" at once; the parameter itself never leaves its initial interval
PARAM_PAD = 0.02


def restrict(extended: Problem, ranges: Mapping[str, Sequence[float]], pad: float = PARAM_PAD) -> Problem:
    """The extended problem with the parameter states' initial box narrowed to ``ranges``.

    Their state box X is the same range widened by ``pad`` of its width per side (X is where the
    engine's constants are taken; a wider X only makes them larger, never unsound). Shares the
    dynamics object, so a compiled kernel is built once per worker, not once per box.
    """
    lo_x, hi_x = extended.state_box.lower.copy(), extended.state_box.upper.copy()
    lo_i, hi_i = extended.initial_box.lower.copy(), extended.initial_box.upper.copy()
    for name, (lo, hi) in ranges.items():
        if name not in extended.state_names:
            raise InputError(f"parameter {name!r} is not an uncertain state of {extended.name!r}")
        i = extended.state_names.index(name)
        lo, hi = float(lo), float(hi)
        lo_i[i], hi_i[i] = lo, hi
        lo_x[i], hi_x[i] = lo - pad * (hi - lo), hi + pad * (hi - lo)
    return replace(extended, state_box=Box(lo_x, hi_x), initial_box=Box(lo_i, hi_i))


def parameter_point(extended: Problem, names: Sequence[str], initial_state: Sequence[float]) -> dict[str, float]:
    """The parameter values a witness of the extended problem starts with."""
    x0 = np.asarray(initial_state, dtype=float)
    return {name: float(x0[extended.state_names.index(name)]) for name in names}


__all__ = ["parameter_point", "restrict", "uncertain_config", "uncertain_problem"]
