"""The compiled (numba) DP5 kernel against the numpy integrator, and the fallbacks around it.

The kernel must give what the numpy path gives (to ~1e-12 relative; on these problems the same
bits), sample the spec at every step as the search's hook does, and leave verdicts unchanged.
Without numba (or with black-box dynamics) everything must still run, on numpy.

Kernels are compiled into the user's cache directory (as the engine does), so only the first
run on a machine pays the compile time; the cold/warm test uses a fresh directory of its own.
"""

from __future__ import annotations

import json
import os
import re
import subprocess
import sys
import textwrap
from collections.abc import Callable
from pathlib import Path

import numpy as np
import pytest

from rc_verifier.core import compiled, integrate
from rc_verifier.core.dynamics import BlackBoxDynamics
from rc_verifier.core.errors import Cancelled
from rc_verifier.core.problem import Problem
from rc_verifier.core.problem_file import problem_from_config
from rc_verifier.core.registry import get_problem
from rc_verifier.core.spec import TIME
from rc_verifier.core.verify import verify

ROOT = Path(__file__).resolve().parents[1]
needs_numba = pytest.mark.skipif(not compiled.available(), reason="numba is not installed")
FIELDS = ("x_end", "err_end", "err_max", "lo", "hi")


@pytest.fixture(autouse=True)
def _one_thread(monkeypatch: pytest.MonkeyPatch) -> None:
    """Serial kernel unless a test asks for more (each variant is a separate compile)."""
    monkeypatch.setenv(compiled.THREADS_ENV, "1")
    monkeypatch.delenv(compiled.KERNEL_ENV, raising=False)


def _frontier(problem: Problem, count: int, seed: int = 0) -> tuple[np.ndarray, np.ndarray]:
    rng = np.random.default_rng(seed)
    lo, hi = problem.state_box.lower, problem.state_box.upper
    x0 = lo[:, None] + (hi - lo)[:, None] * (0.4 + 0.2 * rng.random((problem.n, count)))
    u = problem.input_box.lower[:, None] + problem.input_box.widths[:, None] * rng.random((problem.m, count))
    return x0, u


def _spec_code(problem: Problem) -> compiled.SpecCode:
    atoms = problem.spec.atoms
    return compiled.SpecCode(tuple(a.predicate.expr for a in atoms), tuple(a.kind for a in atoms), TIME)


def _assert_same(a: integrate.SegmentResult, b: integrate.SegmentResult) -> None:
    for name in FIELDS:
        np.testing.assert_allclose(getattr(b, name), getattr(a, name), rtol=1e-12, atol=1e-300, err_msg=name)


def _falsified_problem() -> Problem:
    """PD lane keeping with a crosswind too strong for the gains: a genuine counterexample exists."""
    return problem_from_config({
        "name": "lin2-strong-wind",
        "states": {"e": [-3, 3], "v": [-6, 6]},
        "initial": {"e": 0.1, "v": 0.0},
        "inputs": {"w": [-1.5, 1.5]},
        "params": {"kp": 1.0, "kd": 1.2},
        "dynamics": {"e": "v", "v": "-kp*e - kd*v + w"},
        "dt": 0.5,
        "horizon": 3,
        "spec": {"always": {"inside_box": {"coords": ["e"], "center": [0.0], "half_width": 0.5}}},
        "eps": 0.2,
        "mode": "tree",
    }, "test")


@needs_numba
@pytest.mark.parametrize("name", ["lane-keeping", "paper-3", "paper-4"])
def test_segments_match_numpy(name: str) -> None:
    """Same end states, error estimates and hull, with and without a transformation; hooks see every step."""
    p = get_problem(name)
    f = p.dynamics.batch(p.params)
    x0, u = _frontier(p, 700)  # not a multiple of the block width
    inv_tx = np.linspace(0.5, 2.0, p.n)
    a = integrate.integrate_segments(f, x0, u, p.dt, 12, 1.7, inv_tx, kernel="numpy")
    b = integrate.integrate_segments(f, x0, u, p.dt, 12, 1.7, inv_tx, kernel="numba")
    _assert_same(a, b)
    assert np.all(b.err_end > 0) and np.all(b.err_max >= b.err_end)
    seen: dict[str, list[tuple[np.ndarray, float]]] = {"numpy": [], "numba": []}
    for kernel, log in seen.items():
        integrate.integrate_segments(f, x0, u[:, :1], p.dt, 12, 1.7, inv_tx, lambda x, t, log=log: log.append((x, t)), kernel=kernel)
    assert len(seen["numba"]) == len(seen["numpy"]) == 12
    for (xa, ta), (xb, tb) in zip(seen["numpy"], seen["numba"]):
        assert ta == tb
        np.testing.assert_allclose(xb, xa, rtol=1e-12, atol=1e-300)
    assert len({id(x) for x, _ in seen["numba"]}) == 12  # a fresh array for every step


def _mixed_spec_problem() -> Problem:
    """A damped oscillator whose spec has every atom kind, one of them time-dependent (eventually, final, always twice)."""
    return problem_from_config({
        "name": "mixed-spec",
        "states": {"p": [-3, 3], "v": [-3, 3]},
        "initial": {"p": [-0.1, 0.1], "v": 0},
        "inputs": {"u": [-0.2, 0.2]},
        "params": {"k": 1.0, "c": 0.5},
        "dynamics": {"p": "v", "v": "-k*p - c*v + u"},
        "dt": 0.5,
        "horizon": 2,
        "spec": {"all": [
            {"eventually": {"expr": "0.2 - abs(p - 0.1*time)"}},
            {"always": {"inside_box": {"coords": ["p"], "center": [0], "half_width": 1.0}}},
            {"final": {"inside_ball": {"coords": ["p", "v"], "center": [0, 0], "radius": 1.5}}},
            {"any": [{"always": {"outside_box": {"coords": ["p", "v"], "center": [2.5, 2.5], "half_width": 0.3}}},
                     {"eventually": {"expr": "v - 2"}}]},
        ]},
        "eps": 0.3,
    }, "test")


@needs_numba
@pytest.mark.parametrize("make", [lambda: get_problem("lane-keeping"), lambda: get_problem("paper-4"), _mixed_spec_problem],
                         ids=["lane-keeping", "paper-4", "mixed-kinds"])
def test_sampler_sees_every_step(make: Callable[[], Problem]) -> None:
    """The spec sampled inside the kernel equals the search hook's running values (every atom kind, moving target)."""
    p = make()
    assert {a.kind for a in p.spec.atoms} <= {"always", "eventually", "final"}
    f = p.dynamics.batch(p.params)
    preds = [a.predicate.compile(p.dynamics.states) for a in p.spec.atoms]
    x0, u = _frontier(p, 300, seed=1)
    t0, steps = 2 * p.dt, 9
    want = p.spec.initial_running(x0.shape[1])
    calls = []

    def hook(x: np.ndarray, offset: float) -> None:
        calls.append(offset)
        for k, atom in enumerate(p.spec.atoms):
            value = preds[k](x, t0 + offset)
            if atom.kind == "always":
                np.minimum(want[k], value, out=want[k])
            elif atom.kind == "eventually":
                np.maximum(want[k], value, out=want[k])
            elif len(calls) == steps:
                want[k] = value

    ref = integrate.integrate_segments(f, x0, u, p.dt, steps, 1.0, np.ones(p.n), hook, kernel="numpy")
    got = p.spec.initial_running(x0.shape[1])
    view = np.asfortranarray(got)  # the kernel must write back into whatever layout it was given
    sampler = integrate.SpecSampler(_spec_code(p), view, t0, True)
    res = integrate.integrate_segments(f, x0, u, p.dt, steps, 1.0, np.ones(p.n), lambda x, t: pytest.fail("hook called"),
                                       sampler=sampler, kernel="numba")
    _assert_same(ref, res)
    np.testing.assert_allclose(view, want, rtol=1e-12, atol=1e-300)
    assert np.all(np.isfinite(view))


@needs_numba
@pytest.mark.parametrize(
    "make, kwargs",
    [
        (lambda: get_problem("lane-keeping"), {}),
        (_falsified_problem, {}),
        (lambda: get_problem("paper-4"), {}),
        (lambda: get_problem("lane-keeping"), {"mode": "grid", "eps": 0.3}),
    ],
    ids=["lane-verified", "falsified", "paper-4-grid", "lane-grid"],
)
def test_verdicts_identical(make, kwargs: dict, monkeypatch: pytest.MonkeyPatch) -> None:
    """verify() on both paths: same verdict, counts, robustness, margin and witness."""
    problem = make()
    results = {}
    for kernel in ("numpy", "numba"):
        monkeypatch.setenv(compiled.KERNEL_ENV, kernel)
        results[kernel] = verify(problem, **kwargs)
    a, b = results["numpy"], results["numba"]
    assert a.verdict == b.verdict
    assert a.counts == b.counts
    assert b.robustness == pytest.approx(a.robustness, rel=1e-12, abs=1e-15)
    assert b.margin.err_end == pytest.approx(a.margin.err_end, rel=1e-9, abs=1e-300)
    assert b.margin.total == pytest.approx(a.margin.total, rel=1e-9, abs=1e-300)
    assert (a.witness is None) == (b.witness is None)
    if kwargs == {} and problem.name == "lin2-strong-wind":
        assert a.verdict.value == "falsified"


@needs_numba
def test_cancel_between_step_groups(monkeypatch: pytest.MonkeyPatch) -> None:
    """A long compiled batch polls between groups of steps, so a cancel request is honoured inside it."""
    p = get_problem("lane-keeping")
    f = p.dynamics.batch(p.params)
    x0, u = _frontier(p, 512)
    monkeypatch.setattr(integrate, "POLL_COLUMN_STEPS", 512 * 4)
    polls = []

    def poll() -> None:
        polls.append(1)
        if len(polls) == 3:
            raise Cancelled("cancelled")

    sampler = integrate.SpecSampler(_spec_code(p), p.spec.initial_running(512), 0.0, True, poll)
    with pytest.raises(Cancelled):
        integrate.integrate_segments(f, x0, u, p.dt, 40, 1.0, np.ones(p.n), None, sampler=sampler, kernel="numba")
    assert len(polls) == 3


@needs_numba
def test_parallel_variant_matches(monkeypatch: pytest.MonkeyPatch) -> None:
    """Both cores (prange over blocks) give the same bits as one."""
    monkeypatch.setenv(compiled.THREADS_ENV, "2")
    p = get_problem("lane-keeping")
    f = p.dynamics.batch(p.params)
    x0, u = _frontier(p, compiled.PARALLEL_COLUMNS + 300)
    serial = integrate.integrate_segments(f, x0, u, p.dt, 5, 1.0, np.ones(p.n), kernel="numpy")
    for _ in range(6):  # the chooser tries serial, then parallel, three calls each (the first untimed)
        par = integrate.integrate_segments(f, x0, u, p.dt, 5, 1.0, np.ones(p.n), kernel="numba")
        _assert_same(serial, par)
    kern = compiled.load(compiled.kernel_source(p.dynamics, None))
    assert kern is not None
    if compiled.numba_module().config.NUMBA_NUM_THREADS > 1:
        assert "advance_par" in kern.seconds


def test_fallback_without_numba(monkeypatch: pytest.MonkeyPatch) -> None:
    """numba missing: forcing it still runs (on numpy), with the same results and verdict."""
    p = get_problem("lane-keeping")
    f = p.dynamics.batch(p.params)
    x0, u = _frontier(p, 200)
    before = integrate.integrate_segments(f, x0, u, p.dt, 6, 1.0, np.ones(p.n), kernel="numpy")
    monkeypatch.setitem(sys.modules, "numba", None)  # import numba now raises ImportError
    monkeypatch.setattr(compiled, "_NUMBA", [])
    monkeypatch.setattr(compiled, "_LOADED", {})
    assert not compiled.available()
    after = integrate.integrate_segments(f, x0, u, p.dt, 6, 1.0, np.ones(p.n), kernel="numba")
    for name in FIELDS:
        assert np.array_equal(getattr(before, name), getattr(after, name))
    monkeypatch.setenv(compiled.KERNEL_ENV, "numba")
    assert verify(p).verdict.value == "verified"
    assert compiled._LOADED == {}


def test_black_box_stays_on_numpy(monkeypatch: pytest.MonkeyPatch) -> None:
    """Black-box dynamics have no expressions to compile: numpy, whatever is asked."""
    dyn = BlackBoxDynamics(lambda x, u, _p: np.vstack([x[1], -x[0] + u[0]]), 1.0, 1.0, [1.0, 1.0])
    f = dyn.batch({})
    x0 = np.array([[0.1, 0.2], [0.0, 0.1]])
    u = np.array([[0.0, 0.05]])
    loaded = dict(compiled._LOADED)
    a = integrate.integrate_segments(f, x0, u, 0.5, 8, 1.0, np.ones(2), kernel="numpy")
    b = integrate.integrate_segments(f, x0, u, 0.5, 8, 1.0, np.ones(2), kernel="numba")
    for name in FIELDS:
        assert np.array_equal(getattr(a, name), getattr(b, name))
    assert compiled._LOADED == loaded


def test_auto_keeps_small_runs_on_numpy(monkeypatch: pytest.MonkeyPatch, tmp_path: Path) -> None:
    """auto: a small run never loads the compiled kernel; once a kernel is loaded, every batch uses it."""
    p = get_problem("paper-3")
    f = p.dynamics.batch(p.params)
    x0, u = _frontier(p, 50)
    monkeypatch.setattr(compiled, "_LOADED", {})
    assert integrate._pick_kernel(f, 50 * 8, None, 0.0, None) is None
    assert integrate._pick_kernel(f, 50 * 8, None, compiled.AUTO_WARM_IMPORTED_COLUMN_STEPS / 2, None) is None
    assert compiled._LOADED == {}
    if compiled.available():
        monkeypatch.setattr(compiled, "_LOADED", {})
        kern = compiled.load(compiled.kernel_source(p.dynamics, None))
        assert kern is not None
        picked = integrate._pick_kernel(f, 50 * 8, None, 0.0, None)
        assert picked is not None and picked[0] is kern
    # cold (nothing on disk): a long prediction alone does not compile; a run that has shown it is long does
    monkeypatch.setenv(compiled.CACHE_ENV, str(tmp_path / "empty"))
    monkeypatch.setattr(compiled, "_CACHED", {})
    monkeypatch.setattr(compiled, "_LOADED", {})
    monkeypatch.setattr(compiled, "available", lambda: True)
    monkeypatch.setattr(compiled, "load", lambda source: "compiled")
    assert integrate._pick_kernel(f, 1e3, None, 1e12, None, done=0.0) is None
    assert integrate._pick_kernel(f, 1e3, None, 1e6, None, done=1e9) is None
    assert integrate._pick_kernel(f, 1e3, None, 1e12, None, done=compiled.AUTO_COLD_AFTER_COLUMN_STEPS) == ("compiled", True)
    monkeypatch.setenv(compiled.KERNEL_ENV, "numpy")
    assert integrate._pick_kernel(f, 1e12, None, 1e12, None, done=1e12) is None
    monkeypatch.setenv(compiled.KERNEL_ENV, "bogus")
    with pytest.raises(ValueError, match="RC_VERIFIER_KERNEL"):
        integrate.integrate_segments(f, x0, u, p.dt, 8, 1.0, np.ones(p.n))


def test_cache_dir(monkeypatch: pytest.MonkeyPatch, tmp_path: Path) -> None:
    monkeypatch.setenv(compiled.CACHE_ENV, str(tmp_path / "c"))
    assert compiled.cache_dir() == tmp_path / "c"
    monkeypatch.delenv(compiled.CACHE_ENV)
    monkeypatch.setenv("XDG_CACHE_HOME", str(tmp_path / "xdg"))
    assert compiled.cache_dir() == tmp_path / "xdg" / "rc_verifier"


@needs_numba
def test_second_process_loads_from_disk(tmp_path: Path) -> None:
    """Cold: the first process compiles; warm: a second one loads the machine code, much faster."""
    script = textwrap.dedent("""
        import json, sys
        import numpy as np
        from rc_verifier.core import compiled, integrate
        from rc_verifier.core.problem_file import problem_from_config
        p = problem_from_config({"name": "decay", "states": {"y": [-2, 2]}, "initial": {"y": 1.0}, "inputs": {"w": [-0.1, 0.1]},
                                 "params": {"a": 0.7}, "dynamics": {"y": "-a*y + w"}, "dt": 0.5, "horizon": 1,
                                 "spec": {"final": {"inside_box": {"coords": ["y"], "center": [0.0], "half_width": 1.5}}}}, "t")
        f = p.dynamics.batch(p.params)
        r = integrate.integrate_segments(f, np.ones((1, 3)), np.zeros((1, 3)), 0.5, 4, 0.7, np.ones(1), kernel="numba")
        print(json.dumps({"log": compiled.LOAD_LOG, "errors": compiled.ERRORS, "x": r.x_end.tolist()}))
    """)
    env = dict(os.environ, RC_VERIFIER_CACHE_DIR=str(tmp_path / "cache"), RC_VERIFIER_THREADS="1", PYTHONPATH=str(ROOT))
    runs = []
    for _ in range(2):
        proc = subprocess.run([sys.executable, "-c", script], env=env, capture_output=True, text=True, timeout=300, check=False)
        assert proc.returncode == 0, proc.stderr[-2000:]
        runs.append(json.loads(proc.stdout.strip().splitlines()[-1]))
    (cold,), (warm,) = runs[0]["log"], runs[1]["log"]
    assert runs[0]["errors"] == [] and runs[1]["errors"] == []
    assert cold[3] is False and warm[3] is True
    assert warm[2] < cold[2]
    assert runs[0]["x"] == runs[1]["x"]
    assert any((tmp_path / "cache").glob("rcv_*.py"))


@needs_numba
def test_one_specialisation_whatever_the_inputs() -> None:
    """Read-only, broadcast or strided inputs must not make numba compile another specialisation (seconds each)."""
    p = get_problem("lane-keeping")
    f = p.dynamics.batch(p.params)
    x0, u = _frontier(p, 300)
    kern = compiled.load(compiled.kernel_source(p.dynamics, None))
    assert kern is not None
    frozen_u, frozen_tx = u.copy(), np.ones(p.n)
    frozen_u.flags.writeable = False
    frozen_tx.flags.writeable = False
    wide = np.repeat(u, 2, axis=1)[:, ::2]  # strided view
    for uu, tx in ((frozen_u, frozen_tx), (wide, np.ones(p.n)), (np.broadcast_to(u[:, :1], u.shape), np.ones(p.n))):
        want = integrate.integrate_segments(f, x0, uu, p.dt, 4, 1.0, tx, kernel="numpy")
        _assert_same(want, integrate.integrate_segments(f, x0, uu, p.dt, 4, 1.0, tx, kernel="numba"))
    assert len(kern.module.advance.signatures) == 1


def test_transform_search_disk_cache(monkeypatch: pytest.MonkeyPatch, tmp_path: Path) -> None:
    """A second process's transformation comes from disk and equals the searched one; bad files are ignored."""
    from rc_verifier.core import dispersion
    from rc_verifier.core.verify import prepare

    monkeypatch.setenv(compiled.CACHE_ENV, str(tmp_path))
    monkeypatch.setattr(dispersion, "_TRANSFORM_CACHE", {})
    calls = []
    real = dispersion._search_transform
    monkeypatch.setattr(dispersion, "_search_transform", lambda *a, **k: calls.append(1) or real(*a, **k))
    p = get_problem("paper-3")
    first = prepare(p, bound="paper").transform
    files = list((tmp_path / "transforms").glob("*.json"))
    assert calls == [1] and len(files) == 1
    dispersion._TRANSFORM_CACHE.clear()  # as in a new process
    again = prepare(p, bound="paper").transform
    assert calls == [1] and np.array_equal(again.tx, first.tx) and np.array_equal(again.tu, first.tu)
    files[0].write_text('{"tx": [-1, 1, 1], "tu": [1, 1], "tc": 1}')  # not a valid T: searched again
    dispersion._TRANSFORM_CACHE.clear()
    third = prepare(p, bound="paper").transform
    assert calls == [1, 1] and np.array_equal(third.tx, first.tx)
    monkeypatch.setenv(dispersion.DISK_CACHE_ENV, "0")
    dispersion._TRANSFORM_CACHE.clear()
    prepare(p, bound="paper")
    assert calls == [1, 1, 1]


def test_transform_search_finds_the_cheapest_plan_of_paper3_tree(monkeypatch: pytest.MonkeyPatch) -> None:
    """paper-3 in tree mode: the bounded search must reach the plan of the earlier 5-start search (9,330 segments at
    α_u = 4.5e-4); scipy's default tiny first simplex stopped at 66,429 after as many evaluations."""
    from rc_verifier.core import dispersion

    monkeypatch.setenv(dispersion.DISK_CACHE_ENV, "0")
    monkeypatch.setattr(dispersion, "_TRANSFORM_CACHE", {})
    result = verify(get_problem("paper-3"), search="tree", alpha_u=4.5e-4)
    assert result.verdict.value == "verified"
    assert result.counts["segments"] <= 9330, result.counts["segments"]


@pytest.mark.parametrize("given, want", [(None, "None"), ("0", "0"), ("7", "7")])
def test_gomp_spin_default(given: str | None, want: str) -> None:
    """libgomp's spin is left at its default (0 spins cost the quiet machine's parallel rows 10-20 %); the user's value stays."""
    env = {k: v for k, v in os.environ.items() if k != compiled.GOMP_SPIN_ENV}
    if given is not None:
        env[compiled.GOMP_SPIN_ENV] = given
    code = "import os; from rc_verifier.core import compiled; compiled.numba_module(); print(os.environ.get('GOMP_SPINCOUNT'))"
    out = subprocess.run([sys.executable, "-c", code], env=env, capture_output=True, text=True, check=True, cwd=str(Path(__file__).parents[1]))
    assert out.stdout.strip().splitlines()[-1] == want


def _has_avx2() -> bool:
    try:
        return "avx2" in Path("/proc/cpuinfo").read_text()
    except OSError:
        return False


@needs_numba
@pytest.mark.skipif(not _has_avx2(), reason="the vectorised step loop is checked on x86-64 with AVX2 only")
@pytest.mark.parametrize("parallel", [False, True], ids=["serial", "parallel"])
def test_step_loop_vectorised_without_masked_stores(parallel: bool, tmp_path: Path) -> None:
    """The column loop compiles to 4-wide AVX code with plain stores.

    Why: with the hull updated as ``Lb[q, c] = min(Lb[q, c], y)`` (load right before the store) LLVM emitted
    masked stores (vmaskmovpd), which cost 20-35 % of the step on AMD EPYC (bench/README.md, "The kernel as
    the search calls it"). Compiled here without numba's cache, since cached code cannot be inspected.
    """
    import importlib.util

    p = get_problem("lane-keeping")
    path = tmp_path / "rcv_asm_probe.py"
    path.write_text(compiled.module_source(p.dynamics, _spec_code(p)).replace(", cache=True", ""))
    compiled.configure_llvm()
    spec = importlib.util.spec_from_file_location("rcv_asm_probe", path)
    assert spec is not None and spec.loader is not None
    module = importlib.util.module_from_spec(spec)
    sys.modules[spec.name] = module
    try:
        spec.loader.exec_module(module)
        fn = module.advance_par if parallel else module.advance
        compiled._warm_up(module, fn)
        asm = "\n".join(fn.inspect_asm().values())
    finally:
        sys.modules.pop(spec.name, None)
    wide = len(re.findall(r"vmulpd\s[^\n]*%ymm", asm))
    assert wide >= 67, wide  # the step loop is vectorised: 67 multiplications per 4 columns on lane-keeping
    assert "vmaskmov" not in asm


def _quadrotor6() -> Problem:
    sys.path.insert(0, str(ROOT))
    from bench import cases

    return cases.quadrotor()


@needs_numba
@pytest.mark.parametrize("make, steps", [(_quadrotor6, 27), (lambda: get_problem("lane-keeping"), 49), (lambda: get_problem("paper-3"), 8)],
                         ids=["quadrotor6", "lane-keeping", "paper-3"])
def test_search_call_bits_pinned_to_numpy(make: Callable[[], Problem], steps: int) -> None:
    """Every output the search reads is the numpy path's, bit for bit, at the search's call shapes.

    x_end, err_end, err_max, lo, hi and the spec's running values, on strided slices of a larger
    frontier (as the search passes them: x, u and the running values are views), more than one
    256-column block with a ragged last one, a transformation that is not the identity, calls in a
    row that reuse the kernel's FSAL buffer (same size, larger, then smaller than the one kept), and
    a run whose steps go in several groups (a poll between them). The compiled
    kernel's speed work (buffer reuse, the hull started in the kernel, the running values' copy)
    must not move a bit: any change fails here.
    """
    p = make()
    f = p.dynamics.batch(p.params)
    preds = [a.predicate.compile(p.dynamics.states) for a in p.spec.atoms]
    x_all, u_all = _frontier(p, 2 * 700 + 5, seed=3)
    inv_tx = np.linspace(0.7, 1.9, p.n)
    t0 = p.dt
    for lo_col, hi_col, groups in ((0, 700, 1), (700, 1400, 1), (3, 1403, 4), (5, 600, 1)):
        x0, u = x_all[:, lo_col:hi_col], u_all[:, lo_col:hi_col]
        want = p.spec.initial_running(x0.shape[1])
        calls: list[float] = []

        def hook(x: np.ndarray, offset: float, want: np.ndarray = want, calls: list[float] = calls) -> None:
            calls.append(offset)
            for k, atom in enumerate(p.spec.atoms):
                value = preds[k](x, t0 + offset)
                if atom.kind == "always":
                    np.minimum(want[k], value, out=want[k])
                elif atom.kind == "eventually":
                    np.maximum(want[k], value, out=want[k])
                elif len(calls) == steps:
                    want[k] = value

        ref = integrate.integrate_segments(f, x0, u, p.dt, steps, 1.3, inv_tx, hook, kernel="numpy")
        store = np.vstack([p.spec.initial_running(x_all.shape[1])] * 2)
        got = store[:: 2, lo_col:hi_col]  # a strided view, as the search's block of running values
        polls: list[int] = []
        old = integrate.POLL_COLUMN_STEPS
        integrate.POLL_COLUMN_STEPS = float(x0.shape[1] * max(1, steps // groups))
        try:
            sampler = integrate.SpecSampler(_spec_code(p), got, t0, True, lambda polls=polls: polls.append(1))
            res = integrate.integrate_segments(f, x0, u, p.dt, steps, 1.3, inv_tx, None, sampler=sampler, kernel="numba")
        finally:
            integrate.POLL_COLUMN_STEPS = old
        assert len(polls) >= groups - 1
        for name in FIELDS:
            assert np.array_equal(getattr(res, name), getattr(ref, name)), name
        assert np.array_equal(got, want), "running values"
        assert np.all(res.err_max >= res.err_end) and np.all(res.err_end > 0)
        assert np.all(res.lo <= x0.min(axis=1)) and np.all(res.hi >= x0.max(axis=1))  # the hull covers the initial states


@needs_numba
def test_running_values_must_cover_every_column() -> None:
    """A spec kernel given fewer running values than columns refuses (it would read past them) instead of guessing."""
    p = get_problem("lane-keeping")
    f = p.dynamics.batch(p.params)
    kern = compiled.load(compiled.kernel_source(p.dynamics, _spec_code(p)))
    assert kern is not None
    x0, u = _frontier(p, 300)
    with pytest.raises(ValueError, match="RUN must have"):
        integrate._integrate_compiled(kern, False, f, x0, u, p.dt, 3, 1.0, np.ones(p.n), None, None)
