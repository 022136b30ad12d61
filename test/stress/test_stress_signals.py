"""SIGINT/SIGTERM to node processes mid-run, over and over: every exit must be clean, every log finalized.

Rounds of four node processes at once (2 cores: the start-ups overlap and compete, as under load),
each with a run in flight; the signal comes 0-1 s after RUNNING. One in about a hundred such
shutdowns goes wrong here (see the xfail reason); the counts go to ``out/stress/signals.json``.
"""

from __future__ import annotations

import contextlib
import glob
import importlib.util
import json
import os
import random
import shutil
import signal
import subprocess
import sys
import tempfile
import time
from collections import Counter
from pathlib import Path
from types import ModuleType

import pytest
from mcap.reader import make_reader

from rc_verifier.ros.harness import Session, VerifierClient

REPO = Path(__file__).resolve().parents[2]
EXE = Path(sys.prefix) / "lib" / "rc_verifier" / "node"
ROUNDS = 8
PER_ROUND = 4
pytestmark = [pytest.mark.stress, pytest.mark.skipif(not EXE.exists(), reason="run `make setup` first")]


def _load() -> ModuleType:
    spec = importlib.util.spec_from_file_location("rc_verifier_stress_load_signals", REPO / "scripts" / "stress" / "load.py")
    assert spec is not None and spec.loader is not None
    module = importlib.util.module_from_spec(spec)
    sys.modules[spec.name] = module
    spec.loader.exec_module(module)
    return module


load = _load()


def _finalized(log_dir: str) -> bool:
    logs = glob.glob(f"{log_dir}/rc_verifier_*.mcap")
    if not logs:
        return False
    with open(logs[0], "rb") as f:
        try:
            return make_reader(f).get_summary() is not None
        except Exception:
            return False


def _shm() -> set[str]:
    return set(glob.glob("/dev/shm/fastrtps_*") + glob.glob("/dev/shm/sem.fastrtps_*"))


@pytest.mark.xfail(
    strict=False,
    reason="BUG (race, about 1 in 100 here): rclpy's signal handler shuts the context down under the running executor; "
    "then executor.spin() raises RCLError 'failed to initialize wait set: the given context is not valid' (wait.c:130), "
    "which node.main does not catch (exit 1, traceback), and once a SIGSEGV in a native thread while close() stops the worker",
)
def test_repeated_signals_mid_run_exit_cleanly() -> None:
    rng = random.Random(int(time.time()))
    outcomes: Counter[str] = Counter()
    failures: list[str] = []
    before = _shm()
    tmp = tempfile.mkdtemp(prefix="rc_verifier_signals_")
    for r in range(ROUNDS):
        nodes = []
        leases = []
        for k in range(PER_ROUND):
            domain, lease = load.lease_domain()
            leases.append(lease)
            log_dir = f"{tmp}/r{r}n{k}"
            os.makedirs(log_dir)
            env = dict(os.environ, ROS_AUTOMATIC_DISCOVERY_RANGE="LOCALHOST", ROS_DOMAIN_ID=str(domain), PYTHONFAULTHANDLER="1")
            cmd = [str(EXE), "--ros-args", "-p", f"log_dir:={log_dir}", "-p", "eps:=0.02", "-p", "run_on_start:=false"]
            proc = subprocess.Popen(cmd, env=env, stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True)
            nodes.append((domain, log_dir, proc, rng.choice(["SIGINT", "SIGTERM"])))
        sessions = []
        try:
            for domain, _, _, _ in nodes:
                session = Session(domain, discovery="LOCALHOST")
                sessions.append(session)
                client = VerifierClient(session, name=f"signals_{domain}")
                client.wait_connected(timeout=30.0)
                client.wait_running(params_seq=client.send_params(["kp", "kd"], [1.0, 1.2]), timeout=10.0)
            for _, _, proc, sig in nodes:
                time.sleep(rng.uniform(0.0, 0.25))
                proc.send_signal(getattr(signal, sig))
            for _, log_dir, proc, sig in nodes:
                try:
                    code: int | str = proc.wait(timeout=5.0)
                except subprocess.TimeoutExpired:
                    proc.kill()
                    proc.wait()
                    code = "no exit within 5 s"
                out = proc.stdout.read() if proc.stdout else ""
                ok = code == 0 and _finalized(log_dir) and "Traceback" not in out and "Fatal Python error" not in out
                outcomes[f"{sig} exit {code} {'clean' if ok else 'NOT clean'}"] += 1
                if not ok:
                    failures.append(f"{sig}: exit {code}, finalized {_finalized(log_dir)}: {out[-1500:]}")
        finally:
            for session in sessions:
                session.close()
            for _, _, proc, _ in nodes:
                if proc.poll() is None:
                    proc.kill()
                    proc.wait()
            for lease in leases:
                lease.close()
    for path in _shm() - before:  # crashed or killed participants leave theirs
        with contextlib.suppress(OSError):
            os.unlink(path)
    out_dir = REPO / "out" / "stress"
    out_dir.mkdir(parents=True, exist_ok=True)
    (out_dir / "signals.json").write_text(json.dumps({"outcomes": outcomes, "failures": failures}, indent=1), encoding="utf-8")
    print(json.dumps(outcomes, indent=1))
    if not failures:
        shutil.rmtree(tmp, ignore_errors=True)
    assert not failures, "\n\n".join(failures)
