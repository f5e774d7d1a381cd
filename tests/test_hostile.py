"""Hostile input and faults (issue 11): no file read outside the asset, no traceback, no hang,
nothing lost. Each test names the class of defect it guards; inputs are synthesized, small."""
from __future__ import annotations

import json
import os
import signal
import stat
import struct
import subprocess
import sys
import textwrap
import time
import zlib
from contextlib import contextmanager
from pathlib import Path

import numpy as np
import pytest

from _hostile_files import tiny_gltf, gltf_bytes, glb_bytes, set_ptr, tiny_bvh
from skelanim.cli import main
from skelanim.errors import SkelanimError, ImporterError, FormatError, ChecksumError
from skelanim.io import load
from skelanim.files import atomic_write
from skelanim.package.format import Package, write_package

SRC = str(Path(__file__).resolve().parents[1] / "src")


@contextmanager
def deadline(seconds=30):
    """Fail (not hang) when the block runs past ``seconds``: a hang detector, not a timing assert."""
    def boom(*_):
        raise AssertionError(f"still running after {seconds} s: a hang")
    old = signal.signal(signal.SIGALRM, boom)
    signal.alarm(seconds)
    try:
        yield
    finally:
        signal.alarm(0)
        signal.signal(signal.SIGALRM, old)


def run_cli(capsys, *args):
    with deadline():
        rc = main(list(args))
    out = capsys.readouterr()
    return rc, out.out, out.err


def cli(*args, timeout=120, **kw):
    env = dict(os.environ, PYTHONPATH=SRC + os.pathsep + os.environ.get("PYTHONPATH", ""))
    return subprocess.run([sys.executable, "-m", "skelanim.cli", *args], capture_output=True, text=True,
                          timeout=timeout, env=env, **kw)


def write(path, data):
    Path(path).write_bytes(data if isinstance(data, bytes) else data.encode())
    return str(path)


def one_error_line(err):
    lines = [ln for ln in err.strip().splitlines() if ln]
    assert len(lines) == 1 and lines[0].startswith("skelanim: error: "), err
    assert "Traceback" not in err
    return lines[0]


# ============================================================================ security: URIs
SECRET = b"root:x:0:0:TOP-SECRET-BYTES\n" * 40


def _external(tmp_path, uri, data=None):
    doc, data0 = tiny_gltf()
    doc["buffers"][0]["uri"] = uri
    return write(tmp_path / "asset" / "a.gltf", gltf_bytes(doc)), data0


@pytest.fixture
def asset_dir(tmp_path):
    (tmp_path / "asset").mkdir()
    write(tmp_path / "secret.bin", SECRET)
    return tmp_path


@pytest.mark.parametrize("uri, why", [
    ("{secret}", "absolute path"),
    ("../secret.bin", "outside the asset's folder"),
    ("%2e%2e/secret.bin", "outside the asset's folder"),
    ("sub/../../secret.bin", "outside the asset's folder"),
    ("file://{secret}", "scheme 'file'"),
    ("http://example.com/a.bin", "scheme 'http'"),
    ("%2F{secret_rel}", "absolute path"),
    ("a.bin?x=1", "query"),
])
def test_buffer_uri_outside_the_folder_is_refused(asset_dir, capsys, uri, why):
    secret = str(asset_dir / "secret.bin")
    uri = uri.format(secret=secret, secret_rel=secret.lstrip("/"))
    p, _ = _external(asset_dir, uri)
    rc, out, err = run_cli(capsys, "info", p)
    line = one_error_line(err)
    assert rc == 2 and "/buffers/0/uri" in line and why in line
    assert "SECRET" not in err and "root:" not in err + out


def test_symlink_out_of_the_folder_is_refused_inside_is_read(asset_dir, capsys):
    doc, data = tiny_gltf()
    write(asset_dir / "outside.bin", data)
    os.symlink(asset_dir / "outside.bin", asset_dir / "asset" / "link.bin")
    p, _ = _external(asset_dir, "link.bin")
    rc, _, err = run_cli(capsys, "info", p)
    assert rc == 2 and "symlink" in one_error_line(err)
    # the same bytes inside the folder (also through a symlink that stays inside) load
    write(asset_dir / "asset" / "real.bin", data)
    os.symlink("real.bin", asset_dir / "asset" / "inner.bin")
    for name in ("real.bin", "inner.bin", "sub/../real.bin"):
        p, _ = _external(asset_dir, name)
        assert load(p).skeleton.num_joints == 2
    # an allowed extra folder opens the outside file: --allow-dir and $SKELANIM_ALLOW_DIRS
    p, _ = _external(asset_dir, "link.bin")
    rc, out, err = run_cli(capsys, "--allow-dir", str(asset_dir), "info", p)
    assert rc == 0, err


def test_image_uri_outside_the_folder_is_refused_and_never_read(asset_dir):
    doc, data = tiny_gltf()
    doc["images"] = [{"uri": "../secret.bin"}]
    p = write(asset_dir / "asset" / "a.gltf", gltf_bytes(doc, data))
    with pytest.raises(ImporterError, match=r"/images/0/uri: .*outside the asset's folder") as e:
        load(p)
    assert "SECRET" not in str(e.value)


def test_external_buffer_that_is_a_fifo_is_refused(asset_dir):
    os.mkfifo(asset_dir / "asset" / "pipe.bin")
    p, _ = _external(asset_dir, "pipe.bin")
    with deadline(), pytest.raises(ImporterError, match="/buffers/0/uri: .*FIFO"):
        load(p)


# ============================================================================ outputs
def test_output_that_is_a_device_fifo_or_directory_is_refused(tmp_path, capsys):
    fifo = tmp_path / "out.spu"
    os.mkfifo(fifo)
    for out, msg in ((str(fifo), "not a regular file"), ("/dev/full", "not a regular file"),
                     ("/dev/null", "not a regular file"), (str(tmp_path), "is a directory"),
                     (str(tmp_path) + "/", "is a directory")):
        rc, _, err = run_cli(capsys, "convert", "builtin", "-o", out)
        assert rc == 2 and msg in one_error_line(err), (out, err)
    assert stat.S_ISFIFO(os.stat(fifo).st_mode) and stat.S_ISCHR(os.stat("/dev/full").st_mode)
    with pytest.raises(SkelanimError, match="not a regular file"):
        atomic_write("/dev/full", b"x")


def test_output_folder_missing_or_read_only_fails_before_the_work(tmp_path, capsys, monkeypatch):
    import skelanim.render.commands as rc_mod
    import skelanim.io as io_mod
    called = []
    monkeypatch.setattr(rc_mod, "render", lambda a: called.append(a))
    monkeypatch.setattr(io_mod, "load", lambda *a, **k: called.append(a))
    cases = [("render", "builtin", "-o", str(tmp_path / "nope" / "x.png")),
             ("convert", "builtin", "-o", str(tmp_path / "nope" / "x.spu")),
             ("bake", "builtin", "-o", str(tmp_path / "nope" / "x.npz")),
             ("compress", "builtin", "-o", str(tmp_path / "nope" / "x.spu"))]
    for args in cases:
        rc, _, err = run_cli(capsys, *args)
        assert rc == 2 and "does not exist" in one_error_line(err), err
    # a folder that is not writable (root ignores modes, so the check is simulated)
    real_access = os.access
    monkeypatch.setattr(os, "access", lambda p, m: False if str(p) == str(tmp_path) else real_access(p, m))
    rc, _, err = run_cli(capsys, "render", "builtin", "-o", str(tmp_path / "x.png"))
    assert rc == 2 and "not writable" in one_error_line(err)
    assert called == []      # nothing was loaded or rendered


def test_closed_stdout_pipe_exits_quietly():
    env = dict(os.environ, PYTHONPATH=SRC)
    p = subprocess.Popen([sys.executable, "-m", "skelanim.cli", "info", "builtin", "--json", "--tree"],
                         stdout=subprocess.PIPE, stderr=subprocess.PIPE, env=env)
    p.stdout.read(5)
    p.stdout.close()          # `| head -c 5`
    err = p.stderr.read().decode()
    rc = p.wait(timeout=120)
    assert "Traceback" not in err and "Error" not in err, err
    assert rc in (0, 141)


def test_missing_dependency_says_what_to_install(tmp_path):
    code = textwrap.dedent(f"""
        import sys
        sys.modules[{{mod!r}}] = None          # as if not installed
        from skelanim.cli import main
        sys.exit(main({{args!r}}))
    """)
    env = dict(os.environ, PYTHONPATH=SRC)
    for mod, args in (("moderngl", ["render", "builtin", "-o", str(tmp_path / "a.png")]),
                      ("imageio", ["render", "builtin", "-o", str(tmp_path / "a.gif"), "--duration", "0.1"]),
                      ("glfw", ["view", "builtin"])):
        r = subprocess.run([sys.executable, "-c", code.format(mod=mod, args=args)], capture_output=True,
                           text=True, env=dict(env, DISPLAY=":99" if mod == "glfw" else env.get("DISPLAY", "")),
                           timeout=300)
        line = one_error_line(r.stderr)
        assert r.returncode == 2 and mod in line and "install" in line, (mod, r.stderr)
    # the glfw package without its system library (libglfw): say which library and how to get it
    r = subprocess.run([sys.executable, "-m", "skelanim.cli", "view", "builtin"], capture_output=True, text=True,
                       env=dict(env, DISPLAY=":99", PYGLFW_LIBRARY="/nonexistent/libglfw.so.3"), timeout=300)
    line = one_error_line(r.stderr)
    assert r.returncode == 2 and "GLFW system library" in line and "apt-get install" in line, r.stderr


# ============================================================================ inputs: FIFOs, sizes
@pytest.mark.parametrize("name, args", [
    ("f.bvh", ["info"]), ("f.gltf", ["info"]), ("f.glb", ["convert", "{f}", "-o", "{d}/o.spu"]),
    ("f.spu", ["ls"]), ("f.spu", ["extract", "{f}", "--type", "META", "--name", "asset", "-o", "{d}/x"]),
    ("f.fbx", ["info"]), ("f.raw", ["chunk", "{f}", "--type", "USER", "--name", "x", "-o", "{d}/c"]),
    ("f.chunk", ["pack", "{f}", "-o", "{d}/p.spu"]), ("f.bvh", ["render", "{f}", "-o", "{d}/x.png"]),
])
def test_fifo_and_device_inputs_are_refused_without_blocking(tmp_path, capsys, name, args):
    f = tmp_path / name
    os.mkfifo(f)
    args = [a.format(f=f, d=tmp_path) for a in args]
    if len(args) == 1:
        args.append(str(f))
    rc, _, err = run_cli(capsys, *args)
    assert rc == 2 and "FIFO" in one_error_line(err)
    rc, _, err = run_cli(capsys, "info", "/dev/zero")
    assert rc == 2 and "device" in one_error_line(err)
    with deadline(), pytest.raises(SkelanimError, match="FIFO"):
        Package.open(f)


def test_bvh_counts_are_checked_before_allocating(tmp_path):
    with deadline(20), pytest.raises(ImporterError, match="CHANNELS 1000000: a joint has 0 to 6"):
        load(write(tmp_path / "a.bvh", tiny_bvh("1000000 " + "Xrotation " * 1_000_000)))
    with pytest.raises(ImporterError, match="CHANNELS -3"):
        load(write(tmp_path / "b.bvh", tiny_bvh("-3 Xrotation")))
    with pytest.raises(ImporterError, match="listed twice"):
        load(write(tmp_path / "c.bvh", tiny_bvh("3 Xrotation Xrotation Yrotation")))
    text = tiny_bvh("0").replace("CHANNELS 6 Xposition Yposition Zposition Zrotation Xrotation Yrotation",
                                 "CHANNELS 0")
    with pytest.raises(ImporterError, match="no CHANNELS"):
        load(write(tmp_path / "d.bvh", text))


def test_bvh_parsing_is_linear_in_the_file_size(tmp_path):
    # 400,000 blank lines before MOTION: a backtracking '^\s*MOTION' search took hours on this
    text = tiny_bvh().replace("MOTION", "\n" * 400_000 + " MOTION x")
    with deadline(30), pytest.raises(ImporterError, match="no MOTION"):
        load(write(tmp_path / "a.bvh", text))


def test_gltf_accessor_sizes_are_checked_before_allocating(tmp_path):
    doc, data = tiny_gltf()
    doc["accessors"].append({"componentType": 5126, "count": 2 ** 31, "type": "VEC3"})
    doc["meshes"][0]["primitives"][0]["attributes"]["NORMAL"] = 7
    with deadline(20), pytest.raises(ImporterError, match=r"/accessors/7/count: .*without a bufferView"):
        load(write(tmp_path / "a.gltf", gltf_bytes(doc, data)))


# ============================================================================ garbage: glTF
def _times(values):
    doc, data = tiny_gltf()
    v = doc["bufferViews"][doc["accessors"][5]["bufferView"]]
    b = bytearray(data)
    b[v["byteOffset"]:v["byteOffset"] + 12] = np.array(values, np.float32).tobytes()
    return doc, bytes(b)


MUTATIONS = [   # (pointer, value or DELETE, expected pointer in the message)
    ("/accessors/0/byteOffset", -4, "/accessors/0/byteOffset"),
    ("/accessors/0/count", 1.5, "/accessors/0/count"),
    ("/accessors/0/count", -3, "/accessors/0/count"),
    ("/accessors/0/count", "3", "/accessors/0/count"),
    ("/accessors/0/count", 0, "/accessors/0/count"),
    ("/accessors/0/count", 4, "/accessors/0/count"),              # past its bufferView
    ("/accessors/0/bufferView", 99, "/accessors/0/bufferView"),
    ("/accessors/0/componentType", 5124, "/accessors/0/componentType"),
    ("/accessors/0/type", "VEC5", "/accessors/0/type"),
    ("/bufferViews/0/buffer", 3, "/bufferViews/0/buffer"),
    ("/bufferViews/0/byteOffset", 10 ** 9, "/bufferViews/0"),
    ("/bufferViews/0/byteStride", 2, "/bufferViews/0/byteStride"),
    ("/buffers/0/byteLength", 10 ** 6, "/buffers/0/byteLength"),
    ("/nodes/2/mesh", 5, "/nodes/2/mesh"),
    ("/nodes/2/skin", 1, "/nodes/2/skin"),
    ("/nodes/0/children", [0], "/nodes/0/children/0"),
    ("/nodes/0/children", [1, 1], "/nodes/0/children"),
    ("/nodes/1/children", [0], "/nodes/"),                          # a cycle
    ("/nodes/1/scale", [1, 0, 1], "/nodes/1/scale"),
    ("/nodes/1/rotation", [0, 0, 0, 0], "/nodes/1/rotation"),
    ("/nodes/1/translation", [0, "x", 0], "/nodes/1/translation/1"),
    ("/skins/0/joints", [0, 7], "/skins/0/joints/1"),
    ("/skins/0/joints", [0, 0], "/skins/0/joints/1"),
    ("/skins/0/joints", [], "/skins/0/joints"),
    ("/skins/0/inverseBindMatrices", 0, "/skins/0/inverseBindMatrices"),
    ("/meshes/0/primitives/0/attributes/POSITION", 42, "/meshes/0/primitives/0/attributes/POSITION"),
    ("/meshes/0/primitives/0/indices", 0, "/meshes/0/primitives/0/indices"),
    ("/meshes/0/primitives", [], "/meshes/0/primitives"),
    ("/animations/0/channels/0/sampler", 1, "/animations/0/channels/0/sampler"),
    ("/animations/0/channels/0/target/path", "colour", "/animations/0/channels/0/target/path"),
    ("/animations/0/channels/0/target/node", -1, "/animations/0/channels/0/target/node"),
    ("/animations/0/samplers/0/interpolation", "BEZIER", "/animations/0/samplers/0/interpolation"),
    ("/animations/0/samplers/0/interpolation", "CUBICSPLINE", "/animations/0/samplers/0/output"),
    ("/animations/0/samplers/0/output", 0, "/animations/0/samplers/0/output"),   # VEC3 for a rotation
    ("/animations/0/samplers/0/input", 0, "/animations/0/samplers/0/input"),
    ("/accessors/6/count", 2, "/animations/0/samplers/0/output"),               # fewer outputs than inputs
    ("/animations/0/channels", [], "/animations/0/channels"),
    ("/asset/version", "1.0", "/asset/version"),
    ("/asset", "DELETE", "/asset"),
    ("/extensionsRequired", ["KHR_animation_pointer"], "/extensionsRequired/0"),
    ("/scene", 4, "/scene"),
]


@pytest.mark.parametrize("pointer, value, where", MUTATIONS, ids=[f"{m[0]}={m[1]!r}"[:60] for m in MUTATIONS])
def test_gltf_spec_violations_name_their_json_pointer(tmp_path, pointer, value, where):
    doc, data = tiny_gltf()
    set_ptr(doc, pointer, value, delete=value == "DELETE")
    for p in (write(tmp_path / "a.gltf", gltf_bytes(doc, data)), write(tmp_path / "a.glb", glb_bytes(doc, data))):
        with deadline(), pytest.raises(ImporterError) as e:
            load(p)
        assert f": {where}" in str(e.value), str(e.value)


@pytest.mark.parametrize("times, msg", [([0, 0.5, 0.5], "strictly increase"), ([0, 1, 0.5], "strictly increase"),
                                        ([-1, 0, 1], "negative"), ([0, np.nan, 1], "NaN")])
def test_gltf_key_times_must_increase(tmp_path, times, msg):
    doc, data = _times(times)
    with pytest.raises(ImporterError, match=f"/animations/0/samplers/0/input: .*{msg}"):
        load(write(tmp_path / "a.gltf", gltf_bytes(doc, data)))


def test_gltf_duplicate_channel_target_and_json_garbage(tmp_path):
    doc, data = tiny_gltf()
    doc["animations"][0]["channels"].append(dict(doc["animations"][0]["channels"][0]))
    with pytest.raises(ImporterError, match="/animations/0/channels/1/target: node 1 rotation is already"):
        load(write(tmp_path / "a.gltf", gltf_bytes(doc, data)))
    for text, msg in ((b"[" * 100_000, "nested"), (b'{"asset": NaN}', "NaN"), (b"\xff\xfe{}", "UTF-8"),
                      (b"[1, 2]", "top level")):
        with deadline(), pytest.raises(ImporterError, match=msg):
            load(write(tmp_path / "b.gltf", text))


@pytest.mark.parametrize("edit, msg", [
    (lambda b: b[:8] + struct.pack("<I", len(b) + 100) + b[12:], "header says"),
    (lambda b: b[:4] + struct.pack("<I", 3) + b[8:], "version 3"),
    (lambda b: b[:12] + struct.pack("<I", 0xFFFFFFF0) + b[16:], "runs past the end"),
    (lambda b: b[:-4], "header says"),
    (lambda b: b[:12] + b[12:16] + struct.pack("<I", 0x004E4942) + b[20:], "first chunk must be the JSON"),
])
def test_glb_container_is_checked(tmp_path, edit, msg):
    doc, data = tiny_gltf()
    b = glb_bytes(doc, data)
    assert load(write(tmp_path / "ok.glb", b)).skeleton.num_joints == 2
    with pytest.raises(ImporterError, match=f"GLB: .*{msg}"):
        load(write(tmp_path / "a.glb", edit(b)))


def test_glb_bin_chunk_past_the_end_after_fixing_the_total(tmp_path):
    doc, data = tiny_gltf()
    b = bytearray(glb_bytes(doc, data))
    jlen = struct.unpack_from("<I", b, 12)[0]
    struct.pack_into("<I", b, 20 + jlen, len(data) + 64)       # BIN length past EOF, total length intact
    with pytest.raises(ImporterError, match="GLB: chunk 1 .* runs past the end"):
        load(write(tmp_path / "a.glb", bytes(b)))


# ============================================================================ garbage: .spu
def _pkg(tmp_path):
    p = tmp_path / "p.spu"
    write_package(p, [("META", "m", b'{"a":1}'), ("USER", "x", b"\x01\x02\x03"), ("USER", "y", b"abc")])
    return p, bytearray(p.read_bytes())


def _fix_toc_crc(b):
    toc_len = struct.unpack_from("<I", b, 24)[0]
    struct.pack_into("<I", b, 28, zlib.crc32(bytes(b[32:32 + toc_len])) & 0xFFFFFFFF)
    return bytes(b)


def test_spu_toc_must_match_the_chunk_count_types_and_be_unique(tmp_path, capsys):
    p, b = _pkg(tmp_path)
    bad = {}
    c = bytearray(b); struct.pack_into("<I", c, 12, 2); bad["count"] = (_fix_toc_crc(c), "after its 2 chunks")
    c = bytearray(b); c[32:36] = b"ME\0A"; bad["nul"] = (_fix_toc_crc(c), "printable")
    c = bytearray(b); c[32:36] = b"ME\x07A"; bad["ctl"] = (_fix_toc_crc(c), "printable")
    c = bytearray(b)                                  # entry 2 (USER y) renamed to USER x: a duplicate
    e2 = 32 + 2 * 40
    assert bytes(c[e2 + 32:e2 + 33]) == b"y"
    c[e2 + 32] = ord("x"); bad["dup"] = (_fix_toc_crc(c), "second USER chunk named 'x'")
    for key, (data, msg) in bad.items():
        q = write(tmp_path / f"{key}.spu", data)
        with pytest.raises(FormatError, match=msg):
            Package.open(q)
        rc, _, err = run_cli(capsys, "ls", q)
        assert rc == 2 and msg.split()[0] in one_error_line(err)


def test_ls_verify_checks_payload_crcs(tmp_path, capsys):
    p, b = _pkg(tmp_path)
    b[-16] ^= 0xFF                       # inside the last payload ("abc" at its 16-aligned offset)
    q = write(tmp_path / "c.spu", bytes(b))
    rc, out, _ = run_cli(capsys, "ls", q)
    assert rc == 0 and "USER" in out      # the TOC alone is intact
    rc, _, err = run_cli(capsys, "ls", "--verify", q)
    assert rc == 2 and "USER 'y' is corrupt" in one_error_line(err)
    rc, _, err = run_cli(capsys, "extract", q, "--type", "USER", "--name", "y", "-o", str(tmp_path / "y"))
    assert rc == 2 and "corrupt" in err and not (tmp_path / "y").exists()
    rc, out, err = run_cli(capsys, "ls", "--verify", str(p))
    assert rc == 0 and "checksums verified" in out


# ============================================================================ process faults
_KILLER = textwrap.dedent("""
    import os, signal, sys
    from skelanim import cli
    from skelanim.files import atomic_write
    out, how, mode = sys.argv[1], sys.argv[2], sys.argv[3]
    cli._install_signal_handlers()
    def fill(f):
        f.write(b"NEW" * 100000)
        f.flush()
        os.kill(os.getpid(), getattr(signal, how))
        f.write(b"more")
    def writer(tmp):
        with open(tmp, "wb") as f:
            fill(f)
    try:
        atomic_write(out, file_writer=fill) if mode == "file" else atomic_write(out, writer=writer)
    except cli.Terminated as t:
        sys.exit(128 + t.signum)
    except KeyboardInterrupt:
        sys.exit(130)
""")


@pytest.mark.parametrize("how", ["SIGKILL", "SIGTERM", "SIGINT"])
@pytest.mark.parametrize("mode", ["file", "path"])
def test_a_killed_write_leaves_the_old_output_and_no_temp(tmp_path, how, mode):
    out = tmp_path / "o.spu"
    out.write_bytes(b"OLD")
    r = subprocess.run([sys.executable, "-c", _KILLER, str(out), how, mode], capture_output=True,
                       env=dict(os.environ, PYTHONPATH=SRC), timeout=120)
    assert r.returncode != 0
    assert out.read_bytes() == b"OLD"
    left = sorted(p.name for p in tmp_path.iterdir() if p.name != "o.spu")
    if how == "SIGKILL" and mode == "path":
        assert len(left) == 1 and left[0].startswith(".o.")        # a named temp survives kill -9 ...
        atomic_write(out, b"NEXT")                                 # ... and the next write removes it
        left = sorted(p.name for p in tmp_path.iterdir() if p.name != "o.spu")
        assert out.read_bytes() == b"NEXT"
    assert left == [], left
    if how != "SIGKILL":
        assert "Traceback" not in r.stderr.decode()


def test_kill_during_convert_and_concurrent_writers(tmp_path):
    out = tmp_path / "o.spu"
    env = dict(os.environ, PYTHONPATH=SRC)
    args = [sys.executable, "-m", "skelanim.cli", "convert", "builtin", "-o", str(out)]
    assert subprocess.run(args, env=env, capture_output=True, timeout=300).returncode == 0
    good = out.read_bytes()
    for delay in (0.3, 0.8, 1.5):
        p = subprocess.Popen(args, env=env, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
        time.sleep(delay)
        p.send_signal(signal.SIGKILL if delay != 0.8 else signal.SIGTERM)
        p.wait(timeout=120)
        with Package.open(out) as pkg:               # old or new: always a complete package
            pkg.verify()
        assert [q.name for q in tmp_path.iterdir()] == ["o.spu"]
    ps = [subprocess.Popen(args, env=env, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL) for _ in range(2)]
    assert [p.wait(timeout=300) for p in ps] == [0, 0]
    assert out.read_bytes() == good and [q.name for q in tmp_path.iterdir()] == ["o.spu"]


def test_a_quaternion_too_long_to_normalize_is_refused():
    """Found by tools/fuzz.py: a float32 rotation of 1e20 is finite, but |q|^2 overflows and it
    normalized to (0, 0, 0, 0); convert then wrote a package skelanim itself refuses."""
    from skelanim.clip import Clip
    from skelanim.errors import DataError
    r = np.array([[[0, 0, 0, 1], [1e20, 0, 0, 1]]] * 2, np.float32)
    with pytest.raises(DataError, match="too long to normalize"):
        Clip("c", 30.0, np.zeros((2, 2, 3), np.float32), r, np.ones((2, 2, 3), np.float32))


def test_damaged_fbx_is_called_damaged_and_other_bytes_not_fbx(tmp_path, capsys):
    """A real FBX cut short (binary and ASCII) is 'truncated or corrupt', bytes with no FBX header
    are 'not an FBX file'; ufbx's own words follow, the CLI exits 2 with one line."""
    from conftest import asset
    binary, ascii_ = asset("fbx/maya_kenney_character_7700_binary.fbx"), asset("fbx/blender_279_sausage_6100_ascii.fbx")
    cases = {"bin.fbx": (binary.read_bytes()[:60000], "truncated or corrupt FBX file"),
             "asc.fbx": (ascii_.read_bytes()[:3000], "truncated or corrupt FBX file"),
             "junk.fbx": (bytes(range(256)) * 20, "not an FBX file")}
    for name, (data, words) in cases.items():
        f = write(tmp_path / name, data)
        rc, _, err = run_cli(capsys, "info", str(f))
        line = one_error_line(err)
        assert rc == 2 and words in line and str(f) in line and "ufbx:" in line, (name, line)
