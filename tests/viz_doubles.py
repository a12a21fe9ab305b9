"""Test doubles for the figure and viewer tests: small, exact coordinate functions.

- ``PolygonMVC``: 2D mean value coordinates (Hormann-Floater 2006 form, any simple polygon, points
  strictly inside), columns in cage-file vertex order.
- ``TetBarycentric``: exact barycentric coordinates of a tetrahedron cage (linear, so a deformed mesh
  is an affine image of the rest mesh).
"""
from __future__ import annotations

import numpy as np


class PolygonMVC:
    name = "mvc-double"

    def __init__(self, cage):
        assert cage.dim == 2
        self.cage = cage
        self.loop = cage.F[:, 0]  # boundary order; F[i] = (loop[i], loop[i+1])

    def __call__(self, X):
        X = np.asarray(X, dtype=np.float64)
        Vl = self.cage.V[self.loop]  # (K, 2) in loop order
        S = Vl[None, :, :] - X[:, None, :]  # (n, K, 2)
        Sn = np.roll(S, -1, axis=1)
        r = np.linalg.norm(S, axis=2)
        rn = np.roll(r, -1, axis=1)
        A = 0.5 * (S[..., 0] * Sn[..., 1] - S[..., 1] * Sn[..., 0])
        D = (S * Sn).sum(-1)
        t = (r * rn - D) / (2.0 * A)  # tan(alpha_i / 2)
        w = (np.roll(t, 1, axis=1) + t) / r
        W = w / w.sum(1, keepdims=True)
        out = np.zeros_like(W)
        out[:, self.loop] = W
        return out


class TetBarycentric:
    name = "tet-double"

    def __init__(self, cage):
        assert cage.dim == 3 and cage.n_vertices == 4
        self.cage = cage
        T = np.concatenate([cage.V.T, np.ones((1, 4))])
        self.Tinv = np.linalg.inv(T)

    def __call__(self, X):
        X = np.asarray(X, dtype=np.float64)
        return (self.Tinv @ np.concatenate([X.T, np.ones((1, len(X)))])).T


TET_V = np.array([[0.0, 0.0, 0.0], [1.0, 0.0, 0.0], [0.0, 1.0, 0.0], [0.0, 0.0, 1.0]])
TET_F = np.array([[0, 2, 1], [0, 1, 3], [0, 3, 2], [1, 2, 3]])


def tet_cage():
    from vbc.geometry import make_cage

    return make_cage(TET_V, TET_F)


def tet_inner_mesh():
    """A small icosphere well inside the tetrahedron."""
    import trimesh

    from vbc.geometry.io import Mesh

    s = trimesh.creation.icosphere(subdivisions=2, radius=0.12)
    return Mesh(V=np.asarray(s.vertices) + 0.25, F=np.asarray(s.faces, dtype=np.int64))


def double_factory(cage):
    return PolygonMVC(cage) if cage.dim == 2 else TetBarycentric(cage)
