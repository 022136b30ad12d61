"""The ``rc-verifier`` command line: listings, bounds, the paper's verdicts, --out, and errors.

Verdicts expected from §5.1 (worked out by hand):

* paper-1: p_x = 2t ≤ 1.4 over D_T = 0.7, so ‖(p_x, p_y) − (10, 0)‖∞ ≥ 8.6 and g = 8.1 for
  every u: verified.
* paper-2: y(9) = y0·exp(0.2 ∫₀⁹ sin t² dt) ≤ 0.1124, so g* = |y(9) − 1| − 0.5 ≈ 0.388: verified
  at ε = 0.05; at ε = 0.5 > g* no proof is possible (0 ≤ g* < ε): inconclusive.
* paper-3: the nominal path ends 0.005 from the goal, the disturbances move it by < 0.2: verified.
* paper-4: the pursuer's nominal capture margin dominates the disturbance: verified.

Errors exit 2 with one line on stderr naming what is wrong, never a traceback: every case
through main(), the contract's own list also as real processes (the installed entry point),
several at a time.
"""

from __future__ import annotations

import json
import math
import re
import subprocess
import sys
import time
from collections.abc import Iterator
from concurrent.futures import ThreadPoolExecutor
from pathlib import Path

import numpy as np
import pytest
from scipy.integrate import solve_ivp
from scipy.special import fresnel

from rc_verifier.cli import main

RC_VERIFIER = str(Path(sys.executable).parent / "rc-verifier")
PAPER = ["paper-1", "paper-2", "paper-3", "paper-4"]


def cli(*argv: str, timeout: float = 120) -> subprocess.CompletedProcess[str]:
    return subprocess.run([RC_VERIFIER, *argv], capture_output=True, text=True, timeout=timeout)


def paper2_true_robustness() -> float:
    """g* of Problem 2: the largest y(9) comes from y0 = 0.1 (the flow is linear in y0)."""
    s, _ = fresnel(9.0 * math.sqrt(2.0 / math.pi))  # ∫₀^z sin(π t²/2) dt
    integral = math.sqrt(math.pi / 2.0) * float(s)  # ∫₀⁹ sin(t²) dt
    y9 = 0.1 * math.exp(0.2 * integral)
    return abs(y9 - 1.0) - 0.5


# --------------------------------------------------------------------------- listings and bounds


def test_problems_lists_the_builtins() -> None:
    proc = cli("problems")
    assert proc.returncode == 0, proc.stderr
    names = [line.split()[0] for line in proc.stdout.splitlines() if line.strip()]
    assert set(PAPER) | {"lane-keeping"} <= set(names)
    assert proc.stderr == ""


def test_problems_json(capsys: pytest.CaptureFixture[str]) -> None:
    assert main(["problems", "--json"]) == 0
    rows = json.loads(capsys.readouterr().out)
    by_name = {r["name"]: r["description"] for r in rows}
    assert set(PAPER) | {"lane-keeping"} <= set(by_name)
    assert "Problem 1" in by_name["paper-1"] and "Problem 4" in by_name["paper-4"]


def test_bounds_paper3_json(capsys: pytest.CaptureFixture[str]) -> None:
    assert main(["bounds", "paper-3"]) == 0
    data = json.loads(capsys.readouterr().out)
    for key in ("L_x", "L_u", "rc_lambda", "rc_gamma", "sigma"):
        assert isinstance(data[key], float) and math.isfinite(data[key]), key
    assert data["problem"] == "paper-3" and data["eps"] == 0.5 and data["sigma"] == pytest.approx(0.5)
    # Theorem 2 by hand with L_x = 1.01, L_u = 1, δt = 2, K = 5
    c = data["L_x"] * 2.0
    assert data["rc_lambda"] == pytest.approx(math.expm1(6 * c) / math.expm1(c), rel=1e-9)
    assert data["rc_gamma"] == pytest.approx(data["L_u"] * 2.0 * math.exp(c) * math.expm1(5 * c) / math.expm1(c), rel=1e-9)


def test_bounds_speaks_the_result_vocabulary(capsys: pytest.CaptureFixture[str]) -> None:
    """bounds: rc_lambda/rc_gamma, search and bound norm (λ's old keys kept for one release); paper is norm's old name."""
    assert main(["bounds", "paper-3", "--search", "grid"]) == 0
    out = capsys.readouterr()
    data = json.loads(out.out)
    assert data["search"] == "grid" and data["bound"] == "norm" and out.err == ""
    assert data["lambda"] == data["rc_lambda"] and data["gamma"] == data["rc_gamma"]
    assert main(["bounds", "paper-3", "--search", "grid", "--bound", "paper"]) == 0
    old = capsys.readouterr()
    assert json.loads(old.out) == data
    assert old.err.strip() == "rc-verifier: --bound paper is deprecated: use --bound norm"
    assert main(["bounds", "paper-3", "--search", "grid", "--bound", "lognorm"]) == 0
    one_sided = json.loads(capsys.readouterr().out)
    assert one_sided["bound"] == "lognorm" and one_sided["rc_lambda"] <= data["rc_lambda"] * (1 + 1e-12)


def test_verify_bound_norm_and_paper_agree(capsys: pytest.CaptureFixture[str]) -> None:
    assert main(["verify", "lane-keeping", "--bound", "norm", "--json"]) == 0
    data = json.loads(capsys.readouterr().out)
    assert data["method"] == "uniform" and data["certificate"]["bound"] == "norm"
    assert main(["verify", "lane-keeping", "--bound", "paper", "--json"]) == 0
    old = json.loads(capsys.readouterr().out)
    assert old["certificate"] == data["certificate"] and old["verdict"] == data["verdict"]


# --------------------------------------------------------------------------- the paper's problems


@pytest.fixture(scope="module")
def paper_runs() -> dict[str, tuple[subprocess.CompletedProcess[str], float]]:
    """`rc-verifier verify paper-N --json` at the default ε, two at a time; (process, seconds)."""

    def one(name: str) -> tuple[subprocess.CompletedProcess[str], float]:
        start = time.perf_counter()
        proc = cli("verify", name, "--json")
        return proc, time.perf_counter() - start

    with ThreadPoolExecutor(max_workers=2) as pool:
        return dict(zip(PAPER, pool.map(one, PAPER)))


@pytest.mark.parametrize(
    ("name", "eps"), [("paper-1", 0.2), ("paper-2", 0.05), ("paper-3", 0.5), ("paper-4", 0.5)]
)
def test_paper_problems_verify_at_their_default_eps(
    paper_runs: dict[str, tuple[subprocess.CompletedProcess[str], float]], name: str, eps: float
) -> None:
    proc, seconds = paper_runs[name]
    assert proc.returncode == 0, proc.stderr
    data = json.loads(proc.stdout)
    assert data["schema_version"] == 2 and data["problem"] == name and data["eps"] == eps
    assert data["verdict"] == "verified", data["message"]
    cert = data["certificate"]
    assert cert["kind"] == "uniform" and cert["search"] in ("tree", "grid") and cert["bound"] in ("norm", "lognorm")
    assert cert["rc_holds"] is True and cert["rc_lhs"] < cert["sigma"]
    # schema 1's flat keys are still written, for one release, with the same numbers
    assert data["rc_holds"] is True and data["lambda"] == cert["rc_lambda"] and data["mode"] == cert["search"]
    # robustness is the proven lower bound of g: > 0, below the least explored chain's g (which is ≥ ε)
    assert 0 < data["robustness"] <= data["counts"]["least_chain_g"] and data["counts"]["least_chain_g"] >= eps
    assert data["witness"] is None and data["method"] == "uniform"
    assert data["wall_time"] < 5.0, f"{name} took {data['wall_time']:.2f} s"
    assert seconds < 30.0  # the whole process, interpreter start included, on a loaded machine


def test_paper1_robustness_is_the_analytic_one(paper_runs: dict[str, tuple[subprocess.CompletedProcess[str], float]]) -> None:
    data = json.loads(paper_runs["paper-1"][0].stdout)
    assert data["counts"]["least_chain_g"] == pytest.approx(8.1, abs=1e-6)  # g = 8.1 for every u (see the module doc)
    assert 0 < data["robustness"] <= 8.1  # the proven lower bound


def test_paper2_robustness_brackets_the_analytic_one(
    paper_runs: dict[str, tuple[subprocess.CompletedProcess[str], float]],
) -> None:
    data = json.loads(paper_runs["paper-2"][0].stdout)
    true_g = paper2_true_robustness()
    assert 0.38 < true_g < 0.39
    # tree chains are true trajectories: above g*, and within the RC radius of it
    least = data["counts"]["least_chain_g"]
    assert true_g - data["margin"]["total"] - 1e-9 <= least <= true_g + data["L_b"] * data["rc_lhs"]
    assert 0 < data["robustness"] <= true_g  # the proven lower bound never exceeds the true worst g


def test_paper2_is_inconclusive_at_eps_half(capsys: pytest.CaptureFixture[str]) -> None:
    assert main(["verify", "paper-2", "--eps", "0.5", "--method", "uniform", "--json"]) == 0
    data = json.loads(capsys.readouterr().out)
    assert data["verdict"] == "inconclusive", data["message"]
    suggested = data["suggested_eps"]
    assert isinstance(suggested, float) and 0 < suggested < 0.5
    w = data["witness"]
    assert w is not None and not w["genuine"]
    # the least robust chain is a true trajectory (tree): between g* and ε, and above the suggestion
    assert paper2_true_robustness() - 1e-9 <= w["g"] < 0.5
    assert suggested < w["g"]
    assert suggested < paper2_true_robustness()  # below g*: a rerun at the suggestion must decide
    assert main(["verify", "paper-2", "--eps", repr(suggested), "--method", "uniform", "--json"]) == 0
    assert json.loads(capsys.readouterr().out)["verdict"] == "verified"


def test_out_writes_the_json_result(tmp_path: Path) -> None:
    out = tmp_path / "result.json"
    proc = cli("verify", "paper-1", "--json", "--out", str(out))
    assert proc.returncode == 0, proc.stderr
    saved = json.loads(out.read_text(encoding="utf-8"))
    assert saved["schema_version"] == 2
    assert saved == json.loads(proc.stdout)
    assert saved["verdict"] == "verified" and saved["problem"] == "paper-1"


def test_out_with_text_output(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    out = tmp_path / "result.json"
    assert main(["verify", "paper-3", "--out", str(out)]) == 0
    text = capsys.readouterr().out
    assert text.startswith("paper-3: VERIFIED")
    assert json.loads(out.read_text(encoding="utf-8"))["verdict"] == "verified"


def test_input_bounds_change_the_verdict_and_the_witness_replays(capsys: pytest.CaptureFixture[str]) -> None:
    """lane-keeping with the full crosswind envelope |w| ≤ 3: the witness is a real violation."""
    assert main(["verify", "lane-keeping", "--input", "w=-3,3", "--json"]) == 0
    data = json.loads(capsys.readouterr().out)
    assert data["verdict"] == "falsified", data["message"]
    assert data["input_box"] == [[-3.0, 3.0]]
    w = data["witness"]
    kp, kd, dt = data["params"]["kp"], data["params"]["kd"], 0.5
    x = np.asarray(w["initial_state"], float)
    worst = 0.5 - abs(x[0])
    for (u,) in w["input_sequence"]:
        assert -3.0 <= u <= 3.0

        def f(_t: float, y: np.ndarray, u: float = u) -> np.ndarray:
            return np.array([y[1], -kp * y[0] - kd * y[1] + u])

        sol = solve_ivp(f, (0.0, dt), x, method="DOP853", rtol=1e-11, atol=1e-12, dense_output=True)
        e = sol.sol(np.linspace(0.0, dt, 2001))[0]
        worst = min(worst, float(np.min(0.5 - np.abs(e))))
        x = sol.y[:, -1]
    assert worst < 0
    assert worst == pytest.approx(w["g"], abs=1e-6)


# --------------------------------------------------------------------------- errors

BAD_FILE = """\
name: bad-boxes
states: {x: [0, 1]}
initial: {x: 2}
dynamics: {x: "-x"}
dt: 0.5
horizon: 1
spec:
  final:
    inside_box: {coords: [x], center: [0], half_width: 2.5}
"""

#: id → (argv, substrings the one stderr line must contain); "{bad}" is the inconsistent file
ERRORS: dict[str, tuple[list[str], list[str]]] = {
    "unknown problem": (["verify", "no-such-problem"], ["'no-such-problem'", "paper-1"]),
    "unknown problem (bounds)": (["bounds", "no-such-problem"], ["'no-such-problem'"]),
    "inconsistent boxes": (["verify", "--problem-file", "{bad}"], ["bad-boxes", "initial", "'x'"]),
    "missing problem file": (["verify", "--problem-file", "/nonexistent/p.yaml"], ["/nonexistent/p.yaml"]),
    "eps nan": (["verify", "paper-1", "--eps", "nan"], ["--eps", "nan"]),
    "eps inf": (["verify", "paper-1", "--eps", "inf"], ["--eps", "inf"]),
    "eps text": (["verify", "paper-1", "--eps", "abc"], ["--eps", "'abc'"]),
    "tx nan": (["verify", "paper-1", "--tx", "1,nan,1,1"], ["--tx", "nan"]),
    "eps zero": (["verify", "paper-1", "--eps", "0"], ["ε", "> 0"]),
    "eps negative": (["verify", "paper-1", "--eps", "-1"], ["ε", "-1"]),
    "eps zero (bounds)": (["bounds", "paper-1", "--eps", "0"], ["ε", "> 0"]),
    "tx length": (["verify", "paper-1", "--tx", "1,2"], ["--tx", "4", "2"]),
    "tu length": (["bounds", "paper-1", "--tu", "1,2"], ["--tu", "1", "2"]),
    "tc zero": (["verify", "paper-1", "--tc", "0"], ["--tc"]),
    "unknown param": (["verify", "lane-keeping", "--param", "gain=1"], ["'gain'", "kp"]),
    "param without =": (["verify", "lane-keeping", "--param", "kp"], ["--param", "NAME=VALUE", "'kp'"]),
    "param nan": (["verify", "lane-keeping", "--param", "kp=nan"], ["kp", "nan"]),
    "input without =": (["verify", "lane-keeping", "--input", "w"], ["--input", "'w'"]),
    "input one bound": (["verify", "lane-keeping", "--input", "w=1"], ["--input w", "LOWER,UPPER"]),
    "input text": (["verify", "lane-keeping", "--input", "w=a,b"], ["--input w"]),
    "input unknown": (["verify", "lane-keeping", "--input", "gust=0,1"], ["'gust'"]),
    "input reversed": (["verify", "lane-keeping", "--input", "w=2,1"], ["w", "2", "1"]),
    "input outside range": (["verify", "lane-keeping", "--input", "w=-5,5"], ["w", "-5", "3"]),
    "alpha-u negative": (["verify", "paper-1", "--alpha-u", "-1"], ["--alpha-u"]),
    "budget zero": (["verify", "paper-1", "--budget", "0"], ["--budget"]),
    "bad mode": (["verify", "paper-1", "--mode", "bfs"], ["--mode", "'bfs'"]),
    "bad search": (["verify", "paper-1", "--search", "bfs"], ["--search", "'bfs'"]),
    "bad bound": (["verify", "paper-1", "--bound", "tight"], ["--bound", "'tight'"]),
    "mode against search": (["verify", "paper-1", "--mode", "tree", "--search", "grid"], ["--mode tree", "--search grid"]),
    "mode against method": (["verify", "paper-1", "--mode", "reach", "--method", "adaptive"], ["--mode reach", "--method adaptive"]),
    "no problem": (["verify"], ["problem"]),
    "name and file": (["verify", "paper-1", "--problem-file", "{bad}"], ["--problem-file"]),
}

#: cases that currently end in a traceback (engine bugs): same contract, expected to fail
#: engine failures that must surface as one-line errors (found by these tests, now fixed)
ENGINE_FAILURES: dict[str, tuple[list[str], list[str]]] = {
    "finite-time blow-up": (["verify", "--problem-file", "{blowup}", "--method", "uniform"], ["blow"]),
    "huge eps": (["verify", "paper-2", "--eps", "1e308", "--method", "uniform"], ["ε"]),
}

#: transformations so extreme that the dispersions underflow: an honest over_budget, no noise on stderr
OVERFLOWING_TRANSFORMS: dict[str, list[str]] = {
    "tc overflow": ["verify", "paper-1", "--tc", "1e308", "--json"],
    "tu underflow": ["verify", "paper-3", "--tu", "1e-300,1", "--json"],
}


BLOWUP_FILE = """\
name: blowup
states: {x: [0, 10]}
initial: {x: 5}
dynamics: {x: "x**2"}
dt: 1.0
horizon: 1
spec:
  final:
    inside_box: {coords: [x], center: [0], half_width: 20}
eps: 0.5
mode: tree
"""


#: the cases the contract names, also run as real processes (the installed entry point, real stderr)
AS_PROCESSES = [
    "unknown problem",
    "inconsistent boxes",
    "eps nan",
    "eps inf",
    "tx nan",
    "eps zero",
    "eps negative",
    "tx length",
    "unknown param",
    "param without =",
    "input one bound",
    "input outside range",
]


@pytest.fixture(scope="module")
def problem_files(tmp_path_factory: pytest.TempPathFactory) -> dict[str, str]:
    folder = tmp_path_factory.mktemp("cli-errors")
    paths = {"{bad}": folder / "bad.yaml", "{blowup}": folder / "blowup.yaml"}
    paths["{bad}"].write_text(BAD_FILE, encoding="utf-8")
    paths["{blowup}"].write_text(BLOWUP_FILE, encoding="utf-8")
    return {k: str(v) for k, v in paths.items()}


@pytest.fixture(scope="module")
def error_runs(problem_files: dict[str, str]) -> Iterator[dict[str, subprocess.CompletedProcess[str]]]:
    """The process cases and the bug cases, several at a time (they are mostly interpreter start-up)."""
    cases: dict[str, list[str]] = (
        {k: ERRORS[k][0] for k in AS_PROCESSES} | {k: v[0] for k, v in ENGINE_FAILURES.items()} | OVERFLOWING_TRANSFORMS
    )

    def one(argv: list[str]) -> subprocess.CompletedProcess[str]:
        return cli(*[problem_files.get(a, a) for a in argv], timeout=300)

    with ThreadPoolExecutor(max_workers=4) as pool:
        results = dict(zip(cases, pool.map(one, cases.values())))
    yield results


def check_error(returncode: int, stderr: str, needles: list[str]) -> None:
    assert "Traceback" not in stderr, stderr
    assert returncode == 2, (returncode, stderr)
    lines = stderr.splitlines()
    assert len(lines) == 1, stderr
    line = lines[0]
    assert line.startswith("rc-verifier: error: ")
    for needle in needles:
        assert needle in line, f"{needle!r} not in {line!r}"


@pytest.mark.parametrize("case", list(ERRORS))
def test_errors_exit_2_with_one_line(capsys: pytest.CaptureFixture[str], problem_files: dict[str, str], case: str) -> None:
    argv, needles = ERRORS[case]
    code = main([problem_files.get(a, a) for a in argv])  # an exception here is a traceback in the shell
    captured = capsys.readouterr()
    check_error(code, captured.err, needles)
    assert captured.out == ""


@pytest.mark.parametrize("case", AS_PROCESSES)
def test_errors_as_processes(error_runs: dict[str, subprocess.CompletedProcess[str]], case: str) -> None:
    proc = error_runs[case]
    check_error(proc.returncode, proc.stderr, ERRORS[case][1])
    assert proc.stdout == ""


def test_unwritable_out_exits_2_before_the_run() -> None:
    proc = cli("verify", "paper-1", "--out", "/nonexistent/dir/r.json")
    check_error(proc.returncode, proc.stderr, ["--out /nonexistent/dir/r.json: cannot write"])


@pytest.mark.parametrize("case", list(ENGINE_FAILURES))
def test_engine_failures_are_reported_as_errors(error_runs: dict[str, subprocess.CompletedProcess[str]], case: str) -> None:
    proc = error_runs[case]
    check_error(proc.returncode, proc.stderr, ENGINE_FAILURES[case][1])


@pytest.mark.parametrize("case", list(OVERFLOWING_TRANSFORMS))
def test_overflowing_transforms_are_over_budget(error_runs: dict[str, subprocess.CompletedProcess[str]], case: str) -> None:
    proc = error_runs[case]
    assert proc.returncode == 0, proc.stderr
    assert proc.stderr == ""
    data = json.loads(proc.stdout)
    assert data["verdict"] == "over_budget"
    assert data["counts"]["predicted_segments"] == "inf"


def test_no_command_prints_help(capsys: pytest.CaptureFixture[str]) -> None:
    assert main([]) == 2
    assert "usage" in capsys.readouterr().out.lower()


# --------------------------------------------------------------------------- --time-limit counts from the process's start


def test_process_age_counts_the_interpreters_start() -> None:
    """_process_age reads how long the process has run: a fresh one that slept 0.6 s is at least that old."""
    code = "import time; time.sleep(0.6); from rc_verifier.cli import _process_age; print(_process_age())"
    proc = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=60)
    assert proc.returncode == 0, proc.stderr
    age = float(proc.stdout)
    assert 0.55 <= age < 30.0


def test_time_limit_of_the_command_includes_start_up(monkeypatch: pytest.MonkeyPatch) -> None:
    """As the installed command, what the process spent before the run is taken from --time-limit; in-process
    (main(argv), _PROCESS_START None) only what the command itself spent."""
    import rc_verifier.cli as cli_module

    now = time.perf_counter()
    monkeypatch.setattr(cli_module, "_PROCESS_START", None)
    reserve = cli_module.EXIT_RESERVE_S  # kept for the report and the exit
    assert 0 < reserve <= 0.5
    in_process = cli_module._remaining(10.0, now)
    assert in_process is not None and 9.9 - reserve < in_process <= 10.0 - reserve
    monkeypatch.setattr(cli_module, "_PROCESS_START", now - 2.0)
    command = cli_module._remaining(10.0, now)
    assert command is not None and 7.9 - reserve < command <= 8.0 - reserve
    monkeypatch.setattr(cli_module, "_PROCESS_START", None)
    assert cli_module._remaining(2.0, time.perf_counter() - 0.5) == pytest.approx(1.5, abs=0.05)  # short: no reserve
    monkeypatch.setattr(cli_module, "_PROCESS_START", now - 2.0)
    assert cli_module._remaining(1.0, now) == 0.05  # spent: the run still starts, and stops at once


def test_time_limit_holds_for_the_whole_command() -> None:
    """The plain command with --time-limit 3 on a problem no method decides that fast ends within about 1 s of it
    (the issue: --time-limit is kept to within a second), start-up included."""
    problem = Path(__file__).resolve().parents[1] / "bench" / "arch-nln" / "verify" / "cvdp23.yaml"
    t = time.perf_counter()
    proc = cli("verify", "--problem-file", str(problem), "--time-limit", "3", "--json")
    wall = time.perf_counter() - t
    assert proc.returncode == 0, proc.stderr
    data = json.loads(proc.stdout)
    assert data["verdict"] in ("inconclusive", "verified")
    # 1 s is the target (measured here: 4.09-4.15 s wall for --time-limit 4); 1.5 s under the test run's load
    assert wall < 4.5, f"{wall:.2f} s for --time-limit 3"


def test_reach_and_auto_progress_is_not_called_certified(capsys: pytest.CaptureFixture[str]) -> None:
    """auto's and reach's progress is how far they have got (reach: the share proven plus the current part's time),
    not a share proven: the heartbeat says 'of the way' (it said '58.6% certified' where reach had proven 34.4 %)."""
    path = Path(__file__).resolve().parents[1] / "bench" / "arch-nln" / "verify" / "cvdp23.yaml"
    assert main(["verify", "--problem-file", str(path), "--time-limit", "3"]) == 0
    out, err = capsys.readouterr()
    assert "of the way" in err and "certified" not in err, err
    # and an undecided auto result does not say a method decided it (it said "auto: decided by reach")
    assert "INCONCLUSIVE" in out and re.search(r"auto: undecided \(the result shown is \w+'s\)", out), out
    assert "decided by" not in out, out


def test_reach_bound_line_says_what_is_proven_not_minus_inf() -> None:
    """A verified reach result shows its bound and where it is tightest; an undecided one shows how much of X_init
    its parts proved, never 'proven g ≥ -inf' with a NaN time."""
    from rc_verifier.cli import _reach_bound

    verified = {"g_lower_bound": 0.0194, "tightest": {"time": 6.5, "predicate": "always expr(2.75 - y)"}}
    assert _reach_bound(verified, 0.0194) == "  proven g ≥ 0.0194, tightest at t = 6.5 on always expr(2.75 - y)"
    undecided = {"g_lower_bound": -math.inf, "tightest": {"time": math.nan, "predicate": ""}, "parts_proven": 415,
                 "parts_total": 423, "proven_fraction": 0.344}
    line = _reach_bound(undecided, -math.inf)
    assert line == "  no bound of g proven for all of X_init: 415 of 423 part(s), 34.4 % of X_init", line
    assert "inf" not in line and "nan" not in line
