"""A robustness-guided falsification probe: simulate many chains at once, dive towards the least robust.

Falsification needs no proof, only a genuine witness: any trajectory whose reference
re-simulation (``reference.witness``: DOP853 at rtol 1e-11, dense spec sampling) has g < 0.
So the probe is free to sample however it likes. It integrates whole batches of
(initial state, input sequence) candidates with the engine's batched DP5 integrator,
scores them by their sampled robustness, and refines around the least robust ones with
shrinking perturbations in box-normalised coordinates: the cheap first step of ``auto``,
which runs it before any proof is attempted.
"""

from __future__ import annotations

import math
import time
from collections.abc import Callable
from dataclasses import dataclass, replace

import numpy as np
import sympy

from . import reference
from .dynamics import SymbolicDynamics
from .errors import Cancelled, NumericalError
from .integrate import integrate_segments
from .problem import Problem
from .result import Witness
from .spec import PredicateFn
from .spec_bounds import spec_constants

#: candidates integrated in the first batch (columns); later batches grow while a round stays short
FIRST_BATCH = 256
MAX_BATCH = 4096
#: DP5 steps per segment are chosen so one step spans at most this fraction of the horizon's time scale
MIN_STEPS = 8
#: least robust candidates kept between rounds, and confirmed by the reference integrator
ELITE = 16
#: a round "improves" when it lowers the least sampled g by more than this share of it (``patience``)
IMPROVEMENT = 1e-4
#: the probe re-simulates at most this many candidates per round whose sampled g is still ≥ 0 (the reference
#: may find a peak between samples). Every candidate sampled below 0 is tried. Each try is a DOP853 solve at
#: rtol 1e-11 (≈ 60 ms on the cart-pole's 5 s): trying the whole elite of a spec whose scale is 0.05 spent
#: 1 s per round on candidates that could not be genuine, and the probe then ran 1 round in auto's 1 s.
POSITIVE_TRIES = 2


@dataclass
class ProbeOutcome:
    """What the probe found: a genuine witness, or the least robust sampled g, with its cost."""

    witness: Witness | None
    best_g: float
    trajectories: int
    segments: int
    rounds: int
    wall_time: float
    message: str
    converged: bool = False  # stopped before its time limit: the least g stopped improving (``patience``)


def _symbols(problem: Problem) -> tuple[sympy.Symbol, ...]:
    if isinstance(problem.dynamics, SymbolicDynamics):
        return tuple(problem.dynamics.states)
    return tuple(sympy.Symbol(n, real=True) for n in problem.state_names)


class Scorer:
    """Sampled robustness of a batch of chains: the spec's atoms tracked after every DP5 step."""

    def __init__(self, problem: Problem, steps: int) -> None:
        self.p = problem
        self.steps = steps
        states = _symbols(problem)
        self.atoms = problem.spec.atoms
        self.preds: list[PredicateFn] = [a.predicate.compile(states) for a in self.atoms]
        self.f = problem.dynamics.batch(problem.params)

    def simulate(self, x0: np.ndarray, u: np.ndarray, deadline: float) -> np.ndarray:
        """g of each column: x0 (n, N), u (K, m, N)."""
        p = self.p
        count = x0.shape[1]
        running = p.spec.initial_running(count)
        x = np.array(x0, dtype=np.float64, copy=True)
        inv = np.ones(p.n)
        for k in range(p.horizon):
            t0 = k * p.dt

            def hook(xs: np.ndarray, t_rel: float, t0: float = t0) -> None:
                for j, atom in enumerate(self.atoms):
                    if atom.kind == "always":
                        np.minimum(running[j], self.preds[j](xs, t0 + t_rel), out=running[j])
                    elif atom.kind == "eventually":
                        np.maximum(running[j], self.preds[j](xs, t0 + t_rel), out=running[j])

            if k == 0:  # the initial instant counts for always / eventually
                for j, atom in enumerate(self.atoms):
                    if atom.kind == "always":
                        np.minimum(running[j], self.preds[j](x, 0.0), out=running[j])
                    elif atom.kind == "eventually":
                        np.maximum(running[j], self.preds[j](x, 0.0), out=running[j])
            uk = u[k] if p.m else np.zeros((0, count))
            out = integrate_segments(self.f, x, uk, p.dt, self.steps, 0.0, inv, hook, kernel="numpy")
            x = out.x_end
            if time.perf_counter() > deadline and k < p.horizon - 1:
                break
        for j, atom in enumerate(self.atoms):
            if atom.kind == "final":
                running[j] = self.preds[j](x, p.duration)
        with np.errstate(invalid="ignore"):
            g = p.spec.combine(running)
        return np.where(np.isnan(g), np.inf, g)  # a chain that blew up is no evidence; the reference decides


Decoder = Callable[[np.ndarray], tuple[np.ndarray, np.ndarray]]


def confirm(
    problem: Problem,
    scorer: Scorer,
    decode: Decoder,
    best_z: np.ndarray,
    best_g: np.ndarray,
    checked: set[bytes],
    deadline: float = math.inf,
    positive_tries: int | None = None,
) -> Witness | None:
    """Re-simulate the least robust candidates (sorted, columns of ``best_z``) until one is genuine.

    Candidates whose sampled g is clearly positive are not tried; ``checked`` remembers those already
    re-simulated. ``positive_tries`` caps the new candidates with sampled g ≥ 0 tried in this call (None: no
    cap; region's work-limited probe keeps that, so its pavings do not change). A genuine witness needs the
    reference trajectory's g (raised by the time-sampling bound for ``eventually`` atoms, with sound rates) below zero.
    """
    p = problem
    positives = 0
    for j in range(best_z.shape[1]):
        if best_g[j] >= 0.05 * (1.0 + abs(best_g[0])) and best_g[j] > 0:
            break
        key = best_z[:, j].tobytes()
        if key in checked:
            continue
        if best_g[j] >= 0 and positive_tries is not None:
            if positives >= positive_tries or time.perf_counter() > deadline:
                # sorted: every later candidate is positive too; and a candidate sampled ≥ 0 is a long shot, not
                # worth a DOP853 solve past the deadline (Laub-Loomis W = 0.05: 2 × 0.3 s after a 0.3 s probe)
                break
            positives += 1
        checked.add(key)
        x0j, uj = decode(best_z[:, j : j + 1])
        inputs = [uj[i, :, 0] for i in range(p.horizon)] if p.m else [np.zeros(0) for _ in range(p.horizon)]
        try:
            w = reference.witness(
                p.spec, scorer.preds, scorer.f, p.state_names, p.input_names, x0j[:, 0], inputs, p.dt, [0.0] * len(scorer.atoms)
            )
            if w.genuine and any(a.kind == "eventually" for a in scorer.atoms):
                w = _judge_eventually(p, scorer, w)
        except NumericalError:
            continue
        if w.genuine:
            return w
        if time.perf_counter() > deadline:
            break
    return None


def _judge_eventually(problem: Problem, scorer: Scorer, w: Witness) -> Witness:
    """Re-judge a witness with sound time rates: the sampled max of an ``eventually`` atom may miss a peak.

    The rates (sup |d/dt h(x(t), t)|) are taken by interval arithmetic over X, or over the box the
    witness reached (its hull widened by half its widths) when it leaves X, as the uniform search does.
    """
    from .lipschitz import default_bound
    from .problem import Box, Transform

    box = problem.state_box
    reached = Box(np.min(w.states, axis=0), np.max(w.states, axis=0))
    if not box.contains(reached):
        pad = 0.5 * reached.widths + 1e-6 * (1.0 + np.abs(reached.lower) + np.abs(reached.upper))
        box = Box(reached.lower - pad, reached.upper + pad).union(box)
    rates = default_bound(problem).constants(problem, Transform.identity(problem.n, problem.m), box).rate
    atom_rates = spec_constants(problem, box, rates).atom_rates
    # the same dense trajectory, judged again with the rates (no second integration)
    g, g_up = reference.evaluate(problem.spec, scorer.preds, w.times, w.states, atom_rates)
    return replace(w, g=g, genuine=bool(g_up + reference.TOLERANCE < 0))


#: the least robust candidates whose every coordinate is also tried at both faces of its range, each round
FACE_PARENTS = 4


def _face_moves(parents: np.ndarray) -> np.ndarray:
    """Each parent with one coordinate set to 0 and, separately, to 1 (2·dims children per parent).

    A coordinate search over the box faces: worst cases are often bang-bang, and one segment's gust flipped
    at the right time is a move the Gaussian perturbations (shrinking every round) rarely make late on.
    """
    dims, count = parents.shape
    if count == 0:
        return parents
    out = np.repeat(parents, 2 * dims, axis=1).reshape(dims, count, 2, dims)
    idx = np.arange(dims)
    out[idx, :, 0, idx] = 0.0
    out[idx, :, 1, idx] = 1.0
    return out.reshape(dims, -1)


def steps_for(problem: Problem) -> int:
    """DP5 steps per segment for scoring candidates (their reference re-simulation decides)."""
    return max(MIN_STEPS, min(64, math.ceil(problem.dt / max(problem.duration, 1e-9) * 400)))


def probe(
    problem: Problem,
    *,
    time_limit: float = 2.0,
    seed: int = 0,
    cancel: Callable[[], bool] | None = None,
    patience: int | None = None,
) -> ProbeOutcome:
    """Search for a genuine counterexample for at most ``time_limit`` seconds.

    ``patience``: stop sooner, after that many rounds in a row in which the least sampled g did not fall
    (by more than IMPROVEMENT of itself): the local search has converged, and on a safe system the rest of
    the time would be spent in vain (auto's probes before reach; None: use the whole time limit).
    The candidates follow from ``seed``; how many rounds run (and how large they grow) depends on the
    time the machine gives, so only a work-limited caller (``region``) is deterministic.
    """
    started = time.perf_counter()
    deadline = started + max(0.0, time_limit)
    rng = np.random.default_rng(seed)
    p = problem
    n, m, k_seg = p.n, p.m, p.horizon
    x_lo, x_w = p.initial_box.lower, p.initial_box.widths
    u_lo, u_w = p.input_box.lower, p.input_box.widths
    scorer = Scorer(p, steps_for(p))
    dims = n + k_seg * m

    def decode(z: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """z in [0, 1]^(n + K m) per column → (x0 (n, N), u (K, m, N))."""
        x0 = x_lo[:, None] + x_w[:, None] * z[:n]
        u = u_lo[None, :, None] + u_w[None, :, None] * z[n:].reshape(k_seg, m, z.shape[1])
        return x0, u

    # round 0: the centre, corners of X_init with bang-bang and constant inputs, and uniform samples
    batch = FIRST_BATCH
    first = [np.full((dims, 1), 0.5)]
    corners = rng.integers(0, 2, size=(dims, batch // 2)).astype(float)
    const = rng.integers(0, 2, size=(n + m, batch // 4)).astype(float)
    if m:
        const_z = np.concatenate([const[:n], np.tile(const[n:], (k_seg, 1))], axis=0)
    else:
        const_z = const[:n]
    first += [corners, const_z, rng.random((dims, batch // 4))]
    z = np.concatenate(first, axis=1)

    best_z = np.empty((dims, 0))
    best_g = np.empty(0)
    trajectories = segments = rounds = 0
    sigma = 0.25
    checked: set[bytes] = set()
    witness: Witness | None = None
    message = ""
    least, stale, converged = math.inf, 0, False
    while True:
        if cancel is not None and cancel():
            raise Cancelled()
        x0, u = decode(z)
        round_started = time.perf_counter()
        try:
            g = scorer.simulate(x0, u, deadline)
        except (FloatingPointError, OverflowError, ValueError) as exc:
            raise NumericalError(f"falsification probe: simulation failed ({exc})") from None
        if time.perf_counter() - round_started < time_limit / 16:
            batch = min(MAX_BATCH, 2 * batch)
        trajectories += z.shape[1]
        segments += z.shape[1] * k_seg
        rounds += 1
        all_z = np.concatenate([best_z, z], axis=1)
        all_g = np.concatenate([best_g, g])
        order = np.argsort(all_g, kind="stable")[:ELITE]
        best_z, best_g = all_z[:, order], all_g[order]
        # confirm promising candidates with the reference integrator (the only judge of genuineness)
        witness = confirm(p, scorer, decode, best_z, best_g, checked, deadline, POSITIVE_TRIES)
        if witness is not None:
            message = f"genuine counterexample after {trajectories} simulated chains ({rounds} rounds)"
            break
        improved = not math.isfinite(least) or best_g[0] < least - IMPROVEMENT * abs(least)
        stale = 0 if improved else stale + 1
        least = min(least, float(best_g[0]))
        late = time.perf_counter() > deadline
        converged = not late and patience is not None and stale >= patience
        if converged or late:
            message = f"no counterexample in {trajectories} simulated chains ({rounds} rounds); least sampled g {best_g[0]:.4g}"
            message += f", unchanged for {stale} rounds (converged)" if converged else ""
            break
        # next round: perturb the elite in normalised coordinates, shrinking; keep some global samples
        parents = best_z[:, rng.integers(0, best_z.shape[1], size=batch * 3 // 4)]
        step = sigma * rng.standard_normal(parents.shape)
        child = np.clip(parents + step, 0.0, 1.0)
        # occasionally snap input coordinates to the box faces: worst cases are often bang-bang
        snap = rng.random(child.shape) < 0.2
        child = np.where(snap, np.round(child), child)
        z = np.concatenate([_face_moves(best_z[:, :FACE_PARENTS]), child, rng.random((dims, batch // 4))], axis=1)
        sigma = max(0.01, sigma * 0.7)
    return ProbeOutcome(
        witness=witness,
        best_g=float(best_g[0]) if best_g.size else math.inf,
        trajectories=trajectories,
        segments=segments,
        rounds=rounds,
        wall_time=time.perf_counter() - started,
        message=message,
        converged=converged,
    )


__all__ = ["ELITE", "ProbeOutcome", "Scorer", "confirm", "probe", "steps_for"]
