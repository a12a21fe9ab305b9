"""Where a fit's checkpoints are measured: on training samples or on held-out ones.

Every ``eval_every`` steps a fit measures its energy at fixed samples; the lowest checkpoint is
the model kept, and the plateau rule stops on those values. With ``checkpoint='pool'`` the
samples are the pool's first batch, which the field also trains on; with ``'held-out'`` they
are a batch of their own stream that no step sees. This benchmark runs, per cage and energy,
one default fit (preset 'fast', seed 0, the plateau rule) with each, in one process, and
reports the steps, where it stopped, the seconds, the checkpoint energy the fit reports and the
ruler's energy (``vbc.metrics.sampled_energies``, 200k points of the ruler's own stream).

Run: ``.venv/bin/python -m bench.bench_checkpoints [--cases woody horse] [--quick]`` (about 6 min).
"""
from __future__ import annotations

import argparse
import time

from .bench_convergence import PEER, RULER, selected_cases
from .common import DATA, write_table

MODES = ("pool", "held-out")


def run_cage(name: str, cage_f: str, mesh_f: str | None, quick: bool) -> list:
    import vbc
    from vbc.field.model import VBCModel
    from vbc.metrics import sampled_energies
    from vbc.simplices import build_virtual_simplices
    from vbc.training import get_preset
    from vbc.training.fit import train

    from .bench_convergence import timed_peers

    cage = vbc.read_cage(DATA / cage_f)
    mesh_v = vbc.read_mesh(DATA / mesh_f).V[:, : cage.dim] if mesh_f and (DATA / mesh_f).exists() else None
    n_ruler = 5_000 if quick else 200_000
    peers = timed_peers(cage, quick, n_ruler, label=name)
    ps = get_preset("fast")
    vs = build_virtual_simplices(cage, mesh_v, seed=0)
    rows = []
    for energy in ("tv", "dirichlet"):
        key = RULER[energy]
        peer = peers[PEER[energy]][key]
        for mode in MODES:
            tc = ps.train(cage.dim).with_overrides(checkpoint=mode, steps=30 if quick else None)
            model = VBCModel(vs, ps.field, seed=0)
            t0 = time.perf_counter()
            rep = train(model, energy, tc, seed=0)
            sec = time.perf_counter() - t0
            model.eval()
            e = sampled_energies(model, n=n_ruler)[key]
            vol = abs(cage.volume()) * cage.norm.scale ** cage.dim  # the checkpoint's mean -> an integral
            rows.append([name, energy, mode, rep.steps_done, rep.best_step, rep.stopped_by, sec,
                         rep.best_loss * vol, e, e / peer, peers[PEER[energy]]["seconds"]])
            print(rows[-1], flush=True)
    return rows


def main(cases: list[str] | None = None, quick: bool = False) -> None:
    rows = [row for case in selected_cases(cases) for row in run_cage(*case, quick)]
    header = ["cage", "energy", "checkpoint samples", "steps", "kept step", "stopped by", "fit s",
              "checkpoint energy", "ruler", "ratio to peer", "fit s / peer's set-up"]
    fmt = [[*r[:6], f"{r[6]:.1f}", f"{r[7]:.4g}", f"{r[8]:.4g}", f"{r[9]:.4f}", f"{r[6] / r[10]:.2f}"]
           for r in rows]
    notes = (
        "One default fit (preset 'fast', seed 0, plateau rule) per row, TrainConfig.checkpoint set as named; "
        "one cage at a time in one process, the same simplices and initial field for both rows of a pair. "
        "'pool': the checkpoints are measured on the pool's first batch (training samples); 'held-out': on a "
        "batch of the same size from a stream of its own. Checkpoint energy: the kept checkpoint's estimate "
        "(mollified finite differences, fixed directions) as an integral over the cage. Ruler: "
        "vbc.metrics.sampled_energies (200k points, h = 2.5e-3, its own stream). Peers as "
        "bench/bench_convergence.md (LBC for TV, harmonic for Dirichlet); fit s / peer's set-up leaves out "
        "the simplices' build.")
    write_table("bench_checkpoints_quick" if quick else "bench_checkpoints",
                "Checkpoints on training samples or held-out ones", header, fmt,
                notes + (" QUICK run: not for quoting." if quick else ""), {"rows": rows})


if __name__ == "__main__":
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--cases", nargs="*", help="only these cages (woody gecko horse armadillo)")
    ap.add_argument("--quick", action="store_true", help="a few steps and a small ruler: checks the script")
    a = ap.parse_args()
    main(a.cases, a.quick)
