"""Rows of the runtime kernels: sampling, blends, local-to-world, frames, Crowd.update, skinning,
key search, morph targets and the layer model (IK, additive)."""
from __future__ import annotations


import numba as nb
import numpy as np

from ..clip import Clip, ClipBank
from ..runtime import sample_frames, blend2, pose_to_world, skinning_matrices, skin_lbs
from ..runtime.frame import sample_blend_world
from ..playback import Crowd
from ..synthetic import synthetic_clips
from .timing import _best, _row, _thread_counts, _rows_threads
from .._jit import njit


def cpu_rows(sk, clips, ns, label, mesh=None, skin=None):
    bank = ClipBank(clips[:2] if len(clips) >= 2 else clips * 2)
    J = sk.num_joints
    rows = []
    for n in ns:
        rng = np.random.default_rng(n)
        ids_a = np.zeros(n, np.int64)
        ids_b = np.ones(n, np.int64)
        ta = rng.uniform(0, bank.durations[0], n)
        tb = rng.uniform(0, bank.durations[1], n)
        f = rng.uniform(0, 1, n).astype(np.float32)
        ca = bank.frame_coords(ids_a, ta)
        cb = bank.frame_coords(ids_b, tb)
        A = bank.sample(ids_a, ta)
        B = bank.sample(ids_b, tb)
        out = bank.sample(ids_a, ta)
        world = np.empty((n, J, 4, 4), np.float32)
        arrs = (bank.translations, bank.rotations, bank.scales)

        def sample():
            sample_frames(*arrs, *ca, out=out, check=False)

        def frame():
            sample_blend_world(sk, bank, ca, cb, f, out_pose=out, out_world=world)

        counts = _thread_counts() if n >= 100 else (1,)
        rows += _rows_threads("sample", n, J, 0, sample, counts)
        rows += _rows_threads("blend", n, J, 0, lambda: blend2(A, B, f, out=out), counts)
        rows += _rows_threads("blend_nlerp", n, J, 0, lambda: blend2(A, B, f, out=out, rotation="nlerp"), counts)
        rows += _rows_threads("local_to_world", n, J, 0, lambda: pose_to_world(sk, out, out=world), counts)
        rows += _rows_threads("frame", n, J, 0, frame, counts)
        if n >= 100:
            rows += stream_rows(n, J, counts)
        crowd = Crowd(sk, clips, n, clip=np.arange(n) % len(clips), time=ta)
        crowd.crossfade_to(np.arange(n) % 2 == 0, duration=1e9)     # half the crowd stays mid-fade
        rows += _rows_threads("crowd_update", n, J, 0, lambda: crowd.update(1 / 60), counts)
        if n >= 1000:                  # a game's loop: one update per 16 ms frame, the workers idle between
            rows += _rows_threads("crowd_update_paced", n, J, 0, lambda: crowd.update(1 / 60), counts,
                                  rounds=5, budget_s=0, pause_s=0.016)
        if mesh is not None and n <= 100:
            rows += skin_rows(sk, world, mesh, skin)
    for r in rows:
        r["skeleton"] = label
    return rows


@njit(fastmath=True, nogil=True, boundscheck=False)
def _lerp_serial(a, b, f, out):
    for i in range(a.shape[0]):
        out[i] = a[i] + f * (b[i] - a[i])


@njit(fastmath=True, nogil=True, boundscheck=False, parallel=True)
def _lerp_par(a, b, f, out, nb_):
    step = (a.shape[0] + nb_ - 1) // nb_       # the serial kernel on each block, as _parallel_kernels does
    for k in nb.prange(nb_):
        lo, hi = k * step, min((k + 1) * step, a.shape[0])
        _lerp_serial(a[lo:hi], b[lo:hi], f, out[lo:hi])


def stream_rows(n, J, counts):
    """``stream_lerp``: the memory traffic of ``blend`` without its arithmetic: two poses' worth of
    float32 (n × J × 10 values each: translation, rotation, scale) read and one written, as one
    flat lerp, in contiguous blocks, one per thread. What the machine's memory path allows a
    2-pose kernel at 1 and at all threads (the ceiling of ``blend``'s scaling); ``gb_per_s``
    counts the bytes read and written."""
    from ..threads import get_threads
    size = n * J * 10
    a, b, out = (np.random.default_rng(k).random(size, dtype=np.float32) for k in range(3))
    f = np.float32(0.3)

    def run():
        t = get_threads()
        if t > 1:
            _lerp_par(a, b, f, out, t)
        else:
            _lerp_serial(a, b, f, out)
    rows = _rows_threads("stream_lerp", n, J, 0, run, counts)
    for r in rows:
        r["gb_per_s"] = round(3 * size * 4 / (r["ms_per_frame"] * 1e6), 1)
    return rows


def skin_rows(sk, world, mesh, skin):
    """``skin`` (linear blend) and ``skin_dqs`` (dual quaternion) of the mesh for the characters of
    ``world`` (N, J, 4, 4), positions and normals into ``out=`` arrays, at 1 and all threads.
    ``influences``: the mean count of non-zero weights per vertex (the kernels skip the zero ones),
    ``influence_slots``: K of the (V, K) joints / weights."""
    from ..runtime import skin_dqs
    n, V = world.shape[0], mesh.num_vertices
    mats = skinning_matrices(sk, world)
    op, on = np.empty((n, V, 3), np.float32), np.empty((n, V, 3), np.float32)
    nrm = mesh.normals if mesh.normals is not None else np.tile(np.float32([0, 0, 1]), (V, 1))
    real = round(float((np.asarray(skin.weights) != 0).sum(1).mean()), 2)
    rows = _rows_threads("skin", n, sk.num_joints, V,
                         lambda: skin_lbs(mats, mesh.positions, skin.joints, skin.weights, nrm, out=op, out_normals=on),
                         _thread_counts())
    rows += _rows_threads("skin_dqs", n, sk.num_joints, V,
                          lambda: skin_dqs(mats, mesh.positions, skin.joints, skin.weights, nrm, out=op, out_normals=on),
                          _thread_counts())
    for r in rows:
        r.update(normals=True, influences=real, influence_slots=int(np.shape(skin.weights)[1]))
    return rows


def key_search_rows(sk, ns, frames=240):
    """Sampling at random times, key search included (``ClipBank.sample``): a dense uniform clip
    (direct index) vs the same keys at non-uniform times with steps (binary search per character)."""
    uni = synthetic_clips(sk, n_clips=1, frames=frames)[0]
    gaps = np.random.default_rng(2).uniform(0.2, 1.8, frames - 1) / uni.fps
    gaps[::17] = 0.0                                   # some steps (two keys at one time)
    keyed = Clip("keyed", uni.fps, uni.translations, uni.rotations, uni.scales,
                 times=np.concatenate([[0.0], np.cumsum(gaps)]))
    rows = []
    for n in ns:
        for stage, clip in (("sample_uniform_keys", uni), ("sample_nonuniform_keys", keyed)):
            bank = ClipBank([clip])
            ids = np.zeros(n, np.int64)
            t = np.random.default_rng(n).uniform(0, clip.duration, n)
            out = bank.sample(ids, t)
            r = _row(stage, "cpu", n, sk.num_joints, 0, _best(lambda: bank.sample(ids, t, out=out)))
            r["skeleton"] = "synthetic-67"
            r["keys"] = frames
            rows.append(r)
    return rows


def morph_rows(asset, ns, targets=8):
    """Morph targets before skinning on the built-in skin (8,404 vertices) with ``targets`` dense
    synthetic targets, every weight non-zero, positions and normals into ``out=`` arrays: ``morph``
    (p + Σ w·Δp, normals too) and ``morph+skin`` (then LBS, one fused pass: ``morph_skin_lbs``), at
    up to 100 characters, at 1 and all threads."""
    from ..asset import Mesh
    from ..runtime.morph import layout, apply_morphs, morph_skin_lbs
    mesh, skin = asset.meshes[0], asset.skins[0]
    rng = np.random.default_rng(3)
    V = mesh.num_vertices
    m = Mesh("m", mesh.positions, mesh.triangles, mesh.normals, morph_targets=rng.normal(0, 0.01, (targets, V, 3)),
             morph_normals=rng.normal(0, 0.1, (targets, V, 3)))
    lay = layout([m], [0], targets)
    sk = asset.skeleton
    J = sk.num_joints
    rows = []
    for n in (x for x in ns if x <= 100):
        w = rng.uniform(0.1, 1, (n, targets)).astype(np.float32)
        mats = skinning_matrices(sk, pose_to_world(sk, asset.clip("walk").sample(np.linspace(0, 1, n))))
        op, on = np.empty((n, V, 3), np.float32), np.empty((n, V, 3), np.float32)
        counts = _thread_counts() if n >= 100 else (1,)
        for stage, fn in (("morph", lambda: apply_morphs(m.positions, m.normals, lay, w, out=op, out_normals=on)),
                          ("morph+skin", lambda: morph_skin_lbs(mats, m.positions, m.normals, lay, w, skin.joints,
                                                                skin.weights, out=op, out_normals=on))):
            for r in _rows_threads(stage, n, J, V, fn, counts):
                r["skeleton"] = "builtin"
                r["morph_targets"] = targets
                rows.append(r)
    return rows


def layer_rows(asset, ns):
    """The layer model on the built-in character: ``crowd_update_additive`` (walk + an additive
    spine-sway layer at weight 0.5), ``crowd_update_ik`` (both feet planted by two-bone IK with foot
    locking, plus a spine2 → neck → head look-at), and ``ik_two_bone`` / ``ik_aim`` alone (one leg,
    one head; world matrices in, local corrections out)."""
    from ..builtin import lean_clip
    from ..runtime.additive import make_additive
    from ..runtime.ik import two_bone_ik, aim_ik
    sk = asset.skeleton
    lean = make_additive(lean_clip(sk), name="lean")
    clips = list(asset.clips) + [lean]
    walk = asset.clips.index(asset.clip("walk"))
    J = sk.num_joints
    rows = []
    for n in ns:
        t = np.random.default_rng(n).uniform(0, 1, n)
        add = Crowd(sk, clips, n, clip=walk, time=t)
        add.add_layer("lean", mode="additive", weight=0.5, time=t)
        rows.append(_row("crowd_update_additive", "cpu", n, J, 0, _best(lambda: add.update(1 / 60))))
        ik = Crowd(sk, asset.clips, n, clip=walk, time=t)
        ik.ik.plant_feet([("thigh_l", "shin_l", "foot_l"), ("thigh_r", "shin_r", "foot_r")])
        look = ik.ik.add_aim(["spine2", "neck", "head"], [0.2, 0.4, 1.0])
        ik.ik.set(look, target=np.tile([0.5, 1.6, 2.0], (n, 1)))
        rows.append(_row("crowd_update_ik", "cpu", n, J, 0, _best(lambda: ik.update(1 / 60))))
        w = ik.update(1 / 60).world.copy()
        tgt = w[:, sk.index("foot_l"), :3, 3] + [0.0, 0.05, 0.05]
        ids = [sk.index(x) for x in ("thigh_l", "shin_l", "foot_l")]
        rows.append(_row("ik_two_bone", "cpu", n, J, 0, _best(lambda: two_bone_ik(w, *ids, tgt, (0, 0, 1.0)))))
        rows.append(_row("ik_aim", "cpu", n, J, 0, _best(lambda: aim_ik(w, sk.index("head"), tgt))))
    for r in rows:
        r["skeleton"] = "builtin"
    return rows
