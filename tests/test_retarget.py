"""Retargeting: A -> A is the identity, A -> B -> A returns A's bone directions, a T-pose source on
an A-pose target is not bent, the joint map recognizes the common conventions, and the CLI writes a
valid .glb. References: the source clip's own world poses (closed forms of the method)."""
import json

import numpy as np
import pytest

import skelanim
from skelanim import Asset, Clip, Skeleton
from skelanim.retarget import joint_role, match_joints, retarget
from skelanim.runtime import Pose, pose_to_world

from conftest import asset as shared_asset


def _pos(a, c, t):
    return pose_to_world(a.skeleton, Pose(*c.sample(np.asarray(t, float), loop=False)))[..., :3, 3].astype(np.float64)


def _dirs(p, names, bones):
    v = np.stack([p[:, names.index(b)] - p[:, names.index(a)] for a, b in bones], 1)
    return v / np.linalg.norm(v, axis=-1, keepdims=True)


BONES = [("thigh_l", "shin_l"), ("shin_l", "foot_l"), ("thigh_r", "shin_r"), ("shin_r", "foot_r"),
         ("upperarm_l", "forearm_l"), ("forearm_l", "hand_l"), ("upperarm_r", "forearm_r"),
         ("forearm_r", "hand_r"), ("spine1", "spine2"), ("foot_l", "toe_l")]


def test_roles_of_common_conventions():
    cases = {"mixamorig:LeftUpLeg": "l_upleg", "LeftForeArm": "l_forearm", "thigh_l": "l_upleg",
             "calf_r": "r_leg", "upperarm_l": "l_upperarm", "thigh.L": "l_upleg", "upper_arm.R": "r_upperarm",
             "CC_Base_L_Thigh": "l_upleg", "b_LeftLeg01_015": "l_upleg", "mixamorig:Hips": "hips",
             "pelvis": "hips", "clavicle_l": "l_shoulder", "Head": "head", "UpperLeg.L": "l_upleg",
             "LHipJoint": None}
    for n, r in cases.items():
        assert joint_role(n) == r, n


def test_same_rig_is_unchanged(builtin):
    r = retarget(builtin, builtin)
    h = builtin.skeleton.height()
    for c, c2 in zip(builtin.clips, r.clips):
        t = np.concatenate([np.random.default_rng(0).uniform(0, c.duration, 9), [c.duration]])
        assert np.abs(_pos(builtin, c, t) - _pos(r, c2, t)).max() <= 1e-5 * h


def test_there_and_back_keeps_bone_directions(builtin):
    cmu = skelanim.load(shared_asset("bvh/cmu_12_01_walk.bvh"))
    there = retarget(builtin, cmu)
    back = retarget(there, builtin)
    for c in builtin.clips:
        t = np.linspace(0, c.duration, 11) + 0.013
        d0 = _dirs(_pos(builtin, c, t), builtin.skeleton.names, BONES)
        d1 = _dirs(_pos(back, back.clip(c.name), t), back.skeleton.names, BONES)
        ang = np.arccos(np.clip(np.sum(d0 * d1, -1), -1, 1))
        assert ang.max() <= 1e-3, (c.name, ang.max())


def _a_pose(builtin):
    """The built-in character with its arms rotated 40 degrees down in the rest pose (an A-pose)."""
    from skelanim.math import quat_from_axis_angle
    from skelanim.retarget import _qmul
    sk = builtin.skeleton
    R = sk.rest_rotations.astype(np.float64).copy()
    for n, s in (("upperarm_l", 1), ("upperarm_r", -1)):
        j = sk.index(n)
        R[j] = _qmul(R[j], quat_from_axis_angle([0, 0, 1.0], np.radians(-40 * s)))
    sk2, _ = Skeleton.build(sk.names, sk.parents, sk.rest_translations, R, sk.rest_scales)
    return Asset(sk2, [], [], [], "a-pose", {"unit_cm": 100.0, "up": "Y"})


def test_t_pose_source_on_a_pose_target_is_not_bent(builtin):
    tgt = _a_pose(builtin)
    sk = builtin.skeleton
    arms = [("upperarm_l", "forearm_l"), ("upperarm_r", "forearm_r"), ("forearm_l", "hand_l")]
    d_tgt = _dirs(tgt.skeleton.rest_world()[None, :, :3, 3], sk.names, arms)
    d_src = _dirs(sk.rest_world()[None, :, :3, 3], sk.names, arms)
    assert np.degrees(np.arccos(np.sum(d_tgt * d_src, -1))).min() > 30     # the rests really differ
    rest = Clip("rest", 30.0, sk.rest_translations[None], sk.rest_rotations[None], sk.rest_scales[None])
    src = Asset(sk, [rest], [], [], "t-pose", {"unit_cm": 100.0, "up": "Y"})
    out = retarget(src, tgt)
    d_out = _dirs(_pos(out, out.clips[0], [0.0]), sk.names, arms)
    assert np.arccos(np.clip(np.sum(d_out * d_src, -1), -1, 1)).max() < 1e-3   # arms as the source's, straight
    # and a moving clip: every arm bone points where the source's does
    c = builtin.clip("walk")
    t = np.linspace(0, c.duration, 7)
    out = retarget(builtin, tgt, clips=["walk"])
    ang = np.arccos(np.clip(np.sum(_dirs(_pos(out, out.clips[0], t), sk.names, BONES)
                                   * _dirs(_pos(builtin, c, t), sk.names, BONES), -1), -1, 1))
    assert ang.max() < 1e-3


def test_cmu_map_report_and_root_scaling(builtin):
    cmu = skelanim.load(shared_asset("bvh/cmu_12_01_walk.bvh"))
    pairs, rep = match_joints(cmu.skeleton, builtin.skeleton)
    got = {r["target"]: r["source"] for r in rep}
    assert got["thigh_l"] == "LeftUpLeg" and got["shin_r"] == "RightLeg" and got["hips"] == "Hips"
    assert got["upperarm_l"] == "LeftArm" and got["clavicle_r"] == "RightShoulder"
    # every joint: 21 matched, spine2 inside the spine chain paired in order with the CMU Spine
    assert len(pairs) == builtin.skeleton.num_joints - 1
    row = next(r for r in rep if r["target"] == "spine2")
    assert row["how"] == "chain" and row["source"] == "Spine" and row["chain"][:2] == ["LowerBack", "Spine1"]
    out = retarget(cmu, builtin)
    c = cmu.clips[0]
    t = np.array([0.0, c.duration])
    hs = _pos(cmu, c, t)[:, cmu.skeleton.index("Hips")] / 100.0          # cm -> m
    ht = _pos(out, out.clips[0], t)[:, builtin.skeleton.index("hips")]
    travel_s, travel_t = np.linalg.norm(hs[1] - hs[0]), np.linalg.norm(ht[1] - ht[0])
    sw = cmu.skeleton.rest_world()[:, :3, 3] / 100.0; bw = builtin.skeleton.rest_world()[:, :3, 3]
    mapped = [cmu.skeleton.index(s) for s in got.values()]
    ratio = _leg_ratio(cmu.skeleton, sw, builtin.skeleton, bw, mapped)
    np.testing.assert_allclose(travel_t, travel_s * ratio, rtol=1e-4)
    # not the rest hips' heights: CMU's rest legs are splayed 20 degrees, which made the root's
    # travel 6.5 % too long for the legs (the feet slid)
    rest_ratio = (bw[0, 1] - bw[:, 1].min()) / (sw[0, 1] - sw[mapped, 1].min())
    assert rest_ratio / ratio > 1.04


LEGS_CMU = (("LeftUpLeg", "LeftLeg", "LeftFoot"), ("RightUpLeg", "RightLeg", "RightFoot"))
LEGS_BUILTIN = (("thigh_l", "shin_l", "foot_l"), ("thigh_r", "shin_r", "foot_r"))


def _straight_hips(names, p, hips, legs, ground):
    """The hips' height over the floor with the legs straight and vertical (docs/retargeting.md,
    Root): the drop hips -> upper leg, thigh and shin lengths (means over the legs), and the
    lowest ankle's height over the lowest mapped rest joint."""
    i = names.index
    drop = np.mean([p[i(hips), 1] - p[i(u), 1] for u, _, _ in legs])
    bones = np.mean([np.linalg.norm(p[i(k)] - p[i(u)]) + np.linalg.norm(p[i(a)] - p[i(k)]) for u, k, a in legs])
    return drop + bones + max(min(p[i(a), 1] for _, _, a in legs) - ground, 0.0)


def _leg_ratio(cmu_sk, sw, b_sk, bw, mapped):
    hs = _straight_hips(list(cmu_sk.names), sw, "Hips", LEGS_CMU, sw[mapped, 1].min())
    ht = _straight_hips(list(b_sk.names), bw, "hips", LEGS_BUILTIN, bw[:, 1].min())
    return ht / hs


def test_explicit_map_and_unmapped_rest(builtin, tmp_path):
    from skelanim.cli import main
    m = tmp_path / "map.json"
    m.write_text(json.dumps({"hips": "Hips", "thigh_l": "LeftUpLeg"}))
    pairs, rep = match_joints(skelanim.load(shared_asset("bvh/cmu_12_01_walk.bvh")).skeleton, builtin.skeleton,
                              json.loads(m.read_text()))
    assert {r["target"]: r["how"] for r in rep}["thigh_l"] == "explicit"
    out = tmp_path / "w.glb"
    assert main(["retarget", str(shared_asset("bvh/cmu_12_01_walk.bvh")), "--to", "builtin", "-o", str(out)]) == 0
    from test_export import validate
    validate(out)
    r = skelanim.load(out)
    assert r.skeleton.names == builtin.skeleton.names and len(r.meshes) == len(builtin.meshes)
    bad = tmp_path / "bad.json"; bad.write_text('{"nope": "Hips"}')
    assert main(["retarget", str(shared_asset("bvh/cmu_12_01_walk.bvh")), "--to", "builtin", "--map", str(bad),
                 "-o", str(tmp_path / "x.spu")]) == 2


def test_readme_three_commands(tmp_path, monkeypatch):
    """The README's "CMU BVH -> built-in character -> .glb" commands run as written."""
    import re
    import shlex
    from pathlib import Path
    from skelanim.cli import main
    root = Path(__file__).resolve().parents[1]
    text = (root / "README.md").read_text()
    block = re.search(r"## Export, units and retargeting.*?```sh\n(.*?)```", text, re.S).group(1)
    lines = [ln for ln in block.splitlines() if ln.strip()]
    assert len(lines) == 3
    src = shared_asset("bvh/cmu_12_01_walk.bvh")
    monkeypatch.chdir(tmp_path)
    for ln in lines:
        args = shlex.split(ln.replace("../shared/assets/bvh/cmu_12_01_walk.bvh", str(src)))
        assert args[0] == "skelanim"
        assert main(args[1:]) == 0, ln
    from test_export import validate
    validate(tmp_path / "walk.glb")
    g = skelanim.load(tmp_path / "walk.glb")
    assert g.skeleton.num_joints == 22 and g.clips[0].num_frames == 524


def test_ik_feet_puts_ankles_on_the_scaled_source_ankles(builtin):
    cmu = skelanim.load(shared_asset("bvh/cmu_12_01_walk.bvh"))
    from skelanim.units import normalize_asset
    import warnings
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        src = normalize_asset(cmu, "m", "y")
    plain = retarget(cmu, builtin)
    out = retarget(cmu, builtin, ik_feet=True)
    c, c0, cs = out.clips[0], plain.clips[0], src.clips[0]
    t = c.frame_times()[::25]                                   # IK holds at the keys
    P, P0, Ps = _pos(out, c, t), _pos(plain, c0, t), _pos(src, cs, t)
    names, sn = builtin.skeleton.names, src.skeleton.names
    sw = src.skeleton.rest_world()[:, :3, 3]; bw = builtin.skeleton.rest_world()[:, :3, 3]
    mapped = [sn.index(r["source"]) for r in match_joints(src.skeleton, builtin.skeleton)[1]]
    ratio = _leg_ratio(src.skeleton, sw, builtin.skeleton, bw, mapped)
    for tj, sj, th in (("foot_l", "LeftFoot", "thigh_l"), ("foot_r", "RightFoot", "thigh_r")):
        goal = P[:, names.index("hips")] + (Ps[:, sn.index(sj)] - Ps[:, sn.index("Hips")]) * ratio
        e_ik = np.linalg.norm(P[:, names.index(tj)] - goal, axis=-1)
        e_plain = np.linalg.norm(P0[:, names.index(tj)] - goal, axis=-1)
        reach = np.linalg.norm(P[:, names.index(th)] - goal, axis=-1) < 0.98 * (
            np.linalg.norm(bw[15] - bw[14]) + np.linalg.norm(bw[16] - bw[15]))
        assert reach.any()
        assert e_ik[reach].max() < 1e-4 and e_ik.max() <= e_plain.max() + 1e-6
    same = retarget(builtin, builtin, ik_feet=True)             # own ankles are reached already
    for a, b in zip(builtin.clips, same.clips):
        tt = np.linspace(0, a.duration, 5)
        assert np.abs(_pos(builtin, a, tt) - _pos(same, b, tt)).max() <= 1e-5 * builtin.skeleton.height()


def test_render_beside_draws_source_left_and_result_right(tmp_path):
    """``render SOURCE --beside TARGET``: one picture, SOURCE's frame on the left, TARGET's (same
    clip time) on the right; each half is the picture ``render`` draws of that file alone."""
    from conftest import gl_context
    gl_context()
    from PIL import Image
    from skelanim.cli import main
    src = shared_asset("bvh/cmu_12_01_walk.bvh")
    res = tmp_path / "w.spu"
    assert main(["retarget", str(src), "--to", "builtin", "-o", str(res)]) == 0
    common = ["--time", "0.7", "--size", "160x120"]
    assert main(["render", str(src), "--beside", str(res), "-o", str(tmp_path / "b.png"), *common]) == 0
    assert main(["render", str(src), "-o", str(tmp_path / "s.png"), *common]) == 0
    assert main(["render", str(res), "-o", str(tmp_path / "r.png"), *common]) == 0
    b = np.asarray(Image.open(tmp_path / "b.png").convert("RGB")).astype(int)
    s = np.asarray(Image.open(tmp_path / "s.png").convert("RGB")).astype(int)
    r = np.asarray(Image.open(tmp_path / "r.png").convert("RGB")).astype(int)
    assert b.shape == (120, 320, 3)
    # below the caption band (each panel is titled with its file: "source ...", "beside ...")
    assert np.abs(b[19:, :160] - s[19:]).mean() < 1 and np.abs(b[19:, 160:] - r[19:]).mean() < 1
    assert np.abs(s - r).mean() > 3                              # two different pictures


# ------------------------------------------------------------------ twist alignment, chains of other lengths
def _aa(axis, deg):
    from skelanim.math import quat_from_axis_angle
    axis = np.asarray(axis, np.float64)
    return np.asarray(quat_from_axis_angle(axis / np.linalg.norm(axis), np.radians(deg)), np.float64)


def _qm(a, b):
    from skelanim.retarget import _qmul
    return _qmul(np.asarray(a, np.float64), np.asarray(b, np.float64))


def _world(a, c, t):
    return pose_to_world(a.skeleton, Pose(*c.sample(np.asarray(t, float), loop=False))).astype(np.float64)


def _elbows_bent(builtin):
    """The built-in character with both elbows bent 35 degrees in the rest pose (its clips as they are)."""
    sk = builtin.skeleton
    R = sk.rest_rotations.astype(np.float64).copy()
    for n in ("forearm_l", "forearm_r"):
        R[sk.index(n)] = _qm(R[sk.index(n)], _aa([1, 0, 0], -35))
    sk2, _ = Skeleton.build(sk.names, sk.parents, sk.rest_translations, R, sk.rest_scales)
    return Asset(sk2, list(builtin.clips), [], [], "bent", {"unit_cm": 100.0, "up": "Y"})


def test_twist_rolled_rest_bones_are_driven_from_the_source_roll(builtin):
    """B is A with each upper arm's rest rolled 90 degrees about the bone (the elbow bends another
    way in B's rest): retargeting A onto B must give A's poses, frames included (the roll aligned
    from the elbow's bend plane), not A's motion on top of B's roll."""
    a = _elbows_bent(builtin)
    sk = a.skeleton
    R = sk.rest_rotations.astype(np.float64).copy()
    for n, child in (("upperarm_l", "forearm_l"), ("upperarm_r", "forearm_r")):
        R[sk.index(n)] = _qm(R[sk.index(n)], _aa(sk.rest_translations[sk.index(child)], 90))
    skb, _ = Skeleton.build(sk.names, sk.parents, sk.rest_translations, R, sk.rest_scales)
    b = Asset(skb, [], [], [], "rolled", {"unit_cm": 100.0, "up": "Y"})
    hand = sk.index("hand_l")
    assert np.linalg.norm(skb.rest_world()[hand, :3, 3] - sk.rest_world()[hand, :3, 3]) > 0.05   # rests differ
    out = retarget(a, b, clips=["walk", "punch"])
    h = sk.height()
    for c in out.clips:
        src = a.clip(c.name)
        t = np.concatenate([np.random.default_rng(1).uniform(0, src.duration, 7), [src.duration]])
        wa, wb = _world(a, src, t), _world(out, c, t)
        assert np.abs(wa[..., :3, :3] - wb[..., :3, :3]).max() < 1e-5, c.name       # frames: rolls aligned
        assert np.abs(wa[..., :3, 3] - wb[..., :3, 3]).max() < 1e-5 * h, c.name


def _five_spine(builtin):
    """The built-in character with a 5-joint spine (a joint added halfway along each spine bone,
    named UE-style spine_01..05) and rest frames rolled about the bone on six joints (world rest
    positions unchanged): a rig with another spine length and other rest orientations."""
    sk = builtin.skeleton
    names = list(sk.names); par = [int(p) for p in sk.parents]
    T = sk.rest_translations.astype(np.float64).copy(); R = sk.rest_rotations.astype(np.float64).copy()
    T, R = list(T), list(R)
    for lo, hi in (("spine1", "spine2"), ("spine2", "spine3")):     # a joint halfway along lo -> hi
        i, k = names.index(lo), names.index(hi)
        names.append(f"mid_{lo}"); par.append(i); T.append(T[k] / 2); R.append(np.array([0, 0, 0, 1.0]))
        T[k] = T[k] / 2; par[k] = len(names) - 1
    ren = {"spine1": "spine_01", "mid_spine1": "spine_02", "spine2": "spine_03", "mid_spine2": "spine_04",
           "spine3": "spine_05"}
    names = [ren.get(n, n) for n in names]
    T, R = np.array(T), np.array(R)
    kids = {j: [k for k, p in enumerate(par) if p == j] for j in range(len(names))}
    for n, deg in (("thigh_l", 70), ("shin_r", -50), ("upperarm_l", 80), ("forearm_r", 120), ("spine_03", 60),
                   ("neck", -40)):
        j = names.index(n)
        r = _aa(T[kids[j][0]], deg)                                  # about the bone (towards the child)
        R[j] = _qm(R[j], r)
        ri = r * np.array([-1, -1, -1, 1.0])
        for k in kids[j]:                                            # children where they were
            from skelanim.retarget import _qrot
            T[k] = _qrot(ri, T[k]); R[k] = _qm(ri, R[k])
    sk2, _ = Skeleton.build(names, par, T, R, np.ones((len(names), 3)))
    return Asset(sk2, [], [], [], "five-spine", {"unit_cm": 100.0, "up": "Y"})


def test_chain_of_other_length_spreads_the_rotation_and_keeps_the_end(builtin):
    b = _five_spine(builtin)
    bs, sk = b.skeleton, builtin.skeleton
    np.testing.assert_allclose(bs.rest_world()[bs.index("spine_05"), :3, 3], sk.rest_world()[3, :3, 3], atol=1e-6)
    pairs, rep = match_joints(sk, bs)
    how = {r["target"]: (r["source"], r["how"]) for r in rep}
    assert how["spine_01"] == ("spine1", "role") and how["spine_05"] == ("spine3", "role")
    assert how["spine_02"][1] == how["spine_04"][1] == "chain"
    there = retarget(builtin, b)
    for c in builtin.clips:
        t = np.concatenate([np.random.default_rng(2).uniform(0, c.duration, 6), [c.duration]])
        wa, wb = _world(builtin, c, t)[..., :3, :3], _world(there, there.clip(c.name), t)[..., :3, :3]
        ra, rb = sk.rest_world()[:, :3, :3].astype(np.float64), bs.rest_world()[:, :3, :3].astype(np.float64)
        D = lambda w, r, j: w[:, j] @ r[j].T                         # world rotation change from rest
        Da = {n: D(wa, ra, sk.index(n)) for n in ("spine1", "spine2", "spine3")}
        Db = {n: D(wb, rb, bs.index(n)) for n in ("spine_01", "spine_02", "spine_03", "spine_04", "spine_05")}
        # the ends and the joint at spine2's place turn as the source's (the end orientation kept) ...
        for na, nb in (("spine1", "spine_01"), ("spine2", "spine_03"), ("spine3", "spine_05")):
            assert np.abs(Da[na] - Db[nb]).max() < 1e-5, (c.name, nb)
        # ... and the joints halfway turn halfway between: (Da_lo^T Db_mid)^2 = Da_lo^T Da_hi
        for lo, mid, hi in (("spine1", "spine_02", "spine2"), ("spine2", "spine_04", "spine3")):
            half = np.swapaxes(Da[lo], -1, -2) @ Db[mid]
            assert np.abs(half @ half - np.swapaxes(Da[lo], -1, -2) @ Da[hi]).max() < 1e-5, (c.name, mid)
    back = retarget(there, builtin)                      # A -> B -> A: A's bone directions
    for c in builtin.clips:
        t = np.linspace(0, c.duration, 11) + 0.013
        d0 = _dirs(_pos(builtin, c, t), sk.names, BONES + [("spine2", "spine3"), ("neck", "head")])
        d1 = _dirs(_pos(back, back.clip(c.name), t), sk.names, BONES + [("spine2", "spine3"), ("neck", "head")])
        ang = np.arccos(np.clip(np.sum(d0 * d1, -1), -1, 1))
        assert ang.max() <= 1e-3, (c.name, ang.max())


def _ozz():
    import warnings
    from skelanim.units import normalize_asset
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        return normalize_asset(skelanim.load(shared_asset("fbx/ozz_pab_locomotions.fbx")), "m", "y")


def test_a_twisted_rest_pelvis_does_not_turn_the_motion(builtin):
    """ozz's Biped rest pose has its pelvis turned 13.9 degrees about up (its shoulders 2 degrees, a
    leg lifted): the facing is taken along the axis nearest, and the hips' own twist is aligned, so
    its walk along +Z stays along +Z on the built-in character, and every one-to-one bone points
    as the source's (it was off by 5-14 degrees, the travel by 13.9)."""
    ozz = _ozz()
    out = retarget(ozz, builtin)
    src, dst = ozz.clip("walk"), out.clip("walk")
    t = np.linspace(0, src.duration, 31)
    Ps, Pt = _pos(ozz, src, t), _pos(out, dst, t)
    si, ti = ozz.skeleton.index, builtin.skeleton.index
    heading = lambda v: np.degrees(np.arctan2(v[0], v[2]))
    travel_s = Ps[-1, si("Hips")] - Ps[0, si("Hips")]
    travel_t = Pt[-1, ti("hips")] - Pt[0, ti("hips")]
    assert abs(heading(travel_t) - heading(travel_s)) < 0.5
    for (a, b), (sa, sb) in (((("thigh_r", "shin_r")), ("RightUpLeg", "RightLeg")),
                             (("shin_l", "foot_l"), ("LeftLeg", "LeftFoot")),
                             (("upperarm_l", "forearm_l"), ("LeftArm", "LeftForeArm")),
                             (("forearm_r", "hand_r"), ("RightForeArm", "RightHand"))):
        ds, dt = Ps[:, si(sb)] - Ps[:, si(sa)], Pt[:, ti(b)] - Pt[:, ti(a)]
        cos = np.sum(ds * dt, -1) / np.linalg.norm(ds, axis=-1) / np.linalg.norm(dt, axis=-1)
        assert np.degrees(np.arccos(np.clip(cos, -1, 1))).max() < 0.5, (a, b)


def test_joints_below_the_feet_stand_on_the_floor(builtin):
    """Built-in -> ozz's Biped: its toes (FootThumb1 -> Toe0Nub, 3ds Max names) are toes, and every
    joint below a foot counts for the floor: the lowest joint of each clip is the source's lowest,
    scaled (they went 8-10 cm under the floor: the toes were unmapped and left out)."""
    from skelanim.retarget import joint_role
    assert joint_role("LeftFootThumb1") == "l_toe" and joint_role("Bip01 R Toe0") == "r_toe"
    assert joint_role("Bip01RToe0Nub") == "r_toe" and joint_role("mixamorig:LeftToe_End") == "l_toe"
    ozz = _ozz()
    out = retarget(builtin, ozz)
    pairs, _ = match_joints(builtin.skeleton, ozz.skeleton)
    bw, ow = builtin.skeleton.rest_world()[:, :3, 3], ozz.skeleton.rest_world()[:, :3, 3]
    ratio = (_straight_hips(list(ozz.skeleton.names), ow, "Hips", LEGS_OZZ, ow[list(pairs), 1].min())
             / _straight_hips(list(builtin.skeleton.names), bw, "hips", LEGS_BUILTIN, bw[list(pairs.values()), 1].min()))
    for c_s, c_t in zip(builtin.clips, out.clips):
        t = c_s.frame_times()                                   # the keys (the result keeps the source's)
        low_s = _pos(builtin, c_s, t)[..., 1].min()
        low_t = _pos(out, c_t, t)[..., 1].min()
        assert abs(low_t - low_s * ratio) < 1e-3, (c_s.name, low_s * ratio, low_t)


LEGS_OZZ = (("LeftUpLeg", "LeftLeg", "LeftFoot"), ("RightUpLeg", "RightLeg", "RightFoot"))


def _robot():
    return skelanim.load(shared_asset("gltf/RobotExpressive_raylib.glb"))


def test_an_ik_rig_walks_with_its_legs_and_feet():
    """RobotExpressive: its legs hang off Body (above Hips), its feet off the root (an IK rig). The
    CMU walk's hips travelled 5.9 m while the thighs and feet stood still; now Body carries the
    hips' motion and each foot is carried where its shin's end is: thighs and feet travel as the
    hips do, and the lowest foot stays by the floor."""
    cmu = skelanim.load(shared_asset("bvh/cmu_12_01_walk.bvh"))
    robot = _robot()
    rep = []
    out = retarget(cmu, robot, report=rep)
    assert {r["target"]: r["how"] for r in rep}["Body"] == "carrier"
    c = out.clips[0]
    t = np.linspace(0, c.duration, 60)
    P = _pos(out, c, t)
    n = robot.skeleton.names
    travel = lambda j: np.linalg.norm(P[-1, n.index(j), [0, 2]] - P[0, n.index(j), [0, 2]])
    hips = travel("Hips")
    assert hips > 3.0
    for j in ("UpperLeg.L", "UpperLeg.R", "Foot.L", "Foot.R"):
        assert abs(travel(j) - hips) < 0.15 * hips, (j, travel(j), hips)
    feet = P[:, [n.index("Foot.L"), n.index("Foot.R")], 1]
    assert feet.min() > -0.05 and np.median(feet.min(1)) < 0.3


def test_a_forearm_whose_hand_no_role_names_points_where_the_source_forearm_does():
    """The robot's forearms end in three Palm joints and a thumb, no 'hand': the forearm kept its
    own rest elbow bend, 107 degrees off ozz's forearm; it now points at its children's centre
    (2.2 degrees off: the centre is not Palm2, the source hand's match)."""
    import warnings
    from skelanim.units import normalize_asset
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        ozz = normalize_asset(skelanim.load(shared_asset("fbx/ozz_pab_locomotions.fbx")), "m", "y")
    robot = _robot()
    out = retarget(ozz, robot, clips=["walk"])
    src, dst = ozz.clip("walk"), out.clip("walk")
    t = np.linspace(0, src.duration, 20)
    Ps, Pt = _pos(ozz, src, t), _pos(out, dst, t)
    si, ti = ozz.skeleton.index, robot.skeleton.index
    for side, s in (("L", "Left"), ("R", "Right")):
        ds = Ps[:, si(f"{s}hand" if s == "Left" else f"{s}Hand")] - Ps[:, si(f"{s}ForeArm")]
        dt = Pt[:, ti(f"Palm2.{side}")] - Pt[:, ti(f"LowerArm.{side}")]
        cos = np.sum(ds * dt, -1) / np.linalg.norm(ds, axis=-1) / np.linalg.norm(dt, axis=-1)
        assert np.degrees(np.arccos(np.clip(cos, -1, 1))).max() < 6.0, side


def test_a_chain_joint_stays_continuous_when_its_ends_turn_past_half_a_turn():
    """Robot dance onto CMU: the head turns past 180 degrees from the chest, and CMU's in-between
    Neck1 (a chain joint, halfway) flipped 163 degrees from one key to the next (the shortest
    halfway rotation switched sides): now it turns on, no more between keys than the head does."""
    cmu = skelanim.load(shared_asset("bvh/cmu_12_01_walk.bvh"))
    robot = _robot()
    out = retarget(robot, cmu, clips=["Robot_Dance"])
    c = out.clips[0]
    R = c.rotations[:, cmu.skeleton.index("Neck1")].astype(np.float64)
    H = robot.clip("Robot_Dance").rotations[:, robot.skeleton.index("Head")].astype(np.float64)
    step = lambda q: np.degrees(2 * np.arccos(np.clip(np.abs(np.sum(q[1:] * q[:-1], -1)), 0, 1)))
    assert step(R).max() <= 1.5 * max(step(H).max(), 30.0)
