"""Event ordering and input acceptance: the bag's configurations and inputs as the node took them, one row per candidate run.

Order: an input goes just before the first status naming its seq (the RUNNING or ERROR status the
node published in the callback that took it), else at its log time; configurations first when
times tie. Inputs sent back to back on two topics may reach a recorder in another order than the
node took them; the statuses tell.

Acceptance: every ControllerParams / DisturbanceBounds message counts (params_seq / bounds_seq,
1-based, bad ones too) and is complete relative to the defaults. A bad message is an ERROR row
naming the field; nothing else changes. A configuration for another problem drops the inputs.
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from dataclasses import replace
from typing import Any

from rc_verifier.bagio import BagReader, Record, ns_of
from rc_verifier.core.errors import RCVerifierError
from rc_verifier.inputs import Inputs
from rc_verifier.runconfig import accept as accept_input

from .model import ERROR, Config, Row, _fmt

#: one event: (time, tie order: configurations first, kind 'config' | 'params' | 'bounds', Config or Record)
Event = tuple[int, int, str, Any]


def order_events(configs: Sequence[Config], by_role: Mapping[str, Sequence[Record]], statuses: Sequence[tuple[int, Any]]) -> list[Event]:
    """The configurations and inputs in the order the node took them (module docstring)."""
    first_ref: dict[tuple[str, int], int] = {}
    for t, s in statuses:
        for role, seq in (("params", int(s.params_seq)), ("bounds", int(s.bounds_seq))):
            if seq:
                first_ref.setdefault((role, seq), t)
    events: list[Event] = [(c.time_ns, 0, "config", c) for c in configs]
    for role in ("params", "bounds"):
        events += [(first_ref.get((role, k), r.time_ns + 1) - 1, 1, role, r) for k, r in enumerate(by_role.get(role, []), 1)]
    events.sort(key=lambda e: (e[0], e[1]))
    return events


def candidate_rows(reader: BagReader, events: Sequence[Event]) -> list[Row]:
    """One row per run the node started (not yet run) and per bad input (an ERROR row), in event order."""
    rows: list[Row] = []
    config: Config | None = None
    inputs = Inputs()
    version = -1
    rx = {"params": 0, "bounds": 0}
    next_run = 0

    def candidate(t: int, src: str, trigger: str) -> None:
        nonlocal next_run
        assert config is not None
        next_run += 1
        rows.append(Row(t, src, trigger, "", version, inputs.params_seq, inputs.bounds_seq, config, inputs, run_id=next_run))

    for _, _, kind, item in events:
        t = item.time_ns
        if kind == "config":
            new: Config = item
            if config is not None and new.problem.name != config.problem.name:
                inputs = Inputs()  # the node drops messages for the old problem; the seqs go on counting
            config, version = new, version + 1
            if new.next_run_id is not None:
                next_run = new.next_run_id - 1
            if new.starts_run:
                candidate(t, "start-up" if version == 0 else "config", "start-up" if version == 0 else "configuration change")
            continue
        assert config is not None
        rec: Record = item
        msg = reader.decode(rec)
        rx[kind] += 1
        seq, stamp = rx[kind], ns_of(msg.header.stamp)
        try:  # the node's one acceptance of an input (rc_verifier.runconfig.accept)
            if kind == "params":
                new_inputs = accept_input(config.run, inputs, param_names=list(msg.names), param_values=[float(v) for v in msg.values],
                                          params_at=(seq, stamp))
            else:
                new_inputs = accept_input(config.run, inputs, input_names=list(msg.names), lower=[float(v) for v in msg.lower],
                                          upper=[float(v) for v in msg.upper], bounds_at=(seq, stamp))
        except RCVerifierError as exc:
            what = "ControllerParams" if kind == "params" else "DisturbanceBounds"
            if kind == "params":
                shown = " ".join(f"{n}={_fmt(float(v))}" for n, v in zip(msg.names, msg.values))
                answered = replace(inputs, params_seq=seq, params_stamp=stamp)
            else:
                shown = " ".join(f"{n}=[{_fmt(float(lo))}, {_fmt(float(hi))}]" for n, lo, hi in zip(msg.names, msg.lower, msg.upper))
                answered = replace(inputs, bounds_seq=seq, bounds_stamp=stamp)
            rows.append(Row(t, kind, f"{what} #{seq}", shown or "(empty)", version, answered.params_seq, answered.bounds_seq, config,
                            answered, run_id=0, verdict=ERROR, detail=str(exc)))
            continue
        inputs = new_inputs
        candidate(t, kind, f"{'ControllerParams' if kind == 'params' else 'DisturbanceBounds'} #{seq}")
    return rows
