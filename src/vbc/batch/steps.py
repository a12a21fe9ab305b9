"""A job as a list of steps, each one ``vbc`` command run in-process, skipped when unchanged.

A step is the argument list of a ``vbc`` command (``simplices``, ``fit``, ``finetune``, ``bind``,
``deform``, ``plot``): it is parsed by the same parser and run by the same function as on the
command line, so a batch output equals the single command's. Every command writes its outputs
atomically. After a step succeeds its key -- a SHA-256 of the vbc version, the command, its
settings and the contents of its input files (including earlier steps' outputs) -- is stored in
``OUTDIR/<job>/.batch-state.json``; a rerun skips a step whose key is unchanged and whose outputs
exist, so an interrupted batch resumes at the first step that did not finish.

Steps come in two phases: ``train`` (simplices, fit, ARAP fine-tunings: the GPU work with
``device = "cuda"``) and ``apply`` (bindings, deformed meshes, figures: CPU). The local engine runs
both in one task; the Ray engine runs them as two tasks so that a GPU node takes the fits.
"""
from __future__ import annotations

import hashlib
import io
import json
import os
import time
import warnings
from contextlib import redirect_stdout
from dataclasses import dataclass
from pathlib import Path

from ..errors import VBCError, is_interrupt
from .jobs import Job, check_inputs

STATE_FILE = ".batch-state.json"
RUNNING = ".batch-running"
"""Present in a job's folder while a process runs the job (the local engine retries a job whose
worker died while it ran)."""
PHASES = ("train", "apply")


class StepFailed(Exception):
    """A step could not run; ``str`` is the one-line reason (step name first)."""


class Interrupted(Exception):
    """A step was stopped by Ctrl-C."""


@dataclass
class Step:
    """One ``vbc`` command of a job."""

    name: str
    """Unique within the job: ``fit``, ``finetune:<stem>``, ``deform:<stem>`` ..."""
    phase: str
    argv: list[str]
    """The command line, paths absolute."""
    inputs: list[str]
    """Files whose contents the step depends on (absolute paths)."""
    outputs: list[str]
    """Files it writes, relative to the job's folder."""
    report: str | None = None
    """Also write the command's JSON report to this file (relative to the job's folder)."""


def plan(job: Job, jobdir: Path) -> list[Step]:
    """The steps of ``job`` in order, writing under ``jobdir``."""
    d = Path(jobdir)
    o = lambda name: str(d / name)  # noqa: E731
    mesh = ["--mesh", job.mesh] if job.mesh else []
    steps: list[Step] = []
    if job.simplices:
        steps.append(Step("simplices", "train", ["simplices", job.cage, *mesh, "--seed", str(job.seed), "--json"],
                          [job.cage] + ([job.mesh] if job.mesh else []), ["simplices.json"], report="simplices.json"))
    fit = ["fit", job.cage, *mesh, "--energy", job.energy, "--preset", job.preset, "--seed", str(job.seed),
           "--device", job.device, "-o", o("model.vbc"), "--json"]
    for flag, v in (("--steps", job.steps), ("--batch", job.batch), ("--lr", job.lr)):
        if v is not None:
            fit[-1:-1] = [flag, repr(v)]
    steps.append(Step("fit", "train", fit, [job.cage] + ([job.mesh] if job.mesh else []), ["model.vbc"]))
    for cage2 in job.finetune:
        stem = Path(cage2).stem
        argv = ["finetune", o("model.vbc"), "--mesh", job.mesh, "--deformed-cage", cage2, "--seed", str(job.seed),
                "--device", job.device, "-o", o(f"finetuned_{stem}.vbc"), "--json"]
        for flag, v in (("--steps", job.finetune_steps), ("--batch", job.finetune_batch)):
            if v is not None:
                argv[-1:-1] = [flag, str(v)]
        steps.append(Step(f"finetune:{stem}", "train", argv, [o("model.vbc"), job.mesh, cage2],
                          [f"finetuned_{stem}.vbc"]))
    if job.wants_bind:
        steps.append(Step("bind", "apply", ["bind", o("model.vbc"), job.mesh, "-o", o("binding.npz"), "--json"],
                          [o("model.vbc"), job.mesh], ["binding.npz"]))
    src = o("binding.npz") if job.wants_bind else o("model.vbc")
    for cage2 in job.deform:
        stem = Path(cage2).stem
        steps.append(Step(f"deform:{stem}", "apply",
                          ["deform", src, job.mesh, cage2, "-o", o(f"deformed_{stem}.obj"), "--json"],
                          [src, job.mesh, cage2], [f"deformed_{stem}.obj"]))
        if cage2 in job.finetune:
            m2 = o(f"finetuned_{stem}.vbc")
            steps.append(Step(f"deform_arap:{stem}", "apply",
                              ["deform", m2, job.mesh, cage2, "-o", o(f"deformed_{stem}_arap.obj"), "--json"],
                              [m2, job.mesh, cage2], [f"deformed_{stem}_arap.obj"]))
    if "coords" in job.figures:
        verts = ",".join(str(v) for v in job.figure_vertices)
        steps.append(Step("figure:coords", "apply",
                          ["plot", "coords", o("model.vbc"), *mesh, "--vertices", verts, "-o", o("coords.png"),
                           "--json"], [o("model.vbc")] + ([job.mesh] if job.mesh else []), ["coords.png"]))
    if "deformed" in job.figures:
        for cage2 in job.deform:
            stem = Path(cage2).stem
            steps.append(Step(f"figure:deformed:{stem}", "apply",
                              ["plot", "deformed", o("model.vbc"), "--mesh", job.mesh, "--deformed", cage2,
                               "-o", o(f"deformed_{stem}.png"), "--json"],
                              [o("model.vbc"), job.mesh, cage2], [f"deformed_{stem}.png"]))
    for ext in job.export:
        keys = ["--keys", *job.deform] if job.deform else []
        steps.append(Step(f"export:{ext}", "apply",
                          ["export", src, job.mesh, *keys, "-o", o(f"skinned.{ext}"), "--json"],
                          [src, job.mesh, *job.deform], [f"skinned.{ext}"]))
    return steps


# --------------------------------------------------------------------------- keys and state
def file_digest(path) -> str:
    h = hashlib.sha256()
    with open(path, "rb") as fh:
        for chunk in iter(lambda: fh.read(1 << 20), b""):
            h.update(chunk)
    return h.hexdigest()


def step_key(step: Step, jobdir: Path) -> str:
    """SHA-256 of the vbc version, the command and its settings, and its inputs' contents (paths
    are replaced by the contents' digests, so moving the files around does not force a rerun)."""
    from .. import __version__

    digests = {p: file_digest(p) for p in step.inputs}
    d = str(Path(jobdir))
    argv = [f"@{digests[a]}" if a in digests else (f"@out/{a[len(d) + 1:]}" if a.startswith(d + "/") else a)
            for a in step.argv]
    blob = json.dumps({"vbc": __version__, "step": step.name, "argv": argv}, sort_keys=True)
    return hashlib.sha256(blob.encode()).hexdigest()


def load_state(jobdir: Path) -> dict:
    p = Path(jobdir) / STATE_FILE
    try:
        s = json.loads(p.read_text())
        return s if isinstance(s, dict) and isinstance(s.get("steps"), dict) else {"steps": {}}
    except (OSError, ValueError):
        return {"steps": {}}


def _write_json(path: Path, obj) -> None:
    from ..geometry.io import atomic_path

    with atomic_path(path) as tmp:
        Path(tmp).write_text(json.dumps(obj, indent=1))


def save_state(jobdir: Path, state: dict) -> None:
    _write_json(Path(jobdir) / STATE_FILE, state)


# --------------------------------------------------------------------------- running
_PARSER = None


def run_command(argv: list[str]) -> dict:
    """Run one ``vbc`` command in-process exactly as the CLI does; its ``--json`` output as a dict.

    Raises :class:`StepFailed` with the command's one-line error, :class:`Interrupted` when the
    command was stopped by Ctrl-C (it exits 130 after saving a partial result, which is not kept
    as done)."""
    global _PARSER
    from ..cli import build_parser

    if _PARSER is None:
        _PARSER = build_parser()
    try:
        args = _PARSER.parse_args(argv)
    except SystemExit:  # pragma: no cover - argv is built by plan()
        raise StepFailed(f"bad arguments for vbc {' '.join(argv)}")
    buf = io.StringIO()
    with warnings.catch_warnings(record=True) as caught, redirect_stdout(buf):
        warnings.simplefilter("always")
        try:
            rc = int(args.func(args) or 0)
        except VBCError as e:
            raise StepFailed(str(e).splitlines()[0] if str(e) else type(e).__name__)
        except (KeyboardInterrupt, SystemError) as e:  # SystemError: Ctrl-C inside a numba kernel
            if not is_interrupt(e):
                raise
            raise Interrupted()
    if rc == 130:
        raise Interrupted()
    if rc:
        raise StepFailed(f"exited with code {rc}")
    lines = [ln for ln in buf.getvalue().splitlines() if ln.strip()]
    try:
        res = json.loads(lines[-1]) if lines else {}
    except ValueError:
        res = {}
    from ..errors import VBCWarning

    res["warnings"] = [str(w.message).splitlines()[0] for w in caught if issubclass(w.category, VBCWarning)]
    return res


def run_phase(job_dict: dict, outdir: str, phase: str | None = None, previous: dict | None = None) -> dict:
    """Run the steps of one job (``phase``: "train", "apply" or None for both) and return its record.

    Never raises for a failing step: the record's ``status`` is ``failed`` and ``error`` holds the
    step's one-line error. ``previous`` is the record of the job's earlier phase (Ray), merged in;
    when it failed, nothing runs."""
    job = Job.from_dict(job_dict)
    rec = previous or {"name": job.name, "status": "skipped", "error": None, "seconds": 0.0, "outputs": [],
                       "steps": [], "results": {}}
    if rec["status"] == "failed":
        return rec
    jobdir = Path(outdir) / job.name
    t0 = time.perf_counter()
    try:
        if jobdir.exists() and not jobdir.is_dir():
            raise StepFailed(f"{jobdir} exists and is not a folder (the job's outputs go there); move it away")
        try:
            jobdir.mkdir(parents=True, exist_ok=True)
            (jobdir / RUNNING).write_text(str(os.getpid()))
        except OSError as e:
            raise StepFailed(f"cannot make the job's folder {jobdir} ({e.strerror or e})")
        if phase in (None, "train"):
            try:
                check_inputs(job)
            except VBCError as e:
                raise StepFailed(f"inputs: {str(e).splitlines()[0]}")
        state = load_state(jobdir)
        for step in plan(job, jobdir):
            if phase is not None and step.phase != phase:
                continue
            ts = time.perf_counter()
            try:
                key = step_key(step, jobdir)
            except OSError as e:
                raise StepFailed(f"{step.name}: cannot read an input: {e}")
            old = state["steps"].get(step.name)
            if old and old.get("key") == key and _outputs_intact(jobdir, step, old):
                status, result = "skipped", old.get("result", {})
            else:
                try:
                    result = run_command(step.argv)
                    if step.report:
                        _write_json(jobdir / step.report, result)
                    state["steps"][step.name] = {"key": key, "outputs": step.outputs, "result": result,
                                                 "digests": {f: file_digest(jobdir / f) for f in step.outputs
                                                             if (jobdir / f).is_file()},
                                                 "seconds": time.perf_counter() - ts}
                    save_state(jobdir, state)
                except (StepFailed, VBCError) as e:
                    raise StepFailed(f"{step.name}: {str(e).splitlines()[0]}")
                status = "done"
            rec["steps"].append({"name": step.name, "status": status, "seconds": time.perf_counter() - ts})
            rec["results"][step.name] = result
            rec["outputs"] += [f"{job.name}/{f}" for f in step.outputs]
            if status == "done":
                rec["status"] = "done"
    except StepFailed as e:
        rec["status"], rec["error"] = "failed", str(e)
    except Interrupted:
        rec["status"], rec["error"] = "failed", "interrupted; rerun the batch to resume"
    except Exception as e:  # noqa: BLE001 - one job's bug must not stop the others
        rec["status"], rec["error"] = "failed", f"{type(e).__name__}: {str(e).splitlines()[0] if str(e) else ''}"
    finally:
        try:
            (jobdir / RUNNING).unlink(missing_ok=True)
        except OSError:  # no folder (it was a file)
            pass
    rec["seconds"] += time.perf_counter() - t0
    return rec


def _outputs_intact(jobdir: Path, step: Step, old: dict) -> bool:
    """Whether a done step's outputs are still the files it wrote (their digests; a state file
    from before digests were kept: that they exist). A truncated or edited output runs the
    step again instead of failing every later step."""
    digests = old.get("digests")
    try:
        return all((jobdir / f).is_file() and (digests is None or file_digest(jobdir / f) == digests.get(f))
                   for f in step.outputs)
    except OSError:
        return False
