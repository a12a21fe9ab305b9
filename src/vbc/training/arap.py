"""ARAP fine-tuning of a VBC model (paper §5.4, §7.4).

The ARAP energy of the deformation a deformed cage induces on an interior mesh (surface ARAP in
3D, ARAP of the triangle mesh in 2D), per-vertex rotations as variables initialized to the best-fit
rotations, optimized jointly with the network by :class:`~vbc.training.optim.AdamLoop`. The model
kept is the checkpoint with the lowest exact ARAP energy (all vertices, best-fit rotations, as
:func:`vbc.metrics.arap_energy`); the start is a checkpoint, so it is never worse than the input.
Works in the rest cage's unit frame; coordinates stay valid by construction (only p(x) changes).
"""
from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np
import torch

from ..energies.arap import (arap_edge_energy, best_fit_rotations, mesh_arap_energy, mesh_edges,
                             rotation_matrices, rotation_params)
from ..errors import VBCError
from ..field.model import VBCModel
from ..field.torch_state import with_torch_defaults
from .config import ArapConfig, check_seed
from .mesh_field import MeshField, check_mesh
from .optim import AdamLoop, flush_denormal
from .presets import preset_of_model

__all__ = ["ArapConfig", "ArapReport", "ARAPFinetuner", "finetune_arap"]


@dataclass
class ArapReport:
    """What an ARAP fine-tuning did. Energies are exact (all mesh vertices), unit frame."""

    energy_before: float
    """ARAP energy of the input model."""
    energy_after: float
    """ARAP energy of the model kept (the best checkpoint)."""
    steps_done: int
    """Adam steps taken (fewer than asked after Ctrl-C)."""
    best_step: int
    """Step of the model kept (0: the input was not improved on)."""
    stopped_by: str
    """'steps' or 'interrupt' (Ctrl-C)."""
    seconds: float
    settings: ArapConfig
    seed: int
    history: list = field(default_factory=list)
    """(step, exact energy) at every checkpoint."""

    @property
    def interrupted(self) -> bool:
        return self.stopped_by == "interrupt"

    def as_dict(self) -> dict:
        return {"energy": "arap", "energy_before": self.energy_before, "energy_after": self.energy_after,
                "steps_done": self.steps_done, "best_step": self.best_step, "stopped_by": self.stopped_by,
                "seconds": self.seconds, **self.settings.as_dict(), "seed": self.seed}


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
        self.V, self.F = check_mesh(model, mesh_V, mesh_F)
        self.Vd = cage.with_vertices(deformed_cage)
        if np.ptp(self.Vd, axis=0).max() <= 1e-9 * np.ptp(cage.V, axis=0).max():
            raise VBCError("the deformed cage has no extent (every vertex at one point): there is no shape to "
                           "keep as rigid as possible; give a pose of the cage")
        dev = model.device
        self.field = MeshField(model, self.V)
        self.ptr, self.nbr = mesh_edges(self.F, len(self.V))
        deg = np.diff(self.ptr)
        self.sources = torch.as_tensor(np.flatnonzero(deg > 0), device=dev)
        self.t_ptr = torch.as_tensor(self.ptr, device=dev)
        self.t_deg = torch.as_tensor(deg, device=dev)
        self.t_nbr = torch.as_tensor(self.nbr, device=dev)
        self.Pd64 = cage.norm.to_unit(self.Vd)                                   # (K, d) float64
        self.Pd = torch.as_tensor(self.Pd64, dtype=torch.float32, device=dev)
        self.Xn = self.field.Xn
        self.X64 = cage.norm.to_unit(self.V)                                     # (n, d) float64
        self.rot = torch.nn.Parameter(torch.as_tensor(self.best_fit_params(), dtype=torch.float32, device=dev))

    @torch.no_grad()
    def _deformed(self) -> tuple[np.ndarray, np.ndarray]:
        """(rest X (n, d), deformed phi(X) (n, d)) in float64, unit frame, under the current field."""
        W = self.field.W_all().double().cpu().numpy()
        return self.X64, W @ self.Pd64

    def best_fit_params(self) -> np.ndarray:
        """Parameters of every vertex's best-fit rotation under the current field (n, 1 or 3)."""
        return rotation_params(best_fit_rotations(*self._deformed(), self.ptr, self.nbr))

    @torch.no_grad()
    def refit_rotations(self) -> None:
        """Reset the rotation variables to the best-fit rotations (the local step of local-global
        ARAP); the network then descends on a loss whose rotations are not stale."""
        self.rot.copy_(torch.as_tensor(self.best_fit_params(), dtype=self.rot.dtype, device=self.rot.device))

    def sample(self, batch: int, gen: torch.Generator):
        """Uniform vertices with one uniform incident edge each: (i, j) index tensors (batch,)."""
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

    def energy(self) -> float:
        """Exact ARAP energy (best-fit rotations, all vertices), as :func:`vbc.metrics.arap_energy`."""
        return mesh_arap_energy(*self._deformed(), self.ptr, self.nbr)


@with_torch_defaults
def finetune_arap(model: VBCModel, mesh_V, mesh_F, deformed_cage, config: ArapConfig | None = None,
                  seed: int = 0, quiet: bool = True, callback=None, **overrides) -> tuple[VBCModel, ArapReport]:
    """Fine-tune ``model`` in place to minimize the ARAP energy of the deformation by one cage.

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
    config : ArapConfig, optional
        Default: the ``arap`` settings of the preset the model was fit with
        (``model.meta['preset']``; :data:`vbc.training.presets.PRESETS`).
    seed : int
    quiet : bool
        No progress bar.
    callback : (step, loss) -> None, optional
        Called after every step (may raise KeyboardInterrupt: the best checkpoint is kept).
    **overrides
        Fields of :class:`ArapConfig` to change (None values are ignored), e.g. ``steps=20``.

    Returns
    -------
    (model, ArapReport) : the model holds the best checkpoint's state;
    ``model.meta['finetune']`` records what it was tuned for.
    """
    if not isinstance(model, VBCModel):
        raise VBCError(f"finetune_arap fine-tunes a VBC model (vbc.fit or vbc.load_model), got {type(model).__name__}")
    cfg = (config or preset_of_model(model.meta).arap).with_overrides(**overrides)
    check_seed(seed)
    with flush_denormal():
        gen = torch.Generator(device="cpu").manual_seed(seed)
        ft = ARAPFinetuner(model, mesh_V, mesh_F, deformed_cage)
        model.train()
        loop = AdamLoop([{"params": list(model.parameters()), "lr": cfg.lr_net}, {"params": [ft.rot], "lr": cfg.lr_rot}],
                        cfg.lr_net, cfg.steps, ft.energy, cfg.eval_every or cfg.decay_every, lr_decay=cfg.lr_decay,
                        decay_every=cfg.decay_every, desc="finetune arap", quiet=quiet, callback=callback,
                        hint="lr_net or lr_rot (--lr, --lr-rot)",
                        after_step=(lambda s: ft.refit_rotations() if s % cfg.refit_every == 0 else None)
                        if cfg.refit_every else None)
        r = loop.run(lambda step: ft.loss(*ft.sample(cfg.batch, gen)))
        model.eval()
    rep = ArapReport(energy_before=r.history[0][1] if r.history else float("nan"), energy_after=r.best_loss,
                     steps_done=r.steps_done, best_step=r.best_step, stopped_by=r.stopped_by, seconds=r.seconds,
                     settings=cfg, seed=seed, history=r.history)
    model.meta.setdefault("finetune_history", []).append("arap")
    model.meta["finetune"] = {"mesh_vertices": int(len(ft.V)), "mesh_faces": int(len(ft.F)),
                              "deformed_cage": np.round(ft.Vd, 9).tolist(), **rep.as_dict()}
    return model, rep
