"""Units and axes: a uniform scale and an up-axis change of a whole asset move every joint and
skinned vertex exactly to C · p (C = s · Q), checked against the untransformed asset's own numbers;
``info`` reports units; ``convert --units/--up`` and compression work in the known unit."""
import json

import numpy as np
import pytest

import skelanim
from skelanim.runtime import Pose, pose_to_world, skinning_matrices, skin_lbs
from skelanim.units import asset_units, normalize_asset, transform_asset, up_change

from conftest import asset as shared_asset


def _world(a, c, t):
    T, R, S = c.sample(t, loop=False)
    return pose_to_world(a.skeleton, Pose(T, R, S)).astype(np.float64)


def _skinned(a, W):
    m, s = a.merged_skin()
    M = np.einsum("nij,njk->nik", W[0].astype(np.float64), a.skeleton.inverse_bind.astype(np.float64))
    p = np.concatenate([m.positions, np.ones((len(m.positions), 1))], 1).astype(np.float64)
    return np.einsum("vk,vkij,vj->vi", s.weights, M[s.joints.astype(int)], p)[:, :3]


@pytest.mark.parametrize("scale,rot", [(0.01, None), (2.5, up_change("Y", "Z")), (1.0, up_change("Z", "Y"))])
def test_world_positions_transform_exactly(builtin, scale, rot):
    b = transform_asset(builtin, scale, rot)
    C = scale * (np.eye(3) if rot is None else rot)
    t = np.array([0.0, 0.137, 0.5, builtin.clips[0].duration])
    for ca, cb in zip(builtin.clips, b.clips):
        Wa, Wb = _world(builtin, ca, t), _world(b, cb, t)
        pa, pb = Wa[..., :3, 3], Wb[..., :3, 3]
        np.testing.assert_allclose(pb, pa @ C.T, atol=2e-6 * builtin.skeleton.height() * scale)
        # joint frames keep their meaning: W' = C W C^-1 (rotation part conjugated)
        Q = C / scale
        np.testing.assert_allclose(Wb[..., :3, :3], Q @ Wa[..., :3, :3] @ Q.T, atol=2e-5)
    Wa, Wb = _world(builtin, builtin.clips[0], [0.3]), _world(b, b.clips[0], [0.3])
    np.testing.assert_allclose(_skinned(b, Wb), _skinned(builtin, Wa) @ C.T, atol=1e-5 * scale)
    m0, m1 = builtin.meshes[0], b.meshes[0]
    np.testing.assert_allclose(m1.normals, m0.normals @ (C / scale).T, atol=1e-6)


def test_z_up_to_y_up_maps_up_to_up():
    Q = up_change("Z", "Y")
    np.testing.assert_allclose(Q @ [0, 0, 1], [0, 1, 0])
    np.testing.assert_allclose(up_change("Y", "Z") @ Q, np.eye(3))


def test_normalize_keeps_originals_and_units(builtin):
    bvh = skelanim.load(shared_asset("bvh/cmu_12_01_walk.bvh"))
    info = asset_units(bvh)
    assert info == {"unit_cm": 1.0, "up": "Y", "assumed": True}
    with pytest.warns(UserWarning, match="assuming 1 cm"):
        m = normalize_asset(bvh, "m", "y")
    assert m.meta["unit_cm"] == 100.0 and m.meta["original_units"]["unit_cm"] == 1.0
    np.testing.assert_allclose(m.skeleton.height(), bvh.skeleton.height() / 100, rtol=1e-6)
    told = normalize_asset(bvh, "m", "y", unit_cm=2.54)             # the file is in inches
    np.testing.assert_allclose(told.skeleton.height(), bvh.skeleton.height() * 0.0254, rtol=1e-6)
    assert not asset_units(told)["assumed"]
    z = normalize_asset(builtin, "cm", "z")
    assert z.meta["up"] == "Z" and z.meta["unit_cm"] == 1.0
    back = normalize_asset(z, "m", "y")
    t = [0.21]
    np.testing.assert_allclose(_world(back, back.clips[0], t)[..., :3, 3], _world(builtin, builtin.clips[0], t)[..., :3, 3],
                               atol=1e-5)


def test_info_prints_units(capsys):
    from skelanim.cli import main
    assert main(["info", "builtin", "--json"]) == 0
    d = json.loads(capsys.readouterr().out)
    assert d["units"] == {"unit_cm": 100.0, "up": "Y", "assumed": False}
    assert main(["info", str(shared_asset("bvh/cmu_12_01_walk.bvh"))]) == 0
    assert "units: 1 unit = cm (assumed" in capsys.readouterr().out


def test_convert_normalizes_to_metres_and_compression_reports_real_cm(tmp_path, capsys):
    from skelanim.cli import main
    src = shared_asset("bvh/cmu_12_01_walk.bvh")
    out = tmp_path / "w.spu"
    assert main(["convert", str(src), "-o", str(out), "--units", "m"]) == 0
    p = skelanim.load(out)
    assert p.meta["unit_cm"] == 100.0 and p.meta["original_units"]["unit_cm"] == 1.0
    assert "assuming 1 cm" in capsys.readouterr().err
    from skelanim.compress import CompressionSettings
    # settings derive cm per unit from the package's meta: metres -> 100 cm per unit
    assert CompressionSettings.from_cli(None, 0.1, None, p).unit_cm == 100.0


def test_convert_defaults_to_metres_y_up_and_file_opts_out(tmp_path, capsys):
    """``convert`` with no unit option writes metres, +Y up: a Z-up centimetre FBX's joints and
    skinned vertices land at (x, z, -y) / 100 of the file's own; ``--units file --up file`` keeps
    the file's numbers."""
    from skelanim.cli import main
    src = shared_asset("fbx/max_transformed_skin_6100_ascii.fbx")
    raw = skelanim.load(src)
    assert asset_units(raw)["unit_cm"] == 1.0 and asset_units(raw)["up"] == "Z"
    assert main(["-q", "convert", str(src), "-o", str(tmp_path / "m.spu")]) == 0
    assert main(["-q", "convert", str(src), "--units", "file", "--up", "file", "-o", str(tmp_path / "f.spu")]) == 0
    m, f = skelanim.load(tmp_path / "m.spu"), skelanim.load(tmp_path / "f.spu")
    assert (m.meta["unit_cm"], m.meta["up"]) == (100.0, "Y")
    assert m.meta["original_units"]["unit_cm"] == 1.0 and m.meta["original_units"]["up"] == "Z"
    assert (f.meta["unit_cm"], asset_units(f)["up"]) == (1.0, "Z")
    assert main(["info", str(tmp_path / "m.spu")]) == 0          # info says what the file had
    assert "units: 1 unit = m, +Y up (converted from 1 unit = cm, +Z up)" in capsys.readouterr().out
    C = np.array([[1, 0, 0], [0, 0, 1], [0, -1, 0]]) / 100.0         # Z up, cm -> Y up, m
    c0 = raw.clips[0]
    t = np.concatenate([np.random.default_rng(3).uniform(0, c0.duration, 5), [c0.duration]])
    w0 = _world(raw, c0, t)
    h = raw.skeleton.height()
    np.testing.assert_allclose(_world(m, m.clips[0], t)[..., :3, 3], w0[..., :3, 3] @ C.T, atol=1e-5 * h / 100)
    np.testing.assert_allclose(_world(f, f.clips[0], t)[..., :3, 3], w0[..., :3, 3], atol=1e-5 * h)
    v0 = _skinned(raw, w0[:1])
    np.testing.assert_allclose(_skinned(m, _world(m, m.clips[0], t[:1])), v0 @ C.T, atol=1e-5 * h / 100)
