"""The RC inequality λ α_x + γ α_u < σ of Theorems 2 and 3.

With a transformation (x = T_x x̄, u = T_u ū, t = T_c t̄), δt̄ = δt / T_c and K̄ = K:

    σ = ε / L_b
    λ = max(T_c, ‖T_x‖) ‖T_x⁻¹‖ (e^{L_x̄ δt̄ (K̄+1)} − 1) / (e^{L_x̄ δt̄} − 1)
    γ = max(T_c, ‖T_x‖) ‖T_u⁻¹‖ L_ū δt̄ e^{L_x̄ δt̄} (e^{L_x̄ δt̄ K̄} − 1) / (e^{L_x̄ δt̄} − 1)

Theorem 2 is the identity transformation. The geometric sums are evaluated stably (their
limit K̄+1, resp. K̄, as L_x̄ → 0) and overflow to +inf rather than wrapping.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

from .problem import Transform


def geometric_sum(c: float, count: int) -> float:
    """Σ_{k=0}^{count-1} e^{c k} = (e^{c count} − 1)/(e^c − 1), stable for c → 0 and c large."""
    if count <= 0:
        return 0.0
    if c < 1e-12:
        return float(count)
    log_value = log_geometric_sum(c, count)
    return math.exp(log_value) if log_value < 709.0 else math.inf


def log_geometric_sum(c: float, count: int) -> float:
    """log of :func:`geometric_sum`, finite even where the sum overflows."""
    if count <= 0:
        return -math.inf
    if c < 1e-12:
        return math.log(count)
    if c * count < 30.0:
        return math.log(math.expm1(c * count) / math.expm1(c))
    # e^{c N}(1 − e^{−cN}) / (e^{c}(1 − e^{−c}))
    return c * (count - 1) + math.log1p(-math.exp(-c * count)) - math.log1p(-math.exp(-c))


@dataclass(frozen=True)
class RCCoefficients:
    """σ, λ, γ and their logarithms (λ, γ overflow to inf for long horizons)."""

    sigma: float
    lam: float
    gamma: float
    log_lam: float
    log_gamma: float  # -inf when there are no inputs

    def lhs(self, alpha_x: float, alpha_u: float) -> float:
        """λ α_x + γ α_u (0·inf counts as 0: a dispersion of 0 costs nothing)."""
        total = 0.0
        if alpha_x > 0:
            total += self.lam * alpha_x
        if alpha_u > 0:
            total += self.gamma * alpha_u
        return total


def rc_coefficients(
    l_x: float, l_u: float, dt: float, horizon: int, transform: Transform, eps: float, l_b: float, has_inputs: bool
) -> RCCoefficients:
    """Coefficients of Theorem 3 (Theorem 2 when ``transform`` is the identity)."""
    dtb = dt / transform.tc
    c = l_x * dtb
    scale = max(transform.tc, transform.tx_norm)
    log_lam = math.log(scale) + math.log(transform.tx_inv_norm) + log_geometric_sum(c, horizon + 1)
    if has_inputs and l_u > 0:
        log_gamma = (
            math.log(scale) + math.log(transform.tu_inv_norm) + math.log(l_u * dtb) + c + log_geometric_sum(c, horizon)
        )
    else:
        log_gamma = -math.inf
    lam = math.exp(log_lam) if log_lam < 709.0 else math.inf
    gamma = 0.0 if log_gamma == -math.inf else (math.exp(log_gamma) if log_gamma < 709.0 else math.inf)
    return RCCoefficients(sigma=eps / l_b, lam=lam, gamma=gamma, log_lam=log_lam, log_gamma=log_gamma)
