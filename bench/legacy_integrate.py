"""The engine's integrate_segments as it was before its buffer rewrite (no temporaries) (verbatim loop).

Kept so the benchmark can time before/after in one process and check the new code gives
the same bits; not used by the engine.
"""

from __future__ import annotations

import numpy as np

from rc_verifier.core.dynamics import BatchRHS
from rc_verifier.core.errors import NumericalError
from rc_verifier.core.integrate import SampleHook, SegmentResult
from rc_verifier.core.tableau import A as _A
from rc_verifier.core.tableau import B as _B
from rc_verifier.core.tableau import E as _E


def integrate_segments_before(
    f: BatchRHS,
    x0: np.ndarray,
    u: np.ndarray,
    dt: float,
    steps: int,
    growth: float,
    inv_tx: np.ndarray,
    hook: SampleHook | None = None,
    **_later: object,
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
        raise NumericalError(f"{bad} trajectories became non-finite (the dynamics blow up within a segment)")
    return SegmentResult(x, err, err_max, lo, hi)
