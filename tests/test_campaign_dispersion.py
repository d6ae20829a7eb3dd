"""One flight's dispersions as sim.flight.fly applies them (sim/dispersion.py): initial-state error,
plant mass/inertia versus the model, navigation noise and bias on what the controller and monitor see."""

import numpy as np
import pytest
from _helpers import write_yaml

from qpmpc.rotation import quat_error, quat_exp
from sim import dispersion
from sim.campaign.progress import Progress

STATION = {"name": "ball", "bodies": [{"name": "ball", "shape": "sphere", "center": [0.0, 0.0, 0.0],
                                       "q": [0.0, 0.0, 0.0, 1.0], "radius": 1.0}]}
MISSION = {"name": "two-point", "station": "station.yaml", "vehicle": "default", "mode": "linger",
           "inspection_points": [
               {"t": 0.0, "t_l": 0.0, "r": [3.0, 0.0, 0.0], "q": [0.0, 0.0, 0.0, 1.0], "r_in": 1.0},
               {"t": 12.0, "t_l": 2.0, "r": [3.0, 1.0, 0.0], "q": [0.0, 0.0, 0.0, 1.0], "r_in": 1.0}]}


@pytest.fixture(scope="module")
def mission(tmp_path_factory):
    from sim.files import load_mission

    d = tmp_path_factory.mktemp("dispersion")
    write_yaml(d, STATION, "station.yaml")
    return load_mission(write_yaml(d, MISSION, "mission.yaml"))


def test_initial_state_offset():
    q0 = quat_exp(np.array([0.0, 0.0, 0.4]))
    off = (0.1, -0.2, 0.05, 0.01, 0.0, -0.02, 0.03, -0.01, 0.02)
    x = dispersion.initial_state([1.0, 2.0, 3.0], q0, off)
    assert x.shape == (13,)
    np.testing.assert_allclose(x[0:3], [1.1, 1.8, 3.05], atol=1e-15)
    np.testing.assert_allclose(x[7:10], off[3:6], atol=0)
    np.testing.assert_allclose(quat_error(x[3:7], q0), off[6:9], atol=1e-12)  # body-frame rotation vector
    assert np.all(x[10:13] == 0)
    np.testing.assert_array_equal(dispersion.initial_state([1, 2, 3], q0), np.r_[1, 2, 3, q0, np.zeros(6)])
    with pytest.raises(ValueError, match="x0_offset"):
        dispersion.initial_state([0, 0, 0], q0, (0.1, 0.2))


def test_navigation_bias_noise_and_seed():
    x = np.r_[1.0, 2.0, 3.0, quat_exp(np.array([0.1, 0.2, -0.3])), 0.01, 0.02, 0.03, 0.001, 0.002, 0.003]
    assert dispersion.Navigation().measure(x) is x  # no navigation error: the true state itself
    bias = np.arange(1, 13) * 1e-3
    m = dispersion.Navigation(bias=bias).measure(x)
    np.testing.assert_allclose(m[0:3] - x[0:3], bias[0:3], atol=1e-15)
    np.testing.assert_allclose(m[7:10] - x[7:10], bias[3:6], atol=1e-15)
    np.testing.assert_allclose(quat_error(m[3:7], x[3:7]), bias[6:9], atol=1e-12)
    np.testing.assert_allclose(m[10:13] - x[10:13], bias[9:12], atol=1e-15)
    sig = (0.01, 0.002, 0.003, 0.0005)
    nav = dispersion.Navigation(noise=sig, seed=5)
    e = np.array([nav.measure(x) - x for _ in range(4000)])
    for k, (a, b) in enumerate(((0, 3), (7, 10), (10, 13))):
        s = (sig[0], sig[1], sig[3])[k]
        np.testing.assert_allclose(e[:, a:b].std(axis=0), s, rtol=0.06)
        np.testing.assert_allclose(e[:, a:b].mean(axis=0), 0.0, atol=4 * s / np.sqrt(4000))
    att = np.array([quat_error(nav.measure(x)[3:7], x[3:7]) for _ in range(2000)])
    np.testing.assert_allclose(att.std(axis=0), sig[2], rtol=0.08)
    a1 = [dispersion.Navigation(noise=sig, seed=9).measure(x) for _ in range(1)]
    a2 = [dispersion.Navigation(noise=sig, seed=9).measure(x) for _ in range(1)]
    assert np.array_equal(a1, a2) and not np.array_equal(a1[0], dispersion.Navigation(noise=sig, seed=10).measure(x))
    with pytest.raises(ValueError, match="nav_noise"):
        dispersion.Navigation(noise=(-1.0, 0, 0, 0))
    with pytest.raises(ValueError, match="nav_bias"):
        dispersion.Navigation(bias=(np.nan,) * 12)


def test_plant_vehicle_scales(ref_vehicle):
    assert dispersion.plant_vehicle(ref_vehicle) is None
    v = dispersion.plant_vehicle(ref_vehicle, 1.2, 0.9)
    assert v.mass == pytest.approx(1.2 * ref_vehicle.mass)
    np.testing.assert_allclose(v.inertia, 0.9 * ref_vehicle.inertia)
    assert v.thrusters == ref_vehicle.thrusters
    for bad in (0.0, -1.0, float("nan"), True):
        with pytest.raises(ValueError, match="mass_scale"):
            dispersion.plant_vehicle(ref_vehicle, bad, 1.0)


def _fly(mission, **kw):
    from sim.flight import FlightConfig, fly

    return fly(mission, FlightConfig(max_time=4.0, timing=False, **kw))


def test_fly_applies_the_dispersions(mission, monkeypatch):
    import sim.flight

    nominal = _fly(mission)
    off = (0.05, -0.03, 0.02, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0)
    r = _fly(mission, x0_offset=off)
    np.testing.assert_allclose(np.array(r.rows[0][1:4]), np.array(mission.points[0].r) + off[0:3], atol=1e-12)
    # the plant flies the scaled vehicle: the same commands move a heavier vehicle less far
    heavy = _fly(mission, mass_scale=2.0)
    assert heavy.rows[-1][1:4] != nominal.rows[-1][1:4]
    # a navigation bias of +5 cm in x: the controller brings what it *sees* to the reference, so
    # the true vehicle goes 5 cm the other way; the monitor sees the same biased state
    seen = []
    real = sim.flight.make_monitor

    def spy(m, cfg):
        mon = real(m, cfg)
        check = mon.check

        def recording(t, x, *a, **k):
            seen.append(np.array(x))
            return check(t, x, *a, **k)

        mon.check = recording
        return mon

    monkeypatch.setattr(sim.flight, "make_monitor", spy)
    bias = (0.05,) + (0.0,) * 11
    b = _fly(mission, nav_bias=bias)
    true = np.array([row[1:14] for row in b.rows], dtype=float)
    assert len(seen) == len(true)
    np.testing.assert_allclose(np.array(seen)[:, 0] - true[:, 0], 0.05, atol=1e-12)  # what the monitor saw
    assert b.rows[-1][1] - nominal.rows[-1][1] < -0.02  # the truth drifted against the bias
    assert nominal.rows[-1][1] == pytest.approx(3.0, abs=0.01)
    # noise is seeded: the same seed flies the same flight, another seed another one
    n1 = _fly(mission, nav_noise=(0.01, 0.001, 0.002, 0.0005), nav_seed=3)
    n2 = _fly(mission, nav_noise=(0.01, 0.001, 0.002, 0.0005), nav_seed=3)
    assert n1.rows == n2.rows and n1.rows != _fly(mission, nav_noise=(0.01, 0.001, 0.002, 0.0005), nav_seed=4).rows


class _Stream:
    def __init__(self):
        self.text = ""

    def write(self, s):
        self.text += s

    def flush(self):
        pass

    def isatty(self):
        return False


def test_progress_lines_with_time_left_in_logs():
    s = _Stream()
    p = Progress(20, stream=s)
    assert p._bar is None
    for _ in range(20):
        p.update({"collided": False, "error": ""})
    p.close()
    lines = s.text.strip().splitlines()
    assert 10 <= len(lines) <= 20
    assert lines[0].startswith("campaign: 2/20 flights (10%)") and "left" in lines[0]
    assert lines[-1].startswith("campaign: 20/20 flights (100%)") and "about 0 s left, collided 0, errors 0" in lines[-1]
