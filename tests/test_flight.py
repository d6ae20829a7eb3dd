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


def test_the_one_failure_is_identified_in_every_step_record(flyby_one_failure):
    # issue 12: the estimate and its confidence in every step record and in summary.json
    res = flyby_one_failure
    s = res.summary
    i_est, i_conf = res.columns.index("fault_estimate"), res.columns.index("fault_confidence")
    named = [r for r in res.rows if r[i_est]]
    assert named and all(r[i_est] == "0:off" for r in named)
    first = res.rows.index(named[0])
    assert all(r[i_est] == "0:off" for r in res.rows[first:])  # never dropped once named
    assert s["fault_identified_at_s"] == pytest.approx(res.rows[first][0]) and s["fault_identified_s"] < 2.0
    assert all(0.5 < r[i_conf] <= 1.0 for r in named)
    assert s["fault_estimate"] == {"0": "off"} and 0.9 < s["fault_confidence"]["0"] <= 1.0
    assert s["healthy_declared_failed"] == []


class _Estimator:
    def __init__(self):
        self.now = {}

    def estimate(self):
        return self.now


class _Controller:
    def __init__(self):
        self.estimator = _Estimator()


def test_the_identification_record_names_the_truth_and_the_healthy_declared_failed():
    from qpmpc.identify import Estimate
    from sim.flight import _IdentificationRecord

    c = _Controller()
    rec = _IdentificationRecord(FlightConfig(fail=(2, 5), fail_at=1.0, fail_kind="off"), 12)
    c.estimator.now = {2: Estimate("off", 0.0, 0.9)}
    assert rec.record(0.5, c) == ("2:off", 0.9)
    assert rec.healthy_declared == {2}  # before the onset every thruster is healthy
    assert rec.record(1.0, c) == ("2:off", 0.9) and rec.identified_at is None  # a part of the truth
    c.estimator.now = {2: Estimate("off", 0.0, float("nan")), 5: Estimate("on", 0.4, 0.8)}
    assert rec.record(1.1, c) == ("2:off;5:on", 0.8) and rec.identified_at is None  # 5 has the wrong kind
    assert rec.healthy_declared == {2}  # 5 really is failed (off, named on): not a healthy one
    c.estimator.now = {2: Estimate("off", 0.0, float("nan")), 5: Estimate("off", 0.0, float("nan"))}
    text, conf = rec.record(1.2, c)
    assert text == "2:off;5:off" and conf != conf  # 5 never had evidence while named off: nan
    assert rec.identified_at == 1.2  # the carried 2 keeps its last confidence; the truth is named
    assert rec.final_confidence(c) == {"2": 0.9, "5": None}
    c.estimator.now = {2: Estimate("off", 0.0, 0.95), 5: Estimate("off", 0.0, 0.97), 7: Estimate("scale", 0.6, 0.7)}
    assert rec.record(1.3, c) == ("2:off;5:off;7:scale:0.6", 0.7)
    assert rec.healthy_declared == {2} and rec.identified_at == 1.2  # a scale is not "declared failed"
    c.estimator.now = {7: Estimate("on", 0.5, 0.99)}
    rec.record(1.4, c)
    assert rec.healthy_declared == {2, 7}
    # a scale fault: named as a scale (or off, for a factor 0)
    rec = _IdentificationRecord(FlightConfig(fail=(3,), fail_at=0.0, fail_kind="scale", fail_scale=0.0), 12)
    c.estimator.now = {3: Estimate("off", 0.0, 0.9)}
    rec.record(0.1, c)
    assert rec.identified_at == 0.1 and rec.healthy_declared == set()
    rec = _IdentificationRecord(FlightConfig(fail=(3,), fail_at=0.0, fail_kind="scale", fail_scale=0.5), 12)
    rec.record(0.1, c)
    assert rec.identified_at is None and rec.healthy_declared == set()
    # no fault: never identified; nothing named gives empty cells
    rec = _IdentificationRecord(FlightConfig(), 12)
    c.estimator.now = {}
    assert rec.record(0.0, c) == ("", "") and rec.identified_at is None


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
