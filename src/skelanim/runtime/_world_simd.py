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


@intrinsic
def compose16(typingctx, wm, o, q):
    """wm[o:o+16] = wm[q:q+16] @ wm[o:o+16] for row-major affine 4x4 matrices in a contiguous
    float32 array (a joint's world from its parent's world and its local matrix); o != q."""
    if not (isinstance(wm, types.Array) and wm.dtype == types.float32 and wm.layout in "CF"):
        raise TypingError("compose16 takes a contiguous float32 array")

    def codegen(context, builder, sig, args):
        po = _ptr(context, builder, sig.args[0], args[0], sig.args[1], args[1])
        pq = _ptr(context, builder, sig.args[0], args[0], sig.args[2], args[2])
        P = builder.load(builder.bitcast(pq, _V16.as_pointer()), align=4)
        und16, und4 = ir.Constant(_V16, ir.Undefined), ir.Constant(_V4, ir.Undefined)
        # the parent's translation column (lanes 4r + 3), zero elsewhere: row 3 of the local is e3
        acc = builder.shuffle_vector(P, ir.Constant(_V16, [0.0] * 16),
                                     _mask([4 * r + 3 if c == 3 else 16 for r in range(4) for c in range(4)]))
        for k in (2, 1, 0):
            row = builder.load(builder.bitcast(builder.gep(po, [ir.Constant(_I64, 4 * k)]), _V4.as_pointer()), align=4)
            Lk = builder.shuffle_vector(row, und4, _mask([c for r in range(4) for c in range(4)]))
            Pk = builder.shuffle_vector(P, und16, _mask([4 * r + k for r in range(4) for c in range(4)]))
            fma = cgutils.get_or_insert_function(builder.module, ir.FunctionType(_V16, [_V16] * 3), "llvm.fma.v16f32")
            acc = builder.call(fma, [Pk, Lk, acc])
        builder.store(acc, builder.bitcast(po, _V16.as_pointer()), align=4)
        return context.get_dummy_value()
    return types.none(wm, o, q), codegen
