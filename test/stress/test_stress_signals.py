"""SIGINT/SIGTERM to node processes mid-run, over and over: every exit must be clean, every log finalized.

Rounds of four node processes at once (2 cores: the start-ups overlap and compete, as under load),
each with a run in flight; the signal comes 0-1 s after RUNNING. Before node.main handled the
signals itself (rclpy's handlers shut the context down under the running executor), about one such
shutdown in a hundred ended in RCLError or a SIGSEGV. Each must exit 0 within 2 s of its signal, with no
traceback and its log finalized; the counts and exit times go to ``out/stress/signals.json``.
"""

from __future__ import annotations

import glob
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

import pytest
from mcap.reader import make_reader
from node_process_helpers import kill_and_reap, loopback_env, remove_shm_left, shm_files

from rc_verifier.ros.harness import Session, VerifierClient, lease_domain

REPO = Path(__file__).resolve().parents[2]
EXE = Path(sys.prefix) / "lib" / "rc_verifier" / "node"
ROUNDS = 8
PER_ROUND = 4
pytestmark = [pytest.mark.stress, pytest.mark.skipif(not EXE.exists(), reason="run `make setup` first")]


def _finalized(log_dir: str) -> bool:
    logs = glob.glob(f"{log_dir}/rc_verifier_*.mcap")
    if not logs:
        return False
    with open(logs[0], "rb") as f:
        try:
            return make_reader(f).get_summary() is not None
        except Exception:
            return False


def test_repeated_signals_mid_run_exit_cleanly() -> None:
    rng = random.Random(int(time.time()))
    outcomes: Counter[str] = Counter()
    failures: list[str] = []
    exit_s: list[float] = []
    before = shm_files()
    tmp = tempfile.mkdtemp(prefix="rc_verifier_signals_")
    for r in range(ROUNDS):
        nodes = []
        leases = []
        for k in range(PER_ROUND):
            lease = lease_domain()
            domain = lease.domain_id
            leases.append(lease)
            log_dir = f"{tmp}/r{r}n{k}"
            os.makedirs(log_dir)
            env = loopback_env(domain, dict(os.environ, PYTHONFAULTHANDLER="1"))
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
            sent: dict[int, float] = {}
            for _, _, proc, sig in nodes:
                time.sleep(rng.uniform(0.0, 0.25))
                proc.send_signal(getattr(signal, sig))
                sent[proc.pid] = time.monotonic()
            took: dict[int, float] = {}
            while len(took) < len(nodes) and time.monotonic() - min(sent.values()) < 6.0:
                for _, _, proc, _ in nodes:
                    if proc.pid not in took and proc.poll() is not None:
                        took[proc.pid] = time.monotonic() - sent[proc.pid]
                time.sleep(0.01)
            for _, log_dir, proc, sig in nodes:
                code: int | str | None = proc.poll()
                if code is None:
                    proc.kill()
                    proc.wait()
                    code = "no exit within 5 s"
                out = proc.stdout.read() if proc.stdout else ""
                seconds = took.get(proc.pid, float("inf"))
                exit_s.append(seconds)
                ok = code == 0 and seconds < 2.0 and _finalized(log_dir) and "Traceback" not in out and "Fatal Python error" not in out
                outcomes[f"{sig} exit {code} {'clean' if ok else 'NOT clean'}"] += 1
                if not ok:
                    failures.append(f"{sig}: exit {code} after {seconds:.2f} s, finalized {_finalized(log_dir)}: {out[-1500:]}")
        finally:
            for session in sessions:
                session.close()
            kill_and_reap(proc for _, _, proc, _ in nodes)
            for lease in leases:
                lease.release()
    remove_shm_left(before)  # crashed or killed participants leave theirs
    out_dir = REPO / "out" / "stress"
    out_dir.mkdir(parents=True, exist_ok=True)
    timing = {"shutdowns": len(exit_s), "max_exit_s": max(exit_s, default=None), "mean_exit_s": sum(exit_s) / max(1, len(exit_s))}
    report = {"outcomes": outcomes, "exit": timing, "failures": failures}
    (out_dir / "signals.json").write_text(json.dumps(report, indent=1), encoding="utf-8")
    print(json.dumps({"outcomes": outcomes, "exit": timing}, indent=1))
    if not failures:
        shutil.rmtree(tmp, ignore_errors=True)
    assert not failures, "\n\n".join(failures)
