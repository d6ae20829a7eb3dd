"""The tank gauge against the monitor's propellant count (safety/tank.py, sim/plant.py).

An opposite pair stuck on (0 and 2 of the default vehicle) cancels in force and torque: no
residual sees it, the count misses its 1 N, and before the gauge the tank ran dry in flight
(issue 12's recovery campaign at dde25dc, rows 270, 368, 388)."""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest

from qpmpc.builders import reference_vehicle
from qpmpc.station import Body, Box, Station, enclosing_ellipsoid
from qpmpc.vehicle import G0
from safety import margins as mg
from safety.monitor import Monitor, propellant_reserve_kg
from safety.tank import PropellantBalance
from sim.flight import FlightConfig, fly
from sim.plant import DEFAULT_TANK_GAUGE, Plant

TANK = 0.5
ISP = 40.0
KG_PER_NS = 1.0 / (ISP * G0)
DT = 0.1
ID = np.array([0, 0, 0, 1.0])


@pytest.fixture(scope="module")
def veh():
    return dataclasses.replace(reference_vehicle(), propellant_mass=TANK, camera=None)


@pytest.fixture(scope="module")
def station():
    box = Box(np.array([0.2, 6.0, 6.0]))
    c = np.array([8.0, 0.0, 0.0])
    return Station("wall", (Body("wall", box, c, ID, enclosing_ellipsoid(box, c, ID, 0.3)),))


X_REST = np.r_[0.0, 0.0, 0.0, ID, np.zeros(6)]


def _readings(flow_N, *, n=3000, bias=0.0025, noise=0.001, seed=3, hidden=lambda t: 0.0):
    """Gauge readings of a tank burning ``flow_N`` counted plus ``hidden(t)`` [N] not counted."""
    rng = np.random.default_rng(seed)
    b = bias * rng.standard_normal()
    left, counted = TANK, 0.0
    for k in range(n):
        t = k * DT
        left -= (flow_N + hidden(t)) * DT * KG_PER_NS
        counted += flow_N * DT * KG_PER_NS
        yield t, left + b + noise * rng.standard_normal(), counted, left


@pytest.mark.parametrize("seed", range(5))
def test_a_counted_burn_never_raises_the_alarm_whatever_the_bias(seed):
    """5 flights of 300 s at a counted 0.2 N, biases drawn at 0.5 % and a 3x larger one: the
    gauge's constant error is not a leak."""
    for bias in (0.0025, 0.0075):
        bal = PropellantBalance(TANK, 0.0025, 0.001, DT)
        worst = -np.inf
        for t, r, c, _ in _readings(0.2, bias=bias, seed=seed):
            bal.update(t, r, c)
            assert not bal.alarm, (t, bal.unaccounted_kg, bal.threshold_kg)
            worst = max(worst, bal.unaccounted_kg if bal.unaccounted_kg is not None else -np.inf)
        assert worst < 0.5 * bal.threshold_kg  # far from the threshold, not just under it
        assert bal.rate_kg_s / KG_PER_NS < 0.05  # no flow invented [N]


def test_an_uncounted_pair_raises_the_alarm_within_seconds_and_its_flow_is_measured():
    """1 N from t = 20 s that the count misses: the alarm within 3 s of the onset, not before it,
    and the flow's slope within 5 % once 10 s of readings are in."""
    bal = PropellantBalance(TANK, 0.0025, 0.001, DT)
    first = None
    for t, r, c, _ in _readings(0.2, n=400, hidden=lambda t: 1.0 if t >= 20.0 else 0.0):
        bal.update(t, r, c)
        if bal.alarm and first is None:
            first = t
    assert first is not None and 20.0 < first <= 23.0
    assert bal.rate_kg_s / KG_PER_NS == pytest.approx(1.0, rel=0.05)


def test_a_slow_leak_below_the_noise_is_still_caught_as_it_adds_up():
    """0.02 N (a fiftieth of the pair): each window's change is below the noise, the sum is not."""
    bal = PropellantBalance(TANK, 0.0025, 0.001, DT)
    first = None
    for t, r, c, _ in _readings(0.1, n=3000, hidden=lambda t: 0.02):
        bal.update(t, r, c)
        if bal.alarm:
            first = t
            break
    expect = bal.threshold_kg / (0.02 * KG_PER_NS)  # when the sum reaches the threshold [s]
    assert first is not None and first <= 1.3 * expect + 2.0


def test_the_lower_bound_holds_the_truth_with_the_bias_at_three_sigma_and_rebaseline_accepts_the_flow():
    bal = PropellantBalance(TANK, 0.0025, 0.001, DT)
    for t, r, c, left in _readings(0.0, n=200, bias=0.0, noise=0.0, hidden=lambda t: 1.0):
        bal.update(t, r + 3.0 * 0.0025, c)  # a gauge reading high by three of its sigmas
    # at most the window's stated noise below the truth (nothing lags the draining tank)
    assert left - 3.0 * 2.0 * 0.001 / np.sqrt(bal.window) <= bal.lower_left_kg <= left + 1e-12
    assert bal.alarm
    bal.rebaseline()
    assert not bal.alarm  # what was unaccounted is accepted; a further loss is judged anew
    assert bal.rate_kg_s == 0.0  # the slope starts over


def test_bad_arguments_name_the_field():
    with pytest.raises(ValueError, match="noise_kg"):
        PropellantBalance(TANK, 0.001, float("nan"), DT)
    with pytest.raises(ValueError, match="dt"):
        PropellantBalance(TANK, 0.001, 0.001, 0.0)


def test_the_plant_gauge_reads_what_is_left_with_its_seeded_errors(veh, station):
    x0 = X_REST
    reads = []
    for _ in range(2):
        p = Plant(veh, station, seed=11)
        p.reset(x0)
        seq = []
        for _ in range(50):
            p.step(np.full(12, 0.5))
            seq.append((p.tank_reading_kg(), p.propellant_left_kg))
        reads.append(seq)
    assert reads[0] == reads[1]  # same seed, same readings
    err = np.array([r - left for r, left in reads[0]])
    assert np.std(err) == pytest.approx(DEFAULT_TANK_GAUGE[1] * TANK, rel=0.4)
    assert abs(np.mean(err)) <= 4 * DEFAULT_TANK_GAUGE[0] * TANK
    exact = Plant(veh, station, seed=11, gauge=(0.0, 0.0))
    exact.reset(x0)
    exact.step(np.full(12, 0.5))
    assert exact.tank_reading_kg() == exact.propellant_left_kg
    assert Plant(dataclasses.replace(veh, propellant_mass=None), station).tank_reading_kg() is None
    with pytest.raises(ValueError, match="gauge"):
        Plant(veh, station, gauge=(0.01, -1.0))


def test_the_monitor_budgets_a_measured_flow_in_the_bingo_reserve_and_counts_it_after_a_resume(veh, station):
    mon = Monitor(station, veh, DT, tank_gauge=(0.0, 0.0))
    x = X_REST
    u = np.zeros(12)
    left, t = TANK, 0.0
    reasons = set()
    for k in range(150):  # at rest, nothing commanded, 1 N leaving the tank
        t = k * DT
        v = mon.check(t, x, None, None, None if k == 0 else u, tank_kg=left)
        reasons |= set(v.figures.get("reasons", []))
        left -= 1.0 * DT * KG_PER_NS
    assert "propellant_unaccounted" in reasons and mon.latched
    assert mon.leak_N == pytest.approx(1.0, rel=0.02)
    base = propellant_reserve_kg(veh, mon.healthy_mask, mon.stuck_on_mask, 0.0)
    assert mon.propellant_reserve_kg(0.0) == pytest.approx(base + mon.leak_N * mg.BINGO_HOLD_S * KG_PER_NS, rel=1e-9)
    # the propellant estimate follows the gauge (the count saw nothing go)
    assert mon.propellant_left_kg == pytest.approx(left + 1.0 * DT * KG_PER_NS, abs=1e-9)
    assert mon.impulse_used_est_Ns == pytest.approx((TANK - left - DT * KG_PER_NS) / KG_PER_NS, rel=1e-6)
    mon.resume(t)
    assert mon.leak_accepted_N == pytest.approx(1.0, rel=0.02)
    for k in range(150, 300):  # the same flow, now counted: no new alarm
        t = k * DT
        v = mon.check(t, x, None, None, u, tank_kg=left)
        assert "propellant_unaccounted" not in v.figures.get("reasons", []), t
        left -= 1.0 * DT * KG_PER_NS
    assert mon.propellant_left_kg == pytest.approx(left, abs=0.003)


def test_readings_without_a_stated_gauge_are_ignored(veh, station):
    mon = Monitor(station, veh, DT)
    x = X_REST
    for k in range(60):
        mon.check(k * DT, x, None, None, None if k == 0 else np.zeros(12), tank_kg=0.0)
    assert mon.balance is None and not mon.latched and mon.propellant_left_kg == pytest.approx(TANK)


def test_a_known_thrust_scale_is_counted_as_burnt(veh, station):
    mon = Monitor(station, veh, DT)
    mon.known = {4: ("scale", 2.0)}
    u = np.zeros(12)
    u[4] = 0.3
    mon._count_propellant(u, 1.0)
    assert mon.impulse_used_Ns == pytest.approx(0.6)


def test_an_opposite_pair_stuck_on_in_flight_is_stopped_and_held_with_propellant_left():
    """Issue 12's campaign rows 270/368/388 on the reference flyby: 0 and 2 stuck on at 20 s, the
    monitor and recovery on. Before the gauge: no trigger, the tank ran dry in flight."""
    from sim.files import load_mission

    res = fly(load_mission("missions/gateway.yaml"), FlightConfig(mode="flyby", fail=(0, 2), fail_at=20.0,
                                                                   fail_kind="on", timing=False))
    s, mon = res.summary, res.summary["monitor"]
    assert mon["reason"] == "propellant_unaccounted" and 20.0 < mon["t_trigger_s"] <= 24.0
    assert not s["collided"] and s["keepout_violation_m"] == 0.0 and s["keepin_violation_m"] == 0.0
    assert s["propellant_empty_at_s"] is None and s["propellant_left_kg"] > 0.1
    held = [e for e in res.events if e.get("reason") == "recovery_held"]
    assert held and held[0]["figures"]["leak_N"] == pytest.approx(1.0, rel=0.1)


def test_a_leak_hidden_under_an_over_count_still_reaches_bingo(veh, station):
    """The fault that fools the balance: a thruster commanded but dead is counted as burnt (0.5 N
    over) while 0.4 N leaks, so the count's excess hides the leak from the alarm. The two fail
    apart: a count that hides a leak says more went than did, so the estimate (the smaller of the
    count's and the gauge's lower bound) is never above what the tank holds, and bingo fires with
    propellant left."""
    small = dataclasses.replace(veh, propellant_mass=0.05)
    mon = Monitor(station, small, DT, tank_gauge=(0.005, 0.002))
    rng = np.random.default_rng(9)
    bias = 0.005 * 0.05 * rng.standard_normal()
    u = np.zeros(12)
    u[4] = 0.5  # sent, never given (thruster 4 is dead in this plant)
    left, fired, seen = 0.05, None, set()
    for k in range(800):
        reading = left + bias + 0.002 * 0.05 * rng.standard_normal()
        v = mon.check(k * DT, X_REST, None, None, None if k == 0 else u, tank_kg=reading)
        seen |= set(v.figures.get("reasons", []))
        assert mon.propellant_left_kg <= left + 1e-9  # never more than the tank holds
        if "bingo" in v.figures.get("reasons", []) and fired is None:
            fired = left
        left = max(left - 0.4 * DT * KG_PER_NS, 0.0)
    assert "propellant_unaccounted" not in seen  # the alarm was fooled ...
    assert fired is not None and fired > 0.0  # ... bingo was not: it fired with propellant left
