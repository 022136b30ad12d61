"""What a run returns: a verdict, the fields every method shares, and one typed certificate per method.

Like solve_ivp's OdeResult, a :class:`VerificationResult` carries what every method reports
(verdict, message, ε, robustness, counts, witness, …); what the verdict rests on differs by method
and lives in ``result.certificate``: a :class:`UniformCertificate` (the RC inequality and its
numbers), an :class:`AdaptiveCertificate` (cells and certified fractions) or a
:class:`ReachCertificate` (the proven bound of the set-based run). The flat attribute names of
schema 1 (``l_x``, ``lam``, ``coverage``, ``mode``, …) stay readable and writable as properties that
delegate to the certificate, so callers written against the flat record keep working.
"""

from __future__ import annotations

import enum
import math
from collections.abc import Mapping
from dataclasses import dataclass, field, fields
from typing import Any, ClassVar

import numpy as np

from .methods import SEARCHES  # schema 1's result.mode held these for uniform runs

#: 2: common fields plus ``certificate`` (schema 1's flat keys are still written, for one release)
SCHEMA_VERSION = 2



class Verdict(str, enum.Enum):
    """Outcome of one ε-relaxed run (an error is not a verdict: the engine raises; the node reports code ERROR)."""

    VERIFIED = "verified"
    FALSIFIED = "falsified"
    INCONCLUSIVE = "inconclusive"
    OVER_BUDGET = "over_budget"


def num(value: float | None) -> float | str | None:
    """JSON has no inf/NaN: write them as strings so nothing is silently rounded."""
    if value is None:
        return None
    value = float(value)
    if math.isnan(value):
        return "nan"
    if math.isinf(value):
        return "inf" if value > 0 else "-inf"
    return value


_num = num  # the old private spelling, still imported by callers


def number(value: Any, default: float = math.nan) -> float:
    """The inverse of :func:`num`: a JSON number or "inf"/"-inf"/"nan" as a float (None: ``default``)."""
    if value is None:
        return default
    try:
        return float(value)
    except (TypeError, ValueError):
        return default


def _optional(value: Any) -> float | None:
    return None if value is None else number(value)


def _plain(value: Any) -> Any:
    """A JSON-able copy of a certificate value (floats via :func:`num`, numpy scalars as Python numbers)."""
    if isinstance(value, Margin):
        return value.to_dict()
    if isinstance(value, (bool, np.bool_)):
        return bool(value)
    if isinstance(value, (float, np.floating)):
        return num(float(value))
    if isinstance(value, np.integer):
        return int(value)
    return value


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
            "g": num(self.g),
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
            g=number(d["g"]),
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
            "total": num(self.total),
            "integration": num(self.integration),
            "time_sampling": num(self.time_sampling),
            "err_end": num(self.err_end),
            "err_max": num(self.err_max),
            "substeps_per_segment": self.substeps,
            "method": self.method,
        }

    @staticmethod
    def from_dict(d: Mapping[str, Any]) -> Margin:
        return Margin(
            integration=number(d.get("integration")),
            time_sampling=number(d.get("time_sampling")),
            err_end=number(d.get("err_end")),
            err_max=number(d.get("err_max")),
            substeps=int(d.get("substeps_per_segment") or 0),
            method=str(d.get("method", "")),
        )


# ------------------------------------------------------------------------------------------ certificates


@dataclass
class Certificate:
    """What one method's verdict rests on. Typed fields per method; ``extra`` holds any figure a method adds beyond them.

    Subclasses name, in ``KEYS``, the JSON key of a field where it differs from the field's name, in
    ``LEGACY`` the flat schema-1 attribute of VerificationResult each field answers to, and in
    ``COVERAGE`` the fields that schema 1 kept in the untyped ``coverage`` dict.
    """

    kind: ClassVar[str] = "none"
    KEYS: ClassVar[dict[str, str]] = {}
    LEGACY: ClassVar[dict[str, str]] = {}
    COVERAGE: ClassVar[dict[str, str]] = {}  # schema-1 coverage key -> field
    extra: dict[str, Any] = field(default_factory=dict)

    def _fields(self) -> list[str]:
        return [f.name for f in fields(self) if f.name != "extra"]

    def to_dict(self) -> dict[str, Any]:
        out: dict[str, Any] = {"kind": self.kind}
        for name in self._fields():
            out[self.KEYS.get(name, name)] = _plain(getattr(self, name))
        for key, value in self.extra.items():
            out.setdefault(key, _plain(value))
        return out

    @classmethod
    def from_dict(cls, d: Mapping[str, Any]) -> Certificate:
        """The inverse of :meth:`to_dict` (numbers written as "inf"/"nan" come back as floats)."""
        kind = str(d.get("kind", "none"))
        target = next((c for c in CERTIFICATES if c.kind == kind), Certificate)
        cert = target()
        by_key = {target.KEYS.get(name, name): name for name in cert._fields()}
        for key, value in d.items():
            if key == "kind":
                continue
            name = by_key.get(key)
            if name is None:
                cert.extra[key] = value
            else:
                cert._assign(name, value)
        return cert

    def _assign(self, name: str, value: Any) -> None:
        """Set a field from its JSON value, decoding numbers written as strings."""
        current = getattr(self, name)
        if name == "margin":
            value = Margin.from_dict(value) if isinstance(value, Mapping) else value
        elif isinstance(current, float) and not isinstance(value, bool) and isinstance(value, (int, float, str)):
            value = number(value)
        elif name == "min_eps_for_budget":
            value = _optional(value)
        setattr(self, name, value)

    def legacy_get(self, attr: str, key: str, default: Any) -> Any:
        name = self.LEGACY.get(attr)
        if name is not None:
            return getattr(self, name)
        return self.extra.get(key, default)

    def legacy_set(self, attr: str, key: str, value: Any) -> None:
        name = self.LEGACY.get(attr)
        if name is not None:
            setattr(self, name, value)
        else:
            self.extra[key] = value

    def coverage(self) -> dict[str, Any]:
        """Schema 1's ``coverage`` dict: the coverage fields (under their old keys) and the extras."""
        out = {key: getattr(self, name) for key, name in self.COVERAGE.items()}
        for key, value in self.extra.items():
            if key not in _LEGACY_KEYS:
                out.setdefault(key, value)
        return out

    def set_coverage(self, values: Mapping[str, Any]) -> None:
        for key, value in values.items():
            name = self.COVERAGE.get(key)
            if name is not None:
                setattr(self, name, value)
            else:
                self.extra[key] = value


@dataclass
class UniformCertificate(Certificate):
    """The uniform method's proof: the RC inequality λα_x + γα_u + margin/L_b < σ and every number in it."""

    kind: ClassVar[str] = "uniform"
    KEYS: ClassVar[dict[str, str]] = {"l_x": "L_x", "l_u": "L_u", "l_b": "L_b"}
    LEGACY: ClassVar[dict[str, str]] = {
        "margin": "margin", "alpha_x": "alpha_x", "alpha_u": "alpha_u", "transform": "transform",
        "transform_source": "transform_source", "l_x": "l_x", "l_u": "l_u", "l_b": "l_b",
        "lipschitz_source": "lipschitz_source", "lipschitz_sound": "lipschitz_sound", "bound": "bound",
        "lam": "rc_lambda", "rc_lambda": "rc_lambda", "gamma": "rc_gamma", "rc_gamma": "rc_gamma", "sigma": "sigma",
        "rc_lhs": "rc_lhs", "rc_holds": "rc_holds", "min_eps_for_budget": "min_eps_for_budget",
    }

    search: str = ""  # tree (§3.1) or grid (§3.2)
    bound: str = "norm"  # "norm": Theorems 2–3 with L_x; "lognorm": the one-sided bound, l_x holds μ̄
    alpha_x: float = math.nan
    alpha_u: float = math.nan
    transform: dict[str, Any] = field(default_factory=dict)  # T_x, T_u, T_c (Theorem 3)
    transform_source: str = ""
    l_x: float = math.nan  # L_x for bound "norm", μ̄ (one-sided logarithmic norm) for "lognorm"
    l_u: float = math.nan
    l_b: float = math.nan  # the spec's Lipschitz constant in force
    lipschitz_source: str = ""
    lipschitz_sound: bool = True
    rc_lambda: float = math.nan
    rc_gamma: float = math.nan
    sigma: float = math.nan
    rc_lhs: float = math.nan  # λ α_x + γ α_u + margin / L_b, to compare with σ
    rc_holds: bool = False
    margin: Margin | None = None
    min_eps_for_budget: float | None = None  # over_budget: the smallest ε the budget can certify


_ADAPTIVE_COVERAGE = (
    "certified_fraction", "floor_fraction", "open_fraction", "certified_by_depth", "bound_width_by_depth",
    "cells_certified", "cells_at_floor", "cells_open", "worst_open_cells", "g_lower_bound",
)


@dataclass
class AdaptiveCertificate(Certificate):
    """The adaptive search's proof: X_init × U split into cells, each certified by its own local bound."""

    kind: ClassVar[str] = "adaptive"
    KEYS: ClassVar[dict[str, str]] = {"l_b": "L_b"}
    LEGACY: ClassVar[dict[str, str]] = {
        "margin": "margin", "transform": "transform", "transform_source": "metric", "l_x": "mu_max", "l_b": "l_b",
        "lipschitz_source": "lipschitz_source", "lipschitz_sound": "lipschitz_sound", "bound": "bound",
    }
    COVERAGE: ClassVar[dict[str, str]] = {k: k for k in _ADAPTIVE_COVERAGE}

    metric: str = ""  # the norm deviations are measured in (its label)
    transform: dict[str, Any] = field(default_factory=dict)  # {"metric_R": R}
    mu_max: float = math.nan  # the largest local μ₂ used (schema 1: l_x)
    l_b: float = math.nan
    lipschitz_source: str = ""
    lipschitz_sound: bool = True
    bound: str = "local-lognorm2"
    margin: Margin | None = None  # its integration holds the largest numerical share of a certified cell's bound
    certified_fraction: float = 0.0
    floor_fraction: float = 0.0
    open_fraction: float = 1.0
    certified_by_depth: dict[str, Any] = field(default_factory=dict)
    bound_width_by_depth: dict[str, Any] = field(default_factory=dict)
    cells_certified: int = 0
    cells_at_floor: int = 0
    cells_open: int = 1
    worst_open_cells: list[dict[str, Any]] = field(default_factory=list)
    g_lower_bound: float | str | None = -math.inf  # None once a violation is known


@dataclass
class ReachCertificate(Certificate):
    """The set-based proof: a proven lower bound of g over every trajectory (zonotopes, validated remainders)."""

    kind: ClassVar[str] = "reach"
    KEYS: ClassVar[dict[str, str]] = {"technique": "method"}
    COVERAGE: ClassVar[dict[str, str]] = {
        "method": "technique", "g_lower_bound": "g_lower_bound", "tightest": "tightest", "steps": "steps",
        "parts_total": "parts_total", "parts_proven": "parts_proven", "proven_fraction": "proven_fraction",
    }

    technique: str = ""  # what the enclosures are (schema 1: coverage["method"])
    g_lower_bound: float = -math.inf
    tightest: dict[str, Any] = field(default_factory=dict)  # where the bound is tightest: time, predicate
    steps: int = 0
    parts_total: int = 0
    parts_proven: int = 0
    proven_fraction: float = 0.0


CERTIFICATES: tuple[type[Certificate], ...] = (UniformCertificate, AdaptiveCertificate, ReachCertificate)


def certificate_for(method: str, search: str = "") -> Certificate:
    """An empty certificate of the kind ``method`` produces (probe, auto: the generic one)."""
    if method == "uniform":
        return UniformCertificate(search=search)
    if method == "adaptive":
        return AdaptiveCertificate()
    if method == "reach":
        return ReachCertificate()
    return Certificate()


#: schema 1's flat attributes that now live in the certificate: attribute -> (schema-1 JSON key, default)
_LEGACY: dict[str, tuple[str, Any]] = {
    "margin": ("margin", None),
    "alpha_x": ("alpha_x", math.nan),
    "alpha_u": ("alpha_u", math.nan),
    "transform": ("transform", None),
    "transform_source": ("transform_source", ""),
    "l_x": ("L_x", math.nan),
    "l_u": ("L_u", math.nan),
    "l_b": ("L_b", math.nan),
    "lipschitz_source": ("lipschitz_source", ""),
    "lipschitz_sound": ("lipschitz_sound", True),
    "bound": ("bound", "norm"),
    "rc_lambda": ("lambda", math.nan),
    "rc_gamma": ("gamma", math.nan),
    "sigma": ("sigma", math.nan),
    "rc_lhs": ("rc_lhs", math.nan),
    "rc_holds": ("rc_holds", False),
    "min_eps_for_budget": ("min_eps_for_budget", None),
}
_LEGACY_KEYS = {key for key, _ in _LEGACY.values()}
#: old attribute spellings -> the current one
_ALIASES = {"lam": "rc_lambda", "gamma": "rc_gamma"}


class _LiveCoverage(dict):
    """``result.coverage`` of schema 1: a dict whose item writes reach the certificate (adaptive sets keys in place)."""

    def __init__(self, cert: Certificate) -> None:
        super().__init__(cert.coverage())
        self._cert = cert

    def __setitem__(self, key: str, value: Any) -> None:
        super().__setitem__(key, value)
        self._cert.set_coverage({key: value})

    def update(self, *args: Any, **kwargs: Any) -> None:  # type: ignore[override]
        values = dict(*args, **kwargs)
        super().update(values)
        self._cert.set_coverage(values)


def _delegate(attr: str) -> property:
    key, default = _LEGACY[attr]

    def get(self: VerificationResult) -> Any:
        cert = self.certificate
        if cert is None:
            return {} if attr == "transform" else default
        value = cert.legacy_get(attr, key, default)
        return {} if value is None and attr == "transform" else value

    def set_(self: VerificationResult, value: Any) -> None:
        self._cert().legacy_set(attr, key, value)

    return property(get, set_, doc=f"the certificate's {attr} (schema 1's flat {key!r})")


@dataclass(init=False)
class VerificationResult:
    """The verdict of one ε-relaxed run: the fields every method shares, and its ``certificate``.

    Construct with the common fields and ``certificate=``; the flat keywords of schema 1 (``mode``,
    ``l_x``, ``lam``, ``coverage``, …) are still accepted and stored in the certificate.
    """

    verdict: Verdict
    message: str
    problem: str
    eps: float
    #: where ``eps`` came from: "given" (by the caller), "problem" (the problem file's), "derived" (neither:
    #: spec_bounds.default_eps, its reason first in ``checks``), or "" (a result written before this field)
    eps_source: str
    #: the method that produced this verdict: "uniform", "adaptive", "reach", "probe" (or "auto" before one decided)
    method: str
    robustness: float  # verified: the proven lower bound of g; falsified: the witness's g
    suggested_eps: float | None
    budget: float | None
    counts: dict[str, Any]
    wall_time: float
    witness: Witness | None
    params: dict[str, float]
    input_box: list[list[float]]
    problem_summary: dict[str, Any]
    checks: list[str]
    #: method="auto": every method tried, in order, with its time and outcome
    attempts: list[dict[str, Any]]
    certificate: Certificate | None

    def __init__(
        self,
        verdict: Verdict,
        message: str = "",
        problem: str = "",
        mode: str | None = None,
        eps: float = math.nan,
        *,
        method: str = "",
        robustness: float = math.nan,
        suggested_eps: float | None = None,
        budget: float | None = None,
        counts: dict[str, Any] | None = None,
        wall_time: float = 0.0,
        witness: Witness | None = None,
        params: dict[str, float] | None = None,
        input_box: list[list[float]] | None = None,
        problem_summary: dict[str, Any] | None = None,
        checks: list[str] | None = None,
        attempts: list[dict[str, Any]] | None = None,
        certificate: Certificate | None = None,
        coverage: Mapping[str, Any] | None = None,
        eps_source: str = "",
        **legacy: Any,
    ) -> None:
        self.verdict = verdict
        self.message = message
        self.problem = problem
        self.eps = eps
        self.eps_source = eps_source
        search = mode if mode in SEARCHES else ""
        self.method = method or ("uniform" if search else (mode or ""))
        self.robustness = robustness
        self.suggested_eps = suggested_eps
        self.budget = budget
        self.counts = {} if counts is None else counts
        self.wall_time = wall_time
        self.witness = witness
        self.params = {} if params is None else params
        self.input_box = [] if input_box is None else input_box
        self.problem_summary = {} if problem_summary is None else problem_summary
        self.checks = [] if checks is None else checks
        self.attempts = [] if attempts is None else attempts
        if certificate is None and self.method in ("uniform", "adaptive", "reach"):
            certificate = certificate_for(self.method, search)
        self.certificate = certificate
        if search and isinstance(certificate, UniformCertificate) and not certificate.search:
            certificate.search = search
        for name, value in legacy.items():
            name = _ALIASES.get(name, name)
            if name not in _LEGACY:
                raise TypeError(f"VerificationResult() got an unexpected keyword argument {name!r}")
            setattr(self, name, value)
        if coverage is not None:
            self.coverage = coverage

    def _cert(self) -> Certificate:
        if self.certificate is None:
            self.certificate = certificate_for(self.method, "")
        return self.certificate

    # -------------------------------------------------------------- schema 1's flat names (delegating)

    margin = _delegate("margin")
    alpha_x = _delegate("alpha_x")
    alpha_u = _delegate("alpha_u")
    transform = _delegate("transform")
    transform_source = _delegate("transform_source")
    l_x = _delegate("l_x")
    l_u = _delegate("l_u")
    l_b = _delegate("l_b")
    lipschitz_source = _delegate("lipschitz_source")
    lipschitz_sound = _delegate("lipschitz_sound")
    bound = _delegate("bound")
    rc_lambda = _delegate("rc_lambda")
    rc_gamma = _delegate("rc_gamma")
    lam = rc_lambda  # the old spelling of rc_lambda
    gamma = rc_gamma  # the old spelling of rc_gamma
    sigma = _delegate("sigma")
    rc_lhs = _delegate("rc_lhs")
    rc_holds = _delegate("rc_holds")
    min_eps_for_budget = _delegate("min_eps_for_budget")

    @property
    def mode(self) -> str:
        """Schema 1's ``mode``: the uniform search's name (tree, grid), else the method's."""
        cert = self.certificate
        if isinstance(cert, UniformCertificate) and cert.search:
            return cert.search
        return self.method

    @mode.setter
    def mode(self, value: str) -> None:
        if value in SEARCHES:
            self.method = "uniform"
            cert = self._cert()
            if isinstance(cert, UniformCertificate):
                cert.search = value
        else:
            self.method = value

    @property
    def search(self) -> str:
        """The uniform method's search (tree or grid); "" for the other methods."""
        cert = self.certificate
        return cert.search if isinstance(cert, UniformCertificate) else ""

    @property
    def coverage(self) -> dict[str, Any] | None:
        """Schema 1's untyped coverage dict (adaptive and reach; None for the others). Item writes reach the certificate."""
        cert = self.certificate
        if cert is None or not (cert.COVERAGE or any(k not in _LEGACY_KEYS for k in cert.extra)):
            return None
        return _LiveCoverage(cert)

    @coverage.setter
    def coverage(self, value: Mapping[str, Any] | None) -> None:
        if value is not None:
            self._cert().set_coverage(value)

    # -------------------------------------------------------------- text and JSON

    @property
    def claim(self) -> str:
        """One paragraph: what the verdict rests on, with its numbers."""
        parts = [self.message]
        if self.attempts:
            tried = "; ".join(
                f"{a.get('method')}: {a.get('verdict')} in {float(a.get('wall_time', 0.0)):.3g} s" for a in self.attempts
            )
            parts.append(f"Methods tried (auto): {tried}.")
        cert = self.certificate
        if isinstance(cert, ReachCertificate):
            parts.append(
                f"Set-based reachability (docs/reach.md): proven lower bound of g = {cert.g_lower_bound}; "
                f"{'; '.join(self.checks)}"
            )
            return " ".join(parts)
        if isinstance(cert, AdaptiveCertificate):
            parts.append(
                f"Adaptive search (docs/adaptive.md): {cert.cells_certified} cell(s) certified covering "
                f"{100 * number(cert.certified_fraction, 0.0):.4g} % of X_init × U; metric: {cert.metric}; "
                f"largest local μ₂ = {cert.mu_max:.6g}; L_b = {cert.l_b:g}; {cert.lipschitz_source}."
            )
            if cert.margin is not None:
                parts.append(
                    f"Largest numerical share (integration estimate + time sampling) of a certified cell's bound: "
                    f"{cert.margin.integration:.3g}, with {cert.margin.substeps} RK steps per segment."
                )
            return " ".join(parts)
        if isinstance(cert, UniformCertificate):
            if cert.margin is not None and math.isfinite(cert.rc_lhs):
                parts.append(
                    f"RC inequality: λ·α_x + γ·α_u + margin/L_b = {cert.rc_lambda:.6g}·{cert.alpha_x:.6g} + "
                    f"{cert.rc_gamma:.6g}·{cert.alpha_u:.6g} + {cert.margin.total:.3g}/{cert.l_b:g} = {cert.rc_lhs:.6g} "
                    f"{'<' if cert.rc_holds else '>='} σ = ε/L_b = {cert.sigma:.6g}."
                )
            if cert.lipschitz_source:
                label = "μ_x (one-sided, logarithmic norm)" if cert.bound == "lognorm" else "L_x"
                parts.append(f"{label} = {cert.l_x:.6g}, L_u = {cert.l_u:.6g} ({cert.lipschitz_source}).")
        return " ".join(parts)

    def to_dict(self) -> dict[str, Any]:
        """JSON-able, schema 2 (docs/result_json.md): common fields, ``certificate``, and schema 1's flat keys."""
        out: dict[str, Any] = {
            "schema_version": SCHEMA_VERSION,
            "verdict": self.verdict.value,
            "message": self.message,
            "claim": self.claim,
            "problem": self.problem,
            "method": self.method or "uniform",
            "eps": num(self.eps),
            "eps_source": self.eps_source,
            "robustness": num(self.robustness),
            "suggested_eps": num(self.suggested_eps),
            "budget": num(self.budget),
            "counts": {k: num(v) if isinstance(v, float) else v for k, v in self.counts.items()},
            "wall_time": self.wall_time,
            "witness": self.witness.to_dict() if self.witness else None,
            "params": self.params,
            "state_names": list(self.problem_summary.get("states", [])),
            "input_names": list(self.problem_summary.get("inputs", [])),
            "input_box": self.input_box,
            "problem_summary": self.problem_summary,
            "checks": self.checks,
            "attempts": self.attempts,
            "certificate": self.certificate.to_dict() if self.certificate is not None else None,
        }
        # schema 1's flat keys, for one release (readers: use "certificate"; "lambda"/"gamma" are rc_lambda/rc_gamma)
        out["mode"] = self.mode
        for attr, (key, _) in _LEGACY.items():
            out[key] = _plain(getattr(self, attr))
        out["coverage"] = self.coverage
        return out

    @staticmethod
    def from_dict(d: Mapping[str, Any]) -> VerificationResult:
        """A result from its JSON: schema 2, or schema 1's flat record (``lambda``/``lam`` read as rc_lambda)."""
        version = int(d.get("schema_version") or 1)
        if version > SCHEMA_VERSION:
            raise ValueError(f"result schema_version {version} is newer than this rc_verifier reads ({SCHEMA_VERSION})")
        counts = {k: number(v) if v in ("inf", "-inf", "nan") else v for k, v in (d.get("counts") or {}).items()}
        witness = d.get("witness")
        result = VerificationResult(
            Verdict(str(d["verdict"])),
            message=str(d.get("message", "")),
            problem=str(d.get("problem", "")),
            eps=number(d.get("eps")),
            eps_source=str(d.get("eps_source") or ""),
            method=str(d.get("method") or ""),
            robustness=number(d.get("robustness")),
            suggested_eps=_optional(d.get("suggested_eps")),
            budget=_optional(d.get("budget")),
            counts=counts,
            wall_time=float(d.get("wall_time") or 0.0),
            witness=Witness.from_dict(witness) if witness else None,
            params=dict(d.get("params") or {}),
            input_box=[list(row) for row in d.get("input_box") or []],
            problem_summary=dict(d.get("problem_summary") or {}),
            checks=list(d.get("checks") or []),
            attempts=list(d.get("attempts") or []),
            certificate=Certificate.from_dict(d["certificate"]) if isinstance(d.get("certificate"), Mapping) else None,
        )
        if version >= 2 and result.certificate is not None:
            return result
        mode = str(d.get("mode") or "")
        if not result.method:
            result.method = "uniform" if mode in SEARCHES or not mode else mode
        result.certificate = certificate_for(result.method, mode if mode in SEARCHES else "")
        _read_flat(result, d)
        return result


def _read_flat(result: VerificationResult, d: Mapping[str, Any]) -> None:
    """Schema 1's flat keys into the result's certificate (old spellings of λ and γ included)."""
    spelled = {"rc_lambda": ("rc_lambda", "lambda", "lam"), "rc_gamma": ("rc_gamma", "gamma")}
    for attr, (key, _) in _LEGACY.items():
        value = next((d[k] for k in spelled.get(attr, (key,)) if k in d), None)
        if value is None:
            continue
        if attr == "margin":
            value = Margin.from_dict(value)
        elif attr == "min_eps_for_budget":
            value = _optional(value)
        elif isinstance(value, (int, float, str)) and not isinstance(value, bool) and attr not in (
            "transform_source", "lipschitz_source", "bound"
        ):
            value = number(value)
        setattr(result, attr, value)
    if isinstance(d.get("coverage"), Mapping):
        result.coverage = dict(d["coverage"])

