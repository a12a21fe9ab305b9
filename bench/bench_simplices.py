"""Virtual-simplex construction and point location (issue: foundation).

Construction time and peak memory of build_virtual_simplices (enumeration + pruning + coverage)
for woody, gecko, horse and armadillo, with the paper's Table 2 counts beside ours; point
location of 15,000 points against the armadillo's kept simplices, grid vs brute force.
Each construction runs in a fresh subprocess so that its peak memory (ru_maxrss) is its own;
numba's compile cache is warmed first so compile time is not counted.
"""
from __future__ import annotations

import json
import subprocess
import sys

from bench.common import DATA, median_time, write_table

PAPER = {"woody": (26, 2600, 738, 403), "gecko": (34, 5984, 388, 388),
         "horse": (51, 249900, 3247, 1072), "armadillo": (110, 5773185, 56438, 4153)}
CAGES = {"woody": ("2d/woody_cage.txt", "2d/woody_mesh.obj"), "gecko": ("2d/gecko_cage.txt", None),
         "horse": ("3d/horse_cage.obj", "3d/horse_mesh.obj"),
         "armadillo": ("3d/armadillo_cage.obj", "3d/armadillo_mesh.obj")}

_CHILD = r"""
import json, resource, sys, time
from vbc.geometry import read_cage, read_mesh
from vbc.simplices import build_virtual_simplices, interior_simplices
from vbc.simplices.prune import min_longest_edge
cage = read_cage(sys.argv[1]); mv = read_mesh(sys.argv[2]).V if sys.argv[2] != "-" else None
t = time.perf_counter(); vs = build_virtual_simplices(cage, mv); dt = time.perf_counter() - t
s = vs.stats.as_dict(); s["build_seconds"] = dt
s["peak_mb"] = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024
# what the search saves: the full enumeration (the interior count of Table 2) and pruning it
t = time.perf_counter(); en = interior_simplices(cage); kept = min_longest_edge(en.simplices, cage.Vn, s["max_per_vertex"])
s["enumeration_seconds"] = time.perf_counter() - t
s["interior"] = en.interior; s["enumeration_tested"] = en.tested
s["pruned_equal"] = sorted(map(tuple, en.simplices[kept].tolist())) == sorted(map(tuple, vs.simplices.tolist())) \
    if s["coverage_added"] == 0 else None
print(json.dumps(s))
"""


def construct(name: str) -> dict:
    cf, mf = CAGES[name]
    args = [sys.executable, "-c", _CHILD, str(DATA / cf), str(DATA / mf) if mf else "-"]
    subprocess.run(args, capture_output=True, check=True)  # warm numba's cache
    runs = [json.loads(subprocess.run(args, capture_output=True, text=True, check=True).stdout.strip().splitlines()[-1])
            for _ in range(3)]
    last = runs[-1]
    for k in ("build_seconds", "search_seconds", "enumeration_seconds"):
        last[k] = sorted(r[k] for r in runs)[1]
    return last


def coverage_check(name: str, n: int) -> int:
    """How many of n fresh uniform interior points (seed 99) lie in no kept simplex."""
    import numpy as np
    import torch

    from vbc.geometry import read_cage, read_mesh, sample_inside
    from vbc.simplices import build_virtual_simplices

    cf, mf = CAGES[name]
    cage = read_cage(DATA / cf)
    vs = build_virtual_simplices(cage, read_mesh(DATA / mf).V[:, :cage.dim] if mf else None)
    X = torch.as_tensor(sample_inside(cage, n, np.random.default_rng(99)), dtype=torch.float32)
    return int((~vs.locator().covered(X)).sum())


def locate_bench(quick: bool) -> dict:
    import numpy as np
    import torch

    from vbc.geometry import read_cage, read_mesh, sample_inside
    from vbc.simplices import build_virtual_simplices

    cage = read_cage(DATA / CAGES["armadillo"][0])
    vs = build_virtual_simplices(cage, read_mesh(DATA / CAGES["armadillo"][1]).V)
    loc = vs.locator()
    X = torch.as_tensor(sample_inside(cage, 15000, np.random.default_rng(0)), dtype=torch.float32)
    t_grid = median_time(lambda: loc.pairs(X), repeat=15, warmup=2)
    t_brute = median_time(lambda: loc.pairs_bruteforce(X), repeat=3 if quick else 5)
    return {"simplices": len(vs.simplices), "grid_ms": 1e3 * t_grid, "brute_ms": 1e3 * t_brute,
            "resolution": loc.res, "threads": torch.get_num_threads()}


def main(quick: bool = False) -> None:
    rows = []
    res = {}
    for name in (["woody", "gecko", "horse"] if quick else list(CAGES)):
        s = construct(name)
        s["uncovered"] = coverage_check(name, n_check := (20000 if quick else 200000))
        res[name] = s
        K, poss, inter, used = PAPER[name]
        rows.append([name, s["dim"], s["cage_vertices"], s["possible"], poss, s["interior"], inter,
                     s["used"], used, s["coverage_added"], s["uncovered"], s["candidates_tested"],
                     s["enumeration_tested"], s["search_seconds"], s["enumeration_seconds"], s["build_seconds"],
                     s["peak_mb"]])
    write_table("bench_simplices", "Virtual simplices: counts (ours vs paper Table 2) and construction",
                ["cage", "dim", "K", "possible", "paper", "interior", "paper", "used", "paper",
                 "coverage added", f"uncovered of {n_check:,}", "tested (search)", "tested (full enumeration)",
                 "search (s)", "full enumeration + pruning (s)", "build (s)", "peak RSS (MB)"], rows,
                "interior = candidates passing the exact interior test, counted by the full enumeration "
                "(vbc.simplices.interior_simplices; in 3D only candidates whose edges and faces pass necessary "
                "conditions are tested). The build does not enumerate them: the search "
                "(vbc.simplices.search) visits edges by increasing length and classifies only candidates with "
                "a corner that has not found its M_p (its pruned set equals pruning the full enumeration, "
                "tested). used = after min-longest-edge pruning (M_p 28 / 80) and coverage (M_c 5) of 20k "
                "interior samples and the mesh vertices, then rounds of hole probes (points just outside every "
                "kept face, and interior samples jittered by their spacing) until a round finds none uncovered. "
                "uncovered = fresh uniform interior points (seed 99) in no kept simplex (inference "
                "tolerance 1e-6). Times: medians of 3 fresh processes; build includes coverage; numba "
                "compile excluded; peak RSS of the build process before the full enumeration.",
                extra={"results": res})
    loc = locate_bench(quick)
    write_table("bench_locate", "Point location: 15,000 points vs the armadillo's kept simplices",
                ["simplices", "grid (ms, median of 15)", "brute force (ms)", "brute / grid", "grid resolution"],
                [[loc["simplices"], loc["grid_ms"], loc["brute_ms"], loc["brute_ms"] / loc["grid_ms"],
                  loc["resolution"]]],
                "Grid: numba kernel over a uniform grid whose cells list the simplices that can meet "
                "them; brute force: every point against every simplex in torch (batched).",
                extra=loc)


if __name__ == "__main__":
    main("--quick" in sys.argv)
