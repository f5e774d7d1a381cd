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
- without node: streams built by hand from the spec's text (its 4-bit sentinel example, a literal
  v0 encoder written here, triangle and sequence codes, each filter's formula on chosen values) and
  the parameter rules (strides, counts, modes, filters, headers).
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


# ------------------------------------------------------------------------------ without node
def _zigzag8(d):
    d &= 0xff
    return ((d << 1) ^ (0xff if d & 0x80 else 0)) & 0xff


def _encode_v0(raw: bytes, count: int, stride: int, rng=None) -> bytes:
    """A small version 0 vertex encoder written from the spec: each group of 16 deltas stored with
    the smallest of its encodings (zero, 2-bit, 4-bit sentinel, verbatim), or, with ``rng``, a
    random one that fits."""
    a = np.frombuffer(raw, np.uint8).reshape(count, stride).astype(np.int64)
    out = bytearray([0xa0])
    max_block = min((8192 // stride) & ~15, 256)
    last = np.zeros(stride, np.int64)          # baseline element: zeros
    for base in range(0, count, max_block):
        blk = a[base:base + max_block]
        groups = (len(blk) + 15) // 16
        for k in range(stride):
            col = np.concatenate([[last[k]], blk[:, k]])
            deltas = [_zigzag8(int(d)) for d in np.diff(col)] + [0] * (groups * 16 - len(blk))
            header = bytearray((groups + 3) // 4)
            body = bytearray()
            for g in range(groups):
                d = deltas[16 * g:16 * g + 16]
                options = [m for m, bits in ((0, 0), (1, 2), (2, 4), (3, 8)) if bits or not any(d)]
                m = int(rng.choice(options)) if rng is not None else (0 if not any(d) else min(
                    options, key=lambda m: {1: 4 + sum(x >= 3 for x in d), 2: 8 + sum(x >= 15 for x in d), 3: 16}.get(m, 0)))
                header[g // 4] |= m << (2 * (g % 4))
                if m == 3:
                    body += bytes(d)
                elif m in (1, 2):
                    bits = 2 if m == 1 else 4
                    sentinel = (1 << bits) - 1
                    per = 8 // bits
                    for i in range(0, 16, per):
                        byte = 0
                        for x in d[i:i + per]:
                            byte = (byte << bits) | min(x, sentinel)
                        body.append(byte)
                    body += bytes(x for x in d if x >= sentinel)
            out += header + body
        last = blk[-1].copy()
    tail = bytes(stride)
    out += bytes(max(0, 32 - len(tail))) + tail
    return bytes(out)


@pytest.mark.parametrize("stride", [4, 8, 12, 36, 256])
def test_spec_encoder_round_trip(stride):
    rng = np.random.default_rng(stride)
    # blocks hold min(8192 // stride rounded down to 16, 256) elements: 256, 224 (stride 36), 32 (256)
    for count in ((0, 1, 15, 16, 17, 255, 256, 257, 700) if stride <= 36 else (0, 1, 17, 32, 33, 70)):
        for kind in range(3):
            if kind == 0:
                raw = rng.integers(0, 256, count * stride, dtype=np.uint8).tobytes()
            elif kind == 1:
                raw = np.cumsum(rng.integers(-1, 2, (count, stride)), 0).astype(np.uint8).tobytes()
            else:
                raw = np.cumsum(rng.integers(-9, 10, (count, stride)), 0).astype(np.uint8).tobytes()
            for r in (None, rng):
                enc = _encode_v0(raw, count, stride, r)
                assert decode_buffer_view(enc, count, stride, "ATTRIBUTES") == raw, (count, kind)


def test_spec_sentinel_example():
    """Appendix A's example: 4-bit deltas 0x17 0x5f 0xf0 0xbc 0x77 0xa9 0x21 0x00 and the explicit
    0x34 0xb5 for elements 3 and 4 decode to -1 -4 -3 26 -91 0 -6 6 -4 -4 5 -5 1 -1 0 0."""
    group = bytes([0x17, 0x5f, 0xf0, 0xbc, 0x77, 0xa9, 0x21, 0x00, 0x34, 0xb5])
    stream = bytes([0xa0, 0b10]) + group + bytes([0, 0, 0]) + bytes(28) + bytes([100, 1, 2, 3])
    out = np.frombuffer(decode_buffer_view(stream, 16, 4, "ATTRIBUTES"), np.uint8).reshape(16, 4)
    deltas = [-1, -4, -3, 26, -91, 0, -6, 6, -4, -4, 5, -5, 1, -1, 0, 0]
    assert out[:, 0].tolist() == [(100 + s) % 256 for s in np.cumsum(deltas)]
    assert (out[:, 1:] == [1, 2, 3]).all()
    with pytest.raises(MeshoptError, match="unused"):          # a byte left before the tail
        decode_buffer_view(stream[:15] + b"\0" + stream[15:], 16, 4, "ATTRIBUTES")
    with pytest.raises(MeshoptError, match="truncated"):       # the sentinel bytes cut off
        decode_buffer_view(stream[:2] + group[:8] + bytes([0, 0, 0]) + stream[-32:], 16, 4, "ATTRIBUTES")


def test_spec_empty_streams():
    assert decode_buffer_view(bytes([0xa0]) + bytes(32), 0, 4, "ATTRIBUTES") == b""
    assert decode_buffer_view(bytes([0xa0]) + bytes(256), 0, 256, "ATTRIBUTES") == b""
    assert decode_buffer_view(bytes([0xa1]) + bytes(24), 0, 16, "ATTRIBUTES") == b""   # 16 + 4 padded to 24
    assert decode_buffer_view(bytes([0xe1]) + bytes(16), 0, 2, "TRIANGLES") == b""
    assert decode_buffer_view(bytes([0xd1]) + bytes(4), 0, 4, "INDICES") == b""
    with pytest.raises(MeshoptError, match="truncated"):
        decode_buffer_view(bytes([0xa0]) + bytes(31), 0, 4, "ATTRIBUTES")
    with pytest.raises(MeshoptError, match="unused"):
        decode_buffer_view(bytes([0xa0]) + bytes(33), 0, 4, "ATTRIBUTES")


def test_spec_version1_control_and_channel_modes():
    """Version 1: control mode 3 (literal bytes) for byte 0, 2 (all zero) for bytes 1-3; channel
    mode 0 (byte deltas)."""
    lits = bytes(_zigzag8(d) for d in (5, 1, 1, -2))          # 5, 6, 7, 5
    stream = bytes([0xa1, 0b10101011]) + lits + bytes(24 - 5) + bytes([0, 9, 9, 9]) + bytes([0x00])
    out = np.frombuffer(decode_buffer_view(stream, 4, 4, "ATTRIBUTES"), np.uint8).reshape(4, 4)
    assert out.tolist() == [[5, 9, 9, 9], [6, 9, 9, 9], [7, 9, 9, 9], [5, 9, 9, 9]]
    # channel mode 1: 16-bit deltas over bytes (0, 1): +300 each step from 0xfff0 wraps
    z = 300 << 1                                             # zigzag16(+300)
    lo, hi = z & 0xff, z >> 8
    stream = (bytes([0xa1, 0b10101111]) + bytes([lo, lo]) + bytes([hi, hi]) + bytes(24 - 5)
              + bytes([0xf0, 0xff, 0, 0]) + bytes([0x01]))
    out = np.frombuffer(decode_buffer_view(stream, 2, 4, "ATTRIBUTES"), "<u2").reshape(2, 2)
    assert out.tolist() == [[(0xfff0 + 300) & 0xffff, 0], [(0xfff0 + 600) & 0xffff, 0]]
    for bad in (0x03, 0x11, 0x05):                             # mode 3, mode 1 with a rotation, mode 5
        with pytest.raises(MeshoptError, match="channel 0"):
            decode_buffer_view(stream[:-1] + bytes([bad]), 2, 4, "ATTRIBUTES")


def test_spec_triangle_codes():
    table = bytes(16)
    # 0xf0: three new vertices (codeaux[0] = 0x00); 0x00: edge 0 (a, c) and the next vertex
    stream = bytes([0xe1, 0xf0, 0x00]) + table
    assert np.frombuffer(decode_buffer_view(stream, 6, 4, "TRIANGLES"), "<u4").tolist() == [0, 1, 2, 0, 2, 3]
    assert np.frombuffer(decode_buffer_view(stream, 6, 2, "TRIANGLES"), "<u2").tolist() == [0, 1, 2, 0, 2, 3]
    # 0xff: explicit: data byte 0xff -> a, b, c all as zigzag deltas from last: +7, -2, +70000
    def leb(v):
        out = bytearray()
        while True:
            out.append((v & 127) | (128 if v > 127 else 0))
            v >>= 7
            if not out[-1] & 128:
                return bytes(out)
    zz = lambda d: (d << 1) if d >= 0 else ((-d << 1) - 1)
    stream = bytes([0xe1, 0xff, 0xff]) + leb(zz(7)) + leb(zz(-2)) + leb(zz(70000)) + table
    assert np.frombuffer(decode_buffer_view(stream, 3, 4, "TRIANGLES"), "<u4").tolist() == [7, 5, 70005]
    assert np.frombuffer(decode_buffer_view(stream, 3, 2, "TRIANGLES"), "<u2").tolist() == [7, 5, 70005 & 0xffff]
    with pytest.raises(MeshoptError, match="edge FIFO"):       # an edge read before any was written
        decode_buffer_view(bytes([0xe1, 0x00]) + table, 3, 4, "TRIANGLES")
    with pytest.raises(MeshoptError, match="vertex FIFO"):     # 0x05: vertex 5 of the 3 written
        decode_buffer_view(bytes([0xe1, 0xf0, 0x05]) + table, 6, 4, "TRIANGLES")
    assert np.frombuffer(decode_buffer_view(bytes([0xe1, 0xf0, 0x02]) + table, 6, 4, "TRIANGLES"),
                         "<u4").tolist() == [0, 1, 2, 0, 2, 0]      # 0x02: edge (0, 2), vertex 2 back = 0
    with pytest.raises(MeshoptError, match="vertex FIFO"):     # codeaux 0x10: vertex 0 of an empty FIFO
        decode_buffer_view(bytes([0xe1, 0xf0]) + bytes([0x10]) + bytes(15), 3, 4, "TRIANGLES")
    with pytest.raises(MeshoptError, match="code table"):
        decode_buffer_view(bytes([0xe1, 0xf0]) + bytes([0xf0]) + bytes(15), 3, 4, "TRIANGLES")
    with pytest.raises(MeshoptError, match="unused"):
        decode_buffer_view(bytes([0xe1, 0xf0, 0x05]) + table, 3, 4, "TRIANGLES")
    with pytest.raises(MeshoptError, match="truncated"):
        decode_buffer_view(bytes([0xe1, 0xff, 0xff]) + leb(zz(7)) + table, 3, 4, "TRIANGLES")


def test_spec_index_sequence():
    # baseline 0: +5 -> 5; baseline 1: +1000 -> 1000; baseline 0: -3 -> 2
    vals = [(10 << 1) | 0, (2000 << 1) | 1, (5 << 1) | 0]
    data = bytearray([0xd1])
    for v in vals:
        while v > 127:
            data.append((v & 127) | 128)
            v >>= 7
        data.append(v)
    data += bytes(4)
    assert np.frombuffer(decode_buffer_view(bytes(data), 3, 4, "INDICES"), "<u4").tolist() == [5, 1000, 2]
    with pytest.raises(MeshoptError, match="longer than 5"):
        decode_buffer_view(bytes([0xd1]) + bytes([0x80] * 5) + bytes([0]) + bytes(4), 1, 4, "INDICES")
    with pytest.raises(MeshoptError, match="unused"):
        decode_buffer_view(bytes([0xd1, 0x02, 0x02]) + bytes(4), 1, 4, "INDICES")


def _literal_stream(raw: bytes, count: int, stride: int) -> bytes:
    return _encode_v0(raw, count, stride)


def test_spec_filter_formulas():
    # exponential: 2^e * m, exactly
    vals = [(-2, 3), (5, -1), (0, 0), (-20, 8388607), (10, -8388608), (100, 1)]
    raw = np.array([((e & 0xff) << 24) | (m & 0xffffff) for e, m in vals], "<u4").tobytes()
    out = np.frombuffer(decode_buffer_view(_literal_stream(raw, 6, 4), 6, 4, "ATTRIBUTES", "EXPONENTIAL"), "<f4")
    assert out.tolist() == [np.float32(2.0 ** e * m) for e, m in vals]
    # octahedral: (0, 0, one) is +z, (one, 0, one) is +x, (0, 0, -one...) folds to -z; w passes through
    raw = np.array([[0, 0, 127, 5], [127, 0, 127, -7], [0, -127, 127, 0], [-64, 63, 127, 1]], np.int8).tobytes()
    out = np.frombuffer(decode_buffer_view(_literal_stream(raw, 4, 4), 4, 4, "ATTRIBUTES", "OCTAHEDRAL"), np.int8)
    assert out.reshape(4, 4)[:3].tolist() == [[0, 0, 127, 5], [127, 0, 0, -7], [0, -127, 0, 0]]
    x, y, z = out.reshape(4, 4)[3, :3] / 127.0
    assert abs(x * x + y * y + z * z - 1) < 0.03 and x < 0 < y and abs(z) < 0.02
    raw = np.array([[0, 0, 1023, 77], [-1023, 0, 1023, 0]], np.int16).tobytes()          # K = 11 bits
    out = np.frombuffer(decode_buffer_view(_literal_stream(raw, 2, 8), 2, 8, "ATTRIBUTES", "OCTAHEDRAL"), "<i2")
    assert out.reshape(2, 4).tolist() == [[0, 0, 32767, 77], [-32767, 0, 0, 0]]
    # quaternion: only the largest component (index qc, from the low bits of input[3]) is 1
    for qc in range(4):
        raw = np.array([[0, 0, 0, 0x7ffc | qc]], np.int16).tobytes()
        out = np.frombuffer(decode_buffer_view(_literal_stream(raw, 1, 8), 1, 8, "ATTRIBUTES", "QUATERNION"), "<i2")
        assert out.tolist() == [32767 if i == qc else 0 for i in range(4)]
    # input[0] = one / sqrt(2) scaled by sqrt(2) = one: x = w = 1/sqrt(2)
    raw = np.array([[4095, 0, 0, 4095 & ~3 | 2]], np.int16).tobytes()                   # K = 13
    out = np.frombuffer(decode_buffer_view(_literal_stream(raw, 1, 8), 1, 8, "ATTRIBUTES", "QUATERNION"), "<i2")
    assert np.abs(out - np.array([0, 0, 23170, 23170])).max() <= 1 and out[3] > 0
    # color: Y = 100, Co = Cg = 0 -> grey 100 at K = 8 (alpha 0x80 | 0x7f); K = 6 scales up
    raw = np.array([[100, 0, 0, 0xff], [31, 0, 0, 0x3f]], np.uint8).tobytes()
    out = np.frombuffer(decode_buffer_view(_literal_stream(raw, 2, 4), 2, 4, "ATTRIBUTES", "COLOR"), np.uint8)
    assert out.reshape(2, 4).tolist() == [[100, 100, 100, 255], [125, 125, 125, 255]]


@pytest.mark.parametrize("args, match", [
    ((0, "ATTRIBUTES"), "multiple of 4"), ((6, "ATTRIBUTES"), "multiple of 4"), ((260, "ATTRIBUTES"), "multiple of 4"),
    ((1, "TRIANGLES"), "2 or 4"), ((8, "INDICES"), "2 or 4"), ((3, "INDICES"), "2 or 4"),
    ((12, "ATTRIBUTES", "OCTAHEDRAL"), "4 or 8"), ((4, "ATTRIBUTES", "QUATERNION"), "byteStride 8"),
    ((16, "ATTRIBUTES", "COLOR"), "4 or 8"), ((4, "TRIANGLES", "OCTAHEDRAL"), "no filter"),
    ((4, "INDICES", "EXPONENTIAL"), "no filter"), ((4, "POINTS"), "mode"), ((4, "ATTRIBUTES", "ZIP"), "filter"),
    ((4, None), "mode"), ((4, "ATTRIBUTES", 3), "filter"),
])
def test_parameter_rules(args, match):
    count = 3
    with pytest.raises(MeshoptError, match=match):
        decode_buffer_view(bytes(64), count, *args)


def test_parameter_values_and_headers():
    v0 = bytes([0xa0]) + bytes(32)
    for bad in (-1, 1.5, "3", None, True):
        with pytest.raises(MeshoptError, match="count"):
            decode_buffer_view(v0, bad, 4, "ATTRIBUTES")
        with pytest.raises(MeshoptError, match="stride"):
            decode_buffer_view(v0, 0, bad, "ATTRIBUTES")
    with pytest.raises(MeshoptError, match="multiple of 3"):
        decode_buffer_view(bytes([0xe1]) + bytes(40), 4, 2, "TRIANGLES")
    with pytest.raises(MeshoptError, match="bytes-like"):
        decode_buffer_view(12345, 0, 4, "ATTRIBUTES")
    for mode, stride, heads in (("ATTRIBUTES", 4, (0xa2, 0xb0, 0x00, 0xe1)), ("TRIANGLES", 2, (0xe0, 0xe2, 0xa0)),
                                ("INDICES", 2, (0xd0, 0xd2, 0xe1))):
        for h in heads:
            with pytest.raises(MeshoptError, match="header|starts with"):
                decode_buffer_view(bytes([h]) + bytes(40), 0, stride, mode)
        with pytest.raises(MeshoptError, match="empty"):
            decode_buffer_view(b"", 0, stride, mode)
    # memoryview / numpy inputs, contiguous or not
    raw = bytes(range(64))
    enc = _encode_v0(raw, 16, 4)
    wide = np.zeros(2 * len(enc), np.uint8)
    wide[::2] = np.frombuffer(enc, np.uint8)
    assert decode_buffer_view(wide[::2], 16, 4, "ATTRIBUTES") == raw
    assert decode_buffer_view(memoryview(wide)[::2], 16, 4, "ATTRIBUTES") == raw
    assert decode_buffer_view(np.frombuffer(enc, np.uint8), np.int64(16), np.int32(4), "ATTRIBUTES") == raw


def test_huge_count_with_little_data_fails_before_allocating():
    """A stream far too short for its count is refused before the output is allocated."""
    for mode, head, stride in (("ATTRIBUTES", 0xa0, 256), ("ATTRIBUTES", 0xa1, 256), ("TRIANGLES", 0xe1, 4),
                               ("INDICES", 0xd1, 4)):
        t = time.perf_counter()
        with pytest.raises(MeshoptError, match="truncated"):
            decode_buffer_view(bytes([head]) + bytes(200), 3 * 10**9, stride, mode)
        assert time.perf_counter() - t < 0.5
