"""Compiling the Numba kernels ahead of use: the background warm-up and ``skelanim warmup``.

A kernel is compiled the first time it is called with new argument types (seconds each), then kept
in the on-disk cache (:mod:`skelanim._jit`) and loaded in milliseconds by every later process.
:func:`skelanim.playback.layers.exercise_crowd` compiles what a ``Crowd.update`` needs by running
one on a tiny synthetic crowd (the real code path, so the set of kernels and argument types cannot drift from what
playback calls); :func:`warmup` (``skelanim warmup``, e.g. right after installing) does that for
small and large crowds and adds skinning, morph targets and compressed clips.
"""
from __future__ import annotations

import time

import numpy as np


def _counts(dispatchers):
    hits = sum(sum(d.stats.cache_hits.values()) for d in dispatchers)
    misses = sum(sum(d.stats.cache_misses.values()) for d in dispatchers)
    return hits, misses


def wait_for_kernels() -> bool:
    """Block until the compiled kernels are in: a ``Crowd`` or ``Animator`` loads them in a background
    thread at its first use in every process (~0.3 s from the on-disk cache; ~40 s of compiling on
    an empty one), and the updates meanwhile take the NumPy path (10-100 ms an update for 100
    characters instead of ~0.1 ms). A game calls it at load time, after making its crowds, so that
    its first frames are not slow. True when the kernels are in; False without Numba."""
    from .runtime import _kernels
    return _kernels.wait()


def warmup(full: bool = True) -> dict:
    """Load every cached kernel and compile what playback, skinning, morph targets, compressed
    clips and gltfpack's compressed meshes (EXT_meshopt_compression) need (``full=False``: a crowd's update only). Returns ``{"loaded", "compiled", "seconds",
    "cache_dir"}``: overloads loaded from the cache, compiled now, wall seconds."""
    t0 = time.perf_counter()
    from .runtime import _kernels
    if not _kernels.wait():
        raise RuntimeError("Numba is not available (or SKELANIM_NO_NUMBA is set): nothing to compile")
    from . import _jit
    from .runtime import _parallel_kernels, _skin_kernels, _stack_kernels  # noqa: F401  (registers their kernels)
    if full:
        from .compress import _sampler, bits, error  # noqa: F401
        from .offline import _meshopt_kernels  # noqa: F401
    ds = _jit.registered("skelanim.")
    h0, m0 = _counts(ds)
    _jit.load_cached(ds)
    from .playback.layers import exercise_crowd
    exercise_crowd(2)
    exercise_crowd(10 ** 6)
    if full:
        _exercise_rest()
        _exercise_encoder()
        _exercise_meshopt()
    ds = _jit.registered("skelanim.")
    h1, m1 = _counts(ds)
    return {"loaded": h1 - h0, "compiled": m1 - m0, "seconds": round(time.perf_counter() - t0, 3),
            "cache_dir": str(_jit.cache_dir())}


def _exercise_rest():
    from .compress import CompressionSettings, compress_clip
    from .synthetic import tiny_rig
    from .runtime import skin_dqs, skin_lbs, skinning_matrices
    from .asset import Mesh
    from .runtime.morph import apply_morphs, layout, morph_skin_lbs
    sk, clips = tiny_rig()
    J = sk.num_joints
    V = 8
    rng = np.random.default_rng(1)
    pos = rng.normal(size=(V, 3)).astype(np.float32)
    nrm = pos / np.linalg.norm(pos, axis=1, keepdims=True)
    joints = rng.integers(0, J, (V, 4)).astype(np.uint16)
    weights = rng.uniform(0, 1, (V, 4)).astype(np.float32)
    weights /= weights.sum(1, keepdims=True)
    mesh = Mesh("m", pos, np.array([[0, 1, 2]], np.int64), normals=nrm,
                morph_targets=rng.normal(size=(2, V, 3)).astype(np.float32))
    lay = layout([mesh], [0], 2)
    from .runtime import pose_to_world, Pose
    c = clips[0]
    for n in (1, 300):
        pose = Pose(np.repeat(c.translations[:1], n, 0), np.repeat(c.rotations[:1], n, 0),
                    np.repeat(c.scales[:1], n, 0))
        mats = skinning_matrices(sk, pose_to_world(sk, pose))
        skin_lbs(mats, pos, joints, weights)
        skin_lbs(mats, pos, joints, weights, normals=nrm)
        skin_dqs(mats, pos, joints, weights, normals=nrm)
        mw = rng.uniform(size=(n, 2)).astype(np.float32)
        apply_morphs(pos, nrm, lay, mw)
        morph_skin_lbs(mats, pos, nrm, lay, mw, joints, weights)
    cc, _ = compress_clip(sk, c, CompressionSettings(refine=0))
    cc.sample(np.linspace(0, c.duration, 5))


def _exercise_encoder():
    """The encoder's search kernels (bisection, refinement, measurements), one-thread and threaded:
    a synthetic clip of 24 joints x 400 frames (over ``_search.PARALLEL_WORK`` joint-frames, so the
    threaded variants run too) compressed as ``skelanim compress --max-error 0.01`` does
    (thresholds and packings searched, refined), with every frame kept (the refinement segment by
    segment, which mocap at 0.01 cm takes; this smooth clip drops keys when allowed to) and with
    ``-t 0.5`` (dropped keyframes: segments that read their neighbours' keys). Without it the
    first compression on a machine compiled them (25 s after the rest of the warm-up)."""
    from .compress import CompressionSettings, compress_clip
    from .synthetic import synthetic_clips, synthetic_skeleton
    sk = synthetic_skeleton(J=24, seed=3)
    clip = synthetic_clips(sk, n_clips=1, frames=400, seed=3)[0]
    compress_clip(sk, clip, CompressionSettings(max_error_cm=0.01, search_threshold=True))
    compress_clip(sk, clip, CompressionSettings(max_error_cm=0.01, threshold_deg=0.0))
    compress_clip(sk, clip, CompressionSettings(max_error_cm=0.1, threshold_deg=0.5, budget_includes_keys=False))


def _exercise_meshopt():
    """The EXT_meshopt_compression decoders (``gltfpack -c`` files; ~2.7 s to compile on first use):
    one tiny stream of each codec, the extension's own examples (the vertex codec's sentinel example
    of its appendix, 16 elements of 4 bytes; two triangles of three new vertices and an edge; three
    index deltas)."""
    from .offline.meshopt import decode_buffer_view
    group = bytes([0x17, 0x5f, 0xf0, 0xbc, 0x77, 0xa9, 0x21, 0x00, 0x34, 0xb5])
    decode_buffer_view(bytes([0xa0, 0b10]) + group + bytes(31) + bytes([100, 1, 2, 3]), 16, 4, "ATTRIBUTES")
    decode_buffer_view(bytes([0xe1, 0xf0, 0x00]) + bytes(16), 6, 4, "TRIANGLES")
    decode_buffer_view(bytes([0xd1, 20, 0xa1, 0x1f, 10]) + bytes(4), 3, 4, "INDICES")
