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


def _step_body(n: int, m: int, n_params: int, ind: str) -> list[str]:
    """One DP5 step on locals x_q, k0_q, err, worst, lo_q, hi_q (inputs u_r already loaded): the engine's step lines."""
    body = compiled.dp5_step_lines(n, m, n_params, ind)
    for q in range(n):
        body += [f"{ind}x_{q} = y_{q}", f"{ind}k0_{q} = k6_{q}", f"{ind}lo_{q} = min(lo_{q}, y_{q})", f"{ind}hi_{q} = max(hi_{q}, y_{q})"]
    return body


def kernel_source(n: int, m: int, n_params: int, layout: str = "lockstep") -> str:
    """``_kernel(...)``, unrolled over states and stages (coefficients with h folded in)."""
    if layout not in LAYOUTS:
        raise ValueError(f"layout must be one of {LAYOUTS}")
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
        store = [f"{i4}X[{q}, c] = x_{q}\n{i4}K0[{q}, c] = k0_{q}\n{i4}LO[{q}, c] = lo_{q}\n{i4}HI[{q}, c] = hi_{q}" for q in range(n)]
        store.append(f"{i4}ERR[c] = err\n{i4}WORST[c] = worst")
        first = [f"            x_{q} = X[{q}, c]" for q in range(n)] + [f"            u_{r} = u[{r}, s + c]" for r in range(m)]
        first += [f"            {first_call}"] + [f"            K0[{q}, c] = k0_{q}" for q in range(n)]
        loop = f"""        X = x0[:, s : s + w].copy()
        K0 = np.empty((n, w))
        ERR = np.zeros(w)
        WORST = np.zeros(w)
        LO = X.copy()
        HI = X.copy()
        for c in range(w):
{nl.join(first)}
        for _ in range(steps):
            for c in range(w):
{nl.join(load)}
{nl.join(_step_body(n, m, n_params, i4))}
{nl.join(store)}
        x_end[:, s : s + w] = X
        err_end[s : s + w] = ERR
        err_max[s : s + w] = WORST
        for q in range(n):
            lo_out[b, q] = LO[q].min()
            hi_out[b, q] = HI[q].max()"""
    else:
        i4 = " " * 16
        init = [f"        lo_{q} = math.inf\n        hi_{q} = -math.inf" for q in range(n)]
        i3 = " " * 12
        load = [f"{i3}x_{q} = x0[{q}, s + c]\n{i3}lo_{q} = min(lo_{q}, x_{q})\n{i3}hi_{q} = max(hi_{q}, x_{q})" for q in range(n)]
        load += [f"            u_{r} = u[{r}, s + c]" for r in range(m)]
        store = [f"            x_end[{q}, s + c] = x_{q}" for q in range(n)]
        final = [f"        lo_out[b, {q}] = lo_{q}\n        hi_out[b, {q}] = hi_{q}" for q in range(n)]
        loop = f"""{nl.join(init)}
        for c in range(w):
{nl.join(load)}
            {first_call}
            err = 0.0
            worst = 0.0
            for _ in range(steps):
{nl.join(_step_body(n, m, n_params, i4))}
{nl.join(store)}
            err_end[s + c] = err
            err_max[s + c] = worst
{nl.join(final)}"""
    return f"""
def _kernel(x0, u, p, ha, hb, he, steps, factor, scale, x_end, err_end, err_max, lo_out, hi_out):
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


def build(dyn: SymbolicDynamics, params: dict[str, float], layout: str = "lockstep") -> Kernel:
    """Generate, exec and njit the rhs and the kernel; a first tiny call compiles them."""
    import numba

    compiled.configure_llvm()

    n, m, n_params = len(dyn.states), len(dyn.inputs), len(dyn.params)
    rhs_text, kernel_text = rhs_source(dyn), kernel_source(n, m, n_params, layout)
    namespace: dict[str, Any] = {"np": np, "numba": numba, "math": math}
    exec(compile(rhs_text, "<bench rhs>", "exec"), namespace)
    namespace["_rhs"] = numba.njit(inline="always")(namespace["_rhs"])
    exec(compile(kernel_text, f"<bench kernel {layout}>", "exec"), namespace)
    kernel = numba.njit(parallel=True)(namespace["_kernel"])
    pvals = np.array([float(params[str(s)]) for s in dyn.params] or [0.0])

    def run(x0: np.ndarray, u: np.ndarray, dt: float, steps: int, growth: float, inv_tx: np.ndarray) -> SegmentResult:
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
        kernel(x0, u, pvals, ha, hb, he, steps, float(np.exp(growth * h)), scale, x_end, err_end, err_max, lo, hi)
        return SegmentResult(x_end, err_end, err_max, lo.min(axis=0), hi.max(axis=0))

    started = time.perf_counter()
    run(np.zeros((n, 2)), np.zeros((m, 2)), 1.0, 1, 0.0, np.ones(n))
    return Kernel(layout, run, time.perf_counter() - started, rhs_text + kernel_text)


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
rate = lambda ts: 12288 * steps / st.median(ts) / 1e6
print(f"{{rate(after_par):.1f}} {{rate(after_ser):.1f}} {{os.getloadavg()[0]:.1f}}")
"""


def serial_after_parallel(repeats: int = 21, rounds: int = 2) -> list[str]:
    """Settle the 'serial batch right after a parallel one is slower' question (quadrotor6, spec inside).

    Fresh processes alternate libgomp's default spin with the engine's GOMP_SPINCOUNT=0 (compiled.py);
    each times a 12k-column serial batch right after a parallel 3k one and right after a serial 3k one,
    interleaved, median of ``repeats`` (Mcol-steps/s).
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
                       f"(median of {repeats}; load average {load})")
    return out


if __name__ == "__main__":
    for line in serial_after_parallel():
        print(line)
