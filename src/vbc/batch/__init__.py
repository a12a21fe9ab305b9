"""Batch jobs: many cages, meshes and poses through the ``vbc`` commands, locally or on Ray.

:func:`load_jobs` reads and checks a JOBS file (TOML), :func:`run_batch` runs it on an engine
(``local`` process pool or ``ray``) and writes ``summary.json`` / ``summary.md``. Each step is a
``vbc`` command run in-process (:mod:`vbc.batch.steps`), skipped on a rerun when unchanged.
"""
from .jobs import Job, JobsFileError, load_jobs
from .run import ENGINES, run_batch, write_summary
from .steps import plan, run_phase

__all__ = ["ENGINES", "Job", "JobsFileError", "load_jobs", "plan", "run_batch", "run_phase", "write_summary"]
