"""The MuJoCo quaternion conversion (sim/quat.py) and the plant's attitude conventions.

The project writes quaternions scalar-last, rotating B into S; MuJoCo writes them scalar-first.
These tests pin the conversion down against MuJoCo itself, not against our own reading of it.
"""

from __future__ import annotations

import mujoco
import numpy as np
import pytest

from qpmpc import Body, Ellipsoid, Sphere, Station, Thruster, Vehicle
from qpmpc.rotation import quat_exp, quat_mul, quat_normalize, quat_to_rot
from sim.plant import Plant
from sim.quat import from_mujoco, to_mujoco

Q_Z90 = np.array([0.0, 0.0, np.sin(np.pi / 4), np.cos(np.pi / 4)])  # 90 deg about z, scalar last

POSITIONS = [(-0.17, 0.0, 0.12), (-0.17, 0.0, -0.12), (0.17, 0.0, 0.12), (0.17, 0.0, -0.12),
             (0.12, -0.17, 0.0), (-0.12, -0.17, 0.0), (0.12, 0.17, 0.0), (-0.12, 0.17, 0.0),
             (0.0, 0.12, -0.17), (0.0, -0.12, -0.17), (0.0, 0.12, 0.17), (0.0, -0.12, 0.17)]
DIRECTIONS = [(1, 0, 0), (1, 0, 0), (-1, 0, 0), (-1, 0, 0), (0, 1, 0), (0, 1, 0),
              (0, -1, 0), (0, -1, 0), (0, 0, 1), (0, 0, 1), (0, 0, -1), (0, 0, -1)]


@pytest.fixture(scope="module")
def vehicle() -> Vehicle:
    thr = tuple(Thruster(p, d, 0.5) for p, d in zip(POSITIONS, DIRECTIONS))
    return Vehicle("ref", 10.0, np.diag([0.1989, 0.1850, 0.2104]), 0.3, 40.0, thr, 0.3, 0.15)


@pytest.fixture(scope="module")
def station() -> Station:
    q = quat_normalize([0.1, -0.3, 0.2, 0.9])
    return Station("one", (Body("s", Sphere(1.0), [0.0, 0.0, 30.0], q, Ellipsoid([0, 0, 30.0], [1.5] * 3, q)),))


def _random_quats(n, seed=0):
    return quat_normalize(np.random.default_rng(seed).normal(size=(n, 4)))


def test_conversion_orders_components():
    np.testing.assert_array_equal(to_mujoco([1.0, 2.0, 3.0, 4.0]), [4.0, 1.0, 2.0, 3.0])
    np.testing.assert_array_equal(from_mujoco([4.0, 1.0, 2.0, 3.0]), [1.0, 2.0, 3.0, 4.0])


def test_conversion_round_trips_batched():
    q = _random_quats(50)
    np.testing.assert_array_equal(from_mujoco(to_mujoco(q)), q)
    np.testing.assert_array_equal(to_mujoco(from_mujoco(q)), q)
    assert to_mujoco(q.reshape(5, 10, 4)).shape == (5, 10, 4)
    with pytest.raises(ValueError, match="4 components"):
        to_mujoco([1.0, 0.0, 0.0])


def test_mujoco_rotation_and_product_agree_with_qpmpc():
    """Same rotation matrix and the same Hamilton product, once reordered."""
    qs = _random_quats(20, seed=1)
    for a, b in zip(qs[:10], qs[10:]):
        R = np.zeros(9)
        mujoco.mju_quat2Mat(R, to_mujoco(a))
        np.testing.assert_allclose(R.reshape(3, 3), quat_to_rot(a), atol=1e-15)
        ab = np.zeros(4)
        mujoco.mju_mulQuat(ab, to_mujoco(a), to_mujoco(b))
        np.testing.assert_allclose(from_mujoco(ab), quat_mul(a, b), atol=1e-15)
        v = np.array([0.3, -1.2, 2.0])
        rv = np.zeros(3)
        mujoco.mju_rotVecQuat(rv, v, to_mujoco(a))
        np.testing.assert_allclose(rv, quat_to_rot(a) @ v, atol=1e-15)


def test_body_rotated_90_about_z_in_mujoco():
    xml = f"""<mujoco><worldbody>
      <body name="b" pos="1 2 3" quat="{' '.join(repr(float(c)) for c in to_mujoco(Q_Z90))}">
        <freejoint/><inertial pos="0 0 0" mass="1" diaginertia="1 1 1"/>
      </body></worldbody></mujoco>"""
    m = mujoco.MjModel.from_xml_string(xml)
    d = mujoco.MjData(m)
    mujoco.mj_forward(m, d)
    np.testing.assert_allclose(from_mujoco(d.qpos[3:7]), Q_Z90, atol=1e-15)
    np.testing.assert_allclose(from_mujoco(d.xquat[1]), Q_Z90, atol=1e-15)
    R = d.xmat[1].reshape(3, 3)  # columns = body axes in the world
    np.testing.assert_allclose(R @ [1, 0, 0], [0, 1, 0], atol=1e-15)  # body x -> S y
    np.testing.assert_allclose(R @ [0, 1, 0], [-1, 0, 0], atol=1e-15)
    np.testing.assert_allclose(quat_to_rot(Q_Z90) @ [1, 0, 0], [0, 1, 0], atol=1e-15)


def test_plant_state_quaternion_follows_qpmpc_convention(vehicle, station):
    plant = Plant(vehicle, station)
    plant.reset(np.r_[1.0, 2.0, 3.0, Q_Z90, np.zeros(6)])
    x = plant.state()
    np.testing.assert_allclose(x[3:7], Q_Z90, atol=1e-15)
    bid = mujoco.mj_name2id(plant.model, mujoco.mjtObj.mjOBJ_BODY, "vehicle")
    R = plant.data.xmat[bid].reshape(3, 3)
    np.testing.assert_allclose(R, quat_to_rot(x[3:7]), atol=1e-15)
    np.testing.assert_allclose(R @ [1, 0, 0], [0, 1, 0], atol=1e-15)
    for q in _random_quats(5, seed=3):
        plant.reset(np.r_[0.0, 0.0, 0.0, q, np.zeros(6)])
        np.testing.assert_allclose(plant.state()[3:7], q, atol=1e-15)
        np.testing.assert_allclose(plant.data.xmat[bid].reshape(3, 3), quat_to_rot(q), atol=1e-15)


def test_plant_attitude_integrates_body_rate_on_the_right(vehicle, station):
    """A body rate composes as ``q(t) = q0 * Exp(w t)`` (body frame), not ``Exp(w t) * q0``."""
    w = np.array([0.1, 0.0, 0.0])  # about a principal axis: w stays constant without torque
    q0 = quat_normalize([0.3, -0.2, 0.5, 0.8])
    plant = Plant(vehicle, station)
    plant.reset(np.r_[np.zeros(3), q0, np.zeros(3), w])
    for _ in range(20):
        plant.advance()
    q = plant.state()[3:7]
    body = quat_mul(q0, quat_exp(w * 2.0))
    world = quat_mul(quat_exp(w * 2.0), q0)
    assert min(np.abs(q - body).max(), np.abs(q + body).max()) < 1e-12
    assert np.abs(q - world).max() > 0.05  # the two readings really differ here


def test_station_geom_pose_uses_the_conversion(vehicle, station):
    plant = Plant(vehicle, station)
    gid = mujoco.mj_name2id(plant.model, mujoco.mjtObj.mjOBJ_GEOM, "station/s")
    body = station.bodies[0]
    np.testing.assert_allclose(from_mujoco(plant.model.geom_quat[gid]), body.q, atol=1e-15)
    np.testing.assert_allclose(plant.data.geom_xmat[gid].reshape(3, 3), body.rotation, atol=1e-15)
    np.testing.assert_allclose(plant.data.geom_xpos[gid], body.center, atol=1e-15)
