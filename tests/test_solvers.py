"""qpmpc/solvers.py: OSQP and Clarabel agree on the controller's QPs, closed loops with either give
nearly the same commands, and every backend failure is a status, never a crash."""

from __future__ import annotations

import copy

import numpy as np
import osqp
import pytest
from _helpers import RaisingSolve

from qpmpc.errors import SolverError
from qpmpc.mpc import LingerMPC, MPCSettings
from qpmpc.plan import SolveStatus
from qpmpc.qp import QPData, SparseBuilder
from qpmpc.solvers import ClarabelBackend, OsqpBackend, make_backend
from sim.bench import fly_model

TIGHT = dict(eps_abs=1e-7, eps_rel=1e-7, max_iter=50_000, polishing=True, verbose=False)


def snapshot(qp: QPData) -> QPData:
    return QPData(copy.deepcopy(qp.P), qp.q.copy(), copy.deepcopy(qp.A), qp.l.copy(), qp.u.copy())


def capture_qps(mission, steps, at):
    ctrl = LingerMPC(mission, 10.0, MPCSettings(horizon=20))
    snaps = []
    for k, (t, x, out, ms) in enumerate(fly_model(ctrl, mission, steps)):
        if k in at:  # the QP of this step, whether or not the controller's own solve converged
            z = None if out.info.used_previous_plan else ctrl._z_prev.copy()
            snaps.append((snapshot(ctrl.qp), ctrl, z))
    return snaps


@pytest.fixture(scope="module")
def captured(reference_mission, small_mission):
    """QPs of several steps of two flights (the small one with binding keep-out rows)."""
    a = capture_qps(reference_mission, 36, {0, 5, 20, 35})
    b = capture_qps(small_mission, 120, {10, 60, 90, 119})
    return a + b


def test_osqp_and_clarabel_agree_on_captured_qps(captured):
    for qp, ctrl, _ in captured:
        s = osqp.OSQP()
        s.setup(qp.P.matrix(), qp.q, qp.A.matrix(), qp.l, qp.u, **TIGHT)
        r = s.solve()
        assert r.info.status_val == 1, r.info.status
        zc, yc, res = ClarabelBackend(snapshot(qp)).solve()
        assert res.status is SolveStatus.SOLVED, res.message
        zo = r.x
        fo, fc = qp.objective(zo), qp.objective(zc)
        # objective: relative to the size of its terms (0.5 z'Pz + sum |q_i z_i|; the objective
        # itself can be near 0 as a difference of terms). Measured agreement ~1e-8 .. 6e-6.
        scale = 0.5 * zc @ (qp.full_P() @ zc) + np.abs(qp.q * zc).sum()
        # plus the first-order objective change OSQP's own primal residual allows (multiplier
        # times residual): on ill-conditioned steps (large slack multipliers) that term dominates
        slack = np.abs(r.y).max() * r.info.prim_res
        assert abs(fo - fc) <= 1e-5 * scale + slack, (fo, fc, scale, slack)
        # solution: max deviation (m, m/s, rad, N) and relative norm. Some directions are only
        # weakly determined by the cost (measured up to 3e-3 relative on a keep-out-bound step),
        # but the command that is applied, u_0, agrees to micronewtons
        if r.info.status_polish == 1:
            # a polished OSQP solution is the exact active-set solution: compare it entrywise.
            # (Where polishing fails, OSQP is only ADMM-accurate, and weakly determined
            # far-horizon directions may differ by ~1e-4; the objective, u_0 and feasibility
            # checks below still apply.)
            assert np.max(np.abs(zo - zc)) <= 1e-4
            assert np.linalg.norm(zo - zc) <= 1e-2 * max(np.linalg.norm(zc), 1e-2)
        u0 = slice(ctrl.iu(0), ctrl.iu(0) + ctrl.nu)
        # the applied command: micronewtons when polished, 0.1 mN (2e-4 of f_max) otherwise
        np.testing.assert_allclose(zo[u0], zc[u0], atol=2e-5 if r.info.status_polish == 1 else 1e-4)
        # both feasible for the captured data (within tolerance)
        Az = qp.A.matrix() @ zc
        assert np.all(Az >= qp.l - 1e-6) and np.all(Az <= qp.u + 1e-6)


def test_controller_solution_is_near_the_reference_optimum(captured):
    """The warm-started, 1e-4-tolerance OSQP solve inside the controller is near Clarabel's."""
    checked = 0
    for qp, ctrl, zk in captured:
        if zk is None:  # that step's own solve failed (a handled failure): nothing to compare
            continue
        zc, _, res = ClarabelBackend(snapshot(qp)).solve()
        assert res.status.ok
        u0 = slice(ctrl.iu(0), ctrl.iu(0) + ctrl.nu)
        assert np.max(np.abs(zk[u0] - zc[u0])) <= 5e-3  # N, on f_max = 0.5 N
        checked += 1
    assert checked >= len(captured) - 2


@pytest.mark.parametrize("mission_name", ["reference_mission", "small_mission"])
def test_clarabel_closed_loop_gives_nearly_the_osqp_commands(request, mission_name):
    mission = request.getfixturevalue(mission_name)
    runs = {}
    for solver in ("osqp", "clarabel"):
        ctrl = LingerMPC(mission, 10.0, MPCSettings(horizon=20, solver=solver))
        us, xs = [], []
        for t, x, out, ms in fly_model(ctrl, mission, 25):
            assert out.info.result.status is SolveStatus.SOLVED, (solver, t, out.info.result.message)
            us.append(out.u)
            xs.append(x)
        assert ctrl.qp_failures == 0
        runs[solver] = np.array(us), np.array(xs)
    (uo, xo), (uc, xc) = runs["osqp"], runs["clarabel"]
    assert np.max(uo) > 0.01, "the flight must command something"
    np.testing.assert_allclose(uo, uc, atol=2e-3)            # N; f_max = 0.5 N
    np.testing.assert_allclose(xo[:, 0:3], xc[:, 0:3], atol=1e-4)


# ---------------------------------------------------------------------------------------------
# backend units
# ---------------------------------------------------------------------------------------------
def tiny_qp(l, u):
    """min 1/2 |z|^2 + q z  s.t.  l <= [1 0; 0 1; 1 1] z <= u."""
    P = SparseBuilder((2, 2), upper=True)
    P.add("d", [0, 1], [0, 1])
    P.freeze()
    P.values[:] = 1.0
    A = SparseBuilder((3, 2))
    A.add("a", [0, 1, 2, 2], [0, 1, 0, 1])
    A.freeze()
    A.values[:] = 1.0
    return QPData(P, np.array([-1.0, -1.0]), A, np.array(l, float), np.array(u, float))


def test_osqp_backend_solves_and_reports():
    qp = tiny_qp([0, 0, -np.inf], [10, 10, 1.0])
    b = OsqpBackend(qp, eps_abs=1e-8, eps_rel=1e-8)
    z, y, res = b.solve()
    assert res.status is SolveStatus.SOLVED and res.iterations > 0 and res.solve_ms >= 0
    np.testing.assert_allclose(z, [0.5, 0.5], atol=1e-5)
    assert y[2] > 0  # active upper bound: positive multiplier (OSQP convention)


def test_osqp_backend_primal_infeasible():
    qp = tiny_qp([0, 0, 3.0], [1, 1, np.inf])  # z <= 1 each but z0 + z1 >= 3
    z, y, res = OsqpBackend(qp).solve()
    assert res.status is SolveStatus.PRIMAL_INFEASIBLE
    zc, _, rc = ClarabelBackend(tiny_qp([0, 0, 3.0], [1, 1, np.inf])).solve()
    assert rc.status is not SolveStatus.SOLVED and not np.any(np.isfinite(zc))


def test_osqp_backend_refuses_bad_updates_instead_of_resolving_the_old_problem():
    qp = tiny_qp([0, 0, -np.inf], [10, 10, 1.0])
    b = OsqpBackend(qp)
    qp.l[0], qp.u[0] = 2.0, 1.0                     # l > u
    assert "lower bound above upper bound" in b.update()
    qp.l[0], qp.u[0] = 0.0, 10.0
    qp.q[1] = np.nan
    assert "q has non-finite" in b.update()
    qp.q[1] = -1.0
    assert "A has non-finite" in b.update(Ax=np.array([1.0, np.nan, 1.0, 1.0]))
    assert "P has non-finite" in b.update(Px=np.array([np.inf, 1.0]))
    qp.l[2] = np.nan
    assert "NaN" in b.update()
    qp.l[2] = -np.inf
    assert b.update() is None
    with pytest.raises(SolverError):
        OsqpBackend(tiny_qp([1, 0, 0], [0, 1, 1]))   # set up with l > u


def test_osqp_backend_turns_an_exception_into_an_error_status(monkeypatch):
    b = OsqpBackend(tiny_qp([0, 0, -np.inf], [10, 10, 1.0]))

    monkeypatch.setattr(b._solver, "_solver", RaisingSolve(b._solver._solver, "workspace corrupted"))
    z, y, res = b.solve()
    assert res.status is SolveStatus.ERROR and "workspace corrupted" in res.message
    assert np.all(np.isnan(z)) and z.shape == (2,) and y.shape == (3,)


def test_osqp_backend_iteration_limit():
    qp = tiny_qp([0, 0, -np.inf], [10, 10, 1.0])
    b = OsqpBackend(qp, eps_abs=1e-12, eps_rel=1e-12, check_termination=1, adaptive_rho=False)
    b.set_limits(max_iter=2)
    _, _, res = b.solve()
    assert res.status is SolveStatus.MAX_ITER


def test_make_backend():
    qp = tiny_qp([0, 0, -np.inf], [10, 10, 1.0])
    assert isinstance(make_backend("osqp", qp), OsqpBackend)
    assert isinstance(make_backend("clarabel", qp), ClarabelBackend)
    with pytest.raises(SolverError, match="unknown QP backend"):
        make_backend("gurobi", qp)


def test_clarabel_backend_matches_the_analytic_solution():
    qp = tiny_qp([0, 0, 1.0], [10, 10, 1.0])  # z0 + z1 = 1 as an equality row
    z, y, res = ClarabelBackend(qp).solve()
    assert res.status is SolveStatus.SOLVED
    np.testing.assert_allclose(z, [0.5, 0.5], atol=1e-7)
    assert y[2] == pytest.approx(0.5, abs=1e-6)   # d/dz (1/2|z|^2 - 1.z) = z - 1 = -y -> y = 0.5
    assert res.objective == pytest.approx(qp.objective(z))


def test_clarabel_backend_without_equality_rows():
    """Regression: qpsolvers' residual of an empty equality block raised ValueError."""
    qp = tiny_qp([0, 0, -np.inf], [10, 10, 1.0])
    z, y, res = ClarabelBackend(qp).solve()
    assert res.status is SolveStatus.SOLVED
    np.testing.assert_allclose(z, [0.5, 0.5], atol=1e-7)


def _qp_pair():
    qp = tiny_qp([0, 0, -np.inf], [10, 10, 1.0])
    return OsqpBackend(qp, eps_abs=1e-9, eps_rel=1e-9), qp


def test_osqp_private_path_is_used_with_the_pinned_version_and_matches_the_public_api():
    """Issue 9, item 10: the private extension object is called only for the osqp versions it was
    tested with (1.x), and it answers as the public API does, update after update."""
    import osqp

    from qpmpc.solvers import OSQP_PRIVATE_API_VERSIONS

    assert osqp.__version__.startswith(OSQP_PRIVATE_API_VERSIONS)
    priv, qp = _qp_pair()
    pub, qp2 = _qp_pair()
    assert priv._use_raw and priv._raw is priv._solver._solver
    pub._use_raw = False
    assert pub._raw is None
    for u3 in (1.0, 0.4, 2.5):
        for b, q in ((priv, qp), (pub, qp2)):
            q.u[2] = u3
            q.A.values[:] = [1.0, 1.0, 1.0, 2.0] if u3 == 0.4 else 1.0
            assert b.update(Ax=q.A.data()) is None
        zp, yp, rp = priv.solve()
        zq, yq, rq = pub.solve()
        assert rp.status is rq.status is SolveStatus.SOLVED
        np.testing.assert_allclose(zp, zq, atol=1e-9)
        np.testing.assert_allclose(yp, yq, atol=1e-9)
        assert rp.iterations == rq.iterations


def test_osqp_other_versions_get_the_public_api(monkeypatch):
    import osqp

    monkeypatch.setattr(osqp, "__version__", "2.0.0")
    b, qp = _qp_pair()
    assert not b._use_raw and b._raw is None
    z, y, res = b.solve()
    assert res.status is SolveStatus.SOLVED
    np.testing.assert_allclose(z, [0.5, 0.5], atol=1e-5)
    qp.u[2] = 0.4
    assert b.update() is None
    z, y, res = b.solve()
    np.testing.assert_allclose(z, [0.2, 0.2], atol=1e-5)
