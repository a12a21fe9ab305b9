"""``vbc plot coords|deformed|simplices`` (PNG figures) and ``vbc view`` (interactive web viewer)."""
from __future__ import annotations

import sys
import threading
from pathlib import Path

from ..viz.render import parse_view
from .common import (Timer, add_output_flags, add_view_flag, check_output_path, emit_json, parse_int_list,
                     spinner, view_for)

METHODS_HELP = "classical coordinates, comma-separated: mvc, harmonic, lbc"


def _add_coord_args(p, mesh_positional: bool = False) -> None:
    if mesh_positional:
        p.add_argument("inputs", nargs="+", metavar="INPUT",
                       help="[MODEL ...] MESH: trained VBC model files, then the interior mesh (or give --mesh)")
        p.add_argument("--mesh", help="interior mesh (then every positional argument is a model)")
    else:
        p.add_argument("models", nargs="*", metavar="MODEL", help="trained VBC model files")
    p.add_argument("--coords", action="append", metavar="M[,M...]", help=METHODS_HELP)
    p.add_argument("--cage", help="the cage (needed without MODEL; 2D .txt/.obj, 3D .obj/.off/.ply/.stl)")


def _size(s):
    from ..errors import VBCError

    if s is None:
        return None
    try:
        w, h = (int(x) for x in s.lower().split("x"))
    except ValueError:
        raise VBCError(f"--size {s}: expected WIDTHxHEIGHT in pixels, e.g. 1200x600")
    return w, h


def _png(path: str) -> str:
    return str(check_output_path(path, (".png",)))


def register(sub) -> None:
    p = sub.add_parser("plot", help="figures (PNG): coordinate heat maps, deformations, simplices",
                       description="Draw figures as PNG files, headless.")
    ps = p.add_subparsers(dest="plot_command", metavar="FIGURE")

    c = ps.add_parser("coords", help="coordinate functions of chosen cage vertices (paper Fig. 7, 11, 16)",
                      description="Heat maps of the coordinate functions of chosen cage vertices: one row "
                                  "per vertex, one column per method. 2D: over the cage interior with the "
                                  "cage drawn; 3D: painted on the interior mesh (--mesh), or "
                                  "without one on the cage's mid-slice across its thinnest axis.")
    _add_coord_args(c)
    c.add_argument("--mesh", help="interior mesh (2D: drawn over the maps; 3D: painted, else a mid-slice)")
    c.add_argument("--vertices", required=True, metavar="I,J,...", help="cage vertex indices, e.g. 0,5,9")
    c.add_argument("--resolution", type=int, default=200, help="2D heat-map pixels along the long side")
    c.add_argument("--size", metavar="WxH", help="image size in pixels (default 300 px per panel + 80)")
    add_view_flag(c)
    c.add_argument("--max-faces", type=int, default=20000, help="3D: decimate bigger meshes for drawing")
    c.add_argument("-o", "--output", required=True, metavar="OUT.png")
    add_output_flags(c)
    c.set_defaults(func=run_coords)

    d = ps.add_parser("deformed", help="rest mesh beside the mesh deformed by each method",
                      description="The rest mesh and cage beside the mesh deformed by each method for a "
                                  "deformed cage (mesh' = W @ cage').")
    _add_coord_args(d)
    d.add_argument("--mesh", required=True, help="interior mesh at rest")
    d.add_argument("--deformed", required=True, metavar="CAGE2",
                   help="deformed cage (same vertex count and order as the rest cage)")
    d.add_argument("--size", metavar="WxH", help="image size in pixels (default 300 px per panel)")
    add_view_flag(d)
    d.add_argument("--max-faces", type=int, default=20000, help="3D: decimate bigger meshes for drawing")
    d.add_argument("-o", "--output", required=True, metavar="OUT.png")
    add_output_flags(d)
    d.set_defaults(func=run_deformed)

    s = ps.add_parser("simplices", help="the cage and its virtual simplices",
                      description="The cage with its kept virtual simplices (all, or those at --vertex).")
    s.add_argument("cage")
    s.add_argument("--mesh", help="interior mesh whose vertices must be covered")
    s.add_argument("--vertex", type=int, help="only the simplices incident to this cage vertex")
    s.add_argument("--seed", type=int, default=0)
    add_view_flag(s)
    s.add_argument("-o", "--output", required=True, metavar="OUT.png")
    add_output_flags(s)
    s.set_defaults(func=run_simplices)
    tv = ps.add_parser("tv", help="TV energy density of a 2D model before/after training (paper Fig. 7)",
                       description="Heat map of sum_i |grad W_i| for a trained 2D VBC model beside the "
                                   "same network at its random initialization (same seed).")
    tv.add_argument("model")
    tv.add_argument("-o", "--output", required=True, metavar="OUT.png")
    tv.add_argument("--no-before", action="store_true", help="only the trained model")
    tv.add_argument("--resolution", type=int, default=200)
    tv.add_argument("--size", default=None, metavar="WxH")
    add_output_flags(tv)
    tv.set_defaults(func=run_tv)
    p.set_defaults(func=None)  # no figure named: vbc.cli.main says so in one line

    v = sub.add_parser("view", help="interactive viewer: drag cage vertices, the mesh deforms live",
                       description="Serve a local web page showing the cage and the bound mesh. Drag cage "
                                   "vertices to deform the mesh live, switch the method, colour the mesh "
                                   "by a vertex's coordinate (click a vertex), download the binding as a "
                                   "skinned .glb (4 / 8 / all influences, optionally with the current cage "
                                   "pose). Ctrl-C stops the server.")
    _add_coord_args(v, mesh_positional=True)
    v.add_argument("--deformed", metavar="CAGE2", help="a deformed cage the page can jump to")
    v.add_argument("--host", default="127.0.0.1",
                   help="interface to listen on (default 127.0.0.1, this machine only); off loopback "
                        "(e.g. 0.0.0.0) the page needs the random token in the printed URL")
    v.add_argument("--port", type=int, default=8765, help="port (default 8765; 0 = any free port)")
    v.add_argument("--open", action="store_true", help="open the page in the default browser")
    add_output_flags(v, json_flag=False)
    v.set_defaults(func=run_view)


def _methods(args, models):
    from ..applications.binding import is_binding_file
    from ..errors import VBCError
    from ..registry import parse_method_names, resolve_methods

    for m in models or []:
        if is_binding_file(m):  # it holds one mesh's weights, not coordinates to evaluate anywhere
            raise VBCError(f"{m}: a binding holds one mesh's weights, and this command evaluates coordinates "
                           "anywhere in the cage; give its model file or --coords/--cage (or apply the binding "
                           "with vbc deform)")
    names = parse_method_names(args.coords)
    if not models and not names:
        names = ["mvc"] if args.cage else []
    return resolve_methods(models, names, cage_path=args.cage)


def _report(args, out: dict, t) -> None:
    out["seconds"] = t.seconds
    if args.json:
        emit_json(out)
    elif not args.quiet:
        print(f"wrote {out['output']}  ({out['size'][0]}x{out['size'][1]} px, {t.seconds:.1f} s)")


def run_coords(args) -> int:
    from ..geometry.io import read_interior_mesh
    from ..viz.plot import plot_coords

    out_path = _png(args.output)
    parse_view(args.view)  # its syntax, before any work
    cage, methods = _methods(args, args.models)
    mesh = read_interior_mesh(args.mesh, cage) if args.mesh else None
    with Timer() as t, spinner("plot coords", args.quiet or args.json):
        out = plot_coords(methods, parse_int_list(args.vertices), out_path, mesh=mesh,
                          size=_size(args.size), resolution=args.resolution, view=view_for(args, cage.dim),
                          max_faces=args.max_faces)
    out["output"] = out_path
    _report(args, out, t)
    return 0


def run_deformed(args) -> int:
    from ..geometry.io import read_deformed_cage, read_interior_mesh
    from ..viz.plot import plot_deformed

    out_path = _png(args.output)
    parse_view(args.view)  # its syntax, before any work
    cage, methods = _methods(args, args.models)
    mesh = read_interior_mesh(args.mesh, cage)
    target = read_deformed_cage(args.deformed, cage)
    with Timer() as t, spinner("plot deformed", args.quiet or args.json):
        out = plot_deformed(methods, mesh, target, out_path, size=_size(args.size),
                            view=view_for(args, cage.dim), max_faces=args.max_faces)
    out["output"] = out_path
    _report(args, out, t)
    return 0


def run_tv(args) -> int:
    from ..field.model import VBCModel, load_model
    from ..viz.plot import plot_tv_density

    out_path = _png(args.output)
    model = load_model(args.model)
    before = None if args.no_before else VBCModel(model.vs, model.config, seed=int(model.meta.get("seed", 0)))
    with Timer() as t, spinner("plot tv", args.quiet or args.json):
        out = plot_tv_density(model, out_path, before=before, size=_size(args.size), resolution=args.resolution)
    out["output"] = out_path
    _report(args, out, t)
    return 0


def run_simplices(args) -> int:
    from ..errors import VBCError
    from ..geometry.io import read_cage, read_interior_mesh
    from ..simplices.virtual import build_virtual_simplices
    from ..training.config import check_seed
    from ..viz.simplices import plot_simplices

    out_path = _png(args.output)
    cage = read_cage(args.cage)
    view = view_for(args, cage.dim)
    mesh_v = read_interior_mesh(args.mesh, cage).V if args.mesh else None
    if args.vertex is not None and not 0 <= args.vertex < cage.n_vertices:
        raise VBCError(f"--vertex {args.vertex}: out of range; the cage has {cage.n_vertices} vertices")
    check_seed(args.seed)
    with Timer() as t:
        vs = build_virtual_simplices(cage, mesh_v, seed=args.seed, progress=not (args.quiet or args.json))
        plot_simplices(vs, out_path, vertex=args.vertex, view=view)
    out = {"output": out_path, "simplices": int(len(vs.simplices)), "seconds": t.seconds}
    if args.json:
        emit_json(out)
    elif not args.quiet:
        print(f"wrote {out_path}  ({len(vs.simplices)} simplices, {t.seconds:.1f} s)")
    return 0


def _open_browser(url: str) -> None:
    import webbrowser

    try:
        opened = webbrowser.open(url)
    except Exception:  # a broken $BROWSER entry
        opened = False
    if not opened:
        print(f"vbc: warning: no browser could be opened (--open); open {url} yourself", file=sys.stderr)


def run_view(args) -> int:
    from ..errors import VBCError
    from ..geometry.io import read_deformed_cage, read_interior_mesh
    from ..viz.viewer import ViewerServer, build_scene

    if args.mesh:
        models, mesh_path = list(args.inputs), args.mesh
    else:
        *models, mesh_path = args.inputs
    if not 0 <= args.port <= 65535:
        raise VBCError(f"--port {args.port}: must be 0..65535")
    cage, methods = _methods(args, models)
    mesh = read_interior_mesh(mesh_path, cage)
    target = read_deformed_cage(args.deformed, cage) if args.deformed else None
    srv = ViewerServer(None, host=args.host, port=args.port)  # the port first: a port in use fails at once
    try:
        with spinner("binding mesh", args.quiet):
            scene = build_scene(methods, mesh, cage_target=target, name=Path(mesh_path).stem)
        srv.set_scene(scene)
    except BaseException:
        srv.httpd.server_close()
        raise
    if srv.token is not None:
        where = "every interface" if srv.host in ("0.0.0.0", "::") else srv.host
        print(f"vbc view: listening on {where}, reachable from other machines; only requests "
              "that carry the token of the printed URL are answered", file=sys.stderr)
    print(f"vbc view: serving {srv.url}  (methods: {', '.join(scene.weights)}; Ctrl-C to stop)",
          flush=True)
    if args.open:  # in a thread: webbrowser waits for a text-mode browser (w3m, lynx) to exit
        threading.Thread(target=_open_browser, args=(srv.url,), daemon=True).start()
    try:
        srv.serve_forever()
    except KeyboardInterrupt:
        pass
    if not args.quiet:
        print("vbc view: stopped", file=sys.stderr)
    return 0
