"""Fixtures shared by the node tests (test_node*.py, test_reliability_*.py).

``session``: an in-process ROS session (``rc_verifier.ros.harness.Session``: its own Context, discovery
OFF, an executor thread) in a DDS domain leased machine-wide, so concurrent test runs never share one;
closed, and the lease released, after the test. Start a node in it with ``harness.start_verifier``.
"""

from __future__ import annotations

from collections.abc import Iterator

import pytest

from rc_verifier.ros.harness import Session


@pytest.fixture
def session() -> Iterator[Session]:
    with Session() as s:
        yield s
