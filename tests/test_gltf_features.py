"""glTF features the shared assets lack: STEP and CUBICSPLINE samplers, external buffers, clips that
start late, two JOINTS/WEIGHTS sets (8 influences), node matrices, and bad indices."""
import json
import struct

import numpy as np
import pytest

from skelanim.bake import bake
from skelanim.errors import ImporterError
from skelanim.io import load
from skelanim.math import quat_from_axis_angle, qangle, trs_to_mat


def _write(tmp_path, mutate=None):
    blobs = []

    def add(arr, comp):
        a = np.ascontiguousarray(arr)
        off = sum(len(b) for b in blobs)
        blobs.append(a.tobytes() + b"\0" * ((-a.nbytes) % 4))
        return off, a.nbytes

    views, accessors = [], []

    def accessor(arr, comp, typ, ctype):
        off, n = add(arr, comp)
        views.append({"buffer": 0, "byteOffset": off, "byteLength": n})
        acc = {"bufferView": len(views) - 1, "componentType": ctype, "count": len(arr), "type": typ}
        if typ == "SCALAR" and ctype == 5126:
            acc["min"], acc["max"] = [float(arr.min())], [float(arr.max())]
        if typ == "VEC3" and ctype == 5126:
            acc["min"], acc["max"] = arr.min(0).tolist(), arr.max(0).tolist()
        accessors.append(acc)
        return len(accessors) - 1

    # a 4-vertex quad strip skinned to 3 joints, 8 weights per vertex over two sets
    pos = np.array([[0, 0, 0], [1, 0, 0], [0, 1, 0], [1, 1, 0]], np.float32)
    idx = np.array([0, 1, 2, 1, 3, 2], np.uint16)
    j0 = np.array([[0, 1, 2, 0]] * 4, np.uint16)
    w0 = np.array([[0.3, 0.2, 0.1, 0.05]] * 4, np.float32)
    j1 = np.array([[1, 2, 0, 1]] * 4, np.uint16)
    w1 = np.array([[0.25, 0.05, 0.03, 0.02]] * 4, np.float32)     # sum 1.0, top-4: .3 .25 .2 .1
    ibm = np.stack([np.linalg.inv(trs_to_mat([0, i, 0], [0, 0, 0, 1], [1, 1, 1])).T for i in range(3)]).astype(np.float32)
    t_in = np.array([0.5, 1.0, 1.5], np.float32)                    # clip starts at 0.5 s
    step_out = np.array([[0, 1, 0], [0, 2, 0], [0, 3, 0]], np.float32)
    q = quat_from_axis_angle([0, 0, 1], np.radians([0, 60, 90])).astype(np.float32)
    tang = np.array([[0, 0, 0.3, 0], [0, 0, -0.2, 0], [0, 0, 0.1, 0]], np.float32)
    cubic = np.stack([tang, q, tang * 0.5], 1).reshape(-1, 4)       # in-tangent, value, out-tangent
    a_pos = accessor(pos, 5126, "VEC3", 5126)
    a_idx = accessor(idx, 5123, "SCALAR", 5123)
    a_j0, a_w0 = accessor(j0, 5123, "VEC4", 5123), accessor(w0, 5126, "VEC4", 5126)
    a_j1, a_w1 = accessor(j1, 5123, "VEC4", 5123), accessor(w1, 5126, "VEC4", 5126)
    a_ibm = accessor(ibm.reshape(3, 16), 5126, "MAT4", 5126)
    a_tin = accessor(t_in, 5126, "SCALAR", 5126)
    a_step = accessor(step_out, 5126, "VEC3", 5126)
    a_cubic = accessor(cubic, 5126, "VEC4", 5126)
    doc = {
        "asset": {"version": "2.0"}, "scene": 0, "scenes": [{"nodes": [0, 4]}],
        "nodes": [
            {"name": "root", "children": [1], "matrix": trs_to_mat([0, 0, 1], quat_from_axis_angle([1, 0, 0], -np.pi / 2),
                                                                   [1, 1, 1]).T.ravel().tolist()},
            {"name": "a", "children": [2]},
            {"name": "b", "translation": [0, 1, 0], "children": [3]},
            {"name": "c", "translation": [0, 1, 0]},
            {"name": "mesh", "mesh": 0, "skin": 0},
        ],
        "meshes": [{"name": "quad", "primitives": [{"attributes": {"POSITION": a_pos, "JOINTS_0": a_j0, "WEIGHTS_0": a_w0,
                                                                   "JOINTS_1": a_j1, "WEIGHTS_1": a_w1},
                                                    "indices": a_idx}]}],
        "skins": [{"joints": [1, 2, 3], "inverseBindMatrices": a_ibm}],
        "animations": [{"name": "mix", "samplers": [
            {"input": a_tin, "output": a_step, "interpolation": "STEP"},
            {"input": a_tin, "output": a_cubic, "interpolation": "CUBICSPLINE"}],
            "channels": [{"sampler": 0, "target": {"node": 2, "path": "translation"}},
                         {"sampler": 1, "target": {"node": 1, "path": "rotation"}}]}],
        "buffers": [{"uri": "data.bin", "byteLength": sum(len(b) for b in blobs)}],
        "bufferViews": views, "accessors": accessors,
    }
    if mutate:
        mutate(doc)
    (tmp_path / "data.bin").write_bytes(b"".join(blobs))
    p = tmp_path / "t.gltf"
    p.write_text(json.dumps(doc))
    return p, q, tang


def test_step_cubic_external_buffer_late_start_and_8_influences(tmp_path):
    p, q, tang = _write(tmp_path)
    a = load(p, fps=40)
    c = a.clip("mix")
    assert c.duration == pytest.approx(1.0) and c.fps == pytest.approx(40)
    names = a.skeleton.names
    jb, ja = names.index("b"), names.index("a")
    T, R, S = c.sample([0.0, 0.24, 0.26, 0.5, 1.0], loop=False)
    # STEP: holds the key value until the next key (local time 0.5 = absolute 1.0)
    np.testing.assert_allclose(T[:, jb, 1], [1, 1, 1, 2, 3], atol=1e-5)
    # CUBICSPLINE at local 0.25 (s = 0.5 between keys 0 and 1): Hermite with the file's tangents
    s, dt = 0.5, 0.5
    h = ((2 * s**3 - 3 * s**2 + 1) * q[0] + (s**3 - 2 * s**2 + s) * dt * (tang[0] * 0.5)
         + (-2 * s**3 + 3 * s**2) * q[1] + (s**3 - s**2) * dt * tang[1])
    h /= np.linalg.norm(h)
    r = c.sample([0.25], loop=False).rotations[0, ja]
    assert qangle(r, h) < 1e-4
    # 8 influences in two sets -> the 4 heaviest, renormalized
    skin = a.skins[0]
    np.testing.assert_allclose(np.sort(skin.weights[0])[::-1], np.array([0.3, 0.25, 0.2, 0.1]) / 0.85, atol=1e-6)
    assert a.meta["source_influences"] == 4
    # world matrices include the root node's matrix (Z-up -> Y-up); skinning uses them
    d = bake(a, times=[0.0])
    root = trs_to_mat([0, 0, 1], quat_from_axis_angle([1, 0, 0], -np.pi / 2), [1, 1, 1])
    np.testing.assert_allclose(d["world"][0, names.index("root")], root, atol=1e-6)


def test_bad_joint_index_and_missing_buffer(tmp_path):
    def bad_skin(doc):
        doc["skins"][0]["joints"] = [1, 2]          # JOINTS_* reference joint 2 of 2
        del doc["skins"][0]["inverseBindMatrices"]
    p, _, _ = _write(tmp_path, bad_skin)
    with pytest.raises(ImporterError, match="out of range"):
        load(p)
    p, _, _ = _write(tmp_path)
    (tmp_path / "data.bin").unlink()
    with pytest.raises(ImporterError, match="data.bin"):
        load(p)


def test_nan_keys_rejected(tmp_path):
    p, _, _ = _write(tmp_path)
    raw = bytearray((tmp_path / "data.bin").read_bytes())
    doc = json.loads(p.read_text())
    acc = doc["accessors"][-2]                       # the STEP output
    off = doc["bufferViews"][acc["bufferView"]]["byteOffset"]
    raw[off:off + 4] = struct.pack("<f", float("nan"))
    (tmp_path / "data.bin").write_bytes(bytes(raw))
    with pytest.raises(ImporterError, match="NaN"):
        load(p)


def _add_sparse(tmp_path, p, indices, values, base=True):
    """Give the POSITION accessor a sparse substitution (and, with base=False, no buffer view)."""
    doc = json.loads(p.read_text())
    raw = bytearray((tmp_path / "data.bin").read_bytes())

    def view(b):
        off = len(raw)
        raw.extend(b + b"\0" * ((-len(b)) % 4))
        doc["bufferViews"].append({"buffer": 0, "byteOffset": off, "byteLength": len(b)})
        return len(doc["bufferViews"]) - 1

    acc = doc["accessors"][doc["meshes"][0]["primitives"][0]["attributes"]["POSITION"]]
    acc["sparse"] = {"count": len(indices),
                     "indices": {"bufferView": view(np.asarray(indices, np.uint16).tobytes()), "componentType": 5123},
                     "values": {"bufferView": view(np.asarray(values, np.float32).tobytes())}}
    if not base:
        del acc["bufferView"]
    acc["min"], acc["max"] = [-5.0, -5.0, -5.0], [5.0, 5.0, 5.0]
    doc["buffers"][0]["byteLength"] = len(raw)
    (tmp_path / "data.bin").write_bytes(bytes(raw))
    p.write_text(json.dumps(doc))


def test_sparse_accessor_substitutes_values(tmp_path):
    p, _, _ = _write(tmp_path)
    _add_sparse(tmp_path, p, [3, 1], [[2, 2, 0], [3, 0, 0]])
    pos = load(p).meshes[0].positions
    np.testing.assert_allclose(pos, [[0, 0, 0], [3, 0, 0], [0, 1, 0], [2, 2, 0]])
    # no buffer view: the base is zeros
    p, _, _ = _write(tmp_path)
    _add_sparse(tmp_path, p, [2], [[1, 1, 1]], base=False)
    np.testing.assert_allclose(load(p).meshes[0].positions, [[0, 0, 0], [0, 0, 0], [1, 1, 1], [0, 0, 0]])


def test_sparse_index_out_of_range(tmp_path):
    p, _, _ = _write(tmp_path)
    _add_sparse(tmp_path, p, [4], [[2, 2, 0]])
    with pytest.raises(ImporterError, match="sparse index 4 out of range"):
        load(p)
