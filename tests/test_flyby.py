"""Flyby (MPCC): the path, the contouring/lag linearization, progress and the stop at the end."""

import numpy as np
import pytest
from _helpers import signed_distances

from qpmpc.dynamics import Dynamics, RigidBodyModel, make_state
from qpmpc.flyby import FlybyMPC, FlybySettings
from qpmpc.path import BlendedPath
from sim.metrics import polyline_distance


@pytest.fixture(scope="module")
def flyby_mission(reference_mission):
    return reference_mission.with_mode("flyby")


@pytest.fixture(scope="module")
def path(flyby_mission):
    m = flyby_mission
    return BlendedPath(m.positions, np.array([p.q for p in m.points]), np.array([p.r_in for p in m.points]),
                       max_cut=0.1, v_max=m.limits.v_max, w_max=m.limits.w_max)


def test_path_is_arc_length_parameterized_and_stays_near_the_legs(path, flyby_mission):
    s = np.linspace(0.0, path.length, 40001)
    ds = s[1] - s[0]
    p = path.position(s)
    step = np.linalg.norm(np.diff(p, axis=0), axis=1)
    # unit speed in s: a chord never exceeds its arc, and falls short by at most (ds/rho)^2/24
    rho = path.blend_radius[path.blend_radius > 0].min()
    assert np.all(step <= ds + 1e-12)
    assert np.all(step >= ds * (1.0 - (ds / rho) ** 2 / 24.0) - 1e-12)
    t = path.tangent(s)
    assert np.allclose(np.linalg.norm(t, axis=1), 1.0)
    num = np.gradient(p, s[1] - s[0], axis=0)
    assert np.max(np.linalg.norm(num[1:-1] - t[1:-1], axis=1)) < 1e-2  # tangent continuous (blends)
    d, _ = polyline_distance(flyby_mission.positions, np.ones(len(flyby_mission.points)), p)
    assert d.max() <= 0.1 + 1e-9  # never cuts a corner by more than max_cut
    assert np.allclose(path.position([0.0])[0], flyby_mission.positions[0])
    assert np.allclose(path.position([path.length])[0], flyby_mission.positions[-1])


def test_speed_limit_brakes_for_corners_and_stops_at_the_end(path):
    s = path._grid  # the profile's own grid (between its points it is interpolated linearly)
    v = path.speed_limit(s)
    assert v[-1] == pytest.approx(0.0, abs=1e-12)
    # braking feasibility: v(s)^2 - v(s+ds)^2 <= 2 a ds everywhere
    dv2 = v[:-1] ** 2 - v[1:] ** 2
    assert np.all(dv2 <= 2 * path.a_brake * np.diff(s) + 1e-9)
    sharp = int(np.argmax(path.turn_angle))
    assert path.speed_limit([path.s_points[sharp]])[0] < 0.5 * v.max()


def test_attitude_interpolates_between_points(path, flyby_mission):
    for i, pt in enumerate(flyby_mission.points):
        q = path.attitude([path.s_points[i]])[0]
        assert min(np.linalg.norm(q - pt.q), np.linalg.norm(q + pt.q)) < 1e-9


def test_contouring_and_lag_errors_linearization_matches_finite_differences(path):
    """e = p - gamma(sbar) - t (s - sbar) is the first-order expansion of p - gamma(s)."""
    rng = np.random.default_rng(3)
    for _ in range(30):
        sbar = rng.uniform(0.5, path.length - 0.5)
        gam, tan, _ = path._eval(np.array([sbar]))
        gam, tan = gam[0], tan[0]
        p = gam + rng.normal(scale=0.05, size=3)
        for ds in (1e-3, -1e-3):
            exact = p - path.position([sbar + ds])[0]
            lin = p - gam - tan * ds
            assert np.linalg.norm(exact - lin) <= 0.5 * path.curvature([sbar])[0] * ds**2 + 1e-9
        # lag and contouring split the linearized error orthogonally
        e = p - gam
        el = tan @ e
        ec = e - tan * el
        assert abs(tan @ ec) < 1e-12
        assert np.isclose(el**2 + ec @ ec, e @ e)


def test_contouring_cost_matches_the_qp_hessian(flyby_mission):
    """The QP's (p, s) Hessian block equals the finite-difference Hessian of q_c|e_c|^2 + q_l e_l^2."""
    ctrl = FlybyMPC(flyby_mission, 10.0, FlybySettings(horizon=5))
    p0 = flyby_mission.points[0]
    x = make_state(p0.r, p0.q)
    ctrl.step(x, 0.0)
    k = 2
    P = ctrl.qp.full_P().toarray()
    idx = np.r_[ctrl.ix(k) + np.arange(3), ctrl.ix(k) + 12]
    H = P[np.ix_(idx, idx)]
    sb = ctrl._sbar[k]
    gam, tan, _ = ctrl.bpath._eval(np.array([sb]))
    st = ctrl.settings

    def cost(z):
        e = z[:3] - gam[0] - tan[0] * z[3]
        el = tan[0] @ e
        ec = e - tan[0] * el
        return st.q_contour * (ec @ ec) + st.q_lag * el**2

    Hn = np.zeros((4, 4))
    h = 1e-4
    z0 = np.zeros(4)
    for i in range(4):
        for j in range(4):
            ei, ej = np.eye(4)[i] * h, np.eye(4)[j] * h
            Hn[i, j] = (cost(z0 + ei + ej) - cost(z0 + ei - ej) - cost(z0 - ei + ej) + cost(z0 - ei - ej)) / (4 * h * h)
    # the QP holds 1/2 z^T P z, i.e. P = Hessian of the cost (the cost itself is e^T W e: factor 2)
    np.testing.assert_allclose(H, 0.5 * Hn, rtol=1e-5, atol=1e-6)


@pytest.fixture(scope="module")
def model_flyby(flyby_mission):
    """Flyby over the whole route with the controller's own RK4 model as the plant."""
    ctrl = FlybyMPC(flyby_mission, 10.0)
    plant = Dynamics(RigidBodyModel.from_vehicle(flyby_mission.vehicle), 0.1)
    p0 = flyby_mission.points[0]
    x = make_state(p0.r, p0.q)
    t = 0.0
    log = []
    for _ in range(2200):
        out = ctrl.step(x, t)
        assert np.all(np.isfinite(out.u)) and np.all(out.u >= 0) and np.all(out.u <= ctrl.f_max + 1e-12)
        log.append((t, x.copy(), ctrl._s_anchor, out.plan.progress.copy()))
        x = plant.step(x, out.u)
        t += 0.1
        if np.linalg.norm(x[:3] - flyby_mission.positions[-1]) < 0.1 and np.linalg.norm(x[7:10]) < 0.01:
            break
    return ctrl, log, x, t


def test_progress_is_monotone(model_flyby):
    _, log, _, _ = model_flyby
    s = np.array([r[2] for r in log])
    assert np.all(np.diff(s) >= -1e-12)
    assert s[-1] > 0.99 * model_flyby[0].path_length
    for _, _, _, plan_s in log[::50]:
        assert np.all(np.diff(plan_s) >= -1e-6)  # the plan's progress never goes backwards either


def test_last_point_is_reached_at_rest(model_flyby, flyby_mission):
    ctrl, log, x, t = model_flyby
    assert np.linalg.norm(x[:3] - flyby_mission.positions[-1]) < 0.1
    assert np.linalg.norm(x[7:10]) < 0.01
    assert t < 165.6  # the paper's inspect time
    speeds = np.array([np.linalg.norm(r[1][7:10]) for r in log])
    # no stop before the end: the speed stays up between the first and the last metres
    s = np.array([r[2] for r in log])
    mid = (s > 1.0) & (s < ctrl.path_length - 1.0)
    assert speeds[mid].min() > 0.01


# ---------------------------------------------------------------------------------------------
# the path bent round the keep-outs (BlendedPath keepouts/clearance, MPCSettings.reference_clearance)
# ---------------------------------------------------------------------------------------------
def _binding_corridor_flyby():
    from sim.bench_suite import FlightClass, class_mission

    return class_mission(FlightClass("corridor-8-flyby", "corridor-binding", "flyby"))


def test_flyby_path_is_bent_round_the_keepouts_it_cuts():
    """The binding corridor's straight legs cut 0.25 m into keep-out + margin. The controller's
    path keeps margin + clearance from every keep-out wherever it is 0.5 m of s or more from an
    inspection point, passes through the points themselves, keeps a unit tangent that matches
    its positions (no kink: the moves are dilated before they are smoothed, so the projection
    after them does not act), and its speed limit holds the bend's lateral acceleration."""
    from qpmpc.reference import BEND_POINT_RAMP_M

    m = _binding_corridor_flyby()
    c = FlybyMPC(m, 10.0)
    st = c.settings
    bp = c.bpath
    assert bp.bent and bp.bend_clearance == pytest.approx(st.keepout_margin + st.reference_clearance)
    plain = FlybyMPC(m, 10.0, FlybySettings(reference_clearance=0.0)).bpath
    assert not plain.bent
    s = np.linspace(0.0, bp.length, 6001)
    p, p0 = bp.position(s), plain.position(s)
    far = np.min(np.abs(s[:, None] - bp.s_points[None]), axis=1) >= BEND_POINT_RAMP_M
    assert signed_distances(c.ellipsoids, p0[far]).min() < st.keepout_margin          # the straight legs cut in
    assert signed_distances(c.ellipsoids, p[far]).min() >= bp.bend_clearance - 2e-3   # (grid interpolation)
    np.testing.assert_allclose(bp.position(bp.s_points), m.positions, atol=1e-12)
    t = bp.tangent(s)
    np.testing.assert_allclose(np.linalg.norm(t, axis=1), 1.0, atol=1e-12)
    num = np.gradient(p, s, axis=0)
    num /= np.linalg.norm(num, axis=1, keepdims=True)
    assert np.max(np.linalg.norm(num[1:-1] - t[1:-1], axis=1)) < 1e-2
    # the speed limit holds the bend's lateral acceleration (curvature from the positions)
    # (at twice the bend's grid step: between its nodes the moves are linear)
    from qpmpc.path import PATH_BEND_GRID_M

    sc = np.arange(0.0, bp.length, 2 * PATH_BEND_GRID_M)
    pc = bp.position(sc)
    moved = np.linalg.norm(pc - plain.position(sc), axis=1) > 0.01
    kappa = np.linalg.norm(np.gradient(np.gradient(pc, sc, axis=0), sc, axis=0), axis=1)
    assert moved.any() and kappa[moved].max() > 0.1
    v = bp.speed_limit(sc)
    assert np.all(v[moved] ** 2 * kappa[moved] <= st.a_lat * 1.1), (v[moved] ** 2 * kappa[moved]).max()
    assert np.all(bp.speed_limit(s) <= plain.speed_limit(s) + 1e-12)
    # s is not arc length on the bend: the vehicle's own speed, |dp/ds| times the progress
    # speed, is what stays within the plain path's limit (the velocity box, the cruise speed)
    stretch = np.linalg.norm(np.gradient(pc, sc, axis=0), axis=1)
    assert stretch[moved].max() > 1.01
    np.testing.assert_allclose(bp.stretch(sc)[1:-1], stretch[1:-1], atol=5e-3)
    assert np.all(bp.speed_limit(sc) * bp.stretch(sc) <= plain.speed_limit(sc) + 1e-9)


def test_reference_flyby_path_is_not_bent(flyby_mission):
    """The Gateway route keeps clear of its keep-outs: the path is the plain blended path, bit
    for bit (nominal flyby flights fly as before)."""
    c = FlybyMPC(flyby_mission, 10.0)
    plain = FlybyMPC(flyby_mission, 10.0, FlybySettings(reference_clearance=0.0)).bpath
    assert not c.bpath.bent
    s = np.linspace(0.0, c.bpath.length, 4001)
    np.testing.assert_array_equal(c.bpath.position(s), plain.position(s))
    np.testing.assert_array_equal(c.bpath.speed_limit(s), plain.speed_limit(s))


def test_flyby_through_a_keepout_completes_with_the_bend_and_stalls_without():
    """The flyby on the binding corridor: on the straight path the contouring cost (400 per m^2)
    outweighs the progress reward and the plan stops dead 0.5 m before the first keep-out that
    cuts the leg (x = 2.51 m, at rest from 35 s on, for as long as it is flown); on the bent
    path it completes the route."""
    from sim.bench import fly_model

    m = _binding_corridor_flyby()
    straight = FlybyMPC(m, 10.0, FlybySettings(reference_clearance=0.0))
    X = np.array([x for _, x, _, _ in fly_model(straight, m, 450)])
    assert X[-1, 0] < 3.0 and np.linalg.norm(X[-100:, 7:10], axis=1).max() < 0.005   # stuck before x = 3
    bent = FlybyMPC(m, 10.0)
    recs = list(fly_model(bent, m, 700))
    X = np.array([x for _, x, _, _ in recs])
    end = m.positions[-1]
    done = np.nonzero((np.linalg.norm(X[:, 0:3] - end, axis=1) <= 0.1) & (np.linalg.norm(X[:, 7:10], axis=1) < 0.01))[0]
    assert done.size, "the bent flyby did not come to rest at the last point"
    assert bent.qp_failures == 0
    P = X[: done[0] + 1, 0:3]
    assert signed_distances(bent.ellipsoids, P).min() >= bent.settings.keepout_margin - 1e-6


def test_corner_cut_is_capped_by_the_passing_radius(flyby_mission):
    """A point is passed once the vehicle comes within min(0.25, r_in) of it (the contract's
    rule). A larger ``max_cut`` than that fraction of it allows would let the blend miss the point
    (0.3 on the reference route: the flight passed only its first point in 330 s); the cut is
    capped at each point at POINT_CUT_FRACTION of the passing radius, and below the cap the
    setting is what it was."""
    from qpmpc.flyby import POINT_CUT_FRACTION, POINT_PASS_RADIUS_M

    m = flyby_mission
    cap = POINT_CUT_FRACTION * np.minimum(POINT_PASS_RADIUS_M, np.array([p.r_in for p in m.points]))
    for cut, want in ((0.3, cap), (0.1, np.minimum(0.1, cap))):
        c = FlybyMPC(m, 10.0, FlybySettings(max_cut=cut))
        miss = np.linalg.norm(c.bpath.position(c.bpath.s_points[1:-1]) - m.positions[1:-1], axis=1)
        assert np.all(miss <= want[1:-1] + 1e-9), (cut, miss)
        assert np.any(miss >= 0.9 * want[1:-1]), (cut, miss)   # the cap (or the setting) is what binds
