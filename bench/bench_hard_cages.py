"""Round and clustered cages: the simplex build where every vertex pair is an edge (issue 15, §2).

bench_scale's cages are decimated real meshes. A round or convex cage is harder for the search:
every vertex pair is a valid edge, and a point deep inside lies in millions of candidates at its
closest vertex. Clustered vertices are harder for the walk: one vertex far from a dense cluster
shares each long edge with 10^5 candidates. Cages (seeded, made here):

- 3D sphere: an icosphere (5 subdivisions) decimated with fast-simplification to about K vertices;
- 3D cap cluster: K points on the unit sphere, 90% of them in a 10-degree cap, and their convex hull;
- 2D circle: K points evenly on a circle;
- 2D arc cluster: K points on a circle, 90% of them in a 5-degree arc.

Per cage, in one fresh subprocess (numba's kernels loaded first by building a small cage): the
build's time (the search for the pruned set and all of it), peak RSS, the kept simplices and
the interior samples left uncovered; a build still running after ``TIMEOUT`` s is stopped. The 3D
cages are then fit with the default preset (TV, its stopping rule), as the floor asks of a
450-vertex cage (<= 5 min), within ``FIT_TIMEOUT`` s more.

``python -m bench.bench_hard_cages``

``python -m bench.bench_hard_cages --against REV [--cages "3D cap cluster,..."] [--repeats N]``:
the builds only (no fits), this tree's ``src`` against commit REV's (``git archive``), each side
in fresh subprocesses taking turns N times (default 3), so both see the same state of a noisy
machine; medians and their ratio go to ``bench/bench_hard_cages_against.md``.
"""
from __future__ import annotations

import json
import os
import statistics
import subprocess
import sys
import tempfile
from pathlib import Path

from bench.common import BENCH, machine, rev_src

CAGES = [("3D sphere", 450), ("3D cap cluster", 450), ("2D circle", 1000), ("2D arc cluster", 1000)]
TIMEOUT = 600
"""Seconds per build (its subprocess is stopped then, and the table says so)."""
FIT_TIMEOUT = 600
"""Seconds more for a 3D cage's fit."""

CHILD = r"""
import json, resource, sys, time
import numpy as np
import vbc
from vbc.simplices import build_virtual_simplices

def make(kind, K):
    if kind == "3D sphere":
        import fast_simplification as fs, trimesh
        s = trimesh.creation.icosphere(5)
        v, f = fs.simplify(s.vertices, s.faces, target_reduction=1 - K / len(s.vertices))
        return vbc.make_cage(v, f)
    if kind == "3D cap cluster":
        import trimesh
        rng = np.random.default_rng(0)
        P = rng.standard_normal((K, 3)); P /= np.linalg.norm(P, axis=1, keepdims=True)
        m = int(0.9 * K)
        th = np.arccos(1 - rng.random(m) * (1 - np.cos(np.deg2rad(10)))); ph = rng.random(m) * 2 * np.pi
        P[:m] = np.c_[np.sin(th) * np.cos(ph), np.sin(th) * np.sin(ph), np.cos(th)]
        h = trimesh.convex.convex_hull(P)
        return vbc.make_cage(h.vertices, h.faces)
    m = int(0.9 * K) if kind == "2D arc cluster" else 0
    a = np.linspace(0, 2 * np.pi, K, endpoint=False) if not m else np.r_[
        np.linspace(0, np.deg2rad(5), m, endpoint=False), np.linspace(np.deg2rad(5), 2 * np.pi, K - m, endpoint=False)]
    return vbc.make_cage(np.c_[np.cos(a), np.sin(a)])

kind, K = sys.argv[1], int(sys.argv[2])
build_virtual_simplices(make(kind.split()[0] + " circle" if kind.startswith("2D") else "3D sphere", 40), seed=0)  # warm-up
cage = make(kind, K)
t = time.perf_counter()
vs = build_virtual_simplices(cage, seed=0)
s = vs.stats
print(json.dumps(dict(cage=kind, K=cage.n_vertices, build_s=time.perf_counter() - t, search_s=s.search_seconds,
                      kept=s.used, uncovered=s.uncoverable_points,
                      rss_mb=resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024)), flush=True)
if cage.dim == 3 and sys.argv[3:] != ["nofit"]:
    from vbc.field.model import VBCModel
    from vbc.training import DEFAULT_PRESET, get_preset, train
    ps = get_preset(DEFAULT_PRESET)
    t = time.perf_counter()
    rep = train(VBCModel(vs, ps.field, seed=0), "tv", ps.train(3), seed=0, quiet=True)
    print(json.dumps(dict(fit_s=time.perf_counter() - t, fit_steps=rep.steps_done, stopped_by=rep.stopped_by)))
"""


def main(quick: bool = False) -> None:
    """``quick``: the 2D circle only (checks the script; its table is not for quoting)."""
    rows = []
    for kind, K in ([c for c in CAGES if c[0] == "2D circle"] if quick else CAGES):
        limit = TIMEOUT + (FIT_TIMEOUT if kind.startswith("3D") else 0)
        try:
            out = subprocess.run([sys.executable, "-c", CHILD, kind, str(K)], capture_output=True, text=True,
                                 check=True, timeout=limit).stdout
        except subprocess.TimeoutExpired as e:  # the build's line, if it finished before the fit's time ran out
            out = e.stdout.decode() if isinstance(e.stdout, bytes) else (e.stdout or "")
        lines = [json.loads(ln) for ln in out.strip().splitlines() if ln.startswith("{")]
        if lines and "build_s" in lines[0] and lines[0]["build_s"] <= TIMEOUT:
            rows.append({**lines[0], **(lines[1] if len(lines) > 1 else dict(fit_s=None) if kind.startswith("3D") else {})})
        else:
            rows.append(dict(cage=kind, K=K, build_s=None))
        print(rows[-1], flush=True)
    _write(rows, "bench_hard_cages_quick" if quick else "bench_hard_cages")


def _write(rows: list[dict], name: str = "bench_hard_cages") -> None:
    """The table and its JSON (``python -c "from bench.bench_hard_cages import *; ..."`` re-renders)."""
    lines = ["# Simplex build on round and clustered cages", "",
             f"Machine: {machine()}. One build per cage (`python -m bench.bench_hard_cages`); seeded cages, "
             "see the module docstring. Floors (issue 15): 3D K = 450 in <= 60 s and <= 4 GB, and a fit in <= 5 min "
             "with the default preset; 2D K = 1,000 in <= 30 s.",
             "", "| cage | K | build (s) | of it, search (s) | peak RSS (MB) | kept simplices | uncovered samples | "
             "fit, default preset (s) | fit steps |",
             "|---|---|---|---|---|---|---|---|---|"]
    lines += [f"| {r['cage']} | {r['K']} | {r['build_s']:.1f} | {r['search_s']:.1f} | {r['rss_mb']:.0f} | {r['kept']} | "
              f"{r['uncovered']} | {_fit(r)} |" if r["build_s"] is not None else
              f"| {r['cage']} | {r['K']} | not done in {TIMEOUT} s | | | | | | |" for r in rows]
    (BENCH / f"{name}.md").write_text("\n".join(lines) + "\n")
    (BENCH / f"{name}.json").write_text(json.dumps(rows, indent=1) + "\n")


def against(rev: str, cages: list[str], repeats: int = 3) -> None:
    """This tree's build against commit ``rev``'s on ``cages`` (names of :data:`CAGES`), turn by
    turn; writes ``bench/bench_hard_cages_against.md`` (see the module docstring)."""
    sizes = dict(CAGES)
    times: dict = {}
    kept: dict = {}
    with tempfile.TemporaryDirectory() as tmp:
        sides = {rev: rev_src(rev, Path(tmp)), "this tree": BENCH.parent / "src"}
        for _ in range(repeats):
            for kind in cages:
                for side, src in sides.items():
                    env = {**os.environ, "PYTHONPATH": str(src)}
                    out = subprocess.run([sys.executable, "-c", CHILD, kind, str(sizes[kind]), "nofit"], env=env,
                                         capture_output=True, text=True, check=True, timeout=TIMEOUT).stdout
                    r = json.loads([ln for ln in out.splitlines() if ln.startswith("{")][0])
                    times.setdefault((kind, side), []).append(r["build_s"])
                    kept[kind, side] = r["kept"]
                    sizes[kind] = r["K"]  # the cage's own vertex count (the decimation's may differ)
                    print(kind, side, f"{r['build_s']:.1f} s", r["kept"], flush=True)
    lines = ["# Simplex build: this tree against an earlier commit, side by side", "",
             f"Machine: {machine()}. `python -m bench.bench_hard_cages --against {rev}`: each build in a fresh "
             f"subprocess, the two sides taking turns, {repeats} times; medians.", "",
             f"| cage | K | build (s), {rev} | build (s), this tree | ratio | kept, {rev} | kept, this tree |",
             "|---|---|---|---|---|---|---|"]
    for kind in cages:
        a, b = (statistics.median(times[kind, s]) for s in sides)
        lines.append(f"| {kind} | {sizes[kind]} | {a:.1f} | {b:.1f} | {b / a:.2f} | {kept[kind, rev]} | "
                     f"{kept[kind, 'this tree']} |")
    (BENCH / "bench_hard_cages_against.md").write_text("\n".join(lines) + "\n")


def _fit(r: dict) -> str:
    """The fit's two cells: 2D cages are not fit here; a fit past its time says so."""
    if "fit_s" not in r:
        return "(2D: not fit here) |"
    if r["fit_s"] is None:
        return f"not done in {FIT_TIMEOUT} s |"
    return f"{r['fit_s']:.0f} | {r['fit_steps']} ({r['stopped_by']})"


if __name__ == "__main__":
    import argparse

    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--quick", action="store_true", help="the 2D circle only (checks the script)")
    ap.add_argument("--against", metavar="REV", help="builds only, this tree against commit REV, side by side")
    ap.add_argument("--cages", default="3D cap cluster", help="with --against: comma-separated names of CAGES")
    ap.add_argument("--repeats", type=int, default=3, help="with --against: turns per side")
    args = ap.parse_args()
    if args.against:
        against(args.against, [c.strip() for c in args.cages.split(",")], args.repeats)
    else:
        main(quick=args.quick)
