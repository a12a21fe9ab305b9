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
    """Finite-difference spacing."""
    fd: str = "axes"
    """'axes' (central differences along every axis) or 'random' (one random direction)."""
    lr_decay: float = 1.0
    """Multiply the learning rate by this every ``lr_decay_every`` steps."""
    lr_decay_every: int = 1000
    bf16: bool = False
    """bfloat16 autocast for the MLP on CPU (softplus, masking, normalization stay float32)."""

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
        f = FieldConfig(levels=16, features=2, log2_table=15, hidden=64, layers=2, head="sparse")
        # one random finite-difference direction per sample: 3 field evaluations instead of
        # 2d + 1, and a lower final energy in bench/bench_model.md (woody, 2000 steps)
        t = TrainConfig(steps=2000, batch=3000, lr=1e-3, delta=3000.0, r=5e-3, fd="random") if dim == 2 else \
            TrainConfig(steps=3000, batch=2000, lr=5e-4, delta=1000.0, r=8e-3, fd="random")
        return Preset(f, t)
    raise ValueError(f"unknown preset {name!r}; use 'fast' or 'paper'")


PRESETS = ("fast", "paper")
