"""The interval evaluators of core/interval.py, generated once per expression list as plain Python
float code: the same ops, the same outward rounding (``math.nextafter`` where interval.py uses
``np.nextafter``, the same libm margins), for the few boxes (columns) that reach evaluates at a time.

Why: reach evaluates f, its Jacobian and its Hessians over one box per step; interval.py's numpy
evaluation then spends 70–80 % of the run in per-node array overhead on arrays of length one.
Python floats are IEEE binary64 with the same rounding as numpy's, so each op here computes the
same float results as interval.py's handler (up to libm's own last-bit differences, which the
relative margin of interval.py covers). Anything this module cannot mirror (a node kind it does
not know, a domain error, an overflow, a NaN) falls back to the numpy evaluator for the whole call,
which also phrases the error.

The same op list also runs compiled (reach/jit.py: a numba interpreter of it, the same operations and
roundings, bit for bit), once the process has spent long enough here for that to pay (jit.Switch);
FastIntervalFunction dispatches between the two, with the same results either way.
"""

from __future__ import annotations

import math
import time
from collections.abc import Callable

import numpy as np

from .. import interval as iv
from ..interval import IntervalFunction
from . import jit

#: more columns than this: the numpy evaluator (vectorised) is the faster one
MAX_COLUMNS = 8

_nx = math.nextafter
NINF = -math.inf
PINF = math.inf
_REL = iv._TRANSC_REL
_ABS = iv._TRANSC_ABS
_SLACK = iv.DOMAIN_SLACK
_TWO_PI = iv._TWO_PI
_HALF_PI_HI = iv._HALF_PI_HI
_PI_HI = iv._PI_HI
_isfinite = math.isfinite


class _Fallback(Exception):
    """This call needs interval.py's evaluator (domain error to phrase, NaN, overflow)."""


# ------------------------------------------------------------------ float mirrors of interval.py's ops


def _dnt(v: float) -> float:
    """interval._dn_t: libm result, relative margin, then one ulp down."""
    if _isfinite(v):
        return _nx(v - (abs(v) * _REL + _ABS), NINF)
    return _nx(v, NINF)


def _upt(v: float) -> float:
    """interval._up_t."""
    if _isfinite(v):
        return _nx(v + (abs(v) * _REL + _ABS), PINF)
    return _nx(v, PINF)


def _mul(a: float, b: float, c: float, d: float) -> tuple[float, float]:
    """interval._mul2: four endpoint products, exact when a factor is exactly 0 (no 0·inf NaN)."""
    lows: list[float] = []
    highs: list[float] = []
    for x, y in ((a, c), (a, d), (b, c), (b, d)):  # the order of interval._mul2 (min/max see the same sequence)
        if x == 0 or y == 0:
            lows.append(0.0)
            highs.append(0.0)
        else:
            p = x * y
            lows.append(_nx(p, NINF))
            highs.append(_nx(p, PINF))
    return min(lows), max(highs)


def _mulk(k: float, c: float, d: float) -> tuple[float, float]:
    """_mul(k, k, c, d) for a point factor k: the same four products are two, each twice (same bits)."""
    if k == 0 or c == 0:
        l1 = h1 = 0.0
    else:
        p = k * c
        l1, h1 = _nx(p, NINF), _nx(p, PINF)
    if k == 0 or d == 0:
        l2 = h2 = 0.0
    else:
        p = k * d
        l2, h2 = _nx(p, NINF), _nx(p, PINF)
    return min(l1, l2), max(h1, h2)


def _ipow(base: float, n: int, down: bool) -> float:
    """interval._ipow_nonneg: base**n for base ≥ 0 by squaring with directed rounding."""
    to = NINF if down else PINF
    result = 1.0
    sq = base
    first = True
    while n:
        if n & 1:
            result = sq if first else _nx(result * sq, to)
            first = False
        n >>= 1
        if n:
            sq = _nx(sq * sq, to)
            if down:
                sq = max(sq, 0.0)
    if down:
        result = max(result, 0.0)
    return 0.0 if base == 0 else result


def _recip(a: float, b: float) -> tuple[float, float]:
    """interval._recip."""
    lo = _nx(1.0 / b, NINF) if (b < 0 or (a >= 0 and b > 0)) else NINF
    hi = _nx(1.0 / a, PINF) if (a > 0 or (b <= 0 and a < 0)) else PINF
    if a > 0:
        lo = max(lo, 0.0)
    if b < 0:
        hi = min(hi, 0.0)
    return lo, hi


def _abs(a: float, b: float) -> tuple[float, float]:
    """interval._abs_iv (exact)."""
    mig = a if a >= 0 else (-b if b <= 0 else 0.0)
    return mig, max(-a, b)


def _pow(n: int, a: float, b: float) -> tuple[float, float]:
    """interval._pow_int."""
    if n == 0:
        return 1.0, 1.0
    m = abs(n)
    if m % 2 == 0:
        mig, mag = _abs(a, b)
        lo, hi = _ipow(mig, m, True), _ipow(mag, m, False)
    else:
        lo = _ipow(abs(a), m, True) if a >= 0 else -_ipow(abs(a), m, False)
        hi = _ipow(abs(b), m, False) if b >= 0 else -_ipow(abs(b), m, True)
    return _recip(lo, hi) if n < 0 else (lo, hi)


def _sqrt(a: float, b: float) -> tuple[float, float]:
    if a < -_SLACK * (1.0 + abs(a)):
        raise _Fallback
    return max(_nx(math.sqrt(max(a, 0.0)), NINF), 0.0), _nx(math.sqrt(max(b, 0.0)), PINF)


def _hits(a: float, b: float, offset: float, period: float) -> bool:
    """interval._hits (conservative)."""
    ta = (a - offset) / period
    tb = (b - offset) / period
    ta = ta - 1e-12 * (abs(ta) + 1.0)
    tb = tb + 1e-12 * (abs(tb) + 1.0)
    return math.ceil(ta) <= math.floor(tb)


def _sincos(func: Callable[[float], float], max_at: float, min_at: float, a: float, b: float) -> tuple[float, float]:
    if not (_isfinite(a) and _isfinite(b)) or b - a >= _TWO_PI:
        return -1.0, 1.0
    fa, fb = func(a), func(b)
    lo = _dnt(min(fa, fb))
    hi = _upt(max(fa, fb))
    if _hits(a, b, max_at, _TWO_PI):
        hi = 1.0
    if _hits(a, b, min_at, _TWO_PI):
        lo = -1.0
    return min(max(lo, -1.0), 1.0), min(max(hi, -1.0), 1.0)


def _sin(a: float, b: float) -> tuple[float, float]:
    return _sincos(math.sin, np.pi / 2.0, -np.pi / 2.0, a, b)


def _cos(a: float, b: float) -> tuple[float, float]:
    return _sincos(math.cos, 0.0, np.pi, a, b)


def _tan(a: float, b: float) -> tuple[float, float]:
    if not (_isfinite(a) and _isfinite(b)) or b - a >= np.pi or _hits(a, b, np.pi / 2.0, np.pi):
        return NINF, PINF
    return _dnt(math.tan(a)), _upt(math.tan(b))


def _expf(x: float) -> float:
    try:
        return math.exp(x)
    except OverflowError:
        return PINF


def _exp(a: float, b: float) -> tuple[float, float]:
    return max(_dnt(_expf(a)), 0.0), _upt(_expf(b))


def _log(a: float, b: float) -> tuple[float, float]:
    if a < -_SLACK * (1.0 + abs(a)) or b <= 0:
        raise _Fallback
    return (_dnt(math.log(a)) if a > 0 else NINF), _upt(math.log(b))


def _tanh(a: float, b: float) -> tuple[float, float]:
    return max(_dnt(math.tanh(a)), -1.0), min(_upt(math.tanh(b)), 1.0)


def _atan(a: float, b: float) -> tuple[float, float]:
    return max(_dnt(math.atan(a)), -_HALF_PI_HI), min(_upt(math.atan(b)), _HALF_PI_HI)


def _sinhf(x: float) -> float:
    try:
        return math.sinh(x)
    except OverflowError:
        return math.copysign(PINF, x)


def _coshf(x: float) -> float:
    try:
        return math.cosh(x)
    except OverflowError:
        return PINF


def _sinh(a: float, b: float) -> tuple[float, float]:
    return _dnt(_sinhf(a)), _upt(_sinhf(b))


def _cosh(a: float, b: float) -> tuple[float, float]:
    mig, mag = _abs(a, b)
    return max(_dnt(_coshf(mig)), 1.0), _upt(_coshf(mag))


def _unit(a: float, b: float) -> tuple[float, float]:
    if a < -1.0 - _SLACK * (1.0 + abs(a)) or b > 1.0 + _SLACK * (1.0 + abs(b)):
        raise _Fallback
    return min(max(a, -1.0), 1.0), min(max(b, -1.0), 1.0)


def _asin(a: float, b: float) -> tuple[float, float]:
    a, b = _unit(a, b)
    return max(_dnt(math.asin(a)), -_HALF_PI_HI), min(_upt(math.asin(b)), _HALF_PI_HI)


def _acos(a: float, b: float) -> tuple[float, float]:
    a, b = _unit(a, b)
    return max(_dnt(math.acos(b)), 0.0), min(_upt(math.acos(a)), _PI_HI)


#: interval.py handler -> (name of the float mirror in the generated code's namespace); n-ary ones below
_UNARY: dict[object, str] = {
    iv._sin: "_sin", iv._cos: "_cos", iv._tan: "_tan", iv._exp: "_exp", iv._log: "_log", iv._tanh: "_tanh",
    iv._atan: "_atan", iv._sinh: "_sinh", iv._cosh: "_cosh", iv._asin: "_asin", iv._acos: "_acos",
    iv._sqrt: "_sqrt", iv._absf: "_abs",
}
_NAMESPACE = {
    "_nx": _nx, "NINF": NINF, "PINF": PINF, "_mul": _mul, "_mulk": _mulk, "_pow": _pow, "_sin": _sin, "_cos": _cos, "_tan": _tan,
    "_exp": _exp, "_log": _log, "_tanh": _tanh, "_atan": _atan, "_sinh": _sinh, "_cosh": _cosh, "_asin": _asin,
    "_acos": _acos, "_sqrt": _sqrt, "_abs": _abs,
}


def generate(fn: IntervalFunction) -> tuple[str, dict] | None:
    """Python source of ``def _ev(L, H)`` (one box: lists of floats) and its constants; None if a node is unknown."""
    nodes, outs = fn.program
    lines = ["def _ev(L, H):"]
    consts: dict[str, float] = {}
    for i, node in enumerate(nodes):
        lo, hi = f"l{i}", f"h{i}"
        if node[0] == "sym":
            lines.append(f" {lo} = L[{node[1]}]; {hi} = H[{node[1]}]")
            continue
        if node[0] == "const":
            consts[f"c{i}l"], consts[f"c{i}h"] = float(node[1]), float(node[2])
            lines.append(f" {lo} = c{i}l; {hi} = c{i}h")
            continue
        _, handler, _expr, ids = node
        args = [(f"l{j}", f"h{j}") for j in ids]
        base = getattr(handler, "func", None)
        if handler is iv._add:
            # interval._add: fold, a float sum that is exactly 0 is exact
            lines.append(f" {lo} = {args[0][0]}; {hi} = {args[0][1]}")
            for a, b in args[1:]:
                lines.append(f" s = {lo} + {a}; {lo} = s if s == 0 else _nx(s, NINF)")
                lines.append(f" s = {hi} + {b}; {hi} = s if s == 0 else _nx(s, PINF)")
        elif handler is iv._mul:
            first = nodes[ids[0]]
            rest = args[1:]
            if first[0] == "const" and first[1] == first[2] and rest:  # a point coefficient (e.g. −1, 3)
                lines.append(f" {lo}, {hi} = _mulk({args[0][0]}, {rest[0][0]}, {rest[0][1]})")
                rest = rest[1:]
            else:
                lines.append(f" {lo}, {hi} = {args[0][0]}, {args[0][1]}")
            for a, b in rest:
                lines.append(f" {lo}, {hi} = _mul({lo}, {hi}, {a}, {b})")
        elif base is iv._pow_int and len(handler.args) == 1:
            lines.append(f" {lo}, {hi} = _pow({int(handler.args[0])}, {args[0][0]}, {args[0][1]})")
        elif handler in _UNARY and len(args) == 1:
            lines.append(f" {lo}, {hi} = {_UNARY[handler]}({args[0][0]}, {args[0][1]})")
        elif handler in (iv._max, iv._min, iv._hull):
            lf, hf = ("max", "max") if handler is iv._max else ("min", "min") if handler is iv._min else ("min", "max")
            los = ", ".join(a for a, _ in args) if len(args) > 1 else f"{args[0][0]}, {args[0][0]}"
            his = ", ".join(b for _, b in args) if len(args) > 1 else f"{args[0][1]}, {args[0][1]}"
            lines.append(f" {lo} = {lf}({los}); {hi} = {hf}({his})")
        else:
            return None
    lines.append(" return (" + "".join(f"l{j}, " for j in outs) + "), (" + "".join(f"h{j}, " for j in outs) + ")")
    return "\n".join(lines) + "\n", consts


class FastIntervalFunction:
    """Same contract as IntervalFunction (``f(lo, hi)`` on (len(symbols), B) arrays), faster for small B."""

    def __init__(self, fn: IntervalFunction) -> None:
        self.base = fn
        self.exprs = fn.exprs
        self.symbols = fn.symbols
        self._count = len(fn.program[1])
        self._ev: Callable | None = None
        made = generate(fn)
        if made is not None:
            source, consts = made
            space = {**_NAMESPACE, **consts}
            exec(compile(source, "<reach interval code>", "exec"), space)  # generated from our own op list
            self._ev = space["_ev"]
        #: the same op list as instructions for the compiled interpreter (None: never compiled)
        self._program = jit.program(fn) if made is not None else None

    @property
    def generated(self) -> bool:
        """Whether the float code exists (else every call is interval.py's)."""
        return self._ev is not None

    def __call__(self, lo: np.ndarray, hi: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        lo = np.asarray(lo, dtype=np.float64)
        hi = np.asarray(hi, dtype=np.float64)
        ev = self._ev
        if ev is None or lo.ndim != 2 or lo.shape != hi.shape or lo.shape[0] != len(self.symbols) or lo.shape[1] > MAX_COLUMNS:
            return self.base(lo, hi)  # the numpy path, which also phrases every input error
        nb = lo.shape[1]
        elo = np.empty((self._count, nb))
        ehi = np.empty((self._count, nb))
        prog = self._program
        if prog is not None:
            compiled_ev = jit.SWITCH.fn or jit.SWITCH.consider()
            if compiled_ev is not None:  # it checks the inputs as below (non-finite, reversed: FALLBACK)
                code = compiled_ev(prog.code, prog.consts, prog.outs, _plain(lo), _plain(hi), elo, ehi)
                return (elo, ehi) if code == jit.OK else self.base(lo, hi)
        if not (np.all(np.isfinite(lo)) and np.all(np.isfinite(hi))) or np.any(lo > hi):
            return self.base(lo, hi)
        started = time.perf_counter()
        try:
            return self._python(ev, lo, hi, elo, ehi)
        finally:
            jit.SWITCH.spent += time.perf_counter() - started

    def _python(self, ev: Callable, lo: np.ndarray, hi: np.ndarray, elo: np.ndarray,
                ehi: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """The generated float code, column by column (interval.py's evaluator where it cannot go on)."""
        try:
            for k, (col_lo, col_hi) in enumerate(zip(lo.T.tolist(), hi.T.tolist())):
                elo[:, k], ehi[:, k] = ev(col_lo, col_hi)
        except (_Fallback, ValueError, OverflowError, ZeroDivisionError):
            return self.base(lo, hi)
        if np.isnan(elo).any() or np.isnan(ehi).any():
            return self.base(lo, hi)
        return elo, ehi


def _plain(a: np.ndarray) -> np.ndarray:
    """C-contiguous and writable, the one array type the interpreter is compiled for (no new specialisation)."""
    return a if a.flags.c_contiguous and a.flags.writeable else np.array(a, order="C")
