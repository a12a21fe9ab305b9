"""The JOBS file: a TOML list of ``[[job]]`` tables, read and checked field by field.

Every problem is one line naming the job and the field (:class:`JobsFileError`, exit 2 on the
CLI); nothing runs until the whole file is valid (its keys, values, paths and planned outputs). The
files' contents (a cage that does not validate, a mesh outside its cage, a pose of another size, a
CUDA device this machine lacks) fail their own job as it starts, before its fit
(:func:`check_inputs`), while the other jobs run. Paths are relative to the JOBS file.

Keys of a job (a ``[defaults]`` table may set any of them except ``name``):

========================  ==========================================================================
``name``                  outputs go to ``OUTDIR/<name>/`` (letters, digits, ``. _ -``; unique)
``cage``                  the cage file (as for ``vbc fit``)
``mesh``                  interior mesh (optional; needed by bind, deform, finetune)
``energy``                ``tv`` | ``wtv`` | ``dirichlet`` (default ``tv``)
``preset``                a preset of ``vbc fit`` (default ``fast``)
``steps``, ``batch``,     fit settings (default: the preset's)
``lr``, ``seed``
``deform``                deformed cages: ``deformed_<stem>.obj`` for each (needs ``mesh``)
``finetune``              deformed cages (or ``true`` for every ``deform`` cage) to fine-tune the
                          model for with ARAP: ``finetuned_<stem>.vbc`` and, for ``deform`` cages,
                          ``deformed_<stem>_arap.obj``
``finetune_steps``,       ARAP settings (default: the preset's)
``finetune_batch``
``simplices``             write ``simplices.json`` (``vbc simplices --json``; default true)
``bind``                  write ``binding.npz`` (default true when there is a mesh)
``figures``               ``true`` or a list of ``coords`` / ``deformed`` (PNG; default none)
``figure_vertices``       cage vertices drawn by the ``coords`` figure (default ``[0]``)
``device``                ``cpu`` | ``cuda`` | ``auto`` for the fits (default ``cpu``)
``num_cpus``              CPUs the job's tasks ask for (default 1)
``retries``               times a job (Ray: a task) whose worker died is run again (default 3)
``export``                formats of ``vbc export`` (``glb``, ``gltf``, ``usd`` ...): ``skinned.<ext>``,
                          the ``deform`` cages as its keyframes (needs ``mesh``)
========================  ==========================================================================
"""
from __future__ import annotations

import re
from dataclasses import asdict, dataclass
from pathlib import Path

from ..errors import VBCError


class JobsFileError(VBCError):
    """The JOBS file cannot be used (one line naming the job and the field)."""


FIGURES = ("coords", "deformed")
EXPORT_FORMATS = ("glb", "gltf", "usd", "usda", "usdc")
NAME_RE = re.compile(r"^[A-Za-z0-9_-][A-Za-z0-9._-]{0,99}$")  # a folder name: at most 100 characters


@dataclass(frozen=True)
class Job:
    """One job of a JOBS file, checked, with absolute paths."""

    name: str
    cage: str
    mesh: str | None = None
    energy: str = "tv"
    preset: str = "fast"
    steps: int | None = None
    batch: int | None = None
    lr: float | None = None
    seed: int = 0
    deform: tuple[str, ...] = ()
    finetune: tuple[str, ...] = ()
    finetune_steps: int | None = None
    finetune_batch: int | None = None
    simplices: bool = True
    bind: bool | None = None
    figures: tuple[str, ...] = ()
    figure_vertices: tuple[int, ...] = (0,)
    device: str = "cpu"
    num_cpus: int = 1
    retries: int = 3
    export: tuple[str, ...] = ()

    def as_dict(self) -> dict:
        return asdict(self)

    @classmethod
    def from_dict(cls, d: dict) -> "Job":
        d = dict(d)
        for k in ("deform", "finetune", "figures", "figure_vertices", "export"):
            d[k] = tuple(d[k])
        return cls(**d)

    @property
    def wants_bind(self) -> bool:
        return self.mesh is not None and (self.bind is None or self.bind)

    @property
    def num_gpus(self) -> int:
        """GPUs the fitting tasks ask for: 1 with ``device = "cuda"``."""
        return 1 if self.device.startswith("cuda") else 0


KEYS = set(Job.__dataclass_fields__)


def export_available() -> bool:
    """Whether this vbc has the ``vbc export`` command (skinned glTF / USD)."""
    import importlib.util

    return importlib.util.find_spec("vbc.cli.export") is not None


def load_jobs(path) -> list[Job]:
    """Read and check a JOBS file.

    Parameters
    ----------
    path : path
        A TOML file with one ``[[job]]`` table per job (and an optional ``[defaults]`` table).

    Returns
    -------
    list of Job
        The jobs in file order, paths made absolute (relative to the file's folder).
    """
    import tomllib

    p = Path(path)
    if not p.exists():
        raise JobsFileError(f"{p}: no such JOBS file; check the path")
    if p.is_dir():
        raise JobsFileError(f"{p}: is a folder; give the JOBS file (TOML)")
    try:
        data = tomllib.loads(p.read_bytes().decode("utf-8"))  # a pipe too (read once)
    except (tomllib.TOMLDecodeError, UnicodeDecodeError) as e:
        raise JobsFileError(f"{p}: not a valid TOML file: {str(e).splitlines()[0]}")
    except OSError as e:
        raise JobsFileError(f"{p}: cannot read the JOBS file ({e.strerror or e})")
    unknown = sorted(set(data) - {"job", "defaults"})
    if unknown:
        raise JobsFileError(f"{p}: unknown top-level key {unknown[0]!r}; use [[job]] tables and an "
                            "optional [defaults] table")
    defaults = data.get("defaults", {})
    if not isinstance(defaults, dict):
        raise JobsFileError(f"{p}: [defaults] must be a table")
    if "name" in defaults:
        raise JobsFileError(f"{p}: defaults: name: each job needs its own name")
    unknown = sorted(set(defaults) - KEYS)
    if unknown:
        raise JobsFileError(f"{p}: defaults: {unknown[0]}: unknown key; known keys: {', '.join(sorted(KEYS))}")
    tables = data.get("job")
    if isinstance(tables, dict):
        raise JobsFileError(f"{p}: [job] is a single table; write each job as [[job]] (double brackets)")
    if not isinstance(tables, list) or not tables or not all(isinstance(t, dict) for t in tables):
        raise JobsFileError(f"{p}: no jobs; add at least one [[job]] table with name and cage")
    jobs, seen = [], {}
    for i, t in enumerate(tables, 1):
        job = _check_job(p, i, {**defaults, **t})
        if job.name in seen:
            raise JobsFileError(f"{p}: job {job.name!r} (#{i}): name: already used by job #{seen[job.name]}")
        seen[job.name] = i
        _check_outputs(p, i, job)
        jobs.append(job)
    return jobs


RESERVED = ("summary.json", "summary.md")
"""Files ``vbc batch`` writes in OUTDIR itself: no job may be named so."""


def _check_outputs(p: Path, i: int, job: Job) -> None:
    """JobsFileError where two steps of ``job`` would write one file (a deform cage named
    ``x_arap`` beside ``x`` fine-tuned: both ``deformed_x_arap.obj``)."""
    from .steps import plan

    owner: dict[str, str] = {}
    for step in plan(job, Path("/job")):
        for f in step.outputs:
            if f in owner:
                key = "finetune" if "arap" in step.name or "arap" in owner[f] else "deform"
                raise JobsFileError(f"{p}: job {job.name!r} (#{i}): {key}: steps {owner[f]} and {step.name} would "
                                    f"both write {f}; rename one of the deformed cages")
            owner[f] = step.name


def _check_job(p: Path, i: int, t: dict) -> Job:
    from ..energies.smoothness import ENERGIES
    from ..training.config import ArapConfig, SettingError, TrainConfig, check_seed
    from ..training.presets import PRESETS

    name = t.get("name")
    where = f"{p}: job {name!r} (#{i})" if isinstance(name, str) else f"{p}: job #{i}"

    def bad(key, msg):
        return JobsFileError(f"{where}: {key}: {msg}")

    unknown = sorted(set(t) - KEYS)
    if unknown:
        raise bad(unknown[0], f"unknown key; known keys: {', '.join(sorted(KEYS))}")
    rule = "1-100 letters, digits, '.', '_' or '-', not starting with '.' (it names the folder OUTDIR/<name>)"
    if name is None:
        raise bad("name", f"required: {rule}")
    if not isinstance(name, str) or not NAME_RE.match(name):
        raise bad("name", f"{name!r} is not a folder name: use {rule}")
    if name.lower() in RESERVED:
        raise bad("name", f"{name!r} is the batch's own {name.lower()} in OUTDIR; name the job otherwise")

    def setting(key, e: VBCError):
        # a SettingError names the vbc fit flag to change; here the fix is the JOBS key itself,
        # which `bad` names, so only its problem is said
        return bad(key, e.problem if isinstance(e, SettingError) else str(e).splitlines()[0])

    def typed(key, kind, default=None):
        v = t.get(key, default)
        if v is None:
            return None
        ok = {"str": isinstance(v, str), "bool": isinstance(v, bool),
              "int": isinstance(v, int) and not isinstance(v, bool),
              "num": isinstance(v, (int, float)) and not isinstance(v, bool)}[kind]
        if not ok:
            word = {"str": "a string", "bool": "true or false", "int": "an integer", "num": "a number"}[kind]
            raise bad(key, f"must be {word}, got {v!r}")
        return v

    def file(key, v):
        if not isinstance(v, str) or not v:
            raise bad(key, f"must be a file path (a string), got {v!r}")
        f = (p.parent / v).resolve()
        if f.is_dir():
            raise bad(key, f"{v}: is a folder, not a file (paths are relative to the JOBS file)")
        if not f.is_file():
            raise bad(key, f"{v}: no such file (paths are relative to the JOBS file)")
        return str(f)

    def files(key):
        v = t.get(key, [])
        if isinstance(v, str):
            v = [v]
        if not isinstance(v, list):
            raise bad(key, f"must be a list of file paths, got {v!r}")
        out = [file(key, x) for x in v]
        stems = [Path(x).stem for x in out]
        dup = next((s for s in stems if stems.count(s) > 1), None)
        if dup is not None:
            raise bad(key, f"two deformed cages named {dup!r}; their outputs would collide, rename one")
        return tuple(out)

    if "cage" not in t:
        raise bad("cage", "required: the cage file")
    cage = file("cage", t["cage"])
    mesh = file("mesh", t["mesh"]) if t.get("mesh") is not None else None
    energy = typed("energy", "str", "tv")
    if energy not in ENERGIES:
        raise bad("energy", f"{energy!r} is not one of {', '.join(ENERGIES)}")
    preset = typed("preset", "str", "fast")
    if preset not in PRESETS:
        raise bad("preset", f"{preset!r} is not one of {', '.join(PRESETS)}")
    steps, batch, lr = typed("steps", "int"), typed("batch", "int"), typed("lr", "num")
    for key, val in (("steps", steps), ("batch", batch), ("lr", lr)):
        try:
            TrainConfig().with_overrides(**{key: val})
        except VBCError as e:
            raise setting(key, e)
    seed = typed("seed", "int", 0)
    try:
        check_seed(seed)
    except VBCError as e:
        raise setting("seed", e)
    fs, fb = typed("finetune_steps", "int"), typed("finetune_batch", "int")
    for key, arg, val in (("finetune_steps", "steps", fs), ("finetune_batch", "batch", fb)):
        try:
            ArapConfig().with_overrides(**{arg: val})
        except VBCError as e:
            raise setting(key, e)
    deform = files("deform")
    ft = t.get("finetune", [])
    if ft is True and not deform:
        raise bad("finetune", "true fine-tunes for every deform cage, and the job has none: add "
                              "deform = [...] or list the cages to fine-tune for")
    finetune = deform if ft is True else (() if ft is False else files("finetune"))
    if (deform or finetune) and mesh is None:
        raise bad("deform" if deform else "finetune", "needs a mesh: add mesh = \"...\" to the job")
    clash = {Path(x).stem for x in finetune} & {Path(x).stem for x in deform}
    for x in finetune:  # a finetune cage also listed under deform must be the same file
        if Path(x).stem in clash and x not in deform:
            raise bad("finetune", f"{Path(x).name}: a different file of the same name is under deform; rename one")
    figs = t.get("figures", [])
    figures = FIGURES if figs is True else (() if figs is False else figs)
    if isinstance(figures, str):
        figures = [figures]
    if not isinstance(figures, (list, tuple)) or any(f not in FIGURES for f in figures):
        raise bad("figures", f"must be true, false or a list of {', '.join(FIGURES)}; got {figs!r}")
    if "deformed" in figures and not deform:
        raise bad("figures", "'deformed' needs deformed cages: add deform = [...]")
    fv = t.get("figure_vertices", [0])
    if not isinstance(fv, list) or not fv or not all(isinstance(x, int) and not isinstance(x, bool) and x >= 0
                                                      for x in fv):
        raise bad("figure_vertices", f"must be a non-empty list of cage vertex indices, got {fv!r}")
    if "coords" in figures:  # the vertices drawn must be the cage's, known before anything runs
        from ..geometry.io import read_cage

        try:
            K = read_cage(cage).n_vertices
        except VBCError as e:
            raise bad("cage", str(e).splitlines()[0])
        if max(fv) >= K:
            raise bad("figure_vertices", f"vertex {max(fv)} is out of range; the cage has {K} vertices (0..{K - 1})")
    device = typed("device", "str", "cpu")
    if not re.match(r"^(cpu|auto|cuda(:\d+)?)$", device):
        raise bad("device", f"{device!r}: use cpu, cuda or auto")
    num_cpus = typed("num_cpus", "num", 1)
    if not 0 < num_cpus <= 4096:  # also refuses nan
        raise bad("num_cpus", f"must be a number in (0, 4096], got {num_cpus!r}")
    retries = typed("retries", "int", 3)
    if retries < 0:
        raise bad("retries", f"must be 0 or more, got {retries!r}")
    ex = t.get("export", [])
    ex = [ex] if isinstance(ex, str) else ex
    if not isinstance(ex, list) or not all(isinstance(x, str) and x.lstrip(".").lower() in EXPORT_FORMATS
                                           for x in ex):
        raise bad("export", f"must be a list of formats ({', '.join(EXPORT_FORMATS)}), got {t.get('export')!r}")
    export = tuple(dict.fromkeys(x.lstrip(".").lower() for x in ex))
    if export and not export_available():
        raise bad("export", "'vbc export' is not part of this version of vbc; remove the key")
    if export and mesh is None:
        raise bad("export", "needs a mesh: add mesh = \"...\" to the job")
    return Job(name=name, cage=cage, mesh=mesh, energy=energy, preset=preset, steps=steps, batch=batch, lr=lr,
               seed=seed, deform=deform, finetune=finetune, finetune_steps=fs, finetune_batch=fb,
               simplices=typed("simplices", "bool", True), bind=typed("bind", "bool"), figures=tuple(figures),
               figure_vertices=tuple(fv), device=device, num_cpus=num_cpus, retries=retries,
               export=export)


def check_inputs(job: Job) -> None:
    """VBCError ("key: what is wrong") unless the job's cage, mesh and poses are what its steps
    will accept (read as they read them: the cage, the mesh inside it, each pose the cage's size)
    and its device exists here. Run as a job starts, so that a bad file fails the job at once
    instead of after its fit, while the other jobs run."""
    from ..geometry.io import read_cage, read_deformed_cage, read_interior_mesh

    def first(e):
        return str(e).splitlines()[0]

    try:
        cage = read_cage(job.cage)
    except VBCError as e:
        raise VBCError(f"cage: {first(e)}")
    if job.mesh is not None:
        try:
            read_interior_mesh(job.mesh, cage)
        except VBCError as e:
            raise VBCError(f"mesh: {first(e)}")
    for key, poses in (("deform", job.deform), ("finetune", job.finetune)):
        for x in poses:
            try:
                read_deformed_cage(x, cage)
            except VBCError as e:
                raise VBCError(f"{key}: {first(e)}")
    if job.device.startswith("cuda"):
        import torch

        if not torch.cuda.is_available():
            raise VBCError(f"device: {job.device!r}, but this machine has no CUDA GPU (torch sees none); use "
                           "device = \"cpu\" or \"auto\"")
