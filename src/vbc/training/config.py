"""Settings of every optimization vbc runs, as frozen dataclasses validated at construction.

- :class:`TrainConfig`: fitting a field to a smoothness energy (:func:`vbc.training.fit.fit`);
- :class:`ArapConfig`: ARAP fine-tuning (:func:`vbc.training.arap.finetune_arap`);
- :class:`InverseConfig`: inverse deformation (:func:`vbc.training.inverse.invert_deformation`).

The class defaults are the paper's settings; the named presets (:mod:`vbc.training.presets`) hold
the values each preset uses. Any instance is valid: a bad value (``replace(cfg, batch=10**8)``,
a NaN rate) raises :class:`vbc.errors.VBCError` naming the setting, its command-line flag and the
allowed range, before any work starts.
"""
from __future__ import annotations

import math
import numbers
from dataclasses import asdict, dataclass, fields, replace

from ..energies.inverse import LAMBDA
from ..errors import VBCError

MAX_BATCH = 1_000_000
"""Most samples per optimizer step. The presets use 1,000-3,000; a million already needs tens of
GB for the paper's 5 x 256 network with its finite-difference stencil."""

MAX_POOL = 20_000_000
"""Most samples in a fit's pool (with their frames about 1 GB in 3D)."""

MAX_SEED = 2 ** 32 - 1

MAX_STEPS = 10_000_000
"""Most optimizer steps of one run (days on a GPU at the presets' batches); a larger count is a typo."""

MAX_SAMPLES = 10_000_000
"""Most surface samples of an inverse deformation (``--samples``): each keeps its coordinates
(K floats) for the whole run, so 2^31 of them asked for tens of GB and the kernel's kill."""


def _flag(name: str) -> str:
    return "--" + name.replace("_", "-")


class SettingError(VBCError):
    """A setting out of its range: ``f"{name} {problem}; change {flag}"``.

    ``problem`` says how (``"must be an integer in 1..10,000,000, got -3"``) and ``flag`` is the
    command-line flag that sets it, so a caller with its own names for settings (a JOBS file's
    keys) can say the problem in them.
    """

    def __init__(self, name: str, problem: str, flag: str):
        self.name, self.problem, self.flag = name, problem, flag
        super().__init__(f"{name} {problem}; change {flag}")

    def __reduce__(self):  # pickles (Ray workers) with its own three arguments
        return type(self), (self.name, self.problem, self.flag)


def check_int(name: str, value, lo: int, hi: int | None = None, flag: str | None = None) -> None:
    """Raise SettingError unless ``value`` is an integer in [lo, hi]."""
    ok = isinstance(value, numbers.Integral) and not isinstance(value, bool) and value >= lo and (hi is None or value <= hi)
    if not ok:
        rng = f">= {lo}" if hi is None else f"in {lo}..{hi:,}"
        raise SettingError(name, f"must be an integer {rng}, got {value!r}", flag or _flag(name))


def check_positive(name: str, value, flag: str | None = None, allow_zero: bool = False) -> None:
    """Raise SettingError unless ``value`` is a finite number > 0 (>= 0 with ``allow_zero``)."""
    ok = isinstance(value, numbers.Real) and not isinstance(value, bool) and math.isfinite(value) \
        and (value >= 0 if allow_zero else value > 0)
    if not ok:
        raise SettingError(name, f"must be a finite number {'>= 0' if allow_zero else '> 0'}, got {value!r}",
                           flag or _flag(name))


def check_seed(seed) -> None:
    """Raise VBCError unless ``seed`` is an integer in 0..2^32-1."""
    check_int("seed", seed, 0, MAX_SEED)


def check_batch(batch, flag: str = "--batch") -> None:
    """Raise VBCError unless 1 <= batch <= :data:`MAX_BATCH`."""
    check_int("batch", batch, 1, MAX_BATCH, flag)


class _Config:
    """as_dict / with_overrides shared by the settings classes."""

    def as_dict(self) -> dict:
        return asdict(self)

    def with_overrides(self, **overrides):
        """A copy with the given fields replaced; None values are ignored (unset flags)."""
        given = {k: v for k, v in overrides.items() if v is not None}
        names = {f.name for f in fields(self)}
        unknown = sorted(set(given) - names)
        if unknown:
            raise VBCError(f"{type(self).__name__} has no setting {', '.join(unknown)}; known: "
                           f"{', '.join(sorted(names))}")
        return replace(self, **given)


@dataclass(frozen=True)
class TrainConfig(_Config):
    """Fitting a field to a smoothness energy (all lengths in the unit frame)."""

    steps: int = 2000
    """Adam steps."""
    batch: int = 3000
    """Interior samples per step (at most :data:`MAX_BATCH`)."""
    pool: int = 100_000
    """Most interior samples drawn once per fit and walked in fixed batches with recurring stencils
    (:func:`vbc.training.fit.pool_size_of`: one per 10 sample evaluations, at least 100,000 and 20
    batches). The field overfits a small pool: after the default fit with 100,000 the energy on
    fresh samples was 1.9-8.4% (TV) and 5.2-29% (Dirichlet) above the pool's own (bench/bench_pool.md)."""
    lr: float = 1e-3
    """Learning rate of the network (hash table and MLP)."""
    delta: float = 3000.0
    """Logistic sharpness of the mollified simplex indicator."""
    r: float = 5e-3
    """Smoothing radius; samples closer than r to the cage boundary are dropped."""
    h: float = 2.5e-2
    """Finite-difference spacing."""
    fd: str = "axes"
    """'axes' (central differences along every axis) or 'random' (one random direction)."""
    lr_decay: float = 1.0
    """Multiply the learning rate by this every ``lr_decay_every`` steps."""
    lr_decay_every: int = 1000
    """Period of the learning-rate decay, in steps."""
    eval_every: int = 50
    """Checkpoint period: the energy at fixed samples is measured every this many steps (and at
    the start and the last step); the lowest is the model kept (:class:`vbc.training.optim.AdamLoop`)."""
    checkpoint: str = "pool"
    """Samples the checkpoint energy is measured at: 'pool' (the pool's first ``batch``, training
    samples) or 'held-out' (``batch`` samples of their own stream that no step trains on). The
    default stays 'pool': with held-out checkpoints the default fit stopped earlier on 6 of 8
    cage-energy pairs and its ruler energy moved by -0.7% to +1.8% (bench/bench_checkpoints.md)."""
    schedule: str = "step"
    """'step' (``lr_decay`` every ``lr_decay_every`` steps) or 'cosine' (linear warm-up over
    ``warmup`` steps, then a half cosine down to ``lr * lr_final`` at step ``steps``)."""
    warmup: int = 0
    """Warm-up steps of the 'cosine' schedule."""
    lr_final: float = 0.01
    """Final rate of the 'cosine' schedule, as a fraction of ``lr``."""
    stop: str = "fixed"
    """'fixed': run ``steps`` steps. 'plateau': ``steps`` is the most; stop at a checkpoint once
    the kept (lowest checkpoint) energy improved by less than ``plateau_tol`` (relative) over the
    last ``plateau_window`` steps, and not before ``min_steps`` (:class:`vbc.training.optim.PlateauRule`)."""
    plateau_window: int = 500
    """Steps over which the plateau rule compares the kept energy."""
    plateau_tol: float = 0.005
    """Relative improvement over ``plateau_window`` steps below which the fit has converged."""
    min_steps: int = 500
    """The plateau rule never stops before this step."""
    warm_start: str = "none"
    """'none', or 'harmonic': before descending the energy, regress the field for ``warm_steps``
    steps onto harmonic coordinates (a cheap classical solution; supervised, one field evaluation
    per sample)."""
    warm_steps: int = 200
    """Regression steps of the warm start."""
    warm_batch: int | None = None
    """Samples per regression step of the warm start (None: ``batch``)."""

    def __post_init__(self):
        check_int("steps", self.steps, 1, MAX_STEPS)
        check_batch(self.batch)
        check_int("pool", self.pool, 1, MAX_POOL)
        check_positive("lr", self.lr)
        check_positive("delta", self.delta)
        check_positive("r", self.r, allow_zero=True)
        check_positive("h", self.h)
        for name, v in (("h", self.h), ("r", self.r)):  # lengths in the unit frame (the cage spans 1)
            if v > 0.25:
                raise VBCError(f"{name} must be at most 0.25 of the cage's size (unit frame), got {v!r}")
        if self.fd not in ("axes", "random"):
            raise VBCError(f"fd must be 'axes' or 'random', got {self.fd!r}")
        check_positive("lr_decay", self.lr_decay)
        check_int("lr_decay_every", self.lr_decay_every, 1)
        check_int("eval_every", self.eval_every, 1)
        if self.checkpoint not in ("pool", "held-out"):
            raise VBCError(f"checkpoint must be 'pool' or 'held-out', got {self.checkpoint!r}")
        if self.schedule not in ("step", "cosine"):
            raise VBCError(f"schedule must be 'step' or 'cosine', got {self.schedule!r}")
        check_int("warmup", self.warmup, 0)
        check_positive("lr_final", self.lr_final, allow_zero=True)
        if self.stop not in ("fixed", "plateau"):
            raise VBCError(f"stop must be 'fixed' or 'plateau', got {self.stop!r}")
        check_int("plateau_window", self.plateau_window, 1)
        check_positive("plateau_tol", self.plateau_tol, allow_zero=True)
        check_int("min_steps", self.min_steps, 0)
        if self.warm_start not in ("none", "harmonic"):
            raise VBCError(f"warm_start must be 'none' or 'harmonic', got {self.warm_start!r}")
        check_int("warm_steps", self.warm_steps, 0)
        if self.warm_batch is not None:
            check_int("warm_batch", self.warm_batch, 1, MAX_BATCH)


@dataclass(frozen=True)
class ArapConfig(_Config):
    """ARAP fine-tuning (paper §5.4 and §6.1; the defaults are the paper's)."""

    steps: int = 1200
    """Adam steps."""
    batch: int = 1024
    """Mesh vertices sampled per step, one incident edge each (eq. 19)."""
    lr_rot: float = 0.1
    """Learning rate of the per-vertex rotations (so(3) vectors / angles)."""
    lr_net: float = 1e-3
    """Learning rate of the network."""
    lr_decay: float = 0.8
    """Multiply both learning rates by this every ``decay_every`` steps."""
    decay_every: int = 150
    """Period of the learning-rate decay, in steps."""
    refit_every: int = 0
    """Reset the rotations to their best fit every N steps (0: never, as the paper)."""
    eval_every: int | None = None
    """Checkpoint period for the exact ARAP energy (all vertices, best-fit rotations); None:
    ``decay_every``."""

    def __post_init__(self):
        check_int("steps", self.steps, 1, MAX_STEPS)
        check_batch(self.batch)
        check_positive("lr_rot", self.lr_rot)
        check_positive("lr_net", self.lr_net, flag="--lr")
        check_positive("lr_decay", self.lr_decay)
        check_int("decay_every", self.decay_every, 1)
        check_int("refit_every", self.refit_every, 0)
        if self.eval_every is not None:
            check_int("eval_every", self.eval_every, 1)


@dataclass(frozen=True)
class InverseConfig(_Config):
    """Inverse deformation (paper §5.5, eq. 20): three stages, see
    :func:`vbc.training.inverse.invert_deformation`."""

    steps: int = 2400
    """Joint (cage offsets + network) Adam steps. 2,400 at network lr 1e-2 replace 600 at 1e-3,
    which stopped far from convergence on the armadillo (bench/bench_arap.md)."""
    global_steps: int = 300
    """Steps of the global similarity stage (field fixed)."""
    cage_steps: int = 1000
    """Steps of the per-vertex cage-offset stage (field fixed)."""
    batch: int = 2048
    """Surface samples per joint step (data term)."""
    lap_batch: int = 64
    """Of those, how many also carry the Laplacian term (each needs phi at its triangle's corners
    and their 1-rings)."""
    lr_global: float = 1e-2
    """Learning rate of the similarity parameters."""
    lr_cage: float = 1e-3
    """Learning rate of the cage offsets (unit frame)."""
    lr_net: float = 1e-2
    """Learning rate of the network in the joint stage."""
    lr_decay: float = 0.8
    """Step decay of every learning rate."""
    decay_every: int | None = None
    """Period of the decay; None: each stage's steps / 8."""
    lam: float = LAMBDA
    """Weight of the Laplacian term (paper 1e-4)."""
    n_samples: int = 20000
    """Surface samples drawn once (area-uniform)."""
    eval_every: int | None = None
    """Checkpoint period of the joint stage (eq. 20 on all samples); None: max(10, steps / 8).
    The field-fixed stages measure eq. 20 exactly after every step."""

    def __post_init__(self):
        for name in ("steps", "global_steps", "cage_steps"):
            check_int(name, getattr(self, name), 0, MAX_STEPS)
        check_batch(self.batch)
        check_int("lap_batch", self.lap_batch, 0, flag="--lap-batch")
        for name in ("lr_global", "lr_cage", "lr_net", "lr_decay"):
            check_positive(name, getattr(self, name))
        check_positive("lam", self.lam, flag="--lambda", allow_zero=True)
        check_int("n_samples", self.n_samples, 1, MAX_SAMPLES, flag="--samples")
        for name in ("decay_every", "eval_every"):
            if getattr(self, name) is not None:
                check_int(name, getattr(self, name), 1)
