"""A second new user's trial (README first, then hostile input): each test is one thing that went
wrong, fixed. Bad input ends in one line, ``skelanim: error: <file>: <problem>``, exit 2, and no
file; the Python API raises a SkelanimError subclass that says what it expected."""
import os
import signal
import subprocess
import sys
import time

import numpy as np
import pytest

import skelanim
from conftest import TWO_JOINT_BVH_HEAD
from skelanim.cli import main
from skelanim.errors import DataError, SkelanimError, UsageError


def _error(capsys, argv):
    """``main(argv)`` fails in the project's format; returns the error line."""
    assert main(argv) == 2, argv
    cap = capsys.readouterr()
    lines = cap.err.splitlines()
    assert lines and lines[0].startswith("skelanim: error: "), cap.err
    assert "Traceback" not in cap.err and cap.out == "", cap.err
    return lines[0]


def _cli(*args, timeout=120, **kw):
    env = dict(os.environ, PYTHONWARNINGS="ignore")
    return subprocess.run([sys.executable, "-m", "skelanim.cli", *args], capture_output=True, text=True,
                          timeout=timeout, env=env, **kw)


_BVH = TWO_JOINT_BVH_HEAD.replace("FRAMES", "3") + """0 0 0 0 0 0 0 0 0
1 0 0 5 2 1 3 0 -4
2 0 0 10 4 2 6 0 -8
"""


def _bvh(tmp_path, text=_BVH, name="m.bvh", encoding="utf-8"):
    p = tmp_path / name
    p.write_bytes(text.encode(encoding))
    return p


# ---------------------------------------------------------------------------------------- render / demo
def test_a_gif_of_a_one_frame_clip_is_written(tmp_path, capsys):
    """A one-key clip (the shared Blender sausage's 'Base', max7's '(internal)', a static glTF) made
    a one-frame GIF, which PIL refused with a list of delays: exit 3, 'internal error ... TypeError'."""
    from conftest import gl_context
    gl_context()
    from PIL import Image
    out = tmp_path / "one.gif"
    assert main(["render", "--clip", "walk", "--fps", "0.01", "--size", "32x24", "-o", str(out)]) == 0
    assert "wrote" in capsys.readouterr().err
    assert Image.open(out).n_frames == 1


def test_demo_refuses_a_still_before_drawing_240_frames(capsys, tmp_path):
    """``demo -o x.png`` drew the whole 8 s video, kept its first frame and said '8.0 s of video'."""
    out = tmp_path / "demo.png"
    t0 = time.perf_counter()
    assert _error(capsys, ["demo", "-o", str(out)]) == (
        f"skelanim: error: {out}: demo writes a video; the output must end in .mp4 or .gif (one still: "
        "'skelanim render --time T -o X.png')")
    assert time.perf_counter() - t0 < 5 and not out.exists()


# ---------------------------------------------------------------------------------------- error lines
def test_an_error_about_no_one_file_names_the_commands_input(capsys, tmp_path):
    """An error raised without a file (a joint, a clip, a budget) printed as 'skelanim: error:
    no joint named ...', without the <file> part of the contract."""
    line = _error(capsys, ["bake", "--root", "NoSuchJoint", "--root-motion", "extract", "-o", str(tmp_path / "b.npz")])
    assert line.startswith("skelanim: error: builtin: no joint named 'NoSuchJoint'"), line
    src = _bvh(tmp_path, _BVH.replace("Hips", "a").replace("Spine", "b"), name="ab.bvh")
    line = _error(capsys, ["retarget", str(src), "--to", "builtin", "-o", str(tmp_path / "r.spu")])
    assert line == (f"skelanim: error: {src}: none of its 2 joints ('a', 'b') matches a joint of builtin by name or "
                    "rig convention; give a joint map: --map MAP.json, {\"target joint\": \"source joint\", ...}"), line
    assert not list(tmp_path.glob("*.npz")) and not list(tmp_path.glob("*.spu"))


def test_times_with_an_empty_item_are_refused_not_skipped(capsys, tmp_path):
    """``--times ""`` wrote a bake of no frames and ``--times 1,,2`` one of two, without a word."""
    out = tmp_path / "b.npz"
    for bad in ("", "1,,2", ","):
        assert "argument --times: expected comma-separated numbers" in _error(capsys, ["bake", "--times", bad, "-o", str(out)])
    assert "argument --times: expected finite numbers, got 'nan'" in _error(capsys, ["bake", "--times", "nan", "-o", str(out)])
    assert not out.exists()
    assert main(["bake", "--times", "0.5,", "-o", str(out)]) == 0            # one trailing comma is fine
    assert f"wrote {out}: 1 frame x 22 joints" in capsys.readouterr().err       # was "1 frames"
    assert np.load(out)["times"].tolist() == [0.5]


def test_loops_below_one_is_an_option_error(capsys, tmp_path):
    for bad, said in (("0", "must be >= 1, got 0"), ("1.5", "expected a whole number, got '1.5'")):
        line = _error(capsys, ["render", "--loops", bad, "-o", str(tmp_path / "x.gif")])
        assert line == f"skelanim: error: argument --loops: {said}", line


# ---------------------------------------------------------------------------------------- wrong files
def test_a_file_of_another_format_is_named_by_its_first_bytes(capsys, tmp_path):
    """A BVH named .glb said 'JSON syntax error at line 1 column 1', a package named .glb 'JSON: not
    valid UTF-8 (byte 16)', a GLB named .spu showed its own bytes (magic b'glTF\\x02...')."""
    from skelanim.package.assets import save_package
    walk = _bvh(tmp_path, name="walk.glb")
    assert _error(capsys, ["info", str(walk)]) == \
        f"skelanim: error: {walk}: this is a BVH file (by its first bytes), not .glb: rename it walk.bvh"
    pkg = tmp_path / "pkg.spu"
    save_package(skelanim.load(None), pkg)
    glb = tmp_path / "pkg.glb"
    glb.write_bytes(pkg.read_bytes())
    assert _error(capsys, ["bake", str(glb), "-o", str(tmp_path / "b.npz")]) == \
        f"skelanim: error: {glb}: this is a .spu package (by its first bytes), not .glb: rename it pkg.spu"
    fake = tmp_path / "fake.spu"
    fake.write_bytes(b"glTF\x02\x00\x00\x00" + bytes(40))
    for cmd in ("info", "ls"):
        assert _error(capsys, [cmd, str(fake)]) == (f"skelanim: error: {fake}: not a .spu package (it does not begin "
                                                    "with SKELSPU; it is a GLB (binary glTF) file, by its first bytes)")
    noise = tmp_path / "noise.spu"
    noise.write_bytes(b"\x1b[31mRED" + bytes(40))                   # no bytes of the file are echoed
    assert _error(capsys, ["ls", str(noise)]) == f"skelanim: error: {noise}: not a .spu package (it does not begin with SKELSPU)"
    assert _error(capsys, ["pack", str(pkg), "-o", str(tmp_path / "p.spu")]) == (
        f"skelanim: error: {pkg}: not a chunk file (it does not begin with SKELCHK; it is a .spu package, by its "
        "first bytes; 'skelanim chunk' makes one)")
    bare = tmp_path / "walk"
    bare.write_bytes(walk.read_bytes())
    assert _error(capsys, ["info", str(bare)]) == \
        f"skelanim: error: {bare}: this is a BVH file (by its first bytes), named without a suffix: rename it walk.bvh"
    other = tmp_path / "notes"                                      # was: unsupported file type ''
    other.write_text("hello\n")
    assert _error(capsys, ["info", str(other)]) == (f"skelanim: error: {other}: no file suffix to tell its format by "
                                                    "(supported: builtin, .bvh, .gltf, .glb, .fbx, .spu)")
    gltf_as_glb = tmp_path / "g.glb"                                # glTF JSON named .glb still loads
    gltf_as_glb.write_text('{"asset": {"version": "2.0"}}')
    assert "has nothing to import" in _error(capsys, ["info", str(gltf_as_glb)])


@pytest.mark.parametrize("suffix", [".bvh", ".gltf", ".glb", ".fbx"])
def test_an_empty_file_says_it_is_empty(capsys, tmp_path, suffix):
    """Was 'JSON syntax error at line 1 column 1 (Expecting value)' (.gltf, .glb), 'not a BVH file
    (no HIERARCHY at the start)', 'not an FBX file (no FBX header) (ufbx: Empty file)'."""
    p = tmp_path / f"empty{suffix}"
    p.write_bytes(b"")
    for cmd in (["info", str(p)], ["convert", str(p), "-o", str(tmp_path / "x.spu")]):
        assert _error(capsys, cmd) == f"skelanim: error: {p}: empty file (0 bytes)"
    assert not (tmp_path / "x.spu").exists()


# ---------------------------------------------------------------------------------------- BVH
def test_a_bvh_with_a_byte_order_mark_loads(tmp_path):
    """Windows editors save UTF-8 with a BOM: it was 'not a BVH file (no HIERARCHY at the start)'."""
    a = skelanim.load(_bvh(tmp_path, "\ufeff" + _BVH, name="bom.bvh"))
    b = skelanim.load(_bvh(tmp_path))
    assert a.skeleton.names == b.skeleton.names
    np.testing.assert_array_equal(a.clips[0].rotations, b.clips[0].rotations)


def test_bvh_problems_are_said_in_the_files_own_words(capsys, tmp_path):
    rows = _BVH.split("Frame Time: 0.033333\n")
    cases = [
        # was: clip 'm': translations have shape (0, 2, 3), expected (F, J, 3)
        (rows[0].replace("Frames: 3", "Frames: 0") + "Frame Time: 0.033333\n", "MOTION has no frames (the header says 0)"),
        # was: a RuntimeWarning 'overflow encountered in cast', then 'translations contain NaN or inf'
        (_BVH.replace("2 0 0 10", "1e39 0 0 10"), "MOTION row 3, value 1: 1e+39 is beyond the float32 range"),
        (_BVH.replace("OFFSET 0 10 0\n    CHANNELS", "OFFSET 0 1e39 0\n    CHANNELS"),
         "joint 'Spine': OFFSET 0 1e+39 0 is not finite or beyond the float32 range"),
        # was: MOTION contains NaN or inf (no row)
        (_BVH.replace("2 0 0 10", "2 0 0 nan"), "MOTION contains NaN or inf (row 3, value 4: nan)"),
        # was: joint 'Spine': bad CHANNELS wrotation xrotation yrotation (lower-cased; which is wrong?)
        (_BVH.replace("CHANNELS 3 Zrotation", "CHANNELS 3 Wrotation"), "joint 'Spine': unknown channel 'Wrotation' in "
         "CHANNELS (expected Xposition, Yposition, Zposition, Xrotation, Yrotation, Zrotation)"),
        (_BVH.replace("CHANNELS 3 Zrotation", "CHANNELS 4 Zrotation"),
         "joint 'Spine': CHANNELS 4 is followed by 3 channel names, then 'End'"),
        # was: HIERARCHY is truncated or malformed
        (_BVH.replace("OFFSET 0 10 0\n    CHANNELS", "OFFSET 0 10\n    CHANNELS"), "joint 'Spine': OFFSET needs 3 numbers, got 'CHANNELS'"),
        (_BVH.replace("ROOT Hips\n", ""), "unexpected '{' (not after ROOT name, JOINT name or End Site)"),
    ]
    p = tmp_path / "m.bvh"
    for text, said in cases:                  # (_error: the first line is the error, no warning before it)
        p.write_text(text)
        assert _error(capsys, ["info", str(p)]) == f"skelanim: error: {p}: {said}"


def test_a_bvh_row_with_too_many_values_is_not_called_truncated(capsys, tmp_path):
    """A last row with 10 of 9 values said 'truncated: ... (row 3 has 10 of the 9 values)'; it is
    skipped with a warning that names it (a row short of values at the end is a truncated file)."""
    p = _bvh(tmp_path, _BVH.replace("2 0 0 10 4 2 6 0 -8", "2 0 0 10 4 2 6 0 -8 7"))
    assert main(["info", str(p)]) == 0
    err = capsys.readouterr().err
    assert f"skelanim: warning: {p}: 1 MOTION row does not have 9 values (row 3); skipped" in err, err
    p = _bvh(tmp_path, _BVH.replace("2 0 0 10 4 2 6 0 -8", "2 0 0 10 4 2 6 0"))
    assert "truncated: the header says 3 frames, the file ends inside frame 3 (row 3 has 8 of the 9 values)" in \
        _error(capsys, ["info", str(p)])


# ---------------------------------------------------------------------------------------- Python API
def test_load_takes_numpy_numbers_and_one_clip_name():
    """``load(f, fps=np.float32(30))`` was refused ('frame rate np.float32(30.0) is not a positive
    number'); ``clips="walk"`` looked for the clips 'w', 'a', 'l', 'k'; ``load(5)`` was a TypeError."""
    a = skelanim.load(None, fps=np.float32(30), clips="walk")
    assert [c.name for c in a.clips] == ["walk"] and a.clips[0].fps == 30
    assert skelanim.load(None, fps=np.int64(10)).clips[0].fps == 10
    with pytest.raises(UsageError, match="load: expected a file path, 'builtin' or None, got int"):
        skelanim.load(5)
    with pytest.raises(UsageError, match="frame rate True is not a positive number"):
        skelanim.load(None, fps=True)


def test_crowd_arguments_of_the_wrong_shape_are_data_errors(builtin):
    """Were TypeError (n=1.5, n=4.0), ValueError (broadcast) and IndexError (a mask of 3 for 4)."""
    sk, clips = builtin.skeleton, builtin.clips
    for n in (1.5, 4.0, "4"):
        with pytest.raises(DataError, match="n, the number of characters, must be a whole number"):
            skelanim.Crowd(sk, clips, n=n)
    assert skelanim.Crowd(sk, clips, n=np.int64(2)).n == 2
    with pytest.raises(DataError, match=r"clip: one value or one per character \(4\), got shape \(3,\)"):
        skelanim.Crowd(sk, clips, n=4, clip=np.arange(3))
    with pytest.raises(DataError, match=r"speed: one value or one per character \(4\), got shape \(2,\)"):
        skelanim.Crowd(sk, clips, n=4, speed=[1.0, 2.0])
    c = skelanim.Crowd(sk, clips, n=4)
    with pytest.raises(DataError, match=r"a mask of characters has one boolean per character \(4\), got shape \(3,\)"):
        c.crossfade_to(np.ones(3, bool), clip="run")
    with pytest.raises(DataError, match="indices in 0..3, got indices out of range"):
        c.crossfade_to([7], clip="run")
    c.crossfade_to([], clip="run")                                   # nobody: nothing to do
    c.crossfade_to([0, 2], clip="run")
    assert c.fading.tolist() == [True, False, True, False]


def test_pose_functions_say_what_a_pose_is(builtin):
    """``pose_to_world(sk, array)`` was 'too many values to unpack', ``None`` a TypeError, and a
    plain (T, R, S) tuple an AttributeError ('tuple' object has no attribute 'translations')."""
    from skelanim.runtime import pose_to_world
    sk = builtin.skeleton
    pose = builtin.clips[0].sample(np.array([0.1, 0.2]))
    for bad, got in ((np.zeros((4, sk.num_joints, 10)), "an array of shape (4, 22, 10)"), (None, "NoneType"),
                     (pose[:2], "tuple")):
        with pytest.raises(DataError, match=r"pose_to_world: expected a pose \(translations, rotations, scales\): "
                                            r"a skelanim.runtime.Pose or a 3-tuple of arrays, got " + got.replace("(", r"\(").replace(")", r"\)")):
            pose_to_world(sk, bad)
    np.testing.assert_array_equal(pose_to_world(sk, tuple(pose)), pose_to_world(sk, pose))
    np.testing.assert_array_equal(pose_to_world(sk, [x[0] for x in pose]), pose_to_world(sk, pose)[0])


def test_clip_sample_times_and_key_times_are_said_plainly(builtin):
    from skelanim.clip import Clip
    walk = builtin.clip("walk")
    with pytest.raises(DataError, match=r"sample times must be numbers \(a scalar or \(N,\) seconds\), got str"):
        walk.sample("a")
    with pytest.raises(DataError, match=r"sample times must be a scalar or \(N,\) seconds, got shape \(2, 2\)"):
        walk.sample(np.zeros((2, 2)))
    q = np.tile([0, 0, 0, 1.0], (3, 2, 1))
    with pytest.raises(DataError, match=r"^clip 'x': key times decrease at key 2 \(2 -> 1\)$"):     # was np.float64(2.0)
        Clip("x", 30, np.zeros((3, 2, 3)), q, np.ones((3, 2, 3)), times=[0, 2, 1])


def test_skeleton_build_refuses_lists_of_different_lengths():
    """Two names and one parent built a one-joint skeleton (joint 'b' dropped); one name and two
    parents was an IndexError."""
    from skelanim.skeleton import Skeleton
    r = np.tile([0, 0, 0, 1.0], (2, 1))
    with pytest.raises(DataError, match=r"2 joint names but parents of shape \(1,\); one parent per joint"):
        Skeleton.build(["a", "b"], [-1], np.zeros((2, 3)), r)
    with pytest.raises(DataError, match=r"1 joint names but parents of shape \(2,\)"):
        Skeleton.build(["a"], [-1, 0], np.zeros((2, 3)), r)
    with pytest.raises(DataError, match=r"rest translations have shape \(3, 3\), expected \(2, 3\) for 2 joints"):
        Skeleton.build(["a", "b"], [-1, 0], np.zeros((3, 3)), r)


def test_retarget_says_it_takes_assets():
    from skelanim.retarget import retarget
    with pytest.raises(UsageError, match=r"retarget: the source must be an Asset \(skelanim.load\(path\)\), got str"):
        retarget("builtin", skelanim.load(None))


# ---------------------------------------------------------------------------------------- process faults
def test_ctrl_c_stops_a_folder_convert_at_once(tmp_path):
    """SIGINT (or SIGTERM) to ``convert DIR`` printed 'interrupted' only after every file was
    converted: the process pool's ``with`` waited for them all, and the outputs kept appearing."""
    from conftest import asset
    src = asset("bvh/cmu_01_01_forward_jumps.bvh")
    lib = tmp_path / "lib"
    lib.mkdir()
    for k in range(4):
        (lib / f"c{k}.bvh").write_bytes(src.read_bytes())
    out = tmp_path / "out"
    for sig in (signal.SIGINT, signal.SIGTERM):
        p = subprocess.Popen([sys.executable, "-m", "skelanim.cli", "convert", str(lib), "-o", str(out), "-j", "2",
                              "--fps", "1000", "--force"], stdout=subprocess.DEVNULL, stderr=subprocess.PIPE, text=True)
        assert "files to do" in p.stderr.readline()
        time.sleep(0.5)
        p.send_signal(sig)
        t0 = time.perf_counter()
        p.communicate(timeout=60)
        waited = time.perf_counter() - t0
        assert p.returncode == 128 + sig and waited < 3.0, (sig, p.returncode, waited)
        time.sleep(1.0)                                   # no worker goes on writing afterwards
        done = sorted(out.iterdir()) if out.exists() else []
        assert len(done) < 4 and not [f for f in done if f.name.startswith(".")], done
        for f in done:                                    # whatever was written is whole
            assert main(["-q", "ls", "--verify", str(f)]) == 0


def _fsize_limit(nbytes):
    def limit():
        import resource
        signal.signal(signal.SIGXFSZ, signal.SIG_IGN)      # a write past the limit fails with EFBIG
        resource.setrlimit(resource.RLIMIT_FSIZE, (nbytes, nbytes))
    return limit


def test_a_video_that_cannot_be_written_whole_is_an_error_not_a_truncated_file(tmp_path):
    """On a full disk ffmpeg stopped, imageio did not check its exit status, and ``render`` said
    'wrote x.mp4' (exit 0) over a 64 KB stub; the GIF writer printed a second traceback
    ('Exception ignored in: PluginV3.__del__'); ``demo`` a many-line 'Broken pipe ... FFMPEG COMMAND'."""
    from conftest import gl_context
    gl_context()
    pytest.importorskip("resource")
    for name in ("v.mp4", "v.gif"):
        out = tmp_path / name
        r = _cli("render", "--clip", "walk", "--size", "160x120", "-o", str(out), preexec_fn=_fsize_limit(20_000))
        assert r.returncode == 2, (name, r.returncode, r.stderr)
        lines = r.stderr.strip().splitlines()
        assert len(lines) == 1 and lines[0].startswith(f"skelanim: error: {out}: cannot write: "), r.stderr
        assert not out.exists() and not list(tmp_path.iterdir()), list(tmp_path.iterdir())


def test_stdout_on_a_full_disk_is_named_as_stdout():
    """``info X --json > full-disk/x.json`` said 'skelanim: error: builtin: No space left on device'."""
    if not os.path.exists("/dev/full"):
        pytest.skip("no /dev/full")
    with open("/dev/full", "w") as full:
        r = subprocess.run([sys.executable, "-m", "skelanim.cli", "info", "builtin", "--json", "--tree"], stdout=full,
                           stderr=subprocess.PIPE, text=True, timeout=120)
    assert r.returncode == 2 and r.stderr.strip() == "skelanim: error: <stdout>: cannot write: No space left on device", r.stderr


def test_compress_of_a_model_without_clips_says_so(capsys, tmp_path):
    """Printed an empty table and 'clips stored dense: -t or --max-error compresses them' after -t 1."""
    from skelanim.asset import Asset
    from skelanim.package.assets import save_package
    a = skelanim.load(None)
    still = tmp_path / "still.spu"
    save_package(Asset(a.skeleton, [], a.meshes, a.skins, "still"), still)
    out = tmp_path / "c.spu"
    assert main(["compress", str(still), "-o", str(out), "-t", "1"]) == 0
    cap = capsys.readouterr()
    assert cap.out == "" and "stored dense" not in cap.err
    assert f"skelanim: warning: {still}: no clips to compress (a model without animation); {out} holds its " \
           "skeleton and meshes" in cap.err
    assert skelanim.load(out).skeleton.num_joints == 22


# ---------------------------------------------------------------------------------------- outputs
def test_every_writer_refuses_a_suffix_it_does_not_write(capsys, tmp_path):
    """``compress -o x.glb`` and ``pack -o p.glb`` wrote .spu packages under those names (``info``
    then called them 'a .spu package ... rename it'); ``chunk -o x.spu`` wrote a chunk file that no
    reader takes as a package; ``bake -o X.NPZ`` was refused although every other writer takes
    its suffix in any case."""
    raw = tmp_path / "raw.txt"
    raw.write_text("hi\n")
    c = tmp_path / "a.chunk"
    assert main(["-q", "chunk", str(raw), "--type", "USER", "--name", "x", "-o", str(c)]) == 0
    for argv, said in (
            (["compress", "builtin", "-t", "1", "-o", str(tmp_path / "x.glb")],
             "compress writes .spu files; the output must end in .spu"),
            (["pack", str(c), "-o", str(tmp_path / "p.glb")], "pack writes .spu files; the output must end in .spu"),
            (["chunk", str(raw), "--type", "USER", "--name", "x", "-o", str(tmp_path / "c.spu")],
             "chunk writes one chunk file, not a package: name it .chunk, then 'skelanim pack X.chunk ... -o P.spu'")):
        assert _error(capsys, argv) == f"skelanim: error: {argv[-1]}: {said}"
    assert sorted(p.name for p in tmp_path.iterdir()) == ["a.chunk", "raw.txt"]
    assert main(["-q", "bake", "--times", "0", "-o", str(tmp_path / "B.NPZ")]) == 0


def test_compress_and_retarget_do_not_overwrite_their_inputs(capsys, tmp_path):
    """``convert`` refused its own input as the output; ``compress`` replaced it (the dense clips
    lost), and ``retarget --to T -o T`` replaced the target character (its own clips lost)."""
    from skelanim.package.assets import save_package
    pkg = tmp_path / "c.spu"
    save_package(skelanim.load(None), pkg)
    before = pkg.read_bytes()
    assert _error(capsys, ["compress", str(pkg), "-t", "1", "-o", str(pkg)]) == \
        f"skelanim: error: {pkg}: the output is the input file; it would be overwritten"
    assert _error(capsys, ["retarget", "builtin", "--to", str(pkg), "-o", str(pkg)]) == \
        f"skelanim: error: {pkg}: the output is the --to target; it would be overwritten"
    assert pkg.read_bytes() == before


def test_skinning_names_the_negative_joint_index(builtin):
    """A joint index -3 was reported as the largest index ('index 21 out of range' for a fine 21)."""
    from skelanim.runtime import skin_lbs
    mesh, skin = builtin.merged_skin()
    frame = skelanim.Crowd(builtin.skeleton, builtin.clips, n=1).update(0.1)
    j = skin.joints.astype(np.int32)
    j[5, 0] = -3
    with pytest.raises(DataError, match="skin joint index -3 out of range for 22 joints"):
        skin_lbs(frame.skinning, mesh.positions, j, skin.weights)


def test_a_display_that_does_not_open_is_said_in_the_error_line():
    """Was two lines: "skelanim: warning: (65550) b'X11: Failed to open display :99'" and then
    'GLFW could not initialise the display'."""
    pytest.importorskip("glfw")
    r = subprocess.run(
        [sys.executable, "-m", "skelanim.cli", "view", "builtin"], capture_output=True, text=True, timeout=300,
        env=dict(os.environ, DISPLAY=":4077", WAYLAND_DISPLAY=""))
    lines = r.stderr.strip().splitlines()
    if r.returncode == 2 and "GLFW system library" in r.stderr:
        pytest.skip("no libglfw here")
    assert r.returncode == 2 and len(lines) == 1, r.stderr
    assert lines[0].startswith("skelanim: error: builtin: GLFW could not initialise the display ("), lines
    assert ":4077" in lines[0] and "b'" not in lines[0]


# ---------------------------------------------------------------------------------------- research API
def test_research_helpers_take_one_name_numpy_arrays_and_say_a_bad_rate_once(tmp_path, builtin):
    """``keep_joints(a, "Hips")`` looked for the joints 'H', 'i', 'p', 's'; ``fk_positions`` of
    NumPy arrays was "TypeError: _sum() got an unexpected keyword argument 'keepdim'";
    ``load_dir(fps=0)`` named the first file; a pattern that matched nothing was silent."""
    import skelanim.data
    from skelanim.topology import keep_joints, remove_joints
    a = skelanim.load(_bvh(tmp_path))
    assert keep_joints(a, "Hips").skeleton.names == ("Hips",)
    assert remove_joints(a, "Spine").skeleton.names == ("Hips",)
    with pytest.raises(DataError, match=r"^fps must be a positive number, got 0$"):
        skelanim.data.load_dir(tmp_path, fps=0)
    with pytest.warns(UserWarning, match=r"no file matches '\*\.xyz'; the dataset is empty"):
        skelanim.data.load_dir(tmp_path, "*.xyz")
    torch = pytest.importorskip("torch")
    import skelanim.tensor as st
    sk, pose = builtin.skeleton, builtin.clip("walk").sample(np.array([0.1, 0.3]))
    got = st.fk_positions(sk, pose.rotations, pose.translations)          # NumPy in, a tensor out
    want = st.fk_positions(sk, torch.as_tensor(pose.rotations), torch.as_tensor(pose.translations))
    assert torch.equal(got, want)


def test_an_output_name_near_the_length_limit_can_be_written(capsys, tmp_path):
    """A 254-byte name is a valid file name, but its temp file (".<stem>.<pid>-<n>.tmp<suffix>", ~30
    bytes more) was not: 'cannot write: File name too long'."""
    from skelanim.files import atomic_write, remove_stale_temps
    out = tmp_path / ("b" * 250 + ".npz")
    assert main(["-q", "bake", "--times", "0", "-o", str(out)]) == 0
    assert np.load(out)["times"].tolist() == [0.0]
    png = tmp_path / ("c" * 250 + ".png")
    atomic_write(png, writer=lambda tmp: tmp.write_bytes(b"x"))           # the named-temp writer too
    assert png.read_bytes() == b"x" and sorted(p.name for p in tmp_path.iterdir()) == sorted([out.name, png.name])
    stale = png.with_name(f".{'c' * 60}~{__import__('hashlib').sha1(b'c' * 250).hexdigest()[:12]}.999999999-0.tmp.png")
    stale.write_bytes(b"left by a killed writer")
    assert remove_stale_temps(png) == [stale]


def test_animator_crossfade_to_an_index_out_of_range_is_refused(builtin):
    """``Animator.crossfade_to(99)`` wrapped round to clip 99 % 4 = 'punch' without a word, where
    every other clip argument (``Crowd(clip=99)``, ``asset.clip(99)``, ``--clip 99``) is refused."""
    an = skelanim.Animator(builtin.skeleton, builtin.clips)
    with pytest.raises(DataError, match=r"clip index 99 out of range: 4 clips \(0..3: 0:idle, 1:walk, 2:run, 3:punch\)"):
        an.crossfade_to(99)
    assert an.crossfade_to(-1) == "punch" and an.crossfade_to(np.int64(2)) == "run"


def test_convert_report_and_folder_options_on_one_file(capsys, tmp_path):
    """``convert X -t 1 --report`` printed the clip table but not the package's bytes by chunk
    (``--report``: both); ``--json``, ``--jobs``... on one file were ignored without a word."""
    out = tmp_path / "x.spu"
    assert main(["convert", "builtin", "-o", str(out), "-t", "1", "--report", "-j", "2", "--json"]) == 0
    cap = capsys.readouterr()
    assert f"package {out}: " in cap.out and "CLPZ" in cap.out, cap.out
    assert "skelanim: warning: --jobs, --json apply to a folder or glob input; ignored for the one file builtin" in cap.err
    assert main(["compress", "builtin", "-o", str(out), "-t", "1", "--force"]) == 0
    assert "skelanim: warning: --force applies to a folder or glob input" in capsys.readouterr().err


def test_help_as_a_command(capsys):
    """``skelanim help`` / ``skelanim help render`` (git's and pip's spelling) were 'unknown command'."""
    assert main(["help"]) == 0
    assert capsys.readouterr().out.startswith("usage: skelanim [-h]")
    assert main(["help", "render"]) == 0
    assert capsys.readouterr().out.startswith("usage: skelanim render ")
    assert main(["help", "rendr"]) == 2
    assert "unknown command 'rendr'; did you mean 'render'?" in capsys.readouterr().err


def test_a_time_step_given_as_a_string_is_refused(builtin):
    """Crowd.update("0.1") advanced time by float("0.1"); a string time step is a caller's mistake."""
    from skelanim.errors import TimeError
    c = skelanim.Crowd(builtin.skeleton, builtin.clips, n=2)
    for dt in ("0.1", b"0.1"):
        with pytest.raises(TimeError, match="time step dt must be a number"):
            c.update(dt)
    c.update(np.float32(0.1))                  # NumPy scalars stay welcome
