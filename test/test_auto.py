"""method="auto": the default decides, lists what it tried, survives a failing method and keeps its time limit."""

from __future__ import annotations

import json
import math
import time

import numpy as np
import pytest

from rc_verifier.cli import main
from rc_verifier.core import auto as auto_module
from rc_verifier.core.errors import InputError
from rc_verifier.core.falsify import probe
from rc_verifier.core.methods import Uniform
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
    uniform = verify(problem, method="uniform", budget=2e7)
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


# ----------------------------------------------------------------------------- auto is the default (issue 13 §2)


def osc10(half_width: float) -> dict:
    """The damped oscillator of issue 13 with 10 disturbance segments of 1 s; its exact worst |x| is 0.4729."""
    return {
        "name": "osc10",
        "states": {"x": [-3.0, 3.0], "v": [-4.0, 4.0]},
        "initial": {"x": [-0.1, 0.1], "v": [-0.1, 0.1]},
        "inputs": {"w": [-0.5, 0.5]},
        "params": {"om2": 2.25, "c": 0.9},
        "dynamics": {"x": "v", "v": "-om2*x - c*v + w"},
        "dt": 1.0,
        "horizon": 10,
        "spec": {"always": {"inside_box": {"coords": ["x"], "center": [0.0], "half_width": half_width}}},
        "eps": 0.05 * half_width,
        "mode": "tree",
    }


def test_verify_without_a_method_is_auto_and_falsifies_what_uniform_calls_over_budget() -> None:
    """Issue 13: the default answered over_budget on the oscillator with 10 segments; auto falsifies it (5 % violation)."""
    problem = problem_from_config(osc10(0.45), "test")
    assert verify(problem, method="uniform").verdict is Verdict.OVER_BUDGET  # what the old default answered
    started = time.perf_counter()
    result = verify(problem, time_limit=30.0)
    assert result.verdict is Verdict.FALSIFIED, result.message
    assert time.perf_counter() - started < 31.0
    w = result.witness
    assert w is not None and w.genuine and w.g < 0 and np.max(np.abs(w.states[:, 0])) > 0.45
    assert result.method in ("probe", "adaptive", "uniform") and result.attempts
    assert result.attempts[-1]["verdict"] == "falsified"


def test_a_problem_file_without_method_is_decided_by_the_cli(tmp_path, capsys: pytest.CaptureFixture[str]) -> None:
    """The same oscillator as a problem file, `verify --problem-file` with no --method: falsified, not over_budget."""
    import yaml

    path = tmp_path / "osc.yaml"
    path.write_text(yaml.safe_dump(osc10(0.45)), encoding="utf-8")
    assert main(["verify", "--problem-file", str(path), "--time-limit", "30", "--json"]) == 0
    data = json.loads(capsys.readouterr().out)
    assert data["verdict"] == "falsified", data["message"]
    assert data["attempts"] and data["attempts"][-1]["verdict"] == "falsified"


def test_the_default_names_the_deciding_method_and_times_each_attempt() -> None:
    """lane-keeping gains the uniform search leaves inconclusive: auto goes on, reach proves them; every attempt timed."""
    problem = get_problem("lane-keeping").with_params({"kp": 0.5, "kd": 0.5}).with_input_box([-0.5], [0.5])
    assert verify(problem, method="uniform").verdict is Verdict.INCONCLUSIVE
    result = verify(problem, time_limit=30.0)
    assert result.verdict is Verdict.VERIFIED and result.method == "reach", result.message
    methods = [a["method"] for a in result.attempts]
    assert methods[0] == "uniform" and methods[-1].startswith("reach"), methods
    assert [a["verdict"] for a in result.attempts][-1] == "verified"
    for a in result.attempts:
        assert set(a) >= {"method", "verdict", "wall_time", "message"} and 0 <= a["wall_time"] <= result.wall_time + 1e-6
    assert "auto: decided by reach" in result.message
    # the proven lower bound of g is the result's robustness, and the certificate's
    assert result.robustness > 0 and result.robustness == result.certificate.g_lower_bound


def test_old_flat_keywords_choose_their_method_when_none_is_named() -> None:
    from rc_verifier.core.methods import Adaptive, Auto, Reach, Uniform, resolve

    assert isinstance(resolve(None), Auto) and resolve(None, budget=1e6) == Auto(budget=1e6)
    assert resolve(None, search="tree") == Uniform(search="tree")
    assert isinstance(resolve(None, alpha_x=0.1), Uniform) and isinstance(resolve(None, transform="identity"), Uniform)
    assert isinstance(resolve(None, search=None), Auto)  # an unset search names nothing
    assert isinstance(resolve(None, metric="scaled"), Adaptive) and isinstance(resolve(None, reach_options={"max_step": 0.1}), Reach)
    with pytest.warns(DeprecationWarning, match="mode='grid'"):
        assert resolve(None, "grid") == Uniform(search="grid")


@pytest.mark.parametrize("method", ["auto", "uniform", "adaptive", "reach"])
def test_the_time_limit_is_kept_within_a_second(method: str) -> None:
    """Issue 13: --time-limit within a second, for auto and each method it runs, on problems none decides in 3 s.

    The oscillator at its exact worst case (0.4729, safe by 1e-4) stalls auto, adaptive and reach; the uniform
    search is over budget there at once, so it gets lane-keeping at ε = 0.005 (1e10 segments) instead.
    """
    problem = problem_from_config(osc10(0.4730), "test")
    eps = None
    if method == "uniform":
        problem, eps = get_problem("lane-keeping"), 0.005
    chosen = Uniform(search="tree", budget=1e12) if method == "uniform" else method
    verify(problem, eps, chosen, time_limit=0.3)  # warm: imports, compiled evaluators
    started = time.perf_counter()
    result = verify(problem, eps, chosen, time_limit=3.0)
    took = time.perf_counter() - started
    assert result.verdict is Verdict.INCONCLUSIVE, result.message  # it ran into the limit (else it tests nothing)
    assert 2.0 < took < 3.0 + 1.0, f"{method} took {took:.2f} s against a 3 s limit"


def test_an_error_inside_a_method_is_one_line_naming_it(monkeypatch: pytest.MonkeyPatch) -> None:
    """A method that raises (here every reach attempt) is one attempt, one line naming the method; auto decides anyway."""
    import rc_verifier.core.reach as reach

    def broken(*_args: object, **_kwargs: object) -> None:
        raise ValueError("bad\nthing")

    monkeypatch.setattr(reach, "verify_reach", broken)
    problem = get_problem("lane-keeping").with_params({"kp": 0.5, "kd": 0.5}).with_input_box([-0.5], [0.5])
    result = verify(problem, time_limit=10.0)
    errors = [a for a in result.attempts if a["verdict"] == "error"]
    assert errors and all(a["method"].startswith("reach") for a in errors)
    for a in errors:
        assert a["message"].startswith(f"{a['method']}: internal error ValueError") and "\n" not in a["message"], a["message"]
    assert result.verdict in (Verdict.VERIFIED, Verdict.INCONCLUSIVE)  # adaptive may prove it; never a traceback


@pytest.mark.parametrize("method", ["uniform", "adaptive", "reach", "auto"])
def test_every_verified_result_reports_its_proven_lower_bound(method: str) -> None:
    """robustness is the proven g ≥ bound (> 0, never 0.0 when more is proved); adaptive and reach certificates agree."""
    problem = get_problem("lane-keeping")
    result = verify(problem, method=method, time_limit=30.0)
    assert result.verdict is Verdict.VERIFIED, result.message
    assert math.isfinite(result.robustness) and result.robustness > 0.01, result.robustness
    bound = getattr(result.certificate, "g_lower_bound", None)
    if result.method in ("adaptive", "reach"):
        assert bound == result.robustness
    # the bound is a lower bound: no simulated trajectory does better than the least robust the probe finds
    found = probe(problem, time_limit=1.0, seed=5)
    assert found.best_g >= result.robustness


def test_a_lifted_model_skips_the_coarse_reach_attempt_and_is_proven() -> None:
    """The cart-pole's saturated feedback is lifted (reach/lift.py): auto goes to reach's lifted defaults without the
    coarse-step attempt (which cannot prove it), and proves a 50 % margin; an unlifted polynomial model keeps it."""
    from pathlib import Path

    import yaml

    cfg = yaml.safe_load((Path(__file__).resolve().parents[1] / "bench" / "models" / "cartpole.yaml").read_text())
    cfg["spec"]["always"]["inside_box"]["half_width"] = [w / 1.1 * 1.5 for w in cfg["spec"]["always"]["inside_box"]["half_width"]]
    cfg["horizon"] = 4
    res = verify(problem_from_config(cfg), 0.01, time_limit=30)
    labels = [a["method"] for a in res.attempts]
    assert res.verdict is Verdict.VERIFIED and res.method == "reach", res.message
    assert "reach (coarse steps)" not in labels and "reach" in labels
    assert auto_module._lifted(problem_from_config(cfg))
    vdp = problem_from_config({"name": "vdp", "states": {"x": [-3, 3], "y": [-3.5, 3.5]},
                               "initial": {"x": [1.3, 1.4], "y": [2.35, 2.45]},
                               "dynamics": {"x": "y", "y": "(1 - x**2)*y - x"}, "dt": 0.5, "horizon": 2,
                               "spec": {"always": {"expr": "3 - y"}}})
    assert not auto_module._lifted(vdp)


def test_method_objects_are_hashable_values() -> None:
    """Frozen method objects are values: equal options, equal hash (usable as dict keys); a reach extra dict is
    copied, so changing the caller's dict afterwards changes nothing."""
    from rc_verifier.core.methods import Adaptive, Reach, Uniform

    extra = {"lift": 0}
    reach = Reach(max_step=0.1, extra=extra)
    extra["lift"] = 1
    assert reach.options() == {"max_step": 0.1, "lift": 0}
    assert reach == Reach(max_step=0.1, extra={"lift": 0}) and reach != Reach(max_step=0.1, extra={"lift": 1})
    table = {reach: "a", Reach(): "b", Uniform(search="grid"): "c", Adaptive(metric="scaled"): "d"}
    assert table[Reach(max_step=0.1, extra={"lift": 0})] == "a" and table[Reach()] == "b"
    with pytest.raises(InputError):
        Reach(extra=[("lift", 0)])  # type: ignore[arg-type]


def test_an_undecided_run_reports_the_attempt_that_proved_the_most(monkeypatch: pytest.MonkeyPatch) -> None:
    """The coarse reach attempt proves nothing, the default-step one 34 % of X_init: the inconclusive verdict
    names the second (before, the first kept its place as 'most informative', and cvdp23 at 120 s said
    '0 part(s) proven' although 415 of 423 parts were)."""
    import rc_verifier.core.adaptive as adaptive
    import rc_verifier.core.reach as reach
    from rc_verifier.core.result import VerificationResult

    def undecided(problem, eps, *, message: str, share: float, key: str) -> VerificationResult:  # type: ignore[no-untyped-def]
        return VerificationResult(verdict=Verdict.INCONCLUSIVE, message=message, problem=problem.name, method="x", eps=eps,
                                  robustness=-math.inf, coverage={key: share})

    def fake_reach(problem, eps, **kwargs):  # type: ignore[no-untyped-def]
        coarse = kwargs.get("max_step") == auto_module.COARSE_REACH.max_step
        text = "reach: 0 part(s) proven" if coarse else "reach: 415 of 423 part(s) proven (34.4 % of X_init)"
        return undecided(problem, eps, message=text, share=0.0 if coarse else 0.344, key="proven_fraction")

    def fake_adaptive(problem, eps, **kwargs):  # type: ignore[no-untyped-def]
        return undecided(problem, eps, message="adaptive: 1 % certified", share=0.01, key="certified_fraction")

    monkeypatch.setattr(reach, "verify_reach", fake_reach)
    monkeypatch.setattr(adaptive, "verify_adaptive", fake_adaptive)
    problem = problem_from_config(chain5(2.9), "test")
    result = verify(problem, method="auto", time_limit=6.0)
    assert result.verdict is Verdict.INCONCLUSIVE
    assert [a["method"] for a in result.attempts if a["method"] != "probe"][:3] == ["reach (coarse steps)", "reach", "adaptive"]
    assert "Most informative: reach: 415 of 423 part(s) proven (34.4 % of X_init)" in result.message, result.message
