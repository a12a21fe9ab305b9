"""Uniform samples inside a cage and in a thin shell just outside it (unit frame)."""
from __future__ import annotations

import numpy as np

from ..errors import VBCError
from .cage import Cage


MAX_DRAW = 50_000_000
"""Most candidate points :func:`sample_inside` draws (or foresees drawing) before it calls the
cage too thin for its margin; with none kept it gives up after 4 million."""


def sample_inside(cage: Cage, n: int, rng: np.random.Generator, min_boundary_dist: float = 0.0,
                  unit: bool = True, return_boundary_dist: bool = False):
    """(n, d) points uniformly distributed inside the cage by rejection from its bounding box.

    ``min_boundary_dist`` (unit frame) drops points closer than that to the boundary. Returns
    unit-frame coordinates unless ``unit=False``; with ``return_boundary_dist``, also each point's
    distance to the boundary (n,) in the unit frame (computed once, for the filter and the caller).
    """
    d = cage.dim
    Vb = cage.boundary_unit[0]  # a separate domain mesh may reach beyond the cage's vertices
    lo, hi = Vb.min(0), Vb.max(0)
    frac = abs(cage.volume()) * cage.norm.scale ** d / np.prod(hi - lo)
    out, dists, have, drawn = [], [], 0, 0
    while have < n:
        if drawn and ((have == 0 and drawn >= 4_000_000) or (have and drawn + (n - have) * drawn / have > MAX_DRAW)):
            where = f"{min_boundary_dist:g} (unit frame) or more away from its boundary" \
                if min_boundary_dist > 0 else "inside it"
            raise VBCError(f"the cage has almost no room {where}: {have:,} of {drawn:,} points drawn in its "
                           f"bounding box qualify and {n:,} are needed; it is too thin or degenerate, thicken "
                           "the cage")
        m = int(max(1024, 1.3 * (n - have) / max(frac, 1e-3)))
        X = lo + (hi - lo) * rng.random((m, d))
        drawn += m
        keep = cage.winding_number_unit(X) > 0.5
        X = X[keep]
        if (min_boundary_dist > 0 or return_boundary_dist) and len(X):
            bd = cage.boundary_distance_unit(X)
            far = bd >= min_boundary_dist
            X = X[far]
            dists.append(bd[far])
        out.append(X)
        have += len(X)
    X = np.concatenate(out)[:n]
    X = X if unit else cage.norm.from_unit(X)
    if return_boundary_dist:
        return X, np.concatenate(dists)[:n]
    return X


def sample_near_outside(cage: Cage, n: int, rng: np.random.Generator, shell: float = 0.05) -> np.ndarray:
    """(n, d) unit-frame points outside the cage within ``shell`` of its bounding box."""
    d = cage.dim
    lo, hi = cage.Vn.min(0) - shell, cage.Vn.max(0) + shell
    out, have = [], 0
    while have < n:
        X = lo + (hi - lo) * rng.random((4 * n, d))
        X = X[cage.winding_number_unit(X) < 0.5]
        out.append(X)
        have += len(X)
    return np.concatenate(out)[:n]
