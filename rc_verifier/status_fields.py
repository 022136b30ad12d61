"""The one mapping of a run's result (and its configuration, inputs and run ids) to VerificationStatus fields, no ROS.

Why apart from the message classes: the node (rclpy, ``ros/convert.py``) and the replay (rosbags) must
write the same numbers into the same fields, and the worker computes them in its own process (the
node's executor then only copies them into a message). :class:`StatusFields` is plain data: it pickles
across the worker boundary; the adapters build their message type from :meth:`StatusFields.message_fields`.
Verdict codes come from ``status_codes.py`` only.
"""

from __future__ import annotations

import math
from collections.abc import Mapping
from dataclasses import dataclass, field, fields, replace
from typing import Any

from rc_verifier.inputs import NAN, Inputs, to_float
from rc_verifier.status_codes import VERDICT_CODES, VERDICT_LABELS

ERROR = VERDICT_CODES["error"]


def to_count(value: Any) -> int:
    """A uint64 field: counts the engine did not report (or reported as non-finite) become 0."""
    number = to_float(value)
    if not math.isfinite(number) or number < 0:
        return 0
    return int(number)


@dataclass(frozen=True)
class WitnessFields:
    """A witness trajectory: states by row (the Path needs rows), inputs flattened row-major as the message has them."""

    state_names: list[str] = field(default_factory=list)
    input_names: list[str] = field(default_factory=list)
    times: list[float] = field(default_factory=list)
    states: list[list[float]] = field(default_factory=list)
    inputs: list[float] = field(default_factory=list)
    g: float = NAN
    genuine: bool = False

    @classmethod
    def from_dict(cls, witness: Mapping[str, Any]) -> WitnessFields:
        return cls(
            state_names=[str(s) for s in witness.get("state_names", [])],
            input_names=[str(s) for s in witness.get("input_names", [])],
            times=[float(t) for t in witness.get("times", [])],
            states=[[float(v) for v in row] for row in witness.get("states", [])],
            inputs=[float(v) for row in witness.get("inputs", []) for v in row],
            g=to_float(witness.get("g")),
            genuine=bool(witness.get("genuine", False)),
        )

    def message_fields(self) -> dict[str, Any]:
        """Keyword arguments of a WitnessTrajectory (states flattened row-major)."""
        return {
            "state_names": self.state_names,
            "input_names": self.input_names,
            "times": self.times,
            "states": [v for row in self.states for v in row],
            "inputs": self.inputs,
            "g": self.g,
            "genuine": self.genuine,
        }

    def as_dict(self) -> dict[str, Any]:
        """The witness in ``VerificationResult.to_dict()``'s shape, as far as ``convert.witness_path`` reads it."""
        return {"state_names": self.state_names, "input_names": self.input_names, "times": self.times, "states": self.states, "g": self.g}


@dataclass(frozen=True)
class StatusFields:
    """The field values of one VerificationStatus, header aside (stamps in ns; the adapters convert them)."""

    verdict: int
    problem: str = ""
    detail: str = ""
    run_id: int = 0
    params_seq: int = 0
    params_stamp_ns: int = 0
    bounds_seq: int = 0
    bounds_stamp_ns: int = 0
    method: str = ""
    mode: str = ""
    eps: float = NAN
    margin: float = NAN
    alpha_x: float = NAN
    alpha_u: float = NAN
    rc_lambda: float = NAN
    rc_gamma: float = NAN
    rc_sigma: float = NAN
    rc_lhs: float = NAN
    l_x: float = NAN
    l_u: float = NAN
    lipschitz_source: str = ""
    robustness: float = NAN
    nodes: int = 0
    segments: int = 0
    cells: int = 0
    compute_time: float = NAN
    param_names: list[str] = field(default_factory=list)
    param_values: list[float] = field(default_factory=list)
    input_names: list[str] = field(default_factory=list)
    input_lower: list[float] = field(default_factory=list)
    input_upper: list[float] = field(default_factory=list)
    witness: WitnessFields | None = None

    @property
    def verdict_label(self) -> str:
        return VERDICT_LABELS[self.verdict]

    @property
    def has_witness(self) -> bool:
        return self.witness is not None

    @classmethod
    def from_result(cls, result: Any) -> StatusFields:
        """The verdict, numbers, inputs and witness of a run (a VerificationResult or its ``to_dict()``)."""
        r: Mapping[str, Any] = result if isinstance(result, Mapping) else result.to_dict()
        counts = r.get("counts") or {}
        margin = r.get("margin") or {}
        summary = r.get("problem_summary") or {}
        params = r.get("params") or {}
        box = r.get("input_box") or []
        witness = r.get("witness")
        return cls(
            verdict=VERDICT_CODES.get(str(r.get("verdict")), ERROR),
            problem=str(r.get("problem", "")),
            detail=str(r.get("message", "")),
            method=str(r.get("method", "")),
            mode=str(r.get("mode", "")),
            eps=to_float(r.get("eps")),
            margin=to_float(margin.get("total")),
            alpha_x=to_float(r.get("alpha_x")),
            alpha_u=to_float(r.get("alpha_u")),
            rc_lambda=to_float(r.get("rc_lambda", r.get("lambda"))),
            rc_gamma=to_float(r.get("rc_gamma", r.get("gamma"))),
            rc_sigma=to_float(r.get("rc_sigma", r.get("sigma"))),
            rc_lhs=to_float(r.get("rc_lhs")),
            l_x=to_float(r.get("L_x", r.get("l_x"))),
            l_u=to_float(r.get("L_u", r.get("l_u"))),
            lipschitz_source=str(r.get("lipschitz_source", "")),
            robustness=to_float(r.get("robustness")),
            nodes=to_count(counts.get("nodes")),
            segments=to_count(counts.get("segments")),
            cells=to_count(counts.get("cells")),
            compute_time=to_float(r.get("wall_time")),
            param_names=[str(k) for k in params],
            param_values=[to_float(v) for v in params.values()],
            input_names=[str(s) for s in summary.get("inputs", r.get("input_names", []))][: len(box)],
            input_lower=[to_float(lo) for lo, _ in box],
            input_upper=[to_float(hi) for _, hi in box],
            witness=WitnessFields.from_dict(witness) if witness is not None else None,
        )

    @classmethod
    def blank(cls, verdict: int, problem: str, detail: str) -> StatusFields:
        """A status without run numbers (RUNNING, ERROR, UNKNOWN): every number NaN, so none is mistaken for a result."""
        return cls(verdict=verdict, problem=problem, detail=detail)

    def for_run(
        self,
        run_id: int,
        inputs: Inputs,
        *,
        params: Mapping[str, float] | None = None,
        input_names: list[str] | None = None,
        lower: list[float] | None = None,
        upper: list[float] | None = None,
    ) -> StatusFields:
        """Run id, the inputs' seqs and stamps, and (where the result reported none) the run's parameters and box."""
        changes: dict[str, Any] = {
            "run_id": int(run_id),
            "params_seq": inputs.params_seq,
            "params_stamp_ns": inputs.params_stamp,
            "bounds_seq": inputs.bounds_seq,
            "bounds_stamp_ns": inputs.bounds_stamp,
        }
        if not self.param_names and params is not None:
            changes["param_names"], changes["param_values"] = list(params), [float(v) for v in params.values()]
        if not self.input_names and input_names is not None:
            changes["input_names"], changes["input_lower"], changes["input_upper"] = list(input_names), list(lower or []), list(upper or [])
        return replace(self, **changes)

    def replace(self, **changes: Any) -> StatusFields:
        return replace(self, **changes)

    def message_fields(self) -> dict[str, Any]:
        """Every VerificationStatus field but header, the stamps and witness (the adapters set those), by name."""
        out = {f.name: getattr(self, f.name) for f in fields(self) if f.name not in ("params_stamp_ns", "bounds_stamp_ns", "witness")}
        out["verdict_label"] = self.verdict_label
        out["has_witness"] = self.has_witness
        return out
