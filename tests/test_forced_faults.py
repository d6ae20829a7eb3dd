"""Forced faults end to end (issue 5): the MPC, the monitor and the fallback together, with the
controller's RK4 model as the plant. Each fault must lead to a hold within one control period,
with no exception escaping and never an out-of-bounds command."""

import numpy as np
import pytest

from qpmpc.dynamics import Dynamics, RigidBodyModel, make_state
from qpmpc.mpc import LingerMPC, MPCSettings
from qpmpc.plan import SolveResult, SolveStatus
from safety import margins
from safety.monitor import Monitor


@pytest.fixture()
def loop(reference_mission):
    m = reference_mission
    ctrl = LingerMPC(m, 10.0, MPCSettings(horizon=20))
    mon = Monitor(m.station, m.vehicle, 0.1, keep_in=[(p.r, p.r_in) for p in m.points], check_deadline=False)
    plant = Dynamics(RigidBodyModel.from_vehicle(m.vehicle), 0.1)
    p0 = m.points[0]
    return ctrl, mon, plant, make_state(p0.r, p0.q)


def one_step(ctrl, mon, x, t, u_prev):
    out = ctrl.step(x, t)
    verdict = mon.check(t, x, out.plan, out.info, u_prev)
    u = mon.command(x if np.all(np.isfinite(x)) else np.full(13, np.nan)) if mon.latched else out.u
    return out, verdict, u


def fly_nominal(ctrl, mon, plant, x, n):
    t, u_prev = 0.0, None
    for _ in range(n):
        out, verdict, u = one_step(ctrl, mon, x, t, u_prev)
        assert verdict.ok, verdict.reason
        x = plant.step(x, u)
        u_prev, t = u, t + 0.1
    return x, t, u_prev


def assert_held_safely(mon, u, f_max):
    assert mon.latched
    assert np.all(np.isfinite(u)) and np.all(u >= 0.0) and np.all(u <= f_max)


@pytest.mark.parametrize("fault", ["nan_solution", "garbage_solution", "infeasible", "backend_raises"])
def test_bad_qp_results_hold_within_one_period(loop, fault):
    ctrl, mon, plant, x = loop
    x, t, u_prev = fly_nominal(ctrl, mon, plant, x, 30)
    n = ctrl.n_var
    if fault == "backend_raises":
        def bad():
            raise RuntimeError("solver crashed")
    else:
        z = {"nan_solution": np.full(n, np.nan), "garbage_solution": 1e9 * np.ones(n), "infeasible": np.zeros(n)}[fault]
        status = SolveStatus.PRIMAL_INFEASIBLE if fault == "infeasible" else SolveStatus.SOLVED
        bad = lambda: (z, np.zeros(ctrl.n_con), SolveResult(status, 10, 0.0, 0.0, 0.0, 0.1, "forced"))  # noqa: E731
    ctrl.backend.solve = bad
    out, verdict, u = one_step(ctrl, mon, x, t, u_prev)
    assert not verdict.ok and verdict.reason == "qp_invalid"
    assert_held_safely(mon, u, ctrl.f_max)
    # and it stays held, stepping towards rest, with the MPC still broken
    for k in range(50):
        x = plant.step(x, u)
        out, verdict, u = one_step(ctrl, mon, x, t + 0.1 * (k + 1), u)
        assert_held_safely(mon, u, ctrl.f_max)
    assert np.linalg.norm(x[7:10]) < 0.05


def test_a_budget_stopped_iterate_the_recheck_refuses_counts_as_a_failure_not_an_invalid_answer(loop):
    """Census rows 598 and 1966: 2000 OSQP iterations, the iterate refused by the re-check
    (CONSTRAINT_VIOLATION, claimed MAX_ITER) one to four seconds after an onset; judged invalid, it
    latched at once. It is a slow solve: the shifted plan is flown, and only a streak latches."""
    ctrl, mon, plant, x = loop
    x, t, u_prev = fly_nominal(ctrl, mon, plant, x, 30)
    n = ctrl.n_var
    real = ctrl.backend.solve
    ctrl.backend.solve = lambda: (np.ones(n), np.zeros(ctrl.n_con), SolveResult(SolveStatus.MAX_ITER, 2000, 0.03, 0.0, 0.0, 50.0, "forced"))
    for k in range(margins.MAX_CONSECUTIVE_QP_FAILURES - 1):
        out, verdict, u = one_step(ctrl, mon, x, t, u_prev)
        assert out.info.result.status is SolveStatus.CONSTRAINT_VIOLATION and out.info.result.claimed is SolveStatus.MAX_ITER
        assert verdict.ok and not mon.latched and out.info.used_previous_plan
        x = plant.step(x, u)
        t, u_prev = t + 0.1, u
    out, verdict, u = one_step(ctrl, mon, x, t, u_prev)
    assert not verdict.ok and verdict.reason == "qp_failures"
    assert_held_safely(mon, u, ctrl.f_max)
    ctrl.backend.solve = real


def test_nan_state_holds_within_one_period(loop):
    ctrl, mon, plant, x = loop
    x, t, u_prev = fly_nominal(ctrl, mon, plant, x, 30)
    bad = x.copy()
    bad[9] = np.nan
    out, verdict, u = one_step(ctrl, mon, bad, t, u_prev)
    assert not verdict.ok and verdict.reason == "non_finite_state"
    assert_held_safely(mon, u, ctrl.f_max)


def test_monitor_check_raising_holds_within_one_period(loop, monkeypatch):
    ctrl, mon, plant, x = loop
    x, t, u_prev = fly_nominal(ctrl, mon, plant, x, 30)

    def boom(*a, **k):
        raise RuntimeError("fcl exploded")

    monkeypatch.setattr(mon.world, "clearance", boom)
    out, verdict, u = one_step(ctrl, mon, x, t, u_prev)
    assert not verdict.ok and verdict.reason.startswith("monitor_error")
    assert_held_safely(mon, u, ctrl.f_max)
