"""Inverse-deformation energy (paper §5.5, eq. 20) and the vertex Laplacian it uses.

Given surface samples x_i of a rest mesh S (area-uniform) and their images x'_i on the target S',

    I = A(S) mean_i |phi(x_i) - x'_i| + lambda mean_i (|Lap phi|(x_i) - |Lap x'|(x_i))^2,

where |Lap f|(x_i) is the norm of the vertex Laplacian of f at the corners of x_i's triangle,
interpolated linearly (barycentric) onto x_i; lambda = 1e-4 (paper).

The Laplacian is the uniform graph Laplacian scaled to approximate the Laplace-Beltrami operator,
Lap f(v_k) = 4 (mean_{l in n(k)} f(v_l) - f(v_k)) / mean_{l in n(k)} |v_l - v_k|^2 (exact for a
quadratic f on a regular 1-ring), built once on the rest mesh so that it is a fixed linear operator
(|Lap x| is then about the mean curvature normal's length, in 1/length units; the plain uniform
Laplacian would make the lambda term vanish). Pure functions; lengths in the caller's frame.
"""
from __future__ import annotations

import numpy as np
import scipy.sparse as sp
import torch

LAMBDA = 1e-4


def vertex_laplacian(V: np.ndarray, F: np.ndarray) -> sp.csr_matrix:
    """(n, n) scaled uniform Laplacian of the mesh (V, F) (see the module docstring).

    Parameters
    ----------
    V : (n, d) float array, rest vertices.
    F : (m, 3) int array, triangles.
    """
    from .arap import mesh_edges

    V = np.asarray(V, dtype=np.float64)
    n = len(V)
    ptr, nbr = mesh_edges(F, n)
    i = np.repeat(np.arange(n), np.diff(ptr))
    deg = np.diff(ptr).astype(np.float64)
    l2 = ((V[i] - V[nbr]) ** 2).sum(1)
    h2 = np.bincount(i, l2, minlength=n) / np.maximum(deg, 1)
    s = np.where(deg > 0, 4.0 / np.maximum(h2 * np.maximum(deg, 1), 1e-300), 0.0)  # 4 / (deg h^2)
    A = sp.csr_matrix((s[i], (i, nbr)), shape=(n, n))
    return (A - sp.diags(np.asarray(A.sum(1)).ravel())).tocsr()


def surface_area(V: np.ndarray, F: np.ndarray) -> float:
    """Total area of a triangle mesh (2D or 3D vertices)."""
    V = np.asarray(V, dtype=np.float64)
    a, b, c = V[F[:, 0]], V[F[:, 1]], V[F[:, 2]]
    if V.shape[1] == 2:
        u, w = b - a, c - a
        return float(0.5 * np.abs(u[:, 0] * w[:, 1] - u[:, 1] * w[:, 0]).sum())
    return float(0.5 * np.linalg.norm(np.cross(b - a, c - a), axis=1).sum())


def sample_surface(V: np.ndarray, F: np.ndarray, n: int, rng: np.random.Generator):
    """n area-uniform random points on a triangle mesh.

    Returns
    -------
    face : (n,) int64 triangle of each sample; bary : (n, 3) float64 barycentric coordinates.
    """
    V = np.asarray(V, dtype=np.float64)
    a, b, c = V[F[:, 0]], V[F[:, 1]], V[F[:, 2]]
    if V.shape[1] == 2:
        u, w = b - a, c - a
        area = 0.5 * np.abs(u[:, 0] * w[:, 1] - u[:, 1] * w[:, 0])
    else:
        area = 0.5 * np.linalg.norm(np.cross(b - a, c - a), axis=1)
    face = rng.choice(len(F), size=n, p=area / area.sum())
    r1, r2 = rng.random(n), rng.random(n)
    s = np.sqrt(r1)
    bary = np.stack([1 - s, s * (1 - r2), s * r2], 1)
    return face.astype(np.int64), bary


def inverse_deformation_energy(phi: torch.Tensor, target: torch.Tensor, lap_phi: torch.Tensor | None,
                               lap_target: torch.Tensor | None, area: float,
                               lam: float = LAMBDA) -> torch.Tensor:
    """Eq. 20 from samples.

    Parameters
    ----------
    phi, target : (n, d) tensors
        phi(x_i) and x'_i at the data samples.
    lap_phi, lap_target : (m,) tensors or None
        |Lap phi|(x_i) and |Lap x'|(x_i) at the regularizer's samples (may be a subset or other
        samples than the data term's; None drops the term).
    area : float
        A(S), the rest surface area.
    lam : float
        Weight of the Laplacian term (paper 1e-4).

    Returns
    -------
    Scalar tensor.
    """
    e = area * (phi - target).norm(dim=-1).mean()
    if lap_phi is not None and lam:
        e = e + lam * ((lap_phi - lap_target) ** 2).mean()
    return e
