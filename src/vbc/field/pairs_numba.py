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

from .vecmath import sigmoid, softplus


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


@nb.njit(inline="always", fastmath=True, error_model="numpy", cache=True)
def mollifier(dist, r, delta, lo, span):
    """Smoothed simplex indicator of eq. 21-22 (as ``model.mollifier``); below 1e-30 -> 0, so
    that no subnormal enters the later products."""
    c = (sigmoid(delta * min(max(dist / r, -1.0), 1.0)) - lo) / span
    return c if c >= 1e-30 else 0.0


@nb.njit(parallel=True, cache=True, fastmath=True, error_model="numpy")
def mix_forward(logits, dist, r, delta, bary, sid, simplices, ptr, K):
    """W[i] = sum_j p_j B_j with p_j = softplus(l_j) chi_j / sum_k softplus(l_k) chi_k.

    chi_j is the mollified indicator of the pair's signed distance ``dist`` (P,), or 1 when
    ``dist`` is empty (exact indicator, inference). Returns W (n, K), the total weight per point
    (n,), z_j = softplus(l_j) chi_j (P,) and chi (P,). The transcendental loops run over each
    point's contiguous pairs on their own, so that they vectorize (vecmath)."""
    n = ptr.shape[0] - 1
    d1 = bary.shape[1]
    P = logits.shape[0]
    exact = dist.shape[0] == 0
    lo = sigmoid(-delta)
    span = sigmoid(delta) - lo
    W = np.zeros((n, K), np.float32)
    tot = np.zeros(n, np.float32)
    live = np.zeros(n, np.float32)  # tot where the gradient flows; 0 on uniform-fallback rows
    z = np.empty(P, np.float32)
    chi = np.empty(P if not exact else 0, np.float32)  # every entry written below
    for i in nb.prange(n):
        a, e = ptr[i], ptr[i + 1]
        if exact:
            for j in range(a, e):
                z[j] = softplus(float(logits[j]))
        else:
            for j in range(a, e):
                c = mollifier(float(dist[j]), r, delta, lo, span)
                chi[j] = c
                z[j] = softplus(float(logits[j])) * c
        t = np.float32(0.0)
        for j in range(a, e):
            t += z[j]
        tot[i] = t
        live[i] = t
        if exact and t <= 1e-30 and e > a:  # every weight underflowed: uniform, still valid
            t = np.float32(e - a)
            tot[i] = t
            for j in range(a, e):
                z[j] = 1.0
        if t > 1e-12:
            inv = np.float32(1.0) / t
            for j in range(a, e):
                p = z[j] * inv
                s = sid[j]
                for q in range(d1):
                    W[i, simplices[s, q]] += p * bary[j, q]
    return W, tot, live, z, chi


@nb.njit(parallel=True, cache=True, fastmath=True, error_model="numpy")
def mix_backward(logits, chi, bary, sid, simplices, ptr, tot, z, G):
    n = ptr.shape[0] - 1
    d1 = bary.shape[1]
    exact = chi.shape[0] == 0
    gl = np.zeros(logits.shape[0], np.float32)
    for i in nb.prange(n):
        t = tot[i]
        if t <= 1e-12:
            continue
        a, e = ptr[i], ptr[i + 1]
        inv = np.float32(1.0) / t
        abar = np.float32(0.0)
        for j in range(a, e):
            s = sid[j]
            acc = np.float32(0.0)
            for q in range(d1):
                acc += bary[j, q] * G[i, simplices[s, q]]
            gl[j] = acc
            abar += z[j] * inv * acc
        if exact:
            for j in range(a, e):
                gl[j] = sigmoid(float(logits[j])) * (gl[j] - abar) * inv
        else:
            for j in range(a, e):
                gl[j] = chi[j] * sigmoid(float(logits[j])) * (gl[j] - abar) * inv
    return gl


class MixPairs(torch.autograd.Function):
    """logits (P,) -> (W (n, K), total weight (n,)), gradient to the logits.

    ``dist`` (P,) signed distances mollify each pair's indicator with (r, delta); None = exact."""

    @staticmethod
    def forward(ctx, logits, dist, r, delta, bary, sid, simplices, ptr, K):
        ln = logits.detach().float().contiguous().numpy()
        dn = np.zeros(0, np.float32) if dist is None else dist.detach().contiguous().numpy()
        bn, sn, Sn, pn = (bary.detach().contiguous().numpy(), sid.numpy(), simplices.numpy(), ptr.numpy())
        W, tot, live, z, chi = mix_forward(ln, dn, float(r), float(delta), bn, sn, Sn, pn, K)
        ctx.args = (ln, chi, bn, sn, Sn, pn, live, z)
        return torch.from_numpy(W), torch.from_numpy(tot)

    @staticmethod
    def backward(ctx, gW, gtot):
        gl = mix_backward(*ctx.args, gW.detach().float().contiguous().numpy())
        return (torch.from_numpy(gl),) + (None,) * 8
