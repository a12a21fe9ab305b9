"""Geometry: cages, meshes, I/O, predicates, simplex barycentrics, sampling (float64 numpy)."""
from .barycentric import simplex_barycentric, simplex_barycentric_torch
from .cage import Cage, Normalization, check_points, make_cage
from .io import (Mesh, Polygons, check_interior_mesh, read_cage, read_deformed_cage, read_interior_mesh, read_mesh,
                 read_points, save_npy, write_mesh)
from .sampling import sample_inside, sample_near_outside

__all__ = [
    "Cage", "Normalization", "make_cage", "check_points", "Mesh", "Polygons", "read_cage", "read_mesh",
    "read_points", "read_interior_mesh", "check_interior_mesh", "read_deformed_cage", "save_npy",
    "write_mesh", "simplex_barycentric", "simplex_barycentric_torch", "sample_inside",
    "sample_near_outside",
]
