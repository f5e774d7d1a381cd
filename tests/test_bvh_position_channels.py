"""BVH position channels: the joint's position, or its offset from the OFFSET (Meredith & Maddock's
reading, which iClone's exports follow: the hips' height in the OFFSET, the motion in the channels).
Checked against the files' own numbers, parsed here: the root's position at frame 0, and where the
figure stands (its lowest joint near the floor, y = 0)."""
import warnings

import numpy as np
import pytest

from conftest import asset
from skelanim.offline.bvh import load_bvh
from skelanim.runtime import pose_to_world


def _root_numbers(path):
    """(root OFFSET, the first MOTION row's root position channels) read straight from the text."""
    words = path.read_text().split()
    i = words.index("OFFSET")
    off = np.array(words[i + 1:i + 4], float)
    ch = words.index("CHANNELS")
    names = words[ch + 2:ch + 2 + int(words[ch + 1])]
    m = words.index("Time:")                          # "Frame Time: x", then the first row
    row = np.array(words[m + 2:m + 2 + len(names)], float)
    pos = np.array([row[names.index(a + "position")] for a in "XYZ"])
    return off, pos


def _load(rel):
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        return load_bvh(asset(rel))


@pytest.mark.parametrize("rel, adds", [("bvh/cmu_05_03_dance_iclone.bvh", True),
                                       ("bvh/AV_8Walk_Meredith_HVHA_Rep1.bvh", False)])
def test_root_position_channels_are_read_as_the_file_was_written(rel, adds):
    a = _load(rel)
    off, pos = _root_numbers(asset(rel))
    root = a.skeleton.names[0]
    assert a.meta.get("offset_plus_channels", []) == ([root] if adds else [])
    want = off + pos if adds else pos
    np.testing.assert_allclose(a.clips[0].translations[0, 0], want, atol=1e-4)
    # where the figure stands: its lowest joint a few cm over the floor at the median frame (the
    # iClone dance stood 96 cm under it, its root 105 cm low, when its channels replaced the OFFSET)
    c = a.clips[0]
    world = pose_to_world(a.skeleton, c.sample(c.frame_times(), loop=False))
    lowest = np.median(world[:, :, 1, 3].min(1))
    assert -2.0 < lowest < 12.0, lowest


def test_an_offset_of_zero_reads_the_same_either_way():
    a = _load("bvh/cmu_12_01_walk.bvh")
    off, pos = _root_numbers(asset("bvh/cmu_12_01_walk.bvh"))
    assert not off.any()
    np.testing.assert_allclose(a.clips[0].translations[0, 0], pos, atol=1e-4)


def test_export_writes_what_every_reader_reads_the_same(tmp_path):
    """A BVH written from the dance keeps its world poses when read back (its OFFSET is 0 where a
    reader could take its channels as offsets)."""
    from skelanim.export import write_bvh
    a = _load("bvh/cmu_05_03_dance_iclone.bvh")
    out = tmp_path / "dance.bvh"
    write_bvh(a, out)
    b = load_bvh(out)
    ca, cb = a.clips[0], b.clips[0]
    t = np.linspace(0, ca.duration, 23)
    wa = pose_to_world(a.skeleton, ca.sample(t, loop=False))[..., :3, 3]
    wb = pose_to_world(b.skeleton, cb.sample(t, loop=False))[..., :3, 3]
    assert np.abs(wa - wb).max() < 1e-3


@pytest.mark.parametrize("rel", ["bvh/cmu_12_01_walk.bvh", "bvh/AV_8Walk_Meredith_HVHA_Rep1.bvh",
                                 "bvh/cmu_05_03_dance_iclone.bvh"])
def test_an_exported_root_has_offset_zero_so_every_reader_agrees(tmp_path, rel):
    """The exporter wrote a root's OFFSET as its first frame's position beside absolute channels:
    a reader that adds the channels to the OFFSET (Meredith & Maddock's) put the whole character
    25.5 (cmu_12_01), 163 (AV_8Walk) or 101 (the dance) units off. The root's OFFSET is now 0, so
    both readings give the file's root position at every frame (checked on the text's own numbers)."""
    from skelanim.export import write_bvh
    a = _load(rel)
    out = tmp_path / "x.bvh"
    write_bvh(a, out)
    off, pos = _root_numbers(out)
    assert not off.any()
    w = pose_to_world(a.skeleton, a.clips[0].sample(np.zeros(1)))[0, 0, :3, 3]
    np.testing.assert_allclose(pos, w, atol=1e-3 * a.skeleton.height())       # replace == add: the channels alone
    b = load_bvh(out)
    t = np.linspace(0, a.clips[0].duration, 17)
    wa = pose_to_world(a.skeleton, a.clips[0].sample(t))[..., :3, 3]
    wb = pose_to_world(b.skeleton, b.clips[0].sample(t))[..., :3, 3]
    assert np.abs(wa - wb).max() < 1e-3 * a.skeleton.height()
