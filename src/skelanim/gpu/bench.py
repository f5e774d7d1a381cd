"""GPU rows for ``skelanim bench --backend gpu``: the crowd frame (sample 2 clips + blend +
local-to-world + orient + skinning matrices) and compute skinning, with and without read-back."""
from __future__ import annotations

import time

import numpy as np


def _time(fn, reps):
    fn()
    best = float("inf")
    for _ in range(reps):
        t0 = time.perf_counter()
        fn()
        best = min(best, time.perf_counter() - t0)
    return best


def gpu_rows(row, quick=False, ns=None, compressed_case=None):
    """The GPU rows, each made by ``row(stage, backend, n, J, V, seconds)`` (the CPU bench's row
    format, passed in so that this module does not import the CPU bench); ``compressed_case``
    (label, skeleton, clip, cm per unit): the clip of the compressed-sampling rows."""
    from ..synthetic import synthetic_skeleton, synthetic_clips
    _row = row
    from ..builtin import character
    from .context import create_context
    from .pipeline import GpuPipeline
    ctx = create_context()
    device = ctx.info.get("GL_RENDERER", "gpu")
    rows = []
    sk = synthetic_skeleton()
    clips = synthetic_clips(sk)
    pipe = GpuPipeline(sk, clips)
    ns = ns or ((1000,) if quick else (1000, 10000, 100000))
    for n in ns:
        rng = np.random.default_rng(n)
        clip_b = rng.integers(0, 2, n)
        tb = rng.uniform(0, 1, n)
        ta = rng.uniform(0, 1, n)
        f = rng.uniform(0, 1, n)

        def frame():
            pipe.upload_state(clip_b, tb, 1 - clip_b, ta, f)
            pipe.dispatch(orient=True)
            pipe.finish()

        def frame_read():
            frame()
            pipe.read_world(); pipe.read_skinning(); pipe.read_bones()
        reps = 3 if n >= 100000 else 10
        rows.append(_row("crowd_frame", "gpu", n, sk.num_joints, 0, _time(frame, reps)))
        rows.append(_row("crowd_frame+readback", "gpu", n, sk.num_joints, 0, _time(frame_read, reps)))
    # the same crowd frame with the clips' keys at non-uniform times (binary search in the shader)
    from ..clip import Clip
    keyed = []
    for k, c in enumerate(clips):
        gaps = np.random.default_rng(k).uniform(0.2, 1.8, c.num_frames - 1) / c.fps
        gaps[::17] = 0.0
        keyed.append(Clip(c.name, c.fps, c.translations, c.rotations, c.scales,
                          times=np.concatenate([[0.0], np.cumsum(gaps)])))
    kpipe = GpuPipeline(sk, keyed)
    for n in ns[:1]:
        rng = np.random.default_rng(n)
        clip_b = rng.integers(0, 2, n)
        tb, ta, f = rng.uniform(0, 1, n), rng.uniform(0, 1, n), rng.uniform(0, 1, n)

        def kframe():
            kpipe.upload_state(clip_b, tb, 1 - clip_b, ta, f)
            kpipe.dispatch(orient=True)
            kpipe.finish()
        rows.append(_row("crowd_frame_nonuniform_keys", "gpu", n, sk.num_joints, 0, _time(kframe, 10)))
    ch = character()
    gp = GpuPipeline(ch.skeleton, ch.clips, ch.meshes[0], ch.skins[0])
    for n in ((10,) if quick else (10, 100)):
        gp.upload_state(np.zeros(n, int), np.linspace(0, 1, n))
        gp.dispatch(orient=False)

        def skin():
            gp.dispatch(orient=False, skin=True)
            gp.finish()
        rows.append(_row("skin", "gpu", n, ch.skeleton.num_joints, ch.meshes[0].num_vertices, _time(skin, 5)))
        rows.append(_row("skin+readback", "gpu", n, ch.skeleton.num_joints, ch.meshes[0].num_vertices,
                         _time(lambda: (skin(), gp.read_skinned()), 5)))
    for r in rows:
        r["skeleton"] = "synthetic-67" if r["stage"].startswith("crowd") else "builtin"
    if compressed_case is not None:
        rows += compressed_gpu_rows(row, compressed_case, quick)
    for r in rows:
        r["device"] = device
    return rows


def compressed_gpu_rows(row, case, quick=False):
    """``sample_compressed_clip`` on the GPU: the animation pass alone (per character and joint: key
    search, two keys decoded from the packed streams, lerp / slerp) at random times, beside the
    same clip uploaded dense (``sample_dense_clip``), with the bytes of the clip buffers each way
    (``gpu_clip_bytes``). cmu_01_01 when the shared assets are present (as the CPU rows), else the
    built-in walk; ``case`` = (label, skeleton, clip, cm per unit), ``row`` the bench's row format."""
    _row = row
    from ..compress import CompressionSettings, compress_clip
    from .pipeline import GpuPipeline
    label, sk, c, unit = case
    cc, _ = compress_clip(sk, c, CompressionSettings(unit_cm=unit, refine=0))
    J = sk.num_joints
    rows = []
    for stage, clip, packed in (("sample_compressed_clip", cc, True), ("sample_dense_clip", cc, False)):
        pipe = GpuPipeline(sk, [clip], packed=packed)
        for n in ((1000,) if quick else (1000, 10000)):
            t = np.random.default_rng(n).uniform(0, c.duration, n)
            pipe.upload_state(np.zeros(n, np.int64), t)

            def sample():
                pipe._bind()
                pipe._run("animation", n * J, num_joints=J, num_chars=n)
                pipe.finish()
            r = _row(stage, "gpu", n, J, 0, _time(sample, 5 if quick else 10))
            r.update(skeleton=label, gpu_clip_bytes=pipe.clip_nbytes())
            rows.append(r)
        pipe.release()
    return rows
