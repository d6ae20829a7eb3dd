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


# ---- issue 9: the command line as a careless or hostile user would drive it ---------------------

import os  # noqa: E402
import signal  # noqa: E402
import subprocess  # noqa: E402
import sys  # noqa: E402
import time  # noqa: E402

import numpy as np  # noqa: E402
import pytest  # noqa: E402

import sim.flight as flight  # noqa: E402
from _helpers import sigint_as_terminal  # noqa: E402

OUT_ERROR = re.compile(r"^error: \(command line\): --out: .+$")


def _no_flight(monkeypatch):
    def fly(*a, **k):
        raise AssertionError("the flight must not start for an unusable --out")
    monkeypatch.setattr(flight, "fly", fly)


@pytest.mark.parametrize("kind", ["proc", "devnull", "file", "under_file", "empty"])
def test_unusable_out_is_refused_before_flying(tmp_path, capsys, monkeypatch, kind):
    _no_flight(monkeypatch)
    a_file = tmp_path / "a_file"
    a_file.write_text("not a folder")
    out = {"proc": "/proc/x", "devnull": "/dev/null", "file": str(a_file), "under_file": str(a_file / "x"),
           "empty": ""}[kind]
    rc = main(["run", str(MISSION), "--max-time", "1", "--out", out])
    err = capsys.readouterr().err.strip().splitlines()
    assert rc == 2
    assert len(err) == 1 and OUT_ERROR.match(err[0]), err
    assert a_file.read_text() == "not a folder"


def test_an_earlier_run_is_never_overwritten(tmp_path, capsys, monkeypatch):
    _no_flight(monkeypatch)
    out = tmp_path / "run"
    out.mkdir()
    (out / "summary.json").write_text('{"old": true}')
    rc = main(["run", str(MISSION), "--max-time", "1", "--out", str(out)])
    err = capsys.readouterr().err.strip().splitlines()
    assert rc == 2 and len(err) == 1 and OUT_ERROR.match(err[0]) and "never overwritten" in err[0]
    assert (out / "summary.json").read_text() == '{"old": true}'


def test_default_out_goes_to_a_fresh_folder_and_says_where(tmp_path, capsys, monkeypatch):
    monkeypatch.chdir(tmp_path)
    old = tmp_path / "runs" / "gateway-inspection"
    old.mkdir(parents=True)
    (old / "summary.json").write_text('{"old": true}')
    rc = main(["run", str(MISSION), "--max-time", "0.5"])
    out = capsys.readouterr().out
    assert rc == 0
    assert (old / "summary.json").read_text() == '{"old": true}'
    fresh = tmp_path / "runs" / "gateway-inspection-2"
    assert json.loads((fresh / "summary.json").read_text())["interrupted"] is False
    assert "runs/gateway-inspection-2" in out and "never overwritten" in out
    # nothing else left beside them (no temporary folders)
    assert sorted(p.name for p in (tmp_path / "runs").iterdir()) == ["gateway-inspection", "gateway-inspection-2"]


@pytest.mark.parametrize("argv, flag", [
    (["--seed", "-5"], "--seed"),
    (["--fail-at", "3"], "--fail-at"),                                  # no --fail
    (["--fail", "1", "--fail-at", "30", "--max-time", "5"], "--fail-at"),  # after the run's end
    (["--fail", "1", "--fail-at", "1e6"], "--fail-at"),                 # after the default time limit
    (["--fail", "1", "--fail-scale", "0.5"], "--fail-scale"),           # without --fail-kind scale
    (["--fail", "1", "--fail-kind", "scale"], "--fail-kind"),           # without --fail-scale
    (["--fail", "1", "--fail-kind", "scale", "--fail-scale", "-1"], "--fail-scale"),
    (["--fail", "1", "--fail-kind", "on", "--tell-controller"], "--tell-controller"),
    (["--tell-controller"], "--tell-controller"),
    (["--rate", "0.5"], "--rate"),
    (["--settle", "-1"], "--settle"),
    (["--settle", "nan"], "--settle"),
])
def test_bad_run_options_exit_2_with_the_error_line(tmp_path, capsys, monkeypatch, argv, flag):
    _no_flight(monkeypatch)
    out = tmp_path / "out"
    rc = main(["run", str(MISSION), "--out", str(out), *argv])
    err = capsys.readouterr().err.strip().splitlines()
    assert rc == 2
    assert len(err) == 1 and err[0].startswith(f"error: (command line): {flag}: "), err
    assert not out.exists()


def test_no_timing_gives_byte_identical_files(tmp_path, capsys):
    outs = [tmp_path / "a", tmp_path / "b"]
    for o in outs:
        assert main(["run", str(MISSION), "--max-time", "2", "--no-timing", "--out", str(o)]) == 0
    for name in ("trajectory.csv", "summary.json", "events.json"):
        assert (outs[0] / name).read_bytes() == (outs[1] / name).read_bytes(), name
    rows = (outs[0] / "trajectory.csv").read_text().splitlines()
    col = rows[0].split(",").index("step_ms")
    assert {r.split(",")[col] for r in rows[1:]} == {"0"}
    s = json.loads((outs[0] / "summary.json").read_text())
    assert s["timing"] is False and s["step_ms"] == {"p50": None, "p99": None, "max": None}
    # with timing (the default) the column holds the wall time of each step
    assert main(["run", str(MISSION), "--max-time", "1", "--out", str(tmp_path / "c")]) == 0
    rows = (tmp_path / "c" / "trajectory.csv").read_text().splitlines()
    assert all(float(r.split(",")[col]) > 0 for r in rows[1:])


@pytest.mark.parametrize("rate, max_time", [(1.0, 6.0), (200.0, 1.0)])
def test_the_whole_rate_range_flies(tmp_path, capsys, rate, max_time):
    out = tmp_path / "out"
    assert main(["run", str(MISSION), "--rate", str(rate), "--max-time", str(max_time), "--out", str(out)]) == 0
    s = json.loads((out / "summary.json").read_text())
    assert s["control_rate_hz"] == rate and not s["monitor"]["triggered"]
    rows = (out / "trajectory.csv").read_text().splitlines()
    hdr = rows[0].split(",")
    last = dict(zip(hdr, rows[-1].split(",")))
    # the vehicle left the first point along the first leg (the linger reference accelerates at 0.03 m/s^2)
    from sim.files import load_mission

    m = load_mission(MISSION)
    d = (m.points[1].r - m.points[0].r) / np.linalg.norm(m.points[1].r - m.points[0].r)
    v = np.array([float(last[k]) for k in ("vx", "vy", "vz")])
    assert float(v @ d) > 0.3 * 0.03 * (max_time - 1.0 / rate)


def test_tell_controller_reaches_the_controller(tmp_path, capsys, monkeypatch):
    told = []
    from qpmpc.mpc import LingerMPC

    orig = LingerMPC.set_health

    def spy(self, healthy):
        told.append(np.asarray(healthy, bool).copy())
        return orig(self, healthy)

    monkeypatch.setattr(LingerMPC, "set_health", spy)
    out = tmp_path / "out"
    rc = main(["run", str(MISSION), "--fail", "1,4", "--fail-at", "0.5", "--tell-controller", "--max-time", "1",
               "--out", str(out)])
    assert rc == 0
    assert len(told) == 1 and np.flatnonzero(~told[0]).tolist() == [1, 4]
    s = json.loads((out / "summary.json").read_text())
    assert s["controller_told"] is True and s["failed_thrusters"] == [1, 4]


def test_scale_fault_scales_the_failed_thrusters(tmp_path, capsys):
    out = tmp_path / "out"
    rc = main(["run", str(MISSION), "--fail", "0,1,2,3,4,5,6,7,8,9,10,11", "--fail-kind", "scale", "--fail-scale", "0.5",
               "--no-monitor", "--max-time", "1", "--out", str(out)])
    assert rc == 0
    s = json.loads((out / "summary.json").read_text())
    assert s["fail_kind"] == "scale" and s["fail_scale"] == 0.5
    rows = (out / "trajectory.csv").read_text().splitlines()
    hdr = rows[0].split(",")
    f = np.array([[float(dict(zip(hdr, r.split(",")))[f"f{i}"]) for i in range(12)] for r in rows[1:]])
    assert f.max() <= 0.5 * 0.5 + 1e-9  # f_max 0.5 N, halved
    assert f.max() > 0.1  # the controller still commands (and gets) thrust


# ---- interrupts -------------------------------------------------------------------------------------

def test_keyboard_interrupt_inside_a_step_exits_130_and_writes_nothing(tmp_path, capsys, monkeypatch):
    from qpmpc.mpc import LingerMPC

    orig = LingerMPC.step

    def step(self, x, t):
        if t >= 1.0:
            raise KeyboardInterrupt
        return orig(self, x, t)

    monkeypatch.setattr(LingerMPC, "step", step)
    out = tmp_path / "out"
    rc = main(["run", str(MISSION), "--max-time", "5", "--out", str(out)])
    assert rc == 130
    assert "interrupted" in capsys.readouterr().err
    assert list(tmp_path.iterdir()) == []  # no output, no temporary folder


def test_a_solver_that_caught_the_interrupt_is_not_a_fault(tmp_path, capsys, monkeypatch):
    """OSQP catches SIGINT itself and returns "interrupted": still an interrupt, never a QP fault."""
    from dataclasses import replace

    from qpmpc.mpc import LingerMPC
    from qpmpc.plan import SolveStatus

    orig = LingerMPC.step

    def step(self, x, t):
        out = orig(self, x, t)
        if t >= 1.0:
            res = replace(out.info.result, status=SolveStatus.ERROR, message="Solver interrupted")
            out = replace(out, info=replace(out.info, result=res))
        return out

    monkeypatch.setattr(LingerMPC, "step", step)
    out = tmp_path / "out"
    assert main(["run", str(MISSION), "--max-time", "5", "--out", str(out)]) == 130
    assert not out.exists()


def _interrupt_at(tmp_path, delay):
    out = tmp_path / f"out-{delay}"
    env = dict(os.environ, PYTHONUNBUFFERED="1")
    p = subprocess.Popen([sys.executable, "-m", "sim.cli", "run", str(MISSION), "--out", str(out)],
                         cwd=ROOT, env=env, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True,
                         preexec_fn=sigint_as_terminal)
    time.sleep(delay)
    p.send_signal(signal.SIGINT)
    stdout, stderr = p.communicate(timeout=60)
    return p.returncode, out, stdout, stderr


@pytest.mark.parametrize("delay", [0.3, 2.5, 5.0])
def test_sigint_at_any_moment_exits_130_and_leaves_no_finished_flight(tmp_path, delay):
    """`timeout --preserve-status -s INT 5 qpmpc run missions/gateway.yaml` (the issue's repro), at a few
    moments: during start-up, while loading and early in the flight, and mid-flight."""
    rc, out, stdout, stderr = _interrupt_at(tmp_path, delay)
    # 130 from sim.cli; an interrupt before sim.cli runs (interpreter start-up) ends the process
    # by SIGINT itself, which a shell also reports as 130
    assert rc in (130, -signal.SIGINT), (rc, stdout, stderr)
    assert "results in" not in stdout
    assert "qp_invalid" not in stdout + stderr
    if out.exists():  # allowed only as a summary that says it was interrupted
        assert json.loads((out / "summary.json").read_text())["interrupted"] is True
    assert [p.name for p in tmp_path.iterdir() if p.name.startswith(".")] == []


def test_a_ctrl_c_inside_the_monitors_fcl_callback_still_stops_the_run(tmp_path):
    """A SIGINT that arrives while python-fcl calls back into Python (the monitor's clearance
    query) raised KeyboardInterrupt inside the callback, where fcl printed and dropped it: the
    flight ran on to its end and exited 0 (the fresh-clone run of test_sigint_at_any_moment, 5 s).
    The signal is now held through each step and raised between steps: exit 130, nothing written."""
    out = tmp_path / "out"
    code = (
        "import os, signal, sys\n"
        "import safety.world as W\n"
        "orig = W.FclWorld._pair\n"
        "calls = [0]\n"
        "def pair(self, a, b):\n"
        "    calls[0] += 1\n"
        "    if calls[0] == 200:\n"
        "        os.kill(os.getpid(), signal.SIGINT)\n"
        "    return orig(self, a, b)\n"
        "W.FclWorld._pair = pair\n"
        "from sim.cli import main\n"
        f"sys.exit(main(['run', {str(MISSION)!r}, '--max-time', '20', '--no-figures', '--out', {str(out)!r}]))\n")
    p = subprocess.run([sys.executable, "-c", code], cwd=ROOT, capture_output=True, text=True, timeout=300,
                       preexec_fn=sigint_as_terminal)
    assert p.returncode == 130, (p.returncode, p.stdout[-500:], p.stderr[-2000:])
    assert "results in" not in p.stdout and "interrupted" in p.stderr
    assert not out.exists()


def test_plant_divergence_exits_1_saying_so(tmp_path, capsys, monkeypatch):
    monkeypatch.chdir(tmp_path)  # MuJoCo logs its warning to MUJOCO_LOG.TXT in the working folder
    from sim.plant import Plant

    orig = Plant.advance

    def advance(self):
        if self.t >= 1.0:
            self.data.qvel[0] = 1e300  # what mass: 1e-300 or a runaway integration gives
        return orig(self)

    monkeypatch.setattr(Plant, "advance", advance)
    out = tmp_path / "out"
    rc = main(["run", str(MISSION), "--max-time", "5", "--out", str(out)])
    err = capsys.readouterr().err
    assert rc == 1
    assert "diverged" in err and "QVEL" in err and "collided" not in err
    assert not out.exists()


def test_summary_reports_the_propellant_left(tmp_path, capsys):
    """The built-in default vehicle carries 0.5 kg (CONTRACT.md Additions): what is left is the
    tank less what the impulse burned."""
    out = tmp_path / "out"
    assert main(["run", str(MISSION), "--max-time", "2", "--out", str(out)]) == 0
    s = json.loads((out / "summary.json").read_text())
    assert s["propellant_kg"] > 0
    assert s["propellant_left_kg"] == pytest.approx(0.5 - s["propellant_kg"], abs=1e-12)
    assert s["propellant_empty_at_s"] is None
