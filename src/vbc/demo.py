"""``make demo``: the whole method end to end on the data bundled with vbc.

Writes into ``demo_out/``: virtual simplices, VBC fits (2D gingerbread, 3D sphere), coordinate
figures beside mean value / harmonic / LBC, a metrics table, deformations, an animation and a
report (``report.md`` and ``report.html``). Every step is a ``vbc`` command, printed as it runs.
"""
from __future__ import annotations

import argparse
import html
import io
import json
import sys
import time
from contextlib import redirect_stdout
from importlib import resources
from pathlib import Path

import numpy as np


def bundled(rel: str) -> Path:
    """Path of a bundled data file (``2d/...`` or ``3d/...``)."""
    return Path(str(resources.files("vbc") / "data" / rel))


def _deformed_gingerbread(path: Path) -> None:
    """A deformation of the bundled 2D cage: the figure waves its right arm and leans."""
    from .geometry.io import atomic_path, read_cage

    cage = read_cage(bundled("2d/gingerbread_cage.txt"))
    V = cage.V.copy()
    arm = [6, 7, 8, 9]  # right arm, pivot at the shoulder (vertex 5 / 10 midpoint)
    pivot = (V[5] + V[10]) / 2
    a = np.deg2rad(35)
    R = np.array([[np.cos(a), -np.sin(a)], [np.sin(a), np.cos(a)]])
    V[arm] = (V[arm] - pivot) @ R.T + pivot
    V[11:16] += [25.0, 0.0]  # head shifts right
    with atomic_path(path) as tmp:
        np.savetxt(tmp, V, fmt="%.4f", header="deformed gingerbread cage (same vertex order)")


def main(argv=None) -> int:
    from .cli import main as vbc

    ap = argparse.ArgumentParser(prog="python -m vbc.demo")
    ap.add_argument("--out", default="demo_out")
    ap.add_argument("--quiet", action="store_true")
    ap.add_argument("--steps2d", type=int, default=2000, help="Adam steps of the 2D fit (paper: 2000)")
    ap.add_argument("--steps3d", type=int, default=600, help="Adam steps of the 3D fit (paper: 3000)")
    a = ap.parse_args(argv)
    out = Path(a.out)
    out.mkdir(parents=True, exist_ok=True)
    q = ["--quiet"] if a.quiet else []
    log: list[tuple[str, str, float]] = []

    def run(*args, capture_json=False):
        args = [str(x) for x in args]
        print("$ vbc " + " ".join(args), flush=True)
        t = time.perf_counter()
        if capture_json:
            buf = io.StringIO()
            with redirect_stdout(buf):
                rc = vbc(args + q)
            text = buf.getvalue()
        else:
            rc, text = vbc(args + q), ""
        dt = time.perf_counter() - t
        log.append((" ".join(args), f"{dt:.1f} s", dt))
        if rc:
            raise SystemExit(f"demo step failed (exit {rc}): vbc {' '.join(args)}")
        return json.loads(text.strip().splitlines()[-1]) if capture_json else None

    c2, m2 = bundled("2d/gingerbread_cage.txt"), bundled("2d/gingerbread_mesh.obj")
    c3, m3, d3 = bundled("3d/sphere_cage.obj"), bundled("3d/sphere_mesh.obj"), bundled("3d/sphere_cage_deformed.obj")
    d2 = out / "gingerbread_deformed.txt"
    _deformed_gingerbread(d2)

    t0 = time.perf_counter()
    s2 = run("simplices", c2, "--mesh", m2, "--plot", out / "gingerbread_simplices.png", "--json", capture_json=True)
    run("fit", c2, "--mesh", m2, "--energy", "tv", "--steps", a.steps2d, "-o", out / "gingerbread_tv.vbc")
    run("plot", "tv", out / "gingerbread_tv.vbc", "-o", out / "gingerbread_tv.png", "--resolution", 150)
    run("plot", "coords", out / "gingerbread_tv.vbc", "--coords", "mvc,harmonic,lbc", "--cage", c2,
        "--vertices", "0,6,12", "-o", out / "gingerbread_coords.png")
    cmp2 = run("compare", c2, "--model", out / "gingerbread_tv.vbc", "--no-figure", "--json", capture_json=True)
    run("deform", out / "gingerbread_tv.vbc", m2, d2, "-o", out / "gingerbread_deformed_vbc.obj")
    run("plot", "deformed", out / "gingerbread_tv.vbc", "--coords", "mvc", "--cage", c2, "--mesh", m2,
        "--deformed", d2, "-o", out / "gingerbread_deformed.png")
    run("animate", out / "gingerbread_tv.vbc", m2, c2, d2, c2, "--frames", 24, "--interp", "catmull-rom",
        "-o", out / "gingerbread_wave.gif")
    run("fit", c3, "--mesh", m3, "--energy", "wtv", "--steps", a.steps3d, "-o", out / "sphere_wtv.vbc")
    run("plot", "coords", out / "sphere_wtv.vbc", "--coords", "mvc,harmonic", "--cage", c3, "--mesh", m3,
        "--vertices", "0,7", "-o", out / "sphere_coords.png")
    run("plot", "deformed", out / "sphere_wtv.vbc", "--coords", "mvc", "--cage", c3, "--mesh", m3,
        "--deformed", d3, "-o", out / "sphere_deformed.png")
    cmp3 = run("compare", c3, "--model", out / "sphere_wtv.vbc", "--methods", "mvc,harmonic",
               "--deformed", d3, "--mesh", m3, "--no-figure", "--json", capture_json=True)
    total = time.perf_counter() - t0
    _report(out, s2, cmp2, cmp3, log, total)
    print(f"\ndemo finished in {total:.0f} s; open {out / 'report.html'}")
    return 0


def _metric_rows(cmp: dict) -> tuple[list[str], list[list[str]]]:
    methods = cmp.get("methods", cmp.get("results", []))
    if isinstance(methods, dict):
        methods = [dict(name=k, **v) for k, v in methods.items()]
    keys = ["min_W", "dirichlet", "tv", "locality", "arap"]
    header = ["method"] + [k for k in keys if any(k in m for m in methods)]
    rows = []
    for m in methods:
        row = [str(m.get("name", m.get("method", "?")))]
        for k in header[1:]:
            v = m.get(k, "")
            row.append(f"{v:.4g}" if isinstance(v, (int, float)) else str(v))
        rows.append(row)
    return header, rows


def _report(out: Path, s2: dict, cmp2: dict, cmp3: dict, log, total: float) -> None:
    counted = "" if s2.get("interior") is None else f"{s2['interior']} interior "  # --count-interior only
    figs = [("gingerbread_simplices.png", f"The {s2['used']} virtual triangles kept for the 2D cage "
                                          f"({counted}of {s2['possible']} possible)."),
            ("gingerbread_tv.png", "TV energy density of the random initialization and of the trained "
                                   "field (paper Fig. 7)."),
            ("gingerbread_coords.png", "Coordinate functions of three cage vertices: VBC (TV) beside "
                                       "mean value, harmonic and local barycentric coordinates."),
            ("gingerbread_deformed.png", "The interior mesh deformed by a deformed cage (VBC and MVC)."),
            ("gingerbread_wave.gif", "Cage keyframes inbetweened (Catmull-Rom) and applied to the bound mesh."),
            ("sphere_coords.png", "3D: the coordinate function of cage vertices painted on the interior mesh."),
            ("sphere_deformed.png", "3D: the mesh deformed by the bundled deformed cage.")]
    md = ["# vbc demo report", "", f"Total time {total:.0f} s.", ""]
    for f, cap in figs:
        md += [f"![{cap}]({f})", "", f"*{cap}*", ""]
    for title, cmp in (("2D metrics (gingerbread)", cmp2), ("3D metrics (sphere, ARAP under the deformed cage)", cmp3)):
        h, rows = _metric_rows(cmp)
        md += [f"## {title}", "", "| " + " | ".join(h) + " |", "|" + "---|" * len(h)]
        md += ["| " + " | ".join(r) + " |" for r in rows] + [""]
    md += ["## Commands", "", "| command | time |", "|---|---|"]
    md += [f"| `vbc {c}` | {t} |" for c, t, _ in log]
    (out / "report.md").write_text("\n".join(md) + "\n")
    body = []
    for ln in md:
        if ln.startswith("!["):
            f = ln[ln.index("(") + 1:-1]
            body.append(f'<img src="{html.escape(f)}" style="max-width:900px"><br>')
        elif ln.startswith("# "):
            body.append(f"<h1>{html.escape(ln[2:])}</h1>")
        elif ln.startswith("## "):
            body.append(f"<h2>{html.escape(ln[3:])}</h2>")
        elif ln.startswith("|---"):
            continue
        elif ln.startswith("| "):
            cells = [html.escape(c.strip().strip("`")) for c in ln.strip("|").split("|")]
            body.append("<tr>" + "".join(f"<td>{c}</td>" for c in cells) + "</tr>")
        elif ln.startswith("*"):
            body.append(f"<p><i>{html.escape(ln.strip('*'))}</i></p>")
        elif ln:
            body.append(f"<p>{html.escape(ln)}</p>")
    page, in_table = [], False
    for b in body:
        if b.startswith("<tr>") and not in_table:
            page.append('<table border="1" cellpadding="4" style="border-collapse:collapse">')
            in_table = True
        if not b.startswith("<tr>") and in_table:
            page.append("</table>")
            in_table = False
        page.append(b)
    if in_table:
        page.append("</table>")
    (out / "report.html").write_text("<!doctype html><meta charset=utf-8><title>vbc demo</title>"
                                     "<body style='font-family:sans-serif'>" + "\n".join(page) + "</body>")


if __name__ == "__main__":
    sys.exit(main())
