"""Metrics that treat every coordinate method alike.

Every method is sampled at the vertices of one fine *reference mesh* of the cage interior
(:func:`reference_mesh`); energies are those of the piecewise-linear interpolant of those samples on
that mesh, so MVC, harmonic, LBC and VBC are measured with the same ruler. All lengths are in the
cage's unit frame (bounding box side 1), so figures do not depend on the cage's units.

- constraints (SPEC §1): ``min_W`` (most negative weight; < 0 means negativity), ``sum_err`` =
  max |sum W - 1|, ``repro_err`` = max |W V - x|, ``lagrange_err`` = max |W(v_j) - delta_ij|;
- ``dirichlet`` = sum_i int |grad W_i|^2, ``tv`` = sum_i int |grad W_i|, ``wtv`` = the weighted
  TV of eq. 15 (the energy LBC and VBC-wTV minimize);
- ``locality`` = mean over i of the area/volume fraction where W_i > 1e-3 (lumped vertex masses);
- ``sampled_tv``, ``sampled_dirichlet`` (:func:`sampled_energies`): a second ruler that does not
  go through a mesh, Monte Carlo over interior points with a central difference along one random
  direction each; unbiased for TV of smooth parts and of jumps alike (Crofton), where the P1
  interpolant of a discontinuous function (VBC's, across simplex boundaries) over-counts each jump
  by the zigzag of its level sets across the mesh;
- ``arap``: given a deformed cage and an interior (surface) mesh, the uniform-weight ARAP energy of
  the induced deformation phi(x) = W(x) V' (paper eq. 18-19), averaged over mesh vertices.
"""
from __future__ import annotations

import time

import numpy as np

from .baselines.lbc import element_wtv_weights
from .baselines.meshing import InteriorMesh, interior_mesh
from .energies.arap import mesh_arap_energy, mesh_edges
from .energies.smoothness import ABS_MEAN
from .errors import OutsideError, VBCError
from .geometry.cage import Cage

LOCALITY_EPS = 1e-3
RULER_STREAM = 0x52554C45
"""Salt of the ruler's random stream: ``default_rng([RULER_STREAM, seed])``, never the plain
``default_rng(seed)`` a fit's sample pool draws from. With the same stream the ruler's points were
mostly the training points of a fit with the same seed (both reject candidates from one sequence),
and a fit's ruler energy read low: 0.4-3.8% (TV) and 1.4-12.6% (Dirichlet) below the same model's
on independent points (bench/bench_pool.md). Fit seeds are below 2^32, one word, so no fit's
stream is this one."""


def reference_mesh(cage: Cage, h: float | None = None, backend: str = "auto") -> InteriorMesh:
    """The fine interior mesh on which metrics are computed (default h = 0.01 2D / 0.03 3D)."""
    if h is None:
        h = 0.01 if cage.dim == 2 else 0.03
    return interior_mesh(cage, h, backend)


def _grad_norms(mesh: InteriorMesh, W: np.ndarray) -> np.ndarray:
    """(m, K) norms of the gradient of each coordinate on each simplex."""
    m, d = len(mesh.volumes), mesh.dim
    if getattr(W, "ndim", 0) != 2 or W.shape[0] != mesh.gradient.shape[1]:
        raise VBCError(f"W must be (n, K) with one row per mesh vertex (n = {mesh.gradient.shape[1]}), "
                       f"got shape {getattr(W, 'shape', None)}")
    return np.linalg.norm((mesh.gradient @ W).reshape(m, d, -1), axis=1)


def element_dirichlet(mesh: InteriorMesh, W: np.ndarray) -> np.ndarray:
    """(m,) each simplex's share of the Dirichlet energy of the P1 interpolant of W (n, K)."""
    return (mesh.volumes[:, None] * _grad_norms(mesh, W) ** 2).sum(1)


def dirichlet_energy(mesh: InteriorMesh, W: np.ndarray) -> float:
    """sum_i int |grad W_i|^2 of the P1 interpolant of W (n, c) on ``mesh``.

    W holds one column per function at the n mesh vertices: the K coordinates of a method, or any
    other c functions (one column, a subset of coordinates), so its width is not checked against K.
    """
    return float(element_dirichlet(mesh, W).sum())


def total_variation(mesh: InteriorMesh, W: np.ndarray) -> float:
    """sum_i int |grad W_i| of the P1 interpolant of W (n, c) on ``mesh`` (any c functions, as
    :func:`dirichlet_energy`)."""
    return float((mesh.volumes[:, None] * _grad_norms(mesh, W)).sum())


def weighted_total_variation(mesh: InteriorMesh, W: np.ndarray, Vn: np.ndarray, c: float = 0.1) -> float:
    """sum_i int Psi(|x - v_i|) |grad W_i| (paper eq. 15, Psi(t) = c + (1 - c) t^2) of the P1
    interpolant; Vn (K, d) cage vertices in the unit frame, Psi taken at element centroids."""
    psi = element_wtv_weights(mesh, Vn, c)
    return float((mesh.volumes[:, None] * psi * _grad_norms(mesh, W)).sum())


def locality(mesh: InteriorMesh, W: np.ndarray, eps: float = LOCALITY_EPS) -> float:
    """Mean over cage vertices of the area/volume fraction where W_i > eps (lumped masses)."""
    Mv = mesh.lumped_mass
    return float(((W > eps) * Mv[:, None]).sum(0).mean() / Mv.sum())


def constraint_violations(coords, mesh: InteriorMesh, W: np.ndarray | None = None) -> dict:
    """SPEC §1 violations of ``coords`` sampled at the vertices of ``mesh`` (unit frame).

    Returns
    -------
    dict with ``min_W``, ``sum_err``, ``repro_err``, ``lagrange_err`` (floats).
    """
    cage = coords.cage
    if W is None:
        W = coords(mesh.V)
    Wv = coords(cage.V)
    return {
        "min_W": float(W.min()),
        "sum_err": float(np.abs(W.sum(1) - 1.0).max()),
        "repro_err": float(np.abs(W @ cage.Vn - mesh.Vn).max()),
        "lagrange_err": float(np.abs(Wv - cage.lagrange_matrix()).max()),  # e_(first copy) at duplicates
    }


def arap_energy(coords, V_deformed: np.ndarray, V_mesh: np.ndarray, F_mesh: np.ndarray,
                W: np.ndarray | None = None) -> float:
    """Uniform-weight ARAP energy of the deformation induced on a mesh by a deformed cage.

    Parameters
    ----------
    coords : CoordinateFunction
    V_deformed : (K, d) array
        Deformed cage vertices (user units, same order as ``coords.cage``).
    V_mesh : (n, d) array
        Rest mesh vertices (user units, inside the cage).
    F_mesh : (m, 3|4) int array
        Mesh triangles or tetrahedra (edges give the neighbourhoods).
    W : (n, K) array, optional
        Precomputed ``coords(V_mesh)``.

    Returns
    -------
    float
        mean over vertices i of (1/|n(i)|) sum_j |(x'_i - x'_j) - R_i (x_i - x_j)|^2 with the
        best-fit rotations R_i, in the rest cage's unit frame
        (:func:`vbc.energies.arap.mesh_arap_energy`).
    """
    from .geometry.cage import check_points, check_triangles

    cage = coords.cage
    Vd = cage.with_vertices(V_deformed)
    V_mesh = check_points(V_mesh, cage.dim, what="mesh vertices")
    F_mesh = check_triangles(F_mesh, len(V_mesh), "F_mesh", sizes=(3, 4))
    if W is None:
        W = coords(V_mesh)
    elif np.shape(W) != (len(V_mesh), cage.n_vertices):
        raise VBCError(f"W must be ({len(V_mesh)}, {cage.n_vertices}), got shape {np.shape(W)}")
    X = cage.norm.to_unit(V_mesh)
    Xd = W @ cage.norm.to_unit(Vd)
    ptr, nbr = mesh_edges(F_mesh, len(X))
    return mesh_arap_energy(X, Xd, ptr, nbr)


def ruler_samples(cage, n: int = 200000, h: float = 2.5e-3, seed: int = 0):
    """The samples of :func:`sampled_energies`: (X (n, d) unit frame, uniform in the cage at least
    ``h`` from its boundary; U (n, d) one random unit direction each; each sample's distance to the
    boundary (n,)), drawn from a stream of their own (:data:`RULER_STREAM`), so that no seed gives
    the points a fit trained on."""
    rng = np.random.default_rng([RULER_STREAM, seed])  # its own stream: never a fit's sample pool
    return draw_ruler_samples(cage, n, h, rng)


def draw_ruler_samples(cage, n: int, h: float, rng: np.random.Generator):
    """:func:`ruler_samples`'s (X, U, boundary distance) drawn from ``rng``."""
    from .geometry.sampling import sample_inside

    X, bd = sample_inside(cage, n, rng, min_boundary_dist=h, return_boundary_dist=True)
    U = rng.normal(size=(n, cage.dim))
    U /= np.linalg.norm(U, axis=1, keepdims=True)
    return X, U, bd


def sampled_energies(coords, n: int = 200000, h: float = 2.5e-3, seed: int = 0,
                     batch: int = 20000) -> dict:
    """TV and Dirichlet energy of ``coords`` by Monte Carlo, without a mesh (unit frame).

    Samples x uniform in the cage at least ``h`` from its boundary, one random unit direction u
    each, g = (W(x + h u) - W(x - h u)) / 2h. Then E|g_i| = |grad W_i| E|u_1| and
    E g_i^2 = |grad W_i|^2 / d, so TV = vol E[sum_i |g_i|] / E|u_1| and Dirichlet =
    vol d E[sum_i g_i^2]. A jump J across a surface S counts J |S| in TV at any h; in the Dirichlet
    energy it counts about J^2 |S| / 2h (a discontinuous function has none), so that figure is
    only comparable at one h.

    Returns
    -------
    dict with ``sampled_tv``, ``sampled_dirichlet``, ``sampled_n``, ``sampled_h``.
    """
    from .training.config import check_int, check_positive, check_seed

    check_int("n", n, 1, flag="the n argument")
    check_int("batch", batch, 1, flag="the batch argument")
    check_positive("h", h, flag="the h argument")
    if h > 0.1:
        raise VBCError(f"h must be a finite-difference step of at most 0.1 (unit frame), got {h!r}")
    check_seed(seed)
    cage = coords.cage
    d = cage.dim
    X, U, _ = ruler_samples(cage, n, h, seed)
    abs_mean = ABS_MEAN[d]
    tv = dr = 0.0
    used = 0
    for s in range(0, n, batch):
        x, u = X[s:s + batch], U[s:s + batch]
        P = np.concatenate([x + h * u, x - h * u])
        while True:  # a VBC field can leave rare interior points uncovered: drop those samples
            try:
                W = coords(cage.norm.from_unit(P))
                break
            except OutsideError as e:
                if e.indices is None or len(P) <= 2:
                    raise
                bad = np.unique(np.asarray(e.indices) % (len(P) // 2))
                keep = np.setdiff1d(np.arange(len(P) // 2), bad)
                P = np.concatenate([P[: len(P) // 2][keep], P[len(P) // 2:][keep]])
        m = len(P) // 2
        g = (W[:m] - W[m:]) / (2 * h)
        tv += float(np.abs(g).sum())
        dr += float((g * g).sum())
        used += m
    vol = abs(cage.volume()) * cage.norm.scale ** d
    return {"sampled_tv": vol * tv / used / abs_mean, "sampled_dirichlet": vol * d * dr / used,
            "sampled_n": used, "sampled_dropped": n - used, "sampled_h": h}


def evaluate_metrics(coords, mesh: InteriorMesh, deformed: np.ndarray | None = None,
                     surface: tuple[np.ndarray, np.ndarray] | None = None) -> dict:
    """All metrics of one method on the reference ``mesh``.

    Parameters
    ----------
    coords : CoordinateFunction
    mesh : InteriorMesh
        Reference mesh (from :func:`reference_mesh`).
    deformed : (K, d) array, optional
        Deformed cage; with ``surface`` adds ``arap``.
    surface : (V, F), optional
        Interior mesh for the ARAP energy (default: the reference mesh).

    Returns
    -------
    dict: constraint violations, ``dirichlet``, ``tv``, ``locality``, ``eval_seconds`` (time to
    evaluate at the reference vertices) and optionally ``arap``.
    """
    t = time.perf_counter()
    W = coords(mesh.V)
    secs = time.perf_counter() - t
    out = constraint_violations(coords, mesh, W)
    out.update(dirichlet=dirichlet_energy(mesh, W), tv=total_variation(mesh, W),
               wtv=weighted_total_variation(mesh, W, coords.cage.Vn),
               locality=locality(mesh, W), eval_seconds=secs)
    if deformed is not None:
        if surface is None:
            out["arap"] = arap_energy(coords, deformed, mesh.V, mesh.T, W)
        else:
            out["arap"] = arap_energy(coords, deformed, surface[0], surface[1])
    return out
