"""``rc-verifier plot``: PNGs of a result (explored chains, unsafe set, witness) and of a bag (verdict timeline).

What is drawn is checked on the figure's artists (found by their gid: the witness line and its
data, the chains, the unsafe set, one coloured span per recorded verdict, the robustness markers,
the inputs each verdict answered) and on pixel colours of the saved PNG at known places; every bad
source must fail in one line.
"""

from __future__ import annotations

import json
import re
from pathlib import Path
from typing import Any

import numpy as np
import pytest
from matplotlib.image import imread
from replay_helpers import LANE, run

from rc_verifier import plot as plot_module
from rc_verifier.bagio import BagReader
from rc_verifier.core.registry import get_problem
from rc_verifier.core.verify import verify
from rc_verifier.plot import COLORS, MAX_CHAINS, _chains
from rc_verifier.status_codes import is_running, label_of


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


@pytest.fixture
def figures(monkeypatch: pytest.MonkeyPatch) -> list[Any]:
    """Every figure ``plot`` saves, kept for its artists (the PNG is still written)."""
    kept: list[Any] = []
    save = plot_module._save

    def keep(fig: Any, out: Path) -> None:
        kept.append(fig)
        save(fig, out)

    monkeypatch.setattr(plot_module, "_save", keep)
    return kept


def by_gid(fig: Any, prefix: str) -> list[Any]:
    """The artists of ``fig`` whose gid starts with ``prefix``, in drawing order."""
    return [a for ax in fig.axes for a in ax.get_children() if str(a.get_gid() or "").startswith(prefix)]


def rgb(color: Any) -> tuple[float, float, float]:
    from matplotlib.colors import to_rgb

    return tuple(round(c, 3) for c in to_rgb(color))  # type: ignore[return-value]


def test_result_with_witness(capsys: pytest.CaptureFixture[str], tmp_path: Path, figures: list[Any]) -> None:
    source = result_file(tmp_path, "lane-keeping", params={"kp": 1.0, "kd": 1.2}, box=([-1.0], [1.0]))
    data = json.loads(source.read_text())
    assert data["verdict"] == "falsified" and data["witness"]["genuine"]
    png = tmp_path / "witness.png"
    code, out, err = run(capsys, "plot", str(source), "-o", str(png))
    assert code == 0, err
    assert f"of {MAX_CHAINS}" not in out and "witness yes" in out and "always inside box" in out
    assert_png(png)
    code, out, err = run(capsys, "plot", str(source), "-o", str(tmp_path / "ve.png"), "--x", "v", "--y", "e")
    assert code == 0, err
    assert_png(tmp_path / "ve.png")

    # the second picture, v across and e up: the witness is the recorded trajectory, in the falsifier's red
    fig = figures[-1]
    names = data["state_names"]
    states = np.asarray(data["witness"]["states"], dtype=float).reshape(len(data["witness"]["times"]), len(names))
    (line,) = by_gid(fig, "witness")
    assert np.allclose(line.get_xdata(), states[:, names.index("v")]) and np.allclose(line.get_ydata(), states[:, names.index("e")])
    assert rgb(line.get_color()) == rgb(COLORS["FALSIFIED"])
    chains = by_gid(fig, "chain")
    drawn = re.search(r": (\d+) of (\d+) chains", out)
    assert drawn is not None and len(chains) == int(drawn[1]) <= int(drawn[2])  # "N of M chains": N lines drawn
    (unsafe,) = by_gid(fig, "unsafe:")
    assert rgb(unsafe.get_facecolor()[0]) == rgb("#d62728")
    assert rgb(fig.axes[0].title.get_color()) == rgb(COLORS["FALSIFIED"])


def test_result_with_moving_target(capsys: pytest.CaptureFixture[str], tmp_path: Path) -> None:
    source = result_file(tmp_path, "paper-4")
    png = tmp_path / "paper4.png"
    code, out, err = run(capsys, "plot", str(source), "-o", str(png))
    assert code == 0, err
    assert "eventually inside box" in out
    assert_png(png)


def test_bag_timeline(capsys: pytest.CaptureFixture[str], tmp_path: Path, figures: list[Any]) -> None:
    png = tmp_path / "session.png"
    code, out, err = run(capsys, "plot", str(LANE), "-o", str(png))
    assert code == 0, err
    assert "7 verdicts and 1 bad input" in out
    assert_png(png)

    # what the bag says, read independently: the final statuses of runs (bad inputs, run 0, are marked apart)
    reader = BagReader(LANE)
    statuses = [reader.decode(r) for r in reader.messages({"/rc_verifier/status"})]
    final = [s for s in statuses if not is_running(int(s.verdict), s.verdict_label)]
    runs = [s for s in final if int(s.run_id) != 0 or label_of(int(s.verdict), s.verdict_label) != plot_module.ERROR]
    assert len(runs) == 7
    fig = figures[-1]
    spans = by_gid(fig, "verdict:")
    assert [a.get_gid() for a in spans] == [f"verdict:{int(s.run_id)}" for s in runs]
    assert [rgb(a.get_facecolor()) for a in spans] == [rgb(COLORS[label_of(int(s.verdict), s.verdict_label)]) for s in runs]
    assert len({rgb(a.get_facecolor()) for a in spans}) >= 2  # the session has more than one verdict: colours differ
    markers = by_gid(fig, "robustness:")
    assert [float(m.get_ydata()[0]) for m in markers] == [float(s.robustness) for s in runs if np.isfinite(float(s.robustness))]
    kp = by_gid(fig, "input:kp")[0]
    answered = [float(dict(zip(s.param_names, s.param_values))["kp"]) for s in runs]
    assert list(kp.get_ydata())[: len(answered)] == answered  # the gain each verdict answered, as a step

    # the PNG itself: inside the widest span (away from its label), the pixel is that verdict's colour over white
    image = imread(png)[..., :3]
    strip = fig.axes[0]
    widest = max(spans, key=lambda a: a.get_width())
    x0, width = widest.get_x(), widest.get_width()
    px, py = strip.transData.transform((x0 + 0.15 * width, 0.12))
    pixel = image[round(float(image.shape[0] - py)), round(float(px))]
    want = 0.85 * np.array(rgb(widest.get_facecolor())) + 0.15  # alpha 0.85 on white
    assert np.allclose(pixel, want, atol=0.03), (pixel, want)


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
