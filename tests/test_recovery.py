"""Recovery (issue 12 items 3-4, issue 13's residual): the monitor's resume, the identified health
it takes, the propellant estimate and bingo, the noise-aware residual, the certification's own
models (safety.reach) and the supervisor's state machine. RK4 plant, no MuJoCo; the controller is
a small local stand-in with the interface the supervisor uses (observe, needs_excitation,
estimator, set_limits, resume)."""

import math
from dataclasses import replace
from types import SimpleNamespace

import numpy as np
import pytest

from qpmpc.builders import reference_vehicle
from qpmpc.dynamics import Dynamics, RigidBodyModel
from qpmpc.identify import Estimate
from qpmpc.station import Body, Box, Station, enclosing_ellipsoid
from qpmpc.vehicle import G0
from safety import margins
from safety.monitor import Monitor
from safety.reach import braking, stop_models, thrust_cost
from safety.recovery import RecoverySupervisor, route_impulse

DT = 0.1
SUB = 5
ID = np.array([0, 0, 0, 1.0])


def _vehicle(propellant=None):
    """The reference inspector (qpmpc.builders), with ``propellant`` kg in its tank (None: not modelled)."""
    return replace(reference_vehicle(), propellant_mass=propellant, camera=None)


@pytest.fixture(scope="module")
def vehicle():
    return _vehicle()


@pytest.fixture(scope="module")
def station():
    box = Box(np.array([0.2, 6.0, 6.0]))
    c = np.array([8.0, 0.0, 0.0])
    return Station("wall", (Body("wall", box, c, ID, enclosing_ellipsoid(box, c, ID, 0.3)),))


def _mask(*off):
    m = np.ones(12, bool)
    m[list(off)] = False
    return m


def _state(r=(0, 0, 0), v=(0, 0, 0), w=(0, 0, 0)):
    return np.r_[r, ID, v, w].astype(float)


POINTS = [SimpleNamespace(r=np.array([0.0, 0.0, 0.0]), r_in=1.0, t_l=0.0),
          SimpleNamespace(r=np.array([4.0, 0.0, 0.0]), r_in=1.0, t_l=0.0),
          SimpleNamespace(r=np.array([4.0, 4.0, 0.0]), r_in=1.0, t_l=0.0)]


def _monitor(vehicle, station, **kw):
    return Monitor(station, vehicle, DT, keep_in=[(p.r, p.r_in) for p in POINTS], check_deadline=False, **kw)


# ---- the certification's models (safety.reach) ------------------------------------------------------

def test_thrust_cost_of_a_healthy_and_a_stuck_on_vehicle(vehicle):
    c = thrust_cost(vehicle)
    assert c.per_impulse == pytest.approx(math.sqrt(3.0), rel=1e-6)  # the cube diagonal
    assert c.hold_thrust == 0.0
    # T3 stuck on: T3 itself (0.5 N) plus T1 cancelling it (0.5 N), every second at rest
    on = np.zeros(12, bool)
    on[3] = True
    s = thrust_cost(vehicle, _mask(3), on)
    assert s.hold_thrust == pytest.approx(1.0, abs=1e-6)
    assert math.isfinite(s.per_impulse) and s.per_impulse >= c.per_impulse


def test_stop_models_bound_the_monitors_braking_and_allow_coupled_turns(vehicle):
    lat = DT
    ms = stop_models(vehicle, rate=0.15)
    assert ms is not None and len(ms) == 74
    for m in ms[::7]:
        for v in (0.05, 0.2):
            b = braking(vehicle, np.r_[0, 0, 0, ID, v * m.direction, 0, 0, 0], lat, axis_turns=True)
            assert m.distance(v, lat) >= b.distance - 1e-9
        assert m.distance(m.speed_for(0.9, lat), lat) == pytest.approx(0.9, rel=1e-9)
    # 0, 2, 7, 9 off: no clean torque at all, so the monitor's model finds no stop in most
    # directions; physics still allows one after a turn with coupled thrusters
    h = _mask(0, 2, 7, 9)
    ms4 = stop_models(vehicle, h, rate=0.15)
    assert ms4 is not None and "coupled_turn" in {m.strategy for m in ms4}
    x = np.r_[0, 0, 0, ID, 0.1, 0.0, 0.0, 0, 0, 0]
    assert braking(vehicle, x, lat, h).strategy == "none"
    b = braking(vehicle, x, lat, h, coupled_turns=True, rate_limit=0.15)
    assert b.strategy == "coupled_turn" and math.isfinite(b.distance)
    v4 = min(m.speed_for(0.9, lat) for m in ms4)
    assert 0.03 < v4 < min(m.speed_for(0.9, lat) for m in ms)  # degraded, not nothing


def test_route_impulse_counts_every_remaining_leg_and_a_stuck_on_burn(vehicle):
    r = route_impulse(vehicle, POINTS, np.array([1.0, 0.0, 0.0]), 0.1, 0.15, None, None)
    assert r["legs"] == 2 and r["length_m"] == pytest.approx(7.0)
    trans = 2 * 2 * 10.0 * 0.1 * math.sqrt(3.0)
    att = 2 * 2 * 0.2104 * 0.15 / 0.12
    assert r["impulse_Ns"] == pytest.approx(margins.RECOVERY_ROUTE_FACTOR * (trans + att), rel=1e-6)
    on = np.zeros(12, bool)
    on[3] = True
    s = route_impulse(vehicle, POINTS, np.array([1.0, 0.0, 0.0]), 0.1, 0.15, _mask(3), on)
    assert s["impulse_Ns"] >= 1.0 * s["time_s"]  # the stuck-on thruster and its canceller, all along
    end = route_impulse(vehicle, POINTS, POINTS[-1].r, 0.1, 0.15, None, None)
    assert end["impulse_Ns"] == 0.0 and end["legs"] == 0


# ---- the monitor: resume, identified health, propellant, noise ---------------------------------------

def _hold_loop(mon, x, steps, t0=0.0, u_prev=None, plant_stuck=(), plant_off=(), vehicle=None):
    plant = Dynamics(RigidBodyModel.from_vehicle(vehicle), DT / SUB)
    for k in range(steps):
        t = t0 + k * DT
        v = mon.check(t, x, None, None, u_prev)
        u = mon.command(x) if mon.latched else np.zeros(12)
        ua = u.copy()
        ua[list(plant_off)] = 0.0
        ua[list(plant_stuck)] = vehicle.f_max[list(plant_stuck)]
        for _ in range(SUB):
            x = plant.step(x, ua)
        u_prev = u
    return x, u_prev, v


def test_resume_clears_the_latch_keeps_events_and_can_latch_again(vehicle, station):
    mon = _monitor(vehicle, station)
    # T3 stuck on: the residual latches and names it
    x, u_prev, v = _hold_loop(mon, _state(), 60, plant_stuck=(3,), vehicle=vehicle)
    assert mon.latched and mon.trigger.reason == "residual" and mon.suspected == {3: "on"}
    n_events = len(mon.events)
    mon.resume(6.0, {"3": "on"})
    assert not mon.latched and mon.trigger is None and mon.suspected == {}
    assert len(mon.events) == n_events and len(mon.triggers) == 1 and mon.resumes == [6.0]
    # the identified health is the monitor's now: T3 left out of reachability, compensated by the fallback
    assert not mon.healthy_mask[3] and mon.stuck_on_mask[3]
    # ... and its force is in the residual's prediction: a vehicle that does not fight it drifts
    # exactly as predicted, so no residual trigger (before the resume it latched within 3 steps)
    u = np.zeros(12)
    u[1] = vehicle.f_max[1]  # the canceller, as a controller that knows T3 would command
    plant = Dynamics(RigidBodyModel.from_vehicle(vehicle), DT / SUB)
    for k in range(20):
        v = mon.check(6.0 + k * DT, x, None, None, u if k else u_prev)
        assert v.ok, v
        ua = u.copy()
        ua[3] = vehicle.f_max[3]
        for _ in range(SUB):
            x = plant.step(x, ua)
    # a second fault after the resume latches it again
    for k in range(20, 40):
        v = mon.check(6.0 + k * DT, x, None, None, u)
        if not v.ok:
            break
        ua = u.copy()
        ua[3] = vehicle.f_max[3]
        ua[1] = 0.0  # T1 stops working
        for _ in range(SUB):
            x = plant.step(x, ua)
    assert mon.latched and mon.trigger.reason == "residual" and len(mon.triggers) == 2
    assert mon.suspected.get(1) == "off"
    with pytest.raises(ValueError, match=r"faults\['x'\]"):
        mon.resume(10.0, {"x": "off"})
    with pytest.raises(ValueError, match=r"faults\[3\]"):
        mon.resume(10.0, {3: "broken"})
    mon.reset()
    with pytest.raises(RuntimeError, match="not latched"):
        mon.resume(10.0, {})


def test_the_propellant_estimate_counts_the_commands_sent_and_bingo_latches(station):
    tank = 0.02  # kg: 7.8 N s
    veh = _vehicle(tank)
    mon = _monitor(veh, station)
    u = np.zeros(12)
    u[[0, 1]] = 0.2  # 0.4 N in +x: the estimate counts it all
    x = _state()
    t_bingo = None
    plant = Dynamics(RigidBodyModel.from_vehicle(veh), DT / SUB)
    for k in range(400):
        v = mon.check(k * DT, x, None, None, u if k else None)
        if not v.ok:
            t_bingo = k * DT
            break
        for _ in range(SUB):
            x = plant.step(x, u)
    used = 0.4 * (k * DT)
    assert mon.propellant_left_kg == pytest.approx(tank - used / (veh.isp * G0), rel=1e-9)
    assert t_bingo is not None and v.reason == "bingo"
    # it latched at the reserve, not at empty: a hold for BINGO_HOLD_S and the margin were left
    reserve = mon.propellant_reserve_kg(0.0)
    assert reserve == pytest.approx((margins.BINGO_HOLD_THRUST_N * margins.BINGO_HOLD_S) / (veh.isp * G0)
                                    + margins.BINGO_MARGIN_FRACTION * tank)
    speed = float(np.linalg.norm(x[7:10]))
    at_latch = mon.propellant_reserve_kg(speed)
    assert at_latch == pytest.approx(reserve + veh.mass * speed * math.sqrt(3.0) / (veh.isp * G0), rel=1e-6)
    # the gap closes by one step's use plus one step's growth of the stop's share (0.04 m/s^2)
    step = (0.4 * DT + veh.mass * 0.04 * DT * math.sqrt(3.0)) / (veh.isp * G0)
    assert at_latch - 1.01 * step < mon.propellant_left_kg <= at_latch
    assert v.figures["bingo_reserve_kg"] == pytest.approx(at_latch)
    # an untracked tank never latches on bingo
    mon2 = _monitor(_vehicle(None), station)
    x = _state()
    for k in range(120):  # as far as the first monitor latched on bingo (and inside the tube)
        assert mon2.check(k * DT, x, None, None, u if k else None).ok
        for _ in range(SUB):
            x = plant.step(x, u)
    assert mon2.propellant_left_kg is None


NAV = (0.002, 0.0005, 0.001, 0.0002)  # the campaign's navigation noise: 2 mm, 0.5 mm/s, 1 mrad, 0.2 mrad/s


def _noisy_flight(vehicle, station, nav_noise, *, stuck=(), steps=150, seed=3):
    """A slow coast, the true state seen through white noise of ``NAV``: (latch step, reason)."""
    rng = np.random.default_rng(seed)
    plant = Dynamics(RigidBodyModel.from_vehicle(vehicle), DT / SUB)
    mon = _monitor(vehicle, station, nav_noise=nav_noise)
    x = _state(v=(0.05, 0.0, 0.0))
    sig = np.repeat(NAV, 3)
    u_prev = None
    for k in range(steps):
        e = sig * rng.standard_normal(12)
        from qpmpc.rotation import quat_exp, quat_mul

        q = quat_mul(x[3:7], quat_exp(e[6:9]))
        xm = np.r_[x[0:3] + e[0:3], q / np.linalg.norm(q), x[7:10] + e[3:6], x[10:13] + e[9:12]]
        v = mon.check(k * DT, xm, None, None, u_prev)
        if not v.ok:
            return k, v.reason, mon
        u = np.zeros(12)
        u[[0, 1]] = 0.02  # a gentle push, as a flyby cruising
        ua = u.copy()
        ua[list(stuck)] = vehicle.f_max[list(stuck)] if k >= 20 else ua[list(stuck)]
        for _ in range(SUB):
            x = plant.step(x, ua)
        u_prev = u
    return None, None, mon


def test_the_residual_threshold_follows_the_stated_navigation_noise(vehicle, station):
    # without being told, 2 mm / 0.5 mm/s noise trips the residual (issue 13's dispersions)
    k, reason, _ = _noisy_flight(vehicle, station, None)
    assert reason == "residual" and k < 20
    # told the noise: a nominal flight does not latch
    k, reason, mon = _noisy_flight(vehicle, station, NAV)
    assert reason is None, (k, reason)
    thr = mon.isolator.thresholds(DT, 0.0, 0.0)
    assert thr[2] == pytest.approx(DT * margins.RESIDUAL_ACCEL_MPS2 + 5.0 * math.sqrt(2) * NAV[1])
    # ... and a real stuck-on thruster still latches it, and is named
    k, reason, mon = _noisy_flight(vehicle, station, NAV, stuck=(6,))
    assert reason == "residual" and 20 <= k <= 20 + margins.RESIDUAL_CONSECUTIVE + 2
    assert mon.suspected == {6: "on"}
    with pytest.raises(ValueError, match="nav_noise"):
        _monitor(vehicle, station, nav_noise=(0.1, -1.0, 0, 0))


# ---- the supervisor ---------------------------------------------------------------------------------

class Controller:
    """A stand-in with the interface the supervisor uses: it 'identifies' what it is told to,
    lists the thrusters it has not seen commanded as needing excitation, and records calls."""

    def __init__(self, faults, unseen=()):
        self._faults = dict(faults)
        self.unseen = set(unseen)
        self.observed = []
        self.limits = None
        self.resumed = None
        outer = self

        class _Est:
            def estimate(self):
                return {j: Estimate(k, 0.0 if k == "off" else 0.5, 1.0) for j, k in outer._faults.items()}

            def fault_estimate(self):
                return {str(j): k for j, k in outer._faults.items()}

        self.estimator = _Est()

    def observe(self, x, t, u_sent):
        self.observed.append((float(t), np.array(u_sent)))
        self.unseen -= {int(j) for j in np.flatnonzero(np.asarray(u_sent) > 0.2)}  # a pulse shows it

    def needs_excitation(self):
        m = np.zeros(12, bool)
        m[list(self.unseen)] = True
        return m

    def set_limits(self, v_max=None, w_max=None):
        self.limits = (v_max, w_max)

    def resume(self, x, t):
        self.resumed = float(t)


def _mission(v_max=0.3, w_max=0.15):
    return SimpleNamespace(points=POINTS, limits=SimpleNamespace(v_max=v_max, w_max=w_max))


def _supervised(vehicle, station, ctrl, *, plant_off=(), x0=None, seconds=40.0, mon=None):
    """Latch the monitor at t = 0 (a keep-in excursion), then fly the supervisor on the RK4 plant."""
    mon = mon or _monitor(vehicle, station)
    sup = RecoverySupervisor(mon, ctrl, _mission())
    plant = Dynamics(RigidBodyModel.from_vehicle(vehicle), DT / SUB)
    x = _state(r=(1.0, 0.0, 0.0)) if x0 is None else x0
    out = mon.check(0.0, _state(r=(1.0, 2.0, 0.0)), None, None, None)  # 1 m outside the tube
    assert out.reason == "keep_in"
    labels = []
    u_prev = np.zeros(12)
    for k in range(1, int(seconds / DT)):
        t = k * DT
        if sup.begin_step(t, x, u_prev):
            labels.append(sup.label)
            break
        mon.check(t, x, None, None, u_prev)
        u = sup.command(t, x, u_prev)
        labels.append(sup.label)
        ua = u.copy()
        ua[list(plant_off)] = 0.0
        for _ in range(SUB):
            x = plant.step(x, ua)
        u_prev = u
    return sup, mon, labels


def test_supervisor_identifies_excites_certifies_and_resumes(vehicle, station):
    ctrl = Controller({0: "off", 2: "off", 7: "off", 9: "off"}, unseen=(3, 6))
    sup, mon, labels = _supervised(vehicle, station, ctrl, plant_off=(0, 2, 7, 9))
    assert labels[-1] == "resume" and not mon.latched and ctrl.resumed is not None
    assert "identify" in labels and "certify" in labels
    # every held step fed the identification with what was sent, and the unseen thrusters were pulsed
    assert len(ctrl.observed) >= len(labels) - 2 and not ctrl.unseen
    reasons = [e.reason for e in mon.events if e.state is not None]
    assert reasons[:2] == ["recovery_hold", "recovery_identify"]
    assert reasons.count("recovery_excite") == 2 and reasons[-2:] == ["recovery_certified", "recovery_resume"]
    v_max, w_max = ctrl.limits
    cert = sup.certificates[-1]
    assert cert.ok and cert.faults == {"0": "off", "2": "off", "7": "off", "9": "off"}
    assert 0.03 < v_max < 0.3 and w_max <= 0.15  # degraded: the stops must fit the tube's room
    assert cert.figures["stop_room_m"] == pytest.approx(1.0 - margins.STOP_INSIDE_M - margins.RECOVERY_LATERAL_ALLOWANCE_M)
    assert not mon.healthy_mask[[0, 2, 7, 9]].any() and mon.resumes == [sup.resumes[0]]


class _FlybyController(Controller):
    """The stand-in with a flyby controller's ``set_stop_speeds``."""

    stop_speeds = None

    def set_stop_speeds(self, cruise=None, distances=None, speeds=None):
        self.stop_speeds = (cruise, distances, speeds)


def test_the_certificate_hands_a_flyby_controller_the_speeds_its_stops_fit(vehicle, station):
    """The certified v_max is a speed (the stop models are judged at |v|), while set_limits bounds
    each velocity component: a flyby controller also gets v_max as its cruise speed, and an end
    approach whose every speed's stop, by every one of the certificate's stop models, ends
    within its distance short of the last point, out to where the speed is sqrt(3) v_max (there
    the velocity box is the tighter limit)."""
    ctrl = _FlybyController({0: "off", 2: "off", 7: "off", 9: "off"}, unseen=(3, 6))
    sup, mon, labels = _supervised(vehicle, station, ctrl, plant_off=(0, 2, 7, 9))
    assert labels[-1] == "resume"
    cert = sup.certificates[-1]
    cruise, dist, speeds = ctrl.stop_speeds
    assert cruise == cert.v_max == ctrl.limits[0]
    assert (dist, speeds) == cert.end_profile
    assert dist[0] == 0.0 and np.all(np.diff(dist) > 0) and np.all(np.diff(speeds) >= 0)
    assert speeds[-1] == pytest.approx(math.sqrt(3.0) * cert.v_max, rel=1e-6)
    models = stop_models(vehicle, mon.healthy_mask, mon.stuck_on_mask, rate=cert.w_max)
    latency = DT + margins.REACH_EXTRA_LATENCY_S
    for d, v in zip(dist, speeds):
        worst = max(m.distance(float(v), latency) for m in models)
        assert worst <= d + 1e-9
        # and it is the largest such speed: 1 % more and some model's stop no longer fits
        assert d == 0.0 or max(m.distance(1.01 * float(v), latency) for m in models) > d


class _ForgetfulController(Controller):
    """Names ``drop`` and 2 off at the latch, drops ``drop`` after a few held steps (as a partial
    onset step once made the real identification do: the table's four-failure flight certified
    dead thruster 0 healthy) and names it again only when a pulse on it is not seen."""

    def __init__(self, drop, seen_above: float = 0.1):
        super().__init__({drop: "off", 2: "off"})
        self.drop = drop
        self.seen_above = seen_above
        self.pulsed = 0
        self.told_healthy = None

    def observe(self, x, t, u_sent):
        super().observe(x, t, u_sent)
        if len(self.observed) == 3:
            self._faults.pop(self.drop, None)
        if np.asarray(u_sent)[self.drop] > self.seen_above:  # commanded and (in this plant) dead: the residual shows it
            self.pulsed += 1
            self._faults[self.drop] = "off"

    def set_health(self, healthy):
        self.told_healthy = np.array(healthy, dtype=bool)


def test_a_thruster_called_failed_since_the_latch_is_pulsed_before_it_is_certified_healthy(vehicle, station):
    ctrl = _ForgetfulController(3)
    sup, mon, labels = _supervised(vehicle, station, ctrl, plant_off=(3, 2))
    excited = [e.figures["thruster"] for e in mon.events if e.reason == "recovery_excite"]
    assert excited == [3] and ctrl.pulsed >= 1
    cert = sup.certificates[-1]
    assert cert.ok and cert.faults == {"2": "off", "3": "off"} and cert.unverified == ()
    assert labels[-1] == "resume" and ctrl.told_healthy is None


def test_a_doubted_thruster_whose_wrench_nothing_cancels_gets_one_uncancelled_pulse(vehicle, station):
    """Thruster 0's pulse cannot be cancelled with 2 off (2 is its opposite: nothing else gives
    -x force with -y torque). It gets one step of RECOVERY_UNCANCELLED_PULSE_N, the others taking
    out what they can, and the identification sees that it does not fire: certified off as
    identified, not as unverified."""
    ctrl = _ForgetfulController(0)
    sup, mon, labels = _supervised(vehicle, station, ctrl, plant_off=(0, 2))
    assert sup._pulse_for(0) is None
    ex = [e for e in mon.events if e.reason == "recovery_excite"]
    assert [e.figures["thruster"] for e in ex] == [0] and ex[0].figures["uncancelled"] is True
    f = ex[0].figures
    assert f["pulse_N"] == pytest.approx(margins.RECOVERY_UNCANCELLED_PULSE_N)
    # what is left over the step, on 10 kg and the 0.12 m arm: 1.5 mm/s and ~0.01 rad/s
    assert f["residual_dv_mps"] == pytest.approx(0.15 * DT / vehicle.mass, rel=1e-6)
    assert 0.0 < f["residual_dw_radps"] < 0.02
    assert ctrl.pulsed == 1  # one step long
    cert = sup.certificates[-1]
    assert cert.ok and cert.unverified == () and cert.faults == {"0": "off", "2": "off"}
    assert labels[-1] == "resume"


def test_an_uncancelled_pulse_on_a_healthy_thruster_certifies_it(vehicle, station):
    """The same doubt, the thruster healthy in the plant (the controller sees it fire): counted
    healthy, nothing told."""
    ctrl = _ForgetfulController(0, seen_above=10.0)  # never names it again: it fired
    sup, mon, labels = _supervised(vehicle, station, ctrl, plant_off=(2,))
    assert [e.figures["thruster"] for e in mon.events if e.reason == "recovery_excite"] == [0]
    cert = sup.certificates[-1]
    assert cert.ok and cert.unverified == () and cert.faults == {"2": "off"}
    assert 0 in cert.figures["healthy"]


def test_a_dropped_belief_that_no_pulse_can_check_is_certified_off_and_told(vehicle, station, monkeypatch):
    """No pulse at all (here: every body nearer than the excitation clearance): without positive
    evidence the dropped thruster stays off in the certificate, for the monitor and for the plan."""
    monkeypatch.setattr(margins, "RECOVERY_EXCITE_CLEARANCE_M", 1e6)
    ctrl = _ForgetfulController(0)
    sup, mon, labels = _supervised(vehicle, station, ctrl, plant_off=(0, 2))
    assert not [e for e in mon.events if e.reason == "recovery_excite"]
    cert = sup.certificates[-1]
    assert cert.ok and cert.unverified == (0,) and cert.faults == {"0": "off", "2": "off"}
    assert 0 not in cert.figures["healthy"] and cert.figures["unverified_off"] == [0]
    assert labels[-1] == "resume" and not ctrl.told_healthy[0] and ctrl.told_healthy.sum() == 11
    assert not mon.healthy_mask[0]


def test_an_excitation_pulse_is_cancelled_on_a_healthy_vehicle(vehicle, station):
    ctrl = Controller({}, unseen=(3,))
    mon = _monitor(vehicle, station)
    sup = RecoverySupervisor(mon, ctrl, _mission())
    p = sup._pulse_for(3)
    assert p is not None and p[3] == pytest.approx(margins.RECOVERY_PULSE_N)
    assert np.linalg.norm(vehicle.allocation @ p) < 1e-6  # no net force or torque


def test_a_disagreement_about_a_stuck_on_thruster_is_not_certified(vehicle, station):
    ctrl = Controller({})
    mon = _monitor(vehicle, station)
    mon.suspected = {3: "on"}
    sup = RecoverySupervisor(mon, ctrl, _mission())
    cert = sup.certify(1.0, _state(r=(1.0, 0.0, 0.0)))
    assert not cert.ok and "disagreement" in cert.reason


def test_too_little_propellant_for_the_rest_of_the_route_stays_held(station):
    veh = _vehicle(0.02)  # 7.8 N s
    ctrl = Controller({})
    mon = _monitor(veh, station)
    mon.impulse_used_Ns = 6.0  # the vehicle's own count so far
    sup, mon, labels = _supervised(veh, station, ctrl, mon=mon, seconds=30.0)
    assert ctrl.resumed is None and sup.final and mon.latched
    cert = sup.certificates[-1]
    assert not cert.ok and cert.reason.startswith("propellant")
    assert cert.figures["route_propellant_kg"] > cert.figures["propellant_left_est_kg"] - cert.figures["reserve_kg"]
    assert [e.reason for e in mon.events if e.state is not None][-1] == "recovery_held"
    assert labels[-1] == "hold"


def test_no_resume_after_bingo_or_past_the_resume_limit(vehicle, station):
    ctrl = Controller({})
    mon = _monitor(vehicle, station)
    sup = RecoverySupervisor(mon, ctrl, _mission(), max_resumes=0)
    mon.check(0.0, _state(r=(1.0, 2.0, 0.0)), None, None, None)
    sup.command(0.1, _state(r=(1.0, 0.0, 0.0)), np.zeros(12))
    assert sup.final and "resume limit" in mon.events[-1].figures["why"]
    with pytest.raises(ValueError, match="max_resumes"):
        RecoverySupervisor(mon, ctrl, _mission(), max_resumes=-1)


def test_certification_counts_the_vehicles_own_burn_rate(station):
    """The rest of the route needs at least the vehicle's own mean thrust so far times the time
    the rest takes: a degraded vehicle whose corrections burn all along is not certified on the
    start-and-stop model alone."""
    veh = _vehicle(0.3)  # 118 N s
    mon = _monitor(veh, station)
    mon.check(0.0, _state(r=(1.0, 2.0, 0.0)), None, None, None)  # latched (keep_in), t_first = 0
    sup = RecoverySupervisor(mon, Controller({}), _mission())
    x = _state(r=(1.0, 0.0, 0.0))
    mon.impulse_used_Ns = 5.0
    ok = sup.certify(100.0, x)  # 0.05 N on average: the model is the larger
    assert ok.ok and ok.figures["route_impulse_Ns"] == ok.figures["route_model_Ns"]
    mon.impulse_used_Ns = 60.0
    bad = sup.certify(20.0, x)  # 3 N on average
    f = bad.figures
    assert f["mean_thrust_N"] == pytest.approx(3.0)
    assert f["route_measured_Ns"] == pytest.approx(3.0 * f["route_time_s"]) and f["route_measured_Ns"] > f["route_model_Ns"]
    left_Ns = (f["propellant_left_est_kg"] - f["reserve_kg"]) * veh.isp * G0
    assert f["route_model_Ns"] < left_Ns < f["route_measured_Ns"]  # the model alone would have certified it
    assert not bad.ok and bad.reason.startswith("propellant")


@pytest.mark.parametrize("off, w0", [((8, 11), (-0.452, 0.0, 0.0)),   # recovery row 286: no +x torque, x intermediate
                                     ((4, 7), (0.0, 0.0, -0.2))])      # row 318: no +z torque, z the major axis
def test_a_spin_about_an_axis_without_the_torque_to_stop_it_is_moved_onto_the_others(vehicle, station, off, w0):
    """With both thrusters of one torque sign dead (8 and 11 give all of +x torque) a spin the
    wrong way about that axis cannot be damped by torque: the despin builds momentum on the
    other two axes, whose product turns it through Euler's equations (J_y != J_z), and damps the
    rest. Without this the vehicle spun on at 0.452 rad/s until the identification's timeout
    (row 286: 'did not settle within 90 s'); with it the certificate judges the despun vehicle
    (and holds it: the attitude cannot be controlled both ways about that axis)."""
    ctrl = Controller({j: "off" for j in off})
    x0 = _state(r=(1.0, 0.0, 0.0), w=w0)
    sup, mon, labels = _supervised(vehicle, station, ctrl, plant_off=off, x0=x0, seconds=110.0)
    ev = [e for e in mon.events if e.state is not None]
    despin = [e for e in ev if e.reason == "recovery_despin"]
    assert len(despin) == 1 and despin[0].figures["blocked_axis"] == int(np.argmax(np.abs(w0)))
    held = [e for e in ev if e.reason == "recovery_held"]
    assert len(held) == 1 and "attitude cannot be controlled" in held[0].figures["why"]
    f = held[0].figures
    assert f["rate_radps"] < despin[0].figures["rate_limit_radps"] and f["speed_mps"] < 0.01
    assert held[0].t - despin[0].t < margins.RECOVERY_IDENTIFY_TIMEOUT_S - 20.0  # well within the time


def test_the_momentum_transfer_only_where_a_spin_axis_is_blocked(vehicle, station):
    """The plain despin stands where torque can stop the spin (nothing dead, the dead pair gives
    the other sign, or one of the pair is left: it gives the torque with a push), and where two
    axes are blocked at once; the transfer's signs turn the blocked momentum toward zero."""
    J = np.asarray(vehicle.inertia)
    w = np.array([-0.452, 0.0, 0.0])
    for off, w_, axis in [((), w, None), ((8, 11), -w, None), ((9, 10), w, None), ((8, 11), w, 0),
                          ((8, 11, 4, 7), np.array([-0.4, 0.0, -0.4]), None),
                          ((0,), np.array([0.0, -0.3, 0.0]), None),    # +y torque through 3 and its push
                          ((0, 3), np.array([0.0, -0.3, 0.0]), 1)]:
        sup = RecoverySupervisor(_monitor(vehicle, station), Controller({j: "off" for j in off}), _mission())
        got = sup._transfer_target(w_, J, _mask(*off))
        assert (None if got is None else got[0]) == axis, off
        if got is not None:
            i, Hs = got
            g = np.cross(Hs, np.linalg.solve(J, Hs))[i]
            assert g * w_[i] < 0 and Hs[i] == pytest.approx(J[i, i] * w_[i])
            j = (i + 1) % 3
            assert abs(Hs[j]) == pytest.approx(J[j, j] * margins.RECOVERY_TRANSFER_RATE_RADPS)
    # a symmetric vehicle (J_y == J_z) has no gyroscopic term to use: the plain despin
    Jsym = np.diag([0.2, 0.2, 0.2])
    sup = RecoverySupervisor(_monitor(vehicle, station), Controller({8: "off", 11: "off"}), _mission())
    assert sup._transfer_target(w, Jsym, _mask(8, 11)) is None
