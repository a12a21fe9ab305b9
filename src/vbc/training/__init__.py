"""Training VBC models: fitting (:mod:`.fit`), ARAP fine-tuning (:mod:`.arap`), inverse deformation
(:mod:`.inverse`), all on one optimizer loop (:mod:`.optim`) with settings from :mod:`.config` and
named presets (:mod:`.presets`)."""
from .arap import ArapReport, finetune_arap
from .config import ArapConfig, InverseConfig, TrainConfig
from .fit import FitReport, fit, measure_energy, train
from .inverse import InverseReport, invert_deformation
from .optim import AdamLoop, LoopReport, flush_denormal
from .presets import DEFAULT_PRESET, PRESETS, Preset, get_preset

__all__ = ["fit", "train", "measure_energy", "FitReport", "TrainConfig", "finetune_arap", "ArapConfig",
           "ArapReport", "invert_deformation", "InverseConfig", "InverseReport", "AdamLoop", "LoopReport",
           "flush_denormal", "Preset", "PRESETS", "DEFAULT_PRESET", "get_preset"]
