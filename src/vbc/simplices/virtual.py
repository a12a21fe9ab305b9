"""The set of virtual simplices a VBC model mixes: enumeration + pruning + coverage."""
from __future__ import annotations

import math
import time
from dataclasses import asdict, dataclass, replace

import numpy as np

from ..errors import VBCError
from ..geometry.cage import Cage, check_points
from ..geometry.sampling import sample_inside
from ..progress import Progress
from .enumerate import corners_and_boundary, interior_simplices
from .locate import CONTAIN_TOL, SNAP_TOL, SimplexLocator
from .gaps import gap_probes
from .prune import hole_probes
from .search import SimplexSearch, check_memory

DEFAULT_MAX_PER_VERTEX = {2: 28, 3: 80}
DEFAULT_COVERAGE = 5
DEFAULT_COVERAGE_SAMPLES = {2: 20000, 3: 20000}
HOLE_VOLUME_SAMPLES = {2: 20000, 3: 100000}
"""Volume hole probes per round: interior samples jittered by their spacing ..."""
HOLE_PROBES_PER_VERTEX = {2: 200, 3: 1000}
"""... and at least this many per cage vertex (bigger cages have more, smaller holes)."""
HOLE_PROBES_PER_FACE = 4
HOLE_ROUNDS = 4
GAP_ROUNDS = 4
"""Rounds of exact gap probes after the random ones (:mod:`vbc.simplices.gaps`)."""
HOLE_SEARCH_VERTICES = 8
"""A hole probe is searched for at its nearest this many cage vertices (then given up: probes
just beyond faces near the boundary can lie where no interior simplex goes, and a search over
every vertex for each would take minutes)."""
THIN_HEIGHT = 2.0
"""Where the search has no interior simplex for a point to cover (:func:`_search_cover`), a second
search keeps simplices down to this many times the tests' tolerance ``tol`` in height: the
default ``min_height`` (1e-5) leaves a part of the cage thinner than that (a spike, a slot) with
no simplex at all."""
BOUNDARY_SAMPLES = {2: np.array([[0.5, 0.5], [0.95, 0.05], [0.05, 0.95]]),
                    3: np.array([[1 / 3, 1 / 3, 1 / 3], [0.9, 0.05, 0.05], [0.05, 0.9, 0.05], [0.05, 0.05, 0.9],
                                 [0.5, 0.5, 0.0], [0.0, 0.5, 0.5], [0.5, 0.0, 0.5]])}
"""Barycentric points on each cage edge (2D) / face (3D) that the boundary round checks."""
SEARCH_METHOD = ("search by increasing longest edge, exact test of each candidate with an unsaturated "
                 "corner (vbc.simplices.search)")


@dataclass
class SimplexStats:
    """Counts like the paper's Table 2, plus how they were obtained."""

    dim: int
    cage_vertices: int
    possible: int
    interior: int | None
    """Every interior simplex, counted only on request (``count_interior``): the search finds the
    kept ones without enumerating them all."""
    used: int
    pruned: int
    coverage_added: int
    uncoverable_points: int
    candidates_tested: int
    interior_method: str
    seconds: float
    max_per_vertex: int
    coverage: int
    tol: float
    min_height: float
    interior_found: int = 0
    """Interior simplices the search classified on its way (a lower bound on ``interior``)."""
    unsaturated: int = 0
    """Cage vertices with fewer than M_p incident interior simplices (they keep all of theirs)."""
    search_seconds: float = 0.0
    """Of ``seconds``: the edge tests and the search for the pruned set (the rest is coverage)."""

    def as_dict(self) -> dict:
        return asdict(self)


@dataclass
class VirtualSimplices:
    """Kept virtual simplices of a cage.

    simplices : (s, d+1) int64 cage-vertex indices (file order), corners sorted
    """

    cage: Cage
    simplices: np.ndarray
    stats: SimplexStats

    @property
    def corners_unit(self) -> np.ndarray:
        """(s, d+1, d) corners in the unit frame."""
        return self.cage.Vn[self.simplices]

    def locator(self, device="cpu", **kw) -> SimplexLocator:
        return SimplexLocator(self.corners_unit, device=device, **kw)


MAX_COUNT = 2**31 - 1
"""Largest M_p / M_c accepted (the numba kernels index in int64; more is no different)."""
MAX_COVERAGE_SAMPLES = 100_000_000
"""Largest number of coverage samples (2.4 GB of 3D points)."""


def build_virtual_simplices(cage: Cage, mesh_vertices: np.ndarray | None = None,
                            max_per_vertex: int | None = None, coverage: int = DEFAULT_COVERAGE,
                            coverage_samples: int | None = None, seed: int = 0,
                            tol: float = 1e-7, min_height: float = 1e-5, count_interior: bool = False,
                            progress: bool | Progress = False) -> VirtualSimplices:
    """Find the pruned interior simplices (min longest edge), then ensure coverage (Algorithm 1).

    Parameters
    ----------
    mesh_vertices : (n, d) array in user units, optional
        Vertices of an interior mesh that must be covered too.
    max_per_vertex : int
        M_p (default 28 in 2D, 80 in 3D).
    coverage : int
        M_c: simplices added per uncovered point (0 disables the coverage step).
    coverage_samples : int
        Interior samples checked for coverage (default 20k).
    count_interior : bool
        Also enumerate every interior simplex, for the count of the paper's Table 2 (O(K^(d+1))
        candidates: small cages only). The kept set does not depend on it.
    progress : bool or :class:`~vbc.progress.Progress`
        Progress on stderr once the build has run 2 s (or the given job's progress: from its start).

    The pruned set is found by :class:`~vbc.simplices.search.SimplexSearch` without enumerating
    every interior simplex (it equals pruning the full enumeration). After the samples of
    Algorithm 1, rounds of hole probes (points just outside every kept simplex face, and the interior
    samples jittered by their spacing) add simplices until a round finds no uncovered probe inside the domain:
    sampling alone left the armadillo with small holes deep inside. Then rounds of exact gap probes
    (:mod:`vbc.simplices.gaps`: every face of a kept simplex minus what the others cover beyond
    it) cover what random probes pass over: gaps flat against a face, up to 17 in 1,000,000
    interior points of a sphere, a torus or a 1,000-vertex polygon, none after them
    (bench/bench_coverage.md).
    """
    if not isinstance(cage, Cage):
        raise VBCError(f"build_virtual_simplices needs a Cage (vbc.read_cage(path) or vbc.make_cage(V, F)), "
                       f"got {type(cage).__name__}")
    from ..training.config import check_int, check_positive, check_seed

    check_seed(seed)
    if max_per_vertex is not None:
        check_int("max_per_vertex", max_per_vertex, 1, MAX_COUNT, flag="--max-per-vertex")
    check_int("coverage", coverage, 0, MAX_COUNT, flag="--coverage")
    if coverage_samples is not None:
        check_int("coverage_samples", coverage_samples, 0, MAX_COVERAGE_SAMPLES, flag="--samples")
    for name, value, hi in (("tol", tol, 1e-3), ("min_height", min_height, 0.1)):
        check_positive(name, value, flag=f"build_virtual_simplices' {name}")  # API only: no CLI flag
        if value > hi:  # relative to the cage's size: more refuses every simplex, blaming the cage
            raise VBCError(f"{name}={value!r}: give a tolerance in (0, {hi:g}] of the cage's size")
    if mesh_vertices is not None:  # as points are checked; outside ones are named, not blamed on the cage
        mesh_vertices = check_points(mesh_vertices, cage.dim, what="mesh vertices")
        cage.require_inside(mesh_vertices)
    return _build(cage, mesh_vertices, max_per_vertex, coverage, coverage_samples, seed, tol, min_height,
                  count_interior, progress)


def _build(cage: Cage, mesh_vertices, max_per_vertex, coverage, coverage_samples, seed, tol, min_height,
           count_interior, progress) -> VirtualSimplices:
    """:func:`build_virtual_simplices` on arguments it has checked."""
    if cage.n_merged:  # exact duplicates: simplices of the distinct vertices, file indices
        merged, keep = cage.merged()
        vs = _build(merged, mesh_vertices, max_per_vertex, coverage, coverage_samples, seed, tol, min_height,
                    count_interior, progress)
        return VirtualSimplices(cage=cage, simplices=keep[vs.simplices],  # keep increases: corners stay sorted
                                stats=replace(vs.stats, cage_vertices=cage.n_vertices))
    t0 = time.perf_counter()
    d = cage.dim
    Mp = DEFAULT_MAX_PER_VERTEX[d] if max_per_vertex is None else int(max_per_vertex)
    check_memory(cage.n_vertices, d)
    bar = progress if isinstance(progress, Progress) else Progress(bool(progress))
    Vt, Ft = corners_and_boundary(cage)  # the cage's vertices, then any domain mesh's
    search = SimplexSearch(Vt, Ft, winding=cage.winding_domain, tol=tol, min_height=min_height,
                           progress=bar, n_corners=cage.n_vertices)
    res = search.pruned(Mp)
    t_search = time.perf_counter() - t0
    if len(res.simplices) == 0:
        raise VBCError(f"no virtual simplex fits inside this cage: every simplex of its vertices is flatter than "
                       f"{min_height:g} of the cage's size or leaves the cage (a very thin cage, or one like "
                       "Schoenhardt's polyhedron); thicken or refine the cage")
    kept = res.simplices
    n_pruned = len(kept)
    rng = np.random.default_rng(seed)
    ns = DEFAULT_COVERAGE_SAMPLES[d] if coverage_samples is None else int(coverage_samples)
    with bar.phase("simplices: coverage samples"):
        base = sample_inside(cage, max(ns, DEFAULT_COVERAGE_SAMPLES[d]), rng)  # also the probes' seed points
    pts = [base[:ns]]
    if mesh_vertices is not None and len(mesh_vertices):
        pts.append(cage.norm.to_unit(mesh_vertices))
    pts = np.concatenate(pts)
    kept, added, impossible = _cover(search, cage, kept, pts, coverage, bar, "simplices: coverage")
    b_left = np.zeros(0, np.int64)  # boundary points in no simplex
    if coverage > 0 and cage.domain != "mesh":  # before the rounds, which then fill in around it
        with bar.phase("simplices: cage boundary"):
            b_points, b_owner = boundary_points(cage)
            kept, more, b_left = _cover_boundary(search, cage, kept, b_points, coverage)
        added += more
    # volume probes: the interior samples jittered by about their spacing (near-uniform in the
    # domain; few land outside, so few need the inside test)
    h = (abs(cage.volume()) * cage.norm.scale ** d / len(base)) ** (1.0 / d)
    n_probe = max(HOLE_VOLUME_SAMPLES[d], HOLE_PROBES_PER_VERTEX[d] * cage.n_vertices)
    # faces of kept simplices known to have nothing uncovered beyond them inside the domain (adding
    # simplices only covers more, so such a face needs no second look), and the cage's faces, which
    # have the outside beyond them
    done: set = set()
    on_cage = set() if cage.domain == "mesh" else {tuple(f) for f in np.sort(cage.F, axis=1)}
    faces = None if cage.domain == "mesh" else cage.F  # faces on the boundary need no probes
    for r in range(HOLE_ROUNDS if coverage > 0 else 0):  # random probes: cheap, most holes
        with bar.phase(f"simplices: holes {r + 1} (probes)"):
            jitter = base[rng.integers(0, len(base), n_probe)] + h * rng.standard_normal((n_probe, d))
            probes = np.concatenate([hole_probes(cage.Vn, kept, rng, HOLE_PROBES_PER_FACE, cage_faces=faces),
                                     jitter])
        kept, more, _ = _cover(search, cage, kept, probes, coverage, bar, f"simplices: holes {r + 1}",
                               max_vertices=HOLE_SEARCH_VERTICES)
        added += more
        if more == 0:
            break
    for r in range(GAP_ROUNDS if coverage > 0 else 0):  # then every face's exact gaps: the rest
        with bar.phase(f"simplices: gaps {r + 1} (faces)"):
            gaps, done = _gap_round(cage, kept, rng, done, on_cage)
        kept, more, _ = _cover(search, cage, kept, gaps, coverage, bar, f"simplices: gaps {r + 1}",
                               max_vertices=HOLE_SEARCH_VERTICES)
        added += more
        if more == 0:
            break
    notes = []  # the build's warnings
    with bar.phase("simplices: coverage check"):
        if b_left.size:  # still in no simplex after the rounds?
            b_left = b_left[_uncovered(cage, kept, b_points[b_left])]
            if b_left.size:
                notes.append(_boundary_warning(cage, b_points, b_owner, b_left, search))
        if cage.domain == "mesh" and coverage > 0:
            _require_domain_covered(cage, kept, base)
        if mesh_vertices is not None and len(mesh_vertices) and coverage > 0:
            _require_mesh_covered(cage, kept, cage.norm.to_unit(mesh_vertices))
    if impossible:
        notes.append(
            f"{impossible} of {len(pts)} interior samples lie in no virtual simplex of cage vertices inside the "
            "domain (where the cage's faces cross each other or leave openings); coordinates are undefined "
            "there, and eval / bind refuse such points")
    if notes:
        import warnings

        from ..errors import VBCWarning

        for note in notes:
            warnings.warn(VBCWarning(note), stacklevel=2)
    interior = None
    if count_interior:
        with bar.phase("simplices: every interior simplex (--count-interior)"):
            interior = interior_simplices(cage, tol=tol, min_height=min_height).interior
    stats = SimplexStats(
        dim=d, cage_vertices=cage.n_vertices, possible=math.comb(cage.n_vertices, d + 1), interior=interior,
        used=len(kept), pruned=n_pruned, coverage_added=added, uncoverable_points=impossible,
        candidates_tested=search.tested, interior_method=SEARCH_METHOD, seconds=time.perf_counter() - t0,
        max_per_vertex=Mp, coverage=coverage, tol=tol, min_height=min_height,
        interior_found=res.interior_found, unsaturated=res.unsaturated, search_seconds=t_search)
    return VirtualSimplices(cage=cage, simplices=kept, stats=stats)


def _cover(search: SimplexSearch, cage: Cage, kept: np.ndarray, points: np.ndarray, per_point: int,
           bar: Progress, desc: str, max_vertices: int | None = None):
    """Add simplices so that every point (unit frame) inside the domain lies in a kept one.

    Returns (kept (s, d+1) in lexicographic order, number added, number of points in the domain
    or not that no interior simplex covers)."""
    kept = np.unique(kept, axis=0)
    if len(points) == 0 or per_point <= 0:
        return kept, 0, 0
    import torch

    with bar.phase(f"{desc} (locating {len(points):,} points)"):
        loc = SimplexLocator(cage.Vn[kept], dtype=torch.float64)
        X = np.ascontiguousarray(points, dtype=np.float64)
        # covered = inside a kept simplex up to round-off (not merely within the snap band, where
        # W V = x would hold only to the band's width)
        unc = np.flatnonzero(~loc.covered(torch.as_tensor(X), CONTAIN_TOL).numpy())
        if unc.size == 0:
            return kept, 0, 0
        inside = cage.winding_number_unit(X[unc]) > 0.5
        # outside the domain: fine when within the snap band of a kept simplex (on the boundary up
        # to rounding; inference takes the nearest simplices there), else in no interior simplex
        out = unc[~inside]
        outside = int((~loc.covered(torch.as_tensor(X[out]), SNAP_TOL).numpy()).sum()) if out.size else 0
    pbar = bar(total=int(inside.sum()), desc=desc)
    new, none = _search_cover(search, cage, kept, X[unc[inside]], per_point, progress=pbar,
                              max_vertices=max_vertices)
    pbar.close()
    if not new:
        return kept, 0, outside + none
    allk = np.unique(np.concatenate([kept] + new), axis=0)
    return allk, len(allk) - len(kept), outside + none


def boundary_points(cage: Cage) -> tuple[np.ndarray, np.ndarray]:
    """Points (n, d) of the cage's own boundary, unit frame: its vertices in the domain (on a
    face, or inside it: a point cloud's inner points; not a vertex that only a cancelled fold
    used), then :data:`BOUNDARY_SAMPLES` on each edge (2D) / face (3D); and (n,) which vertex
    (>= 0) or face (-1 - face index) each is on."""
    Vn, F = cage.Vn, cage.F
    B = BOUNDARY_SAMPLES[cage.dim]
    verts = np.zeros(len(Vn), bool)
    verts[F.ravel()] = True
    if not verts.all():
        rest = np.flatnonzero(~verts)
        verts[rest[cage.winding_number_unit(Vn[rest]) > 0.5]] = True
    verts = np.flatnonzero(verts)
    on_faces = np.einsum("sc,fcd->fsd", B, Vn[F]).reshape(-1, cage.dim) if len(F) else np.zeros((0, cage.dim))
    owner = np.concatenate([verts, -1 - np.repeat(np.arange(len(F)), len(B))])
    return np.concatenate([Vn[verts], on_faces]), owner


def _cover_boundary(search: SimplexSearch, cage: Cage, kept: np.ndarray, P: np.ndarray, per_point: int):
    """Cover the cage's own vertices and points on its edges / faces, P (n, d) of
    :func:`boundary_points`: interior samples seldom land in a thin part (a spike a few 1e-6 wide
    has 1e-6 of the area), so such a part could pass the build with no simplex and be refused
    later by ``eval``. Points on the boundary are not inside by the winding number, so unlike
    :func:`_cover` this takes them all. Returns (kept, number added, indices of P still in no
    simplex)."""
    unc = _uncovered(cage, kept, P)
    if unc.size == 0:
        return kept, 0, unc
    n0 = len(kept)
    new, _ = _search_cover(search, cage, kept, P[unc], per_point, max_vertices=HOLE_SEARCH_VERTICES)
    if new:
        kept = np.unique(np.concatenate([kept] + new), axis=0)
        unc = unc[_uncovered(cage, kept, P[unc])]
    return kept, len(kept) - n0, unc


def _thin_height(search: SimplexSearch) -> float:
    """The least height of the second search's simplices: :data:`THIN_HEIGHT` times ``tol``."""
    return THIN_HEIGHT * search.tol


def _search_cover(search: SimplexSearch, cage: Cage, kept: np.ndarray, X: np.ndarray, per_point: int,
                  progress=None, max_vertices: int | None = None) -> tuple[list[np.ndarray], int]:
    """``search.cover(X, ...)``, then the points it found no interior simplex for once more with
    :meth:`SimplexSearch.thinner`: a thin part of the cage (a spike or slot narrower than
    ``min_height``) holds only thin simplices, whose barycentrics are as exact in float64.
    Returns (simplices to add, number of points still in none)."""
    new, none = search.cover(X, per_point, progress=progress, max_vertices=max_vertices)
    if none == 0 or _thin_height(search) >= search.min_height:
        return new, none
    allk = np.unique(np.concatenate([kept] + new), axis=0)
    left = _uncovered(cage, allk, X)
    if left.size == 0:
        return new, 0
    # a point of a part thinner than min_height lies within min_height of the boundary; the
    # others (near an opening, say) would only be searched in vain a second time
    thin_part = cage.boundary_distance_unit(X[left]) < search.min_height
    if not thin_part.any():
        return new, int(left.size)
    thin = search.thinner(_thin_height(search))
    more, none = thin.cover(X[left[thin_part]], per_point, max_vertices=max_vertices)
    return new + more, none + int((~thin_part).sum())


def _boundary_warning(cage: Cage, P: np.ndarray, owner: np.ndarray, left: np.ndarray,
                      search: SimplexSearch) -> str:
    """The build's warning for boundary points P[left] that no kept simplex covers."""
    verts = owner[left][owner[left] >= 0]
    faces = np.unique(-1 - owner[left][owner[left] < 0])
    first = cage.norm.from_unit(P[left[:1]])[0]
    noun = "edges" if cage.dim == 2 else "faces"
    thinnest = min(search.min_height, _thin_height(search))
    return (f"{len(verts)} of the cage's {cage.n_vertices} vertices and points on {len(faces)} of its "
            f"{len(cage.F)} {noun} lie in no virtual simplex (first at "
            f"{np.array2string(first, precision=6, separator=', ')}): a part of the cage too thin for a "
            f"simplex of its vertices (under {thinnest:g} of its size), a flat fin, or an opening; "
            "eval / bind refuse points there")


def _gap_round(cage: Cage, kept: np.ndarray, rng: np.random.Generator, done: set,
               on_cage: set) -> tuple[np.ndarray, set]:
    """Probes (p, d) inside the domain just beyond the uncovered parts of the kept simplices'
    faces (:func:`vbc.simplices.gaps.gap_probes`), checking only the faces that are neither
    ``on_cage`` (sorted vertex tuples) nor ``done`` ((sorted vertex tuple, the vertex opposite):
    the side matters); returns them and ``done`` with the checked faces that have no such part."""
    d = cage.dim
    twinned = _twinned_faces(cage.Vn, kept)
    faces, keys = [], []
    for i in range(d + 1):
        for s, (f, o) in enumerate(zip(np.sort(np.delete(kept, i, axis=1), axis=1).tolist(), kept[:, i].tolist())):
            if twinned[s, i]:
                continue
            f = tuple(f)
            if f not in on_cage and (f, o) not in done:
                faces.append((s, i))
                keys.append((f, o))
    faces = np.array(faces, dtype=np.int64).reshape(-1, 2)
    P, owner, complete = gap_probes(cage.Vn, kept, faces, rng)
    inside = cage.winding_number_unit(P) > 0.5 if len(P) else np.zeros(0, bool)
    gappy = ~complete  # checked again next round unless every part of it was probed ...
    gappy[owner[inside]] = True  # ... and lies outside the domain
    done = done | {k for k, g in zip(keys, gappy) if not g}
    _, first = np.unique(owner[inside], return_index=True)  # one probe per face: its simplices cover the rest
    return P[inside][first], done


def _twinned_faces(Vn: np.ndarray, kept: np.ndarray) -> np.ndarray:
    """(s, d+1) bool: the face of kept simplex s opposite corner i is also a face of a kept simplex
    on its other side, which covers everything just beyond it (most faces in a big kept set)."""
    s, d1 = kept.shape
    K = int(kept.max()) + 1
    key = np.zeros((s, d1), np.int64)
    side = np.zeros((s, d1), np.int8)
    for i in range(d1):
        F = np.sort(np.delete(kept, i, axis=1), axis=1)
        for j in range(d1 - 1):
            key[:, i] = key[:, i] * K + F[:, j]
        E = Vn[F[:, 1:]] - Vn[F[:, :1]]  # (s, d, d) edges from the first corner
        M = np.concatenate([E, (Vn[kept[:, i]] - Vn[F[:, 0]])[:, None]], axis=1)  # the opposite corner last
        side[:, i] = np.sign(np.linalg.det(M)).astype(np.int8)
    k, sd = key.ravel(), side.ravel()
    both = np.intersect1d(k[sd > 0], k[sd < 0])
    return np.isin(k, both).reshape(s, d1)


def _uncovered(cage: Cage, kept: np.ndarray, Xn: np.ndarray) -> np.ndarray:
    """Indices of the unit-frame points Xn (n, d) in no kept simplex (beyond the snap band)."""
    import torch

    loc = SimplexLocator(cage.Vn[kept], dtype=torch.float64)
    return np.flatnonzero(~loc.covered(torch.as_tensor(np.ascontiguousarray(Xn)), SNAP_TOL).numpy())


def _require_domain_covered(cage: Cage, kept: np.ndarray, samples: np.ndarray) -> None:
    """A separate domain mesh may reach where no simplex of cage vertices inside it goes (the
    cage's points do not span it): no valid coordinates exist there, so refuse with one line."""
    bad = _uncovered(cage, kept, samples).size
    if bad:
        raise VBCError(f"the cage's vertices do not span this domain: {bad} of {len(samples)} samples of it "
                       f"({100 * bad / len(samples):.2g}%) lie in no simplex of cage vertices inside it; add cage "
                       "points where the domain reaches beyond them (e.g. the domain mesh's own vertices)")


def _require_mesh_covered(cage: Cage, kept: np.ndarray, Xn: np.ndarray) -> None:
    """Every vertex of the interior mesh given to the build must lie in a kept simplex (else no
    coordinates exist there and binding the mesh fails later): refuse with one line."""
    bad = _uncovered(cage, kept, Xn)
    if bad.size:
        x = cage.norm.from_unit(Xn[bad[:1]])[0]
        raise VBCError(f"{bad.size} of {len(Xn)} mesh vertices lie in no virtual simplex of cage vertices inside "
                       f"the domain (vertex {bad[0]} at {np.array2string(x, precision=4, separator=', ')}): the "
                       "cage's faces cross each other or leave openings there; fix the cage there")
