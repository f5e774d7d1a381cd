"""Events and float user curves imported from glTF ``extras`` and FBX user properties, checked
against the file's own numbers at off-grid times; they survive the package and .glb export."""
import json
import warnings

import numpy as np
import pytest

from gltf_build import GltfBuilder
from fbx_props_build import write_fbx_curves, smoothstep_reference

from skelanim import load

T0 = 0.5          # the animation's first key: clip time 0


def _doc():
    """Two nodes (hips > spine), animation 'walk' keyed 0.5 .. 2.5 s with events and curves in its
    extras and in the hips node's extras, animation 'idle' with extras of another tool's shape."""
    b = GltfBuilder()
    hips = b.node(name="hips", translation=[0, 1, 0])
    spine = b.node(hips, name="spine", translation=[0, 0.3, 0])
    times = np.array([0.5, 1.5, 2.5])
    b.animation("walk", [(spine, "translation", times, [[0, 0.3, 0], [0, 0.4, 0], [0, 0.3, 0]], "LINEAR")])
    b.animation("idle", [(spine, "translation", times, [[0, 0.3, 0]] * 3, "LINEAR")])
    b.doc["animations"][0]["extras"] = {
        "events": [{"time": 0.9, "name": "step_l"}, {"time": 1.9, "name": "step_r"}, {"time": 7.0, "name": "late"}],
        "curves": {"sweat": {"times": [0.5, 1.0, 2.5], "values": [0.0, 2.0, -1.0]},
                   "gate": {"times": [0.5, 1.25, 2.0], "values": [1.0, 3.0, 5.0], "interpolation": "STEP"},
                   "pairs": [[1.0, 4.0], [2.0, 6.0]]}}
    b.doc["animations"][1]["extras"] = {"events": "not ours", "author": "someone"}
    b.doc["nodes"][hips]["extras"] = {"events": {"breath": [0.75, 2.25]},
                                      "curves": {"lean": {"times": [0.5, 2.5], "values": [0.0, 1.0], "animation": "walk"}}}
    return b


def _step(t, knots, values):
    """STEP: the value of the last key at or before t (held before the first)."""
    k = np.searchsorted(knots, t, side="right") - 1
    return np.asarray(values)[np.maximum(k, 0)]


def test_gltf_extras_events_and_curves_at_off_grid_times(tmp_path):
    path = _doc().save(tmp_path / "tracks.glb", glb=True)
    with warnings.catch_warnings(record=True) as w:
        warnings.simplefilter("always")
        a = load(path)
    msgs = " | ".join(str(x.message) for x in w)
    assert "'late'" in msgs and "outside the clip" in msgs           # 7.0 s is past the clip's end
    assert "idle" in msgs and "'events' is neither" in msgs          # another tool's extras: skipped
    # the hips node's events belong to every animation under it; its curve names 'walk' alone
    assert set(a.tracks) == {"walk", "idle"}
    assert a.tracks["idle"].events == [(0.25, "breath"), (1.75, "breath")] and not a.tracks["idle"].curves
    tr = a.tracks["walk"]
    assert tr.events == [(0.25, "breath"), (pytest.approx(0.4), "step_l"), (pytest.approx(1.4), "step_r"),
                         (1.75, "breath")]
    rng = np.random.default_rng(3)
    t = np.r_[rng.uniform(-0.3, 2.3, 64), 0.75, 1.5, 2.0]           # clip-local; keys at 0, 0.5, 0.75, 1.5, 2
    ts = t + T0                                                       # the file's clock
    np.testing.assert_allclose(tr.value("sweat", t), np.interp(ts, [0.5, 1.0, 2.5], [0, 2, -1]), atol=1e-6)
    np.testing.assert_allclose(tr.value("pairs", t), np.interp(ts, [1.0, 2.0], [4, 6]), atol=1e-6)
    np.testing.assert_allclose(tr.value("gate", t), _step(ts, [0.5, 1.25, 2.0], [1, 3, 5]), atol=1e-6)
    np.testing.assert_allclose(tr.value("hips.lean", t), np.interp(ts, [0.5, 2.5], [0, 1]), atol=1e-6)


def test_gltf_tracks_survive_package_and_glb_export(tmp_path):
    from skelanim.package.assets import save_package, load_package
    from skelanim.export.gltf import write_glb, gltf_document
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        a = load(_doc().save(tmp_path / "tracks.glb", glb=True))
    save_package(a, tmp_path / "t.spu")
    p = load_package(tmp_path / "t.spu")
    write_glb(p, tmp_path / "back.glb")
    doc, _ = gltf_document(p)
    ex = doc["animations"][[x["name"] for x in doc["animations"]].index("walk")]["extras"]
    assert [e["name"] for e in ex["events"]] == ["breath", "step_l", "step_r", "breath"]
    assert "curves" not in doc["animations"][[x["name"] for x in doc["animations"]].index("idle")]["extras"]
    b = load(tmp_path / "back.glb")
    src, got = a.tracks["walk"], b.tracks["walk"]
    assert got.events == src.events
    t = np.random.default_rng(4).uniform(-0.5, 2.5, 50)
    for name in ("sweat", "gate", "pairs", "hips.lean"):
        np.testing.assert_array_equal(got.value(name, t), src.value(name, t))
    json.dumps(ex)                                                    # plain JSON


def _fbx_asset(tmp_path):
    path = tmp_path / "props.fbx"
    write_fbx_curves(path)
    return load(path)


def test_fbx_user_property_curves_match_the_files_keys(tmp_path):
    """Footstep: linear 0 -> 1, cubic (flat tangents) 1 -> 0.2, constant 0.2 then a jump to 0.8;
    Blend (on the child bone) linear; the stack starts at 0.25 s. The closed form of the file's keys
    (a flat-tangent Bezier segment with evenly spaced handles is the smoothstep) is the reference."""
    a = _fbx_asset(tmp_path)
    tr = a.tracks["Take 001"]
    assert set(tr.curves) == {"Root.Footstep", "Bone.Blend"}
    rng = np.random.default_rng(5)
    t = np.r_[rng.uniform(0, 1.75, 200), 0.0, 0.5, 1.0, 1.25, 1.2499, 1.75]     # clip-local
    ref_step, ref_blend = smoothstep_reference(t + 0.25)
    scale = 1.0                                                                  # the curve's range
    from skelanim.offline.fbx import TOLERANCE               # the importer's bound, × the range
    np.testing.assert_allclose(tr.value("Root.Footstep", t), ref_step, atol=1.5 * TOLERANCE * scale)
    np.testing.assert_allclose(tr.value("Bone.Blend", t), ref_blend, atol=1e-6)
    # the step at 1.25 s (file time 1.5) is exact: right-continuous like clip keys
    assert tr.value("Root.Footstep", [1.25])[0] == pytest.approx(0.8, abs=1e-6)
    assert tr.value("Root.Footstep", [1.25 - 1e-4])[0] == pytest.approx(0.2, abs=1e-6)
    # a user property whose curve node has no curves (Maya's lockInfluenceWeights) is no curve
    assert "Root.Static" not in tr.curves


def test_fbx_user_curves_survive_package_and_glb(tmp_path):
    from skelanim.package.assets import save_package, load_package
    from skelanim.export.gltf import write_glb
    a = _fbx_asset(tmp_path)
    save_package(a, tmp_path / "p.spu")
    write_glb(load_package(tmp_path / "p.spu"), tmp_path / "p.glb")
    b = load(tmp_path / "p.glb")
    t = np.random.default_rng(6).uniform(0, 1.75, 50)
    for name in ("Root.Footstep", "Bone.Blend"):
        np.testing.assert_array_equal(b.tracks["Take 001"].value(name, t), a.tracks["Take 001"].value(name, t))


def test_real_maya_file_unkeyed_user_properties_give_no_curves():
    from conftest import asset
    a = load(asset("features/fbx/maya_dual_quaternion_7500_ascii.fbx"))
    assert not any(tr.curves for tr in a.tracks.values())
