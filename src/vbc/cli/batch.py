"""``vbc batch``: run a JOBS file (many cages, meshes and poses) locally or on a Ray cluster."""
from __future__ import annotations

import sys

from .common import add_output_flags, emit_json


def register(sub) -> None:
    p = sub.add_parser("batch", help="run many jobs (fit, fine-tune, bind, deform, figures) from a JOBS file",
                       description="Run the jobs of a TOML file: each [[job]] names a cage, a mesh and what to "
                                   "produce (see vbc.batch.jobs for the keys); outputs go to OUTDIR/<job>/. A "
                                   "rerun skips unchanged steps. Exit 1 when a job failed, 2 for a bad JOBS file, "
                                   "130 after Ctrl-C (finished steps are kept).")
    p.add_argument("jobs", metavar="JOBS.toml")
    p.add_argument("-o", "--output", required=True, metavar="OUTDIR", help="output folder (created if missing)")
    p.add_argument("--engine", choices=["local", "ray"], default="local",
                   help="local: a process pool on this machine (default); ray: Ray tasks (pip install 'vbc[ray]')")
    p.add_argument("--address", metavar="ADDR",
                   help="join a running Ray cluster (e.g. 10.0.0.5:6379 or auto); default: start a local one")
    p.add_argument("--workers", type=int, metavar="N",
                   help="local processes, or CPUs of the local Ray instance (default: the CPU count)")
    add_output_flags(p)
    p.set_defaults(func=run)


def run(args) -> int:
    from ..batch import load_jobs, run_batch

    jobs = load_jobs(args.jobs)
    summary = run_batch(jobs, args.output, engine=args.engine, workers=args.workers, address=args.address,
                        quiet=args.quiet or args.json)
    n_failed = sum(r["status"] == "failed" for r in summary["jobs"])
    if args.json:
        emit_json(summary)
    elif summary["interrupted"]:
        n = sum(r["status"] != "failed" for r in summary["jobs"])
        print(f"vbc: interrupted: {n} of {len(jobs)} jobs finished; finished steps are kept, rerun the same "
              f"command to resume", file=sys.stderr)
    elif args.quiet:  # no progress, but why a job failed (exit 1) is still said
        for r in summary["jobs"]:
            if r["status"] == "failed":
                print(f"vbc: error: job {r['name']!r} failed: {r['error']}", file=sys.stderr)
    else:
        n = {s: sum(r["status"] == s for r in summary["jobs"]) for s in ("done", "skipped")}
        print(f"{len(jobs)} jobs in {summary['seconds']:.1f} s: {n['done']} done, {n['skipped']} unchanged, "
              f"{n_failed} failed; summary in {args.output}/summary.md")
    if summary["interrupted"]:
        return 130
    return 1 if n_failed else 0
