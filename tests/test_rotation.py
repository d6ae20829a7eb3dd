"""Quaternion exponential and logarithm against scipy's rotations (scalar-last both), edge cases."""

from __future__ import annotations

import numpy as np
import pytest
from scipy.spatial.transform import Rotation

from qpmpc.rotation import quat_error, quat_exp, quat_log, quat_mul, quat_normalize


def test_exp_matches_scipy_rotvec_batched_and_single():
    rng = np.random.default_rng(7)
    th = rng.normal(size=(200, 3)) * rng.choice([1e-12, 1e-6, 1e-2, 1.0, 3.0], size=(200, 1))
    q = quat_exp(th)
    ref = Rotation.from_rotvec(th).as_quat()  # scalar last
    np.testing.assert_allclose(q, ref, atol=1e-15, rtol=1e-13)
    np.testing.assert_allclose(quat_exp(th[3]), ref[3], atol=1e-15, rtol=1e-13)
    assert np.allclose(np.linalg.norm(q, axis=1), 1.0, atol=1e-15)


@pytest.mark.parametrize("theta", [np.zeros(3), np.array([1e-300, 0, 0]), np.array([0, -1e-200, 0])])
def test_exp_at_and_near_zero_is_the_identity_direction(theta):
    q = quat_exp(theta)
    assert np.all(np.isfinite(q))
    np.testing.assert_array_equal(q[3], 1.0)
    np.testing.assert_allclose(q[:3], 0.5 * theta, rtol=1e-15, atol=0)


def test_log_inverts_exp_and_takes_the_short_way():
    rng = np.random.default_rng(8)
    axis = quat_normalize(np.c_[rng.normal(size=(300, 3)), np.zeros(300)])[:, :3]
    ang = rng.uniform(0.0, np.pi * (1 - 1e-9), 300) * rng.choice([1e-10, 1e-4, 1.0], size=300)
    th = axis * ang[:, None]
    q = quat_exp(th)
    np.testing.assert_allclose(quat_log(q), th, atol=1e-12)
    np.testing.assert_allclose(quat_log(-q), th, atol=1e-12)  # -q is the same rotation
    np.testing.assert_allclose(quat_log(q), Rotation.from_quat(q).as_rotvec(), atol=1e-12)


def test_log_edge_cases():
    np.testing.assert_array_equal(quat_log(np.array([0.0, 0.0, 0.0, 1.0])), 0.0)
    np.testing.assert_array_equal(quat_log(np.array([0.0, 0.0, 0.0, -1.0])), 0.0)
    np.testing.assert_allclose(quat_log(np.array([1e-200, 0.0, 0.0, 1.0])), [2e-200, 0.0, 0.0], rtol=1e-15)
    # a half turn: angle pi about x, whichever sign the zero scalar part carries
    np.testing.assert_allclose(quat_log(np.array([1.0, 0.0, 0.0, 0.0])), [np.pi, 0, 0], atol=1e-15)
    np.testing.assert_allclose(quat_log(np.array([1.0, 0.0, 0.0, -0.0])), [np.pi, 0, 0], atol=1e-15)


def test_error_is_the_body_frame_difference():
    rng = np.random.default_rng(9)
    qbar = quat_normalize(rng.normal(size=(50, 4)))
    d = 0.3 * rng.normal(size=(50, 3))
    np.testing.assert_allclose(quat_error(quat_mul(qbar, quat_exp(d)), qbar), d, atol=1e-12)
