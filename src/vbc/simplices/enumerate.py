"""Enumerate the virtual simplices of a cage that are valid for VBC (SPEC §2).

A candidate simplex (triangle in 2D, tetrahedron in 3D, corners = cage vertices) is *interior* when
1. it is non-degenerate (every altitude longer than ``min_height``, unit frame);
2. no other cage vertex lies in the closed simplex (interior, edge or face, within ``tol``);
3. no part of the cage boundary meets its open interior, decided exactly by a strict
   separating-axis test of every nearby cage edge/face against the simplex (touching contacts
   on the simplex boundary are allowed; a tetrahedron leaving the cage through a notch exactly at
   a cage edge is caught, because the faces at that edge enter its interior);
4. its centroid lies inside the cage (so, with 3., the whole simplex does);
5. (3D) none of its edges runs through a cage face in that face's plane unless it is an edge of
   a cage face itself: on a flat part of the surface made of several triangles (a box's square
   side) a simplex with the part's other diagonal has a face there that is not the cage's, so a
   point of that triangle would take weight from a corner off it; with 5. the coordinates on
   the cage's faces are the faces' own linear ones, like mean value and harmonic coordinates.

On a winding-number domain (a soup) a face inside the domain is no boundary: 3. then allows a
crossing with the domain on both sides of the face, 5. a diagonal through a face with the domain
on both sides of it (a box's side inside another box; :mod:`vbc.simplices.crossings`), and a
lattice test (:func:`lattice_inside`) stands in for 4. at openings.

In 3D the candidates are not all tested: a tetrahedron can only be interior when its six edges
and four faces lie in the closed cage, so edges, then triangles, then tetrahedra are filtered by
necessary conditions (an edge or triangle that strictly crosses the cage surface, has a sample
point clearly outside, or holds another cage vertex, or an edge that breaks 5., rules out every
tetrahedron built on it).
The ``interior`` count is still exact: only simplices that cannot pass are skipped.
"""
from __future__ import annotations

import math
import time
from dataclasses import dataclass

import numba as nb
import numpy as np

from ..chunked import chunked
from ..geometry import predicates as pr
from ..geometry.cage import Cage, triangle_edges

_J = dict(cache=True)


@dataclass
class EnumerationResult:
    """Interior simplices (m, d+1) int64 (sorted corner indices) and statistics."""

    simplices: np.ndarray
    possible: int
    tested: int
    non_degenerate: int
    interior: int
    seconds: float
    method: str


# ----------------------------------------------------------------------------------- 2D
def classify_triangles_2d(V: np.ndarray, E: np.ndarray, cand: np.ndarray, tol: float, min_height: float,
                          edges_valid: bool = False) -> np.ndarray:
    """Status per candidate triangle (n, 3): 0 interior, 1 degenerate, 2 holds a vertex, 3 crosses,
    4 outside. ``edges_valid``: the candidates' edges are known to cross no boundary edge (the
    search builds them from valid edges), so the crossing test (3) is skipped."""
    order = np.argsort(V[:, 0], kind="stable")
    return _classify_triangles_2d(V, E, np.ascontiguousarray(cand), tol, min_height, order,
                                  np.ascontiguousarray(V[order, 0]), not edges_valid)


@nb.njit(parallel=True, **_J)
def _classify_triangles_2d(V, E, cand, tol, min_height, order, xs, check_cross):
    """Status per candidate: 0 interior, 1 degenerate, 2 holds a vertex, 3 crosses, 4 outside.
    Vertices are looked up by x (``order``: vertex indices sorted by x, ``xs`` their x): only those
    within the triangle's x-range can lie in it."""
    n = cand.shape[0]
    status = np.zeros(n, np.int8)
    for c in nb.prange(n):
        i, j, k = cand[c, 0], cand[c, 1], cand[c, 2]
        a, b, d = V[i], V[j], V[k]
        area2 = (b[0] - a[0]) * (d[1] - a[1]) - (b[1] - a[1]) * (d[0] - a[0])
        if area2 < 0:
            b, d = d, b
            area2 = -area2
        lab = math.hypot(b[0] - a[0], b[1] - a[1])
        lbd = math.hypot(d[0] - b[0], d[1] - b[1])
        lda = math.hypot(a[0] - d[0], a[1] - d[1])
        if area2 / max(lab, lbd, lda) <= min_height:
            status[c] = 1
            continue
        bad = False
        xmin = min(a[0], min(b[0], d[0])) - tol
        xmax = max(a[0], max(b[0], d[0])) + tol
        for q in range(np.searchsorted(xs, xmin), np.searchsorted(xs, xmax, side="right")):
            v = order[q]
            if v == i or v == j or v == k:
                continue
            p = V[v]
            s1 = ((b[0] - a[0]) * (p[1] - a[1]) - (b[1] - a[1]) * (p[0] - a[0])) / lab
            s2 = ((d[0] - b[0]) * (p[1] - b[1]) - (d[1] - b[1]) * (p[0] - b[0])) / lbd
            s3 = ((a[0] - d[0]) * (p[1] - d[1]) - (a[1] - d[1]) * (p[0] - d[0])) / lda
            if s1 >= -tol and s2 >= -tol and s3 >= -tol:
                bad = True
                break
        if bad:
            status[c] = 2
            continue
        for e in range(E.shape[0] if check_cross else 0):
            p, q = V[E[e, 0]], V[E[e, 1]]
            if pr.seg_seg_cross_2d(a, b, p, q, tol) or pr.seg_seg_cross_2d(b, d, p, q, tol) or \
                    pr.seg_seg_cross_2d(d, a, p, q, tol):
                bad = True
                break
        if bad:
            status[c] = 3
            continue
        # centroid winding number
        if pr.winding_number_point_2d((a[0] + b[0] + d[0]) / 3.0, (a[1] + b[1] + d[1]) / 3.0, V, E) < 0.5:
            status[c] = 4
    return status


_classify_triangles_2d = chunked(_classify_triangles_2d, (2,), lambda V, E, cand, tol, min_height, order, xs, check_cross: E.shape[0])  # Ctrl-C between slices


def _combinations(K: int, r: int) -> np.ndarray:
    from itertools import combinations

    return np.fromiter((x for c in combinations(range(K), r) for x in c), dtype=np.int64).reshape(-1, r)


# ----------------------------------------------------------------------------------- 3D
@nb.njit(**_J)
def _face_data(V, F):
    m = F.shape[0]
    lo = np.empty((m, 3))
    hi = np.empty((m, 3))
    P = np.empty((m, 3, 3))
    Ed = np.empty((m, 3, 3))
    N = np.empty((m, 4, 3))
    for f in range(m):
        for k in range(3):
            P[f, k] = V[F[f, k]]
        for k in range(3):
            Ed[f, k] = P[f, (k + 1) % 3] - P[f, k]
        n = pr.tri_normal(P[f, 0], P[f, 1], P[f, 2])
        N[f, 0] = n
        for k in range(3):
            N[f, 1 + k] = pr.cross3(n, Ed[f, k])
        for k in range(3):
            lo[f, k] = P[f, :, k].min()
            hi[f, k] = P[f, :, k].max()
    return P, Ed, N, lo, hi


@nb.njit(**_J)
def _crosses_surface(Q, EQ, NQ, P, Ed, N, lo, hi, tol):
    """True if some cage face strictly overlaps the convex set spanned by points Q."""
    return faces_overlapping(Q, EQ, NQ, P, Ed, N, lo, hi, tol, np.empty(0, np.int64)) > 0


@nb.njit(**_J)
def faces_overlapping(Q, EQ, NQ, P, Ed, N, lo, hi, tol, out):
    """The cage faces (:func:`_face_data`) that strictly overlap the convex set spanned by points
    Q (edges EQ, axes NQ): their indices written to ``out`` and their count returned (an empty
    ``out``: 1 at the first, 0 if none)."""
    qlo = np.empty(3)
    qhi = np.empty(3)
    for k in range(3):
        qlo[k] = Q[:, k].min()
        qhi[k] = Q[:, k].max()
    normals = np.empty((NQ.shape[0] + 4, 3))
    normals[: NQ.shape[0]] = NQ
    cnt = 0
    for f in range(P.shape[0]):
        sep = False
        for k in range(3):
            if lo[f, k] > qhi[k] - tol or hi[f, k] < qlo[k] + tol:
                sep = True
        if sep:
            continue
        normals[NQ.shape[0]:] = N[f]
        if pr.convex_overlap_strict(Q, EQ, P[f], Ed[f], normals, tol):
            if out.shape[0] == 0:
                return 1
            out[cnt] = f
            cnt += 1
    return cnt


@nb.njit(parallel=True, **_J)
def _valid_edges(V, F, cand, tol, nc, cage_edge, flat_too):
    """Per pair: the status (0 passes, 1 another vertex on it, 2 crosses the surface, 3 a flat
    part's diagonal, 5.) and whether it runs through a face in its plane (5.), found for crossing
    pairs too when ``flat_too`` (a soup, where a crossing may pass)."""
    P, Ed, N, lo, hi = _face_data(V, F)
    n = cand.shape[0]
    K = nc  # the other-vertex test runs over the cage vertices V[:nc] (the rest bound a domain mesh)
    st = np.zeros(n, np.int8)
    flat = np.zeros(n, np.bool_)
    for c in nb.prange(n):
        i, j = cand[c, 0], cand[c, 1]
        a, b = V[i], V[j]
        ab = b - a
        L2 = pr.dot3(ab, ab)
        for v in range(K):
            if v == i or v == j:
                continue
            t = pr.dot3(V[v] - a, ab) / L2
            if t > 0 and t < 1:
                r = a + t * ab - V[v]
                if math.sqrt(pr.dot3(r, r)) <= tol:
                    st[c] = 1
                    break
        if st[c]:
            continue
        Q = np.empty((2, 3))
        Q[0] = a
        Q[1] = b
        EQ = np.empty((1, 3))
        EQ[0] = ab
        NQ = np.zeros((1, 3))
        crosses = _crosses_surface(Q, EQ, NQ, P, Ed, N, lo, hi, tol)
        if crosses:
            st[c] = 2
        if not cage_edge[c] and (flat_too or not crosses) and \
                faces_in_plane(a, b, ab, P, Ed, N, lo, hi, tol, np.empty(0, np.int64)) > 0:
            flat[c] = True
            if not crosses:
                st[c] = 3
    return st, flat


@nb.njit(**_J)
def faces_in_plane(a, b, ab, P, Ed, N, lo, hi, tol, out):
    """The cage faces (:func:`_face_data`) in whose plane segment ab lies (both ends within tol
    of it) and through whose open interior it runs: their indices written to ``out`` and their
    count returned (an empty ``out``: 1 at the first, 0 if none). Such a segment is the diagonal
    of a flat part made of several triangles (a box's square side): a simplex with it has a face
    in the cage's surface that is not one of its triangles, so a point of the flat part would mix
    a corner that is not one of its own triangle's (the strict-crossing test sees only a touch
    along the face's normal)."""
    Q = np.empty((2, 3))
    Q[0] = a
    Q[1] = b
    no_edges = np.empty((0, 3))
    axes = np.empty((4, 3))
    cnt = 0
    for f in range(P.shape[0]):
        sep = False
        for k in range(3):
            if lo[f, k] > max(a[k], b[k]) + tol or hi[f, k] < min(a[k], b[k]) - tol:
                sep = True
        if sep:
            continue
        n = N[f, 0]
        nn = math.sqrt(pr.dot3(n, n))
        if nn < 1e-300:
            continue
        if abs(pr.dot3(a - P[f, 0], n)) > tol * nn or abs(pr.dot3(b - P[f, 0], n)) > tol * nn:
            continue
        axes[:3] = N[f, 1:]
        axes[3] = pr.cross3(n, ab)
        # in-plane axes only (no edge cross products: for coplanar edges those are the normal)
        if pr.convex_overlap_strict(Q, no_edges, P[f], Ed[f], axes, tol):
            if out.shape[0] == 0:
                return 1
            out[cnt] = f
            cnt += 1
    return cnt


_valid_edges = chunked(_valid_edges, (2, 5), lambda V, F, cand, tol, nc, cage_edge, flat_too: nc + F.shape[0])  # Ctrl-C between slices


@nb.njit(parallel=True, **_J)
def _far_outside(X, w, V, F, tol):
    """(n,) bool: point X[i] with winding number w[i] is outside and farther than tol from the
    surface (faces whose bounding box is farther than tol are skipped)."""
    P, Ed, N, lo, hi = _face_data(V, F)
    out = np.zeros(X.shape[0], np.bool_)
    for i in nb.prange(X.shape[0]):
        if w[i] >= 0.5:
            continue
        far = True
        p = X[i]
        for f in range(F.shape[0]):
            if p[0] < lo[f, 0] - tol or p[0] > hi[f, 0] + tol or p[1] < lo[f, 1] - tol or \
                    p[1] > hi[f, 1] + tol or p[2] < lo[f, 2] - tol or p[2] > hi[f, 2] + tol:
                continue
            if pr.point_triangle_dist(p, V[F[f, 0]], V[F[f, 1]], V[F[f, 2]]) <= tol:
                far = False
                break
        out[i] = far
    return out


_far_outside = chunked(_far_outside, (0, 1), lambda X, w, V, F, tol: F.shape[0])  # Ctrl-C between slices


def _clearly_outside(X: np.ndarray, V: np.ndarray, F: np.ndarray, tol: float) -> np.ndarray:
    """(n,) bool: points X (n, 3) outside the cage and farther than tol from its surface (winding
    numbers in bulk: :func:`~vbc.geometry.predicates.inside_winding_3d`)."""
    X = np.ascontiguousarray(X, dtype=np.float64)
    if len(X) == 0:
        return np.zeros(0, bool)
    return _far_outside(X, pr.inside_winding_3d(X, V, F), V, F, tol)


def valid_edges(V: np.ndarray, F: np.ndarray, cand: np.ndarray, tol: float,
                n_corners: int | None = None, winding: bool = False) -> np.ndarray:
    """(n,) bool per vertex pair cand (n, 2): no other cage vertex on it, no strict crossing of the
    surface, and none of its points at 1/4, 1/2, 3/4 clearly outside. Necessary for the pair to be
    an edge of an interior tetrahedron.

    ``n_corners``: V[:n_corners] are the cage vertices (all of V by default); a separate domain
    mesh appends its vertices after them, and F then indexes those (``--domain MESH``).
    ``winding``: a winding-number domain, where crossing a face with the domain on both sides
    is allowed, and so is running through a face in its plane with the domain on both sides of it
    (:mod:`vbc.simplices.crossings`)."""
    st, flat = _valid_edges(V, F, cand, tol, V.shape[0] if n_corners is None else int(n_corners),
                            _is_face_edge(F, cand), bool(winding))
    ok = _allow_crossings(V, F, cand, tol, st, winding)
    if winding:  # a flat part's diagonal passes where each face it runs through is inside the domain
        idx = np.flatnonzero(flat & (ok | (st == 3)))
        if idx.size:
            from .crossings import inside_along

            ok[idx] = inside_along(V, F, np.asarray(cand)[idx], tol)
    idx = np.flatnonzero(ok)
    if idx.size:
        a, b = V[cand[idx, 0]], V[cand[idx, 1]]
        X = np.concatenate([a + (s / 4.0) * (b - a) for s in (1, 2, 3)])
        ok[idx[_clearly_outside(X, V, F, tol).reshape(3, -1).any(0)]] = False
    return ok


def _is_face_edge(F: np.ndarray, cand: np.ndarray) -> np.ndarray:
    """(n,) bool: vertex pair cand[i] is an edge of some face of F. A face's own edge may run
    through a coplanar face of another part of a soup (two bars crossing, their tops in one
    plane); the points there lie on its own face, so it is no flat part's diagonal."""
    cand = np.asarray(cand, np.int64)
    if len(F) == 0 or len(cand) == 0:
        return np.zeros(len(cand), bool)
    E = triangle_edges(F)
    m = int(max(E.max(), cand.max())) + 1
    c = np.sort(cand, axis=1)
    return np.isin(c[:, 0] * m + c[:, 1], E[:, 0] * m + E[:, 1])


def _allow_crossings(V, F, cand, tol, st, winding) -> np.ndarray:
    """(n,) bool from a filter's status (0 passes, 2 crosses the surface): on a winding domain,
    crossings with the domain on both sides pass too."""
    ok = st == 0
    if winding:
        cross = np.flatnonzero(st == 2)
        if cross.size:
            from .crossings import inside_across

            ok[cross[inside_across(V, F, np.asarray(cand)[cross], tol)]] = True
    return ok


@nb.njit(parallel=True, **_J)
def _valid_triangles(V, F, cand, tol, min_height, nc):
    P, Ed, N, lo, hi = _face_data(V, F)
    n = cand.shape[0]
    K = nc
    st = np.zeros(n, np.int8)  # 0 passes, 1 degenerate or another vertex on it, 2 crosses the surface
    for c in nb.prange(n):
        i, j, k = cand[c, 0], cand[c, 1], cand[c, 2]
        Q = np.empty((3, 3))
        Q[0] = V[i]
        Q[1] = V[j]
        Q[2] = V[k]
        EQ = np.empty((3, 3))
        for e in range(3):
            EQ[e] = Q[(e + 1) % 3] - Q[e]
        nq = pr.cross3(EQ[0], -EQ[2])
        area2 = math.sqrt(pr.dot3(nq, nq))
        lmax = 0.0
        for e in range(3):
            lmax = max(lmax, math.sqrt(pr.dot3(EQ[e], EQ[e])))
        if area2 / lmax <= min_height:
            st[c] = 1
            continue
        for v in range(K):
            if v == i or v == j or v == k:
                continue
            if pr.point_triangle_dist(V[v], Q[0], Q[1], Q[2]) <= tol:
                st[c] = 1
                break
        if st[c]:
            continue
        NQ = np.empty((4, 3))
        NQ[0] = nq
        for e in range(3):
            NQ[1 + e] = pr.cross3(nq, EQ[e])
        if _crosses_surface(Q, EQ, NQ, P, Ed, N, lo, hi, tol):
            st[c] = 2
    return st


_valid_triangles = chunked(_valid_triangles, (2,), lambda V, F, cand, tol, min_height, nc: nc + F.shape[0])  # Ctrl-C between slices


def valid_triangles(V: np.ndarray, F: np.ndarray, cand: np.ndarray, tol: float, min_height: float,
                    n_corners: int | None = None, winding: bool = False) -> np.ndarray:
    """(n,) bool per triple cand (n, 3): not degenerate, no other cage vertex on it, no strict
    crossing of the surface, centroid not clearly outside. Necessary for a face of an interior
    tetrahedron. ``n_corners``, ``winding``: as :func:`valid_edges`."""
    st = _valid_triangles(V, F, cand, tol, min_height, V.shape[0] if n_corners is None else int(n_corners))
    ok = _allow_crossings(V, F, cand, tol, st, winding)
    idx = np.flatnonzero(ok)
    if idx.size:
        ok[idx[_clearly_outside(V[cand[idx]].mean(1), V, F, tol)]] = False
    return ok


@nb.njit(**_J)
def _tets_from_triangles(tri, tri_ok, K):
    valid = np.zeros((K, K, K), np.bool_)
    for t in range(tri.shape[0]):
        if tri_ok[t]:
            valid[tri[t, 0], tri[t, 1], tri[t, 2]] = True
    count = 0
    for t in range(tri.shape[0]):
        if not tri_ok[t]:
            continue
        i, j, k = tri[t, 0], tri[t, 1], tri[t, 2]
        for l in range(k + 1, K):
            if valid[i, j, l] and valid[i, k, l] and valid[j, k, l]:
                count += 1
    out = np.empty((count, 4), np.int64)
    c = 0
    for t in range(tri.shape[0]):
        if not tri_ok[t]:
            continue
        i, j, k = tri[t, 0], tri[t, 1], tri[t, 2]
        for l in range(k + 1, K):
            if valid[i, j, l] and valid[i, k, l] and valid[j, k, l]:
                out[c, 0] = i
                out[c, 1] = j
                out[c, 2] = k
                out[c, 3] = l
                c += 1
    return out


@nb.njit(parallel=True, **_J)
def _classify_tets(V, F, cand, tol, min_height, nc):
    """Status per candidate: 0 interior, 1 degenerate, 2 holds a cage vertex (V[:nc]), 3 crosses,
    4 outside."""
    P, Ed, N, lo, hi = _face_data(V, F)
    n = cand.shape[0]
    K = nc
    status = np.zeros(n, np.int8)
    faces = np.array([[1, 2, 3], [0, 3, 2], [0, 1, 3], [0, 2, 1]])
    edges = np.array([[0, 1], [0, 2], [0, 3], [1, 2], [1, 3], [2, 3]])
    for c in nb.prange(n):
        Q = np.empty((4, 3))
        for k in range(4):
            Q[k] = V[cand[c, k]]
        vol6 = pr.dot3(Q[1] - Q[0], pr.cross3(Q[2] - Q[0], Q[3] - Q[0]))
        if vol6 < 0:
            tmp = Q[1].copy()
            Q[1] = Q[2]
            Q[2] = tmp
            vol6 = -vol6
        # outward face normals and altitudes
        NQ = np.empty((4, 3))
        off = np.empty(4)
        hmin = 1e300
        for f in range(4):
            a, b, d = Q[faces[f, 0]], Q[faces[f, 1]], Q[faces[f, 2]]
            nn = pr.cross3(b - a, d - a)
            ln = math.sqrt(pr.dot3(nn, nn))
            NQ[f] = nn / max(ln, 1e-300)
            off[f] = pr.dot3(NQ[f], a)
            hmin = min(hmin, vol6 / max(ln, 1e-300))
        if hmin <= min_height:
            status[c] = 1
            continue
        bad = False
        for v in range(K):
            if v == cand[c, 0] or v == cand[c, 1] or v == cand[c, 2] or v == cand[c, 3]:
                continue
            inside = True
            for f in range(4):
                if pr.dot3(NQ[f], V[v]) - off[f] > tol:
                    inside = False
                    break
            if inside:
                bad = True
                break
        if bad:
            status[c] = 2
            continue
        EQ = np.empty((6, 3))
        for e in range(6):
            EQ[e] = Q[edges[e, 1]] - Q[edges[e, 0]]
        if _crosses_surface(Q, EQ, NQ, P, Ed, N, lo, hi, tol):
            status[c] = 3
    return status


_classify_tets = chunked(_classify_tets, (2,), lambda V, F, cand, tol, min_height, nc: nc + F.shape[0])  # Ctrl-C between slices


def classify_tets(V: np.ndarray, F: np.ndarray, cand: np.ndarray, tol: float, min_height: float,
                  n_corners: int | None = None, winding: bool = False) -> np.ndarray:
    """Status per candidate tetrahedron (n, 4): 0 interior, 1 degenerate, 2 holds a cage vertex,
    3 crosses the surface, 4 centroid outside (winding numbers in bulk, exact near 1/2).
    ``n_corners``: as :func:`valid_edges` (a domain mesh's own vertices need no test of their own:
    one strictly inside a tetrahedron makes its faces cross it). ``winding``: as
    :func:`valid_edges` (a crossing with the domain on both sides is no 3)."""
    status = _classify_tets(V, F, np.ascontiguousarray(cand), tol, min_height,
                            V.shape[0] if n_corners is None else int(n_corners))
    if winding:
        cross = np.flatnonzero(status == 3)
        if cross.size:
            from .crossings import inside_across

            status[cross[inside_across(V, F, np.asarray(cand)[cross], tol)]] = 0
    idx = np.flatnonzero(status == 0)
    if idx.size:
        w = pr.inside_winding_3d(np.ascontiguousarray(V[cand[idx]].mean(1)), V, F)
        status[idx[w < 0.5]] = 4
    return status


LATTICE_LEVEL = 8
"""Interior lattice of the winding-domain test: barycentrics i / 8 with every i >= 1 (35 points
in a tetrahedron)."""


def _interior_lattice(d1: int, L: int) -> np.ndarray:
    from itertools import product

    pts = [c for c in product(range(1, L), repeat=d1 - 1) if sum(c) < L]
    return np.array([list(c) + [L - sum(c)] for c in pts], dtype=np.float64) / L


def lattice_inside(V: np.ndarray, F: np.ndarray, S: np.ndarray) -> np.ndarray:
    """(s,) bool: every point of the interior lattice of tetrahedra S (s, 4) has generalized
    winding number >= 1/2 w.r.t. the triangles F (unit frame V): the containment test for
    domains bounded by open or unclean meshes, where no face need be crossed to leave."""
    if len(S) == 0:
        return np.zeros(0, bool)
    B = _interior_lattice(4, LATTICE_LEVEL)  # (q, 4)
    X = np.einsum("qk,skx->sqx", B, V[S]).reshape(-1, 3)
    return (pr.inside_winding_3d(X, V, F).reshape(len(S), len(B)) >= 0.5).all(1)


# ----------------------------------------------------------------------------------- API
def corners_and_boundary(cage: Cage) -> tuple[np.ndarray, np.ndarray]:
    """(V (K + n, d), F): what the exact tests take, unit frame. V starts with the K cage vertices
    (the corners); F bounds the domain. For a separate domain mesh (``--domain MESH``) its n
    vertices follow the cage's and F indexes them (the tests' other-vertex checks then run over
    the first K only: pass ``n_corners=K``)."""
    if cage.domain != "mesh":
        return np.ascontiguousarray(cage.Vn), np.ascontiguousarray(cage.F)
    Vb, Fb = cage.boundary_unit
    return (np.ascontiguousarray(np.concatenate([cage.Vn, Vb])),
            np.ascontiguousarray(Fb + cage.n_vertices))


def interior_simplices(cage: Cage, tol: float = 1e-7, min_height: float = 1e-5) -> EnumerationResult:
    """All interior virtual simplices of ``cage`` (see module docstring).

    Parameters
    ----------
    tol : float
        Contact tolerance in the unit frame (vertices closer than this to a simplex count as
        inside it; overlaps shorter than this count as touching).
    min_height : float
        Simplices with an altitude at most this (unit frame) are degenerate.
    """
    t0 = time.perf_counter()
    V, F = corners_and_boundary(cage)
    K = cage.n_vertices
    d = cage.dim
    possible = math.comb(K, d + 1)
    if d == 2:
        cand = _combinations(K, 3)
        status = classify_triangles_2d(V, cage.F, cand, tol, min_height)
        method = "all candidates tested exactly"
    else:
        edges = _combinations(K, 2)
        e_ok = valid_edges(V, F, edges, tol, K, winding=cage.winding_domain)
        ok_pair = np.zeros((K, K), bool)
        ok_pair[edges[e_ok, 0], edges[e_ok, 1]] = True
        tri = _combinations(K, 3)
        tri = tri[ok_pair[tri[:, 0], tri[:, 1]] & ok_pair[tri[:, 0], tri[:, 2]] & ok_pair[tri[:, 1], tri[:, 2]]]
        t_ok = valid_triangles(V, F, np.ascontiguousarray(tri), tol, min_height, K, winding=cage.winding_domain)
        cand = _tets_from_triangles(tri, t_ok, K)
        status = classify_tets(V, F, cand, tol, min_height, K, winding=cage.winding_domain)
        method = ("exact test of every tetrahedron whose edges and faces pass necessary "
                  "conditions (hierarchical edge -> triangle -> tetrahedron filter)")
    keep = status == 0
    if cage.winding_domain:  # an unclean mesh: a simplex may leave through an opening
        idx = np.flatnonzero(keep)
        keep[idx[~lattice_inside(V, F, cand[idx])]] = False
        method += "; winding domain: every point of a level-8 interior lattice has winding >= 1/2"
    return EnumerationResult(
        simplices=cand[keep].copy(), possible=possible, tested=int(len(cand)),
        non_degenerate=int((status != 1).sum()), interior=int(keep.sum()),
        seconds=time.perf_counter() - t0, method=method)
