"""Energies on coordinate functions, as pure functions."""
from .smoothness import (ENERGIES, FDGradient, dirichlet, fd_gradient, smoothness_energy,
                         total_variation, weighted_total_variation)

__all__ = ["ENERGIES", "FDGradient", "fd_gradient", "total_variation", "weighted_total_variation",
           "dirichlet", "smoothness_energy"]
