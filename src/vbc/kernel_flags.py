"""Compile flags shared by the numba kernels.

Why: with ``fastmath=True`` LLVM may reassociate sums, fuse multiply-adds and use approximate
reciprocals, and it did not do so the same way for a kernel compiled in the process and the same
kernel loaded from numba's on-disk cache (numba issue #10617 reports the two being optimized
differently). The roundings differed in the last bits, and a fit, which amplifies them over its
steps, gave two different models for one seed: one in the first run after an install (the
kernels compile), another in every later run (``tests/test_training.py::
test_a_seeded_fit_is_the_same_whether_its_kernels_compile_or_load``).
"""
from __future__ import annotations

ROUND_AS_WRITTEN = {"nnan", "ninf", "nsz"}
"""The fast-math flags of the kernels a fit runs (point location, the sparse head, the mixture):
no NaN / infinity / signed-zero semantics (the callers send no non-finite values; see
``field/infer_numba.py``), and every rounding as the source writes it. Inference's fused kernel
(``infer_coords``) keeps full fast-math: it is not iterated, so its last-bit differences stay
last-bit, and full fast-math is faster there (``bench/bench_fit_against.md``)."""
