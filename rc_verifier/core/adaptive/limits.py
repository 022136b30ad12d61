"""What one adaptive run may spend (time, a budget of segments, a cancel callback), and why it stops early."""

from __future__ import annotations

import time
from collections.abc import Callable

from ..errors import Cancelled, InputError
from ..problem import Box


class TimeUp(Exception):
    """The time limit passed inside a long loop: the run stops and reports what it has."""


class OverBudget(Exception):
    """The set-up alone (the first cell's K segments) does not fit the budget."""

    def __init__(self, message: str, segments: int) -> None:
        super().__init__(message)
        self.segments = segments


class OuterDomainError(InputError):
    """f leaves its domain over the outer box (X widened) though not over X: a smaller widening may do."""


class OuterBoxLeft(Exception):
    """A tube that would be proven leaves the box of the global constants: restart over a larger one."""

    def __init__(self, box: Box, segments: int = 0) -> None:
        super().__init__("tube left the outer box")
        self.box = box
        self.segments = segments  # spent before the restart: they count against the budget


class Allowance:
    """The wall-clock deadline, the budget and the cancel callback of one run, and the segments it has spent.

    Shared by the simulation, the local bound and the search loop, so each can stop within one step.
    """

    def __init__(self, time_limit: float | None, budget: float, cancel: Callable[[], bool] | None) -> None:
        #: wall-clock deadline of the whole search, set-up included
        self.deadline = None if time_limit is None else time.perf_counter() + time_limit
        self.budget = budget
        self.cancel = cancel
        self.segments = 0

    def tick(self) -> None:
        """Stop the run (raise TimeUp) once the time limit has passed: called inside every long loop."""
        if self.deadline is not None and time.perf_counter() > self.deadline:
            raise TimeUp()

    def check_cancel(self) -> None:
        if self.cancel is not None and self.cancel():
            raise Cancelled("cancelled")

    def time_passed(self) -> bool:
        return self.deadline is not None and time.perf_counter() > self.deadline
