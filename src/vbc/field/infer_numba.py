"""Fused CPU inference: point location, head logits and the softplus mixture in one pass.

Why by hand: at inference the three stages (find the simplices containing each point, compute
their logits, mix their barycentrics) are each a short loop over the same (point, simplex) pairs;
run separately they write and re-read the pairs through memory and convert them between numpy and
torch three times. Fused, a point's candidates are tested, scored and mixed while they are hot in
cache, and nothing but W is written. Same function as ``VBCModel.coords_pairs``: the location rule
of ``simplices/locate.py`` and the mixture rule of ``field/mixture.py`` (``finish_row``);
barycentrics and the mixture in float64, the logits in float32 like the network, by the
training kernels' ``head_logit`` (its eight in-order lanes; the tree adding them may be
reassociated here). Compiled with
fast-math, the kernel cannot see non-finite values: the caller sends a field with non-finite
features or weights down the pair path instead (``VBCModel._coords_fused``).
"""
from __future__ import annotations

import numba as nb
import numpy as np

from ..simplices.locate import (CONTAIN_TOL, NO_SIMPLEX, SNAP_TOL, accept_level, bary_of, cell_of,
                                clamp_normalize, min_bary)
from .pairs_numba import finish_row, head_logit
from .vecmath import softplus


@nb.njit(inline="always", fastmath=True, cache=True)
def _take(k, s, b0, b1, b2, b3, bs, ss, lg, h, i, Wt, bias):
    """Put simplex s, its clamped barycentrics and its logit in slot k of the scratch; k + 1."""
    bs[k, 0], bs[k, 1], bs[k, 2], bs[k, 3] = clamp_normalize(b0, b1, b2, b3)
    ss[k] = s
    lg[k] = head_logit(h, i, Wt, bias, s)
    return k + 1


@nb.njit(parallel=True, cache=True, fastmath=True, error_model="numpy")
def infer_coords(X, lo, cell, res, ptr, items, A, o, simplices, h, Wt, bias, K, chunks, cap):
    """W (n, K) float64 and counts (n,) of the simplices each point takes, at unit-frame points
    X (n, d).

    h (n, H) float32 are the MLP features, Wt (S, H) / bias (S,) the head; ``cap`` bounds the
    candidates of one point (the largest candidate list of a grid cell). Rows of points that
    take no simplex are zero with count 0.
    """
    n, d = X.shape
    out = np.zeros((n, K))
    counts = np.zeros(n, np.int64)
    per = (n + chunks - 1) // chunks
    no_chi = np.zeros(0)
    for c in nb.prange(chunks):
        lg = np.empty(cap)  # per chunk scratch: candidates, their logits, weights and barycentrics
        zs = np.empty(cap)
        mb = np.empty(cap)
        ss = np.empty(cap, np.int64)
        bs = np.empty((cap, 4))
        for i in range(c * per, min(n, (c + 1) * per)):
            cid = cell_of(X, i, lo, cell, res)
            # locate.py's rule in one pass: simplices containing the point (to CONTAIN_TOL) are
            # taken at once from the front of the scratch arrays; near misses (within SNAP_TOL)
            # wait at the back and are taken only if the point is in no simplex (best < 0)
            k = 0
            r = cap
            best = NO_SIMPLEX * 10.0
            for q in range(ptr[cid], ptr[cid + 1]):
                s = items[q]
                b0, b1, b2, b3 = bary_of(A, o, s, X, i, d)
                v = min_bary(b0, b1, b2, b3, d)
                if v < -SNAP_TOL:
                    continue
                best = max(best, v)
                if v >= -CONTAIN_TOL:
                    k = _take(k, s, b0, b1, b2, b3, bs, ss, lg, h, i, Wt, bias)
                else:
                    r -= 1
                    bs[r, 0], bs[r, 1], bs[r, 2], bs[r, 3] = b0, b1, b2, b3
                    mb[r] = v
                    ss[r] = s
            if best < 0:
                level = accept_level(best)
                for j in range(r, cap):
                    if mb[j] < level:
                        continue
                    k = _take(k, ss[j], bs[j, 0], bs[j, 1], bs[j, 2], bs[j, 3], bs, ss, lg, h, i, Wt, bias)
            counts[i] = k
            if k == 0:
                continue
            for j in range(k):  # a loop of its own, so that it vectorizes
                zs[j] = softplus(lg[j])
            t = 0.0
            for j in range(k):
                t += zs[j]
            finish_row(lg, no_chi, zs, 0, k, False, t, 1.0)  # the caller checked that h, Wt, bias are finite
            for j in range(k):
                s = ss[j]
                for r in range(d + 1):
                    out[i, simplices[s, r]] += zs[j] * bs[j, r]
    return out, counts
