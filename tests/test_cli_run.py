"""`qpmpc run` at the command line: exit codes, error lines, outputs (CONTRACT.md)."""

import json
import re
from pathlib import Path

from sim.cli import main

ROOT = Path(__file__).resolve().parent.parent
MISSION = ROOT / "missions" / "gateway.yaml"
LINE = re.compile(r"^error: .+: .+: .+$")


def test_short_run_writes_the_outputs(tmp_path, capsys):
    out = tmp_path / "run"
    rc = main(["run", str(MISSION), "--mode", "flyby", "--max-time", "3", "--out", str(out)])
    assert rc == 0
    s = json.loads((out / "summary.json").read_text())
    assert s["mode"] == "flyby" and s["completed"] is False and s["sim_time_s"] <= 3.0
    rows = (out / "trajectory.csv").read_text().splitlines()
    assert len(rows) == 1 + 31  # header, t = 0.0 .. 3.0
    assert (out / "events.json").exists()
    assert "results in" in capsys.readouterr().out


def test_invalid_mission_exits_2_and_writes_nothing(tmp_path, capsys):
    bad = tmp_path / "bad.yaml"
    bad.write_text(MISSION.read_text().replace("mode: linger", "mode: sideways"))
    out = tmp_path / "out"
    rc = main(["run", str(bad), "--out", str(out)])
    err = capsys.readouterr().err.strip().splitlines()
    assert rc == 2
    assert err and all(LINE.match(line) for line in err), err
    assert "mode" in err[0]
    assert not out.exists()


def test_bad_fault_options_exit_2(tmp_path, capsys):
    out = tmp_path / "out"
    rc = main(["run", str(MISSION), "--fail", "0,12,x", "--fail-at", "-1", "--out", str(out)])
    err = capsys.readouterr().err.strip().splitlines()
    assert rc == 2
    assert len(err) == 3 and all(LINE.match(line) for line in err), err
    assert not out.exists()


def test_missing_mission_exits_2(tmp_path, capsys):
    rc = main(["run", str(tmp_path / "nope.yaml")])
    err = capsys.readouterr().err.strip().splitlines()
    assert rc == 2 and all(LINE.match(line) for line in err)
