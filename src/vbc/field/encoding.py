"""Multiresolution hash-grid encoding (Müller et al. 2022) with smoothstep interpolation.

Pure torch, any device. Level l has resolution N_l = floor(N_min * b^l); a grid corner c maps to
table entry ``c . (1, N_l, N_l^2)`` when the level's grid fits in the table, else to the spatial
hash ``xor_k(c_k * pi_k) mod T`` with the primes of instant-NGP.
"""
from __future__ import annotations

import math

import numpy as np
import torch
from torch import nn

PRIMES = (1, 2654435761, 805459861)


class HashGridEncoding(nn.Module):
    """x (n, d) in [0, 1]^d -> features (n, levels * features)."""

    def __init__(self, dim: int, levels: int = 16, features: int = 4, log2_table: int = 15,
                 base_resolution: int = 16, max_resolution: int = 2048, smoothstep: bool = True,
                 seed: int = 0):
        super().__init__()
        self.dim, self.levels, self.features = dim, levels, features
        self.table_size = 2 ** log2_table
        self.smoothstep = smoothstep
        b = math.exp((math.log(max_resolution) - math.log(base_resolution)) / max(levels - 1, 1))
        self.resolutions = [int(math.floor(base_resolution * b ** l)) for l in range(levels)]
        g = torch.Generator().manual_seed(seed)
        self.table = nn.Parameter(
            (torch.rand(levels, self.table_size, features, generator=g) * 2 - 1) * 1e-4)
        corners = torch.tensor([[(c >> k) & 1 for k in range(dim)] for c in range(2 ** dim)])
        self.register_buffer("corners", corners, persistent=False)  # (2^d, d)
        res = torch.tensor(self.resolutions, dtype=torch.float32)
        self.register_buffer("res", res, persistent=False)
        dense = torch.tensor([(r + 1) ** dim <= self.table_size for r in self.resolutions])
        self.register_buffer("dense", dense, persistent=False)
        self.register_buffer("offsets", torch.arange(levels) * self.table_size, persistent=False)

    @property
    def out_dim(self) -> int:
        return self.levels * self.features

    def corner_indices_weights(self, x: torch.Tensor):
        """Table rows (n, L, 2^d) and interpolation weights (n, L, 2^d) of points x (n, d)."""
        pos = x[:, None, :].float() * self.res[None, :, None]  # (n, L, d)
        base = torch.floor(pos)
        f = pos - base
        if self.smoothstep:
            f = f * f * (3 - 2 * f)
        base = base.long()
        c = base[:, :, None, :] + self.corners[None, None]  # (n, L, 2^d, d)
        # dense index
        r1 = (self.res.long() + 1)[None, :, None]
        didx = c[..., 0]
        stride = r1
        for k in range(1, self.dim):
            didx = didx + c[..., k] * stride
            stride = stride * r1
        hidx = c[..., 0] * PRIMES[0]
        for k in range(1, self.dim):
            hidx = hidx ^ (c[..., k] * PRIMES[k])
        idx = torch.where(self.dense[None, :, None], didx, hidx) % self.table_size
        idx = idx + self.offsets[None, :, None]
        cw = torch.where(self.corners.bool()[None, None], f[:, :, None, :], 1 - f[:, :, None, :])
        w = cw.prod(-1)  # (n, L, 2^d)
        return idx, w

    implementation = "auto"
    """'auto' (numba kernel on CPU, torch elsewhere), 'torch' or 'numba'."""

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        impl = self.implementation
        if impl == "numba" or (impl == "auto" and x.device.type == "cpu"):
            from .hashgrid_numba import HashGridFunction

            if not hasattr(self, "_np_meta"):
                self._np_meta = (np.asarray(self.resolutions, np.int64), self.dense.cpu().numpy())
            res, dense = self._np_meta
            keep = torch.is_grad_enabled() and self.table.requires_grad  # a backward pass will follow
            return HashGridFunction.apply(x.float(), self.table, res, dense, self.smoothstep, keep)
        return self.forward_torch(x)

    def forward_torch(self, x: torch.Tensor) -> torch.Tensor:
        """Reference implementation in torch (any device, differentiable)."""
        idx, w = self.corner_indices_weights(x)
        feats = self.table.view(-1, self.features)[idx]  # (n, L, 2^d, F)
        out = (feats * w[..., None].to(feats.dtype)).sum(2)
        return out.reshape(x.shape[0], -1)
