"""Small, exact coordinate methods for testing the applications without the real baselines.

* :class:`SimplexCoords` — the cage is one triangle / tetrahedron: exact barycentrics.
* :class:`PiecewiseLinearCoords` — convex cage: barycentrics in a Delaunay triangulation of the
  cage vertices (a valid GBC: non-negative, partition of unity, reproduction, Lagrange).
* :class:`MeanValue2D` — 2D mean value coordinates (Hormann-Floater 2006), negative in concave cages.
"""
from __future__ import annotations

import numpy as np

from vbc.geometry import check_points, simplex_barycentric


class SimplexCoords:
    name = "simplex"

    def __init__(self, cage):
        assert cage.n_vertices == cage.dim + 1
        self.cage = cage

    def __call__(self, X):
        X = check_points(X, self.cage.dim)
        return simplex_barycentric(X, self.cage.V)


class PiecewiseLinearCoords:
    name = "pl"

    def __init__(self, cage):
        from scipy.spatial import Delaunay

        self.cage = cage
        self.tri = Delaunay(cage.V)

    def __call__(self, X):
        X = check_points(X, self.cage.dim)
        s = self.tri.find_simplex(X, tol=1e-9)
        assert (s >= 0).all(), "point outside the convex cage"
        S = self.tri.simplices[s]
        B = simplex_barycentric(X, self.cage.V[S])
        W = np.zeros((len(X), self.cage.n_vertices))
        np.put_along_axis(W, S, B, axis=1)
        return W


class MeanValue2D:
    name = "mvc2d"

    def __init__(self, cage):
        assert cage.dim == 2
        self.cage = cage

    def __call__(self, X):
        X = check_points(X, 2)
        V, E = self.cage.V, self.cage.F
        K = len(V)
        S = V[None, :, :] - X[:, None, :]  # (n, K, 2)
        r = np.linalg.norm(S, axis=2)
        a, b = E[:, 0], E[:, 1]
        sa, sb = S[:, a], S[:, b]
        det = sa[..., 0] * sb[..., 1] - sa[..., 1] * sb[..., 0]
        dot = (sa * sb).sum(-1)
        ra, rb = r[:, a], r[:, b]
        scale = np.ptp(V, axis=0).max()
        at_vertex = r < 1e-12 * scale
        on_edge = (np.abs(det) <= 1e-12 * ra * rb + 1e-300) & (dot < 0)
        with np.errstate(divide="ignore", invalid="ignore"):
            t = (ra * rb - dot) / det  # tan(alpha_e / 2)
            W = np.zeros((len(X), K))
            np.add.at(W.T, a, (t / ra).T)
            np.add.at(W.T, b, (t / rb).T)
            W /= W.sum(1, keepdims=True)
        for i in np.flatnonzero(on_edge.any(1)):
            e = np.flatnonzero(on_edge[i])[0]
            u = ra[i, e] / (ra[i, e] + rb[i, e])
            W[i] = 0.0
            W[i, a[e]], W[i, b[e]] = 1 - u, u
        for i in np.flatnonzero(at_vertex.any(1)):
            W[i] = 0.0
            W[i, np.flatnonzero(at_vertex[i])[0]] = 1.0
        return W
