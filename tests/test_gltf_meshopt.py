"""EXT_meshopt_compression files, as gltfpack writes them, read as their uncompressed twins.

gltfpack (npm, meshoptimizer's own glTF packer) writes each shared glTF three ways: quantized only
(KHR_mesh_quantization, no meshopt), ``-c`` (the same quantized data through the meshopt codecs,
lossless) and ``-cc`` (plus the QUATERNION and EXPONENTIAL filters, which re-quantize rotations and
positions). ``-c`` must load as exactly the quantized file; ``-cc`` within the filters' precision. The
quantized file itself is read by the spec-exact path the other glTF tests check.
"""
import os
import shutil
import subprocess
from pathlib import Path

import numpy as np
import pytest

import skelanim
from conftest import asset
from skelanim.runtime import Pose, pose_to_world


def _node_modules():
    for d in (os.environ.get("SKELANIM_NODE_CACHE"), str(Path.home() / ".cache" / "skelanim-node")):
        if d and (Path(d) / "node_modules" / "gltfpack").is_dir():
            return Path(d) / "node_modules"
    return None


def _pack(src, out, *flags):
    mods = _node_modules()
    if shutil.which("node") is None or mods is None:
        pytest.skip("node and the npm package gltfpack are needed (.ci/run installs them)")
    r = subprocess.run(["node", str(mods / "gltfpack" / "cli.js"), "-i", str(src), "-o", str(out), *flags],
                       capture_output=True, text=True, timeout=300)
    assert r.returncode == 0 and out.exists(), r.stderr or r.stdout
    return out


@pytest.fixture(scope="module")
def packed(tmp_path_factory):
    d = tmp_path_factory.mktemp("gltfpack")
    out = {}
    for rel in ("gltf/Fox.glb", "gltf/CesiumMan.gltf"):
        src = asset(rel)
        out[src.stem] = {k: _pack(src, d / f"{src.stem}_{k}.glb", *flags)
                         for k, flags in (("q", ()), ("c", ("-c",)), ("cc", ("-cc",)))}
    return out


def _skinned(a, ci, t):
    """Every skinned vertex of the asset at clip ci's time t, (V, 3) float64."""
    from skelanim.runtime import skin_mesh, skinning_matrices
    W = pose_to_world(a.skeleton, Pose(*a.clips[ci].sample(np.array([t]), loop=False)))
    M = skinning_matrices(a.skeleton, W)
    return np.concatenate([skin_mesh(M, m.positions, s)[0].astype(np.float64) for m, s in zip(a.meshes, a.skins)])


def _hausdorff(A, B):
    """The symmetric Hausdorff distance of two point sets (gltfpack welds and reorders vertices)."""
    def one_way(X, Y):
        return max(np.sqrt(((X[k:k + 256, None] - Y[None]) ** 2).sum(-1)).min(1).max() for k in range(0, len(X), 256))
    return max(one_way(A, B), one_way(B, A))


def _views(path):
    import json
    import struct
    d = path.read_bytes()
    doc = json.loads(d[20:20 + struct.unpack_from("<I", d, 12)[0]])
    return doc, [v["extensions"]["EXT_meshopt_compression"] for v in doc["bufferViews"]
                 if "EXT_meshopt_compression" in v.get("extensions", {})]


@pytest.mark.parametrize("name, rel", [("Fox", "gltf/Fox.glb"), ("CesiumMan", "gltf/CesiumMan.gltf")])
def test_meshopt_compressed_files_show_what_their_uncompressed_twin_and_the_source_show(packed, name, rel):
    """``-c`` (lossless codecs) gives the quantized file's skinned mesh exactly, ``-cc`` (filters)
    within 1e-3 of the diagonal, and both the source's, re-encoded by gltfpack (its own welding,
    quantization and 30 Hz resampling of the animation), within 5e-3 (measured 5e-5 to 2.0e-3), at
    two times of every clip."""
    src = skelanim.load(asset(rel))
    q, c, cc = (skelanim.load(packed[name][k]) for k in ("q", "c", "cc"))
    for kind in ("c", "cc"):
        doc, views = _views(packed[name][kind])
        assert "EXT_meshopt_compression" in doc["extensionsRequired"] and views
    assert {v["mode"] for v in _views(packed[name]["c"])[1]} >= {"ATTRIBUTES", "TRIANGLES"}
    assert {v.get("filter", "NONE") for v in _views(packed[name]["cc"])[1]} > {"NONE"}
    diag = src.meshes[0].bbox_diagonal()
    for other in (c, cc):
        assert other.skeleton.names == q.skeleton.names and [x.name for x in other.clips] == [x.name for x in q.clips]
        np.testing.assert_array_equal(other.skeleton.parents, q.skeleton.parents)
    for ci, clip in enumerate(src.clips):
        for t in (0.0, 0.37 * clip.duration):
            S, Q = _skinned(src, ci, t), _skinned(q, ci, t)
            assert _hausdorff(_skinned(c, ci, t), Q) == 0.0
            assert _hausdorff(_skinned(cc, ci, t), Q) < 1e-3 * diag
            assert _hausdorff(Q, S) < 5e-3 * diag, (clip.name, t)


def test_a_view_on_the_fallback_buffer_or_corrupt_compressed_bytes_are_refused(packed, tmp_path):
    import json
    import struct
    from skelanim.errors import SkelanimError
    src = packed["Fox"]["c"]
    d = bytearray(src.read_bytes())
    n = struct.unpack_from("<I", d, 12)[0]
    doc = json.loads(d[20:20 + n])
    binary = bytes(d[20 + n:])

    def write(doc_, name, blob=binary):
        js = json.dumps(doc_).encode()
        js += b" " * ((-len(js)) % 4)
        body = struct.pack("<II", len(js), 0x4E4F534A) + js + blob
        p = tmp_path / name
        p.write_bytes(b"glTF" + struct.pack("<II", 2, 12 + len(body)) + body)
        return p

    i = next(k for k, v in enumerate(doc["bufferViews"]) if "EXT_meshopt_compression" in v.get("extensions", {}))
    plain = json.loads(json.dumps(doc))
    del plain["bufferViews"][i]["extensions"]                      # a view left on the fallback
    with pytest.raises(SkelanimError, match="fallback"):
        skelanim.load(write(plain, "plain.glb"))
    bad = json.loads(json.dumps(doc))
    bad["bufferViews"][i]["extensions"]["EXT_meshopt_compression"]["count"] += 1
    with pytest.raises(SkelanimError, match="byteLength"):
        skelanim.load(write(bad, "count.glb"))
    e = doc["bufferViews"][i]["extensions"]["EXT_meshopt_compression"]
    blob = bytearray(binary)
    start = 8 + e.get("byteOffset", 0)                              # (the BIN chunk's 8-byte header)
    blob[start] ^= 0xFF                                            # the codec's header byte
    with pytest.raises(SkelanimError, match="corrupt"):
        skelanim.load(write(doc, "flip.glb", bytes(blob)))
