"""Ready a long-lived process (the node's worker) for a problem before its first input arrives.

Why: a gain update of lane-keeping spends ≈2 ms in the search once the compiled kernel is loaded,
but a fresh process integrates small runs on numpy (auto never loads a kernel for a run that small,
≈40 ms more) and builds per-dynamics helpers (samplers of |∂f/∂x|, sample points, lambdified
right-hand sides, ≈10 ms) on the first run. None of that depends on the gains, so it is done once
here. Nothing here decides anything: the bounds of a run are still computed per run, from its own
parameters (they are the proof), so a warm-up can change only how long a run takes.
"""

from __future__ import annotations

import threading

from . import compiled
from .dynamics import SymbolicDynamics
from .lipschitz import prepare_bounds
from .problem import Problem


def warm_up(
    problem: Problem, *, eps: float | None = None, mode: str | None = None, compile: bool = True, background: bool = False
) -> None:
    """Load (or, with ``compile``, build: 5–20 s once per machine) the kernels and the prepared bounds of ``problem``.

    ``eps``/``mode`` are those of the runs to come (default: the problem's). ``compile=False`` loads
    only kernels whose machine code is in the disk cache. ``background=True`` does it in a daemon
    thread and returns at once (runs meanwhile take the numpy path, with the same verdicts).
    Never raises: a problem that cannot be prepared is reported by its run, not by its warm-up.
    """
    if background:
        threading.Thread(target=_warm_up, args=(problem, eps, mode, compile), name="rc_verifier-warm-up", daemon=True).start()
        return
    _warm_up(problem, eps, mode, compile)


def _warm_up(problem: Problem, eps: float | None, mode: str | None, compile: bool) -> None:
    try:
        dyn = problem.dynamics
        if isinstance(dyn, SymbolicDynamics):
            dyn._compiled()  # the numpy right-hand side (the cross-check and the rate probe use it)
            prepare_bounds(problem)
            if compiled.kernel_choice() != "numpy" and compiled.available():
                wanted = [compiled.spec_code(problem.spec), None]
                if compile or all(compiled.is_cached(compiled.source_key(compiled.kernel_source(dyn, c) or "")) for c in wanted):
                    compiled.preload(dyn, problem.spec)
                # reach's compiled step (one per machine, any problem; loading it costs ~1 s with numba's import, so
                # only where auto will get to reach: past the cheap uniform search's 4 states) and, when compiling is
                # allowed, the adaptive search's (x, S) kernel (per dynamics and spec; 3-8 s to compile): auto's runs
                # then use them from their first step, not after a numpy start
                from .adaptive.sensitivity import preload as preload_adaptive
                from .auto import FIRST_UNIFORM_MAX_STATES
                from .reach import stepjit

                if compile or problem.n > FIRST_UNIFORM_MAX_STATES:
                    stepjit.preload(compile=compile)
                if compile:
                    preload_adaptive(problem)
        from .verify import prepare

        for bound in ("paper", "lognorm") if isinstance(dyn, SymbolicDynamics) else ("paper",):
            prepare(problem, eps, mode, bound=bound)
        import scipy.integrate  # noqa: F401  (the witness and the cross-check solve with it)
    except Exception:  # an optimisation only: the run itself reports what is wrong with the problem
        return
