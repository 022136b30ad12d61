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
    coordinates); ``inv_tx`` the diagonal of T_x⁻¹ that converts errors to them.
    """
    h = dt / steps
    x = np.array(x0, dtype=np.float64, copy=True)
    n, count = x.shape
    err = np.zeros(count)
    err_max = np.zeros(count)
    factor = float(np.exp(growth * h))
    lo = x.min(axis=1) if count else np.full(n, np.inf)
    hi = x.max(axis=1) if count else np.full(n, -np.inf)
    k1 = f(x, u)
    scale = inv_tx[:, None]
    for step in range(steps):
        k = [k1]
        for i in range(1, 6):
            stage = x.copy()
            for j, a in enumerate(_A[i]):
                if a != 0.0:
                    stage += (h * a) * k[j]
            k.append(f(stage, u))
        x_new = x.copy()
        for j, b in enumerate(_B):
            if b != 0.0:
                x_new += (h * b) * k[j]
        k7 = f(x_new, u)
        k.append(k7)
        local = np.zeros_like(x)
        for j, e in enumerate(_E):
            if e != 0.0:
                local += (h * e) * k[j]
        local_err = np.max(np.abs(local) * scale, axis=0) if n else np.zeros(count)
        err = err * factor + local_err
        np.maximum(err_max, err, out=err_max)
        x, k1 = x_new, k7
        if count:
            np.minimum(lo, x.min(axis=1), out=lo)
            np.maximum(hi, x.max(axis=1), out=hi)
        if hook is not None:
            hook(x, (step + 1) * h)
    if not np.all(np.isfinite(x)):
        bad = int(np.count_nonzero(~np.all(np.isfinite(x), axis=0)))
        raise FloatingPointError(f"{bad} trajectories became non-finite (the dynamics blow up within a segment)")
    return SegmentResult(x, err, err_max, lo, hi)
