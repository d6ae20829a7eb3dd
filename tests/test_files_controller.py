"""The mission file's optional ``controller`` section (docs/files.md): ``controller: {solver: piqp}``
chooses the QP backend per mission; strict validation with clear errors; the flight applies it."""

from __future__ import annotations

from pathlib import Path

import pytest

from qpmpc.errors import InvalidModelError
from sim.cli import main
from sim.files import InputError, load_mission

REPO = Path(__file__).resolve().parents[1]
MISSION = (REPO / "missions" / "gateway.yaml").read_text()


def mission_file(tmp_path: Path, controller: str | None) -> Path:
    text = MISSION.replace("mode: linger\n", "mode: linger\n" + (f"controller: {controller}\n" if controller else ""))
    p = tmp_path / "m.yaml"
    p.write_text(text)
    return p


def test_controller_solver_is_read_and_kept_by_with_mode(tmp_path):
    m = load_mission(mission_file(tmp_path, "{solver: piqp}"))
    assert m.solver == "piqp"
    assert m.with_mode("flyby").solver == "piqp"
    assert load_mission(mission_file(tmp_path, None)).solver is None
    assert load_mission(mission_file(tmp_path, "{}")).solver is None


@pytest.mark.parametrize("controller, field, fragment", [
    ("{solver: gurobi}", "controller.solver", "osqp"),
    ("{solver: 3}", "controller.solver", ""),
    ("{solvr: piqp}", "controller.solvr", ""),
    ("piqp", "controller", ""),
])
def test_bad_controller_sections_are_refused_naming_the_field(tmp_path, capsys, controller, field, fragment):
    p = mission_file(tmp_path, controller)
    with pytest.raises(InputError) as ei:
        load_mission(p)
    lines = ei.value.format().splitlines()
    assert any(f": {field}: " in ln and fragment in ln for ln in lines), lines
    assert main(["check", str(p)]) == 2
    assert f": {field}: " in capsys.readouterr().err


def test_mission_object_refuses_an_unknown_solver(reference_mission):
    from qpmpc.mission import Mission

    m = reference_mission
    with pytest.raises(InvalidModelError, match="controller.solver"):
        Mission(m.name, m.mode, m.points, m.station, m.vehicle, m.limits, m.targets, "gurobi")


def test_flight_and_suite_controllers_use_the_missions_solver(tmp_path):
    pytest.importorskip("piqp")
    from sim.bench_suite import make_suite_controller
    from sim.flight import FlightConfig, make_controller

    m = load_mission(mission_file(tmp_path, "{solver: piqp}"))
    assert make_controller(m, FlightConfig()).backend.name == "piqp"
    assert make_controller(m.with_mode("flyby"), FlightConfig()).backend.name == "piqp"
    # an explicit override wins over the file
    assert make_controller(m, FlightConfig(mpc_overrides={"solver": "osqp"})).backend.name == "osqp"
    assert make_suite_controller(m).backend.name == "piqp"
    assert make_controller(load_mission(mission_file(tmp_path, None)), FlightConfig()).backend.name == "osqp"
    hybrid = make_controller(load_mission(mission_file(tmp_path, "{solver: osqp+piqp}")), FlightConfig())
    assert hybrid.backend.name == "osqp+piqp" and hybrid.backend.fallback == "piqp"
