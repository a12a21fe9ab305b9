"""Virtual simplices: enumeration, pruning, coverage and point location."""
from .enumerate import interior_simplices
from .locate import Located, SimplexLocator
from .virtual import SimplexStats, VirtualSimplices, build_virtual_simplices

__all__ = ["interior_simplices", "SimplexLocator", "Located", "SimplexStats", "VirtualSimplices",
           "build_virtual_simplices"]
