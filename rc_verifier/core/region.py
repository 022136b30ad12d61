"""Certified gain regions: a SIVIA-style paving of a parameter box into verified, falsified and undecided boxes.

Each box is one independent task (``decide_box``): the swept parameters become uncertain constants
(``uncertain.py``: states with zero derivative whose initial box is the box), a deterministic
falsification probe looks for a genuine witness, then a proof is tried over the whole box. A box is

* **verified** only when the proof covers every parameter value in it (and every disturbance in the box);
* **falsified** when a reference-confirmed witness starts at a parameter value inside it (stored);
* **undecided** otherwise.

Undecided and falsified boxes are bisected until the depth or the time runs out
(a falsified box may hold safe values too: refining it locates the edge).

Every task's outcome depends only on its box and the settings (the probe has a fixed seed and a fixed
number of candidates, the proof a budget counted in work, not seconds), and the boxes are merged in
the order of their paths, so any runner — serial here, Dask in ``rc_verifier/distributed.py``
— gives the same paving. This module imports no Dask and no ROS.
"""

from __future__ import annotations

import hashlib
import json
import math
import os
import socket
import time
from collections import deque
from collections.abc import Callable, Mapping, Sequence
from dataclasses import asdict, dataclass, field, replace
from functools import lru_cache
from typing import Any, Protocol

import numpy as np

from .errors import Cancelled, InputError, NumericalError, RCVerifierError
from .problem import Problem
from .problem_file import problem_from_config
from .spec_bounds import default_eps
from .uncertain import PARAM_PAD, parameter_point, restrict, uncertain_problem

REGION_SCHEMA_VERSION = 1
KIND = "rc_verifier.region"
METHODS = ("reach", "uniform")
VERDICTS = ("verified", "falsified", "undecided")
#: a task result's timing keys (not part of the paving): its own wall and CPU seconds, when it started (epoch
#: seconds, comparable across the processes of one machine) and which process ran it (host:pid)
TASK_TIMING_KEYS = ("wall_time", "cpu_time", "started_at", "worker")


@dataclass(frozen=True)
class RegionSettings:
    """What each box task does; all counted in work (steps, segments, candidates), never in seconds."""

    eps: float | None = None
    #: "reach" (zonotope reachability, the method that proves boxes of parameters) or "uniform" (the RC search)
    method: str = "reach"
    #: reach: most enclosure steps per box; uniform: most segments per box
    budget: float = 400.0
    #: falsification probe: candidates per round and rounds (fixed: deterministic), fixed seed
    probe_batch: int = 256
    probe_rounds: int = 3
    seed: int = 0
    #: the parameter states' X is their box widened by this fraction of its width per side
    pad: float = PARAM_PAD

    def check(self) -> None:
        if self.method not in METHODS:
            raise InputError(f"region method must be one of {METHODS}, got {self.method!r}")
        if not (isinstance(self.budget, (int, float)) and math.isfinite(self.budget) and self.budget > 0):
            raise InputError(f"region budget must be a positive number, got {self.budget}")
        if self.eps is not None and not (math.isfinite(self.eps) and self.eps > 0):
            raise InputError(f"eps must be > 0, got {self.eps}")
        if self.probe_batch < 1 or self.probe_rounds < 0:
            raise InputError("probe batch must be ≥ 1 and probe rounds ≥ 0")
        if self.method == "reach":
            try:
                from .reach import verify_reach  # noqa: F401
            except ImportError as exc:
                raise InputError(f"the reach method is not available here ({exc}); use --method uniform") from None


# ---------------------------------------------------------------------------------------- the task


def _canonical(value: Any) -> str:
    return json.dumps(value, sort_keys=True, separators=(",", ":"))


@lru_cache(maxsize=4)
def _extended(config_json: str, ranges_json: str, inputs_json: str) -> Problem:
    """The extended problem for a region, built once per process (a few at most: memory stays bounded)."""
    cfg = json.loads(config_json)
    ranges = json.loads(ranges_json)
    base = problem_from_config(cfg, f"region {cfg.get('name', 'problem')}")
    ext = uncertain_problem(base, ranges)
    inputs = json.loads(inputs_json)
    if inputs:
        names = list(inputs)
        ext = ext.with_input_box([inputs[k][0] for k in names], [inputs[k][1] for k in names], names)
    return ext


def _probe(problem: Problem, settings: RegionSettings) -> tuple[Any, float, int]:
    """A deterministic falsification probe: fixed candidates and rounds, confirmed by the reference integrator.

    The same idea as ``falsify.probe`` (robustness-guided, batched, box-normalised perturbations), with
    a stopping rule in work (rounds × batch) instead of wall time, so that every box's verdict is
    reproducible on any worker. Returns (witness or None, least sampled g, simulated chains).
    """
    from .falsify import ELITE, Scorer, confirm, steps_for  # the engine's batched scorer; the reference integrator judges

    rng = np.random.default_rng(settings.seed)
    p = problem
    n, m, k_seg = p.n, p.m, p.horizon
    dims = n + k_seg * m
    x_lo, x_w = p.initial_box.lower, p.initial_box.widths
    u_lo, u_w = p.input_box.lower, p.input_box.widths
    scorer = Scorer(p, steps_for(p))
    batch = settings.probe_batch

    def decode(z: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        # clipped: lo + (hi - lo)·1 may round one ulp past hi, and the parameter point must lie in its box
        x0 = np.clip(x_lo[:, None] + x_w[:, None] * z[:n], p.initial_box.lower[:, None], p.initial_box.upper[:, None])
        u = np.clip(u_lo[None, :, None] + u_w[None, :, None] * z[n:].reshape(k_seg, m, z.shape[1]),
                    p.input_box.lower[None, :, None], p.input_box.upper[None, :, None])
        return x0, u

    # round 0: centre, all corners of the (n + m)-dimensional box with constant inputs, random bang-bang, uniform
    const = np.array(np.meshgrid(*[[0.0, 1.0]] * (n + m), indexing="ij")).reshape(n + m, -1)
    if const.shape[1] > batch:
        const = const[:, rng.permutation(const.shape[1])[:batch]]
    const_z = np.concatenate([const[:n], np.tile(const[n:], (k_seg, 1))], axis=0) if m else const[:n]
    z = np.concatenate([np.full((dims, 1), 0.5), const_z, rng.integers(0, 2, size=(dims, batch // 2)).astype(float),
                        rng.random((dims, batch // 4))], axis=1)
    best_z, best_g = np.empty((dims, 0)), np.empty(0)
    chains, sigma = 0, 0.25
    checked: set[bytes] = set()
    for _round in range(settings.probe_rounds + 1):
        x0, u = decode(z)
        try:
            g = scorer.simulate(x0, u, math.inf)
        except (FloatingPointError, OverflowError, ValueError) as exc:
            raise NumericalError(f"region probe: simulation failed ({exc})") from None
        chains += z.shape[1]
        all_z, all_g = np.concatenate([best_z, z], axis=1), np.concatenate([best_g, g])
        order = np.argsort(all_g, kind="stable")[:ELITE]
        best_z, best_g = all_z[:, order], all_g[order]
        witness = confirm(p, scorer, decode, best_z, best_g, checked)
        if witness is not None:
            return witness, float(best_g[0]), chains
        parents = best_z[:, rng.integers(0, best_z.shape[1], size=batch * 3 // 4)]
        child = np.clip(parents + sigma * rng.standard_normal(parents.shape), 0.0, 1.0)
        child = np.where(rng.random(child.shape) < 0.2, np.round(child), child)
        z = np.concatenate([child, rng.random((dims, batch // 4))], axis=1)
        sigma = max(0.01, sigma * 0.7)
    return None, float(best_g[0]) if best_g.size else math.inf, chains


def _prove(problem: Problem, eps: float, settings: RegionSettings) -> tuple[str, Any, str, dict[str, Any]]:
    """(verdict, witness or None, message, counts) of one proof attempt over the whole box."""
    if settings.method == "reach":
        from .reach import verify_reach

        result = verify_reach(problem, eps, budget=settings.budget)
    else:
        from .verify import verify

        result = verify(problem, eps, budget=settings.budget, method="uniform")
    verdict = result.verdict.value
    witness = result.witness if verdict == "falsified" and result.witness is not None and result.witness.genuine else None
    if verdict == "verified":
        return "verified", None, result.message, dict(result.counts)
    if witness is not None:
        return "falsified", witness, result.message, dict(result.counts)
    return "undecided", None, result.message, dict(result.counts)


def decide_box(task: Mapping[str, Any]) -> dict[str, Any]:
    """Decide one box. ``task`` is JSON-able: config, ranges, inputs, box, path, settings (see ``RegionRequest.task``).

    Pure in its task: the same task gives the same answer on any process. Errors inside the engine
    make the box undecided with the one-line cause (they never end the paving).
    """
    started, cpu, started_at = time.perf_counter(), time.process_time(), time.time()
    settings = RegionSettings(**task["settings"])
    box = {k: (float(v[0]), float(v[1])) for k, v in task["box"].items()}
    out: dict[str, Any] = {"path": task["path"], "params": {k: [lo, hi] for k, (lo, hi) in box.items()},
                           "verdict": "undecided", "point": None, "witness": None, "method": None, "message": ""}
    try:
        ext = _extended(_canonical(task["config"]), _canonical(task["ranges"]), _canonical(task.get("inputs") or {}))
        problem = restrict(ext, box, settings.pad)
        eps = settings.eps if settings.eps is not None else default_eps(problem)[0]  # a task built by hand
        names = list(box)
        witness = None
        chains = 0
        if settings.probe_rounds >= 0:
            witness, _least, chains = _probe(problem, settings)
        if witness is not None:
            out.update(verdict="falsified", method="probe",
                       message=f"genuine witness found by the deterministic probe ({chains} chains): g = {witness.g:.6g} < 0")
        else:
            verdict, witness, message, _counts = _prove(problem, eps, settings)
            out.update(verdict=verdict, method=settings.method, message=message)
        if out["verdict"] == "falsified" and witness is not None:
            point = parameter_point(problem, names, witness.initial_state)
            out["point"] = point
            out["witness"] = _original_witness(witness, names)
    except Cancelled:
        raise
    except RCVerifierError as exc:
        out.update(verdict="undecided", message=f"error: {exc}")
    except Exception as exc:  # one box's failure must not end the paving: reported in the box
        out.update(verdict="undecided", message=f"internal error {type(exc).__name__}: {exc}")
    out["wall_time"] = time.perf_counter() - started
    out["cpu_time"] = time.process_time() - cpu  # this process's CPU: what a task costs on an unshared core
    out["started_at"], out["worker"] = started_at, f"{socket.gethostname()}:{os.getpid()}"
    return out


def decide_boxes(tasks: Sequence[Mapping[str, Any]]) -> list[dict[str, Any]]:
    """Several boxes in one task, one after the other: cheap siblings cost one round trip, not one each.

    Each result is ``decide_box``'s for its own task (with its own timings), so batching changes no box.
    """
    return [decide_box(t) for t in tasks]


def warm(task: Mapping[str, Any]) -> float:
    """Build once in this process what every box of the region needs; returns the seconds it took.

    The extended problem (sympy parsing), the probe's scorer and the reach model (interval evaluators
    compiled from sympy) are cached per process; a worker's first box would otherwise carry them
    (≈ 1 s). Runners call this before the timed run, so start-up is reported apart. Warming changes
    no verdict: the caches hold what a task would build anyway.
    """
    started = time.perf_counter()
    try:
        settings = RegionSettings(**task["settings"])
        ext = _extended(_canonical(task["config"]), _canonical(task["ranges"]), _canonical(task.get("inputs") or {}))
        problem = restrict(ext, {k: (float(v[0]), float(v[1])) for k, v in task["box"].items()}, settings.pad)
        _probe(problem, replace(settings, probe_batch=8, probe_rounds=0))
        if settings.method == "reach":
            from .reach.model import build_model

            build_model(problem)
    except Exception:  # warming is only a head start: the task itself reports whatever fails here
        pass
    return time.perf_counter() - started


def _original_witness(witness: Any, params: Sequence[str]) -> dict[str, Any]:
    """The witness as ``verify`` writes it, over the original states (the parameter states dropped)."""
    d = witness.to_dict()
    keep = [i for i, name in enumerate(d["state_names"]) if name not in params]
    d["state_names"] = [d["state_names"][i] for i in keep]
    d["states"] = [[row[i] for i in keep] for row in d["states"]]
    d["initial_state"] = [d["initial_state"][i] for i in keep]
    return d


# ---------------------------------------------------------------------------------------- the paving


class Runner(Protocol):
    """Runs box tasks (serially, or on a cluster) as a stream.

    ``run(tasks, on_done)`` starts ``tasks``; for each finished one it calls ``on_done(result)``, which
    returns the new tasks (its children) to start; it returns when nothing is left. Order of completion
    is the runner's business: the paving does not depend on it. A runner may also have
    ``warm(task) -> seconds``: ``pave`` calls it first, outside the timed run (``timing.warm_time``).
    """

    name: str

    def run(self, tasks: list[dict[str, Any]], on_done: Callable[[dict[str, Any]], list[dict[str, Any]]]) -> None: ...


class SerialRunner:
    """One task after another in this process, breadth first."""

    name = "serial"

    def warm(self, task: Mapping[str, Any]) -> float:
        return warm(task)

    def run(self, tasks: list[dict[str, Any]], on_done: Callable[[dict[str, Any]], list[dict[str, Any]]]) -> None:
        queue = deque(tasks)
        while queue:
            queue.extend(on_done(decide_box(queue.popleft())))


@dataclass
class RegionRequest:
    """A region run: the problem (as its config), the swept ranges, the disturbance box, the settings."""

    config: dict[str, Any]
    ranges: dict[str, tuple[float, float]]
    inputs: dict[str, tuple[float, float]] = field(default_factory=dict)
    settings: RegionSettings = field(default_factory=RegionSettings)
    depth: int = 4
    time_limit: float | None = None

    @staticmethod
    def of(problem: Problem, ranges: Mapping[str, Sequence[float]], inputs: Mapping[str, Sequence[float]] | None = None,
           **kwargs: Any) -> RegionRequest:
        """Validate everything up front (one InputError naming the field) and keep only JSON-able data."""
        if problem.config is None:
            raise InputError(f"problem {problem.name!r} has no problem file: a region needs one (--problem-file)")
        clean = {str(k): (float(v[0]), float(v[1])) for k, v in ranges.items()}
        in_clean = {str(k): (float(v[0]), float(v[1])) for k, v in (inputs or {}).items()}
        request = RegionRequest(dict(problem.config), clean, in_clean, **kwargs)
        request.settings.check()
        if request.settings.eps is None:  # one ε for every box and for the map (the node's gate compares it)
            request.settings = replace(request.settings, eps=default_eps(problem)[0])
        if not isinstance(request.depth, int) or request.depth < 0:
            raise InputError(f"depth must be a non-negative integer, got {request.depth}")
        if request.time_limit is not None and not (math.isfinite(request.time_limit) and request.time_limit > 0):
            raise InputError(f"time limit must be a finite number of seconds > 0, got {request.time_limit}")
        # builds the extended problem once here: bad names or bounds fail before any task is shipped
        _extended(_canonical(request.config), _canonical(request.ranges_json()), _canonical(request.inputs_json()))
        return request

    def ranges_json(self) -> dict[str, list[float]]:
        return {k: [lo, hi] for k, (lo, hi) in self.ranges.items()}

    def inputs_json(self) -> dict[str, list[float]]:
        return {k: [lo, hi] for k, (lo, hi) in self.inputs.items()}

    def task(self, path: str, box: Mapping[str, tuple[float, float]]) -> dict[str, Any]:
        return {"config": self.config, "ranges": self.ranges_json(), "inputs": self.inputs_json(), "path": path,
                "box": {k: [lo, hi] for k, (lo, hi) in box.items()}, "settings": asdict(self.settings)}


def bisect(box: Mapping[str, tuple[float, float]], ranges: Mapping[str, tuple[float, float]]) -> list[dict[str, tuple[float, float]]]:
    """Two halves along the widest side relative to the full range (ties: the first parameter)."""
    widest = max(ranges, key=lambda k: ((box[k][1] - box[k][0]) / (ranges[k][1] - ranges[k][0]), -list(ranges).index(k)))
    lo, hi = box[widest]
    mid = 0.5 * (lo + hi)
    return [{**box, widest: (lo, mid)}, {**box, widest: (mid, hi)}]


def _volume(box: Mapping[str, Sequence[float]], ranges: Mapping[str, tuple[float, float]]) -> float:
    return math.prod((box[k][1] - box[k][0]) / (ranges[k][1] - ranges[k][0]) for k in ranges)


def _path_key(path: str) -> tuple[int, str]:
    return (len(path), path)


def _home(point: Mapping[str, float], ranges: Mapping[str, tuple[float, float]], depth: int) -> str:
    """The path of the one box at ``depth`` that owns ``point`` (on a split line: the lower half)."""
    box, path = dict(ranges), ""
    for _ in range(depth):
        low, high = bisect(box, ranges)
        inside_low = all(low[k][0] <= point[k] <= low[k][1] for k in ranges)
        box, path = (low, path + "0") if inside_low else (high, path + "1")
    return path


def _inherit(result: dict[str, Any], falsified: Mapping[str, dict[str, Any]], ranges: Mapping[str, tuple[float, float]]) -> dict[str, Any]:
    """An undecided box that owns the witness point of a falsified ancestor is falsified by that witness.

    Sound: a falsified box claims only that its point (inside it) has a genuine witness. Deterministic:
    the point's owner is fixed by the bisection (``_home``), not by the order results arrive in.
    """
    path = result["path"]
    for cut in range(len(path) - 1, -1, -1):
        ancestor = falsified.get(path[:cut])
        if ancestor is not None and ancestor.get("point") and _home(ancestor["point"], ranges, len(path)) == path:
            return {**result, "verdict": "falsified", "point": ancestor["point"], "witness": ancestor["witness"],
                    "method": "inherited",
                    "message": f"the witness of the enclosing box {path[:cut] or 'root'!r} lies in this box; {result['message']}"}
    return result


def pave(
    request: RegionRequest,
    runner: Runner | None = None,
    *,
    progress: Callable[[dict[str, Any]], None] | None = None,
) -> dict[str, Any]:
    """Pave the parameter box; returns the region JSON (``region_json``'s layout).

    A box's children are started as soon as it is decided (no level barrier: workers stay busy). The
    leaves depend only on the boxes' own results, so the paving is the same for any runner and order.
    Ctrl-C (KeyboardInterrupt) ends the run with the boxes decided so far and ``partial: true`` (boxes in
    flight stay undecided); after ``time_limit`` no new boxes are started, those in flight are finished.
    """
    runner = runner or SerialRunner()
    warm_up = getattr(runner, "warm", None)  # start-up (imports, models) reported apart from the run
    warm_time = float(warm_up(request.task("", request.ranges))) if callable(warm_up) else 0.0
    started, started_at = time.perf_counter(), time.time()
    final: dict[str, dict[str, Any]] = {}
    inflight: dict[str, dict[str, tuple[float, float]]] = {"": dict(request.ranges)}
    #: spans: [worker, start, end, CPU] of each task, seconds from the run's start (where workers idle: bench/region.py)
    stats: dict[str, Any] = {"tasks": 0, "task_time": 0.0, "task_cpu_time": 0.0, "spans": []}
    state = {"partial": False, "reason": ""}
    counts = {v: 0 for v in VERDICTS}

    falsified: dict[str, dict[str, Any]] = {}

    def on_done(result: dict[str, Any]) -> list[dict[str, Any]]:
        path = result["path"]
        box = inflight.pop(path)
        if result["verdict"] == "undecided":
            result = _inherit(result, falsified, request.ranges)
        if result["verdict"] == "falsified":
            falsified[path] = result
        stats["tasks"] += 1
        stats["task_time"] += float(result.get("wall_time", 0.0))
        stats["task_cpu_time"] += float(result.get("cpu_time", 0.0))
        if "started_at" in result:
            begin = float(result["started_at"]) - started_at
            stats["spans"].append([str(result.get("worker", "")), round(begin, 4),
                                   round(begin + float(result.get("wall_time", 0.0)), 4), round(float(result.get("cpu_time", 0.0)), 4)])
        counts[result["verdict"]] += 1
        children: list[dict[str, Any]] = []
        # a falsified box may hold safe values too: it is bisected like an undecided one, so the red
        # area shrinks to the depth's resolution around the witnesses and the edge shows
        if result["verdict"] != "verified" and len(path) < request.depth:
            if request.time_limit is not None and time.perf_counter() - started > request.time_limit:
                state["partial"] = True
                state["reason"] = f"time limit of {request.time_limit:g} s reached: boxes at depth < {request.depth} left as they are"
                final[path] = result
            else:
                for i, child in enumerate(bisect(box, request.ranges)):
                    inflight[path + str(i)] = child
                    children.append(request.task(path + str(i), child))
        else:
            final[path] = result
        if progress is not None:
            progress({"done": stats["tasks"], "inflight": len(inflight), "depth": len(path), "counts": dict(counts)})
        return children

    try:
        runner.run([request.task("", inflight[""])], on_done)
    except KeyboardInterrupt:
        state["partial"], state["reason"] = True, "interrupted (Ctrl-C): the boxes decided so far are kept"
    for path, box in inflight.items():  # started but not decided: undecided, or an ancestor's witness's owner
        final[path] = _inherit({"path": path, "params": {k: [lo, hi] for k, (lo, hi) in box.items()}, "verdict": "undecided",
                                "point": None, "witness": None, "method": None,
                                "message": state["reason"] or "not decided"}, falsified, request.ranges)
    wall = time.perf_counter() - started
    return region_json(request, final, partial=bool(state["partial"]), reason=str(state["reason"]), runner=runner.name,
                       wall=wall, stats={**stats, "warm_time": warm_time})


def region_json(request: RegionRequest, final: Mapping[str, dict[str, Any]], *, partial: bool, reason: str, runner: str,
                wall: float, stats: Mapping[str, Any]) -> dict[str, Any]:
    """The region file: boxes sorted by path, verdict fractions, and what they rest on; timings apart."""
    boxes = []
    by = {v: 0 for v in VERDICTS}
    volume = {v: 0.0 for v in VERDICTS}
    for path in sorted(final, key=_path_key):
        r = final[path]
        box = {"params": r["params"], "verdict": r["verdict"], "point": r["point"], "witness": r["witness"],
               "path": path, "depth": len(path), "method": r.get("method"), "message": r.get("message", "")}
        boxes.append(box)
        by[r["verdict"]] += 1
        volume[r["verdict"]] += _volume(r["params"], request.ranges)
    cfg = request.config
    eps = request.settings.eps if request.settings.eps is not None else cfg.get("eps")
    fixed = {k: v for k, v in (cfg.get("params") or {}).items() if k not in request.ranges}
    current = {k: v for k, v in (cfg.get("params") or {}).items() if k in request.ranges}
    tasks = int(stats.get("tasks", 0))
    return {
        "schema_version": REGION_SCHEMA_VERSION,
        "kind": KIND,
        "problem": cfg.get("name"),
        "problem_fingerprint": problem_fingerprint(cfg),
        "eps": eps,
        "ranges": request.ranges_json(),
        "inputs": request.inputs_json() or _default_inputs(cfg),
        "fixed_params": fixed,
        "current": current,
        "depth": request.depth,
        "settings": asdict(request.settings),
        "boxes": boxes,
        "counts": by,
        "certified_fraction": volume["verified"],
        "falsified_fraction": volume["falsified"],
        "undecided_fraction": volume["undecided"],
        "partial": partial,
        "partial_reason": reason,
        "claim": (
            "A verified box is proven for every parameter value in it (the parameters are uncertain constants: states "
            f"with zero derivative, proof by {request.settings.method}) and every disturbance in the input box. A falsified "
            "box holds a parameter value (point) whose witness the reference integrator (DOP853) re-simulates below 0; other "
            "values in it may be safe. falsified_fraction is the area of such boxes, not of unsafe gains."
        ),
        "timing": {"runner": runner, "wall_time": wall, "tasks": tasks, "task_time": float(stats.get("task_time", 0.0)),
                   "task_cpu_time": float(stats.get("task_cpu_time", 0.0)), "warm_time": float(stats.get("warm_time", 0.0)),
                   "tasks_per_second": tasks / wall if wall > 0 else None, "spans": list(stats.get("spans", []))},
    }


#: problem-file keys that do not change what a proof is about (text, plotting, the search's own knobs; ε is
#: recorded and checked apart)
_COSMETIC = frozenset({"name", "description", "notes", "plot", "mode", "search", "method", "bound", "eps", "alpha_x",
                       "alpha_u", "transform", "budget"})


def problem_fingerprint(config: Mapping[str, Any]) -> str:
    """A hash of what a region's proofs are about: dynamics, spec, boxes, steps, the parameter and input names.

    Parameter values and disturbance bounds are left out (the boxes, ``fixed_params`` and ``inputs``
    say which values a proof covers), so a node whose gains differ from the file's still matches;
    every other key, unknown ones included, enters (a change the hash misses would be a false match).
    """
    cfg = {k: v for k, v in config.items() if k not in _COSMETIC}
    cfg["params"] = sorted(str(k) for k in (config.get("params") or {}))
    cfg["inputs"] = {str(k): (v.get("range") if isinstance(v, Mapping) else None) for k, v in (config.get("inputs") or {}).items()}
    return hashlib.sha256(_canonical(cfg).encode()).hexdigest()[:32]


def _default_inputs(cfg: Mapping[str, Any]) -> dict[str, list[float]]:
    out = {}
    for k, v in (cfg.get("inputs") or {}).items():
        bounds = v.get("default", v.get("range")) if isinstance(v, Mapping) else v
        out[k] = [float(bounds[0]), float(bounds[1])] if isinstance(bounds, (list, tuple)) else [float(bounds)] * 2
    return out


def deterministic_part(region: Mapping[str, Any]) -> dict[str, Any]:
    """The region without its timings and per-box wall times: what must match across runners."""
    out = {k: v for k, v in region.items() if k != "timing"}
    return json.loads(json.dumps(out, sort_keys=True))


# ---------------------------------------------------------------------------------------- lookup


def lookup(region_json: Mapping[str, Any], params: Mapping[str, float], input_box: Any, problem_name: str,
           eps: float | None = None) -> dict[str, Any] | None:
    """The box of a region that soundly decides this query, or None (the caller then verifies as usual).

    A **verified** box is returned when the query's swept parameters lie in it (closed box), its other
    parameters equal the region's fixed ones, and the query's disturbance box lies inside the region's
    (a proof for every disturbance in a larger box covers a smaller one). A **falsified** box is returned
    only for its own witness point, when the witness's inputs lie in the query's disturbance box. ``eps``
    does not enter: a verified box is a proof of the spec itself, a witness is re-simulated below 0.
    ``input_box``: {name: [lo, hi]} or [[lo, hi], ...] in the region's input order.
    """
    del eps  # neither verdict depends on it (see above); accepted so the node can pass what it has
    if not isinstance(region_json, Mapping) or region_json.get("kind") != KIND:
        return None
    if region_json.get("problem") != problem_name:
        return None
    region_inputs = region_json.get("inputs") or {}
    query_inputs = _as_input_dict(input_box, list(region_inputs))
    if query_inputs is None or set(query_inputs) != set(region_inputs):
        return None
    ranges = region_json.get("ranges") or {}
    try:
        values = {k: float(params[k]) for k in ranges}
    except (KeyError, TypeError, ValueError):
        return None
    for k, v in (region_json.get("fixed_params") or {}).items():
        if k in params and float(params[k]) != float(v):
            return None
    if any(k not in ranges and k not in (region_json.get("fixed_params") or {}) for k in params):
        return None
    inside_inputs = all(region_inputs[k][0] <= query_inputs[k][0] and query_inputs[k][1] <= region_inputs[k][1]
                        for k in region_inputs)
    for box in region_json.get("boxes", []):
        if box.get("verdict") == "verified" and inside_inputs:
            if all(box["params"][k][0] <= values[k] <= box["params"][k][1] for k in ranges):
                return dict(box)
        elif box.get("verdict") == "falsified" and box.get("point") and box.get("witness"):
            if all(float(box["point"][k]) == values[k] for k in ranges):
                w = box["witness"]
                names = list(w.get("input_names", []))
                seq = np.asarray(w.get("input_sequence", []), dtype=float).reshape(-1, len(names)) if names else np.zeros((0, 0))
                if all(query_inputs[n][0] <= seq[:, i].min() and seq[:, i].max() <= query_inputs[n][1]
                       for i, n in enumerate(names) if seq.size):
                    return dict(box)
    return None


def _as_input_dict(input_box: Any, names: list[str]) -> dict[str, tuple[float, float]] | None:
    try:
        if isinstance(input_box, Mapping):
            return {str(k): (float(v[0]), float(v[1])) for k, v in input_box.items()}
        rows = list(input_box)
        if len(rows) != len(names):
            return None
        return {n: (float(r[0]), float(r[1])) for n, r in zip(names, rows)}
    except (TypeError, ValueError, IndexError):
        return None


__all__ = [
    "KIND", "METHODS", "REGION_SCHEMA_VERSION", "TASK_TIMING_KEYS", "RegionRequest", "RegionSettings", "Runner", "SerialRunner", "bisect",
    "decide_box", "decide_boxes", "deterministic_part", "lookup", "pave", "problem_fingerprint", "region_json", "warm",
]
