"""Kernel scratch on the stack: ``stack_empty(n, np.float32)`` / ``stack_zeros(n, dtype)`` give a
1-D C-contiguous array of n items in the calling kernel's stack frame, 64-byte aligned.

Kernels compiled without reference counting (``skelanim._jit.njit(refcounts=False)``) cannot call
``np.empty``; their few hundred bytes to a few KB of per-call scratch (a character's sampled rows,
16 joints' local matrices, a skinning palette) live here instead: no allocation, no reference
count, each thread's scratch on its own stack (in a thread's own cache), and freed when the
kernel returns. The array has no owner (a null meminfo): it must not outlive the kernel (never
return it or store it) and must be allocated once at the kernel's top, not in a loop (each call
grows the frame until the kernel returns). The sizes taken are a skeleton's joints times a small
constant (the most: a skinning palette, 64 bytes per joint; the layer stack's rows, 48): a
thread's 8 MB stack (Linux's default, which OpenMP's workers get too) holds them up to ~100,000
joints.
"""
from __future__ import annotations

from llvmlite import ir
from numba.core import cgutils, types
from numba.extending import intrinsic


def _codegen(zero):
    def codegen(context, builder, sig, args):
        aty = sig.return_type
        count = context.cast(builder, args[0], sig.args[0], types.intp)
        count = builder.select(builder.icmp_signed("<", count, count.type(0)), count.type(0), count)
        llty = context.get_data_type(aty.dtype)
        ptr = builder.alloca(llty, size=count)
        ptr.align = 64
        itemsize = context.get_abi_sizeof(llty)
        if zero:
            cgutils.memset(builder, ptr, builder.mul(count, count.type(itemsize)), 0)
        ary = context.make_array(aty)(context, builder)
        isz = context.get_constant(types.intp, itemsize)
        context.populate_array(ary, data=ptr, shape=[count], strides=[isz], itemsize=isz, meminfo=None)
        return ary._getvalue()
    return codegen


def _typer(n, dtype):
    if not isinstance(n, types.Integer) or not isinstance(dtype, types.NumberClass):
        return None
    return types.Array(dtype.instance_type, 1, "C")(n, dtype)


@intrinsic
def stack_empty(typingctx, n, dtype):
    """An uninitialized (n,) array of ``dtype`` (a NumPy scalar type) in the kernel's stack frame."""
    sig = _typer(n, dtype)
    return None if sig is None else (sig, _codegen(False))


@intrinsic
def stack_zeros(typingctx, n, dtype):
    """As :func:`stack_empty`, filled with zeros."""
    sig = _typer(n, dtype)
    return None if sig is None else (sig, _codegen(True))

