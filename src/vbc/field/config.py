"""Typed configuration of the VBC neural field."""
from __future__ import annotations

from dataclasses import asdict, dataclass


@dataclass
class FieldConfig:
    """Architecture of the field x -> p(x) over virtual simplices."""

    levels: int = 16
    """Hash-grid levels."""
    features: int = 4
    """Features per level."""
    log2_table: int = 15
    """log2 of the hash table size per level."""
    base_resolution: int = 16
    """Grid resolution of the coarsest level."""
    max_resolution: int = 2048
    """Grid resolution of the finest level (levels are geometrically spaced)."""
    smoothstep: bool = True
    """Smoothstep (C1) interpolation weights inside a cell, as in the paper."""
    hidden: int = 256
    """MLP width."""
    layers: int = 5
    """Hidden layers of the MLP."""
    head: str = "sparse"
    """'sparse' (logits of containing simplices only, CSR sampled matmul) or 'dense'."""
    encoding_impl: str = "auto"
    """'auto' (tiny-cuda-nn on CUDA if installed, numba kernel on CPU, else torch), 'torch', 'numba'."""

    def as_dict(self) -> dict:
        return asdict(self)
