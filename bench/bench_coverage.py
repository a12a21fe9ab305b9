"""Coverage of the domain by the kept simplices: random hole probes alone against them followed
by the exact gap rounds (`vbc.simplices.gaps`).

For each cage, the simplex build is run twice in one process, with ``GAP_ROUNDS = 0`` (the
previous rule: rounds of random probes just outside the kept faces and jittered interior
samples) and with the default, and each kept set is checked against the same 1,000,000
interior points (seeded, uniform): how many lie in no kept simplex (beyond the snap band, where
``vbc eval`` refuses them). Cages: the shipped horse, armadillo, woody and gecko; bench_scale's
armadillo decimated to 441 vertices and woody resampled to 1,000; a decimated icosphere of about
450 vertices (as in bench_hard_cages) and a 576-vertex torus (trimesh.creation.torus, 48 x 12).

``python -m bench.bench_coverage`` (about 5 minutes on 2 cores)
"""
from __future__ import annotations

import time

import numpy as np

from bench.common import DATA, write_table

N_POINTS = 1_000_000


def _cages(quick: bool = False):
    import fast_simplification as fs
    import trimesh

    import vbc
    from bench.bench_scale import make_cage_2d, make_cage_3d

    yield "horse", vbc.read_cage(DATA / "3d/horse_cage.obj")
    yield "armadillo", vbc.read_cage(DATA / "3d/armadillo_cage.obj")
    yield "woody", vbc.read_cage(DATA / "2d/woody_cage.txt")
    yield "gecko", vbc.read_cage(DATA / "2d/gecko_cage.txt")
    if quick:
        return
    p, _ = make_cage_3d("armadillo", 441)
    yield "armadillo K=441", vbc.read_cage(p)
    p, _ = make_cage_2d("woody", 1000)
    yield "woody K=1000", vbc.read_cage(p)
    s = trimesh.creation.icosphere(5)
    v, f = fs.simplify(s.vertices, s.faces, target_reduction=1 - 450 / len(s.vertices))
    yield "sphere K~450", vbc.make_cage(v, f)
    t = trimesh.creation.torus(1.0, 0.35, major_sections=48, minor_sections=12)
    yield "torus K=576", vbc.make_cage(t.vertices, t.faces)


def _uncovered(cage, simplices, X) -> int:
    import torch

    from vbc.simplices.locate import SNAP_TOL, SimplexLocator

    loc = SimplexLocator(cage.Vn[simplices], dtype=torch.float64)
    return int((~loc.covered(torch.as_tensor(X), SNAP_TOL).numpy()).sum())


def main(quick: bool = False) -> None:
    """``quick``: the four shipped cages only."""
    import vbc
    import vbc.simplices.virtual as VV
    from vbc.geometry import sample_inside

    for warm in ("3d/horse_cage.obj", "2d/gecko_cage.txt"):  # 3D and 2D kernels compiled / loaded, not timed
        VV.build_virtual_simplices(vbc.read_cage(DATA / warm), seed=0)
    rows = []
    default_rounds = VV.GAP_ROUNDS
    for name, cage in _cages(quick):
        X = np.ascontiguousarray(sample_inside(cage, N_POINTS, np.random.default_rng(7)))
        res = {}
        for rounds in (0, default_rounds):
            VV.GAP_ROUNDS = rounds
            t = time.perf_counter()
            vs = VV.build_virtual_simplices(cage, seed=0)
            res[rounds] = (time.perf_counter() - t, len(vs.simplices), _uncovered(cage, vs.simplices, X))
        VV.GAP_ROUNDS = default_rounds
        (t0, k0, u0), (t1, k1, u1) = res[0], res[default_rounds]
        rows.append([name, cage.dim, cage.n_vertices, f"{t0:.1f}", k0, u0, f"{t1:.1f}", k1, u1])
        print(rows[-1], flush=True)
    write_table("bench_coverage", "Coverage: random hole probes alone vs followed by exact gap rounds",
                ["cage", "d", "K", "build (s), probes only", "kept", "uncovered of 1M", "build (s), with gap rounds",
                 "kept", "uncovered of 1M"], rows,
                notes="One build each, in one process, seed 0; the same 1,000,000 uniform interior points "
                      "(seed 7) for both kept sets; uncovered = in no kept simplex beyond the snap band "
                      "(vbc eval refuses such points). `python -m bench.bench_coverage`.")


if __name__ == "__main__":
    main()
