"""The engine: problems, the methods that decide them, and what a run returns. Imports nothing from ROS.

``from rc_verifier.core import Uniform, Adaptive, Reach, Auto, Verdict`` — the names are loaded on
first use, so importing one engine module (``rc_verifier.core.errors``) stays cheap. ``verify`` itself
is ``rc_verifier.verify`` (here the name is the module ``rc_verifier.core.verify``).
"""

from __future__ import annotations

from importlib import import_module
from typing import TYPE_CHECKING, Any

#: public name -> the module (under rc_verifier.core) that defines it
_EXPORTS = {
    "Uniform": "methods",
    "Adaptive": "methods",
    "Reach": "methods",
    "Auto": "methods",
    "Method": "methods",
    "METHODS": "methods",
    "DEFAULT_BUDGET": "methods",
    "Verdict": "result",
    "VerificationResult": "result",
    "Certificate": "result",
    "UniformCertificate": "result",
    "AdaptiveCertificate": "result",
    "ReachCertificate": "result",
    "Witness": "result",
    "Margin": "result",
    "SCHEMA_VERSION": "result",
    "Problem": "problem",
    "get_problem": "registry",
    "load_problem_file": "problem_file",
}

__all__ = [
    "DEFAULT_BUDGET", "METHODS", "SCHEMA_VERSION", "Adaptive", "AdaptiveCertificate", "Auto", "Certificate", "Margin",
    "Method", "Problem", "Reach", "ReachCertificate", "Uniform", "UniformCertificate", "Verdict", "VerificationResult",
    "Witness", "get_problem", "load_problem_file",
]

if TYPE_CHECKING:
    from .methods import DEFAULT_BUDGET, METHODS, Adaptive, Auto, Method, Reach, Uniform
    from .problem import Problem
    from .problem_file import load_problem_file
    from .registry import get_problem
    from .result import (
        SCHEMA_VERSION,
        AdaptiveCertificate,
        Certificate,
        Margin,
        ReachCertificate,
        UniformCertificate,
        Verdict,
        VerificationResult,
        Witness,
    )


def __getattr__(name: str) -> Any:
    module = _EXPORTS.get(name)
    if module is None:
        raise AttributeError(f"module 'rc_verifier.core' has no attribute {name!r}")
    value = getattr(import_module(f".{module}", __name__), name)
    globals()[name] = value
    return value


def __dir__() -> list[str]:
    return sorted([*globals(), *_EXPORTS])
