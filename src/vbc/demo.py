"""``make demo``: the main job end to end on the data bundled with vbc (writes ``demo_out/``)."""
from __future__ import annotations

import argparse
import sys
from importlib import resources
from pathlib import Path


def bundled(rel: str) -> Path:
    """Path of a bundled data file (``2d/...`` or ``3d/...``)."""
    return Path(str(resources.files("vbc") / "data" / rel))


def main(argv=None) -> int:
    from .cli import main as vbc

    ap = argparse.ArgumentParser(prog="python -m vbc.demo")
    ap.add_argument("--out", default="demo_out")
    ap.add_argument("--quiet", action="store_true")
    a = ap.parse_args(argv)
    out = Path(a.out)
    out.mkdir(parents=True, exist_ok=True)
    q = ["--quiet"] if a.quiet else []
    steps = [
        ["simplices", str(bundled("2d/gingerbread_cage.txt")), "--mesh", str(bundled("2d/gingerbread_mesh.obj")),
         "--plot", str(out / "gingerbread_simplices.png")],
        ["simplices", str(bundled("3d/bishop_cage.obj")), "--mesh", str(bundled("3d/bishop_mesh.obj")),
         "--plot", str(out / "bishop_simplices.png")],
    ]
    for s in steps:
        print("$ vbc " + " ".join(s), flush=True)
        rc = vbc(s + q)
        if rc:
            return rc
    print(f"demo outputs in {out}/")
    return 0


if __name__ == "__main__":
    sys.exit(main())
