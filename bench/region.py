"""Region pavings: serial vs a Dask LocalCluster, side by side in one run, same request, same answer.

    .venv/bin/python bench/region.py                 # lane-keeping, |w| ≤ 1, depth 7, 2 workers (≈ 3–5 min)
    .venv/bin/python bench/region.py --depth 4       # a shorter run
    .venv/bin/python bench/region.py --scheduler tcp://HOST:8786   # the Dask run on an existing cluster

Prints one table and writes out/region_bench.json: wall time of each runner (the cluster's start-up
apart), the speed-up, tasks per second, time per task (the mean of the tasks' own wall times), the
CPU time per task (the task's own process CPU: what it costs on an unshared core), the
scheduler overhead per task (workers × wall − Σ task time, over the tasks: it includes the time
workers wait because the paving's tree has too few open boxes, e.g. at its root), Dask's bare
per-task round trip (no-op tasks) and the data shipped per task. The two pavings must be identical
(timings aside), else the run fails.
"""

from __future__ import annotations

import argparse
import json
import os
import pickle
import sys
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

from rc_verifier.core.region import RegionRequest, RegionSettings, deterministic_part, pave  # noqa: E402
from rc_verifier.core.registry import get_problem  # noqa: E402


def _noop(i: int) -> int:
    return i


def _request(args: argparse.Namespace) -> RegionRequest:
    return RegionRequest.of(get_problem("lane-keeping"), {"kp": (0.2, 6.0), "kd": (0.2, 6.0)}, {"w": (-args.w, args.w)},
                            settings=RegionSettings(budget=args.budget), depth=args.depth)


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--depth", type=int, default=7)
    ap.add_argument("--w", type=float, default=1.0, help="disturbance bound |w| ≤ W")
    ap.add_argument("--budget", type=float, default=400.0, help="reach enclosure steps per box")
    ap.add_argument("--workers", type=int, default=2)
    ap.add_argument("--scheduler", default=None)
    ap.add_argument("--out", default=str(ROOT / "out" / "region_bench.json"))
    args = ap.parse_args(argv)
    from rc_verifier import distributed

    if not distributed.available():
        print("bench/region.py: Dask is not installed (pip install 'rc_verifier[distributed]'): nothing to compare")
        return 0
    request = _request(args)
    task = request.task("0101", {"kp": (0.2, 3.1), "kd": (0.2, 3.1)})
    task_bytes = len(pickle.dumps(task))

    rows = []
    # Dask first: the serial run then goes second with a warm disk cache too, never the other way round
    t0 = time.perf_counter()
    with distributed.DaskRunner(scheduler=args.scheduler, workers=args.workers) as runner:
        start_s = time.perf_counter() - t0
        workers = len(runner.client.scheduler_info()["workers"])
        runner.client.run(lambda: __import__("rc_verifier.core.region"))  # imports, as a long-lived worker has
        t = time.perf_counter()
        noop = runner.client.map(_noop, range(500), pure=False)
        runner.client.gather(noop)
        noop_s = (time.perf_counter() - t) / 500
        dask_region = pave(request, runner)
    serial_region = pave(request)
    same = deterministic_part(serial_region) == deterministic_part(dask_region)
    result_bytes = [len(json.dumps(b)) for b in serial_region["boxes"]]
    for name, region, w in (("serial", serial_region, 1), (dask_region["timing"]["runner"], dask_region, workers)):
        t = region["timing"]
        overhead = (w * t["wall_time"] - t["task_time"]) / t["tasks"] if name != "serial" else None
        rows.append({
            "runner": name, "workers": w, "tasks": t["tasks"], "wall_s": t["wall_time"], "tasks_per_s": t["tasks_per_second"],
            "time_per_task_s": t["task_time"] / t["tasks"], "cpu_per_task_s": t["task_cpu_time"] / t["tasks"],
            "overhead_per_task_s": overhead,
        })
    speedup = rows[0]["wall_s"] / rows[1]["wall_s"]
    c = serial_region["counts"]
    print(f"region lane-keeping |w| ≤ {args.w:g}, kp, kd ∈ [0.2, 6], depth {args.depth}, reach budget {args.budget:g}: "
          f"{len(serial_region['boxes'])} boxes ({c['verified']} verified, {c['falsified']} falsified, {c['undecided']} "
          f"undecided), certified fraction {serial_region['certified_fraction']:.4f}; pavings identical: {same}")
    print(f"{'runner':<32} {'workers':>7} {'tasks':>6} {'wall s':>8} {'tasks/s':>8} {'s/task':>8} {'CPU s/task':>10} "
          f"{'overhead s/task':>16}")
    for r in rows:
        ov = "-" if r["overhead_per_task_s"] is None else f"{r['overhead_per_task_s']:.3f}"
        print(f"{r['runner']:<32} {r['workers']:>7} {r['tasks']:>6} {r['wall_s']:>8.2f} {r['tasks_per_s']:>8.3f} "
              f"{r['time_per_task_s']:>8.3f} {r['cpu_per_task_s']:>10.3f} {ov:>16}")
    print(f"speed-up {speedup:.2f}x; cluster start {start_s:.2f} s (not in the wall time); Dask no-op round trip "
          f"{1e3 * noop_s:.2f} ms/task; data per task {task_bytes} B out, {sum(result_bytes) / len(result_bytes):.0f} B back "
          f"on average (max {max(result_bytes)} B: a falsified box's witness); load average {os.getloadavg()[0]:.1f}")
    out = Path(args.out)
    out.parent.mkdir(parents=True, exist_ok=True)
    paving = out.with_name(out.stem + "_region.json")
    paving.write_text(json.dumps(serial_region, indent=1) + "\n")
    from rc_verifier.region_plot import plot_region

    print(f"the serial paving: {paving}, {plot_region(serial_region, out.with_name(out.stem + '_region.png'))}")
    out.write_text(json.dumps({
        "depth": args.depth, "w": args.w, "budget": args.budget, "rows": rows, "speedup": speedup, "identical": same,
        "cluster_start_s": start_s, "noop_s_per_task": noop_s, "task_bytes": task_bytes,
        "result_bytes_mean": sum(result_bytes) / len(result_bytes), "result_bytes_max": max(result_bytes),
        "counts": c, "certified_fraction": serial_region["certified_fraction"], "loadavg": os.getloadavg()[0],
    }, indent=1) + "\n")
    return 0 if same else 1


if __name__ == "__main__":
    sys.exit(main())
