"""Fixed-step Dormand–Prince 5(4) over whole batches of segments, with error estimates.

Every node of a frontier is integrated at once as an (n, N) array: the inputs are constant
over a segment, so one call advances every (node, input) pair. The embedded 4th-order
solution gives a local error estimate per step (it estimates the error of the 4th-order
result, which over-estimates that of the 5th-order result we keep). Local errors are
propagated to the end of the segment with the growth rate of the transformed system,
e_{j+1} = e^{L h} e_j + le_j, measured in transformed coordinates (x̄ = T_x⁻¹ x).
"""

from __future__ import annotations

import threading
import time
from collections.abc import Callable
from dataclasses import dataclass
from typing import cast

import numpy as np

from . import compiled
from .compiled import SpecCode
from .dynamics import BatchRHS, SymbolicRHS
from .errors import NumericalError
from .tableau import A as _A
from .tableau import B as _B
from .tableau import E as _E

#: called after every step with (states (n, N), time offset within the segment)
SampleHook = Callable[[np.ndarray, float], None]


@dataclass
class SegmentResult:
    """End states of a batch of segments and their error bounds (transformed infinity norm)."""

    x_end: np.ndarray
    err_end: np.ndarray  # (N,) error at the segment end
    err_max: np.ndarray  # (N,) largest error at any sample of the segment
    lo: np.ndarray  # (n,) smallest value of each state at any sample
    hi: np.ndarray  # (n,) largest value


#: columns·states per block: one block's stage buffers stay in the L2 cache (measured best
#: between 8k and 32k elements on 2-MiB-L2 Xeons; full 262k-column frontiers are ~2.5× slower)
BLOCK_ELEMENTS = 16384


class _Workspace:
    """Preallocated buffers of one block, and the step coefficients with h folded in."""

    def __init__(self, n: int, width: int, h: float, scale: np.ndarray, into: bool) -> None:
        self.stage = np.empty((n, width))
        self.tmp = np.empty((n, width))
        self.local = np.empty((n, width))
        self.local_err = np.empty(width)
        # stage derivatives k2..k6 written in place when f accepts out= (SymbolicRHS); else fresh arrays
        self.ks: list[np.ndarray] | None = [np.empty((n, width)) for _ in range(5)] if into else None
        # identity transformation: multiplying by 1.0 is exact, so the pass can be skipped
        self.scale: np.ndarray | None = None if bool(np.all(scale == 1.0)) else scale
        self.a = [[(j, h * a) for j, a in enumerate(row) if a != 0.0] for row in _A]
        self.b = [(j, h * b) for j, b in enumerate(_B) if b != 0.0]
        self.e = [(j, h * e) for j, e in enumerate(_E) if e != 0.0]

    def view(self, width: int) -> _Workspace:
        """The same buffers cut to a narrower (last) block."""
        if width == self.stage.shape[1]:
            return self
        out = object.__new__(_Workspace)
        out.stage, out.tmp, out.local = self.stage[:, :width], self.tmp[:, :width], self.local[:, :width]
        out.ks = None if self.ks is None else [k[:, :width] for k in self.ks]
        out.local_err, out.scale, out.a, out.b, out.e = self.local_err[:width], self.scale, self.a, self.b, self.e
        return out


def _combine(out: np.ndarray, base: np.ndarray | None, terms: list[tuple[int, float]], k: list[np.ndarray], tmp: np.ndarray) -> None:
    """out = base + Σ c_j k_j, term by term in the old code's order (so the bits are the same)."""
    first = True
    for j, c in terms:
        if first and base is None:
            np.multiply(k[j], c, out=out)
        else:
            np.multiply(k[j], c, out=tmp)
            np.add(out if not first or base is None else base, tmp, out=out)
        first = False
    if first:
        out[...] = 0.0 if base is None else base


def _step(
    f: BatchRHS, x: np.ndarray, u: np.ndarray, k1: np.ndarray, x_new: np.ndarray, err: np.ndarray, err_max: np.ndarray,
    factor: float, w: _Workspace, k7: np.ndarray | None = None,
) -> np.ndarray:
    """One DP5 step of one block: writes x_new, updates err/err_max, returns f(x_new) (FSAL).

    With ``w.ks`` (f takes out=) the stages go into the workspace and f(x_new) into ``k7``.
    """
    k = [k1]
    for i in range(1, 6):
        _combine(w.stage, x, w.a[i], k, w.tmp)
        k.append(f(w.stage, u) if w.ks is None else f(w.stage, u, out=w.ks[i - 1]))  # type: ignore[call-arg]
    _combine(x_new, x, w.b, k, w.tmp)
    k.append(f(x_new, u) if w.ks is None or k7 is None else f(x_new, u, out=k7))  # type: ignore[call-arg]
    _combine(w.local, None, w.e, k, w.tmp)
    np.abs(w.local, out=w.local)
    if w.scale is not None:
        np.multiply(w.local, w.scale, out=w.local)
    np.max(w.local, axis=0, out=w.local_err)
    np.multiply(err, factor, out=err)
    err += w.local_err
    np.maximum(err_max, err, out=err_max)
    return k[6]


def _hull(x: np.ndarray, lo: np.ndarray, hi: np.ndarray) -> None:
    np.minimum(lo, x.min(axis=1), out=lo)
    np.maximum(hi, x.max(axis=1), out=hi)


@dataclass
class SpecSampler:
    """What the search's sample hook does, in a form the compiled kernel can run itself.

    ``running`` (atoms, N) is updated in place exactly as the hook would: after every step,
    min with h_k(x, t0 + offset) for ``always``, max for ``eventually``, and for ``final``
    atoms the value at the last step when ``final``. ``poll`` is called between groups of
    steps (the search raises Cancelled from it). The numpy path ignores the sampler and calls
    the hook instead, so either way every step is sampled.
    """

    spec: SpecCode
    running: np.ndarray
    t0: float
    final: bool
    poll: Callable[[], None] | None = None


def integrate_segments(
    f: BatchRHS,
    x0: np.ndarray,
    u: np.ndarray,
    dt: float,
    steps: int,
    growth: float,
    inv_tx: np.ndarray,
    hook: SampleHook | None = None,
    *,
    sampler: SpecSampler | None = None,
    kernel: str | None = None,
    expected_column_steps: float = 0.0,
    done_column_steps: float = 0.0,
    deadline: float | None = None,
) -> SegmentResult:
    """Advance x0 (n, N) under constant inputs u (m, N) for ``dt`` with ``steps`` DP5 steps.

    ``growth`` is the Lipschitz constant used to propagate local errors (transformed
    coordinates); ``inv_tx`` the diagonal of T_x⁻¹ that converts errors to them. ``hook``
    gets a fresh (n, N) array after every step (it may keep it).

    ``kernel`` (numpy | numba | auto, default $RC_VERIFIER_KERNEL or auto) picks the
    integrator; the compiled one (rc_verifier.core.compiled) exists for symbolic dynamics and
    is used by auto only for runs large enough to pay for it (``expected_column_steps``: the
    predicted work of the whole run, so its first batch may already load a cached kernel;
    ``done_column_steps``: what the run has integrated so far, since a cold compile is started
    only once a run has shown it is long: a prediction can be far too high for a run that
    stops at its first counterexample). When the kernel runs with a ``sampler``, the spec is
    sampled inside the kernel and ``hook`` is not called. ``deadline`` (time.perf_counter()) keeps
    auto from starting a cold compile (10–20 s, not interruptible) that would end after it.

    numpy: columns are processed in cache-sized blocks with preallocated buffers; every column sees
    exactly the operations of the plain full-width loop, in the same order, so the results
    are the same bits. Without a hook each block runs all its steps at once (nothing leaves
    the cache); with one, every step sweeps all blocks so the hook sees the whole batch.
    """
    x0 = np.asarray(x0)
    count = x0.shape[1] if x0.ndim == 2 else 0
    # a trajectory that leaves f's domain (1/x at x = 0) becomes inf/NaN: that is reported below as one
    # NumericalError naming its start, so numpy's RuntimeWarnings would only repeat it on stderr
    with np.errstate(divide="ignore", invalid="ignore", over="ignore"):
        if steps > 0 and count and x0.shape[0]:
            picked = _pick_kernel(f, count * steps, kernel, expected_column_steps, sampler, done_column_steps, deadline)
            if picked is not None:
                out = _integrate_compiled(picked[0], picked[1], cast(SymbolicRHS, f), x0, u, dt, steps, growth, inv_tx, hook, sampler)
                _check_finite(out.x_end, x0)
                return out
        out = _integrate_numpy(f, x0, u, dt, steps, growth, inv_tx, hook)
    _check_finite(out.x_end, x0)
    return out


def _check_finite(x: np.ndarray, x0: np.ndarray) -> None:
    """NumericalError if any trajectory ended non-finite, naming how many and where the first one started.

    One pass and no temporary in the usual case: a sum is finite only if every entry is.
    """
    if x.size == 0 or np.isfinite(x.sum()) or np.all(np.isfinite(x)):
        return
    bad = ~np.all(np.isfinite(x), axis=0)
    first = np.asarray(x0)[:, int(np.argmax(bad))]
    start = ", ".join(f"{v:.6g}" for v in first)
    raise NumericalError(f"{int(np.count_nonzero(bad))} trajectories became non-finite (the dynamics blow up within a "
                         f"segment), the first from state ({start})")


#: a cold compile is not started with less time than this left before a deadline (measured 10–20 s)
COLD_COMPILE_S = 30.0
#: nor a cached kernel loaded into a process that has not loaded it yet (numba's import and the load ≈ 1 s)
LOAD_S = 2.0


def _pick_kernel(
    f: BatchRHS, work: float, choice: str | None, expected: float, sampler: SpecSampler | None, done: float = 0.0,
    deadline: float | None = None,
) -> tuple[compiled.Kernel, bool] | None:
    """The compiled kernel if it is asked for (numba) or pays (auto), else None (numpy).

    The flag says whether its parallel variant may be compiled if it is not cached (it costs
    as much again as the serial one).
    """
    mode = compiled.kernel_choice(choice)
    if mode == "numpy" or not isinstance(f, SymbolicRHS):
        return None
    if mode == "auto" and work < compiled.AUTO_LOADED_COLUMN_STEPS:
        return None
    code = sampler.spec if sampler is not None else None
    total = max(work, expected)
    if mode == "auto" and total < compiled.AUTO_WARM_IMPORTED_COLUMN_STEPS:
        # a small run: only a kernel already loaded in this process pays (not even generating its source)
        known = compiled.kernel_source(f.dynamics, code, generate=False)
        if known is None or compiled.source_key(known) not in compiled._LOADED:
            return None
    source = compiled.kernel_source(f.dynamics, code)
    assert source is not None
    if mode == "auto" and compiled.source_key(source) not in compiled._LOADED:
        # decided before numba is imported: importing it alone costs ≈0.3 s
        key = compiled.source_key(source)
        if total < compiled.auto_threshold(key):
            return None
        if not compiled.is_cached(key) and done + work < compiled.AUTO_COLD_AFTER_COLUMN_STEPS:
            return None
        if deadline is not None and deadline - time.perf_counter() < (LOAD_S if compiled.is_cached(key) else COLD_COMPILE_S):
            return None  # importing numba and loading even a cached kernel takes ≈ 1 s, and cannot be interrupted
    if not compiled.available():
        return None
    kern = compiled.load(source)
    roomy = deadline is None or deadline - time.perf_counter() >= COLD_COMPILE_S  # the parallel variant may be a cold compile
    return None if kern is None else (kern, (mode == "numba" or total >= compiled.AUTO_COLD_COLUMN_STEPS) and roomy)


#: elements of recorded states handed to a hook per kernel call (16 MiB)
RECORD_ELEMENTS = 1 << 21
#: column-steps per kernel call between two polls of a sampler (cancellation latency ≈ 0.1 s)
POLL_COLUMN_STEPS = 2.0e7
_PARALLEL_LOCK = threading.Lock()


class _ThreadChooser:
    """Serial or parallel kernel for a batch, whichever has been faster lately at that batch size.

    Measured on this 2-core machine: on a quiet machine both cores give 1.4–1.9× from 2k columns
    (paper-3, lane-keeping), but on quadrotor6 a 12k-column batch inside a search ran slower in
    parallel while its 3k-column batch ran faster; while other jobs load the machine, the parallel
    kernel waits for a preempted worker and runs 0.1–0.9× as fast. So both are timed (column-steps/s,
    moving average) per size class (columns by powers of two), the first call of each untimed
    (thread start-up, first dispatch), the faster is used, and the other is re-tried every
    ``PROBE_EVERY`` batches of that class (a parallel probe under load may cost ≈10× a serial
    batch, so probes are rare). Either gives the same bits.
    """

    PROBE_EVERY = 64
    GAIN = 1.2  # parallel must have been this much faster to be preferred

    def __init__(self) -> None:
        self.rate: dict[tuple[int, bool], float] = {}
        self.seen: dict[tuple[int, bool], int] = {}  # calls recorded, the untimed first one included
        self.calls: dict[int, int] = {}
        self.force: bool | None = None  # the benchmark times each variant on its own

    @staticmethod
    def size_class(columns: int) -> int:
        return max(1, int(columns)).bit_length()

    def parallel(self, columns: int) -> bool:
        if self.force is not None:
            return self.force
        size = self.size_class(columns)
        self.calls[size] = self.calls.get(size, 0) + 1
        for choice in (False, True):
            if self.seen.get((size, choice), 0) < 3:  # the warm-up call and two timed ones
                return choice
        best = self.rate[(size, True)] > self.GAIN * self.rate[(size, False)]
        return (not best) if self.calls[size] % self.PROBE_EVERY == 0 else best

    def record(self, columns: int, parallel: bool, rate: float) -> None:
        key = (self.size_class(columns), parallel)
        seen = self.seen.get(key, 0)
        self.seen[key] = seen + 1
        if seen:  # the first call is not timed
            self.rate[key] = rate if seen == 1 else 0.7 * self.rate[key] + 0.3 * rate


_CHOOSER = _ThreadChooser()


class _Scratch:
    """The kernel's FSAL buffer (f at the current state, (n, N)), kept per thread between calls.

    It never leaves ``_integrate_compiled``, so reusing it changes nothing; a fresh one per call cost
    a page fault per 4 KiB on large batches (an (6, 262144) buffer is 12.6 MB, returned to the
    system by numpy's allocator on every free). A buffer is taken out while in use, so a nested call
    (a hook that integrates) gets a fresh one.
    """

    MAX_ELEMENTS = 1 << 22  # larger batches allocate (32 MiB kept per thread at most)

    def __init__(self) -> None:
        self.local = threading.local()

    def take(self, shape: tuple[int, int]) -> np.ndarray:
        kept: np.ndarray | None = getattr(self.local, "buffer", None)
        if kept is not None and kept.size >= shape[0] * shape[1]:
            self.local.buffer = None
            return kept[: shape[0] * shape[1]].reshape(shape)
        return np.empty(shape)

    def give(self, buffer: np.ndarray) -> None:
        base = buffer if buffer.base is None else buffer.base
        kept = getattr(self.local, "buffer", None)
        if base.size <= self.MAX_ELEMENTS and (kept is None or kept.size < base.size):
            self.local.buffer = base.reshape(-1)


_SCRATCH = _Scratch()


def _plain(a: np.ndarray) -> np.ndarray:
    """``a`` itself if it is C-contiguous, writable float64, else such a copy."""
    return np.require(a, dtype=np.float64, requirements=["C", "W"])


def _integrate_compiled(
    kern: compiled.Kernel, cold_parallel: bool, f: SymbolicRHS, x0: np.ndarray, u: np.ndarray, dt: float, steps: int, growth: float,
    inv_tx: np.ndarray, hook: SampleHook | None, sampler: SpecSampler | None,
) -> SegmentResult:
    """The numba kernel, in groups of steps: a hook gets every step's state, a sampler runs inside."""
    h = dt / steps
    x = np.array(x0, dtype=np.float64, copy=True, order="C")
    n, count = x.shape
    m = len(f.dynamics.inputs)
    # every array C-contiguous, float64 and writable: numba compiles one specialisation per array
    # type, and a read-only view (np.broadcast_to) would cost a second compile (seconds)
    u_arr = np.asarray(u, dtype=np.float64)
    # already (m, N): used as it is when C-contiguous and writable (a broadcast view is read-only: a copy)
    uu = _plain(u_arr if u_arr.shape == (m, count) else np.broadcast_to(u_arr, (m, count)))
    pvals = np.array(f.params or (0.0,), dtype=np.float64)
    ha, hb, he = compiled.coefficients(h)
    factor = float(np.exp(growth * h))
    scale = _plain(np.asarray(inv_tx, dtype=np.float64).reshape(n))
    blocks = max(1, -(-count // compiled.WIDTH))
    k0 = _SCRATCH.take((n, count))
    err, err_max = np.zeros(count), np.zeros(count)
    lo_b, hi_b = np.full((blocks, n), np.inf), np.full((blocks, n), -np.inf)
    sample = sampler is not None
    if sampler is not None:
        run = _plain(sampler.running)
        group = max(1, min(steps, int(POLL_COLUMN_STEPS // count)))
        t0, final = float(sampler.t0), bool(sampler.final)
    else:
        run = np.zeros((0, count))
        group = max(1, min(steps, RECORD_ELEMENTS // (n * count))) if hook is not None else steps
        t0, final = 0.0, False
    threads = compiled.threads_for(count)
    ready = "advance_par" in kern.seconds or cold_parallel or compiled.is_cached(kern.key, "advance_par")
    parallel = threads > 1 and ready and _CHOOSER.parallel(count) and _PARALLEL_LOCK.acquire(blocking=False)  # workqueue is not re-entrant
    numba = compiled.numba_module() if parallel else None  # a compiled kernel implies numba is there
    saved = 0
    try:
        if numba is not None:
            saved = numba.get_num_threads()
            numba.set_num_threads(threads)
        advance = kern.advance(parallel)
        started = time.perf_counter()
        done = 0
        while done < steps:
            todo = min(group, steps - done)
            rec = np.empty((todo, n, count)) if hook is not None and not sample else np.empty((0, n, count))
            advance(x, k0, err, err_max, lo_b, hi_b, uu, pvals, ha, hb, he, todo, factor, scale, rec, run,
                    t0, h, done, steps, final, done == 0, sample)
            if hook is not None and not sample:
                for j in range(todo):
                    hook(rec[j], (done + j + 1) * h)
            done += todo
            if sampler is not None and sampler.poll is not None and done < steps:
                sampler.poll()
        if threads > 1 and ready:
            _CHOOSER.record(count, parallel, count * steps / max(time.perf_counter() - started, 1e-9))
    finally:
        _SCRATCH.give(k0)
        if numba is not None:
            numba.set_num_threads(saved)
        if parallel:
            _PARALLEL_LOCK.release()
    if sampler is not None and run is not sampler.running:
        sampler.running[...] = run
    # the kernel's hull starts from the initial states (each block's Lb/Hb is a copy of them): no pass of its own here
    lo, hi = lo_b.min(axis=0), hi_b.max(axis=0)
    return SegmentResult(x, err, err_max, lo, hi)  # integrate_segments checks that every column is finite


def _integrate_numpy(
    f: BatchRHS, x0: np.ndarray, u: np.ndarray, dt: float, steps: int, growth: float, inv_tx: np.ndarray, hook: SampleHook | None,
) -> SegmentResult:
    """The numpy integrator (see integrate_segments)."""
    h = dt / steps
    x = np.array(x0, dtype=np.float64, copy=True, order="C")
    n, count = x.shape
    err = np.zeros(count)
    err_max = np.zeros(count)
    factor = float(np.exp(growth * h))
    lo = x.min(axis=1) if count else np.full(n, np.inf)
    hi = x.max(axis=1) if count else np.full(n, -np.inf)
    if n == 0 or count == 0:
        # nothing to integrate (no f call can change anything), but the hook still sees every step
        for step in range(steps):
            if hook is not None:
                hook(x, (step + 1) * h)
        return SegmentResult(x, err, err_max, lo, hi)
    u = np.asarray(u, dtype=np.float64)
    cols = u.ndim == 2 and u.shape[1] == count  # else u broadcasts (e.g. (m, 1)): pass it whole
    width = min(count, max(256, BLOCK_ELEMENTS // n))
    blocks = [(s, min(count, s + width)) for s in range(0, count, width)]
    into = isinstance(f, SymbolicRHS)
    space = _Workspace(n, width, h, inv_tx[:, None].astype(np.float64), into)
    if hook is None:
        x_end = np.empty_like(x)
        xa, xb = np.empty((n, width)), np.empty((n, width))
        ka, kb = (np.empty((n, width)), np.empty((n, width))) if into else (None, None)
        for s, e in blocks:
            w = space.view(e - s)
            cur, nxt = xa[:, : e - s], xb[:, : e - s]
            cur[...] = x[:, s:e]
            ub = u[:, s:e] if cols else u
            eb, mb = err[s:e], err_max[s:e]
            if into:
                k1, spare = f(cur, ub, out=ka[:, : e - s]), kb[:, : e - s]  # type: ignore[call-arg,index]
            else:
                k1, spare = f(cur, ub), None
            for _ in range(steps):
                k_new = _step(f, cur, ub, k1, nxt, eb, mb, factor, w, spare)
                if into:
                    spare = k1
                k1 = k_new
                cur, nxt = nxt, cur
                _hull(cur, lo, hi)
            x_end[:, s:e] = cur
        x = x_end
    else:
        k1s = [f(x[:, s:e], u[:, s:e] if cols else u) for s, e in blocks]
        spares: list[np.ndarray | None] = [np.empty_like(k) for k in k1s] if into else [None] * len(blocks)
        for step in range(steps):
            x_new = np.empty_like(x)
            for b, (s, e) in enumerate(blocks):
                ub = u[:, s:e] if cols else u
                k_new = _step(f, x[:, s:e], ub, k1s[b], x_new[:, s:e], err[s:e], err_max[s:e], factor, space.view(e - s), spares[b])
                if into:
                    spares[b] = k1s[b]
                k1s[b] = k_new
            x = x_new
            _hull(x, lo, hi)
            hook(x, (step + 1) * h)
    return SegmentResult(x, err, err_max, lo, hi)  # integrate_segments checks that every column is finite
