"""``skelanim info`` of a package reads compressed clips from their CLPZ headers: nothing decoded,
no Numba imported (structural; the timing is the ``startup_info`` kind of bench row). Every field it
prints is checked against the clip the format's own reader decodes."""
import json
import os
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from skelanim.asset import Asset
from skelanim.clip import Clip
from skelanim.compress import CompressionSettings, compress_clip
from skelanim.compress.clip import CompressedClip
from skelanim.info import clip_info
from skelanim.package.assets import save_package
from skelanim.package.clip_summary import summarize_compressed

SRC = Path(__file__).resolve().parents[1] / "src"
HEAVY = ("numba", "llvmlite", "scipy", "moderngl", "glfw", "tqdm", "ufbx", "PIL", "imageio", "torch")


def _clips(builtin):
    """Uniform keys at an f32 and an f64 rate, explicit key times with a step, morph weights: the
    header variants a CLPZ payload has."""
    walk = builtin.clip("walk")
    F = 9
    T, R, S = walk.translations[:F], walk.rotations[:F], walk.scales[:F]
    times = np.array([0, 0.1, 0.2, 0.2, 0.35, 0.5, 0.61, 0.8, 1.0])      # a step at 0.2
    w = np.linspace(0, 1, F * 2, dtype=np.float32).reshape(F, 2)
    return [Clip("uniform", 30.0, T, R, S), Clip("odd_rate", 29.97, T, R, S),
            Clip("explicit", 30.0, T, R, S, times=times), Clip("morphs", 24.0, T, R, S, times=times, morph_weights=w)]


@pytest.fixture(scope="module")
def compressed(builtin):
    sk = builtin.skeleton
    out = []
    for c, packing, t in zip(_clips(builtin), ("drop_w", "smallest_three", "segment_largest", "auto"),
                             (0.0, 0.5, 0.0, 0.2)):
        cc, _ = compress_clip(sk, c, CompressionSettings(quat_packing=packing, threshold_deg=t, refine=0))
        out.append(cc)
    return out


def test_header_summary_equals_the_decoded_clip(compressed):
    seen = set()
    for cc in compressed:
        kind, name, payload = cc.to_chunk()
        decoded = CompressedClip.from_payload(name, payload)           # the format's own reader
        decoded.decode_keys()
        s = summarize_compressed(name, payload)
        assert s is not None and s.name == name and s.num_joints == decoded.num_joints
        assert s.info == clip_info(decoded), name
        seen.add((s.info["key_times"], s.info["morph_weights"] > 0, s.info["compressed"]["packing"]))
    assert {k[0] for k in seen} == {"uniform", "explicit"} and any(k[1] for k in seen)
    assert len({k[2] for k in seen}) >= 2


def test_an_unknown_header_falls_back_to_the_full_reader(compressed):
    kind, name, payload = compressed[0].to_chunk()
    assert summarize_compressed(name, b"\0\0\0\0" + payload[4:]) is None        # not a version-2 header
    assert summarize_compressed(name, payload[:12]) is None                   # truncated
    bad = bytearray(payload)
    bad[5] |= 0x80                                                            # a flag of a newer writer
    assert summarize_compressed(name, bytes(bad)) is None


def test_info_of_a_compressed_package_imports_no_numba_and_prints_what_the_decoder_says(tmp_path, builtin, compressed):
    spu = tmp_path / "c.spu"
    save_package(Asset(builtin.skeleton, list(compressed), builtin.meshes, builtin.skins, "test"), spu)
    code = ("import sys, io, contextlib, json\n"
            "from skelanim.cli import main\n"
            "with contextlib.redirect_stdout(io.StringIO()) as f:\n"
            "    rc = main(['info', sys.argv[1], '--json'])\n"
            "assert rc == 0, rc\n"
            f"print(json.dumps([[m for m in {HEAVY!r} if m in sys.modules], json.loads(f.getvalue())]))")
    env = dict(os.environ, PYTHONPATH=str(SRC))
    r = subprocess.run([sys.executable, "-c", code, str(spu)], capture_output=True, text=True, env=env)
    assert r.returncode == 0, r.stderr[-2000:]
    heavy, info = json.loads(r.stdout)
    assert heavy == []
    assert info["clips"] == [clip_info(c) for c in compressed]
    assert info["joints"] == builtin.skeleton.num_joints and info["package"]["chunks"] >= 6


def test_info_and_the_decoder_refuse_the_same_damaged_tables(compressed):
    """One checker (compress.layout) serves the decoder and info: each damage below is refused by
    CompressedClip with its words, and info's summary falls back (None) on it too."""
    from skelanim.compress.layout import pack_header, pack_sections, unpack_header, unpack_sections
    from skelanim.errors import SkelanimError
    cc = compressed[2]                                          # explicit key times, segment_largest
    kind, name, payload = cc.to_chunk()
    fps, nf, nj, meta, sizes, blob = unpack_header(name, payload)
    base = dict(unpack_sections(blob, sizes))
    keys = np.arange(nf, dtype=base["keys"].dtype) if len(base["keys"]) == 0 else base["keys"]

    def with_(**changes):
        d = dict(base, **changes)
        blob2, sizes2 = pack_sections(d)
        return pack_header(fps, nf, nj, meta, sizes2) + bytes(blob2)

    swapped = keys.copy()
    swapped[[1, 2]] = swapped[[2, 1]]
    tkey = "frame_times_f4" if base.get("frame_times_f4") is not None else "frame_times_f8"
    t = np.asarray(base[tkey]).copy()
    t[3] = t[2] - 0.05                                          # time runs backwards
    mask = base["t_const_mask"].copy()
    mask[0] = 3
    cases = {"kept keys": dict(keys=swapped), "key times": {tkey: t},
             "t track mask": dict(t_const_mask=mask), "r stream is truncated": dict(r_stream=base["r_stream"][:1])}
    for words, change in cases.items():
        bad = with_(**change)
        with pytest.raises(SkelanimError, match=words):
            CompressedClip.from_payload(name, bad).validate()
        assert summarize_compressed(name, bad) is None, words
    assert summarize_compressed(name, with_()) is not None                   # the untouched tables pass
