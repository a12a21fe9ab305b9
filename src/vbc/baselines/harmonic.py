"""Harmonic coordinates (Joshi et al. 2007) on a quality mesh of the cage interior.

Each W_i solves the Laplace equation inside the cage with boundary values piecewise linear on the
cage edges (2D) / faces (3D), discretized with P1 finite elements (cotangent Laplacian) on an
:class:`~vbc.baselines.meshing.InteriorMesh`; the interior system is factorized once and solved for
all K right-hand sides. Queries are located in the mesh and interpolated linearly.
"""
from __future__ import annotations

import numpy as np

from ..geometry.cage import Cage
from .meshing import InteriorMesh, MeshCoordinates, interior_mesh


def harmonic_weights(mesh: InteriorMesh) -> np.ndarray:
    """Discrete harmonic coordinates at the mesh vertices.

    Parameters
    ----------
    mesh : InteriorMesh

    Returns
    -------
    W : (n, K) float64 numpy array
        ``L[I, :] @ W = 0`` at interior vertices I, ``W[b] = bc`` on the boundary.
    """
    from scipy.sparse.linalg import splu

    L = mesh.stiffness.tocsr()
    b, bc = mesh.boundary_condition()
    I = mesh.interior
    W = np.zeros((mesh.n_vertices, mesh.cage.n_vertices))
    W[b] = bc
    if I.size:
        LII = L[I][:, I].tocsc()
        rhs = -(L[I][:, b] @ bc)
        W[I] = splu(LII).solve(np.asarray(rhs))
    return W


class HarmonicCoordinates(MeshCoordinates):
    """Harmonic coordinates of a cage (a :class:`vbc.coordinates.CoordinateFunction`).

    Parameters
    ----------
    cage : Cage
    h : float, optional
        Target mesh edge length in the unit frame (default 0.02 in 2D, 0.05 in 3D); smaller is
        more accurate and slower.
    mesh : InteriorMesh, optional
        Use this interior mesh instead of building one (e.g. to share it with LBC).
    backend : str
        Meshing backend, see :func:`~vbc.baselines.meshing.interior_mesh`.

    Examples
    --------
    >>> from vbc.geometry import make_cage
    >>> hc = HarmonicCoordinates(make_cage([[0, 0], [1, 0], [1, 1], [0, 1]]), h=0.05)
    >>> bool(abs(hc([[0.5, 0.5]])[0] - 0.25).max() < 1e-2)
    True
    """

    name = "harmonic"

    def __init__(self, cage: Cage, h: float | None = None, mesh: InteriorMesh | None = None,
                 backend: str = "auto"):
        mesh = mesh if mesh is not None else interior_mesh(cage, h, backend)
        super().__init__(mesh, harmonic_weights(mesh))


def harmonic_coordinates(cage: Cage, X, h: float | None = None) -> np.ndarray:
    """Harmonic coordinates W (n, K) of points X (n, d) (cage units); meshes the cage each call."""
    return HarmonicCoordinates(cage, h)(X)
