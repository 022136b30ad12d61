"""The node's run configuration over a bag: from ``~/config`` messages, else MCAP metadata, else the command line.

A configuration names the problem the node ran; its recorded definition wins over the registered
one when they differ (the bag says what the node verified).
"""

from __future__ import annotations

import json
import warnings as _warnings
from collections.abc import Mapping, Sequence
from dataclasses import replace
from typing import Any

from rc_verifier.bagio import BagReader, Record
from rc_verifier.core.errors import RCVerifierError
from rc_verifier.core.problem import Problem
from rc_verifier.runconfig import DEFAULT_BUDGET, METHOD_CHOICES, MODE_CHOICES, SEARCH_CHOICES, ProblemLookup, RunConfig, method_of_mode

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


def _lookup(where: str, warnings: list[str]) -> ProblemLookup:
    """The replay's problem lookup for ``RunConfig.from_json`` (:func:`_problem`, its warnings naming ``where``)."""
    return lambda name, problem_config: _problem(name, problem_config, where, warnings)


def config_from_json(text: str, time_ns: int, where: str, warnings: list[str]) -> Config:
    """A ~/config message as a Config: read by ``RunConfig.from_json`` (the one reader), provenance beside it."""
    try:
        run, provenance = RunConfig.from_json(text, _lookup(where, warnings))
    except ReplayError:
        raise
    except RCVerifierError as exc:
        raise ReplayError(f"{where}: {exc}") from None
    return Config(run, time_ns, "config topic", provenance["next_run_id"], provenance["starts_run"], text)


def config_text(c: Config) -> str:
    """Deprecated: the ~/config JSON of a Config; use ``Config.json()`` (``RunConfig.to_json`` writes it)."""
    _warnings.warn("rc_verifier.replay.config_text is deprecated; use Config.json()", DeprecationWarning, stacklevel=2)
    return c.json()


def configs_from_metadata(metadata: Sequence[tuple[str, dict[str, str]]], statuses: Sequence[tuple[int, Any]], start_ns: int,
                          where: str, warnings: list[str]) -> list[Config]:
    """Configurations from the node log's ``rc_verifier.problem`` metadata records (no timestamps of their own).

    The first applies from the start; a later one from its first run's first status (``next_run_id``).
    Their params/bounds are the node's effective values at that moment, taken as the defaults: exact
    when the messages that follow name every parameter and input (as the node's logs before ~/config).
    A record (``RunConfig.metadata``'s shape) is read as the ~/config JSON it stands for, by the one reader.
    """
    out: list[Config] = []
    records = [m for name, m in metadata if name == "rc_verifier.problem"]
    for i, meta in enumerate(records):
        here = f"{where} (metadata rc_verifier.problem #{i + 1})"
        try:
            params = json.loads(meta.get("params", "{}"))
            record: dict[str, Any] = {
                "schema_version": 2 if "method" in meta else 1,
                "problem": meta["problem"],
                "problem_config": json.loads(meta.get("config", "null")),
                "eps": float(meta["eps"]),
                "budget": float(meta.get("budget", repr(DEFAULT_BUDGET))),
                "controller": {"names": list(params), "values": list(params.values())},
                "disturbance": {
                    "names": json.loads(meta.get("input_names", "[]")),
                    "lower": json.loads(meta.get("input_lower", "[]")),
                    "upper": json.loads(meta.get("input_upper", "[]")),
                },
            }
            for key in ("method", "search", "mode"):
                if key in meta:
                    record[key] = meta[key]
            nxt = int(meta.get("next_run_id", "1"))
            run, _ = RunConfig.from_json(json.dumps(record), _lookup(here, warnings))
        except ReplayError:
            raise
        except RCVerifierError as exc:
            raise ReplayError(f"{here}: {exc}") from None
        except (ValueError, KeyError, TypeError, AttributeError) as exc:
            raise ReplayError(f"{here} does not parse: {type(exc).__name__}: {exc}") from None
        if i == 0:
            when = start_ns
        else:
            when_list = [t for t, s in statuses if int(s.run_id) == nxt]
            if not when_list:
                warnings.append(f"metadata rc_verifier.problem #{i + 1} (runs from {nxt}) has no status to place it in time; ignored")
                continue
            when = min(when_list) - 1
        out.append(Config(run, when, "MCAP metadata rc_verifier.problem", nxt, True))
    return out


def recorded_method(final: Sequence[tuple[int, Any]]) -> tuple[str, str]:
    """(method, search) the bag's first final status names ('' '' if none does: then auto, the node's default).

    Why: a bag without a configuration still says, in each status, the method that ran (older ones only
    the ``mode`` word); a recorded run is replayed with its recorded method, not with today's default.
    """
    for _, s in final:
        method, mode = str(getattr(s, "method", "") or ""), str(getattr(s, "mode", "") or "")
        if method in METHOD_CHOICES:
            return method, (mode if method == "uniform" and mode in SEARCH_CHOICES else "")
        if not method and mode in MODE_CHOICES:
            return method_of_mode(mode)
    return "", ""


def _override(c: Config, problem_name: str | None, eps: float | None, warnings: list[str]) -> Config:
    """--problem NAME (the registered definition; a different problem resets the defaults) and --eps E."""
    from rc_verifier.core.spec_bounds import default_eps

    run = c.run
    if problem_name:
        problem = _problem(problem_name, None, "--problem", warnings)
        if problem.name != run.problem.name:
            run = RunConfig(problem, default_eps(problem)[0], run.method, run.search, budget=run.budget)
        else:
            run = run.replace(problem=problem)
    if eps is not None:
        run = run.replace(eps=float(eps))
    changed = bool(problem_name) or eps is not None
    return replace(c, run=run, text="" if changed else c.text)  # text '': Config.json() writes the new one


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
        from rc_verifier.core.spec_bounds import default_eps

        base = _problem(problem, None, "--problem", warnings)
        method, search = recorded_method(final)
        run = RunConfig(base, float(eps) if eps is not None else default_eps(base)[0], method, search)
        if not (run.eps > 0):
            raise ReplayError(f"--eps must be a number > 0, got {run.eps}")
        configs = [Config(run, start, "command line", None, bool(final and any(int(s.run_id) == 1 for _, s in final)))]
        source = "command line (--problem)"
    elif problem or eps is not None:
        configs = [_override(c, problem, eps, warnings) for c in configs]
        flags = [f"--problem {problem}" if problem else "", f"--eps {eps:g}" if eps is not None else ""]
        source += " with " + " ".join(x for x in flags if x)
    # the first one applies from the start of the bag (a latched configuration may arrive a little late)
    return [replace(configs[0], time_ns=min(configs[0].time_ns, start - 1)), *configs[1:]], source

