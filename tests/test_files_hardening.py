"""Issue 9's findings on the file loader, each reproduced and refused: given keep-outs that do not
enclose their body, absurd numbers, FIFOs, references out of the mission's folder, YAML 1.1
readings, schedules that slip and legs through bodies; and the contract's additions (vehicle
propellant and camera, mission targets)."""

from __future__ import annotations

import os
import re
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest
import yaml
from _helpers import write_yaml

from qpmpc import (
    Body,
    Cylinder,
    Ellipsoid,
    InspectionPoint,
    InvalidModelError,
    Limits,
    Sphere,
    Thruster,
    Vehicle,
)
from qpmpc.rotation import quat_to_rot
from qpmpc.station import (
    Box,
    Capsule,
    ellipsoid_inner_distance,
    enclosing_ellipsoid,
    keep_out_shortfall,
)
from qpmpc.vehicle import Camera
from sim.cli import main
from sim.files import (
    InputError,
    load_mission,
    load_station,
    load_vehicle,
    mission_warnings,
)

REPO = Path(__file__).resolve().parents[1]
MISSION = REPO / "missions" / "gateway.yaml"
LINE = re.compile(r"^error: .+: .+: .+$")
IDENT = [0.0, 0.0, 0.0, 1.0]


def vehicle_doc() -> dict:
    return yaml.safe_load((REPO / "sim" / "data" / "default.yaml").read_text())


def mission_doc() -> dict:
    return yaml.safe_load(MISSION.read_text())


def check(capsys, path) -> tuple[int, str, list[str]]:
    rc = main(["check", str(path)])
    out, err = capsys.readouterr()
    return rc, out, err.splitlines()


def assert_rejected(capsys, path, field: str, fragment: str = "", file=None) -> list[str]:
    rc, out, lines = check(capsys, path)
    assert rc == 2, (rc, out, lines)
    assert out == "" and lines and not any("Traceback" in ln for ln in lines)
    for ln in lines:
        assert LINE.match(ln), ln
    prefix = f"error: {file if file is not None else path}: {field}: "
    assert any(ln.startswith(prefix) and fragment.lower() in ln.lower() for ln in lines), "\n".join(lines)
    return lines


# --------------------------------------------------------------------------------------------
# B. a given keep-out must enclose its shape grown by the vehicle radius
# --------------------------------------------------------------------------------------------

def _station(body: dict) -> dict:
    return {"name": "s", "bodies": [body]}


def test_keep_out_smaller_than_its_cylinder_is_refused_with_the_shortfall(capsys, tmp_path):
    body = {"name": "TANK", "shape": "cylinder", "center": [0, 0, 0], "radius": 2.1, "length": 4.0,
            "keep_out": {"center": [0, 0, 0], "semi_axes": [1, 1, 1]}}
    lines = assert_rejected(capsys, write_yaml(tmp_path, _station(body), "s.yaml"), "bodies[0].keep_out",
                            "does not enclose body 'TANK' grown by the vehicle radius 0.3 m")
    # the rim point (2.1, 0, 2) is 2.9 m from the centre: 2.9 - 1 + 0.3 = 2.2 m outside
    assert "reaches 2.2 m outside it" in lines[0]


def test_keep_out_check_is_exact_at_the_margin(tmp_path):
    # a sphere keep-out about a box: enclosing exactly when its radius is the corner distance + grow
    half = np.array([0.5, 1.0, 1.5])
    need = float(np.linalg.norm(half)) + 0.3
    body = {"name": "B", "shape": "box", "center": [1, 2, 3], "size": (2 * half).tolist(),
            "keep_out": {"center": [1, 2, 3], "semi_axes": [need + 1e-7] * 3}}
    assert load_station(str(write_yaml(tmp_path, _station(body), "ok.yaml"))).bodies[0].keep_out.semi_axes[0] > need
    body["keep_out"]["semi_axes"] = [need - 1e-6] * 3
    with pytest.raises(InputError) as ei:
        load_station(str(write_yaml(tmp_path, _station(body), "short.yaml")))
    assert "reaches 1e-06 m outside" in ei.value.problems[0].message


def test_the_missions_vehicle_radius_is_used(capsys, tmp_path):
    # encloses the sphere grown by 0.3 m (the default vehicle), not by 0.5 m
    st = _station({"name": "ball", "shape": "sphere", "center": [0, 0, 0], "radius": 1.0,
                   "keep_out": {"center": [0, 0, 0], "semi_axes": [1.4, 1.4, 1.4]}})
    write_yaml(tmp_path, st, "ball.yaml")
    assert load_station(str(tmp_path / "ball.yaml")).name == "s"
    v = vehicle_doc()
    v["radius"] = 0.5
    write_yaml(tmp_path, v, "big.yaml")
    m = {"name": "m", "station": "ball.yaml", "vehicle": "big.yaml", "mode": "flyby", "inspection_points": [
        {"r": [3, 0, 0], "q": IDENT, "r_in": 1.0}, {"r": [0, 3, 0], "q": IDENT, "r_in": 1.0}]}
    assert_rejected(capsys, write_yaml(tmp_path, m, "m.yaml"), "bodies[0].keep_out", "vehicle radius 0.5 m",
                    file=str(tmp_path / "ball.yaml"))


def test_ellipsoid_inner_distance_against_a_dense_surface():
    rng = np.random.default_rng(3)
    a = np.array([1.2, 0.7, 2.0])
    u = rng.normal(size=(400_000, 3))
    surface = a * (u / np.linalg.norm(u, axis=1, keepdims=True))
    pts = np.array([[0.0, 0.0, 0.0], [0.3, -0.2, 1.1], [1.0, 0.1, 0.2], [2.0, 1.0, -3.0], [0.0, 0.0, 2.5]])
    exact = ellipsoid_inner_distance(pts, a)
    for p, d in zip(pts, exact):
        brute = np.min(np.linalg.norm(surface - p, axis=1))
        inside = np.sum((p / a) ** 2) <= 1
        assert abs(d) <= brute + 1e-12 and abs(d) >= brute - 5e-3
        assert (d > 0) == inside


@pytest.mark.parametrize("shape", [Sphere(0.7), Cylinder(0.8, 3.0), Capsule(0.5, 2.0), Box([0.4, 2.0, 1.0])])
def test_shortfall_matches_dense_sampling_of_the_shape(shape):
    """Against brute force over the whole shape: a ball of radius ``grow`` about a point at signed
    depth ``d`` in the ellipsoid reaches ``grow - d`` beyond it, so the largest value of that over
    seeded points filling the shape never exceeds the exact shortfall (from extreme points only)
    and comes within 4 cm of it."""
    from qpmpc.station import shape_signed_distance
    rng = np.random.default_rng(7)
    q_body = np.array([0.1, -0.3, 0.2, 0.9])
    q_body /= np.linalg.norm(q_body)
    center = np.array([1.0, -2.0, 0.5])
    grow = 0.3
    ko = Ellipsoid(center + [0.2, 0.1, -0.1], [1.2, 1.0, 1.6], [0.0, 0.0, 0.2588190451, 0.9659258263])
    short, where = keep_out_shortfall(shape, center, q_body, ko, grow)
    if isinstance(shape, Box):
        half = 0.5 * shape.size
    elif isinstance(shape, Sphere):
        half = np.full(3, shape.radius)
    else:
        half = np.array([shape.radius, shape.radius, 0.5 * shape.length + (shape.radius if isinstance(shape, Capsule) else 0)])
    pts = rng.uniform(-half, half, size=(80_000, 3))
    inside = pts[shape_signed_distance(shape, pts) <= 0.0]
    world = center + inside @ quat_to_rot(q_body).T
    brute = grow - ellipsoid_inner_distance((world - ko.center) @ ko.rotation, ko.semi_axes)
    assert short >= brute.max() - 1e-9
    assert short <= brute.max() + 0.04
    assert float(shape_signed_distance(shape, (where - center) @ quat_to_rot(q_body))) <= 1e-9


@pytest.mark.parametrize("shape", [Sphere(1.0), Cylinder(1.0, 4.0), Capsule(0.5, 3.0), Box([1.0, 2.0, 3.0]),
                                   Cylinder(0.1, 30.0), Box([0.05, 5.0, 1.6])])
def test_derived_keep_outs_pass_the_exact_check(shape):
    q = [0.0, 0.0, 0.6, 0.8]
    for grow in (0.0, 0.3):
        e = enclosing_ellipsoid(shape, [1, 2, 3], q, grow)
        assert keep_out_shortfall(shape, [1, 2, 3], q, e, grow)[0] <= 1e-9


# --------------------------------------------------------------------------------------------
# D. every number in a physical range
# --------------------------------------------------------------------------------------------

@pytest.mark.parametrize("edit, field, fragment", [
    (lambda v: v.update(mass=1e300), "mass", "[0.01, 10000] kg"),
    (lambda v: v.update(mass=1e-300), "mass", "[0.01, 10000] kg"),
    (lambda v: v.update(inertia=[[1e-300, 0, 0], [0, 1e-300, 0], [0, 0, 1e-300]]), "inertia", "mass radius^2"),
    (lambda v: v.update(inertia=[[5.0, 0, 0], [0, 5.0, 0], [0, 0, 5.0]]), "inertia", "inside its 0.3 m sphere"),
    (lambda v: v.update(radius=100.0), "radius", "[0.01, 10] m"),
    (lambda v: v.update(isp=0.5), "isp", "[1, 10000] s"),
    (lambda v: v["limits"].update(v_max=1e300), "limits.v_max", "(0, 10] m/s"),
    (lambda v: v["limits"].update(w_max=11.0), "limits.w_max", "(0, 10] rad/s"),
    (lambda v: v["thrusters"][3].update(f_max=1e300), "thrusters[3].f_max", "(0, 1000] N"),
    (lambda v: v["thrusters"][3].update(position=[1e300, 0, 0]), "thrusters[3].position", "[-10000, 10000] m"),
    (lambda v: v["thrusters"][3].update(position=[0.5, 0, 0]), "thrusters[3].position", "outside the vehicle's 0.3 m"),
])
def test_vehicle_numbers_out_of_range(capsys, tmp_path, edit, field, fragment):
    v = vehicle_doc()
    edit(v)
    assert_rejected(capsys, write_yaml(tmp_path, v, "v.yaml"), field, fragment)


@pytest.mark.parametrize("edit, field, fragment", [
    (lambda m: m["inspection_points"][2].update(t=1e300), "inspection_points[2].t", "[0, 1e+06] s"),
    (lambda m: m["inspection_points"][2].update(t_l=1e7), "inspection_points[2].t_l", "[0, 1e+06] s"),
    (lambda m: m.update(limits={"v_max": 1e300}), "limits.v_max", "(0, 10] m/s"),
    (lambda m: m["inspection_points"][2].update(r=[1e5, 0, 0]), "inspection_points[2].r", "[-10000, 10000] m"),
    (lambda m: m["inspection_points"][2].update(r_in=1e300), "inspection_points[2].r_in", "[0.001, 10000] m"),
])
def test_mission_numbers_out_of_range(capsys, tmp_path, edit, field, fragment):
    m = mission_doc()
    edit(m)
    assert_rejected(capsys, write_yaml(tmp_path, m, "m.yaml"), field, fragment)


def test_python_api_refuses_absurd_values_naming_the_argument():
    v = load_vehicle("default")
    J = v.inertia
    cases = [
        (lambda: Vehicle("x", 1e300, J, 0.3, 40.0, v.thrusters, 0.3, 0.15), "mass"),
        (lambda: Vehicle("x", 10.0, J * 1e-300, 0.3, 40.0, v.thrusters, 0.3, 0.15), "inertia"),
        (lambda: Vehicle("x", 10.0, J, 0.3, 40.0, v.thrusters, 1e300, 0.15), "limits.v_max"),
        (lambda: Vehicle("x", 10.0, J, 0.3, 40.0, v.thrusters, 0.3, 0.15, propellant_mass=10.0), "propellant_mass"),
        (lambda: Thruster([0, 0, 0], [1, 0, 0], 1e300), "f_max"),
        (lambda: InspectionPoint(1e300, 0.0, [0, 0, 0], IDENT, 1.0), "t"),
        (lambda: InspectionPoint(0.0, 0.0, [0, 0, 0], IDENT, 1e-300), "r_in"),
        (lambda: Limits(1e300, 0.1), "v_max"),
        (lambda: Sphere(1e300), "radius"),
        (lambda: Ellipsoid([0, 0, 0], [1e-300, 1, 1], IDENT), "semi_axes"),
        (lambda: Body("b", Sphere(1.0), [1e300, 0, 0], IDENT, Ellipsoid([0, 0, 0], [2, 2, 2], IDENT)), "center"),
        (lambda: Camera([0, 0, 0], 60.0, (0.5, 5.0)), "boresight"),
        (lambda: Camera([1, 0, 0], 180.0, (0.5, 5.0)), "fov_deg"),
        (lambda: Camera([1, 0, 0], 60.0, (5.0, 0.5)), "range"),
    ]
    for make, field in cases:
        with pytest.raises(InvalidModelError) as ei:
            make()
        assert ei.value.field == field, (field, ei.value)


# --------------------------------------------------------------------------------------------
# D. non-regular files, references, echoes
# --------------------------------------------------------------------------------------------

def test_fifo_is_refused_without_blocking(tmp_path):
    fifo = tmp_path / "pipe.yaml"
    os.mkfifo(fifo)
    t0 = time.perf_counter()
    r = subprocess.run([sys.executable, "-m", "sim.cli", "check", str(fifo)], capture_output=True, text=True,
                       timeout=60, check=False)
    assert r.returncode == 2, r.stderr
    assert r.stderr.strip() == f"error: {fifo}: (file): is a FIFO (named pipe), not a regular file: refused"
    # and as the station a mission names
    m = mission_doc()
    m["station"] = "pipe.yaml"
    p = write_yaml(tmp_path, m, "m.yaml")
    r = subprocess.run([sys.executable, "-m", "sim.cli", "check", str(p)], capture_output=True, text=True,
                       timeout=60, check=False)
    assert r.returncode == 2 and ": station: " in r.stderr and "not a regular file" in r.stderr, r.stderr
    assert time.perf_counter() - t0 < 30


def test_device_file_is_refused(capsys):
    assert_rejected(capsys, "/dev/null", "(file)", "character device")


@pytest.mark.parametrize("ref, fragment", [
    ("../../../../etc/passwd", "leaves the mission file's folder"),
    ("/etc/passwd", "absolute paths are refused"),
    ("sub/../../outside.yaml", "leaves the mission file's folder"),
])
def test_references_must_stay_in_the_missions_folder(capsys, tmp_path, ref, fragment):
    (tmp_path / "outside.yaml").write_text("name: secret\nbodies: []\n")
    (tmp_path / "plans").mkdir()
    m = mission_doc()
    m["station"] = ref
    lines = assert_rejected(capsys, write_yaml(tmp_path / "plans", m, "m.yaml"), "station", fragment)
    text = "\n".join(lines)
    assert "root:" not in text and "secret" not in text


def test_symlink_out_of_the_folder_is_refused(capsys, tmp_path):
    (tmp_path / "plans").mkdir()
    (tmp_path / "elsewhere.yaml").write_text((REPO / "sim" / "data" / "gateway.yaml").read_text())
    os.symlink(tmp_path / "elsewhere.yaml", tmp_path / "plans" / "gw.yaml")
    m = mission_doc()
    m["station"] = "gw.yaml"
    assert_rejected(capsys, write_yaml(tmp_path / "plans", m, "m.yaml"), "station", "leaves the mission file's folder")


def test_many_unknown_keys_are_capped_and_short(capsys, tmp_path):
    v = vehicle_doc()
    for i in range(500):
        v[f"line {i} " + "x" * 200] = i
    lines = assert_rejected(capsys, write_yaml(tmp_path, v, "v.yaml"), "(file)", "more problems not shown")
    assert len(lines) <= 51
    for ln in lines:
        field = ln.split(": ")[2]
        assert len(field) <= 40


# --------------------------------------------------------------------------------------------
# D. YAML 1.1 readings
# --------------------------------------------------------------------------------------------

@pytest.mark.parametrize("old, new, field", [
    ("t: 43.0", "t: 1:30", "inspection_points[1].t"),            # sexagesimal: 90 in YAML 1.1
    ("t: 75.0", "t: 0x10", "inspection_points[2].t"),            # hex: 16
    ("r_in: 1.0}   # WP4", "r_in: 1_2.0}   # WP4", "inspection_points[3].r_in"),   # 12.0
    ("t: 128.0", "t: 0170", "inspection_points[3].t"),          # octal: 120
])
def test_yaml_11_numbers_are_refused(capsys, tmp_path, old, new, field):
    text = MISSION.read_text()
    assert old in text
    lines = assert_rejected(capsys, write_yaml(tmp_path, text.replace(old, new, 1), "m.yaml"), field, "YAML 1.1")
    assert "(line " in lines[0]


def test_quoted_yaml_11_lookalikes_are_plain_strings(tmp_path):
    s = {"name": "s", "bodies": [{"name": "1:30", "shape": "sphere", "center": [0, 0, 0], "radius": 1.0}]}
    assert load_station(str(write_yaml(tmp_path, s, "s.yaml"))).bodies[0].name == "1:30"


# --------------------------------------------------------------------------------------------
# D. warnings: a schedule that slips, a leg through a body
# --------------------------------------------------------------------------------------------

def test_reference_mission_has_no_warnings(capsys):
    assert mission_warnings(load_mission(MISSION)) == []
    rc, _, err = check(capsys, MISSION)
    assert rc == 0 and err == []


def test_linger_longer_than_the_time_to_the_next_arrival_warns(capsys, tmp_path):
    m = mission_doc()
    m["inspection_points"][2]["t_l"] = 73.0           # at 75 s for 73 s: ends at 148 s, next arrival 128 s
    p = write_yaml(tmp_path, m, "m.yaml")
    w = mission_warnings(load_mission(p))
    assert w == [("inspection_points[2].t_l: the linger of 73 s ends at t = 148 s, after the arrival time 128 s of "
                  "inspection_points[3]: the schedule is delayed by at least 20 s")]
    rc, out, err = check(capsys, p)
    assert rc == 0 and "valid mission" in out
    assert err == [f"warning: {p}: {w[0]}"]
    assert mission_warnings(load_mission(p, mode="flyby")) == []   # times are ignored in flyby


def test_leg_through_a_body_warns(capsys, tmp_path):
    m = mission_doc()
    # HALO is the cylinder of radius 1.5 m along x at the origin: a leg from -y to +y crosses it
    m["inspection_points"] = [{"t": 0.0, "r": [0.0, -4.0, 0.0], "q": IDENT, "r_in": 1.0},
                              {"t": 60.0, "r": [0.0, 4.0, 0.0], "q": IDENT, "r_in": 1.0}]
    p = write_yaml(tmp_path, m, "m.yaml")
    w = mission_warnings(load_mission(p))
    assert any(s.startswith("inspection_points[1]: the leg from inspection_points[0] passes through body 'HALO' "
                            "(1.500 m deep, 50% along the leg)") for s in w), w
    rc, _, err = check(capsys, p)
    assert rc == 0 and any("warning: " in ln and "'HALO'" in ln for ln in err)


def test_leg_grazing_a_body_within_the_vehicle_radius_warns(tmp_path):
    m = mission_doc()
    m["inspection_points"] = [{"t": 0.0, "r": [-2.0, -1.7, 3.0], "q": IDENT, "r_in": 1.0},
                              {"t": 60.0, "r": [2.0, -1.7, -3.0], "q": IDENT, "r_in": 1.0}]
    w = mission_warnings(load_mission(write_yaml(tmp_path, m, "m.yaml")))
    assert any("passes 0.200 m from body 'HALO'" in s and "closer than the vehicle radius 0.3 m" in s for s in w), w


def test_the_leg_warnings_skip_only_bodies_whose_bounding_ball_the_leg_clears(tmp_path, monkeypatch):
    # the search along each leg is skipped for a body whose bounding ball the leg clears by the
    # vehicle radius (10x faster on the Gateway); the warnings must be exactly those of the full
    # search, sampled where it matters: legs through, grazing and just clearing every body
    import sim.files._check as chk

    station = load_mission(MISSION).station
    rng = np.random.default_rng(12)

    def free(p):  # inspection points must lie outside every keep-out
        return all(float(b.keep_out.level(p)) > 1.05 for b in station.bodies)

    pts = []
    for body in station.bodies:
        while True:
            d = rng.normal(size=3)
            d /= np.linalg.norm(d)
            c = np.asarray(body.center) + rng.normal(scale=1.5, size=3)
            a, b = c - 4.0 * d, c + 4.0 * d
            if free(a) and free(b):
                break
        pts += [a, b]
    m = mission_doc()
    m["inspection_points"] = [{"t": 10.0 * i, "r": [float(v) for v in p], "q": IDENT, "r_in": 1.0}
                              for i, p in enumerate(pts)]
    mission = load_mission(write_yaml(tmp_path, m, "m.yaml"), mode="flyby")
    fast = mission_warnings(mission)
    monkeypatch.setattr(chk, "_bounding_radius", lambda shape: float("inf"))  # no skipping
    full = mission_warnings(mission)
    assert fast == full
    assert sum("passes through" in w for w in full) >= 5 and sum("closer than the vehicle radius" in w for w in full) >= 1


# --------------------------------------------------------------------------------------------
# E. propellant, camera, targets
# --------------------------------------------------------------------------------------------

def test_default_vehicle_propellant_and_camera():
    v = load_vehicle("default")
    assert v.propellant_mass == 0.5
    assert np.array_equal(v.camera.boresight, [1.0, 0.0, 0.0])
    assert v.camera.fov_deg == 60.0 and v.camera.range == (0.5, 5.0)
    heavy = v.with_mass_properties(12.0, 1.2 * v.inertia)
    assert heavy.propellant_mass == 0.5 and heavy.camera == v.camera


def test_propellant_and_camera_are_optional(tmp_path):
    v = vehicle_doc()
    del v["propellant_mass"], v["camera"]
    veh = load_vehicle(str(write_yaml(tmp_path, v, "v.yaml")))
    assert veh.propellant_mass is None and veh.camera is None


@pytest.mark.parametrize("edit, field, fragment", [
    (lambda v: v.update(propellant_mass=-1), "propellant_mass", "> 0"),
    (lambda v: v.update(propellant_mass=10.0), "propellant_mass", "less than the vehicle's mass 10 kg"),
    (lambda v: v["camera"].update(fov_deg=180), "camera.fov_deg", "(0, 180) deg"),
    (lambda v: v["camera"].update(range=[5.0, 0.5]), "camera.range", "near < far"),
    (lambda v: v["camera"].update(range=[0.0, 5.0]), "camera.range", "> 0"),
    (lambda v: v["camera"].update(boresight=[0, 0, 0]), "camera.boresight", "non-zero"),
    (lambda v: v["camera"].update(zoom=2), "camera.zoom", "unknown key"),
    (lambda v: v.update(camera="front"), "camera", "expected a mapping"),
])
def test_bad_propellant_and_camera(capsys, tmp_path, edit, field, fragment):
    v = vehicle_doc()
    edit(v)
    assert_rejected(capsys, write_yaml(tmp_path, v, "v.yaml"), field, fragment)


def test_camera_boresight_is_normalized(tmp_path):
    v = vehicle_doc()
    v["camera"]["boresight"] = [0.0, 2.0, 0.0]
    assert np.allclose(load_vehicle(str(write_yaml(tmp_path, v, "v.yaml"))).camera.boresight, [0, 1, 0])


def test_mission_targets(capsys, tmp_path):
    m = mission_doc()
    assert load_mission(MISSION).targets == ()
    m["targets"] = ["LUNAR_I_HAB", "HALO"]
    p = write_yaml(tmp_path, m, "m.yaml")
    assert load_mission(p).targets == ("LUNAR_I_HAB", "HALO")
    rc, out, _ = check(capsys, p)
    assert rc == 0 and "targets: LUNAR_I_HAB, HALO" in out
    assert load_mission(p).with_mode("flyby").targets == ("LUNAR_I_HAB", "HALO")
    m["targets"] = ["HALO", "DEATH_STAR"]
    assert_rejected(capsys, write_yaml(tmp_path, m, "m2.yaml"), "targets[1]", "'DEATH_STAR' is not a body")
    m["targets"] = "HALO"
    assert_rejected(capsys, write_yaml(tmp_path, m, "m3.yaml"), "targets", "expected a list")


def test_null_arrival_time_in_linger_mode_is_missing_not_zero(capsys, tmp_path):
    m = mission_doc()
    m["inspection_points"][3]["t"] = None
    assert_rejected(capsys, write_yaml(tmp_path, m, "m.yaml"), "inspection_points[3].t", "required in linger mode")


def test_bad_grow_names_the_argument():
    for grow in (-1.0, float("nan"), "0.3", 100.0):
        with pytest.raises(InvalidModelError) as ei:
            load_station("gateway", grow=grow)
        assert ei.value.field == "grow"
