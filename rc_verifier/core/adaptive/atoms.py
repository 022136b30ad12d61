"""The spec's atoms as the adaptive search uses them: kinds, compiled predicates and their constants over the outer box."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from ..problem import Box, Problem
from ..spec import PredicateFn
from ..spec_bounds import spec_constants


@dataclass(frozen=True)
class Atoms:
    """Per atom of the spec (q of them): constants valid over the outer box, which every proven tube stays in."""

    kinds: list[str]  # always / eventually / final
    predicates: list[PredicateFn]
    lipschitz: np.ndarray  # (q,) L_h (ℓ1 norm of ∇h: dual of the infinity norm)
    coords: list[list[int]]  # the state coordinates each atom reads
    time_rates: np.ndarray  # (q,) sup |∂h/∂time|
    rates: list[float]  # sup |d/dt h(x(t), t)| over the outer box: for reference re-simulation
    sources: list[str]  # where each Lipschitz constant comes from

    @staticmethod
    def over(problem: Problem, outer: Box, state_rates: np.ndarray) -> Atoms:
        """The constants over ``outer`` × [0, D_T], with |f| ≤ ``state_rates`` there."""
        sc = spec_constants(problem, outer, state_rates)
        states = problem.dynamics.states  # type: ignore[attr-defined]
        return Atoms(
            kinds=[a.kind for a in problem.spec.atoms],
            predicates=sc.predicates,
            lipschitz=np.array(sc.lipschitz),
            coords=[a.predicate.coords(states) for a in problem.spec.atoms],
            time_rates=np.array(sc.time_rates),
            rates=list(sc.atom_rates),
            sources=sc.sources,
        )

    def __len__(self) -> int:
        return len(self.kinds)
