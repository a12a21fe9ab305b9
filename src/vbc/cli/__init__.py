"""The ``vbc`` command line. Each sub-command lives in its own module with ``register``."""
from __future__ import annotations

import argparse
import importlib
import re
import sys

from ..errors import VBCError

MIN_ADDRESS_SPACE = 1.25 * 2 ** 30
"""The least address space (``ulimit -v``) the CLI starts with. Below it torch, numba and OpenBLAS
fail in ways no handler turns into one line: measured on this project's 2-core VM with woody's
``vbc simplices``, 1.2 GB gave vbc's one-line out-of-memory error, 1.0 GB an OpenBLAS message and
exit 1, 0.9 GB a hang and 0.8 GB a traceback from llvmlite's import (``tests/test_cli.py`` checks
the refusal)."""

# module name -> registers these sub-commands
COMMAND_MODULES = ["simplices", "model", "baselines", "deform", "finetune", "viz", "export", "batch"]


class OneLineParser(argparse.ArgumentParser):
    """argparse, but a usage error is the one ``vbc: error: ...`` line (exit 2) every other error
    is, pointing at ``--help`` instead of printing the usage block. Sub-parsers inherit the class."""

    def error(self, message):
        cmd = self.prog.split(" ", 1)[1] + ": " if " " in self.prog else ""
        extra = message.partition("unrecognized arguments: ")[2].split()
        if any(not a.startswith("-") for a in extra):  # a file after an option that ended the file list
            message += " (give every file before the options, e.g. 'vbc view MODEL MESH --quiet')"
        self.exit(2, f"vbc: error: {cmd}{message}; see '{self.prog} --help'\n")


def build_parser() -> argparse.ArgumentParser:
    from .. import __version__

    p = OneLineParser(
        prog="vbc", description="Generalized barycentric coordinates and cage-based deformation.")
    p.add_argument("--version", action="version", version=f"vbc {__version__}")
    sub = p.add_subparsers(dest="command", metavar="COMMAND")
    for name in COMMAND_MODULES:
        importlib.import_module(f".{name}", __name__).register(sub)
    _add_cage_flags(sub)
    return p


def _add_cage_flags(sub) -> None:
    """``--strict`` and ``--domain`` on every command (they set how cages are read)."""
    for name, parser in sub.choices.items():
        if name == "batch":  # its cages come from the JOBS file
            continue
        nested = [a for a in parser._actions if isinstance(a, argparse._SubParsersAction)]
        if nested:
            for a in nested:
                _add_cage_flags(a)
            continue
        g = parser.add_argument_group("cage")
        g.add_argument("--strict", action="store_true",
                       help="refuse a cage that is not a clean closed manifold (3D) or simple polygons (2D) "
                            "instead of using its winding-number domain")
        g.add_argument("--domain", metavar="hull|MESH",
                       help="the domain of a 3D cage: 'hull' (the convex hull of its vertices) or a mesh file "
                            "(its inside, closed or a triangle soup; every cage vertex must lie inside or on it; "
                            "VBC only)")


def _glue_negative_values(argv: list[str]) -> list[str]:
    """``--view -35,20`` as ``--view=-35,20``: argparse takes a value that starts with '-' (and is
    not a plain negative number) for an option, so a negative azimuth needed the '=' form."""
    out: list[str] = []
    for a in argv:
        if out and out[-1] == "--view" and re.match(r"^-\d", a):
            out[-1] = f"--view={a}"
        else:
            out.append(a)
    return out


def _loading_line(argv: list[str], after: float | None = None):
    """The status line of the CLI's own imports (torch, numba's cached kernels: seconds on a cold
    start, before any command's bar can show): on a terminal, after 2 s, unless ``--quiet`` or
    ``--json`` is among the arguments. A log file gets nothing (its first line stays the command's)."""
    from ..progress import QUIET_SECONDS, Progress

    quiet = any(a in ("-q", "--quiet", "--json") for a in argv)
    return Progress(enabled=sys.stderr.isatty() and not quiet,
                    after=QUIET_SECONDS if after is None else after).phase("vbc: loading torch and the kernels")


def _address_space_refusal() -> str | None:
    """The one-line error when ``ulimit -v`` leaves less than :data:`MIN_ADDRESS_SPACE`, else None."""
    try:
        import resource
    except ImportError:  # not on POSIX: no such limit
        return None
    soft, _ = resource.getrlimit(resource.RLIMIT_AS)
    if soft == resource.RLIM_INFINITY or soft >= MIN_ADDRESS_SPACE:
        return None
    return (f"this process may map at most {soft / 2 ** 30:.2f} GiB of memory (ulimit -v {soft // 1024}); "
            f"vbc's libraries (torch, numba, OpenBLAS) need at least {MIN_ADDRESS_SPACE / 2 ** 30:.2f} GiB "
            f"to load and run: raise the limit (ulimit -v unlimited, or at least "
            f"{int(MIN_ADDRESS_SPACE) // 1024})")


def main(argv=None) -> int:
    argv = _glue_negative_values([str(a) for a in (sys.argv[1:] if argv is None else argv)])
    refusal = _address_space_refusal()  # before the imports that need it
    if refusal:
        print(f"vbc: error: {refusal}", file=sys.stderr)
        return 2
    try:  # the command modules import torch (seconds): Ctrl-C meanwhile is a clean interrupt too
        with _loading_line(argv):
            parser = build_parser()
        args, extra = parser.parse_known_args(argv)
    except (KeyboardInterrupt, SystemError) as e:  # SystemError: Ctrl-C during a numba call
        return _interrupted(e)
    if extra:  # named for the command they were given to, with its help
        words = [getattr(args, k) for k in ("command", "plot_command") if getattr(args, k, None)]
        opt = next((a.split("=", 1)[0] for a in extra if a.startswith("-") and len(a) > 1), None)
        why = (f"no option {opt}" if opt else
               f"unrecognized arguments: {' '.join(extra)[:80]} (give every file before the options, e.g. "
               "'vbc view MODEL MESH --quiet')")
        cmd = " ".join(words)
        print(f"vbc: error: {cmd + ': ' if cmd else ''}{why}; see '{' '.join(['vbc', *words, '--help'])}'",
              file=sys.stderr)
        return 2
    if not getattr(args, "func", None):
        cmd = getattr(args, "command", None)
        print(f"vbc: error: give a {'figure' if cmd == 'plot' else 'command'}; see 'vbc {cmd + ' ' if cmd else ''}"
              "--help'", file=sys.stderr)
        return 2
    from .common import warnings_as_lines

    from ..geometry.io import cage_options

    try:
        _refuse_output_over_input(args)
        if (getattr(args, "strict", False) or getattr(args, "domain", None) is not None) \
                and getattr(args, "cage", None) is None:
            flags = " / ".join(f for f, on in (("--strict", args.strict), ("--domain", args.domain is not None))
                               if on)
            raise VBCError(f"{flags} set how a cage file is read, and this command reads none (a model file "
                           "carries the cage it was fitted on); drop the flag")
        with warnings_as_lines(), cage_options(strict=getattr(args, "strict", False),
                                               domain=getattr(args, "domain", None)):
            return int(args.func(args) or 0)
    except VBCError as e:
        msg = str(e).splitlines()[0] if str(e) else type(e).__name__
        print(f"vbc: error: {msg}", file=sys.stderr)
        return 2
    except MemoryError as e:  # numpy says how much it wanted; nothing was written (atomic outputs)
        return _out_of_memory(args, str(e).splitlines()[0] if str(e) else "more memory than is free")
    except RuntimeError as e:  # torch's allocators fail with a RuntimeError (CPU) or its subclass (CUDA)
        need = _torch_allocation_failure(e)
        if need is None:
            raise
        return _out_of_memory(args, need)
    except (KeyboardInterrupt, SystemError) as e:  # SystemError: Ctrl-C during a numba call
        return _interrupted(e)
    except BrokenPipeError:
        return 0
    except OSError as e:  # a folder or file the command could not create (outputs are atomic)
        where = f"{e.filename}: " if e.filename else ""
        print(f"vbc: error: {where}{e.strerror or e}; check the path, its permissions and the free disk space",
              file=sys.stderr)
        return 2


OUTPUT_DESTS = ("output", "out", "figure", "plot", "cage_out")
"""The argument names that hold a command's output files (``-o``, ``--figure``, ``--cage-out`` ...)."""


def _refuse_output_over_input(args) -> None:
    """VBCError when an output path is one of the command's input files (``vbc deform M m.obj
    c2.obj -o m.obj`` replaced the rest mesh; ``vbc eval M p.npy -o p.npy`` the points)."""
    import os

    outs = [v for k in OUTPUT_DESTS if isinstance(v := getattr(args, k, None), str) and os.path.isfile(v)]
    if not outs or getattr(args, "command", None) == "batch":  # batch: its OUTDIR, checked by the batch
        return
    for k, v in vars(args).items():
        if k in OUTPUT_DESTS:
            continue
        for x in v if isinstance(v, list) else [v]:
            if isinstance(x, str) and os.path.isfile(x):
                for o in outs:
                    if os.path.samefile(o, x):
                        raise VBCError(f"{o}: is also an input of this command; write the output to another "
                                       "file, so that the input stays whole")


def _interrupted(e: BaseException) -> int:
    """Exit code 130 after "vbc: interrupted" for a Ctrl-C, also one that numba's dispatcher turned
    into a SystemError ("... returned a result with an exception set"); any other ``e`` is re-raised.
    Call it only from the ``except`` clause that caught ``e``."""
    from ..errors import is_interrupt

    if not is_interrupt(e):
        raise  # noqa: PLE0704 - re-raises the exception being handled by the caller's except clause
    print("vbc: interrupted", file=sys.stderr)
    return 130


def _out_of_memory(args, need: str) -> int:
    """Print the one-line out-of-memory error (``need``: what the allocator asked for); exit code 2."""
    # the size flags this command has (and was given), so the hint names only real ones
    sizes = [f"--{k.replace('_', '-')}" for k in ("batch", "frames", "size", "resolution", "samples", "h",
                                                  "ref_h") if getattr(args, k, None) is not None]
    print(f"vbc: error: out of memory ({need}); use a smaller cage (decimate it) or mesh"
          + (f", or lower {' / '.join(sizes)}" if sizes else ""), file=sys.stderr)
    return 2


def _torch_allocation_failure(e: RuntimeError) -> str | None:
    """What a failed torch allocation asked for ("tried to allocate 7.5 GiB"), or None when ``e``
    is another error. CPU: "DefaultCPUAllocator: can't allocate memory: you tried to allocate N
    bytes"; CUDA: torch.OutOfMemoryError, "CUDA out of memory. Tried to allocate 2.00 GiB"."""
    import re

    text = str(e)
    if "can't allocate memory" not in text and "out of memory" not in text.lower():
        return None
    m = re.search(r"tried to allocate (\d+) bytes", text)
    if m:
        return f"tried to allocate {int(m.group(1)) / 2**30:.1f} GiB"
    m = re.search(r"[Tt]ried to allocate ([\d.]+ [KMGT]i?B)", text)
    return f"tried to allocate {m.group(1)}" if m else "more memory than is free"


if __name__ == "__main__":  # pragma: no cover
    sys.exit(main())
