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


@nb.njit(parallel=True, cache=True, fastmath=True)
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


@nb.njit(parallel=True, cache=True, fastmath=True)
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


@nb.njit(cache=True, inline="always", fastmath=True)
def _softplus(l):
    # cut-offs keep exp() out of the subnormal range, where every later step runs far slower
    if l > 20.0:
        return l
    if l < -80.0:
        return np.float32(0.0)
    return l + np.log1p(np.exp(-l)) if l > 0 else np.log1p(np.exp(l))


@nb.njit(cache=True, inline="always", fastmath=True)
def _sigmoid(l):
    if l > 20.0:
        return np.float32(1.0)
    if l < -80.0:
        return np.float32(0.0)
    return np.float32(1.0) / (np.float32(1.0) + np.exp(-l))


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


@nb.njit(parallel=True, cache=True, fastmath=True)
def mix_forward(logits, chi, bary, cols, ptr, K):
    """W[i] = sum_j p_j B_j with p_j = softplus(l_j) chi_j / sum_k softplus(l_k) chi_k.

    Returns W (n, K), the total weight per point (n,) and z_j = softplus(l_j) chi_j (P,)."""
    n = ptr.shape[0] - 1
    d1 = bary.shape[1]
    W = np.zeros((n, K), np.float32)
    tot = np.zeros(n, np.float32)
    z = np.empty(logits.shape[0], np.float32)
    for i in nb.prange(n):
        t = np.float32(0.0)
        for j in range(ptr[i], ptr[i + 1]):
            zj = np.float32(_softplus(logits[j])) * chi[j]
            z[j] = zj
            t += zj
        tot[i] = t
        if t > 1e-12:
            inv = np.float32(1.0) / t
            for j in range(ptr[i], ptr[i + 1]):
                p = z[j] * inv
                for r in range(d1):
                    W[i, cols[j, r]] += p * bary[j, r]
    return W, tot, z


@nb.njit(parallel=True, cache=True, fastmath=True)
def mix_backward(logits, chi, bary, cols, ptr, tot, z, G):
    n = ptr.shape[0] - 1
    d1 = bary.shape[1]
    gl = np.zeros(logits.shape[0], np.float32)
    for i in nb.prange(n):
        t = tot[i]
        if t <= 1e-12:
            continue
        inv = np.float32(1.0) / t
        abar = np.float32(0.0)
        for j in range(ptr[i], ptr[i + 1]):
            a = np.float32(0.0)
            for r in range(d1):
                a += bary[j, r] * G[i, cols[j, r]]
            gl[j] = a
            abar += z[j] * inv * a
        for j in range(ptr[i], ptr[i + 1]):
            gl[j] = chi[j] * _sigmoid(logits[j]) * (gl[j] - abar) * inv
    return gl


class MixPairs(torch.autograd.Function):
    """(logits (P,), chi (P,)) -> (W (n, K), total weight (n,)); gradient to the logits."""

    @staticmethod
    def forward(ctx, logits, chi, bary, cols, ptr, K):
        args = (logits.detach().float().contiguous().numpy(), chi.detach().float().contiguous().numpy(),
                bary.detach().float().contiguous().numpy(), cols.numpy(), ptr.numpy())
        W, tot, z = mix_forward(*args, K)
        ctx.args, ctx.tot, ctx.z = args, tot, z
        return torch.from_numpy(W), torch.from_numpy(tot)

    @staticmethod
    def backward(ctx, gW, gtot):
        gl = mix_backward(*ctx.args, ctx.tot, ctx.z, gW.detach().float().contiguous().numpy())
        return torch.from_numpy(gl), None, None, None, None, None
