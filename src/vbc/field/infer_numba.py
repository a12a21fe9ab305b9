"""Fused CPU inference: point location, head logits and the softplus mixture in one pass.

Why by hand: at inference the three stages (find the simplices containing each point, compute
their logits, mix their barycentrics) are each a short loop over the same (point, simplex) pairs;
run separately they write and re-read the pairs through memory and convert them between numpy and
torch three times. Fused, a point's candidates are tested, scored and mixed while they are hot in
cache, and nothing but W is written. Same function as ``VBCModel.coords_pairs`` (up to round-off);
barycentrics and the mixture are accumulated in float64, the logits in float32 like the network.
"""
from __future__ import annotations

import numba as nb
import numpy as np

from ..simplices.locate import _cell_of, bary_of, clamp_normalize, inside_tol
from .vecmath import softplus


@nb.njit(parallel=True, cache=True, fastmath=True, error_model="numpy")
def infer_coords(X, lo, cell, res, ptr, items, A, o, tol, simplices, h, Wt, bias, K, chunks, cap):
    """W (n, K) float64 and counts (n,) of containing simplices at unit-frame points X (n, d).

    h (n, H) float32 are the MLP features, Wt (S, H) / bias (S,) the head; ``cap`` bounds the
    simplices that contain one point (the largest candidate list of a grid cell). Rows of points
    in no simplex are zero with count 0.
    """
    n, d = X.shape
    H = h.shape[1]
    out = np.zeros((n, K))
    counts = np.zeros(n, np.int64)
    per = (n + chunks - 1) // chunks
    for c in nb.prange(chunks):
        zs = np.empty(cap)  # per chunk scratch: accepted simplices, their weights and barycentrics
        ss = np.empty(cap, np.int64)
        bs = np.empty((cap, 4))
        for i in range(c * per, min(n, (c + 1) * per)):
            cid = _cell_of(X, i, lo, cell, res)
            m = 0
            t = 0.0
            for q in range(ptr[cid], ptr[cid + 1]):
                s = items[q]
                b0, b1, b2, b3 = bary_of(A, o, s, X, i, d)
                if not inside_tol(b0, b1, b2, b3, tol):
                    continue
                bs[m, 0], bs[m, 1], bs[m, 2], bs[m, 3] = clamp_normalize(b0, b1, b2, b3)
                acc = bias[s]
                for k in range(H):
                    acc += h[i, k] * Wt[s, k]
                zs[m] = acc
                ss[m] = s
                m += 1
            counts[i] = m
            if m == 0:
                continue
            for j in range(m):  # a separate loop, so that it vectorizes
                zs[j] = softplus(zs[j])
            for j in range(m):
                t += zs[j]
            if t > 1e-300:
                inv = 1.0 / t
                for j in range(m):
                    zs[j] *= inv
            else:  # every logit underflowed: the uniform mixture is still a valid coordinate
                for j in range(m):
                    zs[j] = 1.0 / m
            for j in range(m):
                s = ss[j]
                for r in range(d + 1):
                    out[i, simplices[s, r]] += zs[j] * bs[j, r]
    return out, counts
