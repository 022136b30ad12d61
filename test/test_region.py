"""Certified gain regions (rc_verifier/core/region.py) and their Dask scale-out (rc_verifier/distributed.py).

Soundness: every verified box of a coarse lane-keeping paving is re-simulated densely (reference
integrator) at its corners and centre under vertex and random disturbance sequences, with no violation;
every falsified point's witness re-simulates below zero on the original problem. Determinism: serial and
a LocalCluster of 2 worker processes give the same JSON (timings aside), also when a worker is killed
mid-run. An unreachable scheduler is one line and exit 2.
"""

from __future__ import annotations

import itertools
import json
import math
import os
import signal
import socket
import time

import numpy as np
import pytest

from rc_verifier import distributed, region_cli
from rc_verifier.core import reference
from rc_verifier.core.errors import InputError
from rc_verifier.core.region import (
    TASK_TIMING_KEYS,
    RegionRequest,
    RegionSettings,
    SerialRunner,
    bisect,
    decide_box,
    deterministic_part,
    lookup,
    pave,
)
from rc_verifier.core.registry import get_problem
from rc_verifier.core.uncertain import restrict, uncertain_config, uncertain_problem

RANGES = {"kp": (0.2, 6.0), "kd": (0.2, 6.0)}
SETTINGS = RegionSettings(budget=150)
DEPTH = 3

needs_dask = pytest.mark.skipif(not distributed.available(), reason="dask.distributed is not installed")


def _request(w: float = 1.0, depth: int = DEPTH) -> RegionRequest:
    return RegionRequest.of(get_problem("lane-keeping"), RANGES, {"w": (-w, w)}, settings=SETTINGS, depth=depth)


@pytest.fixture(scope="module")
def serial_region() -> dict:
    return pave(_request())


# ------------------------------------------------------------------------------------------ uncertain


def test_uncertain_config_moves_parameters_to_constant_states() -> None:
    p = get_problem("lane-keeping")
    cfg = uncertain_config(p, {"kp": (1.0, 2.0)})
    assert "kp" not in cfg["params"] and cfg["params"]["kd"] == p.params["kd"]
    assert cfg["states"]["kp"] == [1.0, 2.0] and cfg["initial"]["kp"] == [1.0, 2.0] and cfg["dynamics"]["kp"] == "0"
    ext = uncertain_problem(p, {"kp": (1.0, 2.0)})
    assert ext.state_names == ("e", "v", "kp")
    sub = restrict(ext, {"kp": (1.5, 2.0)})
    i = sub.state_names.index("kp")
    assert (sub.initial_box.lower[i], sub.initial_box.upper[i]) == (1.5, 2.0)
    assert sub.state_box.lower[i] < 1.5 and sub.state_box.upper[i] > 2.0  # X is padded, never narrower
    with pytest.raises(InputError, match="unknown parameter"):
        uncertain_config(p, {"kq": (0, 1)})
    with pytest.raises(InputError, match="lower < upper"):
        uncertain_config(p, {"kp": (2, 2)})


def test_bisect_splits_the_widest_relative_side() -> None:
    halves = bisect({"kp": (0.2, 6.0), "kd": (0.2, 3.1)}, RANGES)
    assert halves == [{"kp": (0.2, 3.1), "kd": (0.2, 3.1)}, {"kp": (3.1, 6.0), "kd": (0.2, 3.1)}]


# ------------------------------------------------------------------------------------------ soundness


def _g_dense(problem, x0: np.ndarray, seq: np.ndarray) -> float:
    f = problem.dynamics.batch(problem.params)
    states = tuple(problem.dynamics.states)
    preds = [a.predicate.compile(states) for a in problem.spec.atoms]
    w = reference.witness(problem.spec, preds, f, problem.state_names, problem.input_names, x0, list(seq), problem.dt,
                          [0.0] * len(preds))
    return float(w.g)


def _disturbances(problem, rng: np.random.Generator) -> list[np.ndarray]:
    lo, hi = problem.input_box.lower, problem.input_box.upper
    k, m = problem.horizon, problem.m
    out = [np.array(v, dtype=float).reshape(k, m) * (hi - lo) + lo for v in itertools.product([0.0, 1.0], repeat=k * m)]
    out += [np.zeros((k, m)) + 0.5 * (lo + hi)]
    out += [lo + (hi - lo) * rng.random((k, m)) for _ in range(8)]
    return out


def test_lane_keeping_paving_has_an_edge_and_is_sound(serial_region: dict) -> None:
    region = serial_region
    verdicts = {b["verdict"] for b in region["boxes"]}
    assert {"verified", "falsified"} <= verdicts, region["counts"]  # an edge: both sides are present
    assert 0 < region["certified_fraction"] < 1 and region["falsified_fraction"] > 0
    total = sum(np.prod([(b["params"][k][1] - b["params"][k][0]) / (RANGES[k][1] - RANGES[k][0]) for k in RANGES])
                for b in region["boxes"])
    assert total == pytest.approx(1.0)  # the boxes pave the whole parameter box
    base = get_problem("lane-keeping").with_input_box([-1.0], [1.0])
    rng = np.random.default_rng(0)
    checked = 0
    for box in region["boxes"]:
        if box["verdict"] == "verified":
            corners = list(itertools.product(*[box["params"][k] for k in RANGES]))
            centre = tuple(0.5 * (box["params"][k][0] + box["params"][k][1]) for k in RANGES)
            for point in [*corners, centre]:
                problem = base.with_params(dict(zip(RANGES, point)))
                x0 = problem.initial_box.lower
                for seq in _disturbances(problem, rng):
                    g = _g_dense(problem, x0, seq)
                    assert g >= 0, f"verified box {box['params']} violated at {point}: g = {g}"
                    checked += 1
        elif box["verdict"] == "falsified":
            point = box["point"]
            assert all(box["params"][k][0] <= point[k] <= box["params"][k][1] for k in RANGES)
            w = box["witness"]
            assert w["state_names"] == ["e", "v"]
            problem = base.with_params(point)
            g = _g_dense(problem, np.array(w["initial_state"]), np.array(w["input_sequence"]))
            assert g < 0, f"falsified point {point} re-simulates at g = {g}"
    assert checked > 0


def test_the_edge_is_where_it_should_be(serial_region: dict) -> None:
    """Small gains cannot hold |e| ≤ 0.5 against |w| ≤ 1; large ones can."""
    def verdict_at(kp: float, kd: float) -> set[str]:
        return {b["verdict"] for b in serial_region["boxes"]
                if b["params"]["kp"][0] <= kp <= b["params"]["kp"][1] and b["params"]["kd"][0] <= kd <= b["params"]["kd"][1]}

    assert verdict_at(0.3, 0.3) == {"falsified"}
    assert verdict_at(5.5, 5.5) == {"verified"}


def test_a_task_is_pure_in_its_box() -> None:
    req = _request()
    task = req.task("11", {"kp": (3.1, 6.0), "kd": (3.1, 6.0)})
    a, b = decide_box(task), decide_box(json.loads(json.dumps(task)))
    for r in (a, b):
        for k in TASK_TIMING_KEYS:
            r.pop(k)
    assert a == b and a["verdict"] == "verified"


def test_warming_is_timed_apart_and_changes_no_box(serial_region: dict) -> None:
    from rc_verifier.core.region import warm

    req = _request()
    task = req.task("10", {"kp": (3.1, 6.0), "kd": (0.2, 3.1)})
    cold = decide_box(task)
    assert warm(task) >= 0.0
    again = decide_box(task)
    for r in (cold, again):
        assert set(TASK_TIMING_KEYS) <= set(r)
        for k in TASK_TIMING_KEYS:
            r.pop(k)
    assert cold == again
    assert serial_region["timing"]["warm_time"] > 0.0  # SerialRunner.warm ran, outside the wall time
    assert "warm_time" not in json.dumps(deterministic_part(serial_region))


# ------------------------------------------------------------------------------------------ partial results


def test_interrupt_keeps_the_decided_boxes() -> None:
    req = _request(depth=3)
    seen = {"n": 0}

    def progress(_s: dict) -> None:
        seen["n"] += 1
        if seen["n"] == 4:
            raise KeyboardInterrupt

    region = pave(req, SerialRunner(), progress=progress)
    assert region["partial"] and "interrupted" in region["partial_reason"]
    decided = [b for b in region["boxes"] if b["verdict"] != "undecided"]
    assert decided, "the boxes decided before Ctrl-C are kept"
    total = sum(np.prod([(b["params"][k][1] - b["params"][k][0]) / 5.8 for k in RANGES]) for b in region["boxes"])
    assert total == pytest.approx(1.0)


def test_time_limit_stops_between_levels() -> None:
    req = RegionRequest.of(get_problem("lane-keeping"), RANGES, {"w": (-1.0, 1.0)}, settings=SETTINGS, depth=8,
                           time_limit=0.01)
    region = pave(req)
    assert region["partial"] and "time limit" in region["partial_reason"]


# ------------------------------------------------------------------------------------------ lookup


def test_lookup(serial_region: dict) -> None:
    region = serial_region
    verified = next(b for b in region["boxes"] if b["verdict"] == "verified")
    inside = {k: 0.5 * (verified["params"][k][0] + verified["params"][k][1]) for k in RANGES}
    assert lookup(region, inside, {"w": [-1.0, 1.0]}, "lane-keeping", 0.2) == verified
    assert lookup(region, inside, [[-0.5, 0.5]], "lane-keeping", 0.2) == verified  # a smaller disturbance box is covered
    assert lookup(region, inside, {"w": [-1.5, 1.5]}, "lane-keeping", 0.2) is None  # a larger one is not
    assert lookup(region, inside, {"w": [-1.0, 1.0]}, "paper-1", 0.2) is None
    corner = {k: verified["params"][k][1] for k in RANGES}  # closed boxes: the corner is covered
    assert lookup(region, corner, {"w": [-1.0, 1.0]}, "lane-keeping", 0.2) is not None
    falsified = next(b for b in region["boxes"] if b["verdict"] == "falsified")
    assert lookup(region, falsified["point"], {"w": [-1.0, 1.0]}, "lane-keeping", 0.2) == falsified
    assert lookup(region, falsified["point"], {"w": [-0.01, 0.01]}, "lane-keeping", 0.2) is None  # witness leaves it
    undecided = [b for b in region["boxes"] if b["verdict"] == "undecided"]
    for b in undecided:
        centre = {k: 0.5 * (b["params"][k][0] + b["params"][k][1]) for k in RANGES}
        found = lookup(region, centre, {"w": [-1.0, 1.0]}, "lane-keeping", 0.2)
        assert found is None or found["verdict"] == "verified"  # only on a shared edge with a verified box
    assert lookup(region, {**inside, "kd": 100.0}, {"w": [-1.0, 1.0]}, "lane-keeping", 0.2) is None
    assert lookup({"kind": "something else"}, inside, {"w": [-1, 1]}, "lane-keeping", 0.2) is None


# ------------------------------------------------------------------------------------------ CLI


def test_cli_serial_writes_json_and_png(tmp_path, capsys) -> None:
    out, png = tmp_path / "r.json", tmp_path / "r.png"
    code = region_cli.main(["lane-keeping", "--param", "kp=3.1:6", "--param", "kd=3.1:6", "--input", "w=-1,1",
                            "--depth", "1", "--budget", "150", "--serial", "--out", str(out), "--plot", str(png)])
    assert code == 0, capsys.readouterr().err
    region = json.loads(out.read_text())
    assert region["schema_version"] == 1 and region["counts"]["verified"] == 1 and region["certified_fraction"] == 1.0
    assert png.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    box = region["boxes"][0]
    assert set(box) >= {"params", "verdict", "point", "witness"}


@pytest.mark.parametrize("argv, needle", [
    (["lane-keeping", "--param", "kq=0:1"], "unknown parameter"),
    (["lane-keeping", "--param", "kp=2:1"], "LO < HI"),
    (["lane-keeping", "--param", "kp=0:1", "--input", "w=-9,9"], "declared"),
    (["no-such-problem", "--param", "kp=0:1"], "unknown problem"),
    (["lane-keeping"], "swept parameter"),
])
def test_cli_bad_input_is_one_line_exit_2(tmp_path, capsys, argv, needle) -> None:
    code = region_cli.main([*argv, "--serial", "--out", str(tmp_path / "r.json")])
    err = capsys.readouterr().err.strip()
    assert code == 2 and len(err.splitlines()) == 1 and needle in err, err


def test_without_dask_it_runs_serially_and_says_so(tmp_path, capsys, monkeypatch) -> None:
    monkeypatch.setattr(distributed, "available", lambda: False)
    code = region_cli.main(["lane-keeping", "--param", "kp=3.1:6", "--param", "kd=3.1:6", "--input", "w=-1,1", "--depth", "0",
                            "--budget", "150", "--quiet", "--out", str(tmp_path / "r.json")])
    captured = capsys.readouterr()
    assert code == 0
    assert "running serially" in captured.err and len(captured.err.strip().splitlines()) == 1
    assert json.loads((tmp_path / "r.json").read_text())["timing"]["runner"] == "serial"


def _closed_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]  # closed again when the socket closes: nothing listens there


@needs_dask
def test_unreachable_scheduler_is_one_line_exit_2(tmp_path, capsys) -> None:
    started = time.perf_counter()
    code = region_cli.main(["lane-keeping", "--param", "kp=0.2:6", "--scheduler", f"tcp://127.0.0.1:{_closed_port()}",
                            "--connect-timeout", "1", "--quiet", "--out", str(tmp_path / "r.json")])
    err = capsys.readouterr().err.strip()
    assert code == 2 and len(err.splitlines()) == 1 and "cannot reach the Dask scheduler" in err, err
    assert time.perf_counter() - started < 30
    assert not (tmp_path / "r.json").exists()


# ------------------------------------------------------------------------------------------ Dask


def _diff(a: dict, b: dict) -> str:
    """The first differences between two pavings, for the assertion message."""
    if a == b:
        return ""
    keys = [k for k in set(a) | set(b) if a.get(k) != b.get(k)]
    boxes_a = {x["path"]: x for x in a.get("boxes", [])}
    boxes_b = {x["path"]: x for x in b.get("boxes", [])}
    diff = [(p, (boxes_a.get(p) or {}).get("verdict"), (boxes_b.get(p) or {}).get("verdict"),
             (boxes_a.get(p) or {}).get("message", "")[:120], (boxes_b.get(p) or {}).get("message", "")[:120])
            for p in sorted(set(boxes_a) | set(boxes_b)) if boxes_a.get(p) != boxes_b.get(p)]
    return f"keys differ: {keys}; boxes differ: {diff[:4]}"


@needs_dask
def test_local_cluster_gives_the_serial_answer_even_when_a_worker_is_killed() -> None:
    request = _request(depth=2)  # 7 tasks: kept small, the machine is shared
    expected = deterministic_part(pave(request))
    assert {b["verdict"] for b in expected["boxes"]} >= {"verified", "falsified"}
    with distributed.DaskRunner(workers=2) as runner:
        same = pave(request, runner)
        got = deterministic_part(same)
        assert got == expected, _diff(expected, got)  # serial and LocalCluster(2 processes): identical
        assert same["timing"]["runner"].startswith("dask LocalCluster")

        pids = runner.client.run(os.getpid)
        killed: list[int] = []
        runner.batch_below = math.inf  # now every box's children go as one task (decide_boxes): also redone whole

        def progress(s: dict) -> None:
            if not killed and s["done"] >= 2:  # mid-run: while other boxes are in flight
                busy = [addr for addr, keys in runner.client.processing().items() if keys] or list(pids)
                pid = pids[sorted(busy)[0]]
                os.kill(pid, signal.SIGKILL)
                killed.append(pid)

        again = pave(request, runner, progress=progress)
        after = runner.client.run(os.getpid)
    assert killed and killed[0] not in after.values()  # the worker process really died (its nanny started another)
    got = deterministic_part(again)
    assert got == expected, _diff(expected, got)  # the killed worker's tasks were redone: same result
