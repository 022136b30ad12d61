"""Record the sample bags in ``bags/`` from the real node: ``.venv/bin/python scripts/record_sample_bags.py``.

For each session the script starts a recorder (``rc_verifier.ros.recorder``) and a client in this
process, then the installed node as its own process (``launch_scripts/rc_verifier.params.yaml``,
lane-keeping, ε = 0.2, |w| ≤ 0.3 by default), all on the loopback (ROS_AUTOMATIC_DISCOVERY_RANGE=
LOCALHOST, a domain id of its own). It drives the node through a gain-tuning session, waits for
each verdict, checks that it is the expected one, stops the node with SIGINT and closes the bag:

* ``bags/lane_tuning/``: mcap storage; verified, falsified, inconclusive, a NaN gain (ERROR), an
  update superseded by the next one within a millisecond (no verdict: latest input wins), and a
  parameter change (eps 0.2 -> 0.4) that turns a verified update inconclusive.
* ``bags/lane_tuning_sqlite/``: sqlite3 storage; another session of the same kind, with a bad
  DisturbanceBounds (outside the declared box).
* ``bags/node_log.mcap``: the node's own MCAP run log of the first session (a bare .mcap file).

Recorded topics: /rc_verifier/controller_params, /rc_verifier/disturbance_bounds (volatile),
/rc_verifier/status and /rc_verifier/config (latched). Exit 0 when every verdict is the expected
one and every bag is under 1 MB. Takes about 15 s. Existing bags are replaced.

The cases are chosen far from the verdicts' boundaries, so that the engine's choice of growth bound
(``verify(bound=...)``) does not change them; after an engine change that does, record again.
"""

from __future__ import annotations

import argparse
import math
import os
import shutil
import subprocess
import sys
import tempfile
import time
from dataclasses import dataclass
from pathlib import Path

from rc_verifier_msgs.msg import ControllerParams, DisturbanceBounds, VerificationStatus
from rclpy.parameter import Parameter
from rclpy.parameter_client import AsyncParameterClient
from std_msgs.msg import String

from rc_verifier.ros.harness import Session, VerifierClient, next_domain_id, node_command, start_node_process, stop_node_process
from rc_verifier.ros.recorder import BagRecorder, RecordedTopic

REPO = Path(__file__).resolve().parents[1]
PARAMS = REPO / "launch_scripts" / "rc_verifier.params.yaml"
NODE = "/rc_verifier"
#: pause after each verdict before the next input (s); see the loop in run_session
STEP_GAP_S = 0.4
TOPICS = [
    RecordedTopic(f"{NODE}/controller_params", ControllerParams),
    RecordedTopic(f"{NODE}/disturbance_bounds", DisturbanceBounds),
    RecordedTopic(f"{NODE}/status", VerificationStatus, latched=True),
    RecordedTopic(f"{NODE}/config", String, latched=True),
]
MAX_BYTES = 1_000_000


@dataclass(frozen=True)
class Step:
    """One action of a session and the verdict the node must answer it with ('' = no verdict: superseded)."""

    what: str
    kind: str  # 'start' | 'params' | 'bounds' | 'burst' | 'set'
    values: tuple = ()
    expected: str = ""


LANE_TUNING = [
    Step("start-up: kp=1, kd=1.2, |w|<=0.3", "start", expected="VERIFIED"),
    Step("strong gusts |w|<=1", "bounds", (1.0,), "FALSIFIED"),
    Step("soft gains kp=0.5, kd=0.5", "params", (0.5, 0.5), "FALSIFIED"),
    Step("moderate gusts |w|<=0.5", "bounds", (0.5,), "INCONCLUSIVE"),
    Step("a NaN gain (bad input)", "params", (math.nan, 1.2), "ERROR"),
    Step("kp=0.1, kd=0.1, superseded at once by kp=2, kd=1", "burst", ((0.1, 0.1), (2.0, 1.0)), "VERIFIED"),
    Step("parameter eps 0.2 -> 0.4", "set", ({"eps": 0.4},), "INCONCLUSIVE"),
    Step("storm |w|<=1.5", "bounds", (1.5,), "FALSIFIED"),
]
LANE_TUNING_SQLITE = [
    Step("start-up: kp=1, kd=1.2, |w|<=0.3", "start", expected="VERIFIED"),
    Step("weak gains kp=0.1, kd=0.1", "params", (0.1, 0.1), "INCONCLUSIVE"),
    Step("moderate gusts |w|<=0.5", "bounds", (0.5,), "FALSIFIED"),
    Step("|w|<=4: outside the declared box (bad input)", "bounds", (4.0,), "ERROR"),
    Step("soft gains kp=0.5, kd=0.5", "params", (0.5, 0.5), "INCONCLUSIVE"),
    Step("stiff gains kp=2, kd=1", "params", (2.0, 1.0), "VERIFIED"),
    Step("storm |w|<=1.5", "bounds", (1.5,), "FALSIFIED"),
]


def run_session(bag: Path, storage: str, steps: list[Step], log_dir: Path | None, timeout: float) -> tuple[bool, Path | None]:
    """Record one session into ``bag``; (every verdict as expected, the node's MCAP log or None)."""
    domain = next_domain_id()
    session = Session(domain, discovery="LOCALHOST")
    recorder = session.add(BagRecorder(bag, TOPICS, storage=storage, context=session.context))
    client = VerifierClient(session, name="rc_verifier_tuner")
    params = AsyncParameterClient(client.node, "rc_verifier")
    proc = start_node_process(
        domain,
        node_command(str(PARAMS), str(log_dir) if log_dir else None),
        stdout=subprocess.PIPE,
        stderr=subprocess.STDOUT,
        text=True,
    )
    ok = True
    started = time.monotonic()
    try:
        client.wait_connected(timeout=30.0)
        client.wait_until(
            lambda: client.params_pub.get_subscription_count() >= 2 and client.bounds_pub.get_subscription_count() >= 2,
            10.0,
            "the recorder to subscribe to the inputs",
        )
        client.wait_until(lambda: recorder.matched(f"{NODE}/status") >= 1, 10.0, "the recorder to see the status publisher")
        for step in steps:
            count = len(client.statuses)
            if step.kind == "start":
                msg = client.wait_final(timeout=timeout, run_id=1)
            elif step.kind == "params":
                msg = client.wait_final(timeout=timeout, params_seq=client.send_params(["kp", "kd"], list(step.values)))
            elif step.kind == "bounds":
                bound = step.values[0]
                msg = client.wait_final(timeout=timeout, bounds_seq=client.send_bounds(["w"], [-bound], [bound]))
            elif step.kind == "burst":
                for gains in step.values:
                    seq = client.send_params(["kp", "kd"], list(gains))
                msg = client.wait_final(timeout=timeout, params_seq=seq)
            elif step.kind == "set":
                if not params.wait_for_services(timeout_sec=10.0):
                    raise TimeoutError("the node's parameter services did not appear")
                values = step.values[0]
                future = params.set_parameters([Parameter(k, value=v) for k, v in values.items()])
                client.wait_until(future.done, timeout, "the parameter change to be acknowledged")
                results = future.result().results
                if not all(r.successful for r in results):
                    raise RuntimeError(f"setting {values} failed: {[r.reason for r in results]}")

                def change_run(c: int = count) -> VerificationStatus | None:
                    return next((m for m in client.statuses[c:] if "parameters" in m.detail), None)

                running = client.wait_until(change_run, timeout, "the run the parameter change starts")
                msg = client.wait_final(timeout=timeout, run_id=running.run_id)
            else:
                raise ValueError(step.kind)
            # replay stamps a replayed status at its input's time plus the replayed compute time: a next input
            # sooner than that reorders the replay's output bag, and a replay of that bag no longer matches
            time.sleep(STEP_GAP_S)
            mark = "" if msg.verdict_label == step.expected else f"   !! expected {step.expected}"
            ok = ok and not mark
            detail = msg.detail.split("; input ignored")[0] if msg.verdict_label == "ERROR" else f"robustness {msg.robustness:+.4f}"
            print(
                f"  [{time.monotonic() - started:5.2f} s] run {msg.run_id:2d} (params #{msg.params_seq}, bounds #{msg.bounds_seq}) "
                f"{msg.verdict_label:<12} {step.what}: {detail}{mark}",
                flush=True,
            )
        time.sleep(0.5)  # let the recorder take the last messages
    finally:
        code, _ = stop_node_process(proc)
        output = proc.stdout.read() if proc.stdout else ""
        session.close()  # closes the recorder: the bag's metadata.yaml is written
    log = next((ln.split("run log ", 1)[1] for ln in output.splitlines() if ln.startswith("rc_verifier: run log ")), "")
    if code != 0:
        print(output, file=sys.stderr)
        ok = False
    if recorder.error:
        print(f"  !! {recorder.error}", file=sys.stderr)
        ok = False
    print(f"  recorded {sum(recorder.counts.values())} messages: {recorder.counts}")
    return ok, Path(log) if log else None


def size_of(path: Path) -> int:
    return sum(p.stat().st_size for p in path.rglob("*") if p.is_file()) if path.is_dir() else path.stat().st_size


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--out-dir", default=str(REPO / "bags"), help="where the bags go (default: bags/)")
    parser.add_argument("--timeout", type=float, default=30.0, help="seconds to wait for each verdict")
    args = parser.parse_args(argv)
    os.environ.setdefault("ROS_AUTOMATIC_DISCOVERY_RANGE", "LOCALHOST")
    out = Path(args.out_dir)
    out.mkdir(parents=True, exist_ok=True)
    ok = True
    with tempfile.TemporaryDirectory() as tmp:
        for name, storage, steps, keep_log in (
            ("lane_tuning", "mcap", LANE_TUNING, True),
            ("lane_tuning_sqlite", "sqlite3", LANE_TUNING_SQLITE, False),
        ):
            bag = out / name
            if bag.exists():
                shutil.rmtree(bag)
            print(f"{name} ({storage}):", flush=True)
            good, log = run_session(bag, storage, steps, Path(tmp) / name if keep_log else None, args.timeout)
            ok = ok and good
            if keep_log:
                if log is None:
                    print("  !! the node wrote no run log", file=sys.stderr)
                    ok = False
                else:
                    shutil.copyfile(log, out / "node_log.mcap")
    for path in (out / "lane_tuning", out / "lane_tuning_sqlite", out / "node_log.mcap"):
        if path.exists():
            size = size_of(path)
            print(f"{path}: {size / 1024:.1f} KiB{'   !! over 1 MB' if size > MAX_BYTES else ''}")
            ok = ok and size <= MAX_BYTES
    return 0 if ok else 1


if __name__ == "__main__":
    sys.exit(main())
