"""Does the simplex budget M_p limit the energy VBC can reach? (issue 15 §1, the armadillo gap)

bench/bench_convergence.md leaves the armadillo 1.25x LBC's TV and 1.62x harmonic's Dirichlet
whatever the optimizer lever. This fits the same cage with more virtual simplices per vertex
(M_p = 80, the paper's Table 1 value and vbc's default, against larger budgets), at one fixed budget of
Adam steps (the 10x rate, constant, as the best optimizer lever there), and measures the
energies on the ruler of bench_convergence (vbc.metrics.sampled_energies, 200k points) against the
same peers (bench_baselines' classical_peers).

Run: ``.venv/bin/python -m bench.bench_simplex_budget [--cases armadillo horse] [--mp 80 240 480] [--steps 500]``;
with ``--steps 0 --out bench_simplex_budget_default`` the fits use the default preset's own stop rule.
(one process, one thread: minutes per cage).
"""
from __future__ import annotations

import argparse
import time
from dataclasses import replace

from .bench_convergence import PEER, RULER, timed_peers
from .common import DATA, write_table

CASES = {"horse": ("3d/horse_cage.obj", "3d/horse_mesh.obj"),
         "armadillo": ("3d/armadillo_cage.obj", "3d/armadillo_mesh.obj"),
         "woody": ("2d/woody_cage.txt", "2d/woody_mesh.obj")}


def run(cases: list[str], budgets: list[int], steps: int, energies: list[str]) -> list[list]:
    import torch

    import vbc
    from vbc.field.model import VBCModel
    from vbc.metrics import sampled_energies
    from vbc.simplices import build_virtual_simplices
    from vbc.training import get_preset
    from vbc.training.fit import train

    torch.set_num_threads(1)
    ps = get_preset("fast")
    rows = []
    for name in cases:
        cage_f, mesh_f = CASES[name]
        cage = vbc.read_cage(DATA / cage_f)
        mesh = vbc.read_mesh(DATA / mesh_f).V[:, : cage.dim]
        peers = timed_peers(cage, False, 200_000)
        tc = ps.train(cage.dim) if steps == 0 else replace(  # 0: the default preset's own rule (plateau stop)
            ps.train(cage.dim), steps=steps, stop="fixed", schedule="step", warmup=0, warm_start="none")
        for mp in budgets:
            t0 = time.perf_counter()
            vs = build_virtual_simplices(cage, mesh, max_per_vertex=mp, seed=0)
            t_build = time.perf_counter() - t0
            for energy in energies:
                model = VBCModel(vs, ps.field, seed=0)
                rep = train(model, energy, tc, seed=0)
                model.eval()
                e = sampled_energies(model, n=200_000)[RULER[energy]]
                peer = peers[PEER[energy]]
                rows.append([name, energy, mp, len(vs.simplices), rep.steps_done, t_build, rep.seconds, e, PEER[energy],
                             peer[RULER[energy]], e / peer[RULER[energy]], (t_build + rep.seconds) / peers["lbc"]["seconds"]])
                print(rows[-1], flush=True)
    return rows


def main(quick: bool = False, cases: list[str] | None = None, budgets: list[int] | None = None,
         steps: int | None = None, energies: list[str] | None = None, out: str | None = None) -> None:
    """Run and write bench/bench_simplex_budget.md (``quick``: the horse, M_p 80 / 160, 50 steps,
    written to bench_simplex_budget_quick.md)."""
    cases = cases or (["horse"] if quick else ["armadillo", "horse"])
    budgets = budgets or ([80, 160] if quick else [80, 240, 480])
    steps = (50 if quick else 500) if steps is None else steps
    energies = energies or list(PEER)
    rows = run(cases, budgets, steps, energies)
    fit_text = ("the default preset's own rule (warm-up + cosine, plateau stop, at most 1,200 / 1,500 steps)"
                if steps == 0 else f"{steps} Adam steps at its 10x rate, constant (no schedule, no warm start)")
    write_table(out or ("bench_simplex_budget_quick" if quick else "bench_simplex_budget"),
                "Simplex budget M_p against the energy VBC reaches",
                ["cage", "energy", "M_p", "kept simplices", "steps", "build s", "fit s", "ruler energy", "peer",
                 "peer energy", "ratio to peer", "time / LBC's"], rows,
                f"Fit: preset 'fast' field, {fit_text}, the same seed and initial field for every M_p, one "
                "thread. Ruler and peers as "
                "bench/bench_convergence.md (sampled energies, 200k points; LBC / harmonic on their own meshes). "
                "time / LBC's = (build + fit) / LBC's set-up time, in this process."
                + (" QUICK run: not for quoting." if quick else ""),
                {"settings": {"cases": cases, "mp": budgets, "steps": steps, "energies": energies}})


if __name__ == "__main__":
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--cases", nargs="*", default=None, choices=list(CASES))
    ap.add_argument("--mp", nargs="*", type=int, default=None, help="M_p values (default 80 240 480)")
    ap.add_argument("--steps", type=int, default=None,
                    help="Adam steps per fit (default 500); 0: the default preset's own stop rule")
    ap.add_argument("--out", default=None, help="table name in bench/ (default bench_simplex_budget)")
    ap.add_argument("--energies", nargs="*", default=None, choices=list(PEER))
    ap.add_argument("--quick", action="store_true", help="the horse, M_p 80 / 160, 50 steps: checks the script")
    a = ap.parse_args()
    main(a.quick, a.cases, a.mp, a.steps, a.energies, a.out)
