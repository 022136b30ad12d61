"""Stress soundness of the reach method: a million simulated trajectories never leave its enclosures.

Run with `make stress` (pytest -m stress test/stress); the fast version is test/test_reach.py (b).
"""

from __future__ import annotations

import sys
from pathlib import Path

import pytest

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))
import test_reach


@pytest.mark.stress
@pytest.mark.parametrize("name", sorted(test_reach.NONLINEAR))
def test_million_trajectories_never_leave(name: str) -> None:
    for chunk in range(10):  # 10 × 10⁵ (memory stays small); each chunk draws fresh samples
        test_reach.test_nonlinear_simulated_trajectories_never_leave(name, samples=100_000, seed=100 + chunk)
