"""`qpmpc table`: the paper's figures appear only beside flights of the paper's reference route."""

import json
from concurrent.futures import Executor
from pathlib import Path

import numpy as np
import pytest

import sim.table as table
from sim.cli import main
from sim.files import load_mission

ROOT = Path(__file__).resolve().parent.parent
REFERENCE = ROOT / "missions" / "gateway.yaml"


def _moved_copy(tmp_path, old="r: [0.5, -4.3, 7.4]", new="r: [0.5, -4.3, 7.9]", name="other.yaml"):
    text = REFERENCE.read_text()
    assert old in text
    p = tmp_path / name
    p.write_text(text.replace(old, new))
    return p


def test_reference_route_is_recognised_by_content(tmp_path, reference_mission):
    assert table.is_reference_route(reference_mission)
    assert table.is_reference_route(reference_mission.with_mode("flyby"))  # the mode is the case's
    same = tmp_path / "renamed.yaml"
    same.write_text(REFERENCE.read_text().replace("name: gateway-inspection", "name: my-copy"))
    assert table.is_reference_route(load_mission(same))
    assert not table.is_reference_route(load_mission(_moved_copy(tmp_path)))
    assert not table.is_reference_route(load_mission(_moved_copy(tmp_path, "r_in: 1.0}   # WP2", "r_in: 0.9}   # WP2")))


class _Inline(Executor):
    """Runs the table's jobs here (the flights are replaced by a stand-in)."""

    def __init__(self, *a, **k):
        pass

    def map(self, fn, *its, **k):
        return map(fn, *its)


def _fake_case(job):
    name, kw, monitor, mission_path, max_time, out, figures = job
    s = {"completed": True, "collided": False, "lateral_dev_mean_m": 0.01, "lateral_dev_max_m": 0.02, "impulse_Ns": 12.5,
         "inspect_time_s": 170.0, "min_clearance_m": 1.0, "keepout_violation_m": 0.0, "keepin_violation_m": 0.0,
         "step_ms": {"p50": 2.0, "p99": 4.0}, "monitor": {"enabled": monitor, "triggered": False}}
    return name, monitor, s, np.zeros((2, 3)), ["nominal", "nominal"]


@pytest.mark.parametrize("which", ["reference", "other"])
def test_table_shows_the_papers_figures_only_for_the_reference_route(tmp_path, capsys, monkeypatch, which):
    monkeypatch.setattr(table, "ProcessPoolExecutor", _Inline)
    monkeypatch.setattr(table, "_fly_case", _fake_case)
    monkeypatch.setattr(table, "plot_trajectories", lambda *a, **k: None)
    mission = REFERENCE if which == "reference" else _moved_copy(tmp_path)
    out = tmp_path / "table"
    assert main(["table", "--mission", str(mission), "--out", str(out)]) == 0
    rows = json.loads((out / "table.json").read_text())
    md = (out / "table.md").read_text()
    assert len(rows) == 8
    if which == "reference":
        assert all(r["paper"] == table.PAPER[r["case"].replace("+monitor", "")] for r in rows)
        assert "(10.29)" in md and "(165.6)" in md
    else:
        assert all(r["paper"] is None for r in rows)
        assert "10.29" not in md and "165.6" not in md and "0.025" not in md
        assert "not the paper's reference route" in md
        assert "not the reference route" in capsys.readouterr().err


def test_a_named_out_holding_files_is_refused_and_left_alone(tmp_path, capsys, monkeypatch):
    monkeypatch.setattr(table, "ProcessPoolExecutor", _Inline)
    monkeypatch.setattr(table, "_fly_case", _fake_case)
    monkeypatch.setattr(table, "plot_trajectories", lambda *a, **k: None)
    out = tmp_path / "table"
    out.mkdir()
    (out / "table.json").write_text("[]")
    assert main(["table", "--out", str(out)]) == 2
    err = capsys.readouterr().err
    assert "--out" in err and "never overwritten" in err
    assert (out / "table.json").read_text() == "[]"


def test_the_default_out_moves_on_to_a_free_folder(tmp_path, capsys, monkeypatch):
    monkeypatch.setattr(table, "ProcessPoolExecutor", _Inline)
    monkeypatch.setattr(table, "_fly_case", _fake_case)
    monkeypatch.setattr(table, "plot_trajectories", lambda *a, **k: None)
    monkeypatch.chdir(tmp_path)
    (tmp_path / "runs" / "table").mkdir(parents=True)
    (tmp_path / "runs" / "table" / "table.json").write_text("[]")
    assert main(["table", "--mission", str(REFERENCE)]) == 0
    assert (tmp_path / "runs" / "table" / "table.json").read_text() == "[]"
    assert len(json.loads((tmp_path / "runs" / "table-2" / "table.json").read_text())) == 8
    assert "table-2" in capsys.readouterr().err


def test_each_case_writes_a_run_folder_the_report_reads(tmp_path, monkeypatch):
    """A real (short) case flight: its run folder holds what `qpmpc run` writes, and the report
    takes the table's flights from those folders (trajectory and events), not from table.json."""
    from sim.report.inputs import load_inputs

    out = tmp_path / "t"
    out.mkdir()
    name, monitor, s, pos, states = table._fly_case(("flyby-nominal", dict(mode="flyby"), True, str(REFERENCE), 3.0,
                                                    str(out), False))
    d = out / "flyby-nominal+monitor"
    assert sorted(p.name for p in d.iterdir()) == ["events.json", "summary.json", "trajectory.csv"]
    summ = json.loads((d / "summary.json").read_text())
    assert summ["case"] == "flyby-nominal+monitor" and summ["inspect_time_s"] == s["inspect_time_s"]
    assert Path(summ["mission_file"]) == REFERENCE
    (out / "table.json").write_text(json.dumps([{"case": "flyby-nominal+monitor", **s}]))
    inp = load_inputs([out])
    assert len(inp.flights) == 1 and inp.flights[0].run is not None
    assert inp.flights[0].source == "table" and inp.flights[0].case == "flyby-nominal+monitor"


def test_the_packaged_reference_route_is_the_missions_file_and_ships_with_the_package():
    """``qpmpc table`` judges "the paper's route" against the copy in sim/data (it looked beside the
    package before, where a plain pip install has no missions/ folder: no paper figures, silently)."""
    import tomllib

    root = Path(__file__).resolve().parents[1]
    assert table.REFERENCE_ROUTE.read_bytes() == (root / "missions" / "gateway.yaml").read_bytes()
    assert table.REFERENCE_ROUTE.parent == Path(table.__file__).resolve().parent / "data"
    data = tomllib.loads((root / "pyproject.toml").read_text())["tool"]["setuptools"]["package-data"]["sim"]
    assert "data/*.yaml" in data
