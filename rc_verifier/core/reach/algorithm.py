"""The segment loop: propagate one zonotope per part over every segment, bound the spec on every
step's time-interval enclosure, and split the initial box where a part cannot be proven.

Each part is an independent task (an initial sub-box); the parts cover X_init, so the proven lower
bound of g is the minimum over the parts (docs/reach.md).
"""

from __future__ import annotations

import math
import time as _time
from collections.abc import Callable
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from ..errors import Cancelled, InputError
from ..problem import Problem
from ..result import Verdict, VerificationResult
from . import enclosure, stepjit
from .lift import PIECES, LiftFailure, describe_lift, relift
from .model import Model, build_model
from .specbound import PredicateBound, compile_spec, fast_leaf, lower_bound
from .zonotope import U, Zonotope, reduce_girard, safe_up

DEFAULTS: dict[str, Any] = {
    "max_step": 0.02,  # largest time step (s); the segment is cut into 2^p equal steps
    "max_order": 120,  # generators per dimension kept by Girard's reduction (docs/reach.md, Order)
    "max_parts": 64,  # most initial sub-boxes (splitting)
    "max_halvings": 6,  # a step that cannot be validated is halved at most this often
    "refine": 1,  # passes that tighten each step's box by its time-interval enclosure (0: none)
    "third": 1,  # 1: also bound the remainder by the third-order form and intersect (docs/reach.md); 0: second order only
    "lift": 1,  # 1: affine arguments of nonlinear functions become coordinates σ = K·x (reach/lift.py); 0: not
}


#: where the model is lifted (reach/lift.py) and the caller sets neither, these replace DEFAULTS' max_step and
#: max_order: the lifted cart-pole's +10 % is proven in one part with both (at 0.02 / 60, 0.01 / 60 and 0.02 / 200
#: its bound falls to 0 at t = 4.1, 4.6 and 4.6 s of 5), the planar quadrotor's +10 % with either
LIFTED_DEFAULTS: dict[str, Any] = {"max_step": 0.01, "max_order": 120}

#: a failed part is split at the latest segment start where its x-zonotope was at most this share of the size
#: (Σ radii) it had when it failed (else at its own start): the flow up to there is not recomputed. 0: always at
#: the part's start (t = 0). Measured: splitting later did not pay (van der Pol μ = 1: 0.5 gives 64 parts and no
#: proof, 0 proves it with 6), as the wrapping accumulated before the split stays in both halves
SPLIT_SIZE = 0.0

#: relative tolerance of the "stays in X" check (docs/reach.md: X is an assumption, not a proof obligation)
X_SLACK = 1e-8


#: a part whose sibling (the other half of the same split, run first) could not be proven is split at once,
#: without running it: siblings of one split fail or pass alike on every benchmark measured (docs/reach.md,
#: Splitting), and a failed run costs nearly what a proven one does (most fail late). Efficiency only: a split
#: is sound whether or not the part was run. So is a part at a depth (splits from the root) where parts have
#: failed and none has been proven yet (the depth rule). False: every part is run before it is split
PRESPLIT = True


class _Stop(Exception):
    """Time limit or budget reached (not an error: the result says how far the run got)."""


@dataclass
class Start:
    """Where a part starts: an x-zonotope at t = k0·dt (before segment k0's inputs) and the spec bounds so far.

    The parts' start sets cover what their parents' enclosures held at those times, so every trajectory
    from X_init passes through some part's start set; the bounds over [0, k0·dt] are the parent's, valid
    for every trajectory through the part's start set (a subset of the parent's).
    """

    z: Zonotope
    k0: int
    running: np.ndarray
    where_t: np.ndarray
    weight: float
    #: the other half of the same split (None for the root); efficiency only, see PRESPLIT
    sibling: Start | None = field(default=None, repr=False, compare=False)
    #: set when the sibling (run first) failed: this part is split before it is run (PRESPLIT)
    presplit: PartResult | None = field(default=None, repr=False, compare=False)
    #: splits from the root (for PRESPLIT's depth rule)
    depth: int = 0


@dataclass
class PartResult:
    """What one part proves."""

    start: Start
    bound: float = -math.inf  # proven lower bound of g over the part (−inf: none)
    atoms: list[float] = field(default_factory=list)
    tightest_time: float = math.nan
    tightest_atom: int = -1
    reason: str = ""
    time_reached: float = 0.0
    steps: int = 0
    max_generators: int = 0
    max_remainder: float = 0.0
    sensitivity: np.ndarray | None = None
    #: (segment k, x-zonotope at k·dt, running bounds, where) for every segment start this part reached
    checkpoints: list[tuple[int, Zonotope, np.ndarray, np.ndarray]] = field(default_factory=list)
    #: product of the steps' e^{Ah} over each segment reached (the last one up to where it stopped)
    seg_linear: list[np.ndarray] = field(default_factory=list)
    #: Σ radii of the x-zonotope where the part stopped
    last_size: float = 0.0


@dataclass
class _Run:
    problem: Problem
    model: Model
    preds: list[PredicateBound]
    opts: dict[str, Any]
    deadline: float
    cancel: Callable[[], bool] | None
    progress: Callable[[float, int], None] | None
    budget: float | None
    #: when a list: every validated step appends (t0, h, during (x-part), apriori lo, apriori hi, end (x-part))
    record: list | None = None
    steps: int = 0
    last_progress: float = 0.0
    done_fraction: float = 0.0

    def tick(self, part_fraction: float, weight: float) -> None:
        self.steps += 1
        if self.cancel is not None and self.cancel():
            raise Cancelled("reach: cancelled")
        now = _time.monotonic()
        if now > self.deadline:
            raise _Stop("time limit")
        if self.budget is not None and self.steps > self.budget:
            raise _Stop("budget")
        if self.progress is not None and now - self.last_progress >= 0.5:
            self.last_progress = now
            self.progress(min(1.0, self.done_fraction + weight * part_fraction), self.steps)


def _widen_time(t: float) -> tuple[float, float]:
    """Float step times are products k·dt + j·h; 1e-12 relative covers their rounding."""
    m = 1e-12 * (1.0 + abs(t))
    return t - m, t + m


def _substeps(dt: float, max_step: float) -> int:
    """Smallest power of two p with dt / p ≤ max_step: dt / 2^j is exact, so the steps sum to dt."""
    p = 1
    while dt / p > max_step and p < 2**20:
        p *= 2
    return p


def root_start(run: _Run, lo: np.ndarray, hi: np.ndarray) -> Start:
    """The whole initial box as a zonotope at t = 0, no spec bound yet."""
    c0 = 0.5 * (lo + hi)
    r0 = safe_up(np.maximum(hi - c0, c0 - lo))
    q = len(run.preds)
    running = np.array([math.inf if p.kind == "always" else -math.inf for p in run.preds])
    z = Zonotope(c0, np.diag(r0)).drop_zero()
    if run.model.lift is not None:
        z = relift(run.model.lift, z, run.model.n_x)
    return Start(z, 0, running, np.full(q, math.nan), 1.0)


def run_part(run: _Run, start: Start) -> PartResult:
    """Propagate one part from its start set; a failure is a reason, never an exception."""
    prob, model = run.problem, run.model
    n, m = model.n, model.m
    nx = model.n_x  # the problem's states; n − nx lifted coordinates follow them
    weight = start.weight
    res = PartResult(start)
    q = len(run.preds)
    running = start.running.copy()
    where_t = start.where_t.copy()
    is_always = np.array([p.kind == "always" for p in run.preds], dtype=bool)
    leaves = [fast_leaf(p) if p.kind != "final" else None for p in run.preds]
    z = start.z
    # X enlarged by 1e-8 of its width: outward rounding alone must not fail a state on X's boundary
    slack = X_SLACK * prob.state_box.widths
    xlo, xhi = prob.state_box.lower - slack, prob.state_box.upper + slack
    # a state whose derivative is identically 0 (a constant parameter, as cvdp23's b) keeps its initial value,
    # and X_init ⊆ X (Problem.validate): it stays in X whatever its enclosure's rounding margins add
    constant = np.array([model.exprs[i] == 0 for i in range(nx)], dtype=bool)
    xlo, xhi = np.where(constant, -np.inf, xlo), np.where(constant, np.inf, xhi)
    ulo, uhi = prob.input_box.lower, prob.input_box.upper
    uc = 0.5 * (ulo + uhi)
    ur = safe_up(np.maximum(uhi - uc, uc - ulo))
    dt, horizon = prob.dt, prob.horizon
    ns = _substeps(dt, float(run.opts["max_step"]))
    h = dt / ns
    phi = np.eye(n)  # product of the linear parts: sensitivity of x to x0 (for splitting)
    max_order = float(run.opts["max_order"])
    total = dt * horizon
    for k in range(start.k0, horizon):
        res.checkpoints.append((k, z, running.copy(), where_t.copy()))
        res.seg_linear.append(np.eye(n))
        res.last_size = float(z.radius().sum())
        if m:
            g = np.zeros((n + m, z.g.shape[1] + m))
            g[:n, : z.g.shape[1]] = z.g
            g[n:, z.g.shape[1]:] = np.diag(ur)
            z = Zonotope(np.concatenate([z.c, uc]), g).drop_zero()
        # a stack of (start offset in steps of h/2^depth, depth) still to cover
        pending: list[tuple[float, int]] = [(k * dt + j * h, 0) for j in reversed(range(ns))]
        hint = None
        while pending:
            t0, depth = pending.pop()
            hh = h / 2**depth
            run.tick((t0 - 0.0) / total, weight)
            try:
                st = enclosure.step(model, z, hh, hint, refine=int(run.opts["refine"]), third=bool(run.opts["third"]))
            except enclosure.StepFailure as exc:
                if depth >= int(run.opts["max_halvings"]):
                    res.reason = f"step at t = {t0:.4g} not validated with h = {hh:.3g}: {exc}"
                    res.time_reached = t0
                    res.sensitivity = phi
                    return res
                pending.append((t0 + hh / 2, depth + 1))
                pending.append((t0, depth + 1))
                continue
            res.steps += 1
            hint = st.growth if depth == 0 else None
            res.max_remainder = max(res.max_remainder, st.remainder)
            alo, ahi = st.apriori_lo[:nx], st.apriori_hi[:nx]
            if np.any(alo < xlo) or np.any(ahi > xhi):
                bad = [prob.state_names[i] for i in np.flatnonzero((alo < xlo) | (ahi > xhi))]
                res.reason = (f"the enclosure leaves the state box X in {bad} at t ∈ [{t0:.4g}, {t0 + hh:.4g}]: "
                              "cannot verify under this problem's assumptions")
                res.time_reached = t0
                res.sensitivity = phi
                return res
            if run.record is not None:
                run.record.append((t0, hh, st.during.project(slice(0, nx)), alo, ahi, st.end.project(slice(0, nx))))
            t_lo, _ = _widen_time(t0)
            _, t_hi = _widen_time(t0 + hh)
            during: Zonotope | None = None
            for a, pb in enumerate(run.preds):
                if pb.kind == "final":
                    continue
                # an exact affine predicate's bound, compiled (lower_bound's value; in Python it was ~40 % of a cvdp23 step)
                leaf = leaves[a]
                lb = stepjit.leaf_lower(st.during.c, st.during.g, alo, ahi, nx, leaf) if leaf is not None else None
                if lb is None:
                    if during is None:
                        during = st.during.project(slice(0, nx))
                    lb = lower_bound(pb, during, alo, ahi, t_lo, t_hi)
                if pb.kind == "always" and lb < running[a]:
                    running[a], where_t[a] = lb, t0
                elif pb.kind == "eventually" and lb > running[a]:
                    running[a], where_t[a] = lb, t0
            # early exit: `always` bounds only fall, so if even +inf for every other atom cannot lift
            # g's bound above 0, this part cannot be proven (efficiency only: it is split or reported)
            ceiling = np.where(is_always, running, np.inf)
            if not float(prob.spec.combine(ceiling.reshape(-1, 1))[0]) > 0:
                res.atoms = [float(v) for v in running]
                res.reason = f"the bound of g falls to ≤ 0 at t ∈ [{t0:.4g}, {t0 + hh:.4g}]"
                res.time_reached = t0 + hh
                res.bound = -math.inf  # the rest of the horizon is not enclosed: no lower bound of g
                res.tightest_atom, res.tightest_time = int(np.argmin(ceiling)), t0
                res.sensitivity = st.linear[:n, :n] @ phi
                return res
            # sensitivity (for choosing a split direction only; not part of the proof)
            phi = st.linear[:n, :n] @ phi
            res.seg_linear[-1] = st.linear[:n, :n] @ res.seg_linear[-1]
            if SPLIT_SIZE > 0:  # only _split's choice of where to split reads it
                res.last_size = float(st.end.project(slice(0, n)).radius().sum())
            try:
                end = st.end if model.lift is None else relift(model.lift, st.end, nx)
            except LiftFailure as exc:
                res.reason = f"the lifted coordinates cannot be re-enclosed at t = {t0 + hh:.4g}: {exc}"
                res.time_reached = t0 + hh
                res.sensitivity = phi
                return res
            # Girard's reduction, compiled while the compiled step is in use (the same generators, ties kept in
            # generator order; a superset of end)
            kept = stepjit.reduce_girard(end.c, end.g, max_order)
            z = Zonotope(end.c, kept) if kept is not None else reduce_girard(end, max_order)
            res.max_generators = max(res.max_generators, z.g.shape[1])
            res.time_reached = t0 + hh
        if m:
            z = z.project(slice(0, n))
    zlo, zhi = z.box()
    tf_lo, tf_hi = _widen_time(total)
    for a, pb in enumerate(run.preds):
        if pb.kind == "final":
            running[a] = lower_bound(pb, z.project(slice(0, nx)), zlo[:nx], zhi[:nx], tf_lo, tf_hi)
            where_t[a] = total
    res.atoms = [float(v) for v in running]
    res.bound = float(prob.spec.combine(running.reshape(-1, 1))[0])
    if not math.isfinite(res.bound) and res.bound > 0:
        res.bound = math.inf
    idx = int(np.argmin(running)) if q else -1
    res.tightest_atom, res.tightest_time = idx, float(where_t[idx]) if q else math.nan
    res.sensitivity = phi
    res.time_reached = total
    if not res.bound > 0:
        res.reason = f"proven lower bound of g is {res.bound:.4g} ≤ 0"
    return res


def _model(problem: Problem, opts: dict[str, Any], given: dict[str, Any]) -> Model:
    """The model, lifted unless ``opts`` says not; a lifted one also sets LIFTED_DEFAULTS in ``opts`` where the
    caller (``given``) set neither option."""
    model = build_model(problem, lifted=bool(opts["lift"]))
    if model.lift is not None:
        opts.update({k: v for k, v in LIFTED_DEFAULTS.items() if k not in given})
    return model


def trace(problem: Problem, **options: Any) -> tuple[PartResult, list]:
    """One part (the whole initial box), with every step's enclosures recorded (for tests and plots)."""
    opts = {**DEFAULTS, **options}
    model = _model(problem, opts, options)
    preds = compile_spec(problem.spec, list(problem.dynamics.states))  # type: ignore[attr-defined]
    run = _Run(problem, model, preds, opts, math.inf, None, None, None, record=[])
    with np.errstate(all="ignore"):
        part = run_part(run, root_start(run, problem.initial_box.lower.copy(), problem.initial_box.upper.copy()))
    assert run.record is not None
    return part, run.record


def split_zonotope(z: Zonotope, j: int) -> tuple[Zonotope, Zonotope]:
    """Z = Z₁ ∪ Z₂ with β_j ∈ [−1, 0] and [0, 1]: centres c ∓ g_j/2, generator g_j/2 (exact), plus a box
    covering the rounding of the new centres (|fl(c ∓ g_j/2) − (c ∓ g_j/2)| ≤ u |fl(·)|)."""
    half = 0.5 * z.g[:, j]
    g = z.g.copy()
    g[:, j] = half
    out = []
    for sign in (-1.0, 1.0):
        c = z.c + sign * half
        out.append(Zonotope(c, g.copy()).add_box(safe_up(2 * U * np.abs(c))))
    return out[0], out[1]


def _presplit(start: Start, sibling: PartResult) -> tuple[Start, Start] | None:
    """Bisect a part that has not been run at its own start, along the generator its failed sibling's linear
    flow (from the same start time to the sibling's failure) stretches most."""
    if start.z.g.shape[1] == 0 or not sibling.seg_linear:
        return None
    flow = np.eye(start.z.dim)
    for lin in sibling.seg_linear:
        flow = lin @ flow
    g = start.z.g
    score = np.abs(flow @ g).sum(axis=0) + 1e-12 * np.abs(g).sum(axis=0)
    j = int(np.argmax(score))
    if not np.any(g[:, j] != 0):
        return None
    a, b = split_zonotope(start.z, j)
    w = 0.5 * start.weight
    return (Start(a, start.k0, start.running.copy(), start.where_t.copy(), w),
            Start(b, start.k0, start.running.copy(), start.where_t.copy(), w))


def _pair(halves: tuple[Start, Start], depth: int) -> tuple[Start, Start]:
    """Link the two halves of one split and set their depth (for PRESPLIT)."""
    halves[0].sibling, halves[1].sibling = halves[1], halves[0]
    halves[0].depth = halves[1].depth = depth
    return halves


def _split(part: PartResult) -> tuple[Start, Start] | None:
    """Bisect the part's zonotope at a segment start, along the generator its linear flow to the failure
    stretches most. Where: the latest segment start at which the set was at most SPLIT_SIZE of its size at
    the failure (so the halves are re-propagated only from there), else the part's own start."""
    if not part.checkpoints:
        return None
    pick = 0
    for idx, (_k, zk, _r, _w) in enumerate(part.checkpoints):
        if float(zk.radius().sum()) <= SPLIT_SIZE * part.last_size:
            pick = idx
    k, zk, running, where_t = part.checkpoints[pick]
    if zk.g.shape[1] == 0:
        return None
    flow = np.eye(zk.dim)
    for lin in part.seg_linear[pick:]:
        flow = lin @ flow
    score = np.abs(flow @ zk.g).sum(axis=0) + 1e-12 * np.abs(zk.g).sum(axis=0)
    j = int(np.argmax(score))
    if not np.any(zk.g[:, j] != 0):
        return None
    a, b = split_zonotope(zk, j)
    w = 0.5 * part.start.weight
    return (Start(a, k, running.copy(), where_t.copy(), w), Start(b, k, running.copy(), where_t.copy(), w))


def _open_region(problem: Problem, unproven: list[Start]) -> tuple[dict[str, list[float]], str]:
    """Where in X_init the unproven parts lie: the hull of their start boxes (parts that start at t = 0) per state,
    and a clause for the message naming the states it narrows (empty when every part was proven).

    A user can then look there (simulate, falsify, or split the problem) instead of at all of X_init.
    """
    boxes = [part.z.box() for part in unproven if part.k0 == 0]
    if not boxes:
        later = len(unproven)
        return {}, (f"; {later} unproven part(s) start after t = 0" if later else "")
    n = problem.n
    x_lo, x_hi = problem.initial_box.lower, problem.initial_box.upper
    # the start boxes are outward-rounded: what they hold beyond X_init by a few ulps starts no trajectory
    lo = np.maximum(np.min([b[0][:n] for b in boxes], axis=0), x_lo)
    hi = np.minimum(np.max([b[1][:n] for b in boxes], axis=0), x_hi)
    names = problem.state_names
    region = {name: [float(a), float(b)] for name, a, b in zip(names, lo, hi)}
    width = np.maximum(x_hi - x_lo, 0.0)
    narrowed = [i for i in range(n) if width[i] > 0 and (hi[i] - lo[i]) < width[i] * (1 - 1e-9)]
    where = ", ".join(f"{names[i]} ∈ [{lo[i]:.6g}, {hi[i]:.6g}]" for i in narrowed) or "spread over all of X_init"
    later = len(unproven) - len(boxes)
    return region, (f"; unproven: {where} (hull of {len(boxes)} open part(s)"
                    + (f", and {later} starting after t = 0" if later else "") + ")")


def _pace(fraction: float, seconds: float) -> str:
    """Where a run stopped part-way with parts still being proven: how long the rest would take at the pace so far
    (a forecast, not a promise: the parts left may be harder or split more), so a user can choose a time limit."""
    if not (0.05 <= fraction < 1.0) or seconds <= 0:
        return ""
    more = seconds * (1.0 - fraction) / fraction
    return (f"; at the pace so far ({100 * fraction:.3g} % in {seconds:.3g} s) the rest would take about {more:.2g} s "
            "more with a longer time limit")


def verify_reach_impl(problem: Problem, eps: float, time_limit: float | None, budget: float | None,
                      cancel: Callable[[], bool] | None, progress: Callable[[float, int], None] | None,
                      options: dict[str, Any]) -> VerificationResult:
    start = _time.monotonic()
    unknown = set(options) - set(DEFAULTS)
    if unknown:
        raise InputError(f"reach: unknown option(s) {sorted(unknown)}; known: {sorted(DEFAULTS)}")
    opts = {**DEFAULTS, **options}
    for key, value in opts.items():
        if isinstance(value, bool) or not isinstance(value, (int, float)) or not math.isfinite(value) or value < 0 \
                or (value == 0 and key not in ("refine", "third", "lift")):
            raise InputError(f"reach: option {key} must be a positive number, got {value!r}")
    if not isinstance(eps, (int, float)) or not math.isfinite(eps) or eps <= 0:
        raise InputError(f"eps must be a positive number, got {eps!r}")
    if time_limit is not None and not (math.isfinite(time_limit) and time_limit > 0):
        raise InputError(f"time limit must be a positive number of seconds, got {time_limit!r}")
    if budget is not None and not (math.isfinite(budget) and budget > 0):
        raise InputError(f"budget must be a positive number, got {budget!r}")
    model = _model(problem, opts, options)
    preds = compile_spec(problem.spec, list(problem.dynamics.states))  # type: ignore[attr-defined]
    deadline = start + time_limit if time_limit is not None else math.inf
    run = _Run(problem, model, preds, opts, deadline, cancel, progress, budget)
    queue: list[Start] = [root_start(run, problem.initial_box.lower.copy(), problem.initial_box.upper.copy())]
    finished: list[PartResult] = []
    failed: PartResult | None = None
    stopped = ""
    splits = 0
    presplits = 0
    failed_at: dict[int, PartResult] = {}  # depth → the last part that failed there
    proven_at: set[int] = set()  # depths where some part was proven
    last: PartResult | None = None
    current: Start | None = None  # the part being run (unproven if the run stops inside it)
    stepjit.SWITCH.deadline = deadline if math.isfinite(deadline) else None
    with np.errstate(all="ignore"):
        try:
            while queue:
                nxt = queue.pop()
                current = nxt
                hint = nxt.presplit
                if hint is None and PRESPLIT and nxt.depth in failed_at and nxt.depth not in proven_at:
                    hint = failed_at[nxt.depth]  # the depth rule
                if hint is not None and hint.start.k0 == nxt.k0 \
                        and len(finished) + len(queue) + 2 <= int(opts["max_parts"]):
                    pre = _presplit(nxt, hint)
                    if pre is not None:
                        splits += 1
                        presplits += 1
                        queue.extend(_pair(pre, nxt.depth + 1)[::-1])
                        continue
                part = run_part(run, nxt)
                current = None
                last = part
                if part.bound > 0:
                    proven_at.add(nxt.depth)
                    part.checkpoints, part.seg_linear = [], []  # only a split needs them (_split, _presplit)
                    finished.append(part)
                    run.done_fraction += part.start.weight
                    continue
                halves = _split(part) if len(finished) + len(queue) + 2 <= int(opts["max_parts"]) else None
                part.checkpoints = []  # a zonotope per segment: kept, they made long runs grow by ~1 MB a part
                if halves is None:
                    failed = part
                    break
                splits += 1
                sib = part.start.sibling
                if PRESPLIT and sib is not None and sib.presplit is None and any(q is sib for q in queue):
                    sib.presplit = part  # its sibling failed: split it before running it
                failed_at[nxt.depth] = part
                queue.extend(_pair(halves, nxt.depth + 1)[::-1])
        except _Stop as exc:
            stopped = str(exc)
        finally:
            stepjit.SWITCH.deadline = None
    wall = _time.monotonic() - start
    parts_total = len(finished) + len(queue) + (1 if failed is not None else 0) + (1 if stopped else 0)
    proven = failed is None and not stopped and not queue
    if proven:
        bound = min(p.bound for p in finished)
    elif failed is not None and all(math.isfinite(p.bound) for p in [*finished, failed]) and not queue:
        bound = min(p.bound for p in [*finished, failed])
    else:
        bound = -math.inf
    tight = min(finished + ([failed] if failed is not None else []), key=lambda p: p.bound, default=last)
    atom_label = ""
    if tight is not None and tight.tightest_atom >= 0:
        atom_label = problem.spec.atoms[tight.tightest_atom].describe()
    lifted = describe_lift(model.lift, problem.state_names)
    unproven = [*queue, *([failed.start] if failed is not None else []), *([current] if stopped and current is not None else [])]
    open_box, open_note = _open_region(problem, unproven)
    coverage: dict[str, Any] = {
        "method": "reach: zonotopes, conservative linearisation with interval Lagrange remainder (docs/reach.md)",
        "g_lower_bound": bound,
        "tightest": {"time": tight.tightest_time if tight else math.nan, "predicate": atom_label},
        "steps": run.steps,
        "max_generators": max((p.max_generators for p in finished + ([last] if last else [])), default=0),
        "splits": splits,
        "presplits": presplits,
        "parts_total": parts_total,
        "parts_proven": len(finished),
        "proven_fraction": run.done_fraction,
        "remainder": max((p.max_remainder for p in finished + ([last] if last else [])), default=0.0),
        "time_reached": last.time_reached if last else 0.0,
        "horizon_time": problem.dt * problem.horizon,
        "options": opts,
        "lifted": lifted,
        "open_parts": len(unproven),
        "open_box": open_box,
    }
    checks = [
        "dynamics: symbolic; f, its Jacobian, Hessians and J·f enclosed by outward-rounded interval arithmetic (core/interval.py)",
        "a-priori enclosure of every step by the Picard–Lindelöf test box(Z) + [0, h]·F(T) ⊆ T",
        "Lagrange remainder ½(z−z*)ᵀH(ξ)(z−z*) over hull(T, z*); e^{Ah} and ∫e^{As}ds by Taylor series with rigorous tail",
        "float rounding of every product that could shrink a set is added as a box (docs/reach.md, Rounding)",
        "inputs: any value in U, constant on each segment of length dt, independent across segments",
        "every step's a-priori box lies in the state box X widened by 1e-8 of its width (else: cannot verify)",
        "spec bounded over continuous time on every step's time-interval enclosure; final at T",
        "no a-posteriori error estimate is used",
    ]
    if lifted:
        checks.append("lifted coordinates (docs/reach.md, Lifting): " + "; ".join(lifted) + "; re-enclosed from the "
                      "x-rows after every step (K by interval arithmetic, a·σ + b ± e with e by a mean-value form on "
                      f"{PIECES} pieces of σ's range, roundings as boxes)")
    if proven:
        verdict = Verdict.VERIFIED
        message = (f"reach: proven g ≥ {bound:.6g} > 0 for every trajectory ({len(finished)} part(s), "
                   f"{run.steps} steps, tightest at t = {coverage['tightest']['time']:.4g} on {atom_label})")
    elif stopped:
        message = (f"reach: stopped at the {stopped} after {run.steps} steps; {len(finished)} of {parts_total} part(s) "
                   f"proven ({100 * run.done_fraction:.3g} % of X_init), last part reached t = {coverage['time_reached']:.4g}"
                   f"{open_note}{_pace(run.done_fraction, wall) if stopped == 'time limit' else ''}")
        verdict = Verdict.INCONCLUSIVE
    else:
        verdict = Verdict.INCONCLUSIVE
        why = failed.reason if failed is not None else "no part"
        message = f"reach: cannot prove the spec ({why}); {len(finished)} part(s) proven, {splits} split(s){open_note}"
    return VerificationResult(
        verdict=verdict, message=message, problem=problem.name, mode="reach", eps=float(eps),
        robustness=bound, budget=budget, wall_time=wall, params=dict(problem.params),
        input_box=problem.input_box.to_list(), problem_summary=problem.summary(), checks=checks,
        coverage=coverage, counts={"steps": run.steps, "parts": parts_total},
    )
