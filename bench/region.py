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

What a reader needs to judge the speed-up, measured in the same run:

* **the machine's parallel capacity**, before and after each serial/cluster pair: a pure-Python loop in
  one process alone, then in ``workers`` processes at once (alternated ``--capacity-trials`` times):
  capacity = workers × t(alone) / t(all at once). On this VM it is not 2: the vCPUs are shared with the
  host's other tenants, and two busy vCPUs each run slower (1.1–1.9 measured). The speed-up cannot
  exceed it, so the table shows both, and their ratio (the runner's efficiency);
* **other processes' CPU** during each run (``/proc/stat``'s busy time minus this process tree's CPU):
  more than a few seconds means the run was not quiet and its wall times say little;
* **where the cluster's worker-seconds went** (workers × wall): in tasks on CPU, in tasks off CPU
  (waiting for a core: the client and the scheduler share them), idle before the first task (the tree's
  narrow top), between tasks, and after the last one (the tail), from the tasks' own start and end times;
  and the client process's CPU per task (client, scheduler and nannies: one process on a LocalCluster).
"""

from __future__ import annotations

import argparse
import itertools
import json
import os
import pickle
import statistics
import subprocess
import sys
import time
from collections.abc import Callable
from pathlib import Path
from typing import Any

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

from rc_verifier.core.region import RegionRequest, RegionSettings, SerialRunner, deterministic_part, pave  # noqa: E402
from rc_verifier.core.registry import get_problem  # noqa: E402

#: depth 10: 387 tasks, 94 s of CPU serially (measured under load; depth 8: 131 tasks, 42 s)
DEFAULT_DEPTH = 10


#: the capacity probe: a pure-Python loop (no memory traffic, no threads), ≈ 0.7–1.2 s on this machine
SPIN = ("import time\nt = time.perf_counter()\ns = 0\nfor i in range({n}): s += i\n"
        "print(time.perf_counter() - t)")


def _noop(i: int) -> int:
    return i


def _spin(processes: int, n: int) -> float:
    """Wall seconds of the slowest of ``processes`` copies of the loop started at once (start-up excluded)."""
    procs = [subprocess.Popen([sys.executable, "-c", SPIN.format(n=n)], stdout=subprocess.PIPE, text=True)
             for _ in range(processes)]
    return max(float(p.communicate()[0]) for p in procs)


def capacity(workers: int, trials: int = 3, n: int = 8_000_000) -> dict[str, Any]:
    """How many cores' worth ``workers`` CPU-bound processes get at once: workers × t(alone) / t(all at once).

    Alone and together alternate (the host's speed drifts within seconds), each trial's ratio uses
    its own pair of timings; the median and the range are reported.
    """
    ratios, alone, together = [], [], []
    for _ in range(trials):
        a, b = _spin(1, n), _spin(workers, n)
        alone.append(a)
        together.append(b)
        ratios.append(workers * a / b)
    return {"ratio": statistics.median(ratios), "min": min(ratios), "max": max(ratios),
            "alone_s": statistics.median(alone), "together_s": statistics.median(together)}


class Meter:
    """CPU seconds of this process, of its child processes, and of everything else on the machine, over a run."""

    def __init__(self) -> None:
        try:
            import psutil
        except ImportError:  # Dask brings psutil; without it only this process is counted
            psutil = None
        self._psutil = psutil
        self._hz = os.sysconf("SC_CLK_TCK") if hasattr(os, "sysconf") else 100
        self.start = self._read()

    def _busy(self) -> float | None:
        try:  # user nice system idle iowait irq softirq steal ...: busy = user + nice + system + irq + softirq
            f = [int(x) for x in Path("/proc/stat").read_text().splitlines()[0].split()[1:8]]
        except (OSError, ValueError, IndexError):
            return None
        return (f[0] + f[1] + f[2] + f[5] + f[6]) / self._hz

    def _read(self) -> dict[str, Any]:
        children: dict[int, float] = {}
        if self._psutil is not None:
            for c in self._psutil.Process().children(recursive=True):
                try:
                    t = c.cpu_times()
                    children[c.pid] = t.user + t.system
                except self._psutil.Error:
                    pass
        return {"self": time.process_time(), "children": children, "busy": self._busy()}

    def stop(self) -> dict[str, float | None]:
        end = self._read()
        mine = end["self"] - self.start["self"]
        kids = sum(v - self.start["children"].get(pid, 0.0) for pid, v in end["children"].items())
        other = None
        if end["busy"] is not None and self.start["busy"] is not None:
            other = max(0.0, end["busy"] - self.start["busy"] - mine - kids)
        return {"self_cpu_s": mine, "children_cpu_s": kids, "other_cpu_s": other}


def idle(spans: list[list[Any]], workers: int, wall: float) -> dict[str, float]:
    """Worker-seconds outside tasks, from the tasks' own start and end times: before the first, between, after the last."""
    by: dict[str, list[tuple[float, float]]] = {}
    for worker, begin, end, _cpu in spans:
        by.setdefault(worker, []).append((float(begin), float(end)))
    ramp = gaps = tail = 0.0
    for runs in by.values():
        runs.sort()
        ramp += max(0.0, runs[0][0])
        gaps += sum(max(0.0, b[0] - a[1]) for a, b in itertools.pairwise(runs))
        tail += max(0.0, wall - max(e for _b, e in runs))
    unused = max(0, workers - len(by)) * wall  # a worker that never got a task (or one that died and was replaced)
    return {"ramp_up_s": ramp + unused, "gaps_s": gaps, "tail_s": tail}


def _request(args: argparse.Namespace) -> RegionRequest:
    return RegionRequest.of(get_problem("lane-keeping"), {"kp": (0.2, 6.0), "kd": (0.2, 6.0)}, {"w": (-args.w, args.w)},
                            settings=RegionSettings(budget=args.budget), depth=args.depth)


def _row(name: str, workers: int, region: dict, load: float, cpu: dict[str, float | None]) -> dict:
    t = region["timing"]
    n = t["tasks"]
    row = {
        "runner": name, "workers": workers, "tasks": n, "wall_s": t["wall_time"], "tasks_per_s": t["tasks_per_second"],
        "time_per_task_s": t["task_time"] / n, "cpu_per_task_s": t["task_cpu_time"] / n,
        # workers × wall − Σ task wall: the time a worker is not inside a task (scheduling, round trips, idling
        # while the tree has fewer open boxes than workers), per task
        "overhead_per_task_s": (workers * t["wall_time"] - t["task_time"]) / n if workers > 1 else None,
        "warm_s": t.get("warm_time", 0.0), "loadavg": load,
        # the client process (on a LocalCluster also the scheduler and the nannies), per task; other processes' CPU
        "client_cpu_per_task_s": cpu["self_cpu_s"] / n if workers > 1 else None, "other_cpu_s": cpu["other_cpu_s"],
        # worker-seconds: in tasks on CPU, in tasks waiting for a core, outside tasks (idle)
        "in_task_cpu_s": t["task_cpu_time"], "in_task_waiting_s": max(0.0, t["task_time"] - t["task_cpu_time"]),
        **idle(t.get("spans", []), workers, t["wall_time"]),
    }
    if workers > 1 and cpu["children_cpu_s"]:
        row["worker_background_cpu_s"] = max(0.0, cpu["children_cpu_s"] - t["task_cpu_time"])  # workers' own threads
    return row


def _timed(run: Callable[[], dict]) -> tuple[dict, dict[str, float | None], float]:
    meter = Meter()
    region = run()
    return region, meter.stop(), os.getloadavg()[0]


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
    ap.add_argument("--capacity-trials", type=int, default=3,
                    help="alone/together alternations of the capacity probe before and after each pair (0: skip)")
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

    dask_rows: list[dict] = []
    serial_rows: list[dict] = []
    capacities: list[dict] = []

    def measure_capacity() -> None:
        if args.capacity_trials > 0:
            capacities.append({**capacity(args.workers, args.capacity_trials), "loadavg": os.getloadavg()[0]})

    t0 = time.perf_counter()
    with distributed.DaskRunner(scheduler=args.scheduler, workers=args.workers) as runner:
        start_s = time.perf_counter() - t0
        workers = len(runner.client.scheduler_info()["workers"])
        t = time.perf_counter()
        noop = runner.client.map(_noop, range(500), pure=False)
        runner.client.gather(noop)
        noop_s = (time.perf_counter() - t) / 500
        # both runners warmed here, outside the meters (pave warms again: cached, ≈ 0.1 s): the warm-up
        # column is this cold warm-up, and the workers' CPU beyond their tasks is their own background work
        cold_warm = {"dask": runner.warm(request.task("", request.ranges)), "serial": SerialRunner().warm(request.task("", request.ranges))}
        # Dask first in each repeat: the serial run then goes second with a warm disk cache too; the
        # machine's capacity before and after each pair
        measure_capacity()
        for _ in range(args.repeats):
            before = runner.dask_tasks
            dask_region, cpu, load = _timed(lambda: pave(request, runner))
            dask_rows.append({**_row(dask_region["timing"]["runner"], workers, dask_region, load, cpu),
                              "dask_tasks": runner.dask_tasks - before})
            serial_region, cpu, load = _timed(lambda: pave(request))
            serial_rows.append(_row(f"serial (kernel threads {args.serial_threads})", 1, serial_region, load, cpu))
            measure_capacity()
            if deterministic_part(serial_region) != deterministic_part(dask_region):
                print("bench/region.py: the serial and the Dask pavings differ")
                return 1
    result_bytes = [len(json.dumps(b)) for b in serial_region["boxes"]]
    for r in serial_rows + dask_rows:
        r["warm_s"] = cold_warm["serial" if r["workers"] == 1 else "dask"]
    rows = [_median(serial_rows), _median(dask_rows)]
    speedup = rows[0]["wall_s"] / rows[1]["wall_s"]
    pairs = [s["wall_s"] / d["wall_s"] for s, d in zip(serial_rows, dask_rows)]
    c = serial_region["counts"]
    print(f"region lane-keeping |w| ≤ {args.w:g}, kp, kd ∈ [0.2, 6], depth {args.depth}, reach budget {args.budget:g}: "
          f"{len(serial_region['boxes'])} boxes ({c['verified']} verified, {c['falsified']} falsified, {c['undecided']} "
          f"undecided), certified fraction {serial_region['certified_fraction']:.4f}; pavings identical: True"
          f"{'' if args.repeats == 1 else f'; medians of {args.repeats} runs each'}")
    print(f"{'runner':<32} {'workers':>7} {'tasks':>6} {'wall s':>8} {'tasks/s':>8} {'s/task':>8} {'CPU s/task':>10} "
          f"{'overhead s/task':>16} {'client CPU s/task':>17} {'warm-up s':>9} {'load':>5} {'other CPU s':>11}")
    for r in rows:
        ov = "-" if r["overhead_per_task_s"] is None else f"{r['overhead_per_task_s']:.3f}"
        cl = "-" if r["client_cpu_per_task_s"] is None else f"{r['client_cpu_per_task_s']:.4f}"
        oc = "?" if r["other_cpu_s"] is None else f"{r['other_cpu_s']:.1f}"
        print(f"{r['runner']:<32} {r['workers']:>7} {r['tasks']:>6} {r['wall_s']:>8.2f} {r['tasks_per_s']:>8.3f} "
              f"{r['time_per_task_s']:>8.3f} {r['cpu_per_task_s']:>10.3f} {ov:>16} {cl:>17} {r['warm_s']:>9.2f} "
              f"{r['loadavg']:>5.1f} {oc:>11}")
    d = rows[1]
    total = d["workers"] * d["wall_s"]
    print(f"tasks are boxes; the cluster ran them as {d['dask_tasks']} Dask tasks (the children of a box under "
          f"{distributed.BATCH_BELOW_S:g} s of CPU go together)")
    print(f"the cluster's worker-seconds ({d['workers']} × {d['wall_s']:.1f} s = {total:.1f} s): in tasks on CPU "
          f"{d['in_task_cpu_s']:.1f} s, in tasks waiting for a core {d['in_task_waiting_s']:.1f} s, idle before the first task "
          f"{d['ramp_up_s']:.1f} s, between tasks {d['gaps_s']:.1f} s, after the last {d['tail_s']:.1f} s"
          + (f"; the workers' own threads {d['worker_background_cpu_s']:.1f} s CPU" if "worker_background_cpu_s" in d else "")
          + f"; CPU per task {d['cpu_per_task_s'] / rows[0]['cpu_per_task_s']:.2f}× the serial run's")
    # speed-up = workers × (serial CPU per box / workers' CPU per box) × the rest: the first two factors are the
    # cores the machine gave (slower when both are busy), the rest is what Dask and the tree cost (idle, client CPU)
    cores = d["workers"] * rows[0]["cpu_per_task_s"] / d["cpu_per_task_s"]
    print(f"speed-up {speedup:.2f}x = {cores:.2f} cores' worth of this work ({d['workers']} × serial CPU per box / the workers' CPU "
          f"per box) × {speedup / cores:.2f} (what the cluster's overhead and idle time left of them)")
    if capacities:
        cap = statistics.median(c["ratio"] for c in capacities)
        print(f"machine capacity ({args.workers} CPU-bound processes at once vs one alone, pure-Python loop, before and after "
              f"each pair): " + ", ".join(f"{c['ratio']:.2f} ({c['min']:.2f}–{c['max']:.2f}, load {c['loadavg']:.1f})"
                                          for c in capacities)
              + f"; median {cap:.2f}: speed-up / capacity = {speedup / cap:.2f}")
    if len(pairs) > 1:
        print("speed-up of each pair: " + ", ".join(f"{x:.2f}x" for x in pairs))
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
        "rows": rows, "runs": {"serial": serial_rows, "dask": dask_rows}, "speedup": speedup, "pair_speedups": pairs,
        "cores_worth": cores, "cluster_efficiency": speedup / cores,
        "capacity": capacities, "identical": True,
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
