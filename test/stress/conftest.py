"""The stress tests (``make stress``): skipped unless selected with ``-m stress``, so ``make test`` stays fast.

They run longer than the suite's default per-test limit (setup.cfg: 300 s): each stress test gets
:data:`STRESS_TIMEOUT_S` unless it sets its own ``@pytest.mark.timeout``.
"""

from __future__ import annotations

import pytest

#: the limit of one stress test (a flood, 32 signalled shutdowns, a 2,000-example sweep), hang guard only
STRESS_TIMEOUT_S = 3600


def pytest_configure(config: pytest.Config) -> None:
    config.addinivalue_line("markers", "stress: slow load and fault tests, run by `make stress` (pytest -m stress)")


def pytest_collection_modifyitems(config: pytest.Config, items: list[pytest.Item]) -> None:
    stress = [item for item in items if item.get_closest_marker("stress") is not None]
    for item in stress:
        if item.get_closest_marker("timeout") is None:
            item.add_marker(pytest.mark.timeout(STRESS_TIMEOUT_S))
    if "stress" in (config.getoption("markexpr") or ""):
        return
    skip = pytest.mark.skip(reason="stress test: run `make stress` (pytest -m stress test/stress)")
    for item in stress:
        item.add_marker(skip)
