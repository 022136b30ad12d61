"""The MCAP run log: what the node logs reads back with rosbags and matches what it published; failures never crash.

The log's custom types are decoded from the definitions embedded in the file (AnyReader builds its
typestore from them), not from our installed package.
"""

from __future__ import annotations

import errno
import io
import json
import math
import os
import shutil
import time
from pathlib import Path

import pytest
from mcap.exceptions import EndOfFile
from mcap.reader import make_reader
from mcap.records import Message
from mcap.stream_reader import StreamReader
from rc_verifier_msgs.msg import ControllerParams, VerificationStatus
from rclpy.parameter import Parameter
from rclpy.serialization import deserialize_message
from rosbags.highlevel import AnyReader
from rosbags.interfaces import QosDurability, QosHistory, QosLiveliness, QosReliability
from rosbags.rosbag2.metadata import parse_qos

from rc_verifier.core.registry import get_problem
from rc_verifier.ros.harness import Session, VerifierClient, next_domain_id
from rc_verifier.ros.mcap_log import SEPARATOR, RunLog, full_definition
from rc_verifier.ros.node import VerifierNode

FIELDS = (
    "run_id",
    "verdict",
    "verdict_label",
    "problem",
    "params_seq",
    "bounds_seq",
    "detail",
    "mode",
    "eps",
    "segments",
    "has_witness",
)


def key(msg: VerificationStatus) -> tuple:
    """The compared fields of a status, NaN made comparable."""
    values = (getattr(msg, f) for f in FIELDS)
    return tuple("nan" if isinstance(v, float) and math.isnan(v) else v for v in values)


def read_log(path: Path) -> dict[str, list]:
    """Every message of the log, decoded by rosbags from the embedded definitions, by topic."""
    out: dict[str, list] = {}
    with AnyReader([path]) as reader:
        for conn, _, raw in reader.messages():
            out.setdefault(conn.topic, []).append(reader.deserialize(raw, conn.msgtype))
    return out


def test_definitions_are_complete() -> None:
    text = full_definition("rc_verifier_msgs/msg/VerificationStatus")
    blocks = text.split(SEPARATOR + "\n")
    names = [b.splitlines()[0] for b in blocks[1:]]
    assert names == [
        "MSG: std_msgs/msg/Header",
        "MSG: builtin_interfaces/msg/Time",
        "MSG: rc_verifier_msgs/msg/WitnessTrajectory",
    ]
    assert "uint8 RUNNING=5" in blocks[0] and "uint8 UNKNOWN=0" in blocks[0]


def test_node_log_reads_back_and_matches_published(tmp_path: Path) -> None:
    session = Session(next_domain_id())
    try:
        overrides = [
            Parameter("log_dir", value=str(tmp_path)),
            Parameter("disturbance.lower", value=[-0.3]),
            Parameter("disturbance.upper", value=[0.3]),
        ]
        node = session.add(VerifierNode(context=session.context, parameter_overrides=overrides))
        client = VerifierClient(session)
        client.wait_connected()
        client.wait_final(run_id=1)
        client.wait_final(bounds_seq=client.send_bounds(["w"], [-1.0], [1.0]))
        client.wait_final(params_seq=client.send_params(["kp"], [float("nan")]))
        client.wait_final(params_seq=client.send_params(["kp", "kd"], [0.1, 0.1]))
        client.wait_until(lambda: len(client.paths) >= 3, 5.0, "three witness paths")
        logs = client.wait_until(
            lambda: [s for a in client.diagnostics for s in a.status if s.name.endswith("run log") and s.message.startswith("ok: ")],
            10.0, "the run log's diagnostics",
        )
        assert logs[-1].level == b"\x00"  # what the node publishes about its log: OK
        path = Path(node.log_path)
    finally:
        session.close()
    assert path.parent == tmp_path and path.name.startswith("rc_verifier_") and path.suffix == ".mcap"

    logged = read_log(path)
    statuses = logged["/rc_verifier/status"]
    assert [key(m) for m in statuses] == [key(m) for m in client.statuses]
    assert [(m.header.stamp.sec, m.header.stamp.nanosec) for m in statuses] == [
        (m.header.stamp.sec, m.header.stamp.nanosec) for m in client.statuses
    ]
    falsified = next(m for m in statuses if m.verdict == VerificationStatus.FALSIFIED)
    published = next(m for m in client.statuses if m.verdict == VerificationStatus.FALSIFIED)
    assert list(falsified.witness.states) == list(published.witness.states) and falsified.witness.genuine
    assert [len(p.poses) for p in logged["/rc_verifier/witness_path"]] == [len(p.poses) for p in client.paths]
    assert [list(m.values) for m in logged["/rc_verifier/controller_params"]][1] == [0.1, 0.1]
    assert len(logged["/rc_verifier/disturbance_bounds"]) == 1

    with path.open("rb") as f:
        reader = make_reader(f)
        summary = reader.get_summary()
        assert summary is not None and summary.statistics is not None  # finalized: summary and footer written
        meta = {m.name: m.metadata for m in reader.iter_metadata()}
        channels = {c.topic: c for c in summary.channels.values()}
    # every channel says what QoS was offered, as rosbag2 writes it: playing the log back re-latches ~/status
    qos = {topic: parse_qos(c.metadata["offered_qos_profiles"]) for topic, c in channels.items()}
    status_qos = qos["/rc_verifier/status"]
    assert len(status_qos) == 1 and status_qos[0].durability == QosDurability.TRANSIENT_LOCAL
    assert status_qos[0].reliability == QosReliability.RELIABLE and status_qos[0].depth == 1
    assert status_qos[0].history == QosHistory.KEEP_LAST and status_qos[0].liveliness == QosLiveliness.AUTOMATIC
    assert qos["/rc_verifier/witness_path"][0].durability == QosDurability.TRANSIENT_LOCAL
    assert qos["/rc_verifier/controller_params"][0].durability == QosDurability.VOLATILE
    assert qos["/rc_verifier/controller_params"][0].depth == 10
    problem = meta["rc_verifier.problem"]
    assert json.loads(problem["config"]) == get_problem("lane-keeping").config
    assert problem["problem"] == "lane-keeping" and float(problem["eps"]) == 0.2 and problem["mode"] == "auto"
    assert (problem["method"], problem["search"]) == ("auto", "")  # the node's default method, written as run
    assert json.loads(problem["params"]) == {"kp": 1.0, "kd": 1.2} and json.loads(problem["input_upper"]) == [0.3]
    assert meta["rc_verifier.summary"]["input_errors"] == "1"


def test_unfinished_log_keeps_complete_chunks(tmp_path: Path) -> None:
    """A log never closed (the node was killed) still holds every message written, in complete chunks."""
    log = RunLog(str(tmp_path))
    for i in range(3):
        assert log.write("/p", ControllerParams(names=["kp"], values=[float(i)]))
    copy = tmp_path / "crashed.mcap"
    shutil.copy(log.path, copy)  # what a SIGKILL would leave: no summary, no footer
    log.close()
    kinds, values = [], []
    with copy.open("rb") as f:
        with pytest.raises(EndOfFile):  # no footer: the stream just ends, after the last complete chunk
            for record in StreamReader(f, emit_chunks=True).records:
                kinds.append(type(record).__name__)
        f.seek(0)
        with pytest.raises(EndOfFile):
            for record in StreamReader(f).records:
                if isinstance(record, Message):
                    values.append(list(deserialize_message(record.data, ControllerParams).values))
    assert kinds.count("Chunk") == 3  # one complete chunk per message
    assert values == [[0.0], [1.0], [2.0]]


def test_unwritable_log_dir_is_reported_not_raised(tmp_path: Path) -> None:
    blocker = tmp_path / "a-file"
    blocker.write_text("not a directory")
    log = RunLog(str(blocker / "logs"))
    assert not log.enabled and "failed" in log.error and log.status.startswith("error: ")
    assert log.write("/p", ControllerParams(names=["kp"], values=[1.0])) is False
    log.close()


class _FullDisk(io.RawIOBase):
    """A file that accepts ``room`` bytes, then fails like a full disk."""

    def __init__(self, room: int) -> None:
        self.room = room
        self.pos = 0

    def writable(self) -> bool:
        return True

    def write(self, b: bytes) -> int:  # type: ignore[override]
        if self.pos + len(b) > self.room:
            raise OSError(errno.ENOSPC, "No space left on device")
        self.pos += len(b)
        return len(b)

    def tell(self) -> int:
        return self.pos


def test_disk_full_disables_the_log(tmp_path: Path) -> None:
    log = RunLog(str(tmp_path), opener=lambda _p: io.BufferedWriter(_FullDisk(3000), buffer_size=16))  # type: ignore[type-var]
    assert log.enabled, log.error
    assert log.write("/p", ControllerParams(names=["kp"], values=[1.0]))
    big = VerificationStatus(detail=os.urandom(4000).hex())  # incompressible
    assert log.write("/s", big) is False
    assert "No space left" in log.error and not log.enabled
    assert log.write("/p", ControllerParams(names=["kp"], values=[2.0])) is False
    log.close()  # no exception


def test_node_with_broken_log_runs_and_reports(tmp_path: Path) -> None:
    blocker = tmp_path / "a-file"
    blocker.write_text("")
    session = Session(next_domain_id())
    try:
        overrides = [
            Parameter("log_dir", value=str(blocker / "logs")),
            Parameter("disturbance.lower", value=[-0.3]),
            Parameter("disturbance.upper", value=[0.3]),
        ]
        session.add(VerifierNode(context=session.context, parameter_overrides=overrides))
        client = VerifierClient(session)
        client.wait_connected()
        msg = client.wait_final(run_id=1)
        assert msg.verdict == VerificationStatus.VERIFIED and "[run log error: opening the run log" in msg.detail
        diag = client.wait_until(lambda: [a for a in client.diagnostics if a.status[1].level == b"\x02"], 5.0, "log diagnostics")
        assert "error" in diag[-1].status[1].message
    finally:
        session.close()


LOGGED_TYPES = [
    "rc_verifier_msgs/msg/VerificationStatus",
    "rc_verifier_msgs/msg/ControllerParams",
    "rc_verifier_msgs/msg/DisturbanceBounds",
    "nav_msgs/msg/Path",
    "std_msgs/msg/String",
    "diagnostic_msgs/msg/DiagnosticArray",
]


@pytest.mark.parametrize("msgtype", LOGGED_TYPES)
def test_definitions_of_logged_types(msgtype: str) -> None:
    """The embedded schema reads back, in rosbags and in mcap_ros2's decoder (Foxglove's format), as the type itself."""
    from mcap_ros2._dynamic import generate_dynamic
    from rosbags.typesys import get_types_from_msg

    from rc_verifier.bagio import typestore

    text = full_definition(msgtype)
    blocks = text.split(SEPARATOR + "\n")
    deps = [b.splitlines()[0].removeprefix("MSG: ") for b in blocks[1:]]
    assert all(d.count("/msg/") == 1 and len(d.split("/")) == 3 for d in deps), deps  # MSG: pkg/msg/Name
    assert len(deps) == len(set(deps)) and msgtype not in deps  # each dependency once
    if msgtype != "std_msgs/msg/String":
        assert "std_msgs/msg/Header" in deps and "builtin_interfaces/msg/Time" in deps
    store = typestore()
    parsed = get_types_from_msg(text, msgtype)
    assert set(parsed) == {msgtype, *deps}
    for name, fields in parsed.items():
        assert fields == store.fielddefs[name], name
    decoders = generate_dynamic(msgtype, text)
    assert msgtype in decoders or msgtype.replace("/msg/", "/") in decoders


def test_log_decodes_with_the_embedded_definition_only(tmp_path: Path) -> None:
    """mcap_ros2 (the format Foxglove reads) decodes the run log from its schemas, a witness included."""
    from mcap_ros2.decoder import DecoderFactory

    log = RunLog(str(tmp_path))
    status = VerificationStatus(verdict=VerificationStatus.FALSIFIED, verdict_label="FALSIFIED", problem="p", has_witness=True)
    status.witness.times, status.witness.states, status.witness.g = [0.0, 0.5], [1.0, 2.0, 3.0, 4.0], -0.25
    status.param_names, status.param_values = ["kp"], [1.5]
    assert log.write("/rc_verifier/status", status)
    log.close()
    with Path(log.path).open("rb") as f:
        reader = make_reader(f, decoder_factories=[DecoderFactory()])
        decoded = [m for _, _, _, m in reader.iter_decoded_messages()]
        schema = next(iter(reader.get_summary().schemas.values()))
    assert schema.encoding == "ros2msg" and schema.name == "rc_verifier_msgs/msg/VerificationStatus"
    (msg,) = decoded
    assert (msg.verdict, msg.verdict_label, msg.has_witness, msg.witness.g) == (2, "FALSIFIED", True, -0.25)
    assert list(msg.witness.states) == [1.0, 2.0, 3.0, 4.0] and list(msg.param_values) == [1.5]


def test_recorder_writes_the_received_bytes(tmp_path: Path) -> None:
    """The recorder subscribes raw, as rosbag2 does: the bag holds the bytes on the wire, which rosbags decodes."""
    from rclpy.node import Node
    from rclpy.qos import DurabilityPolicy, QoSProfile, ReliabilityPolicy

    from rc_verifier.bagio import BagReader
    from rc_verifier.ros.recorder import BagRecorder, RecordedTopic

    session = Session(next_domain_id())
    sent: list[VerificationStatus] = []
    try:
        recorder = session.add(BagRecorder(tmp_path / "bag", [RecordedTopic("/s", VerificationStatus, latched=True)],
                                           context=session.context))
        publisher_node = session.add(Node("h2_publisher", context=session.context))
        qos = QoSProfile(depth=10, reliability=ReliabilityPolicy.RELIABLE, durability=DurabilityPolicy.TRANSIENT_LOCAL)
        pub = publisher_node.create_publisher(VerificationStatus, "/s", qos)
        for i in range(3):
            msg = VerificationStatus(verdict=VerificationStatus.FALSIFIED, run_id=i + 1, problem="p", has_witness=True)
            msg.witness.times, msg.witness.states, msg.witness.genuine = [0.0, float(i)], [1.0, -1.0], True
            msg.input_names, msg.input_lower, msg.input_upper = ["w"], [-float(i)], [float(i)]
            sent.append(msg)
            pub.publish(msg)
        deadline = time.monotonic() + 10.0  # a guard against a hang; the test waits for the messages, not a time
        while recorder.counts["/s"] < len(sent) and time.monotonic() < deadline:
            time.sleep(0.05)
        recorder.close()
        assert recorder.error == "" and recorder.counts["/s"] == len(sent)
    finally:
        session.close()
    bag = BagReader(tmp_path / "bag")
    got = [bag.decode(r) for r in bag.messages()]
    assert [int(m.run_id) for m in got] == [1, 2, 3]
    for mine, theirs in zip(got, sent):
        assert list(mine.witness.times) == list(theirs.witness.times) and mine.witness.genuine
        assert list(mine.input_upper) == list(theirs.input_upper) and list(mine.input_names) == ["w"]
