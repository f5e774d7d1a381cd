"""Explicit SIMD for the skinning kernels: a 16-lane float32 vector type for Numba.

Numba leaves LLVM's SLP vectorizer off (it once miscompiled), so the straight-line code of a
skinning kernel stays scalar: 12 loads and 12 FMAs per influence. These intrinsics write the vector
IR by hand instead. A skinning matrix is kept as 16 consecutive floats, its 4x4 in column-major
order (columns c0 c1 c2 c3, the 4th row being 0 0 0 1), so blending one influence is one 16-lane
load and FMA, and transforming a point is three 4-lane FMAs: p' = c0·x + c1·y + c2·z + c3.
Results go out with 3-lane masked stores (``llvm.masked.store``). The IR is target-neutral: LLVM
lowers it to AVX-512, AVX2 or SSE as the host has them.
"""
from __future__ import annotations

from llvmlite import ir
from numba import types
from numba.core import cgutils
from numba.extending import intrinsic, models, register_model

_F32 = ir.FloatType()
_I32 = ir.IntType(32)
_I64 = ir.IntType(64)
_V16 = ir.VectorType(_F32, 16)
_V4 = ir.VectorType(_F32, 4)
_FAST = ("fast",)


class Vec16(types.Type):
    """16 float32 lanes: a blended skinning matrix, column-major."""

    def __init__(self):
        super().__init__(name="skelanim.Vec16f")


vec16 = Vec16()


@register_model(Vec16)
class _Vec16Model(models.PrimitiveModel):
    def __init__(self, dmm, fe_type):
        super().__init__(dmm, fe_type, _V16)


def _mask(*ix):
    return ir.Constant(ir.VectorType(_I32, len(ix)), list(ix))


def _fn(builder, name, ret, args):
    return cgutils.get_or_insert_function(builder.module, ir.FunctionType(ret, args), name)


def _ptr(context, builder, aty, aval, ity, idx):
    """Pointer to element ``idx`` of the flat data of a C-contiguous array."""
    a = context.make_array(aty)(context, builder, aval)
    return builder.gep(a.data, [context.cast(builder, idx, ity, types.intp)])


def _splat(builder, x, vt):
    u = builder.insert_element(ir.Constant(vt, ir.Undefined), x, ir.Constant(_I32, 0))
    return builder.shuffle_vector(u, ir.Constant(vt, ir.Undefined), _mask(*([0] * vt.count)))


def _fma(builder, a, b, c):
    return builder.call(_fn(builder, "llvm.fma.v%df32" % a.type.count, a.type, [a.type] * 3), [a, b, c])


def _cols(builder, b):
    und = ir.Constant(_V16, ir.Undefined)
    return [builder.shuffle_vector(b, und, _mask(4 * c, 4 * c + 1, 4 * c + 2, 4 * c + 3)) for c in range(4)]


def _store3(builder, context, vec, aty, aval, ity, idx):
    p = _ptr(context, builder, aty, aval, ity, idx)
    m1 = ir.VectorType(ir.IntType(1), 4)
    fn = _fn(builder, "llvm.masked.store.v4f32.p0", ir.VoidType(), [_V4, p.type, _I32, m1])
    builder.call(fn, [vec, p, ir.Constant(_I32, 4), ir.Constant(m1, [1, 1, 1, 0])])


def _point(builder, b, x, y, z):
    c0, c1, c2, c3 = _cols(builder, b)
    return _fma(builder, c0, _splat(builder, x, _V4), _fma(builder, c1, _splat(builder, y, _V4),
                                                          _fma(builder, c2, _splat(builder, z, _V4), c3)))


def _unit_direction(builder, b, x, y, z):
    """(b's 3x3) · (x, y, z), normalized (lane 3 = 0); a zero vector stays zero."""
    c0, c1, c2, _ = _cols(builder, b)
    q = _fma(builder, c0, _splat(builder, x, _V4), _fma(builder, c1, _splat(builder, y, _V4),
                                                        builder.fmul(c2, _splat(builder, z, _V4), flags=_FAST)))
    q = builder.shuffle_vector(q, ir.Constant(_V4, [0.0] * 4), _mask(0, 1, 2, 4))
    d = builder.fmul(q, q, flags=_FAST)
    d = builder.fadd(d, builder.shuffle_vector(d, d, _mask(1, 0, 3, 2)), flags=_FAST)
    d = builder.fadd(d, builder.shuffle_vector(d, d, _mask(2, 3, 0, 1)), flags=_FAST)
    d = builder.call(_fn(builder, "llvm.maxnum.v4f32", _V4, [_V4, _V4]), [d, ir.Constant(_V4, [1e-30] * 4)])
    r = builder.call(_fn(builder, "llvm.sqrt.v4f32", _V4, [_V4]), [d], fastmath=_FAST)
    return builder.fmul(q, builder.fdiv(ir.Constant(_V4, [1.0] * 4), r, flags=_FAST), flags=_FAST)


@intrinsic
def zeros16(typingctx):
    """A zero Vec16."""
    def codegen(context, builder, sig, args):
        return ir.Constant(_V16, [0.0] * 16)
    return vec16(), codegen


@intrinsic
def mul16(typingctx, arr, i, w):
    """w · arr.flat[i : i + 16] (arr a C-contiguous float32 array)."""
    def codegen(context, builder, sig, args):
        v = builder.load(_ptr(context, builder, sig.args[0], args[0], sig.args[1], args[1]), typ=_V16, align=4)
        return builder.fmul(v, _splat(builder, args[2], _V16))
    return vec16(arr, i, types.float32), codegen


@intrinsic
def fma16(typingctx, acc, arr, i, w):
    """acc + w · arr.flat[i : i + 16]."""
    def codegen(context, builder, sig, args):
        v = builder.load(_ptr(context, builder, sig.args[1], args[1], sig.args[2], args[2]), typ=_V16, align=4)
        return _fma(builder, v, _splat(builder, args[3], _V16), args[0])
    return vec16(acc, arr, i, types.float32), codegen


@intrinsic
def store_point(typingctx, b, x, y, z, out, i):
    """out.flat[i : i + 3] = b · (x, y, z, 1)."""
    def codegen(context, builder, sig, args):
        _store3(builder, context, _point(builder, args[0], *args[1:4]), sig.args[4], args[4], sig.args[5], args[5])
        return context.get_dummy_value()
    f = types.float32
    return types.none(b, f, f, f, out, i), codegen


@intrinsic
def store_unit(typingctx, b, x, y, z, out, i):
    """out.flat[i : i + 3] = normalize(b's 3x3 · (x, y, z)) (zero stays zero)."""
    def codegen(context, builder, sig, args):
        _store3(builder, context, _unit_direction(builder, args[0], *args[1:4]), sig.args[4], args[4],
                sig.args[5], args[5])
        return context.get_dummy_value()
    f = types.float32
    return types.none(b, f, f, f, out, i), codegen
