"""OsqpBackend's fallback: a QP that OSQP has not solved within ``fallback_after`` iterations is
finished by PIQP on the same data (docs/bench.md, "The worst case"), so a binding keep-out or a
fault never runs OSQP into the controller's iteration budget."""

from __future__ import annotations

import copy

import numpy as np
import pytest
from test_solvers_rho import hard_qp

from qpmpc.errors import SolverError
from qpmpc.plan import SolveStatus
from qpmpc.mpc import LingerMPC, MPCSettings
from qpmpc.solvers import DEFAULT_FALLBACK_AFTER, OsqpBackend, OsqpPiqpBackend, make_backend

pytest.importorskip("piqp")


def test_fallback_finishes_a_qp_osqp_did_not_solve_in_time():
    qp = hard_qp()
    ref_z, _, ref = OsqpBackend(copy.deepcopy(qp), eps_abs=1e-9, eps_rel=1e-9, max_iter=100_000, polishing=True).solve()
    assert ref.status is SolveStatus.SOLVED and ref.iterations > 50
    plain = OsqpBackend(copy.deepcopy(qp), rho=0.5)
    plain.set_limits(max_iter=20)
    assert plain.solve()[2].status is SolveStatus.MAX_ITER  # OSQP alone: stopped by the budget
    b = OsqpBackend(qp, rho=0.5, fallback="piqp", fallback_after=20)
    b.set_limits(max_iter=2000)
    assert b.update(Px=qp.P.data(), Ax=qp.A.data()) is None
    z, y, res = b.solve()
    assert res.status is SolveStatus.SOLVED and b.fallbacks == 1
    assert 20 < res.iterations <= 20 + 40  # OSQP's 20, then PIQP's
    assert "osqp stopped at 20 iterations" in res.message and "piqp" in res.message
    np.testing.assert_allclose(z, ref_z, atol=1e-5)
    r = qp.full_P() @ z + qp.q + qp.A.matrix().T @ y  # the duals in OSQP's convention
    assert np.abs(r).max() <= 1e-5
    # an easy QP (no linear cost: the optimum is the cold start itself) stays with OSQP
    easy = hard_qp()
    easy.q[:] = 0.0
    e = OsqpBackend(easy, rho=0.5, fallback="piqp", fallback_after=20)
    z2, _, res2 = e.solve()
    assert res2.status is SolveStatus.SOLVED and res2.iterations <= 20 and e.fallbacks == 0
    assert "piqp" not in res2.message and np.abs(z2).max() <= 1e-4


@pytest.mark.parametrize("kw, fragment", [({"fallback": "gurobi"}, "fallback"), ({"fallback": "piqp", "fallback_after": 0}, "fallback_after"),
                                          ({"fallback": "piqp", "fallback_after": 2.5}, "fallback_after")])
def test_bad_fallback_settings_are_refused(kw, fragment):
    with pytest.raises(SolverError, match=fragment):
        OsqpBackend(hard_qp(), **kw)


def test_binding_corridor_with_the_fallback_never_reaches_the_budget():
    """The binding corridor's first 18 s (the first bend round the keep-outs, where OSQP alone
    needed up to its 2000 iterations): with the fallback every step is solved, in at most
    fallback_after + PIQP's few iterations. On the schedule's straight reference
    (``reference_clearance = 0``): the bent one makes these steps easy for OSQP alone (at most
    50 iterations), and the fallback would not be exercised."""
    from sim import bench_suite as bs

    (fc,) = [c for c in bs.CLASSES if c.name == "corridor-8-binding"]
    fl = bs.fly_class(fc, max_time=18.0, overrides={"solver_settings": {"fallback": "piqp", "fallback_after": 100},
                                                    "reference_clearance": 0.0})
    it = np.array([s["iterations"] for s in fl.samples])
    assert len(it) == 181 and fl.qp_failures == 0
    assert all(s["status"] == "solved" for s in fl.samples)
    assert it.max() <= 100 + 40, it.max()
    assert np.sum(it > 100) >= 1  # the fallback was needed on the bend


def test_the_osqp_piqp_backend_is_osqp_with_the_fallback(small_mission):
    b = make_backend("osqp+piqp", hard_qp(), rho=0.5)
    assert isinstance(b, OsqpPiqpBackend) and b.name == "osqp+piqp"
    assert b.fallback == "piqp" and b.fallback_after == DEFAULT_FALLBACK_AFTER == 200 and b.reset_rho
    with pytest.raises(SolverError, match="falls back to piqp"):
        make_backend("osqp+piqp", hard_qp(), fallback=None)
    # the controller gives it OSQP's settings (its rho), as it gives them to plain OSQP
    c = LingerMPC(small_mission, 10.0, MPCSettings(horizon=10, solver="osqp+piqp", osqp_rho=0.3))
    assert c.backend.name == "osqp+piqp" and c.backend.rho0 == 0.3
    assert c.backend.settings["max_iter"] == 200  # OSQP's own limit: fallback_after under the 2000 budget


def test_after_a_fallback_the_next_qps_go_to_piqp_and_osqp_resumes_with_current_data():
    qp = hard_qp()
    b = OsqpBackend(qp, rho=0.5, fallback="piqp", fallback_after=20, fallback_hold=2)
    b.set_limits(max_iter=2000)

    def step(scale):
        qp.q[:] = hard_qp().q * scale
        assert b.update(Px=qp.P.data(), Ax=qp.A.data()) is None
        if scale == 0.0:  # the optimum is 0: started there, OSQP needs no iterations to speak of
            b.warm_start(np.zeros(qp.P.shape[0]), np.zeros(qp.A.shape[0]))
        z, _, res = b.solve()
        ref, _, rr = OsqpBackend(copy.deepcopy(qp), eps_abs=1e-9, eps_rel=1e-9, max_iter=100_000, polishing=True).solve()
        assert res.status is SolveStatus.SOLVED and rr.status is SolveStatus.SOLVED
        np.testing.assert_allclose(z, ref, atol=1e-5)  # every answer is this step's QP's
        return res

    r0 = step(1.0)
    assert "osqp stopped at 20" in r0.message and b.fallbacks == 1
    r1, r2 = step(0.9), step(0.8)  # held: PIQP alone, OSQP not told (its data is stale)
    assert "held" in r1.message and "held" in r2.message and b.held == 2 and r1.iterations <= 40
    # the hold is over: OSQP gets the whole current QP (told of nothing during the hold, it
    # would still have the first QP's linear cost); an easy one stays with it
    r3 = step(0.0)
    assert "piqp" not in r3.message and b.held == 2 and b.fallbacks == 1
    # fallback_hold = 0: no hold
    c = OsqpBackend(hard_qp(), rho=0.5, fallback="piqp", fallback_after=20, fallback_hold=0)
    c.solve()
    c.solve()
    assert c.fallbacks == 2 and c.held == 0
    with pytest.raises(SolverError, match="fallback_hold"):
        OsqpBackend(hard_qp(), fallback="piqp", fallback_hold=-1)
