"""The numpy integrator: stage buffers reused through ``out=``, hook and no-hook paths the same bits."""

from __future__ import annotations

import numpy as np

from rc_verifier.core import integrate
from rc_verifier.core.dynamics import BlackBoxDynamics, SymbolicRHS
from rc_verifier.core.registry import get_problem


def test_rhs_writes_into_out() -> None:
    p = get_problem("paper-3")
    f = p.dynamics.batch(p.params)
    assert isinstance(f, SymbolicRHS)
    x = np.array([[0.0, 1.0], [0.5, 0.2], [0.1, 0.3]])
    u = np.array([[0.0, 0.01], [0.001, -0.001]])
    buf = np.full((3, 2), np.nan)
    got = f(x, u, out=buf)
    assert got is buf
    np.testing.assert_array_equal(buf, f(x, u))
    np.testing.assert_allclose(buf[0], (1.0 + u[0]) * np.cos(x[2]), rtol=1e-15)


def test_hook_and_no_hook_same_bits() -> None:
    """Both numpy paths (block-wise without a hook, step-wise with one) give identical results."""
    p = get_problem("lane-keeping")
    f = p.dynamics.batch(p.params)
    rng = np.random.default_rng(3)
    x0 = rng.normal(size=(p.n, 1000)) * 0.1
    u = rng.uniform(-0.3, 0.3, size=(p.m, 1000))
    a = integrate.integrate_segments(f, x0, u, p.dt, 17, 2.0, np.array([1.0, 0.5]), kernel="numpy")
    states = []
    b = integrate.integrate_segments(f, x0, u, p.dt, 17, 2.0, np.array([1.0, 0.5]), lambda x, t: states.append(x), kernel="numpy")
    for name in ("x_end", "err_end", "err_max", "lo", "hi"):
        assert np.array_equal(getattr(a, name), getattr(b, name)), name
    assert len(states) == 17 and np.array_equal(states[-1], a.x_end)
    assert np.all(a.lo <= np.min(states, axis=(0, 2))) and np.all(a.hi >= np.max(states, axis=(0, 2)))


def test_black_box_without_out() -> None:
    """A right-hand side that does not take out= still integrates (fresh arrays per stage)."""
    dyn = BlackBoxDynamics(lambda x, u, _p: np.vstack([x[1], -x[0]]), 1.0, 0.0, [1.0, 1.0])
    f = dyn.batch({})
    res = integrate.integrate_segments(f, np.array([[1.0], [0.0]]), np.zeros((0, 1)), np.pi / 2, 64, 1.0, np.ones(2))
    np.testing.assert_allclose(res.x_end[:, 0], [0.0, -1.0], atol=1e-9)  # a quarter turn of the harmonic oscillator
    assert 0 < res.err_end[0] < 1e-8  # the embedded estimate, propagated with e^{h}


def test_thread_chooser_times_each_variant_after_a_warm_up_call() -> None:
    """The first call of a variant (thread start-up) is not timed; then the faster variant is kept,
    per batch size class (parallel may pay on one size and not on another)."""
    from rc_verifier.core.integrate import _ThreadChooser

    chooser = _ThreadChooser()
    rates = {(3000, False): 1.0e7, (3000, True): 3.0e7, (12000, False): 2.0e7, (12000, True): 1.5e7}
    picks: dict[int, list[bool]] = {3000: [], 12000: []}
    for _ in range(10):
        for columns in (3000, 12000):
            parallel = chooser.parallel(columns)
            picks[columns].append(parallel)
            first = chooser.seen.get((chooser.size_class(columns), parallel), 0) == 0
            # the first call of each variant is slow (as a cold thread pool is): it must not count
            chooser.record(columns, parallel, 1.0 if first else rates[(columns, parallel)])
    for columns in (3000, 12000):
        assert picks[columns][:6] == [False] * 3 + [True] * 3
    assert all(picks[3000][6:]) and not any(picks[12000][6:])
    assert chooser.rate[(chooser.size_class(3000), True)] == 3.0e7
    probes = [chooser.parallel(12000) for _ in range(_ThreadChooser.PROBE_EVERY)]
    assert probes.count(True) == 1  # the slower variant is re-tried once every PROBE_EVERY batches
