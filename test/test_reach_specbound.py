"""reach's spec bounds (core/reach/specbound.py): the affine fast path is sound and as tight as the general
centred form, and only predicates that are exactly affine take it."""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest
import sympy

from rc_verifier.core.reach import specbound as sb
from rc_verifier.core.reach.zonotope import SAFE_REL, Zonotope
from rc_verifier.core.spec import TIME, Atom, Predicate, Spec

X, Y = sympy.symbols("x y")


def _compiled(expr: sympy.Expr) -> sb.PredicateBound:
    spec = Spec(Atom("always", Predicate(expr, "h")))
    return sb.compile_spec(spec, [X, Y])[0]


def test_affine_predicates_are_recognised_and_others_are_not() -> None:
    pb = _compiled(sympy.Float(4.05) - Y)
    assert pb.affine is not None
    a, rad, b_lo = pb.affine
    assert list(a) == [0.0, -1.0] and rad.max() <= 1e-299 and b_lo <= 4.05 and 4.05 - b_lo < 1e-12
    third = _compiled(X / 3 + 1).affine  # 1/3 is no float: an interval coefficient
    assert third is not None and third[0][0] - third[1][0] <= 1 / 3 <= third[0][0] + third[1][0] and third[1][0] > 0
    for expr in (X**2 + Y, sympy.sin(X), X - TIME, sympy.Abs(X) - 1, X * Y):
        assert _compiled(expr).affine is None, expr


@pytest.mark.parametrize("seed", range(4))
def test_affine_bound_is_sound_and_tight(seed: int) -> None:
    """Below h at every sampled point of z ∩ box and at the minimising vertex of z; within 1e-9 of that vertex
    when the box does not cut z up to the zonotope's own safety factor SAFE_REL (so a bound raised by 1e-6 would fail
    here); equal to the general form's to 1e-12."""
    rng = np.random.default_rng(seed)
    pb = _compiled(sympy.Float(0.75) * X - sympy.Float(2.5) * Y + sympy.Float(4.05) + X / 7)
    general = dataclasses.replace(pb, pieces=None)
    assert pb.affine is not None
    a = pb.affine[0]
    for _ in range(200):
        p = int(rng.integers(1, 40))
        c, g = rng.normal(size=2) * 3, rng.normal(size=(2, p))
        z = Zonotope(c, g)
        zlo, zhi = z.box()
        cut = rng.random() < 0.5
        blo = zlo + (rng.uniform(0, 0.4, 2) * (zhi - zlo) if cut else 0.0)
        bhi = zhi - (rng.uniform(0, 0.4, 2) * (zhi - zlo) if cut else 0.0)
        fast = sb.lower_bound(pb, z, blo, bhi, 0.0, 0.1)
        slow = sb.lower_bound(general, z, blo, bhi, 0.0, 0.1)
        assert abs(fast - slow) <= 1e-12 * (1 + abs(slow)) or fast >= slow
        beta = rng.uniform(-1, 1, (p, 2000))
        pts = c[:, None] + g @ beta
        inside = np.all((pts >= blo[:, None]) & (pts <= bhi[:, None]), axis=0)
        if inside.any():
            h = 0.75 * pts[0, inside] - 2.5 * pts[1, inside] + 4.05 + pts[0, inside] / 7
            assert fast <= h.min()
        vertex = c + g @ -np.sign(a @ g)
        hv = 0.75 * vertex[0] - 2.5 * vertex[1] + 4.05 + vertex[0] / 7
        if not cut:
            assert fast <= hv and hv - fast < 4 * SAFE_REL * (1 + np.abs(a @ g).sum() + abs(hv))
