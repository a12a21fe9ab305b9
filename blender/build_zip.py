"""Zip the add-on for Blender's "Install from Disk": ``python blender/build_zip.py OUT.zip``.

The zip holds one folder, ``vbc_cage_deform/`` (sources and ``blender_manifest.toml``; no caches),
which both the legacy add-on installer and the 4.2+ extension installer accept. Written atomically.
"""
from __future__ import annotations

import os
import sys
import zipfile
from pathlib import Path

ADDON = Path(__file__).resolve().parent / "vbc_cage_deform"


def build(out) -> list[str]:
    out = Path(out)
    out.parent.mkdir(parents=True, exist_ok=True)
    names = sorted(p for p in ADDON.rglob("*") if p.is_file() and "__pycache__" not in p.parts
                   and p.suffix not in (".pyc", ".pyo"))
    tmp = out.with_name(f".{out.name}.part")
    with zipfile.ZipFile(tmp, "w", zipfile.ZIP_DEFLATED) as z:
        for p in names:
            z.write(p, f"{ADDON.name}/{p.relative_to(ADDON).as_posix()}")
    os.replace(tmp, out)
    return [f"{ADDON.name}/{p.relative_to(ADDON).as_posix()}" for p in names]


if __name__ == "__main__":
    if len(sys.argv) != 2:
        sys.exit("usage: python blender/build_zip.py OUT.zip")
    files = build(sys.argv[1])
    print(f"wrote {sys.argv[1]} ({len(files)} files)")
