"""Tests of qpmpc/dynamics.py: error-state Jacobians, batching, conservation laws, allocation."""

from __future__ import annotations

import numpy as np
import pytest

from qpmpc import Thruster, Vehicle
from qpmpc import dynamics_reference as reference
from qpmpc.dynamics import (
    NDX,
    Dynamics,
    RigidBodyModel,
    make_state,
    state_error,
    state_retract,
)
from qpmpc.rotation import quat_normalize, quat_to_rot

# /work/shared/reference/freeflyer.yaml, inline (the file loader is someone else's module)
POSITIONS = [(-0.17, 0.0, 0.12), (-0.17, 0.0, -0.12), (0.17, 0.0, 0.12), (0.17, 0.0, -0.12),
             (0.12, -0.17, 0.0), (-0.12, -0.17, 0.0), (0.12, 0.17, 0.0), (-0.12, 0.17, 0.0),
             (0.0, 0.12, -0.17), (0.0, -0.12, -0.17), (0.0, 0.12, 0.17), (0.0, -0.12, 0.17)]
DIRECTIONS = [(1, 0, 0), (1, 0, 0), (-1, 0, 0), (-1, 0, 0), (0, 1, 0), (0, 1, 0),
              (0, -1, 0), (0, -1, 0), (0, 0, 1), (0, 0, 1), (0, 0, -1), (0, 0, -1)]
# allocation_matrix_B of freeflyer.yaml, copied as printed there (an independent check)
YAML_ALLOCATION = np.array([
    [1, 1, -1, -1, 0, 0, 0, 0, 0, 0, 0, 0],
    [0, 0, 0, 0, 1, 1, -1, -1, 0, 0, 0, 0],
    [0, 0, 0, 0, 0, 0, 0, 0, 1, 1, -1, -1],
    [0, 0, 0, 0, 0, 0, 0, 0, 0.12, -0.12, -0.12, 0.12],
    [0.12, -0.12, -0.12, 0.12, 0, 0, 0, 0, 0, 0, 0, 0],
    [0, 0, 0, 0, 0.12, -0.12, -0.12, 0.12, 0, 0, 0, 0],
], dtype=float)


@pytest.fixture(scope="module")
def vehicle() -> Vehicle:
    thr = tuple(Thruster(p, d, 0.5) for p, d in zip(POSITIONS, DIRECTIONS))
    return Vehicle("ref_inspector_10kg", 10.0, [[0.1989, 0, 0], [0, 0.1850, 0], [0, 0, 0.2104]], 0.3, 40.0,
                   thr, 0.3, 0.15)


@pytest.fixture(scope="module")
def dyn(vehicle) -> Dynamics:
    return Dynamics(RigidBodyModel.from_vehicle(vehicle), 0.1)


# ---- the plain reference implementation (qpmpc/dynamics_reference.py) the fast one is checked against
_xdot_reference = reference.xdot
_linearize_reference = reference.linearize


def _random_state(rng, w_scale=0.3):
    return make_state(rng.normal(size=3), quat_normalize(rng.normal(size=4)), 0.2 * rng.normal(size=3),
                      w_scale * rng.normal(size=3))


def _fd_jacobians(dyn, x, u, eps=1e-6):
    """Central finite differences of ``dx, du -> f(x (+) dx, u + du) (-) f(x, u)``."""
    xn = dyn.step(x, u)
    A = np.zeros((NDX, NDX))
    B = np.zeros((NDX, dyn.n_u))
    for i in range(NDX):
        e = np.zeros(NDX)
        e[i] = eps
        A[:, i] = (state_error(dyn.step(state_retract(x, e), u), xn)
                   - state_error(dyn.step(state_retract(x, -e), u), xn)) / (2 * eps)
    for j in range(dyn.n_u):
        du = np.zeros(dyn.n_u)
        du[j] = eps
        B[:, j] = (state_error(dyn.step(x, u + du), xn) - state_error(dyn.step(x, u - du), xn)) / (2 * eps)
    return A, B


@pytest.mark.parametrize("seed", [0, 1, 2])
def test_reference_linearize_matches_central_differences(dyn, seed):
    """The reference implementation is itself right (not only equal to the fast one)."""
    rng = np.random.default_rng(50 + seed)
    x = _random_state(rng, 0.5)
    u = rng.uniform(0.0, 0.5, dyn.n_u)
    xn, A, B = reference.linearize(dyn, x, u, 0.2)
    np.testing.assert_allclose(xn, dyn.step(x, u, 0.2), rtol=0, atol=1e-15)
    d02 = Dynamics(dyn.model, 0.2)
    A_fd, B_fd = _fd_jacobians(d02, x, u)
    np.testing.assert_allclose(A, A_fd, rtol=1e-6, atol=1e-6 * np.abs(A).max())
    np.testing.assert_allclose(B, B_fd, rtol=1e-6, atol=1e-6 * np.abs(B).max())
    # and xdot against differences of the trajectory: x(h) - x(-h) over 2h, with ZOH input
    k = reference.xdot(dyn, x, u)
    e = 1e-6
    fd = (d02.step(x, u, e) - d02.step(x, u, -e)) / (2 * e)
    np.testing.assert_allclose(k[[0, 1, 2, 7, 8, 9, 10, 11, 12]], fd[[0, 1, 2, 7, 8, 9, 10, 11, 12]], rtol=0, atol=1e-8)


@pytest.mark.parametrize("seed", [0, 1, 2, 3, 4])
def test_linearize_matches_central_differences(dyn, seed):
    rng = np.random.default_rng(seed)
    x = _random_state(rng)
    u = rng.uniform(0.0, 0.5, dyn.n_u)
    xn, A, B = dyn.linearize(x, u)
    np.testing.assert_allclose(xn, dyn.step(x, u), rtol=0, atol=1e-15)
    A_fd, B_fd = _fd_jacobians(dyn, x, u)
    # relative to the size of each matrix (B's entries are ~dt^2/m, A's ~1)
    np.testing.assert_allclose(A, A_fd, rtol=1e-6, atol=1e-6 * np.abs(A).max())
    np.testing.assert_allclose(B, B_fd, rtol=1e-6, atol=1e-6 * np.abs(B).max())
    # the attitude rows are not trivial: a body rate of ~0.3 rad/s couples dtheta and dw
    assert np.abs(A[3:6, 9:12] - 0.1 * np.eye(3)).max() > 1e-4


def test_linearize_batched_equals_per_sample(dyn):
    rng = np.random.default_rng(7)
    X = np.stack([_random_state(rng) for _ in range(6)])
    U = rng.uniform(0.0, 0.5, (6, dyn.n_u))
    xn_b, A_b, B_b = dyn.linearize(X, U)
    assert A_b.shape == (6, NDX, NDX) and B_b.shape == (6, NDX, dyn.n_u)
    for k in range(6):
        xn, A, B = dyn.linearize(X[k], U[k])
        np.testing.assert_allclose(xn_b[k], xn, rtol=0, atol=1e-14)
        np.testing.assert_allclose(A_b[k], A, rtol=0, atol=1e-14)
        np.testing.assert_allclose(B_b[k], B, rtol=0, atol=1e-14)
    np.testing.assert_allclose(dyn.step(X, U), xn_b, rtol=0, atol=1e-14)


def _random_batch(rng, n, w_scale, u_max=0.5):
    X = np.stack([_random_state(rng, w_scale) for _ in range(n)])
    U = rng.uniform(0.0, u_max, (n, 12))
    return X, U


def _assert_same_linearization(got, want, tol=1e-12):
    for g, w, name in zip(got, want, ("xn", "A", "B")):
        assert g.shape == w.shape, name
        assert np.abs(g - w).max() <= tol, (name, np.abs(g - w).max())


@pytest.mark.parametrize("n, w_scale, u_max", [(22, 0.05, 0.5), (7, 0.3, 0.5), (22, 1.0, 0.5), (5, 1.0, 0.0), (1, 0.3, 0.5)])
def test_linearize_matches_reference_non_uniform_dt(dyn, n, w_scale, u_max):
    """The structured linearization reproduces the original 13 x 13 chain (per-entry dt)."""
    rng = np.random.default_rng(100 + n)
    X, U = _random_batch(rng, n, w_scale, u_max)
    h = rng.uniform(0.02, 0.5, n)
    _assert_same_linearization(dyn.linearize(X, U, h), _linearize_reference(dyn, X, U, h))
    # and the model's default step, a scalar step, a length-1 array broadcast over the batch
    _assert_same_linearization(dyn.linearize(X, U), _linearize_reference(dyn, X, U))
    _assert_same_linearization(dyn.linearize(X, U, 0.25), _linearize_reference(dyn, X, U, 0.25))
    _assert_same_linearization(dyn.linearize(X, U, np.array([0.05])), _linearize_reference(dyn, X, U, np.array([0.05])))


@pytest.mark.parametrize("seed", [0, 1, 2])
def test_linearize_single_state_matches_reference(dyn, seed):
    rng = np.random.default_rng(seed)
    x = _random_state(rng, 1.0)
    for u in (rng.uniform(0.0, 0.5, dyn.n_u), np.zeros(dyn.n_u)):
        for dt in (None, 0.1, 0.37):
            got = dyn.linearize(x, u, dt)
            assert got[0].shape == (13,) and got[1].shape == (NDX, NDX) and got[2].shape == (NDX, dyn.n_u)
            _assert_same_linearization(got, _linearize_reference(dyn, x, u, dt))
            # xn agrees to the bit with step (the same computation)
            np.testing.assert_array_equal(got[0], dyn.step(x, u, dt))


def test_linearize_non_unit_quaternion_matches_reference(dyn):
    """Off the unit sphere the model is the homogeneous quadratic form, as before."""
    rng = np.random.default_rng(5)
    X, U = _random_batch(rng, 6, 0.5)
    X[:, 3:7] *= rng.uniform(0.9, 1.1, (6, 1))
    _assert_same_linearization(dyn.linearize(X, U, 0.2), _linearize_reference(dyn, X, U, 0.2))


def test_linearize_empty_batch(dyn):
    xn, A, B = dyn.linearize(np.zeros((0, 13)), np.zeros((0, dyn.n_u)))
    assert xn.shape == (0, 13) and A.shape == (0, NDX, NDX) and B.shape == (0, NDX, dyn.n_u)


def test_step_and_xdot_match_reference(dyn):
    rng = np.random.default_rng(9)
    X, U = _random_batch(rng, 8, 1.0)
    np.testing.assert_allclose(dyn.xdot(X, U), _xdot_reference(dyn, X, U), rtol=0, atol=1e-14)
    np.testing.assert_allclose(dyn.xdot(X[3], U[3]), _xdot_reference(dyn, X[3], U[3]), rtol=0, atol=1e-14)
    # one input for the whole batch, and extra leading axes
    np.testing.assert_allclose(dyn.xdot(X, U[0]), _xdot_reference(dyn, X, U[0]), rtol=0, atol=1e-14)
    np.testing.assert_allclose(dyn.xdot(X.reshape(2, 4, 13), U.reshape(2, 4, -1)),
                               _xdot_reference(dyn, X, U).reshape(2, 4, 13), rtol=0, atol=1e-14)
    for dt in (None, 0.3):
        ref = _linearize_reference(dyn, X, U, dt)[0]
        np.testing.assert_allclose(dyn.step(X, U, dt), ref, rtol=0, atol=1e-14)
        np.testing.assert_allclose(dyn.step(X[2], U[2], dt), ref[2], rtol=0, atol=1e-14)
        np.testing.assert_allclose(dyn.step(X.reshape(2, 4, 13), U.reshape(2, 4, -1), dt), ref.reshape(2, 4, 13),
                                   rtol=0, atol=1e-14)
    np.testing.assert_allclose(dyn.step(X, U[0]), _linearize_reference(dyn, X, np.tile(U[0], (8, 1)))[0],
                               rtol=0, atol=1e-14)


@pytest.mark.parametrize("w_scale", [0.1, 0.3])
def test_torque_free_motion_conserves_momenta(dyn, vehicle, w_scale):
    rng = np.random.default_rng(11)
    # a rate off every principal axis, so the body tumbles (w changes, H_S must not)
    x0 = make_state([1.0, -2.0, 3.0], quat_normalize(rng.normal(size=4)), [0.1, 0.2, -0.1],
                    w_scale * np.array([1.0, -0.7, 0.5]))
    xs = dyn.rollout(x0, np.zeros((100, dyn.n_u)))
    J = vehicle.inertia
    p = vehicle.mass * xs[:, 7:10]
    H = np.einsum("kij,kj->ki", quat_to_rot(xs[:, 3:7]), xs[:, 10:13] @ J.T)  # R(q) J w, in S
    E = 0.5 * np.einsum("ki,ij,kj->k", xs[:, 10:13], J, xs[:, 10:13])
    assert np.abs(xs[:, 10:13] - x0[10:13]).max() > 1e-3 * w_scale  # it does tumble
    np.testing.assert_allclose(p, np.broadcast_to(p[0], p.shape), rtol=0, atol=1e-12)
    np.testing.assert_allclose(H, np.broadcast_to(H[0], H.shape), rtol=0, atol=1e-9)
    np.testing.assert_allclose(E, E[0], rtol=1e-9, atol=0)
    np.testing.assert_allclose(np.linalg.norm(xs[:, 3:7], axis=1), 1.0, rtol=0, atol=1e-12)
    # and the position drifts exactly with the constant velocity
    np.testing.assert_allclose(xs[-1, 0:3], x0[0:3] + 10.0 * x0[7:10], rtol=0, atol=1e-12)


def test_torque_couple_gives_no_net_force(dyn, vehicle):
    u = np.zeros(12)
    u[[0, 3]] = 0.3  # T0 pushes +x at z = +0.12, T3 pushes -x at z = -0.12
    wrench = vehicle.allocation @ u
    np.testing.assert_allclose(wrench[:3], 0.0, atol=1e-15)
    np.testing.assert_allclose(wrench[3:], [0.0, 2 * 0.12 * 0.3, 0.0], atol=1e-15)
    x = make_state([0.5, 0.0, 0.0], [0.0, 0.0, 0.0, 1.0])
    xs = dyn.rollout(x, np.tile(u, (10, 1)))
    np.testing.assert_allclose(xs[:, 0:3], np.broadcast_to(x[0:3], (11, 3)), atol=1e-15)
    np.testing.assert_allclose(xs[:, 7:10], 0.0, atol=1e-15)
    # spin about a principal axis: w_y = tau / Iyy * t exactly (no gyroscopic coupling)
    np.testing.assert_allclose(xs[-1, 10:13], [0.0, 0.072 / 0.1850 * 1.0, 0.0], rtol=1e-12, atol=1e-15)


def test_allocation_columns_are_force_and_moment(vehicle):
    M = vehicle.allocation
    assert M.shape == (6, 12)
    for i, t in enumerate(vehicle.thrusters):
        d = np.asarray(DIRECTIONS[i], float)
        p = np.asarray(POSITIONS[i], float)
        np.testing.assert_allclose(M[:3, i], d, atol=1e-15)
        np.testing.assert_allclose(M[3:, i], np.cross(p, d), atol=1e-15)
    np.testing.assert_allclose(M, YAML_ALLOCATION, atol=1e-12)


def test_body_force_rotates_with_attitude(dyn):
    # T0 and T1 push +x in B; turned 90 deg about z, that is +y in S
    u = np.zeros(12)
    u[[0, 1]] = 0.5
    x = make_state([0, 0, 0], [0.0, 0.0, np.sqrt(0.5), np.sqrt(0.5)])
    xn = dyn.step(x, u)
    a = 1.0 / 10.0
    np.testing.assert_allclose(xn[7:10], [0.0, a * 0.1, 0.0], atol=1e-15)
    np.testing.assert_allclose(xn[0:3], [0.0, 0.5 * a * 0.01, 0.0], atol=1e-15)
