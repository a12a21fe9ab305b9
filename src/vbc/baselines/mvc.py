"""Mean value coordinates: 2D polygons (Hormann & Floater 2006) and 3D triangle cages (Ju et al. 2005).

Closed form, no set-up beyond normalization. They reproduce linear functions and interpolate at
the cage vertices, but are negative in parts of concave cages (reported by :mod:`vbc.metrics`,
never clipped here).

Robustness. In 2D ``tan(alpha_i / 2)`` is computed from ``A_i = det(s_i, s_{i+1})`` and
``D_i = s_i . s_{i+1}`` as ``A / (r r' + D)`` when ``D >= 0`` and ``(r r' - D) / A`` otherwise, which
avoids cancellation for every angle; points within 1e-12 (unit frame, relative) of a vertex or
edge get the exact vertex / linear-edge values. In 3D points within 1e-12 of a face use the
planar barycentric coordinates of that face (this also covers edges); angles use ``atan2``, and
each face's weights solve its mean vector in the basis of its corners' directions with partial
pivoting (:func:`_solve3`) instead of Ju et al.'s closed form (Cramer's rule, with
``sqrt(1 - c^2)`` for the dihedral sines), which lost reproduction near the face (half the
digits) and near the face's plane beyond it (|W V - x| about 4e-16 / distance, 3e-3 at 1e-14):
reproduction is at rounding wherever the point is.
"""
from __future__ import annotations

import numba as nb
import numpy as np

from ..chunked import chunked
from ..errors import VBCError
from ..geometry.cage import Cage, check_points

_EPS_VERTEX = 1e-12
_EPS_EDGE = 1e-12


@nb.njit(parallel=True, cache=True)
def _mvc2d_kernel(X, V, E, out):
    n = X.shape[0]
    K = V.shape[0]
    m = E.shape[0]
    for p in nb.prange(n):
        x0 = X[p, 0]
        x1 = X[p, 1]
        r = np.empty(K)
        sx = np.empty(K)
        sy = np.empty(K)
        done = False
        for k in range(K):
            out[p, k] = 0.0
        for k in range(K):
            sx[k] = V[k, 0] - x0
            sy[k] = V[k, 1] - x1
            r[k] = np.sqrt(sx[k] * sx[k] + sy[k] * sy[k])
            if r[k] <= _EPS_VERTEX and not done:
                out[p, k] = 1.0
                done = True
        if done:
            continue
        for e in range(m):
            a = E[e, 0]
            b = E[e, 1]
            A = sx[a] * sy[b] - sy[a] * sx[b]
            D = sx[a] * sx[b] + sy[a] * sy[b]
            rr = r[a] * r[b]
            if abs(A) <= _EPS_EDGE * rr and D < 0.0:  # on edge (a, b): linear interpolation
                for k in range(K):
                    out[p, k] = 0.0
                out[p, a] = r[b] / (r[a] + r[b])
                out[p, b] = r[a] / (r[a] + r[b])
                done = True
                break
            if D >= 0.0:
                t = A / (rr + D)
            else:
                t = (rr - D) / A
            out[p, a] += t / r[a]
            out[p, b] += t / r[b]
        if done:
            continue
        tot = 0.0
        for k in range(K):
            tot += out[p, k]
        for k in range(K):
            out[p, k] /= tot


_mvc2d_kernel = chunked(_mvc2d_kernel, (0, 3), lambda X, V, F, out: F.shape[0])  # Ctrl-C between slices


@nb.njit(cache=True)
def _on_face(x, A, B, C, bary):
    """Is x on triangle ABC (within _EPS_VERTEX)? Fill its planar barycentrics if so."""
    e1 = B - A
    e2 = C - A
    n = np.cross(e1, e2)
    nn = np.sqrt(n[0] * n[0] + n[1] * n[1] + n[2] * n[2])
    ap = x - A
    if abs(ap[0] * n[0] + ap[1] * n[1] + ap[2] * n[2]) > _EPS_VERTEX * nn:
        return False
    v = np.dot(np.cross(ap, e2), n) / (nn * nn)
    w = np.dot(np.cross(e1, ap), n) / (nn * nn)
    u = 1.0 - v - w
    if u < -_EPS_VERTEX or v < -_EPS_VERTEX or w < -_EPS_VERTEX:
        return False
    u, v, w = max(u, 0.0), max(v, 0.0), max(w, 0.0)
    t = u + v + w
    bary[0], bary[1], bary[2] = u / t, v / t, w / t
    return True


@nb.njit(cache=True)
def _solve3(M, b, x):
    """x = M^-1 b for a 3x3 M by Gaussian elimination with partial pivoting (M and b are
    overwritten); backward stable: M x = b holds to rounding even where M is near singular."""
    for c in range(3):
        piv = c
        for r in range(c + 1, 3):
            if abs(M[r, c]) > abs(M[piv, c]):
                piv = r
        if piv != c:
            for k in range(3):
                M[c, k], M[piv, k] = M[piv, k], M[c, k]
            b[c], b[piv] = b[piv], b[c]
        for r in range(c + 1, 3):
            g = M[r, c] / M[c, c]
            for k in range(c, 3):
                M[r, k] -= g * M[c, k]
            b[r] -= g * b[c]
    for c in range(2, -1, -1):
        t = b[c]
        for k in range(c + 1, 3):
            t -= M[c, k] * x[k]
        x[c] = t / M[c, c]


@nb.njit(parallel=True, cache=True)
def _mvc3d_kernel(X, V, F, out):
    n = X.shape[0]
    K = V.shape[0]
    m = F.shape[0]
    for p in nb.prange(n):
        d = np.empty(K)
        u = np.empty((K, 3))
        bary = np.empty(3)
        done = False
        for k in range(K):
            out[p, k] = 0.0
        for k in range(K):
            s0 = V[k, 0] - X[p, 0]
            s1 = V[k, 1] - X[p, 1]
            s2 = V[k, 2] - X[p, 2]
            d[k] = np.sqrt(s0 * s0 + s1 * s1 + s2 * s2)
            if d[k] <= _EPS_VERTEX:
                if not done:
                    out[p, k] = 1.0
                    done = True
            else:
                u[k, 0] = s0 / d[k]
                u[k, 1] = s1 / d[k]
                u[k, 2] = s2 / d[k]
        if done:
            continue
        for f in range(m):  # on a face (or edge): planar barycentrics of that face
            if _on_face(X[p], V[F[f, 0]], V[F[f, 1]], V[F[f, 2]], bary):
                for k in range(3):
                    out[p, F[f, k]] = bary[k]
                done = True
                break
        if done:
            continue
        th = np.empty(3)
        sn = np.empty(3)
        q = np.empty((3, 3))
        M = np.empty((3, 3))
        mv = np.empty(3)
        lam = np.empty(3)
        for f in range(m):
            i0 = F[f, 0]
            i1 = F[f, 1]
            i2 = F[f, 2]
            idx = (i0, i1, i2)
            for k in range(3):
                a = idx[(k + 1) % 3]
                b = idx[(k + 2) % 3]
                # angle between u_a and u_b; atan2 stays accurate near 0 and pi (asin does not)
                q[k, 0] = u[a, 1] * u[b, 2] - u[a, 2] * u[b, 1]
                q[k, 1] = u[a, 2] * u[b, 0] - u[a, 0] * u[b, 2]
                q[k, 2] = u[a, 0] * u[b, 1] - u[a, 1] * u[b, 0]
                dt = u[a, 0] * u[b, 0] + u[a, 1] * u[b, 1] + u[a, 2] * u[b, 2]
                sn[k] = np.sqrt(q[k, 0] * q[k, 0] + q[k, 1] * q[k, 1] + q[k, 2] * q[k, 2])
                th[k] = np.arctan2(sn[k], dt)
            det = (u[i0, 0] * (u[i1, 1] * u[i2, 2] - u[i1, 2] * u[i2, 1])
                   - u[i0, 1] * (u[i1, 0] * u[i2, 2] - u[i1, 2] * u[i2, 0])
                   + u[i0, 2] * (u[i1, 0] * u[i2, 1] - u[i1, 1] * u[i2, 0]))
            if abs(det) <= 1e-14 or sn[0] <= 1e-300 or sn[1] <= 1e-300 or sn[2] <= 1e-300:
                continue  # x in the face's plane, outside the face: no contribution (Ju et al.)
            # The face's mean vector m = -1/2 sum_k th_k n_k (n_k the unit normal of the plane through
            # x and the edge opposite corner k) in the basis u_i0, u_i1, u_i2: M lam = m, solved with
            # partial pivoting. Ju et al.'s closed form is Cramer's rule on this system, which near
            # the face's plane (det -> 0) lost W V = x (an error of 4e-16 / distance); the pivoted
            # solve is backward stable, so sum_k lam_k u_k = m to rounding however thin the face
            # looks from x, and reproduction holds.
            for r in range(3):
                mv[r] = -0.5 * (th[0] * q[0, r] / sn[0] + th[1] * q[1, r] / sn[1] + th[2] * q[2, r] / sn[2])
                for k in range(3):
                    M[r, k] = u[idx[k], r]
            _solve3(M, mv, lam)
            for k in range(3):
                out[p, idx[k]] += lam[k] / d[idx[k]]
        tot = 0.0
        for k in range(K):
            tot += out[p, k]
        for k in range(K):
            out[p, k] /= tot


_mvc3d_kernel = chunked(_mvc3d_kernel, (0, 3), lambda X, V, F, out: F.shape[0])  # Ctrl-C between slices


class MeanValueCoordinates:
    """Mean value coordinates of a cage (a :class:`vbc.coordinates.CoordinateFunction`).

    Parameters
    ----------
    cage : Cage
        2D simple polygon (convex or not) or 3D closed triangle mesh.

    Examples
    --------
    >>> from vbc.geometry import make_cage
    >>> mvc = MeanValueCoordinates(make_cage([[0, 0], [1, 0], [1, 1], [0, 1]]))
    >>> mvc([[0.5, 0.5]]).round(6).tolist()
    [[0.25, 0.25, 0.25, 0.25]]
    """

    name = "mvc"

    def __init__(self, cage: Cage):
        if cage.dim == 3 and cage.domain != "closed-mesh":
            # Ju et al.'s formula integrates over a closed, consistently oriented surface: on an
            # open mesh, a soup or a point cloud's hull its weights do not reproduce x
            raise VBCError(f"mean value coordinates need a clean closed 3D cage, not a {cage.domain!r} one "
                           "(an open or unclean mesh, a point cloud or a domain mesh); use harmonic or lbc, "
                           "or close the cage")
        self.cage = cage
        self._Vn = np.ascontiguousarray(cage.Vn)
        self._F = np.ascontiguousarray(cage.F, dtype=np.int64)

    def __call__(self, X) -> np.ndarray:
        """W (n, K) float64 at points X (n, d) in cage units (defined outside the cage too)."""
        X = check_points(X, self.cage.dim)
        Xn = np.ascontiguousarray(self.cage.norm.to_unit(X))
        W = np.empty((len(Xn), self.cage.n_vertices))
        if len(Xn):
            (_mvc2d_kernel if self.cage.dim == 2 else _mvc3d_kernel)(Xn, self._Vn, self._F, W)
        return W


def mean_value_coordinates(cage: Cage, X) -> np.ndarray:
    """Mean value coordinates W (n, K) of points X (n, d) (cage units) w.r.t. ``cage``."""
    return MeanValueCoordinates(cage)(X)
