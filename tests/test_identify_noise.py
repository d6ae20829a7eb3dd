"""The controller's identification under navigation noise: told the navigation's stated noise, it
names no healthy thruster failed in a nominal flight, and still names a real stuck-off thruster.

Flown on the reference dynamics (qpmpc/dynamics_reference.py) with white noise on every measured
state: 2 mm, 0.5 mm/s, 1 mrad, 0.2 mrad/s (the campaign's navigation dispersion). Not told, the
identifier takes the 7 mm/s^2 of noise in its one-step velocity residual for thruster faults and the
MPC plans without healthy thrusters (in one of the three seeded flights below, 2 of 12 for 2 s).
"""

from __future__ import annotations

import numpy as np
import pytest
from _helpers import ball_mission
from test_mpc_fault_planning import RefPlant

from qpmpc.errors import InvalidArgumentError
from qpmpc.health import nav_noise_floors
from qpmpc.mpc import LingerMPC, MPCSettings
from qpmpc.rotation import quat_exp, quat_mul
from sim.bench import start_state

NOISE = (2e-3, 5e-4, 1e-3, 2e-4)


@pytest.fixture(scope="module")
def three_points(ref_vehicle):
    return ball_mission(ref_vehicle, [(0.0, 0.0, [3.0, 0.0, 0.0]), (8.0, 0.0, [3.0, 0.6, 0.0]), (16.0, 0.0, [3.0, 0.6, 0.6])],
                        name="three")


def _fly(mission, vehicle, *, told: bool, off=(), steps=200, seed=7, probe=True):
    c = LingerMPC(mission, 10.0, MPCSettings(probe_after_fault=probe), nav_noise=NOISE if told else None)
    plant = RefPlant(vehicle, off=off)
    rng = np.random.default_rng(seed)
    sig = np.repeat(NOISE, 3)
    x = start_state(mission)
    c.ever_failed = set()  # every thruster it planned without at some step
    for k in range(steps):
        t = 0.1 * k
        e = sig * rng.standard_normal(12)
        q = quat_mul(x[3:7], quat_exp(e[6:9]))
        xm = np.r_[x[0:3] + e[0:3], q / np.linalg.norm(q), x[7:10] + e[3:6], x[10:13] + e[9:12]]
        x = plant.step(x, c.step(xm, t).u, t)
        c.ever_failed |= set(c.believed_failed)
    return c, x


def test_told_the_noise_no_healthy_thruster_is_declared_failed(three_points, ref_vehicle):
    told, x = _fly(three_points, ref_vehicle, told=True)
    assert told.believed_failed == () and told.fault_estimate == {}
    assert np.linalg.norm(x[0:3] - three_points.points[-1].r) < 0.02
    assert told.ever_failed == set()
    # what the floors fix: the identification alone, without the probes (they fire thrusters it
    # cannot judge after a first fault, which takes back the noise's false declarations). With
    # seed 7, 7 of 12 were left declared at the end before the onset step got its own fraction
    # and a new window needed 5 explained steps (qpmpc/identify.py); now, over the three seeds
    # below, untold, seed 8 plans without two healthy thrusters for 2 s. Told, never at any step.
    untold = [_fly(three_points, ref_vehicle, told=False, probe=False, seed=s)[0].ever_failed for s in (7, 8, 9)]
    assert any(untold), untold
    for s in (8, 9):
        c, _ = _fly(three_points, ref_vehicle, told=True, seed=s, probe=False)
        assert c.ever_failed == set() and c.fault_estimate == {}, s


def test_told_the_noise_a_stuck_off_thruster_is_still_named(three_points, ref_vehicle):
    c, _ = _fly(three_points, ref_vehicle, told=True, off=(3,))
    assert c.believed_failed == (3,) and c.fault_estimate == {"3": "off"}


def test_floors_follow_the_stated_noise():
    assert nav_noise_floors(None, 0.1) == {}
    f0 = nav_noise_floors((0, 0, 0, 0), 0.1)
    f = nav_noise_floors(NOISE, 0.1)
    assert f["accel_floor"] == pytest.approx(np.hypot(f0["accel_floor"], np.sqrt(2) * 5e-4 / 0.1))
    assert f["ang_accel_floor"] == pytest.approx(np.hypot(f0["ang_accel_floor"], np.sqrt(2) * 2e-4 / 0.1))
    for bad in ((1, 2, 3), (0, -1, 0, 0), (0, float("nan"), 0, 0), "abc"):
        with pytest.raises(InvalidArgumentError, match="nav_noise"):
            nav_noise_floors(bad, 0.1)
