"""The node's run configuration over a bag: from ``~/config`` messages, else MCAP metadata, else the command line.

A configuration names the problem the node ran; its recorded definition wins over the registered
one when they differ (the bag says what the node verified).
"""

from __future__ import annotations

import json
from collections.abc import Mapping, Sequence
from dataclasses import replace
from typing import Any

from rc_verifier.bagio import BagReader, Record
from rc_verifier.core.errors import RCVerifierError
from rc_verifier.core.problem import Problem

from .model import DEFAULT_TOPICS, Config, ReplayError

_PROBLEMS: dict[str, Problem] = {}


def _canonical(cfg: Any) -> str:
    return json.dumps(cfg, sort_keys=True, default=str)


def _problem(name: str, problem_config: Mapping[str, Any] | None, where: str, warnings: list[str]) -> Problem:
    """The problem the node ran: the registered ``name`` when its definition is the recorded one, else the recorded definition.

    Without a recorded definition, the registered one. The registered object is preferred when the
    definitions agree (key order aside) because JSON written with sorted keys reorders the states.
    """
    from rc_verifier.core.problem_file import problem_from_config
    from rc_verifier.core.registry import get_problem

    registered: Problem | None = None
    try:
        registered = get_problem(name)
    except RCVerifierError as exc:
        if not problem_config:
            raise ReplayError(f"{where}: {exc}") from None
    if not problem_config:
        assert registered is not None
        return registered
    key = _canonical(problem_config)
    if registered is not None and registered.config is not None and _canonical(registered.config) == key:
        return registered
    if key not in _PROBLEMS:
        try:
            _PROBLEMS[key] = problem_from_config(problem_config, f"the problem recorded in {where}")
        except RCVerifierError as exc:
            if registered is None:
                raise ReplayError(f"{where}: the recorded problem definition does not load: {exc}") from None
            warnings.append(f"the problem definition recorded in {where} does not load ({exc}); using the registered {name!r}")
            _PROBLEMS[key] = registered
        else:
            if registered is not None:
                warnings.append(f"{where}: the recorded definition of {name!r} differs from the registered one; replaying the recorded one")
    return _PROBLEMS[key].with_params({})


def _defaults(problem: Problem, names: Sequence[str], values: Sequence[float], d_names: Sequence[str],
              lower: Sequence[float], upper: Sequence[float]) -> tuple[dict[str, float], dict[str, tuple[float, float]]]:
    params = dict(zip([str(n) for n in names], [float(v) for v in values]))
    bounds = {str(n): (float(lo), float(hi)) for n, lo, hi in zip(d_names, lower, upper)}
    unknown = [n for n in params if n not in problem.params] + [n for n in bounds if n not in problem.input_names]
    if unknown:
        raise ReplayError(f"the recorded defaults name {unknown}, which problem {problem.name!r} does not have")
    return params, bounds


def config_from_json(text: str, time_ns: int, where: str, warnings: list[str]) -> Config:
    """A ~/config message (see ``rc_verifier.ros.node.config_json``) as a Config."""
    try:
        data = json.loads(text)
        name = str(data["problem"])
        problem = _problem(name, data.get("problem_config"), where, warnings)
        ctrl, dist = data.get("controller") or {}, data.get("disturbance") or {}
        params, bounds = _defaults(
            problem, ctrl.get("names", []), ctrl.get("values", []), dist.get("names", []), dist.get("lower", []), dist.get("upper", [])
        )
        nxt = data.get("next_run_id")
        return Config(
            problem,
            float(data["eps"]),
            str(data.get("mode") or problem.default_mode),
            float(data.get("budget", 2e7)),
            params,
            bounds,
            time_ns,
            "config topic",
            int(nxt) if nxt is not None else None,
            bool(data.get("starts_run", True)),
            text,
        )
    except RCVerifierError:
        raise
    except (ValueError, KeyError, TypeError, AttributeError) as exc:
        raise ReplayError(f"{where} is not an rc_verifier configuration (JSON with problem, eps, ...): {type(exc).__name__}: {exc}") from None


def config_text(c: Config) -> str:
    """The ~/config JSON of a Config (for configurations that did not come from the topic)."""
    names = list(c.bounds)
    return json.dumps(
        {
            "schema_version": 1,
            "node": "rc-verifier replay",
            "problem": c.problem.name,
            "eps": c.eps,
            "mode": c.mode,
            "budget": c.budget,
            "controller": {"names": list(c.params), "values": list(c.params.values())},
            "disturbance": {"names": names, "lower": [c.bounds[n][0] for n in names], "upper": [c.bounds[n][1] for n in names]},
            "problem_config": c.problem.config,
            "next_run_id": c.next_run_id,
            "reason": c.source,
            "starts_run": c.starts_run,
        },
        sort_keys=True,
        default=str,
    )


def configs_from_metadata(metadata: Sequence[tuple[str, dict[str, str]]], statuses: Sequence[tuple[int, Any]], start_ns: int,
                          where: str, warnings: list[str]) -> list[Config]:
    """Configurations from the node log's ``rc_verifier.problem`` metadata records (no timestamps of their own).

    The first applies from the start; a later one from its first run's first status (``next_run_id``).
    Their params/bounds are the node's effective values at that moment, taken as the defaults: exact
    when the messages that follow name every parameter and input (as the node's logs before ~/config).
    """
    out: list[Config] = []
    records = [m for name, m in metadata if name == "rc_verifier.problem"]
    for i, meta in enumerate(records):
        try:
            name = meta["problem"]
            problem_config = json.loads(meta.get("config", "null"))
            problem = _problem(name, problem_config, f"{where} (metadata rc_verifier.problem #{i + 1})", warnings)
            params = json.loads(meta.get("params", "{}"))
            params_, bounds = _defaults(
                problem, list(params), list(params.values()), json.loads(meta.get("input_names", "[]")),
                json.loads(meta.get("input_lower", "[]")), json.loads(meta.get("input_upper", "[]")),
            )
            nxt = int(meta.get("next_run_id", "1"))
        except RCVerifierError:
            raise
        except (ValueError, KeyError, TypeError) as exc:
            raise ReplayError(f"{where}: metadata rc_verifier.problem #{i + 1} does not parse: {exc}") from None
        if i == 0:
            when = start_ns
        else:
            when_list = [t for t, s in statuses if int(s.run_id) == nxt]
            if not when_list:
                warnings.append(f"metadata rc_verifier.problem #{i + 1} (runs from {nxt}) has no status to place it in time; ignored")
                continue
            when = min(when_list) - 1
        c = Config(problem, float(meta["eps"]), str(meta.get("mode") or problem.default_mode), float(meta.get("budget", "2e7")),
                   params_, bounds, when, "MCAP metadata rc_verifier.problem", nxt, True)
        out.append(replace(c, text=config_text(c)))
    return out


def _override(c: Config, problem_name: str | None, eps: float | None, warnings: list[str]) -> Config:
    """--problem NAME (the registered definition; a different problem resets the defaults) and --eps E."""
    if problem_name:
        problem = _problem(problem_name, None, "--problem", warnings)
        if problem.name != c.problem.name:
            c = replace(c, problem=problem, params={}, bounds={}, eps=float(problem.default_eps or c.eps), mode=problem.default_mode)
        else:
            c = replace(c, problem=problem)
    if eps is not None:
        c = replace(c, eps=float(eps))
    return replace(c, text=config_text(c) if (problem_name or eps is not None) else c.text)

def configurations(
    reader: BagReader,
    chosen: Mapping[str, str | None],
    by_role: Mapping[str, list[Record]],
    statuses: Sequence[tuple[int, Any]],
    final: Sequence[tuple[int, Any]],
    problem: str | None,
    eps: float | None,
    warnings: list[str],
) -> tuple[list[Config], str]:
    """The configurations in time order (config topic, else MCAP metadata, else --problem) and where they came from."""
    path, start = reader.path, reader.start_ns
    configs: list[Config] = []
    for r in by_role.get("config", []):
        where = f"{r.topic} message at {(r.time_ns - start) / 1e9:.3f} s"
        configs.append(config_from_json(reader.decode(r).data, r.time_ns, where, warnings))
    source = f"{chosen['config']} ({len(configs)} message{'s' if len(configs) != 1 else ''})" if configs else ""
    if not configs:
        configs = configs_from_metadata(reader.metadata, statuses, start, str(path), warnings)
        source = f"MCAP metadata rc_verifier.problem ({len(configs)} records)" if configs else ""
    if not configs:
        if not problem:
            raise ReplayError(
                f"{path}: no configuration: no messages on {chosen['config'] or DEFAULT_TOPICS['config']} and no "
                "rc_verifier.problem metadata; give --problem NAME (and --eps E)"
            )
        base = _problem(problem, None, "--problem", warnings)
        c = Config(base, float(eps if eps is not None else base.default_eps or 0.0), base.default_mode, 2e7, {}, {}, start,
                   "command line", None, bool(final and any(int(s.run_id) == 1 for _, s in final)))
        if not (c.eps > 0):
            raise ReplayError(f"problem {base.name!r} has no default ε: give --eps")
        configs = [replace(c, text=config_text(c))]
        source = "command line (--problem)"
    elif problem or eps is not None:
        configs = [_override(c, problem, eps, warnings) for c in configs]
        flags = [f"--problem {problem}" if problem else "", f"--eps {eps:g}" if eps is not None else ""]
        source += " with " + " ".join(x for x in flags if x)
    # the first one applies from the start of the bag (a latched configuration may arrive a little late)
    return [replace(configs[0], time_ns=min(configs[0].time_ns, start - 1)), *configs[1:]], source

