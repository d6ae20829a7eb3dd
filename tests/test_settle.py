"""A latched flight flies on past its time limit until the hold keeps it at rest (``--settle``).

A campaign's fault-safety window (onset + 45 s) used to end a triggered flight wherever it was:
still braking or turning, it was counted "triggered, not held", and flown on, four of them later
touched the station or entered a keep-out (docs/safety.md, "what the census window hides").
``FlightConfig.settle`` (``qpmpc run --settle S``, a campaign's ``faults.settle_s``) flies a
latched flight that is not yet held at rest on, at most S seconds, until it is.
"""

import numpy as np
import pytest

from sim.campaign.draws import Dispersions, Sampler
from sim.campaign.flights import Job, command, flight_config
from sim.flight import HOLD_END_S, FlightConfig, fly


def _end(res):
    last = res.rows[-1]
    return float(last[0]), last[res.columns.index("state")], float(np.linalg.norm(np.array(last[8:11], float)))


@pytest.fixture(scope="module")
def four_off(reference_mission):
    """0, 2, 7, 9 stuck off from the start (the paper's case), held without recovery: the
    monitor latches at about 30 s; a limit of 31 s ends the flight while it still brakes."""
    def f(settle):
        return fly(reference_mission, FlightConfig(mode="flyby", fail=(0, 2, 7, 9), monitor=True, recovery=False,
                                                   max_time=31.0, settle=settle, timing=False))
    return f(0.0), f(120.0)


def test_without_settle_a_latched_flight_ends_at_its_limit_still_moving(four_off):
    res, _ = four_off
    assert res.summary["monitor"]["triggered"]
    t, state, speed = _end(res)
    assert t <= 31.0 + 1e-9 and not (state == "hold" and speed < 0.01)


def test_with_settle_it_flies_on_until_held_at_rest(four_off):
    short, res = four_off
    t, state, speed = _end(res)
    assert 31.0 < t < 31.0 + 120.0  # ended by the hold, not by the settle limit
    assert state == "hold" and speed < 0.01
    speeds = np.linalg.norm(np.array([r[8:11] for r in res.rows], float), axis=1)
    states = [r[res.columns.index("state")] for r in res.rows]
    held = [s == "hold" and v < 0.01 for s, v in zip(states, speeds)]
    k = len(held) - 1
    while k > 0 and held[k - 1]:
        k -= 1
    assert t - float(res.rows[k][0]) >= HOLD_END_S - 0.1 - 1e-9  # the last HOLD_END_S at rest
    # the same flight up to the old limit: settling changes nothing before it
    n = len(short.rows)
    assert [r[:14] for r in res.rows[:n]] == [r[:14] for r in short.rows]
    assert not res.summary["collided"] and res.summary["keepout_violation_m"] == 0.0


def test_settle_does_not_lengthen_a_flight_that_never_latched(reference_mission):
    res = fly(reference_mission, FlightConfig(mode="flyby", monitor=True, max_time=3.0, settle=60.0, timing=False))
    assert not res.summary["monitor"]["triggered"]
    assert _end(res)[0] <= 3.0 + 1e-9


def test_a_campaigns_settle_reaches_the_monitor_on_flights_and_their_commands():
    spec = Dispersions.model_validate({"faults": {"after_onset_s": 45.0, "settle_s": 90.0}})
    d = Sampler(spec, 3, 4, 12).draw(1)
    assert d.settle_s == 90.0
    on = Job(2, True, d, 3, "")
    off = Job(3, False, d, 3, "")
    assert flight_config(on).settle == 90.0 and flight_config(off).settle == 0.0
    cmd_on = command("m.yaml", "flyby", d, True, 3, None, "out").split()
    assert cmd_on[cmd_on.index("--settle") + 1] == "90.0"
    assert "--settle" not in command("m.yaml", "flyby", d, False, 3, None, "out").split()
    # without the key: no settling (the censuses flown so far)
    d0 = Sampler(Dispersions.model_validate({}), 3, 4, 12).draw(1)
    assert d0.settle_s == 0.0 and "--settle" not in command("m.yaml", "flyby", d0, True, 3, None, "out").split()


def test_a_negative_settle_is_refused():
    with pytest.raises(ValueError):
        Dispersions.model_validate({"faults": {"settle_s": -1.0}})


@pytest.mark.parametrize("value, problem", [(".nan", "finite"), ("-3", "greater than or equal to 0"),
                                            ("1.0e5", "less than or equal to")])
def test_a_bad_settle_in_a_dispersions_file_names_the_file_and_field(tmp_path, value, problem):
    from sim.campaign.draws import load_dispersions
    from sim.files import InputError

    p = tmp_path / "d.yaml"
    p.write_text(f"faults:\n  settle_s: {value}\n")
    with pytest.raises(InputError) as exc:
        load_dispersions(p)
    msg = str(exc.value)
    assert str(p) in msg and "faults.settle_s" in msg and problem in msg
