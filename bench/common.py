"""Helpers shared by the benchmarks: data paths, machine description, table writing, timing."""
from __future__ import annotations

import json
import os
import platform
import statistics
import subprocess
import time
from pathlib import Path

BENCH = Path(__file__).resolve().parent
DATA = BENCH.parent.parent / "shared" / "data"


def machine() -> str:
    import torch

    cpu = platform.processor() or platform.machine()
    try:
        for ln in open("/proc/cpuinfo"):
            if ln.startswith("model name"):
                cpu = ln.split(":", 1)[1].strip()
                break
    except OSError:
        pass
    dev = f", GPU {torch.cuda.get_device_name(0)}" if torch.cuda.is_available() else ""
    return f"{cpu}, {os.cpu_count()} cores, torch {torch.__version__}{dev}"


def rev_src(rev: str, dest: Path) -> Path:
    """Commit ``rev``'s ``src`` folder extracted under ``dest`` (``git archive``); its path, for a
    subprocess's ``PYTHONPATH`` when a benchmark runs this tree against an earlier commit."""
    archive = subprocess.run(["git", "-C", str(BENCH.parent), "archive", rev, "src"], capture_output=True, check=True)
    subprocess.run(["tar", "-x", "-C", str(dest)], input=archive.stdout, check=True)
    return Path(dest) / "src"


def median_time(fn, repeat: int = 7, warmup: int = 1) -> float:
    """Median wall time of ``fn()`` in seconds."""
    for _ in range(warmup):
        fn()
    ts = []
    for _ in range(repeat):
        t = time.perf_counter()
        fn()
        ts.append(time.perf_counter() - t)
    return statistics.median(ts)


def write_table(name: str, title: str, header: list[str], rows: list[list], notes: str = "",
                extra: dict | None = None) -> Path:
    """Write bench/<name>.md (markdown table) and bench/<name>.json."""
    md = [f"# {title}", "", f"Machine: {machine()}", f"Date: {time.strftime('%Y-%m-%d')}", "",
          "| " + " | ".join(header) + " |", "|" + "---|" * len(header)]
    for r in rows:
        md.append("| " + " | ".join(_fmt(x) for x in r) + " |")
    if notes:
        md += ["", notes]
    p = BENCH / f"{name}.md"
    p.write_text("\n".join(md) + "\n")
    (BENCH / f"{name}.json").write_text(json.dumps(
        {"title": title, "machine": machine(), "header": header, "rows": rows, **(extra or {})},
        indent=1, default=float))
    print("\n".join(md))
    return p


def _fmt(x) -> str:
    if isinstance(x, float):
        if x == 0:
            return "0"
        if abs(x) >= 100:
            return f"{x:.0f}"
        if abs(x) >= 1:
            return f"{x:.2f}"
        return f"{x:.3g}"
    return str(x)
