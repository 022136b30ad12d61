"""Pieces of the ROS shell without DDS: message conversion and validation, the run model, run tracking
(with a fake worker and clock), the Verify goal's rules, and the worker process."""

from __future__ import annotations

import json
import math
import time
import warnings
from collections.abc import Iterator
from types import SimpleNamespace
from typing import Any

import pytest
from builtin_interfaces.msg import Time
from rc_verifier_msgs.msg import VerificationStatus

from rc_verifier.core.errors import RCVerifierError
from rc_verifier.core.registry import get_problem
from rc_verifier.core.verify import verify
from rc_verifier.inputs import Inputs
from rc_verifier.ros import convert
from rc_verifier.ros.convert import InputFieldError
from rc_verifier.ros.goal import goal_run
from rc_verifier.ros.runs import Ended, Run, RunTracker, Throttle
from rc_verifier.ros.worker import SLOT_GOAL, SLOT_TOPIC, Job, Reply, RunJob, WorkerHandle
from rc_verifier.runconfig import ConfigError, RunConfig, accept, config_from_parameters
from rc_verifier.status_fields import StatusFields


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
    assert path.header.frame_id == "odom" and 0 < len(path.poses) <= min(len(w["times"]), convert.MAX_PATH_POSES + 4)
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


def job(run_id: int, eps: float = 0.2, params: dict | None = None, slot: int = SLOT_TOPIC) -> RunJob:
    """A lane-keeping run, w in [-0.3, 0.3] (verified in ~0.15 s) unless told otherwise."""
    config = RunConfig(get_problem("lane-keeping"), eps, bounds={"w": (-0.3, 0.3)})
    return RunJob(run_id, config.to_json(next_run_id=None, reason="", starts_run=True), Inputs(params=params or {}), slot)


def test_worker_runs_without_rclpy(worker: WorkerHandle) -> None:
    worker.submit(job(1))
    replies = collect(worker, 1)
    assert worker.ready and worker.info["rclpy_loaded"] is False  # spawn, and the parent's __main__ hidden
    end = replies[-1]
    assert end.kind == "result" and end.result is not None and end.result.verdict.value == "verified"
    assert end.status is not None and end.status.verdict == VerificationStatus.VERIFIED and end.status.method == "uniform"
    assert next(r.kind for r in replies if r.run_id == 1) == "started"
    assert worker.info["warm_up_error"] == "" and worker.info["warm_up_s"] > 0  # the configured problem was prepared first


def test_worker_takes_the_deprecated_job() -> None:
    """The old flat Job still runs (converted to a RunJob, with a DeprecationWarning)."""
    handle = WorkerHandle()
    try:
        with pytest.warns(DeprecationWarning, match="RunJob"):
            handle.submit(Job(1, "lane-keeping", {"kp": 1.0, "kd": 1.2}, ["w"], [-1.0], [1.0], None, "tree", 2e7))
        end = collect(handle, 1)[-1]
        assert end.kind == "result" and end.status is not None and end.status.verdict == VerificationStatus.FALSIFIED
        assert end.status.mode == "tree" and list(end.status.input_upper) == [1.0]
    finally:
        handle.stop()


def test_worker_reports_bad_input_naming_the_problem(worker: WorkerHandle) -> None:
    worker.submit(job(2, params={"kp": math.nan}))
    end = collect(worker, 2)[-1]
    assert end.kind == "error" and "problem 'lane-keeping'" in end.error and "kp" in end.error


def test_stale_run_cancels_itself(worker: WorkerHandle) -> None:
    worker.submit(job(3, eps=0.02))  # seconds of work
    # wait until run 3 is inside the engine (its first progress report), not merely queued
    deadline = time.monotonic() + 30.0
    while not any(r.kind == "progress" and r.run_id == 3 for r in worker.poll()):
        assert time.monotonic() < deadline, "run 3 never reported progress"
        time.sleep(0.01)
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


# ------------------------------------------------------------------------------------- run model


PARAMS: dict[str, Any] = {
    "problem": "lane-keeping",
    "eps": 0.2,
    "budget": 2e7,
    "controller.names": ["kp", "kd"],
    "controller.values": [1.0, 1.2],
    "disturbance.names": ["w"],
    "disturbance.lower": [-0.3],
    "disturbance.upper": [0.3],
}


def test_config_json_round_trip_and_schema_1() -> None:
    """to_json keeps the problem's order and writes method, search and the old mode; from_json reads schema 1 too."""
    config = RunConfig(get_problem("paper-1"), 0.3, "", "", 5e6, {}, {"u": (6.0, 7.0)})
    text = config.to_json(node="/n", next_run_id=4, reason="parameters eps changed", starts_run=True)
    data = json.loads(text)
    assert list(data)[:8] == ["schema_version", "node", "problem", "eps", "method", "search", "mode", "budget"]
    assert (data["schema_version"], data["method"], data["search"], data["mode"]) == (2, "auto", "", "auto")  # '' = auto
    back, provenance = RunConfig.from_json(text)
    assert (back.eps, back.method, back.search, back.budget, back.bounds) == (0.3, "auto", "", 5e6, {"u": (6.0, 7.0)})
    uniform = RunConfig(get_problem("paper-1"), 0.3, "", "tree")  # a search without a method: uniform
    assert json.loads(uniform.to_json(node="/n", next_run_id=1, reason="", starts_run=True))["method"] == "uniform"
    assert back.problem.state_names == config.problem.state_names
    assert provenance == {"schema_version": 2, "node": "/n", "reason": "parameters eps changed", "next_run_id": 4, "starts_run": True}
    old = {k: v for k, v in data.items() if k not in ("method", "search")} | {"schema_version": 1, "mode": "adaptive"}
    read, _ = RunConfig.from_json(json.dumps(old))
    assert (read.method, read.search, read.legacy_mode) == ("adaptive", "", "adaptive")
    with pytest.raises(ConfigError, match="not an rc_verifier configuration"):
        RunConfig.from_json("[1, 2]")
    with pytest.raises(ConfigError, match="method"):
        RunConfig.from_json(json.dumps(data | {"method": "fastest"}))


def test_metadata_holds_the_effective_values() -> None:
    config = RunConfig(get_problem("lane-keeping"), 0.2, "reach", bounds={"w": (-0.3, 0.3)})
    meta = config.metadata(Inputs(params={"kp": 2.0}), next_run_id=3)
    assert all(isinstance(v, str) for v in meta.values())
    assert (meta["method"], meta["search"], meta["mode"], meta["next_run_id"]) == ("reach", "", "reach", "3")
    assert json.loads(meta["params"]) == {"kp": 2.0, "kd": 1.2} and json.loads(meta["input_upper"]) == [0.3]


@pytest.mark.parametrize(
    ("given", "method", "search"),
    [
        ({}, "", ""),
        ({"method": "adaptive"}, "adaptive", ""),
        ({"search": "grid"}, "", "grid"),
        ({"mode": "grid"}, "uniform", "grid"),
        ({"mode": "reach"}, "reach", ""),
        ({"mode": "tree", "method": "uniform"}, "uniform", "tree"),
    ],
)
def test_parameters_method_search_and_the_mode_alias(given: dict, method: str, search: str) -> None:
    config = config_from_parameters({**PARAMS, **given})
    assert (config.method, config.search) == (method, search)
    assert config.run_method == (method or ("uniform" if search else "auto"))
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        assert config.mode == config.legacy_mode
    assert any(issubclass(w.category, DeprecationWarning) for w in caught)


@pytest.mark.parametrize(
    ("given", "named"),
    [
        ({"mode": "grid", "method": "adaptive"}, "parameter mode"),
        ({"method": "adaptive", "search": "grid"}, "parameter search"),
        ({"method": "fastest"}, "parameter method"),
        ({"search": "Tree"}, "parameter search"),
        ({"eps": math.nan}, "parameter eps"),
        ({"controller.values": [1.0]}, "parameter controller.values"),
    ],
)
def test_parameters_refused_name_the_parameter(given: dict, named: str) -> None:
    with pytest.raises(ConfigError) as caught:
        config_from_parameters({**PARAMS, **given})
    assert str(caught.value).startswith(named), str(caught.value)


def test_accept_replaces_or_merges_and_names_the_field() -> None:
    config = RunConfig(get_problem("lane-keeping"), 0.2)
    first = accept(config, Inputs(), param_names=["kp"], param_values=[2.0], params_at=(1, 10))
    assert (first.params, first.params_seq, first.params_stamp) == ({"kp": 2.0}, 1, 10)
    second = accept(config, first, param_names=["kd"], param_values=[0.5], params_at=(2, 20))
    assert second.params == {"kd": 0.5}  # a message is a complete statement: kp is back to its default
    merged = accept(config, first, param_names=["kd"], param_values=[0.5], merge=True)
    assert merged.params == {"kp": 2.0, "kd": 0.5} and merged.params_seq == 0
    bounds = accept(config, first, input_names=["w"], lower=[-1.0], upper=[1.0], bounds_at=(5, 50))
    assert bounds.params == first.params and (bounds.bounds, bounds.bounds_seq) == ({"w": (-1.0, 1.0)}, 5)
    with pytest.raises(InputFieldError, match=r"^DisturbanceBounds.upper\[0\] \(w\): 4 leaves"):
        accept(config, first, input_names=["w"], lower=[-1.0], upper=[4.0])
    with pytest.raises(InputFieldError, match=r"^ControllerParams: empty message"):
        accept(config, first, param_names=[], param_values=[])
    assert accept(config, first, param_names=[], param_values=[], empty_params_ok=True).params == {}


def test_goal_overrides_the_node_configuration() -> None:
    config = RunConfig(get_problem("lane-keeping"), 0.2, search="grid", bounds={"w": (-0.3, 0.3)})
    inputs = Inputs(params={"kp": 2.0}, params_seq=3)

    def goal(**kw: Any) -> SimpleNamespace:
        base: dict[str, Any] = dict(problem="", eps=0.0, method="", search="", mode="", param_names=[], param_values=[],
                                    input_names=[], input_lower=[], input_upper=[])
        return SimpleNamespace(**(base | kw))

    same, same_inputs = goal_run(config, inputs, goal(), get_problem)
    assert same == config and same_inputs == inputs
    run, run_inputs = goal_run(config, inputs, goal(eps=0.1, method="adaptive", param_names=["kd"], param_values=[0.5]), get_problem)
    assert (run.eps, run.method, run.search) == (0.1, "adaptive", "")
    assert run_inputs.params == {"kp": 2.0, "kd": 0.5} and run_inputs.params_seq == 0
    old, _ = goal_run(config, inputs, goal(mode="tree"), get_problem)
    assert (old.method, old.search) == ("uniform", "tree")
    other, other_inputs = goal_run(config, inputs, goal(problem="paper-2"), get_problem)
    assert other.problem.name == "paper-2" and other.eps == pytest.approx(0.05) and other_inputs == Inputs()
    for bad, field in ((goal(mode="fastest"), "Verify.Goal.mode"), (goal(method="adaptive", search="tree"), "Verify.Goal.search"),
                       (goal(eps=math.nan), "Verify.Goal.eps"), (goal(problem="nope"), "Verify.Goal.problem"),
                       (goal(input_names=["w"], input_lower=[-1.0], input_upper=[]), "Verify.Goal.input_upper")):
        with pytest.raises(RCVerifierError) as caught:
            goal_run(config, inputs, bad, get_problem)
        assert str(caught.value).startswith(field), str(caught.value)


def test_a_goal_naming_only_a_search_runs_uniform_whatever_the_nodes_method() -> None:
    """search alone means the uniform method on the node; a goal is read the same way, also when the node runs auto."""
    for method in ("", "auto", "adaptive"):
        config = RunConfig(get_problem("lane-keeping"), 0.2, method)
        base: dict[str, Any] = dict(problem="", eps=0.0, method="", search="grid", mode="", param_names=[], param_values=[],
                                    input_names=[], input_lower=[], input_upper=[])
        run, _ = goal_run(config, Inputs(), SimpleNamespace(**base), get_problem)
        assert (run.run_method, run.search) == ("uniform", "grid"), method


# ------------------------------------------------------------------------------- run tracking


class FakeWorker:
    """The worker handle's interface, recording what the tracker asks of it."""

    def __init__(self) -> None:
        self.pid: int | None = 100
        self.ready = True
        self.exitcode: int | None = None
        self.slots = {SLOT_TOPIC: 0, SLOT_GOAL: 0}
        self.submitted: list[int] = []
        self.restarts = 0

    def submit(self, job: RunJob) -> None:
        self.slots[job.slot] = job.run_id
        self.submitted.append(job.run_id)

    def cancel(self, slot: int) -> None:
        self.slots[slot] = 0

    def wanted(self, slot: int) -> int:
        return self.slots[slot]

    def restart(self) -> None:
        self.restarts += 1
        self.pid = 100 + self.restarts


class Clock:
    def __init__(self) -> None:
        self.now = 1000.0

    def __call__(self) -> float:
        return self.now


def tracked(tracker: RunTracker, worker: FakeWorker, slot: int = SLOT_TOPIC, done: Any = None) -> Run:
    run_id = tracker.new_run_id()
    run = Run(RunJob(run_id, "{}", Inputs(), slot), RunConfig(get_problem("paper-2"), 0.05), Inputs(), "test", done=done)
    tracker.submit(worker, run)
    return run


def result(run: Run) -> Reply:
    return Reply("result", run.run_id, run.slot, status=StatusFields.blank(VerificationStatus.VERIFIED, "paper-2", "ok"))


def test_tracker_publishes_only_the_newest_topic_run() -> None:
    logs: list[tuple[str, str]] = []
    clock, worker = Clock(), FakeWorker()
    tracker = RunTracker(log=lambda level, text: logs.append((level, text)), clock=clock)
    old = tracked(tracker, worker)
    assert tracker.handle(worker, Reply("started", old.run_id)) is old and tracker.active == old.run_id
    new = tracked(tracker, worker)  # supersedes it
    assert tracker.handle(worker, result(old)) is None  # stale: counted, never answered
    assert tracker.counts["cancelled"] == 1 and tracker.active is None
    ended = tracker.handle(worker, result(new))
    assert isinstance(ended, Ended) and ended.run is new and tracker.counts["verdicts"] == 1
    assert tracker.counts["runs_started"] == 2 and not tracker.runs and not logs


def test_tracker_restarts_a_worker_whose_stale_run_does_not_stop() -> None:
    logs: list[tuple[str, str]] = []
    clock, worker = Clock(), FakeWorker()
    tracker = RunTracker(log=lambda level, text: logs.append((level, text)), clock=clock)
    stuck = tracked(tracker, worker)
    tracker.handle(worker, Reply("started", stuck.run_id))
    newer = tracked(tracker, worker)
    assert tracker.check(worker, alive=True, cancel_grace=2.0, run_timeout=0.0) == []  # stale from now on
    clock.now += 1.0
    tracker.check(worker, alive=True, cancel_grace=2.0, run_timeout=0.0)
    assert worker.restarts == 0  # within the grace
    clock.now += 1.5
    tracker.check(worker, alive=True, cancel_grace=2.0, run_timeout=0.0)
    assert worker.restarts == 1 and worker.submitted[-1] == newer.run_id  # the wanted run queued again
    assert stuck.run_id not in tracker.runs and tracker.counts["cancelled"] == 1
    assert logs and logs[0][0] == "warning" and "cancel_grace" in logs[0][1]


def test_tracker_watchdog_and_worker_death_answer_the_run() -> None:
    clock, worker = Clock(), FakeWorker()
    tracker = RunTracker(clock=clock)
    hung = tracked(tracker, worker)
    tracker.handle(worker, Reply("started", hung.run_id))
    clock.now += 5.0
    assert tracker.check(worker, alive=True, cancel_grace=2.0, run_timeout=10.0) == []
    clock.now += 6.0
    (ended,) = tracker.check(worker, alive=True, cancel_grace=2.0, run_timeout=10.0)
    assert ended.run is hung and ended.reply.kind == "error" and "exceeded run_timeout = 10 s" in ended.reply.error
    assert tracker.counts["timeouts"] == 1 and tracker.counts["run_errors"] == 1 and worker.restarts == 1

    goal_done = object()
    goal = tracked(tracker, worker, slot=SLOT_GOAL, done=goal_done)
    queued = tracked(tracker, worker)
    tracker.handle(worker, Reply("started", goal.run_id, SLOT_GOAL))
    worker.exitcode, worker.ready = -9, True
    (died,) = tracker.check(worker, alive=False, cancel_grace=2.0, run_timeout=10.0)
    assert died.run is goal and "worker process died (exit code -9)" in died.reply.error
    assert worker.restarts == 2 and worker.submitted[-1] == queued.run_id and tracker.counts["run_errors"] == 1  # goals are not topic errors
    worker.ready = False  # dies again before it is ready: the next restart backs off
    tracker.check(worker, alive=False, cancel_grace=2.0, run_timeout=10.0)
    assert worker.restarts == 3
    assert tracker.check(worker, alive=False, cancel_grace=2.0, run_timeout=10.0) == [] and worker.restarts == 3
    clock.now += 1.1
    tracker.check(worker, alive=False, cancel_grace=2.0, run_timeout=10.0)
    assert worker.restarts == 4


def test_throttle() -> None:
    clock = Clock()
    throttle = Throttle(0.5, clock)
    assert throttle.ready() and not throttle.ready()
    clock.now += 0.49
    assert not throttle.ready()
    clock.now += 0.02
    assert throttle.ready()


def test_status_fields_pickle_and_give_the_same_message(falsified: dict) -> None:
    import pickle

    fields = StatusFields.from_result(falsified)
    assert pickle.loads(pickle.dumps(fields)) == fields
    msg = convert.status_msg(fields.for_run(9, Inputs(params_seq=2, params_stamp=3_000_000_001)))
    assert msg == convert.status_msg(fields.replace(run_id=9, params_seq=2, params_stamp_ns=3_000_000_001))
    assert (msg.run_id, msg.params_seq, msg.params_stamp.sec, msg.params_stamp.nanosec) == (9, 2, 3, 1)
    assert msg.method == "uniform" and msg.mode == falsified["mode"] and msg.verdict_label == "FALSIFIED"


def test_witness_path_is_capped_and_keeps_the_extremes_and_the_end() -> None:
    """A long witness becomes a display Path of at most ~MAX_PATH_POSES poses that still reaches its peak."""
    n = 1201
    times = [i * 0.01 for i in range(n)]
    states = [[math.sin(3 * t) + (5.0 if i == 777 else 0.0), t] for i, t in enumerate(times)]
    witness = {"state_names": ["y", "x"], "times": times, "states": states}
    path = convert.witness_path(witness, ("x", "y"), "map", Time(sec=1))
    assert len(path.poses) <= convert.MAX_PATH_POSES + 4
    ys = [p.pose.position.y for p in path.poses]
    assert max(ys) == pytest.approx(states[777][0])  # the spike that one sample in a stride would drop
    assert path.poses[-1].pose.position.x == pytest.approx(times[-1])
    stamps = [convert.ns_from_stamp(p.header.stamp) for p in path.poses]
    assert stamps == sorted(stamps) and stamps[0] == 1_000_000_000
    short = {"state_names": ["y", "x"], "times": times[:10], "states": states[:10]}
    assert len(convert.witness_path(short, ("x", "y"), "map", Time(sec=1)).poses) == 10
