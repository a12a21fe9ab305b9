"""vbc: generalized barycentric coordinates and cage-based deformation.

Variational Barycentric Coordinates (Dodik et al. 2023) plus the classical coordinates
(mean value, harmonic, local barycentric) and the tools around them.
"""
from .errors import VBCError
from .geometry import Cage, Mesh, make_cage, read_cage, read_mesh, read_points

__version__ = "0.1.0"

__all__ = ["VBCError", "Cage", "Mesh", "make_cage", "read_cage", "read_mesh", "read_points", "__version__"]
