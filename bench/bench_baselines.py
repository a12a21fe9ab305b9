"""Classical coordinates (MVC, harmonic, LBC; VBC when ``vbc.fit`` exists) on woody, gecko, horse.

For each cage and method: the metrics of :mod:`vbc.metrics` on one fine reference mesh of the cage
interior, and the time to compute coordinates for the interior mesh's vertices (set-up + evaluation;
gecko has no interior mesh, so its reference-mesh vertices are used).
Run: ``.venv/bin/python -m bench.bench_baselines [--quick]``.
"""
from __future__ import annotations

import argparse
import time

import numpy as np

from .common import BENCH, DATA, write_table

CASES = [  # name, cage, interior mesh, deformed cage (ARAP)
    ("woody", "2d/woody_cage.txt", "2d/woody_mesh.obj", None),
    ("gecko", "2d/gecko_cage.txt", None, None),
    ("horse", "3d/horse_cage.obj", "3d/horse_mesh.obj", "3d/horse_cage_deformed_1.obj"),
]


def classical_peers(cage, quick: bool = False, share_mesh: bool = True) -> dict:
    """{'harmonic': make, 'lbc': make}: constructors of the classical peers with this benchmark's
    settings (mesh h = 0.02 2D / 0.05 3D, LBC at most 3,000 ADMM iterations; quick: coarser, 300).
    With ``share_mesh`` LBC reuses the mesh harmonic built (its set-up then excludes meshing; call
    harmonic first), else each meshes the cage itself (set-up = meshing + solve)."""
    from vbc.baselines import HarmonicCoordinates, LocalBarycentricCoordinates, interior_mesh

    h = (0.04 if quick else 0.02) if cage.dim == 2 else (0.08 if quick else 0.05)
    it = 300 if quick else 3000
    shared = {}

    def harm():
        shared["mesh"] = interior_mesh(cage, h)
        return HarmonicCoordinates(cage, mesh=shared["mesh"])

    def lbc():
        mesh = shared.get("mesh") if share_mesh else None
        return LocalBarycentricCoordinates(cage, mesh=mesh if mesh is not None else interior_mesh(cage, h),
                                           max_iter=it)

    return {"harmonic": harm, "lbc": lbc}


def _methods(cage, mesh_v, quick: bool, with_vbc: bool, vbc_steps: int | None = None):
    import vbc
    from vbc.baselines import MeanValueCoordinates

    yield "mvc", lambda: MeanValueCoordinates(cage)
    yield from classical_peers(cage, quick).items()
    if with_vbc:
        from vbc.field.model import VBCModel
        from vbc.simplices import build_virtual_simplices
        from vbc.training import get_preset

        # the field before training (same simplices, architecture and seed as the fits): the
        # energies that training must lower well below (issue: the paper's Fig. 7)
        yield "vbc-random", lambda: VBCModel(build_virtual_simplices(cage, mesh_v, seed=0),
                                             get_preset("fast").field, seed=0)
        for energy in ("tv", "wtv", "dirichlet"):
            yield f"vbc-{energy}", (lambda e=energy: vbc.fit(cage, mesh_vertices=mesh_v, energy=e,
                                                             preset="fast", seed=0, device="cpu",
                                                             steps=vbc_steps, quiet=True))


def main(quick: bool = False, with_vbc: bool | None = None, vbc_steps: int | None = None,
         cases: list[str] | None = None, update: bool = False) -> None:
    """Run the benchmark; VBC rows when ``vbc.fit`` exists (``with_vbc=None``: not in quick runs)."""
    import vbc
    from vbc.metrics import evaluate_metrics, reference_mesh, sampled_energies
    from vbc.viz.plot import plot_coords

    if with_vbc is None:
        with_vbc = hasattr(vbc, "fit") and not quick
    with_vbc = bool(with_vbc) and hasattr(vbc, "fit")

    header = ["cage", "method", "min W", "max |sum W-1|", "max |WV-x|", "Lagrange err", "Dirichlet",
              "TV", "wTV", "sampled Dirichlet", "sampled TV", "locality", "ARAP", "ratio", "query pts",
              "setup s", "query s"]
    rows, extra = [], {}
    for name, cage_f, mesh_f, def_f in CASES:
        if cases and name not in cases:
            continue
        if not (DATA / cage_f).exists():
            print(f"(skipping {name}: {DATA / cage_f} missing)")
            continue
        cage = vbc.read_cage(DATA / cage_f)
        ref = reference_mesh(cage, h=(0.02 if quick else 0.01) if cage.dim == 2 else (0.05 if quick else 0.03))
        surf = None
        if mesh_f and (DATA / mesh_f).exists():
            m = vbc.read_mesh(DATA / mesh_f)
            surf = (m.V[:, : cage.dim], m.F)
        deformed = vbc.read_cage(DATA / def_f).V if def_f and surf is not None else None
        Q = surf[0] if surf is not None else ref.V
        res, made = {}, {}
        for meth, make in _methods(cage, surf[0] if surf is not None else None, quick, with_vbc,
                                   vbc_steps):
            t0 = time.perf_counter()
            co = make()
            t_setup = time.perf_counter() - t0
            t0 = time.perf_counter()
            co(Q)
            t_query = time.perf_counter() - t0
            r = evaluate_metrics(co, ref, deformed, surf)
            r.update(sampled_energies(co))
            r.update(setup_seconds=t_setup, query_seconds=t_query, query_points=len(Q))
            if meth == "lbc":
                r.update(lbc_iterations=co.info.iterations, lbc_converged=co.info.converged)
            res[meth] = r
            if meth.startswith("vbc"):
                co.name = meth  # the figure's column label
            made[meth] = co
        for meth, r in res.items():  # the ratios: VBC-Dirichlet / harmonic, VBC-TV / LBC
            if meth == "vbc-dirichlet" and "harmonic" in res:
                r["ratio"] = (f"Dir/harm {r['dirichlet'] / res['harmonic']['dirichlet']:.3f} "
                              f"(sampled {r['sampled_dirichlet'] / res['harmonic']['sampled_dirichlet']:.3f})")
            if meth == "vbc-tv" and "lbc" in res:
                r["ratio"] = (f"TV/LBC {r['tv'] / res['lbc']['tv']:.3f} "
                              f"(sampled {r['sampled_tv'] / res['lbc']['sampled_tv']:.3f})")
            if meth == "vbc-wtv" and "lbc" in res:
                r["ratio"] = f"wTV/LBC {r['wtv'] / res['lbc']['wtv']:.3f}"
            rows.append([name, meth, r["min_W"], r["sum_err"], r["repro_err"], r["lagrange_err"],
                         r["dirichlet"], r["tv"], r["wtv"], r["sampled_dirichlet"], r["sampled_tv"], r["locality"],
                         r.get("arap", "-"), r.get("ratio", "-"), r["query_points"], r["setup_seconds"],
                         r["query_seconds"]])
        if made:  # the coordinate functions of a few cage vertices, every method (Fig. 7, 16)
            fig_mesh = vbc.read_mesh(DATA / mesh_f) if mesh_f and cage.dim == 3 else None
            verts = list(np.linspace(0, cage.n_vertices - 1, 3, dtype=int)[[0, 1]]) + [cage.n_vertices // 3]
            plot_coords(list(made.values()), sorted(set(int(v) for v in verts)),
                        BENCH / f"coords_{name}{'_quick' if quick else ''}.png", mesh=fig_mesh)
        extra[name] = {"reference_mesh": {"vertices": ref.n_vertices, "simplices": int(len(ref.T)),
                                          "backend": ref.backend, "conforming": ref.conforming},
                       "methods": res}
    notes = ("Metrics on one reference mesh per cage (unit frame: bounding box side 1; h = 0.01 2D / "
             "0.03 3D), P1 interpolant of each method's values at its vertices; wTV = weighted TV (eq. 15). "
             "'sampled' = the mesh-free ruler vbc.metrics.sampled_energies (200k interior points, central "
             "difference along one random direction, h = 2.5e-3): unbiased for TV of jumps, which the P1 "
             "interpolant over-counts (VBC is discontinuous across simplex boundaries); a jump's Dirichlet "
             "energy depends on h in any ruler. vbc-random = the default VBC field before training (same "
             "simplices, architecture, seed): what training must lower. Ratio column: the issue's "
             "VBC-Dirichlet / harmonic and VBC-TV / LBC (goal <= 1.15), on the P1 ruler and (sampled). "
             "Query = coordinates for the interior mesh's vertices (woody_mesh, horse_mesh; gecko: "
             "reference vertices); setup = meshing + solve (harmonic), + ADMM (LBC, on harmonic's mesh, so "
             "its setup excludes meshing), the fit (VBC: default preset 'fast', seed 0, CPU). Harmonic/LBC "
             "mesh h = 0.02 2D / 0.05 3D. ARAP: uniform-weight surface ARAP of horse_mesh under "
             "horse_cage_deformed_1. Figures: bench/coords_<cage>.png." +
             (" QUICK run (coarser meshes, LBC capped at 300 iterations)." if quick else ""))
    table = "bench_baselines_quick" if quick else "bench_baselines"
    if update and (BENCH / f"{table}.json").exists():  # keep the other cages' rows of the last run
        import json

        old = json.loads((BENCH / f"{table}.json").read_text())
        done = {r[0] for r in rows}
        kept = [r for r in old["rows"] if r[0] not in done]
        order = [c[0] for c in CASES]
        rows = sorted(kept + rows, key=lambda r: order.index(r[0]) if r[0] in order else len(order))
        extra = {**{k: v for k, v in old.items() if k not in ("title", "machine", "header", "rows")}, **extra}
        notes += f" Rows of {', '.join(sorted(done))} from a later run (--update) than the others."
    write_table(table, "Classical coordinates: metrics and timings", header, rows, notes, extra)


if __name__ == "__main__":
    ap = argparse.ArgumentParser()
    ap.add_argument("--quick", action="store_true")
    ap.add_argument("--no-vbc", action="store_true", help="classical methods only")
    ap.add_argument("--vbc", action="store_true", help="VBC rows even with --quick")
    ap.add_argument("--vbc-steps", type=int, help="override the preset's steps (a quick check)")
    ap.add_argument("--cases", nargs="*", help="only these cages (woody gecko horse)")
    ap.add_argument("--update", action="store_true",
                    help="with --cases: replace only those cages' rows in the existing table")
    a = ap.parse_args()
    main(quick=a.quick, with_vbc=False if a.no_vbc else (True if a.vbc else None), vbc_steps=a.vbc_steps,
         cases=a.cases, update=a.update)
