"""How the ARAP fine-tuning defaults of 'fast'-preset models were chosen (bench/finetune_sweep.md).

The paper's learning rates (network 1e-3, rotations 0.1, x0.8 every 150 of 1200 steps) are for its
network (5 x 256 MLP, 2^19 hash table). On the default preset's smaller field they leave the ARAP
energy of the armadillo well above MVC's. This sweep fine-tunes one weighted-TV armadillo model
(``vbc.fit(..., energy='wtv', preset='fast')``, 3,000 steps) for three deformed cages with several
network learning rates, with and without resetting the rotations to their best fit every 25 steps,
and lists MVC and harmonic coordinates beside them (``vbc.metrics.arap_energy``).

Run: ``.venv/bin/python -m bench.finetune_sweep`` (about 20 minutes on 2 CPU cores).

``--hard``: the follow-up for the cage where the default fell above MVC after the flat-part rule
(armadillo 9, bench/bench_arap.md): the default against longer, larger-batch and faster-rate
fine-tunings of that cage only (bench/finetune_sweep_hard.md, about 10 minutes).
"""
from __future__ import annotations

import copy
import time

from .bench_arap import _load
from .common import write_table

CAGES = (1, 3, 8)
PAPER = {"steps": 1200, "batch": 1024, "lr_net": 1e-3, "lr_rot": 0.1, "decay_every": 150, "refit_every": 0}
VARIANTS = [  # name, settings (the paper's unless given)
    ("paper (lr 1e-3)", {}),
    ("lr 1e-2", {"lr_net": 1e-2}),
    ("lr 3e-2", {"lr_net": 3e-2}),
    ("lr 3e-2, refit 25", {"lr_net": 3e-2, "refit_every": 25}),
    ("lr 3e-2, refit 25, 2400 steps", {"lr_net": 3e-2, "refit_every": 25, "steps": 2400, "decay_every": 300}),
    ("default: lr 3e-2, refit 25, 3600 steps", {"lr_net": 3e-2, "refit_every": 25, "steps": 3600,
                                                "decay_every": 450}),
]
DEFAULT = {"lr_net": 3e-2, "refit_every": 25, "steps": 3600, "decay_every": 450}
"""The fast preset's fine-tuning when --hard was run, over PAPER's batch of 1,024 (the preset now
samples 4,096, the 'batch 4096' variant): the --hard table's 'default' row."""
HARD_CAGES = (9,)
HARD_VARIANTS = [  # name, settings (the default's unless given)
    ("default", {}),
    ("4800 steps, x0.8 every 600", {"steps": 4800, "decay_every": 600}),
    ("6000 steps, x0.8 every 750", {"steps": 6000, "decay_every": 750}),
    ("batch 4096", {"batch": 4096}),
    ("refit 5", {"refit_every": 5}),
    ("network lr 5e-2", {"lr_net": 5e-2}),
]


def main(hard: bool = False) -> None:
    from vbc.baselines.harmonic import HarmonicCoordinates
    from vbc.baselines.mvc import MeanValueCoordinates
    from vbc.metrics import arap_energy
    from vbc.training import fit
    from vbc.training.arap import finetune_arap

    cages, variants, base = (HARD_CAGES, HARD_VARIANTS, {**PAPER, **DEFAULT}) if hard else (CAGES, VARIANTS, PAPER)
    cage, mesh, defs = _load("armadillo", max(cages))
    t = time.perf_counter()
    if hard:  # the model of bench_arap (its simplices cover the mesh's vertices too)
        from vbc.simplices import build_virtual_simplices

        vs = build_virtual_simplices(cage, mesh.V, seed=0)
        model = fit(cage, mesh.V, energy="wtv", preset="fast", steps=3000, seed=0, simplices=vs)
    else:
        model = fit(cage, mesh.V, energy="wtv", preset="fast", steps=3000, seed=0)
    fit_s = time.perf_counter() - t
    W_mvc, W_harm = MeanValueCoordinates(cage)(mesh.V), HarmonicCoordinates(cage)(mesh.V)
    rows = []
    for k in cages:
        Vd = defs[k - 1]
        row = [k, arap_energy(model, Vd, mesh.V, mesh.F, W=W_mvc), arap_energy(model, Vd, mesh.V, mesh.F, W=W_harm),
               arap_energy(model, Vd, mesh.V, mesh.F)]
        for name, kw in variants:
            m2, rep = finetune_arap(copy.deepcopy(model), mesh.V, mesh.F, Vd, **{**base, **kw}, seed=0)
            row.append(arap_energy(m2, Vd, mesh.V, mesh.F))
            if hard:
                row.append(rep.seconds)
            print(k, name, row[-1], f"{rep.seconds:.0f}s", flush=True)
        rows.append(row)
    if hard:
        notes = (f"ARAP energy (`vbc.metrics.arap_energy`, unit frame) of the armadillo surface deformed by "
                 f"`armadillo_cage_deformed_K.obj`, as in bench/bench_arap.md: one weighted-TV model (fast preset, "
                 f"3,000 steps, fit in {fit_s:.0f} s), fine-tuned once per variant from the default (3,600 steps, "
                 f"batch 1,024 vertices, rotations lr 0.1, network lr 3e-2, both x0.8 every 450 steps, rotations "
                 f"reset to their best fit every 25 steps) except as named; s = the fine-tuning's seconds. "
                 f"`python -m bench.finetune_sweep --hard`.")
        write_table("finetune_sweep_hard", "ARAP fine-tuning of the cage where the default is above MVC",
                    ["deformed cage", "MVC", "harmonic", "wtv VBC"]
                    + [c for v in variants for c in (f"tuned: {v[0]}", "s")], rows,
                    notes=notes, extra={"fit_s": fit_s, "variants": variants})
        return
    notes = (f"ARAP energy (`vbc.metrics.arap_energy`, unit frame) of the armadillo surface deformed by "
             f"`armadillo_cage_deformed_K.obj`. One weighted-TV model (fast preset, 3,000 steps, fit in "
             f"{fit_s:.0f} s), fine-tuned once per cage and variant: the paper's settings (1,200 steps, batch "
             f"1,024 vertices, rotations lr 0.1, network lr 1e-3, both x0.8 every 150 steps) except as named; "
             f"'refit 25' resets the rotations to their best fit every 25 steps; the 2400 / 3600-step runs decay "
             f"x0.8 every 300 / 450 steps. The last column is the default of `finetune_arap` / `vbc finetune` for fast-preset models; "
             f"paper-preset models keep the paper's settings.")
    write_table("finetune_sweep", "ARAP fine-tuning: network learning rate on the default field",
                ["deformed cage", "MVC", "harmonic", "wtv VBC"] + [f"tuned: {v[0]}" for v in VARIANTS], rows,
                notes=notes, extra={"fit_s": fit_s, "variants": VARIANTS})


if __name__ == "__main__":
    import sys

    main(hard="--hard" in sys.argv[1:])
