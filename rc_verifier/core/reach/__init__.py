"""Set-based reachability (method ``reach``): zonotope enclosures of every trajectory, segment by
segment, with validated conservative linearisation. The proof is in docs/reach.md."""

from __future__ import annotations

from collections.abc import Callable
from typing import Any

import numpy as np

from ..errors import InputError, NumericalError, RCVerifierError
from ..problem import Problem
from ..result import VerificationResult
from .algorithm import DEFAULTS, verify_reach_impl
from .lift import LiftFailure

__all__ = ["DEFAULTS", "verify_reach"]


def verify_reach(problem: Problem, eps: float, *, time_limit: float | None = None, budget: float | None = None,
                 cancel: Callable[[], bool] | None = None, progress: Callable[[float, int], None] | None = None,
                 **options: Any) -> VerificationResult:
    """Prove g ≥ bound > 0 for every trajectory (VERIFIED) or say why not (INCONCLUSIVE); never FALSIFIED.

    ``time_limit`` (s) and ``budget`` (most enclosure steps, all parts together) stop the run with an
    INCONCLUSIVE that says how far it got; ``cancel()`` true raises Cancelled; ``progress(fraction,
    steps)`` is called about every 0.5 s. Options: see ``DEFAULTS`` (max_step, max_order, max_parts,
    max_halvings, refine, third).
    """
    if not isinstance(problem, Problem):
        raise InputError(f"reach: expected a Problem, got {type(problem).__name__}")
    try:
        return verify_reach_impl(problem, eps, time_limit, budget, cancel, progress, dict(options))
    except RCVerifierError:
        raise
    except (np.linalg.LinAlgError, FloatingPointError, OverflowError, ZeroDivisionError, MemoryError, LiftFailure) as exc:
        raise NumericalError(f"reach: numerical failure on problem {problem.name!r}: {type(exc).__name__}: {exc}") from None
