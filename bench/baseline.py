"""The same tree search written the way a user would without this project: solve_ivp per segment.

A plain Python loop over nodes and inputs, one ``scipy.integrate.solve_ivp`` call per
(node, input) segment on a scalar right-hand side (sympy → ``math`` lambdify, what one
would type by hand). Same initial samples, same input samples, same horizon, no pruning
(the engine prunes nothing on ``always``/``final`` specs either), and the spec sampled at
the engine's RK step instants, so robustness values are directly comparable.
"""

from __future__ import annotations

import math
import time
from dataclasses import dataclass
from typing import Any

import numpy as np
import sympy
from scipy.integrate import solve_ivp

from rc_verifier.core.dynamics import SymbolicDynamics
from rc_verifier.core.problem import Problem
from rc_verifier.core.spec import PredicateFn

#: tight enough that the baseline's own error is far below the 1e-6 the comparison allows
DOP853_TOL = {"rtol": 1e-10, "atol": 1e-12}


@dataclass
class BaselineResult:
    """What the loop found: segments integrated, least robust g, a verdict, and its cost."""

    method: str
    tolerances: dict[str, Any]
    segments: int
    min_g: float
    verdict: str
    wall_time: float
    rhs_evals: int


def scalar_rhs(problem: Problem) -> tuple[Any, list[float]]:
    """f(t, y, *u, *p) -> list, from the problem's sympy dynamics (``math`` functions)."""
    dyn = problem.dynamics
    if not isinstance(dyn, SymbolicDynamics):
        raise TypeError("the baseline needs symbolic dynamics")
    y = sympy.IndexedBase("y")
    subs = {s: y[i] for i, s in enumerate(dyn.states)}
    exprs = [e.subs(subs, simultaneous=True) for e in dyn.rhs]
    fn = sympy.lambdify((sympy.Symbol("t"), y, *dyn.inputs, *dyn.params), exprs, modules="math")
    pvals = [float(problem.params[str(p)]) for p in dyn.params]
    return fn, pvals


def tree_search(
    problem: Problem,
    predicates: list[PredicateFn],
    init_points: np.ndarray,
    input_points: np.ndarray,
    steps: int,
    eps: float,
    rc_holds: bool,
    method: str = "DOP853",
    tolerances: dict[str, Any] | None = None,
) -> BaselineResult:
    """Every chain of the tree, breadth first; returns the minimum of g over the leaves.

    ``rc_holds`` is λα_x + γα_u < σ for these dispersions (the user computes it by hand
    from the paper); the verdict is then the paper's: g < 0 falsified, g < ε inconclusive.
    """
    if any(atom.kind == "eventually" for atom in problem.spec.atoms):
        # the engine prunes chains whose `eventually` is already met; this loop would not
        raise ValueError("the baseline replays the full tree: only always/final specs explore the same chains")
    tolerances = dict(DOP853_TOL if tolerances is None and method == "DOP853" else tolerances or {})
    fn, pvals = scalar_rhs(problem)
    spec, dt, horizon = problem.spec, problem.dt, problem.horizon
    offsets = np.arange(1, steps + 1) * (dt / steps)
    started = time.perf_counter()
    evals = 0
    running0 = spec.initial_running(init_points.shape[1])
    frontier: list[tuple[np.ndarray, np.ndarray]] = []
    for i in range(init_points.shape[1]):
        run = running0[:, i : i + 1].copy()
        _sample(spec, predicates, run, init_points[:, i : i + 1], 0.0, final=horizon == 0)
        frontier.append((init_points[:, i].copy(), run))
    segments = 0
    inputs = [input_points[:, j] for j in range(input_points.shape[1])] if problem.m else [np.zeros(0)]
    for depth in range(horizon):
        final = depth + 1 == horizon
        t0 = depth * dt
        nxt: list[tuple[np.ndarray, np.ndarray]] = []
        for x, run in frontier:
            for u in inputs:
                args = (*u.tolist(), *pvals)
                sol = solve_ivp(fn, (t0, t0 + dt), x, method=method, t_eval=t0 + offsets, args=args, **tolerances)
                if not sol.success:
                    raise FloatingPointError(f"solve_ivp failed: {sol.message}")
                evals += int(sol.nfev)
                segments += 1
                child = run.copy()
                _sample_trajectory(spec, predicates, child, sol.y, sol.t, final)
                nxt.append((sol.y[:, -1].copy(), child))
        frontier = nxt
    min_g = min((float(spec.combine(run)[0]) for _, run in frontier), default=math.inf)
    wall = time.perf_counter() - started
    if min_g < 0:
        verdict = "falsified"
    elif min_g < eps or not rc_holds:
        verdict = "inconclusive"
    else:
        verdict = "verified"
    return BaselineResult(method, tolerances, segments, min_g, verdict, wall, evals)


def _sample(spec: Any, predicates: list[PredicateFn], run: np.ndarray, x: np.ndarray, time_: float, final: bool) -> None:
    """Running atom values: min for always, max for eventually, the last value for final."""
    for k, atom in enumerate(spec.atoms):
        value = predicates[k](x, time_)
        if atom.kind == "always":
            np.minimum(run[k], value, out=run[k])
        elif atom.kind == "eventually":
            np.maximum(run[k], value, out=run[k])
        elif final:
            run[k] = value


def _sample_trajectory(spec: Any, predicates: list[PredicateFn], run: np.ndarray, ys: np.ndarray, ts: np.ndarray, final: bool) -> None:
    """The spec at every sampled instant of one segment at once (``time`` broadcasts per column)."""
    for k, atom in enumerate(spec.atoms):
        values = np.broadcast_to(predicates[k](ys, ts), (ys.shape[1],))  # type: ignore[arg-type]
        if atom.kind == "always":
            run[k] = min(float(run[k, 0]), float(values.min()))
        elif atom.kind == "eventually":
            run[k] = max(float(run[k, 0]), float(values.max()))
        elif final:
            run[k] = float(values[-1])
