"""Long numba kernels, run in pieces so that Ctrl-C stops them.

Python handles a signal only between bytecodes, and numba offers no way to poll for one inside a
compiled kernel: a kernel that runs for minutes (a big cage's candidate tests, the boundary
distances of a fit's samples) ignored Ctrl-C until it returned. The kernels that can run long
are therefore called on slices of their per-item arguments, each taking about half a second
(:func:`adaptive_slices`), and the pieces joined; a KeyboardInterrupt then arrives within about
a second. Slices that short cost next to nothing: a kernel call's own overhead is tens of
microseconds.
"""
from __future__ import annotations

import functools
import time
from collections.abc import Callable, Iterator, Sequence

import numpy as np

WORK_PER_CALL = 10_000_000
"""Elementary steps (e.g. point-face tests) in a kernel's first call: about 0.1-1 s of thread time."""
TARGET_SECONDS = 0.5
"""Later slices are sized from the time the ones before took, to about this long."""


def adaptive_slices(n: int, first: int) -> Iterator[tuple[int, int]]:
    """(start, stop) slices of range(n): the first ``first`` long, each next one sized so that
    the caller's work on it (timed between the yields) takes about :data:`TARGET_SECONDS`, and at
    most 4x the one before."""
    start, per = 0, max(1, int(first))
    while start < n:
        stop = min(n, start + per)
        t = time.perf_counter()
        yield start, stop
        dt = time.perf_counter() - t
        per = max(1, min(4 * per, int(per * TARGET_SECONDS / max(dt, 1e-4))))
        start = stop


def chunked(kernel: Callable, split: Sequence[int], cost: Callable[..., float], grow: bool = True) -> Callable:
    """``kernel`` with its arguments at positions ``split`` (arrays of the same length n, one row
    per item) cut into :func:`adaptive_slices`, the first of ``WORK_PER_CALL / cost(*args)``
    items (``cost``: steps per item); with ``grow=False`` every slice is that long (items whose
    cost varies by orders of magnitude, which a slice's time cannot predict).

    The kernel returns one array per item row, a tuple of such arrays, or None (it writes into a
    split argument: a slice of a C-contiguous array along axis 0 is a view, so the writes land)."""

    @functools.wraps(kernel)
    def run(*args):
        n = len(args[split[0]])
        first = max(1, int(WORK_PER_CALL // max(1.0, float(cost(*args)))))
        if n <= first:
            return kernel(*args)
        parts = []
        bounds = adaptive_slices(n, first) if grow else ((a, min(n, a + first)) for a in range(0, n, first))
        for a, b in bounds:
            sliced = list(args)
            for i in split:
                sliced[i] = args[i][a:b]
            parts.append(kernel(*sliced))
        if parts[0] is None:
            return None
        if isinstance(parts[0], tuple):
            return tuple(np.concatenate(p) for p in zip(*parts))
        return np.concatenate(parts)

    return run
