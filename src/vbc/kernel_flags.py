"""Compile flags shared by the numba kernels.

Why: ``fastmath=True`` lets LLVM reassociate floating-point sums (to vectorize a reduction, for
one), and it did not do so the same way for a kernel compiled in the process and the same kernel
loaded from numba's on-disk cache (numba issue #10617 reports the two being optimized
differently). The sums differed in their last bits, and a fit, which amplifies such differences
over its steps, gave two different models for one seed: one in the first run after an install
(the kernels compile), another in every later run (``tests/test_training.py::
test_a_seeded_fit_is_the_same_whether_its_kernels_compile_or_load``).
"""
from __future__ import annotations

FASTMATH_IN_ORDER = {"nnan", "ninf", "nsz", "contract", "arcp", "afn"}
"""The fast-math flags of the kernels a fit runs (point location, the sparse head, the mixture):
every LLVM fast-math flag but ``reassoc``, so each sum is added in the order the source writes
it. No NaN / infinity semantics, as before (the callers send no non-finite values; see
``field/infer_numba.py``). Inference's fused kernel (``infer_coords``) keeps full fast-math: it
is not iterated, so its last-bit differences stay in the last bit (its head's eight lanes,
``vecmath.lane_sums8``, keep these flags there: they set their own). The cost is measured side
by side in ``bench/bench_fit_against_81791b7.md``."""
