"""A BVH export covers the whole clip: its last frame is the clip's end (a looping clip closes) and
``(Frames - 1) · Frame Time`` is the clip's duration, also when the clip's keys are not on a 1/fps
grid (explicit key times) or an export rate is asked for that does not divide the duration.

The file is read back here with its own reading of the numbers (HIERARCHY channels, MOTION rows,
Euler angles composed as BVH defines them, R = R_c1 · R_c2 · R_c3, position channels replacing the
OFFSET as skelanim writes them) and compared with the closed form of the source clip: each joint
turns about one fixed axis with an angle piecewise linear between the keys (what slerp between
those keys is), the root moves piecewise linearly; at the last frame, at random frames and at
random times between frames (BVH frames lerped where no source key falls inside the frame).
"""
import numpy as np
import pytest

import skelanim
from skelanim import Asset, Clip, Skeleton
from skelanim.export import write_bvh

KEYS = np.array([0.0, 0.13, 0.4, 0.77, 1.05])           # a loop of 1.05 s: 31.5 frames at 30 fps
AXES = np.array([[0, 1, 0], [0, 0, 1], [1, 0, 0]], float)
ANGLES = np.array([[0, 40, -30, 25, 0], [0, -35, 50, 10, 0], [0, 60, 20, -45, 0]], float)   # degrees, per joint
ROOT_X = np.array([0.0, 0.3, 0.1, -0.2, 0.0])
OFFS = np.array([[0, 0, 0], [0, 1, 0], [0, 1, 0]], float)
TOL = 1e-5                                                 # of the chain's length (2): float32 keys, 7-digit text


def _axis_angle(axis, deg):
    h = np.radians(deg)[..., None] / 2
    return np.concatenate([np.broadcast_to(axis, h.shape[:-1] + (3,)) * np.sin(h), np.cos(h)], -1)


def looping_asset(keys=KEYS, times=None, fps=30.0):
    """The clip sampled at ``times`` (default: its keys, as explicit key times; last pose = first pose)."""
    uniform = times is not None
    t = keys if times is None else times
    F = len(t)
    T = np.broadcast_to(OFFS, (F, 3, 3)).copy()
    T[:, 0, 0] = np.interp(t, keys, ROOT_X)
    R = np.stack([_axis_angle(AXES[j], np.interp(t, keys, ANGLES[j])) for j in range(3)], 1)
    sk, _ = Skeleton.build(["root", "mid", "tip"], [-1, 0, 1], OFFS, np.tile([0, 0, 0, 1.0], (3, 1)), np.ones((3, 3)))
    clip = Clip("loop", fps, T.astype(np.float32), R.astype(np.float32), np.ones((F, 3, 3), np.float32),
                times=None if uniform else keys)
    return Asset(sk, [clip], [], [], source="synthetic", meta={})


def closed_form(t, keys=KEYS):
    """World positions (n, 3 joints, 3) of the source clip at times ``t`` (s), looped onto [0, keys[-1]]."""
    d = keys[-1]
    t = np.asarray(t, np.float64)
    t = np.where(t > d, np.mod(t, d), t)
    out = np.zeros((len(t), 3, 3))
    W = np.tile(np.eye(4), (len(t), 1, 1))
    for j in range(3):
        L = np.tile(np.eye(4), (len(t), 1, 1))
        L[:, :3, :3] = _rot(AXES[j], np.interp(t, keys, ANGLES[j]))
        L[:, :3, 3] = OFFS[j]
        if j == 0:
            L[:, 0, 3] = np.interp(t, keys, ROOT_X)
        W = W @ L
        out[:, j] = W[:, :3, 3]
    return out


def _rot(axis, deg):
    """Rotation matrices (n, 3, 3) about a unit ``axis`` by ``deg`` degrees (Rodrigues)."""
    a = np.radians(np.atleast_1d(deg))
    K = np.array([[0, -axis[2], axis[1]], [axis[2], 0, -axis[0]], [-axis[1], axis[0], 0]])
    return np.eye(3) + np.sin(a)[:, None, None] * K + (1 - np.cos(a))[:, None, None] * (K @ K)


BASIS = {"X": np.array([1.0, 0, 0]), "Y": np.array([0, 1.0, 0]), "Z": np.array([0, 0, 1.0])}


def read_bvh(path):
    """(joints [(name, parent, offset, channels)], frame count, frame time, rows (F, C)) from the text."""
    words = path.read_text().split()
    joints, stack, i = [], [], 0
    while words[i] != "MOTION":
        w = words[i]
        if w in ("ROOT", "JOINT"):
            joints.append([words[i + 1], stack[-1] if stack else -1, None, []])
            i += 2
        elif w == "End":                                  # End Site { OFFSET x y z }
            assert words[i + 1] == "Site" and words[i + 2] == "{" and words[i + 7] == "}"
            i += 8
        elif w == "{":
            stack.append(len(joints) - 1); i += 1
        elif w == "}":
            stack.pop(); i += 1
        elif w == "OFFSET":
            joints[-1][2] = np.array(words[i + 1:i + 4], float); i += 4
        elif w == "CHANNELS":
            n = int(words[i + 1]); joints[-1][3] = words[i + 2:i + 2 + n]; i += 2 + n
        else:
            i += 1
    assert words[i + 1] == "Frames:" and words[i + 3] == "Frame" and words[i + 4] == "Time:"
    F, ft = int(words[i + 2]), float(words[i + 5])
    rows = np.array(words[i + 6:], float)
    C = sum(len(j[3]) for j in joints)
    assert rows.size == F * C, (rows.size, F, C)
    return joints, F, ft, rows.reshape(F, C)


def bvh_world(joints, rows):
    """World positions (n, J, 3) of each row (n, C) of channel values."""
    n = len(rows)
    W = [None] * len(joints)
    out = np.zeros((n, len(joints), 3))
    col = 0
    for j, (name, parent, off, chans) in enumerate(joints):
        t = np.broadcast_to(off, (n, 3)).copy()
        R = np.tile(np.eye(3), (n, 1, 1))
        for c in chans:
            v = rows[:, col]; col += 1
            if c.endswith("position"):
                t[:, "XYZ".index(c[0])] = v
            else:
                R = R @ _rot(BASIS[c[0]], v)
        L = np.tile(np.eye(4), (n, 1, 1))
        L[:, :3, :3], L[:, :3, 3] = R, t
        W[j] = L if parent < 0 else W[parent] @ L
        out[:, j] = W[j][:, :3, 3]
    return out


def _check(path, keys, n_random=40, seed=0, fps=30.0):
    duration = keys[-1]
    joints, F, ft, rows = read_bvh(path)
    assert [j[0] for j in joints] == ["root", "mid", "tip"]
    # the frames cover the clip: the last one is at its end (to the rounding of the written Frame
    # Time: half a unit of its last decimal per frame)
    half = 0.5 * 10.0 ** -len(path.read_text().split("Frame Time:")[1].split()[0].split(".")[1])
    assert (F - 1) * ft == pytest.approx(duration, abs=(F - 1) * half + 1e-12), f"{F} frames of {ft} s end at {(F - 1) * ft} s, not {duration}"
    assert ft == pytest.approx(1 / fps, rel=0.03)         # about the rate asked for
    scale = 2.0                                           # the chain's length
    ours = bvh_world(joints, rows)
    # the last frame is the clip's end, and (a loop) its start
    assert np.abs(ours[-1] - closed_form([duration], keys)[0]).max() <= TOL * scale
    assert np.abs(ours[-1] - ours[0]).max() <= TOL * scale
    # random frames
    rng = np.random.default_rng(seed)
    k = rng.integers(0, F, n_random)
    assert np.abs(ours[k] - closed_form(k * ft, keys)).max() <= TOL * scale
    # random times between frames where no source key falls inside the frame: there every channel
    # is linear in time (one axis per joint), so lerping the BVH's numbers is the clip
    t = rng.uniform(0, duration, 4 * n_random)
    f0 = np.minimum((t / ft).astype(int), F - 2)
    clean = ~((keys[None, :] > f0[:, None] * ft + 1e-9) & (keys[None, :] < (f0[:, None] + 1) * ft - 1e-9)).any(1)
    t, f0 = t[clean], f0[clean]
    assert len(t) >= n_random
    u = (t / ft - f0)[:, None]
    lerped = rows[f0] + (rows[f0 + 1] - rows[f0]) * u
    assert np.abs(bvh_world(joints, lerped) - closed_form(t, keys)).max() <= TOL * scale
    # and looped: a time past the end is the same as its remainder
    assert np.abs(bvh_world(joints, lerped) - closed_form(t + duration, keys)).max() <= TOL * scale
    return F, ft


def test_explicit_key_times_loop_closes(tmp_path):
    a = looping_asset()
    p = tmp_path / "loop.bvh"
    with pytest.warns(UserWarning, match="resampled"):
        write_bvh(a, p)
    F, ft = _check(p, KEYS)
    assert F == 33                                        # 32 frames of 1.05 / 32 s
    b = skelanim.load(p)                                 # skelanim's reader agrees on the end
    assert b.clips[0].duration == pytest.approx(KEYS[-1], abs=1e-6)


def test_export_rate_that_does_not_divide_the_clip(tmp_path):
    """A uniform 30 fps clip of 32 frames (31/30 s) written at 24 fps: 24.8 frames of 1/24 s."""
    keys = np.array([0, 4, 12, 23, 31]) / 30.0               # on its 30 fps grid: the clip is the closed form
    a = looping_asset(keys, times=np.arange(32) / 30.0)
    assert a.clips[0].uniform and a.clips[0].duration == pytest.approx(31 / 30)
    p = tmp_path / "at24.bvh"
    write_bvh(a, p, fps=24)
    F, ft = _check(p, keys, seed=1, fps=24.0)
    assert F == 26                                        # 25 frames of (31/30) / 25 s
    p30 = tmp_path / "at30.bvh"                           # its own rate: unchanged, every frame
    write_bvh(a, p30)
    assert _check(p30, keys, seed=2) == (32, pytest.approx(1 / 30, abs=5e-9))
    assert "Frame Time: 0.03333333\n" in p30.read_text()
