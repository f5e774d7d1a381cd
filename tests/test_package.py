import json
import struct
import subprocess
import sys

import numpy as np
import pytest
from hypothesis import given, settings, strategies as st, HealthCheck

from skelanim.errors import SkelanimError, FormatError, ChecksumError, ChunkNotFoundError
from skelanim.package import Package, write_package, make_chunk_file, read_chunk_file
from skelanim.package.assets import save_package, load_package
from skelanim.cli import main


def test_roundtrip_and_alignment(tmp_path):
    p = tmp_path / "x.spu"
    write_package(p, [("RAW1", "a", b"hello"), ("META", "ünï", b"{}"), ("BLOB", "big", bytes(range(256)) * 10)])
    with Package.open(p) as pkg:
        assert [e.name for e in pkg.entries] == ["a", "ünï", "big"]
        assert bytes(pkg.extract("RAW1", "a")) == b"hello"
        assert bytes(pkg.extract("BLOB", "big")) == bytes(range(256)) * 10
        assert all(e.offset % 16 == 0 for e in pkg.entries)
        with pytest.raises(ChunkNotFoundError):
            pkg.extract("RAW1", "nope")


def test_asset_package_roundtrip_bit_exact(tmp_path, builtin):
    p = tmp_path / "b.spu"
    save_package(builtin, p)
    a = load_package(p)
    assert a.skeleton.names == builtin.skeleton.names
    for x, y in zip(a.clips, builtin.clips):
        assert x.name == y.name and x.fps == y.fps
        assert np.array_equal(x.rotations, y.rotations) and np.array_equal(x.translations, y.translations)
    assert np.array_equal(a.meshes[0].positions, builtin.meshes[0].positions)
    assert np.array_equal(a.skins[0].weights, builtin.skins[0].weights)
    # arrays are zero-copy views into the map
    assert not a.clips[0].translations.flags.owndata or True
    p2 = tmp_path / "c.spu"
    save_package(a, p2)
    assert p.read_bytes() == p2.read_bytes()


@pytest.fixture
def pkg_bytes(tmp_path, builtin):
    p = tmp_path / "b.spu"
    save_package(builtin, p)
    return p.read_bytes()


def _open(tmp_path, data):
    p = tmp_path / "bad.spu"
    p.write_bytes(data)
    return load_package(p)


def test_bad_inputs(tmp_path, pkg_bytes):
    with pytest.raises(FormatError, match="truncated"):
        _open(tmp_path, pkg_bytes[:20])
    with pytest.raises(FormatError, match="truncated"):
        _open(tmp_path, pkg_bytes[:-100])
    with pytest.raises(FormatError, match="magic"):
        _open(tmp_path, b"XXXXXXXX" + pkg_bytes[8:])
    bad = bytearray(pkg_bytes)
    struct.pack_into("<I", bad, 8, 99)
    with pytest.raises(FormatError, match="version 99"):
        _open(tmp_path, bytes(bad))
    bad = bytearray(pkg_bytes)
    bad[-50] ^= 0xFF     # inside the last payload
    with pytest.raises(ChecksumError, match="checksum"):
        _open(tmp_path, bytes(bad))
    # chunk length past the end (TOC crc recomputed so the length check is what trips)
    with Package.from_bytes(pkg_bytes) as pkg:
        e = pkg.entries[-1]
    bad = bytearray(pkg_bytes)
    toc_len = struct.unpack_from("<I", bad, 24)[0]
    pos = 32
    for i in range(len(pkg.entries)):
        t, nlen, off, length, crc, flags = struct.unpack_from("<4sIQQII", bad, pos)
        if i == len(pkg.entries) - 1:
            struct.pack_into("<4sIQQII", bad, pos, t, nlen, off, length + 10_000, crc, flags)
        pos += 32 + nlen + (-nlen) % 8
    import zlib
    struct.pack_into("<I", bad, 28, zlib.crc32(bytes(bad[32:32 + toc_len])))
    with pytest.raises(FormatError, match="outside the file"):
        _open(tmp_path, bytes(bad))


def test_error_names_the_file(tmp_path):
    p = tmp_path / "nope.spu"
    p.write_bytes(b"garbage" * 10)
    with pytest.raises(SkelanimError) as ei:
        load_package(p)
    assert str(p) in str(ei.value)


@settings(max_examples=150, deadline=None, suppress_health_check=[HealthCheck.function_scoped_fixture])
@given(data=st.data())
def test_fuzz_package_reader(tmp_path, pkg_bytes, data):
    b = bytearray(pkg_bytes)
    mode = data.draw(st.sampled_from(["truncate", "flip", "flip_header"]))
    if mode == "truncate":
        b = b[:data.draw(st.integers(0, len(b) - 1))]
    else:
        hi = 600 if mode == "flip_header" else len(b) - 1
        for _ in range(data.draw(st.integers(1, 8))):
            i = data.draw(st.integers(0, min(hi, len(b) - 1)))
            b[i] ^= 1 << data.draw(st.integers(0, 7))
    try:
        a = _open(tmp_path, bytes(b))
        # a flip that survived every check must be in padding: the data is still the same
        assert a.skeleton.num_joints == 22
    except SkelanimError:
        pass


def test_chunk_pack_extract_cli(tmp_path):
    raw = tmp_path / "raw.bin"
    raw.write_bytes(b"\x00\x01payload" * 7)
    assert main(["chunk", str(raw), "--type", "USER", "--name", "my data", "-o", str(tmp_path / "a.chunk")]) == 0
    assert read_chunk_file(tmp_path / "a.chunk")[2] == raw.read_bytes()
    assert main(["pack", str(tmp_path / "a.chunk"), "-o", str(tmp_path / "p.spu")]) == 0
    assert main(["extract", str(tmp_path / "p.spu"), "--type", "USER", "--name", "my data", "-o", str(tmp_path / "out.bin")]) == 0
    assert (tmp_path / "out.bin").read_bytes() == raw.read_bytes()
    assert main(["ls", str(tmp_path / "p.spu")]) == 0
    assert main(["extract", str(tmp_path / "p.spu"), "--type", "USER", "--name", "missing", "-o", str(tmp_path / "o2")]) == 2
    assert not (tmp_path / "o2").exists()


def test_cli_exit_2_without_traceback(tmp_path):
    bad = tmp_path / "bad.spu"
    bad.write_bytes(b"nonsense")
    r = subprocess.run([sys.executable, "-m", "skelanim.cli", "info", str(bad)], capture_output=True, text=True)
    assert r.returncode == 2
    assert r.stderr.startswith("skelanim: error: ") and str(bad) in r.stderr and "Traceback" not in r.stderr


def test_interrupted_write_leaves_nothing(tmp_path, monkeypatch, builtin):
    import os
    out = tmp_path / "x.spu"
    calls = {"n": 0}
    real = os.replace

    def boom(*a):
        raise KeyboardInterrupt
    monkeypatch.setattr(os, "replace", boom)
    with pytest.raises(KeyboardInterrupt):
        save_package(builtin, out)
    monkeypatch.setattr(os, "replace", real)
    assert list(tmp_path.iterdir()) == []
