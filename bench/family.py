"""A family of stable linear and mildly nonlinear systems where the paper's bound needs dispersions < 1e-9.

Each system has 10 disturbance segments of 1 s (horizon 10 s) and the spec "always |y| ≤ c" for one
output y. The worst |y| over all initial states and disturbance sequences, M, is exact for the
linear systems (the state is affine in x0 and the inputs, so the extremes are at vertices; taken
on a fine time grid) and, for the nonlinear ones, the best bang-bang sequence found by a local
search seeded with the linearisation's worst case (a lower bound of the true M, so an instance
made unsafe from it is certainly unsafe). An instance with margin m sets c = M (1 + m): m ≥ 0 is
safe (true margin m·c/(1+m) of the spec's scale c, about m), m < 0 unsafe.

    .venv/bin/python bench/family.py            # the whole table (≈ 10 min), writes bench/family.json
    .venv/bin/python bench/family.py --quick    # the ±20 % instances only

Columns: for each system and margin, the verdict and time of the uniform search with the paper's
bound, with the one-sided bound, and of the adaptive search (60 s limit for safe, 10 s for unsafe).
"""

from __future__ import annotations

import argparse
import json
import math
import sys
import time
from dataclasses import dataclass
from functools import cached_property
from pathlib import Path

import numpy as np
from scipy.integrate import solve_ivp
from scipy.linalg import expm

ROOT = Path(__file__).resolve().parents[1]
if str(ROOT) not in sys.path:
    sys.path.insert(0, str(ROOT))

from rc_verifier.core.dynamics import BatchRHS  # noqa: E402
from rc_verifier.core.integrate import integrate_segments  # noqa: E402
from rc_verifier.core.methods import DEFAULT_BUDGET, Uniform  # noqa: E402
from rc_verifier.core.problem import Problem  # noqa: E402
from rc_verifier.core.problem_file import problem_from_config  # noqa: E402
from rc_verifier.core.verify import verify  # noqa: E402

SEGMENTS = 10
DT = 1.0
MARGINS = (0.2, 0.1, 0.05, 0.02, 0.01, -0.01, -0.02, -0.05, -0.1, -0.2)
SAFE_LIMIT = 60.0
UNSAFE_LIMIT = 10.0
GRID = 2001  # time samples for the exact worst case of the linear systems


@dataclass(frozen=True)
class System:
    """One member of the family: dynamics, boxes, the output and (for linear ones) A, B."""

    name: str
    states: dict[str, list[float]]
    initial: dict[str, list[float]]
    w: float
    dynamics: dict[str, str]
    params: dict[str, float]
    output: str
    a: np.ndarray | None = None  # linear: ẋ = A x + B w
    b: np.ndarray | None = None

    @property
    def n(self) -> int:
        return len(self.states)

    def config(self, c: float) -> dict:
        return {
            "name": f"{self.name}",
            "states": self.states,
            "initial": self.initial,
            "inputs": {"w": [-self.w, self.w]},
            "params": self.params,
            "dynamics": self.dynamics,
            "dt": DT,
            "horizon": SEGMENTS,
            "spec": {"always": {"inside_box": {"coords": [self.output], "center": [0.0], "half_width": c}}},
            "eps": 0.05 * c,
            "mode": "tree",
        }

    def problem(self, c: float) -> Problem:
        return problem_from_config(self.config(c), f"family:{self.name}")

    @cached_property
    def f(self) -> BatchRHS:
        """The engine's own batch right-hand side, built once (the spec bound does not matter here)."""
        return self.problem(1.0).dynamics.batch(self.params)

    def rhs(self, x: np.ndarray, w: float) -> np.ndarray:
        """f(x, w) of one state."""
        return self.f(np.asarray(x, dtype=float)[:, None], np.array([[w]]))[:, 0]


def _osc2() -> System:
    om, zeta = 1.5, 0.3
    a = np.array([[0.0, 1.0], [-(om**2), -2 * zeta * om]])
    return System(
        "osc2",
        {"x": [-3, 3], "v": [-4, 4]},
        {"x": [-0.1, 0.1], "v": [-0.1, 0.1]},
        0.5,
        {"x": "v", "v": "-om2*x - c*v + w"},
        {"om2": om**2, "c": 2 * zeta * om},
        "x",
        a,
        np.array([[0.0], [1.0]]),
    )


def _lin4() -> System:
    k, kc, c = 1.0, 0.5, 0.6
    a = np.array(
        [[0, 1, 0, 0], [-(k + kc), -c, kc, 0], [0, 0, 0, 1], [kc, 0, -(k + kc), -c]],
        dtype=float,
    )
    return System(
        "lin4",
        {"x1": [-3, 3], "v1": [-4, 4], "x2": [-3, 3], "v2": [-4, 4]},
        {"x1": [-0.1, 0.1], "v1": [-0.05, 0.05], "x2": [-0.1, 0.1], "v2": [-0.05, 0.05]},
        0.4,
        {"x1": "v1", "v1": "-(k + kc)*x1 - c*v1 + kc*x2 + w", "x2": "v2", "v2": "kc*x1 - (k + kc)*x2 - c*v2"},
        {"k": k, "kc": kc, "c": c},
        "x1",
        a,
        np.array([[0.0], [1.0], [0.0], [0.0]]),
    )


def _pend2() -> System:
    return System(
        "pend2",
        {"th": [-2, 2], "om": [-3, 3]},
        {"th": [-0.1, 0.1], "om": [-0.1, 0.1]},
        0.1,
        {"th": "om", "om": "-k*sin(th) - c*om + w"},
        {"k": 2.0, "c": 0.8},
        "th",
    )


def _pend4() -> System:
    return System(
        "pend4",
        {"th1": [-2, 2], "om1": [-3, 3], "th2": [-2, 2], "om2": [-3, 3]},
        {"th1": [-0.1, 0.1], "om1": [-0.05, 0.05], "th2": [-0.1, 0.1], "om2": [-0.05, 0.05]},
        0.1,
        {
            "th1": "om1",
            "om1": "-sin(th1) - c*om1 + kc*(th2 - th1) + w",
            "th2": "om2",
            "om2": "-sin(th2) - c*om2 + kc*(th1 - th2)",
        },
        {"c": 0.6, "kc": 0.4},
        "th1",
    )


SYSTEMS = {s.name: s for s in (_osc2(), _lin4(), _pend2(), _pend4())}


# ------------------------------------------------------------------ the worst case M


def _affine(a: np.ndarray, b: np.ndarray, t: float) -> tuple[np.ndarray, np.ndarray]:
    """x(t) = P x0 + Q w, w the stacked segment inputs."""
    n, m = b.shape
    aug = np.zeros((n + m, n + m))
    aug[:n, :n], aug[:n, n:] = a, b

    def flow(tau: float) -> tuple[np.ndarray, np.ndarray]:
        e = expm(aug * tau)
        return e[:n, :n], e[:n, n:]

    p, _ = flow(t)
    q = np.zeros((n, SEGMENTS * m))
    for j in range(SEGMENTS):
        t0, t1 = j * DT, min(t, (j + 1) * DT)
        if t <= t0:
            break
        _, g = flow(t1 - t0)
        rest, _ = flow(t - t1)
        q[:, j * m : (j + 1) * m] = rest @ g
    return p, q


def exact_worst_linear(sys_: System) -> tuple[float, np.ndarray, np.ndarray]:
    """(M, worst x0, worst inputs) for a linear member, exact on a time grid of GRID points."""
    assert sys_.a is not None and sys_.b is not None
    names = list(sys_.states)
    i = names.index(sys_.output)
    lo = np.array([sys_.initial[s][0] for s in names])
    hi = np.array([sys_.initial[s][1] for s in names])
    c0, h0 = (lo + hi) / 2, (hi - lo) / 2
    best = (-math.inf, c0, np.zeros(SEGMENTS))
    ts = np.linspace(0, SEGMENTS * DT, GRID)
    ps, qs = _grid_affine(sys_.a, sys_.b, ts)
    for t_idx in range(ts.size):
        p, q = ps[t_idx][i], qs[t_idx][i]
        for sign in (1.0, -1.0):
            val = sign * (p @ c0) + np.abs(p) @ h0 + sys_.w * np.abs(q).sum()
            if val > best[0]:
                x0 = c0 + h0 * np.sign(sign * p)
                u = sys_.w * np.sign(sign * q)
                best = (float(val), x0, u)
    return best


def _grid_affine(a: np.ndarray, b: np.ndarray, ts: np.ndarray) -> tuple[list[np.ndarray], list[np.ndarray]]:
    """P(t) and Q(t) on a uniform grid (one matrix exponential per step and per segment boundary)."""
    out_p, out_q = [], []
    for t in ts:
        p, q = _affine(a, b, float(t))
        out_p.append(p)
        out_q.append(q)
    return out_p, out_q


def simulate_many(sys_: System, x0: np.ndarray, inputs: np.ndarray, steps: int = 200) -> np.ndarray:
    """max |y| over [0, 10] for many (x0 (N, n), inputs (N, K)) at once: DP5 with 200 steps per segment."""
    f = sys_.f
    i = list(sys_.states).index(sys_.output)
    x = np.ascontiguousarray(np.asarray(x0, dtype=float).T)
    worst = np.abs(x[i]).copy()

    def hook(xs: np.ndarray, _tau: float) -> None:
        np.maximum(worst, np.abs(xs[i]), out=worst)

    for k in range(SEGMENTS):
        u = np.ascontiguousarray(np.asarray(inputs, dtype=float)[:, k][None, :])
        x = integrate_segments(f, x, u, DT, steps, 0.0, np.ones(sys_.n), hook).x_end
    return worst


def estimated_worst_nonlinear(sys_: System, restarts: int = 512, rounds: int = 30) -> tuple[float, np.ndarray, np.ndarray]:
    """A lower bound of M: bang-bang inputs and vertex initial states, improved by single flips."""
    names = list(sys_.states)
    n = len(names)
    lo = np.array([sys_.initial[s][0] for s in names])
    hi = np.array([sys_.initial[s][1] for s in names])
    rng = np.random.default_rng(0)
    x0 = np.where(rng.random((restarts, n)) < 0.5, lo, hi)
    u = sys_.w * rng.choice([-1.0, 1.0], (restarts, SEGMENTS))
    val = simulate_many(sys_, x0, u)
    for _ in range(rounds):
        # every single flip of every candidate at once; keep each candidate's best
        cand_x = np.repeat(x0, SEGMENTS + n, axis=0)
        cand_u = np.repeat(u, SEGMENTS + n, axis=0)
        idx = np.arange(restarts) * (SEGMENTS + n)
        for k in range(SEGMENTS):
            cand_u[idx + k, k] *= -1.0
        for j in range(n):
            cand_x[idx + SEGMENTS + j, j] = lo[j] + hi[j] - cand_x[idx + SEGMENTS + j, j]
        cv = simulate_many(sys_, cand_x, cand_u).reshape(restarts, SEGMENTS + n)
        best = np.argmax(cv, axis=1)
        gain = cv[np.arange(restarts), best] > val + 1e-12
        if not np.any(gain):
            break
        pick = idx[gain] + best[gain]
        x0[gain], u[gain], val[gain] = cand_x[pick], cand_u[pick], cv[np.arange(restarts), best][gain]
    j = int(np.argmax(val))
    # confirm the best with the reference integrator (DOP853, rtol 1e-10)
    return confirm(sys_, x0[j], u[j]), x0[j], u[j]


def confirm(sys_: System, x0: np.ndarray, inputs: np.ndarray, samples: int = 400) -> float:
    """max |y| of one trajectory by DOP853 (rtol 1e-10), sampled densely."""
    x = np.asarray(x0, dtype=float)
    i = list(sys_.states).index(sys_.output)
    worst = abs(x[i])
    for k in range(SEGMENTS):
        sol = solve_ivp(
            lambda _t, y, w=inputs[k]: sys_.rhs(y, w), (k * DT, (k + 1) * DT), x, method="DOP853", rtol=1e-10, atol=1e-12,
            dense_output=True,
        )
        ts = np.linspace(k * DT, (k + 1) * DT, samples // SEGMENTS + 2)
        worst = max(worst, float(np.max(np.abs(sol.sol(ts)[i]))))
        x = sol.y[:, -1]
    return worst


_WORST: dict[str, tuple[float, np.ndarray, np.ndarray, str]] = {}


def worst_case(sys_: System) -> tuple[float, np.ndarray, np.ndarray, str]:
    """(M, worst x0, worst inputs, how M was found), computed once per system and process."""
    if sys_.name not in _WORST:
        _WORST[sys_.name] = _worst_case(sys_)
    return _WORST[sys_.name]


def _worst_case(sys_: System) -> tuple[float, np.ndarray, np.ndarray, str]:
    if sys_.a is not None:
        m, x0, u = exact_worst_linear(sys_)
        return m, x0, u, f"exact (vertices, {GRID}-point time grid)"
    m, x0, u = estimated_worst_nonlinear(sys_)
    return m, x0, u, "best bang-bang sequence found (a lower bound of the true worst case)"


# ------------------------------------------------------------------ the runs


def run_instance(sys_: System, worst: float, margin: float, methods: tuple[str, ...]) -> dict:
    c = worst * (1 + margin)
    problem = sys_.problem(c)
    row: dict = {"system": sys_.name, "margin": margin, "c": c, "worst": worst}
    limit = SAFE_LIMIT if margin >= 0 else UNSAFE_LIMIT
    for method in methods:
        t0 = time.perf_counter()
        if method == "adaptive":
            r = verify(problem, method="adaptive", time_limit=limit)
        else:
            r = verify(problem, method=Uniform(bound="norm" if method == "paper" else method, budget=DEFAULT_BUDGET))
        row[method] = {
            "verdict": r.verdict.value,
            "time_s": round(time.perf_counter() - t0, 3),
            "segments": r.counts.get("segments"),
            "alpha_x": r.alpha_x if method != "adaptive" else None,
            "alpha_u": r.alpha_u if method != "adaptive" else None,
            "witness_g": r.witness.g if r.witness is not None and r.witness.genuine else None,
            "certified_fraction": (r.coverage or {}).get("certified_fraction"),
        }
    return row


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--quick", action="store_true", help="only the ±20 %% instances")
    ap.add_argument("--systems", nargs="*", default=list(SYSTEMS))
    ap.add_argument("--out", default=str(ROOT / "bench" / "family.json"))
    args = ap.parse_args(argv)
    margins = (0.2, -0.2) if args.quick else MARGINS
    methods = ("paper", "lognorm", "adaptive")
    rows = []
    header = f"{'system':8} {'margin':>7} {'c':>8}  " + "  ".join(f"{m:>24}" for m in methods)
    print(header)
    for name in args.systems:
        sys_ = SYSTEMS[name]
        worst, _, _, how = worst_case(sys_)
        print(f"# {name}: worst |{sys_.output}| = {worst:.6g} ({how})")
        for margin in margins:
            row = run_instance(sys_, worst, margin, methods)
            row["worst_source"] = how
            rows.append(row)
            cells = "  ".join(f"{row[m]['verdict']:>13} {row[m]['time_s']:>8.2f} s" for m in methods)
            print(f"{name:8} {margin:>+7.0%} {row['c']:>8.4g}  {cells}", flush=True)
    print()
    print("smallest margin certified (verified) within the limit, and smallest violation falsified:")
    summary = {}
    for name in args.systems:
        own = [r for r in rows if r["system"] == name]
        summary[name] = {}
        for m in methods:
            safe = [r["margin"] for r in own if r["margin"] >= 0 and r[m]["verdict"] == "verified"]
            bad = [r["margin"] for r in own if r["margin"] < 0 and r[m]["verdict"] == "falsified"]
            summary[name][m] = {"smallest_verified_margin": min(safe, default=None), "smallest_falsified_violation": max(bad, default=None)}
            sv = f"{min(safe):+.0%}" if safe else "none"
            sf = f"{max(bad):+.0%}" if bad else "none"
            print(f"  {name:8} {m:9} verified down to {sv:>6}, falsified from {sf:>6}")
    paper_alpha = {r["system"]: max(r["paper"]["alpha_x"] or 0.0, r["paper"]["alpha_u"] or 0.0) for r in rows}
    print("paper's bound, largest dispersion it would need: " + ", ".join(f"{k} {v:.2g}" for k, v in paper_alpha.items()))
    Path(args.out).write_text(json.dumps({"rows": rows, "summary": summary, "paper_dispersion": paper_alpha}, indent=1, default=float))
    print(f"wrote {args.out}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
