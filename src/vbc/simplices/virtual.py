"""The set of virtual simplices a VBC model mixes: enumeration + pruning + coverage."""
from __future__ import annotations

import time
from dataclasses import asdict, dataclass

import numpy as np

from ..errors import VBCError
from ..geometry.cage import Cage
from ..geometry.sampling import sample_inside
from .enumerate import interior_simplices
from .locate import SimplexLocator
from .prune import all_simplices_locator, ensure_coverage, hole_probes, min_longest_edge

DEFAULT_MAX_PER_VERTEX = {2: 28, 3: 80}
DEFAULT_COVERAGE = 5
DEFAULT_COVERAGE_SAMPLES = {2: 20000, 3: 20000}
HOLE_VOLUME_SAMPLES = {2: 20000, 3: 100000}
HOLE_PROBES_PER_FACE = 4
HOLE_ROUNDS = 4


@dataclass
class SimplexStats:
    """Counts like the paper's Table 2, plus how they were obtained."""

    dim: int
    cage_vertices: int
    possible: int
    interior: int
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


def build_virtual_simplices(cage: Cage, mesh_vertices: np.ndarray | None = None,
                            max_per_vertex: int | None = None, coverage: int = DEFAULT_COVERAGE,
                            coverage_samples: int | None = None, seed: int = 0,
                            tol: float = 1e-7, min_height: float = 1e-5) -> VirtualSimplices:
    """Enumerate interior simplices, prune (min longest edge), ensure coverage (Algorithm 1).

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

    After the samples of Algorithm 1, rounds of :func:`~vbc.simplices.prune.hole_probes` (points
    just outside every kept simplex face and uniform in the union of all interior simplices) add
    simplices until a round finds no uncovered interior probe: sampling alone left the armadillo
    with small holes deep inside.
    """
    t0 = time.perf_counter()
    d = cage.dim
    Mp = DEFAULT_MAX_PER_VERTEX[d] if max_per_vertex is None else int(max_per_vertex)
    if Mp < 1 or coverage < 0:
        raise VBCError("--max-per-vertex must be >= 1 and --coverage >= 0")
    en = interior_simplices(cage, tol=tol, min_height=min_height)
    if len(en.simplices) == 0:
        raise VBCError("no virtual simplex fits inside this cage; it cannot be covered "
                       "(for example a Schoenhardt-like polyhedron); refine the cage")
    kept = min_longest_edge(en.simplices, cage.Vn, Mp)
    n_pruned = len(kept)
    rng = np.random.default_rng(seed)
    ns = DEFAULT_COVERAGE_SAMPLES[d] if coverage_samples is None else int(coverage_samples)
    pts = [sample_inside(cage, ns, rng)] if ns > 0 else []
    if mesh_vertices is not None and len(mesh_vertices):
        pts.append(cage.norm.to_unit(mesh_vertices))
    pts = np.concatenate(pts) if pts else np.zeros((0, d))
    full = all_simplices_locator(en.simplices, cage.Vn) if coverage > 0 else None
    kept, added, impossible = ensure_coverage(en.simplices, cage.Vn, kept, pts, coverage, full=full)
    for _ in range(HOLE_ROUNDS if coverage > 0 else 0):
        probes = hole_probes(en.simplices, cage.Vn, kept, rng, HOLE_VOLUME_SAMPLES[d], HOLE_PROBES_PER_FACE,
                             cage_faces=cage.F)
        kept, more, _ = ensure_coverage(en.simplices, cage.Vn, kept, probes, coverage, full=full)  # outside: skipped
        added += more
        if more == 0:
            break
    stats = SimplexStats(
        dim=d, cage_vertices=cage.n_vertices, possible=en.possible, interior=en.interior,
        used=len(kept), pruned=n_pruned, coverage_added=added, uncoverable_points=impossible,
        candidates_tested=en.tested, interior_method=en.method,
        seconds=time.perf_counter() - t0, max_per_vertex=Mp, coverage=coverage, tol=tol,
        min_height=min_height)
    return VirtualSimplices(cage=cage, simplices=en.simplices[kept], stats=stats)
