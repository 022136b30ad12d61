"""MCAP run log of one node run: inputs received, statuses and witness paths published, problem configs.

Written with ``mcap_ros2.writer.Writer``, which encodes CDR from the definition: the bytes of
``rclpy.serialization.serialize_message`` carry trailing padding beyond what the CDR length allows
for some of our types (e.g. 8 extra bytes after WitnessTrajectory's final bool), and rosbags refuses
those ("CDR message size mismatch"). The full message definitions are embedded (rosbags'
``generate_msgdef``; dependencies after 80 '=' and ``MSG:`` lines), so rosbags/Foxglove decode our
custom types without our package. The
chunk size is 1 byte, so every message closes its own chunk and the file is flushed after each one:
a node that is killed leaves every message logged so far in complete chunks. Every channel carries
``offered_qos_profiles`` the way rosbag2 (Jazzy, metadata version 9) writes it, so that ``ros2 bag
play`` re-latches ``~/status`` (TRANSIENT_LOCAL) as the node offered it. A failing log
(unwritable dir, disk full) never raises into the node: it disables itself and reports ``error``
for diagnostics and statuses.
"""

from __future__ import annotations

import contextlib
import json
import os
import re
import threading
import time
from collections.abc import Callable, Mapping
from typing import IO, Any

import yaml
from mcap.writer import CompressionType
from mcap_ros2.writer import Schema, Writer

#: a chunk is closed as soon as it holds more than this many bytes: 1 = one chunk per message
CHUNK_SIZE = 1
SEPARATOR = "=" * 80
#: a dependency's header line as rosbags writes it (``MSG: pkg/Name``); rosbag2 writes ``MSG: pkg/msg/Name``
_MSG_LINE = re.compile(r"^MSG: ([^/\s]+)/([^/\s]+)$", re.MULTILINE)


# ----------------------------------------------------------------------------- message definitions


def full_definition(msgtype: str, shares: object = None) -> str:
    """The complete ``ros2msg`` definition of ``pkg/msg/Type``: its fields, then every dependency once.

    Built by rosbags (``Typestore.generate_msgdef``) from the typestore the replay decodes with
    (Jazzy's types and our shipped definitions, kept identical to ``msg_defs`` by a test), so the log
    says exactly what the offline tools read. Dependencies follow 80 '=' and ``MSG: pkg/msg/Name``, as
    rosbag2 writes them; comments and default values are not carried (decoding needs neither).
    ``shares`` is ignored (the definitions once came from installed ``share/`` directories).
    """
    from rc_verifier.bagio import typestore

    text, _ = typestore().generate_msgdef(msgtype, ros_version=2)
    return _MSG_LINE.sub(lambda m: f"MSG: {m[1]}/msg/{m[2]}", text)


def msgtype_of(msg: Any) -> str:
    """'pkg/msg/Type' of a generated message instance."""
    module = type(msg).__module__.split(".")
    return f"{module[0]}/{module[1]}/{type(msg).__name__}"


# ------------------------------------------------------------------------------------------ QoS

#: rmw's RMW_DURATION_INFINITE as rosbag2 writes it (deadline, lifespan, liveliness lease of a default profile)
INFINITE = {"sec": 9223372036, "nsec": 854775807}


def qos_profile_yaml(history: str, depth: int, reliability: str, durability: str) -> str:
    """``offered_qos_profiles`` of one publisher, as rosbag2 writes it: a YAML list of profiles, policy names in lower case.

    ``history`` etc. are rmw policy names ('keep_last', 'reliable', 'transient_local'); deadline,
    lifespan and liveliness are rmw's defaults (infinite, automatic), which the node never changes.
    """
    profile = {
        "history": history.lower(),
        "depth": int(depth),
        "reliability": reliability.lower(),
        "durability": durability.lower(),
        "deadline": dict(INFINITE),
        "lifespan": dict(INFINITE),
        "liveliness": "automatic",
        "liveliness_lease_duration": dict(INFINITE),
        "avoid_ros_namespace_conventions": False,
    }
    return yaml.safe_dump([profile], sort_keys=False).strip()


# ------------------------------------------------------------------------------------------ the log


def log_file_name(node_name: str, now: float | None = None) -> str:
    stamp = time.strftime("%Y%m%d-%H%M%S", time.localtime(time.time() if now is None else now))
    return f"{node_name}_{stamp}_{os.getpid()}.mcap"


class RunLog:
    """One MCAP file per node run; thread-safe; every failure ends up in :attr:`error`, never raised."""

    def __init__(
        self,
        log_dir: str,
        node_name: str = "rc_verifier",
        *,
        opener: Callable[[str], IO[bytes]] | None = None,
    ) -> None:
        self.log_dir = log_dir
        self.path: str = ""
        self.error: str = ""
        self.messages = 0
        self._lock = threading.Lock()
        self._writer: Writer | None = None
        self._stream: IO[bytes] | None = None
        self._schemas: dict[str, Schema] = {}
        self._qos: dict[str, str] = {}  # topic -> offered_qos_profiles YAML
        self._closed = False
        self._opener = opener or (lambda p: open(p, "xb"))
        if log_dir:
            self._open(node_name)

    @property
    def enabled(self) -> bool:
        return self._writer is not None

    @property
    def status(self) -> str:
        """One line for diagnostics: where the log goes, or why it does not."""
        if self.error:
            return f"error: {self.error}"
        if not self.log_dir:
            return "disabled (log_dir is empty)"
        if self._closed:
            return f"closed: {self.path} ({self.messages} messages)"
        return f"ok: {self.path} ({self.messages} messages)"

    def _fail(self, what: str, exc: BaseException) -> None:
        self.error = f"{what} {self.path or self.log_dir!r} failed: {type(exc).__name__}: {exc}; logging stopped"
        self._writer = None
        if self._stream is not None:
            with contextlib.suppress(Exception):  # already broken; the error above says why
                self._stream.close()
            self._stream = None

    def _open(self, node_name: str) -> None:
        try:
            os.makedirs(self.log_dir, exist_ok=True)
            base = log_file_name(node_name)
            path = os.path.join(self.log_dir, base)
            n = 1
            while os.path.exists(path):
                n += 1
                path = os.path.join(self.log_dir, base.replace(".mcap", f"_{n}.mcap"))
            self.path = os.path.abspath(path)
            self._stream = self._opener(self.path)
            compression = CompressionType.ZSTD
            try:
                import zstandard  # noqa: F401
            except ImportError:
                compression = CompressionType.NONE
            self._writer = Writer(self._stream, chunk_size=CHUNK_SIZE, compression=compression)  # writes the header
            self._stream.flush()
        except Exception as exc:
            self._fail("opening the run log in", exc)

    def _schema(self, msgtype: str) -> Schema:
        assert self._writer is not None
        if msgtype not in self._schemas:
            self._schemas[msgtype] = self._writer.register_msgdef(msgtype, full_definition(msgtype))
        return self._schemas[msgtype]

    def set_qos(self, topic: str, offered_qos_profiles: str) -> None:
        """The QoS the node offers (or expects) on ``topic`` (:func:`qos_profile_yaml`); the channel carries it."""
        with self._lock:
            self._qos[topic] = offered_qos_profiles

    def _channel(self, topic: str, schema: Schema) -> None:
        """Register ``topic``'s channel with its ``offered_qos_profiles`` before mcap_ros2 would register a bare one.

        mcap_ros2's Writer has no parameter for channel metadata; it looks channels up in ``_channel_ids``
        (mcap-ros2-support 0.5), so registering the channel there first is what adds the metadata.
        """
        assert self._writer is not None
        ids: dict[str, int] = self._writer._channel_ids
        if topic in ids:
            return
        metadata = {"offered_qos_profiles": self._qos[topic]} if topic in self._qos else {}
        ids[topic] = self._writer._writer.register_channel(
            topic=topic, message_encoding="cdr", schema_id=schema.id, metadata=metadata
        )

    def write(self, topic: str, msg: Any, stamp_ns: int | None = None) -> bool:
        """Log ``msg`` on ``topic``; ``stamp_ns`` (e.g. its header stamp) is the publish time. False if not logged."""
        with self._lock:
            if self._writer is None:
                return False
            try:
                now = time.time_ns()
                schema = self._schema(msgtype_of(msg))
                self._channel(topic, schema)
                self._writer.write_message(topic, schema, msg, now, stamp_ns or now, self.messages)
                assert self._stream is not None
                self._stream.flush()  # the chunk is complete (CHUNK_SIZE): hand it to the OS now
                self.messages += 1
                return True
            except Exception as exc:  # e.g. OSError ENOSPC
                self._fail("writing", exc)
                return False

    def metadata(self, name: str, data: Mapping[str, Any]) -> bool:
        """An MCAP metadata record; non-string values are stored as JSON."""
        with self._lock:
            if self._writer is None:
                return False
            try:
                text = {k: v if isinstance(v, str) else json.dumps(v, sort_keys=True, default=str) for k, v in data.items()}
                self._writer.add_metadata(name, text)
                assert self._stream is not None
                self._stream.flush()
                return True
            except Exception as exc:
                self._fail("writing metadata to", exc)
                return False

    def close(self) -> None:
        """Write the summary and footer (a finalized MCAP) and close the file; idempotent."""
        with self._lock:
            if self._writer is not None:
                try:
                    self._writer.finish()
                    assert self._stream is not None
                    self._stream.close()
                except Exception as exc:
                    self._fail("finalizing", exc)
            self._writer = None
            self._stream = None
            self._closed = True
