"""Fixed-step Dormand–Prince 5(4) over whole batches of segments, with error estimates.

Every node of a frontier is integrated at once as an (n, N) array: the inputs are constant
over a segment, so one call advances every (node, input) pair. The embedded 4th-order
solution gives a local error estimate per step (it estimates the error of the 4th-order
result, which over-estimates that of the 5th-order result we keep). Local errors are
propagated to the end of the segment with the growth rate of the transformed system,
e_{j+1} = e^{L h} e_j + le_j, measured in transformed coordinates (x̄ = T_x⁻¹ x).
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass

import numpy as np

from .dynamics import BatchRHS
from .errors import NumericalError

# Dormand–Prince coefficients
_A = (
    (),
    (1 / 5,),
    (3 / 40, 9 / 40),
    (44 / 45, -56 / 15, 32 / 9),
    (19372 / 6561, -25360 / 2187, 64448 / 6561, -212 / 729),
    (9017 / 3168, -355 / 33, 46732 / 5247, 49 / 176, -5103 / 18656),
)
_B = (35 / 384, 0.0, 500 / 1113, 125 / 192, -2187 / 6784, 11 / 84)
_E = (71 / 57600, 0.0, -71 / 16695, 71 / 1920, -17253 / 339200, 22 / 525, -1 / 40)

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

    def __init__(self, n: int, width: int, h: float, scale: np.ndarray) -> None:
        self.stage = np.empty((n, width))
        self.tmp = np.empty((n, width))
        self.local = np.empty((n, width))
        self.local_err = np.empty(width)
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
            np.add(base if first else out, tmp, out=out)
        first = False
    if first:
        out[...] = 0.0 if base is None else base


def _step(
    f: BatchRHS, x: np.ndarray, u: np.ndarray, k1: np.ndarray, x_new: np.ndarray, err: np.ndarray, err_max: np.ndarray,
    factor: float, w: _Workspace,
) -> np.ndarray:
    """One DP5 step of one block: writes x_new, updates err/err_max, returns f(x_new) (FSAL)."""
    k = [k1]
    for i in range(1, 6):
        _combine(w.stage, x, w.a[i], k, w.tmp)
        k.append(f(w.stage, u))
    _combine(x_new, x, w.b, k, w.tmp)
    k.append(f(x_new, u))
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


def integrate_segments(
    f: BatchRHS,
    x0: np.ndarray,
    u: np.ndarray,
    dt: float,
    steps: int,
    growth: float,
    inv_tx: np.ndarray,
    hook: SampleHook | None = None,
) -> SegmentResult:
    """Advance x0 (n, N) under constant inputs u (m, N) for ``dt`` with ``steps`` DP5 steps.

    ``growth`` is the Lipschitz constant used to propagate local errors (transformed
    coordinates); ``inv_tx`` the diagonal of T_x⁻¹ that converts errors to them. ``hook``
    gets a fresh (n, N) array after every step (it may keep it).

    Columns are processed in cache-sized blocks with preallocated buffers; every column sees
    exactly the operations of the plain full-width loop, in the same order, so the results
    are the same bits. Without a hook each block runs all its steps at once (nothing leaves
    the cache); with one, every step sweeps all blocks so the hook sees the whole batch.
    """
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
    space = _Workspace(n, width, h, inv_tx[:, None].astype(np.float64))
    if hook is None:
        x_end = np.empty_like(x)
        xa, xb = np.empty((n, width)), np.empty((n, width))
        for s, e in blocks:
            w = space.view(e - s)
            cur, nxt = xa[:, : e - s], xb[:, : e - s]
            cur[...] = x[:, s:e]
            ub = u[:, s:e] if cols else u
            eb, mb = err[s:e], err_max[s:e]
            k1 = f(cur, ub)
            for _ in range(steps):
                k1 = _step(f, cur, ub, k1, nxt, eb, mb, factor, w)
                cur, nxt = nxt, cur
                _hull(cur, lo, hi)
            x_end[:, s:e] = cur
        x = x_end
    else:
        k1s = [f(x[:, s:e], u[:, s:e] if cols else u) for s, e in blocks]
        for step in range(steps):
            x_new = np.empty_like(x)
            for b, (s, e) in enumerate(blocks):
                ub = u[:, s:e] if cols else u
                k1s[b] = _step(f, x[:, s:e], ub, k1s[b], x_new[:, s:e], err[s:e], err_max[s:e], factor, space.view(e - s))
            x = x_new
            _hull(x, lo, hi)
            hook(x, (step + 1) * h)
    if not np.all(np.isfinite(x)):
        bad = int(np.count_nonzero(~np.all(np.isfinite(x), axis=0)))
        raise NumericalError(f"{bad} trajectories became non-finite (the dynamics blow up within a segment)")
    return SegmentResult(x, err, err_max, lo, hi)
