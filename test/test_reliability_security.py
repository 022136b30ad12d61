"""Nothing received over ROS can make the node import or run code: names are looked up, never resolved or evaluated.

Import strings, dotted paths, file paths and Python expressions go into every field that takes a
name: the ``problem`` parameter (at start-up and over the parameter service), the Verify goal's
``problem``, and the names of ControllerParams / DisturbanceBounds / goals. Each is refused naming
the field; afterwards no module has been imported that was not before, and the payloads' side
effect (creating a file) never happened. The worker rebuilds problems by registered name only.
"""

from __future__ import annotations

import sys
from pathlib import Path
from typing import Any

import pytest
from action_msgs.msg import GoalStatus
from node_published import FIRST_RUN_S, count, published_after
from rc_verifier_msgs.action import Verify
from rc_verifier_msgs.msg import ControllerParams, DisturbanceBounds, VerificationStatus
from rclpy.action import ActionClient
from rclpy.parameter import Parameter
from rclpy.parameter_client import AsyncParameterClient

from rc_verifier.core.errors import RCVerifierError, UnknownProblemError
from rc_verifier.core.registry import get_problem
from rc_verifier.ros.harness import Session, VerifierClient, stamp
from rc_verifier.ros.node import ConfigError, VerifierNode
from rc_verifier.ros.worker import Job, run_job

SENTINEL = Path("/tmp/rc_verifier_security_sentinel")
SHELL = f"touch {SENTINEL}"
PROBLEM_NAMES = [
    "os.system",
    "os:system",
    "__import__",
    "__builtins__",
    "rc_verifier.core.verify:verify",
    "rc_verifier.core.problems",
    "rc_verifier/core/problems/lane-keeping.yaml",
    "lane-keeping.yaml",
    "./lane-keeping",
    "/etc/passwd",
    "../../../../etc/passwd",
    "file:///etc/passwd",
    "Lane-Keeping",
    " lane-keeping",
    "lane-keeping; " + SHELL,
    f"$({SHELL})",
    f"__import__('os').system('{SHELL}')",
    "eval(\"__import__('os').system('id')\")",
    "subprocess.run",
    "pickle.loads",
    "{{7*7}}",
    "%s%s%s%n",
]
NAMES = [
    f"__import__('os').system('{SHELL}')",
    "kp+kd",
    "kp; import os",
    "kp or __import__('os')",
    "os.system",
    "exec",
    "eval",
    "lambda: 0",
    "kp.__class__",
    "${kp}",
    "{kp}",
    "kp ",
    "KP",
    "k\u0440",  # a Cyrillic 'р'
]


def _node(session: Session) -> tuple[VerifierNode, VerifierClient, AsyncParameterClient]:
    node = VerifierNode(context=session.context)
    session.add(node)
    client = VerifierClient(session)
    client.wait_connected()
    remote = AsyncParameterClient(client.node, "/rc_verifier")
    assert remote.wait_for_services(timeout_sec=10.0)
    return node, client, remote


def _goals(client: VerifierClient, goals: list[Verify.Goal]) -> list[tuple[int, Any]]:
    """Send all goals at once, wait for every result: [(GoalStatus code, VerificationStatus)]."""
    action = ActionClient(client.node, Verify, "/rc_verifier/verify")
    assert action.wait_for_server(timeout_sec=10.0)
    handles = [client._wait_future(action.send_goal_async(g), 10.0, "goal accepted") for g in goals]
    results = [client._wait_future(h.get_result_async(), 20.0, "goal result") for h in handles]
    # not destroyed here: destroying an action client while the session's executor spins races its wait set
    # (RCLError "action client pointer is invalid" stops the spin); the session destroys it with the node
    return [(r.status, r.result.status) for r in results]


def _refuse_all(node: VerifierNode, client: VerifierClient, remote: AsyncParameterClient, problems: list[str], names: list[str]) -> None:
    """Send every payload through every entry point; each must be refused, naming the field."""
    futures = [remote.set_parameters([Parameter("problem", value=name)]) for name in problems]  # all in flight at once
    for name, future in zip(problems, futures):
        (result,) = client._wait_future(future, 10.0, "set problem").results
        assert not result.successful and result.reason.startswith("parameter problem: unknown problem"), (name, result.reason)
    goal_names = names[:4]  # the goal's names go through the same check as the messages' (convert.params_from_msg)
    goals = [Verify.Goal(problem=name) for name in problems] + [Verify.Goal(param_names=[name], param_values=[1.0]) for name in goal_names]
    fields = ["Verify.Goal.problem"] * len(problems) + ["Verify.Goal.param_names[0]"] * len(goal_names)
    for (code, status), field, goal in zip(_goals(client, goals), fields, goals):
        assert code == GoalStatus.STATUS_ABORTED and field in status.detail, (goal, status.detail)
    for i, name in enumerate(names[:1]):  # over DDS once (in-process, the executor hands messages over slowly)
        client.send_params([name], [1.0], when=stamp(1000 + i))

        def answer(sec: int = 1000 + i) -> VerificationStatus | None:
            return next((m for m in client.statuses if m.params_stamp.sec == sec), None)

        msg = client.wait_until(answer, 5.0, f"the answer to {name!r}")
        assert msg.verdict == VerificationStatus.ERROR and "ControllerParams.names[0]: unknown parameter" in msg.detail, name
    for i, name in enumerate(names):  # all of them through the subscriptions' own callbacks
        params = ControllerParams(names=[name], values=[1.0])
        params.header.stamp = stamp(2000 + i)
        node._on_params(params)
        assert node._last_status is not None and node._last_status.params_stamp.sec == 2000 + i
        assert "ControllerParams.names[0]: unknown parameter" in node._last_status.detail, (name, node._last_status.detail)
        bounds = DisturbanceBounds(names=[name], lower=[0.0], upper=[0.1])
        bounds.header.stamp = stamp(3000 + i)
        node._on_bounds(bounds)
        assert node._last_status.bounds_stamp.sec == 3000 + i and node._last_status.verdict == VerificationStatus.ERROR
        assert "DisturbanceBounds.names[0]: unknown input" in node._last_status.detail, (name, node._last_status.detail)
    node._on_params(ControllerParams(names=["w"], values=[0.1]))  # an input's name where a parameter is expected
    last = node._last_status
    assert last is not None and "unknown parameter 'w'" in last.detail, last
    assert node.get_parameter("problem").value == "lane-keeping"


def test_nothing_received_is_imported_or_run(session: Session) -> None:
    """Every payload refused; sys.modules unchanged by them (after one warm-up round of each path); no side effect."""
    SENTINEL.unlink(missing_ok=True)
    node, client, remote = _node(session)
    client.wait_final(run_id=1, timeout=FIRST_RUN_S)
    _refuse_all(node, client, remote, ["no-such-problem"], ["gain"])  # warm-up: every code path once
    before = set(sys.modules)
    _refuse_all(node, client, remote, PROBLEM_NAMES, NAMES)
    # one more bad input, of a path the warm-up took, sent after every payload: its answer comes after all of theirs,
    # so whatever they could set off has happened by then (a good input would import the modules of its own run)
    client.send_params(["gain"], [1.0], when=stamp(9998))
    last = client.wait_until(lambda: next((m for m in client.statuses if m.params_stamp.sec == 9998), None), 20.0, "the last refusal")
    assert last.verdict == VerificationStatus.ERROR, last.detail
    assert set(sys.modules) - before == set()
    assert not SENTINEL.exists()
    client.send_params(["kp", "kd"], [-1.0, 0.0], when=stamp(9999))
    final = client.wait_until(
        lambda: next((m for m in client.statuses if m.params_stamp.sec == 9999 and m.verdict != VerificationStatus.RUNNING), None),
        20.0,
        "the answer to a good input",
    )
    assert final.verdict == VerificationStatus.FALSIFIED, final.detail  # still serving
    values = published_after(client, final)
    assert count(values, "runs_started") == 2, values  # the start-up run and this one: the payloads started none
    assert count(values, "input_errors") == 2 * (len(NAMES) + 1) + 1 + 1 + 2 + 1, values  # the last refusal is one more


@pytest.mark.parametrize("name", PROBLEM_NAMES[:6])
def test_problem_at_start_up_is_refused(session: Session, name: str) -> None:
    """``-p problem:=<payload>`` at start-up: ConfigError naming the parameter, no node."""
    with pytest.raises(ConfigError, match=r"^parameter problem: unknown problem"):
        VerifierNode(context=session.context, parameter_overrides=[Parameter("problem", value=name)])


def test_the_worker_and_the_registry_only_look_names_up() -> None:
    """Defense in depth: a Job naming a payload fails in get_problem, before anything is loaded.

    A warm-up with a plain unknown name first: run_job's own lazy imports are not the payloads' doing.
    """
    with pytest.raises(RCVerifierError):
        run_job(Job(1, "no-such-problem", {}, [], [], [], None, None, 1e3), lambda: False, lambda _f, _s: None)
    before = set(sys.modules)
    for name in PROBLEM_NAMES:
        with pytest.raises(UnknownProblemError):
            get_problem(name)
        job = Job(1, name, {}, [], [], [], None, None, 1e3)
        with pytest.raises(RCVerifierError):
            run_job(job, lambda: False, lambda _f, _s: None)
    with pytest.raises(UnknownProblemError):
        get_problem(None)  # type: ignore[arg-type]
    assert set(sys.modules) - before == set()
    assert not SENTINEL.exists()


def test_expression_payloads_in_problem_files_are_refused(tmp_path: Path) -> None:
    """The YAML path (a local file, not a topic) parses through a whitelist: dunder access and calls to non-math names fail."""
    from rc_verifier.core.problem_file import load_problem_file

    text = (Path(__file__).resolve().parents[1] / "rc_verifier" / "core" / "problems" / "lane-keeping.yaml").read_text()
    payloads: list[Any] = [
        f"__import__('os').system('{SHELL}')",
        "v.__class__",
        "(lambda: v)()",
        "[v for v in (1,)][0]",
        "getattr(v, 'real')",
        "open('/etc/passwd')",
    ]
    for k, payload in enumerate(payloads):
        path = tmp_path / f"p{k}.yaml"
        path.write_text(text.replace("  e: v\n", f"  e: {payload!r}\n"), encoding="utf-8")
        with pytest.raises(RCVerifierError):
            load_problem_file(str(path))
    assert not SENTINEL.exists()
