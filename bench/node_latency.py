"""Latency of the rc_verifier node: publishing a ControllerParams -> receiving the final verdict for it.

The realistic example (lane-keeping, crosswind |w| <= 0.3 from launch_scripts/rc_verifier.params.yaml),
with ~20 updates alternating between the tuned PD gains (kp=1, kd=1.2: VERIFIED) and a derivative
gain of the wrong sign (kp=0, kd=-1: FALSIFIED), kp nudged by 0.001 per update so that every setting is
new to the engine, plus an offset drawn afresh for every run (below 0.001), so that no run finds its
transformation searches in the disk cache an earlier run of the benchmark filled: every update pays what a
user's first tuning session pays. Each update waits for its verdict before the next.
The node runs as its own process (the installed executable, DDS on the loopback only) unless
``--in-process``. Prints p50/p95 and writes bench/node_latency.json, with the engine's own compute
time per run so that the node's overhead (latency - compute) can be read off.

    .venv/bin/python bench/node_latency.py [--updates 20] [--blocks 3] [--in-process]

``--blocks`` repeats the measurement (``--updates`` each, one node): p50 and p95 are reported per
block as median [min–max], beside the machine's load average, and pooled over all updates.
"""

from __future__ import annotations

import argparse
import json
import os
import platform
import subprocess
import sys
import time
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

import numpy as np
from rclpy.parameter import Parameter

from bench.measure import fmt_spread, load_average, spread
from rc_verifier.ros.harness import Session, VerifierClient, next_domain_id, node_command, start_node_process, stop_node_process
from rc_verifier.ros.node import VerifierNode

REPO = Path(__file__).resolve().parents[1]
PARAMS = REPO / "launch_scripts" / "rc_verifier.params.yaml"
GAINS = [((1.0, 1.2), "VERIFIED"), ((0.0, -1.0), "FALSIFIED")]
#: this run's offset of kp (fresh per run: see the module docstring)
OFFSET = float(np.random.default_rng().uniform(0.0, 1e-3))


def measure(client: VerifierClient, updates: int, timeout: float, first: int = 0) -> list[dict]:
    samples = []
    for i in range(first, first + updates):
        (kp0, kd), expected = GAINS[i % 2]
        kp = kp0 + 0.001 * i + OFFSET  # a fresh setting every update and every run: no cached transformation search is reused
        sent = time.monotonic()
        seq = client.send_params(["kp", "kd"], [kp, kd])
        msg = client.wait_final(params_seq=seq, timeout=timeout)
        arrived = client.received[next(k for k in range(len(client.statuses) - 1, -1, -1) if client.statuses[k] is msg)]
        samples.append(
            {
                "update": i,
                "kp": kp,
                "kd": kd,
                "verdict": msg.verdict_label,
                "expected": expected,
                "latency_s": arrived - sent,
                "compute_s": msg.compute_time,
            }
        )
    return samples


def stats(values: list[float]) -> dict[str, float]:
    a = np.asarray(values)
    return {
        "p50_s": float(np.percentile(a, 50)),
        "p95_s": float(np.percentile(a, 95)),
        "mean_s": float(a.mean()),
        "min_s": float(a.min()),
        "max_s": float(a.max()),
    }


_FILL_CACHE = (
    "import json, time; t = time.perf_counter(); from rc_verifier.core import compiled; "
    "from rc_verifier.core.registry import get_problem; p = get_problem('lane-keeping'); "
    "log = compiled.preload(p.dynamics, p.spec); print(json.dumps({'s': time.perf_counter() - t, 'warm': all(e[3] for e in log)}))"
)


def fill_kernel_cache() -> str:
    """Put lane-keeping's kernels in the disk cache, in a separate process, before the node starts.

    Why: the node's worker loads at start-up only kernels already cached (a cold compile costs 5–20 s
    once per machine); on a machine that never compiled them every update would run on numpy and the
    benchmark would measure that one-time state instead of the node.
    """
    proc = subprocess.run([sys.executable, "-c", _FILL_CACHE], capture_output=True, text=True, check=False, cwd=str(REPO),
                          env=dict(os.environ, PYTHONPATH=str(REPO)))
    if proc.returncode != 0:
        return f"could not ready the kernels ({proc.stderr.strip().splitlines()[-1:]}); the node runs on numpy"
    info = json.loads(proc.stdout.strip().splitlines()[-1])
    return f"kernels {'loaded from the disk cache' if info['warm'] else 'compiled into the disk cache'} in {info['s']:.1f} s"


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--updates", type=int, default=20, help="updates per block")
    parser.add_argument("--blocks", type=int, default=3, help="blocks of --updates, each reported on its own")
    parser.add_argument("--in-process", action="store_true", help="node in this process (same Context) instead of the executable")
    parser.add_argument("--timeout", type=float, default=30.0)
    parser.add_argument("--out", default=str(REPO / "bench" / "node_latency.json"))
    parser.add_argument("--no-cache-fill", action="store_true", help="do not put the kernels in the disk cache first")
    args = parser.parse_args(argv)
    cache_note = "not filled (--no-cache-fill)" if args.no_cache_fill else fill_kernel_cache()
    print(f"before the node starts: {cache_note} [{load_average()}]")
    domain = next_domain_id()
    proc = None
    if args.in_process:
        session = Session(domain)
        overrides = [Parameter("disturbance.lower", value=[-0.3]), Parameter("disturbance.upper", value=[0.3])]
        session.add(VerifierNode(context=session.context, parameter_overrides=overrides))
    else:
        proc = start_node_process(domain, node_command(str(PARAMS)), stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
        session = Session(domain, discovery="LOCALHOST", threads=1)  # the client only: keep the cores for the node
    try:
        client = VerifierClient(session, name="rc_verifier_bench")
        client.wait_connected(timeout=20.0)
        client.wait_final(run_id=1, timeout=args.timeout)  # start-up run: worker warm, engine caches filled
        blocks = []
        for b in range(max(1, args.blocks)):
            blocks.append({"load_average": load_average(), "samples": measure(client, args.updates, args.timeout, b * args.updates)})
        samples = [s for block in blocks for s in block["samples"]]
    finally:
        session.close()
        if proc is not None:
            stop_node_process(proc)
    latency = stats([s["latency_s"] for s in samples])
    compute = stats([s["compute_s"] for s in samples])
    overhead = stats([s["latency_s"] - s["compute_s"] for s in samples])
    wrong = [s for s in samples if s["verdict"] != s["expected"]]
    per_block = [stats([s["latency_s"] for s in block["samples"]]) for block in blocks]
    blocks_spread = {key: spread([b[key] for b in per_block]) for key in ("p50_s", "p95_s", "max_s")}
    report = {
        "benchmark": "ControllerParams published -> final VerificationStatus received (lane-keeping, |w| <= 0.3)",
        "node": "in-process" if args.in_process else "separate process (installed executable), DDS on the loopback",
        "updates": len(samples),
        "kernel_cache": cache_note,
        "updates_per_block": args.updates,
        "kp_offset": OFFSET,
        "blocks": [{"load_average": b["load_average"], **stats([s["latency_s"] for s in b["samples"]])} for b in blocks],
        "blocks_spread": blocks_spread,
        "latency": latency,
        "engine_compute": compute,
        "node_overhead": overhead,
        "unexpected_verdicts": len(wrong),
        "machine": {
            "python": platform.python_version(),
            "cpus": os.cpu_count(),
            "platform": platform.platform(),
            "load_average_1min": os.getloadavg()[0],  # engine times grow with other work on the machine
            "load_average": load_average(),
        },
        "samples": samples,
    }
    Path(args.out).write_text(json.dumps(report, indent=2) + "\n", encoding="utf-8")
    print(
        f"latency over {len(samples)} updates: p50 {latency['p50_s'] * 1e3:.1f} ms, p95 {latency['p95_s'] * 1e3:.1f} ms "
        f"(engine p50 {compute['p50_s'] * 1e3:.1f} ms; node overhead p50 {overhead['p50_s'] * 1e3:.1f} ms, "
        f"p95 {overhead['p95_s'] * 1e3:.1f} ms) -> {args.out}"
    )
    for b in blocks:
        st = stats([s["latency_s"] for s in b["samples"]])
        print(f"  block of {len(b['samples'])}: p50 {st['p50_s'] * 1e3:.1f} ms, p95 {st['p95_s'] * 1e3:.1f} ms [{b['load_average']}]")
    print(f"  per block: p50 {fmt_spread(blocks_spread['p50_s'], 1e3, 3, ' ms')}, p95 {fmt_spread(blocks_spread['p95_s'], 1e3, 3, ' ms')}")
    if wrong:
        print(f"{len(wrong)} verdicts differ from the expected ones: {wrong[:2]}", file=sys.stderr)
    return 1 if wrong else 0


if __name__ == "__main__":
    sys.exit(main())
