"""rosbag2 bags without ROS: read any bag with rosbags, MCAP metadata and torn MCAP files with ``mcap``.

Types: every bag is decoded with a typestore of ROS 2 Jazzy's standard types, our interface types
from the copy of ``msg_defs/msg`` shipped in this package (``rc_verifier/msg``), and, overriding
both, the definitions embedded in the bag. Embedded definitions describe the bytes that were
actually recorded, so they win; the shipped copy is the fallback for bags that carry none (sqlite3
bags of rosbag2 before Iron store no definitions). The shipped copy, not the installed
``share/rc_verifier_msgs``, because the replay is meant for machines without ROS (CI), where no
interface package is installed; a test keeps the copy identical to ``msg_defs/msg``.

Torn files: rosbags refuses an MCAP file without a footer (a killed recorder or node). Then the
file is read record by record up to the cut (``mcap.stream_reader.StreamReader``, chunk CRCs
checked): every message before it is read, and :attr:`BagReader.truncation` says where it stopped.
A chunk whose CRC fails counts as the cut: what follows a corrupted chunk is not trusted either.

Memory: messages are streamed (:meth:`BagReader.messages`), never held all at once; MCAP metadata
comes from each file's summary (its metadata index), not from a second pass over the file.

Confinement: every file a bag directory's metadata.yaml names (``relative_file_paths``,
``files[].path``), and metadata.yaml itself, must resolve (symlinks followed) to a file inside the
bag directory; anything else is refused before any storage file is opened, so a bag cannot make the
reader open (or report on) a file outside itself.

Consistency: rosbags reads a directory bag's topics from metadata.yaml and silently skips the stored
messages whose topic, type, type hash or QoS differ from that listing (and every stored topic it does
not list). :attr:`BagReader.damage` names, per topic, every message that metadata.yaml lists but that
was not read, and every stored topic it omits, so that a caller never works on part of a bag unaware.
"""

from __future__ import annotations

import contextlib
import heapq
import shutil
from collections.abc import Collection, Iterable, Iterator, Mapping, Sequence
from dataclasses import dataclass, field
from functools import lru_cache
from importlib import resources
from pathlib import Path, PurePath
from typing import IO, Any

import yaml

from rc_verifier.core.errors import RCVerifierError

PARAMS_TYPE = "rc_verifier_msgs/msg/ControllerParams"
BOUNDS_TYPE = "rc_verifier_msgs/msg/DisturbanceBounds"
STATUS_TYPE = "rc_verifier_msgs/msg/VerificationStatus"
WITNESS_TYPE = "rc_verifier_msgs/msg/WitnessTrajectory"
CONFIG_TYPE = "std_msgs/msg/String"
#: what a bag written by :func:`write_bag` says it is (metadata.yaml custom_data)
REPLAY_MARK = "rc_verifier.replay_of"
MCAP_MAGIC = b"\x89MCAP0\r\n"


class BagError(RCVerifierError):
    """A bag cannot be read or written as asked: one line, naming the bag and what is wrong."""

    def __init__(self, message: str) -> None:
        super().__init__(" ".join(str(message).split()))  # wrapped parser messages span lines


# ------------------------------------------------------------------------------------------ types


def shipped_definitions() -> dict[str, str]:
    """``rc_verifier_msgs/msg/<Name>`` -> .msg text of the copy shipped in ``rc_verifier/msg``."""
    out: dict[str, str] = {}
    for entry in sorted(resources.files("rc_verifier").joinpath("msg").iterdir(), key=lambda e: e.name):
        if entry.name.endswith(".msg"):
            out[f"rc_verifier_msgs/msg/{entry.name[:-4]}"] = entry.read_text(encoding="utf-8")
    return out


@lru_cache(maxsize=1)
def _base_fielddefs() -> dict[str, Any]:
    from rosbags.typesys import Stores, get_types_from_msg, get_typestore

    typs: dict[str, Any] = dict(get_typestore(Stores.ROS2_JAZZY).fielddefs)
    for name, text in shipped_definitions().items():
        typs.update(get_types_from_msg(text, name))
    return typs


def make_typestore(embedded: dict[str, Any] | None = None) -> Any:
    """Jazzy's types + our shipped ones, overridden by ``embedded`` (type name -> rosbags field definitions)."""
    from rosbags.typesys import Stores, get_typestore

    typs = dict(_base_fielddefs())
    typs.update(embedded or {})
    store = get_typestore(Stores.EMPTY)
    store.register(typs)
    return store


@lru_cache(maxsize=1)
def typestore() -> Any:
    """The typestore of our own messages (for writing): Jazzy + the shipped definitions."""
    return make_typestore()


def _types_from_definition(msgtype: str, encoding: str, text: str) -> dict[str, Any]:
    from rosbags.typesys import get_types_from_idl, get_types_from_msg

    if encoding == "ros2idl" or text.startswith("=" * 80 + "\nIDL: "):
        sep = "=" * 80 + "\n"
        if text.startswith(f"{sep}IDL: "):
            out: dict[str, Any] = {}
            for block in text.split(sep)[1:]:
                out.update(get_types_from_idl(block.split("\n", 1)[1]))
            return out
        return dict(get_types_from_idl(text))
    return dict(get_types_from_msg(text, msgtype))


# ----------------------------------------------------------------------------------------- reading


@dataclass(frozen=True)
class Topic:
    """One topic of a bag: its type, message count and the definition it was recorded with ('' if none)."""

    name: str
    msgtype: str
    count: int
    msgdef: str = ""
    msgdef_format: str = ""  # 'ros2msg' | 'ros2idl' | ''
    digest: str = ""
    qos: tuple[Any, ...] = ()


@dataclass(frozen=True)
class Record:
    """One recorded message: topic, type, log (receive) time and the serialized CDR bytes."""

    topic: str
    msgtype: str
    time_ns: int
    raw: bytes
    index: int  # position in the bag, 0-based


@dataclass(frozen=True)
class Truncation:
    """Where a torn MCAP file stopped: the complete part was read, the rest is lost."""

    file: str
    offset: int  # bytes of complete records
    size: int
    messages: int  # messages read from this file before the cut
    last_time_ns: int | None
    reason: str

    def describe(self, start_ns: int | None = None) -> str:
        """Where it stopped; with ``start_ns`` (the bag's first message) the last message's time is relative to it."""
        if self.last_time_ns is None:
            last = ""
        elif start_ns is not None:
            last = f", the last {(self.last_time_ns - start_ns) / 1e9:.3f} s into the bag"
        else:
            last = f", the last at log time {self.last_time_ns / 1e9:.6f} s"
        return (
            f"{self.file} is truncated ({self.reason}): stopped after {self.messages} complete messages, in the first "
            f"{self.offset} of {self.size} bytes{last}"
        )


@dataclass
class _Scan:
    """What a record-by-record pass over an MCAP file found up to its footer or its cut (messages counted, not kept)."""

    schemas: dict[int, tuple[str, str, str]] = field(default_factory=dict)  # id -> (name, encoding, text)
    channels: dict[int, tuple[str, int]] = field(default_factory=dict)  # id -> (topic, schema id)
    counts: dict[int, int] = field(default_factory=dict)  # channel id -> messages
    times: dict[int, tuple[int, int]] = field(default_factory=dict)  # channel id -> first and last log time
    messages: int = 0
    first_time_ns: int | None = None
    last_time_ns: int | None = None
    metadata: list[tuple[str, dict[str, str]]] = field(default_factory=list)
    complete: bool = False
    offset: int = 0
    reason: str = ""


def _mcap_records(f: IO[bytes]) -> Iterator[Any]:
    """The records of an MCAP stream, CRCs checked: a chunk that fails its CRC is where the readable part ends."""
    from mcap.stream_reader import StreamReader

    return StreamReader(f, skip_magic=False, validate_crcs=True).records


def _scan_mcap(path: Path) -> _Scan:
    """Read an MCAP file record by record until its footer or the first incomplete record; count its messages."""
    from mcap.exceptions import EndOfFile, McapError
    from mcap.records import Channel, Footer, Message, Metadata, Schema
    from mcap.stream_reader import CRCValidationError

    scan = _Scan()
    with path.open("rb") as f:
        if f.read(8) != MCAP_MAGIC:
            raise BagError(f"{path}: not an MCAP file (bad magic bytes)")
        f.seek(0)
        try:
            for record in _mcap_records(f):
                if isinstance(record, Schema):
                    scan.schemas[record.id] = (record.name, record.encoding, record.data.decode("utf-8", "replace"))
                elif isinstance(record, Channel):
                    scan.channels[record.id] = (record.topic, record.schema_id)
                elif isinstance(record, Message):
                    scan.counts[record.channel_id] = scan.counts.get(record.channel_id, 0) + 1
                    scan.messages += 1
                    t = int(record.log_time)
                    lo, hi = scan.times.get(record.channel_id, (t, t))
                    scan.times[record.channel_id] = (min(lo, t), max(hi, t))
                    scan.first_time_ns = t if scan.first_time_ns is None else min(scan.first_time_ns, t)
                    scan.last_time_ns = t if scan.last_time_ns is None else max(scan.last_time_ns, t)
                elif isinstance(record, Metadata):
                    scan.metadata.append((record.name, dict(record.metadata)))
                elif isinstance(record, Footer):
                    scan.complete = True
                scan.offset = f.tell()
        except EndOfFile:
            at_boundary = scan.offset == path.stat().st_size
            scan.reason = "the file ends after a complete record, without a footer" if at_boundary else "the file ends inside a record"
        except CRCValidationError as exc:
            what = type(exc.record).__name__ if getattr(exc, "record", None) is not None else "record"
            where = f"the {what.lower()} at byte {scan.offset}" if what == "Chunk" else f"the data section before byte {f.tell()}"
            scan.reason = f"{where} fails its CRC check (corrupted data)"
        except McapError as exc:
            scan.reason = str(exc) or type(exc).__name__
        except Exception as exc:  # a torn chunk fails in decompression or struct unpacking
            scan.reason = f"{type(exc).__name__}: {exc}"
    if not scan.complete and not scan.reason:
        scan.reason = "the file ends without a footer"
    return scan


def _torn_messages(path: Path, limit: int) -> Iterator[tuple[int, int, bytes]]:
    """(channel, log time, data) of the first ``limit`` messages of an MCAP file (those :func:`_scan_mcap` counted)."""
    from mcap.records import Message

    if limit <= 0:
        return
    n = 0
    with path.open("rb") as f:
        try:
            for record in _mcap_records(f):
                if isinstance(record, Message):
                    yield record.channel_id, int(record.log_time), bytes(record.data)
                    n += 1
                    if n >= limit:
                        return
        except Exception as exc:  # the cut: the first pass stopped there too, after ``limit`` messages
            if n < limit:
                raise BagError(f"{path}: changed while being read: {n} of its {limit} complete messages, then {type(exc).__name__}") from None


def _summary_metadata(path: Path) -> list[tuple[str, dict[str, str]]]:
    """The metadata records of a complete MCAP file, from its summary's metadata index (none read: [])."""
    from mcap.reader import make_reader

    try:
        with path.open("rb") as f:
            return [(m.name, dict(m.metadata)) for m in make_reader(f).iter_metadata()]
    except Exception:  # the storage plugin read the file; a summary it does not need may still be damaged
        return []


def _inside(root: Path, candidate: Path) -> bool:
    """True if ``candidate`` (symlinks followed, ``..`` resolved) is ``root`` or below it; ``root`` is resolved."""
    try:
        return candidate.resolve().is_relative_to(root)
    except (OSError, RuntimeError, ValueError):  # a symlink loop, a name the OS refuses
        return False


def _named_files(info: Any) -> list[tuple[str, Any]]:
    """(where in metadata.yaml, value) of every file path a rosbag2 metadata mapping names."""
    out: list[tuple[str, Any]] = []
    if not isinstance(info, dict):
        return out
    rel = info.get("relative_file_paths") or []
    for i, entry in enumerate(rel if isinstance(rel, list) else [rel]):
        out.append((f"relative_file_paths[{i}]", entry))
    files = info.get("files") or []
    for i, entry in enumerate(files if isinstance(files, list) else [files]):
        if isinstance(entry, dict) and "path" in entry:
            out.append((f"files[{i}].path", entry["path"]))
    return out


def check_confined(path: Path) -> None:
    """Refuse a bag directory whose metadata.yaml, or a file it names, resolves to outside the directory.

    Why: metadata.yaml is data from whoever recorded (or edited) the bag; a ``../../etc/passwd`` entry or a
    symlink out of the bag would make the reader open, and its error messages describe, a file the user
    never gave. Both the path as written and the one rosbags opens (the bag directory / the entry's last
    component) must stay inside. Nothing but metadata.yaml is read before this check passes.
    """
    if not path.is_dir():
        return  # a bare .mcap / .db3 file: the user named it
    root = path.resolve()
    meta = path / "metadata.yaml"
    if meta.is_symlink() or meta.exists():
        if not _inside(root, meta) or not meta.resolve().is_file():
            raise BagError(f"{path}: metadata.yaml resolves to {meta.resolve()}, not a file inside the bag directory; refusing to read it")
        try:
            doc = yaml.safe_load(meta.read_text(encoding="utf-8"))
        except Exception:
            doc = None  # not YAML: the reader says so; it names no file to open
        info = doc.get("rosbag2_bagfile_information") if isinstance(doc, dict) else None
        for where, entry in _named_files(info):
            if not isinstance(entry, str) or not entry or "\x00" in entry:
                raise BagError(f"{path}: metadata.yaml {where} is {entry!r}, not a file name; refusing the bag")
            for candidate in (path / entry, path / PurePath(entry).name):
                if not _inside(root, candidate) or candidate.resolve() == root:
                    raise BagError(
                        f"{path}: metadata.yaml {where} {entry!r} resolves to {candidate.resolve()}, outside the bag "
                        "directory; refusing to open it"
                    )
    for storage in sorted([*path.glob("*.mcap"), *path.glob("*.db3")]):
        if not _inside(root, storage):
            raise BagError(f"{path}: {storage.name} is a link to {storage.resolve()}, outside the bag directory; refusing to open it")


def _mcap_files(path: Path) -> list[Path]:
    """The MCAP files of a bag: the file itself, or those metadata.yaml lists (else every *.mcap in the dir).

    A listed file is looked up by its last component in the bag directory, as rosbags does (older
    rosbag2 versions wrote ``bagname/bagname_0.mcap``); :func:`check_confined` has vetted both forms.
    """
    if path.is_file():
        return [path] if path.suffix == ".mcap" else []
    meta = path / "metadata.yaml"
    if meta.is_file():
        try:
            info = yaml.safe_load(meta.read_text(encoding="utf-8"))["rosbag2_bagfile_information"]
            if info.get("storage_identifier") != "mcap":
                return []
            return [path / PurePath(rel).name for rel in info.get("relative_file_paths", [])]
        except Exception:
            pass
    return sorted(path.glob("*.mcap"))


def _storage_of(path: Path) -> str:
    if path.is_file():
        return {".mcap": "mcap", ".db3": "sqlite3"}.get(path.suffix, path.suffix)
    meta = path / "metadata.yaml"
    try:
        info = yaml.safe_load(meta.read_text(encoding="utf-8"))["rosbag2_bagfile_information"]
        return str(info.get("storage_identifier", "?"))
    except Exception:
        return "mcap" if any(path.glob("*.mcap")) else "sqlite3" if any(path.glob("*.db3")) else "?"


def _qos_of(conn: Any) -> tuple[Any, ...]:
    ext = getattr(conn, "ext", None)
    return tuple(getattr(ext, "offered_qos_profiles", ()) or ())


class BagReader:
    """A rosbag2 bag (directory with metadata.yaml, mcap or sqlite3) or a bare .mcap file; messages are streamed.

    ``topics``: name -> :class:`Topic`; ``metadata``: MCAP metadata records (name, mapping) in file
    order, from each file's summary; ``truncation``: set when an MCAP file was torn (its complete part
    is read); ``damage``: topic -> one sentence, for every topic of which fewer messages were read
    than the bag lists, or that a storage file holds but metadata.yaml omits (see the module
    docstring). Callers decide what damage matters to them; the replay refuses it on every topic it uses.

    Opening counts the messages of the wanted topics (``topics``, default all) in one pass that keeps
    none of them: rosbags reveals a skipped message only by reading, and :attr:`damage` must be known
    before a caller uses any message. :meth:`messages` then streams them, in log-time order.
    """

    def __init__(self, path: str | Path, topics: Collection[str] | None = None) -> None:
        self.path = Path(path)
        self.topics: dict[str, Topic] = {}
        self.metadata: list[tuple[str, dict[str, str]]] = []
        self.truncation: Truncation | None = None
        self.damage: dict[str, str] = {}
        self.stored_types: dict[str, set[str]] = {}  # topic -> the types its storage files give it (directory bags)
        self.storage = ""
        self._wanted = None if topics is None else frozenset(topics)
        self._torn: list[tuple[Path, _Scan]] = []  # the torn path: each MCAP file with what its first pass found
        self._times: tuple[int, int] | None = None  # first and last log time of the wanted topics
        self._records: list[Record] | None = None
        self._embedded: dict[str, Any] = {}
        self._store: Any = None
        self._any: Any = None  # the rosbags AnyReader of the counting pass, open until the first stream
        self._open()

    # ------------------------------------------------------------------ opening

    def _open(self) -> None:
        path = self.path
        if not path.exists():
            raise BagError(f"{path}: no such file or directory")
        if path.is_dir() and not (path / "metadata.yaml").is_file() and not any(path.glob("*.mcap")):
            raise BagError(f"{path}: not a rosbag2 bag (no metadata.yaml and no .mcap file in it)")
        if path.is_file() and path.suffix not in (".mcap", ".db3"):
            raise BagError(f"{path}: not a bag (expected a rosbag2 directory, a .mcap or a .db3 file)")
        check_confined(path)  # before any storage file is opened
        self.storage = _storage_of(path)
        try:
            self._open_rosbags()
        except BagError:
            raise
        except Exception as exc:
            first = f"{type(exc).__name__}: {exc}".strip()
            files = _mcap_files(path)
            if not files:
                raise BagError(f"{path}: cannot read the bag: {first}") from None
            self.topics, self._embedded, self.damage, self.stored_types, self._times = {}, {}, {}, {}, None  # nothing half-read
            self._open_torn(files, first)
        if self.truncation is None:
            for file in _mcap_files(path):  # MCAP metadata records (rosbags does not expose them)
                if file.is_file():
                    self.metadata += _summary_metadata(file)
        try:
            self._store = make_typestore(self._embedded)
        except Exception as exc:
            raise BagError(f"{path}: the message definitions embedded in the bag do not parse: {exc}") from None

    def _wants(self, topic: str, topics: Collection[str] | None = None) -> bool:
        return (self._wanted is None or topic in self._wanted) and (topics is None or topic in topics)

    def _note_time(self, t: int) -> None:
        self._times = (t, t) if self._times is None else (min(self._times[0], t), max(self._times[1], t))

    def _open_rosbags(self) -> None:
        from rosbags.highlevel import AnyReader

        reader = AnyReader([self.path], default_typestore=typestore())
        reader.open()  # kept open for the first stream (opening parses every embedded definition again)
        try:
            for conn in reader.connections:
                fmt = {1: "ros2msg", 2: "ros2idl"}.get(conn.msgdef.format.value, "")
                old = self.topics.get(conn.topic)
                count = conn.msgcount + (old.count if old else 0)
                text = conn.msgdef.data if fmt else ""
                self.topics[conn.topic] = Topic(conn.topic, conn.msgtype, count, text, fmt, conn.digest or "", _qos_of(conn))
            self._embedded = dict(reader.typestore.fielddefs)  # from the bag's definitions (else our fallback)
            conns = [c for c in reader.connections if self._wants(c.topic)]
            read: dict[str, int] = {}
            if conns:
                for conn, t, _ in reader.messages(connections=conns):  # counted, not kept
                    read[conn.topic] = read.get(conn.topic, 0) + 1
                    self._note_time(int(t))
            self._check_consistency(reader, {c.topic for c in conns}, read)
        except BaseException:
            reader.close()
            raise
        self._any = reader

    def _check_consistency(self, reader: Any, checked: set[str], read: Mapping[str, int]) -> None:
        """Fill :attr:`damage`: listed messages that were not read, stored topics that are not listed.

        The listing is metadata.yaml for a directory bag (else the file's own summary); the storage
        connections are each storage file's own topics table or channels. A type that differs between
        the two is named, since it is the usual reason rosbags skips a topic's messages.
        """
        listed_by = "metadata.yaml" if self.path.is_dir() else f"the summary of {self.path.name}"
        stored: dict[str, list[tuple[str, str, int]]] = {}  # topic -> (file, type, messages)
        for sub in getattr(reader, "readers", []):
            for storage in getattr(getattr(sub, "storage", None), "storages", None) or []:
                for c in getattr(storage, "connections", []):
                    stored.setdefault(c.topic, []).append((Path(str(storage.path)).name, c.msgtype, int(c.msgcount)))
                    self.stored_types.setdefault(c.topic, set()).add(c.msgtype)
        for topic in sorted(checked):
            info = self.topics[topic]
            got = read.get(topic, 0)
            if got >= info.count:
                continue
            held = stored.get(topic, [])
            other = sorted({f"{typ} in {file}" for file, typ, _ in held if typ != info.msgtype})
            if other:
                self.damage[topic] = (
                    f"topic {topic} is {', '.join(other)} but {info.msgtype} in {listed_by}: {info.count - got} of its "
                    f"{info.count} listed messages cannot be read as listed"
                )
            elif held and sum(n for _, _, n in held) >= info.count:
                files = ", ".join(sorted({file for file, _, _ in held}))
                self.damage[topic] = (
                    f"topic {topic}: {files} holds its {info.count} listed messages but only {got} could be read: its type "
                    f"hash or QoS there differs from {listed_by}'s"
                )
            elif held:
                holds = ", ".join(f"{file} holds {n}" for file, _, n in held)
                self.damage[topic] = (
                    f"topic {topic}: {listed_by} lists {info.count} messages, {holds}: {info.count - got} are missing, "
                    "the bag is incomplete"
                )
            else:
                self.damage[topic] = (
                    f"topic {topic}: {listed_by} lists {info.count} messages, {got} could be read: the bag is incomplete"
                )
        for topic, held in sorted(stored.items()):
            if topic not in self.topics and any(n for _, _, n in held):
                where = ", ".join(f"{n} messages of {typ} in {file}" for file, typ, n in held)
                self.damage[topic] = f"topic {topic} is stored ({where}) but not listed in {listed_by}: its messages are not read"

    def _open_torn(self, files: Sequence[Path], first_error: str) -> None:
        scans: list[tuple[Path, _Scan]] = []
        for file in files:
            if not file.is_file():
                raise BagError(f"{self.path}: cannot read the bag: {first_error} (missing {file.name})")
            scans.append((file, _scan_mcap(file)))
        if all(scan.complete for _, scan in scans):
            raise BagError(f"{self.path}: cannot read the bag: {first_error}")
        for file, scan in scans:
            for sid, (name, encoding, text) in scan.schemas.items():
                if text:
                    try:
                        self._embedded.update(_types_from_definition(name, encoding, text))
                    except Exception as exc:
                        raise BagError(f"{file}: the definition of {name} (schema {sid}) does not parse: {exc}") from None
            counts: dict[str, int] = {}
            for channel, n in scan.counts.items():
                topic = scan.channels.get(channel, ("", 0))[0]
                if topic:
                    counts[topic] = counts.get(topic, 0) + n
                    if self._wants(topic):
                        for t in scan.times[channel]:
                            self._note_time(t)
            for topic, sid in scan.channels.values():
                name, encoding, text = scan.schemas.get(sid, ("", "", ""))
                old = self.topics.get(topic)
                self.topics[topic] = Topic(topic, name, counts.get(topic, 0) + (old.count if old else 0), text, encoding if text else "")
            self.metadata += scan.metadata  # every metadata record before the cut
            if not scan.complete and self.truncation is None:
                size = file.stat().st_size
                self.truncation = Truncation(str(file), scan.offset, size, scan.messages, scan.last_time_ns, scan.reason)
        if not any(scan.messages for _, scan in scans) and self.truncation is not None:
            raise BagError(f"{self.truncation.describe()}: not one complete message before the cut")
        self._torn = scans

    # ------------------------------------------------------------------ access

    def messages(self, topics: Collection[str] | None = None) -> Iterator[Record]:
        """The messages of ``topics`` (default: every wanted topic), streamed in log-time order.

        :attr:`Record.index` is the position in this stream. A bag that fails while streamed (it changed
        since it was opened) ends the stream with a :class:`BagError`.
        """
        source = self._torn_stream(topics) if self._torn else self._rosbags_stream(topics)
        for i, (t, topic, msgtype, raw) in enumerate(source):
            yield Record(topic, msgtype, t, raw, i)

    def _rosbags_stream(self, topics: Collection[str] | None) -> Iterator[tuple[int, str, str, bytes]]:
        from rosbags.highlevel import AnyReader

        reader, self._any = self._any, None  # the reader opened by __init__, else a new one
        try:
            if reader is None:
                reader = AnyReader([self.path], default_typestore=typestore())
                reader.open()
            conns = [c for c in reader.connections if self._wants(c.topic, topics)]
            if conns:  # rosbags reads every connection when given none
                for conn, t, raw in reader.messages(connections=conns):
                    yield int(t), conn.topic, conn.msgtype, bytes(raw)
        except BagError:
            raise
        except Exception as exc:
            raise BagError(f"{self.path}: cannot read the bag: {type(exc).__name__}: {exc}") from None
        finally:
            if reader is not None:
                reader.close()

    def close(self) -> None:
        """Close the storage files kept open since opening (a later :meth:`messages` opens them again)."""
        reader, self._any = getattr(self, "_any", None), None  # getattr: __del__ of a reader whose __init__ failed early
        if reader is not None:
            with contextlib.suppress(Exception):
                reader.close()

    def __enter__(self) -> BagReader:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()

    def __del__(self) -> None:
        self.close()

    def _torn_stream(self, topics: Collection[str] | None) -> Iterator[tuple[int, str, str, bytes]]:
        """The complete messages of each torn file (file order), merged by log time across files."""

        def one(file: Path, scan: _Scan) -> Iterator[tuple[int, str, str, bytes]]:
            for channel, t, data in _torn_messages(file, scan.messages):
                topic, sid = scan.channels.get(channel, ("", 0))
                if topic and self._wants(topic, topics):
                    yield t, topic, scan.schemas.get(sid, ("", "", ""))[0], data

        yield from heapq.merge(*(one(file, scan) for file, scan in self._torn), key=lambda m: m[0])

    @property
    def records(self) -> list[Record]:
        """Every message of the wanted topics, in log-time order, held in memory (prefer :meth:`messages`)."""
        if self._records is None:
            self._records = list(self.messages())
        return self._records

    @property
    def start_ns(self) -> int:
        """Log time of the first message of the wanted topics (0 without one)."""
        return self._times[0] if self._times else 0

    @property
    def end_ns(self) -> int:
        """Log time of the last message of the wanted topics (0 without one)."""
        return self._times[1] if self._times else 0

    @property
    def store(self) -> Any:
        """The rosbags typestore this bag's messages decode with: ours, overridden by the definitions the bag embeds."""
        return self._store

    def has_type(self, msgtype: str) -> bool:
        return msgtype in self._store.fielddefs

    def decode(self, record: Record) -> Any:
        """The message of ``record``; BagError names the topic, type and position when it does not decode."""
        if not self.has_type(record.msgtype):
            raise BagError(
                f"{self.path}: unknown message type {record.msgtype!r} on topic {record.topic} "
                "(no definition in the bag, and not a ROS 2 Jazzy or rc_verifier_msgs type)"
            )
        try:
            return self._store.deserialize_cdr(record.raw, record.msgtype)
        except Exception as exc:
            raise BagError(
                f"{self.path}: message {record.index} on {record.topic} ({record.msgtype}) does not decode: {exc}"
            ) from None


    def encode(self, msg: Any, msgtype: str) -> bytes:
        """``msg`` (decoded by :meth:`decode`, perhaps edited) serialized again with this bag's definitions of ``msgtype``."""
        try:
            return bytes(self._store.serialize_cdr(msg, msgtype))
        except Exception as exc:
            raise BagError(f"{self.path}: a {msgtype} message does not encode with the bag's definition: {exc}") from None

# ----------------------------------------------------------------------------------------- writing


def latched_qos(depth: int = 1) -> Any:
    """RELIABLE + TRANSIENT_LOCAL (what the node's latched outputs offer), as rosbags Qos."""
    from rosbags.interfaces import Qos, QosDurability, QosHistory, QosLiveliness, QosReliability, QosTime

    zero = QosTime(0, 0)
    return Qos(QosHistory.KEEP_LAST, depth, QosReliability.RELIABLE, QosDurability.TRANSIENT_LOCAL, zero, zero,
               QosLiveliness.AUTOMATIC, zero, False)


def volatile_qos(depth: int = 10) -> Any:
    """RELIABLE + VOLATILE (what the node's inputs expect), as rosbags Qos."""
    from rosbags.interfaces import Qos, QosDurability, QosHistory, QosLiveliness, QosReliability, QosTime

    zero = QosTime(0, 0)
    return Qos(QosHistory.KEEP_LAST, depth, QosReliability.RELIABLE, QosDurability.VOLATILE, zero, zero,
               QosLiveliness.AUTOMATIC, zero, False)


def is_replay_output(path: Path) -> bool:
    """True if ``path`` is a bag that :func:`write_bag` wrote with a replay mark (safe to replace)."""
    meta = path / "metadata.yaml"
    if not path.is_dir() or not meta.is_file():
        return False
    try:
        info = yaml.safe_load(meta.read_text(encoding="utf-8"))["rosbag2_bagfile_information"]
        return REPLAY_MARK in (info.get("custom_data") or {})
    except Exception:
        return False


@dataclass(frozen=True)
class OutTopic:
    """A topic of a bag to write: type, QoS offered, and optionally the definition the bytes were recorded with."""

    name: str
    msgtype: str
    qos: tuple[Any, ...] = ()
    msgdef: str = ""
    digest: str = ""


class BagWriter:
    """rosbag2 bag writer (rosbags ``Writer``, version 9): mcap or sqlite3 storage; our typestore for definitions."""

    def __init__(self, path: str | Path, storage: str = "mcap", custom_data: dict[str, str] | None = None) -> None:
        from rosbags.rosbag2 import StoragePlugin, Writer

        plugin = {"mcap": StoragePlugin.MCAP, "sqlite3": StoragePlugin.SQLITE3}.get(storage)
        if plugin is None:
            raise BagError(f"storage must be mcap or sqlite3, got {storage!r}")
        self.path = Path(path)
        self._writer = Writer(self.path, version=9, storage_plugin=plugin)
        for key, value in (custom_data or {}).items():
            self._writer.set_custom_data(key, value)
        try:
            self._writer.open()
        except Exception as exc:
            raise BagError(f"{self.path}: cannot create the bag: {exc}") from None
        self._conns: dict[str, Any] = {}
        self.count = 0

    def add_topic(self, topic: OutTopic) -> None:
        """A topic; with ``msgdef`` (the definition its bytes were recorded with) that definition is embedded, else ours.

        A definition without its type hash (a bare .mcap file's schema) gets the hash computed from it: the
        recorded bytes must go out with their own definition, never with ours (it may have other fields).
        """
        store = typestore()
        if topic.msgdef:
            digest = topic.digest
            if not digest:
                try:
                    digest = make_typestore(_types_from_definition(topic.msgtype, "ros2msg", topic.msgdef)).hash_rihs01(topic.msgtype)
                except Exception as exc:
                    raise BagError(f"{self.path}: the definition of {topic.msgtype} (topic {topic.name}) does not parse: {exc}") from None
            conn = self._writer.add_connection(
                topic.name, topic.msgtype, msgdef=topic.msgdef, rihs01=digest, offered_qos_profiles=list(topic.qos)
            )
        else:
            if topic.msgtype not in store.fielddefs:
                raise BagError(f"{self.path}: no definition for {topic.msgtype} (topic {topic.name})")
            conn = self._writer.add_connection(topic.name, topic.msgtype, typestore=store, offered_qos_profiles=list(topic.qos))
        self._conns[topic.name] = conn

    def write_raw(self, topic: str, time_ns: int, raw: bytes) -> None:
        self._writer.write(self._conns[topic], int(time_ns), raw)
        self.count += 1

    def write(self, topic: str, time_ns: int, msg: Any) -> None:
        """Serialize ``msg`` (an object of :func:`typestore`'s classes) and write it."""
        conn = self._conns[topic]
        self.write_raw(topic, time_ns, bytes(typestore().serialize_cdr(msg, conn.msgtype)))

    def close(self) -> None:
        self._writer.close()


def prepare_out(path: Path, replace: bool) -> None:
    """Make room for an output bag at ``path``: refuse an existing path unless it is an earlier replay output."""
    if not path.exists():
        return
    if replace and is_replay_output(path):
        shutil.rmtree(path)
        return
    raise BagError(f"{path} exists and is not an earlier replay output; remove it or give another --out")


# ----------------------------------------------------------------------------------------- messages


def msg_class(msgtype: str) -> Any:
    return typestore().types[msgtype]


def time_msg(ns: int) -> Any:
    return msg_class("builtin_interfaces/msg/Time")(sec=int(ns // 1_000_000_000), nanosec=int(ns % 1_000_000_000))


def header_msg(ns: int, frame_id: str = "") -> Any:
    return msg_class("std_msgs/msg/Header")(stamp=time_msg(ns), frame_id=frame_id)


def ns_of(stamp: Any) -> int:
    return int(stamp.sec) * 1_000_000_000 + int(stamp.nanosec)


def string_msg(text: str) -> Any:
    return msg_class(CONFIG_TYPE)(data=text)


def iter_topics(reader: BagReader, names: Iterable[str]) -> Iterator[Record]:
    """The messages of the ``names`` topics, streamed in log-time order."""
    return reader.messages(set(names))
