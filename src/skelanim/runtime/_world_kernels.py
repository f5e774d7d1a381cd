"""World-matrix kernels: local TRS to world (N, J, 4, 4), float32 (``pose_to_world``, the 16-lane
helpers ``_world_rows`` / ``_chain`` that ``frame`` and the fused stack kernel share) and float64
(``pose_to_world_f64``, what compression measures on), scale-inheritance modes, local matrices to
world, and skinning matrices (``affine_mul``). One pass per character, single thread; the
multi-threaded wrappers are in ``_parallel_kernels``. Moved from ``_numba_kernels`` (which still
exports every name); the layout notes of that module's docstring apply.
"""
from __future__ import annotations

import numpy as np

from . import _world_simd  # noqa: F401  (in the cache key: an edit of the intrinsics recompiles these kernels)
from .._jit import njit
from ._kernel_jit import ONE, _inline, _jit, _jitn, _vinline, _vjit, _vjitn, empty64  # noqa: F401  (empty64: still importable here)
from ._world_simd import affine16, compose_rows, local_rows16, root_rows


QUADS = 192        # floats of local rows per block of 16 joints (``_world_simd.local_rows16``)
WORLD_GROUP = 4    # characters whose parent chains run interleaved


@_vinline
def _world_group(J):
    """Characters per group for J joints: up to WORLD_GROUP, their worlds within ~20 KB (L1)."""
    return max(1, min(WORLD_GROUP, 300 // max(J, 1)))


@_vinline
def _chain(lq, wm, parents, j0, J, g):
    """World matrices of joints j0 .. j0 + 15 (those < J) of g characters into wm (16J floats each)
    from their local rows in lq (``QUADS`` floats per character: ``local_rows16``'s block; row k of
    joint j0 + i at ``64 k + 4 i``), the worlds of earlier joints already in wm: one walk over the
    joints (parents first) that composes that joint of every character of the group
    (``compose_rows``: one 16-lane product; ``root_rows`` for a root). The chain is a dependent
    walk (30 joints deep on the synthetic-67 skeleton); interleaving the group's independent chains
    keeps the FMA units busy instead of waiting on each product's latency. Each character's result
    is that of g = 1."""
    J16 = 16 * J
    for j in range(j0, min(j0 + 16, J)):
        p = parents[j]
        q = 4 * (j - j0)
        if p >= 0:
            for c in range(g):
                compose_rows(wm, c * J16 + 16 * j, wm, c * J16 + 16 * p, lq, c * QUADS + q, 64)
        else:
            for c in range(g):
                root_rows(wm, c * J16 + 16 * j, lq, c * QUADS + q, 64)


@_vinline
def _world_rows(t, r, s, parents, wm, J, lq):
    """World matrices wm (16J,) of one character from its T (3J,), R (4J,), S (3J,) rows (the fused
    frame), 16 joints at a time: their local rows (``local_rows16``) into the scratch lq
    (``QUADS`` floats, ``empty64``), then ``_chain`` with a group of one."""
    for j0 in range(0, J, 16):
        if j0 + 16 <= J:
            local_rows16(t, r, s, j0, J, lq, 0, True)
        else:
            local_rows16(t, r, s, j0, J, lq, 0, False)
        _chain(lq, wm, parents, j0, J, 1)


@_inline
def rot_scale3x3(x, y, z, w, sx, sy, sz):
    """The 3x3 part R · S of a local matrix, row by row (float64 products from float32 operands:
    ``2 *`` promotes)."""
    return ((ONE - 2 * (y * y + z * z)) * sx, 2 * (x * y - w * z) * sy, 2 * (x * z + w * y) * sz,
            2 * (x * y + w * z) * sx, (ONE - 2 * (x * x + z * z)) * sy, 2 * (y * z - w * x) * sz,
            2 * (x * z - w * y) * sx, 2 * (y * z + w * x) * sy, (ONE - 2 * (x * x + y * y)) * sz)


@_inline
def _local3x4(T, R, S, n, j):
    """Rows of the local matrix T · R · S of joint j (3x3 part and translation)."""
    m00, m01, m02, m10, m11, m12, m20, m21, m22 = rot_scale3x3(R[n, j, 0], R[n, j, 1], R[n, j, 2], R[n, j, 3],
                                                               S[n, j, 0], S[n, j, 1], S[n, j, 2])
    return m00, m01, m02, m10, m11, m12, m20, m21, m22, T[n, j, 0], T[n, j, 1], T[n, j, 2]


@_vjitn
def pose_to_world(T, R, S, parents, out):
    """World matrices out (N, J, 4, 4) float32, C-contiguous, of TRS poses T (N, J, 3), R (N, J, 4),
    S (N, J, 3) float32, plain parent products, all float32. Characters go in groups
    (``_world_group``), 16 joints at a time: the local rows of those joints of the group's
    characters (``local_rows16``, one vector step each, into a 64-byte-aligned L1 scratch), then
    their interleaved parent products (``_chain``), each world written once, straight into out."""
    N, J = T.shape[0], T.shape[1]
    J3, J4, J16 = 3 * J, 4 * J, 16 * J
    T1, R1, S1, W1 = T.reshape(-1), R.reshape(-1), S.reshape(-1), out.reshape(-1)
    G = _world_group(J)
    lq = empty64(G * QUADS)
    for n in range(0, N, G):
        g = min(G, N - n)
        wm = W1[n * J16:(n + g) * J16]
        for j0 in range(0, J, 16):
            full = j0 + 16 <= J
            for c in range(g):
                m = n + c
                if full:        # no masks (the last block's loads stop at J)
                    local_rows16(T1[m * J3:(m + 1) * J3], R1[m * J4:(m + 1) * J4], S1[m * J3:(m + 1) * J3],
                                 j0, J, lq, QUADS * c, True)
                else:
                    local_rows16(T1[m * J3:(m + 1) * J3], R1[m * J4:(m + 1) * J4], S1[m * J3:(m + 1) * J3],
                                 j0, J, lq, QUADS * c, False)
            _chain(lq, wm, parents, j0, J, g)


@njit(fastmath=True, nogil=True, boundscheck=False, refcounts=False)     # no atomics per joint: 42 -> 17 ns
def pose_to_world_f64(T, R, S, parents, out):
    """World matrices out (N, J, 4, 4) of TRS poses (N, J, ...), plain parent products, one joint at
    a time: the local 3x3 and the products in float64 from float32 operands (``2 *`` promotes), the
    translation column in float32, each product rounded to out's dtype. Compression's error
    measures (``compress.error``, ``codec``) use it: their figures and the encoder's choices were
    made with these worlds, and its search (``compress._search.compose``) mirrors this arithmetic."""
    N, J = T.shape[0], T.shape[1]
    for n in range(N):
        for j in range(J):
            m00, m01, m02, m10, m11, m12, m20, m21, m22, tx, ty, tz = _local3x4(T, R, S, n, j)
            store_world(out, out, n, j, parents[j], m00, m01, m02, m10, m11, m12, m20, m21, m22, tx, ty, tz)


@_inline
def store_rows3(src, dst, n, j, p, m00, m01, m02, m10, m11, m12, m20, m21, m22, tx, ty, tz):
    """Rows 0-2 of dst[n, j] = src[n, p] @ local (or the local matrix itself for a root, p < 0);
    dst may hold three rows (F, J, 3, 4: the encoder's search, whose error reads rows 0-2 only)."""
    if p < 0:
        dst[n, j, 0, 0], dst[n, j, 0, 1], dst[n, j, 0, 2], dst[n, j, 0, 3] = m00, m01, m02, tx
        dst[n, j, 1, 0], dst[n, j, 1, 1], dst[n, j, 1, 2], dst[n, j, 1, 3] = m10, m11, m12, ty
        dst[n, j, 2, 0], dst[n, j, 2, 1], dst[n, j, 2, 2], dst[n, j, 2, 3] = m20, m21, m22, tz
    else:
        for r in range(3):
            a0, a1, a2, a3 = src[n, p, r, 0], src[n, p, r, 1], src[n, p, r, 2], src[n, p, r, 3]
            dst[n, j, r, 0] = a0 * m00 + a1 * m10 + a2 * m20
            dst[n, j, r, 1] = a0 * m01 + a1 * m11 + a2 * m21
            dst[n, j, r, 2] = a0 * m02 + a1 * m12 + a2 * m22
            dst[n, j, r, 3] = a0 * tx + a1 * ty + a2 * tz + a3


@_inline
def store_world(src, dst, n, j, p, m00, m01, m02, m10, m11, m12, m20, m21, m22, tx, ty, tz):
    """dst[n, j] = src[n, p] @ local (or the local matrix itself for a root, p < 0)."""
    store_rows3(src, dst, n, j, p, m00, m01, m02, m10, m11, m12, m20, m21, m22, tx, ty, tz)
    dst[n, j, 3, 0] = 0
    dst[n, j, 3, 1] = 0
    dst[n, j, 3, 2] = 0
    dst[n, j, 3, 3] = 1


@_jitn
def pose_to_world_inherit(T, R, S, parents, mode, src, out):
    """As pose_to_world, with ufbx's inheritance modes (Skeleton.inherit_mode): the walk keeps each
    joint's unscaled world U in out[n, j, :3] and its inherited scale s̃ in out[n, j, 3, :3], and a
    second pass turns them into U · diag(s̃). A separate kernel keeps the common path branch-free."""
    N, J = T.shape[0], T.shape[1]
    for n in range(N):
        for j in range(J):
            x, y, z, w = R[n, j, 0], R[n, j, 1], R[n, j, 2], R[n, j, 3]
            m00, m01, m02 = ONE - 2 * (y * y + z * z), 2 * (x * y - w * z), 2 * (x * z + w * y)
            m10, m11, m12 = 2 * (x * y + w * z), ONE - 2 * (x * x + z * z), 2 * (y * z - w * x)
            m20, m21, m22 = 2 * (x * z - w * y), 2 * (y * z + w * x), ONE - 2 * (x * x + y * y)
            tx, ty, tz = T[n, j, 0], T[n, j, 1], T[n, j, 2]
            sx, sy, sz = S[n, j, 0], S[n, j, 1], S[n, j, 2]
            p = parents[j]
            if p >= 0:
                px, py, pz = out[n, p, 3, 0], out[n, p, 3, 1], out[n, p, 3, 2]
                tx *= px; ty *= py; tz *= pz
                if mode[j] == 0:          # U = U_p · diag(s̃_p) · [R | t]
                    m00 *= px; m01 *= px; m02 *= px
                    m10 *= py; m11 *= py; m12 *= py
                    m20 *= pz; m21 *= pz; m22 *= pz
                else:                      # U = U_p · [R | s̃_p ⊙ t]; s̃ = S ⊙ s̃_src
                    k = src[j]
                    if k >= 0:
                        sx *= out[n, k, 3, 0]; sy *= out[n, k, 3, 1]; sz *= out[n, k, 3, 2]
            store_world(out, out, n, j, p, m00, m01, m02, m10, m11, m12, m20, m21, m22, tx, ty, tz)
            out[n, j, 3, 0] = sx
            out[n, j, 3, 1] = sy
            out[n, j, 3, 2] = sz
        for j in range(J):
            sx, sy, sz = out[n, j, 3, 0], out[n, j, 3, 1], out[n, j, 3, 2]
            for r in range(3):
                out[n, j, r, 0] *= sx
                out[n, j, r, 1] *= sy
                out[n, j, r, 2] *= sz
            out[n, j, 3, 0] = 0
            out[n, j, 3, 1] = 0
            out[n, j, 3, 2] = 0


@_jitn
def local_to_world(local, parents, out):
    N, J = local.shape[0], local.shape[1]
    for n in range(N):
        for j in range(J):
            p = parents[j]
            if p < 0:
                for r in range(4):
                    for c in range(4):
                        out[n, j, r, c] = local[n, j, r, c]
            else:
                for r in range(4):
                    for c in range(4):
                        acc = np.float32(0.0)
                        for k in range(4):
                            acc += out[n, p, r, k] * local[n, j, k, c]
                        out[n, j, r, c] = acc


@_vjitn
def affine_mul(world, inv_bind, out):
    """out[n, j] = world[n, j] @ inv_bind[j] for affine 4x4 matrices (skinning matrices), all
    C-contiguous float32, row 3 = 0 0 0 1: one 16-lane product per matrix (``affine16``)."""
    N, J = world.shape[0], world.shape[1]
    W1, B1, O1 = world.reshape(-1), inv_bind.reshape(-1), out.reshape(-1)
    for n in range(N):
        for j in range(J):
            i = 16 * (n * J + j)
            affine16(W1, i, B1, 16 * j, O1, i)
