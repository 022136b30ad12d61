"""The compiled interval evaluators of reach (core/reach/jit.py) against the Python float code (reach/scalar.py).

The compiled interpreter must give the Python evaluator's bits on every box, and fall back (to interval.py,
which phrases the error) exactly where the Python evaluator does. reach's soundness tests (test_reach.py:
200-bit points inside, exact linear sets inside) are about the Python code; sameness carries them over.
"""

from __future__ import annotations

import zlib
from pathlib import Path

import numpy as np
import pytest
import sympy

from rc_verifier.core import compiled
from rc_verifier.core.interval import IntervalFunction
from rc_verifier.core.problem_file import load_problem_file
from rc_verifier.core.reach import jit
from rc_verifier.core.reach.model import build_model
from rc_verifier.core.reach.scalar import FastIntervalFunction, _Fallback

ROOT = Path(__file__).resolve().parents[1]
MODELS = sorted((ROOT / "bench" / "arch-nln" / "verify").glob("*.yaml")) + sorted((ROOT / "bench" / "models").glob("*.yaml"))

needs_numba = pytest.mark.skipif(not compiled.available(), reason="numba is not installed")


def _python(fast: FastIntervalFunction, lo: np.ndarray, hi: np.ndarray) -> tuple[np.ndarray, np.ndarray] | None:
    """scalar.py's float code over the columns; None where it hands the call to interval.py."""
    if not (np.all(np.isfinite(lo)) and np.all(np.isfinite(hi))) or np.any(lo > hi):
        return None
    assert fast._ev is not None
    elo, ehi = np.empty((fast._count, lo.shape[1])), np.empty((fast._count, lo.shape[1]))
    try:
        for k in range(lo.shape[1]):
            elo[:, k], ehi[:, k] = fast._ev(lo[:, k].tolist(), hi[:, k].tolist())
    except (_Fallback, ValueError, OverflowError, ZeroDivisionError):
        return None
    if np.isnan(elo).any() or np.isnan(ehi).any():
        return None
    return elo, ehi


def _compiled(ev, fast: FastIntervalFunction, lo: np.ndarray, hi: np.ndarray) -> tuple[np.ndarray, np.ndarray] | None:
    """The interpreter over the same columns; None where it reports FALLBACK."""
    prog = fast._program
    assert prog is not None
    elo, ehi = np.empty((fast._count, lo.shape[1])), np.empty((fast._count, lo.shape[1]))
    code = ev(prog.code, prog.consts, prog.outs, np.ascontiguousarray(lo), np.ascontiguousarray(hi), elo, ehi)
    return (elo, ehi) if code == jit.OK else None


def _same(a: tuple[np.ndarray, np.ndarray] | None, b: tuple[np.ndarray, np.ndarray] | None) -> bool:
    """Both fall back, or both give the same bits (an array_equal on the views as integers: -0.0 vs 0.0 counts)."""
    if a is None or b is None:
        return a is None and b is None
    return all(np.array_equal(x.view(np.int64), y.view(np.int64)) for x, y in zip(a, b))


def _boxes(rng: np.random.Generator, n: int, centre: np.ndarray | None = None) -> list[tuple[np.ndarray, np.ndarray]]:
    """Narrow, wide, point and zero-touching boxes, one to three columns each."""
    out = []
    for i in range(240):
        cols = int(rng.integers(1, 4))
        base = np.zeros((n, 1)) if centre is None else centre.reshape(-1, 1)
        scale = [0.1, 1.0, 10.0, 1e3][i % 4]
        c = base + rng.uniform(-scale, scale, size=(n, cols))
        r = np.abs(rng.normal(size=(n, cols))) * 10.0 ** rng.uniform(-12, 1, size=(1, cols))
        if i % 6 == 0:
            r[:] = 0.0  # point boxes (the linearisation point)
        if i % 5 == 0:
            c[rng.integers(0, n)] = 0.0  # exact zeros: the exact-zero rules of products and sums
        if i % 7 == 0:
            r[rng.integers(0, n)] = 0.0  # one degenerate side
        out.append((c - r, c + r))
    return out


@pytest.fixture(scope="module")
def interpreter():
    ev = jit.interpreter()  # compiled once per machine (≈5 s), then loaded from the disk cache
    assert ev is not None, jit.ERRORS
    return ev


@needs_numba
@pytest.mark.parametrize("path", MODELS, ids=lambda p: p.stem)
def test_compiled_equals_python_on_every_model(path: Path, interpreter) -> None:
    """f, fj and hf2 of every ARCH and robot model: the same bits (or the same fallback) on every box."""
    model = build_model(load_problem_file(path))
    rng = np.random.default_rng(zlib.crc32(path.stem.encode()))
    for name in ("f", "fj", "hf2"):
        fast = getattr(model, name)
        assert fast._program is not None, name
        agree = 0
        for lo, hi in _boxes(rng, len(fast.symbols)):
            a, b = _python(fast, lo, hi), _compiled(interpreter, fast, lo, hi)
            assert _same(a, b), (path.stem, name, lo, hi)
            agree += a is not None
        assert agree > 100  # most boxes are evaluated, not handed to interval.py


_X, _Y, _W = sympy.symbols("x y w", real=True)
#: every node kind, and the domain edges: division by an interval holding 0, sqrt/log of negative parts,
#: asin/acos outside [-1, 1], overflow of exp/sinh/cosh and of products (inf - inf: NaN), periodic extrema
_EDGES = [
    1 / _X, _X**-2, _Y**-3 * _W, sympy.sqrt(_X), sympy.log(_Y), sympy.asin(_X), sympy.acos(_Y / 2),
    sympy.exp(_X * 300) - sympy.exp(_Y * 300), sympy.sinh(_W * 400) + sympy.cosh(_X * 400), _X**5 * _Y**7 * 1e200 - _W * 1e300,
    sympy.tan(_X), sympy.sin(_X * _Y) * sympy.cos(_W), sympy.tanh(_X) * sympy.atan(_Y), sympy.Max(_X, _Y, _W) - sympy.Min(_X, _W),
    sympy.Abs(_X - _Y), _X * _Y + 3 * _X**2 - _Y / 7, sympy.Rational(1, 3) * _X * _Y * _W - _W**4, 0 * _X + _Y**0,
]


@needs_numba
@pytest.mark.parametrize("index", range(len(_EDGES)))
def test_compiled_equals_python_at_domain_edges(index: int, interpreter) -> None:
    """One expression at a time (so one edge cannot hide another): same bits or same fallback."""
    fast = FastIntervalFunction(IntervalFunction([_EDGES[index]], [_X, _Y, _W]))
    rng = np.random.default_rng(index)
    fell = kept = 0
    specials = [(np.array([[-1.0], [0.5], [0.0]]), np.array([[1.0], [2.0], [0.0]])),  # x holds 0
                (np.array([[-1e-11], [-1e-11], [1.0]]), np.array([[1.0], [1.0], [2.0]])),  # within DOMAIN_SLACK
                (np.array([[-1.0], [-3.0], [-1.0]]), np.array([[-1e-3], [-1.0], [1.0]])),  # wholly negative
                (np.array([[2.0], [3.0], [5.0]]), np.array([[1e300], [1e300], [1e300]])),  # overflow
                (np.array([[0.0], [0.0], [0.0]]), np.array([[0.0], [0.0], [0.0]]))]  # the origin
    for lo, hi in specials + _boxes(rng, 3):
        a, b = _python(fast, lo, hi), _compiled(interpreter, fast, lo, hi)
        assert _same(a, b), (str(_EDGES[index]), lo, hi, a, b)
        fell += a is None
        kept += a is not None
    assert kept > 0


@needs_numba
def test_inputs_the_python_path_refuses_fall_back(interpreter) -> None:
    fast = FastIntervalFunction(IntervalFunction([_X * _Y], [_X, _Y]))
    for lo, hi in [([[np.nan], [0.0]], [[1.0], [1.0]]), ([[0.0], [-np.inf]], [[1.0], [1.0]]), ([[1.0], [0.0]], [[0.0], [1.0]])]:
        assert _compiled(interpreter, fast, np.array(lo), np.array(hi)) is None


@needs_numba
def test_tampered_rounding_is_caught() -> None:
    """An interpreter whose products are not rounded outward (no nextafter) must differ from the Python code."""
    honest = "return math.nextafter(p, NINF), math.nextafter(p, PINF)"
    assert jit.SOURCE.count(honest) == 1
    tampered = jit.load(jit.SOURCE.replace(honest, "return p, p"))
    assert tampered is not None, jit.ERRORS
    model = build_model(load_problem_file(ROOT / "bench" / "arch-nln" / "verify" / "lalo_W001.yaml"))
    rng = np.random.default_rng(3)
    differ = sum(not _same(_python(model.hf2, lo, hi), _compiled(tampered, model.hf2, lo, hi))
                 for lo, hi in _boxes(rng, len(model.hf2.symbols))[:40])
    assert differ > 0


@needs_numba
def test_switch_policy_and_dispatch(monkeypatch: pytest.MonkeyPatch, interpreter) -> None:
    """numpy: never compiled; numba: from the first call; auto: only after enough Python time. Same results."""
    fast = FastIntervalFunction(IntervalFunction([_X * _Y + sympy.sin(_X), _Y**2], [_X, _Y]))
    lo, hi = np.array([[0.1, -1.0], [0.2, -0.5]]), np.array([[0.3, 2.0], [0.2, 0.5]])
    want = _python(fast, lo, hi)
    assert want is not None
    switch = jit.Switch()
    monkeypatch.setattr(jit, "SWITCH", switch)
    for choice, loaded in (("numpy", False), ("auto", False), ("numba", True)):
        switch.reset()
        monkeypatch.setenv(compiled.KERNEL_ENV, choice)
        got = fast(lo, hi)
        assert (switch.fn is not None) is loaded, choice
        assert _same(want, got), choice
    # auto with a warm cache: loaded once the Python evaluations have cost what loading costs
    switch.reset()
    monkeypatch.setenv(compiled.KERNEL_ENV, "auto")
    assert jit.interpreter_cached()
    assert switch.consider() is None
    switch.spent = jit.WARM_LOAD_S + jit.NUMBA_IMPORT_S
    assert switch.consider() is interpreter
    assert _same(want, fast(lo, hi))


def test_without_numba_the_python_code_runs(monkeypatch: pytest.MonkeyPatch) -> None:
    """numba missing: the Python evaluators, with the same results, and no attempt to compile."""
    switch = jit.Switch()
    monkeypatch.setattr(jit, "SWITCH", switch)
    monkeypatch.setattr(compiled, "numba_module", lambda: None)
    monkeypatch.setenv(compiled.KERNEL_ENV, "numba")
    fast = FastIntervalFunction(IntervalFunction([_X * _Y - _X], [_X, _Y]))
    lo, hi = np.array([[0.1], [-2.0]]), np.array([[0.3], [0.5]])
    got = fast(lo, hi)
    assert switch.fn is None and switch.off
    assert _same(_python(fast, lo, hi), got)
