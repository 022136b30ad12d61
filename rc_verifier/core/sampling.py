"""Sample sets with a dispersion bound: cell-centred grids (⌊w/2α⌋ + 1 points per axis)."""

from __future__ import annotations

from collections.abc import Sequence

import numpy as np

from .problem import Box


def axis_points(lower: float, upper: float, count: int) -> np.ndarray:
    """``count`` cell centres of [lower, upper]: every point of it is within w/(2·count)."""
    if count == 1 or upper == lower:
        return np.array([0.5 * (lower + upper)])
    width = upper - lower
    return lower + (np.arange(count) + 0.5) * (width / count)


def grid(box: Box, counts: Sequence[int]) -> np.ndarray:
    """Product grid of shape (dim, Π counts), first axis slowest.

    Built axis by axis (repeat within, tile across) rather than with np.meshgrid, which
    refuses more than 32 axes (a 60-state problem ended in an internal error); the values
    and their order are the same.
    """
    if box.dim == 0:
        return np.zeros((0, 1))
    axes = [axis_points(lo, hi, int(c)) for lo, hi, c in zip(box.lower, box.upper, counts)]
    sizes = [a.size for a in axes]
    total = int(np.prod(sizes, dtype=np.int64))
    out = np.empty((len(axes), total))
    inner = total
    for i, a in enumerate(axes):
        inner //= sizes[i]
        out[i] = np.tile(np.repeat(a, inner), total // (inner * sizes[i]))
    return out
