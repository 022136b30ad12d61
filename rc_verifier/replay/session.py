"""``replay()``: one bag, from reading to the comparison with the recorded verdicts (the steps live in their modules)."""

from __future__ import annotations

import math
from collections.abc import Mapping
from pathlib import Path

from rc_verifier.bagio import BagReader, Record, is_replay_output, prepare_out
from rc_verifier.status_codes import is_final

from .configs import configurations
from .events import candidate_rows, order_events
from .model import DEFAULT_TOPICS, Replay, ReplayError
from .output import default_out, write_replay
from .rule import judge
from .topics import _require_cited_inputs, resolve_topics


def replay(
    bag: str | Path,
    *,
    topics: Mapping[str, str | None] | None = None,
    problem: str | None = None,
    eps: float | None = None,
    all_runs: bool = False,
    out: str | Path | None = None,
    write: bool = True,
    require_statuses: bool = False,
) -> Replay:
    """Replay ``bag`` (see :mod:`rc_verifier.replay`); write the inputs and replayed statuses to ``out`` (default BAG_replay)."""
    if eps is not None and not (math.isfinite(eps) and eps > 0):
        raise ReplayError(f"--eps must be a finite number > 0, got {eps}")
    path = Path(bag)
    out_path = Path(out) if out else default_out(path)
    if write and out_path.exists() and not is_replay_output(out_path):
        prepare_out(out_path, True)  # refuses, before any work
    reader = BagReader(path)
    chosen, warnings = resolve_topics(reader, topics or {})
    start = reader.start_ns
    role_of = {t: role for role, t in chosen.items() if t}
    by_role: dict[str, list[Record]] = {role: [] for role in role_of.values()}
    for record in reader.messages(role_of):  # only the topics replayed, streamed in log-time order
        by_role[role_of[record.topic]].append(record)

    statuses = [(r.time_ns, reader.decode(r)) for r in by_role.get("status", [])]
    _require_cited_inputs(reader, chosen, statuses)
    # label: old numbering too; UNKNOWN answers a run the node's lifecycle paused: no verdict to compare
    final = [(t, s) for t, s in statuses if is_final(int(s.verdict), s.verdict_label)]
    if require_statuses and not final:
        where = chosen["status"] or DEFAULT_TOPICS["status"]
        raise ReplayError(f"--check: {path} has no final VerificationStatus on {where} to compare with")

    configs, source = configurations(reader, chosen, by_role, statuses, final, problem, eps, warnings)
    rows = candidate_rows(reader, order_events(configs, by_role, statuses))
    verdicts = judge(rows, final, configs, chosen, by_role, start=start, all_runs=all_runs,
                     same_problem=problem is None, same_eps=problem is None and eps is None)
    result = Replay(
        bag=str(path),
        storage=reader.storage,
        topics=chosen,
        config_source=source,
        start_ns=start,
        rule=verdicts.rule,
        rows=verdicts.done,
        skipped=verdicts.skipped,
        unmatched=verdicts.unmatched,
        recorded_count=len(final),
        truncation=reader.truncation,
        warnings=warnings,
        missing=verdicts.missing,
    )
    if write:
        result.out = str(out_path)
        result.out_messages = write_replay(out_path, reader, chosen, configs, verdicts.done, by_role, replace_old=True)
    return result
