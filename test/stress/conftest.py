"""The stress tests (``make stress``): skipped unless selected with ``-m stress``, so ``make test`` stays fast."""

from __future__ import annotations

import pytest


def pytest_configure(config: pytest.Config) -> None:
    config.addinivalue_line("markers", "stress: slow load and fault tests, run by `make stress` (pytest -m stress)")


def pytest_collection_modifyitems(config: pytest.Config, items: list[pytest.Item]) -> None:
    if "stress" in (config.getoption("markexpr") or ""):
        return
    skip = pytest.mark.skip(reason="stress test: run `make stress` (pytest -m stress test/stress)")
    for item in items:
        if item.get_closest_marker("stress") is not None:
            item.add_marker(skip)
