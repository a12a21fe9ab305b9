"""VBC model benchmark: training time, inference time and final energies, default vs paper preset.

For each cage: fit the default ('fast') preset and the paper preset with the same steps and batch
(Table 1), measure both final energies the same way and the energy of the randomly initialized
field, and time inference of 2,000 points. The ruler is the one bench_baselines applies to every
method (vbc.metrics: the P1 interpolant of W sampled at the vertices of one fine reference mesh),
with the mesh-free Monte Carlo estimate (vbc.metrics.sampled_energies) beside it. Neither is a
training objective: a finite-difference estimate at the training spacing h is blind to detail
finer than h, and the axis-aligned one rewards fields trained with it (see the README). 3D paper-preset fits are long on a CPU: with --quick (or
paper_steps3d) the paper preset runs fewer steps and its full training time is extrapolated from
the measured time per step, which the table says.
"""
from __future__ import annotations

import argparse
import json
from dataclasses import replace

import numpy as np
import torch

from bench.common import DATA, median_time, write_table

PAPER_TABLE2 = {"woody": (1.37, 4.66), "gecko": (1.36, 4.49), "horse": (11.88, 42.70),
                "armadillo": (43.05, 169.66)}  # training minutes, inference ms (GPU, paper)
CAGES = {"woody": ("2d/woody_cage.txt", "2d/woody_mesh.obj"), "gecko": ("2d/gecko_cage.txt", None),
         "horse": ("3d/horse_cage.obj", "3d/horse_mesh.obj"),
         "armadillo": ("3d/armadillo_cage.obj", "3d/armadillo_mesh.obj")}


def run_one(name: str, energy: str, presets: list[str], steps: dict, seed: int = 0) -> dict:
    from vbc.field.model import VBCModel
    from vbc.geometry import read_cage, read_mesh, sample_inside
    from vbc.simplices import build_virtual_simplices
    from vbc.metrics import reference_mesh
    from vbc.training import get_preset, train

    cf, mf = CAGES[name]
    cage = read_cage(DATA / cf)
    mesh_v = read_mesh(DATA / mf).V if mf else None
    vs = build_virtual_simplices(cage, mesh_v, seed=seed)
    X = cage.norm.from_unit(sample_inside(cage, 2000, np.random.default_rng(7)))
    ref = reference_mesh(cage)
    out = {"cage": name, "dim": cage.dim, "simplices": len(vs.simplices), "energy": energy,
           "reference_vertices": ref.n_vertices}
    for pn in presets:
        ps = get_preset(pn)
        tc = replace(ps.train(cage.dim), steps=steps.get(pn, ps.train(cage.dim).steps))
        m = VBCModel(vs, ps.field, seed=seed)
        e_init = _energies(m, ref, energy)
        rep = train(m, energy, tc, seed=seed, quiet=True)
        full_steps = ps.train(cage.dim).steps
        # the preset's own rule (a plateau stop may end before its most steps) is a full fit; a
        # forced shorter run is extrapolated to the preset's steps from its time per step
        shortened = pn in steps and steps[pn] < full_steps
        t_full = rep.seconds / max(rep.steps_done, 1) * full_steps if shortened else rep.seconds
        m.eval()
        t_inf = median_time(lambda: m(X), repeat=9)
        out[pn] = {"steps": rep.steps_done, "train_s": rep.seconds, "train_s_full": t_full,
                   "extrapolated": shortened, "stopped_by": rep.stopped_by, "infer_ms": 1e3 * t_inf,
                   "energy_init": e_init["p1"], "energy_final": (e_fin := _energies(m, ref, energy))["p1"],
                   "sampled_init": e_init["sampled"], "sampled_final": e_fin["sampled"],
                   "field": ps.field.as_dict(), "train": tc.as_dict()}
        print(name, pn, json.dumps(out[pn], default=float)[:300], flush=True)
    return out


def _energies(model, ref, energy: str) -> dict:
    """``energy`` ('tv' or 'dirichlet') of ``model`` on the reference mesh (P1) and sampled."""
    from vbc.metrics import dirichlet_energy, sampled_energies, total_variation

    W = model(ref.V)
    p1 = total_variation(ref, W) if energy == "tv" else dirichlet_energy(ref, W)
    sm = sampled_energies(model)
    return {"p1": p1, "sampled": sm["sampled_tv" if energy == "tv" else "sampled_dirichlet"]}


def main(quick: bool = False, cages=None, energy: str = "tv", presets=("fast", "paper"),
         fast_steps3d: dict | None = None, paper_steps3d: int = 100, name: str | None = None,
         paper_steps2d: int | None = None) -> None:
    torch.manual_seed(0)
    cages = cages or (["woody", "gecko"] if quick else ["woody", "gecko", "horse", "armadillo"])
    results = []
    for c in cages:
        dim = 2 if c in ("woody", "gecko") else 3
        steps = {}
        if quick:
            steps = {"fast": 300, "paper": 300} if dim == 2 else {"fast": 100, "paper": 20}
        elif dim == 2 and paper_steps2d:
            steps = {"paper": paper_steps2d}
        elif dim == 3:
            # extrapolated: a full 3D paper-preset fit takes hours on 2 cores
            steps = {"paper": paper_steps3d}
            if fast_steps3d and c in fast_steps3d:
                steps["fast"] = fast_steps3d[c]
        results.append(run_one(c, energy, list(presets), steps))
    write_results(results, energy, name or ("bench_model" if not quick else "bench_model_quick"))


def write_results(results: list[dict], energy: str, name: str) -> None:
    rows = []
    for r in results:
        f, p = r.get("fast"), r.get("paper")
        pt = PAPER_TABLE2[r["cage"]]

        def minutes(x):
            return "-" if x is None else f"{x['train_s_full'] / 60:.2f}{'*' if x['extrapolated'] else ''}"

        fsteps = "-" if f is None else f"{f['steps']} ({f.get('stopped_by', 'steps')})"
        row = [r["cage"], r["simplices"], minutes(f), fsteps, f["infer_ms"] if f else "-", minutes(p),
               p["infer_ms"] if p else "-", pt[0], pt[1]]
        if f and p:
            row += [p["train_s_full"] / max(f["train_s_full"], 1e-9), f["energy_init"], f["energy_final"],
                    p["energy_final"], f["energy_final"] / p["energy_final"],
                    f"{f['sampled_final']:.3f} / {p['sampled_final']:.3f}"]
        elif f:
            row += ["-", f["energy_init"], f["energy_final"], "-", "-", f"{f['sampled_final']:.3f} / -"]
        rows.append(row)
    header = ["cage", "simplices", "default train (min)", "default steps (stopped by)", "default infer 2k (ms)",
              "paper-preset train (min)",
              "paper-preset infer (ms)", "paper Table 2 train (min, GPU)", "paper Table 2 infer (ms, GPU)",
              "speed-up", f"{energy} random init", f"{energy} default", f"{energy} paper preset",
              "default / paper energy", f"sampled {energy} default / paper"]
    notes = ("Default = preset 'fast'; paper preset = Table 1 + 5x256 MLP, 16x4 hash grid (2^19), dense head. "
             "The default runs its own rule (rate 1e-2 2D / 5e-3 3D with warm-up and cosine decay, stopped at the "
             "plateau of the energy, at most 1,200 / 1,500 steps); the paper preset Table 1's fixed 2,000 / 3,000 "
             "steps at 1e-3 / 5e-4, same batch. Energies (unit frame) on bench_baselines' ruler: "
             "P1 interpolant of W at the vertices of one reference mesh (h = 0.01 2D, 0.03 3D); "
             "'sampled' = vbc.metrics.sampled_energies (200k points, random-direction central "
             "differences, h = 2.5e-3). "
             "'*' = training time extrapolated to the full Table 1 steps from the measured time per step "
             "(that run did fewer steps; its energy is then the energy after those steps only).")
    write_table(name, f"VBC training and inference ({energy})",
                header, rows, notes, extra={"results": results})


if __name__ == "__main__":
    ap = argparse.ArgumentParser()
    ap.add_argument("--quick", action="store_true")
    ap.add_argument("--cages", nargs="*")
    ap.add_argument("--energy", default="tv")
    ap.add_argument("--presets", nargs="*", default=["fast", "paper"])
    ap.add_argument("--fast-steps3d", nargs="*", default=[], metavar="CAGE=STEPS",
                    help="run the default preset for fewer steps on these 3D cages (time extrapolated)")
    ap.add_argument("--paper-steps3d", type=int, default=100)
    ap.add_argument("--paper-steps2d", type=int, help="paper preset steps in 2D (default: all; time extrapolated)")
    ap.add_argument("--name", help="table name (default bench_model)")
    ap.add_argument("--merge", nargs="*", help="only rewrite the table from these result JSON files")
    a = ap.parse_args()
    if a.merge:
        res = [r for f in a.merge for r in json.load(open(f))["results"]]
        write_results(res, a.energy, a.name or "bench_model")
        raise SystemExit(0)
    fs = {k: int(v) for k, v in (x.split("=") for x in a.fast_steps3d)}
    main(a.quick, a.cages, a.energy, a.presets, fs, a.paper_steps3d, a.name, a.paper_steps2d)
