"""A Verify action goal as a run: the node's configuration and inputs, overridden by the goal's fields (no rclpy).

Why apart from the node: the goal's rules (an empty field keeps the node's value, another problem starts
from that problem's defaults, a bad field is an error naming it, ``mode`` is the deprecated alias of
method/search) are plain data handling, tested without an action server; the node only runs the goal.
"""

from __future__ import annotations

import math
from collections.abc import Callable
from typing import Any

from rc_verifier.core.errors import RCVerifierError
from rc_verifier.core.problem import Problem
from rc_verifier.core.spec_bounds import default_eps
from rc_verifier.inputs import InputFieldError, Inputs
from rc_verifier.runconfig import GOAL, ConfigError, RunConfig, accept, check_method, check_search, merge_mode

#: how the goal's fields are named in errors
FIELD = "Verify.Goal"


def goal_method(config: RunConfig, goal: Any) -> tuple[str, str]:
    """The (method, search) of a goal's run: the goal's method/search (or its deprecated mode), else the node's."""
    method = check_method(getattr(goal, "method", "") or "", f"{FIELD}.method")
    search = check_search(getattr(goal, "search", "") or "", f"{FIELD}.search")
    method, search = merge_mode(method, search, goal.mode or "", f"{FIELD}.mode")
    if not method and not search:
        return config.method, config.search
    # a search alone means the uniform method ('' with a search is uniform, as on the node), whatever the node runs
    run_method = method or ("" if search else config.method)
    if search and run_method not in ("", "uniform"):
        raise ConfigError(f"{FIELD}.search: {search!r} belongs to the uniform method, not to method {run_method!r}")
    if not search and run_method in ("", "uniform") and config.method in ("", "uniform"):
        search = config.search  # only the method named (uniform): the node's search stays
    return run_method, search


def goal_run(config: RunConfig, inputs: Inputs, goal: Any, lookup: Callable[[str], Problem]) -> tuple[RunConfig, Inputs]:
    """The configuration and inputs of a goal's run; InputFieldError/ConfigError name the goal's bad field.

    ``goal`` has the Verify goal's fields (problem, eps, method, search, mode, param_names/values,
    input_names/lower/upper); ``lookup`` finds a problem by name (the node's problem file first).
    """
    if goal.problem and goal.problem != config.problem.name:
        try:
            problem = lookup(goal.problem)
        except RCVerifierError as exc:
            raise InputFieldError(f"{FIELD}.problem", str(exc)) from None
        config = RunConfig(problem, default_eps(problem)[0], budget=config.budget)
        inputs = Inputs()
    if not (goal.eps <= 0) or math.isnan(goal.eps):  # NaN is not "<= 0": refuse it, do not default it
        if not math.isfinite(goal.eps):
            raise InputFieldError(f"{FIELD}.eps", f"{goal.eps!r} is not a finite number")
        config = config.replace(eps=float(goal.eps))
    method, search = goal_method(config, goal)
    if (method, search) != (config.method, config.search):
        config = config.replace(method=method, search=search)
    has_params = bool(len(goal.param_names) or len(goal.param_values))
    has_bounds = bool(len(goal.input_names) or len(goal.input_lower) or len(goal.input_upper))
    inputs = accept(
        config,
        inputs,
        param_names=list(goal.param_names) if has_params else None,
        param_values=list(goal.param_values) if has_params else None,
        input_names=list(goal.input_names) if has_bounds else None,
        lower=list(goal.input_lower) if has_bounds else None,
        upper=list(goal.input_upper) if has_bounds else None,
        fields=GOAL,
        merge=True,
    )
    return config, inputs
