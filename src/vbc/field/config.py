"""Typed configuration of the VBC neural field."""
from __future__ import annotations

from dataclasses import asdict, dataclass, fields


@dataclass(frozen=True)
class FieldConfig:
    """Architecture of the field x -> p(x) over virtual simplices (immutable: presets share it)."""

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

    def n_parameters(self, n_simplices: int) -> int:
        """Number of trainable values of a field with this configuration: hash tables, MLP and
        the head over ``n_simplices`` (checked against a model file before anything is built)."""
        enc = self.levels * (1 << self.log2_table) * self.features
        d_in = self.levels * self.features
        mlp = (d_in * self.hidden + self.hidden) + (self.layers - 1) * (self.hidden * self.hidden + self.hidden)
        return enc + mlp + self.hidden * n_simplices + n_simplices

    def problems(self) -> list[str]:
        """What makes this configuration unusable (types, ranges, a field too big to allocate);
        empty when it is fine."""
        out = []
        for f in fields(self):
            v = getattr(self, f.name)
            want = {"int": int, "bool": bool, "str": str}[f.type] if isinstance(f.type, str) else f.type
            if type(v) is not want:
                out.append(f"{f.name} must be {want.__name__}, got {v!r}")
        if out:
            return out
        for name, lo, hi in LIMITS:
            v = getattr(self, name)
            if not lo <= v <= hi:
                out.append(f"{name} = {v} outside [{lo}, {hi}]")
        if self.max_resolution < self.base_resolution:
            out.append(f"max_resolution {self.max_resolution} < base_resolution {self.base_resolution}")
        if self.head not in ("sparse", "dense"):
            out.append(f"head = {self.head!r} (sparse | dense)")
        if self.encoding_impl not in ("auto", "torch", "numba"):
            out.append(f"encoding_impl = {self.encoding_impl!r} (auto | torch | numba)")
        return out


LIMITS = (("levels", 1, 32), ("features", 1, 16), ("log2_table", 4, 24), ("base_resolution", 1, 1 << 16),
          ("max_resolution", 1, 1 << 20), ("hidden", 1, 4096), ("layers", 1, 32))
"""Accepted ranges of the integer fields: the largest field they allow (2^24 x 16 x 32 hash
entries, 32 x 4096^2 weights) still fits in memory; a model file outside them is refused."""
