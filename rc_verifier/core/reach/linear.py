"""Validated e^{Ah} and ∫₀ʰ e^{As} ds by truncated Taylor series with a rigorous remainder.

Why not scipy's expm: its result carries no error bound. Here the series is summed to order p,
the tail is bounded in the ∞-norm, ‖Σ_{k>p} M^k/k!‖ ≤ ‖M‖^{p+1}/(p+1)! / (1 − ‖M‖/(p+2)) for
‖M‖ < p + 2, and the rounding of the partial sums is bounded by γ·Σ|M|^k/k! (docs/reach.md).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from .zonotope import U, safe_up


@dataclass
class LinearFlow:
    """Ê ≈ e^{Ah}, P̂ ≈ ∫₀ʰ e^{As} ds and element-wise error bounds, plus ∫₀ʰ |e^{As}| ds ≤ Pabs."""

    e: np.ndarray
    e_err: np.ndarray
    p: np.ndarray
    p_err: np.ndarray
    pabs: np.ndarray


def _norm_inf(m: np.ndarray) -> float:
    return float(safe_up(np.abs(m).sum(axis=1).max())) if m.size else 0.0


#: the series stops at the first order whose tail bound is below this (or at MAX_ORDER): the tail is added
#: to the error bounds whatever the order, so the order affects tightness and time only
TAIL_TARGET = 1e-18
MIN_ORDER, MAX_ORDER = 4, 30


def _tail(nm: float, p: int) -> float:
    """‖Σ_{k>p} M^k/k!‖ ≤ ‖M‖^{p+1}/(p+1)! / (1 − ‖M‖/(p+2)), for ‖M‖ < p + 2."""
    return nm ** (p + 1) / math.factorial(p + 1) / (1.0 - nm / (p + 2))


def series_order(nm: float) -> int:
    """The smallest order in [MIN_ORDER, MAX_ORDER] whose tail bound is ≤ TAIL_TARGET."""
    p = MIN_ORDER
    while p < MAX_ORDER and _tail(nm, p) > TAIL_TARGET:
        p += 1
    return p


def linear_flow(a: np.ndarray, h: float, order: int | None = None) -> LinearFlow | None:
    """The validated flow of ẇ = A w over [0, h]; None when ‖A h‖ is too large for the series.

    ``order``: the series order (default: :func:`series_order` of ‖A h‖∞)."""
    n = a.shape[0]
    m = a * h
    dm = safe_up(U * np.abs(m))  # |fl(A h) − A h| ≤ u |A h|
    nm = _norm_inf(m)
    ndm = float(dm.sum(axis=1).max()) if n else 0.0
    if not math.isfinite(nm) or nm > 2.0:
        return None
    p = series_order(nm) if order is None else order
    eye = np.eye(n)
    term = eye.copy()  # M^k / k!
    aterm = eye.copy()  # |M|^k / k!
    e = eye.copy()
    eabs = eye.copy()
    phi = eye * h  # Σ M^k h / (k+1)!
    phiabs = eye * h
    am = np.abs(m)
    for k in range(1, p + 1):
        term = term @ m / k
        aterm = aterm @ am / k
        e = e + term
        eabs = eabs + aterm
        phi = phi + term * (h / (k + 1))
        phiabs = phiabs + aterm * (h / (k + 1))
    # tails (∞-norm, hence element-wise)
    tail_e = nm ** (p + 1) / math.factorial(p + 1) / (1.0 - nm / (p + 2))
    tail_p = h * nm ** (p + 1) / math.factorial(p + 2) / (1.0 - nm / (p + 3))
    # rounding of the partial sums: each product/sum has error ≤ γ_{n+2} of its absolute value, and
    # errors accumulate over ≤ 2p + 2 levels: ≤ γ_{(n+4)(2p+2)} Σ |M|^k/k!
    gamma = (n + 4) * (2 * p + 2) * U
    gamma = gamma / (1 - gamma)
    # perturbation of M by dM: ‖e^{M+dM} − e^{M}‖ ≤ ‖dM‖ e^{‖M‖+‖dM‖}; ∫ version scaled by h
    pert = ndm * math.exp(nm + ndm)
    e_err = safe_up(gamma * eabs + tail_e + pert)
    p_err = safe_up(gamma * phiabs + tail_p + h * pert)
    # ∫₀ʰ |e^{As}| ds ≤ ∫₀ʰ e^{|A|s} ds = Σ |A|^k h^{k+1}/(k+1)! (non-negative series) + its tail
    pabs = safe_up(phiabs + tail_p + h * pert + gamma * phiabs)
    return LinearFlow(e, e_err, phi, p_err, pabs)
