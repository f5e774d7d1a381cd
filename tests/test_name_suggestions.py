"""Wrong clip and joint names get the same help everywhere: the closest names (case-insensitive),
as ``asset.clip("Wlak")`` does; clip indices out of range are said, -1 is the last clip."""
import pytest

from skelanim import Animator, Crowd
from skelanim.asset import Asset
from skelanim.errors import DataError


def _asset(b):
    return Asset(b.skeleton, b.clips, b.meshes, b.skins, "builtin", dict(b.meta))


@pytest.mark.parametrize("name", ["Wlak", "nope", "rnu"])
def test_clip_names_suggest_as_asset_clip_does(builtin, name):
    with pytest.raises(DataError) as ref:
        _asset(builtin).clip(name)
    for make in (lambda: Crowd(builtin.skeleton, builtin.clips, 2, clip=name),
                 lambda: Animator(builtin.skeleton, builtin.clips, clip=name),
                 lambda: Animator(builtin.skeleton, builtin.clips).crossfade_to(name),
                 lambda: Crowd(builtin.skeleton, builtin.clips, 2).add_layer(name)):
        with pytest.raises(DataError) as e:
            make()
        assert e.value.problem == ref.value.problem
    if name != "nope":
        assert "did you mean" in ref.value.problem


def test_clip_indices(builtin):
    assert Animator(builtin.skeleton, builtin.clips, clip=-1).clip_name == "punch"
    assert (Crowd(builtin.skeleton, builtin.clips, 2, clip=-1).clip == 3).all()
    for bad in (4, 99, -5):
        with pytest.raises(DataError, match=f"clip index {bad} out of range: 4 clips"):
            Animator(builtin.skeleton, builtin.clips, clip=bad)          # it wrapped around before
        with pytest.raises(DataError, match=f"clip index {bad} out of range: 4 clips"):
            Crowd(builtin.skeleton, builtin.clips, 2, clip=bad)


@pytest.mark.parametrize("name,hint", [("b_Hed", "'head'"), ("hed", "'head'"), ("Head", "'head'"),
                                       ("shin_L", "'shin_l'"), ("thigh", "'thigh_r' or 'thigh_l'")])
def test_joint_names_suggest(builtin, name, hint):
    with pytest.raises(DataError, match=f"no joint named '{name}'; did you mean {hint}\\? \\(22 joints\\)$"):
        builtin.skeleton.index(name)


def test_unknown_joint_without_a_close_name(builtin):
    with pytest.raises(DataError, match=r"^no joint named 'xyz' \(22 joints\)$"):
        builtin.skeleton.index("xyz")
    from skelanim.runtime import masks
    with pytest.raises(DataError, match="did you mean 'spine1'"):
        masks.subtree(builtin.skeleton, "spine_1")
