"""What a replay works on and produces: the node's configuration at a time, one row per run or bad input, the whole replay.

Plain data (no ROS, no engine): the other replay modules fill these, the CLI prints and dumps them.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from typing import Any

from rc_verifier.bagio import BOUNDS_TYPE, CONFIG_TYPE, PARAMS_TYPE, STATUS_TYPE, BagError
from rc_verifier.core.problem import Problem
from rc_verifier.core.result import num
from rc_verifier.inputs import Inputs, effective
from rc_verifier.runconfig import RunConfig
from rc_verifier.status_codes import VERDICT_CODES, VERDICT_LABELS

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
#: the verdict of a row that could not run (a bad input, a failed run): a status code of the node and replay only
ERROR = VERDICT_LABELS[VERDICT_CODES["error"]]


class ReplayError(BagError):
    """The bag cannot be replayed as asked (missing topic, no configuration, wrong type)."""

# ---------------------------------------------------------------------------------------- model


@dataclass(frozen=True)
class Config:
    """The node's run configuration from some time on: a :class:`~rc_verifier.runconfig.RunConfig`, plus where it came from."""

    run: RunConfig
    time_ns: int
    source: str  # where it came from: the config topic, the MCAP metadata, the command line
    next_run_id: int | None = None
    starts_run: bool = True
    text: str = ""  # the ~/config JSON as recorded, else RunConfig.to_json of ``run`` (see :meth:`json`)

    @classmethod
    def from_mode(cls, problem: Problem, eps: float, mode: str, budget: float, params: dict[str, float],
                  bounds: dict[str, tuple[float, float]], time_ns: int, source: str, next_run_id: int | None = None,
                  starts_run: bool = True) -> Config:
        """The old positional shape (problem, eps, mode, budget, params, bounds, time, source, ...)."""
        return cls(RunConfig.from_mode(problem, eps, mode, budget, params, bounds), time_ns, source, next_run_id, starts_run)

    # the run's fields, read through (``effective`` and the rows read them from here)
    @property
    def problem(self) -> Problem:
        return self.run.problem

    @property
    def eps(self) -> float:
        return self.run.eps

    @property
    def budget(self) -> float:
        return self.run.budget

    @property
    def params(self) -> dict[str, float]:
        return self.run.params

    @property
    def bounds(self) -> dict[str, tuple[float, float]]:
        return self.run.bounds

    @property
    def mode(self) -> str:
        """The old ``mode`` word of the run (a search, else the method), as the replay's JSON and old logs say it."""
        return self.run.legacy_mode

    def json(self) -> str:
        """The ``~/config`` JSON of this configuration: as recorded, else written by ``RunConfig.to_json``."""
        return self.text or self.run.to_json(node="rc-verifier replay", next_run_id=self.next_run_id, reason=self.source,
                                             starts_run=self.starts_run)

    def describe(self) -> dict[str, Any]:
        run = self.run
        return {"problem": run.problem.name, "eps": run.eps, "method": run.run_method, "search": run.run_search, "mode": self.mode,
                "budget": run.budget}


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
    mismatch: str = ""  # the recorded run had another problem, ε, method or inputs than the replayed one: what (a difference)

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



def _row_dict(r: Row, start: int) -> dict[str, Any]:
    if r.missing:  # nothing was replayed: no inputs to show (they are not in the bag, or not known)
        return {
            "time": max(r.time_ns - start, 0) / 1e9, "time_ns": r.time_ns, "run_id": r.run_id, "source": r.source,
            "trigger": r.trigger, "changed": "", "config_index": r.version, "params_seq": r.params_seq,
            "bounds_seq": r.bounds_seq, "problem": r.config.problem.name, "eps": r.config.eps, "method": r.config.run.run_method,
            "search": r.config.run.run_search, "mode": r.config.mode,
            "params": None, "input_box": None, "verdict": None, "robustness": "nan", "compute_time": "nan",
            "detail": r.missing, "recorded": r.recorded, "match": False, "skipped": None, "missing": r.missing,
            "mismatch": None, "verify_args": None,
        }
    params, names, lower, upper = effective(r.config.run, r.inputs)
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
        "method": r.config.run.run_method,
        "search": r.config.run.run_search,
        "mode": r.config.mode,
        "params": params,
        "input_box": {n: [lo, hi] for n, lo, hi in zip(names, lower, upper)},
        "verdict": r.verdict or None,
        "robustness": num(r.robustness),
        "compute_time": num(r.compute_time),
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
    params, names, lower, upper = effective(r.config.run, r.inputs)
    run = r.config.run
    args = [run.problem.name, "--eps", f"{run.eps:g}", "--method", run.run_method]
    if run.run_search:
        args += ["--search", run.run_search]
    args += ["--budget", f"{run.budget:g}"]
    for k, v in params.items():
        args += ["--param", f"{k}={v!r}"]
    for n, lo, hi in zip(names, lower, upper):
        args += ["--input", f"{n}={lo!r},{hi!r}"]
    return args

# ------------------------------------------------------------------------------------------ runs


def _fmt(value: float) -> str:
    return f"{value:g}"

