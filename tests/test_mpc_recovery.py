"""The controller interface a recovery supervisor uses (issue 12): observe() while the MPC is not
stepped, the identification passthroughs, set_limits() and resume() after a hold."""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest
from _helpers import ball_mission, hold_off

from qpmpc.dynamics import Dynamics, RigidBodyModel
from qpmpc.errors import InvalidArgumentError
from qpmpc.flyby import FlybyMPC, FlybySettings
from qpmpc.mission import Mission, Mode
from qpmpc.mpc import LingerMPC, MPCSettings
from sim.bench import start_state

DT = 0.1


@pytest.fixture(scope="module")
def short_mission(ref_vehicle):
    """A sphere station (radius 1 m) and two points 0.6 m apart, arrival at t = 8 s."""
    return ball_mission(ref_vehicle, [(0.0, 0.0, [3.0, 0.0, 0.0]), (8.0, 0.0, [3.0, 0.6, 0.0])], name="short")


@pytest.fixture(scope="module")
def three_points(ref_vehicle):
    """Three points on an L (1.2 m, then 1.2 m), for flyby progress and linger re-timing."""
    return ball_mission(ref_vehicle, [(0.0, 0.0, [3.0, 0.0, 0.0]), (15.0, 3.0, [3.0, 1.2, 0.0]), (35.0, 2.0, [3.0, 1.2, 1.2])],
                        name="ell")


def _plant(mission):
    return Dynamics(RigidBodyModel.from_vehicle(mission.vehicle), DT)


def _excite(n, k, f):
    """A command that fires one opposed-ish pattern: thruster k % n at f (a fallback's)."""
    u = np.zeros(n)
    u[k % n] = f
    return u


# ---------------------------------------------------------------------------------------------
# observe
# ---------------------------------------------------------------------------------------------
def test_observe_identifies_a_fault_while_the_mpc_is_not_stepped(short_mission):
    """The fallback flies (the MPC is not stepped) and commands thrusters 2 and 5 in turn; 2 is
    stuck off: observe() folds the residuals in and the controller names it."""
    ctrl = LingerMPC(short_mission, 10.0, MPCSettings(horizon=10))
    plant = _plant(short_mission)
    x = start_state(short_mission)
    ctrl.observe(x, 0.0, np.zeros(ctrl.nu))
    for k in range(1, 30):
        u = _excite(ctrl.nu, 2 + 3 * (k % 2), 0.3)  # sent over [t_{k-1}, t_k)
        delivered = u.copy()
        delivered[2] = 0.0
        x = plant.step(x, delivered)
        ctrl.observe(x, DT * k, u)
    assert ctrl.fault_estimate == {"2": "off"}, ctrl.fault_estimate
    assert ctrl.believed_failed == (2,)
    mask = ctrl.needs_excitation()
    assert mask.dtype == bool and mask.shape == (ctrl.nu,) and not mask[2] and not mask[5]
    # the next step plans without it
    out = ctrl.step(x, 3.0)
    assert out.u[2] == 0.0 and np.all(out.plan.inputs[:, 2] == 0.0)



def test_a_thruster_wrongly_held_off_is_given_back_once_excited(short_mission):
    """The controller plans with what the identification holds, not with a latch: thruster 2
    held off (a transient or a wrong identification) is carried while nothing is said about it,
    and given back when excitation pulses show it thrusting. The latch this replaces kept it
    off for the rest of the flight."""
    ctrl = LingerMPC(short_mission, 10.0, MPCSettings(horizon=10))
    plant = _plant(short_mission)
    x = start_state(short_mission)
    hold_off(ctrl, 2)
    ctrl.observe(x, 0.0, np.zeros(ctrl.nu))
    for k in range(1, 15):  # thruster 2 not commanded: no evidence, carried
        u = _excite(ctrl.nu, 5, 0.3)
        x = plant.step(x, u)
        ctrl.observe(x, DT * k, u)
    assert ctrl.believed_failed == (2,) and ctrl.fault_estimate == {"2": "off"}
    for k in range(15, 45):  # pulses on 2 and 5 in turn, all delivered
        u = _excite(ctrl.nu, 2 + 3 * (k % 2), 0.3)
        x = plant.step(x, u)
        ctrl.observe(x, DT * k, u)
    assert ctrl.fault_estimate == {}, ctrl.fault_estimate
    assert ctrl.believed_failed == () and ctrl.health.all()
    out = ctrl.step(x, 4.5)
    assert out.info.believed_failed == ()


@pytest.mark.parametrize("pattern", [lambda k: k % 2 == 0, lambda k: k < 10 or k > 25, lambda k: k % 3 == 0])
def test_no_stale_pairing_between_steps_and_observes(short_mission, pattern):
    """Observe gets the command sent over the period just ended; a step after an observe pairs
    the last observed state with the command sent since, given as ``u_sent``. On a perfect plant
    nothing is identified and no thruster is masked (a stale pairing shows as faults)."""
    ctrl = LingerMPC(short_mission, 10.0, MPCSettings(horizon=10))
    plant = _plant(short_mission)
    x = start_state(short_mission)
    u_prev = np.zeros(ctrl.nu)  # the command sent over the period just ended
    rng = np.random.default_rng(11)
    for k in range(60):
        t = DT * k
        if pattern(k):
            u_next = ctrl.step(x, t, u_sent=u_prev).u
        else:
            ctrl.observe(x, t, u_prev)
            u_next = rng.uniform(0.0, 0.4, ctrl.nu) * (rng.random(ctrl.nu) < 0.3)  # a supervisor's
        u_prev = u_next
        x = plant.step(x, u_next)
    assert ctrl.estimator.identifier.rows > 0 and ctrl.estimator.H.diagonal().max() > 9.0
    assert ctrl.fault_estimate == {}
    assert ctrl.believed_failed == ()


def test_observe_at_irregular_gaps_uses_the_real_span(short_mission):
    """Measurements two periods apart (the command held over both) pair with their real span."""
    ctrl = LingerMPC(short_mission, 10.0, MPCSettings(horizon=10))
    x = start_state(short_mission)
    rng = np.random.default_rng(3)
    m = RigidBodyModel.from_vehicle(short_mission.vehicle)
    plant = Dynamics(m, 2 * DT)
    ctrl.observe(x, 0.0, np.zeros(ctrl.nu))
    for k in range(1, 40):
        u = rng.uniform(0.0, 0.5, ctrl.nu) * (rng.random(ctrl.nu) < 0.4)
        x = plant.step(x, u)
        ctrl.observe(x, 2 * DT * k, u)
    assert ctrl.estimator.H.diagonal().min() > 9.0   # every thruster informed
    assert ctrl.fault_estimate == {}


def test_a_step_at_the_time_of_an_observe_forms_no_second_residual(short_mission):
    ctrl = LingerMPC(short_mission, 10.0, MPCSettings(horizon=10))
    x = start_state(short_mission)
    ctrl.observe(x, 0.0, np.zeros(ctrl.nu))
    x1 = _plant(short_mission).step(x, np.full(ctrl.nu, 0.2))
    ctrl.observe(x1, DT, np.full(ctrl.nu, 0.2))
    k = ctrl.estimator.identifier._k
    ctrl.step(x1, DT)
    assert ctrl.estimator.identifier._k == k


def test_observe_refuses_bad_arguments(short_mission):
    ctrl = LingerMPC(short_mission, 10.0, MPCSettings(horizon=10))
    x = start_state(short_mission)
    ctrl.step(x, 1.0)
    for bad, name in ((np.zeros(3), "u_sent"), (np.full(ctrl.nu, np.nan), "u_sent"), (np.full(ctrl.nu, -0.1), "u_sent"),
                      (np.full(ctrl.nu, 9.0), "u_sent"), ("abc", "u_sent")):
        with pytest.raises(InvalidArgumentError, match=name):
            ctrl.observe(x, 1.1, bad)
    with pytest.raises(InvalidArgumentError, match="t"):
        ctrl.observe(x, 0.5, np.zeros(ctrl.nu))     # before the step
    with pytest.raises(InvalidArgumentError, match="x"):
        ctrl.observe(np.zeros(5), 1.2, np.zeros(ctrl.nu))
    bad_q = x.copy()
    bad_q[3:7] = 0.0
    ctrl.observe(bad_q, 1.3, np.zeros(ctrl.nu))       # a sensor fault: not paired, no error
    assert ctrl._x_prev is None


# ---------------------------------------------------------------------------------------------
# set_limits
# ---------------------------------------------------------------------------------------------
@pytest.mark.parametrize("kw", [{"v_max": 0.0}, {"v_max": -0.1}, {"v_max": float("nan")}, {"v_max": 0.5},
                                {"w_max": float("inf")}, {"w_max": 0.2}, {"v_max": "0.1"}, {"w_max": True}])
def test_set_limits_refuses_bad_values(short_mission, kw):
    ctrl = LingerMPC(short_mission, 10.0, MPCSettings(horizon=10))
    with pytest.raises(InvalidArgumentError, match=next(iter(kw))):
        ctrl.set_limits(**kw)
    assert ctrl.limits == (0.2, 0.1)


def test_set_limits_bounds_the_boxes_and_the_flyby_progress_speed(three_points):
    mission = Mission("ell-f", Mode.FLYBY, three_points.points, three_points.station, three_points.vehicle, three_points.limits)
    ctrl = FlybyMPC(mission, 10.0, FlybySettings(horizon=10))
    assert ctrl.bpath.speed_limit(np.linspace(0, ctrl.path_length, 50)).max() > 0.1
    ctrl.set_limits(v_max=0.06)
    assert ctrl.limits == (0.06, 0.1)
    ctrl.set_limits(w_max=0.05)
    assert ctrl.limits == (0.06, 0.05)          # None keeps the other
    s = np.linspace(0, ctrl.path_length, 400)   # the box is per component: along the tangent
    assert np.max(ctrl.bpath.speed_limit(s) * np.max(np.abs(ctrl.bpath.tangent(s)), axis=1)) <= 0.06 + 1e-12
    plant = _plant(mission)
    x = start_state(mission)
    vmax_seen = 0.0
    for k in range(150):
        out = ctrl.step(x, DT * k)
        assert np.all(out.plan.progress[1:] - out.plan.progress[:-1] <= 0.06 * ctrl.knot_dt + 1e-6)
        x = plant.step(x, out.u)
        vmax_seen = max(vmax_seen, float(np.max(np.abs(x[7:10]))))
    assert 0.03 < vmax_seen <= 0.06 + 0.005
    v, w = ctrl._box_limits(np.full(ctrl.N, DT * 150))  # one limit per stage
    assert np.all(v <= 0.06) and np.all(w == 0.05)


@pytest.fixture(scope="module")
def diagonal(ref_vehicle):
    """One leg of 1.41 m along the y-z diagonal: the velocity box of set_limits (per component)
    lets the speed along it reach sqrt(2) times its limit."""
    return ball_mission(ref_vehicle, [(0.0, 0.0, [3.0, 0.0, 0.0]), (40.0, 0.0, [3.0, 1.0, 1.0])], name="diag",
                        mode=Mode.FLYBY)


def _fly(mission, ctrl, seconds):
    plant = _plant(mission)
    x = start_state(mission)
    xs = []
    for k in range(int(round(seconds / DT))):
        out = ctrl.step(x, DT * k)
        x = plant.step(x, out.u)
        xs.append(x)
    return np.array(xs)


def test_set_stop_speeds_holds_the_speed_itself_where_set_limits_holds_its_components(diagonal):
    """A recovery certifies a speed (its stops are judged at |v|); set_limits bounds each velocity
    component, so on a diagonal the flown speed exceeds it. The cruise of set_stop_speeds holds
    the speed itself."""
    loose = FlybyMPC(diagonal, 10.0, FlybySettings(horizon=10))
    loose.set_limits(v_max=0.06)
    speed = np.linalg.norm(_fly(diagonal, loose, 20.0)[:, 7:10], axis=1)
    assert speed.max() > 0.07                                   # the box allows ~0.081 along (0, 1, 1)/sqrt(2)
    held = FlybyMPC(diagonal, 10.0, FlybySettings(horizon=10))
    held.set_limits(v_max=0.06)
    held.set_stop_speeds(0.06)
    assert held.stop_speeds == (0.06, None, None)
    assert held.bpath.speed_limit(np.linspace(0, held.path_length, 300)).max() <= 0.06 + 1e-12
    speed = np.linalg.norm(_fly(diagonal, held, 20.0)[:, 7:10], axis=1)
    assert 0.05 < speed.max() <= 0.06 + 0.003
    held.set_stop_speeds()                                      # all None: the caps go
    assert held.stop_speeds == (None, None, None)
    assert held.bpath.speed_limit(np.linspace(0, held.path_length, 300)).max() > 0.07


def test_the_end_profile_brings_the_vehicle_in_within_its_speeds(diagonal):
    """With an end approach (the speed at most d / 8 at d short of the end, as a stop needing a
    turn first asks), the progress speed is capped to what a box of speeds / sqrt(3) allows along
    the path, and the vehicle flies within the profile all the way in, and arrives."""
    ctrl = FlybyMPC(diagonal, 10.0, FlybySettings(horizon=10))
    ctrl.set_limits(v_max=0.06)
    dist = 1.0 * np.linspace(0.0, 1.0, 25) ** 2
    speeds = dist / 8.0
    ctrl.set_stop_speeds(0.06, dist, speeds)
    _, d_got, v_got = ctrl.stop_speeds
    assert np.array_equal(d_got, dist) and np.allclose(v_got, speeds)
    bp = ctrl.bpath
    s = np.linspace(0.0, ctrl.path_length, 500)
    tmax = np.max(np.abs(bp.tangent(s)), axis=1)
    allowed = np.interp(ctrl.path_length - s, dist, speeds / np.sqrt(3.0), right=np.inf) / tmax
    assert np.all(bp.speed_limit(s) <= allowed + 1e-12)
    xs = _fly(diagonal, ctrl, 60.0)
    left = np.linalg.norm(xs[:, 0:3] - diagonal.points[-1].r, axis=1)
    speed = np.linalg.norm(xs[:, 7:10], axis=1)
    assert np.all(speed <= np.interp(left, dist, speeds, right=np.inf) + 0.002)
    assert left[-1] < 0.05


@pytest.mark.parametrize("kw, field", [({"cruise": 0.0}, "cruise"), ({"cruise": float("nan")}, "cruise"),
                                       ({"distances": [0.0, 1.0]}, "distances"),
                                       ({"distances": [0.0, 1.0], "speeds": [0.0]}, "distances"),
                                       ({"distances": [0.5, 0.2], "speeds": [0.0, 0.1]}, "distances"),
                                       ({"distances": [-0.1, 0.2], "speeds": [0.0, 0.1]}, "distances"),
                                       ({"distances": [0.0, 0.2], "speeds": [0.0, -0.1]}, "distances"),
                                       ({"distances": [0.0, 0.2], "speeds": [0.0, float("inf")]}, "distances"),
                                       ({"distances": "ab", "speeds": "cd"}, "distances")])
def test_set_stop_speeds_refuses_bad_values(diagonal, kw, field):
    ctrl = FlybyMPC(diagonal, 10.0, FlybySettings(horizon=10))
    before = ctrl.bpath.speed_limit(np.linspace(0, ctrl.path_length, 50))
    with pytest.raises(InvalidArgumentError, match=field):
        ctrl.set_stop_speeds(**kw)
    assert ctrl.stop_speeds == (None, None, None)
    assert np.array_equal(ctrl.bpath.speed_limit(np.linspace(0, ctrl.path_length, 50)), before)


# ---------------------------------------------------------------------------------------------
# resume
# ---------------------------------------------------------------------------------------------
def _flyby(three_points):
    mission = Mission("ell-f", Mode.FLYBY, three_points.points, three_points.station, three_points.vehicle, three_points.limits)
    return mission, FlybyMPC(mission, 10.0, FlybySettings(horizon=10))


def test_flyby_resume_continues_from_the_vehicle_on_the_path(three_points):
    mission, ctrl = _flyby(three_points)
    plant = _plant(mission)
    x = start_state(mission)
    k = 0
    while ctrl._s_anchor < 0.8:
        out = ctrl.step(x, DT * k)
        x = plant.step(x, out.u)
        k += 1
    s_before = ctrl._s_anchor
    # a hold: the vehicle is stopped where it is (the fallback), observed for 5 s
    x[7:13] = 0.0
    for j in range(50):
        ctrl.observe(x, DT * (k + j), np.zeros(ctrl.nu))
    t = DT * (k + 50)
    ctrl.resume(x, t)
    out = ctrl.step(x, t)
    s_proj = ctrl._s_anchor
    assert abs(s_proj - s_before) < 0.1 and s_proj > 0.6, (s_before, s_proj)
    assert out.plan.progress[0] == pytest.approx(s_proj)
    assert ctrl._t_plan == t


def test_flyby_resume_never_skips_a_point_not_yet_passed(three_points):
    """The vehicle stopped near the route's end before passing point 1: the progress stays at or
    before point 1 (it is flown to first), and never goes back to the start."""
    mission, ctrl = _flyby(three_points)
    x = start_state(mission)
    ctrl.step(x, 0.0)
    ctrl._s_anchor = 0.5
    x2 = x.copy()
    x2[0:3] = [3.0, 1.2, 1.1]                      # near the last point (not yet passed point 1)
    ctrl.resume(x2, 1.0)
    ctrl.step(x2, 1.0)
    s1 = float(ctrl.bpath.s_points[1])
    assert 0.5 - 1e-9 <= ctrl._s_anchor <= s1 + 1e-9
    # far behind the last progress: not back to the start either
    ctrl._s_anchor = 1.5
    x3 = x.copy()
    ctrl.resume(x3, 2.0)
    assert ctrl._s_anchor >= 0.5 - 1e-9


def test_resume_forgets_the_plan_not_the_identification(short_mission):
    ctrl = LingerMPC(short_mission, 10.0, MPCSettings(horizon=10))
    h = np.ones(ctrl.nu, bool)
    h[4] = False
    ctrl.set_health(h)
    hold_off(ctrl, 6)
    x = start_state(short_mission)
    ctrl.step(x, 0.0)
    ctrl.step(x, 0.1)
    k_before = ctrl.estimator.identifier._k
    ctrl.resume(x, 2.0)
    assert ctrl._xbar is None and ctrl.traj.z_prev is None
    assert ctrl.believed_failed == (4, 6) and ctrl.estimator.identifier._k == k_before
    with pytest.raises(InvalidArgumentError, match="t"):
        ctrl.resume(x, 1.0)
    bad = x.copy()
    bad[3:7] = np.nan
    with pytest.raises(InvalidArgumentError, match="x"):
        ctrl.resume(bad, 3.0)


def test_linger_resume_retimes_the_rest_of_the_schedule(three_points):
    ctrl = LingerMPC(three_points, 10.0, MPCSettings(horizon=10))
    sch0 = ctrl.schedule
    plant = _plant(three_points)
    x = start_state(three_points)
    for k in range(60):                       # 6 s into leg 0 (arrival at 15 s)
        out = ctrl.step(x, DT * k)
        x = plant.step(x, out.u)
    t_hold = DT * 59
    x[7:13] = 0.0
    t = t_hold + 7.0                          # held 7 s
    ctrl.resume(x, t)
    sch = ctrl.schedule
    assert sch is not sch0
    # the point being flown to and every later one arrive (at least) 7 s later
    assert sch.arrivals[1] >= sch0.arrivals[1] + 7.0 - 1e-9
    assert sch.arrivals[-1] >= sch0.arrivals[-1] + 7.0 - 1e-9
    assert sch.t_end >= sch0.t_end + 7.0 - 1e-9
    # the reference starts where the vehicle is, at rest
    ref = sch.states(np.array([t]))[0]
    np.testing.assert_allclose(ref[0:3], x[0:3], atol=1e-9)
    # one delay per mission leg, summing to the last arrival's lateness
    assert len(sch.delays) == 2 and sch.total_delay == pytest.approx(sch.arrivals[-1] - three_points.points[-1].t)
    assert sch.delays[0] >= 7.0 - 1e-9
    # it flies on and gets there
    for k in range(400):
        out = ctrl.step(x, t + DT * k)
        x = plant.step(x, out.u)
    assert np.linalg.norm(x[0:3] - three_points.points[-1].r) < 0.05


def test_linger_resume_during_a_linger_finishes_it(three_points):
    ctrl = LingerMPC(three_points, 10.0, MPCSettings(horizon=10))
    sch0 = ctrl.schedule
    x = start_state(three_points)
    x[0:3] = three_points.points[1].r
    t_hold = sch0.arrivals[1] + 1.0           # 1 s into the 3 s linger at point 1
    ctrl.step(x, t_hold)
    ctrl.resume(x, t_hold + 4.0)
    sch = ctrl.schedule
    assert sch.legs[0].t_dep == pytest.approx(t_hold + 4.0 + 2.0)   # the 2 s left of the linger
    assert sch.arrivals[-1] >= sch0.arrivals[-1] + 4.0 - 1e-9


def test_linger_arrivals_stay_indexed_by_mission_point_after_a_resume(three_points):
    """A resume on the second leg re-times a schedule of two points (where the vehicle resumed,
    and point 2): ``schedule.arrivals[1]`` is then point 2's, and ``schedule.arrivals[2]`` does not
    exist. ``qpmpc run``'s summary read the hold windows from it by mission index, so a linger
    flight that resumed after point 1 crashed after flying (IndexError) or gave a later point's
    window. ``LingerMPC.arrivals`` keeps the mission's indexing."""
    from sim.flight import _holds

    ctrl = LingerMPC(three_points, 10.0, MPCSettings(horizon=10))
    a0 = ctrl.arrivals
    assert a0 == tuple(ctrl.schedule.arrivals) and len(a0) == 3
    x = start_state(three_points)
    x[0:3] = [3.0, 1.2, 0.4]                 # a third of the way along leg 1 (point 1 -> point 2)
    t_hold = a0[1] + 3.0 + 4.0               # leg 1 departs at a0[1] + 3 s (the linger)
    ctrl.step(x, t_hold)
    ctrl.resume(x, t_hold + 5.0)
    assert len(ctrl.schedule.arrivals) == 2  # (the resume point, point 2)
    a = ctrl.arrivals
    assert len(a) == 3
    assert a[0] == a0[0] and a[1] == a0[1]   # points already reached keep their arrival
    assert a[2] == ctrl.schedule.arrivals[1] and a[2] >= a0[2] + 5.0 - 1e-9
    times = np.arange(0.0, a[2] + 3.0, DT)
    states = np.tile(x, (len(times), 1))
    holds = _holds(three_points, ctrl, times, states)
    assert [h["point"] for h in holds] == [1, 2]
    assert holds[0]["t_start_s"] == pytest.approx(a0[1]) and holds[1]["t_start_s"] == pytest.approx(a[2])
    assert holds[1]["t_end_s"] == pytest.approx(a[2] + 2.0)


def test_a_flyby_resumed_at_rest_turns_first_where_the_leg_cannot_be_pushed_along(three_points):
    """Thrusters 4 and 5 (the only +y pushers) off, resumed at rest on the first leg (+y) at the
    points' attitude: at rest with no thrust the QP shows no coupling from attitude to
    translation, so without the departure turn the plan never turns and the vehicle never
    leaves (campaign seed 2026, row 26: 4 mm/s for 500 s). With it the reference turns first."""
    from qpmpc.flyby import FlybySettings

    fly = dataclasses.replace(three_points, mode=Mode.FLYBY)
    ys = {}
    for dep in (True, False):
        ctrl = FlybyMPC(fly, 10.0, FlybySettings(departure_turns=dep))
        plant = _plant(fly)
        x = start_state(fly)
        x[0:3] = [3.0, 0.1, 0.0]
        hold_off(ctrl, 4)
        hold_off(ctrl, 5)
        ctrl.step(x, 0.0)
        ctrl.resume(x, 1.0)
        assert (ctrl._departure is not None) == dep
        for k in range(200):                  # 20 s
            out = ctrl.step(x, 1.0 + DT * k)
            u = out.u.copy()
            u[[4, 5]] = 0.0
            x = plant.step(x, u)
        ys[dep] = float(x[1])
    assert ys[False] < 0.12                   # still where it resumed
    assert ys[True] > 0.5                     # on its way along the leg


def test_a_flyby_stalled_on_a_leg_it_cannot_push_along_turns_first(three_points):
    """The same vehicle (4 and 5 off, nothing pushes along +y) starting at rest at the first
    point, no resume: slower than STALL_SPEED_MPS for STALL_S on the leg, it gets the departure
    turn a resume gets, and leaves. Without it the plan never turns (recovery row 140, 7 off,
    coasted 200 s at 0.035 m/s out of WP3, its leg along body -y). The push is judged along the
    leg, from the point: the progress may stand a hair short of it."""
    from qpmpc.flyby import STALL_S, FlybySettings

    fly = dataclasses.replace(three_points, mode=Mode.FLYBY)
    ys, when = {}, {}
    for dep in (True, False):
        ctrl = FlybyMPC(fly, 10.0, FlybySettings(departure_turns=dep))
        plant = _plant(fly)
        x = start_state(fly)
        hold_off(ctrl, 4)
        hold_off(ctrl, 5)
        for k in range(250):                  # 25 s
            out = ctrl.step(x, DT * k)
            if ctrl._departure is not None and dep not in when:
                when[dep] = DT * k
            u = out.u.copy()
            u[[4, 5]] = 0.0
            x = plant.step(x, u)
        ys[dep] = float(x[1])
    assert False not in when and ys[False] < 0.05  # never turned, never left
    assert STALL_S <= when[True] <= STALL_S + 1.0
    assert ys[True] > 0.5                          # on its way along the leg


def test_no_stall_turn_with_more_than_stall_max_off_thrusters_believed_off(three_points):
    """Three off (4, 5 and 8): past STALL_MAX_OFF the stall is left to the planner (and the
    monitor), as before the stall turns."""
    from qpmpc.flyby import STALL_MAX_OFF, STALL_S, FlybySettings

    assert STALL_MAX_OFF == 2
    fly = dataclasses.replace(three_points, mode=Mode.FLYBY)
    ctrl = FlybyMPC(fly, 10.0, FlybySettings())
    plant = _plant(fly)
    x = start_state(fly)
    for j in (4, 5, 8):
        hold_off(ctrl, j)
    for k in range(int((STALL_S + 3.0) / DT)):
        out = ctrl.step(x, DT * k)
        u = out.u.copy()
        u[[4, 5, 8]] = 0.0
        x = plant.step(x, u)
    assert ctrl._departure is None and ctrl._departure_leg == -1


def test_the_departure_turn_makes_the_direction_pushable():
    """The smallest turn after which +y is pushable with 4 and 5 off is large (nothing pushes
    along +y, nor along any direction with a +y component), and the exact LP confirms it;
    a direction already pushable needs none."""
    from qpmpc.builders import reference_vehicle
    from qpmpc.rotation import quat_exp, quat_to_rot
    from qpmpc.turning import Capability, departure_turn, force_capability

    veh = reference_vehicle()
    M = np.asarray(veh.allocation, dtype=float)
    hi = np.asarray(veh.f_max, dtype=float).copy()
    nom = Capability(M, np.zeros(12), hi, 200)
    hi[[4, 5]] = 0.0
    cap = Capability(M, np.zeros(12), hi, 200)
    exact = (M, np.zeros(12), hi)
    b = np.array([0.0, 1.0, 0.0])
    assert force_capability(*exact, b[None])[0] == 0.0
    delta = departure_turn(b, cap, nom, exact=exact)
    assert delta is not None and np.linalg.norm(delta) >= np.deg2rad(80)
    b_after = quat_to_rot(quat_exp(delta[None]))[0].T @ b
    assert b_after[1] <= 1e-9                 # no +y component left
    assert force_capability(*exact, b_after[None])[0] >= 0.3 * float(nom(b)[0])
    np.testing.assert_array_equal(departure_turn(np.array([0.0, -1.0, 0.0]), cap, nom, exact=exact), np.zeros(3))
