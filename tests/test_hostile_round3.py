"""Hostile input found by an independent audit (2026-12-17): each case gave a wrong acceptance, a
hang, gigabytes, code run from the current folder or an internal error; each is now a clear
SkelanimError (exit 2 in the CLI) or handled."""
import shutil

import numpy as np
import pytest

import skelanim
from conftest import asset
from skelanim.cli import main
from skelanim.errors import DataError, HierarchyError, SkelanimError


def test_an_empty_skeleton_is_refused():
    with pytest.raises(HierarchyError, match="at least one joint"):
        skelanim.Skeleton.build([], [], np.zeros((0, 3)), np.zeros((0, 4)))
    with pytest.raises(DataError, match="whole numbers"):
        skelanim.Skeleton.build(["a", "b"], [-1, 0.5], np.zeros((2, 3)), np.tile([0, 0, 0, 1.0], (2, 1)))


def test_fbx_import_runs_no_module_from_the_current_folder(tmp_path, monkeypatch):
    """The FBX worker ran ``python -m``, which puts the current folder first on its module path: a
    ufbx.py beside a downloaded model ran when the model was opened there."""
    shutil.copy(asset("fbx/max7_skin_5000_binary.fbx"), tmp_path / "model.fbx")
    (tmp_path / "ufbx.py").write_text("open('HIJACKED', 'w').write('ran')\nraise SystemExit('ERROR: hijacked')\n")
    monkeypatch.chdir(tmp_path)
    a = skelanim.load("model.fbx")
    assert a.skeleton.num_joints > 1 and not (tmp_path / "HIJACKED").exists()


def test_a_compressed_clip_claiming_more_frames_than_allowed_is_refused():
    """A 2 KB package whose CLPZ header claimed 2^28 frames, every one kept (an empty keys table)
    and every track constant (no byte per frame), took 4.4 GB and 18 s to open."""
    from skelanim.builtin import character
    from skelanim.compress import CompressionSettings, CompressedClip, compress_clip
    from skelanim.compress.layout import MAX_FRAMES
    from skelanim.errors import CompressionError
    a = character()
    cc, _ = compress_clip(a.skeleton, a.clips[0], CompressionSettings(unit_cm=100.0))
    d = dict(cc.data, keys=np.zeros(0, np.int64))
    for frames in (MAX_FRAMES + 1, 1 << 28, 0):
        with pytest.raises(CompressionError, match=f"claims {frames} frames"):
            CompressedClip(cc.name, cc.fps, frames, cc.num_joints, d)


def test_extract_and_chunk_do_not_overwrite_their_input(tmp_path, capsys):
    pkg = tmp_path / "p.spu"
    assert main(["convert", "builtin", "-o", str(pkg)]) == 0
    before = pkg.read_bytes()
    assert main(["extract", str(pkg), "--type", "META", "--name", "asset", "-o", str(pkg)]) == 2
    raw = tmp_path / "raw.bin"
    raw.write_bytes(b"\x00\x01\x02")
    assert main(["chunk", str(raw), "--type", "USER", "--name", "n", "-o", str(raw)]) == 2
    assert pkg.read_bytes() == before and raw.read_bytes() == b"\x00\x01\x02"
    assert capsys.readouterr().err.count("it would be overwritten") == 2


def _payload(head: str) -> bytes:
    import struct
    h = head.encode()
    return struct.pack("<I", len(h)) + h + b"\0" * 64


@pytest.mark.parametrize("desc", ['["<f4", [1000000000000000000000000000000], 0]', '["<f4", [3], Infinity]'])
def test_array_descriptions_out_of_any_range_are_format_errors(desc):
    """A shape of 10^30 overflowed int64, an offset of Infinity overflowed int(): internal errors."""
    from skelanim.errors import FormatError
    from skelanim.package import arrays
    with pytest.raises(FormatError):
        arrays.decode(_payload('{"kind": "skeleton", "meta": {}, "arrays": {"x": %s}}' % desc), "skeleton")


def test_json_nested_past_the_interpreter_and_numbers_past_4300_digits_are_format_errors(tmp_path):
    from skelanim.errors import FormatError, SkelanimError
    from skelanim.package import arrays
    deep = "[" * 100000 + "]" * 100000
    with pytest.raises(FormatError, match="not valid"):
        arrays.decode(_payload('{"kind": "skeleton", "meta": {"x": %s}, "arrays": {}}' % deep))
    g = tmp_path / "big.gltf"
    g.write_text('{"asset": {"version": "2.0"}, "nodes": [], "accessors": [{"count": %s}]}' % ("9" * 5000))
    with pytest.raises(SkelanimError, match="number too long"):
        skelanim.load(g)


def test_frame_rates_outside_a_millisecond_to_a_microsecond_grid_are_refused(tmp_path):
    """BVH ``Frame Time: 1e300`` and a package's fps of 1e-300 loaded; a GLB written from them held
    Infinity (which skelanim itself refuses to read) and a GIF's frame duration overflowed."""
    from conftest import TWO_JOINT_BVH_HEAD
    from skelanim import Clip
    J = 2
    z = np.zeros((2, J, 3), np.float32)
    r = np.tile(np.array([0, 0, 0, 1], np.float32), (2, J, 1))
    for fps in (1e-300, 1e30, 1e7):
        with pytest.raises(DataError, match="outside"):
            Clip("c", fps, z, r, z + 1)
    Clip("c", 1e-3, z, r, z + 1), Clip("c", 1e6, z, r, z + 1)
    for ft in ("1e300", "1e-44"):
        p = tmp_path / f"ft{ft}.bvh"
        p.write_text(TWO_JOINT_BVH_HEAD.replace("FRAMES", "1").replace("0.033333", ft) + "0 " * 9 + "\n")
        with pytest.raises(SkelanimError, match="frame time .* is outside"):
            skelanim.load(p)


def test_bvh_export_of_a_chain_deeper_than_the_recursion_limit(tmp_path):
    from skelanim import Asset, Clip, Skeleton
    from skelanim.export import write_bvh
    J = 3000
    sk, _ = Skeleton.build([f"j{i}" for i in range(J)], np.arange(J) - 1, np.tile([0, 1.0, 0], (J, 1)),
                           np.tile([0, 0, 0, 1.0], (J, 1)))
    c = Clip("c", 30, np.tile(sk.rest_translations, (2, 1, 1)), np.tile(sk.rest_rotations, (2, 1, 1)),
             np.ones((2, J, 3), np.float32))
    write_bvh(Asset(sk, [c]), tmp_path / "deep.bvh")
    b = skelanim.load(tmp_path / "deep.bvh")
    assert b.skeleton.num_joints == J and list(b.skeleton.parents[:3]) == [-1, 0, 1]


@pytest.mark.parametrize("backend", ["auto", "numpy"])
def test_rows_out_of_range_are_data_errors_not_heap_reads(backend):
    """sample_frames past the clip's frames, and blend_layers past its layer rows, returned memory
    past the arrays (the compiled kernels skip bounds checks) or a bare IndexError."""
    from skelanim.runtime import Pose, blend_layers, sample_frames
    F, J = 12, 3
    T = np.zeros((F, J, 3), np.float32); S = np.ones((F, J, 3), np.float32)
    R = np.tile(np.array([0, 0, 0, 1], np.float32), (F, J, 1))
    for f0 in ([20], [1 << 40], [-1]):
        with pytest.raises(DataError, match="out of range"):
            sample_frames(T, R, S, np.array(f0), np.array([0]), np.array([0.5], np.float32), backend=backend)
    p = sample_frames(T, R, S, np.array([11]), np.array([0]), np.array([0.5], np.float32), backend=backend)
    assert np.isfinite(p.rotations).all()
    layers = Pose(np.zeros((1, 2, J, 3), np.float32), np.tile(np.array([0, 0, 0, 1], np.float32), (1, 2, J, 1)),
                  np.ones((1, 2, J, 3), np.float32))
    rest = Pose(T[0], R[0], S[0])
    args = (np.ones((1, 1), np.float32), np.ones((1, J), np.float32), np.zeros((1, 1), np.int64),
            np.zeros((1, 1), np.int8), rest)
    for row in (2, 10 ** 10, -2):
        with pytest.raises(DataError, match="layer row"):
            blend_layers(layers, np.array([[row]]), *args, backend=backend)
    assert np.isfinite(blend_layers(layers, np.array([[1]]), *args, backend=backend).rotations).all()


def test_names_holding_terminal_escapes_are_printed_escaped(tmp_path, capsys):
    """``info --tree``, ``ls`` and the clip listing of an error printed names raw: a name could clear
    the screen, retitle the terminal or forge a second ``skelanim: error:`` line."""
    from skelanim import Asset, Clip, Skeleton
    from skelanim.package.assets import save_package
    evil = "\x1b[2Jx\nskelanim: error: fake"
    sk, _ = Skeleton.build(["root", evil], [-1, 0], np.zeros((2, 3)), np.tile([0, 0, 0, 1.0], (2, 1)))
    c = Clip(evil, 30, np.zeros((2, 2, 3), np.float32), np.tile(np.array([0, 0, 0, 1], np.float32), (2, 2, 1)),
             np.ones((2, 2, 3), np.float32))
    p = tmp_path / "evil.spu"
    save_package(Asset(sk, [c]), p)
    capsys.readouterr()
    assert main(["info", str(p), "--tree"]) == 0
    assert main(["ls", str(p)]) == 0
    assert main(["bake", str(p), "--clip", "nope", "-o", str(tmp_path / "x.npz")]) == 2
    out = capsys.readouterr()
    assert "\x1b" not in out.out + out.err
    assert sum(ln.startswith("skelanim: error:") for ln in out.err.splitlines()) == 1
    assert "\\x1b[2Jx\\nskelanim: error: fake" in out.err


def test_a_crowd_larger_than_the_machine_is_a_data_error(builtin):
    with pytest.raises(DataError, match="GiB; this machine has"):
        skelanim.Crowd(builtin.skeleton, builtin.clips, 10 ** 12)


def test_compressing_a_skeleton_whose_search_tables_cannot_fit_is_refused_up_front():
    """A 10,000-deep chain took 7 GB (the search's (J, J) tables); refused before any is built."""
    from skelanim import Clip, Skeleton
    from skelanim.compress import CompressionSettings, compress_clip
    from skelanim.errors import CompressionError
    J = 10000
    sk, _ = Skeleton.build([f"j{i}" for i in range(J)], np.arange(J) - 1, np.tile([0, 1.0, 0], (J, 1)),
                           np.tile([0, 0, 0, 1.0], (J, 1)))
    c = Clip("c", 30, np.tile(sk.rest_translations, (2, 1, 1)), np.tile(sk.rest_rotations, (2, 1, 1)),
             np.ones((2, J, 3), np.float32))
    with pytest.raises(CompressionError, match="GiB to compress"):
        compress_clip(sk, c, CompressionSettings(threshold_deg=0.5))


def _skinned_gltf(path, weights, material=None):
    """Two joints and a triangle whose three vertices have ``weights`` (3, 4) on joints 0, 1."""
    from gltf_build import GltfBuilder
    g = GltfBuilder()
    root = g.node(name="root")
    g.node(parent=root, name="tip", translation=[0, 1, 0])
    P = np.array([[0, 0, 0], [1, 0, 0], [0, 1, 0]], np.float32)
    prim = {"attributes": {"POSITION": g.accessor(P),
                           "JOINTS_0": g.accessor(np.tile([0, 1, 0, 0], (3, 1)), 5121),
                           "WEIGHTS_0": g.accessor(np.asarray(weights, np.float32))}}
    if material is not None:
        prim["material"] = material
    g.node(mesh=g.mesh([prim]), skin=g.skin([0, 1], np.tile(np.eye(4), (2, 1, 1))), name="body")
    g.save(path)
    return path


def test_gltf_skin_weights_and_material_indices_keep_the_specs_rules(tmp_path):
    """Negative weights and a material index past the file's materials were taken silently; a
    vertex with every weight 0 is bound to its first joint, and now says so."""
    from skelanim.errors import SkelanimError
    ok = [[1, 0, 0, 0], [0.5, 0.5, 0, 0], [0, 1, 0, 0]]
    assert skelanim.load(_skinned_gltf(tmp_path / "ok.gltf", ok)).skins
    with pytest.raises(SkelanimError, match="skin weight -5 is negative"):
        skelanim.load(_skinned_gltf(tmp_path / "neg.gltf", [[-5, 6, 0, 0]] + ok[1:]))
    with pytest.raises(SkelanimError, match="material: index 3 out of range"):
        skelanim.load(_skinned_gltf(tmp_path / "mat.gltf", ok, material=3))
    with pytest.warns(UserWarning, match="1 of 3 vertices have all skin weights 0"):
        skelanim.load(_skinned_gltf(tmp_path / "zero.gltf", [[0, 0, 0, 0]] + ok[1:]))


def test_a_damaged_bvh_row_inside_the_motion_is_refused(tmp_path):
    """Skipped with a warning, it moved every later frame one frame earlier (the last row alone may
    still be dropped with a warning: test_hostile_input)."""
    from conftest import TWO_JOINT_BVH_HEAD
    from skelanim.errors import SkelanimError
    rows = ["0 0 0 0 0 0 0 0 0", "1 0 0 0 0 0 0 0", "2 0 0 0 0 0 0 0 0", "3 0 0 0 0 0 0 0 0"]
    p = tmp_path / "row.bvh"
    p.write_text(TWO_JOINT_BVH_HEAD.replace("FRAMES", "4") + "\n".join(rows) + "\n")
    with pytest.raises(SkelanimError, match="MOTION row 2 has 8 values, the HIERARCHY declares 9"):
        skelanim.load(p)


def test_typed_arrays_of_the_wrong_kind_misaligned_or_shaped_by_a_dict_are_refused():
    from skelanim.errors import FormatError
    from skelanim.package import arrays
    good = arrays.encode("clip", {"translations": np.zeros((2, 1, 3), np.float32)}, {"fps": 30})
    assert arrays.decode(good, "clip", kinds={"translations": "f"})[1]["translations"].shape == (2, 1, 3)
    ints = arrays.encode("clip", {"translations": np.zeros((2, 1, 3), np.int32)}, {"fps": 30})
    with pytest.raises(FormatError, match="holds <i4, expected floats"):
        arrays.decode(ints, "clip", kinds={"translations": "f"})
    for desc in ('["<f4", [3], 1]', '["<f4", {"3": 0}, 0]'):
        with pytest.raises(FormatError):
            arrays.decode(_payload('{"kind": "clip", "meta": {}, "arrays": {"x": %s}}' % desc))


def test_a_slow_fbx_import_says_what_it_does(monkeypatch, capsys):
    """ozz's FBX took 4 s to open without a word (its cubic curves are evaluated and resampled):
    a worker still running after SAY_AFTER_S says so on stderr, and -q keeps it quiet."""
    from skelanim import console
    from skelanim.offline import fbx
    monkeypatch.setattr(fbx, "SAY_AFTER_S", 0.01)
    a = skelanim.load(asset("fbx/max7_skin_5000_binary.fbx"))
    assert a.skeleton.num_joints > 1
    assert "ufbx evaluates its curves in a child process" in capsys.readouterr().err
    monkeypatch.setattr(console, "level", console.QUIET)
    skelanim.load(asset("fbx/max7_skin_5000_binary.fbx"))
    assert capsys.readouterr().err == ""


@pytest.mark.parametrize("cap", ["1", "120000000"])
def test_the_fbx_worker_runs_under_a_memory_cap(tmp_path, monkeypatch, capsys, cap):
    """The FBX worker had no memory cap: a file that makes the parser allocate without end took the
    machine's memory. It runs under RLIMIT_DATA (three quarters of the machine's memory, or
    SKELANIM_FBX_MEMORY_BYTES): past it (ufbx's own allocations, Python's, the BLAS library's), the
    import is refused naming the file, the cap and the variable; exit 2, no traceback."""
    import os
    from skelanim.offline import fbx
    path = asset("fbx/ozz_pab_locomotions.fbx")
    monkeypatch.setenv("SKELANIM_FBX_MEMORY_BYTES", cap)
    before = dict(os.environ)
    with pytest.raises(skelanim.errors.ImporterError, match="more memory than the parser's cap") as e:
        fbx.load_fbx(path)
    assert str(path) in str(e.value) and "SKELANIM_FBX_MEMORY_BYTES" in str(e.value)
    assert dict(os.environ) == before
    assert main(["info", str(path)]) == 2
    err = capsys.readouterr().err
    assert "parser's cap" in err and "Traceback" not in err
    monkeypatch.delenv("SKELANIM_FBX_MEMORY_BYTES")
    assert fbx.load_fbx(path).skeleton.num_joints == 67       # the default cap: 3/4 of this machine's


def test_the_default_fbx_memory_cap_is_three_quarters_of_the_machine():
    import os
    from skelanim.offline import fbx
    assert fbx.memory_cap() == os.sysconf("SC_PHYS_PAGES") * os.sysconf("SC_PAGE_SIZE") * 3 // 4 > 2**30


@pytest.mark.parametrize("value, ok", [("abc", False), ("-5", False), ("1e3x", False), ("none", True), ("0", True),
                                       ("8G", True), ("", True)])
def test_the_fbx_memory_variable_is_read_as_a_size(monkeypatch, capsys, value, ok):
    """``SKELANIM_FBX_MEMORY_BYTES=abc`` failed inside the worker ('the FBX parser failed (exit 1):
    ValueError: invalid literal for int()'), and -5 silently meant no cap. It is read as
    ``--max-memory`` sizes are (512M, 8G; none or 0: no cap), in the parent, and a bad one is said."""
    monkeypatch.setenv("SKELANIM_FBX_MEMORY_BYTES", value)
    path = asset("fbx/max7_skin_5000_binary.fbx")
    rc = main(["info", str(path)])
    err = capsys.readouterr().err
    if ok:
        assert rc == 0, err
    else:
        assert rc == 2 and f"$SKELANIM_FBX_MEMORY_BYTES: expected a size such as 512M, 8G or none, got {value!r}" in err
