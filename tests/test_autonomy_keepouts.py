"""Keep-out ellipsoids from a mesh (sim.autonomy.keepouts): conservative on every vertex and face."""

import numpy as np
import pytest
import trimesh

from qpmpc.errors import InvalidModelError
from qpmpc.station import Ellipsoid
from sim.autonomy import keepouts as K
from sim.autonomy.meshbody import MeshShape

R_VEH = 0.3


def _fibonacci(n):
    i = np.arange(n) + 0.5
    phi = np.arccos(1 - 2 * i / n)
    th = np.pi * (1 + 5**0.5) * i
    return np.stack([np.cos(th) * np.sin(phi), np.sin(th) * np.sin(phi), np.cos(phi)], 1)


def _necked_module():
    """A module with a narrow waist (not convex): CoACD must cut it into parts."""
    prof = np.array([[0, -2], [1.0, -2], [1.0, -0.5], [0.4, -0.3], [0.4, 0.3], [1.0, 0.5], [1.0, 2], [0, 2]])
    m = trimesh.creation.revolve(prof, sections=24)
    return MeshShape(m.vertices, m.faces)


@pytest.fixture(scope="module")
def necked():
    shape = _necked_module()
    return shape, K.mesh_keep_outs(shape, R_VEH, seed=0)


def _in_union(ells, x):
    return np.any(np.stack([e.level(x) <= 1.0 for e in ells]), axis=0)


def test_every_vertex_grown_by_the_radius_is_inside_the_union(necked):
    shape, keep = necked
    sphere = _fibonacci(300)
    pts = (shape.vertices[:, None, :] + R_VEH * sphere[None]).reshape(-1, 3)
    assert _in_union(keep.ellipsoids, pts).all()
    # and the exact ball test agrees, vertex by vertex
    held = np.stack([K.balls_inside(e, shape.vertices, R_VEH) for e in keep.ellipsoids]).any(axis=0)
    assert held.all()


def test_every_face_grown_by_the_radius_is_inside_the_union(necked):
    shape, keep = necked
    rng = np.random.default_rng(3)
    T = shape.triangles
    u, v = rng.random((2, len(T), 20))
    flip = u + v > 1
    u[flip], v[flip] = 1 - u[flip], 1 - v[flip]
    on = T[:, None, 0] + u[..., None] * (T[:, None, 1] - T[:, None, 0]) + v[..., None] * (T[:, None, 2] - T[:, None, 0])
    pts = (on.reshape(-1, 1, 3) + R_VEH * _fibonacci(40)[None]).reshape(-1, 3)
    assert _in_union(keep.ellipsoids, pts).all()


def test_a_non_convex_mesh_needs_several_ellipsoids_and_they_are_tighter_than_one(necked):
    shape, keep = necked
    assert keep.parts >= 2
    assert 2 <= len(keep.ellipsoids) <= keep.parts
    one = K.grown_mvee(shape.vertices, R_VEH)
    rep = K.volume_report(shape, keep, samples=20000, seed=1)
    one_rep = K.volume_report(shape, K.KeepOuts((one,), 1, R_VEH), samples=20000, seed=1)
    assert rep.added_fraction < one_rep.added_fraction
    # the grown true shape: Steiner-like bounds from the mesh volume (10.26 m^3) and its bounding
    # cylinder grown by r (pi 1.3^2 4.6 = 24.4 m^3)
    assert 10.26 < rep.grown_m3 < 24.5
    assert 0.0 < rep.added_fraction < 1.0


def test_a_convex_box_merges_into_one_ellipsoid_close_to_the_analytic_one():
    m = trimesh.creation.box(extents=[4.0, 1.0, 0.5])
    keep = K.mesh_keep_outs(MeshShape(m.vertices, m.faces), 0.0, seed=0)
    assert len(keep.ellipsoids) == 1
    # the minimum-volume ellipsoid of a box is sqrt(3) times its half-sizes
    np.testing.assert_allclose(np.sort(keep.ellipsoids[0].semi_axes), np.sqrt(3) * np.array([0.25, 0.5, 2.0]),
                               rtol=2e-3)


def test_mvee_recovers_an_ellipsoid_from_points_on_it():
    rng = np.random.default_rng(1)
    d = rng.normal(size=(500, 3))
    d /= np.linalg.norm(d, axis=1)[:, None]
    c, A = K.mvee(d * [3.0, 2.0, 1.0] + [1.0, 2.0, 3.0], tol=1e-6)
    np.testing.assert_allclose(c, [1, 2, 3], atol=1e-4)
    np.testing.assert_allclose(np.sort(1 / np.sqrt(np.linalg.eigvalsh(A))), [1, 2, 3], rtol=1e-4)


def test_balls_inside_matches_a_brute_force_check():
    e = Ellipsoid(np.zeros(3), np.array([3.0, 1.0, 0.5]), np.array([0.0, 0.0, 0.0, 1.0]))
    rng = np.random.default_rng(2)
    p = rng.uniform(-3, 3, (400, 3)) * [1, 0.4, 0.2]
    got = K.balls_inside(e, p, 0.2)
    brute = np.array([np.all(e.level(x + 0.2 * _fibonacci(2000)) <= 1.0) for x in p])
    # the exact test may only be stricter than the sampled one (the samples can miss the worst point)
    assert not np.any(got & ~brute)
    assert np.mean(got == brute) > 0.97
    assert got.sum() > 30 and (~got).sum() > 30


def test_the_exact_fit_is_tight_for_a_sphere_of_points():
    pts = 2.0 * _fibonacci(500)
    e = K.grown_mvee(pts, 0.5)
    np.testing.assert_allclose(e.semi_axes, 2.5, rtol=2e-3)
    assert K.balls_inside(e, pts, 0.5).all()


def test_bad_arguments_are_refused():
    shape = _necked_module()
    with pytest.raises(InvalidModelError, match="radius"):
        K.mesh_keep_outs(shape, -1.0)
    with pytest.raises(InvalidModelError, match="points"):
        K.mvee(np.zeros((3, 3)))
