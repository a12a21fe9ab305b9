"""Deformation-aware coordinates (paper §7.4): ARAP fine-tuning and inverse deformation.

1. ARAP energy (``vbc.metrics.arap_energy``: uniform weights, best-fit rotations, mean over mesh
   vertices, rest cage's unit frame) of the armadillo and horse surface meshes deformed by every
   deformed cage in ``../shared/data/3d/``, under MVC, harmonic coordinates, weighted-TV VBC and
   weighted-TV VBC fine-tuned with the ARAP energy for that deformed cage (``finetune_arap``).
2. Inverse deformation (``invert_deformation``) of a target that no cage deformation reproduces
   exactly: the armadillo mesh itself twisted about its long (y) axis and bent. Cage-only vs joint
   (cage and coordinates) optimization, starting from the weighted-TV model; mean vertex error.

Run: ``.venv/bin/python -m bench.bench_arap`` (full; ``--medium``: full fits, 300 fine-tuning steps,
3 cages per shape) or ``python -m bench.run_all --only bench_arap
--quick``. The settings used are written into the table notes.
"""
from __future__ import annotations

import copy
import time

import numpy as np

from .common import DATA, write_table

SHAPES = {"armadillo": 10, "horse": 4}


def _settings(quick: bool, medium: bool = False) -> dict:
    if medium:  # the default preset's full fit, a shorter fine-tuning, the first 3 deformed cages
        return {"fit_steps": 3000, "ft_steps": 300, "ft_batch": 1024, "ft_decay_every": 40, "cages": 3,
                "inv_global": 300, "inv_cage": 1000, "inv_joint": 300, "inv_batch": 2048, "inv_lap_batch": 64,
                "inv_decay_every": 40}
    if quick:
        return {"fit_steps": 300, "ft_steps": 120, "ft_batch": 512, "ft_decay_every": 15, "cages": 3,
                "inv_global": 200, "inv_cage": 600, "inv_joint": 120, "inv_batch": 1024, "inv_lap_batch": 32,
                "inv_decay_every": 15}
    # full: the fine-tuning defaults of the model's preset (vbc.training.presets.PRESETS[...].arap)
    return {"fit_steps": 3000, "ft_steps": None, "ft_batch": None, "ft_decay_every": None, "cages": None,
            "inv_global": 300, "inv_cage": 1000, "inv_joint": 2400, "inv_batch": 2048, "inv_lap_batch": 64,
            "inv_decay_every": 300}


def _load(name, n_def):
    from vbc.applications import read_deformed_cage
    from vbc.geometry import read_cage, read_mesh

    cage = read_cage(DATA / f"3d/{name}_cage.obj")
    mesh = read_mesh(DATA / f"3d/{name}_mesh.obj")
    defs = [read_deformed_cage(DATA / f"3d/{name}_cage_deformed_{k}.obj", cage) for k in range(1, n_def + 1)]
    return cage, mesh, defs


def twist_bend(V: np.ndarray, twist: float = 0.9, bend: float = 0.25) -> np.ndarray:
    """Twist about the y axis through the centroid (``twist`` radians end to end) and bend along x."""
    c = V.mean(0)
    X = V - c
    lo, hi = X[:, 1].min(), X[:, 1].max()
    s = (X[:, 1] - lo) / (hi - lo) - 0.5  # in [-0.5, 0.5]
    th = twist * s
    x = np.cos(th) * X[:, 0] + np.sin(th) * X[:, 2]
    z = -np.sin(th) * X[:, 0] + np.cos(th) * X[:, 2]
    x = x + bend * (hi - lo) * s ** 2
    return np.stack([x, X[:, 1], z], 1) + c


def main(quick: bool = False, shapes: dict | None = None, medium: bool = False) -> None:
    from vbc.baselines.harmonic import HarmonicCoordinates
    from vbc.baselines.mvc import MeanValueCoordinates
    from vbc.metrics import arap_energy
    from vbc.simplices import build_virtual_simplices
    from vbc.training import fit
    from vbc.training.arap import finetune_arap
    from vbc.training.inverse import invert_deformation

    st = _settings(quick, medium)
    shapes = shapes or SHAPES
    rows, extra, timing = [], {"settings": st, "quick": quick}, {}
    wtv_models = {}
    for name, n_def in shapes.items():
        cage, mesh, defs = _load(name, min(n_def, st["cages"] or n_def))
        t = time.perf_counter()
        vs = build_virtual_simplices(cage, mesh.V, seed=0)
        model = fit(cage, mesh.V, energy="wtv", preset="fast", steps=st["fit_steps"], seed=0, simplices=vs)
        timing[f"{name}_fit_s"] = time.perf_counter() - t
        wtv_models[name] = (model, cage, mesh)
        Ws = {"wtv VBC": model(mesh.V)}
        t = time.perf_counter()
        Ws["MVC"] = MeanValueCoordinates(cage)(mesh.V)
        timing[f"{name}_mvc_s"] = time.perf_counter() - t
        t = time.perf_counter()
        Ws["harmonic"] = HarmonicCoordinates(cage)(mesh.V)
        timing[f"{name}_harmonic_s"] = time.perf_counter() - t
        for k, Vd in enumerate(defs, 1):
            e = {m: arap_energy(model, Vd, mesh.V, mesh.F, W=W) for m, W in Ws.items()}
            t = time.perf_counter()
            m2, rep = finetune_arap(copy.deepcopy(model), mesh.V, mesh.F, Vd, steps=st["ft_steps"],
                                    batch=st["ft_batch"], decay_every=st["ft_decay_every"], seed=0)
            e["ARAP-tuned VBC"] = arap_energy(m2, Vd, mesh.V, mesh.F)
            ft_s = time.perf_counter() - t
            ft_used = {k: rep.settings.as_dict()[k] for k in ("steps", "batch", "lr_rot", "lr_net", "lr_decay", "decay_every",
                                                 "refit_every")}
            best = min(e, key=e.get)
            rows.append([name, k, e["MVC"], e["harmonic"], e["wtv VBC"], e["ARAP-tuned VBC"],
                         100 * (1 - e["ARAP-tuned VBC"] / e["wtv VBC"]), best, ft_s])
            print(rows[-1], flush=True)
    # inverse deformation on a twisted + bent armadillo
    inv_rows = []
    name = "armadillo" if "armadillo" in wtv_models else next(iter(wtv_models))
    model, cage, mesh = wtv_models[name]
    T = twist_bend(mesh.V)
    res = {}
    for mode in ("cage-only", "joint"):
        t = time.perf_counter()
        _, Vd, rep = invert_deformation(copy.deepcopy(model), mesh.V, mesh.F, T, cage_only=(mode == "cage-only"),
                                        steps=st["inv_joint"], global_steps=st["inv_global"],
                                        cage_steps=st["inv_cage"], batch=st["inv_batch"],
                                        lap_batch=st["inv_lap_batch"], decay_every=st["inv_decay_every"], seed=0)
        res[mode] = (rep, time.perf_counter() - t)
    diag = float(np.linalg.norm(np.ptp(mesh.V, axis=0)))
    rest_err = res["cage-only"][0].stages["rest"]["vertex_error"]
    glob_err = res["cage-only"][0].stages["global"]["vertex_error"]
    for mode, (rep, secs) in res.items():
        inv_rows.append([name, mode, rep.vertex_error, rep.vertex_error_rel * 100,
                         rep.energy_after, secs])
    cut_err = 100 * (1 - res["joint"][0].vertex_error / res["cage-only"][0].vertex_error)
    cut_en = 100 * (1 - res["joint"][0].energy_after / res["cage-only"][0].energy_after)
    extra.update(finetune=ft_used, timing=timing, inverse={"rows": inv_rows, "rest_error": rest_err, "global_error": glob_err,
                                         "bbox_diag": diag, "joint_error_cut_percent": cut_err,
                                         "joint_energy_cut_percent": cut_en})
    mode = "medium" if medium else ("quick" if quick else "full")
    notes = [
        f"Mode: {mode}. Settings: {st}.",
        "ARAP: `vbc.metrics.arap_energy` (uniform weights, best-fit rotations, mean over the surface "
        "mesh's vertices, unit frame of the rest cage). VBC: `vbc.fit(..., energy='wtv', preset='fast', "
        f"steps={st['fit_steps']})`; ARAP-tuned: `finetune_arap` from that model, once per deformed cage, "
        f"{ft_used['steps']} steps, batch {ft_used['batch']} vertices, lr {ft_used['lr_rot']} (rotations) / "
        f"{ft_used['lr_net']} (network), x{ft_used['lr_decay']} every {ft_used['decay_every']} steps, rotations "
        f"reset to their best fit every {ft_used['refit_every']} steps (0 = never; "
        "bench/finetune_sweep.md shows how these were chosen). MVC: Ju et al. 2005; harmonic: `HarmonicCoordinates(cage)` "
        "(default tet mesh h = 0.05). 'cut' = ARAP reduction of tuned vs wtv VBC. 'best' = lowest of the four.",
        "",
        f"## Inverse deformation ({name}, target = the mesh twisted 0.9 rad about y and bent; "
        "no cage deformation reproduces it exactly)",
        "",
        "| shape | mode | mean vertex error | % of bbox diagonal | eq. 20 energy | seconds |",
        "|---|---|---|---|---|---|",
    ]
    for r in inv_rows:
        notes.append(f"| {r[0]} | {r[1]} | {r[2]:.4g} | {r[3]:.3f} | {r[4]:.4g} | {r[5]:.0f} |")
    notes += ["", f"Before (rest mesh vs target): {rest_err:.4g}; after the global similarity: {glob_err:.4g} "
              f"(bbox diagonal {diag:.4g}). Joint optimization cut the vertex error by {cut_err:.0f}% and "
              f"eq. 20 by {cut_en:.0f}% relative to cage-only (paper: by two thirds (Fig. 12) and 37% (Fig. 15)).",
              "Cage-only = similarity, then per-vertex cage offsets with the field fixed (least-squares start, "
              "Adam on eq. 20); joint = cage-only result, then cage offsets and network (lr 1e-2) jointly "
              f"({st['inv_joint']} steps). lambda = 1e-4."]
    notes.append("")
    notes.append("Timings (s): " + ", ".join(f"{k} {v:.0f}" for k, v in timing.items()))
    write_table("bench_arap", "ARAP fine-tuning and inverse deformation (paper §7.4)",
                ["shape", "deformed cage", "MVC", "harmonic", "wtv VBC", "ARAP-tuned VBC", "cut %", "best",
                 "tune s"], rows, notes="\n".join(notes), extra=extra)


if __name__ == "__main__":
    import sys

    only = [a.split("=", 1)[1] for a in sys.argv if a.startswith("--shapes=")]
    main(quick="--quick" in sys.argv, medium="--medium" in sys.argv,
         shapes={k: SHAPES[k] for k in only[0].split(",")} if only else None)
