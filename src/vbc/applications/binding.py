"""Binding an interior mesh to a cage: its vertices' coordinates, computed once, stored sparse.

A :class:`Binding` holds ``W`` (n_points x K, scipy CSR, float64) for the vertices of an interior
mesh, plus the rest cage. Deforming for any deformed cage ``V'`` (K x d) is then one sparse
matrix product ``W @ V'`` (milliseconds even for 50k vertices). Works for every coordinate method
(any :class:`vbc.coordinates.CoordinateFunction`), 2D and 3D.

Binding files are ``.npz`` holding only numeric arrays and one JSON metadata string (loaded with
``allow_pickle=False``), so loading one never runs code.
"""
from __future__ import annotations

import json
import zipfile
from dataclasses import dataclass, field
from pathlib import Path

import numba as nb
import numpy as np
import scipy.sparse as sp

from ..errors import ModelFileError, OutsideError, VBCError
from ..geometry.cage import Cage, Normalization, check_points

FORMAT = "vbc-binding"
FORMAT_VERSION = 1
PRUNE_TOL = 1e-12
# above this fraction of non-zeros, W @ V' runs faster on a dense copy than in CSR (8 bytes read
# per entry instead of 12 plus an indirection); measured in bench/bench_deform.py
DENSE_FRACTION = 0.6
OUTSIDE_HINT = "move them inside the cage, or bind with outside='allow' (--outside allow) to bind them anyway"
_ARRAYS = ("W_data", "W_indices", "W_indptr", "X", "cage_V", "cage_F", "meta")


@dataclass
class Binding:
    """Coordinates of a fixed point set (an interior mesh's vertices) w.r.t. a rest cage.

    Attributes
    ----------
    W : (n, K) scipy.sparse.csr_matrix, float64
        Coordinates of each bound point, one column per cage vertex in cage-file order. Entries with
        ``|w| <= prune_tol`` are dropped; negative weights (e.g. MVC in concave cages) are kept.
    X : (n, d) float64 numpy array
        The bound points (rest pose) in cage units.
    cage_V : (K, d) float64 numpy array
        Rest cage vertices.
    cage_F : (m, d) int64 numpy array
        Cage connectivity (2D: directed edges; 3D: triangles).
    method : str
        Name of the coordinate method that made the binding (``"mvc"``, ``"vbc"``, ...).
    meta : dict
        Extra metadata stored with the file (bind time, reproduction error, ...).
    """

    W: sp.csr_matrix
    X: np.ndarray
    cage_V: np.ndarray
    cage_F: np.ndarray
    method: str
    meta: dict = field(default_factory=dict)
    _dense: np.ndarray | None = field(default=None, init=False, repr=False, compare=False)

    def __post_init__(self):
        from ..geometry.cage import _index_array, vertex_array

        try:
            W = sp.csr_matrix(self.W, dtype=np.float64)
        except (TypeError, ValueError) as e:
            raise VBCError(f"binding W: not an (n, K) matrix of real numbers ({str(e)[:80]})") from None
        W.sum_duplicates()
        W.sort_indices()
        if not np.isfinite(W.data).all():
            raise VBCError("binding W has NaN or infinite weights")
        self.W = W
        self.X = np.ascontiguousarray(vertex_array(self.X, "binding points X"))
        self.cage_V = np.ascontiguousarray(vertex_array(self.cage_V, "binding cage vertices"))
        n, K = self.W.shape
        if self.X.shape[0] != n or self.cage_V.shape[0] != K or self.X.shape[1] != self.cage_V.shape[1]:
            raise VBCError(f"inconsistent binding: W {self.W.shape}, points {self.X.shape}, "
                           f"cage {self.cage_V.shape}")
        F = np.ascontiguousarray(_index_array(self.cage_F, "binding", "cage faces"))
        if F.ndim != 2 or F.shape[1] != self.dim or (F.size and (F.min() < 0 or F.max() >= K)):
            raise VBCError(f"binding cage faces: need an (m, {self.dim}) array of indices in 0..{K - 1} "
                           f"({'edges' if self.dim == 2 else 'triangles'}), got shape {F.shape}"
                           + (f", indices {F.min()}..{F.max()}" if F.ndim == 2 and F.size else ""))
        self.cage_F = F

    # ----------------------------------------------------------------- properties
    @property
    def dim(self) -> int:
        return self.cage_V.shape[1]

    @property
    def n_points(self) -> int:
        return self.W.shape[0]

    @property
    def n_cage(self) -> int:
        return self.W.shape[1]

    @property
    def density(self) -> float:
        """Fraction of non-zero entries of W."""
        n, K = self.W.shape
        return self.W.nnz / max(1, n * K)

    @property
    def cage(self) -> Cage:
        """The rest cage (already validated when the binding was made)."""
        return Cage(V=self.cage_V, F=self.cage_F, norm=Normalization.fit(self.cage_V))

    # ----------------------------------------------------------------- deformation
    def check_cage(self, V_cage) -> np.ndarray:
        """Validate a deformed cage (K, d): same vertex count and order, finite; return float64."""
        return self.cage.with_vertices(V_cage)

    def deform(self, V_cage, check: bool = True) -> np.ndarray:
        """Deformed positions of the bound points, ``W @ V_cage``.

        Parameters
        ----------
        V_cage : (K, d) array
            Deformed cage vertices, same count and order as the rest cage.
        check : bool
            Validate ``V_cage`` (finite; merged duplicate vertices moved together). Skip only in
            tight loops over cages already checked; its shape (K, d) is checked either way.

        Returns
        -------
        (n, d) float64 numpy array
        """
        V = self.check_cage(V_cage) if check else np.asarray(V_cage, dtype=np.float64)
        V = np.ascontiguousarray(V, dtype=np.float64)
        if V.shape != (self.n_cage, self.dim):  # the kernels index V by W's columns
            raise VBCError(f"deformed cage: shape {V.shape}, the binding's cage is ({self.n_cage}, {self.dim})")
        out = np.empty((self.n_points, V.shape[1]))
        if self.density > DENSE_FRACTION:
            if self._dense is None:
                self._dense = np.ascontiguousarray(self.W.toarray())
            return _dense_matmul(self._dense, V, out)
        return _csr_matmul(self.W.data, self.W.indices, self.W.indptr, V, out)

    def interpolate(self, values) -> np.ndarray:
        """Carry per-cage-vertex values (K, c) or (K,) to the bound points: ``W @ values``."""
        from .interpolate import check_values

        return self.W @ check_values(values, self.n_cage)

    # ----------------------------------------------------------------- I/O
    def save(self, path) -> None:
        """Write the binding to ``path`` (.npz) atomically."""
        from .. import __version__
        from ..geometry.io import atomic_path

        path = Path(path)
        if path.suffix.lower() != ".npz":
            raise VBCError(f"{path}: a binding file is .npz; give a path ending in .npz")
        meta = {"format": FORMAT, "version": FORMAT_VERSION, "vbc_version": __version__,
                "method": self.method, "dim": self.dim, "n_points": self.n_points,
                "n_cage": self.n_cage, "nnz": int(self.W.nnz), **self.meta}
        with atomic_path(path) as tmp:
            with open(tmp, "wb") as fh:
                np.savez_compressed(
                    fh, W_data=self.W.data, W_indices=self.W.indices.astype(np.int64),
                    W_indptr=self.W.indptr.astype(np.int64), X=self.X, cage_V=self.cage_V,
                    cage_F=self.cage_F, meta=np.array(json.dumps(meta)))

    @staticmethod
    def load(path) -> "Binding":
        """Read a binding written by :meth:`save`; refuse corrupt, foreign or newer files."""
        from ..geometry.io import need_file

        p = need_file(path)
        with open(p, "rb") as fh:  # np.load gives a bare array for a .npy file, not an archive
            if fh.read(6) == b"\x93NUMPY":
                raise ModelFileError(f"{p}: not a vbc binding file (a .npy array); make one with 'vbc bind'")
        try:
            with np.load(p, allow_pickle=False) as z:
                missing = [k for k in _ARRAYS if k not in z.files]
                if "meta" in missing:
                    raise ModelFileError(f"{p}: not a vbc binding file (no metadata); make one with 'vbc bind'")
                meta = json.loads(str(z["meta"][()]))
                if not isinstance(meta, dict) or meta.get("format") != FORMAT:
                    fmt = meta.get("format") if isinstance(meta, dict) else None
                    raise ModelFileError(f"{p}: not a vbc binding file (format {fmt!r}); make one with 'vbc bind'")
                ver = meta.get("version")
                if not isinstance(ver, int) or ver > FORMAT_VERSION:
                    raise ModelFileError(
                        f"{p}: binding format version {ver} is newer than this vbc reads "
                        f"({FORMAT_VERSION}); upgrade vbc or bind again")
                if missing:
                    raise ModelFileError(f"{p}: corrupt binding file (missing {', '.join(missing)}); bind again")
                arrs = {k: z[k] for k in _ARRAYS if k != "meta"}
        except ModelFileError:
            raise
        except (OSError, ValueError, zipfile.BadZipFile, EOFError, KeyError, json.JSONDecodeError,
                RecursionError) as e:
            raise ModelFileError(f"{p}: corrupt or unreadable binding file ({type(e).__name__}); bind again")
        try:
            n, K = int(meta["n_points"]), int(meta["n_cage"])
            W = sp.csr_matrix((arrs["W_data"], arrs["W_indices"], arrs["W_indptr"]), shape=(n, K))
            W.check_format(full_check=True)
            extra = {k: v for k, v in meta.items()
                     if k not in ("format", "version", "vbc_version", "method", "dim", "n_points",
                                  "n_cage", "nnz")}
            b = Binding(W=W, X=arrs["X"], cage_V=arrs["cage_V"], cage_F=arrs["cage_F"],
                        method=str(meta.get("method", "unknown")), meta=extra)
        except (KeyError, ValueError, TypeError) as e:
            raise ModelFileError(f"{p}: corrupt binding file ({e}); bind again")
        if not np.isfinite(b.W.data).all():
            raise ModelFileError(f"{p}: corrupt binding file (non-finite weights); bind again")
        X, CV, CF = np.asarray(b.X), np.asarray(b.cage_V), np.asarray(b.cage_F)
        d = CV.shape[1] if CV.ndim == 2 else 0
        if d not in (2, 3) or X.ndim != 2 or X.shape != (b.W.shape[0], d) or CV.shape[0] != b.W.shape[1] \
                or not (np.isfinite(X).all() and np.isfinite(CV).all()) or CF.ndim != 2 \
                or (CF.size and (CF.min() < 0 or CF.max() >= CV.shape[0])):
            raise ModelFileError(f"{p}: corrupt binding file (points, cage or faces inconsistent); bind again")
        return b


# Single-threaded numba kernels for W @ V with d = 2 or 3 columns. BLAS (OpenBLAS) spends far
# longer waking its threads than computing this thin product on small machines, and scipy's CSR
# product is slower too; serial loops reading W once are memory-bound and predictable.
@nb.njit(cache=True, boundscheck=False)
def _csr_matmul(data, indices, indptr, V, out):
    d = V.shape[1]
    for i in range(indptr.shape[0] - 1):
        s0 = 0.0
        s1 = 0.0
        s2 = 0.0
        for p in range(indptr[i], indptr[i + 1]):
            w = data[p]
            j = indices[p]
            s0 += w * V[j, 0]
            s1 += w * V[j, 1]
            if d == 3:
                s2 += w * V[j, 2]
        out[i, 0] = s0
        out[i, 1] = s1
        if d == 3:
            out[i, 2] = s2
    return out


@nb.njit(cache=True, boundscheck=False)
def _dense_matmul(W, V, out):
    d = V.shape[1]
    for i in range(W.shape[0]):
        s0 = 0.0
        s1 = 0.0
        s2 = 0.0
        for j in range(W.shape[1]):
            w = W[i, j]
            s0 += w * V[j, 0]
            s1 += w * V[j, 1]
            if d == 3:
                s2 += w * V[j, 2]
        out[i, 0] = s0
        out[i, 1] = s1
        if d == 3:
            out[i, 2] = s2
    return out


def is_binding_file(path) -> bool:
    """True if ``path`` is an .npz carrying vbc binding metadata (cheap: reads only the metadata)."""
    p = Path(path)
    if not p.is_file() or not zipfile.is_zipfile(p):
        return False
    try:
        with np.load(p, allow_pickle=False) as z:
            if "meta" not in z.files:
                return False
            meta = json.loads(str(z["meta"][()]))
        return isinstance(meta, dict) and meta.get("format") == FORMAT
    except Exception:  # any unreadable file is simply "not a binding"
        return False


def bind(coords, X, outside: str = "error", tol: float = 1e-6, prune_tol: float = PRUNE_TOL,
         batch_size: int = 20000, progress=None) -> Binding:
    """Evaluate ``coords`` at the points X once and keep the result as a sparse :class:`Binding`.

    Parameters
    ----------
    coords : CoordinateFunction
        Any coordinate method (VBC model, MVC, harmonic, LBC, ...).
    X : (n, d) array
        Points to bind, e.g. the vertices of an interior mesh, in cage units.
    outside : {"error", "allow"}
        ``"error"`` raises :class:`vbc.errors.OutsideError` if a point lies outside the cage
        (farther than ``tol`` in the unit frame); ``"allow"`` skips the check (methods that
        extrapolate, e.g. MVC, then still give finite weights).
    prune_tol : float
        Weights with ``|w| <= prune_tol`` are dropped from the sparse matrix.
    batch_size : int
        Points evaluated per call of ``coords`` (bounds memory).
    progress : callable, optional
        ``progress(k)`` is called with the number of points done after each batch.

    Returns
    -------
    Binding
    """
    import time

    from ..training.config import check_int

    if not callable(coords) or not isinstance(getattr(coords, "cage", None), Cage):
        raise VBCError(f"bind needs a coordinate method (a model from vbc.load_model or registry.build_method), "
                       f"got {type(coords).__name__}")
    check_int("batch_size", batch_size, 1, flag="the batch_size argument")
    if not (isinstance(prune_tol, (int, float)) and 0 <= prune_tol <= 1e-3):
        raise VBCError(f"prune_tol must be a number in [0, 1e-3] (weights this small are dropped), got {prune_tol!r}")
    cage = coords.cage
    X = check_points(X, cage.dim, what="mesh vertices")
    if outside == "error":
        cage.require_inside(X, tol, hint=OUTSIDE_HINT)
    elif outside != "allow":
        raise VBCError(f"outside={outside!r}: use 'error' or 'allow'")
    t0 = time.perf_counter()
    blocks = []
    for s in range(0, len(X), batch_size):
        try:
            Wb = np.asarray(coords(X[s:s + batch_size]), dtype=np.float64)
        except OutsideError as e:  # the method names indices within this batch: name them in X
            if s == 0 or e.indices is None:
                raise
            raise e.shifted(s, min(len(X), s + batch_size)) from None
        if Wb.shape != (min(batch_size, len(X) - s), cage.n_vertices):
            raise VBCError(f"coordinate method {getattr(coords, 'name', coords)!r} returned shape "
                           f"{Wb.shape}; expected ({min(batch_size, len(X) - s)}, {cage.n_vertices})")
        bad = ~np.isfinite(Wb).all(1)
        if bad.any():
            idx = np.flatnonzero(bad)[:10] + s
            raise VBCError(f"coordinates are NaN/infinite at {int(bad.sum())} points (indices "
                           f"{', '.join(map(str, idx))}); are they outside the cage?")
        Wb[np.abs(Wb) <= prune_tol] = 0.0
        blocks.append(sp.csr_matrix(Wb))
        if progress is not None:
            progress(len(Wb))
    W = sp.vstack(blocks, format="csr") if blocks else sp.csr_matrix((0, cage.n_vertices))
    seconds = time.perf_counter() - t0
    scale = float(np.ptp(cage.V, axis=0).max())
    rep = float(np.abs(W @ cage.V - X).max() / scale) if len(X) else 0.0
    meta = {"bind_seconds": seconds, "prune_tol": prune_tol,
            "reproduction_error": rep,  # max |W V - X| / cage extent
            "partition_error": float(np.abs(np.asarray(W.sum(1)).ravel() - 1).max()) if len(X) else 0.0}
    return Binding(W=W, X=X, cage_V=cage.V, cage_F=cage.F, method=str(getattr(coords, "name", "custom")),
                   meta=meta)
