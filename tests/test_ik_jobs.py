"""IK jobs are checked when they are added (or changed): the joints exist, start -> mid -> end of a
two-bone job (and an aim chain base -> tip) lie down one chain, targets and poles are finite; a
refused job is not added, so later updates run. Two-bone jobs on one chain see each other's
corrections."""
import numpy as np
import pytest

from skelanim import Crowd
from skelanim.errors import DataError


def _crowd(builtin, n=3):
    return Crowd(builtin.skeleton, builtin.clips, n, clip="walk")


def test_two_bone_joints_must_be_one_chain(builtin):
    cr = _crowd(builtin)
    with pytest.raises(DataError, match=r"add_two_bone: end 'hand_l' is not below mid 'shin_l': start, mid and end "
                                        r"must each be an ancestor of the next.*above 'hand_l' are forearm_l"):
        cr.ik.add_two_bone("thigh_l", "shin_l", "hand_l", target=(0, 0, 0))
    with pytest.raises(DataError, match="mid 'thigh_l' is not below start 'shin_l'"):
        cr.ik.add_two_bone("shin_l", "thigh_l", "foot_l", target=(0, 0, 0))
    with pytest.raises(DataError, match="is not below"):
        cr.ik.add_two_bone("thigh_l", "thigh_l", "foot_l", target=(0, 0, 0))
    with pytest.raises(DataError, match=r"add_two_bone end: joint 99 out of range: the skeleton has 22 joints \(0..21\)"):
        cr.ik.add_two_bone(14, 15, 99, target=(0, 0, 0))
    with pytest.raises(DataError, match="add_two_bone start: no joint named 'thigh_L'; did you mean 'thigh_l'"):
        cr.ik.add_two_bone("thigh_L", "shin_l", "foot_l")
    assert cr.ik.jobs == []
    cr.update(0.1)
    # not direct parents: thigh -> foot over the shin is a chain (the solver turns start and mid)
    j = cr.ik.add_two_bone("hips", "shin_l", "toe_l", target=(0.1, 0.05, 0.3))
    assert cr.ik.jobs[j]["joints"] == (0, 15, 17)
    cr.update(0.1)


@pytest.mark.parametrize("bad", [np.nan, np.inf])
def test_targets_and_poles_must_be_finite_at_add_and_set(builtin, bad):
    cr = _crowd(builtin)
    with pytest.raises(DataError, match=r"add_two_bone target must be finite: NaN or inf for characters 0, 1, 2"):
        cr.ik.add_two_bone("thigh_l", "shin_l", "foot_l", target=(bad, 0, 0))
    t = np.zeros((3, 3))
    t[1, 2] = bad
    with pytest.raises(DataError, match="for characters 1$"):
        cr.ik.add_two_bone("thigh_l", "shin_l", "foot_l", target=t)
    with pytest.raises(DataError, match="add_two_bone pole must be finite"):
        cr.ik.add_two_bone("thigh_l", "shin_l", "foot_l", target=(0, 0, 0), pole=(0, bad, 1))
    with pytest.raises(DataError, match="add_aim target must be finite"):
        cr.ik.add_aim(["spine2", "neck", "head"], target=(0, bad, 0))
    assert cr.ik.jobs == []
    j = cr.ik.add_two_bone("thigh_l", "shin_l", "foot_l", target=(0.1, 0.1, 0.2))
    a = cr.ik.add_aim(["spine2", "neck", "head"], target=(0, 1.6, 2))
    for job in (j, a):
        with pytest.raises(DataError, match="IK set target must be finite"):
            cr.ik.set(job, target=(bad, 0, 0))
        with pytest.raises(DataError, match="IK set pole must be finite"):
            cr.ik.set(job, pole=(bad, 0, 0))
    assert np.isfinite(cr.ik.jobs[j]["target"]).all() and np.isfinite(cr.ik.jobs[a]["target"]).all()
    assert np.isfinite(cr.update(0.1).world).all()      # the jobs kept their good values


def test_shapes_and_job_ids(builtin):
    cr = _crowd(builtin)
    with pytest.raises(DataError, match=r"add_two_bone target: a 3-vector \(3,\) or one per character \(3, 3\), got \(2, 3\)"):
        cr.ik.add_two_bone("thigh_l", "shin_l", "foot_l", target=np.zeros((2, 3)))
    with pytest.raises(DataError, match=r"IK weight: one value or one per character \(3\)"):
        cr.ik.add_two_bone("thigh_l", "shin_l", "foot_l", target=(0, 0, 0), weight=[0.5, 0.5])
    with pytest.raises(DataError, match=r"add_two_bone soft must lie in \(0, 1\]"):
        cr.ik.add_two_bone("thigh_l", "shin_l", "foot_l", target=(0, 0, 0), soft=0.0)
    with pytest.raises(DataError, match="IK set: no job 0: the rig has 0"):
        cr.ik.set(0, target=(0, 0, 0))


def test_aim_chain_checks(builtin):
    cr = _crowd(builtin)
    with pytest.raises(DataError, match="add_aim: chain joint 'hand_l' is not below 'neck'"):
        cr.ik.add_aim(["spine2", "neck", "hand_l"], target=(0, 1.6, 2))
    with pytest.raises(DataError, match="chain joint 'spine2' is not below 'head'"):
        cr.ik.add_aim(["head", "spine2"], target=(0, 1.6, 2))
    with pytest.raises(DataError, match="at least one joint"):
        cr.ik.add_aim([], target=(0, 1.6, 2))
    with pytest.raises(DataError, match="add_aim forward: a finite non-zero 3-vector"):
        cr.ik.add_aim(["neck", "head"], target=(0, 1.6, 2), forward=(0, 0, 0))
    with pytest.raises(DataError, match=r"aim chain weight .*\[0, 1\]"):
        cr.ik.add_aim(["neck", "head"], [0.5, 2.0], target=(0, 1.6, 2))
    with pytest.raises(DataError, match="add_aim chain: no joint named 'hed'; did you mean 'head'"):
        cr.ik.add_aim(["neck", "hed"])
    assert cr.ik.jobs == []
    cr.ik.add_aim(["spine1", "neck", "head"], target=(0, 1.6, 2))     # spine1 is above neck, not its parent
    cr.ik.add_aim("head", target=(0, 1.6, 2), pole=None)              # one joint, no twist
    assert np.isfinite(cr.update(0.1).world).all()


@pytest.mark.parametrize("backend", ["auto", "numpy"])
def test_two_bone_job_below_another_sees_its_correction(builtin, backend):
    """A second two-bone job on the joints below the first one's (knee -> ankle -> toe after
    hip -> knee -> ankle) solves from the corrected matrices: its end reaches its target."""
    cr = _crowd(builtin, 2)
    cr.ik.backend = backend
    rest = cr.update(0.0).world.copy()
    hip = rest[0, 14, :3, 3].astype(np.float64)
    ankle_target = hip + np.array([0.05, -0.6, 0.25])
    cr.ik.add_two_bone("thigh_l", "shin_l", "foot_l", target=ankle_target, pole=(0, 0, 1))
    w1 = cr.update(0.0).world.copy()
    toe_len = np.linalg.norm(rest[0, 17, :3, 3] - rest[0, 16, :3, 3])
    shin = w1[0, 15, :3, 3].astype(np.float64)
    toe_target = shin + (w1[0, 17, :3, 3] - shin) * 0.97 + np.array([0.0, 0.0, 0.3 * toe_len])
    cr.ik.add_two_bone("shin_l", "foot_l", "toe_l", target=toe_target, pole=(0, 0, 1))
    w2 = cr.update(0.0).world
    assert np.linalg.norm(w2[:, 17, :3, 3] - toe_target, axis=1).max() < 1e-3


def test_find_legs_and_head_gives_only_chains_the_jobs_take(builtin):
    from skelanim import Skeleton
    from skelanim.playback.rig import find_legs_and_head
    legs, look = find_legs_and_head(builtin.skeleton)
    assert legs == [("thigh_l", "shin_l", "foot_l"), ("thigh_r", "shin_r", "foot_r")]
    assert look == ("spine2", "neck", "head")
    # a rig whose names match but whose head does not hang from its neck: no look chain
    names = ["Hips", "Spine", "Neck", "Head"]
    sk, _ = Skeleton.build(names, [-1, 0, 1, 0], np.zeros((4, 3), np.float32),
                           np.tile(np.array([0, 0, 0, 1], np.float32), (4, 1)))
    assert find_legs_and_head(sk) == (None, None)
