"""Soundness against exact reachability: random small linear systems and lane-keeping, verdicts vs closed forms.

For ẋ = A x + B u with u piecewise constant over K segments of δt, the state at time t is affine in
x0 and the inputs: x(t) = e^{At} x0 + Σ_k e^{A(t-τ_k)} Γ(τ_k - t_k) u_k, τ_k = min(t, t_{k+1}), with
Γ(τ) = ∫_0^τ e^{As} ds B, the top-right block of expm([[A, B], [0, 0]] τ). Over boxes of x0 and u_k
the extremes of each coordinate are attained at vertices and come in closed form (centre value ±
Σ |coefficient| · half-width), so the worst g of a final-time box spec is exact, and that of an
``always`` spec is exact at every instant of a time grid (an upper bound of the true worst g: a
negative grid value proves a violation). Checked: a ``verified`` is never contradicted (true worst
g < 0), a ``falsified`` witness really has g < 0. The oracle itself is checked against scipy's
solve_ivp first.
"""

from __future__ import annotations

import math
import os
from collections.abc import Sequence

import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st
from numpy.typing import ArrayLike
from scipy.integrate import solve_ivp
from scipy.linalg import expm

from rc_verifier.core.problem import Problem
from rc_verifier.core.problem_file import problem_from_config
from rc_verifier.core.registry import get_problem
from rc_verifier.core.result import Verdict, VerificationResult
from rc_verifier.core.verify import verify

#: float round-off of the oracle (expm, sums): well below any ε used here
TOL = 1e-9
#: examples of the random-linear-system property: 200, derandomised, in make test (repeatable in CI);
#: make stress sets RC_SOUNDNESS_EXAMPLES (test/stress/test_stress_soundness.py) for a larger, random sweep
EXAMPLES = int(os.environ.get("RC_SOUNDNESS_EXAMPLES", "200"))
SOUNDNESS_SETTINGS = settings(
    max_examples=EXAMPLES,
    deadline=None,
    derandomize="RC_SOUNDNESS_SEED_RANDOM" not in os.environ,
    suppress_health_check=[HealthCheck.too_slow],
)


# ------------------------------------------------------------------------------------ the oracle


def gamma(a: np.ndarray, b: np.ndarray, tau: float) -> tuple[np.ndarray, np.ndarray]:
    """(e^{Aτ}, ∫_0^τ e^{As} ds B) from one matrix exponential of the augmented matrix."""
    n, m = b.shape
    aug = np.zeros((n + m, n + m))
    aug[:n, :n], aug[:n, n:] = a, b
    e = expm(aug * tau)
    return e[:n, :n], e[:n, n:]


def affine_state(a: np.ndarray, b: np.ndarray, dt: float, k: int, t: float) -> tuple[np.ndarray, np.ndarray]:
    """x(t) = P x0 + Q u, u = (u_0, ..., u_{K-1}) stacked: returns (P, Q)."""
    n, m = b.shape
    p, _ = gamma(a, b, t)
    q = np.zeros((n, k * m))
    for j in range(k):
        t0, t1 = j * dt, min(t, (j + 1) * dt)
        if t <= t0:
            break
        _, g = gamma(a, b, t1 - t0)
        rest, _ = gamma(a, b, t - t1)
        q[:, j * m : (j + 1) * m] = rest @ g
    return p, q


def coordinate_range(
    p: np.ndarray, q: np.ndarray, x_lo: np.ndarray, x_hi: np.ndarray, u_lo: np.ndarray, u_hi: np.ndarray, k: int
) -> tuple[np.ndarray, np.ndarray]:
    """Exact min and max of every coordinate of P x0 + Q u over the boxes (vertex extremes)."""
    xc, xr = (x_lo + x_hi) / 2, (x_hi - x_lo) / 2
    uc, ur = np.tile((u_lo + u_hi) / 2, k), np.tile((u_hi - u_lo) / 2, k)
    centre = p @ xc + q @ uc
    radius = np.abs(p) @ xr + np.abs(q) @ ur
    return centre - radius, centre + radius


def worst_inside_box(lo: np.ndarray, hi: np.ndarray, coords: Sequence[int], center: Sequence[float], half_width: float) -> float:
    """min over the reachable box of h = min_i (half_width - |x_i - c_i|) (h is separable per coordinate)."""
    return min(half_width - max(abs(hi[i] - c), abs(lo[i] - c)) for i, c in zip(coords, center))


def exact_state(a: np.ndarray, b: np.ndarray, dt: float, x0: np.ndarray, inputs: np.ndarray, t: float) -> np.ndarray:
    p, q = affine_state(a, b, dt, len(inputs), t)
    return p @ x0 + q @ np.asarray(inputs, dtype=float).reshape(-1)


def test_oracle_matches_solve_ivp() -> None:
    """The closed form agrees with DOP853 (rtol 1e-11) on random systems, inputs and times."""
    rng = np.random.default_rng(7)
    for _ in range(20):
        n, m, k, dt = int(rng.integers(1, 4)), int(rng.integers(1, 3)), int(rng.integers(1, 4)), float(rng.uniform(0.1, 1.0))
        a, b = rng.uniform(-2, 2, (n, n)), rng.uniform(-1, 1, (n, m))
        x0, u = rng.uniform(-1, 1, n), rng.uniform(-1, 1, (k, m))
        t = float(rng.uniform(0, k * dt))
        x = x0.copy()
        for j in range(k):
            t0, t1 = j * dt, min(t, (j + 1) * dt)
            if t1 <= t0:
                break
            sol = solve_ivp(lambda _s, y, uj=u[j], a=a, b=b: a @ y + b @ uj, (t0, t1), x, method="DOP853", rtol=1e-11, atol=1e-13)
            x = sol.y[:, -1]
        np.testing.assert_allclose(exact_state(a, b, dt, x0, u, t), x, rtol=1e-8, atol=1e-10)
        # and the range is attained: a random vertex stays inside, the extreme vertex reaches it
        p, q = affine_state(a, b, dt, k, t)
        lo, hi = coordinate_range(p, q, x0 - 0.1, x0 + 0.1, -np.ones(m), np.ones(m), k)
        vertex_x = x0 + 0.1 * np.sign(p[0])
        vertex_u = np.sign(q[0]).reshape(k, m)
        assert exact_state(a, b, dt, vertex_x, vertex_u, t)[0] == pytest.approx(hi[0], abs=1e-9)
        assert np.all(lo <= exact_state(a, b, dt, x0, u * 0.5, t) + 1e-12)


# ------------------------------------------------------------------- random linear systems


@st.composite
def linear_problems(draw: st.DrawFn) -> tuple[Problem, dict]:
    """A 1- or 2-state linear system with one input and a final-time inside_box spec, as a problem file."""
    n = draw(st.integers(1, 2))
    quarter = st.integers(-8, 8).map(lambda i: i / 4)  # exact binary fractions: the oracle sees the same numbers
    a = [[draw(quarter) for _ in range(n)] for _ in range(n)]
    b = [draw(st.integers(-4, 4).map(lambda i: i / 4)) for _ in range(n)]
    names = [f"x{i + 1}" for i in range(n)]
    params = {f"a{i}{j}": a[i][j] for i in range(n) for j in range(n)} | {f"b{i}": b[i] for i in range(n)}
    dynamics = {names[i]: " + ".join([f"a{i}{j}*{names[j]}" for j in range(n)] + [f"b{i}*u"]) for i in range(n)}
    initial = {}
    for name in names:
        c = draw(st.integers(-4, 4)) / 4
        w = draw(st.sampled_from([0.0, 0.1, 0.25]))
        initial[name] = [c - w, c + w] if w else c
    u_lo = draw(st.integers(-4, 0)) / 4
    u_hi = draw(st.integers(0, 4)) / 4
    coord = draw(st.integers(0, n - 1))
    cfg = {
        "name": "random-linear",
        "states": {name: [-6.0, 6.0] for name in names},
        "initial": initial,
        "inputs": {"u": [u_lo, u_hi]},
        "params": params,
        "dynamics": dynamics,
        "dt": draw(st.sampled_from([0.25, 0.5])),
        "horizon": draw(st.integers(1, 3)),
        "spec": {
            "final": {
                "inside_box": {
                    "coords": [names[coord]],
                    "center": [draw(st.integers(-4, 4)) / 4],
                    "half_width": draw(st.sampled_from([0.25, 0.5, 1.0, 2.0])),
                }
            }
        },
        "eps": draw(st.sampled_from([0.1, 0.2, 0.4])),
        "mode": draw(st.sampled_from(["tree", "grid"])),
    }
    return problem_from_config(cfg, "hypothesis"), cfg


def exact_final_worst(cfg: dict) -> tuple[float, np.ndarray, np.ndarray]:
    """(exact worst g, A, B) of a problem made by :func:`linear_problems`."""
    names = list(cfg["states"])
    n = len(names)
    p = cfg["params"]
    a = np.array([[p[f"a{i}{j}"] for j in range(n)] for i in range(n)])
    b = np.array([[p[f"b{i}"]] for i in range(n)])
    init = [v if isinstance(v, list) else [v, v] for v in cfg["initial"].values()]
    x_lo, x_hi = np.array([v[0] for v in init]), np.array([v[1] for v in init])
    u_lo, u_hi = np.array([cfg["inputs"]["u"][0]]), np.array([cfg["inputs"]["u"][1]])
    k, dt = cfg["horizon"], cfg["dt"]
    pm, qm = affine_state(a, b, dt, k, k * dt)
    lo, hi = coordinate_range(pm, qm, x_lo, x_hi, u_lo, u_hi, k)
    box = cfg["spec"]["final"]["inside_box"]
    coords = [names.index(c) for c in box["coords"]]
    return worst_inside_box(lo, hi, coords, box["center"], box["half_width"]), a, b


@SOUNDNESS_SETTINGS
@given(linear_problems())
def test_random_linear_systems_are_never_wrongly_verified(case: tuple[Problem, dict]) -> None:
    """verified ⇒ exact worst g ≥ 0; falsified ⇒ its witness has exact g < 0 (and so does the worst case)."""
    problem, cfg = case
    result = verify(problem, method="uniform", budget=2e5)
    _check_against_exact(result, cfg)


@settings(max_examples=max(20, EXAMPLES // 5), deadline=None, derandomize="RC_SOUNDNESS_SEED_RANDOM" not in os.environ,
          suppress_health_check=[HealthCheck.too_slow])
@given(linear_problems())
def test_random_linear_systems_are_never_wrongly_verified_by_auto(case: tuple[Problem, dict]) -> None:
    """The default method (auto: uniform, probe, reach, adaptive) under the same exact oracle."""
    problem, cfg = case
    result = verify(problem, budget=2e5, method="auto", time_limit=3.0)
    _check_against_exact(result, cfg)


def _check_against_exact(result: VerificationResult, cfg: dict) -> None:
    worst, a, b = exact_final_worst(cfg)
    if result.verdict is Verdict.VERIFIED:
        assert worst >= -TOL, f"VERIFIED but the exact worst g is {worst:.6g}: {cfg}"
    elif result.verdict is Verdict.FALSIFIED:
        w = result.witness
        assert w is not None and w.genuine
        k, dt = cfg["horizon"], cfg["dt"]
        x_t = exact_state(a, b, dt, w.initial_state, w.input_sequence, k * dt)
        box = cfg["spec"]["final"]["inside_box"]
        i = list(cfg["states"]).index(box["coords"][0])
        g = box["half_width"] - abs(x_t[i] - box["center"][0])
        assert g < TOL and g == pytest.approx(w.g, abs=1e-6), (g, w.g, cfg)
        assert worst <= g + TOL
        assert np.all(w.input_sequence >= cfg["inputs"]["u"][0] - TOL) and np.all(w.input_sequence <= cfg["inputs"]["u"][1] + TOL)
    if worst >= TOL and result.verdict is Verdict.FALSIFIED:
        pytest.fail(f"falsified although every trajectory has g ≥ {worst:.4g} > 0: {cfg}")


# ---------------------------------------------------------------------------- lane-keeping


def lane_keeping_worst_g(kp: float, kd: float, lower: float, upper: float, samples: int = 151) -> float:
    """Worst g = min_t (0.5 - |e(t)|) of lane-keeping over all gust sequences, exact at ``samples`` instants of [0, 1.5].

    An upper bound of the true worst g (the grid may miss the peak): a negative value proves a violation.
    """
    a = np.array([[0.0, 1.0], [-kp, -kd]])
    b = np.array([[0.0], [1.0]])
    x0 = np.array([0.1, 0.0])
    k, dt = 3, 0.5
    worst = math.inf
    for t in np.linspace(0.0, k * dt, samples):
        p, q = affine_state(a, b, dt, k, float(t))
        lo, hi = coordinate_range(p, q, x0, x0, np.array([lower]), np.array([upper]), k)
        worst = min(worst, 0.5 - max(abs(lo[0]), abs(hi[0])))
    return worst


def lane_keeping_witness_g(kp: float, kd: float, x0: ArrayLike, inputs: ArrayLike) -> float:
    """g of one lane-keeping trajectory, re-simulated with solve_ivp (DOP853, dense in time)."""
    x = np.asarray(x0, dtype=float)
    g = math.inf
    for j, (w,) in enumerate(np.asarray(inputs, dtype=float).reshape(-1, 1)):
        sol = solve_ivp(
            lambda _t, y, w=w: [y[1], -kp * y[0] - kd * y[1] + w],
            (j * 0.5, (j + 1) * 0.5),
            x,
            method="DOP853",
            rtol=1e-11,
            atol=1e-13,
            dense_output=True,
        )
        e = sol.sol(np.linspace(j * 0.5, (j + 1) * 0.5, 201))[0]
        g = min(g, float(np.min(0.5 - np.abs(e))))
        x = sol.y[:, -1]
    return g


GAINS = [(1.0, 1.2), (0.1, 0.1), (-1.0, 0.0), (2.0, 2.0), (0.5, 0.5)]
BOUNDS = [(-0.3, 0.3), (-1.0, 1.0), (0.0, 0.6), (-0.5, 0.0)]


@pytest.mark.parametrize(("kp", "kd"), GAINS)
def test_lane_keeping_verdicts_agree_with_exact_reachability(kp: float, kd: float) -> None:
    """Every verdict over a grid of gains and gust bounds is consistent with the exact worst case."""
    base = get_problem("lane-keeping")
    for lower, upper in BOUNDS:
        worst = lane_keeping_worst_g(kp, kd, lower, upper)
        result = verify(base.with_params({"kp": kp, "kd": kd}).with_input_box([lower], [upper]))
        if result.verdict is Verdict.VERIFIED:
            assert worst >= -TOL, (kp, kd, lower, upper, worst)
        if result.verdict is Verdict.FALSIFIED:
            w = result.witness
            assert w is not None
            g = lane_keeping_witness_g(kp, kd, w.initial_state, w.input_sequence)
            assert g < 0 and g == pytest.approx(w.g, abs=1e-6), (kp, kd, lower, upper, g, w.g)
        if worst >= result.eps:
            assert result.verdict is not Verdict.FALSIFIED
