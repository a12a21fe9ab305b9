"""Local barycentric coordinates (Zhang, Deng, Hormann & Zheng 2014), solved with ADMM.

On an interior mesh with P1 coordinates W (n, K), minimize the (weighted) total variation

    sum_i sum_t vol_t psi_ti |grad W_i|_t

subject to, at every mesh vertex x_v: W_v >= 0, sum_i W_vi = 1, sum_i W_vi v_i = x_v, and the
piecewise-linear boundary values on the cage (which give the Lagrange property). This is convex;
as the authors did, we use ADMM with the splittings Z = G W (gradients) and Y = W (sign):

- W-step: a quadratic in W over the affine constraint set, solved in closed form with one
  factorization of ``H = rho L + mu M`` (L stiffness, M lumped mass) per solve: the (d+1) affine
  constraints per vertex are eliminated with multipliers ``Lambda = (R A - H B)(A^T A)^-1``;
- Z-step: group soft-thresholding of each simplex gradient (threshold ``psi / rho``);
- Y-step: clipping at zero.

The affine constraints hold exactly at every iterate; non-negativity holds to the ADMM residual
``max(-W)``, which the stopping rule drives below ``tol``. The returned weights are then made
exactly non-negative by :func:`restore_signs` (the ADMM's last few 1e-6 below zero become 0, the
affine constraints kept to rounding), so LBC never hands out a negative weight.
"""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from ..errors import VBCError
from ..geometry.cage import Cage
from .meshing import InteriorMesh, MeshCoordinates, interior_mesh


@dataclass
class LBCInfo:
    """Convergence report of :func:`lbc_weights`."""

    iterations: int
    converged: bool
    primal_residual: float  # max |W - Y| (negativity) and relative |GW - Z|
    min_weight: float  # of the returned weights (>= 0; the ADMM iterate's is ``-sign_residual``)
    tv: float
    sign_residual: float = 0.0  # max(-W) of the last ADMM iterate, removed by restore_signs


def element_wtv_weights(mesh: InteriorMesh, Vn: np.ndarray, c: float = 0.1) -> np.ndarray:
    """(m, K) weights Psi(|x - v_i|) of eq. 15 at the centroids of ``mesh``'s simplices;
    Vn (K, d) cage vertices in the unit frame."""
    from ..energies.smoothness import wtv_weight

    cent = mesh.Vn[mesh.T].mean(1)
    return wtv_weight(((cent[:, None, :] - Vn[None]) ** 2).sum(-1), c)


def lbc_weights(mesh: InteriorMesh, weighting: str = "tv", rho: float = 1.0, mu: float | None = None,
                max_iter: int = 3000, tol: float = 1e-5, W0: np.ndarray | None = None,
                c: float = 0.1, callback=None) -> tuple[np.ndarray, LBCInfo]:
    """Local barycentric coordinates at the vertices of ``mesh``.

    Parameters
    ----------
    mesh : InteriorMesh
    weighting : {'tv', 'wtv'}
        'tv': plain total variation (Zhang et al.); 'wtv': weighted by
        ``psi_i(x) = c + (1 - c) |x - v_i|^2`` (VBC paper eq. 15).
    rho, mu : float
        ADMM penalties of the gradient and sign splittings (unit frame); ``mu`` defaults to
        ``rho / h^2`` with h the mean edge length, which balances the two terms.
    max_iter : int
    tol : float
        Stop when ``max(-W) <= tol`` and the relative gradient residual is below ``tol`` (after at
        least 50 iterations) or the TV stalls below ``tol`` relative change.
    W0 : (n, K) array, optional
        Warm start (default: harmonic coordinates on the same mesh).

    Returns
    -------
    W : (n, K) float64 numpy array
    info : LBCInfo
    """
    from scipy.sparse.linalg import splu

    from .harmonic import harmonic_weights

    if weighting not in ("tv", "wtv"):
        raise VBCError(f"unknown LBC weighting {weighting!r}; use 'tv' or 'wtv'")
    cage = mesh.cage
    keep = cage.distinct  # exact duplicate vertices: solved once, the copies' columns stay 0
    if keep.size < cage.n_vertices:
        Wk, info = lbc_weights(_columns(mesh, keep), weighting, rho, mu, max_iter, tol,
                               None if W0 is None else np.asarray(W0)[:, keep], c, callback)
        return cage.expand(Wk), info
    n, d, K = mesh.n_vertices, mesh.dim, cage.n_vertices
    G = mesh.gradient.tocsr()  # (m*d, n)
    vol = mesh.volumes
    m = len(vol)
    Mv = mesh.lumped_mass
    L = mesh.stiffness
    b, bc = mesh.boundary_condition()
    I = mesh.interior
    if mu is None:
        E = mesh.Vn[mesh.T[:, :2]]
        hbar = float(np.linalg.norm(E[:, 0] - E[:, 1], axis=1).mean())
        mu = rho / hbar ** 2
    psi = element_wtv_weights(mesh, cage.Vn, c) if weighting == "wtv" else np.ones((m, K))
    A = np.concatenate([np.ones((K, 1)), cage.Vn], axis=1)  # (K, d+1)
    Bc = np.concatenate([np.ones((n, 1)), mesh.Vn], axis=1)  # (n, d+1)
    AtA_inv = np.linalg.inv(A.T @ A)

    H = (rho * L + mu * _diag(Mv)).tocsr()
    HII = H[I][:, I].tocsc()
    HIB_Wb = H[I][:, b] @ bc
    lu = splu(HII, permc_spec="MMD_AT_PLUS_A", diag_pivot_thresh=0.0,
              options=dict(SymmetricMode=True))  # H is SPD: symmetric ordering, no pivoting
    GtMt = (G.T.multiply(np.repeat(vol, d)[None, :])).tocsr()  # G^T diag(vol)
    BI = Bc[I]
    HBI = H[I][:, I] @ BI

    W = harmonic_weights(mesh) if W0 is None else np.array(W0, dtype=np.float64)
    W[b] = bc
    Z = (G @ W).reshape(m, d, K)
    U = np.zeros_like(Z)
    Y = np.clip(W, 0, None)
    P = np.zeros_like(W)
    thr = psi / rho  # (m, K)
    info = LBCInfo(0, False, np.inf, float(W.min()), np.inf)
    tv_prev = np.inf
    for it in range(1, max_iter + 1):
        # W-step (affine constraints exact)
        R = rho * (GtMt @ (Z - U).reshape(m * d, K)) + mu * Mv[:, None] * (Y - P)
        Rp = R[I] - HIB_Wb
        Lam = (Rp @ A - HBI) @ AtA_inv
        W[I] = _solve_columns(lu, np.asarray(Rp - Lam @ A.T))
        GW = (G @ W).reshape(m, d, K)
        # Z-step: group shrinkage per simplex and coordinate
        Q = GW + U
        nq = np.linalg.norm(Q, axis=1)  # (m, K)
        scale = np.clip(1.0 - thr / np.maximum(nq, 1e-300), 0.0, None)
        Z = Q * scale[:, None, :]
        # Y-step
        Y = np.clip(W + P, 0.0, None)
        U += GW - Z
        P += W - Y
        if it % 10 == 0 or it == max_iter:
            gnorm = np.linalg.norm(GW, axis=1)
            tv = float((vol[:, None] * psi * gnorm).sum())
            r_grad = float(np.sqrt((vol[:, None, None] * (GW - Z) ** 2).sum())
                           / max(np.sqrt((vol[:, None, None] * GW ** 2).sum()), 1e-300))
            neg = float(max(0.0, -W.min()))
            info = LBCInfo(it, False, max(neg, r_grad), float(W.min()), tv)
            if callback is not None:
                callback(info)
            stalled = abs(tv_prev - tv) <= tol * tv
            if it >= 50 and neg <= tol and (r_grad <= tol or stalled):
                info.converged = True
                break
            tv_prev = tv
    info.sign_residual = float(max(0.0, -W.min()))
    W[I] = restore_signs(W[I], A, BI)
    info.min_weight = float(W.min())
    return W, info


def restore_signs(W: np.ndarray, A: np.ndarray, B: np.ndarray, rounds: int = 8) -> np.ndarray:
    """Non-negative weights close to W with the same affine constraints, row by row.

    W (n, K) weights with ``W @ A = B`` and a few entries slightly below 0 (an iterative solver's
    residual); A (K, d+1) rows ``[1, v_i]``; B (n, d+1) rows ``[1, x]``. Each round clips at 0
    and puts the affine residual ``r = W A - B`` back in proportion to the weights themselves,
    ``W <- W (1 - A lam)`` with ``(A^T diag(W) A) lam = r``: weights at 0 stay 0, the others move
    by about |r|, so a round keeps them positive once the residual is small. Rows still off
    after ``rounds`` (a near-degenerate support) get the closest feasible weights in the L1 sense
    from a small linear program. Returns (n, K) with W >= 0 exactly and ``W A = B`` to rounding.
    """
    W = np.clip(np.array(W, dtype=np.float64), 0.0, None)
    B = np.asarray(B, dtype=np.float64)
    # rounding of W A over K terms, against |[1, x]|
    tol = 16 * A.shape[0] * np.finfo(np.float64).eps * (np.abs(B).max(axis=1, initial=0.0) + 1.0)
    off = _proportional_rounds(W, A, B, tol, rounds)
    for v in np.flatnonzero(off):
        W[v] = _nearest_feasible_l1(W[v], A, B[v])
    if off.any():  # HiGHS meets the equalities to ~1e-9: finish them the same way
        _proportional_rounds(W, A, B, tol, rounds)
    return W


def _proportional_rounds(W: np.ndarray, A: np.ndarray, B: np.ndarray, tol: np.ndarray,
                         rounds: int) -> np.ndarray:
    """restore_signs's rounds on W (n, K) in place; returns the (n,) mask of rows still off."""
    eye = np.eye(A.shape[1])
    for _ in range(rounds):
        r = W @ A - B
        bad = np.abs(r).max(axis=1) > tol
        if not bad.any():
            return bad
        Wb = W[bad]
        M = np.einsum("vk,ki,kj->vij", Wb, A, A)
        M += 1e-15 * np.trace(M, axis1=1, axis2=2)[:, None, None] * eye  # never exactly singular
        lam = np.linalg.solve(M, r[bad][..., None])[..., 0]
        W[bad] = np.clip(Wb * (1.0 - lam @ A.T), 0.0, None)
    return np.abs(W @ A - B).max(axis=1) > tol


def _nearest_feasible_l1(w: np.ndarray, A: np.ndarray, b: np.ndarray) -> np.ndarray:
    """min sum |u - w| over u >= 0 with A^T u = b, by HiGHS (the rare rows restore_signs's
    rounds leave: the feasible set is not empty for any point in the cage's hull)."""
    from scipy.optimize import linprog

    K = len(w)
    # u = w + p - q with p, q >= 0 and u >= 0: variables [u, p, q], u - p + q = w
    c = np.concatenate([np.zeros(K), np.ones(2 * K)])
    I = np.eye(K)
    A_eq = np.block([[A.T, np.zeros((A.shape[1], 2 * K))], [I, -I, I]])
    res = linprog(c, A_eq=A_eq, b_eq=np.concatenate([b, w]), bounds=(0, None), method="highs")
    return np.clip(res.x[:K], 0.0, None) if res.status == 0 else w


def _columns(mesh: InteriorMesh, keep: np.ndarray) -> InteriorMesh:
    """The same mesh for the cage of the distinct vertices ``keep`` (boundary values restricted)."""
    from dataclasses import replace

    merged, _ = mesh.cage.merged()
    return replace(mesh, cage=merged, boundary_W=mesh.boundary_W[:, keep], _locator=None)


def _solve_columns(lu, Rhs: np.ndarray) -> np.ndarray:
    """SuperLU solve one column at a time: ~4x faster than its multi-RHS path here."""
    return np.stack([lu.solve(np.ascontiguousarray(Rhs[:, k])) for k in range(Rhs.shape[1])], axis=1)


def _diag(x):
    import scipy.sparse as sp

    return sp.diags(x)


class LocalBarycentricCoordinates(MeshCoordinates):
    """Local barycentric coordinates (a :class:`vbc.coordinates.CoordinateFunction`).

    Parameters
    ----------
    cage : Cage
    h : float, optional
        Target mesh edge length in the unit frame (default 0.02 in 2D, 0.05 in 3D).
    mesh : InteriorMesh, optional
        Use this interior mesh (e.g. the one of a :class:`HarmonicCoordinates`).
    weighting : {'tv', 'wtv'}
    **solver : keyword arguments of :func:`lbc_weights` (rho, mu, max_iter, tol).

    Attributes
    ----------
    info : LBCInfo
        ADMM iterations, residual, minimum weight and TV.
    """

    name = "lbc"

    def __init__(self, cage: Cage, h: float | None = None, mesh: InteriorMesh | None = None,
                 weighting: str = "tv", backend: str = "auto", **solver):
        mesh = mesh if mesh is not None else interior_mesh(cage, h, backend)
        W, self.info = lbc_weights(mesh, weighting=weighting, **solver)
        super().__init__(mesh, W)


def local_barycentric_coordinates(cage: Cage, X, h: float | None = None, **kw) -> np.ndarray:
    """LBC W (n, K) of points X (n, d) (cage units); meshes and solves each call."""
    return LocalBarycentricCoordinates(cage, h, **kw)(X)
