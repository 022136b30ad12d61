"""Constants of the spec's predicates over a box, the ε a problem without one gets, and the rounding of a suggested ε.

Shared by the uniform search (verify), the adaptive search and the falsifier, so that none of them
imports another's private helpers (the verify ↔ adaptive import cycle).
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np
import sympy

from .dynamics import SymbolicDynamics
from .errors import InputError
from .interval import IntervalFunction
from .problem import Box, Problem
from .spec import TIME, PredicateFn


@dataclass
class SpecConstants:
    """Predicate constants valid over one box: L_b, and each atom's sup |d/dt h(x(t), t)|."""

    predicates: list[PredicateFn]
    lipschitz: list[float]
    atom_rates: list[float]  # 0 for final atoms
    sources: list[str]
    time_rates: list[float] = field(default_factory=list)  # sup |∂h/∂time| per atom (0 for final atoms)

    @property
    def l_b(self) -> float:
        return max(self.lipschitz)


def spec_constants(problem: Problem, box: Box, rates: np.ndarray) -> SpecConstants:
    """Predicate Lipschitz constants over ``box`` × [0, D_T] (interval arithmetic where not analytic).

    Nothing is cached on the predicates: when trajectories leave X the constants are taken
    again over the box they reached.
    """
    states = problem.dynamics.states if isinstance(problem.dynamics, SymbolicDynamics) else None
    if states is None:
        states = tuple(sympy.Symbol(n, real=True) for n in problem.state_names)
    lo = np.concatenate([box.lower, [0.0]])
    hi = np.concatenate([box.upper, [problem.duration]])
    out = SpecConstants([], [], [], [], [])
    for atom in problem.spec.atoms:
        pred = atom.predicate
        lipschitz, time_rate = pred.lipschitz, pred.time_rate
        if lipschitz is None or time_rate is None:
            grads = [pred.expr.diff(s) for s in states]
            fn = IntervalFunction([*grads, pred.expr.diff(TIME)], (*states, TIME))
            glo, ghi = fn(lo[:, None], hi[:, None])
            mags = np.maximum(np.abs(glo[:, 0]), np.abs(ghi[:, 0]))
            if lipschitz is None:
                lipschitz = float(np.sum(mags[:-1]))  # ℓ1 norm of the gradient: dual of ‖·‖∞
            if time_rate is None:
                if pred.center_rates:
                    cfn = IntervalFunction(list(pred.center_rates), (TIME,))
                    clo, chi = cfn(np.array([[0.0]]), np.array([[problem.duration]]))
                    time_rate = pred.rate_scale * float(np.max(np.maximum(np.abs(clo), np.abs(chi))))
                else:
                    time_rate = float(mags[-1])
            if not (math.isfinite(lipschitz) and math.isfinite(time_rate)):
                raise InputError(f"spec {pred.label}: its Lipschitz constant is unbounded over the state box")
        source = pred.lipschitz_source if pred.lipschitz is not None else f"interval arithmetic over {box.to_list()}"
        out.predicates.append(pred.compile(states))
        out.lipschitz.append(max(float(lipschitz), 1e-300))
        out.sources.append(source)
        coords = pred.coords(states)
        if atom.kind == "final":
            out.atom_rates.append(0.0)
            out.time_rates.append(0.0)
        else:
            state_rate = float(np.max(rates[coords])) if coords else 0.0
            out.atom_rates.append(float(lipschitz) * state_rate + float(time_rate))
            out.time_rates.append(float(time_rate))
    return out


def round_down(value: float, digits: int = 2) -> float:
    """Round down to ``digits`` significant digits (a suggested ε must stay below the chain's g)."""
    if value <= 0 or not math.isfinite(value):
        return value
    exponent = math.floor(math.log10(value)) - digits + 1
    scale = 10.0**exponent
    rounded = math.floor(value / scale) * scale
    return rounded if rounded <= value else rounded - scale


#: ε a problem that names none gets, as a share of its spec's scale (:func:`spec_scale`): the ε-relaxed
#: methods (uniform, adaptive) then resolve margins down to 10 % of it; reach and the probe do not use ε
EPS_SHARE = 0.1


def spec_scale(problem: Problem) -> float | None:
    """The least, over the spec's predicates, of sup h over X × [0, D_T]: how deep inside a predicate a state can be.

    For ``|x| ≤ c`` this is c, for a ball its radius. An upper bound by interval arithmetic (never too small);
    None where no predicate has a finite positive bound.
    """
    states = problem.dynamics.states if isinstance(problem.dynamics, SymbolicDynamics) else None
    if states is None:
        states = tuple(sympy.Symbol(n, real=True) for n in problem.state_names)
    lo = np.concatenate([problem.state_box.lower, [0.0]])[:, None]
    hi = np.concatenate([problem.state_box.upper, [problem.duration]])[:, None]
    sups: list[float] = []
    for atom in problem.spec.atoms:
        try:
            _, top = IntervalFunction([atom.predicate.expr], (*states, TIME))(lo, hi)
        except Exception:  # an expression interval arithmetic cannot bound gives no scale, not an error
            continue
        value = float(top[0, 0])
        if math.isfinite(value) and value > 0:
            sups.append(value)
    return min(sups) if sups else None


def default_eps(problem: Problem) -> tuple[float, str]:
    """The ε of a run that names none, and where it comes from: the problem's own, else EPS_SHARE (10 %) of its spec's scale."""
    if problem.default_eps is not None:
        return float(problem.default_eps), "the problem's"
    scale = spec_scale(problem)
    if scale is None:
        return EPS_SHARE, f"none given, so {EPS_SHARE:g}: the spec's scale over X could not be bounded; only the uniform and adaptive searches use ε"
    eps = round_down(EPS_SHARE * scale)
    return eps, (f"none given, so {EPS_SHARE:.0%} of the spec's scale {scale:.6g} (its predicates' least largest value over X), "
                 "rounded down; only the uniform and adaptive searches use ε")
