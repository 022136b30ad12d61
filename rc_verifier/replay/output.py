"""What a replay writes: the VerificationStatus of a row, the output bag (inputs, configurations, replayed statuses), the tables."""

from __future__ import annotations

import dataclasses
import math
from collections.abc import Mapping, Sequence
from pathlib import Path
from typing import Any

import numpy as np

from rc_verifier.bagio import (
    CONFIG_TYPE,
    REPLAY_MARK,
    STATUS_TYPE,
    WITNESS_TYPE,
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
from rc_verifier.inputs import effective
from rc_verifier.status_codes import VERDICT_CODES
from rc_verifier.status_fields import StatusFields

from .model import DEFAULT_TOPICS, ERROR, Config, Replay, Row


def _arr(values: Sequence[float]) -> np.ndarray:
    return np.asarray([float(v) for v in values], dtype=np.float64)


#: float64[] fields, which rosbags' message classes hold as numpy arrays
_ARRAYS = frozenset({"param_values", "input_lower", "input_upper", "times", "states", "inputs"})


def status_fields(row: Row) -> StatusFields:
    """The VerificationStatus fields the node would have published for ``row`` (the one mapping, ``status_fields``)."""
    params, names, lower, upper = effective(row.config.run, row.inputs)
    run = row.config.run
    if row.result is not None:
        base = StatusFields.from_result(row.result)
    else:  # a bad input or a failed run: no result, the configuration's words
        base = StatusFields.blank(VERDICT_CODES["error"], run.problem.name, row.detail).replace(
            method=run.run_method, mode=row.config.mode, eps=run.eps, robustness=row.robustness, compute_time=row.compute_time
        )
    return base.for_run(row.run_id, row.inputs, params=params, input_names=names, lower=lower, upper=upper)


def _message(msgtype: str, values: Mapping[str, Any]) -> Any:
    """A rosbags message of our typestore from field values (fields its definition does not have are left out)."""
    cls = msg_class(msgtype)
    known = {f.name for f in dataclasses.fields(cls)}
    return cls(**{k: _arr(v) if k in _ARRAYS else v for k, v in values.items() if k in known})


def status_msg(row: Row, stamp_ns: int) -> Any:
    """The VerificationStatus the node would have published for ``row``: a rosbags adapter over :func:`status_fields`."""
    fields = status_fields(row)
    witness = fields.witness.message_fields() if fields.witness is not None else {
        "state_names": [], "input_names": [], "times": [], "states": [], "inputs": [], "g": 0.0, "genuine": False,  # rclpy's defaults
    }
    return _message(STATUS_TYPE, {
        **fields.message_fields(),
        "header": header_msg(stamp_ns),
        "params_stamp": time_msg(fields.params_stamp_ns),
        "bounds_stamp": time_msg(fields.bounds_stamp_ns),
        "witness": _message(WITNESS_TYPE, witness),
    })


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
        items += [(c.time_ns, 0, config_topic, string_msg(c.json()), False) for c in configs]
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
