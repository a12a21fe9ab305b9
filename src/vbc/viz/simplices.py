"""Drawing a cage and its virtual simplices (matplotlib, Agg backend, headless)."""
from __future__ import annotations

import numpy as np

from ..geometry.io import atomic_path
from ..simplices.virtual import VirtualSimplices


def plot_simplices(vs: VirtualSimplices, path, vertex: int | None = None, dpi: int = 120) -> None:
    """PNG of the cage with its kept virtual simplices (all, or those incident to ``vertex``)."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    cage = vs.cage
    S = vs.simplices if vertex is None else vs.simplices[(vs.simplices == vertex).any(1)]
    V = cage.V
    fig = plt.figure(figsize=(6, 6))
    if cage.dim == 2:
        ax = fig.add_subplot(111)
        from matplotlib.collections import PolyCollection

        ax.add_collection(PolyCollection(V[S], facecolors=(0.2, 0.4, 0.8, 0.04),
                                         edgecolors=(0.2, 0.4, 0.8, 0.35), linewidths=0.5))
        loop = np.append(cage.F[:, 0], cage.F[0, 0])
        ax.plot(V[loop, 0], V[loop, 1], "k-", lw=1.5)
        ax.plot(V[:, 0], V[:, 1], "ko", ms=3)
        if vertex is not None:
            ax.plot(V[vertex, 0], V[vertex, 1], "ro", ms=6)
        ax.set_aspect("equal")
    else:
        ax = fig.add_subplot(111, projection="3d")
        E = cage.edges()
        for a, b in E:
            ax.plot(*V[[a, b]].T, "k-", lw=0.8)
        pairs = np.concatenate([S[:, [i, j]] for i in range(4) for j in range(i + 1, 4)])
        pairs = np.unique(np.sort(pairs, 1), axis=0)
        for a, b in pairs[:: max(1, len(pairs) // 3000)]:
            ax.plot(*V[[a, b]].T, color=(0.2, 0.4, 0.8, 0.15), lw=0.4)
        if vertex is not None:
            ax.scatter(*V[vertex], color="r", s=30)
        ax.set_box_aspect(np.ptp(V, axis=0))
    ax.set_axis_off()
    ax.set_title(f"{len(S)} virtual simplices" + ("" if vertex is None else f" at vertex {vertex}"))
    with atomic_path(path) as tmp:
        fig.savefig(tmp, dpi=dpi, bbox_inches="tight", format="png")
    plt.close(fig)
