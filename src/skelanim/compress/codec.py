"""The encoder: dropped keyframes (Xiao et al. 2006), constant tracks, quaternion packing and
range-reduced variable-bit-rate quantization driven by an object-space error budget.

1. ``xiao_keys`` keeps a subset of frames (``-t`` degrees on bone angles; 0 keeps all).
2. A track within ``constant_eps`` of its first value is stored once.
3. Rotations keep three components; the non-negative fourth is rebuilt (drop-w, smallest-three
   with a per-key index, or the largest component per segment).
4. Animated tracks are range-reduced over the clip (float32) and over segments of 16 keys (8-bit
   min / extent, as ACL does); each (segment, track) gets the fewest bits whose rounding error keeps
   the object-space error under its share of the budget. A global scale on the shares is then
   searched so the *measured* error (ACL's virtual-vertex metric) is just under the budget.
5. ``max_error_cm`` also searches the Xiao threshold and the rotation packing, keeping the smallest.

The parts live in modules of their own: ``keyframes`` (1), ``plan`` (2-4 for one kept-key set and
packing, and the encoding), ``budget_search`` (the search of 4, answered by ``_search``'s evaluator);
this module runs them over the thresholds and packings (``compress_clip``) and reports.
"""
from __future__ import annotations

import numpy as np

from ..asset import Asset
from ..errors import CompressionError
from ..threads import Lane, get_threads
from .error import largest_error, measure_error
from .settings import CompressionSettings
from .clip import OTHERS, CompressedClip  # noqa: F401
# the encoder's parts, importable from here as before the split
from .layout import dense_bytes
from .keyframes import _bone_vectors, keyed_clip, xiao_keys, xiao_keys_reference  # noqa: F401
from .plan import IDENTITY, SEGMENT, SQRT3, _Analysis, _Plan, _rotation_layout  # noqa: F401
from .budget_search import SEED_STEP, SEEDED, SEEDED_STEPS, SEEDED_TOL, _Search, _segment_of_frames  # noqa: F401


AUTO_ORDER = ("drop_w", "segment_largest", "smallest_three")   # the packings ``auto`` tries, in order
STOP_LOSERS = True      # stop a candidate's bisection once it cannot be the smallest (False: run each in full)
# joint-frames of a clip from which an encoding the fast evaluator passed but the real path measures
# just over the budget is repaired (a bit more where it is over, measured again) rather than searched
# again by the reference search, which costs ~20 us per joint-frame and trial and whose answer is
# the smaller: cmu_01_01 at -t 1 (85k joint-frames) repaired in 0.33 s, the same bytes (1.8 s);
# ozz walk (14k) 0.07 s, 0.4 % larger (0.62 s); Fox.glb's clips (450-2075) take the reference
# (0.06-0.09 s, 1-2 % smaller than repaired)
REPAIR_FROM = 5_000


def compress_clip(skeleton, clip, settings: CompressionSettings = CompressionSettings(), fast=True):
    """Returns (CompressedClip, report dict). ``fast=False`` runs the reference search (every trial
    encoded and measured through the real sampler: the same result, many times slower).
    ``settings.unit_cm``: centimetres per unit of the clip, for the budget and the errors; None
    (the default) is 1, a clip in centimetres: give a clip in metres ``unit_cm=100`` (or compress
    its asset with :func:`compress_asset`, which reads the asset's unit)."""
    if settings.unit_cm is None:
        from dataclasses import replace
        settings = replace(settings, unit_cm=1.0)
    clip = clip.to_dense()
    if fast:
        from ..runtime import _kernels
        # the evaluator mirrors the Numba forward kinematics measure_error uses; wait for a background
        # warm-up rather than have it measure with the NumPy path meanwhile
        fast = _kernels.wait()
    if clip.num_joints != skeleton.num_joints:
        raise CompressionError(f"clip {clip.name!r} has {clip.num_joints} joints, skeleton {skeleton.num_joints}")
    _check_search_memory(skeleton)
    analysis = _Analysis(skeleton, clip, settings)
    thresholds = [settings.threshold_deg] if not settings.search_threshold else \
        sorted({settings.threshold_deg, 0.0, 0.05, 0.2})
    if thresholds == [settings.threshold_deg] and settings.threshold_deg > 0 and settings.keep_all_if_smaller:
        # -t never makes a clip larger: every frame kept (within the budget whichever it bounds) is
        # tried after it and wins only when smaller (a tiny clip's key table can cost more than the
        # frames it drops)
        thresholds.append(0.0)
    # smallest-three last: its 2 bits per key and track rarely win, and from the others' answers a
    # bisection soon knows when it cannot (``bound``: the smallest encoding so far)
    packings = list(AUTO_ORDER) if settings.quat_packing == "auto" else [settings.quat_packing]
    # every candidate gets the (cheap) per-segment scale search; only the smallest is refined. With
    # more than one thread, the other thresholds' key sets are found beside the first's searches,
    # each search's plan is built beside the bisection before it, and the last candidate's bisection
    # runs beside the refinement of the smallest so far (which stays the smallest unless that
    # candidate is smaller: then it is refined instead). The same work and results on one thread.
    sets = _key_sets(skeleton, clip, thresholds, settings, analysis)
    # (threshold's index, its tried entry), or (index, thr, keys, target, analysis, packing)
    jobs = _jobs(0, next(sets), packings)
    # the work beside: one job at a time in this order, each run here instead if not begun when
    # wanted (threads.Lane); the other thresholds' key sets are queued behind the first plan built
    # ahead, which the next bisection needs sooner
    lane = Lane()
    find_rest = lambda: [x for i, ks in enumerate(sets, 1) for x in _jobs(i, ks, packings)]   # noqa: E731
    rest = None
    threads = get_threads() > 1
    results, tried = [], []
    prev = None             # the last finished search: its answers seed the next one's bisection
    refined = None          # the search refined beside the last candidate's bisection
    built = {}              # job index -> its search, built ahead
    n = -1
    while True:
        n += 1
        if find_rest is not None and all(len(j) == 2 for j in jobs[n + 1:]):     # is this the last? the rest says
            rest, find_rest = lane.submit(find_rest), None
        if rest is not None and all(len(j) == 2 for j in jobs[n + 1:]):
            jobs += rest.result()
            rest = None
        if n == len(jobs):
            break
        job = jobs[n]
        if len(job) == 2:
            tried.append(job[1])
            continue
        i, thr, keys, target, an, packing = job
        if i and not settings.search_threshold and not results:
            break               # the requested -t has no encoding within the budget: say so below
        bound = min(x[0] for x in results) if results and STOP_LOSERS else None
        nxt = next((m for m in range(n + 1, len(jobs)) if len(jobs[m]) > 2), None)
        if threads and nxt is not None and nxt not in built:      # queued before this one is built
            _, _, k2, t2, a2, p2 = jobs[nxt]
            built[nxt] = lane.submit(_Search, skeleton, t2, k2, settings, a2, p2, fast)
        if find_rest is not None:
            rest, find_rest = lane.submit(find_rest), None
        search = built.pop(n).result() if n in built else _Search(skeleton, target, keys, settings, an, packing, fast)
        if results and settings.refine and threads and nxt is None and rest is None:
            pending = lane.submit(_bisect, search, prev, bound)
            refined = min(results, key=lambda x: x[0])[-1]
            refined.refine(settings.refine)
            r = pending.result()
        else:
            r = _bisect(search, prev, bound)
        if hasattr(search, "final"):
            prev = search
        tried.append({"threshold_deg": thr, "packing": packing, "bytes": None if r is None else r[0]})
        if search.stopped is not None:
            tried[-1].update(skipped=f"at least {search.stopped} bytes after {search.trials} trials",
                             floor_bytes=int(search.stopped))
        if r is not None:
            results.append((r[0], thr, packing, keys, target, an, search))
    for b in built.values():        # a plan built ahead for a candidate not searched: dropped, or let finish
        if not b.cancel():
            try:
                b.result()
            except Exception:  # noqa: BLE001 - not used
                pass
    if rest is not None and not rest.cancel():
        rest.result()
    if not results:
        msg = f"clip {clip.name!r}: no setting meets the {settings.max_error_cm} cm budget"
        if settings.threshold_deg > 0 and not settings.search_threshold:
            e = measure_error(skeleton, clip, keyed_clip(clip, xiao_keys(skeleton, clip, settings.threshold_deg)),
                              settings.unit_cm, settings.shell_cm, analysis.raw_world)["max_cm"]
            msg += f" (the dropped keyframes of -t {settings.threshold_deg:g} alone give {e:.4g} cm: lower -t or raise --max-error)"
        raise CompressionError(msg)
    size, thr, packing, keys, target, an, search = min(results, key=lambda x: x[0])
    if search is not refined:
        search.refine(settings.refine)
    cc = search.plan.encode(search.best[1], search.best[2])
    cc.sample(np.zeros(1), loop=False, cursor=np.zeros(1, np.int64))    # its sampler's tables, built once here
    # the error between keys (a report figure) beside the measurement that decides, when threads allow
    between = _Between(lane, skeleton, clip, cc, settings, BETWEEN_PARTS if threads else 1)
    err = search.measure(cc)
    repaired, replaced = 0, False
    if (err["max_cm"] > settings.max_error_cm and search.ev is not None
            and target.num_frames * target.num_joints >= REPAIR_FROM):
        # the fast evaluator passed a frame the real path measures just over the budget (its edge):
        # a bit more in those segments, measured through the real path
        fixed = search.repair(cc, err)
        if fixed is not None:
            cc, err, repaired = fixed
            replaced = True
    if err["max_cm"] > settings.max_error_cm and search.ev is not None:
        # the fast evaluator and the real sampler disagreed at the budget's edge: the reference search
        search = _Search(skeleton, target, keys, settings, an, packing, fast=False)
        search.bisect()
        search.refine(settings.refine)
        cc, err = search.result()
        fast, replaced = False, True
    if replaced:                    # another encoding than the one measured beside: its figure
        between.result()
        between = _Done(error_between_keys(skeleton, clip, cc, settings))
    cc.meta["threshold_deg"] = float(thr)
    note = {}
    if thr != settings.threshold_deg and not settings.search_threshold:
        dropped = [t["bytes"] for t in tried if t["threshold_deg"] == settings.threshold_deg and t["bytes"]]
        note = {"threshold_requested": float(settings.threshold_deg),
                "threshold_note": f"every frame kept: {size} bytes against "
                                  + (f"{min(dropped)}" if dropped else "more") + " (budget search, before refining)"}
    if target is not clip:      # report the error against the raw clip
        err = measure_error(skeleton, clip, cc, settings.unit_cm, settings.shell_cm, analysis.raw_world)
    between = between.result()
    size = cc.nbytes()
    raw = raw_bytes(clip)
    report = {"clip": clip.name, "frames": clip.num_frames, "keys_kept": int(len(cc.keys)), "joints": clip.num_joints,
              "threshold_deg": cc.meta["threshold_deg"], "packing": cc.meta["packing"],
              "mean_bits": _mean_bits(cc), "bytes": size, "raw_bytes": raw, "ratio": raw / size,
              **{k: v for k, v in err.items() if k != "per_frame"}, "per_frame_error": err["per_frame"],
              "max_cm_between_keys": between["max_cm"],
              "tried": tried, "search": "fast" if fast else "reference", "trials": search.trials,
              "repaired_segments": repaired, **note}
    return cc, report


def _key_sets(skeleton, clip, thresholds, settings, analysis):
    """Per threshold, (thr, (keys, the clip the budget search encodes, its analysis)), or (thr, the
    report's entry) when the threshold is skipped: it keeps the frames of a lower one, or its
    dropped keyframes alone leave no room for quantization."""
    seen = set()
    # a uniform clip's analysis measured at its own frames: the Xiao scan's real bones from those
    bones = {"world": analysis.raw_world} if clip.uniform else {}
    for thr in thresholds:
        keys = xiao_keys(skeleton, clip, thr, bones)
        if keys.tobytes() in seen:          # a threshold that keeps the same frames encodes the same
            yield thr, {"threshold_deg": thr, "packing": None, "bytes": None, "skipped": "same keys as a lower threshold"}
            continue
        seen.add(keys.tobytes())
        # the budget bounds the total error, or (with -t alone) the quantization error on top of the
        # dropped keyframes: then the target is the clip rebuilt from its kept keys
        target, an = clip, analysis
        if len(keys) < clip.num_frames:
            target = keyed_clip(clip, keys)
            if settings.budget_includes_keys:
                # the dropped keyframes alone must leave room for quantization: else skip this threshold
                e, every = _keys_alone_error(skeleton, clip, target, keys, settings, analysis.raw_world,
                                             0.5 * settings.max_error_cm)
                if e["max_cm"] > 0.5 * settings.max_error_cm:
                    yield thr, {"threshold_deg": thr, "packing": None, "bytes": None,
                                "skipped": f"keyframes alone {'' if every else '>= '}{e['max_cm']:.4g} cm"}
                    continue
                target = clip
            else:
                an = _Analysis(skeleton, target, settings)
        yield thr, (keys, target, an)


def _jobs(i, key_set, packings):
    """The candidates of threshold i: (i, its tried entry) when skipped, else (i, thr, keys, target,
    analysis, packing) per packing."""
    thr, cand = key_set
    return [(i, cand)] if isinstance(cand, dict) else [(i, thr, *cand, p) for p in packings]


def _bisect(search, prev, bound):
    """The bisection's best (or None) of one candidate, seeded from ``prev`` (a finished search)
    when there is one, stopped once it cannot reach ``bound`` bytes."""
    if SEEDED and prev is not None:
        return search.bisect(steps=SEEDED_STEPS, seed=search.seed_from(prev), tol=SEEDED_TOL, bound=bound)
    return search.bisect(tol=SEEDED_TOL if SEEDED else None, bound=bound)


BETWEEN_PARTS = 4      # parts of the probe times the error between keys is measured in, with threads


class _Between:
    """:func:`error_between_keys` in ``parts`` runs over the probe times, queued in ``lane`` (beside
    the measurement that decides); ``.result()`` takes the parts not begun from the last one (the
    lane runs them from the first), so the caller, once its measurement ends, shares the rest. The
    same figure: the largest of the parts' largest errors."""

    def __init__(self, lane, skeleton, clip, cc, settings, parts):
        t = probe_times(clip)
        self.parts = [lane.submit(error_between_keys, skeleton, clip, cc, settings, p)
                      for p in np.array_split(t, max(1, min(parts, len(t))))]

    def result(self):
        return {"max_cm": max(p.result()["max_cm"] for p in reversed(self.parts))}


class _Done:
    def __init__(self, value):
        self.value = value

    def result(self):
        return self.value


def _keys_alone_error(skeleton, clip, keyed, keys, settings, raw_world, limit):
    """(``measure_error`` of the clip rebuilt from its kept keys, True), or, when a sample of its
    dropped frames (every 8th) is already over ``limit`` cm, (the error at those frames, False): the
    full measurement's at those frames (each frame is sampled and measured alone), so its maximum is
    at most the full one's."""
    dropped = np.setdiff1d(np.arange(clip.num_frames), keys)[::8]
    if len(dropped) and len(dropped) * 4 < clip.num_frames:
        t = clip.frame_times()[dropped]
        e = measure_error(skeleton, _AtTimes(clip, t), _AtTimes(keyed, t), settings.unit_cm, settings.shell_cm,
                          raw_world[dropped])
        if e["max_cm"] > limit:
            return e, False
    return measure_error(skeleton, clip, keyed, settings.unit_cm, settings.shell_cm, raw_world), True


def raw_bytes(clip):
    """Bytes of the clip stored dense: 40 per joint and key (T, R, S as float32), plus its key times
    (float64) and morph weights (float32) when it has them."""
    mw = getattr(clip, "morph_weights", None)
    return dense_bytes(clip.num_joints, clip.num_frames, getattr(clip, "times", None) is not None,
                       0 if mw is None else np.size(mw))


class _AtTimes:
    """A clip seen at other times: ``measure_error`` measures at ``frame_times()``. A compressed
    clip is sampled with a cursor of its own (not the clip's: another thread may sample it too)."""

    def __init__(self, clip, times):
        self.clip, self.times = clip, times

    def frame_times(self):
        return self.times

    def sample(self, times, loop=False):
        if isinstance(self.clip, CompressedClip):
            return self.clip.sample(times, loop=loop, cursor=np.zeros(len(times), np.int64))
        return self.clip.sample(times, loop=loop)


def probe_times(clip, n_random=64, seed=0):
    """Times between the source keys: every midpoint between two keys at different times, and
    seeded random times over the clip."""
    kt = clip.frame_times()
    mid = ((kt[1:] + kt[:-1]) / 2)[kt[1:] > kt[:-1]]
    rnd = np.random.default_rng(seed).uniform(0, clip.duration, n_random if clip.duration > 0 else 0)
    return np.sort(np.concatenate([mid, rnd]))


def error_between_keys(skeleton, raw_clip, lossy_clip, settings, times=None):
    """The error metric at :func:`probe_times` (between the source keys) instead of at them
    (``times``: at those of them only)."""
    t = probe_times(raw_clip) if times is None else np.asarray(times, float)
    if not len(t):
        return {"max_cm": 0.0}
    return {"max_cm": largest_error(skeleton, _AtTimes(raw_clip, t).sample(t), _AtTimes(lossy_clip, t).sample(t),
                                    settings.unit_cm, settings.shell_cm)}


def _mean_bits(cc):
    bits, w = [], []
    for kind in ("t", "r", "s"):
        b = cc.bits(kind).astype(float)
        if b.size:
            nf = np.diff(np.asarray(cc.data["seg_starts"], np.int64))[:, None]
            bits.append((b * nf).sum()); w.append((np.ones_like(b) * nf).sum())
    return float(sum(bits) / sum(w)) if w else 0.0


SEARCH_MEMORY = 2 << 30      # bytes the search's joint tables may take (the reliability contract's 2 GB)


def _check_search_memory(skeleton):
    """A CompressionError before the search when its joint tables would not fit: the search keeps
    (J, J) tables (which joints lie below which, and what follows from them: 65-75 bytes per pair of
    joints measured on chains of 2,000 and 4,000) and every joint's subtree (8 bytes per joint and
    ancestor), so a 10,000-deep chain took 7 GB and 100,000 joints more than 8. Real rigs (a few
    hundred joints) take a few MB."""
    J = skeleton.num_joints
    depth = np.zeros(J, np.int64)
    p = np.asarray(skeleton.parents)
    for lv in skeleton.levels[1:]:
        depth[lv] = depth[p[lv]] + 1
    need = 72 * J * J + 8 * int((depth + 1).sum())
    if need > SEARCH_MEMORY:
        raise CompressionError(f"a skeleton of {J} joints (depth {int(depth.max()) + 1}) needs about {need / 2**30:.1f} "
                               f"GiB to compress; at most {SEARCH_MEMORY / 2**30:.0f} GiB (a few thousand joints)")


def compress_asset(asset: Asset, settings: CompressionSettings = CompressionSettings(), progress=None):
    """(the asset with every clip compressed, a report per clip): :func:`compress_clip` of each clip,
    the budget in centimetres of the asset's own unit (``settings.unit_cm`` None: ``asset.meta
    ["unit_cm"]``, as the CLI reads it; the built-in character and glTF files are in metres).
    ``progress``: a callable given a status line per clip."""
    settings = settings.for_asset(asset)
    clips, reports = [], []
    if progress and asset.clips and not _encoder_cached():
        progress("compiling the encoder's kernels: the first compression on this machine takes a minute or two "
                 "(once; `skelanim warmup` compiles them ahead of time)")
    for i, c in enumerate(asset.clips):
        if progress:
            progress(f"compressing clip {i + 1}/{len(asset.clips)} {c.name!r} ({c.num_frames} frames)")
        cc, rep = compress_clip(asset.skeleton, c, settings)
        clips.append(cc)
        reports.append(rep)
    return Asset(asset.skeleton, clips, asset.meshes, asset.skins, asset.source, dict(asset.meta),
                 user_chunks=list(asset.user_chunks)), reports


def _encoder_cached() -> bool:
    """Whether the encoder's search kernels are in the on-disk cache (else the first compression
    compiles them: ~1 minute on a 2-core machine; ``skelanim warmup`` does it ahead of time)."""
    try:
        from .. import _jit
        from . import _reach, _refine_kernels, _trial_kernels  # noqa: F401  (imported: their cache keys)
        from ..runtime import _kernels
        if not _kernels.available():
            return True                    # no Numba: nothing to compile
        return all(_jit.cached(m.__name__) for m in (_trial_kernels, _refine_kernels, _reach))
    except Exception:  # noqa: BLE001 - a notice only
        return True
