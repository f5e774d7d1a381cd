import numpy as np
import pytest
from hypothesis import given, settings, strategies as st
from hypothesis.extra.numpy import arrays

from skelanim.math import (qmul, qconj, qnormalize, qrotate, quat_to_mat3, mat3_to_quat, slerp,
                           trs_to_mat, mat_to_trs, quat_from_axis_angle, qangle, quat_from_euler)

finite = st.floats(-10, 10, allow_nan=False, width=64)
quat = arrays(np.float64, (4,), elements=finite).filter(lambda q: np.linalg.norm(q) > 1e-3).map(qnormalize)
vec = arrays(np.float64, (3,), elements=finite)
frac = st.floats(0, 1)


@given(quat, quat)
def test_product_stays_unit(a, b):
    assert abs(np.linalg.norm(qmul(a, b)) - 1) < 1e-9


@given(quat, quat, vec)
def test_product_composes_rotations(a, b, v):
    np.testing.assert_allclose(qrotate(qmul(a, b), v), qrotate(a, qrotate(b, v)), atol=1e-9)


@given(quat, vec)
def test_q_and_minus_q_same_rotation(q, v):
    np.testing.assert_allclose(qrotate(q, v), qrotate(-q, v), atol=1e-9)
    np.testing.assert_allclose(quat_to_mat3(q), quat_to_mat3(-q), atol=1e-12)


@given(quat, vec)
def test_matrix_matches_rotate(q, v):
    np.testing.assert_allclose(quat_to_mat3(q) @ v, qrotate(q, v), atol=1e-9)


@given(quat)
def test_mat3_roundtrip(q):
    q2 = mat3_to_quat(quat_to_mat3(q))
    assert qangle(q, q2) < 1e-6


@given(quat, vec, arrays(np.float64, (3,), elements=st.floats(0.1, 5)))
def test_trs_roundtrip(q, t, s):
    m = trs_to_mat(t, q, s)
    t2, q2, s2 = mat_to_trs(m)
    np.testing.assert_allclose(t2, t, atol=1e-9)
    np.testing.assert_allclose(s2, s, rtol=1e-9)
    np.testing.assert_allclose(trs_to_mat(t2, q2, s2), m, atol=1e-9)


@given(quat, quat)
def test_slerp_endpoints_and_shortest_path(a, b):
    assert qangle(slerp(a, b, 0.0), a) < 1e-6
    assert qangle(slerp(a, b, 1.0), b) < 1e-6
    mid = slerp(a, b, 0.5)
    assert qangle(a, mid) <= qangle(a, b) / 2 + 1e-6   # never the long way round


@given(quat, quat, frac, frac)
def test_slerp_constant_angular_speed(a, b, t1, t2):
    total = qangle(a, b)
    assert abs(qangle(slerp(a, b, t1), slerp(a, b, t2)) - abs(t1 - t2) * total) < 1e-5


@given(quat, frac)
def test_slerp_small_angle_is_stable(a, t):
    b = qnormalize(a + 1e-7)
    r = slerp(a, b, t)
    assert np.isfinite(r).all() and abs(np.linalg.norm(r) - 1) < 1e-9
    assert qangle(r, a) < 1e-5


def test_slerp_float32_batch_keeps_dtype():
    rng = np.random.default_rng(0)
    a = qnormalize(rng.normal(size=(7, 5, 4))).astype(np.float32)
    b = qnormalize(rng.normal(size=(7, 5, 4))).astype(np.float32)
    r = slerp(a, b, np.full((7, 1, 1), 0.3, np.float32))
    assert r.dtype == np.float32 and r.shape == (7, 5, 4)


def test_polynomial_slerp_kernel_matches_reference():
    from skelanim.runtime import _kernels
    assert _kernels.available(), "numba is a required dependency: the Numba kernels must load"
    rng = np.random.default_rng(1)
    a = qnormalize(rng.normal(size=(20000, 4))).astype(np.float32)
    b = qnormalize(rng.normal(size=(20000, 4))).astype(np.float32)
    b[:5000] = qnormalize(a[:5000] + rng.normal(0, 1e-3, (5000, 4))).astype(np.float32)
    t = rng.uniform(0, 1, 20000).astype(np.float32)
    out = np.empty_like(a)
    _kernels.slerp_array(a, b, t, out)
    ref = slerp(a.astype(np.float64), b.astype(np.float64), t[:, None].astype(np.float64))
    assert qangle(out, ref).max() < 2e-5


def test_euler_order():
    q = quat_from_euler([[90, 0, 0]], "XYZ")
    np.testing.assert_allclose(qrotate(q, [0, 1, 0])[0], [0, 0, 1], atol=1e-12)
    qz = quat_from_euler([[30, 40, 50]], "ZYX")
    ref = qmul(qmul(quat_from_axis_angle([0, 0, 1], np.radians(30)), quat_from_axis_angle([0, 1, 0], np.radians(40))),
               quat_from_axis_angle([1, 0, 0], np.radians(50)))
    assert qangle(qz[0], ref) < 1e-9
