"""The one headless renderer of vbc: figures and animation frames (matplotlib, no pyplot, no GPU).

- :func:`new_figure` / :func:`save_png` / :func:`figure_rgb`: an explicit ``Figure`` on its own
  ``FigureCanvasAgg``, so drawing never picks (or needs) the caller's matplotlib backend.
- :func:`parse_view` / :func:`view_rotation`: the one camera convention, ``--view AZIM,ELEV`` in
  degrees, y up: azimuth turns about the y axis, elevation tilts toward the viewer.
- :func:`decimate`: vertex-clustering decimation fixed on one pose (:class:`Decimation`), applied to
  any pose and any per-vertex data of the same mesh, so every animation frame has the same faces.
- :func:`draw_mesh` / :func:`draw_wire`: a triangle mesh (2D flat; 3D orthographic, painter's
  algorithm, two-sided Lambert) and cage edges as 2D collections on matplotlib axes, much faster
  than ``mplot3d`` and the same picture at figure resolution.
- :class:`FrameRenderer`: RGB images of a deforming mesh and its cage (``vbc animate``).
"""
from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass
from functools import cached_property

import numpy as np

from ..errors import VBCError

DPI = 100
DEFAULT_VIEW = (-35.0, 20.0)  # (azimuth, elevation) in degrees, y up
LIGHT = np.array([0.35, 0.55, 1.0]) / np.linalg.norm([0.35, 0.55, 1.0])  # in view coordinates
AMBIENT = 0.3  # shade = AMBIENT + (1 - AMBIENT) |n . LIGHT|
MESH_COLOR = (0.78, 0.80, 0.84)
EDGE_DARKEN = 0.55  # 2D meshes: edges in the face colour times this


# --------------------------------------------------------------------------- figures
def new_figure(size: tuple[int, int]):
    """A matplotlib ``Figure`` of ``size`` = (width, height) pixels on its own Agg canvas."""
    from matplotlib.backends.backend_agg import FigureCanvasAgg
    from matplotlib.figure import Figure

    w, h = (int(s) for s in size)
    fig = Figure(figsize=(w / DPI, h / DPI), dpi=DPI)
    FigureCanvasAgg(fig)
    return fig


def save_png(fig, path, **kw) -> None:
    """Write ``fig`` as a PNG at ``path`` atomically (temporary file, then rename)."""
    from ..geometry.io import atomic_path

    with atomic_path(path) as tmp:
        fig.savefig(tmp, dpi=DPI, format="png", **kw)


def figure_rgb(fig) -> np.ndarray:
    """(h, w, 3) uint8 image of ``fig``."""
    fig.canvas.draw()
    return np.asarray(fig.canvas.buffer_rgba())[..., :3].copy()


# --------------------------------------------------------------------------- camera
def parse_view(spec: str | Sequence[float] | None) -> tuple[float, float]:
    """``"AZIM,ELEV"`` (degrees) or an (azim, elev) pair -> (azim, elev); None -> DEFAULT_VIEW."""
    if spec is None:
        return DEFAULT_VIEW
    try:
        parts = spec.split(",") if isinstance(spec, str) else list(spec)
        a, e = (float(x) for x in parts)
    except (TypeError, ValueError):
        raise VBCError(f"--view {spec}: expected AZIM,ELEV in degrees, e.g. --view -35,20")
    if not (np.isfinite(a) and np.isfinite(e)):
        raise VBCError(f"--view {spec}: the angles must be finite numbers of degrees, e.g. -35,20")
    if not (-90 <= e <= 90 and abs(a) <= 3600):  # past them a view flips, or is no angle (1e300 degrees)
        raise VBCError(f"--view {spec}: give an azimuth in -3600..3600 and an elevation in -90..90 degrees, "
                       "e.g. -35,20")
    return a, e


def view_rotation(azim: float = DEFAULT_VIEW[0], elev: float = DEFAULT_VIEW[1]) -> np.ndarray:
    """(3, 3) rotation taking world (y up) to view coordinates: x right, y up, z toward the viewer."""
    a, e = np.radians(azim), np.radians(elev)
    Ry = np.array([[np.cos(a), 0, np.sin(a)], [0, 1, 0], [-np.sin(a), 0, np.cos(a)]])
    Rx = np.array([[1, 0, 0], [0, np.cos(e), -np.sin(e)], [0, np.sin(e), np.cos(e)]])
    return Rx @ Ry


def project(V: np.ndarray, R: np.ndarray | None) -> np.ndarray:
    """(n, 2) screen coordinates of points V (n, 3) seen through R; 2D points (n, 2) unchanged."""
    V = np.asarray(V, dtype=np.float64)
    return V if V.shape[1] == 2 else (V @ R.T)[:, :2]


# --------------------------------------------------------------------------- decimation
@dataclass(frozen=True)
class Decimation:
    """Vertex clustering of a mesh: ``cluster`` (n,) int64 cluster of each input vertex, ``F``
    (m2, 3) int64 faces over the clusters. :meth:`apply` maps any pose or per-vertex data of
    the mesh to the clusters (means), so it commutes with affine maps of the pose."""

    cluster: np.ndarray
    F: np.ndarray

    @property
    def n_clusters(self) -> int:
        return int(self.cluster.max()) + 1 if len(self.cluster) else 0

    @cached_property
    def identity(self) -> bool:
        return bool(np.array_equal(self.cluster, np.arange(len(self.cluster))))

    def apply(self, values: np.ndarray) -> np.ndarray:
        """(n, ...) per-vertex values -> (n_clusters, ...) their means per cluster."""
        values = np.asarray(values, dtype=np.float64)
        if self.identity:
            return values
        flat = values.reshape(len(values), -1)
        c = self.n_clusters
        cnt = np.bincount(self.cluster, minlength=c).astype(np.float64)
        out = np.stack([np.bincount(self.cluster, flat[:, k], minlength=c) for k in range(flat.shape[1])], 1)
        return (out / cnt[:, None]).reshape((c,) + values.shape[1:])


def decimate(V: np.ndarray, F: np.ndarray, max_faces: int) -> Decimation:
    """Vertex-clustering decimation of the mesh (V (n, d), F (m, 3)) to at most ``max_faces``.

    Vertices are clustered on a grid fitted to this pose; faces that collapse are dropped, and of
    faces on the same three clusters the first (with its orientation) is kept. Under budget, the
    identity clustering is returned.
    """
    from ..training.config import check_int

    check_int("max_faces", max_faces, 1, None, "--max-faces")
    V = np.asarray(V, dtype=np.float64)
    F = np.asarray(F, dtype=np.int64)
    if len(F) <= max_faces:
        return Decimation(np.arange(len(V)), F)
    lo, ext = V.min(0), max(float(np.ptp(V, axis=0).max()), 1e-12)
    k = max(2.0, np.sqrt(max_faces / 2.0))  # cells along the longest side (surface ~ k^2 cells)
    while True:
        cell = np.floor((V - lo) / (ext / k)).astype(np.int64)
        _, cluster = np.unique(cell, axis=0, return_inverse=True)
        cluster = cluster.reshape(-1)
        F2 = cluster[F]
        F2 = F2[(F2[:, 0] != F2[:, 1]) & (F2[:, 1] != F2[:, 2]) & (F2[:, 2] != F2[:, 0])]
        _, first = np.unique(np.sort(F2, axis=1), axis=0, return_index=True)
        F2 = F2[np.sort(first)]
        if len(F2) <= max_faces or k <= 2:
            break
        k = max(2.0, k * 0.85 * np.sqrt(max_faces / len(F2)))
    return Decimation(cluster, F2[:max_faces])


# --------------------------------------------------------------------------- drawing
def face_colors(F: np.ndarray, color) -> np.ndarray:
    """(m, 3) RGB of faces F (m, 3): ``color`` (3,) for all, or (n, 3) per vertex (face = mean)."""
    col = np.asarray(color, dtype=np.float64)[..., :3]
    return col[F].mean(1) if col.ndim == 2 else np.tile(col, (len(F), 1))


def shading(tri: np.ndarray, ambient: float = AMBIENT) -> np.ndarray:
    """(m,) two-sided Lambert factor of triangles tri (m, 3, 3) in view coordinates."""
    n = np.cross(tri[:, 1] - tri[:, 0], tri[:, 2] - tri[:, 0])
    n /= np.maximum(np.linalg.norm(n, axis=1, keepdims=True), 1e-300)
    return ambient + (1.0 - ambient) * np.abs(n @ LIGHT)


def draw_mesh(ax, V: np.ndarray, F: np.ndarray, R: np.ndarray | None = None, color=MESH_COLOR,
              alpha: float = 1.0, ambient: float = AMBIENT):
    """Draw a triangle mesh on 2D axes ``ax``; returns the ``PolyCollection``.

    Parameters
    ----------
    V : (n, 2) or (n, 3) float64, F : (m, 3) int
        The mesh (decimate big 3D meshes first, see :func:`decimate`).
    R : (3, 3) view rotation (see :func:`view_rotation`); 3D only.
    color : (3,) RGB, or (n, 3) per-vertex RGB in [0, 1]
        A face takes the mean colour of its vertices. 2D: flat, with edges ``EDGE_DARKEN`` darker.
        3D: times the Lambert shade, faces sorted far to near, no edges.
    """
    from matplotlib.collections import PolyCollection

    V = np.asarray(V, dtype=np.float64)
    F = np.asarray(F, dtype=np.int64)
    rgb = face_colors(F, color)
    if V.shape[1] == 2:
        pc = PolyCollection(V[F], facecolors=np.c_[rgb, np.full(len(F), alpha)],
                            edgecolors=np.c_[rgb * EDGE_DARKEN, np.full(len(F), 0.6 * alpha)],
                            linewidths=0.3)
    else:
        tri = V[F] @ R.T  # (m, 3, 3) in view coordinates
        rgb = np.clip(rgb * shading(tri, ambient)[:, None], 0.0, 1.0)
        order = np.argsort(tri[:, :, 2].mean(1), kind="stable")  # far (small z) first
        pc = PolyCollection(tri[order, :, :2], facecolors=np.c_[rgb[order], np.full(len(F), alpha)],
                            edgecolors="none", antialiaseds=False)
    ax.add_collection(pc)
    return pc


def draw_wire(ax, V: np.ndarray, E: np.ndarray, R: np.ndarray | None = None, **kw):
    """Edges ``E`` (e, 2) of points V (n, 2) or (n, 3) (seen through ``R``) as a ``LineCollection``."""
    from matplotlib.collections import LineCollection

    lc = LineCollection(project(V, R)[np.asarray(E, dtype=np.int64)], **kw)
    ax.add_collection(lc)
    return lc


def square_box(lo: np.ndarray, hi: np.ndarray, pad: float = 0.06) -> tuple[np.ndarray, float]:
    """Centre (2,) and half side of the square around the 2D box [lo, hi], ``pad`` larger."""
    return (lo + hi) / 2, float((hi - lo).max()) / 2 * (1 + pad) or 1.0


def set_square_view(ax, lo: np.ndarray, hi: np.ndarray, pad: float = 0.06) -> None:
    """Axes without decoration showing :func:`square_box` of [lo, hi]."""
    c, r = square_box(lo, hi, pad)
    ax.set_axis_off()
    ax.set_xlim(c[0] - r, c[0] + r)
    ax.set_ylim(c[1] - r, c[1] + r)
    ax.set_aspect("equal")


class FrameRenderer:
    """Draw frames of a deforming mesh (and its cage) to RGB images, headless.

    The view box is fixed from every frame (and cage), and 3D meshes are decimated once at the
    first frame, so pixels change only where the mesh or cage moved.

    Parameters
    ----------
    F : (m, 3) int array
        Mesh triangles.
    frames : (T, n, d) array, or any iterable of T (n, d) arrays
        Mesh vertices of every frame, read once, in order, to fit the view box (a
        :class:`vbc.applications.animate.DeformedFrames` is deformed frame by frame, not kept).
    cage_E : (e, 2) int array, optional
        Cage edges (``Cage.edges()``), drawn when :meth:`render` gets the cage vertices.
    cages : (T, K, d) array, optional
        Cage vertices of every frame (to fit the view box around them too).
    size : int
        Image width and height in pixels.
    max_faces : int
        3D: meshes with more faces are decimated for drawing.
    view : (azim, elev) degrees
        3D camera, as :func:`parse_view` reads ``--view``.
    color : (3,) RGB or (n, 3) per-vertex RGB in [0, 1]
    """

    CAGE_COLOR = "#1f5fa8"

    def __init__(self, F, frames, cage_E=None, cages=None, size: int = 480, max_faces: int = 6000,
                 view=DEFAULT_VIEW, color=(0.78, 0.72, 0.62)):
        it = iter(frames)
        first = next(it, None)
        if first is None:
            raise VBCError("no frames to render")
        first = np.asarray(first, dtype=np.float64)
        if first.ndim != 2 or first.shape[1] not in (2, 3):
            raise VBCError(f"a frame is an (n, 2) or (n, 3) array of mesh vertices, got shape {first.shape}")
        self.dim = first.shape[1]
        self.size = int(size)
        self.cage_E = None if cage_E is None else np.asarray(cage_E, dtype=np.int64)
        self.R = view_rotation(*parse_view(view)) if self.dim == 3 else None
        if self.dim == 3:
            self.decimation = decimate(first, F, max_faces)
        else:
            self.decimation = Decimation(np.arange(len(first)), np.asarray(F, dtype=np.int64))
        col = np.asarray(color, dtype=np.float64)
        self.color = self.decimation.apply(col) if col.ndim == 2 else col
        P = project(first, self.R)
        lo, hi = P.min(0), P.max(0)
        for i, V in enumerate(it, 1):  # the view box of every frame, one frame in memory at a time
            V = np.asarray(V, dtype=np.float64)
            if V.shape != first.shape:
                raise VBCError(f"frame {i} has shape {V.shape}, frame 0 {first.shape}: every frame is the same mesh")
            P = project(V, self.R)
            lo, hi = np.minimum(lo, P.min(0)), np.maximum(hi, P.max(0))
        if cages is not None and self.cage_E is not None:
            P = project(np.asarray(cages, dtype=np.float64).reshape(-1, self.dim), self.R)
            lo, hi = np.minimum(lo, P.min(0)), np.maximum(hi, P.max(0))
        self.lo, self.hi = lo, hi

    def render(self, V: np.ndarray, cage_V: np.ndarray | None = None, title: str | None = None) -> np.ndarray:
        """(size, size, 3) uint8 image of the mesh at vertices V (n, d) and the cage at cage_V (K, d)."""
        fig = new_figure((self.size, self.size))
        ax = fig.add_axes([0, 0, 1, 1])
        draw_mesh(ax, self.decimation.apply(V), self.decimation.F, self.R, self.color)
        if cage_V is not None and self.cage_E is not None:
            draw_wire(ax, cage_V, self.cage_E, self.R, colors=self.CAGE_COLOR,
                      linewidths=1.2 if self.dim == 2 else 0.6, alpha=1.0 if self.dim == 2 else 0.7)
            P = project(cage_V, self.R)
            ax.plot(P[:, 0], P[:, 1], "o", color=self.CAGE_COLOR, ms=2.5 if self.dim == 2 else 1.5)
        set_square_view(ax, self.lo, self.hi)
        if title:
            fig.text(0.02, 0.97, title, fontsize=8, va="top", color="0.3")
        return figure_rgb(fig)

    def pixel(self, P: np.ndarray) -> np.ndarray:
        """(n, 2) image (column, row) coordinates, row 0 at the top, of world points P (n, d)."""
        c, r = square_box(self.lo, self.hi)
        S = project(P, self.R)
        return np.stack([(S[:, 0] - c[0] + r), (c[1] + r - S[:, 1])], 1) * (self.size / (2 * r))
