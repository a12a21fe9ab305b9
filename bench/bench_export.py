"""Which coordinates survive an influence cap: skinned export with ``--max-influences 4`` and 8.

Engines and three.js skin with 4 (some 8) joints per vertex. For every method and shape this
measures, on the mesh vertices:

* the share of vertices with at most 4 / 8 weights above 1e-3 (``influence_counts``);
* the deformation error of the capped skin (``vbc export --max-influences N``: the N largest
  weights kept and renormalized, :func:`vbc.applications.export.cap_influences`) on every shipped
  deformed cage: ``|(W_N - W)(V' - V)|`` per vertex (what the skinned file shows minus the
  method's own cage deformation, :func:`~vbc.applications.export.capped_error`), max and mean,
  relative to the mesh's bounding-box diagonal.

Methods: MVC, harmonic, LBC, VBC (TV, weighted TV, and weighted TV fine-tuned with ARAP for each
deformed cage, each tuned model measured on its own cage), on the horse and the armadillo.

Run: ``.venv/bin/python -m bench.bench_export`` (full: long, VBC fits of 3000 steps and one ARAP
fine-tuning per deformed cage) or ``--quick`` (horse only, every 4th mesh vertex, MVC + harmonic +
a 200-step TV fit: a smoke test, minutes).
"""
from __future__ import annotations

import copy
import time

import numpy as np

from .common import DATA, write_table

SHAPES = {"horse": 4, "armadillo": 10}
THRESH = 1e-3


def _settings(quick: bool) -> dict:
    if quick:
        return {"shapes": ["horse"], "stride": 4, "methods": ["MVC", "harmonic", "VBC TV"], "fit_steps": 200,
                "ft_steps": None}
    return {"shapes": list(SHAPES), "stride": 1,
            "methods": ["MVC", "harmonic", "LBC", "VBC TV", "VBC wTV", "VBC ARAP-tuned"], "fit_steps": 3000,
            "ft_steps": None}  # None: the preset's fine-tuning settings


def _load(name, n_def):
    from vbc.applications import read_deformed_cage
    from vbc.geometry import read_cage, read_mesh

    cage = read_cage(DATA / f"3d/{name}_cage.obj")
    mesh = read_mesh(DATA / f"3d/{name}_mesh.obj")
    defs = [read_deformed_cage(DATA / f"3d/{name}_cage_deformed_{k}.obj", cage) for k in range(1, n_def + 1)]
    return cage, mesh, defs


def _measure(W, X, cage_V, defs) -> dict:
    """Shares of vertices with <= 4 / 8 weights above THRESH and the capped errors over ``defs``."""
    from vbc.applications.export import cap_influences, capped_error, influence_counts

    cnt = influence_counts(W, THRESH)
    out = {"le4": float((cnt <= 4).mean()), "le8": float((cnt <= 8).mean()), "median_count": float(np.median(cnt))}
    for n in (4, 8):
        e = capped_error(W, cap_influences(W, n), X, cage_V, defs)
        out[f"max{n}"], out[f"mean{n}"] = e["max"], e["mean"]
        out[f"per_pose{n}"] = e["per_pose"]
    return out


def _combine(parts: list[dict]) -> dict:
    """ARAP-tuned: one model per deformed cage; shares averaged, errors max / mean over cages."""
    out = {k: float(np.mean([p[k] for p in parts])) for k in ("le4", "le8", "median_count")}
    for n in (4, 8):
        out[f"max{n}"] = max(p[f"max{n}"] for p in parts)
        out[f"mean{n}"] = float(np.mean([p[f"mean{n}"] for p in parts]))
    return out


def main(quick: bool = False) -> None:
    from vbc import registry
    from vbc.simplices import build_virtual_simplices
    from vbc.training import fit
    from vbc.training.arap import finetune_arap

    st = _settings(quick)
    rows, extra, timing = [], {"settings": st, "threshold": THRESH, "results": {}}, {}
    for name in st["shapes"]:
        cage, mesh, defs = _load(name, SHAPES[name])
        X = mesh.V[::st["stride"]]
        res = {}
        for m in ("MVC", "harmonic", "LBC"):
            if m not in st["methods"]:
                continue
            t = time.perf_counter()
            W = registry.build_method(m.lower(), cage)(X)
            res[m] = _measure(W, X, cage.V, defs)
            timing[f"{name} {m}"] = time.perf_counter() - t
            print(name, m, {k: v for k, v in res[m].items() if "per_pose" not in k}, flush=True)
        vbc = [m for m in st["methods"] if m.startswith("VBC")]
        if vbc:
            vs = build_virtual_simplices(cage, mesh.V, seed=0)
            models = {}
            for m, energy in (("VBC TV", "tv"), ("VBC wTV", "wtv")):
                if m in st["methods"] or (m == "VBC wTV" and "VBC ARAP-tuned" in st["methods"]):
                    t = time.perf_counter()
                    models[m] = fit(cage, mesh.V, energy=energy, preset="fast", steps=st["fit_steps"], seed=0,
                                    simplices=vs)
                    res[m] = _measure(models[m](X), X, cage.V, defs)
                    timing[f"{name} {m}"] = time.perf_counter() - t
                    print(name, m, {k: v for k, v in res[m].items() if "per_pose" not in k}, flush=True)
            if "VBC ARAP-tuned" in st["methods"]:
                t = time.perf_counter()
                parts = []
                for Vd in defs:
                    kw = {} if st["ft_steps"] is None else {"steps": st["ft_steps"]}
                    m2, _ = finetune_arap(copy.deepcopy(models["VBC wTV"]), mesh.V, mesh.F, Vd, seed=0, **kw)
                    parts.append(_measure(m2(X), X, cage.V, [Vd]))
                res["VBC ARAP-tuned"] = _combine(parts)
                timing[f"{name} VBC ARAP-tuned"] = time.perf_counter() - t
        for m, r in res.items():
            rows.append([name, m, 100 * r["le4"], 100 * r["le8"], r["median_count"], r["max4"], r["mean4"],
                         r["max8"], r["mean8"]])
        best4 = min(res, key=lambda m: res[m]["mean4"])
        extra["results"][name] = {m: {k: v for k, v in r.items()} for m, r in res.items()}
        extra["results"][name]["best_mean4"] = best4
    notes = [
        f"Weights counted above {THRESH:g}. Errors: `|(W_N - W)(V' - V)|` per mesh vertex (the capped skinned "
        "mesh against the method's own cage deformation), relative to the mesh's bounding-box diagonal; max over "
        "vertices and deformed cages, mean over both. Deformed cages: "
        + ", ".join(f"{s} {SHAPES[s]}" for s in st["shapes"]) + ".",
        f"Settings: {st}. VBC: `fit(..., preset='fast', steps={st['fit_steps']})`; ARAP-tuned: `finetune_arap` "
        "from the wTV model, once per deformed cage (shares averaged over the tuned models).",
        ("QUICK RUN (smoke test: horse only, every 4th mesh vertex, a 200-step TV fit): not the figures of "
         "the issue." if quick else ""),
        "Best mean error at 4 influences: " + ", ".join(f"{s}: {extra['results'][s]['best_mean4']}"
                                                         for s in st["shapes"]) + ".",
        "Timings (s): " + ", ".join(f"{k} {v:.0f}" for k, v in timing.items()),
    ]
    write_table("bench_export", "Influence caps for skinned export (vbc export --max-influences)",
                ["shape", "method", "% <= 4 weights", "% <= 8 weights", "median weights", "max err 4",
                 "mean err 4", "max err 8", "mean err 8"], rows,
                notes="\n\n".join(n for n in notes if n), extra=extra)


if __name__ == "__main__":
    import sys

    main(quick="--quick" in sys.argv)
