"""Station files: the built-in Gateway, derived keep-out ellipsoids, signed distances, rejections."""

from __future__ import annotations

import re
from pathlib import Path

import numpy as np
import pytest
import yaml
from _helpers import shared_reference, write_yaml

from qpmpc import Body, Box, Capsule, Cylinder, InvalidModelError, Sphere
from qpmpc.rotation import quat_exp, quat_to_rot
from qpmpc.station import enclosing_ellipsoid, shape_signed_distance
from sim.cli import main
from sim.files import derive_keep_out, load_station

REPO = Path(__file__).resolve().parents[1]
REFERENCE = shared_reference("gateway.yaml")
LINE = re.compile(r"^error: .+: .+: .+$")
IDENTITY = np.array([0.0, 0.0, 0.0, 1.0])


def write(tmp_path: Path, doc, name="station.yaml") -> Path:
    return write_yaml(tmp_path, doc, name)


def small_station() -> dict:
    return {"name": "test-station", "bodies": [
        {"name": "hub", "shape": "sphere", "center": [0, 0, 0], "radius": 1.0},
        {"name": "tube", "shape": "cylinder", "center": [5, 0, 0], "q": [0, 0.7071067812, 0, 0.7071067812],
         "radius": 0.5, "length": 4.0},
        {"name": "pill", "shape": "capsule", "center": [0, 5, 0], "radius": 0.4, "length": 2.0},
        {"name": "panel", "shape": "box", "center": [0, -5, 0], "size": [2.0, 3.0, 0.1]},
    ]}


def assert_rejected(capsys, path, field: str, fragment: str = "") -> list[str]:
    rc = main(["check", str(path)])
    out, err = capsys.readouterr()
    lines = err.splitlines()
    assert rc == 2, (out, err)
    assert out == "" and lines and "Traceback" not in err
    for line in lines:
        assert LINE.match(line), line
    assert any(f": {field}: " in ln and fragment.lower() in ln.lower() for ln in lines), err
    return lines


# --------------------------------------------------------------------------------------------
# the built-in Gateway
# --------------------------------------------------------------------------------------------

MODULES = ["PPE", "HALO", "LUNAR_I_HAB", "ESPRIT_LUNAR_VIEW", "CREW_SCIENCE_AIRLOCK", "ORION_CSM"]


def test_builtin_gateway_bodies():
    s = load_station("gateway")
    names = [b.name for b in s.bodies]
    assert names[:6] == MODULES
    assert all(isinstance(b.shape, Cylinder) for b in s.bodies[:6])
    panels = names[6:]
    assert len(panels) == 20 and all(isinstance(b.shape, Box) for b in s.bodies[6:])
    assert sum(n.startswith("PPE_ROSA_PORT_") for n in panels) == 8
    assert sum(n.startswith("PPE_ROSA_STBD_") for n in panels) == 8
    assert sum(n.startswith("ORION_ESM_WING_") for n in panels) == 4
    for b in s.bodies:
        assert abs(np.linalg.norm(b.q) - 1.0) < 1e-9
        assert abs(np.linalg.norm(b.keep_out.q) - 1.0) < 1e-9


@pytest.mark.skipif(not REFERENCE.exists(), reason="reference data not present")
def test_builtin_gateway_matches_the_reference_file():
    ref = yaml.safe_load(REFERENCE.read_text())
    s = {b.name: b for b in load_station("gateway").bodies}
    for m in ref["modules"]:
        c = m["cylinder"]
        if not m["enabled"]:
            assert m["name"] not in s
            continue
        b = s[m["name"]]
        assert np.allclose(b.center, c["center"]) and b.shape.radius == c["radius"] and b.shape.length == c["length"]
        # contract: cylinder axis = local z; reference: local x, quaternion [w, x, y, z]
        assert np.allclose(quat_to_rot(b.q) @ [0, 0, 1], c["axis"], atol=1e-9)
        w, x, y, z = c["quaternion_wxyz"]
        assert np.allclose(quat_to_rot(np.array([x, y, z, w])) @ [1, 0, 0], c["axis"], atol=1e-5)
    n_panels = 0
    for arr in ref["solar_arrays"]:
        for p in arr["panels"]:
            n_panels += 1
            b = s[p["name"]]
            w, x, y, z = p["box"]["quaternion_wxyz"]
            assert np.allclose(b.q, [x, y, z, w], atol=1e-6)          # reordered wxyz -> xyzw
            assert np.allclose(b.center, p["box"]["center"]) and np.allclose(b.shape.size, p["box"]["size"])
            # the derived ellipsoid encloses the panel grown by 0.3 m; a point on the grown face is inside
            top = b.center + quat_to_rot(b.q) @ [0, 0, 0.5 * b.shape.size[2] + 0.3]
            assert b.keep_out.level(top) <= 1.0
    assert n_panels == 20


def test_cylinder_axis_points_of_builtin_modules_are_on_the_surface():
    s = {b.name: b for b in load_station("gateway").bodies}
    halo = s["HALO"]  # 7 m long along station x, radius 1.5
    assert halo.signed_distance(np.array([3.5, 0, 0])) == pytest.approx(0.0, abs=1e-9)
    assert halo.signed_distance(np.array([0, 1.5, 0])) == pytest.approx(0.0, abs=1e-9)
    assert halo.signed_distance(np.array([0, 0, 3.0])) == pytest.approx(1.5, abs=1e-9)
    esprit = s["ESPRIT_LUNAR_VIEW"]  # axis along station z
    assert esprit.signed_distance(np.array([0.5, 0, 5.2 + 3.2 + 1.0])) == pytest.approx(1.0, abs=1e-9)
    airlock = s["CREW_SCIENCE_AIRLOCK"]  # axis along station y, 5 m long
    assert airlock.signed_distance(np.array([7.25, 5.2 + 2.5 + 0.5, 0])) == pytest.approx(0.5, abs=1e-9)


# --------------------------------------------------------------------------------------------
# keep-out derivation
# --------------------------------------------------------------------------------------------

def _unit(v):
    return v / np.linalg.norm(v, axis=-1, keepdims=True)


def surface_samples(shape, rng, n=4000):
    """Points on the shape's surface with an outward unit normal there (at edges and corners,
    normals spread over the normal cone)."""
    if isinstance(shape, Sphere):
        u = _unit(rng.normal(size=(n, 3)))
        return shape.radius * u, u
    if isinstance(shape, Box):
        h = 0.5 * shape.size
        # a random point of the box pushed to its surface along a random direction with, at edges and
        # corners, the normal cone sampled: the closest surface point of an outside point and its normal
        out = rng.uniform(-1, 1, size=(n, 3)) * (h + 1.0)
        k = rng.integers(0, 3, n)
        out[np.arange(n), k] = np.sign(out[np.arange(n), k] + 1e-12) * (h[k] + rng.uniform(0.0, 1.0, n))
        s = np.clip(out, -h, h)
        return s, _unit(out - s)
    hl = 0.5 * shape.length
    if isinstance(shape, Capsule):
        z = rng.uniform(-hl, hl, n)
        u = _unit(rng.normal(size=(n, 3)))
        ends = rng.random(n) < 0.5
        core = np.stack([np.zeros(n), np.zeros(n), np.where(ends, np.sign(u[:, 2]) * hl, z)], -1)
        u = np.where(ends[:, None], u, _unit(u * [1, 1, 0]))
        return core + shape.radius * u, u
    # cylinder: side, caps, and rims with normals over the quarter circle between radial and axial
    phi = rng.uniform(0, 2 * np.pi, n)
    radial = np.stack([np.cos(phi), np.sin(phi), np.zeros(n)], -1)
    which = rng.integers(0, 3, n)
    sign = np.where(rng.random(n) < 0.5, -1.0, 1.0)
    rho = shape.radius * np.sqrt(rng.random(n))
    z = rng.uniform(-hl, hl, n)
    pts = np.where((which == 0)[:, None], shape.radius * radial + np.outer(z, [0, 0, 1]),
                   np.where((which == 1)[:, None], rho[:, None] * radial + np.outer(sign * hl, [0, 0, 1]),
                            shape.radius * radial + np.outer(sign * hl, [0, 0, 1])))
    a = rng.uniform(0, 0.5 * np.pi, n)
    rim_normal = np.cos(a)[:, None] * radial + np.outer(sign * np.sin(a), [0, 0, 1])
    normals = np.where((which == 0)[:, None], radial,
                       np.where((which == 1)[:, None], np.outer(sign, [0, 0, 1]), rim_normal))
    return pts, normals


SHAPES = [Sphere(1.3), Cylinder(1.5, 7.0), Cylinder(2.5, 0.4), Capsule(0.4, 3.0), Capsule(2.0, 0.2),
          Box([3.5, 5.5, 0.1]), Box([2.0, 7.0, 0.05]), Box([1.0, 1.0, 1.0])]


@pytest.mark.parametrize("shape", SHAPES, ids=lambda s: f"{type(s).__name__}")
@pytest.mark.parametrize("grow", [0.0, 0.3, 1.0])
def test_derived_keep_out_encloses_the_grown_shape(shape, grow):
    rng = np.random.default_rng(7)
    center = np.array([1.0, -2.0, 3.0])
    q = quat_exp(np.array([0.3, -1.1, 0.7]))
    e = enclosing_ellipsoid(shape, center, q, grow)
    R = quat_to_rot(q)
    s, n = surface_samples(shape, rng)
    assert np.allclose(shape_signed_distance(shape, s), 0.0, atol=1e-9)   # really on the surface
    grown = s + grow * n
    assert np.max(e.level(center + grown @ R.T)) <= 1.0
    # random points inside the grown shape
    ext = np.max(np.abs(s), axis=0) + grow
    cand = rng.uniform(-1, 1, size=(20000, 3)) * ext
    inside = cand[shape_signed_distance(shape, cand) <= grow]
    assert len(inside) > 1000
    assert np.max(e.level(center + inside @ R.T)) <= 1.0


@pytest.mark.parametrize("shape", [Cylinder(0.01, 30.0), Cylinder(20.0, 0.02), Capsule(0.002, 5.0),
                                   Box([5.0, 0.07, 0.5]), Box([0.01, 9.0, 8.0])], ids=repr)
@pytest.mark.parametrize("grow", [0.0, 0.01])
def test_derived_keep_out_encloses_slender_shapes(shape, grow):
    rng = np.random.default_rng(3)
    e = enclosing_ellipsoid(shape, np.zeros(3), IDENTITY, grow)
    s, n = surface_samples(shape, rng, 20000)
    assert np.max(e.level(s + grow * n)) <= 1.0


def test_cylinder_ellipsoid_without_growth_is_the_classical_one():
    r, L = 1.5, 7.0
    a = enclosing_ellipsoid(Cylinder(r, L), np.zeros(3), IDENTITY, 0.0).semi_axes
    assert a[0] == a[1]
    assert a[0] == pytest.approx(np.sqrt(1.5) * r, rel=1e-3)
    assert a[2] == pytest.approx(np.sqrt(3.0) * L / 2, rel=1e-3)


def test_box_ellipsoid_without_growth_has_the_classical_volume():
    half = np.array([1.0, 2.0, 3.0])
    a = enclosing_ellipsoid(Box(2 * half), np.zeros(3), IDENTITY, 0.0).semi_axes
    assert np.prod(a) == pytest.approx(np.prod(np.sqrt(3.0) * half), rel=2e-3)
    assert np.sum((half / a) ** 2) <= 1.0  # the corner is inside


def test_sphere_keep_out_is_the_grown_sphere():
    a = enclosing_ellipsoid(Sphere(2.0), np.zeros(3), IDENTITY, 0.3).semi_axes
    assert np.allclose(a, 2.3, rtol=1e-8) and np.all(a >= 2.3)


def test_memoized_derivation_equals_direct_derivation():
    q = quat_exp(np.array([0.0, 0.4, 0.0]))
    for shape in (Box([3.5, 5.5, 0.1]), Cylinder(1.5, 4.5)):
        d1 = enclosing_ellipsoid(shape, [1, 2, 3], q, 0.3)
        derive_keep_out(shape, [0, 0, 0], IDENTITY, 0.3)          # fills the cache
        d2 = derive_keep_out(shape, [1, 2, 3], q, 0.3)
        assert np.allclose(d1.semi_axes, d2.semi_axes) and np.allclose(d1.center, d2.center) and np.allclose(d1.q, d2.q)


def test_grow_is_the_vehicle_radius_and_explicit_keep_out_is_kept(tmp_path):
    d = small_station()
    d["bodies"][0]["keep_out"] = {"center": [0, 0, 0], "semi_axes": [3, 3, 3]}
    p = write(tmp_path, d)
    s0 = load_station(str(p), grow=0.0)
    s1 = load_station(str(p), grow=1.0)
    assert np.allclose(s0.bodies[0].keep_out.semi_axes, 3.0) and np.allclose(s1.bodies[0].keep_out.semi_axes, 3.0)
    assert np.allclose(s1.bodies[1].keep_out.semi_axes, enclosing_ellipsoid(Cylinder(0.5, 4.0), [5, 0, 0], IDENTITY, 1.0).semi_axes)
    assert np.all(s1.bodies[1].keep_out.semi_axes > s0.bodies[1].keep_out.semi_axes)
    default = load_station(str(p))
    assert np.allclose(default.bodies[3].keep_out.semi_axes, load_station(str(p), grow=0.3).bodies[3].keep_out.semi_axes)


# --------------------------------------------------------------------------------------------
# signed distances, by hand
# --------------------------------------------------------------------------------------------

@pytest.mark.parametrize("shape, point, expected", [
    (Sphere(2.0), [3, 4, 0], 3.0),
    (Sphere(2.0), [0, 0, 1], -1.0),
    (Sphere(2.0), [0, 0, 0], -2.0),
    (Cylinder(1.0, 4.0), [3, 0, 0], 2.0),              # beside the side wall
    (Cylinder(1.0, 4.0), [0, 0, 5], 3.0),              # beyond the cap
    (Cylinder(1.0, 4.0), [4, 0, 6], 5.0),              # off the rim: |(3, 4)|
    (Cylinder(1.0, 4.0), [0, 0, 0], -1.0),             # centre: nearest is the side wall
    (Cylinder(1.0, 4.0), [0, 0.5, 1.8], -0.2),         # inside, nearest the cap
    (Capsule(1.0, 4.0), [0, 0, 4], 1.0),               # beyond the hemisphere
    (Capsule(1.0, 4.0), [2, 0, 0], 1.0),
    (Capsule(1.0, 4.0), [0, 0, 0], -1.0),
    (Capsule(1.0, 4.0), [0.6, 0, 2.8], -0.0),          # on the cap: |(0.6, 0.8)| = 1
    (Capsule(1.0, 4.0), [0.3, 0, 2.4], -0.5),
    (Box([2, 4, 6]), [3, 0, 0], 2.0),
    (Box([2, 4, 6]), [2, 3, 4], np.sqrt(3.0)),         # off a corner
    (Box([2, 4, 6]), [2, 3, 0], np.sqrt(2.0)),         # off an edge
    (Box([2, 4, 6]), [0, 0, 0], -1.0),
    (Box([2, 4, 6]), [0.5, 1.0, 2.9], -0.1),
])
def test_shape_signed_distance_by_hand(shape, point, expected):
    assert float(shape_signed_distance(shape, np.array(point, float))) == pytest.approx(expected, abs=1e-12)


def test_body_signed_distance_uses_its_pose():
    q = np.array([0.0, 0.7071067812, 0.0, 0.7071067812])  # local z -> station x
    b = Body("tube", Cylinder(1.0, 4.0), np.array([10.0, 0, 0]), q,
             enclosing_ellipsoid(Cylinder(1.0, 4.0), [10, 0, 0], q, 0.3))
    assert float(b.signed_distance(np.array([13.0, 0, 0]))) == pytest.approx(1.0, abs=1e-9)
    assert float(b.signed_distance(np.array([10.0, 3.0, 0]))) == pytest.approx(2.0, abs=1e-9)
    assert float(b.signed_distance(np.array([10.0, 0, 0]))) == pytest.approx(-1.0, abs=1e-9)
    pts = np.array([[13.0, 0, 0], [10.0, 0, -0.5], [15.0, 5.0, 0]])  # last: 3 past the cap, 4 past the wall
    assert np.allclose(b.signed_distance(pts), [1.0, -0.5, 5.0], atol=1e-9)
    s = load_station("gateway")
    assert float(s.signed_distance(np.array([0.0, -3.5, 0.0]))) == pytest.approx(2.0, abs=1e-9)  # HALO side


# --------------------------------------------------------------------------------------------
# rejections
# --------------------------------------------------------------------------------------------

def test_small_station_checks_ok(capsys, tmp_path):
    rc = main(["check", str(write(tmp_path, small_station()))])
    out, err = capsys.readouterr()
    assert rc == 0, err
    assert "4 bodies (1 sphere, 1 cylinder, 1 capsule, 1 box)" in out
    assert "radius 0.3 m of the built-in vehicle 'default'" in out


def test_missing_and_unknown_keys(capsys, tmp_path):
    d = small_station()
    del d["bodies"][0]["radius"]
    del d["bodies"][1]["center"]
    d["bodies"][2]["colour"] = "white"
    d["bodies"][3]["radius"] = 1.0          # not a box key
    d["extra"] = 1
    lines = assert_rejected(capsys, write(tmp_path, d), "bodies[0].radius", "required key is missing")
    for field, frag in [("bodies[1].center", "required"), ("bodies[2].colour", "unknown key"),
                        ("bodies[3].radius", "unknown key"), ("extra", "unknown key")]:
        assert any(f": {field}: " in ln and frag in ln for ln in lines), (field, lines)


def test_missing_bodies_and_empty_bodies(capsys, tmp_path):
    assert_rejected(capsys, write(tmp_path, {"name": "s", "bodies": []}), "bodies", "at least one body")
    assert_rejected(capsys, write(tmp_path, {"name": "s", "bodies": {"a": 1}}, "s2.yaml"), "bodies", "expected a list")


def test_unknown_shape(capsys, tmp_path):
    d = small_station()
    d["bodies"][0]["shape"] = "cone"
    assert_rejected(capsys, write(tmp_path, d), "bodies[0].shape", "expected one of sphere, cylinder, capsule, box")


@pytest.mark.parametrize("i, key, value, field, frag", [
    (0, "radius", 0, "bodies[0].radius", "> 0"),
    (1, "length", -1.0, "bodies[1].length", "> 0"),
    (2, "radius", "big", "bodies[2].radius", "expected a number"),
    (3, "size", [2.0, 0.0, 1.0], "bodies[3].size", "> 0"),
    (3, "size", [2.0, 1.0], "bodies[3].size", "expected 3 numbers"),
    (0, "center", [0, 0, float("nan")], "bodies[0].center", "finite"),
    (1, "q", [0, 0.7, 0, 0.7], "bodies[1].q", "unit norm"),
    (1, "q", [0, 0.7071, 0, 0.7071], "bodies[1].q", "unit norm"),     # 4 digits: |norm - 1| ~ 4e-5
    (2, "keep_out", {"center": [0, 5, 0], "semi_axes": [1, -1, 1]}, "bodies[2].keep_out.semi_axes", "> 0"),
    (2, "keep_out", {"center": [0, 5, 0], "semi_axes": [1, 1, 1], "q": [0, 0, 0, 2]}, "bodies[2].keep_out.q", "unit"),
    (2, "keep_out", {"semi_axes": [1, 1, 1]}, "bodies[2].keep_out.center", "required"),
    (0, "name", None, "bodies[0].name", "expected a string"),
])
def test_bad_body_values(capsys, tmp_path, i, key, value, field, frag):
    d = small_station()
    d["bodies"][i][key] = value
    assert_rejected(capsys, write(tmp_path, d), field, frag)


def test_duplicate_body_names(capsys, tmp_path):
    d = small_station()
    d["bodies"][2]["name"] = "hub"
    assert_rejected(capsys, write(tmp_path, d), "bodies", "duplicate body names ['hub']")


def test_many_body_problems_in_one_pass(capsys, tmp_path):
    d = small_station()
    d["bodies"][1]["radius"] = -1
    d["bodies"][1]["length"] = 0
    d["bodies"][1]["q"] = [1, 1, 1, 1]
    d["bodies"][3]["center"] = [0, 0]
    lines = assert_rejected(capsys, write(tmp_path, d), "bodies[1].radius", "> 0")
    fields = {ln.split(": ")[2] for ln in lines}
    assert {"bodies[1].radius", "bodies[1].length", "bodies[1].q", "bodies[3].center"} <= fields


def test_too_many_distinct_derived_shapes(capsys, tmp_path):
    bodies = [{"name": f"b{i}", "shape": "sphere", "center": [10.0 * i, 0, 0], "radius": 1.0 + 0.01 * i}
              for i in range(20)]
    assert_rejected(capsys, write(tmp_path, {"name": "s", "bodies": bodies}), "bodies", "give `keep_out` explicitly")
    for b in bodies:  # with explicit keep-outs the same station is fine
        b["keep_out"] = {"center": b["center"], "semi_axes": [2.5, 2.5, 2.5]}
    assert load_station(str(write(tmp_path, {"name": "s", "bodies": bodies}, "ok.yaml"))).bodies[19].name == "b19"


def test_underivable_keep_out_is_an_input_error(capsys, tmp_path, monkeypatch):
    import sim.files._load as load

    def fail(*a, **k):
        raise InvalidModelError("semi_axes", "every semi-axis must be > 0, got [0.0, 1.0, 1.0]")

    d = small_station()
    d["bodies"][3]["size"] = [1e-3, 1e4, 1.0]     # extreme but in range: derivable
    assert load_station(str(write(tmp_path, d))).bodies[3].keep_out.semi_axes.max() > 5e3
    monkeypatch.setattr(load, "derive_keep_out", fail)
    assert_rejected(capsys, write(tmp_path, d, "s2.yaml"), "bodies[3].keep_out", "cannot derive")


def test_sizes_out_of_range(capsys, tmp_path):
    d = small_station()
    d["bodies"][3]["size"] = [1e-300, 1e300, 1.0]
    assert_rejected(capsys, write(tmp_path, d), "bodies[3].size", "[0.001, 10000] m")
