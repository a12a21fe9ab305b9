"""Barycentric coordinates of points in simplices (triangles in 2D, tetrahedra in 3D)."""
from __future__ import annotations

import numpy as np
import torch


def simplex_barycentric(X: np.ndarray, S: np.ndarray) -> np.ndarray:
    """Barycentric coordinates of points in simplices, float64 numpy.

    Parameters
    ----------
    X : (n, d) array
        Points.
    S : (n, d+1, d) or (d+1, d) array
        Simplex corners, one simplex per point or one for all.

    Returns
    -------
    B : (n, d+1) array
        ``B @ corners == X`` and ``B.sum(1) == 1``; all ``B >= 0`` iff the point is inside.
    """
    X = np.asarray(X, dtype=np.float64)
    S = np.asarray(S, dtype=np.float64)
    if S.ndim == 2:
        S = np.broadcast_to(S, (X.shape[0],) + S.shape)
    T = np.swapaxes(S[:, 1:] - S[:, :1], 1, 2)  # (n, d, d): columns are edge vectors
    rhs = (X - S[:, 0])[..., None]
    b = np.linalg.solve(T, rhs)[..., 0]
    return np.concatenate([1.0 - b.sum(1, keepdims=True), b], axis=1)


def simplex_barycentric_torch(X: torch.Tensor, S: torch.Tensor) -> torch.Tensor:
    """Torch version of :func:`simplex_barycentric` (any float dtype, any device, differentiable).

    X : (..., d), S : (..., d+1, d) -> (..., d+1)
    """
    T = (S[..., 1:, :] - S[..., :1, :]).transpose(-1, -2)
    b = torch.linalg.solve(T, (X - S[..., 0, :]).unsqueeze(-1)).squeeze(-1)
    return torch.cat([1.0 - b.sum(-1, keepdim=True), b], dim=-1)


def affine_inverse(S: np.ndarray):
    """Per-simplex affine maps to barycentrics: ``b[1:] = A @ (x - o)``.

    S : (m, d+1, d) -> A (m, d, d), o (m, d). Precomputed once for fast point location.
    """
    S = np.asarray(S, dtype=np.float64)
    T = np.swapaxes(S[:, 1:] - S[:, :1], 1, 2)
    return np.linalg.inv(T), S[:, 0].copy()
