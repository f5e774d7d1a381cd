"""Object-space error of a lossy clip, in centimetres.

Two figures per frame and joint, from the raw and the decompressed world matrices Wr, Wl and their
difference Δ = Wr − Wl (linear part ΔA, translation Δt):

* **The shell-ball bound** (``max_cm``, what ``--max-error`` guarantees): the error of a point p in
  the joint's local space is |ΔA·p + Δt|, so over the whole ball |p| ≤ r (r = ``shell_cm``, 3 cm)
  it is at most |Δt| + ‖ΔA‖₂·r, with ‖ΔA‖₂ the spectral norm (largest singular value, from the
  closed form of the 3x3 symmetric eigenproblem ΔAᵀΔA, to ~3e-11 relative). This bounds the
  joint origin (|Δt|), the ACL points and every skin vertex within r of the joint.
* **ACL's figure** (``acl_max_cm``, comparable with ACL's published numbers): virtual vertices at
  r along the joint's local +X, +Y and +Z, max over the three. It can miss the error at the joint
  itself and between the axes, so it can be below the bound, never above it.
"""
from __future__ import annotations

import math

import numba as nb
import numpy as np

from .._jit import njit
from ..runtime._parallel_kernels import LINE, _blocks, _span
from ..runtime._scratch import stack_zeros
from ..runtime.local_to_world import pose_to_world_f64


# fastmath=False said explicitly: Numba gives a kernel that leaves an option unset its caller's
# (the search's fastmath kernels call joint_error), and its cache keeps one machine code per
# signature, whichever caller compiled it first; the error must be the same IEEE arithmetic wherever
# it is computed (a fastmath joint_error differed from _shell_error by 7e-10 on a double eigenvalue)
_scalar = njit(nogil=True, boundscheck=False, refcounts=False, error_model="numpy", fastmath=False, inline="always")
_kernel = njit(nogil=True, boundscheck=False, refcounts=False, error_model="numpy", fastmath=False)


@_scalar
def _largest_eig_sym3(a00, a01, a02, a11, a12, a22):
    """Largest eigenvalue of a symmetric 3x3 matrix: the trigonometric closed form (Smith 1961),
    λ = q + 2p·cos(acos(r)/3), with c = cos(acos(r)/3) found as the largest root of 4c³ − 3c = r
    by Newton's method from c₀ = 1/2 + √((1 + r)/6) (an upper bound of the root: the iterates
    decrease to it; 5 steps reach the double's precision over all of r ∈ [−1, 1], within the
    formula's own conditioning). No transcendental call and no branch: a loop of it vectorizes
    (``_shell_error``). Agrees with ``numpy.linalg.eigvalsh`` to ~3e-11 relative, as acos/cos did."""
    p1 = a01 * a01 + a02 * a02 + a12 * a12
    top = max(a00, max(a11, a22))
    q = (a00 + a11 + a22) / 3.0
    b00, b11, b22 = a00 - q, a11 - q, a22 - q
    p2 = b00 * b00 + b11 * b11 + b22 * b22 + 2.0 * p1
    p = math.sqrt(p2 / 6.0)
    ip = 1.0 / p if p > 0.0 else 0.0
    c00, c11, c22, c01, c02, c12 = b00 * ip, b11 * ip, b22 * ip, a01 * ip, a02 * ip, a12 * ip
    det = c00 * (c11 * c22 - c12 * c12) - c01 * (c01 * c22 - c12 * c02) + c02 * (c01 * c12 - c11 * c02)
    r = min(max(det / 2.0, -1.0), 1.0)
    c = 0.5 + math.sqrt((1.0 + r) / 6.0)
    for _ in range(5):
        c -= (4.0 * c * c * c - 3.0 * c - r) / max(12.0 * c * c - 3.0, 1e-300)
    lam = max(q + 2.0 * p * c, top)     # the largest eigenvalue is >= every diagonal entry
    return top if p1 == 0.0 or p == 0.0 else lam


@_scalar
def _gram(wr, wl, f, j, d):
    """Δ = wr[f, j] − wl[f, j]: (|Δt|², the Gram matrix ΔAᵀΔA's six entries, ACL's figure
    max over the axes a of |ΔA[:, a]·d + Δt|)."""
    worst = 0.0
    dt2 = 0.0
    for r in range(3):          # wr float32 or float64: the differences in float64 either way
        x = np.float64(wr[f, j, r, 3]) - wl[f, j, r, 3]
        dt2 += x * x
    g00 = g01 = g02 = g11 = g12 = g22 = 0.0
    for r in range(3):
        e0 = np.float64(wr[f, j, r, 0]) - wl[f, j, r, 0]
        e1 = np.float64(wr[f, j, r, 1]) - wl[f, j, r, 1]
        e2 = np.float64(wr[f, j, r, 2]) - wl[f, j, r, 2]
        g00 += e0 * e0; g01 += e0 * e1; g02 += e0 * e2
        g11 += e1 * e1; g12 += e1 * e2; g22 += e2 * e2
    for a in range(3):
        s = 0.0
        for r in range(3):
            x = (np.float64(wr[f, j, r, a]) - wl[f, j, r, a]) * d + (np.float64(wr[f, j, r, 3]) - wl[f, j, r, 3])
            s += x * x
        worst = max(worst, s)
    return dt2, g00, g01, g02, g11, g12, g22, math.sqrt(worst)


@_scalar
def _ball(dt2, g00, g01, g02, g11, g12, g22, acl, d):
    """|Δt| + ‖ΔA‖₂·d, never below a point it bounds (ACL's figure; rounding of the closed form)."""
    sigma = math.sqrt(max(_largest_eig_sym3(g00, g01, g02, g11, g12, g22), 0.0))
    return max(math.sqrt(dt2) + sigma * d, acl)


@_kernel
def joint_error(wr, wl, f, j, d):
    """(ball, acl) of joint j at frame f: ball = |Δt| + ‖ΔA‖₂·d, acl = max over the axes a of
    |ΔA[:, a]·d + Δt| (float64; wr, wl (F, J, 3 or 4, 4), Δ = wr − wl). The encoder's search calls it
    too; :func:`_shell_error` gives the same bits."""
    dt2, g00, g01, g02, g11, g12, g22, acl = _gram(wr, wl, f, j, d)
    return _ball(dt2, g00, g01, g02, g11, g12, g22, acl, d), acl


@_kernel
def _shell_error(wr, wl, d, ball, acl, g):
    """ball[f, j] = |Δt| + ‖ΔA‖₂·d; acl[f, j] = max over the axes a of |ΔA[:, a]·d + Δt| (float64),
    :func:`joint_error` at every frame and joint: per frame the joints' Gram matrices into the
    scratch g (7, J) float64, then one loop of the eigenvalue over them (it vectorizes)."""
    F, J = ball.shape
    for f in range(F):
        for j in range(J):
            g[0, j], g[1, j], g[2, j], g[3, j], g[4, j], g[5, j], g[6, j], acl[f, j] = _gram(wr, wl, f, j, d)
        for j in range(J):
            ball[f, j] = _ball(g[0, j], g[1, j], g[2, j], g[3, j], g[4, j], g[5, j], g[6, j], acl[f, j], d)


@_kernel
def _largest_ball(wr, wl, d, best=0.0):
    """max over frames and joints of :func:`_shell_error`'s ``ball`` (the same bits), or ``best``
    when that is larger: the spectral norm is computed only where |Δt| + ‖ΔA‖_F·d (‖ΔA‖₂ ≤ ‖ΔA‖_F,
    ACL's figure under the ball) could reach the largest so far (with a 1e-9 margin for the
    rounding of either form)."""
    F, J = wr.shape[0], wr.shape[1]
    for f in range(F):
        for j in range(J):
            dt2, g00, g01, g02, g11, g12, g22, acl = _gram(wr, wl, f, j, d)
            if (math.sqrt(dt2) + math.sqrt(g00 + g11 + g22) * d) * (1.0 + 1e-9) >= best:
                best = max(best, _ball(dt2, g00, g01, g02, g11, g12, g22, acl, d))
    return best


# the same kernels over the threads (``skelanim.threads``), each thread taking chunks of frames
# (``_parallel_kernels._span``): every frame's figures come from the same code, so the same bits
_kernel_par = njit(nogil=True, boundscheck=False, refcounts=False, error_model="numpy", fastmath=False, parallel=True)


@_kernel_par
def _shell_error_par(wr, wl, d, ball, acl, g, nb_):
    """:func:`_shell_error` over ``nb_`` threads; g (nb_, 7, J): each thread's scratch."""
    F = ball.shape[0]
    counters = stack_zeros(nb_ * LINE, np.int64)
    for b in nb.prange(nb_):
        lo, hi, k = _span(counters, b, 0, nb_, F, 1)
        while lo < hi:
            _shell_error(wr[lo:hi], wl[lo:hi], d, ball[lo:hi], acl[lo:hi], g[b])
            lo, hi, k = _span(counters, b, k, nb_, F, 1)


@_kernel_par
def _largest_ball_par(wr, wl, d, nb_):
    """:func:`_largest_ball` over ``nb_`` threads: each keeps its own largest (its own cache line),
    then the largest of those (a maximum of the same values: the same bits)."""
    F = wr.shape[0]
    counters = stack_zeros(nb_ * LINE, np.int64)
    best = stack_zeros(nb_ * LINE, np.float64)
    for b in nb.prange(nb_):
        lo, hi, k = _span(counters, b, 0, nb_, F, 1)
        while lo < hi:
            best[b * LINE] = _largest_ball(wr[lo:hi], wl[lo:hi], d, best[b * LINE])
            lo, hi, k = _span(counters, b, k, nb_, F, 1)
    top = 0.0
    for b in range(nb_):
        top = max(top, best[b * LINE])
    return top


def largest_error(skeleton, raw_pose, lossy_pose, unit_cm=1.0, shell_cm=3.0):
    """``object_space_errors(...)[0].max()`` (cm), the same number, without the per-joint arrays."""
    wr = pose_to_world_f64(skeleton, raw_pose)
    wl = pose_to_world_f64(skeleton, lossy_pose)
    if wr.shape[0] * wr.shape[1] == 0:
        return 0.0
    wr, wl, d = np.ascontiguousarray(wr), np.ascontiguousarray(wl), float(shell_cm / unit_cm)
    k = _blocks(wr.shape[0])
    return float(_largest_ball(wr, wl, d) if k == 0 else _largest_ball_par(wr, wl, d, k)) * unit_cm


def object_space_errors(skeleton, raw_pose, lossy_pose, unit_cm=1.0, shell_cm=3.0, raw_world=None):
    """Per frame and joint (cm): the shell-ball bound (F, J) and ACL's three-axis figure (F, J).
    ``raw_world`` (F, J, 4, 4) or without the last row (F, J, 3, 4), float64 or float32, skips
    recomputing the raw worlds."""
    # the raw worlds as pose_to_world_f64 rounds them (float32), differences taken in float64
    wr = pose_to_world_f64(skeleton, raw_pose) if raw_world is None else raw_world
    wr = np.ascontiguousarray(wr, None if wr.dtype == np.float32 else np.float64)
    wl = pose_to_world_f64(skeleton, lossy_pose)
    ball = np.empty(wr.shape[:2])
    acl = np.empty(wr.shape[:2])
    wl, d, k = np.ascontiguousarray(wl), float(shell_cm / unit_cm), _blocks(ball.shape[0])
    if k == 0:
        _shell_error(wr, wl, d, ball, acl, np.empty((7, ball.shape[1])))
    else:
        _shell_error_par(wr, wl, d, ball, acl, np.empty((k, 7, ball.shape[1])), k)
    ball *= unit_cm
    acl *= unit_cm
    return ball, acl


def object_space_error(skeleton, raw_pose, lossy_pose, unit_cm=1.0, shell_cm=3.0, raw_world=None):
    """Per frame and joint, the shell-ball bound (cm): array (F, J) (see the module docstring)."""
    return object_space_errors(skeleton, raw_pose, lossy_pose, unit_cm, shell_cm, raw_world)[0]


def measure_error(skeleton, raw_clip, lossy_clip, unit_cm=1.0, shell_cm=3.0, raw_world=None):
    """Stats over every raw frame of the shell-ball bound: max, mean, p99 (cm), share under 0.01 cm,
    the per-frame max; and ACL's three-axis figure beside it: ``acl_max_cm``, ``acl_mean_cm``.

    ``raw_world`` (F, J, 4, 4) or (F, J, 3, 4) (float32 as ``pose_to_world_f64`` gives them, or float64) skips
    recomputing the raw poses (the encoder's search)."""
    t = raw_clip.frame_times()
    raw_pose = None if raw_world is not None else raw_clip.sample(t, loop=False)
    return error_stats(*object_space_errors(skeleton, raw_pose, lossy_clip.sample(t, loop=False), unit_cm, shell_cm,
                                            raw_world))


def error_stats(e, acl):
    """:func:`measure_error`'s figures from the per-frame, per-joint bound ``e`` and ACL's figure
    ``acl`` (F, J) cm (:func:`object_space_errors`)."""
    return {"max_cm": float(e.max()), "mean_cm": float(e.mean()), "p99_cm": float(np.percentile(e, 99)),
            "under_0.01cm": float((e < 0.01).mean()), "acl_max_cm": float(acl.max()),
            "acl_mean_cm": float(acl.mean()), "per_frame": e.max(1)}
