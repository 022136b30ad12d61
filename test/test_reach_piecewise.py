"""reach's bounds of Min/Max/Abs trees of affine pieces (core/reach/piecewise.py): a box spec takes them and they
are exact there (the minimising point of the zonotope gives the same value), every tree's bounds hold at every
sampled point, and only time-free trees of affine pieces are compiled."""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest
import sympy

from rc_verifier.core.reach import piecewise as pw
from rc_verifier.core.reach import specbound as sb
from rc_verifier.core.reach.zonotope import Zonotope
from rc_verifier.core.spec import TIME, Atom, Predicate, Spec, predicate_from_config

X, Y = sympy.symbols("x y")
STATES = [X, Y]


def _box_predicate(kind: str) -> Predicate:
    cfg = {kind: {"coords": ["x", "y"], "center": [0.25, -0.5], "half_width": [0.7, 1.3]}}
    return predicate_from_config(cfg, {"x": X, "y": Y}, "spec")


def _samples(z: Zonotope, rng: np.random.Generator, count: int = 3000) -> np.ndarray:
    p = z.g.shape[1]
    beta = np.hstack([rng.uniform(-1, 1, (p, count)), rng.choice([-1.0, 1.0], (p, count))])
    return z.c[:, None] + z.g @ beta


def _random_zonotope(rng: np.random.Generator) -> Zonotope:
    p = int(rng.integers(1, 12))
    return Zonotope(rng.normal(size=2) * 0.8, rng.normal(size=(2, p)) * rng.uniform(0.05, 0.6))


def test_which_predicates_compile() -> None:
    inside = pw.compile_piecewise(_box_predicate("inside_box").expr, STATES)
    outside = pw.compile_piecewise(_box_predicate("outside_box").expr, STATES)
    assert inside is not None and inside.exact_lo  # min of r_i − |x_i − c_i|
    assert outside is not None and not outside.exact_lo  # a max: valid, not exact
    assert pw.compile_piecewise(sympy.Abs(X) + sympy.Abs(Y), STATES) is not None
    assert not pw.compile_piecewise(sympy.Abs(X) + sympy.Abs(Y), STATES).exact_lo  # type: ignore[union-attr]
    for expr in (X**2 - 1, sympy.Abs(X) - TIME, sympy.Min(sympy.sin(X), Y), sympy.Abs(X * Y)):
        assert pw.compile_piecewise(expr, STATES) is None, expr
    spec = Spec(Atom("always", _box_predicate("inside_box")))
    assert sb.compile_spec(spec, STATES)[0].pieces is not None


@pytest.mark.parametrize("seed", range(3))
def test_box_bound_is_exact_and_sound(seed: int) -> None:
    """The inside-box bound equals min_i (r_i − max over z of |x_i − c_i|) from z's bounding box (the zonotope
    attains every coordinate's extremes), to 1e-12, and lies below h at every sample; raising it by 1e-9 would fail."""
    rng = np.random.default_rng(seed)
    pred = _box_predicate("inside_box")
    pb = sb.compile_spec(Spec(Atom("always", pred)), STATES)[0]
    general = dataclasses.replace(pb, pieces=None)
    h = pred.compile(STATES)
    centre, half = np.array([0.25, -0.5]), np.array([0.7, 1.3])
    for _ in range(150):
        z = _random_zonotope(rng)
        zlo, zhi = z.box()
        big = np.full(2, 1e9)
        bound = sb.lower_bound(pb, z, -big, big, 0.0, 0.1)
        exact = float(np.min(half - np.maximum(np.abs(zhi - centre), np.abs(zlo - centre))))
        assert abs(bound - exact) <= 1e-12 * (1 + abs(exact))
        pts = _samples(z, rng)
        assert bound <= float(h(pts, 0.0).min())
        # at least as tight as the centred form / natural extension it replaces
        assert bound >= sb.lower_bound(general, z, -big, big, 0.0, 0.1) - 1e-12


def _random_tree(rng: np.random.Generator, depth: int = 0) -> sympy.Expr:
    if depth >= 3 or rng.random() < 0.3:
        a, b, c = (sympy.Float(round(float(v), 3)) for v in rng.normal(size=3))
        return a * X + b * Y + c
    kind = int(rng.integers(0, 5))
    kids = [_random_tree(rng, depth + 1) for _ in range(2)]
    if kind == 0:
        return sympy.Abs(kids[0])
    if kind == 1:
        return sympy.Min(*kids)
    if kind == 2:
        return sympy.Max(*kids)
    if kind == 3:
        return kids[0] + kids[1]
    return sympy.Float(round(float(rng.normal()), 3)) * kids[0]


@pytest.mark.parametrize("seed", range(3))
def test_random_trees_are_sound(seed: int) -> None:
    """[lower, upper] holds every sampled value of random Min/Max/Abs/sum/scale trees over random zonotopes cut by
    a box; where a tree claims an exact lower bound (so lower_bound skips its centred form), the centred form is
    never tighter."""
    rng = np.random.default_rng(100 + seed)
    claimed = 0
    for _ in range(30):
        expr = _random_tree(rng)
        pb = sb.compile_spec(Spec(Atom("always", Predicate(expr, "h"))), STATES)[0]
        node = pb.pieces
        if node is None:  # affine (the affine fast path), or folded by sympy into something else
            continue
        general = dataclasses.replace(pb, pieces=None)
        fn = sympy.lambdify([X, Y], expr, "numpy")
        for _ in range(5):
            z = _random_zonotope(rng)
            zlo, zhi = z.box()
            cut = rng.random() < 0.4
            blo = zlo + (0.3 * rng.random(2) * (zhi - zlo) if cut else 0.0)
            bhi = zhi - (0.3 * rng.random(2) * (zhi - zlo) if cut else 0.0)
            low, high = pw.bounds(node, z, blo, bhi)
            pts = _samples(z, rng)
            pts = pts[:, np.all((pts >= blo[:, None]) & (pts <= bhi[:, None]), axis=0)]
            if pts.shape[1] == 0:
                continue
            vals = np.broadcast_to(np.asarray(fn(pts[0], pts[1]), dtype=float), (pts.shape[1],))
            assert low <= vals.min() and high >= vals.max(), expr
            bound = sb.lower_bound(pb, z, blo, bhi, 0.0, 0.1)
            assert bound <= vals.min(), expr
            if node.exact_lo:
                claimed += 1
                assert bound >= sb.lower_bound(general, z, blo, bhi, 0.0, 0.1) - 1e-12 * (1 + abs(bound)), expr
    assert claimed > 0
