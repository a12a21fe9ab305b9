"""Interpolation: carry per-cage-vertex values (colors or any attribute) into the cage.

``f(x) = sum_i W_i(x) f_i`` for values ``f_i`` (K x c) at the cage vertices (paper Fig. 4, 7).
"""
from __future__ import annotations

import warnings
from pathlib import Path

import numpy as np

from ..errors import VBCError


def check_values(values, K: int, what: str = "values") -> np.ndarray:
    """Validate per-cage-vertex values: (K,) or (K, c) finite -> (K, c) float64."""
    F = np.asarray(values)
    if F.dtype.kind not in "iuf":
        raise VBCError(f"{what} have dtype {F.dtype}; give real numbers")
    F = F.astype(np.float64, copy=False)
    if F.ndim == 1:
        F = F[:, None]
    if F.ndim != 2 or F.shape[0] != K:
        raise VBCError(f"{what} have shape {F.shape} but the cage has {K} vertices; "
                       f"give one row per cage vertex ({K} x c)")
    if F.shape[1] == 0:
        raise VBCError(f"{what} have shape {F.shape}: no channels; give {K} x c values with c >= 1")
    if not np.isfinite(F).all():
        raise VBCError(f"{what} contain NaN or infinite values; remove them")
    return F


def interpolate(W, values) -> np.ndarray:
    """Interpolated values ``W @ values``.

    Parameters
    ----------
    W : (n, K) numpy array or scipy sparse matrix
        Coordinates of n points (e.g. ``Binding.W`` or ``coords(X)``).
    values : (K,) or (K, c) array
        One row of values per cage vertex.

    Returns
    -------
    (n, c) float64 numpy array
    """
    import scipy.sparse as sp

    if not sp.issparse(W):
        W = np.asarray(W)
        if W.dtype.kind not in "iuf" or W.ndim != 2:
            raise VBCError(f"W must be an (n, K) array of coordinates, got dtype {W.dtype} and shape {W.shape}")
    F = check_values(values, W.shape[1])
    return np.asarray(W @ F)


def read_values(path, K: int) -> np.ndarray:
    """Read per-cage-vertex values (K, c) from ``.npy`` or a whitespace/comma text file."""
    from ..geometry.io import load_npy, need_file

    p = need_file(path)
    if p.suffix.lower() == ".npy":
        F = load_npy(p, "values")
    else:
        try:
            txt = p.read_text()
            with warnings.catch_warnings():  # numpy warns on an empty file; check_values refuses it
                warnings.simplefilter("ignore", UserWarning)
                F = np.loadtxt(txt.replace(",", " ").splitlines(), ndmin=2, comments="#")
        except (ValueError, OSError) as e:  # UnicodeDecodeError is a ValueError
            raise VBCError(f"{p}: cannot read values ({type(e).__name__}); use a (K, c) .npy file "
                           "or one text line per cage vertex")
    return check_values(F, K, what=f"the values in {p.name}")


def random_colors(K: int, seed: int = 0) -> np.ndarray:
    """K distinct, saturated RGB colors in [0, 1] (golden-ratio hues), shuffled with ``seed``."""
    import colorsys

    from ..training.config import check_seed

    check_seed(seed)
    rng = np.random.default_rng(seed)
    h = (np.arange(K) * 0.618033988749895 + rng.random()) % 1.0
    rng.shuffle(h)
    return np.array([colorsys.hsv_to_rgb(x, 0.85, 0.95) for x in h])


def values_to_colors(F: np.ndarray, cmap: str = "viridis", vrange=None) -> np.ndarray:
    """Map interpolated values (n, c) to RGB(A) colors in [0, 1].

    c = 3 or 4: taken as colors, in [0, 1] or, if they exceed 1, in 0-255; ``vrange`` (the range of
    the cage's values they were interpolated from; default the range of F) decides which. A color
    outside both is an error, not clipped. c = 1: a matplotlib colormap over ``vrange`` (default:
    the data range). Other c: error.
    """
    from ..geometry.cage import real_array

    F = real_array(F, "values")
    if F.ndim == 1:
        F = F[:, None]
    if F.ndim != 2 or len(F) == 0:
        raise VBCError(f"values must be an (n,) or (n, c) array with n >= 1, got shape {F.shape}")
    if not np.isfinite(F).all():
        raise VBCError("values contain NaN or infinite entries; they have no colour")
    if vrange is not None:
        try:
            lo, hi = (float(v) for v in vrange)
        except (TypeError, ValueError):
            raise VBCError(f"vrange must be two numbers (lo, hi), got {vrange!r}")
        if not (np.isfinite(lo) and np.isfinite(hi) and lo <= hi):
            raise VBCError(f"vrange must be two finite numbers with lo <= hi, got {vrange!r}")
        vrange = (lo, hi)
    c = F.shape[1]
    if c in (3, 4):
        lo, hi = vrange if vrange is not None else (float(F.min(initial=0)), float(F.max(initial=0)))
        scale = 255.0 if hi > 1.0 + 1e-9 else 1.0
        tol = 1e-9 * scale  # interpolation's rounding; the rest is clipped below
        if lo < -tol or hi > scale + tol:  # F and vrange are finite (checked above)
            raise VBCError(f"colors must lie in [0, 1] or in 0-255, and these span {lo:g} .. {hi:g}; "
                           "rescale them, give one scalar channel for a colormap, or write a .npy output")
        return np.clip(F / scale, 0, 1)
    if c == 1:
        from matplotlib import colormaps

        if cmap not in colormaps:
            raise VBCError(f"unknown colormap {cmap!r}; use a matplotlib colormap name such as viridis, magma "
                           "or coolwarm (--cmap)")
        lo, hi = vrange if vrange is not None else (float(F.min()), float(F.max()))
        sc = max(abs(lo), abs(hi)) or 1.0  # scaled first: hi - lo overflows near the float64 limit
        t = (F[:, 0] / sc - lo / sc) / (hi / sc - lo / sc) if hi > lo else np.zeros(len(F))
        return colormaps[cmap](np.clip(t, 0, 1))[:, :3]
    raise VBCError(f"values have {c} channels; a mesh carries colors (3 or 4 channels) or one scalar "
                   "mapped to a colormap; write other attributes to a .npy output instead")


def write_values(path, V, F_mesh, values: np.ndarray, cmap: str = "viridis", vrange=None, polygons=None) -> None:
    """Write interpolated values: a mesh file (vertex colors; ``polygons``: the mesh's own faces,
    written instead of F_mesh, as :func:`~vbc.geometry.io.write_mesh` does) or ``.npy`` (the raw
    (n, c) values)."""
    from ..geometry.io import save_npy, write_mesh

    path = Path(path)
    if path.suffix.lower() == ".npy":
        save_npy(path, np.asarray(values))
        return
    write_mesh(path, V, F_mesh, colors=values_to_colors(values, cmap, vrange), polygons=polygons)
