"""Determinism under coalescing: the verdict for an input does not depend on what ran before it, or whether it ran at all.

The node's latest-input-wins rule means a given input may be verified right after any other one,
by a worker that has run many jobs or a fresh one, or never. So: the engine run over a sequence of
inputs in order, in reverse, and only on the last input in a fresh worker process gives identical
results (every number, not just the verdict; reach's to rounding, 1e-12 relative: its step runs compiled or on
numpy, whichever the process has ready, with the same operations in another summation order, both sound); and
through the node a burst (coalesced) and the same inputs spaced out (each answered) end in the same final status,
the engine's.
"""

from __future__ import annotations

import math
import re
import time
from functools import partial
from typing import Any

from node_published import count, published_after
from rc_verifier_msgs.msg import VerificationStatus
from rclpy.parameter import Parameter

from rc_verifier.core.registry import get_problem
from rc_verifier.core.result import VerificationResult
from rc_verifier.core.spec_bounds import default_eps
from rc_verifier.core.verify import verify
from rc_verifier.inputs import to_float
from rc_verifier.ros.harness import FINAL, Session, VerifierClient, stamp
from rc_verifier.ros.node import VerifierNode
from rc_verifier.ros.worker import SLOT_TOPIC, Job, WorkerHandle

#: (kp, kd, lower, upper) on lane-keeping: verified, falsified, and verified by reach where the uniform search
#: is inconclusive (the node's default method, auto, goes on to reach)
SEQUENCE = [
    (1.0, 1.2, -0.3, 0.3),
    (-1.0, 0.0, -0.3, 0.3),
    (0.5, 0.5, -0.5, 0.5),
    (2.0, 2.0, -0.3, 0.3),
    (1.0, 1.2, -1.0, 1.0),
    (0.1, 0.1, -0.3, 0.3),
    (1.0, 1.2, -0.2, 0.2),
]
#: numbers of a result that depend on the machine's speed, not on the input
TIMING = ("wall_time",)


def comparable(result: dict[str, Any] | VerificationResult) -> dict[str, Any]:
    """The result's fields but its timings (a worker reply holds the typed result, verify() gives it too).

    Of auto's attempts, the method and verdict of each: their times, and a time-limited probe's count of
    simulations and best g, depend on the machine's speed.
    """
    fields = result if isinstance(result, dict) else result.to_dict()
    out = {k: v for k, v in fields.items() if k not in TIMING}
    out["attempts"] = [(a["method"], a["verdict"]) for a in out.get("attempts") or []]
    # "Methods tried (auto): uniform: inconclusive in 0.03 s; probe: no counterexample in 0.3 s; ..."
    out["claim"] = re.sub(r" in [0-9][0-9.e+-]* s(?=[;.])", " in … s", str(out.get("claim", "")))
    return out


#: how close two floats of the same input's results must be (reach's compiled and numpy steps differ in the last bits)
REL = 1e-12


def same(a: Any, b: Any) -> bool:
    """Equal, floats within REL (nested dicts, lists and tuples walked; NaN equals NaN)."""
    if isinstance(a, float) and isinstance(b, float):
        return (math.isnan(a) and math.isnan(b)) or a == b or math.isclose(a, b, rel_tol=REL, abs_tol=1e-300)
    if isinstance(a, dict) and isinstance(b, dict):
        return a.keys() == b.keys() and all(same(a[k], b[k]) for k in a)
    if isinstance(a, (list, tuple)) and isinstance(b, (list, tuple)):
        return len(a) == len(b) and all(same(x, y) for x, y in zip(a, b))
    return bool(a == b)


def run(kp: float, kd: float, lower: float, upper: float) -> dict[str, Any]:
    """The engine's result for one input, called as the worker calls it: with its configuration's ε (the problem's
    own, passed explicitly, so ``eps_source`` is "given" on both paths)."""
    problem = get_problem("lane-keeping").with_params({"kp": kp, "kd": kd}).with_input_box([lower], [upper])
    return comparable(verify(problem, default_eps(problem)[0]).to_dict())


def test_engine_results_do_not_depend_on_what_ran_before() -> None:
    """Forward, backward and alone in a fresh worker: the same result dict for every input."""
    forward = [run(*case) for case in SEQUENCE]
    backward = [run(*case) for case in reversed(SEQUENCE)][::-1]
    assert [(r["verdict"], r["method"]) for r in forward] == [
        ("verified", "uniform"),
        ("falsified", "uniform"),
        ("verified", "reach"),
        ("verified", "uniform"),
        ("falsified", "uniform"),
        ("verified", "reach"),
        ("verified", "uniform"),
    ]
    for case, a, b in zip(SEQUENCE, forward, backward):
        assert same(a, b), (case, a, b)
    handle = WorkerHandle("lane-keeping")
    try:
        kp, kd, lo, hi = SEQUENCE[-1]
        handle.submit(Job(1, "lane-keeping", {"kp": kp, "kd": kd}, ["w"], [lo], [hi], None, None, 2e7, SLOT_TOPIC))
        deadline = time.monotonic() + 30.0
        reply = None
        while reply is None and time.monotonic() < deadline:
            reply = next((r for r in handle.poll() if r.kind in ("result", "error", "cancelled")), None)
            time.sleep(0.01)
        assert reply is not None and reply.kind == "result" and reply.result is not None
        assert same(comparable(reply.result), forward[-1])  # only the last input, in a fresh process (the coalesced path)
    finally:
        handle.stop()


STATUS_FIELDS = (
    "verdict",
    "eps",
    "margin",
    "alpha_x",
    "alpha_u",
    "rc_lambda",
    "rc_gamma",
    "rc_sigma",
    "rc_lhs",
    "l_x",
    "l_u",
    "robustness",
    "nodes",
    "segments",
    "cells",
    "has_witness",
)


def status_key(msg: VerificationStatus) -> tuple:
    values = [getattr(msg, f) for f in STATUS_FIELDS]
    values += [list(msg.param_values), list(msg.input_lower), list(msg.input_upper), list(msg.witness.states), msg.witness.g]
    return tuple("nan" if isinstance(v, float) and math.isnan(v) else v for v in values)


def test_burst_and_spaced_inputs_end_in_the_same_verdict(session: Session) -> None:
    """The node answers the sequence spaced out (every input verified) and as a burst (coalesced): same final status."""
    node = VerifierNode(context=session.context, parameter_overrides=[Parameter("run_on_start", value=False)])
    session.add(node)
    client = VerifierClient(session)
    client.wait_connected()
    inputs = SEQUENCE[2:]  # verified (reach), verified, falsified, verified (reach), verified
    engine = [run(*case) for case in inputs]

    spaced: list[VerificationStatus] = []
    for i, (kp, kd, lo, hi) in enumerate(inputs):
        client.send_bounds(["w"], [lo], [hi], when=stamp(100 + i))
        client.send_params(["kp", "kd"], [kp, kd], when=stamp(100 + i))
        spaced.append(client.wait_until(partial(_answer, client, 100 + i), 20.0, f"the answer to input {i}"))
    for msg, expected in zip(spaced, engine):
        assert msg.verdict_label == expected["verdict"].upper(), msg.detail
        assert same(msg.robustness, to_float(expected["robustness"])), (msg.robustness, expected["robustness"])
        assert msg.segments == expected["counts"].get("segments", 0)  # reach counts steps, not segments

    mark = len(client.statuses)
    for i, (kp, kd, lo, hi) in enumerate(inputs):
        client.send_bounds(["w"], [lo], [hi], when=stamp(200 + i))
        client.send_params(["kp", "kd"], [kp, kd], when=stamp(200 + i))
    last = 200 + len(inputs) - 1
    burst = client.wait_until(lambda: _answer(client, last), 20.0, "the answer to the burst's last input")
    assert same(status_key(burst), status_key(spaced[-1]))
    finals = [m for m in client.statuses[mark:] if m.verdict in FINAL]
    assert len(finals) < len(inputs), "the burst was not coalesced"  # the point: fewer runs, same answer
    assert count(published_after(client, burst), "cancelled") >= 1


def _answer(client: VerifierClient, sec: int) -> VerificationStatus | None:
    """The final status answering the ControllerParams and DisturbanceBounds stamped ``sec``."""
    for m in reversed(client.statuses):
        if m.verdict in FINAL and m.params_stamp.sec == sec and m.bounds_stamp.sec == sec:
            return m
    return None
