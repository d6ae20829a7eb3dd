"""qpmpc/reference.py: the linger schedule arrives at each point at its (possibly delayed) time,
holds exactly during the linger windows, and its profile is continuous and within the limits."""

from __future__ import annotations

import numpy as np
import pytest
from _helpers import signed_distances

from qpmpc import InspectionPoint, Limits, Mission, Mode
from qpmpc.reference import LingerSchedule
from qpmpc.rotation import quat_error, quat_to_rot

A_REF = 0.03  # LingerSchedule's default reference acceleration [m/s^2]


def mission_with(station, vehicle, pts, v_max=0.3, w_max=0.15):
    return Mission("ref-test", Mode.LINGER, tuple(pts), station, vehicle, Limits(v_max, w_max))


def rot_z(a):
    return np.array([0.0, 0.0, np.sin(a / 2), np.cos(a / 2)])


@pytest.fixture(scope="module")
def sched(reference_mission):
    return LingerSchedule(reference_mission)


def same_attitude(q1, q2, tol=1e-9):
    return np.allclose(quat_to_rot(q1), quat_to_rot(q2), atol=tol)


def test_arrivals_are_the_requested_times_plus_the_accumulated_delays(reference_mission, sched):
    pts = reference_mission.points
    assert len(sched.arrivals) == len(pts) and len(sched.delays) == len(pts) - 1
    cum = np.r_[0.0, np.cumsum(sched.delays)]
    np.testing.assert_allclose(sched.arrivals, [p.t for p in pts] + cum, atol=1e-9)
    np.testing.assert_allclose(sched.departures, np.array(sched.arrivals[:-1]) + [p.t_l for p in pts[:-1]], atol=1e-12)
    assert sched.t_end == pytest.approx(sched.arrivals[-1] + pts[-1].t_l)
    assert sched.total_delay == pytest.approx(sum(sched.delays))
    # each point is reached exactly at its arrival, at rest, with its attitude
    X = sched.states(np.array(sched.arrivals))
    np.testing.assert_allclose(X[:, 0:3], reference_mission.positions, atol=1e-9)
    np.testing.assert_allclose(X[:, 7:13], 0.0, atol=1e-9)
    for x, p in zip(X, pts):
        assert same_attitude(x[3:7], p.q, 1e-7)
    # not before: just ahead of the arrival the reference is still on its way
    Xb = sched.states(np.array(sched.arrivals[1:]) - 1.0)
    assert np.all(np.linalg.norm(Xb[:, 0:3] - reference_mission.positions[1:], axis=1) > 1e-3)


def test_the_reference_missions_times_are_too_short_and_delays_say_so(reference_mission, sched):
    """missions/gateway.yaml budgets 5 s of ramps per leg; at a_ref = 0.03 m/s^2 the ramps take
    longer, so every leg is delayed (and each delay is the minimum: the leg is flown at its
    fastest admissible profile)."""
    assert all(d > 0 for d in sched.delays)
    for leg in sched.legs:
        T = leg.t_arr - leg.t_dep
        # fastest profile: ramp at a_ref to v_cruise, cruise, ramp down: T = L / v + v / a
        assert T == pytest.approx(leg.length / leg.v_cruise + leg.v_cruise / A_REF, rel=1e-9)


def test_no_delay_when_the_times_are_generous(small_mission):
    s = LingerSchedule(small_mission)
    assert s.delays == (0.0, 0.0)
    np.testing.assert_allclose(s.arrivals, [p.t for p in small_mission.points])


def test_too_short_times_are_delayed_and_later_points_shift(small_mission):
    st, veh = small_mission.station, small_mission.vehicle
    P = [p for p in small_mission.points]
    # leg 1 asked in 5 s (impossible), leg 2 generous: the second arrival shifts by the first delay
    pts = [P[0], InspectionPoint(5.0, 2.0, P[1].r, P[1].q, 1.0), InspectionPoint(80.0, 0.0, P[2].r, P[2].q, 0.8)]
    s = LingerSchedule(mission_with(st, veh, pts, 0.25, 0.12))
    assert s.delays[0] > 10.0 and s.delays[1] == 0.0
    assert s.arrivals[1] == pytest.approx(5.0 + s.delays[0])
    assert s.arrivals[2] == pytest.approx(80.0 + s.delays[0])
    # a linger longer than the gap to the next arrival also delays it
    pts = [P[0], InspectionPoint(30.0, 60.0, P[1].r, P[1].q, 1.0), InspectionPoint(60.0, 0.0, P[2].r, P[2].q, 0.8)]
    s = LingerSchedule(mission_with(st, veh, pts, 0.25, 0.12))
    assert s.departures[1] == pytest.approx(90.0)
    assert s.arrivals[2] > 90.0 and s.delays[1] == pytest.approx(s.arrivals[2] - 60.0)


def test_a_large_rotation_on_a_short_leg_is_delayed_by_the_rate_limit(small_mission):
    st, veh = small_mission.station, small_mission.vehicle
    r0 = small_mission.points[0].r
    r1 = r0 + np.array([0.0, 0.0, 0.5])
    w_max = 0.05
    pts = [InspectionPoint(0.0, 0.0, r0, rot_z(0.0), 1.0), InspectionPoint(15.0, 0.0, r1, rot_z(3.0), 1.0)]
    s = LingerSchedule(mission_with(st, veh, pts, 0.3, w_max))
    T = s.legs[0].t_arr - s.legs[0].t_dep
    # 3 rad at no more than 0.7 w_max: at least 3 / 0.035 = 86 s
    assert T >= 3.0 / (0.7 * w_max) and s.delays[0] == pytest.approx(T - 15.0)
    t = np.linspace(0, s.t_end, 4001)
    assert np.abs(s.states(t)[:, 10:13]).max() <= 0.7 * w_max * (1 + 1e-9)


def dense(sched, h=1e-3):
    t = np.arange(-1.0, sched.t_end + 5.0, h)
    return t, sched.states(t)


def test_velocity_profile_is_continuous_and_consistent(sched, reference_mission):
    h = 1e-3
    t, X = dense(sched, h)
    v = X[:, 7:10]
    dv = np.linalg.norm(np.diff(v, axis=0), axis=1)
    # continuous: the acceleration never exceeds a_ref, so no jump larger than a_ref h anywhere
    assert dv.max() <= A_REF * h * (1 + 1e-6) + 1e-12
    # and the velocity is the derivative of the position (central differences)
    fd = (X[2:, 0:3] - X[:-2, 0:3]) / (2 * h)
    assert np.abs(fd - v[1:-1]).max() <= A_REF * h + 1e-9
    # body rate: continuous and the derivative of the attitude (body frame, q(t+h) = q(t) Exp(w h))
    w = X[:, 10:13]
    assert np.linalg.norm(np.diff(w, axis=0), axis=1).max() <= 1e-3
    rot = quat_error(X[2:, 3:7], X[:-2, 3:7]) / (2 * h)
    assert np.abs(rot - w[1:-1]).max() <= 1e-5
    np.testing.assert_allclose(np.linalg.norm(X[:, 3:7], axis=1), 1.0, atol=1e-12)
    # the path is the straight segment of each leg
    for leg in sched.legs:
        m = (t > leg.t_dep) & (t < leg.t_arr)
        d = (leg.p1 - leg.p0) / leg.length
        w_ = X[m, 0:3] - leg.p0
        np.testing.assert_allclose(w_ - (w_ @ d)[:, None] * d, 0.0, atol=1e-9)


def test_speed_and_rate_within_the_limits_per_component(sched, reference_mission):
    t, X = dense(sched, 5e-3)
    lim = reference_mission.limits
    assert np.abs(X[:, 7:10]).max() <= 0.85 * lim.v_max * (1 + 1e-9)
    assert np.abs(X[:, 10:13]).max() <= 0.7 * lim.w_max * (1 + 1e-9)
    # the limits are used, not ignored: some leg cruises near its per-component bound
    assert np.abs(X[:, 7:10]).max() >= 0.8 * lim.v_max


def test_holding_is_true_exactly_in_the_linger_windows(sched, reference_mission):
    t, X = dense(sched, 1e-2)
    hold = sched.holding(t)
    expect = t < sched.legs[0].t_dep
    for i, p in enumerate(reference_mission.points):
        a = sched.arrivals[i]
        e = sched.departures[i] if i < len(sched.legs) else np.inf
        expect |= (t >= a) & (t < e)
    np.testing.assert_array_equal(hold, expect)
    # while holding the reference is at rest at the point; while not, it moves
    speed = np.linalg.norm(X[:, 7:10], axis=1)
    assert np.all(speed[hold] == 0.0)
    for leg in sched.legs:
        moving = (t > leg.t_dep + 0.05) & (t < leg.t_arr - 0.05)
        assert moving.any() and not hold[moving].any() and np.all(speed[moving] > 0.0)
    # exactly at the boundaries
    for i, leg in enumerate(sched.legs):
        assert not sched.holding(np.array([leg.t_dep]))[0]
        assert sched.holding(np.array([leg.t_dep - 1e-6]))[0] == (i == 0 or reference_mission.points[i].t_l > 0)
        assert sched.holding(np.array([leg.t_arr]))[0]
        assert not sched.holding(np.array([leg.t_arr - 1e-6]))[0]
    assert sched.holding(np.array([sched.t_end + 100.0]))[0]


def test_leg_index(sched):
    for i, leg in enumerate(sched.legs):
        mid = 0.5 * (leg.t_dep + leg.t_arr)
        assert sched.leg_index(np.array([mid]))[0] == i
        assert sched.leg_index(np.array([leg.t_dep]))[0] == i
    assert sched.leg_index(np.array([-5.0]))[0] == 0
    assert sched.leg_index(np.array([sched.t_end + 5.0]))[0] == len(sched.legs) - 1


def test_states_before_the_start_and_after_the_end(sched, reference_mission):
    X = sched.states(np.array([-3.0, sched.t_end + 50.0]))
    np.testing.assert_allclose(X[0, 0:3], reference_mission.points[0].r)
    np.testing.assert_allclose(X[1, 0:3], reference_mission.points[-1].r, atol=1e-9)
    np.testing.assert_allclose(X[:, 7:13], 0.0, atol=1e-12)


# ---------------------------------------------------------------------------------------------
# the reference bent round the keep-outs (bend_round_keepouts, MPCSettings.reference_clearance)
# ---------------------------------------------------------------------------------------------
def _binding_corridor():
    from sim.bench_suite import CLASSES, class_mission

    return class_mission(next(c for c in CLASSES if c.name == "corridor-8-binding"))


def _linger(mission, **kw):
    from qpmpc.mpc import LingerMPC, MPCSettings

    return LingerMPC(mission, 10.0, MPCSettings(horizon=20, **kw))


@pytest.fixture(scope="module")
def bent_missions(ref_vehicle):
    from conftest import _small_mission

    return {"small": _small_mission(ref_vehicle), "corridor-8-binding": _binding_corridor()}


@pytest.mark.parametrize("name", ["small", "corridor-8-binding"])
def test_bent_reference_keeps_the_clearance_where_the_route_cuts_a_keepout(bent_missions, name):
    """Over the whole schedule, at the control steps' times (the bend's grid), through the
    corners and the lingers: every reference position is at least keep-out margin + clearance
    from every keep-out, while the schedule's straight legs cut into keep-out + margin."""
    m = bent_missions[name]
    ctrl = _linger(m)
    c = ctrl.settings.keepout_margin + ctrl.settings.reference_clearance
    tk = np.round(np.arange(0.0, ctrl.schedule.t_end + 2.0, 0.1), 10)
    raw = ctrl.schedule.states(tk)
    ref = ctrl._reference_states(tk)
    assert signed_distances(ctrl.ellipsoids, raw[:, 0:3]).min() < ctrl.settings.keepout_margin
    assert signed_distances(ctrl.ellipsoids, ref[:, 0:3]).min() >= c - 1e-9
    # the velocity reference is the bent positions' rate of change (central differences)
    fd = np.gradient(ref[:, 0:3], tk, axis=0)
    assert np.abs(fd[1:-1] - ref[1:-1, 7:10]).max() <= 5e-3
    # and within the velocity box (a bend along the leg took it to 0.43 m/s against 0.3)
    assert np.abs(ref[:, 7:10]).max() <= ctrl.v_max
    # the attitude, body rate and the points themselves are the schedule's
    np.testing.assert_array_equal(ref[:, 3:7], raw[:, 3:7])
    np.testing.assert_array_equal(ref[:, 10:13], raw[:, 10:13])
    for t_arr, pt in zip(ctrl.schedule.arrivals, m.points):
        k = int(np.argmin(np.abs(tk - t_arr)))
        np.testing.assert_allclose(ref[k, 0:3], pt.r, atol=1e-9)


@pytest.mark.parametrize("name", ["small", "corridor-8-binding"])
def test_bent_reference_does_not_depend_on_where_the_horizon_starts(bent_missions, name):
    """Consecutive steps must track the same bent path: the reference at a time is the same
    from every window that contains it, at the window's first and last knots too."""
    ctrl = _linger(bent_missions[name])
    kt = ctrl.knot_times
    worst = 0.0
    for t0 in np.round(np.arange(0.0, 40.0, 0.3), 10):
        a = ctrl._reference_states(np.round(t0 + kt, 10))
        for lag in (1, 7, 20):
            b = ctrl._reference_states(np.round(t0 - 0.1 * lag + kt, 10))
            n = len(kt) - lag
            worst = max(worst, float(np.abs(a[:n] - b[lag:lag + n]).max()))
    assert worst <= 1e-12, worst


def test_bent_reference_is_the_schedule_where_the_route_keeps_clear(reference_mission):
    """The reference Gateway route keeps clear of its keep-outs: the reference is the schedule's,
    bit for bit, at every step of the flight (nominal flights fly exactly as without the bend)."""
    ctrl = _linger(reference_mission)
    assert ctrl.settings.reference_clearance > 0.0
    for t0 in np.round(np.arange(0.0, ctrl.schedule.t_end, 0.1), 10):
        tk = t0 + ctrl.knot_times
        np.testing.assert_array_equal(ctrl._reference_states(tk), ctrl.schedule.states(tk))


def test_bend_off_is_the_schedule(bent_missions):
    ctrl = _linger(bent_missions["small"], reference_clearance=0.0)
    tk = np.round(np.arange(0.0, 30.0, 0.1), 10)
    np.testing.assert_array_equal(ctrl._reference_states(tk), ctrl.schedule.states(tk))


def test_reference_clearance_is_checked():
    from qpmpc.errors import InvalidArgumentError
    from qpmpc.mpc import MPCSettings

    for bad in (-0.1, float("nan"), float("inf")):
        with pytest.raises(InvalidArgumentError, match="reference_clearance"):
            MPCSettings(reference_clearance=bad)


def test_leg_clearance_is_a_lower_bound_on_every_legs_distance(bent_missions, reference_mission):
    """The skip test of the bend: a leg's bound must never exceed the distance of any point of
    the leg (its ends, where the reference rests, included) from any keep-out, on the missions
    whose legs cut keep-outs and on the reference route, whose first leg passes within 0.16 m."""
    for m in (*bent_missions.values(), reference_mission):
        ctrl = _linger(m)
        sch = ctrl.schedule
        lb = sch.leg_clearance(ctrl.ellipsoids)
        assert sch.leg_clearance(ctrl.ellipsoids) is lb                 # kept
        for i, g in enumerate(sch.legs):
            s = np.linspace(0.0, 1.0, 2001)[:, None]
            P = g.p0 + s * (g.p1 - g.p0)
            d = signed_distances(ctrl.ellipsoids, P).min()
            assert lb[i] <= d + 1e-12, (m.name, i, lb[i], d)


def test_bent_reference_stays_at_a_point_inside_the_clearance_shell(ref_vehicle):
    """An inspection point 0.12 m from a keep-out (outside the ellipsoid, so ``qpmpc check``
    takes it; inside margin + clearance): the reference lingers exactly at it, and the legs to
    and from it, which cut the keep-out further on, are still bent where they are 0.5 m or more
    from the point."""
    from qpmpc import Body, Ellipsoid, Sphere, Station

    ident = np.array([0.0, 0.0, 0.0, 1.0])
    c = np.array([0.0, 0.0, 0.0])
    ball = Body("ball", Sphere(0.6), c, ident, Ellipsoid(c, [1.0, 1.0, 1.0], ident))
    # B sits 1.12 m from the centre; A -> B stays 0.12 m or more from the ball, B -> C cuts
    # 0.13 m into it 0.7 m from B
    B = np.array([0.0, 1.12, 0.0])
    pts = (InspectionPoint(0.0, 0.0, [-3.0, 1.12, 0.0], ident, 1.0),
           InspectionPoint(40.0, 5.0, B, ident, 1.0),
           InspectionPoint(80.0, 0.0, [2.0, -0.5, 0.0], ident, 1.0))
    m = mission_with(Station("one-ball", (ball,)), ref_vehicle, pts)
    ctrl = _linger(m)
    st = ctrl.settings
    tk = np.round(np.arange(0.0, ctrl.schedule.t_end, 0.1), 10)
    ref = ctrl._reference_states(tk)
    raw = ctrl.schedule.states(tk)
    at_b = ctrl.schedule.holding(tk) & (np.abs(tk - ctrl.schedule.arrivals[1]) < 6.0)
    assert at_b.sum() >= 40
    np.testing.assert_array_equal(ref[at_b, 0:3], np.tile(B, (at_b.sum(), 1)))
    # at rest there, but for the central difference across the arrival and the departure
    v = ref[at_b, 7:10]
    np.testing.assert_array_equal(v[1:-1], 0.0)
    assert np.abs(v).max() <= 1e-4
    d_ref = signed_distances(ctrl.ellipsoids, ref[:, 0:3])[:, 0]
    far = np.min(np.linalg.norm(raw[:, None, 0:3] - np.array([p.r for p in pts])[None], axis=2), axis=1) >= 0.5
    assert signed_distances(ctrl.ellipsoids, raw[far, 0:3]).min() < st.keepout_margin   # the legs cut in there
    assert d_ref[far].min() >= st.keepout_margin + st.reference_clearance - 1e-9


def test_bent_reference_after_a_resume_is_bent_from_the_new_schedule(bent_missions):
    """A linger resume re-times the rest of the route from where the vehicle is (a new schedule,
    its first leg from that position): the bend is the new schedule's (its own kept grid), the
    first knot is where the vehicle is, and the resumed leg, which still cuts the drum's
    keep-out, is tracked round it with the clearance."""
    from sim.bench import model_plant, start_state

    m = bent_missions["small"]
    ctrl = _linger(m)
    plant = model_plant(m, 10.0)
    x = start_state(m)
    for k in range(40):                        # 4 s into the first leg, short of the drum
        x = plant.step(x, ctrl.step(x, 0.1 * k).u)
    old = ctrl.schedule
    ctrl.resume(x, 4.0)
    assert ctrl.schedule is not old and getattr(ctrl.schedule, "_bend", None) is None
    st = ctrl.settings
    tk = np.round(np.arange(4.0, ctrl.schedule.arrivals[1], 0.1), 10)
    ref = ctrl._reference_states(tk)
    np.testing.assert_allclose(ref[0, 0:3], x[0:3], atol=1e-9)
    raw = ctrl.schedule.states(tk)
    assert signed_distances(ctrl.ellipsoids, raw[:, 0:3]).min() < st.keepout_margin
    assert signed_distances(ctrl.ellipsoids, ref[:, 0:3]).min() >= st.keepout_margin + st.reference_clearance - 1e-9
    assert ctrl.schedule._bend is not None
    X = []
    for k in range(40, 180):
        out = ctrl.step(x, 0.1 * k)
        x = plant.step(x, out.u)
        X.append(x)
    assert ctrl.qp_failures == 0
    assert signed_distances(ctrl.ellipsoids, np.array(X)[:, 0:3]).min() >= st.keepout_margin - 1e-6
