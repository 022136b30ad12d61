"""What a replay writes: the VerificationStatus of a row, the output bag (inputs, configurations, replayed statuses), the tables."""

from __future__ import annotations

import math
from collections.abc import Mapping, Sequence
from pathlib import Path
from typing import Any

import numpy as np

from rc_verifier.bagio import (
    CONFIG_TYPE,
    REPLAY_MARK,
    STATUS_TYPE,
    BagReader,
    BagWriter,
    OutTopic,
    Record,
    header_msg,
    latched_qos,
    msg_class,
    prepare_out,
    string_msg,
    time_msg,
)
from rc_verifier.inputs import effective, to_float
from rc_verifier.status_codes import VERDICT_CODES

from .model import DEFAULT_TOPICS, ERROR, LABELS, Config, Replay, Row


def _arr(values: Sequence[float]) -> np.ndarray:
    return np.asarray([float(v) for v in values], dtype=np.float64)


def status_msg(row: Row, stamp_ns: int) -> Any:
    """The VerificationStatus the node would have published for ``row`` (rosbags object of our typestore)."""
    r = row.result or {}
    counts, margin, summary, witness = r.get("counts") or {}, r.get("margin") or {}, r.get("problem_summary") or {}, r.get("witness")
    params, names, lower, upper = effective(row.config, row.inputs)
    if row.result is not None:
        params = {str(k): float(v) for k, v in (r.get("params") or {}).items()}
        box = r.get("input_box") or []
        names = [str(s) for s in summary.get("inputs", [])][: len(box)]
        lower, upper = [to_float(b[0]) for b in box], [to_float(b[1]) for b in box]

    def count(key: str) -> int:
        v = to_float(counts.get(key))
        return int(v) if math.isfinite(v) and v >= 0 else 0

    w_cls = msg_class("rc_verifier_msgs/msg/WitnessTrajectory")
    if witness:
        wit = w_cls(
            state_names=[str(s) for s in witness.get("state_names", [])],
            input_names=[str(s) for s in witness.get("input_names", [])],
            times=_arr(witness.get("times", [])),
            states=_arr([v for row_ in witness.get("states", []) for v in row_]),
            inputs=_arr([v for row_ in witness.get("inputs", []) for v in row_]),
            g=to_float(witness.get("g")),
            genuine=bool(witness.get("genuine", False)),
        )
    else:
        wit = w_cls(state_names=[], input_names=[], times=_arr([]), states=_arr([]), inputs=_arr([]), g=0.0, genuine=False)
    nan = math.nan
    number = (lambda key: to_float(r.get(key))) if row.result is not None else (lambda key: nan)
    verdict = VERDICT_CODES.get(row.verdict.lower(), VERDICT_CODES["error"])
    return msg_class(STATUS_TYPE)(
        header=header_msg(stamp_ns),
        verdict=verdict,
        verdict_label=LABELS[verdict],
        problem=row.config.problem.name,
        run_id=row.run_id,
        params_seq=row.params_seq,
        params_stamp=time_msg(row.inputs.params_stamp),
        bounds_seq=row.bounds_seq,
        bounds_stamp=time_msg(row.inputs.bounds_stamp),
        mode=str(r.get("mode", row.config.mode)),
        eps=to_float(r.get("eps")) if row.result is not None else row.config.eps,
        margin=to_float(margin.get("total")) if row.result is not None else nan,
        alpha_x=number("alpha_x"),
        alpha_u=number("alpha_u"),
        rc_lambda=number("lambda"),
        rc_gamma=number("gamma"),
        rc_sigma=number("sigma"),
        rc_lhs=number("rc_lhs"),
        l_x=number("L_x"),
        l_u=number("L_u"),
        lipschitz_source=str(r.get("lipschitz_source", "")),
        robustness=row.robustness,
        nodes=count("nodes"),
        segments=count("segments"),
        cells=count("cells"),
        compute_time=row.compute_time,
        detail=row.detail,
        param_names=list(params),
        param_values=_arr(list(params.values())),
        input_names=list(names),
        input_lower=_arr(lower),
        input_upper=_arr(upper),
        has_witness=bool(witness),
        witness=wit,
    )


def write_replay(out: Path, reader: BagReader, topics: Mapping[str, str | None], configs: Sequence[Config], rows: Sequence[Row],
                 by_role: Mapping[str, list[Record]], *, replace_old: bool) -> int:
    """A new rosbag2 bag (mcap, version 9): the recorded inputs and configurations, and the replayed statuses."""
    prepare_out(out, replace_old)
    writer = BagWriter(out, "mcap", {REPLAY_MARK: str(reader.path)})
    try:
        for role in ("params", "bounds"):
            name = topics.get(role)
            if name:
                info = reader.topics[name]
                writer.add_topic(OutTopic(name, info.msgtype, info.qos, info.msgdef if info.msgdef_format == "ros2msg" else "", info.digest))
        config_topic = topics.get("config") or DEFAULT_TOPICS["config"]
        status_topic = topics.get("status") or DEFAULT_TOPICS["status"]
        writer.add_topic(OutTopic(config_topic, CONFIG_TYPE, (latched_qos(),)))
        writer.add_topic(OutTopic(status_topic, STATUS_TYPE, (latched_qos(),)))
        items: list[tuple[int, int, str, Any, bool]] = []
        for role in ("params", "bounds"):
            items += [(r.time_ns, 1, r.topic, r.raw, True) for r in by_role.get(role, [])]
        items += [(c.time_ns, 0, config_topic, string_msg(c.text), False) for c in configs]
        for row in rows:
            done_at = row.time_ns + (int(row.compute_time * 1e9) if math.isfinite(row.compute_time) else 0)
            items.append((done_at, 2, status_topic, status_msg(row, done_at), False))
        items.sort(key=lambda i: (i[0], i[1]))
        for t, _, topic, payload, raw in items:
            if raw:
                writer.write_raw(topic, t, payload)
            else:
                writer.write(topic, t, payload)
    finally:
        writer.close()
    return writer.count


# ---------------------------------------------------------------------------------------- output


def _g(value: float, width: int, digits: int = 4) -> str:
    return f"{value:>{width}.{digits}f}" if math.isfinite(value) else f"{'-':>{width}}"


def format_table(rep: Replay) -> str:
    """One line per run (and bad input): time, run, trigger, what changed, verdict, robustness, compute time, recorded."""
    rule = {
        "all": "rerunning every input (--all)",
        "recorded verdicts": "rerunning the runs the node answered (recorded verdicts)",
        "timing": "no statuses in the bag: rerunning the inputs not superseded within their run time",
    }[rep.rule]
    head = f"replay of {rep.bag} ({rep.storage}); configuration from {rep.config_source}; {rule}"
    width = max([len(r.changed) for r in rep.rows] + [14])
    trig = max([len(r.trigger) for r in rep.rows] + [7])
    columns = f"{'verdict':<12} {'robustness':>10} {'compute s':>9}  recorded"
    lines = [head, f"{'time s':>8} {'run':>4}  {'trigger':<{trig}}  {'inputs changed':<{width}}  {columns}"]
    for r in rep.rows:
        rec = r.recorded["verdict"] if r.recorded else "-"
        mark = "" if r.match is not False else f"  << differs{': replayed ' + r.mismatch if r.mismatch else ''}"
        lines.append(
            f"{max(r.time_ns - rep.start_ns, 0) / 1e9:>8.3f} {r.run_id:>4}  {r.trigger:<{trig}}  {r.changed:<{width}}  {r.verdict:<12} "
            f"{_g(r.robustness, 10)} {_g(r.compute_time, 9, 3)}  {rec}{mark}"
        )
        if r.verdict == ERROR:
            lines.append(f"{'':>15}-> {r.detail}")
    for r in rep.skipped:
        lines.append(f"skipped: {r.trigger} at {(r.time_ns - rep.start_ns) / 1e9:.3f} s ({r.changed}): {r.skipped}")
    for r in rep.missing:
        lines.append(_missing_line(r, rep.start_ns))
    for w in rep.warnings:
        lines.append(f"note: {w}")
    if rep.out:
        lines.append(f"wrote {rep.out} ({rep.out_messages} messages: the inputs, the configurations and the replayed statuses)")
    return "\n".join(lines)


def _missing_line(r: Row, start: int) -> str:
    assert r.recorded is not None
    return (
        f"differs: recorded {r.recorded['verdict']} of run {r.run_id} (params #{r.params_seq}, bounds #{r.bounds_seq}) at "
        f"{(r.time_ns - start) / 1e9:.3f} s has no replayed run: {r.missing}"
    )


def format_check(rep: Replay) -> str:
    """The gate's verdict: it passes only when every recorded final verdict was replayed and agrees."""
    compared = [r for r in rep.rows if r.match is not None]
    if not rep.differences:
        return f"check: all {len(compared)} replayed verdicts match the recorded ones"
    if rep.missing:
        replayed = len(rep.differences) - len(rep.missing)
        lines = [
            f"check: {len(rep.differences)} of {len(compared) + len(rep.missing)} recorded verdicts are not reproduced "
            f"({replayed} replayed differently, {len(rep.missing)} not replayed at all):"
        ]
    else:
        lines = [f"check: {len(rep.differences)} of {len(compared)} replayed verdicts differ from the recorded ones:"]
    for r in rep.differences:
        assert r.recorded is not None
        if r.missing:
            lines.append(f"  {_missing_line(r, rep.start_ns)}")
            continue
        lines.append(
            f"  differs: run {r.run_id} at {(r.time_ns - rep.start_ns) / 1e9:.3f} s ({r.trigger}; params #{r.params_seq}, "
            f"bounds #{r.bounds_seq}): recorded {r.recorded['verdict']}, replayed {r.verdict}"
            + (f", but not the recorded run: replayed {r.mismatch}" if r.mismatch else "")
        )
    return "\n".join(lines)


def default_out(bag: Path) -> Path:
    """BAG_replay next to the bag (a directory: a rosbag2 bag)."""
    stem = bag.name[: -len(bag.suffix)] if bag.is_file() and bag.suffix else bag.name
    return bag.parent / f"{stem}_replay"
