"""A small headless renderer for triangle meshes on matplotlib axes (no display, no GPU).

Orthographic camera, painter's algorithm (faces sorted far to near), two-sided Lambert shading,
vertex-clustering decimation for big meshes. Drawn as one 2D ``PolyCollection``, which is much
faster than ``mplot3d`` and gives the same picture at figure resolution.
"""
from __future__ import annotations

import numpy as np

LIGHT = np.array([0.35, 0.55, 1.0]) / np.linalg.norm([0.35, 0.55, 1.0])  # in view coordinates


def view_rotation(azim: float = -35.0, elev: float = 20.0) -> np.ndarray:
    """(3, 3) rotation taking world (y up) to view coordinates: x right, y up, z toward the viewer."""
    a, e = np.radians(azim), np.radians(elev)
    Ry = np.array([[np.cos(a), 0, np.sin(a)], [0, 1, 0], [-np.sin(a), 0, np.cos(a)]])
    Rx = np.array([[1, 0, 0], [0, np.cos(e), -np.sin(e)], [0, np.sin(e), np.cos(e)]])
    return Rx @ Ry


def decimate(V: np.ndarray, F: np.ndarray, max_faces: int):
    """Vertex-clustering decimation to at most ``max_faces`` triangles.

    Returns
    -------
    V2 : (n2, 3) float64 cluster centroids
    F2 : (m2, 3) int64 faces, m2 <= max_faces
    cluster : (n,) int64 cluster index of each input vertex (average per-vertex data with it)
    """
    V = np.asarray(V, dtype=np.float64)
    F = np.asarray(F, dtype=np.int64)
    if len(F) <= max_faces:
        return V, F, np.arange(len(V))
    lo, ext = V.min(0), np.maximum(np.ptp(V, axis=0), 1e-12)
    k = max(2.0, np.sqrt(max_faces / 2.0))  # cells along the longest side (surface ~ k^2 cells)
    while True:
        h = ext.max() / k
        cell = np.floor((V - lo) / h).astype(np.int64)
        _, cluster = np.unique(cell, axis=0, return_inverse=True)
        cluster = cluster.reshape(-1)
        F2 = cluster[F]
        F2 = F2[(F2[:, 0] != F2[:, 1]) & (F2[:, 1] != F2[:, 2]) & (F2[:, 2] != F2[:, 0])]
        F2 = np.unique(F2, axis=0)
        if len(F2) <= max_faces or k <= 2:
            break
        k *= 0.85 * np.sqrt(max_faces / len(F2))
    n2 = int(cluster.max()) + 1
    cnt = np.bincount(cluster, minlength=n2).astype(np.float64)
    V2 = np.stack([np.bincount(cluster, V[:, i], minlength=n2) for i in range(3)], 1) / cnt[:, None]
    return V2, F2[:max_faces], cluster


def cluster_mean(values: np.ndarray, cluster: np.ndarray) -> np.ndarray:
    """Average per-vertex ``values`` (n,) over the clusters of :func:`decimate`."""
    n2 = int(cluster.max()) + 1
    return np.bincount(cluster, values, minlength=n2) / np.bincount(cluster, minlength=n2)


def draw_mesh(ax, V: np.ndarray, F: np.ndarray, R: np.ndarray, vertex_values=None, cmap=None,
              norm=None, color=(0.78, 0.80, 0.84), max_faces: int = 20000, ambient: float = 0.3):
    """Draw a shaded 3D triangle mesh on 2D axes ``ax`` seen through rotation ``R``.

    Parameters
    ----------
    V : (n, 3) float64, F : (m, 3) int
        The mesh.
    R : (3, 3) view rotation (see :func:`view_rotation`).
    vertex_values : (n,) float, optional
        Painted through ``cmap``/``norm`` (face color = colour of the mean of its vertex values).
    max_faces : int
        Meshes with more faces are decimated first.
    """
    from matplotlib.collections import PolyCollection

    V2, F2, cluster = decimate(V, F, max_faces)
    P = V2 @ R.T
    tri = P[F2]  # (m, 3, 3) in view coordinates
    n = np.cross(tri[:, 1] - tri[:, 0], tri[:, 2] - tri[:, 0])
    n /= np.maximum(np.linalg.norm(n, axis=1, keepdims=True), 1e-300)
    shade = ambient + (1.0 - ambient) * np.abs(n @ LIGHT)
    if vertex_values is not None:
        vals = cluster_mean(np.asarray(vertex_values, dtype=np.float64), cluster)
        rgba = np.asarray(cmap(norm(vals[F2].mean(1))))
    else:
        rgba = np.tile(np.append(np.asarray(color, dtype=np.float64), 1.0), (len(F2), 1))
    rgba[:, :3] *= shade[:, None]
    order = np.argsort(tri[:, :, 2].mean(1))  # far (small z) first
    pc = PolyCollection(tri[order, :, :2], facecolors=rgba[order], edgecolors="none",
                        antialiaseds=False)
    ax.add_collection(pc)
    return pc


def draw_wire(ax, V: np.ndarray, E: np.ndarray, R: np.ndarray, **kw):
    """Cage edges ``E`` (e, 2) projected through ``R``."""
    from matplotlib.collections import LineCollection

    P = (np.asarray(V, dtype=np.float64) @ R.T)[:, :2]
    lc = LineCollection(P[E], **kw)
    ax.add_collection(lc)
    return lc


def project(V: np.ndarray, R: np.ndarray) -> np.ndarray:
    """(n, 2) screen coordinates of points V (n, 3)."""
    return (np.asarray(V, dtype=np.float64) @ R.T)[:, :2]
