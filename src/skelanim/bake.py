"""``bake``: world matrices and skinned vertices at given times, as the npz contract other tools read."""
from __future__ import annotations

import numpy as np

from .errors import UsageError
from .memory import check_fits
from .runtime import pose_to_world, skinning_matrices, skin_mesh
from .runtime.morph import apply_morphs, asset_layout, clip_weights

CONTRACT_KEYS = ("times", "joint_names", "parents", "world", "skinned", "clip", "source")
# written besides the contract when the asset has morph targets: (F, W) float64 weights in
# Asset.morph_slices() column order, the ones ``skinned`` was morphed with
EXTRA_KEYS = ("morph_weights",)


def bake_times(clip, fps=None, times=None, duration=None):
    """The bake's sample times in seconds (T,) float64: ``times`` as given; else a uniform grid at
    ``fps`` (default the clip's rate) over ``duration`` (default the clip's); with neither ``fps``
    nor ``duration``, the clip's own key times (its keys, first to last, where they are not a
    uniform grid: a grid at its nominal rate would miss keys and the last pose)."""
    if times is not None:
        t = np.asarray(times, np.float64)
        if t.ndim != 1 or not np.isfinite(t).all():
            raise UsageError("--times must be a list of finite numbers")
        return t
    if _own_keys(clip, fps, duration):
        return np.asarray(clip.frame_times(), np.float64)
    rate = _rate(clip, fps)
    return np.arange(bake_count(clip, fps, times, duration), dtype=np.float64) / rate


def _own_keys(clip, fps, duration):
    return fps is None and duration is None and not clip.uniform


def _rate(clip, fps):
    rate = clip.fps if fps is None else float(fps)
    if not np.isfinite(rate) or rate <= 0:
        raise UsageError(f"--fps must be a positive number, got {fps}")
    return rate


def bake_count(clip, fps=None, times=None, duration=None) -> int:
    """How many times :func:`bake_times` returns, without making them (a huge count is refused
    before anything that size is allocated)."""
    if times is not None:
        return int(np.size(times))
    if _own_keys(clip, fps, duration):
        return clip.num_frames
    rate = _rate(clip, fps)
    d = clip.duration if duration is None else float(duration)
    if not np.isfinite(d) or d < 0:
        raise UsageError(f"--duration must be a finite number >= 0, got {duration}")
    n = np.floor(d * rate + 1e-6) + 1
    return int(min(n, 2 ** 62))


def bake_bytes(num_times, num_joints, num_vertices=0, num_morphs=0) -> int:
    """Estimated peak bytes of a bake: its output (``world`` (T, J, 4, 4) and ``skinned`` (T, V, 3)
    float64, ``morph_weights`` (T, W)) plus the float32 working arrays it is made from (the sampled
    pose, world and skinning matrices, morphed and skinned vertices)."""
    per_time = num_joints * (16 * 8 + 16 * 4 + 16 * 4 + 10 * 4) + num_morphs * (8 + 4)
    if num_vertices:
        per_time += num_vertices * (3 * 8 + 3 * 4 + (3 * 4 if num_morphs else 0))
    return int(num_times) * per_time


def times_past_end(clip, t, loop) -> int:
    """How many of the bake times ``t`` (seconds) lie past the end of ``clip`` when ``loop`` is once
    (they hold its last pose); 0 for repeat and pingpong, which play on."""
    if loop_mode(loop) != loop_mode("once"):
        return 0
    return int(np.count_nonzero(np.asarray(t, np.float64) > clip.duration + 1e-6))


def times_before_start(clip, t, loop) -> int:
    """How many of the bake times ``t`` (seconds) lie before the start of ``clip`` (0 s) when ``loop``
    is once (they hold its first pose); 0 for repeat and pingpong, which wrap them into the clip."""
    if loop_mode(loop) != loop_mode("once"):
        return 0
    return int(np.count_nonzero(np.asarray(t, np.float64) < -1e-6))


def held_times_warnings(clip, t, loop) -> list:
    """What ``skelanim bake`` says of times outside ``clip`` under ``--loop once`` (held, as documented,
    but said, so that a typo in --times or a --duration past the end is not silent): one line for
    the times before its start, one for those past its end; none for repeat and pingpong."""
    n, out = len(t), []
    early, late = times_before_start(clip, t, loop), times_past_end(clip, t, loop)
    if early:
        out.append(f"skelanim: warning: {early} of {n} times are before the start of clip {clip.name!r} (0 s); "
                   f"they hold its first pose (--loop repeat or pingpong wraps them into the clip)")
    if late:
        out.append(f"skelanim: warning: {late} of {n} times are past the end of clip {clip.name!r} "
                   f"({clip.duration:.3f} s); they hold its last pose (--loop repeat or pingpong plays on)")
    return out


def check_cli_times(fps, times, duration=None):
    """What ``skelanim bake`` refuses of ``--fps`` / ``--times`` / ``--duration`` (the file it writes must
    keep the bake contract: times in increasing order; ``--times`` says every time, so neither a rate
    nor a length goes with it); the Python :func:`bake` samples any times, in any order."""
    if times is None:
        return
    if fps is not None:
        raise UsageError("give --fps or --times, not both")
    if duration is not None:
        raise UsageError("give --duration or --times, not both (--times says every time to sample)")
    t = np.asarray(times, np.float64)
    if len(t) > 1 and not np.all(np.diff(t) >= 0):
        k = int(np.argmax(np.diff(t) < 0))
        raise UsageError(f"--times must be in increasing order (the bake contract), but {t[k + 1]:g} "
                         f"follows {t[k]:g}")


def loop_mode(loop):
    """``--loop``: once (hold the last frame; also False), repeat (also True), pingpong (any case,
    with or without a separator), or a :class:`~skelanim.playback.time_controller.LoopMode`."""
    from .playback.time_controller import LoopMode
    if isinstance(loop, LoopMode):
        return loop
    if isinstance(loop, (bool, np.bool_)):
        return LoopMode.REPEAT if loop else LoopMode.ONCE
    key = str(loop).lower().replace("-", "").replace("_", "").replace(" ", "")
    modes = {"once": LoopMode.ONCE, "repeat": LoopMode.REPEAT, "pingpong": LoopMode.PING_PONG}
    if key not in modes:
        raise UsageError(f"unknown loop mode {loop!r} (repeat, once, pingpong)")
    return modes[key]


def bake(asset, clip=None, fps=None, times=None, duration=None, backend="cpu", loop=False, skinning="auto",
         root_motion="keep", root=None, max_memory=None):
    """Return the bake dict (see ``CONTRACT_KEYS``) for one clip of ``asset``.

    ``skinning="auto"`` skins as the source asks (``Skin.method``: linear, dual quaternion, or a
    per-vertex blend of the two); ``"lbs"`` / ``"dqs"`` force linear / dual-quaternion skinning
    (the GPU skin shader does linear, DQ and blended skins as ``Skin.method`` asks; a forced method
    other than the skin's is skinned on the CPU there). Morph targets are applied before
    skinning, with the clip's weights at each time (the meshes' defaults where it animates none).
    ``loop``: once (the default: times before the start or past the end hold the first or last
    frame), repeat or pingpong.
    ``root_motion``: keep (the clip as authored), extract (the root's horizontal travel and heading
    removed: in place) or apply (in place, then placed by the integrated root motion, so a
    repeating walk travels on without a snap back); ``root`` names the root-motion joint.
    A bake whose estimate (:func:`bake_bytes`) is over ``max_memory`` (bytes or ``"8G"``; default
    ``$SKELANIM_MAX_MEMORY``, else half of the available memory: ``skelanim.memory``) is refused
    with a UsageError before anything is sampled."""
    from .playback.time_controller import phase_to_time
    if skinning not in ("auto", "lbs", "dqs"):
        raise UsageError(f"unknown skinning {skinning!r} (auto, lbs, dqs)")
    method = {"lbs": "linear", "dqs": "dual_quaternion", "auto": None}[skinning]
    if skinning == "dqs" and backend != "cpu":
        raise UsageError("dual-quaternion skinning runs on the CPU backend (and in the renderer); use --backend cpu")
    if root_motion not in ("keep", "extract", "apply"):
        raise UsageError(f"unknown root-motion mode {root_motion!r} (keep, extract, apply)")
    mode = loop_mode(loop)
    asset = asset.with_rest_clip()          # a static model bakes its rest pose
    c = asset.clip(clip)
    ms = asset.merged_skin()
    n = bake_count(c, fps, times, duration)
    nv = ms[0].num_vertices if ms is not None else 0
    check_fits(bake_bytes(n, asset.skeleton.num_joints, nv, asset.num_morphs),
               f"baking {n:,} times x {asset.skeleton.num_joints} joints"
               + (f" x {nv:,} skinned vertices" if nv else "") + f" of clip {c.name!r}",
               "sample fewer times (--fps, --duration, --times)", max_memory, asset.where)
    t = bake_times(c, fps, times, duration)
    ct = phase_to_time(t, c.duration, int(mode))        # clip-local times under the loop mode
    sk = asset.skeleton
    place = None
    if root_motion != "keep":
        from .asset import Asset
        from .clip import ClipBank
        from .runtime.root_motion import extract_root_motion, RootMotionBank, planar_matrix, asset_up
        up = asset_up(asset)
        if asset.source == "builtin" and root is None and any(x is c for x in asset.clips):
            # the built-in clips are authored in place: their travel is their own root-motion track
            # (as render and the demo play them; extracting found nothing to apply: the walk stood)
            from .builtin import root_motions
            c_in, rm = c, root_motions(asset)[next(i for i, x in enumerate(asset.clips) if x is c)]
        else:
            c_in, rm = extract_root_motion(sk, c, root=root, up=up)
        if root_motion == "apply":
            y, off = RootMotionBank(ClipBank([c_in]), [rm]).unwrapped(np.zeros(len(t), np.int64), t, int(mode))
            place = planar_matrix(y, off, up)                  # (T, 4, 4) each time's world transform
        asset = Asset(sk, [c_in], asset.meshes, asset.skins, asset.source, asset.meta)   # same skins: ms holds
        c = c_in

    def cpu_skin(world, weights):
        mesh, skin = ms
        pos, lay = mesh.positions, asset_layout(asset)
        if lay is not None:
            pos, _ = apply_morphs(mesh.positions, mesh.normals, lay, weights)
        return skin_mesh(skinning_matrices(sk, np.ascontiguousarray(world, np.float32)), pos, skin, method=method)

    if backend == "gpu":
        from .gpu import GpuAnimator
        world, skinned, weights = GpuAnimator.for_asset(asset).bake(c, ct, loop=False)
        if ms is not None and method is not None and method != ms[1].method:
            skinned = cpu_skin(world, weights)     # a forced method the GPU skin shader was not set up for
    elif backend == "cpu":
        pose = c.sample(ct, loop=False)
        world = pose_to_world(sk, pose)
        weights = clip_weights(c, ct, False, asset.morph_defaults()) if asset.num_morphs else None
        skinned = cpu_skin(world, weights) if ms is not None else None
    else:
        raise UsageError(f"unknown backend {backend!r} (cpu, gpu)")
    if place is not None:
        world = place[:, None] @ np.asarray(world, np.float64)
        if skinned is not None:
            v = np.asarray(skinned, np.float64)
            skinned = np.einsum("tij,tvj->tvi", place[:, :3, :3], v) + place[:, None, :3, 3]
    out = {"times": t, "joint_names": np.array(sk.names, dtype=str), "parents": sk.parents.astype(np.int64),
           "world": np.asarray(world, np.float64), "clip": np.array(c.name), "source": np.array(asset.source)}
    if skinned is not None:
        out["skinned"] = np.asarray(skinned, np.float64)
    if weights is not None:
        out["morph_weights"] = np.asarray(weights, np.float64)
    return out
