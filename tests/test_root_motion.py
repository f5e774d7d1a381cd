"""Root motion: extraction leaves the clip in place, application integrates it without a snap.

References are closed forms from the synthetic clips' own formulas (a walker moving at v m/s with
a heading that wobbles or turns at a constant rate), and plain 2D rigid compositions in a loop."""
import numpy as np
import pytest

from skelanim import Animator, Crowd, Clip, Skeleton, pose_to_world
from skelanim.math import quat_from_axis_angle, qnormalize
from skelanim.runtime.root_motion import extract_root_motion, find_root
from skelanim.playback import LoopMode

FPS = 30.0


def _skeleton():
    sk, _ = Skeleton.build(["hips", "spine", "leg"], [-1, 0, 0],
                           np.array([[0, 1, 0], [0, 0.3, 0], [0.1, -0.1, 0]], np.float32),
                           np.tile(np.array([0, 0, 0, 1], np.float32), (3, 1)))
    return sk


def _walker(name="walk", v=1.2, turn=0.0, wobble=0.05, period=1.0):
    """Hips at z = v t (+ wobble), heading yaw = turn t + wobble-yaw; exact formulas at the keys."""
    F = int(round(period * FPS)) + 1
    t = np.arange(F) / FPS
    ph = 2 * np.pi * t / period
    T = np.zeros((F, 3, 3))
    T[:, 0] = [0, 1, 0]
    T[:, 1] = [0, 0.3, 0]
    T[:, 2] = [0.1, -0.1, 0]
    yaw = turn * t + 2 * wobble * np.sin(ph)
    # the hips travel along their heading: integral of v e^{i yaw} (c = z + i x), sampled finely
    fine = np.linspace(0, period, 20001)
    yf = turn * fine + 2 * wobble * np.sin(2 * np.pi * fine / period)
    cf = np.concatenate([[0], np.cumsum(v * np.exp(1j * (yf[1:] + yf[:-1]) / 2) * np.diff(fine))])
    c = np.interp(t, fine, cf.real) + 1j * np.interp(t, fine, cf.imag)
    T[:, 0, 2] = c.real
    T[:, 0, 0] = c.imag
    T[:, 0, 1] = 1 + 0.03 * np.cos(2 * ph)
    up = np.array([0, 1.0, 0])
    tilt = quat_from_axis_angle(np.array([1.0, 0, 0]), 0.05 * np.sin(ph))
    R = np.tile(np.array([0, 0, 0, 1.0]), (F, 3, 1))
    from skelanim.math import qmul
    R[:, 0] = qmul(quat_from_axis_angle(up, yaw), tilt)
    R[:, 2] = quat_from_axis_angle(np.array([1.0, 0, 0]), 0.6 * np.sin(ph))
    return Clip(name, FPS, T.astype(np.float32), qnormalize(R).astype(np.float32), np.ones((F, 3, 3), np.float32))


def _planar(yaw, c):
    m = np.eye(3)
    m[:2, :2] = [[np.cos(yaw), -np.sin(yaw)], [np.sin(yaw), np.cos(yaw)]]
    m[:2, 2] = [c.real, c.imag]
    return m


def test_extraction_leaves_the_clip_in_place_and_apply_restores_it():
    sk = _skeleton()
    clip = _walker(turn=0.4)
    assert find_root(sk, clip) == 0
    inplace, rm = extract_root_motion(sk, clip)
    w_in = pose_to_world(sk, inplace.sample(inplace.frame_times(), loop=False))
    assert np.ptp(w_in[:, 0, [0, 2], 3], axis=0).max() < 1e-5          # horizontal position fixed
    np.testing.assert_allclose(w_in[:, 0, 1, 3], clip.translations[:, 0, 1], atol=1e-5)   # the bob stays
    # displacement of one pass = the clip's own end position
    np.testing.assert_allclose(rm.displacement()[[0, 2]], clip.translations[-1, 0, [0, 2]], atol=1e-5)
    # apply from the start reproduces the authored clip, at keys and between them
    anim = Animator(sk, [clip], root_motion="apply")
    keep = Animator(sk, [clip])
    for dt in [0.0] + [0.0123] * 60:
        a, b = anim.update(dt), keep.update(dt)
        np.testing.assert_allclose(a.world, b.world, atol=2e-4)


@pytest.mark.parametrize("turn", [0.0, 0.7])
def test_k_loops_move_k_times_the_clip_displacement(turn):
    sk = _skeleton()
    clip = _walker(turn=turn)
    d = clip.duration
    # the reference: one loop's planar transform from the clip's own root numbers, composed k times
    yaw_end = turn * d
    c_end = clip.translations[-1, 0, 2] + 1j * clip.translations[-1, 0, 0]
    L = _planar(yaw_end, complex(c_end))
    speeds = np.array([1.0, 0.5, -1.0, 2.0])
    crowd = Crowd(sk, [clip], 4, speed=speeds, root_motion="apply")
    dts = [0.07] * 40 + [2.3, 0.01, 1.7]                 # small steps, then large steps over several wraps
    total = sum(dts)
    for dt in dts:
        f = crowd.update(dt)
    for i, s in enumerate(speeds):
        k, rem = divmod(total * s, d)                       # whole loops + the rest (k < 0 backwards)
        ref = np.linalg.matrix_power(L, int(k))
        # the partial loop from the clip itself (extracted track at time rem: compare with keep mode)
        part = _root_planar(sk, clip, rem)
        want = ref @ part
        got = f.root[i]
        np.testing.assert_allclose([got[2, 3], got[0, 3]], want[:2, 2], atol=2e-4, err_msg=f"speed {s}")
        np.testing.assert_allclose(np.arctan2(got[0, 2], got[0, 0]) % (2 * np.pi),
                                   np.arctan2(want[1, 0], want[0, 0]) % (2 * np.pi), atol=1e-4)


def _root_planar(sk, clip, t):
    """Planar heading of the authored root at clip time t, relative to t = 0 (from the clip data)."""
    p = clip.sample([t], loop=False).translations[0, 0]
    p0 = clip.translations[0, 0]
    return _planar(_yaw(clip, t), complex(p[2] - p0[2], p[0] - p0[0]))


def _yaw(clip, t):
    q = clip.sample([t], loop=False).rotations[0, 0].astype(np.float64)
    return 2 * np.arctan2(q[1], q[3]) - 2 * np.arctan2(clip.rotations[0, 0, 1], clip.rotations[0, 0, 3])


def test_no_snap_at_the_loop_and_reverse_returns_home():
    sk = _skeleton()
    clip = _walker()
    dt = 1 / 60
    keep, app = Animator(sk, [clip]), Animator(sk, [clip], root_motion="apply")
    jk, ja, prev_k, prev_a = [], [], None, None
    for _ in range(int(3.2 / dt)):
        hk = keep.update(dt, orient=False).world[0, 0, :3, 3]
        ha = app.update(dt, orient=False).world[0, 0, :3, 3]
        if prev_k is not None:
            jk.append(np.linalg.norm(hk - prev_k))
            ja.append(np.linalg.norm(ha - prev_a))
        prev_k, prev_a = hk, ha
    assert max(jk) > 1.0                                    # keep: the clip snaps back at every loop
    assert max(ja) < 2.5 * 1.2 * dt                         # apply: no step is longer than the gait's
    assert app.stack.root_transform[0, 2, 3] > 3.0 * 1.2 - 0.5
    app.controller.reverse()
    for _ in range(int(3.2 / dt)):
        app.update(dt, orient=False)
    np.testing.assert_allclose(app.stack.root_transform[0, :3, 3], 0, atol=1e-4)


def test_ping_pong_and_once():
    sk = _skeleton()
    clip = _walker(wobble=0.0)
    pp = Animator(sk, [clip], loop="ping_pong", root_motion="apply")
    for _ in range(4):
        pp.update(0.5)
    np.testing.assert_allclose(pp.stack.root_transform[0, :3, 3], 0, atol=1e-5)   # there and back twice
    once = Animator(sk, [clip], loop="once", root_motion="apply")
    for _ in range(5):
        once.update(0.5)
    np.testing.assert_allclose(once.stack.root_transform[0, 2, 3], clip.translations[-1, 0, 2], atol=1e-5)


@pytest.mark.parametrize("frozen", [False, True])
def test_cross_fade_blends_the_deltas(frozen):
    sk = _skeleton()
    v1, v2 = 1.2, 3.0
    walk, run = _walker("walk", v1, wobble=0.0), _walker("run", v2, wobble=0.0, period=2 / 3)
    anim = Animator(sk, [walk, run], root_motion="apply")
    dt, D, K = 0.02, 0.5, 10                   # stop mid-fade
    anim.update(0.3)
    z0 = anim.stack.root_transform[0, 2, 3]
    anim.crossfade_to("run", duration=D, frozen=frozen)
    for _ in range(K):
        anim.update(dt)
    z = anim.stack.root_transform[0, 2, 3] - z0
    # step k moves dt·((1 - f_k)·v_A + f_k·v2) with f_k = k·dt / D; a frozen A holds its pose but
    # not its travel: it goes on at its clip's velocity (it moved nothing, and a walk braked to
    # 0.2 m/s in one frame when a frozen fade to a run began)
    fsum = dt / D * K * (K + 1) / 2
    want = v1 * dt * (K - fsum) + v2 * dt * fsum
    assert z == pytest.approx(want, abs=1e-4)


def test_extract_mode_plays_in_place_and_rejects_bad_axes():
    sk = _skeleton()
    clip = _walker()
    c = Crowd(sk, [clip], 2, root_motion="extract")
    for _ in range(50):
        f = c.update(0.05)
    np.testing.assert_allclose(f.world[:, 0, 2, 3], clip.translations[0, 0, 2], atol=1e-5)
    from skelanim.errors import DataError
    with pytest.raises(DataError, match="horizontal"):
        extract_root_motion(sk, clip, axes="xy")
    with pytest.raises(DataError, match="root-motion mode"):
        Crowd(sk, [clip], 1, root_motion="sideways")


def test_bake_repeat_apply_walks_on_without_a_snap(tmp_path):
    """cmu_12_01 walk, baked with --loop repeat --root-motion apply over 3 cycles: the first cycle
    equals the authored clip, each later time is the earlier one moved by the loop's own
    displacement L (the authored root's heading frame at the end relative to the start), and no
    frame-to-frame step of the root is longer than the gait's."""
    from conftest import asset
    from skelanim import load
    from skelanim.bake import bake
    from skelanim.cli import main
    path = asset("bvh/cmu_12_01_walk.bvh")
    a = load(path)
    c = a.clips[0]
    d = c.duration
    t = np.linspace(0, d * 0.999, 37)
    keep = bake(a, times=np.concatenate([t, [d]]), loop="once")["world"]
    app = bake(a, times=np.concatenate([t, t + d, t + 2 * d]), loop="repeat", root_motion="apply")["world"]
    np.testing.assert_allclose(app[:37], keep[:37], atol=1e-3 * a.skeleton.height())
    # L from the authored root (joint 0, Hips) at the clip's first and last key
    def heading(m):
        yaw = np.arctan2(m[0, 2] - m[2, 0], m[0, 0] + m[2, 2])     # twist about +Y of the rotation
        h = np.eye(4)
        h[[0, 0, 2, 2], [0, 2, 0, 2]] = [np.cos(yaw), np.sin(yaw), -np.sin(yaw), np.cos(yaw)]
        h[0, 3], h[2, 3] = m[0, 3], m[2, 3]
        return h
    L = heading(keep[-1, 0]) @ np.linalg.inv(heading(keep[0, 0]))
    for k in (1, 2):
        np.testing.assert_allclose(app[37 * k:37 * (k + 1)], L @ app[37 * (k - 1):37 * k] if k == 1 else
                                   L @ L @ app[:37], atol=1e-4 * a.skeleton.height())
    out = tmp_path / "w.npz"
    assert main(["bake", str(path), "--loop", "repeat", "--root-motion", "apply", "--duration", str(3 * d),
                 "--fps", "30", "-o", str(out)]) == 0
    p = np.load(out)["world"][:, 0, :3, 3]
    steps = np.linalg.norm(np.diff(p, axis=0), axis=1)
    assert steps.max() < 1.5 * np.median(steps)
    assert np.linalg.norm(p[-1] - p[0]) > 2.5 * np.linalg.norm(L[:3, 3])


def test_render_follows_the_walking_character(builtin):
    """The built-in walk with root motion applied: the followed character stays where it was in the
    frame while it travels 3 m; with the fixed camera it moves across the picture."""
    from conftest import gl_context
    gl_context()
    from skelanim.render.commands import simulate, render_frames
    frames = simulate(builtin, ["walk"], fps=10, durations=[3.0], root_motion="apply")
    assert frames[-1][0].root[0, 2, 3] > 3.0                     # 1.1 m/s for 3 s, forward (+Z)

    def centroid(img):
        im = img.astype(int)
        body = (im[..., 0] - im[..., 2] > 40) & (im[..., 0] > 90)   # the skin's warm colour
        body[:20] = False                                          # the caption band
        ys, xs = np.nonzero(body)
        return np.array([xs.mean(), ys.mean()])
    for follow, moves in ((True, False), (False, True)):
        imgs = render_frames(builtin, [frames[0], frames[-1]], (160, 120), "skin", follow=follow)
        shift = np.linalg.norm(centroid(imgs[1]) - centroid(imgs[0]))
        assert (shift > 8) == moves, (follow, shift)


def test_extraction_axes_and_yaw_are_configurable():
    """Only x (sideways) extracted: the forward travel stays in the pose; yaw off: the heading stays."""
    sk = _skeleton()
    clip = _walker(turn=0.5)
    inplace, rm = extract_root_motion(sk, clip, axes="x", yaw=False)
    assert np.all(rm.yaw == 0)
    np.testing.assert_allclose(rm.offset.real, 0, atol=1e-9)            # no z (forward) in the track
    np.testing.assert_allclose(inplace.translations[:, 0, 2], clip.translations[:, 0, 2], atol=1e-5)
    a = Animator(sk, [clip], root_motion="apply", root_axes="x", root_yaw=False)
    k = Animator(sk, [clip])
    for _ in range(10):
        np.testing.assert_allclose(a.update(0.05).world, k.update(0.05).world, atol=2e-4)


def test_bake_of_the_built_in_walk_applies_its_own_travel(builtin):
    """The built-in clips are authored in place, their travel a root-motion track of their own
    (render and the demo play them so): ``bake builtin --root-motion apply`` stood still (extracting
    found nothing to apply). It now moves at the walk's stance speed, the same as the Animator."""
    from skelanim import Animator
    from skelanim.bake import bake
    from skelanim.builtin import root_motions
    times = np.linspace(0, 3, 31)
    w = bake(builtin, clip="walk", times=times, loop="repeat", root_motion="apply")["world"]
    a = Animator(builtin.skeleton, builtin.clips, clip="walk", root_motion="apply", motions=root_motions(builtin))
    z = [a.update(0.0 if k == 0 else 0.1).root[0][2, 3] for k in range(31)]
    np.testing.assert_allclose(w[:, 0, 2, 3] - w[0, 0, 2, 3], np.array(z) - z[0], atol=1e-4)
    assert w[-1, 0, 2, 3] - w[0, 0, 2, 3] > 3.0                          # 1.125 m/s for 3 s
