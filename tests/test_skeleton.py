import numpy as np
import pytest
from hypothesis import given, strategies as st

from skelanim import Skeleton
from skelanim.errors import HierarchyError
from skelanim.math import qnormalize, trs_to_mat
from skelanim.runtime import local_to_world, pose_to_world, orient_bones, Pose


def random_tree(rng, J):
    parents = [-1] + [int(rng.integers(0, j)) for j in range(1, J)]
    perm = rng.permutation(J)        # shuffle so children can come before parents
    inv = np.argsort(perm)
    shuffled = [(-1 if parents[perm[i]] < 0 else int(inv[parents[perm[i]]])) for i in range(J)]
    return shuffled


@given(st.integers(1, 40), st.integers(0, 10_000))
def test_build_sorts_parent_first(J, seed):
    rng = np.random.default_rng(seed)
    parents = random_tree(rng, J)
    names = [f"n{i}" for i in range(J)]
    t = rng.normal(size=(J, 3))
    sk, order = Skeleton.build(names, parents, t, np.tile([0, 0, 0, 1.0], (J, 1)))
    assert all(-1 <= p < j for j, p in enumerate(sk.parents))
    # the permutation maps new -> old and keeps each joint's parent
    for new, old in enumerate(order):
        assert sk.names[new] == names[old]
        p_old = parents[old]
        assert (sk.parents[new] == -1) == (p_old == -1)
        if p_old >= 0:
            assert sk.names[sk.parents[new]] == names[p_old]
    np.testing.assert_allclose(sk.rest_translations, t[order].astype(np.float32))


def test_cycle_out_of_range_and_duplicates_rejected():
    I = np.tile([0, 0, 0, 1.0], (3, 1))
    with pytest.raises(HierarchyError, match="cycle"):
        Skeleton.build(["a", "b", "c"], [-1, 2, 1], np.zeros((3, 3)), I)
    with pytest.raises(HierarchyError, match="out of range"):
        Skeleton.build(["a", "b", "c"], [-1, 0, 7], np.zeros((3, 3)), I)
    with pytest.raises(HierarchyError, match="duplicate"):
        Skeleton.build(["a", "b", "a"], [-1, 0, 1], np.zeros((3, 3)), I)
    with pytest.raises(HierarchyError, match="own parent"):
        Skeleton.build(["a", "b"], [-1, 1], np.zeros((2, 3)), I[:2])


def reference_world(parents, local):
    """Per-joint loop reference (test only)."""
    out = np.empty_like(local)
    for n in range(local.shape[0]):
        for j, p in enumerate(parents):
            out[n, j] = local[n, j] if p < 0 else out[n, p] @ local[n, j]
    return out


@pytest.mark.parametrize("backend", ["auto", "numpy"])
def test_local_to_world_matches_loop(backend):
    rng = np.random.default_rng(3)
    J, N = 30, 5
    sk, _ = Skeleton.build([f"j{i}" for i in range(J)], random_tree(rng, J), rng.normal(size=(J, 3)),
                           qnormalize(rng.normal(size=(J, 4))))
    pose = Pose(rng.normal(size=(N, J, 3)).astype(np.float32), qnormalize(rng.normal(size=(N, J, 4))).astype(np.float32),
                rng.uniform(0.5, 1.5, (N, J, 3)).astype(np.float32))
    local = trs_to_mat(*pose)
    ref = reference_world(sk.parents, local.astype(np.float64))
    np.testing.assert_allclose(local_to_world(sk, local, backend=backend), ref, atol=1e-4)
    np.testing.assert_allclose(pose_to_world(sk, pose, backend=backend), ref, atol=1e-4)


def test_rest_world_and_inverse_bind(builtin):
    sk = builtin.skeleton
    np.testing.assert_allclose(sk.rest_world() @ sk.inverse_bind, np.broadcast_to(np.eye(4), (sk.num_joints, 4, 4)), atol=1e-5)


def test_orient_bones_maps_pyramid_onto_bones(builtin):
    sk = builtin.skeleton
    world = sk.rest_world()[None]
    bones = orient_bones(sk, world)
    pos = world[0, :, :3, 3]
    for j in range(sk.num_joints):
        base = bones[0, j] @ [0, 0, 0, 1]
        apex = bones[0, j] @ [0, 1, 0, 1]
        np.testing.assert_allclose(base[:3], pos[j], atol=1e-6)
        c = sk.first_child[j]
        if c >= 0:
            np.testing.assert_allclose(apex[:3], pos[c], atol=1e-5)
        else:   # leaf: a stub along the parent's direction
            d = pos[j] - pos[sk.parents[j]]
            stub = apex[:3] - pos[j]
            assert np.dot(stub, d) > 0 and abs(np.linalg.norm(stub) - 0.25 * np.linalg.norm(d)) < 1e-5
    # orthogonal frame, uniform scale = bone length
    R = bones[0, :, :3, :3]
    g = np.einsum("jab,jac->jbc", R, R)
    L2 = g[:, 1, 1]
    np.testing.assert_allclose(g, L2[:, None, None] * np.eye(3), atol=1e-5)


@pytest.mark.parametrize("backend", ["auto", "numpy"])
def test_segment_scale_compensation(backend):
    """A joint that ignores its parent's scale: world = parent_world · T · S_parent⁻¹ · R · S."""
    rng = np.random.default_rng(8)
    J, N = 12, 3
    parents = random_tree(rng, J)
    ssc = rng.random(J) < 0.5
    sk, order = Skeleton.build([f"j{i}" for i in range(J)], parents, rng.normal(size=(J, 3)),
                               qnormalize(rng.normal(size=(J, 4))), scale_compensate=ssc)
    pose = Pose(rng.normal(size=(N, J, 3)).astype(np.float32), qnormalize(rng.normal(size=(N, J, 4))).astype(np.float32),
                rng.uniform(0.5, 2.0, (N, J, 3)).astype(np.float32))
    local = trs_to_mat(*[np.asarray(x, np.float64) for x in pose])
    ref = np.empty_like(local)
    for n in range(N):
        for j, p in enumerate(sk.parents):
            m = local[n, j].copy()
            if p >= 0 and sk.scale_compensate[j]:
                m = np.diag(np.r_[1 / pose.scales[n, p], 1.0]) @ m
                m[:3, 3] = local[n, j, :3, 3]        # translation stays in the parent's scaled space
            ref[n, j] = m if p < 0 else ref[n, p] @ m
    np.testing.assert_allclose(pose_to_world(sk, pose, backend=backend), ref, atol=1e-4)
    assert sk.scale_compensate.sum() == (ssc[order] & (sk.parents >= 0)).sum()
