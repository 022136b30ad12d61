"""The node's region_file gate (rc_verifier/ros/region_gate.py): hits only where the map proves the input.

A real (coarse) lane-keeping map is computed once; a hit needs the same problem and fingerprint, the
same ε, the parameters inside a verified box and the disturbance box inside the map's. Every other
case misses, and a file that is not a readable region map is one line naming the problem.
"""

from __future__ import annotations

import copy
import json
from pathlib import Path

import pytest

from rc_verifier.core.errors import InputError
from rc_verifier.core.region import RegionRequest, RegionSettings, pave, problem_fingerprint
from rc_verifier.core.registry import get_problem
from rc_verifier.ros.region_gate import RegionGate, RegionMapError

W = 1.0


@pytest.fixture(scope="module")
def region() -> dict:
    req = RegionRequest.of(get_problem("lane-keeping"), {"kp": (0.2, 6.0), "kd": (0.2, 6.0)}, {"w": (-W, W)},
                           settings=RegionSettings(budget=400), depth=2)
    out = pave(req)
    assert out["counts"]["verified"] >= 1, out["counts"]  # the map has something to answer with
    return out


@pytest.fixture()
def gate(region: dict, tmp_path: Path) -> RegionGate:
    f = tmp_path / "map.json"
    f.write_text(json.dumps(region))
    return RegionGate(f)


def _cfg() -> dict:
    return dict(get_problem("lane-keeping").config)


def _centre(region: dict, verdict: str = "verified") -> tuple[dict, dict]:
    box = next(b for b in region["boxes"] if b["verdict"] == verdict)
    return box, {k: 0.5 * (lo + hi) for k, (lo, hi) in box["params"].items()}


def test_a_point_in_a_verified_box_hits_and_cites_the_box(gate: RegionGate, region: dict) -> None:
    box, params = _centre(region)
    hit = gate.lookup("lane-keeping", _cfg(), region["eps"], params, {"w": [-0.3, 0.3]})
    assert hit is not None and hit.box["params"] == box["params"] and hit.box["verdict"] == "verified"
    detail = hit.detail()
    assert f"from region map {gate.file}" in detail and repr(box["path"]) in detail
    # a corner of the box is in it too (closed box), and so are the map's full bounds
    corner = {k: lo for k, (lo, _hi) in box["params"].items()}
    assert gate.lookup("lane-keeping", _cfg(), region["eps"], corner, {"w": [-W, W]}) is not None


def test_misses(gate: RegionGate, region: dict) -> None:
    _box, params = _centre(region)
    eps = region["eps"]
    ok = {"w": [-0.3, 0.3]}
    assert gate.lookup("lane-keeping", _cfg(), eps, params, ok) is not None  # the reference hit
    assert gate.lookup("lane-keeping", _cfg(), eps * 0.5, params, ok) is None  # other ε
    assert gate.lookup("lane-keeping", _cfg(), None, params, ok) is None
    assert gate.lookup("lane-keeping", _cfg(), eps, params, {"w": [-W - 0.1, 0.3]}) is None  # bounds wider than the map's
    assert gate.lookup("lane-keeping", _cfg(), eps, params, {"v": [-0.3, 0.3]}) is None  # another input
    assert gate.lookup("other", _cfg(), eps, params, ok) is None  # wrong problem
    assert gate.lookup("lane-keeping", None, eps, params, ok) is None  # no config: no fingerprint to compare
    other = _cfg()
    other["dynamics"] = {"e": "v", "v": "-kp*e - kd*v + 2*w"}  # same name, other dynamics
    assert problem_fingerprint(other) != region["problem_fingerprint"]
    assert gate.lookup("lane-keeping", other, eps, params, ok) is None
    assert gate.lookup("lane-keeping", _cfg(), eps, {**params, "extra": 1.0}, ok) is None  # a parameter the map lacks
    assert gate.lookup("lane-keeping", _cfg(), eps, {"kp": params["kp"]}, ok) is None  # a swept parameter missing
    assert gate.lookup("lane-keeping", _cfg(), eps, {k: float("nan") for k in params}, ok) is None
    # parameters outside every verified box: below the swept range, and inside a falsified box
    assert gate.lookup("lane-keeping", _cfg(), eps, {"kp": 0.1, "kd": 0.1}, ok) is None
    verified = [b for b in region["boxes"] if b["verdict"] == "verified"]
    for b in region["boxes"]:
        if b["verdict"] != "verified":
            _, inside = _centre({"boxes": [b]}, b["verdict"])
            if not any(all(v["params"][k][0] <= inside[k] <= v["params"][k][1] for k in inside) for v in verified):
                assert gate.lookup("lane-keeping", _cfg(), eps, inside, ok) is None


def test_cosmetic_changes_and_other_gains_keep_the_fingerprint() -> None:
    cfg = _cfg()
    changed = copy.deepcopy(cfg)
    changed["description"] = "another text"
    changed["params"] = {"kp": 3.0, "kd": 4.0}
    changed["inputs"]["w"]["default"] = [-1.0, 1.0]
    assert problem_fingerprint(changed) == problem_fingerprint(cfg)
    changed["horizon"] = cfg["horizon"] + 1
    assert problem_fingerprint(changed) != problem_fingerprint(cfg)


def test_a_fixed_parameter_must_be_given_and_equal(region: dict, tmp_path: Path) -> None:
    fixed = copy.deepcopy(region)
    fixed["fixed_params"] = {"c": 2.0}
    f = tmp_path / "fixed.json"
    f.write_text(json.dumps(fixed))
    gate = RegionGate(f)
    _box, params = _centre(region)
    ok = {"w": [-0.3, 0.3]}
    assert gate.lookup("lane-keeping", _cfg(), region["eps"], {**params, "c": 2.0}, ok) is not None
    assert gate.lookup("lane-keeping", _cfg(), region["eps"], {**params, "c": 2.5}, ok) is None
    assert gate.lookup("lane-keeping", _cfg(), region["eps"], params, ok) is None


@pytest.mark.parametrize(("content", "needle"), [
    (None, "cannot read"),
    ("{not json", "not JSON"),
    (b"\xff\xfe\x00binary", "not UTF-8"),
    ("[" * 100_000, "nested too deeply"),
    (json.dumps([1, 2]), "not a region map"),
    (json.dumps({"kind": "rc_verifier.region", "schema_version": 99}), "schema_version 99"),
])
def test_unreadable_or_foreign_files_are_one_line(tmp_path: Path, content: str | bytes | None, needle: str) -> None:
    f = tmp_path / "map.json"
    if isinstance(content, bytes):
        f.write_bytes(content)
    elif content is not None:
        f.write_text(content)
    with pytest.raises(RegionMapError) as err:
        RegionGate(f)
    assert needle in str(err.value) and "\n" not in str(err.value) and str(f) in str(err.value)
    assert isinstance(err.value, InputError)


@pytest.mark.parametrize(("edit", "needle"), [
    (lambda r: r.pop("problem_fingerprint"), "problem_fingerprint"),
    (lambda r: r.update(eps=-1), "eps"),
    (lambda r: r["boxes"][0].update(verdict="maybe"), "box 0"),
    (lambda r: r["boxes"][0]["params"].pop("kd"), "box 0"),
    (lambda r: r["boxes"][0]["params"].update(kp=[2.0, 1.0]), "box 0"),
    (lambda r: r["inputs"].update(w=[1.0]), "inputs"),
])
def test_a_malformed_map_is_one_line(region: dict, tmp_path: Path, edit, needle: str) -> None:
    bad = copy.deepcopy(region)
    edit(bad)
    f = tmp_path / "bad.json"
    f.write_text(json.dumps(bad))
    with pytest.raises(RegionMapError) as err:
        RegionGate(f)
    assert needle in str(err.value) and "\n" not in str(err.value)
