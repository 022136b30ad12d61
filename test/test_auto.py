"""method="auto": the default decides, lists what it tried, survives a failing method and keeps its time limit."""

from __future__ import annotations

import json
import time

import numpy as np
import pytest

from rc_verifier.cli import main
from rc_verifier.core import auto as auto_module
from rc_verifier.core.falsify import probe
from rc_verifier.core.problem_file import problem_from_config
from rc_verifier.core.registry import get_problem
from rc_verifier.core.result import Verdict
from rc_verifier.core.verify import verify


def chain5(bound: float) -> dict:
    """Five first-order lags in a chain driven by a gust: x5 peaks near 0.6·w_max·…; spec |x5| ≤ bound."""
    names = [f"x{i}" for i in range(1, 6)]
    dynamics = {"x1": "-x1 + w"} | {names[i]: f"-{names[i]} + {names[i - 1]}" for i in range(1, 5)}
    return {
        "name": "chain5",
        "states": {n: [-3.0, 3.0] for n in names},
        "initial": {n: [-0.05, 0.05] for n in names},
        "inputs": {"w": [-1.0, 1.0]},
        "dynamics": dynamics,
        "dt": 0.5,
        "horizon": 8,
        "spec": {"always": {"inside_box": {"coords": ["x5"], "center": [0.0], "half_width": bound}}},
        "eps": 0.05,
    }


def test_the_cli_default_is_auto_and_lists_its_attempts(capsys: pytest.CaptureFixture[str]) -> None:
    assert main(["verify", "lane-keeping", "--json"]) == 0
    data = json.loads(capsys.readouterr().out)
    assert data["verdict"] == "verified" and data["method"] == "uniform"
    assert [a["method"] for a in data["attempts"]] == ["uniform"]
    assert data["attempts"][0]["verdict"] == "verified"
    assert 0 < data["robustness"] <= data["counts"]["least_chain_g"]


def test_a_uniform_option_selects_the_uniform_search(capsys: pytest.CaptureFixture[str]) -> None:
    assert main(["verify", "lane-keeping", "--search", "tree", "--json"]) == 0
    out = capsys.readouterr()
    data = json.loads(out.out)
    assert data["attempts"] == [] and data["method"] == "uniform" and data["certificate"]["search"] == "tree"
    assert "deprecated" not in out.err


def test_the_old_mode_option_still_selects_the_uniform_search(capsys: pytest.CaptureFixture[str]) -> None:
    assert main(["verify", "lane-keeping", "--mode", "tree", "--json"]) == 0
    out = capsys.readouterr()
    data = json.loads(out.out)
    assert data["attempts"] == [] and data["method"] == "uniform" and data["certificate"]["search"] == "tree"
    assert [line for line in out.err.splitlines() if "deprecated" in line] == [
        "rc-verifier: --mode is deprecated: use --search tree"
    ]


def test_probe_finds_a_genuine_witness_where_the_uniform_search_is_hopeless() -> None:
    problem = problem_from_config(chain5(0.3), "test")
    uniform = verify(problem, budget=2e7)
    assert uniform.verdict is Verdict.OVER_BUDGET
    result = verify(problem, method="auto", time_limit=20.0)
    assert result.verdict is Verdict.FALSIFIED, result.message
    w = result.witness
    assert w is not None and w.genuine and w.g < 0 and result.robustness == w.g
    assert result.attempts[-1]["method"] == "probe" and result.attempts[-1]["verdict"] == "falsified"
    # the witness is a real trajectory of the chain: its inputs lie in U, its initial state in X_init
    assert np.all(np.abs(w.input_sequence) <= 1.0) and np.all(np.abs(w.initial_state) <= 0.05)


def test_the_probe_is_deterministic_for_a_seed() -> None:
    problem = problem_from_config(chain5(0.3), "test")
    a = probe(problem, time_limit=5.0, seed=3)
    b = probe(problem, time_limit=5.0, seed=3)
    assert a.witness is not None and b.witness is not None
    np.testing.assert_array_equal(a.witness.initial_state, b.witness.initial_state)
    np.testing.assert_array_equal(a.witness.input_sequence, b.witness.input_sequence)


def test_a_failing_method_is_one_attempt_and_auto_moves_on(monkeypatch: pytest.MonkeyPatch) -> None:
    import rc_verifier.core.reach as reach

    def broken(*_args: object, **_kwargs: object) -> None:
        raise RuntimeError("tampered for the test")

    monkeypatch.setattr(reach, "verify_reach", broken)
    problem = problem_from_config(chain5(2.9), "test")  # safe by far: the adaptive search proves it
    result = verify(problem, method="auto", time_limit=60.0)
    failed = [a for a in result.attempts if a["method"] == "reach"]
    assert failed and failed[0]["verdict"] == "error" and "RuntimeError: tampered for the test" in failed[0]["message"]
    assert any(a["method"] == "adaptive" for a in result.attempts)
    assert result.verdict is not Verdict.FALSIFIED


def test_the_time_limit_is_kept(monkeypatch: pytest.MonkeyPatch) -> None:
    monkeypatch.setattr(auto_module, "PROBE_CAP", 1.0)
    problem = problem_from_config(chain5(0.66), "test")  # near the edge: nothing decides quickly
    started = time.perf_counter()
    result = verify(problem, method="auto", time_limit=4.0)
    took = time.perf_counter() - started
    assert took < 4.0 + 2.5, f"auto took {took:.2f} s against a 4 s limit"
    if result.verdict is Verdict.INCONCLUSIVE:
        assert "tried" in result.message and result.attempts


def test_paper_problems_are_decided_by_the_cheap_uniform_search() -> None:
    for name in ("paper-1", "paper-3"):
        result = verify(get_problem(name), method="auto")
        assert result.verdict is Verdict.VERIFIED and result.method == "uniform", (name, result.message)
        assert [a["method"] for a in result.attempts] == ["uniform"], result.attempts  # decided by the first method tried
