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
    # the README's zero-copy claim: every array of the loaded asset is a view of the file's memory map
    # (its .base chain ends in a memoryview of an mmap) at the very bytes the file holds there
    _assert_views_of_map(a, p.read_bytes())
    p2 = tmp_path / "c.spu"
    save_package(a, p2)
    assert p.read_bytes() == p2.read_bytes()


def _doc_version():
    """The format version docs/format.md describes (its title), which writers write."""
    import re
    from pathlib import Path
    doc = (Path(__file__).resolve().parents[1] / "docs" / "format.md").read_text()
    return int(re.search(r"format \(version (\d+)\)", doc).group(1))


def _asset_arrays(a):
    sk = a.skeleton
    out = {f"skeleton.{f}": getattr(sk, f) for f in ("parents", "rest_translations", "rest_rotations",
                                                      "rest_scales", "inverse_bind")}
    for c in a.clips:
        out.update({f"clip {c.name}.{f}": getattr(c, f) for f in ("translations", "rotations", "scales")})
    for m in a.meshes:
        out.update({f"mesh {m.name}.{f}": getattr(m, f) for f in ("positions", "normals", "uvs", "triangles")})
    for s in a.skins:
        out.update({f"skin {s.mesh}.{f}": getattr(s, f) for f in ("joints", "weights")})
    return {k: v for k, v in out.items() if v is not None}


def _assert_views_of_map(a, file_bytes):
    import mmap
    arrs = _asset_arrays(a)
    assert len(arrs) >= 14
    for k, x in arrs.items():
        base = x
        while isinstance(base, np.ndarray):
            base = base.base
        assert isinstance(base, memoryview) and isinstance(base.obj, mmap.mmap), f"{k} is a copy, not a view of the map"
        start = np.frombuffer(base.obj, np.uint8).ctypes.data
        off = x.ctypes.data - start
        assert off % 16 == 0 and 0 < off and off + x.nbytes <= len(file_bytes), k
        assert file_bytes[off:off + x.nbytes] == x.tobytes(), k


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
    with pytest.raises(FormatError, match=r"not a \.spu package \(it does not begin with SKELSPU\)"):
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
    with pytest.raises(FormatError, match="runs past the end of the file"):
        _open(tmp_path, bytes(bad))


def test_error_names_the_file(tmp_path):
    p = tmp_path / "nope.spu"
    p.write_bytes(b"garbage" * 10)
    with pytest.raises(SkelanimError) as ei:
        load_package(p)
    assert str(p) in str(ei.value)


def _layout(data):
    """Checksummed byte ranges of a package, read with docs/format.md's layout (not the reader's code):
    the 32-byte header (every field checked), the TOC (its CRC in the header), each payload (its CRC
    in the TOC). Everything else is alignment padding."""
    n, toc_len = struct.unpack_from("<I", data, 12)[0], struct.unpack_from("<I", data, 24)[0]
    ranges, pos = [(0, 32), (32, 32 + toc_len)], 32
    for _ in range(n):
        _, nlen, off, length, _, _ = struct.unpack_from("<4sIQQII", data, pos)
        ranges.append((off, off + length))
        pos += 32 + nlen + (-nlen) % 8
    assert pos == 32 + toc_len
    covered = np.zeros(len(data), bool)
    for a, b in ranges:
        covered[a:b] = True
    return ranges, covered


@settings(max_examples=150, deadline=None, suppress_health_check=[HealthCheck.function_scoped_fixture])
@given(data=st.data())
def test_fuzz_package_reader(tmp_path, pkg_bytes, data):
    """A load either fails with a SkelanimError or returns exactly the original data: every changed
    byte inside a checksummed range (header, TOC, a payload) is rejected, a change in padding only
    loads and saves back to the original bytes."""
    ranges, covered = _layout(pkg_bytes)
    gaps = np.nonzero(~covered)[0]
    assert len(gaps) > 0
    b = bytearray(pkg_bytes)
    mode = data.draw(st.sampled_from(["truncate", "header", "toc", "payload", "padding", "anywhere"]))
    if mode == "truncate":
        b = b[:data.draw(st.integers(0, len(b) - 1))]
    else:
        for _ in range(data.draw(st.integers(1, 4))):
            if mode == "padding":
                i = int(gaps[data.draw(st.integers(0, len(gaps) - 1))])
            elif mode == "anywhere":
                i = data.draw(st.integers(0, len(b) - 1))
            else:
                lo, hi = {"header": ranges[0], "toc": ranges[1]}.get(mode) or ranges[2 + data.draw(
                    st.integers(0, len(ranges) - 3))]
                i = data.draw(st.integers(lo, hi - 1))
            b[i] ^= 1 << data.draw(st.integers(0, 7))
    b = bytes(b)
    changed = np.zeros(0, int) if len(b) < len(pkg_bytes) else np.nonzero(
        np.frombuffer(b, np.uint8) != np.frombuffer(pkg_bytes, np.uint8))[0]
    # the version field is checked (1..latest), not checksummed: another supported version may load,
    # but then with the very same data
    version = (changed >= 8) & (changed < 12)
    must_fail = len(b) < len(pkg_bytes) or covered[changed[~version]].any()
    may_fail = must_fail or version.any()
    p = tmp_path / f"fuzz{len(list(tmp_path.iterdir()))}.spu"
    p.write_bytes(b)
    try:
        a = load_package(p)
    except SkelanimError:
        assert may_fail, f"a change in padding only {changed.tolist()} was rejected"
        return
    assert not must_fail, f"{mode}: changed bytes {changed.tolist()[:8]} in a checksummed range loaded"
    out = tmp_path / "resaved.spu"
    save_package(a, out)
    assert out.read_bytes() == pkg_bytes          # the data is the original, bit for bit


def test_chunk_count_must_match_the_toc(tmp_path, builtin):
    """A header whose chunk count is one short (bit 0 of 9 chunks flipped) would drop the last entry:
    the TOC has bytes left after the counted entries, and the reader says so."""
    from skelanim.package.assets import asset_chunks
    p = tmp_path / "n.spu"
    write_package(p, list(asset_chunks(builtin)) + [("ZZZZ", "notes", b"kept")])
    b = bytearray(p.read_bytes())
    n = struct.unpack_from("<I", b, 12)[0]
    assert n % 2 == 1
    struct.pack_into("<I", b, 12, n - 1)
    with pytest.raises(FormatError, match="after its"):
        _open(tmp_path, bytes(b))


def test_chunk_pack_extract_cli(tmp_path, capsys):
    raw = tmp_path / "raw.bin"
    raw.write_bytes(b"\x00\x01payload" * 7)
    assert main(["chunk", str(raw), "--type", "USER", "--name", "my data", "-o", str(tmp_path / "a.chunk")]) == 0
    assert read_chunk_file(tmp_path / "a.chunk")[2] == raw.read_bytes()
    assert main(["pack", str(tmp_path / "a.chunk"), "-o", str(tmp_path / "p.spu")]) == 0
    assert main(["extract", str(tmp_path / "p.spu"), "--type", "USER", "--name", "my data", "-o", str(tmp_path / "out.bin")]) == 0
    assert (tmp_path / "out.bin").read_bytes() == raw.read_bytes()
    # ls: one row per chunk with its type, name, size and checksum (the TOC's, read here with struct)
    import zlib
    data = (tmp_path / "p.spu").read_bytes()
    capsys.readouterr()
    assert main(["ls", str(tmp_path / "p.spu"), "--json"]) == 0
    rows = json.loads(capsys.readouterr().out)
    t, nlen, off, length, crc, _ = struct.unpack_from("<4sIQQII", data, 32)
    assert rows == [{"type": "USER", "name": "my data", "size": len(raw.read_bytes()), "checksum": f"{crc:08x}",
                     "offset": off}]
    assert data[off:off + length] == raw.read_bytes() and crc == zlib.crc32(raw.read_bytes())
    assert main(["ls", str(tmp_path / "p.spu")]) == 0
    out = capsys.readouterr().out.splitlines()
    assert out[0] == f"{tmp_path / 'p.spu'}: .spu version {_doc_version()}, 1 chunks"
    assert out[1].split() == ["USER", str(length), f"{crc:08x}", "my", "data"]
    assert main(["extract", str(tmp_path / "p.spu"), "--type", "USER", "--name", "missing", "-o", str(tmp_path / "o2")]) == 2
    assert not (tmp_path / "o2").exists()


def test_chunk_type_is_four_printable_characters_and_a_bad_one_names_the_option(tmp_path, capsys):
    """chunk --type: exactly 4 printable ASCII characters, as docs/format.md has it (a reader refuses
    a space or NUL byte, so a short type is not padded; the help said 'up to 4'); a bad one is said
    of --type, not of the input file (it said 'note.txt: chunk type must be ...'), before it is read."""
    from skelanim.cli import build_parser, _subparsers_of
    raw = tmp_path / "note.txt"
    raw.write_bytes(b"hi")
    for bad in ("AB", "USERS", "US R", "US\tR", "USÉR", ""):
        assert main(["chunk", str(raw), "--type", bad, "--name", "n", "-o", str(tmp_path / "n.chunk")]) == 2, bad
        err = capsys.readouterr().err
        assert err.startswith(f"skelanim: error: argument --type: a chunk type is exactly 4 printable ASCII "
                              f"characters, no spaces (e.g. USER, SKEL), got {bad!r}\n"), err
        assert "note.txt" not in err and "Traceback" not in err
    assert not (tmp_path / "n.chunk").exists()          # (USÉR was written as type 'US?R')
    assert main(["chunk", str(tmp_path / "absent"), "--type", "AB", "--name", "n", "-o", str(tmp_path / "n.chunk")]) == 2
    assert "argument --type" in capsys.readouterr().err
    helps = {a.dest: a.help for a in _subparsers_of(build_parser())["chunk"]._actions}
    assert "exactly 4 printable ASCII characters" in helps["type"] and "up to" not in helps["type"]
    for ok in ("USER", "x_1!", "zz~~"):
        assert main(["chunk", str(raw), "--type", ok, "--name", "n", "-o", str(tmp_path / "n.chunk")]) == 0
        assert read_chunk_file(tmp_path / "n.chunk")[0] == ok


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


def test_format_doc_hex_dump_is_what_write_package_writes(tmp_path):
    """docs/format.md's hex dump is a golden: the call it shows must write exactly those bytes."""
    import ast
    import re
    from pathlib import Path
    doc = (Path(__file__).resolve().parents[1] / "docs" / "format.md").read_text()
    sec = doc[doc.index("## Hex dump"):]
    call = re.search(r"`write_package\(p, (\[.*?\])\)`", sec).group(1)
    chunks = ast.literal_eval(call)
    dump = re.search(r"```\n(.*?)```", sec, re.S).group(1)
    want, ascii_col = b"", ""
    for line in dump.splitlines():
        m = re.match(r"([0-9a-f]{8}): ((?:[0-9a-f]{4} ){7}[0-9a-f]{4})  (.{16})", line)
        assert m, f"bad hex dump line {line!r}"
        assert int(m.group(1), 16) == len(want)
        want += bytes.fromhex(m.group(2).replace(" ", ""))
        ascii_col += m.group(3)
    # the dump's own ASCII column agrees with its hex (the golden is self-consistent)
    assert ascii_col == "".join(chr(c) if 32 <= c < 127 else "." for c in want)
    p = tmp_path / "small.spu"
    write_package(p, chunks)
    got = p.read_bytes()
    assert len(got) == len(want) and got == want, "write_package no longer writes docs/format.md's bytes"
    assert struct.unpack_from("<Q", want, 16)[0] == len(want)       # "file 144 B"


def test_user_chunk_is_kept_and_skipped(tmp_path, builtin):
    """README: "any user type; unknown types are kept and skipped": a package with a user chunk
    loads (the chunk is not decoded) and saves back with the chunk unchanged, also through convert."""
    from skelanim.package.assets import asset_chunks
    payload = bytes(range(256)) * 3 + b"tail"
    p = tmp_path / "u.spu"
    write_package(p, list(asset_chunks(builtin)) + [("ZZZZ", "notes", payload)])
    a = load_package(p)
    assert a.skeleton.num_joints == builtin.skeleton.num_joints and len(a.clips) == len(builtin.clips)
    save_package(a, tmp_path / "v.spu")
    assert (tmp_path / "v.spu").read_bytes() == p.read_bytes()
    assert main(["convert", str(p), "--clip", "walk", "-o", str(tmp_path / "w.spu")]) == 0
    with Package.open(tmp_path / "w.spu") as pkg:
        assert bytes(pkg.extract("ZZZZ", "notes")) == payload
        assert pkg.names("CLIP") == ["walk"]


def test_chunk_file_crc_and_layout(tmp_path):
    """A .chunk file (docs/format.md, "Chunk files"): header+name a multiple of 16, payload CRC-32 checked."""
    import zlib
    payload = b"\x00\x01payload" * 7
    data = make_chunk_file("USER", "my data", payload)
    magic, ver, t, length, crc, nlen = struct.unpack_from("<8sI4sQII", data, 0)
    assert (magic, ver, t, length, crc, nlen) == (b"SKELCHK\0", _doc_version(), b"USER", len(payload),
                                                  zlib.crc32(payload), 7)
    assert data[32:39] == b"my data" and len(data) - len(payload) == 48 and data[48:] == payload
    bad = bytearray(data)
    bad[-3] ^= 0x10
    (tmp_path / "bad.chunk").write_bytes(bytes(bad))
    with pytest.raises(ChecksumError, match="checksum"):
        read_chunk_file(tmp_path / "bad.chunk")
    assert main(["pack", str(tmp_path / "bad.chunk"), "-o", str(tmp_path / "p.spu")]) == 2
    assert not (tmp_path / "p.spu").exists()


def test_package_bytes_do_not_depend_on_where_the_source_lies(tmp_path):
    # CI converts from another folder than a developer does: the same source gives the same bytes,
    # and the package records the source's file name, never the converting machine's path
    from conftest import asset
    src = asset("bvh/cmu_01_01_forward_jumps.bvh")
    outs = []
    for sub in ("a", "deeper/folder/b"):
        d = tmp_path / sub
        d.mkdir(parents=True)
        (d / src.name).write_bytes(src.read_bytes())
        out = d / "out.spu"
        assert main(["convert", str(d / src.name), "-o", str(out), "-q"]) == 0
        outs.append(out.read_bytes())
    assert outs[0] == outs[1]
    assert str(tmp_path).encode() not in outs[0]
    assert load_package(tmp_path / "a" / "out.spu").source == src.name


def test_extract_to_dash_writes_the_payload_to_stdout(tmp_path):
    """extract -o -: the payload's bytes on standard output, as Unix tools do (it wrote a file named
    '-'); the status line stays on stderr, and no file is written."""
    import os
    payload = bytes(range(256)) + b"\r\n\x00end"
    write_package(tmp_path / "p.spu", [("USER", "note", payload)])
    env = {**os.environ, "PYTHONPATH": os.pathsep.join(sys.path)}
    r = subprocess.run([sys.executable, "-m", "skelanim.cli", "extract", "p.spu", "--type", "USER", "--name", "note",
                        "-o", "-"], cwd=tmp_path, capture_output=True, env=env)
    assert r.returncode == 0, r.stderr
    assert r.stdout == payload and r.stderr.decode() == f"wrote {len(payload)} bytes to standard output\n"
    assert sorted(os.listdir(tmp_path)) == ["p.spu"]
    r = subprocess.run([sys.executable, "-m", "skelanim.cli", "-q", "extract", "p.spu", "--type", "USER", "--name",
                        "nope", "-o", "-"], cwd=tmp_path, capture_output=True, env=env)
    assert r.returncode == 2 and r.stdout == b"" and b"no USER chunk named 'nope'" in r.stderr


@pytest.mark.parametrize("off,said", [(168, "is not 16-byte aligned"), (16, "overlaps the header or the table of contents"),
                                      (1 << 20, "runs past the end of the file")])
def test_a_bad_payload_offset_says_which_way_it_is_bad(tmp_path, builtin, off, said):
    """A payload offset refused for alignment, for overlapping the header / TOC or for running past
    the end says which (all three said 'lies outside the file'); version 0 is a damaged header, not
    one a newer skelanim wrote."""
    import zlib
    from skelanim.package.assets import asset_chunks
    p = tmp_path / "o.spu"
    write_package(p, list(asset_chunks(builtin)))
    b = bytearray(p.read_bytes())
    toc_len = struct.unpack_from("<I", b, 24)[0]
    struct.pack_into("<Q", b, 32 + 8, off)                       # the first entry's payload offset
    struct.pack_into("<I", b, 28, zlib.crc32(bytes(b[32:32 + toc_len])) & 0xFFFFFFFF)
    with pytest.raises(FormatError, match=said):
        _open(tmp_path, bytes(b))
    v0 = bytearray(p.read_bytes())
    struct.pack_into("<I", v0, 8, 0)
    with pytest.raises(FormatError, match="the header is damaged"):
        _open(tmp_path, bytes(v0))
