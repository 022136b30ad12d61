"""The soundness sweep at scale (``make stress``): the random-linear-system property with 2,000 random examples.

``make test`` runs the same property at 200 derandomised examples (repeatable in CI); here the seed is
random, so every ``make stress`` explores new systems. It runs in a subprocess so the environment
variables that size the sweep reach the module before hypothesis reads them.
"""

from __future__ import annotations

import os
import subprocess
import sys
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[2]


@pytest.mark.stress
def test_soundness_sweep_against_exact_reachability() -> None:
    env = dict(os.environ, RC_SOUNDNESS_EXAMPLES=os.environ.get("RC_SOUNDNESS_EXAMPLES", "2000"), RC_SOUNDNESS_SEED_RANDOM="1")
    proc = subprocess.run(
        [sys.executable, "-m", "pytest", "-q", "-p", "no:cacheprovider", str(ROOT / "test" / "test_reliability_soundness.py"),
         "-k", "never_wrongly_verified", "--timeout", "0"],  # the 2,000 examples run past 300 s; this test's own limit guards
        env=env, cwd=ROOT, capture_output=True, text=True, timeout=3600,
    )
    print(proc.stdout[-2000:])
    assert proc.returncode == 0, proc.stdout[-4000:] + proc.stderr[-2000:]
