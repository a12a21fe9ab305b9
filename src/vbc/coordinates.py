"""The common interface of every coordinate method (VBC models, MVC, harmonic, LBC).

A coordinate function takes points in the cage's own units and returns their generalized
barycentric coordinates, one column per cage vertex in file order.
"""
from __future__ import annotations

from typing import Literal, Protocol

import numpy as np

from .geometry.cage import Cage, check_points


class CoordinateFunction(Protocol):
    """``W = f(X)``: X (n, d) in cage units -> W (n, K) float64."""

    cage: Cage
    name: str

    def __call__(self, X: np.ndarray) -> np.ndarray: ...


OUTSIDE_HINT = "move them inside the cage, or evaluate with outside='nan' (--outside nan) for NaN rows"


def evaluate(coords: CoordinateFunction, X, outside: Literal["error", "nan"] = "error",
             tol: float = 1e-7, hint: str = OUTSIDE_HINT) -> np.ndarray:
    """Evaluate ``coords`` at X (n, d) after checking that the points are inside the cage.

    ``outside="error"`` raises :class:`vbc.errors.OutsideError` naming the outside points (the
    message ends with ``hint``); ``outside="nan"`` returns NaN rows for them. Returns (n, K).
    """
    if not (isinstance(tol, (int, float)) and not isinstance(tol, bool) and 0 <= tol <= 1e-2):
        from .errors import VBCError

        raise VBCError(f"tol must be a distance in [0, 0.01] of the cage's size, got {tol!r}")
    X = check_points(X, coords.cage.dim)
    if outside == "error":
        coords.cage.require_inside(X, tol, hint=hint)
        return coords(X)
    if outside != "nan":
        from .errors import VBCError

        raise VBCError(f"outside={outside!r}: use 'error' or 'nan'")
    from .errors import OutsideError

    inside = np.flatnonzero(coords.cage.contains(X, tol))
    W = np.full((len(X), coords.cage.n_vertices), np.nan)
    if inside.size:
        try:
            W[inside] = coords(X[inside])
        except OutsideError as e:  # the method's own inside test is stricter at a few points
            bad = np.zeros(inside.size, bool)
            bad[np.asarray(e.indices, dtype=np.int64)] = True
            if (~bad).any():
                W[inside[~bad]] = coords(X[inside[~bad]])
    return W
