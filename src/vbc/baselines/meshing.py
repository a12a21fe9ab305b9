"""Interior meshes of a cage: quality triangulations (2D) and tetrahedralizations (3D).

One :class:`InteriorMesh` serves the mesh-based coordinates (harmonic, local barycentric) and is
the *fine reference mesh* on which :mod:`vbc.metrics` compares every method. It carries the
piecewise-linear (P1) finite-element operators (gradient, stiffness, lumped mass), the boundary
values that make coordinates piecewise linear on cage edges/faces, and point location.

Backends
--------
- 2D: ``triangle`` (Shewchuk's Triangle, optional extra ``vbc[meshing]``): constrained, quality
  ('q30') triangulation with an area bound. The mesh conforms to the cage edges.
- 3D: ``tetgen`` (optional, AGPL-licensed TetGen inside): constrained quality tetrahedralization
  ('pq1.5aM'), conforming to the cage faces. Without it, ``delaunay``: a Delaunay tetrahedralization
  (scipy) of cage vertices, dense face samples and an interior lattice, carved by the winding
  number. It conforms for convex cages; for concave ones ``conforming`` says whether it did.
- 3D cages that are not clean closed manifolds (``Cage.domain`` 'winding': open, non-manifold,
  self-intersecting, several shells; 'hull': point clouds) are always meshed with ``delaunay``
  (TetGen needs a clean closed surface): the kept tetrahedra are those whose centroid has winding
  number >= 1/2, and every cage vertex is a mesh vertex. Their Dirichlet set is every boundary
  vertex of the mesh plus every cage vertex: on a cage face the values are linear on the face, at
  a cage vertex e_j, elsewhere (the mesh boundary across an opening, or where the carving leaves
  the faces) the piecewise-linear coordinates of a Delaunay tetrahedralization of the cage
  vertices (:class:`VertexDelaunayCoordinates`), which also serve the domain points that no mesh
  tetrahedron contains. All of these are valid coordinates (non-negative, partition of unity,
  linear reproduction, Lagrange), so the mesh-based methods keep the constraints.

Exact duplicate cage vertices are meshed once (:meth:`vbc.geometry.cage.Cage.merged`); their
columns follow the first-copy rule of the cage (the copies' columns are 0).
"""
from __future__ import annotations

import contextlib
import os
from dataclasses import dataclass, field
from functools import cached_property

import numpy as np
import scipy.sparse as sp

from ..errors import VBCError
from ..geometry.cage import Cage


@dataclass(eq=False)
class InteriorMesh:
    """A simplicial mesh of a cage's interior, in the cage's unit frame.

    Attributes
    ----------
    cage : Cage
    Vn : (n, d) float64 numpy array
        Mesh vertices in the unit frame (``cage.norm``); the first are not necessarily cage vertices,
        see ``cage_vertex``.
    T : (m, d+1) int64 numpy array
        Triangles / tetrahedra, positively oriented.
    boundary : (b,) int64 numpy array
        Indices of the mesh vertices on the cage boundary.
    boundary_W : (b, K) float64 numpy array
        Piecewise-linear boundary values there: the barycentric coordinates of each boundary vertex
        on its cage edge (2D) / face (3D), scattered to the K cage vertices.
    cage_vertex : (K,) int64 numpy array
        Mesh vertex index of each cage vertex.
    conforming : bool
        The mesh boundary lies on the cage boundary and covers it.
    backend : str
    """

    cage: Cage
    Vn: np.ndarray
    T: np.ndarray
    boundary: np.ndarray
    boundary_W: np.ndarray
    cage_vertex: np.ndarray
    conforming: bool
    backend: str
    fallback: object = None
    """'winding' / 'hull' cages: the :class:`VertexDelaunayCoordinates` that give the coordinates of
    domain points outside every mesh simplex (None: clamp to the nearest simplex)."""
    _locator: object = field(default=None, repr=False)

    # ------------------------------------------------------------------ basic properties
    @property
    def dim(self) -> int:
        return self.Vn.shape[1]

    @property
    def n_vertices(self) -> int:
        return self.Vn.shape[0]

    @property
    def V(self) -> np.ndarray:
        """(n, d) vertices in user units."""
        return self.cage.norm.from_unit(self.Vn)

    @cached_property
    def interior(self) -> np.ndarray:
        """(n - b,) indices of the vertices not on the cage boundary."""
        mask = np.ones(self.n_vertices, bool)
        mask[self.boundary] = False
        return np.flatnonzero(mask)

    @cached_property
    def _grad_data(self):
        X = self.Vn[self.T]  # (m, d+1, d)
        E = np.swapaxes(X[:, 1:] - X[:, :1], 1, 2)  # (m, d, d) columns = edges
        det = np.linalg.det(E)
        fact = 2.0 if self.dim == 2 else 6.0
        vol = np.abs(det) / fact
        Ainv = np.linalg.inv(E)  # rows = gradients of b_1..b_d
        G = np.concatenate([-Ainv.sum(1, keepdims=True), Ainv], axis=1)  # (m, d+1, d)
        return vol, G

    @property
    def volumes(self) -> np.ndarray:
        """(m,) simplex areas / volumes (unit frame)."""
        return self._grad_data[0]

    @cached_property
    def gradient(self) -> sp.csr_matrix:
        """(m*d, n) sparse P1 gradient: row ``t*d + k`` gives d/dx_k of a P1 function on simplex t."""
        _, G = self._grad_data
        m, dp1, d = G.shape
        rows = (np.arange(m)[:, None, None] * d + np.arange(d)[None, None, :]).repeat(dp1, 1)
        cols = np.broadcast_to(self.T[:, :, None], G.shape)
        return sp.csr_matrix((G.ravel(), (rows.ravel(), cols.ravel())), shape=(m * d, self.n_vertices))

    @cached_property
    def stiffness(self) -> sp.csr_matrix:
        """(n, n) P1 stiffness (cotangent Laplacian, positive semi-definite): ``u^T L u = int |grad u|^2``."""
        vol, G = self._grad_data
        Ke = vol[:, None, None] * np.einsum("mik,mjk->mij", G, G)
        I = np.broadcast_to(self.T[:, :, None], Ke.shape)
        J = np.broadcast_to(self.T[:, None, :], Ke.shape)
        return sp.csr_matrix((Ke.ravel(), (I.ravel(), J.ravel())), shape=(self.n_vertices,) * 2)

    @cached_property
    def lumped_mass(self) -> np.ndarray:
        """(n,) lumped P1 mass: each simplex gives 1/(d+1) of its volume to each corner."""
        w = np.repeat(self.volumes[:, None] / (self.dim + 1), self.dim + 1, axis=1)
        return np.bincount(self.T.ravel(), w.ravel(), minlength=self.n_vertices)

    def boundary_condition(self) -> tuple[np.ndarray, np.ndarray]:
        """libigl-style ``(b, bc)``: boundary vertex indices and their (b, K) values."""
        return self.boundary, self.boundary_W

    # ------------------------------------------------------------------ point location
    def locate(self, Xn: np.ndarray, return_inside: bool = False):
        """Simplex and barycentric coordinates of points given in the unit frame.

        Points outside every simplex (outside the cage, or in a sliver between a non-conforming mesh
        and the cage) get the barycentrics of the nearest point of the nearest candidate simplex,
        so that ``B @ corners`` is off by the point's distance from the mesh, no more.

        Returns
        -------
        idx : (n,) int64 simplex indices
        B : (n, d+1) float64 barycentric coordinates (non-negative, summing to 1)
        inside : (n,) bool, with ``return_inside``: the point lies in its simplex (to 1e-10)
        """
        from scipy.spatial import cKDTree

        Xn = np.asarray(Xn, dtype=np.float64)
        if self._locator is None:
            vol, G = self._grad_data
            cent = self.Vn[self.T].mean(1)
            self._locator = (cKDTree(cent), G, self.Vn[self.T[:, 0]])
        tree, G, o = self._locator
        n, d = Xn.shape
        idx = np.zeros(n, np.int64)
        B = np.zeros((n, d + 1))
        todo = np.arange(n)
        best_min = np.full(n, -np.inf)
        k = 8 if d == 2 else 16
        m = len(self.T)
        while todo.size:
            kk = min(k, m)
            _, cand = tree.query(Xn[todo], k=kk)
            cand = cand.reshape(len(todo), kk)
            b = np.einsum("pcij,pcj->pci", G[cand][:, :, 1:], (Xn[todo, None, :] - o[cand]))
            b = np.concatenate([1.0 - b.sum(-1, keepdims=True), b], axis=-1)
            mn = b.min(-1)
            j = mn.argmax(1)
            r = np.arange(len(todo))
            better = mn[r, j] > best_min[todo]
            sel = todo[better]
            idx[sel] = cand[r, j][better]
            B[sel] = b[r, j][better]
            best_min[sel] = mn[r, j][better]
            done = best_min[todo] >= -1e-10
            if kk >= m or k >= 256:
                break
            todo = todo[~done]
            k *= 4
        out = np.flatnonzero(best_min < -1e-10)
        if out.size:  # the nearest point of the nearest simplex (clamped barycentrics of a sliver
            # had given the coordinates of a point far along it: 4e-3 off for a point 1e-7 outside)
            kk = min(k, m, 64)
            for part in np.array_split(out, -(-out.size // 2048)):  # bounded memory for many points
                _, cand = tree.query(Xn[part], k=kk)
                cand = cand.reshape(len(part), kk)
                Bc, dist = _closest_in_simplices(Xn[part], self.Vn[self.T[cand]])
                j = dist.argmin(1)
                r = np.arange(len(part))
                idx[part], B[part] = cand[r, j], Bc[r, j]
        B = np.clip(B, 0.0, None)
        B /= B.sum(1, keepdims=True)
        if return_inside:
            return idx, B, best_min >= -1e-10
        return idx, B

    def interpolate(self, values: np.ndarray, Xn: np.ndarray) -> np.ndarray:
        """P1 interpolation of per-vertex ``values`` (n_vertices, k) at unit-frame points -> (n, k)."""
        idx, B = self.locate(Xn)
        return np.einsum("pc,pck->pk", B, values[self.T[idx]])


def _closest_in_simplices(X: np.ndarray, S: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Barycentric coordinates (p, c, d+1) of the point nearest to X[i] (p, d) in each simplex
    S[i, j] (p, c, d+1, d), and its distance (p, c). The nearest point lies inside some face of
    the simplex (a corner, an edge, a triangle, ...), where it is the projection onto that face's
    span with every barycentric >= 0: every face is tried (7 in 2D, 15 in 3D), the nearest such
    projection kept."""
    p, c, n, d = S.shape
    best_B = np.zeros((p, c, n))
    best = np.full((p, c), np.inf)
    for mask in range(1, 1 << n):
        face = [i for i in range(n) if mask >> i & 1]
        A = S[:, :, face]  # (p, c, s, d)
        base, E = A[:, :, 0], A[:, :, 1:] - A[:, :, :1]  # (p, c, s-1, d) edges from the first corner
        y = X[:, None, :] - base
        if len(face) > 1:
            G = np.einsum("pcid,pcjd->pcij", E, E)
            ok = np.abs(np.linalg.det(G)) > 1e-300
            G[~ok] = np.eye(len(face) - 1)
            t = np.linalg.solve(G, np.einsum("pcid,pcd->pci", E, y)[..., None])[..., 0]  # (p, c, s-1)
            b = np.concatenate([1.0 - t.sum(-1, keepdims=True), t], axis=-1)
            ok &= b.min(-1) >= 0.0
            proj = base + np.einsum("pci,pcid->pcd", t, E)
        else:
            b = np.ones((p, c, 1))
            ok = np.ones((p, c), bool)
            proj = base
        dist = np.linalg.norm(X[:, None, :] - proj, axis=-1)
        take = ok & (dist < best)
        best = np.where(take, dist, best)
        full = np.zeros((p, c, n))
        full[..., face] = b
        best_B[take] = full[take]
    return best_B, best


# ---------------------------------------------------------------------- construction
MIN_MESH_H = {2: 5e-4, 3: 1e-2}
"""Finest edge length per dimension: a unit box meshed at it has about 4.6 million triangles /
8.5 million tetrahedra. Measured on 2 cores: a 2D harmonic solve at h = 1e-3 took 32 s and 2.5 GB
(the gingerbread); a 3D one at h = 0.02 did not finish in 250 s (the sphere)."""

MESH_BUDGET = {2: (200_000, 1.9), 3: (100_000, 2.75)}
"""Per dimension (floor, c): the quality mesh of a unit box at h has about c / h^d vertices
(Triangle 'q30', TetGen 'q1.5'; ``tests/test_harmonic.py`` checks it). Quality meshing grades down
to the cage's narrowest parts, so a gap far narrower than h (a hole 1e-6 from a 2D boundary, a
cavity 1e-3 from a 3D face) asks for far more vertices than h does, and long meshing. By default
(:func:`mesh_budget`) the mesher may add the larger of the floor and 4 c / h^d vertices to the
cage's own, and stops there; :func:`interior_mesh` then refuses the cage with one line."""


def mesh_budget(dim: int, h: float) -> int:
    """The most vertices :func:`interior_mesh` adds to a ``dim``-D cage's own at edge length ``h``
    by default (see :data:`MESH_BUDGET`)."""
    floor, c = MESH_BUDGET[dim]
    return int(max(floor, 4 * c / h ** dim))


def check_mesh_h(h, flag: str | None = None, dim: int | None = None) -> float:
    """``h`` as a float if it is a usable target edge length (unit-box units), else a
    :class:`VBCError`; its message names ``flag`` (the command-line option) when given. The range is
    [MIN_MESH_H[dim], 1], or [5e-4, 1] before the dimension is known."""
    try:
        v = float(h)
    except (TypeError, ValueError):
        v = float("nan")
    lo = MIN_MESH_H.get(dim, min(MIN_MESH_H.values()))
    if not (np.isfinite(v) and lo <= v <= 1.0):
        what = f"{flag} {h}" if flag else f"mesh resolution h={h}"
        size = f" in {dim}D (finer meshes need more memory and time than a workstation has)" if dim else ""
        raise VBCError(f"{what}: out of range; give an edge length in [{lo:g}, 1] (unit-box units){size}")
    return v


def interior_mesh(cage: Cage, h: float | None = None, backend: str = "auto",
                  max_vertices: int | None = None) -> InteriorMesh:
    """Mesh the interior of a cage.

    Parameters
    ----------
    cage : Cage
    h : float, optional
        Target edge length in the unit frame (the cage's bounding box has side 1). Default 0.02 (2D)
        / 0.05 (3D). The area bound is that of an equilateral triangle / regular tetrahedron of side h.
    backend : {'auto', 'triangle', 'tetgen', 'delaunay'}
        'auto': ``triangle`` in 2D, ``tetgen`` in 3D if installed, else ``delaunay``.
    max_vertices : int, optional
        The most vertices Triangle / TetGen may add to the cage's (default :func:`mesh_budget`);
        a cage that needs more (a gap far narrower than h) is refused with a :class:`VBCError`.
        The ``delaunay`` backend's size is set by h alone.

    Returns
    -------
    InteriorMesh

    Examples
    --------
    >>> from vbc.geometry import make_cage
    >>> M = interior_mesh(make_cage([[0, 0], [1, 0], [1, 1], [0, 1]]), h=0.1)
    >>> bool(abs(M.volumes.sum() - 1) < 1e-12)
    True
    """
    d = cage.dim
    domain = cage.domain if d == 3 else "polygon"
    merged, keep = cage.merged()  # exact duplicates meshed once
    if h is None:
        h = 0.02 if d == 2 else 0.05
    h = check_mesh_h(h, dim=d)
    if max_vertices is None:
        budget = mesh_budget(d, h)
    else:
        from ..training.config import check_int

        check_int("max_vertices", max_vertices, 1, flag="the max_vertices argument")
        budget = int(max_vertices)
    if d == 2:
        if backend not in ("auto", "triangle"):
            raise VBCError(f"unknown 2D meshing backend {backend!r}; use 'triangle'")
        Vn, T = _triangulate_2d(merged, h, budget)
        name, conforming = "triangle", True
    else:
        if backend not in ("auto", "tetgen", "delaunay"):
            raise VBCError(f"unknown 3D meshing backend {backend!r}; use 'tetgen' or 'delaunay'")
        if domain != "closed-mesh":
            if backend == "tetgen":
                raise VBCError(f"the 'tetgen' backend needs a clean closed cage; this {domain!r} cage is "
                               "meshed with backend='delaunay' (or 'auto')")
            backend = "delaunay"
        if backend == "auto":
            backend = "tetgen" if _has_module("tetgen") else "delaunay"
        if backend == "tetgen":
            Vn, T = _tetrahedralize_tetgen(merged, h, budget)
        else:
            Vn, T = _tetrahedralize_delaunay(merged, h)
        conforming = None
        name = backend
    T = _orient(Vn, T)
    boundary = _boundary_vertices(T, Vn.shape[0], d)
    bW, dist = _boundary_values(cage, Vn[boundary])
    on = dist <= 1e-8
    if conforming is None:
        conforming = bool(on.all()) and (domain != "closed-mesh" or _covers_volume(cage, Vn, T))
    else:
        conforming = bool(on.all())
    cage_vertex = _match_cage_vertices(cage, Vn, missing_ok=domain == "winding")
    fallback = None
    if domain in ("winding", "hull"):
        fallback = VertexDelaunayCoordinates(cage)
        if (~on).any():  # the mesh boundary off the cage faces: Dirichlet values of the fallback
            bW[~on] = fallback(Vn[boundary[~on]])
        cv = cage_vertex[keep]
        present = cv >= 0
        ids, vals = cv[present], np.eye(cage.n_vertices)[keep[present]]
        other = ~np.isin(boundary, ids)
        boundary = np.concatenate([boundary[other], ids])
        bW = np.concatenate([bW[other], vals])
        order = np.argsort(boundary)
        boundary, bW = boundary[order], bW[order]
    else:  # boundary vertices off the cage surface (non-conforming Delaunay) keep interior status
        boundary, bW = boundary[on], bW[on]
    return InteriorMesh(cage=cage, Vn=Vn, T=T, boundary=boundary, boundary_W=bW,
                        cage_vertex=cage_vertex, conforming=bool(conforming), backend=name,
                        fallback=fallback)


def _has_module(name: str) -> bool:
    import importlib.util

    return importlib.util.find_spec(name) is not None


@contextlib.contextmanager
def _quiet_stdout():
    """Silence C-level prints of a wrapped library (fd 1) for the duration. C's stdout is fd 1
    whatever ``sys.stdout`` is: under ``contextlib.redirect_stdout`` (the demo's ``--json``
    capture) TetGen's "parsing switches" still reached the terminal."""
    import sys

    for stream in (sys.stdout, sys.__stdout__):
        try:
            stream.flush()
        except (AttributeError, OSError, ValueError):
            pass
    fd = 1
    try:
        saved = os.dup(fd)
    except OSError:  # no fd 1 at all: nothing to silence
        yield
        return
    devnull = os.open(os.devnull, os.O_WRONLY)
    try:
        os.dup2(devnull, fd)
        yield
    finally:
        os.dup2(saved, fd)
        os.close(saved)
        os.close(devnull)


def _too_big(cage: Cage, h: float, budget: int) -> VBCError:
    """The one-line refusal of a cage whose quality mesh outgrows ``budget`` added vertices."""
    where = "; it has a part far thinner than h (a narrow gap, thin wall or tiny feature)"
    if cage.dim == 2:
        from ..geometry.cage import _closest_edge_pair, _point_segment_distance

        pair = _closest_edge_pair(cage.Vn, cage.F)
        if pair is not None and pair[2] < h / 10:
            i, j, g = pair
            (p, q), (r, t) = cage.Vn[cage.F[i]], cage.Vn[cage.F[j]]
            ends = np.array([p, q, r, t])  # the gap is at an end of one edge, off the other
            k = int(np.argmin(_point_segment_distance(ends, np.array([r, r, p, p]), np.array([t, t, q, q]))))
            x = cage.norm.from_unit(ends[k:k + 1])[0]
            where = (f"; two of its edges come within {g:.1e} of each other (unit-box units, as h) near "
                     f"({x[0]:.6g}, {x[1]:.6g})")
    else:
        from ..geometry.cage import _closest_face_pair

        pair = _closest_face_pair(cage.Vn, cage.F, h / 10)
        if pair is not None:
            g, x = pair[0], cage.norm.from_unit(pair[1][None])[0]
            where = (f"; two of its faces come within {g:.1e} of each other (unit-box units, as h) near "
                     f"({x[0]:.6g}, {x[1]:.6g}, {x[2]:.6g})")
    return VBCError(f"the interior mesh of harmonic / LBC coordinates at h={h:g} needs over {budget:,} "
                    f"vertices more than the cage's own{where}: quality meshing grades down to such a "
                    "part; widen it, use mvc or vbc (no interior mesh), or lift the cap with "
                    "interior_mesh(cage, h, max_vertices=N) in Python")


def _triangulate_2d(cage: Cage, h: float, budget: int | None = None):
    try:
        import triangle
    except ImportError:
        raise VBCError("2D interior meshing needs the 'triangle' package; "
                       "install it with: pip install vbc[meshing]") from None
    area = np.sqrt(3.0) / 4.0 * h * h
    cap = "" if budget is None else f"S{budget}"  # S: Triangle stops adding vertices there
    out = triangle.triangulate({"vertices": cage.Vn, "segments": cage.F}, f"pq30a{area:.12f}Q{cap}")
    Vn, T = np.asarray(out["vertices"], np.float64), np.asarray(out["triangles"], np.int64)
    if budget is not None and len(Vn) - len(cage.Vn) >= budget:
        raise _too_big(cage, h, budget)
    # Triangle meshes every region the segments enclose; holes (and the space between islands)
    # are dropped by the cage's winding number at the triangle centroids, then unused vertices
    T = T[cage.winding_number_unit(Vn[T].mean(1)) > 0.5]
    used = np.unique(T)
    remap = -np.ones(len(Vn), np.int64)
    remap[used] = np.arange(used.size)
    return Vn[used], remap[T]


def _tetrahedralize_tetgen(cage: Cage, h: float, budget: int | None = None):
    try:
        import tetgen
    except ImportError:
        raise VBCError("the 'tetgen' backend needs the tetgen package (AGPL TetGen inside); "
                       "install it with: pip install vbc[tetgen], or use backend='delaunay'") from None
    vol = h ** 3 / (6.0 * np.sqrt(2.0))
    tg = tetgen.TetGen(np.ascontiguousarray(cage.Vn), np.ascontiguousarray(cage.F, dtype=np.int32))
    try:
        with _quiet_stdout():
            # M: keep near-coplanar cage facets apart (merging them moves Steiner points off the cage)
            # S: TetGen stops adding vertices there
            out = tg.tetrahedralize(switches=f"pq1.5a{vol:.12g}MQ" + ("" if budget is None else f"S{budget}"))
    except RuntimeError as e:
        raise VBCError(f"TetGen failed to tetrahedralize the cage ({e}); check that it is a closed, "
                       "non-self-intersecting surface or use backend='delaunay'") from None
    Vt, T = np.asarray(out[0], np.float64), np.asarray(out[1], np.int64)
    if budget is not None and len(Vt) - len(cage.Vn) >= budget:
        raise _too_big(cage, h, budget)
    from ..geometry.cage import mesh_report

    if mesh_report(cage.F, cage.n_vertices)["components"] > 1:
        # TetGen fills every region the facets bound, cavities too (a shell inside a shell): keep
        # the tetrahedra inside the cage (the facets are kept, so each lies wholly on one side)
        from ..geometry.predicates import inside_winding_3d

        inside = inside_winding_3d(Vt[T].mean(axis=1), cage.Vn, cage.F) >= 0.5
        if not inside.all():
            T = T[inside]
            used = np.unique(T)
            remap = np.full(len(Vt), -1, np.int64)
            remap[used] = np.arange(len(used))
            Vt, T = Vt[used], remap[T]
    return Vt, T


def _tetrahedralize_delaunay(cage: Cage, h: float):
    from scipy.spatial import Delaunay

    Vn, F = cage.Vn, cage.F
    pts = [Vn]
    # face samples on a barycentric grid of spacing ~h (edges shared by faces are deduplicated)
    for f in F:
        a, b, c = Vn[f]
        L = max(np.linalg.norm(b - a), np.linalg.norm(c - b), np.linalg.norm(a - c))
        s = max(1, int(np.ceil(L / h)))
        i, j = np.meshgrid(np.arange(s + 1), np.arange(s + 1), indexing="ij")
        ok = (i + j) <= s
        u, v = i[ok] / s, j[ok] / s
        pts.append(a + np.outer(u, b - a) + np.outer(v, c - a))
    # interior: a body-centred cubic lattice, kept clear of the boundary
    lo, hi = Vn.min(0), Vn.max(0)
    axes = [np.arange(lo[k] + h / 2, hi[k], h) for k in range(3)]
    G = np.stack(np.meshgrid(*axes, indexing="ij"), -1).reshape(-1, 3)
    G = np.concatenate([G, G + h / 2])
    # a seeded jitter breaks the lattice's co-spherical degeneracies (flat Delaunay slivers)
    G = G + np.random.default_rng(0).uniform(-0.05 * h, 0.05 * h, G.shape)
    if len(G):
        inside = cage.winding_number_unit(G) > 0.5
        G = G[inside]
        G = G[cage.boundary_distance_unit(G) > 0.45 * h]
        if cage.domain == "hull" and len(G):  # interior cloud points are mesh vertices too
            from scipy.spatial import cKDTree

            G = G[cKDTree(Vn).query(G)[0] > 0.45 * h]
        pts.append(G)
    P = np.concatenate(pts)
    # dedupe exactly repeated samples (shared edges), keeping the cage vertices first
    _, first = np.unique(np.round(P, 12), axis=0, return_index=True)
    P = P[np.sort(first)]
    tri = Delaunay(P, qhull_options="Qbb Qc Qz Q12")
    T = tri.simplices.astype(np.int64)
    X = P[T]
    vol = np.abs(np.linalg.det(np.swapaxes(X[:, 1:] - X[:, :1], 1, 2))) / 6.0
    T = T[vol > 1e-14]
    cent = P[T].mean(1)
    T = T[cage.winding_number_unit(cent) > 0.5]
    used = np.unique(T)
    remap = -np.ones(len(P), np.int64)
    remap[used] = np.arange(used.size)
    return P[used], remap[T]


def _orient(Vn: np.ndarray, T: np.ndarray) -> np.ndarray:
    X = Vn[T]
    det = np.linalg.det(np.swapaxes(X[:, 1:] - X[:, :1], 1, 2))
    T = T.copy()
    neg = det < 0
    T[neg, 0], T[neg, 1] = T[neg, 1], T[neg, 0].copy()
    return T


def _boundary_vertices(T: np.ndarray, n: int, d: int) -> np.ndarray:
    """Vertices of the facets that belong to one simplex only."""
    facets = np.concatenate([np.delete(T, k, axis=1) for k in range(d + 1)])
    facets = np.sort(facets, axis=1)
    u, cnt = np.unique(facets, axis=0, return_counts=True)
    return np.unique(u[cnt == 1].ravel())


def _boundary_values(cage: Cage, P: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """PL boundary values (p, K) of points on the cage boundary and their distances to it."""
    Vn, F, K = cage.Vn, cage.F, cage.n_vertices
    W = np.zeros((len(P), K))
    if len(P) == 0:
        return W, np.zeros(0)
    if cage.dim == 2:
        a, b = Vn[F[:, 0]], Vn[F[:, 1]]  # (E, 2)
        ab = b - a
        t = np.einsum("pek,ek->pe", P[:, None, :] - a[None], ab) / np.einsum("ek,ek->e", ab, ab)
        t = np.clip(t, 0.0, 1.0)
        Q = a[None] + t[..., None] * ab[None]
        dist = np.linalg.norm(P[:, None, :] - Q, axis=-1)
        e = dist.argmin(1)
        r = np.arange(len(P))
        te = t[r, e]
        np.add.at(W, (r, F[e, 0]), 1.0 - te)
        np.add.at(W, (r, F[e, 1]), te)
        return W, dist[r, e]
    bary, dist = _closest_on_triangles(P, Vn[F[:, 0]], Vn[F[:, 1]], Vn[F[:, 2]])
    f = dist.argmin(1)
    r = np.arange(len(P))
    for k in range(3):
        np.add.at(W, (r, F[f, k]), bary[r, f, k])
    return W, dist[r, f]


def _closest_on_triangles(P, A, B, C, chunk: int = 4096):
    """Barycentrics (p, m, 3) of the closest points on m triangles and distances (p, m)."""
    out_b = np.empty((len(P), len(A), 3))
    out_d = np.empty((len(P), len(A)))
    for s in range(0, len(P), chunk):
        X = P[s:s + chunk, None, :]
        ab, ac = (B - A)[None], (C - A)[None]
        n = np.cross(ab, ac)
        nn = np.einsum("pmk,pmk->pm", n, n)
        # barycentrics of the projection onto the plane
        ap = X - A[None]
        v = np.einsum("pmk,pmk->pm", np.cross(ap, ac), n) / nn
        w = np.einsum("pmk,pmk->pm", np.cross(ab, ap), n) / nn
        bary = np.stack([1 - v - w, v, w], -1)
        inside = (bary >= 0).all(-1)
        best_b = np.where(inside[..., None], bary, 0.0)
        best_d = np.where(inside, np.abs(np.einsum("pmk,pmk->pm", ap, n)) / np.sqrt(nn), np.inf)
        # otherwise the closest point is on an edge
        corners = (A, B, C)
        for i in range(3):
            j = (i + 1) % 3
            a, b = corners[i][None], corners[j][None]
            e = b - a
            t = np.clip(np.einsum("pmk,pmk->pm", X - a, e) / np.einsum("pmk,pmk->pm", e, e), 0, 1)
            d = np.linalg.norm(X - (a + t[..., None] * e), axis=-1)
            better = (~inside) & (d < best_d)
            bb = np.zeros(best_b.shape)
            bb[..., i] = 1 - t
            bb[..., j] = t
            best_b = np.where(better[..., None], bb, best_b)
            best_d = np.where(better, d, best_d)
        out_b[s:s + chunk] = best_b
        out_d[s:s + chunk] = best_d
    return out_b, out_d


def _covers_volume(cage: Cage, Vn: np.ndarray, T: np.ndarray) -> bool:
    X = Vn[T]
    vol = np.abs(np.linalg.det(np.swapaxes(X[:, 1:] - X[:, :1], 1, 2))).sum() / 6.0
    cv = abs(cage.volume()) * cage.norm.scale ** 3
    return abs(vol - cv) <= 1e-9 * max(cv, 1e-12)


def _match_cage_vertices(cage: Cage, Vn: np.ndarray, missing_ok: bool = False) -> np.ndarray:
    """Mesh vertex of each cage vertex (copies share one); -1 for one outside the mesh (a vertex
    of a 'winding' cage where the winding number is below 1/2, with ``missing_ok``)."""
    from scipy.spatial import cKDTree

    d, i = cKDTree(Vn).query(cage.Vn)
    i = i.astype(np.int64)
    if d.max() > 1e-9:
        if not missing_ok:
            raise VBCError("internal meshing error: a cage vertex is missing from the interior mesh")
        i[d > 1e-9] = -1
    return i


class VertexDelaunayCoordinates:
    """Piecewise-linear coordinates on a Delaunay tetrahedralization of the distinct cage vertices.

    Valid generalized barycentric coordinates in the convex hull of the cage vertices
    (non-negative, partition of unity, linear reproduction, ``W(v_j) = e_j`` with the first-copy
    rule for duplicates), though only C0: the Dirichlet values of the mesh-based methods where the
    mesh boundary leaves the cage faces, and their values at domain points outside the mesh.
    Points outside the hull get the nearest tetrahedron's clamped barycentrics.
    Called with points in the unit frame; returns (n, K).
    """

    def __init__(self, cage: Cage):
        from scipy.spatial import Delaunay, QhullError

        self.cage = cage
        self.keep = cage.distinct
        P = cage.Vn[self.keep]
        try:
            tri = Delaunay(P, qhull_options="Qbb Qc Qz Q12")
        except QhullError:
            raise VBCError("the cage vertices are coplanar (no volume); a 3D cage needs vertices that span "
                           "a volume") from None
        S = tri.simplices.astype(np.int64)
        X = P[S]
        E = np.swapaxes(X[:, 1:] - X[:, :1], 1, 2)
        ok = np.abs(np.linalg.det(E)) > 1e-14
        self.tri, self.S, self.origin = tri, S, X[:, 0]
        self.Ainv = np.zeros_like(E)
        self.Ainv[ok] = np.linalg.inv(E[ok])
        self.ok = ok

    def _bary(self, Xn: np.ndarray, s: np.ndarray) -> np.ndarray:
        b = np.einsum("pij,pj->pi", self.Ainv[s], Xn - self.origin[s])
        return np.concatenate([1.0 - b.sum(1, keepdims=True), b], axis=1)

    def __call__(self, Xn) -> np.ndarray:
        Xn = np.atleast_2d(np.asarray(Xn, dtype=np.float64))
        s = self.tri.find_simplex(Xn)
        s = np.where(s >= 0, s, 0)
        B = self._bary(Xn, s)
        bad = np.flatnonzero(~self.ok[s] | (B.min(1) < -1e-12) | ~np.isfinite(B).all(1))
        good = np.flatnonzero(self.ok)
        for p in bad:  # outside the hull, or found in a flat sliver: best non-degenerate simplex
            Bp = self._bary(np.repeat(Xn[p:p + 1], good.size, 0), good)
            j = int(np.argmax(Bp.min(1)))
            s[p], B[p] = good[j], Bp[j]
        B = np.clip(B, 0.0, None)
        B /= B.sum(1, keepdims=True)
        W = np.zeros((len(Xn), self.cage.n_vertices))
        rows = np.repeat(np.arange(len(Xn)), B.shape[1])
        np.add.at(W, (rows, self.keep[self.S[s]].ravel()), B.ravel())
        return W


class MeshCoordinates:
    """Coordinates stored at the vertices of an interior mesh, evaluated by P1 interpolation.

    Base of :class:`~vbc.baselines.harmonic.HarmonicCoordinates` and
    :class:`~vbc.baselines.lbc.LocalBarycentricCoordinates` (a ``CoordinateFunction``).

    Attributes
    ----------
    cage : Cage
    mesh : InteriorMesh
    W_mesh : (n, K) float64 numpy array
        Coordinates at the mesh vertices, columns in cage-file vertex order.
    """

    name = "mesh"

    def __init__(self, mesh: InteriorMesh, W_mesh: np.ndarray):
        self.cage = mesh.cage
        self.mesh = mesh
        self.W_mesh = W_mesh

    def __call__(self, X) -> np.ndarray:
        """W (n, K) float64 at points X (n, d) in cage units (outside: nearest mesh simplex)."""
        from ..geometry.cage import check_points

        Xn = self.cage.norm.to_unit(check_points(X, self.cage.dim))
        if len(Xn) == 0:
            return np.zeros((0, self.cage.n_vertices))
        M = self.mesh
        if M.fallback is None:
            return M.interpolate(self.W_mesh, Xn)
        idx, B, inside = M.locate(Xn, return_inside=True)
        W = np.einsum("pc,pck->pk", B, self.W_mesh[M.T[idx]])
        if not inside.all():  # domain points outside the mesh (along openings)
            W[~inside] = M.fallback(Xn[~inside])
        from scipy.spatial import cKDTree

        dist, j = cKDTree(self.cage.Vn).query(Xn)
        at = dist <= 1e-12  # cage vertices (possibly outside the carved mesh): exactly e_(first copy)
        if at.any():
            W[at] = self.cage.lagrange_matrix()[j[at]]
        return W
