"""The local bound of g over each cell: a tube proven by guess and check, local constants over it.

A true trajectory y of a cell differs from its centre x̂ by the linear part ℓ = S δ (|ℓ| ≤ |S| h)
plus a remainder e. In the metric ‖z‖₂, z = R x (rc_verifier/core/metric.py), segment by segment,

    r_0 = 0,   r_{k+1} = a_k r_k + φ_k F_k + (integration error),   ‖R e(t)‖ ≤ D_k = max(1, a_k) r_k + φ_k F_k + …

with a_k = e^{μ_k δt}, φ_k = (a_k − 1)/μ_k, μ_k ≥ μ₂(R J̄_x R⁻¹) and F_k the remainder's forcing,
all taken by interval arithmetic over the cell's tube on segment k. The tube is a guess that is then
checked (a first-exit argument). A spec atom's lower bound at a sample is h(x̂) − L_h (max_i (|S| h)_i +
‖R⁻¹‖_row D_k), minus rate·δ/2 between samples.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from .. import metric as metrics
from ..errors import InputError
from ..problem import Box, Problem
from .atoms import Atoms
from .cells import Cells
from .enclosure import Jacobians
from .limits import Allowance, OuterBoxLeft, TimeUp


@dataclass
class Bounds:
    """What the local bound says about each cell of a batch."""

    g_lower: np.ndarray  # (N,) lower bound of g over the cell (−inf where no tube could be proven)
    g_centre: np.ndarray  # (N,) g of the centre (sampled, numerical)
    width_share: np.ndarray  # (N, P) share of the binding atom's bound width per splittable dimension
    linear_direction: np.ndarray  # (N, P) the same, signed: which corner of the cell the linear part points to
    numeric_width: np.ndarray  # (N,) width spent on integration error and time sampling
    tube_proven: np.ndarray  # (N,) a tube was proven
    mu_max: np.ndarray  # (N,) largest local μ used
    tube_lo: np.ndarray  # (n,) hull of every proven tube
    tube_hi: np.ndarray

    def take(self, which: np.ndarray) -> Bounds:
        """The rows ``which`` (indices or a boolean mask); the tube hull is the batch's."""
        idx = np.flatnonzero(which) if which.dtype == bool else which
        return Bounds(
            g_lower=self.g_lower[idx], g_centre=self.g_centre[idx], width_share=self.width_share[idx],
            linear_direction=self.linear_direction[idx], numeric_width=self.numeric_width[idx], tube_proven=self.tube_proven[idx],
            mu_max=self.mu_max[idx], tube_lo=self.tube_lo, tube_hi=self.tube_hi,
        )


class LocalBound:
    """Bounds g over batches of simulated cells, in the metric chosen by :meth:`choose_metric` (or set by :meth:`use`)."""

    def __init__(
        self, problem: Problem, jac: Jacobians, atoms: Atoms, outer: Box, rate_outer: np.ndarray, step: float, allowance: Allowance
    ) -> None:
        self.p = problem
        self.jac = jac
        self.atoms = atoms
        self.outer = outer
        self.rate_outer = rate_outer  # sup |f| over the outer box: the first guess of the tube's rates
        self.h = step  # the RK step: time sampling costs rate·h/2 between samples
        self.allowance = allowance
        self.n, self.m, self.K = problem.n, problem.m, problem.horizon
        self.dt = problem.dt
        self.P = self.n + self.K * self.m
        #: (cell, segment) boxes bounded, and those with a first-order remainder (a kink, or no second derivatives)
        self.boxes_bounded = 0
        self.boxes_first_order = 0

    def use(self, metric: metrics.Metric) -> None:
        """Measure deviations in ``metric``: its error gain, each atom's ‖R⁻¹‖_row, μ over the outer box."""
        self.metric = metric
        self.err_gain = metric.error_gain()
        self.atom_row_inv = np.array([float(np.max(metric.row_inv[c])) if c else 0.0 for c in self.atoms.coords])
        o = self.outer
        (jxl, _, _), (jxh, _, _), _ = self.jac.safe(
            o.lower[None], o.upper[None], self.p.input_box.lower[None], self.p.input_box.upper[None], self.allowance.tick
        )
        self.outer_mu = float(metrics.log_norm_bound(metric, jxl, jxh)[0])

    def choose_metric(self, name: str, root: Cells) -> tuple[metrics.Metric, str | None]:
        """The metric ``name`` names, or for auto (and lyapunov) the candidate with the narrowest one-cell bound; and a note."""
        p = self.p
        xc = 0.5 * (p.state_box.lower + p.state_box.upper)
        uc = 0.5 * (p.input_box.lower + p.input_box.upper)
        (jxl, _, _), (jxh, _, _), _ = self.jac.safe(xc[None], xc[None], uc[None], uc[None], self.allowance.tick)
        a = 0.5 * (jxl[0] + jxh[0])
        if name == "identity":
            return metrics.identity(self.n), None
        if name == "scaled":
            return metrics.scaled(p.state_box.widths), None
        options = metrics.candidates(a, p.state_box.widths)
        if name == "lyapunov":
            lyap = [m for m in options if m.label.startswith("Lyapunov")]
            if not lyap:
                raise InputError("no Lyapunov metric: the Jacobian at the centre of X×U has no usable shifted Lyapunov equation")
            options = lyap
        elif name != "auto":
            raise InputError(f"metric must be one of auto, identity, scaled, lyapunov; got {name!r}")
        # the whole box as one cell: the metric that gives the narrowest bound needs the fewest splits
        best, best_key = options[0], (math.inf, math.inf)
        tried = 0
        for option in options:
            self.use(option)
            try:
                b = self(root)
            except TimeUp:  # keep the best metric tried so far; the search stops at its first check
                break
            tried += 1
            width = float(b.g_centre[0] - b.g_lower[0]) if b.tube_proven[0] else math.inf
            key = (width, self.outer_mu)  # no proof for the whole box: the most contracting metric
            if key < best_key:
                best, best_key = option, key
        best_width = best_key[0]
        cut = f"; time limit: {tried} of {len(options)} candidates tried" if tried < len(options) else ""
        return best, f"metric: {best.label} (one-cell bound width {best_width:.4g}{cut})"

    def deviation(self, cells: Cells, mu: np.ndarray, force: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Remainder bounds in the metric: r (N, K+1) at the nodes and D (N, K) on each segment."""
        dt = self.dt
        with np.errstate(over="ignore", invalid="ignore"):
            a = np.exp(mu * dt)
            small = np.abs(mu * dt) < 1e-12
            phi = np.where(small, dt, np.expm1(mu * dt) / np.where(small, 1.0, mu)) * (1 + metrics.REL_SLACK)
            inp = phi * force
        gain = self.err_gain
        n_cells = len(cells)
        r = np.zeros((n_cells, self.K + 1))
        dd = np.empty((n_cells, self.K))
        for k in range(self.K):
            up = np.maximum(1.0, a[:, k])
            # local errors (summed by the integrator) grow at most by max(1, a_k) to any later time of the segment
            dd[:, k] = up * r[:, k] + inp[:, k] + gain * up * cells.err_max[:, k]
            r[:, k + 1] = a[:, k] * r[:, k] + inp[:, k] + gain * up * cells.err_end[:, k]
        return r, dd

    def tube(self, cells: Cells, dd: np.ndarray, rate: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Boxes (N, K, n) that hold every trajectory of the cell if its remainder is ≤ dd and |f| ≤ rate."""
        pad = self.metric.row_inv[None, None, :] * dd[:, :, None] + rate * (self.h / 2)
        with np.errstate(invalid="ignore"):
            return cells.linear_hull_lo - pad, cells.linear_hull_hi + pad

    def local(self, cells: Cells, lo: np.ndarray, hi: np.ndarray, guess: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
        """Local μ_k, remainder forcing F_k and |f| bounds over the boxes (N, K, n); inf where unbounded.

        Evaluated in chunks of boxes (bounded memory), with the time limit checked between chunks.
        """
        n_cells, K, n, m = len(cells), self.K, self.n, self.m
        ulo = (cells.u_centre - cells.u_half).reshape(n_cells * K, m)
        uhi = (cells.u_centre + cells.u_half).reshape(n_cells * K, m)
        flat_lo, flat_hi = lo.reshape(-1, n), hi.reshape(-1, n)
        ok = np.all(np.isfinite(flat_lo), axis=1) & np.all(np.isfinite(flat_hi), axis=1)
        flat_lo = np.where(ok[:, None], flat_lo, 0.0)
        flat_hi = np.where(ok[:, None], flat_hi, 0.0)
        dev_max = cells.linear_deviation_max.reshape(-1, n)
        u_half = cells.u_half.reshape(n_cells * K, m)
        g = guess.reshape(-1)
        total = flat_lo.shape[0]
        mu = np.empty(total)
        force = np.empty(total)
        rate = np.empty((total, n))
        first = np.zeros(total, dtype=bool)
        step = self.jac.chunk()
        for s0 in range(0, total, step):
            self.allowance.tick()
            sl = slice(s0, s0 + step)
            mu[sl], force[sl], rate[sl], first[sl] = self._local_chunk(flat_lo[sl], flat_hi[sl], ulo[sl], uhi[sl], dev_max[sl], u_half[sl], g[sl])
        finite = ok & np.isfinite(mu) & np.isfinite(force) & np.all(np.isfinite(rate), axis=1)
        self.boxes_bounded += int(finite.sum())
        self.boxes_first_order += int((finite & first).sum())
        mu = np.where(finite, mu, np.inf)
        force = np.where(finite, force, np.inf)
        return mu.reshape(n_cells, K), force.reshape(n_cells, K), rate.reshape(n_cells, K, n), finite.reshape(n_cells, K)

    def _local_chunk(
        self, xlo: np.ndarray, xhi: np.ndarray, ulo: np.ndarray, uhi: np.ndarray, dev_max: np.ndarray, u_half: np.ndarray, guess: np.ndarray
    ) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
        """:meth:`local` on (B, ·) rows: (μ, F, |f|, first-order remainder used) per box."""
        m = self.m
        (jxl, jul, fl), (jxh, juh, fh), hmag = self.jac.safe(xlo, xhi, ulo, uhi, self.allowance.tick)
        with np.errstate(invalid="ignore", over="ignore"):
            mu = metrics.log_norm_bound(self.metric, jxl, jxh)
            rate = np.maximum(np.abs(fl), np.abs(fh))
            absr = np.abs(self.metric.r)
            # m_k: |S| h between samples may exceed its sampled max by ≤ (h/2)(|J_x| m + |J_u| h_u) (first order, inflated)
            jmag = np.maximum(np.abs(jxl), np.abs(jxh))
            umag = np.maximum(np.abs(jul), np.abs(juh))
            drift = np.einsum("bij,bj->bi", jmag, dev_max) + (np.einsum("bij,bj->bi", umag, u_half) if m else 0.0)
            grow = np.exp(np.minimum(jmag.sum(axis=2).max(axis=1) * self.h / 2, 700.0))[:, None]
            dev_max = (dev_max + drift * (self.h / 2)) * grow
            # |z| ≤ |S| h + ‖R⁻¹‖_row G; the remainder's forcing ≤ Σ_ab H_iab dv_a w_b with dv = (|z|, h_u), w = (|ℓ|, h_u)
            dz = dev_max + self.metric.row_inv[None, :] * guess[:, None]
            dv = np.concatenate([dz, u_half], axis=1)
            wv = np.concatenate([dev_max, u_half], axis=1)
            v = np.einsum("bicd,bc,bd->bi", hmag, wv, dv)
            second = np.linalg.norm(np.einsum("ij,bj->bi", absr, v), axis=1)
            # first order (no second derivatives: a kink of abs/min/max in the tube, or none enclosable): J̄ and
            # J(x̂) both lie in the tube's interval Jacobian, so |J̄ − J(x̂)| ≤ its width W and the forcing ≤ W_x |ℓ| + W_u h_u
            v1 = np.einsum("bij,bj->bi", jxh - jxl, dev_max) + (np.einsum("bij,bj->bi", juh - jul, u_half) if m else 0.0)
            first = np.linalg.norm(np.einsum("ij,bj->bi", absr, v1), axis=1)
            use_first = ~np.isfinite(second)
            force = np.where(use_first, first, second) * (1 + metrics.REL_SLACK)
        return mu, force, rate, use_first

    def __call__(self, cells: Cells) -> Bounds:
        """Prove a tube for every cell (guess, then check) and bound g over the cell (raises OuterBoxLeft, TimeUp)."""
        n_cells, K = len(cells), self.K
        rate = np.broadcast_to(self.rate_outer, (n_cells, K, self.n))
        # first guess: a remainder of 1 % of the linear part's size; the check below decides
        guess = 0.01 * cells.linear_deviation_max.max(axis=2)
        guess = np.where(np.isfinite(guess), guess + 1e-12, 1e300)
        rate = np.where(np.isfinite(rate), rate, 1e300)
        best: list[np.ndarray] | None = None
        valid = np.zeros(n_cells, dtype=bool)
        escaped = np.zeros(n_cells, dtype=bool)
        shrunk = np.zeros(n_cells, dtype=bool)
        for _attempt in range(12):
            self.allowance.tick()
            self.allowance.check_cancel()
            lo, hi = self.tube(cells, guess, rate)
            inside = np.all((lo >= self.outer.lower) & (hi <= self.outer.upper), axis=(1, 2))
            mu_l, force, rate_l, finite = self.local(cells, lo, hi, guess)
            r, dd = self.deviation(cells, mu_l, force)
            consistent = np.all(finite, axis=1) & np.all(dd < guess, axis=1) & np.all(rate_l <= rate, axis=(1, 2))
            ok = inside & consistent
            escaped = ~inside & consistent & np.all(np.isfinite(lo), axis=(1, 2)) & np.all(np.isfinite(hi), axis=(1, 2))
            arrays = (mu_l, rate_l, r, dd, lo, hi)
            if best is None:
                best = list(arrays)
            else:
                # take the new proof where there was none, or where it is tighter
                better = ok & (~valid | (dd.max(axis=1) < best[3].max(axis=1)))
                for i, arr in enumerate(arrays):
                    best[i] = np.where(_expand(better, arr), arr, best[i])
            shrunk |= ok & valid
            valid |= ok
            if np.all(shrunk | (~valid & escaped)):
                break
            # proven cells shrink their tube to the bound once; elsewhere each segment whose bound broke its
            # guess grows to 1.5× the bound (a fixed-point iteration: D grows with G)
            grow = np.where(dd < guess, guess, np.where(np.isfinite(dd), 1.5 * dd + 1e-300, 1e300))
            guess = np.where(ok[:, None], dd * (1 + 1e-6) + 1e-300, grow)
            guess = np.minimum(guess, 1e300)
            rate = np.where(np.isfinite(rate_l), np.maximum(rate_l * 1.01, rate * ok[:, None, None]), 1e300)
        assert best is not None
        # restart over a larger box only when the centre's linear tube itself leaves it (the trajectories do);
        # a cell whose remainder alone pushes the tube out stays unproven and is split
        linear_out = np.any((cells.linear_hull_lo < self.outer.lower) | (cells.linear_hull_hi > self.outer.upper), axis=(1, 2))
        if np.any(escaped & ~valid & linear_out):
            sel = escaped & ~valid & linear_out
            raise OuterBoxLeft(Box(lo[sel].min(axis=(0, 1)), hi[sel].max(axis=(0, 1))), self.allowance.segments)
        mu_l, rate_l, r, dd, lo, hi = best
        return self._spec_bounds(cells, mu_l, rate_l, r, dd, valid, lo, hi)

    def _spec_bounds(
        self, cells: Cells, mu: np.ndarray, rate: np.ndarray, r: np.ndarray, dd: np.ndarray, valid: np.ndarray, lo: np.ndarray, hi: np.ndarray
    ) -> Bounds:
        """g's lower bound per cell from the proven tube (remainder r at the nodes, dd on the segments), and where to split."""
        n_cells, K, q = len(cells), self.K, len(self.atoms.kinds)
        rows = np.arange(n_cells)
        atom_lo = np.empty((q, n_cells))
        atom_c = np.empty((q, n_cells))
        width = np.zeros((q, n_cells))
        numeric = np.zeros((q, n_cells))
        shares = np.zeros((q, n_cells, self.P))
        for a, kind in enumerate(self.atoms.kinds):
            lc = self.atoms.lipschitz[a] * self.atom_row_inv[a]
            if kind == "final":
                rem = lc * r[:, K]
                atom_c[a] = cells.final_atom_centre[:, a]
                atom_lo[a] = cells.final_atom_linear_lower[:, a] - rem
                width[a] = atom_c[a] - atom_lo[a]
                shares[a] = cells.final_atom_linear_share[:, a]
                numeric[a] = rem
                continue
            coords = self.atoms.coords[a]
            srate = self.atoms.lipschitz[a] * (rate[:, :, coords].max(axis=2) if coords else np.zeros((n_cells, K))) + self.atoms.time_rates[a]
            slack = lc * dd + srate * (self.h / 2)  # (N, K)
            lower = cells.atom_linear_lower[:, :, a] - slack
            if kind == "always":
                k = np.argmin(lower, axis=1)
                atom_c[a] = cells.atom_centre[:, :, a].min(axis=1)
            else:
                k = np.argmax(lower, axis=1)
                atom_c[a] = cells.atom_centre[:, :, a].max(axis=1)
            atom_lo[a] = lower[rows, k]
            width[a] = atom_c[a] - atom_lo[a]
            numeric[a] = slack[rows, k]
            shares[a] = cells.atom_linear_share[rows, k, a]
        g_lo = self.p.spec.combine(atom_lo)
        g_c = self.p.spec.combine(atom_c)
        g_lo = np.where(valid, g_lo, -np.inf)
        # the atom to work on: the widest among those that are not yet certified
        open_w = np.where(atom_lo < 0, width, -1.0)
        star = np.argmax(open_w, axis=0)
        contrib = shares[star, rows]
        return Bounds(
            g_lower=g_lo,
            g_centre=g_c,
            width_share=np.abs(contrib),
            linear_direction=contrib,
            numeric_width=numeric[star, rows],
            tube_proven=valid,
            mu_max=np.max(mu, axis=1),
            tube_lo=np.min(np.where(valid[:, None, None], lo, np.inf), axis=(0, 1)),
            tube_hi=np.max(np.where(valid[:, None, None], hi, -np.inf), axis=(0, 1)),
        )



def _expand(mask: np.ndarray, like: np.ndarray) -> np.ndarray:
    return mask.reshape(mask.shape + (1,) * (like.ndim - 1))
