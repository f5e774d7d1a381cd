"""What a user reads (findings of a new user's trial): errors about an asset name the file the user
gave (a package converted from Fox.glb or from the built-in character is named by its own path, not
by the source it was converted from, which stays its provenance); info says when a skin lost
influences; reprs are one short line."""
import numpy as np
import pytest

from skelanim.builtin import character
from skelanim.cli import main
from skelanim.errors import DataError
from skelanim.io import load
from skelanim.package.assets import save_package


@pytest.fixture()
def pkg(tmp_path):
    p = tmp_path / "walker.spu"
    save_package(character(), p)
    return p


def test_a_loaded_package_names_its_own_path(pkg):
    a = load(pkg)
    assert a.source == "builtin" and a.origin == str(pkg) and a.where == str(pkg)
    with pytest.raises(DataError) as e:
        a.clip("wlak")
    assert e.value.path == str(pkg) and "did you mean 'walk'" in str(e.value)
    for again in (a.with_rest_clip() if not a.clips else a, load(pkg, fps=10), load(pkg, clips=["walk"])):
        assert again.where == str(pkg)
    assert load("builtin").where == "builtin"


def test_selecting_or_resampling_clips_keeps_their_events_and_chunks(tmp_path):
    from skelanim.tracks import ClipTracks
    from skelanim.asset import Asset
    b = character()                    # cached and shared: a new asset of its parts, not the same one edited
    a = Asset(b.skeleton, list(b.clips), b.meshes, b.skins, b.source, dict(b.meta),
              tracks={"walk": ClipTracks("walk", events=[(0.25, "foot_l")]), "run": ClipTracks("run", events=[(0.1, "x")])},
              user_chunks=[("NOTE", "n", b"hello")])
    p = tmp_path / "t.spu"
    save_package(a, p)
    one = load(p, clips=["walk"])
    assert one.user_chunks == [("NOTE", "n", b"hello")] and list(one.tracks) == ["walk"]
    assert one.tracks["walk"].events == [(0.25, "foot_l")]
    slow = load(p, fps=10)
    assert slow.user_chunks == one.user_chunks and set(slow.tracks) == {"walk", "run"}


def test_the_cli_names_the_package_given(pkg, tmp_path, capsys):
    assert main(["render", str(pkg), "--clip", "wlak", "-o", str(tmp_path / "x.png")]) == 2
    err = capsys.readouterr().err
    assert f"{pkg}: no clip named 'wlak'" in err and "builtin:" not in err
    assert not (tmp_path / "x.png").exists()


def test_info_says_when_the_source_had_more_influences_than_the_four_kept(capsys):
    """assimp's FBX has up to 6 influences per vertex: info says the 4 heaviest were kept and
    renormalized; a skin within 4 says nothing more."""
    from conftest import asset
    fbx = asset("fbx/assimp_animation_with_skeleton.fbx")
    assert main(["info", str(fbx)]) == 0
    line = next(x for x in capsys.readouterr().out.splitlines() if "skin of" in x)
    assert "up to 4 influences (the source has up to 6 per vertex: the 4 heaviest kept, renormalized" in line
    assert main(["info", "builtin"]) == 0
    line = next(x for x in capsys.readouterr().out.splitlines() if "skin of" in x)
    assert "the source has" not in line


def test_reprs_are_one_short_line():
    """repr of an asset and of its parts is a line a user can read (it dumped every array: 33 kB for
    Fox.glb), naming what each holds."""
    from skelanim.compress import CompressionSettings, compress_clip
    a = character()
    for x, want in ((a, "Asset('builtin', 22 joints, 4 clips ['idle' 2.00 s"), (a.clips[1], "Clip('walk', 22 joints, 1.000 s"),
                    (a.skeleton, "Skeleton(22 joints"), (a.meshes[0], "Mesh("), (a.skins[0], "Skin(")):
        r = repr(x)
        assert r.startswith(want) and len(r) < 300 and "\n" not in r, r
    cc, _ = compress_clip(a.skeleton, a.clips[1], CompressionSettings(max_error_cm=1.0, unit_cm=100.0))
    r = repr(cc)
    assert r.startswith("CompressedClip('walk', 22 joints, 1.000 s, ") and "bytes" in r and len(r) < 200, r


def test_info_gives_the_ratio_compress_printed(tmp_path, capsys):
    """info's ratio of a compressed clip is compress's: the same dense size (key times and morph
    weights included) and one rounding (Fox.glb at -t 0.5 printed Walk 5.15 / Run 5.45 and info
    5.16 / 5.41), from the header summary and from the decoded clip alike."""
    import json
    from conftest import asset
    glb = asset("gltf/Fox.glb")
    out = tmp_path / "fox_c.spu"
    assert main(["-q", "compress", str(glb), "-t", "0.5", "-o", str(out), "--json"]) == 0
    rep = {c["clip"]: c for c in json.loads(capsys.readouterr().out)["clips"]}
    assert main(["info", str(out), "--json"]) == 0
    info = {c["name"]: c["compressed"] for c in json.loads(capsys.readouterr().out)["clips"]}
    from skelanim.info import clip_info
    decoded = {c.name: clip_info(c)["compressed"] for c in load(out).clips}
    for name, r in rep.items():
        assert info[name]["bytes"] == r["bytes"] and info[name]["raw_bytes"] == r["raw_bytes"], name
        assert decoded[name]["raw_bytes"] == r["raw_bytes"]
    assert main(["info", str(out)]) == 0
    text = capsys.readouterr().out
    for name, r in rep.items():
        assert f"{r['raw_bytes'] / r['bytes']:.2f}:1" in next(x for x in text.splitlines() if f"'{name}'" in x)


@pytest.mark.parametrize("cmd", ["ls", "info"])
def test_a_short_file_of_another_kind_is_said_to_be_one(tmp_path, capsys, cmd):
    """A file shorter than a package header is said to be empty, not a package, or a package cut
    short, by its first bytes (19 bytes of text said 'truncated: 19 bytes, a package header needs
    32'); a .glb that is neither binary glTF nor JSON says what a .glb begins with."""
    text = tmp_path / "text.spu"
    text.write_bytes(b"hello this is text\n")
    empty = tmp_path / "empty.spu"
    empty.write_bytes(b"")
    cut = tmp_path / "cut.spu"
    save_package(character(), tmp_path / "whole.spu")
    cut.write_bytes((tmp_path / "whole.spu").read_bytes()[:10])
    for p, want in ((text, "not a .spu package (it does not begin with SKELSPU)"), (empty, "empty file (0 bytes)"),
                    (cut, "truncated: 10 bytes, a package header needs 32")):
        assert main([cmd, str(p)]) == 2
        assert capsys.readouterr().err.strip().endswith(f"{p}: {want}"), p
    glb = tmp_path / "text.glb"
    glb.write_bytes(b"hello this is text\n")
    assert main(["info", str(glb)]) == 2
    assert "not a GLB file (it does not begin with the binary glTF magic 'glTF'" in capsys.readouterr().err


def test_python_m_skelanim_is_the_command_line(tmp_path):
    """``python -m skelanim`` runs the CLI (there was no __main__), its errors and exit codes too."""
    import subprocess
    import sys
    ok = subprocess.run([sys.executable, "-m", "skelanim", "--version"], capture_output=True, text=True)
    assert ok.returncode == 0 and ok.stdout.startswith("skelanim ")
    bad = subprocess.run([sys.executable, "-m", "skelanim", "info", str(tmp_path / "none.bvh")], capture_output=True, text=True)
    assert bad.returncode == 2 and bad.stderr.strip() == f"skelanim: error: {tmp_path / 'none.bvh'}: no such file"


def test_a_chunk_type_that_is_not_ascii_is_refused():
    """'USÉR' was encoded with replacement, 'US?R', and written under that type without a word."""
    from skelanim.errors import UsageError
    from skelanim.package.format import check_type
    assert check_type("USER") == b"USER"
    with pytest.raises(UsageError, match="4 printable ASCII"):
        check_type("USÉR")


def test_an_mp4_of_odd_sides_is_stored_even_and_says_so(tmp_path, capsys):
    """yuv420p needs even sides: the last row / column is repeated (imageio resized every frame and
    printed a warning even with -q), and the wrote line says the stored size."""
    import imageio.v2 as iio
    out = tmp_path / "odd.mp4"
    assert main(["render", "--size", "101x81", "--clip", "walk", "-o", str(out)]) == 0
    cap = capsys.readouterr()
    assert "101x81 (stored 102x82: an MP4's sides are even)" in cap.err and "IMAGEIO" not in cap.err + cap.out
    r = iio.get_reader(str(out))
    assert r.get_meta_data()["size"] == (102, 82)
    f = r.get_data(0)
    assert np.abs(f[:, -1].astype(int) - f[:, -2]).mean() < 8          # the repeated column (lossy)


def test_writers_refuse_another_suffix_and_a_retargeted_asset_names_its_clips_file(tmp_path):
    """write_glb / write_bvh refuse a name of another format (GLB bytes were written under x.fbx);
    errors about a retargeted asset's clips name the file the clips came from, not the target."""
    from skelanim.errors import UsageError
    from skelanim.export import write_bvh, write_glb
    from skelanim.retarget import retarget
    a = character()
    for fn, name in ((write_glb, "x.fbx"), (write_glb, "x.gltf"), (write_bvh, "x.glb"), (write_glb, "noext")):
        with pytest.raises(UsageError, match="writes"):
            fn(a, tmp_path / name)
        assert not (tmp_path / name).exists()
    write_glb(a, tmp_path / "ok.GLB")
    assert (tmp_path / "ok.GLB").read_bytes()[:4] == b"glTF"
    src = load(tmp_path / "ok.GLB")
    r = retarget(src, character())
    with pytest.raises(DataError) as e:
        r.clip("wlak")
    assert e.value.path == str(tmp_path / "ok.GLB")
