"""Retargeting: put one character's clips on another character's skeleton.

Method (see docs/retargeting.md):

1. **Joint map** target joint -> source joint: an explicit map first (``{"target": "source"}``),
   then identical names when the two rigs share most names, then *roles* (hips, spine, chest,
   neck, head, and per side shoulder, upper arm, forearm, hand, upper leg, lower leg, foot, toe)
   recognized from the common conventions (Mixamo ``mixamorig:*``, CMU/BVH ``Hips/LeftUpLeg``,
   UE mannequin ``thigh_l/calf_l``, Rigify/Blender ``thigh.L``, Reallusion ``CC_Base_L_Thigh``,
   the built-in character), then fuzzy name matching (difflib) of what is left, on the same side.
   :func:`match_joints` returns the map and a report of how each pair matched.
2. **Chains**: an unmapped target joint between a mapped joint and its one mapped descendant (the
   spine chain's inner joints, which are never name-matched, a second neck joint, a hip helper) is
   driven from the source path between the two: one to one in order when both chains have as many
   joints, otherwise from the point at the same fraction of the chain's rest length, its world
   rotation change slerped between the two source joints around it (:func:`chain_joints`). So a
   3-joint spine on a 5-joint one spreads the rotation along it and the chest keeps the source's.
3. **Rest alignment**: both rigs are normalized to metres, +Y up. Per driven joint, the source's
   world rotation change from its rest, ``D = Q_src(t) · Q_src_rest⁻¹``, is applied to the target's
   rest world rotation after aligning it to the source's rest bone: ``Q_tgt(t) = A · D · A⁻¹ · C ·
   Q_tgt_rest``, ``A`` turning the source's facing onto the target's about +Y (each rig's facing
   snapped to the nearest axis within 20 degrees: :func:`_facing`). ``C`` (see
   :func:`_alignments`) swings the target bone (joint -> its mapped child) onto the source's bone
   direction (so a T-pose source on an A-pose target drives the arms from where the source's are)
   and twists it about the bone so that the bend plane at the child (or at the joint) matches the
   source's, where both rests bend there by 15 degrees or more (rolled rest bones: arm twist); a
   joint with no mapped descendant (hand, head, toe) takes its parent's ``C``; hips and chest
   (several mapped children) turn about +Y only, from the target's facing there onto the source's.
   Unmapped target joints keep their rest local transform.
4. **Root**: the target hips' world position is its rest position plus the source hips'
   horizontal displacement, and its height over the floor (y = 0) the source's, both scaled by the
   ratio of the hips' heights with straight legs (:func:`_leg_height`); then one height shift per
   clip puts the target's lowest foot, toe or joint below a foot over the clip where the source's
   is (scaled), so the feet touch the floor whatever the leg proportions. ``ik_feet`` adds two-bone IK per leg
   (:mod:`skelanim.runtime.ik`): the ankles where the source's are relative to the hips, scaled.

Limits: a roll is only aligned where a bend shows it (straight limbs in both rests: swing only);
joints that inherit scale in non-normal ways are treated as normal; scale animation and morph
weights are not carried over.
"""
from __future__ import annotations

import numpy as np

from .errors import DataError, UsageError
from .joint_map import (  # noqa: F401  (the joint map's API, importable from here as before the split)
    _SIDES, _ancestors, _chain_child, _descendants, _kids, _roles, _toward, chain_joints, joint_role, load_map,
    match_joints,
)

__all__ = ["match_joints", "retarget", "joint_role", "load_map", "chain_joints"]


def _carrier(ts, pairs):
    """(joint, hips) when the target's upper legs do not hang below its hips (RobotExpressive: Body
    holds Hips and both upper legs): the lowest joint above the hips and the legs, unmapped and
    not a root of more than the body, then carries the source hips' motion with the hips (the legs
    stayed where they stood while the hips walked 5.9 m); else None."""
    r = _roles(ts)
    hips = r.get("hips")
    legs = [r.get(f"{s}_upleg") for s in _SIDES]
    if hips is None or hips not in pairs or any(j is None or j not in pairs for j in legs):
        return None
    if all(hips in _ancestors(ts, j) for j in legs):
        return None
    common = set(_ancestors(ts, hips))
    for j in legs:
        common &= set(_ancestors(ts, j))
    if not common:
        return None
    c = max(common, key=lambda k: len(_ancestors(ts, k)))      # the lowest
    return (c, hips) if c not in pairs else None


def _detached(ss, ts, pairs, chain):
    """{target joint: the target joint its bone hangs from} for mapped joints under an undriven
    parent whose source parent's match (the nearest mapped source ancestor, through any target joint
    mapped to it) is not their ancestor in the target: an IK rig's foot under the root
    (RobotExpressive's Foot.L), which otherwise stayed where it stood while the leg walked (a 1.4 m
    gap to its shin). A joint under a driven parent keeps the target's own hierarchy. In level order."""
    by_source = {}
    for t, s in pairs.items():
        by_source.setdefault(s, []).append(t)
    out = {}
    for j in sorted(pairs, key=lambda k: len(_ancestors(ts, k))):
        p = int(ts.parents[j])
        if p >= 0 and (p in pairs or p in chain):   # hangs from a driven joint: the target's own anatomy
            continue
        up = next((a for a in _ancestors(ss, pairs[j]) if a in by_source), None)
        if up is None:
            continue
        anc = set(_ancestors(ts, j))
        cands = by_source[up]
        if any(c in anc for c in cands):
            continue
        out[j] = max(cands, key=lambda k: len(_ancestors(ts, k)))      # (the lowest, if several)
    return out


def _warn_body_plans(ss, ts, pairs, ps_rest, pt_rest, where):
    """A warning when the two rigs' spines (hips to neck, in their rests) lean from up by more than
    45 degrees apart: a biped onto a quadruped (the Fox: 79 degrees from up) stands it up on its
    hind legs."""
    import warnings
    r = _roles(ts)
    hips = r.get("hips")
    top = next((r[k] for k in ("neck", "head", "chest") if r.get(k) in pairs), None)
    if hips is None or hips not in pairs or top is None:
        return
    dt, ds = pt_rest[top] - pt_rest[hips], ps_rest[pairs[top]] - ps_rest[pairs[hips]]
    nt, ns = np.linalg.norm(dt), np.linalg.norm(ds)
    if nt < 1e-9 or ns < 1e-9:
        return
    ang = np.degrees(np.arccos(np.clip(abs(dt[1]) / nt, 0, 1))) - np.degrees(np.arccos(np.clip(abs(ds[1]) / ns, 0, 1)))
    if abs(ang) > 45:
        warnings.warn(f"{where}: the rigs' spines point {abs(ang):.0f} degrees apart from up in their rest "
                      f"poses (a biped onto a quadruped?): the result takes the source's body plan (a "
                      f"quadruped stands up on its hind legs); a --map of the legs alone keeps the target's",
                      stacklevel=3)


# ------------------------------------------------------------------------------- quaternion helpers
def _qmul(a, b):
    ax, ay, az, aw = np.moveaxis(a, -1, 0)
    bx, by, bz, bw = np.moveaxis(b, -1, 0)
    return np.stack([aw * bx + ax * bw + ay * bz - az * by, aw * by - ax * bz + ay * bw + az * bx,
                     aw * bz + ax * by - ay * bx + az * bw, aw * bw - ax * bx - ay * by - az * bz], -1)


def _qconj(q):
    return q * np.array([-1.0, -1.0, -1.0, 1.0])


def _swing(u, v):
    """Shortest rotation (4,) taking direction u onto v."""
    u = u / max(np.linalg.norm(u), 1e-12); v = v / max(np.linalg.norm(v), 1e-12)
    c = float(np.dot(u, v))
    if c < -1 + 1e-9:
        ax = np.cross(u, [1.0, 0, 0])
        if np.linalg.norm(ax) < 1e-6:
            ax = np.cross(u, [0, 1.0, 0])
        ax /= np.linalg.norm(ax)
        return np.array([*ax, 0.0])
    q = np.array([*np.cross(u, v), 1.0 + c])
    return q / np.linalg.norm(q)


def _yaw(u, v):
    """Rotation about +Y taking horizontal direction u onto v."""
    u = np.array([u[0], 0, u[2]]); v = np.array([v[0], 0, v[2]])
    if np.linalg.norm(u) < 1e-9 or np.linalg.norm(v) < 1e-9:
        return np.array([0, 0, 0, 1.0])
    return _swing(u, v)


def _world_rt(sk, T, R, S):
    from .math import mat_to_trs
    from .runtime import Pose, pose_to_world
    W = pose_to_world(sk, Pose(T.astype(np.float32), R.astype(np.float32), S.astype(np.float32))).astype(np.float64)
    _, q, _ = mat_to_trs(W)
    return W[..., :3, 3], np.asarray(q, np.float64)


def _facing(sk, pos):
    """The rig's forward direction (horizontal, unit) in a pose ``pos`` (J, 3): up x (left -> right)
    from the upper legs, the upper arms and the shoulders (the mean of those present), taken as the
    nearest of +-X, +-Z when within ``_SNAP_DEG`` of it (authoring tools face a character along an
    axis; a rest pose with a twisted pelvis or a lifted leg does not turn the motion: ozz's Biped
    rest has its pelvis 13.9 degrees off and its shoulders 2 degrees off); None without a left and
    right pair."""
    r = _roles(sk)
    acc = np.zeros(3)
    for a, b in (("l_upleg", "r_upleg"), ("l_upperarm", "r_upperarm"), ("l_shoulder", "r_shoulder")):
        if a in r and b in r:
            f = _horizontal(np.cross([0.0, 1.0, 0.0], pos[r[b]] - pos[r[a]]))
            if f is not None:
                acc += f
    f = _horizontal(acc)
    if f is None:
        return None
    k = int(np.argmax(np.abs(f)))
    axis = np.zeros(3)
    axis[k] = np.sign(f[k])
    return axis if np.degrees(np.arccos(min(1.0, abs(f[k])))) <= _SNAP_DEG else f


_SNAP_DEG = 20.0


def _horizontal(v):
    """``v`` with y = 0, as a unit vector, or None when it has no horizontal part."""
    h = np.array([v[0], 0.0, v[2]], np.float64)
    n = np.linalg.norm(h)
    return h / n if n > 1e-9 else None


def _sided_pair(sk, j, mapped):
    """A left / right pair of joints of one role among the nearest mapped descendants of joint j
    (the upper legs below the hips, the shoulders or upper arms below the chest), or None."""
    kids = _kids(sk)
    frontier, found = kids[j], []
    while frontier and not found:
        found = [k for k in frontier if k in mapped]
        frontier = [c for f in frontier if f not in mapped for c in kids[f]]
    by_role = {joint_role(sk.names[k]): k for k in found}
    for role in ("upleg", "shoulder", "upperarm"):
        if f"l_{role}" in by_role and f"r_{role}" in by_role:
            return by_role[f"l_{role}"], by_role[f"r_{role}"]
    return None


def _leg_height(sk, pos, legs, ground):
    """The hips' height over the floor with straight vertical legs, from a rest pose ``pos`` (J, 3):
    the drop from the hips to the upper leg, plus the thigh and the shin (bone lengths), plus the
    ankle's height over ``ground``, each the mean (the ankle's the least) over the ``legs``
    [(hips, upper leg, knee, ankle), ...]; None without a leg. A rest pose's own hip height is not
    that where the legs are splayed (CMU's rest: 20 degrees; the root scale came out 6.5 % large
    and the target's feet slid) or one is lifted (ozz's Biped)."""
    if not legs:
        return None
    drop = np.mean([pos[h, 1] - pos[u, 1] for h, u, _, _ in legs])
    bones = np.mean([np.linalg.norm(pos[k] - pos[u]) + np.linalg.norm(pos[a] - pos[k]) for _, u, k, a in legs])
    ankle = min(pos[a, 1] - ground for *_, a in legs)
    h = float(drop + bones + max(ankle, 0.0))
    return h if h > 1e-9 else None


def retarget(source, target, mapping=None, clips=None, report=None, ik_feet=False):
    """A copy of ``target`` (an Asset, normalized to metres, +Y up) with ``source``'s clips
    (all, or the names in ``clips``) retargeted onto its skeleton (see the module docstring).
    ``mapping`` {target joint: source joint} overrides the automatic map; ``report`` (a list) is
    filled with :func:`match_joints`' rows. ``ik_feet``: afterwards, two-bone IK
    (:func:`skelanim.runtime.ik.two_bone_ik`) on each leg puts the target's ankle where the source's
    is relative to the hips (scaled), the knee kept in its plane and the foot's world rotation kept."""
    import warnings
    from .asset import Asset
    from .clip import Clip
    from .units import normalize_asset
    for what, x in (("source", source), ("target", target)):
        if not isinstance(x, Asset):
            raise UsageError(f"retarget: the {what} must be an Asset (skelanim.load(path)), got {type(x).__name__}")
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        src = normalize_asset(source, "m", "y")
        tgt = normalize_asset(target, "m", "y")
    ss, ts = src.skeleton, tgt.skeleton
    if report is not None and not callable(getattr(report, "extend", None)):
        raise UsageError(f"retarget: report must be a list (it is filled with the joint map's rows), "
                         f"got {type(report).__name__}")
    pairs, rows = match_joints(ss, ts, mapping)
    carrier = _carrier(ts, pairs)
    if carrier is not None:                        # the legs hang off a joint above the hips
        c, h = carrier
        pairs[c] = pairs[h]
        rows[c].update(source=ss.names[pairs[h]], how="carrier")
    if report is not None:
        report.extend(rows)
    if not pairs:
        names = ", ".join(repr(n) for n in ss.names[:3]) + (", ..." if ss.num_joints > 3 else "")
        raise DataError(f"none of its {ss.num_joints} joints ({names}) matches a joint of "
                        f"{target.source or 'the target'} by name or rig convention; give a joint map: "
                        "--map MAP.json, {\"target joint\": \"source joint\", ...}", source.where)
    # rest poses in world space
    one = lambda a: a[None].astype(np.float64)
    ps_rest, qs_rest = _world_rt(ss, one(ss.rest_translations), one(ss.rest_rotations), one(ss.rest_scales))
    pt_rest, qt_rest = _world_rt(ts, one(ts.rest_translations), one(ts.rest_rotations), one(ts.rest_scales))
    ps_rest, qs_rest, pt_rest, qt_rest = ps_rest[0], qs_rest[0], pt_rest[0], qt_rest[0]
    fs, ft = _facing(ss, ps_rest), _facing(ts, pt_rest)
    A = _yaw(fs, ft) if fs is not None and ft is not None else np.array([0, 0, 0, 1.0])
    chain = chain_joints(ss, ts, pairs)           # unmapped joints inside a chain: interpolated
    detached = _detached(ss, ts, pairs, chain)
    corr = _alignments(ss, ts, pairs, chain, ps_rest, pt_rest, A, {a: j for j, a in detached.items()})
    align = {j: _qmul(q, qt_rest[j]) for j, q in corr.items()}
    roles_t = _roles(ts)
    roots_t = [j for j in pairs if not any(p in pairs for p in _ancestors(ts, j))]
    hip_t = carrier[0] if carrier is not None else roles_t.get("hips", roots_t[0] if roots_t else None)
    if hip_t not in pairs:
        hip_t = min(pairs)
    hip_s = pairs[hip_t]
    # ground: the lowest mapped rest joint (control rigs and end sites elsewhere do not count)
    ground_s = ps_rest[list(pairs.values()), 1].min(); ground_t = pt_rest[list(pairs), 1].min()
    # the scale of the root's motion: the ratio of the hips' heights with straight legs (mapped legs
    # only, the same legs in both rigs), else of the rest hips' heights, else of the rigs' heights
    legs_t = [js for js in ([hip_t] + [roles_t.get(f"{side}_{r}") for r in ("upleg", "leg", "foot")]
                            for side in _SIDES) if all(j is not None and j in pairs for j in js)]
    hs = _leg_height(ss, ps_rest, [tuple(pairs[j] for j in js) for js in legs_t], ground_s)
    ht = _leg_height(ts, pt_rest, legs_t, ground_t)
    if hs is None or ht is None:
        hs, ht = ps_rest[hip_s, 1] - ground_s, pt_rest[hip_t, 1] - ground_t
    ratio = ht / hs if hs > 1e-9 and ht > 1e-9 else ts.height() / ss.height()
    _warn_body_plans(ss, ts, pairs, ps_rest, pt_rest, source.where)
    # the joints the floor contact measures (every joint below a mapped foot counts, mapped or not: a
    # toe or a toe's end keeps its rest transform under a foot that moves, and went 8-10 cm under the
    # floor on ozz's Biped), in the target and the source
    feet = [j for r, j in roles_t.items() if r.split("_")[-1] in ("foot", "toe") and j in pairs]
    low_t = sorted(set(feet) | {k for f in feet for k in _descendants(ts, f)})
    low_s = sorted({pairs[j] for j in feet} | {k for f in feet for k in _descendants(ss, pairs[f])})
    shifted = [j for j in detached if hip_t not in _ancestors(ts, j)]   # floor shift: not below the hips
    rest_w = ts.rest_world().astype(np.float64)
    detached_offset = {j: np.linalg.inv(rest_w[a]) @ np.r_[rest_w[j, :3, 3], 1.0] for j, a in detached.items()}
    # names or indices (``--clip 1``), as everywhere; an unknown name is refused, naming the closest
    wanted = {src.clip(n).name for n in clips} if clips else None
    out_clips = []
    for c in src.clips:
        if wanted is not None and c.name not in wanted:
            continue
        d = c.to_dense()
        ps, qs = _world_rt(ss, d.translations, d.rotations, d.scales)
        F = d.num_frames
        J = ts.num_joints
        T = np.broadcast_to(ts.rest_translations, (F, J, 3)).astype(np.float64).copy()
        R = np.broadcast_to(ts.rest_rotations, (F, J, 4)).astype(np.float64).copy()
        S = np.broadcast_to(ts.rest_scales, (F, J, 3)).astype(np.float64).copy()
        Wq = np.zeros((F, J, 4)); Wm = np.zeros((F, J, 4, 4))
        from .math import trs_to_mat
        Ds = _qmul(qs, _qconj(qs_rest)[None])      # (F, Js, 4) each source joint's world change from rest
        for level in ts.levels:
            for j in level.tolist():
                p = int(ts.parents[j])
                pq = Wq[:, p] if p >= 0 else np.array([0, 0, 0, 1.0])
                pm = Wm[:, p] if p >= 0 else np.eye(4)
                if j in align:
                    if j in pairs:
                        sj = pairs[j]
                        D = Ds[:, sj]
                    else:                          # inside a chain: the rotation spread along it
                        path, i, f = chain[j]
                        D = _chain_slerp(Ds[:, path[i]], Ds[:, path[i + 1]], f)
                    D = _qmul(_qmul(A, D), _qconj(A))
                    qw = _qmul(D, align[j])
                    R[:, j] = _qmul(_qconj(np.broadcast_to(pq, qw.shape)), qw)
                    if j == hip_t:
                        pos = pt_rest[j] + _qrot(A, ps[:, sj] - ps_rest[sj]) * ratio
                        # height over the floor (y = 0 in both), scaled: a BVH rest pose has its
                        # hips at 0 and its feet below, so rest heights are no reference
                        pos[:, 1] = ps[:, sj, 1] * ratio
                        inv = np.linalg.inv(pm) if p >= 0 else np.broadcast_to(np.eye(4), (F, 4, 4))
                        hip_inv = inv
                        T[:, j] = (inv[..., :3, :3] @ pos[..., None])[..., 0] + inv[..., :3, 3]
                    Wq[:, j] = _qmul(np.broadcast_to(pq, qw.shape), R[:, j])
                else:
                    Wq[:, j] = _qmul(np.broadcast_to(pq, (F, 4)), R[:, j])
                Wm[:, j] = pm @ trs_to_mat(T[:, j], R[:, j], S[:, j])
        # joints that hang elsewhere than their bone's parent (an IK rig's feet under the root):
        # where their bone's end is in the rest pose, carried by it
        for j, a in detached.items():
            want = Wm[:, a] @ detached_offset[j]
            p = int(ts.parents[j])
            inv = np.linalg.inv(Wm[:, p]) if p >= 0 else np.broadcast_to(np.eye(4), (F, 4, 4))
            T[:, j] = (inv @ want[..., None])[..., :3, 0]
            for k in [j] + _descendants(ts, j):
                pk = int(ts.parents[k])
                Wm[:, k] = (Wm[:, pk] if pk >= 0 else np.eye(4)) @ trs_to_mat(T[:, k], R[:, k], S[:, k])
        # floor contact: shift the hips (one height for the whole clip) so that the target's
        # lowest foot / toe height over the clip is the source's, scaled (leg proportions differ)
        if feet and hip_t is not None:
            delta = ps[:, low_s, 1].min() * ratio - Wm[:, low_t, 1, 3].min()
            T[:, hip_t] += (hip_inv[..., :3, :3] @ np.array([0.0, delta, 0.0]))
            for j in shifted:
                p = int(ts.parents[j])
                rot = np.linalg.inv(Wm[:, p, :3, :3]) if p >= 0 else np.eye(3)
                T[:, j] += rot @ np.array([0.0, delta, 0.0])
        if ik_feet:
            _fix_feet(ts, T, R, S, Wq, pairs, ps, hip_t, A, ratio)
        out_clips.append(Clip(d.name, d.fps, T, R, S, d.times))
    if not out_clips:
        raise DataError(f"no clip named {', '.join(clips)} in the source", source.where)
    meta = dict(tgt.meta)
    meta["retargeted_from"] = source.source
    meta["retarget_root_scale"] = round(float(ratio), 6)     # the target's travel per unit of the source's
    names = {c.name for c in out_clips}          # timed events / user curves follow their clips
    tracks = {n: tr for n, tr in (getattr(source, "tracks", None) or {}).items() if n in names}
    # errors about the result's clips name the file they came from (its mesh stays the target's source)
    return Asset(ts, out_clips, tgt.meshes, tgt.skins, tgt.source, meta, tracks=tracks, origin=source.where or "")


def _fix_feet(ts, T, R, S, Wq, pairs, ps, hip_t, A, ratio):
    """Two-bone IK per leg, in place on the target clip arrays (F, J, ...)."""
    from .runtime import Pose, pose_to_world
    from .runtime.ik import two_bone_ik
    roles = _roles(ts)
    f32 = lambda x: np.ascontiguousarray(x, np.float32)
    for side in ("l", "r"):
        js = [roles.get(f"{side}_{r}") for r in ("upleg", "leg", "foot")]
        if any(j is None or j not in pairs for j in js) or hip_t is None:
            continue
        up, knee, foot = js
        W = pose_to_world(ts, Pose(f32(T), f32(R), f32(S))).astype(np.float64)
        goal = W[:, hip_t, :3, 3] + _qrot(A, ps[:, pairs[foot]] - ps[:, pairs[hip_t]]) * ratio
        s, m, e = W[:, up, :3, 3], W[:, knee, :3, 3], W[:, foot, :3, 3]
        pole = m - (s + e) / 2
        k_s, k_m, _ = two_bone_ik(W, up, knee, foot, goal, pole)
        R[:, up] = _qmul(R[:, up], k_s)
        R[:, knee] = _qmul(R[:, knee], k_m)
        W = pose_to_world(ts, Pose(f32(T), f32(R), f32(S))).astype(np.float64)
        from .math import mat_to_trs
        _, kq, _ = mat_to_trs(W[:, knee])
        R[:, foot] = _qmul(_qconj(np.asarray(kq, np.float64)), Wq[:, foot])   # the foot keeps its world rotation


_BENT = np.sin(np.radians(15.0))      # a bend defines a roll reference when it is at least 15 degrees


def _chain_slerp(a, b, f):
    """(F, 4): the rotation a fraction ``f`` of the way from ``a`` to ``b`` (F, 4) at every frame, the
    turn between them kept continuous over the frames rather than the shortest at each: a head turned
    past 180 degrees from the chest flipped a chain joint between them by 163 degrees from one key to
    the next (RobotExpressive's dance onto CMU's Neck1)."""
    rel = _qmul(_qconj(a), b)
    rel = rel * np.where(rel[:1, 3:] < 0, -1.0, 1.0)            # the first frame: the short way
    flip = np.sum(rel[1:] * rel[:-1], axis=-1) < 0               # then each frame nearest the one before
    sign = np.r_[1.0, np.cumprod(np.where(flip, -1.0, 1.0))][:, None]
    rel = rel * sign
    v = np.linalg.norm(rel[:, :3], axis=-1)
    th = 2.0 * np.arctan2(v, rel[:, 3])                          # in [0, 2 pi): past pi where it turned on
    axis = np.where(v[:, None] > 1e-12, rel[:, :3] / np.where(v > 1e-12, v, 1.0)[:, None], 0.0)
    part = np.concatenate([axis * np.sin(f * th / 2)[:, None], np.cos(f * th / 2)[:, None]], -1)
    return _qmul(a, part)


def _bent(u, v):
    nu, nv = np.linalg.norm(u), np.linalg.norm(v)
    return nu > 1e-12 and nv > 1e-12 and np.linalg.norm(np.cross(u, v)) >= _BENT * nu * nv


def _twist(axis, a, b):
    """Rotation about ``axis`` taking the plane (axis, a) onto the plane (axis, b)."""
    ax = axis / np.linalg.norm(axis)
    a = a - np.dot(a, ax) * ax; b = b - np.dot(b, ax) * ax
    th = np.arctan2(np.dot(ax, np.cross(a, b)), np.dot(a, b))
    return np.array([*(ax * np.sin(th / 2)), np.cos(th / 2)])


def _alignments(ss, ts, pairs, chain, ps_rest, pt_rest, A, ends=None):
    """Per driven target joint, the world rotation C that poses the target's rest bone as the
    source's rest bone (both rest poses in world space; the source's turned by the facing ``A``):

    - swing: the bone j -> its mapped child onto the source's bone direction;
    - twist about it: when the bend at the child (j, child, grandchild: the elbow for an upper arm,
      the ankle for a shin) or at j itself (parent bone, j, child: the elbow for a forearm) is at
      least 15 degrees in both rests, the bend's plane is turned onto the source's, so a rig whose
      rest bones are rolled differently (arm twist) is driven from the source's roll;
    - a joint with no mapped descendant (a hand, a head, a toe) takes its parent's C; a joint with
      several mapped children (hips, chest) keeps its rest orientation (C = identity).
    """
    driven = set(pairs) | set(chain)
    size = max(float(np.linalg.norm(ps_rest.max(0) - ps_rest.min(0))), 1e-9)

    def point(k):                                   # the source rest point that drives target joint k
        if k in pairs:
            return ps_rest[pairs[k]]
        path, i, f = chain[k]
        return (1 - f) * ps_rest[path[i]] + f * ps_rest[path[i + 1]]

    def sdir(j, c):                                 # the source's rest direction of the target bone j -> c
        if j in pairs and c in pairs:               # the bone that the source joint's rotation turns
            v = ps_rest[_toward(ss, pairs[j], pairs[c])] - ps_rest[pairs[j]]
            if np.linalg.norm(v) > 1e-7 * size:
                return _qrot(A, v)
        return _qrot(A, point(c) - point(j))

    kids = _kids(ts)
    below = np.zeros(ts.num_joints, bool)            # has a driven descendant
    for j in range(ts.num_joints - 1, -1, -1):
        below[j] = any(below[k] or k in driven for k in kids[j])
    ident = np.array([0, 0, 0, 1.0])
    C = {}
    for j in range(ts.num_joints):                  # parent-first
        if j not in driven:
            continue
        anc = next((a for a in _ancestors(ts, j) if a in driven), None)
        tc = _chain_child(ts, j, driven)
        dt = None if tc is None else pt_rest[tc] - pt_rest[j]
        ds = None if tc is None else sdir(j, tc)
        if tc is None or np.linalg.norm(dt) < 1e-7 * size or np.linalg.norm(ds) < 1e-7 * size:
            if not below[j]:
                # no driven joint below (a hand, a head, a forearm whose hand no role names): its bone
                # points at the joint its bone ends in elsewhere in the hierarchy (an IK rig's shin at
                # its foot, ``ends``), else at its children's centre where both rigs' joints have
                # children (RobotExpressive's forearms, whose Palm joints are no hand, kept their own
                # rest elbow bend: 95-107 degrees off), else it continues its parent's alignment
                k = (ends or {}).get(j)
                q = None
                if k is not None and j in pairs:
                    dt2, ds2 = pt_rest[k] - pt_rest[j], _qrot(A, ps_rest[pairs[k]] - ps_rest[pairs[j]])
                    if np.linalg.norm(dt2) > 1e-7 * size and np.linalg.norm(ds2) > 1e-7 * size:
                        q = _swing(dt2, ds2)
                if q is None:
                    q = _to_children(ss, ts, kids, j, pairs, ps_rest, pt_rest, A, size)
                C[j] = q if q is not None else (C[anc] if anc is not None else ident)
            elif _sided_pair(ts, j, pairs) is not None:           # hips, chest: a turn about +Y
                C[j] = _yaw_between_sides(ts, j, pairs, ps_rest, pt_rest, A)
            else:                # several driven joints below, no left / right pair: a hand's fingers
                q = _to_children(ss, ts, kids, j, pairs, ps_rest, pt_rest, A, size)
                C[j] = q if q is not None else ident
            continue
        q = _swing(dt, ds)
        nt = ns = None
        gc = _chain_child(ts, tc, driven)
        if gc is not None:
            vt, vs = pt_rest[gc] - pt_rest[tc], sdir(tc, gc)
            if _bent(dt, vt) and _bent(ds, vs):
                nt, ns = np.cross(dt, vt), np.cross(ds, vs)
        if nt is None and anc is not None and _chain_child(ts, anc, driven) == j:
            vt, vs = pt_rest[j] - pt_rest[anc], sdir(anc, j)
            if _bent(vt, dt) and _bent(vs, ds):
                nt, ns = np.cross(vt, dt), np.cross(vs, ds)
        if nt is not None:
            q = _qmul(_twist(ds, _qrot(q, nt), ns), q)
        C[j] = q
    return C


def _to_children(ss, ts, kids, j, pairs, ps_rest, pt_rest, A, size):
    """The swing taking target joint j's direction to its children's centre onto the source's (its
    joint to its children's centre), or None where either has no children or no such direction."""
    if j not in pairs:
        return None
    kt = kids[j]
    ks = [k for k in range(ss.num_joints) if int(ss.parents[k]) == pairs[j]]
    if not kt or not ks:
        return None
    dt = pt_rest[kt].mean(0) - pt_rest[j]
    ds = _qrot(A, ps_rest[ks].mean(0) - ps_rest[pairs[j]])
    if np.linalg.norm(dt) < 1e-7 * size or np.linalg.norm(ds) < 1e-7 * size:
        return None
    return _swing(dt, ds)


def _yaw_between_sides(ts, j, pairs, ps_rest, pt_rest, A):
    """C of a joint with several mapped children (hips, chest): the turn about +Y that takes the
    target's rest facing there (from the left / right pair below it: upper legs, shoulders or upper
    arms) onto the source's (turned by ``A``), so that a rest pelvis twisted against the body's
    facing (ozz's Biped: 13.9 degrees) is not carried into the motion; identity without a pair."""
    lr = _sided_pair(ts, j, pairs)
    if lr is None:
        return np.array([0, 0, 0, 1.0])
    l, r = lr
    up = np.array([0.0, 1.0, 0.0])
    ft = np.cross(up, pt_rest[r] - pt_rest[l])
    fs = np.cross(up, _qrot(A, ps_rest[pairs[r]] - ps_rest[pairs[l]]))
    return _yaw(ft, fs)


def _qrot(q, v):
    v = np.asarray(v, np.float64)
    qv = np.concatenate([v, np.zeros(v.shape[:-1] + (1,))], -1)
    q = np.broadcast_to(q, qv.shape)
    return _qmul(_qmul(q, qv), _qconj(q))[..., :3]
