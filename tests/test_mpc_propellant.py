"""The controller's mass follows the propellant it counts as burned (issue 12 item 4): every
command it sent or observed, a thruster identified stuck on at its identified force; the nominal,
planning and identification models are rebuilt with the mass that leaves (to MASS_FOLLOW_TOL).
Flown on the plain reference dynamics with a plant that burns its own tank."""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest
from _helpers import ball_mission

from qpmpc import dynamics_reference as ref
from qpmpc import mpc as mpc_mod
from qpmpc.dynamics import Dynamics, RigidBodyModel
from qpmpc.mpc import MASS_FOLLOW_TOL, LingerMPC, MPCSettings
from qpmpc.vehicle import G0
from sim.bench import start_state

DT = 0.1


@pytest.fixture(scope="module")
def short_mission(ref_vehicle):
    """A sphere station (radius 1 m) and two points 0.6 m apart, arrival at t = 8 s."""
    return ball_mission(ref_vehicle, [(0.0, 0.0, [3.0, 0.0, 0.0]), (8.0, 0.0, [3.0, 0.6, 0.0])], name="short")


class BurningPlant:
    """The reference dynamics whose mass falls with the thrust it delivers (the tank at the centre
    of mass, as sim/plant.py has it), with thrusters stuck on from ``onset``."""

    def __init__(self, vehicle, *, on=(), onset=0.0):
        self.vehicle = vehicle
        self.f_max = np.asarray(vehicle.f_max, dtype=float)
        self.on, self.onset = list(on), float(onset)
        self.left = float(vehicle.propellant_mass)
        self.burn_per_Ns = 1.0 / (vehicle.isp * G0)
        self.empty_at = None

    @property
    def mass(self) -> float:
        return self.vehicle.mass - self.vehicle.propellant_mass + self.left

    def step(self, x, u, t):
        u = np.clip(np.array(u, dtype=float), 0.0, self.f_max)
        if t >= self.onset:
            u[self.on] = self.f_max[self.on]
        need = float(u.sum()) * DT * self.burn_per_Ns
        if need > self.left:  # what is left, in proportion; an empty tank gives no thrust
            u *= self.left / need
            if self.empty_at is None:
                self.empty_at = t
        m = RigidBodyModel.from_vehicle(self.vehicle)
        dyn = Dynamics(RigidBodyModel(self.mass, np.asarray(m.inertia), m.allocation), DT)
        self.left = max(self.left - float(u.sum()) * DT * self.burn_per_Ns, 0.0)
        return ref.linearize(dyn, x, u, DT)[0]


def test_the_models_mass_follows_the_commands_observed(short_mission):
    ctrl = LingerMPC(short_mission, 10.0, MPCSettings(horizon=10))
    veh = short_mission.vehicle
    x = start_state(short_mission)
    u = np.zeros(veh.n_thrusters)
    u[[0, 2]] = 0.5  # an opposite pair: 1 N of thrust, no net wrench (the vehicle stays put)
    n = 600
    for k in range(n + 1):
        ctrl.observe(x, DT * k, u)
    want = (n * DT) * 1.0 / (veh.isp * G0)  # 60 s at 1 N: 0.153 kg
    assert ctrl.propellant_used_kg == pytest.approx(want, rel=1e-9)
    assert abs(ctrl.dyn.model.mass - (veh.mass - want)) <= MASS_FOLLOW_TOL * veh.mass
    assert ctrl.dyn.model.mass < veh.mass - 0.1  # it did move (0.15 kg)
    assert ctrl.estimator.dyn is ctrl.dyn and ctrl.estimator.identifier.mass == ctrl.dyn.model.mass
    assert ctrl.plan_dyn is ctrl.dyn and ctrl.traj.dyn is ctrl.plan_dyn  # nominal: one model
    assert np.allclose(ctrl.dyn.model.inertia, veh.inertia)  # the tank is at the centre of mass
    # never more than the tank holds
    for k in range(n + 1, 4 * n):
        ctrl.observe(x, DT * k, u)
    assert ctrl.propellant_used_kg == pytest.approx(veh.propellant_mass)
    assert abs(ctrl.dyn.model.mass - (veh.mass - veh.propellant_mass)) <= MASS_FOLLOW_TOL * veh.mass
    # a reset is a new controller's full tank
    ctrl.reset()
    assert ctrl.propellant_used_kg == 0.0 and ctrl.dyn.model.mass == veh.mass
    assert ctrl.estimator.identifier.mass == veh.mass


def test_without_a_tank_the_mass_stays_the_vehicles(short_mission):
    veh = dataclasses.replace(short_mission.vehicle, propellant_mass=None)
    m = dataclasses.replace(short_mission, vehicle=veh)
    ctrl = LingerMPC(m, 10.0, MPCSettings(horizon=10))
    x = start_state(m)
    u = np.full(veh.n_thrusters, 0.5)
    for k in range(200):
        ctrl.observe(x, DT * k, u)
    assert ctrl.propellant_used_kg is None and ctrl.dyn.model.mass == veh.mass


@pytest.mark.parametrize("follow", [True, False])
def test_a_stuck_on_thruster_is_counted_at_its_identified_force(short_mission, monkeypatch, follow):
    # Thruster 7 stuck on from 1 s, fought by its canceller, for 60 s at the second point: 1 N
    # burning, 0.15 kg (1.5 % of the mass). The count follows the plant's tank to a few grams,
    # and with the mass following the models the plant's mass (without: 1.5 % heavier).
    if not follow:
        monkeypatch.setattr(mpc_mod, "MASS_FOLLOW_TOL", np.inf)
    ctrl = LingerMPC(short_mission, 10.0, MPCSettings(horizon=10))
    plant = BurningPlant(short_mission.vehicle, on=[7], onset=1.0)
    x = start_state(short_mission)
    tank = plant.left
    canceller = 5  # the thruster whose wrench is most opposite to 7's (tests/test_mpc_fault_planning.py)
    M = np.asarray(short_mission.vehicle.allocation)
    c = M / np.linalg.norm(M, axis=0)
    assert int(np.argmin(c.T @ c[:, 7])) == canceller
    for k in range(700):
        out = ctrl.step(x, DT * k)
        x = plant.step(x, out.u, DT * k)
        assert canceller not in ctrl.believed_failed, k
    burned = tank - plant.left
    assert burned > 0.14
    assert ctrl.fault_estimate.get("7") == "on" and 7 not in ctrl.believed_failed
    assert ctrl.propellant_used_kg == pytest.approx(burned, rel=0.03)
    if follow:
        assert abs(ctrl.dyn.model.mass - plant.mass) <= 1.5 * MASS_FOLLOW_TOL * plant.mass
    else:
        assert ctrl.dyn.model.mass == short_mission.vehicle.mass


@pytest.mark.parametrize("mode", ["linger", "flyby"])
@pytest.mark.parametrize("reserve", [True, False])
def test_with_a_small_tank_the_controller_flies_no_faster_than_it_can_stop(short_mission, monkeypatch, mode, reserve):
    # A 4 g tank (1.6 N s) and a 6 m leg to fly in 40 s: not enough to fly it at the schedule's
    # speed. No monitor: the controller's speed cap (RESERVE_SPEED_MARGIN x the reserve of a stop
    # fits in what its count leaves) keeps it at ~0.03 m/s, it flies on slow and never runs dry.
    # Without the reserve (disabled here, and the cap with it) it flies until the tank is dry and
    # coasts on at speed.
    from qpmpc.flyby import FlybyMPC, FlybySettings
    from qpmpc.mission import Mode

    if not reserve:
        monkeypatch.setattr(mpc_mod, "RESERVE_TANK_FRACTION", -10.0)
    veh = dataclasses.replace(short_mission.vehicle, propellant_mass=0.004)
    m = ball_mission(veh, [(0.0, 0.0, [3.0, 0.0, 0.0]), (40.0, 0.0, [3.0, 6.0, 0.0])], name="long", mode=Mode(mode))
    if mode == "linger":
        ctrl = LingerMPC(m, 10.0, MPCSettings(horizon=10))
    else:
        ctrl = FlybyMPC(m, 10.0, FlybySettings(horizon=10))
    plant = BurningPlant(veh)
    x = start_state(m)
    X, caps = [], []
    for k in range(400):
        out = ctrl.step(x, DT * k)
        x = plant.step(x, out.u, DT * k)
        X.append(x)
        caps.append(ctrl.speed_cap)
    X = np.array(X)
    speed = np.linalg.norm(X[:, 7:10], axis=1)
    if not reserve:  # the case the reserve is for: dry, then coasting at speed (past the point)
        # (after the tank is dry the identification reads the missing thrust as faults and its
        # count is at 0: the reserve may latch then, which stops nothing)
        assert plant.empty_at is not None and (ctrl.reserve_at is None or ctrl.reserve_at > plant.empty_at)
        assert np.min(speed[int(round(plant.empty_at / DT)):]) > 0.03
        return
    assert plant.empty_at is None and plant.left > 0.001  # a quarter of the tank left
    assert caps[0] < 0.05 < m.limits.v_max  # the cap binds from the start ...
    assert np.all(np.diff(caps) <= 1e-12)  # ... and only falls as the count does
    assert np.max(speed) <= caps[0] + 0.002
    assert X[-1, 1] > 1.0  # flying on, slowly


@pytest.mark.parametrize("fixed", [True, False])
def test_a_stuck_on_thruster_that_empties_the_tank_leaves_the_vehicle_at_rest(short_mission, monkeypatch, fixed):
    # Thruster 7 stuck on from 1 s and a 200 g tank (78 N s): the stuck-on thruster and its
    # canceller burn 1 N, so the tank runs dry whatever the controller does. No monitor: the
    # controller's reserve must be reached, and the stop done, while there is propellant, so the
    # vehicle is at rest when nothing gives thrust any more. Without the speed cap and with the
    # stuck-on force counted alone in the stop's propellant (``fixed=False``: the controller of
    # session 24, with the 60 s hold of session 25) the reserve is reached at 44.9 s at speed and
    # the vehicle drifts at 0.012 m/s after the tank runs dry; with them it is reached at 17.1 s,
    # slow, and the drift after is 0.0045 m/s. That drift is along y, thruster 7's own axis: its
    # canceller (5) is at its limit, so no untilted thrust brakes along y and the hold's planner
    # does not find the turn that would (the coupled-turn gap, docs/recovery.md "Limits").
    # On the Gateway, thrusters 7 and 9 stuck on at 20 s drifted into the station at 0.10 m/s
    # before (benchmarks/identify_sweep.py, monitor off; 0.002 m/s and at rest now). Flyby, as
    # there: the linger controller spins this vehicle up to w_max (0.1 rad/s) about z from 4 s
    # and its hold on the reserve never stops it (it drifts off as the tank runs dry); noticed in
    # session 25, not fixed (docs/recovery.md, "Limits").
    from qpmpc.flyby import FlybyMPC, FlybySettings
    from qpmpc.mission import Mode

    mode = "flyby"

    if not fixed:
        monkeypatch.setattr(mpc_mod, "RESERVE_SPEED_MARGIN", 1e-9)
        monkeypatch.setattr(mpc_mod.SequentialMPC, "cancel_thrust_n", lambda self: 0.0)
    veh = dataclasses.replace(short_mission.vehicle, propellant_mass=0.2)
    m = ball_mission(veh, [(0.0, 0.0, [3.0, 0.0, 0.0]), (40.0, 0.0, [3.0, 6.0, 0.0])], name="long", mode=Mode(mode))
    ctrl = FlybyMPC(m, 10.0, FlybySettings(horizon=10))
    plant = BurningPlant(veh, on=[7], onset=1.0)
    x = start_state(m)
    X, est, cancel = [], [], []
    for k in range(850):
        out = ctrl.step(x, DT * k)
        x = plant.step(x, out.u, DT * k)
        X.append(x)
        est.append(dict(ctrl.fault_estimate))
        cancel.append(ctrl.cancel_thrust_n())
    X = np.array(X)
    speed = np.linalg.norm(X[:, 7:10], axis=1)
    assert plant.empty_at is not None
    dry = int(round(plant.empty_at / DT))
    assert est[dry - 1] == {"7": "on"}  # the estimate the stop had
    assert ctrl.reserve_at is not None and plant.empty_at is not None and ctrl.reserve_at < plant.empty_at
    if fixed:  # thruster 5, opposite 7, cancels it (the LP over the usable thrusters)
        assert cancel[dry - 1] == pytest.approx(0.5, abs=0.05)
        assert ctrl.reserve_at < 25.0
        assert np.max(speed[dry:]) < 0.006
    else:
        assert ctrl.reserve_at > 35.0
        assert np.max(speed[dry:]) > 0.009
