"""``qpmpc bench --suite`` (sim/bench_suite.py, sim/bench_solvers.py): the problem set, its
qpsolvers form, the solver table and the closed-loop rows, on tiny flights."""

from __future__ import annotations

import argparse
import csv
import json

import numpy as np
import pytest
import scipy.sparse as sp

from qpmpc.mpc import MPCSettings
from sim import bench
from sim import bench_solvers as bsol
from sim import bench_suite as bs


def _args(argv):
    p = argparse.ArgumentParser()
    bench.add_arguments(p)
    a = p.parse_args(argv)
    a._argv = ["bench"] + list(argv)
    return a


# ------------------------------------------------------------------------------------------
# the conversion l <= Az <= u -> (P, q, G, h, A, b, lb, ub)
# ------------------------------------------------------------------------------------------
def _small_qp():
    rng = np.random.default_rng(3)
    n = 5
    M = rng.normal(size=(n, n))
    P = M @ M.T + np.eye(n)
    Pu = sp.triu(sp.csc_matrix(P)).tocsc()
    q = rng.normal(size=n)
    A = sp.csc_matrix(np.array([
        [1.0, 1.0, 0.0, 0.0, 0.0],    # equality
        [0.0, -2.0, 0.0, 0.0, 0.0],   # single entry, negative coefficient: a bound on z1
        [0.0, 0.0, 1.0, 1.0, 1.0],    # two-sided inequality
        [0.0, 0.0, 0.0, 3.0, 0.0],    # single entry: a bound on z3
        [1.0, 0.0, 0.0, 0.0, 1.0],    # free (a reserved row not in use)
        [0.0, 0.0, 0.0, 0.0, 0.0],    # empty and satisfied
        [0.0, 0.0, 1.0, 0.0, -1.0],   # one-sided
    ]))
    l = np.array([0.5, -1.0, -0.3, 0.0, -np.inf, -1.0, -np.inf])
    u = np.array([0.5, 0.4, 0.8, 0.6, np.inf, 1.0, 0.1])
    return Pu, q, A, l, u


def test_conversion_keeps_the_feasible_set_and_the_objective():
    Pu, q, A, l, u = _small_qp()
    (P, q2, G, h, Aeq, b, lb, ub), counts = bs.osqp_to_qpsolvers(Pu, q, A, l, u)
    assert counts == {"rows": 7, "dropped_free": 1, "bounds_from_rows": 2, "equalities": 1, "inequality_rows": 3,
                      "dropped_empty": 1}
    np.testing.assert_allclose(P.toarray(), P.toarray().T)
    np.testing.assert_allclose(np.triu(P.toarray()), Pu.toarray())
    # -2 z1 in [-1, 0.4]  ->  z1 in [-0.2, 0.5];  3 z3 in [0, 0.6]  ->  z3 in [0, 0.2]
    assert lb[1] == pytest.approx(-0.2) and ub[1] == pytest.approx(0.5)
    assert lb[3] == pytest.approx(0.0) and ub[3] == pytest.approx(0.2)
    assert np.all(np.isinf(lb[[0, 2, 4]])) and np.all(np.isinf(ub[[0, 2, 4]]))
    # membership agrees on random points, near the boundary too
    rng = np.random.default_rng(0)
    for _ in range(3000):
        z = rng.uniform(-1, 1, 5)
        z[1] = rng.choice([-0.2, 0.5, rng.uniform(-0.3, 0.6)])
        z[0] = 0.5 - z[1] if rng.random() < 0.7 else z[0]
        Az = A @ z
        raw = bool(np.all(l - 1e-12 <= Az) and np.all(Az <= u + 1e-12))
        conv = bool(np.all(G @ z <= h + 1e-12) and np.allclose(Aeq @ z, b, atol=1e-12) and np.all(lb - 1e-12 <= z)
                    and np.all(z <= ub + 1e-12))
        assert raw == conv, z
    # and the optimum of the converted problem is the OSQP form's
    from qpsolvers import Problem, solve_problem

    sol = solve_problem(Problem(P, q2, G, h, Aeq, b, lb, ub), "clarabel")
    import osqp

    s = osqp.OSQP()
    s.setup(Pu, q, A, np.maximum(l, -1e30), np.minimum(u, 1e30), eps_abs=1e-10, eps_rel=1e-10, polishing=True, verbose=False,
            max_iter=100000)
    r = s.solve()
    np.testing.assert_allclose(sol.x, r.x, atol=1e-6)
    assert bsol.primal_residual_rows(A, l, u, sol.x) < 1e-7


def test_conversion_keeps_an_infeasible_empty_row():
    Pu = sp.identity(2, format="csc")
    A = sp.csc_matrix(np.array([[0.0, 0.0], [1.0, 1.0]]))
    (_, _, G, h, _, _, _, _), counts = bs.osqp_to_qpsolvers(Pu, np.zeros(2), A, np.array([1.0, -1.0]), np.array([2.0, 1.0]))
    # 0 >= 1 cannot hold: kept (as -0 z <= -1), so the problem stays infeasible
    assert counts["dropped_empty"] == 0
    assert np.any((np.abs(G.toarray()).sum(axis=1) == 0) & (h < 0))


def test_primal_residual_of_the_rows():
    A = sp.csc_matrix(np.array([[1.0, 0.0], [1.0, 1.0]]))
    l, u = np.array([0.0, -np.inf]), np.array([1.0, 1.0])
    assert bsol.primal_residual_rows(A, l, u, np.array([0.5, 0.2])) == 0.0
    assert bsol.primal_residual_rows(A, l, u, np.array([-0.25, 0.0])) == pytest.approx(0.25)
    assert bsol.primal_residual_rows(A, l, u, np.array([0.9, 0.6])) == pytest.approx(0.5)


def test_shifted_geometric_mean():
    assert bsol.shifted_geometric_mean([10.0, 10.0]) == pytest.approx(10.0)
    # (20 * 80) ** 0.5 - 10 = 30
    assert bsol.shifted_geometric_mean([10.0, 70.0], shift=10.0) == pytest.approx(30.0)


def test_chosen_steps_are_even_and_include_both_ends():
    assert bs.chosen_steps(101, 5) == [0, 25, 50, 75, 100]
    assert bs.chosen_steps(3, 10) == [0, 1, 2]
    assert bs.chosen_steps(0, 4) == []


def test_faulty_model_plant_applies_stuck_off_and_on(reference_mission):
    fm = bs.FaultyModelPlant(reference_mission, 10.0, (0, 3), "off", fail_at=1.0)
    u = np.full(12, 0.2)
    np.testing.assert_array_equal(fm.applied(u, 0.5), u)
    a = fm.applied(u, 1.0)
    assert a[0] == 0.0 and a[3] == 0.0 and a[1] == 0.2
    on = bs.FaultyModelPlant(reference_mission, 10.0, (2,), "on")
    assert on.applied(np.zeros(12), 0.0)[2] == reference_mission.vehicle.f_max[2]
    with pytest.raises(ValueError, match="fail_kind"):
        bs.FaultyModelPlant(reference_mission, 10.0, (0,), "scale")
    with pytest.raises(ValueError, match="do not exist"):
        bs.FaultyModelPlant(reference_mission, 10.0, (12,), "off")


def test_every_class_mission_loads():
    for fc in bs.CLASSES:
        m = bs.class_mission(fc)
        assert m.mode.value == fc.mode
    assert len(bs.CLASSES) >= 8 and len(set(bs.CLASS_NAMES)) == len(bs.CLASSES)
    outpost = bs.class_mission([c for c in bs.CLASSES if c.name == "outpost-linger"][0])
    small = bs.class_mission([c for c in bs.CLASSES if c.name == "small-vehicle-linger"][0])
    assert outpost.station.name == "outpost" and small.vehicle.mass < 10.0 and small.vehicle.radius < 0.3


# ------------------------------------------------------------------------------------------
# a tiny suite end to end, and its reproduction from the stored problems
# ------------------------------------------------------------------------------------------
@pytest.fixture(scope="module")
def tiny_suite(tmp_path_factory):
    out = tmp_path_factory.mktemp("suite")
    argv = ["--suite", "--max-time", "1.0", "--suite-steps", "3", "--classes", "linger-nominal,flyby-4-off",
            "--suite-solvers", "clarabel,osqp,osqp-native", "--out", str(out)]
    assert bench.bench_main(_args(argv)) == 0
    return out


def test_suite_writes_the_class_rows_samples_and_figure(tiny_suite):
    rows = json.loads((tiny_suite / "bench.json").read_text())
    assert [r["class"] for r in rows] == ["linger-nominal", "flyby-4-off"]
    for r in rows:
        for k in bench.CONTRACT_KEYS + ("class", "step_ms_max"):
            assert k in r, k
        assert r["steps"] == 11 and r["horizon"] == 20
        assert 0 < r["solve_ms_p50"] <= r["step_ms_p50"] <= r["step_ms_p99"] <= r["step_ms_max"]
        assert r["run"]["command"].startswith("qpmpc bench --suite") and r["machine"]["loadavg"] is not None
        assert r["replay_mismatch_steps"] == [] and r["problems_recorded"] == 3
        # one flight to the time limit: its 3 recorded steps are left out of the time statistics
        assert r["timed_steps"] == 8 and not r["completed"]
    with open(tiny_suite / "steps.csv") as f:
        first = f.readline()
        assert first.startswith("# ") and "machine" in json.loads(first[2:])
        samples = list(csv.DictReader(f))
    assert len(samples) == 22 and set(bs.SAMPLE_COLUMNS) <= set(samples[0])
    assert [s["step"] for s in samples if s["recorded"] == "True"] == ["0", "5", "10"] * 2
    for s in samples:  # the split adds up: step = linearize + build + update + solve + the rest
        parts = float(s["linearize_ms"]) + float(s["build_ms"]) + float(s["qp_update_ms"]) + float(s["solve_ms"])
        assert parts <= float(s["step_ms"]) + 1e-6
        assert float(s["python_ms"]) == pytest.approx(float(s["step_ms"]) - float(s["solve_ms"]) - float(s["qp_update_ms"]))
    import pyarrow.parquet as pq

    t = pq.read_table(tiny_suite / "steps.parquet")
    assert t.num_rows == 22 and b"qpmpc" in t.schema.metadata
    assert (tiny_suite / "step_cdf.png").read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"


def test_suite_problems_load_in_qpsolvers_and_match_the_flight(tiny_suite):
    from qpsolvers import Problem

    man = json.loads((tiny_suite / "problems" / "manifest.json").read_text())
    assert man["run"]["command"].startswith("qpmpc bench --suite")
    ents = man["problems"]
    assert [e["step"] for e in ents] == [0, 5, 10, 0, 5, 10]
    for e in ents:
        for k in ("class", "mission", "file", "step", "t", "n", "m", "nnz"):
            assert k in e
        path = tiny_suite / "problems" / e["file"]
        prob = Problem.load(str(path))  # qpsolvers' own loader
        assert prob.P.shape == (e["n"], e["n"]) and prob.q.shape == (e["n"],)
        sp_ = bs.load_problem(path, e["class"], e["step"])
        assert sp_.A.shape == (e["m"], e["n"]) and (sp_.z_warm is None) == (e["step"] == 0)
        # the controller's own answer satisfies the stored rows, and the dense qpsolvers form agrees
        assert bsol.primal_residual_rows(sp_.A, sp_.l, sp_.u, sp_.z_ctrl) < 1e-2
        z = sp_.z_ctrl
        ok_dense = np.all(prob.G @ z <= prob.h + 1e-2) and np.allclose(prob.A @ z, prob.b, atol=1e-2)
        assert ok_dense


def test_suite_solver_table_and_its_reproduction(tiny_suite, tmp_path):
    rows = json.loads((tiny_suite / "solvers.json").read_text())
    keys = ("solver", "class", "problems", "success_rate", "shifted_gm_ms", "p50_ms", "p99_ms", "max_ms", "iters_p50",
            "warm_start", "settings")
    for r in rows:
        for k in keys:
            assert k in r, k
        assert r["run"]["command"] and r["time_limit_s"] == bsol.TIME_LIMIT_S and r["tolerances"] == bsol.TOL
    by = {(r["solver"], r["warm_start"], r["class"]): r for r in rows}
    # Clarabel (interior point, tight defaults) solves every recorded problem to our tolerances
    assert by[("clarabel", False, "all")]["success_rate"] == 1.0 and by[("clarabel", False, "all")]["problems"] == 6
    assert ("clarabel", True, "all") not in by  # no warm start through qpsolvers
    # the warm rows exclude each flight's first (cold) QP
    assert by[("osqp-native", True, "all")]["problems"] == 4 and by[("osqp-native", False, "all")]["problems"] == 6
    assert "solver | warm |" in (tiny_suite / "solvers.md").read_text()
    # one command reproduces the table from the stored problems
    out2 = tmp_path / "again"
    assert bench.bench_main(_args(["--suite", "--from", str(tiny_suite), "--suite-solvers", "clarabel", "--out", str(out2)])) == 0
    again = {(r["solver"], r["warm_start"], r["class"]): r for r in json.loads((out2 / "solvers.json").read_text())}
    for k, r in again.items():
        assert r["problems"] == by[k]["problems"] and r["success_rate"] == by[k]["success_rate"]
        assert r["run"]["problems_from"] == str(tiny_suite)
    assert not (out2 / "bench.json").exists()


@pytest.mark.parametrize("argv, fragment", [
    (["--suite", "--suite-steps", "0"], "--suite-steps: must be an integer >= 1"),
    (["--suite", "--classes", "nope"], "unknown class 'nope'"),
    (["--suite", "--max-time", "-1"], "--max-time: must be a number > 0"),
    (["--suite", "--suite-solvers", "gurobi-x"], "is not available here"),
    (["--suite", "--from", "no/such/dir"], "no problems/manifest.json"),
    (["--max-time", "3"], "--max-time: only with --suite"),
    (["--suite", "--suite-backend", "gurobi"], "--suite-backend: expected one of osqp, osqp+piqp, piqp, clarabel"),
    (["--suite-backend", "piqp"], "--suite-backend: only with --suite"),
])
def test_bad_suite_options_exit_2_without_output(tmp_path, capsys, argv, fragment):
    out = tmp_path / "o"
    assert bench.bench_main(_args(argv + ["--out", str(out)])) == 2
    err = capsys.readouterr().err
    assert fragment in err and "Traceback" not in err
    assert not out.exists()


def test_binding_corridor_cuts_into_the_straight_route_but_not_the_points(ref_vehicle):
    from qpmpc.geometry import EllipsoidSet

    m = bs.binding_corridor_mission(bench.corridor_mission(ref_vehicle))
    ell = EllipsoidSet.from_ellipsoids(m.station.keep_outs)
    xs = np.linspace(0.0, 12.0, 241)
    line = np.c_[xs, np.zeros((xs.size, 2))]
    # distance of the route from each keep-out surface: some are cut into (with the 0.1 m margin)
    c = ell.centers
    d = np.min(np.linalg.norm(line[:, None, :] - c[None], axis=2) - ell.semi_axes[None, :, 0], axis=1)
    assert d.min() == pytest.approx(0.35 - 0.5, abs=1e-3)  # 0.15 m inside a keep-out, 0.25 m inside its margin
    assert (d < 0.1).mean() > 0.15  # about a sixth of the route must bend (near x = 3 and 9 m)
    # the points themselves are outside every keep-out and its margin
    assert ell.level(m.positions).min() > 1.0
    dp = np.min(np.linalg.norm(m.positions[:, None, :] - c[None], axis=2) - ell.semi_axes[None, :, 0], axis=1)
    assert dp.min() > 0.1


def test_class_settings_reach_the_controller_and_an_override_wins(monkeypatch):
    """corridor-8-binding tracks the straight route (its keep-out rows bind: the hard QPs of the
    problem set), corridor-8-bent the controller's default bent reference; a run's override
    (e.g. ``--suite-backend``) is applied on top of a class's own settings."""
    seen = []
    orig = bs.make_suite_controller

    def spy(mission, horizon=bs.SUITE_HORIZON, rate_hz=bs.RATE_HZ, **kw):
        c = orig(mission, horizon, rate_hz, **kw)
        seen.append(c.settings.reference_clearance)
        return c

    monkeypatch.setattr(bs, "make_suite_controller", spy)
    by = {c.name: c for c in bs.CLASSES}
    assert dict(by["corridor-8-binding"].settings) == {"reference_clearance": 0.0}
    assert by["corridor-8-bent"].settings == () and by["corridor-8-bent"].mission == by["corridor-8-binding"].mission
    bs.fly_class(by["corridor-8-binding"], max_time=0.2)
    bs.fly_class(by["corridor-8-bent"], max_time=0.2)
    bs.fly_class(by["corridor-8-binding"], max_time=0.2, overrides={"reference_clearance": 0.2})
    assert seen == [0.0, MPCSettings().reference_clearance, 0.2]


def test_suite_flights_with_the_piqp_backend(tmp_path):
    """``--suite-backend piqp``: the binding corridor's flight with PIQP in the controller; the row
    names the backend, every step is solved in a few interior-point iterations and the recorded
    QPs are the controller's own (OSQP form), replayable by the solver table."""
    pytest.importorskip("piqp")
    out = tmp_path / "p"
    argv = ["--suite", "--max-time", "2.0", "--suite-steps", "2", "--classes", "corridor-8-binding",
            "--suite-solvers", "clarabel", "--suite-backend", "piqp", "--out", str(out)]
    assert bench.bench_main(_args(argv)) == 0
    (row,) = json.loads((out / "bench.json").read_text())
    assert row["solver"] == "piqp" and row["steps"] == 21
    assert row["qp_failures"] == 0 and row["steps_at_iteration_budget"] == 0
    assert 5 <= row["iterations_p50"] <= row["iterations_max"] <= 40
    assert row["run"]["controller_backend"] == "piqp"
    man = json.loads((out / "problems" / "manifest.json").read_text())
    assert len(man["problems"]) == 2 and all(p["replay_iterations_match"] for p in man["problems"])
    (clar,) = [r for r in json.loads((out / "solvers.json").read_text()) if r["class"] == "all"]
    assert clar["success_rate"] == 1.0


def test_the_suites_missions_are_found_from_the_working_folder_without_the_package_checkout(tmp_path, monkeypatch):
    """A plain pip install has no missions/ beside the package: `qpmpc bench --suite`, run in a
    checkout, stopped at once ("site-packages/missions/gateway.yaml: no such file"). The classes'
    missions are looked up in the working folder first, and the reference route falls back to
    the packaged copy."""
    import shutil
    from pathlib import Path

    from sim.files import load_mission

    root = Path(__file__).resolve().parents[1]
    (tmp_path / "missions").mkdir()
    for name in ("outpost.yaml", "outpost-station.yaml"):
        shutil.copy(root / "missions" / name, tmp_path / "missions" / name)
    monkeypatch.chdir(tmp_path)
    monkeypatch.setattr(bench, "REPO", tmp_path / "nowhere")  # as in site-packages: no checkout beside it
    monkeypatch.setattr(bs, "REPO", tmp_path / "nowhere")
    by_name = {fc.name: fc for fc in bs.CLASSES}
    outpost = bs.class_mission(by_name["outpost-linger"])
    assert outpost.name == load_mission(root / "missions" / "outpost.yaml").name
    ref = bs.class_mission(by_name["flyby-4-off"])  # no missions/gateway.yaml here: the packaged route
    np.testing.assert_array_equal(ref.positions, load_mission(root / "missions" / "gateway.yaml").positions)
    assert ref.mode.value == "flyby"
