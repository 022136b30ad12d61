"""verify(problem, eps) → VerificationResult: the ε-relaxed problem of §4, decided soundly.

With no method named, verify() runs ``auto`` (core/auto.py), which picks among the methods below; this
module is the entry point and the uniform search (the paper's method). Its steps: bound the dynamics
(Lipschitz constants), pick a transformation (Theorem 3) and dispersions (§4.2), spend a reserved part
of ε on the numerics (integration error and checking the spec at sampled instants), search (§3), then
re-check the constants over the box the trajectories actually reached and decide:

* ``verified``     no chain has ĝ < ε and λα_x + γα_u + margin/L_b < σ (Theorems 1–3);
* ``falsified``    a chain whose reference re-simulation has g < 0 (a genuine witness);
* ``inconclusive`` only relaxed falsifiers (ĝ < ε), or the RC inequality does not hold;
* ``over_budget``  the dispersions ε demands exceed the work budget.
"""

from __future__ import annotations

import math
import os
import time
from collections.abc import Callable
from dataclasses import dataclass
from typing import Any

import numpy as np

from . import methods, reference
from .auto import verify_auto
from .dispersion import SamplingPlan, choose_plan, make_plan, min_eps_for_budget, round_up, search_transform
from .dynamics import BatchRHS, SymbolicDynamics
from .errors import InputError
from .integrate import integrate_segments
from .lipschitz import GrowthBound, IntervalLipschitzBound, IntervalLogNormBound, LipschitzConstants, UserLipschitzBound
from .methods import BOUNDS, DEFAULT_BUDGET, DEFAULT_RESERVE, MAX_STEPS, METHODS, Adaptive, Auto, Method, Reach, Uniform
from .problem import MODES, Box, Problem, Transform
from .rc import RCCoefficients, rc_coefficients
from .result import Margin, UniformCertificate, Verdict, VerificationResult, Witness
from .sampling import grid
from .search import Chain, GenuineCheck, Search, SearchOutcome, SearchSetup, predicted_memory
from .spec import PredicateFn
from .spec_bounds import SpecConstants, default_eps, round_down, spec_constants

__all__ = ["BOUNDS", "DEFAULT_BUDGET", "DEFAULT_RESERVE", "MAX_STEPS", "METHODS", "SpecConstants", "prepare", "verify"]

_SHARED_BOUND = IntervalLipschitzBound()
_SHARED_LOGNORM = IntervalLogNormBound(_SHARED_BOUND)

#: the old private name, still read by test/test_robust_numerics.py (core code imports spec_bounds)
_spec_constants = spec_constants

#: what a run may use before it starts: bytes (else this fraction of the memory available now)
MEMORY_ENV, MEMORY_FRACTION = "RC_VERIFIER_MAX_MEMORY", 0.5
#: seconds a run without a time limit may be predicted to take, at the fastest (compiled) rate
SECONDS_ENV, DEFAULT_MAX_SECONDS = "RC_VERIFIER_MAX_SECONDS", 3600.0
#: the compiled kernel (and its parallel variant) at best this much faster than the numpy rate measured
COMPILED_SPEEDUP = 10.0
#: per integrator call: the search's own bookkeeping (classify, push, hull), seconds (measured ≈ 0.1–0.3 ms)
CALL_OVERHEAD_S = 2e-4
#: runs predicted longer than this get their predicted cost announced before the first integration
ANNOUNCE_AFTER_S = 1.0

#: notice(kind, text): "stage" names what the run is doing now (a caller may show it if it lasts);
#: "plan" is the predicted cost, sent before the first integration of a run predicted > 1 s
NoticeHook = Callable[[str, str], None]


def memory_cap() -> float:
    """Bytes a run may plan to hold: $RC_VERIFIER_MAX_MEMORY (e.g. 8G), else half the memory available now."""
    text = os.environ.get(MEMORY_ENV, "").strip()
    if text:
        units = {"K": 2**10, "M": 2**20, "G": 2**30, "T": 2**40}
        scale = units.get(text[-1].upper(), 1)
        try:
            value = float(text[:-1] if scale != 1 else text) * scale
        except ValueError:
            value = math.nan
        if not (math.isfinite(value) and value > 0):
            raise InputError(f"${MEMORY_ENV} must be a number of bytes > 0 (suffix K, M, G or T allowed), got {text!r}")
        return value
    available = None
    try:
        with open("/proc/meminfo", encoding="ascii") as fh:
            for line in fh:
                if line.startswith("MemAvailable:"):
                    available = float(line.split()[1]) * 1024
                    break
    except OSError:
        pass
    if available is None:
        try:
            available = float(os.sysconf("SC_AVPHYS_PAGES") * os.sysconf("SC_PAGE_SIZE"))
        except (ValueError, OSError, AttributeError):
            available = 8.0 * 2**30
    return MEMORY_FRACTION * available


def seconds_cap() -> float:
    """Seconds a run without a time limit may be predicted to take: $RC_VERIFIER_MAX_SECONDS, else one hour."""
    text = os.environ.get(SECONDS_ENV, "").strip()
    if not text:
        return DEFAULT_MAX_SECONDS
    try:
        value = float(text)
    except ValueError:
        value = math.nan
    if not (math.isfinite(value) and value > 0):
        raise InputError(f"${SECONDS_ENV} must be a number of seconds > 0, got {text!r}")
    return value


def _bytes(value: float) -> str:
    for unit, size in (("TB", 1e12), ("GB", 1e9), ("MB", 1e6), ("kB", 1e3)):
        if value >= size:
            return f"{value / size:.3g} {unit}"
    return f"{value:.0f} B"


def check_horizon(problem: Problem) -> None:
    """Refuse, in microseconds, a horizon whose single chain would not fit in memory (any method).

    Every method keeps at least one chain of K segments (a witness, the error cross-check):
    a horizon of 1e9 used to end after minutes with a MemoryError traceback.
    """
    need = predicted_memory(problem.n, problem.m, 0, 1, 1, problem.horizon, "tree", 0.0)
    cap = memory_cap()
    if need > cap:
        raise InputError(
            f"horizon K = {problem.horizon}: even one chain of K segments needs about {_bytes(need)}, more than the "
            f"{_bytes(cap)} a run may use (${MEMORY_ENV}); use fewer, longer segments (a smaller horizon, a larger dt)"
        )


@dataclass
class Cost:
    """The predicted cost of one uniform search, before it starts."""

    segments: float
    steps: int
    calls: float  # integrator calls (one per chunk and depth, at least one per depth)
    seconds: float  # at the numpy rate measured on this machine, now
    seconds_fastest: float  # if the compiled kernel reached COMPILED_SPEEDUP
    memory: float  # bytes, peak
    memory_cap: float

    def describe(self) -> str:
        return (
            f"predicted {self.segments:.3g} segments × {self.steps} RK steps in {self.calls:.3g} batches: about "
            f"{_duration(self.seconds)} (at least {_duration(self.seconds_fastest)} with the compiled kernel), "
            f"peak memory about {_bytes(self.memory)} (cap {_bytes(self.memory_cap)})"
        )


def _duration(seconds: float) -> str:
    if not math.isfinite(seconds):
        return "forever"
    if seconds >= 86400 * 365:
        return f"{seconds / (86400 * 365):.3g} years"
    if seconds >= 86400:
        return f"{seconds / 86400:.3g} days"
    if seconds >= 3600:
        return f"{seconds / 3600:.3g} h"
    return f"{seconds:.3g} s"


def _rates(f: BatchRHS, problem: Problem) -> tuple[float, float]:
    """(seconds per column-step of a wide batch, seconds per step of one column), measured with numpy.

    Why measured: the cost of one right-hand side evaluation spans 6 orders of magnitude between
    a double integrator and a generated 200-state model. A few ms for small problems; an
    expensive one stops after the one-column probe. Remembered per dynamics object, not per parameter
    values: the rates only predict cost (memory and time refusals), never a bound, and a gain update
    changes a few numbers, not the cost of an evaluation (measuring again added ~8 ms per new gain).
    """
    key = (id(problem.dynamics), problem.n, problem.m)
    known = _RATES.get(key)
    if known is not None and known[0] is problem.dynamics:
        return known[1]
    rates = _measure_rates(f, problem)
    if len(_RATES) >= 64:
        _RATES.pop(next(iter(_RATES)))
    _RATES[key] = (problem.dynamics, rates)  # holding the object keeps its id from being reused
    return rates


#: measured integration rates, by dynamics object (see _rates)
_RATES: dict[tuple, tuple[object, tuple[float, float]]] = {}


def _measure_rates(f: BatchRHS, problem: Problem) -> tuple[float, float]:
    x0 = 0.5 * (problem.initial_box.lower + problem.initial_box.upper)
    u0 = 0.5 * (problem.input_box.lower + problem.input_box.upper) if problem.m else np.zeros(0)
    inv = np.ones(problem.n)
    t0 = time.perf_counter()
    integrate_segments(f, x0[:, None].copy(), u0[:, None].copy(), problem.dt, 2, 0.0, inv, kernel="numpy")
    one = (time.perf_counter() - t0) / 2
    if one > 0.05:
        return one, one
    width = int(max(64, min(4096, 65536 // max(1, problem.n))))
    x = np.repeat(x0[:, None], width, axis=1)
    u = np.repeat(u0[:, None], width, axis=1)
    t0 = time.perf_counter()
    integrate_segments(f, x, u, problem.dt, 2, 0.0, inv, kernel="numpy")
    wide = (time.perf_counter() - t0) / (2 * width)
    return wide, one


def predict_cost(prep: Prepared, plan: SamplingPlan, steps: int, f: BatchRHS) -> Cost:
    """Segments × steps at the measured rate, plus the per-batch overhead; memory from the search's shapes."""
    p = prep.problem
    su = max(1.0, float(plan.n_inputs))
    chunk = max(1, min(4096, int(32768 // min(su, 2**31))))
    calls = p.horizon + plan.predicted_segments / (chunk * su)
    wide, one = _rates(f, p)
    per_call = steps * (one + 2e-5) + CALL_OVERHEAD_S
    seconds = plan.predicted_segments * steps * wide + calls * per_call
    fastest = plan.predicted_segments * steps * wide / COMPILED_SPEEDUP + calls * per_call
    atoms = len(p.spec.atoms)
    memory = predicted_memory(p.n, p.m, atoms, plan.n_init, su, p.horizon, prep.mode, plan.predicted_cells, chunk)
    return Cost(plan.predicted_segments, steps, calls, seconds, fastest, memory, memory_cap())


@dataclass
class Prepared:
    """A problem ready to search: constants, transformation, RC coefficients, predicates."""

    problem: Problem
    eps: float
    mode: str
    l_b: float
    transform: Transform
    transform_source: str
    constants: LipschitzConstants
    rc: RCCoefficients
    predicates: list[PredicateFn]
    atom_rates: list[float]  # sup |d/dt h(x(t), t)| per atom (0 for final atoms)
    bound: GrowthBound


def _resolve_eps(eps: float | None, problem: Problem) -> tuple[float, str, str]:
    """A checked ε, where it came from (``result.eps_source``: given, problem, derived) and, where derived, why that
    one (spec_bounds.default_eps)."""
    source, reason = "given", ""
    if eps is None:
        source = "problem" if problem.default_eps is not None else "derived"
        eps, why = default_eps(problem)
        reason = why if source == "derived" else ""
    try:
        eps = float(eps)
    except (TypeError, ValueError):
        raise InputError(f"ε must be a number, got {eps!r}") from None
    if not math.isfinite(eps) or eps <= 0:
        raise InputError(f"ε must be a finite number > 0, got {eps}")
    return eps, source, reason


def prepare(
    problem: Problem,
    eps: float | None = None,
    mode: str | None = None,
    transform: Transform | str | None = "auto",
    bound: GrowthBound | str | None = None,
    reserve: float = DEFAULT_RESERVE,
    deadline: float | None = None,
) -> Prepared:
    """Constants, transformation and RC coefficients for one run (no search yet; ``deadline`` cuts the T search short)."""
    eps = _resolve_eps(eps, problem)[0]
    mode = mode or problem.default_mode
    if mode not in MODES:
        raise InputError(f"mode must be one of {MODES}, got {mode!r}")
    symbolic = isinstance(problem.dynamics, SymbolicDynamics)
    if bound in (None, "norm", "paper"):  # "paper": the old name of "norm"
        bound = _SHARED_BOUND if symbolic else UserLipschitzBound()
    elif bound == "lognorm":
        if not symbolic:
            raise InputError("the logarithmic-norm bound needs symbolic dynamics (black-box problems bring their own constants)")
        bound = _SHARED_LOGNORM
    elif isinstance(bound, str):
        raise InputError(f"bound must be one of {BOUNDS[:2]}, got {bound!r}")
    kind = "lognorm" if getattr(bound, "name", "") == "lognorm" else "norm"
    identity = Transform.identity(problem.n, problem.m)
    base = bound.constants(problem, identity, problem.state_box)
    over_x = spec_constants(problem, problem.state_box, base.rate)
    predicates, atom_rates, l_b = over_x.predicates, over_x.atom_rates, over_x.l_b
    if isinstance(transform, Transform):
        transform.check(problem.n, problem.m)
        chosen, source = transform, "given"
    elif transform in (None, "identity"):
        chosen, source = identity, "identity (Theorem 2)"
    elif problem.transform is not None:
        chosen, source = problem.transform, "from the problem definition"
    elif symbolic and isinstance(bound, IntervalLipschitzBound):
        eb = bound.entry_bounds(problem, problem.state_box)
        chosen = search_transform(problem, eb, eps, l_b, mode, reserve, kind=kind, deadline=deadline)
        source = "searched over diagonal T_x, T_u (Theorem 3) for the fewest predicted segments"
        if _cost(problem, identity, bound, eps, l_b, mode, reserve) <= _cost(problem, chosen, bound, eps, l_b, mode, reserve):
            chosen, source = identity, "identity (Theorem 2): no diagonal transformation predicted fewer segments"
    else:
        chosen, source = identity, "identity (user-given constants hold only without a transformation)"
    constants = bound.constants(problem, chosen, problem.state_box)
    rc = rc_coefficients(constants.l_x, constants.l_u, problem.dt, problem.horizon, chosen, eps, l_b, problem.m > 0, constants.kind)
    return Prepared(problem, eps, mode, l_b, chosen, source, constants, rc, predicates, atom_rates, bound)


def _cost(problem: Problem, t: Transform, bound: GrowthBound, eps: float, l_b: float, mode: str, reserve: float) -> float:
    c = bound.constants(problem, t, problem.state_box)
    rc = rc_coefficients(c.l_x, c.l_u, problem.dt, problem.horizon, t, eps, l_b, problem.m > 0, c.kind)
    return choose_plan(problem, t, rc, mode, reserve).predicted_segments


def plan_for(prep: Prepared, alpha_x: float | None, alpha_u: float | None, reserve: float) -> SamplingPlan:
    """User-given dispersions, or the cheapest admissible ones."""
    problem = prep.problem
    if alpha_x is None and alpha_u is None:
        return choose_plan(problem, prep.transform, prep.rc, prep.mode, reserve)
    auto = choose_plan(problem, prep.transform, prep.rc, prep.mode, reserve)
    ax = auto.alpha_x if alpha_x is None else float(alpha_x)
    au = auto.alpha_u if alpha_u is None else float(alpha_u)
    for label, value in (("--alpha-x", ax), ("--alpha-u", au)):
        if not math.isfinite(value) or value < 0:
            raise InputError(f"{label} must be a finite number >= 0, got {value}")
    if prep.mode == "grid" and ax <= 0:
        raise InputError("--alpha-x must be > 0 in grid mode (it is the cell size)")
    if ax == 0 and np.any(problem.initial_box.widths > 0):
        raise InputError("--alpha-x must be > 0 when X_init is not a point")
    if au == 0 and problem.m and np.any(problem.input_box.widths > 0):
        raise InputError("--alpha-u must be > 0 when U is not a point")
    return make_plan(problem, prep.transform, ax, au, prep.mode)


def _choose_steps(atom_rates: list[float], growth: float, dt: float, slack: float) -> int:
    """RK steps per segment so that checking the spec at sampled instants costs ≤ 60% of the slack."""
    rate = max(atom_rates, default=0.0)
    steps = max(8, math.ceil(4 * growth * dt))
    if rate > 0 and slack > 0:
        steps = max(steps, math.ceil(dt * rate / (2 * 0.6 * slack)))
    return min(MAX_STEPS, steps)


def _margin(prep: Prepared, out: SearchOutcome, steps: int, rc: RCCoefficients, rates: list[float], scale: float) -> Margin:
    t = prep.transform
    err_end = out.err_end * scale
    err_max = out.err_max * scale
    l_b = prep.eps / rc.sigma  # L_b in force (re-derived over the reached box when trajectories left X)
    integration = l_b * (rc.lam * err_end / t.tx_inv_norm + t.tx_norm * err_max) if (err_end or err_max) else 0.0
    h = prep.problem.dt / steps
    time_sampling = max((r * h / 2 for r in rates), default=0.0)
    return Margin(
        integration=integration,
        time_sampling=time_sampling,
        err_end=err_end,
        err_max=err_max,
        substeps=steps,
        method=(
            "Dormand–Prince 5(4), fixed steps; local errors estimated by the embedded 4th-order solution and "
            "propagated with e^{L h} in transformed coordinates (an a-posteriori estimate, not interval-validated); "
            "spec checked at every step, with rate·h/2 between samples"
        ),
    )


#: verify()'s old flat keywords: given, they are mapped onto the method object (methods.resolve)
_UNSET: Any = object()


def verify(
    problem: Problem,
    eps: float | None = None,
    method: str | Method | None = None,
    *,
    time_limit: float | None = None,
    cancel: Callable[[], bool] | None = None,
    progress: Callable[[float, int], None] | None = None,
    notice: NoticeHook | None = None,
    mode: str | None = None,
    search: str | None = _UNSET,
    alpha_x: float | None = _UNSET,
    alpha_u: float | None = _UNSET,
    transform: Transform | str | None = _UNSET,
    budget: float = _UNSET,
    reserve: float = _UNSET,
    stop_at_first: bool = _UNSET,
    bound: GrowthBound | str | None = _UNSET,
    metric: str = _UNSET,
    reach_options: dict[str, Any] | None = _UNSET,
) -> VerificationResult:
    """Decide the ε-relaxed problem; raise InputError/ProblemError on bad input, Cancelled if cancelled.

    ``method`` is a name (``"auto"``, the default, ``"uniform"``, ``"adaptive"``, ``"reach"``) or an object
    carrying its options (core/methods.py). Omitted, it is auto, unless an option of one method is given
    (``search``, ``alpha_x``, ``transform``, ``bound``, ``reserve``: uniform; ``metric``: adaptive;
    ``reach_options``: reach; see :func:`methods.default_for`). ``Uniform(search=, bound=,
    alpha_x=, alpha_u=, transform=, budget=, reserve=, stop_at_first=)`` is the paper's search (§3)
    at the dispersions the RC inequality demands; ``Adaptive(metric=, budget=)`` refines cells where
    their own bound is too coarse (docs/adaptive.md); ``Reach(max_step=, …)`` is set-based
    reachability (docs/reach.md); ``Auto(budget=)`` runs the cheap uniform search (≤ 4 states), a
    falsification probe, reach, adaptive, until one decides (core/auto.py; 120 s without a time limit).

    Run controls: every method honours ``time_limit`` (seconds; the run then says how far it got,
    an ``inconclusive`` verdict, never a proof), ``cancel()``, ``progress(fraction, count)`` and
    ``notice(kind, text)`` (what the run is doing and its predicted cost, see NoticeHook). Before it
    starts, the uniform search predicts its memory and time and refuses (InputError, one line) what
    cannot fit: memory above :func:`memory_cap`, or, without a time limit, more than :func:`seconds_cap`.

    The flat keywords (``search``, ``alpha_x``, ``bound``, ``budget``, ``metric``, ``reach_options``, …) still
    set the named method's options for this release: see :func:`methods.resolve` (a DeprecationWarning
    where they conflict with the method object or belong to another method). ``mode`` is deprecated:
    tree/grid is ``search``, adaptive/reach/auto is ``method``.

    Floating-point warnings are silenced: every place where an overflow matters checks for
    non-finite values itself and raises an error that names the problem.
    """
    given = {
        k: v
        for k, v in (
            ("search", search), ("alpha_x", alpha_x), ("alpha_u", alpha_u), ("transform", transform), ("budget", budget), ("reserve", reserve),
            ("stop_at_first", stop_at_first), ("bound", bound), ("metric", metric), ("reach_options", reach_options),
        )
        if v is not _UNSET
    }
    spec = methods.resolve(method, mode, **given)
    if time_limit is not None and not (isinstance(time_limit, (int, float)) and time_limit > 0 and math.isfinite(time_limit)):
        raise InputError(f"time limit must be a finite number of seconds > 0, got {time_limit}")
    check_horizon(problem)
    resolved, source, reason = _resolve_eps(eps, problem)
    result = _dispatch(problem, resolved, spec, time_limit, cancel, progress, notice)
    result.eps_source = source
    if reason:  # ε was not given and the problem names none: say which one the run used, and why
        result.checks.insert(0, f"ε = {resolved:g}: {reason}")
    return result


def _dispatch(
    problem: Problem,
    eps: float,
    spec: Method,
    time_limit: float | None,
    cancel: Callable[[], bool] | None,
    progress: Callable[[float, int], None] | None,
    notice: NoticeHook | None,
) -> VerificationResult:
    """The run of the method ``spec`` names, at a checked ε."""
    # adaptive and reach are imported when asked for, to keep a first run light (issue 16), not to hide a cycle:
    # none of them imports this module (test_adaptive checks adaptive; auto gets ``run=verify``). auto, the
    # default, is imported with this module: its import (≈ 10 ms: auto, falsify) belongs to the engine's.
    if isinstance(spec, Auto):
        return verify_auto(
            problem, eps, budget=spec.budget, time_limit=time_limit, stop_at_first=spec.stop_at_first,
            cancel=cancel, progress=progress, run=verify,
        )
    if isinstance(spec, Reach):
        from .reach import verify_reach

        return verify_reach(
            problem, eps, time_limit=time_limit, budget=spec.budget, cancel=cancel, progress=progress,
            **spec.options(),
        )
    if isinstance(spec, Adaptive):
        from .adaptive import verify_adaptive

        return verify_adaptive(
            problem, eps, time_limit=time_limit, budget=spec.budget, metric=spec.metric,
            stop_at_first=spec.stop_at_first, cancel=cancel, progress=progress,
        )
    assert isinstance(spec, Uniform)
    with np.errstate(all="ignore"):
        return _verify(
            problem, eps, spec.search or None, spec.alpha_x, spec.alpha_u, spec.transform, spec.budget, spec.reserve,
            spec.stop_at_first, spec.bound, cancel, progress, time_limit, notice,
        )


def _verify(
    problem: Problem,
    eps: float | None,
    mode: str | None,
    alpha_x: float | None,
    alpha_u: float | None,
    transform: Transform | str | None,
    budget: float,
    reserve: float,
    stop_at_first: bool,
    bound: GrowthBound | str | None,
    cancel: Callable[[], bool] | None,
    progress: Callable[[float, int], None] | None,
    time_limit: float | None = None,
    notice: NoticeHook | None = None,
) -> VerificationResult:
    started = time.perf_counter()
    deadline = None if time_limit is None else started + float(time_limit)
    if not (isinstance(budget, (int, float)) and budget > 0 and not math.isnan(budget)):
        raise InputError(f"budget must be a positive number of segments, got {budget}")
    if not 0 < reserve < 1:
        raise InputError(f"reserve must be in (0, 1), got {reserve}")
    if notice is not None:
        notice("stage", f"bounding the dynamics ({problem.n} states, {problem.m} inputs) and choosing the dispersions")
    if bound == "auto":
        prep, plan = _cheapest(problem, eps, mode, transform, alpha_x, alpha_u, reserve, deadline)
    else:
        prep = prepare(problem, eps, mode, transform, bound, reserve, deadline)
        plan = plan_for(prep, alpha_x, alpha_u, reserve)
    result = _base_result(prep, plan, budget)
    if deadline is not None and time.perf_counter() >= deadline:
        # the limit passed while preparing: the transformation may be a cut-short search's, so no
        # over-budget figure either (it would rest on that transformation)
        result.wall_time = time.perf_counter() - started
        _timed_out(result, prep, plan, SearchOutcome(timed_out=True), float(time_limit or 0.0), result.wall_time, "while preparing")
        return result
    if plan.predicted_segments > budget:
        smallest = min_eps_for_budget(
            problem, prep.transform, prep.constants.l_x, prep.constants.l_u, prep.l_b, budget, prep.mode, reserve, prep.constants.kind
        )
        result.verdict = Verdict.OVER_BUDGET
        result.min_eps_for_budget = smallest
        result.message = (
            f"over budget: ε = {prep.eps:g} needs about {plan.predicted_segments:.3g} segments "
            f"(budget {budget:.3g}); the smallest ε this budget can certify is {smallest:.4g}"
        )
        result.wall_time = time.perf_counter() - started
        return result

    rc = prep.rc
    slack = prep.eps - prep.l_b * rc.lhs(plan.alpha_x, plan.alpha_u)
    steps = _choose_steps(prep.atom_rates, prep.constants.growth, problem.dt, slack)
    f = problem.dynamics.batch(problem.params)
    cost = predict_cost(prep, plan, steps, f)
    _check_cost(cost, prep, plan, time_limit)
    # the predicted time is measured (machine and load): announced, never stored, so results stay deterministic
    result.counts["predicted_memory_bytes"] = int(cost.memory)
    if cost.seconds > ANNOUNCE_AFTER_S and notice is not None:
        notice("plan", cost.describe() + (f"; time limit {time_limit:.3g} s" if time_limit is not None else ""))
    if notice is not None:
        notice("stage", "searching")
    def refines(outcome: SearchOutcome, margin: Margin) -> bool:
        """Whether this attempt is redone with finer steps whatever the cross-check finds (it only raises the margin)."""
        redo = not (outcome.timed_out or outcome.falsifier is not None or margin.total <= 0.9 * slack or steps >= MAX_STEPS or slack <= 0)
        return redo and margin.integration > 0.3 * slack  # then finer = 8 × steps at least, with or without the check

    for attempt in range(3):
        outcome, margin, rc_final, constants, checks, rates = _search_and_check(
            prep, plan, steps, stop_at_first, cancel, progress, deadline, skip_check_if=refines if attempt < 2 else None
        )
        if outcome.timed_out or outcome.falsifier is not None or margin.total <= 0.9 * slack or steps >= MAX_STEPS or slack <= 0:
            break
        # the numerics ate the slack (often: the rates over the reached box are larger): finer steps
        finer = _choose_steps(rates, constants.growth, problem.dt, slack)
        if margin.integration > 0.3 * slack:
            finer = max(finer, steps * 8)
        if finer <= steps:
            break
        steps = min(MAX_STEPS, finer)
    _decide(result, prep, plan, outcome, margin, rc_final, constants, checks, deadline)
    result.wall_time = time.perf_counter() - started
    if outcome.timed_out and result.verdict is not Verdict.FALSIFIED:
        _timed_out(result, prep, plan, outcome, float(time_limit or 0.0), result.wall_time)
    return result


def _check_cost(cost: Cost, prep: Prepared, plan: SamplingPlan, time_limit: float | None) -> None:
    """Refuse, before anything large is allocated, a search that cannot fit in memory or in reason."""
    p = prep.problem
    if cost.memory > cost.memory_cap:
        raise InputError(
            f"ε = {prep.eps:g} needs a search holding about {_bytes(cost.memory)} at its peak ({plan.predicted_segments:.3g} "
            f"segments, {plan.n_init} initial × {plan.n_inputs} input samples, K = {p.horizon}), more than the "
            f"{_bytes(cost.memory_cap)} a run may use (${MEMORY_ENV}): use a larger ε, a smaller horizon"
            + (" or search tree (--search tree)" if prep.mode == "grid" else "")
        )
    limit = seconds_cap()
    if time_limit is None and cost.seconds_fastest > limit:
        raise InputError(
            f"ε = {prep.eps:g}: {cost.describe()}, beyond the {limit:g} s a run without a time limit may take "
            f"(${SECONDS_ENV}): give --time-limit SECONDS for a partial answer, a larger ε, a smaller horizon, or a "
            "--budget below the predicted segments (over budget: it names the smallest ε it can certify)"
        )


def _timed_out(
    result: VerificationResult, prep: Prepared, plan: SamplingPlan, out: SearchOutcome, limit: float, elapsed: float,
    where: str = "",
) -> None:
    """An inconclusive verdict that says the time limit was hit, and how far the search got."""
    predicted = plan.predicted_segments
    fraction = min(1.0, out.segments / predicted) if predicted > 0 else 0.0
    result.verdict = Verdict.INCONCLUSIVE
    result.suggested_eps = None
    low = min(out.min_g, out.lowest_relaxed_g)
    result.robustness = low
    least = f" The least robust chain explored so far has g ≈ {low:.4g}." if math.isfinite(low) else ""
    result.counts["work_fraction"] = fraction
    result.counts["max_depth"] = out.max_depth
    result.message = (
        f"inconclusive: the time limit of {limit:.3g} s was reached {where + ' ' if where else ''}after {elapsed:.3g} s, with {fraction:.3%} of the "
        f"predicted work done ({out.segments} of {predicted:.3g} segments, depth {out.max_depth} of {prep.problem.horizon}"
        f"{', plus ' + str(out.probe_segments) + ' in the dive' if out.probe_segments else ''}); nothing is proven.{least}"
        " More time, a larger ε or --method adaptive may decide."
    )
    result.checks.append(f"time limit {limit:.3g} s reached: the search stopped at {fraction:.3%} of its predicted work")


def _cheapest(
    problem: Problem,
    eps: float | None,
    mode: str | None,
    transform: Transform | str | None,
    alpha_x: float | None,
    alpha_u: float | None,
    reserve: float,
    deadline: float | None = None,
) -> tuple[Prepared, SamplingPlan]:
    """The paper's bound and the one-sided bound: keep the one predicting fewer segments (ties: the paper's)."""
    best: tuple[Prepared, SamplingPlan] | None = None
    kinds = ["norm", "lognorm"] if isinstance(problem.dynamics, SymbolicDynamics) else ["norm"]
    for kind in kinds:
        prep = prepare(problem, eps, mode, transform, kind, reserve, deadline)
        plan = plan_for(prep, alpha_x, alpha_u, reserve)
        if best is None or plan.predicted_segments < best[1].predicted_segments:
            best = (prep, plan)
    assert best is not None
    return best


def _base_result(prep: Prepared, plan: SamplingPlan, budget: float) -> VerificationResult:
    p = prep.problem
    certificate = UniformCertificate(
        search=prep.mode,
        bound=prep.constants.kind,
        alpha_x=plan.alpha_x,
        alpha_u=plan.alpha_u,
        transform=prep.transform.to_dict(),
        transform_source=prep.transform_source,
        l_x=prep.constants.l_x,
        l_u=prep.constants.l_u,
        l_b=prep.l_b,
        lipschitz_source=prep.constants.source,
        lipschitz_sound=prep.constants.sound,
        rc_lambda=prep.rc.lam,
        rc_gamma=prep.rc.gamma,
        sigma=prep.rc.sigma,
    )
    return VerificationResult(
        verdict=Verdict.INCONCLUSIVE,
        message="",
        problem=p.name,
        eps=prep.eps,
        method="uniform",
        certificate=certificate,
        budget=budget,
        counts={
            "predicted_segments": plan.predicted_segments,
            "predicted_nodes": plan.predicted_nodes,
            "predicted_cells": plan.predicted_cells,
            "initial_samples": plan.n_init,
            "input_samples": plan.n_inputs,
            "initial_samples_per_axis": list(plan.init_counts),
            "input_samples_per_axis": list(plan.input_counts),
        },
        params=dict(p.params),
        input_box=p.input_box.to_list(),
        problem_summary=p.summary(),
        checks=list(plan.notes),
    )


def _search_and_check(
    prep: Prepared,
    plan: SamplingPlan,
    steps: int,
    stop_at_first: bool,
    cancel: Callable[[], bool] | None,
    progress: Callable[[float, int], None] | None,
    deadline: float | None = None,
    skip_check_if: Callable[[SearchOutcome, Margin], bool] | None = None,
) -> tuple[SearchOutcome, Margin, RCCoefficients, LipschitzConstants, list[str], list[float]]:
    """One search at ``steps`` RK steps per segment, its constants over the reached box, and the integration cross-check.

    ``skip_check_if(outcome, margin before the check)``: true when the caller redoes this attempt with finer steps
    whatever the check finds, which then is skipped (its DOP853 solve was up to half of a cold paper-2 run); the
    attempt a verdict rests on is always checked.
    """
    p, t = prep.problem, prep.transform
    f = p.dynamics.batch(p.params)
    init_points = grid(p.initial_box, plan.init_counts)
    input_points = grid(p.input_box, plan.input_counts) if p.m else np.zeros((0, 1))
    inv_tx = 1.0 / t.tx

    def check(chain: Chain) -> GenuineCheck:
        w = _witness(prep, f, init_points, input_points, chain)
        return GenuineCheck(w.genuine, w.g, w)

    setup = SearchSetup(
        spec=p.spec,
        predicates=prep.predicates,
        f=f,
        init_points=init_points,
        input_points=input_points,
        dt=p.dt,
        horizon=p.horizon,
        steps=steps,
        growth=prep.constants.growth,
        inv_tx=inv_tx,
        threshold=prep.eps,
        mode=prep.mode,
        cell_side=plan.cell_side,
        cell_origin=p.state_box.lower * inv_tx,
        stop_at_first=stop_at_first,
        reference=check,
        cancel=cancel,
        progress=progress,
        predicted_segments=plan.predicted_segments,
        deadline=deadline,
    )
    outcome = Search(setup).run()
    outcome.notes.append(f"{steps} RK steps per segment")
    if outcome.timed_out:
        # nothing will be claimed but a genuine falsifier (which rests on its own re-simulation)
        return outcome, _margin(prep, outcome, steps, prep.rc, prep.atom_rates, 1.0), prep.rc, prep.constants, [], prep.atom_rates
    # re-check the constants over the box the explored trajectories reached, widened by the RC radius
    checks: list[str] = []
    constants, rc, rates = prep.constants, prep.rc, prep.atom_rates
    scale = 1.0
    if outcome.hull_lo is not None and outcome.hull_hi is not None:
        with np.errstate(over="ignore", invalid="ignore"):
            reached = Box(outcome.hull_lo, outcome.hull_hi).inflate(prep.rc.sigma)
        if not np.all(np.isfinite(reached.widths)):
            raise InputError(f"ε = {prep.eps:g} is too large: the region it lets trajectories reach (σ = {prep.rc.sigma:g}) overflows")
        if not p.state_box.contains(reached):
            box = p.state_box.union(reached)
            names = [n for i, n in enumerate(p.state_names) if reached.lower[i] < p.state_box.lower[i] or reached.upper[i] > p.state_box.upper[i]]
            if not prep.constants.sound:
                checks.append(f"trajectories (widened by σ) leave X in {names}, where the user-given constants are not known to hold")
                rc = RCCoefficients(rc.sigma, math.inf, math.inf, math.inf, math.inf)
            else:
                constants = prep.bound.constants(p, t, box)
                constants = LipschitzConstants(
                    max(constants.l_x, prep.constants.l_x),
                    max(constants.l_u, prep.constants.l_u),
                    max(constants.growth, prep.constants.growth),
                    np.maximum(constants.rate, prep.constants.rate),
                    constants.source + f"; re-derived over the reached box {box.to_list()} (explored trajectories widened by σ leave X in {names})",
                    True,
                    constants.kind,
                )
                reached_spec = spec_constants(p, box, constants.rate)
                rates, l_b = reached_spec.atom_rates, reached_spec.l_b
                if l_b > prep.l_b:
                    checks.append(f"spec Lipschitz constant re-derived over the reached box: L_b = {l_b:.6g} (was {prep.l_b:.6g})")
                rc = rc_coefficients(
                    constants.l_x, constants.l_u, p.dt, p.horizon, t, prep.eps, max(l_b, prep.l_b), p.m > 0, constants.kind
                )
                scale = math.exp(max(0.0, constants.growth - prep.constants.growth) * p.dt)
                checks.append(
                    f"the explored trajectories widened by σ leave X in {names}; Lipschitz constants and rates "
                    "re-derived over that box"
                )
    if skip_check_if is not None:
        provisional = _margin(prep, outcome, steps, rc, rates, scale)
        if skip_check_if(outcome, provisional):
            return outcome, provisional, rc, constants, checks, rates
    validation = _validate_errors(prep, f, init_points, input_points, outcome, steps, deadline)
    if validation is not None:
        observed, note = validation
        checks.append(note)
        if observed > outcome.err_end:
            # the estimate was too small on this chain: never round in our favour
            outcome.err_end = max(outcome.err_end, 10 * observed)
            outcome.err_max = max(outcome.err_max, 10 * observed)
    margin = _margin(prep, outcome, steps, rc, rates, scale)
    return outcome, margin, rc, constants, checks, rates


def _validate_errors(
    prep: Prepared, f: BatchRHS, init_points: np.ndarray, input_points: np.ndarray, out: SearchOutcome, steps: int,
    deadline: float | None = None,
) -> tuple[float, str] | None:
    """Cross-check the error estimate: the least robust chain, engine vs reference, at segment ends.

    Returns the largest observed end-of-segment discrepancy (transformed norm) and a note. Past the
    deadline it stops and marks the outcome timed out (no verdict may then rest on the estimate).
    """
    chain = out.min_chain or out.lowest_relaxed
    if chain is None or not chain.inputs:
        return None
    p, t = prep.problem, prep.transform
    x = init_points[:, chain.root : chain.root + 1].astype(np.float64)
    estimate = 0.0
    starts, ends, applied = [], [], []
    for u in chain.inputs:
        if deadline is not None and time.perf_counter() >= deadline:
            out.timed_out = True
            return None
        uu = input_points[:, u : u + 1] if p.m else np.zeros((0, 1))
        res = integrate_segments(f, x, uu, p.dt, steps, prep.constants.growth, 1.0 / t.tx)
        starts.append(x[:, 0])
        ends.append(res.x_end[:, 0])
        applied.append(uu[:, 0])
        estimate = max(estimate, float(res.err_end[0]))
        x = res.x_end
    # the reference flow of every segment from the engine's own start state, all segments in one solve
    ref_ends = reference.segment_ends(f, np.array(starts).T, np.array(applied, dtype=float).reshape(len(applied), p.m).T, p.dt)
    worst = float(np.max(np.abs(np.array(ends).T - ref_ends) / t.tx[:, None]))
    tol = reference.TOLERANCE * 1e-3
    status = "consistent with" if worst <= estimate + tol else "LARGER than"
    return worst, (
        f"integration check on the least robust chain: engine vs DOP853 reference differ by {worst:.3g} at segment ends, "
        f"{status} the estimated {estimate:.3g}"
    )


def _witness(prep: Prepared, f, init_points: np.ndarray, input_points: np.ndarray, chain: Chain) -> Witness:
    p = prep.problem
    x0 = init_points[:, chain.root]
    inputs = [input_points[:, u] for u in chain.inputs] if p.m else [np.zeros(0) for _ in chain.inputs]
    if not inputs:
        inputs = []
    return reference.witness(
        p.spec, prep.predicates, f, p.state_names, p.input_names, x0, inputs, p.dt, prep.atom_rates
    )


def _decide(
    result: VerificationResult,
    prep: Prepared,
    plan: SamplingPlan,
    out: SearchOutcome,
    margin: Margin,
    rc: RCCoefficients,
    constants: LipschitzConstants,
    checks: list[str],
    deadline: float | None = None,
) -> None:
    """Fill the verdict, the numbers it rests on and the witness (a timed-out search: see _timed_out)."""
    p = prep.problem
    result.margin = margin
    result.l_x, result.l_u = constants.l_x, constants.l_u
    result.lipschitz_source = constants.source
    result.rc_lambda, result.rc_gamma = rc.lam, rc.gamma
    l_b = prep.eps / rc.sigma
    result.l_b = l_b
    lhs = rc.lhs(plan.alpha_x, plan.alpha_u) + margin.total / l_b
    result.rc_lhs = lhs
    result.rc_holds = bool(lhs < rc.sigma)
    result.checks.extend(checks + out.notes)
    result.counts.update(
        {
            "segments": out.segments,
            "probe_segments": out.probe_segments,
            "nodes": out.nodes,
            "cells": out.cells,
            "rk_steps": out.substeps,
            "pruned": out.pruned,
            "relaxed_falsifiers": out.relaxed,
            "reference_checks": out.checked,
            "unconfirmed_candidates": out.spurious,
        }
    )
    guarantee = "" if constants.sound else " The guarantee rests on the user-given Lipschitz constants."
    theorems = (
        "Theorem 1 with the one-sided RC inequality of docs/one_sided_bound.md"
        if constants.kind == "lognorm"
        else "Theorems 1–3"
    )
    if out.falsifier is not None:
        w = out.falsifier.payload
        assert isinstance(w, Witness)
        result.verdict = Verdict.FALSIFIED
        result.witness = w
        result.robustness = w.g
        result.message = f"falsified: a disturbance sequence drives g to {w.g:.6g} < 0 (confirmed by reference re-simulation)."
        return
    if out.timed_out or (deadline is not None and out.lowest_relaxed is not None and time.perf_counter() >= deadline):
        out.timed_out = True  # the caller words the verdict
        return
    if out.lowest_relaxed is not None:
        f = p.dynamics.batch(p.params)
        init_points = grid(p.initial_box, plan.init_counts)
        input_points = grid(p.input_box, plan.input_counts) if p.m else np.zeros((0, 1))
        w = _witness(prep, f, init_points, input_points, out.lowest_relaxed)
        result.witness = w
        result.robustness = min(out.lowest_relaxed_g, w.g)
        if w.genuine:
            result.verdict = Verdict.FALSIFIED
            result.robustness = w.g
            result.message = f"falsified: a disturbance sequence drives g to {w.g:.6g} < 0 (confirmed by reference re-simulation)."
            return
        result.verdict = Verdict.INCONCLUSIVE
        low = min(out.lowest_relaxed_g, w.g)
        # every real trajectory is within the RC radius of some chain: g* ≥ low − L_b·ρ − margin
        g_star_lower = low - l_b * rc.lhs(plan.alpha_x, plan.alpha_u) - margin.total
        # a rerun at ε' decides if ε' < g* − (its own margin); grid chains jump, so leave room for their radius too
        factor = 0.9 if prep.mode == "tree" else 0.45
        if g_star_lower > 0:
            suggestion = round_down(factor * g_star_lower)
            result.suggested_eps = suggestion
            hint = (
                f" Every trajectory has g ≥ {g_star_lower:.4g} (least robust chain {low:.4g} minus the RC radius and margin):"
                f" rerun with ε ≤ {suggestion:.3g} to decide."
            )
        else:
            hint = (
                f" The least robust chain has g ≈ {low:.4g}, within the resolution of 0; a smaller ε (finer sampling) "
                "will either find a genuine falsifier or verify."
            )
        result.message = (
            f"inconclusive: {max(out.relaxed, 1)} relaxed falsifier(s) with 0 ≤ g < ε = {prep.eps:g} and no genuine one."
            + hint
        )
        return
    result.robustness = out.min_g
    result.counts["least_chain_g"] = out.min_g
    if result.rc_holds:
        # every real trajectory is within the RC radius of an explored chain: g* ≥ min g − L_b·(λα_x + γα_u) − margin,
        # rounded down (never in our favour); > 0 because the RC inequality holds and every chain has g ≥ ε
        proven = float(np.nextafter(out.min_g - l_b * lhs, -np.inf))
        result.robustness = proven
        result.verdict = Verdict.VERIFIED
        result.message = (
            f"verified: no chain has g < ε = {prep.eps:g} (least robust explored chain g = {out.min_g:.6g}) and the RC "
            f"inequality holds, so no trajectory violates the spec ({theorems}); every trajectory has "
            f"g ≥ {proven:.6g} (the least chain's g minus L_b times the RC radius and margin).{guarantee}"
        )
    else:
        result.verdict = Verdict.INCONCLUSIVE
        result.message = (
            f"inconclusive: no relaxed falsifier was found, but λα_x + γα_u + margin/L_b = {lhs:.6g} is not < σ = "
            f"{rc.sigma:.6g}, so this is not a proof.{guarantee}"
        )
        result.suggested_eps = round_up(l_b * lhs * 1.01)

