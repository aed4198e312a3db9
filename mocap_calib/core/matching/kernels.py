"""Cross-camera matching of a frame compiled (numba): steps 2-5 of the matcher, per frame.

:func:`dense_candidates` and :func:`dense_finish` compute, frame by frame, what the
vectorised numpy :func:`~mocap_calib.core.matching.assignment._dense_match` computes for a
batch of frames of three or more cameras: the same hypotheses in the same order
(``h = (p S + i) S + j``), the same two-view triangulation of gated pairs (eq. 6), the
same support, greedy selection, re-triangulation (one Gauss-Newton step), per-camera
assignment, final triangulation, worst-view drop and duplicate removal, in float64 with
the same operation order. Only the Hungarian step of a camera where two candidates want
one blob stays in Python (``scipy``), between the two calls. The numpy function is the
reference (``assignment.COMPILED = False``, or ``MOCAP_CALIB_NUMBA=0``): the matcher's
results are the same (``test/core/test_matching.py``; ``bench/bench_match_live.py`` runs
both in one process and compares every output).

Why: a live frame (4 cameras, a few blobs each) is a batch of one, where the numpy path
pays the fixed cost of ~400 array operations (~1.5 ms); compiled it costs a few tens of
microseconds. Compiled once per machine into numba's cache (``./run setup`` warms it).
Every kernel uses numba's ``numpy`` error model: a float division is the machine's,
without the test for a zero divisor that the ``python`` model does before each one to
raise ZeroDivisionError (none of these divisors can be zero: depths are replaced by 1
behind a camera, norms bounded below, counts by ``max(n, 1)``, gates positive), so the
same results, and room16's cross-view step (:func:`dense_candidates`) 1.35x faster.

Shapes: ``C`` cameras, ``P = C (C - 1) / 2`` pairs, ``S`` blob slots per camera, ``K``
candidates (``max_candidates``), ``B`` frames.
"""

from __future__ import annotations

import math

import numpy as np

from mocap_calib.core import compiled
from mocap_calib.core.geometry.kernels import assign_rows, distort, solve3, undistort_rows

__all__: list[str] = []


@compiled.njit(cache=True, nogil=True, error_model='numpy')
def _project(R, t, X, c, min_depth, xy):
    """Normalised projection of ``X`` (3,) into camera ``c`` into ``xy`` (2,); in front?"""
    px = X[0] * R[c, 0, 0] + X[1] * R[c, 0, 1] + X[2] * R[c, 0, 2] + t[c, 0]
    py = X[0] * R[c, 1, 0] + X[1] * R[c, 1, 1] + X[2] * R[c, 1, 2] + t[c, 1]
    pz = X[0] * R[c, 2, 0] + X[1] * R[c, 2, 1] + X[2] * R[c, 2, 2] + t[c, 2]
    front = pz > min_depth
    z = pz if front else 1.0
    xy[0] = px / z
    xy[1] = py / z
    return front


@compiled.njit(cache=True, nogil=True, error_model='numpy')
def _triangulate(R, t, focal, xy, have, min_depth, X, err):
    """One candidate from its views (``RigGeometry.triangulate``, one Gauss-Newton step).

    Args:
        xy: (C, 2) normalised coordinates of the views; ``have`` (C,) which are views.
        X: (3,) written: the point (0 where not triangulated).
        err: (C,) written: reprojection error per view, ideal px (inf: no view, behind
            the camera or not triangulated).

    Returns:
        Valid: >= 2 views, finite, in front of every view (``min_depth`` for the error).
    """
    C = have.shape[0]
    M = np.zeros((3, 3))
    g = np.zeros(3)
    A = np.empty(3)
    n = 0
    for c in range(C):
        if not have[c]:
            continue
        n += 1
        for k in range(2):
            w = xy[c, k]
            for i in range(3):
                A[i] = w * R[c, 2, i] - R[c, k, i]
            rhs = t[c, k] - w * t[c, 2]
            for i in range(3):
                for j in range(3):
                    M[i, j] += A[i] * A[j]
                g[i] += A[i] * rhs
    for i in range(3):
        X[i] = 0.0
    for c in range(C):
        err[c] = np.inf
    if n < 2:
        return False
    ridge = 1e-12 * (M[0, 0] + M[1, 1] + M[2, 2])
    for i in range(3):
        M[i, i] += ridge
    Xv = np.empty(3)
    solve3(M, g, Xv)
    # One Gauss-Newton step on the focal-weighted reprojection error.
    H = np.zeros((3, 3))
    gg = np.zeros(3)
    J = np.empty(3)
    for c in range(C):
        if not have[c]:
            continue
        wv = focal[c]
        pc0 = Xv[0] * R[c, 0, 0] + Xv[1] * R[c, 0, 1] + Xv[2] * R[c, 0, 2] + t[c, 0]
        pc1 = Xv[0] * R[c, 1, 0] + Xv[1] * R[c, 1, 1] + Xv[2] * R[c, 1, 2] + t[c, 1]
        z = Xv[0] * R[c, 2, 0] + Xv[1] * R[c, 2, 1] + Xv[2] * R[c, 2, 2] + t[c, 2]
        if abs(z) < 1e-9:
            z = 1e-9
        for k in range(2):
            p = (pc0 if k == 0 else pc1) / z
            r = (p - xy[c, k]) * wv
            s = wv / z
            for i in range(3):
                J[i] = (R[c, k, i] - p * R[c, 2, i]) * s
            for i in range(3):
                for j in range(3):
                    H[i, j] += J[i] * J[j]
                gg[i] += J[i] * r
    ridge = 1e-12 * (H[0, 0] + H[1, 1] + H[2, 2])
    for i in range(3):
        H[i, i] += ridge
    step = np.empty(3)
    solve3(H, gg, step)
    for i in range(3):
        Xv[i] = Xv[i] - step[i]
    for c in range(C):
        if have[c]:
            z = Xv[0] * R[c, 2, 0] + Xv[1] * R[c, 2, 1] + Xv[2] * R[c, 2, 2] + t[c, 2]
            if not z > 0:
                return False
    for i in range(3):
        if not math.isfinite(Xv[i]):
            return False
    for i in range(3):
        X[i] = Xv[i]
    valid = True
    q = np.empty(2)
    for c in range(C):
        front = _project(R, t, X, c, min_depth, q)
        if have[c]:
            if front:
                dx = q[0] - xy[c, 0]
                dy = q[1] - xy[c, 1]
                err[c] = math.sqrt(dx * dx + dy * dy) * focal[c]
            else:
                valid = False
    return valid


@compiled.njit(cache=True, nogil=True, error_model='numpy')
def _sum(a, n):
    """``a[:n].sum()`` in numpy's order (pairwise blocks of 8 from 8 elements on, as
    ``np.add.reduce`` of a contiguous axis up to 128 elements; sequential beyond)."""
    if n < 8 or n > 128:
        res = 0.0
        for i in range(n):
            res += a[i]
        return res
    r0, r1, r2, r3 = a[0], a[1], a[2], a[3]
    r4, r5, r6, r7 = a[4], a[5], a[6], a[7]
    i = 8
    end = n - n % 8
    while i < end:
        r0 += a[i]
        r1 += a[i + 1]
        r2 += a[i + 2]
        r3 += a[i + 3]
        r4 += a[i + 4]
        r5 += a[i + 5]
        r6 += a[i + 6]
        r7 += a[i + 7]
        i += 8
    res = ((r0 + r1) + (r2 + r3)) + ((r4 + r5) + (r6 + r7))
    while i < n:
        res += a[i]
        i += 1
    return res


@compiled.njit(cache=True, nogil=True, error_model='numpy')
def _nearest(h, c, a, m, gate, arg, sup, buf):
    """Camera ``c``'s nearest blob ``a``, at error ``m``, for hypothesis ``h``: kept in
    ``arg``; it supports ``h`` when ``m < gate`` (``sup``, and ``buf[c] = m``, else 0).
    1 if it supports, else 0."""
    arg[h, c] = a
    ok = m < gate
    sup[h, c] = ok
    buf[c] = m if ok else 0.0
    return 1 if ok else 0


@compiled.njit(cache=True, nogil=True, error_model='numpy')
def _support(e, h, gate, arg, sup, nsup, cost, buf):
    """Nearest blob per camera of hypothesis ``h``, supporting cameras, count, mean error
    (``buf`` (C,) scratch)."""
    C = e.shape[1]
    S = e.shape[2]
    n = 0
    for c in range(C):
        m = e[h, c, 0]
        a = 0
        for s in range(1, S):
            if e[h, c, s] < m:
                m = e[h, c, s]
                a = s
        n += _nearest(h, c, a, m, gate, arg, sup, buf)
    nsup[h] = n
    cost[h] = _sum(buf, C) / max(n, 1)


# Long: steps 2-5 of one frame up to the per-camera Hungarian step, as in _dense_match.
@compiled.njit(cache=True, nogil=True, error_model='numpy')
def dense_candidates(
    F,
    R,
    t,
    focal,
    pa,
    pb,
    X,
    U,
    V,
    img,
    epi_gate,
    gate,
    min_depth,
    dup_r2,
    key_scale,
    ridge,
    cand_ok,
    cand_slot,
    n_rounds,
    partner,
    Xr,
    vr,
    er,
    e2,
    assign,
    conflict,
):
    """Steps 2-4 and the first part of step 5 for B frames of C >= 3 cameras.

    Args:
        F: (C, C, 3, 3) fundamental matrices; ``R`` (C, 3, 3), ``t`` (C, 3) mm,
            ``focal`` (C,) px; ``pa``, ``pb`` (P,) the pairs' cameras.
        X: (B, C, S, 2) normalised blob coordinates; ``U`` the same in ideal px;
            ``V`` (B, C, S) which entries are blobs; ``img`` (B, P, S, S) the weighted
            image term of eq. 9.
        epi_gate, gate: epipolar and reprojection gates, px; ``min_depth`` mm;
            ``dup_r2`` squared duplicate radius, mm^2.

    Outputs (written): ``cand_ok`` (B, K), ``cand_slot`` (B, K, C) the supporting blob
    per camera, ``n_rounds`` (B,) candidates selected, ``partner`` (B, C, S); the
    re-triangulated candidates ``Xr`` (B, K, 3), ``vr`` (B, K), ``er`` (B, K, C); the
    reprojection errors of every blob ``e2`` (B, K, C, S); the nearest blob within twice
    the gate ``assign`` (B, K, C) and ``conflict`` (B, C): a camera where two candidates
    took one blob (the caller solves it by the Hungarian algorithm).
    """
    B, C, S, _ = X.shape
    K = cand_ok.shape[1]
    P = pa.shape[0]
    H = P * S * S
    tiny = 1e-300
    wide = 2.0 * gate
    lb = np.empty((S, 3))
    la = np.empty((S, 3))
    nb_ = np.empty(S)
    na_ = np.empty(S)
    pv = np.empty(H, np.bool_)
    Xh = np.zeros((H, 3))
    e = np.empty((H, C, S))
    arg = np.zeros((H, C), np.int64)
    sup = np.zeros((H, C), np.bool_)
    nsup = np.zeros(H, np.int64)
    cost = np.zeros(H)
    key = np.zeros(H)
    alive = np.empty(H, np.bool_)
    claimed = np.empty((C, S), np.bool_)
    M = np.empty((3, 3))
    g = np.empty(3)
    A1a = np.empty(3)
    A2a = np.empty(3)
    A1b = np.empty(3)
    A2b = np.empty(3)
    sol = np.empty(3)
    q = np.empty(2)
    xyv = np.empty((C, 2))
    have = np.empty(C, np.bool_)
    Xk = np.empty(3)
    ek = np.empty(C)
    taken = np.empty(S, np.int64)
    for b in range(B):
        for c in range(C):
            for s in range(S):
                partner[b, c, s] = False
        # Eq. 8 for every pair of cameras and blobs; two-view triangulation of the gated.
        for p in range(P):
            ca = pa[p]
            cb = pb[p]
            for i in range(S):
                ua = U[b, ca, i, 0]
                va = U[b, ca, i, 1]
                ub = U[b, cb, i, 0]
                vb = U[b, cb, i, 1]
                for m in range(3):
                    lb[i, m] = ua * F[ca, cb, m, 0] + va * F[ca, cb, m, 1] + F[ca, cb, m, 2]
                    la[i, m] = ub * F[ca, cb, 0, m] + vb * F[ca, cb, 1, m] + F[ca, cb, 2, m]
                nb_[i] = max(math.hypot(lb[i, 0], lb[i, 1]), tiny)
                na_[i] = max(math.hypot(la[i, 0], la[i, 1]), tiny)
            for i in range(S):
                for j in range(S):
                    h = (p * S + i) * S + j
                    r = abs(lb[i, 0] * U[b, cb, j, 0] + lb[i, 1] * U[b, cb, j, 1] + lb[i, 2])
                    d = 0.5 * (r / nb_[i] + r / na_[j])
                    ok = V[b, ca, i] and V[b, cb, j] and d < epi_gate
                    pv[h] = ok
                    if not ok:
                        continue
                    partner[b, ca, i] = True
                    partner[b, cb, j] = True
                    xa = X[b, ca, i, 0]
                    ya = X[b, ca, i, 1]
                    xb = X[b, cb, j, 0]
                    yb = X[b, cb, j, 1]
                    for m in range(3):
                        A1a[m] = xa * R[ca, 2, m] - R[ca, 0, m]
                        A2a[m] = ya * R[ca, 2, m] - R[ca, 1, m]
                        A1b[m] = xb * R[cb, 2, m] - R[cb, 0, m]
                        A2b[m] = yb * R[cb, 2, m] - R[cb, 1, m]
                    b1a = t[ca, 0] - xa * t[ca, 2]
                    b2a = t[ca, 1] - ya * t[ca, 2]
                    b1b = t[cb, 0] - xb * t[cb, 2]
                    b2b = t[cb, 1] - yb * t[cb, 2]
                    for m in range(3):
                        for n in range(3):
                            M[m, n] = (
                                A1a[m] * A1a[n]
                                + A2a[m] * A2a[n]
                                + A1b[m] * A1b[n]
                                + A2b[m] * A2b[n]
                            )
                        g[m] = A1a[m] * b1a + A2a[m] * b2a + A1b[m] * b1b + A2b[m] * b2b
                    tr = ridge * (M[0, 0] + M[1, 1] + M[2, 2])
                    for m in range(3):
                        M[m, m] += tr
                    solve3(M, g, sol)
                    for m in range(3):
                        Xh[h, m] = sol[m]
        # Confirmation in all views: reprojection errors of every gated hypothesis.
        for h in range(H):
            alive[h] = False
            if not pv[h]:
                continue
            # _project and _support fused (the same operations in the same order, the
            # point and the projection in registers): 1.1-1.15x on ring8 and room16
            x0 = Xh[h, 0]
            x1 = Xh[h, 1]
            x2 = Xh[h, 2]
            n = 0
            for c in range(C):
                pz = x0 * R[c, 2, 0] + x1 * R[c, 2, 1] + x2 * R[c, 2, 2] + t[c, 2]
                e_min = np.inf
                a = 0
                if pz > min_depth:
                    qx = (x0 * R[c, 0, 0] + x1 * R[c, 0, 1] + x2 * R[c, 0, 2] + t[c, 0]) / pz
                    qy = (x0 * R[c, 1, 0] + x1 * R[c, 1, 1] + x2 * R[c, 1, 2] + t[c, 1]) / pz
                    fc = focal[c]
                    for s in range(S):
                        v = np.inf
                        if V[b, c, s]:
                            ex = qx - X[b, c, s, 0]
                            ey = qy - X[b, c, s, 1]
                            v = math.sqrt(ex * ex + ey * ey) * fc
                        e[h, c, s] = v
                        if s == 0 or v < e_min:
                            e_min = v
                            a = s
                else:
                    for s in range(S):
                        e[h, c, s] = np.inf
                n += _nearest(h, c, a, e_min, gate, arg, sup, ek)
            nsup[h] = n
            cost[h] = _sum(ek, C) / max(n, 1)
            p = h // (S * S)
            alive[h] = sup[h, pa[p]] and sup[h, pb[p]]
            key[h] = nsup[h] * key_scale - (cost[h] + img[b, p, (h // S) % S, h % S])
        # Selection: the best hypothesis claims its blobs; the others are recounted.
        for c in range(C):
            for s in range(S):
                claimed[c, s] = False
        rounds = 0
        for k in range(K):
            cand_ok[b, k] = False
            for c in range(C):
                cand_slot[b, k, c] = -1
        for k in range(K):
            best = -1
            bk = -np.inf
            for h in range(H):
                if alive[h] and (best < 0 or key[h] > bk):
                    best = h
                    bk = key[h]
            if best < 0:
                break
            cand_ok[b, k] = True
            rounds = k + 1
            for c in range(C):
                if sup[best, c]:
                    cand_slot[b, k, c] = arg[best, c]
            if k == K - 1:
                break
            for c in range(C):
                if sup[best, c]:
                    claimed[c, arg[best, c]] = True
            any_alive = False
            for h in range(H):
                if not alive[h]:
                    continue
                p = h // (S * S)
                i = (h // S) % S
                j = h % S
                dx = Xh[h, 0] - Xh[best, 0]
                dy = Xh[h, 1] - Xh[best, 1]
                dz = Xh[h, 2] - Xh[best, 2]
                if claimed[pa[p], i] or claimed[pb[p], j] or dx * dx + dy * dy + dz * dz < dup_r2:
                    alive[h] = False
                    continue
                # recounted only when a camera's nearest blob was claimed: else its
                # nearest blobs, support and key stay what they were (the claimed blobs
                # set to inf before a later recount, as if set now)
                hit = False
                for c in range(C):
                    if claimed[c, arg[h, c]]:
                        hit = True
                        break
                if hit:
                    for c in range(C):
                        for s in range(S):
                            if claimed[c, s]:
                                e[h, c, s] = np.inf
                    _support(e, h, gate, arg, sup, nsup, cost, ek)
                    key[h] = nsup[h] * key_scale - (cost[h] + img[b, p, i, j])
                    alive[h] = sup[h, pa[p]] and sup[h, pb[p]]
                any_alive = any_alive or alive[h]
            if not any_alive:
                break
        n_rounds[b] = rounds
        # Re-triangulate every candidate from its supporting views; nearest blobs.
        for c in range(C):
            conflict[b, c] = False
        for k in range(K):
            for m in range(3):
                Xr[b, k, m] = 0.0
            vr[b, k] = False
            for c in range(C):
                er[b, k, c] = np.inf
                assign[b, k, c] = -1
                for s in range(S):
                    e2[b, k, c, s] = np.inf
            if k >= rounds:
                continue
            for c in range(C):
                sl = cand_slot[b, k, c]
                have[c] = sl >= 0
                xyv[c, 0] = X[b, c, max(sl, 0), 0]
                xyv[c, 1] = X[b, c, max(sl, 0), 1]
            ok = _triangulate(R, t, focal, xyv, have, min_depth, Xk, ek)
            ok = ok and cand_ok[b, k]
            vr[b, k] = ok
            for m in range(3):
                Xr[b, k, m] = Xk[m]
            for c in range(C):
                er[b, k, c] = ek[c]
            if not ok:
                continue
            for c in range(C):
                front = _project(R, t, Xk, c, min_depth, q)
                if not front:
                    continue
                mw = np.inf
                a = -1
                for s in range(S):
                    if V[b, c, s]:
                        ex = q[0] - X[b, c, s, 0]
                        ey = q[1] - X[b, c, s, 1]
                        v = math.sqrt(ex * ex + ey * ey) * focal[c]
                        e2[b, k, c, s] = v
                        if v < wide and v < mw:
                            mw = v
                            a = s
                assign[b, k, c] = a
        for c in range(C):
            for s in range(S):
                taken[s] = 0
            for k in range(rounds):
                if assign[b, k, c] >= 0:
                    taken[assign[b, k, c]] += 1
            for s in range(S):
                if taken[s] > 1:
                    conflict[b, c] = True


# Long: the rest of step 5 for one frame, as in _dense_match after the Hungarian step.
@compiled.njit(cache=True, nogil=True, error_model='numpy')
def dense_finish(
    R,
    t,
    focal,
    X,
    gate,
    min_depth,
    dup_r2,
    cand_slot,
    n_rounds,
    Xr,
    vr,
    er,
    e2,
    assign,
    out_ok,
    out_X,
    out_rms,
):
    """The assignment gated, final triangulation, worst view dropped once, duplicates.

    Args: as :func:`dense_candidates` wrote them (``assign`` after the caller's
    Hungarian step). Outputs (written): ``out_ok`` (B, K), ``out_X`` (B, K, 3) mm,
    ``assign`` (B, K, C) final (-1 = none), ``out_rms`` (B, K) ideal px.
    """
    B, C, S, _ = X.shape
    K = out_ok.shape[1]
    xyv = np.empty((C, 2))
    have = np.empty(C, np.bool_)
    Xk = np.empty(3)
    ek = np.empty(C)
    vf = np.empty(K, np.bool_)
    okf = np.empty(K, np.bool_)
    nvv = np.empty(K, np.int64)
    for b in range(B):
        rounds = n_rounds[b]
        for k in range(K):
            out_ok[b, k] = False
            out_rms[b, k] = 0.0
            for m in range(3):
                out_X[b, k, m] = 0.0
            vf[k] = False
            okf[k] = False
            nvv[k] = 0
        for k in range(rounds):
            changed = False
            for c in range(C):
                a = assign[b, k, c]
                if e2[b, k, c, max(a, 0)] >= gate:
                    a = -1
                    assign[b, k, c] = -1
                if a != cand_slot[b, k, c]:
                    changed = True
            vf[k] = vr[b, k]
            if vr[b, k] and changed:
                for c in range(C):
                    a = assign[b, k, c]
                    have[c] = a >= 0
                    xyv[c, 0] = X[b, c, max(a, 0), 0]
                    xyv[c, 1] = X[b, c, max(a, 0), 1]
                vf[k] = _triangulate(R, t, focal, xyv, have, min_depth, Xk, ek)
                for m in range(3):
                    Xr[b, k, m] = Xk[m]
                for c in range(C):
                    er[b, k, c] = ek[c]
            nv = 0
            wc = 0
            worst = -np.inf
            for c in range(C):
                w = er[b, k, c] if assign[b, k, c] >= 0 else -1.0
                if assign[b, k, c] >= 0:
                    nv += 1
                if w > worst:
                    worst = w
                    wc = c
            if worst >= gate and nv > 2 and vf[k]:
                assign[b, k, wc] = -1
                for c in range(C):
                    a = assign[b, k, c]
                    have[c] = a >= 0
                    xyv[c, 0] = X[b, c, max(a, 0), 0]
                    xyv[c, 1] = X[b, c, max(a, 0), 1]
                vf[k] = _triangulate(R, t, focal, xyv, have, min_depth, Xk, ek)
                for m in range(3):
                    Xr[b, k, m] = Xk[m]
                for c in range(C):
                    er[b, k, c] = ek[c]
            nv = 0
            within = True
            for c in range(C):
                if assign[b, k, c] >= 0:
                    nv += 1
                    if not er[b, k, c] < gate:
                        within = False
            nvv[k] = nv
            okf[k] = vf[k] and nv >= 2 and within
        # Two candidates that converged onto one marker: keep the better supported one.
        for k in range(rounds):
            keep = okf[k]
            if keep:
                for k2 in range(rounds):
                    if k2 == k or not okf[k2]:
                        continue
                    dx = Xr[b, k, 0] - Xr[b, k2, 0]
                    dy = Xr[b, k, 1] - Xr[b, k2, 1]
                    dz = Xr[b, k, 2] - Xr[b, k2, 2]
                    if dx * dx + dy * dy + dz * dz < dup_r2 and (
                        nvv[k2] > nvv[k] or (nvv[k2] == nvv[k] and k < k2)
                    ):
                        keep = False
                        break
            out_ok[b, k] = keep
        for k in range(rounds):
            if not out_ok[b, k]:
                for c in range(C):
                    assign[b, k, c] = -1
                continue
            nv = 0
            for c in range(C):
                if assign[b, k, c] >= 0:
                    ek[c] = er[b, k, c] * er[b, k, c]
                    nv += 1
                else:
                    ek[c] = 0.0
            out_rms[b, k] = math.sqrt(_sum(ek, C) / max(nv, 1))
            for m in range(3):
                out_X[b, k, m] = Xr[b, k, m]


@compiled.njit(cache=True, nogil=True, error_model='numpy')
def finish_frames(
    R, t, focal, K, dist, distorted, size, fpos, uv_px, xy_n, ok, partner, order, track_id,
    slot_rows, X, point_measured, point_filled, gate_px, merge_px, min_depth, wand_mm,
    wand_tol_mm, uv, measured, filled, length, length_ok, wand_valid, counts, row_reason,
    row_track, row_slot,
):  # fmt: skip
    """Step 7 and the per-frame accounting of ``streaming._finish`` for F frames.

    The same values as the numpy reference: the slots' normalised projections (``front``:
    depth above ``min_depth``), merged views (two live markers within ``merge_px`` in a
    camera, one blob between them), measured views' pixels, gap-filled views (each
    camera's distortion and ``K``, inside the image), blob reasons and each blob's track
    and slot (``order``: input row of each sorted row), wand length and the reason counts.

    Args:
        fpos (N,), uv_px (N, 2), xy_n (N, 2), ok (N,), partner (N,): the sorted rows.
        track_id (F, M), slot_rows (F, M, C) (modified: merged views set to -1), X (F, M, 3)
            mm, point_measured (F, M), point_filled (F, M): the tracker's slots.
        wand_mm: the wand length, NaN = unknown.
        uv (F, M, C, 2), measured, filled (F, M, C), length (F,), length_ok, wand_valid
            (F,), counts (F, 4), row_reason, row_track, row_slot (N,): written.
    """
    F, M, C = slot_rows.shape
    N = fpos.shape[0]
    xy = np.empty((M, C, 2))
    front = np.empty((M, C), dtype=np.bool_)
    merged = np.zeros((M, C), dtype=np.bool_)
    live = np.empty(M, dtype=np.bool_)
    reason = np.empty(N, dtype=np.int8)
    track_s = np.full(N, -1, dtype=np.int64)
    slot_s = np.full(N, -1, dtype=np.int64)
    for i in range(N):
        reason[i] = 1 if ok[i] and partner[i] else 3  # ghost, else unmatched
    for f in range(F):
        for m in range(M):
            live[m] = track_id[f, m] >= 0 and (point_measured[f, m] or point_filled[f, m])
            for c in range(C):
                front[m, c] = _project(R, t, X[f, m], c, min_depth, xy[m, c])
                merged[m, c] = False
        if M >= 2:
            for k in range(M):
                for k2 in range(M):
                    if k2 == k or not (live[k] and live[k2]):
                        continue
                    for c in range(C):
                        if not (front[k, c] and front[k2, c]):
                            continue
                        if slot_rows[f, k, c] < 0 or slot_rows[f, k2, c] >= 0:
                            continue
                        sep = math.hypot(xy[k, c, 0] - xy[k2, c, 0], xy[k, c, 1] - xy[k2, c, 1])
                        if not sep * focal[c] < merge_px:
                            continue
                        r = slot_rows[f, k, c]
                        e = math.hypot(xy_n[r, 0] - xy[k2, c, 0], xy_n[r, 1] - xy[k2, c, 1])
                        if e * focal[c] < gate_px:
                            merged[k, c] = True
        for m in range(M):
            for c in range(C):
                if merged[m, c]:
                    reason[slot_rows[f, m, c]] = 2
                    slot_rows[f, m, c] = -1
        for m in range(M):
            for c in range(C):
                r = slot_rows[f, m, c]
                measured[f, m, c] = r >= 0
                filled[f, m, c] = False
                uv[f, m, c, 0] = 0.0
                uv[f, m, c, 1] = 0.0
                if r >= 0:
                    uv[f, m, c, 0] = uv_px[r, 0]
                    uv[f, m, c, 1] = uv_px[r, 1]
                elif live[m] and front[m, c]:
                    x = xy[m, c, 0]
                    y = xy[m, c, 1]
                    if distorted[c]:
                        d = dist[c]
                        x, y = distort(x, y, d[0], d[1], d[2], d[3], d[4])
                    u = K[c, 0, 0] * x + K[c, 0, 1] * y + K[c, 0, 2]
                    v = K[c, 1, 1] * y + K[c, 1, 2]
                    if -0.5 <= u <= size[c, 0] - 0.5 and -0.5 <= v <= size[c, 1] - 0.5:
                        filled[f, m, c] = True
                        uv[f, m, c, 0] = u
                        uv[f, m, c, 1] = v
        for m in range(M):
            for c in range(C):
                r = slot_rows[f, m, c]
                if r >= 0:
                    reason[r] = 0
                    track_s[r] = track_id[f, m]
                    slot_s[r] = m
        length[f] = 0.0
        length_ok[f] = True
        wand_valid[f] = False
        if M == 2:
            both = point_measured[f, 0] and point_measured[f, 1]
            d0 = X[f, 1, 0] - X[f, 0, 0]
            d1 = X[f, 1, 1] - X[f, 0, 1]
            d2 = X[f, 1, 2] - X[f, 0, 2]
            dd = math.sqrt(d0 * d0 + d1 * d1 + d2 * d2)
            if both:
                length[f] = dd
                if not math.isnan(wand_mm):
                    length_ok[f] = abs(dd - wand_mm) <= wand_tol_mm
            wand_valid[f] = both and length_ok[f]
    for f in range(F):
        for j in range(4):
            counts[f, j] = 0
    for i in range(N):
        counts[fpos[i], reason[i]] += 1
        row_reason[order[i]] = reason[i]
        row_track[order[i]] = track_s[i]
        row_slot[order[i]] = slot_s[i]


@compiled.njit(cache=True, nogil=True, error_model='numpy')
def _before(cam, uv, i, j):
    """Row ``i`` sorts before row ``j`` by (camera, u, v), NaN last (``numpy.lexsort``)."""
    if cam[i] != cam[j]:
        return cam[i] < cam[j]
    for k in range(2):
        a = uv[i, k]
        b = uv[j, k]
        if a < b or (math.isnan(b) and not math.isnan(a)):
            return True
        if b < a or (math.isnan(a) and not math.isnan(b)):
            return False
    return False


@compiled.njit(cache=True, nogil=True, error_model='numpy')
def prepare_frame(
    cam_in, uv_in, K, dist, distorted, size, max_blobs, max_iter, tol, order, cam, uv, xy,
    uvi, ok, rank,
):  # fmt: skip
    """``assignment._prepare`` of one pushed frame: sort, undistort, rank (n blobs).

    The same values as the numpy reference: rows in a stable (camera, u, v) order; ``ok``
    inside the image, finite after undistortion (``K^-1``, then the Newton inversion of
    :func:`~mocap_calib.core.geometry.kernels.undistort_rows` over the same rows at
    once: its stop test is over the batch) and within ``max_blobs`` of its camera.

    Args:
        cam_in (n,), uv_in (n, 2): rig camera and centroid (px) of each input row.
        max_iter, tol: the Newton settings of ``camera.undistort_normalized``.
        order, cam, rank (n,) int64, uv, xy, uvi (n, 2), ok (n,): written (sorted rows).
    """
    n = cam_in.shape[0]
    for i in range(n):
        order[i] = i
    for i in range(1, n):  # stable insertion sort: a frame has a few blobs per camera
        r = order[i]
        j = i - 1
        while j >= 0 and _before(cam_in, uv_in, r, order[j]):
            order[j + 1] = order[j]
            j -= 1
        order[j + 1] = r
    n_dist = 0
    for i in range(n):
        r = order[i]
        c = cam_in[r]
        cam[i] = c
        u = uv_in[r, 0]
        v = uv_in[r, 1]
        uv[i, 0] = u
        uv[i, 1] = v
        ok[i] = -0.5 <= u <= size[c, 0] - 0.5 and -0.5 <= v <= size[c, 1] - 0.5
        xy[i, 0] = 0.0
        xy[i, 1] = 0.0
        if ok[i]:
            y = (v - K[c, 1, 2]) / K[c, 1, 1]
            xy[i, 0] = (u - K[c, 0, 2] - K[c, 0, 1] * y) / K[c, 0, 0]
            xy[i, 1] = y
            if distorted[c]:
                n_dist += 1
    if n_dist:
        sel = np.empty(n_dist, dtype=np.int64)
        xy_d = np.empty((n_dist, 2))
        coef = np.empty((n_dist, 5))
        j = 0
        for i in range(n):
            if ok[i] and distorted[cam[i]]:
                sel[j] = i
                xy_d[j, 0] = xy[i, 0]
                xy_d[j, 1] = xy[i, 1]
                coef[j] = dist[cam[i]]
                j += 1
        out = np.empty((n_dist, 2))
        undistort_rows(xy_d, coef, max_iter, tol, out)
        for j in range(n_dist):
            xy[sel[j], 0] = out[j, 0]
            xy[sel[j], 1] = out[j, 1]
    count = 0
    for i in range(n):
        c = cam[i]
        if ok[i] and not (math.isfinite(xy[i, 0]) and math.isfinite(xy[i, 1])):
            ok[i] = False
        if not ok[i]:
            xy[i, 0] = 0.0
            xy[i, 1] = 0.0
        uvi[i, 0] = K[c, 0, 0] * xy[i, 0] + K[c, 0, 1] * xy[i, 1] + K[c, 0, 2]
        uvi[i, 1] = K[c, 1, 1] * xy[i, 1] + K[c, 1, 2]
        if i == 0 or c != cam[i - 1]:
            count = 0
        rank[i] = -1
        if ok[i]:
            rank[i] = count
            count += 1
            if rank[i] >= max_blobs:
                ok[i] = False


@compiled.njit(cache=True, nogil=True, error_model='numpy')
def track_all(
    frame, last, vel, last_seen, updates, cand_w_mm, cand_ok, gate_mm, growth_mm, max_gap,
    alpha, beta, sel,
):  # fmt: skip
    """``Tracker._step_tracked``: every one of the M live tracks takes a candidate.

    The constant-velocity predictions, the gated Hungarian assignment on the 3D distance
    over the gate (``assign_gated`` with gate 1, by
    :func:`~mocap_calib.core.geometry.kernels.assign_rows`) and the alpha-beta update,
    as the numpy reference. Returns False, with nothing changed, when the frame is not
    such a frame (a track over ``max_gap``, fewer candidates than tracks, one beyond its
    gate); else True with ``sel`` (M,) the candidate of each track and the state
    (``last``, ``vel`` (M, 3) mm, mm/frame; ``last_seen``, ``updates`` (M,)) updated.
    """
    M = last.shape[0]
    gap = np.empty(M, dtype=np.int64)
    for m in range(M):
        gap[m] = frame - last_seen[m]
        if gap[m] - 1 > max_gap:
            return False
    n_ok = 0
    for k in range(cand_ok.shape[0]):
        if cand_ok[k]:
            n_ok += 1
    if n_ok < M:
        return False
    ok_idx = np.empty(n_ok, dtype=np.int64)
    j = 0
    for k in range(cand_ok.shape[0]):
        if cand_ok[k]:
            ok_idx[j] = k
            j += 1
    pred = np.empty((M, 3))
    cost = np.empty((M, n_ok))
    clipped = np.empty((M, n_ok))
    for m in range(M):
        g = float(gap[m])
        for d in range(3):
            pred[m, d] = last[m, d] + vel[m, d] * g
        gate = gate_mm + growth_mm * float(gap[m] - 1)
        for j in range(n_ok):
            k = ok_idx[j]
            d0 = pred[m, 0] - cand_w_mm[k, 0]
            d1 = pred[m, 1] - cand_w_mm[k, 1]
            d2 = pred[m, 2] - cand_w_mm[k, 2]
            cost[m, j] = math.sqrt(d0 * d0 + d1 * d1 + d2 * d2) / gate
            clipped[m, j] = cost[m, j] if cost[m, j] < 1.0 else 1.0
    col4row = np.empty(M, dtype=np.int64)
    if not assign_rows(clipped, col4row):
        return False
    for m in range(M):
        if not cost[m, col4row[m]] < 1.0:
            return False
    for m in range(M):
        k = ok_idx[col4row[m]]
        sel[m] = k
        dt = float(gap[m])
        first = updates[m] == 0
        for d in range(3):
            p = cand_w_mm[k, d]
            resid = p - pred[m, d]
            if first:
                vel[m, d] = (p - last[m, d]) / dt
                last[m, d] = p
            else:
                vel[m, d] = vel[m, d] + beta * resid / dt
                last[m, d] = pred[m, d] + alpha * resid
        last_seen[m] = frame
        updates[m] += 1
    return True


@compiled.njit(cache=True, nogil=True, error_model='numpy')
def track_run(
    frames, start, after, last, vel, last_seen, updates, cand_w_mm, cand_ok, gate_mm,
    growth_mm, max_gap, alpha, beta, sel,
):  # fmt: skip
    """:func:`track_all` on frames ``start, start + 1, ...`` of a take while each is such
    a frame: ``Tracker.step`` of each, in one call (a wand take's frames are nearly all
    common frames; stepped one by one from Python each cost ~10 us around the kernel).

    Args:
        frames: (F,) frame numbers; ``after``: the tracker's last frame (a frame must be
            larger than the one before it, else the run stops).
        cand_w_mm: (F, K, 3), ``cand_ok`` (F, K): every frame's candidates.
        sel: (F, M) written from row ``start`` on: the candidate of each track.

    Returns:
        The first frame index of the run that is not a common frame (F when none): the
        state is that after the frames before it, as :func:`track_all` leaves it.
    """
    prev = after
    i = start
    while i < frames.shape[0]:
        f = frames[i]
        if f <= prev:
            break
        if not track_all(
            f, last, vel, last_seen, updates, cand_w_mm[i], cand_ok[i], gate_mm, growth_mm,
            max_gap, alpha, beta, sel[i],
        ):  # fmt: skip
            break
        prev = f
        i += 1
    return i


@compiled.njit(cache=True, nogil=True, error_model='numpy')
def cross_view_frame(
    F, R, t, focal, pa, pb, cam, xy_n, uvi, ok, rank, S, img, epi_gate, gate, min_depth,
    dup_r2, key_scale, ridge, out_ok, out_X, out_rows, out_rms, partner_rows,
):  # fmt: skip
    """``assignment._cross_view`` of one pushed frame of C >= 3 cameras in one call.

    The frame's ``ok`` rows padded to S blobs per camera (slot ``rank``), then
    :func:`dense_candidates`, the Hungarian step of a camera where two candidates want
    one blob (``assign_gated`` on the squared errors within twice the gate, by
    :func:`~mocap_calib.core.geometry.kernels.assign_rows`) and :func:`dense_finish`, as
    ``_dense_match_compiled``; candidates' views and partner flags mapped back to rows.

    Args:
        cam, rank (N,), xy_n, uvi (N, 2), ok (N,): the frame's sorted rows.
        img: (1, P, S, S) the weighted image term of eq. 9.
        out_ok (1, K), out_X (1, K, 3), out_rows (1, K, C) row per camera (-1: none),
            out_rms (1, K), partner_rows (N,) (zeroed): written.
    """
    C = R.shape[0]
    N = cam.shape[0]
    K = out_ok.shape[1]
    X = np.zeros((1, C, S, 2))
    U = np.zeros((1, C, S, 2))
    V = np.zeros((1, C, S), dtype=np.bool_)
    Rd = np.full((C, S), -1, dtype=np.int64)
    for i in range(N):
        if ok[i]:
            c = cam[i]
            j = rank[i]
            X[0, c, j, 0] = xy_n[i, 0]
            X[0, c, j, 1] = xy_n[i, 1]
            U[0, c, j, 0] = uvi[i, 0]
            U[0, c, j, 1] = uvi[i, 1]
            V[0, c, j] = True
            Rd[c, j] = i
    cand_ok = np.empty((1, K), dtype=np.bool_)
    cand_slot = np.empty((1, K, C), dtype=np.int64)
    n_rounds = np.empty(1, dtype=np.int64)
    partner = np.empty((1, C, S), dtype=np.bool_)
    Xr = np.empty((1, K, 3))
    vr = np.empty((1, K), dtype=np.bool_)
    er = np.empty((1, K, C))
    e2 = np.empty((1, K, C, S))
    assign = np.empty((1, K, C), dtype=np.int64)
    conflict = np.empty((1, C), dtype=np.bool_)
    dense_candidates(
        F, R, t, focal, pa, pb, X, U, V, img, epi_gate, gate, min_depth, dup_r2, key_scale,
        ridge, cand_ok, cand_slot, n_rounds, partner, Xr, vr, er, e2, assign, conflict,
    )  # fmt: skip
    wide = 2.0 * gate
    k_b = n_rounds[0]
    for c in range(C):
        if not conflict[0, c]:
            continue
        for k in range(K):
            assign[0, k, c] = -1
        if k_b == 0 or S == 0:
            continue
        cost = np.empty((k_b, S))
        for k in range(k_b):
            for j in range(S):
                e = e2[0, k, c, j]
                cost[k, j] = e if e < wide else math.inf
        if k_b > S:  # fewer blobs than candidates: each blob gets a candidate
            m = np.empty((S, k_b))
            for j in range(S):
                for k in range(k_b):
                    m[j, k] = cost[k, j] if cost[k, j] < wide else wide
            col4row = np.empty(S, dtype=np.int64)
            assign_rows(m, col4row)
            for j in range(S):
                k = col4row[j]
                if cost[k, j] < wide:
                    assign[0, k, c] = j
        else:
            m = np.empty((k_b, S))
            for k in range(k_b):
                for j in range(S):
                    m[k, j] = cost[k, j] if cost[k, j] < wide else wide
            col4row = np.empty(k_b, dtype=np.int64)
            assign_rows(m, col4row)
            for k in range(k_b):
                j = col4row[k]
                if cost[k, j] < wide:
                    assign[0, k, c] = j
    dense_finish(
        R, t, focal, X, gate, min_depth, dup_r2, cand_slot, n_rounds, Xr, vr, er, e2,
        assign, out_ok, out_X, out_rms,
    )  # fmt: skip
    for k in range(K):
        for c in range(C):
            a = assign[0, k, c]
            out_rows[0, k, c] = Rd[c, a] if a >= 0 else -1
    for i in range(N):
        partner_rows[i] = False
    for c in range(C):
        for j in range(S):
            if partner[0, c, j]:
                partner_rows[Rd[c, j]] = True


def warm() -> None:
    """Compile (or load from numba's cache) the kernels: frames of three cameras.

    Called with a :class:`RigGeometry`'s own arrays (read-only ones among them), so the
    compiled signature is the one the matcher uses.
    """
    from mocap_calib.core.geometry.camera import Camera, Rig
    from mocap_calib.core.geometry.epipolar import RigGeometry
    from mocap_calib.core.matching.assignment import _dense_match_compiled
    from mocap_calib.core.matching.config import MatcherConfig

    K = np.array([[800.0, 0.0, 320.0], [0.0, 800.0, 240.0], [0.0, 0.0, 1.0]])
    cams = [
        Camera(f'warm{c}', 640, 480, K, np.zeros(5), np.eye(3), np.array([x, y, 1000.0]))
        for c, (x, y) in enumerate(((0.0, 0.0), (-200.0, 0.0), (0.0, -200.0)))
    ]
    geo = RigGeometry.from_rig(Rig(tuple(cams)))
    pts = np.array([[0.0, 0.0, 0.0], [10.0, 20.0, 30.0]])
    xy = geo.to_cameras(pts)  # (2, C, 3)
    X = np.transpose(xy[:, :, :2] / xy[:, :, 2:], (1, 0, 2))[None]  # (1, C, S, 2)
    U = X * 800.0 + np.array([320.0, 240.0])
    _dense_match_compiled(geo, MatcherConfig(), X, U, np.ones((1, 3, 2), dtype=bool))
    # Pushed frames: the single-frame kernels of streaming (finish_frames, ...); from the
    # second frame on the two tracks are live, so the tracker's common frame (track_all)
    # runs too, as on every frame of a wand take (without it a user's first calibrate
    # compiled track_all: its matching stage 2.8 s against 0.45 s on the second run).
    from mocap_calib.core.matching.streaming import Matcher
    from mocap_calib.core.observations import Observations

    rig = Rig(tuple(cams))
    uv = U[0].reshape(-1, 2)
    cam_idx = np.repeat(np.arange(3, dtype=np.int64), 2)
    for frozen in (False, True):  # a live message's arrays are read-only
        cam_idx.setflags(write=not frozen)
        uv.setflags(write=not frozen)
        matcher = Matcher(rig, MatcherConfig())
        for frame in range(3):
            frames = np.full(6, frame, dtype=np.int64)
            matcher.push(Observations(rig.names, frames, cam_idx, uv, np.full(6, -1)))
    # The tracker's general step (tracking: live tracks outside a run of common frames).
    seen, updates, sel = np.zeros(2, np.int64), np.ones(2, np.int64), np.empty(2, np.int64)
    cand = np.array([[0.5, 0.0, 0.0], [10.0, 20.0, 30.0]])
    track_all(
        1, np.zeros((2, 3)), np.zeros((2, 3)), seen, updates, cand, np.ones(2, dtype=bool),
        5.0, 1.0, 3, 0.5, 0.1, sel,
    )  # fmt: skip
