"""Speed of this tree against an earlier commit, side by side: is there a regression?

Checks out ``--base`` (a commit) into a temporary git worktree and runs the same probe in both
trees, alternating (base, this, base, this, ...) in fresh processes so that machine noise falls on
both alike. The probe times what bench_model and bench_deform time, on shorter runs: default-
preset training steps on woody (2D) and the horse (3D), inference of 2,000 points on the fitted
models, and MVC binding and per-frame deformation of the horse mesh. The table gives the median
of each side and the ratio this / base (> 1: slower).

Run: ``.venv/bin/python -m bench.bench_regression --base 819cb4b [--rounds 3]``.
"""
from __future__ import annotations

import argparse
import json
import os
import subprocess
import sys
import tempfile
from pathlib import Path

import numpy as np

from .common import DATA, write_table

ROOT = Path(__file__).resolve().parents[1]

PROBE = r'''
import io, json, sys, tempfile, time, contextlib
from pathlib import Path
import numpy as np
DATA = Path(sys.argv[1])
from vbc.cli import main
from vbc.field.model import load_model
from vbc.geometry import read_cage, read_mesh, sample_inside

def med(f, n):
    f()
    ts = []
    for _ in range(n):
        t = time.perf_counter(); f(); ts.append(time.perf_counter() - t)
    return float(np.median(ts))

out = {}
tmp = Path(tempfile.mkdtemp())
for name, cage, mesh, steps in (("woody", "2d/woody_cage.txt", None, 400),
                                ("horse", "3d/horse_cage.obj", "3d/horse_mesh.obj", 150)):
    args = ["fit", str(DATA / cage), "--steps", str(steps), "--json", "-o", str(tmp / f"{name}.vbc")]
    if mesh:
        args += ["--mesh", str(DATA / mesh)]
    buf = io.StringIO()
    with contextlib.redirect_stdout(buf):
        rc = main(args)
    rep = json.loads(buf.getvalue())
    out[f"fit {name}: ms per step"] = 1e3 * rep["train_seconds"] / steps
    m = load_model(tmp / f"{name}.vbc")
    c = m.cage
    X = c.norm.from_unit(sample_inside(c, 2000, np.random.default_rng(7)))
    out[f"infer {name}: ms per 2,000 points"] = 1e3 * med(lambda: m(X), 15)
from vbc.applications import bind
from vbc.baselines.mvc import MeanValueCoordinates
cage = read_cage(DATA / "3d/horse_cage.obj")
mesh = read_mesh(DATA / "3d/horse_mesh.obj")
t = time.perf_counter(); b = bind(MeanValueCoordinates(cage), mesh.V); out["bind horse (MVC): s"] = time.perf_counter() - t
Vd = read_mesh(DATA / "3d/horse_cage_deformed_1.obj").V
out["deform horse: ms per frame"] = 1e3 * med(lambda: b.deform(Vd, check=False), 50)
print("PROBE " + json.dumps(out))
'''


def _probe(src: Path) -> dict:
    env = {**os.environ, "PYTHONPATH": str(src)}
    r = subprocess.run([sys.executable, "-c", PROBE, str(DATA)], env=env, capture_output=True, text=True,
                       cwd=tempfile.gettempdir())
    line = [ln for ln in r.stdout.splitlines() if ln.startswith("PROBE ")]
    if r.returncode != 0 or not line:
        raise SystemExit(f"probe failed in {src}:\n{r.stderr[-3000:]}")
    return json.loads(line[-1][6:])


def main(base: str, rounds: int) -> None:
    with tempfile.TemporaryDirectory() as tmp:
        wt = Path(tmp) / "base"
        subprocess.run(["git", "-C", str(ROOT), "worktree", "add", "--detach", str(wt), base],
                       check=True, capture_output=True)
        try:
            runs = {"base": [], "this": []}
            for k in range(rounds + 1):  # round 0 fills each tree's numba cache and is dropped
                for side, src in (("base", wt / "src"), ("this", ROOT / "src")):
                    r = _probe(src)
                    print(side, k, r, flush=True)
                    if k:
                        runs[side].append(r)
        finally:
            subprocess.run(["git", "-C", str(ROOT), "worktree", "remove", "--force", str(wt)], capture_output=True)
    rows = []
    for key in runs["base"][0]:
        b = float(np.median([r[key] for r in runs["base"]]))
        t = float(np.median([r[key] for r in runs["this"]]))
        rows.append([key, b, t, t / b])
    head = subprocess.run(["git", "-C", str(ROOT), "rev-parse", "--short", "HEAD"], capture_output=True,
                          text=True).stdout.strip()
    notes = (f"base = {base}, this = {head} (plus uncommitted changes, if any); {rounds} rounds after a "
             "dropped warm-up round (numba compilation), each a fresh process per side, alternating; medians. Fit: default preset, woody 400 steps, horse "
             "150 steps (the horse with its mesh). Inference: 2,000 interior points, median of 15 calls. "
             "Deform: 48,485 horse vertices, MVC binding, median of 50 frames.")
    write_table("bench_regression", "Speed against an earlier commit (side by side)",
                ["measure", "base", "this", "this / base"], rows, notes, extra={"runs": runs})


if __name__ == "__main__":
    ap = argparse.ArgumentParser()
    ap.add_argument("--base", default="819cb4b")
    ap.add_argument("--rounds", type=int, default=3)
    a = ap.parse_args()
    main(a.base, a.rounds)
