"""vbc: generalized barycentric coordinates and cage-based deformation.

Variational Barycentric Coordinates (Dodik et al. 2023) plus the classical coordinates
(mean value, harmonic, local barycentric) and the tools around them.
"""
from .errors import VBCError

__version__ = "0.1.0"

_GEOMETRY = ("Cage", "Mesh", "make_cage", "read_cage", "read_mesh", "read_points")


def __getattr__(name):
    # the geometry names load on first use (PEP 562): ``vbc.geometry`` imports torch, and the
    # command line should answer --help, usage errors and Ctrl-C before that takes seconds
    if name in _GEOMETRY:
        from . import geometry

        return getattr(geometry, name)
    raise AttributeError(f"module 'vbc' has no attribute {name!r}")


def fit(cage, mesh_vertices=None, energy="tv", preset="fast", **kw):
    """Fit variational barycentric coordinates; see :func:`vbc.training.fit.fit`."""
    from .training.fit import fit as _fit

    return _fit(cage, mesh_vertices, energy=energy, preset=preset, **kw)


def load_model(path, device="cpu"):
    """Load a model written by ``vbc fit`` / ``model.save``."""
    from .field.model import load_model as _load

    return _load(path, device=device)


__all__ = ["VBCError", "Cage", "Mesh", "make_cage", "read_cage", "read_mesh", "read_points", "fit",
           "load_model", "__version__"]
