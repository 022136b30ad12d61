"""Pieces of the ROS shell without DDS: message conversion and validation, and the worker process."""

from __future__ import annotations

import math
import time
from collections.abc import Iterator

import pytest
from builtin_interfaces.msg import Time
from rc_verifier_msgs.msg import VerificationStatus

from rc_verifier.core.registry import get_problem
from rc_verifier.core.verify import verify
from rc_verifier.ros import convert
from rc_verifier.ros.convert import InputFieldError
from rc_verifier.ros.worker import SLOT_TOPIC, Job, Reply, WorkerHandle


@pytest.fixture(scope="module")
def falsified() -> dict:
    problem = get_problem("lane-keeping").with_input_box([-1.0], [1.0])
    return verify(problem).to_dict()


def test_to_float_reads_the_result_dict_encoding() -> None:
    assert math.isnan(convert.to_float("nan")) and convert.to_float("-inf") == -math.inf
    assert math.isnan(convert.to_float(None)) and convert.to_float(2) == 2.0
    assert convert.to_count("inf") == 0 and convert.to_count(7.0) == 7 and convert.to_count(None) == 0


def test_status_from_result(falsified: dict) -> None:
    msg = convert.status_from_result(falsified)
    assert msg.verdict == VerificationStatus.FALSIFIED and msg.verdict_label == "FALSIFIED"
    assert msg.detail == falsified["message"] and msg.eps == falsified["eps"]
    assert msg.margin == falsified["margin"]["total"] and msg.rc_lambda == falsified["lambda"]
    assert msg.rc_sigma == falsified["sigma"] and msg.l_x == falsified["L_x"] and msg.lipschitz_source
    assert msg.compute_time == falsified["wall_time"] and msg.cells == falsified["counts"]["cells"]
    assert list(msg.param_names) == ["kp", "kd"] and list(msg.input_names) == ["w"]
    w = falsified["witness"]
    assert msg.has_witness and msg.witness.genuine and msg.witness.g == w["g"]
    assert list(msg.witness.states) == [v for row in w["states"] for v in row]  # row-major
    assert len(msg.witness.inputs) == len(w["times"])


def test_witness_path_uses_plot_xy(falsified: dict) -> None:
    w = falsified["witness"]
    path = convert.witness_path(w, ("v", "e"), "odom", Time(sec=10))
    assert path.header.frame_id == "odom" and len(path.poses) == len(w["times"])
    last = path.poses[-1]
    assert last.pose.position.x == w["states"][-1][1] and last.pose.position.y == w["states"][-1][0]
    assert last.header.stamp.sec == 10 + int(w["times"][-1]) and last.pose.orientation.w == 1.0
    assert convert.witness_path(None, ("e", "v"), "map", Time()).poses == []
    assert convert.plot_columns(["x"], None) == (None, 0)  # one state: x over time


@pytest.mark.parametrize(
    ("names", "values", "field"),
    [
        (["kp"], [math.nan], "ControllerParams.values[0] (kp)"),
        (["kp", "kd"], [1.0], "ControllerParams.values"),
        (["zz"], [1.0], "ControllerParams.names[0]"),
        ([""], [1.0], "ControllerParams.names[0]"),
        ([], [], "ControllerParams"),
    ],
)
def test_params_validation_names_the_field(names: list, values: list, field: str) -> None:
    with pytest.raises(InputFieldError) as err:
        convert.params_from_msg(names, values, ["kp", "kd"], "lane-keeping")
    assert err.value.field == field and str(err.value).startswith(field)


def test_bounds_validation() -> None:
    ok = convert.bounds_from_msg(["w"], [-1.0], [0.5], ["w"], [(-3.0, 3.0)], "lane-keeping")
    assert ok == {"w": (-1.0, 0.5)}
    with pytest.raises(InputFieldError, match=r"DisturbanceBounds.upper\[0\] \(w\): 4 leaves the declared box"):
        convert.bounds_from_msg(["w"], [-1.0], [4.0], ["w"], [(-3.0, 3.0)], "lane-keeping")
    with pytest.raises(InputFieldError, match=r"Verify.Goal.input_upper: 1 names"):
        convert.bounds_from_msg(
            ["w"], [-1.0], [], ["w"], [(-3.0, 3.0)], "p", what="Verify.Goal", fields=("input_names", "input_lower", "input_upper")
        )


# ------------------------------------------------------------------------------------------ worker


@pytest.fixture(scope="module")
def worker() -> Iterator[WorkerHandle]:
    handle = WorkerHandle("lane-keeping")
    yield handle
    handle.stop()


def collect(handle: WorkerHandle, run_id: int, timeout: float = 20.0) -> list[Reply]:
    """Replies until run ``run_id`` ends (result, error or cancelled)."""
    out: list[Reply] = []
    deadline = time.monotonic() + timeout
    while time.monotonic() < deadline:
        for reply in handle.poll():
            out.append(reply)
            if reply.run_id == run_id and reply.kind in ("result", "error", "cancelled"):
                return out
        time.sleep(0.01)
    raise TimeoutError(f"no end of run {run_id}; got {[(r.kind, r.run_id) for r in out]}")


def job(run_id: int, **kw: object) -> Job:
    """A lane-keeping job, w in [-0.3, 0.3] (verified in ~0.15 s) unless ``kw`` says otherwise."""
    base: dict = {
        "problem": "lane-keeping",
        "params": {"kp": 1.0, "kd": 1.2},
        "input_names": ["w"],
        "lower": [-0.3],
        "upper": [0.3],
        "eps": None,
        "mode": None,
        "budget": 2e7,
    }
    base.update(kw)
    return Job(run_id, **base)


def test_worker_runs_without_rclpy(worker: WorkerHandle) -> None:
    worker.submit(job(1))
    replies = collect(worker, 1)
    assert worker.ready and worker.info["rclpy_loaded"] is False  # spawn, and the parent's __main__ hidden
    end = replies[-1]
    assert end.kind == "result" and end.result is not None and end.result["verdict"] == "verified"
    assert next(r.kind for r in replies if r.run_id == 1) == "started"


def test_worker_reports_bad_input_naming_the_problem(worker: WorkerHandle) -> None:
    worker.submit(job(2, params={"kp": math.nan}))
    end = collect(worker, 2)[-1]
    assert end.kind == "error" and "problem 'lane-keeping'" in end.error and "kp" in end.error


def test_stale_run_cancels_itself(worker: WorkerHandle) -> None:
    worker.submit(job(3, eps=0.02))  # seconds of work
    while not any(r.kind == "started" and r.run_id == 3 for r in worker.poll()):
        time.sleep(0.01)
    time.sleep(0.2)
    worker.submit(job(4))
    replies = collect(worker, 4)
    ends = {r.run_id: r.kind for r in replies if r.kind in ("result", "error", "cancelled")}
    assert ends == {3: "cancelled", 4: "result"}
    assert worker.wanted(SLOT_TOPIC) == 4


def test_join_callbacks_retrieves_shutdown_exceptions(capfd: pytest.CaptureFixture[str]) -> None:
    """A Task that hit a destroyed entity at shutdown must not print "never retrieved" from a later GC;
    any other callback failure is returned, not lost."""
    import gc

    import rclpy
    from rclpy._rclpy_pybind11 import InvalidHandle
    from rclpy.context import Context
    from rclpy.executors import MultiThreadedExecutor
    from rclpy.task import Task

    from rc_verifier.ros.node import join_callbacks

    def destroyed() -> None:
        raise InvalidHandle("cannot use Destroyable because destruction was requested")

    def broken() -> None:
        raise ValueError("a real bug")

    context = Context()
    rclpy.init(context=context, domain_id=0)
    executor = MultiThreadedExecutor(num_threads=2, context=context)
    tasks = [Task(destroyed), Task(broken), Task(lambda: None)]
    for task in tasks:
        task()  # run to completion, as a pool thread would
    executor._futures.extend(tasks)  # done but never retrieved: the state rclpy's shutdown leaves
    errors = join_callbacks(executor)
    assert [type(e) for e in errors] == [ValueError] and str(errors[0]) == "a real bug"
    capfd.readouterr()
    del tasks, errors
    executor._futures.clear()
    executor.shutdown()
    rclpy.shutdown(context=context)
    gc.collect()
    assert "never retrieved" not in capfd.readouterr().err
