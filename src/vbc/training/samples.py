"""The samples a fit draws from: a pool of interior points drawn once, cut into fixed batches,
and a memo of the point-simplex pairs of the point sets that recur.

Locating the simplices around each stencil point is a fixed share of every training step, yet
the pairs depend only on the points, not on the field. A fit that cycles through fixed batches,
with directions that recur (see :func:`vbc.training.fit.train`), evaluates the same point sets
again and again, so their pairs are located once (within a memory budget) and looked up
afterwards: the default fit takes 0.84-0.96x the time (bench/bench_pair_memo.md).
"""
from __future__ import annotations

import numpy as np
import torch

from ..geometry.cage import Cage
from ..geometry.sampling import sample_inside
from ..simplices.locate import Pairs

PAIR_MEMO_BYTES = 1 << 30
"""Most memory a fit keeps located pairs in by default (on the fit's device; see :func:`memo_budget`)."""


def memo_budget(device) -> int:
    """A fit's default pair-memo budget: :data:`PAIR_MEMO_BYTES`, or on the CPU a quarter of the
    memory this process may still use (:func:`vbc.resources.available_memory`, a container's limit
    included) where that is less. The memo changes no step, only how often pairs are located."""
    if torch.device(device).type != "cpu":
        return PAIR_MEMO_BYTES
    from ..resources import available_memory

    free = available_memory()
    return PAIR_MEMO_BYTES if free is None else int(min(PAIR_MEMO_BYTES, free // 4))


class SamplePool:
    """Interior samples at least r from the boundary, drawn once, taken in fixed batches.

    ``near`` marks the samples closer than that to the boundary (unit frame): only their finite-
    difference stencils can leave the cage, so only they may need the centre value. ``stream``
    (optional) draws the points from ``default_rng([stream, seed])``, a stream apart from the
    pool of the same seed."""

    def __init__(self, cage: Cage, r: float, n: int, seed: int, device, near: float = 0.0,
                 stream: int | None = None):
        rng = np.random.default_rng(seed if stream is None else [stream, seed])
        X, bdist = sample_inside(cage, n, rng, min_boundary_dist=r, return_boundary_dist=True)
        self.X = torch.as_tensor(X, dtype=torch.float32, device=device)
        self.near = torch.as_tensor(bdist < near, device=device)
        self.g = torch.Generator(device="cpu").manual_seed(seed)
        self._fixed: FixedBatches | None = None

    def fixed_batch(self, b: int) -> tuple[torch.Tensor, int, int]:
        """The next of the pool's :class:`FixedBatches` of b samples: (indices (b,), its number,
        the epoch)."""
        if self._fixed is None or self._fixed.b != min(b, len(self.X)):
            self._fixed = FixedBatches(len(self.X), b, self.g, self.X.device)
        return self._fixed.next()

    def frames(self, seed: int) -> torch.Tensor:
        """(n, d, d): a uniformly random orthonormal frame per sample (rows), seeded by ``seed``."""
        g = torch.Generator(device="cpu").manual_seed(seed)
        n, d = self.X.shape
        Q, R = torch.linalg.qr(torch.randn((n, d, d), generator=g, dtype=torch.float64))
        Q = Q * torch.sign(torch.diagonal(R, dim1=-2, dim2=-1))[:, None, :]  # Haar: fix the signs
        return Q.transpose(1, 2).to(self.X.device, self.X.dtype).contiguous()


class FixedBatches:
    """The indices 0..n-1 cut once into n // b batches of b (the last one also takes the
    remainder, fewer than b), visited in a fresh random order every epoch.

    The pool's samples are independent and uniform, so each batch is a uniform random subset.
    ``next()`` -> (indices (b,) long on ``device``, the batch's number c, the epoch)."""

    def __init__(self, n: int, b: int, generator: torch.Generator, device="cpu"):
        if n < 1 or b < 1:
            raise ValueError(f"FixedBatches needs n >= 1 and b >= 1, got n={n}, b={b}")
        self.b = b = min(b, n)
        self.count = n // b
        cuts = [c * b for c in range(self.count)] + [n]
        self._idx = [torch.arange(cuts[c], cuts[c + 1], device=device) for c in range(self.count)]
        self._g = generator
        self._order: list[int] = []
        self.epoch = -1

    def next(self) -> tuple[torch.Tensor, int, int]:
        if not self._order:
            self._order = torch.randperm(self.count, generator=self._g).tolist()
            self.epoch += 1
        c = self._order.pop()
        return self._idx[c], c, self.epoch


def pairs_nbytes(pairs: Pairs) -> int:
    return sum(t.element_size() * t.numel() for t in (pairs.ptr, pairs.pt, pairs.sid, pairs.bary, pairs.dist)
               if t is not None)


class PairMemo:
    """Located pairs by key, each kept with its points: a lookup returns the kept pairs only if
    the points are exactly the same (so a stale entry is never used), else locates anew and
    keeps the result while the total stays within ``budget`` bytes.

    ``pairs(key, points, locate)`` -> Pairs, where ``locate(points) -> Pairs``."""

    def __init__(self, budget: int = PAIR_MEMO_BYTES):
        self.budget = int(budget)
        self.used = 0
        self.hits = 0
        self.misses = 0
        self._kept: dict = {}

    def pairs(self, key, points: torch.Tensor, locate) -> Pairs:
        kept = self._kept.get(key)
        if kept is not None and torch.equal(kept[0], points):  # False for another shape too
            self.hits += 1
            return kept[1]
        self.misses += 1
        pairs = locate(points)
        if kept is not None:
            self.used -= kept[2]
            del self._kept[key]
        size = pairs_nbytes(pairs) + points.element_size() * points.numel()
        if self.used + size <= self.budget:
            self._kept[key] = (points.detach().clone(), pairs, size)
            self.used += size
        return pairs
