"""Animation: keyframed cages inbetweened, applied to a bound mesh, written as GIF / MP4 / OBJs.

* :func:`inbetween` — cage vertex positions for every frame (linear or Catmull-Rom).
* :class:`DeformedFrames` — the deformed mesh of every frame, deformed when read, so the writers
  below hold one frame at a time; :func:`animate_mesh` stacks them all into one array.
* :func:`write_video` — GIF (Pillow) or MP4 (ffmpeg through ``imageio-ffmpeg`` or on the PATH) of
  RGB frames; the frames are drawn by :class:`vbc.viz.render.FrameRenderer`.
* :func:`write_frames_dir` — one mesh file per frame, written atomically.
* :func:`write_point_cache` — the frames as a point cache: USD time-sampled points (usd-core) or
  PC2 (Blender's Mesh Cache modifier), written atomically (:mod:`vbc.applications.export`).

Every writer takes its frames as any iterable (a sized one, such as :class:`DeformedFrames` or an
array, where the count is written before the frames) and reads them once, in order. What stays in
memory while writing: one frame for PC2, MP4 and ``--frames-dir``; every frame's points as float32
for USD (usd-core keeps a layer's time samples until it is saved); every frame as 8-bit palette
pixels for GIF (Pillow merges equal frames before writing); ``vbc animate`` sizes these with
:func:`check_frames_memory` before binding.
"""
from __future__ import annotations

import contextlib
import itertools
import os
import re
import shutil
import tempfile
import time
from collections.abc import Iterable, Iterator, Sequence
from pathlib import Path

import numpy as np

from ..errors import VBCError

INTERPOLATIONS = ("linear", "catmull-rom")


def check_fps(fps, flag: str = "fps") -> None:
    """Raise :class:`VBCError` unless ``fps`` is a number in [0.001, 1000] (NaN fails too; frame
    times stay finite in float32); the message begins with ``flag``."""
    if not (isinstance(fps, (int, float)) and not isinstance(fps, bool) and 1e-3 <= fps <= 1000):
        raise VBCError(f"{flag} {fps!r}: give a frame rate in [0.001, 1000]")


MAX_FRAMES = 100_000
"""Most frames of one animation (69 minutes at 24 fps); a larger count is a typo."""
MAX_FRAMES_BYTES = 4 << 30
"""Most memory the deformed meshes of one animation may take (float64): beyond, fewer frames."""


def frames_budget() -> int:
    """Bytes one animation's frames may take: :data:`MAX_FRAMES_BYTES`, or half the memory this
    process may still use (:func:`vbc.resources.available_memory`, a container's limit included)
    where that is less."""
    from ..resources import available_memory

    free = available_memory()
    return MAX_FRAMES_BYTES if free is None else int(min(MAX_FRAMES_BYTES, free // 2))


def check_frame_count(n_frames) -> None:
    """VBCError unless ``n_frames`` is an integer in 2..:data:`MAX_FRAMES`."""
    from ..training.config import check_int

    check_int("n_frames", n_frames, 2, MAX_FRAMES, flag="--frames (an animation needs at least 2 frames)")


def check_frames_memory(n_frames: int, n_vertices: int, dim: int, flag: str = "--frames",
                        what: str = "the deformed meshes", smaller: str = "a smaller mesh",
                        itemsize: int = 8) -> None:
    """VBCError if ``n_frames`` shapes of ``n_vertices`` points (deformed meshes; for an export the
    animated cages) would exceed :func:`frames_budget` at ``itemsize`` bytes per coordinate
    (8: float64; 4: float32, as USD keeps time samples)."""
    need = int(n_frames) * int(n_vertices) * int(dim) * int(itemsize)
    budget = frames_budget()
    if need > budget:
        most = budget // max(1, n_vertices * dim * itemsize)
        room = "" if budget == MAX_FRAMES_BYTES else \
            f" (of the {budget / 2**30:.2f} GiB allowed: half the memory free to this process)"
        fix = f"use at most {most:,} frames or {smaller}" if most >= 2 else f"use {smaller} or free memory"
        raise VBCError(f"{flag} {n_frames}: {what} ({n_vertices:,} vertices each) would take "
                       f"{need / 2**30:.1f} GiB{room}; {fix}")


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
    from ..geometry.cage import real_array

    P = real_array(keys, "keys")
    if P.ndim != 3:
        raise VBCError(f"keys must be an (m, K, d) array, got shape {P.shape}")
    if not np.isfinite(P).all():
        raise VBCError("keys contain NaN or infinite coordinates")
    m = P.shape[0]
    if m < 2 and not (loop and m >= 1):
        raise VBCError("animation needs at least two keyframe cages")
    check_frame_count(n_frames)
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


class DeformedFrames(Sequence):
    """The mesh deformed by each of T cages, computed when read: a sequence of T (n, d) arrays.

    Every cage is checked up front (count, dimension, dtype, finite, scale: ``Binding.check_cage``),
    so reading a frame cannot fail on its cage. Nothing is kept: each read deforms again (a sparse or
    dense product, milliseconds per frame), so a writer that streams holds one frame, and two
    writers each read the frames once. ``seconds`` and ``reads`` add up the time spent deforming
    and the frames deformed.

    Parameters
    ----------
    binding : vbc.applications.Binding
    cages : (T, K, d) array or sequence of (K, d) arrays, T >= 1
    """

    def __init__(self, binding, cages):
        self.binding = binding
        self.cages = [binding.check_cage(c) for c in cages]
        if not self.cages:
            raise VBCError("no cages to animate")
        self.seconds = 0.0
        self.reads = 0

    def __len__(self) -> int:
        return len(self.cages)

    def __getitem__(self, i):
        if isinstance(i, slice):
            return [self[j] for j in range(*i.indices(len(self)))]
        t0 = time.perf_counter()
        V = self.binding.deform(self.cages[i], check=False)
        self.seconds += time.perf_counter() - t0
        self.reads += 1
        return V

    def __iter__(self) -> Iterator[np.ndarray]:
        return (self[i] for i in range(len(self)))

    @property
    def ms_per_frame(self) -> float:
        """Mean milliseconds one deformation took (NaN before any read)."""
        return self.seconds * 1e3 / self.reads if self.reads else float("nan")


def animate_mesh(binding, cages) -> np.ndarray:
    """(T, n, d) deformed mesh vertices for T cages (T, K, d), all in memory
    (:class:`DeformedFrames` reads them one at a time)."""
    return np.stack(list(DeformedFrames(binding, cages)))


def sized(frames: Iterable) -> Sequence | np.ndarray:
    """``frames`` itself if it has a length (an array, a list, :class:`DeformedFrames`), else a
    list of it: writers that put the count before the frames need it first."""
    return frames if hasattr(frames, "__len__") else list(frames)


# --------------------------------------------------------------------------- writers
VIDEO_EXTS = (".gif", ".mp4")
CACHE_EXTS = (".usd", ".usda", ".usdc", ".pc2")  # point caches: no rendering


def write_point_cache(path, frames, F, fps: float = 24.0, polygons=None) -> None:
    """Write the deformed vertices of every frame (T, n, d) as a point cache, atomically
    (``polygons``: the mesh's own faces, which a USD cache holds instead of F).

    ``.usd`` / ``.usda`` / ``.usdc``: one Mesh with ``points`` time-sampled at time codes 0..T-1
    (``timeCodesPerSecond`` = ``fps``; needs usd-core). ``.pc2``: PC2, start frame 0, one sample
    per frame (Blender: Mesh Cache modifier on the same mesh, same vertex order).
    """
    from .export import write_pc2, write_usd_points

    path = Path(path)
    ext = path.suffix.lower()
    if ext not in CACHE_EXTS:
        raise VBCError(f"{path}: unknown point-cache format {path.suffix!r}; use {', '.join(CACHE_EXTS)}")
    if ext == ".pc2":
        write_pc2(path, frames)
    else:
        write_usd_points(path, frames, F, fps=fps, polygons=polygons)


GIF_FPS = (1 / 655.35, 50.0)
"""Frame rates a GIF holds: its frame delays are 1/100 s units up to 655.35 s, and browsers show
delays under 20 ms as 100 ms."""


def check_video_path(path, fps: float | None = None) -> Path:
    """``path`` as a Path if it names a .gif/.mp4 in an existing folder (and ffmpeg exists for MP4),
    and, with ``fps``, if a GIF holds that frame rate (:data:`GIF_FPS`)."""
    path = Path(path)
    if path.suffix.lower() not in VIDEO_EXTS:
        raise VBCError(f"{path}: unknown animation format {path.suffix!r}; use .gif or .mp4")
    if fps is not None and path.suffix.lower() == ".gif" and not GIF_FPS[0] <= fps <= GIF_FPS[1]:
        raise VBCError(f"--fps {fps:g}: a GIF holds {GIF_FPS[0]:.4f} to {GIF_FPS[1]:g} frames per second "
                       "(frame delays of 20 ms to 655 s); change --fps or write .mp4")
    if not path.parent.exists():
        raise VBCError(f"{path.parent}: output directory does not exist; create it first")
    if path.suffix.lower() == ".mp4":
        ffmpeg_exe()  # fail before rendering, not after
    return path


def ffmpeg_exe() -> str:
    """Path of an ffmpeg executable (``imageio-ffmpeg``'s, else the PATH's); VBCError if none."""
    try:
        import imageio_ffmpeg

        exe = imageio_ffmpeg.get_ffmpeg_exe()
    except (ImportError, RuntimeError):
        exe = shutil.which("ffmpeg")
        if exe:
            return exe
    else:  # imageio-ffmpeg returns $IMAGEIO_FFMPEG_EXE as given: it must be a program (found before rendering)
        if os.path.isfile(exe) and os.access(exe, os.X_OK) or shutil.which(exe):
            return exe
        raise VBCError(f"ffmpeg {exe!r} (from imageio-ffmpeg, e.g. $IMAGEIO_FFMPEG_EXE) is not a program that can "
                       "run; fix or unset IMAGEIO_FFMPEG_EXE, or write a .gif instead")
    raise VBCError("writing MP4 needs ffmpeg: pip install imageio-ffmpeg (or install ffmpeg), "
                   "or write a .gif instead")


def _same_size_frames(images: Iterable) -> Iterator[np.ndarray]:
    """The RGB uint8 (h, w, 3) part of each image, one at a time; VBCError on no image, or on one
    whose size differs from the first's (a video has one frame size)."""
    first = None
    for i, im in enumerate(images):
        im = np.asarray(im)
        if im.ndim != 3 or im.shape[2] < 3:
            raise VBCError(f"frame {i}: an image is an (h, w, 3) RGB array, got shape {im.shape}")
        im = np.ascontiguousarray(im[..., :3], dtype=np.uint8)
        if first is None:
            first = im.shape
        elif im.shape != first:
            raise VBCError(f"frame {i} is {im.shape[1]}x{im.shape[0]} pixels, frame 0 {first[1]}x{first[0]}: "
                           "every frame of a video has the same size")
        yield im
    if first is None:
        raise VBCError("no frames to write")


def write_video(path, images, fps: float = 24.0) -> None:
    """Write RGB uint8 images (same size) as GIF (Pillow) or MP4 (H.264, ffmpeg), atomically.

    ``images`` is any iterable, read once: an MP4 is piped to ffmpeg a frame at a time; a GIF's
    frames are kept by Pillow (as 8-bit palette images) until it writes the file.
    """
    import subprocess

    from ..geometry.io import atomic_path

    check_fps(fps)
    path = check_video_path(path, fps)
    frames = _same_size_frames(images)
    with atomic_path(path) as tmp:
        if path.suffix.lower() == ".gif":
            from PIL import Image

            delay = int(round(1000 / fps))

            def checked():
                # Pillow merges equal consecutive frames, adding up their delays, and a GIF frame
                # lasts at most 655.35 s: refuse a run of equal frames too long for one
                prev, run = None, 0
                for im in frames:
                    run = run + 1 if prev is not None and np.array_equal(prev, im) else 1
                    if run * delay > 655_350:
                        raise VBCError(f"--fps {fps:g}: {run} equal frames in a row become one GIF frame of "
                                       f"{run * delay / 1000:g} s, and a GIF frame lasts at most 655 s; raise "
                                       "--fps or write .mp4")
                    prev = im
                    yield Image.fromarray(im)

            ims = checked()
            next(ims).save(tmp, format="GIF", save_all=True, append_images=ims,
                           duration=delay, loop=0, optimize=False)
        else:
            first = next(frames)
            h, w = first.shape[:2]
            h2, w2 = h - h % 2, w - w % 2  # yuv420p needs even sizes
            cmd = [ffmpeg_exe(), "-y", "-loglevel", "error", "-f", "rawvideo", "-pix_fmt", "rgb24",
                   "-s", f"{w2}x{h2}", "-r", f"{fps}", "-i", "-", "-an", "-vcodec", "libx264",
                   "-pix_fmt", "yuv420p", "-f", "mp4", str(tmp)]
            proc = subprocess.Popen(cmd, stdin=subprocess.PIPE, stderr=subprocess.PIPE)
            try:
                for im in itertools.chain([first], frames):
                    proc.stdin.write(im[:h2, :w2].tobytes())
            except BrokenPipeError:
                pass  # ffmpeg stopped: its exit code and message say why
            except BaseException:
                proc.kill()  # a frame failed (or the user stopped): leave no ffmpeg behind
                proc.wait()
                raise
            finally:
                with contextlib.suppress(BrokenPipeError):
                    proc.stdin.close()
            err = proc.stderr.read().decode(errors="replace").strip()
            if proc.wait() != 0:
                raise VBCError(f"ffmpeg failed writing {path}: {err.splitlines()[-1] if err else 'unknown error'}")


FRAME_RE = re.compile(r"^frame_\d{4,}\.(obj|off|ply|stl)$")
"""Names of the frame files :func:`write_frames_dir` writes (and the only ones it replaces)."""


def check_frames_dir(path) -> Path:
    """``path`` as a Path if :func:`write_frames_dir` may write there, else a VBCError saying why.

    A new folder (its parent must exist and be writable), or an existing writable folder holding
    nothing but frame files (``frame_NNNN.obj`` ...) of an earlier run. A folder holding anything
    else is refused: frames are never written over, or beside, the caller's own files.
    """
    path = Path(path)
    if path.exists() and not path.is_dir():
        raise VBCError(f"{path}: exists and is not a folder; give a folder path for --frames-dir")
    if not path.exists():
        parent = path.resolve().parent
        if not parent.is_dir():
            raise VBCError(f"{path.parent}: output directory does not exist; create it first")
        if not os.access(parent, os.W_OK | os.X_OK):
            raise VBCError(f"{path.parent}: the folder is not writable, so --frames-dir {path} cannot be made there")
        return path
    if not os.access(path, os.W_OK | os.X_OK):
        raise VBCError(f"{path}: the folder is not writable; give another --frames-dir")
    other = sorted(e.name for e in os.scandir(path) if not (FRAME_RE.match(e.name) and e.is_file()))
    if other:
        shown = ", ".join(other[:3]) + (f" and {len(other) - 3} more" if len(other) > 3 else "")
        raise VBCError(f"{path}: the folder holds other files ({shown}); give a new or empty folder for "
                       "--frames-dir (vbc replaces only its own frame_NNNN files)")
    return path


def write_frames_dir(path, frames, F, pattern: str = "frame_{:04d}.obj", progress=None,
                     polygons=None) -> list[Path]:
    """Write one mesh per frame into the folder ``path`` (:func:`check_frames_dir` says where).

    A new folder is written as a temp folder beside it and renamed into place. In a folder of an
    earlier run's frames, the new frames are written into a temp folder inside it first, then moved
    over the old ones, and old frames beyond the new count are removed: a failure while writing
    leaves the old frames as they were, and no other file is ever touched. ``frames`` is read once,
    a frame at a time. ``polygons``: the mesh's own faces (quads, n-gons), written instead of F.
    """
    from ..geometry.io import write_mesh

    path = check_frames_dir(path)
    frames = sized(frames)
    if not len(frames):
        raise VBCError("no frames to write")
    names = [pattern.format(i) for i in range(len(frames))]
    if not all(FRAME_RE.match(n) for n in names):
        raise VBCError(f"pattern {pattern!r}: frame files must be named frame_NNNN.obj / .off / .ply / .stl")
    existing = path.is_dir()
    tmp = Path(tempfile.mkdtemp(dir=path if existing else path.resolve().parent, prefix=f".{path.name}."))
    if not existing:
        umask = os.umask(0)
        os.umask(umask)
        os.chmod(tmp, 0o777 & ~umask)  # mkdtemp makes 0700; give the folder the usual permissions
    try:
        for name, V in zip(names, frames):
            write_mesh(tmp / name, V, F, polygons=polygons)
            if progress is not None:
                progress(1)
        if not existing:
            os.replace(tmp, path)
        else:
            old = [e.name for e in os.scandir(path) if FRAME_RE.match(e.name) and e.name not in names]
            for name in names:
                os.replace(tmp / name, path / name)
            os.rmdir(tmp)
            for name in old:
                os.unlink(path / name)
        return [path / n for n in names]
    except BaseException:
        shutil.rmtree(tmp, ignore_errors=True)
        raise
