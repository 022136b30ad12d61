"""``rc-verifier region``: a certified paving of a parameter box, serial or on Dask.

``add_parser(subparsers)`` adds the subcommand to the main CLI, ``run(args)`` runs it; ``main(argv)``
runs it on its own (``python -m rc_verifier.region_cli``). Errors are one line and exit 2; Ctrl-C
writes the boxes decided so far (``partial: true``) and exits 130.
"""

from __future__ import annotations

import argparse
import json
import os
import sys
import time
from collections.abc import Sequence
from pathlib import Path
from typing import Any, NoReturn

from .cli import number_arg, problem_from_args
from .core.errors import InputError, RCVerifierError

DEFAULT_DEPTH = 6


class _Parser(argparse.ArgumentParser):
    def error(self, message: str) -> NoReturn:  # one line, never a usage dump
        raise InputError(message)


def add_parser(subparsers: Any) -> argparse.ArgumentParser:
    """Add ``region`` to the main CLI's subparsers; returns the new parser."""
    p = subparsers.add_parser("region", help="certified paving of a parameter box: verified / falsified / undecided boxes")
    _arguments(p)
    return p


def _arguments(p: argparse.ArgumentParser) -> None:
    p.add_argument("problem", nargs="?", help="a registered problem (see `rc-verifier problems`)")
    p.add_argument("--problem-file", help="a YAML problem file")
    p.add_argument("--param", action="append", metavar="NAME=LO:HI", default=[],
                   help="a swept parameter (NAME=LO:HI), or a fixed one (NAME=VALUE); repeat")
    p.add_argument("--input", action="append", metavar="NAME=LO,HI", default=[], help="a disturbance bound; repeat")
    p.add_argument("--eps", help="relaxation ε > 0 (default: the problem's)")
    p.add_argument("--depth", help=f"bisection levels (default {DEFAULT_DEPTH}; 2^depth finest boxes)")
    p.add_argument("--time-limit", help="stop starting new levels after this many seconds (the result says partial)")
    p.add_argument("--method", choices=["reach", "uniform"], default="reach",
                   help="the proof tried on each box: reach (zonotopes; default) or uniform (the RC search)")
    p.add_argument("--budget", help="work per box: reach enclosure steps (default 400) or uniform segments")
    p.add_argument("--out", required=True, help="the region JSON to write")
    p.add_argument("--plot", help="also draw the paving as this PNG")
    p.add_argument("--scheduler", help="an existing Dask scheduler, tcp://HOST:8786 (default: $RC_VERIFIER_SCHEDULER, "
                                       "else a LocalCluster on this machine)")
    p.add_argument("--workers", help="LocalCluster worker processes (default: the number of cores)")
    p.add_argument("--serial", action="store_true", help="run in this process, without Dask")
    p.add_argument("--connect-timeout", help="seconds to wait for --scheduler (default 10)")
    p.add_argument("--quiet", action="store_true", help="no progress bar")


def _parse_params(items: Sequence[str]) -> tuple[dict[str, tuple[float, float]], dict[str, float]]:
    swept: dict[str, tuple[float, float]] = {}
    fixed: dict[str, float] = {}
    for item in items:
        if "=" not in item:
            raise InputError(f"--param: expected NAME=LO:HI or NAME=VALUE, got {item!r}")
        name, value = (s.strip() for s in item.split("=", 1))
        if name in swept or name in fixed:
            raise InputError(f"--param {name}: given twice")
        if ":" in value:
            lo_s, hi_s = value.split(":", 1)
            lo, hi = number_arg(lo_s, f"--param {name}"), number_arg(hi_s, f"--param {name}")
            assert lo is not None and hi is not None
            if not lo < hi:
                raise InputError(f"--param {name}: expected LO < HI, got {lo}:{hi}")
            swept[name] = (lo, hi)
        else:
            v = number_arg(value, f"--param {name}")
            assert v is not None
            fixed[name] = v
    if not swept:
        raise InputError("region: give at least one swept parameter, --param NAME=LO:HI")
    return swept, fixed


def _parse_inputs(items: Sequence[str]) -> dict[str, tuple[float, float]]:
    out: dict[str, tuple[float, float]] = {}
    for item in items:
        if "=" not in item or "," not in item.split("=", 1)[1]:
            raise InputError(f"--input: expected NAME=LO,HI, got {item!r}")
        name, rng = (s.strip() for s in item.split("=", 1))
        lo_s, hi_s = rng.split(",", 1)
        lo, hi = number_arg(lo_s, f"--input {name}"), number_arg(hi_s, f"--input {name}")
        assert lo is not None and hi is not None
        if lo > hi:
            raise InputError(f"--input {name}: lower {lo} > upper {hi}")
        out[name] = (lo, hi)
    return out


class _Bar:
    """A one-line progress bar on stderr: boxes done in this level, and the verdicts so far."""

    def __init__(self, enabled: bool) -> None:
        self.enabled = enabled
        self.tty = sys.stderr.isatty()
        self.last = 0.0
        self.started = time.perf_counter()

    def __call__(self, s: dict[str, Any]) -> None:
        if not self.enabled:
            return
        now = time.perf_counter()
        finished = s["inflight"] == 0
        if now - self.last < (0.2 if self.tty else 10.0) and not finished:
            return  # not a terminal: a line every 10 s, not a stream of carriage returns
        self.last = now
        c = s["counts"]
        decided = c["verified"] + c["falsified"] + c["undecided"]
        width = 24
        filled = int(width * decided / max(1, decided + s["inflight"]))
        sys.stderr.write(
            ("\r" if self.tty else "")
            + f"region: [{'#' * filled}{'.' * (width - filled)}] {s['done']} boxes done, {s['inflight']} in flight, "
            f"depth {s['depth']} | {c['verified']} verified, {c['falsified']} falsified, {c['undecided']} undecided "
            f"| {now - self.started:.0f} s"
            + ("" if self.tty else "\n")
        )
        sys.stderr.flush()

    def close(self) -> None:
        if self.enabled and self.tty:
            sys.stderr.write("\n")
            sys.stderr.flush()


def run(args: argparse.Namespace) -> int:
    """The ``region`` subcommand; raises RCVerifierError on bad input (the caller prints one line, exit 2)."""
    from .core.region import RegionRequest, RegionSettings, pave

    swept, fixed = _parse_params(args.param)
    inputs = _parse_inputs(args.input)
    problem = problem_from_args(args)
    if problem.config is None:
        raise InputError(f"problem {problem.name!r} has no problem file: a region needs one (--problem-file with YAML)")
    if fixed:
        problem = problem.with_params(fixed)  # checks the names and values
        cfg: dict[str, Any] = dict(problem.config or {})
        cfg["params"] = {**dict(cfg.get("params") or {}), **fixed}
        problem.config = cfg
    depth = DEFAULT_DEPTH if args.depth is None else _int(args.depth, "--depth")
    time_limit = number_arg(args.time_limit, "--time-limit")
    settings = RegionSettings(
        eps=number_arg(args.eps, "--eps"),
        method=args.method,
        budget=number_arg(args.budget, "--budget") or (400.0 if args.method == "reach" else 2.0e6),
    )
    request = RegionRequest.of(problem, swept, inputs, settings=settings, depth=depth, time_limit=time_limit)
    out_path = Path(args.out)
    if out_path.parent and not out_path.parent.exists():
        raise InputError(f"--out: the folder {str(out_path.parent)!r} does not exist")

    bar = _Bar(not args.quiet)
    with _runner(args) as runner:
        try:
            region = pave(request, runner, progress=bar)
        finally:
            bar.close()
    interrupted = region["partial"] and region["partial_reason"].startswith("interrupted")
    try:
        out_path.write_text(json.dumps(region, indent=1) + "\n", encoding="utf-8")
    except OSError as exc:
        raise InputError(f"--out {out_path}: cannot write: {exc.strerror}") from None
    c = region["counts"]
    print(
        f"region {region['problem']}: {len(region['boxes'])} boxes ({c['verified']} verified, {c['falsified']} falsified, "
        f"{c['undecided']} undecided); certified fraction {region['certified_fraction']:.4g}, falsified-box fraction "
        f"{region['falsified_fraction']:.4g}; {region['timing']['tasks']} tasks in {region['timing']['wall_time']:.3g} s "
        f"on {region['timing']['runner']}{' (PARTIAL: ' + region['partial_reason'] + ')' if region['partial'] else ''}; "
        f"wrote {out_path}"
    )
    if args.plot:
        from .region_plot import plot_region

        try:
            plot_region(region, args.plot)
        except OSError as exc:
            raise InputError(f"--plot {args.plot}: cannot write: {exc.strerror}") from None
        print(f"wrote {args.plot}")
    return 130 if interrupted else 0


def _int(text: str, flag: str) -> int:
    try:
        value = int(text)
    except ValueError:
        raise InputError(f"{flag}: expected an integer, got {text!r}") from None
    if value < 0 or value > 40:
        raise InputError(f"{flag}: expected 0 to 40, got {value}")
    return value


class _Serial:
    def __enter__(self) -> Any:
        from .core.region import SerialRunner

        return SerialRunner()

    def __exit__(self, *exc: object) -> None:
        return None


def _runner(args: argparse.Namespace) -> Any:
    """Serial when asked or when Dask is missing (one line says so); else a Dask runner."""
    from . import distributed

    scheduler = args.scheduler or os.environ.get(distributed.SCHEDULER_ENV) or None
    if args.serial:
        if scheduler and args.scheduler:
            raise InputError("give either --serial or --scheduler, not both")
        return _Serial()
    if not distributed.available():
        if scheduler:
            raise InputError("--scheduler needs Dask: pip install 'rc_verifier[distributed]'")
        print("rc-verifier region: Dask is not installed (pip install 'rc_verifier[distributed]'): running serially",
              file=sys.stderr)
        return _Serial()
    workers = None if args.workers is None else _int(args.workers, "--workers")
    if workers == 0:
        raise InputError("--workers: expected at least 1")
    timeout = number_arg(args.connect_timeout, "--connect-timeout") or distributed.CONNECT_TIMEOUT
    return distributed.DaskRunner(scheduler=scheduler, workers=workers, connect_timeout=timeout)


def main(argv: Sequence[str] | None = None) -> int:
    """``rc-verifier region ...`` on its own: one line and exit 2 on any bad input or unreachable scheduler."""
    parser = _Parser(prog="rc-verifier region", description="Certified paving of a parameter box.")
    _arguments(parser)
    try:
        args = parser.parse_args(list(sys.argv[1:] if argv is None else argv))
        return run(args)
    except RCVerifierError as exc:
        print(f"rc-verifier: error: {exc}", file=sys.stderr)
        return 2
    except KeyboardInterrupt:
        print("rc-verifier: interrupted", file=sys.stderr)
        return 130


if __name__ == "__main__":
    sys.exit(main())
