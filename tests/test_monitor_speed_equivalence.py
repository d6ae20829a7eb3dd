"""The monitor's faster paths give the answers of the slower ones they replaced.

* safety.reach solves its LPs with scipy's own HiGHS binding directly (a kept model per allocation
  and bounds for the per-step deceleration LP) instead of through ``scipy.optimize.linprog``: the
  optimum, and which LPs have none, must be linprog's.
* sim.metrics.sphere_clearance computes the station's signed distance for all bodies at once:
  it must equal ``Station.signed_distance`` minus the vehicle radius.
"""

from __future__ import annotations

import numpy as np
import pytest
from scipy.optimize import linprog

from qpmpc.builders import reference_vehicle
from safety import reach


@pytest.fixture(scope="module")
def vehicle():
    return reference_vehicle()


def _linprog_max(c, A, b, bounds):
    res = linprog(-np.asarray(c, float), A_eq=A, b_eq=b, bounds=bounds, method="highs")
    return None if res.status != 0 else float(-res.fun)


def _health_cases(n, rng, count):
    """Seeded masks: all healthy, failed off, stuck on (with and without others off)."""
    out = [(np.ones(n, bool), np.zeros(n, bool))]
    for k in range(count):
        healthy = rng.random(n) < rng.uniform(0.4, 1.0)
        stuck = np.zeros(n, bool)
        if k % 3 == 0:
            stuck[rng.choice(n, size=rng.integers(1, 3), replace=False)] = True
        out.append((healthy, stuck))
    return out


def _same(a, b, tol=1e-12):
    if a is None or b is None:
        return a is None and b is None
    return abs(a - b) <= tol * max(1.0, abs(b))


def _same_decel(hull, ref, tol=1e-12):
    """The zero-torque force set's answer against the LP's: the same optimum to rounding, and
    where the LP's optimum is zero within its tolerances (it returns e.g. -1.6e-8 N) the exact
    answer is zero too: both at most ``_EPS_FORCE``, the monitor's "no deceleration"."""
    if hull is None or ref is None:
        return hull is None and ref is None
    if ref <= reach._EPS_FORCE or hull <= reach._EPS_FORCE:
        return ref <= reach._EPS_FORCE and hull <= reach._EPS_FORCE
    return abs(hull - ref) <= tol * max(1.0, abs(ref))


def test_deceleration_lp_equals_linprog(vehicle):
    rng = np.random.default_rng(20261223)
    M = vehicle.allocation
    n = M.shape[1]
    n_cases = n_none = n_pos = n_hull = 0
    for healthy, stuck in _health_cases(n, rng, 60):
        lo, hi = reach.thrust_bounds(vehicle, healthy, stuck)
        # random, table and axis directions, and axes with tiny components (a rotated body axis:
        # HiGHS drops matrix entries below 1e-9 with a warning, as it does under linprog)
        tiny = np.array([[1.0, 1e-12, -3e-17], [2e-10, -1.0, 5e-9], [-4e-17, 1e-16, 1.0], [1.0, 1e-9, 0.0]])
        dirs = np.vstack([rng.normal(size=(8, 3)), reach._DIRS[rng.choice(len(reach._DIRS), 6, replace=False)],
                          np.eye(3), -np.eye(3), tiny, -tiny])
        for d in dirs:
            d = d / np.linalg.norm(d)
            new = reach._decel_lp_highs(M, lo, hi, d)
            ref = reach._decel_lp_linprog(M, lo, hi, d)
            assert _same(new, ref), (healthy.tolist(), stuck.tolist(), d.tolist(), new, ref)
            fast = reach._decel_lp(M, lo, hi, d)  # the zero-torque force set where it applies
            assert _same_decel(fast, ref), (healthy.tolist(), stuck.tolist(), d.tolist(), fast, ref)
            n_hull += reach._force_hull(M, lo, hi) is not None
            # and the public figure, with its "0 when none or tiny" rule
            a = reach.max_deceleration(vehicle, d, healthy, stuck)
            want = 0.0 if ref is None or ref < reach._EPS_FORCE else ref / vehicle.mass
            assert a == pytest.approx(want, rel=1e-12, abs=1e-15)
            n_cases += 1
            n_none += ref is None
            n_pos += ref is not None and ref > reach._EPS_FORCE
    # the comparison covered LPs without an equilibrium (None), zero and positive optima, and
    # both paths of _decel_lp
    assert n_none > 0 and n_pos > 0 and n_cases - n_none - n_pos > 0
    assert 0 < n_hull < n_cases


def test_deceleration_lp_is_independent_of_earlier_solves(vehicle):
    """A cold start every time: the same LP gives the same bits whatever was solved before."""
    rng = np.random.default_rng(7)
    M = vehicle.allocation
    lo, hi = reach.thrust_bounds(vehicle, np.r_[np.zeros(2, bool), np.ones(10, bool)])
    d = np.array([0.3, -0.8, 0.52])
    d /= np.linalg.norm(d)
    first = reach._decel_lp_highs(M, lo, hi, d)
    for e in rng.normal(size=(20, 3)):
        reach._decel_lp_highs(M, lo, hi, e / np.linalg.norm(e))
    assert reach._decel_lp_highs(M, lo, hi, d) == first
    assert first == reach._decel_lp_linprog(M, lo, hi, d)
    fast = reach._decel_lp(M, lo, hi, d)
    assert reach._force_hull(M, lo, hi) is not None and _same_decel(fast, first)


@pytest.mark.parametrize("kind", ["equilibrium", "force_support", "torque_support", "clean_torque"])
def test_capability_lps_equal_linprog(vehicle, kind):
    rng = np.random.default_rng({"equilibrium": 1, "force_support": 2, "torque_support": 3, "clean_torque": 4}[kind])
    M = vehicle.allocation
    n = M.shape[1]
    seen_none = False
    for healthy, stuck in _health_cases(n, rng, 40):
        lo, hi = reach.thrust_bounds(vehicle, healthy, stuck)
        bounds = list(zip(lo, hi))
        for e in reach._AXES:
            if kind == "equilibrium":
                c, A, b = np.zeros(n), M, np.zeros(6)
            elif kind == "force_support":
                c, A, b = e @ M[:3], M[3:], np.zeros(3)
            elif kind == "torque_support":
                c, A, b = e @ M[3:], None, None
            else:
                c, A, b = e @ M[3:], M[:3], np.zeros(3)
            new = reach._lp_max(c, A, b, bounds)
            ref = _linprog_max(c, A, b, bounds)
            assert _same(new, ref), (kind, healthy.tolist(), stuck.tolist(), e.tolist(), new, ref)
            seen_none |= ref is None
    if kind in ("equilibrium", "force_support"):  # some stuck-on wrench cannot be cancelled
        assert seen_none


def test_lp_without_optimum_is_none_as_with_linprog():
    # unbounded: max z0 with z0 free
    assert reach._lp_max(np.array([1.0]), None, None, [(None, None)]) is None
    assert _linprog_max(np.array([1.0]), None, None, [(None, None)]) is None
    # infeasible: z0 + z1 = 3 with both in [0, 1]
    A, b = np.array([[1.0, 1.0]]), np.array([3.0])
    assert reach._lp_max(np.ones(2), A, b, [(0, 1), (0, 1)]) is None
    assert _linprog_max(np.ones(2), A, b, [(0, 1), (0, 1)]) is None
    # and a feasible one for contrast
    assert reach._lp_max(np.ones(2), np.array([[1.0, 1.0]]), np.array([1.5]), [(0, 1), (0, 1)]) == pytest.approx(1.5)


def test_capability_equals_the_linprog_one(monkeypatch):
    """The whole capability table (about 80 LPs per health) as linprog computed it."""
    rng = np.random.default_rng(11)
    n = 12
    cases = _health_cases(n, rng, 6)
    v_new = reference_vehicle()
    new = [reach.capability(v_new, h, s) for h, s in cases]
    v_ref = reference_vehicle()  # another object: its own cache entries
    monkeypatch.setattr(reach, "_decel_lp", reach._decel_lp_linprog)
    monkeypatch.setattr(reach, "_lp_max", _linprog_max)
    ref = [reach.capability(v_ref, h, s) for h, s in cases]
    for a, b in zip(new, ref):
        assert a.equilibrium == b.equilibrium
        assert a.torque_axes == b.torque_axes and a.clean_torque_axes == b.clean_torque_axes
        for f in ("accel", "force_support", "clean_torque", "torque_support"):
            np.testing.assert_allclose(getattr(a, f), getattr(b, f), rtol=1e-12, atol=1e-15, err_msg=f)
        assert a.alpha == pytest.approx(b.alpha, rel=1e-12, abs=1e-15)
    assert any(not c.equilibrium for c in new) and any(c.equilibrium for c in new)


def test_thrust_cost_equals_the_linprog_one(monkeypatch):
    """The propellant bookkeeping's least-thrust LPs (per table direction, and the hold)."""
    import math

    rng = np.random.default_rng(17)
    cases = _health_cases(12, rng, 8)
    v_new = reference_vehicle()
    new = [reach.thrust_cost(v_new, h, s) for h, s in cases]
    v_ref = reference_vehicle()

    real_program = reach._Program

    class _ViaLinprog:  # the former call: linprog(ones, A_eq, b_eq, bounds)
        def __init__(self, c, A, b, lo, hi):
            self.args = (c, A, b, list(zip(lo, hi)))

        def minimum(self):
            c, A, b, bounds = self.args
            res = linprog(c, A_eq=A, b_eq=b, bounds=bounds, method="highs")
            return float(res.fun) if res.status == 0 else None

    monkeypatch.setattr(reach, "_decel_lp", reach._decel_lp_linprog)
    monkeypatch.setattr(reach, "_lp_max", _linprog_max)
    monkeypatch.setattr(reach, "_Program", _ViaLinprog)
    ref = [reach.thrust_cost(v_ref, h, s) for h, s in cases]
    monkeypatch.setattr(reach, "_Program", real_program)
    for a, b in zip(new, ref):
        for f in ("per_impulse", "hold_thrust"):
            x, y = getattr(a, f), getattr(b, f)
            assert (math.isinf(x) and math.isinf(y)) or x == pytest.approx(y, rel=1e-12), (f, x, y)
    assert any(c.hold_thrust > 0 and math.isfinite(c.hold_thrust) for c in new)  # a stuck-on case was costed
    assert any(math.isfinite(c.per_impulse) for c in new)


def test_isolator_equilibrium_equals_linprog(vehicle):
    from safety.monitor import FaultIsolator

    iso = FaultIsolator(vehicle, 0.1)
    n = vehicle.n_thrusters
    rng = np.random.default_rng(19)
    seen = set()
    for _ in range(120):
        k = int(rng.integers(0, 5))
        S = tuple(sorted({int(h) for h in rng.choice(2 * n, size=k, replace=False)}))
        lo, hi = np.zeros(n), vehicle.f_max.copy()
        for h in S:
            if h < n:
                hi[h] = 0.0
            else:
                lo[h - n] = hi[h - n] = vehicle.f_max[h - n]
        res = linprog(np.zeros(n), A_eq=vehicle.allocation, b_eq=np.zeros(6), bounds=list(zip(lo, hi)), method="highs")
        assert iso._equilibrium(S) == (res.status == 0), S
        seen.add(res.status == 0)
    assert seen == {True, False}


def test_the_fast_path_is_in_use():
    """With the scipy this project installs, the LPs go through scipy's own HiGHS binding (the
    build linprog runs): a scipy whose private binding changed would silently fall back to linprog
    (correct, but ~15x slower); this says so instead."""
    assert reach._HIGHS is not None
    p = reach._Program(np.array([-1.0]), None, None, np.array([0.0]), np.array([2.0]))
    assert p._h is not None and p.minimum() == -2.0


def test_a_stuck_on_wrench_cancelled_only_within_tolerance_stays_infeasible(vehicle):
    """Thrusters 4 and 11 stuck on, 1, 6 off: along +y the stuck-on wrench is cancelled at exactly
    one deceleration, and with 1.5e-9 of z in the direction only within HiGHS's tolerances. linprog
    (HiGHS 1.12 in scipy 1.17) calls that infeasible; another HiGHS (highspy 1.16) found an optimum.
    The monitor keeps linprog's conservative answer: no deceleration."""
    h = np.array([1, 0, 1, 1, 1, 1, 0, 1, 1, 1, 1, 0], bool)
    s = np.zeros(12, bool)
    s[[4, 11]] = True
    lo, hi = reach.thrust_bounds(vehicle, h, s)
    d = np.array([-1.3166172898743666e-09, 1.0, 1.4980020463193883e-09])
    d /= np.linalg.norm(d)
    ref = reach._decel_lp_linprog(vehicle.allocation, lo, hi, d)
    assert reach._decel_lp(vehicle.allocation, lo, hi, d) == ref
    assert reach.max_deceleration(vehicle, d, h, s) == (0.0 if ref is None else ref / vehicle.mass)
    assert reach._decel_lp(vehicle.allocation, lo, hi, np.array([0.0, 1.0, 0.0])) == pytest.approx(1.0)


def test_tiny_direction_components_sweep_equals_linprog(vehicle):
    """Axis directions with components from 1e-17 to 1e-8 (rotated body axes), random health."""
    rng = np.random.default_rng(3)
    M = vehicle.allocation
    for healthy, stuck in _health_cases(12, rng, 60):
        lo, hi = reach.thrust_bounds(vehicle, healthy, stuck)
        axes = np.eye(3)[rng.integers(0, 3, 6)] * rng.choice([-1, 1], (6, 1))
        dirs = axes + rng.normal(size=(6, 3)) * 10.0 ** rng.uniform(-17, -8, (6, 1))
        for d in dirs / np.linalg.norm(dirs, axis=1, keepdims=True):
            new, ref = reach._decel_lp_highs(M, lo, hi, d), reach._decel_lp_linprog(M, lo, hi, d)
            assert _same(new, ref, tol=0.0), (healthy.tolist(), stuck.tolist(), d.tolist(), new, ref)
            fast = reach._decel_lp(M, lo, hi, d)
            assert _same_decel(fast, ref), (healthy.tolist(), stuck.tolist(), d.tolist(), fast, ref)


def test_the_zero_torque_force_set_is_in_use_and_falls_back_where_it_cannot_apply(vehicle):
    """Without a stuck-on thruster the deceleration comes from the kept zero-torque force set
    (about 10x faster than the LP); with a stuck-on thruster (the LP's infeasibility within
    tolerance is the conservative answer) and where the set is flat (0 and 2 off: no zero-torque
    push along body x at all) the LP answers, to the bit."""
    M = vehicle.allocation
    one_off = np.r_[False, np.ones(11, bool)]
    lo, hi = reach.thrust_bounds(vehicle, one_off)
    assert reach._force_hull(M, lo, hi) is not None
    rng = np.random.default_rng(11)
    for d in rng.normal(size=(50, 3)):
        d /= np.linalg.norm(d)
        assert _same_decel(reach._decel_lp(M, lo, hi, d), reach._decel_lp_linprog(M, lo, hi, d))
    flat = np.ones(12, bool)
    flat[[0, 2]] = False
    lo, hi = reach.thrust_bounds(vehicle, flat)
    assert reach._force_hull(M, lo, hi) is None
    stuck = np.zeros(12, bool)
    stuck[3] = True
    lo_s, hi_s = reach.thrust_bounds(vehicle, None, stuck)
    assert reach._force_hull(M, lo_s, hi_s) is None
    for d in rng.normal(size=(20, 3)):
        d /= np.linalg.norm(d)
        assert reach._decel_lp(M, lo, hi, d) == reach._decel_lp_linprog(M, lo, hi, d)
        assert reach._decel_lp(M, lo_s, hi_s, d) == reach._decel_lp_linprog(M, lo_s, hi_s, d)


def test_no_force_set_is_enumerated_for_many_thrusters():
    """The vertex enumeration grows as C(m, 3) 2^(m-3): beyond _HULL_MAX_THRUSTERS usable
    thrusters the LP answers (a 24-thruster vehicle would need 2e9 candidates)."""
    rng = np.random.default_rng(2)
    M = rng.normal(size=(6, reach._HULL_MAX_THRUSTERS + 2))
    assert reach._force_hull(M, np.zeros(M.shape[1]), np.ones(M.shape[1])) is None
    d = np.array([1.0, 0.0, 0.0])
    assert reach._decel_lp(M, np.zeros(M.shape[1]), np.ones(M.shape[1]), d) == \
        reach._decel_lp_linprog(M, np.zeros(M.shape[1]), np.ones(M.shape[1]), d)


def test_without_scipy_s_binding_the_lps_go_through_linprog(vehicle, monkeypatch):
    monkeypatch.setattr(reach, "_HIGHS", None)
    rng = np.random.default_rng(23)
    M = vehicle.allocation
    for healthy, stuck in _health_cases(12, rng, 10):
        lo, hi = reach.thrust_bounds(vehicle, healthy, stuck)
        prog = reach._Program(np.r_[np.zeros(12), -1.0], np.c_[M, np.zeros(6)], np.zeros(6),
                              np.r_[lo, -np.inf], np.r_[hi, np.inf])
        assert prog._h is None
        for d in rng.normal(size=(4, 3)):
            d /= np.linalg.norm(d)
            prog.replace_last_column(np.r_[-d, 0.0, 0.0, 0.0])
            v = prog.minimum()
            ref = reach._decel_lp_linprog(M, lo, hi, d)
            assert (v is None and ref is None) or -v == ref


# ---- sim.metrics: the station's signed distance and the polyline distance, batched -------------

def _all_kinds_station():
    from qpmpc.rotation import quat_exp
    from qpmpc.station import Body, Box, Capsule, Cylinder, Ellipsoid, Sphere, Station

    rng = np.random.default_rng(5)
    shapes = [Sphere(0.7), Sphere(0.2), Box(np.array([1.0, 2.0, 0.5])), Box(np.array([0.3, 0.3, 3.0])),
              Cylinder(0.5, 2.0), Cylinder(1.2, 0.4), Capsule(0.3, 1.5), Capsule(0.6, 0.2)]
    bodies = []
    for i, sh in enumerate(shapes):
        c = rng.uniform(-4, 4, 3)
        q = quat_exp(rng.normal(size=3))
        bodies.append(Body(f"b{i}", sh, c, q, Ellipsoid(c, np.full(3, 5.0), q)))
    return Station("all-kinds", tuple(bodies)), rng


def _points_near(station, rng):
    """Far, near the surface (both sides) and deep inside every body."""
    pts = [rng.uniform(-7, 7, size=(400, 3))]
    for b in station.bodies:
        R = np.asarray(b.rotation)
        for scale in (0.05, 0.3, 1.0, 2.0):
            local = rng.normal(size=(60, 3)) * scale
            pts.append(np.asarray(b.center) + local @ R.T)
        pts.append(np.asarray(b.center)[None])  # the centre itself
    return np.vstack(pts)


def _mission_with(station):
    from qpmpc.mission import InspectionPoint, Limits, Mission, Mode

    v = reference_vehicle()
    q = np.array([0.0, 0.0, 0.0, 1.0])
    pts = (InspectionPoint(0.0, 0.0, [10.0, 0.0, 0.0], q, 1.0), InspectionPoint(50.0, 0.0, [10.0, 5.0, 0.0], q, 1.0))
    return Mission("m", Mode.FLYBY, pts, station, v, Limits(v.v_max, v.w_max))


def test_sphere_clearance_equals_station_signed_distance():
    from sim import metrics

    station, rng = _all_kinds_station()
    m = _mission_with(station)
    P = _points_near(station, rng)
    want = station.signed_distance(P) - m.vehicle.radius
    got = metrics.sphere_clearance(m, P)
    assert got.shape == want.shape
    np.testing.assert_allclose(got, want, rtol=0, atol=1e-12)
    assert np.any(want < -m.vehicle.radius) and np.any(want > 0)  # inside some body, and clear
    # one point at a time, as the flight log asks, and a (..., 3) batch shape
    for p in P[::97]:
        assert float(metrics.sphere_clearance(m, p[None])[0]) == pytest.approx(
            float(station.signed_distance(p[None])[0] - m.vehicle.radius), abs=1e-12)
    np.testing.assert_allclose(metrics.station_signed_distance(station, P[:12].reshape(3, 4, 3)),
                               station.signed_distance(P[:12].reshape(3, 4, 3)), atol=1e-12)


def test_sphere_clearance_of_the_reference_station(reference_mission):
    from sim import metrics

    st = reference_mission.station
    rng = np.random.default_rng(9)
    P = _points_near(st, rng)
    np.testing.assert_allclose(metrics.sphere_clearance(reference_mission, P),
                               st.signed_distance(P) - reference_mission.vehicle.radius, rtol=0, atol=1e-12)


def test_station_signed_distance_uses_a_body_s_own_method():
    """A body class with its own signed_distance (a mesh body) is asked, not re-derived."""
    from dataclasses import dataclass

    from qpmpc.station import Body, Station
    from sim import metrics

    @dataclass(frozen=True)
    class Shifted(Body):
        def signed_distance(self, p):
            return super().signed_distance(p) - 0.25

    station, rng = _all_kinds_station()
    b0 = station.bodies[0]
    odd = Shifted("odd", b0.shape, b0.center, b0.q, b0.keep_out)
    st2 = Station("mixed", (odd,) + station.bodies[1:])
    P = _points_near(st2, rng)
    np.testing.assert_allclose(metrics.station_signed_distance(st2, P), st2.signed_distance(P), atol=1e-12)
    assert not np.allclose(metrics.station_signed_distance(st2, P), metrics.station_signed_distance(station, P))


def _polyline_loop(points, radii, p):
    """The former per-segment scan of sim.metrics.polyline_distance."""
    best = np.full(len(p), np.inf)
    rad = np.zeros(len(p))
    for a, b, ra, rb in zip(points[:-1], points[1:], radii[:-1], radii[1:]):
        d = b - a
        with np.errstate(invalid="ignore", divide="ignore"):
            tau = np.clip((p - a) @ d / (d @ d), 0.0, 1.0)
        dist = np.linalg.norm(p - (a + tau[:, None] * d), axis=1)
        better = dist < best
        best = np.where(better, dist, best)
        rad = np.where(better, (1 - tau) * ra + tau * rb, rad)
    return best, rad


def test_polyline_distance_equals_the_segment_scan(reference_mission):
    from sim import metrics

    rng = np.random.default_rng(13)
    P = reference_mission.positions
    radii = rng.uniform(0.5, 1.5, len(P))
    pts = np.vstack([rng.uniform(-12, 12, size=(500, 3)), P, 0.5 * (P[:-1] + P[1:])])
    for poly in (P, np.vstack([P[:3], P[2:3], P[3:]])):  # the second with a zero-length segment
        r = radii if len(poly) == len(P) else np.r_[radii[:3], radii[2], radii[3:]]
        got_d, got_r = metrics.polyline_distance(poly, r, pts)
        want_d, want_r = _polyline_loop(poly, r, pts)
        np.testing.assert_array_equal(got_d, want_d)
        np.testing.assert_array_equal(got_r, want_r)
    # a tie (a point equidistant from the first and the last leg of a U) keeps the earlier leg's radius
    u = np.array([[0.0, 0.0, 0.0], [2.0, 0.0, 0.0], [2.0, 2.0, 0.0], [0.0, 2.0, 0.0]])
    ru = np.array([1.0, 2.0, 4.0, 8.0])
    q = np.array([[0.0, 1.0, 0.0]])
    d, r = metrics.polyline_distance(u, ru, q)
    dl, rl = _polyline_loop(u, ru, q)
    assert d[0] == dl[0] == 1.0 and r[0] == rl[0] == 1.0


def _axis_turn_search_every_lp(vehicle, cap, d_B, w, speed, lat, decel_factor, best, option):
    """The per-axis turn search as it was before the bound (every candidate's LP, in turn)."""
    import math

    J_max = float(np.max(np.linalg.eigvalsh(np.asarray(vehicle.inertia))))
    for i in cap.clean_torque_axes:
        e = np.eye(3)[i]
        if np.linalg.norm(np.cross(e, d_B)) < 1e-9:
            continue
        alpha_e = min(cap.clean_torque[i], cap.clean_torque[i + 3]) / J_max
        for phi in np.deg2rad(np.arange(-165.0, 181.0, 15.0)):
            D = reach._rotate(d_B, e, -phi)
            a = reach._cap_deceleration(vehicle, cap, D) * decel_factor
            if a <= 0:
                continue
            t_turn = reach.turn_time(abs(phi), w, alpha_e)
            cand = option("turn_first", a, abs(phi), t_turn, D, e * math.copysign(1.0, phi), alpha_e)
            if best is None or cand.distance < best.distance:
                best = cand
    return best


def test_the_bounded_axis_turn_search_picks_what_solving_every_lp_picked(vehicle, monkeypatch):
    """The monitor's per-axis turn search solves candidates in order of a stop-distance bound and
    stops early (85 % of a faulted flight's check before); its stop must be the one solving all
    24 LPs per axis in turn gave, field for field, over seeded states and stuck-off / stuck-on
    health with weak straight braking (where the search runs), and it must solve fewer LPs."""
    rng = np.random.default_rng(20261224)
    n = vehicle.n_thrusters
    calls = {"n": 0}
    real = reach._cap_deceleration

    def counting(*a, **k):
        calls["n"] += 1
        return real(*a, **k)

    monkeypatch.setattr(reach, "_cap_deceleration", counting)
    cases = searched = 0
    lps = {"bounded": 0, "every": 0}
    healths = [(0,), (3,), (0, 9), (1, 6), (7, 8, 9), (2, 5, 8, 9), (0, 2, 7, 9), (4, 11)]
    for off in healths:
        healthy = np.ones(n, bool)
        healthy[list(off)] = False
        for k in range(40):
            q = rng.normal(size=4)
            q /= np.linalg.norm(q)
            v = rng.normal(size=3)
            v *= rng.uniform(0.02, 0.35) / np.linalg.norm(v)
            x = np.r_[rng.normal(size=3), q, v, rng.normal(size=3) * rng.uniform(0.0, 0.2)]
            for decel in (1.0, 0.7):
                calls["n"] = 0
                got = reach.braking(vehicle, x, 0.15, healthy, None, axis_turns=True, decel_factor=decel)
                lps["bounded"] += calls["n"]
                monkeypatch.setattr(reach, "_axis_turn_search", _axis_turn_search_every_lp)
                calls["n"] = 0
                want = reach.braking(vehicle, x, 0.15, healthy, None, axis_turns=True, decel_factor=decel)
                lps["every"] += calls["n"]
                monkeypatch.undo()
                monkeypatch.setattr(reach, "_cap_deceleration", counting)
                cases += 1
                searched += calls["n"] > 1
                for f in want._fields if hasattr(want, "_fields") else want.__dataclass_fields__:
                    a, b = getattr(got, f), getattr(want, f)
                    assert np.array_equal(np.asarray(a), np.asarray(b)), (off, k, f, a, b)
    assert searched >= 100  # the search ran in many of the cases, not just the straight stop
    assert lps["bounded"] < 0.7 * lps["every"], lps


def test_rotate_all_is_rotate_row_for_row():
    rng = np.random.default_rng(7)
    for _ in range(200):
        v = rng.normal(size=3)
        e = np.eye(3)[rng.integers(3)]
        rows = reach._rotate_all(v, e, -reach._AXIS_TURN_ANGLES)
        for k, phi in enumerate(reach._AXIS_TURN_ANGLES):
            assert np.array_equal(rows[k], reach._rotate(v, e, -phi))
