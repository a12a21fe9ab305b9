"""Algorithm 1 of the paper on an explicit simplex list (min-longest-edge pruning), and the probes
that look for holes in the kept set. The search in :mod:`vbc.simplices.search` finds the same
pruned set without the list."""
from __future__ import annotations

import numba as nb
import numpy as np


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
    kept_in_order = np.zeros(len(simplices), bool)
    greedy_keep(np.ascontiguousarray(simplices[order]), np.zeros(Vn.shape[0], np.int64), max_per_vertex,
                kept_in_order)
    return np.sort(order[kept_in_order])


@nb.njit(cache=True)
def greedy_keep(S, taken, Mp, keep):
    """The min-longest-edge rule over simplices S (n, d+1) given in key order: a simplex is kept
    (keep[s] = True) when one of its corners has taken fewer than Mp so far; each such corner
    counts it (``taken`` (K,) is updated, so a walk can call it chunk after chunk)."""
    for s in range(S.shape[0]):
        k = False
        for c in range(S.shape[1]):
            v = S[s, c]
            if taken[v] < Mp:
                taken[v] += 1
                k = True
        keep[s] = k


def hole_probes(Vn: np.ndarray, kept: np.ndarray, rng: np.random.Generator, per_face: int,
                eta: float = 1e-3, cage_faces: np.ndarray | None = None) -> np.ndarray:
    """Points (m, d), unit frame, just outside every face of the kept simplices (s, d+1).

    A hole (an interior region no kept simplex covers) is bounded by faces of kept simplices, so
    it is probed from there: ``per_face`` random points just outside every face of every kept
    simplex (barycentric -eta on the opposite corner). Probes may lie outside the domain; the
    coverage step skips those. Faces that are ``cage_faces`` (f, d) (cage boundary edges /
    triangles) are not probed.
    """
    d1 = kept.shape[1]
    out = [np.zeros((0, Vn.shape[1]))]
    if per_face > 0 and len(kept):
        Ck = Vn[kept]  # (s, d+1, d)
        on_cage = set(map(tuple, np.sort(cage_faces, axis=1))) if cage_faces is not None else set()
        for i in range(d1):
            face = np.sort(np.delete(kept, i, axis=1), axis=1)
            inner = np.array([tuple(f) not in on_cage for f in face], bool)
            b = rng.dirichlet(np.ones(d1 - 1), size=(int(inner.sum()), per_face)) * (1 + eta)  # (s, m, d)
            others = np.delete(Ck[inner], i, axis=1)  # (s, d, d)
            P = np.einsum("smk,skx->smx", b, others) - eta * Ck[inner][:, None, i]
            out.append(P.reshape(-1, Vn.shape[1]))
    return np.concatenate(out)
