"""Fitting a VBC model: sample the interior, estimate the energy, Adam (paper Table 1)."""
from __future__ import annotations

import itertools
import math
import time
from dataclasses import dataclass, field

import numpy as np
import torch

from ..energies.smoothness import ENERGIES, fd_gradient, smoothness_energy
from ..errors import VBCError
from ..field.model import VBCModel
from ..field.torch_state import torch_device, with_torch_defaults
from ..geometry.cage import Cage
from ..progress import Progress
from ..simplices.virtual import VirtualSimplices, build_virtual_simplices
from .config import TrainConfig, check_seed
from .optim import AdamLoop, PlateauRule, flush_denormal, warmup_cosine
from .presets import Preset, get_preset
from .samples import FixedBatches, PairMemo, SamplePool, memo_budget


@dataclass
class FitReport:
    """What a fit did (energies in the unit frame, mollified finite-difference estimates)."""

    energy: str
    steps_done: int
    """Adam steps taken (fewer than asked after Ctrl-C)."""
    best_step: int
    """Step of the model kept: the checkpoint with the lowest ``best_loss``."""
    best_loss: float
    """The energy of the model kept, at the fixed checkpoint samples and directions (see :func:`train`)."""
    final_loss: float
    """Moving average of the training-batch loss at the last step (nan if no step ran)."""
    seconds: float
    """Wall time of the whole fit: drawing the interior samples, the warm start and the steps."""
    stopped_by: str
    """Why the fit stopped: 'steps' (the fixed count ran), 'plateau' (the plateau rule of
    :class:`~vbc.training.config.TrainConfig` fired), 'max_steps' (the rule never fired before the
    most steps) or 'interrupt' (Ctrl-C)."""
    history: list = field(default_factory=list)
    """(step, checkpoint energy)."""
    warm_steps: int = 0
    """Regression steps of the warm start (``TrainConfig.warm_start``) before the energy steps."""
    warm_seconds: float = 0.0
    """Time of the warm start (classical solution + regression), included in ``seconds``."""

    @property
    def interrupted(self) -> bool:
        return self.stopped_by == "interrupt"


def energy_of(model: VBCModel, energy: str, x: torch.Tensor, tc: TrainConfig, fd: str | None = None,
              generator=None, near: torch.Tensor | None = None, memo: PairMemo | None = None,
              key=None, directions: torch.Tensor | None = None) -> torch.Tensor:
    """Mollified finite-difference estimate of ``energy`` at samples x (unit frame); ``near``
    (n,) bool marks samples whose centre is evaluated with the stencil, ``directions`` (n, 1, d)
    are given random-mode directions (see fd_gradient). With ``memo``, the pairs of each stencil
    evaluation are looked up under (key, call number)."""
    V = torch.as_tensor(model.cage.Vn, dtype=torch.float32, device=x.device)
    calls = itertools.count()

    def ev(p):
        return model.coords_mollified(p, tc.r, tc.delta, pairs=_memo_pairs(model, tc, memo, (key, next(calls)), p))

    g = fd_gradient(ev, x, tc.h, fd or tc.fd, generator, centre=near, directions=directions)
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


def _memo_pairs(model: VBCModel, tc: TrainConfig, memo: PairMemo | None, key, p: torch.Tensor):
    """The mollified pairs at p from ``memo`` (None without one: coords_mollified locates)."""
    if memo is None:
        return None
    return memo.pairs(key, p, lambda q: model.pairs_mollified(q, tc.r))


def check_energy(energy: str) -> None:
    """Raise VBCError unless ``energy`` names a smoothness energy."""
    if energy not in ENERGIES:
        raise VBCError(f"unknown energy {energy!r}; use one of {', '.join(ENERGIES)}")


CHECKPOINT_STREAM = 0x636B7074
"""The stream of a fit's held-out checkpoint samples (``default_rng([CHECKPOINT_STREAM, seed])``)."""
POOL_VISITS = 10
"""A fit's default pool holds one sample per this many sample evaluations it may make."""
POOL_FLOOR = 100_000
"""The fewest samples in a fit's default pool (what every fit drew before :data:`POOL_VISITS`)."""


def fit_sample_pool(cage: Cage, tc: TrainConfig, n: int, seed: int, device, stream: int | None = None) -> SamplePool:
    """The :class:`~vbc.training.samples.SamplePool` of n samples a fit with settings ``tc``
    draws (seeded by ``seed``, on ``stream`` if given): samples at least ``tc.r`` from the
    boundary, those within ``tc.h`` of it marked ``near`` (only their stencil points can leave
    the cage)."""
    return SamplePool(cage, tc.r, n, seed, device, near=tc.h * (1 + 1e-6), stream=stream)


def pool_size_of(tc: TrainConfig) -> int:
    """Samples in the pool of a fit with settings ``tc``: one per :data:`POOL_VISITS` of its
    ``steps * batch`` evaluations, at most ``tc.pool``, and at least :data:`POOL_FLOOR` and 20 batches (a
    short run keeps the pool it always had; the field overfits a pool it visits too often,
    bench/bench_pool.md)."""
    return max(20 * tc.batch, POOL_FLOOR, min(tc.pool, tc.steps * tc.batch // POOL_VISITS))


@with_torch_defaults
def train(model: VBCModel, energy: str, tc: TrainConfig, seed: int = 0, quiet: bool = True,
          pool_size: int | None = None, callback=None, memo_bytes: int | None = None,
          progress: Progress | None = None) -> FitReport:
    """Optimize ``model`` in place with :class:`~vbc.training.optim.AdamLoop`.

    Each step takes the next of the sample pool's fixed batches (a fresh order every epoch; the pool
    holds ``pool_size`` samples, by default :func:`pool_size_of` ``(tc)``); a
    random-mode direction is row (epoch mod d) of each sample's own random orthonormal frame, so
    the stencils recur, and their located pairs are kept
    in a :class:`~vbc.training.samples.PairMemo` of at most ``memo_bytes`` (default
    :func:`~vbc.training.samples.memo_budget`; 0: locate every step; the steps are the same
    either way). The model kept is the checkpoint (every
    ``tc.eval_every`` steps, the start and the end) with the lowest energy at fixed samples and
    directions (``tc.checkpoint``: the first ``tc.batch`` samples of the pool, or as many held-out
    ones; the same at every checkpoint).
    Ctrl-C stops and keeps that model. ``callback(step, loss)`` is called after every step.
    Seeded by ``seed`` through private generators; torch's global RNG and denormal mode are left
    as they were. ``progress``: the job whose progress the set-up's status lines join (default:
    one of this fit's own, shown after 2 s unless ``quiet``).
    """
    check_energy(energy)
    check_seed(seed)
    t_start = time.perf_counter()
    bar = progress or Progress(not quiet)
    with flush_denormal():
        with bar.phase("fit: sample pool"):
            pool = fit_sample_pool(model.cage, tc, pool_size or pool_size_of(tc), seed, model.device)
        n_check = min(tc.batch, len(pool.X))
        if tc.checkpoint == "held-out":  # samples no step trains on, so the kept model is not
            # the one that fits the pool best
            with bar.phase("fit: checkpoint samples"):
                check = fit_sample_pool(model.cage, tc, n_check, seed, model.device, stream=CHECKPOINT_STREAM)
            X_check, near_check = check.X, check.near
        else:
            X_check, near_check = pool.X[:n_check], pool.near[:n_check]
        memo = PairMemo(memo_budget(model.device) if memo_bytes is None else memo_bytes)

        def checkpoint_energy() -> float:
            fixed = torch.Generator(device="cpu").manual_seed(seed + 2)  # same directions every time
            return float(energy_of(model, energy, X_check, tc, generator=fixed, near=near_check,
                                   memo=memo, key="checkpoint"))

        frames = pool.frames(seed + 1) if tc.fd == "random" else None

        def loss(step: int) -> torch.Tensor:
            # fixed batches; a random direction is row (epoch mod d) of the sample's own random
            # frame, so the stencils recur every d epochs (the memo locates their pairs once) and
            # each sample's d directions are orthogonal (one fixed direction per sample lets the
            # field lower the estimate without lowering the energy: with a pool of 100,000 the
            # ruler ended 0.8-3.2% higher on woody and gecko, with 300,000 -0.4% to +0.6%;
            # bench/bench_pair_memo_directions.md and its history)
            i, c, epoch = pool.fixed_batch(tc.batch)
            k = 0 if frames is None else epoch % model.cage.dim  # axes: the same stencils every epoch
            u = None if frames is None else frames[i, k:k + 1]
            return energy_of(model, energy, pool.X[i], tc, near=pool.near[i], memo=memo, key=("fit", c, k),
                             directions=u)

        warm = None
        if tc.warm_start != "none" and tc.warm_steps > 0:
            warm = warm_start(model, tc, pool, seed, quiet, memo=memo, progress=bar)
            if warm.interrupted:
                return FitReport(energy=energy, steps_done=0, best_step=0, best_loss=checkpoint_energy(),
                                 final_loss=math.nan, seconds=time.perf_counter() - t_start, stopped_by="interrupt",
                                 warm_steps=warm.steps_done, warm_seconds=warm.seconds)
        schedule = warmup_cosine(tc.steps, tc.warmup, tc.lr_final) if tc.schedule == "cosine" else None
        stop = PlateauRule(tc.plateau_window, tc.plateau_tol, tc.min_steps) if tc.stop == "plateau" else None
        with bar.phase("fit: optimizer"):  # torch's Adam imports torch._dynamo the first time (1-2 s)
            loop = AdamLoop(model.parameters(), tc.lr, tc.steps, checkpoint_energy, tc.eval_every, hint="lr (--lr)",
                            lr_decay=tc.lr_decay, decay_every=tc.lr_decay_every, desc=f"fit {energy}", quiet=quiet,
                            callback=callback, schedule=schedule, stop=stop)
        r = loop.run(loss)
    ws = 0.0 if warm is None else warm.seconds
    return FitReport(energy=energy, steps_done=r.steps_done, best_step=r.best_step, best_loss=r.best_loss,
                     final_loss=r.train_loss, seconds=time.perf_counter() - t_start, stopped_by=r.stopped_by,
                     history=r.history,
                     warm_steps=0 if warm is None else warm.steps_done, warm_seconds=ws)


def warm_start(model: VBCModel, tc: TrainConfig, pool: SamplePool, seed: int, quiet: bool = True,
               memo: PairMemo | None = None, progress: Progress | None = None):
    """Regress the field onto a classical solution (``tc.warm_start``: harmonic coordinates on
    the default interior mesh) at the pool's samples for ``tc.warm_steps`` Adam steps at rate
    ``tc.lr`` (mean squared coordinate error; one mollified field evaluation per sample), on
    fixed batches of ``tc.warm_batch`` (or ``tc.batch``) samples whose pairs ``memo`` keeps.
    Returns the loop's :class:`~vbc.training.optim.LoopReport` (``seconds`` include the solve)."""
    from ..baselines.harmonic import HarmonicCoordinates

    t0 = time.perf_counter()
    b = tc.warm_batch or tc.batch
    n = min(len(pool.X), max(20 * b, 20_000))
    X = pool.X[:n]
    bar = progress or Progress(not quiet)
    with bar.phase("warm start: harmonic coordinates"):
        H = HarmonicCoordinates(model.cage)(model.cage.norm.from_unit(X.double().cpu().numpy()))
    H = torch.as_tensor(H, dtype=torch.float32, device=X.device)
    batches = FixedBatches(n, b, torch.Generator(device="cpu").manual_seed(seed + 3), X.device)

    def mse(idx, c):
        x = X[idx]
        W, ok = model.coords_mollified(x, tc.r, tc.delta, pairs=_memo_pairs(model, tc, memo, ("warm", c), x))
        return (((W - H[idx]) ** 2).sum(1) * ok).sum() / ok.sum().clamp_min(1)

    def step_loss(step: int) -> torch.Tensor:
        idx, c, _ = batches.next()
        return mse(idx, c)

    fixed = torch.arange(min(n, b), device=X.device)  # the first batch
    with bar.phase("warm start: optimizer"):  # torch's first Adam imports torch._dynamo (1-2 s)
        loop = AdamLoop(model.parameters(), tc.lr, tc.warm_steps, lambda: float(mse(fixed, 0)), tc.warm_steps, hint="lr (--lr)",
                        desc="warm start", quiet=quiet)
    r = loop.run(step_loss)
    r.seconds = time.perf_counter() - t0
    return r


@with_torch_defaults
def fit(cage: Cage, mesh_vertices: np.ndarray | None = None, energy: str = "tv", preset: str | Preset = "fast",
        steps: int | None = None, batch: int | None = None, lr: float | None = None, seed: int = 0,
        device="cpu", quiet: bool = True, simplices: VirtualSimplices | None = None,
        callback=None, max_per_vertex: int | None = None) -> VBCModel:
    """Fit variational barycentric coordinates to ``cage``.

    Parameters
    ----------
    cage : Cage
    mesh_vertices : (n, d) array, optional
        Interior-mesh vertices (user units) that the simplices must cover.
    energy : 'tv' | 'wtv' | 'dirichlet'
    preset : 'fast' (default), 'quality', 'paper' (Table 1) or a :class:`~vbc.training.presets.Preset`
    steps : int, optional
        Run exactly this many Adam steps. None: the preset's rule (the default preset stops at
        the plateau of the energy, at most its ``steps``; see ``model.report.stopped_by``).
    batch, lr : override the preset's fit settings (validated: VBCError if out of range).
    seed : int in 0..2^32-1
    simplices : VirtualSimplices, optional
        Built from ``cage`` and ``mesh_vertices`` if not given (with a progress bar unless ``quiet``).
    callback : (step, loss) -> None, optional; see :func:`train`.
    max_per_vertex : int, optional
        M_p of the simplices built here (default: the preset's; the paper's 28 in 2D, 80 in 3D,
        except 480 in 3D with preset 'quality'). More simplices
        let the field reach lower energies on detailed 3D cages, at a higher cost per step
        (bench/bench_simplex_budget.md).

    Returns
    -------
    VBCModel, with ``model.report`` (FitReport) attached: the model of the best checkpoint.
    """
    if not isinstance(cage, Cage):
        raise VBCError(f"fit needs a Cage (vbc.read_cage(path) or vbc.make_cage(V, F)), got {type(cage).__name__}")
    ps = get_preset(preset)
    tc = ps.train(cage.dim).with_overrides(steps=steps, batch=batch, lr=lr)
    if steps is not None:  # a given count is run exactly
        tc = tc.with_overrides(stop="fixed")
    check_seed(seed)
    seed = int(seed)  # a numpy integer passes the check; torch's generators want an int
    check_energy(energy)
    if callback is not None and not callable(callback):
        raise VBCError(f"callback must be a function (step, loss) -> None, got {type(callback).__name__}")
    dev = torch_device(device)
    if max_per_vertex is None:
        max_per_vertex = ps.max_per_vertex(cage.dim)
    if simplices is not None and not isinstance(simplices, VirtualSimplices):
        raise VBCError(f"simplices must be a VirtualSimplices (vbc.simplices.build_virtual_simplices), got "
                       f"{type(simplices).__name__}")
    bar = Progress(not quiet)  # one job: nothing shows in its first 2 s, every phase after them
    vs = simplices or build_virtual_simplices(cage, mesh_vertices, max_per_vertex=max_per_vertex, seed=seed,
                                              progress=bar)
    model = VBCModel(vs, ps.field, seed=seed, meta={"energy": energy, "preset": ps.name, "train": tc.as_dict(),
                                                     "seed": seed}).to(dev)
    model.report = train(model, energy, tc, seed=seed, quiet=quiet, callback=callback, progress=bar)
    model.meta.update(steps_done=model.report.steps_done, best_step=model.report.best_step,
                      train_seconds=model.report.seconds, stopped_by=model.report.stopped_by)
    model.eval()
    return model
