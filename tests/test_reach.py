"""Reachability: braking deceleration LPs, stopping distance, and whether a stop is possible."""

import math

import numpy as np
import pytest

from qpmpc.rotation import quat_exp, quat_to_rot
from qpmpc.vehicle import Thruster, Vehicle
from safety import margins
from safety.reach import braking, can_stop, capability, max_deceleration

# /work/shared/reference/freeflyer.yaml: T0..T11 positions [m] and force directions, 0.5 N each
_POS = [(-0.17, 0, 0.12), (-0.17, 0, -0.12), (0.17, 0, 0.12), (0.17, 0, -0.12), (0.12, -0.17, 0), (-0.12, -0.17, 0),
        (0.12, 0.17, 0), (-0.12, 0.17, 0), (0, 0.12, -0.17), (0, -0.12, -0.17), (0, 0.12, 0.17), (0, -0.12, 0.17)]
_DIR = [(1, 0, 0)] * 2 + [(-1, 0, 0)] * 2 + [(0, 1, 0)] * 2 + [(0, -1, 0)] * 2 + [(0, 0, 1)] * 2 + [(0, 0, -1)] * 2


@pytest.fixture(scope="module")
def vehicle():
    thr = tuple(Thruster(np.array(p, float), np.array(d, float), 0.5) for p, d in zip(_POS, _DIR))
    return Vehicle("ref_inspector_10kg", 10.0, np.diag([0.1989, 0.1850, 0.2104]), 0.3, 40.0, thr, 0.3, 0.15)


def _mask(*failed, n=12):
    m = np.ones(n, bool)
    m[list(failed)] = False
    return m


def _state(v_S, q=(0, 0, 0, 1.0), w=(0, 0, 0)):
    return np.r_[0.0, 0.0, 0.0, q, v_S, w].astype(float)


@pytest.mark.parametrize("axis", [0, 1, 2])
@pytest.mark.parametrize("sign", [1.0, -1.0])
def test_pure_axis_deceleration_is_two_thrusters(vehicle, axis, sign):
    d = np.zeros(3)
    d[axis] = sign
    assert max_deceleration(vehicle, d) == pytest.approx(1.0 / 10.0, rel=1e-7)


def test_diagonal_deceleration_of_the_force_cube(vehicle):
    # zero-torque forces of the healthy vehicle fill the cube [-1, 1]^3 N
    assert max_deceleration(vehicle, np.ones(3)) == pytest.approx(math.sqrt(3) / 10.0, rel=1e-7)


@pytest.mark.parametrize("body_axis", [(1, 0, 0), (0, -1, 0), (0, 0, 1)])
def test_stopping_distance_matches_analytic_along_a_body_axis(vehicle, body_axis):
    """|v|^2 / (2 a) with a = 1.0 N / 10 kg, plus one period of latency at |v|."""
    q = quat_exp(np.array([0.3, -0.5, 0.8]))  # any attitude: the velocity is along a *body* axis
    v_S = quat_to_rot(q) @ (0.25 * np.array(body_axis, float))
    dt = 0.1
    b = braking(vehicle, _state(v_S, q), dt, decel_factor=1.0)
    assert b.strategy == "straight"
    assert b.decel == pytest.approx(0.1, rel=1e-7)
    assert b.brake_distance == pytest.approx(0.25**2 / (2 * 0.1), rel=1e-7)
    assert b.distance == pytest.approx(0.25**2 / 0.2 + 0.25 * dt, rel=1e-7)
    path = b.path(np.zeros(3))
    assert path[-1] == pytest.approx(v_S / 0.25 * b.distance)
    # the default assumes only REACH_DECEL_FACTOR of the LP deceleration
    b2 = braking(vehicle, _state(v_S, q), dt)
    assert b2.brake_distance == pytest.approx(0.25**2 / (2 * 0.1 * margins.REACH_DECEL_FACTOR), rel=1e-7)


@pytest.mark.parametrize("failed", [(2,), (3,), (2, 3), (0, 2, 7, 9)])
def test_stopping_distance_grows_with_thrusters_removed(vehicle, failed):
    x = _state([0.25, 0, 0])  # braking needs -x body force: T2, T3
    nominal = braking(vehicle, x, 0.1).distance
    degraded = braking(vehicle, x, 0.1, _mask(*failed))
    assert degraded.distance > nominal
    assert max_deceleration(vehicle, [-1, 0, 0], _mask(*failed)) < 0.1


def test_four_failures_couple_x_force_to_y_torque(vehicle):
    """With 0, 2 failed only T1 (+x, -ty) and T3 (-x, +ty) push along x: tau_y = -0.12 F_x."""
    cap = capability(vehicle, _mask(0, 2, 7, 9))
    assert cap.equilibrium
    assert cap.force_support[0] == pytest.approx(0.0, abs=1e-9)
    assert cap.force_support[3] == pytest.approx(0.0, abs=1e-9)
    assert cap.torque_axes == (0, 1, 2)  # turning is possible with forces allowed ...
    assert cap.alpha == 0.0  # ... but no clean turn about every axis
    assert can_stop(vehicle, _mask(0, 2, 7, 9), None, np.array([0.25, 0, 0]))


def test_can_stop_true_for_healthy_and_single_failures(vehicle):
    for v in ([0.25, 0, 0], [0, -0.2, 0.1], [0.1, 0.1, 0.1]):
        assert can_stop(vehicle, None, None, np.array(v))
        for i in range(12):
            assert can_stop(vehicle, _mask(i), None, np.array(v))


def test_can_stop_false_when_turning_cannot_help(vehicle):
    """Only the x thrusters left: force along body x only, torque about y only. A rotation about
    y keeps body x in the x-z plane, so a velocity along body y can never be opposed."""
    only_x = np.zeros(12, bool)
    only_x[[0, 1, 2, 3]] = True
    assert not can_stop(vehicle, only_x, None, np.array([0, 0.2, 0]))
    assert not can_stop(vehicle, only_x, None, np.array([0.1, 0.1, 0]))
    assert can_stop(vehicle, only_x, None, np.array([0.2, 0, 0]))  # straight
    assert can_stop(vehicle, only_x, None, np.array([0, 0, 0.2]))  # after a quarter turn about y
    # T0 and T2 only: every x force comes with a y torque; nothing pushes torque-free at all
    t02 = np.zeros(12, bool)
    t02[[0, 2]] = True
    for v in ([0.2, 0, 0], [0, 0.2, 0], [0, 0, -0.2]):
        assert not can_stop(vehicle, t02, None, np.array(v))


def test_can_stop_with_stuck_on(vehicle):
    stuck = np.zeros(12, bool)
    stuck[0] = True
    assert can_stop(vehicle, None, stuck, np.array([0.2, 0, 0]))  # the others cancel T0
    # T0 stuck on and every other x thruster failed: its force cannot be cancelled
    healthy = _mask(1, 2, 3)
    assert not capability(vehicle, healthy, stuck).equilibrium
    assert not can_stop(vehicle, healthy, stuck, np.array([0.0, 0.0, 0.1]))
    assert not can_stop(vehicle, healthy, stuck, np.zeros(3))


def test_stuck_on_lowers_the_deceleration_against_it(vehicle):
    stuck = np.zeros(12, bool)
    stuck[0] = True  # +x 0.5 N forced
    assert max_deceleration(vehicle, [1, 0, 0], None, stuck) == pytest.approx(0.1, rel=1e-6)
    assert max_deceleration(vehicle, [-1, 0, 0], None, stuck) == pytest.approx(0.0, abs=1e-9)


def test_turn_first_about_a_clean_axis(vehicle):
    """T2, T3 failed: nothing pushes -x. Torque about y now always comes with force, but about
    x and z it is clean, so a turn about one of them comes first."""
    x = _state([0.25, 0, 0])
    assert braking(vehicle, x, 0.1, _mask(2, 3)).strategy == "none"  # per-step search: table only
    b = braking(vehicle, x, 0.1, _mask(2, 3), axis_turns=True)
    assert b.strategy == "turn_first"
    assert abs(b.turn_axis[1]) < 1e-12 and b.turn_angle > 0.5 and b.turn_time > 0
    assert math.isfinite(b.distance) and b.distance > b.brake_distance + b.latency_distance
    # the turned attitude points the chosen body direction against v
    q_new = quat_exp(b.turn_angle * b.turn_axis)
    assert quat_to_rot(q_new) @ b.body_direction == pytest.approx([-1, 0, 0], abs=1e-9)


def test_turn_first_from_the_table_with_clean_torques(vehicle):
    """A variant whose -x thrusters (T2, T3) give only 0.02 N: braking along +x is weak, clean
    torque of both signs remains about every axis, so a turn to a strong direction is shorter."""
    thr = tuple(Thruster(t.position, t.direction, 0.02 if i in (2, 3) else t.f_max) for i, t in enumerate(vehicle.thrusters))
    weak = Vehicle("weak-x", vehicle.mass, vehicle.inertia, vehicle.radius, vehicle.isp, thr, vehicle.v_max, vehicle.w_max)
    cap = capability(weak)
    assert cap.alpha > 0
    x = _state([0.25, 0, 0])
    b = braking(weak, x, 0.1)
    assert b.strategy == "turn_first"
    straight = 0.25**2 / (2 * max_deceleration(weak, [-1, 0, 0]) * margins.REACH_DECEL_FACTOR) + 0.025
    assert b.distance < straight
    q_new = quat_exp(b.turn_angle * b.turn_axis)
    assert quat_to_rot(q_new) @ b.body_direction == pytest.approx([-1, 0, 0], abs=1e-9)
    assert b.turn_time == pytest.approx(2 * math.sqrt(b.turn_angle / cap.alpha))


def test_at_rest_and_bad_input(vehicle):
    assert braking(vehicle, _state([0, 0, 0]), 0.1).strategy == "at_rest"
    with pytest.raises(ValueError):
        braking(vehicle, _state([np.nan, 0, 0]), 0.1)
    with pytest.raises(ValueError):
        max_deceleration(vehicle, [0, 0, 0])
    with pytest.raises(ValueError):
        can_stop(vehicle, np.ones(5, bool), None, np.zeros(3))
