"""The CUDA path against the CPU one: fit, constraints, agreement, inference and binding times.

Run on the GPU machine by ``make gpu-check`` (``python -m bench.gpu_check --device cuda``): for one
2D and one 3D cage (woody and the horse from ``../shared/data`` or the copy ``make gpu-wheels``
puts in ``.whl/data``; else the bundled gingerbread and bishop, which the table names):

- builds the virtual simplices (CPU) and fits the default preset on the device (TV energy);
- checks the device model's constraints at 20,000 interior points (W >= 0, sum W = 1, W V = x
  relative to the cage size) and the Lagrange property at the cage vertices;
- moves the same weights to the CPU and compares W at the same points (max abs difference);
- times inference of 2,000 points (median of 15, synchronized) and binding of the mesh with the
  model on the device and on the CPU, and MVC binding (CPU only).

Writes ``bench/bench_gpu.md`` (+ .json, with any failure's traceback). With ``--device cpu`` it is
a smoke test of this script and writes ``bench/bench_gpu_quick.*`` (ignored) instead: no CPU
figure goes into the GPU table. A time guard (``--budget``) stops a fit that runs long (its best
checkpoint is kept) and skips the phases that no longer fit, saying so in the table. Every failure
prints one ``FAILED`` line; the exit code is 1 if any check failed, 2 if nothing could run.
"""
from __future__ import annotations

import argparse
import statistics
import sys
import time
import traceback
from pathlib import Path

import numpy as np

from bench.common import BENCH, DATA, write_table

CASES = {  # name: (shared cage, shared mesh, bundled stand-in cage, mesh)
    "2d": ("woody", "2d/woody_cage.txt", "2d/woody_mesh.obj", "gingerbread", "2d/gingerbread_cage.txt",
           "2d/gingerbread_mesh.obj"),
    "3d": ("horse", "3d/horse_cage.obj", "3d/horse_mesh.obj", "bishop", "3d/bishop_cage.obj",
           "3d/bishop_mesh.obj"),
}
CARRIED = BENCH.parent / ".whl" / "data"  # filled by `make gpu-wheels`
TOL = {"min": 1e-12, "sum": 1e-9, "repro": 1e-9, "lagrange": 1e-9, "agree": 1e-4}


class TimeGuard:
    """Seconds left of the whole run; ``fit_callback`` stops a fit (keeping its best checkpoint)
    once less than ``reserve`` seconds remain for the phases after it."""

    def __init__(self, budget: float, reserve: float):
        self.end = time.perf_counter() + budget
        self.reserve = reserve

    def left(self) -> float:
        return self.end - time.perf_counter()

    def fit_callback(self, step: int, loss: float) -> None:
        if self.left() < self.reserve:
            raise KeyboardInterrupt  # AdamLoop: stop and keep the best checkpoint


def find_case(key: str, bundled_only: bool):
    """(label, source, cage path, mesh path) of the case, shared data first."""
    from vbc.demo import bundled

    name, cage_rel, mesh_rel, b_name, b_cage, b_mesh = CASES[key]
    if not bundled_only:
        for root, where in ((DATA, "shared data"), (CARRIED, ".whl/data copy of shared data")):
            if (root / cage_rel).is_file() and (root / mesh_rel).is_file():
                return name, where, root / cage_rel, root / mesh_rel
    return b_name, "bundled (shared data not found)" if not bundled_only else "bundled", bundled(b_cage), bundled(b_mesh)


def sync(device: str) -> None:
    import torch

    if device == "cuda":
        torch.cuda.synchronize()


def median_synced(fn, device: str, repeat: int, warmup: int = 2) -> float:
    """Median wall time of ``fn()`` in seconds, the device synchronized around each call."""
    for _ in range(warmup):
        fn()
    ts = []
    for _ in range(repeat):
        sync(device)
        t = time.perf_counter()
        fn()
        sync(device)
        ts.append(time.perf_counter() - t)
    return statistics.median(ts)


def constraint_errors(W: np.ndarray, V: np.ndarray, X: np.ndarray) -> dict:
    """Worst violations of W (n, K) at X (n, d) for cage vertices V (K, d)."""
    scale = float(np.ptp(V, axis=0).max())
    return {"finite": bool(np.isfinite(W).all()), "min": float(W.min()),
            "sum": float(np.abs(W.sum(1) - 1).max()), "repro": float(np.abs(W @ V - X).max() / scale)}


def run_case(key: str, args, guard: TimeGuard, failures: list) -> dict:
    """All figures of one case; a phase that fails or does not fit in the time left is recorded
    as such and the phases that need it are skipped."""
    import torch

    import vbc
    from vbc.applications.binding import bind
    from vbc.baselines.mvc import MeanValueCoordinates
    from vbc.geometry import read_cage, read_mesh, sample_inside
    from vbc.simplices import build_virtual_simplices

    name, source, cage_path, mesh_path = find_case(key, args.bundled)
    r: dict = {"case": name, "source": source}
    ctx: dict = {}

    def phase(label: str, fn, need: float = 0.0) -> bool:
        if guard.left() < need:
            r[label] = "not run (time guard)"
            print(f"SKIPPED {name} {label}: {guard.left():.0f} s left (time guard)", flush=True)
            return False
        try:
            fn()
            return True
        except Exception as e:  # noqa: BLE001 - every failure is reported, the rest goes on
            line = f"{type(e).__name__}: {str(e).splitlines()[0] if str(e) else ''}"
            r[label] = f"failed: {line}"
            failures.append({"case": name, "phase": label, "error": line, "traceback": traceback.format_exc()})
            print(f"FAILED {name} {label}: {line}", flush=True)
            return False

    def load():
        ctx["cage"] = cage = read_cage(cage_path)
        ctx["mesh_v"] = read_mesh(mesh_path).V
        rng = np.random.default_rng(7)
        ctx["X"] = cage.norm.from_unit(sample_inside(cage, args.points, rng))
        r.update(K=cage.n_vertices, mesh_vertices=len(ctx["mesh_v"]))

    def simplices():
        t = time.perf_counter()
        ctx["vs"] = build_virtual_simplices(ctx["cage"], ctx["mesh_v"], seed=0)
        r.update(simplices=len(ctx["vs"].simplices), simplex_build_s=time.perf_counter() - t)

    def fit():
        if args.device == "cuda":
            torch.cuda.reset_peak_memory_stats()
        t = time.perf_counter()
        m = vbc.fit(ctx["cage"], ctx["mesh_v"], energy="tv", device=args.device, quiet=True, steps=args.steps,
                    simplices=ctx["vs"], callback=guard.fit_callback)
        sync(args.device)
        rep = m.report
        ctx["model"] = m
        r.update(fit_wall_s=time.perf_counter() - t, fit_s=rep.seconds, steps_done=rep.steps_done,
                 steps_asked=m.meta["train"]["steps"],
                 stopped_by="time guard" if rep.stopped_by == "interrupt" else rep.stopped_by,
                 ms_per_step=1e3 * rep.seconds / max(rep.steps_done, 1), best_step=rep.best_step,
                 best_energy=rep.best_loss, backend=m.backend)
        if args.device == "cuda":
            r["fit_peak_mib"] = torch.cuda.max_memory_allocated() / 2 ** 20

    def constraints():
        m, cage = ctx["model"], ctx["cage"]
        ctx["W_dev"] = W = m(ctx["X"])
        err = constraint_errors(W, cage.V, ctx["X"])
        r.update(W_finite=err["finite"], W_min=err["min"], sum_err=err["sum"], repro_err=err["repro"],
                 lagrange_err=float(np.abs(m(cage.V) - np.eye(cage.n_vertices)).max()))

    def infer_dev():
        m, X2 = ctx["model"], ctx["X"][:2000]
        r["infer_dev_ms"] = 1e3 * median_synced(lambda: m(X2), args.device, args.repeat)

    def bind_dev():
        m = ctx["model"]
        bind(m, ctx["mesh_v"][:1000])  # warm-up (locator, kernels)
        sync(args.device)
        t = time.perf_counter()
        b = bind(m, ctx["mesh_v"])
        sync(args.device)
        r.update(bind_dev_s=time.perf_counter() - t, bind_dev_repro=b.meta["reproduction_error"])

    def to_cpu():
        m = ctx["model"].to("cpu")
        r["cpu_backend"] = m.backend
        W = m(ctx["X"])
        r["agree_max_abs"] = float(np.abs(W - ctx["W_dev"]).max())

    def infer_cpu():
        m, X2 = ctx["model"], ctx["X"][:2000]
        r["infer_cpu_ms"] = 1e3 * median_synced(lambda: m(X2), "cpu", args.repeat)

    def bind_cpu():
        m = ctx["model"]
        bind(m, ctx["mesh_v"][:1000])
        t = time.perf_counter()
        b = bind(m, ctx["mesh_v"])
        r.update(bind_cpu_s=time.perf_counter() - t, bind_cpu_repro=b.meta["reproduction_error"])

    def bind_mvc():
        mvc = MeanValueCoordinates(ctx["cage"])
        bind(mvc, ctx["mesh_v"][:1000])
        t = time.perf_counter()
        bind(mvc, ctx["mesh_v"])
        r["bind_mvc_s"] = time.perf_counter() - t

    ok = phase("load", load) and phase("simplices", simplices, need=30)
    if ok and phase("fit", fit, need=60):
        phase("constraints", constraints, need=10)
        phase("infer_dev", infer_dev, need=10)
        phase("bind_dev", bind_dev, need=20)
        if phase("to_cpu", to_cpu, need=10):
            phase("infer_cpu", infer_cpu, need=10)
            phase("bind_cpu", bind_cpu, need=30)
    if ok:
        phase("bind_mvc", bind_mvc, need=20)
    r["status"] = "; ".join(f"{k} {v}" for k, v in r.items() if isinstance(v, str)
                            and v.startswith(("failed", "not run"))) or "all phases ran"
    print(f"done {name}: " + ", ".join(f"{k}={v:.4g}" if isinstance(v, float) else f"{k}={v}"
                                       for k, v in r.items()), flush=True)
    return r


def verdicts(r: dict, failures: list) -> None:
    """Append a FAILED entry for each measured figure outside its tolerance."""
    checks = [("W_min", lambda v: v >= -TOL["min"], f">= -{TOL['min']:g}"),
              ("sum_err", lambda v: v <= TOL["sum"], f"<= {TOL['sum']:g}"),
              ("repro_err", lambda v: v <= TOL["repro"], f"<= {TOL['repro']:g}"),
              ("lagrange_err", lambda v: v <= TOL["lagrange"], f"<= {TOL['lagrange']:g}"),
              ("agree_max_abs", lambda v: v <= TOL["agree"], f"<= {TOL['agree']:g}"),
              ("W_finite", lambda v: v is True, "True")]
    for key, good, want in checks:
        v = r.get(key)
        if isinstance(v, (bool, float)) and not good(v):
            line = f"{key} = {v:.3g} (want {want})" if isinstance(v, float) else f"{key} = {v} (want {want})"
            failures.append({"case": r["case"], "phase": "check", "error": line})
            print(f"FAILED {r['case']} check: {line}", flush=True)


ROWS = [  # (key, label)
    ("status", "phases"), ("source", "data"), ("K", "cage vertices"), ("mesh_vertices", "mesh vertices"),
    ("simplices", "virtual simplices kept"), ("simplex_build_s", "simplex build, CPU (s)"),
    ("steps_done", "fit steps done"), ("steps_asked", "fit steps asked"), ("stopped_by", "fit stopped by"),
    ("fit_s", "fit on {dev} (s)"), ("ms_per_step", "fit per step on {dev} (ms)"),
    ("fit_peak_mib", "fit peak GPU memory (MiB)"), ("best_energy", "best checkpoint TV (unit frame)"),
    ("backend", "backend on {dev}"),
    ("W_min", "min W ({n} interior points)"), ("sum_err", "max \\|sum W - 1\\|"),
    ("repro_err", "max \\|W V - x\\| / cage size"), ("lagrange_err", "max \\|W(v_i) - e_i\\| (cage vertices)"),
    ("cpu_backend", "backend on cpu"), ("agree_max_abs", "max \\|W_{dev} - W_cpu\\| (same weights)"),
    ("infer_dev_ms", "inference 2,000 points on {dev} (ms, median of {rep})"),
    ("infer_cpu_ms", "inference 2,000 points on cpu (ms, median of {rep})"),
    ("bind_dev_s", "bind mesh, VBC on {dev} (s)"), ("bind_cpu_s", "bind mesh, VBC on cpu (s)"),
    ("bind_mvc_s", "bind mesh, MVC on cpu (s)"),
    ("bind_dev_repro", "bind ({dev}): max \\|W V - x\\| / cage size"),
]


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--device", default="cuda", help="cuda (the check) or cpu (a smoke test of this script)")
    ap.add_argument("--steps", type=int, default=None, help="fit steps (default: the preset's)")
    ap.add_argument("--budget", type=float, default=320.0, help="seconds for the whole run (time guard)")
    ap.add_argument("--points", type=int, default=20000, help="interior points for the constraint checks")
    ap.add_argument("--repeat", type=int, default=15, help="timed repeats of inference")
    ap.add_argument("--cases", default="2d,3d", help="comma-separated subset of 2d,3d")
    ap.add_argument("--bundled", action="store_true", help="use the bundled cages even if shared data exists")
    args = ap.parse_args(argv)

    t_start = time.perf_counter()
    try:
        import torch
    except ImportError as e:
        print(f"error: torch does not import ({e}): run on a machine with PyTorch", flush=True)
        return 2
    if args.device not in ("cuda", "cpu"):
        print(f"error: --device {args.device!r}: use cuda or cpu", flush=True)
        return 2
    if args.device == "cuda" and not torch.cuda.is_available():
        print("error: no CUDA device: run make gpu-check on the GPU machine", flush=True)
        return 2
    cases = [c.strip() for c in args.cases.split(",") if c.strip()]
    if not cases or any(c not in CASES for c in cases):
        print(f"error: --cases {args.cases!r}: use a comma-separated subset of {','.join(CASES)}", flush=True)
        return 2
    try:
        import vbc  # noqa: F401
    except ImportError as e:
        print(f"error: vbc does not import ({e}): run make gpu-check (it installs the wheels of .whl)", flush=True)
        return 2

    dev_name = torch.cuda.get_device_name(0) if args.device == "cuda" else "cpu (smoke test)"
    print(f"gpu_check: device {dev_name}, torch {torch.__version__}, CUDA {torch.version.cuda}, "
          f"vbc from {Path(vbc.__file__).parent}", flush=True)
    guard = TimeGuard(args.budget, reserve=90.0 if len(cases) > 1 else 45.0)
    failures: list = []
    results = []
    for i, key in enumerate(cases):
        # the first case's fit leaves time for the rest of its phases and the next case
        guard.reserve = 90.0 * (len(cases) - i) if i < len(cases) - 1 else 45.0
        r = run_case(key, args, guard, failures)
        verdicts(r, failures)
        results.append(r)

    dev = args.device
    header = ["quantity"] + [r["case"] for r in results]
    rows = [[label.format(dev=dev, n=f"{args.points:,}", rep=args.repeat)] + [r.get(key, "-") for r in results]
            for key, label in ROWS]
    notes = [f"Device: {dev_name}; torch {torch.__version__} (CUDA {torch.version.cuda}); default preset "
             f"('fast'), TV energy, seed 0, steps {'the preset default' if args.steps is None else args.steps}.",
             "Fit time is the Adam loop's (model.report.seconds); the simplex build runs on the CPU. "
             "Binding times are one timed run after a 1,000-vertex warm-up. "
             f"Tolerances: W >= -{TOL['min']:g}, sum and W V errors <= {TOL['sum']:g}, "
             f"Lagrange <= {TOL['lagrange']:g}, {dev} vs cpu <= {TOL['agree']:g}.",
             f"Made by `make gpu-check` (bench/gpu_check.py) in {time.perf_counter() - t_start:.0f} s. "
             + (f"{len(failures)} FAILED: " + "; ".join(f"{f['case']} {f['phase']}: {f['error']}" for f in failures)
                if failures else "All checks passed.")]
    name = "bench_gpu" if dev == "cuda" else "bench_gpu_quick"
    write_table(name, f"The CUDA path against the CPU path ({dev_name})", header, rows, notes="\n\n".join(notes),
                extra={"device": dev_name, "torch": torch.__version__, "cuda": torch.version.cuda,
                       "results": results, "failures": failures, "args": vars(args)})
    print(f"gpu_check: {'FAILED ' + str(len(failures)) if failures else 'all checks passed'}; "
          f"wrote bench/{name}.md in {time.perf_counter() - t_start:.0f} s", flush=True)
    return 1 if failures else 0


if __name__ == "__main__":
    sys.exit(main())
