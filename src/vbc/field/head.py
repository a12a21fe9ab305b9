"""Heads mapping MLP features to logits of the simplices that contain each point.

Both heads define the same function: a linear layer (s, hidden) over all simplices, read only at
the (point, simplex) pairs where the simplex contains the point. The dense head computes every
logit and gathers; the sparse head computes only the needed ones (numba kernel on the CPU, CSR
sampled matmul elsewhere).
"""
from __future__ import annotations

import warnings

import torch
from torch import nn


class SimplexHead(nn.Module):
    """Linear layer with one output per virtual simplex.

    forward(h (n, H), ptr (n+1,), pt (P,), sid (P,)) -> logits (P,) of the (point, simplex) pairs
    """

    def __init__(self, hidden: int, n_simplices: int, sparse: bool = True):
        super().__init__()
        self.linear = nn.Linear(hidden, n_simplices)
        self.sparse = sparse

    def pair_logits(self, h: torch.Tensor, ptr: torch.Tensor, pt: torch.Tensor, sid: torch.Tensor,
                    backend: str = "auto") -> torch.Tensor:
        """Logits (P,) of flat (point, simplex) pairs in CSR order (ptr (n+1,), sid (P,))."""
        if not self.sparse:
            return self.linear(h).view(-1)[pt * self.linear.out_features + sid]
        if h.device.type == "cpu" and backend != "torch":
            from .pairs_numba import PairLogits

            return PairLogits.apply(h, self.linear.weight, self.linear.bias, ptr, sid)
        with warnings.catch_warnings():  # torch's "sparse CSR is in beta" notice, for this call only
            warnings.filterwarnings("ignore", message="Sparse CSR tensor support is in beta state")
            pattern = torch.sparse_csr_tensor(ptr, sid, torch.zeros(sid.numel(), dtype=h.dtype, device=h.device),
                                              size=(h.shape[0], self.linear.out_features), check_invariants=False)
        W = self.linear.weight.to(h.dtype)
        return torch.sparse.sampled_addmm(pattern, h, W.t()).values() + self.linear.bias.to(h.dtype)[sid]

    forward = pair_logits
