"""Training presets: the paper's Table 1 configuration and the faster default."""
from __future__ import annotations

from dataclasses import asdict, dataclass

from ..field.config import FieldConfig


@dataclass
class TrainConfig:
    """Optimization settings (all lengths in the unit frame)."""

    steps: int = 2000
    """Adam steps."""
    batch: int = 3000
    """Interior samples per step."""
    lr: float = 1e-3
    """Learning rate of the network (hash table and MLP)."""
    delta: float = 3000.0
    """Logistic sharpness of the mollified simplex indicator."""
    r: float = 5e-3
    """Smoothing radius; samples closer than r to the cage boundary are dropped."""
    h: float = 2.5e-2
    """Finite-difference spacing (the paper's; the default preset uses a finer one)."""
    fd: str = "axes"
    """'axes' (central differences along every axis) or 'random' (one random direction)."""
    lr_decay: float = 1.0
    """Multiply the learning rate by this every ``lr_decay_every`` steps."""
    lr_decay_every: int = 1000

    def as_dict(self) -> dict:
        return asdict(self)


@dataclass
class Preset:
    field: FieldConfig
    train: TrainConfig


def preset(name: str, dim: int) -> Preset:
    """'paper' (Table 1 and §6.1 exactly) or 'fast' (the default, chosen by bench/bench_model.py)."""
    if name == "paper":
        f = FieldConfig(levels=16, features=4, log2_table=19, hidden=256, layers=5, head="dense")
        t = TrainConfig(steps=2000, batch=3000, lr=1e-3, delta=3000.0, r=5e-3) if dim == 2 else \
            TrainConfig(steps=3000, batch=2000, lr=5e-4, delta=1000.0, r=8e-3)
        return Preset(f, t)
    if name == "fast":
        # chosen by measuring on the ruler used for every method (vbc.metrics: P1 on a fine
        # reference mesh; woody, 2000 steps; bench/fit_sweep.md, previous default: TV 8.39):
        # - one random finite-difference direction per sample: 2 field evaluations (and the centre
        #   for samples within h of the boundary) instead of 2d (+ centre), and lower TV than
        #   all-axes differences (7.90 vs 8.88 at h = 0.025);
        # - a finer spacing h: a central difference at spacing h cannot see detail finer than h,
        #   which the optimizer then leaves rough (TV 7.90 / 7.20 / 7.06 / 7.07 at h = 0.025 /
        #   0.01 / 0.005 / 0.0025; Dirichlet 56.5 / - / 34.8 / 33.0);
        # - a hash grid that stops at resolution 64 (8 levels): finer levels only add detail
        #   below h (TV 7.51 with 16 levels up to 2048 at h = 0.01, 7.20 with 8 up to 64);
        # - a smoothing radius r ten times below the paper's: samples within r of the cage boundary
        #   are dropped, so that band is never trained and the random field there holds most of
        #   the excess energy (woody Dirichlet 33.0, 12.5 of it within 0.005 of the boundary; with
        #   r = 5e-4: 26.0, of it 3.65; harmonic coordinates: 24.19; bench/fit_sweep.md).
        #   Our indicator's logistic is r / delta wide, so the smaller r costs nothing elsewhere.
        f = FieldConfig(levels=8, features=2, log2_table=15, max_resolution=64, hidden=64, layers=2,
                        head="sparse")
        t = TrainConfig(steps=2000, batch=3000, lr=1e-3, delta=3000.0, r=5e-4, h=2.5e-3, fd="random") \
            if dim == 2 else \
            TrainConfig(steps=3000, batch=2000, lr=5e-4, delta=1000.0, r=8e-4, h=5e-3, fd="random")
        return Preset(f, t)
    raise ValueError(f"unknown preset {name!r}; use 'fast' or 'paper'")


PRESETS = ("fast", "paper")


@dataclass
class FinetuneConfig:
    """ARAP fine-tuning settings (paper §5.4 and §6.1)."""

    steps: int = 1200
    batch: int = 1024
    """Mesh vertices sampled per step, one incident edge each (eq. 19)."""
    lr_rot: float = 0.1
    lr_net: float = 1e-3
    lr_decay: float = 0.8
    decay_every: int = 150
    refit_every: int = 0
    """Reset the rotations to their best fit every N steps (0: never, as the paper)."""

    def as_dict(self) -> dict:
        return asdict(self)


def finetune_preset(name: str) -> FinetuneConfig:
    """The fine-tuning settings for a model trained with preset ``name``.

    'paper': the paper's (network lr 1e-3, rotations 0.1, x0.8 every 150 of 1,200 steps).
    'fast': those rates are for the paper's 5 x 256 MLP and 2^19 table; on the default field they
    left the armadillo's ARAP energy above MVC's on every deformed cage (bench/bench_arap.md of
    the previous sessions). A 30x network rate, rotations reset to their best fit every 25 steps
    and three times the steps reach below MVC (bench/finetune_sweep.md, bench/bench_arap.md).
    """
    if name == "paper":
        return FinetuneConfig()
    if name == "fast":
        return FinetuneConfig(steps=3600, lr_net=3e-2, decay_every=450, refit_every=25)
    raise ValueError(f"unknown preset {name!r}; use 'fast' or 'paper'")
