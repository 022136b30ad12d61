"""Region pavings: serial vs a Dask LocalCluster, side by side in one run, same request, same answer.

    .venv/bin/python bench/region.py                 # lane-keeping, |w| ≤ 1, depth 10, 2 workers (≈ 3–4 min)
    .venv/bin/python bench/region.py --depth 6       # a shorter run
    .venv/bin/python bench/region.py --repeats 3     # medians of 3 runs of each
    .venv/bin/python bench/region.py --scheduler tcp://HOST:8786   # the Dask run on an existing cluster

Prints one table and writes out/region_bench.json: wall time of each runner (the cluster's start-up
and each runner's warm-up apart: imports, the extended problem, the reach model, once per process),
the speed-up, tasks per second, time per task (the mean of the tasks' own wall times), the
CPU time per task (the task's own process CPU: what it costs on an unshared core), the
scheduler overhead per task (workers × wall − Σ task time, over the tasks: it includes the time
workers wait because the paving's tree has too few open boxes, e.g. at its root), Dask's bare
per-task round trip (no-op tasks), the load average and the data shipped per task. The two pavings
must be identical (timings aside), else the run fails. The serial run uses one kernel thread, as each
worker does (``--serial-threads default``: numba's threads; the probe's batches are too small for
them either way, so both settings give one core's worth).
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

#: depth 10: 387 tasks, 94 s of CPU serially (measured under load; depth 8: 131 tasks, 42 s)
DEFAULT_DEPTH = 10


def _noop(i: int) -> int:
    return i


def _request(args: argparse.Namespace) -> RegionRequest:
    return RegionRequest.of(get_problem("lane-keeping"), {"kp": (0.2, 6.0), "kd": (0.2, 6.0)}, {"w": (-args.w, args.w)},
                            settings=RegionSettings(budget=args.budget), depth=args.depth)


def _row(name: str, workers: int, region: dict, load: float) -> dict:
    t = region["timing"]
    return {
        "runner": name, "workers": workers, "tasks": t["tasks"], "wall_s": t["wall_time"], "tasks_per_s": t["tasks_per_second"],
        "time_per_task_s": t["task_time"] / t["tasks"], "cpu_per_task_s": t["task_cpu_time"] / t["tasks"],
        # workers × wall − Σ task wall: the time a worker is not inside a task (scheduling, round trips, idling
        # while the tree has fewer open boxes than workers), per task
        "overhead_per_task_s": (workers * t["wall_time"] - t["task_time"]) / t["tasks"] if workers > 1 else None,
        "warm_s": t.get("warm_time", 0.0), "loadavg": load,
    }


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--depth", type=int, default=DEFAULT_DEPTH)
    ap.add_argument("--w", type=float, default=1.0, help="disturbance bound |w| ≤ W")
    ap.add_argument("--budget", type=float, default=400.0, help="reach enclosure steps per box")
    ap.add_argument("--workers", type=int, default=2)
    ap.add_argument("--repeats", type=int, default=1, help="runs of each runner (medians are reported)")
    ap.add_argument("--serial-threads", default="1",
                    help="RC_VERIFIER_THREADS for the serial run: 1 (as each worker; default) or 'default' (every core)")
    ap.add_argument("--scheduler", default=None)
    ap.add_argument("--out", default=str(ROOT / "out" / "region_bench.json"))
    args = ap.parse_args(argv)
    from rc_verifier import distributed

    if not distributed.available():
        print("bench/region.py: Dask is not installed (pip install 'rc_verifier[distributed]'): nothing to compare")
        return 0
    if args.serial_threads != "default":
        os.environ["RC_VERIFIER_THREADS"] = str(int(args.serial_threads))  # read at each kernel call
    request = _request(args)
    task = request.task("0101", {"kp": (0.2, 3.1), "kd": (0.2, 3.1)})
    task_bytes = len(pickle.dumps(task))

    dask_rows, serial_rows = [], []
    t0 = time.perf_counter()
    with distributed.DaskRunner(scheduler=args.scheduler, workers=args.workers) as runner:
        start_s = time.perf_counter() - t0
        workers = len(runner.client.scheduler_info()["workers"])
        t = time.perf_counter()
        noop = runner.client.map(_noop, range(500), pure=False)
        runner.client.gather(noop)
        noop_s = (time.perf_counter() - t) / 500
        # Dask first in each repeat: the serial run then goes second with a warm disk cache too
        for _ in range(args.repeats):
            dask_region = pave(request, runner)
            dask_rows.append(_row(dask_region["timing"]["runner"], workers, dask_region, os.getloadavg()[0]))
            serial_region = pave(request)
            serial_rows.append(_row(f"serial (kernel threads {args.serial_threads})", 1, serial_region, os.getloadavg()[0]))
            if deterministic_part(serial_region) != deterministic_part(dask_region):
                print("bench/region.py: the serial and the Dask pavings differ")
                return 1
    result_bytes = [len(json.dumps(b)) for b in serial_region["boxes"]]
    rows = [_median(serial_rows), _median(dask_rows)]
    speedup = rows[0]["wall_s"] / rows[1]["wall_s"]
    c = serial_region["counts"]
    print(f"region lane-keeping |w| ≤ {args.w:g}, kp, kd ∈ [0.2, 6], depth {args.depth}, reach budget {args.budget:g}: "
          f"{len(serial_region['boxes'])} boxes ({c['verified']} verified, {c['falsified']} falsified, {c['undecided']} "
          f"undecided), certified fraction {serial_region['certified_fraction']:.4f}; pavings identical: True"
          f"{'' if args.repeats == 1 else f'; medians of {args.repeats} runs each'}")
    print(f"{'runner':<32} {'workers':>7} {'tasks':>6} {'wall s':>8} {'tasks/s':>8} {'s/task':>8} {'CPU s/task':>10} "
          f"{'overhead s/task':>16} {'warm-up s':>9} {'load':>5}")
    for r in rows:
        ov = "-" if r["overhead_per_task_s"] is None else f"{r['overhead_per_task_s']:.3f}"
        print(f"{r['runner']:<32} {r['workers']:>7} {r['tasks']:>6} {r['wall_s']:>8.2f} {r['tasks_per_s']:>8.3f} "
              f"{r['time_per_task_s']:>8.3f} {r['cpu_per_task_s']:>10.3f} {ov:>16} {r['warm_s']:>9.2f} {r['loadavg']:>5.1f}")
    print(f"speed-up {speedup:.2f}x (wall, warm-up apart); cluster start {start_s:.2f} s; Dask no-op round trip "
          f"{1e3 * noop_s:.2f} ms/task; data per task {task_bytes} B out, {sum(result_bytes) / len(result_bytes):.0f} B back "
          f"on average (max {max(result_bytes)} B: a falsified box's witness)")
    if rows[0]["wall_s"] < 60:
        print(f"note: the serial run took {rows[0]['wall_s']:.0f} s, under the 60 s the speed-up target is stated for "
              f"(use --depth {args.depth + 1})")
    out = Path(args.out)
    out.parent.mkdir(parents=True, exist_ok=True)
    paving = out.with_name(out.stem + "_region.json")
    paving.write_text(json.dumps(serial_region, indent=1) + "\n")
    from rc_verifier.region_plot import plot_region

    print(f"the serial paving: {paving}, {plot_region(serial_region, out.with_name(out.stem + '_region.png'))}")
    out.write_text(json.dumps({
        "depth": args.depth, "w": args.w, "budget": args.budget, "repeats": args.repeats, "serial_threads": args.serial_threads,
        "rows": rows, "runs": {"serial": serial_rows, "dask": dask_rows}, "speedup": speedup, "identical": True,
        "cluster_start_s": start_s, "noop_s_per_task": noop_s, "task_bytes": task_bytes,
        "result_bytes_mean": sum(result_bytes) / len(result_bytes), "result_bytes_max": max(result_bytes),
        "counts": c, "certified_fraction": serial_region["certified_fraction"], "loadavg": os.getloadavg()[0],
    }, indent=1) + "\n")
    return 0


def _median(rows: list[dict]) -> dict:
    """The run of median wall time (its own figures, so that they stay consistent with each other)."""
    return sorted(rows, key=lambda r: r["wall_s"])[(len(rows) - 1) // 2]


if __name__ == "__main__":
    sys.exit(main())
