"""Root motion: extract the root's horizontal travel and heading from a clip, and integrate it.

A clip's *root-motion track* is the heading frame of its root joint over time, relative to the
first key: M(t) = H(t) · H(0)⁻¹ where H(t) is the rotation about the up axis by the root's yaw
(its twist about up) followed by the root's horizontal position. ``extract_root_motion`` returns
the track and the clip *in place*: the root's local transform premultiplied (in model space) by
M(t)⁻¹, so it keeps its height, tilt and sway but stays at its first key's spot and heading.
Which of the two horizontal axes and whether the yaw are extracted is configurable; the root
joint is named or detected (the top-most joint whose subtree holds most of the skeleton and
whose translation moves).

Integration: a character's world transform C (yaw, horizontal position) is composed with the
track's motion between the previous and the new playback phase, ``C ← C · P(old)⁻¹ · P(new)``,
where P is the *unwrapped* track: for a repeating clip P(phase) = L^k · M(t) with L = M(duration)
the displacement of one loop, k the loop count and t the clip time. This is exact for any dt, in
both directions, across any number of wraps (no snap); ping-pong and once use P = M(t). Several
layers' motions blend by their weights (yaw and translation weighted means).

Planar transforms are kept as (yaw θ, complex position c) with c = z + i·x for a Y-up asset and
c = x + i·y for Z-up, so a rotation by θ about up is a multiplication by e^{iθ}.
"""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from ..errors import DataError
from ..math import qmul, mat3_to_quat

__all__ = ["RootMotion", "RootMotionBank", "extract_root_motion", "find_root", "planar_matrix",
           "compose", "inverse", "power"]


# ---------------------------------------------------------------------------------- planar algebra
def compose(a, b):
    """(θa, ca) ∘ (θb, cb): apply b, then a (arrays broadcast)."""
    ta, ca = a
    tb, cb = b
    return ta + tb, ca + np.exp(1j * ta) * cb


def inverse(a):
    t, c = a
    return -t, -np.exp(-1j * t) * c


def power(a, k):
    """a^k for integer arrays k (negative too): (kθ, c · Σ_{i<k} e^{iiθ}) in closed form."""
    t, c = a
    k = np.asarray(k, np.float64)
    e = np.exp(1j * t)
    small = np.abs(t) < 1e-9
    den = np.where(small, 1.0, 1.0 - e)
    s = np.where(small, k, (1.0 - np.exp(1j * t * k)) / den)
    return t * k, c * s


def asset_up(asset) -> str:
    """The up axis of an asset ("Y" or "Z") from its metadata (as the renderer reads it)."""
    meta = asset.meta or {}
    if str(meta.get("up", "Y")).upper().startswith("Z"):
        return "Z"
    axes = meta.get("axes")
    if isinstance(axes, (list, tuple)) and len(axes) > 1 and "Z" in str(axes[1]):
        return "Z"
    return "Y"


def _axes(up):
    up = str(up).upper()
    if up not in ("Y", "Z"):
        raise DataError(f"up axis must be Y or Z, got {up!r}")
    # (index of the real part, index of the imaginary part, up index)
    return (2, 0, 1) if up == "Y" else (0, 1, 2)


def planar_matrix(yaw, c, up="Y"):
    """4x4 matrices (..., 4, 4) of planar transforms: rotation about up by ``yaw``, then the
    horizontal translation ``c`` (complex, see the module docstring)."""
    re, im, u = _axes(up)
    yaw = np.asarray(yaw, np.float64)
    c = np.asarray(c, np.complex128)
    shape = np.broadcast(yaw, c).shape
    m = np.zeros(shape + (4, 4))
    co, si = np.cos(yaw), np.sin(yaw)
    m[..., u, u] = 1.0
    # rotation by θ about up acts on (re, im) coordinates as multiplication by e^{iθ}
    m[..., re, re] = co
    m[..., re, im] = -si
    m[..., im, re] = si
    m[..., im, im] = co
    m[..., re, 3] = c.real
    m[..., im, 3] = c.imag
    m[..., 3, 3] = 1.0
    return m


def _heading(world, up, axes, yaw):
    """Heading frames (θ (F,), c (F,)) of root world matrices (F, 4, 4)."""
    re, im, u = _axes(up)
    p = world[:, :3, 3]
    rot = world[:, :3, :3] / np.linalg.norm(world[:, :3, :3], axis=-2, keepdims=True)
    q = mat3_to_quat(rot)
    theta = np.unwrap(2 * np.arctan2(q[:, u], q[:, 3])) if yaw else np.zeros(len(p))
    c = p[:, re] + 1j * p[:, im]
    names = "XYZ"
    keep_re = names[re].lower() in axes
    keep_im = names[im].lower() in axes
    c = (c.real if keep_re else np.full(len(c), c[0].real)) + 1j * (c.imag if keep_im else np.full(len(c), c[0].imag))
    return theta, c


# ---------------------------------------------------------------------------------- tracks
@dataclass(frozen=True, eq=False)
class RootMotion:
    """Root-motion track of one clip at the clip's keys: ``yaw`` (F,) radians about up and ``offset``
    (F,) complex horizontal position, both relative to the first key (M(0) = identity)."""
    clip: str
    root: int
    up: str
    yaw: np.ndarray
    offset: np.ndarray

    @property
    def loop(self):
        """The displacement of one pass through the clip, L = M(duration): (yaw, complex)."""
        return float(self.yaw[-1]), complex(self.offset[-1])

    def displacement(self) -> np.ndarray:
        """Horizontal travel of one pass as a 3-vector in model space (metres or file units)."""
        re, im, _ = _axes(self.up)
        v = np.zeros(3)
        v[re], v[im] = self.offset[-1].real, self.offset[-1].imag
        return v

    @classmethod
    def constant(cls, clip, velocity, yaw_rate=0.0, up="Y", root=0):
        """A track of constant velocity (3-vector in model space, units / s) and turning rate
        (rad / s) for an in-place clip that has none of its own (the built-in walk)."""
        re, im, _ = _axes(up)
        t = clip.frame_times()
        v = np.asarray(velocity, np.float64)
        w = float(yaw_rate)
        vc = v[re] + 1j * v[im]
        if abs(w) < 1e-12:
            off = vc * t
        else:                                  # integral of e^{iwt} vc dt
            off = vc * (np.exp(1j * w * t) - 1) / (1j * w)
        return cls(clip.name, root, up, w * t, off.astype(np.complex128))


def find_root(skeleton, clip=None) -> int:
    """The root-motion joint: the top-most joint whose subtree holds at least half the joints and
    (when ``clip`` is given) whose model-space position moves; else the first such joint."""
    from ..runtime.masks import descendants
    J = skeleton.num_joints
    big = [j for j in range(J) if descendants(skeleton, j).sum() * 2 >= J]
    if clip is not None and clip.num_frames > 1:
        from ..runtime import pose_to_world, Pose
        w = pose_to_world(skeleton, Pose(clip.translations, clip.rotations, clip.scales))
        p = w[:, :, :3, 3]
        rng = np.ptp(p, axis=0).max(-1)
        for j in big:
            if rng[j] > 1e-6 * skeleton.height():
                return j
    return big[0] if big else 0


def extract_root_motion(skeleton, clip, root=None, axes=None, yaw=True, up="Y"):
    """Split ``clip`` into (in-place clip, :class:`RootMotion`).

    root: joint name or index (default :func:`find_root`); axes: which horizontal model axes to
    extract (default both: "xz" for Y-up, "xy" for Z-up; or one of them); yaw: extract the heading too; up:
    the asset's up axis. The in-place clip's root local transform is C(t) · L(t) with C(t) =
    P(t)⁻¹ · M(t)⁻¹ · P(t), P the root's parent model transform, so ``apply`` reproduces the
    clip exactly at its keys."""
    from ..clip import Clip
    from ..runtime import pose_to_world, Pose
    from ..math import invert_affine
    up = str(up).upper()
    re, im, u = _axes(up)
    axes = ("xz" if up == "Y" else "xy") if axes is None else str(axes).lower()
    horiz = {"XYZ"[re].lower(), "XYZ"[im].lower()}
    if not set(axes) <= horiz:
        raise DataError(f"root-motion axes {axes!r}: only the horizontal axes {''.join(sorted(horiz))} (up is {up})")
    if root is None:
        r = find_root(skeleton, clip)
    elif isinstance(root, str):
        r = skeleton.index(root)
    else:
        r = int(root)
    dense = clip.to_dense()
    T, R, S = dense.translations.astype(np.float64), dense.rotations.astype(np.float64), dense.scales.astype(np.float64)
    world = pose_to_world(skeleton, Pose(T.astype(np.float32), R.astype(np.float32), S.astype(np.float32))).astype(np.float64)
    theta, c = _heading(world[:, r], up, axes, yaw)
    H = (theta, c)
    H0inv = inverse((theta[0], c[0]))
    M = compose(H, H0inv)
    Minv = planar_matrix(*inverse(M), up=up)                      # (F, 4, 4)
    p = skeleton.parents[r]
    P = world[:, p] if p >= 0 else np.broadcast_to(np.eye(4), world[:, r].shape)
    C = invert_affine(P) @ Minv @ P
    C3 = C[:, :3, :3] / np.linalg.norm(C[:, :3, :3], axis=-2, keepdims=True)
    qc = mat3_to_quat(C3)
    T2, R2 = T.copy(), R.copy()
    T2[:, r] = np.einsum("fij,fj->fi", C[:, :3, :3], T[:, r]) + C[:, :3, 3]
    R2[:, r] = qmul(qc, R[:, r])
    inplace = Clip(dense.name, dense.fps, T2.astype(np.float32), R2.astype(np.float32), S.astype(np.float32),
                   times=dense.times, morph_weights=getattr(dense, "morph_weights", None))
    return inplace, RootMotion(dense.name, r, up, M[0].astype(np.float64), M[1].astype(np.complex128))


class RootMotionBank:
    """Root-motion tracks of every clip of a :class:`ClipBank`, row-aligned with its frames, so one
    ``frame_coords`` gathers them for N characters (tracks missing for a clip = no motion)."""

    def __init__(self, bank, motions):
        R = len(bank.key_times)
        self.yaw = np.zeros(R, np.float64)
        self.offset = np.zeros(R, np.complex128)
        self.loop_yaw = np.zeros(len(bank), np.float64)
        self.loop_offset = np.zeros(len(bank), np.complex128)
        self.up = "Y"
        by_name = {m.clip: m for m in motions if m is not None}
        for i, name in enumerate(bank.names):
            m = by_name.get(name)
            if m is None:
                continue
            if len(m.yaw) != bank.frames[i]:
                raise DataError(f"root motion of clip {name!r} has {len(m.yaw)} keys, the clip {bank.frames[i]}")
            o = bank.offsets[i]
            self.yaw[o:o + len(m.yaw)] = m.yaw
            self.offset[o:o + len(m.yaw)] = m.offset
            self.loop_yaw[i], self.loop_offset[i] = m.loop
            self.up = m.up
        self.bank = bank

    def at(self, clip_ids, times):
        """M(t) per item: (yaw, complex offset) at clip-local times."""
        f0, f1, a = self.bank.frame_coords(clip_ids, times, loop=False)
        a = a.astype(np.float64)
        return (self.yaw[f0] + (self.yaw[f1] - self.yaw[f0]) * a,
                self.offset[f0] + (self.offset[f1] - self.offset[f0]) * a)

    def unwrapped(self, clip_ids, phases, loops):
        """P(phase) per item (see the module docstring): loop count k and clip time from the phase."""
        from ..playback.time_controller import phase_to_time, LoopMode
        d = self.bank.durations[clip_ids]
        t = phase_to_time(phases, d, loops)
        m = self.at(clip_ids, t)
        rep = (np.asarray(loops) == int(LoopMode.REPEAT)) & (d > 0)
        k = np.where(rep, np.floor(np.asarray(phases) / np.where(d > 0, d, 1.0)), 0.0)
        # at an exact multiple of the duration, t wraps to 0 and k counts the loop: L^k · M(0) = L^k
        lk = power((self.loop_yaw[clip_ids], self.loop_offset[clip_ids]), k)
        return compose(lk, m)
