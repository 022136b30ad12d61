"""enclosure._step compiled with numba: one reach step (a-priori box, remainders, validated e^{Ah}, the end and
time-interval zonotopes) as ONE compiled call, the model's interval evaluators run by reach/jit.py's interpreter.

Why: on Laub–Loomis a numpy step costs ≈2.3 ms, almost all of it numpy call overhead on 7×~400 arrays
(≈40 safe_up calls, ≈60 reductions, the evaluator wrappers); compiled, the same operations cost tens of µs.

Sameness with enclosure.py (the reference, and the fallback; test/test_reach_stepjit.py compares the two):
- every operation of _step, apriori, _quadratic (with Girard's reduction), _cubic, _intersect and
  linear.linear_flow is done here in the same order on the same float64 values, with the same outward
  rounding: safe_up (×(1 + SAFE_REL) + SAFE_ABS, then one ulp up) on every bound of a non-negative
  quantity, one ulp outward on every lower/upper bound, the same γ·u terms;
- what may differ is the summation order inside dot products, matrix products and row sums (numpy's BLAS
  and pairwise sums against plain loops here), and the tie order of Girard's sort: the γ bounds of
  docs/reach.md hold for any summation order, safe_up's relative margin covers any order of a
  non-negative sum, and Girard's reduction is sound whichever generators it keeps, so the results agree
  to rounding (≈1e-15 relative) and are enclosures either way; Hessian products use the sparse entries
  (the skipped products are exact zeros), and GᵀH G's symmetric entries are computed once;
- the test hooks REMAINDER_SCALE and THIRD_SCALE are arguments (numba freezes globals), read per call;
- an interpreter FALLBACK (a domain edge, a NaN, a non-finite input) returns a code and enclosure.step
  redoes the step on the numpy path, which also phrases the error; the step's own failures (Picard test,
  non-finite enclosure, ‖Ah‖ too large) return codes that enclosure.step raises as the same StepFailure.

The module is reach/jit.py's SOURCE (helpers and interpreter) plus the step below, written to the cache
directory under a hash of its text (compiled.import_generated; numba's cache=True keeps the machine code).
When to use it is :class:`Switch`'s decision (enclosure.step asks it), as for the interpreter.
"""

from __future__ import annotations

import hashlib
import math
import sys
import threading
import time
from collections.abc import Callable
from typing import Any

import numpy as np

from .. import compiled
from . import jit
from .linear import MAX_ORDER, MIN_ORDER, TAIL_TARGET
from .switch import CompileSwitch
from .zonotope import SAFE_ABS, SAFE_REL, U

#: bump when the generated step changes meaning (part of the cache key)
CODE_VERSION = 1

#: return codes of the compiled step (FALLBACK: redo on numpy; the others are enclosure.StepFailure's messages)
OK, FALLBACK, PICARD, REMAINDER, SERIES, NOT_FINITE, EMPTY_T, EMPTY_REM = range(8)
MESSAGES = {
    PICARD: "a-priori enclosure (Picard test) failed",
    REMAINDER: "remainder is not finite",
    SERIES: "‖A h‖ too large for the validated series",
    NOT_FINITE: "enclosure is not finite",
    EMPTY_T: "empty intersection of valid enclosures (numerical trouble)",
    EMPTY_REM: "empty intersection of valid remainder bounds (numerical trouble)",
}

_STEP = f'''

_U = {U!r}
_SAFE_MUL = {1.0 + SAFE_REL!r}
_SAFE_ABS = {SAFE_ABS!r}
_ONE_2U = {1 + 2 * U!r}
_TAIL_TARGET = {TAIL_TARGET!r}
_MIN_ORDER = {MIN_ORDER!r}
_MAX_ORDER = {MAX_ORDER!r}


@_jit
def _su(x):
    """zonotope.safe_up of one value."""
    return math.nextafter(x * _SAFE_MUL + _SAFE_ABS, PINF)


@_jit
def _nmax(a, b):
    """np.maximum (a NaN wins)."""
    if a != a or b != b:
        return a + b
    return a if a >= b else b


@_jit
def _nmin(a, b):
    """np.minimum (a NaN wins)."""
    if a != a or b != b:
        return a + b
    return a if a <= b else b


@_jit
def _abs_rowsum(g):
    """zonotope.abs_rowsum."""
    r = np.zeros(g.shape[0])
    if g.shape[1] == 0:
        return r
    for i in range(g.shape[0]):
        s = 0.0
        for j in range(g.shape[1]):
            s += abs(g[i, j])
        r[i] = _su(s)
    return r


@_jit
def _add_box(g, r):
    """Zonotope.add_box: the generators of G plus one axis generator per positive radius."""
    cnt = 0
    for i in range(r.size):
        if r[i] > 0:
            cnt += 1
    if cnt == 0:
        return g
    p = g.shape[1]
    out = np.zeros((g.shape[0], p + cnt))
    out[:, :p] = g
    col = p
    for i in range(r.size):
        if r[i] > 0:
            out[i, col] = r[i]
            col += 1
    return out


@_jit
def _mv(a, x):
    y = np.zeros(a.shape[0])
    for i in range(a.shape[0]):
        s = 0.0
        for j in range(a.shape[1]):
            s += a[i, j] * x[j]
        y[i] = s
    return y


@_jit
def _amv(a, x):
    """|A| x."""
    y = np.zeros(a.shape[0])
    for i in range(a.shape[0]):
        s = 0.0
        for j in range(a.shape[1]):
            s += abs(a[i, j]) * x[j]
        y[i] = s
    return y


@_jit
def _mm_full(a, b):
    """A B with every product (NaN and inf propagate as in numpy's product)."""
    out = np.zeros((a.shape[0], b.shape[1]))
    for i in range(a.shape[0]):
        for k in range(a.shape[1]):
            v = a[i, k]
            for j in range(b.shape[1]):
                out[i, j] += v * b[k, j]
    return out


@_jit
def _tail(nm, p, fact):
    return math.pow(nm, p + 1.0) / fact[p + 1] / (1.0 - nm / (p + 2))


@_jit
def _flow(a, h, fact):
    """linear.linear_flow: (ok, Ê, E_err, P̂, P_err, Pabs)."""
    n = a.shape[0]
    m = a * h
    am = np.abs(m)
    nm = 0.0
    ndm = 0.0
    if n:
        best = 0.0
        bestd = 0.0
        for i in range(n):
            s = 0.0
            sd = 0.0
            for j in range(n):
                s += am[i, j]
                sd += _su(_U * am[i, j])
            best = s if i == 0 else _nmax(best, s)
            bestd = sd if i == 0 else _nmax(bestd, sd)
        nm = _su(best)
        ndm = bestd
    eye = np.eye(n)
    if not math.isfinite(nm) or nm > 2.0:
        return False, eye, eye, eye, eye, eye
    p = _MIN_ORDER
    while p < _MAX_ORDER and _tail(nm, p, fact) > _TAIL_TARGET:
        p += 1
    term = eye.copy()
    aterm = eye.copy()
    e = eye.copy()
    eabs = eye.copy()
    phi = eye * h
    phiabs = eye * h
    for k in range(1, p + 1):
        term = _mm_full(term, m) / k
        aterm = _mm_full(aterm, am) / k
        e = e + term
        eabs = eabs + aterm
        w = h / (k + 1)
        phi = phi + term * w
        phiabs = phiabs + aterm * w
    tail_e = math.pow(nm, p + 1.0) / fact[p + 1] / (1.0 - nm / (p + 2))
    tail_p = h * math.pow(nm, p + 1.0) / fact[p + 2] / (1.0 - nm / (p + 3))
    gamma = (n + 4) * (2 * p + 2) * _U
    gamma = gamma / (1 - gamma)
    pert = ndm * math.exp(nm + ndm)
    e_err = np.empty((n, n))
    p_err = np.empty((n, n))
    pabs = np.empty((n, n))
    for i in range(n):
        for j in range(n):
            e_err[i, j] = _su(gamma * eabs[i, j] + tail_e + pert)
            p_err[i, j] = _su(gamma * phiabs[i, j] + tail_p + h * pert)
            pabs[i, j] = _su(phiabs[i, j] + tail_p + h * pert + gamma * phiabs[i, j])
    return True, e, e_err, phi, p_err, pabs


@_jit
def _reduce(g, order):
    """zonotope.reduce_girard's generators (a stable sort: ties may keep other generators, equally sound)."""
    n, p = g.shape
    limit = int(order * n)
    if p <= limit:
        return g
    keep = max(0, limit - n)
    score = np.empty(p)
    for j in range(p):
        s = 0.0
        mx = 0.0
        for i in range(n):
            v = abs(g[i, j])
            s += v
            if i == 0 or v > mx:
                mx = v
        score[j] = s - mx
    idx = np.argsort(score, kind="mergesort")
    boxed = p - keep
    radius = np.zeros(n)
    for i in range(n):
        s = 0.0
        for t in range(boxed):
            s += abs(g[i, idx[t]])
        radius[i] = _su(s)
    kept = np.empty((n, keep))
    for t in range(keep):
        for i in range(n):
            kept[i, t] = g[i, idx[boxed + t]]
    return _add_box(kept, radius)


@_jit
def _quadratic(hlo, hhi, zc, zg, zs, dist, lin_err, hidx, n, order):
    """enclosure._quadratic: centre and radius of the second-order remainder over the zonotope (zc, zg)."""
    big = zc.size
    g = _reduce(zg, order)
    p = g.shape[1]
    nh = hidx.shape[0]
    if p * p * n > 4_000_000:
        return np.zeros(n), np.full(n, PINF)
    hm = np.empty(nh)
    dh = np.empty(nh)
    for e in range(nh):
        hm[e] = 0.5 * (hlo[e] + hhi[e])
        dh[e] = _su(_nmax(hhi[e] - hm[e], hm[e] - hlo[e]))
    d0 = zc - zs
    centre = np.zeros(n)
    radius = np.zeros(n)
    mag = np.abs(d0) + _abs_rowsum(g)
    gamma = 4.0 * (2 * big + p + 10) * _U
    hd0 = np.zeros((n, big))
    hg = np.zeros((n, big, p))
    for e in range(nh):
        i, a, b = hidx[e, 0], hidx[e, 1], hidx[e, 2]
        v = hm[e]
        hd0[i, a] += v * d0[b]
        for j in range(p):
            hg[i, a, j] += v * g[b, j]
        if a != b:
            hd0[i, b] += v * d0[a]
            for j in range(p):
                hg[i, b, j] += v * g[a, j]
    # the rows a where Hm_i has an entry: the other rows of Hm_i d0 and Hm_i G are exact zeros (skipped)
    rows = np.zeros((n, big), dtype=np.int64)
    nrows = np.zeros(n, dtype=np.int64)
    for e in range(nh):
        i = hidx[e, 0]
        for a in (hidx[e, 1], hidx[e, 2]):
            seen = False
            for t in range(nrows[i]):
                if rows[i, t] == a:
                    seen = True
            if not seen:
                rows[i, nrows[i]] = a
                nrows[i] += 1
    for i in range(n):
        act = rows[i, :nrows[i]]
        qc = 0.0
        for a in act:
            qc += hd0[i, a] * d0[a]
        qc = 0.5 * qc
        lin = 0.0
        for j in range(p):
            s = 0.0
            for a in act:
                s += hd0[i, a] * g[a, j]
            lin += abs(s)
        dsum = 0.0
        dabs = 0.0
        off = 0.0
        for j in range(p):
            for k in range(j, p):
                s = 0.0
                for a in act:
                    s += g[a, j] * hg[i, a, k]
                if k == j:
                    dsum += s
                    dabs += abs(s)
                else:
                    off += 2.0 * abs(s)
        centre[i] = qc + 0.25 * dsum
        radius[i] = 0.25 * dabs + 0.5 * off + lin
    q2 = np.zeros(n)
    qa = np.zeros(n)
    for e in range(nh):
        i, a, b = hidx[e, 0], hidx[e, 1], hidx[e, 2]
        w = 1.0 if a == b else 2.0
        q2[i] += w * (dh[e] * dist[a] * dist[b])
        qa[i] += w * (abs(hm[e]) * mag[a] * mag[b])
    for i in range(n):
        r = radius[i] + 0.5 * q2[i]
        r = r + gamma * (qa[i] + abs(centre[i]))
        radius[i] = _su(r) + lin_err[i]
    return centre, radius


@_jit
def leaf_lower(c, g, alo, ahi, nx, idx, a, rad, b_lo, spread_on):
    """specbound.lower_bound of an affine predicate a·x + b (a ∈ a ± rad) whose support-function bound is exact
    (piecewise._leaf_bounds' lower side), over the zonotope (c, g)'s first nx rows intersected with [alo, ahi]:
    the same operations on the same values, in loop order (the γ terms hold for any order)."""
    zlo = np.empty(nx)
    zhi = np.empty(nx)
    rows = np.zeros(nx)  # Σ_j |g_ij|: the box's radius and the leaf's rounding term both use it
    empty = False
    for i in range(nx):
        for j in range(g.shape[1]):
            rows[i] += abs(g[i, j])
        r = _su(rows[i]) if g.shape[1] > 0 else 0.0
        lo_i = _nmax(math.nextafter(c[i] - r, NINF), alo[i])
        hi_i = _nmin(math.nextafter(c[i] + r, PINF), ahi[i])
        if lo_i > hi_i:
            empty = True
        zlo[i] = lo_i
        zhi[i] = hi_i
    if empty:  # cannot happen for valid enclosures: the a-priori box alone, as lower_bound does
        for i in range(nx):
            zlo[i] = alo[i]
            zhi[i] = ahi[i]
    for i in range(nx):  # the centre is in the box (lower_bound's mean-value segment)
        zlo[i] = _nmin(zlo[i], c[i])
        zhi[i] = _nmax(zhi[i], c[i])
    k = idx.size
    if k == 0:
        low = b_lo
    else:
        gamma = (k + 2) * _U
        centre = 0.0
        abs_c = 0.0
        abs_g = 0.0
        wide = 0.0
        t_sum = 0.0
        t_abs = 0.0
        for q in range(k):
            i = idx[q]
            centre += a[q] * c[i]
            abs_c += abs(a[q]) * abs(c[i])
            abs_g += abs(a[q]) * rows[i]
            wide += rad[q] * _nmax(abs(zlo[i]), abs(zhi[i]))
            t = a[q] * zlo[i] if a[q] > 0 else a[q] * zhi[i]
            t_sum += t
            t_abs += abs(t)
        spread = 0.0
        for j in range(g.shape[1]):
            d = 0.0
            for q in range(k):
                d += a[q] * g[idx[q], j]
            spread += abs(d)
        spread = _su(spread)
        err = _su(gamma * (abs_c + abs_g))
        wide = _su(wide) if spread_on else 0.0
        sup_lo = math.nextafter(centre - spread - err, NINF)
        box_lo = math.nextafter(t_sum - _su(gamma * t_abs), NINF)
        best = sup_lo
        if box_lo > best:  # Python's max(sup_lo, box_lo), NaN included
            best = box_lo
        low = math.nextafter(math.nextafter(best - wide, NINF) + b_lo, NINF)
    if low != low or low == PINF or low == NINF:
        return NINF
    return low


@_jit
def _mid_rad(lo, hi):
    mid = 0.5 * (lo + hi)
    rad = np.empty(lo.size)
    for i in range(lo.size):
        rad[i] = _su(_nmax(hi[i] - mid[i], mid[i] - lo[i]))
    return mid, rad


@_jit
def step(c, g, fc, h, has_hint, hint_lo, hint_hi, passes, third, rscale, tscale, order, n,
         f_code, f_consts, f_outs, p_code, p_consts, p_outs, b_code, b_consts, b_outs, hidx, tidx, tweight, fact):
    """enclosure._step: (code, end c, end G, T lo, T hi, during c, during G, largest remainder, Ê, growth lo, hi)."""
    big = c.size
    nh = hidx.shape[0]
    e1 = np.empty(0)
    e2 = np.empty((0, 0))
    gsum = _abs_rowsum(g)
    blo = np.empty(big)
    bhi = np.empty(big)
    for i in range(big):
        blo[i] = math.nextafter(c[i] - gsum[i], NINF)
        bhi[i] = math.nextafter(c[i] + gsum[i], PINF)
    zs = c.copy()
    fin = True
    for i in range(n):
        if not math.isfinite(fc[i]):
            fin = False
    if fin:
        for i in range(n):
            zs[i] = c[i] + 0.5 * h * fc[i]
    # ---- apriori
    width = bhi - blo
    rlo = blo.copy()
    rhi = bhi.copy()
    if has_hint:
        for i in range(big):
            rlo[i] = blo[i] - 1.1 * hint_lo[i] - 1e-12 * (1.0 + abs(blo[i]))
            rhi[i] = bhi[i] + 1.1 * hint_hi[i] + 1e-12 * (1.0 + abs(bhi[i]))
    L = np.empty((big, 1))
    H = np.empty((big, 1))
    FL = np.empty((f_outs.size, 1))
    FH = np.empty((f_outs.size, 1))
    tlo = blo.copy()
    thi = bhi.copy()
    found = False
    for k in range(10):
        for i in range(big):
            L[i, 0] = rlo[i]
            H[i, 0] = rhi[i]
        if ev(f_code, f_consts, f_outs, L, H, FL, FH) != 0:
            return {FALLBACK}, e1, e2, e1, e1, e1, e2, 0.0, e2, e1, e1
        tlo = blo.copy()
        thi = bhi.copy()
        for i in range(n):
            tlo[i] = math.nextafter(blo[i] + math.nextafter(h * _nmin(FL[i, 0], 0.0), NINF), NINF)
            thi[i] = math.nextafter(bhi[i] + math.nextafter(h * _nmax(FH[i, 0], 0.0), PINF), PINF)
        fin = True
        for i in range(big):
            if not (math.isfinite(tlo[i]) and math.isfinite(thi[i])):
                fin = False
        if not fin:
            break
        inside = True
        for i in range(big):
            if not (tlo[i] >= rlo[i] and thi[i] <= rhi[i]):
                inside = False
        if inside:
            found = True
            break
        late = 1.0 if k > 3 else 0.0
        for i in range(big):
            grow = 0.1 * (thi[i] - tlo[i]) + 1e-12 * (1.0 + abs(thi[i]) + abs(tlo[i])) + 1e-3 * width[i] * late
            rlo[i] = _nmin(rlo[i], tlo[i] - grow)
            rhi[i] = _nmax(rhi[i], thi[i] + grow)
    if not found:
        return {PICARD}, e1, e2, e1, e1, e1, e2, 0.0, e2, e1, e1
    # ---- f, J (and H) at z*
    PL = np.empty((p_outs.size, 1))
    PH = np.empty((p_outs.size, 1))
    for i in range(big):
        L[i, 0] = zs[i]
        H[i, 0] = zs[i]
    if ev(p_code, p_consts, p_outs, L, H, PL, PH) != 0:
        return {FALLBACK}, e1, e2, e1, e1, e1, e2, 0.0, e2, e1, e1
    nj = n + n * big
    hz_lo = np.empty(nh)
    hz_hi = np.empty(nh)
    if third:
        for e in range(nh):
            hz_lo[e] = PL[nj + e, 0]
            hz_hi[e] = PH[nj + e, 0]
    vc0, vr0 = _mid_rad(PL[:n, 0].copy(), PH[:n, 0].copy())
    vc = np.zeros(big)
    vr = np.zeros(big)
    vc[:n] = vc0
    a = np.zeros((big, big))
    da = np.empty((n, big))
    for i in range(n):
        for j in range(big):
            lo = PL[n + i * big + j, 0]
            hi = PH[n + i * big + j, 0]
            a[i, j] = 0.5 * (lo + hi)
            da[i, j] = _su(_nmax(hi - a[i, j], a[i, j] - lo))
    BL = np.empty((b_outs.size, 1))
    BH = np.empty((b_outs.size, 1))
    have_during = False
    dur_c = np.zeros(big)
    dur_g = np.zeros((big, 0))
    end_c = np.zeros(big)
    end_g = np.zeros((big, 0))
    have_flow = False
    fe = e2
    fe_err = e2
    fp = e2
    fp_err = e2
    fpabs = e2
    lag = np.zeros(n)
    hlo = np.empty(big)
    hhi = np.empty(big)
    dist = np.empty(big)
    for refine in range(passes + 1):
        for i in range(big):
            hlo[i] = _nmin(tlo[i], zs[i])
            hhi[i] = _nmax(thi[i], zs[i])
            dist[i] = _su(_nmax(abs(hhi[i] - zs[i]), abs(zs[i] - hlo[i])))
            L[i, 0] = hlo[i]
            H[i, 0] = hhi[i]
        if ev(b_code, b_consts, b_outs, L, H, BL, BH) != 0:
            return {FALLBACK}, e1, e2, e1, e1, e1, e2, 0.0, e2, e1, e1
        lag = np.zeros(n)
        if nh:
            for e in range(nh):
                i, ia, ib = hidx[e, 0], hidx[e, 1], hidx[e, 2]
                mag = _nmax(abs(BL[e, 0]), abs(BH[e, 0]))
                w = 0.5 if ia == ib else 1.0
                lag[i] += mag * dist[ia] * dist[ib] * w
            for i in range(n):
                lag[i] = _su(lag[i])
        lin_err = np.empty(n)
        rem = np.empty(n)
        base = nh + n
        for i in range(n):
            s = 0.0
            sm = 0.0
            for j in range(big):
                s += da[i, j] * dist[j]
                jl = BL[base + i * big + j, 0]
                jh = BH[base + i * big + j, 0]
                sm += _nmax(abs(jh - a[i, j]), abs(a[i, j] - jl)) * dist[j]
            lin_err[i] = _su(s)
            rem[i] = _nmin(lin_err[i] + lag[i], _su(sm))
        shift = np.zeros(n)
        if have_during and nh:
            qc, qr = _quadratic(BL[:nh, 0].copy(), BH[:nh, 0].copy(), dur_c, dur_g, zs, dist, lin_err, hidx, n, order)
            for i in range(n):
                if qr[i] < rem[i]:
                    shift[i] = qc[i]
                    rem[i] = qr[i]
        if third:
            if have_during:
                qc3, qr3 = _quadratic(hz_lo, hz_hi, dur_c, dur_g, zs, dist, lin_err, hidx, n, order)
            else:
                tc, tr = _mid_rad(tlo, thi)
                qc3, qr3 = _quadratic(hz_lo, hz_hi, tc, np.diag(tr), zs, dist, lin_err, hidx, n, order)
            cub = np.zeros(n)
            t0 = base + n * big
            for e in range(tidx.shape[0]):
                i, ta, tb, tc_ = tidx[e, 0], tidx[e, 1], tidx[e, 2], tidx[e, 3]
                mag = _nmax(abs(BL[t0 + e, 0]), abs(BH[t0 + e, 0]))
                cub[i] += tweight[e] * mag * dist[ta] * dist[tb] * dist[tc_]
            ilo = np.empty(n)
            ihi = np.empty(n)
            empty = False
            for i in range(n):
                r2 = _su(qr3[i] + _su(cub[i]) * tscale)
                ilo[i] = _nmax(math.nextafter(shift[i] - rem[i], NINF), math.nextafter(qc3[i] - r2, NINF))
                ihi[i] = _nmin(math.nextafter(shift[i] + rem[i], PINF), math.nextafter(qc3[i] + r2, PINF))
                if ilo[i] > ihi[i]:
                    empty = True
            if empty:
                return {EMPTY_REM}, e1, e2, e1, e1, e1, e2, 0.0, e2, e1, e1
            shift, rem = _mid_rad(ilo, ihi)
        for i in range(n):
            shift[i] = shift[i] * rscale
            rem[i] = rem[i] * rscale
            lag[i] = rem[i] + abs(shift[i])
            vc[i] = vc0[i] + shift[i]
            vr[i] = _su(vr0[i] + rem[i] + _U * abs(vc[i]))
        fin = True
        for i in range(big):
            if not math.isfinite(vr[i]):
                fin = False
            for j in range(big):
                if not math.isfinite(a[i, j]):
                    fin = False
        if not fin:
            return {REMAINDER}, e1, e2, e1, e1, e1, e2, 0.0, e2, e1, e1
        if not have_flow:
            ok, fe, fe_err, fp, fp_err, fpabs = _flow(a, h, fact)
            if not ok:
                return {SERIES}, e1, e2, e1, e1, e1, e2, 0.0, e2, e1, e1
            have_flow = True
        d = c - zs
        s_ = np.empty(big)
        avc = np.abs(vc)
        for i in range(big):
            s_[i] = _su(abs(d[i]) * _ONE_2U) + gsum[i]
        gamma = 4.0 * (big + 8) * _U
        ed = _mv(fe, d)
        pv = _mv(fp, vc)
        m1 = _mv(fe_err, s_)
        m2 = _mv(fp_err, avc)
        m3 = _mv(fpabs, vr)
        m4 = _amv(fe, s_)
        m5 = _amv(fp, avc)
        err = np.empty(big)
        new_c = np.empty(big)
        for i in range(big):
            new_c[i] = zs[i] + ed[i] + pv[i]
            ee = m1[i] + m2[i] + m3[i]
            ee = ee + gamma * (abs(zs[i]) + m4[i] + m5[i] + abs(new_c[i]))
            err[i] = _su(ee)
        new_g = _mm_full(fe, g)
        end_c = new_c
        end_g = _add_box(new_g, err)
        f2lo = np.zeros(big)
        f2hi = np.zeros(big)
        for i in range(n):
            f2lo[i] = _nmin(BL[nh + i, 0], 0.0)
            f2hi[i] = _nmax(BH[nh + i, 0], 0.0)
        q = 0.25 * h * h
        hh = 0.5 * h
        mid_m = np.eye(big) + hh * a
        md = _mv(mid_m, d)
        ma = _amv(a, s_)
        mm = _amv(mid_m, s_)
        dc = np.empty(big)
        dr = np.empty(big)
        for i in range(big):
            dc[i] = zs[i] + md[i] + hh * vc[i] + q * (f2lo[i] + f2hi[i])
            r = hh * ma[i] + h * vr[i] + q * (f2hi[i] - f2lo[i])
            r = r + gamma * (abs(zs[i]) + mm[i] + h * avc[i] + abs(dc[i]) + q * (abs(f2lo[i]) + abs(f2hi[i])))
            dr[i] = r
        p0 = g.shape[1]
        dg = np.empty((big, p0 + 1))
        dg[:, :p0] = _mm_full(mid_m, g)
        for i in range(big):
            dg[i, p0] = hh * vc[i]
        fin = True
        for i in range(big):
            if not (math.isfinite(end_c[i]) and math.isfinite(dr[i])):
                fin = False
            for j in range(end_g.shape[1]):
                if not math.isfinite(end_g[i, j]):
                    fin = False
        if not fin:
            return {NOT_FINITE}, e1, e2, e1, e1, e1, e2, 0.0, e2, e1, e1
        for i in range(big):
            dr[i] = _su(dr[i])
        dur_c = dc
        dur_g = _add_box(dg, dr)
        have_during = True
        if refine < passes:
            rad = _abs_rowsum(dur_g)
            empty = False
            for i in range(big):
                tlo[i] = _nmax(tlo[i], math.nextafter(dur_c[i] - rad[i], NINF))
                thi[i] = _nmin(thi[i], math.nextafter(dur_c[i] + rad[i], PINF))
                if tlo[i] > thi[i]:
                    empty = True
            if empty:
                return {EMPTY_T}, e1, e2, e1, e1, e1, e2, 0.0, e2, e1, e1
    if not have_during:
        return {NOT_FINITE}, e1, e2, e1, e1, e1, e2, 0.0, e2, e1, e1
    worst = 0.0
    for i in range(n):
        worst = lag[i] if i == 0 else _nmax(worst, lag[i])
    return {OK}, end_c, end_g, tlo, thi, dur_c, dur_g, worst, fe, blo - tlo, thi - bhi
'''

#: the module numba compiles (the interpreter and the step: one machine code for every model)
SOURCE = jit.SOURCE.replace("(version ", f"(step version {CODE_VERSION}, version ", 1) + _STEP
#: k! as floats (Python's float(int) rounding, as linear.py's float / int division does)
FACTORIALS = np.array([float(math.factorial(k)) for k in range(MAX_ORDER + 4)])
_KEY = hashlib.sha256(f"{CODE_VERSION}\n{sys.version_info[:2]}\n{SOURCE}".encode()).hexdigest()[:24]

_LOCK = threading.RLock()
#: why the compiled step could not be loaded (the numpy step then keeps running)
ERRORS: list[str] = []
#: (seconds to compile or load, warm) per load in this process
LOAD_LOG: list[tuple[float, bool]] = []


def is_cached() -> bool:
    """Whether numba's disk cache holds the step's machine code (loading it is then cheap)."""
    from ..cache import cache_dir

    folder = cache_dir()
    return (folder / f"rcs_{_KEY}.py").exists() and all(
        any((folder / "__pycache__").glob(f"rcs_{_KEY}.{name}-*.nbi")) for name in ("step", "_reduce"))


_LOADED: list[Callable[..., Any] | None] = []
_REDUCE: list[Callable[..., Any]] = []
_LEAF: list[Callable[..., Any]] = []


def reduce_girard(c: np.ndarray, g: np.ndarray, max_order: float) -> np.ndarray | None:
    """The generators of zonotope.reduce_girard(Zonotope(c, g), max_order), compiled (ties kept in generator
    order, as zonotope.reduce_girard); None while the compiled step is not in use (then call zonotope's)."""
    if SWITCH.fn is None or not _REDUCE:
        return None
    return _REDUCE[0](np.ascontiguousarray(g, dtype=np.float64), float(max_order))


def leaf_lower(c: np.ndarray, g: np.ndarray, alo: np.ndarray, ahi: np.ndarray, nx: int,
               leaf: tuple[np.ndarray, np.ndarray, np.ndarray, float, bool]) -> float | None:
    """specbound.lower_bound of an exact affine predicate (``leaf``: specbound.fast_leaf's indices, coefficients,
    their radii, b's lower end, whether the coefficients spread) over the zonotope's first nx rows and the a-priori
    box, compiled; None while the compiled step is not in use (then call lower_bound)."""
    if SWITCH.fn is None or not _LEAF:
        return None
    idx, a, rad, b_lo, spread = leaf
    return float(_LEAF[0](np.ascontiguousarray(c, dtype=np.float64), np.ascontiguousarray(g, dtype=np.float64),
                          np.ascontiguousarray(alo, dtype=np.float64), np.ascontiguousarray(ahi, dtype=np.float64),
                          int(nx), idx, a, rad, float(b_lo), bool(spread)))


def load() -> Callable[..., Any] | None:
    """Write, import and compile (or load from the disk cache) the step; None if that fails (numba missing, ...)."""
    with _LOCK:
        if _LOADED:
            return _LOADED[0]
        fn = None
        if compiled.numba_module() is not None:
            started = time.perf_counter()
            try:
                warm = is_cached()
                module, _path = compiled.import_generated("rcs", _KEY, SOURCE)
                fn = module.step
                _smoke(fn)  # compiles (or loads) the one signature used
                module._reduce(np.ones((1, 2)), 1.0)  # and reduce_girard's (called from Python too)
                one = np.zeros(1)
                module.leaf_lower(one, np.ones((1, 2)), one, one, 1, np.zeros(1, dtype=np.int64), one, one, 0.0, False)
                _REDUCE.append(module._reduce)
                _LEAF.append(module.leaf_lower)
                LOAD_LOG.append((time.perf_counter() - started, warm))
            except Exception as exc:  # unwritable cache, compiler error: the numpy step stays
                ERRORS.append(f"{type(exc).__name__}: {exc}")
                fn = None
        _LOADED.append(fn)
        return fn


def _smoke(fn: Callable[..., Any]) -> None:
    """One call on ẋ = 0 (n = 1), with the argument types every real call has."""
    code = np.array([[jit.CONST, 0, 0, 1]], dtype=np.int64)
    consts = np.zeros(2)
    outs0 = np.zeros(1, dtype=np.int64)
    pcode = np.array([[jit.CONST, 0, 0, 1]], dtype=np.int64)
    pouts = np.zeros(2, dtype=np.int64)
    bouts = np.zeros(2, dtype=np.int64)
    empty3 = np.zeros((0, 3), dtype=np.int64)
    empty4 = np.zeros((0, 4), dtype=np.int64)
    one = np.zeros(1)
    fn(one, np.ones((1, 1)), one, 0.1, False, one, one, 1, False, 1.0, 1.0, 4.0, 1,
       code, consts, outs0, pcode, consts, pouts, code, consts, bouts, empty3, empty4, np.zeros(0), FACTORIALS)


# ------------------------------------------------------------------------------ per-model arguments


def _prog(fn: object) -> jit.Program | None:
    return getattr(fn, "_program", None)


def prepared(model: Any, third: bool) -> tuple | None:
    """The model's evaluator programs and index arrays as the compiled step's arguments; None if one is missing."""
    memo: dict[bool, tuple | None] = model.step_args  # on the model: they go when it does (model.py's cache)
    if third in memo:
        return memo[third]
    args: tuple | None = None
    t3 = model.third if third else None
    point = t3.fjh if t3 is not None else model.fj
    box = t3.hf3 if t3 is not None else model.hf2
    progs = [_prog(model.f), _prog(point), _prog(box)]
    if all(p is not None for p in progs) and (not third or t3 is not None):
        flat: list[np.ndarray] = []
        for p in progs:
            assert p is not None
            flat += [np.ascontiguousarray(p.code), np.ascontiguousarray(p.consts), np.ascontiguousarray(p.outs)]
        hidx = np.ascontiguousarray(model.hess_index, dtype=np.int64).reshape(-1, 3)
        if t3 is not None:
            tidx = np.ascontiguousarray(t3.index, dtype=np.int64).reshape(-1, 4)
            tw = np.ascontiguousarray(t3.weight, dtype=np.float64).reshape(-1)
        else:
            tidx, tw = np.zeros((0, 4), dtype=np.int64), np.zeros(0)
        args = (*flat, hidx, tidx, tw, FACTORIALS)
    memo[third] = args
    return args


def run(fn: Callable[..., Any], model: Any, c: np.ndarray, g: np.ndarray, fc: np.ndarray, h: float,
        hint: tuple[np.ndarray, np.ndarray] | None, passes: int, third: bool, rscale: float, tscale: float,
        order: float) -> tuple | None:
    """One compiled step: see the generated ``step``; None: the numpy path (an evaluator has no program)."""
    args = prepared(model, third)
    if args is None:
        return None
    big = c.size
    has_hint = hint is not None and hint[0].shape == (big,) and hint[1].shape == (big,)
    hlo = np.ascontiguousarray(hint[0], dtype=np.float64) if has_hint and hint is not None else c
    hhi = np.ascontiguousarray(hint[1], dtype=np.float64) if has_hint and hint is not None else c
    return fn(np.ascontiguousarray(c, dtype=np.float64), np.ascontiguousarray(g, dtype=np.float64),
              np.ascontiguousarray(fc, dtype=np.float64), float(h), bool(has_hint), hlo, hhi, int(passes),
              bool(third), float(rscale), float(tscale), float(order), int(model.n), *args)


# ------------------------------------------------------------------------------ when to switch (auto)

#: auto: seconds of numpy steps after which the compiled step is loaded when its machine code is in the disk
#: cache: about what loading it costs, so a run pays at most that much more than on numpy
WARM_LOAD_S = 0.35
NUMBA_IMPORT_S = 0.3
#: auto: seconds of numpy steps after which a cold step is compiled in a separate process (≈20 s of CPU once
#: per machine); this process keeps stepping on numpy meanwhile and loads it once it is in the disk cache
COLD_COMPILE_AFTER_S = 2.0


class Switch(CompileSwitch):
    """Process-wide: whether enclosure.step should use the compiled step yet; the policy is reach/switch.py's,
    with this module's costs. Its ``deadline`` is set by a reach run (cvdp23 at --time-limit 4 overran by ~0.5 s
    when the load started near the end)."""

    def __init__(self) -> None:
        super().__init__(lambda: load(), lambda: is_cached(),
                         "from rc_verifier.core.reach import stepjit; import sys; sys.exit(stepjit.load() is None)",
                         WARM_LOAD_S, NUMBA_IMPORT_S, COLD_COMPILE_AFTER_S, ERRORS)


SWITCH = Switch()


def preload(compile: bool = True) -> bool:
    """For warm-up: load the compiled step now (with ``compile``, compiling it if not cached); whether it is ready."""
    try:
        if compiled.kernel_choice() == "numpy":
            return False
    except ValueError:
        return False
    if not compile and not is_cached():
        return False
    return SWITCH.load() is not None
