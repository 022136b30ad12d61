"""The adaptive search's report: coverage of X_init × U, and the result (verdict, message, certificate fields).

The search loop hands over what it found (:class:`Outcome`) and what it ran with (:class:`RunFacts`);
nothing here integrates or bounds anything.
"""

from __future__ import annotations

import math
import time
from dataclasses import dataclass, field
from typing import Any

import numpy as np
import sympy

from ..metric import Metric
from ..problem import Box, Problem
from ..result import AdaptiveCertificate, Margin, Verdict, VerificationResult, Witness
from ..spec_bounds import round_down
from .bounds import Bounds, LocalBound
from .cells import Cells
from .enclosure import Jacobians

#: the name of the adaptive search's bound (result JSON: certificate.bound)
BOUND = "local-lognorm2"


@dataclass
class Coverage:
    """How much of X_init × U^K is certified, and at which refinement depth."""

    certified: float = 0.0
    floor: float = 0.0
    open: float = 1.0
    by_depth: dict[int, float] = field(default_factory=dict)
    #: the radius each depth certified: the largest bound width g_centre − g_lower among its certified cells
    width_by_depth: dict[int, float] = field(default_factory=dict)
    cells_certified: int = 0
    cells_floor: int = 0
    cells_open: int = 1
    worst_open: list[dict[str, Any]] = field(default_factory=list)
    g_lower: float = -math.inf  # g ≥ g_lower proven for every trajectory
    g_certified: float = math.inf  # the smallest lower bound of g among the certified cells

    def to_dict(self) -> dict[str, Any]:
        return {
            "certified_fraction": self.certified,
            "floor_fraction": self.floor,
            "open_fraction": self.open,
            "certified_by_depth": {str(k): v for k, v in sorted(self.by_depth.items())},
            "bound_width_by_depth": {str(k): v for k, v in sorted(self.width_by_depth.items())},
            "cells_certified": self.cells_certified,
            "cells_at_floor": self.cells_floor,
            "cells_open": self.cells_open,
            "worst_open_cells": self.worst_open,
            "g_lower_bound": self.g_lower if math.isfinite(self.g_lower) else str(self.g_lower),
        }


@dataclass
class Outcome:
    """What the search loop found."""

    coverage: Coverage
    open_parts: list[tuple[Cells, Bounds]]  # cells still open (a stop, the budget, a discontinuity)
    floor_cells: list[tuple[Cells, Bounds]]  # cells at the resolution floor
    falsifier: Witness | None  # a genuine witness found during the search
    lowest_relaxed: float | None  # the lowest centre g among the cells at the floor
    relaxed_witness: Witness | None  # that cell centre's reference re-simulation (None where a falsifier is known)
    stopped: str  # why the search stopped early ('' if it did not)
    unbounded_root: bool  # the time limit struck before the first cell was bounded
    tube_lo: np.ndarray  # hull of every proven tube
    tube_hi: np.ndarray
    mu_max: float  # the largest local μ used
    numeric_max: float  # the largest numerical share of a certified cell's bound
    wall: float


@dataclass
class RunFacts:
    """What the search ran with, for the result."""

    problem: Problem
    eps: float
    budget: float
    steps: int
    segments: int
    rounds: int
    reference_checks: int
    l_b: float
    metric: Metric
    outer: Box
    checks: list[str]


def adaptive_result(out: Outcome, facts: RunFacts) -> VerificationResult:
    """The verdict: falsified (a genuine witness), verified (every cell certified), else inconclusive with what is proven."""
    p = facts.problem
    cov = out.coverage
    falsifier = out.falsifier
    cov.open = max(0.0, 1.0 - cov.certified - cov.floor)  # includes a batch left unprocessed at a stop
    cov.cells_open = int(sum(len(c) for c, _ in out.open_parts)) + int(out.unbounded_root)
    lows = [b.g_lower for _, b in out.open_parts] + [b.g_lower for _, b in out.floor_cells]
    g_lower = min((float(np.min(x)) for x in lows if x.size), default=math.inf)
    # g ≥ g_lower for every trajectory: the smallest proven lower bound over all cells, certified ones
    # included (a verified run reports its margin, never 0 in its place); −inf where a cell has none
    cov.g_lower = -math.inf if out.unbounded_root else min(g_lower, cov.g_certified)
    worst = []
    for c, b in out.open_parts + out.floor_cells:
        for i in np.argsort(b.g_lower)[:3]:
            worst.append((float(b.g_lower[i]), c, b, int(i)))
    worst.sort(key=lambda w: w[0])
    for g, c, b, i in worst[:5]:
        cov.worst_open.append(
            {
                "g_lower": g if math.isfinite(g) else str(g),
                "g_centre": float(b.g_centre[i]),
                "initial_centre": c.x0_centre[i].tolist(),
                "initial_half_width": c.x0_half[i].tolist(),
                "input_centres": c.u_centre[i].tolist(),
                "input_half_widths": c.u_half[i].tolist(),
            }
        )

    margin = Margin(
        integration=out.numeric_max,
        time_sampling=0.0,
        err_end=0.0,
        err_max=0.0,
        substeps=facts.steps,
        method=(
            "Dormand–Prince 5(4), fixed steps; local errors estimated by the embedded 4th-order solution, propagated with "
            "e^{L h} (L = sup‖∂f/∂x‖∞ over X widened by its widths) and added to every cell's deviation bound (an a-posteriori "
            "estimate, not interval-validated); spec checked at every step with rate·h/2 between samples. "
            "'integration' holds the largest numerical share (integration + time sampling) of a certified cell's bound"
        ),
    )
    cert = AdaptiveCertificate(
        metric=facts.metric.label,
        transform={"metric_R": facts.metric.r.tolist()},
        mu_max=out.mu_max if math.isfinite(out.mu_max) else math.nan,
        l_b=facts.l_b,
        lipschitz_source=(
            "sound, local: per cell and segment, μ₂(R ∂f/∂x R⁻¹) and the second derivatives of f by interval arithmetic over "
            "the cell's proven tube bound the nonlinear remainder; the linear part is |S| h with S the centre's sensitivity"
        ),
        lipschitz_sound=True,
        bound=BOUND,
        margin=margin,
        **cov.to_dict(),
    )
    counts = {
        "segments": facts.segments,
        "rk_steps": facts.segments * facts.steps,
        "rounds": facts.rounds,
        "reference_checks": facts.reference_checks,
        "cells_certified": cov.cells_certified,
        "cells_at_floor": cov.cells_floor,
        "cells_open": cov.cells_open,
        "max_depth": max(cov.by_depth, default=0),
    }
    result = VerificationResult(
        verdict=Verdict.INCONCLUSIVE,
        message="",
        problem=p.name,
        eps=facts.eps,
        method="adaptive",
        params=dict(p.params),
        input_box=p.input_box.to_list(),
        problem_summary=p.summary(),
        budget=facts.budget,
        counts=counts,
        wall_time=out.wall,
        certificate=cert,
    )
    result.checks = list(facts.checks)
    if np.all(np.isfinite(out.tube_lo)) and not Box(facts.outer.lower, facts.outer.upper).contains(Box(out.tube_lo, out.tube_hi)):
        result.checks.append("a proven tube left the outer box (cells with such tubes were not certified)")
    if falsifier is not None:
        cert.g_lower_bound = None  # a violation is known: nothing more to prove
        result.verdict = Verdict.FALSIFIED
        result.witness = falsifier
        result.robustness = falsifier.g
        result.message = f"falsified: a disturbance sequence drives g to {falsifier.g:.6g} < 0 (confirmed by reference re-simulation)."
        return result
    if not out.open_parts and not out.floor_cells and not out.stopped and not out.unbounded_root:
        result.verdict = Verdict.VERIFIED
        result.robustness = cov.g_lower  # the proven lower bound of g (≥ 0), as in coverage.g_lower_bound
        result.rc_holds = True  # schema 1's flat rc_holds (kept for one release): true for every verified run
        result.message = (
            f"verified: X_init × U split into {cov.cells_certified} cells (deepest {result.counts['max_depth']} splits); on every "
            "cell its bound (sensitivities for the linear part, local constants for the remainder) proves g ≥ 0 "
            f"(every trajectory has g ≥ {floor_sig(cov.g_lower):.4g}), so no trajectory violates the spec (docs/adaptive.md)."
        )
        return result
    w = out.relaxed_witness
    if w is not None:
        result.witness = w
        if w.genuine:
            cert.g_lower_bound = None
            result.verdict = Verdict.FALSIFIED
            result.robustness = w.g
            result.message = f"falsified: a disturbance sequence drives g to {w.g:.6g} < 0 (confirmed by reference re-simulation)."
            return result
    result.robustness = cov.g_lower  # the best proven lower bound of g (−inf: none proven)
    delta = -cov.g_lower
    if math.isfinite(cov.g_lower):
        bound = f"every trajectory has g ≥ {floor_sig(cov.g_lower):.4g} (the spec holds relaxed by δ = {ceil_sig(delta):.4g})"
    else:
        bound = "no lower bound of g is proven for the open cells"
    certified = f"{100 * cov.certified:.4g} % of X_init × U certified safe; {bound}"
    if out.stopped:
        result.message = f"inconclusive: {out.stopped}. {certified}; {cov.cells_open} cell(s) still open."
    else:
        result.message = (
            f"inconclusive: {cov.cells_floor} cell(s) cannot be refined further (their bound width is ≤ ε = {facts.eps:g}, "
            f"or only its numerical share is left) and no genuine falsifier was found. {certified}; a smaller ε refines further."
        )
        if out.lowest_relaxed is not None and out.lowest_relaxed > 0:
            result.suggested_eps = round_down(0.5 * out.lowest_relaxed)
    return result




def stopped_result(problem: Problem, eps: float, verdict: Verdict, message: str, budget: float, segments: int, started: float) -> VerificationResult:
    """A run stopped before its first cell was bounded: nothing proven (robustness and g_lower_bound −inf)."""
    cert = AdaptiveCertificate(metric="none (stopped before the set-up chose a metric)", bound=BOUND, **Coverage().to_dict())
    return VerificationResult(
        verdict=verdict,
        message=message,
        problem=problem.name,
        eps=eps,
        method="adaptive",
        robustness=-math.inf,
        params=dict(problem.params),
        input_box=problem.input_box.to_list(),
        problem_summary=problem.summary(),
        budget=budget,
        counts={"segments": segments, "cells_certified": 0, "cells_open": 1},
        wall_time=time.perf_counter() - started,
        certificate=cert,
    )


def remainder_check(jac: Jacobians, bound: LocalBound) -> str:
    """Which bound of the nonlinear remainder the proofs used (result.checks)."""
    if not jac.second_order:
        return f"remainder: first-order (mean value, (J(tube) − J(x̂))·ℓ) on every cell: {jac.note}"
    if not bound.boxes_bounded:
        return "remainder: none bounded (no tube was proven)"
    if not jac.kinks:
        return "remainder: second-order (interval second derivatives of f over each tube) on every cell"
    return (
        "remainder: second-order (interval second derivatives of f over each tube) where the tube has no kink of "
        "abs/min/max; first-order (mean value: (J(tube) − J(x̂))·ℓ, J's enclosure holding sign ∈ [−1, 1] and Heaviside "
        f"∈ [0, 1], an interval slope of the Lipschitz f) where it has one: {bound.boxes_first_order} of {bound.boxes_bounded} bounded "
        "(cell, segment) boxes"
    )


def discontinuity_check(jac: Jacobians) -> str:
    """What a discontinuous right-hand side means for the proofs (result.checks)."""
    names = ", ".join(f"{name}: {sympy.sstr(first_jump(expr))}" for name, expr in jac.discontinuous)
    return (
        f"discontinuous right-hand side ({names}): no sensitivity argument across the jump; only cells whose tube "
        "stays off the discontinuity can be certified (their ∂f/∂x is unbounded there)"
    )


def first_jump(expr: sympy.Expr) -> sympy.Expr:
    """The first discontinuous function (sign, Heaviside, floor, ceiling) in ``expr``, else ``expr``."""
    for node in sympy.preorder_traversal(expr):
        if isinstance(node, (sympy.sign, sympy.Heaviside, sympy.floor, sympy.ceiling)):
            return node
    return expr


def ceil_sig(value: float, digits: int = 4) -> float:
    """``value`` rounded up to ``digits`` significant digits (any sign): a shown bound never claims more than proven."""
    if value == 0 or not math.isfinite(value):
        return value
    scale = 10.0 ** (math.floor(math.log10(abs(value))) - digits + 1)
    rounded = math.ceil(value / scale) * scale
    return rounded if rounded >= value else rounded + scale


def floor_sig(value: float, digits: int = 4) -> float:
    """``value`` rounded down to ``digits`` significant digits (any sign)."""
    return -ceil_sig(-value, digits)
