"""make demo's expected verdicts hold in the engine the node runs (a thin shell over it): each step of
scripts/demo.py, replayed with verify() under the node's defaults (auto, the params file's ε), gets the verdict the
demo expects, so a stale expectation fails here and not only in `make demo` (which CI does not run)."""

from __future__ import annotations

import importlib.util
import math
from pathlib import Path

import numpy as np
import pytest

from rc_verifier.core.registry import get_problem
from rc_verifier.core.result import Verdict
from rc_verifier.core.verify import verify

ROOT = Path(__file__).resolve().parents[1]


def _demo():
    spec = importlib.util.spec_from_file_location("rc_verifier_demo_script", ROOT / "scripts" / "demo.py")
    assert spec is not None and spec.loader is not None
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    return module


def _replayed() -> list[tuple[str, tuple[float, float], float, str]]:
    """The demo's steps as the node sees them: gains and bounds persist from one step to the next."""
    gains, bound = (1.0, 1.2), 0.3  # launch_scripts/rc_verifier.params.yaml
    out = []
    for step, new_gains, new_bound, expected in _demo().STEPS:
        if expected == "ERROR":  # rejected before any run: the node keeps the previous inputs
            continue
        gains = new_gains if new_gains is not None else gains
        bound = new_bound if new_bound is not None else bound
        out.append((step, gains, bound, expected))
    for step, pairs, expected in _demo().FOLLOW_STEPS:  # the follow-the-controller run, at the file's bound
        if pairs is None:
            gains = (1.0, 1.2)
        else:
            values = dict(zip(pairs[::2], (float(v) for v in pairs[1::2])))
            gains = (values.get("kp", gains[0]), values.get("kd", gains[1]))
        out.append((step, gains, 0.3, expected))
    return out


@pytest.mark.parametrize("step, gains, bound, expected", _replayed())
def test_each_demo_step_gets_its_expected_verdict(step: str, gains: tuple[float, float], bound: float,
                                                  expected: str) -> None:
    problem = get_problem("lane-keeping").with_params({"kp": gains[0], "kd": gains[1]})
    problem = problem.with_input_box(np.array([-bound]), np.array([bound]))
    result = verify(problem, 0.2, time_limit=30)
    assert result.verdict == Verdict[expected], f"{step}: {result.message}"
    if expected == "VERIFIED":
        assert math.isfinite(result.robustness) and result.robustness > 0
