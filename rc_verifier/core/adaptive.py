"""Adaptive refinement with per-cell sensitivities and local bounds: split only where the bound is too coarse.

A *cell* is a box C_x × U_0 × … × U_{K−1} of initial states and piecewise-constant inputs, with
centre (x̂₀, û) and half-widths h = (h_x, h_u) ∈ R^P, P = n + K·m. Its centre trajectory x̂ is
simulated together with its sensitivity S(t) = ∂x(t)/∂(x₀, u) (Ṡ = J_x(x̂) S + J_u(x̂) on the
active segment's columns). A true trajectory y of the cell differs from x̂ by the linear part
ℓ = S δ (|ℓ| ≤ |S| h componentwise, exact for linear systems) plus a remainder e = y − x̂ − ℓ with

    ė = J̄_x e + (J̄_x − J_x(x̂)) ℓ + (J̄_u − J_u(x̂)) δu,

J̄ mean-value Jacobians. In the metric ‖z‖₂, z = R x (rc_verifier/core/metric.py), segment by segment:

    r_0 = 0,   r_{k+1} = a_k r_k + φ_k F_k + (integration error),   ‖R e(t)‖ ≤ D_k = max(1, a_k) r_k + φ_k F_k + …

with a_k = e^{μ_k δt}, φ_k = (a_k − 1)/μ_k, μ_k ≥ μ₂(R J̄_x R⁻¹) and the forcing F_k ≥ ‖|R| W_x m_k‖ +
‖|R| W_u h_u,k‖, where W = width of the interval Jacobian over the cell's tube on segment k and m_k
bounds |S| h on the segment: *local* constants, per cell and per segment, taken by interval
arithmetic. The tube is found by a guess that is then checked (a first-exit argument). A spec
atom's lower bound at a sample is h(x̂) − L_h (max_i (|S| h)_i + ‖R⁻¹‖_row D_k), minus rate·δ/2
between samples. A cell is

* certified when the lower bound of g is ≥ 0 (every trajectory in it is safe);
* a falsifier when the reference re-simulation of its centre has g < 0 (a genuine witness);
* at the resolution floor when the bound's width is ≤ ε (a relaxed falsifier, as in §4);
* split otherwise, in three along the dimension with the largest share |S_ij| h_j at the binding
  sample (children of an input split on segment j share the prefix up to node j).

Whatever has been certified stays certified; under a time limit the result reports how much of
X_init × U is certified, the regions still open and the δ with g ≥ −δ proven everywhere.
"""

from __future__ import annotations

import math
import time
from collections.abc import Callable
from dataclasses import dataclass, field

import numpy as np
import sympy

from . import metric as metrics
from . import reference
from .dynamics import SymbolicDynamics
from .errors import Cancelled, InputError, NumericalError
from .integrate import integrate_segments
from .interval import IntervalDomainError, IntervalFunction, UnsupportedExpression
from .problem import Box, Problem
from .result import Margin, Verdict, VerificationResult, Witness
from .spec_bounds import round_down, spec_constants

#: cells processed per round (one batched integration per segment)
BATCH = 2048
#: cells with the lowest centre g processed next, ahead of the rest: a cheap dive towards a falsifier
DIVE = 8
#: open cells kept at most (≈1.5 kB each for K = 10, n = 4): beyond it the run stops, inconclusive
MAX_OPEN = 400_000
MAX_STEPS = 8192
#: a batch that leaves f's domain is halved down to this many boxes to isolate the bad ones
DOMAIN_ISOLATE = 32


class _TimeUp(Exception):
    """The time limit passed inside a long loop: the run stops and reports what it has."""


class _OverBudget(Exception):
    """The set-up alone (the first cell's K segments) does not fit the budget."""

    def __init__(self, message: str, segments: int) -> None:
        super().__init__(message)
        self.segments = segments


@dataclass
class Cells:
    """Struct of arrays, one row per cell: its box, and its centre trajectory's summaries per segment."""

    x0: np.ndarray  # (N, n) centre of the initial cell
    hx: np.ndarray  # (N, n) half-widths
    uc: np.ndarray  # (N, K, m) centre input per segment
    hu: np.ndarray  # (N, K, m) half-widths
    vol: np.ndarray  # (N,) fraction of X_init × U^K
    depth: np.ndarray  # (N,) number of splits
    nodes: np.ndarray  # (N, K+1, n) centre states at the segment ends
    sens: np.ndarray  # (N, K+1, n, P) sensitivities at the segment ends
    ext: np.ndarray  # (N, K, q) min (always) / max (eventually) of each atom over the samples of a segment (centre)
    lin: np.ndarray  # (N, K, q) the same of h(x̂) − L max_i (|S| h)_i (centre minus the linear part)
    share: np.ndarray  # (N, K, q, P) L |S_ij| h_j at the sample that gives ``lin``
    fin: np.ndarray  # (N, q) atoms at D_T (centre)
    fin_lin: np.ndarray  # (N, q)
    fin_share: np.ndarray  # (N, q, P)
    hlo: np.ndarray  # (N, K, n) hull of x̂ − |S| h over the samples of a segment
    hhi: np.ndarray  # (N, K, n) hull of x̂ + |S| h
    msup: np.ndarray  # (N, K, n) max of |S| h over the samples of a segment
    e_end: np.ndarray  # (N, K) summed local error estimates of the segment (x, infinity norm)
    e_max: np.ndarray  # (N, K) at any sample

    def __len__(self) -> int:
        return int(self.vol.shape[0])

    def take(self, idx: np.ndarray) -> Cells:
        return Cells(*(getattr(self, f)[idx] for f in _FIELDS))

    @staticmethod
    def concat(parts: list[Cells]) -> Cells:
        return Cells(*(np.concatenate([getattr(p, f) for p in parts]) for f in _FIELDS))


_FIELDS = (
    "x0", "hx", "uc", "hu", "vol", "depth", "nodes", "sens", "ext", "lin", "share", "fin", "fin_lin", "fin_share",
    "hlo", "hhi", "msup", "e_end", "e_max",
)


@dataclass
class Bounds:
    """What the local bound says about each cell of a batch."""

    g_lo: np.ndarray  # (N,) lower bound of g over the cell (−inf where no tube could be proven)
    g_c: np.ndarray  # (N,) g of the centre (sampled, numerical)
    contrib: np.ndarray  # (N, P) share of the binding atom's bound width per splittable dimension
    direction: np.ndarray  # (N, P) the same, signed: which corner of the cell the linear part points to
    numeric: np.ndarray  # (N,) width spent on integration error and time sampling
    valid: np.ndarray  # (N,) a tube was proven
    mu_max: np.ndarray  # (N,) largest local μ used
    tube_lo: np.ndarray  # (n,) hull of every proven tube
    tube_hi: np.ndarray


@dataclass
class Coverage:
    """How much of X_init × U^K is certified, and at which refinement depth."""

    certified: float = 0.0
    floor: float = 0.0
    open: float = 1.0
    by_depth: dict[int, float] = field(default_factory=dict)
    #: the radius each depth certified: the largest bound width g_centre − g_lower among its certified cells
    width_by_depth: dict[int, float] = field(default_factory=dict)
    cells_certified: int = 0
    cells_floor: int = 0
    cells_open: int = 1
    worst_open: list[dict] = field(default_factory=list)
    g_lower: float = -math.inf  # g ≥ g_lower proven for every trajectory
    g_certified: float = math.inf  # the smallest lower bound of g among the certified cells

    def to_dict(self) -> dict:
        return {
            "certified_fraction": self.certified,
            "floor_fraction": self.floor,
            "open_fraction": self.open,
            "certified_by_depth": {str(k): v for k, v in sorted(self.by_depth.items())},
            "bound_width_by_depth": {str(k): v for k, v in sorted(self.width_by_depth.items())},
            "cells_certified": self.cells_certified,
            "cells_at_floor": self.cells_floor,
            "cells_open": self.cells_open,
            "worst_open_cells": self.worst_open,
            "g_lower_bound": self.g_lower if math.isfinite(self.g_lower) else str(self.g_lower),
        }


def _without_dirac(exprs: list[sympy.Expr]) -> tuple[list[sympy.Expr], list[sympy.Expr], list[tuple[int, ...]]]:
    """(exprs with every DiracDelta set to 0, the distinct DiracDelta arguments, per expr the indices of its arguments).

    sympy differentiates abs, min, max, sign and Heaviside into sign/Heaviside (bounded) and, one order
    further, DiracDelta(g). DiracDelta(g) (and its derivatives) is 0 wherever g ≠ 0, so the cleaned
    expression is exact on every box over which the enclosure of g excludes 0; on a box where it holds 0
    the expression has no bound at all (the caller makes it ±inf there).
    """
    args: list[sympy.Expr] = []
    index: dict[sympy.Expr, int] = {}
    clean, uses = [], []
    for e in exprs:
        deltas = e.atoms(sympy.DiracDelta) if isinstance(e, sympy.Basic) else set()
        ids = []
        for d in sorted(deltas, key=sympy.default_sort_key):
            g = d.args[0]
            if g not in index:
                index[g] = len(args)
                args.append(g)
            ids.append(index[g])
        clean.append(e.xreplace({d: sympy.S.Zero for d in deltas}) if deltas else e)
        uses.append(tuple(sorted(set(ids))))
    return clean, args, uses


def _touching(alo: np.ndarray, ahi: np.ndarray, uses: list[tuple[int, ...]]) -> np.ndarray | None:
    """(exprs, B) mask: the box may hold a zero of one of the expression's DiracDelta arguments; None if none can."""
    if not any(uses):
        return None
    hit = (alo <= 0) & (ahi >= 0)  # (args, B)
    out = np.zeros((len(uses), alo.shape[1]), dtype=bool)
    for i, ids in enumerate(uses):
        if ids:
            out[i] = np.any(hit[list(ids)], axis=0)
    return out


class _Jacobians:
    """Interval enclosures of ∂f/∂x, ∂f/∂u and f over many boxes at once, and of the second derivatives of f.

    Non-smooth dynamics (abs, min, max: Lipschitz, with kinks): the first derivatives hold sign/Heaviside,
    whose enclosures ([−1, 1], [0, 1] on a box across the kink) contain every one-sided directional
    derivative, so they are interval slopes (they contain the Clarke Jacobian) and the mean-value
    argument holds. The second derivatives hold DiracDelta: on a box across a kink they are unbounded
    (+inf here) and the caller uses the first-order remainder instead. A discontinuous f (sign,
    Heaviside) has DiracDelta already in its first derivatives: a box across the discontinuity gets an
    unbounded Jacobian, so no cell whose tube reaches it is ever certified.
    """

    #: values (expressions × boxes) evaluated at once: bounds the memory of one enclosure call
    CHUNK_VALUES = 4_000_000

    def __init__(self, problem: Problem) -> None:
        dyn = problem.dynamics
        assert isinstance(dyn, SymbolicDynamics)
        self.n, self.m = problem.n, problem.m
        exprs = list(dyn.jacobian_x) + list(dyn.jacobian_u) + list(dyn.rhs)
        variables = dyn.states + dyn.inputs
        # second derivatives ∂²f_i/∂v_a∂v_b, v = (x, u): they bound how far J moves across a cell's cross-section
        hess = [sympy.diff(f, a, b) for f in dyn.rhs for a in variables for b in variables]
        first, self._first_args, self._first_uses = _without_dirac(exprs)
        second, self._hess_args, self._hess_uses = _without_dirac(hess)
        n = self.n
        rows = [i for i in range(n) if any(self._first_uses[i * n + j] for j in range(n))]
        rows += [i for i in range(n) if self.m and any(self._first_uses[n * n + i * self.m + j] for j in range(self.m))]
        #: states whose right-hand side jumps (DiracDelta in its first derivatives): nothing across the jump is certified
        self.discontinuous = [(str(dyn.states[i]), dyn.rhs[i]) for i in sorted(set(rows))]
        #: the second derivatives hold DiracDelta (kinks): where a box reaches one, the remainder is first-order
        self.kinks = any(self._hess_uses)
        self.n_first = len(first)
        self.n_args = len(self._first_args)
        symbols = variables + dyn.params
        try:
            self.fn = IntervalFunction(first + self._first_args + second + self._hess_args, symbols)
            self.second_order = True
            self.note = ""
        except UnsupportedExpression as exc:
            try:
                self.fn = IntervalFunction(first + self._first_args, symbols)
            except UnsupportedExpression as inner:
                raise InputError(f"problem {problem.name!r}: the adaptive search cannot enclose ∂f/∂x, ∂f/∂u: {inner}") from None
            self.second_order = False
            self.note = f"second derivatives of f not enclosable ({exc}): first-order remainder on every cell"
        self.pvals = np.array([problem.params[str(p)] for p in dyn.params], dtype=np.float64)
        #: the arguments g of the first derivatives' DiracDelta(g): f jumps where one of them is 0
        self.jump_fn = sympy.lambdify(dyn.all_symbols, self._first_args, modules="numpy", dummify=True) if self._first_args else None
        self.n_out = len(first) + len(self._first_args) + (len(second) + len(self._hess_args) if self.second_order else 0)

    def chunk(self) -> int:
        """Boxes per enclosure call, so that one call holds at most CHUNK_VALUES values."""
        return max(64, self.CHUNK_VALUES // max(1, self.n_out))

    def __call__(self, xlo: np.ndarray, xhi: np.ndarray, ulo: np.ndarray, uhi: np.ndarray):
        """Boxes as (B, n) and (B, m): jx (B, n, n), ju (B, n, m), f (B, n) as (lo, hi), and sup |∂²f_i/∂v_a∂v_b| (B, n, n+m, n+m).

        ±inf in jx/ju where a box reaches a discontinuity of f, +inf in the second derivatives where it
        reaches a kink (or where they cannot be enclosed at all).
        """
        b = xlo.shape[0]
        p = np.repeat(self.pvals[:, None], b, axis=1)
        lo = np.concatenate([xlo.T, ulo.T, p])
        hi = np.concatenate([xhi.T, uhi.T, p])
        elo, ehi = self.fn(lo, hi)
        n, m = self.n, self.m
        nn, nm = n * n, n * m
        first, a1 = self.n_first, self.n_first + self.n_args
        touch = _touching(elo[first:a1], ehi[first:a1], self._first_uses)
        if touch is not None:
            elo[:first] = np.where(touch, -np.inf, elo[:first])
            ehi[:first] = np.where(touch, np.inf, ehi[:first])

        def split(e: np.ndarray):
            return e[:nn].T.reshape(b, n, n), e[nn : nn + nm].T.reshape(b, n, m), e[nn + nm : first].T.reshape(b, n)

        shape = (b, n, n + m, n + m)
        if self.second_order:
            h_end = a1 + len(self._hess_uses)
            hmag = np.maximum(np.abs(elo[a1:h_end]), np.abs(ehi[a1:h_end]))
            touch = _touching(elo[h_end:], ehi[h_end:], self._hess_uses)
            if touch is not None:
                hmag = np.where(touch, np.inf, hmag)
            hessian = hmag.T.reshape(shape)
        else:
            hessian = np.full(shape, np.inf)
        return split(elo), split(ehi), hessian


def _point_jacobians(problem: Problem) -> Callable[[np.ndarray, np.ndarray, int], tuple[np.ndarray, np.ndarray]]:
    """J_x (n, n, N) and J_u (n, m, N) at a batch of points, compiled once from the symbolic Jacobians."""
    dyn = problem.dynamics
    assert isinstance(dyn, SymbolicDynamics)
    n, m = problem.n, problem.m
    # DiracDelta → 0: exact off a discontinuity of f; a centre whose tube reaches one is never certified
    entries, _, _ = _without_dirac(list(dyn.jacobian_x) + list(dyn.jacobian_u))
    fn = sympy.lambdify(dyn.all_symbols, entries, modules="numpy", cse=True, dummify=True)
    pvals = [float(problem.params[str(p)]) for p in dyn.params]
    nn = n * n

    def jac(x: np.ndarray, u: np.ndarray, count: int) -> tuple[np.ndarray, np.ndarray]:
        out = np.empty((len(entries), count))
        for i, v in enumerate(fn(*x, *u, *pvals)):
            out[i] = v
        return out[:nn].reshape(n, n, count), out[nn:].reshape(n, m, count)

    return jac


class _SegmentAccumulator:
    """The sample hook of one segment: centre values, centre minus linear part, hulls, and shares per dimension."""

    def __init__(self, search: AdaptiveSearch, state: np.ndarray, half: np.ndarray, t0: float, k: int) -> None:
        self.s = search
        self.half = half
        self.t0 = t0
        self.k = k
        n, count = search.n, state.shape[1]
        q = len(search.kinds)
        self.ext = np.empty((q, count))
        self.lin = np.empty((q, count))
        self.share = np.zeros((q, search.P, count))
        vals, lins, shares = self.evaluate(state, t0, 0.0)
        self.ext[:] = vals
        self.lin[:] = lins
        self.share[:] = shares
        x, mag = state[:n], self._mag(self._sens(state, 0.0))
        self.lo = x - mag
        self.hi = x + mag
        self.msup = mag.copy()

    def _sens(self, state: np.ndarray, tau: float) -> np.ndarray:
        """S at this sample: (n, P) shared by every cell (linear dynamics) or (n, P, count) carried in the state."""
        s = self.s
        if s.s_grid is not None:
            return s.s_grid[self.k][round(tau / s.h)]
        return state[s.n :].reshape(s.n, s.P, state.shape[1])

    def _mag(self, sens: np.ndarray) -> np.ndarray:
        """|S| h: the largest linear deviation of each state (n, count)."""
        if sens.ndim == 2:
            return np.abs(sens) @ self.half
        return np.einsum("ipc,pc->ic", np.abs(sens), self.half)

    def evaluate(self, state: np.ndarray, t: float, tau: float) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """Per atom: h(x̂), h(x̂) − L max_i (|S| h)_i over its coordinates, and the signed shares L S_i*j h_j."""
        s = self.s
        n, count = s.n, state.shape[1]
        x = state[:n]
        sens = self._sens(state, tau)
        mag = self._mag(sens)
        q = len(s.kinds)
        vals = np.empty((q, count))
        lins = np.empty((q, count))
        shares = np.zeros((q, s.P, count))
        cols = np.arange(count)
        for a, pred in enumerate(s.predicates):
            vals[a] = pred(x, t)
            coords = s.coords[a]
            if not coords:
                lins[a] = vals[a]
                continue
            sub = mag[coords]
            pick = np.asarray(coords)[np.argmax(sub, axis=0)]
            lins[a] = vals[a] - s.l_atom[a] * sub.max(axis=0)
            row = sens[pick] if sens.ndim == 2 else sens[pick, :, cols]  # (count, P)
            shares[a] = s.l_atom[a] * row.T * self.half
        return vals, lins, shares

    def __call__(self, state: np.ndarray, tau: float) -> None:
        s = self.s
        s._tick()  # after every RK step: a long segment batch stops within one step of the time limit
        n = s.n
        vals, lins, shares = self.evaluate(state, self.t0 + tau, tau)
        mag = self._mag(self._sens(state, tau))
        x = state[:n]
        np.minimum(self.lo, x - mag, out=self.lo)
        np.maximum(self.hi, x + mag, out=self.hi)
        np.maximum(self.msup, mag, out=self.msup)
        for a, kind in enumerate(s.kinds):
            if kind == "always":
                better = lins[a] < self.lin[a]
                np.minimum(self.ext[a], vals[a], out=self.ext[a])
            elif kind == "eventually":
                better = lins[a] > self.lin[a]
                np.maximum(self.ext[a], vals[a], out=self.ext[a])
            else:
                continue
            self.lin[a] = np.where(better, lins[a], self.lin[a])
            self.share[a] = np.where(better[None, :], shares[a], self.share[a])


class AdaptiveSearch:
    """One adaptive run: build with a problem and ε, call :meth:`run`."""

    def __init__(
        self,
        problem: Problem,
        eps: float,
        *,
        time_limit: float | None = None,
        budget: float = 2.0e7,
        metric: str = "auto",
        stop_at_first: bool = True,
        cancel: Callable[[], bool] | None = None,
        progress: Callable[[float, int], None] | None = None,
        outer: Box | None = None,
    ) -> None:
        if not isinstance(problem.dynamics, SymbolicDynamics):
            raise InputError("the adaptive search needs symbolic dynamics (black-box problems: use the uniform search)")
        if problem.horizon < 1:
            raise InputError("the adaptive search needs a horizon of at least one segment")
        self.p = problem
        self.eps = eps
        self.time_limit = time_limit
        #: wall-clock deadline of the whole search, set-up included (checked by _tick inside the long loops)
        self.deadline = None if time_limit is None else time.perf_counter() + time_limit
        self.limit_label = time_limit  # the user's limit, for messages (a restart runs on what is left of it)
        self.boxes_bounded = 0
        self.boxes_first_order = 0
        self.unbounded_root = False
        self.cells_across = 0  # open cells whose centre trajectory crosses a discontinuity of f
        self.budget = budget
        self.stop_at_first = stop_at_first
        self.cancel = cancel
        self.progress = progress
        self.n, self.m, self.K = problem.n, problem.m, problem.horizon
        self.dt = problem.dt
        self.f = problem.dynamics.batch(problem.params)
        self.jac = _Jacobians(problem)
        self.P = self.n + self.K * self.m  # splittable dimensions: initial states, then inputs per segment
        self.jac_point = _point_jacobians(problem)
        dyn = problem.dynamics
        moving = set(dyn.states) | set(dyn.inputs)
        #: constant Jacobians: every cell shares one sensitivity S(t), integrated once
        self.linear = all(not (e.free_symbols & moving) for e in list(dyn.jacobian_x) + list(dyn.jacobian_u))
        self.s_grid: list[np.ndarray] | None = None
        self._err_scale = np.concatenate([np.ones(self.n), np.zeros(self.n * self.P)])  # errors of x only
        #: the box over which the global constants (error growth, spec constants) hold; every tube must stay in it
        self.outer = outer if outer is not None else widen(problem.state_box)
        self.segments = 0
        self.rounds = 0
        self.checked = 0
        self.notes: list[str] = []
        self._global_constants()
        self._root_cells = self._root()
        self._refine_steps()
        self.metric = self._choose_metric(metric)
        self._metric_consts()

    def _set_steps(self, steps: int) -> None:
        self.steps = int(min(MAX_STEPS, steps))
        self.h = self.dt / self.steps
        self.s_grid = self._shared_sensitivities() if self.linear else None

    def _shared_sensitivities(self) -> list[np.ndarray]:
        """Linear dynamics: S(t) is the same for every cell; integrate it once, at every step of every segment."""
        n, P = self.n, self.P
        x = np.zeros(n)
        sens = np.zeros((n, P))
        sens[:, :n] = np.eye(n)
        u0 = 0.5 * (self.p.input_box.lower + self.p.input_box.upper)
        grid: list[np.ndarray] = []
        if self.segments + self.K > self.budget:
            raise _OverBudget(f"budget of {self.budget:.3g} segments is below the {self.K} segments of the shared sensitivities", self.segments)
        for k in range(self.K):
            state = np.concatenate([x, sens.reshape(-1)])[:, None]
            samples = [sens.copy()]

            def keep(st: np.ndarray, _tau: float, samples=samples) -> None:
                self._tick()
                samples.append(st[n:, 0].reshape(n, P).copy())

            res = integrate_segments(self._augmented(k), state, u0[:, None], self.dt, self.steps, 0.0, self._err_scale, keep)
            self.segments += 1
            x, sens = res.x_end[:n, 0], res.x_end[n:, 0].reshape(n, P)
            grid.append(np.array(samples))
        return grid

    def _refine_steps(self) -> None:
        """Steps per segment so that checking the spec between samples costs ≤ 20 % of ε on the rates really met.

        The root cell's tube holds every trajectory, so |f| over it bounds every rate that matters.
        """
        # only the step count depends on this (soundness does not): |f| over the root's linear tube, x̂ ± |S| h
        root = self._root_cells
        lo, hi = root.hlo.min(axis=(0, 1)), root.hhi.max(axis=(0, 1))
        (_, _, fl), (_, _, fh), _ = self._enclose_safe(lo[None], hi[None], self.p.input_box.lower[None], self.p.input_box.upper[None])
        rate = np.maximum(np.abs(fl[0]), np.abs(fh[0]))
        if not np.all(np.isfinite(rate)):
            rate = self.rate_outer
        atom = [
            self.l_atom[a] * (float(np.max(rate[c])) if c else 0.0) + self.time_rate[a]
            for a, c in enumerate(self.coords)
            if self.kinds[a] != "final"
        ]
        top = max(atom, default=0.0)
        if np.isfinite(top) and top > 0:
            steps = max(self.steps, math.ceil(self.dt * top / (2 * 0.2 * self.eps)))
            if steps != self.steps:
                self._set_steps(steps)
                self._root_cells = self._root()

    # ------------------------------------------------------------------ set-up

    def _global_constants(self) -> None:
        p, o = self.p, self.outer
        ulo, uhi = p.input_box.lower[None], p.input_box.upper[None]
        try:
            (gxl, _, _), (gxh, _, _), _ = self.jac(p.state_box.lower[None], p.state_box.upper[None], ulo, uhi)
        except IntervalDomainError as exc:
            raise InputError(f"problem {p.name!r}: {exc}") from None
        try:
            (jxl, _jul, fl), (jxh, _juh, fh), _ = self.jac(o.lower[None], o.upper[None], ulo, uhi)
        except IntervalDomainError as exc:
            raise OuterDomainError(
                f"problem {p.name!r}: only over the widened box {o.to_list()} (the adaptive search's outer box), not over X: {exc}"
            ) from None
        if not np.all(np.isfinite(fh)) or not np.all(np.isfinite(fl)):
            raise InputError(f"problem {p.name!r}: f unbounded over {o.to_list()} (the adaptive search's outer box, X widened)")
        if not np.all(np.isfinite(jxl)) or not np.all(np.isfinite(jxh)):
            self.notes.append(
                f"∂f/∂x unbounded over the outer box {o.to_list()}: cells whose tube reaches where it is unbounded are not certified"
            )
        mag = np.maximum(np.abs(gxl[0]), np.abs(gxh[0]))
        # sup ‖∂f/∂x‖∞ over X: only sets the step count; errors are propagated with each cell's local μ
        self.growth = float(np.max(mag.sum(axis=1), initial=0.0)) if np.all(np.isfinite(mag)) else 1.0 / self.dt
        self.rate_outer = np.maximum(np.abs(fl[0]), np.abs(fh[0]))
        sc = spec_constants(p, o, self.rate_outer)
        self.predicates = sc.predicates
        self.l_atom = np.array(sc.lipschitz)
        self.atom_rates = list(sc.atom_rates)  # over the outer box: for reference re-simulation
        self.kinds = [a.kind for a in p.spec.atoms]
        states = p.dynamics.states  # type: ignore[attr-defined]
        self.coords = [a.predicate.coords(states) for a in p.spec.atoms]
        self.time_rate = np.array(sc.time_rates)  # sup |∂h/∂time| per atom
        self.spec_source = sc.sources
        # provisional steps from the growth over X; _refine_steps adds what time sampling needs
        self._set_steps(max(8, math.ceil(4 * self.growth * self.dt)))
        self.t_grid = np.arange(self.K + 1) * self.dt

    def _enclose_safe(self, xlo, xhi, ulo, uhi):
        """The interval enclosures of :class:`_Jacobians`; unbounded (±inf) where a box leaves f's domain.

        A batch with a box outside the domain is halved until the bad boxes are isolated (down to
        DOMAIN_ISOLATE boxes), so that one bad box does not make a whole batch unbounded.
        """
        try:
            return self.jac(xlo, xhi, ulo, uhi)
        except IntervalDomainError:
            b, n, m = xlo.shape[0], self.n, self.m
            if b > DOMAIN_ISOLATE:
                self._tick()
                h = b // 2
                parts = [self._enclose_safe(xlo[:h], xhi[:h], ulo[:h], uhi[:h]), self._enclose_safe(xlo[h:], xhi[h:], ulo[h:], uhi[h:])]
                lo = tuple(np.concatenate([p[0][i] for p in parts]) for i in range(3))
                hi = tuple(np.concatenate([p[1][i] for p in parts]) for i in range(3))
                return lo, hi, np.concatenate([p[2] for p in parts])
            inf = np.full((b, n, n), np.inf), np.full((b, n, m), np.inf), np.full((b, n), np.inf)
            return tuple(-a for a in inf), inf, np.full((b, n, n + m, n + m), np.inf)

    def _crossing(self, cells: Cells) -> np.ndarray:
        """(N,) the centre trajectory changes sides of a discontinuity of f between two segment ends (or ends on it).

        Such a cell, and every cell that holds its centre, contains a trajectory across the jump: no sensitivity
        bound can certify it, so it is reported open instead of split without end.
        """
        out = np.zeros(len(cells), dtype=bool)
        fn = self.jac.jump_fn
        if fn is None or not len(cells):
            return out
        pvals = list(self.jac.pvals)
        count = len(cells)
        for k in range(self.K):
            u = cells.uc[:, k].T if self.m else np.zeros((0, count))
            a = fn(*cells.nodes[:, k].T, *u, *pvals)
            b = fn(*cells.nodes[:, k + 1].T, *u, *pvals)
            for ga, gb in zip(a, b):
                ga, gb = np.broadcast_to(ga, (count,)), np.broadcast_to(gb, (count,))
                out |= ~(ga * gb > 0)  # a sign change, a zero, or NaN: across (or on) the jump
        return out

    def _tick(self) -> None:
        """Stop the run (raise _TimeUp) once the time limit has passed: called inside every long loop."""
        if self.deadline is not None and time.perf_counter() > self.deadline:
            raise _TimeUp()

    def _choose_metric(self, name: str) -> metrics.Metric:
        p = self.p
        xc = 0.5 * (p.state_box.lower + p.state_box.upper)
        uc = 0.5 * (p.input_box.lower + p.input_box.upper)
        (jxl, _, _), (jxh, _, _), _ = self._enclose_safe(xc[None], xc[None], uc[None], uc[None])
        a = 0.5 * (jxl[0] + jxh[0])
        if name == "identity":
            return metrics.identity(self.n)
        if name == "scaled":
            return metrics.scaled(p.state_box.widths)
        options = metrics.candidates(a, p.state_box.widths)
        if name == "lyapunov":
            lyap = [m for m in options if m.label.startswith("Lyapunov")]
            if not lyap:
                raise InputError("no Lyapunov metric: the Jacobian at the centre of X×U has no usable shifted Lyapunov equation")
            options = lyap
        elif name != "auto":
            raise InputError(f"metric must be one of auto, identity, scaled, lyapunov; got {name!r}")
        # the whole box as one cell: the metric that gives the narrowest bound needs the fewest splits
        root = self._root_cells
        best, best_key = options[0], (math.inf, math.inf)
        tried = 0
        for option in options:
            self.metric = option
            self._metric_consts()
            try:
                b = self._bounds(root)
            except _TimeUp:  # keep the best metric tried so far; run() stops at its first check
                break
            tried += 1
            width = float(b.g_c[0] - b.g_lo[0]) if b.valid[0] else math.inf
            key = (width, self._outer_mu)  # no proof for the whole box: the most contracting metric
            if key < best_key:
                best, best_key = option, key
        best_width = best_key[0]
        cut = f"; time limit: {tried} of {len(options)} candidates tried" if tried < len(options) else ""
        self.notes.append(f"metric: {best.label} (one-cell bound width {best_width:.4g}{cut})")
        return best

    def _metric_consts(self) -> None:
        mt = self.metric
        self.err_gain = mt.error_gain()
        self.atom_c = np.array([float(np.max(mt.row_inv[c])) if c else 0.0 for c in self.coords])
        o = self.outer
        (jxl, _, _), (jxh, _, _), _ = self._enclose_safe(o.lower[None], o.upper[None], self.p.input_box.lower[None], self.p.input_box.upper[None])
        self._outer_mu = float(metrics.log_norm_bound(mt, jxl, jxh)[0])

    # ------------------------------------------------------------------ simulation

    def _root(self) -> Cells:
        p, n, m, K, q, P = self.p, self.n, self.m, self.K, len(self.kinds), self.P
        x0 = (0.5 * (p.initial_box.lower + p.initial_box.upper))[None]
        hx = (0.5 * p.initial_box.widths)[None]
        uc = np.broadcast_to(0.5 * (p.input_box.lower + p.input_box.upper), (1, K, m)).copy()
        hu = np.broadcast_to(0.5 * p.input_box.widths, (1, K, m)).copy()
        z = np.zeros
        cells = Cells(
            x0=x0, hx=hx, uc=uc, hu=hu, vol=np.ones(1), depth=z(1, dtype=np.int64),
            nodes=z((1, K + 1, n)),
            sens=z((1, K + 1, n, P)) if self.s_grid is None else z((1, K + 1, 0, 0)),
            ext=z((1, K, q)), lin=z((1, K, q)), share=z((1, K, q, P)),
            fin=z((1, q)), fin_lin=z((1, q)), fin_share=z((1, q, P)), hlo=z((1, K, n)), hhi=z((1, K, n)), msup=z((1, K, n)),
            e_end=z((1, K)), e_max=z((1, K)),
        )
        cells.nodes[:, 0] = x0
        if self.s_grid is None:
            cells.sens[:, 0, :, :n] = np.eye(n)
        if self.segments + K > self.budget:
            raise _OverBudget(
                f"budget of {self.budget:.3g} segments is below what the first cell needs ({self.segments} spent on the set-up, "
                f"{K} more for its trajectory)",
                self.segments,
            )
        self._simulate(cells, np.zeros(1, dtype=np.int64))
        return cells

    def _augmented(self, k: int) -> Callable[[np.ndarray, np.ndarray], np.ndarray]:
        """ẋ = f(x, u) with Ṡ = J_x S + J_u on the columns of segment k's inputs, as one batch RHS."""
        n, m, P, f, jac = self.n, self.m, self.P, self.f, self.jac_point
        cols = slice(n + k * m, n + (k + 1) * m)

        def rhs(state: np.ndarray, u: np.ndarray) -> np.ndarray:
            count = state.shape[1]
            x = state[:n]
            jx, ju = jac(x, u, count)
            sens = state[n:].reshape(n, P, count)
            out = np.empty_like(state)
            out[:n] = f(x, u)
            ds = np.einsum("ijc,jpc->ipc", jx, sens)
            if m:
                ds[:, cols, :] += ju
            out[n:] = ds.reshape(n * P, count)
            return out

        return rhs

    def _simulate(self, cells: Cells, start: np.ndarray) -> None:
        """(Re-)simulate each cell's centre and sensitivities from segment ``start`` on, in place."""
        n, P, K = self.n, self.P, self.K
        for k in range(K):
            act = np.flatnonzero(start <= k)
            if act.size == 0:
                continue
            if self.cancel is not None and self.cancel():
                raise Cancelled("cancelled")
            count = act.size
            linear = self.s_grid is not None
            state = np.empty((n if linear else n + n * P, count))
            state[:n] = cells.nodes[act, k].T
            if not linear:
                state[n:] = np.moveaxis(cells.sens[act, k], 0, -1).reshape(n * P, count)
            u = np.ascontiguousarray(cells.uc[act, k].T) if self.m else np.zeros((0, count))
            half = np.concatenate([cells.hx[act], cells.hu[act].reshape(count, -1)], axis=1).T  # (P, count)
            acc = _SegmentAccumulator(self, state, half, self.t_grid[k], k)
            if linear:
                res = integrate_segments(self.f, state, u, self.dt, self.steps, 0.0, np.ones(n), acc)
            else:
                res = integrate_segments(self._augmented(k), state, u, self.dt, self.steps, 0.0, self._err_scale, acc)
            self.segments += count
            cells.nodes[act, k + 1] = res.x_end[:n].T
            if not linear:
                cells.sens[act, k + 1] = np.moveaxis(res.x_end[n:].reshape(n, P, count), -1, 0)
            cells.ext[act, k] = acc.ext.T
            cells.lin[act, k] = acc.lin.T
            cells.share[act, k] = np.moveaxis(acc.share, -1, 0)
            cells.hlo[act, k] = acc.lo.T
            cells.hhi[act, k] = acc.hi.T
            cells.msup[act, k] = acc.msup.T
            cells.e_end[act, k] = res.err_end
            cells.e_max[act, k] = res.err_max
            if k == K - 1:
                vals, lins, shares = acc.evaluate(res.x_end, self.t_grid[-1], self.dt)
                cells.fin[act] = vals.T
                cells.fin_lin[act] = lins.T
                cells.fin_share[act] = np.moveaxis(shares, -1, 0)

    # ------------------------------------------------------------------ the local bound

    def _deviation(self, cells: Cells, mu: np.ndarray, force: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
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
            dd[:, k] = up * r[:, k] + inp[:, k] + gain * up * cells.e_max[:, k]
            r[:, k + 1] = a[:, k] * r[:, k] + inp[:, k] + gain * up * cells.e_end[:, k]
        return r, dd

    def _tube(self, cells: Cells, dd: np.ndarray, rate: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Boxes (N, K, n) that hold every trajectory of the cell if its remainder is ≤ dd and |f| ≤ rate."""
        pad = self.metric.row_inv[None, None, :] * dd[:, :, None] + rate * (self.h / 2)
        with np.errstate(invalid="ignore"):
            return cells.hlo - pad, cells.hhi + pad

    def _local(self, cells: Cells, lo: np.ndarray, hi: np.ndarray, guess: np.ndarray):
        """Local μ_k, remainder forcing F_k and |f| bounds over the boxes (N, K, n); inf where unbounded.

        Evaluated in chunks of boxes (bounded memory), with the time limit checked between chunks.
        """
        n_cells, K, n, m = len(cells), self.K, self.n, self.m
        ulo = (cells.uc - cells.hu).reshape(n_cells * K, m)
        uhi = (cells.uc + cells.hu).reshape(n_cells * K, m)
        flat_lo, flat_hi = lo.reshape(-1, n), hi.reshape(-1, n)
        ok = np.all(np.isfinite(flat_lo), axis=1) & np.all(np.isfinite(flat_hi), axis=1)
        flat_lo = np.where(ok[:, None], flat_lo, 0.0)
        flat_hi = np.where(ok[:, None], flat_hi, 0.0)
        msup = cells.msup.reshape(-1, n)
        hu = cells.hu.reshape(n_cells * K, m)
        g = guess.reshape(-1)
        total = flat_lo.shape[0]
        mu = np.empty(total)
        force = np.empty(total)
        rate = np.empty((total, n))
        first = np.zeros(total, dtype=bool)
        step = self.jac.chunk()
        for s0 in range(0, total, step):
            self._tick()
            sl = slice(s0, s0 + step)
            mu[sl], force[sl], rate[sl], first[sl] = self._local_chunk(flat_lo[sl], flat_hi[sl], ulo[sl], uhi[sl], msup[sl], hu[sl], g[sl])
        finite = ok & np.isfinite(mu) & np.isfinite(force) & np.all(np.isfinite(rate), axis=1)
        self.boxes_bounded += int(finite.sum())
        self.boxes_first_order += int((finite & first).sum())
        mu = np.where(finite, mu, np.inf)
        force = np.where(finite, force, np.inf)
        return mu.reshape(n_cells, K), force.reshape(n_cells, K), rate.reshape(n_cells, K, n), finite.reshape(n_cells, K)

    def _local_chunk(self, xlo, xhi, ulo, uhi, msup, hu, guess):
        """:meth:`_local` on (B, ·) rows: (μ, F, |f|, first-order remainder used) per box."""
        m = self.m
        (jxl, jul, fl), (jxh, juh, fh), hmag = self._enclose_safe(xlo, xhi, ulo, uhi)
        with np.errstate(invalid="ignore", over="ignore"):
            mu = metrics.log_norm_bound(self.metric, jxl, jxh)
            rate = np.maximum(np.abs(fl), np.abs(fh))
            absr = np.abs(self.metric.r)
            # m_k: |S| h between samples may exceed its sampled max by ≤ (h/2)(|J_x| m + |J_u| h_u) (first order, inflated)
            jmag = np.maximum(np.abs(jxl), np.abs(jxh))
            umag = np.maximum(np.abs(jul), np.abs(juh))
            drift = np.einsum("bij,bj->bi", jmag, msup) + (np.einsum("bij,bj->bi", umag, hu) if m else 0.0)
            grow = np.exp(np.minimum(jmag.sum(axis=2).max(axis=1) * self.h / 2, 700.0))[:, None]
            msup = (msup + drift * (self.h / 2)) * grow
            # |z| ≤ |S| h + ‖R⁻¹‖_row G; the remainder's forcing ≤ Σ_ab H_iab dv_a w_b with dv = (|z|, h_u), w = (|ℓ|, h_u)
            dz = msup + self.metric.row_inv[None, :] * guess[:, None]
            dv = np.concatenate([dz, hu], axis=1)
            wv = np.concatenate([msup, hu], axis=1)
            v = np.einsum("bicd,bc,bd->bi", hmag, wv, dv)
            second = np.linalg.norm(np.einsum("ij,bj->bi", absr, v), axis=1)
            # first order (no second derivatives: a kink of abs/min/max in the tube, or none enclosable): J̄ and
            # J(x̂) both lie in the tube's interval Jacobian, so |J̄ − J(x̂)| ≤ its width W and the forcing ≤ W_x |ℓ| + W_u h_u
            v1 = np.einsum("bij,bj->bi", jxh - jxl, msup) + (np.einsum("bij,bj->bi", juh - jul, hu) if m else 0.0)
            first = np.linalg.norm(np.einsum("ij,bj->bi", absr, v1), axis=1)
            use_first = ~np.isfinite(second)
            force = np.where(use_first, first, second) * (1 + metrics.REL_SLACK)
        return mu, force, rate, use_first

    def _bounds(self, cells: Cells) -> Bounds:
        """Prove a tube for every cell (guess, then check) and bound g over the cell."""
        n_cells, K = len(cells), self.K
        rate = np.broadcast_to(self.rate_outer, (n_cells, K, self.n))
        # first guess: a remainder of 1 % of the linear part's size; the check below decides
        guess = 0.01 * cells.msup.max(axis=2)
        guess = np.where(np.isfinite(guess), guess + 1e-12, 1e300)
        rate = np.where(np.isfinite(rate), rate, 1e300)
        best: list[np.ndarray] | None = None
        valid = np.zeros(n_cells, dtype=bool)
        escaped = np.zeros(n_cells, dtype=bool)
        shrunk = np.zeros(n_cells, dtype=bool)
        for _attempt in range(12):
            self._tick()
            if self.cancel is not None and self.cancel():
                raise Cancelled("cancelled")
            lo, hi = self._tube(cells, guess, rate)
            inside = np.all((lo >= self.outer.lower) & (hi <= self.outer.upper), axis=(1, 2))
            mu_l, force, rate_l, finite = self._local(cells, lo, hi, guess)
            r, dd = self._deviation(cells, mu_l, force)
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
        linear_out = np.any((cells.hlo < self.outer.lower) | (cells.hhi > self.outer.upper), axis=(1, 2))
        if np.any(escaped & ~valid & linear_out):
            sel = escaped & ~valid & linear_out
            raise OuterBoxLeft(Box(lo[sel].min(axis=(0, 1)), hi[sel].max(axis=(0, 1))), self.segments)
        mu_l, rate_l, r, dd, lo, hi = best
        return self._spec_bounds(cells, mu_l, rate_l, r, dd, valid, lo, hi)

    def _spec_bounds(self, cells, mu, rate, r, dd, valid, lo, hi) -> Bounds:
        n_cells, K, q = len(cells), self.K, len(self.kinds)
        rows = np.arange(n_cells)
        atom_lo = np.empty((q, n_cells))
        atom_c = np.empty((q, n_cells))
        width = np.zeros((q, n_cells))
        numeric = np.zeros((q, n_cells))
        shares = np.zeros((q, n_cells, self.P))
        for a, kind in enumerate(self.kinds):
            lc = self.l_atom[a] * self.atom_c[a]
            if kind == "final":
                rem = lc * r[:, K]
                atom_c[a] = cells.fin[:, a]
                atom_lo[a] = cells.fin_lin[:, a] - rem
                width[a] = atom_c[a] - atom_lo[a]
                shares[a] = cells.fin_share[:, a]
                numeric[a] = rem
                continue
            coords = self.coords[a]
            srate = self.l_atom[a] * (rate[:, :, coords].max(axis=2) if coords else np.zeros((n_cells, K))) + self.time_rate[a]
            slack = lc * dd + srate * (self.h / 2)  # (N, K)
            lower = cells.lin[:, :, a] - slack
            if kind == "always":
                k = np.argmin(lower, axis=1)
                atom_c[a] = cells.ext[:, :, a].min(axis=1)
            else:
                k = np.argmax(lower, axis=1)
                atom_c[a] = cells.ext[:, :, a].max(axis=1)
            atom_lo[a] = lower[rows, k]
            width[a] = atom_c[a] - atom_lo[a]
            numeric[a] = slack[rows, k]
            shares[a] = cells.share[rows, k, a]
        g_lo = self.p.spec.combine(atom_lo)
        g_c = self.p.spec.combine(atom_c)
        g_lo = np.where(valid, g_lo, -np.inf)
        # the atom to work on: the widest among those that are not yet certified
        open_w = np.where(atom_lo < 0, width, -1.0)
        star = np.argmax(open_w, axis=0)
        contrib = shares[star, rows]
        return Bounds(
            g_lo=g_lo,
            g_c=g_c,
            contrib=np.abs(contrib),
            direction=contrib,
            numeric=numeric[star, rows],
            valid=valid,
            mu_max=np.max(mu, axis=1),
            tube_lo=np.min(np.where(valid[:, None, None], lo, np.inf), axis=(0, 1)),
            tube_hi=np.max(np.where(valid[:, None, None], hi, -np.inf), axis=(0, 1)),
        )

    # ------------------------------------------------------------------ refinement

    def _split(self, cells: Cells, dim: np.ndarray) -> tuple[Cells, np.ndarray]:
        """Three children along ``dim``, each with the segment it must be re-simulated from."""
        n, m = self.n, self.m
        rows = np.arange(len(cells))
        is_x = dim < n
        xi = np.where(is_x, dim, 0)
        k = np.where(is_x, 0, (dim - n) // max(m, 1))
        ui = np.where(is_x, 0, (dim - n) % max(m, 1))
        step_x = np.where(is_x, 2.0 / 3.0 * cells.hx[rows, xi], 0.0)
        step_u = np.where(is_x, 0.0, 2.0 / 3.0 * cells.hu[rows, k, ui]) if m else np.zeros(len(cells))
        children = []
        for sign in (0.0, -1.0, 1.0):
            c = cells.take(rows)
            c.hx[rows[is_x], xi[is_x]] /= 3.0
            c.x0[rows[is_x], xi[is_x]] += sign * step_x[is_x]
            c.nodes[rows[is_x], 0] = c.x0[rows[is_x]]
            if m:
                c.hu[rows[~is_x], k[~is_x], ui[~is_x]] /= 3.0
                c.uc[rows[~is_x], k[~is_x], ui[~is_x]] += sign * step_u[~is_x]
            c.vol = cells.vol / 3.0
            c.depth = cells.depth + 1
            children.append(c)
        start = np.concatenate([np.where(is_x, 0, k)] * 3)
        return Cells.concat(children), start

    def run(self) -> VerificationResult:
        started = time.perf_counter()
        root = self._root_cells
        cov = Coverage(open=1.0)
        floor_cells: list[tuple[Cells, Bounds]] = []
        left_open: list[tuple[Cells, Bounds]] = []  # cells the budget left unsplit (classification goes on)
        falsifier: Witness | None = None
        lowest_relaxed: tuple[float, np.ndarray, np.ndarray] | None = None
        tube_lo = np.full(self.n, np.inf)
        tube_hi = np.full(self.n, -np.inf)
        mu_max = -math.inf
        numeric_max = 0.0
        stopped = ""
        budget_note = ""
        open_count = 1
        try:
            stack: list[tuple[Cells, Bounds]] = [(root, self._bounds(root))]
        except _TimeUp:
            stack, stopped = [], self._time_message()
            self.unbounded_root = True
        while stack:
            cells, bnd = stack.pop()
            open_count -= len(cells)
            self.rounds += 1
            tube_lo = np.minimum(tube_lo, bnd.tube_lo)
            tube_hi = np.maximum(tube_hi, bnd.tube_hi)
            if np.any(bnd.valid):
                mu_max = max(mu_max, float(np.max(bnd.mu_max[bnd.valid])))
            # classify
            cert = bnd.g_lo >= 0
            if np.any(cert):
                numeric_max = max(numeric_max, float(np.max(bnd.numeric[cert])))
                cov.certified += float(cells.vol[cert].sum())
                cov.cells_certified += int(cert.sum())
                cov.g_certified = min(cov.g_certified, float(np.min(bnd.g_lo[cert])))
                for dep in np.unique(cells.depth[cert]):
                    sel = cert & (cells.depth == dep)
                    cov.by_depth[int(dep)] = cov.by_depth.get(int(dep), 0.0) + float(cells.vol[sel].sum())
                    width = float(np.max(bnd.g_c[sel] - bnd.g_lo[sel]))
                    cov.width_by_depth[int(dep)] = max(cov.width_by_depth.get(int(dep), 0.0), width)
            rest = ~cert
            # what stays open if the time limit strikes below (nothing of it is lost: it is reported open)
            pending = (cells.take(np.flatnonzero(rest)), _take_bounds(bnd, rest))
            try:
                cand = np.flatnonzero(rest & (bnd.g_c < 0))
                if cand.size == 0 and np.any(rest):
                    falsifier = self._probe(cells, bnd, np.flatnonzero(rest))
                    if falsifier is not None and self.stop_at_first:
                        stopped = "falsified"
                        break
                if cand.size:
                    for i in cand[np.argsort(bnd.g_c[cand])][:8]:
                        self._tick()
                        w = self._witness(cells.x0[i], cells.uc[i])
                        self.checked += 1
                        if w.genuine:
                            falsifier = w
                            break
                    if falsifier is not None and self.stop_at_first:
                        stopped = "falsified"
                        break
                width = bnd.g_c - bnd.g_lo
                at_floor = rest & (width <= self.eps) & bnd.valid
                at_floor |= rest & bnd.valid & (np.max(bnd.contrib, axis=1) <= 0.01 * self.eps)
                if np.any(at_floor):
                    floor_cells.append((cells.take(np.flatnonzero(at_floor)), _take_bounds(bnd, at_floor)))
                    cov.floor += float(cells.vol[at_floor].sum())
                    cov.cells_floor += int(at_floor.sum())
                    j = np.flatnonzero(at_floor)[np.argmin(bnd.g_c[at_floor])]
                    if lowest_relaxed is None or bnd.g_c[j] < lowest_relaxed[0]:
                        lowest_relaxed = (float(bnd.g_c[j]), cells.x0[j].copy(), cells.uc[j].copy())
                across = rest & ~at_floor & ~bnd.valid & self._crossing(cells)
                if np.any(across):
                    left_open.append((cells.take(np.flatnonzero(across)), _take_bounds(bnd, across)))
                    self.cells_across += int(across.sum())
                todo = np.flatnonzero(rest & ~at_floor & ~across)
                pending = (cells.take(todo), _take_bounds(bnd, todo))
                if todo.size == 0:
                    continue
                if budget_note:  # the budget is spent: what is left is only classified, never split
                    left_open.append(pending)
                    continue
                stopped = self._stop_reason(None, open_count + 3 * todo.size)
                if stopped:  # keep what is left of this batch open, for the report
                    stack.append(pending)
                    open_count += todo.size
                    break
                dim = np.argmax(bnd.contrib[todo], axis=1)
                # a budget is a budget: split only the parents whose children's segments still fit
                cost = 3 * (self.K - np.where(dim < self.n, 0, (dim - self.n) // max(self.m, 1)))
                fits = int(np.searchsorted(np.cumsum(cost), self.budget - self.segments, side="right"))
                if fits < todo.size:
                    budget_note = f"budget of {self.budget:.3g} segments reached"
                    left_open.append((cells.take(todo[fits:]), _take_bounds(bnd, todo[fits:])))
                    pending = (cells.take(todo[:fits]), _take_bounds(bnd, todo[:fits]))
                    todo, dim = todo[:fits], dim[:fits]
                    if todo.size == 0:
                        continue
                parents = cells.take(todo)
                children, start = self._split(parents, dim)
                self._simulate(children, start)
                # most promising falsifiers last (popped first): a dive towards the lowest g
                cb = self._bounds(children)
            except _TimeUp:
                if len(pending[0]):
                    stack.append(pending)
                    open_count += len(pending[0])
                stopped = self._time_message()
                break
            order = np.argsort(-cb.g_c, kind="stable")
            # the few lowest on top (a quick dive towards a falsifier), the rest below in full batches
            cut = max(0, order.size - DIVE)
            parts = [order[s : min(s + BATCH, cut)] for s in range(0, cut, BATCH)] + [order[cut:]]
            for part in parts:
                if part.size:
                    stack.append((children.take(part), _take_bounds(cb, part)))
            open_count += len(children)
            if self.progress is not None:
                self.progress(cov.certified, self.segments)
        if not stopped and budget_note:
            stopped = budget_note
        if not stopped and self.cells_across:
            stopped = (
                f"{self.cells_across} cell(s) hold trajectories that cross a discontinuity of f "
                f"({', '.join(sympy.sstr(_jump(e)) for _, e in self.jac.discontinuous)}): no sensitivity bound certifies them"
            )
        stack.extend(left_open)
        wall = time.perf_counter() - started
        return self._result(cov, stack, floor_cells, falsifier, lowest_relaxed, stopped, tube_lo, tube_hi, mu_max, numeric_max, wall)

    def _remainder_check(self) -> str:
        """Which bound of the nonlinear remainder the proofs used (result.checks)."""
        jac = self.jac
        if not jac.second_order:
            return f"remainder: first-order (mean value, (J(tube) − J(x̂))·ℓ) on every cell: {jac.note}"
        if not self.boxes_bounded:
            return "remainder: none bounded (no tube was proven)"
        if not jac.kinks:
            return "remainder: second-order (interval second derivatives of f over each tube) on every cell"
        return (
            "remainder: second-order (interval second derivatives of f over each tube) where the tube has no kink of "
            "abs/min/max; first-order (mean value: (J(tube) − J(x̂))·ℓ, J's enclosure holding sign ∈ [−1, 1] and Heaviside "
            f"∈ [0, 1], an interval slope of the Lipschitz f) where it has one: {self.boxes_first_order} of {self.boxes_bounded} bounded "
            "(cell, segment) boxes"
        )

    def _discontinuity_check(self) -> str:
        names = ", ".join(f"{name}: {sympy.sstr(_jump(expr))}" for name, expr in self.jac.discontinuous)
        return (
            f"discontinuous right-hand side ({names}): no sensitivity argument across the jump; only cells whose tube "
            "stays off the discontinuity can be certified (their ∂f/∂x is unbounded there)"
        )

    def _time_message(self) -> str:
        return f"time limit of {self.limit_label:g} s reached"

    def _stop_reason(self, deadline: float | None, open_after: int) -> str:
        """Why the run must stop before the next split ('' if it need not): budget, time limit, memory."""
        if self.segments >= self.budget:
            return f"budget of {self.budget:.3g} segments reached"
        if (deadline is not None and time.perf_counter() > deadline) or (self.deadline is not None and time.perf_counter() > self.deadline):
            return self._time_message()
        if open_after > MAX_OPEN:
            return f"more than {MAX_OPEN} open cells (memory bound)"
        return ""

    def _probe(self, cells: Cells, bnd: Bounds, rest: np.ndarray) -> Witness | None:
        """Simulate the corners that the linear part points to, for the lowest few cells: a falsifier if g < 0 there.

        For linear dynamics this is the exact worst case of the cell at its binding instant.
        """
        pick = rest[np.argsort(bnd.g_c[rest])[:DIVE]]
        n, m, K = self.n, self.m, self.K
        pick = pick[: max(0, int((self.budget - self.segments) // (2 * K)))]  # the corners' K segments each fit the budget
        if pick.size == 0:
            return None
        x0s, ucs = [], []
        for sign in (1.0, -1.0):
            d = -sign * np.sign(bnd.direction[pick])
            x0s.append(cells.x0[pick] + d[:, :n] * cells.hx[pick])
            ucs.append(cells.uc[pick] + d[:, n:].reshape(len(pick), K, m) * cells.hu[pick] if m else cells.uc[pick])
        x0 = np.concatenate(x0s)
        uc = np.concatenate(ucs)
        g = self._centre_g(x0, uc)
        for i in np.argsort(g):
            if g[i] >= 0:
                break
            self._tick()
            w = self._witness(x0[i], uc[i])
            self.checked += 1
            if w.genuine:
                return w
        return None

    def _centre_g(self, x0: np.ndarray, uc: np.ndarray) -> np.ndarray:
        """g of plain trajectories (no sensitivities), sampled at every step."""
        count = x0.shape[0]
        x = np.ascontiguousarray(x0.T)
        run = self.p.spec.initial_running(count)
        for a, (kind, pred) in enumerate(zip(self.kinds, self.predicates)):
            if kind != "final":
                run[a] = pred(x, 0.0)
        for k in range(self.K):
            t0 = self.t_grid[k]

            def hook(xs: np.ndarray, tau: float, t0=t0) -> None:
                self._tick()
                for a, (kind, pred) in enumerate(zip(self.kinds, self.predicates)):
                    if kind == "always":
                        np.minimum(run[a], pred(xs, t0 + tau), out=run[a])
                    elif kind == "eventually":
                        np.maximum(run[a], pred(xs, t0 + tau), out=run[a])

            u = np.ascontiguousarray(uc[:, k].T) if self.m else np.zeros((0, count))
            x = integrate_segments(self.f, x, u, self.dt, self.steps, 0.0, np.ones(self.n), hook).x_end
            self.segments += count
        for a, (kind, pred) in enumerate(zip(self.kinds, self.predicates)):
            if kind == "final":
                run[a] = pred(x, self.t_grid[-1])
        return self.p.spec.combine(run)

    def _witness(self, x0: np.ndarray, uc: np.ndarray) -> Witness:
        p = self.p
        inputs = [uc[k] for k in range(self.K)] if self.m else [np.zeros(0) for _ in range(self.K)]
        return reference.witness(p.spec, self.predicates, self.f, p.state_names, p.input_names, x0, inputs, self.dt, self.atom_rates)

    # ------------------------------------------------------------------ the result

    def _result(self, cov, stack, floor_cells, falsifier, lowest_relaxed, stopped, tube_lo, tube_hi, mu_max, numeric_max, wall):
        p = self.p
        open_parts = [(c, b) for c, b in stack if len(c)]
        cov.open = max(0.0, 1.0 - cov.certified - cov.floor)  # includes a batch left unprocessed at a stop
        cov.cells_open = int(sum(len(c) for c, _ in open_parts)) + int(self.unbounded_root)
        lows = [b.g_lo for _, b in open_parts] + [b.g_lo for _, b in floor_cells]
        g_lower = min((float(np.min(x)) for x in lows if x.size), default=math.inf)
        # g ≥ g_lower for every trajectory: the smallest proven lower bound over all cells, certified ones
        # included (a verified run reports its margin, never 0 in its place); −inf where a cell has none
        cov.g_lower = -math.inf if self.unbounded_root else min(g_lower, cov.g_certified)
        worst = []
        for c, b in open_parts + floor_cells:
            for i in np.argsort(b.g_lo)[:3]:
                worst.append((float(b.g_lo[i]), c, b, int(i)))
        worst.sort(key=lambda w: w[0])
        for g, c, b, i in worst[:5]:
            cov.worst_open.append(
                {
                    "g_lower": g if math.isfinite(g) else str(g),
                    "g_centre": float(b.g_c[i]),
                    "initial_centre": c.x0[i].tolist(),
                    "initial_half_width": c.hx[i].tolist(),
                    "input_centres": c.uc[i].tolist(),
                    "input_half_widths": c.hu[i].tolist(),
                }
            )
        result = VerificationResult(
            verdict=Verdict.INCONCLUSIVE,
            message="",
            problem=p.name,
            mode="adaptive",
            eps=self.eps,
            l_x=mu_max if math.isfinite(mu_max) else math.nan,
            l_u=math.nan,
            l_b=float(np.max(self.l_atom)),
            lipschitz_source=(
                "sound, local: per cell and segment, μ₂(R ∂f/∂x R⁻¹) and the second derivatives of f by interval arithmetic over "
                "the cell's proven tube bound the nonlinear remainder; the linear part is |S| h with S the centre's sensitivity"
            ),
            lipschitz_sound=True,
            bound="local-lognorm2",
            params=dict(p.params),
            input_box=p.input_box.to_list(),
            problem_summary=p.summary(),
            budget=self.budget,
            wall_time=wall,
        )
        result.margin = Margin(
            integration=numeric_max,
            time_sampling=0.0,
            err_end=0.0,
            err_max=0.0,
            substeps=self.steps,
            method=(
                "Dormand–Prince 5(4), fixed steps; local errors estimated by the embedded 4th-order solution, propagated with "
                "e^{L h} (L = sup‖∂f/∂x‖∞ over X widened by its widths) and added to every cell's deviation bound (an a-posteriori "
                "estimate, not interval-validated); spec checked at every step with rate·h/2 between samples. "
                "'integration' holds the largest numerical share (integration + time sampling) of a certified cell's bound"
            ),
        )
        result.transform = {"metric_R": self.metric.r.tolist()}
        result.transform_source = self.metric.label
        result.counts = {
            "segments": self.segments,
            "rk_steps": self.segments * self.steps,
            "rounds": self.rounds,
            "reference_checks": self.checked,
            "cells_certified": cov.cells_certified,
            "cells_at_floor": cov.cells_floor,
            "cells_open": cov.cells_open,
            "max_depth": max(cov.by_depth, default=0),
        }
        result.coverage = cov.to_dict()
        result.checks = [*list(self.notes), f"{self.steps} RK steps per segment", self._remainder_check()]
        if self.jac.discontinuous:
            result.checks.append(self._discontinuity_check())
        if np.all(np.isfinite(tube_lo)) and not Box(self.outer.lower, self.outer.upper).contains(Box(tube_lo, tube_hi)):
            result.checks.append("a proven tube left the outer box (cells with such tubes were not certified)")
        if falsifier is not None:
            result.coverage["g_lower_bound"] = None  # a violation is known: nothing more to prove
            result.verdict = Verdict.FALSIFIED
            result.witness = falsifier
            result.robustness = falsifier.g
            result.message = f"falsified: a disturbance sequence drives g to {falsifier.g:.6g} < 0 (confirmed by reference re-simulation)."
            return result
        if not open_parts and not floor_cells and not stopped and not self.unbounded_root:
            result.verdict = Verdict.VERIFIED
            result.robustness = cov.g_lower  # the proven lower bound of g (≥ 0), as in coverage.g_lower_bound
            result.rc_holds = True
            result.message = (
                f"verified: X_init × U split into {cov.cells_certified} cells (deepest {result.counts['max_depth']} splits); on every "
                "cell its bound (sensitivities for the linear part, local constants for the remainder) proves g ≥ 0 "
                f"(every trajectory has g ≥ {_floor_sig(cov.g_lower):.4g}), so no trajectory violates the spec (docs/adaptive.md)."
            )
            return result
        if lowest_relaxed is not None:
            g, x0, uc = lowest_relaxed
            w = self._witness(x0, uc)
            result.witness = w
            if w.genuine:
                result.coverage["g_lower_bound"] = None
                result.verdict = Verdict.FALSIFIED
                result.robustness = w.g
                result.message = f"falsified: a disturbance sequence drives g to {w.g:.6g} < 0 (confirmed by reference re-simulation)."
                return result
        result.robustness = cov.g_lower  # the best proven lower bound of g (−inf: none proven)
        delta = -cov.g_lower
        if math.isfinite(cov.g_lower):
            bound = f"every trajectory has g ≥ {_floor_sig(cov.g_lower):.4g} (the spec holds relaxed by δ = {_ceil_sig(delta):.4g})"
        else:
            bound = "no lower bound of g is proven for the open cells"
        certified = f"{100 * cov.certified:.4g} % of X_init × U certified safe; {bound}"
        if stopped:
            result.message = f"inconclusive: {stopped}. {certified}; {cov.cells_open} cell(s) still open."
        else:
            result.message = (
                f"inconclusive: {cov.cells_floor} cell(s) cannot be refined further (their bound width is ≤ ε = {self.eps:g}, "
                f"or only its numerical share is left) and no genuine falsifier was found. {certified}; a smaller ε refines further."
            )
            if lowest_relaxed is not None and lowest_relaxed[0] > 0:
                result.suggested_eps = round_down(0.5 * lowest_relaxed[0])
        return result


class OuterDomainError(InputError):
    """f leaves its domain over the outer box (X widened) though not over X: a smaller widening may do."""


class OuterBoxLeft(Exception):
    """A tube that would be proven leaves the box of the global constants: restart over a larger one."""

    def __init__(self, box: Box, segments: int = 0) -> None:
        super().__init__("tube left the outer box")
        self.box = box
        self.segments = segments  # spent before the restart: they count against the budget


def _ceil_sig(value: float, digits: int = 4) -> float:
    """``value`` rounded up to ``digits`` significant digits (any sign): a shown bound never claims more than proven."""
    if value == 0 or not math.isfinite(value):
        return value
    scale = 10.0 ** (math.floor(math.log10(abs(value))) - digits + 1)
    rounded = math.ceil(value / scale) * scale
    return rounded if rounded >= value else rounded + scale


def _floor_sig(value: float, digits: int = 4) -> float:
    """``value`` rounded down to ``digits`` significant digits (any sign)."""
    return -_ceil_sig(-value, digits)


def _jump(expr: sympy.Expr) -> sympy.Expr:
    """The first discontinuous function (sign, Heaviside, floor, ceiling) in ``expr``, else ``expr``."""
    for node in sympy.preorder_traversal(expr):
        if isinstance(node, (sympy.sign, sympy.Heaviside, sympy.floor, sympy.ceiling)):
            return node
    return expr


def widen(box: Box) -> Box:
    """The box widened by its own widths on each side (a small pad for degenerate dimensions)."""
    return pad_box(box, 1.0)


def pad_box(box: Box, fraction: float) -> Box:
    """The box widened by ``fraction`` of its widths on each side (the small pad for degenerate dimensions only if > 0)."""
    if fraction <= 0:
        return Box(box.lower.copy(), box.upper.copy())
    pad = np.maximum(fraction * box.widths, 1e-3 * (1.0 + np.abs(box.lower) + np.abs(box.upper)))
    return Box(box.lower - pad, box.upper + pad)


def _expand(mask: np.ndarray, like: np.ndarray) -> np.ndarray:
    return mask.reshape(mask.shape + (1,) * (like.ndim - 1))


def _take_bounds(b: Bounds, which: np.ndarray) -> Bounds:
    """The rows ``which`` (indices or a boolean mask) of a batch's bounds."""
    idx = np.flatnonzero(which) if which.dtype == bool else which
    return Bounds(
        g_lo=b.g_lo[idx], g_c=b.g_c[idx], contrib=b.contrib[idx], direction=b.direction[idx], numeric=b.numeric[idx], valid=b.valid[idx],
        mu_max=b.mu_max[idx], tube_lo=b.tube_lo, tube_hi=b.tube_hi,
    )


def verify_adaptive(problem: Problem, eps: float, **kwargs) -> VerificationResult:
    """Run the adaptive search; NumericalError/InputError propagate with the problem named.

    The time limit and the budget hold for the whole call: restarts over a larger outer box get what
    is left of both, and the segments of every attempt are counted.
    """
    outer = None
    started = time.perf_counter()
    limit = kwargs.pop("time_limit", None)
    budget = float(kwargs.pop("budget", 2.0e7))
    spent = 0
    # where f's domain ends just outside X (sqrt, log): X widened less, then X itself (tubes must stay inside either way)
    narrower = [pad_box(problem.state_box, 0.25), pad_box(problem.state_box, 0.0)]
    tried: list[Box] = []
    with np.errstate(all="ignore"):
        for attempt in range(6 + len(narrower)):
            left = None if limit is None else max(0.0, limit - (time.perf_counter() - started))
            try:
                search = AdaptiveSearch(problem, eps, outer=outer, time_limit=left, budget=budget - spent, **kwargs)
                search.limit_label = limit
                result = search.run()
            except NumericalError as exc:
                raise NumericalError(f"problem {problem.name!r}: {exc}") from None
            except OuterDomainError:
                if narrower and (outer is None or any(outer is b for b in tried)):
                    outer = narrower.pop(0)
                    tried.append(outer)
                    continue
                raise
            except OuterBoxLeft as exc:
                base = problem.state_box if outer is None else outer
                outer = widen(base.union(exc.box))
                spent += exc.segments
                continue
            except _TimeUp:
                return _stopped_result(problem, eps, Verdict.INCONCLUSIVE, (
                    f"inconclusive: time limit of {limit:g} s reached during the set-up (simulating and bounding the first "
                    "cell); nothing is certified."
                ), budget, spent, started)
            except _OverBudget as exc:
                return _stopped_result(problem, eps, Verdict.OVER_BUDGET, f"over_budget: {exc}; nothing is certified.", budget,
                                       spent + exc.segments, started)
            result.budget = budget
            if spent:
                result.counts["segments"] = int(result.counts["segments"]) + spent
                result.checks.append(f"{spent} segment(s) spent by earlier attempts over smaller outer boxes are counted")
            if any(outer is b for b in tried):
                result.checks.append(
                    f"f leaves its domain over X widened by its widths: global constants (error growth, spec) taken over the "
                    f"narrower outer box {outer.to_list()}; every proven tube stays inside it"
                )
            elif outer is not None:
                result.checks.append(
                    f"trajectories leave X: global constants (error growth, spec) taken over {outer.to_list()} "
                    f"after {attempt} restart(s)"
                )
            result.wall_time = time.perf_counter() - started
            return result
    raise InputError(f"problem {problem.name!r}: the trajectories keep leaving every box tried (last {outer.to_list()})")


def _stopped_result(problem: Problem, eps: float, verdict: Verdict, message: str, budget: float, segments: int, started: float):
    """A run stopped before its first cell was bounded: nothing proven (robustness and g_lower_bound −inf)."""
    cov = Coverage()
    return VerificationResult(
        verdict=verdict,
        message=message,
        problem=problem.name,
        mode="adaptive",
        eps=eps,
        bound="local-lognorm2",
        transform_source="none (stopped before the set-up chose a metric)",
        robustness=-math.inf,
        params=dict(problem.params),
        input_box=problem.input_box.to_list(),
        problem_summary=problem.summary(),
        budget=budget,
        counts={"segments": segments, "cells_certified": 0, "cells_open": 1},
        coverage=cov.to_dict(),
        wall_time=time.perf_counter() - started,
    )
