"""``vbc batch`` engines side by side: eight small jobs, local pool at 1 and 2 workers, Ray at 2 CPUs.

The jobs: the bundled gingerbread (2D) and sphere (3D) cages with their meshes, four seeds each,
a short fit (``--steps``), a binding and one deformed mesh (the sphere's bundled deformed cage, a
shear of the gingerbread cage). First the jobs run in-process one by one (:func:`vbc.batch.run_phase`,
no pool: a warm-up that also fills numba's kernel cache), then each engine runs the same JOBS file
into a fresh folder, one after the other in this one process run.

- wall: the whole ``run_batch`` call (the Ray row includes starting and stopping the local Ray
  instance; ``ray_start`` is that part alone, measured by a separate ``ray.init`` / ``shutdown``);
- work: the sum of the jobs' own times, measured inside the workers;
- speed-up: local at 1 worker / this row;
- overhead per job: (wall - work / workers) / jobs: process start, imports, scheduling.

Run: ``.venv/bin/python -m bench.bench_batch [--steps N]`` (writes bench/bench_batch.md / .json).
"""
from __future__ import annotations

import argparse
import tempfile
import time
from pathlib import Path

import numpy as np

from .common import write_table

DATA = Path(__file__).resolve().parents[1] / "src" / "vbc" / "data"


def make_jobs(d: Path, steps: int) -> Path:
    V = np.loadtxt(DATA / "2d" / "gingerbread_cage.txt")
    c = V.mean(0)
    np.savetxt(d / "ginger_pose.txt", (V - c) @ np.array([[1.1, 0.15], [0.0, 0.95]]) + c)
    lines = ["[defaults]", f"steps = {steps}", "batch = 1000", ""]
    for seed in range(4):
        lines += ["[[job]]", f'name = "ginger{seed}"', f'cage = "{DATA / "2d" / "gingerbread_cage.txt"}"',
                  f'mesh = "{DATA / "2d" / "gingerbread_mesh.obj"}"', 'deform = ["ginger_pose.txt"]',
                  f"seed = {seed}", ""]
        lines += ["[[job]]", f'name = "sphere{seed}"', f'cage = "{DATA / "3d" / "sphere_cage.obj"}"',
                  f'mesh = "{DATA / "3d" / "sphere_mesh.obj"}"',
                  f'deform = ["{DATA / "3d" / "sphere_cage_deformed.obj"}"]', f"seed = {seed}", ""]
    (d / "jobs.toml").write_text("\n".join(lines))
    return d / "jobs.toml"


def main(argv=None) -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--steps", type=int, default=20, help="fit steps per job (default 20)")
    args = ap.parse_args(argv)

    from vbc.batch import load_jobs, run_batch, run_phase

    import os

    rows, extra = [], {"steps": args.steps, "load_average_before": os.getloadavg()[0]}
    with tempfile.TemporaryDirectory(prefix="vbc_bench_batch") as tmp:
        tmp = Path(tmp)
        jobs = load_jobs(make_jobs(tmp, args.steps))
        n = len(jobs)
        t = time.perf_counter()
        for j in jobs:
            rec = run_phase(j.as_dict(), str(tmp / "inproc"))
            assert rec["status"] == "done", rec["error"]
        work = time.perf_counter() - t
        extra["in_process_seconds"] = work
        try:
            import ray

            t = time.perf_counter()
            ray.init(num_cpus=2, include_dashboard=False, log_to_driver=False, configure_logging=False)
            ray.shutdown()
            extra["ray_start_seconds"] = time.perf_counter() - t
        except ImportError:
            ray = None
        configs = [("local", 1), ("local", 2)] + ([("ray", 2)] if ray else [])
        base = None
        for engine, w in configs:
            t = time.perf_counter()
            s = run_batch(jobs, tmp / f"{engine}{w}", engine=engine, workers=w, quiet=True)
            wall = time.perf_counter() - t
            assert all(r["status"] == "done" for r in s["jobs"]), [r["error"] for r in s["jobs"]]
            base = base or wall
            busy = sum(r["seconds"] for r in s["jobs"])
            rows.append([f"{engine}, {w} {'worker' if engine == 'local' else 'CPU'}{'s' if w > 1 else ''}",
                         n, wall, busy, base / wall, (wall - busy / w) / n])
    extra["load_average_after"] = os.getloadavg()[0]
    notes = (f"{n} jobs (4 gingerbread 2D + 4 sphere 3D; fit {args.steps} steps, batch 1000, bind, one deformed "
             f"mesh each). The same jobs in-process one by one (warm-up): {extra['in_process_seconds']:.1f} s. "
             + (f"Starting and stopping a local Ray instance alone: {extra['ray_start_seconds']:.1f} s (included "
                "in the Ray row). " if "ray_start_seconds" in extra else "Ray not installed: no Ray row. ")
             + "Work = the jobs' own times summed (inside the workers); overhead per job = (wall - work / workers) "
               "/ jobs. One run of each, in this order, on a "
               f"machine shared with other work (1-minute load average {extra['load_average_before']:.1f} before, "
               f"{extra['load_average_after']:.1f} after, on {os.cpu_count()} cores): compare the work column "
               "between rows to see how much the machine's load changed during the run.")
    write_table("bench_batch", "vbc batch: local pool vs Ray (eight small jobs)",
                ["engine", "jobs", "wall s", "work s", "speed-up vs local 1", "overhead per job s"], rows, notes, extra)


if __name__ == "__main__":
    main()
