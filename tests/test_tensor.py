"""skelanim.tensor: rotation conversions, FK and skinning on PyTorch tensors, with gradients.

References: skelanim's NumPy/Numba path (pose_to_world, skin_lbs, skin_dqs), skelanim.math's
quat_from_euler (BVH's convention, built from axis-angle products), closed forms, and finite
differences (torch.autograd.gradcheck in float64). The singular points are the failure cases of
PyTorch3D #119, kornia #1653, #1715, #3949 and #4237.
"""
import subprocess
import sys

import numpy as np
import pytest

torch = pytest.importorskip("torch", reason="PyTorch not installed (pip install torch==2.13.0)")

import skelanim
from conftest import asset
from skelanim import Pose, pose_to_world
from skelanim.math import quat_from_euler, quat_from_axis_angle
import skelanim.tensor as st

D64 = torch.float64
DEVICES = ["cpu"] + (["cuda"] if torch.cuda.is_available() else [])


def test_import_skelanim_does_not_import_torch():
    code = "import skelanim, sys; skelanim.load('builtin'); assert 'torch' not in sys.modules, 'torch imported'"
    subprocess.run([sys.executable, "-c", code], check=True)


def _rand_quat(n, seed=0):
    g = torch.Generator().manual_seed(seed)
    return torch.nn.functional.normalize(torch.randn(n, 4, generator=g, dtype=D64), dim=-1)


def _same_rotation(q1, q2, tol=1e-9):
    d = torch.minimum((q1 - q2).abs().amax(-1), (q1 + q2).abs().amax(-1))
    return float(d.max()) < tol


@pytest.mark.parametrize("order", st.EULER_ORDERS)
def test_euler_all_12_orders_match_the_bvh_convention_and_invert(order):
    rng = np.random.default_rng(3)
    ang = rng.uniform(-3, 3, (200, 3))
    if order[0] == order[2]:
        ang[:, 1] = rng.uniform(0.05, 3.09, 200)
    else:
        ang[:, 1] = rng.uniform(-1.5, 1.5, 200)
    m = st.euler_to_matrix(torch.tensor(ang), order)
    ref = st.quat_to_matrix(torch.tensor(quat_from_euler(np.degrees(ang), order)))
    assert torch.allclose(m, ref, atol=1e-12)
    back = st.matrix_to_euler(m, order)
    assert torch.allclose(back, torch.tensor(ang), atol=1e-9)         # unique away from gimbal lock
    # gimbal lock: the rotation is kept and the gradient is finite
    for b in ((np.pi / 2, -np.pi / 2) if order[0] != order[2] else (0.0, np.pi)):
        g = ang.copy(); g[:, 1] = b
        mg = st.euler_to_matrix(torch.tensor(g), order).requires_grad_(True)
        e = st.matrix_to_euler(mg, order)
        assert torch.allclose(st.euler_to_matrix(e, order), mg, atol=1e-9)
        e.sum().backward()
        assert torch.isfinite(mg.grad).all()
    x = torch.tensor(ang[:3], requires_grad=True)
    assert torch.autograd.gradcheck(lambda a: st.matrix_to_euler(st.euler_to_matrix(a, order), order), (x,))


def test_quaternion_matrix_axis_angle_sixd_round_trips():
    q = _rand_quat(500)
    m = st.quat_to_matrix(q)
    # closed form: the matrix of a quaternion rotates like q v q*
    v = torch.randn(500, 3, dtype=D64)
    qv = st.quat_mul(st.quat_mul(q, torch.cat([v, torch.zeros(500, 1, dtype=D64)], -1)), q * torch.tensor([-1, -1, -1, 1.0], dtype=D64))
    assert torch.allclose((m @ v[..., None])[..., 0], qv[..., :3], atol=1e-12)
    assert _same_rotation(st.matrix_to_quat(m), q)
    aa = st.quat_to_axis_angle(q)
    assert float(aa.norm(dim=-1).max()) <= np.pi + 1e-12
    assert torch.allclose(st.axis_angle_to_matrix(aa), m, atol=1e-12)
    assert torch.allclose(st.matrix_to_axis_angle(m), aa, atol=1e-9)
    assert torch.allclose(st.sixd_to_matrix(st.matrix_to_sixd(m)), m, atol=1e-12)
    assert _same_rotation(st.sixd_to_quat(st.quat_to_sixd(q)), q)
    # axis-angle against skelanim.math's closed form
    axis, ang = np.array([0.3, -0.5, 0.8]) / np.linalg.norm([0.3, -0.5, 0.8]), 2.1
    assert _same_rotation(st.axis_angle_to_quat(torch.tensor(axis * ang)), torch.tensor(quat_from_axis_angle(axis, ang)))


@pytest.mark.parametrize("fn,x", [
    ("quat_to_matrix", lambda: _rand_quat(3, 1)),
    ("matrix_to_quat", lambda: st.quat_to_matrix(_rand_quat(3, 2))),
    ("axis_angle_to_quat", lambda: torch.randn(3, 3, dtype=D64)),
    ("quat_to_axis_angle", lambda: _rand_quat(3, 4)),
    ("sixd_to_matrix", lambda: torch.randn(3, 6, dtype=D64)),
    ("matrix_to_axis_angle", lambda: st.quat_to_matrix(_rand_quat(3, 5))),
])
def test_gradcheck_generic_points(fn, x):
    assert torch.autograd.gradcheck(getattr(st, fn), (x().requires_grad_(True),))


def test_gradients_finite_and_right_at_the_singular_points():
    # PyTorch3D #119: matrix_to_quaternion at the identity gave NaN gradients (an Adam step made NaNs)
    m = torch.eye(3, dtype=torch.float32, requires_grad=True)
    target = torch.tensor([0, 0.174, 0, 0.984808])
    ((st.matrix_to_quat(m) - target) ** 2).sum().backward()
    assert torch.isfinite(m.grad).all() and m.grad.abs().sum() > 0
    # kornia #1653: at 180° (trace -1), float32
    m = torch.tensor([[1.0, 0, 0], [0, -1, 0], [0, 0, -1]], requires_grad=True)
    st.matrix_to_quat(m).sum().backward()
    assert torch.isfinite(m.grad).all()
    # kornia #3949: axis-angle <-> quaternion at the identity
    v = torch.zeros(3, dtype=D64, requires_grad=True)
    st.axis_angle_to_quat(v).sum().backward()
    assert torch.allclose(v.grad, torch.full((3,), 0.5, dtype=D64))          # d(sin(θ/2) axis)/dv = 1/2
    q = torch.tensor([0, 0, 0, 1.0], dtype=D64, requires_grad=True)
    st.quat_to_axis_angle(q).sum().backward()
    assert torch.allclose(q.grad, torch.tensor([2, 2, 2, 0.0], dtype=D64))
    # kornia #4237: the other identities (-1, scaled) need the right derivative, not just a finite one
    for w in (1.0, -1.0, 2.0, -2.0):
        assert torch.autograd.gradcheck(st.quat_to_axis_angle, (torch.tensor([0, 0, 0, w], dtype=D64, requires_grad=True),))
    assert torch.autograd.gradcheck(st.axis_angle_to_quat, (torch.zeros(1, 3, dtype=D64, requires_grad=True),))
    assert torch.autograd.gradcheck(st.axis_angle_to_quat, (torch.full((1, 3), 1e-5, dtype=D64, requires_grad=True),))
    # kornia #1715: matrix -> axis-angle -> matrix for small and zero angles
    for ang in (0.0, 1e-8, 1e-4, np.pi):
        m = st.axis_angle_to_matrix(torch.tensor([ang, 0, 0], dtype=torch.float32)).requires_grad_(True)
        (st.axis_angle_to_matrix(st.matrix_to_axis_angle(m)) ** 2).sum().backward()
        assert torch.isfinite(m.grad).all(), ang
    # 6D at the identity and at 180°
    for mm in (torch.eye(3, dtype=D64), torch.diag(torch.tensor([1.0, -1, -1], dtype=D64))):
        d = st.matrix_to_sixd(mm).requires_grad_(True)
        st.matrix_to_quat(st.sixd_to_matrix(d)).sum().backward()
        assert torch.isfinite(d.grad).all()


def _bvh_pose(frames=6):
    a = skelanim.load(asset("bvh/cmu_02_03_run_jog_iclone.bvh"))         # 101 joints, branching hands
    c = a.clip()
    return a.skeleton, Pose(*c.sample(np.linspace(0, c.duration, frames), loop=False))


@pytest.mark.parametrize("device", DEVICES)
def test_fk_matches_the_numba_path_any_batch_shape(device, builtin):
    for sk, pose in (_bvh_pose(), (builtin.skeleton, Pose(*builtin.clip("walk").sample(np.linspace(0, 1, 6), loop=False)))):
        ref = pose_to_world(sk, pose)                                      # Numba, float32
        ref64 = pose_to_world(sk, Pose(*[np.asarray(x, np.float64) for x in pose]), backend="numpy")
        T, R, S = (torch.tensor(np.asarray(x), device=device).reshape(2, 3, *x.shape[1:]) for x in pose)
        w = st.fk(sk, R.double(), T.double(), S.double())
        assert w.shape == (2, 3, sk.num_joints, 4, 4)
        scale = max(1.0, float(np.abs(ref64[..., :3, 3]).max()))
        assert float((w.reshape(ref64.shape).cpu() - torch.tensor(ref64)).abs().max()) < 1e-5 * scale
        w32 = st.fk(sk, R, T, S)
        assert float((w32.reshape(ref.shape).cpu() - torch.tensor(ref)).abs().max()) < 1e-5 * scale
        # the same through 6D and matrices, and positions only
        w6 = st.fk(sk, st.quat_to_sixd(R.double()), T.double(), S.double())
        assert torch.allclose(w6, w, atol=1e-9 * scale)
        assert torch.allclose(st.fk_positions(sk, st.quat_to_matrix(R.double()), T.double(), S.double()), w[..., :3, 3], atol=1e-9 * scale)


def test_fk_gradcheck_and_skinning_gradcheck():
    sk, _ = skelanim.Skeleton.build(["r", "a", "b", "c", "d"], [-1, 0, 1, 0, 3], np.random.default_rng(0).normal(size=(5, 3)),
                                   np.tile([0, 0, 0, 1.0], (5, 1)))
    R = _rand_quat(10, 7).reshape(2, 5, 4).requires_grad_(True)
    T = torch.randn(2, 5, 3, dtype=D64, requires_grad=True)
    S = (1 + 0.2 * torch.rand(2, 5, 3, dtype=D64)).requires_grad_(True)
    assert torch.autograd.gradcheck(lambda r, t, s: st.fk(sk, r, t, s), (R, T, S))
    six = st.quat_to_sixd(R.detach()).requires_grad_(True)
    assert torch.autograd.gradcheck(lambda d: st.fk_positions(sk, d, T.detach()), (six,))
    p = torch.randn(7, 3, dtype=D64)
    j = torch.tensor(np.random.default_rng(1).integers(0, 5, (7, 3)))
    wts = torch.softmax(torch.randn(7, 3, dtype=D64), -1)
    mats = lambda r: st.skinning_matrices(sk, st.fk(sk, r, T.detach()))
    assert torch.autograd.gradcheck(lambda r: st.skin_lbs(mats(r), p, j, wts), (R,))
    assert torch.autograd.gradcheck(lambda r: st.skin_dqs(mats(r), p, j, wts), (R,))


@pytest.mark.parametrize("device", DEVICES)
def test_skinning_matches_numpy_path(device, builtin):
    sk = builtin.skeleton
    mesh, skin = builtin.merged_skin()
    pose = Pose(*builtin.clip("walk").sample(np.linspace(0, 1, 4), loop=False))
    m = skelanim.skinning_matrices(sk, pose_to_world(sk, Pose(*[np.asarray(x, np.float64) for x in pose]), backend="numpy"))
    ref_l = skelanim.skin_lbs(m, mesh.positions, skin.joints, skin.weights, backend="numpy")
    ref_d = skelanim.skin_dqs(m, mesh.positions, skin.joints, skin.weights)
    tm = st.skinning_matrices(sk, st.fk(sk, *(torch.tensor(np.asarray(x), dtype=D64, device=device) for x in (pose.rotations, pose.translations, pose.scales))))
    assert torch.allclose(tm.cpu(), torch.tensor(m), atol=1e-6)
    lb = st.skin_lbs(tm.reshape(2, 2, *tm.shape[1:]), mesh.positions, skin.joints.astype(np.int64), skin.weights)
    dq = st.skin_dqs(tm, mesh.positions, skin.joints.astype(np.int64), skin.weights)
    size = mesh.bbox_diagonal()
    assert float((lb.reshape(ref_l.shape).cpu() - torch.tensor(ref_l, dtype=D64)).abs().max()) < 1e-5 * size
    assert float((dq.cpu() - torch.tensor(ref_d, dtype=D64)).abs().max()) < 1e-5 * size


def test_bad_inputs_are_named(builtin):
    from skelanim.errors import DataError
    with pytest.raises(DataError, match="joints"):
        st.fk(builtin.skeleton, _rand_quat(3))
    with pytest.raises(DataError, match="axis_angle"):
        st.fk(builtin.skeleton, torch.zeros(1, builtin.skeleton.num_joints, 3))
    with pytest.raises(DataError, match="Euler order"):
        st.euler_to_matrix(torch.zeros(3), "XXY")
