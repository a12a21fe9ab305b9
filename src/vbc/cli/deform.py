"""``vbc bind | deform | interpolate | animate``: use any coordinate method on an interior mesh.

The coordinates come from a VBC model file, a binding file (``vbc bind``), or a classical method
(``--coords mvc|harmonic|lbc --cage CAGE``); :func:`resolve_coordinates` picks one.
"""
from __future__ import annotations

from pathlib import Path

import numpy as np

from .. import registry
from ..errors import VBCError
from .common import (Timer, add_output_flags, add_view_flag, check_fps, check_output_path, emit_json, progress,
                     view_for)

OUTSIDE_HINT = "move them inside the cage, or pass --outside allow to bind them anyway"


# --------------------------------------------------------------------------- resolving inputs
def resolve_coordinates(model_or_binding=None, coords_name=None, cage_path=None):
    """Pick the coordinate method from the command line.

    Parameters
    ----------
    model_or_binding : path, optional
        A binding file (``.npz`` written by ``vbc bind``) or a VBC model file.
    coords_name : str, optional
        A method built from the cage (see :mod:`vbc.registry`), used with ``cage_path``.
    cage_path : path, optional
        The rest cage for ``coords_name``.

    Returns
    -------
    vbc.applications.Binding or vbc.coordinates.CoordinateFunction
        A binding (coordinates already evaluated at a mesh's vertices) or a coordinate function.
    """
    from ..applications.binding import Binding, is_binding_file

    if coords_name is not None:
        if model_or_binding is not None:
            raise VBCError("give either a MODEL/BINDING file or --coords with --cage, not both")
        if cage_path is None:
            raise VBCError(f"--coords {coords_name} needs the rest cage: add --cage CAGE")
        registry.get_method(coords_name)  # an unknown name fails before the cage is read
        from ..geometry.io import read_cage

        return registry.build_method(coords_name, read_cage(cage_path))
    if model_or_binding is None:
        raise VBCError("no coordinates given: pass a MODEL or BINDING file, or --coords METHOD --cage CAGE")
    if cage_path is not None:
        raise VBCError("--cage goes with --coords; a model or binding file already carries its cage")
    p = Path(model_or_binding)
    if not p.exists():
        raise VBCError(f"{p}: no such file; check the path")
    if is_binding_file(p):
        return Binding.load(p)
    if p.suffix.lower() == ".npz":
        return Binding.load(p)  # raises a clear ModelFileError for a foreign/corrupt .npz
    return registry.load_method(p)


MAX_VIDEO_SIZE = 4096  # pixels along a side of an animation frame (50 MB a frame)


def _mesh_for(source, mesh_path, outside: str = "error"):
    """Read the interior mesh: a :class:`~vbc.geometry.io.Mesh` (V (n, d), F, and the file's
    polygons where it has quads or n-gons, which outputs write back). Checked against a binding (same vertices), else as an
    interior mesh of the cage (vertices inside unless ``outside="allow"``)."""
    from ..applications.binding import Binding
    from ..errors import MeshError
    from ..geometry.io import read_interior_mesh, read_mesh

    if not isinstance(source, Binding):
        from ..registry import defined_outside

        inside_only = not defined_outside(source)  # VBC: its coordinates exist only in its simplices
        if inside_only and outside == "allow":
            raise VBCError("--outside allow binds vertices outside the cage with a method defined there "
                           "(--coords mvc, harmonic or lbc); a VBC model has no coordinates outside its cage")
        hint = ("move them inside the cage, or refit on a cage that encloses the whole mesh" if inside_only
                else OUTSIDE_HINT)
        return read_interior_mesh(mesh_path, source.cage, outside=outside, hint=hint)
    mesh = read_mesh(mesh_path, dim=source.dim)
    V = mesh.V
    if len(V) != source.n_points:
        raise MeshError(f"{mesh_path}: the mesh has {len(V)} vertices but the binding was made for "
                        f"{source.n_points}; bind this mesh with 'vbc bind'")
    ext = float(np.ptp(source.cage_V, axis=0).max())
    if np.abs(V - source.X).max() > 1e-6 * ext:
        raise MeshError(f"{mesh_path}: the mesh's vertices differ from the ones bound; bind this "
                        "mesh with 'vbc bind'")
    return mesh


def _binding_for(source, V, args, desc="binding"):
    """A Binding for the mesh vertices V, already checked by :func:`_mesh_for` (evaluating the
    coordinates unless already bound)."""
    from ..applications.binding import Binding, bind

    if isinstance(source, Binding):
        return source
    with progress(len(V), desc, args.quiet or getattr(args, "json", False)) as bar:
        return bind(source, V, outside="allow", progress=bar.update)


def _add_source(p, with_binding=True):
    what = "MODEL or BINDING.npz" if with_binding else "MODEL"
    p.add_argument("--coords", choices=registry.method_names(), default=None,
                   help=f"a classical method instead of a {what} file (needs --cage)")
    p.add_argument("--cage", help="rest cage for --coords (2D .txt/.obj, 3D .obj/.off/.ply/.stl)")
    p.add_argument("--outside", choices=["error", "allow"], default="error",
                   help="mesh vertices outside the cage: refuse (default) or bind them anyway")


def _split_inputs(args, n_after: int, usage: str, at_least: bool = False):
    """Positional inputs: [MODEL] then n_after more (or >= n_after with at_least)."""
    ins = list(args.inputs)
    lead = 0 if args.coords else 1
    ok = len(ins) >= lead + n_after if at_least else len(ins) == lead + n_after
    if not ok:
        raise VBCError(f"expected {usage}; got {len(ins)} file argument(s)")
    return (None if args.coords else ins[0]), ins[lead:]


# --------------------------------------------------------------------------- register
def register(sub) -> None:
    p = sub.add_parser("bind", help="bind a mesh to a cage: its vertices' coordinates, stored sparse",
                       description="Evaluate the coordinates of an interior mesh's vertices once and "
                                   "save them (sparse) for fast deformation with 'vbc deform'.")
    p.add_argument("inputs", nargs="+", metavar="FILE", help="[MODEL] MESH")
    p.add_argument("-o", "--out", required=True, metavar="BINDING.npz")
    _add_source(p, with_binding=False)
    add_output_flags(p)
    p.set_defaults(func=run_bind)

    p = sub.add_parser("deform", help="deform a mesh with a deformed cage",
                       description="Deform an interior mesh: x' = sum_i W_i(x) v'_i. The deformed cage "
                                   "must have the rest cage's vertices in the same order.")
    p.add_argument("inputs", nargs="+", metavar="FILE",
                   help="[MODEL | BINDING.npz] MESH DEFORMED_CAGE")
    p.add_argument("-o", "--out", required=True, metavar="OUT.obj", help="deformed mesh (.obj/.off/.ply/.stl)")
    _add_source(p)
    add_output_flags(p)
    p.set_defaults(func=run_deform)

    p = sub.add_parser("interpolate", help="carry per-cage-vertex values (e.g. colors) to a mesh",
                       description="f(x) = sum_i W_i(x) f_i for values f_i at the cage vertices "
                                   "(paper Fig. 4). Output: mesh with vertex colors, or .npy values.")
    p.add_argument("inputs", nargs="+", metavar="FILE", help="[MODEL | BINDING.npz] MESH")
    p.add_argument("--values", required=True, metavar="VALUES",
                   help="K x c values (.npy or text, one row per cage vertex; colors in [0,1] or 0-255), "
                        "or 'random' for distinct random colors")
    p.add_argument("-o", "--out", required=True, metavar="OUT.ply",
                   help=".ply/.obj (vertex colors) or .npy (raw n x c values)")
    p.add_argument("--cmap", default="viridis", help="colormap for scalar values (default viridis)")
    p.add_argument("--seed", type=int, default=0, help="seed for --values random")
    _add_source(p)
    add_output_flags(p)
    p.set_defaults(func=run_interpolate)

    p = sub.add_parser("animate", help="animate a mesh through keyframed cages (GIF/MP4, OBJ frames, "
                                       "USD/PC2 point caches)",
                       description="Inbetween keyframe cages (linear or Catmull-Rom), deform the bound "
                                   "mesh for every frame and render a GIF/MP4 (headless, CPU).")
    p.add_argument("inputs", nargs="+", metavar="FILE",
                   help="[MODEL | BINDING.npz] MESH KEY1 KEY2 [KEY3 ...]")
    p.add_argument("--frames", type=int, default=48, metavar="N", help="number of frames (default 48)")
    p.add_argument("--interp", choices=["linear", "catmull-rom"], default="linear",
                   help="inbetweening (default linear; catmull-rom is smooth through the keys)")
    p.add_argument("--loop", action="store_true", help="return to the first key at the end")
    p.add_argument("--from-rest", action="store_true", help="start from the rest cage (prepended as a key)")
    p.add_argument("-o", "--out", metavar="OUT.gif",
                   help="animation (.gif or .mp4), or a point cache: .usd/.usda/.usdc (time-sampled "
                        "points) or .pc2 (Blender's Mesh Cache modifier)")
    p.add_argument("--frames-dir", metavar="DIR", help="also write one OBJ per frame into DIR")
    p.add_argument("--fps", type=float, default=24.0)
    p.add_argument("--size", type=int, default=480, help=f"image size in pixels (default 480, at most {MAX_VIDEO_SIZE})")
    p.add_argument("--max-faces", type=int, default=6000,
                   help="3D: decimate bigger meshes to about this many faces for drawing (default 6000)")
    add_view_flag(p)
    p.add_argument("--no-cage", action="store_true", help="do not draw the cage")
    p.add_argument("--values", metavar="VALUES", help="color the mesh with interpolated values (see interpolate)")
    _add_source(p)
    add_output_flags(p)
    p.set_defaults(func=run_animate)


# --------------------------------------------------------------------------- commands
def run_bind(args) -> int:
    model, rest = _split_inputs(args, 1, "[MODEL] MESH (or --coords M --cage C MESH)")
    from ..applications.binding import Binding

    out = check_output_path(args.out, (".npz",))
    source = resolve_coordinates(model, args.coords, args.cage)
    if isinstance(source, Binding):
        raise VBCError(f"{model}: is already a binding; 'vbc bind' needs a MODEL or --coords")
    V = _mesh_for(source, rest[0], args.outside).V
    with Timer() as t:
        b = _binding_for(source, V, args)
    b.meta["mesh"] = Path(rest[0]).name
    from ..progress import Progress

    with Progress(not (args.quiet or args.json)).phase(f"writing {out}"):  # compressed: seconds for big meshes
        b.save(out)
    res = {"binding": str(out), "method": b.method, "dim": b.dim, "n_points": b.n_points,
           "n_cage": b.n_cage, "nnz": int(b.W.nnz), "density": b.density,
           "reproduction_error": b.meta.get("reproduction_error"), "seconds": t.seconds}
    if args.json:
        emit_json(res)
    elif not args.quiet:
        print(f"bound {b.n_points} vertices to a {b.n_cage}-vertex cage ({b.method}) in {t.seconds:.2f} s")
        print(f"  non-zeros {b.W.nnz} ({100 * b.density:.1f}%), reproduction error "
              f"{res['reproduction_error']:.2e} (relative)")
        print(f"  wrote {out}")
    return 0


def run_deform(args) -> int:
    import time

    from ..geometry.io import MESH_EXTS, read_deformed_cage, write_mesh

    model, rest = _split_inputs(args, 2, "[MODEL | BINDING.npz] MESH DEFORMED_CAGE "
                                         "(or --coords M --cage C MESH DEFORMED_CAGE)")
    out = check_output_path(args.out, MESH_EXTS)
    source = resolve_coordinates(model, args.coords, args.cage)
    mesh = _mesh_for(source, rest[0], args.outside)
    V, F = mesh.V, mesh.F
    cage = source.cage
    Vc = read_deformed_cage(rest[1], cage)  # before the (slow) bind: fail fast
    with Timer() as tb:
        b = _binding_for(source, V, args)
    b.deform(Vc)  # warm-up (dense copy for dense W)
    t0 = time.perf_counter()
    Vd = b.deform(Vc)
    deform_ms = (time.perf_counter() - t0) * 1e3
    write_mesh(out, Vd, F, polygons=mesh.polygons)  # the file's own quads and n-gons
    res = {"out": str(out), "method": b.method, "n_vertices": len(Vd), "n_cage": b.n_cage,
           "bind_seconds": tb.seconds if b is not source else 0.0, "deform_ms": deform_ms}
    if args.json:
        emit_json(res)
    elif not args.quiet:
        print(f"deformed {len(Vd)} vertices ({b.method}, {b.n_cage}-vertex cage): "
              f"bind {res['bind_seconds']:.2f} s, deform {deform_ms:.2f} ms")
        print(f"  wrote {out}")
    return 0


def _load_values(spec, K, seed):
    from ..applications.interpolate import random_colors, read_values

    if spec == "random":
        return random_colors(K, seed)
    return read_values(spec, K)


def run_interpolate(args) -> int:
    from ..applications.interpolate import values_to_colors, write_values

    model, rest = _split_inputs(args, 1, "[MODEL | BINDING.npz] MESH (or --coords M --cage C MESH)")
    out = check_output_path(args.out, (".ply", ".obj", ".npy"))  # our STL and OFF writers keep no vertex colors
    source = resolve_coordinates(model, args.coords, args.cage)
    mesh = _mesh_for(source, rest[0], args.outside)
    V, F = mesh.V, mesh.F
    K = source.n_cage if hasattr(source, "n_cage") else source.cage.n_vertices
    vals = _load_values(args.values, K, args.seed)
    vr = (float(vals.min()), float(vals.max()))  # the cage's values decide the colour scale
    if out.suffix.lower() != ".npy":
        values_to_colors(vals, args.cmap, vrange=vr)  # check channels and range before binding
    with Timer() as t:
        b = _binding_for(source, V, args)
        Fv = b.interpolate(vals)
    write_values(out, V, F, Fv, cmap=args.cmap, vrange=vr, polygons=mesh.polygons)
    res = {"out": str(out), "method": b.method, "n_vertices": len(V), "channels": int(vals.shape[1]),
           "min": Fv.min(0), "max": Fv.max(0), "seconds": t.seconds}
    if args.json:
        emit_json(res)
    elif not args.quiet:
        print(f"interpolated {vals.shape[1]} channel(s) to {len(V)} vertices ({b.method}) in {t.seconds:.2f} s")
        print(f"  wrote {out}")
    return 0


def run_animate(args) -> int:
    from ..applications.animate import (CACHE_EXTS, VIDEO_EXTS, DeformedFrames, check_frames_dir,
                                        check_frames_memory, check_video_path, frames_budget, inbetween,
                                        write_frames_dir, write_point_cache, write_video)
    from ..applications.export import USD_EXTS, import_pxr
    from ..applications.interpolate import values_to_colors
    from ..geometry.io import read_deformed_cage
    from ..viz.render import FrameRenderer, parse_view

    check_fps(args.fps)
    model, rest = _split_inputs(args, 2, "[MODEL | BINDING.npz] MESH KEY1 [KEY2 ...]", at_least=True)
    if not args.out and not args.frames_dir:
        raise VBCError("nothing to write: give -o OUT.gif/.mp4/.usd/.pc2 and/or --frames-dir DIR")
    ext = Path(args.out).suffix.lower() if args.out else ""
    cache = ext in CACHE_EXTS
    if args.out:
        check_output_path(args.out, VIDEO_EXTS + CACHE_EXTS)
        if cache:
            if ext in USD_EXTS:
                import_pxr()  # usd-core present, before binding
        else:
            check_video_path(args.out, args.fps)  # and ffmpeg for .mp4, and the fps a GIF holds
    if args.frames_dir:
        check_frames_dir(args.frames_dir)  # before binding: new, or only an earlier run's frames
    if not 16 <= args.size <= MAX_VIDEO_SIZE:
        raise VBCError(f"--size {args.size}: give 16 to {MAX_VIDEO_SIZE} pixels")
    gif_bytes = args.frames * args.size ** 2  # Pillow keeps a GIF's frames (8-bit palette) until it
    if ext == ".gif" and gif_bytes > frames_budget():  # writes them; an MP4 is piped to ffmpeg
        raise VBCError(f"--frames {args.frames} --size {args.size}: the GIF's frames, kept until written, would "
                       f"take {gif_bytes / 2**30:.1f} GiB; use fewer --frames, a smaller --size or write .mp4")
    if args.values and (cache or not args.out):
        raise VBCError("--values colours the rendered video (-o .gif/.mp4); point caches and --frames-dir "
                       "meshes carry no colours: drop --values or add -o OUT.gif")
    parse_view(args.view)  # its syntax, before any work
    source = resolve_coordinates(model, args.coords, args.cage)
    view = view_for(args, source.cage.dim)
    mesh = _mesh_for(source, rest[0], args.outside)
    V, F = mesh.V, mesh.F
    if ext in USD_EXTS:  # usd-core keeps every time sample (float32) until it saves;
        # PC2, --frames-dir and videos read the deformed meshes one at a time
        check_frames_memory(args.frames, len(V), 3, what="the USD time samples in float32",
                            smaller="a smaller mesh, or write .pc2, which is streamed", itemsize=4)
    cage = source.cage
    vals = vr = None
    if args.values:  # read and checked before binding and rendering
        K = source.n_cage if hasattr(source, "n_cage") else cage.n_vertices
        vals = _load_values(args.values, K, 0)
        vr = (float(vals.min()), float(vals.max()))  # the cage's values decide the colour scale
        values_to_colors(vals, vrange=vr)
    keys = [read_deformed_cage(k, cage) for k in rest[1:]]
    if args.from_rest:
        keys.insert(0, cage.V.copy())
    if len(keys) < 2 and not args.loop:
        raise VBCError("animation needs at least two keyframe cages (or one with --from-rest / --loop)")
    cages = inbetween(np.stack(keys), args.frames, args.interp, loop=args.loop)
    quiet = args.quiet or args.json
    with Timer() as tb:
        b = _binding_for(source, V, args)
    b.deform(cages[0])  # warm-up (compiled kernel, dense copy) so the timing is per frame
    frames = DeformedFrames(b, cages)  # deformed as each writer reads them: one frame in memory
    res = {"method": b.method, "frames": len(frames), "n_vertices": len(V),
           "bind_seconds": tb.seconds if b is not source else 0.0}
    if args.frames_dir:
        with progress(len(frames), "mesh frames", quiet) as bar:
            write_frames_dir(args.frames_dir, frames, F, progress=bar.update, polygons=mesh.polygons)
        res["frames_dir"] = str(args.frames_dir)
    if cache:
        write_point_cache(args.out, frames, F, fps=args.fps, polygons=mesh.polygons)
        res["out"] = str(args.out)
    elif args.out:
        colors = (0.78, 0.72, 0.62)
        if vals is not None:
            colors = values_to_colors(b.interpolate(vals), vrange=vr)
        with Timer() as tr:
            r = FrameRenderer(F, frames, cage_E=None if args.no_cage else cage.edges(),
                              cages=None if args.no_cage else cages, size=args.size,
                              max_faces=args.max_faces, view=view, color=colors)
            with progress(len(frames), "rendering", quiet) as bar:
                def images():  # rendered as the writer reads them
                    for i, Vf in enumerate(frames):
                        yield r.render(Vf, None if args.no_cage else cages[i])
                        bar.update(1)

                write_video(args.out, images(), fps=args.fps)
        res["out"] = str(args.out)
        res["render_seconds"] = tr.seconds
    res["deform_ms_per_frame"] = frames.ms_per_frame  # over every frame every writer read
    if args.json:
        emit_json(res)
    elif not args.quiet:
        print(f"animated {len(frames)} frames of {len(V)} vertices ({b.method}): "
              f"deform {res['deform_ms_per_frame']:.2f} ms/frame")
        for k in ("out", "frames_dir"):
            if k in res:
                print(f"  wrote {res[k]}")
    return 0
