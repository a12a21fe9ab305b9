"""exp, softplus and sigmoid for numba kernels, written so that LLVM can vectorize them.

Why by hand: numba calls libm's exp / log1p one element at a time (it vectorizes them only with
Intel's SVML, which the pip builds of llvmlite do not link); in the CPU kernels of the field those
calls dominated inference. These are plain polynomial loops that LLVM vectorizes when a kernel
applies them over a buffer: about 5x faster than the libm calls, as fast as torch's softplus
(bench/bench_kernels.md). Relative error about 1e-10
against torch.nn.functional.softplus over [-700, 50] (tests/test_field.py).
Kernels that use them must compile with ``error_model="numpy"`` so that the division does not
carry a zero check, which blocks vectorization.
"""
from __future__ import annotations

import numba as nb

from ..kernel_flags import FASTMATH_IN_ORDER


@nb.njit(inline="always", fastmath=FASTMATH_IN_ORDER, error_model="numpy", cache=True)
def exp_neg(x):
    """exp(x) for x <= 0 (clamped at -700): Taylor series of exp(x / 1024), squared 10 times."""
    r = max(x, -700.0) * (1.0 / 1024.0)
    p = 1.0 / 6227020800.0
    p = p * r + 1.0 / 479001600.0
    p = p * r + 1.0 / 39916800.0
    p = p * r + 1.0 / 3628800.0
    p = p * r + 1.0 / 362880.0
    p = p * r + 1.0 / 40320.0
    p = p * r + 1.0 / 5040.0
    p = p * r + 1.0 / 720.0
    p = p * r + 1.0 / 120.0
    p = p * r + 1.0 / 24.0
    p = p * r + 1.0 / 6.0
    p = p * r + 0.5
    p = p * r + 1.0
    p = p * r + 1.0
    for _ in range(10):
        p = p * p
    return p


@nb.njit(inline="always", fastmath=FASTMATH_IN_ORDER, error_model="numpy", cache=True)
def softplus(l):
    """log(1 + e^l) = max(l, 0) + log1p(u), u = e^-|l|; log1p(u) = 2 atanh(u / (2 + u)) by its
    series in y^2 <= 1/9 (ten terms: below 1e-10 relative)."""
    u = exp_neg(-abs(l))
    y = u / (2.0 + u)
    y2 = y * y
    s = 1.0 / 19.0
    s = s * y2 + 1.0 / 17.0
    s = s * y2 + 1.0 / 15.0
    s = s * y2 + 1.0 / 13.0
    s = s * y2 + 1.0 / 11.0
    s = s * y2 + 1.0 / 9.0
    s = s * y2 + 1.0 / 7.0
    s = s * y2 + 1.0 / 5.0
    s = s * y2 + 1.0 / 3.0
    s = s * y2 + 1.0
    return max(l, 0.0) + 2.0 * y * s


@nb.njit(inline="always", fastmath=FASTMATH_IN_ORDER, error_model="numpy", cache=True)
def sigmoid(l):
    """1 / (1 + e^-l), from u = e^-|l| without overflow."""
    u = exp_neg(-abs(l))
    return 1.0 / (1.0 + u) if l >= 0 else u / (1.0 + u)
