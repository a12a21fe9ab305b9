"""The mixture p(x) over the virtual simplices that contain x: defined here once, for every backend.

For the (point, simplex) pairs j of one point, with logits l_j and indicators chi_j in [0, 1]
(chi_j = 1 at inference; the mollified indicator of eq. 21-22 in training):

    z_j = softplus(l_j) chi_j,        p_j = z_j / sum_k z_k,        W = sum_j p_j B_j.

The numerics, shared by the torch code below and the numba kernels (``pairs_numba.finish_row``,
used by ``infer_numba`` too), which import these constants:

- **Direct form** while ``sum_k z_k >= TINY``.
- **Log domain** below it: ``log z_j = logsoftplus(l_j) + log chi_j`` and p = softmax over the
  row. The same ratios, computed without underflow for any finite logit (all at -32, -80 or -1e4,
  or mixed). ``logsoftplus(l) = l`` for ``l < LOG_LINEAR`` (relative error e^l / 2 < 5e-14),
  ``log(softplus(l))`` above.
- **The one fallback**: a row with a non-finite logit, or one beyond +-LOGIT_MAX (NaN, inf or
  1e38: a diverged or corrupt field, whose float32 sums would overflow), gets the uniform mixture
  over its pairs with chi_j > 0, still a valid coordinate.
- A row whose every chi_j is 0 (training only: a sample farther than r outside every simplex)
  has no mixture: W = 0 there and the row is reported as not valid.

Every backend honours all four, so W >= 0, sum W = 1 and W V = x hold on every row that has a
containing simplex.
"""
from __future__ import annotations

import torch
import torch.nn.functional as Fn

TINY = 1e-30
"""Below this total weight a row is normalized in the log domain."""
LOG_LINEAR = -30.0
"""logsoftplus(l) = l below this logit (softplus(l) = e^l (1 - e^l / 2 + ...))."""
LOGIT_MAX = 1e30
"""Logits beyond +-LOGIT_MAX count as non-finite (softplus sums of them could overflow float32)."""
CHI_FLOOR = 1e-30
"""Mollified indicators below this are 0 (keeps subnormals out of the products)."""


def mollifier(dist: torch.Tensor, r: float, delta: float) -> torch.Tensor:
    """Smoothed simplex indicator of eq. 21-22 from the signed distance to its boundary,
    with values below ``CHI_FLOOR`` set to 0."""
    ramp = (dist / r).clamp(-1.0, 1.0)
    lo = torch.sigmoid(torch.tensor(-delta, dtype=dist.dtype))
    hi = torch.sigmoid(torch.tensor(delta, dtype=dist.dtype))
    chi = (torch.sigmoid(delta * ramp) - lo) / (hi - lo)
    return torch.where(chi < CHI_FLOOR, torch.zeros((), dtype=chi.dtype, device=chi.device), chi)


def logsoftplus(l: torch.Tensor) -> torch.Tensor:
    """log(softplus(l)), finite for every finite l."""
    safe = torch.where(l < LOG_LINEAR, torch.zeros_like(l), l)  # no log(0) in the unused branch
    return torch.where(l < LOG_LINEAR, l, torch.log(Fn.softplus(safe)))


def _segment_sum(v: torch.Tensor, pt: torch.Tensor, n: int) -> torch.Tensor:
    return torch.zeros(n, dtype=v.dtype, device=v.device).index_add_(0, pt, v)


def mixture_weights(logits: torch.Tensor, pt: torch.Tensor, n: int, chi: torch.Tensor | None = None):
    """p (P,) over flat pairs (``pt`` (P,) the point of each pair, sorted) and valid (n,).

    Differentiable in ``logits``; computed in the logits' dtype. See the module docstring for the
    numerics (``pairs_numba.finish_row`` is the same rule for the CPU kernels). Rows without
    pairs, and (with ``chi``) rows whose every chi is 0, are not valid and their p is 0.
    """
    live = torch.ones_like(logits, dtype=torch.bool) if chi is None else chi > 0
    one = torch.ones_like(logits)
    z = Fn.softplus(logits) if chi is None else Fn.softplus(logits) * chi
    z = torch.where(live & torch.isfinite(z), z, torch.zeros_like(z))
    tot = _segment_sum(z, pt, n)
    bad = _segment_sum((~(logits.abs() <= LOGIT_MAX)).to(z.dtype), pt, n) > 0  # NaN too
    small = (tot < TINY) & ~bad
    if bool(small.any()):  # the log domain for rows whose direct sum is below TINY
        ls = logsoftplus(logits) if chi is None else logsoftplus(logits) + torch.log(torch.where(live, chi, one))
        ls = torch.where(live, ls, torch.full_like(ls, -torch.inf))
        m = torch.full((n,), -torch.inf, dtype=ls.dtype, device=ls.device).scatter_reduce(
            0, pt, ls.detach(), reduce="amax", include_self=True)  # a shift: p does not depend on it
        e = torch.exp(ls - torch.where(torch.isfinite(m), m, torch.zeros_like(m))[pt])
        z = torch.where(small[pt], e, z)
        tot = torch.where(small, _segment_sum(e, pt, n), tot)
    if bool(bad.any()):  # the one fallback: uniform over the live pairs
        z = torch.where(bad[pt], live.to(z.dtype), z)
        tot = torch.where(bad, _segment_sum(live.to(z.dtype), pt, n), tot)
    valid = tot > 0
    p = z / torch.where(valid, tot, torch.ones_like(tot))[pt]
    return torch.where(valid[pt], p, torch.zeros_like(p)), valid
