"""Classical coordinates: mean value, harmonic, local barycentric; interior meshing.

Each method is a set-up-once :class:`vbc.coordinates.CoordinateFunction` plus a one-shot function.
"""
from .harmonic import HarmonicCoordinates, harmonic_coordinates, harmonic_weights
from .lbc import LBCInfo, LocalBarycentricCoordinates, lbc_weights, local_barycentric_coordinates
from .meshing import InteriorMesh, MeshCoordinates, interior_mesh
from .mvc import MeanValueCoordinates, mean_value_coordinates

__all__ = [
    "MeanValueCoordinates", "mean_value_coordinates", "HarmonicCoordinates", "harmonic_coordinates",
    "harmonic_weights", "LocalBarycentricCoordinates", "local_barycentric_coordinates", "lbc_weights",
    "LBCInfo", "InteriorMesh", "MeshCoordinates", "interior_mesh",
]
