"""Numba intrinsics the packed sampler reads and writes its arrays with: an unaligned little-endian
64-bit load from a byte array, element access without the negative-index fix-up, and a 16-byte
float32 move (one load and one store)."""
from __future__ import annotations

from llvmlite import ir
from numba.core import types
from numba.extending import intrinsic


@intrinsic
def _load_u64(typingctx, arr, byte):
    """The 8 bytes at ``arr[byte:byte + 8]`` of a uint8 array as one little-endian uint64 (an
    unaligned load; x86 is little-endian, as the stream's bit order is)."""
    if not (isinstance(arr, types.Array) and arr.dtype == types.uint8 and isinstance(byte, types.Integer)):
        return None
    sig = types.uint64(arr, byte)

    def codegen(context, builder, signature, args):
        ary = context.make_array(signature.args[0])(context, builder, args[0])
        idx = context.cast(builder, args[1], signature.args[1], types.intp)
        ptr = builder.bitcast(builder.gep(ary.data, [idx]), ir.IntType(64).as_pointer())
        return builder.load(ptr, align=1)
    return sig, codegen


@intrinsic
def _get(typingctx, arr, i):
    """``arr[i]`` of a contiguous 1-D array without the negative-index fix-up (i >= 0 here)."""
    if not (isinstance(arr, types.Array) and arr.ndim == 1 and isinstance(i, types.Integer)):
        return None
    sig = arr.dtype(arr, i)

    def codegen(context, builder, signature, args):
        ary = context.make_array(signature.args[0])(context, builder, args[0])
        idx = context.cast(builder, args[1], signature.args[1], types.intp)
        return builder.load(builder.gep(ary.data, [idx]))
    return sig, codegen


@intrinsic
def _set(typingctx, arr, i, v):
    """``arr[i] = v`` of a contiguous 1-D array without the negative-index fix-up."""
    if not (isinstance(arr, types.Array) and arr.ndim == 1 and isinstance(i, types.Integer)):
        return None
    sig = types.void(arr, i, v)

    def codegen(context, builder, signature, args):
        ary = context.make_array(signature.args[0])(context, builder, args[0])
        idx = context.cast(builder, args[1], signature.args[1], types.intp)
        val = context.cast(builder, args[2], signature.args[2], signature.args[0].dtype)
        builder.store(val, builder.gep(ary.data, [idx]))
    return sig, codegen


@intrinsic
def _copy4(typingctx, dst, di, src, si):
    """``dst[di:di + 4] = src[si:si + 4]`` (float32, contiguous 1-D) as one 16-byte load and store."""
    if not (isinstance(dst, types.Array) and isinstance(src, types.Array) and dst.dtype == types.float32
            and src.dtype == types.float32):
        return None
    sig = types.void(dst, di, src, si)

    def codegen(context, builder, signature, args):
        d = context.make_array(signature.args[0])(context, builder, args[0])
        s = context.make_array(signature.args[2])(context, builder, args[2])
        i = context.cast(builder, args[1], signature.args[1], types.intp)
        j = context.cast(builder, args[3], signature.args[3], types.intp)
        vt = ir.VectorType(ir.FloatType(), 4).as_pointer()
        v = builder.load(builder.bitcast(builder.gep(s.data, [j]), vt), align=4)
        builder.store(v, builder.bitcast(builder.gep(d.data, [i]), vt), align=4)
    return sig, codegen
