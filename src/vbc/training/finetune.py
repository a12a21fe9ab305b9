"""Deformation-aware fine-tuning of a VBC model (paper §5.4, §5.5, §7.4).

- :func:`finetune_arap`: the ARAP energy of the deformation a deformed cage induces on an interior
  mesh (surface ARAP in 3D, ARAP of the triangle mesh in 2D), per-vertex rotations as variables
  initialized to the best-fit rotations, optimized jointly with the network.
- :func:`invert_deformation`: find a deformed cage (and, jointly, coordinates) whose deformation
  of a rest mesh best matches a deformed copy of it (eq. 20).

Both work in the rest cage's unit frame, evaluate the mesh vertices' containing simplices once
(:class:`MeshField`), and keep the best model seen at the periodic exact evaluations, so the
returned model is never worse than the input on the measured energy. Coordinates stay valid by
construction (only p(x) changes).
"""
from __future__ import annotations

import copy
import math
import sys
import time
from dataclasses import dataclass, field, replace

import numpy as np
import torch

from ..energies.arap import (arap_edge_energy, best_fit_rotations, mesh_edges, rotation_matrices,
                             rotation_params)
from ..energies.inverse import (LAMBDA, inverse_deformation_energy, sample_surface, surface_area,
                                vertex_laplacian)
from ..errors import MeshError, OutsideError, VBCError
from ..field.model import VBCModel
from ..simplices.locate import Pairs
from .optim import adam
from .presets import PRESETS, finetune_preset


@dataclass
class FinetuneReport:
    """What a fine-tuning run did. Energies are exact (all mesh vertices), unit frame."""

    energy: str
    energy_before: float
    energy_after: float
    steps_done: int
    seconds: float
    interrupted: bool = False
    history: list = field(default_factory=list)
    extra: dict = field(default_factory=dict)

    def as_dict(self) -> dict:
        return {"energy": self.energy, "energy_before": self.energy_before,
                "energy_after": self.energy_after, "steps": self.steps_done, "seconds": self.seconds,
                "interrupted": self.interrupted, **self.extra}


# --------------------------------------------------------------------------- shared set-up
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
                raise OutsideError(f"{bad.size} {what} lie in no virtual simplex of the model (outside the "
                                   f"cage, or the model was fit without this mesh: refit with --mesh); "
                                   f"first indices {bad[:10].tolist()}", bad)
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


def _check_mesh(model: VBCModel, V, F, what="mesh"):
    d = model.cage.dim
    V = np.asarray(V, dtype=np.float64)
    if V.ndim != 2 or V.shape[1] not in (2, 3):
        raise MeshError(f"{what}: vertices must be (n, {d}), got shape {V.shape}")
    if d == 2 and V.shape[1] == 3:
        if np.abs(V[:, 2]).max(initial=0) > 0:
            raise MeshError(f"{what}: the mesh has non-zero z but the cage is 2D")
        V = V[:, :2]
    if V.shape[1] != d:
        raise MeshError(f"{what}: the mesh is {V.shape[1]}D but the cage is {d}D")
    if not np.isfinite(V).all():
        raise MeshError(f"{what}: vertex coordinates contain NaN or infinity")
    F = np.asarray(F, dtype=np.int64)
    if F.ndim != 2 or F.shape[1] != 3 or len(F) == 0:
        raise MeshError(f"{what}: needs triangles (m, 3), got shape {F.shape}")
    if F.min() < 0 or F.max() >= len(V):
        raise MeshError(f"{what}: faces refer to missing vertices")
    return V, F


def _bar(total, desc, quiet):
    from tqdm.auto import tqdm

    return tqdm(total=total, desc=desc, disable=quiet, file=sys.stderr, dynamic_ncols=True, leave=False)


# --------------------------------------------------------------------------- ARAP (§5.4)
class ARAPFinetuner:
    """Set up once: mesh edges, containing simplices of the mesh vertices, deformed cage, rotations.

    Parameters
    ----------
    model : VBCModel (fine-tuned in place)
    mesh_V : (n, d) array, rest interior-mesh vertices (user units)
    mesh_F : (m, 3) int array, its triangles
    deformed_cage : (K, d) array, the deformed cage P' (user units, rest cage's vertex order)
    """

    def __init__(self, model: VBCModel, mesh_V, mesh_F, deformed_cage):
        cage = model.cage
        self.model = model
        self.V, self.F = _check_mesh(model, mesh_V, mesh_F)
        self.Vd = cage.with_vertices(deformed_cage)
        dev = model.device
        self.field = MeshField(model, self.V)
        self.ptr, self.nbr = mesh_edges(self.F, len(self.V))
        deg = np.diff(self.ptr)
        self.sources = torch.as_tensor(np.flatnonzero(deg > 0), device=dev)
        self.t_ptr = torch.as_tensor(self.ptr, device=dev)
        self.t_deg = torch.as_tensor(deg, device=dev)
        self.t_nbr = torch.as_tensor(self.nbr, device=dev)
        self.Pd = torch.as_tensor(cage.norm.to_unit(self.Vd), dtype=torch.float32, device=dev)
        self.Xn = self.field.Xn
        self.rot = torch.nn.Parameter(torch.as_tensor(self.best_fit_params(), dtype=torch.float32, device=dev))

    @torch.no_grad()
    def best_fit_params(self) -> np.ndarray:
        """Parameters of every vertex's best-fit rotation under the current field (n, 1 or 3)."""
        W = self.field.W_all()
        R = best_fit_rotations(self.Xn.double().cpu().numpy(), (W @ self.Pd).double().cpu().numpy(),
                               self.ptr, self.nbr)
        return rotation_params(R)

    @torch.no_grad()
    def refit_rotations(self) -> None:
        """Reset the rotation variables to the best-fit rotations (the local step of local-global
        ARAP); the network then descends on a loss whose rotations are not stale."""
        self.rot.copy_(torch.as_tensor(self.best_fit_params(), dtype=self.rot.dtype, device=self.rot.device))

    def sample(self, batch: int, gen: torch.Generator):
        """Uniform vertices with one uniform incident edge each: (i, j) index tensors."""
        dev = self.sources.device
        k = torch.randint(0, len(self.sources), (batch,), generator=gen).to(dev)
        i = self.sources[k]
        off = (torch.rand(batch, generator=gen).to(dev) * self.t_deg[i]).long().clamp_max(self.t_deg[i] - 1)
        return i, self.t_nbr[self.t_ptr[i] + off]

    def loss(self, i: torch.Tensor, j: torch.Tensor) -> torch.Tensor:
        """Monte Carlo ARAP estimate (eq. 19) on edges (i, j)."""
        b = len(i)
        phi = self.field.W(torch.cat([i, j])) @ self.Pd
        return arap_edge_energy(phi[:b], phi[b:], self.Xn[i], self.Xn[j], rotation_matrices(self.rot[i]))

    @torch.no_grad()
    def energy(self) -> float:
        """Exact ARAP energy (best-fit rotations, all vertices), as :func:`vbc.metrics.arap_energy`."""
        from ..metrics import arap_energy

        W = self.field.W_all().double().cpu().numpy()
        return arap_energy(self.model, self.Vd, self.V, self.F, W=W)


def finetune_arap(model: VBCModel, mesh_V, mesh_F, deformed_cage, steps: int | None = None,
                  batch: int | None = None, lr_rot: float | None = None, lr_net: float | None = None,
                  lr_decay: float | None = None, decay_every: int | None = None,
                  eval_every: int | None = None, seed: int = 0, quiet: bool = True, callback=None,
                  refit_every: int | None = None) -> tuple[VBCModel, FinetuneReport]:
    """Fine-tune ``model`` in place to minimize the ARAP energy of the deformation by one cage.

    Settings left at None come from :func:`vbc.training.presets.finetune_preset` of the preset the
    model was trained with (``model.meta['preset']``): the paper's for 'paper' models, measured
    ones for the default 'fast' field (bench/finetune_sweep.md).

    Parameters
    ----------
    model : VBCModel
        A fitted model (e.g. weighted TV); changed in place.
    mesh_V : (n, d) array
        Rest interior-mesh vertices in cage units (3D: a surface mesh; 2D: a triangle mesh).
    mesh_F : (m, 3) int array
        Its triangles; the edges give the ARAP neighbourhoods.
    deformed_cage : (K, d) array
        The deformed cage P' (same vertex count and order as the rest cage).
    steps : int
        Adam steps (paper 1200; fast preset 3600).
    batch : int
        Vertices sampled per step, one random incident edge each (eq. 19; 1024).
    lr_rot, lr_net : float
        Learning rates of the rotations (so(3) / angle) and of the network (paper 0.1 and 1e-3;
        fast preset 0.1 and 3e-2).
    lr_decay, decay_every : float, int
        Multiply both learning rates by ``lr_decay`` every ``decay_every`` steps (paper 0.8, 150;
        fast preset 0.8, 450).
    eval_every : int, optional
        Exact energy evaluation (and best-model bookkeeping) period; default ``decay_every``.
    refit_every : int
        Reset the rotations to their best fit every N steps (0: never, as the paper; fast 25).
    seed : int
    quiet : bool
        No progress bar.

    Returns
    -------
    (model, FinetuneReport) : the model holds the best state seen (never worse than the input on
    the exact energy); ``model.meta['finetune']`` records what it was tuned for.
    """
    given = {"steps": steps, "batch": batch, "lr_rot": lr_rot, "lr_net": lr_net, "lr_decay": lr_decay,
             "decay_every": decay_every, "refit_every": refit_every}
    base = finetune_preset(model.meta.get("preset", "fast") if model.meta.get("preset") in PRESETS else "fast")
    cfg = replace(base, **{k: v for k, v in given.items() if v is not None})
    steps, batch, lr_rot, lr_net = cfg.steps, cfg.batch, cfg.lr_rot, cfg.lr_net
    lr_decay, decay_every, refit_every = cfg.lr_decay, cfg.decay_every, cfg.refit_every
    if steps < 0 or batch < 1 or decay_every < 1 or refit_every < 0:
        raise VBCError("steps must be >= 0, batch and decay-every >= 1, refit-every >= 0")
    torch.set_flush_denormal(True)
    torch.manual_seed(seed)
    gen = torch.Generator(device="cpu").manual_seed(seed)
    t0 = time.perf_counter()
    ft = ARAPFinetuner(model, mesh_V, mesh_F, deformed_cage)
    e0 = ft.energy()
    opt = adam([{"params": list(model.parameters()), "lr": lr_net}, {"params": [ft.rot], "lr": lr_rot}], lr_net)
    sched = torch.optim.lr_scheduler.StepLR(opt, step_size=max(1, decay_every), gamma=lr_decay)
    eval_every = max(1, eval_every or decay_every)
    best, best_state, best_step = e0, copy.deepcopy(model.state_dict()), 0
    hist = [(0, e0)]
    bar = _bar(steps, "finetune arap", quiet)
    step, interrupted, ema = 0, False, None
    model.train()
    try:
        for step in range(1, steps + 1):
            i, j = ft.sample(batch, gen)
            loss = ft.loss(i, j)
            opt.zero_grad(set_to_none=True)
            loss.backward()
            opt.step()
            sched.step()
            if refit_every and step % refit_every == 0:
                ft.refit_rotations()
            lv = float(loss.detach())
            ema = lv if ema is None else 0.95 * ema + 0.05 * lv
            if step % eval_every == 0 or step == steps:
                e = ft.energy()
                hist.append((step, e))
                if e < best:
                    best, best_state, best_step = e, copy.deepcopy(model.state_dict()), step
                if callback:
                    callback(step, e)
                bar.set_postfix(arap=f"{e:.4g}")
            bar.update(1)
    except KeyboardInterrupt:
        interrupted = True
        print(f"\ninterrupted at step {step}: keeping the best model so far", file=sys.stderr)
    finally:
        bar.close()
    model.load_state_dict(best_state)
    model.eval()
    rep = FinetuneReport("arap", e0, best, step, time.perf_counter() - t0, interrupted, hist,
                         extra={"best_step": best_step, **cfg.as_dict(), "seed": seed})
    model.meta.setdefault("finetune_history", []).append("arap")
    model.meta["finetune"] = {"energy": "arap", "mesh_vertices": int(len(ft.V)), "mesh_faces": int(len(ft.F)),
                              "deformed_cage": np.round(ft.Vd, 9).tolist(), **rep.as_dict()}
    return model, rep


# --------------------------------------------------------------------------- inverse (§5.5)
def _similarity(X: np.ndarray, Y: np.ndarray):
    """Umeyama: s, R, t minimizing |s R X + t - Y|^2 (rows are points)."""
    mx, my = X.mean(0), Y.mean(0)
    A, B = X - mx, Y - my
    U, S, Vt = np.linalg.svd(B.T @ A / len(X))
    D = np.eye(X.shape[1])
    if np.linalg.det(U) * np.linalg.det(Vt) < 0:
        D[-1, -1] = -1
    R = U @ D @ Vt
    s = float(np.trace(np.diag(S) @ D) / max((A ** 2).sum() / len(X), 1e-300))
    return s, R, my - s * R @ mx


class InverseProblem:
    """Set up once for eq. 20: surface samples, their containing simplices, the vertex Laplacian.

    All quantities in the rest cage's unit frame. ``phi`` evaluations use :class:`MeshField` for
    the samples and for the mesh vertices (the Laplacian needs phi at vertices).
    """

    def __init__(self, model: VBCModel, mesh_V, mesh_F, target_V, n_samples: int = 20000,
                 lam: float = LAMBDA, seed: int = 0):
        cage = model.cage
        self.model = model
        self.V, self.F = _check_mesh(model, mesh_V, mesh_F)
        T = np.asarray(target_V, dtype=np.float64)
        if T.ndim != 2 or len(T) != len(self.V):
            raise MeshError(f"target has {len(T) if T.ndim == 2 else T.shape} vertices but the mesh has "
                            f"{len(self.V)}; the target must be the same mesh deformed (same vertex order)")
        T, _ = _check_mesh(model, T, self.F, "target")
        dev = model.device
        self.lam = lam
        self.X, self.T = cage.norm.to_unit(self.V), cage.norm.to_unit(T)
        self.area = surface_area(self.X, self.F)
        rng = np.random.default_rng(seed)
        face, bary = sample_surface(self.X, self.F, n_samples, rng)
        S = np.einsum("nk,nkd->nd", bary, self.X[self.F[face]])
        self.samples = MeshField(model, cage.norm.from_unit(S), drop_outside=True)
        keep = self.samples.keep
        self.n_dropped = int(n_samples - len(keep))
        face, bary = face[keep], bary[keep]
        self.verts = MeshField(model, self.V)
        self.L = vertex_laplacian(self.X, self.F)
        f32 = dict(dtype=torch.float32, device=dev)
        self.s_face = torch.as_tensor(self.F[face], device=dev)            # (N, 3) corner vertices
        self.s_bary = torch.as_tensor(bary, **f32)                           # (N, 3)
        self.s_target = torch.as_tensor(np.einsum("nk,nkd->nd", bary, self.T[self.F[face]]), **f32)
        lapT = np.linalg.norm(self.L @ self.T, axis=1)
        self.lapT_v = torch.as_tensor(lapT, **f32)                           # |Lap x'| at vertices
        self.s_lapT = (self.s_bary * self.lapT_v[self.s_face]).sum(1)
        self.Tv = torch.as_tensor(self.T, **f32)
        self.Xv = torch.as_tensor(self.X, **f32)
        self.Pn = torch.as_tensor(cage.Vn, **f32)
        self.fix_field()

    # ---- field fixed: precomputed coordinates, full-batch energy (global and cage-only stages)
    @torch.no_grad()
    def fix_field(self) -> None:
        """Cache W at all samples and vertices (and L W) for the current network."""
        self.Ws = self.samples.W_all()
        self.Wv = self.verts.W_all()
        self.LWv = torch.as_tensor(self.L @ self.Wv.double().cpu().numpy(), dtype=torch.float32,
                                   device=self.Wv.device)

    def energy_fixed(self, P: torch.Tensor) -> torch.Tensor:
        """Eq. 20 on all samples with the cached coordinates, for unit-frame cage P (K, d)."""
        lap_v = (self.LWv @ P).norm(dim=1)
        lap_s = (self.s_bary * lap_v[self.s_face]).sum(1)
        return inverse_deformation_energy(self.Ws @ P, self.s_target, lap_s, self.s_lapT, self.area, self.lam)

    @torch.no_grad()
    def vertex_error(self, P: torch.Tensor, W: torch.Tensor | None = None) -> float:
        """Mean |phi(v_k) - v'_k| over mesh vertices (unit frame)."""
        W = self.Wv if W is None else W
        return float((W @ P - self.Tv).norm(dim=1).mean())

    # ---- field free: batches (joint stage)
    def energy_batch(self, P: torch.Tensor, batch: int, lap_batch: int, gen: torch.Generator) -> torch.Tensor:
        dev = P.device
        N = len(self.samples)
        si = torch.randint(0, N, (batch,), generator=gen).to(dev)
        phi = self.samples.W(si) @ P
        lap_s = lapT = None
        if self.lam and lap_batch > 0:
            li = si[:lap_batch]
            C = self.s_face[li]                                              # (m, 3)
            Cu, Cinv = torch.unique(C.reshape(-1), return_inverse=True)
            Lc = self.L[Cu.cpu().numpy()]
            U = np.union1d(Lc.indices, Cu.cpu().numpy())
            Lsub = Lc[:, U].toarray() if len(U) else np.zeros((len(Cu), 0))
            Ut = torch.as_tensor(U, device=dev)
            lap_c = (torch.as_tensor(Lsub, dtype=torch.float32, device=dev) @ (self.verts.W(Ut) @ P)).norm(dim=1)
            lap_s = (self.s_bary[li] * lap_c[Cinv.view(-1, 3)]).sum(1)
            lapT = self.s_lapT[li]
        return inverse_deformation_energy(phi, self.s_target[si], lap_s, lapT, self.area, self.lam)


def invert_deformation(model: VBCModel, mesh_V, mesh_F, target_V, cage_only: bool = False,
                       steps: int = 2400, global_steps: int = 300, cage_steps: int = 1000,
                       batch: int = 2048, lap_batch: int = 64, lr_global: float = 1e-2,
                       lr_cage: float = 1e-3, lr_net: float = 1e-2, lr_decay: float = 0.8,
                       decay_every: int | None = None, lam: float = LAMBDA, n_samples: int = 20000,
                       eval_every: int | None = None, seed: int = 0, quiet: bool = True
                       ) -> tuple[VBCModel, np.ndarray, FinetuneReport]:
    """Find a deformed cage (and coordinates) reproducing a deformed mesh (paper §5.5, eq. 20).

    Stages (unit frame of the rest cage):

    1. global similarity (rotation, scale, translation) of the rest cage, field fixed: closed-form
       (Umeyama on the mesh vertices) start, then Adam on eq. 20 (``global_steps``);
    2. per-vertex cage offsets, field fixed (the ``cage_only`` result): least-squares start
       (ridge-regularized fit of phi(v_k) to v'_k), then Adam on eq. 20 (``cage_steps``; cheap: the
       coordinates at the samples are cached);
    3. unless ``cage_only``: cage offsets jointly with the network, stochastic batches of surface
       samples (``steps``), starting from stage 2, so the joint result is never worse than the
       cage-only one on eq. 20.

    Parameters
    ----------
    model : VBCModel, changed in place by stage 3.
    mesh_V : (n, d) array, rest mesh vertices (user units, inside the cage).
    mesh_F : (m, 3) int array, triangles.
    target_V : (n, d) array, the deformed mesh's vertices in the same order (user units).
    batch, lap_batch : data-term samples per step; of those, how many also carry the Laplacian
        term (each needs phi at its triangle's corners and their 1-rings).
    lr_global, lr_cage, lr_net : Adam learning rates of the similarity parameters, of the cage
        offsets (unit frame) and of the network. The joint stage's defaults (2,400 steps, network
        lr 1e-2) replace 600 steps at 1e-3, which stopped far from convergence on the armadillo
        (bench/bench_arap.md).
    lr_decay, decay_every : step decay of every learning rate (default every steps / 8).
    lam : weight of the Laplacian term (paper 1e-4).
    n_samples : surface samples drawn once (area-uniform).

    Returns
    -------
    (model, deformed_cage (K, d) user units, FinetuneReport): ``energy_before`` / ``energy_after``
    are eq. 20 on all samples; ``extra`` has the mean vertex error (user units and relative to the
    mesh's bounding-box diagonal) after each stage.
    """
    if min(steps, global_steps, cage_steps) < 0 or batch < 1 or lap_batch < 0:
        raise VBCError("step counts must be >= 0 and batch >= 1")
    torch.set_flush_denormal(True)
    torch.manual_seed(seed)
    gen = torch.Generator(device="cpu").manual_seed(seed)
    t0 = time.perf_counter()
    cage = model.cage
    model.eval()
    ip = InverseProblem(model, mesh_V, mesh_F, target_V, n_samples=n_samples, lam=lam, seed=seed)
    dev = ip.Pn.device
    scale = 1.0 / cage.norm.scale  # unit frame -> user units
    diag = float(np.linalg.norm(np.ptp(ip.V, axis=0)))
    stages = {}

    def record(name, P, W=None):
        e = ip.vertex_error(P, W)
        stages[name] = {"vertex_error": e * scale, "vertex_error_rel": e * scale / diag}

    record("rest", ip.Pn)
    e_rest = float(ip.energy_fixed(ip.Pn))
    bar = _bar(global_steps + cage_steps + (0 if cage_only else steps), "invert", quiet)

    def adam_fixed(params, lr, n, make_P):
        opt = adam(params, lr)
        sched = torch.optim.lr_scheduler.StepLR(opt, step_size=max(1, decay_every or n // 8), gamma=lr_decay)
        with torch.no_grad():
            bestP, beste = make_P().detach().clone(), float(ip.energy_fixed(make_P()))
        for _ in range(n):
            P = make_P()
            loss = ip.energy_fixed(P)
            opt.zero_grad(set_to_none=True)
            loss.backward()
            opt.step()
            sched.step()
            lv = float(loss.detach())
            if lv < beste:
                beste, bestP = lv, P.detach().clone()
            bar.update(1)
        with torch.no_grad():
            P = make_P()
            e = float(ip.energy_fixed(P))
        return (P.detach().clone(), e) if e < beste else (bestP, beste)

    interrupted = False
    try:
        # stage 1: similarity
        s, R, t = _similarity(ip.X, ip.T)
        mu = torch.as_tensor(ip.X.mean(0), dtype=torch.float32, device=dev)
        r = torch.nn.Parameter(torch.as_tensor(rotation_params(R[None])[0], dtype=torch.float32, device=dev))
        ls = torch.nn.Parameter(torch.tensor(math.log(max(s, 1e-12)), dtype=torch.float32, device=dev))
        tt = torch.nn.Parameter(torch.as_tensor(ip.T.mean(0) - ip.X.mean(0), dtype=torch.float32, device=dev))

        def sim_P():
            Rm = rotation_matrices(r.view(1, -1))[0]
            return torch.exp(ls) * (ip.Pn - mu) @ Rm.T + mu + tt

        P_sim, e_sim = adam_fixed([r, ls, tt], lr_global, global_steps, sim_P)
        record("global", P_sim)
        # stage 2: cage offsets, field fixed
        Wv = ip.Wv.double().cpu().numpy()
        res = ip.T - Wv @ P_sim.double().cpu().numpy()
        ridge = 1e-6 * float((Wv ** 2).sum()) / Wv.shape[1]
        D0 = np.linalg.solve(Wv.T @ Wv + ridge * np.eye(Wv.shape[1]), Wv.T @ res)
        D = torch.nn.Parameter(torch.as_tensor(D0, dtype=torch.float32, device=dev))
        P_cage, e_cage = adam_fixed([D], lr_cage, cage_steps, lambda: P_sim + D)
        record("cage", P_cage)
        P_best, e_best = P_cage, e_cage
        hist = [("global", e_sim), ("cage", e_cage)]
        # stage 3: joint
        if not cage_only and steps > 0:
            D = torch.nn.Parameter((P_cage - P_sim).clone())
            opt = adam([{"params": list(model.parameters()), "lr": lr_net},
                        {"params": [D], "lr": lr_cage}], lr_net)
            sched = torch.optim.lr_scheduler.StepLR(opt, step_size=max(1, decay_every or steps // 8),
                                                    gamma=lr_decay)
            ev = max(1, eval_every or max(10, steps // 8))
            best_state = copy.deepcopy(model.state_dict())
            model.train()
            try:
                for step in range(1, steps + 1):
                    loss = ip.energy_batch(P_sim + D, batch, lap_batch, gen)
                    opt.zero_grad(set_to_none=True)
                    loss.backward()
                    opt.step()
                    sched.step()
                    bar.update(1)
                    if step % ev == 0 or step == steps:
                        ip.fix_field()
                        P = (P_sim + D).detach().clone()
                        e = float(ip.energy_fixed(P))
                        hist.append((step, e))
                        bar.set_postfix(energy=f"{e:.4g}")
                        if e < e_best:
                            e_best, P_best, best_state = e, P, copy.deepcopy(model.state_dict())
            finally:
                model.load_state_dict(best_state)
                model.eval()
                ip.fix_field()
            record("joint", P_best)
    except KeyboardInterrupt:
        interrupted = True
        print("\ninterrupted: keeping the best result so far", file=sys.stderr)
        if "P_best" not in locals():
            P_best = locals().get("P_sim", ip.Pn)
            e_best = float(ip.energy_fixed(P_best))
            hist = []
    finally:
        bar.close()
    Vd = cage.norm.from_unit(P_best.double().cpu().numpy())
    final = stages.get("joint", stages.get("cage", stages.get("global", stages["rest"])))
    extra = {"mode": "cage-only" if cage_only else "joint", "stages": stages,
             "vertex_error": final["vertex_error"], "vertex_error_rel": final["vertex_error_rel"],
             "surface_samples": len(ip.samples), "samples_dropped": ip.n_dropped, "lambda": lam,
             "steps_global": global_steps, "steps_cage": cage_steps, "steps_joint": 0 if cage_only else steps,
             "batch": batch, "lap_batch": lap_batch, "lr_cage": lr_cage, "lr_net": lr_net, "seed": seed}
    rep = FinetuneReport("inverse", e_rest, e_best, (0 if cage_only else steps) + global_steps + cage_steps,
                         time.perf_counter() - t0, interrupted, hist, extra=extra)
    if not cage_only:
        model.meta.setdefault("finetune_history", []).append("inverse")
        model.meta["finetune"] = {"energy": "inverse", "mesh_vertices": int(len(ip.V)),
                                  "deformed_cage": np.round(Vd, 9).tolist(), **rep.as_dict()}
    return model, Vd, rep
