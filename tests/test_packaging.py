"""Packaging and the public API: the core dependencies, py.typed, the exports, the builders, the
embedding example and the command line's message in a core install."""

from __future__ import annotations

import dataclasses
import re
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

import qpmpc
from qpmpc import InvalidModelError, builders

REPO = Path(__file__).resolve().parents[1]


def _pyproject() -> dict:
    import tomllib

    return tomllib.loads((REPO / "pyproject.toml").read_text())


def test_core_dependencies_are_numpy_scipy_osqp():
    deps = [re.split(r"[<>=!~ \[]", d, maxsplit=1)[0].lower() for d in _pyproject()["project"]["dependencies"]]
    assert sorted(deps) == ["numpy", "osqp", "scipy"]


def test_extras_hold_the_simulator_and_the_monitor():
    extras = _pyproject()["project"]["optional-dependencies"]
    names = {k: {re.split(r"[<>=!~ \[]", d, maxsplit=1)[0].lower() for d in v} for k, v in extras.items()}
    assert "python-fcl" in names["safety"]
    assert {"mujoco", "pyyaml", "pydantic"} <= names["sim"]
    assert any(d.startswith("freeflyer-qpmpc[safety]") for d in extras["sim"])  # sim includes safety


def test_py_typed_is_shipped():
    assert (REPO / "qpmpc" / "py.typed").is_file()
    assert "py.typed" in _pyproject()["tool"]["setuptools"]["package-data"]["qpmpc"]
    assert "data/*.c" in _pyproject()["tool"]["setuptools"]["package-data"]["sim"]  # the export-c demo


def test_every_public_name_resolves():
    for name in qpmpc.__all__:
        assert getattr(qpmpc, name) is not None, name
    assert set(qpmpc.__all__) <= set(dir(qpmpc))
    from qpmpc.flyby import FlybyMPC
    from qpmpc.mpc import ControlOutput, LingerMPC, MPCSettings

    assert (qpmpc.LingerMPC, qpmpc.FlybyMPC, qpmpc.MPCSettings, qpmpc.ControlOutput) == (LingerMPC, FlybyMPC, MPCSettings, ControlOutput)
    with pytest.raises(AttributeError, match="no attribute 'NoSuchThing'"):
        qpmpc.NoSuchThing  # noqa: B018


def test_import_is_light_until_a_controller_is_used():
    code = ("import sys, qpmpc; m = qpmpc.simple_mission(); light = 'qpmpc.mpc' not in sys.modules and 'osqp' not in sys.modules; "
            "qpmpc.LingerMPC; print(light, 'qpmpc.mpc' in sys.modules)")
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True)
    assert out.stdout.split() == ["True", "True"]


def _fields(v) -> dict:
    out = {}
    for f in dataclasses.fields(v):
        if not f.compare:
            continue
        val = getattr(v, f.name)
        if isinstance(val, tuple) and val and dataclasses.is_dataclass(val[0]):
            val = [_fields(x) for x in val]
        elif dataclasses.is_dataclass(val):
            val = _fields(val)
        elif isinstance(val, np.ndarray):
            val = val.tolist()
        out[f.name] = val
    return out


def test_reference_vehicle_equals_the_builtin_default_file():
    from sim.files import load_vehicle

    file_vehicle = load_vehicle("default")
    py_vehicle = qpmpc.reference_vehicle()
    assert _fields(py_vehicle) == _fields(file_vehicle)
    np.testing.assert_array_equal(py_vehicle.allocation, file_vehicle.allocation)


def test_make_body_derives_the_keep_out_the_loader_derives():
    from sim.files import load_station

    station = load_station("gateway")
    for b in station.bodies[:3]:
        built = builders.make_body(b.name, b.shape, b.center, b.q, grow=0.3)
        np.testing.assert_allclose(built.keep_out.semi_axes, b.keep_out.semi_axes, rtol=1e-12)
        np.testing.assert_allclose(built.keep_out.center, b.keep_out.center)
        # the derived ellipsoid holds the shape grown by the vehicle radius: a point 0.3 m off the
        # surface along the local x axis is still inside it
        edge = b.center + b.rotation @ np.array([_half_extent_x(b.shape) + 0.29, 0.0, 0.0])
        assert built.keep_out.level(edge) < 1.0


def _half_extent_x(shape) -> float:
    from qpmpc.station import Box

    return float(shape.size[0] / 2) if isinstance(shape, Box) else float(shape.radius)


def test_make_mission_from_mappings_matches_the_objects():
    st = builders.simple_station()
    pts = [{"t": 0.0, "r": [2.4, 0.0, 0.0]}, {"t": 20.0, "t_l": 2.0, "r": [1.4, 2.0, 0.0], "r_in": 0.9}]
    m = builders.make_mission("m", pts, st)
    assert m.mode is qpmpc.Mode.LINGER
    assert (m.limits.v_max, m.limits.w_max) == (0.3, 0.15)  # the vehicle's
    assert m.points[1].t_l == 2.0 and m.points[1].r_in == 0.9
    np.testing.assert_array_equal(m.points[0].q, [0.0, 0.0, 0.0, 1.0])
    m2 = builders.make_mission("m", [builders.make_point([2.4, 0, 0]), builders.make_point([1.4, 2.0, 0], t=20.0, t_l=2.0, r_in=0.9)],
                               st, mode="flyby", limits={"v_max": 0.2})
    assert m2.mode is qpmpc.Mode.FLYBY and (m2.limits.v_max, m2.limits.w_max) == (0.2, 0.15)
    m3 = builders.make_mission("m", pts, st, targets=["module"])
    assert m3.targets == ("module",)
    with pytest.raises(InvalidModelError) as ei:
        builders.make_mission("m", pts, st, targets=["no-such-body"])
    assert ei.value.field.startswith("targets")
    x0 = builders.initial_state(m)
    assert x0.shape == (13,) and np.all(x0[7:] == 0) and np.all(x0[:3] == [2.4, 0.0, 0.0])


@pytest.mark.parametrize("points, limits, field, words", [
    ([{"t": 0.0, "r": [2.4, 0, 0]}, {"t": 5.0, "r": [1.4, 2, 0], "speed": 1}], None, "inspection_points[1]", "unknown keys ['speed']"),
    ([{"t": 0.0, "r": [2.4, 0, 0]}, {"t": 5.0}], None, "inspection_points[1].r", "is required"),
    ([{"t": 0.0, "r": [2.4, 0, 0]}, {"t": 5.0, "r": [1.4, 2, 0], "q": [0, 0, 1, 1]}], None, "inspection_points[1].q", "unit"),
    ([{"t": 0.0, "r": [2.4, 0, 0]}, {"t": 5.0, "r": [1.4, 2, 0]}], {"v_max": -1.0}, "limits.v_max", ""),
    ([{"t": 0.0, "r": [2.4, 0, 0]}, {"t": 5.0, "r": [1.4, 2, 0]}], {"vmax": 1.0}, "limits", "unknown keys"),
    ([{"t": 0.0, "r": [0.5, 0, 0]}, {"t": 5.0, "r": [1.4, 2, 0]}], None, "inspection_points[0].r", "keep-out"),
])
def test_make_mission_names_the_bad_field(points, limits, field, words):
    with pytest.raises(InvalidModelError) as ei:
        builders.make_mission("bad", points, builders.simple_station(), limits=limits)
    assert ei.value.field == field
    assert words in ei.value.problem


def test_make_mission_refuses_wrong_types():
    st = builders.simple_station()
    with pytest.raises(InvalidModelError, match="station: expected a Station"):
        builders.make_mission("x", [], "gateway")
    with pytest.raises(InvalidModelError, match="mode: expected one of flyby, linger"):
        builders.make_mission("x", [{"r": [2.4, 0, 0]}, {"r": [1.4, 2, 0]}], st, mode="hover")
    with pytest.raises(InvalidModelError, match="keep_out: expected an Ellipsoid"):
        builders.make_body("b", qpmpc.Sphere(1.0), keep_out=[1, 1, 1])
    with pytest.raises(InvalidModelError, match="grow"):
        builders.make_body("b", qpmpc.Sphere(1.0), grow=-0.1)


def test_simple_mission_flies_on_the_library_model():
    m = builders.simple_mission()
    ctrl = qpmpc.LingerMPC(m, 10.0, qpmpc.MPCSettings(horizon=15))
    plant = qpmpc.Dynamics(qpmpc.RigidBodyModel.from_vehicle(m.vehicle), 0.1)
    x = builders.initial_state(m)
    for k in range(30):
        out = ctrl.step(x, 0.1 * k)
        assert np.all(out.u >= 0) and np.all(out.u <= m.vehicle.f_max)
        x = plant.step(x, out.u)
    assert ctrl.qp_failures == 0
    # it is on its way to the second point: 3 s in, closer than it started
    assert np.linalg.norm(x[:3] - m.points[1].r) < np.linalg.norm(m.points[0].r - m.points[1].r)


def test_embed_example_prints_one_line_and_exits_0():
    out = subprocess.run([sys.executable, str(REPO / "examples" / "embed.py")], capture_output=True, text=True, timeout=120)
    assert out.returncode == 0, out.stderr
    lines = out.stdout.strip().splitlines()
    assert len(lines) == 1
    m = re.search(r"final position error ([0-9.]+) m .*step time median ([0-9.]+) ms", lines[0])
    assert m, lines[0]
    assert float(m.group(1)) < 0.05
    assert "qp failures 0" in lines[0]


def test_embedding_doc_snippet_runs():
    text = (REPO / "docs" / "embedding.md").read_text()
    blocks = re.findall(r"```python\n(.*?)```", text, flags=re.S)
    assert blocks, "docs/embedding.md has no python block"
    exec(compile(blocks[0], "docs/embedding.md", "exec"), {})


def test_cli_in_a_core_install_names_the_extra(monkeypatch, capsys):
    """Without the simulator's packages, `qpmpc` says which extra to install, in one line, exit 2."""
    import sim.cli

    monkeypatch.setattr(sim.cli, "SIM_MODULES", ("mujoco", "qpmpc_no_such_module"))
    assert sim.cli.main(["check", "missions/gateway.yaml"]) == 2
    err = capsys.readouterr().err
    assert err == "error: qpmpc: the command line needs the simulator: pip install 'freeflyer-qpmpc[sim]'\n"
