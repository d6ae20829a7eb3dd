"""FclWorld against the exact analytic distances of qpmpc.station, penetration included."""

import math

import numpy as np
import pytest

from qpmpc.errors import ShapeError
from qpmpc.rotation import quat_normalize
from qpmpc.station import Body, Box, Capsule, Cylinder, Ellipsoid, Sphere, Station, shape_signed_distance
from safety.world import FclWorld

RHO = 0.3
SHAPES = {
    "sphere": Sphere(0.8),
    "box": Box(np.array([1.2, 2.5, 0.1])),  # thin like a solar panel
    "cylinder": Cylinder(1.0, 3.0),
    "capsule": Capsule(0.5, 2.0),
}


def _body(name, shape, center, q):
    # the keep-out ellipsoid plays no part in these tests; any valid one will do
    return Body(name, shape, np.asarray(center, float), np.asarray(q, float), Ellipsoid(np.asarray(center, float), np.ones(3), np.array([0, 0, 0, 1.0])))


def _analytic(station, p):
    """Exact sphere clearance and the nearest body's name."""
    d = [float(b.signed_distance(p)) - RHO for b in station.bodies]
    k = int(np.argmin(d))
    return d[k], station.bodies[k].name


@pytest.mark.parametrize("kind", sorted(SHAPES))
def test_clearance_matches_analytic_at_random_poses(kind):
    rng = np.random.default_rng(11)
    n_out = n_in = 0
    for trial in range(12):
        q = quat_normalize(rng.normal(size=4))
        c = rng.uniform(-3, 3, size=3)
        st = Station("one", (_body(kind, SHAPES[kind], c, q),))
        w = FclWorld(st)
        for _ in range(40):
            p = c + rng.normal(size=3) * 1.2
            d, name = w.clearance(p, RHO)
            ref, _ = _analytic(st, p)
            assert name == kind
            if ref > 0:
                n_out += 1
                assert d == pytest.approx(ref, abs=1e-6)
            else:
                n_in += 1
                assert d == pytest.approx(ref, abs=1e-4)
    assert n_out > 50 and n_in > 20  # both regimes exercised


@pytest.mark.parametrize("kind", sorted(SHAPES))
def test_penetration_depth_for_centre_inside_the_shape(kind):
    """The sphere centre strictly inside the shape: depth = distance to the surface + radius."""
    rng = np.random.default_rng(5)
    q = quat_normalize(rng.normal(size=4))
    c = np.array([0.3, -0.2, 0.5])
    b = _body(kind, SHAPES[kind], c, q)
    w = FclWorld(Station("one", (b,)))
    R = b.rotation
    s = b.shape
    half = (0.5 * s.size if kind == "box" else np.full(3, s.radius) if kind == "sphere"
            else np.array([s.radius, s.radius, 0.5 * s.length + (s.radius if kind == "capsule" else 0.0)]))
    hits = 0
    for _ in range(400):
        local = rng.uniform(-half, half)
        sd = float(shape_signed_distance(b.shape, local))
        if sd >= 0:
            continue
        hits += 1
        d, _ = w.clearance(c + R @ local, RHO)
        assert d == pytest.approx(sd - RHO, abs=1e-4)
    assert hits >= 100


def test_fcl_shape_conventions():
    """Cylinder length end to end, capsule length = straight part, box full edges, axis local z."""
    st = Station("s", (
        _body("cyl", Cylinder(1.0, 2.0), [0, 0, 0], [0, 0, 0, 1]),
        _body("cap", Capsule(1.0, 2.0), [10, 0, 0], [0, 0, 0, 1]),
        _body("box", Box(np.array([2.0, 4.0, 6.0])), [20, 0, 0], [0, 0, 0, 1]),
    ))
    w = FclWorld(st)
    assert w.clearance([0, 0, 3.0], RHO) == pytest.approx((3.0 - 1.0 - RHO, "cyl"))
    assert w.clearance([10, 0, 3.0], RHO) == pytest.approx((3.0 - 2.0 - RHO, "cap"))
    assert w.clearance([20, 0, 4.0], RHO) == pytest.approx((4.0 - 3.0 - RHO, "box"))
    assert w.clearance([20, 3.0, 0], RHO) == pytest.approx((3.0 - 2.0 - RHO, "box"))
    # axis along S x after a 90 deg turn about y: the cap is now reached along x
    q = np.array([0, math.sin(math.pi / 4), 0, math.cos(math.pi / 4)])
    w2 = FclWorld(Station("t", (_body("cyl", Cylinder(1.0, 2.0), [0, 0, 0], q),)))
    assert w2.clearance([3.0, 0, 0], RHO).distance == pytest.approx(3.0 - 1.0 - RHO)
    assert w2.clearance([0, 0, 3.0], RHO).distance == pytest.approx(3.0 - 1.0 - RHO)


def test_fresh_result_per_query():
    """FCL results are sticky; every query must give its own answer, near then far."""
    st = Station("s", (_body("ball", Sphere(1.0), [0, 0, 0], [0, 0, 0, 1]),))
    w = FclWorld(st)
    near = w.clearance([0, 0, 1.5], RHO)
    far = w.clearance([0, 0, 5.0], RHO)
    inside = w.clearance([0, 0, 0.5], RHO)
    far_again = w.clearance([7.0, 0, 0], RHO)
    assert near.distance == pytest.approx(0.2)
    assert far.distance == pytest.approx(3.7)
    assert inside.distance == pytest.approx(-0.8)
    assert far_again.distance == pytest.approx(5.7)


def test_several_bodies_nearest_and_deepest():
    rng = np.random.default_rng(3)
    bodies = []
    for i in range(15):
        kind = sorted(SHAPES)[i % 4]
        bodies.append(_body(f"{kind}{i}", SHAPES[kind], rng.uniform(-4, 4, 3), quat_normalize(rng.normal(size=4))))
    st = Station("many", tuple(bodies))
    w = FclWorld(st)
    for _ in range(300):
        p = rng.uniform(-5, 5, 3)
        d, name = w.clearance(p, RHO)
        ref, ref_name = _analytic(st, p)
        assert d == pytest.approx(ref, abs=1e-6 if ref > 0 else 1e-4)
        assert name == ref_name or d == pytest.approx(_analytic(Station("x", tuple(b for b in bodies if b.name == name)), p)[0], abs=1e-6)


def test_overlapping_bodies_report_the_deepest():
    """Inside two overlapping boxes: the broad phase must visit both, not stop at the first."""
    st = Station("pair", (
        _body("shallow", Box(np.array([4.0, 4.0, 4.0])), [0, 0, 0], [0, 0, 0, 1]),
        _body("deep", Box(np.array([20.0, 20.0, 20.0])), [0, 0, 0], [0, 0, 0, 1]),
    ))
    w = FclWorld(st)
    d, name = w.clearance([1.5, 0, 0], RHO)
    assert name == "deep"
    assert d == pytest.approx(-(8.5 + RHO))


def test_narrow_phase_cost_flat_as_the_station_grows():
    """Broad phase first: a query near one body of a big station evaluates few narrow pairs."""

    def grid(n):
        k = int(math.ceil(n ** (1 / 3)))
        bodies = []
        for i in range(n):
            c = 10.0 * np.array([i % k, (i // k) % k, i // (k * k)], float)
            bodies.append(_body(f"b{i}", Box(np.array([1.0, 1.0, 1.0])), c, [0, 0, 0, 1]))
        return Station(f"grid{n}", tuple(bodies))

    calls = {}
    for n in (8, 216):
        w = FclWorld(grid(n))
        rng = np.random.default_rng(0)
        for _ in range(50):
            w.clearance(rng.uniform(-1.5, 1.5, 3) + np.array([0, 0, 1.5]), RHO)
        calls[n] = w.narrow_calls / 50
    assert calls[216] <= 3.0 * calls[8]
    assert calls[216] < 10


def test_swept_clearance_against_dense_analytic_sampling():
    rng = np.random.default_rng(7)
    st = Station("s", (
        _body("box", SHAPES["box"], [0, 0, 0], quat_normalize(rng.normal(size=4))),
        _body("cyl", SHAPES["cylinder"], [4, 0, 0], quat_normalize(rng.normal(size=4))),
    ))
    w = FclWorld(st)
    for trial in range(20):
        pts = rng.uniform([-3, -3, -3], [7, 3, 3], size=(3, 3))
        sw = w.swept_clearance(pts, RHO)
        # dense truth along the polyline
        dense = np.vstack([a + (b - a) * np.linspace(0, 1, 2001)[:, None] for a, b in zip(pts[:-1], pts[1:])])
        truth = float(np.min(st.signed_distance(dense))) - RHO
        h = RHO / 4
        c = max(truth, 0.0)
        scallop = math.sqrt((RHO + c) ** 2 + h * h / 4) - (RHO + c)
        if truth < 0:  # inside: the clearance is 1-Lipschitz, so at most h/2 above the truth
            assert truth - 1e-6 <= sw.distance <= min(truth + h / 2, 0.0) + 1e-6
        elif truth < 1.0:  # below exact_below the dense sampling applies
            assert truth - 1e-6 <= sw.distance <= truth + scallop + 1e-6
        else:
            assert sw.distance <= truth + scallop + 1e-6  # a lower bound far from everything
        assert np.isfinite(sw.point).all()


def test_swept_clearance_skips_far_and_stays_a_lower_bound():
    st = Station("s", (_body("ball", Sphere(1.0), [0, 0, 0], [0, 0, 0, 1]),))
    w = FclWorld(st)
    pts = np.array([[-50.0, 3.0, 0.0], [50.0, 3.0, 0.0]])  # passes 3 m from the centre
    sw = w.swept_clearance(pts, RHO)
    # true minimum 1.7 m >= exact_below (1 m): a lower bound no smaller than exact_below
    assert 1.0 <= sw.distance <= 3.0 - 1.0 - RHO + 1e-9
    assert sw.samples < 100 / (RHO / 4) / 4  # far stretches were skipped
    exact = w.swept_clearance(pts, RHO, exact_below=2.0)
    assert exact.distance == pytest.approx(3.0 - 1.0 - RHO, abs=1e-3)
    hit = w.swept_clearance(np.array([[-5.0, 0.2, 0.0], [5.0, 0.2, 0.0]]), RHO)
    assert -1.1 - 1e-9 <= hit.distance <= -1.1 + RHO / 8  # inside: within h/2 of the truth
    assert hit.body == "ball"


def test_normal_points_outward():
    st = Station("s", (_body("box", Box(np.array([2.0, 2.0, 2.0])), [0, 0, 0], [0, 0, 0, 1]),))
    w = FclWorld(st)
    assert w.normal([0.2, 0.1, 1.5], RHO) == pytest.approx([0, 0, 1], abs=1e-6)
    assert w.normal([0.2, 0.1, 0.9], RHO) == pytest.approx([0, 0, 1], abs=1e-6)  # inside, nearest face +z


@pytest.mark.parametrize("bad", [[np.nan, 0, 0], [0, 0], [np.inf, 1, 1]])
def test_bad_point_raises_clear_error(bad):
    w = FclWorld(Station("s", (_body("ball", Sphere(1.0), [0, 0, 0], [0, 0, 0, 1]),)))
    with pytest.raises(ShapeError):
        w.clearance(bad, RHO)
    with pytest.raises(ShapeError):
        w.clearance([0, 0, 5.0], -1.0)


def test_a_sphere_inside_a_closed_mesh_is_an_overlap_not_clear():
    # FCL measures a mesh as a BVH of its faces: without the containment test a sphere wholly
    # inside a closed mesh body was reported clear of it. The same box as a mesh and as a
    # primitive must agree, inside and out.
    import trimesh

    from qpmpc.station import Body, Box, Ellipsoid, Station
    from sim.autonomy.meshbody import MeshBody, MeshShape
    from safety.world import FclWorld

    q = np.array([0.0, 0.0, np.sin(0.3), np.cos(0.3)])
    c = np.array([1.0, -2.0, 0.5])
    tm = trimesh.creation.box(extents=(4.0, 2.0, 3.0))
    mesh = MeshShape(np.asarray(tm.vertices), np.asarray(tm.faces, dtype=np.int64))
    assert mesh.watertight
    ko = Ellipsoid(c, [3.5, 2.5, 3.0], q)
    w_mesh = FclWorld(Station("m", (MeshBody("BOX", mesh, c, q, ko, keep_outs=(ko,)),)))
    w_prim = FclWorld(Station("p", (Body("BOX", Box([4.0, 2.0, 3.0]), c, q, ko),)))
    R = Body("BOX", Box([4.0, 2.0, 3.0]), c, q, ko).rotation
    rng = np.random.default_rng(7)
    local = np.vstack([[0.0, 0.0, 0.0], [1.5, 0.4, -1.0],            # deep inside (whole sphere inside)
                       rng.uniform(-1.9, 1.9, (20, 3)) * [1, 0.5, 0.75],  # inside
                       [2.6, 0.0, 0.0], [0.0, 1.45, 0.0], [3.0, 2.0, 2.0]])  # outside
    for x in local:
        p = c + R @ x
        dm = w_mesh.clearance(p, 0.1).distance
        dp = w_prim.clearance(p, 0.1).distance
        assert dm == pytest.approx(dp, abs=1e-6), (x, dm, dp)
    assert w_mesh.clearance(c, 0.1).distance == pytest.approx(-1.1, abs=1e-9)  # 1 m to the nearest face + radius
