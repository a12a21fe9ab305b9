"""The pair memo of training (vbc.training.samples), measured side by side.

Each training step locates the virtual simplices around every stencil point; the pairs depend
only on the points. The fit cycles through fixed batches of its sample pool, and a random
finite-difference direction is row (epoch mod d) of each sample's own random orthonormal frame,
so the same stencils recur every d epochs and their pairs are located once and kept
(:class:`~vbc.training.samples.PairMemo`, 1 GiB at most).

Two tables, one cage at a time in one process:

- ``bench/bench_pair_memo.md``: the default fit (preset 'fast', plateau rule, seed 0) with the
  memo and without (``memo_bytes=0``), alternating, ``--repeats`` times after an untimed warm-up
  of both: median wall s of the training loop, their ratio, the memo's size, and the ruler energy
  of both models (the steps are the same either way, so the two models are identical).
- ``bench/bench_pair_memo_directions.md``: what the direction rule does to quality, the default
  fit with three rules, seeds 0 and 1: a fresh random direction per sample and step (the old rule,
  nothing recurs), one fixed random direction per sample (recurs every epoch), and the frame rows
  (the library's rule).

Run: ``.venv/bin/python -m bench.bench_pair_memo [--cases woody gecko horse] [--quick]
[--repeats 2] [--timing-only]`` (21-35 min for the four cages).
"""
from __future__ import annotations

import argparse
import importlib
import statistics
import time

import torch

from vbc.training.samples import PAIR_MEMO_BYTES

from .bench_convergence import RULER, selected_cases
from .common import DATA, write_table

F = importlib.import_module("vbc.training.fit")  # the package's ``fit`` is the function


class _Recorder(F.PairMemo):
    """The fit's memo, kept for its counters."""

    last = None

    def __init__(self, *a, **kw):
        super().__init__(*a, **kw)
        _Recorder.last = self


def _setup(name: str, cage_f: str, mesh_f: str | None):
    import vbc
    from vbc.simplices.virtual import build_virtual_simplices
    from vbc.training import get_preset

    cage = vbc.read_cage(DATA / cage_f)
    mesh_v = None
    if mesh_f and (DATA / mesh_f).exists():
        mesh_v = vbc.read_mesh(DATA / mesh_f).V[:, :cage.dim]
    ps = get_preset("fast")
    vs = build_virtual_simplices(cage, mesh_v, max_per_vertex=ps.max_per_vertex(cage.dim), seed=0)
    return cage, vs, ps


def _fit(vs, ps, energy: str, seed: int, quick: bool, memo_bytes: int = PAIR_MEMO_BYTES):
    from vbc.field.model import VBCModel

    tc = ps.train(vs.cage.dim)
    if quick:
        tc = tc.with_overrides(steps=40, stop="fixed")
    m = VBCModel(vs, ps.field, seed=seed)
    t = time.perf_counter()
    rep = F.train(m, energy, tc, seed=seed, memo_bytes=memo_bytes)
    return m, rep, time.perf_counter() - t


def timing(name: str, cage_f: str, mesh_f: str | None, repeats: int, quick: bool) -> list:
    from vbc.metrics import sampled_energies

    cage, vs, ps = _setup(name, cage_f, mesh_f)
    n_ruler = 5_000 if quick else 200_000
    rows = []
    saved, F.PairMemo = F.PairMemo, _Recorder
    try:
        for energy in ("tv", "dirichlet"):
            _fit(vs, ps, energy, 0, quick)  # untimed warm-up (JIT compilation, caches)
            t = {"memo": [], "none": []}
            for _ in range(repeats):
                m1, r1, t1 = _fit(vs, ps, energy, 0, quick)
                memo = _Recorder.last
                m0, r0, t0 = _fit(vs, ps, energy, 0, quick, memo_bytes=0)
                t["memo"].append(t1)
                t["none"].append(t0)
            e1 = sampled_energies(m1, n=n_ruler)[RULER[energy]]
            e0 = sampled_energies(m0, n=n_ruler)[RULER[energy]]
            same = all(torch.equal(a, b) for a, b in zip(m1.parameters(), m0.parameters()))
            med1, med0 = statistics.median(t["memo"]), statistics.median(t["none"])
            rows.append([name, energy, r1.steps_done, r1.stopped_by, repeats, med0, med1, med1 / med0,
                         min(t["memo"]) / max(t["none"]), max(t["memo"]) / min(t["none"]),
                         memo.used / 2 ** 20, f"{memo.hits} / {memo.hits + memo.misses}", e0, e1,
                         "yes" if same else "NO"])
            print(rows[-1], flush=True)
    finally:
        F.PairMemo = saved
    return rows


class _DirectionRule:
    """Within the block, training batches use ``rule``'s directions: 'fresh' (drawn anew each
    step, no memo), 'fixed' (the frame row of the batch's first epoch, every epoch) or 'frames'
    (the library's)."""

    def __init__(self, rule: str):
        self.rule, self.saved, self.first, self.gen = rule, None, {}, torch.Generator().manual_seed(99)

    def __enter__(self):
        self.saved = saved = F.energy_of

        def energy_of(model, energy, x, tc, key=None, directions=None, memo=None, **kw):
            if directions is not None and self.rule == "fresh":
                directions, memo, kw["generator"] = None, None, self.gen
            elif directions is not None and self.rule == "fixed":
                directions = self.first.setdefault(key[1], directions)
            return saved(model, energy, x, tc, key=key, directions=directions, memo=memo, **kw)

        F.energy_of = energy_of
        return self

    def __exit__(self, *exc):
        F.energy_of = self.saved


def directions(name: str, cage_f: str, mesh_f: str | None, quick: bool) -> list:
    from vbc.metrics import sampled_energies

    cage, vs, ps = _setup(name, cage_f, mesh_f)
    n_ruler = 5_000 if quick else 200_000
    rows = []
    for energy in ("tv", "dirichlet"):
        for seed in (0, 1):
            vals = {}
            for rule in ("fresh", "fixed", "frames"):
                with _DirectionRule(rule):
                    m, rep, _ = _fit(vs, ps, energy, seed, quick)
                vals[rule] = (sampled_energies(m, n=n_ruler)[RULER[energy]], rep.steps_done)
            rows.append([name, energy, seed] + [x for r in ("fresh", "fixed", "frames") for x in vals[r]]
                        + [vals["fixed"][0] / vals["fresh"][0], vals["frames"][0] / vals["fresh"][0]])
            print(rows[-1], flush=True)
    return rows


def main(cases: list[str] | None = None, quick: bool = False, repeats: int = 2, timing_only: bool = False) -> None:
    t_rows, d_rows = [], []
    for name, cage_f, mesh_f in selected_cases(cases):
        t_rows += timing(name, cage_f, mesh_f, 1 if quick else repeats, quick)
        if not timing_only and cage_f.startswith("2d/"):
            d_rows += directions(name, cage_f, mesh_f, quick)
    sfx = "_quick" if quick else ""
    qn = " QUICK run (40 steps, 5k ruler points): not for quoting." if quick else ""
    write_table(f"bench_pair_memo{sfx}", "Training with and without the pair memo (same steps, same models)",
                ["cage", "energy", "steps", "stopped by", "repeats", "s without memo (median)", "s with memo (median)",
                 "ratio (median)", "best case", "worst case", "memo MiB", "lookups hit", "ruler without",
                 "ruler with", "same parameters"], t_rows,
                "Default preset 'fast', seed 0, CPU; s = the training loop (vbc.training.train: sample pool, "
                "steps, checkpoints; the simplices are built once before). Alternating with / without after an "
                "untimed warm-up of both. Best / worst case: the fastest run with the memo over the slowest "
                "without, and the other way round. Ruler: vbc.metrics.sampled_energies (200k points), as "
                "bench/bench_convergence.md." + qn)
    if d_rows:
        write_table(f"bench_pair_memo_directions{sfx}", "The direction rule and the quality of the default fit",
                    ["cage", "energy", "seed", "fresh: ruler", "fresh: steps", "one fixed: ruler",
                     "one fixed: steps", "frame rows: ruler", "frame rows: steps", "one fixed / fresh",
                     "frame rows / fresh"], d_rows,
                    "Default preset 'fast' (plateau rule), fixed batches of the sample pool in all three. fresh: a "
                    "new random direction per sample every step (nothing recurs, no memo); one fixed: each "
                    "sample keeps one random direction; frame rows: direction (epoch mod d) of each sample's "
                    "random orthonormal frame (the library's rule). Ruler as bench/bench_convergence.md." + qn)


if __name__ == "__main__":
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--cases", nargs="*", help="only these cages (woody gecko horse armadillo)")
    ap.add_argument("--quick", action="store_true", help="40 steps, small ruler: checks the script")
    ap.add_argument("--repeats", type=int, default=2, help="timed repeats of each fit (default 2)")
    ap.add_argument("--timing-only", action="store_true", help="only the with / without table")
    a = ap.parse_args()
    main(a.cases, a.quick, a.repeats, a.timing_only)
