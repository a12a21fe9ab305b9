"""2D time to quality: how far VBC gets, at which budget, and where its excess TV lies.

Issue 15 §1 asks for VBC within 1.02x of LBC's TV (harmonic's Dirichlet) in less wall time than
LBC needs. In 3D that holds (bench/bench_convergence.md); in 2D it does not. This benchmark keeps
the evidence rerunnable. For woody and gecko, in one process, one after the other:

- the classical peers as bench_convergence (LBC and harmonic coordinates, each on its own mesh);
- TV fits at larger budgets than the default: the default, the batch x4 (the estimator's noise
  quartered in variance), the preset 'quality' (a third of the batch, 3x the steps), M_p = 56;
- Dirichlet fits started from harmonic coordinates (the warm start: 200 regression steps, then
  100 ... 400 energy steps, at the default's rate and at twice it), the fastest route to the
  harmonic energy found;
- where the default TV fit's excess over LBC lies: the ruler's TV split by distance to the cage
  boundary, with the effective number of simplices the field mixes (1 / sum_j p_j^2) and the
  density of the best single simplex (min over the simplices containing x of sum_i |grad B_i|)
  in each band.

Run: ``.venv/bin/python -m bench.bench_floor_2d [--cases woody] [--quick]`` (10-12 min on 2 cores).
"""
from __future__ import annotations

import argparse
import json
import time
from dataclasses import replace

import numpy as np

from .bench_convergence import CASES, timed_peers
from .common import BENCH, DATA, write_table

BANDS = (0.0, 0.01, 0.05, 0.1, np.inf)
"""Distance to the cage boundary (unit frame) of the excess table's bands."""
WARM_STEPS = 200
ENERGY_RUNS = ((100, 1), (200, 1), (300, 1), (400, 1), (300, 2), (400, 2))
"""(Dirichlet steps after the warm start, factor on the default's learning rate)."""


def ruler_density(coords, n: int, h: float = 2.5e-3, seed: int = 0, batch: int = 20000):
    """The ruler of :func:`vbc.metrics.sampled_energies` sample by sample: (X (n, 2) unit frame,
    boundary distance (n,), TV density (n,)) with vol * mean(density) = its ``sampled_tv`` (same
    samples, directions and seed; 2D cages, which a VBC field covers everywhere)."""
    from vbc.metrics import ABS_MEAN, ruler_samples

    cage = coords.cage
    X, U, bd = ruler_samples(cage, n, h, seed)
    out = []
    for s in range(0, n, batch):
        x, u = X[s:s + batch], U[s:s + batch]
        W = coords(cage.norm.from_unit(np.concatenate([x + h * u, x - h * u])))
        g = (W[: len(x)] - W[len(x):]) / (2 * h)
        out.append(np.abs(g).sum(1) / ABS_MEAN[cage.dim])
    return X, bd, np.concatenate(out)


def tv_density(vs) -> np.ndarray:
    """(S,) sum_i |grad B_i| of each simplex of ``vs`` (2D, unit frame): the TV density of its
    barycentric coordinates, constant inside it."""
    C = vs.corners_unit  # (S, 3, 2)
    inv = np.linalg.inv(np.stack([C[:, 1] - C[:, 0], C[:, 2] - C[:, 0]], 2))  # rows: grad B_1, grad B_2
    grads = np.stack([-(inv[:, 0] + inv[:, 1]), inv[:, 0], inv[:, 1]], 1)
    return np.linalg.norm(grads, axis=2).sum(1)


class BestSimplex:
    """Coordinates that pick, at every point, the kept simplex of least TV density (one simplex,
    no mixing): a valid coordinate function whose TV is the best single simplex's density plus the
    jumps where the choice changes. ``coords(X (n, 2) user units) -> W (n, K)``."""

    def __init__(self, model):
        self.cage, self.vs = model.cage, model.vs
        self.locator = model.locator()
        self.density = tv_density(model.vs)

    def __call__(self, X: np.ndarray) -> np.ndarray:
        import torch

        xn = torch.as_tensor(self.cage.norm.to_unit(np.asarray(X, dtype=np.float64)))
        pairs = self.locator.pairs(xn, None, backend="torch")
        pt, sid, bary = pairs.pt.numpy(), pairs.sid.numpy(), pairs.bary.double().numpy()
        order = np.lexsort((self.density[sid], pt))  # by point, then by density
        first = order[np.r_[True, pt[order][1:] != pt[order][:-1]]]
        W = np.zeros((len(xn), self.cage.n_vertices))
        W[pt[first][:, None], self.vs.simplices[sid[first]]] = bary[first]
        return W


def mixture_stats(model, X: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """(effective number of mixed simplices 1 / sum_j p_j^2 (n,), best single simplex's TV
    density min_j sum_i |grad B_i(T_j)| over the simplices containing x (n,)) at unit-frame X.
    Reads the field's mixture weights through the torch path (the model's internals)."""
    import torch

    from vbc.field.mixture import mixture_weights

    density = tv_density(model.vs)
    xs = torch.as_tensor(X)
    with torch.no_grad():
        pairs = model.locator().pairs(xs, None, backend="torch")
        p, _ = mixture_weights(model._pair_logits(xs, pairs).double(), pairs.pt, len(X))
    pt, sid, p = pairs.pt.numpy(), pairs.sid.numpy(), p.numpy()
    eff = 1.0 / np.maximum(np.bincount(pt, p * p, minlength=len(X)), 1e-300)
    best = np.full(len(X), np.inf)
    np.minimum.at(best, pt, density[sid])
    return eff, best


def run_cage(name: str, cage_f: str, mesh_f: str | None, quick: bool) -> tuple[list, list, list]:
    import vbc
    from vbc.metrics import sampled_energies
    from vbc.training import get_preset

    n_ruler = 5_000 if quick else 200_000
    cage = vbc.read_cage(DATA / cage_f)
    mesh_v = vbc.read_mesh(DATA / mesh_f).V[:, :2] if mesh_f and (DATA / mesh_f).exists() else None
    made = {}
    peers = timed_peers(cage, quick, n_ruler, label=name, keep=made)
    t_lbc, tv_lbc = peers["lbc"]["seconds"], peers["lbc"]["sampled_tv"]
    d_harm = peers["harmonic"]["sampled_dirichlet"]
    fast = get_preset("fast")
    small = dict(steps=30, min_steps=10, plateau_window=10, eval_every=10) if quick else {}

    def timed_fit(energy, preset, steps=None, max_per_vertex=None):
        t0 = time.perf_counter()
        m = vbc.fit(cage, mesh_vertices=mesh_v, energy=energy, preset=preset, steps=steps, seed=0,
                    max_per_vertex=max_per_vertex)
        return m, time.perf_counter() - t0

    def with_train(tc):
        return replace(fast, train2d=replace(tc, **small))

    tv_rows, default_model = [], None
    q = get_preset("quality")
    budgets = [
        ("default (batch 3,000)", with_train(fast.train2d), None),
        ("batch x4 (12,000)", with_train(replace(fast.train2d, batch=4 * fast.train2d.batch)), None),
        (f"preset quality (batch {q.train2d.batch:,}, at most {q.train2d.steps:,} steps)",
         replace(q, train2d=replace(q.train2d, **small)), None),
        ("M_p 56 (twice the default's simplices per vertex)", with_train(fast.train2d), 56),
    ]
    for label, preset, mp in budgets:
        m, sec = timed_fit("tv", preset, max_per_vertex=mp)
        tv = sampled_energies(m, n=n_ruler)["sampled_tv"]
        tv_rows.append([name, label, len(m.vs.simplices), m.report.steps_done, m.report.stopped_by, sec, tv,
                        tv / tv_lbc, sec / t_lbc])
        print(tv_rows[-1], flush=True)
        if default_model is None:
            default_model = m

    dir_rows = []
    for steps, lr_factor in ((10, 1), (10, 2)) if quick else ENERGY_RUNS:
        tc = replace(fast.train2d, warm_start="harmonic", warm_steps=5 if quick else WARM_STEPS,
                     warmup=min(fast.train2d.warmup, steps // 8), lr=lr_factor * fast.train2d.lr)
        m, sec = timed_fit("dirichlet", replace(fast, train2d=tc), steps=steps)
        e = sampled_energies(m, n=n_ruler)["sampled_dirichlet"]
        dir_rows.append([name, m.report.warm_steps, m.report.steps_done, tc.lr, m.report.warm_seconds, sec, e,
                         e / d_harm, sec / t_lbc])
        print(dir_rows[-1], flush=True)

    # where the default fit's excess lies: the same ruler, sample by sample, for both
    X, bd, dv = ruler_density(default_model, n_ruler)
    _, _, dl = ruler_density(made["lbc"], n_ruler)
    vol = abs(cage.volume()) * cage.norm.scale ** 2
    _, _, dp = ruler_density(BestSimplex(default_model), n_ruler)
    eff, best = mixture_stats(default_model, X)
    band_rows = []
    for lo, hi in zip(BANDS[:-1], BANDS[1:]):
        s = (bd >= lo) & (bd < hi)
        band_rows.append([name, f"[{lo:g}, {hi:g})", float(s.mean()), vol * dl[s].sum() / len(X),
                          vol * dv[s].sum() / len(X), vol * (dv[s] - dl[s]).sum() / len(X),
                          vol * best[s].sum() / len(X), vol * dp[s].sum() / len(X), float(eff[s].mean())])
    band_rows.append([name, "all", 1.0, vol * dl.mean(), vol * dv.mean(), vol * (dv - dl).mean(), vol * best.mean(),
                      vol * dp.mean(), float(eff.mean())])
    for r in band_rows:
        print(r, flush=True)
    return tv_rows, dir_rows, band_rows


def main(cases: list[str] | None = None, quick: bool = False, from_json: bool = False) -> None:
    from vbc.training import get_preset

    tv_rows, dir_rows, band_rows = [], [], []
    name_json = BENCH / f"bench_floor_2d{'_quick' if quick else ''}.json"
    if from_json:  # rewrite the tables of the last run (its figures unchanged)
        old = json.loads(name_json.read_text())
        tv_rows, dir_rows, band_rows = old.get("tv_rows", old["rows"]), old["dirichlet_rows"], old["band_rows"]
        # runs before the rate column ran at the default's rate
        dir_rows = [r if len(r) == 9 else r[:3] + [get_preset("fast").train2d.lr] + r[3:] for r in dir_rows]
    for name, cage_f, mesh_f in [] if from_json else CASES:
        if (cases and name not in cases) or not (DATA / cage_f).exists() or not cage_f.startswith("2d/"):
            continue
        t, d, b = run_cage(name, cage_f, mesh_f, quick)
        tv_rows += t
        dir_rows += d
        band_rows += b
    from .common import _fmt

    dir_header = ["cage", "warm-start steps", "energy steps", "rate", "warm start s", "wall s", "ruler Dirichlet",
                  "ratio to harmonic", "time / LBC's"]
    band_header = ["cage", "distance to boundary", "share of area", "LBC's TV", "VBC's TV", "VBC - LBC",
                   "best single simplex's density", "TV of picking it (jumps too)", "simplices mixed (1 / sum p^2)"]

    def fmt(header, r):  # ratios to a peer with 3 decimals: the goal's 1.02 is close
        return [f"{x:.3f}" if h.startswith("ratio") and isinstance(x, float) else x for h, x in zip(header, r)]

    def table(header, rows):
        return ["| " + " | ".join(header) + " |", "|" + "---|" * len(header)] + [
            "| " + " | ".join(_fmt(x) for x in fmt(header, r)) + " |" for r in rows]

    notes = "\n".join([
        "Machine: 2-core VM (above); one cage at a time, the whole machine, every figure of one cage from the "
        "same process. Ruler and peers as bench/bench_convergence.md (200k points, h = 2.5e-3; LBC and "
        "harmonic each on its own mesh of h = 0.02, set-up = meshing + solve). Wall s = simplices + warm "
        "start + fit, seed 0. Goal: ratio <= 1.02 with time / LBC's < 1."
        + (" QUICK run (30 steps at most, 5k ruler points): not for quoting." if quick else ""),
        "", "## Dirichlet from the harmonic warm start", "",
        f"{WARM_STEPS} regression steps onto harmonic coordinates (their solve included), then a fixed number "
        "of Dirichlet steps (cosine rate as the default, warm-up min(50, steps / 8)) at the default's peak rate "
        "and at twice it.", "",
        *table(dir_header, dir_rows),
        "", "## Where the default TV fit's excess lies", "",
        "The ruler's TV (its samples, sample by sample) split by the sample's distance to the cage boundary "
        "(unit frame), for LBC and for the default fit (the first row of the first table). 'Best single "
        "simplex': the TV density min_j sum_i |grad B_i(T_j)| over the kept simplices containing x, "
        "integrated over the band. 'TV of picking it': the ruler's TV of the coordinates that take, at "
        "every point, that one simplex's barycentrics (no mixing; the jumps where the choice changes are "
        "counted). 'Simplices mixed': the mean over the band of 1 / sum_j p_j(x)^2.", "",
        *table(band_header, band_rows),
    ])
    header = ["cage", "TV budget", "simplices", "steps", "stopped by", "wall s", "ruler TV", "ratio to LBC",
              "time / LBC's"]
    write_table("bench_floor_2d_quick" if quick else "bench_floor_2d",
                "2D time to quality: TV at larger budgets, Dirichlet from a warm start, where the excess lies",
                header, [fmt(header, r) for r in tv_rows], notes,
                {"tv_rows": tv_rows, "dirichlet_header": dir_header, "dirichlet_rows": dir_rows,
                 "band_header": band_header, "band_rows": band_rows})


if __name__ == "__main__":
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--cases", nargs="*", help="only these 2D cages (woody gecko)")
    ap.add_argument("--quick", action="store_true", help="a few steps, small ruler: checks the script")
    ap.add_argument("--from-json", action="store_true", help="rewrite the .md from the last run's .json")
    a = ap.parse_args()
    main(a.cases, a.quick, a.from_json)
