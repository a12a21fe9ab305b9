"""How much memory this process may still use: the machine's free memory, or less where a
container's memory limit (a cgroup) says so.

A job over a cgroup's limit is killed by the kernel, which no process can report, so the
estimates that refuse a job before it starts (the simplex search's tables) and the budgets a job
sets itself (a fit's pair memo) compare with this figure rather than with the machine's. psutil
and the POSIX page counts see only the machine; the limits are read from the cgroup files
(version 2: ``memory.max`` / ``memory.current``; version 1: ``memory.limit_in_bytes`` /
``memory.usage_in_bytes``), of this process's own group and the ones above it, less the page
cache the kernel can drop (``inactive_file``).
"""
from __future__ import annotations

import os
from pathlib import Path

CGROUP_ROOT = "/sys/fs/cgroup"
PROC_CGROUP = "/proc/self/cgroup"


def machine_available() -> int | None:
    """Bytes of memory the machine has free (psutil's ``available``, else the POSIX page counts),
    or None where neither says."""
    try:
        import psutil

        return int(psutil.virtual_memory().available)
    except Exception:  # psutil missing or failing: the POSIX page counts
        try:
            return int(os.sysconf("SC_AVPHYS_PAGES") * os.sysconf("SC_PAGE_SIZE"))
        except (ValueError, OSError, AttributeError):
            return None


def cgroup_available(root: str = CGROUP_ROOT, proc: str = PROC_CGROUP) -> int | None:
    """Bytes this process's cgroups still allow (the least over its group and those above it of
    limit - usage + inactive page cache), or None where no group sets a limit or none can be read."""
    try:
        lines = Path(proc).read_text().splitlines()
    except OSError:
        lines = []
    best = None
    for version, path in _groups(lines, Path(root)):
        for d in _up(path, Path(root) if version == 2 else Path(root) / "memory"):
            free = _free(d, version)
            if free is not None:
                best = free if best is None else min(best, free)
    return best


def available_memory() -> int | None:
    """Bytes of memory this process may still use: the least of :func:`machine_available` and
    :func:`cgroup_available`, or None where neither can be read."""
    found = [v for v in (machine_available(), cgroup_available()) if v is not None]
    return min(found) if found else None


def _groups(lines: list[str], root: Path):
    """(version, directory) of this process's memory cgroups from /proc/self/cgroup's lines
    (``0::/path`` for version 2, ``N:memory:/path`` or ``N:...,memory,...:/path`` for version 1)."""
    for line in lines:
        parts = line.split(":", 2)
        if len(parts) != 3:
            continue
        _, controllers, path = parts
        rel = path.strip().lstrip("/")
        if controllers == "":
            yield 2, root / rel
        elif "memory" in controllers.split(","):
            yield 1, root / "memory" / rel


def _up(path: Path, top: Path):
    """``path`` and the directories above it up to ``top``, those that exist (inside a container
    the group's own path is often not mounted: then ``top`` alone)."""
    seen = []
    p = path
    while True:
        if p.is_dir():
            seen.append(p)
        if p == top or top not in p.parents:
            break
        p = p.parent
    if top.is_dir() and top not in seen:
        seen.append(top)
    return seen


def _read_int(path: Path) -> int | None:
    try:
        text = path.read_text().strip()
    except OSError:
        return None
    if text in ("", "max"):
        return None
    try:
        return int(text)
    except ValueError:
        return None


def _inactive_file(path: Path, key: str) -> int:
    try:
        for line in path.read_text().splitlines():
            name, _, value = line.partition(" ")
            if name == key:
                return int(value)
    except (OSError, ValueError):
        pass
    return 0


# a version-1 "no limit" is the largest page-aligned 63-bit number; anything over 2^60 is none
_NO_LIMIT = 1 << 60
_FILES = {2: ("memory.max", "memory.current", "inactive_file"),
          1: ("memory.limit_in_bytes", "memory.usage_in_bytes", "total_inactive_file")}
"""Per cgroup version: the limit, the usage and the droppable page cache's key in memory.stat."""


def _free(d: Path, version: int) -> int | None:
    """Bytes the group in ``d`` still allows (limit - usage + inactive page cache), or None where
    it sets no limit."""
    limit_file, usage_file, cache_key = _FILES[version]
    limit = _read_int(d / limit_file)
    if limit is None or limit >= _NO_LIMIT:
        return None
    used = _read_int(d / usage_file) or 0
    return max(0, limit - used + _inactive_file(d / "memory.stat", cache_key))
