"""``qpmpc bench`` (sim/bench.py): writes bench.json with the contract's keys from converged runs."""

from __future__ import annotations

import json
import shutil
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from sim import bench

REPO = Path(__file__).resolve().parents[1]
CONTRACT_KEYS = ("horizon", "solver", "n_keepouts", "step_ms_p50", "step_ms_p99", "solve_ms_p50", "steps")


def qpmpc_exe() -> list[str]:
    exe = Path(sys.executable).with_name("qpmpc")
    if exe.exists():
        return [str(exe)]
    found = shutil.which("qpmpc")
    return [found] if found else [sys.executable, "-m", "sim.cli"]


def test_qpmpc_bench_writes_the_contract_rows(tmp_path):
    out = tmp_path / "tmp"
    p = subprocess.run(qpmpc_exe() + ["bench", "--horizons", "10,20", "--steps", "20", "--out", str(out)],
                       cwd=tmp_path, capture_output=True, text=True, timeout=300)
    assert p.returncode == 0, p.stderr
    rows = json.loads((out / "bench.json").read_text())
    assert isinstance(rows, list) and rows
    for r in rows:
        for k in CONTRACT_KEYS:
            assert k in r, k
        assert r["converged"] == 1.0, r
        assert r["qp_failures"] == 0
        assert r["steps"] == 20
        assert r["class"] in ("linger-nominal", "corridor-8-keepouts", "flyby-nominal") and r["step_ms_max"] >= r["step_ms_p99"]
        assert r["solver"] == "osqp"
        assert isinstance(r["horizon"], int) and isinstance(r["n_keepouts"], int) and isinstance(r["steps"], int)
        assert 0 < r["solve_ms_p50"] <= r["step_ms_p50"] <= r["step_ms_p99"]
        assert np.isfinite(r["linearize_ms_p50"]) and np.isfinite(r["build_ms_p50"])
        assert r["outside_solve_ms_p50"] > 0 and r["iterations_p50"] > 0
        m = r["machine"]
        assert m["cpu_count"] >= 1 and m["numpy"] and m["osqp"] and m["platform"]
    ref = [r for r in rows if r["config"] == "reference"]
    assert sorted(r["horizon"] for r in ref) == [10, 20]
    assert all(r["mission"] == "gateway-inspection" for r in ref)
    assert ref[0]["step_ratio"] == 1.0 and ref[1]["step_ratio"] > 0
    # the dedicated case: horizon 20, at least 8 keep-outs truly within reach on every timed step,
    # 8 rows in the QP, tube on
    (cor,) = [r for r in rows if r["config"] == bench.CORRIDOR_CONFIG]
    assert cor["horizon"] == 20 and cor["n_keepouts"] == 8 and cor["n_keepouts_in_reach_min"] >= 8 and cor["tube"]
    md = (out / "bench.md").read_text()
    assert "| reference | osqp | 10 |" in md and bench.CORRIDOR_CONFIG in md
    assert "ratios reference/osqp" in p.stdout
    if bench.monitor_factory() is not None:
        assert all(r.get("monitor_ms_p50") is not None and r["monitor_ms_p50"] > 0 for r in rows), \
            [r.get("monitor_error") for r in rows]
        # the flight flown again with the monitor between the steps is timed too
        assert all(r["step_ms_p50_monitor_interleaved"] > 0 and r["step_ms_p99_monitor_interleaved"]
                   >= r["step_ms_p50_monitor_interleaved"] for r in rows)
        assert "monitor between steps" in md


@pytest.mark.parametrize("argv, fragment", [
    (["--horizons", "10,x"], "--horizons: 'x' is not an integer"),
    (["--horizons", "1"], "--horizons: 1 is outside"),
    (["--solvers", "gurobi"], "unknown solver 'gurobi'"),
    (["--steps", "0"], "--steps: must be an integer >= 1"),
    (["--mission", "no/such/mission.yaml"], "no such file"),
])
def test_bad_options_exit_2_without_output(tmp_path, capsys, argv, fragment):
    from sim.cli import main

    out = tmp_path / "o"
    assert main(["bench", "--out", str(out)] + argv) == 2
    err = capsys.readouterr().err
    assert fragment in err and "Traceback" not in err
    assert not out.exists()


def test_mission_resolution(tmp_path, monkeypatch):
    monkeypatch.chdir(tmp_path)
    path, label = bench.resolve_mission_path(None)
    assert path == REPO / bench.DEFAULT_MISSION
    # outside the repository and without the file: the built-in copy of the reference mission
    monkeypatch.setattr(bench, "REPO", tmp_path / "nowhere")
    m, label = bench.load_bench_mission(None)
    assert label.startswith("builtin:")
    from sim.files import load_mission

    ref = load_mission(REPO / bench.DEFAULT_MISSION)
    np.testing.assert_array_equal(m.positions, ref.positions)
    assert [p.t for p in m.points] == [p.t for p in ref.points] and m.limits == ref.limits
    assert len(m.station.bodies) == len(ref.station.bodies)


def test_corridor_mission_has_eight_keepouts_in_reach_along_the_route(ref_vehicle):
    m = bench.corridor_mission(ref_vehicle)
    from qpmpc.geometry import EllipsoidSet

    ell = EllipsoidSet.from_ellipsoids(m.station.keep_outs)
    xs = np.linspace(0.0, 12.0, 49)
    counts = [bench.ellipsoids_in_reach(ell, np.array([[x, 0.0, 0.0]]), 3.0) for x in xs]
    assert min(counts) >= 8 and max(counts) <= 12
    # the route and the keep-in tube stay clear of every keep-out
    P = np.c_[xs, np.zeros((len(xs), 2))]
    assert ell.level(P).min() > 1.0
    d = np.linalg.norm(ell.centers[:, 1:], axis=1) - ell.semi_axes[:, 0]
    assert d.min() > 1.0


def test_ellipsoids_in_reach_counts_exact_distances():
    from qpmpc.geometry import EllipsoidSet

    ell = EllipsoidSet(np.array([[0.0, 0, 0], [5.0, 0, 0]]), np.repeat(np.eye(3)[None], 2, 0),
                       np.array([[1.0, 1.0, 1.0], [0.5, 0.5, 4.0]]))
    p = np.array([[2.9, 0.0, 0.0]])
    assert bench.ellipsoids_in_reach(ell, p, 1.8) == 1       # 1.9 m and 1.6 m: only the second
    assert bench.ellipsoids_in_reach(ell, p, 1.95) == 2
    assert bench.ellipsoids_in_reach(ell, p, 1.5) == 0
