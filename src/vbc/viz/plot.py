"""Figures (PNG, matplotlib Agg, headless): coordinate heat maps and rest-vs-deformed meshes.

- :func:`plot_coords` draws the coordinate functions of chosen cage vertices, one row per vertex
  and one column per method (paper Fig. 7 and 16 in 2D: heat maps over the cage interior with the
  cage drawn; Fig. 11 in 3D: the function painted on the interior mesh).
- :func:`plot_deformed` draws the rest mesh and cage beside the mesh deformed by each method,
  ``mesh' = W @ cage'``.

Colours: a diverging map centred on 0 (white), symmetric range, shared by all panels, so that
negative coordinates (mean value coordinates in concave cages) show in blue.
"""
from __future__ import annotations

from collections.abc import Sequence

import numpy as np

from ..coordinates import CoordinateFunction
from ..errors import VBCError
from ..geometry.io import Mesh, atomic_path
from .methods import evaluate_checked, method_labels

PANEL_PX = 300  # default panel size (pixels)
COLORBAR_PX = 80  # colour-bar strip on the right of plot_coords
DPI = 100
CMAP = "RdBu_r"


def default_size(n_cols: int, n_rows: int, colorbar: bool) -> tuple[int, int]:
    """Figure size in pixels used when none is given: 300 px panels (+ 80 px colour bar)."""
    return n_cols * PANEL_PX + (COLORBAR_PX if colorbar else 0), n_rows * PANEL_PX


def _figure(size: tuple[int, int]):
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    w, h = (int(s) for s in size)
    if w < 64 or h < 64 or w > 16384 or h > 16384:
        raise VBCError(f"--size {w}x{h}: each side must be between 64 and 16384 pixels")
    return plt.figure(figsize=(w / DPI, h / DPI), dpi=DPI), plt


def _save(fig, plt, path) -> None:
    try:
        with atomic_path(path) as tmp:
            fig.savefig(tmp, dpi=DPI, format="png")
    finally:
        plt.close(fig)


def _panel_axes(fig, n_cols, n_rows, right_px, size):
    """A grid of axes filling the figure minus a right strip of ``right_px`` pixels."""
    w, h = size
    avail = 1.0 - right_px / w
    axes = np.empty((n_rows, n_cols), dtype=object)
    pw, ph = avail / n_cols, 1.0 / n_rows
    for r in range(n_rows):
        for c in range(n_cols):
            ax = fig.add_axes([c * pw + 0.01 * pw, 1.0 - (r + 1) * ph + 0.02 * ph, 0.98 * pw, 0.88 * ph])
            ax.set_axis_off()
            ax.set_aspect("equal", adjustable="box")
            axes[r, c] = ax
    return axes


def _check_vertices(vertices: Sequence[int], K: int) -> list[int]:
    vertices = [int(v) for v in vertices]
    if not vertices:
        raise VBCError("--vertices: give at least one cage vertex index, e.g. --vertices 0,5,9")
    bad = [v for v in vertices if not 0 <= v < K]
    if bad:
        raise VBCError(f"--vertices {','.join(map(str, bad))}: out of range; the cage has {K} vertices "
                       f"(0..{K - 1})")
    return vertices


def _loop(cage) -> np.ndarray:
    return np.append(cage.F[:, 0], cage.F[0, 0])


def _grid_inside(cage, resolution: int, margin: float = 2e-4):
    """Pixel-centre grid over the cage's bounding box and the mask of points well inside."""
    lo, hi = cage.V.min(0), cage.V.max(0)
    ext = hi - lo
    pad = 0.02 * ext.max()
    lo, hi = lo - pad, hi + pad
    step = (hi - lo).max() / resolution
    nx, ny = (int(np.ceil((hi[i] - lo[i]) / step)) for i in range(2))
    xs = lo[0] + (np.arange(nx) + 0.5) * step
    ys = lo[1] + (np.arange(ny) + 0.5) * step
    X = np.stack(np.meshgrid(xs, ys), -1).reshape(-1, 2)
    Xn = cage.norm.to_unit(X)
    mask = cage.contains_unit(Xn) & (cage.boundary_distance_unit(Xn) > margin)
    extent = (lo[0], lo[0] + nx * step, lo[1], lo[1] + ny * step)
    return X, mask, (ny, nx), extent


def plot_coords(methods: Sequence[CoordinateFunction], vertices: Sequence[int], path,
                mesh: Mesh | None = None, size: tuple[int, int] | None = None,
                resolution: int = 200, view: tuple[float, float] = (-35.0, 20.0),
                max_faces: int = 20000) -> dict:
    """PNG of the coordinate functions of cage ``vertices`` for each of ``methods``.

    Parameters
    ----------
    methods : sequence of CoordinateFunction
        All on the same cage; one column each.
    vertices : sequence of int
        Cage vertex indices (file order); one row each.
    path : path
        Output PNG, written atomically.
    mesh : Mesh, optional
        Interior mesh. 2D: drawn over the heat maps. 3D: required, the functions are painted on it.
    size : (width, height) pixels, optional
        Default ``default_size(len(methods), len(vertices), colorbar=True)``.
    resolution : int
        2D: heat-map pixels along the cage's longer side.
    view : (azimuth, elevation) degrees
        3D camera (y up).
    max_faces : int
        3D: bigger meshes are decimated for drawing (the values are evaluated on the full mesh).

    Returns
    -------
    dict with ``size``, ``range`` (min, max of the plotted values) and ``methods`` (labels).
    """
    from matplotlib.colors import Normalize

    if not methods:
        raise VBCError("no coordinate method to plot")
    cage = methods[0].cage
    K, dim = cage.n_vertices, cage.dim
    vertices = _check_vertices(vertices, K)
    labels = method_labels(methods)
    if dim == 3 and mesh is None:
        raise VBCError("3D coordinates are painted on an interior mesh; pass --mesh MESH")
    if mesh is not None and mesh.V.shape[1] != dim:
        raise VBCError(f"the mesh is {mesh.V.shape[1]}D but the cage is {dim}D; pass a mesh of the cage")
    size = tuple(size) if size else default_size(len(methods), len(vertices), colorbar=True)

    if dim == 2:
        X, mask, shape, extent = _grid_inside(cage, resolution)
        vals = []
        for m in methods:
            W = np.asarray(m(X[mask]), dtype=np.float64)[:, vertices]
            Z = np.full((len(X), len(vertices)), np.nan)
            Z[mask] = W
            vals.append(Z)
    else:
        vals = [evaluate_checked(m, mesh.V, "mesh vertices")[:, vertices] for m in methods]
    finite = np.concatenate([v[np.isfinite(v)] for v in vals])
    if finite.size == 0:
        raise VBCError("no finite coordinate values to plot; check the cage and the method")
    vmin, vmax = float(finite.min()), float(finite.max())
    span = max(abs(vmin), abs(vmax), 1e-12)
    norm = Normalize(-span, span)

    import matplotlib

    fig, plt = _figure(size)
    cmap = matplotlib.colormaps[CMAP].with_extremes(bad=(1, 1, 1, 0))
    axes = _panel_axes(fig, len(methods), len(vertices), COLORBAR_PX, size)
    if dim == 3:
        from .render import draw_mesh, draw_wire, project, view_rotation

        R = view_rotation(*view)
        P = project(np.concatenate([mesh.V, cage.V]), R)
        lo, hi = P.min(0), P.max(0)
    for c, (lab, Z) in enumerate(zip(labels, vals)):
        for r, v in enumerate(vertices):
            ax = axes[r, c]
            if dim == 2:
                img = Z[:, r].reshape(shape)
                ax.imshow(img, origin="lower", extent=extent, cmap=cmap, norm=norm,
                          interpolation="nearest")
                if np.nanmin(img) < -1e-3 * span:  # real negative lobes, not round-off
                    ax.contour(img, levels=[-1e-4 * span], colors="k", linewidths=0.6, linestyles="dashed",
                               origin="lower", extent=extent)
                if mesh is not None:
                    ax.triplot(mesh.V[:, 0], mesh.V[:, 1], mesh.F, color=(0, 0, 0, 0.12), lw=0.3)
                loop = _loop(cage)
                ax.plot(cage.V[loop, 0], cage.V[loop, 1], "k-", lw=1.2)
                ax.plot(cage.V[:, 0], cage.V[:, 1], "ko", ms=2.5)
                ax.plot(cage.V[v, 0], cage.V[v, 1], "o", ms=8, mfc="none", mec="lime", mew=2)
                ax.set_xlim(extent[0], extent[1])
                ax.set_ylim(extent[2], extent[3])
            else:
                draw_mesh(ax, mesh.V, mesh.F, R, vertex_values=Z[:, r], cmap=cmap, norm=norm,
                          max_faces=max_faces)
                draw_wire(ax, cage.V, cage.edges(), R, colors=[(0, 0, 0, 0.35)], linewidths=0.6)
                p = project(cage.V[[v]], R)[0]
                ax.plot(p[0], p[1], "o", ms=8, mfc="none", mec="lime", mew=2)
                pad = 0.03 * (hi - lo).max()
                ax.set_xlim(lo[0] - pad, hi[0] + pad)
                ax.set_ylim(lo[1] - pad, hi[1] + pad)
            ax.set_title(f"{lab}  vertex {v}", fontsize=9)
    w, h = size
    cax = fig.add_axes([1.0 - 0.8 * COLORBAR_PX / w, 0.1, 0.15 * COLORBAR_PX / w, 0.8])
    from matplotlib.cm import ScalarMappable

    fig.colorbar(ScalarMappable(norm=norm, cmap=cmap), cax=cax)
    cax.tick_params(labelsize=7)
    _save(fig, plt, path)
    return {"size": list(size), "range": [vmin, vmax], "methods": labels, "vertices": vertices}


def deform_mesh(coords: CoordinateFunction, mesh: Mesh, cage_deformed: np.ndarray) -> np.ndarray:
    """``mesh' = W @ cage'`` with ``W = coords(mesh.V)`` (n, K)."""
    V2 = coords.cage.with_vertices(cage_deformed)
    return evaluate_checked(coords, mesh.V, "mesh vertices") @ V2


def plot_deformed(methods: Sequence[CoordinateFunction], mesh: Mesh, cage_deformed: np.ndarray, path,
                  size: tuple[int, int] | None = None, view: tuple[float, float] = (-35.0, 20.0),
                  max_faces: int = 20000) -> dict:
    """PNG of the rest mesh and cage beside the mesh deformed by each method.

    Parameters
    ----------
    methods : sequence of CoordinateFunction
        All on the same (rest) cage.
    mesh : Mesh
        The interior mesh at rest.
    cage_deformed : (K, d) float64
        The deformed cage vertices, same count and order as the rest cage.
    size : (width, height) pixels, optional
        Default ``default_size(1 + len(methods), 1, colorbar=False)``.

    Returns
    -------
    dict with ``size``, ``methods`` and ``max_displacement`` (per method, cage units).
    """
    if not methods:
        raise VBCError("no coordinate method to plot")
    cage = methods[0].cage
    dim = cage.dim
    if mesh.V.shape[1] != dim:
        raise VBCError(f"the mesh is {mesh.V.shape[1]}D but the cage is {dim}D; pass a mesh of the cage")
    Vc2 = cage.with_vertices(cage_deformed)
    labels = method_labels(methods)
    deformed = [deform_mesh(m, mesh, Vc2) for m in methods]
    size = tuple(size) if size else default_size(1 + len(methods), 1, colorbar=False)
    fig, plt = _figure(size)
    axes = _panel_axes(fig, 1 + len(methods), 1, 0, size)[0]
    panels = [("rest", mesh.V, cage.V)] + [(f"{lab} deformed", D, Vc2) for lab, D in zip(labels, deformed)]
    if dim == 3:
        from .render import draw_mesh, draw_wire, project, view_rotation

        R = view_rotation(*view)
        allP = project(np.concatenate([mesh.V, cage.V, Vc2] + deformed), R)
    else:
        allP = np.concatenate([mesh.V, cage.V, Vc2] + deformed)
    lo, hi = allP.min(0), allP.max(0)
    pad = 0.03 * (hi - lo).max()
    for ax, (title, MV, CV) in zip(axes, panels):
        if dim == 2:
            from matplotlib.collections import PolyCollection

            ax.add_collection(PolyCollection(MV[mesh.F], facecolors=(0.55, 0.65, 0.85, 0.6),
                                             edgecolors=(0.1, 0.15, 0.3, 0.5), linewidths=0.3))
            if CV is not cage.V:
                loop = _loop(cage)
                ax.plot(cage.V[loop, 0], cage.V[loop, 1], "--", color="0.6", lw=0.8)
            loop = _loop(cage)
            ax.plot(CV[loop, 0], CV[loop, 1], "k-", lw=1.2)
            ax.plot(CV[:, 0], CV[:, 1], "ko", ms=2.5)
        else:
            draw_mesh(ax, MV, mesh.F, R, max_faces=max_faces)
            draw_wire(ax, CV, cage.edges(), R, colors=[(0, 0, 0, 0.4)], linewidths=0.6)
        ax.set_xlim(lo[0] - pad, hi[0] + pad)
        ax.set_ylim(lo[1] - pad, hi[1] + pad)
        ax.set_title(title, fontsize=9)
    _save(fig, plt, path)
    disp = [float(np.linalg.norm(D - mesh.V, axis=1).max()) for D in deformed]
    return {"size": list(size), "methods": labels, "max_displacement": dict(zip(labels, disp))}


def tv_density(model, X: np.ndarray, h: float = 2.5e-3) -> np.ndarray:
    """sum_i |grad W_i| at 2D points X (n, 2) (user units), central differences of spacing h
    (unit frame) on the exact (unmollified) field; stencil points outside the cage use one side."""
    import torch

    from ..energies.smoothness import fd_gradient

    cage = model.cage
    xn = torch.as_tensor(cage.norm.to_unit(X), dtype=torch.float32)

    def ev(p):
        with torch.no_grad():
            W, cov = model.coords_unit(p)
        return W, cov

    out = []
    for s in range(0, len(xn), 20000):
        g = fd_gradient(ev, xn[s:s + 20000], h, "axes")
        out.append((g.norm().sum(1) * g.ok).numpy())
    return np.concatenate(out) if out else np.zeros(0)


def plot_tv_density(model, path, before=None, size=None, resolution: int = 200) -> dict:
    """Heat maps of the TV energy density sum_i |grad W_i| of a 2D model (paper Fig. 7): the
    randomly initialized field ``before`` (if given) beside the trained ``model``."""
    cage = model.cage
    if cage.dim != 2:
        raise VBCError("plot tv draws 2D cages only; for 3D use plot coords with --mesh")
    models = ([("random initialization", before)] if before is not None else []) + [("trained", model)]
    size = size or default_size(len(models), 1, True)
    X, mask, shape, extent = _grid_inside(cage, resolution)
    dens = [np.full(len(X), np.nan) for _ in models]
    for d, (_, m) in zip(dens, models):
        d[mask] = tv_density(m, X[mask])
    vmax = float(np.nanpercentile(np.concatenate([d[mask] for d in dens]), 99)) or 1.0
    fig, plt = _figure(size)
    axes = _panel_axes(fig, len(models), 1, COLORBAR_PX, size)
    loop = _loop(cage)
    im = None
    for c, ((title, _), d) in enumerate(zip(models, dens)):
        ax = axes[0, c]
        im = ax.imshow(d.reshape(shape), origin="lower", extent=extent, cmap="magma", vmin=0, vmax=vmax,
                       interpolation="nearest")
        ax.plot(cage.V[loop, 0], cage.V[loop, 1], "w-", lw=1)
        ax.set_title(f"{title}: TV {np.nansum(d) * ((extent[1] - extent[0]) / shape[1] * cage.norm.scale) ** 2:.3g}",
                     fontsize=9)
    cax = fig.add_axes([1 - (COLORBAR_PX - 20) / size[0], 0.1, 15 / size[0], 0.8])
    fig.colorbar(im, cax=cax, label="sum_i |grad W_i| (unit frame)")
    _save(fig, plt, path)
    return {"size": list(size), "panels": len(models)}
