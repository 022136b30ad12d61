"""Cells of X_init × U^K, stored as a struct of arrays, and their split in three along one dimension.

A cell is a box C_x × U_0 × … × U_{K−1}: centre (x̂₀, û) and half-widths h = (h_x, h_u) ∈ R^P,
P = n + K·m. Besides its box a cell carries what the simulation of its centre found on each
segment (rc_verifier/core/adaptive/sensitivity.py), which is all the local bound needs.
"""

from __future__ import annotations

from dataclasses import dataclass, fields

import numpy as np


@dataclass
class Cells:
    """One row per cell: its box, and its centre trajectory's summaries per segment (q atoms, P splittable dimensions)."""

    x0_centre: np.ndarray  # (N, n) centre of the cell's initial states
    x0_half: np.ndarray  # (N, n) half-widths of its initial states
    u_centre: np.ndarray  # (N, K, m) centre input per segment
    u_half: np.ndarray  # (N, K, m) half-widths of the inputs
    volume: np.ndarray  # (N,) fraction of X_init × U^K
    depth: np.ndarray  # (N,) number of splits
    node_states: np.ndarray  # (N, K+1, n) centre states at the segment ends
    node_sensitivities: np.ndarray  # (N, K+1, n, P) S = ∂x/∂(x₀, u) at the segment ends ((N, K+1, 0, 0): linear, shared)
    atom_centre: np.ndarray  # (N, K, q) min (always) / max (eventually) of each atom over a segment's samples of x̂
    atom_linear_lower: np.ndarray  # (N, K, q) the same of h(x̂) − L max_i (|S| h)_i: the atom's bound with the linear part
    atom_linear_share: np.ndarray  # (N, K, q, P) L S_ij h_j (signed) at the sample that gives ``atom_linear_lower``
    final_atom_centre: np.ndarray  # (N, q) atoms at D_T (centre)
    final_atom_linear_lower: np.ndarray  # (N, q) at D_T, with the linear part
    final_atom_linear_share: np.ndarray  # (N, q, P) at D_T
    linear_hull_lo: np.ndarray  # (N, K, n) hull of x̂ − |S| h over a segment's samples
    linear_hull_hi: np.ndarray  # (N, K, n) hull of x̂ + |S| h
    linear_deviation_max: np.ndarray  # (N, K, n) max of |S| h over a segment's samples
    err_end: np.ndarray  # (N, K) summed local error estimates of the segment (x, infinity norm)
    err_max: np.ndarray  # (N, K) the same at any sample

    def __len__(self) -> int:
        return int(self.volume.shape[0])

    def take(self, idx: np.ndarray) -> Cells:
        return Cells(*(getattr(self, f)[idx] for f in _FIELDS))

    @staticmethod
    def concat(parts: list[Cells]) -> Cells:
        return Cells(*(np.concatenate([getattr(p, f) for p in parts]) for f in _FIELDS))

    @staticmethod
    def empty(count: int, n: int, m: int, horizon: int, atoms: int, dims: int, shared_sensitivities: bool) -> Cells:
        """Zero-filled rows (boxes and summaries to be set by the caller and the simulation)."""
        z = np.zeros
        k, q = horizon, atoms
        return Cells(
            x0_centre=z((count, n)), x0_half=z((count, n)), u_centre=z((count, k, m)), u_half=z((count, k, m)),
            volume=z(count), depth=z(count, dtype=np.int64), node_states=z((count, k + 1, n)),
            node_sensitivities=z((count, k + 1, 0, 0)) if shared_sensitivities else z((count, k + 1, n, dims)),
            atom_centre=z((count, k, q)), atom_linear_lower=z((count, k, q)), atom_linear_share=z((count, k, q, dims)),
            final_atom_centre=z((count, q)), final_atom_linear_lower=z((count, q)), final_atom_linear_share=z((count, q, dims)),
            linear_hull_lo=z((count, k, n)), linear_hull_hi=z((count, k, n)), linear_deviation_max=z((count, k, n)),
            err_end=z((count, k)), err_max=z((count, k)),
        )


_FIELDS = tuple(f.name for f in fields(Cells))


def split(cells: Cells, dim: np.ndarray, n: int, m: int) -> tuple[Cells, np.ndarray]:
    """Three children along ``dim`` (one per cell), each with the segment it must be re-simulated from.

    Dimensions 0..n−1 are initial states (re-simulated from segment 0); n + k·m + i is input i on
    segment k (the children share the prefix up to node k).
    """
    rows = np.arange(len(cells))
    is_x = dim < n
    xi = np.where(is_x, dim, 0)
    k = np.where(is_x, 0, (dim - n) // max(m, 1))
    ui = np.where(is_x, 0, (dim - n) % max(m, 1))
    step_x = np.where(is_x, 2.0 / 3.0 * cells.x0_half[rows, xi], 0.0)
    step_u = np.where(is_x, 0.0, 2.0 / 3.0 * cells.u_half[rows, k, ui]) if m else np.zeros(len(cells))
    children = []
    for sign in (0.0, -1.0, 1.0):
        c = cells.take(rows)
        c.x0_half[rows[is_x], xi[is_x]] /= 3.0
        c.x0_centre[rows[is_x], xi[is_x]] += sign * step_x[is_x]
        c.node_states[rows[is_x], 0] = c.x0_centre[rows[is_x]]
        if m:
            c.u_half[rows[~is_x], k[~is_x], ui[~is_x]] /= 3.0
            c.u_centre[rows[~is_x], k[~is_x], ui[~is_x]] += sign * step_u[~is_x]
        c.volume = cells.volume / 3.0
        c.depth = cells.depth + 1
        children.append(c)
    start = np.concatenate([np.where(is_x, 0, k)] * 3)
    return Cells.concat(children), start
