"""Point location: which virtual simplices contain each query point, and where.

A uniform grid over the unit box stores, per cell, the simplices whose bounding box meets it
(CSR arrays). A query gathers the candidates of each point's cell, computes float64 barycentrics
with precomputed per-simplex affine inverses and returns the containing simplices as flat (CSR)
:class:`Pairs`, the one result layout, on the CPU (numba kernels) or on any torch device.

Which simplices a point takes (the one rule, every backend): with ``best`` the largest smallest
barycentric over its candidates, a simplex is taken when its smallest barycentric is at least
``min(best, 0) - CONTAIN_TOL``, and the point is covered when ``best >= -SNAP_TOL``. A point
inside a simplex takes only the simplices that contain it up to round-off (so W V = x holds to
round-off); a point outside every kept simplex by at most SNAP_TOL (on the cage boundary, up to
rounding) takes the nearest ones. Taken barycentrics are clamped to >= 0 and renormalized.
"""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import torch

import numba as nb

from ..geometry.barycentric import affine_inverse
from ..kernel_flags import FASTMATH_IN_ORDER

CONTAIN_TOL = 1e-12
"""Round-off allowed in a containing simplex's barycentrics (a point on a shared face)."""
SNAP_TOL = 1e-6
"""A point outside every simplex by at most this (barycentric) takes the nearest ones."""
NO_SIMPLEX = -1e299
"""``best`` below this: the point takes no simplex (kernels compile with fast-math: no infinities)."""


@nb.njit(cache=True, inline="always")
def accept_level(best):
    """Smallest barycentric a simplex needs to be taken by a point whose best is ``best``."""
    return min(best, 0.0) - CONTAIN_TOL


@nb.njit(cache=True, inline="always")
def cell_of(X, i, lo, cell, res):
    """Linear index of the grid cell holding point X[i] (clamped to the grid)."""
    cid = 0
    stride = 1
    for k in range(X.shape[1]):
        ck = int(np.floor((X[i, k] - lo[k]) / cell))
        ck = min(max(ck, 0), res - 1)
        cid += ck * stride
        stride *= res
    return cid


@nb.njit(cache=True, inline="always", fastmath=FASTMATH_IN_ORDER)
def bary_of(A, o, s, X, i, d):
    """Barycentrics (b0, b1, b2, b3) of point X[i] in simplex s, b_{1..d} = A_s (x - o_s); b3 = 0
    in 2D. Unrolled per dimension: with loops over a run-time d the kernels ran up to 2x slower
    (bench/bench_kernels.md)."""
    if d == 2:
        y0 = X[i, 0] - o[s, 0]
        y1 = X[i, 1] - o[s, 1]
        b1 = A[s, 0, 0] * y0 + A[s, 0, 1] * y1
        b2 = A[s, 1, 0] * y0 + A[s, 1, 1] * y1
        return 1.0 - b1 - b2, b1, b2, 0.0
    y0 = X[i, 0] - o[s, 0]
    y1 = X[i, 1] - o[s, 1]
    y2 = X[i, 2] - o[s, 2]
    b1 = A[s, 0, 0] * y0 + A[s, 0, 1] * y1 + A[s, 0, 2] * y2
    b2 = A[s, 1, 0] * y0 + A[s, 1, 1] * y1 + A[s, 1, 2] * y2
    b3 = A[s, 2, 0] * y0 + A[s, 2, 1] * y1 + A[s, 2, 2] * y2
    return 1.0 - b1 - b2 - b3, b1, b2, b3


@nb.njit(cache=True, inline="always", fastmath=FASTMATH_IN_ORDER)
def min_bary(b0, b1, b2, b3, d):
    """Smallest barycentric (b3 only in 3D)."""
    m = min(b0, min(b1, b2))
    return min(m, b3) if d == 3 else m


@nb.njit(cache=True, inline="always", fastmath=FASTMATH_IN_ORDER)
def clamp_normalize(b0, b1, b2, b3):
    """Barycentrics of a taken simplex clamped to >= 0 and renormalized to sum 1 (b3 = 0 in 2D)."""
    b0, b1, b2, b3 = max(b0, 0.0), max(b1, 0.0), max(b2, 0.0), max(b3, 0.0)
    inv = 1.0 / (b0 + b1 + b2 + b3)
    return b0 * inv, b1 * inv, b2 * inv, b3 * inv


@nb.njit(parallel=True, cache=True, fastmath=FASTMATH_IN_ORDER)
def _best_kernel(X, lo, cell, res, ptr, items, A, o, out):
    """Largest smallest barycentric (n,) of each point over its cell's candidates (below
    NO_SIMPLEX: none)."""
    n, d = X.shape
    for i in nb.prange(n):
        cid = cell_of(X, i, lo, cell, res)
        best = NO_SIMPLEX * 10.0
        for q in range(ptr[cid], ptr[cid + 1]):
            b0, b1, b2, b3 = bary_of(A, o, items[q], X, i, d)
            best = max(best, min_bary(b0, b1, b2, b3, d))
        out[i] = best


@nb.njit(parallel=True, cache=True, fastmath=FASTMATH_IN_ORDER)
def _pairs_kernel(X, lo, cell, res, ptr, items, A, o, ginv, dist, best, count_only, out_ptr,
                  out_pt, out_sid, out_bary, out_d, mark, moff):
    """Flat (CSR) point location. ``dist >= 0``: keep simplices within that distance, raw
    barycentrics + signed distance (training). ``dist < 0``: the simplices a point takes by the
    module's rule, given its ``best`` (n,), with clamped barycentrics (inference).
    Pass 1 (count_only) writes counts into out_ptr[1:], pass 2 fills from out_ptr offsets.
    ``mark`` (one byte per (point, cell candidate), point i's from ``moff[i]``; empty: not used):
    pass 1 marks the candidates it keeps and pass 2 tests only those, so each candidate's
    barycentrics are computed once (the candidates outnumber the kept pairs ~3-10x)."""
    n, d = X.shape
    marked = mark.shape[0] > 0
    for i in nb.prange(n):
        cid = cell_of(X, i, lo, cell, res)
        m = 0
        base = 0 if count_only else out_ptr[i]
        level = accept_level(best[i]) if dist < 0 else 0.0
        if dist < 0 and best[i] < NO_SIMPLEX:
            if count_only:
                out_ptr[i + 1] = 0
            continue
        for q in range(ptr[cid], ptr[cid + 1]):
            if marked and not count_only and mark[moff[i] + q - ptr[cid]] == 0:
                continue
            s = items[q]
            b0, b1, b2, b3 = bary_of(A, o, s, X, i, d)
            dm = 0.0
            if dist >= 0:
                dm = min(b0 * ginv[s, 0], min(b1 * ginv[s, 1], b2 * ginv[s, 2]))
                if d == 3:
                    dm = min(dm, b3 * ginv[s, 3])
                if dm < -dist:
                    continue
            elif min_bary(b0, b1, b2, b3, d) < level:
                continue
            if count_only and marked:
                mark[moff[i] + q - ptr[cid]] = 1
            if not count_only:
                j = base + m
                out_pt[j] = i
                out_sid[j] = s
                if dist >= 0:
                    out_d[j] = dm
                else:
                    b0, b1, b2, b3 = clamp_normalize(b0, b1, b2, b3)
                out_bary[j, 0] = b0
                out_bary[j, 1] = b1
                out_bary[j, 2] = b2
                if d == 3:
                    out_bary[j, 3] = b3
            m += 1
        if count_only:
            out_ptr[i + 1] = m


@nb.njit(parallel=True, cache=True)
def _candidate_counts(X, lo, cell, res, ptr, out):
    """Candidates (cell list length) of each point, out (n,)."""
    for i in nb.prange(X.shape[0]):
        cid = cell_of(X, i, lo, cell, res)
        out[i] = ptr[cid + 1] - ptr[cid]


MARK_BUDGET = 64_000_000
"""Most (point, candidate) bytes :meth:`SimplexLocator.pairs` marks in one call; bigger queries
test every candidate twice instead (the same result)."""


@nb.njit(parallel=True, cache=True)
def _grid_cells_kernel(A, o, gn, lo_s, hi_s, lo, cell, res, dilate, count_only, offsets, out_cells):
    """Cells of a uniform grid that each simplex can meet (bounding box, then the conservative
    barycentric test b_i(centre) + |g_i|_1 cell/2 + dilate |g_i| >= 0 for all i)."""
    S, d, _ = A.shape
    counts = np.zeros(S, np.int64)
    for s in nb.prange(S):
        c0 = np.empty(d, np.int64)
        ext = np.empty(d, np.int64)
        total = 1
        for k in range(d):
            a = int(np.floor((lo_s[s, k] - lo[k]) / cell))
            b = int(np.floor((hi_s[s, k] - lo[k]) / cell))
            a = min(max(a, 0), res - 1)
            b = min(max(b, 0), res - 1)
            c0[k] = a
            ext[k] = b - a + 1
            total *= ext[k]
        # slack per barycentric function
        sl = np.empty(d + 1)
        for i in range(d + 1):
            acc = 0.0
            for k in range(d):
                g = -A[s, :, k].sum() if i == 0 else A[s, i - 1, k]
                acc += abs(g)
            sl[i] = acc * 0.5 * cell * (1 + 1e-6) + 1e-6 + dilate * gn[s, i]
        m = 0
        x = np.empty(d)
        for t in range(total):
            rem = t
            cid = 0
            stride = 1
            for k in range(d):
                ck = c0[k] + rem % ext[k]
                rem //= ext[k]
                x[k] = lo[k] + (ck + 0.5) * cell - o[s, k]
                cid += ck * stride
                stride *= res
            tot = 0.0
            ok = True
            for r in range(d):
                v = 0.0
                for c in range(d):
                    v += A[s, r, c] * x[c]
                tot += v
                if v + sl[r + 1] < 0:
                    ok = False
                    break
            if ok and 1.0 - tot + sl[0] >= 0:
                if not count_only:
                    out_cells[offsets[s] + m] = cid
                m += 1
        counts[s] = m
    return counts


@dataclass
class Pairs:
    """Flat (CSR) point-simplex incidences: point i owns entries ptr[i]:ptr[i+1].

    ptr (n+1,), pt (P,) point of each entry, sid (P,), bary (P, d+1), dist (P,) or None.
    """

    ptr: torch.Tensor
    pt: torch.Tensor
    sid: torch.Tensor
    bary: torch.Tensor
    dist: torch.Tensor | None

    @property
    def counts(self) -> torch.Tensor:
        return self.ptr[1:] - self.ptr[:-1]

    def to(self, device) -> "Pairs":
        return Pairs(*(t.to(device) if t is not None else None for t in
                       (self.ptr, self.pt, self.sid, self.bary, self.dist)))


class SimplexLocator:
    """Grid-accelerated point-in-simplex queries.

    Parameters
    ----------
    corners : (s, d+1, d) float array
        Simplex corners in the unit frame.
    resolution : int, optional
        Grid cells per axis (default picked from the simplex count and size).
    device, dtype : torch device and dtype of queries.
    """

    def __init__(self, corners: np.ndarray, resolution: int | None = None, device="cpu",
                 dtype=torch.float32, dilate: float = 0.0, pair_budget: int = 8_000_000):
        corners = np.asarray(corners, dtype=np.float64)
        self.n_simplices, dp1, self.dim = corners.shape
        d = self.dim
        A, o = affine_inverse(corners)
        G = np.concatenate([-A.sum(1, keepdims=True), A], axis=1)  # (s, d+1, d) grad b_i
        gn = np.linalg.norm(G, axis=-1)
        self.dilate = float(dilate)
        lo_s, hi_s = corners.min(1) - dilate, corners.max(1) + dilate
        self.lo = lo_s.min(0) - 1e-6
        span = float((hi_s.max(0) + 1e-6 - self.lo).max())
        if resolution is None:
            resolution = self._pick_resolution(lo_s, hi_s, span, pair_budget)
        self.res = resolution
        self.cell = span / resolution
        args = (np.ascontiguousarray(A), np.ascontiguousarray(o), np.ascontiguousarray(gn),
                np.ascontiguousarray(lo_s), np.ascontiguousarray(hi_s), np.asarray(self.lo, np.float64),
                float(self.cell), int(resolution), float(dilate))
        counts = _grid_cells_kernel(*args, True, np.zeros(1, np.int64), np.zeros(1, np.int64))
        offsets = np.concatenate([[0], np.cumsum(counts)[:-1]]).astype(np.int64)
        cells = np.empty(int(counts.sum()), np.int64)
        _grid_cells_kernel(*args, False, offsets, cells)
        sid = np.repeat(np.arange(self.n_simplices), counts)
        order = np.argsort(cells, kind="stable")
        counts = np.bincount(cells, minlength=resolution ** d)
        ptr = np.concatenate([[0], np.cumsum(counts)])
        self.max_per_cell = int(counts.max())
        dev = torch.device(device)
        self.device, self.dtype = dev, dtype
        self._ptr = torch.as_tensor(ptr, device=dev)
        self._items = torch.as_tensor(sid[order], device=dev)
        self._A = torch.as_tensor(A, dtype=dtype, device=dev)
        self._o = torch.as_tensor(o, dtype=dtype, device=dev)
        self._lo = torch.as_tensor(self.lo, dtype=dtype, device=dev)
        self._ginv = torch.as_tensor(1.0 / gn, dtype=dtype, device=dev)
        # the CPU kernels compute barycentrics in float64 from these, whatever ``dtype``: rounding
        # the affine maps of thin simplices to float32 costs up to 1e-5 in W at cage vertices
        self._A64, self._o64 = np.ascontiguousarray(A), np.ascontiguousarray(o)
        # ... and so does the torch path (CUDA): float64 maps on the device
        self._A64t = torch.as_tensor(A, dtype=torch.float64, device=dev)
        self._o64t = torch.as_tensor(o, dtype=torch.float64, device=dev)
        self._strides = torch.as_tensor([resolution ** k for k in range(d)], device=dev)

    def _pick_resolution(self, lo_s, hi_s, span, budget: int) -> int:
        """Finest grid whose bounding-box (cell, simplex) table stays within ``budget``."""
        best = 8
        for R in (8, 16, 24, 32, 48, 64, 96, 128, 192, 256):
            if self.dim == 3 and R > 64:
                break
            cell = span / R
            pairs = float(np.prod(np.floor((hi_s - self.lo) / cell) - np.floor((lo_s - self.lo) / cell) + 1,
                                  axis=1).sum())
            if pairs > budget:
                break
            best = R
        return best

    def to(self, device) -> "SimplexLocator":
        dev = torch.device(device)
        for k in ("_ptr", "_items", "_A", "_o", "_A64t", "_o64t", "_lo", "_strides", "_ginv"):
            setattr(self, k, getattr(self, k).to(dev))
        self.device = dev
        return self

    def cells_of(self, X: torch.Tensor) -> torch.Tensor:
        c = torch.floor((X - self._lo) / self.cell).long().clamp_(0, self.res - 1)
        return (c * self._strides).sum(-1)

    def cpu_tables(self) -> tuple:
        """(lo (d,), cell ptr (R^d+1,), items, A (s, d, d), o (s, d)) as numpy, for CPU kernels:
        grid origin, per-cell CSR candidate lists and float64 affine maps b = A (x - o)."""
        if not hasattr(self, "_np"):
            self._np = (self.lo.astype(np.float64), self._ptr.cpu().numpy(), self._items.cpu().numpy(),
                        self._A64, self._o64)
        return self._np

    def _best_cpu(self, Xn: np.ndarray) -> np.ndarray:
        lo, ptr, items, A, o = self.cpu_tables()
        best = np.empty(len(Xn))
        _best_kernel(Xn, lo, self.cell, self.res, ptr, items, A, o, best)
        return best

    def covered(self, X: torch.Tensor, snap: float = SNAP_TOL) -> torch.Tensor:
        """(n,) bool: the point lies in a simplex, or within ``snap`` (barycentric) of one."""
        if self.device.type == "cpu":
            Xn = X.detach().cpu().numpy().astype(np.float64)
            return torch.from_numpy(self._best_cpu(np.ascontiguousarray(Xn)) >= -snap)
        return self._best_torch(X.to(self.device, torch.float64)) >= -snap

    def pairs(self, X: torch.Tensor, dist: float | None = None, snap: float = SNAP_TOL,
              backend: str = "auto") -> Pairs:
        """Flat incidences: simplices within ``dist`` of each point (raw barycentrics and signed
        distances in the locator's dtype; needs ``dilate >= dist``), or, with ``dist=None``, the
        simplices the point takes by the module's rule (clamped float64 barycentrics; none when it
        is farther than ``snap`` outside every simplex)."""
        if dist is not None and dist > self.dilate + 1e-12:
            raise ValueError(f"pairs(dist={dist}) needs a locator built with dilate >= dist")
        if self.device.type != "cpu" or backend == "torch":
            return self._pairs_torch(X.to(self.device, torch.float64), dist, snap)
        lo, ptr_c, items, A, o = self.cpu_tables()
        if not hasattr(self, "_ginv_np"):
            self._ginv_np = self._ginv.numpy().astype(np.float64)
        Xn = np.ascontiguousarray(X.detach().numpy().astype(np.float64))  # no copy if float64
        n, d = Xn.shape
        # taken simplices' barycentrics in float64 (the constraints hold to round-off), near pairs
        # (training) in the locator's dtype
        dt = np.float64 if dist is None or self.dtype == torch.float64 else np.float32
        dd = -1.0 if dist is None else float(dist)
        best = np.zeros(n)
        if dist is None:
            best = self._best_cpu(Xn)
            best[best < -snap] = NO_SIMPLEX * 10.0  # not covered: takes nothing
        ptr = np.zeros(n + 1, np.int64)
        e1, e2, e3 = np.zeros(1, np.int64), np.zeros((1, d + 1), dt), np.zeros(1, dt)
        moff = np.zeros(n + 1, np.int64)
        _candidate_counts(Xn, lo, self.cell, self.res, ptr_c, moff[1:])
        np.cumsum(moff, out=moff)
        mark = np.zeros(int(moff[-1]) if moff[-1] <= MARK_BUDGET else 0, np.uint8)
        _pairs_kernel(Xn, lo, self.cell, self.res, ptr_c, items, A, o, self._ginv_np, dd, best, True,
                      ptr, e1, e1, e2, e3, mark, moff)
        np.cumsum(ptr, out=ptr)
        P = int(ptr[-1])
        pt, sid = np.empty(P, np.int64), np.empty(P, np.int64)
        bary = np.empty((P, d + 1), dt)
        dists = np.empty(P if dist is not None else 1, dt)
        _pairs_kernel(Xn, lo, self.cell, self.res, ptr_c, items, A, o, self._ginv_np, dd, best, False,
                      ptr, pt, sid, bary, dists, mark, moff)
        return Pairs(torch.from_numpy(ptr), torch.from_numpy(pt), torch.from_numpy(sid), torch.from_numpy(bary),
                     torch.from_numpy(dists) if dist is not None else None)

    # ------------------------------------------------------------------ torch (any device)
    def _candidates(self, X, start, cnt):
        """Every (point, cell candidate) pair with its float64 barycentrics: pt, sid (P,), b (P, d+1)."""
        X = X.to(torch.float64)
        n = X.shape[0]
        pt = torch.repeat_interleave(torch.arange(n, device=self.device), cnt)
        offs = torch.arange(pt.numel(), device=self.device) - torch.repeat_interleave(
            torch.cumsum(cnt, 0) - cnt, cnt)
        sid = self._items[start[pt] + offs]
        b = torch.einsum("pij,pj->pi", self._A64t[sid], X[pt] - self._o64t[sid])
        b = torch.cat([1.0 - b.sum(-1, keepdim=True), b], dim=-1)
        return pt, sid, b

    def _cell_candidates(self, X):
        cell = self.cells_of(X)
        start = self._ptr[cell]
        return self._candidates(X, start, self._ptr[cell + 1] - start)

    def _best_torch(self, X: torch.Tensor) -> torch.Tensor:
        pt, _, b = self._cell_candidates(X)
        return _segment_max(b.min(-1).values, pt, X.shape[0])

    def _pairs_torch(self, X: torch.Tensor, dist: float | None, snap: float,
                     max_pairs: int = 4_000_000) -> Pairs:
        """Pure-torch :meth:`pairs` (any device); splits the batch to bound memory."""
        n = X.shape[0]
        cell = self.cells_of(X)
        if n > 1 and int((self._ptr[cell + 1] - self._ptr[cell]).sum()) > max_pairs:
            return concat_pairs([self._pairs_torch(Xc, dist, snap, max_pairs) for Xc in X.chunk(2)])
        pt, sid, b = self._cell_candidates(X)
        if dist is not None:
            dmin = (b * self._ginv.to(b.dtype)[sid]).min(-1).values
            keep = dmin >= -dist
            return _make_pairs(n, pt[keep], sid[keep], b[keep].to(self.dtype), dmin[keep].to(self.dtype))
        return self._take(n, pt, sid, b, snap)

    def _take(self, n, pt, sid, b, snap) -> Pairs:
        """The module's rule on candidate pairs sorted by point: (pt, sid (P,), b (P, d+1))."""
        mb = b.min(-1).values
        best = _segment_max(mb, pt, n)
        keep = (mb >= torch.clamp(best, max=0.0)[pt] - CONTAIN_TOL) & (best[pt] >= -snap)
        bc = b[keep].clamp_min(0)
        return _make_pairs(n, pt[keep], sid[keep], bc / bc.sum(-1, keepdim=True), None)

    def pairs_bruteforce(self, X: torch.Tensor, snap: float = SNAP_TOL) -> Pairs:
        """Reference for :meth:`pairs` (``dist=None``): every point against every simplex."""
        X = X.to(self.device, torch.float64)
        n = X.shape[0]
        per = max(1, 2_000_000 // max(self.n_simplices, 1))
        if n > per:
            return concat_pairs([self.pairs_bruteforce(Xc, snap) for Xc in X.split(per)])
        b = torch.einsum("sij,nsj->nsi", self._A64t, X[:, None] - self._o64t[None])
        b = torch.cat([1.0 - b.sum(-1, keepdim=True), b], dim=-1).reshape(n * self.n_simplices, -1)
        pt = torch.arange(n, device=self.device).repeat_interleave(self.n_simplices)
        sid = torch.arange(self.n_simplices, device=self.device).repeat(n)
        return self._take(n, pt, sid, b, snap)


def _segment_max(v: torch.Tensor, pt: torch.Tensor, n: int) -> torch.Tensor:
    return torch.full((n,), -torch.inf, dtype=v.dtype, device=v.device).scatter_reduce(
        0, pt, v, reduce="amax", include_self=True)


def _make_pairs(n, pt, sid, bary, dist) -> Pairs:
    cnt = torch.bincount(pt, minlength=n)
    ptr = torch.cat([cnt.new_zeros(1), torch.cumsum(cnt, 0)])
    return Pairs(ptr, pt, sid, bary, dist)


def concat_pairs(parts: list[Pairs]) -> Pairs:
    """Pairs of consecutive point batches as one."""
    ptr, offp, offn = [parts[0].ptr[:1]], 0, 0
    for p in parts:
        ptr.append(p.ptr[1:] + offp)
        offp += int(p.ptr[-1])
    pts = []
    for p in parts:
        pts.append(p.pt + offn)
        offn += p.ptr.numel() - 1
    dist = None if parts[0].dist is None else torch.cat([p.dist for p in parts])
    return Pairs(torch.cat(ptr), torch.cat(pts), torch.cat([p.sid for p in parts]),
                 torch.cat([p.bary for p in parts]), dist)
