"""The code-built mesh station and the reader of station files with mesh bodies."""

import numpy as np
import pytest
import trimesh

from qpmpc.errors import InvalidModelError
from sim.autonomy.keepouts import balls_inside
from sim.autonomy.mesh_station import (
    _t_truss,
    build_station_meshes,
    load_station_with_meshes,
    star_prism,
)
from sim.autonomy.meshbody import MeshBody, MeshShape, load_mesh_file
from sim.files import InputError


def test_the_station_meshes_are_closed_solids_that_do_not_touch():
    meshes = build_station_meshes()
    assert {"NODE", "HAB_A", "LAB_B", "TRUSS"} <= set(meshes)
    placed = {}
    for name, (m, c, q) in meshes.items():
        assert m.is_watertight and m.is_winding_consistent and m.volume > 0, name
        shape = MeshShape(m.vertices, m.faces)
        assert shape.watertight
        from qpmpc.rotation import quat_to_rot
        placed[name] = shape.vertices @ quat_to_rot(np.array(q)).T + np.array(c)
    # every pair of bodies is at least 0.3 m apart, measured from each body's vertices to the
    # other's surface (the nearest features here are vertices facing flat faces or a sphere)
    for a, verts in placed.items():
        for b in placed:
            if a < b:
                body_b = MeshBody(b, MeshShape(*_local(meshes[b])), np.array(meshes[b][1], float),
                                  np.array(meshes[b][2], float), _dummy())
                assert body_b.signed_distance(verts).min() > 0.29, (a, b)


def _local(entry):
    m = entry[0]
    return m.vertices, m.faces


def _dummy():
    from qpmpc.station import Ellipsoid
    return Ellipsoid(np.zeros(3), np.ones(3) * 100, np.array([0, 0, 0, 1.0]))


def test_star_prism_builds_the_t_truss_with_the_right_volume():
    m = _t_truss(stem=9.0, span=12.0, width=0.8)
    assert m.is_watertight
    assert m.volume == pytest.approx(0.8 * 0.8 * 9.0 + 12.0 * 0.8 * 0.8)
    sq = star_prism([[0, 0], [1, 0], [1, 1], [0, 1]], [0.5, 0.5], 2.0)
    assert sq.volume == pytest.approx(2.0)


@pytest.fixture(scope="module")
def small_station(tmp_path_factory):
    d = tmp_path_factory.mktemp("ms")
    trimesh.creation.box(extents=[1.0, 1.0, 1.0]).export(d / "cube.stl")
    (d / "station.yaml").write_text(
        "name: tiny\n"
        "bodies:\n"
        "  - {name: CUBE, shape: mesh, file: cube.stl, center: [0, 0, 0], scale: 2.0}\n"
        "  - {name: BALL, shape: sphere, radius: 0.5, center: [4, 0, 0]}\n")
    return d


def test_a_station_with_a_mesh_body_loads_with_conservative_derived_keep_outs(small_station):
    st = load_station_with_meshes(str(small_station / "station.yaml"), 0.3)
    cube = st.bodies[0]
    assert isinstance(cube, MeshBody) and cube.shape.watertight
    np.testing.assert_allclose(np.ptp(cube.shape.vertices, axis=0), 2.0)  # scale applied
    V = cube.shape.vertices
    held = np.stack([balls_inside(e, V, 0.3) for e in cube.keep_outs]).any(axis=0)
    assert held.all()
    assert st.signed_distance(np.array([[0.0, 0, 0], [2.0, 0, 0]])) == pytest.approx([-1.0, 1.0])


def test_bad_mesh_bodies_get_one_error_line_each(small_station, tmp_path):
    (tmp_path / "flat.stl").write_bytes((small_station / "cube.stl").read_bytes())
    (tmp_path / "station.yaml").write_text(
        "name: bad\n"
        "bodies:\n"
        "  - {name: A, shape: mesh, file: missing.stl, center: [0, 0, 0]}\n"
        "  - {name: B, shape: mesh, file: flat.stl, center: [0, 0, 0], colour: red}\n"
        "  - {name: C, shape: mesh, file: flat.stl, center: [9, 0, 0], scale: 1e-6}\n"
        "  - {name: D, shape: mesh, file: flat.stl, center: [20, 0, 0],\n"
        "     keep_out: [{center: [20, 0, 0], semi_axes: [0.6, 0.6, 0.6]}]}\n")
    with pytest.raises(InputError) as err:
        load_station_with_meshes(str(tmp_path / "station.yaml"), 0.3)
    lines = err.value.format().splitlines()
    assert len(lines) == 4
    assert "bodies[0].file: no such file" in lines[0]
    assert "bodies[1]" in lines[1] and "colour" in lines[1]
    assert "bodies[2].scale" in lines[2] and "diagonal" in lines[2]
    assert "bodies[3].keep_out" in lines[3] and "not inside" in lines[3]
    assert all(line.startswith("error: ") for line in lines)


def test_degenerate_and_broken_meshes_are_refused(tmp_path):
    v = np.array([[0, 0, 0], [1, 0, 0], [0, 1, 0], [0, 0, 1], [2, 0, 0]], float)
    f = np.array([[0, 2, 1], [0, 1, 3], [0, 3, 2], [1, 2, 3], [0, 1, 4]])  # the last is zero-area
    with pytest.raises(InvalidModelError, match="degenerate"):
        MeshShape(v, f)
    with pytest.raises(InvalidModelError, match="indices"):
        MeshShape(v, np.array([[0, 2, 1], [0, 1, 3], [0, 3, 2], [1, 2, 9]]))
    (tmp_path / "junk.stl").write_text("this is not a mesh")
    with pytest.raises(InvalidModelError, match="file"):
        load_mesh_file(str(tmp_path / "junk.stl"))
    with pytest.raises(InvalidModelError, match="STL"):
        load_mesh_file(str(tmp_path / "junk.txt"))
