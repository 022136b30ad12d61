"""Numerical robustness (issue 11 §1, §2, §4; issue 13): no traceback, honest budgets, time limits and margins.

One test per item: the reference re-simulation's time grid, non-smooth dynamics (abs/min/max/sign) in the
adaptive and the uniform search, infinite Jacobian enclosures in the log-norm bound, the adaptive budget,
the adaptive time limit, the robustness of an adaptive result, and the outer box leaving f's domain.
"""

from __future__ import annotations

import json
import math
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest
from test_reliability_soundness import lane_keeping_worst_g

from rc_verifier.core import metric as metrics
from rc_verifier.core import reference
from rc_verifier.core.errors import InputError, ProblemError
from rc_verifier.core.problem_file import problem_from_config
from rc_verifier.core.registry import get_problem
from rc_verifier.core.result import Verdict
from rc_verifier.core.verify import verify

#: the step lengths of issue 11 for which k·dt + linspace(0, dt) lands past (k+1)·dt
LISTED_DT = (0.3, 0.6, 0.7, 0.9, 0.95, 0.41, 0.07, 0.1)


def _integrator(dt: float = 0.3, horizon: int = 6, spec: str = "1.5 - x") -> dict:
    """The minimal case of issue 11: ẋ = w, w ∈ [−1, 1]."""
    return {
        "name": "integrator",
        "states": {"x": [-3.0, 3.0]},
        "initial": {"x": 0.0},
        "inputs": {"w": [-1.0, 1.0]},
        "dynamics": {"x": "w"},
        "dt": dt,
        "horizon": horizon,
        "spec": {"always": {"expr": spec}},
        "eps": 0.1,
    }


def _oscillator(term: str, initial: list[float] | None = None) -> dict:
    """A damped oscillator with a non-smooth term in its force."""
    return {
        "name": "nonsmooth",
        "states": {"x": [-2.0, 2.0], "v": [-3.0, 3.0]},
        "initial": {"x": initial or [-0.1, 0.1], "v": 0.0},
        "inputs": {"w": [-0.3, 0.3]},
        "dynamics": {"x": "v", "v": f"-x - v - 0.2*{term} + w"},
        "dt": 0.5,
        "horizon": 4,
        "spec": {"always": {"inside_box": {"coords": ["x"], "center": [0.0], "half_width": 1.0}}},
        "eps": 0.1,
    }


def _hard() -> dict:
    """An abs-kinked oscillator that needs about 800 segments and 6 s to verify (91 cells, 7 splits deep)."""
    cfg = _oscillator("abs(x)", initial=[-0.3, 0.3])
    cfg["inputs"]["w"] = [-1.0, 1.0]
    cfg["eps"] = 0.02
    return cfg


def _sampled_worst(problem, count: int = 60, seed: int = 0) -> float:
    """An upper bound of the true worst g: the reference trajectories of random corners of X_init × U^K."""
    rng = np.random.default_rng(seed)
    f = problem.dynamics.batch(problem.params)
    spec = problem.spec
    from rc_verifier.core.verify import _spec_constants

    sc = _spec_constants(problem, problem.state_box, np.ones(problem.n))
    worst = math.inf
    lo_x, hi_x = problem.initial_box.lower, problem.initial_box.upper
    lo_u, hi_u = problem.input_box.lower, problem.input_box.upper
    for _ in range(count):
        x0 = np.where(rng.random(problem.n) < 0.5, lo_x, hi_x)
        inputs = [np.where(rng.random(problem.m) < 0.5, lo_u, hi_u) for _ in range(problem.horizon)]
        times, states, _ = reference.simulate(f, x0, inputs, problem.dt, problem.m)
        g, _ = reference.evaluate(spec, sc.predicates, times, states, [0.0] * len(spec.atoms))
        worst = min(worst, g)
    return worst


# ------------------------------------------------------------------------------ reference re-simulation


def test_reference_time_grid_stays_inside_each_segment_for_every_listed_dt() -> None:
    """k·dt + linspace(0, dt) overshot (k+1)·dt by 1 ulp (solve_ivp: 't_eval not within t_span'); now it never does."""
    problem = problem_from_config(_integrator())
    f = problem.dynamics.batch(problem.params)
    for dt in LISTED_DT:
        horizon = 14  # the first overshooting segment of every listed dt is ≤ 12
        times, states, _ = reference.simulate(f, np.zeros(1), [np.ones(1)] * horizon, dt, 1)
        assert times[-1] == horizon * dt
        assert np.all(np.diff(times) > 0)
        assert states[-1, 0] == pytest.approx(horizon * dt, rel=1e-9)


@pytest.mark.parametrize("method", ["tree", "grid", "adaptive"])
def test_minimal_case_of_issue_11_runs_in_every_method(method: str) -> None:
    """ẋ = w, dt 0.3, K 6, always 1.5 − x: x reaches 1.8, a violation, re-simulated without a crash."""
    problem = problem_from_config(_integrator())
    if method == "adaptive":
        result = verify(problem, method="adaptive")
    else:
        result = verify(problem, 0.5 if method == "tree" else None, search=method)
    assert result.verdict in (Verdict.FALSIFIED, Verdict.INCONCLUSIVE), result.message
    assert result.witness is not None  # re-simulated by the reference integrator (where it crashed)
    assert result.witness.times[-1] == 6 * 0.3


def test_safe_case_with_a_listed_dt_re_simulates_its_relaxed_witness() -> None:
    """A safe case (x ≤ 4.2 < 4.25) whose relaxed falsifier is re-simulated: it crashed there too."""
    problem = problem_from_config(_integrator(dt=0.7, horizon=6, spec="4.25 - x"))
    result = verify(problem, 0.2, search="grid")
    assert result.verdict is Verdict.INCONCLUSIVE and result.witness is not None and result.witness.g > 0
    assert verify(problem, method="adaptive").verdict is Verdict.VERIFIED


# ------------------------------------------------------------------------------ non-smooth dynamics


def test_sign_and_heaviside_enclosures_are_interval_slopes_across_zero() -> None:
    """The first derivatives of abs/max/min: sign ∈ [−1, 1] and Heaviside ∈ [0, 1] on a box across 0 (Clarke)."""
    import sympy

    from rc_verifier.core.interval import enclose

    x = sympy.Symbol("x", real=True)
    assert enclose(sympy.sign(x), {x: (-0.5, 2.0)}) == (-1.0, 1.0)
    assert enclose(sympy.Heaviside(x), {x: (-0.5, 2.0)}) == (0.0, 1.0)
    assert enclose(sympy.diff(sympy.Abs(x), x), {x: (-1e-9, 1e-9)}) == (-1.0, 1.0)
    lo, hi = enclose(sympy.diff(sympy.Max(x, 0), x), {x: (-1.0, 1.0)})
    assert lo <= 0.0 and hi >= 1.0


@pytest.mark.parametrize("term", ["abs(x)", "max(x, 0)", "min(x, 0)", "abs(v)*v"])
def test_adaptive_handles_abs_min_max_soundly(term: str) -> None:
    """Their second derivatives hold DiracDelta: the kink cells fall back to the first-order remainder, still sound."""
    problem = problem_from_config(_oscillator(term))
    result = verify(problem, method="adaptive")
    assert result.verdict is Verdict.VERIFIED, result.message
    remainder = [c for c in result.checks if c.startswith("remainder:")]
    assert remainder and "first-order" in remainder[0]
    assert 0 < result.robustness <= _sampled_worst(problem) + 1e-9


def test_sign_is_refused_in_one_line_by_the_uniform_search(tmp_path: Path) -> None:
    problem = problem_from_config(_oscillator("sign(x)"))
    with pytest.raises(ProblemError, match=r"dynamics v: sign\(x\) is discontinuous: no Lipschitz constant"):
        verify(problem, search="grid")
    path = tmp_path / "sign.yaml"
    path.write_text(json.dumps(_oscillator("sign(x)")))  # JSON is YAML
    out = subprocess.run(
        [sys.executable, "-m", "rc_verifier.cli", "verify", "--problem-file", str(path), "--search", "grid"],
        capture_output=True, text=True, timeout=120,
    )
    assert out.returncode == 2 and len(out.stderr.strip().splitlines()) == 1 and "discontinuous" in out.stderr


def test_sign_in_the_adaptive_search_certifies_only_off_the_jump() -> None:
    """Trajectories across sign's jump: reported (inconclusive, nothing claimed); off the jump: verified."""
    across = verify(problem_from_config(_oscillator("sign(x)")), method="adaptive")
    assert across.verdict is Verdict.INCONCLUSIVE
    assert "discontinuity" in across.message and any("discontinuous right-hand side" in c for c in across.checks)
    off = problem_from_config(_oscillator("sign(x - 1.5)"))
    result = verify(off, method="adaptive")
    assert result.verdict is Verdict.VERIFIED, result.message
    assert 0 < result.robustness <= _sampled_worst(off) + 1e-9


# ------------------------------------------------------------------------------ the log-norm bound


def test_log_norm_bound_maps_unbounded_enclosures_to_inf() -> None:
    """±inf (1/cos near π/2) or huge entries meant LinAlgError; now: +inf for those boxes, the rest unchanged."""
    rng = np.random.default_rng(3)
    n = 12
    lo = rng.normal(size=(4, n, n))
    hi = lo + np.abs(rng.normal(size=(4, n, n)))
    lo[1, 3, 7], hi[1, 3, 7] = -np.inf, np.inf
    lo[2], hi[2] = -1e300, 1e300
    hi[3, 0, 0] = np.nan
    for m in metrics.candidates(0.5 * (lo[0] + hi[0]), np.ones(n)):
        mu = metrics.log_norm_bound(m, lo, hi)
        assert np.isfinite(mu[0]) and np.all(np.isinf(mu[1:])) and np.all(mu[1:] > 0)
        ju_lo, ju_hi = lo[:, :, :2].copy(), hi[:, :, :2].copy()
        ju_lo[1, 0, 0], ju_hi[1, 0, 0] = -np.inf, np.inf  # inf − inf would be NaN
        _, b = metrics.growth_rates(m, lo, hi, ju_lo, ju_hi)
        assert np.isfinite(b[0]).all() and np.isinf(b[1, 0]) and not np.isnan(b).any()


def test_log_norm_bound_falls_back_to_gershgorin_when_lapack_fails(monkeypatch: pytest.MonkeyPatch) -> None:
    rng = np.random.default_rng(4)
    lo = rng.normal(size=(5, 4, 4))
    hi = lo + 0.1
    m = metrics.identity(4)
    exact = metrics.log_norm_bound(m, lo, hi)

    def broken(_a):
        raise np.linalg.LinAlgError("Eigenvalues did not converge")

    monkeypatch.setattr(np.linalg, "eigvalsh", broken)
    coarse = metrics.log_norm_bound(m, lo, hi)
    assert np.all(np.isfinite(coarse)) and np.all(coarse >= exact - 1e-12)


# ------------------------------------------------------------------------------ budget and time limit


def test_adaptive_budget_is_a_budget() -> None:
    problem = get_problem("lane-keeping")
    tiny = verify(problem, method="adaptive", budget=1)
    assert tiny.verdict is Verdict.OVER_BUDGET and tiny.counts["segments"] <= 1
    assert "budget" in tiny.message
    # a problem that needs splits (about 800 segments): it stops at the budget, never past it
    hard = problem_from_config(_hard())
    for budget in (20, 60, 150):
        result = verify(hard, method="adaptive", budget=budget)
        assert result.counts["segments"] <= budget
        assert result.verdict in (Verdict.INCONCLUSIVE, Verdict.OVER_BUDGET, Verdict.FALSIFIED)
        if result.verdict is Verdict.INCONCLUSIVE:
            assert "budget" in result.message


def _cvdp23() -> dict:
    """ARCH-COMP's coupled Van der Pol (issue 13): its set-up alone runs for tens of seconds on numpy."""
    return {
        "name": "cvdp23",
        "states": {"x1": [-3, 3], "y1": [-3.5, 3.5], "x2": [-3, 3], "y2": [-3.5, 3.5], "b": [1, 3]},
        "initial": {"x1": [1.25, 1.55], "y1": [2.35, 2.45], "x2": [1.25, 1.55], "y2": [2.35, 2.45], "b": [1, 3]},
        "dynamics": {
            "x1": "y1", "y1": "(1 - x1**2)*y1 + b*(x2 - x1) - x1",
            "x2": "y2", "y2": "(1 - x2**2)*y2 - b*(x2 - x1) - x2", "b": "0",
        },
        "dt": 0.1,
        "horizon": 70,
        "spec": {"all": [{"always": {"expr": "2.75 - y1"}}, {"always": {"expr": "2.75 - y2"}}]},
        "eps": 0.02,
    }


def test_time_limit_stops_the_adaptive_search() -> None:
    """--time-limit 2, set-up included: the run ends (an ignored limit fails: 12 s past it); nothing is overclaimed.

    How promptly it stops (within 1.5 s of the limit on an idle machine) is a benchmark figure, not asserted here.
    """
    for cfg in (_cvdp23(), _hard()):
        problem = problem_from_config(cfg)
        t0 = time.perf_counter()
        result = verify(problem, method="adaptive", time_limit=2.0)
        wall = time.perf_counter() - t0
        assert wall < 2.0 + 10.0, (cfg["name"], wall)
        if result.verdict is Verdict.INCONCLUSIVE:
            assert "time limit" in result.message
            assert result.robustness == -math.inf or result.robustness < 0
        assert result.verdict is not Verdict.VERIFIED or cfg["name"] != "cvdp23"


# ------------------------------------------------------------------------------ robustness


def test_verified_adaptive_result_reports_its_proven_margin() -> None:
    """Robustness = g_lower_bound = the proven lower bound of g (> 0 here), below the exact worst g."""
    result = verify(get_problem("lane-keeping"), method="adaptive")
    assert result.verdict is Verdict.VERIFIED
    cov = result.coverage
    assert cov is not None and isinstance(cov["g_lower_bound"], float)
    assert result.robustness == cov["g_lower_bound"] > 0.05
    assert result.robustness <= lane_keeping_worst_g(1.0, 1.2, -0.3, 0.3) + 1e-12
    assert result.to_dict()["robustness"] == result.robustness


def test_inconclusive_adaptive_result_reports_the_best_proven_bound() -> None:
    problem = problem_from_config(_hard())
    result = verify(problem, method="adaptive", budget=150)
    assert result.verdict is Verdict.INCONCLUSIVE
    g = result.coverage["g_lower_bound"]
    assert result.robustness == (g if isinstance(g, float) else -math.inf)
    assert result.robustness < 0


# ------------------------------------------------------------------------------ the outer box and f's domain


def _sqrt_problem(lower: float, horizon: int) -> dict:
    return {
        "name": "sqrt-decay",
        "states": {"x": [lower, 2.0]},
        "initial": {"x": [1.4, 1.5]},
        "dynamics": {"x": "-1 + 0.1*sqrt(x)"},
        "dt": 0.5,
        "horizon": horizon,
        "spec": {"always": {"expr": "3 - x"}},
        "eps": 0.1,
    }


def test_outer_box_narrows_where_f_leaves_its_domain_and_says_so() -> None:
    """sqrt over X widened by its widths reaches x < 0: the search narrows its outer box (X holds the trajectories)."""
    result = verify(problem_from_config(_sqrt_problem(0.5, 1)), method="adaptive")
    assert result.verdict is Verdict.VERIFIED, result.message
    assert any("narrower outer box" in c for c in result.checks)


def test_domain_error_only_over_the_widened_box_is_one_line() -> None:
    """Trajectories leave X towards sqrt's domain edge: the restart's box leaves the domain; one line says where."""
    with pytest.raises(InputError, match=r"only over the widened box .* \(the adaptive search's outer box\), not over X: "):
        verify(problem_from_config(_sqrt_problem(0.6, 3)), method="adaptive")


def test_dynamics_undefined_inside_x_init_is_named_without_warnings() -> None:
    """ẍ = −1/x − ẋ with x = 0 in X_init: no method can decide; the result names each method's cause once
    (the Jacobian unbounded over X, the trajectory that blew up and where it started), and numpy's
    divide-by-zero warnings do not reach the user."""
    import warnings

    problem = problem_from_config({
        "name": "singular", "states": {"x": [-1, 1], "v": [-2, 2]},
        "initial": {"x": [-0.1, 0.1], "v": [-0.1, 0.1]}, "inputs": {"w": [-0.1, 0.1]},
        "dynamics": {"x": "v", "v": "-1/x - v + w"}, "dt": 0.2, "horizon": 5,
        "spec": {"always": {"expr": "1 - x**2"}},
    })
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        result = verify(problem, time_limit=2.0)
    assert result.verdict is Verdict.INCONCLUSIVE, result.message
    assert "Errors: " in result.message, result.message
    assert "Jacobian or rate unbounded" in result.message, result.message
    assert "non-finite" in result.message and "the first from state (0, 0)" in result.message, result.message
    assert result.message.count("Jacobian or rate unbounded") == 1, result.message
    assert not [w for w in caught if issubclass(w.category, RuntimeWarning)], [str(w.message) for w in caught]
