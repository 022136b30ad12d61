"""reach/switch.py, the one policy of reach's two compiled pieces: auto loads warm machine code only once the
uncompiled work has cost what loading costs, compiles cold code in a separate process (this package first on its
path) and loads it from the cache afterwards, and a failed compile turns the switch off with the reason kept."""

from __future__ import annotations

import time
from pathlib import Path

import pytest

from rc_verifier.core import compiled
from rc_verifier.core.reach import jit, stepjit
from rc_verifier.core.reach.switch import CompileSwitch

ROOT = str(Path(__file__).resolve().parents[1])


class _Fake:
    def __init__(self) -> None:
        self.cached = False
        self.loads = 0

    def load(self):
        self.loads += 1
        return lambda: "compiled"


def _switch(fake: _Fake, worker: str, errors: list[str]) -> CompileSwitch:
    return CompileSwitch(fake.load, lambda: fake.cached, worker, warm_load_s=0.2, numba_import_s=0.0,
                         cold_after_s=0.5, errors=errors)


def _wait(switch: CompileSwitch) -> None:
    for _ in range(400):  # ≤ 20 s: the worker is a bare interpreter
        if switch._worker is None:
            return
        switch.spent = max(switch.spent, switch._next)
        switch.consider()
        time.sleep(0.05)
    raise AssertionError("the compiling process did not finish")


def test_cold_code_is_compiled_elsewhere_then_loaded(monkeypatch: pytest.MonkeyPatch) -> None:
    pytest.importorskip("numba")
    monkeypatch.setenv(compiled.KERNEL_ENV, "auto")
    fake, errors = _Fake(), []
    # the worker checks that it imports this checkout's rc_verifier, as the real ones must
    worker = f"import sys, rc_verifier; sys.exit(0 if rc_verifier.__file__.startswith({ROOT!r}) else 3)"
    switch = _switch(fake, worker, errors)
    assert switch.consider() is None and switch._worker is None, "no compile before cold_after_s of work"
    switch.spent = 0.5
    assert switch.consider() is None and switch._worker is not None
    worker_process = switch._worker
    assert worker_process.wait(timeout=30) == 0, "the compiling process did not import this checkout"
    assert switch.consider() is None and fake.loads == 0  # not loaded before its warm cost is spent
    fake.cached = True  # what a real worker leaves behind
    assert not switch.off and not errors, errors
    switch.spent = 1.0  # past the poll interval and the warm cost
    fn = switch.consider()
    assert fn is not None and fn() == "compiled" and fake.loads == 1
    assert switch.consider() is fn and fake.loads == 1  # loaded once


def test_a_failed_compile_turns_the_switch_off(monkeypatch: pytest.MonkeyPatch) -> None:
    pytest.importorskip("numba")
    monkeypatch.setenv(compiled.KERNEL_ENV, "auto")
    fake, errors = _Fake(), []
    switch = _switch(fake, "import sys; sys.exit(1)", errors)
    switch.spent = 1.0
    switch.consider()
    _wait(switch)
    assert switch.off and errors == ["compile process: exit status 1"]
    switch.spent = 100.0
    assert switch.consider() is None and fake.loads == 0


def test_warm_code_waits_for_its_cost_and_the_deadline(monkeypatch: pytest.MonkeyPatch) -> None:
    pytest.importorskip("numba")
    monkeypatch.setenv(compiled.KERNEL_ENV, "auto")
    fake, errors = _Fake(), []
    fake.cached = True
    switch = _switch(fake, "", errors)
    switch.spent = 0.1
    assert switch.consider() is None and fake.loads == 0
    switch.spent = 0.3
    switch.deadline = time.monotonic() + 0.1  # loading (2 × 0.2 s) would end past it
    assert switch.consider() is None and fake.loads == 0
    switch.deadline = None
    assert switch.consider() is not None and fake.loads == 1
    switch.reset()
    assert switch.fn is None and switch.spent == 0.0 and not switch.off


def test_both_pieces_use_it() -> None:
    assert isinstance(jit.SWITCH, CompileSwitch) and isinstance(stepjit.SWITCH, CompileSwitch)
    assert "jit.interpreter()" in jit.SWITCH._program and "stepjit.load()" in stepjit.SWITCH._program
    assert stepjit.SWITCH.cold_after_s == stepjit.COLD_COMPILE_AFTER_S and jit.SWITCH.cold_after_s == jit.COLD_COMPILE_AFTER_S
