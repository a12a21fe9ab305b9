"""``vbc finetune`` (ARAP, paper §5.4) and ``vbc invert`` (inverse deformation, paper §5.5)."""
from __future__ import annotations

from pathlib import Path

import numpy as np

from ..errors import VBCError
from .common import Timer, add_output_flags, check_output_path, emit_json, resolve_device

MODEL_EXTS = (".vbc", ".safetensors")


def register(sub) -> None:
    from ..training.config import MAX_BATCH, InverseConfig
    from ..training.presets import describe_default

    def arap(name):
        return f"default: from the model's preset; {describe_default(name, 'arap')}"

    p = sub.add_parser("finetune", help="fine-tune a VBC model with a deformation-aware energy (ARAP)",
                       description="Fine-tune a fitted VBC model so that the deformation a deformed cage "
                                   "induces on an interior mesh is as rigid as possible (paper §5.4): "
                                   "surface ARAP in 3D, ARAP of the triangle mesh in 2D. Coordinates stay "
                                   "valid (barycentric by construction). Settings default to those of the "
                                   "preset the model was fit with. Ctrl-C stops, saves the best checkpoint "
                                   "so far and exits with code 130.")
    p.add_argument("model", help="fitted model (.vbc from 'vbc fit')")
    p.add_argument("--energy", choices=["arap"], default="arap", help="energy to minimize (default arap)")
    p.add_argument("--mesh", required=True, help="rest interior mesh (triangles) inside the cage")
    p.add_argument("--deformed-cage", required=True, metavar="CAGE2",
                   help="deformed cage, same vertices in the same order (.obj/.off/.ply/.stl/.txt/.npy)")
    p.add_argument("-o", "--output", required=True, metavar="MODEL2", help="fine-tuned model (.vbc)")
    p.add_argument("--steps", type=int, help=f"Adam steps ({arap('steps')})")
    p.add_argument("--batch", type=int, help=f"vertices sampled per step, one edge each, at most {MAX_BATCH:,} "
                                             f"({arap('batch')})")
    p.add_argument("--lr-rot", type=float, help=f"learning rate of the rotations ({arap('lr_rot')})")
    p.add_argument("--lr", type=float, help=f"learning rate of the network ({arap('lr_net')})")
    p.add_argument("--decay-every", type=int,
                   help=f"multiply the rates by {describe_default('lr_decay', 'arap')} every N steps "
                        f"({arap('decay_every')})")
    p.add_argument("--refit-every", type=int,
                   help=f"reset the rotations to their best fit every N steps, 0 never ({arap('refit_every')})")
    p.add_argument("--seed", type=int, default=0, help="random seed, 0..2^32-1 (default %(default)s)")
    p.add_argument("--device", default="cpu", help="cpu, cuda or auto (default cpu)")
    add_output_flags(p)
    p.set_defaults(func=run_finetune)

    inv = InverseConfig()
    p = sub.add_parser("invert", help="find the cage deformation (and coordinates) reproducing a deformed mesh",
                       description="Inverse deformation (paper §5.5, eq. 20): given the rest mesh and a "
                                   "deformed copy (same vertices, same order), find a deformed cage - first a "
                                   "global similarity, then per-vertex offsets - jointly with the coordinates "
                                   "(or, with --cage-only, with the coordinates fixed). Ctrl-C stops, writes "
                                   "the best result so far and exits with code 130.")
    p.add_argument("model", help="fitted model (.vbc from 'vbc fit')")
    p.add_argument("--mesh", required=True, help="rest mesh (triangles) inside the cage")
    p.add_argument("--target", required=True, help="the deformed mesh: same vertex count and order as --mesh")
    p.add_argument("-o", "--output", metavar="MODEL2", help="fine-tuned model (.vbc); required unless --cage-only")
    p.add_argument("--cage-out", required=True, metavar="CAGE2",
                   help="deformed cage to write (3D .obj/.off/.ply/.stl or .npy; 2D .txt or .npy)")
    p.add_argument("--cage-only", action="store_true", help="optimize the cage only, coordinates fixed")
    p.add_argument("--steps", type=int, default=inv.steps,
                   help="joint (cage + network) Adam steps (default %(default)s)")
    p.add_argument("--global-steps", type=int, default=inv.global_steps,
                   help="similarity stage steps (default %(default)s)")
    p.add_argument("--cage-steps", type=int, default=inv.cage_steps, help="cage-only stage steps (default %(default)s)")
    p.add_argument("--batch", type=int, default=inv.batch, help="surface samples per joint step (default %(default)s)")
    p.add_argument("--samples", type=int, default=inv.n_samples, help="surface samples drawn once (default %(default)s)")
    p.add_argument("--lambda", dest="lam", type=float, default=inv.lam,
                   help="Laplacian term weight (default %(default)s)")
    p.add_argument("--seed", type=int, default=0, help="random seed, 0..2^32-1 (default %(default)s)")
    p.add_argument("--device", default="cpu", help="cpu, cuda or auto (default cpu)")
    add_output_flags(p)
    p.set_defaults(func=run_invert)


def _cage_writer(path, dim: int):
    """Validate the cage output path now; return a function writing (V, F) there atomically."""
    from ..geometry.io import MESH_EXTS, atomic_path, save_npy, write_mesh

    ok = (".npy",) + (tuple(MESH_EXTS) if dim == 3 else (".txt",))
    p = check_output_path(path, ok)
    if p.suffix.lower() == ".npy":
        return lambda V, F: save_npy(p, V)
    if dim == 3:
        return lambda V, F: write_mesh(p, V, F)

    def write_txt(V, F):
        with atomic_path(p) as tmp:
            np.savetxt(tmp, V, fmt="%.9g")
    return write_txt


def run_finetune(args) -> int:
    from ..field.model import load_model
    from ..geometry.io import read_deformed_cage, read_interior_mesh
    from ..training.arap import finetune_arap
    from ..training.config import ArapConfig, check_seed

    given = dict(steps=args.steps, batch=args.batch, lr_rot=args.lr_rot, lr_net=args.lr,
                 decay_every=args.decay_every, refit_every=args.refit_every)
    ArapConfig().with_overrides(**given)  # flags checked before any work
    check_seed(args.seed)
    check_output_path(args.output, MODEL_EXTS)
    model = load_model(args.model, device=resolve_device(args.device))
    mesh = read_interior_mesh(args.mesh, model.cage)
    Vd = read_deformed_cage(args.deformed_cage, model.cage)
    quiet = args.quiet or args.json
    with Timer() as t:
        model, rep = finetune_arap(model, mesh.V, mesh.F, Vd, seed=args.seed, quiet=quiet, **given)
    model.meta["finetune"].update(mesh=Path(args.mesh).name, deformed_cage_file=Path(args.deformed_cage).name,
                                  source_model=Path(args.model).name)
    model.save(args.output)
    out = {"model": args.output, "energy": "arap", "energy_before": rep.energy_before,
           "energy_after": rep.energy_after, "reduction": 1 - rep.energy_after / max(rep.energy_before, 1e-300),
           "steps_done": rep.steps_done, "best_step": rep.best_step, "stopped_by": rep.stopped_by,
           "mesh_vertices": len(mesh.V), "seconds": t.seconds, "device": str(model.device)}
    if args.json:
        emit_json(out)
    elif not args.quiet:
        print(f"ARAP fine-tuning, {rep.steps_done} steps{' (interrupted)' if rep.interrupted else ''} in "
              f"{t.seconds:.1f} s; kept the model of step {rep.best_step}: ARAP energy {rep.energy_before:.4g} -> "
              f"{rep.energy_after:.4g} ({100 * out['reduction']:.1f}% lower)")
        print(f"  saved {args.output}")
    return 130 if rep.interrupted else 0


def run_invert(args) -> int:
    from ..errors import MeshError
    from ..field.model import load_model
    from ..geometry.io import read_interior_mesh, read_mesh
    from ..training.config import InverseConfig, check_seed
    from ..training.inverse import invert_deformation

    if not args.cage_only and not args.output:
        raise VBCError("joint inversion changes the coordinates: give -o MODEL2 (or use --cage-only)")
    given = dict(steps=args.steps, global_steps=args.global_steps, cage_steps=args.cage_steps, batch=args.batch,
                 lam=args.lam, n_samples=args.samples)
    InverseConfig().with_overrides(**given)  # flags checked before any work
    check_seed(args.seed)
    if args.output:
        check_output_path(args.output, MODEL_EXTS)
    model = load_model(args.model, device=resolve_device(args.device))
    write_cage = _cage_writer(args.cage_out, model.cage.dim)
    mesh = read_interior_mesh(args.mesh, model.cage)
    target = read_mesh(args.target, dim=model.cage.dim)
    if len(target.V) != len(mesh.V):
        raise MeshError(f"{args.target}: the target has {len(target.V)} vertices but the mesh has {len(mesh.V)}; "
                        "the target must be the same mesh deformed (same vertices in the same order)")
    quiet = args.quiet or args.json
    with Timer() as t:
        model, Vd, rep = invert_deformation(model, mesh.V, mesh.F, target.V, cage_only=args.cage_only,
                                            seed=args.seed, quiet=quiet, **given)
    if args.output:
        from ..geometry.io import atomic_path

        if not args.cage_only:
            model.meta["finetune"].update(mesh=Path(args.mesh).name, target=Path(args.target).name,
                                          source_model=Path(args.model).name)
        with atomic_path(args.output) as tmp:  # both files or neither (the cage was written first)
            model.save(tmp)
            write_cage(Vd, model.cage.F)
    else:
        write_cage(Vd, model.cage.F)
    st = rep.stages
    out = {"mode": rep.mode, "cage_out": args.cage_out, "model": args.output,
           "energy_before": rep.energy_before, "energy_after": rep.energy_after,
           "vertex_error_before": st["rest"]["vertex_error"], "vertex_error": rep.vertex_error,
           "vertex_error_rel": rep.vertex_error_rel, "stages": {k: v["vertex_error"] for k, v in st.items()},
           "steps_done": rep.steps_done, "best_step": rep.best_step, "stopped_by": rep.stopped_by,
           "seconds": t.seconds, "device": str(model.device)}
    if args.json:
        emit_json(out)
    elif not args.quiet:
        stop = f", interrupted in the {list(st)[-1]} stage" if rep.interrupted else ""
        print(f"inverse deformation ({out['mode']}{stop}) in {t.seconds:.1f} s: mean vertex error "
              f"{out['vertex_error_before']:.4g} -> {out['vertex_error']:.4g} "
              f"({100 * out['vertex_error_rel']:.3f}% of the bounding-box diagonal)")
        print("  after each stage: " + ", ".join(f"{k} {v:.4g}" for k, v in out["stages"].items()))
        print(f"  wrote {args.cage_out}" + (f" and {args.output}" if args.output else ""))
    return 130 if rep.interrupted else 0
