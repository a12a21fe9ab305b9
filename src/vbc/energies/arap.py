"""As-rigid-as-possible energy of a cage-induced deformation (paper §5.4, eq. 17-19).

Pure functions on the deformation at mesh vertices. With rest vertices x, deformed vertices
phi(x) = W(x) V' and per-vertex rotations R_i, the uniform-weight discrete ARAP energy is

    E = mean_i (1/|n(i)|) sum_{j in n(i)} |(phi_i - phi_j) - R_i (x_i - x_j)|^2,

computed exactly by :func:`mesh_arap_energy` (with the best-fit R_i it is
:func:`vbc.metrics.arap_energy`). Drawing a vertex
uniformly and one incident edge uniformly, the squared residual of that edge is an unbiased
single-sample estimate of E (eq. 19); :func:`arap_edge_energy` averages it over a batch.

Rotations are stored as so(3) axis-angle vectors (3D) or angles (2D) and mapped to matrices by
:func:`rotation_matrices`; :func:`best_fit_rotations` gives the initial values (Sorkine-Alexa 2007).
"""
from __future__ import annotations

import numpy as np
import torch


def mesh_edges(F: np.ndarray, n: int) -> tuple[np.ndarray, np.ndarray]:
    """Directed edges of a triangle (or tet) mesh grouped by source vertex.

    Parameters
    ----------
    F : (m, 3|4) int array
    n : int
        Number of vertices.

    Returns
    -------
    ptr : (n+1,) int64 array; the out-neighbours of vertex i are ``nbr[ptr[i]:ptr[i+1]]``.
    nbr : (E,) int64 array (every undirected edge appears once in each direction).
    """
    F = np.asarray(F, dtype=np.int64)
    k = F.shape[1]
    E = np.concatenate([F[:, [a, b]] for a in range(k) for b in range(a + 1, k)])
    E = np.unique(np.sort(E, axis=1), axis=0)
    E = np.concatenate([E, E[:, ::-1]])
    E = E[np.lexsort((E[:, 1], E[:, 0]))]
    ptr = np.zeros(n + 1, dtype=np.int64)
    np.add.at(ptr, E[:, 0] + 1, 1)
    return np.cumsum(ptr), np.ascontiguousarray(E[:, 1])


def best_fit_rotations(X: np.ndarray, Xd: np.ndarray, ptr: np.ndarray, nbr: np.ndarray) -> np.ndarray:
    """Per-vertex rotations (n, d, d) best mapping rest edges x_i - x_j to deformed ones.

    R_i = argmin_{R in SO(d)} sum_j |(x'_i - x'_j) - R (x_i - x_j)|^2 (Kabsch, with the
    reflection fixed). Isolated vertices get the identity.
    """
    n, d = X.shape
    i = np.repeat(np.arange(n), np.diff(ptr))
    e, ed = X[i] - X[nbr], Xd[i] - Xd[nbr]
    S = np.zeros((n, d, d))
    np.add.at(S, i, np.einsum("ea,eb->eab", e, ed))  # sum e e'^T
    U, _, Vt = np.linalg.svd(S)
    R = np.einsum("nba,ncb->nac", Vt, U)  # V U^T
    neg = np.linalg.det(R) < 0
    if neg.any():
        Vt2 = Vt[neg].copy()
        Vt2[:, -1] *= -1
        R[neg] = np.einsum("nba,ncb->nac", Vt2, U[neg])
    R[np.diff(ptr) == 0] = np.eye(d)
    return R


def mesh_arap_energy(X: np.ndarray, Xd: np.ndarray, ptr: np.ndarray, nbr: np.ndarray,
                     R: np.ndarray | None = None) -> float:
    """Exact uniform-weight ARAP energy of a deformed mesh (the E of the module docstring).

    Parameters
    ----------
    X, Xd : (n, d) arrays
        Rest and deformed vertex positions.
    ptr, nbr : the directed edges from :func:`mesh_edges`.
    R : (n, d, d) array, optional
        Per-vertex rotations; default the best-fit ones (:func:`best_fit_rotations`).

    Returns
    -------
    float: mean over vertices with neighbours of (1/|n(i)|) sum_j |(x'_i - x'_j) - R_i (x_i - x_j)|^2.
    """
    if R is None:
        R = best_fit_rotations(X, Xd, ptr, nbr)
    n = len(X)
    deg = np.diff(ptr)
    i = np.repeat(np.arange(n), deg)
    res = (Xd[i] - Xd[nbr]) - np.einsum("eab,eb->ea", R[i], X[i] - X[nbr])
    per = np.bincount(i, (res ** 2).sum(1), minlength=n)
    ok = deg > 0
    return float((per[ok] / deg[ok]).mean())


def rotation_params(R: np.ndarray) -> np.ndarray:
    """Rotation matrices (n, d, d) -> parameters: angles (n, 1) in 2D, axis-angle (n, 3) in 3D."""
    R = np.asarray(R, dtype=np.float64)
    if R.shape[-1] == 2:
        return np.arctan2(R[:, 1, 0], R[:, 0, 0])[:, None]
    from scipy.spatial.transform import Rotation

    return Rotation.from_matrix(R).as_rotvec()


def so3_exp(w: torch.Tensor) -> torch.Tensor:
    """Rodrigues' formula: axis-angle vectors (n, 3) -> rotation matrices (n, 3, 3)."""
    th2 = (w * w).sum(-1, keepdim=True)[..., None]  # (n, 1, 1)
    th = th2.clamp_min(1e-24).sqrt()
    small = th2 < 1e-8
    A = torch.where(small, 1 - th2 / 6, torch.sin(th) / th)
    B = torch.where(small, 0.5 - th2 / 24, (1 - torch.cos(th)) / th2.clamp_min(1e-24))
    z = torch.zeros_like(w[:, 0])
    K = torch.stack([z, -w[:, 2], w[:, 1], w[:, 2], z, -w[:, 0], -w[:, 1], w[:, 0], z], -1).view(-1, 3, 3)
    eye = torch.eye(3, dtype=w.dtype, device=w.device).expand_as(K)
    return eye + A * K + B * (K @ K)


def rotation_matrices(params: torch.Tensor) -> torch.Tensor:
    """Parameters (n, 1) angles (2D) or (n, 3) axis-angle (3D) -> rotations (n, d, d)."""
    if params.shape[-1] == 1:
        c, s = torch.cos(params[:, 0]), torch.sin(params[:, 0])
        return torch.stack([c, -s, s, c], -1).view(-1, 2, 2)
    return so3_exp(params)


def arap_edge_energy(phi_i: torch.Tensor, phi_j: torch.Tensor, x_i: torch.Tensor, x_j: torch.Tensor,
                     R_i: torch.Tensor) -> torch.Tensor:
    """Mean over a batch of edges (i, j) of |(phi_i - phi_j) - R_i (x_i - x_j)|^2.

    Parameters
    ----------
    phi_i, phi_j : (b, d) tensors
        Deformed positions of the edge ends.
    x_i, x_j : (b, d) tensors
        Rest positions of the edge ends.
    R_i : (b, d, d) tensor
        Rotation of the source vertex of each edge.

    Returns
    -------
    Scalar tensor. With i drawn uniformly among vertices and j uniformly among i's neighbours, it
    is an unbiased estimate of the per-vertex-mean ARAP energy (eq. 18-19).
    """
    res = (phi_i - phi_j) - torch.einsum("bij,bj->bi", R_i, x_i - x_j)
    return (res * res).sum(-1).mean()
