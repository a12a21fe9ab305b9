"""A plain MLP with LeakyReLU (paper: 5 hidden layers x 256)."""
from __future__ import annotations

import torch.nn.functional as Fn
from torch import nn


class LeakyReLU(nn.Module):
    """LeakyReLU (slope 0.01). torch's own kernel: written as max(x, a x), forward and backward
    (where / eq / masked_fill) cost 22-27x more on the CPU (bench/bench_kernels.md)."""

    def __init__(self, slope: float = 0.01):
        super().__init__()
        self.slope = slope

    def forward(self, x):
        return Fn.leaky_relu(x, self.slope)


class MLP(nn.Module):
    """(n, in_dim) -> (n, hidden): ``layers`` Linear+LeakyReLU blocks."""

    def __init__(self, in_dim: int, hidden: int, layers: int):
        super().__init__()
        mods = []
        d = in_dim
        for _ in range(layers):
            mods += [nn.Linear(d, hidden), LeakyReLU()]
            d = hidden
        self.net = nn.Sequential(*mods)
        self.out_dim = d

    def forward(self, x):
        return self.net(x)
