"""A small rosbag2 recorder (rosbag2 itself is not on PyPI): raw rclpy subscriptions -> rosbags ``Writer``.

As rosbag2 does, each topic is subscribed with ``raw=True``: the callback gets the serialized CDR
bytes as they arrived, and those are written unchanged (no decoding, no re-encoding). Those bytes
decode with rosbags (the padding that ``rclpy.serialization.serialize_message`` adds, and rosbags
refuses, is not on the wire; see ``mcap_log.py``). The bag embeds the definitions of the typestore
of ``rc_verifier.bagio`` (Jazzy's types and our shipped definitions). The log time is the receive
time, as rosbag2's recorder does. Latched topics are subscribed TRANSIENT_LOCAL, so a recorder
started after the node still gets the current status and configuration; inputs VOLATILE, so that
volatile publishers match. One thread owns the writer (sqlite3 connections must stay in the thread
that opened them); the executor's callbacks only queue what they received. rosbags' MCAP writer
keeps up to 1 MiB per chunk in memory, so a recorder killed before :meth:`close` loses that part
(the node's own run log, one chunk per message, does not).
"""

from __future__ import annotations

import queue
import threading
import time
from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from rclpy.context import Context
from rclpy.node import Node
from rclpy.qos import DurabilityPolicy, HistoryPolicy, QoSProfile, ReliabilityPolicy

from rc_verifier.bagio import BagWriter, OutTopic, latched_qos, volatile_qos

from .mcap_log import msgtype_of


@dataclass(frozen=True)
class RecordedTopic:
    """A topic to record: name, rclpy message class, and whether its publisher is latched."""

    name: str
    msg_type: type
    latched: bool = False


class BagRecorder(Node):
    """Records the given topics into a new rosbag2 bag (``storage`` mcap or sqlite3) until :meth:`close`."""

    def __init__(
        self,
        path: str | Path,
        topics: Sequence[RecordedTopic],
        *,
        storage: str = "mcap",
        context: Context | None = None,
        name: str = "rc_verifier_recorder",
    ) -> None:
        super().__init__(name, context=context)
        self.path = Path(path)
        self.counts: dict[str, int] = {t.name: 0 for t in topics}
        self.error = ""
        self._queue: queue.SimpleQueue[tuple[str, int, bytes] | None] = queue.SimpleQueue()
        self._opened = threading.Event()
        self._closed = False
        self._thread = threading.Thread(target=self._write_loop, args=(storage, list(topics)), name="bag-writer", daemon=True)
        self._thread.start()
        self._opened.wait()
        if self.error:
            raise RuntimeError(self.error)
        for topic in topics:
            qos = QoSProfile(
                history=HistoryPolicy.KEEP_LAST,
                depth=100,
                reliability=ReliabilityPolicy.RELIABLE,
                durability=DurabilityPolicy.TRANSIENT_LOCAL if topic.latched else DurabilityPolicy.VOLATILE,
            )
            self.create_subscription(topic.msg_type, topic.name, self._callback(topic.name), qos, raw=True)

    def _write_loop(self, storage: str, topics: list[RecordedTopic]) -> None:
        """The writer's thread: open the bag, write what the callbacks queue, close on ``None``."""
        try:
            writer = BagWriter(self.path, storage)
            for topic in topics:
                qos = latched_qos() if topic.latched else volatile_qos()
                writer.add_topic(OutTopic(topic.name, msgtype_of(topic.msg_type()), (qos,)))
        except Exception as exc:
            self.error = f"cannot open {self.path}: {exc}"
            self._opened.set()
            return
        self._opened.set()
        while (item := self._queue.get()) is not None:
            name, stamp, raw = item
            try:
                writer.write_raw(name, stamp, raw)
                self.counts[name] += 1
            except Exception as exc:
                self.error = self.error or f"writing {name}: {type(exc).__name__}: {exc}"
        writer.close()

    def _callback(self, topic: str) -> Any:
        def record(raw: bytes) -> None:  # raw=True: the serialized message as received
            now = time.time_ns()
            if not self._closed:
                self._queue.put((topic, now, bytes(raw)))

        return record

    def matched(self, topic: str) -> int:
        """Publishers this recorder's subscription on ``topic`` sees."""
        return self.count_publishers(topic)

    def close(self) -> None:
        """Finish the bag (metadata.yaml); idempotent. :attr:`error` says if a message could not be written."""
        if not self._closed:
            self._closed = True
            self._queue.put(None)
            self._thread.join()

    def destroy_node(self) -> None:
        self.close()
        super().destroy_node()
