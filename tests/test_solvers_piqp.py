"""qpmpc/solvers.py PiqpBackend: PIQP behind the controller's backend interface.

The row split (equalities, variable bounds, two-sided rows), the duals in OSQP's convention, a new
setup only when the set of equality rows changes, unused rows without PIQP's warning, and a
closed loop whose plan matches OSQP's. Skipped as a whole where the optional piqp package is
missing (it is a dependency of the ``[bench]`` extra, not of the library)."""

from __future__ import annotations

import copy
from pathlib import Path

import numpy as np
import pytest

pytest.importorskip("piqp")

from qpmpc.errors import InvalidArgumentError, SolverError
from qpmpc.mpc import LingerMPC, MPCSettings
from qpmpc.plan import SolveStatus
from qpmpc.qp import QPData, SparseBuilder
from qpmpc.solvers import OsqpBackend, PiqpBackend, make_backend
from sim.bench import fly_model


def qp3(l, u, a0=1.0):
    """min 1/2 |z|^2 + q z over z in R^3 s.t. l <= A z <= u with rows
    0: a0 z0 (a bound row), 1: z1 (a bound row), 2: z0 + z1 + z2 (a general row),
    3: z0 - z2 (a general row), 4: z2 (a bound row)."""
    P = SparseBuilder((3, 3), upper=True)
    P.add("d", [0, 1, 2], [0, 1, 2])
    P.freeze()
    P.values[:] = 1.0
    A = SparseBuilder((5, 3))
    A.add("a", [0, 1, 2, 2, 2, 3, 3, 4], [0, 1, 0, 1, 2, 0, 2, 2])
    A.freeze()
    A.values[:] = [a0, 1.0, 1.0, 1.0, 1.0, 1.0, -1.0, 1.0]
    return QPData(P, np.array([-1.0, -2.0, -3.0]), A, np.array(l, float), np.array(u, float))


def osqp_reference(qp):
    b = OsqpBackend(copy.deepcopy(qp), eps_abs=1e-10, eps_rel=1e-10, max_iter=100_000, polishing=True)
    return b.solve()


@pytest.mark.parametrize("a0", [1.0, -2.0])
def test_piqp_matches_osqp_primal_and_dual_in_osqp_convention(a0):
    inf = np.inf
    qp = qp3([-inf, 0.0, -inf, -0.5, -inf], [inf, 1.5, 2.0, inf, 1.2], a0=a0)
    zo, yo, ro = osqp_reference(qp)
    assert ro.status is SolveStatus.SOLVED
    b = PiqpBackend(qp)
    assert b.update(Px=qp.P.data(), Ax=qp.A.data()) is None
    z, y, res = b.solve()
    assert res.status is SolveStatus.SOLVED and 0 < res.iterations < 50 and res.solve_ms >= 0
    np.testing.assert_allclose(z, zo, atol=1e-6)
    np.testing.assert_allclose(y, yo, atol=1e-5)
    # stationarity in OSQP's convention: P z + q + A' y = 0
    r = qp.full_P() @ z + qp.q + qp.A.matrix().T @ y
    assert np.abs(r).max() <= 1e-6
    assert y[2] > 0  # row 2 binds at its upper bound: a positive multiplier, as OSQP's
    assert b.setups == 1


def test_piqp_sets_up_again_only_when_the_equality_rows_change():
    inf = np.inf
    qp = qp3([-inf, 0.0, -inf, -inf, -inf], [inf, 1.5, inf, inf, inf])
    b = PiqpBackend(qp)
    for q in ([-1.0, -2.0, -3.0], [-0.5, -1.0, -1.0]):
        qp.q[:] = q
        assert b.update(Px=qp.P.data(), Ax=qp.A.data()) is None
        z, _, res = b.solve()
        assert res.status is SolveStatus.SOLVED
        # to PIQP's stated accuracy (the backend's duality-gap tolerance is 1e-6)
        np.testing.assert_allclose(z, np.clip(-np.array(q), [-inf, 0.0, -inf], [inf, 1.5, inf]), atol=5e-6)
    assert b.setups == 1  # values only: PIQP's update
    # pin z1 to 0 (a thruster believed dead: l = u = 0 on its bound row): a new split, one setup
    qp.l[1] = qp.u[1] = 0.0
    assert b.update(Px=qp.P.data(), Ax=qp.A.data()) is None
    z, y, res = b.solve()
    assert res.status is SolveStatus.SOLVED and b.setups == 2
    np.testing.assert_allclose(z, [0.5, 0.0, 1.0], atol=1e-6)
    assert y[1] == pytest.approx(1.0, abs=1e-6)  # P z + q + a y = 0 on z1: 0 - 1 + y = 0
    # the same split again: no setup
    qp.q[:] = [-1.0, -1.0, -1.0]
    assert b.update(Px=qp.P.data(), Ax=qp.A.data()) is None
    assert b.solve()[2].status is SolveStatus.SOLVED and b.setups == 2


def test_piqp_unused_rows_are_dropped_without_piqps_warning(capfd):
    inf = np.inf
    qp = qp3([-inf, -inf, -inf, -inf, -inf], [inf, inf, inf, inf, inf])
    b = PiqpBackend(qp)
    assert b.update(Px=qp.P.data(), Ax=qp.A.data()) is None
    z, _, res = b.solve()
    assert res.status is SolveStatus.SOLVED
    np.testing.assert_allclose(z, [1.0, 2.0, 3.0], atol=1e-6)
    out, err = capfd.readouterr()
    assert "infinity" not in out + err, out + err


def test_piqp_refuses_bad_data_and_settings():
    inf = np.inf
    qp = qp3([-inf, 0.0, -inf, -inf, -inf], [inf, 1.5, inf, inf, inf])
    with pytest.raises(SolverError, match="unknown PIQP setting"):
        PiqpBackend(qp, rho=0.5)
    with pytest.raises(SolverError, match="kkt_solver"):
        PiqpBackend(qp, kkt_solver="magic")
    b = make_backend("piqp", qp, kkt_solver="sparse_ldlt")
    assert isinstance(b, PiqpBackend)
    qp.l[1] = 2.0  # l > u: reported, never solved as the previous problem
    assert "lower bound above upper bound" in b.update(Px=qp.P.data(), Ax=qp.A.data())
    with pytest.raises(SolverError, match="no time limit"):
        b.set_limits(time_limit=0.05)
    b.set_limits(max_iter=3)
    qp.l[1] = 0.0
    qp.l[2] = qp.u[2] = 0.0  # an equality row: a new setup, which keeps max_iter
    assert b.update(Px=qp.P.data(), Ax=qp.A.data()) is None
    assert b.solve()[2].status is SolveStatus.MAX_ITER


def test_settings_accept_piqp_and_refuse_a_time_limit_with_it():
    assert MPCSettings(solver="piqp").solver == "piqp"
    with pytest.raises(InvalidArgumentError, match="MPCSettings.time_limit.*PIQP"):
        MPCSettings(solver="piqp", time_limit=0.05)
    with pytest.raises(InvalidArgumentError, match="MPCSettings.solver.*'piqp'"):
        MPCSettings(solver="gurobi")


def test_piqp_closed_loop_plan_matches_osqp(small_mission):
    """The small mission's first 6 s (keep-out rows binding from about 2 s): with PIQP every step
    is solved, the plan is feasible for the controller's own re-check, and commands and flown
    positions match OSQP's within OSQP's tolerance; PIQP is set up once."""
    runs = {}
    for solver in ("osqp", "piqp"):
        ctrl = LingerMPC(small_mission, 10.0, MPCSettings(horizon=20, solver=solver))
        us, xs, plans = [], [], []
        for t, x, out, ms in fly_model(ctrl, small_mission, 60):
            assert out.info.result.status is SolveStatus.SOLVED, (solver, t, out.info.result.message)
            assert not out.info.used_previous_plan
            us.append(out.u)
            xs.append(x)
            plans.append(out.plan.positions)
        assert ctrl.qp_failures == 0
        runs[solver] = np.array(us), np.array(xs), np.array(plans), ctrl
    (uo, xo, po, _), (up, xp, pp, cp) = runs["osqp"], runs["piqp"]
    assert cp.backend.name == "piqp" and cp.backend.setups == 1
    assert np.max(uo) > 0.01
    np.testing.assert_allclose(up, uo, atol=1e-3)             # N; f_max = 0.5 N
    np.testing.assert_allclose(xp[:, 0:3], xo[:, 0:3], atol=1e-4)
    np.testing.assert_allclose(pp, po, atol=1e-3)             # the whole planned path [m]
    assert np.all(cp.ellipsoids.level(pp[:, 1:].reshape(-1, 3)) >= 1.0)


def _stored_qp(path) -> QPData:
    """A QP stored as CSC arrays (P upper triangle) in the controller's form."""
    d = np.load(path)
    out = []
    for k in ("P", "A"):
        shape = tuple(int(v) for v in d[f"{k}_shape"])
        indptr, indices = d[f"{k}_indptr"], d[f"{k}_indices"]
        b = SparseBuilder(shape, upper=(k == "P"))
        b.add("all", indices, np.repeat(np.arange(shape[1]), np.diff(indptr)))
        b.freeze()
        b.values[:] = d[f"{k}_data"]  # added in CSC order: the gather is the identity
        out.append(b)
    return QPData(out[0], d["q"].copy(), out[1], d["l"].copy(), d["u"].copy())


def test_piqp_solves_the_flyby_qp_whose_duality_gap_test_stalled():
    """tests/data/piqp_gap_stall.npz: step 1555 of the flyby-nominal suite flight (PIQP in the
    loop). At PIQP's default duality-gap tolerances (1e-8 absolute) it ran to the iteration limit
    with residuals ~1e-12 and a gap ~2e-7; the backend's 1e-6 solves it in ~15 iterations, at the
    optimum OSQP finds at tight tolerances."""
    qp = _stored_qp(Path(__file__).parent / "data" / "piqp_gap_stall.npz")
    assert np.array_equal(qp.A.data(), np.load(Path(__file__).parent / "data" / "piqp_gap_stall.npz")["A_data"])
    b = PiqpBackend(qp)
    b.set_limits(max_iter=2000)
    assert b.update(Px=qp.P.data(), Ax=qp.A.data()) is None
    z, _, res = b.solve()
    assert res.status is SolveStatus.SOLVED and res.iterations <= 40, (res.status, res.iterations)
    zo, _, ro = OsqpBackend(copy.deepcopy(qp), eps_abs=1e-7, eps_rel=1e-7, max_iter=50_000, rho=0.1).solve()
    assert ro.status is SolveStatus.SOLVED
    assert abs(qp.objective(z) - qp.objective(zo)) <= 1e-6
    Az = qp.A.matrix() @ z
    assert np.all(Az >= qp.l - 1e-6) and np.all(Az <= qp.u + 1e-6)
