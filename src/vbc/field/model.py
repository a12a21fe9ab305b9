"""The VBC model: W(x) = sum_j p_j(x) B(x; T_j) over the virtual simplices containing x.

Valid by construction: p(x) is a categorical distribution over simplices that contain x, and each
B(x; T_j) is a barycentric vector of x, so W >= 0, sum W = 1, W V = x, and at a cage vertex every
containing simplex has that vertex as a corner (no simplex holds another cage vertex), so
W(v_i) = e_i. The public call takes and returns user units; the field works in the unit frame.
"""
from __future__ import annotations

import json

import numpy as np
import torch
from torch import nn

from .. import __version__
from ..errors import ModelFileError
from ..geometry.cage import Cage, Normalization, check_points
from ..simplices.locate import SNAP_TOL, Pairs, SimplexLocator

BOUNDARY_TOL = 1e-6
"""Distance (unit frame) within which a point counts as on the cage boundary: the tolerance with
which ``bind`` and the plots check their points (:meth:`vbc.geometry.Cage.contains` with
``tol=1e-6``), so a point they pass is never refused here (a mesh vertex on a face written with
six decimals lies up to 5e-7 off it)."""
SNAPPED = 1e-10
"""|W V - x| (unit frame) above which a row was snapped to a simplex rather than inside one
(inside, the constraints hold to round-off, about 1e-15)."""
from ..simplices.virtual import SimplexStats, VirtualSimplices
from .config import FieldConfig
from .encoding import HashGridEncoding
from .head import SimplexHead
from .mixture import LOGIT_MAX, mixture_weights, mollifier
from .mlp import MLP
from .torch_state import torch_device, with_torch_defaults

FORMAT = "vbc-model"
FORMAT_VERSION = 1
META_TYPES = {"seed": int, "preset": str, "energy": str, "finetune_history": list}
"""Types of the model-file meta entries that vbc reads back (checked on load)."""


class VBCModel(nn.Module):
    """A variational barycentric coordinate function of one cage.

    ``model(X)`` : X (n, d) in cage units -> W (n, K) float64 numpy (raises if X is outside).
    ``model.coords_unit(Xn)`` : torch (n, d) unit frame -> (n, K) torch, differentiable.
    """

    name = "vbc"

    @with_torch_defaults(grad=False)
    def __init__(self, vs: VirtualSimplices, config: FieldConfig | None = None, seed: int = 0,
                 meta: dict | None = None):
        super().__init__()
        self.cage: Cage = vs.cage
        self.vs = vs
        self.config = config or FieldConfig()
        self.meta = dict(meta or {})
        c = self.config
        d = self.cage.dim
        # seeded from its own generator: constructing a model leaves torch's global RNG alone
        self.encoding = HashGridEncoding(d, c.levels, c.features, c.log2_table, c.base_resolution,
                                         c.max_resolution, c.smoothstep, seed=seed)
        with torch.random.fork_rng(devices=[]):
            torch.manual_seed(seed)
            self.mlp = MLP(self.encoding.out_dim, c.hidden, c.layers)
            self.head = SimplexHead(self.mlp.out_dim, len(vs.simplices), sparse=(c.head == "sparse"))
        self.encoding.implementation = c.encoding_impl
        self.register_buffer("simplices", torch.as_tensor(vs.simplices, dtype=torch.long))
        self._locators: dict = {}
        self.backend = self._pick_backend()

    def _pick_backend(self) -> str:
        """'numba' (fused CPU kernels) or 'torch' (any device; the CUDA path), chosen from the
        configuration and the device, once here and again when the model moves (``_apply``)."""
        if self.device.type == "cpu" and self.config.encoding_impl in ("auto", "numba"):
            return "numba"
        return "torch"

    def _apply(self, fn, *args, **kwargs):  # .to(), .cuda(), .cpu(), .double() ...
        out = super()._apply(fn, *args, **kwargs)
        self.backend = self._pick_backend()
        self._locators = {}
        self._params = None
        return out

    # ------------------------------------------------------------------ geometry helpers
    @property
    def K(self) -> int:
        return self.cage.n_vertices

    @property
    def device(self) -> torch.device:
        return self.simplices.device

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

    def _mix(self, logits: torch.Tensor, pairs: Pairs, n: int, r: float | None = None,
             delta: float = 0.0):
        """W (n, K) and valid (n,) from pair logits by the mixture of ``field/mixture.py``. With
        ``r``, each pair's indicator is mollified from its signed distance (eq. 21-22; float32,
        training); without, it is exact (inference: float64 on the torch path, float32 in the
        numba training kernel)."""
        if self.backend == "numba" and self.config.head == "sparse":
            from .pairs_numba import MixPairs

            W, tot = MixPairs.apply(logits, pairs.dist if r is not None else None, r or 1.0, delta,
                                    pairs.bary, pairs.sid, self.simplices, pairs.ptr, self.K)
            return W, tot != 0
        chi = None if r is None else mollifier(pairs.dist.float(), r, delta)
        lg = logits.float() if r is not None else logits.double()
        p, valid = mixture_weights(lg, pairs.pt, n, chi)
        return self._mix_pairs(p, pairs, n), valid

    def coords_pairs(self, xn: torch.Tensor, pairs: Pairs) -> torch.Tensor:
        """Exact coordinates (n, K) at points with precomputed containing pairs (inference)."""
        n = xn.shape[0]
        return self._mix(self._pair_logits(xn, pairs), pairs, n)[0]

    def coords_unit(self, xn: torch.Tensor, snap: float = SNAP_TOL):
        """(W (n, K), covered (n,)) at unit-frame points; uncovered rows are 0."""
        xn = xn.to(self.device)
        pairs = self.locator().pairs(xn, None, snap, backend=self.backend).to(self.device)
        return self.coords_pairs(xn, pairs), pairs.counts > 0

    def pairs_mollified(self, xn: torch.Tensor, r: float) -> Pairs:
        """The pairs :meth:`coords_mollified` mixes at xn: every simplex within r of each point."""
        return self.locator(dilate=r).pairs(xn, r, backend=self.backend).to(self.device)

    def coords_mollified(self, xn: torch.Tensor, r: float, delta: float, pairs: Pairs | None = None):
        """Training-time coordinates with each simplex indicator mollified (eq. 21-22).

        ``pairs``: :meth:`pairs_mollified` of xn and r, if already located (training keeps the
        pairs of recurring batches). Returns (W (n, K), valid (n,)) where ``valid`` marks points
        with positive total weight.
        """
        n = xn.shape[0]
        if pairs is None:
            pairs = self.pairs_mollified(xn, r)
        return self._mix(self._pair_logits(xn, pairs), pairs, n, r, delta)

    def _logit_bound(self) -> float:
        """An upper bound of |logit| at any point, from the parameters alone (cached per
        parameter version): the hash grid interpolates its table with convex weights, each
        Linear + LeakyReLU maps |x|max to at most ||W||_inf |x|max + |b|max. NaN if a parameter
        is not finite."""
        if getattr(self, "_params", None) is None:  # module traversal costs ~0.07 ms per call
            self._params = list(self.parameters())
        key = tuple((p.data_ptr(), p._version) for p in self._params)
        if getattr(self, "_bound_key", None) != key:
            with torch.no_grad():
                x = float(self.encoding.table.abs().max())
                for layer in [m for m in self.mlp.modules() if isinstance(m, torch.nn.Linear)] + [self.head.linear]:
                    x = float(layer.weight.abs().sum(1).max()) * x + float(layer.bias.abs().max())
            self._bound, self._bound_key = x, key
        return self._bound

    def _coords_fused(self, xn64: torch.Tensor):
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
        if not self._logit_bound() < LOGIT_MAX:
            # logits that may be non-finite or beyond LOGIT_MAX (a diverged field; NaN fails the
            # test too): the kernel's fast-math would not see them, so the mixture rule runs in
            # torch (float64), fallback included
            pairs = loc.pairs(xn64)
            p, _ = mixture_weights(self._pair_logits(xn64, pairs).double(), pairs.pt, len(xn64))
            return self._mix_pairs(p, pairs, len(xn64)).numpy(), pairs.counts.numpy()
        if not hasattr(self, "_simplices_np"):
            self._simplices_np = self.simplices.cpu().numpy()
        chunks = max(1, min(4 * torch.get_num_threads(), len(xn64)))
        return infer_coords(xn64.numpy(), lo, loc.cell, loc.res, ptr, items, A, o,
                            self._simplices_np, h, Wt, b, self.K, chunks, max(loc.max_per_cell, 1))

    # ------------------------------------------------------------------ public call
    @torch.no_grad()
    @with_torch_defaults(grad=False)
    def __call__(self, X, batch: int = 65536) -> np.ndarray:  # type: ignore[override]
        """Coordinates (n, K) float64 at points X (n, d) in cage units (must be inside)."""
        from ..training.config import check_int

        check_int("batch", batch, 1, flag="the batch argument")
        batch = int(batch)
        X = check_points(X, self.cage.dim)
        # float64 points: the CPU locator computes barycentrics in float64 (the constraints hold to
        # round-off at cage vertices); the network reads them in float32
        Xn = torch.as_tensor(self.cage.norm.to_unit(X), dtype=torch.float64)
        out = None if len(X) <= batch else np.empty((len(X), self.K))  # one batch: no copy
        for s in range(0, len(X), batch):
            W, cov = self._coords_rows(Xn[s:s + batch])
            W, cov = self._on_the_boundary(Xn[s:s + batch].numpy(), W, cov)
            if not bool(cov.all()):
                from ..errors import OutsideError

                bad = s + np.flatnonzero(~cov.cpu().numpy())
                inside = int(self.cage.contains(X[bad[:1000]]).sum())
                if not inside:
                    why = "outside the cage?"
                elif self.cage.winding_domain:
                    why = (f"{inside} of the first {min(bad.size, 1000)} are inside the cage, where its faces "
                           "cross each other or leave openings and no simplex of cage vertices fits")
                else:  # a clean cage: a gap the build's coverage samples missed
                    why = (f"{inside} of the first {min(bad.size, 1000)} are inside the cage, in a gap between "
                           "the model's virtual simplices that the coverage samples missed; fit with this mesh "
                           "(vbc fit --mesh MESH) so that every one of its vertices is covered")
                raise OutsideError.listing(f"{bad.size} points lie in no virtual simplex ({why}); "
                                           f"first indices {OutsideError.FIRST}", bad)
            if out is None:
                return W
            out[s:s + batch] = W
        return out if out is not None else np.empty((0, self.K))

    def _coords_rows(self, xn64: torch.Tensor) -> tuple[np.ndarray, torch.Tensor]:
        """(W (n, K) float64 numpy, covered (n,) bool tensor) at unit-frame float64 points, by the
        fused CPU kernel or the torch path."""
        if self.backend == "numba":
            W, cnt = self._coords_fused(xn64)
            return W, torch.from_numpy(cnt > 0)
        W, cov = self.coords_unit(xn64.to(self.device))
        return W.double().cpu().numpy(), cov.cpu()

    def _on_the_boundary(self, xn: np.ndarray, W: np.ndarray, cov: torch.Tensor):
        """(W, covered) with the points near the boundary settled by distance, as
        :meth:`Cage.contains` with ``tol=BOUNDARY_TOL`` judges them.

        The locator's snap (``SNAP_TOL``) is barycentric, so its reach in distance scales with
        the nearest simplex's height: far below the tolerance in a thin part. A point no simplex
        takes but within the tolerance of the boundary takes the coordinates of its closest
        boundary point (a thin part's edge or face is covered by the build's boundary round); a
        point that was snapped to a simplex (W V != x) but lies outside the cage beyond the
        tolerance is not covered (a guard: the snap reaches at most 1e-6 of a simplex's height)."""
        cov = cov.numpy().copy()
        # torch's matmul, not numpy's: numpy's OpenBLAS threads spin after a call and slowed the
        # next batch's torch and numba threads (bench_model's 3D inference, README *VBC fits*)
        res = np.abs((torch.from_numpy(W) @ torch.from_numpy(self._unit_vertices())).numpy() - xn).max(axis=1)
        snapped = np.flatnonzero(cov & (res > SNAPPED))
        if snapped.size:
            cov[snapped] = self.cage.contains_unit(xn[snapped], BOUNDARY_TOL)
        lost = np.flatnonzero(~cov)
        if lost.size:  # only those near the boundary are projected (a fast distance first)
            lost = lost[self.cage.boundary_distance_unit(xn[lost]) <= BOUNDARY_TOL]
        if lost.size:
            Y, dist = self.cage.closest_boundary_unit(xn[lost], BOUNDARY_TOL)
            near = np.flatnonzero(dist <= BOUNDARY_TOL)
            if near.size:
                Wy, cy = self._coords_rows(torch.from_numpy(Y[near]))
                ok = cy.numpy()
                W[lost[near[ok]]] = Wy[ok]
                cov[lost[near[ok]]] = True
        return W, torch.from_numpy(cov)

    def _unit_vertices(self) -> np.ndarray:
        if not hasattr(self, "_Vn_np"):
            self._Vn_np = self.cage.Vn
        return self._Vn_np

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
        if self.cage.domain == "mesh":  # the domain is part of the coordinates' definition
            tensors["domain.V"] = torch.as_tensor(self.cage.domain_V)
            tensors["domain.F"] = torch.as_tensor(self.cage.domain_F)
        tensors["simplices"] = self.simplices.cpu()
        meta = {"format": FORMAT, "format_version": str(FORMAT_VERSION), "vbc_version": __version__,
                "config": json.dumps(self.config.as_dict()),
                "norm": json.dumps({"offset": self.cage.norm.offset.tolist(), "scale": self.cage.norm.scale,
                                    "domain": self.cage.domain, "domain_clean": bool(self.cage.domain_clean)}),
                "stats": json.dumps(self.vs.stats.as_dict()), "meta": json.dumps(self.meta)}
        with atomic_path(path) as tmp:
            save_file(tensors, str(tmp), metadata=meta)

    @classmethod
    def load(cls, path, device="cpu") -> "VBCModel":
        """A model file, checked before anything is built: format and version, every record
        present, a configuration within bounds and matching the stored weights, finite weights,
        a valid normalization, and simplices that index the cage and are not degenerate.
        Anything else is a :class:`ModelFileError` naming the problem."""
        from safetensors import SafetensorError, safe_open

        from ..geometry.io import as_path

        p = as_path(path)
        if not p.is_file():
            raise ModelFileError(f"{p}: no such model file")

        def bad(what: str) -> ModelFileError:
            return ModelFileError(f"{p}: corrupt model file: {what}; train it again with `vbc fit`")

        try:
            with safe_open(str(p), framework="pt") as f:
                meta = f.metadata() or {}
                if meta.get("format") != FORMAT:
                    raise ModelFileError(f"{p}: not a vbc model file (train one with `vbc fit`)")
                ver = int(meta.get("format_version", "0"))
                if ver > FORMAT_VERSION:
                    raise ModelFileError(f"{p}: written by a newer vbc (format {ver}); upgrade vbc")
                T = {k: f.get_tensor(k) for k in f.keys()}
            records = {}
            for k in ("config", "norm", "stats"):
                if k not in meta:
                    raise bad(f"no '{k}' record")
                records[k] = json.loads(meta[k])
            user_meta = json.loads(meta.get("meta", "{}"))
        except ModelFileError:
            raise
        except (SafetensorError, OSError, ValueError, TypeError, RecursionError) as e:
            raise ModelFileError(f"{p}: corrupt or unreadable model file ({type(e).__name__})")
        for k in ("cage.V", "cage.F", "simplices"):
            if k not in T:
                raise bad(f"no '{k}' tensor")
        if not all(isinstance(records[k], dict) for k in ("config", "norm", "stats")) or \
                not isinstance(user_meta, dict):
            raise bad("a metadata record is not a JSON object")
        for key, kind in META_TYPES.items():  # what vbc itself reads back from the user record
            if key in user_meta and not isinstance(user_meta[key], kind):
                raise bad(f"meta '{key}' is {type(user_meta[key]).__name__}")
        try:
            config = FieldConfig(**records["config"])
            stats = SimplexStats(**records["stats"])
        except TypeError as e:
            raise bad(f"unknown or missing settings ({e})")
        if problems := config.problems():
            raise bad("configuration " + "; ".join(problems))
        V, F, S = T["cage.V"], T["cage.F"], T["simplices"]
        if V.ndim != 2 or V.shape[1] not in (2, 3) or V.shape[0] < V.shape[1] + 1 or V.dtype.is_complex \
                or not V.dtype.is_floating_point or not bool(torch.isfinite(V).all()):
            raise bad(f"cage vertices of shape {tuple(V.shape)} / dtype {V.dtype} (want finite (K, 2|3) floats)")
        K, d = V.shape
        for name, t, width in (("cage faces", F, d), ("simplices", S, d + 1)):
            if t.dtype not in (torch.int32, torch.int64) or t.ndim != 2 or t.shape[1] != width or t.shape[0] == 0:
                raise bad(f"{name} of shape {tuple(t.shape)} / dtype {t.dtype} (want (n, {width}) integers)")
            if int(t.min()) < 0 or int(t.max()) >= K:
                raise bad(f"{name} index vertices outside 0..{K - 1}")
        norm_rec = records["norm"]
        try:
            offset = np.asarray(norm_rec["offset"], dtype=np.float64)
            scale = float(norm_rec["scale"])
        except (KeyError, TypeError, ValueError):
            raise bad("normalization record")
        if offset.shape != (d,) or not np.isfinite(offset).all() or not (np.isfinite(scale) and scale > 0):
            raise bad(f"normalization (offset {offset.tolist()}, scale {scale}); want a finite offset and scale > 0")
        Vd = V.numpy().astype(np.float64)
        norm = Normalization(offset=offset, scale=scale)
        Vn = norm.to_unit(Vd)
        if np.abs(Vn.min(0)).max() > 1e-6 or abs(float((Vn.max(0) - Vn.min(0)).max()) - 1.0) > 1e-6:
            raise bad("the normalization does not map the cage onto the unit box")
        Sn = S.numpy().astype(np.int64)
        E = Vn[Sn[:, 1:]] - Vn[Sn[:, :1]]  # (s, d, d)
        if not (np.abs(np.linalg.det(E)) > 1e-14).all():
            raise bad("degenerate (flat or repeated-corner) simplices")
        if stats.dim != d or stats.cage_vertices != K:
            raise bad(f"statistics of a {stats.dim}D cage with {stats.cage_vertices} vertices for a "
                      f"{d}D cage with {K}")
        params = {k[len("param."):]: v for k, v in T.items() if k.startswith("param.")}
        stored = sum(v.numel() for v in params.values())
        if stored != config.n_parameters(len(Sn)):
            raise bad(f"{stored} stored weights for a configuration of {config.n_parameters(len(Sn))}")
        if not all(bool(torch.isfinite(v).all()) for v in params.values() if v.dtype.is_floating_point):
            raise bad("non-finite weights (NaN or inf)")
        domain = norm_rec.get("domain", "closed-mesh")
        if domain not in ("closed-mesh", "winding", "hull", "mesh"):
            raise bad(f"cage domain {domain!r}")
        extra = {}
        if domain == "mesh":
            DV, DF = T.get("domain.V"), T.get("domain.F")
            if DV is None or DF is None:
                raise bad("a 'mesh' domain without its 'domain.V' / 'domain.F' tensors")
            if DV.ndim != 2 or DV.shape[1] != 3 or not DV.dtype.is_floating_point or \
                    not bool(torch.isfinite(DV).all()) or DF.dtype not in (torch.int32, torch.int64) or \
                    DF.ndim != 2 or DF.shape[1] != 3 or DF.shape[0] == 0 or int(DF.min()) < 0 or \
                    int(DF.max()) >= DV.shape[0]:
                raise bad(f"domain mesh of shapes {tuple(DV.shape)} / {tuple(DF.shape)} (want finite (n, 3) "
                          "vertices and (f, 3) faces indexing them)")
            extra = dict(domain_V=DV.numpy().astype(np.float64), domain_F=DF.numpy().astype(np.int64),
                         domain_clean=bool(norm_rec.get("domain_clean", False)))
        cage = Cage(V=Vd, F=F.numpy().astype(np.int64), norm=norm, domain=domain, **extra)
        vs = VirtualSimplices(cage=cage, simplices=Sn, stats=stats)
        model = cls(vs, config, meta=user_meta)
        params["simplices"] = torch.as_tensor(Sn)
        try:
            model.load_state_dict(params)
        except RuntimeError:
            raise bad("weights do not match the stored configuration")
        return model.to(torch_device(device))


@with_torch_defaults(grad=False)
def load_model(path, device="cpu") -> VBCModel:
    """Load a model saved by :meth:`VBCModel.save` / ``vbc fit``."""
    return VBCModel.load(path, device=device)
