"""The optimizer every fit and fine-tuning uses: Adam, fused where torch offers it."""
from __future__ import annotations

import torch


def adam(params, lr: float) -> torch.optim.Adam:
    """``torch.optim.Adam`` with ``fused=True`` when the build supports it (CPU and CUDA in torch
    >= 2.4: one pass over each parameter instead of a chain of elementwise ops; about 2x faster
    on the hash table's 0.5M entries, bench/bench_kernels.md), plain Adam otherwise."""
    try:
        return torch.optim.Adam(params, lr=lr, fused=True)
    except (RuntimeError, TypeError, ValueError):
        return torch.optim.Adam(params, lr=lr)
