"""Explicit SIMD for the world-matrix chain: one parent product as 16-lane vector IR.

Numba leaves LLVM's SLP vectorizer off, so the product of a joint's local matrix with its parent's
world stays 36 scalar FMAs, and the chain is a dependent walk (the synthetic-67 skeleton is 30
joints deep). Here the whole 4x4 (row-major, row 3 = 0 0 0 1) is one vector:
``W = P0 ∘ L0 + P1 ∘ L1 + P2 ∘ L2 + P3 ∘ e3``, where ``Pk`` repeats the parent's column k across
each row (an in-lane shuffle), ``Lk`` repeats the local's row k in every row (a 128-bit broadcast
load) and the last term keeps the parent's translation column: one load, three shuffles, three
broadcast loads, three FMAs and one store per joint. The IR is target-neutral: AVX-512 keeps a
matrix in one register, AVX2 / SSE split it.
"""
from __future__ import annotations

from llvmlite import ir
from numba import types
from numba.core import cgutils
from numba.core.errors import TypingError
from numba.extending import intrinsic

_F32 = ir.FloatType()
_I32 = ir.IntType(32)
_I64 = ir.IntType(64)
_V16 = ir.VectorType(_F32, 16)
_V4 = ir.VectorType(_F32, 4)


def _mask(ix):
    return ir.Constant(ir.VectorType(_I32, len(ix)), list(ix))


def _ptr(context, builder, aty, aval, ity, idx):
    """Pointer to element ``idx`` of the flat data of a contiguous array."""
    a = context.make_array(aty)(context, builder, aval)
    return builder.gep(a.data, [context.cast(builder, idx, ity, types.intp)])


def _product(context, builder, a, b, keep_row3):
    """The 16-lane A @ B of two row-major affine 4x4 at pointers a, b (B's row 3 taken as e3)."""
    A = builder.load(builder.bitcast(a, _V16.as_pointer()), align=4)
    und16, und4 = ir.Constant(_V16, ir.Undefined), ir.Constant(_V4, ir.Undefined)
    # A's translation column (lanes 4r + 3), zero elsewhere: the term of B's row 3 = e3
    acc = builder.shuffle_vector(A, ir.Constant(_V16, [0.0] * 16),
                                 _mask([4 * r + 3 if c == 3 else 16 for r in range(4) for c in range(4)]))
    fma = cgutils.get_or_insert_function(builder.module, ir.FunctionType(_V16, [_V16] * 3), "llvm.fma.v16f32")
    for k in (2, 1, 0):
        row = builder.load(builder.bitcast(builder.gep(b, [ir.Constant(_I64, 4 * k)]), _V4.as_pointer()), align=4)
        Bk = builder.shuffle_vector(row, und4, _mask([c for r in range(4) for c in range(4)]))
        Ak = builder.shuffle_vector(A, und16, _mask([4 * r + k for r in range(4) for c in range(4)]))
        acc = builder.call(fma, [Ak, Bk, acc])
    if not keep_row3:       # row 3 = 0 0 0 1 whatever A's row 3 holds
        acc = builder.shuffle_vector(acc, ir.Constant(_V16, [0.0] * 15 + [1.0]),
                                     _mask(list(range(12)) + [16 + 12, 16 + 13, 16 + 14, 16 + 15]))
    return acc


def _f32_contiguous(*arrs):
    for a in arrs:
        if not (isinstance(a, types.Array) and a.dtype == types.float32 and a.layout in "CA"):
            raise TypingError("the 16-lane matrix products take contiguous float32 arrays")


@intrinsic
def compose16(typingctx, wm, o, q):
    """wm[o:o+16] = wm[q:q+16] @ wm[o:o+16] for row-major affine 4x4 matrices in a contiguous
    float32 array (a joint's world from its parent's world, row 3 = 0 0 0 1, and its local matrix)."""
    _f32_contiguous(wm)

    def codegen(context, builder, sig, args):
        po = _ptr(context, builder, sig.args[0], args[0], sig.args[1], args[1])
        pq = _ptr(context, builder, sig.args[0], args[0], sig.args[2], args[2])
        builder.store(_product(context, builder, pq, po, True), builder.bitcast(po, _V16.as_pointer()), align=4)
        return context.get_dummy_value()
    return types.none(wm, o, q), codegen


@intrinsic
def affine16(typingctx, a, i, b, k, out, o):
    """out[o:o+16] = (a[i:i+16] @ b[k:k+16]) with row 3 = 0 0 0 1 (row-major affine 4x4 in
    contiguous float32 arrays; b's row 3 is taken as 0 0 0 1): a skinning matrix."""
    _f32_contiguous(a, b, out)

    def codegen(context, builder, sig, args):
        pa = _ptr(context, builder, sig.args[0], args[0], sig.args[1], args[1])
        pb = _ptr(context, builder, sig.args[2], args[2], sig.args[3], args[3])
        po = _ptr(context, builder, sig.args[4], args[4], sig.args[5], args[5])
        builder.store(_product(context, builder, pa, pb, False), builder.bitcast(po, _V16.as_pointer()), align=4)
        return context.get_dummy_value()
    return types.none(a, i, b, k, out, o), codegen
