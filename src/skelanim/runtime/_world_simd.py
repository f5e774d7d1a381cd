"""Explicit SIMD for the world-matrix chain: local matrices 16 joints at a time and one parent
product as 16-lane vector IR (Numba leaves LLVM's SLP vectorizer off, and its loop vectorizer gives up
on the local-matrix loop: "too many SCEV assumptions").

**Locals** (``local_rows16``): the T · R · S of 16 joints of one character, structure of arrays. The
joints' R (4 floats each), S and T (3 each) rows are loaded as 4 + 3 + 3 16-lane vectors (masked
in a skeleton's last, partial block: joints past J read nothing) and deinterleaved into x, y, z, w, sx, ... vectors (two levels of
two-source shuffles; lane ``4L + i`` holds joint ``4i + L``), the 9 rotation-scale entries are
computed once for all 16 lanes, and each row k = (m_k0, m_k1, m_k2, t_k) is turned back into one
4-float quad per joint by an in-lane 4x4 transpose; the lane order above makes each transposed
vector the quads of 4 consecutive joints, so a row of 16 joints is 4 contiguous stores. The scratch
block holds rows 0-2 of 16 joints: ``lq[64 k + 4 jj : +4]`` = row k of joint ``j0 + jj``.

**Parent product** (``compose_rows``): the whole 4x4 (row-major, row 3 = 0 0 0 1) is one vector:
``W = P0 ∘ L0 + P1 ∘ L1 + P2 ∘ L2 + P3 ∘ e3``, where ``Pk`` repeats the parent's column k across
each row (an in-lane shuffle), ``Lk`` repeats the local's row k in every row (a 128-bit broadcast
load of a quad) and the last term keeps the parent's translation column: one load, three shuffles,
three broadcast loads, three FMAs and one store per joint. ``root_rows`` writes a root's local
matrix (its three quads and 0 0 0 1). The IR is target-neutral: AVX-512 keeps a matrix in one
register, AVX2 / SSE split it.

Rounding: each of the locals' products and sums sits behind an ``llvm.arithmetic.fence``, so they
are IEEE float32 operations in the formula's order whatever fastmath flags the calling kernel has
(without the fences LLVM rewrote them differently in the fused frame than in ``pose_to_world``).
``pose_to_world``, the fused frame and the fused layer stack all compose through these helpers, so
their matrices agree bit for bit (tested), and results never depend on how characters are grouped
or split over threads.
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
_M16 = ir.VectorType(ir.IntType(1), 16)


def _mask(ix):
    return ir.Constant(ir.VectorType(_I32, len(ix)), list(ix))


def _ptr(context, builder, aty, aval, ity, idx):
    """Pointer to element ``idx`` of the flat data of a contiguous array."""
    a = context.make_array(aty)(context, builder, aval)
    return builder.gep(a.data, [context.cast(builder, idx, ity, types.intp)])


def _product(context, builder, a, rows, keep_row3):
    """The 16-lane A @ B of a row-major affine 4x4 at pointer a and B given by pointers to its rows
    0-2 (4 floats each; B's row 3 taken as e3)."""
    A = builder.load(builder.bitcast(a, _V16.as_pointer()), align=4)
    und16, und4 = ir.Constant(_V16, ir.Undefined), ir.Constant(_V4, ir.Undefined)
    # A's translation column (lanes 4r + 3), zero elsewhere: the term of B's row 3 = e3
    acc = builder.shuffle_vector(A, ir.Constant(_V16, [0.0] * 16),
                                 _mask([4 * r + 3 if c == 3 else 16 for r in range(4) for c in range(4)]))
    fma = cgutils.get_or_insert_function(builder.module, ir.FunctionType(_V16, [_V16] * 3), "llvm.fma.v16f32")
    for k in (2, 1, 0):
        row = builder.load(builder.bitcast(rows[k], _V4.as_pointer()), align=4)
        Bk = builder.shuffle_vector(row, und4, _mask([c for r in range(4) for c in range(4)]))
        Ak = builder.shuffle_vector(A, und16, _mask([4 * r + k for r in range(4) for c in range(4)]))
        acc = builder.call(fma, [Ak, Bk, acc])
    if not keep_row3:       # row 3 = 0 0 0 1 whatever A's row 3 holds
        acc = builder.shuffle_vector(acc, ir.Constant(_V16, [0.0] * 15 + [1.0]),
                                     _mask(list(range(12)) + [16 + 12, 16 + 13, 16 + 14, 16 + 15]))
    return acc


def _rows(builder, p, stride):
    """Pointers to three rows of 4 floats, ``stride`` floats apart, from p."""
    return [p, builder.gep(p, [stride]), builder.gep(p, [builder.mul(stride, ir.Constant(_I64, 2))])]


def _f32_contiguous(*arrs):
    for a in arrs:
        if not (isinstance(a, types.Array) and a.dtype == types.float32 and a.layout in "CA"):
            raise TypingError("the 16-lane matrix kernels take contiguous float32 arrays")


@intrinsic
def compose_rows(typingctx, dst, o, src, q, lq, l, stride):
    """dst[o:o+16] = src[q:q+16] @ L for row-major affine 4x4 matrices in contiguous float32 arrays,
    L's rows 0-2 being the quads lq[l:l+4], lq[l+stride:...], lq[l+2*stride:...] and its row 3
    0 0 0 1 (a joint's world from its parent's world, row 3 = 0 0 0 1, and its local rows)."""
    _f32_contiguous(dst, src, lq)

    def codegen(context, builder, sig, args):
        po = _ptr(context, builder, sig.args[0], args[0], sig.args[1], args[1])
        pq = _ptr(context, builder, sig.args[2], args[2], sig.args[3], args[3])
        pl = _ptr(context, builder, sig.args[4], args[4], sig.args[5], args[5])
        st = context.cast(builder, args[6], sig.args[6], types.intp)
        builder.store(_product(context, builder, pq, _rows(builder, pl, st), True),
                      builder.bitcast(po, _V16.as_pointer()), align=4)
        return context.get_dummy_value()
    return types.none(dst, o, src, q, lq, l, stride), codegen


@intrinsic
def root_rows(typingctx, dst, o, lq, l, stride):
    """dst[o:o+16] = the affine 4x4 whose rows 0-2 are the quads lq[l:l+4], lq[l+stride:...],
    lq[l+2*stride:...] and row 3 is 0 0 0 1 (a root's world: its local matrix)."""
    _f32_contiguous(dst, lq)

    def codegen(context, builder, sig, args):
        po = _ptr(context, builder, sig.args[0], args[0], sig.args[1], args[1])
        pl = _ptr(context, builder, sig.args[2], args[2], sig.args[3], args[3])
        st = context.cast(builder, args[4], sig.args[4], types.intp)
        r0, r1, r2 = (builder.load(builder.bitcast(p, _V4.as_pointer()), align=4) for p in _rows(builder, pl, st))
        a = builder.shuffle_vector(r0, r1, _mask(range(8)))
        b = builder.shuffle_vector(r2, ir.Constant(_V4, [0.0, 0.0, 0.0, 1.0]), _mask(range(8)))
        builder.store(builder.shuffle_vector(a, b, _mask(range(16))), builder.bitcast(po, _V16.as_pointer()), align=4)
        return context.get_dummy_value()
    return types.none(dst, o, lq, l, stride), codegen


# -- local matrices, 16 joints at a time --------------------------------------------------------

def _joint(lane):
    """The joint (0-15 in the block) held by SoA lane ``lane``: lane 4L + i holds joint 4i + L, so
    that the in-lane transpose of ``_store_quads`` gives 4 consecutive joints per vector."""
    return 4 * (lane % 4) + lane // 4


def _masked_load(builder, ptr, count):
    """16 floats at ptr, the first ``count`` (clamped to 0-16) loaded, the others 0."""
    n = builder.select(builder.icmp_signed("<", count, ir.Constant(_I64, 0)), ir.Constant(_I64, 0), count)
    n = builder.select(builder.icmp_signed(">", n, ir.Constant(_I64, 16)), ir.Constant(_I64, 16), n)
    bits = builder.sub(builder.shl(ir.Constant(_I64, 1), n), ir.Constant(_I64, 1))
    mask = builder.bitcast(builder.trunc(bits, ir.IntType(16)), _M16)
    fn = cgutils.get_or_insert_function(
        builder.module, ir.FunctionType(_V16, [_V16.as_pointer(), _I32, _M16, _V16]), "llvm.masked.load.v16f32.p0v16f32")
    return builder.call(fn, [builder.bitcast(ptr, _V16.as_pointer()), ir.Constant(_I32, 4), mask,
                             ir.Constant(_V16, [0.0] * 16)])


def _soa4(builder, v):
    """4 vectors = 16 joints x (x, y, z, w) -> x, y, z, w vectors in ``_joint`` lane order."""
    half = []                                   # (x, y) and (z, w) of joints 0-7, then of 8-15
    for a, b in ((v[0], v[1]), (v[2], v[3])):
        for cs in ((0, 1), (2, 3)):
            half.append(builder.shuffle_vector(a, b, _mask([4 * jj + c for c in cs for jj in range(8)])))
    out = []
    for c in range(4):
        lo, hi = (half[0], half[2]) if c < 2 else (half[1], half[3])
        cc = 8 * (c % 2)
        out.append(builder.shuffle_vector(lo, hi, _mask([cc + _joint(ln) if _joint(ln) < 8 else 16 + cc + _joint(ln) - 8
                                                         for ln in range(16)])))
    return out


def _soa3(builder, v):
    """3 vectors = 16 joints x 3 components -> 3 vectors in ``_joint`` lane order."""
    out = []
    for c in range(3):
        f = [3 * _joint(ln) + c for ln in range(16)]
        first = builder.shuffle_vector(v[0], v[1], _mask([i if i < 32 else 0 for i in f]))
        out.append(builder.shuffle_vector(first, v[2], _mask([ln if f[ln] < 32 else 16 + f[ln] - 32 for ln in range(16)])))
    return out


def _store_quads(builder, cols, ptr):
    """cols: the 4 components of one row (``_joint`` lane order) -> 16 quads (joint-major) at ptr."""
    def lanes(a, b, pick):
        return builder.shuffle_vector(a, b, _mask([4 * L + e for L in range(4) for e in pick]))
    v0, v1, v2, v3 = cols
    a, b = lanes(v0, v1, (0, 16, 1, 17)), lanes(v0, v1, (2, 18, 3, 19))      # unpcklps / unpckhps
    c, d = lanes(v2, v3, (0, 16, 1, 17)), lanes(v2, v3, (2, 18, 3, 19))
    quads = (lanes(a, c, (0, 1, 16, 17)), lanes(a, c, (2, 3, 18, 19)),       # unpcklpd / unpckhpd
             lanes(b, d, (0, 1, 16, 17)), lanes(b, d, (2, 3, 18, 19)))
    for i, q in enumerate(quads):             # joints 4i .. 4i + 3
        builder.store(q, builder.bitcast(builder.gep(ptr, [ir.Constant(_I64, 16 * i)]), _V16.as_pointer()), align=4)


@intrinsic
def local_rows16(typingctx, t, r, s, j0, J, lq, lo, full):
    """Rows 0-2 of the local matrices T · R · S of joints j0 .. j0 + 15 (those < J) of one character
    from its T (3J,), R (4J,), S (3J,) rows: lq[lo + 64 k + 4 jj : +4] = (m_k0, m_k1, m_k2, t_k) of
    joint j0 + jj (64 floats per row; the quads of joints past J hold zeros' arithmetic). ``full``
    (a literal bool): the caller knows j0 + 16 <= J, the loads need no mask."""
    _f32_contiguous(t, r, s, lq)
    if not isinstance(full, types.BooleanLiteral):
        return None
    plain = full.literal_value

    def codegen(context, builder, sig, args):
        j0_ = context.cast(builder, args[3], sig.args[3], types.intp)
        J_ = context.cast(builder, args[4], sig.args[4], types.intp)
        pl = _ptr(context, builder, sig.args[5], args[5], sig.args[6], args[6])

        def rows(i, ncomp):
            data = context.make_array(sig.args[i])(context, builder, args[i]).data
            base = builder.mul(j0_, ir.Constant(_I64, ncomp))
            ptrs = [builder.gep(data, [builder.add(base, ir.Constant(_I64, 16 * k))]) for k in range(ncomp)]
            if plain:
                return [builder.load(builder.bitcast(p, _V16.as_pointer()), align=4) for p in ptrs]
            left = builder.sub(builder.mul(J_, ir.Constant(_I64, ncomp)), base)
            return [_masked_load(builder, p, builder.sub(left, ir.Constant(_I64, 16 * k))) for k, p in enumerate(ptrs)]
        fence = cgutils.get_or_insert_function(builder.module, ir.FunctionType(_V16, [_V16]),
                                               "llvm.arithmetic.fence.v16f32")

        def fenced(op):     # each result behind a fence: no reassociation or contraction across it
            return lambda a, b: builder.call(fence, [op(a, b)])
        add, sub, mul = fenced(builder.fadd), fenced(builder.fsub), fenced(builder.fmul)
        x, y, z, w = _soa4(builder, rows(1, 4))
        sx, sy, sz = _soa3(builder, rows(2, 3))
        tx, ty, tz = _soa3(builder, rows(0, 3))
        one = ir.Constant(_V16, [1.0] * 16)
        x2, y2, z2 = add(x, x), add(y, y), add(z, z)
        xx, yy, zz = mul(x, x2), mul(y, y2), mul(z, z2)
        xy, xz, yz = mul(x, y2), mul(x, z2), mul(y, z2)
        wx, wy, wz = mul(w, x2), mul(w, y2), mul(w, z2)
        row0 = (mul(sub(one, add(yy, zz)), sx), mul(sub(xy, wz), sy), mul(add(xz, wy), sz), tx)
        row1 = (mul(add(xy, wz), sx), mul(sub(one, add(xx, zz)), sy), mul(sub(yz, wx), sz), ty)
        row2 = (mul(sub(xz, wy), sx), mul(add(yz, wx), sy), mul(sub(one, add(xx, yy)), sz), tz)
        for k, row in enumerate((row0, row1, row2)):
            _store_quads(builder, row, builder.gep(pl, [ir.Constant(_I64, 64 * k)]))
        return context.get_dummy_value()
    return types.none(t, r, s, j0, J, lq, lo, full), codegen


@intrinsic
def affine16(typingctx, a, i, b, k, out, o):
    """out[o:o+16] = (a[i:i+16] @ b[k:k+16]) with row 3 = 0 0 0 1 (row-major affine 4x4 in
    contiguous float32 arrays; b's row 3 is taken as 0 0 0 1): a skinning matrix."""
    _f32_contiguous(a, b, out)

    def codegen(context, builder, sig, args):
        pa = _ptr(context, builder, sig.args[0], args[0], sig.args[1], args[1])
        pb = _ptr(context, builder, sig.args[2], args[2], sig.args[3], args[3])
        po = _ptr(context, builder, sig.args[4], args[4], sig.args[5], args[5])
        builder.store(_product(context, builder, pa, _rows(builder, pb, ir.Constant(_I64, 4)), False),
                      builder.bitcast(po, _V16.as_pointer()), align=4)
        return context.get_dummy_value()
    return types.none(a, i, b, k, out, o), codegen
