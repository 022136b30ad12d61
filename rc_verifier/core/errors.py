"""Exceptions of the engine: each names the field and the problem, never a traceback."""


class RCVerifierError(ValueError):
    """Base class: bad input that a user can fix."""


class ProblemError(RCVerifierError):
    """A problem definition is inconsistent (boxes, names, dynamics, spec)."""


class InputError(RCVerifierError):
    """A run's inputs (ε, dispersions, parameters, bounds) are invalid."""


class UnknownProblemError(RCVerifierError):
    """A problem name is not registered."""


class NumericalError(RCVerifierError):
    """The dynamics blow up or the integration fails: the problem, not the engine, needs a change."""


class Cancelled(Exception):
    """A run was cancelled through its cancel hook (newer input arrived)."""
