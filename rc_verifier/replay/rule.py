"""The replay rule (the gate): which runs are rerun, and how each replayed verdict is matched with the recorded one.

* With recorded final statuses: exactly the runs the node answered, matched by (configuration,
  params_seq, bounds_seq); runs after the last recorded final status by the timing rule.
* Without: a run is skipped when the next run-starting input arrived before the replayed run would
  have finished (cancelled once its compute time here exceeds the recorded gap).
* ``all_runs``: every run.

A recorded final verdict that no replayed run answers is a difference (with why), and a matched run
must be that run: its problem, ε, method (or old mode), parameters and input box are compared with the recorded ones.
"""

from __future__ import annotations

import math
import time
from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from typing import Any

from rc_verifier.bagio import Record
from rc_verifier.core.auto import ANYTIME_LIMIT_S, ANYTIME_MODES
from rc_verifier.core.errors import Cancelled, RCVerifierError
from rc_verifier.core.result import num
from rc_verifier.inputs import Inputs, effective, to_float
from rc_verifier.status_codes import label_of

from .model import DEFAULT_TOPICS, ERROR, Config, Row, _fmt
from .output import status_msg


def _changes(before: tuple[Config, dict[str, float], dict[str, tuple[float, float]]] | None, config: Config,
             params: dict[str, float], box: dict[str, tuple[float, float]]) -> str:
    """What differs from the previous run's configuration and inputs ('' if nothing)."""
    parts: list[str] = []
    if before is None or before[0].problem.name != config.problem.name:
        parts.append(f"problem={config.problem.name}" if before is not None else "")
        parts += [f"{k}={_fmt(v)}" for k, v in params.items()]
        parts += [f"{k}=[{_fmt(lo)}, {_fmt(hi)}]" for k, (lo, hi) in box.items()]
        if before is None:
            parts.append(f"eps={_fmt(config.eps)}")
        return " ".join(p for p in parts if p)
    old, old_params, old_box = before
    for label, a, b in (("eps", old.eps, config.eps), ("budget", old.budget, config.budget)):
        if a != b:
            parts.append(f"{label}={_fmt(b)}")
    if old.run.run_method != config.run.run_method:
        parts.append(f"method={config.run.run_method}")
    if old.run.run_search != config.run.run_search and config.run.run_search:
        parts.append(f"search={config.run.run_search}")
    parts += [f"{k}={_fmt(v)}" for k, v in params.items() if old_params.get(k) != v]
    parts += [f"{k}=[{_fmt(lo)}, {_fmt(hi)}]" for k, (lo, hi) in box.items() if old_box.get(k) != (lo, hi)]
    return " ".join(parts)


def _run_engine(row: Row, cancel_after: float | None) -> None:
    """Verify ``row``'s problem as the node's worker does; a cancelled run leaves ``row.skipped`` set."""
    from rc_verifier.core.verify import verify

    c = row.config
    params, names, lower, upper = effective(c.run, row.inputs)
    started = time.perf_counter()

    def cancel() -> bool:
        return cancel_after is not None and time.perf_counter() - started > cancel_after

    try:
        problem = c.problem.with_params(params).with_input_box(lower, upper, names)
        time_limit = ANYTIME_LIMIT_S if c.run.run_method in ANYTIME_MODES else None  # what the node's worker gives such runs
        result = verify(problem, c.eps, c.run.method_object(), cancel=cancel, time_limit=time_limit).to_dict()  # as the worker
    except Cancelled:
        assert cancel_after is not None
        row.skipped = (
            f"superseded: the next input arrived {cancel_after * 1e3:.0f} ms later, before the replayed run finished"
        )
        return
    except RCVerifierError as exc:
        row.verdict, row.detail = ERROR, f"problem {c.problem.name!r}: {type(exc).__name__}: {exc}"
        row.compute_time = time.perf_counter() - started
        return
    except Exception as exc:  # an engine bug: an ERROR row, as the node's worker reports it
        row.verdict, row.detail = ERROR, f"problem {c.problem.name!r}: internal error {type(exc).__name__}: {exc}"
        row.compute_time = time.perf_counter() - started
        return
    row.result = result
    row.verdict = str(result["verdict"]).upper()
    row.robustness = to_float(result.get("robustness"))
    row.compute_time = float(result.get("wall_time", time.perf_counter() - started))
    row.detail = str(result.get("message", ""))


def _status_summary(s: Any) -> dict[str, Any]:
    return {
        "run_id": int(s.run_id),
        "verdict": label_of(int(s.verdict), s.verdict_label),
        "robustness": num(float(s.robustness)),
        "compute_time": num(float(s.compute_time)),
        "params_seq": int(s.params_seq),
        "bounds_seq": int(s.bounds_seq),
        "detail": str(s.detail),
    }


def _version_of(status: Any, t: int, configs: Sequence[Config]) -> int:
    """Index of the configuration a recorded status was produced under (by run id, else by time)."""
    run_id = int(status.run_id)
    if run_id > 0 and configs and all(c.next_run_id is not None for c in configs):
        versions = [i for i, c in enumerate(configs) if (c.next_run_id or 0) <= run_id]
        return versions[-1] if versions else 0
    versions = [i for i, c in enumerate(configs) if c.time_ns <= t]
    return versions[-1] if versions else 0


def _decide(
    rows: list[Row], recorded: Mapping[tuple[int, int, int], tuple[int, Any]], final: Sequence[tuple[int, Any]], all_runs: bool
) -> tuple[list[Row], list[Row]]:
    """Rerun the rows the rule selects (module docstring), in order: (rows done, rows skipped as superseded)."""
    last_final = max((t for t, _ in final), default=None)
    run_times = [r.time_ns for r in rows if not r.verdict]  # rows are in event order
    done: list[Row] = []
    skipped: list[Row] = []
    n_run = 0
    previous: tuple[Config, dict[str, float], dict[str, tuple[float, float]]] | None = None
    for row in rows:
        hit = recorded.get(row.key)
        row.recorded = _status_summary(hit[1]) if hit else None
        if row.verdict:  # a bad input: answered at once, as the node does
            done.append(row)
            continue
        n_run += 1
        if hit is not None:
            row.run_id = int(hit[1].run_id)
        gap = (run_times[n_run] - row.time_ns) / 1e9 if n_run < len(run_times) else None
        if all_runs:
            _run_engine(row, None)
        elif final and (hit is not None or (last_final is not None and row.time_ns <= last_final)):
            if hit is None:
                row.skipped = "superseded: the recorded node answered no verdict for it"
            else:
                _run_engine(row, None)
        else:
            _run_engine(row, max(gap, 0.0) if gap is not None else None)
        params, names, lower, upper = effective(row.config.run, row.inputs)
        state = (row.config, params, {n: (lo, hi) for n, lo, hi in zip(names, lower, upper)})
        row.changed = _changes(previous, *state) or "(no change)"  # against the last run that was rerun
        if not row.skipped:
            previous = state
        (skipped if row.skipped else done).append(row)
    return done, skipped

def _same(a: Sequence[Any], b: Sequence[Any]) -> bool:
    """Exact equality of two recorded sequences (NaN equal to NaN): the replay reads the very numbers the node used."""
    if len(a) != len(b):
        return False
    for x, y in zip(a, b):
        if isinstance(x, str) or isinstance(y, str):
            if str(x) != str(y):
                return False
        elif not (float(x) == float(y) or (math.isnan(float(x)) and math.isnan(float(y)))):
            return False
    return True


def _mismatch(row: Row, recorded: Any, *, same_problem: bool, same_eps: bool) -> str:
    """What of the recorded run's problem, ε, method (or old mode) and effective inputs differs from the replayed run's ('' if nothing).

    Why: matching by (configuration, params_seq, bounds_seq) alone would let a bag that lost a
    configuration message (or reordered inputs) pass with verdicts that happen to agree: the replayed
    status is compared field by field with the recorded one, as the node would have published it.
    The problem and ε are not compared when the command line replaced them (--problem, --eps).
    """
    mine = status_msg(row, 0)
    parts: list[str] = []
    if same_problem and str(recorded.problem) and str(recorded.problem) != str(mine.problem):
        parts.append(f"problem {mine.problem} (recorded {recorded.problem})")
    eps = float(recorded.eps)
    if same_eps and math.isfinite(eps) and eps != float(mine.eps):
        parts.append(f"eps {_fmt(float(mine.eps))} (recorded {_fmt(eps)})")
    # statuses recorded before VerificationStatus.method have none (nor has a typestore older than it)
    recorded_method, mine_method = str(getattr(recorded, "method", "")), str(getattr(mine, "method", ""))
    if same_problem and recorded_method and recorded_method != mine_method:
        parts.append(f"method {mine_method} (recorded {recorded_method})")
    elif same_problem and str(recorded.mode) and str(recorded.mode) != str(mine.mode):
        parts.append(f"mode {mine.mode} (recorded {recorded.mode})")
    if same_problem:
        for label, a, b in (
            ("parameters", [*mine.param_names, *mine.param_values], [*recorded.param_names, *recorded.param_values]),
            ("input box", [*mine.input_names, *mine.input_lower, *mine.input_upper],
             [*recorded.input_names, *recorded.input_lower, *recorded.input_upper]),
        ):
            if len(b) and not _same(a, b):
                n = len(a) // (2 if label == "parameters" else 3) if a else 0
                parts.append(f"{label} {_listing(a, n, label)} (recorded {_listing(b, len(b) // (2 if label == 'parameters' else 3), label)})")
    return "; ".join(parts)


def _listing(values: Sequence[Any], n: int, label: str) -> str:
    names, rest = list(values[:n]), list(values[n:])
    if label == "parameters":
        return " ".join(f"{k}={_fmt(float(v))}" for k, v in zip(names, rest))
    lower, upper = rest[: len(names)], rest[len(names):]
    return " ".join(f"{k}=[{_fmt(float(lo))}, {_fmt(float(hi))}]" for k, lo, hi in zip(names, lower, upper))


def _why_unanswered(key: tuple[int, int, int], chosen: Mapping[str, str | None], counts: Mapping[str, int], n_configs: int) -> str:
    """Why a recorded final verdict has no replayed run (for its difference line)."""
    version, params_seq, bounds_seq = key
    absent = [
        f"{what} #{seq} is not in the bag ({chosen.get(role) or DEFAULT_TOPICS[role]} holds {counts[role]} "
        f"message{'s' if counts[role] != 1 else ''})"
        for role, seq, what in (("params", params_seq, "ControllerParams"), ("bounds", bounds_seq, "DisturbanceBounds"))
        if seq > counts[role]
    ]
    if absent:
        return "its " + "; its ".join(absent)
    return (
        f"no replayed run has its inputs (configuration #{version + 1} of {n_configs}, ControllerParams #{params_seq}, "
        f"DisturbanceBounds #{bounds_seq})"
    )



@dataclass
class Judgement:
    """What the rule decided: the rows rerun (and bad inputs), those skipped, and the recorded verdicts left unanswered."""

    rule: str  # 'all' | 'recorded verdicts' | 'timing'
    done: list[Row]
    skipped: list[Row]
    unmatched: list[dict[str, Any]]
    missing: list[Row]


def judge(
    rows: list[Row],
    final: Sequence[tuple[int, Any]],
    configs: Sequence[Config],
    chosen: Mapping[str, str | None],
    by_role: Mapping[str, Sequence[Record]],
    *,
    start: int,
    all_runs: bool,
    same_problem: bool,
    same_eps: bool,
) -> Judgement:
    """Rerun what the rule selects and compare with the recorded final statuses (``same_*``: compare problem / ε)."""
    # recorded answers, by (configuration, params_seq, bounds_seq); a second one for the same key is kept aside
    recorded: dict[tuple[int, int, int], tuple[int, Any]] = {}
    unanswered: list[tuple[tuple[int, int, int], int, Any, str]] = []
    for t, s in final:
        key = (_version_of(s, t, configs), int(s.params_seq), int(s.bounds_seq))
        if key in recorded:
            t0, s0 = recorded[key]
            if int(s0.run_id) == int(s.run_id) and label_of(int(s0.verdict), s0.verdict_label) == label_of(int(s.verdict), s.verdict_label):
                continue  # the same answer recorded twice (a latched status delivered again)
            unanswered.append((key, t, s, f"a second final status for the inputs that run {int(s0.run_id)} answered at "
                                          f"{(t0 - start) / 1e9:.3f} s; one replayed run cannot reproduce both"))
            continue
        recorded[key] = (t, s)
    rule = "all" if all_runs else "recorded verdicts" if final else "timing"
    done, skipped = _decide(rows, recorded, final, all_runs)
    for row in done:
        hit = recorded.get(row.key)
        if hit is not None and row.verdict:
            row.mismatch = _mismatch(row, hit[1], same_problem=same_problem, same_eps=same_eps)

    matched = {r.key for r in done if r.recorded is not None}
    counts = {role: len(by_role.get(role, [])) for role in ("params", "bounds")}
    for k, (t, s) in recorded.items():
        if k not in matched:
            unanswered.append((k, t, s, _why_unanswered(k, chosen, counts, len(configs))))
    unanswered.sort(key=lambda u: u[1])
    unmatched = [
        {**_status_summary(s), "time": (t - start) / 1e9, "config_index": k[0], "reason": why} for k, t, s, why in unanswered
    ]
    missing = [
        Row(t, "recorded", f"recorded run {int(s.run_id)}", "", k[0], k[1], k[2], configs[min(k[0], len(configs) - 1)],
            Inputs(params_seq=k[1], bounds_seq=k[2]), run_id=int(s.run_id), recorded=_status_summary(s), missing=why)
        for k, t, s, why in unanswered
    ]
    return Judgement(rule, done, skipped, unmatched, missing)
