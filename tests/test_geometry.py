"""qpmpc/geometry.py: the keep-out half-spaces and keep-in polygon rows are conservative (a
restriction, never a relaxation), the nearest boundary point is the nearest, and the keep-out
selection does not drop an ellipsoid within reach."""

from __future__ import annotations

import numpy as np
import pytest
from scipy.optimize import minimize

from qpmpc.geometry import (
    EllipsoidSet,
    Polyline,
    keepout_halfspaces,
    nearest_boundary_points,
    push_out_of_keepouts,
    select_keepouts,
    tube_directions,
    tube_rows,
)
from qpmpc.rotation import quat_normalize, quat_to_rot

N_SAMPLES = 10_000


def random_ellipsoid(rng, lo=0.3, hi=3.0):
    """Random pose, clearly anisotropic axes (ratio >= 3 between largest and smallest)."""
    a = np.sort(rng.uniform(lo, hi, 3))
    a[0] = min(a[0], a[2] / 3.0)
    rng.shuffle(a)
    R = quat_to_rot(quat_normalize(rng.normal(size=4)))
    c = rng.uniform(-5, 5, 3)
    return EllipsoidSet(c[None], R[None], a[None])


def level(ell: EllipsoidSet, p):
    return ell.level(np.atleast_2d(p))[:, 0]


def distance_to(ell: EllipsoidSet, p):
    """Exact distance of points to ellipsoid 0 (0 inside), via nearest_boundary_points."""
    M = len(p)
    ps, _, inside = nearest_boundary_points(p, np.repeat(ell.centers, M, 0), np.repeat(ell.rotations, M, 0),
                                            np.repeat(ell.semi_axes, M, 0))
    return np.where(inside, 0.0, np.linalg.norm(p - ps, axis=1))


def points_at_levels(rng, ell: EllipsoidSet, levels):
    """Points at the given levels along random directions (in the ellipsoid's own coordinates)."""
    d = rng.normal(size=(len(levels), 3))
    d /= np.linalg.norm(d, axis=1, keepdims=True)
    y = d * ell.semi_axes[0] * np.sqrt(np.asarray(levels))[:, None]
    return ell.centers[0] + y @ ell.rotations[0].T


def samples_near(rng, ell: EllipsoidSet, n=N_SAMPLES, pad=1.0):
    """Uniform points in the ellipsoid's bounding box grown by ``pad`` (its local frame)."""
    a = ell.semi_axes[0]
    y = rng.uniform(-(a + pad), a + pad, size=(n, 3))
    return ell.centers[0] + y @ ell.rotations[0].T


# ---------------------------------------------------------------------------------------------
# keep-out half-spaces
# ---------------------------------------------------------------------------------------------
@pytest.mark.parametrize("seed", [0, 1, 2])
@pytest.mark.parametrize("margin", [0.0, 0.1])
def test_keepout_halfspaces_are_conservative(seed, margin):
    rng = np.random.default_rng(seed)
    ell = random_ellipsoid(rng)
    # predicted positions: outside (some near the surface, some far) and inside, plus the centre
    lv = np.r_[rng.uniform(1.0001, 1.2, 10), rng.uniform(1.2, 12.0, 15), rng.uniform(0.0, 0.999, 14)]
    pbar = np.vstack([points_at_levels(rng, ell, lv), ell.centers])
    idx = np.zeros((len(pbar), 1), dtype=int)
    G, h, active, inside = keepout_halfspaces(pbar, ell, idx, margin)
    assert active.all()
    np.testing.assert_array_equal(inside[:, 0], np.r_[lv <= 1.0, True])
    np.testing.assert_allclose(np.linalg.norm(G, axis=-1), 1.0, rtol=1e-12)
    pts = samples_near(rng, ell)
    lvl = level(ell, pts)
    dist = distance_to(ell, pts)
    sat = pts @ G[:, 0].T >= h[:, 0][None]                      # (samples, rows)
    assert sat.sum() > 50_000, "the test must exercise many satisfying points"
    ok_pts = np.any(sat, axis=1)
    # every point satisfying any row is outside the ellipsoid, by at least the margin
    assert lvl[ok_pts].min() >= 1.0
    assert dist[ok_pts].min() >= margin - 1e-9
    # and the rows are tangent (not needlessly conservative): the plane n.p = h - margin supports E
    # (E lies in n.p <= max_E n.p = n.c + sqrt(n^T R diag(a^2) R^T n), touching it)
    n = G[:, 0]
    support_max = np.einsum("ki,i->k", n, ell.centers[0]) + np.sqrt(
        np.einsum("ki,ij,kj->k", n, ell.rotations[0] @ np.diag(ell.semi_axes[0] ** 2) @ ell.rotations[0].T, n))
    np.testing.assert_allclose(h[:, 0] - margin, support_max, atol=1e-9)
    # outside predictions: the normal points from the nearest boundary point to the prediction
    out = ~inside[:, 0]
    ps, _, _ = nearest_boundary_points(pbar[out], np.repeat(ell.centers, out.sum(), 0),
                                       np.repeat(ell.rotations, out.sum(), 0), np.repeat(ell.semi_axes, out.sum(), 0))
    gap = np.linalg.norm(pbar[out] - ps, axis=1)
    np.testing.assert_allclose(np.einsum("ki,ki->k", n[out], pbar[out] - ps), gap, rtol=1e-7, atol=1e-10)
    # an outside prediction at distance >= margin satisfies its own row (the row is not absurd)
    own = np.einsum("ki,ki->k", G[:, 0], pbar) >= h[:, 0] - 1e-12
    far = out & (distance_to(ell, pbar) >= margin)
    assert own[far].all()


def test_keepout_halfspaces_unused_rows_and_several_ellipsoids(rng):
    ells = [random_ellipsoid(rng) for _ in range(3)]
    ell = EllipsoidSet(np.vstack([e.centers for e in ells]), np.vstack([e.rotations for e in ells]),
                       np.vstack([e.semi_axes for e in ells]))
    pbar = rng.uniform(-8, 8, (6, 3))
    idx = np.array([[0, 1, 2, -1]] * 6)
    G, h, active, _ = keepout_halfspaces(pbar, ell, idx, 0.05)
    assert active[:, :3].all() and not active[:, 3].any()
    assert np.all(G[:, 3] == 0) and np.all(h[:, 3] == 0)
    pts = rng.uniform(-10, 10, (N_SAMPLES, 3))
    for j in range(3):
        sat = np.any(pts @ G[:, j].T >= h[:, j][None], axis=1)
        assert ell.level(pts[sat])[:, j].min() >= 1.0


# ---------------------------------------------------------------------------------------------
# nearest boundary point
# ---------------------------------------------------------------------------------------------
def brute_force_nearest(p, c, R, a):
    """Nearest point of the ellipsoid surface: dense (theta, phi) grid, then local refinement."""
    th, ph = np.meshgrid(np.linspace(0, np.pi, 181), np.linspace(-np.pi, np.pi, 361), indexing="ij")

    def surf(t, f):
        y = np.stack([a[0] * np.sin(t) * np.cos(f), a[1] * np.sin(t) * np.sin(f), a[2] * np.cos(t)], axis=-1)
        return c + y @ R.T

    S = surf(th, ph)
    d2 = np.sum((S - p) ** 2, axis=-1)
    i = np.unravel_index(np.argmin(d2), d2.shape)
    res = minimize(lambda v: np.sum((surf(v[0], v[1]) - p) ** 2), x0=[th[i], ph[i]], method="Nelder-Mead",
                   options={"xatol": 1e-12, "fatol": 1e-16, "maxiter": 4000})
    q = surf(res.x[0], res.x[1])
    return q, float(np.linalg.norm(q - p))


@pytest.mark.parametrize("seed", range(4))
def test_nearest_boundary_point_matches_brute_force(seed):
    rng = np.random.default_rng(100 + seed)
    ell = random_ellipsoid(rng, 0.1, 4.0)
    c, R, a = ell.centers[0], ell.rotations[0], ell.semi_axes[0]
    lv = np.r_[1.0 + 1e-6, rng.uniform(1.001, 1.5, 3), rng.uniform(2.0, 50.0, 3), 400.0]
    p = points_at_levels(rng, ell, lv)
    M = len(p)
    ps, n, inside = nearest_boundary_points(p, np.repeat(c[None], M, 0), np.repeat(R[None], M, 0), np.repeat(a[None], M, 0))
    assert not inside.any()
    np.testing.assert_allclose(level(ell, ps), 1.0, atol=1e-10)
    for k in range(M):
        q, d_bf = brute_force_nearest(p[k], c, R, a)
        d = np.linalg.norm(p[k] - ps[k])
        assert d <= d_bf + 1e-9, (k, d, d_bf)            # never farther than the brute-force minimum
        assert d == pytest.approx(d_bf, abs=1e-6)
        np.testing.assert_allclose(ps[k], q, atol=2e-4)
    # outward normal P (p* - c): parallel to p - p* for outside points
    nn = n / np.linalg.norm(n, axis=1, keepdims=True)
    dd = (p - ps) / np.linalg.norm(p - ps, axis=1, keepdims=True)
    np.testing.assert_allclose(np.einsum("ki,ki->k", nn, dd), 1.0, atol=1e-9)


def test_nearest_boundary_point_for_inside_points_is_radial(rng):
    ell = random_ellipsoid(rng)
    c, R, a = ell.centers[0], ell.rotations[0], ell.semi_axes[0]
    p = np.vstack([points_at_levels(rng, ell, rng.uniform(0.0, 0.99, 20)), c[None]])
    M = len(p)
    ps, n, inside = nearest_boundary_points(p, np.repeat(c[None], M, 0), np.repeat(R[None], M, 0), np.repeat(a[None], M, 0))
    assert inside.all()
    np.testing.assert_allclose(level(ell, ps), 1.0, atol=1e-10)
    u, v = p[:-1] - c, ps[:-1] - c
    cosang = np.einsum("ki,ki->k", u, v) / np.linalg.norm(u, axis=1) / np.linalg.norm(v, axis=1)
    np.testing.assert_allclose(cosang, 1.0, atol=1e-9)
    assert np.all(np.isfinite(ps)) and np.all(np.isfinite(n)) and np.linalg.norm(n[-1]) > 0


# ---------------------------------------------------------------------------------------------
# keep-out selection
# ---------------------------------------------------------------------------------------------
def true_distances(p, ell: EllipsoidSet):
    """``(M, E)`` exact distances (0 inside)."""
    M, E = len(p), len(ell)
    P = np.repeat(p, E, axis=0)
    e = np.tile(np.arange(E), M)
    ps, _, inside = nearest_boundary_points(P, ell.centers[e], ell.rotations[e], ell.semi_axes[e])
    return np.where(inside, 0.0, np.linalg.norm(P - ps, axis=1)).reshape(M, E)


def random_field(rng, n_ell):
    cs, Rs, As = [], [], []
    for _ in range(n_ell):
        e = random_ellipsoid(rng, 0.1, 2.0)
        cs.append(rng.uniform(-6, 6, 3))
        Rs.append(e.rotations[0])
        As.append(e.semi_axes[0])
    return EllipsoidSet(np.array(cs), np.array(Rs), np.array(As))


@pytest.mark.parametrize("seed", range(3))
def test_select_keepouts_keeps_every_ellipsoid_within_reach_when_few_spheres(seed):
    """Spheres (the bound ``|p - c| - a_max`` is then exact): nothing within reach is dropped."""
    rng = np.random.default_rng(200 + seed)
    E, K, reach = 12, 5, 2.0
    r = rng.uniform(0.2, 1.5, E)
    ell = EllipsoidSet(rng.uniform(-6, 6, (E, 3)), np.repeat(np.eye(3)[None], E, 0), np.repeat(r[:, None], 3, 1))
    p = rng.uniform(-7, 7, (400, 3))
    idx, saturated = select_keepouts(p, ell, K, reach)
    d = true_distances(p, ell)
    checked = 0
    over = 0
    for k in range(len(p)):
        within = set(np.nonzero(d[k] <= reach)[0].tolist())
        chosen = set(idx[k][idx[k] >= 0].tolist())
        used = idx[k][idx[k] >= 0]
        assert np.all(np.diff(used) > 0)                 # in index order
        if len(within) <= K:
            checked += 1
            assert within <= chosen, (k, within, chosen)
        else:
            over += 1
            # the K nearest
            assert chosen == set(np.argsort(d[k])[:K].tolist())
    assert checked > 100
    assert saturated == (over > 0)


def test_select_keepouts_never_misses_an_ellipsoid_within_reach():
    """Docstring guarantee: no ellipsoid within ``reach`` is missed when at most ``k_max`` are.
    Regression: the ranking by the loose bound ``|p - c| - a_max`` dropped A for the needle B."""
    # constructed case: k_max = 1, reach = 1 m. A: sphere r = 0.5 whose surface is 0.8 m from p
    # (within reach). B: a needle with semi-axes (10, 0.1, 0.1) along x centred 10.5 m away along
    # y: bound 10.5 - 10 = 0.5 < 0.8, true distance 10.4 m. Only A is within reach.
    ell = EllipsoidSet(np.array([[1.3, 0.0, 0.0], [0.0, 10.5, 0.0]]), np.repeat(np.eye(3)[None], 2, 0),
                       np.array([[0.5, 0.5, 0.5], [10.0, 0.1, 0.1]]))
    p = np.zeros((1, 3))
    d = true_distances(p, ell)[0]
    assert d[0] == pytest.approx(0.8) and d[1] == pytest.approx(10.4)
    idx, saturated = select_keepouts(p, ell, 1, 1.0)
    assert 0 in idx[0], f"the only ellipsoid within reach (A) was dropped for {idx[0]}"
    assert not saturated


def test_controller_selection_keeps_every_ellipsoid_within_reach_on_the_reference_route(reference_mission):
    """Along the reference schedule (every 0.5 s, the horizon's reference positions as the
    predictions), at every stage, whenever at most K ellipsoids are truly within reach of that
    stage's position they are all in that stage's rows (issue 9, item 5: one set ranked from the
    span's centre was used for every stage)."""
    from qpmpc.mpc import LingerMPC, MPCSettings

    ctrl = LingerMPC(reference_mission, 10.0, MPCSettings(horizon=20))
    K, reach = ctrl.settings.keepout_rows, ctrl.settings.keepout_reach
    missed = []
    n_stages = 0
    for t in np.arange(0.0, ctrl.schedule.t_end, 0.5):
        pbar = ctrl.schedule.states(t + ctrl.knot_times[1:])[:, 0:3]
        idx, saturated = select_keepouts(pbar, ctrl.ellipsoids, K, reach)
        d = true_distances(pbar, ctrl.ellipsoids)
        for k in range(len(pbar)):
            within = set(np.nonzero(d[k] <= reach)[0].tolist())
            chosen = set(idx[k][idx[k] >= 0].tolist())
            if len(within) <= K:
                n_stages += 1
                if not within <= chosen:
                    missed.append((float(t), k, sorted(within - chosen)))
            else:
                assert saturated
    assert n_stages > 1000
    assert not missed, f"{len(missed)} stages drop an ellipsoid within reach; first {missed[:3]}"


def test_selection_is_per_stage_across_a_long_horizon():
    """Two spheres at the two ends of a 10 m horizon, one row: each stage gets the sphere near it
    (a single set for the whole span would give one stage a sphere 10 m away, and leave the other
    sphere out). With two rows the union fits and is every stage's set, each sphere in one row."""
    ell = EllipsoidSet(np.array([[0.0, 1.0, 0.0], [10.0, 1.0, 0.0]]), np.repeat(np.eye(3)[None], 2, 0), np.full((2, 3), 0.5))
    p = np.c_[np.linspace(0.0, 10.0, 11), np.zeros(11), np.zeros(11)]
    idx, saturated = select_keepouts(p, ell, 1, 2.0)
    assert idx[0, 0] == 0 and idx[-1, 0] == 1
    assert np.all(idx[4:7, 0] == -1)        # nothing within 2 m of the middle
    assert not saturated
    idx, saturated = select_keepouts(p, ell, 2, 2.0)
    assert np.all(idx == [0, 1]) and not saturated
    # with both within reach of one stage and one row, that stage saturates and keeps the nearer
    idx, saturated = select_keepouts(np.array([[4.0, 0.0, 0.0]]), ell, 1, 10.0)
    assert saturated and idx[0, 0] == 0


def test_select_keepouts_marks_unused_rows():
    ell = EllipsoidSet(np.array([[0.0, 0.0, 0.0]]), np.eye(3)[None], np.ones((1, 3)))
    idx, saturated = select_keepouts(np.array([[9.5, 0, 0], [9.0, 0, 0]]), ell, 3, 1.0)
    np.testing.assert_array_equal(idx, [[-1, -1, -1], [-1, -1, -1]])
    assert not saturated
    # one stage within reach: the union (fits in the rows) is every stage's set
    idx, saturated = select_keepouts(np.array([[1.5, 0, 0], [9.0, 0, 0]]), ell, 3, 1.0)
    np.testing.assert_array_equal(idx, [[0, -1, -1], [0, -1, -1]])
    assert not saturated
    idx, saturated = select_keepouts(np.zeros((2, 3)), EllipsoidSet.from_ellipsoids([]), 2, 1.0)
    assert idx.tolist() == [[-1, -1]] * 2 and not saturated


# ---------------------------------------------------------------------------------------------
# keep-in polygon
# ---------------------------------------------------------------------------------------------
def line_distance(p, a, b):
    t = (b - a) / np.linalg.norm(b - a)
    w = p - a
    return np.linalg.norm(w - (w @ t)[:, None] * t, axis=1), w @ t


@pytest.mark.parametrize("m", [3, 4, 8, 16])
@pytest.mark.parametrize("seed", [0, 1])
def test_tube_rows_are_inside_the_tube_constant_radius(m, seed):
    rng = np.random.default_rng(300 + seed)
    a, b = rng.uniform(-5, 5, 3), rng.uniform(-5, 5, 3)
    b = a + 4.0 * (b - a) / np.linalg.norm(b - a)
    r = 1.0
    path = Polyline(np.array([a, b]), np.array([r, r]))
    L = np.linalg.norm(b - a)
    tax = (b - a) / L
    # predicted positions along and around the segment (the rows depend on p only via its projection)
    pbar = a + rng.uniform(-0.5, 1.5, (20, 1)) * (b - a) + rng.normal(scale=0.7, size=(20, 3))
    for shrink in (0.0, 0.05):
        D, e = tube_rows(pbar, np.zeros(20, dtype=int), path, m, shrink=shrink)
        assert D.shape == (20, m + 2, 3) and e.shape == (20, m + 2)
        np.testing.assert_allclose(D[:, :m] @ tax, 0.0, atol=1e-12)
        np.testing.assert_allclose(D[:, m] @ tax, 1.0)
        np.testing.assert_allclose(D[:, m + 1] @ tax, -1.0)
        np.testing.assert_allclose(np.linalg.norm(D, axis=-1), 1.0, rtol=1e-12)
        # 10,000 points in a box around the segment: those satisfying all rows (of any stage) are
        # within the radius of the segment (clamped: past an end, of its end point)
        pts = a + rng.uniform(-0.3, 1.3, (N_SAMPLES, 1)) * (b - a) + rng.uniform(-1.6 * r, 1.6 * r, (N_SAMPLES, 3))
        dist, s = line_distance(pts, a, b)
        seg_dist = np.linalg.norm(pts - (a + np.clip(s / L, 0, 1)[:, None] * (b - a)), axis=1)
        s_bar = (pbar - a) @ tax
        n_sat = 0
        for k in range(20):
            sat = np.all(pts @ D[k].T <= e[k][None], axis=1)
            n_sat += int(sat.sum())
            if not sat.any():     # a prediction far past an end: the window is the end plane
                assert not -0.25 - 0.5 < s_bar[k] < L + 0.25 + 0.5
                continue
            assert seg_dist[sat].max() <= r - shrink + 1e-12
            # tightness: a stage wholly inside the segment contains the inscribed disc of radius
            # (r - shrink) cos(pi/m) over its axial window
            if 0.5 <= s_bar[k] <= L - 0.5:
                inner = (dist <= (r - shrink) * np.cos(np.pi / m) - 1e-9) & (np.abs(s - s_bar[k]) <= 0.5 - 1e-9)
                assert inner.sum() > 50 and np.all(sat[inner])
        assert n_sat > 2000


def test_tube_rows_with_a_changing_radius_stay_within_the_local_radius(rng):
    """The radius changes along the segment: points satisfying the rows and within 0.5 m (axially)
    of the prediction's projection are within the keep-in radius at their own projection."""
    a, b = np.zeros(3), np.array([3.0, 1.0, -1.0])
    path = Polyline(np.array([a, b]), np.array([1.4, 0.6]))
    L = np.linalg.norm(b - a)
    pbar = a + np.linspace(0.05, 0.95, 10)[:, None] * (b - a) + rng.normal(scale=0.3, size=(10, 3))
    D, e = tube_rows(pbar, np.zeros(10, dtype=int), path, 8)
    tau_bar, _ = path.project(pbar, np.zeros(10, dtype=int))
    pts = a + rng.uniform(-0.1, 1.1, (N_SAMPLES, 1)) * (b - a) + rng.uniform(-1.5, 1.5, (N_SAMPLES, 3))
    dist, s = line_distance(pts, a, b)
    tau = np.clip(s / L, 0, 1)
    local_r = path.radius_at(np.zeros(N_SAMPLES, dtype=int), tau)
    n_checked = 0
    for k in range(10):
        sat = np.all(pts @ D[k].T <= e[k][None], axis=1) & (np.abs(s - tau_bar[k] * L) <= 0.5) & (s >= 0) & (s <= L)
        n_checked += sat.sum()
        assert np.all(dist[sat] <= local_r[sat] + 1e-12)
    assert n_checked > 1000


def test_tube_rows_pick_each_stage_segment():
    P = np.array([[0.0, 0, 0], [2.0, 0, 0], [2.0, 2.0, 0]])
    path = Polyline(P, np.array([1.0, 1.0, 1.0]))
    p = np.array([[1.0, 0.1, 0.0], [2.1, 1.0, 0.0]])
    D, e = tube_rows(p, np.array([0, 1]), path, 6)
    # stage 0 around the x axis, stage 1 around the line x = 2 (along y)
    assert np.allclose(D[0][:6, 0], 0) and np.allclose(D[1][:6, 1], 0)
    np.testing.assert_allclose(D[0][6:], [[1, 0, 0], [-1, 0, 0]])
    np.testing.assert_allclose(D[1][6:], [[0, 1, 0], [0, -1, 0]])
    # the axis points satisfy their stage's rows with the full slack r cos(pi/m), and the axial
    # rows with the window's half-width
    np.testing.assert_allclose(e[0][:6] - D[0][:6] @ np.array([1.0, 0, 0]), np.cos(np.pi / 6))
    np.testing.assert_allclose(e[1][:6] - D[1][:6] @ np.array([2.0, 1.0, 0]), np.cos(np.pi / 6))
    np.testing.assert_allclose(e[0][6:] - D[0][6:] @ np.array([1.0, 0, 0]), 0.5)


def test_tube_directions_are_an_orthonormal_fan(rng):
    for _ in range(20):
        ax = rng.normal(size=3)
        d = tube_directions(ax, 7)
        np.testing.assert_allclose(d @ ax, 0.0, atol=1e-12)
        np.testing.assert_allclose(np.linalg.norm(d, axis=1), 1.0)
        ang = np.arccos(np.clip(np.einsum("ki,ki->k", d, np.roll(d, -1, 0)), -1, 1))
        np.testing.assert_allclose(ang, 2 * np.pi / 7, atol=1e-9)


def test_polyline_distance_matches_dense_sampling(rng):
    P = rng.uniform(-3, 3, (5, 3))
    path = Polyline(P, np.ones(5))
    q = rng.uniform(-4, 4, (200, 3))
    best, seg, tau = path.distance(q)
    s = np.linspace(0, 1, 2001)
    dense = np.vstack([P[i] + s[:, None] * (P[i + 1] - P[i]) for i in range(4)])
    bf = np.min(np.linalg.norm(q[:, None] - dense[None], axis=-1), axis=1)
    assert np.all(best <= bf + 1e-12)
    np.testing.assert_allclose(best, bf, atol=5e-3)
    closest = P[seg] + tau[:, None] * (P[seg + 1] - P[seg])
    np.testing.assert_allclose(np.linalg.norm(q - closest, axis=1), best, atol=1e-12)


# ---------------------------------------------------------------------------------------------
# the fast implementations against the previous (reference) ones and the exact geometry
# ---------------------------------------------------------------------------------------------
def ref_nearest_boundary_points(p, centers, rotations, semi_axes, iters=30):
    """The previous exact implementation (Newton on the secular equation itself from 0)."""
    y = np.einsum("mi,mij->mj", p - centers, rotations)
    a2 = semi_axes**2
    lvl = np.sum(y * y / a2, axis=1)
    inside = lvl <= 1.0
    lam = np.zeros(len(p))
    out = ~inside
    if np.any(out):
        yo, ao = y[out], a2[out]
        lo = np.zeros(len(yo))
        for _ in range(iters):
            den = ao + lo[:, None]
            t = ao * yo * yo / den**2
            g = t.sum(axis=1) - 1.0
            dg = -2.0 * (t / den).sum(axis=1)
            step = g / dg
            lo = lo - step
            if np.all(np.abs(step) <= 1e-12 * (1.0 + lo)):
                break
        lam[out] = lo
    ys = y * a2 / (a2 + lam[:, None])
    if np.any(inside):
        s = np.sqrt(np.maximum(lvl[inside], 1e-300))
        yi = y[inside]
        zero = s < 1e-12
        yi = np.where(zero[:, None], np.array([0.0, 0.0, 1.0]) * semi_axes[inside], yi / np.where(zero, 1.0, s)[:, None])
        ys[inside] = yi
    p_star = centers + np.einsum("mij,mj->mi", rotations, ys)
    normal = np.einsum("mij,mj->mi", rotations, ys / a2)
    return p_star, normal, inside


def ref_keepout_halfspaces(p, ell, idx, margin):
    """The previous implementation (exact nearest points of the active rows)."""
    N, K = idx.shape
    active = idx >= 0
    G = np.zeros((N, K, 3))
    h = np.zeros((N, K))
    inside = np.zeros((N, K), dtype=bool)
    if np.any(active):
        kk, jj = np.nonzero(active)
        e = idx[kk, jj]
        ps, n, ins = ref_nearest_boundary_points(p[kk], ell.centers[e], ell.rotations[e], ell.semi_axes[e])
        nn = n / np.linalg.norm(n, axis=1, keepdims=True)
        G[kk, jj] = nn
        h[kk, jj] = np.einsum("mi,mi->m", nn, ps) + margin
        inside[kk, jj] = ins
    return G, h, active, inside


def ref_level(ell, p):
    y = np.einsum("mki,kij->mkj", p[:, None, :] - ell.centers[None], ell.rotations)
    return np.sum((y / ell.semi_axes[None]) ** 2, axis=-1)


def ref_project(path, p, seg):
    a = path.points[seg]
    d = path.points[seg + 1] - a
    tau = np.clip(np.einsum("ni,ni->n", p - a, d) / np.einsum("ni,ni->n", d, d), 0.0, 1.0)
    closest = a + tau[:, None] * d
    return tau, np.linalg.norm(p - closest, axis=1)


def ref_distance(path, p):
    M = len(p)
    best = np.full(M, np.inf)
    bseg = np.zeros(M, dtype=int)
    btau = np.zeros(M)
    for s in range(path.n_segments):
        tau, dist = ref_project(path, p, np.full(M, s))
        better = dist < best
        best = np.where(better, dist, best)
        bseg = np.where(better, s, bseg)
        btau = np.where(better, tau, btau)
    return best, bseg, btau


def ellipsoid_field(rng, n, max_ratio=10.0):
    """``n`` random poses and axes with largest/smallest up to ``max_ratio`` (half of them at it)."""
    amax = rng.uniform(0.2, 5.0, n)
    ratio = np.where(rng.random(n) < 0.5, max_ratio, rng.uniform(1.0, max_ratio, n))
    a = np.stack([amax, amax / ratio * rng.uniform(1.0, ratio), amax / ratio], axis=1)
    a = rng.permuted(a, axis=1)
    R = np.array([quat_to_rot(quat_normalize(q)) for q in rng.normal(size=(n, 4))])
    return EllipsoidSet(rng.uniform(-20, 20, (n, 3)), R, a)


def points_at_distances(rng, ell, e, dist, near_axis=0.3):
    """Points at exactly ``dist`` outside ellipsoid ``e[k]``: a boundary point plus ``dist`` along
    its outward normal (its nearest point, the set being convex). A share of the boundary points is
    within a tiny angle of a semi-axis tip."""
    M = len(e)
    a = ell.semi_axes[e]
    u = rng.normal(size=(M, 3))
    ax = rng.random(M) < near_axis
    tip = np.eye(3)[rng.integers(0, 3, ax.sum())] * rng.choice([-1.0, 1.0], (ax.sum(), 1))
    u[ax] = tip + rng.normal(size=(ax.sum(), 3)) * 10 ** rng.uniform(-12, -1, (ax.sum(), 1))
    ys = u * a
    ys /= np.sqrt(np.sum(ys**2 / a**2, axis=1))[:, None]
    n = ys / a**2
    n /= np.linalg.norm(n, axis=1, keepdims=True)
    R, c = ell.rotations[e], ell.centers[e]
    return c + np.einsum("mij,mj->mi", R, ys + dist[:, None] * n)


def support(ell, e, n):
    """``max_{x in E} n . x`` for unit normals ``n`` against ellipsoids ``e``."""
    loc = np.einsum("mi,mij->mj", n, ell.rotations[e]) * ell.semi_axes[e]
    return np.einsum("mi,mi->m", n, ell.centers[e]) + np.linalg.norm(loc, axis=1)


@pytest.mark.parametrize("seed", range(4))
def test_keepout_rows_are_within_1e6_m_of_the_exact_distance(seed):
    """Points 1e-3 m .. 100 m outside ellipsoids of aspect ratio up to 10 (a third near a
    semi-axis tip): each row is tangent (its plane supports the ellipsoid) and the prediction's
    distance to it is never more than the exact distance and at most 1e-6 m less."""
    rng = np.random.default_rng(400 + seed)
    ell = ellipsoid_field(rng, 40)
    N, K = 2000, 4
    idx = rng.integers(0, len(ell), (N, K))
    # the stage's position at a known distance (log-uniform, a quarter below 0.1 m) from the
    # ellipsoid of its first row; the other rows' exact distances from the reference
    dist = 10 ** np.where(rng.random(N) < 0.25, rng.uniform(-3, -1, N), rng.uniform(-3, 2, N))
    p = points_at_distances(rng, ell, idx[:, 0], dist)
    e = idx.ravel()
    P = np.repeat(p, K, axis=0)
    ps, _, ins = ref_nearest_boundary_points(P, ell.centers[e], ell.rotations[e], ell.semi_axes[e])
    exact = np.linalg.norm(P - ps, axis=1)
    np.testing.assert_allclose(exact[0::K], dist, rtol=1e-9, atol=1e-12)
    out = ~ins & (exact >= 1e-3)
    assert out[0::K].all() and out.sum() > 0.9 * len(out)
    for margin in (0.0, 0.1):
        G, h, active, inside = keepout_halfspaces(p, ell, idx, margin)
        assert active.all()
        np.testing.assert_array_equal(inside.ravel(), ins)
        n = G.reshape(-1, 3)
        np.testing.assert_allclose(np.linalg.norm(n, axis=1), 1.0, rtol=1e-12)
        # the plane n . x = h - margin supports the ellipsoid (the point is on the boundary)
        np.testing.assert_allclose(h.ravel() - margin, support(ell, e, n), atol=1e-9)
        row = np.einsum("mi,mi->m", n, P) - (h.ravel() - margin)        # p's distance to the plane
        assert np.all(row[out] <= exact[out] + 1e-9)
        assert np.all(row[out] >= exact[out] - 1e-6), np.max(exact[out] - row[out])


@pytest.mark.parametrize("seed", range(3))
def test_keepout_rows_match_the_exact_rows(seed):
    """Against the previous implementation (exact nearest points): the same masks, normals within
    1e-4 (the distance is second order in them), inside rows identical to rounding."""
    rng = np.random.default_rng(500 + seed)
    ell = ellipsoid_field(rng, 12)
    N, K = 20, 8
    idx = np.tile(rng.permutation(len(ell))[:K], (N, 1))
    idx[:, 6:] = -1
    idx[3, 2] = -1
    p = rng.uniform(-25, 25, (N, 3))
    e = idx[:5, 0]                                                         # some inside
    u = rng.normal(size=(5, 3))
    u *= rng.uniform(0.0, 0.99, (5, 1)) / np.linalg.norm(u, axis=1, keepdims=True)
    p[:5] = ell.centers[e] + np.einsum("mij,mj->mi", ell.rotations[e], u * ell.semi_axes[e])
    p[5] = ell.centers[idx[5, 1]]                                          # the centre itself
    G, h, active, inside = keepout_halfspaces(p, ell, idx, 0.1)
    G0, h0, active0, inside0 = ref_keepout_halfspaces(p, ell, idx, 0.1)
    np.testing.assert_array_equal(active, active0)
    np.testing.assert_array_equal(inside, inside0)
    assert inside.sum() >= 5 and (~inside & active).sum() > 50
    assert np.all(G[~active] == 0) and np.all(h[~active] == 0)
    np.testing.assert_allclose(G, G0, atol=1e-4)
    np.testing.assert_allclose(G[inside], G0[inside], atol=1e-12)
    np.testing.assert_allclose(h[inside], h0[inside], atol=1e-9)
    # the distance of each prediction to its plane: never worse than the exact row by 1e-6 m
    out = active & ~inside
    row = np.einsum("nki,ni->nk", G, p) - h
    row0 = np.einsum("nki,ni->nk", G0, p) - h0
    assert np.all(row[out] >= row0[out] - 1e-6)
    assert np.all(row[out] <= row0[out] + 1e-8)


def test_keepout_halfspaces_degenerate_inputs():
    ell = EllipsoidSet(np.array([[0.0, 0.0, 0.0]]), np.eye(3)[None], np.array([[1.0, 2.0, 3.0]]))
    p = np.array([[5.0, 0, 0], [0.0, 0, 0]])
    G, h, active, inside = keepout_halfspaces(p, ell, -np.ones((2, 3), dtype=int), 0.1)
    assert G.shape == (2, 3, 3) and not G.any() and not h.any() and not active.any() and not inside.any()
    G, h, active, inside = keepout_halfspaces(p, EllipsoidSet.from_ellipsoids([]), -np.ones((2, 1), dtype=int), 0.1)
    assert not active.any() and not G.any()
    G, h, active, inside = keepout_halfspaces(np.zeros((0, 3)), ell, np.zeros((0, 2), dtype=int), 0.1)
    assert G.shape == (0, 2, 3) and h.shape == (0, 2)
    # the centre: the +z semi-axis tip, as the exact version; a point on an axis: that axis' tip
    G, h, active, inside = keepout_halfspaces(p, ell, np.zeros((2, 1), dtype=int), 0.1)
    assert inside[:, 0].tolist() == [False, True]
    np.testing.assert_allclose(G[:, 0], [[1.0, 0, 0], [0, 0, 1.0]], atol=1e-12)
    np.testing.assert_allclose(h[:, 0], [1.1, 3.1], atol=1e-12)


@pytest.mark.parametrize("seed", range(3))
def test_nearest_boundary_points_match_the_previous_implementation(seed):
    rng = np.random.default_rng(600 + seed)
    ell = ellipsoid_field(rng, 30)
    M = 3000
    e = rng.integers(0, len(ell), M)
    dist = 10 ** rng.uniform(-6, 2.5, M)
    p = points_at_distances(rng, ell, e, dist)
    u = rng.normal(size=(300, 3))                                                # some inside
    u *= rng.uniform(0.0, 1.0, (300, 1)) / np.linalg.norm(u, axis=1, keepdims=True)
    p[:300] = ell.centers[e[:300]] + np.einsum("mij,mj->mi", ell.rotations[e[:300]], u * ell.semi_axes[e[:300]])
    p[300] = ell.centers[e[300]]
    args = (p, ell.centers[e], ell.rotations[e], ell.semi_axes[e])
    ps, n, inside = nearest_boundary_points(*args)
    ps0, n0, inside0 = ref_nearest_boundary_points(*args)
    np.testing.assert_array_equal(inside, inside0)
    scale = 1.0 + np.abs(p).max()
    np.testing.assert_allclose(ps, ps0, atol=1e-9 * scale)
    np.testing.assert_allclose(n, n0, rtol=1e-8, atol=1e-9 * np.abs(n0).max())
    out = ~inside
    np.testing.assert_allclose(np.linalg.norm(p[out] - ps[out], axis=1), dist[out], rtol=1e-9, atol=1e-9)


def test_level_matches_the_previous_implementation(rng):
    ell = ellipsoid_field(rng, 26)
    for M in (1, 20, 500):
        p = rng.uniform(-30, 30, (M, 3))
        np.testing.assert_allclose(ell.level(p), ref_level(ell, p), rtol=1e-12)
    assert EllipsoidSet.from_ellipsoids([]).level(np.zeros((4, 3))).shape == (4, 0)


def random_path(rng, n_points=7, constant_radius=False):
    P = np.cumsum(rng.uniform(-3, 3, (n_points, 3)), axis=0)
    r = np.full(n_points, 1.2) if constant_radius else rng.uniform(0.5, 2.0, n_points)
    return Polyline(P, r)


@pytest.mark.parametrize("seed", range(3))
def test_polyline_project_and_distance_are_unchanged(seed):
    rng = np.random.default_rng(700 + seed)
    path = random_path(rng)
    q = np.vstack([rng.uniform(-12, 12, (300, 3)), path.points,                  # the vertices:
                   0.5 * (path.points[1:] + path.points[:-1])])                  # ties at the knots
    seg = rng.integers(0, path.n_segments, len(q))
    for got, want in zip(path.project(q, seg), ref_project(path, q, seg)):
        np.testing.assert_array_equal(got, want)
    for got, want in zip(path.distance(q), ref_distance(path, q)):
        np.testing.assert_array_equal(got, want)
    for got, want in zip(path.distance(q[:0]), ref_distance(path, q[:0])):
        np.testing.assert_array_equal(got, want)
    single = Polyline(path.points[:1], path.radii[:1])
    for got, want in zip(single.distance(q[:5]), ref_distance(single, q[:5])):
        np.testing.assert_array_equal(got, want)


@pytest.mark.parametrize("m", [3, 6, 8, 16])
def test_tube_rows_are_the_callers_arrays(m, rng):
    """Changing the returned rows leaves the cached directions alone."""
    path = random_path(rng)
    p = rng.uniform(-12, 12, (20, 3))
    seg = rng.integers(0, path.n_segments, 20)
    D0, e0 = tube_rows(p, seg, path, m, shrink=0.02)
    D0, e0 = D0.copy(), e0.copy()
    D, e = tube_rows(p, seg, path, m, shrink=0.02)
    D[:] = 0.0
    e[:] = 0.0
    D1, e1 = tube_rows(p, seg, path, m, shrink=0.02)
    np.testing.assert_array_equal(D1, D0)
    np.testing.assert_array_equal(e1, e0)


def test_keepout_halfspaces_repeated_calls_with_changing_rows(rng):
    """The last gather of ellipsoid data is reused for the same rows: alternating, changing (also
    in place) and partly unused rows give what a fresh ellipsoid set gives."""
    ell = ellipsoid_field(rng, 10)
    p = rng.uniform(-25, 25, (20, 3))
    a = np.tile(np.arange(8), (20, 1))
    b = a.copy()
    b[:, 5:] = -1
    for idx in (a, b, a, a, b, b[:, :4]):
        got = keepout_halfspaces(p, ell, idx, 0.1)
        fresh = keepout_halfspaces(p, EllipsoidSet(ell.centers, ell.rotations, ell.semi_axes), idx, 0.1)
        for x, y in zip(got, fresh):
            np.testing.assert_array_equal(x, y)
    a[:, 0] = 9                                   # in place: the same array, other rows
    got = keepout_halfspaces(p, ell, a, 0.1)
    fresh = keepout_halfspaces(p, EllipsoidSet(ell.centers, ell.rotations, ell.semi_axes), a, 0.1)
    for x, y in zip(got, fresh):
        np.testing.assert_array_equal(x, y)


def _exact_distance_bisection(p, c, R, a):
    """Distance of ``p`` to the ellipsoid by bisection on the secular equation in its own frame
    (independent of the Newton iterations under test); 0 inside."""
    y = R.T @ (p - c)
    a2 = a * a
    if np.sum(y * y / a2) <= 1.0:
        return 0.0
    f = lambda lam: np.sum((a * y / (a2 + lam)) ** 2) - 1.0
    lo, hi = 0.0, 1.0
    while f(hi) > 0:
        hi *= 2.0
    for _ in range(200):
        mid = 0.5 * (lo + hi)
        if f(mid) > 0:
            lo = mid
        else:
            hi = mid
    ys = y * a2 / (a2 + 0.5 * (lo + hi))
    return float(np.linalg.norm(y - ys))


@pytest.mark.parametrize("aspect", [29.0, 100.0])
def test_keepout_rows_of_slender_ellipsoids_are_within_1e6_m_of_the_exact_distance(aspect):
    """Issue 9, item 7: a fixed 5 Newton steps left rows 1.7 mm (aspect 29) to 1.9 m (aspect 100)
    tighter than the exact distance; iterated to the tolerance they are within 1e-6 m."""
    rng = np.random.default_rng(int(aspect))
    worst = 0.0
    n = 0
    for _ in range(15):
        a = np.array([0.1 * aspect, 0.1 * rng.uniform(1.0, aspect), 0.1])
        rng.shuffle(a)
        R = quat_to_rot(quat_normalize(rng.normal(size=4)))
        c = rng.uniform(-2, 2, 3)
        ell = EllipsoidSet(c[None], R[None], a[None])
        d = rng.normal(size=(40, 3))
        d /= np.linalg.norm(d, axis=1, keepdims=True)
        p = c + (d * a * np.sqrt(rng.uniform(1.0, 4.0, 40))[:, None]) @ R.T   # near the rim, too
        exact = np.array([_exact_distance_bisection(q, c, R, a) for q in p])
        G, h, _, _ = keepout_halfspaces(p, ell, np.zeros((40, 1), dtype=int), 0.0)
        row = np.einsum("nki,ni->nk", G, p)[:, 0] - h[:, 0]
        far = exact >= 1e-3
        err = exact[far] - row[far]
        assert err.min() >= -1e-9                   # never looser than the exact distance
        worst = max(worst, float(err.max()))
        n += int(far.sum())
    assert n > 300
    assert worst <= 1e-6, f"rows up to {worst:.3g} m tighter than the exact distance at aspect {aspect}"


def test_selection_when_the_union_overflows_but_no_stage_does():
    """Three spheres along a 12 m horizon, two rows: the union (3) does not fit, no stage has more
    than two within reach, so every stage keeps all of its own and nothing saturates."""
    c = np.array([[0.0, 1.0, 0.0], [6.0, 1.0, 0.0], [12.0, 1.0, 0.0]])
    ell = EllipsoidSet(c, np.repeat(np.eye(3)[None], 3, 0), np.full((3, 3), 0.5))
    p = np.c_[np.linspace(0.0, 12.0, 25), np.zeros(25), np.zeros(25)]
    idx, saturated = select_keepouts(p, ell, 2, 4.0)
    assert not saturated
    d = true_distances(p, ell)
    for k in range(len(p)):
        within = set(np.nonzero(d[k] <= 4.0)[0].tolist())
        assert within <= set(idx[k][idx[k] >= 0].tolist()), (k, within, idx[k])


# ---------------------------------------------------------------------------------------------
# the linger reference bent round the keep-outs (push_out_of_keepouts)
# ---------------------------------------------------------------------------------------------
def _shell_points(rng, ell: EllipsoidSet, clearance, n=400):
    """Points where the push could go wrong: the centre, inside, on the boundary, just inside
    and just outside the clearance shell, and random ones in the padded bounding box."""
    c, R, a = ell.centers[0], ell.rotations[0], ell.semi_axes[0]
    on = points_at_levels(rng, ell, np.ones(n))
    M = len(on)
    ps, nrm, _ = nearest_boundary_points(on, np.repeat(c[None], M, 0), np.repeat(R[None], M, 0), np.repeat(a[None], M, 0))
    nrm = nrm / np.linalg.norm(nrm, axis=1, keepdims=True)
    return np.vstack([
        c[None],
        points_at_levels(rng, ell, rng.uniform(0.0, 1.0, n)),           # inside
        ps,                                                              # on the boundary
        ps + (clearance - 1e-7) * nrm,                                   # just inside the shell
        ps + (clearance + 1e-7) * nrm,                                   # just outside it
        ps + rng.uniform(0.0, clearance, (n, 1)) * nrm,                  # in the shell
        samples_near(rng, ell, n=2000, pad=2.0 * clearance + 0.5),
    ])


@pytest.mark.parametrize("seed", [0, 1, 2, 3])
def test_push_out_skip_bound_is_a_lower_bound_on_the_distance(seed):
    """Points are skipped on ``a_min (sqrt(L) - 1) >= clearance``: it must never exceed the true
    distance (else a point nearer than the clearance would be left where it is), slender and
    rotated ellipsoids included."""
    rng = np.random.default_rng(300 + seed)
    ell = random_ellipsoid(rng, 0.05, 4.0)
    p = points_at_levels(rng, ell, np.r_[1.0 + 1e-9, rng.uniform(1.0, 1.2, 500), rng.uniform(1.2, 400.0, 500)])
    lower = ell.semi_axes[0].min() * (np.sqrt(level(ell, p)) - 1.0)
    assert np.all(lower <= distance_to(ell, p) + 1e-12)


@pytest.mark.parametrize("seed", [0, 1, 2, 3])
@pytest.mark.parametrize("clearance", [0.05, 0.2, 1.0])
def test_push_out_leaves_every_point_at_least_the_clearance_away(seed, clearance):
    """Every point ends at least ``clearance`` from the ellipsoid; one that moved is exactly that
    far (on the normal of a boundary point: for a convex set that point is then its nearest),
    and one that was already that far is returned bit for bit."""
    rng = np.random.default_rng(400 + seed)
    ell = random_ellipsoid(rng, 0.1, 3.0)
    p = _shell_points(rng, ell, clearance)
    d0 = distance_to(ell, p)
    p_in = p.copy()
    out = push_out_of_keepouts(p, ell, clearance)
    assert out.shape == p.shape and np.all(np.isfinite(out))
    d1 = distance_to(ell, out)
    assert np.all(d1 >= clearance - 1e-9), d1.min()
    moved = np.any(out != p, axis=1)
    np.testing.assert_allclose(d1[moved], clearance, atol=1e-9)
    keep = d0 >= clearance + 1e-9
    assert np.array_equal(out[keep], p[keep])
    assert moved[d0 < clearance - 1e-9].all()
    assert np.array_equal(p, p_in)                                # the input is not modified


def test_push_out_against_several_separated_ellipsoids(rng):
    """Three ellipsoids whose clearance shells do not touch: each point ends clear of all of
    them (the largest move wins where a point is in reach of several bounding tests)."""
    clearance = 0.3
    parts = []
    for c in ([0.0, 0.0, 0.0], [3.5, 0.0, 0.0], [0.0, 3.5, 1.0]):
        e = random_ellipsoid(rng, 0.3, 1.0)
        parts.append((np.array(c, dtype=float), e.rotations[0], e.semi_axes[0]))
    ell = EllipsoidSet(np.array([c for c, _, _ in parts]), np.array([R for _, R, _ in parts]),
                       np.array([a for _, _, a in parts]))
    pts = np.vstack([_shell_points(rng, EllipsoidSet(c[None], R[None], a[None]), clearance, n=100)
                     for c, R, a in parts])
    out = push_out_of_keepouts(pts, ell, clearance)
    for j, (c, R, a) in enumerate(parts):
        one = EllipsoidSet(c[None], R[None], a[None])
        assert np.all(distance_to(one, out) >= clearance - 1e-9), j


def test_push_out_degenerate_inputs():
    empty = EllipsoidSet.from_ellipsoids([])
    p = np.array([[0.0, 0.0, 0.0], [1.0, 2.0, 3.0]])
    assert np.array_equal(push_out_of_keepouts(p, empty, 0.1), p)
    ell = EllipsoidSet(np.zeros((1, 3)), np.eye(3)[None], np.ones((1, 3)))
    assert push_out_of_keepouts(np.zeros((0, 3)), ell, 0.1).shape == (0, 3)
    far = np.array([[10.0, 0.0, 0.0]])
    out = push_out_of_keepouts(far, ell, 0.1)
    assert np.array_equal(out, far) and out is not far
