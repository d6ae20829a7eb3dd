"""`qpmpc run` writes the flight's figures beside its results, and records what the report needs."""

from __future__ import annotations

import json
import subprocess
import sys

from conftest import REFERENCE_MISSION, REPO

from sim.figures import FIGURES


def _run(*args):
    return subprocess.run([sys.executable, "-m", "sim.cli", "run", str(REFERENCE_MISSION), "--mode", "flyby",
                           "--max-time", "3", *args], cwd=REPO, capture_output=True, text=True, timeout=600)


def test_run_writes_its_figures_and_the_mission_file(tmp_path):
    out = tmp_path / "flight"
    r = _run("--out", str(out), "--seed", "3")
    assert r.returncode == 0, r.stderr
    for name in FIGURES:
        png = out / name
        assert png.is_file() and png.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n", name
    s = json.loads((out / "summary.json").read_text())
    assert s["mission_file"] == str(REFERENCE_MISSION.resolve()) and s["seed"] == 3
    assert not list(tmp_path.glob(".flight.partial-*"))  # the temporary folder was moved into place


def test_no_figures_writes_only_the_results(tmp_path):
    out = tmp_path / "flight"
    r = _run("--out", str(out), "--no-figures")
    assert r.returncode == 0, r.stderr
    assert sorted(p.name for p in out.iterdir()) == ["events.json", "summary.json", "trajectory.csv"]


def test_summary_reports_what_the_vehicle_identified(tmp_path):
    # thruster 0 stuck off from t = 0 and not told: the identification names it (contract key fault_estimate)
    out = tmp_path / "flight"
    r = _run("--out", str(out), "--fail", "0", "--no-figures", "--max-time", "8")
    assert r.returncode == 0, r.stderr
    s = json.loads((out / "summary.json").read_text())
    assert s["fault_estimate"] == {"0": "off"}, s["fault_estimate"]
