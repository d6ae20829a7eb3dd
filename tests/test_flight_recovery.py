"""Recovery in the closed loop (MuJoCo plant, issue 12 items 3-5, issue 13's residual): the
supervisor's states in trajectory.csv and events.json, `qpmpc run --no-recovery`, the summary's
`recovered` and trigger list, a small tank ending held by bingo, and a nominal flight with 2 mm
navigation noise that the residual no longer trips."""

import dataclasses
import json

import numpy as np
import pytest

from sim.flight import FlightConfig, fly

from conftest import _small_mission
from test_flight_safety import _mission

NAV = (0.002, 0.0005, 0.001, 0.0002)  # the campaign's navigation noise: 2 mm, 0.5 mm/s, 1 mrad, 0.2 mrad/s


def _states(res):
    i = res.columns.index("state")
    return [r[i] for r in res.rows]


def test_a_trigger_is_followed_by_identify_certify_and_resume(tmp_path):
    """The coasting case (T6, T7 off while cruising +y, controller not told): the monitor latches
    (cannot_stop), the fallback stops the vehicle, the supervisor identifies, certifies and
    resumes with a degraded speed limit; every transition is an event and a state."""
    res = fly(_mission(tmp_path), FlightConfig(fail=(6, 7), fail_at=8.0, timing=False))
    s, mon = res.summary, res.summary["monitor"]
    assert s["recovered"] is True and not s["collided"]
    assert mon["t_trigger_s"] == mon["triggers"][0]["t_s"] and mon["reason"] == mon["triggers"][0]["reason"] == "cannot_stop"
    assert 1 <= len(mon["resumes_s"]) <= 3 and mon["resumes_s"][0] > mon["t_trigger_s"]
    states = _states(res)
    for st in ("nominal", "brake", "identify", "certify"):
        assert st in states, st
    # the row after the first certify is the resume, unless the monitor latched again in that very
    # step (its check of the controller's first plan): then a new trigger at that time
    k = states.index("certify")
    t_next = res.rows[k + 1][0]
    assert states[k + 1] == "resume" or any(abs(tr["t_s"] - t_next) < 1e-9 for tr in mon["triggers"][1:])
    assert abs(mon["resumes_s"][0] - t_next) < 1e-9
    rec = [e for e in res.events if e.get("state") is not None]
    reasons = [e["reason"] for e in rec]
    assert reasons[0] == "recovery_hold" and "recovery_identify" in reasons and "recovery_certified" in reasons
    assert reasons.count("recovery_resume") == len(mon["resumes_s"])
    cert = next(e for e in rec if e["reason"] == "recovery_certified")["figures"]
    assert cert["faults"] == {"6": "off", "7": "off"}
    assert 0.05 < cert["v_max"] < 0.3 and cert["w_max"] <= 0.15  # degraded below the 0.3 m/s of the mission
    assert s["recovery"]["certificates"][0]["ok"] is True
    # it ended held (the resume limit or a certification refused): not completed, and at rest
    if s["recovery"]["held_for_good"]:
        assert s["completed"] is False and states[-1] == "hold"
        assert np.linalg.norm(np.array(res.rows[-1][8:11], float)) < 0.01


def test_no_recovery_holds_to_the_end(tmp_path, capsys):
    """`qpmpc run ... --no-recovery` flies today's behaviour: one trigger, held to the end."""
    from sim.cli import main

    _mission(tmp_path)
    out = tmp_path / "run"
    rc = main(["run", str(tmp_path / "mission.yaml"), "--fail", "6,7", "--fail-at", "8", "--no-recovery", "--no-figures",
               "--no-timing", "--out", str(out)])
    assert rc == 0
    s = json.loads((out / "summary.json").read_text())
    assert s["recovered"] is False and s["recovery"]["enabled"] is False
    assert s["monitor"]["triggered"] and len(s["monitor"]["triggers"]) == 1 and s["monitor"]["resumes_s"] == []
    assert s["completed"] is False
    events = json.loads((out / "events.json").read_text())
    assert all(e.get("state") is None for e in events)  # no recovery transitions
    header, *rows = (out / "trajectory.csv").read_text().splitlines()
    col = header.split(",").index("state")
    states = {r.split(",")[col] for r in rows}
    assert states <= {"nominal", "degraded", "brake", "turn", "hold"} and rows[-1].split(",")[col] == "hold"
    assert "recovered=False" in capsys.readouterr().out


def test_a_small_tank_ends_held_by_bingo_before_it_is_empty(ref_vehicle):
    """0.02 kg (7.8 N s) on the small inline mission: bingo latches with propellant left for the
    stop and a hold; no resume; never empty, no collision."""
    mission = _small_mission(dataclasses.replace(ref_vehicle, propellant_mass=0.02))
    res = fly(mission, FlightConfig(timing=False))
    s, mon = res.summary, res.summary["monitor"]
    assert mon["reason"] == "bingo" and [t["reason"] for t in mon["triggers"]] == ["bingo"]
    assert s["recovered"] is False and s["completed"] is False and not s["collided"]
    assert s["propellant_empty_at_s"] is None and s["propellant_left_kg"] > 0.002
    # the vehicle's own estimate (from the commands it sent) never says more than the tank holds,
    # but for the last period's command (counted at the next check): at most 6 N for 0.1 s
    assert mon["propellant_left_est_kg"] <= s["propellant_left_kg"] + 6.0 * 0.1 / (40.0 * 9.80665)
    assert mon["propellant_left_est_kg"] >= s["propellant_left_kg"] - 0.002
    assert _states(res)[-1] == "hold" and np.linalg.norm(np.array(res.rows[-1][8:11], float)) < 0.01
    held = [e for e in res.events if e.get("reason") == "recovery_held"]
    assert held and held[0]["figures"]["why"].startswith("bingo")


def test_a_nominal_flight_with_navigation_noise_does_not_trip_the_residual(ref_vehicle):
    """Issue 13: 2 mm / 0.5 mm/s / 1 mrad / 0.2 mrad/s of navigation noise; the monitor is told
    the stated noise and its residual thresholds grow with it (before: the residual latched)."""
    res = fly(_small_mission(ref_vehicle), FlightConfig(timing=False, recovery=False, nav_noise=NAV, nav_seed=7,
                                                        max_time=40.0))
    reasons = [t["reason"] for t in res.summary["monitor"]["triggers"]]
    assert "residual" not in reasons, reasons
    assert not res.summary["collided"]
