"""Pictures (matplotlib, Agg backend: no display needed): a result JSON or a recorded bag as a PNG.

A result (``rc-verifier verify ... --out result.json``) is drawn like Figures 6 and 7 of the paper:
a deterministic subset of the chains its samples define is re-simulated (the result's problem,
parameters, input box and samples per axis; the chains are those the tree search explores: every
sequence of sampled inputs from every sampled initial state; the grid search merges some of them,
and a search that stopped at its first counterexample explored fewer). At most ``MAX_CHAINS`` are
drawn: the all-lowest and all-highest input sequences and their switchings, then a seeded random
choice. They are projected on two states; the unsafe set (g < 0) of every spec predicate that depends only on the plotted states
(and time) is shaded, its ε-relaxed boundary (g = ε) dashed; a moving set is drawn at the final
time D_T and marked so, with its earlier positions dotted; the witness is highlighted, with the
point where its robustness is attained.

A bag (a recording or a replay output) is drawn as a timeline: the verdicts, colour-coded, the
robustness against ε, and the controller parameters and disturbance bounds each verdict answered.
"""

from __future__ import annotations

import json
import math
from pathlib import Path
from typing import Any

import numpy as np

from rc_verifier.core.errors import RCVerifierError
from rc_verifier.core.problem import Problem
from rc_verifier.status_codes import VERDICT_CODES, VERDICT_LABELS

MAX_CHAINS = 400
STEPS_MIN, STEPS_MAX = 40, 2000
#: verdict label (status_codes.VERDICT_LABELS) -> colour
COLORS = {
    VERDICT_LABELS[VERDICT_CODES["verified"]]: "#2ca02c",
    VERDICT_LABELS[VERDICT_CODES["falsified"]]: "#d62728",
    VERDICT_LABELS[VERDICT_CODES["inconclusive"]]: "#ff7f0e",
    VERDICT_LABELS[VERDICT_CODES["over_budget"]]: "#9467bd",
    VERDICT_LABELS[VERDICT_CODES["error"]]: "#555555",
    VERDICT_LABELS[VERDICT_CODES["running"]]: "#bbbbbb",
    VERDICT_LABELS[VERDICT_CODES["unknown"]]: "#dddddd",  # no verdict (a lifecycle pause cancelled the run): drawn, never as a proof
}
ERROR = VERDICT_LABELS[VERDICT_CODES["error"]]


class PlotError(RCVerifierError):
    """The source cannot be drawn (not a result or a bag, unknown problem, unknown state)."""


def _pyplot() -> Any:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    return plt


def plot(source: str | Path, output: str | Path, *, x: str | None = None, y: str | None = None, problem_file: str | None = None) -> str:
    """Draw ``source`` (a result JSON or a bag) into the PNG ``output``; returns one line saying what was drawn."""
    src = Path(source)
    if not src.exists():
        raise PlotError(f"{src}: no such file or directory")
    out = Path(output)
    if out.suffix.lower() != ".png":
        raise PlotError(f"-o {out}: the picture is a PNG; give a file name ending in .png")
    if src.is_dir() or src.suffix in (".mcap", ".db3"):
        if x or y or problem_file:
            raise PlotError("--x/--y/--problem-file apply to a result JSON, not to a bag")
        return plot_bag(src, out)
    try:
        data = json.loads(src.read_text(encoding="utf-8"))
    except (OSError, UnicodeDecodeError, json.JSONDecodeError) as exc:
        raise PlotError(f"{src}: not a result JSON (rc-verifier verify --out) nor a bag: {exc}") from None
    return plot_result(data, out, x=x, y=y, problem_file=problem_file, where=str(src))


# --------------------------------------------------------------------------------------- results


def _problem_of(data: dict[str, Any], problem_file: str | None, where: str) -> Problem:
    from rc_verifier.core.problem_file import load_problem_file
    from rc_verifier.core.registry import get_problem

    if problem_file:
        problem = load_problem_file(problem_file)
    else:
        try:
            problem = get_problem(str(data["problem"]))
        except RCVerifierError as exc:
            raise PlotError(f"{where}: {exc}; give the problem's --problem-file") from None
    names = list(data.get("state_names") or (data.get("problem_summary") or {}).get("states", []))
    if names and names != list(problem.state_names):
        raise PlotError(f"{where}: the result's states {names} are not those of problem {problem.name!r} {list(problem.state_names)}")
    problem = problem.with_params({str(k): float(v) for k, v in (data.get("params") or {}).items()})
    box = data.get("input_box") or []
    if problem.m and box:
        problem = problem.with_input_box([float(b[0]) for b in box], [float(b[1]) for b in box])
    return problem


def _chains(n_init: int, n_u: int, horizon: int, rng: np.random.Generator) -> tuple[np.ndarray, np.ndarray, int]:
    """(roots (N,), input indices (N, K), how many chains there are): all of them, or a deterministic subset."""
    total = n_init * n_u**horizon if n_u else n_init
    if n_u == 0:
        roots = np.arange(n_init) if n_init <= MAX_CHAINS else np.unique(np.linspace(0, n_init - 1, MAX_CHAINS).astype(int))
        return roots, np.zeros((roots.size, horizon), dtype=int), total
    if total <= MAX_CHAINS:
        grids = np.meshgrid(np.arange(n_init), *[np.arange(n_u)] * horizon, indexing="ij")
        flat = np.stack([g.reshape(-1) for g in grids], axis=1)
        return flat[:, 0], flat[:, 1:], total
    chosen: list[tuple[int, ...]] = []
    seen: set[tuple[int, ...]] = set()
    roots_few = np.unique(np.linspace(0, n_init - 1, min(n_init, 5)).astype(int))
    extremes = [0, n_u - 1]
    if horizon <= 6:  # every switching between the lowest and the highest sampled input
        corners = np.array(np.meshgrid(*[extremes] * horizon, indexing="ij")).reshape(horizon, -1).T
    else:
        corners = np.array([[0] * horizon, [n_u - 1] * horizon])
    for r in roots_few:
        for c in corners:
            key = (int(r), *map(int, c))
            if key not in seen and len(chosen) < MAX_CHAINS // 2:
                seen.add(key)
                chosen.append(key)
    while len(chosen) < MAX_CHAINS:
        key = (int(rng.integers(n_init)), *map(int, rng.integers(n_u, size=horizon)))
        if key not in seen:
            seen.add(key)
            chosen.append(key)
    arr = np.array(chosen, dtype=int)
    return arr[:, 0], arr[:, 1:], total


def simulate_chains(problem: Problem, data: dict[str, Any], steps: int) -> tuple[np.ndarray, np.ndarray, int, np.ndarray]:
    """(times (S,), states (S, n, N), total chains, initial samples (n, n_init)) of the drawn subset."""
    from rc_verifier.core.integrate import integrate_segments
    from rc_verifier.core.sampling import grid

    counts = data.get("counts") or {}
    init_counts = [int(c) for c in counts.get("initial_samples_per_axis") or [1] * problem.n]
    input_counts = [int(c) for c in counts.get("input_samples_per_axis") or [1] * problem.m]
    init_points = grid(problem.initial_box, init_counts)
    input_points = grid(problem.input_box, input_counts) if problem.m else np.zeros((0, 1))
    n_u = input_points.shape[1] if problem.m else 0
    roots, seqs, total = _chains(init_points.shape[1], n_u, problem.horizon, np.random.default_rng(0))
    f = problem.dynamics.batch(problem.params)
    x = init_points[:, roots].astype(float)
    samples: list[np.ndarray] = [x.copy()]
    times: list[float] = [0.0]
    ones = np.ones(problem.n)
    for k in range(problem.horizon):
        u = input_points[:, seqs[:, k]] if problem.m else np.zeros((0, roots.size))
        base = k * problem.dt

        def hook(xs: np.ndarray, t: float, base: float = base) -> None:
            samples.append(xs.copy())
            times.append(base + t)

        try:
            x = integrate_segments(f, x, u, problem.dt, steps, 0.0, ones, hook=hook).x_end
        except FloatingPointError as exc:
            raise PlotError(f"re-simulating the sampled chains of {problem.name!r} failed: {exc}") from None
    return np.array(times), np.stack(samples), total, init_points


def _symbols(problem: Problem) -> tuple[Any, ...]:
    import sympy

    from rc_verifier.core.dynamics import SymbolicDynamics

    if isinstance(problem.dynamics, SymbolicDynamics):
        return tuple(problem.dynamics.states)
    return tuple(sympy.Symbol(n, real=True) for n in problem.state_names)


def _axes_of(problem: Problem, x: str | None, y: str | None) -> tuple[int | None, int]:
    """Column of the x and y states (x None: time on the horizontal axis, for a 1-state problem)."""
    names = list(problem.state_names)
    for flag, name in (("--x", x), ("--y", y)):
        if name is not None and name not in names:
            raise PlotError(f"{flag} {name}: not a state of {problem.name!r}; states: {', '.join(names)}")
    if x is not None and y is not None:
        if x == y:
            raise PlotError("--x and --y must be two different states")
        return names.index(x), names.index(y)
    if problem.plot_xy is not None:
        return names.index(problem.plot_xy[0]), names.index(problem.plot_xy[1])
    if len(names) >= 2:
        return 0, 1
    return None, 0


def plot_result(data: dict[str, Any], out: Path, *, x: str | None, y: str | None, problem_file: str | None, where: str) -> str:
    """The explored trajectories, the unsafe set and its ε-relaxed boundary, and the witness of one result."""
    from matplotlib.lines import Line2D
    from matplotlib.patches import Patch

    from rc_verifier.core.result import SCHEMA_VERSION
    from rc_verifier.core.spec import TIME

    version = data.get("schema_version") if isinstance(data, dict) else None
    if not isinstance(version, int) or not 1 <= version <= SCHEMA_VERSION or "verdict" not in data or "problem" not in data:
        raise PlotError(f"{where}: not a result JSON of schema_version 1 to {SCHEMA_VERSION} (rc-verifier verify --out)")
    problem = _problem_of(data, problem_file, where)
    cx, cy = _axes_of(problem, x, y)
    names = list(problem.state_names)
    eps = float(data["eps"]) if not isinstance(data.get("eps"), str) else math.nan
    substeps = int(((data.get("margin") or {}).get("substeps_per_segment")) or STEPS_MIN)
    steps = int(min(STEPS_MAX, max(STEPS_MIN, substeps, math.ceil(STEPS_MIN * 2 / problem.horizon))))
    times, states, total, init_points = simulate_chains(problem, data, steps)

    def column(arr: np.ndarray, c: int | None, t: np.ndarray) -> np.ndarray:
        return t if c is None else arr[c]

    xs = np.stack([column(states[s], cx, np.full(states.shape[2], times[s])) for s in range(len(times))])
    ys = states[:, cy, :]
    witness = data.get("witness")
    w_t = w_states = None
    if witness:
        w_t = np.asarray(witness["times"], dtype=float)
        w_states = np.asarray(witness["states"], dtype=float).reshape(len(w_t), -1)

    plt = _pyplot()
    fig, ax = plt.subplots(figsize=(12.5, 7.0), dpi=120)
    verdict = str(data["verdict"]).upper()

    # the extent: the trajectories and the state box's projection, so that unsafe sets inside X show
    lo_x, hi_x = float(np.nanmin(xs)), float(np.nanmax(xs))
    lo_y, hi_y = float(np.nanmin(ys)), float(np.nanmax(ys))
    if w_states is not None and w_t is not None:
        wx = w_t if cx is None else w_states[:, cx]
        lo_x, hi_x = min(lo_x, float(wx.min())), max(hi_x, float(wx.max()))
        lo_y, hi_y = min(lo_y, float(w_states[:, cy].min())), max(hi_y, float(w_states[:, cy].max()))
    box_x = (0.0, problem.duration) if cx is None else (float(problem.state_box.lower[cx]), float(problem.state_box.upper[cx]))
    box_y = (float(problem.state_box.lower[cy]), float(problem.state_box.upper[cy]))

    symbols = _symbols(problem)
    legend: list[Any] = []
    drawn: list[str] = []
    skipped: list[str] = []
    shapes = []
    for atom in problem.spec.atoms:
        pred = atom.predicate
        used = set(pred.coords(symbols))
        plane = {c for c in (cx, cy) if c is not None}
        if not used <= plane:
            others = [names[i] for i in sorted(used - plane)]
            skipped.append(f"{atom.kind} {pred.label} (depends on {', '.join(others)})")
            continue
        on_x = (cx in used) if cx is not None else bool(pred.expr.has(TIME))
        shapes.append((atom, pred.compile(symbols), bool(pred.expr.has(TIME)) or cx is None, on_x, cy in used))

    def evaluate(fn: Any, gx: np.ndarray, gy: np.ndarray, t: float) -> np.ndarray:
        pts = np.zeros((problem.n, gx.size))
        if cx is not None:
            pts[cx] = gx.reshape(-1)
        pts[cy] = gy.reshape(-1)
        tt = gx.reshape(-1) if cx is None else t
        return np.asarray(fn(pts, tt), dtype=float).reshape(gx.shape)

    # widen the extent to the boundary of each drawn set where it lies inside X (widened by a quarter)
    wx_, wy_ = 0.25 * (box_x[1] - box_x[0]), 0.25 * (box_y[1] - box_y[0])
    ext_x = (min(lo_x, box_x[0] - wx_), max(hi_x, box_x[1] + wx_))
    ext_y = (min(lo_y, box_y[0] - wy_), max(hi_y, box_y[1] + wy_))
    gx, gy = np.meshgrid(np.linspace(*ext_x, 300), np.linspace(*ext_y, 300))
    for _atom, fn, _moving, on_x, on_y in shapes:  # only along the axes the set depends on
        h = evaluate(fn, gx, gy, problem.duration)
        edge = np.zeros_like(h, dtype=bool)
        sign = h < 0
        edge[:, 1:] |= sign[:, 1:] != sign[:, :-1]
        edge[1:, :] |= sign[1:, :] != sign[:-1, :]
        if edge.any() and on_x:
            lo_x, hi_x = min(lo_x, float(gx[edge].min())), max(hi_x, float(gx[edge].max()))
        if edge.any() and on_y:
            lo_y, hi_y = min(lo_y, float(gy[edge].min())), max(hi_y, float(gy[edge].max()))
    pad_x = 0.08 * (hi_x - lo_x or 1.0)
    pad_y = 0.08 * (hi_y - lo_y or 1.0)
    lim_x, lim_y = (lo_x - pad_x, hi_x + pad_x), (lo_y - pad_y, hi_y + pad_y)
    gx, gy = np.meshgrid(np.linspace(*lim_x, 500), np.linspace(*lim_y, 500))

    for atom, fn, moving, _on_x, _on_y in shapes:
        t_draw = problem.duration
        h = evaluate(fn, gx, gy, t_draw)
        when = f" at t = D_T = {t_draw:g} s" if moving and cx is not None else ""
        if atom.kind == "eventually":
            ax.contourf(gx, gy, h, levels=[0.0, np.inf], colors=["#2ca02c"], alpha=0.15).set_gid(f"target:{atom.predicate.label}")
            region = Patch(facecolor="#2ca02c", alpha=0.25, edgecolor="#1a6b1a", label=f"target (must be reached: h ≥ 0){when}")
            line_color = "#1a6b1a"
        else:
            ax.contourf(gx, gy, h, levels=[-np.inf, 0.0], colors=["#d62728"], alpha=0.18).set_gid(f"unsafe:{atom.predicate.label}")
            scope = "at t = D_T" if atom.kind == "final" else "at any time"
            region = Patch(facecolor="#d62728", alpha=0.3, edgecolor="#8b0000", label=f"unsafe: g < 0 ({scope}){when}")
            line_color = "#8b0000"
        ax.contour(gx, gy, h, levels=[0.0], colors=[line_color], linewidths=1.6)
        legend.append(region)
        if math.isfinite(eps):
            ax.contour(gx, gy, h, levels=[eps], colors=[line_color], linewidths=1.2, linestyles="--")
            legend.append(Line2D([], [], color=line_color, ls="--", lw=1.2, label=f"ε-relaxed boundary: g = ε = {eps:g}"))
        if moving and cx is not None:
            for k in range(problem.horizon):
                hk = evaluate(fn, gx, gy, k * problem.dt)
                cs = ax.contour(gx, gy, hk, levels=[0.0], colors=[line_color], linewidths=0.8, linestyles=":", alpha=0.6)
                segs = [seg for seg in cs.allsegs[0] if len(seg)]
                if segs:
                    pts = np.concatenate(segs)
                    ax.annotate(f"t={k * problem.dt:g}", (float(pts[:, 0].min()), float(pts[:, 1].min())), fontsize=7.5,
                                color=line_color, xytext=(-2, 2), textcoords="offset points", ha="right")
            earlier = ", ".join(f"{k * problem.dt:g}" for k in range(problem.horizon))
            legend.append(Line2D([], [], color=line_color, ls=":", lw=0.8, label=f"the moving set at t = {earlier} s"))
        drawn.append(f"{atom.kind} {atom.predicate.label}")

    few = xs.shape[1] <= 30
    for line in ax.plot(xs, ys, color="#1f77b4", lw=1.3 if few else 0.6, alpha=0.8 if few else 0.35):
        line.set_gid("chain")  # gids name what an artist shows (tests find them; an SVG keeps them)
    legend.append(Line2D([], [], color="#1f77b4", lw=1.3, alpha=0.8, label=f"sampled chains: {xs.shape[1]} of {total:,} re-simulated"))
    ax.scatter(xs[-1], ys[-1], s=22 if few else 4, marker="s", color="#1f4e79", alpha=1.0 if few else 0.6, zorder=4)
    legend.append(Line2D([], [], color="#1f4e79", marker="s", ms=4, ls="", label=f"chain states at t = D_T = {problem.duration:g} s"))
    ix = np.zeros(init_points.shape[1]) if cx is None else init_points[cx]
    ax.scatter(ix, init_points[cy], s=12, color="black", zorder=4)
    legend.append(Line2D([], [], color="black", marker="o", ms=4, ls="", label=f"initial samples ({init_points.shape[1]})"))
    if witness and w_states is not None and w_t is not None:
        genuine = bool(witness.get("genuine"))
        g = witness.get("g")
        color = "#d62728" if genuine else "#ff7f0e"
        wx = w_t if cx is None else w_states[:, cx]
        wy = w_states[:, cy]
        kind = "genuine falsifier" if genuine else "least robust chain (relaxed)"
        g_text = f"{float(g):.4g}" if isinstance(g, (int, float)) else str(g)
        ax.plot(wx, wy, color="white", lw=4.5, zorder=5)
        ax.plot(wx, wy, color=color, lw=2.6, zorder=6, gid="witness")
        ax.plot(wx[0], wy[0], "o", color=color, ms=7, zorder=7)
        ax.plot(wx[-1], wy[-1], "s", color=color, ms=7, zorder=7)
        legend.append(Line2D([], [], color=color, lw=2.6, marker="o", ms=6, label=f"witness: {kind}, g = {g_text} (○ start, □ end)"))
        if shapes and len(problem.spec.atoms) == 1:
            atom, fn = shapes[0][0], shapes[0][1]
            at: Any = w_t  # predicates broadcast over an array of times
            values = np.asarray(fn(w_states.T, at), dtype=float)
            k = {"always": int(np.argmin(values)), "eventually": int(np.argmax(values))}.get(atom.kind, len(values) - 1)
            ax.plot(wx[k], wy[k], "*", color="gold", mec="black", ms=17, zorder=8)
            legend.append(
                Line2D([], [], color="gold", mec="black", marker="*", ms=12, ls="",
                       label=f"where g is attained: t = {w_t[k]:.3g} s, h = {values[k]:.3g}")
            )
    ax.set_xlim(*lim_x)
    ax.set_ylim(*lim_y)
    ax.set_xlabel("t (time, s)" if cx is None else f"{names[cx]} (state)", fontsize=12)
    ax.set_ylabel(f"{names[cy]} (state)", fontsize=12)
    ax.grid(True, alpha=0.3)
    rob = data.get("robustness")
    rob_text = f"{float(rob):.4g}" if isinstance(rob, (int, float)) else str(rob)
    params = ", ".join(f"{k} = {float(v):g}" for k, v in problem.params.items())
    box = ", ".join(f"{n} ∈ [{lo:g}, {hi:g}]" for n, lo, hi in zip(problem.input_names, problem.input_box.lower, problem.input_box.upper))
    ax.set_title(
        f"{problem.name}: {verdict} at ε = {eps:g} (robustness {rob_text}, {data.get('mode', '')} search)\n"
        f"{params}{'; ' if params and box else ''}{box}",
        fontsize=12,
        color=COLORS.get(verdict, "black"),
    )
    notes = [f"spec: {problem.spec.describe()}"]
    if skipped:
        notes.append("not drawn in this plane: " + "; ".join(skipped))
    if verdict == VERDICT_LABELS[VERDICT_CODES["over_budget"]]:
        notes.append("over budget: the search did not run; the chains are those its sampling would start with")
    fig.text(0.01, 0.005, "\n".join(notes), fontsize=8, color="#333333", va="bottom", wrap=True)
    ax.legend(handles=legend, loc="upper left", bbox_to_anchor=(1.01, 1.0), fontsize=9.5, framealpha=0.95, borderaxespad=0.0)
    fig.tight_layout(rect=(0, 0.04 * len(notes), 1, 1))
    _save(fig, out)
    return f"{xs.shape[1]} of {total} chains, witness {'yes' if witness else 'no'}, drawn: {'; '.join(drawn) or 'no spec set'}"


def _save(fig: Any, out: Path) -> None:
    plt = _pyplot()
    try:
        fig.savefig(out, format="png")
    except OSError as exc:
        raise PlotError(f"-o {out}: cannot write: {exc.strerror or exc}") from None
    finally:
        plt.close(fig)


# ------------------------------------------------------------------------------------------- bags


def plot_bag(bag: Path, out: Path) -> str:
    """A timeline of the recorded (or replayed) statuses: verdicts, robustness and ε, and the inputs they answered."""
    from matplotlib.lines import Line2D
    from matplotlib.patches import Patch

    from rc_verifier.bagio import BagReader
    from rc_verifier.replay import resolve_topics
    from rc_verifier.status_codes import is_running, label_of

    def lab(s: Any) -> str:  # old logs' numbering too (status_codes.label_of)
        return label_of(int(s.verdict), s.verdict_label)

    reader = BagReader(bag)
    topics, _ = resolve_topics(reader, {})
    if topics["status"] is None:
        raise PlotError(f"{bag}: no VerificationStatus topic to draw; `rc-verifier replay {bag}` writes a bag with statuses")
    start = reader.start_ns
    statuses = [((r.time_ns - start) / 1e9, reader.decode(r)) for r in reader.messages({topics["status"]})]
    final = [(t, s) for t, s in statuses if not is_running(int(s.verdict), lab(s))]  # label: old logs too
    if not final:
        raise PlotError(f"{bag}: no final status on {topics['status']} to draw")
    end = (reader.end_ns - start) / 1e9
    verdicts = [(t, s) for t, s in final if lab(s) != ERROR or int(s.run_id) != 0]
    errors = [(t, s) for t, s in final if lab(s) == ERROR and int(s.run_id) == 0]

    plt = _pyplot()
    fig, (strip, rob, inp) = plt.subplots(3, 1, figsize=(11, 8.5), dpi=120, sharex=True, gridspec_kw={"height_ratios": [1.0, 2.6, 2.0]})
    span_end = max(end, verdicts[-1][0] + 0.1) if verdicts else end
    first = verdicts[0][0] if verdicts else 0.0
    total = max(span_end - min(first, span_end), 1e-9)
    for i, (t, s) in enumerate(verdicts):
        t_next = verdicts[i + 1][0] if i + 1 < len(verdicts) else span_end
        color = COLORS.get(lab(s), "#999999")
        strip.axvspan(t, t_next, color=color, alpha=0.85, lw=0, gid=f"verdict:{int(s.run_id)}")
        share = (t_next - t) / total
        text = f"run {int(s.run_id)}\n{lab(s)}" if share >= 0.1 else f"run\n{int(s.run_id)}" if share >= 0.03 else ""
        strip.text((t + t_next) / 2, 0.5, text, ha="center", va="center", fontsize=8, color="white", fontweight="bold", clip_on=True)
    for t, _s in errors:
        strip.plot([t], [0.5], marker="X", color="black", ms=11, mec="white")
    strip.set_yticks([])
    strip.set_ylim(0, 1)
    strip.set_ylabel("verdict", fontsize=11)
    seen = sorted({lab(s) for _, s in final}, key=lambda label: list(COLORS).index(label) if label in COLORS else len(COLORS))
    handles: list[Any] = [Patch(color=COLORS[v], label=v) for v in seen if v in COLORS and v != ERROR]
    if errors:
        handles.append(Line2D([], [], marker="X", color="black", ls="", ms=9, label="ERROR (bad input)"))
    if any(lab(s) == ERROR for _, s in verdicts):
        handles.append(Patch(color=COLORS[ERROR], label="ERROR (failed run)"))
    fig.legend(handles=handles, loc="upper center", bbox_to_anchor=(0.5, 0.955), ncol=len(handles), fontsize=10, frameon=False)

    ts = np.array([t for t, _ in verdicts])
    r = np.array([float(s.robustness) for _, s in verdicts])
    e = np.array([float(s.eps) for _, s in verdicts])
    rob.axhline(0.0, color="black", lw=1.0)
    if ts.size:
        rob.step(np.append(ts, span_end), np.append(e, e[-1]), where="post", color="#555555", ls="--", lw=1.3, label="ε (relaxation)")
        rob.plot(ts, r, color="#888888", lw=0.8)
        for t, s in verdicts:
            if math.isfinite(float(s.robustness)):
                rob.plot(t, float(s.robustness), "o", color=COLORS.get(lab(s), "#999999"), ms=8, mec="black", zorder=3,
                         gid=f"robustness:{int(s.run_id)}")
                rob.annotate(f"{float(s.robustness):+.3f}", (t, float(s.robustness)), textcoords="offset points", xytext=(5, 6), fontsize=8)
    rob.margins(y=0.15)
    bottom, top = rob.get_ylim()
    bottom = min(bottom, -0.05 * (top - bottom))
    rob.axhspan(bottom, 0.0, color="#d62728", alpha=0.08, label="unsafe (g < 0)")
    rob.set_ylim(bottom, top)
    rob.set_ylabel("robustness g\n(< 0: unsafe)", fontsize=11)
    rob.grid(True, alpha=0.3)
    rob.legend(loc="upper left", bbox_to_anchor=(1.0, 1.0), fontsize=9)

    series: dict[str, list[tuple[float, float]]] = {}
    for t, s in verdicts:
        for name, value in zip(s.param_names, s.param_values):
            series.setdefault(name, []).append((t, float(value)))
        for name, lo, hi in zip(s.input_names, s.input_lower, s.input_upper):
            series.setdefault(f"{name} upper bound", []).append((t, float(hi)))
            series.setdefault(f"{name} lower bound", []).append((t, float(lo)))
    for i, (name, pts) in enumerate(series.items()):
        tt = [p[0] for p in pts] + [span_end]
        vv = [p[1] for p in pts] + [pts[-1][1]]
        style = ":" if name.endswith(" bound") else "-"
        inp.step(tt, vv, where="post", lw=1.8, ls=style, label=name, color=f"C{i}", gid=f"input:{name}")
    for t, _s in errors:
        inp.axvline(t, color="black", lw=0.8, ls="--", alpha=0.6)
    inp.set_ylabel("inputs answered\n(gains, disturbance bounds)", fontsize=11)
    inp.set_xlabel("time since the start of the bag (s)", fontsize=11)
    inp.grid(True, alpha=0.3)
    if series:
        inp.legend(loc="upper left", bbox_to_anchor=(1.0, 1.0), fontsize=9)
    problem = final[0][1].problem
    bad = f"{len(errors)} bad input{'s' if len(errors) != 1 else ''}"
    fig.suptitle(f"{bag.name}: {len(verdicts)} verdicts, {bad} over {end:.1f} s ({problem}, {topics['status']})", fontsize=13)
    fig.tight_layout(rect=(0, 0, 1, 0.92))
    _save(fig, out)
    return f"{len(verdicts)} verdicts and {bad} over {end:.1f} s"
