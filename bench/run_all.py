"""Run every benchmark module in turn (`make bench`); `--only NAME` runs one."""
from __future__ import annotations

import argparse
import importlib
import sys

MODULES = ["bench_simplices", "bench_domains", "bench_model", "bench_baselines", "bench_deform", "bench_arap",
           "bench_convergence", "bench_floor_2d", "bench_levers_2d", "bench_pair_memo", "bench_pool", "bench_checkpoints", "bench_simplex_budget", "bench_scale", "bench_export",
           "bench_coverage", "bench_hard_cages", "bench_soups", "bench_kernels"]


def main(argv=None) -> int:
    ap = argparse.ArgumentParser()
    ap.add_argument("--only", nargs="*", default=None)
    ap.add_argument("--quick", action="store_true", help="smaller runs (smoke test)")
    a = ap.parse_args(argv)
    for name in a.only or MODULES:
        try:
            mod = importlib.import_module(f"bench.{name}")
        except ModuleNotFoundError as e:
            if e.name == f"bench.{name}":
                print(f"(skipping {name}: not present)")
                continue
            raise
        print(f"\n=== {name} ===", flush=True)
        mod.main(quick=a.quick)  # every module's main takes quick= (keyword)
    return 0


if __name__ == "__main__":
    sys.exit(main())
