"""The falsification probe: which candidates it re-simulates, and the robot models' −1 % violations (issue 13 §3)."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from bench.reach import scaled
from rc_verifier.core import falsify, reference
from rc_verifier.core.falsify import Scorer, confirm, probe
from rc_verifier.core.problem_file import load_problem_file

MODELS = Path(__file__).resolve().parents[1] / "bench" / "models"


def _counting(monkeypatch: pytest.MonkeyPatch) -> list[int]:
    calls: list[int] = []
    real = reference.witness

    def counted(*args, **kwargs):  # type: ignore[no-untyped-def]
        calls.append(1)
        return real(*args, **kwargs)

    monkeypatch.setattr(reference, "witness", counted)
    return calls


def _elite(problem, g: np.ndarray) -> tuple[np.ndarray, np.ndarray]:  # type: ignore[no-untyped-def]
    rng = np.random.default_rng(3)
    return rng.random((problem.n + problem.horizon * problem.m, g.size)), g


def test_positive_candidates_are_capped_and_negative_ones_all_tried(monkeypatch: pytest.MonkeyPatch) -> None:
    problem = load_problem_file(MODELS / "cartpole.yaml")  # bound 1.1 x the worst simulated: no candidate is genuine
    scorer = Scorer(problem, falsify.steps_for(problem))

    def decode(z: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        x0 = problem.initial_box.lower[:, None] + problem.initial_box.widths[:, None] * z[: problem.n]
        u = problem.input_box.lower[None, :, None] + problem.input_box.widths[None, :, None] * z[problem.n:].reshape(
            problem.horizon, problem.m, z.shape[1])
        return x0, u

    # sixteen candidates all sampled just above 0 (a spec of scale 0.05): the old rule tried all sixteen
    z, g = _elite(problem, np.linspace(1e-4, 4e-3, 16))
    calls = _counting(monkeypatch)
    assert confirm(problem, scorer, decode, z, g, set(), positive_tries=2) is None
    assert len(calls) == 2
    calls.clear()
    assert confirm(problem, scorer, decode, z, g, set()) is None  # region's probe: no cap, as before
    assert len(calls) == 16
    # candidates sampled below 0 are all tried, whatever the cap (here none is genuine: the sampled g is made up)
    calls.clear()
    z, g = _elite(problem, np.concatenate([np.linspace(-3e-3, -1e-3, 5), np.linspace(1e-4, 4e-3, 11)]))
    assert confirm(problem, scorer, decode, z, g, set(), positive_tries=2) is None
    assert len(calls) == 5 + 2


@pytest.mark.parametrize("stem", ["cartpole", "quadrotor_planar", "quadrotor12"])
def test_a_one_percent_violation_of_each_robot_model_is_falsified_with_a_genuine_witness(stem: str) -> None:
    problem = scaled(MODELS / f"{stem}.yaml", 0.99)  # bound 0.99 x the worst deviation found by simulation
    found = probe(problem, time_limit=10.0, seed=0)
    assert found.witness is not None, found.message
    w = found.witness
    assert w.genuine and w.g < 0
    # the witness is the model's own trajectory: it starts in X_init and its inputs lie in U
    x0, u = w.initial_state, w.input_sequence
    assert np.all(x0 >= problem.initial_box.lower) and np.all(x0 <= problem.initial_box.upper)
    assert u.shape == (problem.horizon, problem.m)
    assert np.all(u >= problem.input_box.lower) and np.all(u <= problem.input_box.upper)
    np.testing.assert_array_equal(w.states[0], x0)


@pytest.mark.parametrize("stem", ["cartpole", "quadrotor_planar"])
def test_patience_ends_a_converged_probe_and_keeps_its_witnesses(stem: str) -> None:
    """patience = 3: on the +10 % (safe) model the probe stops once its least g stops falling, long before its
    10 s; on the −1 % one it still gives the witness (auto's probes before reach use it, core/auto.py)."""
    safe = probe(scaled(MODELS / f"{stem}.yaml", 1.1), time_limit=10.0, seed=2, patience=3)
    assert safe.witness is None and safe.converged and "converged" in safe.message, safe.message
    assert safe.wall_time < 5.0 and safe.rounds >= 4, (safe.wall_time, safe.rounds)
    # without patience the same probe runs to its limit
    full = probe(scaled(MODELS / f"{stem}.yaml", 1.1), time_limit=1.0, seed=2)
    assert not full.converged and full.wall_time >= 1.0
    unsafe = probe(scaled(MODELS / f"{stem}.yaml", 0.99), time_limit=10.0, seed=2, patience=3)
    assert unsafe.witness is not None and unsafe.witness.genuine and not unsafe.converged, unsafe.message
