"""``rc-verifier``: the command line over the engine (problems, bounds, verify, demo, node, replay, plot)."""

from __future__ import annotations

import argparse
import json
import math
import os
import sys
import threading
import time
from collections.abc import Sequence
from typing import Any, NoReturn

from .core.errors import Cancelled, RCVerifierError
from .core.problem import Problem, Transform
from .core.result import Verdict, VerificationResult

EPILOG = """\
exit status:
  0    the command ran (for verify: any verdict, printed on stdout)
  1    replay --check: a replayed verdict differs from the recorded one
  2    bad input or a refused run (one line on stderr naming what to change), or out of memory
  3    internal error: a bug of rc-verifier (one line on stderr; please report it)
  130  interrupted (Ctrl-C) or cancelled

limits (verify): a run is refused before it starts if its predicted memory exceeds
$RC_VERIFIER_MAX_MEMORY (bytes, suffix K/M/G/T; default half the available memory), or,
without --time-limit, if its predicted time exceeds $RC_VERIFIER_MAX_SECONDS (default 3600).
Runs predicted longer than a second print their predicted cost and progress on stderr."""


#: states + inputs above which preparing alone may take seconds (a stage line after 1 s; none below)
LARGE_PROBLEM = 16


class CLIError(RCVerifierError):
    """A bad command line: one line on stderr, exit 2."""


class _Parser(argparse.ArgumentParser):
    def error(self, message: str) -> NoReturn:  # one line, never a usage dump or a traceback
        raise CLIError(message)


def _floats(text: str, flag: str) -> list[float]:
    try:
        values = [float(v) for v in text.split(",") if v.strip()]
    except ValueError:
        raise CLIError(f"{flag}: expected comma-separated numbers, got {text!r}") from None
    if not values:
        raise CLIError(f"{flag}: expected at least one number")
    for v in values:
        if not math.isfinite(v):
            raise CLIError(f"{flag}: {v} is not a finite number")
    return values


def number_arg(text: str | None, flag: str) -> float | None:
    if text is None:
        return None
    try:
        value = float(text)
    except ValueError:
        raise CLIError(f"{flag}: expected a number, got {text!r}") from None
    if not math.isfinite(value):
        raise CLIError(f"{flag}: {value} is not a finite number")
    return value


def problem_from_args(args: argparse.Namespace) -> Problem:
    """The problem named by ``args.problem`` or read from ``args.problem_file`` (exactly one of them)."""
    from .core.problem_file import load_problem_file
    from .core.registry import get_problem

    if args.problem_file:
        if args.problem not in (None, ""):
            raise CLIError("give either a problem name or --problem-file, not both")
        return load_problem_file(args.problem_file)
    if args.problem:
        return get_problem(args.problem)
    raise CLIError("a problem name (see `rc-verifier problems`) or --problem-file is required")


def _load_problem(args: argparse.Namespace) -> Problem:

    problem = problem_from_args(args)
    params: dict[str, float] = {}
    for item in getattr(args, "param", None) or []:
        if "=" not in item:
            raise CLIError(f"--param: expected NAME=VALUE, got {item!r}")
        name, value = item.split("=", 1)
        number = number_arg(value, f"--param {name}")
        assert number is not None
        params[name.strip()] = number
    if params:
        problem = problem.with_params(params)
    names, lower, upper = [], [], []
    for item in getattr(args, "input", None) or []:
        if "=" not in item:
            raise CLIError(f"--input: expected NAME=LOWER,UPPER, got {item!r}")
        name, rng = item.split("=", 1)
        bounds = _floats(rng, f"--input {name}")
        if len(bounds) != 2:
            raise CLIError(f"--input {name}: expected LOWER,UPPER")
        names.append(name.strip())
        lower.append(bounds[0])
        upper.append(bounds[1])
    if names:
        problem = problem.with_input_box(lower, upper, names)
    return problem


def _transform(args: argparse.Namespace, problem: Problem) -> Transform | None:
    if args.tx is None and args.tu is None and args.tc is None:
        return None
    tx = _floats(args.tx, "--tx") if args.tx else [1.0] * problem.n
    tu = _floats(args.tu, "--tu") if args.tu else [1.0] * problem.m
    tc = number_arg(args.tc, "--tc") if args.tc is not None else 1.0
    assert tc is not None
    return Transform.of(tx, tu, tc, problem.n, problem.m)


# ---------------------------------------------------------------------------- commands


def cmd_problems(args: argparse.Namespace) -> int:
    from .core.registry import list_problems

    rows = list_problems()
    if args.json:
        print(json.dumps([{"name": n, "description": d} for n, d in rows], indent=2))
        return 0
    width = max(len(n) for n, _ in rows)
    for name, desc in rows:
        print(f"{name:<{width}}  {desc}")
    return 0


def bounds_report(
    problem: Problem, eps: float | None, transform: Transform | None, search: str | None, budget: float, bound: str = "norm"
) -> dict[str, Any]:
    """L_x, L_u, λ, γ, σ (Theorems 2–3) and the dispersions and counts they imply (λ, γ: ``rc_lambda``, ``rc_gamma``)."""
    from .core.dispersion import min_eps_for_budget
    from .core.methods import DEFAULT_RESERVE
    from .core.result import num as _num
    from .core.verify import plan_for, prepare

    prep = prepare(problem, eps, search, transform if transform is not None else "identity", bound)
    plan = plan_for(prep, None, None, DEFAULT_RESERVE)
    c = prep.constants
    smallest = min_eps_for_budget(problem, prep.transform, c.l_x, c.l_u, prep.l_b, budget, prep.mode, DEFAULT_RESERVE, c.kind)
    return {
        "problem": problem.name,
        "eps": prep.eps,
        "L_x": _num(c.l_x),
        "L_u": _num(c.l_u),
        "rc_lambda": _num(prep.rc.lam),
        "rc_gamma": _num(prep.rc.gamma),
        "lambda": _num(prep.rc.lam),  # deprecated spelling of rc_lambda (one release)
        "gamma": _num(prep.rc.gamma),  # deprecated spelling of rc_gamma (one release)
        "sigma": _num(prep.rc.sigma),
        "L_b": prep.l_b,
        "bound": c.kind,
        "transform": prep.transform.to_dict(),
        "transform_source": prep.transform_source,
        "lipschitz_source": c.source,
        "search": prep.mode,
        "mode": prep.mode,  # deprecated spelling of search (one release)
        "alpha_x": _num(plan.alpha_x),
        "alpha_u": _num(plan.alpha_u),
        "predicted_segments": _num(plan.predicted_segments),
        "predicted_nodes": _num(plan.predicted_nodes),
        "initial_samples_per_axis": list(plan.init_counts),
        "input_samples_per_axis": list(plan.input_counts),
        "budget": budget,
        "min_eps_for_budget": _num(smallest),
    }


def cmd_bounds(args: argparse.Namespace) -> int:
    from .core.methods import DEFAULT_BUDGET

    _old_spellings(args)
    problem = _load_problem(args)
    budget = number_arg(args.budget, "--budget") or DEFAULT_BUDGET
    if budget <= 0:
        raise CLIError("--budget must be > 0")
    import numpy as np

    with np.errstate(all="ignore"):
        report = bounds_report(problem, number_arg(args.eps, "--eps"), _transform(args, problem), args.search, budget, args.bound or "norm")
    print(json.dumps(report, indent=2))
    return 0


class _Progress:
    """Progress on stderr: the predicted cost at once, then a line within the first second and every few.

    The engine calls it with (fraction, segments) and, as ``notice``, with what it is doing
    ("stage") and its predicted cost ("plan"). A heartbeat thread repeats the last stage or
    progress every ``every`` seconds while nothing else was printed, so that a long preparation
    (bounding a 200-state Jacobian) or one long batch still shows that the run is alive.

    A stage line (no search progress yet) waits ``stage_first`` seconds after its stage began:
    the command sets 1 s for a large problem once it is read, and none for a small one (its
    bad input is found while it is prepared, in well under a second of work, and must stay one
    line on stderr even when a loaded machine makes that take seconds).
    """

    def __init__(self, label: str = "of predicted work", first: float = 1.0, every: float = 2.0, unit: str = "segments") -> None:
        self.start = time.perf_counter()
        self.last = -math.inf  # when a line was last printed
        self.label, self.unit = label, unit
        self.first, self.every = first, every
        self.stage_first = math.inf
        self.stage = "starting"
        self.stage_since = self.start
        self.state: tuple[float, int] | None = None
        self._lock = threading.Lock()
        self._stop = threading.Event()
        self._thread: threading.Thread | None = None

    def _print(self, text: str) -> None:
        with self._lock:
            self.last = time.perf_counter()
            print(f"rc-verifier: {text}", file=sys.stderr, flush=True)

    def _line(self) -> str:
        elapsed = time.perf_counter() - self.start
        if self.state is None:
            return f"{self.stage} ({elapsed:.0f} s)"
        fraction, segments = self.state
        return f"{fraction:6.1%} {self.label}, {segments} {self.unit} ({elapsed:.0f} s)"

    def __call__(self, fraction: float, segments: int) -> None:
        self.state = (float(fraction), int(segments))
        now = time.perf_counter()
        if now - self.start >= self.first and now - self.last >= 1.0:
            self._print(self._line())

    def notice(self, kind: str, text: str) -> None:
        if kind == "plan":
            self.first = min(self.first, 1.0)  # a long run was announced: progress from its first second
            self._print(text)
        else:
            self.stage, self.state, self.stage_since = text, None, time.perf_counter()

    def _beat(self) -> None:
        while not self._stop.wait(0.1):
            now = time.perf_counter()
            if self.state is not None:
                due = now - self.start >= self.first
            else:
                due = now - self.stage_since >= self.stage_first
            if due and now - max(self.last, self.start) >= (self.every if self.last > self.start else 0):
                self._print(self._line())

    def __enter__(self) -> _Progress:
        self._thread = threading.Thread(target=self._beat, name="rc-verifier-progress", daemon=True)
        self._thread.start()
        return self

    def close(self) -> None:
        """Stop the heartbeat (before the result is printed, so no line comes after it)."""
        self._stop.set()
        if self._thread is not None and self._thread is not threading.current_thread():
            self._thread.join(timeout=1.0)

    def __exit__(self, *exc: object) -> None:
        self.close()


def format_result(r: VerificationResult) -> str:
    text = _format_adaptive(r) if r.method == "adaptive" else _format_uniform(r) if r.method == "uniform" else _format_set(r)
    if r.attempts:
        tried = "; ".join(f"{a.get('method')} {a.get('verdict')} ({float(a.get('wall_time') or 0.0):.3g} s)" for a in r.attempts)
        decided = r.verdict in (Verdict.VERIFIED, Verdict.FALSIFIED)
        lead = f"decided by {r.method or '-'}" if decided else f"undecided (the result shown is {r.method or '-'}'s)"
        text += f"\n  auto: {lead}; tried {tried}"
    return text


def _eps_source(r: VerificationResult) -> str:
    """Why a derived ε (``eps_source`` "derived") is the one used: verify() puts the reason first in ``checks``."""
    first = r.checks[0] if r.checks else ""
    return f" ({first.split(': ', 1)[1]})" if r.eps_source == "derived" and ": " in first else ""


def _reach_bound(cov: dict[str, Any], robustness: float) -> str:
    """reach's proven bound and where it is tightest, or, where no bound holds for all of X_init, how much is proven."""
    bound = cov.get("g_lower_bound", robustness)
    if isinstance(bound, (int, float)) and math.isfinite(bound):
        tight = cov.get("tightest") or {}
        t, pred = tight.get("time"), tight.get("predicate")
        where = f", tightest at t = {t:.4g} on {pred}" if isinstance(t, (int, float)) and math.isfinite(t) and pred else ""
        return f"  proven g ≥ {bound:.6g}{where}"
    share = cov.get("proven_fraction")
    proven = (f": {cov.get('parts_proven', 0)} of {cov.get('parts_total', 0)} part(s), {100 * share:.3g} % of X_init"
              if isinstance(share, (int, float)) and math.isfinite(share) else "")
    return f"  no bound of g proven for all of X_init{proven}"


def _format_set(r: VerificationResult) -> str:
    """A reach result (its certificate in ``coverage``) or a probe's falsification (a witness, no constants)."""
    cov = r.coverage or {}
    lines = [
        f"{r.problem}: {r.verdict.value.upper()}",
        f"  {r.message}",
        f"  ε = {r.eps:g}, method = {r.method}{_eps_source(r)}",
        _reach_bound(cov, r.robustness) if r.method == "reach" else "",
        *(f"  {c}" for c in r.checks[1 if _eps_source(r) else 0:][:12]),
        f"  counts: {r.counts}" if r.counts else "",
        f"  robustness = {r.robustness:.6g}, wall time = {r.wall_time:.3f} s",
    ]
    if r.witness is not None:
        lines.append(f"  witness: {r.witness.summary()}")
    return "\n".join(line for line in lines if line)


def _format_uniform(r: VerificationResult) -> str:
    lines = [
        f"{r.problem}: {r.verdict.value.upper()}",
        f"  {r.message}",
        (f"  ε = {r.eps:g}, margin = {r.margin.total:.3g}" if r.margin else f"  ε = {r.eps:g}") + _eps_source(r),
        f"  search = {r.search}, α_x = {r.alpha_x:.4g}, α_u = {r.alpha_u:.4g}, transform = {r.transform} ({r.transform_source})",
        f"  {'μ_x' if r.bound == 'lognorm' else 'L_x'} = {r.l_x:.6g}, L_u = {r.l_u:.6g}, λ = {r.rc_lambda:.6g}, γ = {r.rc_gamma:.6g}, "
        f"σ = {r.sigma:.6g} ({'one-sided bound, docs/one_sided_bound.md' if r.bound == 'lognorm' else 'Theorems 2-3'})",
        f"  RC: λα_x + γα_u + margin/L_b = {r.rc_lhs:.6g} {'<' if r.rc_holds else '>='} σ" if math.isfinite(r.rc_lhs) else "",
        f"  Lipschitz: {r.lipschitz_source}",
        f"  counts: {r.counts}",
        f"  robustness = {r.robustness:.6g}, wall time = {r.wall_time:.3f} s",
    ]
    if r.witness is not None:
        lines.append(f"  witness: {r.witness.summary()}")
    return "\n".join(line for line in lines if line)


def _format_adaptive(r: VerificationResult) -> str:
    cov = r.coverage or {}
    lines = [
        f"{r.problem}: {r.verdict.value.upper()}",
        f"  {r.message}",
        f"  ε = {r.eps:g}, method = adaptive, metric: {r.transform_source}{_eps_source(r)}",
        f"  largest local μ₂ = {r.l_x:.6g}, L_b = {r.l_b:.6g} ({r.lipschitz_source})",
        f"  certified {cov.get('certified_fraction', 0):.4%} of X_init × U, at floor {cov.get('floor_fraction', 0):.4%}, "
        f"open {cov.get('open_fraction', 0):.4%}; g ≥ {cov.get('g_lower_bound')} proven for every trajectory",
        f"  certified by depth: {cov.get('certified_by_depth')}",
        f"  counts: {r.counts}",
        f"  robustness = {r.robustness:.6g}, wall time = {r.wall_time:.3f} s",
    ]
    if r.witness is not None:
        lines.append(f"  witness: {r.witness.summary()}")
    return "\n".join(lines)


#: options of the uniform search: given without --method, they choose it (they mean nothing to the others)
UNIFORM_OPTIONS = ("search", "alpha_x", "alpha_u", "tx", "tu", "tc", "bound")


def _notice(text: str) -> None:
    print(f"rc-verifier: {text}", file=sys.stderr, flush=True)


def _old_spellings(args: argparse.Namespace) -> None:
    """--mode (search or method) and --bound paper: still accepted for this release, with a one-line notice."""
    mode = getattr(args, "mode", None)
    if mode is not None:
        if mode in ("tree", "grid"):
            if args.search not in (None, mode):
                raise CLIError(f"--mode {mode} conflicts with --search {args.search}")
            args.search = mode
            _notice(f"--mode is deprecated: use --search {mode}")
        else:
            if getattr(args, "method", None) not in (None, mode):
                raise CLIError(f"--mode {mode} conflicts with --method {args.method}")
            if not hasattr(args, "method"):
                raise CLIError(f"--mode {mode}: bounds are the uniform method's; use --search tree|grid")
            args.method = mode
            _notice(f"--mode is deprecated: use --method {mode}")
    if getattr(args, "bound", None) == "paper":
        args.bound = "norm"
        _notice("--bound paper is deprecated: use --bound norm")


def _method(args: argparse.Namespace) -> str:
    """--method, or auto unless an option of the uniform search was given."""
    if args.method is not None:
        return str(args.method)
    return "uniform" if any(getattr(args, name, None) is not None for name in UNIFORM_OPTIONS) else "auto"


def cmd_verify(args: argparse.Namespace) -> int:
    _old_spellings(args)
    args.method = _method(args)
    # a uniform run predicted short shows progress only if it runs 5 s anyway (its errors stay one line)
    # adaptive reports the share it has certified; reach and auto how far they have got (reach: the share of X_init
    # proven plus the current part's time; auto: across its attempts), which is not a share proven
    if args.method == "adaptive":
        progress = _Progress("certified", first=1.0)
    elif args.method in ("reach", "auto"):
        progress = _Progress("of the way", first=1.0, unit="steps" if args.method == "reach" else "steps or segments")
    else:
        progress = _Progress(first=5.0)
    progress.stage = "reading the problem"
    with progress:
        return _verify_with(args, progress)


def _method_object(args: argparse.Namespace, problem: Problem, budget: float | None) -> Any:
    """The method and its options, from the command line (--budget: segments, not reach's steps)."""
    from .core.methods import DEFAULT_BUDGET, Adaptive, Auto, Reach, Uniform

    budget = DEFAULT_BUDGET if budget is None else budget
    stop = not args.go_on
    if args.method == "uniform":
        transform = _transform(args, problem)
        return Uniform(
            search=args.search, bound=args.bound or "auto", alpha_x=number_arg(args.alpha_x, "--alpha-x"),
            alpha_u=number_arg(args.alpha_u, "--alpha-u"), transform=transform if transform is not None else "auto",
            budget=budget, stop_at_first=stop,
        )
    if args.method == "adaptive":
        return Adaptive(metric=args.metric, budget=budget, stop_at_first=stop)
    if args.method == "reach":
        return Reach()
    return Auto(budget=budget, stop_at_first=stop)


def _verify_with(args: argparse.Namespace, progress: _Progress) -> int:
    from .core.verify import verify

    problem = _load_problem(args)
    if problem.n + problem.m > LARGE_PROBLEM:
        progress.stage_first = 1.0
    budget = number_arg(args.budget, "--budget")
    if budget is not None and budget <= 0:
        raise CLIError("--budget must be > 0")
    method = _method_object(args, problem, budget)
    if args.out:  # fail before the run, not after it
        try:
            with open(args.out, "a", encoding="utf-8"):
                pass
        except OSError as exc:
            raise CLIError(f"--out {args.out}: cannot write: {exc.strerror}") from None
    command_start, progress.start = progress.start, time.perf_counter()  # progress counts from the run, as before
    result = verify(
        problem,
        number_arg(args.eps, "--eps"),
        method,
        progress=progress,
        time_limit=_remaining(number_arg(args.time_limit, "--time-limit"), command_start),
        notice=progress.notice,
    )
    progress.close()
    data = result.to_dict()
    if args.out:
        try:
            with open(args.out, "w", encoding="utf-8") as fh:
                json.dump(data, fh, indent=1)
        except OSError as exc:
            raise CLIError(f"--out {args.out}: cannot write: {exc.strerror}") from None
    print(json.dumps(data, indent=2) if args.json else format_result(result))
    return 0


#: perf_counter() at the start of this process when it runs as the ``rc-verifier`` command (None when main()
#: is called in-process, e.g. by tests): --time-limit then also covers the interpreter's start-up and imports
_PROCESS_START: float | None = None


def _process_age() -> float:
    """Seconds since this process started (Linux /proc; 0 where that cannot be read)."""
    try:
        with open("/proc/self/stat", encoding="ascii") as fh:
            fields = fh.read().rsplit(")", 1)[1].split()
        with open("/proc/uptime", encoding="ascii") as fh:
            uptime = float(fh.read().split()[0])
        return max(0.0, uptime - int(fields[19]) / os.sysconf("SC_CLK_TCK"))
    except (OSError, ValueError, IndexError):
        return 0.0


#: seconds of a --time-limit kept for what follows the run (the report, the interpreter's exit: 0.4-0.5 s measured
#: after an auto run on the cart-pole) when the limit is at least 10× this
EXIT_RESERVE_S = 0.3


def _remaining(limit: float | None, start: float) -> float | None:
    """--time-limit counts from the start of the command: what reading the problem took is spent (and, for the
    installed command, the interpreter's start-up and imports: about 1 s of a plain run here)."""
    if _PROCESS_START is not None:
        start = min(start, _PROCESS_START)
    if limit is None or limit <= 0:
        return limit  # verify names a bad value
    reserve = EXIT_RESERVE_S if limit >= 10 * EXIT_RESERVE_S else 0.0
    return max(0.05, limit - reserve - (time.perf_counter() - start))


def cmd_demo(args: argparse.Namespace) -> int:
    """Verify every paper problem at its ε of §5 with the paper's (uniform) method, then adaptive, and print the tables."""
    from .core.registry import get_problem, problem_names
    from .core.verify import verify

    names = args.names or [n for n in problem_names()]
    print(f"{'problem':<14} {'verdict':<13} {'ε':>6} {'robust.':>9} {'α_x':>10} {'α_u':>10} {'λ':>10} {'γ':>10} {'segments':>9} {'time s':>7}")
    for name in names:
        r = verify(get_problem(name), method="uniform")  # the table's α_x, λ, γ are the uniform search's
        print(
            f"{name:<14} {r.verdict.value:<13} {r.eps:>6g} {r.robustness:>9.4g} {r.alpha_x:>10.3g} {r.alpha_u:>10.3g} "
            f"{r.rc_lambda:>10.4g} {r.rc_gamma:>10.4g} {r.counts.get('segments', 0) + r.counts.get('probe_segments', 0):>9} {r.wall_time:>7.3f}"
        )
    print()
    print("the same problems with --method adaptive (sensitivities, local bounds, refinement; docs/adaptive.md):")
    print(f"{'problem':<14} {'verdict':<13} {'ε':>6} {'cells':>7} {'depth':>6} {'certified':>10} {'segments':>9} {'time s':>7}")
    for name in names:
        r = verify(get_problem(name), method="adaptive")
        cov = r.coverage or {}
        cells = r.counts.get("cells_certified", 0) + r.counts.get("cells_at_floor", 0) + r.counts.get("cells_open", 0)
        print(
            f"{name:<14} {r.verdict.value:<13} {r.eps:>6g} {cells:>7} {r.counts.get('max_depth', 0):>6} "
            f"{cov.get('certified_fraction', 0.0):>10.2%} {r.counts.get('segments', 0):>9} {r.wall_time:>7.3f}"
        )
    return 0


def cmd_replay(args: argparse.Namespace) -> int:
    """Replay a recorded bag with the engine; --check: exit 1 when a verdict differs from the recorded one."""
    from .replay import format_check, format_table, replay

    topics = {"params": args.params_topic, "bounds": args.bounds_topic, "status": args.status_topic, "config": args.config_topic}
    rep = replay(
        args.bag,
        topics=topics,
        problem=args.problem,
        eps=number_arg(args.eps, "--eps"),
        all_runs=args.all,
        out=args.out,
        require_statuses=args.check,
    )
    if args.json:
        print(json.dumps(rep.to_dict(), indent=2))
    else:
        print(format_table(rep))
        if args.check:
            print(format_check(rep))
    if rep.truncation is not None:
        kept = len(rep.rows) + len(rep.skipped)
        raise CLIError(f"{rep.truncation.describe(rep.start_ns)}; replayed the {kept} runs before the cut")
    return 1 if args.check and rep.differences else 0


def cmd_plot(args: argparse.Namespace) -> int:
    """A picture of a result JSON (explored trajectories, unsafe set, witness) or of a bag (verdict timeline)."""
    from .plot import plot

    if (args.x is None) != (args.y is None):
        raise CLIError("--x and --y go together")
    info = plot(args.source, args.output, x=args.x, y=args.y, problem_file=args.problem_file)
    print(f"wrote {args.output}: {info}")
    return 0


def cmd_node(args: argparse.Namespace, rest: list[str]) -> int:
    from .ros.node import main as node_main

    return int(node_main(rest) or 0)


def _common(p: argparse.ArgumentParser, with_eps: bool = True) -> None:
    p.add_argument("problem", nargs="?", help="a registered problem (see `rc-verifier problems`)")
    p.add_argument("--problem-file", help="a YAML problem file (or a Python module exposing PROBLEM)")
    if with_eps:
        p.add_argument("--eps", help="relaxation ε > 0 (default: the problem's)")
    p.add_argument("--tx", help="diagonal of T_x, comma-separated")
    p.add_argument("--tu", help="diagonal of T_u, comma-separated")
    p.add_argument("--tc", help="time scaling T_c")
    p.add_argument("--search", choices=["tree", "grid"], help="uniform method: tree (§3.1) or state-space grid (§3.2) search")
    p.add_argument("--mode", choices=["tree", "grid", "adaptive", "reach", "auto"], help=argparse.SUPPRESS)  # deprecated
    p.add_argument("--budget", help="work budget in integrated segments (default 2e7)")
    p.add_argument("--param", action="append", metavar="NAME=VALUE", help="set a controller parameter")
    p.add_argument("--input", action="append", metavar="NAME=LO,HI", help="set a disturbance bound")
    p.add_argument(
        "--bound",
        choices=["norm", "lognorm", "auto", "paper"],
        help="uniform method's growth bound: norm (the paper's Lipschitz constant), lognorm (the one-sided logarithmic "
        "norm), or auto: the cheaper (default: norm for bounds, auto for verify; paper: the old name of norm)",
    )


def build_parser() -> argparse.ArgumentParser:
    parser = _Parser(
        prog="rc-verifier",
        description="Sampling-based falsification and resolution-complete verification.",
        epilog=EPILOG,
        formatter_class=argparse.RawDescriptionHelpFormatter,
    )
    sub = parser.add_subparsers(dest="command", parser_class=_Parser)
    p = sub.add_parser("problems", help="list the registered problems")
    p.add_argument("--json", action="store_true")
    p = sub.add_parser("bounds", help="Lipschitz constants and RC coefficients (JSON)")
    _common(p)
    p = sub.add_parser("verify", help="decide the ε-relaxed problem")
    _common(p)
    p.add_argument("--alpha-x", help="state dispersion α_x (default: chosen)")
    p.add_argument("--alpha-u", help="input dispersion α_u (default: chosen)")
    p.add_argument("--json", action="store_true", help="print the result as JSON")
    p.add_argument("--out", help="also save the result as JSON to this file")
    p.add_argument("--go-on", action="store_true", help="do not stop at the first genuine counterexample")
    p.add_argument(
        "--method",
        choices=["auto", "uniform", "adaptive", "reach"],
        default=None,
        help="auto (default): a cheap uniform search, a falsification probe, then reach and adaptive until one decides; "
        "uniform: the paper's search at the RC dispersions (the default when --search, --alpha-x, --alpha-u, --tx/--tu/--tc "
        "or --bound is given: those are its options); adaptive: local bounds, refine only where needed; "
        "reach: set-based reachability with zonotopes (docs/reach.md)",
    )
    p.add_argument(
        "--time-limit",
        help="stop after this many seconds: adaptive reports what is certified, uniform how far it got (inconclusive); "
        "without one, a uniform run predicted to take more than $RC_VERIFIER_MAX_SECONDS (default 3600) is refused",
    )
    p.add_argument(
        "--metric",
        choices=["auto", "identity", "scaled", "lyapunov"],
        default="auto",
        help="adaptive only: the norm deviations are measured in (default: the narrowest bound)",
    )
    p = sub.add_parser("demo", help="verify the built-in problems and print a table")
    p.add_argument("names", nargs="*")
    sub.add_parser("node", help="run the ROS 2 node (arguments go to rclpy)", add_help=False)
    p = sub.add_parser("replay", help="rerun the engine on a recorded bag (no ROS needed)")
    p.add_argument("bag", help="a rosbag2 bag (directory, mcap or sqlite3 storage) or a bare .mcap file (the node's run log)")
    p.add_argument("--params-topic", help="ControllerParams topic (default /rc_verifier/controller_params)")
    p.add_argument("--bounds-topic", help="DisturbanceBounds topic (default /rc_verifier/disturbance_bounds)")
    p.add_argument("--status-topic", help="VerificationStatus topic (default /rc_verifier/status)")
    p.add_argument("--config-topic", help="the node's configuration topic (default /rc_verifier/config)")
    p.add_argument("--problem", help="use this registered problem instead of the recorded one (needed when the bag has no configuration)")
    p.add_argument("--eps", help="replay at this ε instead of the recorded one")
    p.add_argument("--all", action="store_true", help="rerun every input, also those the node superseded")
    p.add_argument("--check", action="store_true", help="exit 1 when a replayed verdict differs from the recorded one")
    p.add_argument("--json", action="store_true", help="print the rows as JSON")
    p.add_argument("--out", help="write the inputs and replayed statuses to this new bag (default: BAG_replay next to BAG)")
    from .region_cli import add_parser as add_region_parser

    add_region_parser(sub)
    p = sub.add_parser("plot", help="draw a result JSON (trajectories, unsafe set, witness) or a bag (verdict timeline) as PNG")
    p.add_argument("source", help="a result JSON (`verify --out`) or a bag")
    p.add_argument("-o", "--output", required=True, help="the PNG file to write")
    p.add_argument("--x", help="state on the horizontal axis (default: the problem's plot plane)")
    p.add_argument("--y", help="state on the vertical axis")
    p.add_argument("--problem-file", help="the problem file of a result whose problem is not registered")
    return parser


def _cmd_region(args: argparse.Namespace) -> int:
    from .region_cli import run

    return run(args)


def main(argv: Sequence[str] | None = None) -> int:
    global _PROCESS_START
    if argv is None:  # the installed command: its time limit counts from the process's start
        _PROCESS_START = time.perf_counter() - min(_process_age(), 30.0)
    argv = list(sys.argv[1:] if argv is None else argv)
    try:
        if argv[:1] == ["node"]:
            return cmd_node(argparse.Namespace(), argv[1:])
        parser = build_parser()
        args = parser.parse_args(argv)
        if args.command is None:
            parser.print_help()
            return 2
        handler = {
            "problems": cmd_problems,
            "bounds": cmd_bounds,
            "verify": cmd_verify,
            "demo": cmd_demo,
            "replay": cmd_replay,
            "plot": cmd_plot,
            "region": _cmd_region,
        }[args.command]
        return handler(args)
    except RCVerifierError as exc:
        print(f"rc-verifier: error: {_one_line(exc)}", file=sys.stderr)
        return 2
    except Cancelled:
        print("rc-verifier: cancelled", file=sys.stderr)
        return 130
    except KeyboardInterrupt:
        print("rc-verifier: interrupted", file=sys.stderr)
        return 130
    except BrokenPipeError:  # e.g. `rc-verifier verify ... | head`: not an error of ours
        import os

        os.dup2(os.open(os.devnull, os.O_WRONLY), sys.stdout.fileno())
        return 0
    except MemoryError as exc:  # numpy's _ArrayMemoryError too: the run asked for more than the machine has
        detail = f": {_one_line(exc)}" if str(exc) else ""
        print(
            f"rc-verifier: error: out of memory in {_command(argv)}{detail} (use a smaller problem: a larger ε, a smaller "
            "horizon, or set $RC_VERIFIER_MAX_MEMORY lower so that such runs are refused up front)",
            file=sys.stderr,
        )
        return 2
    except Exception as exc:  # RecursionError and every bug: one line, never a traceback
        print(f"rc-verifier: internal error in {_command(argv)}: {type(exc).__name__}: {_one_line(exc)} (please report)",
              file=sys.stderr)
        return 3


def _one_line(exc: BaseException) -> str:
    """An exception's message on one line (a multi-line message would look like a dump)."""
    text = " ".join(str(exc).split())
    return text if len(text) <= 2000 else text[:2000] + " …"


def _command(argv: Sequence[str]) -> str:
    return next((a for a in argv if not a.startswith("-")), "rc-verifier")


if __name__ == "__main__":
    sys.exit(main())
