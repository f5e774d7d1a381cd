"""Runtime fidelity: explicit (non-uniform, stepped) key times and morph targets, against references
written here from the definitions (last key at or before t, right-continuous at a step; lerp / slerp
between keys; p + Σ w·Δp before skinning)."""
import numpy as np
import pytest

from skelanim.clip import Clip, ClipBank
from skelanim.math import qnormalize


def ref_slerp(a, b, t):
    """Textbook slerp (trigonometric), shortest arc, float64."""
    a, b = np.asarray(a, np.float64), np.asarray(b, np.float64)
    d = np.sum(a * b, -1, keepdims=True)
    b = np.where(d < 0, -b, b)
    d = np.abs(d)
    th = np.arccos(np.clip(d, -1, 1))
    s = np.sin(th)
    small = s < 1e-6
    wa = np.where(small, 1 - t, np.sin((1 - t) * th) / np.where(small, 1, s))
    wb = np.where(small, t, np.sin(t * th) / np.where(small, 1, s))
    q = wa * a + wb * b
    return q / np.linalg.norm(q, axis=-1, keepdims=True)


def ref_key(times, t, loop):
    """(i0, i1, alpha) by the definition, one time at a time (a reference: loops are fine here)."""
    d = times[-1]
    if loop:
        t = t % d if d > 0 else 0.0
    else:
        t = min(max(t, 0.0), d)
    F = len(times)
    i = max(i for i in range(F) if times[i] <= t)          # last key at or before t
    if i == F - 1:
        return F - 1, F - 1, 0.0
    return i, i + 1, (t - times[i]) / (times[i + 1] - times[i])


def ref_sample(clip, t, loop):
    i0, i1, a = ref_key(clip.times if clip.times is not None else clip.frame_times(), t, loop)
    T = clip.translations.astype(np.float64)
    S = clip.scales.astype(np.float64)
    R = clip.rotations.astype(np.float64)
    return (T[i0] + (T[i1] - T[i0]) * a, ref_slerp(R[i0], R[i1], a), S[i0] + (S[i1] - S[i0]) * a)


def stepped_clip(F=23, J=5, seed=0, W=0, name="nu"):
    """A clip with irregular key times, two steps (duplicate times) inside and one at the end."""
    rng = np.random.default_rng(seed)
    gaps = rng.uniform(0.01, 0.3, F - 1)
    if F > 12:
        gaps[[3, 11, F - 2]] = 0.0                # steps: keys 3/4, 11/12 and the last two share a time
    times = np.concatenate([[0.0], np.cumsum(gaps)])
    T = rng.normal(0, 1, (F, J, 3))
    R = qnormalize(rng.normal(0, 1, (F, J, 4)))
    S = rng.uniform(0.5, 1.5, (F, J, 3))
    w = rng.uniform(0, 1, (F, W)) if W else None
    return Clip(name, 24.0, T, R, S, times=times, morph_weights=w)


def probe_times(clip, n=300, seed=1):
    """Random times (beyond both ends too), every key, every midpoint, and the clip ends."""
    k = clip.frame_times()
    rng = np.random.default_rng(seed)
    return np.concatenate([rng.uniform(-0.5, 2.5 * clip.duration, n), k, (k[1:] + k[:-1]) / 2,
                           [0.0, clip.duration, -clip.duration, 2 * clip.duration]])


@pytest.mark.parametrize("loop", [True, False])
def test_key_search_matches_the_definition(loop):
    c = stepped_clip()
    u = Clip("u", 30.0, c.translations[:9], c.rotations[:9], c.scales[:9])
    bank = ClipBank([u, c, stepped_clip(F=2, seed=3, name="two")])
    for ci, clip in enumerate(bank.clips):
        t = probe_times(clip)
        f0, f1, a = bank.frame_coords(np.full(len(t), ci), t, loop)
        base = bank.offsets[ci]
        kt = clip.frame_times()
        for x, g0, g1, ga in zip(t, f0, f1, a):
            r0, r1, ra = ref_key(kt, x, loop)
            v0 = clip.translations[r0] + (clip.translations[r1] - clip.translations[r0]) * ra
            w0 = clip.translations[g0 - base] + (clip.translations[g1 - base] - clip.translations[g0 - base]) * ga
            assert np.allclose(v0, w0, atol=1e-5), (clip.name, x)


def test_step_is_right_continuous_and_ends():
    c = stepped_clip()
    k = c.times
    T = c.sample(np.array([k[3], k[4], k[3] - 1e-9, k[-1]]), loop=False).translations
    assert np.allclose(T[0], c.translations[4]) and np.allclose(T[1], c.translations[4])   # later key at the step
    left = c.translations[2] + (c.translations[3] - c.translations[2]) * ((k[3] - 1e-9 - k[2]) / (k[3] - k[2]))
    assert np.allclose(T[2], left, atol=1e-5)                                             # just before: from key 3
    assert np.allclose(T[3], c.translations[-1])                                          # clamp: the last key
    L = c.sample(np.array([k[-1], 0.0]), loop=True).translations
    assert np.allclose(L[0], c.translations[0]) and np.allclose(L[1], c.translations[0])  # loop: wraps to key 0


@pytest.mark.parametrize("loop", [True, False])
def test_sampling_non_uniform_matches_reference(loop):
    c = stepped_clip(J=7)
    t = probe_times(c)
    p = c.sample(t, loop=loop)
    ref = [ref_sample(c, x, loop) for x in t]
    for k, got in enumerate(p):
        want = np.stack([r[k] for r in ref])
        if k == 1:
            got = got * np.sign(np.sum(got * want, -1, keepdims=True))
        assert np.abs(got - want).max() < 2e-5


def test_numba_key_search_equals_numpy_twin():
    bank = ClipBank([stepped_clip(seed=s, name=f"c{s}") for s in range(3)]
                    + [Clip("u", 30.0, *(np.ones((4, 5, d)) for d in (3, 4, 3)))])
    rng = np.random.default_rng(5)
    ids = rng.integers(0, 4, 2000)
    from skelanim.clip import wrap_time
    t = rng.uniform(-1, 10, 2000)
    for loop in (True, False):
        got = bank.frame_coords(ids, t, loop)
        want = bank._frame_coords_numpy(ids, wrap_time(t, bank.durations[ids], loop))
        for g, w in zip(got, want):
            assert np.array_equal(g, w)


# -- morph targets -------------------------------------------------------------------------------

def _submesh(mesh, skin, lo, hi, name, group, M, seed, normals=True):
    from skelanim.asset import Mesh, Skin
    tri = mesh.triangles[(mesh.triangles >= lo).all(1) & (mesh.triangles < hi).all(1)] - lo
    V = hi - lo
    rng = np.random.default_rng(seed)
    d = rng.normal(0, 0.02, (M, V, 3)) if M else None
    dn = rng.normal(0, 0.3, (M, V, 3)) if (M and normals) else None
    m = Mesh(name, mesh.positions[lo:hi], tri, mesh.normals[lo:hi], group=group, morph_targets=d, morph_normals=dn,
             morph_defaults=rng.uniform(0, 0.5, M) if M else None)
    return m, Skin(name, skin.joints[lo:hi], skin.weights[lo:hi])


@pytest.fixture(scope="module")
def morph_asset():
    """The built-in character split into three meshes with 2, 3 and 1 morph targets (W = 6); the
    first two form the baked group. Clips: 'walk' retimed non-uniformly (with steps) and animating
    the weights, 'run' uniform with weights, 'idle' without (the defaults hold)."""
    from skelanim.asset import Asset
    from skelanim.builtin import character
    b = character()
    mesh, skin = b.meshes[0], b.skins[0]
    parts = [_submesh(mesh, skin, 0, 3000, "a", "body", 2, 1), _submesh(mesh, skin, 3000, 6000, "b", "body", 3, 2, False),
             _submesh(mesh, skin, 6000, 8404, "c", "", 1, 3)]
    walk, run, idle = b.clip("walk"), b.clip("run"), b.clip("idle")
    rng = np.random.default_rng(9)
    F = walk.num_frames
    gaps = rng.uniform(0.01, 0.08, F - 1)
    gaps[[4, 17, F - 2]] = 0.0
    walk_nu = Clip("walk", walk.fps, walk.translations, walk.rotations, walk.scales,
                   times=np.concatenate([[0.0], np.cumsum(gaps)]), morph_weights=rng.uniform(-0.2, 1.2, (F, 6)))
    run_w = Clip("run", run.fps, run.translations, run.rotations, run.scales,
                 morph_weights=rng.uniform(0, 1, (run.num_frames, 6)))
    return Asset(b.skeleton, [walk_nu, run_w, idle], [m for m, _ in parts], [s for _, s in parts], source="morph-test")


def ref_weights(asset, clip, t, loop=False):
    """Weights by the definition: lerp of the clip's weight keys at the key pair around t."""
    if clip.morph_weights is None:
        return asset.morph_defaults().astype(np.float64)
    i0, i1, a = ref_key(clip.times if clip.times is not None else clip.frame_times(), t, loop)
    W = clip.morph_weights.astype(np.float64)
    return W[i0] + (W[i1] - W[i0]) * a


def ref_morph_lbs(asset, mats, weights, first_only=True):
    """Morph then skin, per mesh, written from the formulas (p + Σ w·Δ, then Σ wᵢ Mᵢ p)."""
    pairs = asset.skinned_meshes()
    if first_only:
        pairs = [(m, s) for m, s in pairs if m.group == pairs[0][0].group]
    slices = asset.morph_slices()
    out = []
    for m, s in pairs:
        sl = slices[[x is m for x in asset.meshes].index(True)]
        p = m.positions.astype(np.float64)
        if m.num_morphs:
            p = p + np.einsum("m,mvc->vc", weights[sl], m.morph_targets.astype(np.float64))
        M = np.einsum("vk,vkrc->vrc", s.weights.astype(np.float64), mats[s.joints.astype(int)].astype(np.float64))
        out.append(np.einsum("vrc,vc->vr", M[:, :3, :3], p) + M[:, :3, 3])
    return np.concatenate(out)


def test_morph_weights_sample_at_keys_and_between(morph_asset):
    a = morph_asset
    bank = ClipBank(a.clips, morph_defaults=a.morph_defaults())
    for ci, c in enumerate(a.clips):
        t = probe_times(c, n=100)
        got = bank.sample_morph_weights(np.full(len(t), ci), t, loop=False)
        want = np.stack([ref_weights(a, c, x) for x in t])
        assert np.abs(got - want).max() < 1e-5, c.name


@pytest.mark.parametrize("backend", ["auto", "numpy"])
def test_morph_then_lbs_matches_reference(morph_asset, backend):
    from skelanim.runtime import pose_to_world, skinning_matrices, skin_lbs
    from skelanim.runtime.morph import apply_morphs, asset_layout, clip_weights
    a = morph_asset
    c = a.clip("walk")
    t = np.array([0.013, c.times[4], c.duration * 0.61, c.duration])
    mats = skinning_matrices(a.skeleton, pose_to_world(a.skeleton, c.sample(t, loop=False)))
    w = clip_weights(c, t, False, a.morph_defaults())
    mesh, skin = a.merged_skin()
    lay = asset_layout(a)
    pos, nrm = apply_morphs(mesh.positions, mesh.normals, lay, w, backend=backend)
    got, gn = skin_lbs(mats, pos, skin.joints, skin.weights, nrm, backend=backend)
    diag = mesh.bbox_diagonal()
    for n in range(len(t)):
        want = ref_morph_lbs(a, mats[n], ref_weights(a, c, t[n]))
        assert np.abs(got[n] - want).max() < 1e-5 * diag
    # normals: n + Σ w·Δn on mesh "a" (which has normal deltas), "b" keeps its normals
    ma = a.meshes[0]
    na = ma.normals + np.einsum("m,mvc->vc", w[1, :2], ma.morph_normals)
    np.testing.assert_allclose(nrm[1, :3000], na, atol=1e-5)
    np.testing.assert_allclose(nrm[1, 3000:6000], a.meshes[1].normals, atol=1e-6)


def test_bake_applies_morphs_and_keeps_the_contract(morph_asset, tmp_path):
    import subprocess, sys
    from pathlib import Path
    from skelanim.bake import bake
    from skelanim.runtime import skinning_matrices
    a = morph_asset
    for name in ("walk", "idle"):
        c = a.clip(name)
        t = probe_times(c, n=5)[:12]
        t = t[(t >= 0) & (t <= c.duration)]
        for method in ("lbs", "dqs"):
            d = bake(a, clip=name, times=t, skinning=method)
            assert d["morph_weights"].shape == (len(t), 6) and d["morph_weights"].dtype == np.float64
            mats = skinning_matrices(a.skeleton, d["world"].astype(np.float32))
            diag = a.merged_skin()[0].bbox_diagonal()
            for n in range(len(t)):
                w = ref_weights(a, c, t[n])
                assert np.abs(d["morph_weights"][n] - w).max() < 1e-5
                if method == "lbs":
                    assert np.abs(d["skinned"][n] - ref_morph_lbs(a, mats[n], w)).max() < 1e-5 * diag
            if method == "dqs":        # morphing moved the DQS mesh: differs from the unmorphed DQS skin
                from skelanim.runtime import skin_dqs
                mesh, skin = a.merged_skin()
                plain = skin_dqs(mats, mesh.positions, skin.joints, skin.weights)
                assert np.abs(d["skinned"] - plain).max() > 1e-3 * diag
    out = tmp_path / "m.npz"
    np.savez(out, **bake(a, clip="walk"))
    from conftest import ASSETS
    tool = ASSETS.parent / "tools" / "check-bake"
    if not tool.exists():
        pytest.skip("check-bake not found")
    r = subprocess.run([sys.executable, str(tool), str(out)], capture_output=True, text=True)
    assert r.returncode == 0, r.stdout + r.stderr


@pytest.mark.parametrize("frozen", [True, False])
def test_morph_weights_cross_fade_like_joints(morph_asset, frozen):
    from skelanim import Crowd
    from skelanim.playback import Animator
    a = morph_asset
    anim = Animator(a.skeleton, a.clips, clip="walk", morph_defaults=a.morph_defaults())
    crowd = Crowd(a.skeleton, a.clips, 3, clip=[0, 1, 2], morph_defaults=a.morph_defaults())
    anim.update(0.21)
    crowd.update(0.21)
    ta = anim.controller.time
    anim.crossfade_to("idle", duration=0.5, frozen=frozen)
    crowd.crossfade_to([0, 1], clip=[2, 0], duration=0.5, frozen=frozen)
    for k in range(3):
        fr = anim.update(0.1)
        fc = crowd.update(0.1)
    f = anim.fade.factor
    wa = ref_weights(a, a.clip("walk"), ta if frozen else ta + 0.3, loop=True)
    wb = ref_weights(a, a.clip("idle"), anim.controller.time)
    assert 0 < f < 1
    np.testing.assert_allclose(fr.morph_weights[0], wa + (wb - wa) * f, atol=1e-5)
    # the crowd: character 0 walk -> idle, 1 run -> walk, 2 idle alone
    np.testing.assert_allclose(fc.morph_weights[0], fr.morph_weights[0], atol=1e-5)
    wa1 = ref_weights(a, a.clip("run"), 0.21 if frozen else 0.51, loop=True)
    wb1 = ref_weights(a, a.clip("walk"), 0.3, loop=True)
    np.testing.assert_allclose(fc.morph_weights[1], wa1 + (wb1 - wa1) * f, atol=1e-5)
    np.testing.assert_allclose(fc.morph_weights[2], a.morph_defaults(), atol=1e-6)


# -- compression of non-uniform clips ------------------------------------------------------------

@pytest.fixture(scope="module")
def compressed_walk(morph_asset):
    from skelanim.compress import CompressionSettings, compress_clip
    a = morph_asset
    c = a.clip("walk")
    out = {}
    for label, st in (("budget", CompressionSettings(unit_cm=100.0, max_error_cm=0.05, refine=0)),
                      ("t0.5", CompressionSettings(unit_cm=100.0, threshold_deg=0.5, budget_includes_keys=False,
                                                   refine=0))):
        out[label] = compress_clip(a.skeleton, c, st)
    return a, c, out


def _shell_error_at(skeleton, raw, lossy, t):
    from skelanim.compress.error import object_space_error
    return object_space_error(skeleton, raw.sample(t, loop=False), lossy.sample(t, loop=False), unit_cm=100.0)


def test_compressed_non_uniform_clip_keeps_times_steps_and_weights(compressed_walk):
    from skelanim.package.assets import clip_to_chunk
    from skelanim.compress.clip import CompressedClip
    a, c, out = compressed_walk
    steps = np.nonzero(c.times[1:] == c.times[:-1])[0]
    for label, (cc, rep) in out.items():
        assert cc.times is not None and np.array_equal(cc.times, c.times) and cc.duration == c.duration
        np.testing.assert_array_equal(cc.morph_weights, c.morph_weights)       # stored raw
        for i in steps:                                                         # both keys of a step kept
            assert i in cc.keys and i + 1 in cc.keys
        # the package round trip is bit-exact
        typ, name, payload = clip_to_chunk(cc)
        back = CompressedClip.from_payload(name, payload)
        t = probe_times(c, n=50)
        for x, y in zip(back.sample(t), cc.sample(t)):
            np.testing.assert_array_equal(x, y)
        np.testing.assert_array_equal(back.times, c.times)
        np.testing.assert_allclose(back.sample_morph_weights(t, loop=False), c.sample_morph_weights(t, loop=False),
                                   atol=1e-6)
        # steps stay steps: the jump at each step time matches the faithful clip's
        for i in steps[:-1]:
            tt = np.array([c.times[i] - 1e-7, c.times[i]])
            jr = np.diff(c.sample(tt, loop=False).translations, axis=0)
            jc = np.diff(cc.sample(tt, loop=False).translations, axis=0)
            assert np.abs(jr).max() > 1e-3 and np.abs(jr - jc).max() < 1e-3
        # the clip end is right-continuous like the dense clip (the last step's later key)
        e = [cc.sample([c.duration], loop=False).translations, c.sample([c.duration], loop=False).translations]
        assert np.abs(e[0] - e[1]).max() < 1e-3


def test_compressed_non_uniform_error_at_keys_and_between(compressed_walk):
    a, c, out = compressed_walk
    cc, rep = out["budget"]
    k = c.frame_times()
    at_keys = _shell_error_at(a.skeleton, c, cc, k).max()
    mids = (k[1:] + k[:-1]) / 2
    between = _shell_error_at(a.skeleton, c, cc, np.concatenate([mids, np.random.default_rng(3).uniform(0, c.duration, 100)]))
    assert at_keys <= 0.05 + 1e-9 and abs(rep["max_cm"] - at_keys) < 1e-6
    assert between.max() <= 0.05                      # measured: between keys too, for this clip
    assert rep["max_cm_between_keys"] <= 0.05
    # the dense clip the compressed one decodes to keeps every key time, step and weight
    d = cc.to_dense()
    np.testing.assert_array_equal(d.times, c.times)
    assert _shell_error_at(a.skeleton, c, d, k).max() <= 0.05 + 1e-6


def test_animator_plays_compressed_non_uniform_clip_like_dense(compressed_walk):
    from skelanim.playback import Animator
    a, c, out = compressed_walk
    cc = out["t0.5"][0]
    ad = Animator(a.skeleton, [c], morph_defaults=a.morph_defaults())
    ac = Animator(a.skeleton, [cc], morph_defaults=a.morph_defaults())
    for _ in range(12):
        fd, fc = ad.update(0.037), ac.update(0.037)
        np.testing.assert_allclose(fd.morph_weights, fc.morph_weights, atol=1e-6)
        want = cc.sample([ad.controller.time], loop=False)
        np.testing.assert_allclose(fc.pose.translations, want.translations, atol=1e-6)


def test_dropped_keyframes_on_non_uniform_keys_keep_steps_and_use_times(builtin):
    """A smooth motion keyed at irregular times, with two steps: Xiao's selection drops in-between
    keys (interpolating at their times, so a straight-line segment drops whatever its spacing) and
    keeps both keys of each step."""
    from skelanim.compress.codec import xiao_keys, keyed_clip
    sk = builtin.skeleton
    rng = np.random.default_rng(4)
    F, J = 60, sk.num_joints
    t = np.concatenate([[0.0], np.cumsum(rng.uniform(0.005, 0.05, F - 1))])
    t[20], t[41] = t[19], t[40]                        # steps at keys 19/20 and 40/41
    t[21:] = np.maximum.accumulate(t[21:])
    # linear in time, two jumps: a large one and one too small (0.29°) for the 0.5° threshold to see
    ang = 0.8 * t / t[-1] + (t >= t[20]) * 0.3 - (t >= t[41]) * 0.005
    ang[19], ang[40] = 0.8 * t[19] / t[-1], 0.8 * t[40] / t[-1] + 0.3
    R = np.broadcast_to(sk.rest_rotations, (F, J, 4)).copy()
    R[:, 1] = np.stack([np.zeros(F), np.zeros(F), np.sin(ang / 2), np.cos(ang / 2)], -1)
    T = np.broadcast_to(sk.rest_translations, (F, J, 3))
    c = Clip("steps", 30.0, T, R, np.ones((F, J, 3)), times=t)
    keys = xiao_keys(sk, c, 0.5)
    assert {19, 20, 40, 41} <= set(keys.tolist())
    assert len(keys) <= 8                              # the linear stretches are dropped
    d = keyed_clip(c, keys)
    np.testing.assert_array_equal(d.times, c.times)
    x = probe_times(c, n=100)
    assert np.abs(d.sample(x, loop=False).rotations - c.sample(x, loop=False).rotations).max() < 1e-4
    for i in (19, 40):                                 # the jumps are exact
        np.testing.assert_allclose(d.sample([t[i] - 1e-9, t[i]], loop=False).rotations,
                                   c.sample([t[i] - 1e-9, t[i]], loop=False).rotations, atol=1e-6)


# -- package -------------------------------------------------------------------------------------

def test_package_round_trip_is_bit_exact_with_key_times_and_morphs(morph_asset, compressed_walk, tmp_path):
    import struct
    from skelanim.asset import Asset
    from skelanim.errors import FormatError
    from skelanim.package import Package, VERSION
    from skelanim.package.assets import save_package, load_package
    a = morph_asset
    cc = compressed_walk[2]["t0.5"][0]
    cc.name = "walk_z"
    src = Asset(a.skeleton, a.clips + [cc], a.meshes, a.skins, source="morph-test")
    p, p2 = tmp_path / "m.spu", tmp_path / "m2.spu"
    save_package(src, p)
    with Package.open(p) as pkg:
        assert pkg.version == VERSION == 2
    b = load_package(p)
    for x, y in zip(src.clips[:3], b.clips[:3]):
        for k in ("translations", "rotations", "scales", "times", "morph_weights"):
            u, v = getattr(x, k), getattr(y, k)
            assert (u is None and v is None) or (u.dtype == v.dtype and np.array_equal(u, v)), (x.name, k)
    np.testing.assert_array_equal(b.clips[3].times, cc.times)
    np.testing.assert_array_equal(b.clips[3].morph_weights, cc.morph_weights)
    t = probe_times(cc, n=30)
    for u, v in zip(b.clips[3].sample(t), cc.sample(t)):
        np.testing.assert_array_equal(u, v)
    for m, n in zip(src.meshes, b.meshes):
        for k in ("positions", "morph_targets", "morph_normals", "morph_defaults"):
            u, v = getattr(m, k), getattr(n, k)
            assert (u is None and v is None) or np.array_equal(u, v), (m.name, k)
        assert m.morph_names == n.morph_names
    save_package(b, p2)
    assert p.read_bytes() == p2.read_bytes()
    # a version 1 package (written before key times and morphs: none of their arrays) still loads
    from skelanim.builtin import character
    old = tmp_path / "old.spu"
    save_package(character(), old)
    raw = bytearray(old.read_bytes())
    struct.pack_into("<I", raw, 8, 1)
    old.write_bytes(bytes(raw))
    o = load_package(old)
    assert all(c.uniform and c.morph_weights is None for c in o.clips) and o.num_morphs == 0
    np.testing.assert_array_equal(o.clip("walk").rotations, character().clip("walk").rotations)
    struct.pack_into("<I", raw, 8, 3)
    old.write_bytes(bytes(raw))
    with pytest.raises(FormatError, match="re-convert"):
        load_package(old)


def test_layer_stack_blends_morph_weights_like_joints(morph_asset):
    """A user override layer at weight 0.05 over nothing (rest fill to the 0.1 threshold) and an
    additive layer: the weights follow blend_layers' rules, written out here."""
    from skelanim import Crowd
    a = morph_asset
    d = a.morph_defaults().astype(np.float64)
    crowd = Crowd(a.skeleton, a.clips, 2, clip=[0, 1], morph_defaults=d)
    crowd.add_layer("run", which=[0], weight=0.5, time=0.1)
    crowd.add_layer("walk", which=[1], weight=0.7, mode="additive", time=0.2)
    crowd.set_weight(0, 0.05, which=[0])                    # the base layer of character 0
    f = crowd.evaluate()
    w0 = ref_weights(a, a.clip("walk"), 0.0)
    w1 = ref_weights(a, a.clip("run"), 0.1)
    want0 = (0.05 * w0 + 0.5 * w1) / 0.55                   # total over the threshold: weighted mean
    np.testing.assert_allclose(f.morph_weights[0], want0, atol=1e-5)
    want1 = ref_weights(a, a.clip("run"), 0.0) + 0.7 * (ref_weights(a, a.clip("walk"), 0.2) - d)
    np.testing.assert_allclose(f.morph_weights[1], want1, atol=1e-5)
    crowd.set_weight(1, 0.02, which=[0])                    # 0.05 + 0.02 < 0.1: the defaults fill in
    f = crowd.evaluate()
    want0 = (0.05 * w0 + 0.02 * w1 + 0.03 * d) / 0.1
    np.testing.assert_allclose(f.morph_weights[0], want0, atol=1e-5)


@pytest.mark.parametrize("loop", [True, False])
def test_dense_and_compressed_agree_at_steps_and_clip_ends(compressed_walk, loop):
    """Right-continuous at every step and the same clip ends (wrap to key 0 / clamp to the last key)."""
    a, c, out = compressed_walk
    cc = out["budget"][0]
    k = c.times
    steps = np.nonzero(k[1:] == k[:-1])[0] + 1
    t = np.concatenate([k[steps], k[steps] - 1e-6, [0.0, c.duration, -1e-6, c.duration + 1e-6, 3 * c.duration]])
    d, z = c.sample(t, loop=loop), cc.sample(t, loop=loop)
    assert np.abs(d.translations - z.translations).max() < 1e-3
    # and both are the definition's values: the later key at a step
    for x, got in zip(t, d.translations):
        np.testing.assert_allclose(got, ref_sample(c, x, loop)[0], atol=1e-5)


def test_render_shows_morphs(morph_asset, tmp_path):
    """`render` goes through Animator -> Frame.morph_weights -> the renderer's vertex shader: the
    same pose with the clip's weights and with every target's weight at 0 draws different pixels."""
    from conftest import gl_context
    gl_context()
    from skelanim.render.commands import simulate, render_frames
    a = morph_asset
    frames = simulate(a, ["walk"], durations=[0.2], fps=10)
    assert frames[0][0].morph_weights is not None and frames[0][0].morph_weights.shape == (1, 6)
    f0, cap = frames[1]
    img = render_frames(a, [(f0, cap)], (160, 120), "skin")[0]
    from dataclasses import replace
    flat = replace(f0, morph_weights=np.zeros_like(f0.morph_weights))
    img0 = render_frames(a, [(flat, cap)], (160, 120), "skin")[0]
    assert np.abs(img.astype(int) - img0.astype(int)).sum(-1).astype(bool).mean() > 0.002


def test_info_reports_key_times_and_morphs(morph_asset, tmp_path, capsys):
    import json
    from skelanim.cli import main
    from skelanim.package.assets import save_package
    p = tmp_path / "m.spu"
    save_package(morph_asset, p)
    assert main(["info", str(p), "--json"]) == 0
    d = json.loads(capsys.readouterr().out)
    walk = next(c for c in d["clips"] if c["name"] == "walk")
    assert walk["key_times"] == "explicit" and walk["steps"] == 3 and walk["morph_weights"] == 6
    assert [m["morph_targets"] for m in d["meshes"]] == [2, 3, 1]
    assert main(["info", str(p)]) == 0
    assert "keys at the source's own times (dense, 3 steps), 6 morph weights" in capsys.readouterr().out


def test_morph_weights_ignore_what_an_off_layer_holds():
    # an off layer's buffer (rows -1) or a layer of another mode may hold anything, NaN included:
    # it must not reach the characters that do not use it (0 * NaN is NaN)
    from skelanim.runtime.blending import OVERRIDE, ADDITIVE
    from skelanim.runtime.morph import blend_morph_weights
    layers = np.full((2, 3, 2), np.nan, np.float32)
    layers[0, 1] = [0.2, 0.4]
    rows = np.array([[1, -1], [-1, -1], [1, 2]])
    modes = np.array([[OVERRIDE, ADDITIVE]] * 3)
    layers[1, 2] = [0.5, 0.5]
    with np.errstate(invalid="raise"):
        out = blend_morph_weights(layers, rows, np.ones((3, 2), np.float32), modes, [0.1, 0.0])
    np.testing.assert_allclose(out, [[0.2, 0.4], [0.1, 0.0], [0.2 + 0.4, 0.4 + 0.5]], atol=1e-6)
