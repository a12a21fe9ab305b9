"""The VBC model: W(x) = sum_j p_j(x) B(x; T_j) over the virtual simplices containing x.

Valid by construction: p(x) is a categorical distribution over simplices that contain x, and each
B(x; T_j) is a barycentric vector of x, so W >= 0, sum W = 1, W V = x, and at a cage vertex every
containing simplex has that vertex as a corner (no simplex holds another cage vertex), so
W(v_i) = e_i. The public call takes and returns user units; the field works in the unit frame.
"""
from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import torch
import torch.nn.functional as Fn
from torch import nn

from .. import __version__
from ..errors import ModelFileError
from ..geometry.cage import Cage, Normalization, check_points
from ..simplices.locate import Pairs, SimplexLocator
from ..simplices.virtual import SimplexStats, VirtualSimplices
from .config import FieldConfig
from .encoding import HashGridEncoding
from .head import SimplexHead
from .mlp import MLP

FORMAT = "vbc-model"
FORMAT_VERSION = 1


def mollifier(dist: torch.Tensor, r: float, delta: float) -> torch.Tensor:
    """Smoothed simplex indicator of eq. 21-22 from the signed distance to its boundary."""
    ramp = (dist / r).clamp(-1.0, 1.0)
    lo = torch.sigmoid(torch.tensor(-delta, dtype=dist.dtype))
    hi = torch.sigmoid(torch.tensor(delta, dtype=dist.dtype))
    return (torch.sigmoid(delta * ramp) - lo) / (hi - lo)


class VBCModel(nn.Module):
    """A variational barycentric coordinate function of one cage.

    ``model(X)`` : X (n, d) in cage units -> W (n, K) float64 numpy (raises if X is outside).
    ``model.coords_unit(Xn)`` : torch (n, d) unit frame -> (n, K) torch, differentiable.
    """

    name = "vbc"

    def __init__(self, vs: VirtualSimplices, config: FieldConfig | None = None, seed: int = 0,
                 meta: dict | None = None):
        super().__init__()
        self.cage: Cage = vs.cage
        self.vs = vs
        self.config = config or FieldConfig()
        self.meta = dict(meta or {})
        c = self.config
        d = self.cage.dim
        torch.manual_seed(seed)
        self.encoding = HashGridEncoding(d, c.levels, c.features, c.log2_table, c.base_resolution,
                                         c.max_resolution, c.smoothstep, seed=seed)
        self.mlp = MLP(self.encoding.out_dim, c.hidden, c.layers)
        self.head = SimplexHead(self.mlp.out_dim, len(vs.simplices), sparse=(c.head == "sparse"))
        self.encoding.implementation = c.encoding_impl
        self.register_buffer("simplices", torch.as_tensor(vs.simplices, dtype=torch.long))
        self._locators: dict = {}

    # ------------------------------------------------------------------ geometry helpers
    @property
    def K(self) -> int:
        return self.cage.n_vertices

    @property
    def device(self) -> torch.device:
        return self.simplices.device

    @property
    def backend(self) -> str:
        """'numba' (fused CPU kernels) or 'torch' (any device; the CUDA path)."""
        if self.device.type == "cpu" and self.config.encoding_impl in ("auto", "numba"):
            return "numba"
        return "torch"

    def locator(self, dilate: float = 0.0) -> SimplexLocator:
        key = (str(self.device), round(dilate, 12))
        if key not in self._locators:
            self._locators[key] = SimplexLocator(self.vs.corners_unit, device=self.device, dilate=dilate)
        return self._locators[key]

    # ------------------------------------------------------------------ the field
    def _mix_pairs(self, p: torch.Tensor, pairs: Pairs, n: int) -> torch.Tensor:
        """sum_j p_j B_j scattered to cage vertices, flat pairs -> (n, K)."""
        cols = self.simplices[pairs.sid]  # (P, d+1)
        flat = (pairs.pt[:, None] * self.K + cols).reshape(-1)
        vals = (p[:, None] * pairs.bary.to(p.dtype)).reshape(-1)
        return torch.zeros(n * self.K, dtype=vals.dtype, device=vals.device).index_add_(0, flat, vals).view(n, self.K)

    def _pair_logits(self, xn: torch.Tensor, pairs: Pairs) -> torch.Tensor:
        h = self.mlp(self.encoding(xn.float()))
        return self.head.pair_logits(h, pairs.ptr, pairs.pt, pairs.sid, backend=self.backend).float()

    def _mix_softplus(self, logits: torch.Tensor, pairs: Pairs, n: int, r: float | None = None,
                      delta: float = 0.0):
        """W (n, K) and total weight (n,) from pair logits. With ``r``, each pair's indicator is
        mollified from its signed distance (eq. 21-22); without, it is exact and a point whose
        weights all underflow gets the uniform mixture (still a valid coordinate)."""
        if self.backend == "numba" and self.config.head == "sparse":
            from .pairs_numba import MixPairs

            return MixPairs.apply(logits, pairs.dist if r is not None else None, r or 1.0, delta,
                                  pairs.bary, pairs.sid, self.simplices, pairs.ptr, self.K)
        z = Fn.softplus(logits)
        if r is not None:
            chi = mollifier(pairs.dist.float(), r, delta)
            z = z * torch.where(chi < 1e-30, torch.zeros((), dtype=chi.dtype, device=chi.device), chi)
        tot = torch.zeros(n, dtype=z.dtype, device=z.device).index_add_(0, pairs.pt, z)
        if r is None:
            dead = (tot <= 1e-30)[pairs.pt]
            if bool(dead.any()):
                z = torch.where(dead, torch.ones_like(z), z)
                tot = torch.zeros(n, dtype=z.dtype, device=z.device).index_add_(0, pairs.pt, z)
        p = z / tot.clamp_min(1e-12)[pairs.pt]
        return self._mix_pairs(p, pairs, n), tot

    def coords_pairs(self, xn: torch.Tensor, pairs: Pairs) -> torch.Tensor:
        """Exact coordinates (n, K) at points with precomputed containing pairs (inference)."""
        n = xn.shape[0]
        return self._mix_softplus(self._pair_logits(xn, pairs), pairs, n)[0]

    def coords_unit(self, xn: torch.Tensor, tol: float = 1e-6):
        """(W (n, K), covered (n,)) at unit-frame points; uncovered rows are 0."""
        xn = xn.to(self.device)
        pairs = self.locator().pairs(xn, None, tol, backend=self.backend).to(self.device)
        return self.coords_pairs(xn, pairs), pairs.counts > 0

    def coords_mollified(self, xn: torch.Tensor, r: float, delta: float):
        """Training-time coordinates with each simplex indicator mollified (eq. 21-22).

        Returns (W (n, K), valid (n,)) where ``valid`` marks points with positive total weight.
        """
        n = xn.shape[0]
        pairs = self.locator(dilate=r).pairs(xn, r, backend=self.backend).to(self.device)
        W, tot = self._mix_softplus(self._pair_logits(xn, pairs), pairs, n, r, delta)
        return W, tot > 1e-12

    def _coords_fused(self, xn64: torch.Tensor, tol: float = 1e-6):
        """CPU inference in one fused kernel (field/infer_numba.py): (W (n, K) float64 numpy,
        counts (n,) of containing simplices). Same function as ``coords_unit``."""
        from .infer_numba import infer_coords

        loc = self.locator()
        lo, ptr, items, A, o = loc.cpu_tables()
        with torch.no_grad():
            h = self.mlp(self.encoding(xn64.float())).float().contiguous().numpy()
        lin = self.head.linear
        Wt = lin.weight.detach().float().contiguous().numpy()
        b = lin.bias.detach().float().contiguous().numpy()
        if not hasattr(self, "_simplices_np"):
            self._simplices_np = self.simplices.cpu().numpy()
        chunks = max(1, min(4 * torch.get_num_threads(), len(xn64)))
        return infer_coords(xn64.numpy(), lo, loc.cell, loc.res, ptr, items, A, o, tol,
                            self._simplices_np, h, Wt, b, self.K, chunks, max(loc.max_per_cell, 1))

    # ------------------------------------------------------------------ public call
    @torch.no_grad()
    def __call__(self, X, batch: int = 65536) -> np.ndarray:  # type: ignore[override]
        """Coordinates (n, K) float64 at points X (n, d) in cage units (must be inside)."""
        X = check_points(X, self.cage.dim)
        # float64 points: the CPU locator computes barycentrics in float64 (the constraints hold to
        # round-off at cage vertices); the network reads them in float32
        Xn = torch.as_tensor(self.cage.norm.to_unit(X), dtype=torch.float64)
        out = None if len(X) <= batch else np.empty((len(X), self.K))  # one batch: no copy
        fused = self.backend == "numba"
        for s in range(0, len(X), batch):
            if fused:
                W, cnt = self._coords_fused(Xn[s:s + batch])
                cov = torch.from_numpy(cnt > 0)
            else:
                W, cov = self.coords_unit(Xn[s:s + batch].to(self.device))
                W = W.double().cpu().numpy()
            if not bool(cov.all()):
                from ..errors import OutsideError

                bad = s + np.flatnonzero(~cov.cpu().numpy())
                raise OutsideError(f"{bad.size} points lie in no virtual simplex (outside the cage?); "
                                   f"first indices {bad[:10].tolist()}", bad)
            if out is None:
                return W
            out[s:s + batch] = W
        return out if out is not None else np.empty((0, self.K))

    def forward(self, xn: torch.Tensor) -> torch.Tensor:
        return self.coords_unit(xn)[0]

    # ------------------------------------------------------------------ persistence
    def save(self, path) -> None:
        """One file: safetensors weights + JSON metadata (cage, simplices, config, version)."""
        from safetensors.torch import save_file

        from ..geometry.io import atomic_path

        tensors = {f"param.{k}": v.detach().cpu().contiguous() for k, v in self.state_dict().items()
                   if k != "simplices"}
        tensors["cage.V"] = torch.as_tensor(self.cage.V)
        tensors["cage.F"] = torch.as_tensor(self.cage.F)
        tensors["simplices"] = self.simplices.cpu()
        meta = {"format": FORMAT, "format_version": str(FORMAT_VERSION), "vbc_version": __version__,
                "config": json.dumps(self.config.as_dict()),
                "norm": json.dumps({"offset": self.cage.norm.offset.tolist(), "scale": self.cage.norm.scale}),
                "stats": json.dumps(self.vs.stats.as_dict()), "meta": json.dumps(self.meta)}
        with atomic_path(path) as tmp:
            save_file(tensors, str(tmp), metadata=meta)

    @classmethod
    def load(cls, path, device="cpu") -> "VBCModel":
        from safetensors import SafetensorError, safe_open

        p = Path(path)
        if not p.is_file():
            raise ModelFileError(f"{p}: no such model file")
        try:
            with safe_open(str(p), framework="pt") as f:
                meta = f.metadata() or {}
                if meta.get("format") != FORMAT:
                    raise ModelFileError(f"{p}: not a vbc model file (train one with `vbc fit`)")
                ver = int(meta.get("format_version", "0"))
                if ver > FORMAT_VERSION:
                    raise ModelFileError(f"{p}: written by a newer vbc (format {ver}); upgrade vbc")
                T = {k: f.get_tensor(k) for k in f.keys()}
            config = FieldConfig(**json.loads(meta["config"]))
            norm = json.loads(meta["norm"])
            stats = SimplexStats(**json.loads(meta["stats"]))
            user_meta = json.loads(meta.get("meta", "{}"))
        except ModelFileError:
            raise
        except (SafetensorError, OSError, KeyError, ValueError, TypeError) as e:
            raise ModelFileError(f"{p}: corrupt or unreadable model file ({type(e).__name__})")
        cage = Cage(V=T["cage.V"].numpy().astype(np.float64), F=T["cage.F"].numpy().astype(np.int64),
                    norm=Normalization(offset=np.asarray(norm["offset"]), scale=float(norm["scale"])))
        vs = VirtualSimplices(cage=cage, simplices=T["simplices"].numpy(), stats=stats)
        model = cls(vs, config, meta=user_meta)
        state = {k[len("param."):]: v for k, v in T.items() if k.startswith("param.")}
        state["simplices"] = T["simplices"]
        try:
            model.load_state_dict(state)
        except RuntimeError:
            raise ModelFileError(f"{p}: weights do not match the stored configuration (corrupt file?)")
        return model.to(device)


def load_model(path, device="cpu") -> VBCModel:
    """Load a model saved by :meth:`VBCModel.save` / ``vbc fit``."""
    return VBCModel.load(path, device=device)
