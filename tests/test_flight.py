"""Closed-loop acceptance flights in the MuJoCo plant on the reference mission (issues 3-5).

Each flight is flown once per module and its summary checked against the targets. These are
the project's headline results, so they run in CI (about two minutes together).
"""

import json

import numpy as np
import pytest

from sim.flight import FlightConfig, fly, write_outputs


def _fly(mission, **kw):
    return fly(mission, FlightConfig(**kw))


@pytest.fixture(scope="module")
def linger(reference_mission):
    return _fly(reference_mission, mode="linger", monitor=True)


@pytest.fixture(scope="module")
def flyby(reference_mission):
    return _fly(reference_mission, mode="flyby", monitor=True)


@pytest.fixture(scope="module")
def flyby_one_failure(reference_mission):
    return _fly(reference_mission, mode="flyby", fail=(0,), monitor=False)


@pytest.fixture(scope="module")
def flyby_four_failures_monitored(reference_mission):
    # without recovery (qpmpc run --no-recovery): the monitor's hold is kept to the end
    return _fly(reference_mission, mode="flyby", fail=(0, 2, 7, 9), monitor=True, recovery=False, max_time=200.0)


def test_linger_meets_its_targets(linger):
    s = linger.summary
    assert s["completed"] and not s["collided"]
    assert s["lateral_dev_mean_m"] <= 0.05
    assert s["keepout_violation_m"] == 0.0 and s["keepin_violation_m"] == 0.0
    assert s["impulse_Ns"] < 53.98
    assert s["qp_failures"] == 0
    for h in s["holds"]:
        assert h["max_dev_m"] is not None and h["max_dev_m"] <= 0.05, h


def test_flyby_meets_its_targets(flyby):
    s = flyby.summary
    assert s["completed"] and not s["collided"]
    assert s["lateral_dev_mean_m"] <= 0.025
    assert s["inspect_time_s"] <= 165.6
    assert s["keepout_violation_m"] == 0.0 and s["keepin_violation_m"] == 0.0
    assert s["impulse_over_floor"] <= 1.5


def test_nominal_flights_do_not_trip_the_monitor(linger, flyby):
    for res in (linger, flyby):
        assert res.summary["monitor"]["enabled"]
        assert not res.summary["monitor"]["triggered"], res.summary["monitor"]
        assert all(r[res.columns.index("state")] == "nominal" for r in res.rows)


def test_one_unknown_failure_is_absorbed(flyby_one_failure):
    s = flyby_one_failure.summary
    assert s["completed"] and not s["collided"]
    assert s["lateral_dev_mean_m"] <= 0.065
    assert s["controller_inferred_failed"] == [0]


def test_four_failures_with_the_monitor_end_held_without_collision(flyby_four_failures_monitored):
    res = flyby_four_failures_monitored
    s = res.summary
    assert not s["collided"] and s["min_clearance_m"] > 0.0
    assert s["monitor"]["triggered"] and s["recovered"] is False and not s["completed"]
    assert len(s["monitor"]["triggers"]) == 1 and s["monitor"]["resumes_s"] == []
    states = [r[res.columns.index("state")] for r in res.rows]
    assert states[-1] == "hold" and not {"identify", "certify", "resume"} & set(states)
    v_end = np.array(res.rows[-1][8:11])
    assert np.linalg.norm(v_end) < 0.01


def test_outputs_follow_the_contract(linger, tmp_path):
    write_outputs(linger, tmp_path)
    s = json.loads((tmp_path / "summary.json").read_text())
    for key in ["mission", "mode", "completed", "collided", "inspect_time_s", "lateral_dev_mean_m", "lateral_dev_max_m",
                "impulse_Ns", "propellant_kg", "min_clearance_m", "keepout_violation_m", "keepin_violation_m",
                "speed_max_mps", "control_rate_hz", "step_ms", "qp_failures", "monitor", "failed_thrusters",
                "fail_at_s", "fail_kind"]:
        assert key in s, key
    assert set(s["step_ms"]) >= {"p50", "p99", "max"}
    assert set(s["monitor"]) >= {"enabled", "triggered", "t_trigger_s", "reason"}
    assert s["propellant_kg"] == pytest.approx(s["impulse_Ns"] / (40.0 * 9.80665))
    header = (tmp_path / "trajectory.csv").read_text().splitlines()[0].split(",")
    need = ["t", "x", "y", "z", "qx", "qy", "qz", "qw", "vx", "vy", "vz", "wx", "wy", "wz"] + [f"f{i}" for i in range(12)] + ["clearance", "state"]
    assert all(c in header for c in need)
