"""The reach method (rc_verifier/core/reach, docs/reach.md): its enclosures must contain the exact flow.

(a) linear systems with inputs: every vertex of X_init × U^k, propagated exactly (expm of the augmented
system), lies in every step's enclosures, at the step's ends and inside it; (b) nonlinear systems, one with a
disturbance input: a million RK4-simulated trajectories each never leave them; (c) a halved Lagrange remainder is caught by (a)-style
containment on a system where the remainder bound is attained; (d) verdicts: proven problems verified,
unsafe ones never, and bad input gives one-line errors.
"""

from __future__ import annotations

import itertools
import math
from fractions import Fraction
from pathlib import Path

import mpmath
import numpy as np
import pytest
import sympy
from scipy.linalg import expm
from scipy.optimize import linprog

from rc_verifier.core.dynamics import BlackBoxDynamics
from rc_verifier.core.errors import Cancelled, InputError, ProblemError
from rc_verifier.core.interval import IntervalDomainError, IntervalFunction
from rc_verifier.core.problem_file import load_problem_file, problem_from_config
from rc_verifier.core.reach import algorithm, enclosure, verify_reach
from rc_verifier.core.reach.scalar import FastIntervalFunction
from rc_verifier.core.reach.zonotope import Zonotope, reduce_girard
from rc_verifier.core.result import Verdict

#: the ARCH-COMP NLN problem files, copied into the repository (bench/arch-nln/README.md)
ARCH = Path(__file__).resolve().parents[1] / "bench" / "arch-nln" / "verify"
TOL = 1e-9


def in_zonotope(z: Zonotope, p: np.ndarray, tol: float = TOL) -> bool:
    """Exact membership by LP: is there β ∈ [-1, 1]^k with G β = p − c (up to tol, relative to |G|)?"""
    if z.g.shape[1] == 0:
        return bool(np.all(np.abs(p - z.c) <= tol))
    k = z.g.shape[1]
    # minimise s subject to |Gβ − (p − c)| ≤ s, −1 ≤ β ≤ 1
    a_ub = np.block([[z.g, -np.ones((z.dim, 1))], [-z.g, -np.ones((z.dim, 1))]])
    b_ub = np.concatenate([p - z.c, z.c - p])
    res = linprog(np.r_[np.zeros(k), 1.0], A_ub=a_ub, b_ub=b_ub, bounds=[(-1, 1)] * k + [(0, None)], method="highs")
    return bool(res.status == 0 and res.fun <= tol)


def in_box(lo: np.ndarray, hi: np.ndarray, p: np.ndarray, tol: float = TOL) -> bool:
    return bool(np.all(p >= lo - tol) and np.all(p <= hi + tol))


# ------------------------------------------------------------------------------ (a) linear


def _linear_problem(rng: np.random.Generator, n: int, horizon: int) -> tuple[dict, np.ndarray, np.ndarray]:
    while True:
        a = np.round(rng.normal(size=(n, n)), 3)
        if np.max(np.linalg.eigvals(a).real) < -0.1:
            break
    b = np.round(rng.normal(size=(n, 1)), 3)
    names = [f"x{i}" for i in range(n)]
    dyn = {names[i]: " + ".join([f"({a[i, j]})*{names[j]}" for j in range(n)] + [f"({b[i, 0]})*w"]) for i in range(n)}
    x0 = rng.uniform(-1, 1, size=n)
    cfg = {
        "name": "lin", "states": {s: [-50, 50] for s in names},
        "initial": {s: [float(x0[i] - 0.1), float(x0[i] + 0.1)] for i, s in enumerate(names)},
        "inputs": {"w": {"range": [-1, 1], "default": [-0.5, 0.5]}},
        "dynamics": dyn, "dt": 0.5, "horizon": horizon,
        "spec": {"always": {"expr": "100 - x0"}},
    }
    return cfg, a, b


def _exact(a: np.ndarray, b: np.ndarray, x0: np.ndarray, us: list[float], dt: float, t: float) -> np.ndarray:
    """x(t) of ẋ = A x + B u_k (u_k on [k dt, (k+1) dt)) by expm of the augmented matrix."""
    n = a.shape[0]
    x = x0.astype(float)
    k = 0
    while t > 1e-15:
        s = min(dt, t)
        aug = np.zeros((n + 1, n + 1))
        aug[:n, :n], aug[:n, n] = a, b[:, 0]
        x = (expm(aug * s) @ np.r_[x, us[k]])[:n]
        t -= s
        k += 1
    return x


@pytest.mark.parametrize("seed", [0, 1, 2])
def test_linear_exact_reachable_set_inside_every_enclosure(seed: int) -> None:
    rng = np.random.default_rng(seed)
    n = 2 + seed % 2
    cfg, a, b = _linear_problem(rng, n, horizon=2)
    prob = problem_from_config(cfg)
    part, rec = algorithm.trace(prob, max_step=0.25, max_order=4)
    assert part.reason == "" and len(rec) >= 4
    lo, hi = prob.initial_box.lower, prob.initial_box.upper
    ulo, uhi = prob.input_box.lower[0], prob.input_box.upper[0]
    vertices = [np.array(v) for v in itertools.product(*zip(lo, hi))]
    seqs = list(itertools.product([ulo, uhi], repeat=prob.horizon))
    checked = 0
    for t0, h, during, alo, ahi, end in rec:
        for x0 in vertices[:: max(1, len(vertices) // 4)]:
            for us in seqs:
                pe = _exact(a, b, x0, list(us), prob.dt, t0 + h)
                assert in_zonotope(end, pe), f"exact state at t={t0 + h} outside the end enclosure"
                for s in (0.0, 0.37):
                    pd = _exact(a, b, x0, list(us), prob.dt, t0 + s * h)
                    assert in_box(alo, ahi, pd), f"exact state at t={t0 + s * h} outside the a-priori box"
                    assert in_zonotope(during, pd), f"exact state at t={t0 + s * h} outside the time-interval enclosure"
                checked += 1
    assert checked > 30


# ------------------------------------------------------------------------------ (b) nonlinear


def _rk4(f, x: np.ndarray, u: np.ndarray, t: float, substeps: int) -> np.ndarray:
    h = t / substeps
    for _ in range(substeps):
        k1 = f(x, u)
        k2 = f(x + 0.5 * h * k1, u)
        k3 = f(x + 0.5 * h * k2, u)
        k4 = f(x + h * k3, u)
        x = x + h / 6 * (k1 + 2 * k2 + 2 * k3 + k4)
    return x


def _vdp(x: np.ndarray, u: np.ndarray) -> np.ndarray:
    return np.stack([x[1], (1 - x[0] ** 2) * x[1] - x[0]])


def _pendulum(x: np.ndarray, u: np.ndarray) -> np.ndarray:
    return np.stack([x[1], -np.sin(x[0]) - np.tanh(3 * x[1]) + 0.5 * x[2], np.zeros_like(x[2])])


def _pushed_pendulum(x: np.ndarray, u: np.ndarray) -> np.ndarray:
    return np.stack([x[1], -np.sin(x[0]) - np.tanh(3 * x[1]) + u[0]])


NONLINEAR = {
    "vdp": ({"name": "vdp", "states": {"x": [-3, 3], "y": [-3.5, 3.5]}, "initial": {"x": [1.3, 1.4], "y": [2.35, 2.45]},
             "dynamics": {"x": "y", "y": "(1 - x**2)*y - x"}, "dt": 0.5, "horizon": 6,
             "spec": {"always": {"expr": "3 - y"}}}, _vdp),
    "pendulum": ({"name": "pend", "states": {"th": [-4, 4], "om": [-4, 4], "k": [0, 2]},
                  "initial": {"th": [0.8, 1.0], "om": [-0.1, 0.1], "k": [0.9, 1.1]},
                  "dynamics": {"th": "om", "om": "-sin(th) - tanh(3*om) + 0.5*k", "k": "0"}, "dt": 0.5, "horizon": 6,
                  "spec": {"always": {"expr": "3 - th"}}}, _pendulum),
    # a torque disturbance, constant on each of 6 segments: each segment's box enters as new generators
    "pushed pendulum": ({"name": "pend-u", "states": {"th": [-4, 4], "om": [-6, 6]},
                         "initial": {"th": [0.8, 1.0], "om": [-0.1, 0.1]}, "inputs": {"u": [-0.2, 0.2]},
                         "dynamics": {"th": "om", "om": "-sin(th) - tanh(3*om) + u"}, "dt": 0.5, "horizon": 6,
                         "spec": {"always": {"expr": "3 - th"}}}, _pushed_pendulum),
}
#: trajectories per model (the issue asks for millions), simulated in chunks of this many
SAMPLES, CHUNK = 1_000_000, 250_000
#: RK4 substeps per half step tried for the million, and those of the reference that measures their error
SUBSTEPS, FINE_SUBSTEPS = (1, 2, 4), 16
#: the most a point may lie outside an enclosure and still count as inside: ten times the simulation's error
MAX_SLACK = 1e-6


def _starts(prob: object, rng: np.random.Generator, count: int, corners: bool) -> tuple[np.ndarray, np.ndarray]:
    """Initial states (the corners of X_init first) and one input per segment: half bang-bang (the vertices of
    U, where the worst case usually is), half uniform in U."""
    lo, hi = prob.initial_box.lower, prob.initial_box.upper  # type: ignore[attr-defined]
    x = rng.uniform(lo[:, None], hi[:, None], size=(prob.n, count))  # type: ignore[attr-defined]
    if corners:
        x[:, : 2 ** prob.n] = np.array(list(itertools.product(*zip(lo, hi)))).T  # type: ignore[attr-defined]
    m, k = prob.m, prob.horizon  # type: ignore[attr-defined]
    ulo, uhi = prob.input_box.lower, prob.input_box.upper  # type: ignore[attr-defined]
    u = rng.uniform(ulo[None, :, None], uhi[None, :, None], size=(k, m, count))
    bang = rng.random(size=(k, m, count)) < 0.5
    u[:, :, : count // 2] = np.where(bang[:, :, : count // 2], ulo[None, :, None], uhi[None, :, None])
    return x, u


def _flow(f, rec: list, prob: object, x: np.ndarray, u: np.ndarray, substeps: int):
    """Each step's (record, mid-step points, step-end points), simulated from x under inputs u."""
    for t0, h, during, alo, ahi, end in rec:
        k = min(int(t0 / prob.dt + 1e-9), prob.horizon - 1)  # type: ignore[attr-defined]
        mid = _rk4(f, x, u[k], 0.5 * h, substeps)
        x = _rk4(f, mid, u[k], 0.5 * h, substeps)
        yield (t0, h, during, alo, ahi, end), mid, x


@pytest.mark.parametrize("name", sorted(NONLINEAR))
def test_nonlinear_simulated_trajectories_never_leave(name: str, samples: int = SAMPLES, seed: int = 7) -> None:
    """A million RK4 trajectories (``samples``; corners and, for inputs, bang-bang sequences included) stay in every a-priori
    box, time-interval enclosure and step-end enclosure, at mid-step and at the step's end. The slack allowed
    is ten times the simulation's own error, measured against finer steps on a subset (at least TOL, < 1e-6)."""
    cfg, f = NONLINEAR[name]
    prob = problem_from_config(cfg)
    part, rec = algorithm.trace(prob, max_step=0.0625)
    assert part.reason == "", part.reason
    rng = np.random.default_rng(seed)
    # the simulation's error: 2,000 trajectories at 1, 2, 4 substeps against FINE_SUBSTEPS; the fewest that err by
    # less than a tenth of the slack simulate the million
    x, u = _starts(prob, rng, 2000, corners=True)
    for substeps in SUBSTEPS:
        err = 0.0
        for (_, c_mid, c_end), (_, f_mid, f_end) in zip(_flow(f, rec, prob, x, u, substeps), _flow(f, rec, prob, x, u, FINE_SUBSTEPS)):
            err = max(err, float(np.max(np.abs(c_end - f_end))), float(np.max(np.abs(c_mid - f_mid))))
        slack = max(TOL, 10 * err)
        if slack < MAX_SLACK:
            break
    assert slack < MAX_SLACK, f"the simulation is too coarse to check the enclosures: error {err:g} at {substeps} substeps"
    dirs = np.vstack([np.eye(prob.n), -np.eye(prob.n), rng.normal(size=(8, prob.n))])
    done = 0
    while done < samples:
        chunk = min(CHUNK, samples - done)
        x, u = _starts(prob, rng, chunk, corners=done == 0)
        t = 0.0
        for (t0, h, during, alo, ahi, end), mid, pts in _flow(f, rec, prob, x, u, substeps):
            assert abs(t0 - t) < 1e-12
            t = t0 + h
            for p, label in ((mid, "mid-step"), (pts, "step end")):
                assert np.all(p >= alo[:, None] - slack) and np.all(p <= ahi[:, None] + slack), f"{label} outside the a-priori box at t={t0}"
            for z, p in ((during, mid), (during, pts), (end, pts)):
                low = dirs @ p
                for d, row in zip(dirs, low):
                    assert float(np.min(row)) >= z.support_lower(d) - slack, f"trajectory outside an enclosure at t={t0}"
        assert t == pytest.approx(prob.duration)
        done += chunk
    assert done == samples


# ------------------------------------------------------------------------------ (c) tampering is caught


def _square_problem() -> object:
    """ẋ = y², ẏ = 0 from x = 0: the Lagrange remainder bound h·r² is attained at y = y* + r."""
    return problem_from_config({
        "name": "sq", "states": {"x": [-10, 10], "y": [0, 3]}, "initial": {"x": 0.0, "y": [1.0, 1.2]},
        "dynamics": {"x": "y**2", "y": "0"}, "dt": 0.5, "horizon": 2, "spec": {"always": {"expr": "5 - x"}},
    })


def _worst_containment(prob: object) -> bool:
    _, rec = algorithm.trace(prob, max_step=0.25)  # type: ignore[arg-type]
    ok = True
    for t0, h, _during, _alo, _ahi, end in rec:
        for y in (1.0, 1.2):
            ok &= in_zonotope(end, np.array([(t0 + h) * y * y, y]), tol=1e-12)
    return ok


def test_halved_remainder_is_caught(monkeypatch: pytest.MonkeyPatch) -> None:
    prob = _square_problem()
    assert _worst_containment(prob)
    monkeypatch.setattr(enclosure, "REMAINDER_SCALE", 0.5)
    assert not _worst_containment(prob), "a halved remainder went unnoticed"


def _cube_problem() -> object:
    """ẋ = y³, ẏ = 0 from x = 0: at y = y* + r the third-order form's bound 3y*r² + r³ of the remainder is attained
    (the quadratic term exactly, the cubic term (1/6)·6·r³ with ∂³f = 6 constant), and it is tighter there than
    the second-order form's (Hessian 6y over [1, 1.2]), so a halved cubic term is not hidden by the intersection."""
    return problem_from_config({
        "name": "cube", "states": {"x": [-10, 10], "y": [0, 3]}, "initial": {"x": 0.0, "y": [1.0, 1.2]},
        "dynamics": {"x": "y**3", "y": "0"}, "dt": 0.5, "horizon": 2, "spec": {"always": {"expr": "5 - x"}},
    })


def _cube_containment(prob: object, third: int) -> bool:
    _, rec = algorithm.trace(prob, max_step=0.25, third=third)  # type: ignore[arg-type]
    ok = True
    for t0, h, _during, _alo, _ahi, end in rec:
        for y in (1.0, 1.2):
            ok &= in_zonotope(end, np.array([(t0 + h) * y ** 3, y]), tol=1e-12)
    return ok


def test_halved_third_order_term_is_caught(monkeypatch: pytest.MonkeyPatch) -> None:
    prob = _cube_problem()
    assert _cube_containment(prob, third=1) and _cube_containment(prob, third=0)
    monkeypatch.setattr(enclosure, "THIRD_SCALE", 0.5)
    assert _cube_containment(prob, third=0), "the hook must touch only the third-order form"
    assert not _cube_containment(prob, third=1), "a halved third-order term went unnoticed"


def test_third_order_is_tighter_on_a_saturated_model() -> None:
    """On the pendulum (tanh damping) the third-order form must pay: a smaller largest remainder."""
    prob = problem_from_config(NONLINEAR["pendulum"][0])
    with_third, _ = algorithm.trace(prob, max_step=0.0625, third=1)
    without, _ = algorithm.trace(prob, max_step=0.0625, third=0)
    assert with_third.reason == without.reason == ""
    assert with_third.max_remainder < 0.9 * without.max_remainder


# ------------------------------------------------------------------------------ zonotope pieces


def test_girard_reduction_contains_the_original() -> None:
    rng = np.random.default_rng(3)
    z = Zonotope(rng.normal(size=3), rng.normal(size=(3, 40)))
    r = reduce_girard(z, 4)
    assert r.g.shape[1] <= 12
    for _ in range(200):
        p = z.c + z.g @ rng.uniform(-1, 1, size=40)
        assert in_zonotope(r, p)


# ------------------------------------------------------------------------------ (d) verdicts


def test_laub_loomis_w001_verified() -> None:
    prob = load_problem_file(ARCH / "lalo_W001.yaml")
    res = verify_reach(prob, 0.05, max_step=0.125, refine=0)
    assert res.verdict is Verdict.VERIFIED, res.message
    assert res.mode == "reach" and 0 < res.robustness < 4.5 - 4.0
    cov = res.coverage or {}
    assert cov["g_lower_bound"] == res.robustness and cov["parts_proven"] == 1
    assert cov["tightest"]["predicate"].startswith("always")


def test_small_vdp_verified_and_unsafe_never() -> None:
    cfg = dict(NONLINEAR["vdp"][0])
    res = verify_reach(problem_from_config(cfg), 0.05, max_step=0.0625)
    assert res.verdict is Verdict.VERIFIED, res.message
    assert 0.5 < res.robustness <= 3 - 2.45  # y falls from its initial maximum 2.45
    unsafe0 = dict(cfg, spec={"always": {"expr": "2.44 - y"}})  # violated at t = 0 (y ≤ 2.45)
    res = verify_reach(problem_from_config(unsafe0), 0.05, max_parts=4, max_step=0.125)
    assert res.verdict is Verdict.INCONCLUSIVE and not res.robustness > 0


def test_leaving_the_state_box_is_not_verified() -> None:
    cfg = dict(NONLINEAR["vdp"][0], states={"x": [-3, 1.6], "y": [-3.5, 3.5]})  # x grows past 1.6
    res = verify_reach(problem_from_config(cfg), 0.05, max_parts=2, max_step=0.125)
    assert res.verdict is Verdict.INCONCLUSIVE and "state box" in res.message


def test_a_constant_parameter_on_the_state_box_edge_is_not_a_failure() -> None:
    """ḃ = 0 with b's initial interval equal to X's: the enclosure's rounding margins widen b's interval by ~1e-9
    a step, past X's 1e-8 slack within a few hundred steps (cvdp23 failed so at t = 1.03), but b keeps its initial
    value, so it is not checked against X; a state that does move is still checked."""
    cfg = {"name": "par", "states": {"x": [-3, 3], "y": [-3, 3], "b": [1, 3]},
           "initial": {"x": [0.9, 1.1], "y": [-0.1, 0.1], "b": [1, 3]},
           "dynamics": {"x": "-b*x + y", "y": "-x - y", "b": "0"}, "dt": 0.5, "horizon": 16,
           "spec": {"always": {"expr": "2 - x"}}}
    prob = problem_from_config(cfg)
    part, rec = algorithm.trace(prob, max_step=0.01, max_order=1)  # order 1: every step reduces (and wraps)
    assert part.reason == "" and part.bound > 0
    assert max(r[4][2] for r in rec) > 3 + 2e-8 and min(r[3][2] for r in rec) < 1 - 2e-8, \
        "b's enclosure no longer grows past X's slack: the test no longer shows the exemption"
    moving = dict(cfg, states={"x": [-3, 1.2], "y": [-3, 3], "b": [1, 3]}, dynamics={"x": "b*x/10", "y": "0", "b": "0"})
    res = verify_reach(problem_from_config(moving), 0.05, max_parts=2, max_step=0.125)
    assert res.verdict is Verdict.INCONCLUSIVE and "state box" in res.message and "['x']" in res.message


def test_bad_input_and_hooks() -> None:
    prob = problem_from_config(dict(NONLINEAR["vdp"][0]))
    with pytest.raises(InputError):
        verify_reach(prob, -1.0)
    with pytest.raises(InputError):
        verify_reach(prob, 0.05, nonsense=3)
    with pytest.raises(InputError):
        verify_reach(prob, 0.05, max_order=float("nan"))
    with pytest.raises(InputError):
        verify_reach(prob, 0.05, max_step=0)
    with pytest.raises(Cancelled):
        verify_reach(prob, 0.05, cancel=lambda: True)
    res = verify_reach(prob, 0.05, budget=5)
    assert res.verdict is Verdict.INCONCLUSIVE and "budget" in res.message
    seen: list[tuple[float, int]] = []
    # max_step 0.001: enough steps that even the compiled step (0.07 ms) cannot finish in 0.05 s
    res = verify_reach(prob, 0.05, time_limit=0.05, max_step=0.001, progress=lambda f, c: seen.append((f, c)))
    assert res.verdict is Verdict.INCONCLUSIVE and res.wall_time < 1.5
    black = problem_from_config(dict(NONLINEAR["vdp"][0]))
    black.dynamics = BlackBoxDynamics(fn=lambda x, u, p: x, lipschitz_x=1.0, lipschitz_u=0.0, max_rate=[1.0, 1.0])
    with pytest.raises(ProblemError):
        verify_reach(black, 0.05)
    assert math.isfinite(verify_reach(prob, 0.05, max_step=0.0625).robustness)
    # Taylor's remainder needs f ∈ C²: a kink in the dynamics is refused, not linearised across
    kink = dict(NONLINEAR["vdp"][0], dynamics={"x": "y", "y": "(1 - Abs(x))*y - x"})
    with pytest.raises(ProblemError, match="smooth"):
        verify_reach(problem_from_config(kink), 0.05)


# ------------------------------------------------------------------------------ (e) generated float code


_X, _Y, _W = sympy.symbols("x y w", real=True)
#: IEEE ops only (add, mul, integer powers, sqrt): the float code must give interval.py's bits exactly
_IEEE = [_X * _Y + 3 * _X**2 - _Y / 7, (_X - _Y) ** 3 * _W, 1 / (_X**2 + 1), sympy.sqrt(_X**2 + _Y**2 + 1) * _W,
         _X**-3, sympy.Rational(1, 3) * _X * _Y * _W - _W**4]
#: libm functions: the same ops, the libm result may differ in its last bits (interval.py's margin covers that)
_LIBM = [sympy.tanh(3 * _X - _Y) * _W, sympy.sin(_X) * sympy.cos(_Y) + sympy.exp(-_X * _W), sympy.atan(_X * _Y),
         sympy.log(_X**2 + 2) - sympy.cosh(_Y) + sympy.sinh(_W), sympy.tan(_X / 4), sympy.asin(_X / 5) + sympy.acos(_Y / 5),
         sympy.Max(_X, _Y) - sympy.Min(_X, _W) + sympy.Abs(_Y)]


def _boxes(rng: np.random.Generator, count: int, scale: float = 2.0) -> tuple[np.ndarray, np.ndarray]:
    c = rng.uniform(-scale, scale, size=(3, count))
    r = np.abs(rng.normal(size=(3, count))) * 10.0 ** rng.uniform(-8, 0, size=(1, count))
    r[:, ::7] = 0.0  # point boxes too
    c[0, ::5] = 0.0  # and exact zeros (the exact-zero rules of products and sums)
    return c - r, c + r


def test_generated_code_equals_interval_py() -> None:
    rng = np.random.default_rng(11)
    slow = IntervalFunction(_IEEE + _LIBM, [_X, _Y, _W])
    fast = FastIntervalFunction(slow)
    assert fast.generated
    k = len(_IEEE)
    for _ in range(300):
        lo, hi = _boxes(rng, rng.integers(1, 4))
        a_lo, a_hi = slow(lo, hi)
        b_lo, b_hi = fast(lo, hi)
        assert np.array_equal(a_lo[:k], b_lo[:k]) and np.array_equal(a_hi[:k], b_hi[:k])
        # libm: within a few ulps of the numpy evaluator (its margin is ~45 ulps of each libm result)
        assert np.allclose(a_lo[k:], b_lo[k:], rtol=1e-12, atol=1e-300)
        assert np.allclose(a_hi[k:], b_hi[k:], rtol=1e-12, atol=1e-300)


def test_generated_code_is_outward_rounded_and_contains_points() -> None:
    rng = np.random.default_rng(12)
    fast = FastIntervalFunction(IntervalFunction(_IEEE + _LIBM, [_X, _Y, _W]))
    exact = [sympy.lambdify([_X, _Y, _W], e, modules="mpmath") for e in _IEEE + _LIBM]
    mpmath.mp.prec = 200
    for _ in range(60):
        lo, hi = _boxes(rng, 1, scale=1.5)
        elo, ehi = fast(lo, hi)
        for _ in range(5):
            p = [mpmath.mpf(float(v)) for v in rng.uniform(lo[:, 0], hi[:, 0])]
            for j, f in enumerate(exact):
                try:
                    v = f(*p)
                except ZeroDivisionError:  # x**-3 at x = 0: no value to enclose
                    continue
                assert mpmath.mpf(elo[j, 0]) <= v <= mpmath.mpf(ehi[j, 0]), (j, p, elo[j, 0], v, ehi[j, 0])
    # an inexact product is widened on both sides (a missing nextafter would make lo == hi here)
    one = FastIntervalFunction(IntervalFunction([_X * _Y], [_X, _Y]))
    col = np.array([[0.1], [0.3]])
    elo, ehi = one(col, col)
    assert elo[0, 0] < ehi[0, 0] and Fraction(elo[0, 0]) < Fraction(0.1) * Fraction(0.3) < Fraction(ehi[0, 0])


def test_generated_code_falls_back_for_errors_and_wide_batches() -> None:
    slow = IntervalFunction([sympy.sqrt(_X) + sympy.log(_Y)], [_X, _Y])
    fast = FastIntervalFunction(slow)
    with pytest.raises(IntervalDomainError, match="negative"):  # interval.py phrases the domain error
        fast(np.array([[-1.0], [1.0]]), np.array([[1.0], [2.0]]))
    with pytest.raises(ValueError, match="finite"):
        fast(np.array([[0.0], [np.inf]]), np.array([[1.0], [np.inf]]))
    lo = np.vstack([np.linspace(0, 1, 50), np.linspace(1, 2, 50)])
    a, b = slow(lo, lo + 0.01), fast(lo, lo + 0.01)  # 50 columns: the numpy path
    assert np.array_equal(a[0], b[0]) and np.array_equal(a[1], b[1])
    # a node kind without float code: the whole function stays on interval.py
    assert not FastIntervalFunction(IntervalFunction([sympy.floor(_X)], [_X, _Y])).generated


def test_zonotope_split_covers_and_parts_cover_x_init() -> None:
    rng = np.random.default_rng(5)
    z = Zonotope(rng.normal(size=3), rng.normal(size=(3, 6)))
    a, b = algorithm.split_zonotope(z, 2)
    for _ in range(200):
        p = z.c + z.g @ rng.uniform(-1, 1, size=6)
        assert in_zonotope(a, p) or in_zonotope(b, p)
    # the halves are no larger than needed: a point of Z far on the other side of β_2 = 0 is not in the first half
    far = z.c + z.g[:, 2]
    assert in_zonotope(b, far)
    # a van der Pol whose wider initial set needs one split: both halves proven, with g's exact bound as a ceiling
    # (second order only: the third-order form proves this set without a split)
    cfg = dict(NONLINEAR["vdp"][0], initial={"x": [1.25, 1.55], "y": [2.35, 2.45]})
    res = verify_reach(problem_from_config(cfg), 0.05, max_step=0.0625, max_parts=8, third=0)
    cov = res.coverage or {}
    assert res.verdict is Verdict.VERIFIED and cov["splits"] >= 1, res.message
    assert cov["parts_proven"] == cov["parts_total"] and abs(cov["proven_fraction"] - 1.0) < 1e-12
    assert 0 < res.robustness <= 3 - 2.45  # y = 2.45 at t = 0


def test_validated_exponential_bounds_hold_at_every_order() -> None:
    from rc_verifier.core.reach import linear

    rng = np.random.default_rng(9)
    for scale in (1e-3, 0.05, 0.5, 1.9):
        a = rng.normal(size=(4, 4))
        h = scale / float(np.abs(a).sum(axis=1).max())
        flow = linear.linear_flow(a, h)
        assert flow is not None
        exact = expm(a * h)
        assert np.all(np.abs(flow.e - exact) <= flow.e_err)
        # ∫₀ʰ e^{As} ds from the augmented matrix exponential
        aug = np.zeros((8, 8))
        aug[:4, :4], aug[:4, 4:] = a, np.eye(4)
        integral = expm(aug * h)[:4, 4:]
        assert np.all(np.abs(flow.p - integral) <= flow.p_err)
        # a low order is still valid (its tail is in the error bound), only wider
        if scale >= 0.5:
            rough = linear.linear_flow(a, h, order=1)
            assert rough is not None and np.all(np.abs(rough.e - exact) <= rough.e_err)
            assert linear.series_order(scale) > 4


def _uncovered(starts: list[Zonotope], pts: np.ndarray) -> int:
    """How many columns of pts lie in none of the zonotopes (LP membership)."""
    return sum(not any(in_zonotope(z, p) for z in starts) for p in pts.T)


def _proven_starts(monkeypatch: pytest.MonkeyPatch, cfg: dict) -> tuple[list[Zonotope], dict]:
    """Run reach and record the start set of every part it proved (all start at t = 0: SPLIT_SIZE = 0)."""
    starts: list[Zonotope] = []
    orig = algorithm.run_part

    def spy(run: algorithm._Run, start: algorithm.Start) -> algorithm.PartResult:
        res = orig(run, start)
        if res.bound > 0:
            assert start.k0 == 0
            starts.append(start.z)
        return res

    monkeypatch.setattr(algorithm, "run_part", spy)
    res = verify_reach(problem_from_config(cfg), 0.05, max_step=0.0625, max_parts=32, third=0)
    assert res.verdict is Verdict.VERIFIED, res.message
    return starts, res.coverage or {}


def test_presplit_parts_cover_x_init(monkeypatch: pytest.MonkeyPatch) -> None:
    # a wide van der Pol set that needs three levels of splits: siblings of failed parts are split unrun
    cfg = dict(NONLINEAR["vdp"][0], initial={"x": [1.0, 1.7], "y": [2.35, 2.45]})
    prob = problem_from_config(cfg)
    lo, hi = prob.initial_box.lower, prob.initial_box.upper
    rng = np.random.default_rng(11)
    pts = np.hstack([np.array(list(itertools.product(*zip(lo, hi)))).T, rng.uniform(lo[:, None], hi[:, None], size=(2, 300))])
    monkeypatch.setattr(algorithm, "PRESPLIT", True)
    starts, cov = _proven_starts(monkeypatch, cfg)
    assert cov["presplits"] >= 1 and cov["parts_proven"] == cov["parts_total"] == len(starts)
    assert abs(cov["proven_fraction"] - 1.0) < 1e-12
    assert _uncovered(starts, pts) == 0
    # the check can fail: a pre-split that keeps one half twice leaves part of X_init unproven
    def one_half_twice(start: algorithm.Start, sibling: algorithm.PartResult) -> tuple[algorithm.Start, algorithm.Start]:
        a, _b = algorithm.split_zonotope(start.z, 0)
        return tuple(algorithm.Start(a, start.k0, start.running.copy(), start.where_t.copy(), 0.5 * start.weight)
                     for _ in range(2))  # type: ignore[return-value]

    monkeypatch.setattr(algorithm, "_presplit", one_half_twice)
    broken, _ = _proven_starts(monkeypatch, cfg)
    assert _uncovered(broken, pts) > 0
    # without pre-splitting: the same proof, more parts run
    monkeypatch.setattr(algorithm, "PRESPLIT", False)
    plain, cov0 = _proven_starts(monkeypatch, cfg)
    assert cov0["presplits"] == 0 and _uncovered(plain, pts) == 0


def test_parts_done_with_do_not_keep_their_per_segment_zonotopes(monkeypatch: pytest.MonkeyPatch) -> None:
    """A run of many parts must not grow by a zonotope per segment per part (cvdp23: ~0.76 MB a part, 1.3 GB
    after 6 min): once a part is proven or split, its checkpoints are dropped (and a proven one's linear flows)."""
    seen: list[algorithm.PartResult] = []
    orig = algorithm.run_part

    def spy(run: algorithm._Run, start: algorithm.Start) -> algorithm.PartResult:
        res = orig(run, start)
        assert res.checkpoints  # run_part records them: what the split needs
        seen.append(res)
        return res

    monkeypatch.setattr(algorithm, "run_part", spy)
    cfg = dict(NONLINEAR["vdp"][0], initial={"x": [1.0, 1.7], "y": [2.35, 2.45]})
    res = verify_reach(problem_from_config(cfg), 0.05, max_step=0.0625, max_parts=32, third=0)
    assert res.verdict is Verdict.VERIFIED and (res.coverage or {})["splits"] >= 1, res.message
    assert len(seen) >= 3
    assert all(not part.checkpoints for part in seen)
    assert all(not part.seg_linear for part in seen if part.bound > 0)


def test_the_model_cache_is_bounded_as_gains_change() -> None:
    """A node following a controller builds one model per gain set (~1.8 MB each for the cart-pole): the cache
    keeps the most recent CACHE_SIZE, a gain set seen again is a hit, and the compiled step's arguments live on
    the model (not in a second, unbounded table)."""
    from rc_verifier.core.reach import model as model_mod

    prob = problem_from_config({
        "name": "gains", "states": {"x": [-4, 4], "v": [-4, 4]}, "initial": {"x": [0.9, 1.0], "v": [0, 0.1]},
        "params": {"kp": 2.0, "kd": 1.0}, "dynamics": {"x": "v", "v": "-kp*tanh(x) - kd*v"}, "dt": 0.5,
        "horizon": 2, "spec": {"always": {"expr": "3 - x"}}})
    name, base = "kp", 2.0
    first = model_mod.build_model(prob.with_params({name: base}))
    assert model_mod.build_model(prob.with_params({name: base})) is first
    for i in range(1, 3 * model_mod.CACHE_SIZE):
        model_mod.build_model(prob.with_params({name: base * (1 + 0.01 * i)}))
        assert len(model_mod._CACHE) <= model_mod.CACHE_SIZE
    assert model_mod.build_model(prob.with_params({name: base})) is not first  # evicted, then rebuilt
    last = model_mod.build_model(prob.with_params({name: base * (1 + 0.01 * (3 * model_mod.CACHE_SIZE - 1))}))
    assert model_mod.build_model(prob.with_params({name: base * (1 + 0.01 * (3 * model_mod.CACHE_SIZE - 1))})) is last
    assert isinstance(last.step_args, dict)


def test_a_run_stopped_part_way_says_how_long_the_rest_would_take() -> None:
    """cvdp23 at auto's default 120 s stops with part of X_init proven; the message then forecasts the rest at the
    pace so far, so a user can choose a time limit (none when too little was proven to tell, or nothing is left)."""
    line = algorithm._pace(0.6, 100.0)
    assert "60 % in 100 s" in line and "about 67 s more" in line, line
    assert algorithm._pace(0.01, 100.0) == "" and algorithm._pace(1.0, 100.0) == "" and algorithm._pace(0.5, 0.0) == ""
    # a run stopped by its step budget gets no forecast: its message must be the same on every machine (a region
    # paving compares the serial and the Dask runs' messages), and more time would not help it
    cfg = dict(NONLINEAR["vdp"][0], initial={"x": [1.0, 1.7], "y": [2.35, 2.45]})
    res = verify_reach(problem_from_config(cfg), 0.05, max_step=0.0625, max_parts=32, third=0, budget=400)
    assert "stopped at the budget" in res.message and "pace" not in res.message, res.message
    assert (res.coverage or {})["parts_proven"] >= 1


def test_an_undecided_result_says_where_in_x_init_the_unproven_parts_lie() -> None:
    """ẋ = −x from x0 ∈ [0, 2] with always x ≤ 1.5: every x0 ≤ 1.5 is provable, x0 > 1.5 is not; the parts
    left unproven when reach runs out of parts lie in x0 ∈ [1.5 − a part's width, 2], and the result says so."""
    problem = problem_from_config({
        "name": "half", "states": {"x": [-3, 3], "y": [-1, 1]}, "initial": {"x": [0.0, 2.0], "y": [0.0, 0.1]},
        "dynamics": {"x": "-x", "y": "-y"}, "dt": 0.25, "horizon": 4, "spec": {"always": {"expr": "1.5 - x"}},
    })
    res = verify_reach(problem, 0.01, max_parts=16, time_limit=20)
    assert res.verdict is Verdict.INCONCLUSIVE, res.message
    cov = res.coverage
    assert cov["open_parts"] >= 1 and 0.5 < cov["proven_fraction"] < 0.75 + 1e-12, cov
    lo, hi = cov["open_box"]["x"]
    assert 1.0 <= lo <= 1.5 and hi == 2.0 and cov["open_box"]["y"] == [0.0, 0.1], cov["open_box"]  # within X_init
    assert "unproven: x ∈ [" in res.message and "open part(s)" in res.message, res.message
    assert "y ∈" not in res.message.split("unproven:")[1], res.message  # y was not split: not named
