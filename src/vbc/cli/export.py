"""``vbc export``: a bound mesh as a skinned glTF 2.0 / UsdSkel file (one joint per cage vertex).

Coordinates and keyframes come the way ``vbc bind`` / ``vbc deform`` / ``vbc animate`` get them
(:func:`vbc.cli.deform.resolve_coordinates`, :func:`vbc.applications.inbetween`); the writing is
:func:`vbc.applications.export.export_binding`.
"""
from __future__ import annotations

from pathlib import Path

import numpy as np

from ..errors import VBCError
from .common import Timer, add_output_flags, check_fps, check_output_path, emit_json
from .deform import _add_source, _binding_for, _mesh_for, _split_inputs, resolve_coordinates


def register(sub) -> None:
    from ..applications.animate import INTERPOLATIONS
    from ..applications.export import EXPORT_EXTS

    p = sub.add_parser(
        "export", help="export a bound mesh as a skinned mesh (glTF .glb/.gltf, USD .usd/.usda/.usdc)",
        description="Write the mesh with one translation-only joint per cage vertex (file order, at "
                    "the vertex's rest position) and the coordinates as skin weights: posing the "
                    "joints at a deformed cage deforms the mesh exactly like the cage. Keyframed "
                    "cages (--keys) become a joint-translation animation.")
    p.add_argument("inputs", nargs="+", metavar="FILE", help="[MODEL | BINDING.npz] MESH")
    p.add_argument("-o", "--out", required=True, metavar="OUT.glb",
                   help="output: " + ", ".join(EXPORT_EXTS))
    p.add_argument("--keys", nargs="+", metavar="CAGE", default=None,
                   help="keyframe cages (rest cage's vertex order) animated as joint translations; "
                        "one key alone is a one-frame pose")
    p.add_argument("--frames", type=int, default=None, metavar="N",
                   help="frames of the animation of two or more keys (default 48; as in 'vbc animate')")
    p.add_argument("--fps", type=float, default=None, help="frames per second of the animation (default 24)")
    p.add_argument("--interp", choices=list(INTERPOLATIONS), default=None,
                   help="inbetweening (default linear; catmull-rom is smooth through the keys)")
    p.add_argument("--loop", action="store_true", help="return to the first key at the end")
    p.add_argument("--from-rest", action="store_true", help="start from the rest cage (prepended as a key)")
    p.add_argument("--max-influences", type=int, default=None, metavar="N",
                   help="keep the N largest weights per vertex (engines use 4), renormalized, and "
                        "report the deformation error this costs on each key (--keys)")
    p.add_argument("--negative", choices=["error", "clamp", "keep"], default=None,
                   help="negative weights (mean value coordinates in a concave cage): error (the "
                        "default for glTF, which forbids them), clamp (set them to 0 and renormalize; "
                        "reports the deformation error on each key) or keep (the default for USD)")
    _add_source(p)
    add_output_flags(p)
    p.set_defaults(func=run_export)


def run_export(args) -> int:
    from ..applications.animate import check_frame_count, check_frames_memory, inbetween
    from ..applications.export import EXPORT_EXTS, check_export_path, export_binding, negative_mode
    from ..geometry.io import read_deformed_cage

    model, rest = _split_inputs(args, 1, "[MODEL | BINDING.npz] MESH (or --coords M --cage C MESH)")
    out = check_output_path(args.out, EXPORT_EXTS)
    check_export_path(out)  # usd-core present for USD
    if args.max_influences is not None and args.max_influences < 1:
        raise VBCError(f"--max-influences {args.max_influences}: keep at least 1 influence per vertex")
    if args.keys is None and (args.loop or args.from_rest):
        raise VBCError("--loop / --from-rest animate keyframes: add --keys CAGE1 [CAGE2 ...]")
    # flags that shape an animation do nothing without one: refuse them rather than ignore them
    shaping = [f for f, v in (("--frames", args.frames), ("--fps", args.fps), ("--interp", args.interp))
               if v is not None]
    animated = args.keys is not None and (len(args.keys) > 1 or args.loop or args.from_rest)
    if shaping and not animated:
        raise VBCError(f"{' / '.join(shaping)} shape an animation of keyframes, and "
                       + ("there is none: add --keys CAGE1 CAGE2 ..." if args.keys is None else
                          "one key alone is a single pose: add more --keys, --loop or --from-rest"))
    negative_mode(out.suffix, args.negative)  # before binding: "keep" is no mode for glTF
    fps = 24.0 if args.fps is None else args.fps
    check_fps(fps)
    source = resolve_coordinates(model, args.coords, args.cage)
    mesh = _mesh_for(source, rest[0], args.outside)
    V, F = mesh.V, mesh.F
    cage = source.cage
    keys = [read_deformed_cage(k, cage) for k in (args.keys or [])]
    frames = None
    if keys:
        seq = ([cage.V.copy()] if args.from_rest else []) + keys
        if len(seq) == 1 and not args.loop:
            frames = np.stack(seq)  # a single pose
        else:
            n_frames = 48 if args.frames is None else args.frames
            check_frame_count(n_frames)
            check_frames_memory(n_frames, len(cage.V), 3, what="the animated cages",
                                smaller="a smaller cage")
            frames = inbetween(np.stack(seq), n_frames, args.interp or "linear", loop=args.loop)
    with Timer() as tb:
        b = _binding_for(source, V, args)
    with Timer() as tw:
        res = export_binding(out, b, F, frames=frames, fps=fps, max_influences=args.max_influences,
                             poses=keys, name=Path(rest[0]).stem, negative=args.negative, polygons=mesh.polygons)
    res.update(bind_seconds=tb.seconds if b is not source else 0.0, write_seconds=tw.seconds)
    if args.json:
        emit_json(res)
    elif not args.quiet:
        print(f"exported {res['n_vertices']} vertices skinned to {res['n_joints']} joints ({b.method}): "
              f"up to {res['max_influences']} influences per vertex"
              + (f", {res['frames']} frames at {fps:g} fps" if res["frames"] else ""))
        if "clamped" in res:
            c = res["clamped"]
            print(f"  --negative clamp: {c['weights']} negative weights (min {c['min']:.3g}) at {c['vertices']} "
                  "vertices set to 0"
                  + (f"; deformation error max {c['max']:.3e}, mean {c['mean']:.3e} of the bbox diagonal on "
                     f"{len(keys)} key(s)" if c["max"] is not None else
                     " (give --keys to measure the deformation error; the rest pose is exact)"))
        if "capped" in res:
            c = res["capped"]
            if c["max"] is None:
                print(f"  --max-influences {c['cap']}: weight dropped per vertex max "
                      f"{c['dropped_weight']['max']:.3e}, mean {c['dropped_weight']['mean']:.3e} "
                      "(give --keys to measure the deformation error; the rest pose is exact)")
            else:
                print(f"  --max-influences {c['cap']}: deformation error max {c['max']:.3e}, mean "
                      f"{c['mean']:.3e} of the bbox diagonal on {len(c['per_pose'])} key(s)")
        print(f"  wrote {out}")
    return 0
