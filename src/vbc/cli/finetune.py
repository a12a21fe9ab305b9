"""``vbc finetune`` (ARAP, paper §5.4) and ``vbc invert`` (inverse deformation, paper §5.5)."""
from __future__ import annotations

from pathlib import Path

import numpy as np

from ..errors import VBCError
from .common import Timer, add_output_flags, emit_json, resolve_device


def register(sub) -> None:
    p = sub.add_parser("finetune", help="fine-tune a VBC model with a deformation-aware energy (ARAP)",
                       description="Fine-tune a fitted VBC model so that the deformation a deformed cage "
                                   "induces on an interior mesh is as rigid as possible (paper §5.4): "
                                   "surface ARAP in 3D, ARAP of the triangle mesh in 2D. Coordinates stay "
                                   "valid (barycentric by construction).")
    p.add_argument("model", help="fitted model (.vbc from 'vbc fit')")
    p.add_argument("--energy", choices=["arap"], default="arap", help="energy to minimize (default arap)")
    p.add_argument("--mesh", required=True, help="rest interior mesh (triangles) inside the cage")
    p.add_argument("--deformed-cage", required=True, metavar="CAGE2",
                   help="deformed cage, same vertices in the same order (.obj/.off/.ply/.stl/.txt/.npy)")
    p.add_argument("-o", "--output", required=True, metavar="MODEL2", help="fine-tuned model (.vbc)")
    p.add_argument("--steps", type=int, default=None,
                   help="Adam steps (default from the model's preset: 1200 for 'paper' models, as the paper; "
                        "3600 for the default 'fast' ones)")
    p.add_argument("--batch", type=int, default=None, help="vertices sampled per step, one edge each (default 1024)")
    p.add_argument("--lr-rot", type=float, default=None, help="learning rate of the rotations (default 0.1)")
    p.add_argument("--lr", type=float, default=None,
                   help="learning rate of the network (default: 1e-3 for 'paper' models, as the paper; 3e-2 for "
                        "'fast' ones, measured in bench/finetune_sweep.md)")
    p.add_argument("--decay-every", type=int, default=None,
                   help="multiply the rates by 0.8 every N steps (default 150 'paper', 450 'fast')")
    p.add_argument("--refit-every", type=int, default=None,
                   help="reset the rotations to their best fit every N steps (default 0 'paper', 25 'fast')")
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--device", default="cpu", help="cpu, cuda or auto (default cpu)")
    add_output_flags(p)
    p.set_defaults(func=run_finetune)

    p = sub.add_parser("invert", help="find the cage deformation (and coordinates) reproducing a deformed mesh",
                       description="Inverse deformation (paper §5.5, eq. 20): given the rest mesh and a "
                                   "deformed copy (same vertices, same order), find a deformed cage - first a "
                                   "global similarity, then per-vertex offsets - jointly with the coordinates "
                                   "(or, with --cage-only, with the coordinates fixed).")
    p.add_argument("model", help="fitted model (.vbc from 'vbc fit')")
    p.add_argument("--mesh", required=True, help="rest mesh (triangles) inside the cage")
    p.add_argument("--target", required=True, help="the deformed mesh: same vertex count and order as --mesh")
    p.add_argument("-o", "--output", metavar="MODEL2", help="fine-tuned model (.vbc); required unless --cage-only")
    p.add_argument("--cage-out", required=True, metavar="CAGE2",
                   help="deformed cage to write (3D .obj/.off/.ply/.stl or .npy; 2D .txt or .npy)")
    p.add_argument("--cage-only", action="store_true", help="optimize the cage only, coordinates fixed")
    p.add_argument("--steps", type=int, default=2400,
                   help="joint (cage + network) Adam steps (default 2400; bench/bench_arap.md)")
    p.add_argument("--global-steps", type=int, default=300, help="similarity stage steps (default 300)")
    p.add_argument("--cage-steps", type=int, default=1000, help="cage-only stage steps (default 1000)")
    p.add_argument("--batch", type=int, default=2048, help="surface samples per joint step (default 2048)")
    p.add_argument("--samples", type=int, default=20000, help="surface samples drawn once (default 20000)")
    p.add_argument("--lambda", dest="lam", type=float, default=1e-4, help="Laplacian term weight (default 1e-4)")
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--device", default="cpu", help="cpu, cuda or auto (default cpu)")
    add_output_flags(p)
    p.set_defaults(func=run_invert)


def _check_model_out(path) -> None:
    p = Path(path)
    if p.suffix.lower() not in (".vbc", ".safetensors"):
        raise VBCError(f"{path}: output model must end in .vbc or .safetensors")
    if not p.parent.exists():
        raise VBCError(f"{p.parent}: output directory does not exist; create it first")


def _cage_writer(path, dim: int):
    """Validate the cage output path now; return a function writing (V, F) there atomically."""
    from ..geometry.io import MESH_EXTS, atomic_path, save_npy, write_mesh

    p = Path(path)
    ext = p.suffix.lower()
    if not p.parent.exists():
        raise VBCError(f"{p.parent}: output directory does not exist; create it first")
    if ext == ".npy":
        return lambda V, F: save_npy(p, V)
    if dim == 3 and ext in MESH_EXTS:
        return lambda V, F: write_mesh(p, V, F)
    if dim == 2 and ext == ".txt":
        def write_txt(V, F):
            with atomic_path(p) as tmp:
                np.savetxt(tmp, V, fmt="%.9g")
        return write_txt
    ok = ".obj/.off/.ply/.stl or .npy" if dim == 3 else ".txt or .npy"
    raise VBCError(f"{path}: unknown cage format {p.suffix!r} for a {dim}D cage; use {ok}")


def _read_mesh(path, cage):
    from ..geometry.cage import check_points
    from ..geometry.io import read_mesh

    m = read_mesh(path)
    V = m.V
    if cage.dim == 3 and V.shape[1] == 2:
        V = np.concatenate([V, np.zeros((len(V), 1))], axis=1)
    V = check_points(V, cage.dim, what=f"{path} vertices")
    return V, m.F


def run_finetune(args) -> int:
    from ..geometry.io import read_deformed_cage
    from ..field.model import load_model
    from ..training.finetune import finetune_arap

    _check_model_out(args.output)
    model = load_model(args.model, device=resolve_device(args.device))
    V, F = _read_mesh(args.mesh, model.cage)
    Vd = read_deformed_cage(args.deformed_cage, model.cage)
    quiet = args.quiet or args.json
    with Timer() as t:
        model, rep = finetune_arap(model, V, F, Vd, steps=args.steps, batch=args.batch, lr_rot=args.lr_rot,
                                   lr_net=args.lr, decay_every=args.decay_every, refit_every=args.refit_every,
                                   seed=args.seed, quiet=quiet)
    model.meta["finetune"].update(mesh=Path(args.mesh).name, deformed_cage_file=Path(args.deformed_cage).name,
                                  source_model=Path(args.model).name)
    model.save(args.output)
    out = {"model": args.output, "energy": "arap", "energy_before": rep.energy_before,
           "energy_after": rep.energy_after, "reduction": 1 - rep.energy_after / max(rep.energy_before, 1e-300),
           "steps": rep.steps_done, "best_step": rep.extra["best_step"], "interrupted": rep.interrupted,
           "mesh_vertices": len(V), "seconds": t.seconds, "device": str(model.device)}
    if args.json:
        emit_json(out)
    elif not args.quiet:
        print(f"ARAP fine-tuning, {rep.steps_done} steps in {t.seconds:.1f} s"
              f"{' (interrupted)' if rep.interrupted else ''}: ARAP energy {rep.energy_before:.4g} -> "
              f"{rep.energy_after:.4g} ({100 * out['reduction']:.1f}% lower)")
        print(f"  saved {args.output}")
    return 0


def run_invert(args) -> int:
    from ..errors import MeshError
    from ..field.model import load_model
    from ..training.finetune import invert_deformation

    if not args.cage_only and not args.output:
        raise VBCError("joint inversion changes the coordinates: give -o MODEL2 (or use --cage-only)")
    if args.output:
        _check_model_out(args.output)
    model = load_model(args.model, device=resolve_device(args.device))
    write_cage = _cage_writer(args.cage_out, model.cage.dim)
    V, F = _read_mesh(args.mesh, model.cage)
    T, _ = _read_mesh(args.target, model.cage)
    if len(T) != len(V):
        raise MeshError(f"{args.target}: the target has {len(T)} vertices but the mesh has {len(V)}; "
                        "the target must be the same mesh deformed (same vertices in the same order)")
    quiet = args.quiet or args.json
    with Timer() as t:
        model, Vd, rep = invert_deformation(model, V, F, T, cage_only=args.cage_only, steps=args.steps,
                                            global_steps=args.global_steps, cage_steps=args.cage_steps,
                                            batch=args.batch, lam=args.lam, n_samples=args.samples,
                                            seed=args.seed, quiet=quiet)
    write_cage(Vd, model.cage.F)
    if args.output:
        if not args.cage_only:
            model.meta["finetune"].update(mesh=Path(args.mesh).name, target=Path(args.target).name,
                                          source_model=Path(args.model).name)
        model.save(args.output)
    st = rep.extra["stages"]
    out = {"mode": rep.extra["mode"], "cage_out": args.cage_out, "model": args.output,
           "energy_before": rep.energy_before, "energy_after": rep.energy_after,
           "vertex_error_before": st["rest"]["vertex_error"], "vertex_error": rep.extra["vertex_error"],
           "vertex_error_rel": rep.extra["vertex_error_rel"],
           "stages": {k: v["vertex_error"] for k, v in st.items()}, "steps": rep.steps_done,
           "interrupted": rep.interrupted, "seconds": t.seconds, "device": str(model.device)}
    if args.json:
        emit_json(out)
    elif not args.quiet:
        print(f"inverse deformation ({out['mode']}) in {t.seconds:.1f} s: mean vertex error "
              f"{out['vertex_error_before']:.4g} -> {out['vertex_error']:.4g} "
              f"({100 * out['vertex_error_rel']:.3f}% of the bounding-box diagonal)")
        print("  after each stage: " + ", ".join(f"{k} {v:.4g}" for k, v in out["stages"].items()))
        print(f"  wrote {args.cage_out}" + (f" and {args.output}" if args.output else ""))
    return 0
