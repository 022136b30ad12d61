"""Problems of the scaling series, written in the problem-file schema (problem_from_config).

They are defined here rather than as built-ins because their only purpose is to make the
work grow along one axis at a time: horizon K, ε, and frontier size in six states.
"""

from __future__ import annotations

from typing import Any

from rc_verifier.core.problem import Problem
from rc_verifier.core.problem_file import problem_from_config


def alpha_for_count(width: float, count: int) -> float:
    """Dispersion that gives exactly ``count`` cell-centred samples on an axis of ``width``.

    The sampler puts ⌊w/2α⌋ + 1 points on an axis (identity transformation), so
    α = w/(2·count − 1) lands in the middle of the interval that yields ``count``.
    """
    return width / (2 * count - 1)


def lin2(horizon: int, w: float = 0.3, eps: float = 0.2) -> Problem:
    """A stable linear 2-state system (lateral offset under PD steering, crosswind ±w) over K segments.

    Safe for every K (the disturbance is small), so the tree is explored completely: the
    work is Σ_k M^k segments, a clean exponential in K.
    """
    cfg: dict[str, Any] = {
        "name": f"lin2-K{horizon}",
        "description": "double integrator with PD feedback and a bounded piecewise-constant disturbance",
        "states": {"e": [-1.5, 1.5], "v": [-3, 3]},
        "initial": {"e": 0.1, "v": 0.0},
        "inputs": {"w": [-w, w]},
        "params": {"kp": 1.0, "kd": 1.2},
        "dynamics": {"e": "v", "v": "-kp*e - kd*v + w"},
        "dt": 0.5,
        "horizon": horizon,
        "spec": {"always": {"inside_box": {"coords": ["e"], "center": [0.0], "half_width": 0.5}}},
        "eps": eps,
        "mode": "tree",
    }
    return problem_from_config(cfg, f"bench {cfg['name']}")


def quadrotor(half_width: float = 0.05, horizon: int = 2) -> Problem:
    """Planar quadrotor linearised about hover, cascaded PD control: 6 states, 2 disturbances.

    x'' = −g θ + w_x (tilt accelerates sideways), z'' = PD(z) + w_z, θ'' = PD(θ − θ_ref) with
    θ_ref = (k_x x + d_x v_x)/g from the outer position loop. Every state's initial value is
    uncertain by ±``half_width``, so the initial sample set is a 6-D grid.
    """
    h = half_width
    cfg: dict[str, Any] = {
        "name": "quadrotor6",
        "description": "planar quadrotor (x, z, θ, v_x, v_z, ω), hover linearisation, PD position and attitude loops",
        "states": {"x": [-2, 2], "z": [-2, 2], "th": [-1, 1], "vx": [-3, 3], "vz": [-3, 3], "om": [-6, 6]},
        "initial": {"x": [-h, h], "z": [-h, h], "th": [-h, h], "vx": [-h, h], "vz": [-h, h], "om": [-h, h]},
        "inputs": {"wx": [-0.2, 0.2], "wz": [-0.2, 0.2]},
        "params": {"g": 9.81, "kx": 1.0, "dx": 1.5, "kz": 2.0, "dz": 2.0, "kth": 16.0, "dth": 6.0},
        "dynamics": {
            "x": "vx",
            "z": "vz",
            "th": "om",
            "vx": "-g*th + wx",
            "vz": "-kz*z - dz*vz + wz",
            "om": "-kth*(th - (kx*x + dx*vx)/g) - dth*om",
        },
        "dt": 0.25,
        "horizon": horizon,
        "spec": {"always": {"inside_box": {"coords": ["x", "z"], "center": [0.0, 0.0], "half_width": 1.0}}},
        "eps": 0.1,
        "mode": "tree",
    }
    return problem_from_config(cfg, "bench quadrotor6")
