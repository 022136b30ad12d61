"""Tests for rc_verifier.core.interval: enclosures must never be too narrow.

The property test checks random expressions against two references: the numpy
value of the lambdified expression (what the simulator computes) and a 50-digit
mpmath value (the real-number value the enclosure actually promises).
"""

from __future__ import annotations

import math

import mpmath
import numpy as np
import pytest
import sympy
from hypothesis import HealthCheck, assume, given, settings
from hypothesis import strategies as st

from rc_verifier.core.interval import (
    IntervalDomainError,
    IntervalFunction,
    UnsupportedExpression,
    enclose,
)

X, Y, T = sympy.symbols("x y t", real=True)

# ---------------------------------------------------------------- expression grammar

LEAVES = [X, Y, X, Y, sympy.Integer(2), sympy.Integer(-3), sympy.Rational(1, 3), sympy.Rational(-5, 2),
          sympy.Float(0.1), sympy.pi]

UNARY = [
    sympy.sin, sympy.cos, sympy.tan, sympy.exp, sympy.tanh, sympy.atan, sympy.sinh, sympy.cosh,
    sympy.Abs, sympy.sign, sympy.Heaviside, sympy.floor, sympy.ceiling,
    lambda e: -e,
    lambda e: sympy.sqrt(sympy.Abs(e)),
    lambda e: sympy.log(sympy.Abs(e) + sympy.Rational(1, 10)),
    lambda e: sympy.log(e**2 + 1),
    lambda e: sympy.asin(sympy.sin(e)),
    lambda e: sympy.acos(sympy.cos(e)),
    lambda e: sympy.asin(sympy.tanh(e)),
    lambda e: sympy.acos(sympy.tanh(e)),
    lambda e: e**2, lambda e: e**3, lambda e: e**4, lambda e: 1 / e, lambda e: e**-2, lambda e: e**-3,
    lambda e: sympy.Abs(e) ** sympy.Rational(1, 3),
    lambda e: sympy.Abs(e) ** sympy.Rational(3, 2),
    lambda e: (sympy.Abs(e) + 1) ** sympy.Float(-0.7),
    lambda e: sympy.sin(e**2),
]

BINARY = [
    lambda a, b: a + b, lambda a, b: a - b, lambda a, b: a * b, lambda a, b: a / b,
    lambda a, b: sympy.Max(a, b), lambda a, b: sympy.Min(a, b), sympy.atan2,
    lambda a, b: (sympy.Abs(a) + sympy.Rational(1, 2)) ** b,
    lambda a, b: sympy.Piecewise((a, b > 0), (b, True)),
    lambda a, b: a * sympy.cos(b),
]


def _is_real(e: sympy.Expr) -> bool:
    # sympy folds e.g. 1/0 to zoo, log(-3) to a complex number and Abs(exp(asin(u))) to
    # exp(re(asin(u))): outside the (deliberately) supported real grammar
    return not (e.has(sympy.zoo, sympy.nan, sympy.oo, -sympy.oo, sympy.I) or e.atoms(sympy.re, sympy.im))


def _apply(f, *args: sympy.Expr) -> sympy.Expr:
    try:
        return f(*args)
    except (TypeError, ValueError):  # sympy refusing a construction, e.g. a relational on a non-real
        return args[0]


def _exprs(depth: int) -> st.SearchStrategy[sympy.Expr]:
    leaves = st.sampled_from(LEAVES)
    if depth == 0:
        return leaves
    sub = _exprs(depth - 1)
    return st.one_of(
        leaves,
        st.builds(_apply, st.sampled_from(UNARY), sub),
        st.builds(_apply, st.sampled_from(BINARY), sub, sub),
    ).filter(_is_real)


EXPRS = _exprs(3)

_SPECIAL_LO = [k * math.pi / 2 for k in range(-4, 5)] + [0.0, 1.0, -1.0, 2.5]
_WIDTHS = [0.0, 0.0, 1e-12, 1e-6, 0.01, 0.5, 1.0, math.pi, 7.0, 20.0]


@st.composite
def _interval(draw: st.DrawFn) -> tuple[float, float]:
    """Degenerate, tiny, wide (several periods) and multiple-of-pi/2-anchored intervals."""
    if draw(st.booleans()):
        lo = draw(st.sampled_from(_SPECIAL_LO))
        lo = lo + draw(st.sampled_from([0.0, 0.0, 1e-15, -1e-15, 1e-9, -1e-9]))
    else:
        lo = draw(st.floats(-10.0, 10.0, allow_nan=False, allow_infinity=False))
    width = draw(st.one_of(st.sampled_from(_WIDTHS), st.floats(0.0, 12.0)))
    return lo, lo + width


# ------------------------------------------------------------- mpmath reference value


class _Skip(Exception):
    """The reference cannot be computed cheaply (astronomic intermediate); skip the point."""


def _g(x: object, limit: float) -> mpmath.mpf:
    v = mpmath.mpmathify(x)
    if not isinstance(v, mpmath.mpf) or abs(v) > limit:
        raise _Skip
    return v


_HALF = mpmath.mpf(0.5)


def _mp_heaviside(x: mpmath.mpf, h0: mpmath.mpf = _HALF) -> mpmath.mpf:
    return mpmath.mpf(0) if x < 0 else (mpmath.mpf(1) if x > 0 else h0)


def _mp_pow(a: object, b: object) -> mpmath.mpf:
    a, b = mpmath.mpmathify(a), mpmath.mpmathify(b)
    if isinstance(a, mpmath.mpf) and isinstance(b, mpmath.mpf) and a > 0 and abs(b * mpmath.log(a)) > 2000:
        raise _Skip
    return mpmath.power(a, b)


_MP_MODULE = {
    "sin": lambda x: mpmath.sin(_g(x, 1e8)),
    "cos": lambda x: mpmath.cos(_g(x, 1e8)),
    "tan": lambda x: mpmath.tan(_g(x, 1e8)),
    "exp": lambda x: mpmath.exp(_g(x, 2000)),
    "sinh": lambda x: mpmath.sinh(_g(x, 2000)),
    "cosh": lambda x: mpmath.cosh(_g(x, 2000)),
    "tanh": lambda x: mpmath.tanh(_g(x, 1e8)),
    "Heaviside": _mp_heaviside,
    "sign": mpmath.sign,
    "power": _mp_pow,
}


def _mp_value(f_mp, px: float, py: float) -> mpmath.mpf | None:
    try:
        with mpmath.workdps(50):
            v = f_mp(mpmath.mpf(px), mpmath.mpf(py))
    except (_Skip, ZeroDivisionError, ValueError, OverflowError, TypeError):
        return None
    if not isinstance(v, mpmath.mpf) or not mpmath.isfinite(v):
        return None
    return v


def _lambdify_mp(expr: sympy.Expr):
    # Pow -> power() so that astronomic powers can be skipped before mpmath tries them.
    e = expr.replace(lambda n: n.is_Pow, lambda n: sympy.Function("power")(*n.args))
    return sympy.lambdify([X, Y], e, modules=[_MP_MODULE, "mpmath"])


# --------------------------------------------------------------- numpy reference value

_NP_MODULE = {"heaviside_": lambda v, h0: np.heaviside(v, float(h0))}


def _numpy_values(expr: sympy.Expr, px: np.ndarray, py: np.ndarray) -> np.ndarray:
    """The simulator's view: the numpy-lambdified expression (NaN where it cannot be had)."""
    # sympy's numpy printer rewrites nested Heaviside via solveset, which can fail: call np.heaviside
    e = expr.replace(lambda n: isinstance(n, sympy.Heaviside), lambda n: sympy.Function("heaviside_")(*n.args))
    try:
        f_np = sympy.lambdify([X, Y], e, modules=[_NP_MODULE, "numpy"])
        with np.errstate(all="ignore"):
            return np.broadcast_to(np.asarray(f_np(px, py), dtype=np.float64), px.shape)
    except (OverflowError, ZeroDivisionError, TypeError, ValueError):
        # constant subtrees go through Python's math; some printer output (numpy.select
        # with plain bools for Max of constants) is rejected by numpy
        return np.full(px.shape, np.nan)


# ------------------------------------------------------------------ property test


@settings(max_examples=800, deadline=None, suppress_health_check=[HealthCheck.too_slow,
                                                                 HealthCheck.filter_too_much])
@given(expr=EXPRS, bx=_interval(), by=_interval(), seed=st.integers(0, 2**32 - 1))
def test_enclosure_contains_values(expr: sympy.Expr, bx: tuple[float, float], by: tuple[float, float],
                                   seed: int) -> None:
    f = IntervalFunction([expr], [X, Y])
    lo = np.array([[bx[0]], [by[0]]])
    hi = np.array([[bx[1]], [by[1]]])
    try:
        elo, ehi = f(lo, hi)
    except IntervalDomainError:
        assume(False)  # refusing a box is always allowed; the grammar keeps this rare
    e_lo, e_hi = float(elo[0, 0]), float(ehi[0, 0])
    assert not (math.isnan(e_lo) or math.isnan(e_hi))
    assert e_lo <= e_hi

    rng = np.random.default_rng(seed)
    corners_x = np.array([bx[0], bx[0], bx[1], bx[1], 0.5 * (bx[0] + bx[1])])
    corners_y = np.array([by[0], by[1], by[0], by[1], 0.5 * (by[0] + by[1])])
    px = np.concatenate([corners_x, bx[0] + (bx[1] - bx[0]) * rng.random(59)])
    py = np.concatenate([corners_y, by[0] + (by[1] - by[0]) * rng.random(59)])
    px, py = np.clip(px, bx[0], bx[1]), np.clip(py, by[0], by[1])

    vals = _numpy_values(expr, px, py)
    ok = np.isfinite(vals)
    bad = ok & ((vals < e_lo) | (vals > e_hi))
    assert not bad.any(), (
        f"{expr} over x={bx}, y={by}: enclosure [{e_lo!r}, {e_hi!r}] misses numpy value "
        f"{vals[bad][0]!r} at x={px[bad][0]!r}, y={py[bad][0]!r}"
    )

    try:
        f_mp = _lambdify_mp(expr)
    except (TypeError, ValueError):  # a printer limitation, not ours
        return
    for i in range(12):
        v = _mp_value(f_mp, float(px[i]), float(py[i]))
        if v is not None:
            assert e_lo <= v <= e_hi, (
                f"{expr} over x={bx}, y={by}: enclosure [{e_lo!r}, {e_hi!r}] misses the exact value "
                f"{v} at x={px[i]!r}, y={py[i]!r}"
            )


# ------------------------------------------------- libm primitives vs 50-digit mpmath


_PRIMITIVES = [
    (sympy.sin, mpmath.sin, "trig"), (sympy.cos, mpmath.cos, "trig"), (sympy.tan, mpmath.tan, "trig"),
    (sympy.exp, mpmath.exp, "exp"), (sympy.sinh, mpmath.sinh, "exp"), (sympy.cosh, mpmath.cosh, "exp"),
    (sympy.tanh, mpmath.tanh, "exp"), (sympy.atan, mpmath.atan, "trig"), (sympy.log, mpmath.log, "pos"),
    (sympy.sqrt, mpmath.sqrt, "pos"), (sympy.asin, mpmath.asin, "unit"), (sympy.acos, mpmath.acos, "unit"),
    (lambda e: e ** sympy.Rational(1, 3), mpmath.cbrt, "pos"),
    (lambda e: e**7, lambda v: v**7, "trig"),
]


@pytest.mark.parametrize(("sym_f", "mp_f", "kind"), _PRIMITIVES)
def test_primitives_against_high_precision(sym_f, mp_f, kind: str) -> None:
    """Degenerate boxes at awkward points: the margin must cover the libm's real error."""
    rng = np.random.default_rng(1)
    n = 300
    if kind == "trig":
        k = rng.integers(-2000, 2000, n)
        pts = np.concatenate([k * (np.pi / 2) + rng.choice([0.0, 1e-16, -1e-16, 1e-10], n),
                              rng.uniform(-10, 10, n), rng.uniform(-1e7, 1e7, n)])
    elif kind == "exp":
        pts = np.concatenate([rng.uniform(-700, 700, n), rng.uniform(-1, 1, n), rng.normal(0, 1e-8, n)])
    elif kind == "pos":
        pts = np.concatenate([10 ** rng.uniform(-300, 300, n), 1 + rng.normal(0, 1e-9, n), rng.uniform(0, 5, n)])
    else:
        pts = np.concatenate([rng.uniform(-1, 1, n), [-1.0, 1.0, 0.0], 1 - 10 ** rng.uniform(-16, -1, n)])
    f = IntervalFunction([sym_f(X)], [X])
    elo, ehi = f(pts[None, :], pts[None, :])
    for p, lo_, hi_ in zip(pts, elo[0], ehi[0], strict=True):
        with mpmath.workdps(50):
            v = mp_f(mpmath.mpf(float(p)))
        assert lo_ <= v <= hi_, f"{sym_f(X)} at {p!r}: [{lo_!r}, {hi_!r}] misses {v}"


# ----------------------------------------------------------------------- exactness


def test_sin_over_zero_pi() -> None:
    lo, hi = enclose(sympy.sin(X), {X: (0.0, math.pi)})
    assert hi == 1.0
    assert -1e-12 <= lo <= 0.0


def test_cos_over_more_than_a_period() -> None:
    assert enclose(sympy.cos(X), {X: (0.0, 2 * math.pi + 0.1)}) == (-1.0, 1.0)


def test_cos_extrema_near_multiples() -> None:
    lo, hi = enclose(sympy.cos(X), {X: (3.0, 3.2)})  # contains pi
    assert lo == -1.0 and math.cos(3.0) <= hi <= math.cos(3.0) + 1e-12
    lo, hi = enclose(sympy.sin(X), {X: (math.pi / 2, math.pi / 2)})
    assert hi == 1.0 and lo >= 1.0 - 1e-12
    lo, hi = enclose(sympy.sin(X), {X: (0.1, 1.0)})  # no extremum: endpoints
    assert lo <= math.sin(0.1) <= lo + 1e-12 and hi >= math.sin(1.0) >= hi - 1e-12


def test_square_of_interval_containing_zero() -> None:
    lo, hi = enclose(X**2, {X: (-1.0, 2.0)})
    assert -1e-12 <= lo <= 0.0
    assert 4.0 <= hi <= 4.0 + 1e-12


def test_jacobian_like_entries() -> None:
    box = {Y: (0.0, 2.0), T: (0.0, 10.0)}
    lo, hi = enclose(0.2 * Y * sympy.sin(T**2), box)
    assert lo <= -0.4 <= lo + 1e-12 and hi >= 0.4 >= hi - 1e-12
    assert max(abs(lo), abs(hi)) == pytest.approx(0.4, abs=1e-12)
    lo, hi = enclose(0.4 * Y * T * sympy.cos(T**2), box)
    assert lo <= -8.0 <= lo + 1e-12 and hi >= 8.0 >= hi - 1e-12


def test_piecewise_constant_functions() -> None:
    assert enclose(sympy.Abs(X), {X: (-3.0, 2.0)}) == (0.0, 3.0)
    assert enclose(sympy.Abs(X), {X: (-3.0, -2.0)}) == (2.0, 3.0)
    assert enclose(sympy.Max(X, Y), {X: (-1.0, 1.0), Y: (0.0, 0.5)}) == (0.0, 1.0)
    assert enclose(sympy.Min(X, Y, 0), {X: (-1.0, 1.0), Y: (0.25, 0.5)}) == (-1.0, 0.0)
    assert enclose(sympy.sign(X), {X: (-1.0, 2.0)}) == (-1.0, 1.0)
    assert enclose(sympy.sign(X), {X: (0.5, 2.0)}) == (1.0, 1.0)
    lo, hi = enclose(sympy.sign(X), {X: (0.0, 2.0)})
    assert lo <= 0.0 and hi == 1.0
    assert enclose(sympy.Heaviside(X), {X: (-1.0, 1.0)}) == (0.0, 1.0)
    assert enclose(sympy.Heaviside(X), {X: (-2.0, -1.0)}) == (0.0, 0.0)
    lo, hi = enclose(sympy.Heaviside(X), {X: (0.0, 0.0)})
    assert lo <= 0.5 <= hi
    # the derivatives sympy produces for Abs and Max
    lo, hi = enclose(sympy.diff(sympy.Max(X, 0), X), {X: (-1.0, 1.0)})
    assert lo <= 0.0 and hi >= 1.0
    lo, hi = enclose(sympy.diff(sympy.Abs(X), X), {X: (-1.0, 1.0)})
    assert lo <= -1.0 and hi >= 1.0


def test_unbounded_and_poles() -> None:
    assert enclose(1 / X, {X: (-1.0, 1.0)}) == (-math.inf, math.inf)
    lo, hi = enclose(1 / X, {X: (0.0, 1.0)})
    assert 1.0 - 1e-12 <= lo <= 1.0 and hi == math.inf
    lo, hi = enclose(X**-2, {X: (-1.0, 1.0)})
    assert 1.0 - 1e-12 <= lo <= 1.0 and hi == math.inf
    lo, hi = enclose(X**-3, {X: (-1.0, 0.0)})
    assert lo == -math.inf and -1.0 <= hi <= -1.0 + 1e-12
    assert enclose(sympy.tan(X), {X: (1.0, 2.0)}) == (-math.inf, math.inf)
    lo, hi = enclose(sympy.tan(X), {X: (-1.0, 1.0)})
    assert lo <= math.tan(-1.0) and hi >= math.tan(1.0) and hi - lo <= 2 * math.tan(1.0) + 1e-12
    lo, hi = enclose(sympy.log(X), {X: (0.0, 1.0)})
    assert lo == -math.inf and 0.0 <= hi <= 1e-12


def test_domain_edges_with_rounding_slack() -> None:
    lo, hi = enclose(sympy.sqrt(1 - X**2), {X: (-1.0, 1.0)})
    assert lo == 0.0 and 1.0 <= hi <= 1.0 + 1e-12
    lo, hi = enclose(sympy.asin(sympy.sin(X)), {X: (0.0, 4.0)})
    assert lo <= 0.0 and hi >= math.pi / 2


def test_atan2_and_general_powers() -> None:
    lo, hi = enclose(sympy.atan2(Y, X), {X: (1.0, 2.0), Y: (-1.0, 1.0)})
    assert lo <= -math.pi / 4 <= lo + 1e-12 and hi >= math.pi / 4 >= hi - 1e-12
    lo, hi = enclose(sympy.atan2(Y, X), {X: (-2.0, -1.0), Y: (0.0, 1.0)})  # touches the branch cut
    assert lo <= -math.pi and hi >= math.pi
    lo, hi = enclose(X**Y, {X: (0.5, 2.0), Y: (-1.0, 2.0)})
    assert lo <= 0.25 <= lo + 1e-12 and hi >= 4.0 >= hi - 1e-12
    lo, hi = enclose(X ** sympy.Rational(1, 3), {X: (0.0, 8.0)})
    assert lo == 0.0 and 2.0 <= hi <= 2.0 + 1e-12


def test_constants_are_enclosed() -> None:
    lo, hi = enclose(sympy.pi + sympy.E + sympy.Rational(1, 3) + 0 * X, {X: (0.0, 0.0)})
    with mpmath.workdps(50):
        v = mpmath.pi + mpmath.e + mpmath.mpf(1) / 3
    assert lo < v < hi and hi - lo < 1e-14
    assert enclose(sympy.Integer(3) + 0 * X, {X: (0.0, 0.0)}) == (3.0, 3.0)
    # a Float's 15-digit text (what lambdify prints) is covered, also for big integral values
    for c in [sympy.Float(-2.68811714181610e43), sympy.Float(0.432305991231080, 15)]:
        lo, hi = enclose(c + 0 * X, {X: (0.0, 0.0)})
        assert lo <= float(str(c)) <= hi and lo <= float(c) <= hi
    # beyond the double range: unbounded on the right side, never NaN
    assert enclose(sympy.Float("9.4e9565") + 0 * X, {X: (0.0, 0.0)}) == (np.finfo(float).max, math.inf)
    assert enclose(sympy.Integer(10) ** 400 + 0 * X, {X: (0.0, 0.0)}) == (np.finfo(float).max, math.inf)


def test_piecewise_is_hull_of_branches() -> None:
    lo, hi = enclose(sympy.Piecewise((X, X > 0), (-2 * X, True)), {X: (-1.0, 3.0)})
    assert lo <= -1.0 and hi >= 3.0


# ------------------------------------------------------------------- vectorisation


def test_vectorised_matches_one_at_a_time() -> None:
    exprs = [0.4 * Y * X * sympy.cos(X**2), sympy.tan(X) + 1 / Y, sympy.Max(X, Y) * sympy.exp(-X),
             sympy.sqrt(sympy.Abs(X * Y)), sympy.atan2(Y, X), sympy.Heaviside(X - Y), sympy.Integer(7)]
    f = IntervalFunction(exprs, [X, Y])
    rng = np.random.default_rng(3)
    B = 1000
    lo = rng.uniform(-5, 5, (2, B))
    hi = lo + rng.choice([0.0, 1e-9, 0.3, 2.0, 8.0], (2, B))
    elo, ehi = f(lo, hi)
    assert elo.shape == ehi.shape == (len(exprs), B)
    assert not np.isnan(elo).any() and not np.isnan(ehi).any()
    assert np.all(elo <= ehi)
    for b in range(0, B, 7):
        slo, shi = f(lo[:, b:b + 1], hi[:, b:b + 1])
        # numpy may take a SIMD path for long arrays; allow a last-ulp difference, nothing more
        np.testing.assert_allclose(elo[:, b], slo[:, 0], rtol=1e-14, atol=0)
        np.testing.assert_allclose(ehi[:, b], shi[:, 0], rtol=1e-14, atol=0)


# --------------------------------------------------------------------- error cases


def test_unsupported_function_is_named() -> None:
    with pytest.raises(UnsupportedExpression, match="gamma"):
        IntervalFunction([sympy.gamma(X) + 1], [X])
    with pytest.raises(UnsupportedExpression, match="myfunc"):
        IntervalFunction([sympy.Function("myfunc")(X)], [X])
    with pytest.raises(UnsupportedExpression, match="DiracDelta"):
        IntervalFunction([sympy.diff(sympy.Heaviside(X), X)], [X])
    with pytest.raises(UnsupportedExpression):
        IntervalFunction([X + sympy.oo], [X])
    with pytest.raises(UnsupportedExpression):
        IntervalFunction([X + sympy.I], [X])


def test_unknown_free_symbol() -> None:
    with pytest.raises(ValueError, match="y") as info:
        IntervalFunction([X + Y], [X])
    assert not isinstance(info.value, UnsupportedExpression)
    with pytest.raises(ValueError, match="y"):
        enclose(X * Y, {X: (0.0, 1.0)})


def test_domain_errors_name_expression() -> None:
    with pytest.raises(IntervalDomainError, match="log"):
        enclose(sympy.log(X), {X: (-1.0, 1.0)})
    with pytest.raises(ValueError, match="sqrt"):
        enclose(sympy.sqrt(X), {X: (-2.0, -1.0)})
    with pytest.raises(ValueError, match="asin"):
        enclose(sympy.asin(X), {X: (0.0, 1.5)})


def test_bad_boxes_rejected() -> None:
    f = IntervalFunction([X + Y], [X, Y])
    with pytest.raises(ValueError, match="lo > hi"):
        f(np.array([[1.0], [0.0]]), np.array([[0.0], [0.0]]))
    with pytest.raises(ValueError, match="shape"):
        f(np.zeros((3, 1)), np.zeros((3, 1)))
    with pytest.raises(ValueError, match="finite"):
        f(np.array([[np.nan], [0.0]]), np.array([[0.0], [0.0]]))
