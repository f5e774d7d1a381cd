"""The built-in character: a deterministic procedural humanoid with a closed skin and four clips.

22 joints in metres, Y up, facing +Z, left = +X. The skin is one capsule per bone, welded into a
single mesh, with smoothly blended weights across each joint. Clips (30 fps, looping, first frame
equals last): idle, walk, run, punch. Everything is computed from closed formulas, so the result is
the same on every machine.
"""
from __future__ import annotations

import functools

import numpy as np

from .asset import Asset, Mesh, Skin, top_k_influences
from .clip import Clip
from .math import quat_from_euler
from .skeleton import Skeleton

FPS = 30.0

# name, parent, offset from parent (rest), capsule radius (0 = no capsule)
_JOINTS = [
    ("hips", None, (0.0, 0.98, 0.0), 0.13),
    ("spine1", "hips", (0.0, 0.10, 0.0), 0.135),
    ("spine2", "spine1", (0.0, 0.12, 0.0), 0.14),
    ("spine3", "spine2", (0.0, 0.12, 0.0), 0.15),
    ("neck", "spine3", (0.0, 0.15, 0.0), 0.05),
    ("head", "neck", (0.0, 0.09, 0.01), 0.11),
    ("clavicle_l", "spine3", (0.04, 0.10, 0.0), 0.055),
    ("upperarm_l", "clavicle_l", (0.15, -0.01, 0.0), 0.05),
    ("forearm_l", "upperarm_l", (0.06, -0.27, 0.0), 0.042),
    ("hand_l", "forearm_l", (0.04, -0.25, 0.02), 0.035),
    ("clavicle_r", "spine3", (-0.04, 0.10, 0.0), 0.055),
    ("upperarm_r", "clavicle_r", (-0.15, -0.01, 0.0), 0.05),
    ("forearm_r", "upperarm_r", (-0.06, -0.27, 0.0), 0.042),
    ("hand_r", "forearm_r", (-0.04, -0.25, 0.02), 0.035),
    ("thigh_l", "hips", (0.10, -0.06, 0.0), 0.075),
    ("shin_l", "thigh_l", (0.0, -0.43, 0.01), 0.058),
    ("foot_l", "shin_l", (0.0, -0.41, -0.03), 0.045),
    ("toe_l", "foot_l", (0.0, -0.06, 0.13), 0.04),
    ("thigh_r", "hips", (-0.10, -0.06, 0.0), 0.075),
    ("shin_r", "thigh_r", (0.0, -0.43, 0.01), 0.058),
    ("foot_r", "shin_r", (0.0, -0.41, -0.03), 0.045),
    ("toe_r", "foot_r", (0.0, -0.06, 0.13), 0.04),
]
# leaf joints get a capsule along this local direction (length in metres)
_LEAF = {"head": ((0.0, 1.0, 0.05), 0.2), "hand_l": ((0.15, -1.0, 0.1), 0.16),
         "hand_r": ((-0.15, -1.0, 0.1), 0.16), "toe_l": ((0, -0.15, 1.0), 0.07),
         "toe_r": ((0, -0.15, 1.0), 0.07)}
# the single child whose bone a joint's capsule follows (joints with several children)
_FOLLOW = {"hips": "spine1", "spine3": "neck"}


def skeleton() -> Skeleton:
    names = [j[0] for j in _JOINTS]
    parents = [-1 if j[1] is None else names.index(j[1]) for j in _JOINTS]
    t = np.array([j[2] for j in _JOINTS], np.float32)
    r = np.tile(np.array([0, 0, 0, 1], np.float32), (len(names), 1))
    sk, _ = Skeleton.build(names, parents, t, r)
    return sk


def _capsule(a, b, radius, n_around=20, n_len=10, n_cap=5):
    """Closed capsule from a to b: positions (V,3), triangles, and axial fraction s in [0,1] per vertex."""
    a = np.asarray(a, np.float64)
    b = np.asarray(b, np.float64)
    axis = b - a
    L = np.linalg.norm(axis)
    y = axis / L
    helper = np.array([0, 0, 1.0]) if abs(y[2]) < 0.9 else np.array([1.0, 0, 0])
    x = np.cross(helper, y)
    x /= np.linalg.norm(x)
    z = np.cross(x, y)
    rings = []  # (axial distance from a, ring radius)
    for k in range(1, n_cap):
        th = -np.pi / 2 + k * (np.pi / 2) / n_cap
        rings.append((radius * np.sin(th), radius * np.cos(th)))
    for k in range(n_len + 1):
        rings.append((L * k / n_len, radius))
    for k in range(1, n_cap):
        th = k * (np.pi / 2) / n_cap
        rings.append((L + radius * np.sin(th), radius * np.cos(th)))
    ang = np.arange(n_around) * 2 * np.pi / n_around
    ax = np.array([r[0] for r in rings])
    rad = np.array([r[1] for r in rings])
    ring_pts = (a + ax[:, None, None] * y
                + rad[:, None, None] * (np.cos(ang)[None, :, None] * x + np.sin(ang)[None, :, None] * z))
    pts = np.concatenate([[a - radius * y], ring_pts.reshape(-1, 3), [b + radius * y]])
    axial = np.concatenate([[-radius], np.repeat(ax, n_around), [L + radius]])
    R = len(rings)
    tris = []
    i = np.arange(n_around)
    i2 = (i + 1) % n_around
    first = 1
    tris.append(np.stack([np.zeros(n_around, int), first + i2, first + i], 1))
    for r in range(R - 1):
        b0 = first + r * n_around
        b1 = b0 + n_around
        tris.append(np.stack([b0 + i, b0 + i2, b1 + i2], 1))
        tris.append(np.stack([b0 + i, b1 + i2, b1 + i], 1))
    last = first + (R - 1) * n_around
    top = len(pts) - 1
    tris.append(np.stack([last + i, last + i2, np.full(n_around, top)], 1))
    return pts, np.concatenate(tris), np.clip(axial / L, 0.0, 1.0)


def _smooth(x):
    x = np.clip(x, 0.0, 1.0)
    return x * x * (3 - 2 * x)


def skin_mesh(sk: Skeleton):
    world = sk.rest_world()
    pos = world[:, :3, 3].astype(np.float64)
    names = list(sk.names)
    P, T, JJ, WW = [], [], [], []
    base = 0
    for j, (name, parent, _off, radius) in enumerate(_JOINTS):
        j = names.index(name)
        if name in _LEAF:
            d, length = _LEAF[name]
            d = np.asarray(d, np.float64)
            end = pos[j] + world[j, :3, :3].astype(np.float64) @ (d / np.linalg.norm(d)) * length
            child = -1
        else:
            cname = _FOLLOW.get(name) or next(n for n, p, *_ in _JOINTS if p == name)
            child = names.index(cname)
            end = pos[child]
        pts, tris, s = _capsule(pos[j], end, radius)
        p = sk.parents[j]
        w_parent = np.where(p >= 0, 0.5 * (1 - _smooth(s / 0.25)), 0.0)
        w_child = np.where(child >= 0, 0.5 * _smooth((s - 0.75) / 0.25), 0.0)
        # a touch of the grandparent keeps shoulders and hips soft (a 4th influence)
        gp = sk.parents[p] if p >= 0 else -1
        w_gp = np.where(gp >= 0, 0.15 * w_parent, 0.0)
        w_self = 1 - w_parent - w_child - w_gp
        jj = np.stack([np.full(len(s), j), np.full(len(s), max(p, 0)), np.full(len(s), max(child, 0)),
                       np.full(len(s), max(gp, 0))], 1)
        ww = np.stack([w_self, w_parent, w_child, w_gp], 1)
        P.append(pts); T.append(tris + base); JJ.append(jj); WW.append(ww)
        base += len(pts)
    joints, weights = top_k_influences(np.concatenate(JJ), np.concatenate(WW), 4)
    mesh = Mesh("body", np.concatenate(P).astype(np.float32), np.concatenate(T).astype(np.uint32))
    return mesh, Skin("body", joints, weights)


def _clip(sk, name, period, pose_fn):
    F = int(round(period * FPS)) + 1
    t = np.arange(F) / FPS
    phi = 2 * np.pi * t / period
    J = sk.num_joints
    euler = np.zeros((F, J, 3))
    trans = np.broadcast_to(sk.rest_translations, (F, J, 3)).astype(np.float64).copy()
    idx = {n: i for i, n in enumerate(sk.names)}
    pose_fn(phi, lambda n: euler[:, idx[n]], lambda n: trans[:, idx[n]])
    rot = quat_from_euler(euler, "XYZ")
    return Clip(name, FPS, trans.astype(np.float32), rot.astype(np.float32), np.ones((F, J, 3), np.float32))


def _idle(phi, e, t):
    s = np.sin(phi)
    e("spine1")[:, 0] = 1.5 * s
    e("spine2")[:, 0] = 2.0 * s
    e("spine3")[:, 0] = -1.5 * s
    e("head")[:, 1] = 6 * np.sin(phi + 0.5)
    e("neck")[:, 0] = -2 * s
    for side, sign in (("l", 1), ("r", -1)):
        e(f"upperarm_{side}")[:, 2] = sign * (4 + 2 * s)
        e(f"forearm_{side}")[:, 0] = -8 - 3 * s
        e(f"thigh_{side}")[:, 0] = -2
        e(f"shin_{side}")[:, 0] = 4
        e(f"foot_{side}")[:, 0] = -2
    t("hips")[:, 1] -= 0.008 + 0.006 * (1 - np.cos(phi)) / 2


def _gait(amp_thigh, amp_knee, amp_arm, elbow, lean, bob):
    def fn(phi, e, t):
        s = np.sin(phi)
        e("spine1")[:, 0] = lean
        e("spine1")[:, 1] = 6 * s
        e("hips")[:, 1] = -6 * s
        e("neck")[:, 0] = -lean * 0.5
        for side, sign in (("l", 1), ("r", -1)):
            ph = phi if side == "l" else phi + np.pi
            e(f"thigh_{side}")[:, 0] = -amp_thigh * np.sin(ph)
            e(f"shin_{side}")[:, 0] = 5 + amp_knee * np.maximum(0, np.sin(ph + 0.9)) ** 1.5
            e(f"foot_{side}")[:, 0] = -8 * np.sin(ph - 0.6)
            e(f"upperarm_{side}")[:, 0] = amp_arm * np.sin(ph)
            e(f"upperarm_{side}")[:, 2] = sign * 6
            e(f"forearm_{side}")[:, 0] = -elbow - 0.3 * elbow * np.maximum(0, -np.sin(ph))
        t("hips")[:, 1] += bob * np.cos(2 * phi) - bob
        t("hips")[:, 0] += 0.02 * s
    return fn


def _punch(phi, e, t):
    # phi in [0, 2pi): envelope 0 -> 1 -> 0, flat at the ends so the loop is seamless
    env = np.sin(phi / 2) ** 4
    e("spine1")[:, 1] = 5 * env
    e("spine3")[:, 1] = 12 * env
    e("spine2")[:, 0] = 6 * env
    e("head")[:, 1] = -18 * env
    e("upperarm_l")[:, 0] = -35
    e("upperarm_l")[:, 2] = 15
    e("forearm_l")[:, 0] = -105
    e("upperarm_r")[:, 0] = -35 - 55 * env
    e("upperarm_r")[:, 2] = -15 * (1 - env)
    e("forearm_r")[:, 0] = -105 * (1 - env) ** 1.5
    e("hand_r")[:, 0] = -10 * env
    for side in ("l", "r"):
        e(f"thigh_{side}")[:, 0] = -10
        e(f"shin_{side}")[:, 0] = 18
        e(f"foot_{side}")[:, 0] = -8
    e("thigh_l")[:, 1] = -10
    e("thigh_r")[:, 1] = 10
    t("hips")[:, 1] -= 0.05
    t("hips")[:, 2] += 0.04 * env


def _lean(phi, e, t):
    s = np.sin(phi)
    for j, amp in (("spine1", 6.0), ("spine2", 7.0), ("spine3", 7.0)):
        e(j)[:, 2] = amp * s                     # sway sideways
        e(j)[:, 0] = 0.4 * amp * (1 - np.cos(phi))   # and lean forward (a breath)
    e("neck")[:, 2] = -8.0 * s
    e("head")[:, 2] = -6.0 * s


def lean_clip(sk: Skeleton | None = None) -> Clip:
    """A 2 s sideways sway of the spine (head counter-rotating) that starts at the rest pose: the
    built-in additive layer (``make_additive(lean_clip())`` on top of any clip)."""
    return _clip(sk or skeleton(), "lean", 2.0, _lean)


def _stance_speed(sk, clip):
    """Forward speed (m/s) that keeps the built-in gait's feet planted: the mean of −dz/dt of both
    feet while they are in their lowest 30 % (the stance phase)."""
    from .runtime import pose_to_world
    t = np.linspace(0, clip.duration, 301)
    w = pose_to_world(sk, clip.sample(t))
    v = []
    for f in ("foot_l", "foot_r"):
        j = sk.index(f)
        y, z = w[:, j, 1, 3], w[:, j, 2, 3]
        low = y < np.percentile(y, 30)
        v.append(-np.gradient(z, t)[low].mean())
    return float(np.mean(v))


def root_motions(asset: Asset | None = None):
    """Root-motion tracks for the built-in clips (authored in place): walk and run travel forward
    (+Z) at the speed that plants their feet, idle and punch stay. Pass as ``motions=``."""
    from .runtime.root_motion import RootMotion
    a = asset or character()
    out = []
    for c in a.clips:
        v = _stance_speed(a.skeleton, c) if c.name in ("walk", "run") else 0.0
        out.append(RootMotion.constant(c, (0.0, 0.0, v)))
    return out


@functools.lru_cache(maxsize=1)
def character() -> Asset:
    """The built-in character (cached; immutable)."""
    sk = skeleton()
    mesh, skin = skin_mesh(sk)
    clips = [
        _clip(sk, "idle", 2.0, _idle),
        _clip(sk, "walk", 1.0, _gait(28, 45, 22, 12, 3, 0.02)),
        _clip(sk, "run", 2 / 3, _gait(48, 85, 45, 75, 10, 0.045)),
        _clip(sk, "punch", 1.0, _punch),
    ]
    return Asset(sk, clips, [mesh], [skin], source="builtin", meta={"unit_cm": 100.0, "up": "Y"})
