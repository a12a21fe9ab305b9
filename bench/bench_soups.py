"""Cages of overlapping closed parts (soups): coverage with crossings of inner faces refused
(every crossing, as on a clean cage: the rule before) and allowed where the domain lies on both
sides (:mod:`vbc.simplices.crossings`).

Cages (made here, seeded): the five of ``tests/test_cage_kinds.py::_soups`` (two cubes
overlapping by half, a tilted cube through a cube, a cross of two bars, two overlapping cubes and
a third apart, two cubes glued face to face), two unit boxes offset by (0.5, 0.3, 0.2), a torus (24 x 8 sections) through
a sphere (icosphere, 2 subdivisions, radius 0.8), and the shipped armadillo cage with a copy of
it turned 0.5 rad about y and moved by 0.15 of its extent. Per cage and rule, one build in one process
(kernels loaded first): its time, the kept simplices, the interior samples the build reports in
no interior simplex, the share of 200,000 uniform interior points (seed 7) in no kept simplex,
and the lowest winding number over 64 random points in each kept simplex (>= 0.5: none reaches
outside the union).

``python -m bench.bench_soups``
"""
from __future__ import annotations

import sys
import time
import warnings

import numpy as np

from bench.common import DATA, write_table

N_POINTS = 200_000


def _cages():
    import trimesh

    import vbc
    from tests.test_cage_kinds import _soups

    for name, (V, F) in _soups().items():
        yield name, vbc.make_cage(V, F)
    b = trimesh.creation.box()
    yield "two boxes offset by (0.5, 0.3, 0.2)", vbc.make_cage(np.r_[b.vertices, b.vertices + [0.5, 0.3, 0.2]],
                                                               np.r_[b.faces, b.faces + 8])
    t = trimesh.creation.torus(1.0, 0.3, major_sections=24, minor_sections=8)
    s = trimesh.creation.icosphere(2, radius=0.8)
    yield "a torus through a sphere", vbc.make_cage(np.r_[t.vertices, s.vertices],
                                                    np.r_[t.faces, s.faces + len(t.vertices)])
    a = vbc.read_cage(DATA / "3d/armadillo_cage.obj")
    R = trimesh.transformations.rotation_matrix(0.5, [0, 1, 0])[:3, :3]
    ctr, ext = a.V.mean(0), a.V.max(0) - a.V.min(0)
    yield "two armadillos, one turned 0.5 rad and moved", vbc.make_cage(
        np.r_[a.V, (a.V - ctr) @ R.T + ctr + 0.15 * ext], np.r_[a.F, a.F + len(a.V)])


def main(quick: bool = False) -> None:
    """``quick``: the first cage only (checks the script; its table is not for quoting)."""
    import torch

    import vbc.simplices.crossings as CR
    from tests.conftest import simplex_samples
    from vbc.errors import VBCError
    from vbc.geometry import sample_inside
    from vbc.simplices import build_virtual_simplices
    from vbc.simplices.locate import SNAP_TOL, SimplexLocator

    warnings.simplefilter("ignore")  # the soups' one-line notices and the old rule's coverage warnings
    rows = []
    first = True
    for i, (name, cage) in enumerate(_cages()):
        if quick and i:
            break
        if first:  # kernels loaded, not timed
            build_virtual_simplices(cage, seed=0)
            first = False
        X = np.ascontiguousarray(sample_inside(cage, N_POINTS, np.random.default_rng(7)))
        row = [name, cage.n_vertices]
        for allowed in (False, True):
            CR.ENABLED = allowed
            t = time.perf_counter()
            try:
                vs = build_virtual_simplices(cage, seed=0)
            except VBCError:  # every simplex crosses a face of the other part
                row += ["refused: no simplex fits", 0, "all", "100.00%", ""]
                continue
            dt = time.perf_counter() - t
            loc = SimplexLocator(cage.Vn[vs.simplices], dtype=torch.float64)
            unc = int((~loc.covered(torch.as_tensor(X), SNAP_TOL).numpy()).sum())
            w = cage.winding_number_unit(simplex_samples(vs.corners_unit, 64, np.random.default_rng(0))).min()
            row += [f"{dt:.1f}", len(vs.simplices), vs.stats.uncoverable_points, f"{100 * unc / N_POINTS:.2f}%",
                    f"{w:.3f}"]
        CR.ENABLED = True
        rows.append(row)
        print(row, flush=True)
    write_table("bench_soups_quick" if quick else "bench_soups", "Soups of overlapping parts: crossings of inner faces refused vs allowed",
                ["cage", "K", "build (s), refused", "kept", "samples in no simplex", "uncovered of 200k",
                 "min winding in kept", "build (s), allowed", "kept", "samples in no simplex", "uncovered of 200k",
                 "min winding in kept"], rows,
                notes="One build per rule, in one process, seed 0; 'samples in no simplex' = the build's own count "
                      "of its 20,000 interior samples that no interior simplex contains (the warning); uncovered = in "
                      "no kept simplex beyond the snap band (vbc eval refuses such points). `python -m bench.bench_soups`.")


if __name__ == "__main__":
    main(quick="--quick" in sys.argv[1:])
