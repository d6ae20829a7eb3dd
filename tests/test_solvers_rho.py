"""OsqpBackend's rho across solves: put back to its initial value before a solve when the
previous solve adapted it (``reset_rho``; on in "osqp+piqp", off in plain "osqp"), so a warm-started solve starts where a
fresh setup would instead of at the rho the last (hard) QP adapted to (docs/bench.md, "The worst
case"). Iteration counts are deterministic for a given osqp version."""

from __future__ import annotations

import numpy as np
import pytest

from qpmpc.mpc import LingerMPC, MPCSettings
from qpmpc.qp import QPData, SparseBuilder
from qpmpc.solvers import DEFAULT_RESET_RHO, OsqpBackend


def hard_qp(n=30, seed=0) -> QPData:
    """A random sparse QP whose ADMM solve adapts rho (large linear cost, box rows)."""
    rng = np.random.default_rng(seed)
    P = SparseBuilder((n, n), upper=True)
    P.add("d", np.arange(n), np.arange(n))
    P.freeze()
    P.values[:] = rng.uniform(0.01, 1.0, n)
    m = 2 * n
    cols = np.array([np.sort(rng.choice(n, 3, replace=False)) for _ in range(m)]).ravel()
    A = SparseBuilder((m, n))
    A.add("a", np.repeat(np.arange(m), 3), cols)
    A.freeze()
    A.values[:] = rng.normal(size=3 * m)
    return QPData(P, 100.0 * rng.normal(size=n), A, np.full(m, -1.0), np.full(m, 1.0))


def solves(reset: bool, k: int = 3, seed: int = 0):
    qp = hard_qp(seed=seed)
    b = OsqpBackend(qp, rho=0.5, max_iter=4000, reset_rho=reset)
    its = []
    for _ in range(k):
        b.warm_start(np.zeros(qp.P.shape[0]), np.zeros(qp.A.shape[0]))
        _, _, res = b.solve()
        assert res.status.ok
        its.append(res.iterations)
    return its, b


def test_reset_rho_makes_a_repeated_solve_start_from_the_initial_rho():
    its, b = solves(True)
    # the first solve adapted rho; each later one starts again from rho = 0.5 with the same
    # data and warm start, so it repeats the first solve exactly
    assert its[1] == its[0] and its[2] == its[0], its
    assert b.rho_resets == 2 and b.reset_rho and b.rho0 == 0.5


def test_without_reset_the_adapted_rho_carries_over():
    its, b = solves(False)
    assert its[1] != its[0], its  # started from the rho the first solve adapted to
    assert b.rho_resets == 0


def test_no_reset_when_rho_was_not_adapted():
    # seed 3: this QP's solve never adapts rho, so no reset (and no extra factorization)
    its, b = solves(True, seed=3)
    assert b.rho_resets == 0 and its[0] == its[1] == its[2]


def test_plain_osqp_keeps_rho_unless_asked_and_osqp_piqp_resets_it(small_mission):
    assert DEFAULT_RESET_RHO is False
    assert LingerMPC(small_mission, 10.0, MPCSettings(horizon=10)).backend.reset_rho is False
    c = LingerMPC(small_mission, 10.0, MPCSettings(horizon=10, solver_settings={"reset_rho": True}))
    assert c.backend.reset_rho is True
    assert "reset_rho" not in c.backend.settings  # ours, never handed to OSQP
    pytest.importorskip("piqp")
    assert LingerMPC(small_mission, 10.0, MPCSettings(horizon=10, solver="osqp+piqp")).backend.reset_rho is True
