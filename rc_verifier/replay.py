"""Offline replay of a recorded session: rerun the engine on each input change, as the node did.

No ROS is needed (rosbags, mcap and the engine only; a test checks that rclpy is never imported),
so recorded sessions can be replayed on CI machines. The bag is any rosbag2 bag (directory with
metadata.yaml, mcap or sqlite3 storage) or a bare .mcap file such as the node's run log.

The node's semantics (``rc_verifier/ros/node.py``) are reproduced event by event, in recorded
(log-time) order:

* the configuration (problem, ε, mode, budget, controller/disturbance defaults) comes from the
  ``~/config`` messages (JSON, one per start and parameter change), else from the
  ``rc_verifier.problem`` metadata of the node's MCAP log, else from ``--problem``/``--eps``;
  a configuration that says ``starts_run`` starts a run; a new problem drops the inputs;
* every ControllerParams / DisturbanceBounds message counts (params_seq / bounds_seq, 1-based,
  bad ones too) and is complete relative to the defaults: names it omits take the defaults, then
  the problem's values. A bad message is an ERROR row naming the field; nothing else changes.

Which runs are rerun (latest input wins, at recorded time):

* a bag with statuses (default): exactly the runs the recorded node answered with a final
  status, matched by (configuration, params_seq, bounds_seq); runs that started after the last
  recorded final status are judged by the rule below, since their answers may not be in the bag;
* without statuses: a run is skipped when the next run-starting input arrived before the
  replayed run would have finished: it is cancelled once its compute time on this machine exceeds
  the recorded gap to that input (so, unlike the rule above, this depends on the machine's speed);
* ``--all``: every run, superseded or not.

``--check`` compares every replayed verdict with the recorded final status of the same
(configuration, params_seq, bounds_seq). A truncated MCAP file (a killed recorder or node) is
replayed up to the cut; the command then says where it stopped and exits 2 even when everything
before the cut agreed: the session is incomplete, and a gate must not pass on part of it.

The same rule, for the other ways a bag can hold part of a session:

* every recorded final verdict that no replayed run answers is a difference (listed as one, with
  why: its input is not in the bag, a second final status for the same inputs, ...), so ``--check``
  passes only when every recorded verdict was reproduced;
* a replayed run matched to a recorded status must be that run: the status's problem, ε, mode,
  parameters and input box are compared with the replayed ones (exactly: they are the same numbers),
  so a lost configuration message or misplaced input is a difference even where the verdicts agree
  (not compared where ``--problem`` / ``--eps`` replace the recorded configuration);
* a topic the session needs that is missing (the statuses cite ControllerParams / DisturbanceBounds
  but the bag has no such topic), has another message type, or of which fewer messages could be read
  than the bag lists (:attr:`rc_verifier.bagio.BagReader.damage`: deleted rows, a type changed in
  the storage only) is refused with one line (exit 2): nothing is replayed on a damaged input.
"""

from __future__ import annotations

import json
import math
import time
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field, replace
from pathlib import Path
from typing import Any

import numpy as np

from rc_verifier.bagio import (
    BOUNDS_TYPE,
    CONFIG_TYPE,
    PARAMS_TYPE,
    REPLAY_MARK,
    STATUS_TYPE,
    BagError,
    BagReader,
    BagWriter,
    OutTopic,
    Record,
    header_msg,
    is_replay_output,
    latched_qos,
    msg_class,
    ns_of,
    prepare_out,
    string_msg,
    time_msg,
)
from rc_verifier.core.auto import ANYTIME_LIMIT_S, ANYTIME_MODES
from rc_verifier.core.errors import Cancelled, RCVerifierError
from rc_verifier.core.problem import Problem
from rc_verifier.inputs import Inputs, bounds_from_msg, effective, params_from_msg, to_float
from rc_verifier.status_codes import RUNNING as RUNNING  # re-exported: older callers took it from here
from rc_verifier.status_codes import VERDICT_CODES, VERDICT_LABELS, is_final, label_of

SCHEMA_VERSION = 1
NODE = "/rc_verifier"
DEFAULT_TOPICS = {
    "params": f"{NODE}/controller_params",
    "bounds": f"{NODE}/disturbance_bounds",
    "status": f"{NODE}/status",
    "config": f"{NODE}/config",
}
TOPIC_TYPES = {"params": PARAMS_TYPE, "bounds": BOUNDS_TYPE, "status": STATUS_TYPE, "config": CONFIG_TYPE}
LABELS = VERDICT_LABELS  # the name replay and plot have used


class ReplayError(BagError):
    """The bag cannot be replayed as asked (missing topic, no configuration, wrong type)."""


# ---------------------------------------------------------------------------------------- model


@dataclass(frozen=True)
class Config:
    """The node's run configuration at some time: what ``settings_from`` validated, plus provenance."""

    problem: Problem
    eps: float
    mode: str
    budget: float
    params: dict[str, float]  # controller defaults (a subset of the problem's parameters)
    bounds: dict[str, tuple[float, float]]  # disturbance defaults
    time_ns: int
    source: str  # where it came from: the config topic, the MCAP metadata, the command line
    next_run_id: int | None = None
    starts_run: bool = True
    text: str = ""  # the ~/config JSON as recorded or rebuilt

    def describe(self) -> dict[str, Any]:
        return {"problem": self.problem.name, "eps": self.eps, "mode": self.mode, "budget": self.budget}


@dataclass
class Row:
    """One line of the replay: a run (or a bad input) with what changed, its verdict and the recorded one."""

    time_ns: int
    source: str  # 'start-up' | 'config' | 'params' | 'bounds'
    trigger: str
    changed: str
    version: int
    params_seq: int
    bounds_seq: int
    config: Config
    inputs: Inputs
    run_id: int = 0
    verdict: str = ""  # VERIFIED, ... ERROR; '' while not run
    robustness: float = math.nan
    compute_time: float = math.nan
    detail: str = ""
    result: dict[str, Any] | None = None
    recorded: dict[str, Any] | None = None
    skipped: str = ""  # why it was not rerun
    missing: str = ""  # a recorded final verdict that no replayed run answers: why (a difference)
    mismatch: str = ""  # the recorded run had another problem, ε, mode or inputs than the replayed one: what (a difference)

    @property
    def key(self) -> tuple[int, int, int]:
        return (self.version, self.params_seq, self.bounds_seq)

    @property
    def match(self) -> bool | None:
        if self.missing or self.mismatch:
            return False  # a recorded verdict the replay did not reproduce (or not for the same run): no pass
        if self.recorded is None or not self.verdict:
            return None
        return bool(self.recorded["verdict"] == self.verdict)


@dataclass
class Replay:
    """Everything a replay produced: rows (runs and bad inputs, in order), skipped runs, the recorded comparison."""

    bag: str
    storage: str
    topics: dict[str, str | None]
    config_source: str
    start_ns: int
    rule: str
    rows: list[Row]
    skipped: list[Row]
    unmatched: list[dict[str, Any]]
    recorded_count: int
    truncation: Any = None
    warnings: list[str] = field(default_factory=list)
    out: str | None = None
    out_messages: int = 0
    missing: list[Row] = field(default_factory=list)  # recorded final verdicts without a replayed run

    @property
    def differences(self) -> list[Row]:
        """Replayed verdicts that differ, and recorded verdicts that were not replayed, in time order."""
        return sorted([r for r in self.rows if r.match is False] + self.missing, key=lambda r: r.time_ns)

    def to_dict(self) -> dict[str, Any]:
        return {
            "schema_version": SCHEMA_VERSION,
            "bag": self.bag,
            "storage": self.storage,
            "topics": self.topics,
            "config_source": self.config_source,
            "start_time_ns": self.start_ns,
            "rule": self.rule,
            "rows": [_row_dict(r, self.start_ns) for r in self.rows],
            "skipped": [_row_dict(r, self.start_ns) for r in self.skipped],
            "differences": [_row_dict(r, self.start_ns) for r in self.differences],
            "recorded_without_replay": self.unmatched,
            "recorded_verdicts": self.recorded_count,
            "truncated": None
            if self.truncation is None
            else {
                "file": self.truncation.file,
                "offset": self.truncation.offset,
                "size": self.truncation.size,
                "messages": self.truncation.messages,
                "last_time_ns": self.truncation.last_time_ns,
                "reason": self.truncation.reason,
                "text": self.truncation.describe(self.start_ns),
            },
            "warnings": self.warnings,
            "out": self.out,
            "out_messages": self.out_messages,
        }


def _num(value: float) -> float | str:
    if math.isnan(value):
        return "nan"
    if math.isinf(value):
        return "inf" if value > 0 else "-inf"
    return value


def _row_dict(r: Row, start: int) -> dict[str, Any]:
    if r.missing:  # nothing was replayed: no inputs to show (they are not in the bag, or not known)
        return {
            "time": max(r.time_ns - start, 0) / 1e9, "time_ns": r.time_ns, "run_id": r.run_id, "source": r.source,
            "trigger": r.trigger, "changed": "", "config_index": r.version, "params_seq": r.params_seq,
            "bounds_seq": r.bounds_seq, "problem": r.config.problem.name, "eps": r.config.eps, "mode": r.config.mode,
            "params": None, "input_box": None, "verdict": None, "robustness": "nan", "compute_time": "nan",
            "detail": r.missing, "recorded": r.recorded, "match": False, "skipped": None, "missing": r.missing,
            "mismatch": None, "verify_args": None,
        }
    params, names, lower, upper = effective(r.config, r.inputs)
    return {
        "time": max(r.time_ns - start, 0) / 1e9,
        "time_ns": r.time_ns,
        "run_id": r.run_id,
        "source": r.source,
        "trigger": r.trigger,
        "changed": r.changed,
        "config_index": r.version,
        "params_seq": r.params_seq,
        "bounds_seq": r.bounds_seq,
        "problem": r.config.problem.name,
        "eps": r.config.eps,
        "mode": r.config.mode,
        "params": params,
        "input_box": {n: [lo, hi] for n, lo, hi in zip(names, lower, upper)},
        "verdict": r.verdict or None,
        "robustness": _num(r.robustness),
        "compute_time": _num(r.compute_time),
        "detail": r.detail,
        "recorded": r.recorded,
        "match": r.match,
        "skipped": r.skipped or None,
        "missing": None,
        "mismatch": r.mismatch or None,
        "verify_args": verify_args(r),
    }


def verify_args(r: Row) -> list[str]:
    """``rc-verifier verify`` arguments that rerun this row's problem alone (e.g. to ``--out`` and ``plot`` its witness)."""
    params, names, lower, upper = effective(r.config, r.inputs)
    args = [r.config.problem.name, "--eps", f"{r.config.eps:g}", "--mode", r.config.mode, "--budget", f"{r.config.budget:g}"]
    for k, v in params.items():
        args += ["--param", f"{k}={v!r}"]
    for n, lo, hi in zip(names, lower, upper):
        args += ["--input", f"{n}={lo!r},{hi!r}"]
    return args


# -------------------------------------------------------------------------------- configuration

_PROBLEMS: dict[str, Problem] = {}


def _canonical(cfg: Any) -> str:
    return json.dumps(cfg, sort_keys=True, default=str)


def _problem(name: str, problem_config: Mapping[str, Any] | None, where: str, warnings: list[str]) -> Problem:
    """The problem the node ran: the registered ``name`` when its definition is the recorded one, else the recorded definition.

    Without a recorded definition, the registered one. The registered object is preferred when the
    definitions agree (key order aside) because JSON written with sorted keys reorders the states.
    """
    from rc_verifier.core.problem_file import problem_from_config
    from rc_verifier.core.registry import get_problem

    registered: Problem | None = None
    try:
        registered = get_problem(name)
    except RCVerifierError as exc:
        if not problem_config:
            raise ReplayError(f"{where}: {exc}") from None
    if not problem_config:
        assert registered is not None
        return registered
    key = _canonical(problem_config)
    if registered is not None and registered.config is not None and _canonical(registered.config) == key:
        return registered
    if key not in _PROBLEMS:
        try:
            _PROBLEMS[key] = problem_from_config(problem_config, f"the problem recorded in {where}")
        except RCVerifierError as exc:
            if registered is None:
                raise ReplayError(f"{where}: the recorded problem definition does not load: {exc}") from None
            warnings.append(f"the problem definition recorded in {where} does not load ({exc}); using the registered {name!r}")
            _PROBLEMS[key] = registered
        else:
            if registered is not None:
                warnings.append(f"{where}: the recorded definition of {name!r} differs from the registered one; replaying the recorded one")
    return _PROBLEMS[key].with_params({})


def _defaults(problem: Problem, names: Sequence[str], values: Sequence[float], d_names: Sequence[str],
              lower: Sequence[float], upper: Sequence[float]) -> tuple[dict[str, float], dict[str, tuple[float, float]]]:
    params = dict(zip([str(n) for n in names], [float(v) for v in values]))
    bounds = {str(n): (float(lo), float(hi)) for n, lo, hi in zip(d_names, lower, upper)}
    unknown = [n for n in params if n not in problem.params] + [n for n in bounds if n not in problem.input_names]
    if unknown:
        raise ReplayError(f"the recorded defaults name {unknown}, which problem {problem.name!r} does not have")
    return params, bounds


def config_from_json(text: str, time_ns: int, where: str, warnings: list[str]) -> Config:
    """A ~/config message (see ``rc_verifier.ros.node.config_json``) as a Config."""
    try:
        data = json.loads(text)
        name = str(data["problem"])
        problem = _problem(name, data.get("problem_config"), where, warnings)
        ctrl, dist = data.get("controller") or {}, data.get("disturbance") or {}
        params, bounds = _defaults(
            problem, ctrl.get("names", []), ctrl.get("values", []), dist.get("names", []), dist.get("lower", []), dist.get("upper", [])
        )
        nxt = data.get("next_run_id")
        return Config(
            problem,
            float(data["eps"]),
            str(data.get("mode") or problem.default_mode),
            float(data.get("budget", 2e7)),
            params,
            bounds,
            time_ns,
            "config topic",
            int(nxt) if nxt is not None else None,
            bool(data.get("starts_run", True)),
            text,
        )
    except RCVerifierError:
        raise
    except (ValueError, KeyError, TypeError, AttributeError) as exc:
        raise ReplayError(f"{where} is not an rc_verifier configuration (JSON with problem, eps, ...): {type(exc).__name__}: {exc}") from None


def config_text(c: Config) -> str:
    """The ~/config JSON of a Config (for configurations that did not come from the topic)."""
    names = list(c.bounds)
    return json.dumps(
        {
            "schema_version": 1,
            "node": "rc-verifier replay",
            "problem": c.problem.name,
            "eps": c.eps,
            "mode": c.mode,
            "budget": c.budget,
            "controller": {"names": list(c.params), "values": list(c.params.values())},
            "disturbance": {"names": names, "lower": [c.bounds[n][0] for n in names], "upper": [c.bounds[n][1] for n in names]},
            "problem_config": c.problem.config,
            "next_run_id": c.next_run_id,
            "reason": c.source,
            "starts_run": c.starts_run,
        },
        sort_keys=True,
        default=str,
    )


def configs_from_metadata(metadata: Sequence[tuple[str, dict[str, str]]], statuses: Sequence[tuple[int, Any]], start_ns: int,
                          where: str, warnings: list[str]) -> list[Config]:
    """Configurations from the node log's ``rc_verifier.problem`` metadata records (no timestamps of their own).

    The first applies from the start; a later one from its first run's first status (``next_run_id``).
    Their params/bounds are the node's effective values at that moment, taken as the defaults: exact
    when the messages that follow name every parameter and input (as the node's logs before ~/config).
    """
    out: list[Config] = []
    records = [m for name, m in metadata if name == "rc_verifier.problem"]
    for i, meta in enumerate(records):
        try:
            name = meta["problem"]
            problem_config = json.loads(meta.get("config", "null"))
            problem = _problem(name, problem_config, f"{where} (metadata rc_verifier.problem #{i + 1})", warnings)
            params = json.loads(meta.get("params", "{}"))
            params_, bounds = _defaults(
                problem, list(params), list(params.values()), json.loads(meta.get("input_names", "[]")),
                json.loads(meta.get("input_lower", "[]")), json.loads(meta.get("input_upper", "[]")),
            )
            nxt = int(meta.get("next_run_id", "1"))
        except RCVerifierError:
            raise
        except (ValueError, KeyError, TypeError) as exc:
            raise ReplayError(f"{where}: metadata rc_verifier.problem #{i + 1} does not parse: {exc}") from None
        if i == 0:
            when = start_ns
        else:
            when_list = [t for t, s in statuses if int(s.run_id) == nxt]
            if not when_list:
                warnings.append(f"metadata rc_verifier.problem #{i + 1} (runs from {nxt}) has no status to place it in time; ignored")
                continue
            when = min(when_list) - 1
        c = Config(problem, float(meta["eps"]), str(meta.get("mode") or problem.default_mode), float(meta.get("budget", "2e7")),
                   params_, bounds, when, "MCAP metadata rc_verifier.problem", nxt, True)
        out.append(replace(c, text=config_text(c)))
    return out


def _override(c: Config, problem_name: str | None, eps: float | None, warnings: list[str]) -> Config:
    """--problem NAME (the registered definition; a different problem resets the defaults) and --eps E."""
    if problem_name:
        problem = _problem(problem_name, None, "--problem", warnings)
        if problem.name != c.problem.name:
            c = replace(c, problem=problem, params={}, bounds={}, eps=float(problem.default_eps or c.eps), mode=problem.default_mode)
        else:
            c = replace(c, problem=problem)
    if eps is not None:
        c = replace(c, eps=float(eps))
    return replace(c, text=config_text(c) if (problem_name or eps is not None) else c.text)


# ---------------------------------------------------------------------------------------- topics


def resolve_topics(reader: BagReader, given: Mapping[str, str | None]) -> tuple[dict[str, str | None], list[str]]:
    """Topic of each role: as given (must exist), else the node's default, else the only topic of the role's type.

    A role's topic, a default name or a topic of a params/bounds/status type that the reader found
    damaged (:attr:`BagReader.damage`: fewer messages read than listed, a type that differs in the
    storage, stored but unlisted) is refused: replaying its readable part would be part of a session.
    """
    notes: list[str] = []
    out: dict[str, str | None] = {}
    listing = ", ".join(f"{t} ({i.msgtype})" for t, i in sorted(reader.topics.items())) or "none"
    for role, default in DEFAULT_TOPICS.items():
        flag = given.get(role)
        expected = TOPIC_TYPES[role]
        if flag:
            if flag not in reader.topics:
                why = f" ({reader.damage[flag]})" if flag in reader.damage else ""
                raise ReplayError(f"{reader.path}: no topic {flag} (--{role}-topic){why}; topics in the bag: {listing}")
            topic: str | None = flag
        elif default in reader.topics:
            topic = default
        else:
            same = [t for t, i in reader.topics.items() if i.msgtype == expected]
            topic = same[0] if len(same) == 1 else None
            if topic:
                notes.append(f"no {default}: using {topic}, the only {expected} topic")
        if topic is not None and reader.topics[topic].msgtype != expected:
            raise ReplayError(
                f"{reader.path}: unknown message type {reader.topics[topic].msgtype!r} on {topic}: expected {expected}"
            )
        out[role] = topic
    _refuse_damage(reader, out, notes)
    if out["params"] is None and out["bounds"] is None and out["config"] is None:
        raise ReplayError(
            f"{reader.path}: nothing to replay: no topic {DEFAULT_TOPICS['params']}, {DEFAULT_TOPICS['bounds']} or "
            f"{DEFAULT_TOPICS['config']} (nor one of their types); topics in the bag: {listing}"
        )
    return out, notes


def _refuse_damage(reader: BagReader, chosen: Mapping[str, str | None], notes: list[str]) -> None:
    """ReplayError for damage on a topic the replay uses or could have used; a note for the others."""
    role_of = {t: role for role, t in chosen.items() if t}
    for role, default in DEFAULT_TOPICS.items():
        role_of.setdefault(default, role)
    for t in {*reader.topics, *reader.stored_types}:
        types = {reader.topics[t].msgtype} if t in reader.topics else set()
        for role in ("params", "bounds", "status"):
            if TOPIC_TYPES[role] in types | reader.stored_types.get(t, set()):
                role_of.setdefault(t, role)
    for topic, text in sorted(reader.damage.items()):
        role = role_of.get(topic)
        if role is None:
            notes.append(f"{text} (not a topic the replay uses)")
            continue
        raise ReplayError(f"{reader.path}: {text}; expected {TOPIC_TYPES[role]} on {topic}, all of its messages")


def _require_cited_inputs(reader: BagReader, chosen: Mapping[str, str | None], statuses: Sequence[tuple[int, Any]]) -> None:
    """The statuses answer ControllerParams / DisturbanceBounds messages, but the bag has no topic for them: refuse.

    Without the topic every recorded verdict but the start-up one would have no replayed run; that is
    a missing topic (exit 2), not a list of differences.
    """
    listing = ", ".join(f"{t} ({i.msgtype})" for t, i in sorted(reader.topics.items())) or "none"
    for role, field_ in (("params", "params_seq"), ("bounds", "bounds_seq")):
        cited = max((int(getattr(s, field_)) for _, s in statuses), default=0)
        if cited > 0 and chosen.get(role) is None:
            what = "ControllerParams" if role == "params" else "DisturbanceBounds"
            raise ReplayError(
                f"{reader.path}: no topic {DEFAULT_TOPICS[role]} (expected {TOPIC_TYPES[role]}, found none), but the recorded "
                f"statuses answer {what} #1 to #{cited}; topics in the bag: {listing} (give --{role}-topic if they are on another)"
            )


# ------------------------------------------------------------------------------------------ runs


def _fmt(value: float) -> str:
    return f"{value:g}"


def _changes(before: tuple[Config, dict[str, float], dict[str, tuple[float, float]]] | None, config: Config,
             params: dict[str, float], box: dict[str, tuple[float, float]]) -> str:
    """What differs from the previous run's configuration and inputs ('' if nothing)."""
    parts: list[str] = []
    if before is None or before[0].problem.name != config.problem.name:
        parts.append(f"problem={config.problem.name}" if before is not None else "")
        parts += [f"{k}={_fmt(v)}" for k, v in params.items()]
        parts += [f"{k}=[{_fmt(lo)}, {_fmt(hi)}]" for k, (lo, hi) in box.items()]
        if before is None:
            parts.append(f"eps={_fmt(config.eps)}")
        return " ".join(p for p in parts if p)
    old, old_params, old_box = before
    for label, a, b in (("eps", old.eps, config.eps), ("budget", old.budget, config.budget)):
        if a != b:
            parts.append(f"{label}={_fmt(b)}")
    if old.mode != config.mode:
        parts.append(f"mode={config.mode}")
    parts += [f"{k}={_fmt(v)}" for k, v in params.items() if old_params.get(k) != v]
    parts += [f"{k}=[{_fmt(lo)}, {_fmt(hi)}]" for k, (lo, hi) in box.items() if old_box.get(k) != (lo, hi)]
    return " ".join(parts)


def _run_engine(row: Row, cancel_after: float | None) -> None:
    """Verify ``row``'s problem as the node's worker does; a cancelled run leaves ``row.skipped`` set."""
    from rc_verifier.core.verify import verify

    c = row.config
    params, names, lower, upper = effective(c, row.inputs)
    started = time.perf_counter()

    def cancel() -> bool:
        return cancel_after is not None and time.perf_counter() - started > cancel_after

    try:
        problem = c.problem.with_params(params).with_input_box(lower, upper, names)
        time_limit = ANYTIME_LIMIT_S if c.mode in ANYTIME_MODES else None  # what the node's worker gives such runs
        result = verify(problem, c.eps, mode=c.mode or None, budget=c.budget, cancel=cancel, time_limit=time_limit).to_dict()
    except Cancelled:
        assert cancel_after is not None
        row.skipped = (
            f"superseded: the next input arrived {cancel_after * 1e3:.0f} ms later, before the replayed run finished"
        )
        return
    except RCVerifierError as exc:
        row.verdict, row.detail = "ERROR", f"problem {c.problem.name!r}: {type(exc).__name__}: {exc}"
        row.compute_time = time.perf_counter() - started
        return
    except Exception as exc:  # an engine bug: an ERROR row, as the node's worker reports it
        row.verdict, row.detail = "ERROR", f"problem {c.problem.name!r}: internal error {type(exc).__name__}: {exc}"
        row.compute_time = time.perf_counter() - started
        return
    row.result = result
    row.verdict = str(result["verdict"]).upper()
    row.robustness = to_float(result.get("robustness"))
    row.compute_time = float(result.get("wall_time", time.perf_counter() - started))
    row.detail = str(result.get("message", ""))


def _status_summary(s: Any) -> dict[str, Any]:
    return {
        "run_id": int(s.run_id),
        "verdict": label_of(int(s.verdict), s.verdict_label),
        "robustness": _num(float(s.robustness)),
        "compute_time": _num(float(s.compute_time)),
        "params_seq": int(s.params_seq),
        "bounds_seq": int(s.bounds_seq),
        "detail": str(s.detail),
    }


def _version_of(status: Any, t: int, configs: Sequence[Config]) -> int:
    """Index of the configuration a recorded status was produced under (by run id, else by time)."""
    run_id = int(status.run_id)
    if run_id > 0 and configs and all(c.next_run_id is not None for c in configs):
        versions = [i for i, c in enumerate(configs) if (c.next_run_id or 0) <= run_id]
        return versions[-1] if versions else 0
    versions = [i for i, c in enumerate(configs) if c.time_ns <= t]
    return versions[-1] if versions else 0


def _decide(
    rows: list[Row], recorded: Mapping[tuple[int, int, int], tuple[int, Any]], final: Sequence[tuple[int, Any]], all_runs: bool
) -> tuple[list[Row], list[Row]]:
    """Rerun the rows the rule selects (module docstring), in order: (rows done, rows skipped as superseded)."""
    last_final = max((t for t, _ in final), default=None)
    run_times = [r.time_ns for r in rows if not r.verdict]  # rows are in event order
    done: list[Row] = []
    skipped: list[Row] = []
    n_run = 0
    previous: tuple[Config, dict[str, float], dict[str, tuple[float, float]]] | None = None
    for row in rows:
        hit = recorded.get(row.key)
        row.recorded = _status_summary(hit[1]) if hit else None
        if row.verdict:  # a bad input: answered at once, as the node does
            done.append(row)
            continue
        n_run += 1
        if hit is not None:
            row.run_id = int(hit[1].run_id)
        gap = (run_times[n_run] - row.time_ns) / 1e9 if n_run < len(run_times) else None
        if all_runs:
            _run_engine(row, None)
        elif final and (hit is not None or (last_final is not None and row.time_ns <= last_final)):
            if hit is None:
                row.skipped = "superseded: the recorded node answered no verdict for it"
            else:
                _run_engine(row, None)
        else:
            _run_engine(row, max(gap, 0.0) if gap is not None else None)
        params, names, lower, upper = effective(row.config, row.inputs)
        state = (row.config, params, {n: (lo, hi) for n, lo, hi in zip(names, lower, upper)})
        row.changed = _changes(previous, *state) or "(no change)"  # against the last run that was rerun
        if not row.skipped:
            previous = state
        (skipped if row.skipped else done).append(row)
    return done, skipped


def _configurations(
    reader: BagReader,
    chosen: Mapping[str, str | None],
    by_role: Mapping[str, list[Record]],
    statuses: Sequence[tuple[int, Any]],
    final: Sequence[tuple[int, Any]],
    problem: str | None,
    eps: float | None,
    warnings: list[str],
) -> tuple[list[Config], str]:
    """The configurations in time order (config topic, else MCAP metadata, else --problem) and where they came from."""
    path, start = reader.path, reader.start_ns
    configs: list[Config] = []
    for r in by_role.get("config", []):
        where = f"{r.topic} message at {(r.time_ns - start) / 1e9:.3f} s"
        configs.append(config_from_json(reader.decode(r).data, r.time_ns, where, warnings))
    source = f"{chosen['config']} ({len(configs)} message{'s' if len(configs) != 1 else ''})" if configs else ""
    if not configs:
        configs = configs_from_metadata(reader.metadata, statuses, start, str(path), warnings)
        source = f"MCAP metadata rc_verifier.problem ({len(configs)} records)" if configs else ""
    if not configs:
        if not problem:
            raise ReplayError(
                f"{path}: no configuration: no messages on {chosen['config'] or DEFAULT_TOPICS['config']} and no "
                "rc_verifier.problem metadata; give --problem NAME (and --eps E)"
            )
        base = _problem(problem, None, "--problem", warnings)
        c = Config(base, float(eps if eps is not None else base.default_eps or 0.0), base.default_mode, 2e7, {}, {}, start,
                   "command line", None, bool(final and any(int(s.run_id) == 1 for _, s in final)))
        if not (c.eps > 0):
            raise ReplayError(f"problem {base.name!r} has no default ε: give --eps")
        configs = [replace(c, text=config_text(c))]
        source = "command line (--problem)"
    elif problem or eps is not None:
        configs = [_override(c, problem, eps, warnings) for c in configs]
        flags = [f"--problem {problem}" if problem else "", f"--eps {eps:g}" if eps is not None else ""]
        source += " with " + " ".join(x for x in flags if x)
    # the first one applies from the start of the bag (a latched configuration may arrive a little late)
    return [replace(configs[0], time_ns=min(configs[0].time_ns, start - 1)), *configs[1:]], source


def replay(
    bag: str | Path,
    *,
    topics: Mapping[str, str | None] | None = None,
    problem: str | None = None,
    eps: float | None = None,
    all_runs: bool = False,
    out: str | Path | None = None,
    write: bool = True,
    require_statuses: bool = False,
) -> Replay:
    """Replay ``bag`` (see the module docstring); write the inputs and replayed statuses to ``out`` (default BAG_replay)."""
    if eps is not None and not (math.isfinite(eps) and eps > 0):
        raise ReplayError(f"--eps must be a finite number > 0, got {eps}")
    path = Path(bag)
    out_path = Path(out) if out else default_out(path)
    if write and out_path.exists() and not is_replay_output(out_path):
        prepare_out(out_path, True)  # refuses, before any work
    reader = BagReader(path)
    chosen, warnings = resolve_topics(reader, topics or {})
    start = reader.start_ns
    by_role = {role: [r for r in reader.records if r.topic == t] for role, t in chosen.items() if t}

    statuses = [(r.time_ns, reader.decode(r)) for r in by_role.get("status", [])]
    _require_cited_inputs(reader, chosen, statuses)
    # label: old numbering too; UNKNOWN answers a run the node's lifecycle paused: no verdict to compare
    final = [(t, s) for t, s in statuses if is_final(int(s.verdict), s.verdict_label)]
    if require_statuses and not final:
        where = chosen["status"] or DEFAULT_TOPICS["status"]
        raise ReplayError(f"--check: {path} has no final VerificationStatus on {where} to compare with")

    configs, source = _configurations(reader, chosen, by_role, statuses, final, problem, eps, warnings)

    # events in the node's order: an input goes just before the first status naming its seq (the RUNNING
    # or ERROR status published in the callback that took it), else at its log time; configurations
    # first when times tie. Inputs sent back to back on two topics may reach a recorder in another
    # order than the node took them; the statuses tell.
    first_ref: dict[tuple[str, int], int] = {}
    for t, s in statuses:
        for role, seq in (("params", int(s.params_seq)), ("bounds", int(s.bounds_seq))):
            if seq:
                first_ref.setdefault((role, seq), t)
    events: list[tuple[int, int, str, Any]] = [(c.time_ns, 0, "config", c) for c in configs]
    for role in ("params", "bounds"):
        events += [(first_ref.get((role, k), r.time_ns + 1) - 1, 1, role, r) for k, r in enumerate(by_role.get(role, []), 1)]
    events.sort(key=lambda e: (e[0], e[1]))

    rows: list[Row] = []
    config: Config | None = None
    inputs = Inputs()
    version = -1
    rx = {"params": 0, "bounds": 0}
    next_run = 0

    def candidate(t: int, src: str, trigger: str) -> None:
        nonlocal next_run
        assert config is not None
        next_run += 1
        rows.append(Row(t, src, trigger, "", version, inputs.params_seq, inputs.bounds_seq, config, inputs, run_id=next_run))

    for _, _, kind, item in events:
        t = item.time_ns
        if kind == "config":
            new: Config = item
            if config is not None and new.problem.name != config.problem.name:
                inputs = Inputs()  # the node drops messages for the old problem; the seqs go on counting
            config, version = new, version + 1
            if new.next_run_id is not None:
                next_run = new.next_run_id - 1
            if new.starts_run:
                candidate(t, "start-up" if version == 0 else "config", "start-up" if version == 0 else "configuration change")
            continue
        assert config is not None
        rec: Record = item
        msg = reader.decode(rec)
        rx[kind] += 1
        seq, stamp = rx[kind], ns_of(msg.header.stamp)
        p = config.problem
        try:
            if kind == "params":
                values = params_from_msg(list(msg.names), [float(v) for v in msg.values], list(p.params), p.name)
                p.with_params({**p.params, **config.params, **values})
                new_inputs = replace(inputs, params=values, params_seq=seq, params_stamp=stamp)
            else:
                declared = p.declared_input_box
                assert declared is not None
                bounds = bounds_from_msg(
                    list(msg.names), [float(v) for v in msg.lower], [float(v) for v in msg.upper], list(p.input_names),
                    list(zip(declared.lower, declared.upper)), p.name,
                )
                _, names, lower, upper = effective(config, Inputs(bounds=bounds))
                p.with_input_box(lower, upper, names)
                new_inputs = replace(inputs, bounds=bounds, bounds_seq=seq, bounds_stamp=stamp)
        except RCVerifierError as exc:
            what = "ControllerParams" if kind == "params" else "DisturbanceBounds"
            if kind == "params":
                shown = " ".join(f"{n}={_fmt(float(v))}" for n, v in zip(msg.names, msg.values))
                answered = replace(inputs, params_seq=seq, params_stamp=stamp)
            else:
                shown = " ".join(f"{n}=[{_fmt(float(lo))}, {_fmt(float(hi))}]" for n, lo, hi in zip(msg.names, msg.lower, msg.upper))
                answered = replace(inputs, bounds_seq=seq, bounds_stamp=stamp)
            rows.append(Row(t, kind, f"{what} #{seq}", shown or "(empty)", version, answered.params_seq, answered.bounds_seq, config,
                            answered, run_id=0, verdict="ERROR", detail=str(exc)))
            continue
        inputs = new_inputs
        candidate(t, kind, f"{'ControllerParams' if kind == 'params' else 'DisturbanceBounds'} #{seq}")

    # recorded answers, by (configuration, params_seq, bounds_seq); a second one for the same key is kept aside
    recorded: dict[tuple[int, int, int], tuple[int, Any]] = {}
    unanswered: list[tuple[tuple[int, int, int], int, Any, str]] = []
    for t, s in final:
        key = (_version_of(s, t, configs), int(s.params_seq), int(s.bounds_seq))
        if key in recorded:
            t0, s0 = recorded[key]
            if int(s0.run_id) == int(s.run_id) and label_of(int(s0.verdict), s0.verdict_label) == label_of(int(s.verdict), s.verdict_label):
                continue  # the same answer recorded twice (a latched status delivered again)
            unanswered.append((key, t, s, f"a second final status for the inputs that run {int(s0.run_id)} answered at "
                                          f"{(t0 - start) / 1e9:.3f} s; one replayed run cannot reproduce both"))
            continue
        recorded[key] = (t, s)
    rule = "all" if all_runs else "recorded verdicts" if final else "timing"
    done, skipped = _decide(rows, recorded, final, all_runs)
    for row in done:
        hit = recorded.get(row.key)
        if hit is not None and row.verdict:
            row.mismatch = _mismatch(row, hit[1], same_problem=problem is None, same_eps=problem is None and eps is None)

    matched = {r.key for r in done if r.recorded is not None}
    counts = {role: len(by_role.get(role, [])) for role in ("params", "bounds")}
    for k, (t, s) in recorded.items():
        if k not in matched:
            unanswered.append((k, t, s, _why_unanswered(k, chosen, counts, len(configs))))
    unanswered.sort(key=lambda u: u[1])
    unmatched = [
        {**_status_summary(s), "time": (t - start) / 1e9, "config_index": k[0], "reason": why} for k, t, s, why in unanswered
    ]
    missing = [
        Row(t, "recorded", f"recorded run {int(s.run_id)}", "", k[0], k[1], k[2], configs[min(k[0], len(configs) - 1)],
            Inputs(params_seq=k[1], bounds_seq=k[2]), run_id=int(s.run_id), recorded=_status_summary(s), missing=why)
        for k, t, s, why in unanswered
    ]
    result = Replay(
        bag=str(path),
        storage=reader.storage,
        topics=chosen,
        config_source=source,
        start_ns=start,
        rule=rule,
        rows=done,
        skipped=skipped,
        unmatched=unmatched,
        recorded_count=len(final),
        truncation=reader.truncation,
        warnings=warnings,
        missing=missing,
    )
    if write:
        result.out, result.out_messages = str(out_path), write_replay(out_path, reader, chosen, configs, done, by_role, replace_old=True)
    return result


def _same(a: Sequence[Any], b: Sequence[Any]) -> bool:
    """Exact equality of two recorded sequences (NaN equal to NaN): the replay reads the very numbers the node used."""
    if len(a) != len(b):
        return False
    for x, y in zip(a, b):
        if isinstance(x, str) or isinstance(y, str):
            if str(x) != str(y):
                return False
        elif not (float(x) == float(y) or (math.isnan(float(x)) and math.isnan(float(y)))):
            return False
    return True


def _mismatch(row: Row, recorded: Any, *, same_problem: bool, same_eps: bool) -> str:
    """What of the recorded run's problem, ε, mode and effective inputs differs from the replayed run's ('' if nothing).

    Why: matching by (configuration, params_seq, bounds_seq) alone would let a bag that lost a
    configuration message (or reordered inputs) pass with verdicts that happen to agree: the replayed
    status is compared field by field with the recorded one, as the node would have published it.
    The problem and ε are not compared when the command line replaced them (--problem, --eps).
    """
    mine = status_msg(row, 0)
    parts: list[str] = []
    if same_problem and str(recorded.problem) and str(recorded.problem) != str(mine.problem):
        parts.append(f"problem {mine.problem} (recorded {recorded.problem})")
    eps = float(recorded.eps)
    if same_eps and math.isfinite(eps) and eps != float(mine.eps):
        parts.append(f"eps {_fmt(float(mine.eps))} (recorded {_fmt(eps)})")
    if same_problem and str(recorded.mode) and str(recorded.mode) != str(mine.mode):
        parts.append(f"mode {mine.mode} (recorded {recorded.mode})")
    if same_problem:
        for label, a, b in (
            ("parameters", [*mine.param_names, *mine.param_values], [*recorded.param_names, *recorded.param_values]),
            ("input box", [*mine.input_names, *mine.input_lower, *mine.input_upper],
             [*recorded.input_names, *recorded.input_lower, *recorded.input_upper]),
        ):
            if len(b) and not _same(a, b):
                n = len(a) // (2 if label == "parameters" else 3) if a else 0
                parts.append(f"{label} {_listing(a, n, label)} (recorded {_listing(b, len(b) // (2 if label == 'parameters' else 3), label)})")
    return "; ".join(parts)


def _listing(values: Sequence[Any], n: int, label: str) -> str:
    names, rest = list(values[:n]), list(values[n:])
    if label == "parameters":
        return " ".join(f"{k}={_fmt(float(v))}" for k, v in zip(names, rest))
    lower, upper = rest[: len(names)], rest[len(names):]
    return " ".join(f"{k}=[{_fmt(float(lo))}, {_fmt(float(hi))}]" for k, lo, hi in zip(names, lower, upper))


def _why_unanswered(key: tuple[int, int, int], chosen: Mapping[str, str | None], counts: Mapping[str, int], n_configs: int) -> str:
    """Why a recorded final verdict has no replayed run (for its difference line)."""
    version, params_seq, bounds_seq = key
    absent = [
        f"{what} #{seq} is not in the bag ({chosen.get(role) or DEFAULT_TOPICS[role]} holds {counts[role]} "
        f"message{'s' if counts[role] != 1 else ''})"
        for role, seq, what in (("params", params_seq, "ControllerParams"), ("bounds", bounds_seq, "DisturbanceBounds"))
        if seq > counts[role]
    ]
    if absent:
        return "its " + "; its ".join(absent)
    return (
        f"no replayed run has its inputs (configuration #{version + 1} of {n_configs}, ControllerParams #{params_seq}, "
        f"DisturbanceBounds #{bounds_seq})"
    )


def default_out(bag: Path) -> Path:
    """BAG_replay next to the bag (a directory: a rosbag2 bag)."""
    stem = bag.name[: -len(bag.suffix)] if bag.is_file() and bag.suffix else bag.name
    return bag.parent / f"{stem}_replay"


# -------------------------------------------------------------------------------------- writing


def _arr(values: Sequence[float]) -> np.ndarray:
    return np.asarray([float(v) for v in values], dtype=np.float64)


def status_msg(row: Row, stamp_ns: int) -> Any:
    """The VerificationStatus the node would have published for ``row`` (rosbags object of our typestore)."""
    r = row.result or {}
    counts, margin, summary, witness = r.get("counts") or {}, r.get("margin") or {}, r.get("problem_summary") or {}, r.get("witness")
    params, names, lower, upper = effective(row.config, row.inputs)
    if row.result is not None:
        params = {str(k): float(v) for k, v in (r.get("params") or {}).items()}
        box = r.get("input_box") or []
        names = [str(s) for s in summary.get("inputs", [])][: len(box)]
        lower, upper = [to_float(b[0]) for b in box], [to_float(b[1]) for b in box]

    def count(key: str) -> int:
        v = to_float(counts.get(key))
        return int(v) if math.isfinite(v) and v >= 0 else 0

    w_cls = msg_class("rc_verifier_msgs/msg/WitnessTrajectory")
    if witness:
        wit = w_cls(
            state_names=[str(s) for s in witness.get("state_names", [])],
            input_names=[str(s) for s in witness.get("input_names", [])],
            times=_arr(witness.get("times", [])),
            states=_arr([v for row_ in witness.get("states", []) for v in row_]),
            inputs=_arr([v for row_ in witness.get("inputs", []) for v in row_]),
            g=to_float(witness.get("g")),
            genuine=bool(witness.get("genuine", False)),
        )
    else:
        wit = w_cls(state_names=[], input_names=[], times=_arr([]), states=_arr([]), inputs=_arr([]), g=0.0, genuine=False)
    nan = math.nan
    number = (lambda key: to_float(r.get(key))) if row.result is not None else (lambda key: nan)
    verdict = VERDICT_CODES.get(row.verdict.lower(), VERDICT_CODES["error"])
    return msg_class(STATUS_TYPE)(
        header=header_msg(stamp_ns),
        verdict=verdict,
        verdict_label=LABELS[verdict],
        problem=row.config.problem.name,
        run_id=row.run_id,
        params_seq=row.params_seq,
        params_stamp=time_msg(row.inputs.params_stamp),
        bounds_seq=row.bounds_seq,
        bounds_stamp=time_msg(row.inputs.bounds_stamp),
        mode=str(r.get("mode", row.config.mode)),
        eps=to_float(r.get("eps")) if row.result is not None else row.config.eps,
        margin=to_float(margin.get("total")) if row.result is not None else nan,
        alpha_x=number("alpha_x"),
        alpha_u=number("alpha_u"),
        rc_lambda=number("lambda"),
        rc_gamma=number("gamma"),
        rc_sigma=number("sigma"),
        rc_lhs=number("rc_lhs"),
        l_x=number("L_x"),
        l_u=number("L_u"),
        lipschitz_source=str(r.get("lipschitz_source", "")),
        robustness=row.robustness,
        nodes=count("nodes"),
        segments=count("segments"),
        cells=count("cells"),
        compute_time=row.compute_time,
        detail=row.detail,
        param_names=list(params),
        param_values=_arr(list(params.values())),
        input_names=list(names),
        input_lower=_arr(lower),
        input_upper=_arr(upper),
        has_witness=bool(witness),
        witness=wit,
    )


def write_replay(out: Path, reader: BagReader, topics: Mapping[str, str | None], configs: Sequence[Config], rows: Sequence[Row],
                 by_role: Mapping[str, list[Record]], *, replace_old: bool) -> int:
    """A new rosbag2 bag (mcap, version 9): the recorded inputs and configurations, and the replayed statuses."""
    prepare_out(out, replace_old)
    writer = BagWriter(out, "mcap", {REPLAY_MARK: str(reader.path)})
    try:
        for role in ("params", "bounds"):
            name = topics.get(role)
            if name:
                info = reader.topics[name]
                writer.add_topic(OutTopic(name, info.msgtype, info.qos, info.msgdef if info.msgdef_format == "ros2msg" else "", info.digest))
        config_topic = topics.get("config") or DEFAULT_TOPICS["config"]
        status_topic = topics.get("status") or DEFAULT_TOPICS["status"]
        writer.add_topic(OutTopic(config_topic, CONFIG_TYPE, (latched_qos(),)))
        writer.add_topic(OutTopic(status_topic, STATUS_TYPE, (latched_qos(),)))
        items: list[tuple[int, int, str, Any, bool]] = []
        for role in ("params", "bounds"):
            items += [(r.time_ns, 1, r.topic, r.raw, True) for r in by_role.get(role, [])]
        items += [(c.time_ns, 0, config_topic, string_msg(c.text), False) for c in configs]
        for row in rows:
            done_at = row.time_ns + (int(row.compute_time * 1e9) if math.isfinite(row.compute_time) else 0)
            items.append((done_at, 2, status_topic, status_msg(row, done_at), False))
        items.sort(key=lambda i: (i[0], i[1]))
        for t, _, topic, payload, raw in items:
            if raw:
                writer.write_raw(topic, t, payload)
            else:
                writer.write(topic, t, payload)
    finally:
        writer.close()
    return writer.count


# ---------------------------------------------------------------------------------------- output


def _g(value: float, width: int, digits: int = 4) -> str:
    return f"{value:>{width}.{digits}f}" if math.isfinite(value) else f"{'-':>{width}}"


def format_table(rep: Replay) -> str:
    """One line per run (and bad input): time, run, trigger, what changed, verdict, robustness, compute time, recorded."""
    rule = {
        "all": "rerunning every input (--all)",
        "recorded verdicts": "rerunning the runs the node answered (recorded verdicts)",
        "timing": "no statuses in the bag: rerunning the inputs not superseded within their run time",
    }[rep.rule]
    head = f"replay of {rep.bag} ({rep.storage}); configuration from {rep.config_source}; {rule}"
    width = max([len(r.changed) for r in rep.rows] + [14])
    trig = max([len(r.trigger) for r in rep.rows] + [7])
    columns = f"{'verdict':<12} {'robustness':>10} {'compute s':>9}  recorded"
    lines = [head, f"{'time s':>8} {'run':>4}  {'trigger':<{trig}}  {'inputs changed':<{width}}  {columns}"]
    for r in rep.rows:
        rec = r.recorded["verdict"] if r.recorded else "-"
        mark = "" if r.match is not False else f"  << differs{': replayed ' + r.mismatch if r.mismatch else ''}"
        lines.append(
            f"{max(r.time_ns - rep.start_ns, 0) / 1e9:>8.3f} {r.run_id:>4}  {r.trigger:<{trig}}  {r.changed:<{width}}  {r.verdict:<12} "
            f"{_g(r.robustness, 10)} {_g(r.compute_time, 9, 3)}  {rec}{mark}"
        )
        if r.verdict == "ERROR":
            lines.append(f"{'':>15}-> {r.detail}")
    for r in rep.skipped:
        lines.append(f"skipped: {r.trigger} at {(r.time_ns - rep.start_ns) / 1e9:.3f} s ({r.changed}): {r.skipped}")
    for r in rep.missing:
        lines.append(_missing_line(r, rep.start_ns))
    for w in rep.warnings:
        lines.append(f"note: {w}")
    if rep.out:
        lines.append(f"wrote {rep.out} ({rep.out_messages} messages: the inputs, the configurations and the replayed statuses)")
    return "\n".join(lines)


def _missing_line(r: Row, start: int) -> str:
    assert r.recorded is not None
    return (
        f"differs: recorded {r.recorded['verdict']} of run {r.run_id} (params #{r.params_seq}, bounds #{r.bounds_seq}) at "
        f"{(r.time_ns - start) / 1e9:.3f} s has no replayed run: {r.missing}"
    )


def format_check(rep: Replay) -> str:
    """The gate's verdict: it passes only when every recorded final verdict was replayed and agrees."""
    compared = [r for r in rep.rows if r.match is not None]
    if not rep.differences:
        return f"check: all {len(compared)} replayed verdicts match the recorded ones"
    if rep.missing:
        replayed = len(rep.differences) - len(rep.missing)
        lines = [
            f"check: {len(rep.differences)} of {len(compared) + len(rep.missing)} recorded verdicts are not reproduced "
            f"({replayed} replayed differently, {len(rep.missing)} not replayed at all):"
        ]
    else:
        lines = [f"check: {len(rep.differences)} of {len(compared)} replayed verdicts differ from the recorded ones:"]
    for r in rep.differences:
        assert r.recorded is not None
        if r.missing:
            lines.append(f"  {_missing_line(r, rep.start_ns)}")
            continue
        lines.append(
            f"  differs: run {r.run_id} at {(r.time_ns - rep.start_ns) / 1e9:.3f} s ({r.trigger}; params #{r.params_seq}, "
            f"bounds #{r.bounds_seq}): recorded {r.recorded['verdict']}, replayed {r.verdict}"
            + (f", but not the recorded run: replayed {r.mismatch}" if r.mismatch else "")
        )
    return "\n".join(lines)
