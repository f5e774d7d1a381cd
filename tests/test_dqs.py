"""Dual-quaternion skinning against independent references: a closed form for two bones, and
ufbx's own DQ skinning of the DQ feature file (ufbx in a child process)."""
import subprocess
import sys
import textwrap

import numpy as np
import pytest

from conftest import asset
from skelanim.math import quat_from_axis_angle, quat_to_mat3
from skelanim.runtime import pose_to_world, skin_dqs, skin_lbs, skinning_matrices


def _rot_about_line(axis, center, ang):
    """4x4 rotation by ang about the line through center with direction axis (float64)."""
    R = quat_to_mat3(quat_from_axis_angle(axis, ang))
    M = np.eye(4)
    M[:3, :3] = R
    M[:3, 3] = center - R @ center
    return M


@pytest.mark.parametrize("theta", [0.3, 1.4, 2.6, 3.0, 4.0, 5.5])
@pytest.mark.parametrize("w1", [0.2, 0.5, 0.85])
def test_dqs_two_bone_twist_closed_form(theta, w1):
    """Bone 0: a rigid motion G; bone 1: G then a rotation by theta about a line (axis a through c).

    Written out: with q = cos(θ/2) + sin(θ/2)·a + ε·sin(θ/2)·(c × a), the blend w0·1 + w1·q is
    (w0 + w1 cos(θ/2)) + w1 sin(θ/2)·a + ε·w1 sin(θ/2)·(c × a); dividing by the norm of its real part
    gives again a pure rotation about the same line, by φ = 2·atan2(w1 sin(θ/2), w0 + w1 cos(θ/2))
    (θ taken in (−π, π]: the blend flips q to the hemisphere of the first influence). DQ blending is
    left-invariant, so with G in front the result is G ∘ that rotation. Not LBS (which shrinks
    toward the axis) and not φ = w1·θ (what an angle interpolation would give)."""
    rng = np.random.default_rng(int(theta * 100 + w1 * 10))
    w0 = 1 - w1
    a = rng.normal(size=3); a /= np.linalg.norm(a)
    c = rng.normal(size=3)
    G = np.eye(4)
    G[:3, :3] = quat_to_mat3(quat_from_axis_angle(rng.normal(size=3) / 2, 1.1))
    G[:3, 3] = rng.normal(size=3)
    mats = np.stack([G, G @ _rot_about_line(a, c, theta), np.eye(4)])[None]    # (1, 3, 4, 4)
    V = 50
    p = (c + rng.normal(size=(V, 3))).astype(np.float32)
    nrm = rng.normal(size=(V, 3)); nrm /= np.linalg.norm(nrm, axis=1, keepdims=True)
    joints = np.tile([[0, 1, 2, 0]], (V, 1))
    joints[::2] = [[1, 0, 2, 0]]                     # either bone may be the first influence
    weights = np.tile([[w0, w1, 0, 0]], (V, 1)).astype(np.float32)
    weights[::2] = [w1, w0, 0, 0]
    th = (theta + np.pi) % (2 * np.pi) - np.pi
    phi = 2 * np.arctan2(w1 * np.sin(th / 2), w0 + w1 * np.cos(th / 2))
    ref = G @ _rot_about_line(a, c, phi)
    want_p = p.astype(np.float64) @ ref[:3, :3].T + ref[:3, 3]
    want_n = nrm @ ref[:3, :3].T
    got_p, got_n = skin_dqs(mats.astype(np.float32), p, joints, weights, nrm.astype(np.float32))
    scale = 1 + np.abs(want_p).max()
    assert np.abs(got_p[0] - want_p).max() < 2e-5 * scale
    assert np.abs(got_n[0] - want_n).max() < 2e-5
    # the closed form is not what linear blending gives (the test tells the two apart)
    lbs = skin_lbs(mats.astype(np.float32), p, joints, weights)[0]
    assert np.abs(lbs - want_p).max() > 1e-2


UFBX_DQ = textwrap.dedent('''
    import sys
    import numpy as np
    import ufbx
    path, out, times = sys.argv[1], sys.argv[2], [float(t) for t in sys.argv[3].split(",")]
    keep = []                      # ufbx 0.0.5: every wrapper stays alive for the life of the scene
    def k(x):
        keep.append(x)
        return x
    scene = k(ufbx.load_file(path))
    meshes = k(list(scene.meshes))
    mesh = next(m for m in meshes if k(list(m.skin_deformers)))
    method = int(k(list(mesh.skin_deformers))[0].skinning_method)
    anim = k(k(list(scene.anim_stacks))[0].anim)
    res = []
    for t in times:
        ev = k(ufbx.evaluate_scene(scene, anim, t, evaluate_skinning=True))
        em = k(k(list(ev.meshes))[meshes.index(mesh)])
        sp = k(em.skinned_position)
        vals = np.array([[v.x, v.y, v.z] for v in k(list(sp.values))])
        idx = np.array(k(list(sp.indices)), np.int64)
        vidx = np.array(k(list(em.vertex_indices)), np.int64)
        pv = np.zeros((int(em.num_vertices), 3))
        pv[vidx] = vals[idx]
        res.append(pv)
    np.savez(out, skinned=np.array(res), method=method)
''')


def test_dqs_matches_ufbx_dual_quaternion_skinning(tmp_path):
    """The Maya file whose skin deformer asks for dual-quaternion skinning (ufbx skinning_method 2,
    assets README): skelanim's skin_dqs with the imported skeleton and skin reproduces ufbx's own
    skinned positions, at times between the file's frames; LBS does not (the joint is twisted ~170°)."""
    import skelanim
    src = asset("features/fbx/maya_dual_quaternion_7500_ascii.fbx")
    a = skelanim.load(src)
    c = a.clips[0]
    t0 = a.meta["clip_starts"][0]
    times = t0 + np.array([0.0, 0.3123, 2.71828, c.duration])
    script = tmp_path / "ufbx_dq.py"
    script.write_text(UFBX_DQ)
    out = tmp_path / "ref.npz"
    r = subprocess.run([sys.executable, str(script), str(src), str(out), ",".join(map(repr, times.tolist()))],
                       capture_output=True, text=True, timeout=120)
    assert r.returncode == 0, r.stderr
    z = np.load(out)
    assert int(z["method"]) == 2                         # ufbx: UFBX_SKINNING_METHOD_DUAL_QUATERNION
    mesh, skin = a.merged_skin()
    mats = skinning_matrices(a.skeleton, pose_to_world(a.skeleton, c.sample(times - t0, loop=False)))
    diag = mesh.bbox_diagonal()
    dqs = skin_dqs(mats, mesh.positions, skin.joints, skin.weights)
    assert np.abs(dqs - z["skinned"]).max() < 1e-5 * diag
    lbs = skin_lbs(mats, mesh.positions, skin.joints, skin.weights)
    assert np.abs(lbs - z["skinned"]).max() > 0.05 * diag
