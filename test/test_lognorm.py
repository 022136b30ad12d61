"""The one-sided (logarithmic-norm) RC coefficients: never above Theorem 3's, bounded for contracting systems, sound."""

from __future__ import annotations

import math

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from scipy.integrate import solve_ivp

from rc_verifier.core.lipschitz import transformed_lognorm, transformed_norms
from rc_verifier.core.problem import Transform
from rc_verifier.core.problem_file import problem_from_config
from rc_verifier.core.rc import rc_coefficients
from rc_verifier.core.registry import get_problem
from rc_verifier.core.verify import prepare, verify


@settings(max_examples=200, deadline=None)
@given(
    st.integers(1, 4).flatmap(
        lambda n: st.tuples(
            st.lists(st.floats(-5, 5), min_size=n * n, max_size=n * n),
            st.lists(st.floats(0.1, 10), min_size=n, max_size=n),
            st.floats(0.05, 3),
            st.integers(1, 8),
        )
    )
)
def test_one_sided_never_exceeds_theorem_3(case: tuple[list[float], list[float], float, int]) -> None:
    entries, scales, dt, horizon = case
    n = len(scales)
    jac = np.array(entries).reshape(n, n)
    jx = np.abs(jac)
    diag_hi = np.diag(jac).copy()
    ju = np.ones((n, 1))
    t = Transform(np.array(scales), np.ones(1), 1.0)
    mu, lu, _ = transformed_lognorm(jx, diag_hi, ju, t)
    lx, lu2, _ = transformed_norms(jx, ju, t)
    assert mu <= lx + 1e-12 and lu == lu2
    one = rc_coefficients(mu, lu, dt, horizon, t, 0.1, 1.0, True, kind="lognorm")
    paper = rc_coefficients(lx, lu, dt, horizon, t, 0.1, 1.0, True)
    assert one.lam <= paper.lam * (1 + 1e-12)
    assert one.gamma <= paper.gamma * (1 + 1e-12)


def test_contracting_system_has_bounded_coefficients() -> None:
    identity = Transform.identity(1, 1)
    lams = [rc_coefficients(-1.0, 1.0, 0.5, k, identity, 0.1, 1.0, True, kind="lognorm").lam for k in (1, 10, 100, 1000)]
    a = math.exp(-0.5)
    assert max(lams) <= 1 + 1 / (1 - a) + 1e-9
    assert lams[-1] == pytest.approx(1 + (1 - a**1000) / (1 - a))
    paper = rc_coefficients(1.0, 1.0, 0.5, 100, identity, 0.1, 1.0, True).lam
    assert paper > 1e20 > lams[2]


def test_zero_mu_limit_matches_closed_form() -> None:
    c = rc_coefficients(0.0, 2.0, 0.5, 4, Transform.identity(1, 1), 0.1, 1.0, True, kind="lognorm")
    assert c.lam == pytest.approx(5.0)  # K + 1 jumps
    assert c.gamma == pytest.approx(2.0 * 0.5 * 4)


def _decay(limit: float, k: float = 1.0) -> dict:
    return {
        "name": "decay",
        "states": {"x": [-3, 3]},
        "initial": {"x": [0.0, 0.2]},
        "inputs": {"u": [-0.5, 0.5]},
        "params": {"k": k},
        "dynamics": {"x": "-k*x + u"},
        "dt": 1.0,
        "horizon": 6,
        "spec": {"always": {"inside_box": {"coords": ["x"], "center": [0.0], "half_width": limit}}},
        "eps": 0.1,
        "mode": "grid",
    }


def test_lognorm_beats_paper_on_a_contracting_system_and_is_sound() -> None:
    problem = problem_from_config(_decay(limit=0.9))
    paper = prepare(problem, bound="paper")
    one = prepare(problem, bound="lognorm")
    assert one.constants.kind == "lognorm" and one.constants.l_x == pytest.approx(-1.0, abs=1e-9)
    assert one.rc.lam < paper.rc.lam / 100
    result = verify(problem, bound="lognorm")
    assert result.verdict.value == "verified" and result.bound == "lognorm"
    assert "logarithmic norm" in result.claim
    # independent check: the worst case keeps u = 0.5, x(t) = 0.5 + (0.2 - 0.5) e^{-t} < 0.9 - 0.1
    worst = solve_ivp(lambda t, x: -x + 0.5, (0, 6), [0.2], rtol=1e-10, atol=1e-12, dense_output=True)
    assert np.max(np.abs(worst.sol(np.linspace(0, 6, 601)))) < 0.8


def test_lognorm_falsifies_with_a_genuine_witness() -> None:
    result = verify(problem_from_config(_decay(limit=0.4)), bound="lognorm")
    assert result.verdict.value == "falsified"
    w = result.witness
    assert w is not None and w.genuine and np.max(np.abs(w.states[:, 0])) > 0.4


def test_auto_takes_the_cheaper_bound() -> None:
    lane = get_problem("lane-keeping").with_params({"kp": 3.0, "kd": 2.5}).with_input_box([-0.5], [0.5])
    assert verify(lane, bound="norm", budget=1e6).verdict.value == "over_budget"
    auto = verify(lane, method="uniform", budget=1e6)  # bound "auto" of the uniform search
    assert auto.bound == "lognorm" and auto.verdict.value == "verified"
    assert auto.counts["segments"] <= auto.counts["predicted_segments"]
