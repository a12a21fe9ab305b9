"""CPU kernel for the sparse head: logits of (point, simplex) pairs, with its backward pass.

Why by hand: torch's CSR ``sampled_addmm`` spends most of its backward pass sorting (CSR
transposes) and the gather formulation materializes (pairs x hidden) tensors; a fused numba loop
computes the P dot products directly. Backward: dL/dh in parallel over points (CSR rows are
contiguous, no races), dL/dW and dL/db into one buffer per thread chunk, then summed.
"""
from __future__ import annotations

import numba as nb
import numpy as np
import torch


@nb.njit(parallel=True, cache=True)
def pair_logits_forward(h, W, b, ptr, sid):
    n, H = h.shape
    out = np.empty(sid.shape[0], np.float32)
    for i in nb.prange(n):
        for j in range(ptr[i], ptr[i + 1]):
            s = sid[j]
            acc = b[s]
            for k in range(H):
                acc += h[i, k] * W[s, k]
            out[j] = acc
    return out


@nb.njit(parallel=True, cache=True)
def pair_logits_backward(h, W, ptr, sid, g, chunks):
    n, H = h.shape
    S = W.shape[0]
    gh = np.zeros((n, H), np.float32)
    gW = np.zeros((chunks, S, H), np.float32)
    gb = np.zeros((chunks, S), np.float32)
    per = (n + chunks - 1) // chunks
    for c in nb.prange(chunks):
        for i in range(c * per, min(n, (c + 1) * per)):
            for j in range(ptr[i], ptr[i + 1]):
                s = sid[j]
                gj = g[j]
                gb[c, s] += gj
                for k in range(H):
                    gh[i, k] += gj * W[s, k]
                    gW[c, s, k] += gj * h[i, k]
    return gh, gW.sum(0), gb.sum(0)


class PairLogits(torch.autograd.Function):
    """out[j] = h[pt[j]] . W[sid[j]] + b[sid[j]] for CSR pairs (ptr, sid)."""

    @staticmethod
    def forward(ctx, h, W, b, ptr, sid):
        hn = h.detach().float().contiguous().numpy()
        Wn = W.detach().float().contiguous().numpy()
        bn = b.detach().float().contiguous().numpy()
        pn, sn = ptr.numpy(), sid.numpy()
        ctx.save_for_backward(h, W)
        ctx.csr = (pn, sn)
        return torch.from_numpy(pair_logits_forward(hn, Wn, bn, pn, sn))

    @staticmethod
    def backward(ctx, g):
        h, W = ctx.saved_tensors
        pn, sn = ctx.csr
        chunks = max(1, nb.get_num_threads())
        gh, gW, gb = pair_logits_backward(h.detach().float().contiguous().numpy(),
                                          W.detach().float().contiguous().numpy(), pn, sn,
                                          g.detach().float().contiguous().numpy(), chunks)
        return torch.from_numpy(gh), torch.from_numpy(gW), torch.from_numpy(gb), None, None
