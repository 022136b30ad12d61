"""Engine rows of two checkouts side by side: fresh processes interleaved, so a noisy machine hits both alike.

    .venv/bin/python bench/side_by_side.py /path/to/base-checkout [--rounds 3]

Each round runs, for the base and then for this checkout, one fresh interpreter (PYTHONPATH set to
that checkout) that times a fixed set of rows: a warm-up call, then the median of 3 runs. Prints
the median over rounds with min and max, and whether verdicts and segments agree everywhere.
Why: the same code ran paper-1 in 0.074 s and 0.145 s two hours apart on this 2-vCPU machine, so
before/after figures measured at different times compare the machine, not the code.
"""

from __future__ import annotations

import argparse
import json
import os
import statistics
import subprocess
import sys
from pathlib import Path

HERE = Path(__file__).resolve().parents[1]

CHILD = r"""
import json, sys
root = sys.argv[1]
sys.path.insert(0, root)
from bench import cases
from rc_verifier.core.registry import get_problem
from rc_verifier.core.verify import verify
rows = {
    "paper-1": (get_problem("paper-1"), {}),
    "paper-2": (get_problem("paper-2"), {}),
    "paper-3": (get_problem("paper-3"), {}),
    "paper-4": (get_problem("paper-4"), {}),
    "lane-keeping": (get_problem("lane-keeping"), {}),
    "lin2 K=8": (cases.lin2(8), {"alpha_u": cases.alpha_for_count(0.6, 6), "transform": "identity"}),
    "lin2 eps=0.00625": (cases.lin2(2), {"eps": 0.00625}),
    "quadrotor6 5^6": (cases.quadrotor(), {"alpha_x": cases.alpha_for_count(0.1, 5),
                                           "alpha_u": cases.alpha_for_count(0.4, 2), "transform": "identity"}),
}
out = {}
for name, (p, kw) in rows.items():
    verify(p, **kw)
    walls = sorted(verify(p, **kw).wall_time for _ in range(3))
    r = verify(p, **kw)
    out[name] = {"wall": walls[1], "verdict": r.verdict.value, "segments": r.counts.get("segments")}
print(json.dumps(out))
"""


def run_child(root: Path) -> dict[str, dict]:
    env = {**os.environ, "PYTHONPATH": str(root)}
    done = subprocess.run([sys.executable, "-W", "ignore", "-c", CHILD, str(root)], cwd=root, env=env,
                          capture_output=True, text=True, check=True)
    return json.loads(done.stdout.strip().splitlines()[-1])


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("base", help="the other checkout (its bench/cases.py and rc_verifier/ are used)")
    parser.add_argument("--rounds", type=int, default=3)
    args = parser.parse_args(argv)
    sides: dict[str, list[dict[str, dict]]] = {"base": [], "this": []}
    for _ in range(args.rounds):
        sides["base"].append(run_child(Path(args.base).resolve()))
        sides["this"].append(run_child(HERE))
    print(f"load average {os.getloadavg()[0]:.2f}; {args.rounds} rounds, each a fresh process per side (median of 3 warm runs)")
    print(f"{'row':20s} {'base s: median [min-max]':28s} {'this s: median [min-max]':28s} same verdict/segments")
    for row in sides["base"][0]:
        cells = []
        for side in ("base", "this"):
            walls = [r[row]["wall"] for r in sides[side]]
            cells.append(f"{statistics.median(walls):.3f} [{min(walls):.3f}-{max(walls):.3f}]")
        seen = {(r[row]["verdict"], r[row]["segments"]) for side in sides.values() for r in side}
        print(f"{row:20s} {cells[0]:28s} {cells[1]:28s} {len(seen) == 1}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
