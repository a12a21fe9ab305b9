"""The cage: a simple polygon (2D) or a closed, outward-oriented triangle mesh (3D).

A :class:`Cage` keeps its vertices in the user's units and in the order they were read (the
column order of every coordinate array ``W``), plus the normalization into the unit square/cube
(paper §7.1) in which all hyperparameters are expressed.
"""
from __future__ import annotations

from dataclasses import dataclass, field, replace
from functools import cached_property

import numpy as np

from ..errors import CageError, OutsideError, VBCError
from . import predicates as pr


@dataclass(frozen=True)
class Normalization:
    """Affine map ``x_unit = (x - offset) * scale`` into the unit box, aspect ratio kept."""

    offset: np.ndarray  # (d,)
    scale: float

    def to_unit(self, X: np.ndarray) -> np.ndarray:
        return (np.asarray(X, dtype=np.float64) - self.offset) * self.scale

    def from_unit(self, X: np.ndarray) -> np.ndarray:
        return np.asarray(X, dtype=np.float64) / self.scale + self.offset

    @staticmethod
    def fit(V: np.ndarray) -> "Normalization":
        lo, hi = V.min(0), V.max(0)
        ext = float((hi - lo).max())
        return Normalization(offset=lo.copy(), scale=1.0 / ext)


@dataclass(frozen=True)
class Cage:
    """A validated cage.

    Attributes
    ----------
    V : (K, d) float64 numpy array
        Cage vertices in user units, in file order.
    F : (m, d) int64 numpy array
        2D: directed boundary edges, counter-clockwise around material. 3D: triangles, outward
        normals (for a point cloud, its convex hull).
    """

    V: np.ndarray
    F: np.ndarray
    norm: Normalization = field(repr=False)
    domain: str = "closed-mesh"
    """3D: 'closed-mesh' (clean closed manifold), 'winding' (an open, non-manifold or otherwise
    unclean mesh: the domain is where the generalized winding number is >= 1/2), 'hull' (a
    point cloud: F is its convex hull) or 'mesh' (the inside of another mesh, ``domain_V`` /
    ``domain_F``; F is then only what the cage looks like). 2D cages are 'polygon' (see
    :func:`domain_summary`)."""
    domain_V: np.ndarray | None = field(default=None, repr=False)
    """'mesh' domain: (n, 3) float64 vertices of the domain mesh, user units."""
    domain_F: np.ndarray | None = field(default=None, repr=False)
    """'mesh' domain: (f, 3) int64 triangles of the domain mesh (outward where it is orientable)."""
    domain_clean: bool = True
    """'mesh' domain: the domain mesh is a clean closed manifold (else its inside is where its
    winding number is >= 1/2, and simplices are checked as on a 'winding' cage)."""

    @property
    def winding_domain(self) -> bool:
        """The domain is bounded by an unclean mesh: a simplex can leave it through an opening
        without crossing a face, so kept simplices also pass the lattice test."""
        return self.domain == "winding" or (self.domain == "mesh" and not self.domain_clean)

    @property
    def dim(self) -> int:
        return self.V.shape[1]

    # ----------------------------------------------------------------- duplicate vertices
    @cached_property
    def copies(self) -> np.ndarray:
        """(K,) int64: for each vertex, the first vertex of the file at exactly the same position
        (itself for a vertex without duplicates). Exact duplicates (unmerged exports) are merged
        for every computation: ``F`` refers to first copies only, and every method gives a merged
        vertex's whole weight to its first copy and 0 to the others (:meth:`lagrange_matrix`)."""
        return exact_copies(self.V)

    @property
    def n_merged(self) -> int:
        """Number of vertices merged into an earlier exact copy."""
        return int((self.copies != np.arange(self.n_vertices)).sum())

    @property
    def distinct(self) -> np.ndarray:
        """(k,) increasing indices of the first copies: the vertices computations run on."""
        return np.flatnonzero(self.copies == np.arange(self.n_vertices))

    def merged(self) -> tuple["Cage", np.ndarray]:
        """The cage of distinct vertices and ``keep`` (k,), its vertices' file indices.

        ``keep`` is increasing, so a method computed on the merged cage gives this cage's
        coordinates as ``W[:, keep] = W_merged`` (other columns 0, see :meth:`expand`)."""
        keep = self.distinct
        if keep.size == self.n_vertices:
            return self, keep
        new = -np.ones(self.n_vertices, np.int64)
        new[keep] = np.arange(keep.size)
        return replace(self, V=self.V[keep].copy(), F=np.ascontiguousarray(new[self.F])), keep

    def expand(self, W_merged: np.ndarray) -> np.ndarray:
        """(n, K) coordinates from (n, k) coordinates of :meth:`merged`'s cage (copies get 0)."""
        W_merged = np.asarray(W_merged)
        if W_merged.shape[1] == self.n_vertices:
            return W_merged
        W = np.zeros((W_merged.shape[0], self.n_vertices), dtype=W_merged.dtype)
        W[:, self.distinct] = W_merged
        return W

    def lagrange_matrix(self) -> np.ndarray:
        """(K, K) the coordinates every method gives at the cage vertices: row j is e_c with c
        the first copy of j (the identity for a cage without duplicates)."""
        return np.eye(self.n_vertices)[self.copies]

    @property
    def n_vertices(self) -> int:
        return self.V.shape[0]

    @property
    def Vn(self) -> np.ndarray:
        """(K, d) vertices in the unit box."""
        return self.norm.to_unit(self.V)

    @property
    def boundary(self) -> tuple[np.ndarray, np.ndarray]:
        """(Vb (n, d), Fb (f, d)): the domain boundary in user units: the cage itself, or the
        domain mesh."""
        if self.domain == "mesh":
            return self.domain_V, self.domain_F
        return self.V, self.F

    @property
    def boundary_unit(self) -> tuple[np.ndarray, np.ndarray]:
        """:attr:`boundary` in the unit frame: what simplices must not cross and what winding
        numbers are taken against."""
        Vb, Fb = self.boundary
        return self.norm.to_unit(Vb), Fb

    # ----------------------------------------------------------------- queries (unit frame)
    def winding_number_unit(self, Xn: np.ndarray) -> np.ndarray:
        """(n,) winding numbers of points given in the unit frame (3D: exact within 1/4 of 1/2,
        libigl's fast approximation elsewhere when installed, see
        :func:`~vbc.geometry.predicates.inside_winding_3d`)."""
        Xn = np.ascontiguousarray(Xn, dtype=np.float64)
        if self.dim == 2:
            return pr.winding_number_2d(Xn, self.Vn, self.F)
        return pr.inside_winding_3d(Xn, *self.boundary_unit)  # exact near 1/2, fast elsewhere

    def boundary_distance_unit(self, Xn: np.ndarray) -> np.ndarray:
        """(n,) distance to the cage boundary, unit frame."""
        Xn = np.ascontiguousarray(Xn, dtype=np.float64)
        if self.dim == 2:
            return pr.boundary_distance_2d(Xn, self.Vn, self.F)
        return pr.boundary_distance_3d(Xn, *self.boundary_unit)

    def closest_boundary_unit(self, Xn: np.ndarray, within: float) -> tuple[np.ndarray, np.ndarray]:
        """(Y (n, d), dist (n,)): the closest boundary point of each point in the unit frame, for
        points within ``within`` of the boundary; elsewhere Y = X and dist = inf. Meant for few
        points near the boundary: each is tested against every edge / face's bounding box."""
        Xn = np.ascontiguousarray(Xn, dtype=np.float64).reshape(-1, self.dim)
        Vb, Fb = self.boundary_unit
        Y, dist = Xn.copy(), np.full(len(Xn), np.inf)
        if len(Fb) == 0:
            return Y, dist
        C = Vb[Fb]  # (m, d or 3, d)
        lo, hi = C.min(axis=1) - within, C.max(axis=1) + within
        for i, x in enumerate(Xn):
            f = np.flatnonzero(((lo <= x) & (x <= hi)).all(axis=1))
            if not len(f):
                continue
            P = np.broadcast_to(x, (len(f), self.dim))
            if self.dim == 2:
                a, b = C[f, 0], C[f, 1]
                ab = b - a
                t = np.clip(np.einsum("ij,ij->i", P - a, ab) / np.maximum(np.einsum("ij,ij->i", ab, ab), 1e-300),
                            0.0, 1.0)
                Q = a + t[:, None] * ab
            else:
                Q = _point_triangle_closest(P, C[f, 0], C[f, 1], C[f, 2])
            d = np.linalg.norm(Q - x, axis=1)
            k = int(np.argmin(d))
            if d[k] <= within:
                Y[i], dist[i] = Q[k], d[k]
        return Y, dist

    def contains_unit(self, Xn: np.ndarray, tol: float = 1e-7) -> np.ndarray:
        """(n,) bool: inside or on the boundary (within ``tol``), points in the unit frame."""
        Xn = np.ascontiguousarray(Xn, dtype=np.float64)
        inside = self.winding_number_unit(Xn) > 0.5
        near = ~inside
        if near.any():
            inside[near] = self.boundary_distance_unit(Xn[near]) <= tol
        return inside

    def contains(self, X: np.ndarray, tol: float = 1e-7) -> np.ndarray:
        """(n,) bool: points X (n, d) in user units inside or on the cage (tol in unit frame)."""
        return self.contains_unit(self.norm.to_unit(check_points(X, self.dim)), tol)

    def require_inside(self, X: np.ndarray, tol: float = 1e-7,
                       hint: str = "move them inside the cage") -> np.ndarray:
        """Raise :class:`OutsideError` naming the points outside (message ending in ``hint``, how
        to fix it); return the inside mask."""
        inside = self.contains(X, tol)
        if not inside.all():
            bad = np.flatnonzero(~inside)
            shown = ", ".join(map(str, bad[:10])) + (", ..." if bad.size > 10 else "")
            raise OutsideError(
                f"{bad.size} of {len(inside)} points lie outside the cage (indices {shown}); {hint}", bad)
        return inside

    def volume(self) -> float:
        """Area (2D) / volume (3D) of the domain in user units (an unclean boundary: the share of
        seeded box samples of winding number >= 1/2, :meth:`_winding_volume`)."""
        if self.dim == 2:
            a, b = self.V[self.F[:, 0]], self.V[self.F[:, 1]]
            return 0.5 * float(np.sum(a[:, 0] * b[:, 1] - a[:, 1] * b[:, 0]))
        if self.winding_domain:
            return self._winding_volume
        V, F = self.boundary
        a, b, c = (V[F[:, i]] for i in range(3))
        return float(np.einsum("ij,ij->i", a, np.cross(b, c)).sum() / 6.0)

    @cached_property
    def _winding_volume(self) -> float:
        """Volume (user units) of a winding-number domain, from EMPTY_DOMAIN_SAMPLES seeded samples
        of the faces' box (a relative error of about 1% where the domain fills half its box). The
        signed volume an open or unclean boundary's faces enclose depends on where the cage sits
        (an open cube moved by two sizes gave 0), and it scales the sampling and the energies."""
        V, F = self.boundary
        return _winding_volume_unit(self.norm.to_unit(V), F) / self.norm.scale ** 3

    def edges(self) -> np.ndarray:
        """(e, 2) unique undirected boundary edges."""
        if self.dim == 2:
            return np.sort(self.F, axis=1)
        return triangle_edges(self.F)

    def with_vertices(self, V_new: np.ndarray) -> np.ndarray:
        """Check that ``V_new`` (K, d) is a pose of this cage: same vertex count, the cage's
        dimension (2D also takes (K, 3) with z = 0), finite. A pose may self-intersect.
        Returns (K, d) float64."""
        V_new = np.asarray(V_new)
        if V_new.dtype.kind not in "iuf":
            raise CageError(f"deformed cage has dtype {V_new.dtype}; give real numbers")
        V_new = V_new.astype(np.float64, copy=False)
        if self.dim == 2 and V_new.ndim == 2 and V_new.shape[1] == 3:
            if np.abs(V_new[:, 2]).max(initial=0) > 0:
                raise CageError("deformed cage has non-zero z but the rest cage is 2D")
            V_new = V_new[:, :2]
        if V_new.ndim != 2 or V_new.shape[1] != self.dim:
            raise CageError(f"deformed cage has shape {V_new.shape}; expected ({self.n_vertices}, {self.dim}) "
                            f"for this {self.dim}D cage")
        if V_new.shape[0] != self.n_vertices:
            raise CageError(
                f"deformed cage has {V_new.shape[0]} vertices but the rest cage has {self.n_vertices}; "
                "use a deformation of the same cage (same vertex count and order)")
        if not np.isfinite(V_new).all():
            raise CageError("deformed cage has NaN or infinite coordinates")
        if (why := scale_problem(V_new, extent=False)) is not None:
            raise CageError(f"deformed cage: {why}")
        if self.n_merged:
            c = self.copies
            apart = np.abs(V_new - V_new[c]).max(1) * self.norm.scale > COPY_TOL
            if apart.any():
                j = int(np.flatnonzero(apart)[0])
                raise CageError(
                    f"deformed cage moves vertices {int(c[j])} and {j} apart, but they are copies of one "
                    f"rest-cage vertex ({int(apart.sum())} such copies); move copies together "
                    "or merge them in the cage")
        return V_new


COPY_TOL = 1e-9
"""Copies of a merged vertex in a deformed cage may differ by this much (unit frame of the rest
cage) and still count as moved together (text files round both the same way in practice)."""


def exact_copies(V: np.ndarray) -> np.ndarray:
    """(K,) index of the first row of V (K, d) exactly equal to each row (-0.0 equals 0.0)."""
    V = np.asarray(V, dtype=np.float64)
    if len(V) == 0:
        return np.zeros(0, np.int64)
    _, first, inv = np.unique(V + 0.0, axis=0, return_index=True, return_inverse=True)
    return first[inv.ravel()].astype(np.int64)


def _merge_note(n: int) -> str:
    return (f"{n} duplicate vertices merged (each merged vertex's weight goes to its first copy "
            "in the file, 0 to the others)")


COORD_MAX = 1e30
"""Largest coordinate magnitude accepted anywhere (float32 outputs and the squared distances of
the kernels stay finite below it); a cage's extent must also be at least 1 / COORD_MAX."""


def scale_problem(V: np.ndarray, extent: bool = True) -> str | None:
    """Why the finite coordinates ``V`` (n, d) are out of the computable range (None: they are not):
    a magnitude above :data:`COORD_MAX`, or, with ``extent``, a bounding box below 1 / COORD_MAX."""
    big = float(np.abs(V).max(initial=0.0))
    if big > COORD_MAX:
        return f"coordinates up to {big:.3g} exceed {COORD_MAX:g}; rescale them (e.g. to other units)"
    if extent and len(V):
        ext = float((V.max(0) - V.min(0)).max())
        if ext < 1 / COORD_MAX:
            return f"the bounding box spans only {ext:.3g}; rescale the coordinates (e.g. to other units)"
    return None


def check_cage_coordinates(V: np.ndarray, name: str, what: str = "vertex coordinates") -> None:
    """Raise :class:`CageError` unless a cage's coordinates V (K, d) are finite and in the
    computable range (:func:`scale_problem`)."""
    if not np.isfinite(V).all():
        raise CageError(f"{name}: {what} contain NaN or infinity")
    if (why := scale_problem(V)) is not None:
        raise CageError(f"{name}: {why}")


def check_points(X, dim: int, what: str = "points") -> np.ndarray:
    """Validate an (n, dim) finite real array -> float64; accept (n, 3) with z = 0 for 2D.

    Refuses complex, object, structured and boolean arrays (instead of truncating or guessing)."""
    try:
        X = np.asarray(_plain(X))
    except ValueError:  # ragged lists
        raise VBCError(f"{what} are not a rectangular array of numbers; give an (n, {dim}) array")
    except TypeError as e:  # a torch dtype numpy lacks (bfloat16)
        raise VBCError(f"{what}: {str(e).splitlines()[0]}; give float32 or float64 values")
    if X.dtype.kind not in "iuf":
        hint = " (a Mesh: pass mesh.V)" if X.dtype == object and X.ndim == 0 and hasattr(X.item(), "V") else ""
        raise VBCError(f"{what} have dtype {X.dtype}{hint}; give an (n, {dim}) array of real numbers")
    X = X.astype(np.float64, copy=False)
    if X.ndim == 1 and X.shape[0] == dim:
        X = X[None]
    if X.ndim != 2:
        raise VBCError(f"{what} must be an (n, {dim}) array, got shape {X.shape}")
    if dim == 2 and X.shape[1] == 3:
        if np.abs(X[:, 2]).max(initial=0) > 0:
            raise VBCError(f"{what} have non-zero z but the cage is 2D; pass (n, 2) points")
        X = X[:, :2]
    if X.shape[1] != dim:
        raise VBCError(f"{what} have {X.shape[1]} coordinates but the cage is {dim}D")
    if not np.isfinite(X).all():
        raise VBCError(f"{what} contain NaN or infinite values; remove them")
    if (why := scale_problem(X, extent=False)) is not None:
        raise VBCError(f"{what}: {why}")
    return X


# ---------------------------------------------------------------------- construction
def make_cage(V, F=None, name: str = "cage", strict: bool = False) -> Cage:
    """Validate and build a cage.

    Parameters
    ----------
    V : (K, d) array
        Vertices. 2D: polygon vertices in loop order (F may be None). 3D: mesh vertices.
    F : (m, 3) int array, optional
        3D triangles (required in 3D). 2D: an optional (K,) int array, the vertex indices in
        boundary order (each once); the vertices, and so the columns of every W, keep V's order.
    """
    if not isinstance(strict, (bool, np.bool_)):
        raise CageError(f"{name}: strict must be True or False, got {strict!r}")
    V = real_array(V, f"{name}: the vertices", CageError)
    if V.ndim != 2 or V.shape[1] not in (2, 3) or V.shape[0] < 3:
        raise CageError(f"{name}: expected a (K, 2) or (K, 3) vertex array with K >= 3, got {V.shape}")
    check_cage_coordinates(V, name)
    F = None if F is None else _index_array(F, name, "faces")  # a ragged list: one line, not numpy's error
    if F is None or F.ndim == 1:
        loop = np.arange(V.shape[0]) if F is None else F
        if V.shape[1] == 3:
            if np.abs(V[:, 2]).max() > 0:  # z would be dropped: refuse rather than flatten
                raise CageError(f"{name}: a 3D cage needs (m, 3) faces; a 2D cage (a loop) needs z = 0")
            V = V[:, :2]
        return _make_polygon(V, loop, name, strict)
    if V.shape[1] == 2:
        raise CageError(f"{name}: a 2D cage is a polygon loop, not a face list")
    return _make_polyhedron(V, F, name, strict)


def _plain(A):
    """A torch tensor (one that requires grad too, which numpy refuses) as a numpy array; else ``A``."""
    if hasattr(A, "detach") and hasattr(A, "cpu"):
        return A.detach().cpu().numpy()
    return A


def real_array(A, what: str, error=VBCError) -> np.ndarray:
    """``A`` as a float64 array, refusing ragged lists and bool, complex, object and string data
    (not guessed) with ``error`` naming ``what``; a torch tensor is read as its values."""
    try:
        A = np.asarray(_plain(A))
    except ValueError:  # ragged lists
        raise error(f"{what} are not a rectangular array of numbers")
    if A.dtype.kind not in "iuf":
        raise error(f"{what} have dtype {A.dtype}; give real numbers")
    return A.astype(np.float64, copy=False)


def vertex_array(A, what: str) -> np.ndarray:
    """``A`` as a finite (n, 2) or (n, 3) float64 array (:func:`real_array`), else a VBCError
    naming ``what``."""
    A = real_array(A, what)
    if A.ndim != 2 or A.shape[1] not in (2, 3):
        raise VBCError(f"{what}: need a finite (n, 2) or (n, 3) array, got shape {A.shape}")
    if not np.isfinite(A).all():
        raise VBCError(f"{what}: need a finite (n, 2) or (n, 3) array, got shape {A.shape} with NaN or inf")
    return A


def _index_array(F, name: str, what: str) -> np.ndarray:
    """``F`` as an int64 array of whole numbers (floats that are whole are accepted)."""
    try:
        A = np.asarray(F)
    except ValueError:
        raise CageError(f"{name}: {what} are not a rectangular array of vertex indices")
    if A.dtype.kind == "f" and A.size and np.isfinite(A).all() and (A == np.round(A)).all():
        A = A.astype(np.int64)
    if A.size and A.dtype.kind not in "iu":
        raise CageError(f"{name}: {what} must be integer vertex indices, got dtype {A.dtype}")
    if A.size and A.dtype.kind == "u" and A.max() > np.iinfo(np.int64).max:  # would wrap to negative
        raise CageError(f"{name}: {what} refer to vertex {A.max()}, past any array's length")
    return A.astype(np.int64, copy=False)


def check_triangles(F, n: int, what: str = "faces", sizes: tuple[int, ...] = (3,), error=VBCError,
                    of: str = "the mesh") -> np.ndarray:
    """(m, 3) int64 triangles of a mesh with n vertices, else ``error`` (a :class:`VBCError`) saying
    what is wrong (shape, non-integer indices, an index outside 0..n-1, no faces). ``sizes=(3, 4)``
    also takes (m, 4) tetrahedra; ``of`` names what has the vertices, for the message."""
    A = _index_array(F, what, "the faces")
    if A.ndim != 2 or A.shape[1] not in sizes or len(A) == 0:
        kinds = " or ".join({3: "triangles, an (m, 3) array", 4: "tetrahedra, an (m, 4) array"}[k] for k in sizes)
        raise error(f"{what}: needs {kinds} with m >= 1, got shape {A.shape}")
    if A.min() < 0 or A.max() >= n:
        bad = A.min() if A.min() < 0 else A.max()
        raise error(f"{what}: a face refers to vertex {bad}, but {of} has {n} vertices (0..{n - 1})")
    return A


def _make_polygon(V: np.ndarray, loop: np.ndarray, name: str, strict: bool = False) -> Cage:
    """One polygon whose boundary visits the vertices in the order ``loop`` (vertex indices); the
    vertices keep their order in ``V``."""
    K = V.shape[0]
    if loop.size != K or not np.array_equal(np.sort(loop), np.arange(K)):
        raise CageError(f"{name}: the polygon loop must list each of the {K} vertices (0..{K - 1}) exactly once")
    return make_polygons(V, [loop], name, strict)


def make_polygons(V, loops, name: str = "cage", strict: bool = False) -> Cage:
    """Validate and build a 2D cage of one or more closed loops: outer boundaries, holes, islands.

    Parameters
    ----------
    V : (K, 2) array
        Vertices, in file order (the column order of every W).
    loops : list of (k_i,) int arrays
        Each loop's vertex indices in boundary order, any orientation; every vertex on exactly
        one loop.

    Nesting decides the roles: a loop inside an even number of others bounds material from
    outside (its edges are oriented counter-clockwise), one inside an odd number bounds a hole
    (clockwise), so the winding number is 1 in the domain and 0 in holes and outside. ``F`` of
    the cage holds every loop's directed edges. ``strict`` accepts one loop only.
    """
    V = real_array(V, f"{name}: the vertices", CageError)
    if V.ndim != 2 or V.shape[1] != 2 or V.shape[0] < 3:
        raise CageError(f"{name}: expected a (K, 2) vertex array with K >= 3, got {V.shape}")
    check_cage_coordinates(V, name)
    K = V.shape[0]
    if isinstance(loops, (str, bytes)) or not hasattr(loops, "__iter__"):
        raise CageError(f"{name}: loops must be a list of (k,) vertex-index arrays, got {type(loops).__name__}")
    loops = [_index_array(lp, name, "a loop's indices") for lp in loops]
    if not loops:
        raise CageError(f"{name}: no loop given; a 2D cage needs at least one loop of 3 or more vertices")
    if any(lp.ndim != 1 for lp in loops):
        raise CageError(f"{name}: each loop must be a 1-D array of vertex indices")
    if strict and len(loops) > 1:
        raise CageError(f"{name}: {len(loops)} loops (holes or islands) (--strict); give one simple polygon")
    if any(lp.size == 0 for lp in loops):
        raise CageError(f"{name}: an empty loop; a loop needs at least 3 vertices")
    allv = np.concatenate(loops)
    if allv.min() < 0 or allv.max() >= K:
        raise CageError(f"{name}: a loop refers to missing vertices")
    norm, Vn, copies, merged = _normalize_and_merge(V, name, strict)
    if merged:  # loops through first copies; a zero-length edge between two copies disappears
        loops = [_drop_repeats(copies[lp]) for lp in loops]
        allv = np.concatenate(loops)
    for i, lp in enumerate(loops):
        if lp.size < 3:
            raise CageError(f"{name}: loop {i + 1} has {lp.size} distinct vertices; a loop needs at least 3")
    if allv.size != np.unique(allv).size:
        raise CageError(f"{name}: a vertex is used twice by the loops (loops that touch, or a loop pinched at a "
                        "vertex); each vertex lies on one loop, once: move one copy slightly or split the cage")
    keep = np.flatnonzero(copies == np.arange(K))
    if allv.size != keep.size:
        raise CageError(f"{name}: {keep.size - allv.size} vertices lie on no loop; remove them or add them to a loop")
    _require_distinct(Vn, name, "vertices", "remove the duplicate", keep)
    edges = [np.stack([lp, np.roll(lp, -1)], axis=1) for lp in loops]
    if not _polygon_is_simple(Vn, np.concatenate(edges)):
        what = "the polygon intersects itself" if len(loops) == 1 else \
            "the loops intersect themselves or each other"
        raise CageError(f"{name}: {what}; fix the cage so that an edge meets others only at its own two "
                        "end vertices (a vertex on another edge, or loops that touch, count as crossings)")
    E = np.concatenate(edges)
    near = _closest_edge_pair(Vn, E)
    if near is not None and near[2] < EDGE_GAP:
        (a, b), (c, d), gap = E[near[0]] + 1, E[near[1]] + 1, near[2]
        raise CageError(f"{name}: edges {a}-{b} and {c}-{d} (vertex numbers, 1-based) come within {gap:.1e} of the "
                        f"cage's size of each other, under the {EDGE_GAP:g} the virtual simplices can resolve; move "
                        "them apart (a thin gap or wall is a crossing at that scale)")
    areas = [_signed_area(Vn, E) for E in edges]
    for i, a in enumerate(areas):
        if abs(a) < 1e-12:
            raise CageError(f"{name}: loop {i + 1} has zero area")
    depth = [sum(1 for j, Ej in enumerate(edges) if j != i and
                 abs(pr.winding_number_2d(Vn[loops[i][:1]], Vn, Ej)[0]) > 0.5) for i in range(len(loops))]
    F = [E if (areas[i] > 0) == (depth[i] % 2 == 0) else E[::-1, ::-1] for i, E in enumerate(edges)]
    if merged:
        import warnings

        from ..errors import VBCWarning

        warnings.warn(f"{name}: {_merge_note(merged)}", VBCWarning, stacklevel=2)
    return Cage(V=V.copy(), F=np.ascontiguousarray(np.concatenate(F)), norm=norm)


def _drop_repeats(lp: np.ndarray) -> np.ndarray:
    """A cyclic vertex sequence without consecutive repeats."""
    keep = lp != np.roll(lp, 1)
    return lp[keep] if keep.any() else lp[:1]


def _normalize_and_merge(V: np.ndarray, name: str, strict: bool):
    """(norm, Vn, copies, merged): the unit frame of V (K, d), each vertex's first exact copy and
    how many vertices are copies; ``strict`` refuses copies with one line."""
    norm = Normalization.fit(V)
    Vn = norm.to_unit(V)
    copies = exact_copies(V)
    merged = int((copies != np.arange(len(V))).sum())
    if merged and strict:
        _require_distinct(Vn, name, "vertices", "merge them (--strict)")
    return norm, Vn, copies, merged


def triangle_edges(F: np.ndarray) -> np.ndarray:
    """(e, 2) int64: the unique undirected edges of triangles F (m, 3), each row sorted."""
    F = np.asarray(F, dtype=np.int64).reshape(-1, 3)
    E = np.concatenate([F[:, [0, 1]], F[:, [1, 2]], F[:, [2, 0]]])
    return np.unique(np.sort(E, axis=1), axis=0)


def _require_distinct(Vn: np.ndarray, name: str, noun: str = "vertices", fix: str = "remove the duplicate",
                      subset: np.ndarray | None = None) -> None:
    """A CageError naming two of ``noun`` (among ``subset``, default all) closer than 1e-9 (unit
    frame), if there are any; exactly equal ones are said to be exact duplicates."""
    from scipy.spatial import cKDTree

    idx = np.arange(len(Vn)) if subset is None else np.asarray(subset)
    P = Vn[idx]
    if len(P) < 2:
        return
    pairs = cKDTree(P).query_pairs(1e-9, output_type="ndarray")  # O(K log K): no K x K array
    if len(pairs):
        d = np.linalg.norm(P[pairs[:, 0]] - P[pairs[:, 1]], axis=1)
        a, b = pairs[np.lexsort((pairs[:, 1], pairs[:, 0], d))[0]]
        i, j = int(idx[a]), int(idx[b])
        how = "are exact duplicates" if np.array_equal(P[idx == i], P[idx == j]) else \
            "coincide (closer than 1e-9 of the cage size, not equal)"
        raise CageError(f"{name}: {noun} {min(i, j) + 1} and {max(i, j) + 1} (1-based) {how}; {fix}")


def _signed_area(Vn: np.ndarray, E: np.ndarray) -> float:
    a, b = Vn[E[:, 0]], Vn[E[:, 1]]
    return 0.5 * float(np.sum(a[:, 0] * b[:, 1] - a[:, 1] * b[:, 0]))


def polygon_loops(F: np.ndarray) -> list[np.ndarray]:
    """The loops (vertex indices in edge order) of a 2D cage's directed edges F (m, 2)."""
    nxt = dict(zip(F[:, 0].tolist(), F[:, 1].tolist()))
    seen, loops = set(), []
    for start in F[:, 0].tolist():
        if start in seen:
            continue
        lp, v = [], start
        while v not in seen:
            seen.add(v)
            lp.append(v)
            v = nxt[v]
        loops.append(np.asarray(lp, dtype=np.int64))
    return loops


def domain_summary(cage: Cage) -> dict:
    """What the cage's domain is: ``domain`` ('polygon', 'polygon-with-holes', 'closed-mesh',
    'winding', 'hull', 'mesh'), ``components`` (2D: outer loops; 3D: connected face sets), ``holes``
    (2D: loops bounding a hole; 3D: boundary loops of the faces) and ``merged`` (exact duplicate
    vertices merged into an earlier copy)."""
    if cage.dim == 3 and cage.domain == "mesh":  # components and holes of the domain mesh
        return {"domain": "mesh", **mesh_report(cage.domain_F, len(cage.domain_V)), "merged": cage.n_merged,
                "domain_mesh": "closed-mesh" if cage.domain_clean else "winding"}
    if cage.dim == 3:
        return {"domain": cage.domain, **mesh_report(cage.F, cage.n_vertices), "merged": cage.n_merged}
    loops = polygon_loops(cage.F)
    Vn = cage.Vn
    holes = sum(1 for lp in loops if _signed_area(Vn, np.stack([lp, np.roll(lp, -1)], 1)) < 0)
    return {"domain": "polygon-with-holes" if holes else "polygon",
            "components": len(loops) - holes, "holes": holes, "merged": cage.n_merged}


EDGE_GAP = 1e-7
"""Least distance (unit frame) between two 2D cage edges that share no vertex: the tolerance of
the inside and simplex tests (``Cage.contains_unit``), below which loops count as touching."""


def _point_segment_distance(P: np.ndarray, a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """Distances (n,) from points P (n, d) to segments a b (n, d) each."""
    ab = b - a
    t = np.clip(np.einsum("ij,ij->i", P - a, ab) / np.maximum(np.einsum("ij,ij->i", ab, ab), 1e-300), 0.0, 1.0)
    return np.linalg.norm(P - (a + t[:, None] * ab), axis=1)


def _closest_edge_pair(Vn: np.ndarray, E: np.ndarray):
    """(i, j, distance) of the two closest edges of E (m, 2) that share no vertex (they do not cross:
    :func:`_polygon_is_simple` ran first, so the distance is at an end point), or None."""
    best = None
    A, B = Vn[E[:, 0]], Vn[E[:, 1]]
    for i in range(len(E) - 1):
        j = np.arange(i + 1, len(E))
        apart = ~np.isin(E[j], E[i]).any(axis=1)
        if not apart.any():
            continue
        j = j[apart]
        a, b = np.broadcast_to(A[i], (len(j), 2)), np.broadcast_to(B[i], (len(j), 2))
        d = np.minimum.reduce([_point_segment_distance(A[j], a, b), _point_segment_distance(B[j], a, b),
                               _point_segment_distance(a, A[j], B[j]), _point_segment_distance(b, A[j], B[j])])
        k = int(np.argmin(d))
        if best is None or d[k] < best[2]:
            best = (i, int(j[k]), float(d[k]))
    return best


def _point_triangle_closest(X: np.ndarray, A: np.ndarray, B: np.ndarray, C: np.ndarray) -> np.ndarray:
    """Closest points (n, 3) to X (n, 3) on triangles A B C (n, 3) each, pair by pair: the
    projection onto the plane where it falls inside, else the closest point of the nearest edge."""
    ab, ac = B - A, C - A
    nrm = np.cross(ab, ac)
    nn = np.maximum(np.einsum("ij,ij->i", nrm, nrm), 1e-300)
    ax = X - A
    v = np.einsum("ij,ij->i", np.cross(ax, ac), nrm) / nn
    w = np.einsum("ij,ij->i", np.cross(ab, ax), nrm) / nn
    best = A + v[:, None] * ab + w[:, None] * ac
    best_d = np.where((v >= 0) & (w >= 0) & (v + w <= 1), np.linalg.norm(X - best, axis=1), np.inf)
    for a, b in ((A, B), (B, C), (C, A)):
        e = b - a
        t = np.clip(np.einsum("ij,ij->i", X - a, e) / np.maximum(np.einsum("ij,ij->i", e, e), 1e-300), 0.0, 1.0)
        p = a + t[:, None] * e
        d = np.linalg.norm(X - p, axis=1)
        closer = d < best_d
        best[closer], best_d[closer] = p[closer], d[closer]
    return best


def _segment_pair_closest(a, b, c, d) -> tuple[np.ndarray, np.ndarray]:
    """Closest points (n, 3), (n, 3) of segments a b and c d (n, 3) each, pair by pair. Written
    here because numpy, scipy and trimesh have no batched segment-segment distance: the clamped
    two-parameter minimization (Ericson, *Real-Time Collision Detection*, 5.1.9), with a parallel
    pair's first parameter clamped from one end."""
    u, v, w = b - a, d - c, a - c
    uu, vv = np.einsum("ij,ij->i", u, u), np.einsum("ij,ij->i", v, v)
    uv, uw, vw = np.einsum("ij,ij->i", u, v), np.einsum("ij,ij->i", u, w), np.einsum("ij,ij->i", v, w)
    den = uu * vv - uv * uv
    tiny = 1e-300
    s = np.where(den > 1e-14 * np.maximum(uu * vv, tiny), (uv * vw - vv * uw) / np.maximum(den, tiny), 0.0)
    s = np.clip(s, 0.0, 1.0)
    t = (uv * s + vw) / np.maximum(vv, tiny)
    t = np.clip(t, 0.0, 1.0)  # t clamped: s again for that t, clamped
    s = np.clip((uv * t - uw) / np.maximum(uu, tiny), 0.0, 1.0)
    return a + s[:, None] * u, c + t[:, None] * v


def _closest_face_pair(Vn: np.ndarray, F: np.ndarray, within: float, chunk: int = 200_000):
    """(distance, point) of the two closest triangles of F (m, 3) that share no vertex, if they come
    within ``within`` of each other, else None; ``point`` (3,) is the middle of their closest points.
    The 3D twin of :func:`_closest_edge_pair`, for naming where a cage is thin. Face pairs are
    found by their boxes grown by ``within`` (a sweep along x: each face against the faces whose
    box starts before its own ends), and measured ``chunk`` pairs at a time; a pair that does
    not cross is closest at a corner of one against the other or between two edges."""
    T = Vn[F]  # (m, 3, 3)
    lo, hi = T.min(axis=1) - within, T.max(axis=1)
    order = np.argsort(lo[:, 0], kind="stable")
    lo_x = lo[order, 0]
    ends = np.searchsorted(lo_x, hi[order, 0], side="right")
    best = None
    I, J, n = [], [], 0

    def measure(I, J):
        I, J = np.concatenate(I), np.concatenate(J)
        apart = ~(F[I][:, :, None] == F[J][:, None, :]).any(axis=(1, 2))  # no shared vertex
        I, J = I[apart], J[apart]
        if not len(I):
            return None
        P, Q = [], []
        for one, other in ((I, J), (J, I)):  # each corner of one face against the other face
            for k in range(3):
                P.append(T[one, k])
                Q.append(_point_triangle_closest(T[one, k], T[other, 0], T[other, 1], T[other, 2]))
        for k in range(3):  # edge against edge
            for l in range(3):
                p, q = _segment_pair_closest(T[I, k], T[I, (k + 1) % 3], T[J, l], T[J, (l + 1) % 3])
                P.append(p)
                Q.append(q)
        P, Q = np.stack(P), np.stack(Q)  # (15, n, 3)
        dist = np.linalg.norm(P - Q, axis=-1)
        f, n = np.unravel_index(int(np.argmin(dist)), dist.shape)
        return float(dist[f, n]), (P[f, n] + Q[f, n]) / 2

    for a in range(len(order)):
        if ends[a] <= a + 1:
            continue
        i, j = order[a], order[a + 1:ends[a]]
        j = j[(lo[j, 1:] <= hi[i, 1:]).all(axis=1) & (lo[i, 1:] <= hi[j, 1:]).all(axis=1)]
        if not len(j):
            continue
        I.append(np.full(len(j), i))
        J.append(j)
        n += len(j)
        if n >= chunk:
            got = measure(I, J)
            best = got if best is None or (got is not None and got[0] < best[0]) else best
            I, J, n = [], [], 0
    if I:
        got = measure(I, J)
        best = got if best is None or (got is not None and got[0] < best[0]) else best
    return best if best is not None and best[0] <= within else None


def _polygon_is_simple(Vn: np.ndarray, E: np.ndarray) -> bool:
    """No two edges of E (m, 2) that share no vertex intersect or touch (:func:`_segments_touch`),
    and no two adjacent edges fold back onto each other (K > 3). One edge against all later ones
    at a time, in numpy."""
    K = E.shape[0]
    A, B = Vn[E[:, 0]], Vn[E[:, 1]]
    for i in range(K - 1):
        j = np.arange(i + 1, K)
        hit = np.isin(E[j], E[i])
        shared = hit.sum(axis=1)
        apart = j[shared == 0]
        if len(apart) and _segments_touch(A[i], B[i], A[apart], B[apart]).any():
            return False
        if K > 3:
            for jj in j[shared == 1]:  # adjacent edges (at most two): must not fold back onto each other
                sv = E[i, 1] if E[i, 1] in (E[jj, 0], E[jj, 1]) else E[i, 0]
                p = A[i] if E[i, 0] != sv else B[i]
                q = A[jj] if E[jj, 0] != sv else B[jj]
                u, v = p - Vn[sv], q - Vn[sv]
                cr = u[0] * v[1] - u[1] * v[0]
                if abs(cr) < 1e-12 * np.linalg.norm(u) * np.linalg.norm(v) and u @ v > 0:
                    return False
    return True


def _segments_touch(a, b, c, d, eps=1e-12) -> np.ndarray:
    """Closed segments ab and cd intersect (including touching): a, b (2,) against c, d (n, 2) or
    (2,); (n,) bools (a 0-d array for one pair)."""
    c, d = np.asarray(c, float), np.asarray(d, float)

    def orient(p, q, r):
        return (q[..., 0] - p[..., 0]) * (r[..., 1] - p[..., 1]) - (q[..., 1] - p[..., 1]) * (r[..., 0] - p[..., 0])

    def on_seg(p, q, r):
        return ((np.minimum(p[..., 0], q[..., 0]) - eps <= r[..., 0]) & (r[..., 0] <= np.maximum(p[..., 0], q[..., 0]) + eps)
                & (np.minimum(p[..., 1], q[..., 1]) - eps <= r[..., 1])
                & (r[..., 1] <= np.maximum(p[..., 1], q[..., 1]) + eps))

    o1, o2, o3, o4 = orient(a, b, c), orient(a, b, d), orient(c, d, a), orient(c, d, b)
    cross = ((((o1 > eps) & (o2 < -eps)) | ((o1 < -eps) & (o2 > eps)))
             & (((o3 > eps) & (o4 < -eps)) | ((o3 < -eps) & (o4 > eps))))
    return cross | ((np.abs(o1) <= eps) & on_seg(a, b, c)) | ((np.abs(o2) <= eps) & on_seg(a, b, d)) | \
        ((np.abs(o3) <= eps) & on_seg(c, d, a)) | ((np.abs(o4) <= eps) & on_seg(c, d, b))


def mesh_report(F: np.ndarray, K: int) -> dict:
    """Connected components and boundary loops of a triangle set F (m, 3) over K vertices."""
    import scipy.sparse as sp
    from scipy.sparse.csgraph import connected_components

    E = np.concatenate([F[:, [0, 1]], F[:, [1, 2]], F[:, [2, 0]]])
    und, cnt = np.unique(np.sort(E, axis=1), axis=0, return_counts=True)
    A = sp.coo_matrix((np.ones(len(E)), (E[:, 0], E[:, 1])), shape=(K, K))
    used = np.unique(F)
    n_comp, lab = connected_components(A, directed=False)
    comps = np.unique(lab[used]).size
    B = und[cnt == 1]
    loops = 0
    if len(B):
        G = sp.coo_matrix((np.ones(len(B)), (B[:, 0], B[:, 1])), shape=(K, K))
        _, bl = connected_components(G, directed=False)
        loops = np.unique(bl[np.unique(B)]).size
    return {"components": int(comps), "holes": int(loops)}


def _drop_repeated_faces(F: np.ndarray) -> tuple[np.ndarray, tuple[int, str, bool] | None]:
    """Faces F (m, 3) with each set of repeats of one vertex triple reduced to what it adds to the
    winding number: copies facing the same way count once, and a face and its reverse cancel (two
    parts glued face to face: keeping one of the pair made the winding number 0.83 inside one
    part and 1.17 inside the other). Returns the faces (in file order) and, when some repeat,
    (how many triples, the warning's words, whether any pair cancelled)."""
    key = np.sort(F, axis=1)
    uniq, inv, fcnt = np.unique(key, axis=0, return_inverse=True, return_counts=True)
    if not (fcnt > 1).any():
        return F, None
    lo = np.argmin(F, axis=1)  # +1: F is a rotation of its sorted triple, -1: of the reverse
    nxt, prv = F[np.arange(len(F)), (lo + 1) % 3], F[np.arange(len(F)), (lo + 2) % 3]
    side = np.where(nxt < prv, 1, -1)
    inv = inv.ravel()
    net = np.bincount(inv, weights=side, minlength=len(uniq))
    way = np.flatnonzero((net[inv] != 0) & (side == np.sign(net[inv])))  # copies facing the net way
    keep = np.zeros(len(F), bool)
    keep[way[np.unique(inv[way], return_index=True)[1]]] = True  # the first of them
    cancelled = int(((fcnt > 1) & (net == 0)).sum())
    dropped = int(len(F) - keep.sum() - 2 * cancelled)
    words = [f"{dropped} duplicate faces dropped"] if dropped else []
    if cancelled:
        words.append(f"{cancelled} pair{'s' if cancelled != 1 else ''} of opposite faces cancelled (parts glued "
                     "face to face, or a fold)")
    return F[keep], (int((fcnt > 1).sum()), ", ".join(words), cancelled > 0)


def _make_polyhedron(V: np.ndarray, F: np.ndarray, name: str, strict: bool = False) -> Cage:
    """A 3D cage. A clean closed manifold (``closed-mesh``) as before; anything else (open,
    non-manifold, inconsistently oriented, self-intersecting, duplicate faces) is refused with
    ``strict``, else accepted as a ``winding`` domain with one warning line saying what was found."""
    import warnings

    from ..errors import VBCWarning

    K = V.shape[0]
    F = check_triangles(F, K, f"{name}: a 3D cage is a triangle mesh, and its faces", error=CageError,
                        of="the cage")
    norm, Vn, copies, merged = _normalize_and_merge(V, name, strict)
    F = copies[F]  # faces through first copies: an unmerged export becomes the mesh it shows
    used = np.zeros(K, bool)
    used[F.ravel()] = True
    used = used[copies]
    if not used.all():
        raise CageError(f"{name}: vertices {(np.flatnonzero(~used)[:10] + 1).tolist()} (1-based) are not used by any "
                        "face; remove them")
    _require_distinct(Vn, name, "vertices", "merge them", np.flatnonzero(copies == np.arange(K)))
    a, b, c = Vn[F[:, 0]], Vn[F[:, 1]], Vn[F[:, 2]]
    area2 = np.linalg.norm(np.cross(b - a, c - a), axis=1)
    found = []  # (message as strict mode says it, short form for the warning)
    repaired = 0  # of them, the first ones that only drop faces adding nothing (zero area, copies)
    if area2.min() < 1e-14:
        found.append((f"face {int(np.argmin(area2)) + 1} (1-based) is degenerate (zero area); remove it",
                      f"{int((area2 < 1e-14).sum())} degenerate faces dropped"))
        F = F[area2 >= 1e-14]
        repaired = 1
    F, repeated = _drop_repeated_faces(F)
    if repeated:
        found.append((f"{repeated[0]} faces are repeated; remove the duplicates", repeated[1]))
        repaired += 0 if repeated[2] else 1  # a cancelled pair changes the surface: not a repair
    if len(F) == 0:  # every face degenerate, or cancelled by its opposite
        raise CageError(f"{name}: no face is left once {'; '.join(f[1] for f in found)}: the mesh encloses "
                        "nothing; give a closed cage")
    directed = np.concatenate([F[:, [0, 1]], F[:, [1, 2]], F[:, [2, 0]]])
    und = np.sort(directed, axis=1)
    _, cnt = np.unique(und, axis=0, return_counts=True)
    rep = mesh_report(F, K)
    if (cnt == 1).any():
        found.append((f"the mesh is not closed ({int((cnt == 1).sum())} boundary edges); close the holes",
                      f"open mesh: {rep['holes']} boundary loop{'s' if rep['holes'] != 1 else ''}"))
    if (cnt > 2).any():
        found.append((f"the mesh is not edge-manifold ({int((cnt > 2).sum())} edges shared by more than two faces)",
                      f"{int((cnt > 2).sum())} non-manifold edges"))
    _, dcnt = np.unique(directed, axis=0, return_counts=True)
    if (dcnt > 1).any():
        found.append(("faces are not consistently oriented; reorient them (e.g. in MeshLab or "
                      "trimesh.repair.fix_normals)", "inconsistent orientation (reoriented)"))
        F = _orient_consistently(V, F)
    if repaired and not np.isin(np.flatnonzero(copies == np.arange(K)), F).all():
        repaired = 0  # a vertex only the dropped faces used is on no face: not a clean surface
    clean_after_repairs = len(found) == repaired  # e.g. a stray zero-area face in a closed mesh
    if clean_after_repairs or strict:
        bad = _self_intersection(Vn, F)
        if bad is not None:
            found.append((f"faces {bad[0] + 1} and {bad[1] + 1} (1-based) intersect; the cage must not self-intersect",
                          "self-intersections"))
    if strict and found:
        raise CageError(f"{name}: {found[0][0]} (--strict)")
    repairs = [f[1] for f in found] if len(found) == repaired else []
    if repairs:  # what was dropped added nothing: the rest is a clean closed manifold
        found = []
    if rep["components"] > 1:
        F, flipped = _orient_components(Vn, F)
        if flipped and not found:
            if strict:
                raise CageError(f"{name}: {flipped} of its {rep['components']} parts face inward (a part not "
                                "inside another faces out, a part inside one faces in); reorient them (--strict)")
            warnings.warn(f"{name}: turned {flipped} of its {rep['components']} parts that faced the wrong way "
                          "(a part not inside another faces out, a cavity in)", VBCWarning, stacklevel=2)
    a, b, c = Vn[F[:, 0]], Vn[F[:, 1]], Vn[F[:, 2]]
    vol = np.einsum("ij,ij->i", a, np.cross(b, c)).sum() / 6.0
    if abs(vol) < 1e-12 and not found:
        raise CageError(f"{name}: the mesh encloses no volume")
    if vol < 0 and rep["components"] == 1:
        F = F[:, ::-1].copy()
    note = [_merge_note(merged)] if merged else []
    if not found:
        if note or repairs:
            rest = "; the rest is a clean closed mesh" if repairs else ""
            warnings.warn(f"{name}: {', '.join(note + repairs)}{rest}", VBCWarning, stacklevel=2)
        return Cage(V=V.copy(), F=np.ascontiguousarray(F), norm=norm)
    vol_unit = _require_some_inside(Vn, F, name)
    if rep["components"] > 1:
        found.append(("", f"{rep['components']} components"))
    warnings.warn(f"{name}: " + ", ".join(note + [f[1] for f in found]) + "; inside = winding number >= 0.5 "
                  "(--strict refuses such cages)", VBCWarning, stacklevel=2)
    cage = Cage(V=V.copy(), F=np.ascontiguousarray(F), norm=norm, domain="winding")
    cage.__dict__["_winding_volume"] = vol_unit / norm.scale ** 3  # the cached_property, from the same samples
    return cage


EMPTY_DOMAIN_SAMPLES = 20_000
"""Seeded bounding-box samples that look for the inside of an unclean mesh: a domain that fills
0.05% of its box is missed with probability e^-10."""


def _winding_volume_unit(Vn: np.ndarray, F: np.ndarray) -> float:
    """Unit-frame volume of the region of winding number >= 1/2 of triangles F over Vn: the share
    of EMPTY_DOMAIN_SAMPLES seeded samples of the faces' box (0.0 for a flat box, or no faces:
    all cancelled in opposite pairs)."""
    if len(F) == 0:
        return 0.0
    used = Vn[np.unique(F)]
    lo, hi = used.min(0), used.max(0)
    if (hi - lo).min() <= 1e-9 * (hi - lo).max():
        return 0.0
    X = lo + (hi - lo) * np.random.default_rng(0).random((EMPTY_DOMAIN_SAMPLES, 3))
    return float((pr.inside_winding_3d(X, Vn, F) >= 0.5).mean()) * float(np.prod(hi - lo))


def _require_some_inside(Vn: np.ndarray, F: np.ndarray, name: str) -> float:
    """An unclean mesh whose winding number is below 1/2 everywhere (a flat or open surface that
    encloses nothing) has an empty domain: :class:`CageError`. Returns the domain's unit-frame
    volume (:func:`_winding_volume_unit`)."""
    vol = _winding_volume_unit(Vn, F)
    if vol <= 0.0:
        raise CageError(f"{name}: the mesh encloses nothing (its winding number is below 1/2 everywhere, an empty "
                        "domain); close it, or give its points with --domain hull")
    return vol


def _orient_components(Vn: np.ndarray, F: np.ndarray) -> tuple[np.ndarray, int]:
    """(faces, how many parts were flipped): each connected part of F (m, 3) turned so that it
    faces out when it lies inside an even number of the other closed parts (0: a part of its own)
    and in when odd (a cavity, or an island in a cavity), as 2D loops nest. A part's side is the
    sign of the volume it encloses, taken about its own centroid (the same for a closed part
    wherever it sits); "inside" is |winding number| >= 1/2 at all of its vertices, which does not
    depend on how the other part faces (parts that overlap do not nest). Parts that enclose no
    volume (a fin) are left as they are."""
    import scipy.sparse as sp
    from scipy.sparse.csgraph import connected_components

    m = len(F)
    E = np.concatenate([F[:, [0, 1]], F[:, [1, 2]], F[:, [2, 0]]])
    und, inv, cnt = np.unique(np.sort(E, axis=1), axis=0, return_inverse=True, return_counts=True)
    inv = inv.ravel()
    face = np.tile(np.arange(m), 3)
    A = sp.coo_matrix((np.ones(len(E)), (face, inv)), shape=(m, len(und))).tocsr()
    n, lab = connected_components(A @ A.T, directed=False)  # faces sharing an edge
    parts = [np.flatnonzero(lab == i) for i in range(n)]
    closed = [bool((cnt[inv.reshape(3, m)[:, f]] == 2).all()) for f in parts]
    vol = []
    for f in parts:
        T = F[f]
        c = Vn[np.unique(T)].mean(0)
        a, b, d = Vn[T[:, 0]] - c, Vn[T[:, 1]] - c, Vn[T[:, 2]] - c
        vol.append(float(np.einsum("ij,ij->i", a, np.cross(b, d)).sum() / 6.0))
    solid = [i for i in range(n) if abs(vol[i]) >= 1e-12]
    if not solid:  # every part flat (fins): nothing to turn
        return F, 0
    verts = [np.unique(F[parts[i]]) for i in solid]
    P = Vn[np.concatenate(verts)]
    owner = np.repeat(np.arange(len(solid)), [len(v) for v in verts])
    depth = np.zeros(len(solid), int)
    for k, j in enumerate(solid):
        if closed[j]:  # part i lies inside part j when all its vertices do (overlapping parts do not nest)
            out = np.abs(pr.winding_number_3d(P, Vn, F[parts[j]])) < 0.5
            outside_any = np.zeros(len(solid), bool)
            np.logical_or.at(outside_any, owner, out)
            outside_any[k] = True
            depth += ~outside_any
    F = F.copy()
    flipped = 0
    for k, i in enumerate(solid):
        if (vol[i] > 0) != (depth[k] % 2 == 0):
            F[parts[i]] = F[parts[i]][:, ::-1]
            flipped += 1
    return F, flipped


def _orient_consistently(V: np.ndarray, F: np.ndarray) -> np.ndarray:
    """Faces reoriented to agree across shared edges where they can (trimesh.repair.fix_winding,
    per connected component)."""
    import trimesh

    m = trimesh.Trimesh(V, F.copy(), process=False, validate=False)
    trimesh.repair.fix_winding(m)
    return np.asarray(m.faces, dtype=np.int64)


def make_point_cloud_cage(V, name: str = "cage") -> Cage:
    """A 3D cage of points only: every point is a cage vertex, the domain is their convex hull
    (F = the hull's triangles, outward)."""
    from scipy.spatial import ConvexHull, QhullError

    V = np.asarray(V, dtype=np.float64)
    if V.ndim != 2 or V.shape[1] != 3 or len(V) < 4:
        raise CageError(f"{name}: a point-cloud cage needs at least 4 points (K, 3), got {V.shape}")
    check_cage_coordinates(V, name, "point coordinates")
    norm = Normalization.fit(V)
    Vn = norm.to_unit(V)
    copies = exact_copies(V)
    keep = np.flatnonzero(copies == np.arange(len(V)))
    _require_distinct(Vn, name, "points", "remove the duplicate", keep)
    if len(keep) < 4:
        raise CageError(f"{name}: a point-cloud cage needs at least 4 distinct points, got {len(keep)}")
    try:
        hull = ConvexHull(Vn[keep])
    except QhullError:
        raise CageError(f"{name}: the points are coplanar (no volume); a 3D cage needs points that span a volume")
    if hull.volume < 1e-12:
        raise CageError(f"{name}: the points are coplanar (no volume); a 3D cage needs points that span a volume")
    T = keep[_hull_triangles_through_surface_points(Vn[keep], hull)]
    if len(keep) < len(V):
        import warnings

        from ..errors import VBCWarning

        warnings.warn(f"{name}: {_merge_note(len(V) - len(keep))}", VBCWarning, stacklevel=2)
    a, b, c = Vn[T[:, 0]], Vn[T[:, 1]], Vn[T[:, 2]]
    inner = Vn[keep[hull.vertices]].mean(0)  # inside a convex hull: each face's outside is away from it
    flip = np.einsum("ij,ij->i", np.cross(b - a, c - a), (a + b + c) / 3 - inner) < 0
    T[flip] = T[flip][:, ::-1]
    return Cage(V=V.copy(), F=np.ascontiguousarray(T), norm=norm, domain="hull")


HULL_SURFACE_TOL = 1e-9
"""Distance (unit frame) within which a point counts as on a face of the convex hull."""


def _hull_triangles_through_surface_points(P: np.ndarray, hull) -> np.ndarray:
    """(m, 3) triangles of the convex hull of P (n, 3) with every point that lies on its surface
    as a vertex: qhull leaves a point on a face or an edge out of its triangles, so the cage has
    a vertex on no face, lying inside hull triangles, which then block every simplex that would
    use them (a point at a cube's face centre left a quarter of the cube uncovered). Each plane
    of the hull that holds such a point is triangulated again (Delaunay, in its plane) through all
    the points on it; the others keep qhull's triangles. Orientation is left to the caller."""
    from scipy.spatial import Delaunay

    E = hull.equations  # (m, 4): n . x + d <= 0 inside, |n| = 1
    on_hull = np.zeros(len(P), bool)
    on_hull[hull.vertices] = True
    rest = np.flatnonzero(~on_hull)
    if not rest.size:
        return hull.simplices
    near = np.concatenate([P[rest[i:i + 4096]] @ E[:, :3].T + E[:, 3] > -HULL_SURFACE_TOL  # (r, m), in slices
                           for i in range(0, len(rest), 4096)])
    rest, near = rest[near.any(1)], near[near.any(1)]
    if not rest.size:
        return hull.simplices
    candidates = on_hull.copy()  # the hull's vertices and the points on its surface
    candidates[rest] = True
    replaced, seen, new = np.zeros(len(E), bool), np.zeros(len(E), bool), []
    for f in np.flatnonzero(near.any(0)):
        if seen[f]:
            continue
        same = (E[:, :3] @ E[f, :3] > 1 - 1e-12) & (np.abs(E[:, 3] - E[f, 3]) < HULL_SURFACE_TOL)
        seen |= same
        idx = np.flatnonzero(candidates & (np.abs(P @ E[f, :3] + E[f, 3]) < HULL_SURFACE_TOL))
        u = np.cross(E[f, :3], [1.0, 0, 0] if abs(E[f, 0]) < 0.9 else [0, 1.0, 0])
        u /= np.linalg.norm(u)
        w = np.cross(E[f, :3], u)
        tri = Delaunay(np.stack([P[idx] @ u, P[idx] @ w], axis=1))
        if len(tri.coplanar):  # a point Delaunay left out: this plane keeps qhull's triangles
            continue
        replaced |= same
        new.append(idx[tri.simplices])
    return np.concatenate([hull.simplices[~replaced], *new]) if new else hull.simplices


def _self_intersection(Vn: np.ndarray, F: np.ndarray):
    """Return a pair of intersecting faces or None (numba kernel does the work)."""
    i, j = _self_intersection_kernel(Vn, F, 1e-10)
    return None if i < 0 else (int(i), int(j))


@pr.nb.njit(cache=True)
def _self_intersection_kernel(Vn, F, tol):
    m = F.shape[0]
    lo = np.empty((m, 3))
    hi = np.empty((m, 3))
    for f in range(m):
        for k in range(3):
            lo[f, k] = min(Vn[F[f, 0], k], Vn[F[f, 1], k], Vn[F[f, 2], k])
            hi[f, k] = max(Vn[F[f, 0], k], Vn[F[f, 1], k], Vn[F[f, 2], k])
    A = np.empty((3, 3))
    B = np.empty((3, 3))
    eA = np.empty((3, 3))
    eB = np.empty((3, 3))
    normals = np.empty((8, 3))
    for f in range(m):
        for g in range(f + 1, m):
            if (lo[f] > hi[g] + tol).any() or (lo[g] > hi[f] + tol).any():
                continue
            shared = 0
            for a in range(3):
                for b in range(3):
                    if F[f, a] == F[g, b]:
                        shared += 1
            for k in range(3):
                A[k] = Vn[F[f, k]]
                B[k] = Vn[F[g, k]]
            for k in range(3):
                eA[k] = A[(k + 1) % 3] - A[k]
                eB[k] = B[(k + 1) % 3] - B[k]
            nA = pr.tri_normal(A[0], A[1], A[2])
            nB = pr.tri_normal(B[0], B[1], B[2])
            normals[0] = nA
            normals[1] = nB
            for k in range(3):
                normals[2 + k] = pr.cross3(nA, eA[k])
                normals[5 + k] = pr.cross3(nB, eB[k])
            if shared == 2:
                # folded onto each other: g's opposite vertex in f's plane, on the side of f's
                p = A[0]
                q = B[0]
                s0 = A[0]
                s1 = A[0]
                ns = 0
                for a in range(3):
                    hit = False
                    for b in range(3):
                        if F[f, a] == F[g, b]:
                            hit = True
                    if not hit:
                        p = A[a]
                    elif ns == 0:
                        s0 = A[a]
                        ns = 1
                    else:
                        s1 = A[a]
                for b in range(3):
                    if F[g, b] != F[f, 0] and F[g, b] != F[f, 1] and F[g, b] != F[f, 2]:
                        q = B[b]
                ln = np.sqrt(pr.dot3(nA, nA))
                if abs(pr.dot3(q - A[0], nA)) / ln < tol:
                    e = s1 - s0
                    if pr.dot3(pr.cross3(e, p - s0), pr.cross3(e, q - s0)) > 0:
                        return f, g
                continue
            lnA = np.sqrt(pr.dot3(nA, nA))
            lnB = np.sqrt(pr.dot3(nB, nB))
            if lnA > 0 and lnB > 0 and abs(pr.dot3(nA, nB)) >= (1 - 1e-12) * lnA * lnB:
                off = 0.0
                for k in range(3):
                    off = max(off, abs(pr.dot3(B[k] - A[0], nA)) / lnA)
                if off < tol:  # coplanar: the 3D test reads any overlap in the plane as a touch
                    if pr.convex_overlap_strict(A, eA[:0], B, eB[:0], normals[2:8], tol):
                        return f, g  # their interiors overlap in the plane (parts laid face on face)
                    continue
            if pr.convex_overlap_strict(A, eA, B, eB, normals, tol):
                return f, g
    return -1, -1


DOMAIN_CONTACT_TOL = 1e-6
"""A cage vertex this close to the domain mesh (unit frame) counts as on it."""


def with_domain_mesh(cage: Cage, V, F, name: str = "domain", strict: bool = False) -> Cage:
    """``cage`` with the inside of the mesh (V (n, 3), F (f, 3), user units) as its domain
    (``--domain MESH``): a clean closed manifold, or any triangle set, whose inside is where its
    winding number is >= 1/2 (one warning line says what was found; ``strict`` refuses it).

    The cage keeps its vertices (the coordinates' columns), normalization and faces (what it looks
    like). Every cage vertex must lie inside or on the domain (a simplex inside the domain has its
    corners in it): :class:`CageError` naming the ones outside otherwise."""
    if cage.dim != 3:
        raise CageError(f"{name}: --domain MESH is for 3D cages (a 2D cage's domain is its polygons)")
    V = np.asarray(V, dtype=np.float64)
    F = np.asarray(F, dtype=np.int64)
    if V.ndim != 2 or V.shape[1] != 3 or F.ndim != 2 or F.shape[1] != 3 or len(F) == 0:
        raise CageError(f"{name}: a domain must be a 3D triangle mesh with faces")
    used = np.unique(F)  # unused vertices (a point cloud's) do not bound anything
    remap = -np.ones(len(V), np.int64)
    remap[used] = np.arange(used.size)
    dom = _make_polyhedron(V[used], remap[F], name, strict=strict)
    out = replace(cage, domain="mesh", domain_V=dom.V.copy(), domain_F=np.ascontiguousarray(dom.F),
                  domain_clean=dom.domain == "closed-mesh")
    inside = out.contains_unit(out.Vn, tol=DOMAIN_CONTACT_TOL)
    if not inside.all():
        bad = np.flatnonzero(~inside)
        shown = ", ".join(map(str, bad[:10])) + (", ..." if bad.size > 10 else "")
        raise CageError(f"{name}: {bad.size} of {cage.n_vertices} cage vertices lie outside this domain "
                        f"(indices {shown}); every cage vertex must lie inside or on the domain mesh")
    return out
