"""Fixtures and settings shared by the tests.

``session``: an in-process ROS session (``rc_verifier.ros.harness.Session``: its own Context, discovery
OFF, an executor thread) in a DDS domain leased machine-wide, so concurrent test runs never share one;
closed, and the lease released, after the test. Start a node in it with ``harness.start_verifier``.

Hypothesis profiles, chosen by ``HYPOTHESIS_PROFILE`` (``make test`` sets ``ci``), else ``ci`` when the
CI variable is set (CI=true), else ``dev``; ``RC_SOUNDNESS_SEED_RANDOM`` overrides them all:

- ``ci``: derandomised (the examples come from a hash of each test, so a failure repeats on every run and
  every machine), no example database, no deadline (a loaded machine is not a failure), at most
  :data:`CI_MAX_EXAMPLES` examples where a test does not set its own number.
- ``dev``: random examples and the local database (new cases on every run), no deadline.
- ``random``: what ``RC_SOUNDNESS_SEED_RANDOM`` (``make stress``'s soundness sweep) asks for: random even in CI.

A test's own ``@settings(max_examples=..., derandomize=...)`` still wins for the fields it names (the
RC_SOUNDNESS_* and RC_PROPERTY_EXAMPLES variables size and seed those tests as before).
"""

from __future__ import annotations

import os
from collections.abc import Iterator, Mapping

import pytest
from hypothesis import settings

from rc_verifier.ros.harness import Session

#: examples per property test in CI where the test does not say (hypothesis' own default is 100)
CI_MAX_EXAMPLES = 100

settings.register_profile("ci", derandomize=True, database=None, deadline=None, max_examples=CI_MAX_EXAMPLES, print_blob=True)
settings.register_profile("dev", deadline=None)
settings.register_profile("random", derandomize=False, deadline=None)


def hypothesis_profile(env: Mapping[str, str] = os.environ) -> str:
    """The profile this run uses: random if RC_SOUNDNESS_SEED_RANDOM asks, else HYPOTHESIS_PROFILE, else ci/dev by CI."""
    if "RC_SOUNDNESS_SEED_RANDOM" in env:
        return "random"
    named = env.get("HYPOTHESIS_PROFILE", "").strip()
    if named:
        return named
    return "ci" if env.get("CI", "").strip().lower() not in ("", "0", "false", "no") else "dev"


settings.load_profile(hypothesis_profile())


@pytest.fixture
def session() -> Iterator[Session]:
    with Session() as s:
        yield s
