"""Reading cages, meshes and points; writing results atomically.

3D meshes are read with trimesh (``process=False`` so vertex order and count are kept). 2D cages
(``.txt`` loops, ``.obj`` with one ``l`` polyline or one ``f`` face) are parsed here because
trimesh turns OBJ polylines into Path objects that need optional extras.
"""
from __future__ import annotations

import contextlib
import os
import tempfile
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from ..errors import CageError, MeshError, VBCError
from .cage import Cage, check_points, make_cage

MESH_EXTS = (".obj", ".off", ".ply", ".stl")


@dataclass(frozen=True)
class Mesh:
    """A triangle mesh: V (n, d) float64, F (m, 3) int64 (d = 2 or 3)."""

    V: np.ndarray
    F: np.ndarray


def _need_file(path) -> Path:
    p = Path(path)
    if not p.exists():
        raise VBCError(f"{p}: no such file; check the path")
    if p.is_dir():
        raise VBCError(f"{p}: is a directory, expected a file")
    return p


def _parse_obj_2d(p: Path):
    V, lines, faces = [], [], []
    try:
        text = p.read_text()
    except UnicodeDecodeError:
        raise CageError(f"{p}: not a text OBJ file")
    for ln in text.splitlines():
        t = ln.split()
        if not t:
            continue
        try:
            if t[0] == "v":
                v = [float(x) for x in t[1:4]]
                V.append(v + [0.0] * (3 - len(v)))
            elif t[0] == "l":
                lines.append([int(x.split("/")[0]) for x in t[1:]])
            elif t[0] == "f":
                faces.append([int(x.split("/")[0]) for x in t[1:]])
        except ValueError:
            raise CageError(f"{p}: cannot parse line {ln.strip()!r}")
    return V, lines, faces


def read_cage(path, dim: int | None = None) -> Cage:
    """Read and validate a cage file.

    2D: ``.txt`` (one ``x y`` per line in loop order) or ``.obj`` with a closed ``l`` polyline
    or one polygon ``f`` face, z = 0. 3D: closed triangle mesh ``.obj/.off/.ply/.stl``.
    An ``.obj`` whose faces are all triangles with non-zero z is 3D; ``dim`` forces a choice.
    """
    p = _need_file(path)
    ext = p.suffix.lower()
    name = p.name
    if ext == ".txt":
        try:
            V = np.loadtxt(p, ndmin=2, comments="#")
        except ValueError as e:
            raise CageError(f"{p}: cannot read as 'x y' lines ({e})")
        if V.shape[1] == 3 and np.abs(V[:, 2]).max() == 0:
            V = V[:, :2]
        if V.shape[1] != 2:
            raise CageError(f"{p}: a .txt cage needs two numbers per line (x y), found {V.shape[1]}")
        if len(V) > 3 and np.allclose(V[0], V[-1]):
            V = V[:-1]
        return make_cage(V, name=name)
    if ext not in MESH_EXTS:
        raise CageError(f"{p}: unknown cage format {ext!r}; use .txt or .obj (2D) or .obj/.off/.ply/.stl (3D)")
    if ext == ".obj":
        V, lines, faces = _parse_obj_2d(p)
        if not V:
            raise CageError(f"{p}: no vertices found")
        Va = np.asarray(V, dtype=np.float64)
        flat = Va.shape[1] < 3 or np.abs(Va[:, 2]).max() == 0
        is2d = dim == 2 or (dim is None and (lines or (flat and len(faces) == 1)))
        if is2d:
            loop = lines[0] if lines else (faces[0] if faces else None)
            if loop is None:
                raise CageError(f"{p}: a 2D cage OBJ needs one 'l' polyline or one 'f' face")
            if len(lines) + (0 if lines else len(faces)) != 1:
                raise CageError(f"{p}: a 2D cage OBJ must contain exactly one loop; found several")
            loop = np.asarray(loop, dtype=np.int64)
            loop = np.where(loop < 0, len(Va) + loop + 1, loop) - 1
            if len(loop) > 3 and loop[0] == loop[-1]:
                loop = loop[:-1]
            if loop.min() < 0 or loop.max() >= len(Va):
                raise CageError(f"{p}: polyline refers to missing vertices")
            if not flat:
                raise CageError(f"{p}: 2D cage vertices must have z = 0")
            if np.unique(loop).size != len(Va):
                used = np.unique(loop)
                Va = Va[used]
                remap = -np.ones(int(used.max()) + 1, np.int64)
                remap[used] = np.arange(used.size)
                loop = remap[loop]
            # vertices keep file order; the loop gives the connectivity
            return _polygon_from_loop(Va[:, :2], loop, name)
    mesh = read_mesh(p)
    if mesh.V.shape[1] == 2:
        raise CageError(f"{p}: this is a 2D triangle mesh, not a cage; give the polygon as an 'l' loop")
    return make_cage(mesh.V, mesh.F, name=name)


def _polygon_from_loop(V2: np.ndarray, loop: np.ndarray, name: str) -> Cage:
    """Polygon whose vertex i is V2[i] (file order) and whose boundary visits ``loop``."""
    from .cage import Cage, Normalization, _make_polygon

    ordered = _make_polygon(V2[loop], np.arange(len(loop)), name)  # validates in loop order
    # map edges back to file-order indices
    F = loop[ordered.F]
    return Cage(V=V2.copy(), F=np.ascontiguousarray(F), norm=Normalization.fit(V2))


def read_mesh(path) -> Mesh:
    """Read a triangle mesh (.obj/.off/.ply/.stl); 2D meshes (z = 0) come back with d = 2."""
    p = _need_file(path)
    if p.suffix.lower() not in MESH_EXTS:
        raise MeshError(f"{p}: unknown mesh format {p.suffix!r}; use .obj, .off, .ply or .stl")
    if p.suffix.lower() == ".obj":
        # parsed here: trimesh splits vertices that carry several texture coordinates, which
        # would change the vertex count and order of a cage
        Vl, _, faces = _parse_obj_2d(p)
        V = np.asarray(Vl, dtype=np.float64).reshape(-1, 3) if Vl else np.zeros((0, 3))
        tris = []
        for f in faces:
            f = [i - 1 if i > 0 else len(V) + i for i in f]
            tris.extend([f[0], f[k], f[k + 1]] for k in range(1, len(f) - 1))
        F = np.asarray(tris, dtype=np.int64).reshape(-1, 3)
        if len(F) and (F.min() < 0 or F.max() >= len(V)):
            raise MeshError(f"{p}: faces refer to missing vertices")
    else:
        import trimesh

        try:
            with open(os.devnull, "w") as devnull, contextlib.redirect_stderr(devnull):
                m = trimesh.load(str(p), process=False, force="mesh")
        except Exception as e:  # trimesh raises many kinds
            raise MeshError(f"{p}: cannot read mesh ({type(e).__name__}: {e})")
        if p.suffix.lower() == ".stl" and hasattr(m, "merge_vertices"):
            m.merge_vertices()  # STL stores three vertices per face; weld them
        V = np.asarray(getattr(m, "vertices", np.zeros((0, 3))), dtype=np.float64)
        F = np.asarray(getattr(m, "faces", np.zeros((0, 3))), dtype=np.int64)
    if len(V) == 0 or len(F) == 0:
        raise MeshError(f"{p}: no triangles found; a mesh needs vertices and triangle faces")
    if not np.isfinite(V).all():
        raise MeshError(f"{p}: vertex coordinates contain NaN or infinity")
    if np.abs(V[:, 2]).max() == 0:
        V = V[:, :2]
    return Mesh(V=np.ascontiguousarray(V), F=np.ascontiguousarray(F))


def read_points(path, dim: int) -> np.ndarray:
    """Read points (n, dim) from ``.npy`` or a whitespace text file."""
    p = _need_file(path)
    try:
        if p.suffix.lower() == ".npy":
            X = np.load(p, allow_pickle=False)
        elif p.suffix.lower() in MESH_EXTS:
            X = read_mesh(p).V
        else:
            X = np.loadtxt(p, ndmin=2, comments="#", delimiter=None)
    except (ValueError, OSError) as e:
        raise VBCError(f"{p}: cannot read points ({e}); use an (n, d) .npy file or 'x y [z]' lines")
    return check_points(X, dim, what=f"{p.name}")


@contextlib.contextmanager
def atomic_path(path):
    """Yield a temporary path beside ``path``; rename it into place only on success."""
    path = Path(path)
    if path.parent and not path.parent.exists():
        raise VBCError(f"{path.parent}: output directory does not exist; create it first")
    fd, tmp = tempfile.mkstemp(dir=path.parent or ".", prefix=f".{path.name}.", suffix=path.suffix)
    os.close(fd)
    try:
        yield Path(tmp)
        umask = os.umask(0)
        os.umask(umask)
        os.chmod(tmp, 0o666 & ~umask)  # mkstemp creates 0600; give the file normal permissions
        os.replace(tmp, path)
    except BaseException:
        with contextlib.suppress(FileNotFoundError):
            os.unlink(tmp)
        raise


def save_npy(path, A: np.ndarray) -> None:
    with atomic_path(path) as tmp:
        with open(tmp, "wb") as fh:
            np.save(fh, A)


def write_mesh(path, V: np.ndarray, F: np.ndarray, colors: np.ndarray | None = None) -> None:
    """Write a mesh (.obj/.off/.ply/.stl) atomically; 2D vertices get z = 0.

    ``colors`` (n, 3|4) in [0, 1] become vertex colors (PLY, and OBJ as ``v x y z r g b``).
    """
    import trimesh

    path = Path(path)
    if path.suffix.lower() not in MESH_EXTS:
        raise VBCError(f"{path}: unknown output format {path.suffix!r}; use .obj, .off, .ply or .stl")
    V = np.asarray(V, dtype=np.float64)
    if V.shape[1] == 2:
        V = np.concatenate([V, np.zeros((len(V), 1))], axis=1)
    kw = {}
    if colors is not None:
        c = np.clip(np.asarray(colors, dtype=np.float64), 0, 1)
        if c.shape[1] == 3:
            c = np.concatenate([c, np.ones((len(c), 1))], axis=1)
        kw["vertex_colors"] = (c * 255).round().astype(np.uint8)
    m = trimesh.Trimesh(vertices=V, faces=np.asarray(F), process=False, **kw)
    with atomic_path(path) as tmp:
        m.export(str(tmp), file_type=path.suffix.lower()[1:])
