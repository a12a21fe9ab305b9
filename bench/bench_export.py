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


def _measure(W, X, cage_V, defs) -> tuple[dict, dict]:
    """Shares of vertices with <= 4 / 8 weights above THRESH, the capped errors over ``defs`` and the
    weight mass each cap drops; second value: the per-vertex errors {n: (n_poses, n_points)}."""
    from vbc.applications.export import cap_influences, capped_error, influence_counts

    cnt = influence_counts(W, THRESH)
    out = {"le4": float((cnt <= 4).mean()), "le8": float((cnt <= 8).mean()), "median_count": float(np.median(cnt))}
    errs = {}
    for n in (4, 8):
        e = capped_error(W, cap_influences(W, n), X, cage_V, defs, per_vertex=True)
        out[f"max{n}"], out[f"mean{n}"] = e["max"], e["mean"]
        out[f"dropped{n}"] = e["dropped_weight"]["mean"]
        out[f"per_pose{n}"] = e["per_pose"]
        errs[n] = e["vertex"]
    return out, errs


def _combine(parts: list[tuple[dict, dict]]) -> tuple[dict, dict]:
    """ARAP-tuned: one model per deformed cage; shares and dropped mass averaged, errors max / mean
    over cages, per-vertex errors stacked in cage order."""
    ps = [p for p, _ in parts]
    out = {k: float(np.mean([p[k] for p in ps])) for k in ("le4", "le8", "median_count", "dropped4", "dropped8")}
    for n in (4, 8):
        out[f"max{n}"] = max(p[f"max{n}"] for p in ps)
        out[f"mean{n}"] = float(np.mean([p[f"mean{n}"] for p in ps]))
        out[f"per_pose{n}"] = [p[f"per_pose{n}"][0] for p in ps]
    return out, {n: np.concatenate([e[n] for _, e in parts]) for n in (4, 8)}


def _verdict(name: str, res: dict, errs: dict) -> tuple[str, dict]:
    """Which method has the lowest capped error (mean and max, N = 4 and 8) and, where it is not a VBC
    variant, how far the best VBC variant is from it, the weight mass the caps drop, and the share of
    (vertex, cage) pairs where that VBC variant's capped error is the lower one."""
    vbc = [m for m in res if m.startswith("VBC")]
    summary, parts = {}, []
    for n in (4, 8):
        for stat in ("mean", "max"):
            key = f"{stat}{n}"
            best = min(res, key=lambda m: res[m][key])
            bv = min(vbc, key=lambda m: res[m][key]) if vbc else None
            s = {"best": best, "best_value": res[best][key]}
            if bv is not None:
                s.update(best_vbc=bv, best_vbc_value=res[bv][key], ratio=res[bv][key] / res[best][key])
                if not best.startswith("VBC"):
                    s["vbc_lower_share"] = float((errs[bv][n] < errs[best][n]).mean())
            summary[key] = s
    for key, s in summary.items():
        if "best_vbc" not in s:
            parts.append(f"{key}: {s['best']}")
        elif s["best"].startswith("VBC"):
            nxt = min((m for m in res if not m.startswith("VBC")), key=lambda m: res[m][key], default=None)
            r = f" ({res[nxt][key] / s['best_value']:.2f}x lower than {nxt})" if nxt else ""
            parts.append(f"{key}: {s['best']}{r}")
        else:
            n = int(key[-1])
            parts.append(f"{key}: {s['best']}; best VBC {s['best_vbc']} is {s['ratio']:.2f}x higher "
                         f"(dropped weight {res[s['best_vbc']][f'dropped{n}']:.3g} vs "
                         f"{res[s['best']][f'dropped{n}']:.3g}; lower at {100 * s['vbc_lower_share']:.0f}% of "
                         "vertex-cage pairs)")
    methods = list(res)
    corr = {}
    for n in (4, 8):
        a = np.array([res[m][f"mean{n}"] for m in methods])
        b = np.array([res[m][f"dropped{n}"] for m in methods])
        corr[n] = float(np.corrcoef(a, b)[0, 1]) if len(methods) > 2 else float("nan")
    parts.append("correlation across methods of mean error and mean dropped weight: "
                 + ", ".join(f"N={n} {c:.2f}" for n, c in corr.items()))
    summary["corr_error_dropped"] = corr
    return f"**{name}**: " + "; ".join(parts) + ".", summary


def main(quick: bool = False) -> None:
    from vbc import registry
    from vbc.simplices import build_virtual_simplices
    from vbc.training import fit
    from vbc.training.arap import finetune_arap

    st = _settings(quick)
    rows, extra, timing = [], {"settings": st, "threshold": THRESH, "results": {}, "summary": {}}, {}
    verdicts = []
    for name in st["shapes"]:
        cage, mesh, defs = _load(name, SHAPES[name])
        X = mesh.V[::st["stride"]]
        res, errs = {}, {}
        for m in ("MVC", "harmonic", "LBC"):
            if m not in st["methods"]:
                continue
            t = time.perf_counter()
            W = registry.build_method(m.lower(), cage)(X)
            res[m], errs[m] = _measure(W, X, cage.V, defs)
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
                    res[m], errs[m] = _measure(models[m](X), X, cage.V, defs)
                    timing[f"{name} {m}"] = time.perf_counter() - t
                    print(name, m, {k: v for k, v in res[m].items() if "per_pose" not in k}, flush=True)
            if "VBC ARAP-tuned" in st["methods"]:
                t = time.perf_counter()
                parts = []
                for Vd in defs:
                    kw = {} if st["ft_steps"] is None else {"steps": st["ft_steps"]}
                    m2, _ = finetune_arap(copy.deepcopy(models["VBC wTV"]), mesh.V, mesh.F, Vd, seed=0, **kw)
                    parts.append(_measure(m2(X), X, cage.V, [Vd]))
                res["VBC ARAP-tuned"], errs["VBC ARAP-tuned"] = _combine(parts)
                timing[f"{name} VBC ARAP-tuned"] = time.perf_counter() - t
                print(name, "VBC ARAP-tuned", {k: v for k, v in res["VBC ARAP-tuned"].items() if "per_pose" not in k},
                      flush=True)
        for m, r in res.items():
            rows.append([name, m, 100 * r["le4"], 100 * r["le8"], r["median_count"], r["max4"], r["mean4"],
                         r["dropped4"], r["max8"], r["mean8"], r["dropped8"]])
        text, summary = _verdict(name, res, errs)
        verdicts.append(text)
        extra["results"][name] = {m: {k: v for k, v in r.items()} for m, r in res.items()}
        extra["results"][name]["best_mean4"] = summary["mean4"]["best"]
        extra["summary"][name] = summary
    notes = [
        f"Weights counted above {THRESH:g}. Errors: `|(W_N - W)(V' - V)|` per mesh vertex (the capped skinned "
        "mesh against the method's own cage deformation), relative to the mesh's bounding-box diagonal; max over "
        "vertices and deformed cages, mean over both. Deformed cages: "
        + ", ".join(f"{s} {SHAPES[s]}" for s in st["shapes"]) + ".",
        f"Settings: {st}. VBC: `fit(..., preset='fast', steps={st['fit_steps']})`; ARAP-tuned: `finetune_arap` "
        "from the wTV model, once per deformed cage (shares averaged over the tuned models).",
        ("QUICK RUN (smoke test: horse only, every 4th mesh vertex, a 200-step TV fit): not the figures of "
         "the issue." if quick else ""),
        "Lowest capped error (mean / max over vertices and cages, at N = 4 and 8 influences); where it is not "
        "a VBC variant: the best VBC variant's ratio to it, the mean weight mass the cap drops per vertex "
        "(sum of |w| not kept), and the share of (vertex, deformed cage) pairs where the VBC variant's error is "
        "the lower one:",
        "\n\n".join(verdicts),
        "Timings (s): " + ", ".join(f"{k} {v:.0f}" for k, v in timing.items()),
    ]
    write_table("bench_export", "Influence caps for skinned export (vbc export --max-influences)",
                ["shape", "method", "% <= 4 weights", "% <= 8 weights", "median weights", "max err 4",
                 "mean err 4", "dropped 4", "max err 8", "mean err 8", "dropped 8"], rows,
                notes="\n\n".join(n for n in notes if n), extra=extra)


if __name__ == "__main__":
    import sys

    main(quick="--quick" in sys.argv)
