"""Black-box dynamics: a plain numpy function with user-given constants, and what results say about it."""

from __future__ import annotations

import numpy as np
import pytest
import sympy

from rc_verifier.core.dynamics import BlackBoxDynamics
from rc_verifier.core.errors import ProblemError
from rc_verifier.core.problem import Box, Problem, Transform
from rc_verifier.core.spec import spec_from_config
from rc_verifier.core.verify import verify


def _problem(limit: float, lipschitz_x: float = 0.5) -> Problem:
    """ẋ = -0.5 x + u, x(0) ∈ [0, 0.1], |u| ≤ 0.2, 2 s; safe while |x| < limit."""

    def f(x: np.ndarray, u: np.ndarray, params: dict) -> np.ndarray:
        return -params["k"] * x + u

    states = {"x": sympy.Symbol("x", real=True)}
    spec = spec_from_config({"always": {"inside_box": {"coords": ["x"], "center": [0.0], "half_width": limit}}}, states)
    return Problem(
        name="blackbox",
        state_names=("x",),
        state_box=Box.of([-2.0], [2.0]),
        initial_box=Box.of([0.0], [0.1]),
        input_names=("u",),
        input_box=Box.of([-0.2], [0.2]),
        params={"k": 0.5},
        dynamics=BlackBoxDynamics(fn=f, lipschitz_x=lipschitz_x, lipschitz_u=1.0, max_rate=[1.2]),
        dt=1.0,
        horizon=2,
        spec=spec,
    )


def test_blackbox_verified_says_constants_are_user_given() -> None:
    result = verify(_problem(limit=1.5), eps=0.3, search="tree")
    assert result.verdict.value == "verified"
    assert result.lipschitz_sound is False
    assert "user-given" in result.lipschitz_source
    assert "user-given" in result.message
    assert result.l_x == pytest.approx(0.5)
    assert result.rc_lhs < result.sigma


def test_blackbox_falsified_with_genuine_witness() -> None:
    # |x| reaches 0.1·e^{-1} + 0.4·(1 - e^{-1}) ≈ 0.29 > 0.2 with u = 0.2 throughout
    result = verify(_problem(limit=0.2), eps=0.02, search="tree")
    assert result.verdict.value == "falsified"
    assert result.witness is not None and result.witness.genuine
    assert result.witness.g < 0
    assert np.max(np.abs(result.witness.states[:, 0])) > 0.2


def test_blackbox_rejects_transformations() -> None:
    with pytest.raises(ProblemError, match="user-given"):
        verify(_problem(limit=1.5), eps=0.3, transform=Transform.of([2.0], [1.0], 1.0, 1, 1))
