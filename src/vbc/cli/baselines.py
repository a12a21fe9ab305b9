"""``vbc coords`` (classical coordinates of points) and ``vbc compare`` (metrics side by side)."""
from __future__ import annotations

from pathlib import Path

from .. import registry
from .common import (Timer, add_output_flags, check_output_path, emit_json, parse_int_list, progress,
                     spinner, warn_if_float32_is_coarse)


def register(sub) -> None:
    p = sub.add_parser("coords", help="mean value / harmonic / local barycentric coordinates of points",
                       description="Compute classical generalized barycentric coordinates of points "
                                   "and write them as an N x K .npy (columns in cage-file vertex order).")
    p.add_argument("method", choices=registry.method_names())
    p.add_argument("cage", help="2D cage (.txt/.obj) or 3D cage (.obj/.off/.ply/.stl)")
    p.add_argument("points", help="points (.npy N x d, or text 'x y [z]' lines) in cage units")
    p.add_argument("-o", "--output", required=True, help="output weights .npy (N x K)")
    p.add_argument("--outside", choices=("error", "nan"), default="error",
                   help="points outside the cage: fail (default) or give NaN rows")
    p.add_argument("--h", type=float, default=None, metavar="H",
                   help="harmonic/lbc: interior mesh edge length in unit-box units "
                        "(default 0.02 2D / 0.05 3D)")
    p.add_argument("--float64", action="store_true", help="write float64 (default float32)")
    add_output_flags(p)
    p.set_defaults(func=run_coords)

    q = sub.add_parser("compare", help="metrics of every coordinate method side by side, plus a figure",
                       description="Sample every method at the vertices of one fine reference mesh of "
                                   "the cage interior and report constraint violations, Dirichlet "
                                   "energy, total variation, locality (and ARAP with --deformed); "
                                   "draw the coordinate functions of the same cage vertices.")
    q.add_argument("cage")
    q.add_argument("--methods", default="mvc,harmonic,lbc",
                   help="comma-separated coordinate methods, e.g. mvc,harmonic,lbc (the default)")
    q.add_argument("--model", action="append", default=[], metavar="MODEL",
                   help="a trained VBC model file to include (repeatable)")
    q.add_argument("--deformed", metavar="CAGE", help="deformed cage (same vertices) for the ARAP energy")
    q.add_argument("--mesh", help="interior mesh for the ARAP energy (default: the reference mesh)")
    q.add_argument("--h", type=float, default=None, metavar="H",
                   help="harmonic/lbc mesh edge length (unit-box units; default 0.02 2D / 0.05 3D)")
    q.add_argument("--ref-h", type=float, default=None, metavar="H",
                   help="reference mesh edge length (default 0.01 2D / 0.03 3D)")
    q.add_argument("--vertices", type=parse_int_list, default=None, metavar="I,J,..",
                   help="cage vertices whose coordinate functions are drawn (default 3 spread out)")
    q.add_argument("--figure", metavar="PNG", default=None,
                   help="figure path (default <cage>_compare.png in the current directory)")
    q.add_argument("--no-figure", action="store_true", help="do not draw the figure")
    add_output_flags(q)
    q.set_defaults(func=run_compare)


# ---------------------------------------------------------------------------- vbc coords
def run_coords(args) -> int:
    import numpy as np

    from ..baselines.meshing import check_mesh_h
    from ..coordinates import evaluate
    from ..errors import VBCError
    from ..geometry.io import read_cage, read_points, save_npy

    check_output_path(args.output, (".npy",))
    if args.h is not None:
        check_mesh_h(args.h, "--h")
        if "h" not in registry.get_method(args.method, flag="vbc coords").options:
            raise VBCError(f"--h sets the interior mesh of {_h_methods()}, and {args.method} has none; drop it")
    cage = read_cage(args.cage)
    if args.h is not None:
        check_mesh_h(args.h, "--h", cage.dim)
    X = read_points(args.points, cage.dim)
    quiet = args.quiet or args.json
    with Timer() as t_setup, spinner(f"{args.method} set-up", quiet):
        coords = registry.build_method(args.method, cage, flag="vbc coords", h=args.h)
    with Timer() as t_eval, spinner(f"{args.method} on {len(X)} points", quiet):
        W = evaluate(coords, X, outside=args.outside)
    n_out = int(np.isnan(W[:, 0]).sum()) if len(W) else 0
    dtype = np.float64 if args.float64 else np.float32
    warn_if_float32_is_coarse(cage, dtype, "--float64")
    W = W.astype(dtype, copy=False)
    save_npy(args.output, W)
    out = {"method": args.method, "cage": str(args.cage), "output": args.output,
           "shape": list(W.shape), "dtype": str(W.dtype), "outside": n_out,
           "setup_seconds": t_setup.seconds, "eval_seconds": t_eval.seconds}
    if args.json:
        emit_json(out)
    elif not args.quiet:
        msg = f"wrote {args.output}: {W.shape[0]} x {W.shape[1]} {W.dtype} ({args.method}, " \
              f"set-up {t_setup.seconds:.2f} s, evaluation {t_eval.seconds:.2f} s)"
        if n_out:
            msg += f"; {n_out} points outside the cage have NaN rows"
        print(msg)
    return 0


# ---------------------------------------------------------------------------- vbc compare
ROWS = [("min_W", "min W", "{:.3g}"), ("sum_err", "max |sum W - 1|", "{:.1e}"),
        ("repro_err", "max |W V - x|", "{:.1e}"), ("lagrange_err", "Lagrange error", "{:.1e}"),
        ("dirichlet", "Dirichlet energy", "{:.4g}"), ("tv", "total variation", "{:.4g}"),
        ("locality", "locality (W > 1e-3)", "{:.3f}"), ("arap", "ARAP energy", "{:.4g}"),
        ("setup_seconds", "set-up time (s)", "{:.2f}"), ("eval_seconds", "evaluation time (s)", "{:.3f}")]


def _h_methods() -> str:
    """The methods that take ``--h`` (an interior mesh), for messages."""
    names = [n for n in registry.method_names() if "h" in registry.METHODS[n].options]
    return " and ".join([", ".join(names[:-1]), names[-1]] if len(names) > 1 else names)


def run_compare(args) -> int:
    from ..baselines.meshing import check_mesh_h
    from ..errors import VBCError
    from ..geometry.io import read_cage, read_deformed_cage, read_interior_mesh
    from ..metrics import evaluate_metrics, reference_mesh

    methods = registry.parse_method_names(args.methods, flag="--methods")
    for flag, h in (("--h", args.h), ("--ref-h", args.ref_h)):
        if h is not None:
            check_mesh_h(h, flag)
    if not methods and not args.model:
        raise VBCError("--methods is empty and no --model given; nothing to compare")
    if args.h is not None and not any("h" in registry.get_method(m).options for m in methods):
        raise VBCError(f"--h sets the interior mesh of {_h_methods()}, and none of --methods "
                       f"{','.join(methods) or '(none)'} has one; drop it")
    if args.no_figure and (args.figure or args.vertices is not None):
        raise VBCError(f"{'--figure' if args.figure else '--vertices'} shapes the figure that --no-figure "
                       "leaves out; give one of them")
    figure = None
    if not args.no_figure:
        figure = str(check_output_path(args.figure or f"{Path(args.cage).stem}_compare.png", (".png",)))
    cage = read_cage(args.cage)
    for flag, h in (("--h", args.h), ("--ref-h", args.ref_h)):
        if h is not None:
            check_mesh_h(h, flag, cage.dim)
    verts = args.vertices  # checked before any method is computed
    if verts is None:
        K = cage.n_vertices
        verts = sorted({0, K // 3, (2 * K) // 3})
    if any(v < 0 or v >= cage.n_vertices for v in verts):
        raise VBCError(f"--vertices: indices must be in 0..{cage.n_vertices - 1}")
    deformed = surface = None
    if args.deformed:
        deformed = read_deformed_cage(args.deformed, cage)
    if args.mesh:
        if deformed is None:
            raise VBCError("--mesh is only used for the ARAP energy; also give --deformed")
        m = read_interior_mesh(args.mesh, cage)
        surface = (m.V, m.F)
    quiet = args.quiet or args.json
    with spinner("reference mesh", quiet):
        ref = reference_mesh(cage, args.ref_h)
    results, coords_list = {}, []
    shared = None
    bar = progress(len(methods) + len(args.model), "methods", quiet)
    for name in methods:
        bar.set_description(name)
        with Timer() as t:  # methods on an interior mesh share the first one's
            co = registry.build_method(name, cage, flag="--methods", h=args.h, mesh=shared)
            if shared is None and "mesh" in registry.get_method(name).options:
                shared = co.mesh
        res = evaluate_metrics(co, ref, deformed, surface)
        res["setup_seconds"] = t.seconds
        if name == "lbc":
            res["lbc_converged"] = co.info.converged
            res["lbc_iterations"] = co.info.iterations
        results[name] = res
        coords_list.append(co)
        bar.update(1)
    for path in args.model:
        with Timer() as t:
            co = registry.load_method(path)
        registry.check_same_cage(co, cage, path)
        label = getattr(co, "name", None) or Path(path).stem
        if label in results:
            label = f"{label} ({Path(path).stem})"
        res = evaluate_metrics(co, ref, deformed, surface)
        res["setup_seconds"] = t.seconds
        results[label] = res
        coords_list.append(co)
        bar.update(1)
    bar.close()
    if figure:
        with spinner("figure", quiet):
            plot_coordinate_functions(cage, coords_list, list(results), verts, figure)
    out = {"cage": str(args.cage), "dim": cage.dim, "cage_vertices": cage.n_vertices,
           "reference_mesh": {"vertices": ref.n_vertices, "simplices": int(len(ref.T)),
                              "backend": ref.backend, "conforming": ref.conforming},
           "methods": results}
    if figure:
        out["figure"] = figure
    if args.json:
        emit_json(out)
    elif not args.quiet:
        names = list(results)
        w0 = max(len(r[1]) for r in ROWS) + 2
        w = max(12, *(len(n) + 2 for n in names))
        print(f"{Path(args.cage).name}: {cage.dim}D cage, {cage.n_vertices} vertices; reference mesh "
              f"{ref.n_vertices} vertices / {len(ref.T)} simplices ({ref.backend})")
        print(" " * w0 + "".join(n.rjust(w) for n in names))
        for key, label, fmt in ROWS:
            if not any(key in results[n] for n in names):
                continue
            cells = [fmt.format(results[n][key]) if key in results[n] else "-" for n in names]
            print(label.ljust(w0) + "".join(c.rjust(w) for c in cells))
        if figure:
            print(f"figure: {figure}")
    return 0


# ---------------------------------------------------------------------------- figure
def plot_coordinate_functions(cage, coords_list, labels, vertices, path, res: int = 160) -> None:
    """PNG of W_v for the cage ``vertices`` and every method of ``coords_list`` (all on ``cage``),
    drawn by :func:`vbc.viz.plot.plot_coords` (2D: the cage interior; 3D: the mid-slice)."""
    from ..viz.plot import plot_coords

    plot_coords(coords_list, vertices, path, resolution=res, labels=labels)
