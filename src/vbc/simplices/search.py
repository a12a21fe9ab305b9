"""Find the kept virtual simplices without enumerating every interior one (big cages).

Pruning (SPEC, Algorithm 1) keeps, per cage vertex, the M_p incident interior simplices with the
shortest longest edge (ties: lexicographic corner order); the kept set is the union over
vertices. Enumerating every interior simplex first (:func:`~vbc.simplices.enumerate.interior_simplices`)
costs O(K^(d+1)) candidates: the horse decimated to K = 254 did not fit in memory, K = 450 did
not finish. The kept set grows only linearly in K, so this module searches for it directly:

1. Every cage-vertex pair is tested once as an edge, by necessary conditions (no other vertex on
   it, no strict crossing of the boundary, midpoint not clearly outside): an invalid edge rules out
   every simplex built on it.
2. Valid edges are visited by increasing length (the order of the simplices' longest edges). The
   candidates whose longest edge is the current edge are built from shorter valid edges (a
   simplex is generated exactly once, by its longest edge) if a corner has not yet found its M_p,
   and of those only the ones the greedy would keep are classified, exactly, by the same kernels
   as the full enumeration (3D: through a memo of triangle tests; see
   :meth:`SimplexSearch._greedy_checked`). The search ends once every vertex has its M_p or the
   edges run out; a vertex that never finds M_p (few interior simplices touch it) is finished
   by the same walk, which keeps only candidates that touch it.
3. The result is exactly ``min_longest_edge(interior_simplices(cage))`` (a test checks it).

Coverage (:meth:`SimplexSearch.cover`) follows the same idea: for a point that no kept simplex covers,
the simplices incident to its closest cage vertex that contain it are listed by increasing
longest edge and classified in that order until M_c interior ones are found (the next closest
vertex if none is interior), as Algorithm 1 asks, without a list of every interior simplex.
"""
from __future__ import annotations

import math
import time
from dataclasses import dataclass

import numba as nb
import numpy as np

from ..chunked import WORK_PER_CALL, adaptive_slices, chunked
from ..errors import VBCError
from ..geometry import predicates as pr
from ..geometry.barycentric import simplex_barycentric
from .enumerate import classify_tets, classify_triangles_2d, lattice_inside, valid_edges, valid_triangles
from .prune import greedy_keep

_J = dict(cache=True)

SEARCH_TOL = 1e-10
"""Barycentric slack when listing the candidates that contain an uncovered point."""


# ------------------------------------------------------------------------------- edges
@nb.njit(parallel=True, **_J)
def _valid_edges_2d(V, E, cand, tol):
    """(n,) bool per vertex pair: no other vertex within ``tol`` of the open segment, no strict
    crossing of a boundary edge, midpoint inside or within ``tol`` of the boundary. Necessary for
    the pair to be an edge of an interior triangle."""
    n = cand.shape[0]
    K = V.shape[0]
    ok = np.ones(n, np.bool_)
    for c in nb.prange(n):
        a, b = V[cand[c, 0]], V[cand[c, 1]]
        dx, dy = b[0] - a[0], b[1] - a[1]
        L2 = dx * dx + dy * dy
        L = math.sqrt(L2)
        for e in range(E.shape[0]):  # first: it rules out most pairs, early
            if pr.seg_seg_cross_2d(a, b, V[E[e, 0]], V[E[e, 1]], tol):
                ok[c] = False
                break
        if not ok[c]:
            continue
        for v in range(K):
            if v == cand[c, 0] or v == cand[c, 1]:
                continue
            px, py = V[v, 0] - a[0], V[v, 1] - a[1]
            t = (px * dx + py * dy) / L2
            if t > 0 and t < 1 and abs(px * dy - py * dx) / L <= tol:
                ok[c] = False
                break
        if not ok[c]:
            continue
        mx, my = 0.5 * (a[0] + b[0]), 0.5 * (a[1] + b[1])
        if pr.winding_number_point_2d(mx, my, V, E) < 0.5:
            m = np.array([mx, my])
            near = False
            for e in range(E.shape[0]):
                if pr.point_segment_dist_2d(m, V[E[e, 0]], V[E[e, 1]]) <= tol:
                    near = True
                    break
            ok[c] = near
    return ok


def _pairs(K: int) -> np.ndarray:
    i, j = np.triu_indices(K, 1)
    return np.stack([i, j], 1).astype(np.int64)


# ------------------------------------------------------------------------------- walk
@nb.njit(**_J)
def _tri_index(i, j, k):
    """Combinatorial index of the sorted triple i < j < k."""
    return k * (k - 1) * (k - 2) // 6 + j * (j - 1) // 2 + i


@nb.njit(parallel=True, **_J)
def _count_candidates(P, r0, r1, rank, valid, sat, dim):
    """Per edge P[r] (r0 <= r < r1): how many candidates have it as longest edge and a corner not
    yet saturated (see :func:`_fill_candidates`)."""
    n = r1 - r0
    out = np.zeros(n, np.int64)
    for t in nb.prange(n):
        out[t] = _walk_edge(P, r0 + t, rank, valid, sat, dim, np.zeros((0, 4), np.int64), 0)
    return out


@nb.njit(parallel=True, **_J)
def _fill_candidates(P, r0, r1, rank, valid, sat, dim, offsets, out):
    n = r1 - r0
    for t in nb.prange(n):
        _walk_edge(P, r0 + t, rank, valid, sat, dim, out, offsets[t])


@nb.njit(**_J)
def _emit(out, pos, i, j, a, b, dim):
    """Write the sorted corners of one candidate at out[pos] (an empty ``out``: count only).
    i < j is the longest edge; 2D: third corner a; 3D: a < b."""
    if out.shape[0] == 0:
        return
    if dim == 2:
        if a < i:
            out[pos, 0], out[pos, 1], out[pos, 2] = a, i, j
        elif a < j:
            out[pos, 0], out[pos, 1], out[pos, 2] = i, a, j
        else:
            out[pos, 0], out[pos, 1], out[pos, 2] = i, j, a
        return
    # merge the sorted pairs (i, j) and (a, b)
    x, y = 0, 0
    for k in range(4):
        if y == 2 or (x < 2 and (i if x == 0 else j) < (a if y == 0 else b)):
            out[pos, k] = i if x == 0 else j
            x += 1
        else:
            out[pos, k] = a if y == 0 else b
            y += 1


@nb.njit(**_J)
def _walk_edge(P, r, rank, valid, sat, dim, out, pos0):
    """Candidates whose longest edge is P[r]: the other edges valid and of lower rank, at least one
    corner unsaturated. Writes them from out[pos0] when ``out`` is not empty; returns the count."""
    i, j = P[r, 0], P[r, 1]
    R = rank[i, j]
    K = valid.shape[0]
    C = np.empty(K, np.int64)
    nC = 0
    for k in range(K):
        if valid[i, k] and valid[j, k] and rank[i, k] < R and rank[j, k] < R:
            C[nC] = k
            nC += 1
    both = sat[i] and sat[j]
    cnt = 0
    if dim == 2:
        for x in range(nC):
            if both and sat[C[x]]:
                continue
            _emit(out, pos0 + cnt, i, j, C[x], 0, 2)
            cnt += 1
        return cnt
    if not both:
        for x in range(nC):
            a = C[x]
            for y in range(x + 1, nC):
                b = C[y]
                if valid[a, b] and rank[a, b] < R:
                    _emit(out, pos0 + cnt, i, j, a, b, 3)
                    cnt += 1
        return cnt
    for x in range(nC):  # i, j saturated: a pair (a, b) needs an unsaturated member
        a = C[x]
        if sat[a]:
            continue
        for y in range(nC):
            b = C[y]
            if b == a or (not sat[b] and b < a):
                continue
            if valid[a, b] and rank[a, b] < R:
                _emit(out, pos0 + cnt, i, j, min(a, b), max(a, b), 3)
                cnt += 1
    return cnt


@nb.njit(**_J)
def _face_indices(S):
    """(n, 4) combinatorial indices of the four faces of sorted tetrahedra S (n, 4)."""
    n = S.shape[0]
    out = np.empty((n, 4), np.int64)
    for s in range(n):
        a, b, c, d = S[s, 0], S[s, 1], S[s, 2], S[s, 3]
        out[s, 0] = _tri_index(b, c, d)
        out[s, 1] = _tri_index(a, c, d)
        out[s, 2] = _tri_index(a, b, d)
        out[s, 3] = _tri_index(a, b, c)
    return out


def _decode_triangles(idx: np.ndarray) -> np.ndarray:
    """Sorted triples (n, 3) from combinatorial indices (inverse of :func:`_tri_index`)."""
    idx = idx.astype(np.int64)
    k = np.floor(np.cbrt(6.0 * idx)).astype(np.int64) + 2
    for _ in range(3):  # fix the float estimate: largest k with C(k, 3) <= idx
        k = np.where(k * (k - 1) * (k - 2) // 6 > idx, k - 1, k)
        k = np.where((k + 1) * k * (k - 1) // 6 <= idx, k + 1, k)
    r = idx - k * (k - 1) * (k - 2) // 6
    j = np.floor(np.sqrt(2.0 * r)).astype(np.int64) + 1
    for _ in range(3):
        j = np.where(j * (j - 1) // 2 > r, j - 1, j)
        j = np.where((j + 1) * j // 2 <= r, j + 1, j)
    i = r - j * (j - 1) // 2
    return np.stack([i, j, k], 1)


@dataclass
class SearchResult:
    """Kept simplices (s, d+1) int64 (sorted corners), in key order, and what the search did."""

    simplices: np.ndarray
    edges_valid: int
    edges_visited: int
    candidates_tested: int
    interior_found: int
    unsaturated: int
    seconds: float


class SimplexSearch:
    """Set up once per cage: edge tests, edge order and the memos the walk and coverage share.

    Parameters
    ----------
    Vn : (K, d) cage vertices, unit frame;  F : boundary faces (edges in 2D) indexing Vn
    winding : bool   the domain is where the winding number is >= 1/2 (unclean mesh): kept
        tetrahedra also pass the lattice test of :func:`~vbc.simplices.enumerate.lattice_inside`.
    n_corners : int, optional
        Vn[:n_corners] are the cage vertices (the corners) and the rest the vertices of a separate
        domain mesh that F indexes (``--domain MESH``, see
        :func:`~vbc.simplices.enumerate.corners_and_boundary`); default: all of Vn.
    """

    CHUNK_CANDIDATES = 400_000

    def __init__(self, Vn: np.ndarray, F: np.ndarray, winding: bool = False, tol: float = 1e-7,
                 min_height: float = 1e-5, progress=None, n_corners: int | None = None):
        self.V = np.ascontiguousarray(Vn, dtype=np.float64)  # corners first, then any domain mesh's
        self.F = np.ascontiguousarray(F, dtype=np.int64)
        self.K = self.V.shape[0] if n_corners is None else int(n_corners)
        self.dim = self.V.shape[1]
        if self.dim == 2 and self.K != self.V.shape[0]:
            raise VBCError("a separate domain mesh is for 3D cages")
        self.Vc = np.ascontiguousarray(self.V[: self.K])  # the cage vertices
        self.winding = bool(winding and self.dim == 3)
        self.tol, self.min_height = float(tol), float(min_height)
        self.progress = progress
        K = self.K
        pairs = _pairs(K)
        # the same arithmetic as prune.longest_edge, so that ties are the same ties
        L = np.linalg.norm(self.Vc[pairs[:, 0]] - self.Vc[pairs[:, 1]], axis=1)
        order = np.lexsort((pairs[:, 1], pairs[:, 0], L))
        self.rank = np.full((K, K), np.iinfo(np.int64).max, np.int64)
        r = np.empty(len(pairs), np.int64)
        r[order] = np.arange(len(pairs))
        self.rank[pairs[:, 0], pairs[:, 1]] = r
        self.rank[pairs[:, 1], pairs[:, 0]] = r
        self.length = np.zeros((K, K))
        self.length[pairs[:, 0], pairs[:, 1]] = L
        self.length[pairs[:, 1], pairs[:, 0]] = L
        test = (lambda c: _valid_edges_2d(self.V, self.F, c, self.tol)) if self.dim == 2 else \
            (lambda c: valid_edges(self.V, self.F, c, self.tol, self.K, winding=self.winding))
        n_chunks = max(1, min(50, len(pairs) // 20000))
        bar = progress(total=len(pairs), desc="simplices: edges") if progress else None
        ok = np.zeros(len(pairs), bool)
        for c in np.array_split(np.arange(len(pairs)), n_chunks):
            ok[c] = test(np.ascontiguousarray(pairs[c]))
            if bar is not None:
                bar.update(len(c))
        if bar is not None:
            bar.close()
        self.valid = np.zeros((K, K), bool)
        self.valid[pairs[ok, 0], pairs[ok, 1]] = True
        self.valid[pairs[ok, 1], pairs[ok, 0]] = True
        ordered = order[ok[order]]
        self.P = np.ascontiguousarray(pairs[ordered])  # valid edges by increasing (length, i, j)
        self.PL = L[ordered]
        self.tri_state = np.zeros(K * (K - 1) * (K - 2) // 6 if self.dim == 3 else 0, np.int8)
        self.status: dict[int, int] = {}  # candidate key -> exact status (0 = interior)
        self.tested = 0

    def thinner(self, min_height: float) -> "SimplexSearch":
        """The same search with a smaller ``min_height`` (made once, then reused): the same edges
        (their tests do not depend on it), fresh memos of the tests that do."""
        import copy

        thin = self.__dict__.get("_thinner")
        if thin is None or thin.min_height != min_height:
            thin = copy.copy(self)
            thin.min_height = float(min_height)
            thin.status = {}
            thin.tri_state = np.zeros_like(self.tri_state)
            thin.tested = 0
            thin.__dict__.pop("_thinner", None)
            self._thinner = thin
        return thin

    # ------------------------------------------------------------------ exact tests
    def _key(self, S: np.ndarray) -> np.ndarray:
        k = np.zeros(len(S), np.int64)
        for c in range(S.shape[1]):
            k = k * self.K + S[:, c]
        return k

    def classify(self, S: np.ndarray, memo: bool = True) -> np.ndarray:
        """(n,) bool: sorted candidates S (n, d+1) are interior (exact; on a winding domain with
        the lattice test). With ``memo`` results are kept for later calls (coverage lists the same
        candidates again; the walk never does)."""
        if len(S) == 0:
            return np.zeros(0, bool)
        keys = self._key(S) if memo else None
        if memo and self.status:
            known = np.array([self.status.get(k, -1) for k in keys.tolist()], np.int64)
        else:
            known = np.full(len(S), -1, np.int64)
        todo = np.flatnonzero(known < 0)
        if todo.size:
            T = np.ascontiguousarray(S[todo])
            st = np.full(len(T), 5, np.int8)
            if self.dim == 3:
                fi = _face_indices(T)
                state = self.tri_state[fi]
                unknown = np.unique(fi[state == 0])
                if unknown.size:
                    tri = np.ascontiguousarray(_decode_triangles(unknown))
                    okt = valid_triangles(self.V, self.F, tri, self.tol, self.min_height, self.K, winding=self.winding)
                    self.tri_state[unknown] = np.where(okt, 1, 2)
                    state = self.tri_state[fi]
                faces_ok = (state == 1).all(1)
                idx = np.flatnonzero(faces_ok)
                if idx.size:
                    st[idx] = classify_tets(self.V, self.F, np.ascontiguousarray(T[idx]), self.tol,
                                            self.min_height, self.K, winding=self.winding)
                    if self.winding:
                        inner = idx[st[idx] == 0]
                        if inner.size:
                            bad = ~lattice_inside(self.V, self.F, T[inner])
                            st[inner[bad]] = 4
            else:
                st[:] = classify_triangles_2d(self.V, self.F, T, self.tol, self.min_height, edges_valid=True)
            self.tested += len(T)
            known[todo] = st
            if memo:
                self.status.update(zip(keys[todo].tolist(), st.tolist()))
        return known == 0

    # ------------------------------------------------------------------ the walk
    def pruned(self, Mp: int) -> SearchResult:
        """The min-longest-edge pruned set (see module docstring)."""
        t0 = time.perf_counter()
        K, d = self.K, self.dim
        taken = np.zeros(K, np.int64)
        sat = np.zeros(K, bool)
        kept: list[np.ndarray] = []
        found = 0
        r0, m = 0, len(self.P)
        width = 256
        bar = self.progress(total=K, desc="simplices: search") if self.progress else None
        while r0 < m and not sat.all():
            counts = self._by_edge_slices(_count_candidates, r0, min(m, r0 + width), sat)
            w = len(counts)
            r1 = r0 + max(1, int(np.searchsorted(np.cumsum(counts), self.CHUNK_CANDIDATES, side="right")))
            while r1 < r0 + w and self.PL[r1] == self.PL[r1 - 1]:
                r1 += 1  # a chunk never splits edges of equal length (their ties order by corners)
            if r1 < m and r1 == r0 + w and self.PL[r1] == self.PL[r1 - 1]:
                width *= 2  # a run of equal lengths longer than the window: count a wider one
                continue
            width = 2 * width if r1 == r0 + w else max(64, 2 * (r1 - r0))
            counts = counts[: r1 - r0]
            cand = np.empty((int(counts.sum()), d + 1), np.int64)
            if len(cand):
                offsets = np.concatenate([[0], np.cumsum(counts)[:-1]]).astype(np.int64)
                self._by_edge_slices(_fill_candidates, r0, r1, sat, offsets, cand)
                Lk = np.repeat(self.PL[r0:r1], counts)
                order = np.lexsort(tuple(cand[:, c] for c in range(d, -1, -1)) + (Lk,))
                cand = np.ascontiguousarray(cand[order])
                keep, n_interior = self._greedy_checked(cand, taken, Mp)
                found += n_interior
                kept.append(cand[keep])
                sat = taken >= Mp
                if bar is not None:
                    bar.update(int(sat.sum()) - bar.n)
            r0 = r1
        if bar is not None:
            bar.update(int(sat.sum()) - bar.n)
            bar.close()
        S = np.concatenate(kept) if kept else np.zeros((0, d + 1), np.int64)
        return SearchResult(simplices=S, edges_valid=m, edges_visited=r0, candidates_tested=self.tested,
                            interior_found=found, unsaturated=int((~sat).sum()),
                            seconds=time.perf_counter() - t0)

    def _by_edge_slices(self, kernel, r0: int, r1: int, sat: np.ndarray, offsets=None, out=None):
        """``kernel`` (:func:`_count_candidates` or :func:`_fill_candidates`) over the edges
        P[r0:r1], a slice at a time: an edge costs up to K^2 steps in 3D, and Ctrl-C is seen only
        between calls (see :mod:`vbc.chunked`)."""
        first = max(1, int(WORK_PER_CALL // (self.K * (self.K if self.dim == 3 else 1))))
        parts = []
        for a, b in adaptive_slices(r1 - r0, first):
            if offsets is None:
                parts.append(kernel(self.P, r0 + a, r0 + b, self.rank, self.valid, sat, self.dim))
            else:
                kernel(self.P, r0 + a, r0 + b, self.rank, self.valid, sat, self.dim, offsets[a:b], out)
        if offsets is None:
            return np.concatenate(parts) if parts else np.zeros(0, np.int64)
        return None

    LAZY_ROUNDS = 8
    """Rounds of :meth:`_greedy_checked` that classify only what the greedy would keep; then the
    rest of the candidates that could still be kept are classified at once."""

    def _greedy_checked(self, cand: np.ndarray, taken: np.ndarray, Mp: int) -> tuple[np.ndarray, int]:
        """Greedy pruning of the candidates ``cand`` (key order), updating ``taken``; returns the
        mask of the kept ones (all interior) and how many interior ones were classified.

        Only the candidates the greedy would keep are classified: those that are not interior are
        dropped and the greedy reruns, until every kept one has passed. This is the greedy over the
        interior candidates alone, since a candidate the greedy skips changes no count. Near a
        vertex that is far from the others (a sparse part of the cage beside a dense one), one
        longest edge is shared by 10^5 candidates of which the vertex needs its last few; they
        used to be classified all (minutes). On a winding domain the lattice test is part of
        the classification."""
        n = len(cand)
        alive = np.ones(n, bool)
        passed = np.zeros(n, bool)
        start = taken.copy()
        found = 0
        for rnd in range(self.LAZY_ROUNDS + 2):
            taken[:] = start
            idx = np.flatnonzero(alive)
            k = np.zeros(idx.size, bool)
            greedy_keep(np.ascontiguousarray(cand[idx]), taken, Mp, k)
            todo = idx[k & ~passed[idx]]
            if todo.size == 0:
                keep = np.zeros(n, bool)
                keep[idx[k]] = True
                return keep, found
            if rnd >= self.LAZY_ROUNDS:  # many rounds of failures: every candidate that may be kept
                todo = idx[~passed[idx] & (start < Mp)[cand[idx]].any(1)]
            good = self.classify(cand[todo], memo=False)
            found += int(good.sum())
            passed[todo[good]] = True
            alive[todo[~good]] = False
        raise AssertionError("unreachable: the last round classified every candidate that may be kept")

    # ------------------------------------------------------------------ coverage
    def cover(self, X: np.ndarray, per_point: int, batch: int = 256, progress=None,
              max_vertices: int | None = None) -> tuple[list[np.ndarray], int]:
        """For each point of X (n, d) (unit frame; callers pass only uncovered points), the up to
        ``per_point`` interior simplices with the shortest longest edge among those containing it
        and incident to its closest cage vertex (the next closest if none is interior; at most
        ``max_vertices`` of them, then the point counts as one no interior simplex covers).

        Returns (list of (m, d+1) simplices to add, number of points no interior simplex covers).
        Points are handled in batches; a point covered by what earlier batches added is skipped.
        """
        import torch

        from .locate import CONTAIN_TOL, SimplexLocator

        added: list[np.ndarray] = []
        impossible = 0
        todo = np.arange(len(X))
        # batches grow from a few points per thread: in a round cage the first few points' big
        # simplices cover most of the rest, which a full first batch would search for in vain
        size = min(batch, 4 * nb.get_num_threads())
        while todo.size:
            B, todo = todo[:size], todo[size:]
            size = min(batch, 2 * size)
            picks, none = self._cover_batch(X[B], per_point, max_vertices=max_vertices)
            impossible += none
            if progress is not None:
                progress.update(len(X) - len(todo) - progress.n)
            if len(picks):
                added.append(picks)
                if todo.size:
                    loc = SimplexLocator(self.V[picks], dtype=torch.float64)
                    cov = loc.covered(torch.as_tensor(X[todo], dtype=torch.float64), CONTAIN_TOL).numpy()
                    todo = todo[~cov]
        return added, impossible

    def _cover_batch(self, X: np.ndarray, Mc: int, T: int = 8, T_max: int = 512, max_vertices: int | None = None):
        """See :meth:`cover`. A point's candidates are listed ``T`` at a time, and the page doubles
        (up to ``T_max``) on every round in which some point needs more: where most candidates
        are not interior, each page is a fresh search of the vertex's candidates up to its end."""
        n, d = X.shape
        dist = np.linalg.norm(X[:, None, :] - self.Vc[None], axis=2)
        near = np.ascontiguousarray(np.argsort(dist, axis=1, kind="stable"))
        vpos = np.zeros(n, np.int64)  # which of its nearest vertices each point is at
        offset = np.zeros(n, np.int64)  # how far into that vertex's sorted candidates
        got: list[list[np.ndarray]] = [[] for _ in range(n)]
        active = np.arange(n)
        none = 0
        last = self.K if max_vertices is None else min(self.K, max_vertices)
        while active.size:
            out, total, vpos_now = _containing_by_slices(np.ascontiguousarray(X[active]), near[active],
                                                         vpos[active], offset[active], T, self.Vc, self.valid,
                                                         self.length, self.tri_state, d, SEARCH_TOL, last)
            vpos[active] = vpos_now
            # classify each point's first candidates, and the rest only where too few of those
            # are interior (in a convex part every candidate is: the first M_c are all it takes)
            live = out[:, :, 0] >= 0
            inter = np.zeros(live.shape, bool)
            wanted = np.array([Mc - sum(len(g) for g in got[p]) for p in active], np.int64)
            for cols in (slice(0, Mc), slice(Mc, T)):
                rows = np.flatnonzero((inter.sum(1) < wanted) & live[:, cols].any(1))
                if rows.size:
                    m = live[rows, cols]
                    res = np.zeros(m.shape, bool)
                    res[m] = self.classify(np.ascontiguousarray(out[rows, cols][m]))
                    inter[rows, cols] = res
            nxt = []
            for r, p in enumerate(active):
                if vpos[p] >= last:  # every vertex tried: no interior simplex contains it
                    none += 1
                    continue
                have = sum(len(g) for g in got[p])
                take = out[r][inter[r]][: Mc - have]
                if len(take):
                    got[p].append(take)
                    have += len(take)
                if have >= Mc:
                    continue
                if offset[p] + T < total[r]:  # more candidates around this vertex
                    offset[p] += T
                    nxt.append(p)
                elif have == 0:  # none interior around this vertex: the next closest one
                    vpos[p] += 1
                    offset[p] = 0
                    nxt.append(p)
            active = np.array(nxt, np.int64)
            T = min(T_max, 2 * T)
        # as if one point after the other: a point that the simplices taken for the points before
        # it already cover takes none of its own
        own = [np.concatenate(g) if g else np.zeros((0, d + 1), np.int64) for g in got]
        allp = np.concatenate(own)
        if len(allp) == 0:
            return allp, none
        owner = np.repeat(np.arange(n), [len(g) for g in own])
        m = len(allp)  # (n, picks): point p lies in pick j, barycentrics >= -SEARCH_TOL
        inside = (simplex_barycentric(np.repeat(X, m, 0), np.tile(self.V[allp], (n, 1, 1))).min(1)
                  >= -SEARCH_TOL).reshape(n, m)
        accepted = np.zeros(len(allp), bool)
        for p in range(n):
            if len(own[p]) and not (inside[p] & accepted).any():
                accepted[owner == p] = True
        return np.unique(allp[accepted], axis=0), none


@nb.njit(parallel=True, **_J)
def _containing(X, near, vpos, offset, T, V, valid, length, tri_state, dim, slack, last):
    """Per point: from its vpos-th nearest vertex on, the first vertex with at least one candidate
    (valid edges, faces not known invalid, containing the point within ``slack``); that vertex's
    candidates sorted by (longest edge, corners), entries [offset, offset + T) written to out
    (-1 padded). Returns out (n, T, d+1), a count that exceeds offset + T when more candidates may
    follow, and the vertex position (``last`` when none of the first ``last`` vertices has any).

    Only the first offset + T of a vertex's candidates are kept (:func:`_candidates_around`): a
    point deep in a round cage lies in millions of candidates at its vertex, and needs the
    shortest few."""
    n = X.shape[0]
    K = V.shape[0]
    out = np.full((n, T, dim + 1), -1, np.int64)
    total = np.zeros(n, np.int64)
    vp = vpos.copy()
    for q in nb.prange(n):
        need = offset[q] + T
        while vp[q] < min(K, last):
            v = near[q, vp[q]]
            N = np.flatnonzero(valid[v])
            N = N[np.argsort(length[v, N], kind="mergesort")]
            S, Lk, more = _candidates_around(X[q], v, N, V, valid, length, tri_state, dim, slack, need)
            if S.shape[0] > 0:
                total[q] = need + 1 if more else S.shape[0]
                for t in range(T):
                    if offset[q] + t >= S.shape[0]:
                        break
                    out[q, t] = S[offset[q] + t]
                break
            vp[q] += 1
    return out, total, vp


_containing_by_slices = chunked(_containing, (0, 1, 2, 3),
                                lambda *args: WORK_PER_CALL / (4 * nb.get_num_threads()), grow=False)
""":func:`_containing`, 4 points per thread at a time: a point deep in a round cage takes about
0.2 s (K = 450) and one near its vertex microseconds, so no timing could size the slices, and
Ctrl-C is seen between calls (see :mod:`vbc.chunked`)."""


@nb.njit(**_J)
def _worse(L1, k1, L2, k2):
    """(L1, k1) comes after (L2, k2) in (longest edge, corner key) order."""
    return L1 > L2 or (L1 == L2 and k1 > k2)


@nb.njit(**_J)
def _offer(HL, HK, HS, size, L, key, row):
    """Offer a candidate to the max-heap (HL, HK, HS)[:size] of the best ``len(HL)`` candidates
    by (longest edge, corner key); returns the new size."""
    cap = HL.shape[0]
    if size == cap:
        if not _worse(HL[0], HK[0], L, key):
            return size
        i = 0  # replace the worst (the root) and sift it down
        while True:
            c = 2 * i + 1
            if c >= cap:
                break
            if c + 1 < cap and _worse(HL[c + 1], HK[c + 1], HL[c], HK[c]):
                c += 1
            if not _worse(HL[c], HK[c], L, key):
                break
            HL[i], HK[i], HS[i] = HL[c], HK[c], HS[c]
            i = c
        HL[i], HK[i], HS[i] = L, key, row
        return size
    i = size  # append and sift up
    while i > 0:
        par = (i - 1) // 2
        if not _worse(L, key, HL[par], HK[par]):
            break
        HL[i], HK[i], HS[i] = HL[par], HK[par], HS[par]
        i = par
    HL[i], HK[i], HS[i] = L, key, row
    return size + 1


@nb.njit(**_J)
def _candidates_around(p, v, N, V, valid, length, tri_state, dim, slack, need):
    """The first ``need`` candidates, by (longest edge, corners), with corner v and the others
    among neighbours N (sorted by distance to v) that contain p (barycentrics >= -slack), with
    valid edges and faces not known to be invalid.

    Returns their sorted corners (s, d+1) in that order, their longest edges, and whether others
    were passed over. The loops go by the corner farthest from v, outermost: a candidate's
    longest edge is at least that corner's distance, so once ``need`` are found, the first corner
    farther than the worst of them ends the search. A point near its vertex stops after a few
    neighbours; one deep in a round cage after most (each new corner adds its pairs)."""
    K = V.shape[0]
    nN = N.shape[0]
    d = p - V[v]
    U = np.empty((nN, dim))
    for x in range(nN):
        U[x] = V[N[x]] - V[v]
    HL = np.empty(need)
    HK = np.empty(need, np.int64)
    HS = np.empty((need, dim + 1), np.int64)
    size = 0
    more = False
    row = np.empty(dim + 1, np.int64)  # one scratch row: a fresh array per containing candidate
    # (millions of them for a point deep in a round cage) would spend the time in the allocator
    if dim == 2:
        cr = np.empty(nN)
        for x in range(nN):
            cr[x] = U[x, 0] * d[1] - U[x, 1] * d[0]  # cross(u_a, d)
        for y in range(nN):  # b = N[y]: the corner farther from v
            b = N[y]
            if size == need and length[v, b] > HL[0]:
                more = True
                break
            for x in range(y):
                a = N[x]
                if not valid[a, b]:
                    continue
                det = U[x, 0] * U[y, 1] - U[x, 1] * U[y, 0]
                if det == 0.0:
                    continue
                beta = cr[x] / det  # weight of b
                alpha = -cr[y] / det  # weight of a
                if alpha < -slack or beta < -slack or alpha + beta > 1 + slack:
                    continue
                L = max(length[v, b], length[a, b])  # |v a| <= |v b|
                if size == need and L > HL[0]:  # worse than all kept: only "more" changes
                    more = True
                    continue
                row[0] = v
                row[1] = a
                row[2] = b
                row.sort()
                key = (row[0] * K + row[1]) * K + row[2]
                if size == need:
                    more = True
                size = _offer(HL, HK, HS, size, L, key, row)
        return _heap_sorted(HL, HK, HS, size, more)
    # D[x, y] = det(u_a, u_b, d) and Nv[x, y] = valid[a, b] for x < y, filled one new corner z at
    # a time; Dt / Nv's lower half hold the same by rows, so that the inner loop reads along rows
    D = np.empty((nN, nN))
    Dt = np.empty((nN, nN))
    Nv = np.zeros((nN, nN), np.bool_)
    for z in range(nN):  # c = N[z]: the corner farthest from v
        c = N[z]
        if size == need and length[v, c] > HL[0]:
            more = True
            break
        for x in range(z):
            D[x, z] = Dt[z, x] = (U[x, 1] * U[z, 2] - U[x, 2] * U[z, 1]) * d[0] + \
                (U[x, 2] * U[z, 0] - U[x, 0] * U[z, 2]) * d[1] + \
                (U[x, 0] * U[z, 1] - U[x, 1] * U[z, 0]) * d[2]
            Nv[x, z] = Nv[z, x] = valid[N[x], c]
        for x in range(z):
            a = N[x]
            if not Nv[z, x] or (size == need and length[a, c] > HL[0]):
                continue
            e = -Dt[z, x]
            for y in range(x + 1, z):
                if not Nv[x, y] or not Nv[z, y]:
                    continue
                # weights (Cramer): w_a = D[y,z]/det, w_b = -D[x,z]/det, w_c = D[x,y]/det
                g = D[x, y]
                h = Dt[z, y]
                pos = g > 1e-12 or h > 1e-12 or e > 1e-12
                neg = g < -1e-12 or h < -1e-12 or e < -1e-12
                if pos and neg:  # the weights' signs disagree: p is outside the cone at v
                    continue
                b = N[y]
                det = U[x, 0] * (U[y, 1] * U[z, 2] - U[y, 2] * U[z, 1]) - \
                    U[x, 1] * (U[y, 0] * U[z, 2] - U[y, 2] * U[z, 0]) + \
                    U[x, 2] * (U[y, 0] * U[z, 1] - U[y, 1] * U[z, 0])
                if det == 0.0:
                    continue
                wa, wb, wc = h / det, e / det, g / det
                if wa < -slack or wb < -slack or wc < -slack or wa + wb + wc > 1 + slack:
                    continue
                if more and size == need and \
                        max(length[v, c], max(length[a, b], max(length[a, c], length[b, c]))) > HL[0]:
                    continue  # worse than all kept, and "more" is already set: nothing changes
                row[0] = v
                row[1] = a
                row[2] = b
                row[3] = c
                row.sort()
                tet = row
                if tri_state.shape[0]:
                    if tri_state[_tri_index(tet[1], tet[2], tet[3])] == 2 or \
                            tri_state[_tri_index(tet[0], tet[2], tet[3])] == 2 or \
                            tri_state[_tri_index(tet[0], tet[1], tet[3])] == 2 or \
                            tri_state[_tri_index(tet[0], tet[1], tet[2])] == 2:
                        continue
                L = max(length[v, c], max(length[a, b], max(length[a, c], length[b, c])))  # |v a|, |v b| <= |v c|
                key = ((tet[0] * K + tet[1]) * K + tet[2]) * K + tet[3]
                if size == need:
                    more = True
                size = _offer(HL, HK, HS, size, L, key, tet)
    return _heap_sorted(HL, HK, HS, size, more)


@nb.njit(**_J)
def _heap_sorted(HL, HK, HS, size, more):
    """The heap's candidates in (longest edge, corner key) order: (S, Lk, more)."""
    o = np.argsort(HK[:size])
    o = o[np.argsort(HL[:size][o], kind="mergesort")]  # stable: ties keep the key order
    return HS[:size][o].copy(), HL[:size][o].copy(), more


def memory_needed(K: int, dim: int) -> int:
    """Bytes the search's tables take for a K-vertex cage: the pair rank, length and validity
    matrices (17 K^2), the pair list and its sort keys while they are built (about 24 K^2), and
    in 3D the triangle memo (C(K, 3))."""
    return K * K * 41 + (K * (K - 1) * (K - 2) // 6 if dim == 3 else 0)


def check_memory(K: int, dim: int) -> None:
    """Raise VBCError (one line) when the search's tables would not fit in the memory this process
    may still use (:func:`vbc.resources.available_memory`: a container's limit included)."""
    from ..resources import available_memory

    need = memory_needed(K, dim)
    avail = available_memory()
    if avail is None:
        return
    if need > 0.8 * avail:
        raise VBCError(f"a {K}-vertex {dim}D cage needs about {need / 2**30:.1f} GiB for its simplex "
                       f"search and {avail / 2**30:.1f} GiB are free to this process; decimate the cage "
                       "(fewer vertices)")
