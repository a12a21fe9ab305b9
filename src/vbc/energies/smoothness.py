"""Smoothness energies of coordinate functions from finite differences (paper §5, §6.2).

All functions are pure: they take the finite-difference gradient estimate of W at a batch of
samples and return a scalar Monte Carlo estimate (mean over samples; multiply by the domain's
volume for the integral). Gradients come from :func:`fd_gradient`.

Two estimators are offered:
- ``axes``: central differences along every axis, ``G`` (n, K, d) is the gradient estimate.
- ``random``: central difference along one random unit direction u per sample, ``G`` (n, K, 1)
  holds ``grad W_i . u``. Since E|g.u| = |g| E|u_1| and E (g.u)^2 = |g|^2 / d for u uniform on the
  sphere, |g| and |g|^2 are estimated without bias by rescaling (paper §8 suggests this).
"""
from __future__ import annotations

import math
from dataclasses import dataclass

import torch

# E|u_1| for u uniform on the unit sphere S^{d-1}
ABS_MEAN = {2: 2 / math.pi, 3: 0.5}


def wtv_weight(dist2, c: float = 0.1):
    """Psi of the weighted TV (eq. 15) from squared distances to a cage vertex: c + (1 - c) t^2.
    Works on numpy arrays and torch tensors alike."""
    return c + (1 - c) * dist2


@dataclass
class FDGradient:
    """Finite-difference gradient estimate at n samples.

    G : (n, K, q) - the full gradient (q = d, mode 'axes') or its component along one random
        unit direction (q = 1, mode 'random').
    ok : (n,) bool - samples whose stencil stayed inside the cage.
    """

    G: torch.Tensor
    ok: torch.Tensor
    mode: str
    dim: int

    def norm(self) -> torch.Tensor:
        """(n, K) estimate of |grad W_i|."""
        if self.mode == "axes":
            return torch.sqrt((self.G * self.G).sum(-1) + 1e-20)
        return self.G[..., 0].abs() / ABS_MEAN[self.dim]

    def sq(self) -> torch.Tensor:
        """(n, K) estimate of |grad W_i|^2."""
        if self.mode == "axes":
            return (self.G * self.G).sum(-1)
        return self.G[..., 0] ** 2 * self.dim


def _mean(vals: torch.Tensor, ok: torch.Tensor) -> torch.Tensor:
    return (vals * ok).sum() / ok.sum().clamp_min(1)


def total_variation(g: FDGradient) -> torch.Tensor:
    """TV (eq. 14 via mollification): mean over samples of sum_i |grad W_i|."""
    return _mean(g.norm().sum(1), g.ok)


def weighted_total_variation(g: FDGradient, x: torch.Tensor, V: torch.Tensor, c: float = 0.1) -> torch.Tensor:
    """Weighted TV (eq. 15): sum_i Psi(|x - v_i|) |grad W_i|, Psi(t) = c + (1 - c) t^2.

    x (n, d) samples and V (K, d) cage vertices, both in the unit frame.
    """
    psi = wtv_weight(torch.cdist(x.float(), V.float()) ** 2, c)
    return _mean((psi * g.norm()).sum(1), g.ok)


def dirichlet(g: FDGradient) -> torch.Tensor:
    """Dirichlet energy (eq. 16): mean over samples of sum_i |grad W_i|^2."""
    return _mean(g.sq().sum(1), g.ok)


ENERGIES = ("tv", "wtv", "dirichlet")


def smoothness_energy(name: str, g: FDGradient, x: torch.Tensor, V: torch.Tensor) -> torch.Tensor:
    """Dispatch by name: 'tv', 'wtv' (weighted TV) or 'dirichlet'."""
    if name == "tv":
        return total_variation(g)
    if name == "wtv":
        return weighted_total_variation(g, x, V)
    if name == "dirichlet":
        return dirichlet(g)
    from ..errors import VBCError

    raise VBCError(f"unknown energy {name!r}; use one of {', '.join(ENERGIES)}")


def fd_offsets(x: torch.Tensor, h: float, mode: str, generator: torch.Generator | None = None):
    """Stencil directions (n, q, d): the d axes, or one random unit vector per sample."""
    n, d = x.shape
    if mode == "axes":
        return torch.eye(d, dtype=x.dtype, device=x.device).expand(n, d, d)
    u = torch.randn((n, 1, d), generator=generator, dtype=torch.float32).to(x.device, x.dtype)
    return u / u.norm(dim=-1, keepdim=True)


def fd_gradient(eval_fn, x: torch.Tensor, h: float, mode: str = "axes",
                generator: torch.Generator | None = None, centre: torch.Tensor | None = None,
                directions: torch.Tensor | None = None):
    """Finite-difference gradient of W at samples x (n, d).

    ``eval_fn(points) -> (W (m, K), valid (m,))``. Central differences where both stencil points
    are valid (inside the cage), one-sided with the centre value where only one is. The centre is
    evaluated only at the samples that need it: those flagged in ``centre`` (n,) bool, in the same
    call as the stencil, and any other sample with a one-sided stencil in a second call. With the
    random direction that is about 2 evaluations per sample instead of 3. ``directions`` (n, 1, d)
    unit vectors: mode 'random' with these directions instead of drawn ones.

    Returns an :class:`FDGradient`.
    """
    n, d = x.shape
    if directions is not None:
        if mode != "random" or directions.shape != (n, 1, d):
            raise ValueError(f"directions (n, 1, d) go with mode 'random', got {tuple(directions.shape)} and {mode!r}")
        U = directions.to(x.dtype)
    else:
        U = fd_offsets(x, h, mode, generator)  # (n, q, d)
    q = U.shape[1]
    pre = centre.nonzero()[:, 0] if centre is not None else x.new_zeros(0, dtype=torch.long)
    pts = torch.cat([(x[:, None] + h * U).reshape(-1, d), (x[:, None] - h * U).reshape(-1, d), x[pre]])
    W_all, valid_all = eval_fn(pts)
    K = W_all.shape[1]
    W = torch.cat([W_all[:n * q].reshape(n, q, K), W_all[n * q:2 * n * q].reshape(n, q, K)], 1)
    valid = torch.cat([valid_all[:n * q].reshape(n, q), valid_all[n * q:2 * n * q].reshape(n, q)], 1)
    Wf, Wb = W[:, :q], W[:, q:]
    vf, vb = valid[:, :q], valid[:, q:]
    G = (Wf - Wb) / (2 * h)  # (n, q, K)
    v0 = torch.ones(n, dtype=torch.bool, device=x.device)
    need = (vf ^ vb).any(1)
    one_sided = need.nonzero()[:, 0]
    if one_sided.numel():
        # centre values: from the first call where evaluated there, else in a second call
        slot = torch.full((n,), -1, dtype=torch.long, device=x.device)
        slot[pre] = torch.arange(pre.numel(), device=x.device)
        have = slot[one_sided] >= 0
        W0 = W_all.new_zeros(one_sided.numel(), K)
        ok0 = torch.zeros(one_sided.numel(), dtype=torch.bool, device=x.device)
        if bool(have.any()):
            W0 = W0.index_put((have.nonzero()[:, 0],), W_all[2 * n * q + slot[one_sided[have]]])
            ok0[have] = valid_all[2 * n * q + slot[one_sided[have]]]
        if not bool(have.all()):
            rest = (~have).nonzero()[:, 0]
            Wr, okr = eval_fn(x[one_sided[rest]])
            W0 = W0.index_put((rest,), Wr)
            ok0[rest] = okr
        W0 = W0[:, None]
        sf, sb = vf[one_sided, :, None], vb[one_sided, :, None]
        Gs = torch.where(sf & sb, G[one_sided],
                         torch.where(sf, (Wf[one_sided] - W0) / h, (W0 - Wb[one_sided]) / h))
        G = G.index_put((one_sided,), Gs)
        v0 = v0.index_put((one_sided,), ok0)
    ok = v0 & (vf | vb).all(1)
    return FDGradient(G=G.transpose(1, 2), ok=ok, mode=mode, dim=d)
