"""Hostile input found by an independent attack on this stop's new and changed APIs (2026-12-17):
each case gave a bare Python exception, silent garbage or gigabytes; each is now a clear
SkelanimError (exit 2 in the CLI)."""
import numpy as np
import pytest

import skelanim
from conftest import asset
from skelanim.cli import main
from skelanim.errors import DataError, UsageError


@pytest.mark.parametrize("value", ["1e-300", "1e300", "nan", "0"])
def test_a_unit_scale_that_collapses_or_overflows_the_skeleton_is_refused(tmp_path, capsys, value):
    """``--unit-cm 1e-300`` wrote a skeleton of zeros (exit 0); 1e300 failed as 'rest_translations
    contains NaN or inf', naming no option. Units from a micrometre to 10,000 km are taken."""
    out = tmp_path / "e.glb"
    assert main(["export", str(asset("bvh/cmu_12_01_walk.bvh")), "-o", str(out), "--unit-cm", value]) == 2
    assert "--unit-cm" in capsys.readouterr().err and not out.exists()


def test_unit_scales_are_checked_in_the_python_api_too():
    from skelanim.compress import CompressionSettings
    from skelanim.data import load_dir
    from skelanim.errors import CompressionError
    from skelanim.units import normalize_asset
    a = skelanim.load(asset("bvh/cmu_12_01_walk.bvh"))
    with pytest.raises(UsageError, match="unit_cm must be from"):
        normalize_asset(a, "m", "y", unit_cm=1e-320)
    with pytest.raises(CompressionError, match="unit_cm must be from"):
        CompressionSettings(unit_cm=1e-300)
    with pytest.raises(UsageError, match="load_dir: unit_cm must be"):
        load_dir(asset("bvh"), "cmu_12*.bvh", units="m", unit_cm="x")
    assert normalize_asset(a, "m", "y", unit_cm=5.644).meta["unit_cm"] == 100.0


def test_padded_arrays_are_sized_before_they_are_made():
    """``arrays(max_frames=1_000_000)`` of one 131-frame clip took 3.6 GB and 10 s; 10**12 a bare
    MemoryError; an index past the group an IndexError; 0.7 frames became 0."""
    from skelanim.data import load_dir
    g = load_dir(asset("bvh"), "cmu_12*.bvh").groups[0]
    with pytest.raises(UsageError, match="would need about"):
        g.arrays(max_frames=10 ** 12)
    for bad in (0, 0.7, -3, True):
        with pytest.raises(DataError, match="max_frames must be a whole number"):
            g.arrays(max_frames=bad)
    with pytest.raises(DataError, match="clip index 99 is out of range"):
        g.arrays(indices=[99])
    assert g.arrays(max_frames=10)["rotations"].shape[1] == 10


@pytest.mark.parametrize("bad", [np.zeros((2, 2)), "abc", 1j, {}, None, np.array([1, "x"], object)])
def test_a_compressed_clip_names_bad_sample_times(builtin, bad):
    """A compressed clip's ``sample`` gave a Numba TypingError for 2-D times, bare ValueError /
    TypeError for strings, complex numbers and dicts, and 'NaN or inf' for None: the dense clip's
    checks now."""
    from skelanim.compress import CompressionSettings, compress_clip
    cc, _ = compress_clip(builtin.skeleton, builtin.clip("walk"), CompressionSettings(unit_cm=100.0, refine=0))
    with pytest.raises(DataError, match="sample times must be"):
        cc.sample(bad)



def test_features_name_bad_arguments(builtin):
    """Bare KeyError / ValueError / IndexError / AttributeError from the features module: an up
    axis 'w' (and 'Y' refused though Crowd takes it), a root past the joints, a joint name given as
    one string (read letter by letter), no joints, indices past the joints, no skeleton, fps and
    times both given."""
    from skelanim.features import facing_yaw, foot_contacts, root_relative, velocities, world_positions
    sk, c = builtin.skeleton, builtin.clip("walk")
    P = world_positions(sk, c)
    with pytest.raises(DataError, match="up must be one of"):
        foot_contacts(P, 30.0, skeleton=sk, up="w")
    assert foot_contacts(P, 30.0, skeleton=sk, up="Y").shape == foot_contacts(P, 30.0, skeleton=sk).shape
    with pytest.raises(DataError, match="root must be a joint index"):
        root_relative(P, root=99)
    assert foot_contacts(P, 30.0, joints="foot_l", skeleton=sk).shape == (len(P), 1)
    with pytest.raises(DataError, match="joints is empty"):
        foot_contacts(P, 30.0, joints=[], skeleton=sk)
    with pytest.raises(DataError, match="are not all in"):
        foot_contacts(P, 30.0, joints=[999], skeleton=sk)
    assert foot_contacts(P[:0], 30.0, skeleton=sk).shape == (0, 2)
    with pytest.raises(DataError, match="expected a Skeleton"):
        world_positions(None, c)
    with pytest.raises(DataError, match="not both"):
        velocities(P, 30.0, times=c.frame_times())
    with pytest.raises(DataError, match="up must be one of"):
        facing_yaw(P, sk, up="w")


def test_quat_to_euler_clip_sample_and_set_threads_name_bad_arguments(builtin):
    from skelanim.math import quat_to_euler
    from skelanim.threads import get_threads, set_threads
    for order in (None, 5, "XXY"):
        with pytest.raises(UsageError, match="not a permutation of XYZ"):
            quat_to_euler(np.array([0, 0, 0, 1.0]), order)
    for q in (np.zeros(3), np.zeros((2, 5)), 1.0):
        with pytest.raises(UsageError, match=r"must be \(\.\.\., 4\)"):
            quat_to_euler(q, "XYZ")
    c = builtin.clip("walk")
    with pytest.raises(DataError, match="loop must be True"):
        c.sample([0.1], loop="no")               # taken by truthiness before
    before = get_threads()
    try:
        assert set_threads(np.int64(1)) == 1     # refused before
    finally:
        set_threads(before)


def test_contradictory_length_and_order_options_are_said(tmp_path, capsys):
    """``bake --times`` with ``--duration`` ran (``--times`` with ``--fps`` was refused); ``export
    --order`` for a .glb was taken silently (a .glb stores quaternions)."""
    out = tmp_path / "b.npz"
    assert main(["bake", "--times", "0,0.1", "--duration", "1", "-o", str(out)]) == 2
    assert "give --duration or --times, not both" in capsys.readouterr().err and not out.exists()
    glb = tmp_path / "e.glb"
    assert main(["export", str(asset("bvh/cmu_12_01_walk.bvh")), "-o", str(glb), "--order", "XYZ"]) == 0
    assert "--order XYZ applies to a .bvh output" in capsys.readouterr().err and glb.exists()
    bvh = tmp_path / "e.bvh"
    assert main(["export", str(asset("bvh/cmu_12_01_walk.bvh")), "-o", str(bvh)]) == 0
    assert "CHANNELS 6 Xposition Yposition Zposition Zrotation Xrotation Yrotation" in bvh.read_text()
    assert "applies to a .bvh" not in capsys.readouterr().err
