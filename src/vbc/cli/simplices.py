"""``vbc simplices``: enumerate, prune and report a cage's virtual simplices."""
from __future__ import annotations

from pathlib import Path

from ..errors import VBCError
from .common import Timer, add_output_flags, add_view_flag, check_output_path, emit_json, view_for


def register(sub) -> None:
    p = sub.add_parser("simplices", help="virtual simplices of a cage (paper Table 2 statistics)",
                       description="Enumerate the interior virtual simplices of a cage, prune them "
                                   "(min longest edge) and ensure coverage (paper Algorithm 1).")
    p.add_argument("cage", help="2D cage (.txt/.obj) or 3D cage (.obj/.off/.ply/.stl)")
    p.add_argument("--mesh", help="interior mesh whose vertices must be covered")
    p.add_argument("--max-per-vertex", type=int, default=None, metavar="M",
                   help="M_p: simplices kept per cage vertex (default 28 in 2D, 80 in 3D)")
    p.add_argument("--coverage", type=int, default=5, metavar="M",
                   help="M_c: simplices added per uncovered point (default 5; 0 disables)")
    p.add_argument("--samples", type=int, default=None,
                   help="interior samples checked for coverage (default 20000)")
    p.add_argument("--count-interior", action="store_true",
                   help="also enumerate every interior simplex, for the count of the paper's Table 2 "
                        "(O(K^(d+1)) candidates: small cages only; the kept set does not depend on it)")
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--plot", metavar="PNG", help="draw the cage and its kept simplices")
    add_view_flag(p)
    add_output_flags(p)
    p.set_defaults(func=run)


def run(args) -> int:
    from ..geometry.io import read_cage, read_interior_mesh
    from ..simplices.virtual import build_virtual_simplices

    from ..training.config import check_seed

    check_seed(args.seed)
    if args.samples is not None and args.samples < 0:
        raise VBCError(f"--samples {args.samples}: give 0 (no coverage samples) or more")
    if args.plot:
        check_output_path(args.plot, (".png",))
    elif args.view is not None:
        raise VBCError(f"--view {args.view}: sets the camera of the --plot figure, and there is none; add "
                       "--plot OUT.png or drop it")
    cage = read_cage(args.cage)
    view = view_for(args, cage.dim)
    mesh_v = read_interior_mesh(args.mesh, cage).V if args.mesh else None
    with Timer() as t:
        vs = build_virtual_simplices(cage, mesh_v, max_per_vertex=args.max_per_vertex,
                                     coverage=args.coverage, coverage_samples=args.samples,
                                     seed=args.seed, count_interior=args.count_interior,
                                     progress=not (args.quiet or args.json))
    s = vs.stats
    from ..geometry.cage import domain_summary

    dom = domain_summary(cage)
    out = {"cage": str(args.cage), **dom, **s.as_dict(), "seconds": t.seconds}
    if args.plot:
        from ..viz.simplices import plot_simplices

        plot_simplices(vs, args.plot, view=view)
        out["plot"] = args.plot
    if args.json:
        emit_json(out)
    elif not args.quiet:
        shape = dom["domain"] + (f", {dom['components']} components" if (dom["components"] or 1) > 1 else "") + \
            (f", {dom['holes']} holes" if dom["holes"] else "")
        print(f"{Path(args.cage).name}: {s.dim}D cage, {s.cage_vertices} vertices ({shape})")
        print(f"  possible simplices  {s.possible}")
        if s.interior is not None:
            print(f"  interior simplices  {s.interior}")
        else:
            print(f"  interior simplices  not enumerated ({s.interior_found} found by the search; "
                  f"--count-interior counts them all)")
        print(f"  candidates tested   {s.candidates_tested}   ({s.search_seconds:.2f} s to find the pruned set)")
        print(f"  used simplices      {s.used}   ({s.pruned} after pruning, +{s.coverage_added} for coverage)")
        print(f"  time                {t.seconds:.2f} s")
        if args.plot:
            print(f"  plot                {args.plot}")
    return 0
