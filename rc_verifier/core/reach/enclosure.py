"""One validated step of conservative linearisation (Althoff 2008) over [t, t + h].

For z(t) ∈ Z the step returns (i) a box T ⊇ z([t, t+h]) from the Picard–Lindelöf test,
(ii) a zonotope ⊇ z(t + h) and (iii) a zonotope plus box ⊇ z(τ) for every τ ∈ [t, t+h]
(for the spec). docs/reach.md proves each inclusion; no a-posteriori error estimate is used.
"""

from __future__ import annotations

import time
from dataclasses import dataclass

import numpy as np

from ..interval import IntervalDomainError
from . import stepjit
from .linear import linear_flow
from .model import Model, third_order
from .zonotope import U, Zonotope, abs_rowsum, reduce_girard, safe_up

#: test hook: the Lagrange remainder is multiplied by this (1.0; a test halves it to show it is caught)
REMAINDER_SCALE = 1.0
#: test hook: the third-order form's cubic term (1/6) Σ |∂³f| dist³ is multiplied by this (1.0; a test halves it)
THIRD_SCALE = 1.0
#: the box of the remainder's Hessians/Jacobian is cut in SUBDIV_PIECES along its SUBDIV_DIMS widest coordinates
SUBDIV_DIMS = 3
SUBDIV_PIECES = 1
#: generators per dimension of the (reduced) zonotope the second-order remainder is taken over
QUAD_ORDER = 4
#: refinements of the step's box by the time-interval enclosure (each costs one pass of the Hessians)
REFINE = 1


@dataclass
class Step:
    """What one step proves."""

    end: Zonotope  # ⊇ z(t + h)
    apriori_lo: np.ndarray  # T ⊇ z([t, t + h])
    apriori_hi: np.ndarray
    during: Zonotope  # ⊇ z(τ) for τ ∈ [t, t + h] (with `during_box` added)
    remainder: float  # largest Lagrange-remainder radius (for the certificate)
    linear: np.ndarray  # Ê ≈ e^{Ah} (for choosing split directions only)
    growth: tuple[np.ndarray, np.ndarray]  # T − box(Z) per side (a first guess for the next step)


class StepFailure(Exception):
    """This step size cannot be validated (Picard test failed, series too large, domain error)."""


def _mid_rad(lo: np.ndarray, hi: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    mid = 0.5 * (lo + hi)
    rad = safe_up(np.maximum(hi - mid, mid - lo))
    return mid, rad


def _point(fn, z: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    col = z.reshape(-1, 1)
    lo, hi = fn(col, col)
    return lo[:, 0], hi[:, 0]


def apriori(model: Model, blo: np.ndarray, bhi: np.ndarray, h: float, tries: int = 10,
            hint: tuple[np.ndarray, np.ndarray] | None = None) -> tuple[np.ndarray, np.ndarray]:
    """A box T with T = box(Z) + [0, h] F(R) ⊆ R: then every solution from box(Z) stays in T on [0, h].

    ``hint`` (the previous step's growth T − box(Z), per side) is only a first guess of R.
    """
    n = model.n
    width = bhi - blo
    rlo, rhi = blo.copy(), bhi.copy()
    if hint is not None and hint[0].shape == blo.shape:
        rlo = blo - 1.1 * hint[0] - 1e-12 * (1.0 + np.abs(blo))
        rhi = bhi + 1.1 * hint[1] + 1e-12 * (1.0 + np.abs(bhi))
    for k in range(tries):
        flo, fhi = _box(model, rlo, rhi)
        tlo = blo.copy()
        thi = bhi.copy()
        tlo[:n] = np.nextafter(blo[:n] + np.nextafter(h * np.minimum(flo, 0.0), -np.inf), -np.inf)
        thi[:n] = np.nextafter(bhi[:n] + np.nextafter(h * np.maximum(fhi, 0.0), np.inf), np.inf)
        if not (np.all(np.isfinite(tlo)) and np.all(np.isfinite(thi))):
            break
        if np.all(tlo >= rlo) and np.all(thi <= rhi):
            return tlo, thi
        grow = 0.1 * (thi - tlo) + 1e-12 * (1.0 + np.abs(thi) + np.abs(tlo)) + 1e-3 * width * (k > 3)
        rlo = np.minimum(rlo, tlo - grow)
        rhi = np.maximum(rhi, thi + grow)
    raise StepFailure("a-priori enclosure (Picard test) failed")


def subdivided(lo: np.ndarray, hi: np.ndarray, dims: int, pieces: int) -> tuple[np.ndarray, np.ndarray]:
    """Columns of sub-boxes that cover [lo, hi]: the widest ``dims`` coordinates cut in ``pieces`` each.

    An enclosure over every sub-box, hulled, is an enclosure over the box (the union covers it), and a
    much tighter one for long expressions (less dependency), at one vectorised evaluation.
    """
    width = hi - lo
    order = [int(i) for i in np.argsort(-width)[:dims] if width[i] > 0]
    if not order or pieces < 2:
        return lo.reshape(-1, 1), hi.reshape(-1, 1)
    cuts = []
    for i in order:
        edges = lo[i] + width[i] * np.arange(pieces + 1) / pieces
        edges[0], edges[-1] = lo[i], hi[i]
        cuts.append(edges)
    grids = np.meshgrid(*[np.arange(pieces)] * len(order), indexing="ij")
    count = pieces ** len(order)
    clo = np.repeat(lo.reshape(-1, 1), count, axis=1)
    chi = np.repeat(hi.reshape(-1, 1), count, axis=1)
    for edges, i, idx in zip(cuts, order, grids):
        k = idx.reshape(-1)
        clo[i] = edges[k]
        chi[i] = edges[k + 1]
    return clo, chi


def _hull_eval(fn, lo: np.ndarray, hi: np.ndarray, dims: int, pieces: int) -> tuple[np.ndarray, np.ndarray]:
    clo, chi = subdivided(lo, hi, dims, pieces)
    elo, ehi = fn(clo, chi)
    return elo.min(axis=1, keepdims=True), ehi.max(axis=1, keepdims=True)


def _quadratic(model: Model, hlo: np.ndarray, hhi: np.ndarray, zq: Zonotope, zs: np.ndarray, dist: np.ndarray,
               lin_err: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Centre and radius of the remainder f(z) − f(z*) − A(z − z*) for z ∈ zq (second-order form).

    With Hm = mid of the interval Hessians over hull(T, z*) and dH = |[H] − Hm|:
    ½ dᵀ H(ξ) d ∈ ½ dᵀ Hm d ± ½ Σ dH_ab dist_a dist_b, and the quadratic form over the zonotope
    d = d0 + G β is enclosed termwise (β_j² ∈ [0, 1], β_j β_k ∈ [−1, 1]); plus |J(z*) − A|·dist.
    """
    n, big = model.n, model.dim
    i, ia, ib = model.hess_index.T
    # any zonotope ⊇ zq serves (the bound holds for every z in it): a reduced one costs p² per row, not (30 N)²
    zq = reduce_girard(zq, QUAD_ORDER)
    g = zq.g
    if g.shape[1] * g.shape[1] * n > 4_000_000:
        return np.zeros(n), np.full(n, np.inf)
    hm = 0.5 * (hlo + hhi)
    dh = safe_up(np.maximum(hhi - hm, hm - hlo))
    mats = np.zeros((n, big, big))
    mats[i, ia, ib] = hm
    mats[i, ib, ia] = hm
    dmat = np.zeros((n, big, big))
    dmat[i, ia, ib] = dh
    dmat[i, ib, ia] = dh
    d0 = zq.c - zs
    hd0 = mats @ d0  # (n, N)
    qc = 0.5 * (hd0 @ d0)
    lin = np.abs(hd0 @ g).sum(axis=1)  # Σ_j |(Hm d0)·g_j|
    # (n, p, p): G^T Hm_i G, as one 2-D product Gᵀ [Hm_1 G, ..., Hm_n G] (the rounding bound below holds for any
    # summation order of each entry's dot products)
    p = g.shape[1]
    hg = (mats @ g).transpose(1, 0, 2).reshape(big, n * p)
    m = (g.T @ hg).reshape(p, n, p).transpose(1, 0, 2)
    diag = np.einsum("ijj->ij", m)
    off = np.abs(m).sum(axis=(1, 2)) - np.abs(diag).sum(axis=1)
    centre = qc + 0.25 * diag.sum(axis=1)
    radius = 0.25 * np.abs(diag).sum(axis=1) + 0.5 * off + lin
    radius = radius + 0.5 * np.einsum("iab,a,b->i", dmat, dist, dist)
    # rounding: every term above is a sum of products of |d0|, |G| and |Hm| entries
    mag = np.abs(d0) + abs_rowsum(g)
    gamma = 4.0 * (2 * big + g.shape[1] + 10) * U
    radius = radius + gamma * (np.einsum("iab,a,b->i", np.abs(mats), mag, mag) + np.abs(centre))
    return centre, safe_up(radius) + lin_err


def _box(model: Model, lo: np.ndarray, hi: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    flo, fhi = model.f(lo.reshape(-1, 1), hi.reshape(-1, 1))
    return flo[:, 0], fhi[:, 0]


def _cubic(model: Model, tlo: np.ndarray, thi: np.ndarray, dist: np.ndarray) -> np.ndarray:
    """(1/6) Σ_{a,b,c} |∂³f_i/∂a∂b∂c (hull)| dist_a dist_b dist_c per row i, over the ordered triples."""
    third = model.third
    assert third is not None
    i, a, b, c = third.index.T
    mag = np.maximum(np.abs(tlo), np.abs(thi))
    out = np.zeros(model.n)
    np.add.at(out, i, third.weight * mag * dist[a] * dist[b] * dist[c])
    return safe_up(out)


def _intersect(c1: np.ndarray, r1: np.ndarray, c2: np.ndarray, r2: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Centre and radius of [c1 ± r1] ∩ [c2 ± r2] (both hold the same quantity, so does the intersection)."""
    lo = np.maximum(np.nextafter(c1 - r1, -np.inf), np.nextafter(c2 - r2, -np.inf))
    hi = np.minimum(np.nextafter(c1 + r1, np.inf), np.nextafter(c2 + r2, np.inf))
    if np.any(lo > hi):
        raise StepFailure("empty intersection of valid remainder bounds (numerical trouble)")
    return _mid_rad(lo, hi)


def uses_third_order(model: Model) -> bool:
    """Whether the model has non-constant Hessians (else the third-order form adds nothing)."""
    return bool(model.hess_index.shape[0]) and third_order(model).index.shape[0] > 0 \
        and third_order(model).hf3 is not None


def step(model: Model, z: Zonotope, h: float, hint: tuple[np.ndarray, np.ndarray] | None = None,
         refine: int = REFINE, third: bool = False) -> Step:
    """Enclose one step of size h from z (raises StepFailure); ``hint``: see :func:`apriori`; ``third``: also
    bound the remainder by the third-order form (where the model has non-constant Hessians) and intersect."""
    third = third and uses_third_order(model)
    fast = stepjit.SWITCH.fn or stepjit.SWITCH.consider()
    if fast is not None and SUBDIV_PIECES < 2:
        done = _compiled_step(fast, model, z, h, hint, refine, third)
        if done is not None:
            return done
    started = time.perf_counter()
    try:
        return _step(model, z, h, hint, refine, third)
    except (IntervalDomainError, ValueError, ZeroDivisionError, FloatingPointError, OverflowError, np.linalg.LinAlgError) as exc:
        raise StepFailure(f"enclosure failed: {exc}") from None
    finally:
        stepjit.SWITCH.spent += time.perf_counter() - started


def _compiled_step(fast, model: Model, z: Zonotope, h: float, hint: tuple[np.ndarray, np.ndarray] | None,
                   passes: int, third: bool) -> Step | None:
    """_step, compiled (reach/stepjit.py); None where the numpy path must redo it (an evaluator's fallback)."""
    if passes < 0:
        return None
    try:
        fc = np.asarray(model.rhs(*z.c), dtype=np.float64).reshape(-1)  # type: ignore[operator]
        if fc.shape != (model.n,):
            return None
        out = stepjit.run(fast, model, z.c, z.g, fc, h, hint, passes, third, REMAINDER_SCALE, THIRD_SCALE, QUAD_ORDER)
    except Exception:  # anything unexpected: the numpy path decides (and phrases it)
        return None
    if out is None:
        return None
    code, end_c, end_g, tlo, thi, dur_c, dur_g, worst, e, glo, ghi = out
    if code != stepjit.OK:
        if code in stepjit.MESSAGES:
            raise StepFailure(stepjit.MESSAGES[code])
        return None
    return Step(end=Zonotope(end_c, end_g), apriori_lo=tlo, apriori_hi=thi, during=Zonotope(dur_c, dur_g),
                remainder=float(worst), linear=e, growth=(glo, ghi))


def _step(model: Model, z: Zonotope, h: float, hint: tuple[np.ndarray, np.ndarray] | None, passes: int,
          third: bool) -> Step:
    n, big = model.n, model.dim
    c, g = z.c, z.g
    blo, bhi = z.box()
    # linearisation point: the Euler midpoint from the centre (any point works: it is added to the box)
    zs = c.copy()
    fc = np.asarray(model.rhs(*c), dtype=np.float64).reshape(-1)  # type: ignore[operator]
    if np.all(np.isfinite(fc)):
        zs[:n] = c[:n] + 0.5 * h * fc
    tlo, thi = apriori(model, blo, bhi, h, hint=hint)
    # f(z*) and J(z*) (and H(z*) for the third-order form), enclosed, in one pass
    nh = model.hess_index.shape[0]
    t3 = model.third if third else None
    if t3 is not None:
        assert t3.fjh is not None and t3.hf3 is not None
        fjlo, fjhi = _point(t3.fjh, zs)
        hz_lo, hz_hi = fjlo[n + n * big:], fjhi[n + n * big:]
        fjlo, fjhi = fjlo[:n + n * big], fjhi[:n + n * big]
    else:
        fjlo, fjhi = _point(model.fj, zs)
    fslo, fshi = fjlo[:n], fjhi[:n]
    vc = np.zeros(big)
    vr = np.zeros(big)
    vc0, vr0 = _mid_rad(fslo, fshi)
    vc[:n] = vc0
    jlo = fjlo[n:].reshape(n, big)
    jhi = fjhi[n:].reshape(n, big)
    a = np.zeros((big, big))
    a[:n] = 0.5 * (jlo + jhi)
    da = safe_up(np.maximum(jhi - a[:n], a[:n] - jlo))
    during: Zonotope | None = None
    flow = None
    for refine in range(passes + 1):
        hlo, hhi = np.minimum(tlo, zs), np.maximum(thi, zs)  # hull(T, z*): convex, holds every segment [z*, z]
        dist = safe_up(np.maximum(np.abs(hhi - zs), np.abs(zs - hlo)))  # |z − z*| ≤ dist on hull(T, z*)
        # Hessians and J·f over hull(T, z*) ⊇ T, in one pass
        hl, hh = _hull_eval(model.hf2 if t3 is None else t3.hf3, hlo, hhi, SUBDIV_DIMS, SUBDIV_PIECES)
        lo2, hi2 = hl[nh:nh + n], hh[nh:nh + n]
        jhlo = hl[nh + n:nh + n + n * big, 0].reshape(n, big)
        jhhi = hh[nh + n:nh + n + n * big, 0].reshape(n, big)
        # f(z) = f(z*) + A (z − z*) + (J(z*) − A)(z − z*) + ½ (z − z*)ᵀ H(ξ) (z − z*)
        lag = np.zeros(n)
        if nh:
            mag = np.maximum(np.abs(hl[:nh, 0]), np.abs(hh[:nh, 0]))
            i, ia, ib = model.hess_index.T
            weight = np.where(ia == ib, 0.5, 1.0)
            np.add.at(lag, i, mag * dist[ia] * dist[ib] * weight)
            lag = safe_up(lag)
        lin_err = safe_up(da @ dist)
        # or, by the mean-value theorem per component, f_i(z) − f_i(z*) − A_i(z − z*) = (∇f_i(ξ_i) − A_i)(z − z*)
        # with ξ_i ∈ hull(T, z*): bounded by |[J(hull)] − A|·dist; both bound the same quantity, so take the smaller
        mv = safe_up(np.maximum(np.abs(jhhi - a[:n]), np.abs(a[:n] - jhlo)) @ dist)
        rem = np.minimum(lin_err + lag, mv)
        shift = np.zeros(n)
        if during is not None and nh:
            # second order over the previous pass's time-interval zonotope (it holds z([t, t+h]))
            qc, qr = _quadratic(model, hl[:nh, 0], hh[:nh, 0], during, zs, dist, lin_err)
            better = qr < rem
            shift = np.where(better, qc, 0.0)
            rem = np.where(better, qr, rem)
        if t3 is not None:
            # third order: f(z) − f(z*) − A(z − z*) = (J(z*) − A) d + ½ dᵀ H(z*) d + (1/6) Σ ∂³f(ξ) d d d, with the
            # quadratic form exact over a zonotope holding z([t, t + h]) (the previous pass's, else the box T)
            if during is not None:
                zq = during
            else:
                tc, tr = _mid_rad(tlo, thi)
                zq = Zonotope(tc, np.diag(tr))
            qc3, qr3 = _quadratic(model, hz_lo, hz_hi, zq, zs, dist, lin_err)
            cubic = _cubic(model, hl[nh + n + n * big:, 0], hh[nh + n + n * big:, 0], dist) * THIRD_SCALE
            shift, rem = _intersect(shift, rem, qc3, safe_up(qr3 + cubic))
        shift, rem = shift * REMAINDER_SCALE, rem * REMAINDER_SCALE
        lag = rem + np.abs(shift)
        vc[:n] = vc0 + shift
        vr[:n] = safe_up(vr0 + rem + U * np.abs(vc[:n]))
        if not (np.all(np.isfinite(vr)) and np.all(np.isfinite(a))):
            raise StepFailure("remainder is not finite")
        if flow is None:  # A is the same in every pass
            flow = linear_flow(a, h)
            if flow is None:
                raise StepFailure("‖A h‖ too large for the validated series")
        d = c - zs
        gsum = abs_rowsum(g)
        absd = safe_up(np.abs(d) * (1 + 2 * U))
        gamma = 4.0 * (big + 8) * U
        # end of step: z(h) ∈ z* + e^{Ah}(Z − z*) + P vc ± Pabs vr
        new_c = zs + flow.e @ d + flow.p @ vc
        new_g = flow.e @ g
        ae = np.abs(flow.e)
        err = flow.e_err @ (absd + gsum) + flow.p_err @ np.abs(vc) + flow.pabs @ vr
        err = err + gamma * (np.abs(zs) + ae @ (absd + gsum) + np.abs(flow.p) @ np.abs(vc) + np.abs(new_c))
        end = Zonotope(new_c, new_g).add_box(safe_up(err))
        # during the step: z(τ) ∈ z* + (I + τA) d0 + τ(vc ± vr) + [0, τ²/2] F2(hull(T, z*)), τ ∈ [0, h]
        f2lo = np.zeros(big)
        f2hi = np.zeros(big)
        f2lo[:n] = np.minimum(lo2[:, 0], 0.0)
        f2hi[:n] = np.maximum(hi2[:, 0], 0.0)
        q = 0.25 * h * h
        mid_m = np.eye(big) + (0.5 * h) * a
        dur_c = zs + mid_m @ d + (0.5 * h) * vc + q * (f2lo + f2hi)
        dur_g = np.hstack([mid_m @ g, (0.5 * h) * vc.reshape(-1, 1)])
        aa = np.abs(a)
        dur_r = (0.5 * h) * (aa @ (absd + gsum)) + h * vr + q * (f2hi - f2lo)
        dur_r = dur_r + gamma * (np.abs(zs) + np.abs(mid_m) @ (absd + gsum) + h * np.abs(vc) + np.abs(dur_c)
                                 + q * (np.abs(f2lo) + np.abs(f2hi)))
        if not (np.all(np.isfinite(end.c)) and np.all(np.isfinite(end.g)) and np.all(np.isfinite(dur_r))):
            raise StepFailure("enclosure is not finite")
        during = Zonotope(dur_c, dur_g).add_box(safe_up(dur_r))
        if refine < passes:
            # both T and `during` hold z([t, t + h]): so does their intersection, a tighter box for the remainder
            dlo, dhi = during.box()
            tlo, thi = np.maximum(tlo, dlo), np.minimum(thi, dhi)
            if np.any(tlo > thi):
                raise StepFailure("empty intersection of valid enclosures (numerical trouble)")
    if during is None or flow is None:  # no pass ran (passes < 0): nothing is enclosed
        raise StepFailure("no enclosure pass ran")
    return Step(end=end, apriori_lo=tlo, apriori_hi=thi, during=during, remainder=float(lag.max()) if lag.size else 0.0, linear=flow.e,
                growth=(blo - tlo, thi - bhi))
