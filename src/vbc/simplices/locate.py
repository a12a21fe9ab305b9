"""Point location: which virtual simplices contain each query point, and where.

A uniform grid over the unit box stores, per cell, the simplices whose bounding box meets it
(CSR arrays). A query gathers the candidates of each point's cell, computes barycentrics with
precomputed per-simplex affine inverses, keeps those inside (within ``tol``) and packs them into
padded tensors. Everything after construction is torch, on the locator's device.
"""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import torch

import numba as nb

from ..geometry.barycentric import affine_inverse


@nb.njit(cache=True, inline="always")
def _cell_of(X, i, lo, cell, res):
    """Linear index of the grid cell holding point X[i] (clamped to the grid)."""
    cid = 0
    stride = 1
    for k in range(X.shape[1]):
        ck = int(np.floor((X[i, k] - lo[k]) / cell))
        ck = min(max(ck, 0), res - 1)
        cid += ck * stride
        stride *= res
    return cid


@nb.njit(cache=True, inline="always", fastmath=True)
def bary_of(A, o, s, X, i, d):
    """Barycentrics (b0, b1, b2, b3) of point X[i] in simplex s, b_{1..d} = A_s (x - o_s); b3 = 0
    in 2D. Unrolled per dimension: with loops over a run-time d the kernels ran about 2x slower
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


@nb.njit(cache=True, inline="always", fastmath=True)
def inside_tol(b0, b1, b2, b3, tol):
    """All barycentrics >= -tol (b3 is 0 in 2D)."""
    return b0 >= -tol and b1 >= -tol and b2 >= -tol and b3 >= -tol


@nb.njit(cache=True, inline="always", fastmath=True)
def clamp_normalize(b0, b1, b2, b3):
    """Barycentrics accepted within a tolerance, clamped to >= 0 and renormalized to sum 1."""
    b0, b1, b2, b3 = max(b0, 0.0), max(b1, 0.0), max(b2, 0.0), max(b3, 0.0)
    inv = 1.0 / (b0 + b1 + b2 + b3)
    return b0 * inv, b1 * inv, b2 * inv, b3 * inv


@nb.njit(parallel=True, cache=True, fastmath=True)
def _locate_kernel(X, lo, cell, res, ptr, items, A, o, tol, out_idx, out_bary, counts):
    """CPU point location (numba): candidates of each point's cell -> padded (n, m) arrays.

    Why by hand: on the CPU the gather-heavy torch formulation spends ~60 ns per candidate pair
    in tensor traffic; a fused loop is an order of magnitude faster. Points with more than m
    containing simplices report their true count in ``counts`` (caller retries with larger m).
    Unused slots are left as given (the caller passes zeroed arrays)."""
    n, d = X.shape
    m_cap = out_idx.shape[1]
    for i in nb.prange(n):
        cid = _cell_of(X, i, lo, cell, res)
        m = 0
        for q in range(ptr[cid], ptr[cid + 1]):
            s = items[q]
            b0, b1, b2, b3 = bary_of(A, o, s, X, i, d)
            if not inside_tol(b0, b1, b2, b3, tol):
                continue
            m += 1
            if m > m_cap:  # counted only; the caller retries with more room
                continue
            w = m - 1
            b0, b1, b2, b3 = clamp_normalize(b0, b1, b2, b3)
            out_bary[i, w, 0] = b0
            out_bary[i, w, 1] = b1
            out_bary[i, w, 2] = b2
            if d == 3:
                out_bary[i, w, 3] = b3
            out_idx[i, w] = s
        counts[i] = m


@nb.njit(parallel=True, cache=True, fastmath=True)
def _pairs_kernel(X, lo, cell, res, ptr, items, A, o, ginv, dist, tol, count_only, out_ptr,
                  out_pt, out_sid, out_bary, out_d):
    """Flat (CSR) point location. ``dist >= 0``: keep simplices within that distance, raw
    barycentrics + signed distance (training). ``dist < 0``: keep simplices containing the point
    within barycentric ``tol``, clamped and renormalized barycentrics (inference).
    Pass 1 (count_only) writes counts into out_ptr[1:], pass 2 fills from out_ptr offsets."""
    n, d = X.shape
    for i in nb.prange(n):
        cid = _cell_of(X, i, lo, cell, res)
        m = 0
        base = 0 if count_only else out_ptr[i]
        for q in range(ptr[cid], ptr[cid + 1]):
            s = items[q]
            b0, b1, b2, b3 = bary_of(A, o, s, X, i, d)
            dm = 0.0
            if dist >= 0:
                dm = min(b0 * ginv[s, 0], min(b1 * ginv[s, 1], b2 * ginv[s, 2]))
                if d == 3:
                    dm = min(dm, b3 * ginv[s, 3])
                if dm < -dist:
                    continue
            elif not inside_tol(b0, b1, b2, b3, tol):
                continue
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


@dataclass
class Near:
    """Simplices within a distance of each point: idx, raw bary, signed distance dist, mask."""

    idx: torch.Tensor
    bary: torch.Tensor
    dist: torch.Tensor
    mask: torch.Tensor


@dataclass
class Located:
    """Simplices containing each point.

    idx : (n, m) int64, simplex indices (0 where ``mask`` is False)
    bary : (n, m, d+1) float, barycentric coordinates of the point in each (0 where masked)
    mask : (n, m) bool
    """

    idx: torch.Tensor
    bary: torch.Tensor
    mask: torch.Tensor

    @property
    def covered(self) -> torch.Tensor:
        """(n,) bool: the point lies in at least one simplex."""
        return self.mask.any(1)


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

    def query(self, X: torch.Tensor, tol: float = 1e-6, max_pairs: int = 4_000_000) -> Located:
        """Locate points ``X`` (n, d) given in the unit frame (any float dtype)."""
        if self.device.type == "cpu":
            return self._query_cpu(X.to(self.device), tol)
        return self._query_torch(X.to(self.device, torch.float64), tol, max_pairs)

    def _query_torch(self, X: torch.Tensor, tol: float = 1e-6, max_pairs: int = 4_000_000) -> Located:
        """Pure-torch location (any device): gather the cell candidates, test, pack."""
        n = X.shape[0]
        cell = self.cells_of(X)
        start, stop = self._ptr[cell], self._ptr[cell + 1]
        cnt = stop - start
        total = int(cnt.sum())
        if total > max_pairs and n > 1:  # bound memory: split the batch
            parts = max(2, -(-total // max_pairs))
            return _concat([self._query_torch(Xc, tol, max_pairs) for Xc in X.chunk(parts)])
        pt, sid, b = self._candidates(X, start, cnt)
        keep = (b >= -tol).all(-1)
        return self._pack(n, pt[keep], sid[keep], b[keep])

    def cpu_tables(self) -> tuple:
        """(lo (d,), cell ptr (R^d+1,), items, A (s, d, d), o (s, d)) as numpy, for CPU kernels:
        grid origin, per-cell CSR candidate lists and float64 affine maps b = A (x - o)."""
        if not hasattr(self, "_np"):
            self._np = (self.lo.astype(np.float64), self._ptr.cpu().numpy(), self._items.cpu().numpy(),
                        self._A64, self._o64)
        return self._np

    def _query_cpu(self, X: torch.Tensor, tol: float) -> Located:
        if not hasattr(self, "_m_guess"):
            self._m_guess = 8
        lo, ptr, items, A, o = self.cpu_tables()
        Xn = X.detach().numpy().astype(np.float64)
        n, d = Xn.shape
        counts = np.zeros(n, np.int64)
        dt = np.float32 if self.dtype == torch.float32 else np.float64
        while True:
            m = self._m_guess
            idx = np.zeros((n, m), np.int64)  # calloc: cheaper than zero-filling unused slots
            bary = np.zeros((n, m, d + 1), dt)
            _locate_kernel(Xn, lo, self.cell, self.res, ptr, items, A, o, tol, idx, bary, counts)
            need = int(counts.max()) if n else 0
            if need <= m:
                break
            self._m_guess = need
        m_used = max(need, 1)
        mask = np.arange(m_used)[None] < counts[:, None]
        return Located(idx=torch.from_numpy(idx[:, :m_used]), bary=torch.from_numpy(bary[:, :m_used]),
                       mask=torch.from_numpy(mask))

    def pairs(self, X: torch.Tensor, dist: float | None = None, tol: float = 1e-6,
              backend: str = "auto") -> Pairs:
        """Flat incidences: simplices within ``dist`` of each point (raw barycentrics and signed
        distances; needs ``dilate >= dist``), or, with ``dist=None``, containing it within
        barycentric ``tol`` (clamped barycentrics)."""
        if dist is not None and dist > self.dilate + 1e-12:
            raise ValueError(f"pairs(dist={dist}) needs a locator built with dilate >= dist")
        X64 = X if X.dtype == torch.float64 and X.device.type == "cpu" else None  # kept exact
        n = X.shape[0]
        if self.device.type != "cpu" or backend == "torch":
            X = X.to(self.device, torch.float64)  # barycentrics in float64 (see __init__)
            if dist is None:
                loc = self._query_torch(X, tol)
                m = loc.mask
                pt = torch.arange(n, device=self.device)[:, None].expand_as(m)[m]
                cnt = m.sum(1)
                ptr = torch.cat([cnt.new_zeros(1), torch.cumsum(cnt, 0)])
                return Pairs(ptr, pt, loc.idx[m], loc.bary[m], None)
            nr = self.query_near(X, dist, backend="torch")
            m = nr.mask
            pt = torch.arange(n, device=self.device)[:, None].expand_as(m)[m]
            cnt = m.sum(1)
            ptr = torch.cat([cnt.new_zeros(1), torch.cumsum(cnt, 0)])
            return Pairs(ptr, pt, nr.idx[m], nr.bary[m].to(self.dtype), nr.dist[m].to(self.dtype))
        X = X.to(self.device, self.dtype)
        lo, ptr_c, items, A, o = self.cpu_tables()
        if not hasattr(self, "_ginv_np"):
            self._ginv_np = self._ginv.numpy().astype(np.float64)
        Xn = (X64 if X64 is not None else X).detach().numpy().astype(np.float64)
        d = Xn.shape[1]
        dt = np.float32 if self.dtype == torch.float32 else np.float64
        dd = -1.0 if dist is None else float(dist)
        ptr = np.zeros(n + 1, np.int64)
        e1, e2, e3 = np.zeros(1, np.int64), np.zeros((1, d + 1), dt), np.zeros(1, dt)
        _pairs_kernel(Xn, lo, self.cell, self.res, ptr_c, items, A, o, self._ginv_np, dd, tol, True,
                      ptr, e1, e1, e2, e3)
        np.cumsum(ptr, out=ptr)
        P = int(ptr[-1])
        pt, sid = np.empty(P, np.int64), np.empty(P, np.int64)
        bary = np.empty((P, d + 1), dt)
        dists = np.empty(P if dist is not None else 1, dt)
        _pairs_kernel(Xn, lo, self.cell, self.res, ptr_c, items, A, o, self._ginv_np, dd, tol, False,
                      ptr, pt, sid, bary, dists)
        return Pairs(torch.from_numpy(ptr), torch.from_numpy(pt), torch.from_numpy(sid), torch.from_numpy(bary),
                     torch.from_numpy(dists) if dist is not None else None)

    def query_near(self, X: torch.Tensor, dist: float, backend: str = "auto") -> Near:
        """Simplices whose boundary is within ``dist`` (unit frame) of each point, or that contain
        it; needs a locator built with ``dilate >= dist``."""
        if dist > self.dilate + 1e-12:
            raise ValueError(f"query_near(dist={dist}) needs a locator built with dilate >= dist")
        if self.device.type == "cpu" and backend != "torch":
            pr = self.pairs(X.to(self.device, self.dtype), dist)
            return self._pack_near(X.shape[0], pr.pt, pr.sid, pr.bary, pr.dist)
        X = X.to(self.device, torch.float64)
        n = X.shape[0]
        cell = self.cells_of(X)
        start = self._ptr[cell]
        pt, sid, b = self._candidates(X, start, self._ptr[cell + 1] - start)
        dmin = (b * self._ginv[sid]).min(-1).values
        keep = dmin >= -dist
        return self._pack_near(n, pt[keep], sid[keep], b[keep], dmin[keep])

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

    def _pack_near(self, n, pt, sid, b, dmin) -> Near:
        """Pad flat near-pairs (sorted by point) into (n, m) tensors."""
        cnt = torch.bincount(pt, minlength=n)
        m = max(int(cnt.max()) if pt.numel() else 0, 1)
        rank = torch.arange(pt.numel(), device=pt.device) - torch.repeat_interleave(
            torch.cumsum(cnt, 0) - cnt, cnt)
        idx = torch.zeros((n, m), dtype=torch.long, device=pt.device)
        bary = torch.zeros((n, m, self.dim + 1), dtype=b.dtype, device=pt.device)
        dd = torch.zeros((n, m), dtype=b.dtype, device=pt.device)
        mask = torch.zeros((n, m), dtype=torch.bool, device=pt.device)
        idx[pt, rank], bary[pt, rank], dd[pt, rank], mask[pt, rank] = sid, b, dmin, True
        return Near(idx=idx, bary=bary, dist=dd, mask=mask)

    def query_bruteforce(self, X: torch.Tensor, tol: float = 1e-6) -> Located:
        """Reference implementation: every point against every simplex (float64 barycentrics)."""
        X = X.to(self.device, torch.float64)
        n = X.shape[0]
        per = max(1, 2_000_000 // max(self.n_simplices, 1))
        if n > per:
            return _concat([self.query_bruteforce(Xc, tol) for Xc in X.split(per)])
        b = torch.einsum("sij,nsj->nsi", self._A64t, X[:, None] - self._o64t[None])
        b = torch.cat([1.0 - b.sum(-1, keepdim=True), b], dim=-1)
        keep = (b >= -tol).all(-1)
        pt, sid = keep.nonzero(as_tuple=True)
        return self._pack(n, pt, sid, b[pt, sid])

    def _pack(self, n, pt, sid, b) -> Located:
        d1 = self.dim + 1
        cnt = torch.bincount(pt, minlength=n)
        m = int(cnt.max()) if n and pt.numel() else 0
        m = max(m, 1)
        rank = torch.arange(pt.numel(), device=self.device) - torch.repeat_interleave(
            torch.cumsum(cnt, 0) - cnt, cnt)
        idx = torch.zeros((n, m), dtype=torch.long, device=self.device)
        bary = torch.zeros((n, m, d1), dtype=b.dtype, device=self.device)
        mask = torch.zeros((n, m), dtype=torch.bool, device=self.device)
        idx[pt, rank] = sid
        # clamp the tolerance band so that barycentrics are non-negative and sum to one
        bc = b.clamp_min(0)
        bary[pt, rank] = bc / bc.sum(-1, keepdim=True)
        mask[pt, rank] = True
        return Located(idx=idx, bary=bary, mask=mask)


def _concat(parts: list[Located]) -> Located:
    m = max(p.idx.shape[1] for p in parts)

    def pad(t, fill=0):
        extra = m - t.shape[1]
        if extra == 0:
            return t
        shape = (t.shape[0], extra) + tuple(t.shape[2:])
        return torch.cat([t, torch.full(shape, fill, dtype=t.dtype, device=t.device)], 1)

    return Located(idx=torch.cat([pad(p.idx) for p in parts]),
                   bary=torch.cat([pad(p.bary) for p in parts]),
                   mask=torch.cat([pad(p.mask, False) for p in parts]))
