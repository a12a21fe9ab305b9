"""Algorithm 1 of the paper: min-longest-edge pruning, then coverage of interior points."""
from __future__ import annotations

import numpy as np
import torch

from .locate import SimplexLocator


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


def ensure_coverage(simplices: np.ndarray, Vn: np.ndarray, kept: np.ndarray, points: np.ndarray,
                    per_point: int, tol: float = 1e-6):
    """Add simplices so that every point (unit frame) lies in a kept one (Algorithm 1, part 2).

    For an uncovered point, take the interior simplices that contain it and have its closest
    cage vertex as a corner (the next closest if none do), and add the ``per_point`` with the
    shortest longest edge.

    Returns (kept indices, number added, number of points that no interior simplex covers).
    """
    if len(points) == 0 or per_point <= 0:
        return kept, 0, 0
    keep = np.zeros(len(simplices), bool)
    keep[kept] = True
    X = torch.as_tensor(points, dtype=torch.float64)
    loc = SimplexLocator(Vn[simplices[kept]], dtype=torch.float64)
    unc = np.flatnonzero(~loc.query(X, tol).covered.numpy())
    if unc.size == 0:
        return kept, 0, 0
    # a coarse grid over all interior simplices (few queries: keep its memory small)
    full = SimplexLocator(Vn[simplices], dtype=torch.float64, pair_budget=1_000_000)
    L = longest_edge(Vn[simplices])
    impossible = 0
    res = full.query(X[unc], tol)
    idx, mask = res.idx.numpy(), res.mask.numpy()
    covered_now = np.zeros(unc.size, bool)
    for r, p in enumerate(unc):
        if covered_now[r]:
            continue
        cont = idx[r][mask[r]]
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
        # points covered by the new simplices need no further work
        newly = keep[idx[r:]] & mask[r:]
        covered_now[r:] |= newly.any(1)
    added = int(keep.sum()) - len(kept)
    return np.flatnonzero(keep), added, impossible
