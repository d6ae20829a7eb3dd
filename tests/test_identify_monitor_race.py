"""The controller's identification must name a stuck-off thruster before the monitor's residual
check runs out of patience: otherwise a flight that can fly on (the reference flyby with thruster 0
stuck off completes) is held at 0.4 s. Found when the identification's confirmation was 3 steps.
"""

from __future__ import annotations

from sim.flight import FlightConfig, fly


def test_one_stuck_off_thruster_is_identified_before_the_monitor_holds(reference_mission):
    from sim.files import load_mission
    from conftest import REFERENCE_MISSION

    mission = load_mission(REFERENCE_MISSION, mode="flyby")
    s = fly(mission, FlightConfig(fail=(0,), monitor=True, max_time=6.0)).summary
    assert s["controller_inferred_failed"] == [0]
    assert s["fault_estimate"] == {"0": "off"}
    assert s["monitor"]["triggered"] is False, s["monitor"]
