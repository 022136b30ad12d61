"""Table 1 of §5.2 (RC inequalities of Problem 1 under four transformations), Corollary 1,
and the Lipschitz constants of Problems 2 and 3, through the API and through the CLI.

Table 1 prints L_x̄, L_ū, γ and σ for ε = 0.2; each value is compared to the printed digits
(round(value, printed decimals) == printed value). λ is not printed (the initial state of
Problem 1 is a point, so the inequality is γ α_u < σ); it is checked against eq. (15)
evaluated here.
"""

from __future__ import annotations

import json
import math
from typing import Any

import numpy as np
import pytest

from rc_verifier.cli import main
from rc_verifier.core.problem import Transform
from rc_verifier.core.registry import get_problem
from rc_verifier.core.verify import Prepared, prepare

EPS = 0.2

#: (a11, a22, a33, a44, b11, T_c) → (L_x̄, L_ū, γ, σ), as printed in Table 1
TABLE_1: list[tuple[tuple[float, ...], tuple[str, str, str, str]]] = [
    ((1, 1, 1, 1, 1, 1), ("1", "1", "1.41", "0.2")),
    ((10, 10, 10, 10, 10, 10), ("10", "10", "1.41", "0.2")),
    ((10, 1, 10, 1, 1, 1), ("0.1", "1", "7.51", "0.2")),
    ((10, 100, 10, 100, 1, 100), ("1000", "1", "767.64", "0.2")),
]
ROW_IDS = [f"row{i + 1}" for i in range(len(TABLE_1))]


def decimals(printed: str) -> int:
    return len(printed.split(".")[1]) if "." in printed else 0


def assert_printed(value: float, printed: str, what: str) -> None:
    assert round(value, decimals(printed)) == float(printed), f"{what}: {value!r} does not print as {printed}"


def lam_eq15(l_x: float, dt: float, horizon: int, tx: np.ndarray, tc: float) -> float:
    """λ of eq. (15), evaluated independently of the engine."""
    scale = max(tc, float(np.max(tx))) * float(np.max(1.0 / tx))
    c = l_x * dt / tc
    return scale * (horizon + 1 if c == 0 else math.expm1(c * (horizon + 1)) / math.expm1(c))


def prepared_row(row: tuple[float, ...]) -> Prepared:
    problem = get_problem("paper-1")
    *tx, tu, tc = row
    return prepare(problem, EPS, transform=Transform.of(tx, [tu], tc, problem.n, problem.m))


def cli_json(capsys: pytest.CaptureFixture[str], *argv: str) -> dict[str, Any]:
    assert main(list(argv)) == 0
    out = capsys.readouterr().out
    return json.loads(out)


# --------------------------------------------------------------------------- Table 1


@pytest.mark.parametrize(("row", "printed"), TABLE_1, ids=ROW_IDS)
def test_table1_through_the_api(row: tuple[float, ...], printed: tuple[str, str, str, str]) -> None:
    prep = prepared_row(row)
    l_x, l_u, gamma, sigma = printed
    assert_printed(prep.constants.l_x, l_x, "L_x̄")
    assert_printed(prep.constants.l_u, l_u, "L_ū")
    assert_printed(prep.rc.gamma, gamma, "γ")
    assert_printed(prep.rc.sigma, sigma, "σ")
    assert prep.transform_source == "given"
    assert prep.l_b == pytest.approx(1.0)
    problem = prep.problem
    *tx, _, tc = row
    assert prep.rc.lam == pytest.approx(lam_eq15(prep.constants.l_x, problem.dt, problem.horizon, np.array(tx, float), tc), rel=1e-9)


@pytest.mark.parametrize(("row", "printed"), TABLE_1, ids=ROW_IDS)
def test_table1_through_the_cli(capsys: pytest.CaptureFixture[str], row: tuple[float, ...], printed: tuple[str, ...]) -> None:
    *tx, tu, tc = row
    argv = ["bounds", "paper-1", "--eps", str(EPS), "--tx", ",".join(str(v) for v in tx), "--tu", str(tu), "--tc", str(tc)]
    data = cli_json(capsys, *argv)
    for key in ("L_x", "L_u", "rc_lambda", "rc_gamma", "sigma"):
        assert isinstance(data[key], float), f"{key}: {data[key]!r}"
    for key, text in zip(("L_x", "L_u", "rc_gamma", "sigma"), printed):
        assert_printed(data[key], text, key)
    assert data["transform"] == {"tx": [float(v) for v in tx], "tu": [float(tu)], "tc": float(tc)}
    # the CLI reports exactly what the API computes
    prep = prepared_row(row)
    assert data["rc_lambda"] == pytest.approx(prep.rc.lam, rel=1e-12)
    assert data["rc_gamma"] == pytest.approx(prep.rc.gamma, rel=1e-12)


def test_bounds_without_a_transformation_is_theorem_2(capsys: pytest.CaptureFixture[str]) -> None:
    """No --tx/--tu/--tc: the identity (row 1), whatever the verifier's own search would pick."""
    data = cli_json(capsys, "bounds", "paper-1", "--eps", str(EPS))
    assert data["transform"] == {"tx": [1.0] * 4, "tu": [1.0], "tc": 1.0}
    for key, text in zip(("L_x", "L_u", "rc_gamma", "sigma"), TABLE_1[0][1]):
        assert_printed(data[key], text, key)
    # Theorem 2 by hand: L_x = L_u = 1, δt = 0.7, K = 1: γ = δt e^{δt}, λ = 1 + e^{δt}
    assert data["rc_gamma"] == pytest.approx(0.7 * math.exp(0.7), rel=1e-12)
    assert data["rc_lambda"] == pytest.approx(1 + math.exp(0.7), rel=1e-12)


def test_transformations_1_and_2_agree_and_3_4_are_worse() -> None:
    """§5.2: 1 and 2 give the same inequality (uniform scaling); 3 and 4 a worse γ (E_3, E_4 ⊂ E_1)."""
    rcs = [prepared_row(row).rc for row, _ in TABLE_1]
    assert rcs[1].gamma == pytest.approx(rcs[0].gamma, rel=1e-12)
    assert rcs[1].lam == pytest.approx(rcs[0].lam, rel=1e-12)
    assert rcs[2].gamma > rcs[0].gamma and rcs[3].gamma > rcs[2].gamma


# --------------------------------------------------------------------------- Corollary 1


@pytest.mark.parametrize("name", ["paper-1", "paper-2", "paper-3"])
@pytest.mark.parametrize("beta", [0.05, 0.5, 3.0, 10.0, 250.0])
def test_uniform_scaling_leaves_the_rc_inequality_unchanged(name: str, beta: float) -> None:
    problem = get_problem(name)
    eps = problem.default_eps
    base = prepare(problem, eps, transform="identity")
    scaled = prepare(problem, eps, transform=Transform.of([beta] * problem.n, [beta] * problem.m, beta, problem.n, problem.m))
    assert scaled.rc.lam == pytest.approx(base.rc.lam, rel=1e-9)
    assert scaled.rc.gamma == pytest.approx(base.rc.gamma, rel=1e-9, abs=0.0)
    assert scaled.rc.sigma == base.rc.sigma
    # the constants themselves do scale: L_x̄ = β L_x, L_ū = β L_u (proof of Corollary 1)
    assert scaled.constants.l_x == pytest.approx(beta * base.constants.l_x, rel=1e-9)
    assert scaled.constants.l_u == pytest.approx(beta * base.constants.l_u, rel=1e-9, abs=1e-300)


def test_non_uniform_scaling_changes_the_inequality() -> None:
    """The converse of Corollary 1 is not automatic: T_c ≠ β changes λ and γ (§4.3)."""
    problem = get_problem("paper-1")
    base = prepare(problem, EPS, transform="identity")
    other = prepare(problem, EPS, transform=Transform.of([2.0] * 4, [2.0], 5.0, 4, 1))
    assert other.rc.gamma != pytest.approx(base.rc.gamma, rel=1e-6)
    assert other.rc.lam != pytest.approx(base.rc.lam, rel=1e-6)


# --------------------------------------------------------------------------- Problems 2 and 3


def test_problem2_lipschitz_constant() -> None:
    # ∂/∂y 0.2 y sin t² ≤ 0.2 and ∂/∂t = 0.4 y t cos t² ≤ 0.4·2·10 = 8 over X: row sum 8.2
    prep = prepare(get_problem("paper-2"), 0.05, transform="identity")
    assert round(prep.constants.l_x, 1) == 8.2
    assert prep.constants.l_u == 0 and prep.rc.gamma == 0
    assert prep.rc.lam == pytest.approx(lam_eq15(prep.constants.l_x, 9.0, 1, np.ones(2), 1.0), rel=1e-9)


def test_problem3_lipschitz_constants() -> None:
    # |∂ẋ/∂θ| = |(v0 + v) sin θ| ≤ 1.01; ∂f/∂(v, w) has entries cos θ, sin θ, 1
    prep = prepare(get_problem("paper-3"), 0.5, transform="identity")
    assert round(prep.constants.l_x, 2) == 1.01
    assert round(prep.constants.l_u, 2) == 1.0


def test_problems_2_and_3_through_the_cli(capsys: pytest.CaptureFixture[str]) -> None:
    data = cli_json(capsys, "bounds", "paper-2")
    assert round(data["L_x"], 1) == 8.2 and data["eps"] == 0.05
    data = cli_json(capsys, "bounds", "paper-3")
    assert round(data["L_x"], 2) == 1.01 and round(data["L_u"], 2) == 1.0
    assert data["sigma"] == pytest.approx(0.5)
