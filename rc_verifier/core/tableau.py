"""The Dormand–Prince 5(4) Butcher tableau: the one copy, read by the numpy integrator and the kernel generator.

Its own module so that ``integrate`` (which runs the scheme) and ``compiled`` (which prints it into
generated code) both import it without importing each other. The coefficients are written exactly
as both paths have always computed them (Python float division), so the bits do not change.
"""

from __future__ import annotations

#: stage coefficients a_ij (row i lists j < i)
A: tuple[tuple[float, ...], ...] = (
    (),
    (1 / 5,),
    (3 / 40, 9 / 40),
    (44 / 45, -56 / 15, 32 / 9),
    (19372 / 6561, -25360 / 2187, 64448 / 6561, -212 / 729),
    (9017 / 3168, -355 / 33, 46732 / 5247, 49 / 176, -5103 / 18656),
)
#: 5th-order weights (the solution kept)
B: tuple[float, ...] = (35 / 384, 0.0, 500 / 1113, 125 / 192, -2187 / 6784, 11 / 84)
#: 5th minus 4th-order weights (the embedded error estimate; the 7th stage is f at the new state, FSAL)
E: tuple[float, ...] = (71 / 57600, 0.0, -71 / 16695, 71 / 1920, -17253 / 339200, 22 / 525, -1 / 40)
