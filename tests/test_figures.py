"""sim.figures: the flight figures from a run folder (synthetic folders written by the test)."""

from __future__ import annotations

import json
import struct

import numpy as np
import pytest
from _report_data import MISSION, T_FAULT, T_HOLD, T_TRIGGER, write_run

from sim import figures as F
from sim.files import InputError


def _png_size(path):
    head = path.read_bytes()[:24]
    assert head[:8] == b"\x89PNG\r\n\x1a\n", f"{path.name} is not a PNG"
    return struct.unpack(">II", head[16:24])


@pytest.fixture(scope="module")
def reference(reference_mission):
    return reference_mission.with_mode("flyby")


def test_writes_every_figure_and_an_offline_interactive_view(tmp_path, reference):
    d = write_run(tmp_path / "run", faulted=True)
    paths = F.write_flight_figures(d, reference)
    names = sorted(p.name for p in paths)
    assert names == sorted(list(F.FIGURES) + [F.INTERACTIVE])
    for name in F.FIGURES:
        w, h = _png_size(d / name)
        assert w >= 300 and h >= 100, (name, w, h)
    html = (d / F.INTERACTIVE).read_text()
    assert "<script src=" not in html and "cdn.plot.ly" not in html.split("</script>")[-1]
    assert "Plotly.newPlot" in html or "Plotly.react" in html
    assert len(html) > 1_000_000  # plotly.js embedded inline, not linked


def test_figures_without_a_mission_still_show_the_logs(tmp_path):
    d = write_run(tmp_path / "run")
    paths = F.write_flight_figures(d, None, interactive=False)
    assert {p.name for p in paths} == set(F.FIGURES)


def test_mission_given_as_a_path(tmp_path):
    d = write_run(tmp_path / "run")
    paths = F.write_flight_figures(d, MISSION, interactive=False)
    assert len(paths) == len(F.FIGURES)


def test_events_are_the_fault_the_trigger_and_the_hold(tmp_path):
    run = F.read_run(write_run(tmp_path / "run", faulted=True))
    ev = F.flight_events(run)
    kinds = [(e.kind, round(e.t, 6)) for e in ev]
    assert ("fault", T_FAULT) in kinds
    assert ("trigger", T_TRIGGER) in kinds
    assert ("hold", T_HOLD) in kinds
    assert ("monitor", 6.1) in kinds          # a later monitor event from events.json
    assert [e.t for e in ev] == sorted(e.t for e in ev)
    assert "thruster 3 stuck on" in ev[0].label


def test_nominal_flight_has_no_events(tmp_path):
    run = F.read_run(write_run(tmp_path / "run"))
    assert F.flight_events(run) == []


def test_state_segments_cover_the_flight(tmp_path):
    run = F.read_run(write_run(tmp_path / "run", faulted=True))
    segs = F.state_segments(run.t, run.states)
    assert [s for _, _, s in segs] == ["nominal", "brake", "hold"]
    assert segs[1][0] == pytest.approx(T_TRIGGER) and segs[2][0] == pytest.approx(T_HOLD)
    assert all(a < b for a, b, _ in segs)
    assert segs[-1][1] == pytest.approx(run.t[-1] + 0.1)


def test_ellipsoid_distance_is_euclidean():
    R = np.eye(3)
    # a sphere: |p - c| - r, inside and outside
    p = np.array([[3.0, 0, 0], [0, 0.5, 0], [1.0, 1.0, 1.0]])
    d = F.ellipsoid_distance(p, np.zeros(3), R, np.array([2.0, 2.0, 2.0]))
    assert d == pytest.approx(np.linalg.norm(p, axis=1) - 2.0, abs=1e-9)
    # an ellipsoid: along a principal axis the nearest point is the vertex
    a = np.array([3.0, 1.0, 2.0])
    q = np.array([[5.0, 0, 0], [0, 0, -4.0], [0, 0.25, 0]])
    d = F.ellipsoid_distance(q, np.zeros(3), R, a)
    assert d == pytest.approx([2.0, 2.0, -0.75], abs=1e-9)
    # rotated and shifted: the same as the local point
    th = 0.7
    Rz = np.array([[np.cos(th), -np.sin(th), 0], [np.sin(th), np.cos(th), 0], [0, 0, 1]])
    c = np.array([1.0, -2.0, 0.5])
    d2 = F.ellipsoid_distance(q @ Rz.T + c, c, Rz, a)
    assert d2 == pytest.approx(d, abs=1e-9)


def test_keepout_distance_of_the_reference_route_is_positive(reference):
    d = F.keepout_distance(reference, reference.positions)
    assert np.all(d > 0.0)  # the inspection points lie outside every keep-out


def test_shape_meshes_lie_on_the_true_surface(reference):
    for b in reference.station.bodies:
        V, Fc = F.shape_mesh(b)
        assert len(V) and len(Fc) and Fc.max() < len(V)
        assert np.max(np.abs(b.signed_distance(V))) < 1e-6, b.name


def test_missing_column_is_an_input_error_naming_it(tmp_path):
    d = write_run(tmp_path / "run")
    lines = (d / "trajectory.csv").read_text().splitlines()
    head = lines[0].split(",")
    k = head.index("vx")
    (d / "trajectory.csv").write_text("\n".join(",".join(c for i, c in enumerate(l.split(",")) if i != k) for l in lines))
    with pytest.raises(InputError) as e:
        F.read_run(d)
    assert any(p.field == "vx" and "missing column" in p.message for p in e.value.problems)


def test_malformed_summary_is_an_input_error(tmp_path):
    d = write_run(tmp_path / "run")
    (d / "summary.json").write_text("{not json")
    with pytest.raises(InputError) as e:
        F.read_run(d)
    p = e.value.problems[0]
    assert p.file.endswith("summary.json") and "not valid JSON" in p.message


def test_non_numeric_cell_names_the_column_and_row(tmp_path):
    d = write_run(tmp_path / "run")
    lines = (d / "trajectory.csv").read_text().splitlines()
    cells = lines[3].split(",")
    cells[1] = "abc"
    lines[3] = ",".join(cells)
    (d / "trajectory.csv").write_text("\n".join(lines))
    with pytest.raises(InputError) as e:
        F.read_run(d)
    assert any(p.field == "x" and "row 4" in p.message for p in e.value.problems)


def test_recorded_mission_file_is_used(tmp_path):
    d = write_run(tmp_path / "run", summary_over={"mission_file": str(MISSION)})
    run = F.read_run(d)
    m = F.load_run_mission(run)
    assert m is not None and m.name == "gateway-inspection" and m.mode.value == "flyby"
    s = json.loads((d / "summary.json").read_text())
    assert s["mission_file"] == str(MISSION)


def test_a_compressed_trajectory_reads_the_same(tmp_path):
    """docs/evidence keeps its table flights' trajectories as trajectory.csv.gz."""
    import gzip

    d = write_run(tmp_path / "run", faulted=True)
    plain = F.read_run(d)
    raw = (d / "trajectory.csv").read_bytes()
    (d / "trajectory.csv.gz").write_bytes(gzip.compress(raw))
    (d / "trajectory.csv").unlink()
    packed = F.read_run(d)
    assert packed.columns.keys() == plain.columns.keys()
    assert all(np.array_equal(packed.columns[k], plain.columns[k], equal_nan=True) for k in plain.columns)
    assert packed.states == plain.states and packed.thrusters == plain.thrusters
    (d / "trajectory.csv.gz").write_bytes(gzip.compress(raw)[:200])  # cut short: an input error, not a traceback
    with pytest.raises(InputError) as e:
        F.read_run(d)
    assert e.value.problems[0].file.endswith("trajectory.csv.gz")
