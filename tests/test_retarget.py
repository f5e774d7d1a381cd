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
    assert len(pairs) == builtin.skeleton.num_joints
    out = retarget(cmu, builtin)
    c = cmu.clips[0]
    t = np.array([0.0, c.duration])
    hs = _pos(cmu, c, t)[:, cmu.skeleton.index("Hips")] / 100.0          # cm -> m
    ht = _pos(out, out.clips[0], t)[:, builtin.skeleton.index("hips")]
    travel_s, travel_t = np.linalg.norm(hs[1] - hs[0]), np.linalg.norm(ht[1] - ht[0])
    sw = cmu.skeleton.rest_world()[:, :3, 3] / 100.0; bw = builtin.skeleton.rest_world()[:, :3, 3]
    mapped = [cmu.skeleton.index(s) for s in got.values()]
    ratio = (bw[0, 1] - bw[:, 1].min()) / (sw[0, 1] - sw[mapped, 1].min())
    np.testing.assert_allclose(travel_t, travel_s * ratio, rtol=1e-4)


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
    ratio = (bw[0, 1] - bw[:, 1].min()) / (sw[0, 1] - sw[mapped, 1].min())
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
    assert np.abs(b[:, :160] - s).mean() < 1 and np.abs(b[:, 160:] - r).mean() < 1
    assert np.abs(s - r).mean() > 3                              # two different pictures
