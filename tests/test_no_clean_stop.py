"""A vehicle left with no straight brake and no clean turn against its velocity (campaign seed
2027: 0, 4, 5, 9 or 7, 8, 9 off, flying on at 0.27 m/s).

The monitor used to give no ``cannot_stop`` verdict then ("a limit of the braking model") and
waited for the coasting path to come within 0.05 m of a module: too late (one draw entered a
keep-out by 0.14 m, four left the tube by 0.4 to 3.5 m). It now judges the stop a turn with
coupled thrusters gives, and hands over at once when there is none. The fallback's
force-priority brake stalled there (the body spins, the force turns with it); it now turns with
coupled thrusters until the best zero-torque push points against the velocity, then brakes.
"""

from __future__ import annotations

import numpy as np
import pytest

from qpmpc.builders import reference_vehicle
from qpmpc.dynamics import Dynamics, RigidBodyModel
from qpmpc.rotation import quat_exp, quat_mul, quat_to_rot
from qpmpc.station import Body, Ellipsoid, Sphere, Station
from safety.fallback import StopAndHold
from safety.monitor import Monitor
from safety.reach import braking

DT = 0.1
ID = np.array([0.0, 0.0, 0.0, 1.0])


@pytest.fixture(scope="module")
def vehicle():
    return reference_vehicle()


@pytest.fixture(scope="module")
def far_ball():
    """One sphere 30 m away: nothing near the route (no clearance or reachability trigger)."""
    return Station("far", (Body("ball", Sphere(1.0), np.array([0.0, 30.0, 0.0]), ID,
                                Ellipsoid(np.array([0.0, 30.0, 0.0]), [1.4, 1.4, 1.4], ID)),))


def _mask(*failed):
    m = np.ones(12, dtype=bool)
    m[list(failed)] = False
    return m


def _state(r, v, q=ID, w=(0.0, 0.0, 0.0)):
    return np.r_[r, q, v, w].astype(float)


def test_the_case_has_no_straight_or_clean_stop_but_a_coupled_one(vehicle):
    x = _state([-1.0, 0.0, 0.0], [-0.27, 0.0, 0.0])
    h = _mask(0, 4, 5, 9)
    assert braking(vehicle, x, DT, h, None, axis_turns=True).strategy == "none"
    bc = braking(vehicle, x, DT, h, None, coupled_turns=True)
    assert bc.strategy == "coupled_turn" and 2.0 < bc.distance < 4.0


def test_a_coupled_stop_that_fits_in_the_tube_does_not_trigger(vehicle, far_ball):
    mon = Monitor(far_ball, vehicle, DT, keep_in=[([0.0, 0.0, 0.0], 1.0), ([-12.0, 0.0, 0.0], 1.0)],
                  healthy_mask=_mask(0, 4, 5, 9), check_deadline=False)
    v = mon.check(0.0, _state([-1.0, 0.0, 0.0], [-0.27, 0.0, 0.0]))
    assert v.ok, v.reason
    assert v.figures["stop_strategy"] == "none" and 2.0 < v.figures["coupled_stop_distance_m"] < 4.0


def test_a_coupled_stop_past_the_corner_hands_over_while_it_still_fits(vehicle, far_ball):
    """The leg ends 1 m ahead and turns 90 degrees: the 2.8 m coupled stop leaves the tube."""
    mon = Monitor(far_ball, vehicle, DT, keep_in=[([0.0, 0.0, 0.0], 1.0), ([-2.0, 0.0, 0.0], 1.0),
                                                   ([-2.0, 6.0, 0.0], 1.0)],
                  healthy_mask=_mask(0, 4, 5, 9), check_deadline=False)
    v = mon.check(0.0, _state([-1.0, 0.0, 0.0], [-0.27, 0.0, 0.0]))
    assert not v.ok and v.reason == "cannot_stop" and v.figures["cannot_stop"] == "keep_in"


def test_no_stop_at_all_hands_over_at_once(vehicle, far_ball):
    """Three thrusters left (1, 2, 3: body x only): no turn of any kind, nothing pushes along y."""
    h = np.zeros(12, dtype=bool)
    h[[1, 2, 3]] = True
    mon = Monitor(far_ball, vehicle, DT, keep_in=[([0.0, 0.0, 0.0], 1.0), ([10.0, 10.0, 0.0], 1.0)],
                  healthy_mask=h, check_deadline=False)
    v = mon.check(0.0, _state([1.0, 1.0, 0.0], [0.2, 0.2, 0.0]))
    assert not v.ok and v.reason == "cannot_stop" and v.figures["cannot_stop"] == "no_stop"


def _fly(vehicle, fb, x, seconds, failed):
    plant = Dynamics(RigidBodyModel.from_vehicle(vehicle), DT / 10)
    xs = [x.copy()]
    for _ in range(int(round(seconds / DT))):
        u = fb.step(x)
        assert np.all(u[list(failed)] == 0.0)
        ua = u.copy()
        ua[list(failed)] = 0.0
        for _ in range(10):
            x = plant.step(x, ua)
        xs.append(x.copy())
    return np.array(xs)


@pytest.mark.parametrize("relaxable", [False, True])
def test_the_fallback_stops_with_a_coupled_turn_where_its_brake_stalled(vehicle, relaxable):
    """The state of campaign draw 168 (seed 2027) when the monitor handed over: 0, 4, 5, 9 off,
    0.27 m/s. With the failures only believed (``relax_mask``, as the monitor passes an estimate)
    the coupled turn still comes before taking the estimate back. Before: 0.07 m/s after 5 s and
    still 0.055 m/s after 60 s, spinning, never at rest."""
    failed = (0, 4, 5, 9)
    q = np.array([0.223554, -0.09684, 0.702723, 0.668451])
    x0 = _state([-0.715, -3.280, -0.138], [-0.0432, 0.0366, -0.2715], q / np.linalg.norm(q), [0.0254, -0.0169, 0.0036])
    fb = StopAndHold(vehicle, DT, _mask(*failed))
    if relaxable:
        fb.set_health(_mask(*failed), None, relax_mask=~_mask(*failed))
    X = _fly(vehicle, fb, x0, 60.0, failed)
    assert fb.phase == "hold" and fb.coupled_turns >= 1
    speed = np.linalg.norm(X[:, 7:10], axis=1)
    k_rest = int(np.argmax(speed < 0.01))
    assert speed[k_rest] < 0.01 and k_rest * DT < 40.0
    assert np.max(np.linalg.norm(X[:, 0:3] - x0[0:3], axis=1)) < 2.0  # inside the 2.8 m model stop
    assert np.max(speed[k_rest:]) < 0.01


def test_a_stuck_on_named_by_the_monitor_gives_the_fallback_the_thrusters_the_controller_dropped(vehicle, far_ball):
    """Campaign seed 2027 (1030 draws), row 8: 0 and 9 stuck on at 5.8 s; one step later the
    controller believed their cancellers 2 and 11 off. The monitor's isolator named 0 and 9 on,
    but the fallback kept 2 and 11 out, could not cancel the stuck wrench and drifted 0.31 m into
    the module. With a stuck-on thruster named by the monitor, the controller's beliefs no longer
    take thrusters from the fallback (its own suspicions still do)."""
    mon = Monitor(far_ball, vehicle, DT, check_deadline=False)
    mon.believed_failed = frozenset({2, 11, 5})
    mon.suspected = {3: "off"}
    mon._update_fallback_health()
    assert not mon.fallback.healthy[[2, 11, 5, 3]].any()  # no stuck-on named: the beliefs hold
    mon.suspected = {0: "on", 9: "on", 3: "off"}
    mon._update_fallback_health()
    fb = mon.fallback
    assert fb.healthy[[2, 11, 5]].all() and fb.stuck_on[[0, 9]].all()
    assert not fb.healthy[[0, 9, 3]].any()


# ---- two torque axes: the axis-pair turn ---------------------------------------------------------
# Campaign seed 2027 (1030 draws) rows 802 (3, 8, 9, 11 off), 984 (0, 3, 4, 8) and 1462 (3, 4, 7,
# 10): torque of both signs about two principal axes only, so the coupled turn about any axis
# (``coupled_alpha``) did not exist. The monitor saw ``no_stop`` and handed over; the fallback's
# force-priority brake stalled, its guard took a right estimate back, and 802 collided while 984
# and 1462 entered a keep-out. Two perpendicular axes still reach every attitude.

PAIR_CASES = [((3, 8, 9, 11), (1, 2)), ((0, 3, 4, 8), (0, 2)), ((3, 4, 7, 10), (0, 1))]


@pytest.mark.parametrize("failed,axes", PAIR_CASES)
def test_two_torque_axes_give_an_axis_pair_stop_that_points_the_push_against_v(vehicle, failed, axes):
    from safety.reach import axis_pair_turn, capability, pair_turn_pushes, torque_byproduct

    misses = []

    h = _mask(*failed)
    cap = capability(vehicle, h, None)
    assert cap.torque_axes == axes and cap.coupled_alpha == 0.0
    rng = np.random.default_rng(7)
    for _ in range(50):
        q = rng.normal(size=4)
        q /= np.linalg.norm(q)
        v = rng.normal(size=3)
        v *= 0.2 / np.linalg.norm(v)
        x = _state([0.0, 0.0, 0.0], v, q)
        assert braking(vehicle, x, DT, h, None, axis_turns=True).strategy == "none"
        assert braking(vehicle, x, DT, h, None, coupled_turns=True).strategy == "none"  # the monitor's model
        b = braking(vehicle, x, DT, h, None, coupled_turns=True, pair_turns=True)
        assert b.strategy == "axis_pair_turn" and np.isfinite(b.distance)
        # both legs about the two torque axes, in either order
        i1, i2 = int(np.argmax(np.abs(b.turn_axis))), int(np.argmax(np.abs(b.turn_axis2)))
        assert {i1, i2} == set(axes)
        assert np.allclose(np.abs(b.turn_axis), np.eye(3)[i1]) and np.allclose(np.abs(b.turn_axis2), np.eye(3)[i2])
        # the turns bring the push onto where the velocity will be when they end: v plus what the
        # couples push while turning (the model braking() plans with), not onto v itself
        q2 = quat_mul(quat_mul(q, quat_exp(b.turn_angle * b.turn_axis)), quat_exp(b.turn_angle2 * b.turn_axis2))
        dv = pair_turn_pushes(i1, b.turn_angle, b.turn_alpha, i2, b.turn_angle2, b.turn_alpha2,
                              torque_byproduct(vehicle, h), np.diag(vehicle.inertia), vehicle.mass)[0]
        v_after = v + quat_to_rot(q) @ dv
        push = quat_to_rot(q2) @ b.body_direction
        misses.append(float(np.arccos(np.clip(-push @ v_after / np.linalg.norm(v_after), -1.0, 1.0))))
        # without the model the two legs bring the push exactly against v (the geometry)
        static = axis_pair_turn(cap, -(quat_to_rot(q).T @ v) / 0.2, 0.0, 1.0, 0.2, 0.02)
        (e1, t1, _), (e2, t2, _) = static.legs
        q2s = quat_mul(quat_mul(q, quat_exp(t1 * e1)), quat_exp(t2 * e2))
        assert np.allclose(quat_to_rot(q2s) @ static.D, -v / 0.2, atol=1e-9)
        # and that direction really has zero-torque deceleration
        assert b.decel > 0 and b.distance > b.speed * b.turn_time
    # measured (4 fault sets x 50 states): median 0.001 rad, worst 0.27 rad, where re-aiming at the
    # velocity the turns leave did not converge; against v itself the worst is 0.31 rad
    assert np.median(misses) < 0.01 and max(misses) < 0.3


def test_the_pushes_of_a_coupled_leg_match_the_rigid_body(vehicle):
    """``pair_turn_pushes`` against the RK4 plant: with 4, 7, 8, 9 off a turn about body x can
    only be made with thruster 11 (+x torque) and 10 (-x torque), both pushing along body -z.
    Spin up with one to the leg's peak rate, coast, stop with the other: the velocity change
    (start frame) is what the model says, to 5% (it puts each push at the leg's start and end
    attitudes; the thrusters fire over 0.07 rad of the turn)."""
    from safety.reach import axis_alpha, capability, pair_turn_pushes, torque_byproduct

    h = _mask(4, 7, 8, 9)
    cap = capability(vehicle, h, None)
    plant = Dynamics(RigidBodyModel.from_vehicle(vehicle), DT / 100)
    for theta in (1.2, -2.0):
        al = axis_alpha(cap, 0)
        w_peak = min(0.2, np.sqrt(al * abs(theta)))
        up, down = (11, 10) if theta > 0 else (10, 11)
        x = _state([0.0, 0.0, 0.0], [0.0, 0.0, 0.0])
        u = np.zeros(12)
        u[up] = vehicle.f_max[up]
        while abs(x[10]) < w_peak:
            x = plant.step(x, u)
        u = np.zeros(12)
        angle = lambda x: 2.0 * np.arctan2(x[3], x[6])  # about x only (nothing else turns it)
        while abs(angle(x)) < abs(theta) - 0.5 * w_peak * w_peak / (vehicle.f_max[down] * 0.12 / vehicle.inertia[0][0]):
            x = plant.step(x, u)
        u[down] = vehicle.f_max[down]
        while x[10] * np.sign(theta) > 0:
            x = plant.step(x, u)
        assert abs(abs(angle(x)) - abs(theta)) < 0.02
        model = pair_turn_pushes(0, theta, al, 1, 0.0, axis_alpha(cap, 1), torque_byproduct(vehicle, h),
                                 np.diag(vehicle.inertia), vehicle.mass)[0]
        assert np.linalg.norm(model) > 0.03  # two pushes of J w / arm / m = 0.033 m/s, theta apart
        assert np.linalg.norm(x[7:10] - model) < 0.05 * np.linalg.norm(model), (x[7:10], model)


def _hand_over(vehicle, x0, believed, failed, named_at: int, seconds: float = 60.0):
    """A campaign hand-over replayed on the RK4 model: the fallback starts believing ``believed``
    off (relaxable, as the monitor passes the controller's belief), is told ``failed`` at step
    ``named_at`` (the isolator naming them) and flies ``seconds``; ``failed`` give nothing.
    Returns the fallback and the states ``(steps + 1, 13)``."""
    fb = StopAndHold(vehicle, DT, _mask(*believed))
    fb.set_health(_mask(*believed), None, relax_mask=~_mask(*believed))
    plant = Dynamics(RigidBodyModel.from_vehicle(vehicle), DT / 10)
    x, xs = x0.copy(), [x0.copy()]
    for k in range(int(round(seconds / DT))):
        if k == named_at:
            fb.set_health(_mask(*failed), None, relax_mask=~_mask(*failed))
        u = fb.step(x)
        u[list(failed)] = 0.0
        for _ in range(10):
            x = plant.step(x, u)
        xs.append(x.copy())
    return fb, np.array(xs)


def test_a_stalled_brake_with_two_torque_axes_turns_about_them_instead_of_taking_the_estimate_back(vehicle):
    """Row 802's hand-over state (MuJoCo replay at t = 45.5 s): 3, 8, 9, 11 off, 0.26 m/s, the
    controller believing 3, 8, 11 (passed as relaxable), 9 named 2.2 s later. The force-priority
    brake slows the vehicle to 0.07 m/s and stalls. Before, the guard took the right estimate back,
    the dead-thruster rule set only 8 and 9 aside again and a clean turn planned with 3 and 11
    never converged: 6.2 m of travel and still at 0.11 m/s after 60 s (the campaign flight
    collided). Now the stall starts an axis-pair turn, with no braking force asked for while it
    turns (that force turned the velocity with the body, row 394)."""
    failed, believed = (3, 8, 9, 11), (3, 8, 11)
    q = np.array([0.25108376, -0.275587946, 0.657201832, 0.655052656])
    x0 = _state([-3.09645982, -2.51108335, -2.34720737], [-0.251361196, 0.0740796074, -0.065126964],
                q / np.linalg.norm(q), [-0.0588931888, -0.0213228972, 0.0368785058])
    fb, X = _hand_over(vehicle, x0, believed, failed, named_at=22)
    speed = np.linalg.norm(X[:, 7:10], axis=1)
    assert fb.guard_trips == 0 and fb.dead_trips == 0 and fb.coupled_turns >= 1
    assert fb.phase == "hold"
    k_rest = int(np.argmax(speed < 0.01))
    assert speed[k_rest] < 0.01 and k_rest * DT < 25.0  # 15 s measured
    assert np.max(speed[k_rest:]) < 0.02
    assert np.max(np.linalg.norm(X[:, 0:3] - x0[0:3], axis=1)) < 1.5  # 1.02 m measured


@pytest.mark.parametrize("failed", [f for f, _ in PAIR_CASES])
def test_with_two_torque_axes_the_fallback_brakes_first_and_turns_only_after_a_stall(vehicle, failed):
    """An axis-pair turn is slow (legs of up to pi at 0.2 rad/s); the force-priority brake, which
    accepts a rotation, stops these states in seconds, so it comes first (turning first made
    campaign rows 44, 66 and 158 leave the tube by 0.5 to 1.9 m in replays)."""
    q = quat_exp(np.array([0.3, -0.5, 0.4]))
    x0 = _state([0.0, 0.0, 0.0], [0.06, -0.12, 0.15], q, [0.02, -0.01, 0.015])
    fb = StopAndHold(vehicle, DT, _mask(*failed))
    X = _fly(vehicle, fb, x0, 30.0, failed)
    speed = np.linalg.norm(X[:, 7:10], axis=1)
    assert fb.phase == "hold" and fb.coupled_turns == 0 and fb.guard_trips == 0
    k_rest = int(np.argmax(speed < 0.01))
    assert speed[k_rest] < 0.01 and k_rest * DT < 5.0
    assert np.max(np.linalg.norm(X[:, 0:3] - x0[0:3], axis=1)) < 0.5


def test_no_axis_pair_turn_when_its_despin_costs_more_speed_than_the_vehicle_has(vehicle):
    """Campaign seed 2027, row 1528 (0, 1, 8, 10 off; the fallback then believing 0, 1, 4, 6, 7,
    10, 11 dead): a pair turn started at 0.024 m/s with the body spinning at 1.1 rad/s, and
    stopping that spin with coupled couples took the speed to 0.19 m/s (4.0 m out of the tube).
    ``|J w| / arm / m`` is 0.18 m/s there: no pair turn. Without the spin the turn starts."""
    from safety.reach import capability

    h = _mask(3, 8, 9, 11)
    assert capability(vehicle, h, None).torque_axes == (1, 2)
    q = quat_exp(np.array([0.3, -0.5, 0.4]))
    for w, turns in (([0.0, 0.0, 0.0], True), ([0.3, 0.9, -0.5], False)):
        fb = StopAndHold(vehicle, DT, h)
        x = _state([0.0, 0.0, 0.0], [0.006, -0.012, 0.015], q, w)
        fb._start(x, q, float(np.linalg.norm(x[7:10])), coupled=True, pair=True)
        assert (fb.phase == "turn" and fb._pair_free is not None) is turns, (w, fb.phase)
        assert bool(fb._pair_despin_dv(x) < np.linalg.norm(x[7:10])) is turns


def test_row_236s_hand_over_with_the_right_health_stops(vehicle):
    """Campaign seed 2027, row 236 (4, 7, 8, 9 stuck off at 18.5 s, 0.27 m/s): the monitor latches
    at 21.1-21.2 s with the controller believing 4 and 7 off, and its isolator names the rest three
    steps later. In the census flights (c89def5, de9992b) it named 8 off and 11 *on* (wrong), and
    that fallback stopped the vehicle. Flown with the flyby attitude change of the branch
    ``flyby-att`` (f87d120), the latch came 0.1 s later, the isolator named 8 and 9 off (right), and
    the fallback did not stop: 6.1 m out of the tube and 0.24 m into a keep-out. Replayed here on
    the RK4 model from that hand-over state (MuJoCo, t = 21.2 s), with the right health named at
    +0.3 s. Before: 20.7 m of travel and still 0.63 m/s after 60 s, spinning at 2.7 rad/s; its
    axis-pair turn went about x first with thrusters 10 and 11, both pushing along body -z, the
    direction of the velocity then (0.26 -> 0.35 m/s), and later aimed a leg at 0.02 m/s along
    body y that the leg's own spin-up pushed 70 degrees away. Now the plan counts those pushes
    (``torque_byproduct``, ``pair_turn_pushes``) and aims at the velocity they leave, and the
    second leg is re-aimed every step: at rest after 16.7 s, 3.99 m from the hand-over, in hold,
    spinning at 1.0 rad/s about body z (torque of one sign only there: nothing removes it)."""
    failed, believed = (4, 7, 8, 9), (4, 7)
    q = np.array([0.106975891, -0.106252238, 0.695943512, 0.702089202])
    x0 = _state([-0.321176908, -3.60291585, 2.27827604], [-0.0428097762, 0.0358243217, -0.264225409],
                q / np.linalg.norm(q), [-0.000217873549, -0.0157245173, -0.00513652601])
    fb, X = _hand_over(vehicle, x0, believed, failed, named_at=3)
    speed = np.linalg.norm(X[:, 7:10], axis=1)
    assert fb.phase == "hold" and fb.guard_trips == 0 and fb.dead_trips == 0
    k_rest = int(np.argmax(speed < 0.01))
    assert speed[k_rest] < 0.01 and k_rest * DT < 25.0  # 16.7 s measured
    assert np.max(speed[k_rest:]) < 0.01
    assert np.max(np.linalg.norm(X[:, 0:3] - x0[0:3], axis=1)) < 4.5  # 3.99 m measured


def test_row_272s_stalled_brake_comes_to_rest(vehicle):
    """Campaign seed 2027, row 272 (1, 2, 3, 9 stuck off at 15.2 s): the force-priority brake spun
    the body up to 1.06 rad/s about body x while taking the speed from 0.27 to 0.02 m/s, and then
    stalled: the velocity lies along the spin axis, body -x has no thruster left (2 and 3 off),
    the pair turn is refused (despinning 1 rad/s could cost up to 0.18 m/s) and the rate is only
    damped at low priority. The census flight ended its 45 s window still in the brake at
    0.02 m/s, 0.36 m from the station; flown to 150 s it touches it at 82.4 s (clearance
    -0.30 m). Replayed here on the RK4 model from the MuJoCo state at 22.7 s with the right health:
    after 60 s it still coasted at 0.02 m/s (1.2 m), the spin down to 0.33 rad/s (a strict xfail
    until the brake tilted such a spin with clean torque first: at rest in 8.7 s, 0.11 m)."""
    failed = (1, 2, 3, 9)
    q = np.array([0.55482503, 0.627550273, 0.442816406, 0.319786604])
    x0 = _state([-0.376803539, -3.54231505, 2.10156434], [-0.00748038248, 0.020376906, -0.0024136593],
                q / np.linalg.norm(q), [1.06439241, 0.0988036558, 0.00404827789])
    fb = StopAndHold(vehicle, DT, _mask(*failed))
    plant = Dynamics(RigidBodyModel.from_vehicle(vehicle), DT / 10)
    x = x0.copy()
    for _ in range(600):
        u = fb.step(x)
        u[list(failed)] = 0.0
        for _ in range(10):
            x = plant.step(x, u)
    assert fb.phase == "hold" and np.linalg.norm(x[7:10]) < 0.01
    assert np.linalg.norm(x[0:3] - x0[0:3]) < 1.0
    assert fb.precessions > 0
