"""Vehicle files: the built-in reference vehicle, its allocation, and every rejection."""

from __future__ import annotations

import re
from pathlib import Path

import numpy as np
import pytest
import yaml
from _helpers import shared_reference, write_yaml

from qpmpc.vehicle import positively_spanning
from sim.cli import main
from sim.files import load_vehicle

REPO = Path(__file__).resolve().parents[1]
LINE = re.compile(r"^error: .+: .+: .+$")
_REF_PATH = shared_reference("freeflyer.yaml")
REF = yaml.safe_load(_REF_PATH.read_text()) if _REF_PATH.exists() else None


def base() -> dict:
    return yaml.safe_load((REPO / "sim" / "data" / "default.yaml").read_text())


def write(tmp_path: Path, doc, name="vehicle.yaml") -> Path:
    return write_yaml(tmp_path, doc, name)


def assert_rejected(capsys, path, field: str, fragment: str = "") -> list[str]:
    rc = main(["check", str(path)])
    out, err = capsys.readouterr()
    lines = err.splitlines()
    assert rc == 2, (out, err)
    assert out == "" and lines and "Traceback" not in err
    for line in lines:
        assert LINE.match(line), line
        assert line.startswith(f"error: {path}: ")
    assert any(f": {field}: " in ln and fragment.lower() in ln.lower() for ln in lines), err
    return lines


# --------------------------------------------------------------------------------------------
# the reference vehicle
# --------------------------------------------------------------------------------------------

def test_default_vehicle_matches_reference():
    v = load_vehicle("default")
    assert v.mass == 10.0 and v.radius == 0.3 and v.isp == 40.0
    assert (v.v_max, v.w_max) == (0.3, 0.15)
    assert np.allclose(v.inertia, np.diag([0.1989, 0.1850, 0.2104]))
    assert v.n_thrusters == 12 and np.all(v.f_max == 0.5)
    if REF is not None:
        ref = REF["propulsion"]["thrusters"]
        assert [t["id"] for t in ref] == [f"T{i}" for i in range(12)]
        for t, r in zip(v.thrusters, ref):
            assert np.allclose(t.position, r["position_m"]) and np.allclose(t.direction, r["force_dir"])
        assert np.allclose(v.allocation, np.array(REF["propulsion"]["allocation_matrix_B"]), atol=1e-4)


def test_allocation_columns_are_force_and_moment():
    v = load_vehicle("default")
    assert v.allocation.shape == (6, 12)
    for i, t in enumerate(v.thrusters):
        d, p = t.direction, t.position
        assert np.allclose(v.allocation[:, i], np.concatenate([d, np.cross(p, d)]), atol=1e-15)
    assert np.linalg.matrix_rank(v.allocation) == 6
    assert positively_spanning(v.allocation)
    # and a strictly positive null vector exists: all 12 at once give no net wrench
    assert np.allclose(v.allocation @ np.ones(12), 0.0)


def test_non_unit_direction_is_a_direction_not_an_error(tmp_path):
    d = base()
    d["thrusters"][0]["direction"] = [2.0, 0.0, 0.0]
    v = load_vehicle(str(write(tmp_path, d)))
    assert np.allclose(v.thrusters[0].direction, [1, 0, 0])


# --------------------------------------------------------------------------------------------
# rejections
# --------------------------------------------------------------------------------------------

@pytest.mark.parametrize("mass, fragment", [(0, "must be > 0"), (-1.5, "must be > 0"), ("10", "expected a number"),
                                            (True, "expected a number"), (None, "expected a number")])
def test_mass(capsys, tmp_path, mass, fragment):
    d = base()
    d["mass"] = mass
    assert_rejected(capsys, write(tmp_path, d), "mass", fragment)


@pytest.mark.parametrize("value, field", [(".nan", "mass"), (".inf", "radius"), ("-.inf", "isp")])
def test_nan_and_inf_scalars(capsys, tmp_path, value, field):
    text = (REPO / "sim" / "data" / "default.yaml").read_text()
    key = {"mass": "mass: 10.0", "radius": "radius: 0.3", "isp": "isp: 40.0"}[field]
    assert key in text
    assert_rejected(capsys, write(tmp_path, text.replace(key, f"{field}: {value}")), field, "finite")


def test_nan_in_a_vector_and_inf_f_max(capsys, tmp_path):
    text = (REPO / "sim" / "data" / "default.yaml").read_text()
    text = text.replace("position: [-0.17, 0.0, 0.12]", "position: [-0.17, .nan, 0.12]", 1)
    text = text.replace("f_max: 0.5}   # T4", "f_max: .inf}   # T4")
    lines = assert_rejected(capsys, write(tmp_path, text), "thrusters[0].position", "finite")
    assert any(": thrusters[4].f_max: " in ln and "finite" in ln for ln in lines)


def test_inertia_not_symmetric(capsys, tmp_path):
    d = base()
    d["inertia"] = [[0.2, 0.01, 0], [0, 0.2, 0], [0, 0, 0.2]]
    assert_rejected(capsys, write(tmp_path, d), "inertia", "symmetric")


def test_inertia_not_positive_definite(capsys, tmp_path):
    d = base()
    d["inertia"] = [[0.2, 0, 0], [0, -0.2, 0], [0, 0, 0.2]]
    assert_rejected(capsys, write(tmp_path, d), "inertia", "positive definite")


def test_inertia_triangle_inequality(capsys, tmp_path):
    d = base()
    d["inertia"] = [[0.1, 0, 0], [0, 0.1, 0], [0, 0, 0.3]]
    assert_rejected(capsys, write(tmp_path, d), "inertia", "triangle inequality")


@pytest.mark.parametrize("inertia", [[[1, 0], [0, 1]], [1, 2, 3], [[1, 0, 0], [0, True, 0], [0, 0, 1]],
                                     [[1, 0, 0], [0, "1", 0], [0, 0, 1]]])
def test_inertia_wrong_shape_or_type(capsys, tmp_path, inertia):
    d = base()
    d["inertia"] = inertia
    assert_rejected(capsys, write(tmp_path, d), "inertia", "expected")


def test_thruster_zero_direction(capsys, tmp_path):
    d = base()
    d["thrusters"][3]["direction"] = [0, 0, 0]
    assert_rejected(capsys, write(tmp_path, d), "thrusters[3].direction", "non-zero")


@pytest.mark.parametrize("f_max", [0, -0.5])
def test_thruster_f_max_not_positive(capsys, tmp_path, f_max):
    d = base()
    d["thrusters"][5]["f_max"] = f_max
    assert_rejected(capsys, write(tmp_path, d), "thrusters[5].f_max", "must be > 0")


def test_thruster_position_bool_and_string(capsys, tmp_path):
    d = base()
    d["thrusters"][1]["position"] = [True, 0, 0]
    d["thrusters"][2]["position"] = ["0.1", 0, 0]
    lines = assert_rejected(capsys, write(tmp_path, d), "thrusters[1].position", "expected a list of 3 numbers")
    assert any(": thrusters[2].position: " in ln for ln in lines)


def test_thruster_set_not_rank_6(capsys, tmp_path):
    d = base()
    d["thrusters"] = d["thrusters"][:8]  # no z thrusters: no Fz, no torque about x
    assert_rejected(capsys, write(tmp_path, d), "thrusters", "rank 4 < 6")


def test_thruster_set_rank_6_but_not_positively_spanning(capsys, tmp_path):
    d = base()
    del d["thrusters"][2:4]  # both -x thrusters gone: -Fx cannot be made, yet the rank stays 6
    v_cols = np.array([np.concatenate([t["direction"], np.cross(t["position"], t["direction"])]) for t in d["thrusters"]]).T
    assert np.linalg.matrix_rank(v_cols) == 6 and not positively_spanning(v_cols)
    assert_rejected(capsys, write(tmp_path, d), "thrusters", "positively span")


def test_no_thrusters(capsys, tmp_path):
    d = base()
    d["thrusters"] = []
    assert_rejected(capsys, write(tmp_path, d), "thrusters", "at least one")


def test_thrusters_not_a_list_and_entry_not_a_mapping(capsys, tmp_path):
    d = base()
    d["thrusters"] = {"a": 1}
    assert_rejected(capsys, write(tmp_path, d), "thrusters", "expected a list")
    d["thrusters"] = [1.0]
    assert_rejected(capsys, write(tmp_path, d, "v2.yaml"), "thrusters[0]", "expected a mapping")


def test_missing_and_unknown_keys(capsys, tmp_path):
    d = base()
    del d["isp"]
    d["colour"] = "red"
    del d["thrusters"][7]["f_max"]
    d["thrusters"][8]["id"] = "T8"
    del d["limits"]["w_max"]
    lines = assert_rejected(capsys, write(tmp_path, d), "isp", "required key is missing")
    for field, frag in [("colour", "unknown key"), ("thrusters[7].f_max", "required key is missing"),
                        ("thrusters[8].id", "unknown key"), ("limits.w_max", "required key is missing")]:
        assert any(f": {field}: " in ln and frag in ln for ln in lines), (field, lines)


def test_limits_checked(capsys, tmp_path):
    d = base()
    d["limits"] = {"v_max": 0, "w_max": "fast"}
    lines = assert_rejected(capsys, write(tmp_path, d), "limits.v_max", "must be > 0")
    assert any(": limits.w_max: " in ln and "expected a number" in ln for ln in lines)


def test_name_must_be_a_string(capsys, tmp_path):
    d = base()
    d["name"] = 12
    assert_rejected(capsys, write(tmp_path, d), "name", "expected a string")


def test_many_problems_in_one_pass(capsys, tmp_path):
    d = base()
    d["mass"] = -1
    d["radius"] = 0
    d["thrusters"][0]["f_max"] = 0
    d["thrusters"][0]["direction"] = [0, 0, 0]
    d["thrusters"][11]["position"] = [0, 0]
    lines = assert_rejected(capsys, write(tmp_path, d), "mass", "must be > 0")
    fields = {ln.split(": ")[2] for ln in lines}
    assert {"mass", "radius", "thrusters[0].f_max", "thrusters[0].direction", "thrusters[11].position"} <= fields


def test_too_many_thrusters(capsys, tmp_path):
    d = base()
    d["thrusters"] = d["thrusters"] * 6
    assert_rejected(capsys, write(tmp_path, d), "thrusters", "at most 64")
