"""Mesh bodies through the project: the station loader, qpmpc check, FCL, the MuJoCo plant, the
keep-out metric with several ellipsoids per body, and coverage in summary.json (issue 15)."""

import json
import os

import numpy as np
import pytest

from sim.autonomy.meshbody import MeshBody
from sim.cli import main as cli
from sim.files import load_mission, load_station

HERE = os.path.dirname(os.path.abspath(__file__))
STATION = os.path.join(HERE, "..", "missions", "mesh_station", "station.yaml")
MISSION = os.path.join(HERE, "..", "missions", "mesh_station", "inspect-hab-a.yaml")


@pytest.fixture(scope="module")
def station():
    return load_station(STATION, grow=0.3)


def test_the_loader_reads_mesh_bodies_and_all_their_keep_outs(station):
    assert all(isinstance(b, MeshBody) for b in station.bodies)
    truss = next(b for b in station.bodies if b.name == "TRUSS")
    assert len(truss.keep_outs) == 2
    assert len(station.keep_outs) == sum(len(b.keep_outs) for b in station.bodies) == len(station.bodies) + 1
    m = load_mission(MISSION)
    assert m.targets == ("HAB_A",)


def test_qpmpc_check_reports_the_ellipsoids_of_each_mesh_body(capsys):
    assert cli(["check", STATION]) == 0
    out = capsys.readouterr().out
    assert "8 meshes" in out
    assert "TRUSS: mesh of 32 triangles (closed), 2 keep-out ellipsoid(s) adding" in out


def test_fcl_distance_to_a_mesh_body_matches_the_exact_triangle_distance(station):
    from safety.world import FclWorld

    world = FclWorld(station)
    hab = next(b for b in station.bodies if b.name == "HAB_A")
    rng = np.random.default_rng(0)
    p = hab.center + rng.uniform(-1, 1, (20, 3)) * [6.0, 4.0, 4.0]
    p = p[station.signed_distance(p) > 0.5]
    assert len(p) > 5
    for x in p:
        c = world.clearance(x, 0.3)
        assert c.distance == pytest.approx(float(station.signed_distance(x[None])[0]) - 0.3, abs=1e-6)


def test_the_plant_builds_mesh_geoms(station):
    import mujoco

    from qpmpc.vehicle import Vehicle  # noqa: F401 - the loader builds it
    from sim.files import load_vehicle
    from sim.plant import build_mjcf

    xml = build_mjcf(load_vehicle("default"), station, 0.01)
    model = mujoco.MjModel.from_xml_string(xml)
    assert model.nmesh == len(station.bodies)
    g = mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_GEOM, "station/HAB_A")
    assert model.geom_type[g] == mujoco.mjtGeom.mjGEOM_MESH


def test_the_keep_out_metric_sees_every_ellipsoid_of_a_body(station):
    from sim.metrics import keepout_depth

    truss = next(b for b in station.bodies if b.name == "TRUSS")
    first, second = truss.keep_outs
    x = second.center[None] + [[0.05, 0.02, 0.01]]  # deep in the stem's ellipsoid, outside the beam's
    assert first.level(x)[0] > 1.0 and second.level(x)[0] < 0.01
    m = load_mission(MISSION)
    assert keepout_depth(m, x)[0] > 0.9


def test_a_short_flight_reports_the_coverage_of_its_target(tmp_path):
    out = tmp_path / "run"
    assert cli(["run", MISSION, "--max-time", "3", "--out", str(out)]) == 0
    s = json.loads((out / "summary.json").read_text())
    assert set(s["coverage"]) == {"HAB_A"}
    assert 0.0 < s["coverage"]["HAB_A"] < 0.5  # 3 s at the first point: one view of a 100 m^2 module
    assert s["collided"] is False


def test_a_primitive_beside_meshes_gets_its_given_keep_out_checked(tmp_path, capsys):
    # a station with mesh bodies is read by sim.autonomy; a primitive's given keep-out there must
    # be checked against the grown shape exactly as sim.files checks it (issue 9 item 8)
    import shutil

    import yaml

    src = os.path.dirname(STATION)
    for f in os.listdir(src):
        shutil.copy(os.path.join(src, f), tmp_path / f)
    doc = yaml.safe_load(open(STATION))
    doc["bodies"].append({"name": "TANK", "shape": "cylinder", "center": [40.0, 0.0, 0.0], "q": [0, 0, 0, 1],
                          "radius": 2.1, "length": 4.0,
                          "keep_out": {"center": [40.0, 0.0, 0.0], "semi_axes": [1.0, 1.0, 1.0], "q": [0, 0, 0, 1]}})
    bad = tmp_path / "station.yaml"
    bad.write_text(yaml.safe_dump(doc))
    assert cli(["check", str(bad)]) == 2
    err = capsys.readouterr().err
    assert f"error: {bad}: bodies[{len(doc['bodies']) - 1}].keep_out: does not enclose body 'TANK'" in err, err
