"""Helpers for figures and the viewer on any coordinate method: display labels, checked evaluation.

The methods themselves (by name, or from model files) come from :mod:`vbc.registry`.
"""
from __future__ import annotations

from collections.abc import Sequence

import numpy as np

from ..coordinates import CoordinateFunction
from ..errors import OutsideError, VBCError


def method_labels(methods: Sequence[CoordinateFunction]) -> list[str]:
    """Display names, made unique (``tv``, ``tv (2)``)."""
    out: list[str] = []
    for m in methods:
        base = str(getattr(m, "name", type(m).__name__)) or type(m).__name__
        label, k = base, 2
        while label in out:
            label, k = f"{base} ({k})", k + 1
        out.append(label)
    return out


def evaluate_checked(coords: CoordinateFunction, X: np.ndarray, what: str = "points",
                     tol: float = 1e-6) -> np.ndarray:
    """W = coords(X) (n, K) float64 after checking that X is inside and W is finite and well-shaped."""
    from ..coordinates import evaluate

    try:
        W = np.asarray(evaluate(coords, X, tol=tol, hint="move them inside the cage"), dtype=np.float64)
    except OutsideError as e:
        raise e.prefixed(f"{what}: ") from None
    K = coords.cage.n_vertices
    if W.shape != (len(X), K):
        raise VBCError(f"{getattr(coords, 'name', 'coordinates')}: returned shape {W.shape}, "
                       f"expected ({len(X)}, {K})")
    if not np.isfinite(W).all():
        raise VBCError(f"{getattr(coords, 'name', 'coordinates')}: returned NaN/inf for some {what}; "
                       "check that they lie strictly inside the cage")
    return W
