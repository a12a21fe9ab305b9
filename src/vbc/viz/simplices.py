"""Drawing a cage and its virtual simplices (PNG, headless, through :mod:`vbc.viz.render`)."""
from __future__ import annotations

import numpy as np

from ..simplices.virtual import VirtualSimplices
from .render import DEFAULT_VIEW, draw_wire, new_figure, project, save_png, view_rotation

MAX_EDGES_3D = 3000  # 3D: draw about this many simplex edges (evenly thinned)


def plot_simplices(vs: VirtualSimplices, path, vertex: int | None = None, size: int = 720,
                   view: tuple[float, float] = DEFAULT_VIEW) -> None:
    """PNG of the cage with its kept virtual simplices (all, or those incident to ``vertex``).

    2D: the triangles, filled faintly, over the cage polygon. 3D: the tetrahedra's edges (thinned
    to about ``MAX_EDGES_3D``) and the cage's edges, seen from ``view`` = (azimuth, elevation)
    degrees, y up. ``size``: width and height in pixels.
    """
    from matplotlib.collections import PolyCollection

    cage = vs.cage
    S = vs.simplices if vertex is None else vs.simplices[(vs.simplices == vertex).any(1)]
    V = cage.V
    R = view_rotation(*view) if cage.dim == 3 else None
    fig = new_figure((size, size))
    ax = fig.add_axes([0.02, 0.02, 0.96, 0.9])
    if cage.dim == 2:
        ax.add_collection(PolyCollection(V[S], facecolors=(0.2, 0.4, 0.8, 0.04),
                                         edgecolors=(0.2, 0.4, 0.8, 0.35), linewidths=0.5))
    else:
        pairs = np.concatenate([S[:, [i, j]] for i in range(4) for j in range(i + 1, 4)])
        pairs = np.unique(np.sort(pairs, 1), axis=0)
        draw_wire(ax, V, pairs[:: max(1, len(pairs) // MAX_EDGES_3D)], R, colors=[(0.2, 0.4, 0.8, 0.15)],
                  linewidths=0.4)
    draw_wire(ax, V, cage.edges(), R, colors=["k"], linewidths=1.5 if cage.dim == 2 else 0.8)
    P = project(V, R)
    ax.plot(P[:, 0], P[:, 1], "ko", ms=3 if cage.dim == 2 else 1.5)
    if vertex is not None:
        ax.plot(P[vertex, 0], P[vertex, 1], "ro", ms=6)
    lo, hi = P.min(0), P.max(0)
    pad = 0.03 * (hi - lo).max()
    ax.set_xlim(lo[0] - pad, hi[0] + pad)
    ax.set_ylim(lo[1] - pad, hi[1] + pad)
    ax.set_aspect("equal")
    ax.set_axis_off()
    ax.set_title(f"{len(S)} virtual simplices" + ("" if vertex is None else f" at vertex {vertex}"))
    save_png(fig, path)
