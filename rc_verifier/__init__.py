"""rc_verifier: sampling-based falsification and resolution-complete verification.

The engine lives in :mod:`rc_verifier.core` and imports nothing from ROS; the CLI,
the ROS 2 node and the replay tool are thin shells over it. The API, loaded on first use::

    from rc_verifier import verify, Uniform, get_problem
    result = verify(get_problem("lane-keeping"), 0.2, Uniform(search="grid", bound="auto"))
"""

from __future__ import annotations

from importlib import import_module
from typing import TYPE_CHECKING, Any

__version__ = "0.1.0"

#: public name -> its module
_EXPORTS = {
    "verify": "rc_verifier.core.verify",
    "Uniform": "rc_verifier.core.methods",
    "Adaptive": "rc_verifier.core.methods",
    "Reach": "rc_verifier.core.methods",
    "Auto": "rc_verifier.core.methods",
    "Verdict": "rc_verifier.core.result",
    "VerificationResult": "rc_verifier.core.result",
    "get_problem": "rc_verifier.core.registry",
    "load_problem_file": "rc_verifier.core.problem_file",
}

__all__ = [
    "Adaptive", "Auto", "Reach", "Uniform", "Verdict", "VerificationResult", "__version__", "get_problem",
    "load_problem_file", "verify",
]

if TYPE_CHECKING:
    from .core.methods import Adaptive, Auto, Reach, Uniform
    from .core.problem_file import load_problem_file
    from .core.registry import get_problem
    from .core.result import Verdict, VerificationResult
    from .core.verify import verify


def __getattr__(name: str) -> Any:
    module = _EXPORTS.get(name)
    if module is None:
        raise AttributeError(f"module 'rc_verifier' has no attribute {name!r}")
    value = getattr(import_module(module), name)
    globals()[name] = value
    return value


def __dir__() -> list[str]:
    return sorted([*globals(), *_EXPORTS])
