"""reach's box-spec bounds side by side in one process: piecewise.py's support-function bound against the
centred form it replaces (compile_piecewise disabled), on the robot models' +10 % problems.

    PYTHONPATH=. .venv/bin/python bench/spec_bounds.py [--rounds 4]

Rounds alternate baseline and new, after one warm-up run each model, so a noisy machine hits both alike.
Prints the median wall time of verify(method="reach") per model and mode, and checks both verify.
"""

from __future__ import annotations

import argparse
import statistics
import time
from pathlib import Path

from bench.reach import MODELS, scaled
from rc_verifier.core.reach import specbound
from rc_verifier.core.verify import verify


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--rounds", type=int, default=4)
    args = parser.parse_args()
    tree = specbound.compile_piecewise
    for name in ("cartpole.yaml", "quadrotor_planar.yaml"):
        problem = scaled(MODELS / name, 1.1)
        verify(problem, method="reach", time_limit=30)
        times: dict[str, list[float]] = {"centred form": [], "piecewise": []}
        bounds: dict[str, float] = {}
        for _ in range(args.rounds):
            for mode in times:
                specbound.compile_piecewise = tree if mode == "piecewise" else (lambda expr, states: None)
                start = time.perf_counter()
                result = verify(problem, method="reach", time_limit=30)
                times[mode].append(time.perf_counter() - start)
                if result.verdict.value != "verified":
                    raise SystemExit(f"{name} ({mode}): {result.message}")
                bounds[mode] = result.robustness
        specbound.compile_piecewise = tree
        print(f"{Path(name).stem}: " + ", ".join(
            f"{mode} {statistics.median(v):.3f} s (g ≥ {bounds[mode]!r})" for mode, v in times.items()), flush=True)


if __name__ == "__main__":
    main()
