"""The adaptive search's compiled (x, S) integration against its numpy reference (core/compiled.py, adaptive/sensitivity.py).

The kernel must give what the numpy path gives, to rounding, for everything the local bound reads
(end states and sensitivities, error estimates, the per-step samples), and so the same verdicts and
bounds. Kernels are compiled into the user's cache directory, as the engine does: only the first
run on a machine pays the compiles (3–8 s per problem).
"""

from __future__ import annotations

import dataclasses
from dataclasses import fields
from pathlib import Path

import numpy as np
import pytest

from rc_verifier.core import compiled
from rc_verifier.core.adaptive import sensitivity
from rc_verifier.core.adaptive.cells import Cells, split
from rc_verifier.core.adaptive.search import AdaptiveSearch, verify_adaptive
from rc_verifier.core.problem import Problem
from rc_verifier.core.problem_file import load_problem_file, problem_from_config
from rc_verifier.core.registry import get_problem

pytestmark = pytest.mark.skipif(not compiled.available(), reason="numba is not installed")

MODELS = Path(__file__).resolve().parents[1] / "bench" / "models"

#: relative agreement (normwise per field) of states, sensitivities and samples
RTOL = 1e-12
#: error estimates are sums of local estimates that cancel to roundoff: agreement relative to the state scale
ERR_ATOL = 1e-15


def pendulum(half_width: float = 0.3) -> Problem:
    """A damped pendulum with a tanh-saturated PD and a torque disturbance, 2 segments: small, nonlinear, splits."""
    return problem_from_config({
        "name": "pendulum_test",
        "states": {"th": [-2, 2], "om": [-4, 4]},
        "initial": {"th": [-0.1, 0.1], "om": [-0.1, 0.1]},
        "inputs": {"w": [-0.2, 0.2]},
        "params": {"c": 0.5},
        "dynamics": {"th": "om", "om": "-sin(th) - c*om + tanh(-2*th - om) + w"},
        "dt": 0.5, "horizon": 2, "eps": 0.05,
        "spec": {"always": {"inside_box": {"coords": ["th"], "center": [0.0], "half_width": [half_width]}}},
    }, "test")


def _problem(name: str) -> Problem:
    if name == "pendulum":
        return pendulum()
    if name.endswith(".yaml"):
        return dataclasses.replace(load_problem_file(MODELS / name), horizon=2)
    return get_problem(name)


def _cells(search: AdaptiveSearch, rounds: int, seed: int = 0) -> Cells:
    """The root split ``rounds`` times along random dimensions (3**rounds cells)."""
    cells, rng = search.root, np.random.default_rng(seed)
    for _ in range(rounds):
        cells, _ = split(cells, rng.integers(0, search.sim.P, len(cells)), search.sim.n, search.sim.m)
    return cells


def _close(name: str, a: np.ndarray, b: np.ndarray, scale: float) -> None:
    assert np.array_equal(np.isfinite(a), np.isfinite(b)), name
    fin = np.isfinite(a)
    if name in ("err_end", "err_max"):
        assert np.all(np.abs(a[fin] - b[fin]) <= ERR_ATOL * scale + 1e-6 * np.abs(a[fin])), name
    else:
        top = float(np.max(np.abs(a[fin]), initial=0.0))
        assert np.all(np.abs(a[fin] - b[fin]) <= RTOL * max(top, 1e-300)), name


@pytest.mark.parametrize("name", ["pendulum", "quadrotor_planar.yaml", "cartpole.yaml", "paper-4", "paper-2"])
def test_kernel_gives_what_numpy_gives(name: str, monkeypatch: pytest.MonkeyPatch) -> None:
    """Every field the search reads, cell by cell, after re-simulating 27 split cells both ways."""
    monkeypatch.setenv(compiled.KERNEL_ENV, "numpy")
    problem = _problem(name)
    with np.errstate(all="ignore"):
        search = AdaptiveSearch(problem, problem.default_eps or 0.05)
        sim = search.sim
        assert not sim.linear
        cells = _cells(search, 3)
        start = np.zeros(len(cells), dtype=np.int64)
        ref, got = cells.take(np.arange(len(cells))), cells.take(np.arange(len(cells)))
        sim.use_kernel("numpy")
        sim.simulate(ref, start)
        sim.use_kernel("numba")
        sim.simulate(got, start)
    assert set(sim.paths[-problem.horizon:]) == {"numba"}, compiled.ERRORS[-1:]
    scale = float(np.max(np.abs(ref.node_states)))
    for f in fields(Cells):
        _close(f.name, getattr(ref, f.name), getattr(got, f.name), scale)
    # the samples between the ends matter: the hull is wider than the end states' range somewhere
    assert np.any(ref.linear_hull_hi[:, 0] > np.maximum(ref.node_states[:, 0], ref.node_states[:, 1]) + 1e-9)


def test_re_simulating_from_a_later_segment(monkeypatch: pytest.MonkeyPatch) -> None:
    """Children of an input split keep their prefix: the kernel continues from stored states and sensitivities."""
    monkeypatch.setenv(compiled.KERNEL_ENV, "numpy")
    with np.errstate(all="ignore"):
        search = AdaptiveSearch(pendulum(), 0.05)
        sim = search.sim
        dim = np.full(1, sim.n + sim.m)  # the input of segment 1
        children, start = split(search.root, dim, sim.n, sim.m)
        assert np.all(start == 1)
        ref, got = children.take(np.arange(3)), children.take(np.arange(3))
        sim.use_kernel("numpy")
        sim.simulate(ref, start)
        sim.use_kernel("numba")
        sim.simulate(got, start)
    assert sim.paths[-1] == "numba"
    for f in fields(Cells):
        _close(f.name, getattr(ref, f.name), getattr(got, f.name), 1.0)


@pytest.mark.parametrize("name", ["pendulum", "paper-4", "paper-2"])
def test_verdicts_and_bounds_agree(name: str, monkeypatch: pytest.MonkeyPatch) -> None:
    """Whole runs: the same verdict, cells and proven lower bound of g on either integrator."""
    problem = _problem(name)
    eps = problem.default_eps or 0.05
    out = {}
    for mode in ("numpy", "numba"):
        monkeypatch.setenv(compiled.KERNEL_ENV, mode)
        out[mode] = verify_adaptive(problem, eps, time_limit=60.0)
    a, b = out["numpy"], out["numba"]
    assert a.verdict == b.verdict
    ca, cb = a.certificate, b.certificate
    assert (ca.cells_certified, ca.cells_at_floor, ca.cells_open) == (cb.cells_certified, cb.cells_at_floor, cb.cells_open)
    assert abs(float(ca.g_lower_bound) - float(cb.g_lower_bound)) <= 1e-9 * max(1.0, abs(float(ca.g_lower_bound)))
    if name == "pendulum":
        assert a.verdict.value == "verified" and ca.cells_certified > 1  # a run that splits, not one cell


def test_numpy_when_asked_and_when_the_kernel_cannot_be_built(monkeypatch: pytest.MonkeyPatch) -> None:
    """RC_VERIFIER_KERNEL=numpy, a short auto run, and a generator failure all stay on numpy (the run still works)."""
    problem = pendulum()
    assert sensitivity.preload(problem)  # compiled (or loaded) in this process, then forgotten as preloaded
    monkeypatch.setattr(sensitivity, "_PRELOADED", set())
    with np.errstate(all="ignore"):
        monkeypatch.setenv(compiled.KERNEL_ENV, "numpy")
        assert set(AdaptiveSearch(problem, 0.05).sim.paths) == {"numpy"}
        monkeypatch.setenv(compiled.KERNEL_ENV, "auto")
        monkeypatch.setattr(sensitivity, "_NUMPY_SECONDS", [0.0])  # nothing spent on numpy yet: a kernel does not pay
        assert set(AdaptiveSearch(problem, 0.05).sim.paths) == {"numpy"}
        monkeypatch.setattr(sensitivity, "_NUMPY_SECONDS", [1e9])  # long runs behind us, numba imported: the kernel is used
        assert "numba" in AdaptiveSearch(problem, 0.05).sim.paths

        def broken(*_args: object) -> str:
            raise ValueError("not printable")

        monkeypatch.setenv(compiled.KERNEL_ENV, "numba")
        monkeypatch.setattr(compiled, "augmented_kernel_source", broken)
        search = AdaptiveSearch(problem, 0.05)
    assert set(search.sim.paths) == {"numpy"}
    assert "not printable" in compiled.ERRORS[-1]


def test_preload_makes_auto_use_the_kernel_from_the_first_batch(monkeypatch: pytest.MonkeyPatch) -> None:
    """A long-lived process (the node's worker) readies the kernel; its first run then needs no numpy time first."""
    monkeypatch.setenv(compiled.KERNEL_ENV, "auto")
    monkeypatch.setattr(sensitivity, "_NUMPY_SECONDS", [0.0])
    monkeypatch.setattr(sensitivity, "_PRELOADED", set())
    with np.errstate(all="ignore"):
        assert set(AdaptiveSearch(pendulum(), 0.05).sim.paths) == {"numpy"}
        assert sensitivity.preload(pendulum())
        assert set(AdaptiveSearch(pendulum(), 0.05).sim.paths) == {"numba"}
        assert set(AdaptiveSearch(pendulum(0.25), 0.05).sim.paths) == {"numpy"}  # another spec: another kernel, not readied
