"""Time to quality: the energy on the ruler against wall time, VBC against its classical peers.

For woody, gecko (2D), the horse and the armadillo (3D), in one run:

- the classical peers, with the settings of bench/bench_baselines.py (its ``classical_peers``):
  harmonic coordinates (the Dirichlet minimizer) and LBC (the TV minimizer), set-up time
  (meshing + solve) and their energies on the ruler;
- VBC fits of TV and Dirichlet with the previous default (fixed 2,000 / 3,000 steps at lr 1e-3 /
  5e-4), the levers one at a time, and the current default preset (plateau stop), each with its
  wall time (simplices + fit) and the ruler's energies of the kept model, plus the ruler at a few
  intermediate steps of the two defaults (the curves of the PNG; ruler time not counted).

The ruler is the one of bench_baselines: :func:`vbc.metrics.sampled_energies` (200k interior
points, one random central difference each, h = 2.5e-3).
Run: ``.venv/bin/python -m bench.bench_convergence [--cases woody horse] [--quick]``.
"""
from __future__ import annotations

import argparse
import copy
import json
import tempfile
import time
from pathlib import Path
from dataclasses import replace

import numpy as np

from .bench_baselines import classical_peers
from .common import BENCH, DATA, machine, write_table

CASES = [  # name, cage, interior mesh (the simplices cover its vertices, as bench_baselines)
    ("woody", "2d/woody_cage.txt", "2d/woody_mesh.obj"),
    ("gecko", "2d/gecko_cage.txt", None),
    ("horse", "3d/horse_cage.obj", "3d/horse_mesh.obj"),
    ("armadillo", "3d/armadillo_cage.obj", "3d/armadillo_mesh.obj"),
]


def selected_cases(cases: list[str] | None = None):
    """The (name, cage file, mesh file) of CASES named in ``cases`` (all when None or empty) whose
    cage file is in the shared data."""
    return [c for c in CASES if (not cases or c[0] in cases) and (DATA / c[1]).exists()]


PEER = {"tv": "lbc", "dirichlet": "harmonic"}
RULER = {"tv": "sampled_tv", "dirichlet": "sampled_dirichlet"}
GOAL = 1.02
QUICK_RULE = dict(steps=40, min_steps=20, plateau_window=10, eval_every=10)
"""The stop rule of ``--quick`` fits (checks the script)."""
PARTS = Path(tempfile.gettempdir()) / "vbc_bench_convergence"
"""Each cage's results as it finishes (``--from-parts`` rebuilds the table from them)."""


def previous_default(tc, dim: int):
    """The fit settings of the default preset before this benchmark: fixed 2,000 (2D) / 3,000
    (3D) Adam steps at lr 1e-3 / 5e-4, constant rate, no warm start."""
    return replace(tc, steps=2000 if dim == 2 else 3000, lr=1e-3 if dim == 2 else 5e-4, schedule="step",
                   warmup=0, stop="fixed", warm_start="none", lr_decay=1.0)


def levers(tc, dim: int) -> list[tuple[str, object]]:
    """(label, TrainConfig) of each lever added one at a time to the previous default, all at
    one short budget (400 steps 2D, 500 3D) so that they can be compared side by side."""
    old = previous_default(tc, dim)
    n = 400 if dim == 2 else 500
    hi = tc.lr
    cos = dict(schedule="cosine", warmup=tc.warmup, lr_final=tc.lr_final)
    return [
        (f"previous default (lr {old.lr:g})", replace(old, steps=n)),
        (f"+ lr x{hi / old.lr:g} (constant)", replace(old, steps=n, lr=hi)),
        (f"+ lr x{hi / old.lr:g}, {tc.warmup} warm-up + cosine", replace(old, steps=n, lr=hi, **cos)),
        (f"+ lr x{hi / old.lr:g}, cosine, harmonic warm start ({tc.warm_steps} regression steps)",
         replace(old, steps=n, lr=hi, warm_start="harmonic", warm_steps=tc.warm_steps, **cos)),
    ]


def timed_peers(cage, quick: bool, n_ruler: int, label: str | None = None, keep: dict | None = None) -> dict:
    """{method: {'seconds': set-up time, **ruler energies}} of the classical peers of ``cage``
    (bench_baselines' classical_peers, each on its own mesh); ``keep`` receives {method: coordinates}."""
    from vbc.metrics import sampled_energies

    peers = {}
    for meth, make in classical_peers(cage, quick, share_mesh=False).items():
        t0 = time.perf_counter()
        co = make()
        sec = time.perf_counter() - t0
        if keep is not None:
            keep[meth] = co
        peers[meth] = {"seconds": sec, **sampled_energies(co, n=n_ruler)}
        if label:
            print(f"{label} {meth}: {sec:.1f} s {peers[meth]}", flush=True)
    return peers


def run_cage(name: str, quick: bool = False, with_levers: bool = True) -> dict:
    """Everything measured on one cage, in this process, one after the other."""

    import vbc
    from vbc.field.model import VBCModel
    from vbc.metrics import sampled_energies
    from vbc.simplices import build_virtual_simplices
    from vbc.training import get_preset
    from vbc.training.fit import train

    ps = get_preset("fast")
    n_ruler = 5_000 if quick else 200_000

    def ruler(co) -> dict:
        return sampled_energies(co, n=n_ruler)

    lever_rows = []
    for cname, cage_f, mesh_f in CASES:
        if cname != name:
            continue
        print(f"{name}: start", flush=True)
        cage = vbc.read_cage(DATA / cage_f)
        mesh_v = vbc.read_mesh(DATA / mesh_f).V[:, : cage.dim] if mesh_f and (DATA / mesh_f).exists() else None
        peers = timed_peers(cage, quick, n_ruler, label=name)
        t_lbc = peers["lbc"]["seconds"]
        t0 = time.perf_counter()
        vs = build_virtual_simplices(cage, mesh_v, seed=0)
        t_simplices = time.perf_counter() - t0
        tc_new = ps.train(cage.dim)
        if quick:
            tc_new = replace(tc_new, warm_steps=5, **QUICK_RULE)
        tc_old = previous_default(ps.train(cage.dim), cage.dim)
        if quick:
            tc_old = replace(tc_old, steps=40)
        res = {"peers": peers, "simplices_seconds": t_simplices, "lbc_seconds": t_lbc, "vbc": {}, "levers": {},
               "lever_rows": lever_rows}
        part = PARTS / f"{name}{'_quick' if quick else ''}.json"
        part.parent.mkdir(parents=True, exist_ok=True)

        def save():  # after every fit: a run cut short still leaves what it measured
            part.write_text(json.dumps(res, default=float))

        def run_fit(energy, tc, curve_steps=(), vs=vs, t_simplices=t_simplices):
            """Fit from the same initial field; the ruler at ``curve_steps`` (not timed) and of the kept model."""
            model = VBCModel(vs, ps.field, seed=0)
            snaps, clock = [], {"t0": time.perf_counter(), "pause": 0.0}

            def cb(step, loss):
                if step in curve_steps:
                    t = time.perf_counter()
                    snaps.append((step, t - clock["t0"] - clock["pause"],
                                  copy.deepcopy({k: v.detach().clone() for k, v in model.state_dict().items()})))
                    clock["pause"] += time.perf_counter() - t

            rep = train(model, energy, tc, seed=0, callback=cb)
            fit_seconds = time.perf_counter() - clock["t0"] - clock["pause"]  # the curve's clock
            model.eval()
            curve = []
            if curve_steps:
                probe = VBCModel(vs, ps.field, seed=0)
                probe.eval()
                curve.append((0, 0.0, ruler(probe)[RULER[energy]]))
                for step, sec, state in snaps:
                    probe.load_state_dict(state)
                    curve.append((step, sec + t_simplices, ruler(probe)[RULER[energy]]))
            e = ruler(model)
            wall = t_simplices + fit_seconds
            return {"seconds": wall, "fit_seconds": fit_seconds, "steps": rep.steps_done, "best_step": rep.best_step,
                    "stopped_by": rep.stopped_by, "warm_seconds": rep.warm_seconds, "ruler": e[RULER[energy]],
                    "sampled_tv": e["sampled_tv"], "sampled_dirichlet": e["sampled_dirichlet"],
                    "ratio": e[RULER[energy]] / peers[PEER[energy]][RULER[energy]], "vs_lbc_time": wall / t_lbc,
                    "curve": curve + [(rep.steps_done, wall, e[RULER[energy]])]}

        for energy in ("tv", "dirichlet"):
            marks_old = tuple(s for s in (250, 500, 1000, 2000) if s < tc_old.steps)
            marks_new = tuple(s for s in (250, 500, 1000) if s < tc_new.steps)
            new = run_fit(energy, tc_new, marks_new)
            res["vbc"][energy] = {"default": new}
            save()
            old = run_fit(energy, tc_old, marks_old)
            res["vbc"][energy]["previous"] = old
            print(*_rows(name, res)[-2:], sep="\n", flush=True)
            save()
        for energy in ("tv", "dirichlet"):
            if with_levers:
                for label, tc in levers(tc_new, cage.dim):
                    if quick:
                        tc = replace(tc, steps=20, warm_steps=5)
                    r = run_fit(energy, tc)
                    res["levers"].setdefault(energy, {})[label] = r
                    lever_rows.append([name, energy, label, r["steps"], r["seconds"], r["ruler"], r["ratio"],
                                       r["vs_lbc_time"]])
                    print(lever_rows[-1], flush=True)
                    save()
        if with_levers:
            label, mp, tc = budget_lever(cage.dim)
            if quick:
                tc = replace(tc, **QUICK_RULE)
            t0 = time.perf_counter()
            vs_big = vs if mp is None else build_virtual_simplices(cage, mesh_v, max_per_vertex=mp, seed=0)
            t_big = t_simplices if mp is None else time.perf_counter() - t0
            for energy in ("tv", "dirichlet"):
                marks = tuple(tc.steps * k // 6 for k in range(1, 6))
                r = run_fit(energy, tc, marks, vs=vs_big, t_simplices=t_big)
                res.setdefault("budget", {})[energy] = {"label": label, "simplices": len(vs_big.simplices), **r}
                print(_budget_rows(name, res)[-1], flush=True)
                save()
        res["complete"] = True
        res["measured"] = time.strftime("%Y-%m-%d %H:%M")
        save()
        return res
    raise SystemExit(f"unknown cage {name!r}")


def budget_lever(dim: int) -> tuple[str, int | None, object]:
    """(label, M_p, TrainConfig) of the preset 'quality': the default stop rule with a third of
    the batch and three times its step counts (the batch/step trade-off) and, in 3D, 480
    simplices per vertex (bench/bench_simplex_budget.md)."""
    from vbc.training import get_preset

    q = get_preset("quality")
    cfg, mp = q.train(dim), q.max_per_vertex(dim)
    label = (f"preset quality: {f'M_p {mp}, ' if mp else ''}batch {cfg.batch}, at most {cfg.steps:,} steps, "
             f"plateau window {cfg.plateau_window}")
    return label, mp, cfg


def _worker(args):
    import torch

    import numba

    torch.set_num_threads(1)  # one core per cage: the workers run side by side
    numba.set_num_threads(1)  # the simplex kernels too (two threads per worker would oversubscribe)
    return run_cage(*args)


def main(cases: list[str] | None = None, quick: bool = False, with_levers: bool = True, jobs: int = 1,
         from_parts: bool = False) -> None:
    names = [c[0] for c in CASES if (not cases or c[0] in cases) and (DATA / c[1]).exists()]
    if from_parts:
        out = {n: json.loads((PARTS / f"{n}{'_quick' if quick else ''}.json").read_text()) for n in names
               if (PARTS / f"{n}{'_quick' if quick else ''}.json").exists()}
    elif jobs > 1:
        import multiprocessing as mp

        with mp.get_context("spawn").Pool(jobs) as pool:
            out = dict(zip(names, pool.map(_worker, [(n, quick, with_levers) for n in names])))
    else:
        out = {n: run_cage(n, quick, with_levers) for n in names}
    from vbc.training import get_preset

    ps = get_preset("fast")
    rows = [r for n in out for r in _rows(n, out[n])]
    lever_rows = [r for n in out for r in out[n]["lever_rows"]]
    budget_rows = [r for n in out for r in _budget_rows(n, out[n])]
    plot(out, BENCH / f"bench_convergence{'_quick' if quick else ''}.png")
    header = ["cage", "energy", "VBC run", "steps", "stopped by", "wall s", "ruler energy", "peer", "peer energy",
              "peer s", "ratio to peer", "time / LBC's", f"<= {GOAL} x first at (time / LBC's)",
              f"goal (<= {GOAL} x in < LBC's time)"]
    lever_header = ["cage", "energy", "lever", "steps", "wall s", "ruler energy", "ratio to peer", "time / LBC's"]
    budget_header = ["cage", "energy", "budget", "simplices", "steps", "stopped by", "wall s", "ruler energy",
                     "ratio to peer", "time / LBC's", f"<= {GOAL} x first at (time / LBC's)",
                     f"goal (<= {GOAL} x in < LBC's time)"]
    when = "; ".join(f"{n} {out[n].get('measured', '(no time recorded)')}" for n in out)
    notes = _notes(quick, lever_header, lever_rows, budget_header, budget_rows, jobs, when)
    cut = [n for n in names if n not in out or not out[n].get("complete")]
    if cut:
        notes = (f"**Incomplete run**: the run was stopped before it finished {', '.join(cut)}; only the fits "
                 f"it finished are listed (cages without a part: {', '.join(n for n in names if n not in out) or 'none'}; "
                 f"Dirichlet fits and lever rows of a listed cage are missing when that cage did not get to them). "
                 + notes)
    write_table("bench_convergence_quick" if quick else "bench_convergence",
                "Time to quality: VBC against LBC (TV) and harmonic coordinates (Dirichlet)", header, rows,
                notes, {"cages": out, "lever_header": lever_header, "lever_rows": lever_rows,
                        "budget_header": budget_header, "budget_rows": budget_rows,
                        "default_fit": {"2d": ps.train2d.as_dict(), "3d": ps.train3d.as_dict()}})


def reached(r: dict, peer_energy: float, t_lbc: float) -> float | None:
    """Wall time / LBC's at which the fit's ruler curve (the field at its marked steps, then the
    kept model) first was <= GOAL x the peer's energy; None if it never was."""
    for _, sec, e in r["curve"]:
        if sec > 0 and e <= GOAL * peer_energy:
            return sec / t_lbc
    return None


def _verdict(r: dict, peer_energy: float, t_lbc: float) -> tuple:
    """(reached time / LBC's or '-', 'yes'/'no'): the goal is <= GOAL x in less time than LBC."""
    t = reached(r, peer_energy, t_lbc)
    return ("-" if t is None else t), ("yes" if t is not None and t < 1 else "no")


def _budget_rows(name: str, res: dict) -> list[list]:
    rows = []
    for energy, r in res.get("budget", {}).items():
        p = res["peers"][PEER[energy]][RULER[energy]]
        rows.append([name, energy, r["label"], r["simplices"], r["steps"], r["stopped_by"], r["seconds"], r["ruler"],
                     r["ratio"], r["vs_lbc_time"], *_verdict(r, p, res["lbc_seconds"])])
    return rows


def _rows(name: str, res: dict) -> list[list]:
    """The main table's rows of one cage (also of a run cut short: the fits it finished)."""
    rows = []
    for energy, v in res["vbc"].items():
        peer = PEER[energy]
        p = res["peers"][peer]
        for key, label in (("previous", "previous default (fixed steps)"), ("default", "default (plateau stop)")):
            if key not in v:
                rows.append([name, energy, label, "not run (cut short)", "-", "-", "-", peer, p[RULER[energy]],
                             p["seconds"], "-", "-", "-", "-"])
                continue
            r = v[key]
            rows.append([name, energy, label, r["steps"], r["stopped_by"], r["seconds"], r["ruler"], peer,
                         p[RULER[energy]], p["seconds"], r["ratio"], r["vs_lbc_time"],
                         *_verdict(r, p[RULER[energy]], res["lbc_seconds"])])
    return rows


def _notes(quick: bool, lever_header, lever_rows, budget_header=(), budget_rows=(), jobs: int = 1,
           when: str = "") -> str:
    """The table's notes; ``when``: each cage's end time (a --from-parts table may join runs)."""
    from .common import _fmt

    md = ["", "## Levers, one at a time (same run, same seed, same simplices)", "",
          "| " + " | ".join(lever_header) + " |", "|" + "---|" * len(lever_header)]
    md += ["| " + " | ".join(_fmt(x) for x in r) + " |" for r in lever_rows]
    if budget_rows:
        md += ["", "## A larger budget: `vbc fit --preset quality`", "",
               "Same run. The default rule with a third of the batch and three times the steps, plateau window, "
               "minimum steps, warm-up and checkpoint period (the batch/step trade-off); in 3D with M_p = 480 "
               "simplices per vertex (their build is in the wall time).", "",
               "| " + " | ".join(budget_header) + " |", "|" + "---|" * len(budget_header)]
        md += ["| " + " | ".join(_fmt(x) for x in r) + " |" for r in budget_rows]
    how = ("One cage at a time, every method with the whole machine (torch and numba threads as the machine has; "
           "LBC's ADMM and harmonic's solve run on one core whatever the thread count)" if jobs == 1 else
           f"{jobs} cages side by side, one process and one thread each")
    text = (f"Machine: 2-core VM (above). {how}; every figure of one cage comes from the same process, one after "
            "the other. Ruler: vbc.metrics.sampled_energies, the 'sampled' "
            "columns of bench_baselines (200k interior points, one random central difference each, h = 2.5e-3, "
            "seed 0), unit frame. Peers as bench_baselines' classical_peers (harmonic: P1 on a mesh of h = 0.02 "
            "2D / 0.05 3D; LBC: ADMM, at most 3,000 iterations, on its own mesh of the same size); peer s = "
            "meshing + solve. VBC wall s = virtual simplices + warm start + fit (default preset 'fast', seed 0, "
            "CPU); the ruler is not timed. Ratio = VBC's ruler energy / the peer's (TV: LBC, Dirichlet: harmonic). "
            "Curves in bench/bench_convergence.png: the ruler of the field at steps 250, 500, 1000 (2000) and "
            "of the kept model at the end, against wall time. Levers: added one at a time to the previous "
            "default at one short budget (400 steps 2D, 500 3D).")
    if when:
        text += (f" Each cage's run ended at: {when}; a table rebuilt with --from-parts may join runs of "
                 "different times (each ratio compares figures of one cage's run).")
    if quick:
        text += " QUICK run (40 steps at most, 5k ruler points): not for quoting."
    return text + "\n" + "\n".join(md)


def plot(out: dict, path) -> None:
    """One panel per cage and energy: ruler energy against wall time (log), peers as markers."""
    from matplotlib.backends.backend_agg import FigureCanvasAgg
    from matplotlib.figure import Figure

    names = list(out)
    if not names:
        return
    fig = Figure(figsize=(3.2 * len(names), 6.0), dpi=110)
    FigureCanvasAgg(fig)
    for j, name in enumerate(names):
        for i, energy in enumerate(("tv", "dirichlet")):
            ax = fig.add_subplot(2, len(names), i * len(names) + j + 1)
            v = out[name]["vbc"].get(energy)
            if not v:
                continue
            for key, style in (("previous", "C7--"), ("default", "C0-")):
                if key not in v:
                    continue
                c = np.array([(s, e) for _, s, e in v[key]["curve"] if s > 0])
                if len(c):
                    ax.plot(c[:, 0], c[:, 1], style, marker=".", label=f"VBC {key}")
            p = out[name]["peers"][PEER[energy]]
            ax.plot([p["seconds"]], [p[RULER[energy]]], "C3*", ms=10, label=PEER[energy])
            ax.axhline(GOAL * p[RULER[energy]], color="C3", lw=0.7, ls=":", label=f"{GOAL} x {PEER[energy]}")
            ax.axvline(out[name]["lbc_seconds"], color="C3", lw=0.7, ls="-.")
            ax.set_xscale("log")
            lo = GOAL * p[RULER[energy]]
            ys = [e for key in ("previous", "default") if key in v for _, s, e in v[key]["curve"] if s > 0]
            ax.set_ylim(min(ys + [p[RULER[energy]]]) * 0.98, max(min(max(ys), 1.5 * lo), lo * 1.05))
            ax.set_title(f"{name} {energy}", fontsize=9)
            ax.tick_params(labelsize=7)
            if j == 0:
                ax.set_ylabel("ruler energy", fontsize=8)
            if i == 1:
                ax.set_xlabel(f"wall s ({machine()})", fontsize=6)
            if i == 0 and j == 0:
                ax.legend(fontsize=6)
    fig.tight_layout()
    fig.savefig(str(path))
    print(f"wrote {path} ({machine()})")


if __name__ == "__main__":
    ap = argparse.ArgumentParser()
    ap.add_argument("--cases", nargs="*", help="only these cages (woody gecko horse armadillo)")
    ap.add_argument("--quick", action="store_true", help="a few steps only: checks the script, not for quoting")
    ap.add_argument("--no-levers", action="store_true", help="only the two defaults and the peers")
    ap.add_argument("--jobs", type=int, default=1, help="cages measured in parallel, one process (and thread) each (default 1: one cage at a time "
                    "with the whole machine, the setting of the committed table)")
    ap.add_argument("--from-parts", action="store_true", help="rebuild the table and figure from the last run's parts")
    a = ap.parse_args()
    main(cases=a.cases, quick=a.quick, with_levers=not a.no_levers, jobs=a.jobs, from_parts=a.from_parts)
