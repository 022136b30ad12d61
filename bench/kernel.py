"""The limit: a fused, compiled DP5 kernel (numba) generated from a problem's sympy right-hand side.

It does what ``integrate_segments`` does without a hook: the same Dormand–Prince 5(4)
stages in the same summation order, the same step count, the embedded error estimate
propagated with e^{L h} in transformed coordinates, the running min/max hull. The
difference is that it runs as compiled straight-line code, with no temporaries and no
Python between operations. It has no spec and no search. It bounds what any rewrite of the
numpy engine could reach on this machine. That is why it lives in the benchmark and not
in the engine.

Two layouts are generated, and the benchmark takes the faster one:

* ``lockstep``: a block of 256 columns advances one step at a time. The step body is an
  inner loop over columns, which LLVM vectorises when the right-hand side is polynomial.
* ``serial``: one column runs all its steps before the next column starts. This is better
  when the right-hand side calls libm (sin, cos), which numba cannot vectorise without SVML.

``build(..., spec=compiled.spec_code(problem.spec))`` gives the limit kernel the one piece of work the
search requires and the plain limit skips: the spec's atoms sampled after every step (running min for
``always``, max for ``eventually``, the last step's value for ``final``; the time-sampling margin
rests on it), fused into the step as in the engine. ``search_call`` compares the engine as the
search calls it with both limits.
"""

from __future__ import annotations

import math
import time
from collections.abc import Callable
from dataclasses import dataclass
from typing import Any

import numpy as np
import sympy
from sympy.printing.pycode import pycode

from rc_verifier.core import compiled
from rc_verifier.core.dynamics import SymbolicDynamics
from rc_verifier.core.integrate import SegmentResult
from rc_verifier.core.tableau import A as _A
from rc_verifier.core.tableau import B as _B
from rc_verifier.core.tableau import E as _E

LAYOUTS = ("lockstep", "serial")
WIDTH = 256  # columns per block (lockstep) / per chunk handed to a thread (both)


def rhs_source(dyn: SymbolicDynamics) -> str:
    """``def _rhs(s0.., i0.., p0..) -> tuple`` in plain Python/``math`` from the sympy expressions (CSE'd).

    It takes scalars and returns a tuple, so once inlined every stage of every state lives
    in registers.
    """
    names = {s: sympy.Symbol(f"_s{i}") for i, s in enumerate(dyn.states)}
    names.update({s: sympy.Symbol(f"_i{i}") for i, s in enumerate(dyn.inputs)})
    names.update({s: sympy.Symbol(f"_p{i}") for i, s in enumerate(dyn.params)})
    exprs = [e.xreplace(names) for e in dyn.rhs]
    common, reduced = sympy.cse(exprs, symbols=sympy.numbered_symbols("_c"))
    args = [f"_s{i}" for i in range(len(dyn.states))] + [f"_i{i}" for i in range(len(dyn.inputs))]
    args += [f"_p{i}" for i in range(len(dyn.params))]
    lines = [f"def _rhs({', '.join(args)}):"]
    lines += [f"    {sym} = {pycode(expr, fully_qualified_modules=True)}" for sym, expr in common]
    lines += [f"    return ({', '.join(pycode(e, fully_qualified_modules=True) for e in reduced)},)"]
    return "\n".join(lines) + "\n"


def spec_source(n: int, spec: compiled.SpecCode | None) -> str:
    """``_h<k>(s0.., t) -> float`` per atom in plain ``math``, and NaN-propagating ``_nmin``/``_nmax`` (as the engine's)."""
    lines = ["def _nmin(a, b):", "    if a != a or b != b:", "        return a + b", "    return a if a <= b else b", "",
             "def _nmax(a, b):", "    if a != a or b != b:", "        return a + b", "    return a if a >= b else b", ""]
    if spec is None:
        return "\n".join(lines) + "\n"
    for k, expr in enumerate(spec.exprs):
        common, reduced = sympy.cse([sympy.sympify(expr)], symbols=sympy.numbered_symbols("_d"))
        lines.append(f"def _h{k}({', '.join(f'_s{i}' for i in range(n))}, _t):")
        lines += [f"    {sym} = {pycode(e, fully_qualified_modules=True)}" for sym, e in common]
        lines += [f"    return float({pycode(reduced[0], fully_qualified_modules=True)})", ""]
    return "\n".join(lines) + "\n"


def _spec_names(dyn: SymbolicDynamics, spec: compiled.SpecCode) -> compiled.SpecCode:
    """The spec's predicates in the kernel's names (_s<i> for the states, _t for the time)."""
    names: dict[sympy.Basic, sympy.Basic] = {s: sympy.Symbol(f"_s{i}") for i, s in enumerate(dyn.states)}
    names[spec.time] = sympy.Symbol("_t")
    return compiled.SpecCode(tuple(sympy.sympify(e).xreplace(names) for e in spec.exprs), spec.kinds, sympy.Symbol("_t"))


def _sample_lines(n: int, kinds: tuple[str, ...], ind: str, last: str) -> tuple[list[str], list[str]]:
    """Loads of the running values (r_k) and their update on the new state y_q after a step (``last``: the final step)."""
    load = [f"{ind}r_{k} = R[{k}, c]" for k, kind in enumerate(kinds) if kind in ("always", "eventually")]
    ys = ", ".join(f"y_{q}" for q in range(n))
    update = []
    for k, kind in enumerate(kinds):
        if kind in ("always", "eventually"):
            update.append(f"{ind}r_{k} = {'_nmin' if kind == 'always' else '_nmax'}(r_{k}, _h{k}({ys}, tj))")
        else:
            update.append(f"{ind}if {last}:\n{ind}    r_{k} = _h{k}({ys}, tj)")
    return load, update


def _step_body(n: int, m: int, n_params: int, ind: str) -> list[str]:
    """One DP5 step on locals x_q, k0_q, err, worst, lo_q, hi_q (inputs u_r already loaded): the engine's step lines."""
    body = compiled.dp5_step_lines(n, m, n_params, ind)
    for q in range(n):
        body += [f"{ind}x_{q} = y_{q}", f"{ind}k0_{q} = k6_{q}", f"{ind}lo_{q} = min(lo_{q}, y_{q})", f"{ind}hi_{q} = max(hi_{q}, y_{q})"]
    return body


def kernel_source(n: int, m: int, n_params: int, layout: str = "lockstep", kinds: tuple[str, ...] = ()) -> str:
    """``_kernel(...)``, unrolled over states and stages (coefficients with h folded in).

    ``kinds``: the temporal kinds of the spec's atoms to sample after every step (none: the plain limit).
    """
    if layout not in LAYOUTS:
        raise ValueError(f"layout must be one of {LAYOUTS}")
    atoms = len(kinds)
    coefs = [f"    a{i}{j} = ha[{i}, {j}]" for i, row in enumerate(_A) for j, a in enumerate(row) if a != 0.0]
    coefs += [f"    b{j} = hb[{j}]" for j, b in enumerate(_B) if b != 0.0]
    coefs += [f"    e{j} = he[{j}]" for j, e in enumerate(_E) if e != 0.0]
    coefs += [f"    p_{i} = p[{i}]" for i in range(n_params)]
    tail = ", ".join([f"u_{r}" for r in range(m)] + [f"p_{i}" for i in range(n_params)])
    xs = ", ".join(f"x_{q}" for q in range(n))
    k0 = ", ".join(f"k0_{q}" for q in range(n))
    first_call = f"{k0}, = _rhs({xs}{', ' if tail else ''}{tail})"
    nl = "\n"
    if layout == "lockstep":
        i4 = " " * 16
        load = [f"{i4}x_{q} = X[{q}, c]\n{i4}k0_{q} = K0[{q}, c]\n{i4}lo_{q} = LO[{q}, c]\n{i4}hi_{q} = HI[{q}, c]" for q in range(n)]
        load += [f"{i4}u_{r} = u[{r}, s + c]" for r in range(m)] + [f"{i4}err = ERR[c]\n{i4}worst = WORST[c]"]
        # always/eventually fused into the step on y_q; final atoms in a pass after the last step (as the engine)
        fused = [k for k, kind in enumerate(kinds) if kind in ("always", "eventually")]
        r_load, r_update = _sample_lines(n, tuple(kinds[k] if k in fused else "" for k in range(atoms)), i4, "False")
        r_update = [line for line in r_update if "if False" not in line]
        load += r_load
        store = [f"{i4}X[{q}, c] = x_{q}\n{i4}K0[{q}, c] = k0_{q}\n{i4}LO[{q}, c] = lo_{q}\n{i4}HI[{q}, c] = hi_{q}" for q in range(n)]
        store.append(f"{i4}ERR[c] = err\n{i4}WORST[c] = worst")
        store += [f"{i4}R[{k}, c] = r_{k}" for k in fused]
        xs_b = ", ".join(f"X[{q}, c]" for q in range(n))
        last_pass = [f"            if j + 1 == steps:\n                for c in range(w):\n                    R[{k}, c] = _h{k}({xs_b}, tj)"
                     for k in range(atoms) if k not in fused]
        first = [f"            x_{q} = X[{q}, c]" for q in range(n)] + [f"            u_{r} = u[{r}, s + c]" for r in range(m)]
        first += [f"            {first_call}"] + [f"            K0[{q}, c] = k0_{q}" for q in range(n)]
        loop = f"""        X = x0[:, s : s + w].copy()
        K0 = np.empty((n, w))
        ERR = np.zeros(w)
        WORST = np.zeros(w)
        LO = X.copy()
        HI = X.copy()
        R = running[:, s : s + w].copy()
        for c in range(w):
{nl.join(first)}
        for j in range(steps):
            tj = t0 + (j + 1) * h
            for c in range(w):
{nl.join(load)}
{nl.join(_step_body(n, m, n_params, i4) + r_update)}
{nl.join(store)}
{nl.join(last_pass)}
        x_end[:, s : s + w] = X
        err_end[s : s + w] = ERR
        err_max[s : s + w] = WORST
        running[:, s : s + w] = R
        for q in range(n):
            lo_out[b, q] = LO[q].min()
            hi_out[b, q] = HI[q].max()"""
    else:
        i4 = " " * 16
        init = [f"        lo_{q} = math.inf\n        hi_{q} = -math.inf" for q in range(n)]
        i3 = " " * 12
        load = [f"{i3}x_{q} = x0[{q}, s + c]\n{i3}lo_{q} = min(lo_{q}, x_{q})\n{i3}hi_{q} = max(hi_{q}, x_{q})" for q in range(n)]
        load += [f"            u_{r} = u[{r}, s + c]" for r in range(m)] + [f"{i3}r_{k} = running[{k}, s + c]" for k in range(atoms)]
        _, r_update = _sample_lines(n, kinds, i4, "j + 1 == steps")
        store = [f"            x_end[{q}, s + c] = x_{q}" for q in range(n)] + [f"{i3}running[{k}, s + c] = r_{k}" for k in range(atoms)]
        final = [f"        lo_out[b, {q}] = lo_{q}\n        hi_out[b, {q}] = hi_{q}" for q in range(n)]
        loop = f"""{nl.join(init)}
        for c in range(w):
{nl.join(load)}
            {first_call}
            err = 0.0
            worst = 0.0
            for j in range(steps):
                tj = t0 + (j + 1) * h
{nl.join(_step_body(n, m, n_params, i4) + r_update)}
{nl.join(store)}
            err_end[s + c] = err
            err_max[s + c] = worst
{nl.join(final)}"""
    return f"""
def _kernel(x0, u, p, ha, hb, he, steps, factor, scale, x_end, err_end, err_max, lo_out, hi_out, running, t0, h):
    n = x0.shape[0]
    count = x0.shape[1]
    blocks = lo_out.shape[0]
{nl.join(coefs)}
    for b in numba.prange(blocks):
        s = b * {WIDTH}
        w = min(count, s + {WIDTH}) - s
{loop}
"""


@dataclass
class Kernel:
    """A compiled kernel for one problem's dynamics and layout, and what compiling it cost."""

    layout: str
    run: Callable[..., SegmentResult]
    compile_time: float
    source: str


#: LLVM's vectoriser options (see rc_verifier.core.compiled.configure_llvm): set once per process
#: for this kernel and the engine's alike, since LLVM refuses an option given twice.
LLVM_OPTIONS = compiled.LLVM_OPTIONS


def build(dyn: SymbolicDynamics, params: dict[str, float], layout: str = "lockstep", spec: compiled.SpecCode | None = None) -> Kernel:
    """Generate, exec and njit the rhs (and the spec's predicates) and the kernel; a first tiny call compiles them."""
    import numba

    compiled.configure_llvm()

    n, m, n_params = len(dyn.states), len(dyn.inputs), len(dyn.params)
    named = _spec_names(dyn, spec) if spec is not None else None
    kinds = named.kinds if named is not None else ()
    rhs_text, kernel_text = rhs_source(dyn), kernel_source(n, m, n_params, layout, kinds)
    spec_text = spec_source(n, named)
    namespace: dict[str, Any] = {"np": np, "numba": numba, "math": math}
    exec(compile(rhs_text, "<bench rhs>", "exec"), namespace)
    exec(compile(spec_text, "<bench spec>", "exec"), namespace)
    for name in ["_rhs", "_nmin", "_nmax"] + [f"_h{k}" for k in range(len(kinds))]:
        namespace[name] = numba.njit(inline="always")(namespace[name])
    exec(compile(kernel_text, f"<bench kernel {layout}>", "exec"), namespace)
    kernel = numba.njit(parallel=True)(namespace["_kernel"])
    pvals = np.array([float(params[str(s)]) for s in dyn.params] or [0.0])

    def run(x0: np.ndarray, u: np.ndarray, dt: float, steps: int, growth: float, inv_tx: np.ndarray,
            running: np.ndarray | None = None, t0: float = 0.0) -> SegmentResult:
        """One batch; ``running`` (atoms, N), C-contiguous, is updated in place when the kernel samples a spec."""
        h = dt / steps
        ha = np.zeros((6, 6))
        for i, row in enumerate(_A):
            for j, a in enumerate(row):
                ha[i, j] = h * a
        hb = np.array([h * b for b in _B] + [0.0])
        he = np.array([h * e for e in _E])
        x0 = np.ascontiguousarray(x0, dtype=np.float64)
        count = x0.shape[1]
        u = np.ascontiguousarray(np.broadcast_to(u, (m, count)), dtype=np.float64)
        x_end, err_end, err_max = np.empty_like(x0), np.empty(count), np.empty(count)
        blocks = max(1, -(-count // WIDTH))
        lo, hi = np.full((blocks, n), np.inf), np.full((blocks, n), -np.inf)
        scale = np.asarray(inv_tx, dtype=np.float64)
        if running is None:
            running = np.zeros((len(kinds), count))
        kernel(x0, u, pvals, ha, hb, he, steps, float(np.exp(growth * h)), scale, x_end, err_end, err_max, lo, hi, running, t0, h)
        return SegmentResult(x_end, err_end, err_max, lo.min(axis=0), hi.max(axis=0))

    started = time.perf_counter()
    run(np.zeros((n, 2)), np.zeros((m, 2)), 1.0, 1, 0.0, np.ones(n))
    return Kernel(layout, run, time.perf_counter() - started, rhs_text + spec_text + kernel_text)


_SPIN_PROBE = """
import os, statistics as st, sys, time
sys.path.insert(0, {root!r})
import numpy as np
from bench import cases
from rc_verifier.core import compiled, integrate
from rc_verifier.core.verify import prepare
p = cases.quadrotor()
prep = prepare(p, transform="identity")
compiled.numba_module()
compiled.preload(p.dynamics, p.spec)
f, spec, steps, rng = p.dynamics.batch(p.params), compiled.spec_code(p.spec), 27, np.random.default_rng(0)
def batch(cols):
    return (p.initial_box.lower[:, None] + p.initial_box.widths[:, None] * rng.random((p.n, cols)),
            p.input_box.lower[:, None] + p.input_box.widths[:, None] * rng.random((p.m, cols)))
small, big = batch(3072), batch(12288)
def run(xu, parallel):
    integrate._CHOOSER.force = parallel
    sampler = integrate.SpecSampler(spec, p.spec.initial_running(xu[0].shape[1]), 0.0, True)
    t = time.perf_counter()
    integrate.integrate_segments(f, xu[0], xu[1], p.dt, steps, prep.constants.growth, 1.0 / prep.transform.tx,
                                 lambda *a: None, sampler=sampler, kernel="numba")
    return time.perf_counter() - t
for _ in range(3):
    run(small, True), run(big, False), run(small, False)
after_par, after_ser = [], []
for _ in range({repeats}):
    run(small, True); after_par.append(run(big, False))
    run(small, False); after_ser.append(run(big, False))
def rate(ts):
    r = sorted(12288 * steps / t / 1e6 for t in ts)
    return f"{{st.median(r):.1f}}[{{r[0]:.1f}}-{{r[-1]:.1f}}]"
print(f"{{rate(after_par)}} {{rate(after_ser)}} {{os.getloadavg()[0]:.1f}}")
"""


def serial_after_parallel(repeats: int = 21, rounds: int = 2) -> list[str]:
    """Settle the 'serial batch right after a parallel one is slower' question (quadrotor6, spec inside).

    Fresh processes alternate libgomp's default spin with the engine's GOMP_SPINCOUNT=0 (compiled.py);
    each times a 12k-column serial batch right after a parallel 3k one and right after a serial 3k one,
    interleaved, median [min-max] of ``repeats`` (Mcol-steps/s).
    """
    import os
    import subprocess
    import sys
    from pathlib import Path

    root = str(Path(__file__).resolve().parents[1])
    out = []
    for _ in range(rounds):
        for spin in ("", "0"):  # "": libgomp's own default; numba_module() keeps a value that is set, even an empty one
            env = dict(os.environ, GOMP_SPINCOUNT=spin)
            code = _SPIN_PROBE.format(root=root, repeats=repeats)
            proc = subprocess.run([sys.executable, "-c", code], env=env, capture_output=True, text=True, check=False)
            if proc.returncode != 0:
                out.append(f"GOMP_SPINCOUNT={spin or '(libgomp default)'}: failed: {proc.stderr.strip().splitlines()[-1:]}")
                continue
            par, ser, load = proc.stdout.split()[-3:]
            out.append(f"GOMP_SPINCOUNT={spin or '(libgomp default)'}: serial 12k after a parallel batch {par} Mcol-steps/s, "
                       f"after a serial one {ser} "
                       f"(median [min-max] of {repeats}; load average {load})")
    return out


#: RK steps per segment of the rows the limit section uses (the engine's choice for these problems' default ε)
SEARCH_STEPS = {"lane-keeping": 49, "paper-3": 8, "quadrotor6": 27}
#: columns per integrate_segments call in the search (search.py: chunks of 32768 // M nodes × M inputs)
SEARCH_CHUNK = 32768


def _problem(name: str) -> Any:
    from bench import cases
    from rc_verifier.core.registry import get_problem

    return cases.quadrotor() if name == "quadrotor6" else get_problem(name)


def search_call(names: tuple[str, ...] = tuple(SEARCH_STEPS), columns: int = 131072, repeats: int = 7,
                steps_of: dict[str, int] | None = None, before: str | None = None) -> list[dict[str, Any]]:
    """The engine's kernel as the search calls it against the limit, per problem (see ``measure``).

    ``before``: a git revision whose ``core/compiled.py`` generates the kernel of an extra "before" column,
    timed in the same interleaving through today's call path (its results must be the same bits as today's).
    """
    old = _compiled_at(before) if before else None
    return [measure(name, columns, repeats, (steps_of or {}).get(name, SEARCH_STEPS.get(name, 16)), old) for name in names]


def _compiled_at(rev: str) -> Any:
    """``rc_verifier/core/compiled.py`` as of a git revision, imported as a module of its own (its kernels get their own cache keys)."""
    import importlib.util
    import subprocess
    import sys
    import tempfile
    from pathlib import Path

    root = Path(__file__).resolve().parents[1]
    text = subprocess.run(["git", "show", f"{rev}:rc_verifier/core/compiled.py"], cwd=root, capture_output=True, text=True, check=True).stdout
    path = Path(tempfile.mkdtemp(prefix="rcv_before_")) / "compiled_before.py"
    path.write_text(text)
    spec = importlib.util.spec_from_file_location("rc_verifier.core.compiled_before", path)
    assert spec is not None and spec.loader is not None
    module = importlib.util.module_from_spec(spec)
    sys.modules[spec.name] = module
    spec.loader.exec_module(module)
    compiled.configure_llvm()
    module._LLVM_CONFIGURED.append(True)  # LLVM refuses an option given twice: today's module has set them
    return module


def frontier(problem: Any, columns: int, seed: int = 0) -> tuple[np.ndarray, np.ndarray]:
    """``columns`` states around the middle of the state box, inputs uniform over U (the limit rows' batch)."""
    rng = np.random.default_rng(seed)
    lo, hi = problem.state_box.lower, problem.state_box.upper
    x0 = lo[:, None] + (hi - lo)[:, None] * (0.45 + 0.1 * rng.random((problem.n, columns)))
    u = problem.input_box.lower[:, None] + problem.input_box.widths[:, None] * rng.random((problem.m, columns))
    return x0, u


def measure(name: str, columns: int, repeats: int, steps: int, old: Any = None,
            layouts: tuple[str, ...] = LAYOUTS, chunk: int = SEARCH_CHUNK, built: dict[str, Kernel] | None = None) -> dict[str, Any]:
    """The one definition of "the engine against the limit" (``python bench/kernel.py --search-call`` and bench/run.py's limit rows).

    On one frontier of ``columns`` columns, 1 thread, each job once per repeat, in one process:

    * ``engine_search``: the engine as the search calls it: ``integrate_segments`` on ``chunk``-column
      calls with the spec sampled inside (a SpecSampler per call, the compiled kernel forced);
    * ``engine_whole``: the engine's compiled kernel on the whole frontier in one call, no spec;
    * ``limit_<layout>``: the limit, the fused kernel doing DP5 + error + hull (this module's ``build``) on
      the whole frontier; ``limit_spec_<layout>``: the same sampling the spec after every step as well;
    * ``before`` (``old``: an older compiled module): the search's calls with its kernel.

    The order of the jobs alternates (forward, backward) from one repeat to the next, so that a job's place
    in the sequence (what ran before it) weighs on all alike. Within each repeat the limit is its faster
    layout; fractions are per repeat (engine rate / limit rate), reported as median [min-max] with the load
    average. The running values of the engine and of the spec-sampling limit must agree (1e-9 relative: their
    right-hand sides are printed from different CSEs), and the engine's end states must equal the limit's.
    ``built``: filled with the plain limit kernels by layout, for a caller that times them further.
    """
    import os

    import numba

    from bench.measure import load_average
    from rc_verifier.core import integrate
    from rc_verifier.core.verify import prepare

    problem = _problem(name)
    prep = prepare(problem, transform="identity" if name == "quadrotor6" else "auto")
    growth, inv_tx = prep.constants.growth, 1.0 / prep.transform.tx
    x0, u = frontier(problem, columns)
    f = problem.dynamics.batch(problem.params)
    code = compiled.spec_code(problem.spec)
    plain = [build(problem.dynamics, problem.params, layout) for layout in layouts]
    sampled = [build(problem.dynamics, problem.params, layout, spec=code) for layout in layouts] if code else []
    runs: dict[str, Any] = {}
    if built is not None:
        built.update({kr.layout: kr for kr in plain})

    def limit(kr: Kernel, key: str) -> Callable[[], None]:
        def job() -> None:
            running = problem.spec.initial_running(columns)
            runs[key] = (kr.run(x0, u, problem.dt, steps, growth, inv_tx, running=running), running)
        return job

    def engine_search(module: Any, key: str) -> Callable[[], None]:
        """The search's calls: today's integrate_segments; with an older module, its kernel through today's call path."""
        kern = None
        if module is not compiled:
            kern = module.load(module.kernel_source(problem.dynamics, module.spec_code(problem.spec) if code else None))
            assert kern is not None, module.ERRORS

        def job() -> None:
            parts, ends = [], []
            for s0 in range(0, columns, chunk):
                xs, us = x0[:, s0 : s0 + chunk], u[:, s0 : s0 + chunk]
                sampler = integrate.SpecSampler(code, problem.spec.initial_running(xs.shape[1]), 0.0, True) if code else None
                if kern is None:
                    res = integrate.integrate_segments(f, xs, us, problem.dt, steps, growth, inv_tx, None, sampler=sampler, kernel="numba")
                else:
                    res = integrate._integrate_compiled(kern, False, f, xs, us, problem.dt, steps, growth, inv_tx, None, sampler)
                ends.append(res.x_end)
                if sampler is not None:
                    parts.append(sampler.running)
            runs[key] = (np.concatenate(ends, axis=1), np.concatenate(parts, axis=1) if parts else np.zeros((0, columns)))
        return job

    def engine_whole() -> None:
        runs["engine_whole"] = integrate.integrate_segments(f, x0, u, problem.dt, steps, growth, inv_tx, kernel="numba")

    jobs: dict[str, Callable[[], None]] = {"engine_search": engine_search(compiled, "engine_search"), "engine_whole": engine_whole}
    if old is not None:
        jobs["before"] = engine_search(old, "before")
    jobs.update({f"limit_{kr.layout}": limit(kr, f"limit_{kr.layout}") for kr in plain})
    jobs.update({f"limit_spec_{kr.layout}": limit(kr, f"limit_spec_{kr.layout}") for kr in sampled})
    saved_threads = numba.get_num_threads()
    saved_env = os.environ.get(compiled.THREADS_ENV)
    numba.set_num_threads(1)
    integrate._CHOOSER.force = False
    os.environ[compiled.THREADS_ENV] = "1"
    times: dict[str, list[float]] = {key: [] for key in jobs}
    load_before = load_average()
    try:
        for job in jobs.values():
            job()  # warm: kernels loaded, first calls out of the timing
        for i in range(repeats):
            for key in (list(jobs) if i % 2 == 0 else list(jobs)[::-1]):
                started = time.perf_counter()
                jobs[key]()
                times[key].append(time.perf_counter() - started)
    finally:
        numba.set_num_threads(saved_threads)
        integrate._CHOOSER.force = None
        if saved_env is None:
            os.environ.pop(compiled.THREADS_ENV, None)
        else:
            os.environ[compiled.THREADS_ENV] = saved_env
    work = columns * steps

    def best(prefix: str) -> list[float]:
        keys = [f"{prefix}{lay}" for lay in layouts if f"{prefix}{lay}" in times]
        return [min(times[k][i] for k in keys) for i in range(repeats)] if keys else []

    plain_best, spec_best = best("limit_"), best("limit_spec_")

    def of(limit_times: list[float], key: str) -> dict[str, float]:
        return _spread([lt / t for lt, t in zip(limit_times, times[key])])

    search_x, search_run = runs["engine_search"]
    out: dict[str, Any] = {
        "problem": name, "states": problem.n, "columns": columns, "chunk": chunk, "steps": steps, "repeats": repeats,
        "column_steps_per_s": {key: work / float(np.median(ts)) for key, ts in times.items()},
        "column_steps_per_s_spread": {key: _spread([work / t for t in ts]) for key, ts in times.items()},
        "compile_s": {kr.layout: kr.compile_time for kr in plain},
        "search_of_limit": of(plain_best, "engine_search"),
        "search_of_limit_with_spec": of(spec_best, "engine_search") if spec_best else None,
        "whole_of_limit": of(plain_best, "engine_whole"),
        "spec_cost_in_limit": _spread([s / p - 1.0 for s, p in zip(spec_best, plain_best)]) if spec_best else None,
        "running_values_agree": (bool(np.allclose(search_run, runs["limit_spec_" + layouts[0]][1], rtol=1e-9, atol=1e-12, equal_nan=True))
                                 if spec_best else None),
        "limit_max_abs_dx": float(np.max(np.abs(runs["limit_" + layouts[0]][0].x_end - runs["engine_whole"].x_end))),
        "search_equals_whole": bool(np.array_equal(search_x, runs["engine_whole"].x_end)),
        "load_average": f"{load_before}; after: {load_average()}",
        "scope": "1 thread; limit: the fused DP5 + embedded error + hull kernel (bench/kernel.py build), faster layout per repeat, "
                 "on the whole frontier; engine_search: integrate_segments in chunk-column calls with the spec sampled inside",
    }
    if old is not None:
        out["before_of_limit"] = of(plain_best, "before")
        out["before_same_bits"] = bool(np.array_equal(runs["before"][0], search_x) and np.array_equal(runs["before"][1], search_run,
                                                                                                       equal_nan=True))
    return out


def _spread(values: list[float]) -> dict[str, float]:
    from bench.measure import spread

    return spread(values)


def print_search_call(rows: list[dict[str, Any]]) -> None:
    """The measure() table: medians [min-max] over the repeats, with the load average of each problem's block."""
    for r in rows:
        for line in describe(r):
            print(line)


def describe(r: dict[str, Any]) -> list[str]:
    """Lines for one measure() row (bench/run.py prints the same)."""
    from bench.measure import fmt_spread

    rate = r["column_steps_per_s"]
    lines = [f"{r['problem']}: n={r['states']}, {r['columns']:,} cols × {r['steps']} steps, 1 thread, {r['repeats']} interleaved "
             f"repeats [{r['load_average']}]",
             "  Mcol-steps/s (median): " + ", ".join(f"{k} {v / 1e6:.1f}" for k, v in rate.items()),
             f"  as the search calls it ({r['chunk']:,}-col calls, spec inside) / limit without the spec "
             f"{fmt_spread(r['search_of_limit'], 100, 3, '%')}"]
    if r.get("search_of_limit_with_spec"):
        lines.append(f"  as the search calls it / limit sampling the spec too {fmt_spread(r['search_of_limit_with_spec'], 100, 3, '%')}; "
                     f"the spec costs the limit {fmt_spread(r['spec_cost_in_limit'], 100, 2, '%')}; "
                     f"running values agree: {r['running_values_agree']}")
    lines.append(f"  whole frontier in one call, no spec / limit {fmt_spread(r['whole_of_limit'], 100, 3, '%')}; "
                 f"chunked = whole end states: {r['search_equals_whole']}; limit vs engine |Δx| ≤ {r['limit_max_abs_dx']:.1e}")
    if "before_of_limit" in r:
        lines.append(f"  before ({rate['before'] / 1e6:.1f} Mcol-steps/s) / limit without the spec {fmt_spread(r['before_of_limit'], 100, 3, '%')}; "
                     f"before and now the same bits: {r['before_same_bits']}")
    return lines


if __name__ == "__main__":
    import argparse
    import sys
    from pathlib import Path

    sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

    parser = argparse.ArgumentParser(description="The limit kernel's own measurements.")
    parser.add_argument("--search-call", action="store_true", help="engine as the search calls it vs the limit (with and without the spec)")
    parser.add_argument("--repeats", type=int, default=7)
    parser.add_argument("--problems", nargs="*", default=list(SEARCH_STEPS))
    parser.add_argument("--columns", type=int, default=131072)
    parser.add_argument("--before", help="with --search-call: also time the kernel generated by this git revision's compiled.py")
    args = parser.parse_args()
    if args.search_call:
        print_search_call(search_call(tuple(args.problems), columns=args.columns, repeats=args.repeats, before=args.before))
    else:
        for line in serial_after_parallel():
            print(line)
