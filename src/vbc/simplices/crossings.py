"""Simplices that cross faces of a winding-number domain and still lie inside it (3D soups).

A cage of overlapping closed parts (a body box and a limb box, a torus through a sphere) bounds
the region of winding number >= 1/2, their union: the faces of one part inside another are no
boundary, and a simplex may cross them. Rejecting every simplex that crosses a face, as a clean
cage allows, had left 13-63% of overlapping boxes and 2.2% of a torus through a sphere in no
interior simplex (``vbc eval`` refused those points; bench/bench_soups.md).

For each face that strictly overlaps a candidate (the same separating-axis test as
:mod:`vbc.simplices.enumerate`), witness points of their intersection are found: the corners of
the intersection polygon (where the candidate's edges pierce the face, the face's edges pierce
the candidate's triangles, and the face's corners lie inside the candidate), each pulled 2%
toward their mean, and the mean. One witness (the mean) had let 2 of 8,558 kept tetrahedra of
two overlapping armadillos reach outside: a face partly inside the other part and partly its
boundary. The crossing is harmless when the
domain is on both sides of the face there: neither point ``STEP`` off the face on either side of
the witness, within the candidate (along an edge, in a triangle's plane), is clearly outside
(winding number < 1/2, exact sums, and farther than the contact tolerance from the surface: a
candidate's edge may run along another face or edge of the closed domain, where the winding
number reads 1/2 or 1/4). A crossing with no
witness (a degenerate, coplanar contact) counts as leaving the domain.

The same holds for an edge that runs through a face in the face's plane (a flat part's other
diagonal, refused on a clean cage so that a point on the cage's faces keeps its own triangle's
corners): on a soup the face may lie inside another part (a box's side inside another box), where
it is no boundary and the diagonal is harmless. Its witnesses are the middle and the two ends,
pulled 2% inward, of the stretch of the edge inside the face, tested a step off the face along its
normal on both sides (:func:`inside_along`). The lattice test of
:func:`~vbc.simplices.enumerate.lattice_inside` still runs on every kept tetrahedron, for
openings, where the winding number falls below 1/2 away from any face.

No library tests a simplex against a triangle soup this way (libigl, trimesh and CGAL offer the
intersection tests, not the domain's side of each crossing), so the kernel is written here.
"""
from __future__ import annotations

import math

import numba as nb
import numpy as np

from ..geometry import predicates as pr
from .enumerate import _clearly_outside, _face_data, faces_in_plane, faces_overlapping

_J = dict(cache=True)

ENABLED = True
"""False: every crossing is refused, as on a clean cage (the rule before; bench_soups compares)."""
STEP = 1e-6
"""Unit frame: how far off the face, on each side of a witness, the domain is tested (at least
10x the contact tolerance, so that a point beyond a boundary face is clearly outside)."""
SLICE = 20000
"""Candidates per kernel call (Ctrl-C is seen between calls)."""


@nb.njit(**_J)
def _pierce(a, b, p0, p1, p2, out):
    """Where segment ab crosses the plane of triangle p0 p1 p2 inside the triangle (ab not in the
    plane): the point into ``out`` and True, else False."""
    n = pr.tri_normal(p0, p1, p2)
    nn = math.sqrt(pr.dot3(n, n))
    if nn == 0.0:
        return False
    da = pr.dot3(n, a - p0) / nn
    db = pr.dot3(n, b - p0) / nn
    if (da > 0 and db > 0) or (da < 0 and db < 0) or da == db:
        return False
    x = a + (da / (da - db)) * (b - a)
    s = -1e-12 * nn * nn
    if pr.dot3(pr.cross3(p1 - x, p2 - x), n) < s or pr.dot3(pr.cross3(p2 - x, p0 - x), n) < s or \
            pr.dot3(pr.cross3(p0 - x, p1 - x), n) < s:
        return False
    out[:] = x
    return True


MAX_WITNESSES = 22
"""Witness points per crossed face at most: the mean, and each of at most 21 piercings."""
PULL = 0.02
"""Each piercing is moved this far (a fraction) toward their mean, into the face and the candidate."""


@nb.njit(**_J)
def _witnesses(Q, T, out):
    """Points of convex hull(Q) (m = 2, 3 or 4 points) meeting triangle T (3, 3), into ``out``
    (MAX_WITNESSES, 3): the mean of the piercings (the intersection polygon's corners) and each
    piercing pulled toward it by ``PULL``. Returns how many (0: none found, a contact in a common
    plane). A face whose part in the candidate is partly inside another part of a soup and partly
    boundary shows it at some corner of that polygon when the change runs across it."""
    m = Q.shape[0]
    pts = np.empty((MAX_WITNESSES - 1, 3))
    x = np.empty(3)
    cnt = 0
    for i in range(m):  # the candidate's edges through the face
        for j in range(i + 1, m):
            if _pierce(Q[i], Q[j], T[0], T[1], T[2], x):
                pts[cnt] = x
                cnt += 1
    if m >= 3:  # the face's edges through the candidate's triangles
        for a in range(m):
            for b in range(a + 1, m):
                for c in range(b + 1, m):
                    for e in range(3):
                        if _pierce(T[e], T[(e + 1) % 3], Q[a], Q[b], Q[c], x):
                            pts[cnt] = x
                            cnt += 1
    if m == 4:  # the face's corners inside the tetrahedron
        for k in range(3):
            s0 = _orient(Q[1], Q[2], Q[3], T[k])
            s1 = _orient(Q[0], Q[3], Q[2], T[k])
            s2 = _orient(Q[0], Q[1], Q[3], T[k])
            s3 = _orient(Q[0], Q[2], Q[1], T[k])
            if (s0 > 0 and s1 > 0 and s2 > 0 and s3 > 0) or (s0 < 0 and s1 < 0 and s2 < 0 and s3 < 0):
                pts[cnt] = T[k]
                cnt += 1
    if cnt == 0:
        return 0
    g = np.zeros(3)
    for i in range(cnt):
        g += pts[i]
    g /= cnt
    out[0] = g
    for i in range(cnt):
        out[1 + i] = pts[i] + PULL * (g - pts[i])
    return cnt + 1


@nb.njit(**_J)
def _side_step(Q, nf):
    """The step across the face (normal nf) that stays in the candidate's span: nf projected onto
    the line of an edge or the plane of a triangle, scaled so that it moves 1 off the face's plane
    (at most 10 along itself, for a candidate that meets the face at a grazing angle)."""
    n = nf / max(math.sqrt(pr.dot3(nf, nf)), 1e-300)
    m = Q.shape[0]
    if m == 2:
        e = Q[1] - Q[0]
        u = e * (pr.dot3(e, n) / max(pr.dot3(e, e), 1e-300))
    elif m == 3:
        q = pr.cross3(Q[1] - Q[0], Q[2] - Q[0])
        u = n - q * (pr.dot3(q, n) / max(pr.dot3(q, q), 1e-300))
    else:
        u = n.copy()
    ln = math.sqrt(pr.dot3(u, u))
    if ln == 0.0:
        return u
    u = u / ln
    return u / max(pr.dot3(u, n), 0.1)


@nb.njit(**_J)
def _orient(a, b, c, p):
    return pr.dot3(pr.tri_normal(a, b, c), p - a)


@nb.njit(parallel=True, **_J)
def _crossings(V, F, cand, tol, offsets, W, Nw, found):
    """Per candidate (n, m) of vertex indices: the witness points of the faces that strictly
    overlap it (:func:`_witnesses`), counted (an empty ``offsets``) or written from
    ``offsets[c]`` on: points W, steps Nw across their face within the candidate's span
    (:func:`_side_step`), and whether a witness was found (one entry False where none was)."""
    P, Ed, N, lo, hi = _face_data(V, F)
    n, m = cand.shape
    counts = np.zeros(n, np.int64)
    fill = offsets.shape[0] > 0
    for c in nb.prange(n):
        Q = np.empty((m, 3))
        for k in range(m):
            Q[k] = V[cand[c, k]]
        ne = m * (m - 1) // 2
        EQ = np.empty((ne, 3))
        e = 0
        for i in range(m):
            for j in range(i + 1, m):
                EQ[e] = Q[j] - Q[i]
                e += 1
        if m == 2:
            NQ = np.zeros((1, 3))
        elif m == 3:
            NQ = np.empty((4, 3))
            nq = pr.cross3(Q[1] - Q[0], Q[2] - Q[0])
            NQ[0] = nq
            NQ[1] = pr.cross3(nq, Q[1] - Q[0])
            NQ[2] = pr.cross3(nq, Q[2] - Q[1])
            NQ[3] = pr.cross3(nq, Q[0] - Q[2])
        else:
            NQ = np.empty((4, 3))
            NQ[0] = pr.cross3(Q[2] - Q[1], Q[3] - Q[1])
            NQ[1] = pr.cross3(Q[3] - Q[0], Q[2] - Q[0])
            NQ[2] = pr.cross3(Q[1] - Q[0], Q[3] - Q[0])
            NQ[3] = pr.cross3(Q[2] - Q[0], Q[1] - Q[0])
        hit = np.empty(P.shape[0], np.int64)
        nk = faces_overlapping(Q, EQ, NQ, P, Ed, N, lo, hi, tol, hit)
        X = np.empty((MAX_WITNESSES, 3))
        pos = offsets[c] if fill else 0
        for t in range(nk):
            f = hit[t]
            nw = _witnesses(Q, P[f], X)
            if fill:
                _put(found, W, Nw, pos, X, nw, P[f, 0], _side_step(Q, N[f, 0]))
            pos += max(nw, 1)
            counts[c] += max(nw, 1)
    return counts


@nb.njit(**_J)
def _put(found, W, Nw, pos, X, nw, corner, step):
    """Write a face's ``nw`` witnesses X[:nw] and their step from ``pos`` on, or, where it has
    none, one entry saying so (not found, at the face's corner)."""
    if nw == 0:
        found[pos] = False
        W[pos] = corner
        Nw[pos] = step
    for i in range(nw):
        found[pos + i] = True
        W[pos + i] = X[i]
        Nw[pos + i] = step


def inside_across(V: np.ndarray, F: np.ndarray, cand: np.ndarray, tol: float) -> np.ndarray:
    """(n,) bool per candidate cand (n, m) (edges, triangles or tetrahedra of V's vertices, unit
    frame) that strictly overlaps faces of F: the domain (winding number >= 1/2) lies on both
    sides of every such face at each witness point (see the module docstring)."""
    if not ENABLED:
        return np.zeros(len(cand), bool)
    return _both_sides(_crossings, V, F, cand, tol)


def _both_sides(kernel, V, F, cand, tol) -> np.ndarray:
    """(n,) bool per candidate: ``kernel`` (:func:`_crossings` or :func:`_along`) found witnesses
    for it, and at each the points a step off the face on both sides are not clearly outside."""
    cand = np.ascontiguousarray(cand, dtype=np.int64)
    V = np.ascontiguousarray(V, dtype=np.float64)
    F = np.ascontiguousarray(F, dtype=np.int64)
    out = np.zeros(len(cand), bool)
    none = np.zeros(0, np.int64)
    for a in range(0, len(cand), SLICE):
        C = cand[a:a + SLICE]
        counts = kernel(V, F, C, tol, none, np.zeros((0, 3)), np.zeros((0, 3)), np.zeros(0, np.bool_))
        offsets = np.concatenate([[0], np.cumsum(counts)])
        total = int(offsets[-1])
        W, Nw, found = np.zeros((total, 3)), np.zeros((total, 3)), np.zeros(total, np.bool_)
        kernel(V, F, C, tol, offsets[:-1].copy(), W, Nw, found)
        h = max(STEP, 10 * tol)
        beyond = _clearly_outside(np.concatenate([W + h * Nw, W - h * Nw]), V, F, tol)
        good = found & ~beyond[:total] & ~beyond[total:]
        bad = np.zeros(len(C), np.int64)
        np.add.at(bad, np.repeat(np.arange(len(C)), counts), ~good)
        out[a:a + SLICE] = (counts > 0) & (bad == 0)
    return out


@nb.njit(**_J)
def _along_face(a, ab, T, nrm, out):
    """The stretch t0 <= t <= t1 of a + t ab (t in [0, 1], in the plane of triangle T with normal
    ``nrm``) inside T, as witnesses into ``out`` (3, 3): its middle and its ends pulled ``PULL``
    toward it. Returns 3, or 0 where the stretch is empty (a contact at a point)."""
    t0, t1 = 0.0, 1.0
    for k in range(3):
        inward = pr.cross3(nrm, T[(k + 1) % 3] - T[k])  # in the plane, toward the opposite corner
        g0 = pr.dot3(inward, a - T[k])
        g1 = pr.dot3(inward, ab)
        if g1 > 0:
            t0 = max(t0, -g0 / g1)
        elif g1 < 0:
            t1 = min(t1, -g0 / g1)
        elif g0 < 0:
            return 0
    if not t1 > t0:
        return 0
    tm = 0.5 * (t0 + t1)
    out[0] = a + tm * ab
    out[1] = a + (t0 + PULL * (tm - t0)) * ab
    out[2] = a + (t1 + PULL * (tm - t1)) * ab
    return 3


@nb.njit(parallel=True, **_J)
def _along(V, F, cand, tol, offsets, W, Nw, found):
    """Per edge cand (n, 2): the witnesses of the faces it runs through in their plane
    (:func:`~vbc.simplices.enumerate.faces_in_plane`, :func:`_along_face`), counted (an empty
    ``offsets``) or written from ``offsets[c]`` on, as :func:`_crossings` does; the step is the
    face's unit normal."""
    P, Ed, N, lo, hi = _face_data(V, F)
    n = cand.shape[0]
    counts = np.zeros(n, np.int64)
    fill = offsets.shape[0] > 0
    for c in nb.prange(n):
        a = V[cand[c, 0]]
        ab = V[cand[c, 1]] - a
        hit = np.empty(P.shape[0], np.int64)
        nk = faces_in_plane(a, V[cand[c, 1]], ab, P, Ed, N, lo, hi, tol, hit)
        X = np.empty((3, 3))
        pos = offsets[c] if fill else 0
        for t in range(nk):
            f = hit[t]
            nf = N[f, 0]
            nw = _along_face(a, ab, P[f], nf, X)
            if fill:
                _put(found, W, Nw, pos, X, nw, P[f, 0], nf / max(math.sqrt(pr.dot3(nf, nf)), 1e-300))
            pos += max(nw, 1)
            counts[c] += max(nw, 1)
    return counts


def inside_along(V: np.ndarray, F: np.ndarray, cand: np.ndarray, tol: float) -> np.ndarray:
    """(n,) bool per edge cand (n, 2) (unit frame) that runs through faces of F in their planes:
    the domain (winding number >= 1/2) lies on both sides of every such face at each witness
    point, so none of them is the domain's boundary there (see the module docstring)."""
    if not ENABLED:
        return np.zeros(len(cand), bool)
    return _both_sides(_along, V, F, cand, tol)
