"""Bind and deform: bind time, and deformation time per frame once bound (horse, 48k vertices).

Deformation is ``Binding.deform`` (``W @ V'``, single-threaded numba kernel; dense copy when W is
mostly non-zero, CSR otherwise). For comparison the same product through scipy's CSR and numpy's
BLAS is timed too. Median of repeats over the real deformed cages, on this machine.

Run: ``.venv/bin/python -m bench.bench_deform`` (or ``make bench``).
"""
from __future__ import annotations

import time

import numpy as np
import scipy.sparse as sp

from .common import DATA, median_time, write_table


def _load(name, n_def):
    from vbc.applications import read_deformed_cage
    from vbc.geometry import read_cage, read_mesh

    cage = read_cage(DATA / f"3d/{name}_cage.obj")
    mesh = read_mesh(DATA / f"3d/{name}_mesh.obj")
    suffix = [f"_{k}" for k in range(1, n_def + 1)] if n_def > 1 else [""]
    defs = [read_deformed_cage(DATA / f"3d/{name}_cage_deformed{s}.obj", cage) for s in suffix]
    return cage, mesh, defs


def _frames(b, defs, repeat):
    """Median ms per frame over the deformed cages (each timed ``repeat`` times)."""
    it = iter(range(10 ** 9))

    def one():
        b.deform(defs[next(it) % len(defs)], check=False)

    return median_time(one, repeat=repeat * len(defs), warmup=3) * 1e3


def _top_k(W, k):
    """Keep the k largest |weights| per row and renormalize: a local-support (VBC-like) W."""
    Wd = W.toarray()
    idx = np.argpartition(-np.abs(Wd), k, axis=1)[:, :k]
    vals = np.take_along_axis(Wd, idx, 1)
    vals /= vals.sum(1, keepdims=True)
    n = len(Wd)
    return sp.csr_matrix((vals.ravel(), idx.ravel(), np.arange(0, n * k + 1, k)), shape=W.shape)


def main(quick: bool = False) -> None:
    from vbc.applications import Binding, bind
    from vbc.baselines.mvc import MeanValueCoordinates

    repeat = 5 if quick else 25
    rows = []
    cases = [("horse", 4)] if quick else [("horse", 4), ("armadillo", 10)]
    extra = {}
    for name, n_def in cases:
        cage, mesh, defs = _load(name, n_def)
        t0 = time.perf_counter()
        b = bind(MeanValueCoordinates(cage), mesh.V)
        t_bind = time.perf_counter() - t0
        ms = _frames(b, defs, repeat)
        rows.append([name, "mvc", len(mesh.V), cage.n_vertices, round(100 * b.density, 1),
                     "dense kernel", t_bind, ms])
        # same W through other back ends, for the record
        Wc = b.W
        rows.append([name, "mvc", len(mesh.V), cage.n_vertices, round(100 * b.density, 1),
                     "scipy CSR W @ V'", t_bind, median_time(lambda: Wc @ defs[0], repeat=repeat * 4) * 1e3])
        Wd = Wc.toarray()
        rows.append([name, "mvc", len(mesh.V), cage.n_vertices, round(100 * b.density, 1),
                     "numpy BLAS W @ V'", t_bind, median_time(lambda: Wd @ defs[0], repeat=repeat * 4) * 1e3])
        # a local-support W (8 non-zeros per row), the shape of VBC / LBC / harmonic weights
        bs = Binding(W=_top_k(Wc, 8), X=mesh.V, cage_V=cage.V, cage_F=cage.F, method="top8")
        rows.append([name, "synthetic 8-sparse", len(mesh.V), cage.n_vertices, round(100 * bs.density, 1),
                     "CSR kernel", float("nan"), _frames(bs, defs, repeat)])
        rep = np.abs(b.deform(cage.V) - mesh.V).max() / np.ptp(cage.V, axis=0).max()
        extra[f"{name}_rest_reproduction_error"] = float(rep)
    import os

    extra["load_average_1min"] = os.getloadavg()[0]
    notes = ("Deform = ms per frame (median over repeats x the real deformed cages), once bound; "
             "bind = seconds to evaluate and store the coordinates. `synthetic 8-sparse` keeps the 8 "
             "largest MVC weights per row (renormalized) to time the CSR path that local-support "
             "coordinates (VBC, harmonic, LBC) take; it is not a coordinate method. Floor: < 5 ms per "
             "frame for the horse (48k vertices). Timings on a shared 2-core VM are noisy "
             f"(1-min load average at the end: {extra['load_average_1min']:.1f}).\n"
             "Rest-cage reproduction error (max |W V - X| / cage extent): "
             + ", ".join(f"{k.split('_')[0]} {v:.1e}" for k, v in extra.items() if "reproduction" in k))
    write_table("bench_deform", "Bind and deform (CPU)",
                ["mesh", "coordinates", "vertices", "cage vertices", "non-zeros %", "deform back end",
                 "bind s", "deform ms/frame"], rows, notes=notes, extra=extra)


if __name__ == "__main__":
    import sys

    main(quick="--quick" in sys.argv)
