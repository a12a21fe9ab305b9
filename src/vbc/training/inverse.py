"""Inverse deformation (paper §5.5, eq. 20, §7.4): find a deformed cage (and, jointly, the
coordinates) whose deformation of a rest mesh best matches a deformed copy of it.

Three stages, each an :class:`~vbc.training.optim.AdamLoop` whose kept state is its checkpoint with
the lowest eq. 20 on all surface samples (the stage's start is a checkpoint): a global similarity
and per-vertex cage offsets with the field fixed (exact energy after every step), then the offsets
jointly with the network. Works in the rest cage's unit frame; coordinates stay valid by
construction (only p(x) changes).
"""
from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np
import torch

from ..energies.arap import rotation_matrices, rotation_params
from ..energies.inverse import (LAMBDA, inverse_deformation_energy, sample_surface, surface_area,
                                vertex_laplacian)
from ..errors import MeshError, VBCError
from ..field.model import VBCModel
from ..field.torch_state import with_torch_defaults
from .config import InverseConfig, check_seed
from .mesh_field import MeshField, check_mesh
from .optim import AdamLoop, LoopReport, flush_denormal

__all__ = ["InverseConfig", "InverseReport", "InverseProblem", "invert_deformation"]


@dataclass
class InverseReport:
    """What an inverse deformation did. Energies are eq. 20 on all surface samples (unit frame)."""

    mode: str
    """'cage-only' or 'joint'."""
    energy_before: float
    """Eq. 20 of the rest cage."""
    energy_after: float
    """Eq. 20 of the result kept (the last stage's best checkpoint)."""
    vertex_error: float
    """Mean |phi(v_k) - v'_k| over mesh vertices of the result, user units."""
    vertex_error_rel: float
    """The same relative to the mesh's bounding-box diagonal."""
    stages: dict
    """Per stage run ('rest', 'global', 'cage', 'joint'): vertex_error, vertex_error_rel, energy,
    steps_done, best_step."""
    steps_done: int
    """Adam steps taken over all stages (fewer than asked after Ctrl-C)."""
    best_step: int
    """Step, in the last stage run, of the result kept."""
    stopped_by: str
    """'steps' or 'interrupt' (Ctrl-C: the stages after the interrupted one are skipped)."""
    seconds: float
    settings: InverseConfig
    seed: int
    surface_samples: int
    samples_dropped: int
    """Surface samples outside every virtual simplex (dropped)."""
    history: list = field(default_factory=list)
    """(stage, step, energy) at every checkpoint."""

    @property
    def interrupted(self) -> bool:
        return self.stopped_by == "interrupt"

    def as_dict(self) -> dict:
        return {"energy": "inverse", "mode": self.mode, "energy_before": self.energy_before,
                "energy_after": self.energy_after, "vertex_error": self.vertex_error,
                "vertex_error_rel": self.vertex_error_rel, "stages": self.stages, "steps_done": self.steps_done,
                "best_step": self.best_step, "stopped_by": self.stopped_by, "seconds": self.seconds,
                "surface_samples": self.surface_samples, "samples_dropped": self.samples_dropped,
                **self.settings.as_dict(), "seed": self.seed}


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
        self.V, self.F = check_mesh(model, mesh_V, mesh_F)
        T = np.asarray(target_V, dtype=np.float64)
        if T.ndim != 2 or len(T) != len(self.V):
            raise MeshError(f"target has {len(T) if T.ndim == 2 else T.shape} vertices but the mesh has "
                            f"{len(self.V)}; the target must be the same mesh deformed (same vertex order)")
        T, _ = check_mesh(model, T, self.F, "target")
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


@with_torch_defaults
def invert_deformation(model: VBCModel, mesh_V, mesh_F, target_V, cage_only: bool = False,
                       config: InverseConfig | None = None, seed: int = 0, quiet: bool = True, callback=None,
                       **overrides) -> tuple[VBCModel, np.ndarray, InverseReport]:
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
    cage_only : bool
        Stop after stage 2 (the model is not changed).
    config : InverseConfig, optional (default ``InverseConfig()``).
    seed : int
    quiet : bool
        No progress bar.
    callback : (step, loss) -> None, optional
        Called after every step of every stage (may raise KeyboardInterrupt).
    **overrides
        Fields of :class:`InverseConfig` to change (None values are ignored), e.g. ``steps=10``.

    Returns
    -------
    (model, deformed_cage (K, d) user units, InverseReport)
    """
    if not isinstance(model, VBCModel):
        raise VBCError(f"invert_deformation needs a VBC model (vbc.fit or vbc.load_model), got {type(model).__name__}")
    cfg = (config or InverseConfig()).with_overrides(**overrides)
    check_seed(seed)
    with flush_denormal():
        return _invert(model, mesh_V, mesh_F, target_V, cage_only, cfg, seed, quiet, callback)


def _invert(model, mesh_V, mesh_F, target_V, cage_only, cfg: InverseConfig, seed, quiet, callback):
    gen = torch.Generator(device="cpu").manual_seed(seed)
    cage = model.cage
    model.eval()
    ip = InverseProblem(model, mesh_V, mesh_F, target_V, n_samples=cfg.n_samples, lam=cfg.lam, seed=seed)
    dev = ip.Pn.device
    scale = 1.0 / cage.norm.scale  # unit frame -> user units
    diag = float(np.linalg.norm(np.ptp(ip.V, axis=0)))
    stages, history = {}, []

    def record(name: str, P: torch.Tensor, energy: float, r: LoopReport | None = None) -> None:
        e = ip.vertex_error(P)
        stages[name] = {"vertex_error": e * scale, "vertex_error_rel": e * scale / diag, "energy": energy,
                        "steps_done": r.steps_done if r else 0, "best_step": r.best_step if r else 0}
        if r is not None:
            history.extend((name, s, v) for s, v in r.history)

    def stage(name, params, lr, steps, loss, evaluate, eval_every) -> LoopReport:
        loop = AdamLoop(params, lr, steps, evaluate, eval_every, hint="lam (--lambda) or the rates", lr_decay=cfg.lr_decay,
                        decay_every=cfg.decay_every or steps // 8, desc=f"invert: {name}", quiet=quiet,
                        callback=callback)
        return loop.run(loss)

    def fixed_field(make_P):
        """(loss, evaluate) of a field-fixed stage: eq. 20 on all samples, cached coordinates."""
        return (lambda step: ip.energy_fixed(make_P())), (lambda: ip.energy_fixed(make_P()))

    e_rest = float(ip.energy_fixed(ip.Pn))
    record("rest", ip.Pn, e_rest)
    # stage 1: similarity
    s, R, t = _similarity(ip.X, ip.T)
    mu = torch.as_tensor(ip.X.mean(0), dtype=torch.float32, device=dev)
    r = torch.nn.Parameter(torch.as_tensor(rotation_params(R[None])[0], dtype=torch.float32, device=dev))
    ls = torch.nn.Parameter(torch.tensor(math.log(max(s, 1e-12)), dtype=torch.float32, device=dev))
    tt = torch.nn.Parameter(torch.as_tensor(ip.T.mean(0) - ip.X.mean(0), dtype=torch.float32, device=dev))

    def sim_P():
        Rm = rotation_matrices(r.view(1, -1))[0]
        return torch.exp(ls) * (ip.Pn - mu) @ Rm.T + mu + tt

    rep = stage("global", [r, ls, tt], cfg.lr_global, cfg.global_steps, *fixed_field(sim_P), 1)
    with torch.no_grad():
        P_sim = sim_P()
    P_best, reps = P_sim, [rep]
    record("global", P_sim, rep.best_loss, rep)
    if not rep.interrupted:
        # stage 2: cage offsets, field fixed
        Wv = ip.Wv.double().cpu().numpy()
        res = ip.T - Wv @ P_sim.double().cpu().numpy()
        ridge = 1e-6 * float((Wv ** 2).sum()) / Wv.shape[1]
        D0 = np.linalg.solve(Wv.T @ Wv + ridge * np.eye(Wv.shape[1]), Wv.T @ res)
        D = torch.nn.Parameter(torch.as_tensor(D0, dtype=torch.float32, device=dev))
        rep = stage("cage", [D], cfg.lr_cage, cfg.cage_steps, *fixed_field(lambda: P_sim + D), 1)
        P_best = (P_sim + D).detach()
        reps.append(rep)
        record("cage", P_best, rep.best_loss, rep)
    if not rep.interrupted and not cage_only and cfg.steps > 0:
        # stage 3: joint
        D = torch.nn.Parameter(P_best - P_sim)

        def joint_energy() -> float:
            ip.fix_field()
            return float(ip.energy_fixed(P_sim + D))

        model.train()
        rep = stage("joint", [{"params": list(model.parameters()), "lr": cfg.lr_net}, {"params": [D], "lr": cfg.lr_cage}],
                    cfg.lr_net, cfg.steps, lambda step: ip.energy_batch(P_sim + D, cfg.batch, cfg.lap_batch, gen),
                    joint_energy, cfg.eval_every or max(10, cfg.steps // 8))
        model.eval()
        ip.fix_field()  # the kept network's coordinates
        P_best = (P_sim + D).detach()
        reps.append(rep)
        record("joint", P_best, rep.best_loss, rep)
    Vd = cage.norm.from_unit(P_best.double().cpu().numpy())
    final = stages[list(stages)[-1]]
    report = InverseReport(
        mode="cage-only" if cage_only else "joint", energy_before=e_rest, energy_after=rep.best_loss,
        vertex_error=final["vertex_error"], vertex_error_rel=final["vertex_error_rel"], stages=stages,
        steps_done=sum(x.steps_done for x in reps), best_step=rep.best_step, stopped_by=rep.stopped_by,
        seconds=sum(x.seconds for x in reps), settings=cfg, seed=seed, surface_samples=len(ip.samples),
        samples_dropped=ip.n_dropped, history=history)
    if not cage_only:
        model.meta.setdefault("finetune_history", []).append("inverse")
        model.meta["finetune"] = {"mesh_vertices": int(len(ip.V)), "deformed_cage": np.round(Vd, 9).tolist(),
                                  **report.as_dict()}
    return model, Vd, report
