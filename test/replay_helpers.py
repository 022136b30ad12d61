"""Shared by the replay tests (test_replay, test_replay_gate, test_plot): the sample bags, the CLI runner, MCAP rewriting."""

from __future__ import annotations

from collections.abc import Callable
from pathlib import Path

import pytest

from rc_verifier.cli import main

REPO = Path(__file__).resolve().parents[1]
BAGS = REPO / "bags"
LANE = BAGS / "lane_tuning"
SQLITE = BAGS / "lane_tuning_sqlite"
NODE_LOG = BAGS / "node_log.mcap"


def run(capsys: pytest.CaptureFixture[str], *argv: str) -> tuple[int, str, str]:
    """``rc-verifier ARGV`` in-process: (exit code, stdout, stderr)."""
    code = main(list(argv))
    captured = capsys.readouterr()
    return code, captured.out, captured.err


def one_error_line(err: str) -> str:
    """The one ``rc-verifier: error:`` line of ``err`` (fails on several lines or a traceback)."""
    lines = err.strip().splitlines()
    assert len(lines) == 1, err
    assert lines[0].startswith("rc-verifier: error: ") and "Traceback" not in err
    return lines[0]


def rewrite_mcap(src: Path, dst: Path, *, keep: Callable[[str, int], bool] = lambda topic, i: True,
                 retype: dict[str, tuple[str, bytes]] | None = None,
                 extra: Callable[[str, int, int, bytes], list[tuple[int, bytes]]] | None = None) -> Path:
    """``src`` rewritten as a complete MCAP file: messages ``keep(topic, i-th on that topic)`` keeps, channels of
    ``retype`` topics under another schema (name, text), and ``extra(topic, i, log_time, data)`` messages added.
    Metadata records are copied."""
    from mcap.records import Channel, Message, Metadata, Schema
    from mcap.stream_reader import StreamReader
    from mcap.writer import Writer

    retype = retype or {}
    with src.open("rb") as f, dst.open("wb") as out:
        writer = Writer(out)
        writer.start(profile="ros2", library="rc_verifier tests")
        schemas: dict[int, int] = {}
        channels: dict[int, tuple[int, str]] = {}
        seen: dict[str, int] = {}
        for record in StreamReader(f).records:
            if isinstance(record, Schema):
                schemas[record.id] = writer.register_schema(record.name, record.encoding, record.data)
            elif isinstance(record, Channel):
                sid = schemas.get(record.schema_id, 0)
                if record.topic in retype:
                    name, text = retype[record.topic]
                    sid = writer.register_schema(name, "ros2msg", text)
                cid = writer.register_channel(record.topic, record.message_encoding, sid, dict(record.metadata))
                channels[record.id] = (cid, record.topic)
            elif isinstance(record, Message):
                cid, topic = channels[record.channel_id]
                i = seen[topic] = seen.get(topic, -1) + 1
                if keep(topic, i):
                    writer.add_message(cid, record.log_time, record.data, record.publish_time, record.sequence)
                for t, data in extra(topic, i, record.log_time, bytes(record.data)) if extra else []:
                    writer.add_message(cid, t, data, t, 0)
            elif isinstance(record, Metadata):
                writer.add_metadata(record.name, dict(record.metadata))
        writer.finish()
    return dst
