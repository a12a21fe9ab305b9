"""Unclean cages cost (issue 13 floor): the horse and armadillo cages clean, open (one face removed)
and as a soup (one face removed, a duplicate face, every other face flipped), built side by side
in fresh processes; the soup and open builds should take at most twice the clean one."""
from __future__ import annotations

import json
import subprocess
import sys
import tempfile
from pathlib import Path

from bench.common import DATA, write_table

CAGES = {"horse": "3d/horse_cage.obj", "armadillo": "3d/armadillo_cage.obj"}

_CHILD = r"""
import json, sys, time, warnings
warnings.simplefilter("ignore")
from vbc.geometry import read_cage
from vbc.simplices import build_virtual_simplices
cage = read_cage(sys.argv[1])
t = time.perf_counter(); vs = build_virtual_simplices(cage); dt = time.perf_counter() - t
print(json.dumps({"seconds": dt, "domain": cage.domain, "used": len(vs.simplices)}))
"""


def variants(name: str, tmp: Path) -> dict[str, Path]:
    import numpy as np
    import trimesh

    m = trimesh.load(DATA / CAGES[name], process=False)
    V, F = np.asarray(m.vertices), np.asarray(m.faces)
    out = {"clean": DATA / CAGES[name]}
    opened = F[1:]
    soup = F[1:].copy()
    soup[::2] = soup[::2, ::-1]
    soup = np.concatenate([soup, soup[:1]])
    for kind, FF in (("open", opened), ("soup", soup)):
        p = tmp / f"{name}_{kind}.obj"
        p.write_text("".join(f"v {x:.17g} {y:.17g} {z:.17g}\n" for x, y, z in V) +
                     "".join(f"f {a + 1} {b + 1} {c + 1}\n" for a, b, c in FF))
        out[kind] = p
    return out


def main(quick: bool = False) -> None:
    rows, res = [], {}
    reps = 1 if quick else 3
    with tempfile.TemporaryDirectory() as td:
        for name in CAGES:
            paths = variants(name, Path(td))
            runs = {k: [] for k in paths}
            for k, p in paths.items():  # warm numba's cache
                subprocess.run([sys.executable, "-c", _CHILD, str(p)], capture_output=True, check=True)
            for _ in range(reps):  # alternate kinds, so that load changes hit all of them
                for k, p in paths.items():
                    out = subprocess.run([sys.executable, "-c", _CHILD, str(p)], capture_output=True, text=True,
                                         check=True).stdout
                    runs[k].append(json.loads(out.strip().splitlines()[-1]))
            med = {k: sorted(r["seconds"] for r in v)[len(v) // 2] for k, v in runs.items()}
            res[name] = {k: {"seconds": med[k], "domain": v[-1]["domain"], "used": v[-1]["used"]} for k, v in runs.items()}
            for k in paths:
                rows.append([name, k, runs[k][-1]["domain"], runs[k][-1]["used"], med[k], med[k] / med["clean"]])
    write_table("bench_domains", "Unclean cages: simplex build time, clean vs open vs soup",
                ["cage", "variant", "domain", "used simplices", f"build (s, median of {reps})", "/ clean"], rows,
                "open = one face removed; soup = one face removed, a duplicate face, every other face flipped. "
                "Both are 'winding' domains: kept tetrahedra also pass the level-8 lattice winding test. "
                "Fresh process per build, kinds alternated, numba compile excluded.", extra={"results": res})


if __name__ == "__main__":
    main(quick="--quick" in sys.argv)
