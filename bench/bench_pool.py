"""The fit's sample pool: how much it overfits, and what that did to the ruler.

A fit draws one pool of interior samples (``SamplePool``, 100,000 by default) and takes its fixed
batches from it with recurring stencils (each sample's frame axes), so a field can lower its
energy on the pool's stencils more than on fresh ones. This benchmark measures, per cage and
energy, for pools of 100,000 (the default before this benchmark), 300,000 (the default since) and
1,000,000 samples, one default fit each
(seed 0, the plateau rule), in one process:

- the fit's steps, seconds and milliseconds per step (a larger pool leaves more stencils for the
  pair memo to locate);
- the training estimate (mollified, the training frames' first axis) at the kept model on the
  pool's first 100,000 samples and on 100,000 fresh ones (another seed): the overfit gap;
- the ruler (``vbc.metrics.sampled_energies``, 200k points) on its own stream, as the library
  draws it now, and on the fit's stream (``default_rng(seed)``, what it drew before): with the
  fit's stream the ruler's points are mostly the pool's, and the energy reads low.

Run: ``.venv/bin/python -m bench.bench_pool [--cases woody horse] [--quick]`` (about 20 min).
"""
from __future__ import annotations

import argparse
import time
from contextlib import contextmanager

import numpy as np

from .bench_convergence import PEER, RULER, selected_cases
from .common import DATA, write_table

POOLS = (100_000, 300_000, 1_000_000)
GAP_N = 100_000


@contextmanager
def fit_stream_ruler():
    """Within the block the ruler draws from ``default_rng(seed)``, the stream of a fit's pool
    (the library's ruler before it got a stream of its own)."""
    import vbc.metrics as metrics

    saved = metrics.ruler_samples

    def shared(cage, n=200000, h=2.5e-3, seed=0):
        return metrics.draw_ruler_samples(cage, n, h, np.random.default_rng(seed))

    metrics.ruler_samples = shared
    try:
        yield
    finally:
        metrics.ruler_samples = saved


def training_estimate(model, energy: str, tc, pool, frames, n: int, batch: int = 5000) -> float:
    """The fit's estimate of ``energy`` at ``model`` on the first n samples of ``pool`` (their
    frames' first axis), as an integral over the cage (unit frame)."""
    import torch

    from vbc.training.fit import energy_of

    tot = 0.0
    with torch.no_grad():
        for s in range(0, n, batch):
            sl = slice(s, min(s + batch, n))
            v = energy_of(model, energy, pool.X[sl], tc, near=pool.near[sl], directions=frames[sl, 0:1])
            tot += float(v) * (sl.stop - sl.start)
    vol = abs(model.cage.volume()) * model.cage.norm.scale ** model.cage.dim
    return tot / n * vol


def run_cage(name: str, cage_f: str, mesh_f: str | None, quick: bool) -> list:
    import vbc
    from vbc.field.model import VBCModel
    from vbc.metrics import sampled_energies
    from vbc.simplices import build_virtual_simplices
    from vbc.training import get_preset
    from vbc.training.fit import fit_sample_pool, train

    from .bench_convergence import timed_peers

    cage = vbc.read_cage(DATA / cage_f)
    mesh_v = vbc.read_mesh(DATA / mesh_f).V[:, : cage.dim] if mesh_f and (DATA / mesh_f).exists() else None
    n_ruler, gap_n = (5_000, 5_000) if quick else (200_000, GAP_N)
    peers = timed_peers(cage, quick, n_ruler, label=name)
    ps = get_preset("fast")
    tc = ps.train(cage.dim)
    if quick:
        tc = tc.with_overrides(steps=30)
    vs = build_virtual_simplices(cage, mesh_v, seed=0)
    rows = []
    for energy in ("tv", "dirichlet"):
        key = RULER[energy]
        fresh = fit_sample_pool(cage, tc, gap_n, 1000, "cpu")
        fresh_frames = fresh.frames(1001)
        for size in POOLS if not quick else (10_000, 30_000):
            model = VBCModel(vs, ps.field, seed=0)
            t0 = time.perf_counter()
            rep = train(model, energy, tc, seed=0, pool_size=size)
            sec = time.perf_counter() - t0
            model.eval()
            pool = fit_sample_pool(cage, tc, size, 0, "cpu")  # the fit's pool, drawn again
            on_pool = training_estimate(model, energy, tc, pool, pool.frames(1), min(gap_n, size))
            on_fresh = training_estimate(model, energy, tc, fresh, fresh_frames, gap_n)
            e = sampled_energies(model, n=n_ruler)[key]
            with fit_stream_ruler():
                e_old = sampled_energies(model, n=n_ruler)[key]
            peer = peers[PEER[energy]][key]
            rows.append([name, energy, size, rep.steps_done, rep.stopped_by, sec, 1e3 * sec / max(rep.steps_done, 1),
                         on_pool, on_fresh, on_fresh / on_pool - 1, e, e / peer, e_old, e_old / peer])
            print(rows[-1], flush=True)
    return rows


def main(cases: list[str] | None = None, quick: bool = False) -> None:
    rows = [row for case in selected_cases(cases) for row in run_cage(*case, quick)]
    header = ["cage", "energy", "pool", "steps", "stopped by", "fit s", "ms / step", "estimate on the pool",
              "estimate on fresh samples", "overfit gap", "ruler", "ratio to peer", "ruler on the fit's stream",
              "ratio to peer (fit's stream)"]
    fmt = [[*r[:7], f"{r[7]:.4g}", f"{r[8]:.4g}", f"{100 * r[9]:.2f}%", f"{r[10]:.4g}", f"{r[11]:.4f}",
            f"{r[12]:.4g}", f"{r[13]:.4f}"] for r in rows]
    notes = (
        "One default fit (preset 'fast', seed 0, plateau rule) per row, the pool size passed to "
        "vbc.training.fit.train; one cage at a time in one process, the same simplices for every row of a cage. "
        f"Estimates: the fit's mollified finite-difference estimate at the kept model along the first axis of "
        f"each sample's training frame, on the fit's pool (its first {GAP_N:,} samples) and on {GAP_N:,} fresh "
        "samples (pool seed 1000); overfit gap = fresh / pool - 1. Ruler: vbc.metrics.sampled_energies (200k "
        "points, h = 2.5e-3) on its own stream (the library's), and on the fit's stream default_rng(0), whose "
        "points are mostly the pool's (the library's ruler before this benchmark). Peers as "
        "bench/bench_convergence.md (LBC for TV, harmonic for Dirichlet, their ruler on the library's stream; "
        "a classical peer has no training points, so its stream changes only the Monte Carlo noise).")
    write_table("bench_pool_quick" if quick else "bench_pool", "The fit's sample pool: overfitting and the ruler",
                header, fmt, notes + (" QUICK run: not for quoting." if quick else ""), {"rows": rows})


if __name__ == "__main__":
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--cases", nargs="*", help="only these cages (woody gecko horse armadillo)")
    ap.add_argument("--quick", action="store_true", help="a few steps, small pools and ruler: checks the script")
    a = ap.parse_args()
    main(a.cases, a.quick)
