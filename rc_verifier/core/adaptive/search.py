"""The adaptive search loop: bound a batch of cells, certify, look for a falsifier, split the rest in three.

A cell is

* certified when the lower bound of g is ≥ 0 (every trajectory in it is safe);
* a falsifier when the reference re-simulation of its centre has g < 0 (a genuine witness);
* at the resolution floor when the bound's width is ≤ ε (a relaxed falsifier, as in §4);
* split otherwise, in three along the dimension with the largest share |S_ij| h_j at the binding
  sample (children of an input split on segment j share the prefix up to node j).

Whatever has been certified stays certified; under a time limit the report says how much of
X_init × U is certified, the regions still open and the δ with g ≥ −δ proven everywhere.
"""

from __future__ import annotations

import math
import time
from collections.abc import Callable
from typing import Any

import numpy as np
import sympy

from ..dynamics import SymbolicDynamics
from ..errors import InputError, NumericalError
from ..interval import IntervalDomainError
from ..methods import DEFAULT_BUDGET
from ..problem import Box, Problem
from ..result import Verdict, VerificationResult, Witness
from .atoms import Atoms
from .bounds import Bounds, LocalBound
from .cells import Cells, split
from .enclosure import Jacobians
from .limits import Allowance, OuterBoxLeft, OuterDomainError, OverBudget, TimeUp
from .report import Coverage, Outcome, RunFacts, adaptive_result, discontinuity_check, first_jump, remainder_check, stopped_result
from .sensitivity import Simulator

#: cells processed per round (one batched integration per segment)
BATCH = 2048
#: cells with the lowest centre g processed next, ahead of the rest: a cheap dive towards a falsifier
DIVE = 8
#: open cells kept at most (≈1.5 kB each for K = 10, n = 4): beyond it the run stops, inconclusive
MAX_OPEN = 400_000


class AdaptiveSearch:
    """One adaptive run: build with a problem and ε (the set-up: constants, steps, the root cell, the metric), call :meth:`run`."""

    def __init__(
        self,
        problem: Problem,
        eps: float,
        *,
        time_limit: float | None = None,
        budget: float = DEFAULT_BUDGET,
        metric: str = "auto",
        stop_at_first: bool = True,
        cancel: Callable[[], bool] | None = None,
        progress: Callable[[float, int], None] | None = None,
        outer: Box | None = None,
    ) -> None:
        if not isinstance(problem.dynamics, SymbolicDynamics):
            raise InputError("the adaptive search needs symbolic dynamics (black-box problems: use the uniform search)")
        if problem.horizon < 1:
            raise InputError("the adaptive search needs a horizon of at least one segment")
        self.p = problem
        self.eps = eps
        self.allowance = Allowance(time_limit, budget, cancel)
        self.limit_label = time_limit  # the user's limit, for messages (a restart runs on what is left of it)
        self.unbounded_root = False
        self.cells_across = 0  # open cells whose centre trajectory crosses a discontinuity of f
        self.stop_at_first = stop_at_first
        self.progress = progress
        self.n, self.m, self.K = problem.n, problem.m, problem.horizon
        self.dt = problem.dt
        self.jac = Jacobians(problem)
        #: the box over which the global constants (error growth, spec constants) hold; every tube must stay in it
        self.outer = outer if outer is not None else widen(problem.state_box)
        self.rounds = 0
        self.checked = 0
        self.notes: list[str] = []
        growth = self._global_constants()
        self.sim = Simulator(problem, self.atoms, self.allowance)
        # provisional steps from the growth over X; _refine_steps adds what time sampling needs
        self.sim.set_steps(max(8, math.ceil(4 * growth * self.dt)))
        self.root = self.sim.root()
        self._refine_steps()
        self.bound = LocalBound(problem, self.jac, self.atoms, self.outer, self.rate_outer, self.sim.h, self.allowance)
        self.metric, note = self.bound.choose_metric(metric, self.root)
        if note:
            self.notes.append(note)
        self.bound.use(self.metric)

    @property
    def segments(self) -> int:
        """Segments integrated so far (set-up included)."""
        return self.allowance.segments

    # ------------------------------------------------------------------ set-up

    def _global_constants(self) -> float:
        """Spec constants and sup |f| over the outer box; returns sup ‖∂f/∂x‖∞ over X (it only sets the step count)."""
        p, o = self.p, self.outer
        ulo, uhi = p.input_box.lower[None], p.input_box.upper[None]
        try:
            (gxl, _, _), (gxh, _, _), _ = self.jac(p.state_box.lower[None], p.state_box.upper[None], ulo, uhi)
        except IntervalDomainError as exc:
            raise InputError(f"problem {p.name!r}: {exc}") from None
        try:
            (jxl, _jul, fl), (jxh, _juh, fh), _ = self.jac(o.lower[None], o.upper[None], ulo, uhi)
        except IntervalDomainError as exc:
            raise OuterDomainError(
                f"problem {p.name!r}: only over the widened box {o.to_list()} (the adaptive search's outer box), not over X: {exc}"
            ) from None
        if not np.all(np.isfinite(fh)) or not np.all(np.isfinite(fl)):
            raise InputError(f"problem {p.name!r}: f unbounded over {o.to_list()} (the adaptive search's outer box, X widened)")
        if not np.all(np.isfinite(jxl)) or not np.all(np.isfinite(jxh)):
            self.notes.append(
                f"∂f/∂x unbounded over the outer box {o.to_list()}: cells whose tube reaches where it is unbounded are not certified"
            )
        mag = np.maximum(np.abs(gxl[0]), np.abs(gxh[0]))
        self.rate_outer = np.maximum(np.abs(fl[0]), np.abs(fh[0]))
        self.atoms = Atoms.over(p, o, self.rate_outer)
        # errors are propagated with each cell's local μ: the growth over X only sets the step count
        return float(np.max(mag.sum(axis=1), initial=0.0)) if np.all(np.isfinite(mag)) else 1.0 / self.dt

    def _refine_steps(self) -> None:
        """Steps per segment so that checking the spec between samples costs ≤ 20 % of ε on the rates really met.

        The root cell's tube holds every trajectory, so |f| over it bounds every rate that matters.
        """
        # only the step count depends on this (soundness does not): |f| over the root's linear tube, x̂ ± |S| h
        root, atoms, sim = self.root, self.atoms, self.sim
        lo, hi = root.linear_hull_lo.min(axis=(0, 1)), root.linear_hull_hi.max(axis=(0, 1))
        (_, _, fl), (_, _, fh), _ = self.jac.safe(lo[None], hi[None], self.p.input_box.lower[None], self.p.input_box.upper[None], self.allowance.tick)
        rate = np.maximum(np.abs(fl[0]), np.abs(fh[0]))
        if not np.all(np.isfinite(rate)):
            rate = self.rate_outer
        atom = [
            atoms.lipschitz[a] * (float(np.max(rate[c])) if c else 0.0) + atoms.time_rates[a]
            for a, c in enumerate(atoms.coords)
            if atoms.kinds[a] != "final"
        ]
        top = max(atom, default=0.0)
        if np.isfinite(top) and top > 0:
            steps = max(sim.steps, math.ceil(self.dt * top / (2 * 0.2 * self.eps)))
            if steps != sim.steps:
                sim.set_steps(steps)
                self.root = sim.root()

    # ------------------------------------------------------------------ the loop

    def run(self) -> VerificationResult:
        """Refine until every cell is certified, a falsifier is found, or a limit strikes; the report of what was proven."""
        started = time.perf_counter()
        root = self.root
        cov = Coverage(open=1.0)
        floor_cells: list[tuple[Cells, Bounds]] = []
        left_open: list[tuple[Cells, Bounds]] = []  # cells the budget left unsplit (classification goes on)
        falsifier: Witness | None = None
        lowest_relaxed: tuple[float, np.ndarray, np.ndarray] | None = None
        tube_lo = np.full(self.n, np.inf)
        tube_hi = np.full(self.n, -np.inf)
        mu_max = -math.inf
        numeric_max = 0.0
        stopped = ""
        budget_note = ""
        open_count = 1
        try:
            stack: list[tuple[Cells, Bounds]] = [(root, self.bound(root))]
        except TimeUp:
            stack, stopped = [], self._time_message()
            self.unbounded_root = True
        while stack:
            cells, bnd = stack.pop()
            open_count -= len(cells)
            self.rounds += 1
            tube_lo = np.minimum(tube_lo, bnd.tube_lo)
            tube_hi = np.maximum(tube_hi, bnd.tube_hi)
            if np.any(bnd.tube_proven):
                mu_max = max(mu_max, float(np.max(bnd.mu_max[bnd.tube_proven])))
            # classify
            cert = bnd.g_lower >= 0
            if np.any(cert):
                numeric_max = max(numeric_max, float(np.max(bnd.numeric_width[cert])))
                cov.certified += float(cells.volume[cert].sum())
                cov.cells_certified += int(cert.sum())
                cov.g_certified = min(cov.g_certified, float(np.min(bnd.g_lower[cert])))
                for dep in np.unique(cells.depth[cert]):
                    sel = cert & (cells.depth == dep)
                    cov.by_depth[int(dep)] = cov.by_depth.get(int(dep), 0.0) + float(cells.volume[sel].sum())
                    width = float(np.max(bnd.g_centre[sel] - bnd.g_lower[sel]))
                    cov.width_by_depth[int(dep)] = max(cov.width_by_depth.get(int(dep), 0.0), width)
            rest = ~cert
            # what stays open if the time limit strikes below (nothing of it is lost: it is reported open)
            pending = (cells.take(np.flatnonzero(rest)), bnd.take(rest))
            try:
                cand = np.flatnonzero(rest & (bnd.g_centre < 0))
                if cand.size == 0 and np.any(rest):
                    falsifier = self._probe(cells, bnd, np.flatnonzero(rest))
                    if falsifier is not None and self.stop_at_first:
                        stopped = "falsified"
                        break
                if cand.size:
                    for i in cand[np.argsort(bnd.g_centre[cand])][:8]:
                        self.allowance.tick()
                        w = self.sim.witness(cells.x0_centre[i], cells.u_centre[i])
                        self.checked += 1
                        if w.genuine:
                            falsifier = w
                            break
                    if falsifier is not None and self.stop_at_first:
                        stopped = "falsified"
                        break
                width = bnd.g_centre - bnd.g_lower
                at_floor = rest & (width <= self.eps) & bnd.tube_proven
                at_floor |= rest & bnd.tube_proven & (np.max(bnd.width_share, axis=1) <= 0.01 * self.eps)
                if np.any(at_floor):
                    floor_cells.append((cells.take(np.flatnonzero(at_floor)), bnd.take(at_floor)))
                    cov.floor += float(cells.volume[at_floor].sum())
                    cov.cells_floor += int(at_floor.sum())
                    j = np.flatnonzero(at_floor)[np.argmin(bnd.g_centre[at_floor])]
                    if lowest_relaxed is None or bnd.g_centre[j] < lowest_relaxed[0]:
                        lowest_relaxed = (float(bnd.g_centre[j]), cells.x0_centre[j].copy(), cells.u_centre[j].copy())
                across = rest & ~at_floor & ~bnd.tube_proven & self._crossing(cells)
                if np.any(across):
                    left_open.append((cells.take(np.flatnonzero(across)), bnd.take(across)))
                    self.cells_across += int(across.sum())
                todo = np.flatnonzero(rest & ~at_floor & ~across)
                pending = (cells.take(todo), bnd.take(todo))
                if todo.size == 0:
                    continue
                if budget_note:  # the budget is spent: what is left is only classified, never split
                    left_open.append(pending)
                    continue
                stopped = self._stop_reason(open_count + 3 * todo.size)
                if stopped:  # keep what is left of this batch open, for the report
                    stack.append(pending)
                    open_count += todo.size
                    break
                dim = np.argmax(bnd.width_share[todo], axis=1)
                # a budget is a budget: split only the parents whose children's segments still fit
                cost = 3 * (self.K - np.where(dim < self.n, 0, (dim - self.n) // max(self.m, 1)))
                fits = int(np.searchsorted(np.cumsum(cost), self.allowance.budget - self.allowance.segments, side="right"))
                if fits < todo.size:
                    budget_note = f"budget of {self.allowance.budget:.3g} segments reached"
                    left_open.append((cells.take(todo[fits:]), bnd.take(todo[fits:])))
                    pending = (cells.take(todo[:fits]), bnd.take(todo[:fits]))
                    todo, dim = todo[:fits], dim[:fits]
                    if todo.size == 0:
                        continue
                parents = cells.take(todo)
                children, start = split(parents, dim, self.n, self.m)
                self.sim.simulate(children, start)
                # most promising falsifiers last (popped first): a dive towards the lowest g
                cb = self.bound(children)
            except TimeUp:
                if len(pending[0]):
                    stack.append(pending)
                    open_count += len(pending[0])
                stopped = self._time_message()
                break
            order = np.argsort(-cb.g_centre, kind="stable")
            # the few lowest on top (a quick dive towards a falsifier), the rest below in full batches
            cut = max(0, order.size - DIVE)
            parts = [order[s : min(s + BATCH, cut)] for s in range(0, cut, BATCH)] + [order[cut:]]
            for part in parts:
                if part.size:
                    stack.append((children.take(part), cb.take(part)))
            open_count += len(children)
            if self.progress is not None:
                self.progress(cov.certified, self.allowance.segments)
        if not stopped and budget_note:
            stopped = budget_note
        if not stopped and self.cells_across:
            stopped = (
                f"{self.cells_across} cell(s) hold trajectories that cross a discontinuity of f "
                f"({', '.join(sympy.sstr(first_jump(e)) for _, e in self.jac.discontinuous)}): no sensitivity bound certifies them"
            )
        stack.extend(left_open)
        wall = time.perf_counter() - started
        # the lowest relaxed falsifier's reference re-simulation (a verified run has none: it has no cell at the floor)
        relaxed = None if falsifier is not None or lowest_relaxed is None else self.sim.witness(lowest_relaxed[1], lowest_relaxed[2])
        outcome = Outcome(
            coverage=cov, open_parts=[(c, b) for c, b in stack if len(c)], floor_cells=floor_cells, falsifier=falsifier,
            lowest_relaxed=None if lowest_relaxed is None else lowest_relaxed[0], relaxed_witness=relaxed, stopped=stopped,
            unbounded_root=self.unbounded_root, tube_lo=tube_lo, tube_hi=tube_hi, mu_max=mu_max, numeric_max=numeric_max, wall=wall,
        )
        return adaptive_result(outcome, self._facts())


    def _probe(self, cells: Cells, bnd: Bounds, rest: np.ndarray) -> Witness | None:
        """Simulate the corners that the linear part points to, for the lowest few cells: a falsifier if g < 0 there.

        For linear dynamics this is the exact worst case of the cell at its binding instant.
        """
        pick = rest[np.argsort(bnd.g_centre[rest])[:DIVE]]
        n, m, K = self.n, self.m, self.K
        pick = pick[: max(0, int((self.allowance.budget - self.allowance.segments) // (2 * K)))]  # the corners' K segments each fit the budget
        if pick.size == 0:
            return None
        x0s, ucs = [], []
        for sign in (1.0, -1.0):
            d = -sign * np.sign(bnd.linear_direction[pick])
            x0s.append(cells.x0_centre[pick] + d[:, :n] * cells.x0_half[pick])
            ucs.append(cells.u_centre[pick] + d[:, n:].reshape(len(pick), K, m) * cells.u_half[pick] if m else cells.u_centre[pick])
        x0 = np.concatenate(x0s)
        uc = np.concatenate(ucs)
        g = self.sim.centre_g(x0, uc)
        for i in np.argsort(g):
            if g[i] >= 0:
                break
            self.allowance.tick()
            w = self.sim.witness(x0[i], uc[i])
            self.checked += 1
            if w.genuine:
                return w
        return None


    def _crossing(self, cells: Cells) -> np.ndarray:
        """(N,) the centre trajectory changes sides of a discontinuity of f between two segment ends (or ends on it).

        Such a cell, and every cell that holds its centre, contains a trajectory across the jump: no sensitivity
        bound can certify it, so it is reported open instead of split without end.
        """
        out = np.zeros(len(cells), dtype=bool)
        fn = self.jac.jump_fn
        if fn is None or not len(cells):
            return out
        pvals = list(self.jac.pvals)
        count = len(cells)
        for k in range(self.K):
            u = cells.u_centre[:, k].T if self.m else np.zeros((0, count))
            a = fn(*cells.node_states[:, k].T, *u, *pvals)
            b = fn(*cells.node_states[:, k + 1].T, *u, *pvals)
            for ga, gb in zip(a, b):
                ga, gb = np.broadcast_to(ga, (count,)), np.broadcast_to(gb, (count,))
                out |= ~(ga * gb > 0)  # a sign change, a zero, or NaN: across (or on) the jump
        return out


    def _time_message(self) -> str:
        return f"time limit of {self.limit_label:g} s reached"

    def _stop_reason(self, open_after: int) -> str:
        """Why the run must stop before the next split ('' if it need not): budget, time limit, memory."""
        if self.allowance.segments >= self.allowance.budget:
            return f"budget of {self.allowance.budget:.3g} segments reached"
        if self.allowance.time_passed():
            return self._time_message()
        if open_after > MAX_OPEN:
            return f"more than {MAX_OPEN} open cells (memory bound)"
        return ""

    def _facts(self) -> RunFacts:
        checks = [*self.notes, f"{self.sim.steps} RK steps per segment", remainder_check(self.jac, self.bound)]
        if self.jac.discontinuous:
            checks.append(discontinuity_check(self.jac))
        return RunFacts(
            problem=self.p, eps=self.eps, budget=self.allowance.budget, steps=self.sim.steps, segments=self.allowance.segments,
            rounds=self.rounds, reference_checks=self.checked, l_b=float(np.max(self.atoms.lipschitz)), metric=self.metric,
            outer=self.outer, checks=checks,
        )


def widen(box: Box) -> Box:
    """The box widened by its own widths on each side (a small pad for degenerate dimensions)."""
    return pad_box(box, 1.0)


def pad_box(box: Box, fraction: float) -> Box:
    """The box widened by ``fraction`` of its widths on each side (the small pad for degenerate dimensions only if > 0)."""
    if fraction <= 0:
        return Box(box.lower.copy(), box.upper.copy())
    pad = np.maximum(fraction * box.widths, 1e-3 * (1.0 + np.abs(box.lower) + np.abs(box.upper)))
    return Box(box.lower - pad, box.upper + pad)


def verify_adaptive(problem: Problem, eps: float, **kwargs: Any) -> VerificationResult:
    """Run the adaptive search; NumericalError/InputError propagate with the problem named.

    The time limit and the budget hold for the whole call: restarts over a larger outer box get what
    is left of both, and the segments of every attempt are counted.
    """
    outer = None
    started = time.perf_counter()
    limit = kwargs.pop("time_limit", None)
    budget = float(kwargs.pop("budget", DEFAULT_BUDGET))
    spent = 0
    # where f's domain ends just outside X (sqrt, log): X widened less, then X itself (tubes must stay inside either way)
    narrower = [pad_box(problem.state_box, 0.25), pad_box(problem.state_box, 0.0)]
    tried: list[Box] = []
    with np.errstate(all="ignore"):
        for attempt in range(6 + len(narrower)):
            left = None if limit is None else max(0.0, limit - (time.perf_counter() - started))
            try:
                search = AdaptiveSearch(problem, eps, outer=outer, time_limit=left, budget=budget - spent, **kwargs)
                search.limit_label = limit
                result = search.run()
            except NumericalError as exc:
                raise NumericalError(f"problem {problem.name!r}: {exc}") from None
            except OuterDomainError:
                if narrower and (outer is None or any(outer is b for b in tried)):
                    outer = narrower.pop(0)
                    tried.append(outer)
                    continue
                raise
            except OuterBoxLeft as exc:
                base = problem.state_box if outer is None else outer
                outer = widen(base.union(exc.box))
                spent += exc.segments
                continue
            except TimeUp:
                return stopped_result(problem, eps, Verdict.INCONCLUSIVE, (
                    f"inconclusive: time limit of {limit:g} s reached during the set-up (simulating and bounding the first "
                    "cell); nothing is certified."
                ), budget, spent, started)
            except OverBudget as exc:
                return stopped_result(problem, eps, Verdict.OVER_BUDGET, f"over_budget: {exc}; nothing is certified.", budget,
                                       spent + exc.segments, started)
            result.budget = budget
            if spent:
                result.counts["segments"] = int(result.counts["segments"]) + spent
                result.checks.append(f"{spent} segment(s) spent by earlier attempts over smaller outer boxes are counted")
            if outer is not None and any(outer is b for b in tried):
                result.checks.append(
                    f"f leaves its domain over X widened by its widths: global constants (error growth, spec) taken over the "
                    f"narrower outer box {outer.to_list()}; every proven tube stays inside it"
                )
            elif outer is not None:
                result.checks.append(
                    f"trajectories leave X: global constants (error growth, spec) taken over {outer.to_list()} "
                    f"after {attempt} restart(s)"
                )
            result.wall_time = time.perf_counter() - started
            return result
    last = outer.to_list() if outer is not None else problem.state_box.to_list()
    raise InputError(f"problem {problem.name!r}: the trajectories keep leaving every box tried (last {last})")


