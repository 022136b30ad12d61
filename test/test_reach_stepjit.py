"""The compiled reach step (core/reach/stepjit.py) against the numpy step (enclosure._step, the reference).

Both must give the same enclosures up to rounding (summation order; docs in stepjit.py) on the ARCH-COMP and
robot models and on random zonotopes, fail where the numpy step fails with the same message, and hand an
evaluator's fallback to the numpy step. test_reach.py's soundness checks (simulated trajectories inside,
a halved remainder or third-order term caught) are run again here with the compiled step doing every step.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest
import test_reach

from rc_verifier.core import compiled
from rc_verifier.core.problem_file import load_problem_file, problem_from_config
from rc_verifier.core.reach import enclosure, stepjit
from rc_verifier.core.reach.model import Model, build_model
from rc_verifier.core.reach.zonotope import Zonotope, reduce_girard

ROOT = Path(__file__).resolve().parents[1]
ARCH = ROOT / "bench" / "arch-nln" / "verify"
MODELS = ROOT / "bench" / "models"
#: the problems and the step size each is compared at (about its bench max_step)
CASES = [(ARCH / "lalo_W005.yaml", 0.0625), (ARCH / "vdp1.yaml", 0.02), (ARCH / "cvdp23.yaml", 0.05),
         (ARCH / "quad_D01.yaml", 0.05), (MODELS / "cartpole.yaml", 0.0625), (MODELS / "quadrotor_planar.yaml", 0.0625),
         (MODELS / "quadrotor12.yaml", 0.0625)]
RTOL = 1e-12

pytestmark = pytest.mark.skipif(not compiled.available(), reason="numba is not installed")


@pytest.fixture
def forced(monkeypatch: pytest.MonkeyPatch) -> dict[str, int]:
    """The compiled step for every step; counts the numpy steps (fallbacks) taken meanwhile."""
    fn = stepjit.load()
    assert fn is not None, stepjit.ERRORS
    monkeypatch.setattr(stepjit.SWITCH, "fn", fn)
    calls = {"numpy": 0}
    real = enclosure._step

    def counted(*args: object, **kwargs: object) -> enclosure.Step:
        calls["numpy"] += 1
        return real(*args, **kwargs)  # type: ignore[arg-type]

    monkeypatch.setattr(enclosure, "_step", counted)
    return calls


def _close(a: np.ndarray, b: np.ndarray, what: str) -> None:
    """Equal up to RTOL of the array's own scale (entries near 0 are compared against that scale)."""
    a, b = np.asarray(a, dtype=float), np.asarray(b, dtype=float)
    assert a.shape == b.shape, f"{what}: shapes {a.shape} and {b.shape}"
    scale = max(float(np.max(np.abs(a), initial=0.0)), 1e-300)
    assert np.all(np.abs(a - b) <= RTOL * scale), f"{what}: differ by {np.max(np.abs(a - b)) / scale:.2e} relative"


def _same_step(model: Model, z: Zonotope, h: float, hint: tuple | None, passes: int, third: bool) -> enclosure.Step | None:
    """Run both steps from z; assert they agree (or fail alike); the numpy step, or None if both failed."""
    fn = stepjit.load()
    assert fn is not None
    try:
        ref: enclosure.Step | str = enclosure._step(model, z, h, hint, passes, third)
    except enclosure.StepFailure as exc:
        ref = str(exc)
    try:
        got: enclosure.Step | str | None = enclosure._compiled_step(fn, model, z, h, hint, passes, third)
    except enclosure.StepFailure as exc:
        got = str(exc)
    assert got is not None, "the compiled step handed a step to numpy without an evaluator fallback"
    if isinstance(ref, str) or isinstance(got, str):
        assert ref == got, f"numpy: {ref!r}, compiled: {got!r}"
        return None
    for name in ("c", "g"):
        _close(getattr(ref.end, name), getattr(got.end, name), f"end.{name}")
        _close(getattr(ref.during, name), getattr(got.during, name), f"during.{name}")
    for name in ("apriori_lo", "apriori_hi", "linear"):
        _close(getattr(ref, name), getattr(got, name), name)
    _close(np.array(ref.remainder), np.array(got.remainder), "remainder")
    # the growth is a difference of close numbers (a hint only): compare it at the scale of the box
    scale = np.max(np.abs(ref.apriori_hi)) + np.max(np.abs(ref.apriori_lo))
    for r, g in zip(ref.growth, got.growth):
        assert np.all(np.abs(r - g) <= RTOL * scale)
    return ref


def _start(prob: object) -> Zonotope:
    box, ubox = prob.initial_box, prob.input_box  # type: ignore[attr-defined]
    c = np.concatenate([0.5 * (box.lower + box.upper), 0.5 * (ubox.lower + ubox.upper)])
    r = np.concatenate([0.5 * (box.upper - box.lower), 0.5 * (ubox.upper - ubox.lower)])
    return Zonotope(c, np.diag(r)).drop_zero()


@pytest.mark.parametrize("path,h", CASES, ids=[p.stem for p, _ in CASES])
def test_compiled_step_equals_numpy_step_on_the_benchmark_models(path: Path, h: float) -> None:
    prob = load_problem_file(path)
    model = build_model(prob)
    for third in (False, enclosure.uses_third_order(model)):
        z, hint, steps, size = _start(prob), None, 0, h
        for _ in range(16):
            st = _same_step(model, z, size, hint, 1, third)
            if st is None:  # both failed alike: halve the step, as the segment loop does
                size, hint = 0.5 * size, None
                continue
            steps += 1
            z, hint = reduce_girard(st.end, 8), st.growth
        assert steps >= 8, f"only {steps} steps compared (third={third})"


def test_compiled_step_equals_numpy_step_on_random_zonotopes() -> None:
    rng = np.random.default_rng(3)
    prob = problem_from_config(test_reach.NONLINEAR["pendulum"][0])
    model = build_model(prob)
    vdp = build_model(problem_from_config(test_reach.NONLINEAR["vdp"][0]))
    compared = 0
    for k in range(40):
        mod = model if k % 2 else vdp
        n = mod.dim
        c = rng.uniform(-0.5, 0.5, n) + (np.array([0.9, 0.0, 1.0]) if mod is model else np.array([1.3, 2.4]))
        g = rng.normal(scale=10.0 ** rng.uniform(-4, -1.5), size=(n, int(rng.integers(1, 4 * n + 6))))
        hint = (np.abs(rng.normal(scale=1e-3, size=n)), np.abs(rng.normal(scale=1e-3, size=n))) if k % 3 else None
        passes = int(rng.integers(0, 3))
        third = bool(k % 4 == 1) and enclosure.uses_third_order(mod)
        compared += _same_step(mod, Zonotope(c, g), float(rng.uniform(0.005, 0.1)), hint, passes, third) is not None
    assert compared >= 30


def test_failures_have_the_numpy_message() -> None:
    """‖Ah‖ too large and a failed Picard test: the same StepFailure from both steps."""
    prob = problem_from_config(test_reach.NONLINEAR["vdp"][0])
    model = build_model(prob)
    z = _start(prob)
    assert _same_step(model, z, 5.0, None, 1, False) is None  # both fail, with the same message (asserted inside)
    wide = Zonotope(z.c, 40.0 * z.g)
    assert _same_step(model, wide, 0.5, None, 1, False) is None


def test_an_evaluator_fallback_goes_to_the_numpy_step() -> None:
    """log of a box reaching below 0: the interpreter falls back, so the compiled step hands the step over."""
    prob = problem_from_config({
        "name": "root", "states": {"x": [-1.1, 3], "y": [0, 3]}, "initial": {"x": [-0.5, 0.5], "y": [1.0, 1.2]},
        "dynamics": {"x": "log(x + 1.2)", "y": "0"}, "dt": 0.5, "horizon": 1, "spec": {"always": {"expr": "5 - x"}},
    })
    model = build_model(prob)
    fn = stepjit.load()
    assert fn is not None
    z = Zonotope(np.array([0.0, 1.1]), np.diag([1.3, 0.1]))  # x + 1.2 ∈ [-0.1, 2.5]
    assert enclosure._compiled_step(fn, model, z, 0.01, None, 1, False) is None
    ok = Zonotope(np.array([0.0, 1.1]), np.diag([0.5, 0.1]))
    assert enclosure._compiled_step(fn, model, ok, 0.01, None, 1, False) is not None


def test_trajectories_stay_inside_with_the_compiled_step(forced: dict[str, int]) -> None:
    for name in sorted(test_reach.NONLINEAR):
        test_reach.test_nonlinear_simulated_trajectories_never_leave(name, samples=3000)
    assert forced["numpy"] == 0, "the compiled step did not do every step"


def test_halved_remainder_is_caught_with_the_compiled_step(forced: dict[str, int], monkeypatch: pytest.MonkeyPatch) -> None:
    test_reach.test_halved_remainder_is_caught(monkeypatch)
    monkeypatch.setattr(enclosure, "REMAINDER_SCALE", 1.0)
    test_reach.test_halved_third_order_term_is_caught(monkeypatch)
    assert forced["numpy"] == 0, "the compiled step did not do every step"


def test_the_switch_follows_the_kernel_choice(monkeypatch: pytest.MonkeyPatch) -> None:
    sw = stepjit.Switch()
    monkeypatch.setenv(compiled.KERNEL_ENV, "numpy")
    sw.spent = 100.0
    assert sw.consider() is None and sw.off
    sw = stepjit.Switch()
    monkeypatch.setenv(compiled.KERNEL_ENV, "auto")
    assert stepjit.load() is not None and stepjit.is_cached()
    assert sw.consider() is None, "auto must not load the step before the numpy steps have cost what loading costs"
    sw.spent = stepjit.WARM_LOAD_S + stepjit.NUMBA_IMPORT_S
    assert sw.consider() is stepjit.load()


def test_compiled_girard_reduction_equals_the_stable_numpy_one(forced: dict[str, int]) -> None:
    rng = np.random.default_rng(5)
    for _ in range(30):
        n = int(rng.integers(2, 9))
        g = rng.normal(size=(n, int(rng.integers(1, 12 * n))))
        g[:, : g.shape[1] // 3] *= (rng.random((n, g.shape[1] // 3)) < 0.3)  # axis-aligned and zero ones: ties
        z = Zonotope(np.zeros(n), g)
        order = float(rng.choice([1.0, 2.0, 4.0, 8.0]))
        got = stepjit.reduce_girard(z.c, z.g, order)
        assert got is not None
        ref = reduce_girard(z, order)
        _close(ref.g, got, "reduced generators")


def test_switch_does_not_start_loading_past_the_run_deadline(monkeypatch: pytest.MonkeyPatch) -> None:
    """Loading the compiled step cannot be interrupted: with the run's deadline closer than its cost, the switch
    stays on numpy (asked again later); with no deadline it loads."""
    import time as _time

    from rc_verifier.core.reach import stepjit as sj

    loads: list[int] = []
    monkeypatch.setattr(sj, "is_cached", lambda: True)
    monkeypatch.setattr(sj, "load", lambda: loads.append(1) or (lambda *a: None))
    monkeypatch.setenv("RC_VERIFIER_KERNEL", "auto")
    switch = sj.Switch()
    switch.spent = 10.0
    switch.deadline = _time.monotonic() + 0.01
    assert switch.consider() is None and not loads
    switch.deadline = None
    assert switch.consider() is not None and loads == [1]


def test_compiled_affine_bound_equals_lower_bound(monkeypatch: pytest.MonkeyPatch) -> None:
    """stepjit.leaf_lower (the compiled bound of an exact affine predicate, used on every step) against
    specbound.lower_bound on random zonotopes with input rows beyond nx, a-priori boxes that cut them or not, and
    float and interval coefficients: equal to rounding, and below h at sampled points of the set."""
    import sympy

    from rc_verifier.core.reach import specbound
    from rc_verifier.core.spec import Atom, Predicate, Spec

    fn = stepjit.load()
    assert fn is not None, stepjit.ERRORS
    monkeypatch.setattr(stepjit.SWITCH, "fn", fn)  # in use, as in a reach run that switched
    x, y, w = sympy.symbols("x y w")
    exprs = [sympy.Float(2.75) - y, 3 * x - y / 3 + 1, sympy.Float(0.5) * x + w - 2, sympy.Integer(4) - x]
    rng = np.random.default_rng(21)
    compared = 0
    for k in range(60):
        expr = exprs[k % len(exprs)]
        pb = specbound.compile_spec(Spec(Atom("always", Predicate(expr, "h"))), [x, y, w])[0]
        leaf = specbound.fast_leaf(pb)
        assert leaf is not None, expr
        nx, big = 3, 3 + int(rng.integers(0, 3))  # the step's zonotope also has input rows
        c = rng.normal(size=big)
        g = rng.normal(scale=10.0 ** rng.uniform(-3, 0), size=(big, int(rng.integers(0, 12))))
        if g.shape[1]:
            g[:, rng.integers(0, g.shape[1])] = 0.0  # a zero generator (dropped by project)
        z = Zonotope(c, g)
        zlo, zhi = z.box()
        cut = rng.uniform(0, 1, size=nx) * (zhi[:nx] - zlo[:nx]) * (k % 2)
        alo, ahi = zlo[:nx] + cut * rng.uniform(0, 0.5), zhi[:nx] - cut * rng.uniform(0, 0.5)
        ref = specbound.lower_bound(pb, z.project(slice(0, nx)), alo, ahi, 0.0, 0.1)
        got = stepjit.leaf_lower(c, g, alo, ahi, nx, leaf)
        assert got is not None
        assert got == pytest.approx(ref, rel=1e-12, abs=1e-12), (expr, got, ref)
        pts = c[:, None] + g @ rng.uniform(-1, 1, size=(g.shape[1], 200))
        inside = np.all((pts[:nx] >= alo[:, None]) & (pts[:nx] <= ahi[:, None]), axis=0)
        f = sympy.lambdify((x, y, w), expr, "numpy")
        vals = np.broadcast_to(np.asarray(f(pts[0], pts[1], pts[2]), dtype=float), (pts.shape[1],))
        assert np.all(vals[inside] >= got), expr
        compared += 1
    assert compared == 60

