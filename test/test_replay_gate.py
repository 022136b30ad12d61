"""The replay gate never passes on part of a session, and a bag cannot point outside itself (issue 11 §3).

Every damaged bag is built in ``tmp_path`` from a copy of a sample bag in ``bags/`` (sqlite rows
edited with ``sqlite3``, MCAP files rewritten record by record with ``mcap``), so the tests hold
whatever verdict codes the sample bags were recorded with. The rules checked:

* a topic the session needs that is missing, has another type, or lost messages: exit 2, one line;
* a recorded final verdict without a replayed run is a difference (exit 1 with ``--check``), listed;
* a file named by metadata.yaml (or metadata.yaml itself) outside the bag directory: exit 2, not opened.
"""

from __future__ import annotations

import dataclasses
import io
import json
import shutil
import sqlite3
from collections.abc import Callable
from pathlib import Path
from typing import Any

import pytest
import yaml
from replay_helpers import LANE, NODE_LOG, SQLITE, one_error_line, rewrite_mcap, run

PARAMS = "/rc_verifier/controller_params"
BOUNDS = "/rc_verifier/disturbance_bounds"
STATUS = "/rc_verifier/status"
PARAMS_TYPE = "rc_verifier_msgs/msg/ControllerParams"
STRING_TYPE = "std_msgs/msg/String"
DELETE_INPUTS = "DELETE FROM messages WHERE topic_id IN (SELECT id FROM topics WHERE name LIKE '%params' OR name LIKE '%bounds')"


# ------------------------------------------------------------------------------------ damaged copies


def sqlite_copy(dst: Path, *statements: str) -> Path:
    """A copy of the sqlite3 sample bag with ``statements`` run on its database."""
    shutil.copytree(SQLITE, dst)
    con = sqlite3.connect(dst / "lane_tuning_sqlite.db3")
    try:
        for sql in statements:
            con.execute(sql)
        con.commit()
    finally:
        con.close()
    return dst


def relist(bag: Path) -> None:
    """Make metadata.yaml's message counts those of the database: a bag that is consistent, only short of messages."""
    con = sqlite3.connect(next(bag.glob("*.db3")))
    try:
        query = "SELECT name, count(messages.id) FROM topics LEFT JOIN messages ON topics.id = messages.topic_id GROUP BY topics.id"
        counts = dict(con.execute(query))
    finally:
        con.close()
    meta = bag / "metadata.yaml"
    doc = yaml.safe_load(meta.read_text())
    info = doc["rosbag2_bagfile_information"]
    for entry in info["topics_with_message_count"]:
        entry["message_count"] = counts[entry["topic_metadata"]["name"]]
    info["message_count"] = sum(counts.values())
    for entry in info.get("files") or []:
        entry["message_count"] = sum(counts.values())
    meta.write_text(yaml.safe_dump(doc))


def lane_copy(dst: Path, **rewrite: Any) -> Path:
    """A copy of the mcap sample bag, its MCAP file rewritten; metadata.yaml as recorded (it still lists every message)."""
    dst.mkdir()
    shutil.copy(LANE / "metadata.yaml", dst / "metadata.yaml")
    rewrite_mcap(LANE / "lane_tuning.mcap", dst / "lane_tuning.mcap", **rewrite)
    return dst


def lane_copy_relisted(dst: Path, **rewrite: Any) -> Path:
    """A copy of the mcap sample bag rewritten, with a metadata.yaml that lists what the file now holds (rosbags writer)."""
    from rc_verifier.bagio import BagReader, BagWriter

    staging = lane_copy(dst.parent / f"{dst.name}.staging", **rewrite)
    reader = BagReader(staging / "lane_tuning.mcap")  # the bare file: its own summary, no metadata.yaml
    writer = BagWriter(dst)
    for topic, info in reader.topics.items():
        writer.add_topic(out_topic(topic, info))
    for record in reader.records:
        writer.write_raw(record.topic, record.time_ns, record.raw)
    writer.close()
    return dst


def out_topic(topic: str, info: Any) -> Any:
    """The topic as recorded, with its embedded definition (the bytes keep the layout they were recorded with)."""
    from rc_verifier.bagio import OutTopic

    return OutTopic(topic, info.msgtype, info.qos, info.msgdef if info.msgdef_format == "ros2msg" else "", info.digest)


# ------------------------------------------------------------------------------------ missing inputs


def test_deleted_input_rows_are_refused(capsys: pytest.CaptureFixture[str], tmp_path: Path) -> None:
    """The issue's case: every ControllerParams and DisturbanceBounds row deleted, metadata.yaml untouched."""
    bag = sqlite_copy(tmp_path / "deleted", DELETE_INPUTS)
    for flags in (["--check"], []):
        code, out, err = run(capsys, "replay", str(bag), *flags, "--out", str(tmp_path / "out"))
        line = one_error_line(err)
        assert code == 2 and out == "", (flags, out, err)
        assert f"{BOUNDS}: metadata.yaml lists 3 messages, lane_tuning_sqlite.db3 holds 0" in line or (
            f"{PARAMS}: metadata.yaml lists 3 messages, lane_tuning_sqlite.db3 holds 0" in line
        ), line
        assert "the bag is incomplete" in line and str(bag) in line


def test_recorded_verdicts_without_a_replayed_run_are_differences(capsys: pytest.CaptureFixture[str], tmp_path: Path) -> None:
    """The rows deleted and metadata.yaml made to agree: the inputs are recorded with zero messages, the statuses cite
    them; six recorded verdicts have no replayed run, and each is a difference, with or without --check."""
    bag = sqlite_copy(tmp_path / "zero", DELETE_INPUTS)
    relist(bag)
    code, out, err = run(capsys, "replay", str(bag), "--check", "--out", str(tmp_path / "out"))
    assert code == 1, out + err
    assert "check: 6 of 7 recorded verdicts are not reproduced (0 replayed differently, 6 not replayed at all):" in out
    missing = [ln for ln in out.splitlines() if ln.strip().startswith("differs: recorded") and "has no replayed run" in ln]
    assert len(missing) == 12, out  # each one in the table and in the check
    assert "is not in the bag (/rc_verifier/controller_params holds 0 messages)" in out
    assert "is not in the bag (/rc_verifier/disturbance_bounds holds 0 messages)" in out
    assert "note:" not in out and "check: all" not in out and err == ""
    code, out, err = run(capsys, "replay", str(bag), "--out", str(tmp_path / "out"))  # visible without --check, not fatal
    assert code == 0 and out.count("has no replayed run") == 6 and "differs: recorded" in out
    code, out, _ = run(capsys, "replay", str(bag), "--json", "--out", str(tmp_path / "out"))
    data = json.loads(out)
    assert len(data["differences"]) == 6 and all(d["match"] is False and d["missing"] for d in data["differences"])
    assert len(data["recorded_without_replay"]) == 6 and all(u["reason"] for u in data["recorded_without_replay"])


def test_statuses_citing_inputs_beyond_the_bag(capsys: pytest.CaptureFixture[str], tmp_path: Path) -> None:
    """The last ControllerParams removed (a consistent bag, one message short): the statuses answering it differ."""
    bag = lane_copy_relisted(tmp_path / "short", keep=lambda topic, i: not (topic == PARAMS and i == 3))
    code, out, err = run(capsys, "replay", str(bag), "--check", "--out", str(tmp_path / "out"))
    assert code == 1, out + err
    assert "its ControllerParams #4 is not in the bag (/rc_verifier/controller_params holds 3 messages)" in out
    assert "not replayed at all" in out


def test_missing_input_topic_that_statuses_cite(capsys: pytest.CaptureFixture[str], tmp_path: Path) -> None:
    """No ControllerParams topic at all, while the statuses answer ControllerParams #1..#3: a missing topic, exit 2."""
    from rc_verifier.bagio import BagReader, BagWriter

    reader = BagReader(SQLITE)
    bag = tmp_path / "no_params"
    writer = BagWriter(bag)
    for topic, info in reader.topics.items():
        if topic != PARAMS:
            writer.add_topic(out_topic(topic, info))
    for record in reader.records:
        if record.topic != PARAMS:
            writer.write_raw(record.topic, record.time_ns, record.raw)
    writer.close()
    for flags in (["--check"], []):
        code, out, err = run(capsys, "replay", str(bag), *flags, "--out", str(tmp_path / "out"))
        line = one_error_line(err)
        assert code == 2 and out == ""
        assert f"no topic {PARAMS} (expected {PARAMS_TYPE}, found none)" in line and "ControllerParams #1 to #3" in line


def test_node_log_without_its_input_messages(capsys: pytest.CaptureFixture[str], tmp_path: Path) -> None:
    """The node's own run log (bare MCAP) with the input channels kept but their messages dropped."""
    log = rewrite_mcap(NODE_LOG, tmp_path / "log.mcap", keep=lambda topic, i: topic not in (PARAMS, BOUNDS))
    code, out, err = run(capsys, "replay", str(log), "--check", "--out", str(tmp_path / "out"))
    assert code == 1, out + err
    assert "not replayed at all" in out and "check: all" not in out


# ------------------------------------------------------------------------------------ wrong types, lost messages


def test_type_changed_in_the_database(capsys: pytest.CaptureFixture[str], tmp_path: Path) -> None:
    """The params topic's type changed to std_msgs/msg/String in the database only (metadata.yaml as recorded)."""
    bag = sqlite_copy(tmp_path / "retyped", f"UPDATE topics SET type = '{STRING_TYPE}' WHERE name = '{PARAMS}'")
    for flags in (["--check"], []):
        code, out, err = run(capsys, "replay", str(bag), *flags, "--out", str(tmp_path / "out"))
        line = one_error_line(err)
        assert code == 2 and out == ""
        assert f"topic {PARAMS} is {STRING_TYPE} in lane_tuning_sqlite.db3 but {PARAMS_TYPE} in metadata.yaml" in line
        assert f"expected {PARAMS_TYPE}" in line


def test_type_changed_in_the_mcap_file(capsys: pytest.CaptureFixture[str], tmp_path: Path) -> None:
    """The same in an mcap bag: the params channel's schema says std_msgs/msg/String, metadata.yaml ControllerParams."""
    bag = lane_copy(tmp_path / "retyped", retype={PARAMS: (STRING_TYPE, b"string data\n")})
    code, out, err = run(capsys, "replay", str(bag), "--check", "--out", str(tmp_path / "out"))
    line = one_error_line(err)
    assert code == 2 and out == ""
    assert f"topic {PARAMS} is {STRING_TYPE} in lane_tuning.mcap but {PARAMS_TYPE} in metadata.yaml" in line


def test_statuses_lost_from_the_end_of_a_listed_bag(capsys: pytest.CaptureFixture[str], tmp_path: Path) -> None:
    """The last three statuses gone from the MCAP file (a session cut short, the file rewritten with a footer) while
    metadata.yaml lists them: refused, not passed on the part that is left."""
    from rc_verifier.bagio import BagReader

    n = BagReader(LANE).topics[STATUS].count
    bag = lane_copy(tmp_path / "cut", keep=lambda topic, i: not (topic == STATUS and i >= n - 3))
    code, out, err = run(capsys, "replay", str(bag), "--check", "--out", str(tmp_path / "out"))
    line = one_error_line(err)
    assert code == 2 and out == ""
    assert f"topic {STATUS}: metadata.yaml lists {n} messages, lane_tuning.mcap holds {n - 3}" in line


def test_stored_topic_that_metadata_does_not_list(capsys: pytest.CaptureFixture[str], tmp_path: Path) -> None:
    """metadata.yaml without its params entry: rosbags would skip the stored messages silently; refused."""
    bag = sqlite_copy(tmp_path / "unlisted")
    meta = bag / "metadata.yaml"
    doc = yaml.safe_load(meta.read_text())
    info = doc["rosbag2_bagfile_information"]
    info["topics_with_message_count"] = [e for e in info["topics_with_message_count"] if e["topic_metadata"]["name"] != PARAMS]
    meta.write_text(yaml.safe_dump(doc))
    code, _, err = run(capsys, "replay", str(bag), "--check", "--out", str(tmp_path / "out"))
    line = one_error_line(err)
    assert code == 2 and f"topic {PARAMS} is stored (3 messages of {PARAMS_TYPE} in lane_tuning_sqlite.db3) but not listed" in line


def test_stored_input_topic_under_another_name_that_metadata_does_not_list(capsys: pytest.CaptureFixture[str], tmp_path: Path) -> None:
    """A second ControllerParams topic in the database only: the replay cannot tell which one the node heard; refused."""
    bag = sqlite_copy(
        tmp_path / "extra",
        f"INSERT INTO topics (id, name, type, serialization_format, offered_qos_profiles, type_description_hash) SELECT 99, "
        f"'/tuner/gains', type, serialization_format, offered_qos_profiles, type_description_hash FROM topics WHERE name = '{PARAMS}'",
        f"INSERT INTO messages (topic_id, timestamp, data) SELECT 99, timestamp + 1, data FROM messages WHERE topic_id = "
        f"(SELECT id FROM topics WHERE name = '{PARAMS}')",
    )
    code, _, err = run(capsys, "replay", str(bag), "--check", "--out", str(tmp_path / "out"))
    line = one_error_line(err)
    assert code == 2 and "topic /tuner/gains is stored (3 messages of" in line and f"expected {PARAMS_TYPE} on /tuner/gains" in line


def test_a_second_final_status_for_the_same_inputs(capsys: pytest.CaptureFixture[str], tmp_path: Path) -> None:
    """A forged final status for run 2's inputs (another verdict) recorded just before the real one: before, the later
    one silently replaced it; now both are compared and the gate fails."""
    from rc_verifier.bagio import BagReader
    from rc_verifier.status_codes import VERDICT_CODES, is_running

    reader = BagReader(LANE)
    store = reader.store  # the bag's own definitions: the bytes keep their recorded layout
    statuses = [(r, reader.decode(r)) for r in reader.records if r.topic == STATUS]
    target = next(r for r, s in statuses if int(s.run_id) == 2 and not is_running(int(s.verdict), s.verdict_label))
    real = reader.decode(target)
    forged_label = "VERIFIED" if real.verdict_label != "VERIFIED" else "FALSIFIED"

    def extra(topic: str, i: int, t: int, data: bytes) -> list[tuple[int, bytes]]:
        if topic != STATUS:
            return []
        msg = store.deserialize_cdr(data, "rc_verifier_msgs/msg/VerificationStatus")
        if topic != STATUS or t != target.time_ns or int(msg.run_id) != 2:
            return []
        forged = dataclasses.replace(msg, verdict=VERDICT_CODES[forged_label.lower()], verdict_label=forged_label)
        return [(t - 1, bytes(store.serialize_cdr(forged, "rc_verifier_msgs/msg/VerificationStatus")))]

    bag = lane_copy_relisted(tmp_path / "forged", extra=extra)
    assert BagReader(bag).topics[STATUS].count == len(statuses) + 1
    code, out, err = run(capsys, "replay", str(bag), "--check", "--out", str(tmp_path / "out"))
    assert code == 1, out + err
    assert f"recorded {forged_label}, replayed {real.verdict_label}" in out
    assert "a second final status for the inputs that run 2 answered" in out


def test_a_lost_configuration_message(capsys: pytest.CaptureFixture[str], tmp_path: Path) -> None:
    """The second ~/config (eps 0.2 -> 0.4) gone from a consistent bag: the runs after it were recorded at ε = 0.4 and
    replayed at 0.2. Matching by seqs alone passed where the verdicts happened to agree; the recorded ε tells."""
    bag = lane_copy_relisted(tmp_path / "one_config", keep=lambda topic, i: not (topic == "/rc_verifier/config" and i == 1))
    code, out, err = run(capsys, "replay", str(bag), "--check", "--out", str(tmp_path / "out"))
    assert code == 1, out + err
    assert "but not the recorded run: replayed eps 0.2 (recorded 0.4)" in out and "check: all" not in out


def test_a_status_recorded_twice_is_no_difference(capsys: pytest.CaptureFixture[str], tmp_path: Path) -> None:
    """The same final status delivered twice (a latched status taken again): one answer, the gate passes."""
    from rc_verifier.bagio import BagReader
    from rc_verifier.status_codes import is_running

    store = BagReader(LANE).store

    def again(topic: str, i: int, t: int, data: bytes) -> list[tuple[int, bytes]]:
        if topic != STATUS:
            return []
        msg = store.deserialize_cdr(data, "rc_verifier_msgs/msg/VerificationStatus")
        return [] if is_running(int(msg.verdict), msg.verdict_label) or int(msg.run_id) != 3 else [(t + 1, data)]

    bag = lane_copy_relisted(tmp_path / "twice", extra=again)
    code, out, err = run(capsys, "replay", str(bag), "--check", "--out", str(tmp_path / "out"))
    assert code == 0 and "check: all 8 replayed verdicts match the recorded ones" in out, out + err


def test_a_status_for_other_inputs(capsys: pytest.CaptureFixture[str], tmp_path: Path) -> None:
    """A final status whose parameters are not those of the input it cites (same verdict): not the recorded run."""
    from rc_verifier.bagio import BagReader, BagWriter
    from rc_verifier.status_codes import is_running

    status_type = "rc_verifier_msgs/msg/VerificationStatus"
    reader = BagReader(LANE)
    store = reader.store
    bag = tmp_path / "forged_params"
    writer = BagWriter(bag)
    for topic, info in reader.topics.items():
        writer.add_topic(out_topic(topic, info))
    for record in reader.records:
        raw = record.raw
        if record.topic == STATUS:
            msg = store.deserialize_cdr(raw, status_type)
            if int(msg.run_id) == 3 and not is_running(int(msg.verdict), msg.verdict_label):
                values = msg.param_values.copy()
                values[0] += 0.25
                raw = bytes(store.serialize_cdr(dataclasses.replace(msg, param_values=values), status_type))
        writer.write_raw(record.topic, record.time_ns, raw)
    writer.close()
    code, out, err = run(capsys, "replay", str(bag), "--check", "--out", str(tmp_path / "out"))
    assert code == 1, out + err
    assert "but not the recorded run: replayed parameters kp=0.5 kd=0.5 (recorded kp=0.75 kd=0.5)" in out


# ------------------------------------------------------------------------------------ paths out of the bag


@pytest.fixture
def opened(monkeypatch: pytest.MonkeyPatch) -> list[Path]:
    """Every path opened through io.open / open while the test runs (Path.open and read_text go through io.open)."""
    seen: list[Path] = []
    real = io.open

    def spy(file: Any, *args: Any, **kwargs: Any) -> Any:
        if isinstance(file, (str, Path)):
            seen.append(Path(file))
        return real(file, *args, **kwargs)

    monkeypatch.setattr(io, "open", spy)
    monkeypatch.setattr("builtins.open", spy)
    return seen


def _secret(tmp_path: Path) -> Path:
    """A valid MCAP file outside the bag: what a hostile metadata.yaml points at."""
    (tmp_path / "elsewhere").mkdir()
    secret = tmp_path / "elsewhere" / "secret.mcap"
    shutil.copy(LANE / "lane_tuning.mcap", secret)
    return secret


def _edit_metadata(bag: Path, edit: Callable[[dict[str, Any]], None]) -> None:
    meta = bag / "metadata.yaml"
    doc = yaml.safe_load(meta.read_text())
    edit(doc["rosbag2_bagfile_information"])
    meta.write_text(yaml.safe_dump(doc))


@pytest.mark.parametrize("entry", ["../elsewhere/secret.mcap", "ABSOLUTE", "../../../../etc/passwd", "UP-TO-ROOT/etc/passwd"])
def test_relative_file_path_outside_the_bag(capsys: pytest.CaptureFixture[str], tmp_path: Path, opened: list[Path], entry: str) -> None:
    secret = _secret(tmp_path)
    bag = tmp_path / "bag"
    entry = str(secret) if entry == "ABSOLUTE" else entry.replace("UP-TO-ROOT/", "../" * len(bag.resolve().parts))
    shutil.copytree(LANE, bag)
    (bag / "lane_tuning.mcap").unlink()
    _edit_metadata(bag, lambda info: info.update(relative_file_paths=[entry]))
    opened.clear()  # what the replay opens, not the set-up
    code, out, err = run(capsys, "replay", str(bag), "--check", "--out", str(tmp_path / "out"))
    outside = {secret.resolve(), Path("/etc/passwd").resolve()}
    assert not [p for p in opened if p.resolve() in outside], opened  # before: opened, to look for an MCAP file in it
    line = one_error_line(err)
    assert code == 2 and out == ""
    assert f"relative_file_paths[0] {entry!r} resolves to" in line and "outside the bag directory" in line


def test_files_path_outside_the_bag(capsys: pytest.CaptureFixture[str], tmp_path: Path, opened: list[Path]) -> None:
    secret = _secret(tmp_path)
    bag = tmp_path / "bag"
    shutil.copytree(SQLITE, bag)
    _edit_metadata(bag, lambda info: info["files"][0].update(path=str(secret)))
    opened.clear()
    code, out, err = run(capsys, "replay", str(bag), "--out", str(tmp_path / "out"))
    assert not [p for p in opened if p.resolve() == secret.resolve()]
    assert code == 2 and out == "" and "files[0].path" in one_error_line(err) and "outside the bag directory" in err


def test_symlinks_out_of_the_bag(capsys: pytest.CaptureFixture[str], tmp_path: Path, opened: list[Path]) -> None:
    """The storage file, or metadata.yaml itself, a symlink to a file outside the bag: refused; one inside: fine."""
    secret = _secret(tmp_path)
    bag = tmp_path / "bag"
    shutil.copytree(LANE, bag)
    (bag / "lane_tuning.mcap").unlink()
    (bag / "lane_tuning.mcap").symlink_to(secret)
    opened.clear()
    code, out, err = run(capsys, "replay", str(bag), "--check", "--out", str(tmp_path / "out"))
    assert not [p for p in opened if p.resolve() == secret.resolve()]  # before: replayed it, exit 0
    assert code == 2 and out == "" and "outside the bag directory" in one_error_line(err)

    meta_bag = tmp_path / "meta_bag"
    meta_bag.mkdir()
    shutil.copy(LANE / "lane_tuning.mcap", meta_bag / "lane_tuning.mcap")
    shutil.copy(LANE / "metadata.yaml", secret.parent / "metadata.yaml")
    (meta_bag / "metadata.yaml").symlink_to(secret.parent / "metadata.yaml")
    code, out, err = run(capsys, "replay", str(meta_bag), "--out", str(tmp_path / "out"))
    assert code == 2 and out == "" and "metadata.yaml resolves to" in one_error_line(err)

    inside = tmp_path / "inside"
    shutil.copytree(LANE, inside)
    (inside / "data").mkdir()
    (inside / "lane_tuning.mcap").rename(inside / "data" / "real.mcap")
    (inside / "lane_tuning.mcap").symlink_to(inside / "data" / "real.mcap")
    code, out, err = run(capsys, "replay", str(inside), "--check", "--out", str(tmp_path / "out_inside"))
    assert code == 0 and "check: all 8 replayed verdicts match" in out, out + err
