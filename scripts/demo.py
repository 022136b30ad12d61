"""Demo of the rc_verifier node (``make demo``): a sequence of controller/disturbance changes, one verdict line each.

Starts the installed node as its own process on the lane-keeping problem (launch_scripts/
rc_verifier.params.yaml, MCAP log in ./mcap_logs), talks to it over DDS on the loopback only
(ROS_AUTOMATIC_DISCOVERY_RANGE=LOCALHOST, ROS_DOMAIN_ID from the environment or a free one), then
stops it with SIGINT and prints where the run log is.

Then the follow-the-controller run: the example controller node (``/lane_controller``, gains ``kp``/``kd``
as ROS parameters) and the node with ``controller_node:=/lane_controller`` as processes; the gains are
changed with ``scripts/set_controller_param.py`` (what ``ros2 param set`` does) and each change gets its
verdict. Exit code 0 when every step got the verdict it expects, 1 otherwise. Takes about 20 s.
"""

from __future__ import annotations

import argparse
import os
import subprocess
import sys
import time
from pathlib import Path

from rc_verifier_msgs.msg import VerificationStatus

from rc_verifier.ros.harness import Session, VerifierClient, next_domain_id, node_command, start_node_process, stop_node_process

REPO = Path(__file__).resolve().parents[1]
PARAMS = REPO / "launch_scripts" / "rc_verifier.params.yaml"

#: (what the step is, ControllerParams (kp, kd) or None, crosswind bound |w| or None, expected verdict)
STEPS: list[tuple[str, tuple[float, float] | None, float | None, str]] = [
    ("tuned PD, light crosswind", None, None, "VERIFIED"),  # the start-up run on the YAML defaults
    ("tuned PD, strong gusts", None, 1.0, "FALSIFIED"),
    # soft gains: the uniform search alone is inconclusive here (its RC dispersions are over budget); auto then
    # proves it set-based (reach), with the margin the worst case leaves (0.034 m, 8 extreme gust sequences)
    ("soft gains, moderate gusts", (0.5, 0.5), 0.5, "VERIFIED"),
    ("weak gains, storm", (0.1, 0.1), 1.5, "FALSIFIED"),
    ("a NaN gain (bad input)", (float("nan"), 1.2), None, "ERROR"),
    ("tuned PD again, light crosswind", (1.0, 1.2), 0.3, "VERIFIED"),
]


def witness_summary(msg: VerificationStatus) -> str:
    """One line: robustness, the worst lateral offset and the crosswind sequence that produces it."""
    w = msg.witness
    if not msg.has_witness or not w.times:
        return ""
    n, m = len(w.state_names), len(w.input_names)
    e = [w.states[k * n] for k in range(len(w.times))]
    worst = max(range(len(e)), key=lambda k: abs(e[k]))
    gusts: list[float] = []
    for k in range(len(w.times)):
        value = round(w.inputs[k * m], 4) if m else 0.0
        if not gusts or gusts[-1] != value:
            gusts.append(value)
    kind = "genuine" if w.genuine else "relaxed"
    return (
        f"{kind} witness g={w.g:+.3f}: {w.state_names[0]} reaches {e[worst]:+.3f} m at t={w.times[worst]:.2f} s "
        f"under {w.input_names[0] if m else 'no input'} = {', '.join(f'{g:+.2f}' for g in gusts)}"
    )


def line(t: float, step: str, msg: VerificationStatus) -> str:
    params = ", ".join(f"{k}={v:g}" for k, v in zip(msg.param_names, msg.param_values))
    box = ", ".join(f"{k}∈[{lo:g}, {hi:g}]" for k, lo, hi in zip(msg.input_names, msg.input_lower, msg.input_upper))
    head = f"[{t:5.2f} s] run {msg.run_id:2d} {msg.verdict_label:<12} {step:<32} ({params}; {box})"
    if msg.verdict == VerificationStatus.ERROR:
        return f"{head}\n          -> {msg.detail.split('; input ignored')[0]}"
    work = f"{msg.segments} segments" if msg.method in ("uniform", "adaptive", "") else f"by {msg.method}"
    extra = witness_summary(msg) or f"proven g >= {msg.robustness:.3f} for every trajectory (eps {msg.eps:g}), {work}"
    return f"{head} in {msg.compute_time:.2f} s\n          -> {extra}"


#: follow-the-controller steps: (what, `ros2 param set` arguments or None for the start-up read, expected verdict)
FOLLOW_STEPS: list[tuple[str, list[str] | None, str]] = [
    ("read at start-up: kp=1, kd=1.2", None, "VERIFIED"),
    ("ros2 param set kp 0, kd -1 (unstable)", ["kp", "0.0", "kd", "-1.0"], "FALSIFIED"),
    ("ros2 param set kp 1, kd 1.2 (tuned)", ["kp", "1.0", "kd", "1.2"], "VERIFIED"),
]


def installed_or_module(executable: str, module: str) -> list[str]:
    """The installed console script (lib/rc_verifier/<executable>), else ``python -m <module>``."""
    launcher = os.path.join(sys.prefix, "lib", "rc_verifier", executable)
    return [launcher] if os.access(launcher, os.X_OK) else [sys.executable, "-m", module]


def follow_controller(domain: int, log_dir: str, timeout: float, started: float) -> bool:
    """The node follows /lane_controller's parameters; each `ros2 param set` (through rclpy) gets a verdict."""
    print("follow the controller: example controller /lane_controller + node -p controller_node:=/lane_controller")
    env = dict(os.environ, ROS_AUTOMATIC_DISCOVERY_RANGE="LOCALHOST", ROS_DOMAIN_ID=str(domain))
    ctrl = start_node_process(
        domain, installed_or_module("example_controller", "rc_verifier.ros.example_controller"),
        stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True,
    )
    cmd = node_command(str(PARAMS), log_dir, "-p", "controller_node:=/lane_controller", "-p", "run_on_start:=false")
    proc = start_node_process(domain, cmd, stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True)
    session = Session(domain, discovery="LOCALHOST")
    ok = True
    try:
        client = VerifierClient(session, name="rc_verifier_demo_follow")
        client.wait_connected(timeout=20.0)
        for step, pairs, expected in FOLLOW_STEPS:
            want = {"kp": 1.0, "kd": 1.2}
            if pairs is not None:
                want = {pairs[i]: float(pairs[i + 1]) for i in range(0, len(pairs), 2)}
                setter = [sys.executable, str(REPO / "scripts" / "set_controller_param.py"), "/lane_controller", *pairs]
                subprocess.run(setter, env=env, check=True, stdout=subprocess.DEVNULL, timeout=timeout)

            def answered(want: dict[str, float] = want) -> VerificationStatus | None:
                msg = client.final()
                return msg if msg is not None and msg.run_id and dict(zip(msg.param_names, msg.param_values)) == want else None

            msg = client.wait_until(answered, timeout, f"a verdict for {want}")
            print(line(time.monotonic() - started, step, msg), flush=True)
            if msg.verdict_label != expected:
                print(f"          !! expected {expected}", flush=True)
                ok = False
    except (TimeoutError, subprocess.SubprocessError) as exc:
        print(f"demo: {exc}", file=sys.stderr)
        ok = False
    finally:
        session.close()
        code, took = stop_node_process(proc)
        ctrl_code, _ = stop_node_process(ctrl)
    print(f"node stopped by SIGINT in {took:.2f} s (exit code {code}); example controller exit code {ctrl_code}")
    if code != 0 or ctrl_code != 0:
        for p in (proc, ctrl):
            print(p.stdout.read() if p.stdout else "", file=sys.stderr)
    return ok and code == 0 and ctrl_code == 0


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--log-dir", default="mcap_logs", help="MCAP run log directory (default: ./mcap_logs)")
    parser.add_argument("--timeout", type=float, default=20.0, help="seconds to wait for each verdict")
    args = parser.parse_args(argv)
    log_dir = os.path.abspath(args.log_dir)
    domain = int(os.environ.get("ROS_DOMAIN_ID") or next_domain_id())
    started = time.monotonic()
    print(f"rc_verifier demo: lane-keeping (e' = v, v' = -kp e - kd v + w; stay within 0.5 m for 1.5 s), domain {domain}")
    proc = start_node_process(
        domain, node_command(str(PARAMS), log_dir), stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True
    )
    session = Session(domain, discovery="LOCALHOST")
    ok = True
    try:
        client = VerifierClient(session, name="rc_verifier_demo")
        client.wait_connected(timeout=20.0)
        for step, gains, bound, expected in STEPS:
            seqs: dict[str, int] = {}
            if bound is not None:
                seqs["bounds_seq"] = client.send_bounds(["w"], [-bound], [bound])
            if gains is not None:
                seqs["params_seq"] = client.send_params(["kp", "kd"], list(gains))
            msg = client.wait_final(timeout=args.timeout, **(seqs or {"run_id": 1}))
            print(line(time.monotonic() - started, step, msg), flush=True)
            if msg.verdict_label != expected:
                print(f"          !! expected {expected}", flush=True)
                ok = False
    except TimeoutError as exc:
        print(f"demo: {exc}", file=sys.stderr)
        ok = False
    finally:
        session.close()
        code, took = stop_node_process(proc)
        output = proc.stdout.read() if proc.stdout else ""
    log = next((ln.split("run log ", 1)[1] for ln in output.splitlines() if ln.startswith("rc_verifier: run log ")), "")
    print(f"node stopped by SIGINT in {took:.2f} s (exit code {code}); MCAP run log: {log or 'none'}")
    if code != 0:
        print(output, file=sys.stderr)
    followed = follow_controller(domain, log_dir, args.timeout, started)
    return 0 if ok and code == 0 and followed else 1


if __name__ == "__main__":
    sys.exit(main())
