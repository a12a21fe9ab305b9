"""Binary PLY files whose list properties vary in length from row to row (a mesh of mixed
triangles, quads and n-gons, as Blender and MeshLab save it).

trimesh reads a binary PLY in one ``np.frombuffer`` with the first row's list lengths for every
row, so such a file is "unexpected length" to it; no well-kept MIT library reads it (plyfile is
GPL-3, meshio's reader walks rows in Python). The walk is sequential by nature -- a row's start
depends on every list length before it -- so it is a small numba loop over the bytes, and the
vertex indices are then gathered and split into triangles with numpy.

:func:`read_binary_ply` is used by :func:`vbc.geometry.io.read_mesh` only where trimesh refuses
a binary PLY's length (or reads lists of mixed lengths at the first one's); it reads the same
triangles trimesh reads from the ASCII file, and the vertices' x, y, z wherever their rows hold
lists too. The row walk (:func:`walk_rows`, :func:`gather`) also reads binary OFF's faces.
"""
from __future__ import annotations

from pathlib import Path

import numba as nb
import numpy as np

from ..errors import MeshError
from .io import (_PLY_INDEX_LISTS, PlyElement, _place_in_row, _polygon_triangles, _read_bytes, _strip_triangles,
                 ply_header_lines)

_TRUNCATED = -1
_NEGATIVE = -2


def _header(data: bytes, p) -> tuple[str, list[PlyElement], int]:
    """(byte order '<' or '>', elements, data offset) of a binary PLY's header
    (:func:`vbc.geometry.io.ply_header_lines`); MeshError on what is not one."""
    end = data.find(b"end_header")
    head = data[:end + len(b"end_header")] if end >= 0 else data[:1 << 20]
    fmt, elements, _ = ply_header_lines(head.decode("latin-1").splitlines(), p)
    nl = data.find(b"\n", end)
    if fmt == "ascii":
        raise MeshError(f"{p}: not a valid binary PLY mesh (no 'format binary_...' line)")
    return {"binary_little_endian": "<", "binary_big_endian": ">"}[fmt], elements, len(data) if nl < 0 else nl + 1


@nb.njit(cache=True)
def _walk_rows(buf, at, n, sizes, count_sizes, count_signed, big, column, starts, counts):  # pragma: no cover
    """Walk ``n`` rows from byte ``at`` of ``buf`` (uint8): per property j a scalar of sizes[j]
    bytes (count_sizes[j] == 0) or a list of a count (count_sizes[j] bytes, signed or not) then
    that many items of sizes[j] bytes. For each property j with column[j] >= 0, its data's first
    byte (a list's first item) goes to ``starts[r, column[j]]`` and its length (1 for a scalar) to
    ``counts[r, column[j]]`` ((n, c) each). Returns the end byte, or _TRUNCATED / _NEGATIVE."""
    L = buf.size
    for r in range(n):
        for j in range(sizes.size):
            cs = count_sizes[j]
            c = np.int64(1)
            if cs > 0:
                if at + cs > L:
                    return -1
                c = 0
                for b in range(cs):
                    c = (c << 8) | np.int64(buf[at + b] if big else buf[at + cs - 1 - b])
                if count_signed[j] and c >= (np.int64(1) << (8 * cs - 1)):
                    c -= np.int64(1) << (8 * cs)
                if c < 0:
                    return -2
                at += cs
            if column[j] >= 0:
                starts[r, column[j]] = at
                counts[r, column[j]] = c
            at += c * sizes[j]
        if at > L:
            return -1
    return at


def walk_rows(buf: np.ndarray, at: int, n: int, props: list, order: str, wanted: list[int], what: str, p,
              fmt: str = "PLY") -> tuple[int, np.ndarray, np.ndarray]:
    """Walk ``n`` rows of ``props`` ((name, numpy type, count type or None) each) from byte ``at``
    of ``buf`` (uint8) in byte ``order``; returns (end byte, starts (n, w), lengths (n, w)) of
    the properties ``wanted`` (their indices in ``props``). MeshError (naming the file ``p`` of
    format ``fmt`` and ``what``, the element) where the data ends early or a list's length is
    negative."""
    sizes = np.array([np.dtype(t).itemsize for _, t, _ in props], np.int64)
    count_sizes = np.array([0 if c is None else np.dtype(c).itemsize for _, _, c in props], np.int64)
    signed = np.array([c is not None and c[0] == "i" for _, _, c in props], np.bool_)
    least = int(count_sizes.sum() + sizes[count_sizes == 0].sum())  # a row of empty lists
    if n * least > buf.size - at:  # also keeps a huge count from allocating
        raise MeshError(short(p, what, fmt))
    column = np.full(len(props), -1, np.int64)
    column[wanted] = np.arange(len(wanted))
    starts, lengths = np.zeros((n, len(wanted)), np.int64), np.zeros((n, len(wanted)), np.int64)
    end = _walk_rows(buf, at, n, sizes, count_sizes, signed, order == ">", column, starts, lengths)
    if end == _TRUNCATED:
        raise MeshError(short(p, what, fmt))
    if end == _NEGATIVE:
        raise MeshError(f"{p}: not a valid {fmt} mesh (a {what} list has a negative length)")
    return int(end), starts, lengths


def gather(buf: np.ndarray, starts: np.ndarray, lengths: np.ndarray, t: str) -> np.ndarray:
    """The items of type ``t`` (a numpy type with its byte order) laid out as runs of
    ``lengths`` from byte ``starts`` ((r,) each) of ``buf``, end to end: (lengths.sum(),)."""
    size = np.dtype(t).itemsize
    pos = np.repeat(starts, lengths) + size * _place_in_row(lengths)
    return buf[pos[:, None] + np.arange(size)].reshape(-1).view(t)


def integer_indices(p, flat: np.ndarray, fmt: str = "PLY") -> np.ndarray:
    """Vertex indices ``flat`` as int64: float ones must be integers (MeshError), and those past
    any file's index become -2^62 (read_mesh refuses them as missing vertices)."""
    if flat.dtype.kind == "f":
        if not np.all(np.isfinite(flat) & (flat == np.floor(flat))):
            raise MeshError(f"{p}: not a valid {fmt} mesh: a face's vertex index is not an integer "
                            "(the file stores indices as floats); fix the faces")
        flat = np.where(np.abs(flat) < 2.0**62, flat, -(2**62))
    return flat.astype(np.int64)


def read_binary_ply(p, data: bytes | None = None) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """V (n, 2 or 3) float64 (the vertex element's x, y[, z]), F (m, 3) int64 triangles, and the
    faces as the file has them, corner counts (f,) and corners (counts.sum(),) int64, of a
    binary PLY whose lists may vary in length, read from ``data`` (else the file ``p``).

    Raises MeshError (one line naming the file) where the data is shorter or longer than the
    header counts, a list has a negative length, a vertex index is not an integer, or the vertex
    element has no x and y (or one of x, y, z is a list). Indices are not range-checked here (read_mesh does that).
    """
    if data is None:
        data = _read_bytes(Path(p))
    order, elements, at = _header(data, p)
    buf = np.frombuffer(data, np.uint8)
    V, F = None, np.zeros((0, 3), np.int64)
    counts = corners = np.zeros(0, np.int64)
    for name, n, props in ((e.name, e.count, e.props) for e in elements):
        if not props:
            continue
        names = {pn: j for j, (pn, _, _) in enumerate(props)}
        if name == "vertex" and ("x" not in names or "y" not in names):
            raise MeshError(f"{p}: not a valid PLY mesh (its vertices have no x and y properties)")
        if all(c is None for _, _, c in props):  # fixed-size rows: one frombuffer
            dt = np.dtype([(f"p{j}", order + t) for j, (_, t, _) in enumerate(props)])
            if n * dt.itemsize > len(data) - at:
                raise MeshError(short(p, name))
            rows = np.frombuffer(data, dt, count=n, offset=at)
            at += n * dt.itemsize
            if name == "vertex":
                V = np.stack([rows[f"p{names[c]}"].astype(np.float64) for c in "xyz" if c in names], axis=1)
            continue
        if name == "vertex":  # rows with lists (e.g. per-vertex face lists): x, y[, z] wherever they lie
            xyz = [names[c] for c in "xyz" if c in names]
            if any(props[j][2] is not None for j in xyz):
                raise MeshError(f"{p}: not a valid PLY mesh (a vertex coordinate is a list)")
            at, starts, lengths = walk_rows(buf, at, n, props, order, xyz, name, p)
            V = np.stack([gather(buf, starts[:, i], lengths[:, i], order + props[j][1]).astype(np.float64)
                          for i, j in enumerate(xyz)], axis=1)
            continue
        target = next((j for j, (pn, _, c) in enumerate(props) if c is not None and pn in _PLY_INDEX_LISTS), -1)
        at, starts, lengths = walk_rows(buf, at, n, props, order, [target] if target >= 0 else [], name, p)
        if name in ("face", "tristrips") and target >= 0:
            flat = integer_indices(p, gather(buf, starts[:, 0], lengths[:, 0], order + props[target][1]))
            if name == "face":
                counts, corners = lengths[:, 0], flat
                F = _polygon_triangles(counts, corners)
            elif not any(e.name == "face" for e in elements):  # strips, where the file has no faces
                F = _strip_triangles(lengths[:, 0], flat)
    if at != len(data):
        raise MeshError(trailing(p, len(data) - at))
    if V is None:
        raise MeshError(f"{p}: not a valid PLY mesh (no vertex element)")
    return V, F, counts, corners


def short(p, name: str, fmt: str = "PLY") -> str:
    """The error for a binary file that ends inside its ``name`` element's data."""
    return (f"{p}: not a valid {fmt} mesh: the file ends inside its {name} data (it is shorter than its header "
            "says); fix the counts or the data")


def trailing(p, n: int, fmt: str = "PLY") -> str:
    """The error for ``n`` bytes after the data a binary file's header counts."""
    return f"{p}: not a valid {fmt} mesh: {n} bytes follow the data its header counts; fix the counts or the data"
