import numpy as np
import pytest

from conftest import asset
from skelanim.cli import main
from skelanim.compress import CompressionSettings, compress_clip, measure_error
from skelanim.compress.clip import pack_bits, unpack_bits
from skelanim.compress.codec import xiao_keys
from skelanim.errors import CompressionError
from skelanim.io import load
from skelanim.package.assets import load_package


def test_bit_packing_roundtrip():
    rng = np.random.default_rng(0)
    for bits in (2, 7, 13, 16):
        q = rng.integers(0, 1 << bits, 1001)
        assert np.array_equal(unpack_bits(pack_bits(q, bits), bits, len(q)), q)


def test_threshold_zero_keeps_every_frame_and_larger_drops(builtin):
    c = builtin.clip("walk")
    assert len(xiao_keys(builtin.skeleton, c, 0.0)) == c.num_frames
    k = xiao_keys(builtin.skeleton, c, 3.0)
    assert k[0] == 0 and k[-1] == c.num_frames - 1 and len(k) < c.num_frames


def test_compressed_clip_error_and_ratio(builtin):
    c = builtin.clip("run")
    cc, rep = compress_clip(builtin.skeleton, c, CompressionSettings(unit_cm=100.0))
    assert rep["max_cm"] < 0.05 and rep["ratio"] > 1.5
    # the metric is real: a bad clip has a large error
    cc2, rep2 = compress_clip(builtin.skeleton, c, CompressionSettings(threshold_deg=20, bits=6, unit_cm=100.0))
    assert rep2["max_cm"] > rep["max_cm"] and rep2["bytes"] < rep["bytes"]


def test_drop_w_vs_smallest_three(builtin):
    c = builtin.clip("punch")
    e = {p: compress_clip(builtin.skeleton, c, CompressionSettings(bits=12, unit_cm=100, quat_packing=p))[1]["max_cm"]
         for p in ("drop_w", "smallest_three")}
    assert e["smallest_three"] <= e["drop_w"] * 1.01


def test_max_error_budget_is_met():
    a = load(asset("bvh/cmu_12_01_walk.bvh"))
    cc, rep = compress_clip(a.skeleton, a.clips[0], CompressionSettings(max_error_cm=0.05, unit_cm=5.644))
    assert rep["max_cm"] <= 0.05
    err = measure_error(a.skeleton, a.clips[0], cc, unit_cm=5.644)
    assert err["max_cm"] == pytest.approx(rep["max_cm"])


def test_compress_cli_package_is_usable(tmp_path):
    out = tmp_path / "z.spu"
    assert main(["compress", "-t", "1", "-o", str(out), "--plot", str(tmp_path / "p.png")]) == 0
    a = load_package(out)
    assert type(a.clips[0]).__name__ == "CompressedClip"
    assert main(["bake", str(out), "--clip", "walk", "-o", str(tmp_path / "b.npz")]) == 0
    assert (tmp_path / "p.png").stat().st_size > 0
    assert main(["compress", "-t", "nan", "-o", str(tmp_path / "x.spu")]) == 2
    assert main(["compress", "--max-error", "-1", "-o", str(tmp_path / "x.spu")]) == 2


def test_damaged_compressed_track(tmp_path):
    out = tmp_path / "z.spu"
    assert main(["compress", "-t", "1", "-o", str(out)]) == 0
    from skelanim.package import Package, write_package
    with Package.open(out) as pkg:
        chunks = [(e.type, e.name, bytes(pkg.extract(e.type, e.name))) for e in pkg.entries]
    bad = []
    for t, n, p in chunks:
        if t == "CLPZ":
            p = p[: len(p) // 2]   # a re-checksummed but damaged track
        bad.append((t, n, p))
    write_package(tmp_path / "bad.spu", bad)
    assert main(["info", str(tmp_path / "bad.spu")]) == 2
