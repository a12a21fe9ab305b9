"""CPU kernel for the sparse head: logits of (point, simplex) pairs, with its backward pass.

Why by hand: torch's CSR ``sampled_addmm`` spends most of its backward pass sorting (CSR
transposes) and the gather formulation materializes (pairs x hidden) tensors; a fused numba loop
computes the P dot products directly. Backward: dL/dh in parallel over points (CSR rows are
contiguous, no races), dL/dW and dL/db into one buffer per thread chunk, then summed.
"""
from __future__ import annotations

import math

import numba as nb
import numpy as np
import torch

from ..kernel_flags import FASTMATH_IN_ORDER
from .mixture import CHI_FLOOR, LOG_LINEAR, LOGIT_MAX, TINY
from .vecmath import lane_sums8, sigmoid, softplus


@nb.njit(inline="always", fastmath=FASTMATH_IN_ORDER, cache=True)
def head_logit(h, i, W, b, s):
    """The head's logit of simplex s at point i: b[s] + h[i] . W[s] (float32, as the network;
    h (n, H) and W (S, H) C-contiguous).

    Eight partial sums in a fixed order (:func:`vecmath.lane_sums8`, one 8-wide vector), the
    H % 8 last products added to the first, then a fixed tree: without fast-math's
    reassociation (vbc.kernel_flags) the order is the one written here."""
    hi, ws = h[i], W[s]
    a0, a1, a2, a3, a4, a5, a6, a7 = lane_sums8(hi, ws)
    H = min(hi.shape[0], ws.shape[0])  # as lane_sums8
    for k in range(H - H % 8, H):
        a0 += hi[k] * ws[k]
    return b[s] + (((a0 + a1) + (a2 + a3)) + ((a4 + a5) + (a6 + a7)))


@nb.njit(parallel=True, cache=True, fastmath=FASTMATH_IN_ORDER)
def pair_logits_forward(h, W, b, ptr, sid):
    n = h.shape[0]
    out = np.empty(sid.shape[0], np.float32)
    for i in nb.prange(n):
        for j in range(ptr[i], ptr[i + 1]):
            out[j] = head_logit(h, i, W, b, sid[j])
    return out


@nb.njit(parallel=True, cache=True, fastmath=FASTMATH_IN_ORDER)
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


@nb.njit(inline="always", fastmath=FASTMATH_IN_ORDER, error_model="numpy", cache=True)
def mollifier(dist, r, delta, lo, span):
    """Smoothed simplex indicator of eq. 21-22 (as ``mixture.mollifier``), 0 below CHI_FLOOR."""
    c = (sigmoid(delta * min(max(dist / r, -1.0), 1.0)) - lo) / span
    return c if c >= CHI_FLOOR else 0.0


@nb.njit(inline="always", fastmath=FASTMATH_IN_ORDER, error_model="numpy", cache=True)
def finish_row(l, chi, p, a, e, bad, t, one):
    """Mixture weights p[a:e] of one point's pairs, given p[a:e] = z_j = softplus(l_j) chi_j and
    t = sum z_j as the caller's own (vectorized) loops computed them: the rule of
    ``field/mixture.py``, where the constants live. chi empty: every indicator is 1. ``bad``: the
    row has a non-finite logit (found outside fast-math code, which may assume every value is
    finite: see :func:`nonfinite_rows`). ``one`` is 1 in p's dtype (float32 sums in training).

    Returns (normalizer, mode): DIRECT (normalizer t), LOG_DOMAIN, FALLBACK (p does not depend on
    the logits) or NONE (every chi is 0; p = 0, normalizer 0)."""
    exact = chi.shape[0] == 0
    mode = DIRECT
    if bad:  # the one fallback: uniform over the live pairs
        mode = FALLBACK
        t = one - one
        for j in range(a, e):
            p[j] = one if exact or chi[j] > 0 else one - one
            t += p[j]
    elif t < TINY:  # the log domain: same ratios, no underflow
        mode = LOG_DOMAIN
        m = -1e300  # fast-math kernels: no infinities, so live pairs are counted instead
        live = 0
        for j in range(a, e):
            if exact or chi[j] > 0:
                x = float(l[j])
                ls = x if x < LOG_LINEAR else math.log(softplus(x))
                if not exact:
                    ls += math.log(chi[j])
                p[j] = ls
                m = max(m, ls)
                live += 1
        t = one - one
        for j in range(a, e):
            if live and (exact or chi[j] > 0):
                p[j] = math.exp(p[j] - m)
                t += p[j]
            else:
                p[j] = 0.0
    if t > 0:
        inv = one / t
        for j in range(a, e):
            p[j] *= inv
    else:
        mode = NONE
    return t, mode


NONE, DIRECT, LOG_DOMAIN, FALLBACK = 0, 1, 2, 3


def nonfinite_rows(logits: np.ndarray, ptr: np.ndarray) -> np.ndarray:
    """(n,) bool rows of CSR pairs (ptr (n+1,)) with a logit that is not finite or is beyond
    LOGIT_MAX, or an empty array when there is none (the common case: one vectorized check). numpy, outside the kernels:
    under fast-math LLVM may fold a finiteness test away."""
    nf = ~(np.abs(logits) <= LOGIT_MAX)  # NaN, inf, or sums that could overflow float32
    if not nf.any():
        return np.zeros(0, bool)
    n = len(ptr) - 1
    rows = np.repeat(np.arange(n), np.diff(ptr))
    return np.bincount(rows[nf], minlength=n) > 0


@nb.njit(inline="always", fastmath=FASTMATH_IN_ORDER, error_model="numpy", cache=True)
def dlogsoftplus(x):
    """d/dl log(softplus(l)) = sigmoid(l) / softplus(l) (1 below LOG_LINEAR, as logsoftplus)."""
    return 1.0 if x < LOG_LINEAR else sigmoid(x) / softplus(x)


@nb.njit(parallel=True, cache=True, fastmath=FASTMATH_IN_ORDER, error_model="numpy")
def mix_forward(logits, dist, r, delta, bary, sid, simplices, ptr, K, bad):
    """W[i] = sum_j p_j B_j with p by the mixture rule (``finish_row``).

    chi_j is the mollified indicator of the pair's signed distance ``dist`` (P,), or 1 when
    ``dist`` is empty (exact indicator, inference); ``bad`` (n,) from :func:`nonfinite_rows`
    (empty: none). Returns W (n, K) float32, the normalizer per
    point (n,), the row modes (n,) of ``finish_row``, p (P,) and chi (P,)."""
    n = ptr.shape[0] - 1
    d1 = bary.shape[1]
    P = logits.shape[0]
    exact = dist.shape[0] == 0
    lo = sigmoid(-delta)
    span = sigmoid(delta) - lo
    W = np.zeros((n, K), np.float32)
    tot = np.zeros(n, np.float32)
    mode = np.zeros(n, np.int8)
    p = np.empty(P, np.float32)
    chi = np.empty(P if not exact else 0, np.float32)  # every entry written below
    for i in nb.prange(n):
        a, e = ptr[i], ptr[i + 1]
        if exact:  # z = softplus(l) chi in loops of their own, so that they vectorize (vecmath)
            for j in range(a, e):
                p[j] = softplus(float(logits[j]))
        else:
            for j in range(a, e):
                c = mollifier(float(dist[j]), r, delta, lo, span)
                chi[j] = c
                p[j] = softplus(float(logits[j])) * c
        t = np.float32(0.0)
        for j in range(a, e):
            t += p[j]
        t, mode[i] = finish_row(logits, chi, p, a, e, bad.shape[0] > 0 and bad[i], t, np.float32(1.0))
        tot[i] = t
        if t > 0:
            for j in range(a, e):
                s = sid[j]
                for q in range(d1):
                    W[i, simplices[s, q]] += p[j] * bary[j, q]
    return W, tot, mode, p, chi


@nb.njit(parallel=True, cache=True, fastmath=FASTMATH_IN_ORDER, error_model="numpy")
def mix_backward(logits, chi, bary, sid, simplices, ptr, tot, mode, p, G):
    """dL/dl_j = p_j dlogsoftplus(l_j) (g_j - sum_k p_k g_k), g_j = B_j . dL/dW[i]; on DIRECT rows
    p_j dlogsoftplus(l_j) = chi_j sigmoid(l_j) / t (no second softplus); 0 on FALLBACK rows, which
    do not depend on the logits."""
    n = ptr.shape[0] - 1
    d1 = bary.shape[1]
    exact = chi.shape[0] == 0
    gl = np.zeros(logits.shape[0], np.float32)
    for i in nb.prange(n):
        if mode[i] != DIRECT and mode[i] != LOG_DOMAIN:
            continue
        a, e = ptr[i], ptr[i + 1]
        abar = np.float32(0.0)
        for j in range(a, e):
            s = sid[j]
            acc = np.float32(0.0)
            for q in range(d1):
                acc += bary[j, q] * G[i, simplices[s, q]]
            gl[j] = acc
            abar += p[j] * acc
        if mode[i] == DIRECT:
            inv = np.float32(1.0) / tot[i]
            if exact:
                for j in range(a, e):
                    gl[j] = sigmoid(float(logits[j])) * (gl[j] - abar) * inv
            else:
                for j in range(a, e):
                    gl[j] = chi[j] * sigmoid(float(logits[j])) * (gl[j] - abar) * inv
        else:
            for j in range(a, e):
                live = exact or chi[j] > 0
                gl[j] = p[j] * dlogsoftplus(float(logits[j])) * (gl[j] - abar) if live else 0.0
    return gl


class MixPairs(torch.autograd.Function):
    """logits (P,) -> (W (n, K), normalizer (n,); 0 where the row has no mixture, -1 on fallback
    rows), gradient to the logits. ``dist`` (P,) signed distances mollify each pair's indicator with (r, delta);
    None = exact."""

    @staticmethod
    def forward(ctx, logits, dist, r, delta, bary, sid, simplices, ptr, K):
        ln = logits.detach().float().contiguous().numpy()
        dn = np.zeros(0, np.float32) if dist is None else dist.detach().contiguous().numpy()
        bn, sn, Sn, pn = (bary.detach().contiguous().numpy(), sid.numpy(), simplices.numpy(), ptr.numpy())
        W, tot, mode, p, chi = mix_forward(ln, dn, float(r), float(delta), bn, sn, Sn, pn, K,
                                           nonfinite_rows(ln, pn))
        ctx.args = (ln, chi, bn, sn, Sn, pn, tot, mode, p)
        tot[mode == FALLBACK] = -1.0  # a mixture, but not one the logits shape
        return torch.from_numpy(W), torch.from_numpy(tot)

    @staticmethod
    def backward(ctx, gW, gtot):
        gl = mix_backward(*ctx.args, gW.detach().float().contiguous().numpy())
        return (torch.from_numpy(gl),) + (None,) * 8
