"""Camera coverage (sim.autonomy.coverage) and the ray tests behind it, on cases with known answers."""

import math

import numpy as np
import pytest
import trimesh
from scipy.optimize import brentq

from qpmpc.errors import InvalidModelError
from qpmpc.rotation import rot_to_quat
from qpmpc.station import Body, Box, Capsule, Cylinder, Ellipsoid, Sphere, Station
from sim.autonomy.coverage import CameraSpec, coverage, read_trajectory_poses
from sim.autonomy.meshbody import MeshBody, MeshShape
from sim.autonomy.raycast import segments_blocked
from sim.autonomy.surface import sample_surface

I = np.array([0.0, 0.0, 0.0, 1.0])
# body +x (the boresight) along S -x: a camera on +x looking back at the origin
LOOK_MINUS_X = rot_to_quat(np.diag([-1.0, -1.0, 1.0]))
N = 6000
TOL = 0.02  # ~3 sigma of the sampling error at N = 6000 (sigma <= 0.5/sqrt(N) = 0.0065)


def _body(name, shape, center=(0, 0, 0), q=I):
    cls = MeshBody if isinstance(shape, MeshShape) else Body
    return cls(name, shape, np.asarray(center, float), np.asarray(q, float),
                Ellipsoid(np.asarray(center, float), np.ones(3) * 50, I))


def _wide(near=0.0, far=100.0, fov=179.0):
    return CameraSpec(np.array([1.0, 0.0, 0.0]), fov, near, far)


def test_a_sphere_seen_from_far_shows_its_visible_cap():
    st = Station("s", (_body("T", Sphere(1.0)),))
    got = coverage(st, "T", _wide(), [[10.0, 0, 0]], [LOOK_MINUS_X], n=N, seed=1)
    # points with n . c > R, a cap of area fraction (1 - R/D)/2
    assert got.fraction == pytest.approx(0.45, abs=TOL)
    assert got.inspectable_area_m2 == pytest.approx(4 * np.pi)


def test_the_range_limit_cuts_the_cap():
    st = Station("s", (_body("T", Sphere(1.0)),))
    got = coverage(st, "T", _wide(far=2.5), [[3.0, 0, 0]], [LOOK_MINUS_X], n=N, seed=2)
    cos0 = (1 + 9 - 2.5**2) / 6.0  # |p - c|^2 = R^2 + D^2 - 2 R D cos(theta) <= far^2
    assert got.fraction == pytest.approx((1 - cos0) / 2, abs=TOL)


def test_the_field_of_view_cuts_the_cap():
    D, R, alpha = 3.0, 1.0, math.radians(10.0)
    st = Station("s", (_body("T", Sphere(R)),))
    got = coverage(st, "T", _wide(fov=20.0), [[D, 0, 0]], [LOOK_MINUS_X], n=N, seed=3)
    # the near-side polar angle theta1 whose line of sight leaves the camera at alpha
    theta1 = brentq(lambda th: math.atan2(R * math.sin(th), D - R * math.cos(th)) - alpha, 0.0, math.acos(R / D))
    assert got.fraction == pytest.approx((1 - math.cos(theta1)) / 2, abs=TOL)
    assert 0.005 < got.fraction < 0.2


def test_an_occluder_hides_the_half_behind_it():
    wall = _body("WALL", Box(np.array([0.2, 100.0, 50.0])), center=(5.0, 0.0, 25.0))
    st = Station("s", (_body("T", Sphere(1.0)), wall))
    got = coverage(st, "T", _wide(), [[10.0, 0, 0]], [LOOK_MINUS_X], n=N, seed=4)
    assert got.fraction == pytest.approx(0.225, abs=TOL)


def test_faces_against_another_body_are_not_inspectable():
    # a wall 0.2 m from the sphere: normals with n_x >= 1.2 / (1 + 0.5) = 0.8 meet it within 0.5 m
    wall = _body("WALL", Box(np.array([0.2, 100.0, 100.0])), center=(1.3, 0.0, 0.0))
    st = Station("s", (_body("T", Sphere(1.0)), wall))
    got = coverage(st, "T", _wide(near=0.5), [[-10.0, 0, 0]], [I], n=N, seed=5)
    assert got.inspectable_area_m2 == pytest.approx(0.9 * 4 * np.pi, rel=0.03)
    # seen from -x: the cap (1 - 0.1)/2 of the sphere, all of it inspectable, over 0.9 of the area
    assert got.fraction == pytest.approx(0.45 / 0.9, abs=TOL)


def test_a_mesh_target_behaves_like_the_sphere_it_approximates():
    m = trimesh.creation.icosphere(subdivisions=3, radius=1.0)
    st = Station("s", (_body("T", MeshShape(m.vertices, m.faces)),))
    got = coverage(st, "T", _wide(), [[10.0, 0, 0]], [LOOK_MINUS_X], n=N, seed=6)
    # exactly: the area of the facets whose plane faces the camera (a convex mesh hides nothing else)
    facing = np.einsum("ij,ij->i", m.face_normals, np.array([10.0, 0, 0]) - m.triangles[:, 0]) > 0
    assert got.fraction == pytest.approx(m.area_faces[facing].sum() / m.area, abs=TOL)
    assert abs(got.fraction - 0.45) < 0.05


def test_several_poses_add_up_and_none_sees_nothing():
    st = Station("s", (_body("T", Sphere(1.0)),))
    both = coverage(st, "T", _wide(), [[10.0, 0, 0], [-10.0, 0, 0]], [LOOK_MINUS_X, I], n=N, seed=7)
    assert both.fraction == pytest.approx(0.9, abs=TOL)
    away = coverage(st, "T", _wide(fov=20.0), [[10.0, 0, 0]], [I], n=N, seed=7)  # looking away
    assert away.fraction == 0.0


@pytest.mark.parametrize("shape", [Sphere(1.0), Cylinder(0.8, 2.0), Capsule(0.5, 1.5), Box(np.array([1.0, 2.0, 0.6]))])
def test_analytic_ray_tests_agree_with_a_fine_tessellation(shape):
    q = rot_to_quat(trimesh.transformations.rotation_matrix(0.7, [1, 2, 3])[:3, :3])
    prim = _body("P", shape, center=(0.3, -0.2, 0.1), q=q)
    if isinstance(shape, Sphere):
        tm = trimesh.creation.icosphere(3, shape.radius)
    elif isinstance(shape, Cylinder):
        tm = trimesh.creation.cylinder(shape.radius, shape.length, sections=128)
    elif isinstance(shape, Capsule):
        tm = trimesh.creation.capsule(shape.length, shape.radius, count=[48, 48])
    else:
        tm = trimesh.creation.box(extents=shape.size)
    mesh = _body("M", MeshShape(tm.vertices, tm.faces), center=prim.center, q=q)
    rng = np.random.default_rng(8)
    p0 = rng.uniform(-3, 3, (1500, 3))
    p1 = rng.uniform(-3, 3, (1500, 3))
    a = segments_blocked(prim, p0, p1)
    b = segments_blocked(mesh, p0, p1)
    # only segments grazing the surface within the tessellation error may differ
    assert np.mean(a != b) < 0.01
    assert 0.05 < a.mean() < 0.95


def test_surface_samples_lie_on_the_surface_with_outward_normals():
    for shape in (Sphere(1.0), Cylinder(0.8, 2.0), Capsule(0.5, 1.5), Box(np.array([1.0, 2.0, 0.6]))):
        b = _body("B", shape, center=(1.0, 2.0, 3.0), q=rot_to_quat(trimesh.transformations.rotation_matrix(0.4, [0, 1, 1])[:3, :3]))
        s = sample_surface(b, 2000, seed=9)
        np.testing.assert_allclose(b.signed_distance(s.points), 0.0, atol=1e-9)
        assert np.all(b.signed_distance(s.points + 0.01 * s.normals) > 0.009)


def test_trajectory_poses_are_read_and_bad_files_refused(tmp_path):
    f = tmp_path / "trajectory.csv"
    f.write_text("t,x,y,z,qx,qy,qz,qw\n0,1,2,3,0,0,0,1\n0.1,1.5,2,3,0,0,1,0\n")
    p, q = read_trajectory_poses(str(f))
    np.testing.assert_allclose(p, [[1, 2, 3], [1.5, 2, 3]])
    np.testing.assert_allclose(q[1], [0, 0, 1, 0])
    g = tmp_path / "bad.csv"
    g.write_text("t,x,y\n0,1,2\n")
    with pytest.raises(InvalidModelError, match="columns"):
        read_trajectory_poses(str(g))
    with pytest.raises(InvalidModelError, match="fov_deg"):
        CameraSpec(np.array([1.0, 0, 0]), 200.0, 0.5, 5.0)


def test_mesh_body_signed_distance_matches_the_primitive():
    tm = trimesh.creation.box(extents=[1.0, 2.0, 0.6])
    q = rot_to_quat(trimesh.transformations.rotation_matrix(0.5, [1, 0, 1])[:3, :3])
    prim = _body("P", Box(np.array([1.0, 2.0, 0.6])), center=(1.0, 0.0, -1.0), q=q)
    mesh = _body("M", MeshShape(tm.vertices, tm.faces), center=(1.0, 0.0, -1.0), q=q)
    x = np.random.default_rng(10).uniform(-2, 3, (500, 3))
    np.testing.assert_allclose(mesh.signed_distance(x), prim.signed_distance(x), atol=1e-9)


def test_flight_coverage_reads_the_poses_by_column_name():
    from types import SimpleNamespace

    from sim.autonomy.coverage import flight_coverage

    st = Station("s", (_body("T", Sphere(1.0)),))
    vehicle = SimpleNamespace(camera=SimpleNamespace(boresight=[1.0, 0, 0], fov_deg=179.0, range=(0.0, 100.0)))
    mission = SimpleNamespace(targets=("T",), station=st, vehicle=vehicle)
    cols = ["t", "qx", "qy", "qz", "qw", "x", "y", "z"]
    rows = [[0.0, *LOOK_MINUS_X, 10.0, 0.0, 0.0], [0.1, 0.0, 0.0, 0.0, 1.0, -10.0, 0.0, 0.0]]
    got = flight_coverage(mission, cols, rows, n=N, seed=12)
    assert set(got) == {"T"}
    assert got["T"] == pytest.approx(0.9, abs=TOL)
    assert flight_coverage(SimpleNamespace(targets=()), cols, rows) == {}
