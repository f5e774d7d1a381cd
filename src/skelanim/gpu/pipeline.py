"""The compute pipeline: animation -> blend_animations -> local_to_world -> orient_bones -> skin.

Storage buffers follow the design's list: clip T / R / S for every frame of every clip (uploaded
once, shared by all characters), clip A / clip B locals, locals, world, parent table, orientation;
plus per-character state (clip A, clip B, times, blend factor, blending) written every frame. A
layer stack (:meth:`GpuPipeline.upload_layers`: per slot clip, time, weight, mask, mode; bindings
40-43 with the masks and the rest pose) replaces animation + blend_animations by ``layers.comp``.
"""
from __future__ import annotations

import numpy as np

from ..clip import ClipBank
from ..errors import DataError
from .context import create_context, shader_source

_PROGRAMS = ("animation.comp.glsl", "blend_animations.comp.glsl", "local_to_world.comp.glsl",
             "orient_bones.comp.glsl", "skin.comp.glsl", "morph_weights.comp.glsl", "layers.comp.glsl")


def _vec4(a, fill=0.0):
    a = np.asarray(a, np.float32)
    out = np.full(a.shape[:-1] + (4,), fill, np.float32)
    out[..., :a.shape[-1]] = a
    return out


def shader_times(bank, clip_ids, times) -> np.ndarray:
    """Clip-local times (any shape, s) as the float32 the shaders' key search reads, choosing the
    same key interval as the CPU's float64 search (:meth:`ClipBank.frame_coords`): a time just
    before a key of a non-uniform clip that float32 rounds onto the key is written as the float32
    just below the key's. Without it, at a step (two keys at one time) a time a float64 ulp before
    the instant took the later key on the GPU and the earlier one on the CPU (a layer of clip time
    2.6 s mod 1.1 s = 0.19999999999999996 s, the step at 0.2 s: the whole pose jumped)."""
    t = np.asarray(times, np.float64)
    t32 = t.astype(np.float32)
    ids = np.broadcast_to(np.asarray(clip_ids, np.int64), t.shape)
    if bank.uniform.all() or not t.size:
        return t32
    on = ids >= 0
    on[on] = ~bank.uniform[ids[on]]
    if not on.any():
        return t32
    c = ids[on]
    tt = np.minimum(np.maximum(t[on], 0.0), bank.durations[c])
    _, f1, _ = bank.frame_coords(c, tt, loop=False)
    key = bank.key_times[f1]
    k32 = key.astype(np.float32)
    cross = (tt < key) & (tt.astype(np.float32) >= k32)
    if cross.any():
        fix = t32[on]
        fix[cross] = np.nextafter(k32[cross], np.float32(-np.inf))
        t32[on] = fix
    return t32


class GpuPipeline:
    """The design's GPU path for N characters of one skeleton: clips (and compressed clips, as their
    bit streams) and the skin uploaded once into storage buffers; per frame ``upload_state`` (two
    clips and a blend factor per character) or ``upload_layers`` (a layer stack), then ``dispatch``
    runs the compute shaders (animation or layers, local_to_world, orient_bones, skinning matrices,
    optionally skin), and ``read_world`` / ``read_skinning`` / ``read_skinned`` read the results
    back as NumPy arrays ((N, J, 4, 4) float32; skinned (N, V, 3)). The CPU kernels are the
    reference: the tests hold the two together."""

    def __init__(self, skeleton, clips, mesh=None, skin=None, ctx=None, morphs=None, morph_defaults=None,
                 packed=True):
        """``morphs``: the mesh's :class:`~skelanim.runtime.morph.MorphLayout` (applied before skinning);
        ``morph_defaults`` (W,): weights of clips that animate none (ignored when ``clips`` is a bank).
        ``packed``: compressed clips (CLPZ) are uploaded as their bit streams and sampled from them
        in the shader (``shaders/packed.glsl``); False: decoded to dense frames like the others."""
        self.ctx = ctx or create_context()
        self.skeleton = skeleton
        self.bank = clips if isinstance(clips, ClipBank) else ClipBank(clips, skeleton, morph_defaults=morph_defaults)
        self.J = skeleton.num_joints
        c = self.ctx
        self.programs = {name.split(".")[0]: c.compute_shader(shader_source(name)) for name in _PROGRAMS}
        b = self.bank
        from .packed import packed_buffer
        # which clips the shader samples from their packed streams; the others' frames go to the
        # dense T / R / S buffers (rows shifted past the packed clips' frames)
        self.packed = bool(packed) & b.compressed
        dense = [i for i in range(len(b)) if not self.packed[i]]
        first = np.zeros(len(b), np.int64)
        first[dense] = np.concatenate([[0], np.cumsum(b.frames[dense])[:-1]]) if dense else []
        rows = np.concatenate([np.arange(b.offsets[i], b.offsets[i] + b.frames[i]) for i in dense]) if dense \
            else np.zeros(0, np.int64)
        if dense:
            T, R, S = b.translations[rows], b.rotations[rows], b.scales[rows]
        else:                 # every clip packed: the bank's dense frames are never built
            T, R, S = (np.zeros((0, self.J, k), np.float32) for k in (3, 4, 3))
        pk = packed_buffer([s if self.packed[i] else None for i, s in enumerate(b.sources)], first - b.offsets)
        self.buf = {
            0: c.buffer(_vec4(T).tobytes() or bytes(16)), 1: c.buffer(np.ascontiguousarray(R).tobytes() or bytes(16)),
            2: c.buffer(_vec4(S, 1.0).tobytes() or bytes(16)), 31: c.buffer(pk.tobytes()),
            3: c.buffer(np.stack([b.offsets, b.frames, np.where(b.uniform, b.fps, -1.0), b.durations],
                                 1).astype(np.float32).tobytes()),
            24: c.buffer(b.key_times.astype(np.float32).tobytes()),   # key search of non-uniform clips
            9: c.buffer(skeleton.parents.astype(np.int32).tobytes()),
            11: c.buffer(np.ascontiguousarray(skeleton.inverse_bind.transpose(0, 2, 1)).tobytes()),
            13: c.buffer(skeleton.first_child.astype(np.int32).tobytes()),
            19: c.buffer((skeleton.inherit_mode.astype(np.int32)
                          | ((skeleton.inherit_source.astype(np.int32) + 1) << 2)).tobytes()),
        }
        # morph weights: every clip's tracks (frames, W), sampled and blended per character
        self.W = self.bank.num_morph_weights
        wt = self.bank.morph_weights if self.W else np.zeros(1, np.float32)
        self.buf[25] = c.buffer(np.ascontiguousarray(wt, np.float32).tobytes())
        self.morphs = morphs if (morphs is not None and mesh is not None and skin is not None) else None
        if self.morphs is not None and self.morphs.num_weights != self.W:
            raise DataError(f"the mesh has {self.morphs.num_weights} morph targets, the clips {self.W} weights")
        lay = self.morphs
        self.buf[27] = c.buffer(_vec4(lay.deltas).tobytes() if lay is not None else bytes(16))
        self.buf[29] = c.buffer(lay.vinfo.tobytes() if lay is not None else bytes(16))
        self.V, self.skin_dq = 0, 0
        if mesh is not None and skin is not None:
            self.V = mesh.num_vertices
            self.buf[15] = c.buffer(_vec4(mesh.positions, 1.0).tobytes())
            self.buf[16] = c.buffer(skin.joints.astype(np.int32).tobytes())
            self.buf[17] = c.buffer(skin.weights.astype(np.float32).tobytes())
            self.skin_dq = int(skin.method != "linear")          # Skin.method: DQ share per vertex
            self.buf[30] = c.buffer(np.ascontiguousarray(skin.dq_blend(), np.float32).tobytes())
        self.N = 0
        self.layered = False
        self._layer_bufs = {}
        rest = np.zeros((self.J, 3, 4), np.float32)     # the rest pose as Pose records (layers.comp)
        rest[:, 0, :3] = skeleton.rest_translations
        rest[:, 1] = skeleton.rest_rotations
        rest[:, 2, :3] = skeleton.rest_scales
        rest[:, 2, 3] = 1.0
        self.buf[43] = c.buffer(rest.tobytes())

    def clip_nbytes(self) -> int:
        """Bytes of the GPU buffers holding the clips' poses: the dense frames plus the packed streams
        and their tables (morph weights and key times apart)."""
        return sum(self.buf[k].size for k in (0, 1, 2, 31))

    def _ensure(self, n):
        if n == self.N:
            return
        for k in (4, 5, 6, 7, 8, 10, 12, 14, 18, 26):
            if k in self.buf:
                self.buf[k].release()
        c, J = self.ctx, self.J
        pose_bytes = n * J * 48
        self.buf[4] = c.buffer(reserve=n * 16)
        self.buf[5] = c.buffer(reserve=n * 16)
        self.buf[6] = c.buffer(reserve=pose_bytes)
        self.buf[7] = c.buffer(reserve=pose_bytes)
        self.buf[8] = c.buffer(reserve=pose_bytes)
        self.buf[10] = c.buffer(reserve=n * J * 64)
        self.buf[12] = c.buffer(reserve=n * J * 64)
        self.buf[14] = c.buffer(reserve=n * J * 64)
        if self.V:
            self.buf[18] = c.buffer(reserve=n * self.V * 16)
        self.buf[26] = c.buffer(reserve=max(n * self.W, 1) * 4)
        self.N = n

    def _bind(self):
        for k, b in self.buf.items():
            b.bind_to_storage_buffer(k)

    def _run(self, name, items, local=64, **uniforms):
        prog = self.programs[name]
        for k, v in uniforms.items():
            if k in prog:
                prog[k].value = v
        groups = (items + local - 1) // local
        gy = (groups + 65534) // 65535
        prog.run(group_x=(groups + gy - 1) // gy, group_y=gy)

    def upload_state(self, clip_b, time_b, clip_a=None, time_a=None, factor=None):
        """Per-character state: current clip B at time B; blending characters also clip A / time A / factor."""
        clip_b = np.asarray(clip_b, np.int32)
        n = len(clip_b)
        if clip_b.size and (clip_b.min() < 0 or clip_b.max() >= len(self.bank)):
            raise DataError(f"clip index out of range [0, {len(self.bank)})")
        self._ensure(n)
        blending = np.zeros(n, np.int32) if factor is None else np.ones(n, np.int32)
        if factor is not None and np.ndim(factor) and clip_a is not None:
            blending = (np.asarray(clip_a) >= 0).astype(np.int32)
        sf = np.zeros((n, 4), np.float32)
        si = np.zeros((n, 4), np.int32)
        sf[:, 1] = shader_times(self.bank, clip_b, np.broadcast_to(np.asarray(time_b, np.float64), (n,)))
        si[:, 1] = clip_b
        if factor is not None:
            sf[:, 0] = shader_times(self.bank, np.maximum(np.asarray(clip_a), 0),
                                    np.broadcast_to(np.asarray(time_a, np.float64), (n,)))
            sf[:, 2] = factor
            si[:, 0] = np.maximum(clip_a, 0)
            si[:, 2] = blending
        self.buf[4].write(sf.tobytes())
        self.buf[5].write(si.tobytes())
        self.blending = bool(blending.any())
        self.layered = False

    def upload_layers(self, clip_ids, times, weights, mask_idx, modes, masks, threshold=0.1, morph_weights=None):
        """Per-character layer stacks (see :func:`skelanim.runtime.blend_layers`): clip_ids (N, L) (−1 =
        off), clip-local times (N, L) s, weights (N, L), mask_idx (N, L) into masks (M, J), modes (N, L)
        (0 override, 1 additive), the rest-pose threshold; morph_weights (N, W) already blended (the
        CPU's), or None. The next :meth:`dispatch` evaluates them with ``layers.comp``."""
        ids = np.asarray(clip_ids, np.int64)
        n, L = ids.shape
        w = np.asarray(weights, np.float32)
        on = (ids >= 0) & (w > 0)
        if on.any() and ids[on].max() >= len(self.bank):
            raise DataError(f"clip index out of range [0, {len(self.bank)})")
        m = np.ascontiguousarray(masks, np.float32)
        if m.ndim != 2 or m.shape[1] != self.J:
            raise DataError(f"masks have shape {m.shape}, expected (M, {self.J})")
        self._ensure(n)
        lf = np.zeros((n, L, 4), np.float32)
        lf[..., 0] = shader_times(self.bank, np.where(on, ids, -1), np.broadcast_to(np.asarray(times, np.float64), (n, L)))
        lf[..., 1] = np.where(on, w, 0.0)
        li = np.zeros((n, L, 4), np.int32)
        li[..., 0] = np.where(on, ids, -1)
        li[..., 1] = mask_idx
        li[..., 2] = modes
        for k, data in ((40, lf.tobytes()), (41, li.tobytes()), (42, m.tobytes())):
            b = self._layer_bufs.get(k)
            if b is None or b.size != len(data):
                if b is not None:
                    b.release()
                b = self._layer_bufs[k] = self.ctx.buffer(reserve=len(data))
            b.write(data)
        if self.W:
            if morph_weights is None:
                raise DataError("the clips have morph weights: pass the blended morph_weights (N, W)")
            self.buf[26].write(np.ascontiguousarray(morph_weights, np.float32).tobytes())
        self.num_layers, self.threshold = L, float(max(threshold, 1e-6))
        self.layered = True

    def dispatch(self, orient=True, skin=False):
        """Run the frame's compute shaders on the uploaded state: sampling and blending (or the
        layer stack), local to world, the bones' orientations (``orient``) and the skinning
        matrices; ``skin``: the skinned vertices too (``read_skinned``)."""
        n, J = self.N, self.J
        self._bind()
        u = dict(num_joints=J, num_chars=n)
        if self.layered:                    # a layer stack per character (morph weights uploaded)
            for k, b in self._layer_bufs.items():
                b.bind_to_storage_buffer(k)
            self._run("layers", n * J, num_layers=self.num_layers, threshold=self.threshold, **u)
        else:
            self._run("animation", n * J, **u)
            self.ctx.memory_barrier()
            if self.W:
                self._run("morph_weights", n * self.W, num_weights=self.W, **u)
            if self.blending:
                self._run("blend_animations", n * J, **u)
        self.ctx.memory_barrier()
        self._run("local_to_world", n, inherit_modes=int(self.skeleton.compensates_scale), **u)
        self.ctx.memory_barrier()
        if orient:
            self._run("orient_bones", n * J, leaf_fraction=0.25, leaf_length=0.05, **u)
        if skin and self.V:
            self._run("skin", n * self.V, local=128, num_vertices=self.V, skin_dq=self.skin_dq,
                      num_weights=self.W if self.morphs is not None else 0, **u)
        self.ctx.memory_barrier()

    def finish(self):
        self.ctx.finish()

    def _mats(self, k):
        a = np.frombuffer(self.buf[k].read(), np.float32).reshape(self.N, self.J, 4, 4)
        return a.transpose(0, 1, 3, 2)   # GLSL column-major -> (.., row, col)

    def read_world(self):
        """World matrices (N, J, 4, 4) float32 of the last dispatch."""
        return self._mats(10)

    def read_skinning(self):
        return self._mats(12)

    def read_bones(self):
        return self._mats(14)

    def read_local(self):
        from ..runtime import Pose
        a = np.frombuffer(self.buf[6].read(), np.float32).reshape(self.N, self.J, 3, 4)
        return Pose(a[..., 0, :3].copy(), a[..., 1, :].copy(), a[..., 2, :3].copy())

    def read_morph_weights(self):
        """(N, W) morph weights of every character (None when the clips have none)."""
        if not self.W:
            return None
        return np.frombuffer(self.buf[26].read(), np.float32).reshape(self.N, self.W)

    def read_skinned(self):
        """Skinned vertex positions (N, V, 3) float32 of the last ``dispatch(skin=True)``."""
        return np.frombuffer(self.buf[18].read(), np.float32).reshape(self.N, self.V, 4)[..., :3]

    def release(self):
        for b in list(self.buf.values()) + list(self._layer_bufs.values()):
            b.release()
        for p in self.programs.values():
            p.release()


class GpuAnimator:
    """GPU evaluation of one asset: ``bake`` samples many times of a clip as a batch of characters."""

    def __init__(self, asset):
        self.asset = asset
        from ..runtime.morph import asset_layout
        ms = asset.merged_skin()
        self.mesh, self.skin = ms if ms is not None else (None, None)
        self.pipeline = GpuPipeline(asset.skeleton, asset.clips, self.mesh, self.skin,
                                    morphs=asset_layout(asset), morph_defaults=asset.morph_defaults())

    @classmethod
    def for_asset(cls, asset):
        return cls(asset)

    def bake(self, clip, times, loop=False):
        """World matrices (F, J, 4, 4), skinned vertices (F, V, 3) or None and morph weights (F, W)
        or None of ``clip`` at ``times``."""
        from ..clip import wrap_time
        idx = self.pipeline.bank.index(clip.name)
        t = wrap_time(np.asarray(times, np.float64), clip.duration, loop)
        p = self.pipeline
        p.upload_state(np.full(len(t), idx), t)
        p.dispatch(orient=False, skin=self.mesh is not None)
        world = p.read_world().copy()
        skinned = p.read_skinned().copy() if self.mesh is not None else None
        w = p.read_morph_weights()
        return world, skinned, (None if w is None else w.copy())

    def crowd(self, crowd, orient=True, skin=False):
        """Evaluate a :class:`~skelanim.playback.Crowd`'s current state on the GPU (no time advance)."""
        return run_crowd(self.pipeline, crowd, orient, skin)


def run_crowd(p: GpuPipeline, crowd, orient=True, skin=False):
    """Upload a crowd's per-character state and run the dispatch chain; returns the pipeline. A base
    clip with at most one cross-fade uses the two-clip shaders; user layers (override / additive,
    masked, blend spaces) the layer-stack shader (``layers.comp``), with the morph weights blended on
    the CPU. IK runs after the pose on the CPU only."""
    from ..errors import BackendError
    if crowd._rig is not None and crowd._rig.active():
        raise BackendError("IK runs on the CPU: crowds with IK jobs use --backend cpu")
    st = crowd.crossfade_state()
    w, times = crowd._snapshot()
    # the two-clip shaders are exact for a base clip (and the one faded from) of total weight 1, unmasked
    if st is None or (crowd.masks[crowd.mask_idx[np.arange(crowd.n), crowd.primary]] < 1).any() \
            or (np.abs(w.sum(1) - 1.0) > 1e-6).any():
        p.upload_layers(crowd.clip_ids, times, w, crowd.mask_idx, crowd.modes, crowd.masks, crowd.threshold,
                        morph_weights=crowd.sample_morph_weights((w, times)) if p.W else None)
    else:
        clip_b, time_b, clip_a, time_a, factor, _ = st
        p.upload_state(clip_b, time_b, clip_a, time_a, factor)
    p.dispatch(orient=orient, skin=skin)
    return p
