"""Sound interval enclosures of sympy expressions, vectorised over many boxes.

Why this exists: a "verified" verdict rests on bounds of Jacobian entries over
state/input boxes, so an enclosure may be too wide but must never be too narrow.
Every float operation is therefore rounded outward (``nextafter``), libm results
get an extra relative margin, and anything we cannot bound soundly is refused
(:class:`UnsupportedExpression`) instead of being guessed.

An expression is compiled once into a flat op list (shared subexpressions are
evaluated once); evaluation then works on arrays of shape ``(B,)`` per node, so
thousands of boxes from a bisection cost one pass.

Invariants kept by every op (so ``inf - inf`` and ``0 * inf`` never make NaN
unnoticed): ``lo <= hi``, ``lo < +inf``, ``hi > -inf``, no NaN. ``-inf``/``+inf``
endpoints mean "unbounded" (for example ``1/x`` with 0 in the box).
"""

from __future__ import annotations

import copy
from collections.abc import Callable, Mapping, Sequence
from fractions import Fraction
from functools import partial

import numpy as np
import sympy
from mpmath.libmp import prec_to_dps
from numpy.typing import NDArray

from .errors import ProblemError

__all__ = [
    "DOMAIN_SLACK",
    "IntervalDomainError",
    "IntervalFunction",
    "UnsupportedExpression",
    "describe_box",
    "enclose",
    "widened_domain_error",
]

Array = NDArray[np.float64]
Interval = tuple[Array, Array]
_Handler = Callable[..., Interval]

#: Relative margin added to libm results. numpy/glibc are within ~1 ulp; 1e-14 is
#: ~45 ulps, so a slightly worse libm on another machine still stays sound.
_TRANSC_REL = 1e-14
#: Absolute margin for libm results, covering errors in the subnormal range.
_TRANSC_ABS = 1e-300
#: How far (absolute, plus the same relative to the endpoint) an argument
#: enclosure may poke outside a function's domain and still be clipped back. Such
#: overshoot comes from outward rounding (``sqrt(1 - x**2)`` at ``x = 1``); clipping
#: is sound because points outside the domain have no value to enclose. Beyond it
#: the box is reported as invalid (:class:`IntervalDomainError`).
DOMAIN_SLACK = 1e-10

_TWO_PI = 2.0 * np.pi
_HALF_PI_HI = float(np.nextafter(np.pi / 2.0, np.inf))  # > true pi/2
_PI_HI = float(np.nextafter(np.pi, np.inf))  # > true pi


class UnsupportedExpression(ProblemError):
    """Raised at compile time for a node we cannot enclose soundly (names the node).

    A ProblemError (hence one line and exit 2 in the CLI): the expression, not the engine, needs a change.
    """


def _fmt(v: float) -> str:
    """A bound for a message: short, and -1.0 reads as -1."""
    return f"{float(v):.6g}"


def describe_box(box: Mapping[str, tuple[float, float]]) -> str:
    """``x1 ∈ [-1, 1], u ∈ [0, 0.1]``: the variables of a box, for a message."""
    return ", ".join(f"{name} ∈ [{_fmt(lo)}, {_fmt(hi)}]" for name, (lo, hi) in box.items())


class IntervalDomainError(ProblemError):
    """A box leaves a function's domain (log of <= 0, sqrt of < 0, ...): the box is invalid.

    The fields say what a caller needs to phrase one line: ``expr`` (the function node, as
    text), ``reason`` ("argument may be negative"), ``argument`` and ``arg_range`` (its
    enclosure), ``domain``, ``index`` (which of the evaluated boxes), ``box`` (the variables
    the argument depends on and their ranges in that box; filled by IntervalFunction),
    and, set by whoever evaluated it, ``where`` ("dynamics x2") and ``over`` ("the state
    box X"). Pickles like any exception (the fields travel in ``__dict__``).
    """

    def __init__(self, reason: str, expr: str = "", argument: str = "", arg_range: tuple[float, float] = (np.nan, np.nan),
                 domain: str = "", index: int = 0) -> None:
        super().__init__(reason)
        self.reason = reason
        self.expr = expr
        self.argument = argument
        self.arg_range = (float(arg_range[0]), float(arg_range[1]))
        self.domain = domain
        self.index = index
        self.box: dict[str, tuple[float, float]] = {}
        self.where = ""
        self.over = ""
        self.note = ""
        self.over_word = "over"

    def located(self, where: str = "", over: str = "", note: str = "") -> IntervalDomainError:
        """The same error told where it happened (``where``) and over which box (``over``)."""
        out = copy.copy(self)
        out.box = dict(self.box)
        out.where, out.over, out.note = where or self.where, over or self.over, note or self.note
        return out

    def __str__(self) -> str:
        head = f"{self.where}: " if self.where else ""
        text = f"{head}{self.expr}: {self.reason}" if self.expr else f"{head}{self.reason}"
        if self.over:
            text += f" {self.over_word} {self.over}"
            if self.box:
                text += f" ({describe_box(self.box)})"
        else:
            lo, hi = self.arg_range
            text += (f": {self.argument} ranges over [{lo!r}, {hi!r}] in box {self.index}"
                     + (f" ({describe_box(self.box)})" if self.box else "")
                     + f", outside the domain {self.domain}; the box is invalid for this expression"
                     " (or its enclosure is too coarse: split the box)")
        return text + (f"{self.note}" if self.note else "")


def widened_domain_error(exc: IntervalDomainError, widened: str = "the widened box", base: str = "the state box X",
                         base_box: Mapping[str, tuple[float, float]] | None = None,
                         hint: str = "shrink X or the initial set, or use a smaller ε, so that the widened box stays "
                                     "inside the domain") -> IntervalDomainError:
    """The error for a domain problem that lies only in a box wider than X (σ-widening, reached box).

    ``exc`` is what IntervalFunction raised over the wider box (located or not); callers
    re-raise the result, e.g. ``dynamics x2: sqrt(x1): argument may be negative only over the
    widened box (x1 ∈ [-0.1, 1.1]), not over the state box X (x1 ∈ [0, 1]): shrink X ...``.
    ``base_box`` (name -> (lo, hi)) shows X's ranges of the same variables.
    """
    out = exc.located(over=widened)
    out.over_word = "only over"
    note = f", not over {base}"
    if base_box:
        shown = {k: v for k, v in base_box.items() if k in exc.box} or dict(base_box)
        note += f" ({describe_box(shown)})"
    out.note = note + (f": {hint}" if hint else "")
    return out


# --------------------------------------------------------------------------- rounding


def _dn(v: Array) -> Array:
    """Round down one ulp: covers the half-ulp error of one IEEE operation."""
    return np.nextafter(v, -np.inf)


def _up(v: Array) -> Array:
    """Round up one ulp: covers the half-ulp error of one IEEE operation."""
    return np.nextafter(v, np.inf)


def _dn_t(v: Array) -> Array:
    """Lower bound for a libm result (not correctly rounded): relative margin, then one ulp."""
    margin = np.abs(v) * _TRANSC_REL + _TRANSC_ABS
    return np.nextafter(np.where(np.isfinite(v), v - margin, v), -np.inf)


def _up_t(v: Array) -> Array:
    """Upper bound for a libm result (not correctly rounded): relative margin, then one ulp."""
    margin = np.abs(v) * _TRANSC_REL + _TRANSC_ABS
    return np.nextafter(np.where(np.isfinite(v), v + margin, v), np.inf)


def _fix_nan(p: Array) -> Array:
    """``0 * inf`` in an endpoint product means ``0 * (unbounded finite value)``, i.e. 0."""
    return np.where(np.isnan(p), 0.0, p)


def _abs_iv(x: Interval) -> Interval:
    """Exact [min |x|, max |x|] over the interval (used by even functions)."""
    a, b = x
    mig = np.where(a >= 0, a, np.where(b <= 0, -b, 0.0))
    mag = np.maximum(-a, b)
    return mig, mag


def _check_domain(expr: sympy.Basic, x: Interval, bad: NDArray[np.bool_], domain: str, reason: str) -> None:
    """Refuse a box whose argument enclosure leaves the domain: the user's box is invalid."""
    if np.any(bad):
        k = int(np.argmax(bad))
        raise IntervalDomainError(reason, expr=sympy.sstr(expr), argument=sympy.sstr(expr.args[0]),
                                  arg_range=(float(x[0][k]), float(x[1][k])), domain=domain, index=k)


def _slack(v: Array) -> Array:
    """Allowed domain overshoot at an endpoint (see DOMAIN_SLACK)."""
    return DOMAIN_SLACK * (1.0 + np.abs(v))


# ------------------------------------------------------------------------ arithmetic


def _add(_: sympy.Basic, *xs: Interval) -> Interval:
    """n-ary sum; lo+lo never meets +inf by the invariants, so no NaN.

    A float sum that is exactly 0 is exact (x + y == 0 only when y == -x), so it is
    not widened: that keeps, e.g., 1/(x - c) at x = c one-sided.
    """
    lo, hi = xs[0]
    for a, b in xs[1:]:
        s_lo, s_hi = lo + a, hi + b
        lo = np.where(s_lo == 0, s_lo, _dn(s_lo))
        hi = np.where(s_hi == 0, s_hi, _up(s_hi))
    return lo, hi


def _mul2(x: Interval, y: Interval) -> Interval:
    """Interval product via the four endpoint products.

    A product with an exactly-zero factor is exact (0 * inf counts as 0), so only the
    others are widened: keeps [0, 1] * [0, 1] at [0, 1+] instead of [-tiny, 1+].
    """
    a, b = x
    c, d = y
    za, zb, zc, zd = a == 0, b == 0, c == 0, d == 0
    lows, highs = [], []
    for p, exact in ((a * c, za | zc), (a * d, za | zd), (b * c, zb | zc), (b * d, zb | zd)):
        p = _fix_nan(p)
        lows.append(np.where(exact, 0.0, _dn(p)))
        highs.append(np.where(exact, 0.0, _up(p)))
    return np.minimum.reduce(lows), np.maximum.reduce(highs)


def _mul(_: sympy.Basic, *xs: Interval) -> Interval:
    """n-ary product, folded pairwise."""
    acc = xs[0]
    for x in xs[1:]:
        acc = _mul2(acc, x)
    return acc


def _ipow_nonneg(base: Array, n: int, down: bool) -> Array:
    """base**n for base >= 0 by squaring with directed rounding (relies on IEEE ops only)."""
    rnd = _dn if down else _up
    result = np.ones_like(base)
    sq = base
    first = True
    while n:
        if n & 1:
            result = sq.copy() if first else rnd(result * sq)
            first = False
        n >>= 1
        if n:
            sq = rnd(sq * sq)
            if down:
                sq = np.maximum(sq, 0.0)
    if down:
        result = np.maximum(result, 0.0)  # the true power of a base >= 0 is >= 0
    return np.where(base == 0, 0.0, result)  # 0**n is exactly 0 (n >= 1)


def _recip(x: Interval) -> Interval:
    """1/x; unbounded sides where 0 is in the interval."""
    a, b = x
    lo_ok = (b < 0) | ((a >= 0) & (b > 0))
    hi_ok = (a > 0) | ((b <= 0) & (a < 0))
    lo = np.where(lo_ok, _dn(1.0 / b), -np.inf)
    hi = np.where(hi_ok, _up(1.0 / a), np.inf)
    lo = np.where(a > 0, np.maximum(lo, 0.0), lo)
    hi = np.where(b < 0, np.minimum(hi, 0.0), hi)
    return lo, hi


def _pow_int(n: int, _: sympy.Basic, x: Interval) -> Interval:
    """x**n for an integer n: even/odd monotonicity, reciprocal for n < 0."""
    if n == 0:
        return np.ones_like(x[0]), np.ones_like(x[0])
    m = abs(n)
    a, b = x
    if m % 2 == 0:
        mig, mag = _abs_iv(x)
        r = (_ipow_nonneg(mig, m, True), _ipow_nonneg(mag, m, False))
    else:
        lo = np.where(a >= 0, _ipow_nonneg(np.abs(a), m, True), -_ipow_nonneg(np.abs(a), m, False))
        hi = np.where(b >= 0, _ipow_nonneg(np.abs(b), m, False), -_ipow_nonneg(np.abs(b), m, True))
        r = (lo, hi)
    return _recip(r) if n < 0 else r


def _sqrt(expr: sympy.Basic, x: Interval) -> Interval:
    """sqrt is correctly rounded by IEEE, so one ulp is enough."""
    a, b = x
    _check_domain(expr, x, a < -_slack(a), "[0, inf)", "argument may be negative")
    lo = np.maximum(_dn(np.sqrt(np.maximum(a, 0.0))), 0.0)
    hi = _up(np.sqrt(np.maximum(b, 0.0)))
    return lo, hi


def _pow_real(expr: sympy.Basic, x: Interval, e: Interval) -> Interval:
    """x**e for a base >= 0: monotone in x and in e separately, so extremes lie at corners."""
    a, b = x
    _check_domain(expr, x, a < -_slack(a), "[0, inf) (non-integer exponent)",
                  "base may be negative (a non-integer power needs a base >= 0)")
    a = np.maximum(a, 0.0)
    b = np.maximum(b, 0.0)
    c, d = e
    p = [np.power(a, c), np.power(a, d), np.power(b, c), np.power(b, d)]
    if any(np.isnan(q).any() for q in p):  # not expected for base >= 0; stay sound anyway
        p = [np.where(np.isnan(q), -np.inf, q) for q in p] + [np.where(np.isnan(q), np.inf, q) for q in p]
    lo = np.minimum.reduce(p)
    hi = np.maximum.reduce(p)
    return np.maximum(_dn_t(lo), 0.0), _up_t(hi)


# --------------------------------------------------------------------- transcendental


def _hits(a: Array, b: Array, offset: float, period: float) -> NDArray[np.bool_]:
    """Conservatively: does [a, b] contain offset + k*period for some integer k?

    The test is widened by far more than its rounding error, so it may say yes
    wrongly (harmless: the enclosure gets wider) but never misses an extremum.
    """
    ta = (a - offset) / period
    tb = (b - offset) / period
    ta = ta - 1e-12 * (np.abs(ta) + 1.0)
    tb = tb + 1e-12 * (np.abs(tb) + 1.0)
    return np.ceil(ta) <= np.floor(tb)


def _sincos(func: Callable[[Array], Array], max_at: float, min_at: float, x: Interval) -> Interval:
    """sin/cos: endpoint values, plus +-1 where the interval may contain an extremum."""
    a, b = x
    fa, fb = func(a), func(b)
    lo = _dn_t(np.minimum(fa, fb))
    hi = _up_t(np.maximum(fa, fb))
    full = ~np.isfinite(a) | ~np.isfinite(b) | (b - a >= _TWO_PI)
    hi = np.where(full | _hits(a, b, max_at, _TWO_PI), 1.0, hi)
    lo = np.where(full | _hits(a, b, min_at, _TWO_PI), -1.0, lo)
    return np.clip(lo, -1.0, 1.0), np.clip(hi, -1.0, 1.0)


def _sin(_: sympy.Basic, x: Interval) -> Interval:
    """sin: max at pi/2 + 2k pi, min at -pi/2 + 2k pi."""
    return _sincos(np.sin, np.pi / 2.0, -np.pi / 2.0, x)


def _cos(_: sympy.Basic, x: Interval) -> Interval:
    """cos: max at 2k pi, min at pi + 2k pi."""
    return _sincos(np.cos, 0.0, np.pi, x)


def _tan(_: sympy.Basic, x: Interval) -> Interval:
    """tan is increasing between poles; an interval that may hold a pole is unbounded."""
    a, b = x
    full = ~np.isfinite(a) | ~np.isfinite(b) | (b - a >= np.pi) | _hits(a, b, np.pi / 2.0, np.pi)
    lo = np.where(full, -np.inf, _dn_t(np.tan(a)))
    hi = np.where(full, np.inf, _up_t(np.tan(b)))
    return lo, hi


def _exp(_: sympy.Basic, x: Interval) -> Interval:
    """exp: increasing, positive."""
    return np.maximum(_dn_t(np.exp(x[0])), 0.0), _up_t(np.exp(x[1]))


def _log(expr: sympy.Basic, x: Interval) -> Interval:
    """log: increasing; -inf where the interval reaches 0 (within rounding slack)."""
    a, b = x
    _check_domain(expr, x, (a < -_slack(a)) | (b <= 0), "(0, inf)", "argument may be <= 0")
    lo = np.where(a > 0, _dn_t(np.log(np.where(a > 0, a, 1.0))), -np.inf)
    return lo, _up_t(np.log(b))


def _tanh(_: sympy.Basic, x: Interval) -> Interval:
    """tanh: increasing, within [-1, 1]."""
    return np.maximum(_dn_t(np.tanh(x[0])), -1.0), np.minimum(_up_t(np.tanh(x[1])), 1.0)


def _atan(_: sympy.Basic, x: Interval) -> Interval:
    """atan: increasing, within [-pi/2, pi/2]."""
    lo = np.maximum(_dn_t(np.arctan(x[0])), -_HALF_PI_HI)
    return lo, np.minimum(_up_t(np.arctan(x[1])), _HALF_PI_HI)


def _sinh(_: sympy.Basic, x: Interval) -> Interval:
    """sinh: increasing."""
    return _dn_t(np.sinh(x[0])), _up_t(np.sinh(x[1]))


def _cosh(_: sympy.Basic, x: Interval) -> Interval:
    """cosh: even, minimum 1 at 0."""
    mig, mag = _abs_iv(x)
    return np.maximum(_dn_t(np.cosh(mig)), 1.0), _up_t(np.cosh(mag))


def _asin(expr: sympy.Basic, x: Interval) -> Interval:
    """asin on [-1, 1]: increasing."""
    a, b = x
    _check_domain(expr, x, (a < -1.0 - _slack(a)) | (b > 1.0 + _slack(b)), "[-1, 1]", "argument may leave [-1, 1]")
    a, b = np.clip(a, -1.0, 1.0), np.clip(b, -1.0, 1.0)
    lo = np.maximum(_dn_t(np.arcsin(a)), -_HALF_PI_HI)
    return lo, np.minimum(_up_t(np.arcsin(b)), _HALF_PI_HI)


def _acos(expr: sympy.Basic, x: Interval) -> Interval:
    """acos on [-1, 1]: decreasing."""
    a, b = x
    _check_domain(expr, x, (a < -1.0 - _slack(a)) | (b > 1.0 + _slack(b)), "[-1, 1]", "argument may leave [-1, 1]")
    a, b = np.clip(a, -1.0, 1.0), np.clip(b, -1.0, 1.0)
    return np.maximum(_dn_t(np.arccos(b)), 0.0), np.minimum(_up_t(np.arccos(a)), _PI_HI)


def _atan2(_: sympy.Basic, y: Interval, x: Interval) -> Interval:
    """atan2(y, x): on a box that avoids the origin and the branch cut {x < 0, y = 0}
    the angle is continuous and its extremes lie at corners; otherwise [-pi, pi]
    (numpy gives -pi at y = -0.0, so a box touching the cut needs the whole range)."""
    c, d = y
    a, b = x
    full = ((a <= 0) & (b >= 0) & (c <= 0) & (d >= 0)) | ((a < 0) & (c <= 0) & (d >= 0))
    full |= ~(np.isfinite(a) & np.isfinite(b) & np.isfinite(c) & np.isfinite(d))
    p = [np.arctan2(c, a), np.arctan2(c, b), np.arctan2(d, a), np.arctan2(d, b)]
    lo = np.maximum(_dn_t(np.minimum.reduce(p)), -_PI_HI)
    hi = np.minimum(_up_t(np.maximum.reduce(p)), _PI_HI)
    return np.where(full, -_PI_HI, lo), np.where(full, _PI_HI, hi)


# --------------------------------------------------------------- piecewise constant


def _absf(_: sympy.Basic, x: Interval) -> Interval:
    """|x| (exact, no rounding)."""
    return _abs_iv(x)


def _sign(_: sympy.Basic, x: Interval) -> Interval:
    """sign is non-decreasing, so [sign(lo), sign(hi)] is exact."""
    return np.sign(x[0]), np.sign(x[1])


def _heaviside(h0: tuple[float, float], _: sympy.Basic, x: Interval) -> Interval:
    """Heaviside(x, H0): the values 0 (x<0), H0 (x=0), 1 (x>0) that the interval attains."""
    a, b = x
    neg, pos, zero = a < 0, b > 0, (a <= 0) & (b >= 0)
    lo = np.minimum.reduce([np.where(neg, 0.0, np.inf), np.where(pos, 1.0, np.inf), np.where(zero, h0[0], np.inf)])
    hi = np.maximum.reduce([np.where(neg, 0.0, -np.inf), np.where(pos, 1.0, -np.inf), np.where(zero, h0[1], -np.inf)])
    return lo, hi


def _floor(_: sympy.Basic, x: Interval) -> Interval:
    """floor: non-decreasing and exact."""
    return np.floor(x[0]), np.floor(x[1])


def _ceiling(_: sympy.Basic, x: Interval) -> Interval:
    """ceiling: non-decreasing and exact."""
    return np.ceil(x[0]), np.ceil(x[1])


def _max(_: sympy.Basic, *xs: Interval) -> Interval:
    """Max is monotone in every argument: elementwise on endpoints."""
    return np.maximum.reduce([x[0] for x in xs]), np.maximum.reduce([x[1] for x in xs])


def _min(_: sympy.Basic, *xs: Interval) -> Interval:
    """Min is monotone in every argument: elementwise on endpoints."""
    return np.minimum.reduce([x[0] for x in xs]), np.minimum.reduce([x[1] for x in xs])


def _hull(_: sympy.Basic, *xs: Interval) -> Interval:
    """Piecewise: the hull of all branches, ignoring conditions (coarse but sound)."""
    return np.minimum.reduce([x[0] for x in xs]), np.maximum.reduce([x[1] for x in xs])


_UNARY: dict[type, _Handler] = {
    sympy.sin: _sin,
    sympy.cos: _cos,
    sympy.tan: _tan,
    sympy.exp: _exp,
    sympy.log: _log,
    sympy.tanh: _tanh,
    sympy.atan: _atan,
    sympy.sinh: _sinh,
    sympy.cosh: _cosh,
    sympy.asin: _asin,
    sympy.acos: _acos,
    sympy.Abs: _absf,
    sympy.sign: _sign,
    sympy.floor: _floor,
    sympy.ceiling: _ceiling,
}

_NARY: dict[type, _Handler] = {
    sympy.Add: _add,
    sympy.Mul: _mul,
    sympy.Max: _max,
    sympy.Min: _min,
    sympy.atan2: _atan2,
}

_HINT_COMPLEX = (sympy.re, sympy.im, sympy.Derivative, sympy.arg, sympy.conjugate)


# ------------------------------------------------------------------------ constants


def _rational_iv(q: Fraction) -> tuple[float, float]:
    """Tightest float interval around an exact rational (degenerate when representable)."""
    try:
        v = float(q)  # Fraction -> float is correctly rounded
    except OverflowError:
        v = np.inf if q > 0 else -np.inf
    if np.isfinite(v) and Fraction(v) == q:
        return v, v
    return float(np.nextafter(v, -np.inf)), float(np.nextafter(v, np.inf))


def _const_iv(expr: sympy.Basic) -> tuple[float, float]:
    """Enclosure of a numeric atom: exact when representable, else one ulp either side."""
    if isinstance(expr, sympy.Rational):  # includes Integer
        return _rational_iv(Fraction(int(expr.p), int(expr.q)))
    if isinstance(expr, sympy.Float):
        v = float(expr)
        if not np.isfinite(v):  # beyond the double range (sympy Floats have huge exponents)
            big = float(np.finfo(np.float64).max)
            return (big, np.inf) if v > 0 else (-np.inf, -big)
        # Small integers print exactly; anything else may not (see below).
        if v == int(v) and abs(v) <= 2.0**49 and sympy.Rational(expr) == sympy.Integer(int(v)):
            return v, v
        # A Float stands for its decimal text too: sympy prints (and lambdify, hence the
        # simulator, re-parses) it with only prec_to_dps(prec) digits, e.g. 15 for a
        # double, which is off by up to 5e-15 relative; cover that as well as one ulp.
        rel = 10.0 ** (1 - prec_to_dps(expr._prec))
        return float(_dn(np.float64(v - abs(v) * rel))), float(_up(np.float64(v + abs(v) * rel)))
    if isinstance(expr, sympy.NumberSymbol):
        v = float(expr.evalf(30))
        return float(np.nextafter(v, -np.inf)), float(np.nextafter(v, np.inf))
    raise UnsupportedExpression(f"unsupported constant {expr} ({type(expr).__name__}): not a finite real number")


def constant_interval(expr: sympy.Basic) -> tuple[float, float]:
    """A float interval around a numeric sympy atom (the decimal a Float prints as, too); raises
    UnsupportedExpression for anything but a finite real number."""
    return _const_iv(expr)


def _exact_float(expr: sympy.Basic) -> float | None:
    """The float value of an exponent when it is exactly representable, else None."""
    if isinstance(expr, (sympy.Rational, sympy.Float)):
        lo, hi = _const_iv(expr)
        if lo == hi:
            return lo
    return None


# ------------------------------------------------------------------------- compiler


class IntervalFunction:
    """Compiled interval evaluator for a list of sympy expressions over given symbols.

    Compiling once and evaluating many boxes at once is what bisection needs:
    ``f(lo, hi)`` with ``lo, hi`` of shape ``(len(symbols), B)`` returns
    ``(elo, ehi)`` of shape ``(len(exprs), B)`` such that every expression's value
    at every point of box ``b`` lies in ``[elo[k, b], ehi[k, b]]``.
    """

    def __init__(self, exprs: Sequence[sympy.Expr], symbols: Sequence[sympy.Symbol]) -> None:
        self.exprs: list[sympy.Basic] = [sympy.sympify(e, strict=True) for e in exprs]
        self.symbols: list[sympy.Symbol] = list(symbols)
        for s in self.symbols:
            if not isinstance(s, sympy.Symbol):
                raise TypeError(f"symbols must be sympy Symbols, got {s!r}")
        if len(set(self.symbols)) != len(self.symbols):
            raise ValueError(f"duplicate symbols in {self.symbols}")
        known = set(self.symbols)
        unknown: set[sympy.Basic] = set()
        for e in self.exprs:
            unknown |= e.free_symbols - known
        if unknown:
            names = ", ".join(sorted(str(s) for s in unknown))
            raise ValueError(f"free symbols not in `symbols`: {names}")
        self._sym_index = {s: i for i, s in enumerate(self.symbols)}
        # node kinds: ("sym", index) | ("const", lo, hi) | ("op", handler, expr, arg ids)
        self._nodes: list[tuple] = []
        self._memo: dict[sympy.Basic, int] = {}
        self._out = [self._compile(e) for e in self.exprs]
        del self._memo
        # free intermediate arrays after their last use: memory stays ~ live nodes x B
        last: dict[int, int] = {}
        for i, node in enumerate(self._nodes):
            if node[0] == "op":
                for j in node[3]:
                    last[j] = i
        keep = set(self._out)
        self._free_after: list[list[int]] = [[] for _ in self._nodes]
        for j, i in last.items():
            if j not in keep:
                self._free_after[i].append(j)

    # -- compilation

    def _emit(self, expr: sympy.Basic, node: tuple) -> int:
        """Append a node; memoised so a shared subexpression is evaluated once."""
        self._nodes.append(node)
        self._memo[expr] = len(self._nodes) - 1
        return self._memo[expr]

    def _op(self, expr: sympy.Basic, handler: _Handler, args: Sequence[sympy.Basic]) -> int:
        """Compile the arguments first (post-order), then the op that combines them."""
        ids = tuple(self._compile(a) for a in args)
        return self._emit(expr, ("op", handler, expr, ids))

    def _compile(self, expr: sympy.Basic) -> int:
        """Post-order walk with memoisation; refuses unsupported nodes here, not at call time."""
        if expr in self._memo:
            return self._memo[expr]
        if isinstance(expr, sympy.Symbol):
            return self._emit(expr, ("sym", self._sym_index[expr]))
        if expr.is_Number or isinstance(expr, sympy.NumberSymbol):
            lo, hi = _const_iv(expr)
            return self._emit(expr, ("const", lo, hi))
        func = expr.func
        if func is sympy.Pow:
            return self._compile_pow(expr)
        if func in _UNARY and len(expr.args) == 1:
            return self._op(expr, _UNARY[func], expr.args)
        if func in _NARY:
            return self._op(expr, _NARY[func], expr.args)
        if func is sympy.Heaviside:
            h0 = expr.args[1] if len(expr.args) > 1 else sympy.Rational(1, 2)
            if not (h0.is_Number and h0.is_finite and h0.is_real):
                raise UnsupportedExpression(f"unsupported Heaviside value at 0 in {expr}: {h0}")
            return self._op(expr, partial(_heaviside, _const_iv(h0)), expr.args[:1])
        if func is sympy.Piecewise:
            return self._op(expr, _hull, [pair.expr for pair in expr.args])
        name = getattr(func, "__name__", type(expr).__name__)
        hint = ""
        if isinstance(expr, _HINT_COMPLEX):
            hint = " (declare symbols real=True so that sympy does not produce complex parts)"
        raise UnsupportedExpression(f"unsupported function or node '{name}' in {sympy.sstr(expr)}{hint}")

    def _compile_pow(self, expr: sympy.Basic) -> int:
        """Integer exponents use even/odd rules (negative bases allowed); others need base >= 0."""
        base, ex = expr.args
        e = _exact_float(ex) if ex.is_Number else None
        if e is not None and np.isfinite(e) and e == int(e) and abs(e) < 2**53:
            return self._op(expr, partial(_pow_int, int(e)), [base])
        if e == 0.5:
            return self._op(expr, _sqrt, [base])
        return self._op(expr, _pow_real, [base, ex])

    @property
    def program(self) -> tuple[tuple[tuple, ...], tuple[int, ...]]:
        """The compiled op list and the output node ids (read-only; for code generators such as reach's)."""
        return tuple(self._nodes), tuple(self._out)

    # -- evaluation

    def _box_of(self, arg: sympy.Basic, lo: np.ndarray, hi: np.ndarray, k: int) -> dict[str, tuple[float, float]]:
        """The variables ``arg`` depends on and their ranges in box ``k`` (for a domain error's message)."""
        free = arg.free_symbols
        return {str(s): (float(lo[i, k]), float(hi[i, k])) for i, s in enumerate(self.symbols) if s in free}

    def __call__(self, lo: np.ndarray, hi: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Enclose every expression over every box (columns of ``lo``/``hi``)."""
        lo = np.asarray(lo, dtype=np.float64)
        hi = np.asarray(hi, dtype=np.float64)
        n = len(self.symbols)
        if lo.ndim != 2 or lo.shape != hi.shape or lo.shape[0] != n:
            raise ValueError(f"lo and hi must both have shape ({n}, B), got {lo.shape} and {hi.shape}")
        if not (np.all(np.isfinite(lo)) and np.all(np.isfinite(hi))):
            raise ValueError("box bounds must be finite")
        if np.any(lo > hi):
            i, b = np.argwhere(lo > hi)[0]
            raise ValueError(f"box {b}: lo > hi for {self.symbols[i]} ({lo[i, b]!r} > {hi[i, b]!r})")
        nb = lo.shape[1]
        vals: list[Interval | None] = [None] * len(self._nodes)
        with np.errstate(all="ignore"):
            for i, node in enumerate(self._nodes):
                if node[0] == "sym":
                    vals[i] = (lo[node[1]], hi[node[1]])
                elif node[0] == "const":
                    vals[i] = (np.full(nb, node[1]), np.full(nb, node[2]))
                else:
                    _, handler, expr, ids = node
                    try:
                        r_lo, r_hi = handler(expr, *(vals[j] for j in ids))
                    except IntervalDomainError as exc:
                        exc.box = self._box_of(expr.args[0] if expr.args else expr, lo, hi, exc.index)
                        raise
                    bad = np.isnan(r_lo) | np.isnan(r_hi)
                    if bad.any():  # never expected; fall back to "anything" rather than NaN
                        r_lo, r_hi = np.where(bad, -np.inf, r_lo), np.where(bad, np.inf, r_hi)
                    vals[i] = (np.broadcast_to(r_lo, (nb,)), np.broadcast_to(r_hi, (nb,)))
                    for j in self._free_after[i]:
                        vals[j] = None
        elo = np.empty((len(self._out), nb))
        ehi = np.empty((len(self._out), nb))
        for k, j in enumerate(self._out):
            v = vals[j]
            assert v is not None
            elo[k], ehi[k] = v
        return elo, ehi


def enclose(expr: sympy.Expr, box: Mapping[sympy.Symbol, tuple[float, float]]) -> tuple[float, float]:
    """Convenience: one expression over one box (symbols not in ``box`` are an error)."""
    symbols = list(box)
    f = IntervalFunction([expr], symbols)
    lo = np.array([[float(box[s][0])] for s in symbols], dtype=np.float64).reshape(len(symbols), 1)
    hi = np.array([[float(box[s][1])] for s in symbols], dtype=np.float64).reshape(len(symbols), 1)
    elo, ehi = f(lo, hi)
    return float(elo[0, 0]), float(ehi[0, 0])
