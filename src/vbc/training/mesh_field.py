"""A model's coordinates at a fixed point set (mesh vertices, surface samples), set up once.

Fine-tuning (:mod:`vbc.training.arap`, :mod:`vbc.training.inverse`) evaluates the field at the
same points every step: their containing simplices and barycentrics are located once here, in
float64, and only p(x) is recomputed, so the coordinates stay valid by construction.
"""
from __future__ import annotations

import numpy as np
import torch

from ..errors import MeshError, OutsideError, VBCError
from ..field.model import VBCModel
from ..geometry.cage import check_points, check_triangles
from ..simplices.locate import Pairs


def subset_pairs(pairs: Pairs, idx: torch.Tensor) -> Pairs:
    """The incidences of points ``idx`` (re-numbered 0..len(idx)-1, repeats allowed)."""
    cnt = pairs.counts[idx]
    ptr = torch.cat([cnt.new_zeros(1), torch.cumsum(cnt, 0)])
    total = int(ptr[-1])
    shift = torch.repeat_interleave(pairs.ptr[idx] - ptr[:-1], cnt, output_size=total)
    e = torch.arange(total, device=cnt.device) + shift
    pt = torch.repeat_interleave(torch.arange(len(idx), device=cnt.device), cnt, output_size=total)
    return Pairs(ptr, pt, pairs.sid[e], pairs.bary[e], None if pairs.dist is None else pairs.dist[e])


class MeshField:
    """A model's coordinates at a fixed point set (mesh vertices, surface samples), set up once.

    ``W(idx)`` is differentiable w.r.t. the network; ``W_all()`` evaluates every point (no grad).
    Raises :class:`OutsideError` if a point lies in no virtual simplex.
    """

    def __init__(self, model: VBCModel, X: np.ndarray, what: str = "mesh vertices",
                 drop_outside: bool = False):
        self.model = model
        X64 = torch.as_tensor(model.cage.norm.to_unit(X), dtype=torch.float64)  # exact barycentrics
        pairs = model.locator().pairs(X64.to(model.device), None, 1e-6).to(model.device)
        Xn = X64.to(model.device, torch.float32)
        cov = (pairs.counts > 0).cpu().numpy()
        self.keep = np.flatnonzero(cov)
        if not cov.all():
            if not drop_outside:
                bad = np.flatnonzero(~cov)
                raise OutsideError.listing(f"{bad.size} {what} lie in no virtual simplex of the model (outside "
                                           f"the cage, or the model was fit without this mesh: refit with --mesh); "
                                           f"first indices {OutsideError.FIRST}", bad)
            idx = torch.as_tensor(self.keep, device=model.device)
            Xn, pairs = Xn[idx], subset_pairs(pairs, idx)
        self.Xn, self.pairs = Xn, pairs

    def __len__(self) -> int:
        return len(self.Xn)

    def W(self, idx: torch.Tensor) -> torch.Tensor:
        return self.model.coords_pairs(self.Xn[idx], subset_pairs(self.pairs, idx))

    @torch.no_grad()
    def W_all(self, batch: int = 32768) -> torch.Tensor:
        n = len(self.Xn)
        out = []
        for s in range(0, n, batch):
            idx = torch.arange(s, min(n, s + batch), device=self.Xn.device)
            out.append(self.W(idx))
        return torch.cat(out)


def check_mesh(model: VBCModel, V, F, what: str = "mesh") -> tuple[np.ndarray, np.ndarray]:
    """Validated (V (n, d) float64, F (m, 3) int64) of a triangle mesh for ``model``'s cage (a 2D
    cage accepts z = 0 vertices); a VBCError says what is wrong."""
    V = check_points(V, model.cage.dim, f"{what}: vertices")
    try:
        F = check_triangles(F, len(V), what)
    except VBCError as e:
        raise MeshError(str(e)) from None
    return V, F
