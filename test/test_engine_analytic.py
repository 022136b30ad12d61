"""The engine against systems whose reachable sets have a closed form.

Three linear systems with piecewise-constant inputs u ∈ [-a, a] (§2):

* the integrator ẋ = u:          max |x(t)| = max|x0| + a t;
* the decay ẋ = -k x + u:        max |x(t)| = M e^{-kt} + (a/k)(1 - e^{-kt}), M = max|x0|;
* the double integrator p̈ = u:   max |p(t)| = P + V t + a t²/2 (symmetric initial box).

With the spec "|x| ≤ r" (``inside_box``, L_b = 1) the true robustness is g* = r - max|x|, so
r = worst + d·ε puts the problem where we want it: d > 1 must be verified, d < -1 must be
falsified (Definition 5: the violation exceeds ε), and a small d > 0 lies in the band
0 ≤ g* < ε where neither is possible (only inconclusive; an ε-RC search finds a relaxed
falsifier there). Every number the result reports is checked against the closed forms and
against an independent evaluation of Theorems 2–3.
"""

from __future__ import annotations

import json
import math
import warnings
from collections.abc import Callable
from dataclasses import dataclass
from typing import Any

import numpy as np
import pytest

from rc_verifier.core.errors import InputError
from rc_verifier.core.problem import Problem
from rc_verifier.core.problem_file import problem_from_config
from rc_verifier.core.result import AdaptiveCertificate, ReachCertificate, UniformCertificate, Verdict, VerificationResult, Witness
from rc_verifier.core.verify import verify as engine_verify

#: the growth bounds checked against the closed forms (verify's "auto" picks one of them)
BOUNDS = ["norm", "lognorm"]


def verify(problem: Problem, eps: float, **options: Any) -> VerificationResult:
    """The engine with the paper's bound unless a test asks for another."""
    options.setdefault("bound", "norm")
    return engine_verify(problem, eps, **options)

StepFn = Callable[[np.ndarray, float, float], np.ndarray]


def geometric(c: float, count: int) -> float:
    """Σ_{j<count} e^{c j} (the limit ``count`` as c → 0)."""
    return float(count) if c == 0 else math.expm1(c * count) / math.expm1(c)


def one_sided(mu: float, l_u: float, dt: float, horizon: int, transform: dict[str, Any]) -> tuple[float, float]:
    """λ and γ of the one-sided inequality (docs/one_sided_bound.md), written out independently."""
    tx, tu, tc = np.asarray(transform["tx"], float), np.asarray(transform["tu"], float), float(transform["tc"])
    scale = max(tc, float(tx.max()))
    dtb = dt / tc
    a = math.exp(mu * dtb)
    phi = dtb if mu == 0 else (a - 1.0) / mu
    powers = [a**i for i in range(horizon + 1)]
    if a >= 1:
        big_lam, big_gam = sum(powers[: horizon + 1]), l_u * phi * sum(powers[:horizon])
    else:
        big_lam, big_gam = 1 + sum(powers[:horizon]), l_u * phi * (1 + sum(powers[: max(0, horizon - 1)]))
    return scale / float(tx.min()) * big_lam, scale / float(tu.min()) * big_gam


def theorem3(l_x: float, l_u: float, dt: float, horizon: int, transform: dict[str, Any]) -> tuple[float, float]:
    """λ and γ of eqs. (15)–(16), written out independently of rc_verifier.core.rc."""
    tx, tu, tc = np.asarray(transform["tx"], float), np.asarray(transform["tu"], float), float(transform["tc"])
    scale = max(tc, float(tx.max()))
    dtb = dt / tc
    c = l_x * dtb
    lam = scale * (1.0 / float(tx.min())) * geometric(c, horizon + 1)
    gamma = scale * (1.0 / float(tu.min())) * l_u * dtb * math.exp(c) * geometric(c, horizon)
    return lam, gamma


@dataclass(frozen=True)
class System:
    """A linear system with a closed-form flow over one segment and its worst-case reach."""

    name: str
    states: dict[str, list[float]]
    initial: dict[str, Any]
    a: float
    dynamics: dict[str, str]
    params: dict[str, float]
    dt: float
    horizon: int
    eps: float
    step: StepFn  # (state, u, τ) → state after τ seconds under constant u
    l_x: float  # Theorem 2 constants with the identity transformation
    l_u: float
    turning: Callable[[np.ndarray, float], list[float]] = lambda x, u: []  # times in a segment where ẋ_1 = 0

    @property
    def duration(self) -> float:
        return self.dt * self.horizon

    def worst(self, kind: str) -> float:
        """sup of |first state| over all trajectories: at D_T (final) or over [0, D_T] (always)."""
        lo = np.array([v[0] if isinstance(v, list) else v for v in self.initial.values()], float)
        hi = np.array([v[1] if isinstance(v, list) else v for v in self.initial.values()], float)
        corner = np.maximum(np.abs(lo), np.abs(hi))  # bang-bang u = a from the farthest corner
        ts = np.linspace(0.0, self.duration, 2001) if kind == "always" else np.array([self.duration])
        return max(float(abs(self.step(corner, self.a, float(t))[0])) for t in ts)

    def config(self, half_width: float, kind: str, mode: str) -> dict[str, Any]:
        first = next(iter(self.states))
        return {
            "name": self.name,
            "states": self.states,
            "initial": self.initial,
            "inputs": {"u": [-self.a, self.a]},
            "params": self.params,
            "dynamics": self.dynamics,
            "dt": self.dt,
            "horizon": self.horizon,
            "spec": {kind: {"inside_box": {"coords": [first], "center": [0.0], "half_width": half_width}}},
            "mode": mode,
        }

    def problem(self, half_width: float, kind: str, mode: str) -> Problem:
        return problem_from_config(self.config(half_width, kind, mode))

    def replay(self, x0: np.ndarray, inputs: np.ndarray) -> tuple[np.ndarray, float]:
        """(final state, exact max over time of |x_1|) in closed form.

        Within a segment x_1 is monotone except at the roots of ẋ_1 (``turning``), so the
        extremes are at the segment ends or there.
        """
        x = np.asarray(x0, float)
        peak = abs(float(x[0]))
        for u in np.asarray(inputs, float).reshape(-1):
            for tau in [*self.turning(x, float(u)), self.dt]:
                if 0.0 < tau <= self.dt:
                    peak = max(peak, abs(float(self.step(x, float(u), tau)[0])))
            x = self.step(x, float(u), self.dt)
        return x, peak


def _integrator_step(x: np.ndarray, u: float, t: float) -> np.ndarray:
    return np.array([x[0] + u * t])


K_DECAY = 1.0


def _decay_step(x: np.ndarray, u: float, t: float) -> np.ndarray:
    e = math.exp(-K_DECAY * t)
    return np.array([x[0] * e + u * (1.0 - e) / K_DECAY])


def _dint_step(x: np.ndarray, u: float, t: float) -> np.ndarray:
    return np.array([x[0] + x[1] * t + 0.5 * u * t * t, x[1] + u * t])


INTEGRATOR = System(
    "integrator", {"x": [-10.0, 10.0]}, {"x": [-0.1, 0.2]}, 1.0, {"x": "u"}, {}, 0.5, 4, 0.2, _integrator_step, 0.0, 1.0
)
DECAY = System(
    "decay",
    {"x": [-10.0, 10.0]},
    {"x": [-0.2, 0.3]},
    1.0,
    {"x": "-k*x + u"},
    {"k": K_DECAY},
    0.5,
    2,
    0.25,
    _decay_step,
    K_DECAY,
    1.0,
)
DINT = System(
    "double-integrator",
    {"p": [-10.0, 10.0], "v": [-10.0, 10.0]},
    {"p": [-0.1, 0.1], "v": [-0.2, 0.2]},
    1.0,
    {"p": "v", "v": "u"},
    {},
    0.5,
    2,
    0.3,
    _dint_step,
    1.0,  # row sum of |∂f/∂x| = [[0, 1], [0, 0]]
    1.0,
    lambda x, u: [-float(x[1]) / u] if u != 0 else [],  # ṗ = v + u τ = 0
)

#: (system, spec kind) pairs; the double integrator is checked with ``always`` as asked
CASES = [(INTEGRATOR, "final"), (INTEGRATOR, "always"), (DECAY, "final"), (DECAY, "always"), (DINT, "always")]
IDS = [f"{s.name}-{k}" for s, k in CASES]
MODES = ["tree", "grid"]


# --------------------------------------------------------------------------- checks


def check_fields(result: VerificationResult, system: System) -> None:
    """Every number a verdict rests on is there, finite where it must be, and self-consistent."""
    assert result.margin is not None
    assert math.isfinite(result.margin.total) and result.margin.total >= 0
    for name in ("alpha_x", "alpha_u", "l_x", "l_u", "rc_lambda", "rc_gamma", "sigma", "rc_lhs"):
        value = getattr(result, name)
        assert math.isfinite(value), f"{name} = {value}"
        assert value >= 0 or (name == "l_x" and result.bound == "lognorm"), f"{name} = {value}"  # μ may be < 0
    assert result.rc_lambda >= 1 and result.rc_gamma > 0 and result.alpha_u > 0
    assert result.l_b == pytest.approx(1.0)  # inside_box is 1-Lipschitz in the infinity norm
    assert result.sigma == pytest.approx(system.eps / result.l_b, rel=1e-12)
    # λ, γ from the reported constants and transformation (Theorem 3), evaluated here
    formula = one_sided if result.bound == "lognorm" else theorem3
    lam, gamma = formula(result.l_x, result.l_u, system.dt, system.horizon, result.transform)
    assert result.rc_lambda == pytest.approx(lam, rel=1e-9)
    assert result.rc_gamma == pytest.approx(gamma, rel=1e-9)
    lhs = result.rc_lambda * result.alpha_x + result.rc_gamma * result.alpha_u + result.margin.total / result.l_b
    assert result.rc_lhs == pytest.approx(lhs, rel=1e-9, abs=1e-15)
    # the dispersions were chosen on λα_x + γα_u = (1 - reserve)σ, achieved ones can only be smaller
    assert result.rc_lambda * result.alpha_x + result.rc_gamma * result.alpha_u <= 0.9 * result.sigma * (1 + 1e-9)
    counts = result.counts
    assert 0 < counts["segments"] <= counts["predicted_segments"] * (1 + 1e-9)
    if result.mode == "tree":
        assert counts["nodes"] <= counts["predicted_nodes"] * (1 + 1e-9)
    else:
        # the grid's "nodes" counts every child generated before merging; the graph's nodes are its cells
        assert counts["cells"] <= counts["predicted_cells"] * (1 + 1e-9)
    assert counts["initial_samples"] == math.prod(counts["initial_samples_per_axis"])
    assert counts["input_samples"] == math.prod(counts["input_samples_per_axis"])
    assert result.wall_time > 0
    json.dumps(result.to_dict(), allow_nan=False)  # the JSON has no NaN/inf literals


def check_witness(w: Witness, system: System, kind: str, half_width: float) -> float:
    """The witness is a real trajectory: its states and g agree with the closed form. Returns g."""
    x0 = np.asarray(w.initial_state, float)
    for i, v in enumerate(system.initial.values()):
        lo, hi = (v[0], v[1]) if isinstance(v, list) else (v, v)
        assert lo - 1e-12 <= x0[i] <= hi + 1e-12
    seq = np.asarray(w.input_sequence, float).reshape(-1)
    assert np.all(np.abs(seq) <= system.a + 1e-12)
    assert seq.size == system.horizon or (kind == "always" and seq.size < system.horizon)
    np.testing.assert_allclose(w.states[0], x0, rtol=0, atol=1e-12)
    final, peak = system.replay(x0, seq)
    scale = max(1.0, float(np.max(np.abs(final))))
    np.testing.assert_allclose(w.states[-1], final, rtol=0, atol=1e-6 * scale)
    assert w.times[-1] == pytest.approx(system.dt * seq.size, abs=1e-9)
    g = half_width - (peak if kind == "always" else abs(float(final[0])))
    # the engine's g is sampled (400 points a segment): never below the exact one, at most rate·spacing above
    rate = system.a * system.duration + 2.0
    assert g - 1e-9 <= w.g <= g + rate * system.dt / 400 + 1e-9
    # no trajectory beats the analytic worst case
    assert w.g >= half_width - system.worst(kind) - 1e-9
    return w.g


def run(system: System, kind: str, mode: str, d: float, bound: str = "norm") -> tuple[VerificationResult, float, float]:
    """verify with r = worst + d·ε; returns (result, r, true robustness g*)."""
    half_width = system.worst(kind) + d * system.eps
    result = verify(system.problem(half_width, kind, mode), system.eps, bound=bound)
    assert result.bound == ("lognorm" if bound == "lognorm" else "norm")
    return result, half_width, half_width - system.worst(kind)


# --------------------------------------------------------------------------- the closed forms themselves


def test_closed_forms_match_each_other() -> None:
    """Sanity of the test's own formulas: the worst reach written out by hand."""
    assert INTEGRATOR.worst("final") == pytest.approx(0.2 + 1.0 * 2.0)
    m, t = 0.3, 1.0
    assert DECAY.worst("final") == pytest.approx(m * math.exp(-t) + (1 - math.exp(-t)))
    assert DINT.worst("always") == pytest.approx(0.1 + 0.2 * 1.0 + 0.5 * 1.0)
    # composing segments equals one long segment under a constant input
    x = np.array([0.05, -0.1])
    np.testing.assert_allclose(_dint_step(_dint_step(x, 0.7, 0.5), 0.7, 0.5), _dint_step(x, 0.7, 1.0), atol=1e-15)


# --------------------------------------------------------------------------- verdicts


@pytest.mark.parametrize("bound", BOUNDS)
@pytest.mark.parametrize("mode", MODES)
@pytest.mark.parametrize(("system", "kind"), CASES, ids=IDS)
def test_comfortable_margin_is_verified(system: System, kind: str, mode: str, bound: str) -> None:
    result, _, true_g = run(system, kind, mode, 1.5, bound)
    assert result.verdict is Verdict.VERIFIED, result.message
    check_fields(result, system)
    assert result.rc_holds and result.rc_lhs < result.sigma
    assert result.witness is None and result.counts["relaxed_falsifiers"] == 0
    # the least robust explored chain: chains sample the reachable set, so it is above g* (tree chains
    # are true trajectories; grid chains may jump by < the cell size) and within the RC radius
    # L_b (λα_x + γα_u + margin) of it
    assert result.margin is not None
    least = result.counts["least_chain_g"]
    slack = result.margin.total + 1e-9 if mode == "tree" else result.l_b * result.rc_lhs
    assert true_g - slack <= least <= true_g + result.l_b * result.rc_lhs + 1e-9
    assert least >= system.eps  # no relaxed falsifier means every chain has g ≥ ε
    # robustness is the proven lower bound: positive, never above the true worst g
    assert 0 < result.robustness <= true_g + 1e-12
    assert result.robustness == pytest.approx(least - result.l_b * result.rc_lhs, rel=1e-12, abs=1e-15)


@pytest.mark.parametrize("bound", BOUNDS)
@pytest.mark.parametrize("mode", MODES)
@pytest.mark.parametrize(("system", "kind"), CASES, ids=IDS)
def test_violation_beyond_eps_is_falsified(system: System, kind: str, mode: str, bound: str) -> None:
    result, half_width, true_g = run(system, kind, mode, -1.5, bound)
    assert result.verdict is Verdict.FALSIFIED, result.message
    w = result.witness
    assert w is not None and w.genuine
    g = check_witness(w, system, kind, half_width)
    assert g < 0 and result.robustness == pytest.approx(g)
    assert true_g <= result.robustness + 1e-9


@pytest.mark.parametrize("bound", BOUNDS)
@pytest.mark.parametrize("mode", MODES)
@pytest.mark.parametrize(("system", "kind"), CASES, ids=IDS)
def test_band_below_eps_is_inconclusive(system: System, kind: str, mode: str, bound: str) -> None:
    # g* = 0.05 ε: safe, but a chain within the RC radius (< 0.9 σ) of the worst one has g < ε
    result, half_width, true_g = run(system, kind, mode, 0.05, bound)
    assert result.verdict is Verdict.INCONCLUSIVE, result.message
    check_fields(result, system)
    w = result.witness
    assert w is not None and not w.genuine
    g = check_witness(w, system, kind, half_width)
    assert 0 <= g < system.eps
    assert result.counts["relaxed_falsifiers"] >= 1
    assert result.margin is not None
    slack = result.margin.total + 1e-9 if mode == "tree" else result.l_b * result.rc_lhs
    assert true_g - slack <= result.robustness < system.eps
    # a suggestion, when there is one, must decide: below g* (here the RC radius exceeds the least
    # robust chain's g, so no positive lower bound of g* exists and none may be given)
    if result.suggested_eps is not None:
        assert 0 < result.suggested_eps < min(true_g, result.robustness)


# Found by these tests: the suggestion used to be 0.9·(least robust chain g − margin), above g* in
# every band case above, so the rerun it asked for was inconclusive again (fixed in ac4bb8d).
@pytest.mark.parametrize(
    ("system", "mode"), [(INTEGRATOR, "grid"), (DECAY, "tree"), (DECAY, "grid")], ids=["integrator-grid", "decay-tree", "decay-grid"]
)
def test_suggested_eps_is_below_the_true_robustness_and_decides(system: System, mode: str) -> None:
    # g* = ε/2, explored with a third of the automatic dispersions: the least robust chain is in the
    # band (inconclusive) but far enough above the RC radius for a positive lower bound of g*
    half_width = system.worst("final") + 0.5 * system.eps
    true_g = 0.5 * system.eps
    problem = system.problem(half_width, "final", mode)
    auto = verify(problem, system.eps)
    result = verify(problem, system.eps, alpha_x=auto.alpha_x / 3, alpha_u=auto.alpha_u / 3)
    assert result.verdict is Verdict.INCONCLUSIVE, result.message
    suggested = result.suggested_eps
    assert suggested is not None, result.message
    assert 0 < suggested < true_g, f"suggested ε = {suggested} ≥ g* = {true_g}"
    rerun = verify(problem, suggested)
    assert rerun.verdict is Verdict.VERIFIED, f"rerun at the suggested ε = {suggested}: {rerun.message}"


# --------------------------------------------------------------------------- Theorems 2 and eq. (7)


def test_integrator_constants_and_rc_coefficients_in_closed_form() -> None:
    """ẋ = u: L_x = 0, L_u = 1, so λ = K + 1 and γ = δt·K exactly (the c → 0 limits of eq. 9)."""
    s = INTEGRATOR
    result = verify(s.problem(s.worst("final") + 1.5 * s.eps, "final", "tree"), s.eps, transform="identity")
    assert result.verdict is Verdict.VERIFIED
    assert result.l_x == pytest.approx(0.0, abs=1e-12) and result.l_u == pytest.approx(1.0)
    assert result.rc_lambda == pytest.approx(s.horizon + 1, rel=1e-12)
    assert result.rc_gamma == pytest.approx(s.dt * s.horizon, rel=1e-12)
    # cell-centred samples: N = ⌊w / 2α⌋ + 1 points give the dispersion w / 2N
    n_u, n_x = result.counts["input_samples"], result.counts["initial_samples"]
    assert result.alpha_u == pytest.approx(2 * s.a / (2 * n_u), rel=1e-12)
    assert result.alpha_x == pytest.approx(0.3 / (2 * n_x), rel=1e-12)
    # the tree without pruning (``final`` is unknown until D_T) expands every chain: eq. (7) exactly
    expected = n_x * sum(n_u**k for k in range(1, s.horizon + 1))
    assert result.counts["segments"] == expected
    assert result.counts["predicted_segments"] == pytest.approx(expected, rel=1e-9)


@pytest.mark.parametrize(("system", "kind"), [(DECAY, "final"), (DINT, "always")], ids=["decay", "double-integrator"])
def test_identity_constants_match_the_jacobian(system: System, kind: str) -> None:
    result = verify(system.problem(system.worst(kind) + 1.5 * system.eps, kind, "tree"), system.eps, transform="identity")
    assert result.l_x == pytest.approx(system.l_x, rel=1e-9)
    assert result.l_u == pytest.approx(system.l_u, rel=1e-9)
    c = system.l_x * system.dt
    assert result.rc_lambda == pytest.approx(geometric(c, system.horizon + 1), rel=1e-9)
    assert result.rc_gamma == pytest.approx(system.l_u * system.dt * math.exp(c) * geometric(c, system.horizon), rel=1e-9)


def test_point_initial_set_has_no_state_dispersion() -> None:
    """X_init a point (paper-1's case): α_x = 0, one root, and the RC inequality is γ α_u < σ."""
    system = System(
        "point", {"x": [-10.0, 10.0]}, {"x": 0.0}, 1.0, {"x": "u"}, {}, 0.5, 3, 0.2, _integrator_step, 0.0, 1.0
    )
    result, _, true_g = run(system, "final", "tree", 1.5)
    assert result.verdict is Verdict.VERIFIED
    assert result.alpha_x == 0 and result.counts["initial_samples"] == 1
    assert result.margin is not None
    assert result.rc_lhs == pytest.approx(result.rc_gamma * result.alpha_u + result.margin.total, rel=1e-9)
    assert true_g <= result.counts["least_chain_g"] + 1e-9 and 0 < result.robustness <= true_g + 1e-12


# --------------------------------------------------------------------------- soundness outside X


# Found by these tests: L_b of an ``expr`` predicate was taken over X only and cached, so this
# falsifiable problem was reported verified with L_b = 2 (fixed in ac4bb8d).
@pytest.mark.parametrize("mode", MODES)
def test_expr_spec_lipschitz_is_rederived_when_trajectories_leave_x(mode: str) -> None:
    # ẋ = u, u ∈ [0, 3], x(0) = 0: x(1) = u reaches 3 although X = [-1, 1]; g = 8.9 - x(1)² is
    # -0.1 at u = 3. Over X, |∂g/∂x| ≤ 2, but over the reached [0, 3] it is 6.
    cfg = {
        "name": "leaves-x",
        "states": {"x": [-1.0, 1.0]},
        "initial": {"x": 0.0},
        "inputs": {"u": [0.0, 3.0]},
        "dynamics": {"x": "u"},
        "dt": 1.0,
        "horizon": 1,
        "spec": {"final": {"expr": "8.9 - x**2"}},
        "mode": mode,
    }
    true_g = 8.9 - 3.0**2
    assert true_g < 0
    result = verify(problem_from_config(cfg), 0.5)
    assert result.verdict is not Verdict.VERIFIED, (
        f"verified with L_b = {result.l_b} although x(1) = 3 gives g = {true_g}; {result.checks}"
    )
    # over the reached box (x up to 3, widened by σ) |∂g/∂x| = 2|x| ≥ 6
    assert result.l_b >= 6.0
    if result.verdict is Verdict.FALSIFIED:
        assert result.witness is not None and result.witness.g < 0


# --------------------------------------------------------------------------- the API's vocabulary


def _lane() -> Problem:
    from rc_verifier.core.registry import get_problem

    return get_problem("lane-keeping")


def test_a_method_object_carries_its_options() -> None:
    """Uniform(search=..., bound=...) decides exactly as the old flat keywords did (which now warn)."""
    from rc_verifier import Uniform

    new = engine_verify(_lane(), 0.2, Uniform(search="grid", bound="norm", budget=1e6))
    with pytest.warns(DeprecationWarning) as caught:
        old = engine_verify(_lane(), 0.2, mode="grid", bound="paper", budget=1e6)
    texts = [str(w.message) for w in caught]
    assert any("mode='grid' is deprecated" in t for t in texts) and any("bound='paper' is deprecated" in t for t in texts)
    assert new.method == old.method == "uniform" and new.search == old.search == "grid" and new.mode == "grid"
    assert new.bound == old.bound == "norm" and new.budget == old.budget == 1e6
    assert new.verdict is old.verdict and new.rc_lambda == old.rc_lambda and new.alpha_u == old.alpha_u
    assert new.rc_lambda == new.lam == new.certificate.rc_lambda  # the old spelling reads the certificate


def test_old_mode_names_a_method_with_a_warning() -> None:
    with pytest.warns(DeprecationWarning, match="mode='adaptive' is deprecated: use method='adaptive'"):
        result = engine_verify(_lane(), 0.2, mode="adaptive")
    assert result.method == "adaptive" and isinstance(result.certificate, AdaptiveCertificate)
    assert result.coverage is not None and result.coverage["cells_certified"] == result.certificate.cells_certified


def test_a_keyword_of_another_method_or_against_the_object_warns() -> None:
    from rc_verifier import Uniform

    with pytest.warns(DeprecationWarning, match="metric= belongs to method adaptive"):
        engine_verify(_lane(), 0.2, "uniform", metric="lyapunov", budget=1e6)
    with pytest.warns(DeprecationWarning, match="budget=1000000.0 conflicts with"):
        result = engine_verify(_lane(), 0.2, Uniform(budget=5e5), budget=1e6)
    assert result.budget == 5e5  # the object's own value stands
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        engine_verify(_lane(), 0.2, "uniform", search="tree", budget=1e6)  # the named method's options: no warning


def test_bad_method_words_are_one_line_input_errors() -> None:
    from rc_verifier import Uniform

    for call in (
        lambda: engine_verify(_lane(), 0.2, "bfs"),
        lambda: engine_verify(_lane(), 0.2, Uniform(search="bfs")),
        lambda: engine_verify(_lane(), 0.2, Uniform(bound="tight")),
        lambda: engine_verify(_lane(), 0.2, 42),  # type: ignore[arg-type]
    ):
        with pytest.raises(InputError) as err:
            call()
        assert "\n" not in str(err.value)


def test_result_json_round_trips_and_schema_1_is_read() -> None:
    """to_dict/from_dict round-trip (schema 2); a schema-1 record (flat keys, lambda/lam) reads into the same result."""
    from rc_verifier.core.result import SCHEMA_VERSION

    result = engine_verify(_lane(), 0.2, search="tree", budget=1e6)
    data = json.loads(json.dumps(result.to_dict(), allow_nan=False))
    assert data["schema_version"] == SCHEMA_VERSION == 2 and data["certificate"]["kind"] == "uniform"
    back = VerificationResult.from_dict(data)
    assert isinstance(back.certificate, UniformCertificate) and back.to_dict() == data
    old = {k: v for k, v in data.items() if k != "certificate"}
    old["schema_version"] = 1
    old["lam"] = old.pop("lambda")  # the oldest spelling
    read = VerificationResult.from_dict(old)
    assert read.certificate == back.certificate and read.to_dict() == data


def test_adaptive_and_reach_certificates_are_typed() -> None:
    adaptive = engine_verify(_lane(), 0.2, "adaptive")
    cert = adaptive.certificate
    assert isinstance(cert, AdaptiveCertificate) and adaptive.verdict is Verdict.VERIFIED
    assert cert.certified_fraction == 1.0 and cert.cells_certified >= 1 and cert.mu_max == adaptive.l_x
    data = adaptive.to_dict()
    assert data["certificate"]["kind"] == "adaptive" and data["coverage"]["certified_fraction"] == 1.0
    assert VerificationResult.from_dict(json.loads(json.dumps(data))).to_dict() == data
    adaptive.coverage["g_lower_bound"] = None  # schema 1's in-place write reaches the certificate
    assert cert.g_lower_bound is None
    reach = engine_verify(_lane(), 0.2, "reach", time_limit=30)
    assert isinstance(reach.certificate, ReachCertificate) and reach.method == "reach"
    if reach.verdict is Verdict.VERIFIED:
        assert reach.certificate.g_lower_bound == reach.robustness > 0
    assert VerificationResult.from_dict(json.loads(json.dumps(reach.to_dict()))).certificate == reach.certificate


def test_the_engine_verdicts_have_no_error() -> None:
    assert [v.value for v in Verdict] == ["verified", "falsified", "inconclusive", "over_budget"]


def test_the_api_names_are_exported_from_the_package_and_core() -> None:
    import rc_verifier
    import rc_verifier.core as core
    from rc_verifier.core import methods

    for name in ("Uniform", "Adaptive", "Reach", "Auto"):
        assert getattr(rc_verifier, name) is getattr(core, name) is getattr(methods, name)
    assert rc_verifier.verify is engine_verify and core.VerificationResult is VerificationResult
    import rc_verifier.core.verify as module  # the submodule keeps its name (core does not export the function)

    assert module.verify is engine_verify
    with pytest.raises(AttributeError):
        _ = core.no_such_name  # type: ignore[attr-defined]
