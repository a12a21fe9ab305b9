"""Algorithm 1 of the paper: min-longest-edge pruning, then coverage of interior points."""
from __future__ import annotations

import numpy as np
import torch

from .locate import CONTAIN_TOL, SNAP_TOL, SimplexLocator


def longest_edge(corners: np.ndarray) -> np.ndarray:
    """(s,) longest edge length of simplices with corners (s, d+1, d)."""
    d1 = corners.shape[1]
    L = np.zeros(corners.shape[0])
    for i in range(d1):
        for j in range(i + 1, d1):
            L = np.maximum(L, np.linalg.norm(corners[:, i] - corners[:, j], axis=1))
    return L


def min_longest_edge(simplices: np.ndarray, Vn: np.ndarray, max_per_vertex: int) -> np.ndarray:
    """Indices into ``simplices`` (s, d+1): per cage vertex the ``max_per_vertex`` incident
    simplices with the shortest longest edge (ties: lower index first), united."""
    L = longest_edge(Vn[simplices])
    order = np.lexsort((np.arange(len(L)), L))  # increasing longest edge, stable
    keep = np.zeros(len(simplices), bool)
    taken = np.zeros(Vn.shape[0], np.int64)
    for s in order:
        for v in simplices[s]:
            if taken[v] < max_per_vertex:
                taken[v] += 1
                keep[s] = True
    return np.flatnonzero(keep)


def all_simplices_locator(simplices: np.ndarray, Vn: np.ndarray) -> SimplexLocator:
    """A coarse float64 grid over every interior simplex, for the few uncovered points (small
    memory); build it once and pass it to every :func:`ensure_coverage` call."""
    return SimplexLocator(Vn[simplices], dtype=torch.float64, pair_budget=1_000_000)


def ensure_coverage(simplices: np.ndarray, Vn: np.ndarray, kept: np.ndarray, points: np.ndarray,
                    per_point: int, snap: float = SNAP_TOL, full: SimplexLocator | None = None):
    """Add simplices so that every point (unit frame) lies in a kept one (Algorithm 1, part 2).

    For an uncovered point, take the interior simplices that contain it and have its closest
    cage vertex as a corner (the next closest if none do), and add the ``per_point`` with the
    shortest longest edge. Memory is that of the flat (point, containing simplex) pairs.

    Returns (kept indices, number added, number of points that no interior simplex covers).
    """
    if len(points) == 0 or per_point <= 0:
        return kept, 0, 0
    keep = np.zeros(len(simplices), bool)
    keep[kept] = True
    X = torch.as_tensor(points, dtype=torch.float64)
    loc = SimplexLocator(Vn[simplices[kept]], dtype=torch.float64)
    # covered = inside a kept simplex up to round-off (not merely within the snap band, where
    # W V = x would hold only to the band's width)
    unc = np.flatnonzero(~loc.covered(X, CONTAIN_TOL).numpy())
    if unc.size == 0:
        return kept, 0, 0
    full = full or all_simplices_locator(simplices, Vn)
    L = longest_edge(Vn[simplices])
    impossible = 0
    res = full.pairs(X[unc], None, snap)
    ptr, sid = res.ptr.numpy(), res.sid.numpy()
    covered_now = np.zeros(unc.size, bool)
    for r, p in enumerate(unc):
        if covered_now[r]:
            continue
        cont = sid[ptr[r]:ptr[r + 1]]
        if cont.size == 0:
            impossible += 1
            continue
        if keep[cont].any():
            covered_now[r] = True
            continue
        dist = np.linalg.norm(Vn - points[p], axis=1)
        for v in np.argsort(dist):
            inc = cont[(simplices[cont] == v).any(1)]
            if inc.size:
                pick = inc[np.lexsort((inc, L[inc]))][:per_point]
                keep[pick] = True
                break
        # later points covered by the new simplices need no further work
        hit = keep[sid[ptr[r]:]]
        if hit.any():
            rows = np.searchsorted(ptr, ptr[r] + np.flatnonzero(hit), side="right") - 1
            covered_now[rows] = True
    added = int(keep.sum()) - len(kept)
    return np.flatnonzero(keep), added, impossible


def hole_probes(simplices: np.ndarray, Vn: np.ndarray, kept: np.ndarray, rng: np.random.Generator,
                n_volume: int, per_face: int, eta: float = 1e-3,
                cage_faces: np.ndarray | None = None) -> np.ndarray:
    """Points (m, d), unit frame, that look for holes in the union of the kept simplices.

    A hole (an interior region no kept simplex covers) is bounded by faces of kept simplices, so
    it is probed from both sides: ``per_face`` random points just outside every face of every kept
    simplex (barycentric -eta on the opposite corner), and ``n_volume`` points uniform in the union
    of all interior simplices (each simplex picked in proportion to its volume). Probes may lie
    outside the cage; :func:`ensure_coverage` skips those, as no interior simplex contains them.
    Faces that are ``cage_faces`` (f, d) (cage boundary edges / triangles) are not probed.
    """
    d1 = simplices.shape[1]
    C = Vn[simplices]  # (s, d+1, d)
    out = []
    if per_face > 0 and len(kept):
        Ck = C[kept]
        s = len(kept)
        on_cage = set(map(tuple, np.sort(cage_faces, axis=1))) if cage_faces is not None else set()
        for i in range(d1):
            face = np.sort(np.delete(simplices[kept], i, axis=1), axis=1)
            inner = np.array([tuple(f) not in on_cage for f in face], bool)
            b = rng.dirichlet(np.ones(d1 - 1), size=(int(inner.sum()), per_face)) * (1 + eta)  # (s, m, d)
            others = np.delete(Ck[inner], i, axis=1)  # (s, d, d)
            P = np.einsum("smk,skx->smx", b, others) - eta * Ck[inner][:, None, i]
            out.append(P.reshape(-1, Vn.shape[1]))
    if n_volume > 0:
        E = C[:, 1:] - C[:, :1]
        vol = np.abs(np.linalg.det(E))
        pick = rng.choice(len(simplices), size=n_volume, p=vol / vol.sum())
        b = rng.dirichlet(np.ones(d1), size=n_volume)
        out.append(np.einsum("nk,nkx->nx", b, C[pick]))
    return np.concatenate(out) if out else np.zeros((0, Vn.shape[1]))
