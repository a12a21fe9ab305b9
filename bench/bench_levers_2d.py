"""2D levers that did not close the gap to the classical peers, measured side by side.

Issue 15 §1 asks for VBC within 1.02x of LBC's TV (harmonic's Dirichlet) in less wall time than
LBC needs; in 2D it is not met (bench/bench_floor_2d.md). This benchmark keeps the levers tried
beyond those of bench_floor_2d rerunnable, on one cage at a time in one process, the peers as
bench_convergence:

TV, each with the default's plateau rule:
- the default; central differences along both axes instead of one random direction (no
  directional noise in |grad W|, twice the evaluations); twice the default's rate; the harmonic
  warm start (200 regression steps); an entropy penalty on the mixture weights,
  lam * mean_x (-sum_j p_j log p_j) on 500 of each batch's samples over the first 60% of the steps
  (pushing each point toward one simplex, the one of lowest TV density being the target); the
  hash grid's finest resolution halved and doubled; the MLP twice as wide.
Dirichlet, each from the harmonic warm start (200 regression steps):
- twice the default's rate, 400 steps (bench_floor_2d's best); the same with harmonic coordinates
  as a control variate (:class:`HarmonicControl`); the batch doubled, three times the rate, 200
  steps; central differences along both axes, twice the rate, 200 steps, also with a final rate of
  a tenth of the peak, and with a warm start of 300 steps of 1,000 samples instead of 200 of the
  fit's 3,000.

The control variate is not in the library: it halves the variance of the batch's parameter
gradient (bench/bench_levers_2d_variance.md), but its target is the exact Dirichlet energy, while
the fit and the ruler measure finite differences at h = 2.5e-3, which smooth the field's sharp
transitions; after 300 steps the controlled value is about 3% above the plain one, and the fit
with it ends worse (this table).

It also writes bench/bench_levers_2d_recipe.md, the nearest Dirichlet recipes and LBC's set-up
timed one after the other ``--repeats`` times (medians), and bench/bench_levers_2d_variance.md,
the control variate's effect on the batch gradient (its variance and its mean, against the plain
estimate's) at two models of a Dirichlet fit, and bench/bench_levers_2d_solvers.md and
bench/bench_levers_2d_precision.md, the issue's two other named levers: quasi-Newton steps
(torch.optim.LBFGS, from an early Adam model, after the default fit, after the harmonic warm
start) against the Adam fits, and one training step in lower precision against float32; and
bench/bench_levers_2d_estimators.md: TV with stratified fixed batches (:class:`StratifiedBatches`)
and with a smoothed TV annealed to TV; and bench/bench_levers_2d_averaging.md: the default TV fit's
parameters averaged over its steps (:func:`parameter_averages`).

Run: ``.venv/bin/python -m bench.bench_levers_2d [--cases woody gecko] [--quick] [--variance-only]
[--recipes-only] [--solvers-only] [--estimators-only] [--averaging-only] [--levers-only] [--repeats 5]``
(about 20 min per cage; the variance table alone about 1 min per cage, the recipes alone about 7, the
solvers and precision tables alone about 4, the estimators alone about 4, the averages alone about 3).
"""
from __future__ import annotations

import argparse
import importlib
import time
from contextlib import contextmanager, nullcontext
from dataclasses import replace

import numpy as np
import torch

from .bench_convergence import CASES, timed_peers
from .common import DATA, write_table

fit_module = importlib.import_module("vbc.training.fit")  # the package's ``fit`` is the function


def _interior_facets(T: np.ndarray):
    """Interior facets of a simplicial mesh T (m, d+1): (facets (f, d) vertex ids, the simplices
    (f, 2) on either side, the first one's vertex opposite the facet (f,))."""
    m, dp1 = T.shape
    F = np.concatenate([T[:, [c for c in range(dp1) if c != o]] for o in range(dp1)])
    owner = np.tile(np.arange(m), dp1)
    opp = np.concatenate([T[:, o] for o in range(dp1)])
    _, inv, cnt = np.unique(np.sort(F, axis=1), axis=0, return_inverse=True, return_counts=True)
    inv = inv.ravel()
    order = np.argsort(inv, kind="stable")
    order = order[cnt[inv[order]] == 2]
    first, second = order[0::2], order[1::2]
    return F[first], np.stack([owner[first], owner[second]], 1), opp[first]


class HarmonicControl:
    """Harmonic coordinates H (P1, the default interior mesh) as a control variate of the
    Dirichlet estimate. With f = W - H, zero on the boundary for every VBC field,

        int |grad W|^2 = int |grad f|^2 + int |grad H|^2 + 2 sum_F int_F f . J_F

    over the mesh's interior facets F, J_F (K,) the jump of H's normal derivative across F
    (integrate grad f . grad H by parts on each simplex, where grad H is constant). The first term
    is estimated on the batch, the second is known, the third is sampled on the facets with
    probability |F| |J_F|: unbiased for the exact energy, and its variance falls with |f|.
    2D and 3D; X (n, d) the fit's sample pool (unit frame)."""

    def __init__(self, cage, X: torch.Tensor, seed: int = 0):
        from vbc.baselines.harmonic import HarmonicCoordinates

        hc = HarmonicCoordinates(cage)
        mesh, Wm = hc.mesh, hc.W_mesh
        vol, G = mesh._grad_data
        grad = np.einsum("mcd,mck->mkd", G, Wm[mesh.T])  # (m, K, d)
        idx, _, inside = mesh.locate(X.double().cpu().numpy(), return_inside=True)
        self.grad = torch.as_tensor(grad, dtype=torch.float32)
        self.simplex = torch.as_tensor(np.where(inside, idx, -1))
        self.sq_mean = float(np.where(inside, (grad * grad).sum((1, 2))[idx], 0.0).mean())
        F, S, opp = _interior_facets(mesh.T)
        P = mesh.Vn[F]
        E = P[:, 1:] - P[:, :1]
        if mesh.dim == 2:
            nrm = np.stack([E[:, 0, 1], -E[:, 0, 0]], 1)
            size = np.linalg.norm(nrm, axis=1)
        else:
            nrm = np.cross(E[:, 0], E[:, 1])
            size = np.linalg.norm(nrm, axis=1) / 2
        nrm /= np.linalg.norm(nrm, axis=1, keepdims=True)
        nrm *= -np.sign(np.einsum("fd,fd->f", nrm, mesh.Vn[opp] - P[:, 0]))[:, None]  # out of S[:, 0]
        J = np.einsum("fkd,fd->fk", grad[S[:, 0]] - grad[S[:, 1]], nrm)
        mass = size * np.linalg.norm(J, axis=1)
        k = mass > 0
        Jhat = J[k] / np.linalg.norm(J[k], axis=1, keepdims=True)
        self.jump_mass = float(2 * mass[k].sum() / vol.sum())
        self.cdf = torch.as_tensor(np.cumsum(mass[k]) / mass[k].sum())
        self.corners = torch.as_tensor(P[k], dtype=torch.float32)
        self.jhat = torch.as_tensor(Jhat, dtype=torch.float32)
        self.hj = torch.as_tensor(np.einsum("fck,fk->fc", Wm[F[k]], Jhat), dtype=torch.float32)
        self.gen = torch.Generator().manual_seed(seed)

    def energy(self, g, U: torch.Tensor, i: torch.Tensor, ev, m: int) -> torch.Tensor:
        """The controlled estimate from the batch's finite-difference gradient g (FDGradient of W at
        pool samples i along directions U (n, q, d)), ``ev(points) -> (W, valid)`` the fit's field,
        and m facet points."""
        from vbc.energies.smoothness import FDGradient, dirichlet

        s = self.simplex[i]
        C = self.grad[s.clamp_min(0)] * (s >= 0)[:, None, None]  # (n, K, d)
        gf = FDGradient(G=g.G - torch.einsum("nkd,nqd->nkq", C, U), ok=g.ok, mode=g.mode, dim=g.dim)
        f = torch.searchsorted(self.cdf, torch.rand(m, generator=self.gen, dtype=torch.float64))
        f = f.clamp_max(len(self.cdf) - 1)
        b = -torch.log(torch.rand(m, self.corners.shape[1], generator=self.gen).clamp_min(1e-12))
        b = b / b.sum(1, keepdim=True)
        Wy, ok = ev(torch.einsum("nc,ncd->nd", b, self.corners[f]))
        jump = (Wy * self.jhat[f]).sum(1) - (b * self.hj[f]).sum(1)
        return dirichlet(gf) + self.sq_mean + self.jump_mass * (jump * ok).sum() / ok.sum().clamp_min(1)


@contextmanager
def training_hook(hook):
    """Within the block, the energy of each training batch (not of the checkpoints) is
    ``hook(model, energy, x, tc, i, state, **energy_of_kwargs)``: i the batch's pool indices,
    state a dict of this block ('step', 'pool', 'energy_of': the library's estimate)."""
    F = fit_module
    saved_energy, saved_batch = F.energy_of, F.SamplePool.fixed_batch
    state = {"i": None, "step": 0, "pool": None, "energy_of": saved_energy}

    def batch(self, b):
        # SamplePool.fixed_batch's own draw, keeping the indices
        i, c, epoch = saved_batch(self, b)
        state.update(i=i, pool=self, step=state["step"] + 1)
        return i, c, epoch

    def energy_of(model, energy, x, tc, **kw):
        i, state["i"] = state["i"], None
        if i is None:  # a checkpoint
            return saved_energy(model, energy, x, tc, **kw)
        return hook(model, energy, x, tc, i, state, **kw)

    F.SamplePool.fixed_batch, F.energy_of = batch, energy_of
    try:
        yield
    finally:
        F.SamplePool.fixed_batch, F.energy_of = saved_batch, saved_energy


def control_hook(model, energy, x, tc, i, state, generator=None, near=None, directions=None, **kw):
    """The Dirichlet batch estimate with :class:`HarmonicControl` (set up at the first batch, in the
    fit's time), tc.batch / 4 facet points per step."""
    from vbc.energies.smoothness import fd_gradient, fd_offsets

    if "control" not in state:
        state["control"] = HarmonicControl(model.cage, state["pool"].X, seed=4)
    if directions is None:
        same = torch.Generator()
        same.set_state(generator.get_state())
        U = fd_offsets(x, tc.h, tc.fd, same)  # the directions fd_gradient draws next
    else:
        U = directions

    def ev(p):
        return model.coords_mollified(p, tc.r, tc.delta)

    g = fd_gradient(ev, x, tc.h, tc.fd, generator, centre=near, directions=directions)
    return state["control"].energy(g, U, i, ev, max(1, tc.batch // 4))


def entropy_hook(lam: float, frac: float, n: int = 500):
    """The batch's energy plus lam * the mean entropy of the mixture weights at its first n
    samples, during the first ``frac`` of the steps."""
    from vbc.field.mixture import mixture_weights

    def hook(model, energy, x, tc, i, state, **kw):
        e = state["energy_of"](model, energy, x, tc, **kw)
        if state["step"] > frac * tc.steps:
            return e
        xs = x[:n]
        pairs = model.locator().pairs(xs, None, backend="torch")
        p, _ = mixture_weights(model._pair_logits(xs, pairs), pairs.pt, len(xs))
        ent = torch.zeros(len(xs)).index_add_(0, pairs.pt, -p * torch.log(p.clamp_min(1e-12)))
        return e + lam * ent.mean()
    return hook


def _case(name: str, cage_f: str, mesh_f: str | None, quick: bool, peers: bool = True):
    """(cage, its 2D mesh's vertices or None, ruler points, the timed classical peers or None)."""
    import vbc

    n_ruler = 5_000 if quick else 200_000
    cage = vbc.read_cage(DATA / cage_f)
    mesh_v = vbc.read_mesh(DATA / mesh_f).V[:, :2] if mesh_f and (DATA / mesh_f).exists() else None
    return cage, mesh_v, n_ruler, timed_peers(cage, quick, n_ruler, label=name) if peers else None


def run_cage(name: str, cage_f: str, mesh_f: str | None, quick: bool) -> list:
    import vbc
    from vbc.metrics import sampled_energies
    from vbc.training import get_preset

    cage, mesh_v, n_ruler, peers = _case(name, cage_f, mesh_f, quick)
    fast = get_preset("fast")
    base, lr = fast.train2d, fast.train2d.lr
    small = dict(steps=30, min_steps=10, plateau_window=10, eval_every=10) if quick else {}
    warm = dict(warm_start="harmonic", warm_steps=5 if quick else 200)
    res = fast.field.max_resolution
    tv_runs = [  # (label, fit settings, field settings, training hook)
        ("default", {}, {}, None),
        ("central differences along both axes", dict(fd="axes"), {}, None),
        ("twice the rate", dict(lr=2 * lr), {}, None),
        ("harmonic warm start (200 steps)", warm, {}, None),
        ("entropy penalty 0.3, first 60% of the steps", {}, {}, entropy_hook(0.3, 0.6)),
        (f"finest grid {res // 2} (default {res})", {}, dict(max_resolution=res // 2), None),
        (f"finest grid {2 * res}", {}, dict(max_resolution=2 * res), None),
        (f"MLP width {2 * fast.field.hidden} (default {fast.field.hidden})", {}, dict(hidden=2 * fast.field.hidden),
         None),
    ]
    n_d = (10, 10) if quick else (400, 200)
    dir_runs = [
        ("twice the rate (bench_floor_2d's best)", dict(lr=2 * lr, steps=n_d[0]), {}, None),
        ("twice the rate, harmonic control variate", dict(lr=2 * lr, steps=n_d[0]), {}, control_hook),
        ("batch x2, three times the rate", dict(lr=3 * lr, batch=2 * base.batch, steps=n_d[1]), {}, None),
        ("both axes, twice the rate", dict(lr=2 * lr, fd="axes", steps=n_d[1]), {}, None),
        ("both axes, twice the rate, final rate 0.1 (default 0.01) of the peak",
         dict(lr=2 * lr, fd="axes", steps=n_d[1], lr_final=0.1), {}, None),
        ("both axes, twice the rate, warm start of 300 steps of 1,000 samples",
         dict(lr=2 * lr, fd="axes", steps=n_d[1], warm_steps=5 if quick else 300, warm_batch=1000), {}, None),
    ]
    rows = []
    for energy, runs in (("tv", tv_runs), ("dirichlet", dir_runs)):
        peer, key = ("lbc", "sampled_tv") if energy == "tv" else ("harmonic", "sampled_dirichlet")
        for label, over, field, hook in runs:
            over = {**(warm if energy == "dirichlet" else {}), **over, **small}
            if "steps" in over and energy == "dirichlet":
                over["warmup"] = min(base.warmup, over["steps"] // 8)
            tc = replace(base, **over)
            if energy == "dirichlet":
                tc = replace(tc, stop="fixed")
            t0 = time.perf_counter()
            with nullcontext() if hook is None else training_hook(hook):
                ps = replace(fast, train2d=tc, field=replace(fast.field, **field))
                m = vbc.fit(cage, mesh_vertices=mesh_v, energy=energy, preset=ps, seed=0)
            sec = time.perf_counter() - t0
            e = sampled_energies(m, n=n_ruler)[key]
            rows.append([name, energy, label, m.report.steps_done, m.report.stopped_by, sec, e,
                         e / peers[peer][key], sec / peers["lbc"]["seconds"]])
            print(rows[-1], flush=True)
    return rows


def gradient_variance(name: str, cage_f: str, mesh_f: str | None, quick: bool, batches: int = 32) -> list:
    """The control variate's effect on the batch estimate, at two models of a Dirichlet fit (the
    harmonic warm start alone, and after 300 steps at twice the rate): over ``batches`` batches of
    the fit's size, the plain and the controlled estimate's value (mean, sd) and parameter
    gradient (|mean|^2, the mean squared deviation from it), and the cosine of the two mean gradients."""
    import vbc
    from vbc.energies.smoothness import fd_gradient, fd_offsets
    from vbc.training import get_preset

    cage, mesh_v, _, _ = _case(name, cage_f, mesh_f, quick, peers=False)
    fast = get_preset("fast")
    rows = []
    for steps in (1, 5) if quick else (1, 300):
        tc = replace(fast.train2d, warm_start="harmonic", warm_steps=5 if quick else 200, lr=2 * fast.train2d.lr,
                     warmup=min(fast.train2d.warmup, steps // 8), stop="fixed")
        m = vbc.fit(cage, mesh_vertices=mesh_v, energy="dirichlet", preset=replace(fast, train2d=tc), steps=steps,
                    seed=0)
        m.train()
        pool = fit_module.fit_sample_pool(m.cage, tc, max(20 * tc.batch, 100_000), 0, m.device)
        control = HarmonicControl(m.cage, pool.X, seed=4)
        params = list(m.parameters())
        g_idx, g_dir = torch.Generator().manual_seed(7), torch.Generator().manual_seed(8)

        def ev(p):
            return m.coords_mollified(p, tc.r, tc.delta)

        out = {}
        for mode in ("plain", "control"):
            vals, grads = [], []
            for _ in range(batches):
                i = torch.randint(0, len(pool.X), (tc.batch,), generator=g_idx)
                x, near = pool.X[i], pool.near[i]
                if mode == "plain":
                    e = fit_module.energy_of(m, "dirichlet", x, tc, generator=g_dir, near=near)
                else:
                    same = torch.Generator()
                    same.set_state(g_dir.get_state())
                    U = fd_offsets(x, tc.h, tc.fd, same)
                    g = fd_gradient(ev, x, tc.h, tc.fd, g_dir, centre=near)
                    e = control.energy(g, U, i, ev, max(1, tc.batch // 4))
                gr = torch.autograd.grad(e, params, allow_unused=True)
                grads.append(torch.cat([(t if t is not None else torch.zeros_like(p)).flatten()
                                        for t, p in zip(gr, params)]))
                vals.append(float(e))
            G = torch.stack(grads)
            mean = G.mean(0)
            out[mode] = (mean, float((mean * mean).sum()), float(((G - mean) ** 2).sum(1).mean()),
                         float(np.mean(vals)), float(np.std(vals)))
        cos = float(out["plain"][0] @ out["control"][0] / (out["plain"][0].norm() * out["control"][0].norm()))
        for mode in ("plain", "control"):
            _, m2, var, v, sd = out[mode]
            rows.append([name, steps, mode, v, sd, m2, var, cos])
        print(rows[-2:], flush=True)
    return rows


def _write(stem: str, title: str, header: list, rows: list, notes: str, quick: bool, ratio_col: int | dict | None = None,
           quick_note: str = " QUICK run: not for quoting.") -> None:
    """One of this module's tables: ``stem``.md / .json (``stem``_quick for a quick run, its notes
    saying so); column ``ratio_col`` shown with 3 decimals in the .md (a dict: {column: format}),
    the JSON keeps the rows."""
    cols = {} if ratio_col is None else ratio_col if isinstance(ratio_col, dict) else {ratio_col: ".3f"}
    fmt = [[format(x, cols[j]) if j in cols else x for j, x in enumerate(r)] for r in rows]
    write_table(f"{stem}_quick" if quick else stem, title, header, fmt, notes + (quick_note if quick else ""),
                {"rows": rows})


def write_variance(rows: list, quick: bool) -> None:
    header = ["cage", "energy steps after the warm start", "estimate", "batch value (mean)", "batch value (sd)",
              "squared norm of the mean gradient", "mean squared deviation of a batch's gradient",
              "cosine of the two mean gradients"]
    notes = (
        "Each row: 32 batches of the fit's size (3,000 samples, one random direction each) at the same model, "
        "seeded. 'plain': the fit's estimate (vbc.training.fit.energy_of); 'control': HarmonicControl's (this "
        "module). The squared norm of the mean gradient includes 1/32 of the deviation column (the noise of the "
        "mean). The plain estimate is the finite-difference energy (h = 2.5e-3) that the fit and the ruler "
        "measure; the controlled one uses the exact energy of harmonic coordinates' P1 gradients, so the two "
        "aim at slightly different functions.")
    _write("bench_levers_2d_variance", "The harmonic control variate against the plain Dirichlet estimate (2D, "
           "batch gradients)", header, rows, notes, quick)


def lbfgs_rounds(model, energy: str, tc, rounds: int, n: int = 20_000, iters: int = 10, history: int = 20,
                 seed: int = 100) -> int:
    """Quasi-Newton steps on ``model`` in place: torch.optim.LBFGS (strong Wolfe line search,
    ``history`` curvature pairs kept across rounds), each round ``iters`` iterations on a fresh
    set of n interior samples with central differences along both axes, so each round's
    objective is deterministic (located pairs kept per round). Returns the energy evaluations."""
    from vbc.training.samples import PairMemo

    params = [p for p in model.parameters() if p.requires_grad]
    opt = torch.optim.LBFGS(params, lr=1, max_iter=iters, history_size=history, line_search_fn="strong_wolfe")
    memo, evals = PairMemo(), 0
    model.train()
    for k in range(rounds):
        pool = fit_module.fit_sample_pool(model.cage, tc, n, seed + k, model.device)

        def closure():
            nonlocal evals
            opt.zero_grad()
            e = fit_module.energy_of(model, energy, pool.X, tc, fd="axes", near=pool.near, memo=memo, key=k)
            e.backward()
            evals += 1
            return e

        opt.step(closure)
    model.eval()
    return evals


def solver_levers(name: str, cage_f: str, mesh_f: str | None, quick: bool) -> list:
    """Quasi-Newton steps against the Adam fits they would replace or finish, one cage, one process."""
    import vbc
    from vbc.metrics import sampled_energies
    from vbc.training import get_preset

    cage, mesh_v, n_ruler, peers = _case(name, cage_f, mesh_f, quick)
    fast, warm = get_preset("fast"), get_preset("warm")
    q = dict(n=2_000, iters=2) if quick else {}
    runs = [  # (energy, label, preset, Adam steps (None: the preset's rule), L-BFGS rounds)
        ("tv", "default (Adam, plateau rule)", fast, None, 0),
        ("tv", "200 Adam steps, then L-BFGS 6 x 10 iterations", fast, 200, 6),
        ("tv", "default, then L-BFGS 3 x 10 iterations", fast, None, 3),
        ("dirichlet", "preset warm (harmonic warm start, 130 Adam steps)", warm, None, 0),
        ("dirichlet", "preset warm's warm start, 1 Adam step, then L-BFGS 5 x 10 iterations", warm, 1, 5),
    ]
    rows = []
    for energy, label, preset, steps, rounds in runs:
        peer, key = ("lbc", "sampled_tv") if energy == "tv" else ("harmonic", "sampled_dirichlet")
        if quick:
            steps = min(steps or 10, 10)
            preset = replace(preset, train2d=replace(preset.train2d, warm_steps=min(preset.train2d.warm_steps, 5)))
        t0 = time.perf_counter()
        m = vbc.fit(cage, mesh_vertices=mesh_v, energy=energy, preset=preset, steps=steps, seed=0)
        evals = lbfgs_rounds(m, energy, preset.train2d, rounds, **q) if rounds else 0
        sec = time.perf_counter() - t0
        e = sampled_energies(m, n=n_ruler)[key]
        rows.append([name, energy, label, m.report.steps_done, evals, sec, e, e / peers[peer][key],
                     sec / peers["lbc"]["seconds"]])
        print(rows[-1], flush=True)
    return rows


def precision_levers(name: str, cage_f: str, quick: bool, repeats: int = 7) -> list:
    """One training step's estimate (the default's: batch 3,000, one random direction each, fixed
    directions) and its parameter gradient under lower-precision arithmetic, against float32, at
    the model after 300 default TV steps: the step's median time, the estimate's relative error,
    the cosine of the gradients."""
    import statistics

    import vbc
    from vbc.training import get_preset

    cage = vbc.read_cage(DATA / cage_f)
    fast = get_preset("fast")
    tc = fast.train2d
    m = vbc.fit(cage, energy="tv", preset=fast, steps=10 if quick else 300, seed=0)
    m.train()
    pool = fit_module.fit_sample_pool(m.cage, tc, tc.batch, 7, m.device)
    params = [p for p in m.parameters() if p.requires_grad]
    exact = m.coords_mollified

    def rounded(dtype):
        def coords(*a, **kw):
            W, ok = exact(*a, **kw)
            return W.to(dtype).float(), ok
        return coords

    variants = [  # (label, autocast dtype or None, coordinates rounded to)
        ("float32 (the default)", None, None),
        ("autocast bfloat16", torch.bfloat16, None),
        ("autocast float16", torch.float16, None),
        ("coordinates rounded to bfloat16 before the differences", None, torch.bfloat16),
        ("coordinates rounded to float16 before the differences", None, torch.float16),
    ]
    rows, ref = [], None
    for label, auto, rnd in variants:
        m.coords_mollified = exact if rnd is None else rounded(rnd)
        times = []
        for _ in range(repeats):
            g = torch.Generator().manual_seed(11)
            t0 = time.perf_counter()
            with torch.autocast("cpu", dtype=auto or torch.bfloat16, enabled=auto is not None):
                e = fit_module.energy_of(m, "tv", pool.X, tc, generator=g, near=pool.near)
            gr = torch.autograd.grad(e, params, allow_unused=True)
            times.append(time.perf_counter() - t0)
        flat = torch.cat([(t if t is not None else torch.zeros_like(p)).flatten() for t, p in zip(gr, params)])
        t = statistics.median(times[1:])
        if ref is None:
            ref = (float(e), flat, t)
        rows.append([name, label, t, t / ref[2], abs(float(e) - ref[0]) / ref[0],
                     float(flat @ ref[1] / (flat.norm() * ref[1].norm()))])
        print(rows[-1], flush=True)
    del m.coords_mollified
    return rows


def _morton_order(X: np.ndarray, bits: int = 10) -> np.ndarray:
    """(n,) the order of points X (n, d) along a Morton (Z-order) curve over their bounding box."""
    span = np.maximum(X.max(0) - X.min(0), 1e-12)
    q = np.minimum(((X - X.min(0)) / span * (1 << bits)).astype(np.int64), (1 << bits) - 1)
    d, code = X.shape[1], np.zeros(len(X), np.int64)
    for b in range(bits):
        for a in range(d):
            code |= ((q[:, a] >> b) & 1) << (b * d + a)
    return np.argsort(code, kind="stable")


class StratifiedBatches(fit_module.FixedBatches):
    """FixedBatches whose every batch holds one sample of each run of n // b consecutive samples
    along a Morton curve (compact blocks of about b samples' share of the cage), so a batch covers
    the cage evenly; fixed, as the library's, and visited in a fresh random order every epoch."""

    def __init__(self, X: torch.Tensor, b: int, generator: torch.Generator, device="cpu"):
        super().__init__(len(X), b, generator, device)
        order = torch.as_tensor(_morton_order(X.cpu().numpy()))
        whole = (len(X) // self.count) * self.count
        blocks = order[:whole].reshape(-1, self.count)
        cols = torch.gather(blocks, 1, torch.argsort(torch.rand(blocks.shape, generator=generator), dim=1))
        self._idx = [cols[:, c].to(device) for c in range(self.count)]
        self._idx[-1] = torch.cat([self._idx[-1], order[whole:].to(device)])


@contextmanager
def stratified_batches():
    """Within the block, fits take :class:`StratifiedBatches` instead of the library's."""
    Pool = fit_module.SamplePool
    saved = Pool.fixed_batch

    def fixed_batch(self, b):
        if self._fixed is None or self._fixed.b != min(b, len(self.X)):
            self._fixed = StratifiedBatches(self.X, b, self.g, self.X.device)
        return self._fixed.next()

    Pool.fixed_batch = fixed_batch
    try:
        yield
    finally:
        Pool.fixed_batch = saved


@contextmanager
def smoothed_tv(state: dict):
    """Within the block, TV is sum_i (sqrt(|grad W_i|^2 + eps^2) - eps) with eps = state['eps']
    (a Huber-like smoothing; 0 gives TV itself), for the fits and the checkpoints alike."""
    import vbc.energies.smoothness as S

    saved = S.total_variation

    def tv(g):
        e = state["eps"]
        if e <= 0:
            return saved(g)
        if g.mode == "axes":
            v = torch.sqrt((g.G * g.G).sum(-1) + e * e) - e
        else:
            v = (torch.sqrt(g.G[..., 0] ** 2 + e * e) - e) / S.ABS_MEAN[g.dim]
        return S._mean(v.sum(1), g.ok)

    S.total_variation = tv
    try:
        yield
    finally:
        S.total_variation = saved


def estimator_levers(name: str, cage_f: str, mesh_f: str | None, quick: bool) -> list:
    """TV with stratified batches (seeds 0 and 1, against the default's) and with smoothed TV
    annealed to TV (against the same fixed steps), one cage, one process."""
    import vbc
    from vbc.metrics import sampled_energies

    cage, mesh_v, n_ruler, peers = _case(name, cage_f, mesh_f, quick)
    n, eps0, frac = (20, 0.3, 0.6) if quick else (1000, 0.3, 0.6)
    state = {"eps": 0.0}

    def anneal(step, loss):
        state["eps"] = max(0.0, eps0 * (1 - step / (frac * n)))

    runs = [  # (label, seed, steps (None: the plateau rule), context, callback)
        ("default (plateau rule)", 0, None, nullcontext, None),
        ("stratified batches (plateau rule)", 0, None, stratified_batches, None),
        ("default (plateau rule)", 1, None, nullcontext, None),
        ("stratified batches (plateau rule)", 1, None, stratified_batches, None),
        (f"default, {n} fixed steps", 0, n, nullcontext, None),
        (f"smoothed TV, eps {eps0} annealed to 0 over the first {frac:.0%}, {n} fixed steps", 0, n,
         lambda: smoothed_tv(state), anneal),
    ]
    rows = []
    for label, seed, steps, ctx, cb in runs:
        state["eps"] = eps0 if cb else 0.0
        t0 = time.perf_counter()
        with ctx():
            m = vbc.fit(cage, mesh_vertices=mesh_v, energy="tv", preset="fast", steps=20 if quick else steps,
                        seed=seed, callback=cb)
        sec = time.perf_counter() - t0
        e = sampled_energies(m, n=n_ruler)["sampled_tv"]
        rows.append([name, label, seed, m.report.steps_done, m.report.stopped_by, sec, e, e / peers["lbc"]["sampled_tv"],
                     sec / peers["lbc"]["seconds"]])
        print(rows[-1], flush=True)
    return rows


AVERAGES = (  # (label, EMA decay or None for the uniform mean, first step averaged)
    ("EMA 0.98 from step 600", 0.98, 600),
    ("EMA 0.99 from step 400", 0.99, 400),
    ("EMA 0.995 from step 400", 0.995, 400),
    ("uniform mean from step 700", None, 700),
)
"""Parameter averages kept beside the default TV fit (:func:`parameter_averages`)."""


@contextmanager
def parameter_averages(state: dict, averages=AVERAGES, scale: float = 1.0):
    """Within the block, every :class:`~vbc.training.optim.AdamLoop` also keeps averages of its
    parameters over the steps (each ``averages`` entry: an exponential moving average of the given
    decay, or the uniform mean, from its first step, ``scale`` times it); after the loop,
    ``state['averages']`` is {label: parameter list or None} and ``state['params']`` the loop's
    parameters (holding the kept best state)."""
    from vbc.training import optim

    saved = optim.AdamLoop.run

    def run(self, loss_fn):
        avg = {label: None for label, _, _ in averages}
        count = dict.fromkeys(avg, 0)

        def loss_and_average(step):
            with torch.no_grad():  # the parameters after step - 1
                cur = [p.detach() for p in self.params]
                for label, decay, first in averages:
                    if step - 1 < first * scale:
                        continue
                    count[label] += 1
                    if avg[label] is None:
                        avg[label] = [c.clone() for c in cur]
                    else:
                        torch._foreach_lerp_(avg[label], cur, (1 - decay) if decay else 1.0 / count[label])
            return loss_fn(step)

        report = saved(self, loss_and_average)
        state.update(averages=avg, params=self.params)
        return report

    optim.AdamLoop.run = run
    try:
        yield
    finally:
        optim.AdamLoop.run = saved


def averaging_levers(name: str, cage_f: str, mesh_f: str | None, quick: bool) -> list:
    """The default TV fit (seeds 0 and 1) and, from the same run, its parameters averaged over the
    steps (:data:`AVERAGES`): the ruler's TV of each, against LBC's."""
    import vbc
    from vbc.metrics import sampled_energies

    cage, mesh_v, n_ruler, peers = _case(name, cage_f, mesh_f, quick)
    rows = []
    for seed in (0, 1):
        state = {}
        t0 = time.perf_counter()
        with parameter_averages(state, scale=0.01 if quick else 1.0):
            m = vbc.fit(cage, mesh_vertices=mesh_v, energy="tv", preset="fast", seed=seed,
                        steps=30 if quick else None)
        sec = time.perf_counter() - t0
        kept_tv = sampled_energies(m, n=n_ruler)["sampled_tv"]
        kept = [p.detach().clone() for p in state["params"]]
        runs = [("default (the kept best state)", kept)] + list(state["averages"].items())
        for label, params in runs:
            if params is None:
                continue
            with torch.no_grad():
                for p, a in zip(state["params"], params):
                    p.copy_(a)
            e = kept_tv if params is kept else sampled_energies(m, n=n_ruler)["sampled_tv"]
            rows.append([name, label, seed, m.report.steps_done, m.report.stopped_by, sec, e, e / kept_tv,
                         e / peers["lbc"]["sampled_tv"], sec / peers["lbc"]["seconds"]])
            print(rows[-1], flush=True)
        with torch.no_grad():
            for p, a in zip(state["params"], kept):
                p.copy_(a)
    return rows


def write_averaging(rows: list, quick: bool) -> None:
    header = ["cage", "TV run", "seed", "steps", "stopped by", "wall s", "ruler TV", "ratio to the kept state",
              "ratio to LBC", "time / LBC's"]
    notes = (
        "Parameter averaging (a lever of the 'better estimators' kind: averaging the iterates averages out "
        "the batches' noise, as a larger batch would). One default TV fit per seed (plateau rule); beside it, "
        "in the same run, averages of all its parameters (hash table and MLP) over its steps: exponential "
        "moving averages and a uniform mean, each from the step named. The kept state is the default's "
        "(the best checkpoint). Wall s is the fit's (simplices + fit, the averaging included), one cage at "
        "a time in one process. Peers and ruler as bench/bench_convergence.md. Goal: ratio to LBC <= 1.02 "
        "with time / LBC's < 1.")
    _write("bench_levers_2d_averaging", "Parameter averaging in the default TV fit (2D)", header, rows, notes,
           quick, {7: ".4f", 8: ".3f"})


def write_estimators(rows: list, quick: bool) -> None:
    header = ["cage", "TV run", "seed", "steps", "stopped by", "wall s", "ruler TV", "ratio to LBC", "time / LBC's"]
    notes = (
        "Two estimator levers for 2D TV. Stratified batches: each fixed batch takes one sample from each run of "
        "n / b consecutive pool samples along a Morton curve, so every batch covers the cage evenly (the "
        "library's batches are uniform random subsets); the rest as the default. Smoothed TV: "
        "sum_i sqrt(|grad W_i|^2 + eps^2) - eps (unit frame), eps falling linearly from 0.3 to 0 over the first "
        "60% of a fixed 1,000 steps, against the default at the same 1,000 steps. Wall s = simplices + fit, one "
        "cage at a time in one process. Peers and ruler as bench/bench_convergence.md. Goal: ratio <= 1.02 "
        "with time / LBC's < 1.")
    _write("bench_levers_2d_estimators", "Stratified batches and smoothed TV (2D)", header, rows, notes, quick, 7)


def write_solvers(rows: list, prec_rows: list, quick: bool) -> None:
    header = ["cage", "energy", "run", "Adam steps", "L-BFGS energy evaluations", "wall s", "ruler energy",
              "ratio to peer", "time / LBC's"]
    notes = (
        "Quasi-Newton steps (issue 15 §1 names them as a lever): torch.optim.LBFGS with a strong Wolfe line "
        "search and 20 curvature pairs, each round 10 iterations on a fresh set of 20,000 interior samples with "
        "central differences along both axes (a deterministic objective per round; a fixed set overfits: on "
        "one set of 20,000 the set's own TV fell while the ruler's rose). Wall s = simplices + warm start + "
        "Adam + L-BFGS, seed 0, one cage at a time in one process. Peers and ruler as "
        "bench/bench_convergence.md. Goal: ratio <= 1.02 with time / LBC's < 1.")
    _write("bench_levers_2d_solvers", "Quasi-Newton steps against Adam (2D)", header, rows, notes, quick, 7)
    header = ["cage", "arithmetic", "step s (median)", "time / float32's", "relative error of the estimate",
              "cosine to float32's gradient"]
    notes = (
        "One training step of the default TV fit (estimate + parameter gradient; 3,000 samples, one random "
        "direction each, the same directions in every row) at the model after 300 default steps, seed 0; "
        "median of 6 timed repeats after one untimed. Autocast lowers the MLP's matrix products (the "
        f"coordinates' mixture stays float32); {_cpu_16_bit()}. The rounded rows keep float32 arithmetic and round the coordinates at the stencil "
        "points (what storing them in 16 bits would do), timed like the others. CPU only: no GPU was lent.")
    _write("bench_levers_2d_precision", "Lower precision in one training step (2D, CPU)", header, prec_rows, notes,
           quick)


def _cpu_16_bit() -> str:
    """What this CPU has for 16-bit arithmetic, from /proc/cpuinfo's flags (Linux)."""
    try:
        flags = set(next(ln for ln in open("/proc/cpuinfo") if ln.startswith("flags")).split(":", 1)[1].split())
    except (OSError, StopIteration):
        return "this CPU's instruction set was not read"
    has = [name for flag, name in (("avx512_bf16", "AVX-512 BF16"), ("amx_bf16", "AMX BF16"),
                                   ("avx512_fp16", "AVX-512 FP16"), ("amx_fp16", "AMX FP16")) if flag in flags]
    base = "AVX-512" if "avx512f" in flags else "AVX2" if "avx2" in flags else "no AVX2"
    return f"this CPU has {base}" + (f" and {', '.join(has)}" if has else ", no 16-bit matrix instructions")


RECIPES = (  # (label, fit settings over the default's, Dirichlet steps)
    ("warm start 300 x 1,000 samples, 200 steps, both axes, 2x the rate", dict(lr_factor=2), 200),
    ("warm start 300 x 1,000 samples, 170 steps, both axes, 3x the rate", dict(lr_factor=3), 170),
    ("warm start 300 x 1,000 samples, 130 steps of 8,000 samples, one random direction, 3x the rate",
     dict(preset="warm"), 130),  # the library's preset 'warm' (these settings, made a preset)
)
"""The nearest Dirichlet recipes, timed ``--repeats`` times against LBC."""


def recipe_repeats(name: str, cage_f: str, mesh_f: str | None, repeats: int, quick: bool) -> list:
    """Each recipe and LBC's set-up, one after the other ``repeats`` times in this process: the
    medians of both times and of their per-repeat ratio, and the ruler's Dirichlet (the fits are
    seeded, so every repeat gives the same model)."""
    import statistics

    import vbc
    from vbc.metrics import sampled_energies
    from vbc.training import get_preset

    from .bench_baselines import classical_peers

    cage, mesh_v, n_ruler, _ = _case(name, cage_f, mesh_f, quick, peers=False)
    fast = get_preset("fast")
    make = classical_peers(cage, quick, share_mesh=False)
    d_harm = sampled_energies(make["harmonic"](), n=n_ruler)["sampled_dirichlet"]
    rows = []
    for label, over, steps in RECIPES:
        steps = 10 if quick else steps
        if "preset" in over:
            base = get_preset(over["preset"])
            tc = replace(base.train2d, warm_steps=5) if quick else base.train2d
        else:
            base = fast
            tc = replace(fast.train2d, warm_start="harmonic", warm_steps=5 if quick else 300, warm_batch=1000,
                         fd="axes", lr=over["lr_factor"] * fast.train2d.lr,
                         warmup=min(fast.train2d.warmup, steps // 8))

        def lbc_then_recipe():
            """(LBC's set-up s, the recipe's fit s, its model)."""
            t0 = time.perf_counter()
            make["lbc"]()
            t1 = time.perf_counter()
            m = vbc.fit(cage, mesh_vertices=mesh_v, energy="dirichlet", preset=replace(base, train2d=tc),
                        steps=steps, seed=0)
            return t1 - t0, time.perf_counter() - t1, m

        if not rows:
            lbc_then_recipe()  # untimed warm-up of both (JIT compilation, caches)
        t_lbc, t_vbc, models = zip(*(lbc_then_recipe() for _ in range(repeats)))
        e = sampled_energies(models[-1], n=n_ruler)["sampled_dirichlet"]
        rows.append([name, label, repeats, statistics.median(t_lbc), statistics.median(t_vbc),
                     statistics.median([v / l for v, l in zip(t_vbc, t_lbc)]), min(t_vbc) / max(t_lbc),
                     max(t_vbc) / min(t_lbc), e / d_harm])
        print(rows[-1], flush=True)
    return rows


def write_recipes(rows: list, quick: bool) -> None:
    header = ["cage", "recipe", "repeats", "LBC s (median)", "VBC s (median)", "time / LBC's (median of the repeats)",
              "best case", "worst case", "ratio to harmonic"]
    notes = (
        "One untimed warm-up of both first (JIT compilation, caches). Each repeat: LBC's set-up (meshing + "
        "solve, its own mesh of h = 0.02), then the recipe's fit (simplices, harmonic warm start of 300 "
        "regression steps of 1,000 samples, the Dirichlet steps: central differences along both axes on the "
        "default's 3,000 samples, or along one random direction per sample), one after the other in one "
        "process. Best / worst case: the fastest VBC over the slowest LBC, and the other way round. Ruler as "
        "bench/bench_convergence.md. Goal: ratio to harmonic <= 1.02 with time / LBC's < 1.")
    _write("bench_levers_2d_recipe", "The nearest 2D Dirichlet recipes against LBC's time, repeated", header, rows,
           notes, quick, ratio_col=8)


def main(cases: list[str] | None = None, quick: bool = False, variance_only: bool = False,
         repeats: int = 5, recipes_only: bool = False, solvers_only: bool = False,
         estimators_only: bool = False, averaging_only: bool = False, levers_only: bool = False) -> None:
    """Every table, or only the ones asked for (``variance_only``, ``recipes_only``,
    ``solvers_only``, ``estimators_only``, ``averaging_only``, ``levers_only``: the main table)."""
    only = [k for k, on in (("variance", variance_only), ("recipes", recipes_only), ("solvers", solvers_only),
                            ("estimators", estimators_only), ("averaging", averaging_only),
                            ("levers", levers_only)) if on]
    parts = set(only or ("recipes", "levers", "variance", "solvers", "estimators", "averaging"))
    rows, var_rows, rec_rows, sol_rows, prec_rows, est_rows, avg_rows = [], [], [], [], [], [], []
    for name, cage_f, mesh_f in CASES:
        if (cases and name not in cases) or not (DATA / cage_f).exists() or not cage_f.startswith("2d/"):
            continue
        if "recipes" in parts:
            rec_rows += recipe_repeats(name, cage_f, mesh_f, 2 if quick else repeats, quick)
        if "levers" in parts:
            rows += run_cage(name, cage_f, mesh_f, quick)
        if "variance" in parts:
            var_rows += gradient_variance(name, cage_f, mesh_f, quick)
        if "solvers" in parts:
            sol_rows += solver_levers(name, cage_f, mesh_f, quick)
            prec_rows += precision_levers(name, cage_f, quick)
        if "estimators" in parts:
            est_rows += estimator_levers(name, cage_f, mesh_f, quick)
        if "averaging" in parts:
            avg_rows += averaging_levers(name, cage_f, mesh_f, quick)
    if rec_rows:
        write_recipes(rec_rows, quick)
    if var_rows:
        write_variance(var_rows, quick)
    if sol_rows:
        write_solvers(sol_rows, prec_rows, quick)
    if est_rows:
        write_estimators(est_rows, quick)
    if avg_rows:
        write_averaging(avg_rows, quick)
    if not rows:
        return
    header = ["cage", "energy", "lever", "steps", "stopped by", "wall s", "ruler energy", "ratio to peer",
              "time / LBC's"]
    notes = (
        "Peers and ruler as bench/bench_convergence.md (LBC for TV, harmonic coordinates for Dirichlet, "
        "each on its own mesh of h = 0.02; 200k ruler points, h = 2.5e-3). Wall s = simplices + warm start "
        "+ fit, seed 0, one cage at a time in one process. TV runs stop by the default's plateau rule; "
        "Dirichlet runs start from the harmonic warm start (200 regression steps of the fit's batch unless "
        "the lever says otherwise, at the run's rate) and run the fixed number of steps. "
        "Goal: ratio <= 1.02 with time / LBC's < 1.")
    _write("bench_levers_2d", "2D levers measured side by side (TV and Dirichlet against the classical peers)",
           header, rows, notes, quick, 7, " QUICK run (30 steps at most, 5k ruler points): not for quoting.")


if __name__ == "__main__":
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--cases", nargs="*", help="only these 2D cages (woody gecko)")
    ap.add_argument("--quick", action="store_true", help="a few steps, small ruler: checks the script")
    ap.add_argument("--variance-only", action="store_true", help="only the control variate's variance table")
    ap.add_argument("--recipes-only", action="store_true", help="only the repeated recipe timings")
    ap.add_argument("--solvers-only", action="store_true",
                    help="only the quasi-Newton and lower-precision tables")
    ap.add_argument("--estimators-only", action="store_true",
                    help="only the stratified-batch and smoothed-TV table")
    ap.add_argument("--averaging-only", action="store_true",
                    help="only the parameter-averaging table (about 3 min per cage)")
    ap.add_argument("--levers-only", action="store_true", help="only the main table (bench/bench_levers_2d.md)")
    ap.add_argument("--repeats", type=int, default=5, help="repeats of each recipe against LBC (default 5)")
    a = ap.parse_args()
    main(a.cases, a.quick, a.variance_only, a.repeats, a.recipes_only, a.solvers_only, a.estimators_only,
         a.averaging_only, a.levers_only)
