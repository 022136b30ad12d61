"""What a run returns: a verdict and every number the claim rests on (like solve_ivp's OdeResult)."""

from __future__ import annotations

import enum
import math
from dataclasses import dataclass, field
from typing import Any

import numpy as np

SCHEMA_VERSION = 1


class Verdict(str, enum.Enum):
    """Outcome of one ε-relaxed run."""

    VERIFIED = "verified"
    FALSIFIED = "falsified"
    INCONCLUSIVE = "inconclusive"
    OVER_BUDGET = "over_budget"
    ERROR = "error"


@dataclass
class Witness:
    """A trajectory re-simulated with the reference integrator: times, states, inputs and g."""

    state_names: list[str]
    input_names: list[str]
    times: np.ndarray  # (T,)
    states: np.ndarray  # (T, n)
    inputs: np.ndarray  # (T, m): the input applied on the segment containing each sample
    g: float
    genuine: bool
    initial_state: np.ndarray  # (n,)
    input_sequence: np.ndarray  # (segments, m)

    def to_dict(self) -> dict[str, Any]:
        return {
            "state_names": list(self.state_names),
            "input_names": list(self.input_names),
            "times": self.times.tolist(),
            "states": self.states.tolist(),
            "inputs": self.inputs.tolist(),
            "g": _num(self.g),
            "genuine": bool(self.genuine),
            "initial_state": self.initial_state.tolist(),
            "input_sequence": self.input_sequence.tolist(),
        }

    @staticmethod
    def from_dict(d: dict[str, Any]) -> Witness:
        n, m = len(d["state_names"]), len(d["input_names"])
        return Witness(
            state_names=list(d["state_names"]),
            input_names=list(d["input_names"]),
            times=np.asarray(d["times"], dtype=float),
            states=np.asarray(d["states"], dtype=float).reshape(-1, n),
            inputs=np.asarray(d["inputs"], dtype=float).reshape(-1, m),
            g=float(d["g"]) if d["g"] is not None else math.nan,
            genuine=bool(d["genuine"]),
            initial_state=np.asarray(d["initial_state"], dtype=float),
            input_sequence=np.asarray(d["input_sequence"], dtype=float).reshape(-1, m),
        )

    def summary(self) -> str:
        seq = "; ".join(", ".join(f"{v:.4g}" for v in row) for row in self.input_sequence) or "none"
        x0 = ", ".join(f"{name}={v:.4g}" for name, v in zip(self.state_names, self.initial_state))
        kind = "genuine" if self.genuine else "relaxed"
        return f"{kind} witness g={self.g:.4g} from ({x0}) with inputs [{seq}]"


@dataclass
class Margin:
    """The part of ε spent on the numerics, so that the proof holds for real trajectories."""

    integration: float  # L_b (λ e_end/‖T_x⁻¹‖ + ‖T_x‖ e_max)
    time_sampling: float  # spec checked at sampled instants: rate · h / 2
    err_end: float  # largest end-of-segment error (transformed infinity norm)
    err_max: float  # largest error at any sample
    substeps: int  # RK steps per segment
    method: str

    @property
    def total(self) -> float:
        return self.integration + self.time_sampling

    def to_dict(self) -> dict[str, Any]:
        return {
            "total": _num(self.total),
            "integration": _num(self.integration),
            "time_sampling": _num(self.time_sampling),
            "err_end": _num(self.err_end),
            "err_max": _num(self.err_max),
            "substeps_per_segment": self.substeps,
            "method": self.method,
        }


@dataclass
class VerificationResult:
    """The verdict of one ε-relaxed run, and every number a caller needs to check it."""

    verdict: Verdict
    message: str
    problem: str
    mode: str
    eps: float
    margin: Margin | None = None
    alpha_x: float = math.nan
    alpha_u: float = math.nan
    transform: dict[str, Any] = field(default_factory=dict)
    transform_source: str = ""
    l_x: float = math.nan
    l_u: float = math.nan
    l_b: float = math.nan
    lipschitz_source: str = ""
    lipschitz_sound: bool = True
    bound: str = "norm"  # "norm": Theorems 2–3 with L_x; "lognorm": the one-sided bound, L_x holds μ̄
    lam: float = math.nan
    gamma: float = math.nan
    sigma: float = math.nan
    rc_lhs: float = math.nan  # λ α_x + γ α_u + margin / L_b, to compare with σ
    rc_holds: bool = False
    robustness: float = math.nan
    suggested_eps: float | None = None
    min_eps_for_budget: float | None = None
    budget: float | None = None
    counts: dict[str, Any] = field(default_factory=dict)
    wall_time: float = 0.0
    witness: Witness | None = None
    params: dict[str, float] = field(default_factory=dict)
    input_box: list[list[float]] = field(default_factory=list)
    problem_summary: dict[str, Any] = field(default_factory=dict)
    checks: list[str] = field(default_factory=list)
    #: adaptive search only: how much of X_init × U is certified, at which depth, and what is still open
    coverage: dict[str, Any] | None = None
    #: the method that produced this verdict ("uniform", "adaptive", "reach"); mode keeps the search's own name
    method: str = ""
    #: method="auto": every method tried, in order, with its time and outcome
    attempts: list[dict[str, Any]] = field(default_factory=list)

    @property
    def claim(self) -> str:
        """One paragraph: what the verdict rests on, with its numbers."""
        parts = [self.message]
        if self.attempts:
            tried = "; ".join(
                f"{a.get('method')}: {a.get('verdict')} in {float(a.get('wall_time', 0.0)):.3g} s" for a in self.attempts
            )
            parts.append(f"Methods tried (auto): {tried}.")
        if self.mode == "reach":
            cov = self.coverage or {}
            parts.append(
                f"Set-based reachability (docs/reach.md): proven lower bound of g = {cov.get('g_lower_bound', self.robustness)}; "
                f"{'; '.join(self.checks)}"
            )
            return " ".join(parts)
        if self.mode == "adaptive":
            cov = self.coverage or {}
            parts.append(
                f"Adaptive search (docs/adaptive.md): {cov.get('cells_certified', 0)} cell(s) certified covering "
                f"{100 * float(cov.get('certified_fraction', 0.0)):.4g} % of X_init × U; metric: {self.transform_source}; "
                f"largest local μ₂ = {self.l_x:.6g}; L_b = {self.l_b:g}; {self.lipschitz_source}."
            )
            if self.margin is not None:
                parts.append(
                    f"Largest numerical share (integration estimate + time sampling) of a certified cell's bound: "
                    f"{self.margin.integration:.3g}, with {self.margin.substeps} RK steps per segment."
                )
            return " ".join(parts)
        if self.margin is not None and math.isfinite(self.rc_lhs):
            parts.append(
                f"RC inequality: λ·α_x + γ·α_u + margin/L_b = {self.lam:.6g}·{self.alpha_x:.6g} + "
                f"{self.gamma:.6g}·{self.alpha_u:.6g} + {self.margin.total:.3g}/{self.l_b:g} = {self.rc_lhs:.6g} "
                f"{'<' if self.rc_holds else '>='} σ = ε/L_b = {self.sigma:.6g}."
            )
        if self.lipschitz_source:
            label = "μ_x (one-sided, logarithmic norm)" if self.bound == "lognorm" else "L_x"
            parts.append(f"{label} = {self.l_x:.6g}, L_u = {self.l_u:.6g} ({self.lipschitz_source}).")
        return " ".join(parts)

    def to_dict(self) -> dict[str, Any]:
        """JSON-able; the schema is documented in the README (schema_version)."""
        return {
            "schema_version": SCHEMA_VERSION,
            "verdict": self.verdict.value,
            "message": self.message,
            "claim": self.claim,
            "problem": self.problem,
            "mode": self.mode,
            "eps": _num(self.eps),
            "margin": self.margin.to_dict() if self.margin else None,
            "alpha_x": _num(self.alpha_x),
            "alpha_u": _num(self.alpha_u),
            "transform": self.transform,
            "transform_source": self.transform_source,
            "L_x": _num(self.l_x),
            "L_u": _num(self.l_u),
            "L_b": _num(self.l_b),
            "lipschitz_source": self.lipschitz_source,
            "lipschitz_sound": self.lipschitz_sound,
            "bound": self.bound,
            "lambda": _num(self.lam),
            "gamma": _num(self.gamma),
            "sigma": _num(self.sigma),
            "rc_lhs": _num(self.rc_lhs),
            "rc_holds": self.rc_holds,
            "robustness": _num(self.robustness),
            "suggested_eps": _num(self.suggested_eps),
            "min_eps_for_budget": _num(self.min_eps_for_budget),
            "budget": _num(self.budget),
            "counts": {k: _num(v) if isinstance(v, float) else v for k, v in self.counts.items()},
            "wall_time": self.wall_time,
            "witness": self.witness.to_dict() if self.witness else None,
            "params": self.params,
            "state_names": list(self.problem_summary.get("states", [])),
            "input_names": list(self.problem_summary.get("inputs", [])),
            "input_box": self.input_box,
            "problem_summary": self.problem_summary,
            "checks": self.checks,
            "coverage": self.coverage,
            "method": self.method or ("adaptive" if self.mode == "adaptive" else "reach" if self.mode == "reach" else "uniform"),
            "attempts": self.attempts,
        }


def _num(value: float | None) -> float | str | None:
    """JSON has no inf/NaN: write them as strings so nothing is silently rounded."""
    if value is None:
        return None
    value = float(value)
    if math.isnan(value):
        return "nan"
    if math.isinf(value):
        return "inf" if value > 0 else "-inf"
    return value
