"""The adaptive search (rc_verifier/core/adaptive/): soundness against exact reachable sets, the family, anytime results.

Linear systems have exact reachable sets (test_reliability_soundness's oracle: the state is affine in x0
and the inputs); the logistic equation has a closed form that is monotone in x0. A ``verified`` must
never be contradicted by them, and a ``falsified`` witness must really violate the spec.
"""

from __future__ import annotations

import json
import math
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
from hypothesis import HealthCheck, assume, given, settings
from hypothesis import strategies as st
from test_reliability_soundness import TOL, exact_final_worst, exact_state, lane_keeping_worst_g, linear_problems

from rc_verifier.core import adaptive, reference
from rc_verifier.core import metric as metrics
from rc_verifier.core.errors import InputError
from rc_verifier.core.methods import Adaptive, Uniform
from rc_verifier.core.problem_file import problem_from_config
from rc_verifier.core.registry import get_problem
from rc_verifier.core.result import Verdict
from rc_verifier.core.verify import verify

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))
from bench import family  # noqa: E402

# ------------------------------------------------------------------------------ the metric


def test_growth_rates_bound_every_matrix_in_the_interval() -> None:
    """μ₂(R J R⁻¹) ≤ the bound for random J inside random interval matrices, for every candidate metric."""
    rng = np.random.default_rng(1)
    for _ in range(40):
        n = int(rng.integers(1, 5))
        centre = rng.normal(size=(n, n))
        radius = np.abs(rng.normal(size=(n, n))) * rng.choice([0.0, 0.3])
        lo, hi = centre - radius, centre + radius
        ju = rng.normal(size=(n, 1))
        for m in metrics.candidates(centre, np.ones(n)):
            mu, b = metrics.growth_rates(m, lo[None], hi[None], ju[None], ju[None])
            for _ in range(20):
                j = lo + (hi - lo) * rng.random((n, n))
                sym = m.r @ j @ m.r_inv
                true_mu = np.linalg.eigvalsh(0.5 * (sym + sym.T))[-1]
                assert true_mu <= mu[0] + 1e-12
            assert np.linalg.norm(m.r @ ju[:, 0]) <= b[0, 0] + 1e-12


def test_lyapunov_metric_contracts_a_lightly_damped_oscillator() -> None:
    """μ∞ is ≥ 0 for every diagonal T on an oscillator; the Lyapunov metric makes μ₂ negative."""
    a = np.array([[0.0, 1.0], [-4.0, -0.2]])
    lyap = [m for m in metrics.candidates(a, np.ones(2)) if m.label.startswith("Lyapunov")]
    assert lyap
    mus = [metrics.growth_rates(m, a[None], a[None], np.zeros((1, 2, 0)), np.zeros((1, 2, 0)))[0][0] for m in lyap]
    assert min(mus) < -0.01
    ident = metrics.growth_rates(metrics.identity(2), a[None], a[None], np.zeros((1, 2, 0)), np.zeros((1, 2, 0)))[0][0]
    assert ident > 0


# ------------------------------------------------------------------ soundness: exact reach sets


@settings(max_examples=25, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(linear_problems())
def test_random_linear_systems_are_never_wrongly_verified(case) -> None:
    """verified ⇒ the exact worst g ≥ 0; falsified ⇒ the witness's exact g < 0."""
    problem, cfg = case
    worst, a, b = exact_final_worst(cfg)
    result = verify(problem, method="adaptive", time_limit=5.0)
    assert result.mode == "adaptive"
    if result.verdict is Verdict.VERIFIED:
        assert worst >= -TOL, f"VERIFIED but the exact worst g is {worst:.6g}: {cfg}"
    elif result.verdict is Verdict.FALSIFIED:
        w = result.witness
        assert w is not None and w.genuine
        x_t = exact_state(a, b, cfg["dt"], w.initial_state, w.input_sequence, cfg["horizon"] * cfg["dt"])
        box = cfg["spec"]["final"]["inside_box"]
        i = list(cfg["states"]).index(box["coords"][0])
        assert box["half_width"] - abs(x_t[i] - box["center"][0]) < TOL
    else:
        # undecided only within the resolution: the exact worst g is below ε
        assert worst < result.eps + 1e-6, (worst, result.message, cfg)


@pytest.mark.parametrize(("kp", "kd", "w"), [(1.0, 1.2, 0.3), (1.0, 1.2, 1.0), (0.5, 0.5, 0.5), (3.0, 2.5, 0.8)])
def test_lane_keeping_against_exact_reachability(kp: float, kd: float, w: float) -> None:
    """An always spec: the adaptive verdict agrees with the exact worst lateral error on a time grid."""
    worst = lane_keeping_worst_g(kp, kd, -w, w)
    problem = get_problem("lane-keeping").with_params({"kp": kp, "kd": kd}).with_input_box([-w], [w])
    result = verify(problem, method="adaptive", time_limit=20.0)
    if result.verdict is Verdict.VERIFIED:
        assert worst >= -TOL
    if worst < -1e-3:
        assert result.verdict is Verdict.FALSIFIED and result.witness is not None and result.witness.genuine
    if worst > result.eps:
        assert result.verdict is Verdict.VERIFIED, result.message


def _logistic(c_hi: float) -> dict:
    return {
        "name": "logistic",
        "states": {"x": [0.0, 1.0]},
        "initial": {"x": [0.1, 0.3]},
        "inputs": {},
        "dynamics": {"x": "x*(1 - x)"},
        "dt": 0.5,
        "horizon": 4,
        "spec": {"final": {"inside_box": {"coords": ["x"], "center": [0.0], "half_width": c_hi}}},
        "eps": 0.01,
    }


def _logistic_exact(x0: float, t: float) -> float:
    return x0 * math.exp(t) / (1 - x0 + x0 * math.exp(t))


@pytest.mark.parametrize("offset", [0.03, 0.01, -0.01, -0.03])
def test_nonlinear_remainder_against_the_logistic_closed_form(offset: float) -> None:
    """x' = x(1 − x) is monotone in x0: the largest x(2) comes from x0 = 0.3; a box just above or below it."""
    top = _logistic_exact(0.3, 2.0)
    problem = problem_from_config(_logistic(top + offset), "test")
    result = verify(problem, method="adaptive", time_limit=20.0)
    if offset > 0.01 + 1e-9:
        assert result.verdict is Verdict.VERIFIED, result.message
    if offset < 0:
        assert result.verdict is Verdict.FALSIFIED, result.message
        assert _logistic_exact(float(result.witness.initial_state[0]), 2.0) > top + offset
    assert result.verdict is not Verdict.VERIFIED or offset > 0


def test_a_broken_linear_part_is_caught_by_the_oracle(monkeypatch: pytest.MonkeyPatch) -> None:
    """Fault injection: halving |S| h makes a violated lane-keeping instance 'verified'; the oracle says it is not."""
    problem = get_problem("lane-keeping").with_params({"kp": 1.0, "kd": 1.2}).with_input_box([-1.0], [1.0])
    worst = lane_keeping_worst_g(1.0, 1.2, -1.0, 1.0)
    assert worst < 0
    original = adaptive.SegmentAccumulator.deviation
    monkeypatch.setattr(adaptive.SegmentAccumulator, "deviation", lambda self, sens: 0.2 * original(self, sens))
    monkeypatch.setattr(adaptive.AdaptiveSearch, "_probe", lambda self, cells, bnd, rest: None)
    monkeypatch.setattr(adaptive.Simulator, "witness", lambda self, x0, uc: _never_genuine(self, x0, uc))
    result = verify(problem, method="adaptive", time_limit=5.0)
    assert result.verdict is Verdict.VERIFIED  # the injected fault bites ...
    assert worst < -TOL  # ... and the exact reachable set contradicts it


def _never_genuine(sim: adaptive.Simulator, x0: np.ndarray, uc: np.ndarray):
    p = sim.p
    w = reference.witness(p.spec, sim.atoms.predicates, sim.f, p.state_names, p.input_names, x0, list(uc), sim.dt, sim.atoms.rates)
    w.genuine = False
    return w


# ----------------------------------------------------------------------------- the family


@pytest.mark.parametrize("name", ["osc2", "lin4"])
@pytest.mark.parametrize("margin", [0.05, -0.05])
def test_family_linear_members(name: str, margin: float) -> None:
    """5 % margins: verified within a 60 s limit, falsified within a 10 s limit with an exact witness (times: bench/family.py)."""
    sys_ = family.SYSTEMS[name]
    worst, _, _, _ = family.worst_case(sys_)
    problem = sys_.problem(worst * (1 + margin))
    paper = verify(problem, method=Uniform(bound="norm"))
    assert paper.verdict is Verdict.OVER_BUDGET and max(paper.alpha_x, paper.alpha_u) < 1e-9
    result = verify(problem, method="adaptive", time_limit=60.0 if margin > 0 else 10.0)
    if margin > 0:
        assert result.verdict is Verdict.VERIFIED, result.message  # within its time limit: the limit is the bound
    else:
        assert result.verdict is Verdict.FALSIFIED, result.message
        w = result.witness
        assert w is not None and w.genuine and w.g < 0
        i = list(sys_.states).index(sys_.output)
        # the exact state at the witness's worst sampled instant leaves the box (one matrix exponential, not a dense grid)
        t_worst = float(w.times[int(np.argmax(np.abs(w.states[:, i])))])
        x_exact = exact_state(sys_.a, sys_.b, family.DT, w.initial_state, w.input_sequence, t_worst)[i]
        assert abs(x_exact) > worst * (1 + margin)


def test_family_nonlinear_member_at_twenty_percent() -> None:
    sys_ = family.SYSTEMS["pend2"]
    worst, _x0, _u, _ = family.worst_case(sys_)
    paper = verify(sys_.problem(worst * 1.2), method=Uniform(bound="norm"))
    assert paper.verdict is Verdict.OVER_BUDGET and max(paper.alpha_x, paper.alpha_u) < 1e-9
    safe = verify(sys_.problem(worst * 1.2), method="adaptive", time_limit=60.0)
    assert safe.verdict is Verdict.VERIFIED, safe.message
    unsafe = verify(sys_.problem(worst * 0.8), method="adaptive", time_limit=10.0)
    assert unsafe.verdict is Verdict.FALSIFIED and unsafe.witness.genuine


# ----------------------------------------------------------------------- paper, anytime, CLI


@pytest.mark.parametrize("name", ["paper-3", "paper-4"])
def test_paper_problems_need_far_fewer_segments_than_the_uniform_rc_grid(name: str) -> None:
    problem = get_problem(name)
    uniform = verify(problem, method=Uniform(search="grid", bound="norm", transform="identity"))
    result = verify(problem, method="adaptive")
    assert result.verdict is Verdict.VERIFIED, result.message
    assert result.counts["segments"] * 10 <= uniform.counts["predicted_segments"]


def test_time_limit_reports_what_is_certified_so_far() -> None:
    sys_ = family.SYSTEMS["pend2"]
    worst, _, _, _ = family.worst_case(sys_)
    result = verify(sys_.problem(worst * 1.001), method="adaptive", time_limit=0.3)
    assert result.verdict is Verdict.INCONCLUSIVE
    cov = result.coverage
    assert cov is not None and 0.0 <= cov["certified_fraction"] < 1.0
    assert cov["open_fraction"] > 0 and cov["cells_open"] > 0
    # the limit covers the set-up too: on a loaded machine it may strike before the first cell is bounded (−inf)
    assert cov["g_lower_bound"] == "-inf" or (isinstance(cov["g_lower_bound"], float) and cov["g_lower_bound"] <= 0)
    assert "time limit" in result.message
    assert json.loads(json.dumps(result.to_dict()))["coverage"]["cells_open"] == cov["cells_open"]


def test_bad_arguments_are_refused() -> None:
    problem = get_problem("lane-keeping")
    with pytest.raises(InputError, match="time limit"):
        verify(problem, method="adaptive", time_limit=-1)
    with pytest.raises(InputError, match="time limit"):
        verify(problem, time_limit=float("nan"))
    with pytest.raises(InputError, match="method"):
        verify(problem, method="fast")
    with pytest.raises(InputError, match="metric"):
        verify(problem, method="adaptive", metric="euclid")
    with pytest.raises(InputError, match="metric"):
        verify(problem, method=Adaptive(metric="euclid"))
    with pytest.raises(InputError, match="metric"):
        adaptive.verify_adaptive(problem, 0.1, metric="euclid")


def test_the_adaptive_package_does_not_import_the_uniform_search() -> None:
    """No verify <-> adaptive cycle: the spec constants come from core/spec_bounds, so a fresh import of adaptive leaves verify out."""
    code = "import sys, rc_verifier.core.adaptive; print(sorted(m for m in sys.modules if m.startswith('rc_verifier.core.verify')))"
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=120, cwd=ROOT)
    assert out.returncode == 0, out.stderr
    assert out.stdout.strip() == "[]"


def test_cli_adaptive() -> None:
    exe = [sys.executable, "-m", "rc_verifier.cli"]
    out = subprocess.run([*exe, "verify", "lane-keeping", "--method", "adaptive", "--json"], capture_output=True, text=True, timeout=120)
    assert out.returncode == 0, out.stderr
    data = json.loads(out.stdout)
    assert data["verdict"] == "verified" and data["mode"] == "adaptive" and data["coverage"]["certified_fraction"] == 1.0
    bad = subprocess.run([*exe, "verify", "lane-keeping", "--method", "adaptive", "--time-limit", "-3"],
                         capture_output=True, text=True, timeout=120)
    assert bad.returncode == 2 and len(bad.stderr.strip().splitlines()) == 1 and "time limit" in bad.stderr


def _scalar(c: float) -> dict:
    return {
        "name": "scalar-nonlinear",
        "states": {"x": [-2.0, 2.0]},
        "initial": {"x": [0.2, 0.4]},
        "inputs": {"w": [-0.5, 0.5]},
        "dynamics": {"x": "-x - 0.3*x**3 + 0.2*sin(2*x) + w"},
        "dt": 0.5,
        "horizon": 5,
        "spec": {"always": {"inside_box": {"coords": ["x"], "center": [0.0], "half_width": c}}},
        "eps": 0.03,
    }


def _scalar_worst() -> float:
    """Scalar ODEs do not cross: the largest |x(t)| comes from (x0, w) = (0.4, +0.5) or (0.2, −0.5), for every t."""
    from scipy.integrate import solve_ivp

    worst = 0.0
    for x0, w in ((0.4, 0.5), (0.2, -0.5)):
        sol = solve_ivp(lambda _t, x, w=w: -x - 0.3 * x**3 + 0.2 * np.sin(2 * x) + w, (0, 2.5), [x0], rtol=1e-12, atol=1e-14, dense_output=True)
        worst = max(worst, float(np.max(np.abs(sol.sol(np.linspace(0, 2.5, 20001))[0]))))
    return worst


@pytest.mark.parametrize("offset", [0.06, 0.01, -0.01, -0.03])
def test_nonlinear_with_inputs_against_the_comparison_principle(offset: float) -> None:
    """A nonlinear system with disturbances and an exactly known worst case: verdicts on both sides of it."""
    worst = _scalar_worst()
    problem = problem_from_config(_scalar(worst + offset), "test")
    if offset >= 0.06 or offset <= -0.03:
        # a definite verdict is asserted: a budget (≈3× what it takes), not a wall-clock limit that load can cut short
        result = verify(problem, method=Adaptive(budget=2e4))
    else:
        result = verify(problem, method="adaptive", time_limit=30.0)
    if offset > 0:
        assert result.verdict in (Verdict.VERIFIED, Verdict.INCONCLUSIVE), result.message
        if offset >= 0.06:
            assert result.verdict is Verdict.VERIFIED, result.message
    else:
        assert result.verdict is not Verdict.VERIFIED, result.message
        if offset <= -0.03:
            assert result.verdict is Verdict.FALSIFIED and result.witness.genuine, result.message


@settings(max_examples=12, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(
    st.floats(-1.5, 0.5),  # linear coefficient
    st.floats(-0.6, 0.6),  # cubic coefficient
    st.floats(-0.5, 0.5),  # sin coefficient
    st.floats(0.0, 0.6),  # disturbance half-width
    st.floats(-0.3, 0.3),  # margin offset of the box, relative to the exact worst |x|
)
def test_random_scalar_nonlinear_systems_are_never_wrongly_verified(a: float, b: float, c: float, w: float, rel: float) -> None:
    """ẋ = a x + b x³ + c sin(2x) + u: scalar trajectories never cross, so the exact worst |x| comes from two corners."""
    from scipy.integrate import solve_ivp

    def rhs(_t, x, u):
        return a * x + b * x**3 + c * np.sin(2 * x) + u

    worst = 0.0
    for x0, u in ((0.4, w), (0.2, -w)):
        sol = solve_ivp(rhs, (0, 2.0), [x0], args=(u,), rtol=1e-12, atol=1e-14, dense_output=True)
        assume(sol.success)  # finite-time blow-up: not a system with a reachable set to compare with
        worst = max(worst, float(np.max(np.abs(sol.sol(np.linspace(0, 2.0, 8001))[0]))))
    assume(worst < 1.5)
    half = worst * (1 + rel)
    assume(half > 0.05)
    cfg = {
        "name": "random-scalar",
        "states": {"x": [-2.0, 2.0]},
        "initial": {"x": [0.2, 0.4]},
        "inputs": {"u": [-w, w]},
        "params": {"a": a, "b": b, "c": c},
        "dynamics": {"x": "a*x + b*x**3 + c*sin(2*x) + u"},
        "dt": 0.5,
        "horizon": 4,
        "spec": {"always": {"inside_box": {"coords": ["x"], "center": [0.0], "half_width": half}}},
        "eps": 0.05,
    }
    result = verify(problem_from_config(cfg, "hypothesis"), method="adaptive", time_limit=3.0)
    if result.verdict is Verdict.VERIFIED:
        assert worst <= half + 1e-9, (worst, half, cfg)
    if result.verdict is Verdict.FALSIFIED:
        assert result.witness is not None and result.witness.genuine
        assert worst > half - 1e-9, (worst, half, cfg)
