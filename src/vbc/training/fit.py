"""Fitting a VBC model: sample the interior, estimate the energy, Adam (paper Table 1)."""
from __future__ import annotations

import copy
import math
import sys
import time
from dataclasses import dataclass, field, replace

import numpy as np
import torch

from ..energies.smoothness import ENERGIES, fd_gradient, smoothness_energy
from ..errors import VBCError
from ..field.config import FieldConfig
from ..field.model import VBCModel
from ..geometry.cage import Cage
from ..geometry.sampling import sample_inside
from ..simplices.virtual import VirtualSimplices, build_virtual_simplices
from .optim import adam
from .presets import PRESETS, TrainConfig, preset


@dataclass
class FitReport:
    energy: str
    steps_done: int
    seconds: float
    final_loss: float
    best_loss: float
    interrupted: bool
    history: list = field(default_factory=list)


class SamplePool:
    """Interior samples at least r from the boundary, drawn once, batched each step.

    ``near`` marks the samples closer than that to the boundary (unit frame): only their finite-
    difference stencils can leave the cage, so only they may need the centre value."""

    def __init__(self, cage: Cage, r: float, n: int, seed: int, device, near: float = 0.0):
        rng = np.random.default_rng(seed)
        X, bdist = sample_inside(cage, n, rng, min_boundary_dist=r, return_boundary_dist=True)
        self.X = torch.as_tensor(X, dtype=torch.float32, device=device)
        self.near = torch.as_tensor(bdist < near, device=device)
        self.g = torch.Generator(device="cpu").manual_seed(seed)

    def batch(self, b: int) -> tuple[torch.Tensor, torch.Tensor]:
        """(x (b, d), near (b,) bool)."""
        i = torch.randint(0, len(self.X), (b,), generator=self.g).to(self.X.device)
        return self.X[i], self.near[i]


def energy_of(model: VBCModel, energy: str, x: torch.Tensor, tc: TrainConfig, fd: str | None = None,
              generator=None, near: torch.Tensor | None = None) -> torch.Tensor:
    """Mollified finite-difference estimate of ``energy`` at samples x (unit frame); ``near``
    (n,) bool marks samples whose centre is evaluated with the stencil (see fd_gradient)."""
    V = torch.as_tensor(model.cage.Vn, dtype=torch.float32, device=x.device)

    def ev(p):
        return model.coords_mollified(p, tc.r, tc.delta)

    g = fd_gradient(ev, x, tc.h, fd or tc.fd, generator, centre=near)
    return smoothness_energy(energy, g, x, V)


@torch.no_grad()
def measure_energy(model: VBCModel, energy: str, tc: TrainConfig, n: int = 20000, seed: int = 12345,
                   batch: int = 5000) -> float:
    """The energy measured the same way for every model: fixed samples, axis-aligned central
    differences, mollified; the integral over the cage in unit-frame volume."""
    pool = SamplePool(model.cage, tc.r, n, seed, model.device)
    vals = [energy_of(model, energy, pool.X[s:s + batch], tc, fd="axes").item() * len(pool.X[s:s + batch])
            for s in range(0, n, batch)]
    vol = abs(model.cage.volume()) * model.cage.norm.scale ** model.cage.dim
    return float(sum(vals) / n * vol)


def train(model: VBCModel, energy: str, tc: TrainConfig, seed: int = 0, quiet: bool = True,
          pool_size: int | None = None, callback=None) -> FitReport:
    """Optimize ``model`` in place; Ctrl-C stops and keeps the best model seen so far."""
    if energy not in ENERGIES:
        raise VBCError(f"unknown energy {energy!r}; use one of {', '.join(ENERGIES)}")
    dev = model.device
    torch.set_flush_denormal(True)  # Adam on rarely hit hash entries slows ~10x otherwise
    torch.manual_seed(seed)
    # a stencil point can leave the cage only if its sample lies within h of the boundary
    pool = SamplePool(model.cage, tc.r, pool_size or max(20 * tc.batch, 100_000), seed, dev,
                      near=tc.h * (1 + 1e-6))
    opt = adam(model.parameters(), tc.lr)
    sched = torch.optim.lr_scheduler.StepLR(opt, step_size=tc.lr_decay_every, gamma=tc.lr_decay)
    gen = torch.Generator(device="cpu").manual_seed(seed + 1)
    from tqdm.auto import tqdm

    bar = tqdm(total=tc.steps, desc=f"fit {energy}", disable=quiet, file=sys.stderr, dynamic_ncols=True)
    best, best_state, ema = math.inf, None, None
    hist = []
    t0 = time.perf_counter()
    interrupted = False
    step = 0
    try:
        for step in range(1, tc.steps + 1):
            x, near = pool.batch(tc.batch)
            loss = energy_of(model, energy, x, tc, generator=gen, near=near)
            opt.zero_grad(set_to_none=True)
            loss.backward()
            opt.step()
            sched.step()
            lv = float(loss.detach())
            ema = lv if ema is None else 0.95 * ema + 0.05 * lv
            if step % 50 == 0 or step == tc.steps:
                hist.append((step, ema))
                if ema < best:
                    best, best_state = ema, copy.deepcopy(model.state_dict())
                if callback:
                    callback(step, ema)
            if step % 10 == 0:
                bar.set_postfix(loss=f"{ema:.4g}")
            bar.update(1)
    except KeyboardInterrupt:
        interrupted = True
        if best_state is not None:
            model.load_state_dict(best_state)
        print(f"\ninterrupted at step {step}: keeping the best model so far (loss {best:.4g})",
              file=sys.stderr)
    finally:
        bar.close()
    return FitReport(energy=energy, steps_done=step, seconds=time.perf_counter() - t0,
                     final_loss=float(ema if ema is not None else math.nan), best_loss=best,
                     interrupted=interrupted, history=hist)


def fit(cage: Cage, mesh_vertices: np.ndarray | None = None, energy: str = "tv", preset_name: str = "fast",
        steps: int | None = None, batch: int | None = None, seed: int = 0, device="cpu",
        quiet: bool = True, simplices: VirtualSimplices | None = None,
        field_config: FieldConfig | None = None, train_config: TrainConfig | None = None,
        preset: str | None = None) -> VBCModel:
    """Fit variational barycentric coordinates to ``cage``.

    Parameters
    ----------
    cage : Cage
    mesh_vertices : (n, d) array, optional
        Interior-mesh vertices (user units) that the simplices must cover.
    energy : 'tv' | 'wtv' | 'dirichlet'
    preset : 'fast' (default) or 'paper' (Table 1)
    steps, batch : override the preset.

    Returns
    -------
    VBCModel, with ``model.report`` (FitReport) attached.
    """
    name = preset or preset_name
    if name not in PRESETS:
        raise VBCError(f"unknown preset {name!r}; use one of {', '.join(PRESETS)}")
    ps = _preset(name, cage.dim)
    fc = field_config or ps.field
    tc = train_config or ps.train
    if steps is not None:
        if steps < 0:
            raise VBCError("--steps must be >= 0")
        tc = replace(tc, steps=int(steps))
    if batch is not None:
        if batch < 1:
            raise VBCError("--batch must be >= 1")
        tc = replace(tc, batch=int(batch))
    dev = torch.device(device)
    vs = simplices or build_virtual_simplices(cage, mesh_vertices, seed=seed)
    model = VBCModel(vs, fc, seed=seed, meta={"energy": energy, "preset": name, "train": tc.as_dict(),
                                               "seed": seed}).to(dev)
    model.report = train(model, energy, tc, seed=seed, quiet=quiet)
    model.meta["steps_done"] = model.report.steps_done
    model.meta["train_seconds"] = model.report.seconds
    model.eval()
    return model


_preset = preset
