"""skelanim.data.load_dir: grouping by skeleton, resampling, padded arrays, units, streaming,
memory maps and compressed packages. Reference: the BVH files' own numbers (closed-form FK of a
two-bone arm) and skelanim's FK of the unresampled clips at the times both grids share."""
import numpy as np
import pytest

import skelanim
from skelanim import Pose, pose_to_world
from skelanim.cli import main
from skelanim.data import load_dir, rotations_to_6d
from skelanim.errors import DataError
from skelanim.math import quat_to_mat3
from test_research_fixes import _bvh_text


def _tip_ref(rows, ang_deg):
    """World position of the arm's End Site at (fractional) BVH rows: root (0.5 row, 1, 2), arm 3 up,
    tip 4 along the arm rotated about Z (angle lerped between the neighbouring rows)."""
    a = np.radians(np.interp(rows, np.arange(len(ang_deg)), ang_deg))
    return np.stack([0.5 * rows - 4 * np.sin(a), 1 + 3 + 4 * np.cos(a), np.full_like(a, 2.0)], -1)


@pytest.fixture
def motion_dir(tmp_path):
    d = tmp_path / "mocap"
    (d / "sub").mkdir(parents=True)
    rng = np.random.default_rng(0)
    angs = {}
    for name, n in (("a.bvh", 121), ("b.bvh", 61), ("sub/c.bvh", 97)):
        angs[name] = 60 * np.sin(np.arange(n) / rng.uniform(4, 9))
        (d / name).write_text(_bvh_text(angs[name]))
    (d / "other.bvh").write_text(_bvh_text(angs["a.bvh"]).replace("Arm", "Leg"))
    return d, angs


def test_groups_by_skeleton_and_topology(motion_dir):
    d, _ = motion_dir
    ds = load_dir(d, "**/*.bvh")
    assert len(ds.files) == 4 and len(ds) == 2
    g = ds.largest()
    assert len(g) == 3 and g.skeleton.names == ("Hips", "Arm")
    assert [n.split(":")[0] for n in g.names] == ["a.bvh", "b.bvh", "c.bvh"]
    assert len(load_dir(d, "**/*.bvh", group_by="topology")) == 1
    with pytest.raises(DataError, match="skeleton differs"):
        load_dir(d, "**/*.bvh", group_by=None)
    assert len(load_dir(d, "*.bvh")[0]) + len(load_dir(d, "*.bvh")[1]) == 3        # no recursion


@pytest.mark.parametrize("fps", [30.0, 50.0, 47.0])
def test_resampled_padded_arrays_keep_the_files_poses(motion_dir, fps):
    d, angs = motion_dir
    g = load_dir(d, "**/*.bvh", fps=fps, end_sites=True).largest()
    a = g.arrays()
    C, F, J = a["rotations"].shape[:3]
    assert (C, J) == (3, 3)
    n = [len(angs[k]) for k in ("a.bvh", "b.bvh", "sub/c.bvh")]
    lens = np.array([int(np.floor((m - 1) / 120 * fps + 1e-6)) + 1 for m in n])
    assert (a["lengths"] == lens).all() and F == lens.max()
    assert (a["mask"].sum(1) == lens).all() and (a["fps"] == fps).all()
    for k, key in enumerate(("a.bvh", "b.bvh", "sub/c.bvh")):
        L = lens[k]
        rows = np.arange(L) * 120.0 / fps
        np.testing.assert_allclose(a["positions"][k, :L, 2], _tip_ref(rows, angs[key]), atol=2e-4)
        np.testing.assert_allclose(a["root"][k, :L], np.stack([0.5 * rows, np.ones(L), 2 * np.ones(L)], -1), atol=2e-4)
        # padding: identity rotations, zero positions
        assert (a["rotations"][k, L:] == [0, 0, 0, 1]).all() and (a["positions"][k, L:] == 0).all()
    # at the times both grids share, the resampled frames are the file's own frames (exactly)
    raw = load_dir(d, "**/*.bvh", end_sites=True).largest()
    step = {30.0: 1, 50.0: 5, 47.0: 47}[fps]
    r0 = raw.clip(0)
    w_raw = pose_to_world(raw.skeleton, Pose(r0.translations, r0.rotations, r0.scales))
    ks = np.arange(0, lens[0], step)
    np.testing.assert_allclose(a["positions"][0, ks], w_raw[np.round(ks * 120 / fps).astype(int), :, :3, 3], atol=1e-5)


def test_units_and_6d(motion_dir):
    d, _ = motion_dir
    cm = load_dir(d, "a.bvh").largest().arrays()
    m = load_dir(d, "a.bvh", units="m", unit_cm=5.644).largest().arrays(rotation="6d")
    np.testing.assert_allclose(m["positions"], cm["positions"] * 0.05644, rtol=1e-5, atol=1e-6)
    mat = quat_to_mat3(cm["rotations"].astype(np.float64))
    np.testing.assert_allclose(m["rotations"], np.concatenate([mat[..., :, 0], mat[..., :, 1]], -1), atol=1e-6)
    assert m["rotations"].shape[-1] == 6
    np.testing.assert_allclose(rotations_to_6d([0, 0, 0, 1.0]), [1, 0, 0, 0, 1, 0])
    with pytest.raises(DataError, match="units"):
        load_dir(d, units="furlong")


def test_streaming_batches_and_memmap_equal_the_arrays(motion_dir, tmp_path):
    d, _ = motion_dir
    g = load_dir(d, "**/*.bvh", fps=40).largest()
    full = g.arrays()
    s = load_dir(d, "**/*.bvh", fps=40, cache=False).largest()
    assert not s.dataset._lru or len(s.dataset._lru) <= 4
    seen = []
    for idx, b in s.batches(2):
        F = b["lengths"].max()
        np.testing.assert_array_equal(b["positions"], full["positions"][idx, :F])
        seen += list(idx)
    assert seen == [0, 1, 2]
    mm = s.to_memmap(tmp_path / "cache")
    for k in ("rotations", "positions", "mask", "lengths", "root"):
        assert isinstance(mm[k], np.memmap)
        np.testing.assert_array_equal(np.asarray(mm[k]), full[k])


def test_compressed_packages_decode_on_access(motion_dir, tmp_path):
    d, _ = motion_dir
    pk = tmp_path / "pk"
    pk.mkdir()
    for name in ("a", "b"):
        assert main(["convert", str(d / f"{name}.bvh"), "--max-error", "0.05", "-o", str(pk / f"{name}.spu")]) == 0
    g = load_dir(pk, "*.spu").largest()
    assert len(g) == 2
    c = g.clip(0)
    assert type(c).__name__ == "CompressedClip"
    a = g.arrays()
    T, R, S = c.sample(c.frame_times(), loop=False)
    w = pose_to_world(g.skeleton, Pose(T, R, S))
    np.testing.assert_allclose(a["positions"][0, :c.num_frames], w[:, :, :3, 3], atol=1e-6)
    # the packages are in metres (convert's default; the BVH's 1 cm per unit assumed): the file's own
    # positions, in cm, against the package's times 100
    assert skelanim.load(pk / "a.spu").meta["unit_cm"] == 100.0
    ref = load_dir(d, "a.bvh").largest().arrays()
    assert np.abs(a["positions"][0, :c.num_frames] * 100.0 - ref["positions"][0]).max() < 0.05   # within the budget (cm)


def test_bench_has_dataset_fk_rows():
    from skelanim.bench import dataset_fk_rows
    rows = dataset_fk_rows(quick=True)
    backends = {r["backend"] for r in rows}
    assert {"numba", "numpy"} <= backends and all(r["stage"] == "dataset_fk" and r["frames_per_s"] > 0 for r in rows)
    try:
        import torch  # noqa: F401
        assert "torch-cpu" in backends and "torch-cpu+grad" in backends
    except ImportError:
        pass
