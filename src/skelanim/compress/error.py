"""Object-space error of a lossy clip, in centimetres.

Two figures per frame and joint, from the raw and the decompressed world matrices Wr, Wl and their
difference Δ = Wr − Wl (linear part ΔA, translation Δt):

* **The shell-ball bound** (``max_cm``, what ``--max-error`` guarantees): the error of a point p in
  the joint's local space is |ΔA·p + Δt|, so over the whole ball |p| ≤ r (r = ``shell_cm``, 3 cm)
  it is at most |Δt| + ‖ΔA‖₂·r, with ‖ΔA‖₂ the spectral norm (largest singular value, exact, from
  the 3x3 symmetric eigenproblem ΔAᵀΔA). This bounds the joint origin (|Δt|), the ACL points and
  every skin vertex within r of the joint.
* **ACL's figure** (``acl_max_cm``, comparable with ACL's published numbers): virtual vertices at
  r along the joint's local +X, +Y and +Z, max over the three. It can miss the error at the joint
  itself and between the axes, so it can be below the bound, never above it.
"""
from __future__ import annotations

import math

import numpy as np

from .._jit import njit
from ..runtime.local_to_world import pose_to_world_f64


@njit(nogil=True, boundscheck=False, refcounts=False)
def _largest_eig_sym3(a00, a01, a02, a11, a12, a22):
    """Largest eigenvalue of a symmetric 3x3 matrix (trigonometric closed form, Smith 1961)."""
    p1 = a01 * a01 + a02 * a02 + a12 * a12
    top = max(a00, max(a11, a22))
    if p1 == 0.0:
        return top
    q = (a00 + a11 + a22) / 3.0
    b00, b11, b22 = a00 - q, a11 - q, a22 - q
    p2 = b00 * b00 + b11 * b11 + b22 * b22 + 2.0 * p1
    p = math.sqrt(p2 / 6.0)
    if p == 0.0:
        return top
    ip = 1.0 / p
    c00, c11, c22, c01, c02, c12 = b00 * ip, b11 * ip, b22 * ip, a01 * ip, a02 * ip, a12 * ip
    det = c00 * (c11 * c22 - c12 * c12) - c01 * (c01 * c22 - c12 * c02) + c02 * (c01 * c12 - c11 * c02)
    r = min(max(det / 2.0, -1.0), 1.0)
    phi = math.acos(r) / 3.0
    return max(q + 2.0 * p * math.cos(phi), top)   # the largest eigenvalue is >= every diagonal entry


@njit(nogil=True, boundscheck=False, refcounts=False)
def joint_error(wr, wl, f, j, d):
    """(ball, acl) of joint j at frame f: ball = |Δt| + ‖ΔA‖₂·d, acl = max over the axes a of
    |ΔA[:, a]·d + Δt| (float64; wr, wl (F, J, 4, 4), Δ = wr − wl). The encoder's search calls it too."""
    worst = 0.0
    dt2 = 0.0
    for r in range(3):
        x = wr[f, j, r, 3] - wl[f, j, r, 3]
        dt2 += x * x
    g00 = g01 = g02 = g11 = g12 = g22 = 0.0
    for r in range(3):
        e0 = wr[f, j, r, 0] - wl[f, j, r, 0]
        e1 = wr[f, j, r, 1] - wl[f, j, r, 1]
        e2 = wr[f, j, r, 2] - wl[f, j, r, 2]
        g00 += e0 * e0; g01 += e0 * e1; g02 += e0 * e2
        g11 += e1 * e1; g12 += e1 * e2; g22 += e2 * e2
    for a in range(3):
        s = 0.0
        for r in range(3):
            x = (wr[f, j, r, a] - wl[f, j, r, a]) * d + (wr[f, j, r, 3] - wl[f, j, r, 3])
            s += x * x
        worst = max(worst, s)
    acl = math.sqrt(worst)
    sigma = math.sqrt(max(_largest_eig_sym3(g00, g01, g02, g11, g12, g22), 0.0))
    # the bound can never be below a point it bounds (rounding of the closed form)
    return max(math.sqrt(dt2) + sigma * d, acl), acl


@njit(nogil=True, boundscheck=False, refcounts=False)
def _shell_error(wr, wl, d, ball, acl):
    """ball[f, j] = |Δt| + ‖ΔA‖₂·d; acl[f, j] = max over the axes a of |ΔA[:, a]·d + Δt| (float64)."""
    F, J = ball.shape
    for f in range(F):
        for j in range(J):
            ball[f, j], acl[f, j] = joint_error(wr, wl, f, j, d)


def object_space_errors(skeleton, raw_pose, lossy_pose, unit_cm=1.0, shell_cm=3.0, raw_world=None):
    """Per frame and joint (cm): the shell-ball bound (F, J) and ACL's three-axis figure (F, J)."""
    wr = pose_to_world_f64(skeleton, raw_pose).astype(np.float64) if raw_world is None else raw_world
    wl = pose_to_world_f64(skeleton, lossy_pose)
    ball = np.empty(wr.shape[:2])
    acl = np.empty(wr.shape[:2])
    _shell_error(np.ascontiguousarray(wr, np.float64), np.ascontiguousarray(wl), float(shell_cm / unit_cm), ball, acl)
    return ball * unit_cm, acl * unit_cm


def object_space_error(skeleton, raw_pose, lossy_pose, unit_cm=1.0, shell_cm=3.0, raw_world=None):
    """Per frame and joint, the shell-ball bound (cm): array (F, J) (see the module docstring)."""
    return object_space_errors(skeleton, raw_pose, lossy_pose, unit_cm, shell_cm, raw_world)[0]


def measure_error(skeleton, raw_clip, lossy_clip, unit_cm=1.0, shell_cm=3.0, raw_world=None):
    """Stats over every raw frame of the shell-ball bound: max, mean, p99 (cm), share under 0.01 cm,
    the per-frame max; and ACL's three-axis figure beside it: ``acl_max_cm``, ``acl_mean_cm``.

    ``raw_world`` (F, J, 4, 4) float64 skips recomputing the raw poses (the encoder's search)."""
    t = raw_clip.frame_times()
    raw_pose = None if raw_world is not None else raw_clip.sample(t, loop=False)
    e, acl = object_space_errors(skeleton, raw_pose, lossy_clip.sample(t, loop=False), unit_cm, shell_cm, raw_world)
    return {"max_cm": float(e.max()), "mean_cm": float(e.mean()), "p99_cm": float(np.percentile(e, 99)),
            "under_0.01cm": float((e < 0.01).mean()), "acl_max_cm": float(acl.max()),
            "acl_mean_cm": float(acl.mean()), "per_frame": e.max(1)}
