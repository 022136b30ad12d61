"""reach/scalar.py's float evaluators compiled with numba: the same op list, the same operations in the
same order, the same outward rounding (one ``nextafter`` per op), a loop over the box columns.

Why: reach spends about half its run in the interval evaluators (f over the Picard box, f and J at
the linearisation point, the Hessians over the step's box), and in Python each op is a few function
calls (``_mul`` alone: four products, eight ``nextafter``). Compiled, a whole evaluation costs about
what the Python wrapper around it does.

Sameness with scalar.py (the tests in test/test_reach_eval.py check it bit for bit):
- every helper below is scalar.py's, line for line: IEEE binary64 ``+ - * /`` round the same in
  numba as in CPython (no fast-math, so no contraction into fused multiply-adds and no reassociation),
  ``math.nextafter`` is C's, and Python's ``min``/``max`` are spelt out (``_pmin``/``_pmax``: the first
  argument wins ties and NaN comparisons, as CPython's builtins do) so a NaN is kept or dropped exactly
  where scalar.py keeps or drops it;
- transcendental functions: numba lowers ``math.sin`` & co. to the platform libm (LLVM intrinsics
  become calls to it), the same glibc that CPython's ``math`` calls, so the bits agree on this
  machine. Soundness does not rest on that: every libm result is widened by interval.py's relative
  margin (``_TRANSC_REL`` = 1e-14, about 45 ulps, plus ``_TRANSC_ABS``) and then one ulp, as in
  scalar.py and interval.py, which covers any libm within a few ulps (glibc's are within 1–2, numpy's
  SIMD ones and Intel's SVML high-accuracy ones within 4);
- ``math.ceil``/``math.floor`` of the period test are ``np.ceil``/``np.floor`` (floats: exact integers,
  so the comparison is the same, with no int64 overflow on huge arguments);
- what scalar.py answers with interval.py's evaluator (a domain edge: sqrt or log of a negative part,
  asin/acos outside [−1, 1]; a NaN in a result; a non-finite or reversed input) the compiled one
  reports by its return code, and FastIntervalFunction then calls interval.py's evaluator, which
  also phrases the error. Python raises no other exception in these helpers (divisions are by
  non-zero values, overflow gives ±inf), so nothing else can differ.

The generated module is written to the cache directory (core/cache.py) under a hash of its source, so
numba's ``cache=True`` keeps its machine code for the next process. When to compile is decided in
scalar.py (FastIntervalFunction); this module only generates, loads and reports.
"""

from __future__ import annotations

import hashlib
import math
import sys
import threading
import time
from collections.abc import Callable
from dataclasses import dataclass

import numpy as np

from .. import compiled
from .. import interval as iv
from ..cache import cache_dir
from ..interval import IntervalFunction
from .switch import CompileSwitch

#: bump when the generated code changes meaning (part of the cache key)
CODE_VERSION = 1

#: return codes of the compiled evaluator
OK, FALLBACK = 0, 1

_HELPERS = f'''
import math
import numba
import numpy as np

NINF = -math.inf
PINF = math.inf
_REL = {iv._TRANSC_REL!r}
_ABS = {iv._TRANSC_ABS!r}
_SLACK = {iv.DOMAIN_SLACK!r}
_TWO_PI = {iv._TWO_PI!r}
_PI = {np.pi!r}
_HALF_PI = {np.pi / 2.0!r}
_HALF_PI_HI = {iv._HALF_PI_HI!r}
_PI_HI = {iv._PI_HI!r}
_jit = numba.njit(cache=True, error_model="numpy")


@_jit
def _pmin(a, b):
    return b if b < a else a


@_jit
def _pmax(a, b):
    return b if b > a else a


@_jit
def _dnt(v):
    if math.isfinite(v):
        return math.nextafter(v - (abs(v) * _REL + _ABS), NINF)
    return math.nextafter(v, NINF)


@_jit
def _upt(v):
    if math.isfinite(v):
        return math.nextafter(v + (abs(v) * _REL + _ABS), PINF)
    return math.nextafter(v, PINF)


@_jit
def _prod(x, y):
    if x == 0 or y == 0:
        return 0.0, 0.0
    p = x * y
    return math.nextafter(p, NINF), math.nextafter(p, PINF)


@_jit
def _mul(a, b, c, d):
    l1, h1 = _prod(a, c)
    l2, h2 = _prod(a, d)
    l3, h3 = _prod(b, c)
    l4, h4 = _prod(b, d)
    return _pmin(_pmin(_pmin(l1, l2), l3), l4), _pmax(_pmax(_pmax(h1, h2), h3), h4)


@_jit
def _mulk(k, c, d):
    l1, h1 = _prod(k, c)
    l2, h2 = _prod(k, d)
    return _pmin(l1, l2), _pmax(h1, h2)


@_jit
def _ipow(base, n, down):
    to = NINF if down else PINF
    result = 1.0
    sq = base
    first = True
    while n:
        if n & 1:
            if first:
                result = sq
            else:
                result = math.nextafter(result * sq, to)
            first = False
        n >>= 1
        if n:
            sq = math.nextafter(sq * sq, to)
            if down:
                sq = _pmax(sq, 0.0)
    if down:
        result = _pmax(result, 0.0)
    return 0.0 if base == 0 else result


@_jit
def _recip(a, b):
    lo = math.nextafter(1.0 / b, NINF) if (b < 0 or (a >= 0 and b > 0)) else NINF
    hi = math.nextafter(1.0 / a, PINF) if (a > 0 or (b <= 0 and a < 0)) else PINF
    if a > 0:
        lo = _pmax(lo, 0.0)
    if b < 0:
        hi = _pmin(hi, 0.0)
    return lo, hi


@_jit
def _abs(a, b):
    mig = a if a >= 0 else (-b if b <= 0 else 0.0)
    return mig, _pmax(-a, b)


@_jit
def _pow(n, a, b):
    if n == 0:
        return 1.0, 1.0
    m = abs(n)
    if m % 2 == 0:
        mig, mag = _abs(a, b)
        lo, hi = _ipow(mig, m, True), _ipow(mag, m, False)
    else:
        lo = _ipow(abs(a), m, True) if a >= 0 else -_ipow(abs(a), m, False)
        hi = _ipow(abs(b), m, False) if b >= 0 else -_ipow(abs(b), m, True)
    if n < 0:
        return _recip(lo, hi)
    return lo, hi


@_jit
def _bad_sqrt(a, b):
    return a < -_SLACK * (1.0 + abs(a))


@_jit
def _sqrt(a, b):
    return _pmax(math.nextafter(math.sqrt(_pmax(a, 0.0)), NINF), 0.0), math.nextafter(math.sqrt(_pmax(b, 0.0)), PINF)


@_jit
def _hits(a, b, offset, period):
    ta = (a - offset) / period
    tb = (b - offset) / period
    ta = ta - 1e-12 * (abs(ta) + 1.0)
    tb = tb + 1e-12 * (abs(tb) + 1.0)
    return np.ceil(ta) <= np.floor(tb)


@_jit
def _clip1(v):
    return _pmin(_pmax(v, -1.0), 1.0)


@_jit
def _sin(a, b):
    if not (math.isfinite(a) and math.isfinite(b)) or b - a >= _TWO_PI:
        return -1.0, 1.0
    fa, fb = math.sin(a), math.sin(b)
    lo = _dnt(_pmin(fa, fb))
    hi = _upt(_pmax(fa, fb))
    if _hits(a, b, _HALF_PI, _TWO_PI):
        hi = 1.0
    if _hits(a, b, -_HALF_PI, _TWO_PI):
        lo = -1.0
    return _clip1(lo), _clip1(hi)


@_jit
def _cos(a, b):
    if not (math.isfinite(a) and math.isfinite(b)) or b - a >= _TWO_PI:
        return -1.0, 1.0
    fa, fb = math.cos(a), math.cos(b)
    lo = _dnt(_pmin(fa, fb))
    hi = _upt(_pmax(fa, fb))
    if _hits(a, b, 0.0, _TWO_PI):
        hi = 1.0
    if _hits(a, b, _PI, _TWO_PI):
        lo = -1.0
    return _clip1(lo), _clip1(hi)


@_jit
def _tan(a, b):
    if not (math.isfinite(a) and math.isfinite(b)) or b - a >= _PI or _hits(a, b, _HALF_PI, _PI):
        return NINF, PINF
    return _dnt(math.tan(a)), _upt(math.tan(b))


@_jit
def _exp(a, b):
    return _pmax(_dnt(math.exp(a)), 0.0), _upt(math.exp(b))


@_jit
def _bad_log(a, b):
    return a < -_SLACK * (1.0 + abs(a)) or b <= 0


@_jit
def _log(a, b):
    return (_dnt(math.log(a)) if a > 0 else NINF), _upt(math.log(b))


@_jit
def _tanh(a, b):
    return _pmax(_dnt(math.tanh(a)), -1.0), _pmin(_upt(math.tanh(b)), 1.0)


@_jit
def _atan(a, b):
    return _pmax(_dnt(math.atan(a)), -_HALF_PI_HI), _pmin(_upt(math.atan(b)), _HALF_PI_HI)


@_jit
def _sinh(a, b):
    return _dnt(math.sinh(a)), _upt(math.sinh(b))


@_jit
def _cosh(a, b):
    mig, mag = _abs(a, b)
    return _pmax(_dnt(math.cosh(mig)), 1.0), _upt(math.cosh(mag))


@_jit
def _bad_unit(a, b):
    return a < -1.0 - _SLACK * (1.0 + abs(a)) or b > 1.0 + _SLACK * (1.0 + abs(b))


@_jit
def _asin(a, b):
    a, b = _clip1(a), _clip1(b)
    return _pmax(_dnt(math.asin(a)), -_HALF_PI_HI), _pmin(_upt(math.asin(b)), _HALF_PI_HI)


@_jit
def _acos(a, b):
    a, b = _clip1(a), _clip1(b)
    return _pmax(_dnt(math.acos(b)), 0.0), _pmin(_upt(math.acos(a)), _PI_HI)
'''

#: opcodes of the interpreter (reach/scalar.generate's statements, one instruction each)
(SYM, CONST, COPY, ADD, MULK, MUL, POW, SIN, COS, TAN, EXP, LOG, TANH, ATAN, SINH, COSH, ASIN, ACOS, SQRT, ABS,
 MAX, MIN, HULL) = range(23)

#: interval.py handler -> opcode
_UNARY: dict[object, int] = {
    iv._sin: SIN, iv._cos: COS, iv._tan: TAN, iv._exp: EXP, iv._log: LOG, iv._tanh: TANH, iv._atan: ATAN,
    iv._sinh: SINH, iv._cosh: COSH, iv._asin: ASIN, iv._acos: ACOS, iv._sqrt: SQRT, iv._absf: ABS,
}

_INTERPRETER = f'''

@_jit
def ev(code, consts, outs, L, H, OL, OH):
    """Run the program ``code`` (op, dst, a, b) over each column of L, H into OL, OH; OK or FALLBACK."""
    nodes = 0
    for i in range(code.shape[0]):
        nodes = max(nodes, code[i, 1] + 1)
    WL = np.empty(nodes)
    WH = np.empty(nodes)
    for c in range(L.shape[1]):
        for k in range(L.shape[0]):
            if not (math.isfinite(L[k, c]) and math.isfinite(H[k, c])) or L[k, c] > H[k, c]:
                return {FALLBACK}
        for i in range(code.shape[0]):
            op = code[i, 0]
            d = code[i, 1]
            a = code[i, 2]
            b = code[i, 3]
            if op == {MUL}:
                WL[d], WH[d] = _mul(WL[a], WH[a], WL[b], WH[b])
            elif op == {ADD}:
                lo = WL[a] + WL[b]
                hi = WH[a] + WH[b]
                WL[d] = lo if lo == 0 else math.nextafter(lo, NINF)
                WH[d] = hi if hi == 0 else math.nextafter(hi, PINF)
            elif op == {COPY}:
                WL[d] = WL[a]
                WH[d] = WH[a]
            elif op == {SYM}:
                WL[d] = L[a, c]
                WH[d] = H[a, c]
            elif op == {CONST}:
                WL[d] = consts[a]
                WH[d] = consts[b]
            elif op == {MULK}:
                WL[d], WH[d] = _mulk(WL[a], WL[b], WH[b])
            elif op == {POW}:
                WL[d], WH[d] = _pow(b, WL[a], WH[a])
            elif op == {SIN}:
                WL[d], WH[d] = _sin(WL[a], WH[a])
            elif op == {COS}:
                WL[d], WH[d] = _cos(WL[a], WH[a])
            elif op == {TAN}:
                WL[d], WH[d] = _tan(WL[a], WH[a])
            elif op == {EXP}:
                WL[d], WH[d] = _exp(WL[a], WH[a])
            elif op == {LOG}:
                if _bad_log(WL[a], WH[a]):
                    return {FALLBACK}
                WL[d], WH[d] = _log(WL[a], WH[a])
            elif op == {TANH}:
                WL[d], WH[d] = _tanh(WL[a], WH[a])
            elif op == {ATAN}:
                WL[d], WH[d] = _atan(WL[a], WH[a])
            elif op == {SINH}:
                WL[d], WH[d] = _sinh(WL[a], WH[a])
            elif op == {COSH}:
                WL[d], WH[d] = _cosh(WL[a], WH[a])
            elif op == {ASIN}:
                if _bad_unit(WL[a], WH[a]):
                    return {FALLBACK}
                WL[d], WH[d] = _asin(WL[a], WH[a])
            elif op == {ACOS}:
                if _bad_unit(WL[a], WH[a]):
                    return {FALLBACK}
                WL[d], WH[d] = _acos(WL[a], WH[a])
            elif op == {SQRT}:
                if _bad_sqrt(WL[a], WH[a]):
                    return {FALLBACK}
                WL[d], WH[d] = _sqrt(WL[a], WH[a])
            elif op == {ABS}:
                WL[d], WH[d] = _abs(WL[a], WH[a])
            elif op == {MAX}:
                WL[d] = _pmax(WL[a], WL[b])
                WH[d] = _pmax(WH[a], WH[b])
            elif op == {MIN}:
                WL[d] = _pmin(WL[a], WL[b])
                WH[d] = _pmin(WH[a], WH[b])
            else:
                WL[d] = _pmin(WL[a], WL[b])
                WH[d] = _pmax(WH[a], WH[b])
        for k in range(outs.shape[0]):
            lo = WL[outs[k]]
            hi = WH[outs[k]]
            if lo != lo or hi != hi:
                return {FALLBACK}
            OL[k, c] = lo
            OH[k, c] = hi
    return {OK}
'''

#: the module numba compiles: one interpreter for every evaluator of every problem, so its machine code
#: is compiled once per machine (numba's disk cache), not once per expression
SOURCE = f'''"""Generated by rc_verifier.core.reach.jit (version {CODE_VERSION}); do not edit."""
{_HELPERS}
{_INTERPRETER}'''


@dataclass(frozen=True)
class Program:
    """An IntervalFunction's op list as interpreter instructions."""

    code: np.ndarray  # (instructions, 4) int64: op, destination node, a, b
    consts: np.ndarray  # float64
    outs: np.ndarray  # int64: the output nodes


def program(fn: IntervalFunction) -> Program | None:
    """The instructions of scalar.generate's statements, in its order; None if a node is unknown.

    An n-ary node is folded into its own slot (copy, then one binary instruction per further
    argument), which is the order of operations of scalar.generate's fold.
    """
    nodes, outs = fn.program
    code: list[tuple[int, int, int, int]] = []
    consts: list[float] = []
    for i, node in enumerate(nodes):
        if node[0] == "sym":
            code.append((SYM, i, int(node[1]), 0))
            continue
        if node[0] == "const":
            lo, hi = float(node[1]), float(node[2])
            if math.isnan(lo) or math.isnan(hi):
                return None
            code.append((CONST, i, len(consts), len(consts) + 1))
            consts += [lo, hi]
            continue
        _, handler, _expr, ids = node
        ids = [int(j) for j in ids]
        base = getattr(handler, "func", None)
        if handler is iv._add:
            code.append((COPY, i, ids[0], 0))
            code += [(ADD, i, i, j) for j in ids[1:]]
        elif handler is iv._mul:
            first = nodes[ids[0]]
            rest = ids[1:]
            if first[0] == "const" and first[1] == first[2] and rest:  # scalar.generate's point coefficient
                code.append((MULK, i, ids[0], rest[0]))
                rest = rest[1:]
            else:
                code.append((COPY, i, ids[0], 0))
            code += [(MUL, i, i, j) for j in rest]
        elif base is iv._pow_int and len(handler.args) == 1:
            code.append((POW, i, ids[0], int(handler.args[0])))
        elif handler in _UNARY and len(ids) == 1:
            code.append((_UNARY[handler], i, ids[0], 0))
        elif handler in (iv._max, iv._min, iv._hull):
            op = MAX if handler is iv._max else MIN if handler is iv._min else HULL
            code.append((COPY, i, ids[0], 0))
            code += [(op, i, i, j) for j in ids[1:]]
        else:
            return None
    return Program(np.array(code, dtype=np.int64).reshape(-1, 4), np.array(consts, dtype=np.float64),
                   np.array([int(j) for j in outs], dtype=np.int64))


# ------------------------------------------------------------------------------ loading and the cache

_LOCK = threading.RLock()
_LOADED: dict[str, Callable[..., int]] = {}
_FAILED: set[str] = set()
#: (key, seconds to compile or load, warm) for every evaluator readied in this process
LOAD_LOG: list[tuple[str, float, bool]] = []
#: why an evaluator could not be compiled (scalar.py's Python code then keeps running)
ERRORS: list[str] = []


def source_key(source: str) -> str:
    """Cache key: the source, the code version and the Python version."""
    return hashlib.sha256(f"{CODE_VERSION}\n{sys.version_info[:2]}\n{source}".encode()).hexdigest()[:24]


def is_cached(key: str) -> bool:
    """Whether numba's disk cache holds machine code for this evaluator (loading it is then cheap)."""
    folder = cache_dir()
    return (folder / f"rcr_{key}.py").exists() and any((folder / "__pycache__").glob(f"rcr_{key}.ev-*.nbi"))


def load(source: str) -> Callable[..., int] | None:
    """Write, import and compile (or load from the disk cache) a generated evaluator; None if that fails."""
    key = source_key(source)
    with _LOCK:
        if compiled.numba_module() is None:
            return None
        if key in _LOADED:
            return _LOADED[key]
        if key in _FAILED:
            return None
        started = time.perf_counter()
        try:
            warm = is_cached(key)
            module, _path = compiled.import_generated("rcr", key, source)
            ev = module.ev
            code = np.array([[SYM, 0, 0, 0]], dtype=np.int64)
            ev(code, np.zeros(2), np.zeros(1, dtype=np.int64), np.zeros((1, 1)), np.zeros((1, 1)), np.empty((1, 1)),
               np.empty((1, 1)))  # compiles (or loads) the one signature used: C-contiguous arrays
        except Exception as exc:  # unwritable cache, compiler error: the Python evaluator stays
            _FAILED.add(key)
            ERRORS.append(f"{key}: {type(exc).__name__}: {exc}")
            return None
        LOAD_LOG.append((key, time.perf_counter() - started, warm))
        _LOADED[key] = ev
        return ev


def interpreter() -> Callable[..., int] | None:
    """The compiled interpreter (compiled, or loaded from the disk cache, on the first call); None without numba."""
    return load(SOURCE)


def interpreter_cached() -> bool:
    """Whether the interpreter's machine code is in the disk cache (loading it then costs ≈0.4 s, plus numba's import)."""
    return is_cached(_SOURCE_KEY)


_SOURCE_KEY = source_key(SOURCE)


# ------------------------------------------------------------------------------ when to switch (auto)

#: auto: seconds of Python evaluation after which the interpreter is loaded when its machine code is in
#: the disk cache: about what loading costs (measured: ≈0.35 s, plus ≈0.3 s for numba's import when
#: nothing has imported it yet), so a run pays at most that much more than on Python, and a run too
#: short to recover it (lalo_W001, ≈0.3 s of evaluation) never loads it
WARM_LOAD_S = 0.35
NUMBA_IMPORT_S = 0.3
#: auto: seconds of Python evaluation after which a cold interpreter is compiled, in a separate process
#: (compiling costs ≈5 s of CPU once per machine; this process keeps evaluating on Python meanwhile and
#: loads the machine code once the other process has put it in the disk cache)
COLD_COMPILE_AFTER_S = 0.5


class Switch(CompileSwitch):
    """Process-wide: whether FastIntervalFunction should call the interpreter yet (it is shared by all); the
    policy is reach/switch.py's, with this module's costs."""

    def __init__(self) -> None:
        super().__init__(lambda: interpreter(), lambda: interpreter_cached(),
                         "from rc_verifier.core.reach import jit; import sys; sys.exit(jit.interpreter() is None)",
                         WARM_LOAD_S, NUMBA_IMPORT_S, COLD_COMPILE_AFTER_S, ERRORS)


SWITCH = Switch()
