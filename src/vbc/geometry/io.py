"""Reading cages, meshes, points and deformed cages; writing results atomically.

One reader per kind of input, each validating what it returns:

* :func:`read_cage` -- a cage (validated by :func:`vbc.geometry.make_cage`);
* :func:`read_mesh` -- a triangle mesh ``.obj/.off/.ply/.stl`` (OBJ and text OFF parsed here, the
  others by trimesh with ``process=False``: vertex count and order exactly as in the file; a
  binary PLY of mixed polygons by :mod:`vbc.geometry.ply_binary`), with the file's own polygons
  (:class:`Polygons`) where it has quads or n-gons, which :func:`write_mesh` writes back;
* :func:`read_interior_mesh` / :func:`check_interior_mesh` -- a mesh that must lie inside a cage;
* :func:`read_points` -- query points (``.npy`` or text);
* :func:`read_deformed_cage` -- a pose of a cage: only vertex count, dimension and finiteness are
  checked (a pose may self-intersect).

Every OBJ, 2D or 3D, cage or mesh, is parsed here (see :func:`_parse_obj` for why not by trimesh).
Every failure is a :class:`vbc.errors.VBCError` whose one-line message names the file.
"""
from __future__ import annotations

import contextlib
import contextvars
import io
import os
import re
import tempfile
import warnings
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from ..errors import CageError, MeshError, VBCError, VBCWarning
from .cage import (Cage, check_points, exact_copies, make_cage, make_point_cloud_cage, make_polygons, scale_problem,
                   with_domain_mesh)

MESH_EXTS = (".obj", ".off", ".ply", ".stl")


@dataclass(frozen=True)
class Polygons:
    """Faces of any corner count, face after face: ``counts`` (f,) int64, each >= 3, and
    ``corners`` (counts.sum(),) int64, 0-based vertex indices. A mesh file's own faces (quads,
    n-gons), which :func:`write_mesh` writes back as they were."""

    counts: np.ndarray
    corners: np.ndarray

    @classmethod
    def of(cls, faces) -> Polygons | None:
        """Polygons of ``faces`` ((m, k) array, or sequences of indices), those of fewer than 3
        corners dropped; None when every face is a triangle (F says it all)."""
        if isinstance(faces, np.ndarray) and faces.ndim == 2:
            if faces.shape[1] <= 3:
                return None
            return cls(np.full(len(faces), faces.shape[1], np.int64), np.ascontiguousarray(faces, np.int64).ravel())
        counts = np.fromiter(map(len, faces), np.int64, len(faces))
        return cls.of_counts(counts, np.fromiter((i for f in faces for i in f), np.int64, int(counts.sum())))

    @classmethod
    def of_counts(cls, counts: np.ndarray, corners: np.ndarray) -> Polygons | None:
        """:meth:`of` for faces given as ``counts`` and ``corners`` (faces of < 3 corners dropped)."""
        counts, corners = np.asarray(counts, np.int64), np.asarray(corners, np.int64)
        keep = counts >= 3
        if not np.any(counts[keep] != 3):
            return None
        if not keep.all():
            corners = corners[np.repeat(keep, counts)]
        return cls(counts[keep], corners)

    def rows(self) -> list[np.ndarray]:
        """The faces as a list of index arrays."""
        return np.split(self.corners, np.cumsum(self.counts)[:-1])

    @staticmethod
    def check(polygons, n: int, what: str) -> Polygons:
        """``polygons`` if it is a :class:`Polygons` over ``n`` vertices (counts >= 3 adding up to
        the corners, corners in range), else a :class:`VBCError` naming ``what``."""
        if not isinstance(polygons, Polygons):
            raise VBCError(f"{what}: polygons must be a vbc.geometry.io.Polygons (a Mesh's .polygons), "
                           f"got {type(polygons).__name__}")
        k, c = (np.asarray(a) for a in (polygons.counts, polygons.corners))
        if k.ndim != 1 or c.ndim != 1 or k.dtype.kind not in "iu" or c.dtype.kind not in "iu":
            raise VBCError(f"{what}: polygons need 1-D integer counts and corners, got {k.dtype} {k.shape} and "
                           f"{c.dtype} {c.shape}")
        if not k.size:
            raise VBCError(f"{what}: the polygons hold no face; pass polygons=None to write the triangles")
        if (c.size and (c.min() < 0 or c.max() >= n)) or k.sum() != c.size or k.min() < 3:
            raise VBCError(f"{what}: the polygons do not fit the {n} vertices (a corner out of range, or counts "
                           "that do not add up); give the mesh's own polygons")
        return Polygons(k.astype(np.int64), c.astype(np.int64))


@dataclass(frozen=True)
class Mesh:
    """A triangle mesh: V (n, d) float64, F (m, 3) int64 (d = 2 or 3). ``polygons``: the file's
    faces where some is not a triangle (F is their triangulation), else None."""

    V: np.ndarray
    F: np.ndarray
    polygons: Polygons | None = None


# --------------------------------------------------------------------------- files and arrays
def as_path(path) -> Path:
    """``path`` (str or os.PathLike) as a Path, else a :class:`VBCError` naming what was given."""
    if not isinstance(path, (str, os.PathLike)) or isinstance(path, bytes):
        raise VBCError(f"expected a file path (str or pathlib.Path), got {type(path).__name__} {path!r:.60}")
    return Path(path)


def need_file(path) -> Path:
    """``path`` as a Path, or a :class:`VBCError` if it is missing, a directory, or neither a file
    nor a pipe (a socket, a block device). A pipe is read like a file, as ``cat`` reads it: a named
    pipe nothing writes to waits for its writer."""
    p = as_path(path)
    if not p.exists():
        raise VBCError(f"{p}: no such file; check the path")
    if p.is_dir():
        raise VBCError(f"{p}: is a directory, expected a file")
    if not (p.is_file() or p.is_fifo() or p.is_char_device()):  # a pipe (<(cmd), /dev/stdin) is read
        raise VBCError(f"{p}: not a file or a pipe (a socket or block device); save the data to a file "
                       "and give its path")
    return p


def load_npy(path, what: str = "array") -> np.ndarray:
    """Read one numeric array from an ``.npy`` file (never unpickles; refuses ``.npz`` archives,
    object, structured and complex arrays)."""
    p = need_file(path)
    try:
        with open(p, "rb") as fh:
            A = np.load(fh, allow_pickle=False)
            if not isinstance(A, np.ndarray):  # an .npz archive with an .npy name
                A.close()
                raise VBCError(f"{p}: is an .npz archive, not an .npy array; save the {what} with numpy.save")
    except VBCError:
        raise
    except (ValueError, OSError, EOFError) as e:
        raise VBCError(f"{p}: not a readable .npy {what} ({e}); save it with numpy.save")
    if A.dtype.kind not in "iuf":
        raise VBCError(f"{p}: has dtype {A.dtype}; the {what} must be real numbers (a float or integer array)")
    return A


STREAM_CHUNK = 1 << 20


def _stream_limit() -> int:
    """The most bytes read from a pipe or device (which has no size): half the memory this
    process may still use, else 16 GiB."""
    from ..resources import available_memory

    free = available_memory()
    return (16 << 30) if free is None else max(free // 2, 1 << 26)


def _read_bytes(p: Path, text: bool = False) -> bytes:
    """A file's bytes. A pipe or device is read a chunk at a time, so that one that never ends
    (``/dev/zero``, ``yes``, ``/dev/urandom``) is refused: one of NUL bytes alone at its first
    MiB, ``text`` files at the first NUL byte (raising UnicodeDecodeError, as :func:`_decode_text`
    does), a mesh whose first bytes are not its format's (named by ``p``'s extension,
    :func:`_stream_length`) at once, a binary STL at the length its header gives, any at
    :func:`_stream_limit` bytes."""
    if p.is_file():
        return p.read_bytes()
    chunks, total, limit = [], 0, _stream_limit()
    want, checked = None, text  # the length the format's header gives; whether the head was checked
    with open(p, "rb") as fh:
        nul_only = True  # so far
        while chunk := fh.read(STREAM_CHUNK if want is None else max(0, min(STREAM_CHUNK, want + 1 - total))):
            nul_only = nul_only and not chunk.strip(b"\0")
            if nul_only and total + len(chunk) >= STREAM_CHUNK:
                raise VBCError(f"{p}: the pipe or device gives only NUL bytes (e.g. /dev/zero); give the path "
                               "of a file")
            if text and b"\0" in chunk and (chunks[0] if chunks else chunk)[:2] not in (b"\xff\xfe", b"\xfe\xff"):
                raise UnicodeDecodeError("utf-8", chunk[:1], 0, 1, "NUL bytes (binary, or UTF-16 without a byte-order mark)")
            chunks.append(chunk)
            total += len(chunk)
            if not checked and total >= 4096:
                want, checked = _stream_length(p, b"".join(chunks), limit), True
            if total > limit:
                raise VBCError(f"{p}: the pipe or device gave over {limit / 2**30:.1f} GiB without ending (e.g. "
                               "/dev/zero); give the path of a file")
    data = b"".join(chunks)
    if not checked:
        _stream_length(p, data, limit)
    return data


def _stream_length(p: Path, head: bytes, limit: int) -> int | None:
    """The length in bytes of the mesh file whose first bytes (4 KiB at least, or all) are
    ``head``, where its header gives it (binary STL), else None; MeshError where they are not
    the format of ``p``'s extension (PLY: ``ply``; OFF: a text or binary OFF header line before
    any other; binary STL: a length over ``limit``). What the head cannot judge is left to the
    readers."""
    ext = p.suffix.lower()
    if ext == ".ply" and not head.removeprefix(b"\xef\xbb\xbf").startswith(b"ply"):
        raise MeshError(f"{p}: not a valid PLY mesh (the stream does not start with 'ply')")
    if ext == ".off" and not _is_binary_off(head):
        for ln in head.split(b"\n")[:-1]:  # whole lines only
            t = ln.split(b"#", 1)[0].split()
            if t:
                if not t[0].upper().endswith(b"OFF"):
                    raise MeshError(f"{p}: not a valid OFF mesh (the first line is not an OFF header)")
                break
    if ext == ".stl" and len(head) >= 84 and not (head.lstrip()[:5].lower() == b"solid" and b"\0" not in head):
        n = int(np.frombuffer(head, "<u4", 1, 80)[0])
        if 84 + 50 * n > limit:
            raise MeshError(f"{p}: the binary STL header counts {n:,} triangles ({(84 + 50 * n) / 2**30:.1f} GiB), "
                            f"more than the {limit / 2**30:.1f} GiB a stream may take; give the path of a file")
        return 84 + 50 * n
    return None


def _decode_text(data: bytes) -> str:
    """Text from bytes: UTF-8 (a byte-order mark dropped), UTF-16 with its byte-order mark,
    else Latin-1 (an older editor's comments; the numbers are ASCII either way). Raises
    UnicodeDecodeError for what is not text (NUL bytes)."""
    if data[:2] in (b"\xff\xfe", b"\xfe\xff"):
        return data.decode("utf-16")
    if b"\0" in data:  # binary, or UTF-16 without its mark: not text vbc can read
        raise UnicodeDecodeError("utf-8", data[:1], 0, 1, "NUL bytes (binary, or UTF-16 without a byte-order mark)")
    try:
        return data.decode("utf-8-sig")
    except UnicodeDecodeError:
        return data.decode("latin-1")


def _read_text(p: Path) -> str:
    """A text file's contents (:func:`_decode_text`); a pipe or device read as :func:`_read_bytes` reads it."""
    return _decode_text(_read_bytes(p, text=True))


def _load_txt(p: Path, what: str, hint: str, text: str | None = None) -> np.ndarray:
    """Numbers separated by whitespace or commas (``x, y`` as a spreadsheet writes them), one row
    per line (``#`` comments) -> (n, c) float64; from ``text`` where given (else the file's)."""
    try:
        text = _read_text(p) if text is None else text
        with warnings.catch_warnings():  # numpy warns on an empty file; we raise instead
            warnings.simplefilter("ignore", UserWarning)
            A = np.loadtxt(text.replace(",", " ").splitlines(), ndmin=2, comments="#")
    except UnicodeDecodeError:
        raise VBCError(f"{p}: not a text file; {hint}")
    except VBCError:  # a stream refused by _read_bytes (a VBCError is a ValueError)
        raise
    except ValueError as e:
        why = str(e).split("; use `usecols`")[0]  # numpy's advice is for its own API, not this file
        raise VBCError(f"{p}: cannot read the {what} ({why}); {hint}")
    if A.size == 0:
        raise VBCError(f"{p}: no {what} found (the file is empty); {hint}")
    return A


def _drop_closing_vertex(V: np.ndarray, p: Path, expected: int | None = None) -> np.ndarray:
    """Drop a last row that repeats the first exactly (a loop written closed), with a warning.

    Exact equality: a tolerance would drop real vertices of cages at tiny scales or far from the
    origin. With ``expected``, drop only if that leaves ``expected`` rows.
    """
    if len(V) > 3 and np.array_equal(V[0], V[-1]) and (expected is None or len(V) == expected + 1):
        warnings.warn(f"{p}: the last vertex repeats the first (a closed loop); dropped it, "
                      f"{len(V) - 1} vertices kept", VBCWarning, stacklevel=3)
        return V[:-1]
    return V


# --------------------------------------------------------------------------- OBJ
# OBJ is read here, not by trimesh: vbc promises one W column (row) per ``v`` line in file order,
# and trimesh's loader splits and copies vertices per material or group, resolves negative
# indices against the whole file instead of the vertices defined so far, and refuses tabs,
# comments after data and a byte-order mark. Only ``v``, ``l`` and ``f`` matter; other lines
# (vt, vn, o, g, s, usemtl, mtllib, ...) are skipped.
def _parse_obj(p: Path, error=CageError, array_faces: bool = False):
    """The ``v``, ``l`` and ``f`` lines of a text OBJ: V (n, 3) float64 (x y lines get z = 0, a
    file that mixes them with x y z lines is refused; a w or vertex colours after x y z are ignored), lines and faces as lists of 0-based vertex
    indices (``a``, ``a/b``, ``a//c``, ``a/b/c``; negative ones count back from the last vertex
    defined before the line). Raises ``error`` (one line naming the file) on what is not OBJ.
    ``array_faces``: faces may come as one (m, k) int64 array (when every face has k corners)."""
    try:
        text = _read_text(p)  # UTF-8, UTF-16 with its mark, else Latin-1 (an older exporter's names)
    except UnicodeDecodeError:
        raise error(f"{p}: not a valid OBJ file (not text)")
    text = re.sub(r"\\[ \t]*\r?\n", " ", text)  # a line ending in a backslash continues
    bulk = _parse_obj_bulk(text)
    if bulk is not None:
        V, faces = bulk
        return V, [], faces if array_faces else faces.tolist()
    V, lines, faces = [], [], []
    first_xy = first_xyz = None  # line numbers of the first "v x y" and "v x y z" lines
    for no, ln in enumerate(text.splitlines(), 1):
        t = ln.split("#", 1)[0].split()
        if not t or t[0] not in ("v", "l", "f"):
            continue
        try:
            if t[0] == "v":
                v = [_obj_float(x) for x in t[1:4]]
                if len(v) < 2:
                    raise ValueError
                V.append(v + [0.0] * (3 - len(v)))
                if len(v) == 2:
                    first_xy = first_xy or no
                else:
                    first_xyz = first_xyz or no
                continue
            seq = [_obj_index(x) for x in t[1:]]
        except ValueError:
            shown = ln.strip()
            raise error(f"{p}: not a valid OBJ file (cannot parse line {no}: "
                        f"{shown[:60] + ('...' if len(shown) > 60 else '')!r})")
        if 0 in seq:
            raise error(f"{p}: line {no}: a polyline or face uses vertex index 0; OBJ indices start at 1 "
                        "(or count back from -1)")
        if max(map(abs, seq), default=0) > _MAX_INDEX:  # beyond int64 and any file: a typo or junk
            raise error(f"{p}: line {no}: a polyline or face uses vertex index {max(seq, key=abs)}, beyond "
                        "any file's vertex count; fix the index")
        seq = [i - 1 if i > 0 else len(V) + i for i in seq]
        if min(seq, default=0) < 0:
            raise error(f"{p}: line {no}: a negative index counts back past the first vertex "
                        f"({len(V)} defined before that line)")
        (lines if t[0] == "l" else faces).append(seq)
    if not V:
        raise error(f"{p}: no vertices found ('v x y z' lines)")
    if first_xy and first_xyz:  # z = 0 would move those vertices silently
        raise error(f"{p}: line {first_xy} gives a vertex 2 coordinates and line {first_xyz} gives one 3; "
                    "write every 'v' line with x y (2D) or x y z (3D)")
    return np.asarray(V, dtype=np.float64), lines, faces


def _obj_float(x: str) -> float:
    """A coordinate token; Python's own syntax beyond what OBJ writes (``1_0`` is 10 to
    ``float``) is refused (ValueError)."""
    if "_" in x:
        raise ValueError(x)
    return float(x)


_INDEX_TOKEN = re.compile(r"[+-]?\d+(/([+-]?\d+)?(/[+-]?\d+)?)?")
"""``a``, ``a/b``, ``a//c`` or ``a/b/c``: integer vertex, texture and normal indices."""


_BAD_FACE_ROW = re.compile(r"(?m)^(?![ \t]*\d+(?:/\d*(?:/\d+)?)?(?:[ \t]+\d+(?:/\d*(?:/\d+)?)?)*[ \t]*$)")
"""Finds a line of ``f`` corners that is not positive ``a``, ``a/b``, ``a//c``, ``a/b/c`` tokens."""


def _obj_index(x: str) -> int:
    """The vertex index of a face or polyline corner (ValueError on any other token)."""
    if not _INDEX_TOKEN.fullmatch(x):
        raise ValueError(x)
    return int(x.split("/", 1)[0])


_SEP = (" ", "\t")
_MAX_INDEX = 1 << 40
"""OBJ indices beyond this name no vertex of any file (and some overflow int64)."""


def _parse_obj_bulk(text: str):
    """What :func:`_parse_obj` returns, for the OBJ most exporters write, parsed by numpy's
    loadtxt instead of a Python loop over the lines (several times faster on big meshes): ``v x y
    z ...`` and ``f`` lines of positive indices (``a``, ``a/b``, ``a//c``, ``a/b/c``), every face
    with the same number of corners, no comment on a ``v``/``f`` line, no ``l`` line and no
    indented line. None for any other file, or on any doubt: the line loop reads it then (and
    names what is wrong). Returns (V (n, 3), faces (m, k) int64, 0-based)."""
    if not text.isascii():  # other whitespace (a no-break space) separates tokens in the line loop
        return None
    rows = text.splitlines()
    if any(r[:1] in _SEP or r in ("v", "f", "l") or (r[:1] == "l" and r[1:2] in _SEP) for r in rows):
        return None
    vl = [r[2:] for r in rows if r[:1] == "v" and r[1:2] in _SEP]
    fl = [r[2:] for r in rows if r[:1] == "f" and r[1:2] in _SEP]
    if not vl or any("#" in r or not r.strip() for r in vl) or any("#" in r or not r.strip() for r in fl):
        return None
    if any("_" in r for r in vl) or (fl and _BAD_FACE_ROW.search("\n".join(fl))):
        return None  # Python number syntax (1_0), or corners the line loop checks and names
    try:
        with warnings.catch_warnings():
            warnings.simplefilter("error")  # e.g. "input contained no data": take the line loop
            V = np.loadtxt(vl, dtype=np.float64, usecols=(0, 1, 2), comments=None, ndmin=2)
            faces = np.zeros((0, 3), np.int64)
            if fl:
                ftext = "\n".join(fl)
                if "/" in ftext:
                    ftext = re.sub(r"(?<=\d)/\S*", "", ftext)  # a/b/c -> a
                F = np.loadtxt(ftext.splitlines(), dtype=np.int64, comments=None, ndmin=2)
                if F.shape[0] != len(fl) or F.min() < 1:
                    return None  # negative (relative) or zero indices: the line loop resolves or names them
                faces = F - 1
    except (ValueError, TypeError, OverflowError, Warning):
        return None
    if V.shape != (len(vl), 3):
        return None
    return V, faces


def _check_obj_indices(p: Path, a: np.ndarray, n: int, what: str, error) -> np.ndarray:
    """``a`` (0-based OBJ indices) if every one names one of the file's n vertices, else ``error``."""
    if a.size and a.max() >= n:
        raise error(f"{p}: {what} refers to vertex {a.max() + 1}, but the file has {n} vertices")
    return a


def _obj_triangles(p: Path, n: int, faces, error=MeshError) -> np.ndarray:
    """(m, 3) int64 triangles of polygon ``faces`` (0-based) over n vertices: quads split
    (a b c), (c d a), larger polygons fanned from their first vertex; faces of fewer than 3
    vertices are skipped. Raises ``error`` if a face refers to a missing vertex."""
    if isinstance(faces, np.ndarray):  # (m, k): every face has k corners
        counts, corners = np.full(len(faces), faces.shape[1], np.int64), faces.ravel()
    else:
        counts = np.fromiter(map(len, faces), np.int64, len(faces))
        corners = np.fromiter((i for f in faces for i in f), np.int64, int(counts.sum()))
    return _check_obj_indices(p, _polygon_triangles(counts, corners), n, "a face", error)


def _chain_segments(p: Path, segs: list) -> list[list[int]]:
    """Loops from two-vertex ``l a b`` segments (as Blender writes edges): every vertex must be
    on exactly two segments."""
    nbr: dict = {}
    for a, b in segs:
        nbr.setdefault(a, []).append(b)
        nbr.setdefault(b, []).append(a)
    bad = [v for v, n in nbr.items() if len(n) != 2]
    if bad:
        raise CageError(f"{p}: the 'l' segments do not close into loops (vertex {bad[0] + 1} is on "
                        f"{len(nbr[bad[0]])} segments; each must be on two)")
    seen, loops = set(), []
    for start in nbr:
        if start in seen:
            continue
        lp, prev, v = [start], None, start
        seen.add(start)
        while True:
            a, b = nbr[v]
            nxt = a if a != prev else b
            if nxt == start:
                break
            if nxt in seen:
                raise CageError(f"{p}: the 'l' segments do not close into simple loops")
            lp.append(nxt)
            seen.add(nxt)
            prev, v = v, nxt
        loops.append(lp)
    return loops


def _obj_loops(p: Path, V: np.ndarray, lines, faces):
    """The 2D cage of an OBJ: (V2 (k, 2) its vertices in file order, each on a loop; loops).

    Loops are the ``l`` polylines (closed implicitly; a repeated first index is dropped), loops
    chained from two-vertex ``l`` segments, or, without ``l`` lines, the polygon ``f`` faces."""
    if not lines and not faces:
        raise CageError(f"{p}: a 2D cage OBJ needs 'l' polylines or polygon 'f' faces")
    seqs = [_check_obj_indices(p, np.asarray(seq, dtype=np.int64), len(V), "a polyline or face", CageError)
            for seq in (lines if lines else faces)]
    if np.abs(V[:, 2]).max() != 0:
        raise CageError(f"{p}: 2D cage vertices must have z = 0")
    # every vertex of the file is a cage vertex (a W column), in file order, as in 3D;
    # exact duplicates (unmerged exports) are chained through their first copy
    used = np.unique(np.concatenate(seqs))
    if used.size < len(V):
        stray = np.setdiff1d(np.arange(len(V)), used)[:10] + 1
        raise CageError(f"{p}: vertices {stray.tolist()} (1-based) are on no polyline or face; remove them "
                        "(each vertex of a cage file is a cage vertex, a column of W)")
    remap = -np.ones(len(V), np.int64)
    remap[used] = np.arange(used.size)
    V2 = V[used, :2]
    first = exact_copies(V2)
    loops, segs = [], []
    for a in seqs:
        a = first[remap[a]]
        if len(a) > 3 and a[0] == a[-1]:
            a = a[:-1]
        if len(a) == 2 and lines:
            if a[0] != a[1]:  # a segment between two copies has no length
                segs.append(tuple(a.tolist()))
        elif len(a) >= 3:
            loops.append(a)
        else:
            raise CageError(f"{p}: a polyline or face with {len(a)} vertex; loops need at least 3")
    loops += [np.asarray(lp, dtype=np.int64) for lp in (_chain_segments(p, segs) if segs else [])]
    return V2, loops


def _faces_share_vertices(faces) -> bool:
    """True for a triangle mesh (faces meet at vertices), False for polygon loops."""
    idx = [i for f in faces for i in f]
    return len(idx) != len(set(idx))


def _read_txt_loops(p: Path, text: str | None = None) -> tuple[np.ndarray, list[np.ndarray]]:
    """A .txt cage: ``x y`` lines, loops separated by blank lines -> (V (K, 2), loops); from
    ``text`` where given (else the file's)."""
    try:
        text = _read_text(p) if text is None else text
    except UnicodeDecodeError:
        raise VBCError(f"{p}: not a text file; {_CAGE_TXT_HINT}")
    blocks, cur = [], []
    for ln in text.splitlines():
        body = ln.split("#", 1)[0].replace(",", " ").strip()  # "x, y" as a spreadsheet writes it
        if body:
            cur.append(body)
        elif cur and not ln.lstrip().startswith("#"):
            blocks.append(cur)
            cur = []
    if cur:
        blocks.append(cur)
    if not blocks:
        raise VBCError(f"{p}: no cage vertices found (the file is empty); {_CAGE_TXT_HINT}")
    Vs, loops, k = [], [], 0
    for b in blocks:
        try:
            A = np.loadtxt(b, ndmin=2)
        except ValueError as e:
            raise VBCError(f"{p}: cannot read the cage vertices ({e}); {_CAGE_TXT_HINT}")
        if A.shape[1] == 3 and np.abs(A[:, 2]).max() == 0:
            A = A[:, :2]
        if A.shape[1] != 2:
            raise CageError(f"{p}: a .txt cage needs two numbers per line (x y), found {A.shape[1]}")
        A = _drop_closing_vertex(A, p)
        Vs.append(A)
        loops.append(np.arange(k, k + len(A)))
        k += len(A)
    return np.concatenate(Vs), loops


# --------------------------------------------------------------------------- readers
_CAGE_TXT_HINT = ("a .txt cage has one 'x y' (or 'x, y') line per vertex, in loop order, loops separated by "
                  "a blank line")


CAGE_OPTIONS: contextvars.ContextVar = contextvars.ContextVar("vbc_cage_options", default={})
"""Defaults of :func:`read_cage`'s ``strict`` and ``domain`` for one command (the CLI's
``--strict`` and ``--domain hull|MESH``), set only through :func:`cage_options`."""


@contextlib.contextmanager
def cage_options(strict: bool = False, domain: str | None = None):
    """Within the block, :func:`read_cage` defaults to these ``strict`` / ``domain``."""
    token = CAGE_OPTIONS.set({"strict": strict, "domain": domain})
    try:
        yield
    finally:
        CAGE_OPTIONS.reset(token)


POINT_CLOUD_EXTS = (".xyz", ".npy")


def _check_dim(dim, allow_none: bool = False) -> None:
    if (dim is None and allow_none) or (isinstance(dim, (int, np.integer)) and not isinstance(dim, bool)
                                        and dim in (2, 3)):
        return
    raise VBCError(f"dim must be 2 or 3{' (or None)' if allow_none else ''}, got {dim!r}")


def read_cage(path, dim: int | None = None, strict: bool | None = None, domain: str | None = None) -> Cage:
    """Read and validate a cage file.

    2D: ``.txt`` (one ``x y`` per line in loop order, loops separated by a blank line; a last line
    of a loop repeating its first is dropped with a :class:`vbc.errors.VBCWarning`) or ``.obj``
    with closed ``l`` polylines, ``l a b`` segments that chain into loops, or polygon ``f`` faces,
    z = 0: outer boundaries, holes and islands by nesting (see :func:`make_polygons`).
    3D: a triangle mesh ``.obj/.off/.ply/.stl``: a clean closed manifold, or (unless ``strict``)
    any triangle set, whose domain is where the winding number is >= 1/2; or a point cloud
    (``.xyz``, ``.npy`` (K, 3), or an ``.obj``/``.ply`` without faces), whose domain is its convex
    hull. ``domain="hull"`` takes the convex hull of any 3D cage's vertices; a path to a triangle
    mesh (closed or a soup) takes its inside instead (:func:`~vbc.geometry.cage.with_domain_mesh`:
    the cage is then only its vertices, and its faces what it looks like). A flat ``.obj`` whose
    faces share no vertex is 2D unless ``dim`` = 3; ``dim`` forces a choice. ``strict`` and
    ``domain`` default to the enclosing :func:`cage_options`.
    """
    _check_dim(dim, allow_none=True)
    opts = CAGE_OPTIONS.get()
    strict = opts.get("strict", False) if strict is None else strict
    domain = opts.get("domain") if domain is None else domain
    if domain is not None and domain != "hull":
        return _read_cage_with_domain_mesh(path, domain, strict)
    p = need_file(path)
    ext = p.suffix.lower()
    name = p.name
    if ext == ".txt":
        if domain == "hull":
            raise CageError(f"{p}: --domain hull is for 3D cages")
        if dim == 3:
            raise CageError(f"{p}: a .txt cage is a 2D polygon, and dim=3 was asked; give a 3D cage file "
                            "(.obj/.off/.ply/.stl, or .xyz points)")
        return make_polygons(*_read_txt_loops(p), name=name, strict=strict)
    if ext in POINT_CLOUD_EXTS:
        V = load_npy(p, "cage points") if ext == ".npy" else _load_txt(p, "cage points", "one 'x y z' line per point")
        if V.ndim != 2 or V.shape[1] != 3:
            raise CageError(f"{p}: a point-cloud cage is (K, 3) points, got shape {V.shape}")
        return make_point_cloud_cage(V.astype(np.float64), name=name)
    if ext not in MESH_EXTS:
        raise CageError(f"{p}: unknown cage format {ext!r}; use .txt or .obj (2D), .obj/.off/.ply/.stl "
                        "(3D mesh) or .xyz/.npy (3D points)")
    if ext == ".obj" and dim != 3:
        V, lines, faces = _parse_obj(p)
        flat = np.abs(V[:, 2]).max() == 0
        # 'l' lines make a 2D cage only in a flat file: a 3D cage may carry loose edges
        if dim == 2 or (flat and (lines or (faces and not _faces_share_vertices(faces)))) or (lines and not faces):
            return make_polygons(*_obj_loops(p, V, lines, faces), name=name, strict=strict)
        if not faces:
            return make_point_cloud_cage(V, name=name)
        mesh = _checked_mesh(p, ext, V, _obj_triangles(p, len(V), faces), None)  # parsed once
    else:
        data = _read_bytes(p)
        if ext == ".ply":
            pts = _ply_points_without_faces(p, data)
            if pts is not None:
                return make_point_cloud_cage(pts, name=name)
        mesh = _mesh_of(p, ext, data, 3 if dim == 3 else None)
    if mesh.V.shape[1] == 2:
        raise CageError(f"{p}: this is a 2D triangle mesh, not a cage; give the polygon as an 'l' loop")
    if domain == "hull":
        return make_point_cloud_cage(mesh.V, name=name)
    return make_cage(mesh.V, mesh.F, name=name, strict=strict)


def _read_cage_with_domain_mesh(path, domain, strict: bool) -> Cage:
    """``--domain MESH``: the cage file's vertices (any 3D cage file), the faces it has for show
    (else its hull's), and the inside of the mesh ``domain`` as the domain."""
    p, d = need_file(path), need_file(domain)
    if p.suffix.lower() == ".txt":
        raise CageError(f"{p}: --domain MESH is for 3D cages (a 2D cage's domain is its polygons)")
    if d.suffix.lower() not in MESH_EXTS:
        raise CageError(f"{d}: a domain must be a triangle mesh (.obj/.off/.ply/.stl), got {d.suffix!r}")
    cage = read_cage(p, strict=False, domain="hull")  # its vertices (merged copies: one warning)
    if p.suffix.lower() in MESH_EXTS and p.is_file():  # (a pipe cannot be read twice: the hull's faces stay)
        with warnings.catch_warnings():
            warnings.simplefilter("ignore")
            try:
                m = read_mesh(p, dim=3)
            except VBCError:  # a file without faces: the hull's stay
                m = None
        if m is not None and len(m.F) and len(m.V) == cage.n_vertices and np.array_equal(m.V, cage.V):
            from dataclasses import replace

            cage = replace(cage, F=np.ascontiguousarray(cage.copies[m.F]))
    dm = read_mesh(d, dim=3)
    return with_domain_mesh(cage, dm.V, dm.F, name=d.name, strict=strict)


PLY_TYPES = {"char": "i1", "int8": "i1", "uchar": "u1", "uint8": "u1", "short": "i2", "int16": "i2",
             "ushort": "u2", "uint16": "u2", "int": "i4", "int32": "i4", "uint": "u4", "uint32": "u4",
             "int64": "i8", "uint64": "u8", "float16": "f2", "float": "f4", "float32": "f4", "double": "f8",
             "float64": "f8"}
"""PLY's scalar type names (those trimesh reads) -> numpy type codes (without the byte order)."""


@dataclass(frozen=True)
class PlyElement:
    """One element of a PLY header: ``props`` are (name, type, count type or None) each, types
    as numpy codes without the byte order (:data:`PLY_TYPES`); a list property has a count type."""

    name: str
    count: int
    props: tuple[tuple[str, str, str | None], ...]


def ply_header_lines(lines, p) -> tuple[str, list[PlyElement], int]:
    """(format, elements, index of the ``end_header`` line) of a PLY file's ``lines`` (str;
    the first is ``ply``). The one reading of PLY headers (the ASCII checks, the binary rows,
    strips and point clouds). MeshError, one line naming ``p``, where a line is not PLY, an
    element's count is negative, or the header does not end."""
    fmt, elements = None, []
    for i, ln in enumerate(lines):
        t = ln.split()
        if i == 0:
            if t != ["ply"]:
                raise MeshError(f"{p}: not a valid PLY mesh (it does not start with 'ply')")
            continue
        if not t or t[0] in ("comment", "obj_info"):
            continue
        if t[0] == "end_header":
            if fmt is None:
                raise MeshError(f"{p}: not a valid PLY mesh (its header has no 'format' line)")
            return fmt, [PlyElement(n, c, tuple(ps)) for n, c, ps in elements], i
        try:
            if t[0] == "format":
                if t[1] not in ("ascii", "binary_little_endian", "binary_big_endian"):
                    raise KeyError(t[1])
                fmt = t[1]
            elif t[0] == "element":
                if len(t) != 3:
                    raise ValueError(ln)
                elements.append((t[1], int(t[2]), []))
            elif t[0] == "property" and t[1] == "list":
                if len(t) != 5 or PLY_TYPES[t[2]][0] == "f":
                    raise ValueError(ln)
                elements[-1][2].append((t[4], PLY_TYPES[t[3]], PLY_TYPES[t[2]]))
            elif t[0] == "property":
                if len(t) != 3:
                    raise ValueError(ln)
                elements[-1][2].append((t[2], PLY_TYPES[t[1]], None))
        except (IndexError, KeyError, ValueError):
            why = "comes before any element" if t[0] == "property" and not elements and len(t) > 2 else "is not PLY"
            raise MeshError(f"{p}: not a valid PLY mesh (header line {ln.strip()[:60]!r} {why})")
        if t[0] == "element" and elements[-1][1] < 0:
            raise MeshError(f"{p}: not a valid PLY mesh: the header counts {t[2]} {t[1]} rows; fix the count")
    raise MeshError(f"{p}: not a valid PLY mesh (its header does not end with 'end_header')")


def _ply_elements(data: bytes) -> list[str]:
    """The element names of a PLY's header (its bytes); none where it is not one."""
    head = data[:1 << 20].removeprefix(b"\xef\xbb\xbf").split(b"end_header", 1)
    try:
        return [e.name for e in ply_header_lines((head[0] + b"end_header").decode("latin-1").splitlines(), "")[1]]
    except MeshError:
        return []


def _ply_has_strips(data: bytes) -> bool:
    """Whether a PLY (its bytes) stores its surface as triangle strips (``element tristrips``,
    as old Stanford and Cyberware scans do) and no faces."""
    names = _ply_elements(data)
    return "tristrips" in names and "face" not in names


def _ply_has_faces(data: bytes) -> bool:
    """Whether a PLY's header (its bytes) has a face or triangle-strip element."""
    return bool({"face", "tristrips"} & set(_ply_elements(data)))


def _strip_triangles(counts: np.ndarray, flat: np.ndarray) -> np.ndarray:
    """(m, 3) int64 triangles of triangle strips: rows of ``counts`` (r,) indices in ``flat``,
    each row one or more strips separated by -1. A strip a b c d ... gives (a b c), (c b d),
    (c d e), ...: every other triangle flipped so that all keep the first one's orientation;
    triangles with a repeated corner (the zero-area joins strips use) are dropped."""
    ends = np.cumsum(counts)
    seq = np.insert(np.asarray(flat, np.int64), ends, -1)  # a -1 after every row
    i = np.flatnonzero((seq[:-2] >= 0) & (seq[1:-1] >= 0) & (seq[2:] >= 0))
    sep = np.where(seq < 0, np.arange(len(seq)), -1)
    start = np.maximum.accumulate(sep)[i] + 1  # each triangle's strip begins after the last -1
    odd = (i - start) % 2 == 1
    a, b, c = seq[i], seq[i + 1], seq[i + 2]
    T = np.stack([np.where(odd, b, a), np.where(odd, a, b), c], axis=1)
    return T[(T[:, 0] != T[:, 1]) & (T[:, 1] != T[:, 2]) & (T[:, 0] != T[:, 2])]


def _ply_points_without_faces(p: Path, data: bytes):
    """The vertices of a .ply (its bytes ``data``) that has no faces (a point cloud), else None."""
    import trimesh

    if _ply_has_strips(data):
        return None  # a mesh of strips: read_mesh reads it
    text = _check_ply_counts(p, data)  # trimesh keeps the first counted lines and drops the rest silently
    try:
        with open(os.devnull, "w") as devnull, contextlib.redirect_stderr(devnull):
            m = trimesh.load(io.BytesIO(data if text is None else text.encode()), file_type="ply", process=False)
    except Exception:
        if text is not None or not data.startswith(b"ply") or _ply_has_faces(data):
            return None  # read_mesh reports what is wrong
        from .ply_binary import read_binary_ply  # binary rows trimesh cannot read (lists on the vertices)

        V = read_binary_ply(p, data)[0]
        return V if len(V) else None
    if isinstance(m, trimesh.PointCloud) and len(m.vertices):
        return np.asarray(m.vertices, dtype=np.float64)
    return None


def _reason(e: Exception) -> str:
    if isinstance(e, (ImportError, UnicodeError)):  # trimesh guessing the encoding of binary junk
        return "unrecognized content"
    return f"{type(e).__name__}: {e}"[:200]


def _weld_exact(V: np.ndarray, F: np.ndarray):
    """Merge exactly equal vertices (STL stores three per face); first occurrences keep file order."""
    U, first, inv = np.unique(V, axis=0, return_index=True, return_inverse=True)
    order = np.argsort(first)
    rank = np.empty(len(order), np.int64)
    rank[order] = np.arange(len(order))
    return U[order], rank[inv.ravel()][F]


def _parse_off_text(p: Path, data: bytes) -> tuple[np.ndarray, np.ndarray, Polygons | None] | None:
    """V (n, 3) float64, F (m, 3) int64 and the faces as :class:`Polygons` (where some is not a
    triangle, else None) of a text OFF file (``data``: its bytes); None for binary OFF and for
    nOFF / 4OFF (left to trimesh). Parsed here: trimesh reads a face line as a vertex, or drops
    faces, when the counts differ, refuses a comment after the counts and fails on a face of more
    than 4 corners. Comments anywhere, Latin-1 comments, ``off`` / ``COFF`` / ``NOFF`` / ``STOFF``
    headers (the columns after x y z are skipped) and the face colours are read; MeshError (one
    line naming the file) unless the file has exactly the vertex and face lines its header counts,
    each face its count's indices, all integers. Polygons are split as in OBJ
    (:func:`_polygon_triangles`)."""
    try:
        text = _decode_text(data)
    except UnicodeDecodeError:
        return None  # binary
    rows = [r.split() for r in (ln.split("#", 1)[0] for ln in text.splitlines()) if r.strip()]
    if not rows:
        raise MeshError(f"{p}: not a valid OFF mesh: the file is empty; an OFF mesh starts with 'OFF' and its counts")
    head = rows[0]
    if not head[0].upper().endswith("OFF"):
        raise MeshError(f"{p}: not a valid OFF mesh (the first line is not an OFF header)")
    if "BINARY" in (t.upper() for t in head[1:]) or head[0].startswith(("4", "n")):
        return None  # binary, or the dimension given (nOFF): left to trimesh
    counts, body = (head[1:], rows[1:]) if len(head) > 1 else ((rows[1] if len(rows) > 1 else []), rows[2:])
    try:
        nv, nf = int(counts[0]), int(counts[1])
    except (IndexError, ValueError):
        raise MeshError(f"{p}: not a valid OFF mesh (no vertex and face counts after the header)")
    if len(body) != nv + nf:
        raise MeshError(f"{p}: not a valid OFF mesh: the header counts {nv} vertices and {nf} face{'s' * (nf != 1)} "
                        f"({nv + nf} lines) but "
                        f"{len(body)} lines follow; fix the counts or the data")
    vrows = body[:nv]
    if any(len(r) < 3 for r in vrows):
        i = next(i for i, r in enumerate(vrows) if len(r) < 3)
        raise MeshError(f"{p}: not a valid OFF mesh: vertex {i + 1} has {len(vrows[i])} coordinates, not 3; fix the line")
    try:
        if any("_" in t for r in vrows for t in r[:3]):
            raise ValueError("'_' in a number")  # float() reads 1_0 as 10
        V = np.array([r[:3] for r in vrows], dtype=np.float64).reshape(nv, 3)
    except ValueError as e:
        raise MeshError(f"{p}: not a valid OFF mesh: a vertex coordinate is not a number ({e}); fix the vertex lines")
    sizes, corners = np.zeros(nf, np.int64), []
    for i, row in enumerate(body[nv:]):  # "k i1 .. ik [colour]"
        try:
            k = int(row[0])
        except ValueError:
            raise MeshError(f"{p}: not a valid OFF mesh: face {i + 1} does not start with its vertex count")
        if k < 0 or len(row) < 1 + k:
            raise MeshError(f"{p}: not a valid OFF mesh: face {i + 1} says it has {k} vertices but lists "
                            f"{len(row) - 1}; fix the face line")
        try:
            corners += [int(x) for x in row[1:1 + k]]
        except ValueError:
            raise MeshError(f"{p}: not a valid OFF mesh: face {i + 1} ({' '.join(row)[:60]!r}) has a vertex index "
                            "that is not an integer; fix the face")
        sizes[i] = k
    try:
        corners = np.asarray(corners, np.int64)
    except OverflowError:
        raise MeshError(f"{p}: not a valid OFF mesh (a face refers to a vertex index beyond any file's; faces "
                        "refer to missing vertices)")
    return V, _polygon_triangles(sizes, corners), Polygons.of_counts(sizes, corners)


def _is_binary_off(data: bytes) -> bool:
    """Whether a file's bytes start with a binary OFF header line (``OFF BINARY``)."""
    nl = data.find(b"\n", 0, 256)
    head = data[:nl].split() if nl > 0 else []
    return len(head) >= 2 and head[0].upper().endswith(b"OFF") and head[1].upper() == b"BINARY"


def _place_in_row(counts: np.ndarray) -> np.ndarray:
    """(counts.sum(),) int64: each item's place 0 .. k-1 in its row, for rows of ``counts`` items
    laid end to end (ragged faces, lists)."""
    return np.arange(int(counts.sum())) - np.repeat(np.cumsum(counts) - counts, counts)


def _polygon_triangles(counts: np.ndarray, corners: np.ndarray) -> np.ndarray:
    """(m, 3) int64 triangles of polygons given as corner ``counts`` (f,) and their ``corners``
    (counts.sum(),), face after face as the OBJ reader splits them (:func:`_obj_triangles`): a
    quad (a b c), (c d a), larger polygons fanned from their first corner; faces of fewer than 3
    corners are dropped."""
    if np.all(counts == 3):
        return np.ascontiguousarray(corners, np.int64).reshape(-1, 3)
    first = np.cumsum(counts) - counts
    fans = np.maximum(counts - 2, 0)  # triangles per face
    owner = np.repeat(np.arange(len(counts)), fans)
    j = _place_in_row(fans) + 1  # 1 .. k-2 per face
    at = first[owner]
    T = np.stack([corners[at], corners[at + j], corners[at + j + 1]], axis=1).astype(np.int64).reshape(-1, 3)
    second = (counts[owner] == 4) & (j == 2)  # a quad's (a c d) written (c d a)
    T[second] = np.roll(T[second], -1, axis=1)
    return T


_PLY_INDEX_LISTS = ("vertex_indices", "vertex_index")
"""Names exporters give a face's list of vertex indices (trimesh reads either)."""


def _check_ply_counts(p: Path, data: bytes) -> str | None:
    """Raise MeshError unless an ASCII PLY file has exactly the data lines its header's elements
    count (trimesh takes the first counted lines and ignores the rest, or reads faces as vertices)
    and its faces' vertex indices are integers (trimesh truncates ``2.5`` to 2). Returns the text
    trimesh reads: the file without blank lines and with its ``comment`` / ``obj_info`` lines
    dropped (trimesh fails on a blank line and on a Latin-1 comment), or None for binary PLY (left
    to trimesh, which refuses a wrong length; :func:`_check_ply_float_indices` checks its faces).
    ``data``: the file's bytes."""
    try:
        text = _decode_text(data)
    except UnicodeDecodeError:
        return None  # binary
    lines = text.splitlines()
    if not lines or lines[0].strip() != "ply":
        return None  # trimesh names what is wrong
    fmt, elements, end = ply_header_lines(lines, p)
    if fmt != "ascii":
        return None
    body = [ln for ln in lines[end + 1:] if ln.strip()]
    want = sum(e.count for e in elements)
    # one row per line, as trimesh reads it (a line with an undeclared extra column reads); where
    # the lines disagree with the header, rows spread over lines or sharing one (rply reads tokens)
    rows = body if len(body) == want else _ply_rows_of_tokens(body, elements)
    if rows is None:
        plural = {"vertex": "vertices", "face": "faces", "edge": "edges"}
        what = " and ".join(f"{e.count} {e.name if e.count == 1 else plural.get(e.name, e.name)}" for e in elements)
        raise MeshError(f"{p}: not a valid PLY mesh: the header counts {what} ({want} lines) but {len(body)} "
                        "lines follow; fix the counts or the data")
    body, start = rows, 0
    for name, n, props in ((e.name, e.count, e.props) for e in elements):
        if name == "face" and re.search(r"[^\d\s+-]", "\n".join(body[start:start + n])):
            # only where a token is more than digits (a point, an exponent, nan): a row at a time
            for k, row in enumerate(body[start:start + n]):
                if not _ply_face_indices_are_integers(row.split(), props):
                    raise MeshError(f"{p}: not a valid PLY mesh: face {k + 1} ({row.strip()[:60]!r}) has a vertex "
                                    "index that is not an integer; fix the face")
        start += n
    header = [ln for ln in lines[:end + 1] if ln.split()[:1] not in (["comment"], ["obj_info"])]
    return "\n".join(header + body) + "\n"


_FLOAT = re.compile(r"[+-]?(\d+\.?\d*|\.\d+)([eE][+-]?\d+)?")


def _ply_rows_of_tokens(body: list[str], elements: list[PlyElement]) -> list[str] | None:
    """The data ``body`` (lines) of an ASCII PLY as one line per row of ``elements``, read token
    by token: a scalar property takes one token, a list its count and that many; None unless the
    tokens are exactly what the header counts."""
    toks = " ".join(body).split()
    rows, at = [], 0
    for n, props in ((e.count, e.props) for e in elements):
        fixed = not any(c is not None for _, _, c in props)
        w = len(props) if fixed else _ply_uniform_width(toks, at, n, props)
        if fixed or w:  # rows of one width (no lists, or every list as long as the first): a slice each
            if at + n * w > len(toks):
                return None
            rows += [" ".join(toks[at + i * w:at + (i + 1) * w]) for i in range(n)]
            at += n * w
            continue
        for _ in range(n):
            start = at
            for _, _, count_type in props:
                if at >= len(toks):
                    return None
                if count_type is not None:
                    try:
                        k = int(toks[at]) if toks[at].isascii() else -1
                    except ValueError:  # "3.0", as some writers put it
                        k = float(toks[at]) if _FLOAT.fullmatch(toks[at]) else -1.5
                        if not k.is_integer():
                            return None
                    if k < 0:
                        return None
                    at += int(k)
                at += 1
            if at > len(toks):
                return None
            rows.append(" ".join(toks[start:at]))
    return rows if at == len(toks) else None


def _ply_uniform_width(toks: list[str], at: int, n: int, props) -> int:
    """The width in tokens of ``n`` rows of ``props`` (:class:`PlyElement`'s) from token ``at``
    where every row's list counts are the first row's (the same tokens), else 0."""
    w, counts = 0, []
    for _, _, count_type in props:
        if count_type is not None:
            if at + w >= len(toks) or not (toks[at + w].isascii() and toks[at + w].isdigit()):
                return 0
            counts.append((w, toks[at + w]))
            w += int(toks[at + w])
        w += 1
    if n == 0 or at + n * w > len(toks):
        return 0
    return w if all(toks[at + c:at + n * w:w].count(k) == n for c, k in counts) else 0


def _ply_face_indices_are_integers(tokens: list[str], props) -> bool:
    """Whether the vertex-index list among a face row's ``tokens`` (laid out as ``props``,
    :class:`PlyElement`'s) holds integers (``2`` or ``2.0``); True where the row cannot be laid
    out (trimesh names that)."""
    at = 0
    for name, _, count_type in props:
        if at >= len(tokens):
            return True
        if count_type is None:
            at += 1
            continue
        try:
            k = int(float(tokens[at]))
            vals = [float(x) for x in tokens[at + 1:at + 1 + k]]
        except (ValueError, OverflowError):  # nan / inf as a count: trimesh names the row
            return True
        if name in _PLY_INDEX_LISTS and any(not v.is_integer() for v in vals):
            return False
        at += 1 + k
    return True


def _check_ply_float_indices(p: Path, m) -> None:
    """MeshError if a PLY stores its faces' vertex indices as floats (trimesh's raw elements) and
    one is not an integer: trimesh would truncate it. Integer lists are left alone (an ASCII file's
    text is checked by :func:`_check_ply_counts`)."""
    vals = _ply_raw_index_list(m)
    if vals is None:
        return
    arr = np.asarray(vals["f1"] if getattr(vals, "dtype", None) is not None and vals.dtype.names else vals)
    if arr.dtype.kind == "f" and not np.all(np.isfinite(arr) & (arr == np.floor(arr))):
        raise MeshError(f"{p}: not a valid PLY mesh: a face's vertex index is not an integer "
                        "(the file stores indices as floats); fix the faces")


def _ply_raw_index_list(m, element: str = "face"):
    """The raw vertex-index list of a PLY element as trimesh read it (``vertex_indices`` or
    ``vertex_index``: an (r, k) array, a structured one of count ``f0`` and indices ``f1`` from a
    binary file, or one array per row), else None."""
    try:
        data = m.metadata["_ply_raw"][element]["data"]
    except (AttributeError, KeyError, TypeError):
        return None
    for name in _PLY_INDEX_LISTS:
        try:
            return data[name]
        except (KeyError, ValueError, IndexError, TypeError):
            continue
    return None


def _ply_lists_vary(m) -> bool:
    """Whether trimesh read a binary PLY's faces with the first face's corner count for all of
    them while the file's counts differ (mixed polygons whose total length happens to fit: trimesh
    then reads garbage without a word)."""
    vals = _ply_raw_index_list(m)
    if vals is None or getattr(vals, "dtype", None) is None or not vals.dtype.names:
        return False
    k = vals["f0"]
    return len(k) > 0 and bool(np.any(k != k[0]))


def _ply_raw_lists(m, element: str = "face") -> tuple[np.ndarray, np.ndarray] | None:
    """The vertex-index lists of a PLY element as trimesh read them (its raw data): (counts
    (r,), indices (counts.sum(),)) int64, from an (r, k) array, a structured one (binary: count,
    indices) or one array per row (ASCII of mixed sizes); None where there are none."""
    vals = _ply_raw_index_list(m, element)
    if vals is None:
        return None
    try:
        if getattr(vals, "dtype", None) is not None and vals.dtype.names:
            vals = vals["f1"]
        if isinstance(vals, np.ndarray) and vals.dtype != object:
            vals = vals.reshape(len(vals), -1)
            return np.full(len(vals), vals.shape[1], np.int64), vals.astype(np.int64).ravel()
        rows = [np.asarray(f).astype(np.int64).ravel() for f in vals]
        return (np.fromiter(map(len, rows), np.int64, len(rows)),
                np.concatenate(rows) if rows else np.zeros(0, np.int64))
    except (ValueError, TypeError, KeyError, OverflowError):
        return None


def _ply_raw_polygons(m) -> Polygons | None:
    """The faces of a PLY as trimesh read them (:func:`_ply_raw_lists`) as :class:`Polygons`,
    where some is not a triangle."""
    lists = _ply_raw_lists(m)
    return None if lists is None else Polygons.of_counts(*lists)


def read_mesh(path, dim: int | None = None) -> Mesh:
    """Read a triangle mesh (``.obj/.off/.ply/.stl``) with its vertices in file order.

    Parameters
    ----------
    path : path
    dim : {None, 2, 3}
        2: a 2D mesh (z = 0 or x y only) -> V (n, 2). 3: V (n, 3) (x y only gets z = 0).
        None: 2 if every z is 0, else 3.

    Returns
    -------
    Mesh
        V (n, d) float64, finite; F (m, 3) int64, indices in range; n, m > 0. Polygon faces are
        split into triangles; an STL's repeated corners are welded (exact matches only).
    """
    p = need_file(path)
    ext = p.suffix.lower()
    if ext not in MESH_EXTS:
        raise MeshError(f"{p}: unknown mesh format {p.suffix!r}; use .obj, .off, .ply or .stl")
    _check_dim(dim, allow_none=True)
    return _mesh_of(p, ext, None if ext == ".obj" else _read_bytes(p), dim)


def _mesh_of(p: Path, ext: str, data: bytes | None, dim: int | None) -> Mesh:
    """:func:`read_mesh` of the file ``p`` of format ``ext`` whose bytes are ``data`` (read once:
    a pipe cannot be read twice; None for OBJ, which is parsed from its text)."""
    import trimesh

    fmt = ext[1:].upper()
    polygons = None
    if ext == ".obj":
        V, _, faces = _parse_obj(p, MeshError, array_faces=True)
        F = _obj_triangles(p, len(V), faces)
        polygons = Polygons.of(faces)
    elif ext == ".off" and (off := _parse_off_text(p, data)) is not None:
        V, F, polygons = off
    elif ext == ".off" and _is_binary_off(data):
        from .off_binary import read_binary_off

        V, F, counts, corners = read_binary_off(p, data)
        polygons = Polygons.of_counts(counts, corners)
    else:
        text = None
        if ext == ".ply":
            text = _check_ply_counts(p, data)
        # a PLY's per-face texture coordinates must not split its vertices at the seams
        kw = {"fix_texture": False} if ext == ".ply" else {}
        strips = ext == ".ply" and _ply_has_strips(data)
        if not strips:  # (a PLY of strips loads as a point cloud, which keeps its raw elements)
            kw["force"] = "mesh"
        source = io.BytesIO(data if text is None else text.encode())
        try:
            with open(os.devnull, "w") as devnull, contextlib.redirect_stderr(devnull):
                m = trimesh.load(source, file_type=ext[1:], process=False, **kw)
            V = np.asarray(getattr(m, "vertices", np.zeros((0, 3))), dtype=np.float64)
            F = np.asarray(getattr(m, "faces", np.zeros((0, 3))), dtype=np.int64)
        except Exception as e:  # trimesh raises many kinds on junk
            if not (ext == ".ply" and text is None and data.startswith(b"ply")):
                raise MeshError(f"{p}: not a valid {fmt} mesh ({_reason(e)})")
            # a binary PLY whose lists vary in length (mixed polygons: "unexpected length", or an
            # IndexError in its texture code where the lengths add up): vbc's walk reads or names it
            m = None
        if ext == ".ply" and text is None and (m is None or _ply_lists_vary(m)):
            from .ply_binary import read_binary_ply

            V, F, counts, corners = read_binary_ply(p, data)
            polygons = Polygons.of_counts(counts, corners)
        elif ext == ".ply":
            _check_ply_float_indices(p, m)
            polygons = _ply_raw_polygons(m)
            if strips:  # trimesh reads no faces from strips
                lists = _ply_raw_lists(m, "tristrips")
                if lists is None:
                    raise MeshError(f"{p}: not a valid PLY mesh (its triangle strips cannot be read)")
                F = _strip_triangles(*lists)
            elif polygons is not None and len(F) == int(np.maximum(polygons.counts - 2, 0).sum()):
                F = _polygon_triangles(polygons.counts, polygons.corners)  # file order, not trimesh's
    return _checked_mesh(p, ext, V, F, dim, polygons)


def _checked_mesh(p: Path, ext: str, V: np.ndarray, F: np.ndarray, dim: int | None,
                  polygons: Polygons | None = None) -> Mesh:
    """:func:`read_mesh`'s checks and conventions on the arrays read from ``p`` (of format
    ``ext``); ``polygons`` (the file's faces, if not all triangles) are kept where their indices
    are the triangles' (else dropped: F is what vbc uses)."""
    fmt = ext[1:].upper()
    if len(V) == 0 or len(F) == 0 or V.ndim != 2 or F.ndim != 2 or F.shape[1] != 3:
        raise MeshError(f"{p}: not a valid {fmt} mesh (no triangles found); a mesh needs vertices and triangle faces")
    if F.min() < 0 or F.max() >= len(V):
        raise MeshError(f"{p}: not a valid {fmt} mesh (faces refer to missing vertices)")
    if not np.isfinite(V).all():
        raise MeshError(f"{p}: vertex coordinates contain NaN or infinity")
    if (why := scale_problem(V, extent=False)) is not None:
        raise MeshError(f"{p}: {why}")
    if ext == ".stl":
        V, F = _weld_exact(V, F)
    if polygons is not None and (polygons.corners.min() < 0 or polygons.corners.max() >= len(V)):
        polygons = None
    return Mesh(V=np.ascontiguousarray(_in_dim(p, V, dim, "mesh")), F=np.ascontiguousarray(F), polygons=polygons)


def _in_dim(p: Path, V: np.ndarray, dim: int | None, what: str) -> np.ndarray:
    """Vertices (n, 2 or 3) read from ``p`` in dimension ``dim``: 2 drops z (MeshError unless
    every z is 0), 3 gives x y rows z = 0, None is 2 where every z is 0, else 3."""
    if V.shape[1] == 2:
        V = np.concatenate([V, np.zeros((len(V), 1))], axis=1)
    flat = np.abs(V[:, 2]).max(initial=0) == 0
    if dim == 2 and not flat:
        has, give = {"mesh": ("the mesh has", "a 2D mesh"), "points": ("the points have", "2D points")}[what]
        raise MeshError(f"{p}: {has} non-zero z but the cage is 2D; give {give} (z = 0)")
    return V[:, :2] if dim == 2 or (dim is None and flat) else V


def check_interior_mesh(mesh: Mesh, cage: Cage, what: str = "mesh", outside: str = "error",
                        tol: float = 1e-6, hint: str = "the interior mesh must lie inside its cage") -> Mesh:
    """Check that ``mesh`` is an interior mesh of ``cage``: the cage's dimension, finite, not empty,
    and (``outside="error"``) every vertex inside the cage, within ``tol`` in the unit frame.

    ``outside="allow"`` skips the inside test. ``hint`` ends the error message (how to fix it).
    Returns the mesh with V (n, cage.dim) float64.
    """
    V = check_points(mesh.V, cage.dim, what=f"{what} vertices")
    if len(V) == 0 or len(mesh.F) == 0:
        raise MeshError(f"{what}: the mesh is empty; give a triangle mesh inside the cage")
    if outside == "error":
        inside = cage.contains(V, tol)
        if not inside.all():
            bad = np.flatnonzero(~inside)
            shown = ", ".join(map(str, bad[:10])) + (", ..." if bad.size > 10 else "")
            raise MeshError(f"{what}: {bad.size} of {len(V)} mesh vertices lie outside the cage "
                            f"(indices {shown}); {hint}")
    elif outside != "allow":
        raise VBCError(f"outside={outside!r}: use 'error' or 'allow'")
    return Mesh(V=V, F=mesh.F, polygons=mesh.polygons)


def read_interior_mesh(path, cage: Cage, outside: str = "error",
                       hint: str = "the interior mesh must lie inside its cage") -> Mesh:
    """:func:`read_mesh` in the cage's dimension, then :func:`check_interior_mesh`."""
    return check_interior_mesh(read_mesh(path, dim=cage.dim), cage, what=str(path), outside=outside,
                               hint=hint)


_POINTS_HINT = "use an (n, d) .npy file or one 'x y [z]' line per point"


def read_points(path, dim: int) -> np.ndarray:
    """Read points (n, dim) float64 from ``.npy``, a mesh file (its vertices) or a text file.

    Refuses empty files, ``.npz``/object/structured/complex arrays, wrong shapes and NaN/inf.
    """
    _check_dim(dim)
    p = need_file(path)
    ext = p.suffix.lower()
    if ext == ".npy":
        X = load_npy(p, "points")
    elif ext in MESH_EXTS:
        if ext == ".obj":  # its vertices, with or without faces (a point cloud has none)
            X = _parse_obj(p, MeshError)[0]
        else:
            data = _read_bytes(p)
            X = _ply_points_without_faces(p, data) if ext == ".ply" else None  # a point cloud, else the mesh
        X = _mesh_of(p, ext, data, dim).V if X is None else _in_dim(p, X, dim, "points")
    else:
        X = _load_txt(p, "points", _POINTS_HINT)
    X = check_points(X, dim, what=f"the points in {p}")
    if len(X) == 0:
        raise MeshError(f"{p}: no points found; {_POINTS_HINT}")
    return X


def read_deformed_cage(path, rest_cage: Cage) -> np.ndarray:
    """Read a pose of ``rest_cage``: (K, d) float64 vertices in the rest cage's order.

    Accepts ``.npy`` (K, d), ``.txt`` / ``.xyz`` (``x y [z]`` lines; a 2D loop written closed loses
    its repeated last line), ``.obj`` (only ``v`` lines are needed; a 2D OBJ with loops must have
    every vertex on one, as :func:`read_cage` asks) and ``.off/.ply/.stl`` (a ``.ply`` may have no
    faces). A pose may self-intersect or flip, so only the vertex count, dimension, finiteness and
    magnitude are checked (:meth:`Cage.with_vertices`).
    """
    p = need_file(path)
    ext = p.suffix.lower()
    K, d = rest_cage.n_vertices, rest_cage.dim
    if ext == ".npy":
        V = load_npy(p, "deformed cage")
    elif ext == ".txt":
        hint = "give one 'x y [z]' line per cage vertex"
        try:
            text = _read_text(p)  # once: a pipe cannot be read twice
        except UnicodeDecodeError:
            raise VBCError(f"{p}: not a text file; {hint}")
        V = _load_txt(p, "deformed cage vertices", hint, text)
        if d == 2 and len(V) != K:  # loops written closed (a pose's own vertices may coincide)
            V = _read_txt_loops(p, text)[0] if len(V) > K + 1 else _drop_closing_vertex(V, p, expected=K)
    elif ext == ".obj":
        V, lines, faces = _parse_obj(p)
        if d == 2 and (lines or faces):
            V = _obj_loops(p, V, lines, faces)[0]
    elif ext == ".xyz":  # a posed point cloud
        V = _load_txt(p, "deformed cage points", "give one 'x y z' line per cage point")
    elif ext == ".stl":
        V = _stl_pose(p, rest_cage)
    elif ext in MESH_EXTS:
        data = _read_bytes(p)
        pts = _ply_points_without_faces(p, data) if ext == ".ply" else None
        V = pts if pts is not None else _mesh_of(p, ext, data, d).V
    else:
        raise CageError(f"{p}: unknown deformed-cage format {ext!r}; use .txt, .obj, .off, .ply, .stl, .xyz or .npy")
    try:
        return np.ascontiguousarray(rest_cage.with_vertices(V))
    except CageError as e:
        raise CageError(f"{p}: {e}")


def _stl_pose(p: Path, rest_cage: Cage) -> np.ndarray:
    """The vertices (K, 3) of a pose written as STL, matched to ``rest_cage``'s through the faces.

    STL has no vertex list, only triangles, so the order in which its corners are welded says
    nothing about the rest cage's vertex order (an STL export of an OBJ cage's pose welds them in
    another order). Its triangle f's corners are the rest face f's, in order (or all reversed),
    when every rest vertex's copies then agree; otherwise the pose is refused."""
    fix = "give the pose with its vertex list (.obj, .off, .ply, .npy or .txt, vertices in the rest cage's order)"
    if rest_cage.dim != 3 or len(rest_cage.F) == 0:
        raise CageError(f"{p}: an STL pose has no vertex list and this cage has no triangles to match its "
                        f"faces to; {fix}")
    m = read_mesh(p, dim=3)
    T = m.V[m.F].reshape(-1, 3)  # the corners in file order
    F = rest_cage.F
    if len(m.F) == len(F):
        for corners in (F, F[:, ::-1]):
            V = np.full((rest_cage.n_vertices, 3), np.nan)
            V[corners.ravel()] = T
            V = V[rest_cage.copies]  # merged duplicates move with their first copy
            if np.isfinite(V).all() and np.array_equal(V[corners.ravel()], T):
                return V
    uniq, first = np.unique(F.ravel(), return_index=True)
    first_use = np.array_equal(uniq[np.argsort(first)], np.arange(rest_cage.n_vertices))
    if first_use and len(m.V) == rest_cage.n_vertices:  # e.g. an STL rest cage whose faces vbc
        # changed (a copy dropped): its vertices are in first-use order, as the pose's welds are
        import warnings

        warnings.warn(f"{p}: its triangles do not follow the rest cage's faces, so its vertices are taken in "
                      "the order they first appear (the rest cage's order only if it is an STL with the same "
                      f"triangles); to be sure, {fix}", VBCWarning, stacklevel=3)
        return m.V
    raise CageError(f"{p}: an STL pose has no vertex list, and its {len(m.F)} triangles ({len(m.V)} vertices) do "
                    f"not follow the rest cage's {len(F)} faces ({rest_cage.n_vertices} vertices); {fix}")


# --------------------------------------------------------------------------- writers
def temp_file_in(folder, prefix: str, suffix: str = "") -> Path:
    """A new empty file in ``folder`` (its descriptor closed); :class:`VBCError` if none can be
    created there (read-only mount, pseudo file system, permissions)."""
    try:
        fd, tmp = tempfile.mkstemp(dir=folder, prefix=prefix, suffix=suffix)
    except OSError as e:
        raise VBCError(f"{folder}: cannot write there ({e.strerror or e}); choose a writable folder") from None
    os.close(fd)
    return Path(tmp)


def output_target(path) -> Path:
    """The file an output to ``path`` replaces: ``path``, or a symlink's target (written through, as
    open() would; the link is kept). VBCError if it is a directory, a device, pipe or socket (which a
    plain file would replace), or its folder does not exist."""
    path = Path(path)
    if path.is_symlink():
        path = Path(os.path.realpath(path))
    if path.is_dir():
        raise VBCError(f"{path}: is a directory; give a file path for the output")
    if path.exists() and not path.is_file():
        raise VBCError(f"{path}: exists and is not a regular file (a device, pipe or socket); give a file path "
                       "for the output")
    if path.parent and not path.parent.is_dir():
        raise VBCError(f"{path.parent}: output directory does not exist; create it first")
    return path


@contextlib.contextmanager
def atomic_path(path):
    """Yield a temporary path beside ``path`` (:func:`output_target`); rename it into place only on
    success."""
    path = output_target(path)
    tmp = temp_file_in(path.parent or ".", f".{path.name}.", path.suffix)
    try:
        yield tmp
        umask = os.umask(0)
        os.umask(umask)
        os.chmod(tmp, 0o666 & ~umask)  # mkstemp creates 0600; give the file normal permissions
        os.replace(tmp, path)
    except BaseException as e:
        with contextlib.suppress(OSError):
            os.unlink(tmp)
        if isinstance(e, OSError) or type(e).__name__ == "SafetensorError":  # disk full, quota, I/O error
            why = getattr(e, "strerror", None) or (str(e).splitlines() or [type(e).__name__])[0]
            raise VBCError(f"{path}: writing failed ({why}); nothing was written, free disk space or choose "
                           "another folder") from None
        raise


def save_npy(path, A: np.ndarray) -> None:
    with atomic_path(path) as tmp:
        with open(tmp, "wb") as fh:
            np.save(fh, A)


def write_mesh(path, V: np.ndarray, F: np.ndarray, colors: np.ndarray | None = None,
               polygons: Polygons | None = None) -> None:
    """Write a triangle mesh (.obj/.off/.ply/.stl) atomically; 2D vertices get z = 0.

    OBJ and OFF are written with 17 significant digits and PLY with doubles, so
    :func:`read_mesh` gets the vertices back bit for bit (STL is float32 by format).
    ``colors`` (n, 3|4) in [0, 1] become vertex colors (PLY, and OBJ as ``v x y z r g b``).
    ``polygons`` (a :class:`Mesh`'s own, the file's quads and n-gons) are written instead of the
    triangles F, in OBJ, OFF and PLY (STL holds only triangles: F).
    """
    from .cage import check_triangles, real_array, vertex_array

    path = Path(path)
    ext = path.suffix.lower()
    if ext not in MESH_EXTS:
        raise VBCError(f"{path}: unknown output format {path.suffix!r}; use .obj, .off, .ply or .stl")
    V = vertex_array(V, f"{path.name}: the vertices")
    if V.shape[1] == 2:
        V = np.concatenate([V, np.zeros((len(V), 1))], axis=1)
    # no faces is a point set, which OBJ, OFF and PLY hold (read_mesh refuses it as a mesh)
    F = np.zeros((0, 3), np.int64) if np.size(F) == 0 else check_triangles(F, len(V), f"{path.name}: faces")
    P = None
    if polygons is not None and ext != ".stl":
        polygons = Polygons.check(polygons, len(V), path.name)
        P = [polygons.counts, polygons.corners]
    c = None
    if colors is not None:
        if ext not in (".obj", ".ply"):  # OFF and STL as written here keep no vertex colors
            raise VBCError(f"{path.name}: {ext} keeps no vertex colors; write .ply or .obj")
        c = real_array(colors, f"{path.name}: the colors")
        if c.shape not in ((len(V), 3), (len(V), 4)) or not np.isfinite(c).all() or c.min() < 0 or c.max() > 1:
            raise VBCError(f"{path.name}: colors must be a finite ({len(V)}, 3) or ({len(V)}, 4) array in [0, 1] "
                           f"(one per vertex), got shape {c.shape}"
                           + (f", range {c.min():.3g}..{c.max():.3g}" if c.size and np.isfinite(c).all() else ""))
        if c.shape[1] == 3:
            c = np.concatenate([c, np.ones((len(c), 1))], axis=1)
    with atomic_path(path) as tmp:
        if ext == ".obj":
            with open(tmp, "w") as fh:
                if c is None:
                    np.savetxt(fh, V, fmt="v %.17g %.17g %.17g")
                else:
                    np.savetxt(fh, np.concatenate([V, c[:, :3]], axis=1), fmt="v %.17g %.17g %.17g %.6g %.6g %.6g")
                if P is None:
                    np.savetxt(fh, F + 1, fmt="f %d %d %d")
                else:
                    _write_polygon_lines(fh, "f", P[0], P[1] + 1)
        elif ext == ".off":
            with open(tmp, "w") as fh:
                fh.write(f"OFF\n{len(V)} {len(F) if P is None else len(P[0])} 0\n")
                np.savetxt(fh, V, fmt="%.17g %.17g %.17g")
                if P is None:
                    np.savetxt(fh, F, fmt="3 %d %d %d")
                else:
                    _write_polygon_lines(fh, None, P[0], P[1])
        elif ext == ".ply":
            _write_ply(tmp, V, F, c, P)
        else:
            import trimesh

            trimesh.Trimesh(vertices=V, faces=F, process=False).export(str(tmp), file_type="stl")


def _write_polygon_lines(fh, tag: str | None, counts: np.ndarray, corners: np.ndarray) -> None:
    """One line per polygon, in order: ``tag i j k ...`` (OBJ's ``f``), or ``n i j k ...`` (OFF)
    for ``tag`` None."""
    strs = list(map(str, corners.tolist()))
    out, s = [], 0
    for k in counts.tolist():
        out.append(f"{tag if tag is not None else k} {' '.join(strs[s:s + k])}")
        s += k
        if len(out) >= 65536:
            fh.write("\n".join(out) + "\n")
            out = []
    if out:
        fh.write("\n".join(out) + "\n")


def _write_ply(path, V: np.ndarray, F: np.ndarray, c: np.ndarray | None, P=None) -> None:
    """Binary little-endian PLY: double x y z (+ uchar RGBA), faces as int32 triangles, or the
    polygons ``P`` = (counts, corners) (each a uchar count and that many int32 indices)."""
    vdt = [("x", "<f8"), ("y", "<f8"), ("z", "<f8")]
    props = "property double x\nproperty double y\nproperty double z\n"
    if c is not None:
        vdt += [("red", "u1"), ("green", "u1"), ("blue", "u1"), ("alpha", "u1")]
        props += "property uchar red\nproperty uchar green\nproperty uchar blue\nproperty uchar alpha\n"
    vert = np.empty(len(V), dtype=vdt)
    vert["x"], vert["y"], vert["z"] = V.T
    if c is not None:
        rgba = (c * 255).round().astype(np.uint8)
        for k, name in enumerate(("red", "green", "blue", "alpha")):
            vert[name] = rgba[:, k]
    if P is None:
        face = np.empty(len(F), dtype=[("n", "u1"), ("v", "<i4", (3,))])
        face["n"], face["v"] = 3, F
        n_faces = len(F)
    else:  # rows of a count and k int32 corners, bytes put in place (uint counts past 255 corners)
        counts, corners = P
        ctype, cdt = ("uchar", np.dtype("u1")) if counts.max(initial=0) <= 255 else ("uint", np.dtype("<u4"))
        size = cdt.itemsize + 4 * counts
        start = np.cumsum(size) - size
        face = np.zeros(int(size.sum()), np.uint8)
        face[(start[:, None] + np.arange(cdt.itemsize)).ravel()] = counts.astype(cdt).view(np.uint8)
        at = np.repeat(start + cdt.itemsize, counts) + 4 * _place_in_row(counts)
        face[(at[:, None] + np.arange(4)).ravel()] = corners.astype("<i4").view(np.uint8)
        n_faces = len(counts)
    header = (f"ply\nformat binary_little_endian 1.0\nelement vertex {len(V)}\n{props}"
              f"element face {n_faces}\nproperty list {'uchar' if P is None else ctype} int vertex_indices\n"
              "end_header\n")
    with open(path, "wb") as fh:
        fh.write(header.encode("ascii"))
        fh.write(vert.tobytes())
        fh.write(face.tobytes())
