"""The hot runtime kernels are compiled without Numba's reference counting: their machine code
holds no NRT_incref / NRT_decref call (atomic read-modify-writes on the arrays' counters, per
character or per joint where an array is handed to an inlined helper; in a threaded kernel both
threads write the same counter's cache line). docs/performance.md "Reference counting".

Cached machine code cannot be inspected, so each kernel's Python function is compiled afresh with
the kernel's own options for a small signature (as /work/lead/nrt_scan.py does)."""
import numba as nb
import numpy as np
import pytest

from skelanim.compress import _packed_kernel as PACKED
from skelanim.runtime import _numba_kernels as NK, _parallel_kernels as PK, _stack_kernels as SK
from skelanim.runtime import _skin_kernels as SKIN, _world_kernels as WK


def _sig(*arrays):
    return tuple(nb.typeof(a) for a in arrays)


def _f32(*shape):
    return np.zeros(shape, np.float32)


_i64 = np.zeros(2, np.int64)
_T, _R = _f32(2, 3, 3), _f32(2, 3, 4)


def _cases():
    n1 = np.zeros(2, np.float32)
    pose = (_T, _R, _T)
    yield "sample", NK.sample, _sig(*pose, _i64, _i64, n1, *pose)
    yield "_blend_par", PK._blend_par, _sig(*pose, *pose, n1, *pose) + (nb.int64,)
    yield "frame", NK.frame, _sig(*pose, _i64, _i64, n1, _i64, _i64, n1, n1, np.zeros(3, np.int32), *pose,
                                  _f32(2, 3, 4, 4), _f32(64))
    yield "lbs", SKIN.lbs, (_sig(_f32(2, 3, 4, 4), _f32(1, 5, 3), _f32(1, 5, 3), np.zeros((5, 4), np.uint16),
                                 _f32(5, 4), _f32(2, 5, 3), _f32(2, 5, 3)) + (nb.boolean,)
                            + _sig(np.zeros((1, 3), np.int64)) + (nb.int64, nb.int64))


@pytest.mark.parametrize("name,disp,sig", list(_cases()), ids=[c[0] for c in _cases()])
def test_hot_kernel_has_no_reference_counting(name, disp, sig):
    opts = {k: v for k, v in disp.targetoptions.items() if k not in ("cache", "nopython")}
    fresh = nb.njit(**opts)(disp.py_func)
    fresh.compile(sig)
    asm = fresh.inspect_asm(fresh.signatures[0])
    assert "NRT_incref" not in asm and "NRT_decref" not in asm, \
        f"{name}: reference counting back in its machine code ({asm.count('NRT_incref')} increfs)"


# every kernel of the bench's hot stages (compiling each afresh would take minutes: the four above
# stand for them, and these must keep the option that gives that machine code)
HOT = [NK.sample, NK.blend, NK.blend_nlerp, NK.frame, NK.blend_layers, NK.frame_coords, WK.pose_to_world,
       WK.affine_mul, PK._sample_par, PK._blend_par, PK._blend_nlerp_par, PK._pose_to_world_par, PK._frame_par,
       PK._affine_mul_par, PK._blend_layers_par, SK.stack_frame, SK.stack_frame_par, SKIN.lbs, SKIN.lbs_par,
       SKIN.dqs, SKIN.dqs_par, PACKED.sample_packed, PACKED.sample_packed_par]


def test_hot_kernels_are_compiled_without_reference_counting():
    counted = [d.py_func.__qualname__ for d in HOT if d.targetoptions.get("_nrt", True)]
    assert not counted, f"compiled with reference counting: {counted}"
