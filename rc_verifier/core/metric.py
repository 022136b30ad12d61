"""The weighted 2-norm ‖z‖₂, z = R x, in which the adaptive search measures trajectory deviations.

A diagonal T only rescales rows, so the infinity-norm logarithmic norm of a lightly damped
oscillator stays positive for every diagonal T. A Lyapunov metric R (RᵀR = P with
(A − sI)ᵀP + P(A − sI) = −I, A the Jacobian at the centre of X×U) makes μ₂(R J R⁻¹) close to the
spectral abscissa of A, negative for a stable linearisation. The metric is only a choice of
coordinates: every bound taken in it is sound for any invertible R (docs/adaptive.md).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import scipy.linalg

#: relative slack added to every computed norm and eigenvalue, far above the rounding of
#: n×n products and of eigvalsh for the small n we handle (the guarantee is never rounded in our favour)
REL_SLACK = 1e-10


@dataclass(frozen=True)
class Metric:
    """z = R x, with the norms that convert deviations between x (infinity norm) and z (2-norm)."""

    r: np.ndarray  # (n, n)
    r_inv: np.ndarray  # (n, n)
    col_norm: np.ndarray  # (n,) ‖R e_j‖₂ (rounded up): ‖R δ‖₂ ≤ Σ_j |δ_j| col_norm_j
    row_inv: np.ndarray  # (n,) ‖row i of R⁻¹‖₂ (rounded up): |δx_i| ≤ row_inv_i ‖R δx‖₂
    label: str

    @staticmethod
    def of(r: np.ndarray, label: str) -> Metric:
        r = np.asarray(r, dtype=np.float64)
        if not np.all(np.isfinite(r)):
            raise ValueError(f"metric {label}: R has non-finite entries")
        try:
            r_inv = np.linalg.inv(r)
        except np.linalg.LinAlgError as exc:
            raise ValueError(f"metric {label}: R is singular ({exc})") from None
        check = np.abs(r_inv @ r - np.eye(r.shape[0])).max(initial=0.0)
        if not np.isfinite(check) or check > 1e-8:
            raise ValueError(f"metric {label}: R is numerically singular (‖R⁻¹R − I‖ = {check:.3g})")
        # R⁻¹ is only approximately the inverse: inflate its row norms by the residual (Neumann bound)
        inflate = 1.0 / (1.0 - min(0.5, check * np.sqrt(r.shape[0])))
        return Metric(
            r=r,
            r_inv=r_inv,
            col_norm=np.linalg.norm(r, axis=0) * (1 + REL_SLACK),
            row_inv=np.linalg.norm(r_inv, axis=1) * (1 + REL_SLACK) * inflate,
            label=label,
        )

    def error_gain(self) -> float:
        """‖R‖_{∞→2}: converts an infinity-norm error in x to an upper bound in z."""
        return float(np.sum(self.col_norm))


def identity(n: int) -> Metric:
    return Metric.of(np.eye(n), "identity (x itself, Euclidean norm)")


def scaled(widths: np.ndarray) -> Metric:
    """Each state divided by its width in X: balances states of very different scales."""
    w = np.where(widths > 0, widths, 1.0)
    return Metric.of(np.diag(1.0 / w), "diagonal: each state divided by its width in X")


def lyapunov(a: np.ndarray, shift: float) -> Metric | None:
    """R with RᵀR = P, (A − sI)ᵀP + P(A − sI) = −I; None if A − sI is not Hurwitz or P is not positive."""
    n = a.shape[0]
    shifted = a - shift * np.eye(n)
    try:
        if not np.all(np.isfinite(shifted)) or np.max(np.linalg.eigvals(shifted).real) >= 0:
            return None
        p = scipy.linalg.solve_continuous_lyapunov(shifted.T, -np.eye(n))
        p = 0.5 * (p + p.T)
        r = scipy.linalg.cholesky(p, lower=False)
        r = r / np.max(np.abs(r))  # the scale cancels out; keep entries O(1)
        return Metric.of(r, f"Lyapunov: RᵀR = P, (A − {shift:.4g}·I)ᵀP + P(A − {shift:.4g}·I) = −I at the centre of X×U")
    except (np.linalg.LinAlgError, ValueError):
        return None


def candidates(a: np.ndarray, widths: np.ndarray) -> list[Metric]:
    """The metrics worth trying for a Jacobian A at the centre of the box."""
    n = a.shape[0]
    out = [identity(n), scaled(widths)]
    if n == 0 or not np.all(np.isfinite(a)):
        return out
    try:
        abscissa = float(np.max(np.linalg.eigvals(a).real))
    except np.linalg.LinAlgError:
        return out
    spread = max(abs(abscissa), 0.1 * float(np.max(np.abs(a), initial=0.0)), 1e-3)
    for frac in (0.05, 0.2, 0.5, 1.0):
        m = lyapunov(a, abscissa + frac * spread)
        if m is not None:
            out.append(m)
    return out


def log_norm_bound(metric: Metric, jx_lo: np.ndarray, jx_hi: np.ndarray) -> np.ndarray:
    """Sound μ₂(R J R⁻¹) over interval Jacobians of shape (B, n, n); +inf for a box that cannot be bounded.

    With J = J_c + Δ, |Δ| ≤ J_r entrywise: μ₂(R J R⁻¹) ≤ λ_max(sym(R J_c R⁻¹)) + ‖R Δ R⁻¹‖₂, and
    ‖R Δ R⁻¹‖₂ ≤ ‖E‖₂ ≤ √(‖E‖₁‖E‖∞) with E = |R| J_r |R⁻¹| (subadditivity of μ; Weyl).
    A non-finite entry (an enclosure that holds ±inf, e.g. 1/cos over a box reaching π/2) means
    "cannot certify this box": its bound is +inf, never an exception. Where LAPACK's eigvalsh does
    not converge, λ_max is bounded by Gershgorin's discs instead (sound, coarser).
    """
    jx_lo = np.asarray(jx_lo, dtype=np.float64)
    jx_hi = np.asarray(jx_hi, dtype=np.float64)
    batch, n = jx_lo.shape[0], jx_lo.shape[-1]
    out = np.full(batch, np.inf)
    if n == 0:
        return np.zeros(batch)
    with np.errstate(all="ignore"):
        ok = np.all(np.isfinite(jx_lo) & np.isfinite(jx_hi), axis=(-2, -1))
        if not np.any(ok):
            return out
        lo, hi = jx_lo[ok], jx_hi[ok]
        r, ri = metric.r, metric.r_inv
        jc = 0.5 * lo + 0.5 * hi  # halves first: no overflow for entries near the float range
        jr = np.maximum(hi - jc, jc - lo)
        m = r @ jc @ ri
        sym = 0.5 * (m + np.swapaxes(m, -1, -2))
        e = np.abs(r) @ jr @ np.abs(ri)
        pert = np.sqrt(e.sum(axis=-2).max(axis=-1, initial=0.0) * e.sum(axis=-1).max(axis=-1, initial=0.0))
        scale = np.linalg.norm(np.abs(r) @ np.abs(jc) @ np.abs(ri), axis=(-2, -1))
        lam = np.full(sym.shape[0], np.inf)
        good = np.all(np.isfinite(sym), axis=(-2, -1)) & np.isfinite(pert) & np.isfinite(scale)
        if np.any(good):
            lam[good] = _lambda_max(sym[good])
        bound = lam + pert + REL_SLACK * (scale + np.abs(lam))
        out[ok] = np.where(np.isfinite(bound), bound, np.inf)
    return out


def _lambda_max(sym: np.ndarray) -> np.ndarray:
    """Largest eigenvalue of finite symmetric (B, n, n); Gershgorin's bound for a batch LAPACK cannot do."""
    try:
        return np.linalg.eigvalsh(sym)[..., -1]
    except np.linalg.LinAlgError:
        pass
    out = np.empty(sym.shape[0])
    for i, s in enumerate(sym):  # rare: find the matrices that fail, bound only those
        try:
            out[i] = np.linalg.eigvalsh(s)[-1]
        except np.linalg.LinAlgError:
            out[i] = _gershgorin(s)
    return out


def _gershgorin(s: np.ndarray) -> float:
    """max_i (s_ii + Σ_{j≠i} |s_ij|) ≥ λ_max(s): every eigenvalue lies in a Gershgorin disc."""
    d = np.diag(s)
    return float(np.max(d + np.abs(s).sum(axis=1) - np.abs(d)))


def growth_rates(
    metric: Metric, jx_lo: np.ndarray, jx_hi: np.ndarray, ju_lo: np.ndarray, ju_hi: np.ndarray
) -> tuple[np.ndarray, np.ndarray]:
    """:func:`log_norm_bound`, and sound per-input gains ‖R ∂f/∂u_i‖₂ over interval ∂f/∂u of shape (B, n, m)."""
    mu = log_norm_bound(metric, jx_lo, jx_hi)
    r = metric.r
    if ju_lo.shape[-1]:
        with np.errstate(all="ignore"):
            uc = 0.5 * ju_lo + 0.5 * ju_hi
            ur = np.maximum(ju_hi - uc, uc - ju_lo)
            b = (np.linalg.norm(r @ uc, axis=-2) + np.linalg.norm(np.abs(r) @ ur, axis=-2)) * (1 + REL_SLACK)
        b = np.where(np.isfinite(b), b, np.inf)  # an unbounded ∂f/∂u: no finite gain (NaN from inf − inf too)
    else:
        b = np.zeros((*jx_lo.shape[:-2], 0))
    return mu, b
