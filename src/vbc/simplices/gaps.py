"""Gaps between the kept simplices, found from their faces instead of by chance.

The union U of the kept simplices must cover the domain. A gap (a part of the domain outside U)
is bounded by faces of kept simplices, and beyond such a face, where the gap is, no other kept
simplex goes. So for every face f of every kept simplex s, this module takes the plane of f and
subtracts from f the cross-section of every other kept simplex that reaches beyond f (to the side
away from s): what is left of f are exactly the places where nothing covers the points just
beyond f. A point just beyond the largest piece left is a probe the coverage step then covers
(or, if it lies outside the domain, skips: faces on the domain's boundary have nothing beyond
them), and the build checks that face again in its next round.

Random probes just outside the faces (:func:`vbc.simplices.prune.hole_probes`, which the build
still runs first: they are cheap and find most holes) pass over gaps that lie flat against a
face: after them, 1 to 17 in 1,000,000 interior points of the armadillo, a 451-vertex sphere, a
576-vertex torus and 441- and 1,000-vertex decimated cages lay in no kept simplex, and none after
the gap rounds (bench/bench_coverage.md). This check is exact up to
round-off: pieces smaller than ``MIN_PIECE`` of their face count as covered, and a face whose
pieces outgrow the fixed buffers gets a probe at a random point of it instead.

Why by hand: this is polygon clipping (a convex polygon minus convex polygons, in the plane of
each of 10^4-10^5 faces, against the few hundred simplices near it), which needs to run compiled;
no maintained Python library clips polygons in bulk from numba (shapely's GEOS calls are per
polygon and would take minutes here).
"""
from __future__ import annotations

import math

import numba as nb
import numpy as np

from .locate import SNAP_TOL, SimplexLocator

PROBE_DEPTH = 2 * SNAP_TOL
"""Barycentric depth of a gap probe beyond its face: a gap thinner than the snap band is harmless
(inference takes the nearest simplices there)."""
MIN_PIECE = 1e-9
"""Pieces of a face with less than this share of its area (or width) count as covered (round-off
along shared edges)."""
PLANE_TOL = 1e-12
"""Distance (unit frame) within which a corner counts as on a face's plane."""
MAXP = 128
"""Uncovered pieces one face may have while it is being clipped (more: random probes instead)."""
MAX_OUT = 8
"""Probes one face emits (one per piece left; a face with more pieces is checked again)."""
MAX_SECTIONS = 4096
"""Cross-sections of other simplices one face may meet (more: random probes instead)."""
MAXV = 16
"""Corners one piece may have."""


@nb.njit(cache=True, inline="always")
def _area(P, n):
    a = 0.0
    for k in range(n):
        j = (k + 1) % n
        a += P[k, 0] * P[j, 1] - P[j, 0] * P[k, 1]
    return 0.5 * a


@nb.njit(cache=True, inline="always")
def _perimeter(P, n):
    s = 0.0
    for k in range(n):
        j = (k + 1) % n
        s += math.hypot(P[j, 0] - P[k, 0], P[j, 1] - P[k, 1])
    return s


@nb.njit(cache=True, inline="always")
def _cell_range(f0, f1, lo, cell, res, c0, c1):
    """Per axis, the first and last grid cell (c0, c1) that the box [f0, f1] meets (clamped)."""
    for k in range(f0.shape[0]):
        c0[k] = min(max(int(np.floor((f0[k] - lo[k]) / cell)), 0), res - 1)
        c1[k] = min(max(int(np.floor((f1[k] - lo[k]) / cell)), 0), res - 1)


@nb.njit(cache=True)
def _clip_half(P, n, ax, ay, bx, by, keep_left, out):
    """Clip the convex polygon P[:n] (CCW) to the left (or right) of the line a -> b; write the
    result to out and return its corner count (0: empty; -1: more than MAXV corners)."""
    m = 0
    for k in range(n):
        j = (k + 1) % n
        sk = (bx - ax) * (P[k, 1] - ay) - (by - ay) * (P[k, 0] - ax)
        sj = (bx - ax) * (P[j, 1] - ay) - (by - ay) * (P[j, 0] - ax)
        if not keep_left:
            sk, sj = -sk, -sj
        if sk >= 0:
            if m >= MAXV:
                return -1
            out[m, 0] = P[k, 0]
            out[m, 1] = P[k, 1]
            m += 1
        if (sk > 0 and sj < 0) or (sk < 0 and sj > 0):  # a corner on the line is kept once, above
            t = sk / (sk - sj)
            if m >= MAXV:
                return -1
            out[m, 0] = P[k, 0] + t * (P[j, 0] - P[k, 0])
            out[m, 1] = P[k, 1] + t * (P[j, 1] - P[k, 1])
            m += 1
    return m


@nb.njit(cache=True)
def _section_3d(V, t, a, n, u, w, T, Q, d, pts, ang, tmp):
    """Cross-section (CCW in the face's (u, w) coordinates) of tetrahedron t with the plane through
    a with normal n, if t reaches beyond the plane (to +n) and the section may overlap the face
    T (3, 2) (CCW, same coordinates; 0 when a side of T separates them); its corner count (0:
    none). d (4,), pts (6, 3), ang (6,), tmp (6, 2): scratch."""
    hi = -1e300
    lo = 1e300
    for k in range(4):
        x = t[k]
        d[k] = (V[x, 0] - a[0]) * n[0] + (V[x, 1] - a[1]) * n[1] + (V[x, 2] - a[2]) * n[2]
        hi = max(hi, d[k])
        lo = min(lo, d[k])
    if hi <= PLANE_TOL or lo > PLANE_TOL:
        return 0
    # scalar arithmetic throughout: array expressions here would allocate a temporary for each of
    # the millions of sections a big kept set has
    m = 0
    for k in range(4):
        if abs(d[k]) <= PLANE_TOL:
            for c in range(3):
                pts[m, c] = V[t[k], c]
            m += 1
    for k in range(4):
        for j in range(k + 1, 4):
            if (d[k] < -PLANE_TOL and d[j] > PLANE_TOL) or (d[k] > PLANE_TOL and d[j] < -PLANE_TOL):
                s = d[k] / (d[k] - d[j])
                for c in range(3):
                    pts[m, c] = V[t[k], c] + s * (V[t[j], c] - V[t[k], c])
                m += 1
    if m < 3:
        return 0
    # 2D coordinates, ordered by angle around their mean (at most 4 points of a convex section)
    cx = 0.0
    cy = 0.0
    for k in range(m):
        y0 = pts[k, 0] - a[0]
        y1 = pts[k, 1] - a[1]
        y2 = pts[k, 2] - a[2]
        Q[k, 0] = y0 * u[0] + y1 * u[1] + y2 * u[2]
        Q[k, 1] = y0 * w[0] + y1 * w[1] + y2 * w[2]
        cx += Q[k, 0]
        cy += Q[k, 1]
    for e in range(3):  # no overlap with the face (a side of it separates them): no section
        g = (e + 1) % 3
        ex = T[g, 0] - T[e, 0]
        ey = T[g, 1] - T[e, 1]
        sep = True
        for k in range(m):
            if ex * (Q[k, 1] - T[e, 1]) - ey * (Q[k, 0] - T[e, 0]) > 0:
                sep = False
                break
        if sep:
            return 0
    cx /= m
    cy /= m
    for k in range(m):
        ang[k] = math.atan2(Q[k, 1] - cy, Q[k, 0] - cx)
        tmp[k, 0] = Q[k, 0]
        tmp[k, 1] = Q[k, 1]
    for k in range(m):  # insertion order by angle (m <= 6)
        r = 0
        for j in range(m):
            if ang[j] < ang[k] or (ang[j] == ang[k] and j < k):
                r += 1
        Q[r, 0] = tmp[k, 0]
        Q[r, 1] = tmp[k, 1]
    return m


@nb.njit(cache=True)
def _face_gaps_3d(V, S, lo, cell, res, ptr, items, blo, bhi, s, i, stamp, mark, pieces, cnt, buf, Q, secs, nsec,
                  sarea, scratch, out):
    """Probes (into out (MAX_OUT, 3)) just beyond the parts of the face of simplex s opposite its
    corner i that no other simplex covers beyond, one per part; returns the number of parts (the
    first MAX_OUT get a probe; -1: the buffers overflowed)."""
    f = np.empty(3, np.int64)
    m = 0
    for k in range(4):
        if k != i:
            f[m] = S[s, k]
            m += 1
    a = V[f[0]]
    b = V[f[1]]
    c = V[f[2]]
    e1 = b - a
    e2 = c - a
    n = np.array([e1[1] * e2[2] - e1[2] * e2[1], e1[2] * e2[0] - e1[0] * e2[2], e1[0] * e2[1] - e1[1] * e2[0]])
    nn = math.sqrt(n[0] ** 2 + n[1] ** 2 + n[2] ** 2)
    if nn == 0.0:
        return 0
    n /= nn
    opp = V[S[s, i]] - a
    if opp[0] * n[0] + opp[1] * n[1] + opp[2] * n[2] > 0:
        n = -n  # n points away from s
    L = math.sqrt(e1[0] ** 2 + e1[1] ** 2 + e1[2] ** 2)
    u = e1 / L
    w = np.array([n[1] * u[2] - n[2] * u[1], n[2] * u[0] - n[0] * u[2], n[0] * u[1] - n[1] * u[0]])
    # the face in (u, w), CCW
    cnt[0] = 3
    pieces[0, 0, 0] = 0.0
    pieces[0, 0, 1] = 0.0
    pieces[0, 1, 0] = L
    pieces[0, 1, 1] = 0.0
    pieces[0, 2, 0] = e2[0] * u[0] + e2[1] * u[1] + e2[2] * u[2]
    pieces[0, 2, 1] = e2[0] * w[0] + e2[1] * w[1] + e2[2] * w[2]
    if _area(pieces[0], 3) < 0:
        for k in range(2):
            pieces[0, 1, k], pieces[0, 2, k] = pieces[0, 2, k], pieces[0, 1, k]
    tri = pieces[0, :3].copy()
    area_f = abs(_area(pieces[0], 3))
    min_area = MIN_PIECE * area_f
    min_width = MIN_PIECE * math.sqrt(area_f)
    npc = 1
    # the sections of the simplices in the grid cells the face's bounding box meets, largest first
    f0 = np.empty(3)
    f1 = np.empty(3)
    for k in range(3):
        f0[k] = min(a[k], min(b[k], c[k]))
        f1[k] = max(a[k], max(b[k], c[k]))
    c0 = np.empty(3, np.int64)
    c1 = np.empty(3, np.int64)
    _cell_range(f0, f1, lo, cell, res, c0, c1)
    d4, pts, ang, tmp = scratch
    # only the cells that can meet the face itself: those its plane crosses, inside the prism over
    # it (conservative box tests at each cell's centre). A simplex is listed in every cell it can
    # meet, so one whose section overlaps the face is listed in one of these; the face's bounding
    # box alone holds up to res times more cells for a face slanted across the domain
    half = 0.5 * cell * (1 + 1e-6)
    slab = half * (abs(n[0]) + abs(n[1]) + abs(n[2])) + 1e-9
    en = np.empty((3, 3))  # inward in-plane normals of the face's edges (a->b, b->c, c->a)
    eo = np.empty((3, 3))
    esl = np.empty(3)
    ctr = (a + b + c) / 3.0
    for k in range(3):
        p0 = a if k == 0 else (b if k == 1 else c)
        p1 = b if k == 0 else (c if k == 1 else a)
        ed = p1 - p0
        mx = n[1] * ed[2] - n[2] * ed[1]
        my = n[2] * ed[0] - n[0] * ed[2]
        mz = n[0] * ed[1] - n[1] * ed[0]
        if mx * (ctr[0] - p0[0]) + my * (ctr[1] - p0[1]) + mz * (ctr[2] - p0[2]) < 0:
            mx, my, mz = -mx, -my, -mz
        en[k, 0] = mx
        en[k, 1] = my
        en[k, 2] = mz
        eo[k] = p0
        esl[k] = half * (abs(mx) + abs(my) + abs(mz)) * (1 + 1e-6) + 1e-9 * (abs(mx) + abs(my) + abs(mz) + 1.0)
    ns = 0
    for z in range(c0[2], c1[2] + 1):
        for y in range(c0[1], c1[1] + 1):
            for x in range(c0[0], c1[0] + 1):
                cx = lo[0] + (x + 0.5) * cell
                cy = lo[1] + (y + 0.5) * cell
                cz = lo[2] + (z + 0.5) * cell
                if abs((cx - a[0]) * n[0] + (cy - a[1]) * n[1] + (cz - a[2]) * n[2]) > slab:
                    continue
                off = False
                for k in range(3):
                    if (cx - eo[k, 0]) * en[k, 0] + (cy - eo[k, 1]) * en[k, 1] + (cz - eo[k, 2]) * en[k, 2] \
                            < -esl[k]:
                        off = True
                        break
                if off:
                    continue
                cid = x + res * (y + res * z)
                for q in range(ptr[cid], ptr[cid + 1]):
                    t = items[q]
                    if t == s or stamp[t] == mark:
                        continue
                    stamp[t] = mark
                    if blo[t, 0] > f1[0] or blo[t, 1] > f1[1] or blo[t, 2] > f1[2] or \
                            bhi[t, 0] < f0[0] or bhi[t, 1] < f0[1] or bhi[t, 2] < f0[2]:
                        continue
                    nq = _section_3d(V, S[t], a, n, u, w, tri, Q, d4, pts, ang, tmp)
                    if nq < 3:
                        continue
                    if ns >= secs.shape[0]:
                        return -1
                    secs[ns, :nq] = Q[:nq]
                    nsec[ns] = nq
                    sarea[ns] = -_area(Q, nq)
                    ns += 1
    order = np.argsort(sarea[:ns])
    cur = np.empty((MAXV, 2))  # the piece being cut (one buffer for every section and piece)
    for oi in range(ns):
        sq = order[oi]
        nq = nsec[sq]
        Qs = secs[sq]
        qx0 = Qs[:nq, 0].min()
        qx1 = Qs[:nq, 0].max()
        qy0 = Qs[:nq, 1].min()
        qy1 = Qs[:nq, 1].max()
        # subtract the section from every piece it overlaps
        nn2 = 0
        for p in range(npc):
            ncur = cnt[p]
            px0 = pieces[p, :ncur, 0].min()
            px1 = pieces[p, :ncur, 0].max()
            py0 = pieces[p, :ncur, 1].min()
            py1 = pieces[p, :ncur, 1].max()
            if px0 >= qx1 or qx0 >= px1 or py0 >= qy1 or qy0 >= py1:
                if nn2 >= MAXP:
                    return -1
                buf[2 + nn2, :ncur] = pieces[p, :ncur]
                cnt[MAXP + nn2] = ncur
                nn2 += 1
                continue
            cur[:ncur] = pieces[p, :ncur]
            first = nn2
            for e in range(nq):
                g = (e + 1) % nq
                k_out = _clip_half(cur, ncur, Qs[e, 0], Qs[e, 1], Qs[g, 0], Qs[g, 1], False, buf[0])
                if k_out < 0:
                    return -1
                if k_out >= 3:
                    ar = _area(buf[0], k_out)
                    if ar > min_area and ar > min_width * _perimeter(buf[0], k_out) * 0.5:
                        if nn2 >= MAXP:
                            return -1
                        buf[2 + nn2, :k_out] = buf[0, :k_out]
                        cnt[MAXP + nn2] = k_out
                        nn2 += 1
                k_in = _clip_half(cur, ncur, Qs[e, 0], Qs[e, 1], Qs[g, 0], Qs[g, 1], True, buf[1])
                if k_in < 0:
                    return -1
                if k_in < 3:  # the section misses the piece: keep it whole, not cut along the lines
                    nn2 = first  # of the section's edges (which only multiplies the pieces)
                    if nn2 >= MAXP:
                        return -1
                    buf[2 + nn2, :cnt[p]] = pieces[p, :cnt[p]]
                    cnt[MAXP + nn2] = cnt[p]
                    nn2 += 1
                    break
                cur[:k_in] = buf[1, :k_in]
                ncur = k_in
        for p in range(nn2):
            pieces[p, :cnt[MAXP + p]] = buf[2 + p, :cnt[MAXP + p]]
            cnt[p] = cnt[MAXP + p]
        npc = nn2
        if npc == 0:
            return 0
    # a probe just beyond the centroid of each piece left (the first MAX_OUT), along the normal
    h = -(opp[0] * n[0] + opp[1] * n[1] + opp[2] * n[2])  # the height of s over the face
    for p in range(min(npc, MAX_OUT)):
        k = cnt[p]
        gx = 0.0
        gy = 0.0
        for j in range(k):
            gx += pieces[p, j, 0]
            gy += pieces[p, j, 1]
        gx /= k
        gy /= k
        for k2 in range(3):
            out[p, k2] = a[k2] + gx * u[k2] + gy * w[k2] + PROBE_DEPTH * h * n[k2]
    return npc


@nb.njit(parallel=True, cache=True)
def _gaps_3d(V, S, faces, lo, cell, res, ptr, items, blo, bhi, nthreads, out, counts):
    """For each (simplex, corner) in faces (m, 2): its gap probes into out (m, MAX_OUT, 3) and the
    number of uncovered parts into counts (m,) (-1: not resolved)."""
    m = faces.shape[0]
    for th in nb.prange(nthreads):
        stamp = np.full(S.shape[0], -1, np.int64)
        pieces = np.empty((MAXP, MAXV, 2))
        cnt = np.zeros(2 * MAXP, np.int64)
        buf = np.empty((MAXP + 2, MAXV, 2))
        Q = np.empty((6, 2))
        secs = np.empty((MAX_SECTIONS, 6, 2))
        nsec = np.empty(MAX_SECTIONS, np.int64)
        sarea = np.empty(MAX_SECTIONS)
        scratch = (np.empty(4), np.empty((6, 3)), np.empty(6), np.empty((6, 2)))
        for f in range(th, m, nthreads):
            counts[f] = _face_gaps_3d(V, S, lo, cell, res, ptr, items, blo, bhi, faces[f, 0], faces[f, 1], stamp, f,
                                      pieces, cnt, buf, Q, secs, nsec, sarea, scratch, out[f])


@nb.njit(parallel=True, cache=True)
def _gaps_2d(V, S, faces, lo, cell, res, ptr, items, blo, bhi, nthreads, out, counts):
    """2D: for each (triangle, corner) in faces, probes beyond the parts of the edge opposite that
    corner which no other triangle covers beyond (the edge minus the intervals where other
    triangles cross its line); out and counts as in :func:`_gaps_3d`."""
    m = faces.shape[0]
    for th in nb.prange(nthreads):
        stamp = np.full(S.shape[0], -1, np.int64)
        iv = np.empty((MAXP, 2))
        nv = np.empty((MAXP, 2))
        dd = np.empty(3)
        c0 = np.empty(2, np.int64)
        c1 = np.empty(2, np.int64)
        for f in range(th, m, nthreads):
            s, i = faces[f, 0], faces[f, 1]
            e0 = S[s, (i + 1) % 3]
            e1 = S[s, (i + 2) % 3]
            a = V[e0]
            b = V[e1]
            dx = b[0] - a[0]
            dy = b[1] - a[1]
            L = math.hypot(dx, dy)
            counts[f] = 0
            if L == 0.0:
                continue
            ux, uy = dx / L, dy / L
            nx, ny = -uy, ux
            oc = V[S[s, i]]
            if (oc[0] - a[0]) * nx + (oc[1] - a[1]) * ny > 0:
                nx, ny = -nx, -ny
            npc = 1
            iv[0, 0] = 0.0
            iv[0, 1] = L
            _cell_range(np.minimum(a, b), np.maximum(a, b), lo, cell, res, c0, c1)
            bad = False
            for y in range(c0[1], c1[1] + 1):
                for x in range(c0[0], c1[0] + 1):
                    cid = x + res * y
                    for q in range(ptr[cid], ptr[cid + 1]):
                        t = items[q]
                        if t == s or stamp[t] == f or npc == 0 or bad:
                            continue
                        stamp[t] = f
                        hi = -1e300
                        lw = 1e300
                        for k in range(3):
                            p = V[S[t, k]]
                            dd[k] = (p[0] - a[0]) * nx + (p[1] - a[1]) * ny
                            hi = max(hi, dd[k])
                            lw = min(lw, dd[k])
                        if hi <= PLANE_TOL or lw > PLANE_TOL:
                            continue
                        t0 = 1e300
                        t1 = -1e300
                        for k in range(3):
                            p = V[S[t, k]]
                            if abs(dd[k]) <= PLANE_TOL:
                                z = (p[0] - a[0]) * ux + (p[1] - a[1]) * uy
                                t0 = min(t0, z)
                                t1 = max(t1, z)
                            for j in range(k + 1, 3):
                                if (dd[k] < -PLANE_TOL and dd[j] > PLANE_TOL) or \
                                        (dd[k] > PLANE_TOL and dd[j] < -PLANE_TOL):
                                    r = dd[k] / (dd[k] - dd[j])
                                    q2 = V[S[t, j]]
                                    zx = p[0] + r * (q2[0] - p[0]) - a[0]
                                    zy = p[1] + r * (q2[1] - p[1]) - a[1]
                                    z = zx * ux + zy * uy
                                    t0 = min(t0, z)
                                    t1 = max(t1, z)
                        if t1 - t0 <= 0:
                            continue
                        m2 = 0
                        for p2 in range(npc):
                            l0, l1 = iv[p2, 0], iv[p2, 1]
                            for lo2, hi2 in ((l0, min(l1, t0)), (max(l0, t1), l1)):
                                if hi2 - lo2 > MIN_PIECE * L:
                                    if m2 >= MAXP:
                                        bad = True
                                        break
                                    nv[m2, 0] = lo2
                                    nv[m2, 1] = hi2
                                    m2 += 1
                        iv[:m2] = nv[:m2]
                        npc = m2
            if bad:
                counts[f] = -1
                continue
            h = -((oc[0] - a[0]) * nx + (oc[1] - a[1]) * ny)  # the height of the triangle over the edge
            for p2 in range(min(npc, MAX_OUT)):  # the midpoint of each piece left, along the normal
                z = 0.5 * (iv[p2, 0] + iv[p2, 1])
                out[f, p2, 0] = a[0] + z * ux + PROBE_DEPTH * h * nx
                out[f, p2, 1] = a[1] + z * uy + PROBE_DEPTH * h * ny
            counts[f] = npc


def gap_probes(Vn: np.ndarray, kept: np.ndarray, faces: np.ndarray, rng: np.random.Generator,
               locator: SimplexLocator | None = None) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Probes just beyond the parts of the given faces of the kept simplices (s, d+1) that no
    other kept simplex covers beyond (see the module docstring), one at the centroid of each part.

    ``faces`` (m, 2): rows (simplex index into ``kept``, corner): the face opposite that corner.
    ``locator``: the kept simplices' locator, if one is at hand (its grid lists the simplices
    near each face). Returns (probes (p, d) unit frame, owner (p,): the row of ``faces`` each
    comes from, complete (m,) bool: every uncovered part of that face has a probe). A face with
    more than ``MAX_OUT`` parts, or whose clipping outgrows the fixed buffers, is not complete (the
    latter gets a probe at a random point of it)."""
    import torch

    from .prune import hole_probes

    d = Vn.shape[1]
    kept = np.ascontiguousarray(kept, dtype=np.int64)
    faces = np.ascontiguousarray(faces, dtype=np.int64).reshape(-1, 2)
    if len(kept) == 0 or len(faces) == 0:
        return np.zeros((0, d)), np.zeros(0, np.int64), np.ones(len(faces), bool)
    loc = locator or SimplexLocator(Vn[kept], dtype=torch.float64)
    lo, ptr, items, _, _ = loc.cpu_tables()
    out = np.zeros((len(faces), MAX_OUT, d))
    counts = np.zeros(len(faces), np.int64)
    nthreads = max(1, nb.get_num_threads()) * 4
    kernel = _gaps_3d if d == 3 else _gaps_2d
    C = Vn[kept]
    kernel(np.ascontiguousarray(Vn, dtype=np.float64), kept, faces, np.ascontiguousarray(lo, dtype=np.float64),
           float(loc.cell), int(loc.res), ptr, items, np.ascontiguousarray(C.min(1)), np.ascontiguousarray(C.max(1)),
           nthreads, out, counts)
    for f in np.flatnonzero(counts < 0):  # a random point just outside that face
        out[f, 0] = hole_probes(Vn, kept[faces[f, :1]], rng, 1)[faces[f, 1]]
    n_out = np.where(counts < 0, 1, np.minimum(counts, MAX_OUT))
    owner = np.repeat(np.arange(len(faces)), n_out)
    probes = out[owner, np.arange(len(owner)) - np.repeat(np.cumsum(n_out) - n_out, n_out)]
    return probes, owner, (counts >= 0) & (counts <= MAX_OUT)
