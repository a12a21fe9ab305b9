"""Geometric predicates compiled with numba.

Why by hand: the virtual-simplex test needs "does this cage face meet the *open* interior of this
triangle/tetrahedron", decided robustly for touching contacts (a tetrahedron edge passing exactly
through a cage edge, a face lying on the cage surface). No maintained Python library offers a
batched, tolerance-aware separating-axis test for that, and a per-pair Python loop is far too slow
for the 10^5-10^6 candidates of a 3D cage, so the loops are written here and compiled by numba.

All functions work in float64 in the cage's normalized (unit-box) frame, where tolerances are
absolute.
"""
from __future__ import annotations

import math

import numba as nb
import numpy as np

from ..chunked import chunked

_JIT = dict(cache=True)


@nb.njit(**_JIT)
def dot3(a, b):
    return a[0] * b[0] + a[1] * b[1] + a[2] * b[2]


@nb.njit(**_JIT)
def cross3(a, b):
    return np.array((a[1] * b[2] - a[2] * b[1], a[2] * b[0] - a[0] * b[2], a[0] * b[1] - a[1] * b[0]))


@nb.njit(**_JIT)
def _overlap_on_axis(A, B, a0, a1, a2):
    """Penetration depth of the projections of point sets A (n,3), B (m,3) on the unit axis
    (a0, a1, a2) (scalars: no temporary arrays in the hot loop).

    ``min(bmax - amin, amax - bmin)``: positive when the intervals overlap by more than a touch,
    also when one of them is a single point (a flat set seen along its normal) strictly inside
    the other. <= 0 means the axis weakly separates the two sets.
    """
    amin = 1e300
    amax = -1e300
    for i in range(A.shape[0]):
        p = A[i, 0] * a0 + A[i, 1] * a1 + A[i, 2] * a2
        amin = min(amin, p)
        amax = max(amax, p)
    bmin = 1e300
    bmax = -1e300
    for i in range(B.shape[0]):
        p = B[i, 0] * a0 + B[i, 1] * a1 + B[i, 2] * a2
        bmin = min(bmin, p)
        bmax = max(bmax, p)
    return min(bmax - amin, amax - bmin)


@nb.njit(**_JIT)
def convex_overlap_strict(A, edgesA, B, edgesB, normals, tol):
    """True if convex hulls of A and B overlap by more than ``tol`` along every candidate axis.

    Separating-axis test. Candidate axes: ``normals`` (k,3) (face normals of both polytopes and,
    for flat ones, in-plane edge normals) plus cross products of every edge direction of A with
    every edge direction of B. Touching contacts (overlap <= tol on some axis) count as disjoint,
    so this decides whether B meets the *open* interior of a full-dimensional A.
    """
    for k in range(normals.shape[0]):
        n0, n1, n2 = normals[k, 0], normals[k, 1], normals[k, 2]
        n = math.sqrt(n0 * n0 + n1 * n1 + n2 * n2)
        if n < 1e-14:
            continue
        if _overlap_on_axis(A, B, n0 / n, n1 / n, n2 / n) <= tol:
            return False
    for i in range(edgesA.shape[0]):
        e0, e1, e2 = edgesA[i, 0], edgesA[i, 1], edgesA[i, 2]
        for j in range(edgesB.shape[0]):
            f0, f1, f2 = edgesB[j, 0], edgesB[j, 1], edgesB[j, 2]
            c0 = e1 * f2 - e2 * f1
            c1 = e2 * f0 - e0 * f2
            c2 = e0 * f1 - e1 * f0
            n = math.sqrt(c0 * c0 + c1 * c1 + c2 * c2)
            if n < 1e-12:
                continue
            if _overlap_on_axis(A, B, c0 / n, c1 / n, c2 / n) <= tol:
                return False
    return True


@nb.njit(**_JIT)
def tri_normal(a, b, c):
    return cross3(b - a, c - a)


@nb.njit(**_JIT)
def seg_seg_cross_2d(a, b, c, d, tol):
    """True if 2D segments ab and cd cross properly (interiors intersect transversally)."""
    if max(a[0], b[0]) < min(c[0], d[0]) or max(c[0], d[0]) < min(a[0], b[0]) or \
            max(a[1], b[1]) < min(c[1], d[1]) or max(c[1], d[1]) < min(a[1], b[1]):
        return False  # bounding boxes apart: no proper crossing
    d1 = (b[0] - a[0]) * (c[1] - a[1]) - (b[1] - a[1]) * (c[0] - a[0])
    d2 = (b[0] - a[0]) * (d[1] - a[1]) - (b[1] - a[1]) * (d[0] - a[0])
    d3 = (d[0] - c[0]) * (a[1] - c[1]) - (d[1] - c[1]) * (a[0] - c[0])
    d4 = (d[0] - c[0]) * (b[1] - c[1]) - (d[1] - c[1]) * (b[0] - c[0])
    lab = math.hypot(b[0] - a[0], b[1] - a[1])
    lcd = math.hypot(d[0] - c[0], d[1] - c[1])
    t1 = tol * lab
    t2 = tol * lcd
    return ((d1 > t1 and d2 < -t1) or (d1 < -t1 and d2 > t1)) and (
        (d3 > t2 and d4 < -t2) or (d3 < -t2 and d4 > t2))


@nb.njit(**_JIT)
def point_segment_dist_2d(p, a, b):
    ab0 = b[0] - a[0]
    ab1 = b[1] - a[1]
    L = ab0 * ab0 + ab1 * ab1
    t = 0.0
    if L > 0:
        t = ((p[0] - a[0]) * ab0 + (p[1] - a[1]) * ab1) / L
        t = min(1.0, max(0.0, t))
    dx = a[0] + t * ab0 - p[0]
    dy = a[1] + t * ab1 - p[1]
    return math.sqrt(dx * dx + dy * dy)


@nb.njit(**_JIT)
def point_triangle_dist(p, a, b, c):
    """Euclidean distance from p to the closed triangle abc (Ericson, Real-Time Collision Det.)."""
    ab = b - a
    ac = c - a
    ap = p - a
    d1 = dot3(ab, ap)
    d2 = dot3(ac, ap)
    if d1 <= 0 and d2 <= 0:
        q = a
    else:
        bp = p - b
        d3 = dot3(ab, bp)
        d4 = dot3(ac, bp)
        if d3 >= 0 and d4 <= d3:
            q = b
        else:
            vc = d1 * d4 - d3 * d2
            if vc <= 0 and d1 >= 0 and d3 <= 0:
                q = a + (d1 / (d1 - d3)) * ab
            else:
                cp = p - c
                d5 = dot3(ab, cp)
                d6 = dot3(ac, cp)
                if d6 >= 0 and d5 <= d6:
                    q = c
                else:
                    vb = d5 * d2 - d1 * d6
                    if vb <= 0 and d2 >= 0 and d6 <= 0:
                        q = a + (d2 / (d2 - d6)) * ac
                    else:
                        va = d3 * d6 - d5 * d4
                        if va <= 0 and (d4 - d3) >= 0 and (d5 - d6) >= 0:
                            q = b + ((d4 - d3) / ((d4 - d3) + (d5 - d6))) * (c - b)
                        else:
                            den = 1.0 / (va + vb + vc)
                            q = a + ab * (vb * den) + ac * (vc * den)
    r = p - q
    return math.sqrt(dot3(r, r))


@nb.njit(cache=True, inline="always")
def winding_number_point_2d(px, py, V, E):
    """Winding number of the point (px, py) w.r.t. the closed polylines with edges E (m,2), by
    signed crossings of the rightward ray (Sunday 2001): exact, and no trigonometry. Points on the
    boundary get the count of one side (callers that care test the boundary distance)."""
    w = 0
    for e in range(E.shape[0]):
        ax, ay = V[E[e, 0], 0], V[E[e, 0], 1]
        bx, by = V[E[e, 1], 0], V[E[e, 1], 1]
        if ay <= py:
            if by > py and (bx - ax) * (py - ay) - (px - ax) * (by - ay) > 0:
                w += 1  # an upward crossing with the point on its left
        elif by <= py and (bx - ax) * (py - ay) - (px - ax) * (by - ay) < 0:
            w -= 1  # a downward crossing with the point on its right
    return float(w)


@nb.njit(cache=True, inline="always")
def winding_number_point_3d(p, V, F):
    """Generalized winding number of the point p (3,) w.r.t. triangles F (m,3): Van Oosterom &
    Strackee solid angles, summed over faces, over 4 pi. Exact brute force over the faces, in
    scalars (no temporary arrays: several times faster than with them)."""
    s = 0.0
    p0, p1, p2 = p[0], p[1], p[2]
    for f in range(F.shape[0]):
        i, j, k = F[f, 0], F[f, 1], F[f, 2]
        a0, a1, a2 = V[i, 0] - p0, V[i, 1] - p1, V[i, 2] - p2
        b0, b1, b2 = V[j, 0] - p0, V[j, 1] - p1, V[j, 2] - p2
        c0, c1, c2 = V[k, 0] - p0, V[k, 1] - p1, V[k, 2] - p2
        la = math.sqrt(a0 * a0 + a1 * a1 + a2 * a2)
        lb = math.sqrt(b0 * b0 + b1 * b1 + b2 * b2)
        lc = math.sqrt(c0 * c0 + c1 * c1 + c2 * c2)
        num = a0 * (b1 * c2 - b2 * c1) + a1 * (b2 * c0 - b0 * c2) + a2 * (b0 * c1 - b1 * c0)
        ab = a0 * b0 + a1 * b1 + a2 * b2
        ac = a0 * c0 + a1 * c1 + a2 * c2
        bc = b0 * c0 + b1 * c1 + b2 * c2
        den = la * lb * lc + ab * lc + ac * lb + bc * la
        s += 2.0 * math.atan2(num, den)
    return s / (4 * math.pi)


@nb.njit(parallel=True, cache=True)
def _winding_number_2d(P, V, E):
    """Winding numbers (n,) of points P (n,2) w.r.t. the closed polylines with edges E (m,2)."""
    out = np.zeros(P.shape[0])
    for i in nb.prange(P.shape[0]):
        out[i] = winding_number_point_2d(P[i, 0], P[i, 1], V, E)
    return out


winding_number_2d = chunked(_winding_number_2d, (0,), lambda P, V, F: F.shape[0])


@nb.njit(parallel=True, cache=True)
def _winding_number_3d(P, V, F):
    """Generalized winding numbers (n,) of points P (n,3) w.r.t. triangles F (m,3)."""
    out = np.zeros(P.shape[0])
    for i in nb.prange(P.shape[0]):
        out[i] = winding_number_point_3d(P[i], V, F)
    return out


winding_number_3d = chunked(_winding_number_3d, (0,), lambda P, V, F: F.shape[0])


@nb.njit(parallel=True, cache=True)
def _boundary_distance_2d(P, V, E):
    """Distance (n,) from points P (n,2) to the polyline edges E (m,2)."""
    n = P.shape[0]
    out = np.empty(n)
    for i in nb.prange(n):
        best = 1e300
        for e in range(E.shape[0]):
            best = min(best, point_segment_dist_2d(P[i], V[E[e, 0]], V[E[e, 1]]))
        out[i] = best
    return out


boundary_distance_2d = chunked(_boundary_distance_2d, (0,), lambda P, V, F: F.shape[0])
"""Distance (n,) from points P (n,2) to the polyline edges E (m,2), the minimum over every edge
(a bounding-box cull costs as much as the point-segment distance it would skip)."""


@nb.njit(parallel=True, cache=True)
def _boundary_distance_3d(P, bound2, V, F, lo, hi):
    """Distance (n,) from points P (n,3) to the triangles F (m,3), computing it only for the
    triangles whose bounding box [lo, hi] (m,3) comes within the smaller of ``bound2`` (n,), a
    squared upper bound, and the best squared distance found so far."""
    n = P.shape[0]
    out = np.empty(n)
    for i in nb.prange(n):
        best = 1e300
        b2 = bound2[i]
        for f in range(F.shape[0]):
            box = 0.0
            for k in range(3):
                x = P[i, k]
                if x < lo[f, k]:
                    box += (lo[f, k] - x) ** 2
                elif x > hi[f, k]:
                    box += (x - hi[f, k]) ** 2
            if box > b2:
                continue
            dist = point_triangle_dist(P[i], V[F[f, 0]], V[F[f, 1]], V[F[f, 2]])
            if dist < best:
                best = dist
                b2 = min(b2, dist * dist * (1.0 + 1e-9))
        out[i] = best
    return out


_boundary_distance_3d_slices = chunked(_boundary_distance_3d, (0, 1), lambda P, b, V, F, lo, hi: F.shape[0] / 8)


def boundary_distance_3d(P: np.ndarray, V: np.ndarray, F: np.ndarray) -> np.ndarray:
    """Distance (n,) from points P (n, 3) to the triangle mesh (V, F): the minimum over every
    triangle, found 4.7-11x faster on the shipped cages (bench/bench_kernels.md).

    Why by hand: scipy has no point-to-mesh distance, trimesh's needs rtree and is slow in bulk,
    and libigl is an optional copyleft extra. The nearest vertex on a face (a k-d tree) bounds
    each point's distance from above, so only the triangles whose bounding box comes within that
    bound (or within the best distance found so far) get the exact point-triangle distance."""
    from scipy.spatial import cKDTree

    P = np.ascontiguousarray(P, dtype=np.float64)
    V = np.ascontiguousarray(V, dtype=np.float64)
    F = np.ascontiguousarray(F, dtype=np.int64)
    if len(P) == 0 or len(F) == 0:
        return np.full(len(P), 1e300)
    used = np.unique(F)  # a vertex on no face bounds nothing
    near, _ = cKDTree(V[used]).query(P)
    bound2 = np.ascontiguousarray(near * near * (1.0 + 1e-9) + 1e-300)
    corners = V[F]
    return _boundary_distance_3d_slices(P, bound2, V, F, np.ascontiguousarray(corners.min(1)),
                                        np.ascontiguousarray(corners.max(1)))


FAST_WINDING_MIN = 2000
"""Below this many points x faces / 1000, the exact brute force is as fast as libigl's tree."""
FAST_WINDING_MARGIN = 0.25
"""Points whose approximate winding number is within this of 1/2 are recomputed exactly."""
FAST_WINDING_NEAR = 1e-5
"""... and so are the points closer than this (times the mesh's largest coordinate) to a triangle:
libigl's tree sums in single precision, so a point 3e-8 outside a face of a unit-size mesh can read
0.9998 instead of 0 (found on a convex cage: the point was searched as a hole for 20 s)."""


def inside_winding_3d(P: np.ndarray, V: np.ndarray, F: np.ndarray) -> np.ndarray:
    """Generalized winding numbers (n,) of points P (n, 3) w.r.t. triangles F, exact wherever
    the inside test (>= 1/2) could depend on it.

    With libigl installed (the optional ``igl`` extra, MPL-2.0) and enough work, libigl's fast
    winding number (Barill et al. 2018, a Barnes-Hut tree over the triangles) gives every value,
    and the points within ``FAST_WINDING_MARGIN`` of 1/2 get the exact sum (the tree's error, under
    0.01 in the tests, cannot flip them), as do the points within ``FAST_WINDING_NEAR`` of the
    surface (libigl's exact distance tree finds them), where the tree's single precision can flip
    a point just outside a face to 1. Without libigl: the exact brute force
    (:func:`winding_number_3d`) everywhere."""
    P = np.ascontiguousarray(P, dtype=np.float64)
    if len(P) * len(F) < FAST_WINDING_MIN * 1000 or len(P) == 0:
        return winding_number_3d(P, V, F)
    try:
        import igl
    except ImportError:
        return winding_number_3d(P, V, F)
    Vd, Fi = np.ascontiguousarray(V, dtype=np.float64), np.ascontiguousarray(F, dtype=np.int64)
    try:
        w = np.asarray(igl.fast_winding_number(Vd, Fi, P), dtype=np.float64)
        near = ~(np.abs(w - 0.5) > FAST_WINDING_MARGIN)  # NaN counts as near
        sure = np.flatnonzero(~near)
        if sure.size:
            d2 = np.asarray(igl.point_mesh_squared_distance(np.ascontiguousarray(P[sure]), Vd, Fi)[0])
            reach = FAST_WINDING_NEAR * max(float(np.abs(Vd[np.unique(Fi)]).max()), 1e-300)
            near[sure[~(d2 > reach * reach)]] = True
    except (TypeError, ValueError, RuntimeError, AttributeError):  # an igl build with other signatures
        return winding_number_3d(P, V, F)
    if near.any():
        w[near] = winding_number_3d(np.ascontiguousarray(P[near]), V, F)
    return w
