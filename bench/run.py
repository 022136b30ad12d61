"""The benchmark suite (``make bench``): prints tables and writes bench/results.json.

Sections:

1. ``paper``     the four paper problems (and lane-keeping) at the engine's own dispersions for
                 their default ε.
2. ``scaling``   three series: horizon K, smaller ε, and frontier size of a 6-state system. Each
                 series gets a fitted growth rate.
3. ``baseline``  the same tree search as scipy ``solve_ivp`` calls in a Python loop, on the same
                 sample sets, timed side by side with the engine in this process.
4. ``limit``     a fused numba DP5 kernel on ≥ 100k-column frontiers, which is what the engine's
                 integration could reach, against the engine's own compiled kernel (whole batch, and
                 as the search calls it: 32k-column chunks, spec sampled inside) and its numpy path.
                 the before/after of the buffer rewrite of the numpy integrate_segments is also timed here.
5. ``node_latency``  bench/node_latency*.json, if bench/node_latency.py has written one.

``--quick`` runs the smallest sizes (the smoke test uses it). Timings are wall clock, taken
while whatever else the machine runs keeps running. Engine rows that take under 1 s are
best of 2 (one run with --quick). The limit rows are best of 3, interleaved so that load
hits every implementation alike. The engine's kernels are loaded before any row is timed
(``prewarm``: a warm process, as the node's worker is after its first run); first runs of a
fresh process, cold and with the disk caches, are timed in subprocesses, and so is the compile
time of a kernel (cold, then warm). Kernels are timed with 1 thread and with every numba thread.
bench/README.md has the tables and what they mean.
"""

from __future__ import annotations

import argparse
import contextlib
import json
import math
import os
import platform
import shutil
import subprocess
import sys
import tempfile
import time
from collections.abc import Callable, Iterator, Sequence
from pathlib import Path
from typing import Any

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

import numpy as np
import scipy
import sympy

from bench import baseline, cases
from bench.legacy_integrate import integrate_segments_before
from bench.measure import RSS_SOURCE, Meter, fmt_spread, load_average, peak_rss_mb, reset_peak, spread
from rc_verifier.core import compiled, integrate
from rc_verifier.core.problem import Problem
from rc_verifier.core.registry import get_problem
from rc_verifier.core.result import VerificationResult
from rc_verifier.core.sampling import grid
from rc_verifier.core.verify import prepare, verify

HERE = Path(__file__).resolve().parent
#: columns per integrate_segments call in the search: chunks of 32768 // M nodes × M inputs
SEARCH_CHUNK = 32768
MIN_FIT_WALL = 0.1  # s: growth fits use only rows at least this long (if three are)
THROUGHPUT_NOTE = "explicit α (throughput row): the RC inequality need not hold, so the verdict may be inconclusive"

FULL: dict[str, Any] = {
    "horizon_inputs": 6,
    "horizons": (7, 8, 9),
    "eps_horizon": 2,
    "eps_values": (0.05, 0.025, 0.0125, 0.00625),
    "quad_counts": (3, 4, 5, 6),
    "paper3_alpha_u": 4.5e-4,  # input grid 2×3 under the engine's transformation: 9330 segments
    "baseline_eps": 0.05,  # the first row of the ε series
    "baseline_quad": 3,  # the first row of the 6-state series
    "limit_columns": 262144,
    "limit_problems": ("lane-keeping", "paper-3", "quadrotor6"),
    "layouts": ("lockstep", "serial"),
    "limit_repeats": 7,  # the engine against the limit (bench/kernel.measure): median [min-max] per repeat
    "limit_other_repeats": 3,  # numpy path, its before/after, 2 threads: best of these
    "e2e": (8, 6),
    "runs": 3,
    "engine_threads": (1, 2),
    "fresh_process": True,
    "cold_repeats": 3,
    "compile_probe": True,
}
QUICK: dict[str, Any] = {
    "horizon_inputs": 6,
    "horizons": (2, 3, 4),
    "eps_horizon": 2,
    "eps_values": (0.2, 0.1, 0.05),
    "quad_counts": (1, 2, 3),
    "paper3_alpha_u": 8.6e-4,  # input grid 1×2: 62 segments
    "baseline_eps": 0.2,
    "baseline_quad": 1,
    "limit_columns": 16384,
    "limit_problems": ("lane-keeping",),
    "layouts": ("serial",),
    "limit_repeats": 1,
    "limit_other_repeats": 1,
    "e2e": (3, 6),
    "runs": 1,
    "engine_threads": (1,),
    "fresh_process": False,
    "cold_repeats": 1,
    "compile_probe": False,
}


# ---------------------------------------------------------------------------- engine rows



def _finite_or_none(value: object) -> float | None:
    """A JSON-able number: None for what is missing or not finite."""
    try:
        number = float(value)  # type: ignore[arg-type]
    except (TypeError, ValueError):
        return None
    return number if math.isfinite(number) else None


def _counts(r: VerificationResult) -> tuple[int, int, int]:
    c = r.counts
    return int(c.get("segments", 0) or 0), int(c.get("probe_segments", 0) or 0), int(c.get("rk_steps", 0) or 0)


#: rows that take under a second run this many times; the median run is reported, with min and max
RUNS = {"max": 3}


def engine_row(section: str, label: str, problem: Problem, size: float | None = None, note: str = "", **kwargs: Any) -> dict[str, Any]:
    """One table row: see run_engine."""
    return run_engine(section, label, problem, size, note, **kwargs)[0]


def run_engine(
    section: str, label: str, problem: Problem, size: float | None = None, note: str = "", **kwargs: Any
) -> tuple[dict[str, Any], VerificationResult]:
    """verify() RUNS times (once if it took > 1 s): the median run, with min and max wall, peak RSS and the meter's counts."""
    reset_peak()
    done: list[tuple[VerificationResult, Meter]] = []
    while len(done) < RUNS["max"]:
        with Meter() as meter:
            r = verify(problem, **kwargs)
        done.append((r, meter))
        if r.wall_time > 1.0:
            break
    runs = len(done)
    walls = [d[0].wall_time for d in done]
    r, meter = sorted(done, key=lambda d: d[0].wall_time)[(runs - 1) // 2]
    segs, probe, rk = _counts(r)
    total = segs + probe
    notes = [note] if note else []
    if meter.columns != total:
        notes.append(f"{meter.columns} columns integrated over all passes (verify refined the RK steps)")
    wall = r.wall_time
    row = {
        "section": section,
        "label": label,
        "problem": r.problem,
        "size": size,
        "eps": r.eps,
        "alpha_x": r.alpha_x,
        "alpha_u": r.alpha_u,
        "mode": r.mode,
        "verdict": r.verdict.value,
        "robustness": None if not math.isfinite(r.robustness) else r.robustness,
        # the least explored chain's g (what a baseline re-running the same chains measures); for a verified
        # run ``robustness`` is the proven lower bound of g instead
        "least_chain_g": _finite_or_none(r.counts.get("least_chain_g", r.robustness)),
        "segments": segs,
        "probe_segments": probe,
        "segments_total": total,
        "rk_steps": rk,
        "steps_per_segment": r.margin.substeps if r.margin else None,
        "initial_samples": r.counts.get("initial_samples"),
        "input_samples": r.counts.get("input_samples"),
        "integrated_columns": meter.columns,
        "integrated_column_steps": meter.column_steps,
        "integrate_s": meter.seconds,
        "wall_s": wall,
        "wall_runs_s": walls,
        "wall_spread": f"{min(walls):.3f}–{max(walls):.3f}" if runs > 1 else "-",
        "segments_per_s": meter.columns / wall if wall > 0 else None,  # every pass verify() made
        "column_steps_per_s": meter.column_steps / wall if wall > 0 else None,
        "peak_rss_mb": peak_rss_mb(),
        "runs": runs,
        "note": "; ".join(notes),
    }
    return row, r


def prewarm(problems: Sequence[tuple[str, Problem]], parallel: bool) -> list[dict[str, Any]]:
    """Compile or load the engine's kernels before any row is timed (as a long-lived node would).

    Rows then show the engine in a warm process; what getting the kernels cost (cold compile or
    warm load from the disk cache) is reported here, and in fresh processes by compile_probe().
    """
    out = []
    for label, problem in problems:
        for key, variant, seconds, warm in compiled.preload(problem.dynamics, problem.spec, parallel=parallel):  # type: ignore[arg-type]
            out.append({"problem": label, "key": key, "variant": variant, "seconds": seconds, "warm": warm})
    return out


def _fresh(code: str, env: dict[str, str], timeout: float = 300) -> dict[str, Any]:
    """Run ``code`` (which prints one JSON line last) in a new interpreter: nothing loaded or memoised."""
    full = dict(os.environ, PYTHONPATH=str(HERE.parent), **env)
    proc = subprocess.run([sys.executable, "-c", code], env=full, capture_output=True, text=True, timeout=timeout, check=False)
    if proc.returncode != 0:
        return {"error": proc.stderr[-500:]}
    return json.loads(proc.stdout.strip().splitlines()[-1])


_FIRST_RUN = """
import json, time
t = time.perf_counter()
from bench import cases
from rc_verifier.core.registry import get_problem
from rc_verifier.core.verify import verify
problem = {problem}
t1 = time.perf_counter()
r = verify(problem, **{kwargs})
t2 = time.perf_counter()
# wall_s: the whole verify() call as the caller sees it (a method's own modules imported on first use included)
print(json.dumps({{"wall_s": t2 - t1, "engine_wall_s": r.wall_time, "import_s": t1 - t, "verdict": r.verdict.value,
                  "method": r.method, "segments": r.counts.get("segments")}}))
"""


def first_run(problem: str, kwargs: dict[str, Any], cold: bool) -> dict[str, Any]:
    """verify() as the first run of a new process; cold: with empty caches (no transform, no kernel)."""
    folder = tempfile.mkdtemp(prefix="rcv-cold-") if cold else None
    env = {"RC_VERIFIER_TRANSFORM_CACHE": "0", "RC_VERIFIER_CACHE_DIR": folder} if folder else {}
    try:
        return _fresh(_FIRST_RUN.format(problem=problem, kwargs=repr(kwargs)), env)
    finally:
        if folder:
            shutil.rmtree(folder, ignore_errors=True)


_COMPILE = """
import json, os, time
from bench import cases
from rc_verifier.core import compiled
from rc_verifier.core.registry import get_problem
problem = {problem}
t = time.perf_counter()
log = compiled.preload(problem.dynamics, problem.spec, parallel={parallel})
print(json.dumps({{"total_s": time.perf_counter() - t, "log": log, "errors": compiled.ERRORS}}))
"""


def compile_probe(problem: str, parallel: bool) -> dict[str, Any]:
    """Cold then warm: the same kernels compiled into an empty cache, then loaded from it by a second process."""
    folder = tempfile.mkdtemp(prefix="rcv-jit-")
    runs = [_fresh(_COMPILE.format(problem=problem, parallel=parallel), {"RC_VERIFIER_CACHE_DIR": folder}) for _ in range(2)]
    shutil.rmtree(folder, ignore_errors=True)
    return {"problem": problem, "cold": runs[0], "warm": runs[1]}


def paper_rows() -> list[dict[str, Any]]:
    """Section 1: each built-in paper problem at its default ε, dispersions chosen by the engine."""
    rows = []
    for name in ("paper-1", "paper-2", "paper-3", "paper-4", "lane-keeping"):
        note = "" if name.startswith("paper") else "built-in example (not from the paper)"
        row = engine_row("paper", name, get_problem(name), note=note)
        if FRESH["on"]:
            colds = [first_run(f"get_problem({name!r})", {}, True) for _ in range(FRESH["cold_repeats"])]
            row["first_run_cold_runs"] = colds
            row["first_run_cold_spread"] = spread([c.get("wall_s") for c in colds])
            row["first_run_cold"] = colds[0]
            row["first_run_cold_s"] = row["first_run_cold_spread"]["median"]
            row["first_run_warm_cache"] = first_run(f"get_problem({name!r})", {}, False)
            row["first_run_warm_cache_s"] = row["first_run_warm_cache"].get("wall_s")
        rows.append(row)
    return rows


#: whether rows also time a first run in a fresh process, and how many cold ones (set from the configuration)
FRESH: dict[str, Any] = {"on": True, "cold_repeats": 3}
#: the cold first run each paper problem must stay under (issue 16), as a median over fresh processes
COLD_FIRST_RUN_TARGET_S = 0.2


@contextlib.contextmanager
def _kernel_env(kernel: str) -> Iterator[None]:
    """Run the block with RC_VERIFIER_KERNEL set (numpy | numba | auto)."""
    saved = os.environ.get(compiled.KERNEL_ENV)
    os.environ[compiled.KERNEL_ENV] = kernel
    try:
        yield
    finally:
        if saved is None:
            os.environ.pop(compiled.KERNEL_ENV, None)
        else:
            os.environ[compiled.KERNEL_ENV] = saved


def fit(xs: Sequence[float], ys: Sequence[float], loglog: bool) -> float:
    """Least-squares slope of log y against log x (power law) or against x (exponential)."""
    x = np.log(np.asarray(xs, dtype=float)) if loglog else np.asarray(xs, dtype=float)
    y = np.log(np.maximum(np.asarray(ys, dtype=float), 1e-12))
    return float(np.polyfit(x, y, 1)[0])


def scaling_rows(cfg: dict[str, Any]) -> tuple[list[dict[str, Any]], list[dict[str, Any]]]:
    """Section 2: the three series and their fitted growth."""
    rows: list[dict[str, Any]] = []
    m = cfg["horizon_inputs"]
    au = cases.alpha_for_count(0.6, m)
    for k in cfg["horizons"]:
        rows.append(engine_row("scaling:horizon", f"lin2 K={k}, M={m}", cases.lin2(k), size=k, note=THROUGHPUT_NOTE,
                               alpha_u=au, transform="identity"))
    kh = cfg["eps_horizon"]
    problem = cases.lin2(kh)
    for eps in cfg["eps_values"]:
        rows.append(engine_row("scaling:eps", f"lin2 K={kh}, ε={eps:g}", problem, size=eps, eps=eps,
                               note="dispersions and RK steps chosen by the engine for this ε"))
    quad = cases.quadrotor()
    for c in cfg["quad_counts"]:
        rows.append(engine_row("scaling:dim6", f"quadrotor6 {c}^6 initial samples", quad, size=float(c**6), note=THROUGHPUT_NOTE,
                               alpha_x=cases.alpha_for_count(0.1, c), alpha_u=cases.alpha_for_count(0.4, 2), transform="identity"))
    fits = []
    for series, loglog, what in (
        ("scaling:horizon", False, "horizon K (tree, fixed M inputs)"),
        ("scaling:eps", True, "ε (engine-chosen dispersions)"),
        ("scaling:dim6", True, "initial samples S of a 6-state system"),
    ):
        sel = [r for r in rows if r["section"] == series]
        timed = [r for r in sel if r["wall_s"] >= MIN_FIT_WALL]
        sel = timed if len(timed) >= 3 else sel  # fixed costs (prepare, compilation) dominate shorter runs
        sizes = [r["size"] for r in sel]
        seg = fit(sizes, [r["segments_total"] for r in sel], loglog)
        wall = fit(sizes, [r["wall_s"] for r in sel], loglog)
        steps = fit(sizes, [r["rk_steps"] for r in sel], loglog)
        fits.append({"series": series, "axis": what, "model": "log-log (power law)" if loglog else "log-linear (exponential)",
                     "sizes": sizes, "segments_slope": seg, "rk_steps_slope": steps, "wall_slope": wall})
    return rows, fits


def describe_fit(f: dict[str, Any]) -> str:
    if f["model"].startswith("log-linear"):
        parts = [f"{name} ×{math.exp(f[key]):.3g} per +1" for name, key in
                 (("segments", "segments_slope"), ("RK steps", "rk_steps_slope"), ("wall", "wall_slope"))]
        return f"{f['axis']}: " + ", ".join(parts) + f" (exponents {f['segments_slope']:.3f}, {f['rk_steps_slope']:.3f}, {f['wall_slope']:.3f})"
    parts = [f"{name} ∝ x^{f[key]:.2f}" for name, key in (("segments", "segments_slope"), ("RK steps", "rk_steps_slope"), ("wall", "wall_slope"))]
    return f"{f['axis']}: " + ", ".join(parts)


# ---------------------------------------------------------------------------- baseline


def baseline_rows(cfg: dict[str, Any]) -> list[dict[str, Any]]:
    """Section 3: engine and solve_ivp loop on the same sample sets, same process, side by side."""
    kh, eps, c = cfg["eps_horizon"], cfg["baseline_eps"], cfg["baseline_quad"]
    jobs: list[tuple[str, str, dict[str, Any], str]] = [
        ("paper-3, tree, finer α_u", "get_problem('paper-3')", {"search": "tree", "alpha_u": cfg["paper3_alpha_u"]},
         "explicit finer α_u at the default ε (RC holds: a verified run)"),
        (f"lin2 K={kh}, ε={eps:g}", f"cases.lin2({kh})", {"eps": eps}, "scaling:eps row, the engine's dispersions"),
        (f"quadrotor6 {c}^6 initial samples", "cases.quadrotor()",
         {"alpha_x": cases.alpha_for_count(0.1, c), "alpha_u": cases.alpha_for_count(0.4, 2), "transform": "identity"},
         "scaling:dim6 row; " + THROUGHPUT_NOTE),
    ]
    out = []
    for label, expr, kwargs, note in jobs:
        problem = eval(expr, {"get_problem": get_problem, "cases": cases})  # our own literal expressions above
        row, r = run_engine("baseline", label, problem, note=note, **kwargs)
        with _kernel_env("numpy"):
            row_numpy, _ = run_engine("baseline", label, problem, note=note, **kwargs)
        cold = first_run(expr, kwargs, cold=True) if FRESH["on"] else {}
        warm_cache = first_run(expr, kwargs, cold=False) if FRESH["on"] else {}
        # the sample sets the engine used, rebuilt from its counts
        init_points = grid(problem.initial_box, r.counts["initial_samples_per_axis"])
        input_points = grid(problem.input_box, r.counts["input_samples_per_axis"]) if problem.m else np.zeros((0, 1))
        states = problem.dynamics.states  # type: ignore[attr-defined]
        predicates = [a.predicate.compile(states) for a in problem.spec.atoms]
        rc_holds = (r.lam * r.alpha_x if r.alpha_x > 0 else 0.0) + (r.gamma * r.alpha_u if r.alpha_u > 0 else 0.0) < r.sigma
        steps = int(r.margin.substeps) if r.margin else 8
        for method, tol, desc in (
            ("DOP853", None, "DOP853 rtol=1e-10 atol=1e-12"),
            ("RK45", {}, "RK45 default tolerances (rtol=1e-3 atol=1e-6)"),
        ):
            reset_peak()
            b = baseline.tree_search(problem, predicates, init_points, input_points, steps, r.eps, rc_holds, method, tol)
            rss = peak_rss_mb()
            b_sps = b.segments / b.wall_time
            out.append({
                "label": label,
                "problem": r.problem,
                "baseline": desc,
                "segments_engine": row["segments"],
                "probe_segments_engine": row["probe_segments"],
                "segments_baseline": b.segments,
                "segments_match": b.segments == row["segments"],
                "verdict_engine": row["verdict"],
                "verdict_baseline": b.verdict,
                "verdict_match": b.verdict == row["verdict"],
                "robustness_engine": row["least_chain_g"],
                "robustness_baseline": b.min_g,
                "robustness_diff": abs(b.min_g - row["least_chain_g"]) if row["least_chain_g"] is not None else None,
                "steps_per_segment": steps,
                "baseline_rhs_evals_per_segment": b.rhs_evals / max(1, b.segments),
                "wall_engine_s": row["wall_s"],
                "wall_baseline_s": b.wall_time,
                "segments_per_s_engine": row["segments_per_s"],
                "segments_per_s_baseline": b_sps,
                "speedup": row["segments_per_s"] / b_sps,
                "speedup_search_only": (row["integrated_columns"] / row["integrate_s"]) / b_sps,
                "wall_engine_numpy_s": row_numpy["wall_s"],
                "speedup_time": b.wall_time / row["wall_s"],
                "speedup_numpy_kernel": row_numpy["segments_per_s"] / b_sps,
                "wall_first_run_cold_s": cold.get("wall_s"),
                "speedup_first_run_cold": (b.wall_time / cold["wall_s"]) if cold.get("wall_s") else None,
                "wall_first_run_warm_cache_s": warm_cache.get("wall_s"),
                "speedup_first_run_warm_cache": (b.wall_time / warm_cache["wall_s"]) if warm_cache.get("wall_s") else None,
                "peak_rss_mb_engine": row["peak_rss_mb"],
                "peak_rss_mb_baseline": rss,
                "engine_row": row,
                "note": note,
            })
    return out


# ---------------------------------------------------------------------------- limit and the buffer rewrite


def _frontier(problem: Problem, count: int, seed: int = 0) -> tuple[np.ndarray, np.ndarray]:
    """count columns around the middle of the state box, inputs uniform over U."""
    rng = np.random.default_rng(seed)
    lo, hi = problem.state_box.lower, problem.state_box.upper
    x0 = lo[:, None] + (hi - lo)[:, None] * (0.45 + 0.1 * rng.random((problem.n, count)))
    u = problem.input_box.lower[:, None] + problem.input_box.widths[:, None] * rng.random((problem.m, count))
    return x0, u


def _best(fn: Callable[[], Any], repeats: int) -> tuple[float, Any]:
    best, out = math.inf, None
    for _ in range(repeats):
        started = time.perf_counter()
        out = fn()
        best = min(best, time.perf_counter() - started)
    return best, out


def limit_rows(cfg: dict[str, Any], steps_of: dict[str, int]) -> tuple[list[dict[str, Any]], list[dict[str, Any]], str | None]:
    """Section 4: engine (after/before the buffer rewrite) vs the compiled kernel on the same large batch."""
    try:
        import numba  # noqa: F401  (the optional `bench` extra)
    except ImportError as exc:
        return [], [], f"limit skipped: {exc} (pip install 'numba>=0.59,<1')"
    rows, task_b = [], []
    for name in cfg["limit_problems"]:
        row, before_after = _limit_one(name, cfg, steps_of.get(name, 16))
        rows.append(row)
        task_b.append(before_after)
    return rows, task_b, None


def _limit_one(name: str, cfg: dict[str, Any], steps: int) -> tuple[dict[str, Any], dict[str, Any]]:
    """One problem's frontier: the engine against the limit (bench/kernel.measure), then the numpy and 2-thread rows.

    The 1-thread fractions, the headline, come from ``kernel.measure``, the code behind ``python bench/kernel.py
    --search-call`` (one definition of the limit: the fused DP5 + error + hull kernel; with and without the spec
    sampled at every step), ``limit_repeats`` interleaved repeats, median [min-max] per repeat. The numpy
    path, its before/after and the 2-thread variants are timed after it, interleaved among themselves, best of
    ``limit_other_repeats``.
    """
    import numba

    from bench import kernel

    problem = cases.quadrotor() if name == "quadrotor6" else get_problem(name)
    prep = prepare(problem, transform="identity" if name == "quadrotor6" else "auto")
    f = problem.dynamics.batch(problem.params)
    count = cfg["limit_columns"]
    threads = numba.config.NUMBA_NUM_THREADS
    growth, inv_tx = prep.constants.growth, 1.0 / prep.transform.tx
    built: dict[str, Any] = {}
    measured = kernel.measure(name, count, cfg["limit_repeats"], steps, layouts=cfg["layouts"], chunk=min(count, SEARCH_CHUNK), built=built)
    x0, u = kernel.frontier(problem, count)
    args = (f, x0, u, problem.dt, steps, growth, inv_tx)
    kernels = [built[layout] for layout in cfg["layouts"]]

    def hook(_x: np.ndarray, _t: float) -> None:
        return None

    def run_kernel(kr: Any, t: int) -> Any:
        numba.set_num_threads(t)
        return kr.run(*args[1:])

    chunk = min(count, SEARCH_CHUNK)
    chunk_args = (f, x0[:, :chunk], u[:, :chunk], problem.dt, steps, growth, inv_tx, hook)
    spec = compiled.spec_code(problem.spec)

    def numba_job(threads: int, sampled: bool, width: int) -> Any:
        """The engine's compiled path; sampled: as the search calls it (spec inside, 32k-column chunks)."""
        integrate._CHOOSER.force = threads > 1
        os.environ[compiled.THREADS_ENV] = str(threads)
        try:
            res = None
            for s0 in range(0, count, width):
                part = (f, x0[:, s0 : s0 + width], u[:, s0 : s0 + width], problem.dt, steps, growth, inv_tx)
                if sampled and spec is not None:
                    sampler = integrate.SpecSampler(spec, problem.spec.initial_running(part[1].shape[1]), 0.0, True)
                    res = integrate.integrate_segments(*part, hook, sampler=sampler, kernel="numba")
                else:
                    res = integrate.integrate_segments(*part, kernel="numba")
            return res
        finally:
            integrate._CHOOSER.force = None
            os.environ.pop(compiled.THREADS_ENV, None)

    jobs: dict[str, Callable[[], Any]] = {
        "engine_chunk_hook": lambda: integrate.integrate_segments(*chunk_args, kernel="numpy"),
        "engine_before_chunk_hook": lambda: integrate_segments_before(*chunk_args),
        "engine": lambda: integrate.integrate_segments(*args, kernel="numpy"),
        "engine_before": lambda: integrate_segments_before(*args),
        "engine_hook": lambda: integrate.integrate_segments(*args, hook, kernel="numpy"),
        "engine_before_hook": lambda: integrate_segments_before(*args, hook),
        "compiled_1t_check": lambda: numba_job(1, False, count),
        "kernel_1t_check": lambda: run_kernel(kernels[0], 1),
    }
    if threads > 1:
        for t in cfg["engine_threads"]:
            if t > 1:
                jobs[f"compiled_{t}t"] = lambda t=t: numba_job(t, False, count)
                jobs[f"compiled_search_{t}t"] = lambda t=t: numba_job(t, True, chunk)
        for kr in kernels:
            jobs[f"kernel_{kr.layout}_{threads}t"] = lambda kr=kr: run_kernel(kr, threads)
    timings: dict[str, float] = {}
    results: dict[str, Any] = {}
    for _ in range(cfg["limit_other_repeats"]):  # interleaved, so load on the machine hits all alike
        for key, job in jobs.items():
            elapsed, results[key] = _best(job, 1)
            timings[key] = min(timings.get(key, math.inf), elapsed)
    numba.set_num_threads(threads)
    cs = {key: (chunk if "chunk_hook" in key else count) * steps / t for key, t in timings.items() if not key.endswith("_check")}
    m_rate = measured["column_steps_per_s"]  # medians over limit_repeats
    cs["compiled_1t"], cs["compiled_search_1t"] = m_rate["engine_whole"], m_rate["engine_search"]
    cs.update({f"kernel_{lay}_1t": m_rate[f"limit_{lay}"] for lay in cfg["layouts"]})
    cs.update({f"kernel_spec_{lay}_1t": m_rate[f"limit_spec_{lay}"] for lay in cfg["layouts"] if f"limit_spec_{lay}" in m_rate})
    ref, before = results["engine"], results["engine_before"]
    bitwise = all(np.array_equal(getattr(ref, a), getattr(before, a)) for a in ("x_end", "err_end", "err_max", "lo", "hi"))
    k1 = {key: v for key, v in cs.items() if key.startswith("kernel_") and key.endswith("_1t") and "spec" not in key}
    kall = {key: v for key, v in cs.items() if key.startswith("kernel_") and "spec" not in key}
    best1 = max(k1, key=lambda key: k1[key])
    best_all = max(kall, key=lambda key: kall[key])
    kres, cres = results["kernel_1t_check"], results["compiled_1t_check"]
    row = {
        "problem": name,
        "states": problem.n,
        "columns": count,
        "steps": steps,
        "column_steps_per_s": cs,
        "compile_s": {kr.layout: kr.compile_time for kr in kernels},
        "best_kernel_1thread": best1,
        "best_kernel": best_all,
        "threads_available": threads,
        "repeats": cfg["limit_repeats"],
        "chunk": chunk,
        # the headline (kernel.measure): the engine as the search calls it, per repeat, against the limit without the
        # spec and against the limit sampling the spec too; and the whole frontier in one call, no spec
        "fraction_search_1thread": measured["search_of_limit"]["median"],
        "fraction_search_1thread_spread": measured["search_of_limit"],
        "fraction_search_1thread_with_spec_spread": measured["search_of_limit_with_spec"],
        "spec_cost_in_limit_spread": measured["spec_cost_in_limit"],
        "fraction_of_limit_1thread": measured["whole_of_limit"]["median"],
        "fraction_of_limit_1thread_spread": measured["whole_of_limit"],
        "running_values_agree": measured["running_values_agree"],
        "search_equals_whole": measured["search_equals_whole"],
        "limit_max_abs_dx": measured["limit_max_abs_dx"],
        "load_average": measured["load_average"],
        "fraction_of_limit": max(v for k, v in cs.items() if k.startswith("compiled_") and "search" not in k) / kall[best_all],
        "fraction_numpy_1thread": cs["engine"] / k1[best1],
        "fraction_before_1thread": cs["engine_before"] / k1[best1],
        "compiled_max_abs_dx": float(np.max(np.abs(cres.x_end - ref.x_end))),
        "compiled_bitwise_equal": all(np.array_equal(getattr(cres, a), getattr(ref, a)) for a in ("x_end", "err_end", "err_max", "lo", "hi")),
        "kernel_max_abs_dx": float(np.max(np.abs(kres.x_end - ref.x_end))),
        "kernel_max_rel_derr": float(np.max(np.abs(kres.err_end - ref.err_end) / np.maximum(ref.err_end, 1e-300))),
        # the kernel's rhs is sympy's pycode, the engine's lambdify: states may differ by an ulp, so may the hull
        "kernel_hull_max_diff": float(max(np.max(np.abs(kres.lo - ref.lo)), np.max(np.abs(kres.hi - ref.hi)))),
        "kernel_scope": "DP5 stages, embedded error estimate with e^{Lh} propagation, min/max hull; kernel_spec_*: the same sampling "
                        "the spec after every step; no hook, no search",
        "compiled_scope": "compiled_*: the engine's kernel (rc_verifier/core/compiled.py) on the whole batch, no spec; "
                          "compiled_search_*: as the search calls it, 32k-column integrate_segments calls with the spec sampled at every step",
    }
    before_after = {
        "problem": name,
        "columns": count,
        "steps": steps,
        "before_s": timings["engine_before"],
        "after_s": timings["engine"],
        "speedup": timings["engine_before"] / timings["engine"],
        "before_hook_s": timings["engine_before_hook"],
        "after_hook_s": timings["engine_hook"],
        "speedup_hook": timings["engine_before_hook"] / timings["engine_hook"],
        "search_chunk_columns": chunk,
        "before_chunk_hook_s": timings["engine_before_chunk_hook"],
        "after_chunk_hook_s": timings["engine_chunk_hook"],
        "speedup_chunk_hook": timings["engine_before_chunk_hook"] / timings["engine_chunk_hook"],
        "bitwise_equal": bitwise,
    }
    return row, before_after


def end_to_end_before_after(cfg: dict[str, Any]) -> dict[str, Any]:
    """The buffer rewrite on a whole verify(): the same search with the old and the new integrate_segments."""
    k, m = cfg["e2e"]
    problem = cases.lin2(k)
    kwargs = {"alpha_u": cases.alpha_for_count(0.6, m), "transform": "identity"}
    best: dict[str, float] = {}
    results: dict[str, VerificationResult] = {}
    for _ in range(2):
        for key, impl in (("before", integrate_segments_before), ("after", None)):
            with Meter(impl):
                r = verify(problem, **kwargs)
            results[key] = r
            best[key] = min(best.get(key, math.inf), r.wall_time)
    b, a = results["before"], results["after"]
    return {
        "problem": f"lin2 K={k}, M={m}",
        "segments": _counts(a)[0] + _counts(a)[1],
        "before_s": best["before"],
        "after_s": best["after"],
        "speedup": best["before"] / best["after"],
        "same_result": bool(b.counts == a.counts and b.robustness == a.robustness and b.verdict == a.verdict),
    }


# ---------------------------------------------------------------------------- output


def _fmt(value: Any, spec: str) -> str:
    if value is None or (isinstance(value, float) and not math.isfinite(value)):
        return "-"
    if spec == "g":
        return f"{value:.3g}"
    if spec == "i":
        return f"{int(value):,}"
    if spec == "f2":
        return f"{value:.2f}"
    if spec == "f3":
        return f"{value:.3f}"
    if spec == "e":
        return f"{value:.2e}"
    return str(value)


def table(rows: list[dict[str, Any]], columns: list[tuple[str, str, str]]) -> str:
    """Plain fixed-width table: (header, key, format) per column."""
    cells = [[h for h, _, _ in columns]] + [[_fmt(r.get(k), spec) for _, k, spec in columns] for r in rows]
    widths = [max(len(row[i]) for row in cells) for i in range(len(columns))]
    lines = ["  ".join(c.ljust(w) if i < 2 else c.rjust(w) for i, (c, w) in enumerate(zip(row, widths))) for row in cells]
    lines.insert(1, "  ".join("-" * w for w in widths))
    return "\n".join(lines)


ENGINE_COLUMNS = [
    ("section", "section", "s"), ("problem", "label", "s"), ("ε", "eps", "g"), ("α_x", "alpha_x", "g"), ("α_u", "alpha_u", "g"),
    ("mode", "mode", "s"), ("verdict", "verdict", "s"), ("segments", "segments_total", "i"), ("(probe)", "probe_segments", "i"),
    ("all passes", "integrated_columns", "i"),
    ("RK steps", "rk_steps", "i"), ("wall s (median)", "wall_s", "f3"), ("[min–max]", "wall_spread", "s"),
    ("seg/s", "segments_per_s", "i"), ("col-steps/s", "column_steps_per_s", "e"),
    ("peak RSS MB", "peak_rss_mb", "f2"), ("1st run cold s (median)", "first_run_cold_s", "f3"), ("1st run cached s", "first_run_warm_cache_s", "f3"),
]
BASELINE_COLUMNS = [
    ("search", "label", "s"), ("baseline", "baseline", "s"), ("segments eng/base", "segs", "s"), ("verdict eng/base", "verdicts", "s"),
    ("|Δ robustness|", "robustness_diff", "e"), ("eng s", "wall_engine_s", "f3"), ("base s", "wall_baseline_s", "f3"),
    ("eng seg/s", "segments_per_s_engine", "i"), ("base seg/s", "segments_per_s_baseline", "i"), ("speed-up", "speedup", "f2"),
    ("(time)", "speedup_time", "f2"),
    ("(search only)", "speedup_search_only", "f2"), ("(numpy kernel)", "speedup_numpy_kernel", "f2"),
    ("(1st run, cold)", "speedup_first_run_cold", "f2"), ("(1st run, disk cache)", "speedup_first_run_warm_cache", "f2"),
    ("RSS eng/base MB", "rss", "s"),
]


def print_limit(cfg: dict[str, Any], limit: list[dict[str, Any]], skipped: str | None) -> None:
    """Section 4's lines: bench/kernel.describe for the 1-thread fractions, then the 2-thread and numpy rates."""
    from bench import kernel

    print(f"\nLimit: the engine's integrate_segments against the limit, a fused numba DP5 + error + hull kernel, on the same frontier "
          f"(bench/kernel.measure, {cfg['limit_repeats']} interleaved repeats, 1 thread; fractions: median [min–max] per repeat; "
          f"2-thread and numpy rates: best of {cfg['limit_other_repeats']}) [{load_average()}]")
    if skipped:
        print("  " + skipped)
    for r in limit:
        cs = r["column_steps_per_s"]
        for line in kernel.describe({**r, "search_of_limit": r["fraction_search_1thread_spread"],
                                     "search_of_limit_with_spec": r["fraction_search_1thread_with_spec_spread"],
                                     "spec_cost_in_limit": r["spec_cost_in_limit_spread"], "whole_of_limit": r["fraction_of_limit_1thread_spread"],
                                     "column_steps_per_s": {k: v for k, v in cs.items() if k.endswith("_1t")},
                                     }):
            print("  " + line)
        other = ", ".join(f"{k} {v:.3g}" for k, v in cs.items() if not k.endswith("_1t"))
        print(f"    other rates (column-steps/s): {other}; engine = {100 * r['fraction_of_limit']:.1f}% of the best overall limit "
              f"({r['best_kernel'][7:]}); numpy path {100 * r['fraction_numpy_1thread']:.1f}% of the 1-thread limit; "
              f"compiled vs numpy bitwise equal: {r['compiled_bitwise_equal']} (|Δx| ≤ {r['compiled_max_abs_dx']:.1e})")


def only_limit(cfg: dict[str, Any], out: Path | None) -> int:
    """``--only-limit``: section 4 alone, at the RK steps per segment the engine picks for these problems' default ε."""
    from bench import kernel

    if compiled.available():
        prewarm([(name, cases.quadrotor() if name == "quadrotor6" else get_problem(name)) for name in cfg["limit_problems"]],
                parallel=max(cfg["engine_threads"]) > 1)
    limit, task_b, skipped = limit_rows(cfg, dict(kernel.SEARCH_STEPS))
    print_limit(cfg, limit, skipped)
    if out is not None:
        out.write_text(json.dumps({"schema": 1, "quick": cfg is QUICK, "limit": limit, "limit_skipped": skipped,
                                   "integrate_before_after": task_b}, indent=1, default=float))
        print(f"wrote {out}")
    return 0


def main(argv: Sequence[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--quick", action="store_true", help="smallest sizes only (smoke test)")
    parser.add_argument("--out", type=Path, default=HERE / "results.json")
    parser.add_argument("--no-limit", action="store_true", help="skip the numba kernel")
    parser.add_argument("--only-limit", action="store_true",
                        help="only the limit section (written to --out only if it is given)")
    args = parser.parse_args(argv)
    cfg = QUICK if args.quick else FULL
    if args.only_limit:
        return only_limit(cfg, args.out if any(a.startswith("--out") for a in (argv if argv is not None else sys.argv[1:])) else None)
    RUNS["max"] = cfg["runs"]
    FRESH["on"] = cfg["fresh_process"]
    FRESH["cold_repeats"] = cfg["cold_repeats"]
    started = time.perf_counter()

    # the problems the large rows use (limit, scaling, baseline); the paper rows get what auto gives them
    warm_problems = [("lane-keeping", get_problem("lane-keeping")), ("paper-3", get_problem("paper-3")),
                     ("lin2", cases.lin2(2)), ("quadrotor6", cases.quadrotor())]
    kernels = [] if args.quick or not compiled.available() else prewarm(warm_problems, parallel=max(cfg["engine_threads"]) > 1)
    if kernels:
        cold = [k for k in kernels if not k["warm"]]
        print(f"Kernels readied before timing: {len(kernels)} ({len(cold)} compiled cold, {sum(k['seconds'] for k in cold):.1f} s; "
              f"{len(kernels) - len(cold)} loaded from the disk cache, {sum(k['seconds'] for k in kernels if k['warm']):.2f} s)\n")
    probe = compile_probe("get_problem('lane-keeping')", parallel=max(cfg["engine_threads"]) > 1) if cfg["compile_probe"] else None

    print(f"[{load_average()}] before the engine rows")
    rows = paper_rows()
    scale, fits = scaling_rows(cfg)
    rows += scale
    print("Engine runs: segments = search + probe (result.counts); all passes = columns integrated over every search pass verify() made;")
    print("seg/s = all passes / wall; RK steps = result.counts['rk_steps']; peak RSS: " + RSS_SOURCE)
    print(table(rows, ENGINE_COLUMNS))
    print(f"[{load_average()}] after the engine rows")
    for r in rows:
        if r["note"]:
            print(f"  note {r['label']}: {r['note']}")
    cold_rows = [r for r in rows if r.get("first_run_cold_spread")]
    if cold_rows:
        print(f"\nCold first run: verify() as the first call of a fresh interpreter, every cache empty (no transformation "
              f"on disk, no machine code), {FRESH['cold_repeats']} fresh processes per problem [{load_average()}]")
        for r in cold_rows:
            sp = r["first_run_cold_spread"]
            verdict = "met" if sp["median"] < COLD_FIRST_RUN_TARGET_S else "MISSED"
            print(f"  {r['label']:<13} {fmt_spread(sp, unit=' s')}; target median < {COLD_FIRST_RUN_TARGET_S} s: {verdict}"
                  f" (imports before it: {r['first_run_cold'].get('import_s', float('nan')):.2f} s, not counted)")
    print("\nGrowth fits:")
    for f in fits:
        print("  " + describe_fit(f))

    print(f"\n[{load_average()}] before the baseline rows")
    base = baseline_rows(cfg)
    for b in base:
        b["segs"] = f"{b['segments_engine']}/{b['segments_baseline']}"
        b["verdicts"] = f"{b['verdict_engine']}/{b['verdict_baseline']}"
        b["rss"] = f"{b['peak_rss_mb_engine']:.0f}/{b['peak_rss_mb_baseline']:.0f}"
    print("\nBaseline: scipy solve_ivp per segment in a Python loop, same samples, tree mode (engine segments exclude its probe)")
    print(table(base, BASELINE_COLUMNS))

    steps_of = {r["problem"]: r["steps_per_segment"] for r in rows if r["steps_per_segment"]}
    steps_of["quadrotor6"] = next((r["steps_per_segment"] for r in rows if r["problem"] == "quadrotor6"), 16)
    limit, task_b, skipped = ([], [], "skipped (--no-limit)") if args.no_limit else limit_rows(cfg, steps_of)
    print_limit(cfg, limit, skipped)
    if probe is not None:
        print("\nCompile time of the engine's kernels (lane-keeping: with its spec and without; fresh processes, empty cache dir):")
        for label in ("cold", "warm"):
            run = probe[label]
            parts = ", ".join(f"{v} {sec:.2f} s" for _, v, sec, _ in run.get("log", []))
            print(f"  {label}: {run.get('total_s', float('nan')):.2f} s in all ({parts}){' ' + run['error'] if 'error' in run else ''}")
    e2e = end_to_end_before_after(cfg)
    print("\nBuffer rewrite: the numpy integrate_segments before/after (same process, same batch, best of repeats)")
    for t in task_b:
        print(f"  {t['problem']:<13} {t['columns']:,} cols × {t['steps']} steps: no hook {t['before_s']:.3f} s → {t['after_s']:.3f} s "
              f"(×{t['speedup']:.2f}); with hook {t['before_hook_s']:.3f} s → {t['after_hook_s']:.3f} s (×{t['speedup_hook']:.2f}); "
              f"bitwise equal: {t['bitwise_equal']}")
        print(f"  {'':<13} at the search's call size ({t['search_chunk_columns']:,} cols, with hook): {t['before_chunk_hook_s']:.3f} s → "
              f"{t['after_chunk_hook_s']:.3f} s (×{t['speedup_chunk_hook']:.2f})")
    print(f"  verify() end to end, {e2e['problem']} ({e2e['segments']:,} segments): {e2e['before_s']:.3f} s → {e2e['after_s']:.3f} s "
          f"(×{e2e['speedup']:.2f}), same result: {e2e['same_result']}")

    latency = None
    for path in sorted(HERE.glob("node_latency*.json")):
        latency = latency or {}
        latency[path.name] = json.loads(path.read_text())
    if latency:
        for name, rep in latency.items():
            lat, eng = rep["latency"], rep["engine_compute"]
            load = rep.get("machine", {}).get("load_average")
            print(f"\nNode latency ({name}: {rep['node']}; {rep['updates']} updates; load average when written: {load}): "
                  f"p50 {lat['p50_s'] * 1e3:.1f} ms, p95 {lat['p95_s'] * 1e3:.1f} ms, max {lat['max_s'] * 1e3:.1f} ms "
                  f"(engine p50 {eng['p50_s'] * 1e3:.1f} ms), all updates pooled")
            for key, label in (("p50_s", "p50"), ("p95_s", "p95")):
                if rep.get("blocks_spread", {}).get(key):
                    print(f"  per block of {rep.get('updates_per_block')} updates, {label}: "
                          f"{fmt_spread(rep['blocks_spread'][key], 1e3, 3, ' ms')}")
    else:
        print("\nNode latency: no bench/node_latency*.json yet (bench/node_latency.py writes it; make bench runs it first)")

    runtime = time.perf_counter() - started
    print(f"\nTotal runtime {runtime:.1f} s")
    out = {
        "schema": 1,
        "quick": bool(args.quick),
        "runtime_s": runtime,
        "machine": {"python": platform.python_version(), "platform": platform.platform(), "processor": platform.processor(),
                    "numpy": np.__version__, "scipy": scipy.__version__, "sympy": sympy.__version__,
                    "numba": _version("numba")},
        "rss_source": RSS_SOURCE,
        "rows": rows,
        "fits": fits,
        "baseline": [{k: v for k, v in b.items() if k not in ("segs", "verdicts", "rss")} for b in base],
        "limit": limit,
        "limit_skipped": skipped,
        "kernels_prewarmed": kernels,
        "compile_probe": probe,
        "integrate_before_after": task_b,
        "verify_before_after": e2e,
        "node_latency": latency,
    }
    args.out.write_text(json.dumps(out, indent=1, default=float))
    print(f"wrote {args.out}")
    return 0


def _version(name: str) -> str | None:
    try:
        return __import__(name).__version__
    except ImportError:
        return None


if __name__ == "__main__":
    raise SystemExit(main())
