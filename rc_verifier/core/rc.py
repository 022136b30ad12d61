"""The RC inequality λ α_x + γ α_u < σ of Theorems 2 and 3.

With a transformation (x = T_x x̄, u = T_u ū, t = T_c t̄), δt̄ = δt / T_c and K̄ = K:

    σ = ε / L_b
    λ = max(T_c, ‖T_x‖) ‖T_x⁻¹‖ (e^{L_x̄ δt̄ (K̄+1)} − 1) / (e^{L_x̄ δt̄} − 1)
    γ = max(T_c, ‖T_x‖) ‖T_u⁻¹‖ L_ū δt̄ e^{L_x̄ δt̄} (e^{L_x̄ δt̄ K̄} − 1) / (e^{L_x̄ δt̄} − 1)

Theorem 2 is the identity transformation. The geometric sums are evaluated stably (their
limit K̄+1, resp. K̄, as L_x̄ → 0) and overflow to +inf rather than wrapping.

``kind="lognorm"`` takes μ̄ = sup μ∞(T_c T_x⁻¹ ∂f/∂x T_x), the logarithmic norm (which may be
negative), in place of L_x̄; the derivation is in docs/one_sided_bound.md. With a = e^{μ̄ δt̄} and
φ = (e^{μ̄ δt̄} − 1)/μ̄ (= δt̄ when μ̄ = 0):

    a ≥ 1:  Λ = Σ_{i=0}^{K̄} a^i,          Γ = L_ū φ Σ_{i=0}^{K̄−1} a^i
    a < 1:  Λ = 1 + Σ_{i=0}^{K̄−1} a^i,    Γ = L_ū φ (1 + Σ_{i=0}^{K̄−2} a^i)

and λ = max(T_c, ‖T_x‖)‖T_x⁻¹‖ Λ, γ = max(T_c, ‖T_x‖)‖T_u⁻¹‖ Γ. Since μ̄ ≤ L_x̄ and φ ≤ δt̄ e^{L_x̄ δt̄},
these never exceed Theorem 3's coefficients, and stay bounded as K̄ grows when μ̄ < 0.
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


def _log_sum_powers(c: float, count: int) -> float:
    """log Σ_{i=0}^{count-1} e^{c i} for any sign of c (−inf when count ≤ 0)."""
    if count <= 0:
        return -math.inf
    if c >= 0:
        return log_geometric_sum(c, count)
    # Σ e^{c i} = (1 − e^{c count}) / (1 − e^{c}), both factors in (0, 1]
    return math.log(-math.expm1(c * count)) - math.log(-math.expm1(c))


def _one_sided(
    mu: float, l_u: float, dt: float, horizon: int, transform: Transform, eps: float, l_b: float, has_inputs: bool
) -> RCCoefficients:
    dtb = dt / transform.tc
    c = mu * dtb
    scale = math.log(max(transform.tc, transform.tx_norm))
    if abs(c) < 1e-12:
        log_phi = math.log(dtb)
    elif c > 30.0:  # (e^c − 1)/μ without overflow
        log_phi = c + math.log1p(-math.exp(-c)) - math.log(mu)
    else:
        log_phi = math.log(math.expm1(c) / mu)
    if c >= 0:
        log_big_lam = _log_sum_powers(c, horizon + 1)
        log_gamma_sum = _log_sum_powers(c, horizon)
    else:
        log_big_lam = math.log1p(math.exp(_log_sum_powers(c, horizon)))
        log_gamma_sum = math.log1p(math.exp(_log_sum_powers(c, horizon - 1))) if horizon >= 2 else 0.0
    log_lam = scale + math.log(transform.tx_inv_norm) + log_big_lam
    if has_inputs and l_u > 0:
        log_gamma = scale + math.log(transform.tu_inv_norm) + math.log(l_u) + log_phi + log_gamma_sum
    else:
        log_gamma = -math.inf
    lam = math.exp(log_lam) if log_lam < 709.0 else math.inf
    gamma = 0.0 if log_gamma == -math.inf else (math.exp(log_gamma) if log_gamma < 709.0 else math.inf)
    return RCCoefficients(sigma=eps / l_b, lam=lam, gamma=gamma, log_lam=log_lam, log_gamma=log_gamma)


def rc_coefficients(
    l_x: float,
    l_u: float,
    dt: float,
    horizon: int,
    transform: Transform,
    eps: float,
    l_b: float,
    has_inputs: bool,
    kind: str = "norm",
) -> RCCoefficients:
    """Coefficients of Theorem 3 (Theorem 2 when ``transform`` is the identity), or their one-sided form."""
    if kind == "lognorm":
        return _one_sided(l_x, l_u, dt, horizon, transform, eps, l_b, has_inputs)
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
