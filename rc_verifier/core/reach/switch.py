"""When a process moves from reach's uncompiled code to numba machine code: one policy for its two compiled
pieces, the step (stepjit.py) and the interval interpreter (jit.py).

Policy (``RC_VERIFIER_KERNEL``, as for the DP5 kernel): ``numpy`` never; ``numba`` from the first call (compiling
it if needed); ``auto`` once this process's uncompiled work has cost about what getting the machine code costs.
With the machine code in numba's disk cache that is the load (``warm_load_s``, plus numba's import where nothing
has imported it yet); without it, after ``cold_after_s`` seconds a separate process compiles it into the cache
while this one goes on uncompiled, and it is loaded from there. The results are the same either way; only the
time differs. Loading cannot be interrupted, so it is not started when it would end past ``deadline`` (the end of
the current run, set by the caller; None: no limit): it is asked again on the next call.
"""

from __future__ import annotations

import importlib.util
import os
import subprocess
import sys
import time
from collections.abc import Callable
from pathlib import Path
from typing import Any

from .. import compiled

_PACKAGE_ROOT = Path(__file__).resolve().parents[3]


def pythonpath() -> str:
    """This package's root first, so a compiling process imports the same rc_verifier as this one."""
    rest = os.environ.get("PYTHONPATH")
    return str(_PACKAGE_ROOT) + (os.pathsep + rest if rest else "")


class CompileSwitch:
    """Process-wide: whether the compiled code should be used yet, and the code once loaded (``fn``).

    ``load`` loads (or compiles) it and returns it, or None when it cannot (the subclasses pass lambdas that look the
    module's function up at call time, so a test can replace it); ``cached`` says whether its machine code
    is in the disk cache; ``worker`` is the ``python -c`` program that compiles it into the cache (exit status 0 on
    success); ``errors`` collects why it could not be had (the uncompiled code then keeps running).
    """

    def __init__(self, load: Callable[[], Callable[..., Any] | None], cached: Callable[[], bool], worker: str,
                 warm_load_s: float, numba_import_s: float, cold_after_s: float, errors: list[str]) -> None:
        self._load_fn, self._cached, self._program = load, cached, worker
        self.warm_load_s, self.numba_import_s, self.cold_after_s = warm_load_s, numba_import_s, cold_after_s
        self.errors = errors
        self.spent = 0.0  # seconds of uncompiled work in this process (the callers add to it)
        self.fn: Callable[..., Any] | None = None
        self.off = False  # decided: uncompiled for the rest of the process
        self.deadline: float | None = None  # time.monotonic() by which the current run must end
        self._next = 0.0  # spent-time at which to reconsider (keeps the check off the hot path)
        self._worker: Any = None  # the compiling process (auto, cold)

    def reset(self) -> None:
        """Forget the decision (tests; a changed environment variable)."""
        self.spent, self.fn, self.off, self.deadline, self._next, self._worker = 0.0, None, False, None, 0.0, None

    def consider(self) -> Callable[..., Any] | None:
        """The compiled code if it is time to use it (loading it now if so), else None; cheap when called again."""
        if self.fn is not None:
            return self.fn
        if self.off or self.spent < self._next:
            return None
        try:
            choice = compiled.kernel_choice()
        except ValueError:
            choice = "auto"  # the engine reports a bad value; the switch just keeps its default
        # numba is not imported here (≈0.3 s): a run that never switches must not pay for it
        if choice == "numpy" or importlib.util.find_spec("numba") is None:
            self.off = True
            return None
        if choice == "numba":
            return self.load()
        if self._cached():
            cost = self.warm_load_s + (0.0 if "numba" in sys.modules else self.numba_import_s)
            if self.deadline is not None and time.monotonic() + 2 * cost > self.deadline:
                return None  # not now: asked again on the next call (a later run may load it)
            if self.spent >= cost:
                return self.load()
            self._next = cost
            return None
        if self.spent < self.cold_after_s:
            self._next = self.cold_after_s
            return None
        self._compile_elsewhere()
        return None

    def load(self) -> Callable[..., Any] | None:
        """Load it now (compiling it if it is not cached); None if that fails, and the switch is then off."""
        self.fn = self._load_fn()
        if self.fn is None:
            self.off = True
        return self.fn

    def _compile_elsewhere(self) -> None:
        """Start (once) a process that compiles into the disk cache; poll it later."""
        self._next = self.spent + 0.05
        if self._worker is None:
            try:
                self._worker = subprocess.Popen(
                    [sys.executable, "-c", self._program],
                    stdin=subprocess.DEVNULL, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL,
                    env={**os.environ, "PYTHONPATH": pythonpath()})
            except Exception as exc:  # cannot start a process here: stay uncompiled
                self.errors.append(f"compile process: {type(exc).__name__}: {exc}")
                self.off = True
            return
        code = self._worker.poll()
        if code is None:
            return
        self._worker = None
        if code != 0 or not self._cached():
            self.errors.append(f"compile process: exit status {code}")
            self.off = True
            return
        self._next = 0.0  # cached now: loaded by the next consider() once the warm cost is recovered
