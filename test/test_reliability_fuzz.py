"""Fuzzing with hypothesis: message conversion, the problem's run-time setters, the node's parameter validation, the CLI.

Contract under test: bad input raises an RCVerifierError subclass (InputError, ConfigError, ...)
and nothing else; what is accepted is finite and inside the declared box. The CLI exits 0 or 2,
never with a traceback, one line on stderr for 2; a ``--json`` verdict on lane-keeping is checked
independently: a falsified witness re-simulated with solve_ivp has g < 0, and a verified one is not
contradicted by exact reachability (``test_reliability_soundness``). Each test keeps under 20 s.
"""

from __future__ import annotations

import itertools
import json
import math
from typing import Any

import pytest
from hypothesis import HealthCheck, assume, event, given, settings
from hypothesis import strategies as st
from test_reliability_soundness import lane_keeping_witness_g, lane_keeping_worst_g

from rc_verifier.cli import main
from rc_verifier.core.errors import RCVerifierError
from rc_verifier.core.problem import Problem
from rc_verifier.core.registry import get_problem
from rc_verifier.inputs import InputFieldError
from rc_verifier.ros import convert
from rc_verifier.ros.node import RUN_PARAMS, ConfigError, settings_from

PROBLEMS = ["lane-keeping", "paper-1", "paper-3", "paper-4"]
KNOWN = {name: get_problem(name) for name in PROBLEMS}

numbers = st.one_of(
    st.floats(allow_nan=True, allow_infinity=True),
    st.floats(min_value=-4.0, max_value=4.0),
    st.sampled_from([0.0, -0.0, 5e-324, 1e308, -1e308, math.nan, math.inf, -math.inf]),
    st.integers(min_value=-(2**70), max_value=2**70),
)
odd_values = st.one_of(numbers, st.none(), st.text(max_size=6), st.booleans(), st.lists(st.floats(), max_size=2))


def name_strategy(problem: Problem) -> st.SearchStrategy[str]:
    known = [*problem.params, *problem.input_names]
    return st.one_of(st.sampled_from(known or ["x"]), st.sampled_from(["", " ", "kp ", "KP", "__class__"]), st.text(max_size=8))


def finite_inside(problem: Problem, box: dict[str, tuple[float, float]]) -> None:
    declared = problem.declared_input_box
    assert declared is not None
    for name, (lo, hi) in box.items():
        i = problem.input_names.index(name)
        assert math.isfinite(lo) and math.isfinite(hi) and declared.lower[i] <= lo <= hi <= declared.upper[i]


@settings(max_examples=250, deadline=None)
@given(st.data())
def test_params_from_msg_only_raises_input_errors(data: st.DataObject) -> None:
    problem = KNOWN[data.draw(st.sampled_from(PROBLEMS))]
    names = data.draw(st.lists(name_strategy(problem), max_size=5))
    values: list[Any] = data.draw(st.lists(odd_values, max_size=5))  # not only floats: bags and goals bring anything
    try:
        out = convert.params_from_msg(names, values, list(problem.params), problem.name)
    except InputFieldError as exc:
        assert str(exc).startswith(exc.field) and exc.field.startswith("ControllerParams")
        return
    assert list(out) == names and set(out) <= set(problem.params)
    assert all(isinstance(v, float) and math.isfinite(v) for v in out.values())
    changed = problem.with_params(out)  # accepted by the node means accepted by the engine
    assert all(math.isfinite(v) for v in changed.params.values())


@settings(max_examples=250, deadline=None)
@given(st.data())
def test_bounds_from_msg_only_raises_input_errors(data: st.DataObject) -> None:
    problem = KNOWN[data.draw(st.sampled_from(PROBLEMS))]
    names = data.draw(st.lists(name_strategy(problem), max_size=4))
    n = len(names)
    lower: list[Any] = data.draw(st.lists(odd_values, min_size=max(0, n - 1), max_size=n + 1))
    upper: list[Any] = data.draw(st.lists(odd_values, min_size=max(0, n - 1), max_size=n + 1))
    declared = problem.declared_input_box
    assert declared is not None
    try:
        out = convert.bounds_from_msg(names, lower, upper, list(problem.input_names), list(zip(declared.lower, declared.upper)), problem.name)
    except InputFieldError as exc:
        assert exc.field.startswith("DisturbanceBounds")
        return
    finite_inside(problem, out)
    changed = problem.with_input_box([lo for lo, _ in out.values()], [hi for _, hi in out.values()], list(out))
    assert declared.contains(changed.input_box)


@settings(max_examples=200, deadline=None)
@given(st.data())
def test_problem_setters_only_raise_rcverifier_errors(data: st.DataObject) -> None:
    problem = KNOWN[data.draw(st.sampled_from(PROBLEMS))]
    params: dict[str, Any] = data.draw(st.dictionaries(name_strategy(problem), odd_values, max_size=3))
    try:
        changed = problem.with_params(params)
    except RCVerifierError:
        pass
    else:
        assert all(isinstance(v, float) and math.isfinite(v) for v in changed.params.values())
    names = data.draw(st.lists(name_strategy(problem), max_size=3))
    lower = data.draw(st.lists(numbers, max_size=3))
    upper = data.draw(st.lists(numbers, max_size=3))
    try:
        changed = problem.with_input_box(lower, upper, names)
    except RCVerifierError:
        return
    box = changed.input_box
    declared = problem.declared_input_box
    assert declared is not None and declared.contains(box) and all(math.isfinite(v) for v in [*box.lower, *box.upper])


float_lists = st.lists(st.floats(allow_nan=True, allow_infinity=True), max_size=3)


@settings(max_examples=120, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(st.data())
def test_parameter_validation_only_raises_config_errors(data: st.DataObject) -> None:
    """The node's set-parameters check (``settings_from``) with type-correct but arbitrary values."""
    values: dict[str, Any] = {
        "problem": data.draw(st.one_of(st.sampled_from(PROBLEMS), st.text(max_size=8))),
        "eps": data.draw(st.floats(allow_nan=True, allow_infinity=True)),
        "method": data.draw(st.sampled_from(["", "auto", "uniform", "adaptive", "reach", "Uniform", " "])),
        "search": data.draw(st.sampled_from(["", "tree", "grid", "Tree", " "])),
        "mode": data.draw(st.sampled_from(["", "tree", "grid", "adaptive", "Tree", " "])),  # the deprecated alias
        "budget": data.draw(st.floats(allow_nan=True, allow_infinity=True)),
        "controller.names": data.draw(st.lists(st.sampled_from(["kp", "kd", "x", ""]), max_size=3)),
        "controller.values": data.draw(float_lists),
        "disturbance.names": data.draw(st.lists(st.sampled_from(["w", "v", "u"]), max_size=2)),
        "disturbance.lower": data.draw(float_lists),
        "disturbance.upper": data.draw(float_lists),
    }
    assert set(values) == set(RUN_PARAMS)
    try:
        s = settings_from(values)
    except ConfigError as exc:
        assert str(exc).startswith("parameter ")
        return
    assert math.isfinite(s.eps) and s.eps > 0 and math.isfinite(s.budget) and s.budget > 0
    assert all(math.isfinite(v) for v in s.params.values())
    finite_inside(s.problem, s.bounds)


# --------------------------------------------------------------------------------------- the CLI

JUNK = st.one_of(
    st.sampled_from(
        ["", " ", "nan", "inf", "-inf", "-1", "0", "-0", "1e308", "1e-308", "1e999", "abc", "1,2", ",", "=", "kp=1", "kd=0.5",
         "kp=-1", "kp=nan", "w=-0.3,0.3", "w=-1,1", "w=1,-1", "w=-5,5", "w=0,0", "w=", "gust=0,1", "0.05", "0.2", "0.5", "1",
         "1e3", "1e4", "tree", "grid", "1,1", "1,0", "1,1,1,1", "-"]
    ),
    st.floats(min_value=-10, max_value=10).map(repr),
    st.text(alphabet="0123456789.,=-+eE kpdw", max_size=8),
)
FLAGS = ["--eps", "--alpha-x", "--alpha-u", "--tx", "--tu", "--tc", "--search", "--budget", "--param", "--input"]
#: plausible values per flag (lane-keeping has 2 states and 1 input): most runs get past parsing and decide something
VALID = {
    "--eps": ["0.1", "0.2", "0.3", "0.5", "0.05", "1e-3"],
    "--alpha-x": ["0.01", "0.05", "0.1"],
    "--alpha-u": ["0.01", "0.05", "0.1"],
    "--tx": ["1,1", "0.5,2", "2,0.5"],
    "--tu": ["1", "0.5", "3"],
    "--tc": ["1", "0.5", "2"],
    "--search": ["tree", "grid"],
    "--budget": ["1e3", "1e4", "2e4"],
    "--param": ["kp=1", "kd=1.2", "kp=-1", "kd=0", "kp=0.5", "kd=0.5", "kp=2", "kp=0.1", "kd=0.1"],
    "--input": ["w=-0.3,0.3", "w=-1,1", "w=0,0.6", "w=-0.5,0", "w=-3,3", "w=0.2,0.2"],
}
#: the largest --budget the fuzz passes on: every run stays well under a second
MAX_BUDGET = 2e4


def _budget_ok(text: str) -> bool:
    try:
        value = float(text)
    except ValueError:
        return True  # refused by the CLI
    return not (math.isfinite(value) and value > MAX_BUDGET)


@st.composite
def argvs(draw: st.DrawFn, junk: bool = True) -> list[str]:
    """``verify``/``bounds`` command lines; with ``junk`` some values and problem names are junk."""
    command = draw(st.sampled_from(["verify", "verify", "verify", "bounds"])) if junk else "verify"
    argv = [command]
    problem = draw(st.sampled_from(["lane-keeping"] * 6 + ["paper-1", "paper-2", "no-such", "os.system", "", None])) if junk else "lane-keeping"
    if problem is not None:
        argv.append(problem)
    for _ in range(draw(st.integers(0, 4))):
        flag = draw(st.sampled_from(FLAGS if junk else [*FLAGS, *["--param", "--input"] * 3]))  # gains and bounds decide the verdict
        valid = st.sampled_from(VALID[flag])
        value = draw(st.one_of(valid, valid, valid, JUNK) if junk else valid)  # with junk: a junk value one time in four
        if flag == "--budget" and not _budget_ok(value):
            value = "1e4"
        argv += [flag, value]
    if not junk:
        argv.append("--json")
    elif draw(st.booleans()):
        argv.append("--json")
    if command == "verify" and draw(st.booleans()):
        argv.append("--go-on")
    if not any(a == "--budget" for a in argv):
        argv += ["--budget", "1e4"]  # the default 2e7 would let a fine ε run for minutes
    return argv


def _flag(argv: list[str], flag: str) -> str | None:
    """The value argparse keeps for ``flag`` (the last one)."""
    found = None
    for a, b in itertools.pairwise(argv):
        if a == flag:
            found = b
    return found


@settings(max_examples=100, deadline=None, suppress_health_check=[HealthCheck.too_slow, HealthCheck.function_scoped_fixture])
@given(argv=argvs())
def test_cli_junk_exits_0_or_2_never_a_traceback(
    argv: list[str], capsys: pytest.CaptureFixture[str], monkeypatch: pytest.MonkeyPatch, tmp_path_factory: pytest.TempPathFactory
) -> None:
    """Flags with junk values, bad problem names, both commands: exit 0 or 2, one line on stderr for 2."""
    check_cli(argv, capsys, monkeypatch, tmp_path_factory)


@settings(max_examples=35, deadline=None, suppress_health_check=[HealthCheck.too_slow, HealthCheck.function_scoped_fixture])
@given(argv=argvs(junk=False))
def test_cli_verdicts_hold_up_against_exact_reachability(
    argv: list[str], capsys: pytest.CaptureFixture[str], monkeypatch: pytest.MonkeyPatch, tmp_path_factory: pytest.TempPathFactory
) -> None:
    """Plausible lane-keeping command lines (gains, bounds, ε, dispersions, transforms, modes): every --json verdict checks out."""
    check_cli(argv, capsys, monkeypatch, tmp_path_factory)


def check_cli(argv: list[str], capsys: pytest.CaptureFixture[str], monkeypatch: pytest.MonkeyPatch, tmp_path_factory: pytest.TempPathFactory) -> None:
    """Run ``main(argv)`` in a scratch directory; check the exit contract and, for lane-keeping, the verdict."""
    assume(not any(a.startswith("--h") or a == "-h" for a in argv))
    monkeypatch.chdir(tmp_path_factory.mktemp("cli"))
    code = main(argv)
    out, err = capsys.readouterr()
    event(f"exit {code}")
    assert code in (0, 2), (argv, code, err)
    assert "Traceback" not in err, (argv, err)
    if code == 2:
        lines = err.splitlines()
        assert len(lines) == 1 and lines[0].startswith("rc-verifier: error: "), (argv, err)
        return
    if "--json" not in argv:
        return
    data = json.loads(out)
    if argv[0] == "bounds":
        assert data["problem"] in PROBLEMS
        return
    assert data["verdict"] in ("verified", "falsified", "inconclusive", "over_budget"), data["verdict"]
    event(f"{data['problem']}: {data['verdict']}")
    if data["verdict"] == "over_budget":
        assert data["counts"].get("segments") is None and "over budget" in data["message"]
    if data["problem"] != "lane-keeping":
        return
    kp, kd = data["params"]["kp"], data["params"]["kd"]
    ((lo, hi),) = data["input_box"]
    if data["verdict"] == "falsified":
        w = data["witness"]
        g = lane_keeping_witness_g(kp, kd, w["initial_state"], w["input_sequence"])
        assert g < 1e-9 and g == pytest.approx(w["g"], abs=1e-6), (argv, g, w["g"])
    elif data["verdict"] == "verified":
        assert lane_keeping_worst_g(kp, kd, lo, hi) >= -1e-9, argv
