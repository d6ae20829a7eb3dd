"""The published JSON Schemas: generated from the pydantic models, committed, and accepting what
``qpmpc check`` accepts of a single file (built-ins, the reference mission) and rejecting the bad
examples (checked with ``jsonschema``, the way an editor would)."""

from __future__ import annotations

import copy
import json
from pathlib import Path

import jsonschema
import pytest
import yaml

from sim.files import read_yaml, schema

REPO = Path(__file__).resolve().parents[1]
DATA = REPO / "sim" / "data"
FILES = {"mission": REPO / "missions" / "gateway.yaml", "station": DATA / "gateway.yaml", "vehicle": DATA / "default.yaml"}


def validator(kind: str) -> jsonschema.Draft202012Validator:
    s = json.loads((DATA / f"{kind}.schema.json").read_text())
    jsonschema.Draft202012Validator.check_schema(s)
    return jsonschema.Draft202012Validator(s)


@pytest.mark.parametrize("kind", sorted(FILES))
def test_committed_schema_is_what_the_models_generate(kind, tmp_path):
    assert (DATA / f"{kind}.schema.json").read_text() == schema.text(kind), \
        "regenerate with: python -m sim.files.schema"
    written = schema.write(tmp_path)
    assert sorted(p.name for p in written) == ["mission.schema.json", "station.schema.json", "vehicle.schema.json"]
    assert (tmp_path / f"{kind}.schema.json").read_text() == (DATA / f"{kind}.schema.json").read_text()


@pytest.mark.parametrize("kind", sorted(FILES))
def test_schema_accepts_the_builtins_and_the_reference_mission(kind):
    errors = list(validator(kind).iter_errors(read_yaml(FILES[kind])))
    assert errors == [], [e.message for e in errors]


def test_schema_accepts_every_committed_mission():
    v = validator("mission")
    for p in sorted((REPO / "missions").glob("*.yaml")):
        doc = read_yaml(p)
        if "inspection_points" in doc:
            assert list(v.iter_errors(doc)) == [], p


def _edit(doc: dict, path: tuple, value) -> dict:
    d = copy.deepcopy(doc)
    node = d
    for k in path[:-1]:
        node = node[k]
    if value is _DELETE:
        del node[path[-1]]
    else:
        node[path[-1]] = value
    return d


_DELETE = object()

BAD = [
    ("vehicle", ("colour",), "red"),                                   # unknown key
    ("vehicle", ("mass",), 1e300),                                     # out of range
    ("vehicle", ("mass",), "10"),                                      # a string
    ("vehicle", ("isp",), _DELETE),                                    # missing
    ("vehicle", ("limits", "v_max"), 0.0),                             # (0, 10]
    ("vehicle", ("thrusters", 2, "f_max"), -1.0),
    ("vehicle", ("thrusters", 2, "position"), [0.0, 0.0]),             # 3 numbers
    ("vehicle", ("thrusters",), []),                                   # at least one
    ("vehicle", ("camera", "fov_deg"), 180.0),                         # (0, 180)
    ("vehicle", ("propellant_mass",), 0.0),
    ("station", ("bodies", 0, "shape"), "cone"),                       # unknown shape
    ("station", ("bodies", 0, "size"), [1.0, 1.0, 1.0]),               # a cylinder has no size
    ("station", ("bodies", 0, "radius"), _DELETE),                     # a cylinder needs its radius
    ("station", ("bodies", 0, "q"), [0.0, 0.0, 1.0]),
    ("station", ("bodies", 0, "center"), [1e5, 0.0, 0.0]),
    ("station", ("bodies",), []),
    ("mission", ("mode",), "hover"),
    ("mission", ("name",), "../escape"),
    ("mission", ("inspection_points", 2, "t"), 1e300),
    ("mission", ("inspection_points", 2, "look_at"), "HALO"),
    ("mission", ("limits", "v_max"), 1e300),
    ("mission", ("inspection_points",), []),
]


@pytest.mark.parametrize("kind, path, value", BAD, ids=[f"{k}:{'.'.join(map(str, p))}" for k, p, _ in BAD])
def test_schema_rejects_bad_examples(kind, path, value):
    doc = _edit(read_yaml(FILES[kind]), path, value)
    assert list(validator(kind).iter_errors(doc)), (kind, path, value)


def test_editor_schema_comment_line_is_accepted(tmp_path):
    # the line docs/files.md shows: a comment to YAML, a schema reference to yaml-language-server
    text = "# yaml-language-server: $schema=../sim/data/mission.schema.json\n" + FILES["mission"].read_text()
    p = tmp_path / "m.yaml"
    p.write_text(text)
    assert read_yaml(p) == yaml.safe_load(FILES["mission"].read_text())


def test_schema_accepts_every_committed_station_mesh_bodies_included():
    v = validator("station")
    stations = [p for p in sorted((REPO / "missions").rglob("*.yaml")) if "bodies" in read_yaml(p)]
    assert any(b.get("shape") == "mesh" for p in stations for b in read_yaml(p)["bodies"])  # the mesh station
    for p in stations:
        assert list(v.iter_errors(read_yaml(p))) == [], p


def test_a_mesh_station_goes_through_the_same_models(tmp_path):
    # a mesh body with an unknown key and a bad scale: the same error lines as any body
    from sim.files import InputError, load_station

    src = REPO / "missions" / "mesh_station" / "station.yaml"
    doc = read_yaml(src)
    doc["bodies"][0]["scale"] = -1.0
    doc["bodies"][0]["colour"] = "red"
    bad = tmp_path / "station.yaml"
    bad.write_text(yaml.safe_dump(doc))
    with pytest.raises(InputError) as e:
        load_station(bad)
    lines = e.value.format().splitlines()
    assert any(l.startswith(f"error: {bad}: bodies[0].scale: ") for l in lines), lines
    assert any(l.startswith(f"error: {bad}: bodies[0].colour: ") for l in lines), lines
    assert list(validator("station").iter_errors(doc))  # the published schema says the same
