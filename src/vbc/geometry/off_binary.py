"""Binary OFF files (Geomview's ``OFF BINARY``), which trimesh does not read.

After the header line (``[ST][C][N]OFF BINARY``) everything is big-endian 32-bit: the vertex,
face and edge counts (int), each vertex's x y z, then its normal (N: 3 floats), colour (C: 4)
and texture coordinates (ST: 2), then each face as a corner count, that many vertex indices
(ints), a colour count and that many floats. A face's length depends on its two counts, so the
faces are walked with the binary PLY reader's row walk (:func:`vbc.geometry.ply_binary.walk_rows`).
"""
from __future__ import annotations

import numpy as np

from ..errors import MeshError
from .io import _polygon_triangles
from .ply_binary import gather, integer_indices, short, trailing, walk_rows

_FACE_ROW = [("vertex_indices", "i4", "i4"), ("colour", "f4", "i4")]
"""A face's row as walk_rows reads it: (name, item type, count type)."""


def read_binary_off(p, data: bytes) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """V (n, 3) float64, F (m, 3) int64 triangles, and the faces as the file has them, corner
    counts (f,) and corners (counts.sum(),) int64, of a binary OFF file's bytes ``data``.

    Raises MeshError (one line naming the file) where the header is not 3D ``[ST][C][N]OFF
    BINARY``, the data is shorter or longer than its counts say, or a count is negative. Polygons
    are split as in OBJ and text OFF; indices are range-checked by read_mesh.
    """
    nl = data.find(b"\n")
    key = data[:nl].split()[0].decode("latin-1").upper()
    flags = key[:-3]
    if flags.startswith("ST"):
        flags = flags[2:] + "T"
    if any(c not in "CNT" for c in flags) or len(set(flags)) != len(flags):
        raise MeshError(f"{p}: not a valid OFF mesh: vbc reads binary OFF with an [ST][C][N]OFF header (3D vertices), "
                        f"not {key!r}; convert it to text OFF, PLY or OBJ")
    per_vertex = 3 + 3 * ("N" in flags) + 4 * ("C" in flags) + 2 * ("T" in flags)
    at = nl + 1
    if len(data) < at + 12:
        raise MeshError(f"{p}: not a valid OFF mesh: the file ends inside its binary counts")
    nv, nf, _ = (int(c) for c in np.frombuffer(data, ">i4", 3, at))
    at += 12
    if nv < 0 or nf < 0:
        raise MeshError(f"{p}: not a valid OFF mesh: the header counts {nv} vertices and {nf} faces; fix the counts")
    if nv * per_vertex * 4 > len(data) - at:
        raise MeshError(short(p, "vertex", "OFF"))
    V = np.frombuffer(data, ">f4", nv * per_vertex, at).reshape(nv, per_vertex)[:, :3].astype(np.float64)
    at += nv * per_vertex * 4
    buf = np.frombuffer(data, np.uint8)
    at, starts, lengths = walk_rows(buf, at, nf, _FACE_ROW, ">", [0], "face", p, "OFF")
    if at != len(data):
        raise MeshError(trailing(p, len(data) - at, "OFF"))
    counts = lengths[:, 0]
    corners = integer_indices(p, gather(buf, starts[:, 0], counts, ">i4"), "OFF")
    return V, _polygon_triangles(counts, corners), counts, corners

