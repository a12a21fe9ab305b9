"""exp, softplus and sigmoid for numba kernels, written so that LLVM can vectorize them.

Why by hand: numba calls libm's exp / log1p one element at a time (it vectorizes them only with
Intel's SVML, which the pip builds of llvmlite do not link); in the CPU kernels of the field those
calls dominated inference. These are plain polynomial loops that LLVM vectorizes when a kernel
applies them over a buffer: about 7-8x faster than the libm calls, as fast as torch's softplus
(bench/bench_kernels.md). Relative error about 1e-10
against torch.nn.functional.softplus over [-700, 50] (tests/test_field.py).
Kernels that use them must compile with ``error_model="numpy"`` so that the division does not
carry a zero check, which blocks vectorization.

:func:`lane_sums8` is the dot product's inner loop, written as LLVM vector code: see there why.
"""
from __future__ import annotations

import numba as nb
from llvmlite import ir
from numba import types
from numba.core import cgutils
from numba.extending import intrinsic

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


_LANES = 8
_VEC = ir.VectorType(ir.FloatType(), _LANES)


def _is_f32_row(t) -> bool:
    """A C-contiguous 1-d float32 array type, writable or not."""
    return isinstance(t, types.Array) and t.dtype == types.float32 and t.ndim == 1 and t.layout == "C"


@intrinsic
def lane_sums8(typingctx, x, y):
    """Eight partial sums of x . y (float32 rows (H,), C-contiguous): a_l = sum over the full
    blocks b of x[8b + l] y[8b + l], in block order; the H % 8 last elements are left to the
    caller. Returns the tuple (a_0, ..., a_7).

    Why by hand: with every fast-math flag but ``reassoc`` (vbc.kernel_flags) each lane's sum
    must be added in block order, and LLVM's loop vectorizer then keeps eight scalar chains
    (gathering each one's stride-8 elements) instead of one 8-wide vector: the head's logits ran
    about 4-5x slower than with full fast-math (bench/bench_kernels.md). Here the eight lanes are
    one ``<8 x float>`` register, loaded contiguously, multiplied and added in the same order and
    with the same fast-math flags as eight scalar sums: the same bits as the scalar loop, and no
    reassociation left for LLVM to choose (tests/test_field.py). The flags are set on each
    instruction, so a caller compiled with full fast-math (inference) does not add ``reassoc``:
    numba's fast-math pass gives its flags only to float instructions that have none."""
    if not (_is_f32_row(x) and _is_f32_row(y)):
        return None  # a typing error: the caller passes contiguous float32 rows
    sig = types.UniTuple(types.float32, _LANES)(x, y)
    flags = tuple(sorted(FASTMATH_IN_ORDER))

    def codegen(context, builder, signature, args):
        xa = context.make_array(signature.args[0])(context, builder, args[0])
        ya = context.make_array(signature.args[1])(context, builder, args[1])
        nx, ny = builder.extract_value(xa.shape, 0), builder.extract_value(ya.shape, 0)
        n = builder.select(builder.icmp_signed("<", nx, ny), nx, ny)
        width = ir.Constant(n.type, _LANES)
        acc = cgutils.alloca_once_value(builder, ir.Constant(_VEC, [0.0] * _LANES))
        with cgutils.for_range(builder, builder.sdiv(n, width)) as loop:
            at = builder.mul(loop.index, width)
            xv = builder.load(builder.bitcast(builder.gep(xa.data, [at]), _VEC.as_pointer()), align=4)
            yv = builder.load(builder.bitcast(builder.gep(ya.data, [at]), _VEC.as_pointer()), align=4)
            prod = builder.fmul(xv, yv, flags=flags)
            builder.store(builder.fadd(builder.load(acc), prod, flags=flags), acc)
        v = builder.load(acc)
        lanes = [builder.extract_element(v, ir.Constant(ir.IntType(32), k)) for k in range(_LANES)]
        return context.make_tuple(builder, signature.return_type, lanes)

    return sig, codegen
