"""Progress on stderr for long jobs: bars where a phase has units, a status line where it has not.

A job (a simplex build, a fit's set-up) runs through phases of very different lengths; some
count units (edges, points), others are one call (the coverage set-up, a boundary-distance
pass). Bars that each wait 2 s before they show leave a job of many 1-s phases silent for its
whole length. :class:`Progress` times the 2 s from the start of the *job*: nothing shows for a
job shorter than that, and after it every phase shows at once, a bar (``progress(total=...,
desc=...)``, a tqdm bar) for phases with units and the status line of :meth:`Progress.phase`
(its name and the time it has taken) for the rest.
"""
from __future__ import annotations

import sys
import threading
import time
from contextlib import contextmanager

QUIET_SECONDS = 2.0
"""A job shows nothing for its first this many seconds."""
TICK = 0.25
"""Seconds between refreshes of a status line (on a terminal)."""


class Progress:
    """Bars and status lines on stderr for one job, shown only once it has run ``after`` seconds.

    ``progress(total=n, desc=...)`` opens a tqdm bar (``update``, ``close``); ``with
    progress.phase(desc):`` shows a status line with ``desc`` and the elapsed time while the block
    runs. Both draw on a terminal only (redrawn with carriage returns, they would leave a log
    file's stderr unreadable). Disabled (``enabled=False``): both do nothing."""

    def __init__(self, enabled: bool = True, after: float = QUIET_SECONDS):
        self.enabled = enabled
        self.after = after
        self.t0 = time.time()

    def _delay(self) -> float:
        return max(0.0, self.after - (time.time() - self.t0))

    def __call__(self, total: int | None = None, desc: str = ""):
        from tqdm.auto import tqdm

        return tqdm(total=total, desc=desc, file=sys.stderr, delay=self._delay(), leave=False,
                    dynamic_ncols=True, disable=not self.enabled or not sys.stderr.isatty())

    @contextmanager
    def phase(self, desc: str):
        """A status line ``desc  <elapsed>`` while the block runs, on a terminal only: a log file
        gets nothing (the line is redrawn with carriage returns and erased when the block ends)."""
        if not self.enabled or not sys.stderr.isatty():
            yield
            return
        from tqdm.auto import tqdm

        bar = tqdm(total=None, desc=desc, file=sys.stderr, leave=False, delay=self._delay(),
                   bar_format="{desc} {elapsed}", mininterval=TICK)
        stop = threading.Event()

        def tick():
            while not stop.wait(TICK):
                bar.update(0)  # shows the line once its delay has passed; refreshes the time

        th = threading.Thread(target=tick, daemon=True)
        th.start()
        try:
            yield
        finally:
            stop.set()
            th.join()
            bar.close()
