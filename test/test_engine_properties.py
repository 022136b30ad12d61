"""Property tests of the engine's verdicts against independent simulation (hypothesis).

Random small problems (1–2 states, linear or mildly nonlinear, random boxes and ε) are
decided by ``verify`` and the verdicts are checked against trajectories integrated here
with scipy's ``solve_ivp`` at tight tolerance, with the spec semantics of §2 evaluated
independently (``always``: minimum over time, ``final``: value at D_T):

(a) a ``verified`` is never contradicted by a simulated trajectory (g ≥ 0 for all of them);
(b) the tree (§3.1) and the grid (§3.2) never disagree as verified vs falsified;
(c) every ``falsified`` witness replays to g < 0 from its own initial state and inputs.

The threshold r of each spec is placed relative to a simulated estimate of the worst case
(bang-bang inputs from the corners of X_init), so the examples cover both sides of g = 0.
"""

from __future__ import annotations

import itertools
import math
import os
from collections.abc import Callable
from dataclasses import dataclass
from typing import Any

import numpy as np
from hypothesis import HealthCheck, assume, given, settings
from hypothesis import strategies as st
from scipy.integrate import solve_ivp

from rc_verifier.core.problem import Problem
from rc_verifier.core.problem_file import problem_from_config
from rc_verifier.core.result import Verdict, VerificationResult
from rc_verifier.core.verify import verify

BUDGET = 1.5e5  # segments per run: anything bigger is reported over_budget (and skipped)
RTOL, ATOL = 1e-10, 1e-12
SAMPLES = 200  # dense samples per segment for ``always``
#: examples per property; RC_PROPERTY_EXAMPLES=200 (with a random seed) for a longer bug hunt
EXAMPLES = int(os.environ.get("RC_PROPERTY_EXAMPLES", "40"))
PROPERTY_SETTINGS = settings(
    max_examples=EXAMPLES,
    deadline=None,
    derandomize="RC_PROPERTY_EXAMPLES" not in os.environ,
    suppress_health_check=[HealthCheck.too_slow, HealthCheck.data_too_large],
)

Rhs = Callable[[np.ndarray, np.ndarray], np.ndarray]


@dataclass
class Case:
    """One random problem: its problem-file mapping and an independent numpy right-hand side."""

    cfg: dict[str, Any]
    rhs: Rhs
    kind: str  # always | final
    coord: int
    center: float
    half_width: float
    eps: float
    x0_lo: np.ndarray
    x0_hi: np.ndarray
    u_lo: float
    u_hi: float
    dt: float
    horizon: int
    worst: float = 0.0  # simulated estimate of the largest |x_coord − center| (a lower bound of the true one)

    def problem(self, mode: str) -> Problem:
        cfg = dict(self.cfg)
        cfg["mode"] = mode
        return problem_from_config(cfg, f"<{self.cfg['name']}>")


# --------------------------------------------------------------------------- simulation


def simulate(case: Case, x0: np.ndarray, inputs: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """(times, states (T, n)) of the piecewise-constant-input trajectory, densely sampled."""
    times: list[np.ndarray] = [np.array([0.0])]
    states: list[np.ndarray] = [np.asarray(x0, dtype=float)[None, :]]
    x = np.asarray(x0, dtype=float)
    for k, u in enumerate(inputs):
        uu = np.atleast_1d(np.asarray(u, dtype=float))

        def f(_t: float, y: np.ndarray, uu: np.ndarray = uu) -> np.ndarray:
            return case.rhs(y, uu)

        t0 = k * case.dt
        t_eval = t0 + np.linspace(0.0, case.dt, SAMPLES + 1)[1:]
        sol = solve_ivp(f, (t0, t0 + case.dt), x, method="DOP853", rtol=RTOL, atol=ATOL, t_eval=t_eval)
        assert sol.success, sol.message
        times.append(sol.t)
        states.append(sol.y.T)
        x = sol.y[:, -1]
    return np.concatenate(times), np.concatenate(states)


def spec_g(case: Case, states: np.ndarray) -> float:
    """g of the spec: ``always`` → min over the samples, ``final`` → value at D_T."""
    h = case.half_width - np.abs(states[:, case.coord] - case.center)
    return float(h.min()) if case.kind == "always" else float(h[-1])


def corner_sequences(case: Case) -> list[tuple[np.ndarray, np.ndarray]]:
    """Every corner of X_init with every bang-bang input sequence."""
    corners = list(itertools.product(*[sorted({lo, hi}) for lo, hi in zip(case.x0_lo, case.x0_hi)]))
    seqs = list(itertools.product(sorted({case.u_lo, case.u_hi}), repeat=case.horizon))
    return [(np.array(c, dtype=float), np.array(s, dtype=float)) for c in corners for s in seqs]


def worst_estimate(case: Case) -> float:
    """Largest |x_coord − center| seen over the corner/bang-bang trajectories (an estimate)."""
    worst = 0.0
    for x0, seq in corner_sequences(case):
        _, states = simulate(case, x0, seq)
        values = np.abs(states[:, case.coord] - case.center)
        worst = max(worst, float(values.max() if case.kind == "always" else values[-1]))
    return worst


def random_trajectories(case: Case, count: int, seed: int) -> list[tuple[np.ndarray, np.ndarray]]:
    """Corner/bang-bang sequences plus random initial states and random piecewise-constant inputs."""
    rng = np.random.default_rng(seed)
    out = corner_sequences(case)
    for _ in range(count):
        x0 = case.x0_lo + (case.x0_hi - case.x0_lo) * rng.random(case.x0_lo.size)
        pick = rng.random(case.horizon)
        u = np.where(pick < 0.3, case.u_lo, np.where(pick < 0.6, case.u_hi, rng.uniform(case.u_lo, case.u_hi, case.horizon)))
        out.append((x0, u))
    return out


# --------------------------------------------------------------------------- random problems


#: r − (simulated worst) in units of ε: clearly safe, clearly unsafe, or in the band |·| < ε
OFFSETS = st.one_of(st.floats(1.1, 3.0), st.floats(-3.0, -1.1), st.floats(-1.0, 1.0))


@st.composite
def cases(draw: st.DrawFn, offsets: st.SearchStrategy[float] = OFFSETS) -> Case:
    """A random 1- or 2-state problem; r = worst estimate + offset·ε."""
    n = draw(st.sampled_from([1, 1, 2]))
    k = draw(st.floats(0.0, 1.5))
    c = draw(st.sampled_from([0.0, draw(st.floats(-1.2, 1.2))]))
    lo_u = draw(st.floats(-1.5, 0.0))
    hi_u = draw(st.floats(0.1, 1.5))
    dt = draw(st.sampled_from([0.25, 0.4, 0.5]))
    horizon = draw(st.integers(1, 3 if n == 1 else 2))
    eps = draw(st.sampled_from([0.25, 0.4, 0.6]))
    kind = draw(st.sampled_from(["always", "final"]))
    centre = draw(st.floats(-0.5, 0.5))
    width = draw(st.sampled_from([0.0, draw(st.floats(0.05, 0.4))]))
    if n == 1:
        names = ["x"]
        dyn = {"x": f"-{k!r}*x + {c!r}*sin(x) + u"}

        def rhs(y: np.ndarray, u: np.ndarray) -> np.ndarray:
            return np.array([-k * y[0] + c * math.sin(y[0]) + u[0]])

        x0_lo, x0_hi = np.array([centre - width / 2]), np.array([centre + width / 2])
        initial: dict[str, Any] = {"x": [float(x0_lo[0]), float(x0_hi[0])]}
    else:
        names = ["p", "v"]
        k2 = draw(st.floats(0.0, 1.5))
        dyn = {"p": "v", "v": f"-{k!r}*p - {k2!r}*v + {c!r}*sin(p) + u"}

        def rhs(y: np.ndarray, u: np.ndarray) -> np.ndarray:
            return np.array([y[1], -k * y[0] - k2 * y[1] + c * math.sin(y[0]) + u[0]])

        v0 = draw(st.floats(-0.3, 0.3))
        x0_lo, x0_hi = np.array([centre - width / 2, v0]), np.array([centre + width / 2, v0])
        initial = {"p": [float(x0_lo[0]), float(x0_hi[0])], "v": v0}
    case = Case(
        cfg={},
        rhs=rhs,
        kind=kind,
        coord=0,
        center=0.0,
        half_width=1.0,
        eps=eps,
        x0_lo=x0_lo,
        x0_hi=x0_hi,
        u_lo=lo_u,
        u_hi=hi_u,
        dt=dt,
        horizon=horizon,
    )
    case.worst = worst_estimate(case)
    case.half_width = max(0.05, case.worst + draw(offsets) * eps)
    case.cfg = {
        "name": f"random-{n}d",
        "states": {name: [-8.0, 8.0] for name in names},
        "initial": initial,
        "inputs": {"u": [lo_u, hi_u]},
        "dynamics": dyn,
        "dt": dt,
        "horizon": horizon,
        "spec": {kind: {"inside_box": {"coords": [names[0]], "center": [0.0], "half_width": case.half_width}}},
    }
    return case


def run(case: Case, mode: str) -> VerificationResult:
    """The uniform search with the problem's search ``mode`` (the properties are the tree's and the grid's)."""
    return verify(case.problem(mode), case.eps, method="uniform", budget=BUDGET)


def check_verified(case: Case, result: VerificationResult, seed: int = 0) -> None:
    """(a): no simulated trajectory may have g < 0 when the engine says verified."""
    assert result.verdict is Verdict.VERIFIED
    assert result.rc_holds and result.rc_lhs < result.sigma
    worst = math.inf
    for x0, seq in random_trajectories(case, 24, seed):
        _, states = simulate(case, x0, seq)
        worst = min(worst, spec_g(case, states))
    assert worst >= -1e-9, f"verified, but a trajectory has g = {worst} ({case.cfg})"


def check_falsified(case: Case, result: VerificationResult) -> None:
    """(c): the witness is a real trajectory from X_init under inputs in U with g < 0."""
    assert result.verdict is Verdict.FALSIFIED
    w = result.witness
    assert w is not None and w.genuine
    x0 = np.asarray(w.initial_state, dtype=float)
    assert np.all(x0 >= case.x0_lo - 1e-12) and np.all(x0 <= case.x0_hi + 1e-12)
    seq = np.asarray(w.input_sequence, dtype=float).reshape(-1)
    # a chain stops where it is decided: an ``always`` spec already violated at a node has a prefix
    assert seq.size == case.horizon or (case.kind == "always" and seq.size < case.horizon)
    assert np.all(seq >= case.u_lo - 1e-12) and np.all(seq <= case.u_hi + 1e-12)
    _, states = simulate(case, x0, seq)
    g = spec_g(case, states)
    assert g < 0, f"falsified, but the witness replays to g = {g} ({case.cfg})"
    # the engine's own g of the witness agrees with the replay (sampled: within the sampling gap)
    assert abs(g - w.g) < 1e-3 * max(1.0, abs(g)) + 0.05 * case.eps
    assert result.robustness < 0


# --------------------------------------------------------------------------- the properties


@PROPERTY_SETTINGS
@given(case=cases(), mode=st.sampled_from(["tree", "grid"]))
def test_verified_is_never_contradicted_by_simulation(case: Case, mode: str) -> None:
    result = run(case, mode)
    if result.verdict is Verdict.VERIFIED:
        check_verified(case, result)
    elif result.verdict is Verdict.FALSIFIED:
        check_falsified(case, result)
    else:
        assert result.verdict in (Verdict.INCONCLUSIVE, Verdict.OVER_BUDGET)


@PROPERTY_SETTINGS
@given(case=cases())
def test_tree_and_grid_never_contradict_each_other(case: Case) -> None:
    tree, grid = run(case, "tree"), run(case, "grid")
    verdicts = {tree.verdict, grid.verdict}
    assert verdicts != {Verdict.VERIFIED, Verdict.FALSIFIED}, (
        f"tree says {tree.verdict.value}, grid says {grid.verdict.value} for {case.cfg}"
    )
    for result in (tree, grid):
        if result.verdict is Verdict.FALSIFIED:
            check_falsified(case, result)


@PROPERTY_SETTINGS
@given(case=cases(offsets=st.floats(-3.0, -1.1)), mode=st.sampled_from(["tree", "grid"]))
def test_falsified_witness_replays_to_a_violation(case: Case, mode: str) -> None:
    # r is below the simulated worst case by more than ε: Definition 5 says an ε-RC search finds it
    assume(case.worst - case.half_width > 1.05 * case.eps)
    result = run(case, mode)
    if result.verdict is Verdict.OVER_BUDGET or (result.verdict is Verdict.INCONCLUSIVE and not result.rc_holds):
        return  # not an ε-RC run (too costly, or the numerics ate the slack): Definition 5 does not apply
    assert result.verdict is Verdict.FALSIFIED, f"{result.verdict.value}: {result.message} ({case.cfg})"
    check_falsified(case, result)


def test_properties_exercise_both_verdicts() -> None:
    """The checks above are not vacuous: fixed draws of the generator give both verdicts."""
    k, eps, dt, horizon = 0.5, 0.4, 0.5, 2

    def rhs(y: np.ndarray, u: np.ndarray) -> np.ndarray:
        return np.array([-k * y[0] + u[0]])

    def case(half_width: float) -> Case:
        cfg = {
            "name": "fixed",
            "states": {"x": [-8.0, 8.0]},
            "initial": {"x": [-0.1, 0.1]},
            "inputs": {"u": [-1.0, 1.0]},
            "dynamics": {"x": f"-{k}*x + u"},
            "dt": dt,
            "horizon": horizon,
            "spec": {"always": {"inside_box": {"coords": ["x"], "center": [0.0], "half_width": half_width}}},
        }
        return Case(cfg, rhs, "always", 0, 0.0, half_width, eps, np.array([-0.1]), np.array([0.1]), -1.0, 1.0, dt, horizon)

    worst = 0.1 * math.exp(-k * dt * horizon) + (1 - math.exp(-k * dt * horizon)) / k
    safe, unsafe = case(worst + 2 * eps), case(worst - 2 * eps)
    assert abs(worst_estimate(safe) - worst) < 1e-8
    for mode in ("tree", "grid"):
        check_verified(safe, run(safe, mode))
        check_falsified(unsafe, run(unsafe, mode))
