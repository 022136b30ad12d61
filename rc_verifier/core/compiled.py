"""A compiled DP5 segment kernel, generated from symbolic dynamics (numba), cached on disk.

Why: the numpy integrator pays one interpreter round trip and one memory sweep per array
operation (≈40 per RK step); on large frontiers it ran at 10–35 % of a fused compiled
kernel. This module writes, from the sympy right-hand side (and the spec's predicates), a
straight-line numba kernel that does exactly what ``integrate_segments`` does: the same
Dormand–Prince 5(4) stages in the same order of operations, the same embedded error estimate
propagated with e^{L h} in transformed coordinates, the same hull, and, if asked, the spec
sampling of the search at *every* step (running min for ``always``, max for ``eventually``,
the value at the last step for ``final``), so the time-sampling margin (rate·h/2) still
holds. The right-hand side is printed from the same CSE, in the same names, as the numpy path's
(SymbolicDynamics.printable), so the order of operations is the same; only libm calls (sin,
cos, …) could differ from numpy's in the last ulp. On every problem measured the two paths
give the same bits (tests: test/test_compiled_kernel.py).

The generated source is written to a real file in the cache directory (keyed by a hash of
the expressions) so that numba's ``cache=True`` can keep the machine code: a second process
loads it instead of compiling. Directory: core/cache.py (``$RC_VERIFIER_CACHE_DIR``, else
``$XDG_CACHE_HOME/rc_verifier``, else ``~/.cache/rc_verifier``). The Butcher tableau comes from
core/tableau.py, shared with the numpy integrator; this module imports neither integrate nor dynamics.

Which integrator runs is chosen by ``RC_VERIFIER_KERNEL`` (``numpy``, ``numba`` or ``auto``,
the default). ``auto`` uses the kernel only where it pays: once loaded in the process, always;
from the disk cache, for runs large enough that loading it is a small fraction of what numpy
would spend; cold (compiling costs 5–20 s), only for long runs that have already shown they
are long. ``RC_VERIFIER_THREADS`` caps the threads of the parallel variant (default: numba's).
Without numba (or for black-box dynamics) everything runs on numpy.
"""

from __future__ import annotations

import hashlib
import importlib.util
import os
import sys
import threading
import time
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path
from types import ModuleType
from typing import TYPE_CHECKING, Any

import numpy as np
import sympy
from sympy.printing.pycode import pycode

from .cache import CACHE_ENV, cache_dir  # noqa: F401  (CACHE_ENV: re-exported, its old home)
from .tableau import A as _A
from .tableau import B as _B
from .tableau import E as _E

if TYPE_CHECKING:
    from .dynamics import SymbolicDynamics
    from .spec import Spec

#: bump when the generated code changes meaning (part of the cache key)
CODE_VERSION = 8
KERNEL_ENV = "RC_VERIFIER_KERNEL"
THREADS_ENV = "RC_VERIFIER_THREADS"
KERNELS = ("numpy", "numba", "auto")
#: columns per block: a block's per-column buffers stay in L1/L2 and one block is one task of prange
WIDTH = 256
#: auto: column-steps of a run from which the kernel is used when its machine code is in the disk
#: cache (importing numba costs ≈0.3 s once per process, loading the code 0.01–0.3 s; numpy does
#: 5e6–2e7 column-steps/s, so below ≈3e6 the first run would pay more than it gains)
AUTO_WARM_COLUMN_STEPS = 3.0e6
#: ... and when numba is already imported in this process (only the code is loaded, 10–30 ms)
AUTO_WARM_IMPORTED_COLUMN_STEPS = 3.0e5
#: auto: ... and from which it is compiled when it is not cached yet (compiling costs 5–20 s)
AUTO_COLD_COLUMN_STEPS = 2.0e8
#: ... once the run has integrated this much (≈1–2 s of numpy), so that a run the prediction
#: overrates (a counterexample found early) never waits for a compile
AUTO_COLD_AFTER_COLUMN_STEPS = 2.0e7
#: auto: once loaded in this process, any batch of at least this many column-steps uses it
#: (a kernel call costs ≈20 µs, numpy ≈40 µs per step even on one column: so every batch)
AUTO_LOADED_COLUMN_STEPS = 0.0
#: the second core is tried from this many columns. Measured here (2 cores, quiet, parallel/serial,
#: median of 11, spec sampled inside): 1,024 columns 1.3-1.7x, 2,048 1.4-1.9x, 16,384 1.2-1.9x; the
#: run-time chooser (integrate._ThreadChooser) keeps serial where the second core does not pay
PARALLEL_COLUMNS = 8 * WIDTH


def auto_threshold(key: str) -> float:
    """Column-steps of a run from which auto loads (warm) or compiles (cold) this kernel."""
    if not is_cached(key):
        return AUTO_COLD_COLUMN_STEPS
    return AUTO_WARM_IMPORTED_COLUMN_STEPS if "numba" in sys.modules else AUTO_WARM_COLUMN_STEPS


def kernel_choice(override: str | None = None) -> str:
    """The requested path: the argument, else $RC_VERIFIER_KERNEL, else auto."""
    value = (override or os.environ.get(KERNEL_ENV) or "auto").strip().lower()
    if value not in KERNELS:
        raise ValueError(f"{KERNEL_ENV} must be one of {KERNELS}, got {value!r}")
    return value


_NUMBA: list[Any] = []  # [module] once imported, [None] if unavailable
#: libgomp's spin before an idle OpenMP worker sleeps (numba's ``omp`` threading layer). Its default
#: (300k spins) keeps the second vCPU busy after every parallel batch, so a serial batch right after
#: one ran slower: measured on quadrotor6, 12k columns after a parallel 3k batch, interleaved, median
#: of 21, two processes each: default 4.0–6.1 Mcol-steps/s against 5.7–9.9 after a serial batch;
#: with 0 spins 7.6–8.7 against 7.0–7.7 (no gap), parallel 12k batches 5.4–7.5 against 4.9–5.3
#: (load average 12–14, so absolute figures are low). But on a quiet machine 0 spins cost the
#: parallel throughput rows 10–20 % (lin2 K=8, interleaved with the libgomp default, median of 5 in
#: fresh processes: 0.342/0.384 s against 0.315/0.318 s), so the default is left alone (None); set
#: GOMP_SPINCOUNT=0 in the environment on a loaded machine. Read before numba loads libgomp.
GOMP_SPIN_ENV = "GOMP_SPINCOUNT"
GOMP_SPIN_DEFAULT: str | None = None


def numba_module() -> Any | None:
    """numba, or None if it cannot be imported (the engine then stays on numpy)."""
    if not _NUMBA:
        if GOMP_SPIN_DEFAULT is not None:
            os.environ.setdefault(GOMP_SPIN_ENV, GOMP_SPIN_DEFAULT)  # before libgomp is loaded (see GOMP_SPIN_ENV)
        try:
            import numba

            _NUMBA.append(numba)
        except Exception:  # any import failure means: no compiled kernel
            _NUMBA.append(None)
    return _NUMBA[0]


def available() -> bool:
    return numba_module() is not None


#: LLVM vectorises the lockstep loop only after proving at run time that the block arrays do not
#: overlap; its default budget (8 pointer checks) is exceeded from about 3 states on, and the loop
#: then stays scalar (a 6-state kernel ran 3× slower). LLVM refuses an option given twice, so this
#: is the one place that sets them (bench/kernel.py calls it too).
LLVM_OPTIONS = ("-runtime-memory-check-threshold=256", "-vectorize-memory-check-threshold=1024")
_LLVM_CONFIGURED: list[bool] = []
_LOCK = threading.RLock()


def configure_llvm() -> None:
    """Set the vectoriser options once per process (before anything is compiled)."""
    with _LOCK:
        if _LLVM_CONFIGURED:
            return
        import llvmlite.binding

        for option in LLVM_OPTIONS:
            llvmlite.binding.set_option("rc_verifier", option)
        _LLVM_CONFIGURED.append(True)


# --------------------------------------------------------------------------- code generation

@dataclass(frozen=True)
class SpecCode:
    """The spec atoms the kernel samples at every step: predicate h(x, time) and its temporal kind."""

    exprs: tuple[sympy.Expr, ...]
    kinds: tuple[str, ...]
    time: sympy.Symbol


def _function(name: str, args: list[str], common: list, reduced: list, scalar: bool) -> str:
    """A scalar function returning a tuple (rhs) or a float (predicate), in plain ``math``."""
    lines = ["@numba.njit(inline='always', cache=True, error_model='numpy')", f"def {name}({', '.join(args)}):"]
    lines += [f"    {sym} = {pycode(expr, fully_qualified_modules=True)}" for sym, expr in common]
    body = [f"float({pycode(e, fully_qualified_modules=True)})" for e in reduced]
    lines.append(f"    return {body[0]}" if scalar else f"    return ({', '.join(body)},)")
    return "\n".join(lines) + "\n"


def _sum(terms: list[tuple[int, str]], base: str | None, q: int) -> str:
    """(((base + c0·k0) + c1·k1) + …): the numpy integrator's order of operations."""
    out = base
    for j, coef in terms:
        term = f"{coef} * k{j}_{q}"
        out = term if out is None else f"({out} + {term})"
    return out or "0.0"


def dp5_step_lines(n: int, m: int, n_p: int, ind: str) -> list[str]:
    """One DP5 step as straight-line code on locals x_q, k0_q (FSAL), inputs u_r and parameters p_i.

    Leaves y_q (the new state), k6_q (f at y), ``local`` (the embedded error, scaled) and the
    propagated ``err`` / ``worst``; the caller stores them. Shared with the benchmark's limit kernel
    so both run the same scheme in the numpy integrator's order of operations.
    """
    xs = [f"x_{q}" for q in range(n)]
    tail = [f"u_{r}" for r in range(m)] + [f"p_{i}" for i in range(n_p)]

    def call(target: int, values: list[str]) -> str:
        return f"{ind}{', '.join(f'k{target}_{q}' for q in range(n))}, = _rhs({', '.join(values + tail)})"

    step = []
    for i in range(1, 6):
        terms = [(j, f"a{i}{j}") for j, a in enumerate(_A[i]) if a != 0.0]
        step.append(call(i, [_sum(terms, xs[q], q) for q in range(n)]))
    b_terms = [(j, f"b{j}") for j, b in enumerate(_B) if b != 0.0]
    e_terms = [(j, f"e{j}") for j, e in enumerate(_E) if e != 0.0]
    step += [f"{ind}y_{q} = {_sum(b_terms, xs[q], q)}" for q in range(n)]
    step.append(call(6, [f"y_{q}" for q in range(n)]))
    step.append(f"{ind}local = 0.0")
    step += [f"{ind}local = max(local, abs({_sum(e_terms, None, q)}) * scale[{q}])" for q in range(n)]
    step += [f"{ind}err = err * factor + local", f"{ind}worst = max(worst, err)"]
    return step


def generate(dyn: SymbolicDynamics, spec: SpecCode | None) -> str:
    """The module source: ``_rhs``, one ``_h<k>`` per atom, and ``advance`` (see its docstring)."""
    n, m, n_p = len(dyn.states), len(dyn.inputs), len(dyn.params)
    arg_syms, common, reduced = dyn.printable()
    args = [str(a) for a in arg_syms]
    parts = [
        f'"""Generated by rc_verifier.core.compiled (version {CODE_VERSION}); do not edit."""',
        "import math",
        "import numba",
        "import numpy as np",
        "",
        "",
        "@numba.njit(inline='always', cache=True, error_model='numpy')",
        "def _nmin(a, b):",
        "    if a != a or b != b:",
        "        return a + b",
        "    return a if a <= b else b",
        "",
        "",
        "@numba.njit(inline='always', cache=True, error_model='numpy')",
        "def _nmax(a, b):",
        "    if a != a or b != b:",
        "        return a + b",
        "    return a if a >= b else b",
        "",
        "",
        _function("_rhs", args, common, reduced, scalar=False),
    ]
    atoms: list[str] = []
    if spec is not None:
        pnames: dict[sympy.Basic, sympy.Symbol] = {s: arg_syms[i] for i, s in enumerate(dyn.states)}
        pnames[spec.time] = sympy.Symbol("_t")
        for k, expr in enumerate(spec.exprs):
            pcommon, preduced = sympy.cse([sympy.sympify(expr).xreplace(pnames)], symbols=sympy.numbered_symbols("_d"))
            parts.append("\n" + _function(f"_h{k}", [f"_s{i}" for i in range(n)] + ["_t"], pcommon, preduced, scalar=True))
            atoms.append(spec.kinds[k])

    i4 = " " * 16
    xs = [f"x_{q}" for q in range(n)]
    tail = [f"u_{r}" for r in range(m)] + [f"p_{i}" for i in range(n_p)]
    step = dp5_step_lines(n, m, n_p, i4)
    # the hull is loaded at the top of the column body (lo_q, hi_q, with the state) and stored after
    # the state: a min/max whose load sits right before its store is turned by LLVM's x86 backend
    # into a compare and a masked store (vmaskmovpd), microcoded on this AMD EPYC; that alone cost
    # 20-25 % of the step on lane-keeping and quadrotor6 (bench/README.md, "The kernel as the search
    # calls it"). Same operands in the same order, so the same bits.
    for q in range(n):
        step += [f"{i4}Xb[{q}, c] = y_{q}", f"{i4}Kb[{q}, c] = k6_{q}",
                 f"{i4}Lb[{q}, c] = min(lo_{q}, y_{q})", f"{i4}Hb[{q}, c] = max(hi_{q}, y_{q})"]
    step += [f"{i4}Eb[c] = err", f"{i4}Wb[c] = worst"]
    # the spec's running min (always) / max (eventually) is sampled inside the column body, on the
    # new state y_q still in registers, its running value loaded at the top with the state: the same
    # operands as a separate pass over Xb, one pass less (≈2 % on lane-keeping, where the step is
    # cheap). ``final`` atoms need the last step only: a separate pass then. Recording stays a pass
    # of its own (a slice copy inside the column loop would stop LLVM from vectorising it).
    after = [f"{i4[:-4]}if rec:", f"{i4}REC[j, :, s : s + w] = Xb"]
    running: list[str] = []
    if atoms:
        ys = ", ".join(f"y_{q}" for q in range(n))
        for k, kind in enumerate(atoms):
            if kind in ("always", "eventually"):
                running.append(f"{i4}r_{k} = Rb[{k}, c]")
                step.append(f"{i4}Rb[{k}, c] = {'_nmin' if kind == 'always' else '_nmax'}(r_{k}, _h{k}({ys}, tj))")
        finals = [k for k, kind in enumerate(atoms) if kind not in ("always", "eventually")]
        if finals:
            xs_b = ", ".join(f"Xb[{q}, c]" for q in range(n))
            after += [f"{i4[:-4]}if sample and last:", f"{i4}for c in range(w):"]
            after += [f"{i4}    Rb[{k}, c] = _h{k}({xs_b}, tj)" for k in finals]
    load = [f"{i4}x_{q} = Xb[{q}, c]" for q in range(n)] + [f"{i4}k0_{q} = Kb[{q}, c]" for q in range(n)]
    load += [f"{i4}lo_{q} = Lb[{q}, c]\n{i4}hi_{q} = Hb[{q}, c]" for q in range(n)]
    # Kb is read from K0 only when resuming (``init``: the first call of a segment computes it; the engine's K0 is a
    # scratch buffer then), one (n, N) pass less per call
    # the block's inputs are copied once (Ub, indexed by c alone): indexed as U[r, s + c], the serial
    # kernel wrapped each lane's index separately (numba's negative-index check; LLVM cannot prove
    # s + c ≥ 0) and gathered the inputs one by one, ≈8 % of the step on lane-keeping
    load += [f"{i4}u_{r} = Ub[{r}, c]" for r in range(m)] + [f"{i4}err = Eb[c]", f"{i4}worst = Wb[c]"] + running
    coefs = [f"    a{i}{j} = ha[{i}, {j}]" for i, row in enumerate(_A) for j, a in enumerate(row) if a != 0.0]
    coefs += [f"    b{j} = hb[{j}]" for j, b in enumerate(_B) if b != 0.0]
    coefs += [f"    e{j} = he[{j}]" for j, e in enumerate(_E) if e != 0.0]
    coefs += [f"    p_{i} = P[{i}]" for i in range(n_p)]
    first = [f"{i4}x_{q} = Xb[{q}, c]" for q in range(n)] + [f"{i4}u_{r} = Ub[{r}, c]" for r in range(m)]
    first.append(f"{i4}{', '.join(f'k0_{q}' for q in range(n))}, = _rhs({', '.join(xs + tail)})")
    first += [f"{i4}Kb[{q}, c] = k0_{q}" for q in range(n)]
    nl = "\n"
    # the block's running values are always copied from RUN (without ``sample``, the warm-up, they are scratch and
    # not written back): a copy chosen at run time (``.copy() if sample else np.zeros``) ran the spec-sampling
    # step 3-6 % slower on quadrotor6 (bench/README.md, "Third round"); RUN must therefore have every column
    run_copy = "        Rb = RUN[:, s : s + w].copy()" if atoms else ""
    run_guard = (f"    if RUN.shape[0] != {len(atoms)} or RUN.shape[1] < count:\n"
                 "        raise ValueError('RUN must have one row per atom and a column per column of X')") if atoms else ""
    run_back = "        if sample:\n            RUN[:, s : s + w] = Rb" if atoms else ""
    for flag in ("parallel=True", "parallel=False"):
        name = "advance_par" if flag == "parallel=True" else "advance"
        loop = "numba.prange" if flag == "parallel=True" else "range"
        parts.append(f"""

@numba.njit({flag}, cache=True, error_model='numpy')
def {name}(X, K0, ERR, WORST, LO, HI, U, P, ha, hb, he, nsteps, factor, scale, REC, RUN, t0, h, step0, total, final, init, sample):
    \"\"\"Advance X (n, N) by ``nsteps`` DP5 steps in place (resumable: K0 carries f(X), FSAL).

    ERR/WORST: propagated and largest error per column; LO/HI (blocks, n): hull per block;
    REC (nsteps, n, N): the state after every step, if it has rows; RUN (atoms, N): the spec's
    running values, sampled after every step at time t0 + (step0 + j + 1)·h and written back if
    ``sample`` (with spec atoms RUN must have N columns even without ``sample``).
    \"\"\"
    count = X.shape[1]
    blocks = LO.shape[0]
    rec = REC.shape[0] > 0
{run_guard}
{nl.join(coefs)}
    for b in {loop}(blocks):
        s = b * {WIDTH}
        w = min(count, s + {WIDTH}) - s
        Xb = X[:, s : s + w].copy()
        Kb = np.empty(({n}, w))
        if not init:
            Kb[:, :] = K0[:, s : s + w]
        Eb = ERR[s : s + w].copy()
        Wb = WORST[s : s + w].copy()
        Lb = Xb.copy()
        Hb = Xb.copy()
        Ub = U[:, s : s + w].copy()
{run_copy}
        if init:
            for c in range(w):
{nl.join(first)}
        for j in range(nsteps):
            tj = t0 + (step0 + j + 1) * h
            last = final and step0 + j + 1 == total
            for c in range(w):
{nl.join(load)}
{nl.join(step)}
{nl.join(after)}
        X[:, s : s + w] = Xb
        K0[:, s : s + w] = Kb
        ERR[s : s + w] = Eb
        WORST[s : s + w] = Wb
{run_back}
        for q in range({n}):
            LO[b, q] = min(LO[b, q], Lb[q].min())
            HI[b, q] = max(HI[b, q], Hb[q].max())
""")
    return "\n".join(parts)


# --------------------------------------------------------------------------- loading and the cache


@dataclass
class Kernel:
    """A loaded kernel module; each variant (serial, parallel) is compiled or loaded on first use."""

    key: str
    path: Path
    module: ModuleType
    warm: bool  # numba's disk cache held machine code for it when it was loaded
    seconds: dict[str, float] = field(default_factory=dict)  # variant -> time to compile/load it

    def advance(self, parallel: bool) -> Any:
        """The kernel function, compiled (cold) or loaded from the disk cache (warm) on first use."""
        name = "advance_par" if parallel else "advance"
        fn = getattr(self.module, name)
        if name not in self.seconds:
            with _LOCK:
                if name not in self.seconds:
                    warm = is_cached(self.key, name)
                    started = time.perf_counter()
                    _warm_up(self.module, fn)
                    self.seconds[name] = time.perf_counter() - started
                    LOAD_LOG.append((self.key, name, self.seconds[name], warm))
        return fn


_LOADED: dict[str, Kernel] = {}
_FAILED: set[str] = set()
#: (key, variant, seconds to compile or load it, warm) of every kernel variant readied in this process
LOAD_LOG: list[tuple[str, str, float, bool]] = []
#: why a kernel could not be built (the engine then used numpy)
ERRORS: list[str] = []


def source_key(source: str) -> str:
    """Cache key of a generated module: its text, the code version and the Python version."""
    key = _KEYS.get(source)
    if key is None:
        key = hashlib.sha256(f"{CODE_VERSION}\n{sys.version_info[:2]}\n{source}".encode()).hexdigest()[:24]
        _KEYS[source] = key
    return key


_KEYS: dict[str, str] = {}
#: generated sources by (expressions in stable names, SpecCode): see kernel_source
SOURCES: dict[tuple, str] = {}
_CACHED: dict[tuple[str, str], bool] = {}


def kernel_source(dyn: SymbolicDynamics, spec: SpecCode | None = None, generate: bool = True) -> str | None:
    """Source of the compiled DP5 kernel for these expressions (and spec atoms), generated once per process.

    Memoised by the expressions themselves (in stable names), so equal dynamics built twice
    (a problem file read again) share one kernel; ``generate=False`` only looks it up.
    """
    key = (dyn.expression_key(), spec)  # SpecCode is frozen (hashable)
    source = SOURCES.get(key)
    if source is None and generate:
        source = module_source(dyn, spec)
        SOURCES[key] = source
    return source


def spec_code(spec: Spec) -> SpecCode | None:
    """The atoms of a spec as the kernel samples them (None: nothing to sample)."""
    from .spec import TIME

    atoms = spec.atoms
    return SpecCode(tuple(a.predicate.expr for a in atoms), tuple(a.kind for a in atoms), TIME) if atoms else None


def preload(dyn: SymbolicDynamics, spec: Spec | None = None, parallel: bool = True) -> list[tuple[str, str, float, bool]]:
    """Compile or load, ahead of a run, the kernels a search of these dynamics and spec uses.

    A long-lived process (the node's worker, the benchmark) calls it so that its first large run
    neither pays the compile nor falls back to numpy while the kernel is cold. Returns the
    LOAD_LOG entries it added: (key, variant, seconds, warm).
    """
    start = len(LOAD_LOG)
    for code in ([spec_code(spec)] if spec is not None else []) + [None]:
        source = kernel_source(dyn, code)
        kern = load(source) if source is not None else None
        if kern is not None and parallel and threads_for(PARALLEL_COLUMNS) > 1:
            kern.advance(True)
    return LOAD_LOG[start:]


def is_cached(key: str, variant: str = "advance", prefix: str = "rcv") -> bool:
    """Whether numba's disk cache holds machine code for this kernel variant (so loading it is cheap).

    Looked up once per process and variant (auto asks on every batch until the kernel is loaded).
    ``prefix``: the generated module's file prefix (``rca``: the augmented kernels).
    """
    memo = (key, variant if prefix == "rcv" else f"{prefix}:{variant}")
    known = _CACHED.get(memo)
    if known is None:
        folder = cache_dir() / "__pycache__"
        known = (cache_dir() / f"{prefix}_{key}.py").exists() and any(folder.glob(f"{prefix}_{key}.{variant}-*.nbi"))
        _CACHED[memo] = known
    return known


def import_generated(prefix: str, key: str, source: str) -> tuple[Any, Path]:
    """Write ``source`` under the cache dir as ``{prefix}_{key}.py`` (once, atomically) and import it.

    Rewriting an unchanged file would change its stamp and void numba's on-disk cache, so an equal file is
    kept; the module is registered in ``sys.modules`` because numba's cache resolves functions through it.
    The engine's kernels (prefix ``rcv``) and reach's interval interpreter (``rcr``, reach/jit.py) share this.
    """
    folder = cache_dir()
    folder.mkdir(parents=True, exist_ok=True)
    path = folder / f"{prefix}_{key}.py"
    if not path.exists() or path.read_text() != source:
        tmp = folder / f".{prefix}_{key}.{os.getpid()}.tmp"
        tmp.write_text(source)
        os.replace(tmp, path)
    spec = importlib.util.spec_from_file_location(f"{prefix}_{key}", path)
    assert spec is not None and spec.loader is not None
    module = importlib.util.module_from_spec(spec)
    sys.modules[spec.name] = module
    spec.loader.exec_module(module)
    return module, path


def load(source: str) -> Kernel | None:
    """Write, import and compile (or load from the cache) a generated module; None if that fails."""

    def build(key: str) -> Kernel:
        warm = is_cached(key)
        configure_llvm()
        module, path = import_generated("rcv", key, source)
        kernel = Kernel(key, path, module, warm)
        kernel.advance(False)  # compile errors surface here, not in the middle of a search
        return kernel

    return _load_once(_LOADED, source_key(source), build)


def _load_once(loaded: dict[str, Any], key: str, build: Callable[[str], Any]) -> Any | None:
    """``loaded[key]``, built once per process by ``build(key)``; None (and remembered) where numba is missing
    or building fails: an unsupported expression, an unwritable cache or a compiler error keeps the engine on numpy."""
    with _LOCK:
        if key in loaded:
            return loaded[key]
        if key in _FAILED or numba_module() is None:
            return None
        try:
            value = build(key)
        except Exception as exc:
            _FAILED.add(key)
            ERRORS.append(f"{key}: {type(exc).__name__}: {exc}")
            return None
        loaded[key] = value
        return value


def _warm_up(module: ModuleType, fn: Any) -> None:
    """Compile (or load) ``fn`` for the one signature the engine uses: C-contiguous float64 arrays."""
    n, m, q, p = (int(module.__dict__[k]) for k in ("N_STATES", "N_INPUTS", "N_ATOMS", "N_PARAMS"))
    fn(*_args(np.zeros((n, 1)), np.zeros((n, 1)), np.zeros((m, 1)), np.ones(max(p, 1)), 1.0, 1, 0.0, np.ones(n), np.zeros((q, 1))))


def _args(
    x: np.ndarray, k0: np.ndarray, u: np.ndarray, p: np.ndarray, h: float, nsteps: int, factor: float, scale: np.ndarray,
    run: np.ndarray, rec_steps: int = 0, t0: float = 0.0, step0: int = 0, total: int = 1, final: bool = False,
    init: bool = True, sample: bool = False,
) -> list[Any]:
    """The positional arguments of ``advance`` with fresh outputs (used by the warm-up)."""
    n, count = x.shape
    blocks = max(1, -(-count // WIDTH))
    ha, hb, he = coefficients(h)
    return [x, k0, np.zeros(count), np.zeros(count), np.full((blocks, n), np.inf), np.full((blocks, n), -np.inf), u, p,
            ha, hb, he, nsteps, factor, scale, np.zeros((rec_steps, n, count)), run, t0, h, step0, total, final, init, sample]


def coefficients(h: float) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """The Butcher coefficients with h folded in, computed as the numpy path does (h * a); memoised by h.

    Shared arrays, never written (kept writable: numba would compile a second specialisation for read-only ones).
    """
    known = _COEFFICIENTS.get(h)
    if known is None:
        known = _coefficients(h)
        if len(_COEFFICIENTS) >= 256:
            _COEFFICIENTS.pop(next(iter(_COEFFICIENTS)))
        _COEFFICIENTS[h] = known
    return known


#: coefficients by step size: a search calls the kernel with a handful of step sizes, many times each
_COEFFICIENTS: dict[float, tuple[np.ndarray, np.ndarray, np.ndarray]] = {}


def _coefficients(h: float) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    ha = np.zeros((6, 6))
    for i, row in enumerate(_A):
        for j, a in enumerate(row):
            ha[i, j] = h * a
    hb = np.array([h * b for b in _B])
    he = np.array([h * e for e in _E])
    return ha, hb, he


def module_source(dyn: SymbolicDynamics, spec: SpecCode | None) -> str:
    """The generated module, with its sizes as constants (the warm-up reads them)."""
    body = generate(dyn, spec)
    sizes = (f"\n\nN_STATES = {len(dyn.states)}\nN_INPUTS = {len(dyn.inputs)}\nN_PARAMS = {len(dyn.params)}\n"
             f"N_ATOMS = {len(spec.exprs) if spec else 0}\n")
    return body + sizes


def threads_for(columns: int) -> int:
    """Threads for a batch: every numba thread on large ones (override: $RC_VERIFIER_THREADS)."""
    numba = numba_module()
    if numba is None:
        return 1
    limit = int(numba.config.NUMBA_NUM_THREADS)
    env = os.environ.get(THREADS_ENV)
    if env:
        try:
            limit = max(1, min(limit, int(env)))
        except ValueError:
            pass
    return limit if columns >= PARALLEL_COLUMNS else 1


# --------------------------------------------------------------------------- the augmented (x, S) kernel
#
# The adaptive search integrates each cell's centre x̂ with its sensitivities S = ∂x/∂(x₀, u)
# (Ṡ = J_x(x̂) S + J_u(x̂) on the columns of the active segment's inputs) and samples, after every
# step, what its local bound needs (adaptive/sensitivity.py, SegmentAccumulator). On numpy each
# step costs ≈7 interpreter round trips of f, J and an einsum per stage; this kernel does one
# column (cell) at a time, all steps, the sampling included. The scheme is the numpy path's: the
# same tableau with h folded in the same way (coefficients()), every stage sum in the same order
# (a zero coefficient is skipped, as _combine skips it), the same FSAL, the error estimate of the
# x rows (the S rows' scale is 0) propagated as err·e^{Lh} + local. Only the sums inside J_x S and
# |S| h run in a fixed order where numpy's einsum chooses its own, and libm calls may differ in the
# last ulp: the results agree to rounding (test/test_adaptive_compiled.py), not always to the bit.

#: bump when the generated augmented code changes meaning (part of its cache key)
AUGMENTED_VERSION = 1
#: file prefix of the augmented kernels in the cache directory
AUGMENTED_PREFIX = "rca"


def _not_supported(code: str) -> None:
    if "Not supported" in code:
        raise ValueError(f"expression not printable for numba: {code.strip()[:120]}")


def augmented_source(
    dyn: SymbolicDynamics, jac_entries: list[sympy.Expr], spec: SpecCode | None, coords: list[list[int]],
) -> str:
    """The module of the augmented kernel: ``_rhs``, ``_jac`` (J_x then J_u, row-major), ``_h<k>`` and ``advance``.

    ``jac_entries`` are ∂f/∂x and ∂f/∂u as the numpy path evaluates them (DiracDelta already set to 0);
    ``coords`` the state coordinates each spec atom reads. Structurally zero Jacobian entries are
    left out of J_x S (numpy adds their exact zeros).
    """
    n, m, n_p = len(dyn.states), len(dyn.inputs), len(dyn.params)
    arg_syms, common, reduced = dyn.printable()
    args = [str(a) for a in arg_syms]
    names = dict(zip(dyn.all_symbols, arg_syms))
    entries = [sympy.sympify(e).xreplace(names) for e in jac_entries]
    if len(entries) != n * n + n * m:
        raise ValueError(f"{len(entries)} Jacobian entries for {n} states and {m} inputs")
    jcommon, jreduced = sympy.cse(entries, symbols=sympy.numbered_symbols("_j"))
    parts = [
        f'"""Generated by rc_verifier.core.compiled (augmented, version {AUGMENTED_VERSION}); do not edit."""',
        "import math", "import numba", "import numpy as np", "", "",
        "@numba.njit(inline='always', cache=True, error_model='numpy')",
        "def _nmin(a, b):", "    if a != a or b != b:", "        return a + b", "    return a if a <= b else b", "", "",
        "@numba.njit(inline='always', cache=True, error_model='numpy')",
        "def _nmax(a, b):", "    if a != a or b != b:", "        return a + b", "    return a if a >= b else b", "", "",
        _function("_rhs", args, common, reduced, scalar=False),
        "\n" + _function("_jac", args, jcommon, jreduced or [sympy.S.Zero], scalar=False),
    ]
    kinds: list[str] = []
    if spec is not None:
        pnames: dict[sympy.Basic, sympy.Symbol] = {s: arg_syms[i] for i, s in enumerate(dyn.states)}
        pnames[spec.time] = sympy.Symbol("_t")
        for k, expr in enumerate(spec.exprs):
            pcommon, preduced = sympy.cse([sympy.sympify(expr).xreplace(pnames)], symbols=sympy.numbered_symbols("_d"))
            parts.append("\n" + _function(f"_h{k}", [f"_s{i}" for i in range(n)] + ["_t"], pcommon, preduced, scalar=True))
            kinds.append(spec.kinds[k])
    if len(coords) != len(kinds):
        raise ValueError(f"{len(coords)} atom coordinate lists for {len(kinds)} atoms")
    _not_supported("\n".join(parts))
    xs = ", ".join(f"X[{q}]" for q in range(n))
    tail = [f"U[{r}]" for r in range(m)] + [f"PV[{i}]" for i in range(n_p)]
    call = ", ".join([xs, *tail]) if n else ", ".join(tail)
    js = ", ".join(f"j{e}" for e in range(n * n + n * m))
    # J_x S row by row, structurally zero entries left out; exact ±1 entries without the product
    rows = []
    for i in range(n):
        terms = []
        for j in range(n):
            e = entries[i * n + j]
            if e == 0:
                continue
            terms.append(f"S[{j}, p]" if e == 1 else f"(-S[{j}, p])" if e == -1 else f"j{i * n + j} * S[{j}, p]")
        total = terms[0] if terms else "0.0"
        for t in terms[1:]:
            total = f"({total} + {t})"
        rows.append(f"        KS[{i}, p] = {total}")
    ju = [f"    KS[{i}, col0 + {r}] += j{n * n + i * m + r}" for i in range(n) for r in range(m) if entries[n * n + i * m + r] != 0]
    ks = ", ".join(f"k{q}" for q in range(n))
    nl = "\n"
    parts.append(f"""

@numba.njit(cache=True, error_model='numpy')
def _deriv(X, S, U, PV, K, KS, col0):
    \"\"\"K = f(X), KS = J_x(X) S + J_u(X) on the columns col0.. of the segment's inputs.\"\"\"
    {ks}, = _rhs({call})
{nl.join(f"    K[{q}] = k{q}" for q in range(n))}
    {js}, = _jac({call})
    for p in range(S.shape[1]):
{nl.join(rows) if rows else "        pass"}
{nl.join(ju)}
""")
    # the sample after each step: |S| h, the hull, then per atom its centre value and linear bound
    sample = [f"            for i in range({n}):", "                acc = 0.0", "                for p in range(P):",
              "                    acc += abs(SX[i, p]) * HV[p]", "                MAG[i] = acc",
              "                HLO[i, c] = _nmin(HLO[i, c], XC[i] - MAG[i])", "                HHI[i, c] = _nmax(HHI[i, c], XC[i] + MAG[i])",
              "                DMAX[i, c] = _nmax(DMAX[i, c], MAG[i])"]
    xcs = ", ".join(f"XC[{q}]" for q in range(n))
    for a, kind in enumerate(kinds):
        if kind not in ("always", "eventually"):
            continue
        sample.append(f"            v = _h{a}({xcs + ', ' if n else ''}tj)")
        cs = coords[a]
        if cs:
            sample += [f"            best = MAG[{cs[0]}]", f"            pick = {cs[0]}"]
            for cq in cs[1:]:
                sample += [f"            if MAG[{cq}] > best:", f"                best = MAG[{cq}]", f"                pick = {cq}"]
            sample.append(f"            lin = v - LIP[{a}] * best")
        else:
            sample.append("            lin = v")
        better = "<" if kind == "always" else ">"
        sample.append(f"            if lin {better} AL[{a}, c]:")
        sample.append(f"                AL[{a}, c] = lin")
        if cs:
            sample += ["                for p in range(P):", f"                    AS[{a}, p, c] = LIP[{a}] * SX[pick, p] * HV[p]"]
        else:
            sample += ["                for p in range(P):", f"                    AS[{a}, p, c] = 0.0"]
        sample.append(f"            AC[{a}, c] = {'_nmin' if kind == 'always' else '_nmax'}(AC[{a}, c], v)")
    parts.append(f"""

@numba.njit(cache=True, error_model='numpy')
def advance(X, S, U, HV_ALL, PV, ha, hb, he, nsteps, factor, scale, col0, t0, h, LIP, ERR, WORST, AC, AL, AS, HLO, HHI,
            DMAX, start, stop):
    \"\"\"Advance columns start..stop-1 of X (n, N) and S (n, P, N) by ``nsteps`` DP5 steps, in place.

    ERR/WORST: propagated and largest error estimate of x per column. After every step (time
    t0 + (j + 1)·h) the sample updates, per column, the hull HLO/HHI of x̂ ∓ |S|h, its largest
    deviation DMAX, and per atom (always: min, eventually: max) the centre value AC, the linear
    bound AL and the shares AS at the sample that set AL; the caller has set them at the start.
    \"\"\"
    n = X.shape[0]
    P = S.shape[1]
    m = U.shape[0]
    K = np.empty((7, n))
    KS = np.empty((7, n, P))
    XC = np.empty(n)
    XS = np.empty(n)
    SX = np.empty((n, P))
    SS = np.empty((n, P))
    SY = np.empty((n, P))
    UC = np.empty(max(m, 1))
    HV = np.empty(P)
    MAG = np.empty(n)
    for c in range(start, stop):
        for q in range(n):
            XC[q] = X[q, c]
            for p in range(P):
                SX[q, p] = S[q, p, c]
        for r in range(m):
            UC[r] = U[r, c]
        for p in range(P):
            HV[p] = HV_ALL[p, c]
        err = ERR[c]
        worst = WORST[c]
        _deriv(XC, SX, UC, PV, K[0], KS[0], col0)
        for j in range(nsteps):
            for i in range(1, 6):
                for q in range(n):
                    v = XC[q]
                    for jj in range(i):
                        a = ha[i, jj]
                        if a != 0.0:
                            v = v + a * K[jj, q]
                    XS[q] = v
                    for p in range(P):
                        w = SX[q, p]
                        for jj in range(i):
                            a = ha[i, jj]
                            if a != 0.0:
                                w = w + a * KS[jj, q, p]
                        SS[q, p] = w
                _deriv(XS, SS, UC, PV, K[i], KS[i], col0)
            for q in range(n):
                v = XC[q]
                for jj in range(6):
                    b = hb[jj]
                    if b != 0.0:
                        v = v + b * K[jj, q]
                XS[q] = v
                for p in range(P):
                    w = SX[q, p]
                    for jj in range(6):
                        b = hb[jj]
                        if b != 0.0:
                            w = w + b * KS[jj, q, p]
                    SY[q, p] = w
            _deriv(XS, SY, UC, PV, K[6], KS[6], col0)
            local = 0.0
            for q in range(n):
                first = True
                e = 0.0
                for jj in range(7):
                    cf = he[jj]
                    if cf != 0.0:
                        if first:
                            e = K[jj, q] * cf
                            first = False
                        else:
                            e = e + K[jj, q] * cf
                local = max(local, abs(e) * scale[q])
            err = err * factor + local
            worst = max(worst, err)
            for q in range(n):
                XC[q] = XS[q]
                K[0, q] = K[6, q]
                for p in range(P):
                    SX[q, p] = SY[q, p]
                    KS[0, q, p] = KS[6, q, p]
            tj = t0 + (j + 1) * h
{nl.join(sample)}
        for q in range(n):
            X[q, c] = XC[q]
            for p in range(P):
                S[q, p, c] = SX[q, p]
        ERR[c] = err
        WORST[c] = worst
""")
    sizes = f"\n\nN_STATES = {n}\nN_INPUTS = {m}\nN_PARAMS = {n_p}\nN_ATOMS = {len(kinds)}\n"
    return "\n".join(parts) + sizes


_AUGMENTED: dict[str, Any] = {}
#: augmented sources by (expressions, Jacobian entries, spec, coordinates), generated once per process
AUGMENTED_SOURCES: dict[tuple, str] = {}


def augmented_kernel_source(
    dyn: SymbolicDynamics, jac_entries: list[sympy.Expr], spec: SpecCode | None, coords: list[list[int]],
) -> str:
    """:func:`augmented_source`, memoised by the expressions (equal dynamics built twice share one kernel)."""
    key = (dyn.expression_key(), spec, tuple(tuple(c) for c in coords))
    source = AUGMENTED_SOURCES.get(key)
    if source is None:
        source = augmented_source(dyn, jac_entries, spec, coords)
        AUGMENTED_SOURCES[key] = source
    return source


def augmented_cached(source: str) -> bool:
    """Whether the augmented kernel of this source is loaded in this process or has machine code on disk."""
    key = source_key(source)
    return key in _AUGMENTED or is_cached(key, "advance", AUGMENTED_PREFIX)


def augmented_loaded(source: str) -> bool:
    return source_key(source) in _AUGMENTED


def load_augmented(source: str) -> Any | None:
    """The augmented kernel's ``advance``, compiled or loaded from the disk cache; None if that fails (numpy then)."""

    def build(key: str) -> Any:
        warm = is_cached(key, "advance", AUGMENTED_PREFIX)
        configure_llvm()
        module, _ = import_generated(AUGMENTED_PREFIX, key, source)
        started = time.perf_counter()
        _warm_up_augmented(module)
        LOAD_LOG.append((key, "augmented", time.perf_counter() - started, warm))
        return module.advance

    return _load_once(_AUGMENTED, source_key(source), build)


def _warm_up_augmented(module: ModuleType) -> None:
    """Compile (or load) ``advance`` for the one signature the engine uses: C-contiguous float64 arrays."""
    n, m, q, p = (int(module.__dict__[k]) for k in ("N_STATES", "N_INPUTS", "N_ATOMS", "N_PARAMS"))
    dims = n + m
    ha, hb, he = coefficients(1.0)
    z = np.zeros
    module.advance(z((n, 1)), z((n, dims, 1)), z((m, 1)), z((dims, 1)), np.ones(max(p, 1)), ha, hb, he, 1, 1.0, np.ones(n), n,
                   0.0, 1.0, z(q), z(1), z(1), z((q, 1)), z((q, 1)), z((q, dims, 1)), z((n, 1)), z((n, 1)), z((n, 1)), 0, 1)
