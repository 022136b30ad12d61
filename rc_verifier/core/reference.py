"""Reference re-simulation of a chain: a witness is only called genuine if this confirms it.

scipy's DOP853 at tight tolerance integrates the chain's own initial state and input
sequence (no grid jumps) and the spec is evaluated on a dense sampling of the result.
For ``eventually`` atoms the sampled max may miss the true max between samples, so their
value is raised by the time-sampling bound before the sign is judged; ``always`` atoms
are sampled minima, which can only be above the true minimum, so g < 0 stays sound.
"""

from __future__ import annotations

from collections.abc import Sequence

import numpy as np

# at import, with the engine: the first run of a process would otherwise pay it (≈0.4 s, most of what scipy.optimize
# paid here before the transformation search stopped using it); the CLI imports the engine only for a run
# (imported lazily, 2026-12-18: plain reach runs were 0.2-0.4 s faster, but the uniform search's error cross-check
# needs it on every run, so a fresh process's first verify() took 0.43-0.51 s against issue 16's 0.2 s: reverted)
from scipy.integrate import solve_ivp

from .dynamics import BatchRHS
from .errors import NumericalError
from .result import Witness
from .spec import PredicateFn, Spec

RTOL = 1e-11
ATOL = 1e-12
SAMPLES_PER_SEGMENT = 400
#: integration error allowance of the reference itself, added against a genuine verdict
TOLERANCE = 1e-7


def simulate(
    f: BatchRHS,
    x0: np.ndarray,
    inputs: Sequence[np.ndarray],
    dt: float,
    n_inputs: int,
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """(times, states (T, n), inputs (T, m)) of the continuous trajectory, segment by segment."""
    times, states, applied = [np.array([0.0])], [np.asarray(x0, dtype=float)[None, :]], []
    x = np.asarray(x0, dtype=float)
    first_u = np.asarray(inputs[0], dtype=float) if len(inputs) else np.zeros(n_inputs)
    applied.append(first_u[None, :])
    for k, u in enumerate(inputs):
        u = np.asarray(u, dtype=float)

        def rhs(_t: float, y: np.ndarray, u: np.ndarray = u) -> np.ndarray:
            return f(y[:, None], u[:, None])[:, 0]

        # linspace between the span's own ends: k·dt + linspace(0, dt) can land 1 ulp past (k+1)·dt,
        # which solve_ivp refuses (dt = 0.3, K = 6 did); the clip guards any other rounding
        t0, t1 = k * dt, (k + 1) * dt
        t_eval = np.clip(np.linspace(t0, t1, SAMPLES_PER_SEGMENT + 1)[1:], t0, t1)
        sol = solve_ivp(rhs, (t0, t1), x, method="DOP853", rtol=RTOL, atol=ATOL, t_eval=t_eval)
        if not sol.success:
            raise NumericalError(f"reference integration failed on segment {k}: {sol.message}")
        times.append(sol.t)
        states.append(sol.y.T)
        applied.append(np.repeat(u[None, :], sol.t.size, axis=0))
        x = sol.y[:, -1]
    return np.concatenate(times), np.concatenate(states), np.concatenate(applied)


def segment_ends(f: BatchRHS, starts: np.ndarray, inputs: np.ndarray, dt: float) -> np.ndarray:
    """The exact flow over one segment from each column of ``starts`` (n, K) under ``inputs`` (m, K), in one solve.

    The K segments are stacked into one ODE of dimension n·K (f is vectorised over columns), so one
    DOP853 call replaces K; its error norm is the RMS over all components, so the tolerances are
    divided by √K to keep each component as accurate as a separate solve.
    """
    n, count = starts.shape
    u = np.asarray(inputs, dtype=float).reshape(-1, count)
    scale = 1.0 / np.sqrt(max(count, 1))

    def rhs(_t: float, y: np.ndarray) -> np.ndarray:
        return np.asarray(f(y.reshape(n, count), u), dtype=float).reshape(-1)

    sol = solve_ivp(rhs, (0.0, dt), np.asarray(starts, dtype=float).reshape(-1), method="DOP853", rtol=RTOL * scale, atol=ATOL * scale)
    if not sol.success:
        raise NumericalError(f"reference integration failed: {sol.message}")
    return sol.y[:, -1].reshape(n, count)


def evaluate(
    spec: Spec, predicates: list[PredicateFn], times: np.ndarray, states: np.ndarray, time_rates: Sequence[float]
) -> tuple[float, float]:
    """(g sampled, g upper bound) of one dense trajectory."""
    spacing = float(np.max(np.diff(times))) if times.size > 1 else 0.0
    sampled, upper = [], []
    x = states.T
    for k, atom in enumerate(spec.atoms):
        values = predicates[k](x, times)  # type: ignore[arg-type]  # time broadcasts per column
        if atom.kind == "always":
            v = float(values.min())
            sampled.append(v)
            upper.append(v)
        elif atom.kind == "eventually":
            v = float(values.max())
            sampled.append(v)
            upper.append(v + time_rates[k] * spacing / 2)
        else:
            v = float(values[-1])
            sampled.append(v)
            upper.append(v)
    g = float(spec.combine(np.array(sampled)[:, None])[0])
    g_up = float(spec.combine(np.array(upper)[:, None])[0])
    return g, g_up


def witness(
    spec: Spec,
    predicates: list[PredicateFn],
    f: BatchRHS,
    state_names: Sequence[str],
    input_names: Sequence[str],
    x0: np.ndarray,
    inputs: Sequence[np.ndarray],
    dt: float,
    time_rates: Sequence[float],
) -> Witness:
    """Re-simulate and judge a chain: genuine iff the upper bound of g is below -TOLERANCE."""
    times, states, applied = simulate(f, x0, inputs, dt, len(input_names))
    g, g_up = evaluate(spec, predicates, times, states, time_rates)
    seq = np.array([np.asarray(u, dtype=float) for u in inputs]).reshape(len(inputs), len(input_names))
    return Witness(
        state_names=list(state_names),
        input_names=list(input_names),
        times=times,
        states=states,
        inputs=applied,
        g=g,
        genuine=bool(g_up + TOLERANCE < 0),
        initial_state=np.asarray(x0, dtype=float),
        input_sequence=seq,
    )
