"""A small rosbag2 recorder (rosbag2 itself is not on PyPI): rclpy subscriptions -> rosbags ``Writer``.

Each received message is re-encoded with the rosbags typestore of ``rc_verifier.bagio`` (Jazzy's
types and our shipped definitions, which are also embedded in the bag), not recorded as the bytes
of ``rclpy.serialization.serialize_message``: those carry trailing padding beyond what the CDR
length allows for some of our types (see ``mcap_log.py``), which rosbags refuses. The log time is
the receive time, as rosbag2's recorder does. Latched topics are subscribed TRANSIENT_LOCAL, so a
recorder started after the node still gets the current status and configuration; inputs VOLATILE,
so that volatile publishers match. One thread owns the writer (sqlite3 connections must stay in the
thread that opened them); the executor's callbacks only queue what they received. rosbags' MCAP
writer keeps up to 1 MiB per chunk in memory, so a recorder killed before :meth:`close` loses that
part (the node's own run log, one chunk per message, does not).
"""

from __future__ import annotations

import queue
import re
import threading
import time
from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
from rclpy.context import Context
from rclpy.node import Node
from rclpy.qos import DurabilityPolicy, HistoryPolicy, QoSProfile, ReliabilityPolicy

from rc_verifier.bagio import BagWriter, OutTopic, latched_qos, msg_class, volatile_qos

from .mcap_log import msgtype_of

_DTYPES = {
    "double": np.float64,
    "float": np.float32,
    "int8": np.int8,
    "uint8": np.uint8,
    "int16": np.int16,
    "uint16": np.uint16,
    "int32": np.int32,
    "uint32": np.uint32,
    "int64": np.int64,
    "uint64": np.uint64,
    "boolean": np.bool_,
    "octet": np.uint8,
    "char": np.uint8,
}


def to_rosbags(msg: Any) -> Any:
    """An rclpy message as an object of the rosbags typestore (same field names), recursively."""
    cls = msg_class(msgtype_of(msg))
    values: dict[str, Any] = {}
    for name, kind in msg.get_fields_and_field_types().items():
        value = getattr(msg, name)
        base = re.sub(r"^sequence<(.*?)(, \d+)?>$", r"\1", kind)
        base = re.sub(r"\[\d*\]$", "", base)
        is_array = base != kind
        if hasattr(value, "get_fields_and_field_types"):
            values[name] = to_rosbags(value)
        elif is_array and base in _DTYPES:
            values[name] = np.asarray(value, dtype=_DTYPES[base])
        elif is_array:
            values[name] = [to_rosbags(v) if hasattr(v, "get_fields_and_field_types") else v for v in value]
        else:
            values[name] = value
    return cls(**values)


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
        self._queue: queue.SimpleQueue[tuple[str, int, Any] | None] = queue.SimpleQueue()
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
            self.create_subscription(topic.msg_type, topic.name, self._callback(topic.name), qos)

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
            name, stamp, msg = item
            try:
                writer.write(name, stamp, msg)
                self.counts[name] += 1
            except Exception as exc:
                self.error = self.error or f"writing {name}: {type(exc).__name__}: {exc}"
        writer.close()

    def _callback(self, topic: str) -> Any:
        def record(msg: Any) -> None:
            now = time.time_ns()
            if not self._closed:
                self._queue.put((topic, now, to_rosbags(msg)))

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
