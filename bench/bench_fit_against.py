"""A seeded fit and inference, this tree against an earlier commit, side by side
(bench/bench_fit_against_REV.md).

Each side (this tree's ``src``, and commit REV's from ``git archive``) runs in fresh subprocesses
with its own empty numba cache (``NUMBA_CACHE_DIR``, one per side and cage: 2D and 3D fits share
their kernels), the sides taking turns: the first turn of a side compiles its kernels, every later turn loads them from that cache, as a user's first and
later runs do. Each turn builds the cage's simplices, fits the default preset for a fixed number
of steps (seed 0) and evaluates 100,000 interior points (seeded) five times. The table gives, per
side, the medians of the cached turns (training loop and inference), whether the fit's
parameters came out bitwise the same in the compiling turn as in the cached ones (a seeded fit
should not depend on whether its kernels were compiled or loaded; ``vbc.kernel_flags``), and
whether the two sides' cached fits are bitwise the same model (a change meant to be speed only).
Tables go to ``bench/bench_fit_against_REV.md`` (and ``.json``), one per commit compared with.

Run: ``.venv/bin/python -m bench.bench_fit_against --against REV [--cases woody horse]
[--repeats 3] [--steps2d 400] [--steps3d 300]`` (about 10 min for two cages and 3 cached turns).
"""
from __future__ import annotations

import argparse
import json
import os
import statistics
import subprocess
import sys
import tempfile
from pathlib import Path

from .bench_convergence import selected_cases
from .common import BENCH, DATA, machine, rev_src

CHILD = r"""
import hashlib, json, sys, time
import numpy as np
import vbc
from vbc.field.model import VBCModel
from vbc.simplices.virtual import build_virtual_simplices
from vbc.training import get_preset, train

cage = vbc.read_cage(sys.argv[1])
steps = int(sys.argv[2])
ps = get_preset("fast")
vs = build_virtual_simplices(cage, max_per_vertex=ps.max_per_vertex(cage.dim), seed=0)
tc = ps.train(cage.dim).with_overrides(steps=steps, stop="fixed")
model = VBCModel(vs, ps.field, seed=0)
t = time.perf_counter()
train(model, "tv", tc, seed=0, quiet=True)
train_s = time.perf_counter() - t
h = hashlib.sha256()
for p in model.parameters():
    h.update(p.detach().cpu().numpy().tobytes())
rng = np.random.default_rng(0)
lo, hi = cage.V.min(0), cage.V.max(0)
X = lo + (hi - lo) * rng.random((400_000, cage.dim))
X = X[cage.contains(X)][:100_000]
model(X[:1000])
times = []
for _ in range(5):
    t = time.perf_counter()
    W = model(X)
    times.append(time.perf_counter() - t)
print(json.dumps(dict(train_s=train_s, infer_s=sorted(times)[2],
                      params=h.hexdigest(), points=len(X))))
"""


def against(rev: str, cases: list[str] | None, repeats: int, steps2d: int, steps3d: int) -> None:
    runs: dict = {}
    picked = selected_cases(cases)
    steps = {name: steps2d if cage_f.startswith("2d/") else steps3d for name, cage_f, _ in picked}
    with tempfile.TemporaryDirectory() as tmp:
        sides = {rev: rev_src(rev, Path(tmp)), "this tree": BENCH.parent / "src"}
        for turn in range(repeats + 1):
            for name, cage_f, _ in picked:
                for side, src in sides.items():
                    env = {**os.environ, "PYTHONPATH": str(src),
                           "NUMBA_CACHE_DIR": str(Path(tmp) / f"cache-{name}-{list(sides).index(side)}")}
                    out = subprocess.run([sys.executable, "-c", CHILD, str(DATA / cage_f), str(steps[name])], env=env,
                                         capture_output=True, text=True, check=True).stdout
                    r = json.loads([ln for ln in out.splitlines() if ln.startswith("{")][-1])
                    runs.setdefault((name, side), []).append(r)
                    print(name, side, "compiling" if turn == 0 else "cached", r, flush=True)
    lines = ["# A seeded fit and inference: this tree against an earlier commit, side by side", "",
             f"Machine: {machine()}. `python -m bench.bench_fit_against --against {rev} --repeats {repeats}`: fresh subprocesses, the "
             f"sides taking turns, each with its own numba cache: one compiling turn, then {repeats} cached "
             f"turns; medians of the cached turns. Default preset 'fast', TV, seed 0, fixed steps ({steps2d} in "
             f"2D, {steps3d} in 3D); inference: 100,000 seeded interior points, median of 5 calls.", "",
             f"| cage | steps | train (s), {rev} | train (s), this tree | ratio | inference (s), {rev} | "
             f"inference (s), this tree | ratio | same fit compiled / cached, {rev} | same fit compiled / cached, "
             f"this tree | same fit as {rev} |",
             "|---|---|---|---|---|---|---|---|---|---|---|"]
    for name, _, _ in picked:
        a, b = runs[name, rev], runs[name, "this tree"]
        med = [statistics.median(r[k] for r in s[1:]) for s in (a, b) for k in ("train_s", "infer_s")]
        same = ["yes" if len({r["params"] for r in s}) == 1 else "NO" for s in (a, b)]
        alike = "yes" if {r["params"] for r in a[1:]} == {r["params"] for r in b[1:]} else "no"
        lines.append(f"| {name} | {steps[name]} | {med[0]:.2f} | {med[2]:.2f} | {med[2] / med[0]:.2f} | {med[1]:.3f} | "
                     f"{med[3]:.3f} | {med[3] / med[1]:.2f} | {same[0]} | {same[1]} | {alike} |")
    (BENCH / f"bench_fit_against_{rev}.md").write_text("\n".join(lines) + "\n")
    (BENCH / f"bench_fit_against_{rev}.json").write_text(
        json.dumps({f"{k[0]} | {k[1]}": v for k, v in runs.items()}, indent=1) + "\n")


if __name__ == "__main__":
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--against", metavar="REV", required=True, help="the commit to compare with")
    ap.add_argument("--cases", nargs="*", help="only these cages (woody gecko horse armadillo; default woody horse)")
    ap.add_argument("--repeats", type=int, default=3, help="cached turns per side (default 3)")
    ap.add_argument("--steps2d", type=int, default=400)
    ap.add_argument("--steps3d", type=int, default=300)
    a = ap.parse_args()
    against(a.against, a.cases or ["woody", "horse"], a.repeats, a.steps2d, a.steps3d)
