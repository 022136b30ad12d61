"""Adaptive refinement with per-cell sensitivities and local bounds: split only where the bound is too coarse.

A *cell* is a box C_x × U_0 × … × U_{K−1} of initial states and piecewise-constant inputs, with
centre (x̂₀, û) and half-widths h = (h_x, h_u) ∈ R^P, P = n + K·m. Its centre trajectory x̂ is
simulated together with its sensitivity S(t) = ∂x(t)/∂(x₀, u) (Ṡ = J_x(x̂) S + J_u(x̂) on the
active segment's columns). A true trajectory y of the cell differs from x̂ by the linear part
ℓ = S δ (|ℓ| ≤ |S| h componentwise, exact for linear systems) plus a remainder e = y − x̂ − ℓ with

    ė = J̄_x e + (J̄_x − J_x(x̂)) ℓ + (J̄_u − J_u(x̂)) δu,

J̄ mean-value Jacobians, bounded in a metric ‖R ·‖₂ with local constants per cell and segment.
A cell is certified when the lower bound of g over it is ≥ 0; the rest is split, or found to hold
a falsifier (docs/adaptive.md).

The package, one concept per module:

* ``cells``: the cells (struct of arrays) and their split in three;
* ``sensitivity``: the centre trajectories with their sensitivities, and plain trajectories;
* ``enclosure``: interval enclosures of f and its derivatives over boxes, point Jacobians;
* ``atoms``: the spec's atoms and their constants over the outer box;
* ``bounds``: the local bound of g over each cell (tube, local μ, remainder);
* ``limits``: the time limit, budget and cancel callback, and the exceptions that stop a run;
* ``search``: the refinement loop and :func:`verify_adaptive` (restarts over larger outer boxes);
* ``report``: coverage and the result.
"""

from __future__ import annotations

from .bounds import Bounds, LocalBound
from .cells import Cells
from .enclosure import DOMAIN_ISOLATE
from .limits import OuterBoxLeft, OuterDomainError
from .report import Coverage
from .search import BATCH, DIVE, MAX_OPEN, AdaptiveSearch, pad_box, verify_adaptive, widen
from .sensitivity import MAX_STEPS, SegmentAccumulator, Simulator

__all__ = [
    "BATCH",
    "DIVE",
    "DOMAIN_ISOLATE",
    "MAX_OPEN",
    "MAX_STEPS",
    "AdaptiveSearch",
    "Bounds",
    "Cells",
    "Coverage",
    "LocalBound",
    "OuterBoxLeft",
    "OuterDomainError",
    "SegmentAccumulator",
    "Simulator",
    "pad_box",
    "verify_adaptive",
    "widen",
]
