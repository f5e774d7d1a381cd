"""skelanim.offline.meshopt: the EXT_meshopt_compression / KHR_meshopt_compression bitstream decoders.

- against an independent implementation, meshoptimizer's own (npm ``meshoptimizer``, its WebAssembly
  build run by node): seeded random data of several strides and counts (0, 1, 255, 256, 257, 1000+),
  vertex cache optimized triangle lists and index sequences go through its encoders (vertex codec
  versions 0 and 1, every level; the octahedral, quaternion, exponential and color filter
  encoders), and the decoded bytes must equal its decoder's byte for byte, and the original input
  for lossless data (triangles up to the codec's rotation of each triangle's indices); random bytes
  through each filter, where the spec leaves values unspecified, also match its decoder;
- corrupt data: truncations at many offsets, random byte flips and random garbage either decode
  (to exactly what meshoptimizer's decoder gives, when that accepts them) or raise MeshoptError,
  quickly, and never anything else; nothing meshoptimizer rejects is accepted;
- without node: tests/test_meshopt_spec.py (streams built from the spec's text, parameter rules).
"""
import functools
import json
import os
import shutil
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest

from skelanim.offline.meshopt import MeshoptError, decode_buffer_view

SEED = 20240611


def _meshopt_package():
    """The npm package meshoptimizer's folder: under $SKELANIM_NODE_CACHE (CI), the default node
    cache of .ci/run, or /tmp/npmt; None when none has it."""
    for d in (os.environ.get("SKELANIM_NODE_CACHE"), str(Path.home() / ".cache" / "skelanim-node"), "/tmp/npmt"):
        if d and (Path(d) / "node_modules" / "meshoptimizer" / "package.json").is_file():
            return Path(d) / "node_modules" / "meshoptimizer"
    return None


# The JS side: each job encodes its input (filter encoder, then the codec) and decodes the result
# with meshoptimizer's decoder, or only decodes (corrupt data: .dec, or .err with its message).
NODE_SCRIPT = r"""
import { readFileSync, writeFileSync } from 'fs';
import { pathToFileURL } from 'url';
const [pkg, jobsPath] = process.argv.slice(2);
const { MeshoptEncoder: E, MeshoptDecoder: D } = await import(pathToFileURL(pkg + '/index.js'));
await E.ready; await D.ready;
const floats = (u8) => new Float32Array(u8.buffer, u8.byteOffset, u8.length / 4);
for (const j of JSON.parse(readFileSync(jobsPath, 'utf8'))) {
  const src = new Uint8Array(readFileSync(j.in));
  if (j.op === 'encode') {
    let raw = src;
    if (j.filter !== 'NONE' && !j.rawfilter) {
      const enc = { OCTAHEDRAL: E.encodeFilterOct, QUATERNION: E.encodeFilterQuat,
                    EXPONENTIAL: E.encodeFilterExp, COLOR: E.encodeFilterColor }[j.filter];
      raw = enc(floats(src), j.count, j.stride, j.bits, j.expmode);
    }
    if (j.reorder) {    // vertex cache + vertex fetch optimization, as gltfpack does
      const idx = j.stride === 2 ? new Uint32Array(new Uint16Array(src.buffer, 0, j.count)) : new Uint32Array(src.buffer, 0, j.count);
      E.reorderMesh(idx, true, false);
      raw = j.stride === 2 ? new Uint8Array(new Uint16Array(idx).buffer) : new Uint8Array(idx.buffer);
    }
    let enc;
    if (j.mode === 'ATTRIBUTES') enc = E.encodeVertexBufferLevel(raw, j.count, j.stride, j.level, j.version);
    else if (j.mode === 'TRIANGLES') enc = E.encodeIndexBuffer(raw, j.count, j.stride);
    else enc = E.encodeIndexSequence(raw, j.count, j.stride);
    writeFileSync(j.out + '.raw', raw);
    writeFileSync(j.out + '.enc', enc);
  }
  const data = j.op === 'encode' ? new Uint8Array(readFileSync(j.out + '.enc')) : src;
  const dec = new Uint8Array(j.count * j.stride);
  try {
    D.decodeGltfBuffer(dec, j.count, j.stride, data, j.mode, j.filter === 'NONE' ? undefined : j.filter);
    writeFileSync(j.out + '.dec', dec);
  } catch (e) {
    writeFileSync(j.out + '.err', String(e));
  }
}
"""


def _run_node(folder: Path, jobs):
    pkg = _meshopt_package()
    if shutil.which("node") is None or pkg is None:
        pytest.skip("node and the npm package meshoptimizer are needed (.ci/run installs them into "
                    "$SKELANIM_NODE_CACHE)")
    script = folder / "meshopt_jobs.mjs"
    script.write_text(NODE_SCRIPT)
    (folder / "jobs.json").write_text(json.dumps(jobs))
    r = subprocess.run(["node", str(script), str(pkg), str(folder / "jobs.json")], capture_output=True,
                       text=True, timeout=120)
    assert r.returncode == 0, r.stderr[-3000:]


def _grid(w, h, base=0):
    t = []
    for y in range(h):
        for x in range(w):
            a = base + y * (w + 1) + x
            t += [a, a + w + 1, a + 1, a + 1, a + w + 1, a + w + 2]
    return np.array(t, np.int64)


def _unit(rng, n, d):
    v = rng.normal(size=(n, d))
    return v / np.linalg.norm(v, axis=1, keepdims=True)


@functools.lru_cache(maxsize=None)
def _cases():
    """(name, input bytes, job fields) of every encode job, from one seeded generator."""
    rng = np.random.default_rng(SEED)
    out = []

    def add(name, raw, **job):
        job.setdefault("filter", "NONE")
        out.append((name, bytes(raw), job))

    counts = (0, 1, 17, 255, 256, 257, 1000)
    for version in (0, 1):
        for stride in (4, 8, 12, 16, 20, 48, 64, 100, 256):
            for count in counts:
                kind = (stride + count + version) % 4
                if kind == 0:       # noise: literal and 8-bit groups
                    raw = rng.integers(0, 256, count * stride, dtype=np.uint8).tobytes()
                elif kind == 1:     # smooth float32 curves
                    raw = np.cumsum(rng.normal(0, 1, (count, stride // 4)), 0).astype(np.float32).tobytes()
                elif kind == 2:     # quantized positions, small 16-bit steps
                    raw = np.cumsum(rng.integers(-4, 5, (count, stride // 2)), 0).astype(np.int16).tobytes()
                else:               # mostly constant bytes with rare changes
                    a = np.zeros((count, stride), np.uint8)
                    a[rng.random((count, stride)) < 0.05] = rng.integers(0, 256)
                    raw = np.cumsum(a, 0, dtype=np.uint8).tobytes()
                level = (stride // 4 + count) % 4
                add(f"attr_v{version}_s{stride}_n{count}_l{level}", raw, mode="ATTRIBUTES", count=count,
                    stride=stride, version=version, level=level)
    # version 1, level 3 on data that makes the encoder pick its channel modes: 16-bit deltas
    # (quantized curves) and 32-bit XOR deltas with a rotation (noisy floats: 1, float16-precise: 3)
    for stride in (4, 12, 16, 64):
        for count in (1, 17, 256, 1000):
            for kind, a in (("noise", rng.normal(0, 1, (count, stride // 4)).astype(np.float32)),
                            ("half", rng.normal(0, 1, (count, stride // 4)).astype(np.float16).astype(np.float32)),
                            ("i16", np.cumsum(rng.integers(-300, 300, (count, stride // 2)), 0).astype(np.int16))):
                add(f"attr_v1_{kind}_s{stride}_n{count}", a.tobytes(), mode="ATTRIBUTES", count=count, stride=stride,
                    version=1, level=3)
    for version, level in ((0, 2), (1, 3)):          # the 256-element blocks, many of them
        raw = np.cumsum(rng.integers(-2, 3, (3000, 24)), 0).astype(np.int16).tobytes()
        add(f"attr_long_v{version}", raw, mode="ATTRIBUTES", count=3000, stride=48, version=version, level=level)

    for count in (0, 1, 3, 255, 256, 257, 1500):
        version = count % 2
        for stride in (4, 8):
            for bits in ((2, 5, 8) if stride == 4 else (2, 8, 12, 16)):
                v = np.concatenate([_unit(rng, count, 3), rng.uniform(-1, 1, (count, 1))], 1).astype(np.float32)
                add(f"oct_s{stride}_b{bits}_n{count}", v.tobytes(), mode="ATTRIBUTES", count=count, stride=stride,
                    version=version, level=2, filter="OCTAHEDRAL", bits=bits)
                c = rng.uniform(0, 1, (count, 4)).astype(np.float32)
                add(f"color_s{stride}_b{bits}_n{count}", c.tobytes(), mode="ATTRIBUTES", count=count,
                    stride=stride, version=1, level=2, filter="COLOR", bits=bits)
        for bits in (4, 9, 12, 16):
            q = _unit(rng, count, 4).astype(np.float32)
            add(f"quat_b{bits}_n{count}", q.tobytes(), mode="ATTRIBUTES", count=count, stride=8, version=version,
                level=2, filter="QUATERNION", bits=bits)
        for stride in (4, 12, 16):
            for bits, expmode in ((8, "Separate"), (15, "SharedVector"), (23, "SharedComponent"), (24, "Clamped")):
                f = rng.normal(size=(count, stride // 4)) * 10.0 ** rng.integers(-20, 20, (count, stride // 4))
                add(f"exp_s{stride}_b{bits}_{expmode}_n{count}", f.astype(np.float32).tobytes(), mode="ATTRIBUTES",
                    count=count, stride=stride, version=version, level=2, filter="EXPONENTIAL", bits=bits,
                    expmode=expmode)
        # random bytes through the filters: values the spec leaves unspecified, decoded as meshoptimizer does
        for filt, strides in (("OCTAHEDRAL", (4, 8)), ("QUATERNION", (8,)), ("EXPONENTIAL", (4, 8)),
                              ("COLOR", (4, 8))):
            for stride in strides:
                raw = rng.integers(0, 256, count * stride, dtype=np.uint8).tobytes()
                add(f"rawfilter_{filt}_s{stride}_n{count}", raw, mode="ATTRIBUTES", count=count, stride=stride,
                    version=0, level=1, filter=filt, rawfilter=True)

    g = _grid(20, 15).reshape(-1, 3)
    lists = {
        "empty": np.zeros(0, np.int64),
        "one": np.array([0, 1, 2]),
        "grid": _grid(40, 30),
        "shuffled": g[rng.permutation(len(g))].ravel(),
        "rotated": np.array([np.roll(t, rng.integers(3)) for t in g]).ravel(),
        "random": rng.integers(0, 600, 3 * 500),
        "degenerate": np.repeat(rng.integers(0, 40, 300), 3),
        "two_meshes": np.concatenate([_grid(12, 9), _grid(8, 8)]),     # the second restarts at 0
        "t85": _grid(17, 5)[:255],
        "t86": _grid(17, 5)[:258],
        "offset": _grid(30, 30, base=70000),
        "huge": rng.integers(0, 2**32 - 2, 3 * 400),
    }
    for name, idx in lists.items():
        for stride in (2, 4):
            if stride == 2 and idx.size and idx.max() > 0xffff:
                continue
            raw = idx.astype("<u2" if stride == 2 else "<u4").tobytes()
            add(f"tri_{name}_s{stride}", raw, mode="TRIANGLES", count=len(idx), stride=stride)
            if name in ("grid", "random", "shuffled"):
                add(f"tri_{name}_opt_s{stride}", raw, mode="TRIANGLES", count=len(idx), stride=stride, reorder=True)
            if name != "huge":          # the sequence codec's deltas are limited to 31 bits
                add(f"seq_{name}_s{stride}", raw, mode="INDICES", count=len(idx), stride=stride)
    for n in (0, 1, 255, 256, 257, 2000):
        i = np.arange(n)
        strip = i // 2 + (i % 2) * 5000                          # two interleaved runs (bimodal)
        add(f"seq_bimodal_n{n}", strip.astype("<u4").tobytes(), mode="INDICES", count=n, stride=4)
        add(f"seq_random_n{n}", rng.integers(0, 65536, n).astype("<u2").tobytes(), mode="INDICES", count=n, stride=2)
    return out


@pytest.fixture(scope="module")
def encoded(tmp_path_factory):
    """{name: (job, the codec's input (the filter encoder's output, if any), the encoded bytes,
    meshoptimizer's decoding of them)}."""
    folder = tmp_path_factory.mktemp("meshopt_js")
    cases = _cases()
    jobs = []
    for name, raw, job in cases:
        (folder / f"{name}.in").write_bytes(raw)
        jobs.append({"op": "encode", "in": str(folder / f"{name}.in"), "out": str(folder / name), **job})
    _run_node(folder, jobs)
    res = {}
    for name, _, job in cases:
        err = folder / f"{name}.err"
        assert not err.exists(), f"{name}: meshoptimizer could not decode its own encoding: {err.read_text()}"
        res[name] = (job, (folder / f"{name}.raw").read_bytes(), (folder / f"{name}.enc").read_bytes(),
                     (folder / f"{name}.dec").read_bytes())
    return res


def _decode(job, data):
    return decode_buffer_view(data, job["count"], job["stride"], job["mode"], job["filter"])


def _check_same(name, job, mine, js):
    assert len(mine) == job["count"] * job["stride"], name
    if mine != js:
        a = np.frombuffer(mine, np.uint8).reshape(job["count"], -1)
        b = np.frombuffer(js, np.uint8).reshape(job["count"], -1)
        rows = np.nonzero((a != b).any(1))[0]
        raise AssertionError(f"{name}: {len(rows)} elements differ from meshoptimizer's decoder, first "
                             f"{rows[0]}: {a[rows[0]].tolist()} != {b[rows[0]].tolist()}")


def test_attributes_match_meshoptimizer_and_the_input(encoded):
    n = 0
    channels, controls = set(), set()
    for name, (job, raw, enc, js) in encoded.items():
        if job["mode"] != "ATTRIBUTES" or job["filter"] != "NONE":
            continue
        assert enc[0] == (0xa0 if job["version"] == 0 else 0xa1), name
        if job["version"] == 1 and job["count"]:
            channels |= set(enc[len(enc) - job["stride"] // 4:])
            controls |= {(c >> s) & 3 for c in enc[1:1 + job["stride"] // 4] for s in (0, 2, 4, 6)}
        _check_same(name, job, _decode(job, enc), js)
        assert js == raw, f"{name}: meshoptimizer's round trip is not lossless"
        # a memoryview slice of a larger buffer reads the same
        assert decode_buffer_view(memoryview(b"xx" + enc + b"yy")[2:-2], job["count"], job["stride"],
                                  "ATTRIBUTES") == raw, name
        n += 1
    assert n > 100
    # the version 1 streams used every control mode (of their first block) and every channel mode
    assert controls == {0, 1, 2, 3}, controls
    assert {0x00, 0x01} <= channels and {c >> 4 for c in channels if c & 15 == 2} >= {1, 3}, sorted(channels)


def test_filters_match_meshoptimizer(encoded):
    n = 0
    for name, (job, raw, enc, js) in encoded.items():
        if job["filter"] == "NONE":
            continue
        _check_same(name, job, _decode(job, enc), js)
        # the codec is lossless: decoding without the filter gives the filter encoder's output
        assert decode_buffer_view(bytearray(enc), job["count"], job["stride"], "ATTRIBUTES") == raw, name
        n += 1
    assert n > 100


def test_filters_reconstruct_their_input(encoded):
    """The decoded values are the encoded vectors, to the precision of the bits used (the spec's
    formulas, independent of meshoptimizer's decoder)."""
    rng_cases = {name: c for name, c in encoded.items() if c[0]["filter"] != "NONE" and not c[0].get("rawfilter")
                 and c[0]["count"] >= 255}
    src = {name: raw for name, raw, _ in _cases() if name in rng_cases}
    for name, (job, _, enc, _) in rng_cases.items():
        want = np.frombuffer(src[name], np.float32).reshape(job["count"], -1)
        out = _decode(job, enc)
        bits, stride = job["bits"], job["stride"]
        if job["filter"] == "OCTAHEDRAL":
            got = np.frombuffer(out, np.int8 if stride == 4 else np.int16).reshape(-1, 4)[:, :3] / (
                127.0 if stride == 4 else 32767.0)
            err = np.abs(got - want[:, :3]).max()
            assert err < 4.0 / (1 << (bits - 1)) + 2.0 / (127 if stride == 4 else 32767), (name, err)
        elif job["filter"] == "QUATERNION":
            got = np.frombuffer(out, np.int16).reshape(-1, 4) / 32767.0
            err = np.minimum(np.abs(got - want).max(1), np.abs(got + want).max(1)).max()
            assert err < 2.0 / (1 << (bits - 1)) + 2.0 / 32767, (name, err)
        elif job["filter"] == "EXPONENTIAL" and job["expmode"] == "Separate":
            got = np.frombuffer(out, np.float32).reshape(want.shape)
            rel = np.abs(got - want) / np.maximum(np.abs(want), 1e-30)
            assert rel.max() < 2.0 ** (1 - bits), (name, rel.max())
        elif job["filter"] == "COLOR":
            top = 255.0 if stride == 4 else 65535.0
            got = np.frombuffer(out, np.uint8 if stride == 4 else np.uint16).reshape(-1, 4) / top
            err = np.abs(got - want).max()
            assert err < 4.0 / (1 << (bits - 1)) + 2.0 / top, (name, err)


def test_triangles_match_meshoptimizer_and_the_input(encoded):
    n = 0
    for name, (job, raw, enc, js) in encoded.items():
        if job["mode"] != "TRIANGLES":
            continue
        assert enc[0] == 0xe1, name
        mine = _decode(job, enc)
        _check_same(name, job, mine, js)
        dt = "<u2" if job["stride"] == 2 else "<u4"
        got = np.frombuffer(mine, dt).reshape(-1, 3).astype(np.int64)
        want = np.frombuffer(raw, dt).reshape(-1, 3).astype(np.int64)
        # the codec may rotate a triangle's indices (the winding is kept)
        ok = np.zeros(len(want), bool)
        for r in range(3):
            ok |= (np.roll(want, -r, axis=1) == got).all(1)
        assert ok.all(), f"{name}: triangle {np.nonzero(~ok)[0][:1]} changed"
        n += 1
    assert n >= 25


def test_index_sequences_match_meshoptimizer_and_the_input(encoded):
    n = 0
    for name, (job, raw, enc, js) in encoded.items():
        if job["mode"] != "INDICES":
            continue
        assert enc[0] == 0xd1, name
        mine = _decode(job, enc)
        _check_same(name, job, mine, js)
        assert mine == raw, name
        n += 1
    assert n >= 20


def _variants(rng, enc: bytes):
    """Corruptions of one stream: truncations at many offsets, byte flips, inserted / removed bytes."""
    n = len(enc)
    cuts = {0, 1, 2, n - 1, n - 2, n // 2}
    cuts |= set(rng.integers(0, n, 6).tolist())
    out = [enc[:c] for c in sorted(cuts) if 0 <= c < n]
    for _ in range(8):
        e = bytearray(enc)
        for _ in range(rng.integers(1, 4)):
            p = int(rng.integers(0, n))
            e[p] = int(rng.integers(0, 256)) if rng.random() < 0.5 else e[p] ^ (1 << int(rng.integers(8)))
        out.append(bytes(e))
    p = int(rng.integers(1, n))
    out += [enc + b"\0", enc[:p] + enc[p + 1:], enc[:p] + b"\x7f" + enc[p:]]
    return out


BOUNDSCHECKED = r'''
import json, sys
from skelanim.offline.meshopt import MeshoptError, decode_buffer_view
done = ok = 0
for path, mode, count, stride, filt in json.load(open(sys.argv[1])):
    with open(path, "rb") as f:
        data = f.read()
    try:
        out = decode_buffer_view(data, count, stride, mode, filt)
        assert len(out) == count * stride, path
        ok += path.endswith(".valid")
    except MeshoptError:
        pass
    done += 1
print(done, ok)
'''


def test_corrupt_data_decodes_or_raises_meshopt_error(encoded, tmp_path):
    rng = np.random.default_rng(SEED + 1)
    names = sorted(encoded)
    picked = [names[i] for i in rng.choice(len(names), 90, replace=False)]
    picked = [nm for nm in picked if encoded[nm][0]["count"] <= 1000]
    jobs = []
    for name in picked:
        job, _, enc, _ = encoded[name]
        for v in _variants(rng, enc):
            jobs.append((name, job, v))
    # random garbage after a valid header byte, for every mode
    for mode, head, strides in (("ATTRIBUTES", 0xa0, (4, 8, 16)), ("ATTRIBUTES", 0xa1, (4, 8, 16)),
                                ("TRIANGLES", 0xe1, (2, 4)), ("INDICES", 0xd1, (2, 4))):
        for stride in strides:
            for count in (0, 3, 30, 300):
                for size in (1, 20, 40, 100, 400):
                    data = bytes([head]) + rng.integers(0, 256, size, dtype=np.uint8).tobytes()
                    if mode == "INDICES" and rng.random() < 0.5:       # short varints: may decode
                        data = bytes([head]) + rng.integers(0, 128, size, dtype=np.uint8).tobytes()
                    jobs.append((f"garbage_{mode}", {"mode": mode, "count": count, "stride": stride,
                                                     "filter": "NONE"}, data))
    node_jobs = []
    for k, (name, job, data) in enumerate(jobs):
        (tmp_path / f"c{k}.in").write_bytes(data)
        node_jobs.append({"op": "decode", "in": str(tmp_path / f"c{k}.in"), "out": str(tmp_path / f"c{k}"),
                          "mode": job["mode"], "count": job["count"], "stride": job["stride"],
                          "filter": job["filter"]})
    _run_node(tmp_path, node_jobs)

    # every kernel read bounds-checked (NUMBA_BOUNDSCHECK=1, compiled apart from the normal cache):
    # the valid streams and all the corrupt ones decode or raise MeshoptError, and nothing reads
    # outside the input (an IndexError) or crashes the process
    valid = []
    for name, (job, _, enc, _) in encoded.items():
        (tmp_path / f"{name}.valid").write_bytes(enc)
        valid.append([str(tmp_path / f"{name}.valid"), job["mode"], job["count"], job["stride"], job["filter"]])
    checked = valid + [[j["in"], j["mode"], j["count"], j["stride"], j["filter"]] for j in node_jobs]
    (tmp_path / "checked.json").write_text(json.dumps(checked))
    env = {**os.environ, "NUMBA_BOUNDSCHECK": "1", "SKELANIM_CACHE_DIR": str(tmp_path / "numba_boundscheck")}
    r = subprocess.run([sys.executable, "-c", BOUNDSCHECKED, str(tmp_path / "checked.json")], env=env,
                       capture_output=True, text=True, timeout=300)
    assert r.returncode == 0, f"bounds-checked decoding failed (exit {r.returncode}):\n{r.stderr[-3000:]}"
    assert r.stdout.split() == [str(len(checked)), str(len(valid))], r.stdout

    warm = {}                                # every kernel and filter runs once before the timing
    for name, (job, _, enc, _) in encoded.items():
        warm.setdefault((job["mode"], job["filter"]), (job, enc))
    for job, enc in warm.values():
        _decode(job, enc)
    worst, accepted, rejected = 0.0, 0, 0
    t_all = time.perf_counter()
    for k, (name, job, data) in enumerate(jobs):
        t = time.perf_counter()
        try:
            mine = _decode(job, data)
        except MeshoptError as e:
            assert str(e), name
            mine = None
        worst = max(worst, time.perf_counter() - t)
        js = tmp_path / f"c{k}.dec"
        if mine is None:
            rejected += 1
            continue
        accepted += 1
        assert len(mine) == job["count"] * job["stride"], name
        assert js.exists(), (f"{name} variant {k}: decoded although meshoptimizer rejects it "
                             f"({(tmp_path / f'c{k}.err').read_text()})")
        _check_same(f"{name} variant {k}", job, mine, js.read_bytes())
    assert worst < 1.0, f"one corrupt stream took {worst:.2f} s to decode"
    assert time.perf_counter() - t_all < 10
    print(f"{accepted} corrupt streams decoded (as meshoptimizer decodes them), {rejected} rejected")
    assert accepted > 20 and rejected > 500, (accepted, rejected)


def test_large_buffer_decodes_fast(encoded, tmp_path):
    """50,000 elements of 48 bytes: well under a second once compiled (a few ms here)."""
    rng = np.random.default_rng(SEED + 2)
    n = 50000
    raw = np.concatenate([np.cumsum(rng.integers(-20, 21, (n, 4)), 0).astype(np.uint16).view(np.uint8),
                          rng.integers(0, 256, (n, 8), dtype=np.uint8),
                          np.cumsum(rng.normal(0, 0.01, (n, 8)), 0).astype(np.float32).view(np.uint8)], 1)
    assert raw.shape == (n, 48)
    jobs = []
    for version in (0, 1):
        (tmp_path / f"big{version}.in").write_bytes(raw.tobytes())
        jobs.append({"op": "encode", "in": str(tmp_path / f"big{version}.in"), "out": str(tmp_path / f"big{version}"),
                     "mode": "ATTRIBUTES", "count": n, "stride": 48, "version": version, "level": 2, "filter": "NONE"})
    _run_node(tmp_path, jobs)
    for version in (0, 1):
        enc = (tmp_path / f"big{version}.enc").read_bytes()
        decode_buffer_view(enc, n, 48, "ATTRIBUTES")
        best = float("inf")
        for _ in range(3):
            t = time.perf_counter()
            out = decode_buffer_view(enc, n, 48, "ATTRIBUTES")
            best = min(best, time.perf_counter() - t)
        assert out == raw.tobytes()
        assert best < 0.25, f"version {version}: {best:.3f} s for 50,000 x 48 bytes"
