"""Virtual simplices: enumeration, pruning, coverage and point location."""
from .enumerate import interior_simplices
from .locate import Pairs, SimplexLocator
from .virtual import SimplexStats, VirtualSimplices, build_virtual_simplices

__all__ = ["interior_simplices", "SimplexLocator", "Pairs", "SimplexStats", "VirtualSimplices",
           "build_virtual_simplices"]
