"""CPU kernels for the hash-grid encoding (numba), wrapped as a torch autograd Function.

Why by hand: in pure torch the backward pass of the table gather is a sort-based index_put that
dominates a CPU training step (tens to hundreds of ms per step); here the forward pass runs in
parallel over points and the backward pass in parallel over levels (each level owns its slice of
the table, so there are no write races). Same indexing and weights as ``encoding.py``.

A forward pass that will be differentiated keeps each point's corner rows and weights (L, n, 2^d)
for its backward pass, which then only scatters (no cell or hash computed twice; the same float32
weights added in the same order, so the gradient is the same bit for bit). The kept arrays come
from a small pool and go back to it after the backward pass: fresh megabyte-sized arrays every
step cost their page faults, which ate what keeping saves.
"""
from __future__ import annotations

import numba as nb
import numpy as np
import torch

P1 = np.uint64(2654435761)
P2 = np.uint64(805459861)


@nb.njit(cache=True, inline="always")
def _corner_index(c0, c1, c2, dim, r1, dense, mask):
    if dense:
        idx = np.uint64(c0) + np.uint64(c1) * np.uint64(r1)
        if dim == 3:
            idx += np.uint64(c2) * np.uint64(r1) * np.uint64(r1)
    else:
        idx = np.uint64(c0) ^ (np.uint64(c1) * P1)
        if dim == 3:
            idx ^= np.uint64(c2) * P2
    return np.int64(idx & mask)


@nb.njit(cache=True, inline="always")
def _cell(x, i, dim, R, smooth, b, f):
    """Lower corner b (int) and interpolation fractions f of point x[i] in a grid of resolution R."""
    for k in range(dim):
        p = x[i, k] * R
        fl = np.floor(p)
        b[k] = np.int64(fl)
        t = p - fl
        if smooth:
            t = t * t * (np.float32(3.0) - np.float32(2.0) * t)
        f[k] = t


@nb.njit(cache=True, inline="always")
def _corner(c, b, f, dim, r1, dense, mask):
    """Table row and interpolation weight of corner c (bit k = upper side along axis k)."""
    w = np.float32(1.0)
    for k in range(dim):
        w *= f[k] if (c >> k) & 1 else np.float32(1.0) - f[k]
    c2 = b[2] + ((c >> 2) & 1) if dim == 3 else 0
    return _corner_index(b[0] + (c & 1), b[1] + ((c >> 1) & 1), c2, dim, r1, dense, mask), w


@nb.njit(parallel=True, cache=True)
def hashgrid_forward(x, table, res, dense, smooth, rows, weights):
    """Features (n, L * F) of points x (n, d). With ``rows`` (L, n, 2^d) int32 and ``weights``
    (L, n, 2^d) float32 (not empty: :data:`NOT_KEPT` keeps nothing), also each corner's table row
    and weight, for :func:`hashgrid_backward_kept`."""
    n, dim = x.shape
    L, T, F = table.shape
    out = np.zeros((n, L * F), np.float32)
    mask = np.uint64(T - 1)
    keep = rows.size > 0
    for i in nb.prange(n):
        b = np.zeros(3, np.int64)
        f = np.zeros(3, np.float32)
        for l in range(L):
            _cell(x, i, dim, np.float32(res[l]), smooth, b, f)
            for c in range(1 << dim):
                row, w = _corner(c, b, f, dim, res[l] + 1, dense[l], mask)
                if keep:
                    rows[l, i, c] = row
                    weights[l, i, c] = w
                for q in range(F):
                    out[i, l * F + q] += w * table[l, row, q]
    return out


NOT_KEPT = (np.empty((0, 0, 0), np.int32), np.empty((0, 0, 0), np.float32))
"""What :func:`hashgrid_forward` gets as ``rows, weights`` to keep no corners."""


@nb.njit(parallel=True, cache=True)
def hashgrid_backward_kept(rows, weights, grad_out, T, F):
    """The table's gradient (L, T, F) from the corners :func:`hashgrid_forward` kept:
    :func:`hashgrid_backward`'s sums, term for term in the same order."""
    L, n, C = rows.shape
    g = np.zeros((L, T, F), np.float32)
    for l in nb.prange(L):
        for i in range(n):
            for c in range(C):
                row = rows[l, i, c]
                w = weights[l, i, c]
                for q in range(F):
                    g[l, row, q] += w * grad_out[i, l * F + q]
    return g


@nb.njit(parallel=True, cache=True)
def hashgrid_backward(x, grad_out, L, T, F, res, dense, smooth):
    n, dim = x.shape
    g = np.zeros((L, T, F), np.float32)
    mask = np.uint64(T - 1)
    for l in nb.prange(L):
        b = np.zeros(3, np.int64)
        f = np.zeros(3, np.float32)
        for i in range(n):
            _cell(x, i, dim, np.float32(res[l]), smooth, b, f)
            for c in range(1 << dim):
                row, w = _corner(c, b, f, dim, res[l] + 1, dense[l], mask)
                for q in range(F):
                    g[l, row, q] += w * grad_out[i, l * F + q]
    return g


_POOL: list[tuple[np.ndarray, np.ndarray]] = []
"""Flat kept-corner arrays (int32 rows, float32 weights) free for reuse, at most
:data:`POOL_SIZE`. A step's point count varies (the stencil centres it evaluates), so a pair
serves any pass that fits its capacity, as a view of its first L * n * 2^d entries."""
POOL_SIZE = 4
HEADROOM = 1.25
"""A new pair holds this many times the entries asked for, so the next steps' counts fit it."""


def _take(shape: tuple) -> tuple[np.ndarray, np.ndarray]:
    need = int(np.prod(shape))
    for _ in range(len(_POOL)):
        try:  # list.pop is atomic: fits in threads of one process never share a pair
            rows, weights = _POOL.pop()
        except IndexError:
            break
        if rows.size >= need:
            return rows[:need].reshape(shape), weights[:need].reshape(shape)
        # too small for this pass: dropped, and a bigger pair made below
    cap = int(need * HEADROOM) + 1
    rows, weights = np.empty(cap, np.int32), np.empty(cap, np.float32)
    return rows[:need].reshape(shape), weights[:need].reshape(shape)


def _give_back(kept: tuple[np.ndarray, np.ndarray]) -> None:
    rows, weights = (a.base if a.base is not None else a for a in kept)  # the flat pair
    if len(_POOL) < POOL_SIZE:
        _POOL.append((rows, weights))


class HashGridFunction(torch.autograd.Function):
    """features = encode(x; table); gradients flow to the table only (not to x).

    ``keep``: the caller will differentiate (grad enabled, table requires grad), so the forward
    pass keeps the corners for the backward pass; otherwise the backward pass recomputes them.
    """

    @staticmethod
    def forward(ctx, x, table, res, dense, smooth, keep=False):
        xn = x.detach().contiguous().numpy().astype(np.float32, copy=False)
        tn = table.detach().contiguous().numpy()
        ctx.meta = (res, dense, smooth, table.shape)
        ctx.save_for_backward(x)  # a reference, no copy: what a second backward (retain_graph) recomputes from
        if keep and len(xn):
            L, T, F = table.shape
            rows, weights = _take((L, len(xn), 1 << xn.shape[1]))
            out = hashgrid_forward(xn, tn, res, dense, smooth, rows, weights)
            ctx.kept = (rows, weights)
            return torch.from_numpy(out)
        ctx.kept = None
        return torch.from_numpy(hashgrid_forward(xn, tn, res, dense, smooth, *NOT_KEPT))

    @staticmethod
    def backward(ctx, grad_out):
        res, dense, smooth, shape = ctx.meta
        L, T, F = shape
        go = grad_out.detach().contiguous().float().numpy()
        if ctx.kept is not None:
            kept, ctx.kept = ctx.kept, None
            g = hashgrid_backward_kept(kept[0], kept[1], go, T, F)
            _give_back(kept)  # a second backward through this graph recomputes (retain_graph)
            return None, torch.from_numpy(g), None, None, None, None
        (x,) = ctx.saved_tensors
        g = hashgrid_backward(x.detach().contiguous().numpy().astype(np.float32, copy=False),
                              go, L, T, F, res, dense, smooth)
        return None, torch.from_numpy(g), None, None, None, None
