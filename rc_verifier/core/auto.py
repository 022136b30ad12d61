"""method="auto": the default that decides. Probe for a counterexample, then prove with the method that pays.

Order, each under what is left of one time limit:

1. the uniform RC search (the paper's method), but only when its predicted work is small
   (it is complete on its grid, so it falsifies and verifies at once: the node's gain updates
   on the paper problems and lane-keeping stay at tens of milliseconds);
2. the robustness-guided falsification probe (``falsify.probe``), first for a fraction of a second
   (its first round: centre, corners, bang-bang and constant inputs): a genuine witness ends the run;
3. set-based reachability (``reach``, zonotopes with validated remainders) with coarse steps, for a
   few seconds at most: linear in the number of disturbance segments, it proves most safe models in
   well under a second (lane-keeping gains the uniform search leaves inconclusive: 0.03-0.1 s), so
   the probe's full share, spent in vain on a safe system, comes after it;
4. the probe for the rest of its share, or until its least g stops falling (``PROBE_PATIENCE``);
5. reach with its default steps, then the adaptive search (local bounds, refinement), which may also
   find a counterexample;
6. the uniform search again at the full budget, if that budget admits it;
7. a last, longer probe with whatever time remains.

Every method that runs is listed in ``result.attempts`` (method, verdict, time, message). An error
inside a method is one attempt with verdict "error" and its one-line cause; auto moves on.
Only sound methods can make the verdict ``verified``; only a reference-confirmed witness ``falsified``.
"""

from __future__ import annotations

import math
import time
from collections.abc import Callable
from typing import Any

from .dynamics import SymbolicDynamics
from .errors import Cancelled, InputError, RCVerifierError
from .falsify import ProbeOutcome, probe
from .methods import Adaptive, Method, Reach, Uniform
from .problem import Problem
from .result import Verdict, VerificationResult

#: seconds a run of auto may take when the caller gives no time limit
DEFAULT_TIME_LIMIT = 120.0
#: methods whose runs are bounded by time rather than by the budget, and the limit the node's worker (and
#: replay, to reproduce it) gives them: under the watchdog's default run_timeout of 60 s, so a long proof
#: attempt ends inconclusive instead of being killed
ANYTIME_METHODS = ("auto", "reach")
ANYTIME_MODES = ANYTIME_METHODS  # the old name (the node's and replay's ``mode`` parameter named methods)
ANYTIME_LIMIT_S = 30.0
#: predicted segments up to which the uniform search runs first (well under a second here)
CHEAP_UNIFORM = 2.0e6
#: the uniform search goes first only up to this many states: its set-up (interval Lipschitz bounds,
#: transformation search) alone takes seconds on 12 states, and its work grows like e^{L·T} anyway
FIRST_UNIFORM_MAX_STATES = 4
#: the first probe's share of the time limit, and its cap in seconds (a last probe gets what is left)
PROBE_SHARE, PROBE_CAP = 0.1, 2.0
#: the first probe's share where the problem has disturbance inputs: it searches X_init × U^K, not X_init alone,
#: and needs longer (the cart-pole's −1 %: 0.5–0.9 s of probe, more than 0.1 of a 10 s limit), while reach on
#: such a model may spend most of its share on one part that cannot be proven
PROBE_SHARE_INPUTS = 0.2
#: of that share, the seconds spent before the coarse reach attempt (the probe's first round fits in it)
PROBE_QUICK = 0.3
#: the probes before reach stop once their least g has not fallen for this many rounds (falsify.probe's
#: ``patience``): on the safe robot and ARCH models it stops falling by the 3rd round, while every unsafe one
#: (the robots' −1 %, quad_D08) gives its witness in round 1 or 2; the last probe keeps its whole time
PROBE_PATIENCE = 3
#: reach is tried first with coarse steps (cheap: compiled, it proves Laub-Loomis W = 0.01 and the 12-state
#: quadrotors in a fraction of a second) for at most this long and this share of what is left, then with its
#: default steps, which most problems need (van der Pol at 0.0625 s does not split into provable parts).
#: Its proofs are single parts (Laub-Loomis W = 0.01, the quadrotors D = 0.1 and 0.4); where the coarse steps cannot
#: prove the whole set, splitting at them did not pay (Laub-Loomis W = 0.05 split into 55 parts for its whole
#: 1.5 s cap, then the default steps proved it in 3 parts and 1.3 s), so it stops at max_parts
COARSE_REACH = Reach(max_step=0.125, max_parts=4)
COARSE_REACH_CAP, COARSE_REACH_SHARE = 1.5, 0.1
#: the second reach attempt may split the initial set into this many parts (reach's default stops at 64): the
#: time limit bounds it anyway (a part done with keeps ~12 KB, its start set). Van der Pol mu = 2 needs 108 parts at
#: the default step, cvdp23 1,182 (the plain command proves it in 172 s; at the old 1,024 no time limit could)
REACH = Reach(max_parts=16384)
#: reach's compiled step is loaded before the first reach attempt when at least this much time is left (s)
PRELOAD_STEP_MIN_LEFT = 3.0
#: reach's share of what is left after the probe (the adaptive search gets the rest): most of it, as on the
#: models of 5 and more states the adaptive search decides nothing reach cannot (issue 13's measurements)
REACH_SHARE = 0.85
#: the adaptive attempt is skipped when its slice would be shorter than this (s): its set-up, simulating and
#: bounding the first cell, is not interruptible (the cart-pole: 1.0-2.2 s given 0.5 s)
ADAPTIVE_MIN_S = 1.0


def one_line(text: object, limit: int = 400) -> str:
    """A cause as one line (an exception's text may hold newlines): the attempt list and the CLI show it as is."""
    line = " ".join(str(text).split())
    return line if len(line) <= limit else line[: limit - 1] + "…"


def _attempt(method: str, result: VerificationResult | None, started: float, message: str | None = None) -> dict[str, Any]:
    verdict = "error" if result is None else result.verdict.value
    robustness = None if result is None or not math.isfinite(result.robustness) else float(result.robustness)
    return {
        "method": method,
        "verdict": verdict,
        "wall_time": round(time.perf_counter() - started, 6),
        "robustness": robustness,
        "message": message if message is not None else (result.message if result is not None else ""),
    }


def _scaled(progress: Callable[[float, int], None] | None, lo: float, hi: float) -> Callable[[float, int], None] | None:
    if progress is None:
        return None

    def report(fraction: float, count: int) -> None:
        progress(lo + (hi - lo) * max(0.0, min(1.0, float(fraction))), count)

    return report


def verify_auto(
    problem: Problem,
    eps: float,
    *,
    budget: float,
    time_limit: float | None = None,
    stop_at_first: bool = True,
    cancel: Callable[[], bool] | None = None,
    progress: Callable[[float, int], None] | None = None,
    run: Callable[..., VerificationResult],
) -> VerificationResult:
    """Decide with the cheapest method that can; ``run`` is ``verify.verify`` (a method by name).

    Raises InputError when no method could run at all (each one's cause is in the message),
    Cancelled when cancelled.
    """
    started = time.perf_counter()
    limit = DEFAULT_TIME_LIMIT if time_limit is None else float(time_limit)
    deadline = started + limit
    attempts: list[dict[str, Any]] = []
    errors: list[str] = []
    best: VerificationResult | None = None  # the most informative undecided result so far
    symbolic = isinstance(problem.dynamics, SymbolicDynamics)

    def left() -> float:
        return deadline - time.perf_counter()

    def finish(result: VerificationResult, how: str) -> VerificationResult:
        result.method = result.method or how
        result.attempts = attempts
        result.wall_time = time.perf_counter() - started
        if result.verdict is Verdict.VERIFIED:
            result.message = f"{result.message} [auto: decided by {how}]"
        return result

    def keep(result: VerificationResult) -> None:
        nonlocal best
        if best is None or _informative(result) > _informative(best):
            best = result

    def attempt(method: Method, share_hi: float, time_limit: float, label: str | None = None) -> VerificationResult | None:
        """One method's run, recorded in ``attempts`` under ``label`` (default: the method's name)."""
        if cancel is not None and cancel():
            raise Cancelled()
        name = label or method.name
        t0 = time.perf_counter()
        try:
            result = run(problem, eps, method, time_limit=time_limit, cancel=cancel,
                         progress=_scaled(progress, share_hi - 0.25, share_hi))
        except Cancelled:
            raise
        except RCVerifierError as exc:
            errors.append(one_line(f"{name}: {exc}"))
            attempts.append(_attempt(name, None, t0, errors[-1]))
            return None
        except Exception as exc:  # one method's failure must not end auto: reported, not hidden
            errors.append(one_line(f"{name}: internal error {type(exc).__name__}: {exc}"))
            attempts.append(_attempt(name, None, t0, errors[-1]))
            return None
        result.method = result.method or method.name
        attempts.append(_attempt(name, result, t0))
        return result

    # 1. the uniform search, when it is predicted cheap
    uniform_predicted = math.inf
    first = None
    if problem.n <= FIRST_UNIFORM_MAX_STATES:
        first = attempt(Uniform(budget=min(budget, CHEAP_UNIFORM), stop_at_first=stop_at_first), 0.25, max(0.5, left()))
    if first is not None:
        uniform_predicted = float(first.counts.get("predicted_segments", math.inf) or math.inf)
        if first.verdict in (Verdict.VERIFIED, Verdict.FALSIFIED):
            return finish(first, "uniform")
        keep(first)

    def run_probe(seconds: float, seed: int, patience: int | None = None) -> ProbeOutcome | None:
        """The falsification probe as one attempt: its ProbeOutcome, or None after an error (recorded)."""
        t0 = time.perf_counter()
        try:
            found = probe(problem, time_limit=max(0.0, seconds), seed=seed, cancel=cancel, patience=patience)
        except Cancelled:
            raise
        except Exception as exc:  # as for a method: one line naming the probe, and auto moves on
            cause = str(exc) if isinstance(exc, RCVerifierError) else f"internal error {type(exc).__name__}: {exc}"
            errors.append(one_line(f"probe: {cause}"))
            attempts.append({"method": "probe", "verdict": "error", "wall_time": round(time.perf_counter() - t0, 6),
                             "robustness": None, "message": errors[-1]})
            return None
        attempts.append({
            "method": "probe", "verdict": "falsified" if found.witness else "no counterexample",
            "wall_time": round(found.wall_time, 6), "robustness": found.best_g if math.isfinite(found.best_g) else None,
            "message": found.message,
        })
        return found

    # 2. the falsification probe, quickly; 3. reach with coarse steps; 4. the probe for the rest of its share;
    # 5. reach with its default steps, the adaptive search
    probe_share = min(PROBE_CAP, (PROBE_SHARE_INPUTS if problem.m > 0 else PROBE_SHARE) * limit)
    probe_spent = 0.0
    if left() > 0.05:
        found = run_probe(min(PROBE_QUICK, probe_share, left()), seed=0, patience=PROBE_PATIENCE)
        if found is not None:
            probe_spent = found.wall_time
            if found.witness is not None:
                return finish(_falsified(problem, eps, found), "probe")
    plan: list[tuple[Method | None, str | None]] = [(None, "probe")]
    if symbolic:
        plan = [
            (COARSE_REACH, "reach (coarse steps)"), (None, "probe"), (REACH, None),
            (Adaptive(budget=budget, stop_at_first=stop_at_first), None),
        ]
        if _lifted(problem):
            plan = plan[1:]  # coarse steps undo what lifting needs (reach's lifted defaults: max_step 0.01)
    if symbolic and left() > PRELOAD_STEP_MIN_LEFT:
        # reach's compiled step, if its machine code is on disk: loading it now (~0.5 s, plus numba's import when
        # the probe did not import it) costs less than reach's own switch (0.65 s of numpy steps first, then the
        # same load, inside the coarse attempt's 1.5 s); a cold cache is left to that switch's background compile
        from .reach import stepjit

        stepjit.preload(compile=False)
    for method, label in plan:
        if method is None:  # the rest of the probe's share
            if probe_share - probe_spent > 0.05 and left() > 0.05:
                found = run_probe(min(probe_share - probe_spent, left()), seed=2, patience=PROBE_PATIENCE)
                if found is not None and found.witness is not None:
                    return finish(_falsified(problem, eps, found), "probe")
            continue
        if left() <= 0.2:
            break
        if isinstance(method, Adaptive):
            slice_s = left() * 0.7
            if slice_s < ADAPTIVE_MIN_S:
                continue  # its set-up (the first cell) cannot be cut short: it would overrun the limit
        elif method is COARSE_REACH:
            slice_s = min(COARSE_REACH_CAP, COARSE_REACH_SHARE * left())
        else:
            slice_s = left() * REACH_SHARE
        result = attempt(method, 0.75 if isinstance(method, Reach) else 0.9, max(0.2, slice_s), label)
        if result is None:
            continue
        if result.verdict in (Verdict.VERIFIED, Verdict.FALSIFIED):
            return finish(result, method.name)
        keep(result)

    # 6. the uniform search at the full budget, if that admits it
    if (first is None or min(budget, CHEAP_UNIFORM) < uniform_predicted <= budget) and left() > 0.2:
        result = attempt(Uniform(budget=budget, stop_at_first=stop_at_first), 0.95, max(0.2, left()))
        if result is not None:
            if result.verdict in (Verdict.VERIFIED, Verdict.FALSIFIED):
                return finish(result, "uniform")
            keep(result)

    # 7. a last probe with what is left
    if left() > 0.5:
        found = run_probe(left() - 0.1, seed=1)
        if found is not None and found.witness is not None:
            return finish(_falsified(problem, eps, found), "probe")

    if best is None:
        if errors:
            raise InputError("no method could run: " + "; ".join(errors))
        best = VerificationResult(verdict=Verdict.INCONCLUSIVE, message="", problem=problem.name, method="auto", eps=eps,
                                  params=dict(problem.params), input_box=problem.input_box.to_list(),
                                  problem_summary=problem.summary())
    out = best
    tried = ", ".join(f"{a['method']} ({a['verdict']})" for a in attempts)
    reason = "time limit reached" if left() <= 0.5 else "no method decided"
    out.verdict = Verdict.INCONCLUSIVE
    out.message = f"inconclusive: {reason} after {time.perf_counter() - started:.3g} s of {limit:g} s; tried {tried}. Most informative: {out.message}"
    if errors:  # what stopped the others, each cause once: often the reason (dynamics undefined somewhere in X)
        out.message += ". Errors: " + "; ".join(dict.fromkeys(errors))
    return finish(out, out.method or "auto")


def _informative(result: VerificationResult) -> tuple[float, bool, bool]:
    """How much an undecided result tells, to pick the one auto reports: the share it proved (reach: of X_init,
    adaptive: of X_init × U), then whether it has a finite g, then inconclusive over over_budget."""
    cov = result.coverage or {}
    share = cov.get("proven_fraction", cov.get("certified_fraction", 0.0))
    share = float(share) if isinstance(share, (int, float)) and math.isfinite(share) else 0.0
    return share, math.isfinite(result.robustness), result.verdict is Verdict.INCONCLUSIVE


def _lifted(problem: Problem) -> bool:
    """Whether reach lifts this problem's dynamics (reach/lift.py): then its coarse-step attempt is skipped, as on
    the cart-pole it failed in its whole 1.5 s (max_step 0.125 against the lifted default 0.01) before the
    default-step attempt proved +10 % in 1.3 s. Any error here is reach's to report: False."""
    try:
        from .reach.model import build_model

        return build_model(problem, lifted=True).lift is not None
    except Exception:
        return False


def _falsified(problem: Problem, eps: float, found: ProbeOutcome) -> VerificationResult:
    """A result around the probe's genuine witness (robustness is the witness's g)."""
    w = found.witness
    assert w is not None
    return VerificationResult(
        verdict=Verdict.FALSIFIED,
        message=(
            f"falsified: {found.message}; re-simulated with the reference integrator (DOP853, rtol 1e-11): g = {w.g:.6g} < 0"
        ),
        problem=problem.name,
        eps=eps,
        robustness=float(w.g),
        witness=w,
        params=dict(problem.params),
        input_box=problem.input_box.to_list(),
        problem_summary=problem.summary(),
        counts={"segments": found.segments, "chains": found.trajectories, "rounds": found.rounds},
        method="probe",
        lipschitz_source="not needed: a falsification rests only on the re-simulated witness",
    )
