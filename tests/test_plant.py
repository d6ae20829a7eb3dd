"""Tests of the MuJoCo plant (sim/plant.py): agreement with the controller's model, frames,
faults, bookkeeping, command sanitizing, and the station geoms."""

from __future__ import annotations

import mujoco
import numpy as np
import pytest

from qpmpc import Body, Box, Capsule, Cylinder, Ellipsoid, Sphere, Station, Thruster, Vehicle
from qpmpc.dynamics import Dynamics, RigidBodyModel, make_state, state_error
from qpmpc.rotation import quat_exp, quat_mul, quat_normalize, quat_to_rot
from qpmpc.vehicle import G0
from sim.plant import FaultSpec, Plant
from sim.quat import to_mujoco

# /work/shared/reference/freeflyer.yaml, inline (the file loader is someone else's module)
POSITIONS = [(-0.17, 0.0, 0.12), (-0.17, 0.0, -0.12), (0.17, 0.0, 0.12), (0.17, 0.0, -0.12),
             (0.12, -0.17, 0.0), (-0.12, -0.17, 0.0), (0.12, 0.17, 0.0), (-0.12, 0.17, 0.0),
             (0.0, 0.12, -0.17), (0.0, -0.12, -0.17), (0.0, 0.12, 0.17), (0.0, -0.12, 0.17)]
DIRECTIONS = [(1, 0, 0), (1, 0, 0), (-1, 0, 0), (-1, 0, 0), (0, 1, 0), (0, 1, 0),
              (0, -1, 0), (0, -1, 0), (0, 0, 1), (0, 0, 1), (0, 0, -1), (0, 0, -1)]
J_REF = np.diag([0.1989, 0.1850, 0.2104])
DT = 0.1  # control period [s]

POS_TOL = 1e-3  # m
ATT_TOL = 1e-4  # rad


def _vehicle(inertia=J_REF, rot=np.eye(3)) -> Vehicle:
    thr = tuple(Thruster(rot @ np.asarray(p, float), rot @ np.asarray(d, float), 0.5)
                for p, d in zip(POSITIONS, DIRECTIONS))
    return Vehicle("ref", 10.0, inertia, 0.3, 40.0, thr, 0.3, 0.15)


@pytest.fixture(scope="module")
def vehicle() -> Vehicle:
    return _vehicle()


@pytest.fixture(scope="module")
def station() -> Station:
    I = [0.0, 0.0, 0.0, 1.0]
    return Station("far-sphere", (Body("s", Sphere(1.0), [0.0, 0.0, 50.0], I, Ellipsoid([0, 0, 50.0], [1.5] * 3, I)),))


@pytest.fixture()
def plant(vehicle, station) -> Plant:
    return Plant(vehicle, station)


def _thrust_sequence(vehicle, x0, n_steps, seed):
    """Seeded, piecewise-constant thrusts: random body forces (new every 1 s) and a rate loop
    (run on the model) that tracks random body rates of up to 0.1 rad/s per axis (new every 4 s),
    each wrench dithered by +-20 %, allocated with the pseudo-inverse plus the positive null
    vector and clipped to [0, f_max]."""
    rng = np.random.default_rng(seed)
    dyn = Dynamics(RigidBodyModel.from_vehicle(vehicle), DT)
    Mp = np.linalg.pinv(vehicle.allocation)
    x = x0.copy()
    us = np.empty((n_steps, vehicle.n_thrusters))
    for k in range(n_steps):
        if k % 40 == 0:
            w_ref = rng.uniform(-0.1, 0.1, 3)
        if k % 10 == 0:
            force = rng.uniform(-0.3, 0.3, 3)
        tau = vehicle.inertia @ (w_ref - x[10:13]) / 0.5
        wrench = np.r_[force, tau] * (1.0 + rng.uniform(-0.2, 0.2, 6))
        u = Mp @ wrench
        u = np.clip(u + max(0.0, -u.min()), 0.0, vehicle.f_max)
        us[k] = u
        x = dyn.step(x, u)
    return us


def _fly_both(vehicle, station, x0, us, **plant_kw):
    dyn = Dynamics(RigidBodyModel.from_vehicle(vehicle), DT)
    plant = Plant(vehicle, station, control_rate_hz=1.0 / DT, **plant_kw)
    plant.reset(x0)
    x = x0.copy()
    xs_m, xs_p = [x0], [plant.state()]
    for u in us:
        x = dyn.step(x, u)
        plant.apply(u)
        plant.advance()
        xs_m.append(x)
        xs_p.append(plant.state())
    return np.array(xs_m), np.array(xs_p), plant


def test_plant_agrees_with_controller_model_over_20_s(vehicle, station, record_property):
    """The headline test: 20 s of the same thrusts through the RK4 model and through MuJoCo."""
    x0 = make_state([1.0, -2.0, 3.0], quat_normalize([0.1, 0.2, 0.3, 0.9]), [0.02, -0.01, 0.0], [0.03, -0.02, 0.05])
    us = _thrust_sequence(vehicle, x0, 200, seed=2024)
    xs_m, xs_p, plant = _fly_both(vehicle, station, x0, us)
    err = state_error(xs_p, xs_m)
    pos_err = np.linalg.norm(err[:, 0:3], axis=1)
    att_err = np.linalg.norm(err[:, 3:6], axis=1)
    vel_err = np.linalg.norm(err[:, 6:9], axis=1)
    rate_err = np.linalg.norm(err[:, 9:12], axis=1)
    print(f"\nplant vs model over 20 s (physics_dt {plant.physics_dt} s): max position error {pos_err.max():.3e} m, "
          f"max attitude error {att_err.max():.3e} rad, max velocity error {vel_err.max():.3e} m/s, "
          f"max rate error {rate_err.max():.3e} rad/s")
    record_property("max_position_error_m", float(pos_err.max()))
    record_property("max_attitude_error_rad", float(att_err.max()))
    # the flight is not trivial: it spins at ~0.1 rad/s, turns a lot and translates
    assert 0.07 < np.abs(xs_m[:, 10:13]).max() < 0.2
    assert np.linalg.norm(xs_m[-1, 0:3] - x0[0:3]) > 0.3
    assert np.linalg.norm(state_error(xs_m[-1], x0)[3:6]) > 0.4  # rad
    assert np.all(pos_err < POS_TOL), f"position error {pos_err.max():.3e} m at step {pos_err.argmax()}"
    assert np.all(att_err < ATT_TOL), f"attitude error {att_err.max():.3e} rad at step {att_err.argmax()}"
    assert np.all(vel_err < 1e-5) and np.all(rate_err < 1e-5)


def test_plant_agrees_with_model_for_tilted_thrusters_and_full_inertia(station):
    """Off-diagonal inertia (MJCF ``fullinertia``) and thrusters along arbitrary directions (site ``zaxis``)."""
    rot = quat_to_rot(quat_normalize([0.3, -0.5, 0.2, 0.7]))
    J = rot @ J_REF @ rot.T + np.array([[0, 0.004, -0.003], [0.004, 0, 0.002], [-0.003, 0.002, 0]])
    v = _vehicle(J, rot)
    x0 = make_state([0.0, 0.0, 0.0], quat_normalize([-0.2, 0.1, 0.4, 0.8]), [0.0, 0.05, 0.0], [0.05, 0.04, -0.06])
    us = _thrust_sequence(v, x0, 50, seed=7)
    xs_m, xs_p, plant = _fly_both(v, station, x0, us)
    err = state_error(xs_p, xs_m)
    assert np.abs(J[0, 1]) > 1e-3  # really off-diagonal
    assert np.linalg.norm(err[:, 0:3], axis=1).max() < POS_TOL
    assert np.linalg.norm(err[:, 3:6], axis=1).max() < ATT_TOL
    assert np.abs(err[:, 6:12]).max() < 1e-5
    # MuJoCo's joint-space mass matrix of the free joint is [m I, J in B]
    Mfull = np.zeros((6, 6))
    mujoco.mj_fullM(plant.model, plant.data, Mfull)
    np.testing.assert_allclose(Mfull[0:3, 0:3], 10.0 * np.eye(3), atol=1e-12)
    np.testing.assert_allclose(Mfull[3:6, 3:6], J, atol=1e-12)
    np.testing.assert_allclose(Mfull[0:3, 3:6], 0.0, atol=1e-12)


def test_model_options(plant):
    m = plant.model
    np.testing.assert_array_equal(m.opt.gravity, 0.0)
    assert m.opt.integrator == mujoco.mjtIntegrator.mjINT_RK4
    assert m.opt.density == 0 and m.opt.viscosity == 0
    np.testing.assert_array_equal(m.dof_damping, 0.0)
    np.testing.assert_array_equal(m.dof_armature, 0.0)
    assert m.nu == 12 and np.all(m.actuator_ctrllimited == 1)
    np.testing.assert_array_equal(m.actuator_ctrlrange, np.tile([0.0, 0.5], (12, 1)))
    assert plant.n_substeps * plant.physics_dt == pytest.approx(DT, abs=1e-15)


def test_free_joint_velocity_frames(plant):
    """qvel[0:3] is the velocity in the world (S), qvel[3:6] the angular velocity in the body (B)."""
    q0 = np.array([0.0, 0.0, np.sqrt(0.5), np.sqrt(0.5)])  # B x -> S y
    w_b = np.array([0.1, 0.0, 0.0])  # about body x (a principal axis), i.e. about S y
    v_s = np.array([0.1, 0.0, 0.0])
    plant.reset(np.r_[np.zeros(3), q0, v_s, w_b])
    bid = mujoco.mj_name2id(plant.model, mujoco.mjtObj.mjOBJ_BODY, "vehicle")
    res = np.zeros(6)
    mujoco.mj_objectVelocity(plant.model, plant.data, mujoco.mjtObj.mjOBJ_BODY, bid, res, 0)  # world frame
    np.testing.assert_allclose(res[0:3], [0.0, 0.1, 0.0], atol=1e-15)  # = R(q) w_b: about S y
    np.testing.assert_allclose(res[3:6], v_s, atol=1e-15)
    mujoco.mj_objectVelocity(plant.model, plant.data, mujoco.mjtObj.mjOBJ_XBODY, bid, res, 1)  # in the body frame B
    np.testing.assert_allclose(res[0:3], w_b, atol=1e-15)
    np.testing.assert_allclose(plant.data.qvel[3:6], w_b, atol=0)
    # careful: mjOBJ_BODY + local means the *inertial* (principal-axis) frame, which MuJoCo may
    # permute away from B when it diagonalizes the inertia; here it does
    mujoco.mj_objectVelocity(plant.model, plant.data, mujoco.mjtObj.mjOBJ_BODY, bid, res, 1)
    assert np.abs(res[0:3] - w_b).max() > 0.05
    for _ in range(10):
        plant.advance()
    x = plant.state()
    np.testing.assert_allclose(x[0:3], [0.1, 0.0, 0.0], atol=1e-14)  # moved along S x, not B x
    np.testing.assert_allclose(x[10:13], w_b, atol=1e-15)
    np.testing.assert_allclose(x[3:7], quat_mul(q0, quat_exp(w_b * 1.0)), atol=1e-12)


def test_thruster_sites_and_wrench_columns(plant, vehicle):
    """Each actuator pushes at its thruster position along its direction (gear in the site frame)."""
    q = quat_normalize([0.2, -0.4, 0.1, 0.9])
    r = np.array([1.0, 2.0, -3.0])
    plant.reset(np.r_[r, q, np.zeros(6)])
    R = quat_to_rot(q)
    for i, t in enumerate(vehicle.thrusters):
        sid = mujoco.mj_name2id(plant.model, mujoco.mjtObj.mjOBJ_SITE, f"thruster{i}")
        np.testing.assert_allclose(plant.data.site_xpos[sid], r + R @ t.position, atol=1e-14)
        np.testing.assert_allclose(plant.data.site_xmat[sid].reshape(3, 3)[:, 2], R @ t.direction, atol=1e-14)
        u = np.zeros(12)
        u[i] = 0.4
        plant.apply(u)
        mujoco.mj_forward(plant.model, plant.data)
        col = vehicle.allocation[:, i] * 0.4
        np.testing.assert_allclose(plant.data.qfrc_actuator[0:3], R @ col[0:3], atol=1e-14)  # force in S
        np.testing.assert_allclose(plant.data.qfrc_actuator[3:6], col[3:6], atol=1e-14)  # torque in B
        np.testing.assert_allclose(plant.data.actuator_force, u, atol=1e-15)


def test_force_pair_gives_pure_translation(plant):
    q = quat_normalize([0.1, 0.3, -0.2, 0.9])
    plant.reset(np.r_[np.zeros(3), q, np.zeros(6)])
    u = np.zeros(12)
    u[[0, 1]] = 0.5  # both push +x in B, at z = +-0.12: the moments cancel
    for _ in range(10):
        plant.apply(u)
        plant.advance()
    x = plant.state()
    a = quat_to_rot(q) @ [0.1, 0.0, 0.0]  # 1 N / 10 kg along B x, in S
    np.testing.assert_allclose(x[7:10], a * 1.0, atol=1e-13)
    np.testing.assert_allclose(x[0:3], 0.5 * a * 1.0**2, atol=1e-13)
    np.testing.assert_allclose(x[10:13], 0.0, atol=1e-14)
    np.testing.assert_allclose(x[3:7], q, atol=1e-14)
    mujoco.mj_forward(plant.model, plant.data)
    np.testing.assert_allclose(plant.data.qfrc_actuator[3:6], 0.0, atol=1e-15)


def test_couple_gives_pure_rotation(plant):
    plant.reset(np.r_[[0.5, 0.0, 0.0], [0.0, 0.0, 0.0, 1.0], np.zeros(6)])
    u = np.zeros(12)
    u[[0, 3]] = 0.1  # +x at z = +0.12 and -x at z = -0.12: a couple about +y, no net force
    for _ in range(10):
        plant.apply(u)
        plant.advance()
    x = plant.state()
    np.testing.assert_allclose(x[0:3], [0.5, 0.0, 0.0], atol=1e-15)
    np.testing.assert_allclose(x[7:10], 0.0, atol=1e-15)
    np.testing.assert_allclose(x[10:13], [0.0, 2 * 0.12 * 0.1 / 0.1850 * 1.0, 0.0], rtol=1e-12, atol=1e-15)
    mujoco.mj_forward(plant.model, plant.data)
    np.testing.assert_allclose(plant.data.qfrc_actuator[0:3], 0.0, atol=1e-15)


def test_no_thrust_no_gravity_no_damping(plant):
    x0 = make_state([0.0, 1.0, 2.0], [0.0, 0.0, 0.0, 1.0], [0.01, -0.02, 0.03], [0.0, 0.0, 0.05])
    plant.reset(x0)
    for _ in range(50):
        plant.advance()
    x = plant.state()
    np.testing.assert_allclose(x[7:10], x0[7:10], atol=1e-15)
    np.testing.assert_allclose(x[0:3], x0[0:3] + 5.0 * x0[7:10], atol=1e-13)
    np.testing.assert_allclose(x[10:13], x0[10:13], atol=1e-15)  # principal axis: no precession
    assert plant.impulse_Ns == 0.0 and plant.t == pytest.approx(5.0, abs=1e-12)


# ---- faults ---------------------------------------------------------------------------------

def test_stuck_off_thruster_from_onset(plant, vehicle):
    plant.inject(FaultSpec(thrusters=(2,), onset_s=1.0, kind="off"))
    dyn = Dynamics(RigidBodyModel.from_vehicle(vehicle), DT)
    x = plant.state()
    u = np.full(12, 0.3)  # all equal: zero net wrench while healthy
    for k in range(20):
        plant.apply(u)
        f = plant.applied_forces
        before = k < 10
        assert f[2] == (0.3 if before else 0.0), f"t = {plant.t}"
        np.testing.assert_array_equal(np.delete(f, 2), 0.3)
        plant.advance()
        x = dyn.step(x, f)
        assert plant.mean_forces[2] == pytest.approx(0.3 if before else 0.0, abs=1e-15)
        # MuJoCo's own record of the last physics step of the period
        assert plant.data.actuator_force[2] == (0.3 if before else 0.0)
        if before:
            np.testing.assert_allclose(plant.state()[7:13], 0.0, atol=1e-15)
        assert np.abs(state_error(plant.state(), x)).max() < 1e-9
    # T2 pushed -x (and gave -0.036 N m about y); without it the rest push +x with 0.3 N
    np.testing.assert_allclose(plant.state()[7], 0.03 * 1.0, rtol=1e-3)
    assert plant.state()[11] > 0.1


def test_stuck_on_thruster_from_onset_not_before(plant):
    plant.inject(FaultSpec(thrusters=(5,), onset_s=1.0, kind="on"))
    plant.inject(FaultSpec(thrusters=(9,), onset_s=1.05, kind="on"))  # inside a control period
    means = []
    for k in range(15):
        plant.apply(np.zeros(12))
        assert plant.applied_forces[5] == (0.5 if k >= 10 else 0.0)
        plant.advance()
        means.append(plant.mean_forces)
    means = np.array(means)
    np.testing.assert_array_equal(means[:10, 5], 0.0)
    np.testing.assert_array_equal(means[10:, 5], 0.5)
    np.testing.assert_array_equal(means[:10, 9], 0.0)
    np.testing.assert_allclose(means[10, 9], 0.25, rtol=1e-12)  # on for the second half of [1.0, 1.1)
    np.testing.assert_array_equal(means[11:, 9], 0.5)
    np.testing.assert_allclose(plant.impulse_Ns, 0.5 * 0.5 + 0.5 * 0.45, rtol=1e-12)


def test_stuck_on_overrides_command_and_moves_the_vehicle(plant, vehicle):
    plant.inject(FaultSpec(thrusters=(0,), onset_s=0.0, kind="on"))
    u = np.zeros(12)
    u[0] = 0.1
    x0 = plant.state()
    plant.step(u)
    assert plant.applied_forces[0] == 0.5 and plant.command[0] == 0.1
    f = np.zeros(12)
    f[0] = 0.5
    x = Dynamics(RigidBodyModel.from_vehicle(vehicle), DT).step(x0, f)
    assert np.abs(state_error(plant.state(), x)).max() < 1e-9
    np.testing.assert_allclose(plant.state()[7], 0.05 * DT, rtol=1e-3)  # 0.5 N / 10 kg, turning a little


def test_thrust_scale(plant, vehicle, station):
    plant.inject(FaultSpec(scale={4: 0.5, 7: 1.5}, onset_s=0.2))
    u = np.full(12, 0.4)
    dyn = Dynamics(RigidBodyModel.from_vehicle(vehicle), DT)
    x = plant.state()
    for k in range(6):
        plant.apply(u)
        f = plant.applied_forces
        if k < 2:
            np.testing.assert_array_equal(f, 0.4)
        else:
            assert f[4] == pytest.approx(0.2) and f[7] == pytest.approx(0.6)  # 0.6 > f_max: over-performing
            np.testing.assert_array_equal(np.delete(f, [4, 7]), 0.4)
        x = dyn.step(x, f)
        plant.advance()
        np.testing.assert_allclose(plant.data.actuator_force, f, rtol=1e-15)
    # what applied_forces reports is what MuJoCo flew
    err = state_error(plant.state(), x)
    assert np.abs(err).max() < 1e-7
    assert abs(plant.state()[8]) > 1e-4  # the unbalanced y pair moved it


def test_fault_spec_validation(plant):
    with pytest.raises(ValueError, match="thruster index 12"):
        plant.inject(FaultSpec(thrusters=(3, 12)))
    with pytest.raises(ValueError, match="thruster index 13"):
        plant.inject(FaultSpec(scale={13: 0.5}))
    with pytest.raises(ValueError, match="thruster index -1"):
        FaultSpec(thrusters=(-1,))
    with pytest.raises(ValueError, match="thruster index 2 is listed more than once"):
        FaultSpec(thrusters=(2, 2))
    with pytest.raises(ValueError, match="not an integer"):
        FaultSpec(thrusters=(1.5,))
    with pytest.raises(ValueError, match="kind"):
        FaultSpec(thrusters=(1,), kind="stuck")
    with pytest.raises(ValueError, match="onset_s"):
        FaultSpec(thrusters=(1,), onset_s=float("nan"))
    with pytest.raises(ValueError, match="onset_s"):
        FaultSpec(thrusters=(1,), onset_s=-1.0)
    with pytest.raises(ValueError, match=r"scale\[3\]"):
        FaultSpec(scale={3: -0.5})
    assert plant.faults == ()  # nothing half-injected


def test_faults_given_to_the_constructor_and_kept_over_reset(vehicle, station):
    plant = Plant(vehicle, station, faults=[FaultSpec(thrusters=(1, 6), onset_s=0.0, kind="on")])
    np.testing.assert_array_equal(plant.applied_forces[[1, 6]], 0.5)
    plant.step(np.zeros(12))
    plant.reset(make_state([0, 0, 0], [0, 0, 0, 1]))
    assert plant.t == 0.0 and plant.impulse_Ns == 0.0
    np.testing.assert_array_equal(plant.applied_forces[[1, 6]], 0.5)
    with pytest.raises(ValueError, match="thruster index 20"):
        Plant(vehicle, station, faults=FaultSpec(thrusters=(20,)))


# ---- bookkeeping ----------------------------------------------------------------------------

def test_impulse_and_propellant_equal_the_hand_integral(plant):
    rng = np.random.default_rng(3)
    hand = 0.0
    for k in range(30):
        u = rng.uniform(-0.2, 0.7, 12)  # some out of range on both sides
        plant.apply(u)
        plant.advance()
        hand += np.clip(u, 0.0, 0.5).sum() * DT
    assert plant.impulse_Ns == pytest.approx(hand, rel=1e-12)
    assert plant.propellant_kg == pytest.approx(hand / (40.0 * G0), rel=1e-12)
    assert plant.propellant_kg == pytest.approx(hand / (40.0 * 9.80665), rel=1e-12)
    assert plant.t == pytest.approx(3.0, abs=1e-12)


def test_command_clipping_and_nonfinite_handling(plant):
    u = np.full(12, 0.2)
    u[0], u[1], u[2], u[3], u[4] = np.nan, np.inf, -1.0, 0.7, 0.5 + 1e-9
    plant.apply(u)
    cmd = plant.command
    np.testing.assert_array_equal(cmd[:5], [0.0, 0.0, 0.0, 0.5, 0.5])
    np.testing.assert_array_equal(cmd[5:], 0.2)
    assert plant.n_nonfinite_commands == 2
    assert plant.n_clipped_commands == 2  # -1 and 0.7; a 1e-9 overshoot is clipped but not counted
    assert np.all(np.isfinite(plant.data.ctrl))
    plant.advance()
    assert np.all(np.isfinite(plant.state()))
    plant.apply([-np.inf] * 12)
    assert plant.n_nonfinite_commands == 14
    np.testing.assert_array_equal(plant.applied_forces, 0.0)
    with pytest.raises(ValueError, match=r"shape \(12,\)"):
        plant.apply(np.zeros(11))
    with pytest.raises(ValueError, match="expected 12 numbers"):
        plant.apply(["a"] * 12)


def test_reset_validates_the_state(plant):
    with pytest.raises(ValueError, match="13-state"):
        plant.reset(np.zeros(12))
    with pytest.raises(ValueError, match="unit norm"):
        plant.reset(make_state([0, 0, 0], [0, 0, 0, 2.0]))
    with pytest.raises(ValueError, match="finite"):
        plant.reset(make_state([np.nan, 0, 0], [0, 0, 0, 1.0]))
    x = make_state([1, 2, 3], [0.0, 0.0, 0.0, 1.0 + 5e-7], [0.1, 0, 0], [0, 0.1, 0])
    plant.reset(x)
    assert np.linalg.norm(plant.state()[3:7]) == pytest.approx(1.0, abs=1e-15)
    np.testing.assert_array_equal(plant.state()[[0, 1, 2, 7, 8, 9, 10, 11, 12]], x[[0, 1, 2, 7, 8, 9, 10, 11, 12]])


def test_physics_dt_rounds_to_whole_substeps(vehicle, station):
    p = Plant(vehicle, station, physics_dt=0.003)
    assert p.n_substeps == 33 and p.physics_dt == pytest.approx(0.1 / 33)
    assert p.model.opt.timestep == pytest.approx(0.1 / 33, rel=1e-15)
    for _ in range(5):
        p.advance()
    assert p.t == pytest.approx(0.5, abs=1e-12) and p.data.time == pytest.approx(0.5, abs=1e-12)
    with pytest.raises(ValueError, match="control_rate_hz"):
        Plant(vehicle, station, control_rate_hz=0.0)
    with pytest.raises(ValueError, match="physics_dt"):
        Plant(vehicle, station, physics_dt=float("nan"))


def test_mass_mismatch_heavier_plant_accelerates_less(vehicle, station):
    heavy = vehicle.with_mass_properties(12.0, 1.2 * J_REF)
    plant = Plant(vehicle, station, plant_vehicle=heavy)
    dyn = Dynamics(RigidBodyModel.from_vehicle(vehicle), DT)
    x = plant.state()
    u = np.zeros(12)
    u[[0, 1]] = 0.5  # +x force, 1 N
    u[[4, 7]] = 0.1  # a couple about +z
    for _ in range(10):
        x = dyn.step(x, u)
        plant.step(u)
    xp = plant.state()
    assert 0 < xp[7] < x[7] and 0 < xp[0] < x[0]
    assert 0 < xp[12] < x[12]
    assert xp[7] / x[7] == pytest.approx(10.0 / 12.0, rel=1e-3)  # rotation turns the force a little
    assert xp[12] / x[12] == pytest.approx(1.0 / 1.2, rel=1e-9)
    with pytest.raises(ValueError, match="thrusters"):
        Plant(vehicle, station, plant_vehicle=Vehicle("x", 10.0, J_REF, 0.3, 40.0, vehicle.thrusters + vehicle.thrusters[:1], 0.3, 0.15))


# ---- station --------------------------------------------------------------------------------

def test_station_geoms_have_true_shapes_and_no_contacts(vehicle):
    qa = quat_normalize([0.3, 0.1, -0.2, 0.9])
    I = [0.0, 0.0, 0.0, 1.0]
    ko = Ellipsoid([0, 0, 0], [9, 9, 9], I)
    bodies = (Body("ball", Sphere(0.8), [5.0, 0.0, 0.0], I, ko),
              Body("hab", Cylinder(1.5, 7.0), [0.0, 0.0, 0.0], qa, ko),
              Body("node", Capsule(1.0, 3.0), [0.0, 6.0, 0.0], I, ko),
              Body("panel", Box([4.0, 0.2, 1.0]), [0.0, -6.0, 1.0], qa, ko))
    plant = Plant(vehicle, Station("four", bodies))
    m, d = plant.model, plant.data
    expect = {"ball": (mujoco.mjtGeom.mjGEOM_SPHERE, [0.8]), "hab": (mujoco.mjtGeom.mjGEOM_CYLINDER, [1.5, 3.5]),
              "node": (mujoco.mjtGeom.mjGEOM_CAPSULE, [1.0, 1.5]), "panel": (mujoco.mjtGeom.mjGEOM_BOX, [2.0, 0.1, 0.5])}
    for b in bodies:
        gid = mujoco.mj_name2id(m, mujoco.mjtObj.mjOBJ_GEOM, f"station/{b.name}")
        gtype, size = expect[b.name]
        assert m.geom_type[gid] == gtype and m.geom_bodyid[gid] == 0  # a static world geom
        np.testing.assert_allclose(m.geom_size[gid][: len(size)], size, atol=1e-15)
        np.testing.assert_allclose(d.geom_xpos[gid], b.center, atol=1e-15)
        np.testing.assert_allclose(d.geom_xmat[gid].reshape(3, 3), b.rotation, atol=1e-15)
        np.testing.assert_allclose(m.geom_quat[gid], to_mujoco(b.q), atol=1e-15)
    vg = mujoco.mj_name2id(m, mujoco.mjtObj.mjOBJ_GEOM, "vehicle")
    assert m.geom_type[vg] == mujoco.mjtGeom.mjGEOM_SPHERE and m.geom_size[vg][0] == 0.3
    np.testing.assert_array_equal(m.geom_contype, 0)
    np.testing.assert_array_equal(m.geom_conaffinity, 0)
    # fly right through the habitat: no contact, no force, the geometry is the flight code's job
    plant.reset(make_state([0.0, 0.0, -1.0], I, [0.0, 0.0, 0.2]))
    for _ in range(10):
        plant.advance()
        assert d.ncon == 0
    np.testing.assert_allclose(plant.state()[7:10], [0.0, 0.0, 0.2], atol=1e-15)
    assert Station("four", bodies).signed_distance(plant.state()[0:3]) < 0  # it is inside the shape


# ---- divergence (issue 9: MuJoCo warns "Nan, Inf or huge value in QVEL" and silently resets) ----

@pytest.mark.parametrize("where, value", [("qvel", 1e300), ("qvel", np.nan), ("qpos", 1e300), ("qvel", 5e7)])
def test_a_diverging_state_is_reported_not_reset(plant, tmp_path, monkeypatch, where, value):
    from sim.plant import PlantDiverged

    monkeypatch.chdir(tmp_path)  # MuJoCo logs its warning to MUJOCO_LOG.TXT in the working folder
    plant.reset(np.r_[1.0, 2.0, 3.0, 0, 0, 0, 1, 0.1, 0, 0, 0, 0, 0])
    plant.step(np.zeros(plant.n_thrusters))  # a healthy step first
    getattr(plant.data, where)[0] = value
    with pytest.raises(PlantDiverged, match="diverged"):
        plant.advance()
    # MuJoCo would have put the vehicle back at the origin (and the flight would have gone on)
    if value != 5e7:
        assert np.allclose(plant.data.qpos[0:3], 0.0)


def test_divergence_warnings_are_cleared_by_reset(plant, tmp_path, monkeypatch):
    from sim.plant import PlantDiverged

    monkeypatch.chdir(tmp_path)
    plant.data.qvel[0] = np.inf
    with pytest.raises(PlantDiverged):
        plant.advance()
    plant.reset(np.r_[0.0, 0, 0, 0, 0, 0, 1, np.zeros(6)])
    x = plant.step(np.zeros(plant.n_thrusters))
    assert np.all(np.isfinite(x))


# ---- propellant as a resource (CONTRACT.md Additions: vehicle propellant_mass) -------------------

def _tanked(vehicle, kg):
    from dataclasses import replace

    return replace(vehicle, propellant_mass=kg)


def test_the_tank_burns_by_the_rocket_equation_and_then_gives_no_thrust(vehicle, station):
    """T0 + T1 (+x, 1 N, no torque) from a 0.2 kg tank: it runs dry after isp g0 m_p / F = 78.45 s,
    having given the rocket equation's dv = isp g0 ln(m0 / (m0 - m_p)) (7.925 m/s; a constant
    mass would give 7.845), and from then on nothing, whatever the command."""
    v = _tanked(vehicle, 0.2)
    plant = Plant(v, station)
    plant.reset(np.r_[0.0, 0, 0, 0, 0, 0, 1, np.zeros(6)])
    u = np.zeros(12)
    u[[0, 1]] = 0.5
    assert plant.propellant_left_kg == 0.2 and plant.mass_kg == pytest.approx(10.0)
    masses = []
    for _ in range(850):
        x = plant.step(u)
        masses.append(plant.mass_kg)
    t_empty = 40.0 * G0 * 0.2 / 1.0
    assert plant.empty_at_s == pytest.approx(t_empty, abs=plant.physics_dt + 1e-9)
    assert plant.propellant_left_kg == 0.0 and plant.mass_kg == pytest.approx(9.8, abs=1e-12)
    assert plant.impulse_Ns == pytest.approx(40.0 * G0 * 0.2, rel=1e-12)
    assert plant.propellant_kg == pytest.approx(0.2, rel=1e-12)
    dv = 40.0 * G0 * np.log(10.0 / 9.8)
    assert x[7] == pytest.approx(dv, abs=1e-6)
    assert abs(x[7] - 40.0 * G0 * 0.2 / 10.0) > 0.07  # not the constant-mass answer
    assert np.all(np.diff(masses) <= 0)
    # empty: no thrust, the velocity stays
    assert np.all(plant.applied_forces == 0)
    v_before = x[7:10].copy()
    x = plant.step(np.full(12, 0.5))
    assert np.allclose(x[7:10], v_before, atol=1e-12) and np.all(plant.mean_forces == 0)
    # reset refills the tank
    plant.reset(np.r_[0.0, 0, 0, 0, 0, 0, 1, np.zeros(6)])
    assert plant.propellant_left_kg == 0.2 and plant.mass_kg == pytest.approx(10.0) and plant.empty_at_s is None


def test_without_a_tank_propellant_is_not_modelled(plant):
    assert plant.propellant_left_kg is None
    m0 = plant.mass_kg
    u = np.zeros(12)
    u[[0, 1]] = 0.5
    for _ in range(20):
        plant.step(u)
    assert plant.mass_kg == m0 and plant.propellant_left_kg is None and plant.empty_at_s is None
