"""Mission files: the reference mission, references to other files, defaults, every rejection."""

from __future__ import annotations

import re
import shutil
from pathlib import Path

import numpy as np
import pytest
import yaml
from _helpers import shared_reference, write_yaml

from qpmpc import Mode
from sim.cli import main
from sim.files import InputError, load_mission, load_station, load_vehicle

REPO = Path(__file__).resolve().parents[1]
MISSION = REPO / "missions" / "gateway.yaml"
ROUTE = shared_reference("inspection_route.md")
LINE = re.compile(r"^error: .+: .+: .+$")


def base() -> dict:
    return yaml.safe_load(MISSION.read_text())


def write(tmp_path: Path, doc, name="mission.yaml") -> Path:
    return write_yaml(tmp_path, doc, name)


def assert_rejected(capsys, path, field: str, fragment: str = "", file: str | None = None) -> list[str]:
    rc = main(["check", str(path)])
    out, err = capsys.readouterr()
    lines = err.splitlines()
    assert rc == 2, (out, err)
    assert out == "" and lines and "Traceback" not in err
    for line in lines:
        assert LINE.match(line), line
    prefix = f"error: {file if file is not None else path}: {field}: "
    assert any(ln.startswith(prefix) and fragment.lower() in ln.lower() for ln in lines), err
    return lines


# --------------------------------------------------------------------------------------------
# the reference mission
# --------------------------------------------------------------------------------------------

def _route_waypoints():
    text = ROUTE.read_text()
    return yaml.safe_load(text.split("```yaml")[1].split("```")[0])["waypoints"]


def test_reference_mission_contents():
    m = load_mission(MISSION)
    assert m.name == "gateway-inspection" and m.mode is Mode.LINGER
    assert (m.limits.v_max, m.limits.w_max) == (0.3, 0.15)
    assert m.vehicle.name == "ref_inspector_10kg" and m.station.name == "approximate_lunar_gateway_v1"
    assert [p.t for p in m.points] == [0, 43, 75, 128, 162, 187, 212]
    assert [p.t_l for p in m.points] == [0.0] + [3.0] * 6
    assert all(p.r_in == 1.0 for p in m.points)
    assert m.route_length == pytest.approx(41.305, abs=0.005)
    for p in m.points:
        assert abs(np.linalg.norm(p.q) - 1.0) < 1e-8


@pytest.mark.skipif(not ROUTE.exists(), reason="reference data not present")
def test_reference_mission_follows_the_route():
    m = load_mission(MISSION)
    wps = _route_waypoints()
    assert len(wps) == len(m.points) == 7
    for p, w in zip(m.points, wps):
        assert p.r.tolist() == w["position_m"]                            # exact
        qw, qx, qy, qz = w["quaternion_wxyz"]
        assert np.allclose(p.q, [qx, qy, qz, qw], atol=1e-6)              # scalar-last


def test_reference_times_follow_the_stated_rule():
    # t[i+1] = t[i] + t_l[i] + L[i] / 0.25 + 5, rounded up to the second
    m = load_mission(MISSION)
    legs = np.linalg.norm(np.diff(m.positions, axis=0), axis=1)
    for i, L in enumerate(legs):
        expected = m.points[i].t + m.points[i].t_l + L / 0.25 + 5.0
        assert m.points[i + 1].t == np.ceil(expected - 1e-9)


def test_reference_points_clear_the_station():
    m = load_mission(MISSION)
    rho = m.vehicle.radius
    for p in m.points:
        assert float(m.station.signed_distance(p.r)) >= 1.9          # ~2 m standoff
        assert min(float(b.keep_out.level(p.r)) for b in m.station.bodies) > 1.0
    assert rho == 0.3


def test_reference_mission_check_output(capsys):
    rc = main(["check", str(MISSION)])
    out, err = capsys.readouterr()
    assert rc == 0 and err == ""
    assert out.startswith(f"{MISSION}: valid mission 'gateway-inspection'")
    assert "7 inspection points" in out and "route length 41.31 m" in out
    assert "1.97 m from the surface of 'ORION_CSM'" in out


def test_mode_override_and_flyby_without_times(tmp_path):
    assert load_mission(MISSION, mode="flyby").mode is Mode.FLYBY
    d = base()
    d["mode"] = "flyby"
    for p in d["inspection_points"]:
        del p["t"], p["t_l"]
    m = load_mission(write(tmp_path, d))
    assert m.mode is Mode.FLYBY and all(p.t == 0.0 and p.t_l == 0.0 for p in m.points)
    with pytest.raises(InputError) as ei:
        load_mission(write(tmp_path, d), mode="linger")
    assert [p.field for p in ei.value.problems] == [f"inspection_points[{i}].t" for i in range(7)]


def test_flyby_ignores_time_order(tmp_path):
    d = base()
    d["mode"] = "flyby"
    d["inspection_points"][3]["t"] = 0.0
    assert load_mission(write(tmp_path, d)).mode is Mode.FLYBY


def test_limits_default_from_the_vehicle(tmp_path):
    d = base()
    del d["limits"]
    v = load_vehicle("default")
    m = load_mission(write(tmp_path, d))
    assert (m.limits.v_max, m.limits.w_max) == (v.v_max, v.w_max)
    d["limits"] = {"v_max": 0.1}
    m = load_mission(write(tmp_path, d))
    assert (m.limits.v_max, m.limits.w_max) == (0.1, v.w_max)


def test_station_and_vehicle_paths_relative_to_the_mission(tmp_path, monkeypatch):
    (tmp_path / "craft").mkdir()
    shutil.copy(REPO / "sim" / "data" / "gateway.yaml", tmp_path / "craft" / "gw.yaml")
    v = yaml.safe_load((REPO / "sim" / "data" / "default.yaml").read_text())
    v["radius"] = 0.25
    v["name"] = "smaller"
    write(tmp_path / "craft", v, "small.yaml")
    d = base()
    d["station"] = "craft/gw.yaml"
    d["vehicle"] = "craft/../craft/small.yaml"      # '..' that stays inside the folder is fine
    p = write(tmp_path, d)
    monkeypatch.chdir(REPO)  # resolution must not depend on the working directory
    m = load_mission(p)
    assert m.vehicle.name == "smaller"
    # the keep-outs were derived with this vehicle's radius, not the default one
    ref = load_station(str(tmp_path / "craft" / "gw.yaml"), grow=0.25)
    assert np.allclose(m.station.bodies[0].keep_out.semi_axes, ref.bodies[0].keep_out.semi_axes)
    assert not np.allclose(m.station.bodies[0].keep_out.semi_axes, load_station("gateway").bodies[0].keep_out.semi_axes)


# --------------------------------------------------------------------------------------------
# rejections
# --------------------------------------------------------------------------------------------

def test_missing_referenced_files(capsys, tmp_path):
    d = base()
    d["station"] = "stations/nothere.yaml"
    d["vehicle"] = "nothere.yaml"
    lines = assert_rejected(capsys, write(tmp_path, d), "station", "no such file")
    assert any(": vehicle: " in ln and "no such file" in ln for ln in lines)
    assert any(str(tmp_path / "stations" / "nothere.yaml") in ln for ln in lines)


def test_reference_that_is_not_a_string(capsys, tmp_path):
    d = base()
    d["station"] = {"name": "inline"}
    assert_rejected(capsys, write(tmp_path, d), "station", "expected a built-in station name")


def test_problems_inside_a_referenced_file_name_that_file(capsys, tmp_path):
    v = yaml.safe_load((REPO / "sim" / "data" / "default.yaml").read_text())
    v["thrusters"][2]["f_max"] = -1
    write(tmp_path, v, "veh.yaml")
    d = base()
    d["vehicle"] = "veh.yaml"
    assert_rejected(capsys, write(tmp_path, d), "thrusters[2].f_max", "> 0", file=str(tmp_path / "veh.yaml"))


def test_missing_unknown_and_wrong_type_keys(capsys, tmp_path):
    d = base()
    del d["mode"]
    d["speed"] = 1
    del d["inspection_points"][2]["q"]
    d["inspection_points"][4]["look_at"] = "HALO"
    lines = assert_rejected(capsys, write(tmp_path, d), "mode", "required key is missing")
    for field, frag in [("speed", "unknown key"), ("inspection_points[2].q", "required key is missing"),
                        ("inspection_points[4].look_at", "unknown key")]:
        assert any(f": {field}: " in ln and frag in ln for ln in lines), (field, lines)


def test_bad_mode(capsys, tmp_path):
    d = base()
    d["mode"] = "hover"
    assert_rejected(capsys, write(tmp_path, d), "mode", "expected flyby or linger")


@pytest.mark.parametrize("name", ["../escape", "a/b", "", " ", 7, ".hidden"])
def test_bad_mission_name(capsys, tmp_path, name):
    d = base()
    d["name"] = name
    assert_rejected(capsys, write(tmp_path, d), "name", "")


def test_fewer_than_two_points(capsys, tmp_path):
    d = base()
    d["inspection_points"] = d["inspection_points"][:1]
    assert_rejected(capsys, write(tmp_path, d), "inspection_points", "at least two inspection points")


def test_inspection_points_not_a_list(capsys, tmp_path):
    d = base()
    d["inspection_points"] = {"a": 1}
    assert_rejected(capsys, write(tmp_path, d), "inspection_points", "expected a list")


def test_consecutive_duplicate_points(capsys, tmp_path):
    d = base()
    d["inspection_points"][3]["r"] = list(d["inspection_points"][2]["r"])
    assert_rejected(capsys, write(tmp_path, d), "inspection_points[3].r", "duplicates the previous point")


@pytest.mark.parametrize("t", [75.0, 70.0])
def test_times_not_strictly_increasing_in_linger(capsys, tmp_path, t):
    d = base()
    d["inspection_points"][3]["t"] = t  # the previous point arrives at 75
    assert_rejected(capsys, write(tmp_path, d), "inspection_points[3].t", "increase strictly")


def test_negative_linger_time(capsys, tmp_path):
    d = base()
    d["inspection_points"][5]["t_l"] = -1.0
    assert_rejected(capsys, write(tmp_path, d), "inspection_points[5].t_l", "must be >= 0")


@pytest.mark.parametrize("r_in", [0.3, 0.2])
def test_keep_in_radius_not_above_vehicle_radius(capsys, tmp_path, r_in):
    d = base()
    d["inspection_points"][1]["r_in"] = r_in
    assert_rejected(capsys, write(tmp_path, d), "inspection_points[1].r_in", "larger than the vehicle radius 0.3")


def test_point_inside_a_keep_out_ellipsoid(capsys, tmp_path):
    d = base()
    d["inspection_points"][2]["r"] = [0.0, 2.1, 0.0]  # 0.6 m off HALO's wall: clear of the body, not of its keep-out
    s = load_station("gateway")
    halo = s.bodies[1]
    assert float(halo.signed_distance(np.array([0.0, 2.1, 0.0]))) > 0.3
    assert float(halo.keep_out.level(np.array([0.0, 2.1, 0.0]))) < 1.0
    assert_rejected(capsys, write(tmp_path, d), "inspection_points[2].r", "inside the keep-out ellipsoid of body 'HALO'")


def test_point_closer_than_the_vehicle_radius_to_a_body():
    # a file's keep-out must enclose the grown shape (tests/test_files_hardening.py), so this check
    # of the value object is reached only through the Python API, with a keep-out taken as given
    from qpmpc import (
        Body,
        Ellipsoid,
        InspectionPoint,
        InvalidModelError,
        Limits,
        Mission,
        Sphere,
        Station,
    )
    ident = [0.0, 0.0, 0.0, 1.0]
    ball = Body("ball", Sphere(1.0), [0, 0, 0], ident, Ellipsoid([0, 0, 0], [1.01] * 3, ident))
    v = load_vehicle("default")
    pts = (InspectionPoint(0, 0, [3.0, 0, 0], ident, 1.0), InspectionPoint(10, 0, [1.2, 0, 0], ident, 1.0))
    with pytest.raises(InvalidModelError) as ei:
        Mission("m", "linger", pts, Station("tight", (ball,)), v, Limits(0.3, 0.15))
    assert ei.value.field == "inspection_points[1].r" and "closer than the vehicle radius 0.3" in ei.value.problem


@pytest.mark.parametrize("key, value, frag", [
    ("q", [0.0, 0.0, 0.7071, 0.7071], "unit norm"),           # 4 digits is not unit within 1e-6
    ("q", [0.0, 0.0, 0.0, 0.0], "unit norm"),
    ("q", [0.0, 0.0, 1.0], "expected 4 numbers"),
    ("r", [1.0, "2", 3.0], "expected a list of 3 numbers"),
    ("r", [1.0, True, 3.0], "expected a list of 3 numbers"),
    ("r", [1.0, float("nan"), 3.0], "finite"),
    ("r_in", float("inf"), "finite"),
    ("r_in", "1.0", "expected a number"),
    ("t", False, "expected a number"),
])
def test_bad_point_values(capsys, tmp_path, key, value, frag):
    d = base()
    d["inspection_points"][2][key] = value
    assert_rejected(capsys, write(tmp_path, d), f"inspection_points[2].{key}", frag)


def test_yaml_nan_and_inf_literals(capsys, tmp_path):
    text = MISSION.read_text()
    assert "r: [4.4, 0.0, -4.2]" in text and "t: 128.0" in text
    text = text.replace("r: [4.4, 0.0, -4.2]", "r: [4.4, .nan, -4.2]").replace("t: 128.0", "t: .inf")
    lines = assert_rejected(capsys, write(tmp_path, text), "inspection_points[3].r", "finite")
    assert any(": inspection_points[3].t: " in ln and "finite" in ln for ln in lines)


def test_bad_limits(capsys, tmp_path):
    d = base()
    d["limits"] = {"v_max": -0.1, "w_max": ".15", "a_max": 1}
    lines = assert_rejected(capsys, write(tmp_path, d), "limits.v_max", "> 0")
    assert any(": limits.w_max: " in ln and "expected a number" in ln for ln in lines)
    assert any(": limits.a_max: " in ln and "unknown key" in ln for ln in lines)


def test_many_point_problems_in_one_pass(capsys, tmp_path):
    d = base()
    d["inspection_points"][0]["q"] = [1, 1, 0, 0]
    d["inspection_points"][0]["r_in"] = -1
    d["inspection_points"][4]["t_l"] = -2
    d["inspection_points"][6]["r"] = [0, 0]
    lines = assert_rejected(capsys, write(tmp_path, d), "inspection_points[0].q", "unit norm")
    fields = {ln.split(": ")[2] for ln in lines}
    assert {"inspection_points[0].q", "inspection_points[0].r_in", "inspection_points[4].t_l",
            "inspection_points[6].r"} <= fields


def test_too_many_points(capsys, tmp_path):
    d = base()
    pts = [{"r": [30.0 + 0.1 * i, 0.0, 0.0], "q": [0, 0, 0, 1], "r_in": 1.0} for i in range(501)]
    d.update(mode="flyby", inspection_points=pts)
    assert_rejected(capsys, write(tmp_path, d), "inspection_points", "at most 500")
