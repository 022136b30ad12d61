"""Runaway work and memory (issue 11 §2): refused up front, limited in time, never a traceback.

* a horizon of 1e9 is refused in milliseconds, before any allocation (it used to allocate
  K × 1201 floats and end after minutes with an _ArrayMemoryError traceback);
* ``--budget 1e30 --eps 1e-3`` is refused with its predicted time (it used to run without end);
* the uniform search honours ``--time-limit`` inside its loops (overshoot well under a second)
  and says how far it got; memory above the cap is refused;
* a large problem prints its predicted cost before the first integration, and progress lines;
* every exception out of a command is one line on stderr (exit 2 for bad input and memory,
  3 for an internal error, 130 for Ctrl-C).
"""

from __future__ import annotations

import dataclasses
import json
import math
import subprocess
import sys
import time
import tracemalloc
from collections.abc import Callable, Iterator
from contextlib import contextmanager
from pathlib import Path

import numpy as np
import pytest

import rc_verifier.cli as cli
import rc_verifier.core.search as search_module
from rc_verifier.cli import main
from rc_verifier.core import dispersion
from rc_verifier.core.errors import InputError
from rc_verifier.core.problem import Transform
from rc_verifier.core.problem_file import load_problem_file
from rc_verifier.core.registry import get_problem
from rc_verifier.core.verify import prepare, verify

RC_VERIFIER = str(Path(sys.executable).parent / "rc-verifier")
LANE = Path(__file__).resolve().parents[1] / "rc_verifier" / "core" / "problems" / "lane-keeping.yaml"


MiB = 1 << 20
#: what a time-limit test allows past the limit: only an ignored limit fails (promptness is a benchmark figure)
LIMIT_SLACK_S = 10.0


@contextmanager
def peak_allocation() -> Iterator[Callable[[], int]]:
    """The peak of memory allocated inside the block (tracemalloc: Python objects and numpy buffers), in bytes.

    Why: "refused before any allocation" is checked by what was allocated, which load does not change,
    rather than by how long it took.
    """
    tracemalloc.start()
    tracemalloc.reset_peak()
    peak = [0]
    try:
        yield lambda: peak[0]
    finally:
        peak[0] = tracemalloc.get_traced_memory()[1]
        tracemalloc.stop()


def one_error_line(err: str, code: int, expected: int = 2) -> str:
    assert "Traceback" not in err, err
    assert code == expected, (code, err)
    lines = err.strip().splitlines()
    assert len(lines) == 1, err
    return lines[0]


def long_horizon_file(tmp_path: Path, horizon: int) -> str:
    path = tmp_path / f"lane_{horizon}.yaml"
    path.write_text(LANE.read_text(encoding="utf-8").replace("horizon: 3", f"horizon: {horizon}"), encoding="utf-8")
    return str(path)


def chain_file(tmp_path: Path, n: int, m: int) -> str:
    """n coupled stable states, m disturbances: a generated 'large' problem."""
    lines = ["name: chain", "states:"]
    lines += [f"  x{i}: [-2, 2]" for i in range(n)]
    lines += ["initial:"] + [f"  x{i}: [0.0, 0.2]" if i == 0 else f"  x{i}: 0.1" for i in range(n)]
    lines += ["inputs:"] + [f"  u{j}: [-0.01, 0.01]" for j in range(m)]
    lines += ["dynamics:"] + [f"  x{i}: -x{i} + 0.1*x{(i + 1) % n} + u{i % m}" for i in range(n)]
    lines += ["dt: 0.5", "horizon: 4", "spec:", "  always:", "    inside_box: {coords: [x0], center: [0.0], half_width: 1.5}",
              "eps: 0.3", "mode: tree"]
    path = tmp_path / f"chain_{n}_{m}.yaml"
    path.write_text("\n".join(lines) + "\n", encoding="utf-8")
    return str(path)


@pytest.fixture(autouse=True)
def _no_caps_from_the_environment(monkeypatch: pytest.MonkeyPatch) -> None:
    monkeypatch.delenv("RC_VERIFIER_MAX_MEMORY", raising=False)
    monkeypatch.delenv("RC_VERIFIER_MAX_SECONDS", raising=False)


# --------------------------------------------------------------------------- horizon 1e9


@pytest.mark.timeout(60)  # the hang guard: a run over K = 1e9 segments would not end
def test_a_horizon_of_1e9_is_refused_up_front(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    problem_file = long_horizon_file(tmp_path, 10**9)
    code = main(["verify", "--problem-file", problem_file])
    line = one_error_line(capsys.readouterr().err, code)
    assert "horizon K = 1000000000" in line and "smaller horizon" in line, line


@pytest.mark.parametrize("method", ["uniform", "adaptive"])
def test_the_engine_refuses_it_before_any_allocation(method: str) -> None:
    problem = dataclasses.replace(get_problem("lane-keeping"), horizon=10**9)
    with peak_allocation() as peak:
        with pytest.raises(InputError, match="horizon K = 1000000000"):
            verify(problem, method=method)
    assert peak() < 64 * MiB, f"{peak() / MiB:.0f} MiB allocated before the refusal"  # one float per step would be 8 GB


def test_the_work_model_is_closed_form_for_long_horizons(monkeypatch: pytest.MonkeyPatch) -> None:
    """The closed form agrees with the term-by-term sums (to rounding), and K = 1e9 costs no memory."""
    rng = np.random.default_rng(1)
    for name in ("paper-3", "lane-keeping", "paper-1"):
        for horizon in (1, 3, 40):
            p = dataclasses.replace(get_problem(name), horizon=horizon)
            t = Transform.identity(p.n, p.m)
            lax, lau = rng.uniform(-10, 1, 200), rng.uniform(-10, 1, 200)
            for mode in ("tree", "grid"):
                monkeypatch.setattr(dispersion, "EXACT_SUM_HORIZON", 10**9)
                exact = dispersion.log_work(p, t, lax, lau, mode)
                monkeypatch.setattr(dispersion, "EXACT_SUM_HORIZON", 0)
                closed = dispersion.log_work(p, t, lax, lau, mode)
                for a, b in zip(exact, closed):
                    np.testing.assert_allclose(b, a, rtol=1e-12, atol=1e-12)
    monkeypatch.setattr(dispersion, "EXACT_SUM_HORIZON", 256)
    p = dataclasses.replace(get_problem("lane-keeping"), horizon=10**9)
    with peak_allocation() as peak:
        segs, _, _ = dispersion.log_work(p, Transform.identity(p.n, p.m), np.full(1201, -3.0), np.full(1201, -3.0), "grid")
    assert peak() < 16 * MiB, f"{peak() / MiB:.0f} MiB"  # a term per step and candidate would be terabytes
    assert np.all(segs > math.log(1e9))


def test_a_horizon_of_1e9_as_a_real_process_is_one_line(tmp_path: Path) -> None:
    proc = subprocess.run([RC_VERIFIER, "verify", "--problem-file", long_horizon_file(tmp_path, 10**9)],
                          capture_output=True, text=True, timeout=120)
    one_error_line(proc.stderr, proc.returncode)


# --------------------------------------------------------------------------- predicted time


@pytest.mark.timeout(120)  # the hang guard: the 1.57e9 segments themselves would take hours
def test_budget_1e30_at_eps_1e_3_is_refused_with_its_predicted_time(capsys: pytest.CaptureFixture[str]) -> None:
    code = main(["verify", "lane-keeping", "--budget", "1e30", "--eps", "1e-3", "--method", "uniform"])
    line = one_error_line(capsys.readouterr().err, code)
    assert "predicted 1.57e+09 segments" in line and "--time-limit" in line and "3600 s" in line, line


def test_the_time_cap_can_be_raised_and_is_checked(monkeypatch: pytest.MonkeyPatch, capsys: pytest.CaptureFixture[str]) -> None:
    monkeypatch.setenv("RC_VERIFIER_MAX_SECONDS", "soon")
    code = main(["verify", "lane-keeping", "--method", "uniform"])
    assert "RC_VERIFIER_MAX_SECONDS" in one_error_line(capsys.readouterr().err, code)


# --------------------------------------------------------------------------- time limit of the uniform search


def run_json(argv: list[str], capsys: pytest.CaptureFixture[str]) -> tuple[int, dict, str, float]:
    started = time.perf_counter()
    code = main([*argv, "--json"])
    elapsed = time.perf_counter() - started
    captured = capsys.readouterr()
    assert "Traceback" not in captured.err
    return code, json.loads(captured.out) if code == 0 else {}, captured.err, elapsed


@pytest.mark.parametrize(
    "argv",
    [
        ["verify", "lane-keeping", "--budget", "1e30", "--eps", "1e-3", "--method", "uniform"],  # 8192 RK steps per segment: long batches
        ["verify", "paper-3", "--budget", "1e11", "--eps", "0.04", "--search", "grid"],
        ["verify", "paper-3", "--budget", "1e11", "--eps", "0.02", "--search", "tree"],
    ],
    ids=["lane-tree", "paper3-grid", "paper3-tree"],
)
def test_a_uniform_time_limit_of_2_s_stops_the_run(argv: list[str], capsys: pytest.CaptureFixture[str]) -> None:
    """The run is stopped by the limit (its message and work fraction say so), not before it, and not hours later.

    How promptly it stops (within about 1.5 s of the limit on an idle machine) is a figure for the benchmarks: a
    wall-clock bound that tight fails on a loaded machine, so here only an ignored limit fails (these runs take hours).
    """
    run_json([*argv, "--time-limit", "0.3"], capsys)  # warm: the transformation search and the kernel are cached
    code, data, err, elapsed = run_json([*argv, "--time-limit", "2"], capsys)
    assert code == 0, err
    assert data["verdict"] == "inconclusive"
    assert "time limit of" in data["message"] and "of the predicted work done" in data["message"], data["message"]
    assert data["counts"]["work_fraction"] < 1.0
    assert elapsed >= 1.5, elapsed  # it ran up to the limit (load only makes a run slower)
    assert elapsed < 2.0 + LIMIT_SLACK_S, elapsed


def test_a_timed_out_search_is_never_verified() -> None:
    """paper-3 at ε = 0.5 verifies in ~50 ms; stopped at once it must not claim anything."""
    r = verify(get_problem("paper-3"), method="uniform", time_limit=1e-6)
    assert r.verdict.value == "inconclusive"
    assert "time limit" in r.message


def test_a_verified_run_within_its_limit_is_unchanged() -> None:
    free, limited = verify(get_problem("paper-3"), method="uniform"), verify(get_problem("paper-3"), method="uniform", time_limit=60.0)
    assert free.verdict.value == limited.verdict.value == "verified"
    assert free.counts["segments"] == limited.counts["segments"]
    assert free.robustness == limited.robustness


def test_memory_above_the_cap_is_refused(monkeypatch: pytest.MonkeyPatch, capsys: pytest.CaptureFixture[str]) -> None:
    monkeypatch.setenv("RC_VERIFIER_MAX_MEMORY", "8K")  # paper-3 at ε = 0.1 plans ≈ 3.9 MB (9,330 segments)
    code = main(["verify", "paper-3", "--eps", "0.1", "--budget", "1e9", "--time-limit", "5", "--method", "uniform"])
    line = one_error_line(capsys.readouterr().err, code)
    assert "at its peak" in line and "RC_VERIFIER_MAX_MEMORY" in line, line
    monkeypatch.setenv("RC_VERIFIER_MAX_MEMORY", "lots")
    code = main(["verify", "paper-3"])
    assert "RC_VERIFIER_MAX_MEMORY" in one_error_line(capsys.readouterr().err, code)


def test_a_grid_level_of_billions_of_nodes_is_refused_by_memory(
    monkeypatch: pytest.MonkeyPatch, capsys: pytest.CaptureFixture[str]
) -> None:
    """paper-3 at ε = 0.02 in the grid: 9.7e7 nodes at depth 4, their states and merge copies ≈ 25 GB."""
    monkeypatch.setenv("RC_VERIFIER_MAX_MEMORY", "4G")
    code = main(["verify", "paper-3", "--budget", "1e12", "--eps", "0.02", "--search", "grid", "--time-limit", "5"])
    line = one_error_line(capsys.readouterr().err, code)
    assert "at its peak" in line


# --------------------------------------------------------------------------- progress and predicted cost


def test_a_large_problem_prints_its_predicted_cost_before_the_first_integration(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch, capsys: pytest.CaptureFixture[str]
) -> None:
    real = search_module.integrate_segments
    calls = []

    def marked(*args, **kwargs):
        if calls:  # the order is proven at the first integration: stop there, as Ctrl-C would (no time bound)
            raise KeyboardInterrupt
        print("rc-verifier: FIRST INTEGRATION", file=sys.stderr, flush=True)
        calls.append(1)
        return real(*args, **kwargs)

    monkeypatch.setattr(search_module, "integrate_segments", marked)
    started = time.perf_counter()
    code = main(["verify", "--problem-file", chain_file(tmp_path, 24, 6), "--eps", "0.01", "--budget", "1e15", "--time-limit", "60",
                 "--method", "uniform"])
    elapsed = time.perf_counter() - started
    err = capsys.readouterr().err
    assert code in (0, 130), err  # 130: interrupted after the first integration
    lines = err.splitlines()
    assert calls, "the search never integrated"
    plan = next(i for i, line in enumerate(lines) if line.startswith("rc-verifier: predicted "))
    first = lines.index("rc-verifier: FIRST INTEGRATION")
    assert plan < first, err
    assert "RK steps" in lines[plan] and "peak memory" in lines[plan], lines[plan]
    # a line at least every few seconds: one per 2 s (the heartbeat) or per progress call
    assert len(lines) >= 1 + elapsed // 3, err


def test_the_heartbeat_prints_within_a_second_while_nothing_reports(capsys: pytest.CaptureFixture[str]) -> None:
    progress = cli._Progress()
    progress.stage_first = 1.0  # what the command sets for a large problem
    with progress:
        progress.notice("stage", "bounding the dynamics (200 states, 40 inputs)")
        time.sleep(1.4)
    err = capsys.readouterr().err
    assert "rc-verifier: bounding the dynamics (200 states, 40 inputs) (1 s)" in err, err


def test_the_transformation_search_is_capped_for_many_dimensions(tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    """30 states and 6 inputs: at most the capped number of objective evaluations (was 5 × 150·36 per bound)."""
    from rc_verifier.core import transform_search

    counted: list[int] = []
    real = transform_search.Objective.values

    def counting(self, z, smooth, stats=None):
        counted.append(len(z))
        return real(self, z, smooth, stats)

    monkeypatch.setattr(transform_search.Objective, "values", counting)
    monkeypatch.setenv("RC_VERIFIER_TRANSFORM_CACHE", "0")
    dispersion._TRANSFORM_CACHE.clear()
    prepare(load_problem_file(chain_file(tmp_path, 30, 6)), 0.3, "tree", "auto", "paper")
    dims = 36
    cap = transform_search.SEARCH_WORK / (dims * dims + transform_search.THETAS_COARSE.size * dims)
    assert 0 < sum(counted) < cap + 2 * dims + 8, sum(counted)


# --------------------------------------------------------------------------- no traceback, ever


@pytest.mark.parametrize(
    "exc, code, needle",
    [
        (RuntimeError("boom\nsecond line"), 3, "rc-verifier: internal error in verify: RuntimeError: boom second line (please report)"),
        (RecursionError("maximum recursion depth exceeded"), 3, "internal error in verify: RecursionError"),
        (MemoryError("Unable to allocate 7.45 GiB"), 2, "rc-verifier: error: out of memory in verify: Unable to allocate 7.45 GiB"),
        (KeyboardInterrupt(), 130, "rc-verifier: interrupted"),
    ],
    ids=["bug", "recursion", "memory", "ctrl-c"],
)
def test_every_exception_is_one_line(
    exc: BaseException, code: int, needle: str, monkeypatch: pytest.MonkeyPatch, capsys: pytest.CaptureFixture[str]
) -> None:
    import rc_verifier.core.verify as verify_module

    def broken(*args, **kwargs):
        raise exc

    monkeypatch.setattr(verify_module, "verify", broken)
    got = main(["verify", "paper-1"])
    captured = capsys.readouterr()
    line = one_error_line(captured.err, got, code)
    assert needle in line, line
    assert captured.out == ""


def test_the_exit_statuses_are_documented(capsys: pytest.CaptureFixture[str]) -> None:
    main([])
    out = capsys.readouterr().out
    for needle in ("exit status:", "internal error", "130", "RC_VERIFIER_MAX_MEMORY", "RC_VERIFIER_MAX_SECONDS"):
        assert needle in out, needle


def test_sample_grids_over_more_than_32_axes() -> None:
    """np.meshgrid refuses more than 32 arrays: a 40-state problem ended in an internal error."""
    from rc_verifier.core.problem import Box
    from rc_verifier.core.sampling import grid

    box = Box(np.zeros(40), np.concatenate([[1.0, 2.0], np.zeros(38)]))
    points = grid(box, [2, 3] + [1] * 38)
    assert points.shape == (40, 6)
    np.testing.assert_array_equal(points[0], [0.25, 0.25, 0.25, 0.75, 0.75, 0.75])  # first axis slowest
    np.testing.assert_allclose(points[1], [1 / 3, 1.0, 5 / 3] * 2)


def test_a_cold_transformation_search_honours_the_time_limit(monkeypatch: pytest.MonkeyPatch) -> None:
    """The search for T stops at the deadline, and its cut-short T is not remembered.

    The batched search takes 5–40 ms on paper-3; each batch is slowed to 20 ms here so that it outlasts the limit, as the
    search of a large problem does (a second or more).
    """
    from rc_verifier.core import transform_search

    monkeypatch.setenv("RC_VERIFIER_TRANSFORM_CACHE", "0")
    problem = get_problem("paper-3")
    verify(problem, 0.5, method="uniform")  # warm everything else (constants, imports)
    real = transform_search.Objective.values
    monkeypatch.setattr(transform_search.Objective, "values", lambda self, *a, **k: (time.sleep(0.02), real(self, *a, **k))[1])
    dispersion._TRANSFORM_CACHE.clear()
    dispersion._PLAN_CACHE.clear()
    started = time.perf_counter()
    r = verify(problem, 0.02, search="tree", budget=1e11, time_limit=0.05)
    assert time.perf_counter() - started < 0.05 + LIMIT_SLACK_S
    # stopped inside the preparation (the search for T), by the deadline: the event that the limit was honoured there
    assert r.verdict.value == "inconclusive" and "while preparing" in r.message, r.message
    assert not dispersion._TRANSFORM_CACHE
