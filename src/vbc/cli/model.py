"""``vbc fit`` and ``vbc eval``: train a VBC model, evaluate coordinates at points."""
from __future__ import annotations

from pathlib import Path

from .common import (Timer, add_output_flags, check_output_path, emit_json, resolve_device, spinner,
                     warn_if_float32_is_coarse)


def register(sub) -> None:
    from ..energies.smoothness import ENERGIES
    from ..training.config import MAX_BATCH
    from ..training.presets import DEFAULT_PRESET, PRESETS, describe_default, describe_stop

    p = sub.add_parser("fit", help="train variational barycentric coordinates for a cage",
                       description="Fit a VBC model (paper §4-6) to a cage and save it to one file. Ctrl-C "
                                   "stops, saves the best checkpoint so far and exits with code 130.")
    p.add_argument("cage")
    p.add_argument("--mesh", help="interior mesh whose vertices the simplices must cover")
    p.add_argument("--energy", choices=ENERGIES, default=ENERGIES[0],
                   help="tv (total variation), wtv (weighted TV), dirichlet (default %(default)s)")
    p.add_argument("--preset", choices=list(PRESETS), default=DEFAULT_PRESET,
                   help="; ".join(f"{n}: {ps.summary}" for n, ps in PRESETS.items()) + " (default %(default)s)")
    p.add_argument("--steps", type=int,
                   help="run exactly N Adam steps (default: stop when the energy has converged: "
                        + describe_stop() + ")")
    p.add_argument("--batch", type=int, help=f"interior samples per step, at most {MAX_BATCH:,} (default: the "
                                             f"preset's; {describe_default('batch')})")
    p.add_argument("--lr", type=float, help=f"learning rate (default: the preset's; {describe_default('lr')})")
    p.add_argument("--max-per-vertex", type=int, metavar="M",
                   help="M_p: virtual simplices kept per cage vertex (default: the preset's; 28 in 2D, 80 in 3D, "
                        "the paper's, and 480 in 3D with --preset quality); more reach lower energies on detailed "
                        "3D cages at a higher cost per step (bench/bench_simplex_budget.md)")
    p.add_argument("--seed", type=int, default=0, help="random seed, 0..2^32-1 (default %(default)s)")
    p.add_argument("--device", default="cpu", help="cpu, cuda or auto (default cpu)")
    p.add_argument("-o", "--output", required=True, help="model file to write (.vbc)")
    add_output_flags(p)
    p.set_defaults(func=run_fit)

    e = sub.add_parser("eval", help="coordinates of a trained model at points",
                       description="Evaluate a VBC model at points given in the cage's units; "
                                   "writes an N x K array in the order of the cage file's vertices.")
    e.add_argument("model")
    e.add_argument("points", help=".npy (N x d) or text file with one point per line")
    e.add_argument("-o", "--output", required=True, help="output .npy")
    e.add_argument("--outside", choices=["error", "nan"], default="error",
                   help="points outside the cage: error (exit 2, default) or nan rows")
    e.add_argument("--dtype", choices=["float32", "float64"], default="float32")
    e.add_argument("--device", default="cpu")
    add_output_flags(e)
    e.set_defaults(func=run_eval)


STOP_REASONS = {"steps": "the step count (--steps)", "plateau": "the plateau rule (the energy converged)",
                "max_steps": "the most steps (the plateau rule did not fire)", "interrupt": "Ctrl-C (interrupted)",
                "diverged": "divergence (NaN or infinite parameters)"}


def run_fit(args) -> int:
    from ..geometry.io import read_cage, read_interior_mesh
    from ..training.config import TrainConfig, check_seed
    from ..training.fit import fit

    TrainConfig().with_overrides(steps=args.steps, batch=args.batch, lr=args.lr)  # flags checked before any work
    check_seed(args.seed)
    check_output_path(args.output, (".vbc", ".safetensors"))
    dev = resolve_device(args.device)
    cage = read_cage(args.cage)
    mesh_v = read_interior_mesh(args.mesh, cage).V if args.mesh else None
    quiet = args.quiet or args.json
    with Timer() as t:
        model = fit(cage, mesh_v, energy=args.energy, preset=args.preset, steps=args.steps, batch=args.batch,
                    lr=args.lr, seed=args.seed, device=dev, quiet=quiet, max_per_vertex=args.max_per_vertex)
    vs = model.vs
    rep = model.report
    model.save(args.output)
    out = {"cage": args.cage, "model": args.output, "dim": cage.dim, "cage_vertices": cage.n_vertices,
           "simplices": int(len(vs.simplices)), "energy": args.energy, "preset": args.preset,
           "steps_done": rep.steps_done, "best_step": rep.best_step, "loss": rep.best_loss,
           "stopped_by": rep.stopped_by, "warm_steps": rep.warm_steps, "train_loss": rep.final_loss, "train_seconds": rep.seconds,
           "seconds": t.seconds, "device": str(dev)}
    if args.json:
        emit_json(out)
    elif not args.quiet:
        print(f"{Path(args.cage).name}: {cage.dim}D, {cage.n_vertices} vertices, {len(vs.simplices)} virtual simplices")
        print(f"  {args.energy} fit, preset {args.preset}: {rep.steps_done} steps in {rep.seconds:.1f} s on {dev}, "
              f"stopped by {STOP_REASONS.get(rep.stopped_by, rep.stopped_by)}; kept the model of step "
              f"{rep.best_step}, loss {rep.best_loss:.4g}")
        print(f"  saved {args.output}")
    return 130 if rep.interrupted else 0


def run_eval(args) -> int:
    import numpy as np

    from ..coordinates import evaluate
    from ..field.model import load_model
    from ..geometry.io import read_points, save_npy

    check_output_path(args.output, (".npy",))
    model = load_model(args.model, device=resolve_device(args.device))
    X = read_points(args.points, model.cage.dim)
    with Timer() as t, spinner("eval", args.quiet or args.json or len(X) < 200_000):
        W = evaluate(model, X, outside=args.outside)
    warn_if_float32_is_coarse(model.cage, args.dtype, "--dtype float64")
    save_npy(args.output, W.astype(np.dtype(args.dtype)))
    if args.json:
        emit_json({"points": len(X), "cage_vertices": model.cage.n_vertices, "output": args.output,
                   "outside": int(np.isnan(W[:, 0]).sum()), "seconds": t.seconds})
    elif not args.quiet:
        print(f"wrote {args.output}: {W.shape[0]} x {W.shape[1]} coordinates ({t.seconds:.2f} s)")
    return 0
