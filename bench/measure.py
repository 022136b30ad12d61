"""Measuring one run: peak RSS per row, and what the search really integrated.

Peak RSS is the kernel's high-water mark VmHWM, reset before every row by writing 5 to
/proc/self/clear_refs (Linux ≥ 4.0). Each row therefore gets its own peak, in the same
process as the rows it is compared with. Where that is impossible the fallback is
getrusage's ru_maxrss, which is the peak of the whole process so far; ``RSS_SOURCE`` says
which one was used.

The engine's counts cover only the last search pass: verify() may run the search again with
finer steps. ``Meter`` therefore wraps ``integrate_segments`` as the search module sees it,
and counts every column, column-step and second spent in it, over all passes. It can also
swap in another implementation, which is how the end-to-end before/after of the buffer rewrite is run.
"""

from __future__ import annotations

import os
import resource
import time
from collections.abc import Callable
from pathlib import Path
from types import TracebackType
from typing import Any

import numpy as np

from rc_verifier.core import search as search_module

_CLEAR_REFS = Path("/proc/self/clear_refs")
_STATUS = Path("/proc/self/status")


def _can_reset() -> bool:
    try:
        _CLEAR_REFS.write_text("5")
        return "VmHWM" in _STATUS.read_text()
    except OSError:
        return False


RESETTABLE = _can_reset()
RSS_SOURCE = (
    "VmHWM from /proc/self/status, reset per row via /proc/self/clear_refs (peak resident set of this process during the row)"
    if RESETTABLE
    else "resource.getrusage(RUSAGE_SELF).ru_maxrss (peak of the whole process so far; not per row)"
)


def reset_peak() -> None:
    """Start a new peak-RSS window (no-op where only ru_maxrss is available)."""
    if RESETTABLE:
        _CLEAR_REFS.write_text("5")


def peak_rss_mb() -> float:
    """Peak resident set since the last reset_peak(), in MiB."""
    if RESETTABLE:
        for line in _STATUS.read_text().splitlines():
            if line.startswith("VmHWM:"):
                return int(line.split()[1]) / 1024.0
    return resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024.0


class Meter:
    """Context manager: counts the search's integrate_segments calls (and optionally replaces it)."""

    def __init__(self, impl: Callable[..., Any] | None = None) -> None:
        self.impl = impl
        self.columns = 0
        self.column_steps = 0
        self.seconds = 0.0
        self.calls = 0
        self._saved: Callable[..., Any] | None = None

    def __enter__(self) -> Meter:
        self._saved = search_module.integrate_segments
        inner = self.impl or self._saved

        def counted(f: Any, x0: np.ndarray, u: np.ndarray, dt: float, steps: int, *args: Any, **kwargs: Any) -> Any:
            started = time.perf_counter()
            try:
                return inner(f, x0, u, dt, steps, *args, **kwargs)
            finally:
                self.seconds += time.perf_counter() - started
                self.calls += 1
                self.columns += int(x0.shape[1])
                self.column_steps += int(x0.shape[1]) * int(steps)

        search_module.integrate_segments = counted  # type: ignore[assignment]
        return self

    def __exit__(self, kind: type[BaseException] | None, exc: BaseException | None, tb: TracebackType | None) -> None:
        search_module.integrate_segments = self._saved  # type: ignore[assignment]


def spread(values: list[float]) -> dict[str, float]:
    """Median, min and max of repeated measurements (how every headline figure is reported)."""
    a = np.asarray([v for v in values if v is not None and np.isfinite(v)], dtype=float)
    if a.size == 0:
        return {"median": float("nan"), "min": float("nan"), "max": float("nan"), "n": 0}
    return {"median": float(np.median(a)), "min": float(a.min()), "max": float(a.max()), "n": int(a.size)}


def fmt_spread(s: dict[str, float], scale: float = 1.0, digits: int = 3, unit: str = "") -> str:
    """'median [min–max] unit (n runs)'."""
    if not s.get("n"):
        return "-"
    med, lo, hi = (s[k] * scale for k in ("median", "min", "max"))
    return f"{med:.{digits}g} [{lo:.{digits}g}–{hi:.{digits}g}]{unit} (n={s['n']})"


def load_average() -> str:
    """The machine's load average, printed beside every block: the figures move with it."""
    try:
        one, five, fifteen = os.getloadavg()
    except OSError:
        return "load average unavailable"
    return f"load average {one:.2f} / {five:.2f} / {fifteen:.2f} (1 / 5 / 15 min, {os.cpu_count()} CPUs)"
