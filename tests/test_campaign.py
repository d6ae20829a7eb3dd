"""Campaigns (CI): the draws, the dispersions file, the statistics, the rows; a small seeded campaign on
both engines (identical rows), its commands re-flown, an error row, and kill/interrupt then --resume."""

import csv
import json
import os
import shlex
import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest
from _helpers import sigint_as_terminal, write_yaml
from scipy.stats import binom

from sim import campaign
from sim.campaign import draws, output, statistics
from sim.campaign.flights import Job, fly_job
from sim.cli import main

ROOT = Path(__file__).resolve().parent.parent

STATION = {"name": "ball", "bodies": [{"name": "ball", "shape": "sphere", "center": [0.0, 0.0, 0.0],
                                       "q": [0.0, 0.0, 0.0, 1.0], "radius": 1.0}]}
MISSION = {"name": "two-point", "station": "station.yaml", "vehicle": "default", "mode": "linger",
           "inspection_points": [
               {"t": 0.0, "t_l": 0.0, "r": [3.0, 0.0, 0.0], "q": [0.0, 0.0, 0.0, 1.0], "r_in": 0.35},
               {"t": 12.0, "t_l": 2.0, "r": [3.0, 1.0, 0.0], "q": [0.0, 0.0, 0.0, 1.0], "r_in": 0.35}]}
# short flights: onset within 1-2 s, 4 s after it; a narrow tube (0.35 m) that faulty flights leave; every kind of fault and every dispersion
DISPERSIONS = {
    "sampling": "latin-hypercube",
    "faults": {"onset_s": {"dist": "uniform", "low": 1.0, "high": 2.0}, "after_onset_s": 4.0,
               "classes": [{"name": "stuck-off", "kind": "off", "count": [1, 2], "weight": 2},
                           {"name": "stuck-on", "kind": "on", "count": 1},
                           {"name": "weak", "kind": "scale", "count": 1,
                            "scale": {"dist": "uniform", "low": 0.2, "high": 0.8}, "weight": 0.5}]},
    "initial": {"position_m": {"dist": "normal", "sigma": 0.005}, "velocity_mps": {"dist": "normal", "sigma": 0.002},
                "attitude_rad": {"dist": "normal", "sigma": 0.01}},
    "model": {"mass_scale": {"dist": "uniform", "low": 0.98, "high": 1.02},
              "inertia_scale": {"dist": "uniform", "low": 0.95, "high": 1.05}},
    "navigation": {"noise": {"position_m": 0.002, "velocity_mps": 0.0005, "attitude_rad": 0.001, "rate_radps": 0.0002},
                   "bias": {"position_m": {"dist": "normal", "sigma": 0.005}}},
}
RUNS, SEED = 2, 11


@pytest.fixture(scope="module")
def files(tmp_path_factory):
    d = tmp_path_factory.mktemp("campaign-files")
    write_yaml(d, STATION, "station.yaml")
    return {"mission": write_yaml(d, MISSION, "mission.yaml"), "disp": write_yaml(d, DISPERSIONS, "disp.yaml"), "dir": d}


def _campaign(files, out, *extra):
    return main(["campaign", str(files["mission"]), "--runs", str(RUNS), "--seed", str(SEED),
                 "--dispersions", str(files["disp"]), "--out", str(out), *extra])


def _rows(out: Path):
    """campaign.csv as text rows, without the wall clock, the folder written as DIR."""
    with open(out / "campaign.csv", newline="") as f:
        rows = list(csv.DictReader(f))
    for r in rows:
        for c in output.WALL_CLOCK:
            r.pop(c)
        r["command"] = r["command"].replace(str(out.resolve()), "DIR")
    return rows


@pytest.fixture(scope="module")
def reference(files):
    """The reference campaign: local processes, 2 workers."""
    out = files["dir"] / "ref"
    assert _campaign(files, out, "--workers", "2") == 0
    return out


# --------------------------------------------------------------------------------------------
# draws and the dispersions file
# --------------------------------------------------------------------------------------------

def test_fault_draws_are_seeded_and_well_formed():
    a = [campaign.draw_fault(7, i, 12) for i in range(50)]
    assert a == [campaign.draw_fault(7, i, 12) for i in range(50)]
    assert a != [campaign.draw_fault(8, i, 12) for i in range(50)]
    for f in a:
        assert f["kind"] in ("off", "on")
        assert 1 <= len(f["thrusters"]) <= (4 if f["kind"] == "off" else 2)
        assert len(set(f["thrusters"])) == len(f["thrusters"]) and all(0 <= j < 12 for j in f["thrusters"])
        assert campaign.ONSET_MIN_S <= f["onset"] <= campaign.ONSET_MAX_S
    kinds = [f["kind"] for f in a]
    assert 0 < kinds.count("on") < len(kinds)
    # no dispersions file: the sampler gives exactly today's draws, nothing else dispersed
    s = draws.Sampler(None, 7, 50, 12)
    for i, f in enumerate(a):
        d = s.draw(i)
        assert (list(d.thrusters), d.kind, d.onset_s) == (f["thrusters"], f["kind"], f["onset"])
        assert d.max_time_s == f["onset"] + campaign.AFTER_ONSET_S and not d.dispersed


def test_latin_hypercube_covers_rare_classes_and_is_seeded():
    spec = draws.Dispersions.model_validate({
        "faults": {"classes": [{"name": "common", "kind": "off", "count": [1, 4], "weight": 100},
                               {"name": "rare", "kind": "on", "count": 1, "weight": 0.01},
                               {"name": "none", "kind": "none", "weight": 0.01}]},
        "initial": {"position_m": {"dist": "uniform", "low": -0.1, "high": 0.1}}})
    s = draws.Sampler(spec, 3, 20, 12)
    d = [s.draw(i) for i in range(20)]
    classes = [x.fault_class for x in d]
    assert classes.count("rare") == 1 and classes.count("none") == 1 and classes.count("common") == 18
    assert all(x.thrusters == () for x in d if x.kind == "none")
    # Latin hypercube: each of the 20 equal strata of the x position error holds exactly one flight
    strata = sorted(int((x.position_m[0] + 0.1) / 0.2 * 20) for x in d)
    assert strata == list(range(20))
    assert [x.flight for x in d] == list(range(20))
    assert d == [draws.Sampler(spec, 3, 20, 12).draw(i) for i in range(20)]
    assert d != [draws.Sampler(spec, 4, 20, 12).draw(i) for i in range(20)]
    assert draws.stratified_counts([2, 1, 0.5], 3) == [1, 1, 1]
    assert draws.stratified_counts([2, 1, 1], 10) == [4, 3, 3]
    # random sampling: a flight's draw does not depend on the campaign's size
    rnd = spec.model_copy(update={"sampling": "random"})
    assert draws.Sampler(rnd, 3, 5, 12).draw(4) == draws.Sampler(rnd, 3, 50, 12).draw(4)


def test_draw_file_round_trips_exactly(tmp_path, files):
    spec = draws.load_dispersions(files["disp"])
    d = draws.Sampler(spec, 5, 4, 12).draw(2)
    assert d.dispersed and any(d.nav_bias[:3]) and all(d.nav_noise)
    p = tmp_path / "draw.yaml"
    draws.write_draw_file(d, p)
    assert draws.read_draw_file(p) == d.flight_kwargs()


@pytest.mark.parametrize("doc, field, words", [
    ({"initial": {"position_m": {"dist": "normal", "sigma": 1.0}}}, "initial.position_m", "outside the accepted"),
    ({"model": {"mass_scale": {"dist": "beta"}}}, "model.mass_scale", "dist must be one of"),
    ({"faults": {"classes": [{"name": "w", "kind": "scale", "count": 1}]}}, "faults.classes[0]", "needs scale"),
    ({"faults": {"classes": [{"name": "x", "kind": "off", "count": 13}]}}, "faults.classes[0].count", "the vehicle has 12"),
    ({"navigation": {"noise": {"rate_radps": -0.1}}}, "navigation.noise.rate_radps", "outside the accepted"),
    ({"sampling": "sobol"}, "sampling", "latin-hypercube"),
    ({"speed": 1}, "speed", "unknown key"),
    ({"model": {"inertia_scale": {"dist": "uniform", "low": "a", "high": 1.0}}}, "model.inertia_scale.low", "number"),
])
def test_bad_dispersions_exit_2_with_the_field(tmp_path, files, capsys, doc, field, words):
    p = write_yaml(tmp_path, doc, "bad.yaml")
    out = tmp_path / "out"
    assert main(["campaign", str(files["mission"]), "--runs", "1", "--dispersions", str(p), "--out", str(out)]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert any(line.startswith(f"error: {p}: {field}: ") and words in line for line in err), err
    assert not out.exists()


# --------------------------------------------------------------------------------------------
# statistics and rows
# --------------------------------------------------------------------------------------------

@pytest.mark.parametrize("k, n", [(0, 1), (0, 1000), (1, 10), (3, 40), (9, 10)])
def test_clopper_pearson_upper_bound_is_exact(k, n):
    p = statistics.cp_upper(k, n)
    assert binom.cdf(k, n, p) == pytest.approx(0.05, abs=1e-9)
    if k == 0:
        assert p == pytest.approx(1 - 0.05 ** (1 / n), rel=1e-9)
    assert statistics.cp_upper(n, n) == 1.0 and statistics.cp_upper(0, 0) is None
    assert statistics.cp_upper(0, 1000) <= 0.003


def _row(**kw):
    base = {"error": "", "stoppable": True, "completed": True, "held": False, "triggered": False, "collided": False,
            "keepout_violation_m": 0.0, "keepin_violation_m": 0.0, "min_clearance_m": 1.0, "monitor": True,
            "fault_class": "a"}
    base.update(kw)
    return base


def test_statistics_keep_unstoppable_apart_and_count_errors_as_events():
    rows = [_row() for _ in range(7)] + [_row(stoppable=False, collided=True, completed=False, fault_class="b"),
                                         _row(error="RuntimeError: boom", stoppable=None, completed=None, collided=None,
                                              keepout_violation_m=None, keepin_violation_m=None, min_clearance_m=None),
                                         _row(keepin_violation_m=0.2, completed=False)]
    g = statistics.group_figures(rows)
    assert (g["runs"], g["flown"], g["errors"], g["stoppable"], g["unstoppable"]) == (10, 9, 1, 8, 1)
    assert (g["collided"], g["collided_stoppable"], g["collided_unstoppable"]) == (1, 0, 1)
    assert g["keepin_violations"] == 1 and g["completed"] == 7
    # the error is an event of the bound, and a member of the stoppable population (8 + 1)
    assert g["collided_p95_upper"] == pytest.approx(statistics.cp_upper(1, 9))
    assert g["keepin_violation_p95_upper"] == pytest.approx(statistics.cp_upper(2, 9))
    assert g["p95_upper"]["collided"] == pytest.approx(statistics.cp_upper(2, 10))
    s = statistics.summarize(rows, seed=1, runs=10)
    assert [x["monitor"] for x in s] == [True] and set(s[0]["by_class"]) == {"a", "b"}
    assert s[0]["by_class"]["b"]["collided_unstoppable"] == 1 and s[0]["interrupted"] is False


def test_rows_round_trip_and_a_cut_last_line_is_ignored(tmp_path):
    rows = []
    for i in range(3):
        r = {c: None for c in output.NAMES}
        r.update(index=i, flight=i // 2, seed=1, mode="linger", monitor=i % 2 == 0, fault_class="x", thrusters="1 2",
                 onset_s=0.1 + i / 3, kind="off", max_time_s=4.0, error="", command="qpmpc run 'a b'", wall_s=0.5,
                 completed=True, qp_failures=2, reason=None if i else "residual, then hold")
        rows.append(r)
    p = tmp_path / "campaign.csv"
    w = output.RowWriter(p)
    for r in rows:
        w.append(r)
    w.close()
    back = output.read_rows(p)
    assert back == rows
    with open(p, "a") as f:
        f.write(output.format_row(rows[0] | {"index": 3})[:-9])  # a kill while writing
    assert output.read_rows(p, repair=True) == rows
    assert p.read_text().endswith("\n")
    output.write_parquet(tmp_path / "c.parquet", rows)
    import pyarrow.parquet as pq

    t = pq.read_table(tmp_path / "c.parquet")
    assert t.column_names == output.NAMES and t.to_pylist() == rows


def test_a_flight_that_raises_is_a_row_with_its_error(files, monkeypatch):
    import sim.flight
    from sim.files import load_mission

    mission = load_mission(files["mission"])
    d = draws.Sampler(None, 1, 1, 12).draw(0)

    def boom(*a, **k):
        raise RuntimeError("solver exploded\nbadly")

    monkeypatch.setattr(sim.flight, "fly", boom)
    row, kept = fly_job(mission, Job(0, True, d, 1, "qpmpc run x"))
    assert row["error"] == "RuntimeError: solver exploded badly" and kept is None
    assert row["collided"] is None and row["stoppable"] is None and row["command"] == "qpmpc run x"

    def interrupt(*a, **k):
        raise KeyboardInterrupt

    monkeypatch.setattr(sim.flight, "fly", interrupt)
    with pytest.raises(KeyboardInterrupt):  # never a flight's error
        fly_job(mission, Job(0, True, d, 1, "qpmpc run x"))


def test_the_campaign_goes_on_after_a_flight_raises(files, tmp_path, monkeypatch):
    import sim.flight

    real = sim.flight.fly

    def flaky(mission, cfg):  # the forked workers inherit this
        if not cfg.monitor:
            raise ValueError("no monitor, no luck")
        return real(mission, cfg)

    monkeypatch.setattr(sim.flight, "fly", flaky)
    out = tmp_path / "c"
    assert main(["campaign", str(files["mission"]), "--runs", "1", "--seed", "3", "--dispersions", str(files["disp"]),
                 "--out", str(out), "--workers", "2"]) == 0
    rows = output.read_rows(out / "campaign.csv")
    assert [r["error"] for r in rows] == ["", "ValueError: no monitor, no luck"]
    g = json.loads((out / "campaign.json").read_text())
    assert [x["errors"] for x in g] == [0, 1]


# --------------------------------------------------------------------------------------------
# the campaign
# --------------------------------------------------------------------------------------------

def test_campaign_outputs_and_statistics(reference):
    rows = output.read_rows(reference / "campaign.csv")
    assert [r["index"] for r in rows] == list(range(2 * RUNS))
    assert [(r["flight"], r["monitor"]) for r in rows] == [(i, m) for i in range(RUNS) for m in (True, False)]
    assert all(r["error"] == "" for r in rows)
    # paired draws: the same fault and dispersions with the monitor on and off
    for i in range(RUNS):
        a, b = rows[2 * i], rows[2 * i + 1]
        assert {k: a[k] for k in draws.draw_columns()} == {k: b[k] for k in draws.draw_columns()}
    summary = json.loads((reference / "campaign.json").read_text())
    assert [s["monitor"] for s in summary] == [True, False]
    for s in summary:
        assert set(s) >= {"runs", "completed", "held", "collided", "keepout_violations", "monitor", "seed",
                          "collided_p95_upper", "keepout_violation_p95_upper", "by_class", "keepin_violations"}
        assert s["runs"] == RUNS and s["seed"] == SEED and s["stoppable"] + s["unstoppable"] + s["errors"] == RUNS
        assert s["collided_p95_upper"] == pytest.approx(statistics.cp_upper(s["collided_stoppable"], s["stoppable"]))
        assert sum(c["runs"] for c in s["by_class"].values()) == RUNS
        assert set(s["by_class"]) == {r["fault_class"] for r in rows}
    assert summary[0]["collided_stoppable"] == 0 and summary[0]["keepout_violations_stoppable"] == 0
    # what the rows were flown with: the checkout, the machine, the versions a flight depends on
    prov = summary[0]["provenance"]
    assert prov == summary[1]["provenance"]
    assert prov["versions"]["mujoco"] and prov["versions"]["osqp"] and prov["machine"]["cpu"]
    assert "commit" in prov and prov["package"]
    import pyarrow.parquet as pq

    assert pq.read_table(reference / "campaign.parquet").to_pylist() == rows
    # the kept flights are exactly those that collided, entered a keep-out, left the tube, ended
    # held or triggered the monitor
    flights = reference / "flights"
    kept = {int(p.name) for p in flights.iterdir() if (p / "trajectory.csv").exists()} if flights.exists() else set()
    assert kept == {r["index"] for r in rows if r["collided"] or r["keepout_violation_m"] > 0
                    or r["keepin_violation_m"] > 0 or r["held"] or r["triggered"]}
    assert kept  # the stuck-on flight with the monitor on triggered and was held


def test_the_kept_flights_include_a_trigger_without_a_hold():
    """The keep rule on each of its cases, a trigger not followed by a hold at rest among them (the
    report's "triggered but not held" verdict). The reference campaign above had such a flight until
    the identification changed (e9b416b: now its stuck-off flight does not trigger and its stuck-on
    one is held): the rule is tested here on rows, not on what two flights happen to do."""
    from sim.campaign.flights import kept

    base = {"error": "", "collided": False, "keepout_violation_m": 0.0, "keepin_violation_m": 0.0,
            "held": False, "triggered": False}
    assert not kept(base)
    for key, value in (("collided", True), ("keepout_violation_m", 0.01), ("keepin_violation_m", 0.2),
                       ("held", True), ("triggered", True)):
        assert kept({**base, key: value}), key
    assert kept({**base, "triggered": True, "held": False})
    assert not kept({**base, "error": "RuntimeError: x", "triggered": True})
    assert not kept({**base, "keepout_violation_m": None, "keepin_violation_m": None})


def test_the_rows_command_reproduces_the_flight(reference):
    rows = output.read_rows(reference / "campaign.csv")
    kept = [r for r in rows if (reference / "flights" / str(r["index"]) / "trajectory.csv").exists()]
    assert kept  # a flight the monitor took over (every class here has a fault)
    r = kept[0]
    assert r["kind"] in ("off", "on", "scale") and "--fail " in r["command"] and "--draw " in r["command"]
    argv = shlex.split(r["command"])
    assert argv[:2] == ["qpmpc", "run"]
    assert main(argv[1:]) == 0
    rerun = Path(argv[argv.index("--out") + 1])
    s = json.loads((rerun / "summary.json").read_text())
    for key, _ in output.SCALARS:
        assert s[key] == r[key], key
    assert s["monitor"]["reason"] == r["reason"]
    # the kept trajectory and the re-flown one are byte-identical (both untimed)
    assert (rerun / "trajectory.csv").read_bytes() == (reference / "flights" / str(r["index"]) / "trajectory.csv").read_bytes()


def test_same_rows_whichever_engine_and_workers(files, reference, tmp_path):
    one = tmp_path / "one"
    assert _campaign(files, one, "--workers", "1") == 0
    dask = tmp_path / "dask"
    assert _campaign(files, dask, "--workers", "2", "--scheduler", "local") == 0
    ref = _rows(reference)
    assert _rows(one) == ref
    assert _rows(dask) == ref
    a, b = json.loads((reference / "campaign.json").read_text()), json.loads((dask / "campaign.json").read_text())
    assert a == b


def test_resume_of_a_finished_campaign_flies_nothing(files, reference, capsys):
    before = (reference / "campaign.csv").read_bytes()
    capsys.readouterr()
    assert main(["campaign", "--resume", str(reference)]) == 0
    assert "flights on" not in capsys.readouterr().err
    assert (reference / "campaign.csv").read_bytes() == before


def test_command_line_checks(files, reference, tmp_path, capsys):
    m = str(files["mission"])
    assert main(["campaign", m, "--runs", "1", "--seed", "-1", "--out", str(tmp_path / "a")]) == 2
    assert "error: (command line): --seed: must be an integer >= 0, got -1" in capsys.readouterr().err
    assert not (tmp_path / "a").exists()
    assert main(["campaign", m, "--runs", "0"]) == 2
    assert "--runs" in capsys.readouterr().err
    assert main(["campaign", m, "--runs", "1", "--out", str(reference)]) == 2  # never overwrites a campaign
    assert "--resume" in capsys.readouterr().err
    assert main(["campaign", "--resume", str(tmp_path)]) == 2
    assert "holds no campaign" in capsys.readouterr().err
    assert main(["campaign", "--resume", str(reference), "--seed", "12"]) == 2
    assert "--seed: 12 differs" in capsys.readouterr().err
    (tmp_path / "file").write_text("x")
    assert main(["campaign", m, "--runs", "1", "--out", str(tmp_path / "file" / "c")]) == 2
    assert "error: (command line): --out:" in capsys.readouterr().err


def test_workers_capped_at_the_flights(files, tmp_path, capsys):
    out = tmp_path / "c"
    assert main(["campaign", str(files["mission"]), "--runs", "1", "--seed", "2", "--workers", "40",
                 "--dispersions", str(files["disp"]), "--out", str(out)]) == 0
    err = capsys.readouterr().err
    assert "--workers 40 capped at 2, the number of flights to fly" in err
    assert "on local processes, 2 workers" in err


def _start(args, cwd):
    env = dict(os.environ, PYTHONPATH=str(ROOT))
    return subprocess.Popen([sys.executable, "-m", "sim.cli", *args], cwd=cwd, env=env, stdout=subprocess.PIPE,
                            stderr=subprocess.PIPE, text=True, start_new_session=True, preexec_fn=sigint_as_terminal)


def _wait_rows(path: Path, n: int, proc, timeout=90.0):
    t0 = time.monotonic()
    while time.monotonic() - t0 < timeout:
        if path.exists() and len(path.read_text().splitlines()) >= n + 1:
            return
        if proc.poll() is not None:
            raise AssertionError(f"the campaign ended early: {proc.returncode} {proc.stderr.read()}")
        time.sleep(0.05)
    raise AssertionError("no rows in time")


def _args(files, out):
    return ["campaign", str(files["mission"]), "--runs", str(RUNS), "--seed", str(SEED), "--dispersions",
            str(files["disp"]), "--out", str(out), "--workers", "1"]


def test_sigkill_halfway_then_resume_gives_the_uninterrupted_rows(files, tmp_path):
    # 8 flights (not the reference's 4): the kill must land before the last one ends, and 4
    # flights of under a second each can all finish first on a loaded machine
    runs = 4
    reference = tmp_path / "uninterrupted"
    assert main(["campaign", str(files["mission"]), "--runs", str(runs), "--seed", str(SEED), "--dispersions",
                 str(files["disp"]), "--out", str(reference), "--workers", "2"]) == 0
    out = tmp_path / "killed"
    args = _args(files, out)
    args[args.index("--runs") + 1] = str(runs)
    p = _start(args, tmp_path)
    _wait_rows(out / "campaign.csv", 1, p)
    os.killpg(p.pid, signal.SIGKILL)
    p.wait()
    n = len(output.read_rows(out / "campaign.csv"))
    assert 1 <= n < 2 * runs and not (out / "campaign.json").exists()
    q = _start(["campaign", "--resume", str(out), "--workers", "2"], tmp_path)
    _, err = q.communicate(timeout=120)
    assert q.returncode == 0, err
    assert f"{n} flights done, {2 * runs - n} to fly" in err
    assert _rows(out) == _rows(reference)
    assert json.loads((out / "campaign.json").read_text()) == json.loads((reference / "campaign.json").read_text())


def test_ctrl_c_exits_130_keeps_rows_and_writes_no_summary(files, tmp_path):
    # more draws than the other tests: the interrupt must land between the first row and the
    # last flight, and with 4 flights of under a second each a loaded machine let the campaign
    # finish first (it then rightly exited 0)
    runs = 8
    out = tmp_path / "int"
    args = _args(files, out)
    args[args.index("--runs") + 1] = str(runs)
    p = _start(args, tmp_path)
    _wait_rows(out / "campaign.csv", 1, p)
    os.killpg(p.pid, signal.SIGINT)  # as a terminal's Ctrl-C: the whole process group
    _, err = p.communicate(timeout=60)
    assert p.returncode == 130, err
    assert "interrupted" in err and "--resume" in err
    assert not (out / "campaign.json").exists() and not (out / "campaign.parquet").exists()
    rows = output.read_rows(out / "campaign.csv")
    assert 1 <= len(rows) < 2 * runs and all(r["error"] == "" for r in rows)  # an interrupt is no flight's error
    assert "Traceback" not in err


def test_one_monitor_setting_flies_those_rows_of_the_same_draws(files, reference, tmp_path, capsys):
    """--monitor on flies only the monitor-on rows: the same indices, draws and figures as the
    reference campaign's monitor-on rows; campaign.json has that setting alone; a resume keeps it."""
    out = tmp_path / "on"
    assert _campaign(files, out, "--monitor", "on") == 0
    on = _rows(out)
    ref_on = [r for r in _rows(reference) if r["monitor"] == "True"]
    assert on == ref_on and len(on) == RUNS
    doc = json.loads((out / "campaign.json").read_text())
    doc = doc if isinstance(doc, list) else [doc]
    assert [g["monitor"] for g in doc] == [True] and doc[0]["runs"] == RUNS
    assert json.loads((out / "campaign-setup.json").read_text())["monitor"] == "on"
    capsys.readouterr()
    assert main(["campaign", "--resume", str(out), "--monitor", "off"]) == 2
    assert "--monitor: off differs from the campaign being resumed (on)" in capsys.readouterr().err
    assert main(["campaign", "--resume", str(out)]) == 0  # nothing missing: flies nothing
    assert _rows(out) == on


def test_every_committed_dispersions_file_is_valid():
    from sim.campaign.draws import load_dispersions

    files = sorted((Path(__file__).resolve().parent.parent / "campaigns").glob("*.yaml"))
    assert files
    for p in files:
        assert load_dispersions(p).navigation is not None, p


def test_a_recovery_campaign_flies_the_monitor_on_rows_to_the_mission_end(files, reference, tmp_path, capsys):
    """--recovery: the monitor-on flights may resume after a trigger (qpmpc run's default) and are
    not cut at the fault-safety window (onset + 4 s here); the same draws as without it; the rows'
    commands say so and reproduce the flights; campaign.json counts the stoppable draws that
    completed; a resume keeps the setting."""
    out = tmp_path / "rec"
    assert _campaign(files, out, "--monitor", "on", "--recovery") == 0
    rows = output.read_rows(out / "campaign.csv")
    ref = {r["index"]: r for r in output.read_rows(reference / "campaign.csv")}
    assert len(rows) == RUNS and json.loads((out / "campaign-setup.json").read_text())["recovery"] is True
    for r in rows:
        argv = shlex.split(r["command"])
        assert "--no-recovery" not in argv and "--max-time" not in argv
        assert "--no-recovery" in shlex.split(ref[r["index"]]["command"])  # the held campaign's row
        for c in ("thrusters", "onset_s", "kind", "max_time_s", "dr_x", "nav_seed"):
            assert r[c] == ref[r["index"]][c], c  # same draw
        # held campaigns stop at the window; these fly on (to completion or the mission's limit)
        assert r["completed"] or r["sim_time_s"] > r["max_time_s"] + 1.0
    doc = json.loads((out / "campaign.json").read_text())
    g = doc[0] if isinstance(doc, list) else doc
    assert g["recovery"] is True
    assert g["completed_stoppable"] == sum(bool(r["completed"]) and r["stoppable"] for r in rows)
    assert g["completed_stoppable_fraction"] == pytest.approx(g["completed_stoppable"] / g["stoppable"])
    r = rows[0]
    argv = shlex.split(r["command"])
    assert main(argv[1:]) == 0
    s = json.loads((Path(argv[argv.index("--out") + 1]) / "summary.json").read_text())
    for key, _ in output.SCALARS:
        assert s[key] == r[key], key
    capsys.readouterr()
    assert main(["campaign", "--resume", str(reference), "--recovery"]) == 2
    assert "--recovery: True differs from the campaign being resumed (False)" in capsys.readouterr().err
    assert main(["campaign", "--resume", str(out)]) == 0


def test_the_identification_columns_are_recorded_and_counted(reference):
    rows = output.read_rows(reference / "campaign.csv")
    for r in rows:
        assert isinstance(r["recovered"], bool) and isinstance(r["points_passed"], int)
        assert r["fault_estimate"] is None or all(p.count(":") >= 1 for p in r["fault_estimate"].split())
    g = json.loads((reference / "campaign.json").read_text())[0]
    ok = [r for r in rows if r["monitor"]]
    assert g["faulted"] == sum(bool(r["thrusters"]) for r in ok)
    ts = [r["fault_identified_s"] for r in ok if r["thrusters"] and r["fault_identified_s"] is not None]
    assert g["identified"] == len(ts) and g["identified"] >= 1  # the stuck-on flight names its thruster
    assert g["identified_s_max"] == pytest.approx(max(ts))
    assert g["healthy_declared_failed"] == sum(bool(r["healthy_declared_failed"]) for r in ok)


def test_a_campaign_from_before_the_identification_columns_reads_and_resumes(files, reference, tmp_path, capsys):
    # the committed evidence campaigns have no identification columns: read with those cells
    # empty (and counted as not recorded, never as "none found"); --resume rewrites the file in
    # the current form before appending rows to it
    old = tmp_path / "old"
    old.mkdir()
    for name in ("campaign-setup.json",):
        (old / name).write_bytes((reference / name).read_bytes())
    rows = output.read_rows(reference / "campaign.csv")
    before = [c for c in output.NAMES if c not in dict(output.IDENTIFICATION) and c not in dict(output.ENDING)]
    with open(old / "campaign.csv", "w", newline="") as f:
        w = csv.writer(f, lineterminator="\n")
        w.writerow(before)
        for r in rows[:2]:
            w.writerow([output._cell(r[c]) for c in before])
    back = output.read_rows(old / "campaign.csv")
    assert [r["index"] for r in back] == [0, 1]
    assert all(r[c] is None for r in back for c, _ in output.IDENTIFICATION + output.ENDING)
    assert all(r[c] == rows[i][c] for i, r in enumerate(back) for c in before if c != "wall_s")
    g = statistics.group_figures(back)
    assert g["faulted"] is None and g["identified"] is None and g["healthy_declared_failed"] is None
    assert main(["campaign", "--resume", str(old), "--workers", "1"]) == 0
    with open(old / "campaign.csv", newline="") as f:
        assert next(csv.reader(f)) == output.NAMES
    new = output.read_rows(old / "campaign.csv")
    assert [r["index"] for r in new] == list(range(2 * RUNS))
    assert all(r["recovered"] is None for r in new[:2]) and all(isinstance(r["recovered"], bool) for r in new[2:])
    assert all(r["final_state"] is None for r in new[:2]) and all(r["final_state"] for r in new[2:])


def test_a_campaign_from_before_final_state_reads_with_it_empty_and_upgrades(reference, tmp_path):
    # session 15's committed campaigns have the identification columns but no final_state
    rows = output.read_rows(reference / "campaign.csv")
    assert all(r["final_state"] in ("nominal", "hold", "degraded", "resume", "brake", "turn", "identify")
               for r in rows)  # every flown row records how it ended
    before = [c for c in output.NAMES if c not in dict(output.ENDING)]
    path = tmp_path / "campaign.csv"
    with open(path, "w", newline="") as f:
        w = csv.writer(f, lineterminator="\n")
        w.writerow(before)
        for r in rows[:3]:
            w.writerow([output._cell(r[c]) for c in before])
    back = output.read_rows(path)
    assert [r["final_state"] for r in back] == [None] * 3 and [r["recovered"] for r in back] == [r["recovered"] for r in rows[:3]]
    assert output.upgrade(path)
    with open(path, newline="") as f:
        assert next(csv.reader(f)) == output.NAMES
    assert output.read_rows(path) == back
    assert not output.upgrade(path)  # already current
