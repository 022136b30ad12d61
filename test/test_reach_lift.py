"""Lifting (rc_verifier/core/reach/lift.py, docs/reach.md "Lifting"): σ = K·x and τ = tanh(σ) as extra coordinates.

Checked: the lifted right-hand side equals the original on the lifted manifold; the affine re-enclosure
a·σ + b ± e bounds φ on a dense grid and a halved e is caught; every lifted point of a zonotope lies in its
re-lifted zonotope (LP membership); simulated cart-pole trajectories with random gust sequences never leave
the lifted enclosures; and lifting is what proves the cart-pole at +50 %.
"""

from __future__ import annotations

import copy
from pathlib import Path

import numpy as np
import pytest
import sympy
import yaml
from scipy.optimize import linprog
from test_reach import _rk4

from rc_verifier.core.problem_file import problem_from_config
from rc_verifier.core.reach import algorithm
from rc_verifier.core.reach.lift import Lift, _affine_fit, lift, relift
from rc_verifier.core.reach.model import build_model
from rc_verifier.core.reach.zonotope import Zonotope

CARTPOLE = Path(__file__).resolve().parents[1] / "bench" / "models" / "cartpole.yaml"
TOL = 1e-9


def _cartpole(factor: float = 1.1, horizon: int | None = None) -> object:
    cfg = yaml.safe_load(CARTPOLE.read_text())
    spec = copy.deepcopy(cfg["spec"])
    box = spec["always"]["inside_box"]
    box["half_width"] = [w / 1.1 * factor for w in box["half_width"]]
    cfg["spec"] = spec
    if horizon is not None:
        cfg["horizon"] = horizon
    return problem_from_config(cfg)


def _in_zonotope(z: Zonotope, p: np.ndarray, tol: float = TOL) -> bool:
    k = z.g.shape[1]
    a_ub = np.block([[z.g, -np.ones((z.dim, 1))], [-z.g, -np.ones((z.dim, 1))]])
    b_ub = np.concatenate([p - z.c, z.c - p])
    res = linprog(np.r_[np.zeros(k), 1.0], A_ub=a_ub, b_ub=b_ub, bounds=[(-1, 1)] * k + [(0, None)], method="highs")
    return bool(res.status == 0 and res.fun <= tol)


def test_lift_finds_the_feedback_and_its_saturation_only() -> None:
    prob = _cartpole()
    model = build_model(prob, lifted=True)
    assert model.lift is not None and len(model.lift.symbols) == 1 and len(model.lift.values) == 1
    assert model.lift.values[0].func is sympy.tanh
    assert model.n == 6 and model.n_x == 4 and model.m == 1
    k = 0.5 * (model.lift.k_lo + model.lift.k_hi)
    # the tanh argument −(−1.0 p − 2.303 v − 31.894 th − 8.178 om)/fmax, fmax = 10
    assert np.allclose(k, [[0.1, 0.2303, 3.1894, 0.8178]], rtol=1e-12)
    assert build_model(prob, lifted=False).lift is None
    # polynomial dynamics, or a function of one state only: nothing to lift
    x, y = sympy.symbols("x y")
    assert lift([y, (1 - x**2) * y - x], [x, y], set()) is None
    assert lift([y, -sympy.sin(x) - sympy.tanh(3 * y)], [x, y], set()) is None


def test_lifted_rhs_equals_the_original_on_the_manifold() -> None:
    prob = _cartpole()
    plain = build_model(prob, lifted=False)
    model = build_model(prob, lifted=True)
    assert model.lift is not None
    rng = np.random.default_rng(3)
    k = 0.5 * (model.lift.k_lo + model.lift.k_hi)[0]
    for _ in range(50):
        x = rng.uniform(-0.5, 0.5, 4)
        u = rng.uniform(-2, 2, 1)
        f = np.asarray(plain.rhs(*x, *u), dtype=float).reshape(-1)  # type: ignore[operator]
        s = float(k @ x)
        lifted = np.asarray(model.rhs(*x, s, np.tanh(s), *u), dtype=float).reshape(-1)  # type: ignore[operator]
        assert np.allclose(lifted[:4], f, rtol=1e-12, atol=1e-12)
        assert lifted[4] == pytest.approx(float(k @ f), rel=1e-12, abs=1e-12)
        assert lifted[5] == pytest.approx((1 - np.tanh(s) ** 2) * float(k @ f), rel=1e-12, abs=1e-12)


@pytest.mark.parametrize("func", [sympy.tanh, sympy.sin, sympy.atan])
def test_affine_fit_bounds_the_function_and_a_halved_error_is_caught(func: type) -> None:
    prob = _cartpole()
    lf = build_model(prob, lifted=True).lift
    assert lf is not None
    s = sympy.Symbol("s", real=True)
    from rc_verifier.core.interval import IntervalFunction
    from rc_verifier.core.reach.lift import Value

    v = Value(sympy.Symbol("t"), func, 0, IntervalFunction([func(s), sympy.diff(func(s), s)], [s]),
              sympy.lambdify([s], func(s), modules="numpy"))
    fn = sympy.lambdify([s], func(s), modules="mpmath")
    for lo, hi in ((-0.2, 0.2), (0.1, 0.9), (-3.0, 1.0), (0.5, 0.5)):
        a, b, e = _affine_fit(v, lo, hi)
        grid = np.linspace(lo, hi, 20001)
        import mpmath

        with mpmath.workdps(30):
            dev = max(abs(fn(mpmath.mpf(float(t))) - a * mpmath.mpf(float(t)) - b) for t in grid[::20])
        assert float(dev) <= e, (lo, hi)
        if hi > lo:
            assert float(dev) > 0.5 * e, f"e = {e} is not tight ({float(dev)}): a halved e would go unnoticed"
    tight = _affine_fit(v, -0.2, 0.2)[2]
    tangent = max(abs(float(fn(t)) - float(sympy.diff(func(s), s).subs(s, 0)) * t - float(fn(0))) for t in (-0.2, 0.2))
    if func is sympy.tanh:
        assert tight < 0.5 * tangent, "the fitted line must beat the tangent on a cubic-like saturation"


def test_relift_holds_every_lifted_point() -> None:
    prob = _cartpole()
    model = build_model(prob, lifted=True)
    lf: Lift | None = model.lift
    assert lf is not None
    rng = np.random.default_rng(5)
    k = 0.5 * (lf.k_lo + lf.k_hi)[0]
    for _trial in range(3):
        p = 7
        c = np.concatenate([rng.uniform(-0.1, 0.1, 4), [9.0, -9.0], [0.2]])  # σ, τ rows: garbage, replaced
        g = rng.normal(scale=0.05, size=(7, p))
        z = relift(lf, Zonotope(c, g), 4)
        for _ in range(20):
            beta = rng.uniform(-1, 1, p)
            beta[:2] = np.sign(beta[:2])  # corners too
            x = c[:4] + g[:4] @ beta
            u = c[6:] + g[6:] @ beta
            s = float(k @ x)
            assert _in_zonotope(z, np.concatenate([x, [s, np.tanh(s)], u]))
        # and a point off the manifold (τ far from tanh(σ)) is not in it
        x = c[:4]
        s = float(k @ x)
        assert not _in_zonotope(z, np.concatenate([x, [s, np.tanh(s) + 0.5], c[6:]]))


def _cartpole_rhs(prob: object):
    model = build_model(prob, lifted=False)  # type: ignore[arg-type]
    fn = model.rhs

    def f(x: np.ndarray, w: np.ndarray) -> np.ndarray:
        return np.asarray(fn(*x, w), dtype=float)  # type: ignore[operator]
    return f


def test_lifted_cartpole_simulated_trajectories_never_leave(samples: int = 3000, seed: int = 11) -> None:
    prob = _cartpole(factor=5.0, horizon=2)
    part, rec = algorithm.trace(prob)
    assert part.reason == "", part.reason
    f = _cartpole_rhs(prob)
    rng = np.random.default_rng(seed)
    lo, hi = prob.initial_box.lower, prob.initial_box.upper  # type: ignore[attr-defined]
    ulo, uhi = prob.input_box.lower[0], prob.input_box.upper[0]  # type: ignore[attr-defined]
    x = rng.uniform(lo[:, None], hi[:, None], size=(4, samples))
    w = rng.choice([ulo, uhi], size=(prob.horizon, samples))  # type: ignore[attr-defined]
    w[:, ::3] = rng.uniform(ulo, uhi, size=(prob.horizon, w[:, ::3].shape[1]))  # type: ignore[attr-defined]
    dirs = np.vstack([np.eye(4), -np.eye(4), rng.normal(size=(8, 4))])
    dt = prob.dt  # type: ignore[attr-defined]

    for t0, h, during, alo, ahi, end in rec:
        wk = w[min(int((t0 + 1e-12) // dt), prob.horizon - 1)]  # type: ignore[attr-defined]
        mid = _rk4(f, x, wk, 0.5 * h, 4)
        x = _rk4(f, mid, wk, 0.5 * h, 4)
        assert np.all(x >= alo[:, None] - TOL) and np.all(x <= ahi[:, None] + TOL), f"outside the a-priori box at t={t0}"
        for z, pts in ((during, mid), (during, x), (end, x)):
            for d in dirs:
                assert np.min(d @ pts) >= z.support_lower(d) - TOL, f"trajectory outside an enclosure at t={t0}"


def test_lifting_is_what_proves_the_cartpole() -> None:
    """One part over the whole 5 s horizon at +50 %: lifted it is proven, unlifted the enclosure blows up."""
    prob = _cartpole(factor=1.5)
    lifted, _ = algorithm.trace(prob)
    assert lifted.reason == "" and lifted.bound > 0
    plain, _ = algorithm.trace(prob, lift=0)
    assert plain.reason != "" and not plain.bound > 0
