"""The batched search of the diagonal transformation (core/transform_search.py).

The batch objective must equal the one-transformation formulas it vectorises (lipschitz, rc, dispersion), the search
must be deterministic and bounded, and it must find transformations as cheap as the identity or cheaper.
"""

from __future__ import annotations

import math
import time

import numpy as np
import pytest

from bench import cases
from rc_verifier.core import dispersion, transform_search
from rc_verifier.core.lipschitz import transformed_lognorm, transformed_norms
from rc_verifier.core.methods import DEFAULT_RESERVE
from rc_verifier.core.problem import Problem, Transform
from rc_verifier.core.rc import rc_coefficients
from rc_verifier.core.registry import get_problem
from rc_verifier.core.spec_bounds import spec_constants
from rc_verifier.core.verify import _SHARED_BOUND, _resolve_eps


def _inputs(problem: Problem):
    eps = _resolve_eps(None, problem)[0]
    eb = _SHARED_BOUND.entry_bounds(problem, problem.state_box)
    base = _SHARED_BOUND.constants(problem, Transform.identity(problem.n, problem.m), problem.state_box)
    l_b = spec_constants(problem, problem.state_box, base.rate).l_b
    return eb, eps, l_b


def _scalar(problem: Problem, eb, eps: float, l_b: float, mode: str, kind: str, t: Transform, smooth: bool) -> float:
    """The objective as the one-transformation code computes it (the Nelder–Mead search's objective)."""
    if kind == "lognorm":
        lx, lu, _ = transformed_lognorm(eb.jx, eb.jx_diag_hi, eb.ju, t)
    else:
        lx, lu, _ = transformed_norms(eb.jx, eb.ju, t)
    rc = rc_coefficients(lx, lu, problem.dt, problem.horizon, t, eps, l_b, problem.m > 0, kind)
    value, _, _ = dispersion.best_log_work(problem, t, rc, eps / l_b * (1.0 - DEFAULT_RESERVE), mode, smooth=smooth)
    return value if math.isfinite(value) else 1e6 + float(rc.log_lam)


PROBLEMS = {
    "paper-1": lambda: get_problem("paper-1"),
    "paper-2": lambda: get_problem("paper-2"),
    "paper-3": lambda: get_problem("paper-3"),
    "lane-keeping": lambda: get_problem("lane-keeping"),
    "lin2-K8": lambda: cases.lin2(8),
    "lin2-K40": lambda: cases.lin2(40),  # past CLOSED_FORM_HORIZON: the smooth objective sums in closed form
    "quadrotor6": lambda: cases.quadrotor(),
}


@pytest.mark.parametrize("name", sorted(PROBLEMS))
@pytest.mark.parametrize("kind", ["norm", "lognorm"])
def test_batch_objective_equals_the_scalar_formulas(name: str, kind: str) -> None:
    problem = PROBLEMS[name]()
    eb, eps, l_b = _inputs(problem)
    rng = np.random.default_rng(7)
    z = rng.normal(0.0, 2.0, size=(12, problem.n + problem.m))
    z[0] = 0.0
    for mode in ("tree", "grid"):
        objective = transform_search.Objective(problem, eb, eps, l_b, mode, DEFAULT_RESERVE, kind)
        for smooth in (False, True):
            batch = objective.values(z, smooth=smooth)
            scalar = np.array([_scalar(problem, eb, eps, l_b, mode, kind, objective.transform_of(row), smooth) for row in z])
            # the closed-form depth sum and the term-by-term one differ by rounding only
            np.testing.assert_allclose(batch, scalar, rtol=1e-9, atol=1e-9, err_msg=f"{mode} smooth={smooth}")


def test_batch_objective_catches_a_wrong_formula(monkeypatch: pytest.MonkeyPatch) -> None:
    """The comparison above can fail: a γ off by a factor 2 shows."""
    problem = get_problem("lane-keeping")
    eb, eps, l_b = _inputs(problem)
    objective = transform_search.Objective(problem, eb, eps, l_b, "tree", DEFAULT_RESERVE, "norm")
    real = objective._rc_logs
    monkeypatch.setattr(objective, "_rc_logs", lambda *a: (lambda lam, gam: (lam, gam + math.log(2.0)))(*real(*a)))
    z = np.zeros((1, problem.n + problem.m))
    scalar = _scalar(problem, eb, eps, l_b, "tree", "norm", objective.transform_of(z[0]), False)
    assert abs(objective.values(z, smooth=False)[0] - scalar) > 1e-3


@pytest.mark.parametrize("name", ["paper-1", "paper-3", "lane-keeping", "lin2-K8", "quadrotor6"])
def test_search_is_deterministic_bounded_and_no_worse_than_the_identity(name: str) -> None:
    problem = PROBLEMS[name]()
    eb, eps, l_b = _inputs(problem)
    dims = problem.n + problem.m
    for kind in ("norm", "lognorm"):
        stats = transform_search.SearchStats()
        first, complete = transform_search.search(problem, eb, eps, l_b, "tree", DEFAULT_RESERVE, kind, stats=stats)
        again, _ = transform_search.search(problem, eb, eps, l_b, "tree", DEFAULT_RESERVE, kind)
        assert complete
        assert np.array_equal(first.tx, again.tx) and np.array_equal(first.tu, again.tu)
        # the starts, the compass polls (each within the cap) and the final exact check
        pattern = len(transform_search._directions(dims)) * (transform_search.SCALES_PER_BATCH if dims <= 3 else 1) + 1
        assert stats.evaluations <= transform_search.evaluation_cap(dims) + pattern + 8, stats
        identity = Transform.identity(problem.n, problem.m)
        assert _scalar(problem, eb, eps, l_b, "tree", kind, first, False) <= _scalar(
            problem, eb, eps, l_b, "tree", kind, identity, False
        ) + 1e-9


def test_a_passed_deadline_returns_the_best_start_as_incomplete() -> None:
    problem = get_problem("lane-keeping")
    eb, eps, l_b = _inputs(problem)
    t, complete = transform_search.search(problem, eb, eps, l_b, "tree", DEFAULT_RESERVE, "norm", deadline=time.perf_counter() - 1)
    assert not complete
    assert np.all(t.tx > 0) and np.all(t.tu > 0)


def test_large_problems_spend_a_bounded_work() -> None:
    """40 states: the cap follows the work model, not 400 evaluations per entry."""
    dims = 40
    assert transform_search.evaluation_cap(dims) == int(transform_search.SEARCH_WORK / (dims * dims + transform_search.THETAS_COARSE.size * dims))
    assert transform_search.evaluation_cap(3) == 3 * transform_search.EVALS_PER_DIM
