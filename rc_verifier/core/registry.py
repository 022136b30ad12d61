"""Named problems: the built-ins shipped as problem files, and installed entry points.

Nothing received at run time is imported: a name is looked up here, or refused.
Third-party packages add problems through the ``rc_verifier.problems`` entry-point group
(an object that is a Problem, a problem mapping, or a callable returning one).
"""

from __future__ import annotations

from functools import lru_cache
from importlib import metadata, resources

from .errors import UnknownProblemError
from .problem import Problem
from .problem_file import load_yaml_text, problem_from_config

ENTRY_POINT_GROUP = "rc_verifier.problems"


@lru_cache(maxsize=1)
def _builtin_configs() -> dict[str, dict]:
    out: dict[str, dict] = {}
    for entry in sorted(resources.files("rc_verifier.core.problems").iterdir(), key=lambda e: e.name):
        if entry.name.endswith(".yaml"):
            cfg = load_yaml_text(entry.read_text(encoding="utf-8"), f"built-in {entry.name}")
            out[cfg["name"]] = cfg
    return out


def _entry_points() -> dict[str, metadata.EntryPoint]:
    return {ep.name: ep for ep in metadata.entry_points(group=ENTRY_POINT_GROUP)}


def list_problems() -> list[tuple[str, str]]:
    """(name, one-line description) of every registered problem."""
    rows = [(name, " ".join(str(cfg.get("description", "")).split())) for name, cfg in _builtin_configs().items()]
    rows += [(name, f"entry point {ep.value}") for name, ep in _entry_points().items() if name not in _builtin_configs()]
    return rows


def problem_names() -> list[str]:
    return [name for name, _ in list_problems()]


@lru_cache(maxsize=32)
def _load(name: str) -> Problem:
    configs = _builtin_configs()
    if name in configs:
        return problem_from_config(configs[name], f"built-in {name}")
    eps = _entry_points()
    if name in eps:
        obj = eps[name].load()
        if callable(obj) and not isinstance(obj, Problem):
            obj = obj()
        if isinstance(obj, dict):
            obj = problem_from_config(obj, f"entry point {name}")
        if not isinstance(obj, Problem):
            raise UnknownProblemError(f"entry point {name!r} does not provide a Problem")
        return obj
    raise UnknownProblemError(f"unknown problem {name!r}; registered: {', '.join(problem_names())}")


def get_problem(name: str) -> Problem:
    """The registered problem ``name`` (a fresh copy of its parameters each call)."""
    if not isinstance(name, str) or not name:
        raise UnknownProblemError(f"a problem name must be a non-empty string, got {name!r}")
    base = _load(name)
    return base.with_params({})
