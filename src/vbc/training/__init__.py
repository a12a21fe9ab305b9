"""Training VBC models."""
from .fit import FitReport, fit, measure_energy, train
from .presets import PRESETS, TrainConfig, preset

__all__ = ["fit", "train", "measure_energy", "FitReport", "TrainConfig", "preset", "PRESETS"]
