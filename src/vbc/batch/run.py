"""Run a list of jobs on an engine and write ``summary.json`` / ``summary.md``.

Engines:

- ``local`` (default): a :class:`concurrent.futures.ProcessPoolExecutor` (spawn) on this machine,
  ``workers`` processes, each job one task; torch / numba threads split evenly between workers.
- ``ray``: each job is two Ray tasks (``train`` with the job's CPUs and a GPU for ``device =
  "cuda"``; ``apply`` on CPUs), retried ``retries`` times when their worker dies. ``address`` joins
  a running cluster; without it a local Ray instance with ``workers`` CPUs is started and stopped.
"""
from __future__ import annotations

import json
import os
import socket
import sys
import time
from pathlib import Path

from ..errors import VBCError
from .jobs import Job
from .steps import run_phase

ENGINES = ("local", "ray")
PROBE_S = 5.0
"""Seconds to wait for a TCP answer from ``--address`` before Ray is asked to join it."""
INTERRUPTED = "interrupted; rerun the batch to resume"
MAX_WORKERS = 4096
"""The most local processes or local Ray CPUs (``--workers``; as a job's ``num_cpus``)."""


def _blank(job: Job, error: str) -> dict:
    return {"name": job.name, "status": "failed", "error": error, "seconds": 0.0, "outputs": [], "steps": [],
            "results": {}}


# --------------------------------------------------------------------------- local engine
def _init_worker(threads: int) -> None:
    import signal

    signal.signal(signal.SIGINT, signal.SIG_IGN)  # the parent handles Ctrl-C and stops the pool
    import numba  # already imported with vbc: its thread count is set by a call, not the environment
    import torch

    torch.set_num_threads(threads)
    numba.set_num_threads(min(threads, numba.config.NUMBA_NUM_THREADS))


def _run_local(jobs, outdir, workers, on_done):
    """Each job a task of a process pool. A worker that dies (killed, out of memory) breaks the
    pool and every task in it: the jobs that had not finished run again in a new pool, and a job
    that was running (its :data:`~vbc.batch.steps.RUNNING` marker is there) counts an attempt,
    failing after its ``retries``."""
    import multiprocessing
    from concurrent.futures import ProcessPoolExecutor, as_completed
    from concurrent.futures.process import BrokenProcessPool

    from .steps import RUNNING

    threads = max(1, (os.cpu_count() or 1) // workers)
    # a killed worker leaves its semaphores to multiprocessing's resource tracker, which warns about
    # them at exit (two lines after the summary): the tracker is started with this environment
    quiet_tracker = "ignore::UserWarning:multiprocessing.resource_tracker"
    if quiet_tracker not in os.environ.get("PYTHONWARNINGS", ""):
        os.environ["PYTHONWARNINGS"] = ",".join(filter(None, [os.environ.get("PYTHONWARNINGS"), quiet_tracker]))
    deaths = {j.name: 0 for j in jobs}
    for j in jobs:  # markers an earlier, killed batch left
        try:
            (Path(outdir) / j.name / RUNNING).unlink(missing_ok=True)
        except OSError:  # OUTDIR/<job> is a file: the job says so when it runs
            pass
    todo = list(jobs)
    while todo:
        ex = ProcessPoolExecutor(max_workers=min(workers, len(todo)), mp_context=multiprocessing.get_context("spawn"),
                                 initializer=_init_worker, initargs=(threads,))
        futs = {ex.submit(run_phase, j.as_dict(), str(outdir)): j for j in todo}
        broken = []
        try:
            for f in as_completed(futs):
                try:
                    on_done(f.result())
                except BrokenProcessPool:
                    broken.append(futs[f])
            ex.shutdown()
        except KeyboardInterrupt:
            procs = list((getattr(ex, "_processes", None) or {}).values())
            ex.shutdown(wait=False, cancel_futures=True)
            for p in procs:  # steps in flight are lost (their outputs are written atomically)
                p.terminate()
            for p in procs:
                p.join(5)
            raise
        todo = []
        for j in broken:
            marker = Path(outdir) / j.name / RUNNING
            if marker.exists():  # it was running when a worker died
                deaths[j.name] += 1
                marker.unlink(missing_ok=True)
            if deaths[j.name] > j.retries:
                on_done(_blank(j, f"its worker process died ({deaths[j.name]} times; out of memory, or killed)"))
            else:
                todo.append(j)


# --------------------------------------------------------------------------- ray engine
def vbc_batch_phase(job_dict: dict, outdir: str, phase: str, previous: dict | None = None) -> dict:
    """The Ray task: one phase of one job (see :func:`vbc.batch.steps.run_phase`)."""
    import torch

    torch.set_num_threads(max(1, int(job_dict.get("num_cpus", 1))))
    return run_phase(job_dict, outdir, phase, previous)


def _ray():
    try:
        import ray
    except ImportError:
        raise VBCError("--engine ray needs Ray: pip install 'vbc[ray]' (or pip install 'ray>=2.9')")
    return ray


def ray_head(address: str) -> tuple[str, int] | None:
    """(host, port) that a Ray address names ("HOST:PORT", "ray://HOST:PORT", "[IPv6]:PORT"), or
    None for one Ray resolves by itself ("auto", "local", no port)."""
    a = address.strip().split("://", 1)[-1].split("/", 1)[0]
    host, sep, port = a.rpartition(":")
    if not sep or not host or not port.isdigit() or not 0 < int(port) < 65536:
        return None
    return host.strip("[]"), int(port)


def probe_head(address: str, timeout: float = PROBE_S) -> None:
    """Raise VBCError unless something accepts a TCP connection at the address's host and port.

    Why: ``ray.init`` keeps retrying an address where nothing listens before it fails
    (its GCS connection retries); a refused or silent port is known in at most ``timeout`` s."""
    head = ray_head(address)
    if head is None:
        return
    try:
        socket.create_connection(head, timeout=timeout).close()
    except OSError as e:
        why = e.strerror or str(e) or type(e).__name__
        raise VBCError(f"cannot join Ray at {address}: cannot reach {head[0]}:{head[1]} ({why}); "
                       f"start the head there (ray start --head --port={head[1]}) or fix --address")


def _run_ray(jobs, outdir, workers, address, on_done):
    ray = _ray()
    kw = dict(include_dashboard=False, log_to_driver=False, configure_logging=False)
    if address:
        probe_head(address)
    try:
        if address:
            ray.init(address=address, **kw)
        else:
            ray.init(num_cpus=workers, **kw)
    except Exception as e:  # noqa: BLE001 - ConnectionError and Ray's own errors
        raise VBCError(f"cannot start or join Ray{f' at {address}' if address else ''}: "
                       f"{str(e).splitlines()[0] if str(e) else type(e).__name__}")
    need = next((j for j in jobs if j.num_gpus), None)
    if need is not None and not ray.cluster_resources().get("GPU", 0):
        ray.shutdown()
        raise VBCError(f"job {need.name!r}: device: {need.device!r}, but the Ray cluster has no GPU (its tasks "
                       "would wait for one forever); use device = \"cpu\" or \"auto\", or join a cluster with GPUs")
    task = ray.remote(vbc_batch_phase)
    refs = {}
    try:
        for j in jobs:
            opts = dict(num_cpus=j.num_cpus, max_retries=j.retries, retry_exceptions=False)
            train = task.options(num_gpus=j.num_gpus, name=f"vbc_batch_phase:train:{j.name}", **opts)
            apply = task.options(name=f"vbc_batch_phase:apply:{j.name}", **opts)
            t = train.remote(j.as_dict(), str(outdir), "train")
            refs[apply.remote(j.as_dict(), str(outdir), "apply", t)] = j
        pending = list(refs)
        while pending:
            done, pending = ray.wait(pending, num_returns=1)
            for r in done:
                try:
                    on_done(ray.get(r))
                except Exception as e:  # noqa: BLE001 - a task that failed for good (retries used up)
                    msg = str(e).strip().splitlines()
                    on_done(_blank(refs[r], f"Ray task failed: {msg[0] if msg else type(e).__name__}"))
    except KeyboardInterrupt:
        for r in refs:
            ray.cancel(r, force=True)
        raise
    finally:
        ray.shutdown()  # disconnects from a cluster; stops the instance started here


# --------------------------------------------------------------------------- checks
def check_outputs_spare_inputs(jobs: list[Job], outdir: Path) -> None:
    """VBCError where a job's input file is a file some job writes under ``outdir`` (a mesh kept
    at ``OUTDIR/j/deformed_x.obj`` that job j's deform step would overwrite, or another job's
    output, which the jobs, running at once, would race on)."""
    from .steps import plan

    written = {}
    for j in jobs:
        jobdir = (outdir / j.name).resolve()
        for step in plan(j, jobdir):
            for f in step.outputs:
                written[str(jobdir / f)] = (j.name, step.name)
    for f in ("summary.json", "summary.md"):
        written[str((outdir / f).resolve())] = ("", "summary")
    for j in jobs:
        for key, paths in (("cage", [j.cage]), ("mesh", [j.mesh] if j.mesh else []), ("deform", j.deform),
                           ("finetune", j.finetune)):
            for x in paths:
                w = written.get(str(Path(x).resolve()))
                if w is not None:
                    who = "the batch's summary" if not w[0] else f"job {w[0]!r}'s {w[1]} step"
                    raise VBCError(f"job {j.name!r}: {key}: {x} is written by {who} in {outdir}; keep the "
                                   "inputs outside the jobs' output folders (or give another -o)")


# --------------------------------------------------------------------------- batch
def run_batch(jobs: list[Job], outdir, engine: str = "local", workers: int | None = None,
              address: str | None = None, quiet: bool = False, log=None) -> dict:
    """Run ``jobs`` and write ``outdir/summary.json`` and ``summary.md``.

    Parameters
    ----------
    jobs : list of Job
        From :func:`vbc.batch.load_jobs`.
    outdir : path
        Outputs go to ``outdir/<job name>/``; created if missing.
    engine : {"local", "ray"}
    workers : int, optional
        Local processes (default: the CPU count, at most the number of jobs); CPUs of a local Ray
        instance (default: the CPU count). Ignored with ``address``.
    address : str, optional
        A running Ray cluster to join (``--engine ray``).
    quiet : bool
        No progress bar or status lines.
    log : callable, optional
        Called with each per-job status line (default: ``tqdm.write`` to stderr).

    Returns
    -------
    dict
        The summary: ``{"jobs": [{"name", "status", "error", "seconds", "outputs", ...}], ...}``;
        jobs that did not finish because of Ctrl-C are ``failed`` with error "interrupted ..." and
        the summary has ``"interrupted": true``.
    """
    from tqdm.auto import tqdm

    if engine not in ENGINES:
        raise VBCError(f"unknown engine {engine!r}; use local or ray")
    if workers is not None and not 1 <= workers <= MAX_WORKERS:
        raise VBCError(f"--workers {workers}: must be 1 to {MAX_WORKERS}")
    if address and engine != "ray":
        raise VBCError("--address joins a Ray cluster: add --engine ray")
    if engine == "ray":
        _ray()  # a missing Ray fails before any work
    outdir = Path(outdir)
    if outdir.exists() and not outdir.is_dir():
        raise VBCError(f"{outdir}: exists and is not a folder; give a folder for -o")
    check_outputs_spare_inputs(jobs, outdir)
    made = not outdir.exists()
    outdir.mkdir(parents=True, exist_ok=True)
    n_cpu = os.cpu_count() or 1
    t0 = time.perf_counter()
    records: dict[str, dict] = {}
    bar = tqdm(total=len(jobs), desc="jobs", unit="job", file=sys.stderr, disable=quiet or not sys.stderr.isatty(),
               dynamic_ncols=True)  # on a terminal only; the job lines (say) go to a log too
    say = log or (lambda s: tqdm.write(s, file=sys.stderr))

    def on_done(rec):
        records[rec["name"]] = rec
        bar.update(1)
        if not quiet:
            n_run = sum(s["status"] == "done" for s in rec["steps"])
            n_skip = sum(s["status"] == "skipped" for s in rec["steps"])
            what = f"error: {rec['error']}" if rec["status"] == "failed" else \
                f"{n_run} step(s) run, {n_skip} unchanged"
            say(f"{rec['name']}: {rec['status']} in {rec['seconds']:.1f} s ({what})")

    interrupted = False
    try:
        if engine == "local":
            _run_local(jobs, outdir, workers or max(1, min(n_cpu, len(jobs))), on_done)
        else:
            _run_ray(jobs, outdir, workers or n_cpu, address, on_done)
    except KeyboardInterrupt:
        interrupted = True
    except VBCError:  # the engine could not start (nothing ran): leave no empty OUTDIR behind
        if made and not records:
            try:
                outdir.rmdir()
            except OSError:
                pass
        raise
    finally:
        bar.close()
    summary = {"jobs": [records.get(j.name) or _blank(j, INTERRUPTED) for j in jobs], "engine": engine,
               "workers": workers, "address": address, "seconds": time.perf_counter() - t0,
               "interrupted": interrupted}
    write_summary(outdir, summary)
    return summary


def _fmt(x, spec=".4g"):
    return "" if x is None else format(x, spec)


def write_summary(outdir, summary: dict) -> None:
    """``summary.json`` (the records) and ``summary.md`` (a table), both written atomically."""
    from ..geometry.io import atomic_path

    with atomic_path(Path(outdir) / "summary.json") as tmp:
        Path(tmp).write_text(json.dumps(summary, indent=1, default=str))
    rows = ["| job | status | seconds | simplices | fit loss | ARAP energy (before -> after) | outputs | error |",
            "|---|---|---:|---:|---:|---|---|---|"]
    for r in summary["jobs"]:
        res = r.get("results", {})
        simp = res.get("simplices", {}).get("used", res.get("fit", {}).get("simplices"))
        arap = [f"{k.split(':', 1)[1]}: {_fmt(v.get('energy_before'))} -> {_fmt(v.get('energy_after'))}"
                for k, v in res.items() if k.startswith("finetune:")]
        rows.append(f"| {r['name']} | {r['status']} | {r['seconds']:.1f} | {'' if simp is None else simp} | "
                    f"{_fmt(res.get('fit', {}).get('loss'))} | {'; '.join(arap)} | "
                    f"{', '.join(Path(o).name for o in r['outputs'])} | {(r['error'] or '').replace('|', '/')} |")
    n = {s: sum(r["status"] == s for r in summary["jobs"]) for s in ("done", "skipped", "failed")}
    head = (f"# vbc batch summary\n\n{len(summary['jobs'])} jobs on engine {summary['engine']}: {n['done']} done, "
            f"{n['skipped']} unchanged (skipped), {n['failed']} failed, in {summary['seconds']:.1f} s"
            f"{' (interrupted)' if summary.get('interrupted') else ''}.\n\n")
    with atomic_path(Path(outdir) / "summary.md") as tmp:
        Path(tmp).write_text(head + "\n".join(rows) + "\n")
