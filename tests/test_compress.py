import json

import numpy as np
import pytest
from hypothesis import given, settings as hsettings, strategies as st

from conftest import asset
from skelanim import Clip
from skelanim.cli import main
from skelanim.compress import CompressionSettings, compress_clip, measure_error
from skelanim.compress.bits import write_bits, read_bits, pack_bits, unpack_bits
from skelanim.compress.codec import xiao_keys
from skelanim.errors import CompressionError, SkelanimError
from skelanim.io import load
from skelanim.math import qnormalize, quat_from_axis_angle
from skelanim.package.assets import load_package, save_package


@given(st.lists(st.tuples(st.integers(0, 24), st.integers(0, 2 ** 24 - 1)), max_size=300))
def test_variable_bit_stream_roundtrip(pairs):
    w = np.array([p[0] for p in pairs], np.int64)
    v = np.array([p[1] for p in pairs], np.int64) & ((1 << w) - 1)
    stream = write_bits(v, w)
    assert np.array_equal(read_bits(stream, w), v)
    assert np.array_equal(unpack_bits(pack_bits(v & 3, 2), 2, len(v)), v & 3)
    # the layout docs/compression.md states, bit by bit (plain Python reference)
    bits = [(int(x) >> k) & 1 for x, n in zip(v, w) for k in range(int(n))]
    ref = bytes(sum(b << i for i, b in enumerate(bits[o:o + 8])) for o in range(0, len(bits), 8))
    assert stream.tobytes() == ref


def test_bit_stream_rejects_bad_input():
    with pytest.raises(CompressionError, match="truncated"):
        read_bits(np.zeros(1, np.uint8), np.full(3, 8))
    with pytest.raises(CompressionError, match="0..24"):
        read_bits(np.zeros(8, np.uint8), np.array([25]))


def _reference_worlds(skeleton, raw, lossy):
    from skelanim.math import trs_to_mat
    t = raw.frame_times()
    Lr = trs_to_mat(*[np.asarray(x, np.float64) for x in raw.sample(t, loop=False)])
    Ll = trs_to_mat(*[np.asarray(x, np.float64) for x in lossy.sample(t, loop=False)])
    Wr, Wl = np.empty_like(Lr), np.empty_like(Ll)
    for j, p in enumerate(skeleton.parents):
        Wr[:, j] = Lr[:, j] if p < 0 else Wr[:, p] @ Lr[:, j]
        Wl[:, j] = Ll[:, j] if p < 0 else Wl[:, p] @ Ll[:, j]
    return Wr, Wl


def reference_error(skeleton, raw, lossy, unit_cm, shell_cm=3.0):
    """Independent per-joint loop (test only): virtual vertices at shell_cm on each local axis (ACL)."""
    Wr, Wl = _reference_worlds(skeleton, raw, lossy)
    worst = 0.0
    for ax in range(3):
        v = np.zeros(4); v[ax] = shell_cm / unit_cm; v[3] = 1
        worst = max(worst, float(np.linalg.norm((Wr @ v - Wl @ v)[..., :3], axis=-1).max()))
    return worst * unit_cm


def reference_ball_bound(skeleton, raw, lossy, unit_cm, shell_cm=3.0):
    """|Δt| + ‖ΔA‖₂·r with NumPy's SVD (test only), and the largest error at the joint origins and at
    random points inside the shell ball (which the bound must cover)."""
    Wr, Wl = _reference_worlds(skeleton, raw, lossy)
    D = Wr - Wl
    r = shell_cm / unit_cm
    bound = np.linalg.norm(D[..., :3, 3], axis=-1) + np.linalg.svd(D[..., :3, :3], compute_uv=False)[..., 0] * r
    origin = np.linalg.norm(D[..., :3, 3], axis=-1)
    rng = np.random.default_rng(5)
    p = rng.normal(size=(64, 3))
    p *= (rng.random((64, 1)) ** (1 / 3)) * r / np.linalg.norm(p, axis=1, keepdims=True)   # uniform in the ball
    pts = np.einsum("fjab,kb->fjka", D[..., :3, :3], p) + D[..., None, :3, 3]
    inside = np.linalg.norm(pts, axis=-1).max(-1)
    return bound.max() * unit_cm, origin * unit_cm, inside * unit_cm, bound * unit_cm


def test_threshold_zero_keeps_every_frame_and_larger_drops(builtin):
    c = builtin.clip("walk")
    assert len(xiao_keys(builtin.skeleton, c, 0.0)) == c.num_frames
    k = xiao_keys(builtin.skeleton, c, 3.0)
    assert k[0] == 0 and k[-1] == c.num_frames - 1 and len(k) < c.num_frames
    assert len(xiao_keys(builtin.skeleton, c, 10.0)) <= len(k)


@pytest.mark.parametrize("packing", ["drop_w", "smallest_three", "segment_largest"])
@pytest.mark.parametrize("budget", [0.01, 0.1])
def test_budget_is_met_and_measured_independently(builtin, packing, budget):
    for c in builtin.clips:
        cc, rep = compress_clip(builtin.skeleton, c, CompressionSettings(max_error_cm=budget, unit_cm=100.0,
                                                                         quat_packing=packing, refine=1))
        assert rep["max_cm"] <= budget
        # the reported bound is the independent SVD bound; ACL's figure is reported beside it
        bound, origin, inside, per = reference_ball_bound(builtin.skeleton, c, cc, 100.0)
        assert bound == pytest.approx(rep["max_cm"], rel=1e-3, abs=1e-6)
        assert reference_error(builtin.skeleton, c, cc, 100.0) == pytest.approx(rep["acl_max_cm"], rel=1e-3, abs=1e-6)
        assert rep["acl_max_cm"] <= rep["max_cm"]
        # a guarantee: the joint origin and every point inside the shell ball are within the bound
        assert (origin <= per * (1 + 1e-9)).all() and (inside <= per * (1 + 1e-9)).all()
        assert inside.max() <= budget and origin.max() <= budget
        assert rep["ratio"] > 2
        assert rep["bytes"] == cc.nbytes()


def test_looser_budget_is_smaller(builtin):
    c = builtin.clip("idle")
    reps = [compress_clip(builtin.skeleton, c, CompressionSettings(max_error_cm=b, unit_cm=100.0))[1]
            for b in (0.001, 0.01, 0.1, 1.0)]
    sizes = [r["bytes"] for r in reps]
    assert sizes == sorted(sizes, reverse=True) and sizes[0] > 1.5 * sizes[-1]
    assert reps[0]["mean_bits"] > reps[-1]["mean_bits"] + 4     # about 3.3 bits per decade of budget


def test_drop_w_suffers_where_w_is_small():
    """Rotations near 180° (w ~ 0): the design's drop-w needs more bytes than the alternatives."""
    from skelanim.skeleton import Skeleton
    sk, _ = Skeleton.build(["a", "b"], [-1, 0], [[0, 0, 0], [0, 1, 0]], [[0, 0, 0, 1.0]] * 2)
    F = 120
    ang = np.pi * 0.98 + 0.1 * np.sin(np.linspace(0, 2 * np.pi, F))
    r = np.stack([quat_from_axis_angle([0, 0, 1], ang), quat_from_axis_angle([1, 0, 0], ang * 0.5)], 1)
    c = Clip("twist", 30, np.tile([[0, 0, 0], [0, 1, 0]], (F, 1, 1)), r, np.ones((F, 2, 3)))
    settings = lambda budget, **kw: CompressionSettings(max_error_cm=budget, unit_cm=100, refine=0, **kw)
    # at 0.001 cm drop-w cannot meet the budget at all (w is rebuilt from tiny values); the others can
    with pytest.raises(CompressionError, match="budget"):
        compress_clip(sk, c, settings(0.001, quat_packing="drop_w"))
    size = {p: compress_clip(sk, c, settings(0.001, quat_packing=p))[1]["bytes"]
            for p in ("smallest_three", "segment_largest")}
    auto = compress_clip(sk, c, settings(0.001))[1]
    assert auto["bytes"] <= min(size.values()) and auto["packing"] != "drop_w"
    # at a looser budget drop-w works, and needs more bytes than both alternatives
    loose = {p: compress_clip(sk, c, settings(0.03, quat_packing=p))[1]["bytes"]
             for p in ("drop_w", "smallest_three", "segment_largest")}
    assert max(loose["smallest_three"], loose["segment_largest"]) < loose["drop_w"]


def _check_error_plot(path, reports):
    """The --plot PNG (skelanim.compress.report.plot): one line per clip in its colour inside the black
    plot box, the first clip's across its whole duration, the largest error just under the legend
    box (the axis is scaled to it, with the legend's height above it: no curve under the legend), and
    kept-key ticks in each clip's lane under the box."""
    from PIL import Image
    from skelanim.compress.report import COLORS
    img = np.asarray(Image.open(path).convert("RGB")).astype(int)
    near = lambda c: np.abs(img - np.array(c)).sum(-1) < 40
    box = np.nonzero((img.sum(-1) == 0).sum(0) > img.shape[0] // 2)[0]      # the black frame's sides
    left, right = box.min(), box.max()
    rows = np.nonzero((img[:, left + 1:right].sum(-1) == 0).all(1))[0]      # its top and bottom
    top, bottom = rows.min(), rows.max()
    first = near(COLORS[0])
    assert first[top:bottom, left:right + 1].any(0).mean() > 0.95          # idle (the longest) spans the box
    grey = (img == 120).all(-1)                                              # the legend box's grey frame:
    gy = np.nonzero(grey.sum(1) > 60)[0]                                     # its top and bottom rows
    gx = np.nonzero(grey[gy.min():gy.max() + 1].sum(0) > (gy.max() - gy.min()) // 2)[0]   # its sides
    ly0, ly1, lx0, lx1 = gy.min(), gy.max(), gx.min(), gx.max()
    worst = int(np.argmax([r["max_cm"] for r in reports]))
    curve = near(COLORS[worst])
    curve[ly0:ly1 + 1, lx0:lx1 + 1] = False                                  # its legend swatch aside
    peak = top + np.nonzero(curve[top:bottom + 1].any(1))[0].min()
    assert ly1 - 4 <= peak <= ly1 + 6, (peak, ly1)                          # the peak just under the legend
    for i in range(len(reports)):                                           # inside the legend: swatches only
        xs = np.nonzero(near(COLORS[i])[ly0:ly1 + 1, lx0:lx1 + 1].any(0))[0]
        assert xs.size and xs.max() <= 30, (i, xs)
    for i in range(len(reports)):
        assert near(COLORS[i])[top:bottom, left:right].any()                 # every clip has its line
    ticks = (img[bottom + 30:, left:right + 1].sum(-1) < 600).any(0).sum()
    assert ticks >= 3                                           # first, last and some kept keys between


def test_compress_cli_package_is_usable(tmp_path, capsys):
    out = tmp_path / "z.spu"
    assert main(["compress", "-t", "1", "-o", str(out), "--plot", str(tmp_path / "p.png"), "--json"]) == 0
    reports = json.loads(capsys.readouterr().out)["clips"]
    a = load_package(out)
    assert type(a.clips[0]).__name__ == "CompressedClip"
    assert main(["bake", str(out), "--clip", "walk", "-o", str(tmp_path / "b.npz")]) == 0
    capsys.readouterr()
    assert main(["info", str(out), "--json"]) == 0
    z = json.loads(capsys.readouterr().out)["clips"][0]["compressed"]
    from conftest import toc_entries
    clpz_len = toc_entries(out.read_bytes())[("CLPZ", a.clips[0].name)][1]
    assert z["keys"] == len(a.clips[0].keys) and z["bytes"] == clpz_len and z["threshold_deg"] == 1
    _check_error_plot(tmp_path / "p.png", reports)
    assert main(["convert", "builtin", "-t", "0.5", "--max-error", "1", "-o", str(tmp_path / "c.spu")]) == 0
    assert main(["convert", "builtin", "-t", "5", "--max-error", "0.01", "-o", str(tmp_path / "d.spu")]) == 2
    for bad in (["-t", "nan"], ["-t", "-1"], ["--max-error", "-1"], ["--max-error", "inf"]):
        assert main(["compress", *bad, "-o", str(tmp_path / "x.spu")]) == 2
    assert not (tmp_path / "x.spu").exists()


def test_compressed_package_roundtrip_is_bit_exact(tmp_path, builtin):
    from skelanim.compress import compress_asset
    ca, _ = compress_asset(builtin, CompressionSettings(unit_cm=100.0, refine=0))
    p1, p2 = tmp_path / "a.spu", tmp_path / "b.spu"
    save_package(ca, p1)
    save_package(load_package(p1), p2)
    assert p1.read_bytes() == p2.read_bytes()
    x, y = ca.clips[1].sample([0.3]), load_package(p1).clips[1].sample([0.3])
    assert np.array_equal(x.rotations, y.rotations)


def test_damaged_compressed_track(tmp_path):
    out = tmp_path / "z.spu"
    assert main(["compress", "-o", str(out)]) == 0
    from skelanim.package import Package, write_package
    from skelanim.package import arrays
    with Package.open(out) as pkg:
        chunks = [(e.type, e.name, bytes(pkg.extract(e.type, e.name))) for e in pkg.entries]
    from skelanim.compress.layout import pack_sections, unpack_sections, pack_header, unpack_header

    def damaged(victim):
        """Every CLPZ payload with one section cut in half (or a stray key), re-checksummed."""
        out = []
        for t, n, p in chunks:
            if t == "CLPZ":
                fps, nf, nj, meta, sizes, blob = unpack_header(n, p)      # the compact header (version 2)
                if victim == "sizes":
                    sizes = sizes[:-1]
                elif victim == "blob":
                    blob = blob[:-8]
                else:
                    data = dict(unpack_sections(blob, sizes))
                    v = data[victim]
                    data[victim] = v[: len(v) // 2] if len(v) else np.array([5], np.uint32)
                    blob, sizes = pack_sections(data)
                p = pack_header(fps, nf, nj, meta, sizes) + bytes(blob)
            out.append((t, n, p))
        return out

    for victim in ("r_stream", "r_bits", "seg_starts", "keys", "r_seg_range", "sizes", "blob"):
        write_package(tmp_path / "bad.spu", damaged(victim))
        with pytest.raises(SkelanimError):
            load_package(tmp_path / "bad.spu")
        assert main(["info", str(tmp_path / "bad.spu")]) == 2


def test_mirrored_and_scaled_tracks_survive(builtin):
    """Negative (mirror) and animated scales, constant offsets: all must decode (regression)."""
    c = builtin.clip("walk")
    S = c.scales.copy()
    S[:, 3] = -1.0                                  # constant mirror
    S[:, 5, 1] = 1 + 0.2 * np.sin(np.linspace(0, 2 * np.pi, c.num_frames))   # animated scale
    c2 = Clip("scaled", c.fps, c.translations, c.rotations, S)
    cc, rep = compress_clip(builtin.skeleton, c2, CompressionSettings(unit_cm=100.0, refine=0))
    T, R, S2 = cc.decode_keys()
    np.testing.assert_allclose(S2[:, 3], -1.0, atol=1e-6)
    assert rep["max_cm"] <= 0.01


def _same_pose(p, q, atol=1e-6):
    np.testing.assert_allclose(p.translations, q.translations, atol=atol)
    np.testing.assert_allclose(p.scales, q.scales, atol=atol)
    d = np.minimum(np.abs(p.rotations - q.rotations).max(-1), np.abs(p.rotations + q.rotations).max(-1))
    assert d.max() <= atol                               # q and -q are the same rotation


@pytest.mark.parametrize("packing", ["drop_w", "smallest_three", "segment_largest"])
@pytest.mark.parametrize("threshold", [0.0, 0.5])
def test_packed_sampling_equals_decoding_every_key(builtin, packing, threshold):
    """The runtime samples straight from the packed streams; it must give what decoding every
    kept key of the stored chunk and interpolating gives (any time, looped or clamped)."""
    from skelanim.compress.clip import CompressedClip
    c = builtin.clip("punch")
    # dropped keys whatever their size (every frame kept can be smaller on this short clip)
    cc, _ = compress_clip(builtin.skeleton, c, CompressionSettings(
        unit_cm=100.0, threshold_deg=threshold, budget_includes_keys=threshold == 0, quat_packing=packing, refine=0,
        keep_all_if_smaller=False))
    stored = CompressedClip.from_payload(cc.name, cc.to_chunk()[2])
    assert stored._decoded is None                       # loading validates without decoding
    assert (len(stored.keys) < c.num_frames) == (threshold > 0)
    t = np.random.default_rng(1).uniform(-1.0, 3 * c.duration, 400)
    for loop in (True, False):
        _same_pose(stored.sample(t, loop), stored.sample_decoded(t, loop))
    # playing forward and backward from a cached cursor, across every key and segment boundary
    seq = np.concatenate([np.linspace(0, c.duration, 3 * c.num_frames), np.linspace(c.duration, 0, 97)])
    cursor = np.zeros(1, np.int64)
    got = [stored.sample([x], loop=False, cursor=cursor) for x in seq]
    ref = stored.sample_decoded(seq, loop=False)
    for k, g in enumerate(got):
        _same_pose(g, type(ref)(*(x[k:k + 1] for x in ref)))
    assert stored._decoded is not None                   # (the reference decoded; the runtime did not)


def test_animator_plays_compressed_clips_from_their_streams(tmp_path, builtin):
    from skelanim.playback import Animator
    out = tmp_path / "z.spu"
    assert main(["compress", "-o", str(out), "--max-error", "0.01"]) == 0
    pkg = load_package(out)
    a = Animator(pkg.skeleton, pkg.clips)
    b = Animator(pkg.skeleton, [c.to_dense() for c in pkg.clips])
    for step in range(40):
        if step == 10:
            a.crossfade_to(duration=0.5)
            b.crossfade_to(duration=0.5)
        fa, fb = a.update(1 / 30), b.update(1 / 30)
        np.testing.assert_allclose(fa.world, fb.world, atol=1e-5)
    assert all(c._decoded is None for c in pkg.clips)


def test_t_never_makes_a_tiny_clip_larger(tmp_path, capsys):
    """SimpleSkin's 12 frames: -t 180 keeps 2 keys, whose key table costs more than the frames it
    drops (180 bytes against 156 with every frame, measured 2026-12-16); -t then keeps every frame,
    within the same budget, and says so. Sizes read from the packages' tables of contents."""
    from conftest import asset, toc_entries
    src = asset("gltf/SimpleSkin.gltf")
    got = {}
    for t in ("0", "180"):
        out = tmp_path / f"t{t}.spu"
        capsys.readouterr()
        assert main(["compress", str(src), "-t", t, "-o", str(out), "--json"]) == 0
        r = json.loads(capsys.readouterr().out)["clips"][0]
        got[t] = ([v[1] for k, v in toc_entries(out.read_bytes()).items() if k[0] == "CLPZ"][0], r)
    (n0, r0), (n180, r180) = got["0"], got["180"]
    assert n180 == n0 == r180["bytes"] == 156
    assert r180["keys_kept"] == r180["frames"] == 12 and r180["threshold_deg"] == 0
    assert r180["threshold_requested"] == 180 and "every frame kept" in r180["threshold_note"]
    dropped = [t for t in r180["tried"] if t["threshold_deg"] == 180 and t["bytes"]]
    assert dropped and min(t["bytes"] for t in dropped) > 156          # what -t 180 alone gave
    assert r180["max_cm"] <= 0.01 and r180["max_cm"] == r0["max_cm"]


@given(st.integers(0, 2 ** 32 - 1), st.floats(-12, 1), st.sampled_from(["generic", "rotation", "double", "diagonal"]))
def test_largest_eigenvalue_closed_form_is_numpys(seed, log_scale, kind):
    """The error bound's spectral norm: the closed form with its Newton-solved cosine
    (compress.error._largest_eig_sym3) against numpy.linalg.eigvalsh, on Gram matrices ΔAᵀΔA of
    generic errors, of small rotation errors (two equal largest eigenvalues: the closed form's
    hardest case, r = -1), of nearly equal pairs and of diagonal ones; and _shell_error gives
    joint_error's bits."""
    from skelanim.compress.error import _largest_eig_sym3, _shell_error, joint_error
    rng = np.random.default_rng(seed)
    s = 10.0 ** log_scale
    if kind == "generic":
        m = rng.normal(size=(3, 3)) * s
    elif kind == "rotation":
        w = rng.normal(size=3) * s
        m = np.array([[0, -w[2], w[1]], [w[2], 0, -w[0]], [-w[1], w[0], 0]])
    elif kind == "double":
        q, _ = np.linalg.qr(rng.normal(size=(3, 3)))
        m = q @ np.diag([s, s * (1 + 1e-7 * rng.random()), s * rng.random()]) @ q.T
    else:
        m = np.diag(rng.normal(size=3) * s)
    g = m.T @ m
    ref = np.linalg.eigvalsh(g)[-1]
    got = _largest_eig_sym3(g[0, 0], g[0, 1], g[0, 2], g[1, 1], g[1, 2], g[2, 2])
    # a double eigenvalue (r = -1) is ill-conditioned in the closed form (acos's was too): 1 ulp in r
    # is ~4e-9 in the result
    assert abs(got - ref) <= 1e-7 * ref + 1e-300
    wr = np.zeros((1, 1, 4, 4))
    wr[0, 0, :3, :3] = m
    wr[0, 0, :3, 3] = rng.normal(size=3) * s
    wl = np.zeros((1, 1, 4, 4), np.float32)
    ball, acl = np.empty((1, 1)), np.empty((1, 1))
    _shell_error(wr, wl, 0.5, ball, acl, np.empty((7, 1)))
    assert (ball[0, 0], acl[0, 0]) == joint_error(wr, wl, 0, 0, 0.5)
    # unset, fastmath would be inherited from the search's fastmath callers (and cached as theirs)
    assert joint_error.targetoptions.get("fastmath") is False and _shell_error.targetoptions.get("fastmath") is False
    assert ball[0, 0] >= np.linalg.svd(m, compute_uv=False)[0] * 0.5 * (1 - 1e-9)


@given(st.integers(0, 2 ** 32 - 1), st.integers(1, 9), st.integers(1, 7), st.floats(-9, 0),
       st.sampled_from(["generic", "rank1", "translation", "equal"]))
def test_largest_ball_is_the_maximum_of_every_joints_error(seed, F, J, log_scale, kind):
    """error._largest_ball (the between-keys figure: the spectral norm only where the Frobenius
    bound can reach the largest so far) gives the same bits as the maximum of _shell_error's every
    frame and joint: on generic differences, on rank-1 linear parts (the largest eigenvalue equals
    the Gram matrix's trace: the bound is tight), on translation-only errors and on several joints
    with the same error (ties)."""
    from skelanim.compress.error import _largest_ball, _shell_error
    rng = np.random.default_rng(seed)
    s = 10.0 ** log_scale
    wr = rng.normal(size=(F, J, 4, 4)).astype(np.float32)
    d = rng.normal(size=(F, J, 4, 4)) * s
    if kind == "rank1":
        u, v = rng.normal(size=(F, J, 3, 1)), rng.normal(size=(F, J, 1, 3))
        d[..., :3, :3] = (u @ v) * s
    elif kind == "translation":
        d[..., :3, :3] = 0
    elif kind == "equal":
        d[:] = d[0, 0]
    wl = (wr - d).astype(np.float32)
    ball, acl = np.empty((F, J)), np.empty((F, J))
    _shell_error(wr, wl, 0.3, ball, acl, np.empty((7, J)))
    assert _largest_ball(wr, wl, 0.3) == ball.max()


@given(st.integers(0, 2 ** 32 - 1), st.integers(1, 300), st.integers(1, 5), st.integers(1, 4))
@hsettings(max_examples=25, deadline=None)
def test_threaded_error_kernels_give_the_serial_bits(seed, F, J, nb_):
    """The threaded shell-ball kernels (each thread takes chunks of frames) give the serial kernels'
    bits: every frame's figures, and the largest (each thread's own largest, then theirs)."""
    from skelanim.compress.error import _largest_ball, _largest_ball_par, _shell_error, _shell_error_par
    rng = np.random.default_rng(seed)
    wr = rng.normal(size=(F, J, 4, 4)).astype(np.float32)
    wl = (wr - rng.normal(size=(F, J, 4, 4)) * 10.0 ** rng.uniform(-6, 0, size=(F, 1, 1, 1))).astype(np.float32)
    ball, acl = np.empty((F, J)), np.empty((F, J))
    _shell_error(wr, wl, 0.3, ball, acl, np.empty((7, J)))
    ball2, acl2 = np.full((F, J), np.nan), np.full((F, J), np.nan)
    _shell_error_par(wr, wl, 0.3, ball2, acl2, np.empty((nb_, 7, J)), nb_)
    assert np.array_equal(ball, ball2) and np.array_equal(acl, acl2)
    assert _largest_ball_par(wr, wl, 0.3, nb_) == _largest_ball(wr, wl, 0.3) == ball.max()


def test_compress_asset_reads_the_assets_unit():
    """The budget is in centimetres of the asset's own unit: the built-in character is in metres,
    and compress_asset with default settings measured its clips as if in centimetres (reported
    0.0099 cm, true error 0.23-0.47 cm); compress_clip without a unit takes centimetres, and an
    explicit unit_cm wins."""
    from skelanim.builtin import character
    from skelanim.compress import CompressionSettings, compress_asset
    from skelanim.compress.error import measure_error
    ch = character()
    z, reps = compress_asset(ch, CompressionSettings())
    for c, zc, r in zip(ch.clips, z.clips, reps):
        true = measure_error(ch.skeleton, c, zc, unit_cm=100.0)["max_cm"]
        assert true <= 0.01 * (1 + 1e-6) and abs(true - r["max_cm"]) < 1e-5, (c.name, true, r["max_cm"])
    assert CompressionSettings().for_asset(ch).unit_cm == 100.0
    assert CompressionSettings(unit_cm=2.5).for_asset(ch).unit_cm == 2.5
    cc, rep = compress_clip(ch.skeleton, ch.clips[1], CompressionSettings(max_error_cm=1.0))
    assert rep["max_cm"] <= 1.0 and abs(measure_error(ch.skeleton, ch.clips[1], cc, unit_cm=1.0)["max_cm"] - rep["max_cm"]) < 1e-6
