"""Hostile problem files and expressions (issue 11): one line, exit 2, never a traceback.

Each test feeds one item of the issue through the CLI (``rc_verifier.cli.main``) or the
loader, and checks that the refusal names the expression or key and the reason or limit,
quickly (nothing here may expand a bomb or recurse to the interpreter's limit).
"""

from __future__ import annotations

import copy
import math
import pickle
from pathlib import Path
from typing import Any

import numpy as np
import pytest
import sympy

from rc_verifier.cli import main
from rc_verifier.core import expressions, interval, problem_file, spec
from rc_verifier.core.errors import ProblemError, RCVerifierError
from rc_verifier.core.expressions import parse_expression
from rc_verifier.core.interval import IntervalDomainError, IntervalFunction, UnsupportedExpression
from rc_verifier.core.problem_file import load_problem_file, problem_from_config

#: the hang guard of every test here: a hostile input that is worked on instead of refused (a fold of 1,000
#: terms one by one, a Jacobian of 360,000 nodes, a walk of 10**9 shared leaves) runs into it
pytestmark = pytest.mark.timeout(60)

TEMPLATE = """\
name: hostile
states: {{x1: [-1, 1], x2: [-1, 1]}}
initial: {{x1: [0, 0.1], x2: [0, 0.1]}}
inputs: {{u: [-0.1, 0.1]}}
dynamics: {{x1: "x2", x2: "{dyn}"}}
dt: 0.1
horizon: 2
spec: {spec}
eps: 0.5
{extra}"""

BASE: dict[str, Any] = {
    "name": "base",
    "states": {"x1": [-1.0, 1.0], "x2": [-1.0, 1.0]},
    "initial": {"x1": [0.0, 0.1], "x2": [0.0, 0.1]},
    "inputs": {"u": [-0.1, 0.1]},
    "dynamics": {"x1": "x2", "x2": "-x1 + u"},
    "dt": 0.1,
    "horizon": 2,
    "spec": {"always": {"expr": "2 - x1"}},
    "eps": 0.5,
}


def problem_text(dyn: str = "-x1 + u", spec_text: str = '{always: {expr: "2 - x1"}}', extra: str = "") -> str:
    return TEMPLATE.format(dyn=dyn, spec=spec_text, extra=extra)


def refused(tmp_path: Path, capsys: pytest.CaptureFixture[str], text: str, *needles: str) -> str:
    """Run ``verify --problem-file`` on ``text``: exit 2, one line on stderr naming every needle."""
    path = tmp_path / "hostile.yaml"
    path.write_text(text, encoding="utf-8")
    code = main(["verify", "--problem-file", str(path)])  # a hostile file that is worked on hangs: pytestmark's limit
    err = capsys.readouterr().err
    assert code == 2, err
    assert "Traceback" not in err
    lines = err.strip().splitlines()
    assert len(lines) == 1, err
    for needle in needles:
        assert needle in lines[0], f"{needle!r} not in {lines[0]!r}"
    return lines[0]


def changed(edit: Any) -> dict[str, Any]:
    cfg = copy.deepcopy(BASE)
    edit(cfg)
    return cfg


# --------------------------------------------------------------------------- domain errors


@pytest.mark.parametrize(
    ("dyn", "needles"),
    [
        pytest.param("sqrt(x1)", ("dynamics.x2", "sqrt(x1)", "may be negative", "state box X", "x1 ∈ [-1, 1]"), id="sqrt"),
        pytest.param("log(x1)", ("dynamics.x2", "log(x1)", "<= 0", "x1 ∈ [-1, 1]"), id="log"),
        pytest.param("asin(2*x1)", ("dynamics.x2", "asin(2*x1)", "leave [-1, 1]"), id="asin"),
        pytest.param("x1**x2", ("dynamics.x2", "x1**x2", "negative", "x1 ∈ [-1, 1]"), id="real power"),
        pytest.param("sqrt(x1 + u)", ("dynamics.x2", "input box U", "u ∈ [-0.1, 0.1]"), id="over U"),
    ],
)
def test_domain_errors_are_one_line_naming_expression_and_box(
    tmp_path: Path, capsys: pytest.CaptureFixture[str], dyn: str, needles: tuple[str, ...]
) -> None:
    refused(tmp_path, capsys, problem_text(dyn=dyn), *needles)


def test_domain_error_in_a_spec_predicate(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    refused(tmp_path, capsys, problem_text(spec_text='{always: {expr: "sqrt(x1)"}}'), "spec", "sqrt(x1)", "x1 ∈ [-1, 1]")


def test_domain_checked_again_when_a_parameter_changes() -> None:
    cfg = changed(lambda c: (c.__setitem__("params", {"c": -2.0}), c["dynamics"].__setitem__("x2", "sqrt(x1 - c)")))
    problem = problem_from_config(cfg)
    with pytest.raises(ProblemError, match=r"sqrt\(-c \+ x1\).*negative.*parameters"):
        problem.with_params({"c": 0.0})


def test_domain_is_fine_where_the_box_stays_inside() -> None:
    cfg = changed(lambda c: (c["states"].__setitem__("x1", [0.0, 1.0]), c["dynamics"].__setitem__("x2", "sqrt(x1) + log(2 + x1)")))
    problem_from_config(cfg)


@pytest.mark.parametrize(
    ("dyn", "needles"),
    [
        pytest.param("1/0", ("dynamics.x2", "'1/0'", "division by zero"), id="1/0 zoo"),
        pytest.param("1e400*0", ("dynamics.x2", "1e400", "not a finite double"), id="1e400*0 nan"),
        pytest.param("max()", ("dynamics.x2", "max()", "at least 1 argument"), id="max() -oo"),
        pytest.param("min()", ("dynamics.x2", "min()", "at least 1 argument"), id="min()"),
        pytest.param("sin(x1, x2)", ("dynamics.x2", "sin() takes 1 argument, got 2"), id="sin arity"),
        pytest.param("sqrt(-1)*x1", ("dynamics.x2", "complex"), id="complex constant"),
        pytest.param("x1 + exp(1000)", ("dynamics.x2", "exp(1000)", "overflows"), id="exp overflow"),
        pytest.param("x1 + asin(2)", ("dynamics.x2", "asin(2)", "not a finite real"), id="asin constant"),
        pytest.param("1e300*1e300*x1", ("dynamics.x2", "overflows"), id="constant product overflow"),
        pytest.param("1" + "0" * 400 + "*x1", ("dynamics.x2", "overflows a double"), id="integer literal overflow"),
        pytest.param("sin + x1", ("dynamics.x2", "'sin' is a function"), id="function as a name"),
        pytest.param("x1**sqrt(-1)", ("dynamics.x2", "exponent"), id="complex exponent"),
    ],
)
def test_bad_constants_and_arity_are_refused_at_load(
    tmp_path: Path, capsys: pytest.CaptureFixture[str], dyn: str, needles: tuple[str, ...]
) -> None:
    refused(tmp_path, capsys, problem_text(dyn=dyn), *needles)


def test_non_finite_literal_in_a_spec_is_refused(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    """'1e400 - x1' used to be verified with g = inf."""
    refused(tmp_path, capsys, problem_text(spec_text='{always: {expr: "1e400 - x1"}}'), "spec.always.expr", "1e400")


@pytest.mark.parametrize(
    ("extra", "key"),
    [
        pytest.param("notes: {a: .inf}\n", "notes.a", id="inf under notes"),
        pytest.param("notes: [1, .nan]\n", "notes[1]", id="nan in a list"),
        pytest.param("description: x\nplot: [x1, x2]\nmode: grid\nnotes: 1.0e+400\n", "notes", id="overflow to inf"),
    ],
)
def test_non_finite_yaml_numbers_anywhere_are_refused(
    tmp_path: Path, capsys: pytest.CaptureFixture[str], extra: str, key: str
) -> None:
    refused(tmp_path, capsys, problem_text(extra=extra), key, "not a finite number")


def test_non_finite_values_in_a_mapping_are_refused() -> None:
    cfg = changed(lambda c: c.__setitem__("notes", {"deep": [0.0, math.inf]}))
    with pytest.raises(ProblemError, match=r"notes\.deep\[1\]: inf is not a finite number"):
        problem_from_config(cfg, "cfg")
    cfg = changed(lambda c: c["states"].__setitem__("x1", [-(10**400), 1]))
    with pytest.raises(ProblemError, match=r"states\.x1\[0\].*overflows"):
        problem_from_config(cfg, "cfg")


# --------------------------------------------------------------------------- size and depth limits


def test_expression_of_100000_terms_names_the_limit(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    refused(tmp_path, capsys, problem_text(dyn="+".join(["x1"] * 100_000)), "dynamics.x2", "MAX_EXPRESSION_CHARS")


def test_expression_over_the_node_limit_names_it() -> None:
    text = "+".join(["x1"] * (expressions.MAX_EXPRESSION_NODES // 2 + 10))
    assert len(text) < expressions.MAX_EXPRESSION_CHARS
    with pytest.raises(ProblemError, match=r"dynamics\.x2: .*size limit of 10,000 nodes \(MAX_EXPRESSION_NODES\)"):
        parse_expression(text, {"x1": sympy.Symbol("x1", real=True)}, "dynamics.x2")


def test_long_chains_within_the_limit_parse_quickly() -> None:
    """Chains longer than Python's own parser takes (about 3,000 terms) are loops here, not recursion,
    and are built in one sympy call (folding 1,000 distinct terms one by one took ~10 s)."""
    x = sympy.Symbol("x1", real=True)
    text = " + ".join(f"sin(x1 + {k})" for k in range(300)) + " - " + " * ".join(["x1"] * 3_000)
    expr = parse_expression(text, {"x1": x}, "dynamics.x2")  # its time is not asserted here (a loaded machine): the value is
    assert float(expr.subs(x, 0.0).evalf()) == pytest.approx(sum(math.sin(k) for k in range(300)))


def test_product_whose_jacobian_would_explode_is_refused(monkeypatch: pytest.MonkeyPatch) -> None:
    """300 distinct factors are 1,800 nodes, but sympy's derivative has ~360,000 (it took 8 s; 1,000 factors, minutes).

    Refused from the size estimate: nothing is differentiated (sympy's diff fails the test if it is called).
    """
    text = "*".join(f"sin(x1 + {k})" for k in range(300))

    def no_diff(*args: Any, **kwargs: Any) -> Any:
        raise AssertionError("differentiated before the refusal")

    monkeypatch.setattr(sympy.Basic, "diff", no_diff, raising=False)
    monkeypatch.setattr(sympy, "diff", no_diff)
    with pytest.raises(ProblemError, match=r"dynamics\.x2: .*derivative would have about .* \(MAX_DERIVATIVE_NODES"):
        parse_expression(text, {"x1": sympy.Symbol("x1", real=True)}, "dynamics.x2")


def test_derivative_size_estimate_is_from_above_on_a_product() -> None:
    x = sympy.Symbol("x1", real=True)
    expr = parse_expression("*".join(f"sin(x1 + {k})" for k in range(30)), {"x1": x}, "d")
    assert expressions.derivative_size(expr) >= sympy.count_ops(sympy.diff(expr, x))


def test_100000_unary_minus_names_the_limit(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    refused(tmp_path, capsys, problem_text(dyn="-" * 100_000 + "x1"), "dynamics.x2", "MAX_EXPRESSION_CHARS")


@pytest.mark.parametrize(
    "text",
    [
        pytest.param("-" * 5_000 + "x1", id="unary minus"),
        pytest.param("x1**" * 5_000 + "x1", id="power tower"),
        pytest.param("sin(" * 150 + "x1" + ")" * 150, id="calls"),
        pytest.param("(" * 150 + "x1" + ")" * 150, id="parentheses"),
    ],
)
def test_deep_nesting_names_the_depth_limit(text: str) -> None:
    with pytest.raises(ProblemError, match=r"dynamics\.x2: .*deeper than the limit of 100 levels.*MAX_NESTING_DEPTH"):
        parse_expression(text, {"x1": sympy.Symbol("x1", real=True)}, "dynamics.x2")


def test_nesting_at_the_limit_evaluates() -> None:
    """Depth 99 goes through the interval compiler and lambdify without RecursionError.

    (Measured by hand: depth 98 also verifies end to end; sympy's Jacobian of it takes ~3 s.)
    """
    x = sympy.Symbol("x1", real=True)
    expr = parse_expression("sin(" * 99 + "x1" + ")" * 99, {"x1": x}, "dynamics.x2")
    lo, hi = IntervalFunction([expr], [x])(np.array([[-1.0]]), np.array([[1.0]]))
    value = sympy.lambdify([x], expr, modules="numpy", cse=True)(np.array([0.5]))
    assert lo[0, 0] <= value[0] <= hi[0, 0]


def test_nested_expression_verifies(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    """Depth 40 through the whole pipeline (Jacobian, bounds, a run)."""
    deep = "sin(" * 40 + "x1" + ")" * 40
    path = tmp_path / "deep.yaml"
    path.write_text(problem_text(dyn=f"-x2 + 0.01*{deep} + u"), encoding="utf-8")
    code = main(["verify", "--problem-file", str(path)])
    err = capsys.readouterr().err
    assert code == 0 and "Traceback" not in err, err


def test_total_expression_size_per_problem_is_bounded() -> None:
    chunk = "+".join(["x1"] * 4_000)  # 7,999 nodes, under MAX_EXPRESSION_NODES; 7 of them exceed the total
    cfg = changed(lambda c: (c.__setitem__("states", {f"s{i}": [-1, 1] for i in range(7)}),
                             c.__setitem__("initial", {f"s{i}": 0 for i in range(7)}),
                             c.__setitem__("dynamics", {f"s{i}": chunk.replace("x1", f"s{i}") for i in range(7)}),
                             c.__setitem__("spec", {"always": {"expr": "2 - s0"}})))
    with pytest.raises(ProblemError, match=r"dynamics\.s\d+: .*limit of 50,000 nodes in all \(MAX_PROBLEM_NODES\)"):
        problem_from_config(cfg, "big")


def test_too_many_states_or_inputs_are_refused_up_front(monkeypatch: pytest.MonkeyPatch) -> None:
    """The issue's 200 states and 40 inputs: refused before any symbol is made (making one fails the test), naming the limit."""

    def no_symbols(*args: Any, **kwargs: Any) -> Any:
        raise AssertionError("symbols made before the refusal")

    monkeypatch.setattr(problem_file, "make_symbols", no_symbols)
    cfg = changed(lambda c: (c.__setitem__("states", {f"s{i}": [-1, 1] for i in range(200)}),))
    with pytest.raises(ProblemError, match=r"states: 200 entries exceed the limit of 64 \(MAX_STATES\)"):
        problem_from_config(cfg, "big")
    cfg = changed(lambda c: c.__setitem__("inputs", {f"w{i}": [-1, 1] for i in range(65)}))
    with pytest.raises(ProblemError, match=r"inputs: 65 entries exceed the limit of 64 \(MAX_INPUTS\)"):
        problem_from_config(cfg, "big")


def test_spec_nested_400_deep_in_a_mapping_names_a_limit() -> None:
    """Used to be a 2,998-line RecursionError traceback."""
    node: dict[str, Any] = {"always": {"expr": "2 - x1"}}
    for _ in range(400):
        node = {"all": [node]}
    with pytest.raises(ProblemError, match=r"nests deeper than the limit of 100 levels \(MAX_CONFIG_DEPTH\)") as info:
        problem_from_config(changed(lambda c: c.__setitem__("spec", node)), "deep")
    assert len(str(info.value)) < 300  # the key path is shortened


def test_spec_nested_40_deep_in_a_mapping_names_the_spec_limit() -> None:
    node: dict[str, Any] = {"always": {"expr": "2 - x1"}}
    for _ in range(40):
        node = {"all": [node]}
    with pytest.raises(ProblemError, match=r"spec\.all\[0\].*: the spec nests deeper than the limit of 32 .*MAX_SPEC_DEPTH"):
        problem_from_config(changed(lambda c: c.__setitem__("spec", node)), "deep")


def test_spec_nested_400_deep_in_yaml_is_one_line(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    text = '{always: {expr: "2 - x1"}}'
    for _ in range(400):
        text = "{all: [" + text + "]}"
    refused(tmp_path, capsys, problem_text(spec_text=text), "nests deeper than the limit", "MAX_CONFIG_DEPTH")


def test_spec_nested_40_deep_in_yaml_names_the_spec_limit(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    text = '{always: {expr: "2 - x1"}}'
    for _ in range(40):
        text = "{any: [" + text + "]}"
    refused(tmp_path, capsys, problem_text(spec_text=text), "spec.any[0]", "MAX_SPEC_DEPTH")


def test_spec_with_too_many_atoms_is_refused() -> None:
    parts = [{"always": {"expr": f"{k + 2} - x1"}} for k in range(spec.MAX_SPEC_ATOMS + 1)]
    with pytest.raises(ProblemError, match=r"spec\.all: 257 parts exceed the limit of 256 .*MAX_SPEC_ATOMS"):
        problem_from_config(changed(lambda c: c.__setitem__("spec", {"all": parts})), "wide")


def test_file_over_the_size_limit_is_refused_without_parsing(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    """A 6-million-term expression never reaches the parser: the file is over MAX_FILE_BYTES."""
    refused(tmp_path, capsys, problem_text(dyn="x1+" * 400_000 + "x1"), "MAX_FILE_BYTES")


def test_config_with_shared_references_is_bounded() -> None:
    """A mapping built with shared references (a bomb that needs no YAML) is counted at each use."""
    level: Any = ["lol"] * 10
    for _ in range(8):
        level = [level] * 10
    with pytest.raises(ProblemError, match=r"MAX_CONFIG_NODES"):  # 10**9 leaves if walked in full: pytestmark's limit
        problem_from_config(changed(lambda c: c.__setitem__("notes", level)), "shared")


# --------------------------------------------------------------------------- YAML


def billion_laughs(levels: int) -> str:
    lines = ["notes:", '  a0: &a0 ["lol","lol","lol","lol","lol","lol","lol","lol","lol"]']
    for i in range(1, levels):
        lines.append(f"  a{i}: &a{i} [" + ",".join([f"*a{i - 1}"] * 9) + "]")
    return "\n".join(lines) + "\n"


def test_billion_laughs_under_notes_is_refused_before_expanding(
    tmp_path: Path, capsys: pytest.CaptureFixture[str], monkeypatch: pytest.MonkeyPatch
) -> None:
    """6 levels expand to 531,441 strings (over MAX_CONFIG_NODES; the issue's 9 levels, 387 million, ran
    past 2.6 GB); the refusal comes at the first anchor, before problem_from_config is reached."""
    constructed: list[int] = []
    original = problem_file.problem_from_config
    monkeypatch.setattr(problem_file, "problem_from_config", lambda *a, **k: constructed.append(1) or original(*a, **k))
    refused(tmp_path, capsys, problem_text(extra=billion_laughs(6)), "line 11", "anchor", "not allowed")
    assert not constructed, "the bomb reached problem_from_config"


def test_alias_is_refused_with_its_line(tmp_path: Path) -> None:
    path = tmp_path / "alias.yaml"
    path.write_text(problem_text(extra="notes: *undefined\n"), encoding="utf-8")
    with pytest.raises(ProblemError, match=r"line 10: YAML alias \*undefined is not allowed"):
        load_problem_file(path)


def test_duplicate_key_is_refused_naming_key_and_lines(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    """dt given twice used to be accepted silently, the last one winning."""
    refused(tmp_path, capsys, problem_text(extra="dt: 0.2\n"), "line 10", "duplicate key 'dt'", "line 6")


def test_nested_duplicate_key_is_refused(tmp_path: Path) -> None:
    path = tmp_path / "dup.yaml"
    path.write_text(problem_text().replace("{x1: [-1, 1], x2: [-1, 1]}", "{x1: [-1, 1], x1: [-2, 2]}"), encoding="utf-8")
    with pytest.raises(ProblemError, match=r"line 2: duplicate key 'x1'"):
        load_problem_file(path)


def test_unknown_non_string_keys_do_not_crash() -> None:
    with pytest.raises(ProblemError, match="unknown keys"):
        problem_from_config({**BASE, 1: "a", (2, 3): "b"}, "keys")


# --------------------------------------------------------------------------- the error types


def test_engine_errors_are_problem_errors() -> None:
    """Callers that catch RCVerifierError (the CLI, the node) print these as one line."""
    assert issubclass(IntervalDomainError, ProblemError) and issubclass(UnsupportedExpression, ProblemError)
    x = sympy.Symbol("x1", real=True)
    with pytest.raises(RCVerifierError):
        IntervalFunction([sympy.gamma(x)], [x])


def test_domain_error_fields_and_widened_message() -> None:
    x = sympy.Symbol("x1", real=True)
    f = IntervalFunction([1 + sympy.sqrt(x)], [x])
    with pytest.raises(IntervalDomainError) as info:
        f(np.array([[0.0, -0.1]]), np.array([[1.0, 1.1]]))
    exc = info.value
    assert exc.expr == "sqrt(x1)" and exc.reason == "argument may be negative" and exc.index == 1
    assert exc.box == {"x1": (-0.1, 1.1)} and exc.arg_range == (-0.1, 1.1)
    located = exc.located("dynamics.x2", "the state box X")
    assert str(located) == "dynamics.x2: sqrt(x1): argument may be negative over the state box X (x1 ∈ [-0.1, 1.1])"
    wide = interval.widened_domain_error(exc.located("dynamics.x2"), "the widened box B", base_box={"x1": (0.0, 1.0)})
    message = str(wide)
    assert message.startswith("dynamics.x2: sqrt(x1): argument may be negative only over the widened box B (x1 ∈ [-0.1, 1.1])")
    assert "not over the state box X (x1 ∈ [0, 1])" in message and "shrink X" in message
    assert isinstance(wide, IntervalDomainError)
    again = pickle.loads(pickle.dumps(located))  # errors may cross a process boundary
    assert str(again) == str(located)


def test_interval_module_keeps_its_public_names() -> None:
    for name in ("IntervalDomainError", "UnsupportedExpression", "widened_domain_error", "describe_box"):
        assert hasattr(interval, name)


@pytest.mark.parametrize(
    ("source", "needle"),
    [
        pytest.param("def problem():\n    return problem()\n", "RecursionError", id="recursing problem()"),
        pytest.param("def problem():\n    raise KeyError('x')\n", "KeyError", id="raising problem()"),
        pytest.param("import sympy\nx = sympy.Symbol('x', real=True)\nPROBLEM = {'name': 'p', 'states': {'x': [-1, 1]}, "
                     "'initial': {'x': 0}, 'dynamics': {'x': 'log(x)'}, 'dt': 0.1, 'horizon': 1, "
                     "'spec': {'always': {'expr': '2 - x'}}}\n", "log(x)", id="mapping with a domain error"),
    ],
)
def test_python_problem_files_do_not_crash(tmp_path: Path, capsys: pytest.CaptureFixture[str], source: str,
                                           needle: str) -> None:
    path = tmp_path / "user_problem.py"
    path.write_text(source, encoding="utf-8")
    code = main(["verify", "--problem-file", str(path)])
    err = capsys.readouterr().err
    assert code == 2 and "Traceback" not in err and len(err.strip().splitlines()) == 1, err
    assert needle in err
