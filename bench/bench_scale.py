"""How cost grows with the cage size (issue 15, section 2).

Cages: the horse and armadillo meshes decimated with fast-simplification to K = 50 ... 600
vertices (target_reduction bisected until K is within 3%; only closed, consistently oriented,
single-body manifolds that vbc accepts with ``strict=True`` (no self-intersection) are kept,
neighbouring reductions are tried otherwise), and the woody and gecko polygons smoothed (6 rounds of
Chaikin corner cutting) and resampled uniformly by arc length to K = 25 ... 1,000 vertices
(a simple polygon, checked by vbc's ``make_cage(strict=True)``). Generated cages are cached in
bench/.cache/scale/.

Per cage, in one fresh subprocess (numba's kernels loaded first by building a shipped cage):
the simplex build (the search and the coverage separately, from ``vs.stats``), its peak RSS minus
the peak RSS of the same warm-up alone, the counts, then fit time per step with the default
preset (steps 11-60 of a 60-step fit; the full fit is estimated as set-up + max steps x time per
step; the 450-vertex 3D cages of the floor also get a measured full fit), inference of 2,000 interior points (median) and binding of uniform interior points
(scaled to 100,000). The old exhaustive enumeration (``interior_simplices``) runs in its own
subprocess with a timeout where feasible. Growth exponents: least-squares slopes in log-log over
the three largest sizes measured.

``python -m bench.bench_scale [--quick] [--replot]``
"""
from __future__ import annotations

import argparse
import json
import os
import subprocess
import sys
import time
from pathlib import Path

import numpy as np

from bench.common import BENCH, DATA, _fmt, machine

SIZES3 = (50, 100, 200, 300, 450, 600)
SIZES2 = (25, 50, 100, 250, 500, 1000)
QUICK3 = (50, 100, 200)
QUICK2 = (25, 50, 100, 250)
FULL_FIT_K = (450,)
"""3D sizes (targets) that also get a measured full default fit: the floor's 450-vertex cages."""
SOURCES3 = {"horse": "3d/horse_mesh.obj", "armadillo": "3d/armadillo_mesh.obj"}
SOURCES2 = {"woody": "2d/woody_cage.txt", "gecko": "2d/gecko_cage.txt"}
ENUM_MAX = {2: 250, 3: 200}
"""Largest K for which the old exhaustive enumeration is run (O(K^(d+1)) candidates)."""
CACHE = BENCH / ".cache" / "scale"
WARM_CAGE = {2: "2d/woody_cage.txt", 3: "3d/horse_cage.obj"}
"""Built first in every measuring process so that numba's kernels are loaded (or compiled) before the clock starts."""
K_TOL = 0.03
FLOORS = {"build3d_s": 60.0, "build3d_gb": 4.0, "fit3d_s": 300.0, "build2d_s": 30.0}


# ------------------------------------------------------------------------------ cages
def _mesh_ok(V: np.ndarray, F: np.ndarray) -> bool:
    """Closed, consistently oriented, one body, and accepted by vbc as a clean cage."""
    import trimesh

    from vbc.errors import VBCError
    from vbc.geometry import make_cage

    m = trimesh.Trimesh(V, F, process=False, validate=False)
    if not (m.is_watertight and m.is_winding_consistent) or m.body_count != 1:
        return False
    try:
        import warnings

        with warnings.catch_warnings():
            warnings.simplefilter("error")
            make_cage(V, F, strict=True)
    except (VBCError, Warning):
        return False
    return True


def _decimate(V, F, r, agg: int = 7):
    import fast_simplification

    Vd, Fd = fast_simplification.simplify(V.astype(np.float32), F.astype(np.int32), target_reduction=float(r),
                                          agg=agg)
    Vd, Fd = np.asarray(Vd, np.float64), np.asarray(Fd, np.int64)
    # a thin part collapsed to a sheet leaves pairs of coincident faces: drop both of each pair
    _, inv, cnt = np.unique(np.sort(Fd, 1), axis=0, return_inverse=True, return_counts=True)
    Fd = Fd[cnt[inv.ravel()] == 1]
    used = np.unique(Fd)
    remap = np.full(len(Vd), -1, np.int64)
    remap[used] = np.arange(len(used))
    return Vd[used], remap[Fd]


def make_cage_3d(source: str, K: int) -> tuple[Path, dict]:
    """Decimate ``source``'s mesh to a valid closed cage with K vertices (within 3%); cached."""
    out = CACHE / f"{source}_K{K}.obj"
    meta_p = out.with_suffix(".json")
    if out.exists() and meta_p.exists():
        return out, json.loads(meta_p.read_text())
    fail = out.with_suffix(".failed")
    if fail.exists():  # a search that found nothing is not repeated (delete the file to retry)
        raise RuntimeError(fail.read_text())
    try:
        return _search_3d(source, K, out, meta_p)
    except RuntimeError as e:
        CACHE.mkdir(parents=True, exist_ok=True)
        fail.write_text(str(e))
        raise


def _search_3d(source: str, K: int, out: Path, meta_p: Path) -> tuple[Path, dict]:
    from vbc.geometry import read_mesh

    mesh = read_mesh(DATA / SOURCES3[source], dim=3)
    V, F = mesh.V, mesh.F
    lo, hi = 0.0, 0.99999
    best = None
    for _ in range(40):  # vertex count decreases with the reduction
        r = 0.5 * (lo + hi)
        Vd, Fd = _decimate(V, F, r)
        n = len(Vd)
        if abs(n - K) <= K_TOL * K:
            best = r
            break
        lo, hi = (r, hi) if n > K else (lo, r)
    if best is None:
        raise RuntimeError(f"{source}: no target_reduction gives {K} vertices within {K_TOL:.0%}")
    step = 1.0 / len(F)  # about one face
    tried = 0
    for agg, j in [(a, j) for a in (7, 9, 5) for j in [0] + [s * k for k in range(1, 40) for s in (1, -1)]]:
        r = best + j * step
        if not 0.0 < r < 1.0:
            continue
        Vd, Fd = _decimate(V, F, r, agg)
        if abs(len(Vd) - K) > K_TOL * K:
            continue
        tried += 1
        if _mesh_ok(Vd, Fd):
            break
    else:
        raise RuntimeError(f"{source}: no closed manifold cage with {K} vertices near reduction {best:.5f}")
    import trimesh

    if trimesh.Trimesh(Vd, Fd, process=False).volume < 0:
        Fd = Fd[:, ::-1].copy()
    from vbc.geometry import write_mesh

    CACHE.mkdir(parents=True, exist_ok=True)
    write_mesh(out, Vd, Fd)
    meta = {"source": SOURCES3[source], "K": int(len(Vd)), "faces": int(len(Fd)), "target_reduction": r,
            "agg": agg, "candidates_checked": tried}
    meta_p.write_text(json.dumps(meta))
    return out, meta


def _chaikin(P: np.ndarray, rounds: int) -> np.ndarray:
    for _ in range(rounds):
        Q = np.roll(P, -1, axis=0)
        P = np.stack([0.75 * P + 0.25 * Q, 0.25 * P + 0.75 * Q], 1).reshape(-1, 2)
    return P


def _resample(P: np.ndarray, K: int, phase: float) -> np.ndarray:
    """K points uniformly spaced by arc length along the closed polyline P, starting at ``phase``
    (a fraction of one spacing)."""
    Q = np.vstack([P, P[:1]])
    s = np.concatenate([[0.0], np.cumsum(np.linalg.norm(np.diff(Q, axis=0), axis=1))])
    t = (np.arange(K) + phase) * s[-1] / K
    return np.stack([np.interp(t, s, Q[:, 0]), np.interp(t, s, Q[:, 1])], 1)


def make_cage_2d(source: str, K: int) -> tuple[Path, dict]:
    """Smooth ``source``'s polygon and resample it to K vertices (a simple polygon); cached."""
    out = CACHE / f"{source}_K{K}.txt"
    meta_p = out.with_suffix(".json")
    if out.exists() and meta_p.exists():
        return out, json.loads(meta_p.read_text())
    import warnings

    from vbc.errors import VBCError
    from vbc.geometry import make_cage, read_cage

    P = _chaikin(read_cage(DATA / SOURCES2[source]).V, 6)
    for phase in np.linspace(0, 1, 11)[:-1]:
        Q = _resample(P, K, phase)
        try:
            with warnings.catch_warnings():
                warnings.simplefilter("error")
                make_cage(Q, strict=True)
            break
        except (VBCError, Warning):
            continue
    else:
        raise RuntimeError(f"{source}: no simple polygon with {K} vertices from the resampling")
    CACHE.mkdir(parents=True, exist_ok=True)
    tmp = out.with_suffix(".tmp")
    np.savetxt(tmp, Q, fmt="%.17g")
    os.replace(tmp, out)
    meta = {"source": SOURCES2[source], "K": K, "chaikin_rounds": 6, "phase": float(phase)}
    meta_p.write_text(json.dumps(meta))
    return out, meta


# ------------------------------------------------------------------------------ child
_CHILD = r"""
import json, resource, statistics, sys, time, warnings
import numpy as np
warnings.simplefilter("ignore")
from vbc.geometry import read_cage, sample_inside
from vbc.simplices import build_virtual_simplices, interior_simplices
mode, path, dim = sys.argv[1], sys.argv[2], int(sys.argv[3])
opts = json.loads(sys.argv[4])
rss = lambda: resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024  # MB (Linux: KiB)
# warm-up: load (or compile) numba's kernels, coverage ones included, on a shipped cage
tiny = read_cage(opts["warm_cage"])
build_virtual_simplices(tiny, max_per_vertex=1)  # M_p = 1 leaves points uncovered: coverage runs too
if mode == "enum":
    interior_simplices(tiny)
out = {"rss_warm_mb": rss()}
if mode == "baseline":
    print(json.dumps(out)); sys.exit(0)
cage = read_cage(path)
if mode == "enum":
    t = time.perf_counter(); r = interior_simplices(cage); out["enum_s"] = time.perf_counter() - t
    out.update(enum_interior=int(r.interior), enum_tested=int(r.tested), enum_possible=int(r.possible),
               enum_peak_mb=rss())
    print(json.dumps(out)); sys.exit(0)
t = time.perf_counter(); vs = build_virtual_simplices(cage); out["build_s"] = time.perf_counter() - t
out["build_peak_mb"] = rss()
out.update({k: v for k, v in vs.stats.as_dict().items() if isinstance(v, (int, float, str)) or v is None})
out["kept"] = int(len(vs.simplices))
print("BUILD " + json.dumps(out), flush=True)
if not opts.get("fit"):
    sys.exit(0)
import torch
from vbc.applications.binding import bind
from vbc.field.model import VBCModel
from vbc.training import DEFAULT_PRESET, get_preset, train
ps = get_preset(DEFAULT_PRESET)
tc0 = ps.train(dim)
n_warm, n_time = opts["warm_steps"], opts["time_steps"]
tc = tc0.with_overrides(steps=n_warm + n_time, stop="fixed")
model = VBCModel(vs, ps.field, seed=0)
stamps = []
t0 = time.perf_counter()
rep = train(model, "tv", tc, seed=0, quiet=True, callback=lambda s, l: stamps.append(time.perf_counter()))
per_step = (stamps[-1] - stamps[n_warm - 1]) / n_time
steps_max = tc0.steps
setup = (stamps[0] - t0) - per_step
out.update(preset=DEFAULT_PRESET, train=tc0.as_dict(), step_s=per_step, fit_setup_s=setup,
           fit_steps_max=steps_max, fit_est_s=setup + steps_max * per_step, fit_steps_timed=n_time,
           fit_peak_mb=rss())
model.eval()
rng = np.random.default_rng(7)
X = cage.norm.from_unit(sample_inside(cage, 2000, rng))
with torch.no_grad():
    model(X)
    ts = []
    for _ in range(opts["infer_repeat"]):
        t = time.perf_counter(); model(X); ts.append(time.perf_counter() - t)
out["infer2k_ms"] = 1e3 * statistics.median(ts)
nb_ = opts["bind_points"]
Xb = cage.norm.from_unit(sample_inside(cage, nb_, np.random.default_rng(8)))
bind(model, Xb[:2000])
ts = []
for _ in range(opts["bind_repeat"]):
    t = time.perf_counter(); b = bind(model, Xb); ts.append(time.perf_counter() - t)
out["bind100k_s"] = statistics.median(ts) * 100_000 / nb_
out["bind_points"] = nb_
out["bind_reproduction"] = float(b.meta["reproduction_error"])
if opts.get("full_fit"):  # the floor's cages: a measured full fit with the default rule, not only the estimate
    full = VBCModel(vs, ps.field, seed=0)
    t = time.perf_counter(); rep = train(full, "tv", tc0, seed=0, quiet=True)
    out.update(full_fit_s=time.perf_counter() - t, full_fit_steps=rep.steps_done, full_fit_stopped_by=rep.stopped_by)
out["peak_mb"] = rss()
print("FIT " + json.dumps(out), flush=True)
"""


def _child(mode: str, path, dim: int, opts: dict, timeout: float) -> dict:
    """Run the measuring child; its last JSON line (or what went wrong)."""
    opts = {**opts, "warm_cage": str(DATA / WARM_CAGE[dim])}
    args = [sys.executable, "-c", _CHILD, mode, str(path), str(dim), json.dumps(opts)]
    env = dict(os.environ, PYTHONWARNINGS="ignore")
    t = time.perf_counter()
    try:
        p = subprocess.run(args, capture_output=True, text=True, timeout=timeout, env=env)
    except subprocess.TimeoutExpired as e:
        out = {"error": f"timeout after {timeout:.0f} s"}
        so = e.stdout.decode() if isinstance(e.stdout, bytes) else (e.stdout or "")
        for ln in so.splitlines():  # a build that finished before the fit timed out
            if ln.startswith("BUILD "):
                out = {**json.loads(ln[6:]), "error": f"fit timeout after {timeout:.0f} s"}
        return out
    res = {}
    for ln in p.stdout.splitlines():
        if ln.startswith(("BUILD ", "FIT ")):
            res = json.loads(ln.split(" ", 1)[1])
        elif ln.startswith("{"):
            res = json.loads(ln)
    if p.returncode != 0:
        err = (p.stderr.strip().splitlines() or ["?"])[-1]
        res["error"] = f"exit {p.returncode}: {err[:300]}"
    res["wall_s"] = time.perf_counter() - t
    return res


# ------------------------------------------------------------------------------ analysis
def slope(K, y, last: int = 3) -> float | None:
    """Least-squares slope of log y against log K over the ``last`` largest distinct K."""
    pts = sorted((k, v) for k, v in zip(K, y) if v is not None and v > 0 and np.isfinite(v))
    ks = sorted({k for k, _ in pts})[-last:]
    pts = [(k, v) for k, v in pts if k in ks]
    if len(ks) < 2:
        return None
    a = np.log([k for k, _ in pts])
    b = np.log([v for _, v in pts])
    return float(np.polyfit(a, b, 1)[0])


QUANTITIES = [  # (key, label)
    ("build_s", "build (s)"), ("search_seconds", "search (s)"), ("coverage_s", "coverage (s)"),
    ("build_mem_mb", "build memory (MB)"), ("kept", "kept simplices"),
    ("candidates_tested", "candidates tested"), ("interior_found", "interior found"),
    ("enum_s", "old enumeration (s)"), ("enum_interior", "all interior (old)"),
    ("step_s", "fit s/step"), ("infer2k_ms", "infer 2k (ms)"), ("bind100k_s", "bind 100k (s)"),
]


def _derive(r: dict) -> dict:
    if "build_s" in r:
        r["coverage_s"] = r.get("seconds", r["build_s"]) - r.get("search_seconds", 0.0)
        r["build_mem_mb"] = r["build_peak_mb"] - r["rss_warm_mb"]
    return r


def _load_avg() -> str:
    try:
        return " / ".join(f"{x:.1f}" for x in os.getloadavg())
    except OSError:
        return "?"


# ------------------------------------------------------------------------------ main
def main(quick: bool = False, replot: bool = False, sizes2=None, sizes3=None, light: bool = False) -> dict:
    name = "bench_scale_quick" if quick else "bench_scale"
    jpath = BENCH / f"{name}.json"
    if replot:
        data = json.loads(jpath.read_text())
        write_report(data, name)
        return data
    sizes = {3: tuple(sizes3 or (QUICK3 if quick else SIZES3)), 2: tuple(sizes2 or (QUICK2 if quick else SIZES2))}
    few = quick or light  # fewer repeats and a 20k-point binding scaled to 100k
    opts = {"fit": True, "warm_steps": 10, "time_steps": 50, "infer_repeat": 5 if few else 9,
            "bind_points": 20_000 if few else 100_000, "bind_repeat": 1 if few else 3}
    data = {"machine": machine(), "date": time.strftime("%Y-%m-%d %H:%M"), "load_start": _load_avg(),
            "quick": quick, "opts": opts, "results": [], "baseline": {},
            "command": "python -m bench.bench_scale " + " ".join(sys.argv[1:])}
    t_all = time.perf_counter()
    for dim in (2, 3):
        base = _child("baseline", "-", dim, {}, 600)
        data["baseline"][dim] = base
        print(f"baseline {dim}D: {base}", flush=True)
        sources = SOURCES2 if dim == 2 else SOURCES3
        for src in sources:
            for K in sizes[dim]:
                tc = time.perf_counter()
                try:
                    path, meta = (make_cage_2d if dim == 2 else make_cage_3d)(src, K)
                except RuntimeError as e:
                    print(e, flush=True)
                    data["no_cage"] = data.get("no_cage", []) + [f"{dim}D {src} K={K}: {e}"]
                    continue
                r = {"dim": dim, "source": src, "K_target": K, "K": meta["K"], "cage": str(path.relative_to(BENCH)),
                     "cage_meta": meta, "cage_gen_s": time.perf_counter() - tc}
                full = dim == 3 and K in FULL_FIT_K and not quick
                r.update(_child("build", path, dim, {**opts, "full_fit": full}, 1500 if not quick else 600))
                if meta["K"] <= ENUM_MAX[dim]:
                    e = _child("enum", path, dim, {}, 120 if quick else 300)
                    r.update({k: v for k, v in e.items() if k.startswith("enum")})
                    if "error" in e:
                        r["enum_error"] = e["error"]
                    elif "enum_peak_mb" in e:
                        r["enum_mem_mb"] = e["enum_peak_mb"] - e["rss_warm_mb"]
                _derive(r)
                data["results"].append(r)
                print(f"{dim}D {src} K={meta['K']}: " + json.dumps(
                    {k: r.get(k) for k, _ in QUANTITIES} | {"error": r.get("error"), "wall_s": r.get("wall_s")},
                    default=float), flush=True)
                jpath.write_text(json.dumps(data, indent=1, default=float))  # partial results survive
    data["load_end"] = _load_avg()
    data["total_s"] = time.perf_counter() - t_all
    jpath.write_text(json.dumps(data, indent=1, default=float))
    write_report(data, name)
    return data


def write_report(data: dict, name: str) -> None:
    res = [_derive(r) for r in data["results"]]
    slopes = {}
    for dim in (2, 3):
        rr = [r for r in res if r["dim"] == dim]
        slopes[dim] = {k: slope([r["K"] for r in rr], [r.get(k) for r in rr]) for k, _ in QUANTITIES}
    data["slopes"] = {str(d): s for d, s in slopes.items()}
    floors = _floors(res)
    data["floors"] = floors
    (BENCH / f"{name}.json").write_text(json.dumps(data, indent=1, default=float))
    base = data["baseline"]
    md = ["# Cost against cage size (issue 15 §2)", "",
          f"Machine: {data['machine']} (a 2-core VM shared with other engineers' jobs: load average "
          f"(1/5/15 min) {data['load_start']} at the start, {data.get('load_end', '?')} at the end; "
          "times are therefore pessimistic and noisy)",
          f"Date: {data['date']}; {'quick run' if data['quick'] else 'full run'}"
          f"{'; total ' + _fmt(data['total_s'] / 60) + ' min' if 'total_s' in data else ''}. "
          f"Command: `{data.get('command', 'python -m bench.bench_scale' + (' --quick' if data['quick'] else '')).strip()}`.", ""]
    md += ["## Floors", "", "| check | measured | floor | met |", "|---|---|---|---|"]
    for f in floors:
        md.append(f"| {f['check']} | {f['measured']} | {f['floor']} | {f['met']} |")
    md += [""]
    for dim in (3, 2):
        rr = [r for r in res if r["dim"] == dim]
        if not rr:
            continue
        md += [f"## {dim}D", "",
               "| source | K | faces | build (s) | search (s) | coverage (s) | build mem (MB) | kept | "
               "candidates tested | interior found | unsaturated | old enum: interior | old enum (s) | "
               "old enum mem (MB) | fit s/step | fit est. (s) | infer 2k (ms) | bind 100k (s) |",
               "|" + "---|" * 18]
        for r in sorted(rr, key=lambda r: (r["source"], r["K"])):
            if "build_s" not in r:
                md.append(f"| {r['source']} | {r['K']} | | {r.get('error', '?')} |" + " |" * 14)
                continue
            enum_i = r.get("enum_interior", r.get("enum_error", "not run" if r["K"] > ENUM_MAX[dim] else "-"))
            fit = lambda k: r.get(k, r.get("error", "-"))  # noqa: E731
            md.append("| " + " | ".join(_fmt(x) for x in [
                r["source"], r["K"], r["cage_meta"].get("faces", r["K"]), r["build_s"], r["search_seconds"],
                r["coverage_s"], r["build_mem_mb"], r["kept"], r["candidates_tested"], r["interior_found"],
                r.get("unsaturated", "-"), enum_i, r.get("enum_s", "-"), r.get("enum_mem_mb", "-"),
                fit("step_s"), fit("fit_est_s"), fit("infer2k_ms"), fit("bind100k_s")]) + " |")
        s = slopes[dim]
        md += ["", f"Growth exponents in K ({dim}D; least-squares slope of log y on log K over the three "
               "largest sizes, both sources pooled):", "",
               "| " + " | ".join(lbl for _, lbl in QUANTITIES) + " |", "|" + "---|" * len(QUANTITIES),
               "| " + " | ".join("-" if s[k] is None else f"{s[k]:.2f}" for k, _ in QUANTITIES) + " |", "",
               f"![{dim}D]({name.replace('bench_scale', f'bench_scale_{dim}d')}.png)"
               if not data["quick"] else f"![{dim}D](bench_scale_{dim}d_quick.png)", ""]
    b3, b2 = base.get("3", base.get(3, {})), base.get("2", base.get(2, {}))
    o = data["opts"]
    md += ["## How it was measured", "",
           "- Cages: 3D, the horse (48,485 vertices) and armadillo (15,002) meshes of ../shared/data decimated "
           "with fast-simplification (MIT), `target_reduction` bisected until K is within 3% of the target and "
           "the result a closed, consistently oriented single-body manifold (trimesh) that "
           "`make_cage(strict=True)` accepts (no self-intersection; neighbouring reductions tried otherwise); "
           "2D, the woody and gecko polygons after 6 rounds of Chaikin corner cutting, resampled uniformly by "
           "arc length to exactly K vertices (simple polygons, checked the same way). They are cached in "
           "bench/.cache/scale/ (rerunning regenerates them identically).",
           "- Each cage is measured in one fresh subprocess that first builds the shipped woody (2D) / horse "
           "(3D) cage (numba's kernels loaded, coverage included; not counted). build = `build_virtual_simplices(cage)` (no mesh: the decimated "
           "surfaces are not enclosures of their source meshes), one run; search = `stats.search_seconds` "
           "(edge tests + the pruned-set search), coverage = the rest of `stats.seconds`. build memory = the "
           "process's peak RSS (`resource.getrusage`) after the build minus its peak after the warm-up "
           f"(an idle interpreter that imported vbc and built that cage: {_fmt(b3.get('rss_warm_mb', 0))} MB "
           f"3D, {_fmt(b2.get('rss_warm_mb', 0))} MB 2D).",
           "- old enum = `vbc.simplices.interior_simplices(cage)` (every interior simplex, the previous "
           f"method) in its own subprocess, timeout {120 if data['quick'] else 300} s, only for K <= "
           f"{ENUM_MAX[3]} (3D) / {ENUM_MAX[2]} (2D).",
           f"- fit s/step: the default preset's fit settings (batch and field), {o['warm_steps']} warm-up steps "
           f"then the wall time of the next {o['time_steps']} steps (one checkpoint included, as in a real "
           "fit) / "
           f"{o['time_steps']}. fit est. = set-up (sample pool) + the preset's maximum steps x s/step: an "
           "estimate, not a measured full fit (the plateau rule may stop earlier). The 3D cages of the floor "
           f"(target K in {FULL_FIT_K}) also get a measured full fit: a fresh field, the default preset's rule "
           "(plateau stop), TV; the floors' table gives it, and it with the simplex build in brackets.",
           f"- infer 2k: `model(X)` for 2,000 uniform interior points, median of {o['infer_repeat']}. "
           f"bind 100k: `applications.bind(model, X)` of {o['bind_points']:,} uniform interior points "
           f"(median of {o['bind_repeat']}, scaled to 100,000), inside check included.",
           ]
    (BENCH / f"{name}.md").write_text("\n".join(md) + "\n")
    print("\n".join(md))
    _plots(res, slopes, name, data["quick"])


def _floors(res: list[dict]) -> list[dict]:
    out = []
    for r in res:
        if r["dim"] == 3 and r["K_target"] == 450:
            ok = "build_s" in r
            out.append({"check": f"3D {r['source']} K={r['K']}: simplex build time",
                        "measured": f"{r['build_s']:.1f} s" if ok else r.get("error"), "floor": "<= 60 s",
                        "met": ok and r["build_s"] <= FLOORS["build3d_s"]})
            out.append({"check": f"3D {r['source']} K={r['K']}: build peak memory (whole process / build only)",
                        "measured": f"{r['build_peak_mb'] / 1024:.2f} / {r['build_mem_mb'] / 1024:.2f} GB" if ok
                        else r.get("error"), "floor": "<= 4 GB",
                        "met": ok and r["build_peak_mb"] / 1024 <= FLOORS["build3d_gb"]})
            if "full_fit_s" in r:
                out.append({"check": f"3D {r['source']} K={r['K']}: default-preset fit (measured: "
                                     f"{r['full_fit_steps']} steps, stopped by {r['full_fit_stopped_by']}; "
                                     f"simplex build + fit)",
                            "measured": f"{r['full_fit_s']:.0f} s ({r['build_s'] + r['full_fit_s']:.0f} s)",
                            "floor": "<= 300 s", "met": r["full_fit_s"] <= FLOORS["fit3d_s"]})
                continue
            f = "fit_est_s" in r
            out.append({"check": f"3D {r['source']} K={r['K']}: default-preset fit (estimate: "
                                 f"{r.get('fit_steps_max', '?')} steps x s/step + set-up)",
                        "measured": f"{r['fit_est_s']:.0f} s" if f else r.get("error"), "floor": "<= 300 s",
                        "met": f and r["fit_est_s"] <= FLOORS["fit3d_s"]})
        if r["dim"] == 2 and r["K_target"] == 1000:
            ok = "build_s" in r
            out.append({"check": f"2D {r['source']} K={r['K']}: simplex build time",
                        "measured": f"{r['build_s']:.1f} s" if ok else r.get("error"), "floor": "<= 30 s",
                        "met": ok and r["build_s"] <= FLOORS["build2d_s"]})
    return out


def _plots(res: list[dict], slopes: dict, name: str, quick: bool) -> None:
    from matplotlib.figure import Figure  # no pyplot: the caller's backend is left alone

    panels = [("time (s)", ["build_s", "search_seconds", "coverage_s", "enum_s"]),
              ("memory (MB)", ["build_mem_mb", "enum_mem_mb"]),
              ("count", ["kept", "candidates_tested", "interior_found", "enum_interior"]),
              ("fit / inference / binding", ["step_s", "infer2k_ms", "bind100k_s"])]
    labels = dict(QUANTITIES) | {"enum_mem_mb": "old enumeration memory (MB)"}
    marks = {"horse": "o", "armadillo": "s", "woody": "o", "gecko": "s"}
    for dim in (2, 3):
        rr = [r for r in res if r["dim"] == dim]
        if not rr:
            continue
        fig = Figure(figsize=(20, 4.6))
        axs = fig.subplots(1, 4)
        for ax, (title, keys) in zip(axs, panels):
            for ci, k in enumerate(keys):
                col = f"C{ci}"
                for src in sorted({r["source"] for r in rr}):
                    pts = sorted((r["K"], r[k]) for r in rr if r["source"] == src and isinstance(r.get(k), (int, float))
                                 and r[k] > 0)
                    if not pts:
                        continue
                    s = slopes[dim].get(k)
                    lab = f"{labels[k]} ({src})" + (f", K^{s:.2f}" if s is not None and src == sorted(
                        {r['source'] for r in rr})[0] else "")
                    ax.loglog(*zip(*pts), marker=marks[src], color=col, ls="-" if marks[src] == "o" else "--",
                              label=lab)
            ax.set_xlabel("cage vertices K")
            ax.set_title(f"{dim}D: {title}")
            ax.grid(True, which="both", alpha=0.3)
            ax.legend(fontsize=7)
        fig.tight_layout()
        fn = BENCH / (f"bench_scale_{dim}d_quick.png" if quick else f"bench_scale_{dim}d.png")
        fig.savefig(fn, dpi=110)


if __name__ == "__main__":
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--quick", action="store_true", help="K up to 200 (3D) / 250 (2D), fewer repeats")
    ap.add_argument("--replot", action="store_true", help="only rewrite the .md and plots from the .json")
    ap.add_argument("--sizes2", type=int, nargs="*", help="2D cage sizes (default 25 ... 1000)")
    ap.add_argument("--sizes3", type=int, nargs="*", help="3D cage sizes (default 50 ... 600)")
    ap.add_argument("--light", action="store_true", help="the quick run's repeats at the given sizes")
    a = ap.parse_args()
    main(a.quick, a.replot, a.sizes2, a.sizes3, a.light)
