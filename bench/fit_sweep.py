"""One VBC fit with a chosen field and finite-difference set-up, measured on the metrics' ruler.

How the default preset's hash grid and finite-difference spacing were chosen (bench/fit_sweep.md
lists each run's command and output). Run:
``.venv/bin/python -m bench.fit_sweep CAGE ENERGY LEVELS MAX_RES H STEPS [fd=axes] [preset=paper] [r=R]``
e.g. ``2d/woody_cage.txt tv 8 64 0.005 2000``. Prints one JSON line: fit seconds, the energy the
training measured (vbc.training.measure_energy, all-axes differences at h = 0.025), and the P1
metrics of vbc.metrics on the cage's reference mesh, with the part of the Dirichlet energy that
lies within 0.005 of the cage boundary (``dirichlet_band``; the samples within r of the boundary
are dropped in training, so a wide r leaves that band untrained).
"""
from __future__ import annotations

import json
import sys
import time
from dataclasses import replace

from .common import DATA


def main(argv: list[str]) -> None:
    import vbc
    from vbc.metrics import element_dirichlet, evaluate_metrics, reference_mesh
    from vbc.training import get_preset, measure_energy

    cage_f, energy, levels, max_res, h, steps = argv[:6]
    extra = dict(a.split("=", 1) for a in argv[6:])
    cage = vbc.read_cage(DATA / cage_f)
    ps = get_preset(extra.get("preset", "fast"))
    fc = replace(ps.field, levels=int(levels), max_resolution=int(max_res))
    base = ps.train(cage.dim)
    tc = replace(base, h=float(h), steps=int(steps), fd=extra.get("fd", base.fd), r=float(extra.get("r", base.r)))
    t = time.perf_counter()
    m = vbc.fit(cage, energy=energy, seed=0, device="cpu", quiet=True,
                preset=replace(ps, name="sweep", field=fc, **{f"train{cage.dim}d": tc}))
    secs = time.perf_counter() - t
    ref = reference_mesh(cage)
    r = evaluate_metrics(m, ref, None, None)
    band = cage.boundary_distance_unit(ref.Vn[ref.T].mean(1)) < 0.005
    r["dirichlet_band"] = float(element_dirichlet(ref, m(ref.V))[band].sum())
    print(json.dumps({"args": argv, "fit_s": round(secs, 1),
                      "measured": round(measure_energy(m, energy, get_preset("paper").train(cage.dim)), 3),
                      **{k: round(r[k], 3) for k in ("dirichlet", "dirichlet_band", "tv", "locality", "min_W")}}))


if __name__ == "__main__":
    main(sys.argv[1:])
