"""Animation: keyframed cages inbetweened, applied to a bound mesh, rendered to GIF / MP4.

* :func:`inbetween` — cage vertex positions for every frame (linear or Catmull-Rom).
* :func:`animate_mesh` — the deformed mesh vertices for every frame (``Binding.deform`` per frame).
* :class:`FrameRenderer` — draws one frame to an RGB image: 2D with matplotlib ``tripcolor``, 3D
  with matplotlib's ``Poly3DCollection`` (headless Agg, CPU only), flat Lambert shading and a
  vertex-clustering decimation of big meshes fixed once at rest so every frame has the same faces.
* :func:`write_video` — GIF (Pillow) or MP4 (ffmpeg through ``imageio-ffmpeg`` or on the PATH).
"""
from __future__ import annotations

import os
import shutil
import tempfile
from pathlib import Path

import numpy as np

from ..errors import VBCError

INTERPOLATIONS = ("linear", "catmull-rom")


# --------------------------------------------------------------------------- inbetweening
def inbetween(keys, n_frames: int, method: str = "linear", loop: bool = False) -> np.ndarray:
    """Inbetween keyframed cages.

    Parameters
    ----------
    keys : (m, K, d) array
        Keyframe cage vertices, m >= 2 (or m >= 1 with ``loop``), all with the same K and d.
    n_frames : int
        Number of frames (>= 2). Keys are spaced uniformly in time; the first and last frame are
        the first and last key (with ``loop`` the last frame is one step before the first key).
    method : {"linear", "catmull-rom"}
        Piecewise linear, or the uniform Catmull-Rom spline through the keys (C1, passes through
        every key; end tangents from reflected phantom keys, so two keys give a straight line).
    loop : bool
        Close the sequence: after the last key, go back to the first.

    Returns
    -------
    (n_frames, K, d) float64 numpy array
    """
    P = np.asarray(keys, dtype=np.float64)
    if P.ndim != 3:
        raise VBCError(f"keys must be an (m, K, d) array, got shape {P.shape}")
    m = P.shape[0]
    if m < 2 and not (loop and m >= 1):
        raise VBCError("animation needs at least two keyframe cages")
    if n_frames < 2:
        raise VBCError(f"--frames {n_frames}: an animation needs at least 2 frames")
    if method not in INTERPOLATIONS:
        raise VBCError(f"interpolation {method!r}: use one of {', '.join(INTERPOLATIONS)}")
    if loop:
        P = np.concatenate([P, P[:1]], axis=0)
        t = np.arange(n_frames) * (m / n_frames)
    else:
        t = np.linspace(0.0, m - 1.0, n_frames)
    nseg = P.shape[0] - 1
    seg = np.minimum(np.floor(t).astype(int), nseg - 1)
    u = (t - seg)[:, None, None]
    if method == "linear":
        return (1 - u) * P[seg] + u * P[seg + 1]
    if loop:  # periodic neighbours
        ext = np.concatenate([P[-2:-1], P, P[1:2]], axis=0)
    else:  # reflected phantom keys
        ext = np.concatenate([2 * P[:1] - P[1:2], P, 2 * P[-1:] - P[-2:-1]], axis=0)
    p0, p1, p2, p3 = ext[seg], ext[seg + 1], ext[seg + 2], ext[seg + 3]
    u2, u3 = u * u, u * u * u
    return 0.5 * ((2 * p1) + (-p0 + p2) * u + (2 * p0 - 5 * p1 + 4 * p2 - p3) * u2
                  + (-p0 + 3 * p1 - 3 * p2 + p3) * u3)


def animate_mesh(binding, cages) -> np.ndarray:
    """(T, n, d) deformed mesh vertices for T cages (T, K, d)."""
    cages = np.asarray(cages, dtype=np.float64)
    for c in cages[:1]:
        binding.check_cage(c)
    if not np.isfinite(cages).all():
        raise VBCError("inbetweened cages contain NaN or infinite coordinates")
    return np.stack([binding.deform(c, check=False) for c in cages])


# --------------------------------------------------------------------------- decimation
def cluster_decimation(V: np.ndarray, F: np.ndarray, max_faces: int):
    """Vertex-clustering decimation fixed on the rest mesh.

    Returns ``(labels, Fc)``: ``labels`` (n,) cluster of each vertex, ``Fc`` (mc, 3) faces over
    clusters, mc <= max_faces (when reachable). Coarse positions of any pose are the cluster means
    of that pose's vertices (:func:`cluster_means`), so decimation is consistent across frames.
    """
    n = len(V)
    if len(F) <= max_faces:
        return np.arange(n), F
    lo, ext = V.min(0), float(np.ptp(V, axis=0).max()) or 1.0
    res = max(4, int(np.sqrt(max_faces / 2.0) * 1.5))
    best = None
    for _ in range(30):
        q = np.floor((V - lo) / ext * res).astype(np.int64)
        key = np.ravel_multi_index(q.T, (res + 1,) * V.shape[1])
        _, labels = np.unique(key, return_inverse=True)
        labels = labels.ravel()
        Fc = labels[F]
        ok = (Fc[:, 0] != Fc[:, 1]) & (Fc[:, 1] != Fc[:, 2]) & (Fc[:, 0] != Fc[:, 2])
        Fc = Fc[ok]
        if len(Fc):
            # drop duplicate faces (same vertex set), keep the first orientation
            _, first = np.unique(np.sort(Fc, axis=1), axis=0, return_index=True)
            Fc = Fc[np.sort(first)]
        best = (labels, Fc)
        if len(Fc) <= max_faces:
            break
        res = max(2, int(res * 0.85))
    return best


def cluster_means(V: np.ndarray, labels: np.ndarray) -> np.ndarray:
    """(c, d) mean position of each cluster."""
    c = int(labels.max()) + 1
    cnt = np.bincount(labels, minlength=c).astype(np.float64)
    return np.stack([np.bincount(labels, weights=V[:, k], minlength=c) for k in range(V.shape[1])],
                    axis=1) / cnt[:, None]


# --------------------------------------------------------------------------- rendering
class FrameRenderer:
    """Draw frames of a deforming mesh (and its cage) to RGB images, headless.

    Parameters
    ----------
    F : (m, 3) int array
        Mesh triangles.
    frames : (T, n, d) array
        Mesh vertices of every frame (used to fix the view box for the whole animation).
    cage_F : (mc, d) int array, optional
        Cage connectivity, to draw the cage (2D polygon, 3D wireframe) when ``cages`` are given.
    cages : (T, K, d) array, optional
    size : int
        Image width and height in pixels.
    max_faces : int
        3D: meshes with more faces are decimated (vertex clustering) for drawing.
    view : (elev, azim)
        3D camera angles in degrees.
    color : RGB in [0, 1], or (n, 3) per-vertex colors
    """

    def __init__(self, F, frames, cage_F=None, cages=None, size: int = 480, max_faces: int = 6000,
                 view=(15.0, -60.0), color=(0.78, 0.72, 0.62)):
        import matplotlib

        matplotlib.use("Agg", force=False)
        self.F = np.asarray(F, dtype=np.int64)
        self.dim = frames.shape[2]
        self.cage_F = None if cage_F is None else np.asarray(cage_F, dtype=np.int64)
        self.size = int(size)
        self.view = tuple(float(v) for v in view)
        allpts = [frames.reshape(-1, self.dim)]
        if cages is not None and self.cage_F is not None:
            allpts.append(np.asarray(cages).reshape(-1, self.dim))
        allpts = np.concatenate(allpts)
        self.lo, self.hi = allpts.min(0), allpts.max(0)
        col = np.asarray(color, dtype=np.float64)
        self.vertex_colors = col if col.ndim == 2 else None
        self.base = col if col.ndim == 1 else None
        if self.dim == 3:
            self.labels, self.Fc = cluster_decimation(frames[0], self.F, max_faces)
            self.decimated = self.Fc is not self.F
            if self.vertex_colors is not None:
                self.vertex_colors = cluster_means(self.vertex_colors, self.labels)

    def render(self, V: np.ndarray, cage_V: np.ndarray | None = None, title: str | None = None) -> np.ndarray:
        """(size, size, 3) uint8 image of one frame."""
        import matplotlib.pyplot as plt

        dpi = 100
        fig = plt.figure(figsize=(self.size / dpi, self.size / dpi), dpi=dpi)
        try:
            if self.dim == 2:
                self._draw_2d(fig, V, cage_V)
            else:
                self._draw_3d(fig, V, cage_V)
            if title:
                fig.text(0.02, 0.97, title, fontsize=8, va="top", color="0.3")
            fig.canvas.draw()
            img = np.asarray(fig.canvas.buffer_rgba())[..., :3].copy()
        finally:
            plt.close(fig)
        return img

    def _box(self, pad=0.06):
        c, r = (self.lo + self.hi) / 2, float((self.hi - self.lo).max()) / 2 * (1 + pad) or 1.0
        return c, r

    def _draw_2d(self, fig, V, cage_V):
        ax = fig.add_axes([0, 0, 1, 1])
        ax.set_axis_off()
        if self.vertex_colors is not None:
            from matplotlib.collections import PolyCollection

            fc = self.vertex_colors[self.F].mean(1)
            ax.add_collection(PolyCollection(V[self.F], facecolors=fc, edgecolors="none"))
        else:
            ax.triplot(V[:, 0], V[:, 1], self.F, color=self.base * 0.55, lw=0.3)
            ax.tripcolor(V[:, 0], V[:, 1], self.F, facecolors=np.ones(len(self.F)),
                         cmap=_single_cmap(self.base), edgecolors="none", alpha=0.85)
        if cage_V is not None and self.cage_F is not None:
            for a, b in self.cage_F:
                ax.plot(*cage_V[[a, b]].T, color="#1f5fa8", lw=1.2)
            ax.plot(cage_V[:, 0], cage_V[:, 1], "o", color="#1f5fa8", ms=2.5)
        c, r = self._box()
        ax.set_xlim(c[0] - r, c[0] + r)
        ax.set_ylim(c[1] - r, c[1] + r)
        ax.set_aspect("equal")

    def _draw_3d(self, fig, V, cage_V):
        from mpl_toolkits.mplot3d.art3d import Line3DCollection, Poly3DCollection

        ax = fig.add_axes([0, 0, 1, 1], projection="3d")
        ax.set_axis_off()
        ax.view_init(elev=self.view[0], azim=self.view[1])
        Vc = cluster_means(V, self.labels) if self.decimated else V
        tris = Vc[self.Fc]
        n = np.cross(tris[:, 1] - tris[:, 0], tris[:, 2] - tris[:, 0])
        n /= np.linalg.norm(n, axis=1, keepdims=True) + 1e-300
        el, az = np.radians(self.view[0]), np.radians(self.view[1])
        eye = np.array([np.cos(el) * np.cos(az), np.cos(el) * np.sin(az), np.sin(el)])
        light = eye + np.array([0.0, 0.0, 0.6])
        light /= np.linalg.norm(light)
        shade = 0.25 + 0.75 * np.abs(n @ light)
        if self.vertex_colors is not None:
            base = self.vertex_colors[self.Fc].mean(1)
        else:
            base = np.broadcast_to(self.base, (len(tris), 3))
        fc = np.clip(base * shade[:, None], 0, 1)
        ax.add_collection3d(Poly3DCollection(tris, facecolors=fc, edgecolors="none", linewidths=0))
        if cage_V is not None and self.cage_F is not None:
            E = np.unique(np.sort(np.concatenate([self.cage_F[:, [0, 1]], self.cage_F[:, [1, 2]],
                                                  self.cage_F[:, [2, 0]]]), axis=1), axis=0)
            ax.add_collection3d(Line3DCollection(cage_V[E], colors="#1f5fa8", linewidths=0.6, alpha=0.7))
        ext = np.maximum(self.hi - self.lo, 1e-3 * float((self.hi - self.lo).max()) or 1.0)
        for setl, k in ((ax.set_xlim, 0), (ax.set_ylim, 1), (ax.set_zlim, 2)):
            setl(self.lo[k], self.lo[k] + ext[k])
        ax.set_box_aspect(tuple(ext), zoom=1.35)  # true proportions, filling the frame


def _single_cmap(rgb):
    from matplotlib.colors import ListedColormap

    return ListedColormap([tuple(rgb)])


# --------------------------------------------------------------------------- writers
VIDEO_EXTS = (".gif", ".mp4")


def check_video_path(path) -> Path:
    path = Path(path)
    if path.suffix.lower() not in VIDEO_EXTS:
        raise VBCError(f"{path}: unknown animation format {path.suffix!r}; use .gif or .mp4")
    if not path.parent.exists():
        raise VBCError(f"{path.parent}: output directory does not exist; create it first")
    if path.suffix.lower() == ".mp4":
        _ffmpeg_exe()  # fail before rendering, not after
    return path


def _ffmpeg_exe() -> str:
    try:
        import imageio_ffmpeg

        return imageio_ffmpeg.get_ffmpeg_exe()
    except (ImportError, RuntimeError):
        exe = shutil.which("ffmpeg")
        if exe:
            return exe
    raise VBCError("writing MP4 needs ffmpeg: pip install imageio-ffmpeg (or install ffmpeg), "
                   "or write a .gif instead")


def write_video(path, images, fps: float = 24.0) -> None:
    """Write RGB uint8 images (same size) as GIF (Pillow) or MP4 (H.264, ffmpeg), atomically."""
    import subprocess

    from ..geometry.io import atomic_path

    path = check_video_path(path)
    images = [np.ascontiguousarray(im[..., :3], dtype=np.uint8) for im in images]
    if not images:
        raise VBCError("no frames to write")
    with atomic_path(path) as tmp:
        if path.suffix.lower() == ".gif":
            from PIL import Image

            ims = [Image.fromarray(im) for im in images]
            ims[0].save(tmp, format="GIF", save_all=True, append_images=ims[1:],
                        duration=max(20, int(round(1000 / fps))), loop=0, optimize=False)
        else:
            h, w = images[0].shape[:2]
            h2, w2 = h - h % 2, w - w % 2  # yuv420p needs even sizes
            cmd = [_ffmpeg_exe(), "-y", "-loglevel", "error", "-f", "rawvideo", "-pix_fmt", "rgb24",
                   "-s", f"{w2}x{h2}", "-r", f"{fps}", "-i", "-", "-an", "-vcodec", "libx264",
                   "-pix_fmt", "yuv420p", "-f", "mp4", str(tmp)]
            proc = subprocess.Popen(cmd, stdin=subprocess.PIPE, stderr=subprocess.PIPE)
            try:
                for im in images:
                    proc.stdin.write(im[:h2, :w2].tobytes())
            except BrokenPipeError:
                pass
            proc.stdin.close()
            err = proc.stderr.read().decode(errors="replace").strip()
            if proc.wait() != 0:
                raise VBCError(f"ffmpeg failed writing {path}: {err.splitlines()[-1] if err else 'unknown error'}")


def write_frames_dir(path, frames, F, pattern: str = "frame_{:04d}.obj", progress=None) -> list[Path]:
    """Write one mesh per frame into the folder ``path``, atomically (temp folder, then rename).

    An existing folder at ``path`` is replaced only once every frame is written.
    """
    from ..geometry.io import write_mesh

    path = Path(path)
    if path.exists() and not path.is_dir():
        raise VBCError(f"{path}: exists and is not a folder; give a folder path for --frames-dir")
    parent = path.parent
    if not parent.exists():
        raise VBCError(f"{parent}: output directory does not exist; create it first")
    tmp = Path(tempfile.mkdtemp(dir=parent, prefix=f".{path.name}."))
    umask = os.umask(0)
    os.umask(umask)
    os.chmod(tmp, 0o777 & ~umask)  # mkdtemp makes 0700; give the folder the usual permissions
    try:
        names = []
        for i, V in enumerate(frames):
            name = pattern.format(i)
            write_mesh(tmp / name, V, F)
            names.append(path / name)
            if progress is not None:
                progress(1)
        old = None
        if path.exists():
            old = Path(tempfile.mkdtemp(dir=parent, prefix=f".{path.name}.old."))
            os.rmdir(old)
            os.replace(path, old)
        os.replace(tmp, path)
        if old is not None:
            shutil.rmtree(old, ignore_errors=True)
        return names
    except BaseException:
        shutil.rmtree(tmp, ignore_errors=True)
        raise
