"""The MPC plans with what it identified (issue 12 item 2), flown on the plain reference dynamics
(qpmpc/dynamics_reference.py) with the fault applied to the command: a stuck-on thruster is a
known, fixed input (its canceller is never masked), a scaled thruster's column of B carries the
scale (the command it sends delivers what it planned, never above f_max), and the identified mass
is the plan's mass."""

from __future__ import annotations

import numpy as np
import pytest
from _helpers import ball_mission

from qpmpc import dynamics_reference as ref
from qpmpc.dynamics import Dynamics, RigidBodyModel
from qpmpc.mission import InspectionPoint, Mission
from qpmpc.mpc import LingerMPC, MPCSettings
from sim.bench import start_state

DT = 0.1


@pytest.fixture(scope="module")
def short_mission(ref_vehicle):
    """A sphere station (radius 1 m) and two points 0.6 m apart, arrival at t = 8 s."""
    return ball_mission(ref_vehicle, [(0.0, 0.0, [3.0, 0.0, 0.0]), (8.0, 0.0, [3.0, 0.6, 0.0])], name="short")


class RefPlant:
    """The reference dynamics with a fault on the command (and optionally another mass/inertia)."""

    def __init__(self, vehicle, *, mass_scale=1.0, inertia_scale=1.0, off=(), on=(), scale=None, onset=0.0):
        m = RigidBodyModel.from_vehicle(vehicle)
        self.dyn = Dynamics(RigidBodyModel(m.mass * mass_scale, np.asarray(m.inertia) * inertia_scale, m.allocation), DT)
        self.f_max = np.asarray(vehicle.f_max, dtype=float)
        self.off, self.on, self.scale, self.onset = list(off), list(on), scale or {}, onset

    def delivered(self, u, t):
        u = np.array(u, dtype=float)
        if t >= self.onset:
            for j, s in self.scale.items():
                u[j] *= s
            u[self.off] = 0.0
            u[self.on] = self.f_max[self.on]
        return u

    def step(self, x, u, t):
        return ref.linearize(self.dyn, x, self.delivered(u, t), DT)[0]


def _canceller(M, j):
    """The thruster whose wrench is most opposite to thruster j's."""
    c = M / np.linalg.norm(M, axis=0)
    return int(np.argmin(c.T @ c[:, j]))


def _leg_along(mission, direction):
    """The short mission with its second point 0.6 m along ``direction`` from the first."""
    p0, p1 = mission.points
    q = InspectionPoint(p1.t, p1.t_l, p0.r + 0.6 * np.asarray(direction, dtype=float), p1.q, p1.r_in)
    return Mission(mission.name, mission.mode, (p0, q), mission.station, mission.vehicle, mission.limits)


@pytest.mark.parametrize("j", [7, 0, 3])
def test_a_stuck_on_thruster_is_a_known_fixed_input_and_its_canceller_is_used(short_mission, j):
    """Thruster j stuck on (0.5 N) from 1 s, on a leg across its push (along it, the canceller at
    full thrust leaves no zero-torque push against j: the vehicle could not brake)."""
    M0 = np.asarray(RigidBodyModel.from_vehicle(short_mission.vehicle).allocation)
    assert M0[2, j] == 0.0
    short_mission = _leg_along(short_mission, [0.0, 0.0, 1.0])
    ctrl = LingerMPC(short_mission, 10.0, MPCSettings(horizon=10))
    M = np.asarray(ctrl.dyn.model.allocation)
    k_c = _canceller(M, j)
    plant = RefPlant(short_mission.vehicle, on=[j], onset=1.0)
    x = start_state(short_mission)
    found = None
    canceller_used = 0.0
    for k in range(140):
        t = DT * k
        out = ctrl.step(x, t)
        assert out.info.believed_failed == (), (k, out.info.believed_failed)
        assert np.all(out.u >= 0.0) and np.all(out.u <= ctrl.f_max + 1e-12)
        x_next = plant.step(x, out.u, t)
        if ctrl.fault_estimate == {str(j): "on"}:
            found = k if found is None else found
            F = ctrl.stuck_on_force[j]
            # planned as its identified force at every stage, never commanded
            np.testing.assert_allclose(out.plan.inputs[:, j], F, atol=1e-9)
            assert out.u[j] == 0.0
            canceller_used += out.u[k_c]
            r0, _ = ctrl.rows["thrust"]
            rows = r0 + np.arange(ctrl.N) * ctrl.nuu + j
            np.testing.assert_allclose(ctrl.qp.l[rows], ctrl.qp.u[rows])   # a fixed input
            # the plan's model (its first input, j at F) predicts what the vehicle does
            pred = ctrl.plan_dyn.step(x, out.plan.inputs[0], DT)
            blind = ctrl.dyn.step(x, out.u, DT)
            assert np.linalg.norm(pred[7:13] - x_next[7:13]) < 1e-3 * np.linalg.norm(blind[7:13] - x_next[7:13])
        x = x_next
    assert found is not None and found <= 14, found
    assert ctrl.stuck_on_force[j] == pytest.approx(ctrl.f_max[j], rel=0.1)
    assert not ctrl.inferred_failed.any() and ctrl.health[k_c]
    assert canceller_used > 1.0          # the canceller holds the wrench off
    # it still flies the leg and holds at its end (the kick before the fault was named pushed it
    # along j, which it cannot push back against at this attitude: only across j is checked)
    goal = short_mission.points[1].r
    assert abs(x[2] - goal[2]) < 0.05 and abs(x[9]) < 0.01


def _along_leg_thruster(ctrl):
    M = np.asarray(ctrl.dyn.model.allocation)
    return int(np.argmax(M[1]))   # pushes along +y in the body frame (the leg's direction)


def test_a_scaled_thruster_is_planned_through_its_column_of_b(short_mission):
    ctrl = LingerMPC(short_mission, 10.0, MPCSettings(horizon=10))
    j = _along_leg_thruster(ctrl)
    plant = RefPlant(short_mission.vehicle, scale={j: 0.5})
    x = start_state(short_mission)
    checked = 0
    for k in range(120):
        t = DT * k
        out = ctrl.step(x, t)
        assert np.all(out.u <= ctrl.f_max + 1e-12) and np.all(out.u >= 0.0)
        x_next = plant.step(x, out.u, t)
        if ctrl.thrust_scale[j] != 1.0 and out.u[j] > 0.05:
            # what the plan's model predicts for the command it sends is what the vehicle does
            pred = ctrl.plan_dyn.step(x, out.u, DT)
            nominal = ctrl.dyn.step(x, out.u, DT)
            err_plan = np.linalg.norm(pred[7:13] - x_next[7:13])
            err_nom = np.linalg.norm(nominal[7:13] - x_next[7:13])
            assert err_plan < 0.05 * err_nom, (err_plan, err_nom)
            checked += 1
        x = x_next
    assert ctrl.fault_estimate.get(str(j), "").startswith("scale:"), ctrl.fault_estimate
    assert ctrl.thrust_scale[j] == pytest.approx(0.5, abs=0.03)
    np.testing.assert_allclose(ctrl.plan_dyn.MF_m[:, j], ctrl.thrust_scale[j] * ctrl.dyn.MF_m[:, j])
    assert ctrl.believed_failed == ()
    assert checked >= 3
    assert np.linalg.norm(x[0:3] - short_mission.points[1].r) < 0.03


def test_the_identified_mass_is_the_plans_mass(short_mission):
    ctrl = LingerMPC(short_mission, 10.0, MPCSettings(horizon=10))
    plant = RefPlant(short_mission.vehicle, mass_scale=1.4)
    x = start_state(short_mission)
    for k in range(120):
        out = ctrl.step(x, DT * k)
        x = plant.step(x, out.u, DT * k)
    v = ctrl.estimator.vehicle_estimate()
    assert "mass_scale" in v and v["mass_scale"].value == pytest.approx(1.4, rel=0.05)
    assert ctrl.mass_scale == pytest.approx(v["mass_scale"].value, rel=0.03)
    assert ctrl.plan_dyn.model.mass == pytest.approx(ctrl.dyn.model.mass * ctrl.mass_scale)
    assert ctrl.fault_estimate == {} and ctrl.believed_failed == ()
    assert np.linalg.norm(x[0:3] - short_mission.points[1].r) < 0.03


def test_nominal_flight_keeps_the_nominal_model(short_mission):
    ctrl = LingerMPC(short_mission, 10.0, MPCSettings(horizon=10))
    plant = RefPlant(short_mission.vehicle)
    x = start_state(short_mission)
    for k in range(100):
        out = ctrl.step(x, DT * k)
        x = plant.step(x, out.u, DT * k)
    assert ctrl.plan_dyn is ctrl.dyn and not ctrl.degraded
    assert np.all(ctrl.stuck_on_force == 0.0) and np.all(ctrl.thrust_scale == 1.0)
