"""Shared CLI plumbing: common flags, progress bars, JSON output, error exit codes."""
from __future__ import annotations

import json
import sys
import time
from contextlib import contextmanager
from pathlib import Path

import numpy as np


def add_output_flags(p, json_flag: bool = True) -> None:
    p.add_argument("--quiet", "-q", action="store_true", help="no progress bar or summary")
    if json_flag:
        p.add_argument("--json", action="store_true", help="print one JSON object with the figures")


def add_view_flag(p) -> None:
    """``--view AZIM,ELEV``: the camera of a 3D figure or animation (None = the default view)."""
    p.add_argument("--view", default=None, metavar="AZIM,ELEV",
                   help="3D camera in degrees: azimuth about the up (y) axis, then elevation (default -35,20); "
                        "3D cages only")


def view_for(args, dim: int):
    """The (azim, elev) of ``args.view`` for a ``dim``-D cage; a VBCError if it was given for 2D,
    where it would do nothing."""
    from ..errors import VBCError
    from ..viz.render import parse_view

    if getattr(args, "view", None) is not None and dim == 2:
        raise VBCError(f"--view {args.view}: sets the camera of 3D figures, and this cage is 2D; drop it")
    return parse_view(getattr(args, "view", None))


def progress(total: int, desc: str, quiet: bool):
    """A tqdm bar on stderr (a terminal only, after a quiet 2 s; disabled by --quiet)."""
    from ..progress import Progress

    return Progress(not quiet)(total=total, desc=desc)


@contextmanager
def spinner(desc: str, quiet: bool):
    """A status line for a single long step without sub-steps: its name and elapsed time on stderr
    (a terminal only), after a quiet 2 s from its start (a job of its own)."""
    from ..progress import Progress

    with Progress(not quiet).phase(desc):
        yield


def _default(o):
    if isinstance(o, np.integer):
        return int(o)
    if isinstance(o, np.floating):
        return float(o)
    if isinstance(o, np.ndarray):
        return o.tolist()
    raise TypeError(type(o).__name__)


def _finite(o):
    """``o`` with NaN and infinite floats as None: JSON has no such numbers (``json.dumps`` writes
    ``Infinity``, which strict readers refuse); a diverged run's energy is then null."""
    if isinstance(o, dict):
        return {k: _finite(v) for k, v in o.items()}
    if isinstance(o, (list, tuple)):
        return [_finite(v) for v in o]
    if isinstance(o, np.ndarray):
        return _finite(o.tolist())
    if isinstance(o, (float, np.floating)):
        return float(o) if np.isfinite(o) else None
    return o


def emit_json(obj: dict) -> None:
    """Print ``obj`` as one line of strict JSON (non-finite numbers as null)."""
    print(json.dumps(_finite(obj), default=_default, allow_nan=False))


class Timer:
    def __enter__(self):
        self.t0 = time.perf_counter()
        return self

    def __exit__(self, *a):
        self.seconds = time.perf_counter() - self.t0


def parse_int_list(s: str) -> list[int]:
    from ..errors import VBCError

    import argparse

    class IntListError(VBCError, argparse.ArgumentTypeError):
        """As an argparse type argparse names the flag ("argument --vertices: ..."); called
        directly, it is the usual one-line VBCError."""

    try:
        return [int(x) for x in s.split(",") if x.strip()]
    except ValueError:
        raise IntListError(f"expected a comma-separated list of integers, got {s!r}")


def resolve_device(name: str):
    """'cpu', 'cuda', 'cuda:1' or 'auto' -> torch.device, with a clear error naming ``--device``."""
    from ..errors import VBCError
    from ..field.torch_state import torch_device

    try:
        return torch_device(name)
    except VBCError as e:
        raise VBCError(f"--device {name}: {e}")


def check_output_path(path, suffixes=None) -> Path:
    """Check an output path before any work is done (so a command never fails after minutes of
    training): ``path`` ends in one of ``suffixes`` (case-insensitive; None: any), is not a
    directory, pipe or device, and its folder exists and can be written. Returns it as a Path; raises :class:`VBCError` otherwise."""
    from ..errors import VBCError

    p = Path(path)
    if suffixes is not None and p.suffix.lower() not in suffixes:
        s = list(suffixes)
        use = s[0] if len(s) == 1 else ", ".join(s[:-1]) + " or " + s[-1]
        raise VBCError(f"{p}: unknown output format {p.suffix or '(none)'!r}; use {use}")
    from ..geometry.io import output_target

    check_writable_dir(output_target(p).parent)  # not a directory, pipe or device; its folder exists
    return p


def check_fps(fps: float) -> None:
    """``--fps`` checked as :func:`vbc.applications.animate.check_fps` checks it."""
    from ..applications.animate import check_fps as check

    check(fps, "--fps")


def check_writable_dir(folder) -> None:
    """Raise :class:`VBCError` unless a file can be created in ``folder`` (tried with a temporary
    file, removed at once: permissions alone miss read-only mounts and pseudo file systems)."""
    from ..geometry.io import temp_file_in

    temp_file_in(folder, ".vbc-write-check.").unlink()


FLOAT32_REPRODUCTION_WARN = 1e-4
"""Warn before writing float32 weights when W V - x may be off by more than this share of the cage's size."""


def warn_if_float32_is_coarse(cage, dtype, fix: str) -> None:
    """A :class:`vbc.errors.VBCWarning` before weights of ``cage`` are written as float32 when its
    rounding (eps 1.2e-7 per weight) times the cage's distance from the origin is more than
    :data:`FLOAT32_REPRODUCTION_WARN` of the cage's size: W V then reproduces x only that well
    (a cage 1e5 of its sizes away: 2e-3). ``fix``: the flag that writes float64."""
    import warnings

    from ..errors import VBCWarning

    if np.dtype(dtype) != np.float32:
        return
    far = float(np.abs(cage.V).max()) * cage.norm.scale  # in the cage's sizes
    bound = float(np.finfo(np.float32).eps) * far
    if bound > FLOAT32_REPRODUCTION_WARN:
        warnings.warn(f"the cage lies {far:.0e} of its sizes from the origin, so with float32 weights W V - x may "
                      f"be off by up to {bound:.0e} of its size; write float64 ({fix}) or move the cage "
                      "near the origin", VBCWarning, stacklevel=2)


@contextmanager
def warnings_as_lines():
    """Show :class:`vbc.errors.VBCWarning` as one ``vbc: warning: ...`` line on stderr while the
    block runs (the warning machinery is restored afterwards)."""
    import warnings

    from ..errors import VBCWarning

    with warnings.catch_warnings():
        shown = warnings.showwarning

        def show(message, category, filename, lineno, file=None, line=None):
            if issubclass(category, VBCWarning):
                print(f"vbc: warning: {message}", file=sys.stderr)
            else:
                shown(message, category, filename, lineno, file, line)

        warnings.showwarning = show
        warnings.simplefilter("always", VBCWarning)
        yield
