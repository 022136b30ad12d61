"""The YAML problem format (rc_verifier.core.problem_file): a full file, and every error case.

Errors must be ProblemError naming the offending key; expressions are parsed against a
whitelist and must never be executed (a sentinel file proves nothing ran).
"""

from __future__ import annotations

import copy
import json
import math
import subprocess
import sys
import textwrap
from collections.abc import Callable
from pathlib import Path
from typing import Any

import numpy as np
import pytest

from rc_verifier.core import reference
from rc_verifier.core.errors import InputError, ProblemError
from rc_verifier.core.problem_file import load_problem_file, problem_from_config
from rc_verifier.core.result import SCHEMA_VERSION, Verdict
from rc_verifier.core.verify import verify

VENV_BIN = Path(sys.executable).parent
RC_VERIFIER = str(VENV_BIN / "rc-verifier")

FULL_YAML = textwrap.dedent(
    """\
    name: full-example
    description: >
      A damped oscillator under a bounded push.
    notes: every key of the format
    states: {p: [-3, 3], v: [-3, 3]}
    initial: {p: [-0.1, 0.1], v: 0}
    inputs: {u: [-0.2, 0.2]}
    params: {k: 1.0, c: 0.5}
    dynamics:
      p: v
      v: -k*p - c*v + u
    dt: 0.5
    horizon: 2
    spec:
      all:
        - always:
            inside_box: {coords: [p], center: [0], half_width: 1.0}
        - final:
            inside_ball: {coords: [p, v], center: [0, 0], radius: 1.5}
        - any:
            - always:
                outside_box: {coords: [p, v], center: [2.5, 2.5], half_width: 0.3}
            - eventually:
                expr: "0.2 - abs(p)"
    eps: 0.3
    mode: grid
    transform: {tx: [1, 2], tu: [1], tc: 1}
    plot: [p, v]
    """
)

#: a small valid mapping that each error case breaks in one place
BASE: dict[str, Any] = {
    "name": "base",
    "states": {"x": [-2.0, 2.0], "v": [-3.0, 3.0]},
    "initial": {"x": [-0.1, 0.1], "v": 0.0},
    "inputs": {"u": [-1.0, 1.0]},
    "params": {"k": 1.0},
    "dynamics": {"x": "v", "v": "-k*x - v + u"},
    "dt": 0.5,
    "horizon": 2,
    "spec": {"always": {"inside_box": {"coords": ["x"], "center": [0.0], "half_width": 1.5}}},
    "eps": 0.3,
    "mode": "grid",
}


def changed(edit: Callable[[dict[str, Any]], object]) -> dict[str, Any]:
    cfg = copy.deepcopy(BASE)
    edit(cfg)
    return cfg


def write(tmp_path: Path, text: str, name: str = "problem.yaml") -> Path:
    path = tmp_path / name
    path.write_text(text, encoding="utf-8")
    return path


# --------------------------------------------------------------------------- a full valid file


def test_full_file_loads_every_key(tmp_path: Path) -> None:
    problem = load_problem_file(write(tmp_path, FULL_YAML))
    assert problem.name == "full-example"
    assert problem.description == "A damped oscillator under a bounded push."
    assert problem.notes == "every key of the format"
    assert problem.state_names == ("p", "v") and problem.input_names == ("u",)
    assert problem.state_box.to_list() == [[-3.0, 3.0], [-3.0, 3.0]]
    assert problem.initial_box.to_list() == [[-0.1, 0.1], [0.0, 0.0]]
    assert problem.input_box.to_list() == [[-0.2, 0.2]]
    assert problem.params == {"k": 1.0, "c": 0.5}
    assert problem.dt == 0.5 and problem.horizon == 2 and problem.duration == 1.0
    assert problem.default_eps == 0.3 and problem.default_mode == "grid"
    assert problem.transform is not None and problem.transform.to_dict() == {"tx": [1.0, 2.0], "tu": [1.0], "tc": 1.0}
    assert problem.plot_xy == ("p", "v")
    assert [a.kind for a in problem.spec.atoms] == ["always", "final", "always", "eventually"]
    # the compiled right-hand side is the written one
    rng = np.random.default_rng(1)
    x = rng.uniform(-3, 3, (2, 50))
    u = rng.uniform(-0.2, 0.2, (1, 50))
    f = problem.dynamics.batch(problem.params)(x, u)
    np.testing.assert_allclose(f[0], x[1], rtol=1e-15)
    np.testing.assert_allclose(f[1], -1.0 * x[0] - 0.5 * x[1] + u[0], rtol=1e-14, atol=1e-15)


def test_full_file_spec_semantics(tmp_path: Path) -> None:
    """all = min, any = max, always = min over time, eventually = max, final = value at D_T."""
    problem = load_problem_file(write(tmp_path, FULL_YAML))
    states = problem.dynamics.states  # type: ignore[attr-defined]
    predicates = [a.predicate.compile(states) for a in problem.spec.atoms]
    times = np.linspace(0.0, 1.0, 101)
    traj = np.stack([0.3 * np.sin(3 * times), 0.9 * np.cos(3 * times)], axis=1)  # (T, 2)
    g, _ = reference.evaluate(problem.spec, predicates, times, traj, [0.0] * 4)
    p, v = traj[:, 0], traj[:, 1]
    box = float(np.min(1.0 - np.abs(p)))
    ball = 1.5 - math.hypot(p[-1], v[-1])
    outside = float(np.min(np.maximum(np.abs(p - 2.5), np.abs(v - 2.5)) - 0.3))
    eventually = float(np.max(0.2 - np.abs(p)))
    assert g == pytest.approx(min(box, ball, max(outside, eventually)), abs=1e-12)


def test_full_file_verifies(tmp_path: Path) -> None:
    problem = load_problem_file(write(tmp_path, FULL_YAML))
    result = verify(problem)
    assert result.verdict is Verdict.VERIFIED, result.message
    assert result.eps == 0.3 and result.mode == "grid"
    assert result.transform == {"tx": [1.0, 2.0], "tu": [1.0], "tc": 1.0}
    assert result.transform_source == "from the problem definition"
    assert result.l_b == pytest.approx(math.sqrt(2))  # the ball's √k dominates the 1-Lipschitz boxes
    assert result.robustness >= result.eps and result.rc_lhs < result.sigma
    # |p| stays below 0.1 + 0.2·D_T²/2 + …: far inside the box of half-width 1
    assert result.robustness > 0.5


def test_cli_verifies_a_problem_file(tmp_path: Path) -> None:
    path = write(tmp_path, FULL_YAML)
    proc = subprocess.run(
        [RC_VERIFIER, "verify", "--problem-file", str(path), "--json"], capture_output=True, text=True, timeout=120
    )
    assert proc.returncode == 0, proc.stderr
    data = json.loads(proc.stdout)
    assert data["schema_version"] == SCHEMA_VERSION
    assert data["problem"] == "full-example" and data["verdict"] == "verified"
    assert data["problem_summary"]["states"] == ["p", "v"]
    assert isinstance(data["robustness"], float) and data["robustness"] >= data["eps"]


# --------------------------------------------------------------------------- error cases

ERRORS: list[tuple[str, dict[str, Any], tuple[str, ...]]] = [
    ("missing states", changed(lambda c: c.pop("states")), ("'states'",)),
    ("empty states", changed(lambda c: c.__setitem__("states", {})), ("states",)),
    ("bad interval", changed(lambda c: c["states"].__setitem__("x", [2, 1])), ("states.x", "2", "1")),
    ("bad input interval", changed(lambda c: c["inputs"].__setitem__("u", [1, -1])), ("inputs.u",)),
    ("three bounds", changed(lambda c: c["states"].__setitem__("x", [0, 1, 2])), ("states.x",)),
    ("infinite bound", changed(lambda c: c["states"].__setitem__("x", [0, math.inf])), ("states.x", "finite")),
    ("nan bound", changed(lambda c: c["states"].__setitem__("x", [math.nan, 1])), ("states.x", "finite")),
    ("text bound", changed(lambda c: c["states"].__setitem__("x", ["a", 1])), ("states.x",)),
    ("unknown function", changed(lambda c: c["dynamics"].__setitem__("v", "foo(x)")), ("dynamics.v", "'foo'")),
    ("unknown name", changed(lambda c: c["dynamics"].__setitem__("v", "-k*x - z")), ("dynamics.v", "'z'")),
    ("unknown name in spec", changed(lambda c: c.__setitem__("spec", {"final": {"expr": "1 - q"}})), ("spec", "'q'")),
    ("initial outside", changed(lambda c: c["initial"].__setitem__("x", [1.5, 2.5])), ("initial", "'x'")),
    ("initial missing state", changed(lambda c: c["initial"].pop("v")), ("initial", "'v'")),
    ("initial unknown state", changed(lambda c: c["initial"].__setitem__("w", 0)), ("initial", "'w'")),
    ("dynamics missing state", changed(lambda c: c["dynamics"].pop("v")), ("dynamics", "'v'")),
    ("horizon fraction", changed(lambda c: c.__setitem__("horizon", 2.5)), ("horizon", "2.5")),
    ("horizon float", changed(lambda c: c.__setitem__("horizon", 2.0)), ("horizon",)),
    ("horizon text", changed(lambda c: c.__setitem__("horizon", "2")), ("horizon",)),
    ("horizon bool", changed(lambda c: c.__setitem__("horizon", True)), ("horizon",)),
    ("horizon zero", changed(lambda c: c.__setitem__("horizon", 0)), ("horizon",)),
    ("horizon negative", changed(lambda c: c.__setitem__("horizon", -3)), ("horizon",)),
    ("horizon missing", changed(lambda c: c.pop("horizon")), ("horizon",)),
    ("dt negative", changed(lambda c: c.__setitem__("dt", -0.5)), ("dt",)),
    ("dt missing", changed(lambda c: c.pop("dt")), ("dt",)),
    ("unknown spec key", changed(lambda c: c.__setitem__("spec", {"sometimes": {"expr": "x"}})), ("spec", "'sometimes'")),
    (
        "unknown predicate",
        changed(lambda c: c.__setitem__("spec", {"always": {"inside_circle": {"coords": ["x"]}}})),
        ("spec.always", "'inside_circle'"),
    ),
    (
        "spec coordinate",
        changed(lambda c: c["spec"]["always"]["inside_box"].__setitem__("coords", ["q"])),
        ("spec.always.inside_box.coords", "'q'"),
    ),
    (
        "negative half width",
        changed(lambda c: c["spec"]["always"]["inside_box"].__setitem__("half_width", -1)),
        ("half_width",),
    ),
    ("missing spec", changed(lambda c: c.pop("spec")), ("'spec'",)),
    ("unknown top-level key", changed(lambda c: c.__setitem__("solver", "rk4")), ("'solver'",)),
    ("eps zero", changed(lambda c: c.__setitem__("eps", 0)), ("eps",)),
    ("eps nan", changed(lambda c: c.__setitem__("eps", math.nan)), ("eps",)),
    ("mode", changed(lambda c: c.__setitem__("mode", "bfs")), ("mode", "'bfs'")),
    ("parameter text", changed(lambda c: c["params"].__setitem__("k", "one")), ("params.k",)),
    ("parameter without value", changed(lambda c: c["dynamics"].__setitem__("v", "-k*x - m*v")), ("'m'",)),
    ("time as a state", changed(lambda c: c["states"].__setitem__("time", [0, 1])), ("time",)),
    ("name clash", changed(lambda c: c["params"].__setitem__("u", 1.0)), ("'u'",)),
    ("function as a name", changed(lambda c: c["params"].__setitem__("sin", 1.0)), ("'sin'",)),
    ("input range missing", changed(lambda c: c["inputs"].__setitem__("u", {"default": [0, 1]})), ("inputs.u",)),
    ("input range extra key", changed(lambda c: c["inputs"].__setitem__("u", {"range": [0, 1], "dflt": 0})), ("inputs.u",)),
    ("input range reversed", changed(lambda c: c["inputs"].__setitem__("u", {"range": [1, 0]})), ("inputs.u.range",)),
    (
        "input default outside range",
        changed(lambda c: c["inputs"].__setitem__("u", {"range": [-1, 1], "default": [-2, 0]})),
        ("inputs.u.default",),
    ),
    ("plot", changed(lambda c: c.__setitem__("plot", ["x"])), ("plot",)),
    ("plot coordinate", changed(lambda c: c.__setitem__("plot", ["x", "q"])), ("'q'",)),
]


# (found by these tests: Transform.of's InputError, naming --tx/--tc, escaped problem_from_config,
# and text entries raised a bare ValueError; fixed in ac4bb8d)
@pytest.mark.parametrize(
    ("transform", "key"),
    [
        pytest.param({"tx": [1.0]}, "transform.tx", id="tx length"),
        pytest.param({"tc": -1.0}, "transform.tc", id="tc sign"),
        pytest.param({"tx": "wide"}, "transform.tx", id="tx text"),
        pytest.param({"tx": [1.0, "wide"]}, "transform.tx", id="tx entry text"),
        pytest.param({"tu": [0.0]}, "transform.tu", id="tu zero"),
        pytest.param({"tx": [1.0, math.inf]}, "transform.tx", id="tx infinite"),
        pytest.param({"scale": 2.0}, "transform", id="unknown key"),
    ],
)
def test_bad_transform_is_a_problem_error(transform: dict[str, Any], key: str) -> None:
    cfg = changed(lambda c: c.__setitem__("transform", transform))
    with pytest.raises(ProblemError) as info:
        problem_from_config(cfg, "bad.yaml")
    message = str(info.value)
    assert message.startswith("bad.yaml: ") and key in message
    assert "--t" not in message  # a file key, not a command-line flag


def test_base_config_is_valid() -> None:
    """The error cases below each break exactly one thing of this valid mapping."""
    problem = problem_from_config(BASE, "base.yaml")
    assert problem.name == "base" and problem.horizon == 2


@pytest.mark.parametrize(("cfg", "needles"), [(c, n) for _, c, n in ERRORS], ids=[e[0] for e in ERRORS])
def test_error_names_the_key(cfg: dict[str, Any], needles: tuple[str, ...]) -> None:
    with pytest.raises(ProblemError) as info:
        problem_from_config(cfg, "bad.yaml")
    message = str(info.value)
    assert message.startswith("bad.yaml: ")
    assert "\n" not in message
    for needle in needles:
        assert needle in message, f"{needle!r} not in {message!r}"


def test_input_range_and_default_box() -> None:
    """inputs.NAME may be {range, default}: runs use the default, run-time bounds must stay in the range."""
    cfg = changed(lambda c: c["inputs"].__setitem__("u", {"range": [-3.0, 3.0], "default": [-0.3, 0.3]}))
    problem = problem_from_config(cfg)
    assert problem.input_box.to_list() == [[-0.3, 0.3]]
    assert problem.declared_input_box is not None and problem.declared_input_box.to_list() == [[-3.0, 3.0]]
    assert problem.with_input_box([-3.0], [3.0]).input_box.to_list() == [[-3.0, 3.0]]
    with pytest.raises(InputError, match=r"input u: bounds \[-3\.5, 3\.0\] leave the declared box"):
        problem.with_input_box([-3.5], [3.0])
    # without a default the range is the box
    plain = problem_from_config(changed(lambda c: c["inputs"].__setitem__("u", {"range": [-2.0, 1.0]})))
    assert plain.input_box.to_list() == [[-2.0, 1.0]]


def test_file_errors(tmp_path: Path) -> None:
    with pytest.raises(ProblemError, match="does not exist"):
        load_problem_file(tmp_path / "missing.yaml")
    with pytest.raises(ProblemError, match="not valid YAML"):
        load_problem_file(write(tmp_path, "states: {x: [0, 1]\n", "broken.yaml"))
    with pytest.raises(ProblemError, match="must be a mapping"):
        load_problem_file(write(tmp_path, "- just\n- a list\n", "list.yaml"))
    # an error from a file names the file
    with pytest.raises(ProblemError, match=r"bad-interval\.yaml: states\.p: lower 3\.0 > upper -3\.0"):
        load_problem_file(write(tmp_path, FULL_YAML.replace("p: [-3, 3]", "p: [3, -3]"), "bad-interval.yaml"))


# --------------------------------------------------------------------------- nothing is executed

INJECTIONS = [
    "__import__('os').system('touch {sentinel}')",
    "os.system(1)",
    "open('{sentinel}', 'w')",
    "eval(\"open('{sentinel}', 'w')\")",
    "exec(\"open('{sentinel}', 'w')\")",
    "(lambda: open('{sentinel}', 'w'))()",
    "().__class__.__bases__[0].__subclasses__()",
    "x.__class__",
    "[open('{sentinel}', 'w') for _ in 'a']",
    "x if open('{sentinel}', 'w') else x",
    "sin(x, key=open('{sentinel}', 'w'))",
]


@pytest.mark.parametrize("text", INJECTIONS)
@pytest.mark.parametrize("where", ["dynamics", "spec"])
def test_code_in_expressions_is_rejected_never_run(tmp_path: Path, text: str, where: str) -> None:
    sentinel = tmp_path / "SENTINEL"
    expression = text.format(sentinel=sentinel)
    if where == "dynamics":
        cfg = changed(lambda c: c["dynamics"].__setitem__("v", expression))
        key = "dynamics.v"
    else:
        cfg = changed(lambda c: c.__setitem__("spec", {"final": {"expr": expression}}))
        key = "spec.final.expr"
    with pytest.raises(ProblemError) as info:
        problem_from_config(cfg, "evil.yaml")
    assert key in str(info.value)
    assert not sentinel.exists(), "an expression in a problem file was executed"


def test_yaml_tags_cannot_run_code(tmp_path: Path) -> None:
    sentinel = tmp_path / "SENTINEL"
    text = FULL_YAML.replace("name: full-example", f'name: !!python/object/apply:os.system ["touch {sentinel}"]')
    with pytest.raises(ProblemError, match="not valid YAML"):
        load_problem_file(write(tmp_path, text))
    assert not sentinel.exists()


def test_unknown_function_message_lists_the_known_ones() -> None:
    cfg = changed(lambda c: c["dynamics"].__setitem__("v", "os.system(1)"))
    with pytest.raises(ProblemError, match=r"dynamics\.v: unknown function 'os\.system'.*known: .*'sin'"):
        problem_from_config(cfg)


# --------------------------------------------------------------------------- regressions (engine bugs these tests found)


@pytest.mark.parametrize("name", ["maximum", "minimum", "select", "reduce", "amax", "numpy"])
def test_state_named_like_a_numpy_function(name: str) -> None:
    """A state named like a function of the lambdified numpy code used to shadow it (TypeError in verify)."""
    cfg = {
        "name": "clash",
        "states": {name: [-3.0, 3.0]},
        "initial": {name: 0.5},
        "dynamics": {name: f"-{name} + max({name}, 0)"},
        "dt": 0.5,
        "horizon": 1,
        "spec": {"final": {"inside_box": {"coords": [name], "center": [0.0], "half_width": 2.5}}},
    }
    try:
        problem = problem_from_config(cfg)
    except ProblemError as exc:
        assert name in str(exc)  # rejecting the name is a fine fix too
        return
    x = np.array([[0.5, -0.5]])
    np.testing.assert_allclose(problem.dynamics.batch({})(x, np.zeros((0, 2)))[0], [0.0, 0.5])
    result = verify(problem, 0.2)
    # ẋ = 0 for x ≥ 0: x stays 0.5, g = 2.5 − 0.5 = 2, far above ε
    assert result.verdict is Verdict.VERIFIED
    assert result.counts["least_chain_g"] == pytest.approx(2.0, abs=1e-6)
    assert 0 < result.robustness <= 2.0  # the proven lower bound


@pytest.mark.timeout(60)  # the hang guard: '9**9**9' evaluated exactly does not end
@pytest.mark.parametrize("text", ["-x + 9**9**5", "x**(10**6)", "9**9**9**9", "2**-2000"])
def test_huge_powers_are_problem_errors(text: str) -> None:
    """Exact integer powers used to be evaluated: '9**9**5' died later with a bare ValueError, '9**9**9' hung."""
    cfg = changed(lambda c: c["dynamics"].__setitem__("v", text))
    with pytest.raises(ProblemError, match="exponent"):
        problem_from_config(cfg)


def test_huge_power_error_names_the_key() -> None:
    cfg = changed(lambda c: c["dynamics"].__setitem__("v", "-x + 9**9**5"))
    with pytest.raises(ProblemError, match=r"dynamics\.v: .*exponent"):
        problem_from_config(cfg)


def test_moderate_powers_still_work() -> None:
    cfg = changed(lambda c: c["dynamics"].__setitem__("v", "-x**3 + 2**10*u/1024 - v^2*0"))
    problem = problem_from_config(cfg)
    f = problem.dynamics.batch(problem.params)(np.array([[2.0], [1.0]]), np.array([[0.5]]))
    np.testing.assert_allclose(f[:, 0], [1.0, -8.0 + 0.5])


def test_power_tower_parses_promptly() -> None:
    """In a fresh interpreter (no warm caches), '9**9**9' is refused at once, not after minutes."""
    code = (
        "from rc_verifier.core.expressions import parse_expression\n"
        "from rc_verifier.core.errors import ProblemError\n"
        "try:\n"
        "    parse_expression('9**9**9', {}, 'dynamics.x')\n"
        "except ProblemError:\n"
        "    pass\n"
        "else:\n"
        "    raise SystemExit('accepted')\n"
    )
    subprocess.run([sys.executable, "-c", code], check=True, timeout=20, capture_output=True)
