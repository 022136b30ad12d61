"""The node's ``region_file``: inputs inside a verified box are answered at once, then confirmed by a fresh run.

The map is computed here, serially, by ``rc-verifier region`` over a small gain box of lane-keeping that the
reach method proves whole (one box, depth 0); the node runs in-process (own Context, discovery OFF).
"""

from __future__ import annotations

from pathlib import Path

import pytest
from rc_verifier_msgs.msg import VerificationStatus

from rc_verifier.cli import main as cli_main
from rc_verifier.ros.harness import Session, VerifierClient
from rc_verifier.ros.harness import start_verifier as start

BOX = {"disturbance.lower": [-0.3], "disturbance.upper": [0.3]}


@pytest.fixture(scope="module")
def region_map(tmp_path_factory: pytest.TempPathFactory) -> Path:
    out = tmp_path_factory.mktemp("region") / "lane.json"
    code = cli_main(["region", "lane-keeping", "--param", "kp=0.95:1.05", "--param", "kd=1.15:1.25", "--input", "w=-0.3,0.3",
                     "--depth", "0", "--serial", "--quiet", "--out", str(out)])
    assert code == 0 and out.exists()
    return out


def statuses_of(client: VerifierClient, seq: int) -> list[VerificationStatus]:
    return [m for m in client.statuses if m.params_seq == seq]


def test_an_input_in_a_verified_box_is_answered_from_the_map_then_confirmed(session: Session, region_map: Path) -> None:
    node, client = start(session, region_file=str(region_map), run_on_start=False, **BOX)
    seq = client.send_params(["kp", "kd"], [1.0, 1.2])
    first = client.wait_final(params_seq=seq)
    assert first.verdict == VerificationStatus.VERIFIED and "region map" in first.detail, first.detail
    assert str(region_map) in first.detail and "kp in [0.95, 1.05]" in first.detail
    # the fresh run of the same run id follows: RUNNING before the map's answer, its own verdict after it
    confirmed = client.wait_until(
        lambda: [m for m in statuses_of(client, seq) if m.verdict == VerificationStatus.VERIFIED and "region map" not in m.detail],
        60.0, "the confirming fresh run",
    )[-1]
    kinds = [(m.verdict, "region map" in m.detail) for m in statuses_of(client, seq)]
    assert kinds[0][0] == VerificationStatus.RUNNING and kinds.index((VerificationStatus.VERIFIED, True)) < kinds.index(
        (VerificationStatus.VERIFIED, False))
    assert confirmed.run_id == first.run_id and confirmed.compute_time > 0
    assert node.counts["region_answers"] == 1

    outside = client.send_params(["kp", "kd"], [2.0, 1.2])  # outside the box: only the fresh run answers
    final = client.wait_final(params_seq=outside, timeout=60.0)
    assert "region map" not in final.detail and all("region map" not in m.detail for m in statuses_of(client, outside))
    assert node.counts["region_answers"] == 1


def test_wider_bounds_than_the_map_are_not_answered_from_it(session: Session, region_map: Path) -> None:
    node, client = start(session, region_file=str(region_map), run_on_start=False, **BOX)
    seq = client.send_bounds(["w"], [-0.5], [0.5])
    final = client.wait_final(bounds_seq=seq, timeout=60.0)
    assert "region map" not in final.detail and node.counts["region_answers"] == 0


def test_a_bad_region_file_is_one_error_and_the_node_verifies_as_usual(session: Session, tmp_path: Path) -> None:
    bad = tmp_path / "broken.json"
    bad.write_text("{not json", encoding="utf-8")
    _node, client = start(session, region_file=str(bad), **BOX)
    first = client.wait_final(run_id=1, timeout=60.0)
    assert first.verdict == VerificationStatus.VERIFIED and "region map" not in first.detail

    def region_value() -> str | None:
        for array in reversed(client.diagnostics):
            values = {kv.key: kv.value for kv in array.status[0].values}
            if "region_map" in values:
                return values["region_map"]
        return None

    shown = client.wait_until(region_value, 10.0, "the region_map diagnostic")
    assert "broken.json" in shown and "not JSON" in shown
