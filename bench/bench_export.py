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

For the VBC models it also counts, per vertex, the virtual simplices containing it and those its
mixture uses (weight > 1e-3): a vertex inside one simplex only has at most d + 1 = 4 coordinates.

Run: ``.venv/bin/python -m bench.bench_export`` (full: long, VBC fits of 3000 steps and one ARAP
fine-tuning per deformed cage) or ``--quick`` (horse only, every 4th mesh vertex, MVC + harmonic +
a 200-step TV fit: a smoke test, minutes). On a machine with spare cores the shapes can run side by
side: ``--shapes horse --part DIR`` and ``--shapes armadillo --part DIR`` in two processes, then
``--merge DIR`` writes the tables.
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
            parts.append(f"{key}: {s['best']}; the best VBC variant, {s['best_vbc']}, is {s['ratio']:.2f}x higher "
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


def _mixture_stats(model, X) -> dict:
    """Why a VBC vertex has many weights: per mesh vertex, the virtual simplices containing it, those
    its mixture gives more than THRESH, and the largest mixture weight (one simplex alone: at most
    d + 1 = 4 coordinates). Medians / shares over the vertices."""
    import torch

    from vbc.field.mixture import mixture_weights

    xn = torch.as_tensor(model.cage.norm.to_unit(X), dtype=torch.float64)
    n = len(X)
    with torch.no_grad():
        pairs = model.locator().pairs(xn)
        p, _ = mixture_weights(model._pair_logits(xn, pairs).double(), pairs.pt, n)
    pt, p = pairs.pt.numpy(), p.numpy()
    contain = np.bincount(pt, minlength=n)
    mixed = np.bincount(pt[p > THRESH], minlength=n)
    top = np.zeros(n)
    np.maximum.at(top, pt, p)
    return {"median_containing": float(np.median(contain)), "median_mixed": float(np.median(mixed)),
            "share_one_simplex": float((top > 1 - THRESH).mean()), "mean_top_p": float(top.mean())}


def run_shape(name: str, st: dict) -> dict:
    """Every method on one shape: rows, per-method results, the verdict, mixture stats, timings."""
    from vbc import registry
    from vbc.simplices import build_virtual_simplices
    from vbc.training import fit
    from vbc.training.arap import finetune_arap

    cage, mesh, defs = _load(name, SHAPES[name])
    X = mesh.V[::st["stride"]]
    res, errs, mix, timing = {}, {}, {}, {}
    for m in ("MVC", "harmonic", "LBC"):
        if m not in st["methods"]:
            continue
        t = time.perf_counter()
        W = registry.build_method(m.lower(), cage)(X)
        res[m], errs[m] = _measure(W, X, cage.V, defs)
        timing[f"{name} {m}"] = time.perf_counter() - t
        print(name, m, {k: v for k, v in res[m].items() if "per_pose" not in k}, flush=True)
    if any(m.startswith("VBC") for m in st["methods"]):
        vs = build_virtual_simplices(cage, mesh.V, seed=0)
        models = {}
        for m, energy in (("VBC TV", "tv"), ("VBC wTV", "wtv")):
            if m in st["methods"] or (m == "VBC wTV" and "VBC ARAP-tuned" in st["methods"]):
                t = time.perf_counter()
                models[m] = fit(cage, mesh.V, energy=energy, preset="fast", steps=st["fit_steps"], seed=0,
                                simplices=vs)
                res[m], errs[m] = _measure(models[m](X), X, cage.V, defs)
                timing[f"{name} {m}"] = time.perf_counter() - t
                mix[m] = _mixture_stats(models[m], X)
                print(name, m, {k: v for k, v in res[m].items() if "per_pose" not in k}, mix[m], flush=True)
        if "VBC ARAP-tuned" in st["methods"]:
            t = time.perf_counter()
            parts, mixes = [], []
            for Vd in defs:
                kw = {} if st["ft_steps"] is None else {"steps": st["ft_steps"]}
                m2, _ = finetune_arap(copy.deepcopy(models["VBC wTV"]), mesh.V, mesh.F, Vd, seed=0, **kw)
                parts.append(_measure(m2(X), X, cage.V, [Vd]))
                mixes.append(_mixture_stats(m2, X))
            res["VBC ARAP-tuned"], errs["VBC ARAP-tuned"] = _combine(parts)
            mix["VBC ARAP-tuned"] = {k: float(np.mean([x[k] for x in mixes])) for k in mixes[0]}
            timing[f"{name} VBC ARAP-tuned"] = time.perf_counter() - t
            print(name, "VBC ARAP-tuned", {k: v for k, v in res["VBC ARAP-tuned"].items() if "per_pose" not in k},
                  flush=True)
    rows = [[name, m, 100 * r["le4"], 100 * r["le8"], r["median_count"], r["max4"], r["mean4"], r["dropped4"],
             r["max8"], r["mean8"], r["dropped8"]] for m, r in res.items()]
    text, summary = _verdict(name, res, errs)
    if mix:
        text += (" VBC mixtures (median over vertices of the virtual simplices containing a vertex / mixed with "
                 f"weight > {THRESH:g}; share of vertices where one simplex has weight > 1 - {THRESH:g}): "
                 + "; ".join(f"{m} {x['median_containing']:.0f} / {x['median_mixed']:.0f}, "
                             f"{100 * x['share_one_simplex']:.1f}%" for m, x in mix.items()) + ".")
    results = {m: dict(r) for m, r in res.items()}
    results["best_mean4"] = summary["mean4"]["best"]
    return {"name": name, "rows": rows, "verdict": text, "summary": summary, "results": results, "mixture": mix,
            "timing": timing}


def write_results(parts: list[dict], st: dict, quick: bool = False) -> None:
    """bench/bench_export.md and .json from the per-shape parts (in SHAPES order)."""
    parts = sorted(parts, key=lambda p: list(SHAPES).index(p["name"]))
    shapes = [p["name"] for p in parts]
    rows = [r for p in parts for r in p["rows"]]
    extra = {"settings": {**st, "shapes": shapes}, "threshold": THRESH,
             "results": {p["name"]: p["results"] for p in parts}, "summary": {p["name"]: p["summary"] for p in parts},
             "mixture": {p["name"]: p["mixture"] for p in parts}}
    timing = {k: v for p in parts for k, v in p["timing"].items()}
    notes = [
        f"Weights counted above {THRESH:g}. Errors: `|(W_N - W)(V' - V)|` per mesh vertex (the capped skinned "
        "mesh against the method's own cage deformation), relative to the mesh's bounding-box diagonal; max over "
        "vertices and deformed cages, mean over both. 'dropped N': mean over vertices of the weight mass the cap "
        "drops (sum of |w| not kept). Deformed cages: " + ", ".join(f"{s} {SHAPES[s]}" for s in shapes) + ".",
        f"Settings: {extra['settings']}. VBC: `fit(..., preset='fast', steps={st['fit_steps']})`; ARAP-tuned: "
        "`finetune_arap` from the wTV model, once per deformed cage, each tuned model measured on its own cage "
        "(shares averaged over the tuned models).",
        ("QUICK RUN (smoke test: horse only, every 4th mesh vertex, a 200-step TV fit): not the figures of "
         "the issue." if quick else ""),
        "Lowest capped error (mean / max over vertices and cages, at N = 4 and 8 influences); where it is not "
        "a VBC variant: the best VBC variant's ratio to it, the dropped weight of both, and the share of "
        "(vertex, deformed cage) pairs where the VBC variant's error is the lower one:",
        "\n\n".join(p["verdict"] for p in parts),
        "Timings (s, wall, on a shared machine): " + ", ".join(f"{k} {v:.0f}" for k, v in timing.items()),
    ]
    write_table("bench_export", "Influence caps for skinned export (vbc export --max-influences)",
                ["shape", "method", "% <= 4 weights", "% <= 8 weights", "median weights", "max err 4",
                 "mean err 4", "dropped 4", "max err 8", "mean err 8", "dropped 8"], rows,
                notes="\n\n".join(n for n in notes if n), extra=extra)


def main(quick: bool = False, shapes: list[str] | None = None, part_dir=None) -> None:
    """Run every shape (or ``shapes``) and write the tables; with ``part_dir``, write each shape's
    part to ``part_dir/<shape>.json`` instead (run shapes in separate processes, then ``--merge``)."""
    import json
    from pathlib import Path

    st = _settings(quick)
    todo = shapes or st["shapes"]
    parts = []
    for name in todo:
        parts.append(run_shape(name, st))
        if part_dir is not None:
            Path(part_dir).mkdir(parents=True, exist_ok=True)
            (Path(part_dir) / f"{name}.json").write_text(json.dumps({"settings": st, **parts[-1]}, default=float))
    if part_dir is None:
        write_results(parts, st, quick)


def merge(part_dir) -> None:
    """Write the tables from the parts in ``part_dir`` (same settings)."""
    import json
    from pathlib import Path

    parts = [json.loads(p.read_text()) for p in sorted(Path(part_dir).glob("*.json"))]
    if not parts:
        raise SystemExit(f"no parts in {part_dir}")
    st = parts[0].pop("settings")
    for p in parts[1:]:
        if p.pop("settings") != st:
            raise SystemExit("the parts were run with different settings")
    write_results(parts, st)


if __name__ == "__main__":
    import argparse

    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--quick", action="store_true", help="smoke test (horse, every 4th vertex, 200-step fit)")
    ap.add_argument("--shapes", default=None, help="comma-separated subset of " + ",".join(SHAPES))
    ap.add_argument("--part", default=None, metavar="DIR", help="write DIR/<shape>.json instead of the tables")
    ap.add_argument("--merge", default=None, metavar="DIR", help="write the tables from the parts in DIR")
    ap.add_argument("--ft-steps", type=int, default=None, metavar="N",
                    help="ARAP fine-tuning steps per deformed cage (default: the preset's)")
    a = ap.parse_args()
    if a.ft_steps is not None:
        _base = _settings
        _settings = lambda quick: {**_base(quick), "ft_steps": a.ft_steps}  # noqa: E731
    if a.merge:
        merge(a.merge)
    else:
        main(quick=a.quick, shapes=a.shapes.split(",") if a.shapes else None, part_dir=a.part)
