"""Zonotopes {c + G β : β ∈ [-1, 1]^p} and sound order reduction.

Why zonotopes: a linear map keeps the dependencies between coordinates (no wrapping), and a new
segment's disturbance enters as m new generators, so the cost grows linearly in the horizon.
Every float computation whose error could shrink a set is covered: bounds of non-negative
quantities go through :func:`safe_up` (see docs/reach.md, "Rounding").
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

#: unit roundoff of binary64
U = float(np.finfo(np.float64).eps) / 2.0
#: relative inflation that covers the rounding of any non-negative sum/product chain of at most 10⁶
#: operations (γ_k = k u / (1 − k u) ≤ 1.2·10⁻¹⁰ for k ≤ 10⁶)
SAFE_REL = 1e-9
#: absolute floor (covers underflow of tiny products)
SAFE_ABS = 1e-300


def safe_up(x: np.ndarray | float) -> np.ndarray:
    """An upper bound of the exact value of a non-negative quantity computed in floats."""
    return np.nextafter(np.asarray(x, dtype=np.float64) * (1.0 + SAFE_REL) + SAFE_ABS, np.inf)


def abs_rowsum(g: np.ndarray) -> np.ndarray:
    """Upper bound of Σ_j |g_ij| (the radius of the zonotope's bounding box)."""
    if g.shape[1] == 0:
        return np.zeros(g.shape[0])
    return safe_up(np.abs(g).sum(axis=1))


@dataclass
class Zonotope:
    """c (N,) and generators G (N, p)."""

    c: np.ndarray
    g: np.ndarray

    @property
    def dim(self) -> int:
        return int(self.c.size)

    @property
    def order(self) -> float:
        return self.g.shape[1] / max(1, self.dim)

    def radius(self) -> np.ndarray:
        """Upper bound of the bounding box's half widths."""
        return abs_rowsum(self.g)

    def box(self) -> tuple[np.ndarray, np.ndarray]:
        """A sound bounding box [lo, hi]."""
        r = self.radius()
        return np.nextafter(self.c - r, -np.inf), np.nextafter(self.c + r, np.inf)

    def add_box(self, radius: np.ndarray) -> Zonotope:
        """Minkowski sum with the box [-radius, radius] (as axis-aligned generators, zero ones dropped)."""
        radius = np.asarray(radius, dtype=np.float64)
        nz = np.flatnonzero(radius > 0)
        if nz.size == 0:
            return self
        extra = np.zeros((self.dim, nz.size))
        extra[nz, np.arange(nz.size)] = radius[nz]
        return Zonotope(self.c, np.hstack([self.g, extra]))

    def drop_zero(self) -> Zonotope:
        """Remove all-zero generators (exact)."""
        keep = np.any(self.g != 0, axis=0)
        return self if keep.all() else Zonotope(self.c, self.g[:, keep])

    def project(self, rows: np.ndarray | slice) -> Zonotope:
        """The image under a coordinate projection (exact)."""
        return Zonotope(self.c[rows].copy(), self.g[rows]).drop_zero()

    def support_lower(self, a: np.ndarray) -> float:
        """A lower bound of min_{x ∈ Z} a·x (exact up to outward rounding)."""
        center = float(a @ self.c)
        spread = float(safe_up(np.abs(a @ self.g).sum()))
        # a·c has rounding error ≤ γ_N Σ|a_i c_i|, and a·g_j too; cover both
        err = float(safe_up((len(a) + 2) * U * (np.abs(a) @ np.abs(self.c) + np.abs(a) @ np.abs(self.g).sum(axis=1))))
        return float(np.nextafter(center - spread - err, -np.inf))


def reduce_girard(z: Zonotope, max_order: float) -> Zonotope:
    """Girard's reduction: keep the generators with the largest ‖g‖₁ − ‖g‖∞, box the rest (sound).

    Σ_{j boxed} β_j g_j lies in the box of radius Σ_j |g_j|, so the result contains z. Ties (every axis-aligned
    generator scores 0) keep generator order (a stable sort), as the compiled step's reduction does: which tied
    generators are boxed does not affect soundness, but this way it is the same on every machine and in both paths.
    """
    n, p = z.g.shape
    limit = int(max_order * n)
    if p <= limit:
        return z
    keep_count = max(0, limit - n)
    score = np.abs(z.g).sum(axis=0) - np.abs(z.g).max(axis=0)
    order = np.argsort(score, kind="stable")
    boxed = order[: p - keep_count]
    kept = order[p - keep_count:]
    radius = abs_rowsum(z.g[:, boxed])
    return Zonotope(z.c, z.g[:, kept]).add_box(radius)
