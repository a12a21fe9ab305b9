"""Figures (PNG, headless): coordinate heat maps, rest-vs-deformed meshes, TV density.

- :func:`plot_coords` draws the coordinate functions of chosen cage vertices, one row per vertex
  and one column per method (paper Fig. 7 and 16 in 2D: heat maps over the cage interior with the
  cage drawn; Fig. 11 in 3D: the function painted on the interior mesh, or without a mesh heat
  maps on the cage's mid-slice across its thinnest axis; ``vbc compare`` draws its figure so).
- :func:`plot_deformed` draws the rest mesh and cage beside the mesh deformed by each method,
  ``mesh' = W @ cage'``.
- :func:`plot_tv_density` draws the TV energy density of a 2D model (paper Fig. 7).

Colours of coordinates (:func:`coord_norm`, :func:`coord_cmap`): a diverging map centred on 0
(white), symmetric range, shared by all panels, so that negative coordinates (mean value
coordinates in concave cages) show in blue. Drawing goes through :mod:`vbc.viz.render`.
"""
from __future__ import annotations

from collections.abc import Sequence

import numpy as np

from ..coordinates import CoordinateFunction
from ..errors import VBCError
from ..geometry.io import Mesh
from .methods import evaluate_checked, method_labels
from .render import (DEFAULT_VIEW, decimate, draw_mesh, draw_wire, new_figure, project, save_png,
                     view_rotation)

PANEL_PX = 300  # default panel size (pixels)
COLORBAR_PX = 80  # colour-bar strip on the right of plot_coords
CMAP = "RdBu_r"  # coordinates: diverging, white at 0
TV_CMAP = "magma"  # TV density: sequential, from 0
HIGHLIGHT = "lime"  # ring around the plotted cage vertex


MAX_RESOLUTION = 4096
"""Most heat-map pixels along a side: 3,000 took 66 s and 1.5 GB on 2 cores (``plot tv``)."""


def default_size(n_cols: int, n_rows: int, colorbar: bool) -> tuple[int, int]:
    """Figure size in pixels used when none is given: 300 px panels (+ 80 px colour bar)."""
    return n_cols * PANEL_PX + (COLORBAR_PX if colorbar else 0), n_rows * PANEL_PX


def coord_norm(values: np.ndarray):
    """The colour norm of coordinate values: symmetric about 0 over the finite ``values``.

    Returns ``(norm, vmin, vmax)``: a ``matplotlib.colors.Normalize`` of [-s, s], s = max |value|,
    and the range of the finite values.
    """
    from matplotlib.colors import Normalize

    finite = np.asarray(values, dtype=np.float64)
    finite = finite[np.isfinite(finite)]
    if finite.size == 0:
        raise VBCError("no finite coordinate values to plot; check the cage and the method")
    vmin, vmax = float(finite.min()), float(finite.max())
    span = max(abs(vmin), abs(vmax), 1e-12)
    return Normalize(-span, span), vmin, vmax


def coord_cmap():
    """The colormap of coordinate values (``CMAP``); NaN (outside the cage) transparent."""
    import matplotlib

    return matplotlib.colormaps[CMAP].with_extremes(bad=(1, 1, 1, 0))


def _figure(size: tuple[int, int]):
    w, h = (int(s) for s in size)
    if w < 64 or h < 64 or w > 16384 or h > 16384:
        raise VBCError(f"--size {w}x{h}: each side must be between 64 and 16384 pixels")
    return new_figure((w, h))


def _panel_axes(fig, n_cols, n_rows, right_px, size):
    """A grid of axes filling the figure minus a right strip of ``right_px`` pixels."""
    w, h = size
    if (w - right_px) / n_cols < 32:
        raise VBCError(f"--size {w}x{h}: too narrow for {n_cols} panel(s) beside the {right_px}-pixel colour bar; "
                       f"use a width of at least {right_px + 32 * n_cols}")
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


def _colorbar(fig, mappable, size, **kw):
    w = size[0]
    cax = fig.add_axes([1.0 - 0.8 * COLORBAR_PX / w, 0.1, 0.15 * COLORBAR_PX / w, 0.8])
    fig.colorbar(mappable, cax=cax, **kw)
    cax.tick_params(labelsize=7)


def _check_vertices(vertices: Sequence[int], K: int) -> list[int]:
    vertices = [int(v) for v in vertices]
    if not vertices:
        raise VBCError("--vertices: give at least one cage vertex index, e.g. --vertices 0,5,9")
    bad = [v for v in vertices if not 0 <= v < K]
    if bad:
        raise VBCError(f"--vertices {','.join(map(str, bad))}: out of range; the cage has {K} vertices "
                       f"(0..{K - 1})")
    return vertices


def heat_grid(cage, resolution: int, margin: float = 2e-4):
    """Pixel-centre grid of a heat map: the cage's bounding box (2D) or its mid-slice across the
    thinnest axis (3D), 2% padding, ``resolution`` pixels along the longer side.

    Returns
    -------
    X : (ny * nx, d) float64 pixel centres, user units (row-major, y then x)
    mask : (ny * nx,) bool, pixels inside the cage farther than ``margin`` (unit frame) from its boundary
    shape : (ny, nx)
    extent : (x0, x1, y0, y1) of the image, for ``imshow``
    axes : (a, b) the world axes along the image's x and y
    """
    from ..training.config import check_int

    check_int("resolution", resolution, 2, MAX_RESOLUTION, "--resolution")
    lo, hi = cage.V.min(0), cage.V.max(0)
    thin = int(np.argmin(hi - lo)) if cage.dim == 3 else None
    a, b = (k for k in range(cage.dim) if k != thin)
    pad = 0.02 * (hi - lo).max()
    lo2, hi2 = lo[[a, b]] - pad, hi[[a, b]] + pad
    step = (hi2 - lo2).max() / resolution
    nx, ny = (max(1, int(np.ceil((hi2[i] - lo2[i]) / step))) for i in range(2))
    xs = lo2[0] + (np.arange(nx) + 0.5) * step
    ys = lo2[1] + (np.arange(ny) + 0.5) * step
    A, B = np.meshgrid(xs, ys)
    X = np.zeros((A.size, cage.dim))
    X[:, a], X[:, b] = A.ravel(), B.ravel()
    if thin is not None:
        X[:, thin] = 0.5 * (lo[thin] + hi[thin])
    Xn = cage.norm.to_unit(X)
    mask = cage.contains_unit(Xn)
    if mask.any():
        mask[mask] = cage.boundary_distance_unit(Xn[mask]) > margin
    extent = (lo2[0], lo2[0] + nx * step, lo2[1], lo2[1] + ny * step)
    return X, mask, (ny, nx), extent, (a, b)


def _draw_cage(ax, V, E, R=None, lw=1.2, alpha=1.0):
    draw_wire(ax, V, E, R, colors=[(0, 0, 0, alpha)], linewidths=lw)
    P = project(V, R)
    ax.plot(P[:, 0], P[:, 1], "o", color=(0, 0, 0, alpha), ms=2.5 if V.shape[1] == 2 else 1.5)


def _ring(ax, p) -> None:
    ax.plot(p[0], p[1], "o", ms=8, mfc="none", mec=HIGHLIGHT, mew=2)


def plot_coords(methods: Sequence[CoordinateFunction], vertices: Sequence[int], path,
                mesh: Mesh | None = None, size: tuple[int, int] | None = None,
                resolution: int = 200, view: tuple[float, float] = DEFAULT_VIEW,
                max_faces: int = 20000, labels: Sequence[str] | None = None) -> dict:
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
        Interior mesh. 2D: drawn over the heat maps. 3D: the functions are painted on it; without
        it, heat maps on the mid-slice across the cage's thinnest axis.
    size : (width, height) pixels, optional
        Default ``default_size(len(methods), len(vertices), colorbar=True)``.
    resolution : int
        Heat maps: pixels along the longer side.
    view : (azimuth, elevation) degrees
        3D camera (y up), see :func:`vbc.viz.render.parse_view`.
    max_faces : int
        3D: bigger meshes are decimated for drawing (the values are evaluated on the full mesh).
    labels : sequence of str, optional
        Column titles; default the methods' names (made unique).

    Returns
    -------
    dict with ``size``, ``range`` (min, max of the plotted values), ``methods`` (labels) and
    ``vertices``.
    """
    if not methods:
        raise VBCError("no coordinate method to plot")
    cage = methods[0].cage
    K, dim = cage.n_vertices, cage.dim
    vertices = _check_vertices(vertices, K)
    from ..training.config import check_int

    # both, whichever the figure draws (a heat map or a painted mesh): a typo is refused either way
    check_int("resolution", resolution, 2, MAX_RESOLUTION, "--resolution")
    check_int("max_faces", max_faces, 1, None, "--max-faces")
    labels = list(labels) if labels is not None else method_labels(methods)
    if mesh is not None and mesh.V.shape[1] != dim:
        raise VBCError(f"the mesh is {mesh.V.shape[1]}D but the cage is {dim}D; pass a mesh of the cage")
    size = tuple(size) if size else default_size(len(methods), len(vertices), colorbar=True)
    painted = dim == 3 and mesh is not None

    if painted:
        vals = [evaluate_checked(m, mesh.V, "mesh vertices")[:, vertices] for m in methods]
    else:
        X, mask, shape, extent, (a, b) = heat_grid(cage, resolution)
        vals = []
        for m in methods:
            Z = np.full((len(X), len(vertices)), np.nan)
            if mask.any():
                Z[mask] = np.asarray(m(X[mask]), dtype=np.float64)[:, vertices]
            vals.append(Z)
    norm, vmin, vmax = coord_norm(np.concatenate([v.ravel() for v in vals]))
    span = norm.vmax
    cmap = coord_cmap()

    fig = _figure(size)
    axes = _panel_axes(fig, len(methods), len(vertices), COLORBAR_PX, size)
    if painted:
        R = view_rotation(*view)
        dec = decimate(mesh.V, mesh.F, max_faces)
        P = project(np.concatenate([mesh.V, cage.V]), R)
        lo, hi = P.min(0), P.max(0)
        pad = 0.03 * (hi - lo).max()
    for c, (lab, Z) in enumerate(zip(labels, vals)):
        for r, v in enumerate(vertices):
            ax = axes[r, c]
            if painted:
                draw_mesh(ax, dec.apply(mesh.V), dec.F, R, color=cmap(norm(dec.apply(Z[:, r]))))
                _draw_cage(ax, cage.V, cage.edges(), R, lw=0.6, alpha=0.35)
                _ring(ax, project(cage.V[[v]], R)[0])
                ax.set_xlim(lo[0] - pad, hi[0] + pad)
                ax.set_ylim(lo[1] - pad, hi[1] + pad)
            else:
                img = Z[:, r].reshape(shape)
                ax.imshow(img, origin="lower", extent=extent, cmap=cmap, norm=norm, interpolation="nearest")
                if np.nanmin(img) < -1e-3 * span:  # real negative lobes, not round-off
                    ax.contour(img, levels=[-1e-4 * span], colors="k", linewidths=0.6, linestyles="dashed",
                               origin="lower", extent=extent)
                if dim == 2:
                    if mesh is not None:
                        ax.triplot(mesh.V[:, 0], mesh.V[:, 1], mesh.F, color=(0, 0, 0, 0.12), lw=0.3)
                    _draw_cage(ax, cage.V, cage.edges())
                _ring(ax, cage.V[v, [a, b]])
                ax.set_xlim(extent[0], extent[1])
                ax.set_ylim(extent[2], extent[3])
            ax.set_title(f"{lab}  vertex {v}", fontsize=9)
    from matplotlib.cm import ScalarMappable

    _colorbar(fig, ScalarMappable(norm=norm, cmap=cmap), size)
    save_png(fig, path)
    return {"size": list(size), "range": [vmin, vmax], "methods": labels, "vertices": vertices}


def deform_mesh(coords: CoordinateFunction, mesh: Mesh, cage_deformed: np.ndarray) -> np.ndarray:
    """``mesh' = W @ cage'`` with ``W = coords(mesh.V)`` (n, K)."""
    V2 = coords.cage.with_vertices(cage_deformed)
    return evaluate_checked(coords, mesh.V, "mesh vertices") @ V2


def plot_deformed(methods: Sequence[CoordinateFunction], mesh: Mesh, cage_deformed: np.ndarray, path,
                  size: tuple[int, int] | None = None, view: tuple[float, float] = DEFAULT_VIEW,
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
    view : (azimuth, elevation) degrees
        3D camera (y up), see :func:`vbc.viz.render.parse_view`.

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
    from ..training.config import check_int

    check_int("max_faces", max_faces, 1, None, "--max-faces")  # a 2D figure draws every face; a typo still is one
    deformed = [deform_mesh(m, mesh, Vc2) for m in methods]
    size = tuple(size) if size else default_size(1 + len(methods), 1, colorbar=False)
    fig = _figure(size)
    axes = _panel_axes(fig, 1 + len(methods), 1, 0, size)[0]
    panels = [("rest", mesh.V, cage.V)] + [(f"{lab} deformed", D, Vc2) for lab, D in zip(labels, deformed)]
    R = view_rotation(*view) if dim == 3 else None
    dec = decimate(mesh.V, mesh.F, max_faces) if dim == 3 else None
    allP = project(np.concatenate([mesh.V, cage.V, Vc2] + deformed), R)
    lo, hi = allP.min(0), allP.max(0)
    pad = 0.03 * (hi - lo).max()
    E = cage.edges()
    for ax, (title, MV, CV) in zip(axes, panels):
        if dim == 2:
            draw_mesh(ax, MV, mesh.F, color=(0.55, 0.65, 0.85), alpha=0.6)
            if CV is not cage.V:
                draw_wire(ax, cage.V, E, colors=["0.6"], linewidths=0.8, linestyles="dashed")
            _draw_cage(ax, CV, E)
        else:
            draw_mesh(ax, dec.apply(MV), dec.F, R)
            _draw_cage(ax, CV, E, R, lw=0.6, alpha=0.4)
        ax.set_xlim(lo[0] - pad, hi[0] + pad)
        ax.set_ylim(lo[1] - pad, hi[1] + pad)
        ax.set_title(title, fontsize=9)
    save_png(fig, path)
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
    randomly initialized field ``before`` (if given) beside the trained ``model``.

    Returns
    -------
    dict with ``size``, ``panels``, ``vmax`` (top of the shared colour scale: the 99th percentile
    of the density, unit frame) and ``tv`` (per panel, the density summed over the pixels inside
    times the pixel area, unit frame).
    """
    cage = model.cage
    if cage.dim != 2:
        raise VBCError("plot tv draws 2D cages only; for 3D use plot coords with --mesh")
    models = ([("random initialization", before)] if before is not None else []) + [("trained", model)]
    size = size or default_size(len(models), 1, True)
    X, mask, shape, extent, _ = heat_grid(cage, resolution)
    pixel_area = ((extent[1] - extent[0]) / shape[1] * cage.norm.scale) ** 2
    dens = [np.full(len(X), np.nan) for _ in models]
    for d, (_, m) in zip(dens, models):
        d[mask] = tv_density(m, X[mask])
    vmax = float(np.nanpercentile(np.concatenate([d[mask] for d in dens]), 99)) or 1.0
    tv = [float(np.nansum(d) * pixel_area) for d in dens]
    fig = _figure(size)
    axes = _panel_axes(fig, len(models), 1, COLORBAR_PX, size)
    im = None
    for c, ((title, _), d, e) in enumerate(zip(models, dens, tv)):
        ax = axes[0, c]
        im = ax.imshow(d.reshape(shape), origin="lower", extent=extent, cmap=TV_CMAP, vmin=0, vmax=vmax,
                       interpolation="nearest")
        draw_wire(ax, cage.V, cage.edges(), colors=["w"], linewidths=1.0)
        ax.set_xlim(extent[0], extent[1])
        ax.set_ylim(extent[2], extent[3])
        ax.set_title(f"{title}: TV {e:.3g}", fontsize=9)
    _colorbar(fig, im, size, label="sum_i |grad W_i| (unit frame)")
    save_png(fig, path)
    return {"size": list(size), "panels": len(models), "vmax": vmax, "tv": tv}
