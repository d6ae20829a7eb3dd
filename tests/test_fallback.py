"""Stop-and-hold against the rigid-body model (RK4, no MuJoCo): brake, hold, back away, faults."""

import numpy as np
import pytest

from qpmpc.dynamics import Dynamics, RigidBodyModel
from qpmpc.rotation import quat_error, quat_exp, quat_to_rot
from qpmpc.station import Body, Box, Ellipsoid, Station
from qpmpc.vehicle import Thruster, Vehicle
from safety import margins
from safety.fallback import StopAndHold
from safety.world import FclWorld

# /work/shared/reference/freeflyer.yaml: T0..T11 positions [m] and force directions, 0.5 N each
_POS = [(-0.17, 0, 0.12), (-0.17, 0, -0.12), (0.17, 0, 0.12), (0.17, 0, -0.12), (0.12, -0.17, 0), (-0.12, -0.17, 0),
        (0.12, 0.17, 0), (-0.12, 0.17, 0), (0, 0.12, -0.17), (0, -0.12, -0.17), (0, 0.12, 0.17), (0, -0.12, 0.17)]
_DIR = [(1, 0, 0)] * 2 + [(-1, 0, 0)] * 2 + [(0, 1, 0)] * 2 + [(0, -1, 0)] * 2 + [(0, 0, 1)] * 2 + [(0, 0, -1)] * 2
DT = 0.1
SUB = 5  # plant substeps per control period


@pytest.fixture(scope="module")
def vehicle():
    thr = tuple(Thruster(np.array(p, float), np.array(d, float), 0.5) for p, d in zip(_POS, _DIR))
    return Vehicle("ref_inspector_10kg", 10.0, np.diag([0.1989, 0.1850, 0.2104]), 0.3, 40.0, thr, 0.3, 0.15)


def _fly(vehicle, fb, x0, seconds, *, plant_failed=(), plant_stuck=(), observe=None):
    """Closed loop: fallback at DT, plant = RK4 of the same rigid body at DT/SUB with faults.
    ``observe(fb, x)``: called after each step of the fallback with the state it was given."""
    plant = Dynamics(RigidBodyModel.from_vehicle(vehicle), DT / SUB)
    x = np.array(x0, float)
    xs, us = [x.copy()], []
    for _ in range(int(round(seconds / DT))):
        u = fb.step(x)
        assert u.shape == (12,) and np.all(np.isfinite(u))
        assert np.all(u >= 0) and np.all(u <= vehicle.f_max)
        assert np.all(u[~fb.healthy] == 0)
        if observe is not None:
            observe(fb, x)
        ua = u.copy()
        ua[list(plant_failed)] = 0.0
        ua[list(plant_stuck)] = vehicle.f_max[list(plant_stuck)]
        for _ in range(SUB):
            x = plant.step(x, ua)
        xs.append(x.copy())
        us.append(u)
    return np.array(xs), np.array(us)


def _mask(*failed):
    m = np.ones(12, bool)
    m[list(failed)] = False
    return m


def test_brakes_and_holds_nominal(vehicle):
    q0 = quat_exp(np.array([0.2, -0.4, 0.7]))
    v0 = np.array([0.25, 0.0, 0.0])
    fb = StopAndHold(vehicle, DT, None)
    X, _ = _fly(vehicle, fb, np.r_[1.0, 2.0, 3.0, q0, v0, 0, 0, 0], 40.0)
    assert fb.phase == "hold"
    # brakes at the full 0.1 m/s^2 against v (the velocity is not along a body axis here, so the
    # force polytope gives more): rest no further than the single-axis stop
    assert np.linalg.norm(fb.r_hold - [1.0, 2.0, 3.0]) <= 0.25**2 / 0.2 + 0.25 * DT + 1e-6
    last = X[-200:]  # the last 20 s
    assert np.max(np.linalg.norm(last[:, 0:3] - fb.r_hold, axis=1)) < 0.01
    assert np.max(np.linalg.norm(last[:, 7:10], axis=1)) < 1e-3
    assert np.max(np.linalg.norm(quat_error(last[:, 3:7], q0), axis=1)) < 0.01
    assert np.max(np.linalg.norm(last[:, 10:13], axis=1)) < 1e-3


def test_brakes_and_holds_with_four_failures(vehicle):
    """0, 2, 7, 9 stuck off. With 0 and 2 gone, every body-x force comes with a y torque
    (tau_y = -0.12 F_x), so braking along x spins the vehicle up: position is held to a few cm,
    the attitude is not (the rate is only damped with the torque that is left)."""
    failed = (0, 2, 7, 9)
    rng = np.random.default_rng(2)
    for v0 in (np.array([1.0, 0.0, 0.0]), rng.normal(size=3)):
        v0 = 0.25 * v0 / np.linalg.norm(v0)
        fb = StopAndHold(vehicle, DT, _mask(*failed))
        X, U = _fly(vehicle, fb, np.r_[0, 0, 0, 0, 0, 0, 1, v0, 0, 0, 0], 50.0, plant_failed=failed)
        assert fb.phase == "hold"
        assert np.linalg.norm(fb.r_hold) < 1.0  # it did stop, well within a metre
        last = X[-200:]
        assert np.max(np.linalg.norm(last[:, 0:3] - fb.r_hold, axis=1)) < 0.05
        assert np.max(np.linalg.norm(last[:, 7:10], axis=1)) < 0.01
        assert np.all(U[:, list(failed)] == 0)


def test_turns_first_when_the_needed_force_is_gone(vehicle):
    """T2 failed: no -x force without torque. Moving along +x it turns about a clean axis first."""
    fb = StopAndHold(vehicle, DT, _mask(2))
    X, _ = _fly(vehicle, fb, np.r_[0, 0, 0, 0, 0, 0, 1, 0.25, 0, 0, 0, 0, 0], 60.0, plant_failed=(2,))
    assert fb.phase == "hold"
    last = X[-200:]
    assert np.max(np.linalg.norm(last[:, 0:3] - fb.r_hold, axis=1)) < 0.05
    assert np.max(np.linalg.norm(last[:, 7:10], axis=1)) < 0.01
    assert np.max(np.linalg.norm(last[:, 10:13], axis=1)) < 0.02
    assert fb.r_hold[0] < 3.0


def test_compensates_a_stuck_on_thruster(vehicle):
    stuck = np.zeros(12, bool)
    stuck[4] = True  # +y, 0.5 N forced
    fb = StopAndHold(vehicle, DT, None, stuck_on_mask=stuck)
    X, U = _fly(vehicle, fb, np.r_[0, 0, 0, 0, 0, 0, 1, 0, 0, 0.1, 0, 0, 0], 40.0, plant_stuck=(4,))
    assert fb.phase == "hold"
    last = X[-200:]
    assert np.max(np.linalg.norm(last[:, 0:3] - fb.r_hold, axis=1)) < 0.02
    assert np.all(U[:, 4] == 0)  # it is not healthy: never commanded


def test_backs_away_from_a_close_body(vehicle):
    wall = Body("wall", Box(np.array([4.0, 4.0, 0.2])), np.array([0.0, 0.0, -0.1]), np.array([0, 0, 0, 1.0]),
                Ellipsoid(np.zeros(3), np.ones(3), np.array([0, 0, 0, 1.0])))
    world = FclWorld(Station("s", (wall,)))
    fb = StopAndHold(vehicle, DT, None, world=world)
    x0 = np.r_[0.5, 0.2, 0.35, 0, 0, 0, 1, 0.02, 0, -0.02, 0, 0, 0]  # 0.05 m clearance, drifting in
    X, _ = _fly(vehicle, fb, x0, 40.0)
    assert fb.phase == "hold" and fb.backed_away_m > 0.2
    assert world.clearance(fb.r_hold, vehicle.radius).distance == pytest.approx(margins.FALLBACK_STANDOFF_M, abs=1e-3)
    clear = np.array([world.clearance(p, vehicle.radius).distance for p in X[:, 0:3]])
    assert clear.min() > 0.0
    assert clear[-1] == pytest.approx(margins.FALLBACK_STANDOFF_M, abs=0.01)
    # the approach speed cap
    assert np.max(np.linalg.norm(X[50:, 7:10], axis=1)) <= margins.FALLBACK_APPROACH_SPEED_MPS * 1.2


@pytest.mark.parametrize("bad", [
    np.full(13, np.nan),
    np.r_[0, 0, 0, 0, 0, 0, 1, np.nan, 0, 0, 0, 0, 0],
    np.r_[0, 0, 0, 0, 0, 0, 0, 0.1, 0, 0, 0, 0, 0],  # zero quaternion
    np.r_[np.inf, 0, 0, 0, 0, 0, 1, 0, 0, 0, 0, 0, 0],
    np.zeros(12),
    "not a state",
])
def test_bad_state_gives_zero_command(vehicle, bad):
    fb = StopAndHold(vehicle, DT, None)
    u = fb.step(bad)
    assert u.shape == (12,) and np.all(u == 0)


def test_commands_finite_and_bounded_for_wild_states(vehicle):
    rng = np.random.default_rng(99)
    for failed in ((), (0, 2, 7, 9), (1, 5, 11)):
        fb = StopAndHold(vehicle, DT, _mask(*failed))
        for _ in range(60):
            x = np.r_[rng.normal(size=3) * 100, rng.normal(size=4), rng.normal(size=3) * 5, rng.normal(size=3) * 10]
            u = fb.step(x)
            assert np.all(np.isfinite(u)) and np.all(u >= 0) and np.all(u <= vehicle.f_max)
            assert np.all(u[list(failed)] == 0)
            if rng.random() < 0.2:
                fb.reset()


def test_rejects_bad_construction(vehicle):
    with pytest.raises(ValueError):
        StopAndHold(vehicle, 0.0, None)
    with pytest.raises(ValueError):
        StopAndHold(vehicle, DT, np.ones(3, bool))


def test_runaway_guard_puts_a_wrongly_suspected_thruster_back(vehicle):
    """T3 stuck on (known) and T1, the only thruster that can cancel it, wrongly left out on
    suspicion: the vehicle speeds up under the fallback, the guard re-enables T1 (T3 stays out)
    and the vehicle stops."""
    stuck = np.zeros(12, bool)
    stuck[3] = True
    relax = np.zeros(12, bool)
    relax[1] = True
    fb = StopAndHold(vehicle, DT, _mask(1), stuck_on_mask=stuck)
    fb.set_health(_mask(1), stuck, relax_mask=relax)
    X, U = _fly(vehicle, fb, np.r_[0, 0, 0, 0, 0, 0, 1, 0.1, 0.1, 0, 0, 0, 0], 50.0, plant_stuck=(3,))
    assert fb.guard_trips == 1
    assert fb.healthy[1] and not fb.healthy[3] and fb.stuck_on[3]
    assert fb.phase == "hold"
    assert np.max(np.linalg.norm(X[-100:, 7:10], axis=1)) < 0.01
    assert np.all(U[:, 3] == 0)


def test_a_stalled_brake_puts_thrusters_a_wrong_estimate_left_out_back(vehicle):
    """Nine healthy thrusters wrongly believed failed (a controller's identification under
    navigation noise did this on the reference flyby): the three left cannot brake along the
    velocity, so the speed does not fall; the guard re-enables the relaxable ones and the vehicle
    stops within a few seconds (before: it coasted on at 0.29 m/s for 60 s, 6.7 m off the path)."""
    left_out = (0, 1, 2, 3, 6, 7, 8, 10, 11)
    relax = ~_mask(*left_out)
    fb = StopAndHold(vehicle, DT, _mask(*left_out))
    fb.set_health(_mask(*left_out), None, relax_mask=relax)
    v0 = np.array([0.2, 0.2, 0.0])
    X, _ = _fly(vehicle, fb, np.r_[0, 0, 0, 0, 0, 0, 1, v0, 0, 0, 0], 30.0)
    assert fb.guard_trips == 1 and fb.healthy.all()
    assert fb.phase == "hold"
    k_stop = int(np.argmax(np.linalg.norm(X[:, 7:10], axis=1) < 0.01))
    assert 0 < k_stop * DT < 3.0 + 0.1 * 30 + 5.0  # the stall window, then a healthy stop
    assert np.linalg.norm(X[k_stop, 0:3]) < 2.5


def test_runaway_guard_does_not_trip_on_a_nominal_hold_or_back_away(vehicle):
    relax = np.zeros(12, bool)
    relax[5] = True
    fb = StopAndHold(vehicle, DT, _mask(5))
    fb.set_health(_mask(5), None, relax_mask=relax)
    _fly(vehicle, fb, np.r_[0, 0, 0, 0, 0, 0, 1, 0.25, 0, 0, 0, 0, 0], 30.0, plant_failed=(5,))
    assert fb.guard_trips == 0 and fb.phase == "hold" and not fb.healthy[5]


@pytest.mark.parametrize("failed, v0", [((6, 7), (0.0, 0.116, 0.0)), ((2,), (0.2, 0.0, 0.0)), ((10, 11), (0.0, 0.0, 0.15))])
def test_a_turn_obeys_the_fallback_rate_limit_and_stops_within_the_planned_distance(vehicle, failed, v0):
    """The turn flies the rate-capped profile reachability assumes, so the stop the monitor
    predicted is the stop the fallback makes (issue 9's coasting case first: T6, T7 failed while
    moving +y at 0.116 m/s)."""
    from safety.reach import braking

    x0 = np.r_[3.0, 0.709, 0.0, 0, 0, 0, 1, v0, 0, 0, 0]
    b = braking(vehicle, x0, DT, _mask(*failed), None, axis_turns=True)
    assert b.strategy == "turn_first"
    fb = StopAndHold(vehicle, DT, _mask(*failed))
    X, _ = _fly(vehicle, fb, x0, 40.0, plant_failed=failed)
    assert fb.phase == "hold"
    w = np.linalg.norm(X[:, 10:13], axis=1)
    assert np.max(w) <= margins.FALLBACK_MAX_RATE_RADPS * 1.02
    speed = np.linalg.norm(X[:, 7:10], axis=1)
    k_stop = int(np.argmax(speed < 0.01))
    travelled = float(np.linalg.norm(X[k_stop, 0:3] - x0[0:3]))
    assert travelled <= b.distance  # the monitor's estimate (0.8 of the deceleration) is conservative
    assert travelled > 0.5 * b.distance  # and not wildly so


def test_a_stalled_brake_sets_aside_thrusters_that_give_nothing(vehicle):
    """T2 and T3 (the -x pushers) failed off and nobody has named them: braking a +x velocity
    commands them and nothing happens. The stall test sees the commanded velocity change not
    delivered, sets them aside, and the fallback turns and stops the vehicle (before: it coasted
    on at 0.2 m/s, commanding the dead pair, for as long as it flew)."""
    fb = StopAndHold(vehicle, DT, _mask())
    X, U = _fly(vehicle, fb, np.r_[0, 0, 0, 0, 0, 0, 1, 0.2, 0, 0, 0, 0, 0], 80.0, plant_failed=(2, 3))
    assert fb.dead_trips == 1 and sorted(np.flatnonzero(fb.dead)) == [2, 3]
    assert not fb.healthy[2] and not fb.healthy[3] and fb.healthy.sum() == 10
    assert fb.phase == "hold"
    assert np.max(np.linalg.norm(X[-50:, 7:10], axis=1)) < 0.01
    assert np.all(U[-50:, [2, 3]] == 0)
    fb.set_health(_mask(), None)  # a later health update keeps what the brake showed
    assert not fb.healthy[2] and not fb.healthy[3]


def test_a_brake_that_pushes_but_cannot_decelerate_sets_nothing_aside(vehicle):
    """The thrusters commanded deliver what they are asked (a wrong estimate left too few): not
    the dead-thruster case; the guard's relaxing puts the others back instead."""
    left_out = (0, 1, 2, 3, 6, 7, 8, 10, 11)
    fb = StopAndHold(vehicle, DT, _mask(*left_out))
    fb.set_health(_mask(*left_out), None, relax_mask=~_mask(*left_out))
    _fly(vehicle, fb, np.r_[0, 0, 0, 0, 0, 0, 1, 0.2, 0.2, 0.0, 0, 0, 0], 30.0)
    assert fb.dead_trips == 0 and not fb.dead.any() and fb.guard_trips == 1


def _random_states(seed, n, speed, rate_sigma):
    """benchmarks/fallback_stops.py's seeded states (random attitude and velocity direction,
    small rates), from the benchmark itself."""
    import importlib.util
    from pathlib import Path

    path = Path(__file__).resolve().parents[1] / "benchmarks" / "fallback_stops.py"
    spec = importlib.util.spec_from_file_location("fallback_stops", path)
    bench = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(bench)
    return list(bench.states(seed, n, speed, rate_sigma))


def _fly_fallback(vehicle, failed, x0, seconds):
    """The fallback from ``x0`` with ``failed`` off and known, RK4 plant; (x, fallback, steps of a
    coupled turn flown from under the hold speed, time the hold was first latched)."""
    fb = StopAndHold(vehicle, DT, _mask(*failed))
    seen = {"steps": 0, "turning_at_rest": 0, "hold_at": None}

    def observe(fb, x):
        seen["steps"] += 1
        if fb.phase == "turn" and fb._coupled and np.linalg.norm(x[7:10]) < 0.01:
            seen["turning_at_rest"] += 1
        if seen["hold_at"] is None and fb.phase == "hold":
            seen["hold_at"] = seen["steps"] * DT

    X, _ = _fly(vehicle, fb, x0, seconds, plant_failed=failed, observe=observe)
    return X[-1], fb, seen["turning_at_rest"], seen["hold_at"]


def test_a_coupled_turn_ends_when_the_vehicle_has_come_to_rest(vehicle):
    # 0, 1, 8, 10 off (campaign seed 2027 row 1528's set): torque about all three axes, clean
    # about z only, so the fallback turns with coupled thrusters. From the second of
    # benchmarks/fallback_stops.py's seed-11 states the turn's braking force brings the vehicle
    # to rest before the turn is done; turning on, its couples set the vehicle moving again.
    # (The second state was this case until the coupled turn chose its push, rate and aim from
    # its own pushes, session 11; the ninth until a slow coupled turn facing the velocity asked
    # for braking force, session 15, which brings the second one to rest in its turn again.)
    x0 = _random_states(11, 20, 0.25, 0.02)[1]
    x, fb, turning_at_rest, hold_at = _fly_fallback(vehicle, (0, 1, 8, 10), x0, 60.0)
    assert fb.coupled_turns >= 1
    assert turning_at_rest == 0
    assert fb.phase == "hold" and np.linalg.norm(x[7:10]) < 0.01
    assert hold_at is not None and fb.coupled_rests >= 1
    assert np.linalg.norm(x[0:3] - x0[0:3]) < 1.5


def test_a_slow_coupled_turn_asks_for_no_braking_force(vehicle):
    # 6 and 8 off, the sixth seed-11 state: asked for braking force below 0.1 m/s, the coupled
    # turn got 0.4 N mostly across the velocity, which turned the velocity with the body at the
    # turn's own 0.5 rad/s; the push direction stayed 110 to 120 degrees from -v and the vehicle
    # circled at 0.07 to 0.1 m/s for the whole minute. Turning with torque alone below that
    # speed, it stops.
    x0 = _random_states(11, 20, 0.25, 0.02)[5]
    x, fb, _, hold_at = _fly_fallback(vehicle, (6, 8), x0, 60.0)
    assert fb.coupled_turns >= 1
    # at rest in the hold; it may keep a slow spin: with 6 off, torque about -z comes only with
    # thruster 5's push, and the hold does not buy a despin with translation
    assert fb.phase == "hold" and np.linalg.norm(x[7:10]) < 0.01
    assert hold_at is not None and hold_at < 45.0  # 33.6 s measured
    assert np.linalg.norm(x[0:3] - x0[0:3]) < 1.5


def test_a_slow_coupled_turn_that_faces_the_velocity_brakes_on_the_way(vehicle):
    # The other side of the test above: a slow coupled turn asks for no braking force while its
    # force would be across the velocity, but once the body faces the velocity (the brake's
    # own test: at least half of its demand torque-free) it does. Census seed 2028, row 448
    # (2, 5, 8, 9 off) spent the last 3.3 s of such a turn at 0.098 m/s with thrusters 0 and 1
    # already facing the velocity, and went 0.10 m into a keep-out. The seventh seed-11 state,
    # 0, 1, 8, 10 off: travel 1.06 m when the turn only turned, 0.77 m now.
    x0 = _random_states(11, 20, 0.25, 0.02)[6]
    fb = StopAndHold(vehicle, DT, _mask(0, 1, 8, 10))
    slow_turn = []  # per step: a coupled turn under the re-aim speed (and above the hold speed)

    def observe(fb, x):
        slow_turn.append(fb.phase == "turn" and fb._coupled and 0.01 <= np.linalg.norm(x[7:10]) < 0.1)

    X, U = _fly(vehicle, fb, x0, 60.0, plant_failed=(0, 1, 8, 10), observe=observe)
    assert fb.coupled_turns >= 1
    # in the slow part of its turns, some steps pushed against the velocity (0.1 N or more)
    M = np.array(vehicle.allocation)
    against = [float(-(quat_to_rot(X[k][3:7]) @ (M[:3] @ U[k])) @ (X[k][7:10] / np.linalg.norm(X[k][7:10])))
               for k in range(len(U)) if slow_turn[k]]
    assert against and max(against) > 0.1
    assert fb.phase == "hold" and np.linalg.norm(X[-1][7:10]) < 0.01
    travel = float(np.max(np.linalg.norm(X[:, 0:3] - x0[0:3], axis=1)))
    assert travel < 0.9, travel


@pytest.mark.parametrize("angle, brakes", [(0.1, True), (0.29, True), (0.31, False), (1.0, False)])
def test_a_slow_coupled_turn_brakes_only_over_its_last_part(vehicle, angle, brakes):
    # 2, 5, 8, 9 off (row 448's set); moving at 0.05 m/s along body -x, which thrusters 0 and 1
    # push against without torque. A slow coupled turn `angle` from its target asks for that
    # braking force only over its last COUPLED_SLOW_PUSH_END_RAD (0.3 rad): braking earlier
    # changes the velocity the turn is aimed at (census row 824 under a first version).
    from qpmpc.rotation import quat_exp as qexp

    fb = StopAndHold(vehicle, DT, _mask(2, 5, 8, 9))
    fb.phase, fb._coupled, fb._pair_free, fb._reaim = "turn", True, None, False
    fb.q_ref = qexp(np.array([0.0, 0.0, 1.0]) * angle)
    fb._turn_alpha, fb._coupled_rate, fb._turn_limit, fb._coupled_speed_ref = 0.05, 0.35, 10**6, 0.05
    u = fb.step(np.r_[0, 0, 0, 0, 0, 0, 1, -0.05, 0, 0, 0, 0, 0.2])
    assert fb.phase == "turn"
    f_against = float(np.array(vehicle.allocation)[0] @ u)  # body +x: against the velocity
    assert (f_against > 0.5) if brakes else (abs(f_against) < 1e-6)


def test_a_clean_turn_that_makes_no_progress_is_planned_anew(vehicle):
    # T2 failed and known: moving along +x, the fallback plans a turn about -z (a clean axis:
    # T5 + T6). Before its first step acts, 5 and 6 are named off too (and are): nothing gives -z
    # torque any more, and the turn, which had no time limit, waited for ever while the vehicle
    # coasted on at 0.25 m/s (14.5 m in 60 s; census rows 162 and 1946 sat in such a turn for
    # 40 s). A turn whose error does not fall is planned anew with the health known now.
    fb = StopAndHold(vehicle, DT, _mask(2))
    plant = Dynamics(RigidBodyModel.from_vehicle(vehicle), DT / SUB)
    x = np.r_[0, 0, 0, 0, 0, 0, 1, 0.25, 0, 0, 0, 0, 0].astype(float)
    failed = [2]
    for k in range(600):
        u = fb.step(x)
        if k == 0:
            assert fb.phase == "turn" and not fb._coupled
            failed = [2, 5, 6]
            fb.set_health(_mask(*failed))
        u[failed] = 0.0
        for _ in range(SUB):
            x = plant.step(x, u)
    assert fb.phase == "hold" and np.linalg.norm(x[7:10]) < 0.01
    assert np.linalg.norm(x[0:3]) < 2.0  # 1.25 m measured
    assert fb.turn_stalls >= 1


def test_a_hold_without_torque_free_force_along_every_direction_does_not_pump_the_speed_up(vehicle):
    # Linger census (seed 2028) row 2: 0, 2 and 3 off, so no torque-free force along body +-x;
    # the fallback held at 0.008 m/s, the body turning at 0.058 rad/s about y (torque about y
    # only with thruster 1's push). The hold's position PD could give its demand only along
    # body y and z, which turn with the body: it pushed along the velocity, the speed rose to
    # 0.15 m/s and the vehicle went into the station 115 s after the census window ended.
    # Replayed here from the MuJoCo state at 60 s: before, 0.13 m/s after 115 s, 1.6 m away.
    q = np.array([0.297700526, -0.297880577, 0.641014194, 0.641671537])
    x0 = np.r_[-2.47362078, -2.66824967, -2.17579292, q / np.linalg.norm(q), -0.00317344467, 0.00478606627,
               0.00536927057, -2.50555254e-05, -0.0582000349, 0.000177015114]
    fb = StopAndHold(vehicle, DT, _mask(0, 2, 3))
    X, _ = _fly(vehicle, fb, x0, 240.0, plant_failed=(0, 2, 3))
    speed = np.linalg.norm(X[:, 7:10], axis=1)
    assert fb.phase == "hold"
    # the hold's approach speed, and a little the turning directions add, never more
    assert np.max(speed) < margins_pump_bound()
    assert speed[-1] < 0.008 and np.max(speed[-600:]) < 0.01
    assert np.max(np.linalg.norm(X[:, 0:3] - x0[0:3], axis=1)) < 0.6


def margins_pump_bound():
    from safety.fallback import HOLD_PUMP_FACTOR, HOLD_SPEED_MPS

    return HOLD_PUMP_FACTOR * HOLD_SPEED_MPS + 0.002


@pytest.mark.parametrize("failed", [(11,), (0, 2, 3), (4, 7)])
def test_a_hold_without_torque_free_force_along_every_direction_still_backs_away(vehicle, failed):
    # The velocity-only hold of a vehicle with failed thrusters keeps the back-away: slowly (at
    # the hold speed), then damping only. Body z is the wall's normal; each set leaves
    # torque-free force along +z (8 + 9) and none along another body direction.
    wall = Body("wall", Box(np.array([4.0, 4.0, 0.2])), np.array([0.0, 0.0, -0.1]), np.array([0, 0, 0, 1.0]),
                Ellipsoid(np.zeros(3), np.ones(3), np.array([0, 0, 0, 1.0])))
    world = FclWorld(Station("s", (wall,)))
    # With 0, 2, 3 off nothing pushes along -x in this attitude, and the body does not turn: the
    # 5 mm/s along x stayed for good (a drift under the hold speed, left to the end of the 90 s),
    # until a hold that gets no thrust at all while it drifts brakes anew (session 24: the coupled
    # turn it plans points a push against the drift, and a new hold is latched where it stops).
    fb = StopAndHold(vehicle, DT, _mask(*failed), world=world)
    x0 = np.r_[0.5, 0.2, 0.35, 0, 0, 0, 1, 0.005, 0, -0.005, 0, 0, 0]  # 0.05 m clearance, drifting in
    backed = {"m": 0.0}

    def observe(fb, x):
        backed["m"] = max(backed["m"], fb.backed_away_m)

    X, _ = _fly(vehicle, fb, x0, 90.0, plant_failed=failed, observe=observe)
    clear = np.array([world.clearance(p, vehicle.radius).distance for p in X[:, 0:3]])
    speed = np.linalg.norm(X[:, 7:10], axis=1)
    assert fb.phase == "hold" and backed["m"] > 0.2
    assert clear.min() > 0.0
    assert clear[-1] > margins.FALLBACK_STANDOFF_M - 0.06
    # (0, 2, 3: 0.0002 m/s at the end, 0.005 before; 11 off ends at 1.5 mm/s, as before, slowly
    # rising: a creep under the hold speed, which no rebrake judges)
    assert np.max(speed[20:]) < 1.5 * 0.01 and speed[-1] < 0.002, float(speed[-1])


def test_a_slow_coupled_turn_chooses_a_push_and_rate_its_own_pushes_do_not_undo(vehicle):
    # Census (seed 2027) row 1146, 3, 5, 8, 9 off (nothing pushes along body +z), flown on past
    # its window: from 0.015 m/s the coupled turn onto the best direction turned about body x,
    # whose torque only 10 and 11 give, both pushing along -z, along the velocity: each turn
    # took the speed to 0.08 m/s, each brake back to 0.026 m/s, five times, then it coasted
    # (1.4 m in two minutes; the MuJoCo flight touched the station at 125 s). Replayed from the
    # MuJoCo state at 40 s with the health known.
    q = np.array([0.0462425134, -0.9357052, -0.333207973, -0.106253732])
    x0 = np.r_[-0.432497314, -2.58576337, -0.579527172, q / np.linalg.norm(q), -0.00214207295, -0.00956078738,
               0.0117971626, -0.0149303438, -0.0221695149, 0.0134951268]
    failed = (3, 5, 8, 9)
    seen = {"peak": 0.0}

    def observe(fb, x):
        if fb.phase == "turn":
            seen["peak"] = max(seen["peak"], float(np.linalg.norm(x[7:10])))

    fb = StopAndHold(vehicle, DT, _mask(*failed))
    X, _ = _fly(vehicle, fb, x0, 60.0, plant_failed=failed, observe=observe)
    speed = np.linalg.norm(X[:, 7:10], axis=1)
    assert fb.coupled_turns >= 1
    assert seen["peak"] < 0.04  # the turns no longer speed the vehicle up (0.09 m/s before; 0.035 now)
    assert fb.phase == "hold" and speed[-1] < 0.01  # held at 55 s (before: 0.026 m/s for ever)
    assert np.max(np.linalg.norm(X[:, 0:3] - x0[0:3], axis=1)) < 1.2  # 1.06 m measured (1.39 m before, coasting on)


def test_a_slow_coupled_turn_is_not_aborted_for_the_speed_its_own_pushes_give(vehicle):
    # Census (seed 2027) row 1640, 4, 6, 8, 10 off at 14 s; at 38.3 s of the MuJoCo flight the
    # monitor knows 6 and 8 off and suspects 4 (a suspicion the runaway guard may take back), 10
    # is dead and unnamed. From 0.022 m/s a coupled turn was planned whose spin-up pushes the
    # vehicle along the velocity (the spin-down takes part of it back). The turn's speed guard
    # (1.25 x its start speed + 0.02 m/s) counted that push as unexplained: aborted at 0.047 m/s,
    # braked, planned anew from there, three times, 0.11 m/s; the MuJoCo flight went 0.094 m into
    # HALO's keep-out. The guard now allows for the speed the plan's own pushes give.
    q = np.array([0.727028476, -0.637932151, -0.0824487528, 0.240154886])
    x0 = np.r_[-0.926946908, -2.62355665, -0.933792177, q / np.linalg.norm(q), 0.015164379, 0.0154273651,
               0.000874211367, 0.00136046041, -0.027340398, -0.0290129091]
    seen = {"peak": 0.0}

    def observe(fb, x):
        seen["peak"] = max(seen["peak"], float(np.linalg.norm(x[7:10])))

    fb = StopAndHold(vehicle, DT, _mask(4, 6, 8))
    fb.set_health(_mask(4, 6, 8), None, relax_mask=~_mask(4))
    X, _ = _fly(vehicle, fb, x0, 40.0, plant_failed=(4, 6, 8, 10), observe=observe)
    speed = np.linalg.norm(X[:, 7:10], axis=1)
    assert fb.coupled_turns >= 1
    assert fb.coupled_aborts == 0  # 3 before
    assert seen["peak"] < 0.09  # 0.108 m/s before, 0.072 now
    assert fb.phase == "hold" and speed[-1] < 0.01
    assert np.max(np.linalg.norm(X[:, 0:3] - x0[0:3], axis=1)) < 0.5  # 0.21 m now, 1.06 m before


def test_a_stalled_brake_without_a_coupled_turn_goes_on_to_the_guard(vehicle):
    # Census (seed 2027) row 1122, 3, 5, 8, 11 off at 59.5 s; the controller also named the healthy
    # 9 off, and the monitor latched at 62.2 s (this state) with the five left out as estimates
    # the guard may take back. Every stall of the brake looked for a coupled turn first, found
    # none (the despin would cost more speed than it takes off) and braked on, so the guard never
    # came to putting 9 back: 0.04 m/s for the rest of the flight, spinning up to 1.6 rad/s, 4.3 m
    # out of the tube. Now a stall after a search that found nothing goes on to the relaxing.
    q = np.array([0.379235405, -0.378402593, 0.588090392, 0.60592217])
    x0 = np.r_[-6.21165515, -1.55248742, -3.17970087, q / np.linalg.norm(q), 0.209592291, 0.03180895,
               -0.019796684, -0.00562545329, -0.02084691, -0.0290287933]
    believed = _mask(3, 5, 8, 9, 11)
    fb = StopAndHold(vehicle, DT, believed)
    fb.set_health(believed, None, relax_mask=~believed)
    X, _ = _fly(vehicle, fb, x0, 60.0, plant_failed=(3, 5, 8, 11))
    speed = np.linalg.norm(X[:, 7:10], axis=1)
    assert fb.guard_trips >= 1  # 0 before
    assert fb.phase == "hold" and speed[-1] < 0.01  # held at 6.6 s (before: 0.042 m/s at 60 s)
    assert np.max(np.linalg.norm(X[:, 0:3] - x0[0:3], axis=1)) < 1.0  # 0.53 m now, 2.5 m before and going on


@pytest.mark.parametrize("failed", [(3, 8, 9), (4, 6, 7), (0, 2, 3), (0, 1, 9), (6, 8, 9), (8, 9, 10)])
def test_slow_holds_with_failed_thrusters_never_speed_up(vehicle, failed):
    # Sampled where the hold's PD could pump: three thrusters off (no torque-free force along
    # some body direction), a slow drift (8 mm/s, just under the hold speed) in a random
    # direction, a random attitude and body rates of ~0.1 rad/s per axis (the sets are those the
    # survey in docs/safety.md, "hold", found pumping). Before, 3, 8, 9 reached 0.052 m/s and
    # 0, 2, 3 0.166 m/s within the 90 s on the RK4 model; the others held.
    rng = np.random.default_rng([7, *failed])
    for _ in range(2):
        q = quat_exp(rng.normal(size=3))
        d = rng.normal(size=3)
        x0 = np.r_[0, 0, 0, q, 0.008 * d / np.linalg.norm(d), 0.1 * rng.normal(size=3)]
        fb = StopAndHold(vehicle, DT, _mask(*failed))
        X, _ = _fly(vehicle, fb, x0, 90.0, plant_failed=failed)
        speed = np.linalg.norm(X[:, 7:10], axis=1)
        assert fb.phase == "hold"
        assert np.max(speed) < margins_pump_bound(), (failed, float(np.max(speed)))


def test_a_damping_only_hold_leaves_no_drift_at_the_deadband_edge(vehicle):
    # The table's four-failure flight at 8b75f3c (0, 2, 7, 9 off): the identification's pulses
    # took its final hold over HOLD_PUMP_FACTOR times the hold speed, so it damped the velocity
    # only; its demand fell under FORCED_MIN_N at 3.3 mm/s (m k_d v), the torque-free force never
    # reached the drift's direction while it spun at 0.4 rad/s, and it drifted on at 3.3 mm/s,
    # 0.3 m in 90 s, 0.05 m into a keep-out. Replayed from that flight's state at 185 s and from
    # random attitudes, drift directions and 0.4 rad/s spins, each kicked 2 cm/s along its drift
    # after 3 s of hold (the pulse): before, three of these six drifted on at 3.2-3.3 mm/s.
    failed = (0, 2, 7, 9)
    x185 = np.array([-1.40185207, -3.78170411, -0.168751059, -0.758373746, 0.623021011, -0.0546225756, 0.183658529,
                     -0.00225706133, -0.00214717289, 0.000334782362, 0.245282407, 0.25811509, -0.184226277])
    x185[3:7] /= np.linalg.norm(x185[3:7])
    rng = np.random.default_rng(1)
    for trial in range(6):
        x0 = x185.copy()
        if trial:
            x0[3:7] = quat_exp(rng.normal(size=3))
            d, w = rng.normal(size=3), rng.normal(size=3)
            x0[7:10], x0[10:13] = 0.0032 * d / np.linalg.norm(d), 0.4 * w / np.linalg.norm(w)
        fb = StopAndHold(vehicle, DT, _mask(*failed))
        X1, _ = _fly(vehicle, fb, x0, 3.0, plant_failed=failed)
        x = X1[-1].copy()
        x[7:10] += 0.02 * x[7:10] / np.linalg.norm(x[7:10])
        X, _ = _fly(vehicle, fb, x, 120.0, plant_failed=failed)
        speed = np.linalg.norm(X[:, 7:10], axis=1)
        assert fb.phase == "hold" and fb.hold_pumps == 1, trial  # damping only, as in the flight
        assert np.max(speed[-600:]) < 0.0005, (trial, float(np.max(speed[-600:])))
        assert np.linalg.norm(X[-1, 0:3] - X[-600, 0:3]) < 0.02, trial  # over the last minute
        assert np.max(speed[20:]) < margins_pump_bound()  # and the floor never pumps


def test_a_hold_that_gets_no_thrust_while_it_drifts_brakes_anew(vehicle):
    # Recovery campaign draw 386 at 6245287 (2, 3, 6, 10 off): held for good at 516.5 s at
    # 0.0083 m/s, the hold's coupled pushes took the vehicle to 0.0127 m/s along a direction
    # nothing pushes against in the attitude the body came to rest in, and there it got no thrust
    # at all (the demand was above FORCED_MIN_N, under the pump speed, so the hold neither damped
    # only nor turned): 11.5 m out of the tube by 1502 s, 0.160 m into a keep-out. Replayed from
    # that flight's state on the RK4 model: before, 0.0127 m/s for good, 2.3 m in 200 s.
    failed = (2, 3, 6, 10)
    x0 = np.array([-7.25515482, -1.16533244, -3.42336086, -0.905277833, -0.177037871, 0.177361431, -0.343034343,
                   0.0071739749, 0.00162869109, -0.00384259945, -0.000242401606, 1.09594608e-05, 0.150000201])
    x0[3:7] /= np.linalg.norm(x0[3:7])
    fb = StopAndHold(vehicle, DT, _mask(*failed))
    X, _ = _fly(vehicle, fb, x0, 500.0, plant_failed=failed)
    speed = np.linalg.norm(X[:, 7:10], axis=1)
    drift = np.linalg.norm(X[:, 0:3] - x0[0:3], axis=1)
    assert fb.hold_rebrakes >= 1 and fb.phase == "hold"
    # at rest over the last minute (0.0127 m/s before); the hold's coupled pushes leave the body
    # spinning at ~0.5 rad/s, which only its slow rate damping takes off
    assert np.max(speed[-600:]) < 0.001, float(np.max(speed[-600:]))
    assert drift.max() < 1.2, float(drift.max())  # 0.99 m measured (2.3 m by 200 s before, and growing)
    assert np.linalg.norm(X[-1, 0:3] - X[-600, 0:3]) < 0.05  # held over the last minute


def test_a_hold_that_is_given_what_it_asks_never_brakes_anew(vehicle):
    # The rebrake judges a hold that gets no thrust while it drifts: holds that work (all
    # thrusters; one or three off from slow random drifts) never trip it.
    rng = np.random.default_rng(24)
    for failed in [(), (5,), (0, 2, 3), (3, 8, 9)]:
        for _ in range(2):
            d = rng.normal(size=3)
            x0 = np.r_[0, 0, 0, quat_exp(rng.normal(size=3)), 0.008 * d / np.linalg.norm(d), 0.05 * rng.normal(size=3)]
            fb = StopAndHold(vehicle, DT, _mask(*failed))
            _fly(vehicle, fb, x0, 60.0, plant_failed=failed)
            assert fb.phase == "hold" and fb.hold_rebrakes == 0, failed
