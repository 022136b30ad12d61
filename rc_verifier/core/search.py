"""The searches of §3: the tree (§3.1) and the state-discretised graph (§3.2).

Both expand whole frontiers as arrays: every (node, input) pair of a chunk is one column
of an (n, N) batch integrated at once. Chains carry running values of the spec's atoms
(min so far for ``always``, max so far for ``eventually``); from them each chain has an
interval [g_lo, g_hi] of its final g, which decides early: g_hi < 0 is a falsifier
candidate (re-simulated with a reference integrator), g_lo ≥ ε can never become a relaxed
falsifier and is pruned.

Merge rule of the grid (§3.2): cells of side s̄ in the transformed coordinates, keyed by
depth (time matters for every spec with a deadline or a moving target). Nodes that land in
the same cell at the same depth merge into one representative: the member with the lowest
g_hi, carrying the componentwise minimum of the members' running values. Every spec is
monotone (min/max trees) in its atoms, so the merged chain's g is ≤ that of every member:
a merge never hides a chain whose robustness is lower than what the kept node carries.
The jump from a member to the representative is < s̄, which is what λ α_x pays for.

Search order: the tree is explored depth-first by chunks, children sorted so that the
least robust chunk is expanded first (counterexamples come sooner); memory is bounded by
K · chunk · |S_u| columns. The grid goes level by level (every node of a depth must be
known before merging), chunked within a level.
"""

from __future__ import annotations

import math
import time
from collections.abc import Callable
from dataclasses import dataclass, field

import numpy as np

from .compiled import spec_code
from .dynamics import BatchRHS
from .errors import Cancelled
from .integrate import SpecSampler, integrate_segments
from .spec import PredicateFn, Spec

ProgressHook = Callable[[float, int], None]
CancelHook = Callable[[], bool]


@dataclass(frozen=True)
class Chain:
    """A chain of the search: its initial sample and the input sample of each segment."""

    root: int
    inputs: tuple[int, ...]


@dataclass
class GenuineCheck:
    """What the reference re-simulation of a chain found."""

    genuine: bool
    g: float
    payload: object = None


ReferenceHook = Callable[[Chain], GenuineCheck]


@dataclass
class SearchSetup:
    """Everything one search needs, already validated and planned."""

    spec: Spec
    predicates: list[PredicateFn]
    f: BatchRHS
    init_points: np.ndarray  # (n, S)
    input_points: np.ndarray  # (m, M)
    dt: float
    horizon: int
    steps: int
    growth: float
    inv_tx: np.ndarray  # diagonal of T_x⁻¹
    threshold: float  # relaxed falsifier: ĝ < threshold (ε)
    mode: str
    cell_side: float = 0.0
    cell_origin: np.ndarray | None = None  # transformed lower corner of X
    stop_at_first: bool = True
    chunk_nodes: int = 4096
    max_columns: int = 65536
    max_reference_checks: int = 8
    reference: ReferenceHook | None = None
    cancel: CancelHook | None = None
    progress: ProgressHook | None = None
    predicted_segments: float = 0.0
    deadline: float | None = None  # time.perf_counter() after which the search stops (inconclusive)
    progress_every: float = 0.25  # seconds between progress calls from inside a long batch


@dataclass
class SearchOutcome:
    """Counts, the least robust chain, and any genuine falsifier."""

    segments: int = 0
    probe_segments: int = 0  # spent by the robustness-guided dive before the full search
    substeps: int = 0
    nodes: int = 0
    cells: int = 0
    pruned: int = 0
    relaxed: int = 0
    min_g: float = math.inf
    min_chain: Chain | None = None
    falsifier: GenuineCheck | None = None
    falsifier_chain: Chain | None = None
    checked: int = 0
    spurious: int = 0  # candidates whose reference re-simulation was not a falsifier
    lowest_relaxed: Chain | None = None
    lowest_relaxed_g: float = math.inf
    err_end: float = 0.0
    err_max: float = 0.0
    hull_lo: np.ndarray | None = None
    hull_hi: np.ndarray | None = None
    stopped_early: bool = False
    timed_out: bool = False  # the deadline passed: nothing is proven, the counts say how far it got
    max_depth: int = 0  # deepest depth any expanded chain reached
    notes: list[str] = field(default_factory=list)

    def absorb_hull(self, lo: np.ndarray, hi: np.ndarray) -> None:
        if self.hull_lo is None or self.hull_hi is None:
            self.hull_lo, self.hull_hi = lo.copy(), hi.copy()
        else:
            np.minimum(self.hull_lo, lo, out=self.hull_lo)
            np.maximum(self.hull_hi, hi, out=self.hull_hi)


class _Stop(Exception):
    """A genuine falsifier was found and the run was asked to stop at the first."""


class TimeUp(Exception):
    """The search's deadline passed (raised inside its loops, caught by :meth:`Search.run`)."""


class Search:
    """Runs one search; create, call :meth:`run`, read the outcome."""

    def __init__(self, setup: SearchSetup) -> None:
        self.s = setup
        self.out = SearchOutcome()
        self.n = setup.init_points.shape[0]
        self.m_count = max(1, setup.input_points.shape[1])
        # chunks of about 32k columns: big enough for numpy, small enough to reach depth K early
        self.s.chunk_nodes = max(1, min(setup.chunk_nodes, 32768 // self.m_count))
        # what the compiled kernel needs to sample the spec inside (predicates as expressions)
        self._spec_code = spec_code(setup.spec)
        self._expected_work = float(setup.predicted_segments) * setup.steps
        self._done_work = 0.0  # column-steps integrated so far (auto compiles a cold kernel only for long runs)
        self._last_progress = time.perf_counter()
        self._batch = (0, 0.0)  # columns of the batch being integrated, and the segment time it has reached

    def _poll(self) -> None:
        """Between groups of steps inside one compiled batch: honour a cancel request and the deadline."""
        if self.s.cancel is not None and self.s.cancel():
            raise Cancelled("cancelled")
        self._tick()

    def _tick(self, offset: float | None = None) -> None:
        """Inside a batch: stop at the deadline, and report progress at least every ``progress_every`` s.

        Why: one batch may take many seconds (32k columns × 8192 steps); checking only between
        batches overshot a time limit by that much and left the user without any progress line.
        """
        s = self.s
        now = time.perf_counter()
        if s.deadline is not None and now >= s.deadline:
            raise TimeUp
        if s.progress is not None and s.predicted_segments > 0 and now - self._last_progress >= s.progress_every:
            self._last_progress = now
            columns, _ = self._batch
            partial = columns * (offset / s.dt if offset is not None and s.dt > 0 else 0.0)
            done = self.out.segments + partial
            s.progress(min(1.0, done / s.predicted_segments), int(done))

    def _check_deadline(self) -> None:
        if self.s.deadline is not None and time.perf_counter() >= self.s.deadline:
            raise TimeUp

    # ------------------------------------------------------------------ shared pieces

    def _initial(self) -> tuple[np.ndarray, np.ndarray]:
        s = self.s
        x = np.array(s.init_points, dtype=np.float64)
        run = s.spec.initial_running(x.shape[1])
        self._sample(run, x, 0.0, final=s.horizon == 0)
        self.out.absorb_hull(x.min(axis=1), x.max(axis=1))
        self.out.nodes += x.shape[1]
        return x, run

    def _sample(self, run: np.ndarray, x: np.ndarray, time: float, final: bool) -> None:
        for k, atom in enumerate(self.s.spec.atoms):
            if atom.kind == "always":
                np.minimum(run[k], self.s.predicates[k](x, time), out=run[k])
            elif atom.kind == "eventually":
                np.maximum(run[k], self.s.predicates[k](x, time), out=run[k])
            elif final:
                run[k] = self.s.predicates[k](x, time)

    def _expand(self, x: np.ndarray, run: np.ndarray, depth: int) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """Children of every node under every input: states, running values, input index."""
        s = self.s
        count = x.shape[1] * self.m_count
        xs = np.repeat(x, self.m_count, axis=1)
        runs = np.repeat(run, self.m_count, axis=1)
        u_idx = np.tile(np.arange(self.m_count), x.shape[1])
        us = s.input_points[:, u_idx] if s.input_points.shape[1] else np.zeros((0, count))
        t0 = depth * s.dt
        final = depth + 1 == s.horizon
        out_x = np.empty_like(xs)
        for start in range(0, count, s.max_columns):
            self._check_deadline()
            stop = min(count, start + s.max_columns)
            self._batch = (stop - start, 0.0)
            block_run = runs[:, start:stop]
            block_x = xs[:, start:stop]
            last = s.steps

            def hook(state: np.ndarray, offset: float, block_run: np.ndarray = block_run, last: int = last) -> None:
                self._hook_calls += 1
                if s.cancel is not None and self._hook_calls % 16 == 0 and s.cancel():
                    raise Cancelled("cancelled")
                self._tick(offset)
                self._sample(block_run, state, t0 + offset, final=final and self._hook_calls == last)

            self._hook_calls = 0
            # the compiled kernel (if it runs) samples the spec itself at every step, as the hook would
            sampler = SpecSampler(self._spec_code, block_run, t0, final, self._poll) if self._spec_code is not None else None
            res = integrate_segments(s.f, block_x, us[:, start:stop], s.dt, s.steps, s.growth, s.inv_tx, hook,
                                     sampler=sampler, expected_column_steps=self._expected_work, done_column_steps=self._done_work,
                                     deadline=s.deadline)
            self._done_work += (stop - start) * s.steps
            runs[:, start:stop] = block_run
            out_x[:, start:stop] = res.x_end
            self.out.err_end = max(self.out.err_end, float(res.err_end.max(initial=0.0)))
            self.out.err_max = max(self.out.err_max, float(res.err_max.max(initial=0.0)))
            self.out.absorb_hull(res.lo, res.hi)
            self.out.segments += stop - start
            self.out.substeps += (stop - start) * s.steps
            self.out.max_depth = max(self.out.max_depth, depth + 1)
            if s.cancel is not None and s.cancel():
                raise Cancelled("cancelled")
        if s.progress is not None and s.predicted_segments > 0:
            self._last_progress = time.perf_counter()
            s.progress(min(1.0, self.out.segments / s.predicted_segments), self.out.segments)
        return out_x, runs, u_idx

    def _classify(
        self, run: np.ndarray, final: bool, chain_of: Callable[[int], Chain]
    ) -> np.ndarray:
        """Decide what can be decided; return the mask of chains to keep expanding."""
        s, out = self.s, self.out
        g_lo, g_hi = s.spec.bounds(run, final)
        with np.errstate(invalid="ignore"):
            done_value = np.where(final, g_hi, np.where(g_lo >= s.threshold, g_lo, np.inf))
        if done_value.size:
            i = int(np.argmin(done_value))
            if done_value[i] < out.min_g:
                out.min_g = float(done_value[i])
                out.min_chain = chain_of(i)
        relaxed = g_hi < s.threshold
        if final:
            out.relaxed += int(np.count_nonzero(relaxed))
        if np.any(relaxed):
            i = int(np.argmin(np.where(relaxed, g_hi, np.inf)))
            if g_hi[i] < out.lowest_relaxed_g:
                out.lowest_relaxed_g = float(g_hi[i])
                out.lowest_relaxed = chain_of(i)
        candidates = np.flatnonzero(g_hi < 0)
        if candidates.size and out.falsifier is None and s.reference is not None:
            order = candidates[np.argsort(g_hi[candidates])]
            for i in order[: max(0, s.max_reference_checks - out.checked)]:
                self._check_deadline()
                chain = chain_of(int(i))
                check = s.reference(chain)
                out.checked += 1
                if check.genuine:
                    out.falsifier, out.falsifier_chain = check, chain
                    if s.stop_at_first:
                        out.stopped_early = True
                        raise _Stop
                    break
                out.spurious += 1
        keep = ~(g_lo >= s.threshold)
        if not final:
            out.pruned += int(np.count_nonzero(~keep))
        return keep & (not final)

    def _score(self, x: np.ndarray, run: np.ndarray, time: float) -> np.ndarray:
        """Ordering heuristic: g as if the chain ended now (final atoms read at the current state)."""
        values = np.array(run, copy=True)
        for k, atom in enumerate(self.s.spec.atoms):
            if atom.kind == "final":
                values[k] = self.s.predicates[k](x, time)
        return np.nan_to_num(self.s.spec.combine(values), nan=np.inf)

    def _probe(self, width: int = 16) -> None:
        """Robustness-guided dive: follow the least robust chains to depth K before the full search.

        Its segments are counted; it only looks for a genuine falsifier, so the full search
        that follows decides everything else.
        """
        s = self.s
        x = np.array(s.init_points, dtype=np.float64)
        run = s.spec.initial_running(x.shape[1])
        self._sample(run, x, 0.0, final=False)
        codes = np.arange(x.shape[1], dtype=np.int64)
        m = self.m_count
        for depth in range(s.horizon):
            order = np.argsort(self._score(x, run, depth * s.dt), kind="stable")[:width]
            x, run, codes = x[:, order], run[:, order], codes[order]
            cx, crun, u_idx = self._expand(x, run, depth)
            ccodes = np.repeat(codes, m) * m + u_idx
            final = depth + 1 == s.horizon
            _, g_hi = s.spec.bounds(crun, final)
            for i in np.flatnonzero(g_hi < 0)[np.argsort(g_hi[g_hi < 0])][:2]:
                if self.out.checked >= s.max_reference_checks or s.reference is None:
                    break
                self._check_deadline()
                chain = self._decode(int(ccodes[i]), depth + 1)
                check = s.reference(chain)
                self.out.checked += 1
                if check.genuine:
                    self.out.falsifier, self.out.falsifier_chain = check, chain
                    self.out.stopped_early = True
                    raise _Stop
                self.out.spurious += 1
            x, run, codes = cx, crun, ccodes

    def _probe_pays(self) -> bool:
        """Whether the dive can find a falsifier sooner than the search itself.

        Not when the whole predicted search fits one chunk of nodes (times the inputs): then every
        depth does too, so the search runs breadth-first in one batch per depth, reaches depth K as
        soon as the dive would, and checks its candidates least robust first; the dive would only
        add its own segments and calls (≈17 % of a warm paper-3 run). ``predicted_segments`` counts
        no pruning, so it bounds what the search integrates.
        """
        s = self.s
        return s.predicted_segments <= 0 or s.predicted_segments > s.chunk_nodes * self.m_count

    # ------------------------------------------------------------------ tree (§3.1)

    def _run_tree(self) -> None:
        s = self.s
        x, run = self._initial()
        codes = np.arange(x.shape[1], dtype=np.int64)
        if s.horizon == 0:
            self._classify(run, True, lambda i: Chain(int(codes[i]), ()))
            return
        keep = self._classify(run, False, lambda i: Chain(int(codes[i]), ()))
        stack: list[tuple[int, np.ndarray, np.ndarray, np.ndarray]] = []
        self._push(stack, 0, x[:, keep], run[:, keep], codes[keep])
        m = self.m_count
        while stack:
            depth, x, run, codes = stack.pop()
            cx, crun, u_idx = self._expand(x, run, depth)
            ccodes = np.repeat(codes, m) * m + u_idx
            self.out.nodes += cx.shape[1]
            final = depth + 1 == s.horizon
            keep = self._classify(crun, final, self._decoder(ccodes, depth + 1))
            if not final and np.any(keep):
                self._push(stack, depth + 1, cx[:, keep], crun[:, keep], ccodes[keep])

    def _push(self, stack: list, depth: int, x: np.ndarray, run: np.ndarray, codes: np.ndarray) -> None:
        """Push in chunks, the least robust chunk last (popped first)."""
        if x.shape[1] == 0:
            return
        score = self._score(x, run, depth * self.s.dt)
        order = np.argsort(-np.clip(score, -1e300, 1e300), kind="stable")
        chunk = self.s.chunk_nodes
        for start in range(0, order.size, chunk):
            idx = order[start : start + chunk]
            stack.append((depth, x[:, idx], run[:, idx], codes[idx]))

    def _decoder(self, codes: np.ndarray, depth: int) -> Callable[[int], Chain]:
        """Chain of column i of a frontier at ``depth`` (tree path codes)."""

        def chain(i: int) -> Chain:
            return self._decode(int(codes[i]), depth)

        return chain

    def _decode(self, code: int, depth: int) -> Chain:
        m = self.m_count
        inputs = []
        for _ in range(depth):
            code, u = divmod(code, m)
            inputs.append(u)
        return Chain(code, tuple(reversed(inputs)))

    # ------------------------------------------------------------------ grid (§3.2)

    def _cells(self, x: np.ndarray) -> np.ndarray:
        s = self.s
        assert s.cell_origin is not None
        scaled = (x * s.inv_tx[:, None] - s.cell_origin[:, None]) / s.cell_side
        return np.floor(scaled).astype(np.int64)

    def _run_grid(self) -> None:
        s = self.s
        x, run = self._initial()
        # levels[d] = (parent index into level d-1, input index) for d >= 1; level 0 = roots
        levels: list[tuple[np.ndarray, np.ndarray]] = [(np.arange(x.shape[1]), np.zeros(x.shape[1], dtype=np.int64))]

        def chain_at(depth: int, parent: np.ndarray, inp: np.ndarray) -> Callable[[int], Chain]:
            def make(i: int) -> Chain:
                inputs = [int(inp[i])] if depth > 0 else []
                j = int(parent[i]) if depth > 0 else i
                for d in range(depth - 1, 0, -1):
                    p, u = levels[d]
                    inputs.append(int(u[j]))
                    j = int(p[j])
                return Chain(j, tuple(reversed(inputs)))

            return make

        keep = self._classify(run, s.horizon == 0, chain_at(0, np.zeros(0), np.zeros(0)))
        alive = np.flatnonzero(keep)
        x, run = x[:, alive], run[:, alive]
        index = alive  # position of each frontier node in its level's arrays
        for depth in range(s.horizon):
            final = depth + 1 == s.horizon
            merger = _LevelMerger(s.spec, 4 * s.max_columns)
            for start in range(0, x.shape[1], s.chunk_nodes):
                stop = min(x.shape[1], start + s.chunk_nodes)
                cx, crun, u_idx = self._expand(x[:, start:stop], run[:, start:stop], depth)
                parent = np.repeat(index[start:stop], self.m_count)
                if final:
                    self.out.nodes += cx.shape[1]  # leaves are not merged
                keep = self._classify(crun, final, chain_at(depth + 1, parent, u_idx))
                if final or not np.any(keep):
                    continue
                kx = cx[:, keep]
                merger.add(kx, crun[:, keep], parent[keep], u_idx[keep], self._cells(kx))
            level = merger.result()
            if final or level is None:
                break
            lx, lrun, lpar, lu = level
            levels.append((lpar, lu))
            self.out.cells += lx.shape[1]
            self.out.nodes += lx.shape[1]  # one node per occupied cell and depth
            x, run = lx, lrun
            index = np.arange(x.shape[1])

    # ------------------------------------------------------------------ entry point

    def run(self) -> SearchOutcome:
        try:
            if self.s.stop_at_first and self.s.horizon > 1 and self.s.reference is not None and self._probe_pays():
                try:
                    self._probe()
                finally:
                    self.out.probe_segments, self.out.segments = self.out.segments, 0
                    self.out.max_depth = 0  # the depth the full search reaches is what a timed-out run reports
            if self.s.mode == "tree":
                self._run_tree()
            else:
                self._run_grid()
        except _Stop:
            pass
        except TimeUp:
            self.out.timed_out = True
        return self.out


def predicted_memory(
    n: int, m: int, atoms: int, init_samples: float, input_samples: float, horizon: int, mode: str, cells: float,
    chunk_nodes: int = 4096, max_columns: int = 65536,
) -> float:
    """Bytes the search's arrays may hold at their peak (an upper bound of the shapes, not a measurement).

    Why: a horizon of 1e9 or a grid level of 1e9 cells used to be found out by an allocation
    failure minutes into the run; this counts, before anything is allocated, what
    :class:`Search` keeps: the sample grids, the tree's stack (the roots, then per depth the
    chunks not yet expanded) or the grid's levels (parent and input index of every node of
    every depth) and its current level, one expanded batch with its integrator workspace, and
    the chains of K segments that the reference checks and the error cross-check re-simulate.
    """
    sx, su, k = float(init_samples), max(1.0, float(input_samples)), int(horizon)
    chunk = max(1, min(chunk_nodes, 32768 // max(1, int(min(su, 2**31)))))
    column = 8.0 * (n + atoms + 1)  # state, running values, path code (or parent index)
    # one batch of children: the deepest frontier (S_x·S_u^(K−1) nodes) times S_u, at most a chunk's
    deepest = math.log(max(sx, 1.0)) + (k - 1) * math.log(su) if k else -math.inf
    expanded = (chunk * su if deepest >= math.log(chunk) else math.exp(deepest) * su) if k else 0.0
    batch = min(expanded, float(max_columns))
    # xs, runs, out_x, us, the children's copies, and ≈ 12 integrator stage buffers of one block
    work = expanded * (8.0 * (3 * n + 2 * atoms + m + 2)) + batch * 8.0 * 12 * n
    grids = 8.0 * (2 * n * sx + m * su)
    chains = 8.0 * 8 * (n + m + 2) * k  # witness states, inputs and g, the cross-check's starts and ends
    if mode == "grid":
        # levels 0..K−1 are kept (the leaves at depth K are classified, never stored)
        levels, peak, nodes, held = 0.0, 0.0, sx, 0.0
        for d in range(min(k - 1, 4096) + 1):
            held = min(nodes, cells)
            levels += 16.0 * held
            peak = max(peak, held)
            if nodes >= cells or su == 1.0:
                levels += 16.0 * held * (k - 1 - d)  # every later level at most as big (capped by the cells)
                break
            nodes = min(nodes * su, 1e300)
        else:
            levels += 16.0 * held * max(0, k - 1 - 4096)
        frontier = peak * column * 3 + min(peak * su, 4.0 * max_columns + 2 * peak) * (column + 24.0)
        stack = levels + frontier
    else:
        residual, nodes = sx, min(sx, float(chunk))
        for d in range(1, min(k, 4096) + 1):
            nodes = min(nodes * su, chunk * su)  # children of one popped chunk
            left = (math.ceil(nodes / chunk) - 1) * chunk  # pushed at this depth, waiting while its sibling descends
            residual += left
            if nodes >= chunk * su or su == 1.0:
                residual += left * (k - d)  # every deeper depth the same
                break
            nodes = min(nodes, float(chunk))
        stack = residual * column
    return grids + stack + work + chains


class _LevelMerger:
    """Merges one depth's survivors into occupied cells, in batches to bound memory and sorting."""

    def __init__(self, spec: Spec, batch: int) -> None:
        self.spec = spec
        self.batch = batch
        self.parts: list[tuple[np.ndarray, ...]] = []
        self.pending = 0
        self.merged_size = 0

    def add(self, x: np.ndarray, run: np.ndarray, parent: np.ndarray, inp: np.ndarray, keys: np.ndarray) -> None:
        self.parts.append((x, run, parent, inp, keys))
        self.pending += x.shape[1]
        if self.pending > max(self.batch, 2 * self.merged_size):
            self._collapse()

    def _collapse(self) -> None:
        if len(self.parts) == 1 and self.pending == 0:
            return
        x, run, parent, inp, keys = (np.concatenate(p, axis=-1) for p in zip(*self.parts))
        rep, merged = _merge(keys, run, self.spec)
        self.parts = [(x[:, rep], merged, parent[rep], inp[rep], keys[:, rep])]
        self.merged_size = rep.size
        self.pending = 0

    def result(self) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray] | None:
        if not self.parts:
            return None
        self._collapse()
        x, run, parent, inp, _ = self.parts[0]
        return x, run, parent, inp


def _merge(keys: np.ndarray, run: np.ndarray, spec: Spec) -> tuple[np.ndarray, np.ndarray]:
    """Group columns by cell key; representative = lowest g_hi, running = componentwise min."""
    _, score = spec.bounds(run, False)
    score = np.nan_to_num(score, nan=np.inf)
    flat = _flatten_keys(keys)
    order = np.lexsort((score, flat))
    sorted_keys = flat[order]
    starts = np.flatnonzero(np.concatenate([[True], sorted_keys[1:] != sorted_keys[:-1]]))
    rep = order[starts]
    merged = np.minimum.reduceat(run[:, order], starts, axis=1) if run.shape[0] else run[:, rep]
    # NaN (final atoms before the end) stays NaN: every member is NaN there
    return rep, merged


def _flatten_keys(keys: np.ndarray) -> np.ndarray:
    """Exact single int64 per cell (mixed radix over the batch's own range), never a hash."""
    lo = keys.min(axis=1)
    span = keys.max(axis=1) - lo + 1
    total = 1
    for v in span.tolist():
        total *= int(v)
    if total < 2**62:
        strides = np.ones(keys.shape[0], dtype=np.int64)
        for i in range(keys.shape[0] - 2, -1, -1):
            strides[i] = strides[i + 1] * span[i + 1]
        return ((keys - lo[:, None]) * strides[:, None]).sum(axis=0)
    _, inverse = np.unique(keys, axis=1, return_inverse=True)
    return inverse.reshape(-1).astype(np.int64)
