"""Issue 13 §3 as the user runs it: the plain command ``rc-verifier verify --problem-file F --json`` on every
ARCH-COMP NLN file (bench/arch-nln/verify must be verified, falsify/ falsified) and on the robot models
(bench/models: the file's own bound, 10 % above the worst simulated deviation, must be verified; the bound at
0.99 × that worst case, a −1 % violation, must be falsified with a genuine witness).

Each run is a fresh process; the time is the process's wall time, imports included (what the user waits for).
A proof run is given ``--time-limit T`` with T its target only so that a run that has already missed stops
there; a falsification run is the plain command with nothing added (auto's own limit). Targets are 10 × the
fastest published time where the ARCH folder's README gives one, else 60 s (ARCH); 30 s to verify and 10 s to
falsify (robot models). Published times come from other machines: the ratio is
indicative only. Writes bench/plain.json.
"""

from __future__ import annotations

import argparse
import json
import os
import subprocess
import sys
import tempfile
import time
from pathlib import Path
from typing import Any

import yaml

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

from bench.measure import load_average, spread  # noqa: E402
from bench.reach import scaled_config  # noqa: E402

ARCH = ROOT / "bench" / "arch-nln"
MODELS = ROOT / "bench" / "models"
#: the fastest published times the ARCH folder's README quotes (JuliaReach, a secondary copy of one year's tables)
PUBLISHED = {"lalo_W001": 1.1, "lalo_W005": 0.7, "lalo_W01": 0.9, "cvdp23": 0.4}
ARCH_DEFAULT_TARGET = 60.0
MODEL_VERIFY_TARGET, MODEL_FALSIFY_TARGET = 30.0, 10.0


def scaled_file(path: Path, factor: float, folder: Path) -> Path:
    """A copy of a robot model's file with its spec bound at factor × the simulated worst case (bench/reach.py's scaling)."""
    cfg = scaled_config(path, factor)
    cfg["name"] = f"{cfg['name']}_x{factor:g}"
    out = folder / f"{path.stem}_x{factor:g}.yaml"
    out.write_text(yaml.safe_dump(cfg, sort_keys=False))
    return out


def cases(folder: Path) -> list[dict[str, Any]]:
    """(label, file, expected verdict, target s, published s or None) for every benchmark problem."""
    out: list[dict[str, Any]] = []
    for path in sorted((ARCH / "verify").glob("*.yaml")):
        pub = PUBLISHED.get(path.stem)
        out.append({"label": path.stem, "file": path, "expect": "verified", "target": 10 * pub if pub else ARCH_DEFAULT_TARGET,
                    "published": pub})
    for path in sorted((ARCH / "falsify").glob("*.yaml")):
        out.append({"label": path.stem, "file": path, "expect": "falsified", "target": ARCH_DEFAULT_TARGET, "published": None})
    for path in sorted(MODELS.glob("*.yaml")):
        out.append({"label": f"{path.stem} +10 %", "file": path, "expect": "verified", "target": MODEL_VERIFY_TARGET, "published": None})
        out.append({"label": f"{path.stem} −1 %", "file": scaled_file(path, 0.99, folder), "expect": "falsified",
                    "target": MODEL_FALSIFY_TARGET, "published": None})
    return out


def run_plain(file: Path, limit: float | None) -> dict[str, Any]:
    """One fresh ``rc-verifier verify --problem-file F --json [--time-limit T]`` process."""
    cmd = [sys.executable, "-m", "rc_verifier.cli", "verify", "--problem-file", str(file), "--json"]
    cmd += ["--time-limit", f"{limit:g}"] if limit is not None else []
    env = dict(os.environ, PYTHONPATH=str(ROOT))
    started = time.perf_counter()
    proc = subprocess.run(cmd, env=env, capture_output=True, text=True, timeout=(limit or 120.0) + 120, check=False)
    wall = time.perf_counter() - started
    try:
        data = json.loads(proc.stdout)
    except json.JSONDecodeError:
        return {"verdict": "error", "wall_s": wall, "exit": proc.returncode, "message": (proc.stderr or proc.stdout)[-300:]}
    witness = data.get("witness") or {}
    return {
        "verdict": data.get("verdict"), "wall_s": wall, "verify_s": data.get("wall_time"), "exit": proc.returncode,
        "method": data.get("method"), "robustness": data.get("robustness"),
        "witness_g": witness.get("g"), "genuine": witness.get("genuine"),
        "attempts": [(a.get("method"), a.get("verdict"), a.get("wall_time")) for a in data.get("attempts") or []],
        "message": str(data.get("message", ""))[:240],
    }


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__)
    ap.add_argument("--repeats", type=int, default=3, help="fresh processes per falsification row (verify rows: --verify-repeats)")
    ap.add_argument("--verify-repeats", type=int, default=1)
    ap.add_argument("--only", nargs="*", default=None, help="labels starting with these words (default: all)")
    ap.add_argument("--out", default=str(ROOT / "bench" / "plain.json"))
    args = ap.parse_args()
    rows = []
    with tempfile.TemporaryDirectory(prefix="rcv-plain-") as tmp:
        todo = cases(Path(tmp))
        if args.only:
            todo = [c for c in todo if any(c["label"].startswith(o) for o in args.only)]
        print(f"plain `rc-verifier verify --problem-file F --json` (proofs: `--time-limit <target>`), fresh processes [{load_average()}]")
        print(f"{'problem':22} {'expected':9} {'result':>7} {'median s':>9} {'min–max s':>14} {'target s':>8} {'published':>9} "
              f"{'ratio':>6}  decided by / g")
        for c in todo:
            repeats = args.repeats if c["expect"] == "falsified" else args.verify_repeats
            limit = c["target"] if c["expect"] == "verified" else None
            runs = [run_plain(c["file"], limit) for _ in range(repeats)]
            good = [r for r in runs if r["verdict"] == c["expect"] and (c["expect"] != "falsified" or r.get("genuine"))]
            sp = spread([r["wall_s"] for r in runs])
            met = len(good) == len(runs) and sp["max"] <= c["target"]
            ratio = sp["median"] / c["published"] if c["published"] else None
            row = {"problem": c["label"], "file": str(Path(c["file"]).relative_to(ROOT)) if ROOT in Path(c["file"]).parents else Path(c["file"]).name,
                   "expected": c["expect"], "ok_runs": len(good), "runs": len(runs), "time_s": sp, "target_s": c["target"],
                   "published_s": c["published"], "ratio": ratio, "met": met, "detail": runs, "load": load_average()}
            rows.append(row)
            last = runs[-1]
            how = f"{last.get('method')} g={last.get('robustness')}" if last["verdict"] in ("verified", "falsified") else last.get("message", "")[:70]
            pub = f"{c['published']:g}" if c["published"] else "—"
            rat = f"{ratio:.1f}×" if ratio else "—"
            print(f"{c['label']:22} {c['expect']:9} {len(good):>3}/{len(runs):<3} {sp['median']:9.3g} {sp['min']:6.3g}–{sp['max']:<7.3g} "
                  f"{c['target']:8.3g} {pub:>9} {rat:>6}  {'met' if met else 'MISSED'}: {how}", flush=True)
    out = Path(args.out)
    if args.only and out.exists():  # a partial run replaces its rows in the existing table
        names = {r["problem"] for r in rows}
        rows = [r for r in json.loads(out.read_text()).get("rows", []) if r["problem"] not in names] + rows
    out.write_text(json.dumps({"rows": rows, "note": "published times: other machines; ratio indicative only"}, indent=1, default=str))


if __name__ == "__main__":
    main()
