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
