"""``rc-verifier plot``: PNGs of a result (explored chains, unsafe set, witness) and of a bag (verdict timeline).

The pictures themselves were looked at by eye when the module was written; here they are checked
to be real PNGs of a legible size, and every bad source to fail in one line.
"""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest
from matplotlib.image import imread

from rc_verifier.cli import main
from rc_verifier.core.registry import get_problem
from rc_verifier.core.verify import verify
from rc_verifier.plot import MAX_CHAINS, _chains

REPO = Path(__file__).resolve().parents[1]
LANE = REPO / "bags" / "lane_tuning"


def result_file(
    tmp_path: Path, name: str, params: dict[str, float] | None = None, box: tuple[list[float], list[float]] | None = None
) -> Path:
    problem = get_problem(name).with_params(params or {})
    if box is not None:
        problem = problem.with_input_box(*box)
    path = tmp_path / f"{name}.json"
    path.write_text(json.dumps(verify(problem).to_dict()), encoding="utf-8")
    return path


def assert_png(path: Path, min_width: int = 1000, min_height: int = 600) -> None:
    assert path.stat().st_size > 10_000, path.stat().st_size
    image = imread(path)
    height, width = image.shape[:2]
    assert width >= min_width and height >= min_height, image.shape
    assert np.std(image[..., :3]) > 0.05  # not a blank canvas


def run(capsys: pytest.CaptureFixture[str], *argv: str) -> tuple[int, str, str]:
    code = main(list(argv))
    captured = capsys.readouterr()
    return code, captured.out, captured.err


def test_result_with_witness(capsys: pytest.CaptureFixture[str], tmp_path: Path) -> None:
    source = result_file(tmp_path, "lane-keeping", params={"kp": 1.0, "kd": 1.2}, box=([-1.0], [1.0]))
    assert json.loads(source.read_text())["verdict"] == "falsified"
    png = tmp_path / "witness.png"
    code, out, err = run(capsys, "plot", str(source), "-o", str(png))
    assert code == 0, err
    assert f"of {MAX_CHAINS}" not in out and "witness yes" in out and "always inside box" in out
    assert_png(png)
    code, out, err = run(capsys, "plot", str(source), "-o", str(tmp_path / "ve.png"), "--x", "v", "--y", "e")
    assert code == 0, err
    assert_png(tmp_path / "ve.png")


def test_result_with_moving_target(capsys: pytest.CaptureFixture[str], tmp_path: Path) -> None:
    source = result_file(tmp_path, "paper-4")
    png = tmp_path / "paper4.png"
    code, out, err = run(capsys, "plot", str(source), "-o", str(png))
    assert code == 0, err
    assert "eventually inside box" in out
    assert_png(png)


def test_bag_timeline(capsys: pytest.CaptureFixture[str], tmp_path: Path) -> None:
    png = tmp_path / "session.png"
    code, out, err = run(capsys, "plot", str(LANE), "-o", str(png))
    assert code == 0, err
    assert "7 verdicts and 1 bad input" in out
    assert_png(png)


def test_chain_subset_is_deterministic_and_bounded() -> None:
    a = _chains(3, 50, 3, np.random.default_rng(0))
    b = _chains(3, 50, 3, np.random.default_rng(0))
    assert a[2] == 3 * 50**3 and a[0].size == MAX_CHAINS
    assert np.array_equal(a[0], b[0]) and np.array_equal(a[1], b[1])
    assert {tuple(row) for row in a[1]} >= {(0, 0, 0), (49, 49, 49), (0, 49, 0)}  # the extremes and their switchings
    roots, seqs, total = _chains(2, 3, 2, np.random.default_rng(0))
    assert total == 18 and roots.size == 18 and len({(r, *s) for r, s in zip(roots, map(tuple, seqs))}) == 18


@pytest.mark.parametrize(
    "argv, words",
    [
        (["plot", "/nonexistent/result.json", "-o", "x.png"], "no such file"),
        (["plot", "{src}", "-o", "{tmp}/x.jpg"], "PNG"),
        (["plot", "{notjson}", "-o", "{tmp}/x.png"], "not a result JSON"),
        (["plot", "{src}", "-o", "{tmp}/x.png", "--x", "speed", "--y", "e"], "--x speed: not a state"),
        (["plot", "{src}", "-o", "{tmp}/x.png", "--x", "e"], "--x and --y go together"),
        (["plot", str(LANE), "-o", "{tmp}/x.png", "--x", "e", "--y", "v"], "apply to a result JSON"),
        (["plot", "{nostatus}", "-o", "{tmp}/x.png"], "no VerificationStatus"),
    ],
    ids=["missing", "not-png", "not-json", "unknown-state", "x-without-y", "axes-for-bag", "bag-without-status"],
)
def test_errors_are_one_line(capsys: pytest.CaptureFixture[str], tmp_path: Path, argv: list[str], words: str) -> None:
    src = tmp_path / "r.json"
    src.write_text(json.dumps({"schema_version": 1, "verdict": "verified", "problem": "lane-keeping", "state_names": ["e", "v"]}))
    notjson = tmp_path / "n.json"
    notjson.write_text("not json")
    nostatus = tmp_path / "nostatus"
    if "{nostatus}" in argv:
        from rc_verifier.bagio import BagReader, BagWriter, OutTopic

        reader = BagReader(LANE)
        writer = BagWriter(nostatus)
        writer.add_topic(OutTopic("/rc_verifier/controller_params", "rc_verifier_msgs/msg/ControllerParams"))
        for record in reader.records:
            if record.topic == "/rc_verifier/controller_params":
                writer.write_raw(record.topic, record.time_ns, record.raw)
        writer.close()
    args = [a.format(src=src, tmp=tmp_path, notjson=notjson, nostatus=nostatus) for a in argv]
    code, _, err = run(capsys, *args)
    lines = err.strip().splitlines()
    assert code == 2 and len(lines) == 1 and lines[0].startswith("rc-verifier: error: ") and words in lines[0], err
