"""qpmpc/mpc.py: closed loops with the RK4 model as the plant, and failure handling.

Feasibility of the QP (why no *real* infeasible case comes from the controller's own data): the
hard rows are the initial state and the dynamics (equalities; every ``dx_{k+1}`` is free, so they
fix the states for any inputs), the thrust box ``0 <= u <= f_max * health`` (never empty) and
``slack >= 0``. Every other row (velocity/rate boxes, keep-out, keep-in) has a slack without an
upper bound, so any input sequence in the box is feasible: the QP cannot be primal infeasible.
``test_soft_rows_cannot_make_the_qp_infeasible`` demonstrates it with absurd soft rows; the
genuinely infeasible QP of ``test_genuinely_infeasible_qp_is_a_handled_failure`` needs the slacks
capped at zero, which only a corrupted backend state can do.
"""

from __future__ import annotations

import copy
import math

import numpy as np
import pytest
from _helpers import RaisingSolve, signed_distances

import qpmpc.constraints.keepout as keepout_mod
from qpmpc.mpc import LingerMPC, MPCSettings
from qpmpc.plan import SolveResult, SolveStatus
from qpmpc.qp import QPData
from sim.bench import fly_model, model_plant, start_state

FAILED = np.array([0, 5])


# ---------------------------------------------------------------------------------------------
# closed loop (RK4 model as the plant)
# ---------------------------------------------------------------------------------------------
class HalfspaceSpy:
    """Records the keep-out rows the controller builds each step (G p >= h where active)."""

    def __init__(self):
        self.orig = keepout_mod.keepout_halfspaces
        self.last = None

    def __call__(self, p, ell, idx, margin):
        G, h, active, inside = self.orig(p, ell, idx, margin)
        self.last = (G.copy(), h.copy(), active.copy(), idx.copy(), margin)
        return G, h, active, inside


def closed_loop(mission, steps, monkeypatch, **settings):
    spy = HalfspaceSpy()
    monkeypatch.setattr(keepout_mod, "keepout_halfspaces", spy)
    ctrl = LingerMPC(mission, 10.0, MPCSettings(**settings))
    recs = []
    for t, x, out, ms in fly_model(ctrl, mission, steps):
        recs.append((t, x, out, spy.last))
    return ctrl, recs


def check_closed_loop(ctrl, recs, *, lateral_max, min_binding=None, max_failures=0):
    """Every step: command in bounds; on solved steps the plan's knots satisfy the step's keep-out
    half-spaces, lie outside every ellipsoid and inside the tube, slacks ~0; failed steps (at most
    ``max_failures``) are flagged fallbacks. The flown positions stay near the path."""
    f_max = ctrl.f_max
    lat = []
    binding = 0
    n_rows = 0
    failures = 0
    for t, x, out, (G, h, active, idx, margin) in recs:
        info = out.info
        # commands in bounds, always
        assert np.all(np.isfinite(out.u)) and np.all(out.u >= 0.0) and np.all(out.u <= f_max)
        lat.append(ctrl.path.distance(x[None, 0:3])[0][0])
        if info.result.status is not SolveStatus.SOLVED:
            failures += 1
            if info.used_previous_plan:
                continue
            # a budget-terminated plan that passed the hard-row re-check was used: it must
            # still keep its knots outside every ellipsoid (the margin covers ADMM's residual)
            assert info.result.status in (SolveStatus.MAX_ITER, SolveStatus.SOLVED_INACCURATE, SolveStatus.TIME_LIMIT)
            assert np.all(ctrl.ellipsoids.level(out.plan.positions[1:]) >= 1.0), t
            continue
        assert not info.used_previous_plan
        # slacks ~ 0 (the route is feasible: the exact penalty keeps them at zero)
        for g in ("box", "keep_out", "keep_in"):
            assert info.slack[g] <= 1e-5, (t, g, info.slack[g])
        # the plan's knots satisfy this step's keep-out half-spaces (OSQP tolerance 1e-4)
        P = out.plan.positions[1:]
        lhs = np.einsum("nki,ni->nk", G, P)
        assert np.all(lhs[active] >= h[active] - 2e-4), (t, float((h - lhs)[active].max()))
        binding += int(np.sum(np.abs(lhs - h)[active] <= 1e-3))
        n_rows += int(active.sum())
        # hence they are outside every ellipsoid in the QP, and outside all of them in fact
        assert np.all(ctrl.ellipsoids.level(P) >= 1.0)
        # the plan stays in the keep-in tube (r_in <= 1 m here)
        d, _, _ = ctrl.path.distance(out.plan.positions)
        assert np.all(d <= 1.0), (t, float(d.max()))
        assert out.plan.states.shape == (ctrl.N + 1, 13) and np.all(np.isfinite(out.plan.states))
        np.testing.assert_allclose(np.linalg.norm(out.plan.states[:, 3:7], axis=1), 1.0, atol=1e-9)
    assert ctrl.qp_failures == failures
    assert failures <= max_failures, f"{failures} QP failures in a nominal flight"
    assert max(lat) <= lateral_max, max(lat)
    assert n_rows > 0
    if min_binding is not None:
        assert binding >= min_binding, f"only {binding} keep-out rows were binding"
    return np.array(lat)


def test_reference_mission_first_20_s(reference_mission, monkeypatch):
    ctrl, recs = closed_loop(reference_mission, 200, monkeypatch, horizon=20)
    check_closed_loop(ctrl, recs, lateral_max=0.02)
    # the vehicle is on its way along the first leg, near the reference
    t, x, out, _ = recs[-1]
    ref = ctrl.schedule.states(np.array([t]))[0]
    assert np.linalg.norm(x[0:3] - ref[0:3]) <= 0.05
    assert np.linalg.norm(x[0:3] - reference_mission.points[0].r) > 2.0


def test_small_mission_keepout_binds_and_the_plan_goes_around(small_mission, monkeypatch):
    """First 18 s: the straight first leg cuts the drum's keep-out (plus margin), so the rows
    bind and the vehicle bends around it, staying outside the ellipsoid. Steps whose QP did not
    converge must be flagged fallbacks (their count is pinned by the next test). The reference
    is the schedule's straight line (``reference_clearance = 0``): the keep-out rows alone bend
    the plan, the case a disturbance can always bring about whatever the reference."""
    ctrl, recs = closed_loop(small_mission, 180, monkeypatch, horizon=20, reference_clearance=0.0)
    lat = check_closed_loop(ctrl, recs, lateral_max=0.1, min_binding=50, max_failures=18)
    assert lat.max() >= 0.03, "the keep-out should push the vehicle off the straight line"
    X = np.array([r[1] for r in recs])
    assert ctrl.ellipsoids.level(X[:, 0:3]).min() >= 1.0


def test_small_mission_binding_keepout_solves_every_step(small_mission, monkeypatch):
    """With a keep-out row binding, every step is solved to tolerance within the iteration budget
    (this was a strict xfail while one keep-out set ranked from the horizon's centre served every
    stage: OSQP then needed up to ~2900 iterations; the per-stage selection of issue 9 item 5 and
    the keep-in rows with axial windows brought every step under the budget). Straight
    reference, as above."""
    ctrl, recs = closed_loop(small_mission, 180, monkeypatch, horizon=20, reference_clearance=0.0)
    check_closed_loop(ctrl, recs, lateral_max=0.1, min_binding=50, max_failures=0)


def test_bent_reference_keeps_the_binding_case_cheap(small_mission, monkeypatch):
    """The default (``reference_clearance`` 0.05 m): the same first 18 s with the reference bent
    round the drum's keep-out. OSQP's iterations on the straight reference reach 1130 (p99 ~890:
    the keep-out rows bind at a price of hundreds); with the bent one every step stays far below
    200 (issue 11's target for the binding case). The vehicle keeps the margin and about the
    extra clearance, and its lateral excursion is what the bend asks: the line's 0.06 m cut into
    keep-out plus margin, plus the clearance, plus the same 0.04 m of tracking the straight case
    is allowed (0.1 m)."""
    st = MPCSettings()
    ctrl0, recs0 = closed_loop(small_mission, 180, monkeypatch, horizon=20, reference_clearance=0.0)
    ctrl, recs = closed_loop(small_mission, 180, monkeypatch, horizon=20)
    assert ctrl.settings.reference_clearance > 0.0
    it0 = np.array([r[2].info.result.iterations for r in recs0])
    it = np.array([r[2].info.result.iterations for r in recs])
    assert np.percentile(it0, 99) > 500          # the straight reference: the hard case it was
    assert np.percentile(it, 99) <= 200 and it.max() <= 200, (np.percentile(it, 99), it.max())
    lat = check_closed_loop(ctrl, recs, lateral_max=0.06 + st.reference_clearance + 0.04, max_failures=0)
    assert lat.max() >= 0.06 + 0.5 * st.reference_clearance, "the reference should take the vehicle round"
    X = np.array([r[1] for r in recs])
    d = signed_distances(ctrl.ellipsoids, X[:, 0:3])[:, 0]
    assert d.min() >= st.keepout_margin + 0.5 * st.reference_clearance, d.min()
    # the reference itself is bent, and the schedule's straight line is not
    tk = np.arange(0.0, 18.0, 0.1)
    ref = ctrl._reference_states(tk)
    raw = ctrl.schedule.states(tk)
    d_raw = signed_distances(ctrl.ellipsoids, raw[:, 0:3])[:, 0]
    assert d_raw.min() < st.keepout_margin                        # the line cuts keep-out + margin
    d_ref = signed_distances(ctrl.ellipsoids, ref[:, 0:3])[:, 0]
    assert d_ref.min() >= st.keepout_margin + st.reference_clearance - 1e-9


@pytest.mark.slow
def test_small_mission_completes(small_mission, monkeypatch):
    ctrl, recs = closed_loop(small_mission, 620, monkeypatch, horizon=20, reference_clearance=0.0)
    check_closed_loop(ctrl, recs, lateral_max=0.1, min_binding=50, max_failures=30)
    X = np.array([r[1] for r in recs])
    assert ctrl.ellipsoids.level(X[:, 0:3]).min() >= 1.0
    # completion: at rest within 0.1 m of the last point
    last = small_mission.points[-1].r
    assert np.linalg.norm(X[-1, 0:3] - last) <= 0.1 and np.linalg.norm(X[-1, 7:10]) <= 0.01
    # holds at the intermediate point during its linger window
    sch = ctrl.schedule
    t = np.array([r[0] for r in recs])
    w = (t >= sch.arrivals[1] + 0.5) & (t < sch.arrivals[1] + small_mission.points[1].t_l)
    assert w.any()
    assert np.max(np.linalg.norm(X[w, 0:3] - small_mission.points[1].r, axis=1)) <= 0.05


@pytest.mark.parametrize("horizon", [10, 40])
def test_other_horizons_fly(small_mission, monkeypatch, horizon):
    ctrl, recs = closed_loop(small_mission, 80, monkeypatch, horizon=horizon)
    check_closed_loop(ctrl, recs, lateral_max=0.1)


def test_knot_spacing_different_from_control_period(small_mission, monkeypatch):
    """dt = 0.15 s knots at 10 Hz: the plan is resampled (interpolated shift) every step."""
    ctrl, recs = closed_loop(small_mission, 80, monkeypatch, horizon=15, dt=0.15)
    check_closed_loop(ctrl, recs, lateral_max=0.1)
    assert ctrl.dt == 0.15 and ctrl.control_dt == pytest.approx(0.1)
    np.testing.assert_allclose(recs[-1][2].plan.times - recs[-1][0], 0.15 * np.arange(16))


def test_growing_knot_spacing(small_mission, monkeypatch):
    """Non-uniform knots (dt_growth > 1): the plan is resampled each step and still flies."""
    ctrl, recs = closed_loop(small_mission, 80, monkeypatch, horizon=12, dt_growth=1.2, dt_max=0.5)
    check_closed_loop(ctrl, recs, lateral_max=0.1)
    off = recs[-1][2].plan.times - recs[-1][0]
    assert off[1] == pytest.approx(0.1) and np.all(np.diff(off) <= 0.5 + 1e-12) and off[-1] > 12 * 0.1 * 1.5


def test_extra_sqp_iterations_fly_and_converge(small_mission, monkeypatch):
    """sqp_iterations = 2: each step solves twice (the second QP from the first's plan, without the
    health prediction), flies like the single iteration, and the second QP's step is small."""
    ctrl, recs = closed_loop(small_mission, 60, monkeypatch, horizon=20, sqp_iterations=2)
    check_closed_loop(ctrl, recs, lateral_max=0.1)
    assert all(r[2].info.sqp_iterations == 2 for r in recs)
    # from a cold start, the second QP starts from the first one's plan: its state deviations are
    # a small fraction of the first QP's (SQP converging), not a repeat of them
    t, x = recs[30][0], recs[30][1]
    dz = []
    for it in (1, 2):
        c = LingerMPC(small_mission, 10.0, MPCSettings(horizon=20, sqp_iterations=it))
        c.step(x, t)
        dz.append(np.abs(c._z_prev[: (c.N + 1) * c.nd]).max())
    assert dz[0] > 1e-3 and dz[1] < 0.1 * dz[0]


def test_known_failed_thrusters_stay_at_zero(small_mission):
    """Thrusters 0 and 5 known failed: never commanded, on solved and on fallback steps alike.

    With any thruster out the rest no longer positively span the wrench space (the vehicle must
    turn to push some ways), and OSQP needs far more iterations; a few steps may stop at
    max_iter. Those are handled failures, so most steps, not all, must solve."""
    ctrl = LingerMPC(small_mission, 10.0, MPCSettings(horizon=20))
    h = np.ones(ctrl.nu, bool)
    h[FAILED] = False
    ctrl.set_health(h)
    used = np.zeros(ctrl.nu)
    solved = 0
    steps = 80
    for t, x, out, ms in fly_model(ctrl, small_mission, steps):
        assert np.all(out.u[FAILED] == 0.0) and np.all(out.plan.inputs[:, FAILED] == 0.0)
        assert np.all(out.u >= 0) and np.all(out.u <= ctrl.f_max)
        solved += out.info.result.status is SolveStatus.SOLVED
        if out.info.result.status is SolveStatus.SOLVED:
            assert not out.info.used_previous_plan
        elif out.info.result.status not in (SolveStatus.MAX_ITER, SolveStatus.SOLVED_INACCURATE):
            assert out.info.used_previous_plan
        used += out.u
    assert solved >= 0.9 * steps, f"only {solved}/{steps} steps solved"
    assert ctrl.qp_failures == steps - solved
    assert used.sum() > 0.5
    assert np.linalg.norm(x[0:3] - small_mission.points[0].r) > 0.2, "the vehicle must have moved"
    with pytest.raises(ValueError, match="healthy"):
        ctrl.set_health(np.ones(ctrl.nu - 1, bool))


def test_reset_is_bitwise_reproducible(small_mission):
    """After reset() the flight is exactly a fresh controller's (regression: reset() used to keep
    OSQP's last iterate and adapted rho, so the first solves differed by ~1e-5 N)."""
    fresh = [out.u for t, x, out, ms in fly_model(LingerMPC(small_mission, 10.0, MPCSettings(horizon=10)), small_mission, 15)]
    ctrl = LingerMPC(small_mission, 10.0, MPCSettings(horizon=10))
    for t, x, out, ms in fly_model(ctrl, small_mission, 40):
        pass
    ctrl.reset()
    assert ctrl.qp_failures == 0 and not ctrl.inferred_failed.any() and ctrl.health.all()
    again = [out.u for t, x, out, ms in fly_model(ctrl, small_mission, 15)]
    np.testing.assert_array_equal(np.array(again), np.array(fresh))


def test_settings_are_checked():
    with pytest.raises(ValueError):
        MPCSettings(horizon=1)
    with pytest.raises(ValueError):
        MPCSettings(dt=0.0)
    with pytest.raises(ValueError):
        MPCSettings(tube_sides=2)
    with pytest.raises(ValueError):
        MPCSettings(sqp_iterations=0)


# ---------------------------------------------------------------------------------------------
# failure handling
# ---------------------------------------------------------------------------------------------
@pytest.fixture
def running(small_mission):
    """A controller (thrusters 0 and 5 known failed) after 8 good steps, and the state to step from."""
    ctrl = LingerMPC(small_mission, 10.0, MPCSettings(horizon=20))
    h = np.ones(ctrl.nu, bool)
    h[FAILED] = False
    ctrl.set_health(h)
    plant = model_plant(small_mission)
    x = start_state(small_mission)
    out = None
    for k in range(8):
        out = ctrl.step(x, 0.1 * k)
        assert out.info.result.status.ok
        x = plant.step(x, out.u)
    return ctrl, plant, x, 0.8, out


def assert_safe_fallback(ctrl, out, failures_before, status=None):
    assert np.all(np.isfinite(out.u))
    assert np.all(out.u >= 0.0) and np.all(out.u <= ctrl.f_max)
    assert np.all(out.u[FAILED] == 0.0)
    assert out.info.used_previous_plan is True
    assert not out.info.result.status.ok
    if status is not None:
        assert out.info.result.status is status, out.info.result
    assert ctrl.qp_failures == failures_before + 1
    assert np.all(np.isfinite(out.plan.states)) and np.all(np.isfinite(out.plan.inputs))


def assert_recovers(ctrl, plant, x, t, out):
    x = plant.step(x, out.u)
    nxt = ctrl.step(x, t + 0.1)
    assert nxt.info.result.status is SolveStatus.SOLVED and not nxt.info.used_previous_plan
    assert np.all(nxt.u[FAILED] == 0.0)


def _fake(z, status, n_con):
    return lambda: (z, np.zeros(n_con), SolveResult(status, 3, 0.0, 0.0, 0.0, 0.01, "fake"))


@pytest.mark.parametrize("kind", ["nan", "inf", "huge", "wrong_shape", "none", "infeasible", "inaccurate", "max_iter",
                                  "time_limit", "dual_infeasible"])
def test_bad_solver_results_fall_back_to_the_shifted_plan(running, kind):
    ctrl, plant, x, t, prev = running
    n, m = ctrl.n_var, ctrl.n_con
    rng = np.random.default_rng(1)
    fakes = {
        "nan": (np.full(n, np.nan), SolveStatus.SOLVED, SolveStatus.NON_FINITE),
        "inf": (np.r_[np.zeros(n - 1), np.inf], SolveStatus.SOLVED, SolveStatus.NON_FINITE),
        "huge": (1e12 * rng.normal(size=n), SolveStatus.SOLVED, SolveStatus.CONSTRAINT_VIOLATION),
        "wrong_shape": (np.zeros(n - 1), SolveStatus.SOLVED, SolveStatus.NON_FINITE),
        "none": (None, SolveStatus.SOLVED, SolveStatus.NON_FINITE),
        "infeasible": (np.zeros(n), SolveStatus.PRIMAL_INFEASIBLE, SolveStatus.PRIMAL_INFEASIBLE),
        # budget-terminated iterates are used only if they pass the hard-row re-check: these do not
        "inaccurate": (np.ones(n), SolveStatus.SOLVED_INACCURATE, SolveStatus.CONSTRAINT_VIOLATION),
        "max_iter": (np.ones(n), SolveStatus.MAX_ITER, SolveStatus.CONSTRAINT_VIOLATION),
        "time_limit": (np.ones(n), SolveStatus.TIME_LIMIT, SolveStatus.CONSTRAINT_VIOLATION),
        "dual_infeasible": (np.zeros(n), SolveStatus.DUAL_INFEASIBLE, SolveStatus.DUAL_INFEASIBLE),
    }
    z, claimed, expected = fakes[kind]
    real_solve = ctrl.backend.solve
    ctrl.backend.solve = _fake(z, claimed, m)
    before = ctrl.qp_failures
    out = ctrl.step(x, t)
    assert_safe_fallback(ctrl, out, before, expected)
    # the backend's own claim is kept when the re-check replaced it (the monitor tells a slow
    # solve from garbage by it)
    assert out.info.result.claimed is (claimed if expected is not claimed else None)
    # the shifted previous plan: its first command is the previous plan's second one
    np.testing.assert_allclose(out.u, np.clip(prev.plan.inputs[1], 0, ctrl.f_max), atol=1e-12)
    np.testing.assert_allclose(out.plan.states[:-1], prev.plan.states[1:], atol=1e-12)
    assert out.plan.t0 == t
    ctrl.backend.solve = real_solve
    assert_recovers(ctrl, plant, x, t, out)


@pytest.mark.parametrize("status", [SolveStatus.MAX_ITER, SolveStatus.SOLVED_INACCURATE, SolveStatus.TIME_LIMIT])
def test_budget_terminated_iterate_within_the_hard_rows_is_used(running, status):
    """An iterate stopped by the budget but feasible on the hard rows is a usable plan: it is
    flown (not the shifted previous plan) and still counted as a QP not solved to tolerance."""
    ctrl, plant, x, t, prev = running
    real_solve = ctrl.backend.solve

    def early():
        z, y, res = real_solve()  # the real solution, reported as budget-terminated
        return z, y, SolveResult(status, 1000, res.primal_residual, res.dual_residual, res.objective, res.solve_ms, "fake early stop")

    ctrl.backend.solve = early
    before, inexact = ctrl.qp_failures, ctrl.qp_inexact
    out = ctrl.step(x, t)
    ctrl.backend.solve = real_solve
    assert not out.info.used_previous_plan
    assert out.info.result.status is status
    assert ctrl.qp_failures == before + 1 and ctrl.qp_inexact == inexact + 1
    assert np.all(np.isfinite(out.u)) and np.all(out.u >= 0) and np.all(out.u <= ctrl.f_max)
    assert_recovers(ctrl, plant, x, t, out)


@pytest.mark.parametrize("status", [SolveStatus.MAX_ITER, SolveStatus.SOLVED_INACCURATE, SolveStatus.TIME_LIMIT,
                                    SolveStatus.SOLVED])
@pytest.mark.parametrize("group", ["ko", "tube", "box"])
def test_flown_plans_have_their_soft_rows_rechecked(running, status, group):
    """Issue 9, item 3: an inexact iterate was flown when the hard rows passed, whatever its
    keep-out and keep-in rows said. A returned solution that violates one soft row (slack
    included) by 1 cm is now refused, inexact or not; within SOFT_ROW_TOL it is flown and its
    slack reported."""
    ctrl, plant, x, t, prev = running
    real_solve = ctrl.backend.solve
    r0, r1 = ctrl.rows[group]

    def early_and_violating():
        z, y, res = real_solve()
        Az = ctrl.qp.A.matrix() @ z                # this step's rows
        l, u = ctrl.qp.l, ctrl.qp.u
        rows = np.arange(r0, r1)
        fin = rows[np.isfinite(l[rows]) | np.isfinite(u[rows])]
        assert fin.size, f"no {group} row in use"
        j = fin[0]
        # tighten the row the solution was checked against so it is violated by 1 cm
        if np.isfinite(l[j]):
            l[j] = Az[j] + 0.01
        else:
            u[j] = Az[j] - 0.01
        return z, y, SolveResult(status, 1000, res.primal_residual, res.dual_residual, res.objective, res.solve_ms, "fake")

    ctrl.backend.solve = early_and_violating
    before = ctrl.qp_failures
    out = ctrl.step(x, t)
    ctrl.backend.solve = real_solve
    assert out.info.used_previous_plan
    assert out.info.result.status is SolveStatus.CONSTRAINT_VIOLATION
    assert "0 hard and 1 soft rows violated" in out.info.result.message
    assert ctrl.qp_failures == before + 1


@pytest.mark.parametrize("excess, flown", [(0.5e-3, True), (2e-3, False)])
def test_soft_row_recheck_tolerance_is_the_stated_one(running, excess, flown):
    """SOFT_ROW_TOL (1e-3 m) is the re-check's tolerance on a soft row, slack included: a keep-in
    row violated by 0.5 mm is flown, by 2 mm refused."""
    from qpmpc.mpc import SOFT_ROW_TOL

    assert SOFT_ROW_TOL == 1e-3
    ctrl, plant, x, t, prev = running
    real_solve = ctrl.backend.solve
    r0, r1 = ctrl.rows["tube"]

    def violating():
        z, y, res = real_solve()
        Az = ctrl.qp.A.matrix() @ z
        j = r0 + int(np.argmax(np.isfinite(ctrl.qp.u[r0:r1])))
        ctrl.qp.u[j] = Az[j] - excess
        return z, y, res

    ctrl.backend.solve = violating
    out = ctrl.step(x, t)
    ctrl.backend.solve = real_solve
    assert out.info.used_previous_plan is (not flown)
    assert (out.info.result.status is SolveStatus.SOLVED) is flown


def test_flown_inexact_plans_report_their_slack(running):
    ctrl, plant, x, t, prev = running
    real_solve = ctrl.backend.solve

    def early():
        z, y, res = real_solve()
        return z, y, SolveResult(SolveStatus.MAX_ITER, 2000, res.primal_residual, res.dual_residual, res.objective, res.solve_ms, "fake")

    ctrl.backend.solve = early
    out = ctrl.step(x, t)
    ctrl.backend.solve = real_solve
    assert not out.info.used_previous_plan and out.info.result.status is SolveStatus.MAX_ITER
    for g in ("box", "keep_out", "keep_in"):
        assert math.isfinite(out.info.slack[g]) and out.info.slack[g] >= 0.0
    assert out.info.slack["keep_out_rows_saturated"] is False
    assert out.info.believed_failed == tuple(FAILED.tolist())


def test_keep_out_saturation_is_reported(small_mission):
    """Issue 9, item 5: more ellipsoids within reach of a stage than reserved rows sets
    info.slack["keep_out_rows_saturated"] (both keep-outs of the small station are within 3 m of
    the start, one row is reserved)."""
    ctrl = LingerMPC(small_mission, 10.0, MPCSettings(horizon=10, keepout_rows=1, keepout_reach=5.0))
    out = ctrl.step(start_state(small_mission), 0.0)
    assert out.info.slack["keep_out_rows_saturated"] is True
    ctrl = LingerMPC(small_mission, 10.0, MPCSettings(horizon=10, keepout_rows=2, keepout_reach=5.0))
    out = ctrl.step(start_state(small_mission), 0.0)
    assert out.info.slack["keep_out_rows_saturated"] is False


def test_repeated_failures_keep_shifting_and_stay_safe(running):
    ctrl, plant, x, t, prev = running
    real = ctrl.backend.solve
    ctrl.backend.solve = _fake(np.full(ctrl.n_var, np.nan), SolveStatus.SOLVED, ctrl.n_con)
    before = ctrl.qp_failures
    for k in range(ctrl.N + 5):  # longer than the horizon: the plan is extended by its model
        out = ctrl.step(x, t + 0.1 * k)
        assert_safe_fallback(ctrl, out, before + k)
        x = plant.step(x, out.u)
    ctrl.backend.solve = real
    assert_recovers(ctrl, plant, x, t + 0.1 * (ctrl.N + 4), out)


def test_osqp_raising_inside_the_backend_is_a_failure(running, monkeypatch):
    ctrl, plant, x, t, prev = running

    monkeypatch.setattr(ctrl.backend._solver, "_solver", RaisingSolve(ctrl.backend._solver._solver, "osqp exploded"))
    before = ctrl.qp_failures
    out = ctrl.step(x, t)
    assert_safe_fallback(ctrl, out, before, SolveStatus.ERROR)
    assert "osqp exploded" in out.info.result.message
    monkeypatch.undo()
    assert_recovers(ctrl, plant, x, t, out)


def test_backend_solve_raising_does_not_escape_step(running):
    """Regression: _iterate called backend.solve() unguarded, so a raising backend crashed step()."""
    ctrl, plant, x, t, prev = running

    def boom():
        raise RuntimeError("backend bug")

    ctrl.backend.solve = boom
    before = ctrl.qp_failures
    out = ctrl.step(x, t)
    assert_safe_fallback(ctrl, out, before, SolveStatus.ERROR)


def test_invalid_qp_data_never_reaches_the_solver(running, monkeypatch):
    """A NaN in the bounds (here: the velocity limit) is caught before OSQP's update, which would
    otherwise silently re-solve the previous problem."""
    ctrl, plant, x, t, prev = running
    calls = []
    monkeypatch.setattr(ctrl.backend._solver, "update", lambda **kw: calls.append(kw))
    monkeypatch.setattr(ctrl, "_box_limits", lambda tk: (np.full(len(tk), np.nan), np.full(len(tk), ctrl.w_max)))
    before = ctrl.qp_failures
    out = ctrl.step(x, t)
    assert_safe_fallback(ctrl, out, before, SolveStatus.ERROR)
    assert "NaN" in out.info.result.message and not calls
    monkeypatch.undo()
    assert_recovers(ctrl, plant, x, t, out)


def test_genuinely_infeasible_qp_is_a_handled_failure(running):
    """Slacks capped at 0 (in OSQP's copy of the bounds only) and a stage-1 speed of 5 m/s
    demanded: primal infeasible for real; the controller falls back and then recovers."""
    ctrl, plant, x, t, prev = running
    real_update = ctrl.backend.update

    def update(**kw):
        problem = real_update(**kw)
        l, u = ctrl.qp.l.copy(), ctrl.qp.u.copy()
        s0, s1 = ctrl.rows["slack"]
        u[s0:s1] = 0.0
        b0 = ctrl.rows["box"][0]
        l[b0 + 3] = 5.0 - ctrl._xbar[1, 7]  # row 3 of stage 1: vx >= 5 m/s
        ctrl.backend._solver.update(l=l, u=u)
        return problem

    ctrl.backend.update = update
    before = ctrl.qp_failures
    out = ctrl.step(x, t)
    assert_safe_fallback(ctrl, out, before, SolveStatus.PRIMAL_INFEASIBLE)
    ctrl.backend.update = real_update
    assert_recovers(ctrl, plant, x, t, out)


def test_soft_rows_cannot_make_the_qp_infeasible(running):
    """Absurd soft requirements (10 m/s at every stage, a keep-in polygon 5 m smaller than the
    tube) are met by the slacks: the QP stays feasible (Clarabel, an interior-point method,
    solves it: large slacks, thrust within its hard box). OSQP's ADMM may only stop at max_iter on
    such data: a handled failure, checked too."""
    from qpmpc.solvers import ClarabelBackend

    ctrl, plant, x, t, prev = running
    real_update = ctrl.backend.update
    captured = {}

    def update(**kw):
        N = ctrl.N
        b0, b1 = ctrl.rows["box"]
        lb = ctrl.qp.l[b0:b1].reshape(N, 12)
        lb[:, 3:6] = 10.0 - ctrl._xbar[1:, 7:10]
        ctrl.qp.l[b0:b1] = lb.ravel()
        m0, m1 = ctrl.rows["tube"]
        ctrl.qp.u[m0:m1] -= 5.0
        captured["qp"] = QPData(copy.deepcopy(ctrl.qp.P), ctrl.qp.q.copy(), copy.deepcopy(ctrl.qp.A),
                                ctrl.qp.l.copy(), ctrl.qp.u.copy())
        captured["ub"] = ctrl._ubar.copy()
        return real_update(**kw)

    ctrl.backend.update = update
    before = ctrl.qp_failures
    out = ctrl.step(x, t)
    ctrl.backend.update = real_update
    if out.info.result.status is SolveStatus.SOLVED:
        assert out.info.slack["box"] > 1.0 and out.info.slack["keep_in"] > 1.0
    else:
        assert_safe_fallback(ctrl, out, before)
    qp = captured["qp"]
    z, _, res = ClarabelBackend(qp).solve()
    assert res.status is SolveStatus.SOLVED, res.message
    Az = qp.A.matrix() @ z
    assert np.all(Az >= qp.l - 1e-6) and np.all(Az <= qp.u + 1e-6)
    sl = z[ctrl.isl(1, 0): ctrl.isl(1, 0) + 3 * ctrl.N].reshape(ctrl.N, 3)
    assert sl[:, 0].max() > 1.0 and sl[:, 2].max() > 1.0          # box and keep-in slacks carry it
    U = z[ctrl.iu(0): ctrl.iu(0) + ctrl.N * ctrl.nu].reshape(ctrl.N, ctrl.nu) + captured["ub"]
    assert np.all(U >= -1e-6) and np.all(U <= ctrl.f_max + 1e-6) and np.all(np.abs(U[:, FAILED]) <= 1e-6)


@pytest.mark.parametrize("what", ["dynamics", "thrust", "slack", "initial"])
def test_hard_row_recheck_catches_a_tampered_solution(running, what):
    ctrl, plant, x, t, prev = running
    real_solve = ctrl.backend.solve

    def tampered():
        z, y, res = real_solve()
        assert res.status is SolveStatus.SOLVED
        z = z.copy()
        if what == "dynamics":
            z[ctrl.ix(5) + 1] += 0.05                    # position of stage 5 off its dynamics
        elif what == "thrust":
            k = ctrl.iu(3) + 2
            z[k] = ctrl.f_max[2] + 0.01 - ctrl._ubar[3, 2]  # u above f_max by 10 mN
        elif what == "slack":
            z[ctrl.isl(4, 1)] = -0.01
        else:
            z[ctrl.ix(0) + 7] += 0.01                    # initial velocity not the measured one
        return z, y, res

    ctrl.backend.solve = tampered
    before = ctrl.qp_failures
    out = ctrl.step(x, t)
    assert_safe_fallback(ctrl, out, before, SolveStatus.CONSTRAINT_VIOLATION)
    assert "hard and" in out.info.result.message and int(out.info.result.message.split()[0]) > 0
    ctrl.backend.solve = real_solve
    assert_recovers(ctrl, plant, x, t, out)


def test_recheck_accepts_a_solution_within_tolerance(running):
    """The re-check is not stricter than the solver: a 1e-5 perturbation of a state passes."""
    ctrl, plant, x, t, prev = running
    real_solve = ctrl.backend.solve

    def nudged():
        z, y, res = real_solve()
        z = z.copy()
        z[ctrl.ix(5) + 1] += 1e-5
        return z, y, res

    ctrl.backend.solve = nudged
    out = ctrl.step(x, t)
    assert out.info.result.status is SolveStatus.SOLVED and not out.info.used_previous_plan


@pytest.mark.parametrize("bad", ["nan", "inf", "quat_zero", "quat_double", "quat_slightly_off"])
def test_bad_measured_state_mid_flight(running, bad):
    """A measured state that cannot be used (non-finite, or a quaternion that is not unit: zero,
    [0, 0, 0, 2], norm 1.01) is a failed step with the shifted plan's command (issue 9: q =
    [0,0,0,2] and [0,0,0,0] were taken as valid)."""
    ctrl, plant, x, t, prev = running
    xb = x.copy()
    if bad == "nan":
        xb[8] = np.nan
    elif bad == "inf":
        xb[0] = np.inf
    elif bad == "quat_zero":
        xb[3:7] = 0.0
    elif bad == "quat_double":
        xb[3:7] = [0.0, 0.0, 0.0, 2.0]
    else:
        xb[3:7] *= 1.01
    before = ctrl.qp_failures
    out = ctrl.step(xb, t)
    assert_safe_fallback(ctrl, out, before, SolveStatus.NON_FINITE)
    assert_recovers(ctrl, plant, x, t, out)


def test_bad_measured_state_uses_the_shifted_plan(running):
    """Regression: on a bad state step() returned before shifting, so the plan labelled t0 = t
    started at the previous step's time and re-sent the command already applied."""
    ctrl, plant, x, t, prev = running
    xb = x.copy()
    xb[8] = np.nan
    out = ctrl.step(xb, t)
    np.testing.assert_allclose(out.plan.states[:-1], prev.plan.states[1:], atol=1e-12)
    np.testing.assert_allclose(out.u, prev.plan.inputs[1], atol=1e-12)


def test_bad_measured_state_on_the_first_step(small_mission):
    """Regression: a non-finite state on the first step raised TypeError (no plan yet)."""
    ctrl = LingerMPC(small_mission, 10.0, MPCSettings(horizon=10))
    out = ctrl.step(np.full(13, np.nan), 0.0)
    assert np.all(out.u == 0.0) and out.info.used_previous_plan and ctrl.qp_failures == 1
