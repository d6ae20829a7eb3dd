"""A small seeded campaign (CI): determinism of the fault draws, outputs, and the safety claim."""

import csv
import json
from pathlib import Path


import sim.campaign as campaign
from sim.cli import main

ROOT = Path(__file__).resolve().parent.parent
MISSION = ROOT / "missions" / "gateway.yaml"


def test_fault_draws_are_seeded_and_well_formed():
    a = [campaign.draw_fault(7, i, 12) for i in range(50)]
    b = [campaign.draw_fault(7, i, 12) for i in range(50)]
    assert a == b
    assert a != [campaign.draw_fault(8, i, 12) for i in range(50)]
    for f in a:
        assert f["kind"] in ("off", "on")
        assert 1 <= len(f["thrusters"]) <= (4 if f["kind"] == "off" else 2)
        assert len(set(f["thrusters"])) == len(f["thrusters"]) and all(0 <= j < 12 for j in f["thrusters"])
        assert campaign.ONSET_MIN_S <= f["onset"] <= campaign.ONSET_MAX_S
    kinds = [f["kind"] for f in a]
    assert 0 < kinds.count("on") < len(kinds)


def test_small_campaign(tmp_path, monkeypatch, capsys):
    # short flights for CI: early onsets, 20 s after them (the module globals reach the forked worker)
    monkeypatch.setattr(campaign, "ONSET_MIN_S", 3.0)
    monkeypatch.setattr(campaign, "ONSET_MAX_S", 8.0)
    monkeypatch.setattr(campaign, "AFTER_ONSET_S", 20.0)
    out = tmp_path / "camp"
    rc = main(["campaign", str(MISSION), "--runs", "2", "--seed", "11", "--workers", "2", "--mode", "flyby", "--out", str(out)])
    assert rc == 0
    rows = list(csv.DictReader(open(out / "campaign.csv")))
    assert len(rows) == 4
    assert {r["monitor"] for r in rows} == {"True", "False"}
    summary = json.loads((out / "campaign.json").read_text())
    assert [s["monitor"] for s in summary] == [True, False]
    for s in summary:
        assert set(s) >= {"runs", "completed", "held", "collided", "keepout_violations", "monitor", "seed"}
        assert s["runs"] == 2 and s["seed"] == 11
        assert s["stoppable"] + s["unstoppable"] == s["runs"]
    on = summary[0]
    assert on["collided_stoppable"] == 0 and on["keepout_violations_stoppable"] == 0
    # the same seed gives the same flights (paired): faults identical for monitor on and off
    by_flight = {}
    for r in rows:
        by_flight.setdefault(r["flight"], set()).add((r["thrusters"], r["onset_s"], r["kind"]))
    assert all(len(v) == 1 for v in by_flight.values())


def test_campaign_rejects_bad_counts(capsys):
    assert main(["campaign", str(MISSION), "--runs", "0"]) == 2
    assert "--runs" in capsys.readouterr().err
