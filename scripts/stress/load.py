#!/usr/bin/env python3
"""Load test of the rc_verifier node: flood it with ControllerParams from a second process, watch it stay responsive.

Three processes, all on the loopback (ROS_AUTOMATIC_DISCOVERY_RANGE=LOCALHOST) in a domain of their own:

* the node: ``.venv/lib/rc_verifier/node`` (what ``ros2 run rc_verifier node`` runs), logging to a temp dir;
* the flooder: this script's ``flood`` sub-command, publishing ``--rate`` messages a second for
  ``--duration`` seconds, paced, alternating verified gains (kp = 1, kd = 1.2) and falsified ones
  (kp = -1, kd = 0) at |w| <= 0.3; message i carries header.stamp.sec = i + 1 so that every status
  says which message it answers; ``--pattern mixed`` makes every third one bad (NaN) and adds
  DisturbanceBounds at a tenth of the rate;
* the monitor (this process): collects the statuses, asks ``/rc_verifier/get_parameters`` and sets
  ``cancel_grace`` (which starts no run) over the parameter services, subscribes a late joiner to the
  latched ``~/status`` every second, samples VmRSS of the node and its worker from ``/proc``.

At the end the node gets SIGINT (or SIGKILL mid-flood with ``--kill``); its MCAP log says how many
messages it received, which ones, and what it published. :func:`check` lists what went wrong;
``main`` prints a table and exits 1 if anything did. Everything stops by itself: the flood after
``--duration``, every wait after a bounded timeout, the node by SIGINT/SIGKILL.

    .venv/bin/python scripts/stress/load.py --rate 1000 --duration 10 [--json report.json]
"""

from __future__ import annotations

import argparse
import contextlib
import glob
import json
import math
import os
import shutil
import signal
import statistics
import subprocess
import sys
import tempfile
import threading
import time
from collections.abc import Iterator
from dataclasses import asdict, dataclass, field
from functools import partial
from pathlib import Path
from typing import Any

REPO = Path(__file__).resolve().parents[2]
NODE_EXE = Path(sys.prefix) / "lib" / "rc_verifier" / "node"
TARGET = "/rc_verifier"
#: lane-keeping at |w| <= 0.3 (the problem's default box): verified, resp. falsified, in about 0.1 s
VERIFIED_GAINS = (1.0, 1.2)
FALSIFIED_GAINS = (-1.0, 0.0)
BOUNDS_CHOICES = ((-0.3, 0.3), (-0.2, 0.2))


def gains_for(i: int, pattern: str, n: int) -> tuple[float, float]:
    """The gains of message ``i`` of ``n``: alternating verified/falsified; in 'mixed' every third but the last is NaN (refused)."""
    if pattern == "mixed" and i % 3 == 2 and i != n - 1:
        return (math.nan, 1.0)
    return VERIFIED_GAINS if i % 2 == 0 else FALSIFIED_GAINS


def shm_files() -> set[str]:
    return set(glob.glob("/dev/shm/fastrtps_*") + glob.glob("/dev/shm/sem.fastrtps_*"))


def _loopback_env(domain: int) -> dict[str, str]:
    return dict(os.environ, ROS_AUTOMATIC_DISCOVERY_RANGE="LOCALHOST", ROS_DOMAIN_ID=str(domain))


# ---------------------------------------------------------------------------------- the flooder


def flood(domain: int, rate: float, duration: float, out: str, pattern: str, linger: float) -> int:
    """The second process: publish ``rate * duration`` messages, paced; write what was sent as JSON to ``out``."""
    os.environ["ROS_AUTOMATIC_DISCOVERY_RANGE"] = "LOCALHOST"
    import rclpy
    from builtin_interfaces.msg import Time
    from rc_verifier_msgs.msg import ControllerParams, DisturbanceBounds
    from rclpy.context import Context
    from rclpy.node import Node
    from rclpy.signals import SignalHandlerOptions

    from rc_verifier.ros.node import INPUTS

    ctx = Context()
    rclpy.init(context=ctx, domain_id=domain, signal_handler_options=SignalHandlerOptions.NO)
    node = Node("rc_verifier_flooder", context=ctx)
    params_pub = node.create_publisher(ControllerParams, f"{TARGET}/controller_params", INPUTS)
    bounds_pub = node.create_publisher(DisturbanceBounds, f"{TARGET}/disturbance_bounds", INPUTS)
    deadline = time.monotonic() + 30.0
    while params_pub.get_subscription_count() == 0 or bounds_pub.get_subscription_count() == 0:
        if time.monotonic() > deadline:
            print("flooder: the node's subscriptions never matched", file=sys.stderr)
            return 1
        time.sleep(0.02)
    n = round(rate * duration)
    bounds_sent = 0
    last_bounds: list[float] = []
    lag = 0.0
    t0 = time.monotonic()
    for i in range(n):
        due = t0 + i / rate
        now = time.monotonic()
        while now < due:
            time.sleep(min(due - now, 0.0005))
            now = time.monotonic()
        lag = max(lag, now - due)
        kp, kd = gains_for(i, pattern, n)
        msg = ControllerParams(names=["kp", "kd"], values=[kp, kd])
        msg.header.stamp = Time(sec=i + 1, nanosec=0)
        params_pub.publish(msg)
        if pattern == "mixed" and i % 10 == 5:
            lo, hi = BOUNDS_CHOICES[bounds_sent % 2]
            b = DisturbanceBounds(names=["w"], lower=[lo], upper=[hi])
            b.header.stamp = Time(sec=i + 1, nanosec=1)
            bounds_pub.publish(b)
            bounds_sent += 1
            last_bounds = [lo, hi]
    t_last = time.monotonic()
    report = {
        "sent": n,
        "bounds_sent": bounds_sent,
        "last_bounds": last_bounds,
        "t_first": t0,
        "t_last": t_last,
        "elapsed": t_last - t0,
        "rate": (n - 1) / (t_last - t0) if n > 1 else 0.0,
        "max_lag": lag,
    }
    # a reliable writer keeps its samples only while it lives: give the node time to take the last ones
    time.sleep(linger)
    Path(out).write_text(json.dumps(report), encoding="utf-8")
    node.destroy_node()
    rclpy.try_shutdown(context=ctx)
    return 0


# ---------------------------------------------------------------------------------- the monitor


@dataclass
class Probe:
    """Latencies (s) of the services and the latched topic while the flood ran; failures say what."""

    get: list[float] = field(default_factory=list)
    set: list[float] = field(default_factory=list)
    late: list[float] = field(default_factory=list)
    failures: list[str] = field(default_factory=list)


@dataclass
class Sample:
    t: float  # s since the flood started
    node_kb: int
    worker_kb: int


def rss_kb(pid: int) -> int:
    """VmRSS of ``pid`` in kB (0 when it is gone)."""
    try:
        for line in Path(f"/proc/{pid}/status").read_text().splitlines():
            if line.startswith("VmRSS:"):
                return int(line.split()[1])
    except OSError:
        pass
    return 0


def children(pid: int) -> list[int]:
    out: list[int] = []
    for path in glob.glob(f"/proc/{pid}/task/*/children"):
        with contextlib.suppress(OSError):
            out += [int(p) for p in Path(path).read_text().split()]
    return out


def worker_pid(node_pid: int) -> int:
    """The worker: the node's child running rc_verifier's worker (not multiprocessing's resource tracker)."""
    for pid in children(node_pid):
        with contextlib.suppress(OSError):
            cmd = Path(f"/proc/{pid}/cmdline").read_bytes().replace(b"\0", b" ")
            if b"resource_tracker" not in cmd:
                return pid
    return 0


@dataclass
class LogStats:
    """What the node's MCAP log holds: inputs received (in order) and statuses published."""

    complete: bool = False
    error: str = ""
    params: list[tuple[int, list[float]]] = field(default_factory=list)  # (stamp sec, values)
    bounds: list[tuple[int, list[float], list[float]]] = field(default_factory=list)
    statuses: list[dict[str, Any]] = field(default_factory=list)
    summary: dict[str, str] = field(default_factory=dict)
    bytes_read: int = 0
    size: int = 0


def read_log(path: Path) -> LogStats:
    """Every complete record of the log (finalized or cut off), read without the summary section."""
    from mcap.exceptions import EndOfFile
    from mcap.records import Channel, Footer, Message, Metadata
    from mcap.stream_reader import StreamReader
    from rc_verifier_msgs.msg import ControllerParams, DisturbanceBounds, VerificationStatus
    from rclpy.serialization import deserialize_message

    stats = LogStats(size=path.stat().st_size)
    topics: dict[int, str] = {}
    with path.open("rb") as f:
        try:
            for record in StreamReader(f).records:
                if isinstance(record, Channel):
                    topics[record.id] = record.topic
                elif isinstance(record, Message):
                    topic = topics[record.channel_id]
                    if topic.endswith("/controller_params"):
                        m = deserialize_message(record.data, ControllerParams)
                        stats.params.append((m.header.stamp.sec, list(m.values)))
                    elif topic.endswith("/disturbance_bounds"):
                        b = deserialize_message(record.data, DisturbanceBounds)
                        stats.bounds.append((b.header.stamp.sec, list(b.lower), list(b.upper)))
                    elif topic == f"{TARGET}/status":
                        s = deserialize_message(record.data, VerificationStatus)
                        stats.statuses.append(
                            {
                                "verdict": s.verdict_label,
                                "run_id": s.run_id,
                                "params_seq": s.params_seq,
                                "bounds_seq": s.bounds_seq,
                                "params_stamp": s.params_stamp.sec,
                                "param_values": list(s.param_values),
                                "input_lower": list(s.input_lower),
                                "input_upper": list(s.input_upper),
                                "detail": s.detail[:300],
                            }
                        )
                elif isinstance(record, Metadata) and record.name == "rc_verifier.summary":
                    stats.summary = dict(record.metadata)
                elif isinstance(record, Footer):
                    stats.complete = True
                stats.bytes_read = f.tell()
        except EndOfFile:
            stats.error = "the file ends inside a record (cut off)"
        except Exception as exc:  # a torn chunk: decompression or unpacking fails
            stats.error = f"{type(exc).__name__}: {exc}"
    return stats


def log_caught_up(log_dir: Path, last: Any, n_sent: int) -> bool:
    """Whether the running node's log (flushed after every message) ends with ``last`` and that answers every input logged.

    That is: the last logged status is the monitor's last status, its params_seq/bounds_seq count every
    ControllerParams/DisturbanceBounds the node logged as received, and the flooder's last message (stamp
    ``n_sent``) is among them (keep-last queues never drop the newest sample).
    """
    logs = sorted(log_dir.glob("rc_verifier_*.mcap"))
    if not logs:
        return False
    stats = read_log(logs[0])
    if not stats.statuses or not stats.params:
        return False
    logged = stats.statuses[-1]
    return (
        logged["run_id"] == last.run_id
        and logged["verdict"] == last.verdict_label
        and logged["params_seq"] == len(stats.params)
        and logged["bounds_seq"] == len(stats.bounds)
        and stats.params[-1][0] == n_sent
    )


@contextlib.contextmanager
def node_process(domain: int, log_dir: str, *extra: str) -> Iterator[subprocess.Popen]:
    """The installed node as its own process; killed (and its shared-memory files removed) if still running at the end."""
    before = shm_files()
    out = open(Path(log_dir) / "node.out", "w")  # closed below
    cmd = [str(NODE_EXE), "--ros-args", "-p", f"log_dir:={log_dir}", *extra]
    proc = subprocess.Popen(cmd, env=_loopback_env(domain), stdout=out, stderr=subprocess.STDOUT)
    try:
        yield proc
    finally:
        killed = proc.poll() is None or proc.returncode == -signal.SIGKILL
        if proc.poll() is None:
            proc.kill()
            proc.wait()
        out.close()
        if killed:
            time.sleep(0.5)
            for path in shm_files() - before:  # a SIGKILLed participant cannot remove its own
                with contextlib.suppress(OSError):
                    os.unlink(path)


def _prober(domain: int, stop: threading.Event, probe: Probe) -> None:
    """Parameter get/set over the services every 0.1 s, a late joiner to ~/status every second.

    A participant of its own, spun by this thread alone: the probes neither wait behind the
    monitor's status collection nor touch an executor from another thread.
    """
    import rclpy
    from rc_verifier_msgs.msg import VerificationStatus
    from rclpy.context import Context
    from rclpy.executors import SingleThreadedExecutor
    from rclpy.node import Node
    from rclpy.parameter import Parameter
    from rclpy.parameter_client import AsyncParameterClient
    from rclpy.signals import SignalHandlerOptions

    from rc_verifier.ros.node import LATCHED

    ctx = Context()
    rclpy.init(context=ctx, domain_id=domain, signal_handler_options=SignalHandlerOptions.NO)
    node = Node("rc_verifier_load_prober", context=ctx)
    executor = SingleThreadedExecutor(context=ctx)
    executor.add_node(node)

    def wait(future: Any, timeout: float) -> Any:
        executor.spin_until_future_complete(future, timeout_sec=timeout)
        if not future.done():
            raise TimeoutError
        return future.result()

    try:
        params = AsyncParameterClient(node, TARGET)
        if not params.wait_for_services(timeout_sec=10.0):
            probe.failures.append("parameter services not found")
            return
        k = 0
        next_late = time.monotonic()
        while not stop.is_set():
            t = time.monotonic()
            try:
                got = wait(params.get_parameters(["eps", "cancel_grace"]), 10.0)
                probe.get.append(time.monotonic() - t)
                if len(got.values) != 2:
                    probe.failures.append(f"get_parameters answered {len(got.values)} values")
            except TimeoutError:
                probe.failures.append(f"get_parameters: no answer within 10 s (at {time.monotonic():.1f})")
            if k % 2 == 0:
                t = time.monotonic()
                try:
                    res = wait(params.set_parameters([Parameter("cancel_grace", value=2.0 + (k // 2) % 2)]), 10.0)
                    probe.set.append(time.monotonic() - t)
                    if not all(r.successful for r in res.results):
                        probe.failures.append(f"set cancel_grace refused: {[r.reason for r in res.results]}")
                except TimeoutError:
                    probe.failures.append(f"set_parameters: no answer within 10 s (at {time.monotonic():.1f})")
            if time.monotonic() >= next_late:
                next_late += 1.0
                got_one: list[float] = []
                t = time.monotonic()
                sub = node.create_subscription(VerificationStatus, f"{TARGET}/status", partial(_stamp_into, got_one), LATCHED)
                deadline = t + 5.0
                while not got_one and time.monotonic() < deadline:
                    executor.spin_once(timeout_sec=0.05)
                if got_one:
                    probe.late.append(got_one[0] - t)
                else:
                    probe.failures.append(f"a late subscriber got no latched status within 5 s (at {time.monotonic():.1f})")
                node.destroy_subscription(sub)
            k += 1
            stop.wait(0.1)
    finally:
        executor.shutdown(timeout_sec=1.0)
        node.destroy_node()
        rclpy.try_shutdown(context=ctx)


def _stamp_into(into: list[float], _msg: Any) -> None:
    into.append(time.monotonic())


def _sampler(node_pid: int, t0: list[float], stop: threading.Event, samples: list[Sample]) -> None:
    wpid = 0
    while not stop.is_set():
        wpid = wpid if wpid and rss_kb(wpid) else worker_pid(node_pid)
        samples.append(Sample(time.monotonic() - t0[0], rss_kb(node_pid), rss_kb(wpid) if wpid else 0))
        stop.wait(0.25)


def expected_verdict(params: list[float], lower: float, upper: float) -> str:
    """The engine's own verdict for lane-keeping with these gains and |w| bounds (what the node must publish)."""
    from rc_verifier.core.registry import get_problem
    from rc_verifier.core.verify import verify

    problem = get_problem("lane-keeping").with_params({"kp": params[0], "kd": params[1]}).with_input_box([lower], [upper])
    return verify(problem).verdict.value.upper()


def run_load(
    rate: float = 1000.0, duration: float = 10.0, pattern: str = "alternate", kill_at: float | None = None, keep: bool = False
) -> dict[str, Any]:
    """One load run; returns the report (see :func:`check` for what must hold). ``keep``: leave the log directory."""
    from rc_verifier.ros.harness import FINAL, Session, VerifierClient, lease_domain

    lease = lease_domain()  # machine-wide: concurrent runs (two `make stress`, or one next to `make test`) never share it
    domain = lease.domain_id
    tmp = tempfile.mkdtemp(prefix="rc_verifier_load_")
    report: dict[str, Any] = {"rate_asked": rate, "duration": duration, "pattern": pattern, "domain": domain, "log_dir": tmp}
    with node_process(domain, tmp) as proc:
        session = Session(domain, discovery="LOCALHOST")
        try:
            client = VerifierClient(session, name="rc_verifier_load_monitor")
            client.wait_connected(timeout=30.0)
            client.wait_final(run_id=1, timeout=30.0)
            flood_out = Path(tmp) / "flood.json"
            cmd = [sys.executable, __file__, "flood", "--domain", str(domain), "--rate", str(rate), "--duration", str(duration)]
            cmd += ["--out", str(flood_out), "--pattern", pattern, "--linger", "1.0" if kill_at is None else "0.2"]
            probe, samples = Probe(), list[Sample]()
            stop = threading.Event()
            t0 = [time.monotonic()]
            threads = [
                threading.Thread(target=_prober, args=(domain, stop, probe), daemon=True),
                threading.Thread(target=_sampler, args=(proc.pid, t0, stop, samples), daemon=True),
            ]
            for th in threads:
                th.start()
            flooder = subprocess.Popen(cmd, env=_loopback_env(domain))
            killed_at = None
            if kill_at is not None:
                time.sleep(kill_at + 1.0)  # the flooder takes about a second to start and match
                wpid = worker_pid(proc.pid)
                proc.kill()
                killed_at = time.monotonic()
                proc.wait()
                report["worker_pid"] = wpid
                deadline = time.monotonic() + 5.0
                while wpid and rss_kb(wpid) and time.monotonic() < deadline:
                    time.sleep(0.05)
                report["worker_exit_after_kill_s"] = time.monotonic() - killed_at if wpid and not rss_kb(wpid) else None
            try:
                flooder.wait(timeout=duration + 60.0)
            except subprocess.TimeoutExpired:
                flooder.kill()
                flooder.wait()
            sent = json.loads(flood_out.read_text()) if flood_out.exists() else {}
            report["flood"] = sent
            if kill_at is None and sent:
                # the final verdict: the last status, once no new one has come for a second and the node's log has
                # caught up with it (the node publishes first, then logs; a backlog of inputs may still be in its
                # queue): bounded, so that a node that never answers fails check() instead of hanging here
                t_wait = time.monotonic()
                deadline = t_wait + 60.0
                caught_up = False
                while time.monotonic() < deadline:
                    with client._cond:
                        quiet = client.received and time.monotonic() - client.received[-1] > 1.0
                        last = client.statuses[-1] if client.statuses else None
                    if quiet and last is not None and last.verdict in FINAL:
                        caught_up = log_caught_up(Path(tmp), last, sent["sent"])
                        if caught_up:
                            break
                        time.sleep(0.2)  # reading the log costs: not every 50 ms
                    time.sleep(0.05)
                report["log_catch_up"] = {"ok": caught_up, "waited_s": time.monotonic() - t_wait}
                with client._cond:
                    final = client.statuses[-1]
                    final_at = client.received[-1]
                    n_status = len(client.statuses)
                    first_final = next(
                        (t for m, t in zip(client.statuses, client.received) if m.verdict in FINAL and m.params_seq == final.params_seq),
                        final_at,
                    )
                report["final"] = {
                    "verdict": final.verdict_label,
                    "run_id": final.run_id,
                    "params_seq": final.params_seq,
                    "params_stamp": final.params_stamp.sec,
                    "bounds_seq": final.bounds_seq,
                    "param_values": list(final.param_values),
                    "input_lower": list(final.input_lower),
                    "input_upper": list(final.input_upper),
                    "detail": final.detail[:300],
                    "latency_after_last_message_s": first_final - sent["t_last"],
                }
                report["statuses_seen_by_monitor"] = n_status
            stop.set()
            for th in threads:
                th.join(timeout=15.0)
            if kill_at is None:
                code, took = _sigint(proc)
                report["exit_code"], report["exit_s"] = code, took
            else:
                report["killed_at_s"] = kill_at
                report["exit_code"] = proc.returncode
        finally:
            session.close()
    report["probe"] = asdict(probe)
    report["rss"] = [asdict(s) for s in samples]
    logs = sorted(Path(tmp).glob("rc_verifier_*.mcap"))
    if logs:
        stats = read_log(logs[0])
        report["log"] = {
            "path": str(logs[0]),
            "complete": stats.complete,
            "error": stats.error,
            "bytes_read": stats.bytes_read,
            "size": stats.size,
            "params_received": len(stats.params),
            "last_params_stamp": stats.params[-1][0] if stats.params else 0,
            "params_stamps_increasing": all(a[0] < b[0] for a, b in zip(stats.params, stats.params[1:])),
            "bounds_received": len(stats.bounds),
            "statuses": len(stats.statuses),
            "running": sum(s["verdict"] == "RUNNING" for s in stats.statuses),
            "finals": sum(s["verdict"] != "RUNNING" for s in stats.statuses),
            "errors": sum(s["verdict"] == "ERROR" for s in stats.statuses),
            "last_status": stats.statuses[-1] if stats.statuses else None,
            "summary": stats.summary,
        }
        if kill_at is not None:
            report["torn_readers"] = torn_readers(logs[0])
        good = [(sec, v) for sec, v in stats.params if all(math.isfinite(x) for x in v)]
        if good and kill_at is None:
            lower, upper = (stats.bounds[-1][1][0], stats.bounds[-1][2][0]) if stats.bounds else (-0.3, 0.3)
            report["expected"] = {
                "last_good_params_stamp": good[-1][0],
                "params": good[-1][1],
                "bounds": [lower, upper],
                "verdict": expected_verdict(good[-1][1], lower, upper),
            }
    lease.release()
    if not keep:
        shutil.rmtree(tmp, ignore_errors=True)
        report["log_dir"] = f"{tmp} (removed; --keep keeps it)"
    return report


def _sigint(proc: subprocess.Popen) -> tuple[int | None, float]:
    sent = time.monotonic()
    proc.send_signal(signal.SIGINT)
    try:
        return proc.wait(timeout=10.0), time.monotonic() - sent
    except subprocess.TimeoutExpired:
        return None, time.monotonic() - sent


def percentile(values: list[float], q: float) -> float:
    if not values:
        return math.nan
    ordered = sorted(values)
    return ordered[min(len(ordered) - 1, int(q * len(ordered)))]


#: what "bounded" means here (2-core CI machines; measured values are far below)
MAX_SERVICE_LATENCY_S = 2.0
MAX_LATE_JOINER_S = 2.0
MAX_FINAL_LATENCY_S = 5.0
MAX_RSS_GROWTH_MB = 100.0


def rss_growth_mb(report: dict[str, Any]) -> float:
    """Node RSS growth from the first second of the flood to its last second, in MB."""
    samples = report["rss"]
    duration = report["duration"]
    early = [s["node_kb"] for s in samples if 0.5 <= s["t"] <= 2.0 and s["node_kb"]]
    late = [s["node_kb"] for s in samples if duration - 1.0 <= s["t"] <= duration + 1.0 and s["node_kb"]]
    if not early or not late:
        return math.nan
    return (statistics.mean(late) - statistics.mean(early)) / 1024.0


def check(report: dict[str, Any]) -> list[str]:
    """What went wrong in a run of :func:`run_load` without ``kill_at``; empty when everything held."""
    bad: list[str] = []
    flood_ = report.get("flood") or {}
    log = report.get("log") or {}
    final = report.get("final") or {}
    expected = report.get("expected") or {}
    probe = report["probe"]
    if not flood_:
        return ["the flooder wrote no report"]
    if flood_["rate"] < 0.98 * report["rate_asked"]:
        bad.append(f"sent at {flood_['rate']:.0f}/s, below {report['rate_asked']:.0f}/s")
    if not log.get("complete"):
        bad.append(f"the MCAP log is not finalized: {log.get('error')}")
    if final.get("params_seq") != log.get("params_received"):
        bad.append(f"final status answers params_seq {final.get('params_seq')}, the node received {log.get('params_received')}")
    if expected and final.get("params_stamp") != expected["last_good_params_stamp"]:
        bad.append(f"final status answers message {final.get('params_stamp')}, the last good one received is {expected['last_good_params_stamp']}")
    if log.get("last_params_stamp") != flood_["sent"]:
        bad.append(f"the last message sent ({flood_['sent']}) was not received (last received {log.get('last_params_stamp')})")
    if expected and final.get("verdict") != expected["verdict"]:
        bad.append(f"final verdict {final.get('verdict')}, the engine says {expected['verdict']}")
    if expected and final.get("param_values") != expected["params"]:
        bad.append(f"final status used {final.get('param_values')}, the last good input was {expected['params']}")
    last = log.get("last_status") or {}
    if last.get("run_id") != final.get("run_id") or last.get("verdict") != final.get("verdict"):
        bad.append(f"the last logged status {last} is not the final one")
    if not (report.get("log_catch_up") or {}).get("ok"):
        bad.append(f"the node's log never caught up with the last status seen: {report.get('log_catch_up')}")
    if final.get("latency_after_last_message_s", math.inf) > MAX_FINAL_LATENCY_S:
        bad.append(f"final verdict {final.get('latency_after_last_message_s'):.2f} s after the last message")
    bad += probe["failures"]
    for key, limit in (("get", MAX_SERVICE_LATENCY_S), ("set", MAX_SERVICE_LATENCY_S), ("late", MAX_LATE_JOINER_S)):
        values = probe[key]
        if not values:
            bad.append(f"no {key} probe answered")
        elif max(values) > limit:
            bad.append(f"{key} latency up to {max(values):.2f} s (> {limit} s)")
    growth = rss_growth_mb(report)
    if not growth <= MAX_RSS_GROWTH_MB:
        bad.append(f"node RSS grew by {growth:.0f} MB during the flood")
    if report.get("exit_code") != 0 or report.get("exit_s", math.inf) > 2.0:
        bad.append(f"SIGINT: exit code {report.get('exit_code')} after {report.get('exit_s', math.nan):.2f} s")
    if report["pattern"] == "alternate" and log.get("errors"):
        bad.append(f"{log['errors']} ERROR statuses for good inputs")
    return bad


#: a worker whose node was SIGKILLed must notice within this (it checks its parent every 0.5 s)
MAX_ORPHAN_S = 3.0


def check_kill(report: dict[str, Any]) -> list[str]:
    """What went wrong in a run with ``kill_at``: the cut-off log must yield every complete record, the worker must go."""
    bad: list[str] = []
    log = report.get("log") or {}
    if not log:
        return ["no MCAP log"]
    if log["complete"]:
        bad.append("a SIGKILLed node left a finalized log (was it killed?)")
    if log["size"] - log["bytes_read"] > 64 * 1024:
        bad.append(f"only {log['bytes_read']} of {log['size']} bytes were readable")
    if log["params_received"] < 10 or not log["params_stamps_increasing"]:
        bad.append(f"{log['params_received']} inputs read back (increasing: {log['params_stamps_increasing']})")
    if log["statuses"] < 10:
        bad.append(f"only {log['statuses']} statuses read back")
    torn = report.get("torn_readers") or {}
    if not torn.get("bagio_messages"):
        bad.append(f"rc_verifier.bagio read nothing: {torn}")
    if report.get("worker_exit_after_kill_s") is None or report["worker_exit_after_kill_s"] > MAX_ORPHAN_S:
        bad.append(f"the worker outlived its SIGKILLed node: {report.get('worker_exit_after_kill_s')}")
    if report.get("exit_code") != -signal.SIGKILL:
        bad.append(f"exit code {report.get('exit_code')}, expected -9")
    return bad


def torn_readers(path: Path) -> dict[str, Any]:
    """What the other readers make of a cut-off log: rosbags (needs the summary) and the project's bagio."""
    out: dict[str, Any] = {}
    try:
        from rosbags.highlevel import AnyReader

        with AnyReader([path]) as reader:
            out["rosbags_messages"] = sum(1 for _ in reader.messages())
    except Exception as exc:
        out["rosbags_error"] = f"{type(exc).__name__}: {exc}"[:200]
    try:
        from rc_verifier.bagio import BagReader

        bag = BagReader(path)
        out["bagio_messages"] = len(bag.records)
        out["bagio_truncation"] = bag.truncation.describe() if bag.truncation else None
    except Exception as exc:
        out["bagio_error"] = f"{type(exc).__name__}: {exc}"[:200]
    return out


def table(report: dict[str, Any]) -> str:
    """The measured numbers as a Markdown table."""
    f, log, final, probe = report.get("flood", {}), report.get("log", {}), report.get("final", {}), report["probe"]
    summary = log.get("summary", {})
    rss = report["rss"]
    node_mb = [s["node_kb"] / 1024 for s in rss if s["node_kb"]]
    worker_mb = [s["worker_kb"] / 1024 for s in rss if s["worker_kb"]]
    rows = [
        ("pattern", report["pattern"]),
        ("messages sent (ControllerParams)", f"{f.get('sent', 0)} in {f.get('elapsed', math.nan):.2f} s = {f.get('rate', math.nan):.0f}/s"),
        ("DisturbanceBounds sent", str(f.get("bounds_sent", 0))),
        ("received by the node (MCAP log)", f"{log.get('params_received')} params, {log.get('bounds_received')} bounds"),
        ("dropped (sent - received)", str(f.get("sent", 0) - (log.get("params_received") or 0))),
        ("runs started / verdicts / cancelled (node counters)", " / ".join(str(summary.get(k)) for k in ("runs_started", "verdicts", "cancelled"))),
        ("input errors (node counter)", str(summary.get("input_errors"))),
        ("statuses published (log): RUNNING / final", f"{log.get('running')} / {log.get('finals')}"),
        ("superseded runs (started, never answered)", str((log.get("running") or 0) - (log.get("finals") or 0) + (log.get("errors") or 0))),
        ("final status", f"{final.get('verdict')} run {final.get('run_id')}, params_seq {final.get('params_seq')}, msg #{final.get('params_stamp')}"),
        ("expected (engine on the last good input)", str((report.get("expected") or {}).get("verdict"))),
        ("final verdict latency after the last message", f"{final.get('latency_after_last_message_s', math.nan) * 1000:.0f} ms"),
        ("get_parameters latency p50 / p95 / max (n)", _lat(probe["get"])),
        ("set_parameters latency p50 / p95 / max (n)", _lat(probe["set"])),
        ("late joiner gets latched status p50 / max (n)", _lat(probe["late"], p95=False)),
        ("node RSS MB: start / max / end", f"{_first(node_mb):.0f} / {max(node_mb, default=0):.0f} / {_last(node_mb):.0f}"),
        ("node RSS growth during the flood (MB)", f"{rss_growth_mb(report):+.1f}"),
        ("worker RSS MB: start / max / end", f"{_first(worker_mb):.0f} / {max(worker_mb, default=0):.0f} / {_last(worker_mb):.0f}"),
        ("node log caught up with the final status (waited after the flood)", _catch_up(report)),
        ("SIGINT exit (code, s)", f"{report.get('exit_code')}, {report.get('exit_s', math.nan):.2f}"),
        ("MCAP log", f"{'finalized' if log.get('complete') else 'NOT finalized'}, {log.get('size', 0) / 1e6:.1f} MB, {log.get('statuses')} statuses"),
    ]
    width = max(len(k) for k, _ in rows)
    lines = [f"| {'quantity':<{width}} | value |", f"|{'-' * (width + 2)}|-------|"]
    lines += [f"| {k:<{width}} | {v} |" for k, v in rows]
    return "\n".join(lines)


def rss_timeline(report: dict[str, Any], step: float = 1.0) -> str:
    """RSS over time, one row per ``step`` seconds."""
    rows, next_t = ["| t (s) | node RSS (MB) | worker RSS (MB) |", "|---|---|---|"], -math.inf
    for s in report["rss"]:
        if s["t"] >= next_t:
            rows.append(f"| {s['t']:.1f} | {s['node_kb'] / 1024:.1f} | {s['worker_kb'] / 1024:.1f} |")
            next_t = s["t"] + step
    return "\n".join(rows)


def _catch_up(report: dict[str, Any]) -> str:
    c = report.get("log_catch_up") or {}
    return f"{'yes' if c.get('ok') else 'NO'} ({c.get('waited_s', math.nan):.2f} s)"


def _first(v: list[float]) -> float:
    return v[0] if v else math.nan


def _last(v: list[float]) -> float:
    return v[-1] if v else math.nan


def _lat(values: list[float], p95: bool = True) -> str:
    if not values:
        return "none"
    mid = f" / {percentile(values, 0.95) * 1000:.1f}" if p95 else ""
    return f"{statistics.median(values) * 1000:.1f}{mid} / {max(values) * 1000:.1f} ms ({len(values)})"


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    sub = parser.add_subparsers(dest="command")
    f = sub.add_parser("flood", help="(the second process) publish the messages")
    f.add_argument("--domain", type=int, required=True)
    f.add_argument("--out", required=True)
    for p in (parser, f):
        p.add_argument("--rate", type=float, default=1000.0)
        p.add_argument("--duration", type=float, default=10.0)
        p.add_argument("--pattern", choices=["alternate", "mixed"], default="alternate")
    f.add_argument("--linger", type=float, default=1.0)
    parser.add_argument("--json", help="also write the report to this file")
    parser.add_argument("--keep", action="store_true", help="keep the node's log directory")
    parser.add_argument("--kill", type=float, metavar="S", help="SIGKILL the node S seconds into the flood instead of SIGINT at the end")
    args = parser.parse_args(argv)
    if args.command == "flood":
        return flood(args.domain, args.rate, args.duration, args.out, args.pattern, args.linger)
    report = run_load(args.rate, args.duration, args.pattern, kill_at=args.kill, keep=args.keep)
    if args.json:
        Path(args.json).write_text(json.dumps(report, indent=1), encoding="utf-8")
    if args.kill is None:
        print(table(report))
        print()
        print(rss_timeline(report))
        problems = check(report)
    else:
        print(json.dumps({k: report.get(k) for k in ("log", "torn_readers", "worker_exit_after_kill_s", "exit_code")}, indent=1))
        problems = check_kill(report)
    for problem in problems:
        print(f"FAIL: {problem}")
    return 1 if problems else 0


if __name__ == "__main__":
    sys.exit(main())
