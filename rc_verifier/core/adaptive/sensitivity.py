"""Centre trajectories with their sensitivities S(t) = ∂x(t)/∂(x₀, u), in batches of cells, segment by segment.

Each cell's centre x̂ is integrated together with Ṡ = J_x(x̂) S + J_u(x̂) (J_u on the columns of the
active segment's inputs); linear dynamics share one S(t), integrated once. Along the way every
sample updates the summaries the local bound needs (the atoms at the centre and with the linear
part |S| h, the linear hull, the error estimates): see :class:`SegmentAccumulator`.

The (x, S) integration with its sampling runs in a generated numba kernel where one pays
(core/compiled.py, "the augmented (x, S) kernel"): the same scheme and the same samples, so the
same numbers to rounding. numpy stays the reference and the fallback (``RC_VERIFIER_KERNEL=numpy``,
numba missing, an expression numba cannot print); ``auto`` loads a kernel from the disk cache only
once the run has spent ``AUTO_WARM_AFTER_S`` on the numpy path (or the process has, and numba is
imported: loading is then 10–30 ms), and compiles a cold one (3–8 s) only once the run itself has
spent ``AUTO_COLD_AFTER_S`` there and has time left before its deadline, so a short run never waits
for it; a long-lived process readies it ahead with :func:`preload`.
"""

from __future__ import annotations

import math
import sys
import time
from collections.abc import Callable
from typing import Any

import numpy as np

from .. import compiled, reference
from ..dynamics import SymbolicDynamics
from ..errors import NumericalError
from ..integrate import COLD_COMPILE_S, LOAD_S, SegmentResult, integrate_segments
from ..methods import MAX_STEPS
from ..problem import Problem
from ..result import Witness
from .atoms import Atoms
from .cells import Cells
from .enclosure import point_jacobians, without_dirac
from .limits import Allowance, OverBudget

#: auto: seconds a run has spent integrating (x, S) on numpy before a cached kernel is loaded (≈0.3–1 s)
AUTO_WARM_AFTER_S = 0.5
#: ... and before a kernel that is not cached yet is compiled (3–8 s measured here)
AUTO_COLD_AFTER_S = 5.0
#: seconds of one kernel call between two checks of the time limit
CALL_S = 0.02
#: numpy seconds spent on (x, S) integration in this process (auto's evidence that a kernel pays)
_NUMPY_SECONDS = [0.0]
#: the (x, S) integrator of every simulator that was not told one (bench/adaptive_kernel.py times each on its own)
FORCE: list[str | None] = [None]


class Simulator:
    """Integrates cells' centres and sensitivities, and plain trajectories (probes, reference witnesses)."""

    def __init__(self, problem: Problem, atoms: Atoms, allowance: Allowance) -> None:
        self.p = problem
        self.atoms = atoms
        self.allowance = allowance
        self.n, self.m, self.K = problem.n, problem.m, problem.horizon
        self.dt = problem.dt
        self.P = self.n + self.K * self.m  # splittable dimensions: initial states, then inputs per segment
        self.f = problem.dynamics.batch(problem.params)
        self.jac_point = point_jacobians(problem)
        dyn = problem.dynamics
        assert isinstance(dyn, SymbolicDynamics)  # the search refuses black-box dynamics before it simulates
        moving = set(dyn.states) | set(dyn.inputs)
        #: constant Jacobians: every cell shares one sensitivity S(t), integrated once
        self.linear = all(not (e.free_symbols & moving) for e in list(dyn.jacobian_x) + list(dyn.jacobian_u))
        self.shared: list[np.ndarray] | None = None  # linear: S at every step of every segment
        self._err_scale = np.concatenate([np.ones(self.n), np.zeros(self.n * self.P)])  # errors of x only
        self.t_grid = np.arange(self.K + 1) * self.dt
        self.steps = 0
        self.h = 0.0
        self.pvals = np.array([float(problem.params[str(q)]) for q in dyn.params] or [0.0], dtype=np.float64)
        self._kernel: Any | None = None  # the augmented kernel's advance, once chosen
        self._kernel_off = False  # generating or compiling it failed: numpy for this run
        self._source: str | None = None
        self._numpy_seconds = 0.0  # this run's numpy (x, S) time
        self._per_column_step = 1e-6  # seconds per column-step of the kernel, measured (sets the call size)
        #: which path integrated (x, S) in this run, per batch: "numpy" / "numba" (tests, the benchmark)
        self.paths: list[str] = []
        self.kernel_choice: str | None = None  # numpy | numba | auto; None: $RC_VERIFIER_KERNEL, else auto

    def use_kernel(self, choice: str | None) -> None:
        """Choose the (x, S) integrator afresh (tests and the benchmark compare both on one simulator)."""
        self.kernel_choice = choice
        self._kernel = None
        self._kernel_off = False

    def set_steps(self, steps: int) -> None:
        """RK steps per segment (at most MAX_STEPS); linear dynamics integrate their shared S(t) again."""
        self.steps = int(min(MAX_STEPS, steps))
        self.h = self.dt / self.steps
        self.shared = self._shared_sensitivities() if self.linear else None

    def _shared_sensitivities(self) -> list[np.ndarray]:
        """Linear dynamics: S(t) is the same for every cell; integrate it once, at every step of every segment."""
        n, P = self.n, self.P
        x = np.zeros(n)
        sens = np.zeros((n, P))
        sens[:, :n] = np.eye(n)
        u0 = 0.5 * (self.p.input_box.lower + self.p.input_box.upper)
        grid: list[np.ndarray] = []
        spend = self.allowance
        if spend.segments + self.K > spend.budget:
            raise OverBudget(f"budget of {spend.budget:.3g} segments is below the {self.K} segments of the shared sensitivities", spend.segments)
        for k in range(self.K):
            state = np.concatenate([x, sens.reshape(-1)])[:, None]
            samples = [sens.copy()]

            def keep(st: np.ndarray, _tau: float, samples: list[np.ndarray] = samples) -> None:
                spend.tick()
                samples.append(st[n:, 0].reshape(n, P).copy())

            res = integrate_segments(self.augmented(k), state, u0[:, None], self.dt, self.steps, 0.0, self._err_scale, keep)
            spend.segments += 1
            x, sens = res.x_end[:n, 0], res.x_end[n:, 0].reshape(n, P)
            grid.append(np.array(samples))
        return grid

    def root(self) -> Cells:
        """The whole X_init × U^K as one cell, simulated."""
        p, n, m, K = self.p, self.n, self.m, self.K
        cells = Cells.empty(1, n, m, K, len(self.atoms), self.P, shared_sensitivities=self.shared is not None)
        cells.x0_centre[:] = 0.5 * (p.initial_box.lower + p.initial_box.upper)
        cells.x0_half[:] = 0.5 * p.initial_box.widths
        cells.u_centre[:] = 0.5 * (p.input_box.lower + p.input_box.upper)
        cells.u_half[:] = 0.5 * p.input_box.widths
        cells.volume[:] = 1.0
        cells.node_states[:, 0] = cells.x0_centre
        if self.shared is None:
            cells.node_sensitivities[:, 0, :, :n] = np.eye(n)
        spend = self.allowance
        if spend.segments + K > spend.budget:
            raise OverBudget(
                f"budget of {spend.budget:.3g} segments is below what the first cell needs ({spend.segments} spent on the set-up, "
                f"{K} more for its trajectory)",
                spend.segments,
            )
        self.simulate(cells, np.zeros(1, dtype=np.int64))
        return cells

    def augmented(self, k: int) -> Callable[[np.ndarray, np.ndarray], np.ndarray]:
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

    def simulate(self, cells: Cells, start: np.ndarray) -> None:
        """(Re-)simulate each cell's centre and sensitivities from segment ``start`` on, in place."""
        n, P, K = self.n, self.P, self.K
        for k in range(K):
            act = np.flatnonzero(start <= k)
            if act.size == 0:
                continue
            self.allowance.check_cancel()
            count = act.size
            linear = self.shared is not None
            state = np.empty((n if linear else n + n * P, count))
            state[:n] = cells.node_states[act, k].T
            if not linear:
                state[n:] = np.moveaxis(cells.node_sensitivities[act, k], 0, -1).reshape(n * P, count)
            u = np.ascontiguousarray(cells.u_centre[act, k].T) if self.m else np.zeros((0, count))
            half = np.concatenate([cells.x0_half[act], cells.u_half[act].reshape(count, -1)], axis=1).T  # (P, count)
            acc = SegmentAccumulator(self, state, half, self.t_grid[k], k)
            if linear:
                res = integrate_segments(self.f, state, u, self.dt, self.steps, 0.0, np.ones(n), acc)
            else:
                res = self.integrate_augmented(state, u, half, acc, k)
            self.allowance.segments += count
            cells.node_states[act, k + 1] = res.x_end[:n].T
            if not linear:
                cells.node_sensitivities[act, k + 1] = np.moveaxis(res.x_end[n:].reshape(n, P, count), -1, 0)
            cells.atom_centre[act, k] = acc.atom_centre.T
            cells.atom_linear_lower[act, k] = acc.linear_lower.T
            cells.atom_linear_share[act, k] = np.moveaxis(acc.linear_share, -1, 0)
            cells.linear_hull_lo[act, k] = acc.hull_lo.T
            cells.linear_hull_hi[act, k] = acc.hull_hi.T
            cells.linear_deviation_max[act, k] = acc.deviation_max.T
            cells.err_end[act, k] = res.err_end
            cells.err_max[act, k] = res.err_max
            if k == K - 1:
                vals, lins, shares = acc.evaluate(res.x_end, self.t_grid[-1], self.dt)
                cells.final_atom_centre[act] = vals.T
                cells.final_atom_linear_lower[act] = lins.T
                cells.final_atom_linear_share[act] = np.moveaxis(shares, -1, 0)

    def integrate_augmented(self, state: np.ndarray, u: np.ndarray, half: np.ndarray, acc: SegmentAccumulator, k: int) -> SegmentResult:
        """Segment k of (x, S) for a batch of cells, ``acc`` updated at every step: the kernel where it pays, else numpy."""
        kernel = self._choose_kernel()
        if kernel is None:
            started = time.perf_counter()
            try:
                return integrate_segments(self.augmented(k), state, u, self.dt, self.steps, 0.0, self._err_scale, acc)
            finally:
                took = time.perf_counter() - started
                _NUMPY_SECONDS[0] += took
                self._numpy_seconds += took
                self.paths.append("numpy")
        self.paths.append("numba")
        return self._integrate_compiled(kernel, state, u, half, acc, k)

    def augmented_source(self) -> str:
        """The generated source of this problem's augmented kernel (memoised per process)."""
        if self._source is None:
            dyn = self.p.dynamics
            assert isinstance(dyn, SymbolicDynamics)
            entries, _, _ = without_dirac(list(dyn.jacobian_x) + list(dyn.jacobian_u))
            self._source = compiled.augmented_kernel_source(dyn, entries, compiled.spec_code(self.p.spec), self.atoms.coords)
        return self._source

    def _choose_kernel(self) -> Any | None:
        """The augmented kernel if it is asked for (numba) or pays (auto, see the module docstring), else None."""
        if self._kernel is not None or self._kernel_off:
            return self._kernel
        mode = compiled.kernel_choice(self.kernel_choice or FORCE[0])
        if mode == "numpy":
            return None
        spent = self._numpy_seconds
        # a process that has run long searches and imported numba loads a cached kernel in 10–30 ms
        warm = spent >= AUTO_WARM_AFTER_S or (_NUMPY_SECONDS[0] >= AUTO_WARM_AFTER_S and "numba" in sys.modules)
        if mode == "auto" and not warm and not _PRELOADED:
            return None
        try:
            source = self.augmented_source()
        except Exception as exc:  # an expression the generator cannot print: numpy, said once
            compiled.ERRORS.append(f"augmented kernel of {self.p.name!r}: {type(exc).__name__}: {exc}")
            self._kernel_off = True
            return None
        if mode == "auto" and compiled.source_key(source) not in _PRELOADED and not warm:
            return None
        if mode == "auto" and not compiled.augmented_loaded(source):
            cached = compiled.augmented_cached(source)
            if not cached and spent < AUTO_COLD_AFTER_S:
                return None
            deadline = self.allowance.deadline
            if deadline is not None and deadline - time.perf_counter() < (LOAD_S if cached else COLD_COMPILE_S):
                return None  # loading (≈1 s) or compiling cannot be interrupted
        if not compiled.available():
            self._kernel_off = True
            return None
        self._kernel = compiled.load_augmented(source)
        self._kernel_off = self._kernel is None
        return self._kernel

    def _integrate_compiled(self, kernel: Any, state: np.ndarray, u: np.ndarray, half: np.ndarray, acc: SegmentAccumulator, k: int) -> SegmentResult:
        """The kernel over the batch in calls of ≈CALL_S (the time limit is checked between them); acc's arrays updated in place."""
        n, m, P = self.n, self.m, self.P
        count = state.shape[1]
        x = np.array(state[:n], dtype=np.float64, order="C")
        sens = np.array(state[n:].reshape(n, P, count), dtype=np.float64, order="C")
        uu = np.require(u if m else np.zeros((0, count)), dtype=np.float64, requirements=["C", "W"])
        hv = np.require(half, dtype=np.float64, requirements=["C", "W"])
        ha, hb, he = compiled.coefficients(self.h)
        lip = np.require(self.atoms.lipschitz, dtype=np.float64, requirements=["C", "W"]).reshape(-1)
        err, worst = np.zeros(count), np.zeros(count)
        outs = [np.require(a, dtype=np.float64, requirements=["C", "W"]) for a in
                (acc.atom_centre, acc.linear_lower, acc.linear_share, acc.hull_lo, acc.hull_hi, acc.deviation_max)]
        scale = np.ones(n)
        col0 = n + k * m
        t0 = float(self.t_grid[k])
        start = 0
        while start < count:
            cols = max(1, min(count - start, int(CALL_S / max(self._per_column_step * self.steps, 1e-12))))
            began = time.perf_counter()
            kernel(x, sens, uu, hv, self.pvals, ha, hb, he, self.steps, 1.0, scale, col0, t0, self.h, lip, err, worst, *outs,
                   start, start + cols)
            took = time.perf_counter() - began
            self._per_column_step = max(took / (cols * self.steps), 1e-9)
            start += cols
            self.allowance.tick()
        acc.atom_centre, acc.linear_lower, acc.linear_share, acc.hull_lo, acc.hull_hi, acc.deviation_max = outs
        if not (math.isfinite(float(x.sum())) and math.isfinite(float(sens.sum()))):
            bad = int(np.count_nonzero(~(np.all(np.isfinite(x), axis=0) & np.all(np.isfinite(sens), axis=(0, 1)))))
            if bad:
                raise NumericalError(f"{bad} trajectories became non-finite (the dynamics blow up within a segment)")
        x_end = np.concatenate([x, sens.reshape(n * P, count)])
        # lo/hi: the range of the start and end states only (simulate reads neither; the hull of every sample is acc's)
        return SegmentResult(x_end, err, worst, np.minimum(state.min(axis=1), x_end.min(axis=1)), np.maximum(state.max(axis=1), x_end.max(axis=1)))

    def centre_g(self, x0: np.ndarray, u_centre: np.ndarray) -> np.ndarray:
        """g of plain trajectories (no sensitivities), sampled at every step."""
        atoms, tick = self.atoms, self.allowance.tick
        count = x0.shape[0]
        x = np.ascontiguousarray(x0.T)
        run = self.p.spec.initial_running(count)
        for a, (kind, pred) in enumerate(zip(atoms.kinds, atoms.predicates)):
            if kind != "final":
                run[a] = pred(x, 0.0)
        for k in range(self.K):
            t0 = self.t_grid[k]

            def hook(xs: np.ndarray, tau: float, t0: float = t0) -> None:
                tick()
                for a, (kind, pred) in enumerate(zip(atoms.kinds, atoms.predicates)):
                    if kind == "always":
                        np.minimum(run[a], pred(xs, t0 + tau), out=run[a])
                    elif kind == "eventually":
                        np.maximum(run[a], pred(xs, t0 + tau), out=run[a])

            u = np.ascontiguousarray(u_centre[:, k].T) if self.m else np.zeros((0, count))
            x = integrate_segments(self.f, x, u, self.dt, self.steps, 0.0, np.ones(self.n), hook).x_end
            self.allowance.segments += count
        for a, (kind, pred) in enumerate(zip(atoms.kinds, atoms.predicates)):
            if kind == "final":
                run[a] = pred(x, self.t_grid[-1])
        return self.p.spec.combine(run)

    def witness(self, x0: np.ndarray, u_centre: np.ndarray) -> Witness:
        """The reference re-simulation of one trajectory, judged: genuine iff g's upper bound is below −tolerance."""
        p = self.p
        inputs = [u_centre[k] for k in range(self.K)] if self.m else [np.zeros(0) for _ in range(self.K)]
        return reference.witness(p.spec, self.atoms.predicates, self.f, p.state_names, p.input_names, x0, inputs, self.dt, self.atoms.rates)


class SegmentAccumulator:
    """The sample hook of one segment: centre values, centre minus linear part, hulls, and shares per dimension."""

    def __init__(self, sim: Simulator, state: np.ndarray, half: np.ndarray, t0: float, k: int) -> None:
        self.sim = sim
        self.half = half
        self.t0 = t0
        self.k = k
        n, count = sim.n, state.shape[1]
        q = len(sim.atoms)
        self.atom_centre = np.empty((q, count))
        self.linear_lower = np.empty((q, count))
        self.linear_share = np.zeros((q, sim.P, count))
        vals, lins, shares = self.evaluate(state, t0, 0.0)
        self.atom_centre[:] = vals
        self.linear_lower[:] = lins
        self.linear_share[:] = shares
        x, mag = state[:n], self.deviation(self._sens(state, 0.0))
        self.hull_lo = x - mag
        self.hull_hi = x + mag
        self.deviation_max = mag.copy()

    def _sens(self, state: np.ndarray, tau: float) -> np.ndarray:
        """S at this sample: (n, P) shared by every cell (linear dynamics) or (n, P, count) carried in the state."""
        s = self.sim
        if s.shared is not None:
            return s.shared[self.k][round(tau / s.h)]
        return state[s.n :].reshape(s.n, s.P, state.shape[1])

    def deviation(self, sens: np.ndarray) -> np.ndarray:
        """|S| h: the largest linear deviation of each state (n, count)."""
        if sens.ndim == 2:
            return np.abs(sens) @ self.half
        return np.einsum("ipc,pc->ic", np.abs(sens), self.half)

    def evaluate(self, state: np.ndarray, t: float, tau: float) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """Per atom: h(x̂), h(x̂) − L max_i (|S| h)_i over its coordinates, and the signed shares L S_i*j h_j."""
        s = self.sim
        atoms = s.atoms
        n, count = s.n, state.shape[1]
        x = state[:n]
        sens = self._sens(state, tau)
        mag = self.deviation(sens)
        q = len(atoms)
        vals = np.empty((q, count))
        lins = np.empty((q, count))
        shares = np.zeros((q, s.P, count))
        cols = np.arange(count)
        for a, pred in enumerate(atoms.predicates):
            vals[a] = pred(x, t)
            coords = atoms.coords[a]
            if not coords:
                lins[a] = vals[a]
                continue
            sub = mag[coords]
            pick = np.asarray(coords)[np.argmax(sub, axis=0)]
            lins[a] = vals[a] - atoms.lipschitz[a] * sub.max(axis=0)
            row = sens[pick] if sens.ndim == 2 else sens[pick, :, cols]  # (count, P)
            shares[a] = atoms.lipschitz[a] * row.T * self.half
        return vals, lins, shares

    def __call__(self, state: np.ndarray, tau: float) -> None:
        s = self.sim
        s.allowance.tick()  # after every RK step: a long segment batch stops within one step of the time limit
        n = s.n
        vals, lins, shares = self.evaluate(state, self.t0 + tau, tau)
        mag = self.deviation(self._sens(state, tau))
        x = state[:n]
        np.minimum(self.hull_lo, x - mag, out=self.hull_lo)
        np.maximum(self.hull_hi, x + mag, out=self.hull_hi)
        np.maximum(self.deviation_max, mag, out=self.deviation_max)
        for a, kind in enumerate(s.atoms.kinds):
            if kind == "always":
                better = lins[a] < self.linear_lower[a]
                np.minimum(self.atom_centre[a], vals[a], out=self.atom_centre[a])
            elif kind == "eventually":
                better = lins[a] > self.linear_lower[a]
                np.maximum(self.atom_centre[a], vals[a], out=self.atom_centre[a])
            else:
                continue
            self.linear_lower[a] = np.where(better, lins[a], self.linear_lower[a])
            self.linear_share[a] = np.where(better[None, :], shares[a], self.linear_share[a])


def preload(problem: Problem) -> bool:
    """Compile or load, ahead of a run, the (x, S) kernel of this problem's adaptive search (a long-lived process).

    The kernel depends only on the dynamics, the spec and its atoms' coordinates, so no search is set up.
    Returns whether it is ready; afterwards auto uses it in this process from the first batch on.
    """
    dyn = problem.dynamics
    if not isinstance(dyn, SymbolicDynamics) or not compiled.available():
        return False
    try:
        entries, _, _ = without_dirac(list(dyn.jacobian_x) + list(dyn.jacobian_u))
        coords = [a.predicate.coords(dyn.states) for a in problem.spec.atoms]
        source = compiled.augmented_kernel_source(dyn, entries, compiled.spec_code(problem.spec), coords)
    except Exception as exc:  # an expression the generator cannot print: the search stays on numpy
        compiled.ERRORS.append(f"augmented kernel of {problem.name!r}: {type(exc).__name__}: {exc}")
        return False
    if compiled.load_augmented(source) is None:
        return False
    _PRELOADED.add(compiled.source_key(source))
    return True


#: keys of the kernels preload() readied: auto uses them without waiting for numpy time
_PRELOADED: set[str] = set()
