"""Closed-loop safety cases of issue 9 on a small inline mission (a 1 m sphere station): the
coasting case (a fault the controller infers must reach the monitor, which stops the vehicle
inside the tube) and a stuck-on fault during the final linger (a latched flight is never
"completed": it runs on until held)."""

import numpy as np
import pytest

from sim.files import load_mission
from sim.flight import FlightConfig, fly

STATION = """name: ball
bodies:
  - {name: BALL, shape: sphere, center: [0.0, 0.0, 0.0], q: [0.0, 0.0, 0.0, 1.0], radius: 1.0}
"""


def _mission(tmp_path, t_l_last=0.0):
    (tmp_path / "station.yaml").write_text(STATION)
    (tmp_path / "mission.yaml").write_text(f"""name: coast
station: station.yaml
vehicle: default
mode: linger
inspection_points:
  - {{t: 0.0, t_l: 0.0, r: [3.0, 0.0, 0.0], q: [0, 0, 0, 1], r_in: 1.0}}
  - {{t: 12.0, t_l: {t_l_last}, r: [3.0, 1.0, 0.0], q: [0, 0, 0, 1], r_in: 1.0}}
""")
    return load_mission(tmp_path / "mission.yaml")


def _rows(res, *names):
    idx = [res.columns.index(n) for n in names]
    return np.array([[r[i] for i in idx] for r in res.rows], dtype=float)


def test_coasting_case_the_monitor_stops_the_vehicle_inside_the_tube(tmp_path):
    """`qpmpc run coast.yaml --fail 6,7 --fail-at 8`: the -y thrusters fail while cruising +y. Before:
    the controller identified them, commanded nothing and coasted past the last point; the monitor
    triggered at 18 s with 0.855 m of keep-in violation."""
    res = fly(_mission(tmp_path), FlightConfig(fail=(6, 7), fail_at=8.0, recovery=False, timing=False))
    s, mon = res.summary, res.summary["monitor"]
    assert mon["triggered"] and mon["reason"] == "cannot_stop"
    assert 8.0 <= mon["t_trigger_s"] <= 9.0
    assert s["keepin_violation_m"] <= 0.1
    assert not s["collided"] and not s["completed"]
    # it ends held at rest
    v = _rows(res, "vx", "vy", "vz")
    assert np.linalg.norm(v[-1]) < 0.01 and res.rows[-1][res.columns.index("state")] == "hold"


def test_the_fault_told_to_the_controller_reaches_the_monitor_too(tmp_path):
    res = fly(_mission(tmp_path), FlightConfig(fail=(6, 7), fail_at=8.0, tell_controller=True, timing=False))
    mon = res.summary["monitor"]
    assert res.summary["controller_told"] is True
    assert mon["triggered"] and mon["reason"] == "cannot_stop" and 8.0 <= mon["t_trigger_s"] <= 8.3
    assert mon["figures"]["believed_failed"] == [6, 7]
    assert res.summary["keepin_violation_m"] <= 0.1


@pytest.mark.parametrize("thruster", [0, 6])
def test_a_latched_flight_is_never_completed_and_runs_on_until_held(tmp_path, thruster):
    """Without recovery (--no-recovery). Stuck on during the final linger (arrival at 12 s, linger to 22 s, fault at 16 s): before,
    the run stopped at the schedule's end and said completed=true with the vehicle moving."""
    res = fly(_mission(tmp_path, t_l_last=10.0), FlightConfig(fail=(thruster,), fail_at=16.0, fail_kind="on",
                                                                recovery=False, timing=False))
    s = res.summary
    assert s["monitor"]["triggered"] and s["monitor"]["t_trigger_s"] >= 16.0
    assert s["completed"] is False
    assert s["sim_time_s"] > 22.0  # past the schedule's end
    v = _rows(res, "vx", "vy", "vz")
    assert np.linalg.norm(v[-1]) < 0.01 and res.rows[-1][res.columns.index("state")] == "hold"
    assert s["inspect_time_s"] == s["sim_time_s"]


def test_without_a_fault_the_same_mission_completes(tmp_path):
    res = fly(_mission(tmp_path, t_l_last=10.0), FlightConfig(timing=False))
    s = res.summary
    assert s["completed"] is True and not s["monitor"]["triggered"]
    assert s["schedule_delay_s"] == pytest.approx(sum(s["schedule_delays_s"]))


def _late_linger(tmp_path):
    """``tmp_path/mission.yaml``, linger: point 0 lingers 20 s, point 1 is due at 12 s."""
    (tmp_path / "station.yaml").write_text(STATION)
    (tmp_path / "mission.yaml").write_text("""name: late
station: station.yaml
vehicle: default
mode: linger
inspection_points:
  - {t: 0.0, t_l: 20.0, r: [3.0, 0.0, 0.0], q: [0, 0, 0, 1], r_in: 1.0}
  - {t: 12.0, t_l: 0.0, r: [3.0, 1.0, 0.0], q: [0, 0, 0, 1], r_in: 1.0}
""")
    return tmp_path / "mission.yaml"


def test_a_linger_longer_than_the_next_arrival_is_reported_as_a_schedule_delay(tmp_path, capsys):
    """Point 0 lingers 20 s but point 1 is due at 12 s: the schedule slips (>= 8 s), said in
    summary.json (schedule_delay_s, per leg schedule_delays_s, mission_warnings) and on stderr."""
    from sim.cli import main

    mission = _late_linger(tmp_path)
    out = tmp_path / "out"
    assert main(["run", str(mission), "--max-time", "1", "--out", str(out)]) == 0
    err = capsys.readouterr().err
    s = __import__("json").loads((out / "summary.json").read_text())
    assert s["schedule_delay_s"] >= 8.0 and len(s["schedule_delays_s"]) == 1
    assert s["schedule_delays_s"][0] == pytest.approx(s["schedule_delay_s"])
    assert any("inspection_points[0].t_l" in w and "delayed" in w for w in s["mission_warnings"])
    assert "warning: " in err and "inspection_points[0].t_l" in err


def test_the_warnings_printed_and_written_are_those_of_the_mission_as_flown(tmp_path, capsys, monkeypatch):
    """`qpmpc run --mode flyby` of a linger file: the linger delay is no warning (flyby ignores
    the times), on stderr as in summary.json; and the warnings are computed once per run (they
    cost 0.3 to 0.65 s on the Gateway mission, and were computed twice, once per output)."""
    import sim.flight as flight
    from sim.cli import main

    calls = []
    real = flight.mission_warnings
    monkeypatch.setattr(flight, "mission_warnings", lambda m: calls.append(m.mode) or real(m))
    mission = _late_linger(tmp_path)
    # (flown in its own mode, the file warns: the test above)
    out = tmp_path / "out"
    assert main(["run", str(mission), "--mode", "flyby", "--max-time", "1", "--out", str(out)]) == 0
    err = capsys.readouterr().err
    s = __import__("json").loads((out / "summary.json").read_text())
    assert [str(c.value) for c in calls] == ["flyby"]
    assert "inspection_points[0].t_l" not in err
    assert not any("inspection_points[0].t_l" in w for w in s["mission_warnings"])
