"""Follow the gains of the controller node the user already runs: its ROS parameters, not our message.

Users tune a controller with ``ros2 param set`` or rqt_reconfigure. :class:`ControllerFollower` reads
the controller's current values with a ``get_parameters`` request when the node appears in the ROS
graph, then follows ``/parameter_events`` filtered on that node; each change of a followed value is
handed to the verifier node as one input (latest wins, as with a ControllerParams message). Nothing
here blocks: the request is asynchronous, presence is checked on a timer against the graph, and a
controller that is missing, restarting or gone is a state for the diagnostics, never an exception.

The name map (``controller_map``: ``["kp:=gains.p", ...]``) maps problem parameters to the controller's
parameter names; names it does not list map to themselves, so a controller whose gains are called
``kp`` and ``kd`` needs none.
"""

from __future__ import annotations

import math
from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass
from typing import Any

from rcl_interfaces.msg import ParameterEvent, ParameterType, ParameterValue
from rcl_interfaces.srv import GetParameters
from rclpy.callback_groups import CallbackGroup
from rclpy.node import Node
from rclpy.parameter import parameter_value_to_python
from rclpy.qos import qos_profile_parameter_events
from rclpy.task import Future

from rc_verifier.core.errors import RCVerifierError

#: how often the graph is checked for the controller node (s): the delay with which a restart is noticed
PRESENCE_PERIOD_S = 0.25
#: a get_parameters request not answered by then is dropped and asked again on the next check
REQUEST_TIMEOUT_S = 2.0


class FollowError(RCVerifierError):
    """A followed controller parameter holds a value that cannot be a gain; names the controller's parameter."""


def fully_qualified(name: str) -> str:
    """'/lane_controller' for 'lane_controller' (ParameterEvent.node is fully qualified)."""
    name = name.strip()
    return name if name.startswith("/") else f"/{name}"


def parse_map(entries: Sequence[str], known: Sequence[str]) -> dict[str, str]:
    """``controller_map`` entries ``problem_param:=controller_param`` -> {problem param: controller param}, identity for the rest.

    Raises ValueError naming the bad entry (the node words it as a parameter error).
    """
    mapping = {name: name for name in known}
    seen: set[str] = set()
    for i, entry in enumerate(entries):
        ours, sep, theirs = str(entry).partition(":=")
        ours, theirs = ours.strip(), theirs.strip()
        if not sep or not ours or not theirs:
            raise ValueError(f"entry [{i}] {entry!r} is not 'problem_parameter:=controller_parameter'")
        if ours not in known:
            raise ValueError(f"entry [{i}] {entry!r}: unknown problem parameter {ours!r}; known: {', '.join(known)}")
        if ours in seen:
            raise ValueError(f"entry [{i}] {entry!r}: {ours!r} is mapped twice")
        seen.add(ours)
        mapping[ours] = theirs
    return mapping


def gain_value(raw: Any, controller: str, theirs: str, ours: str) -> float:
    """A followed parameter's value as a gain: an int or a finite float; FollowError names the parameter."""
    where = f"parameter {theirs!r} of {controller}" + (f" (problem parameter {ours})" if ours != theirs else "")
    if isinstance(raw, bool) or not isinstance(raw, (int, float)):
        raise FollowError(f"{where}: {raw!r} is not a number")
    number = float(raw)
    if not math.isfinite(number):
        raise FollowError(f"{where}: {raw!r} is not a finite number")
    return number


@dataclass(frozen=True)
class FollowState:
    """What the diagnostics say about the followed controller."""

    controller: str
    state: str  # waiting | reading | connected | lost
    values: dict[str, Any]  # problem parameter -> the controller's raw value
    missing: list[str]  # problem parameters the controller does not have (their defaults apply)
    appearances: int  # how often the controller appeared in the graph (2 and more: it restarted)
    events: int  # parameter events taken from it


class ControllerFollower:
    """Reads and follows one controller node's parameters; ``on_change(values, reason)`` gets every change.

    ``values`` maps problem parameters to the controller's raw values (any type: the node validates them
    with :func:`gain_value`, so a bad one is answered ERROR naming the parameter). All callbacks run in
    ``group`` (the node's mutually exclusive group): no locking against the node's own state changes.
    """

    def __init__(
        self,
        node: Node,
        controller: str,
        mapping: Mapping[str, str],
        on_change: Callable[[dict[str, Any], str], None],
        group: CallbackGroup | None = None,
        on_state: Callable[[], None] | None = None,
    ) -> None:
        self.node = node
        self.controller = fully_qualified(controller)
        self._mapping = dict(mapping)
        self._on_change = on_change
        self._on_state = on_state
        self._values: dict[str, Any] = {}
        self._state = "waiting"
        self._present = False
        self._appearances = 0
        self._events = 0
        self._request: Future | None = None
        self._request_at = 0.0
        self._changed_since_request: set[str] = set()
        self._client = node.create_client(GetParameters, f"{self.controller}/get_parameters", callback_group=group)
        self._sub = node.create_subscription(
            ParameterEvent, "/parameter_events", self._on_event, qos_parameter_events_profile(), callback_group=group
        )
        self._timer = node.create_timer(PRESENCE_PERIOD_S, self._check, callback_group=group)

    # ------------------------------------------------------------------------------------ state

    @property
    def mapping(self) -> dict[str, str]:
        """Problem parameter -> the controller's parameter name."""
        return dict(self._mapping)

    def state(self) -> FollowState:
        missing = [ours for ours in self._mapping if ours not in self._values] if self._state == "connected" else []
        return FollowState(self.controller, self._state, dict(self._values), missing, self._appearances, self._events)

    def retarget(self, mapping: Mapping[str, str]) -> None:
        """A new problem: follow its parameters (same controller); the values are read again."""
        self._mapping = dict(mapping)
        self._values = {}
        self._request = None
        if self._present:
            self._set_state("reading")
            self._read()

    def destroy(self) -> None:
        owned: list[tuple[Any, Callable[[Any], Any]]] = [
            (self._timer, self.node.destroy_timer),
            (self._sub, self.node.destroy_subscription),
            (self._client, self.node.destroy_client),
        ]
        for entity, destroy in owned:
            try:
                destroy(entity)
            except Exception:  # the node is being destroyed anyway
                pass

    def _set_state(self, state: str) -> None:
        if state != self._state:
            self._state = state
            if self._on_state is not None:
                self._on_state()

    # ---------------------------------------------------------------------------------- presence

    def _in_graph(self) -> bool:
        for name, namespace in self.node.get_node_names_and_namespaces():
            if f"{namespace.rstrip('/')}/{name}" == self.controller:
                return True
        return False

    def _check(self) -> None:
        """Timer: notice the controller appearing (read its values) and disappearing (report it lost)."""
        present = self._in_graph()
        if present and not self._present:
            self._appearances += 1
            self._request = None
            self._set_state("reading")
        elif not present and self._present:
            self._request = None
            self._set_state("lost")
        self._present = present
        if present and self._state == "reading":
            now = self.node.get_clock().now().nanoseconds / 1e9
            if self._request is not None and now - self._request_at > REQUEST_TIMEOUT_S:
                self._request = None
            if self._request is None and self._client.service_is_ready():
                self._read()

    def _read(self) -> None:
        """One get_parameters request per followed name: rclpy answers a request naming any undeclared
        parameter with no values at all, so a controller lacking one gain would hide the others."""
        self._changed_since_request = set()
        self._request_at = self.node.get_clock().now().nanoseconds / 1e9
        pending = {ours: self._client.call_async(GetParameters.Request(names=[theirs])) for ours, theirs in self._mapping.items()}
        marker: Future = Future()  # identifies this read; a newer read (or a loss) replaces it
        self._request = marker
        for future in pending.values():
            future.add_done_callback(lambda _f, marker=marker, pending=pending: self._on_response(marker, pending))

    def _on_response(self, marker: Future, pending: dict[str, Future]) -> None:
        if marker is not self._request or not all(f.done() for f in pending.values()):
            return  # superseded (lost, restarted, retargeted), or more answers to come
        self._request = None
        update: dict[str, Any] = {}
        for ours, future in pending.items():
            try:
                response = future.result()
            except Exception:  # the service went away mid-call: the next check asks again
                return
            if ours in self._changed_since_request:  # an event newer than this answer already told us
                continue
            value = response.values[0] if response is not None and len(response.values) == 1 else None
            if value is None or value.type == ParameterType.PARAMETER_NOT_SET:
                self._values.pop(ours, None)
            else:
                update[ours] = _python(value)
        self._set_state("connected")
        self._take(update, f"{self.controller} parameters read")

    # ------------------------------------------------------------------------------------ events

    def _on_event(self, event: ParameterEvent) -> None:
        if event.node != self.controller:
            return
        theirs_to_ours: dict[str, list[str]] = {}
        for ours, theirs in self._mapping.items():
            theirs_to_ours.setdefault(theirs, []).append(ours)
        update: dict[str, Any] = {}
        for param in (*event.new_parameters, *event.changed_parameters):
            for ours in theirs_to_ours.get(param.name, ()):
                update[ours] = _python(param.value)
        deleted = [ours for param in event.deleted_parameters for ours in theirs_to_ours.get(param.name, ())]
        if not update and not deleted:
            return
        self._events += 1
        for ours in deleted:
            self._values.pop(ours, None)
        self._changed_since_request |= set(update) | set(deleted)
        names = ", ".join(self._mapping[o] for o in (*update, *deleted))
        self._take(update, f"{self.controller} parameter event ({names})", always=bool(deleted))

    def _take(self, update: dict[str, Any], reason: str, *, always: bool = False) -> None:
        """Merge ``update``; hand the complete followed set on when anything changed.

        A re-read of equal values (the controller restarted with the same gains) is no new input.
        """
        changed = any(name not in self._values or not _same(self._values[name], value) for name, value in update.items())
        self._values.update(update)
        if changed or always:
            self._on_change(dict(self._values), reason)
        elif self._on_state is not None:
            self._on_state()


def _python(value: ParameterValue) -> Any:
    out = parameter_value_to_python(value)
    return list(out) if isinstance(out, (list, tuple)) or hasattr(out, "tolist") else out


def _same(a: Any, b: Any) -> bool:
    if isinstance(a, float) and isinstance(b, float) and math.isnan(a) and math.isnan(b):
        return True
    return type(a) is type(b) and a == b


def qos_parameter_events_profile() -> Any:
    """rclpy's /parameter_events profile (reliable, volatile, depth 1000), as every node's publisher offers it."""
    return qos_profile_parameter_events
