"""In-flight probes (MPCSettings.probe_after_fault): once a thruster is identified failed, the
thrusters the identification cannot judge yet are fired briefly with the others cancelling
their wrench, so a second failure at the same onset shows before anyone relies on it."""

import numpy as np
import pytest
from _helpers import ball_mission

from qpmpc.builders import reference_vehicle
from qpmpc.dynamics import Dynamics, RigidBodyModel
from qpmpc.errors import InvalidArgumentError
from qpmpc.mpc import PROBE_FRACTION, LingerMPC, MPCSettings
from sim.bench import start_state

DEAD = (3, 5)  # +y (5) is commanded at once on a +y leg; -x (3) is not


@pytest.fixture(scope="module")
def y_leg():
    return ball_mission(reference_vehicle(), [(0.0, 0.0, [3.0, 0.0, 0.0]), (15.0, 0.0, [3.0, 1.5, 0.0])], name="y")


def _fly(mission, probe: bool, seconds: float = 20.0, dead=DEAD):
    ctrl = LingerMPC(mission, 10.0, MPCSettings(horizon=10, probe_after_fault=probe))
    plant = Dynamics(RigidBodyModel.from_vehicle(mission.vehicle), 0.1)
    M = np.asarray(mission.vehicle.allocation, dtype=float)
    x = start_state(mission)
    first, extra = {}, []
    for k in range(int(seconds * 10)):
        out = ctrl.step(x, 0.1 * k)
        extra.append(out.u - ctrl._u_rate_prev)  # what was sent beyond the plan's command
        u = out.u.copy()
        u[list(dead)] = 0.0
        x = plant.step(x, u)
        for j in ctrl.believed_failed:
            first.setdefault(j, 0.1 * k)
    return ctrl, first, np.array(extra), M


def test_a_second_failure_never_commanded_is_found_by_a_probe(y_leg):
    """Thrusters 3 and 5 dead from the start, the controller not told: 5 shows at once (the leg
    pushes +y), 3 (-x) only when first needed. With the probes 3 is identified within a second
    of 5; without them 7.6 s later, when the plan first fires it."""
    ctrl, first, extra, M = _fly(y_leg, True)
    _, first_off, extra_off, _ = _fly(y_leg, False)
    assert set(first) == set(first_off) == set(DEAD)
    assert first[3] - first[5] <= 1.5
    assert first_off[3] - first_off[5] >= 3.0
    assert ctrl.probes >= 1 and not np.any(extra_off)  # no probe: what is sent is the plan's command


def test_a_probe_has_no_net_wrench_on_the_thrusters_believed_healthy(y_leg):
    ctrl, _, extra, M = _fly(y_leg, True, seconds=3.0, dead=(5,))
    fired = [e for e in extra if np.any(e > 1e-9)]
    assert fired, "no probe was fired after thruster 5 was identified"
    for e in fired:
        assert np.all(e >= -1e-12)
        np.testing.assert_allclose(M @ e, 0.0, atol=1e-9)
        assert np.isclose(e.max(), PROBE_FRACTION * 0.5)  # the probed thruster at half its force
        assert not np.any(e[list(ctrl.believed_failed)] > 0)


def test_no_probe_without_a_fault(y_leg):
    ctrl, first, extra, _ = _fly(y_leg, True, seconds=3.0, dead=())
    assert first == {} and ctrl.probes == 0 and not np.any(extra)


def test_the_setting_is_checked():
    with pytest.raises(InvalidArgumentError, match="probe_after_fault"):
        MPCSettings(probe_after_fault="yes")
