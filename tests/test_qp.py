"""qpmpc/qp.py and the controller's fixed-sparsity QP: the CSC patterns never change, OSQP is set
up once and only updated, and the dynamics blocks drop only entries that are exactly zero."""

from __future__ import annotations

import numpy as np
import osqp
import pytest
import scipy.sparse as sp

from qpmpc.dynamics import NDX
from qpmpc.mpc import LingerMPC, MPCSettings, _structural_mask
from qpmpc.qp import QPData, SparseBuilder
from qpmpc.rotation import quat_normalize
from sim.bench import fly_model


# ---------------------------------------------------------------------------------------------
# SparseBuilder
# ---------------------------------------------------------------------------------------------
def test_sparse_builder_pattern_and_values_match_scipy(rng):
    B = SparseBuilder((5, 7))
    r1, c1 = np.array([0, 3, 4]), np.array([6, 0, 2])
    r2, c2 = np.array([1, 1, 2, 4]), np.array([1, 5, 5, 0])
    s1 = B.add("one", r1, c1)
    s2 = B.add("two", r2, c2)
    B.freeze()
    v1, v2 = rng.normal(size=3), rng.normal(size=4)
    B.values[s1] = v1
    B.values[s2] = v2
    ref = sp.coo_matrix((np.r_[v1, v2], (np.r_[r1, r2], np.r_[c1, c2])), shape=(5, 7)).tocsc()
    ref.sort_indices()
    M = B.matrix()
    np.testing.assert_array_equal(M.indices, ref.indices)
    np.testing.assert_array_equal(M.indptr, ref.indptr)
    np.testing.assert_array_equal(M.data, ref.data)
    np.testing.assert_array_equal(B.data(), ref.data)
    assert B.nnz == 7


def test_sparse_builder_keeps_explicit_zeros():
    B = SparseBuilder((3, 3))
    B.add("d", [0, 1, 2], [0, 1, 2])
    B.freeze()
    B.values[:] = [1.0, 0.0, 2.0]
    M = B.matrix()
    assert M.nnz == 3 and len(M.data) == 3 and M.data[1] == 0.0


def test_sparse_builder_rejects_bad_blocks():
    B = SparseBuilder((3, 3), upper=True)
    with pytest.raises(ValueError, match="below the diagonal"):
        B.add("low", [2], [0])
    with pytest.raises(ValueError, match="out of range"):
        B.add("oob", [0], [3])
    with pytest.raises(ValueError, match="differ"):
        B.add("shape", [0, 1], [1])
    B.add("a", [0], [1])
    with pytest.raises(ValueError, match="already exists"):
        B.add("a", [1], [2])
    B.add("b", [0], [1])
    with pytest.raises(ValueError, match="same matrix entry"):
        B.freeze()
    C = SparseBuilder((2, 2))
    C.add("x", [0], [0])
    C.freeze()
    with pytest.raises(RuntimeError, match="frozen"):
        C.add("y", [1], [1])


def test_qpdata_full_p_and_objective(rng):
    P = SparseBuilder((3, 3), upper=True)
    P.add("d", [0, 1, 2], [0, 1, 2])
    P.add("o", [0, 1], [2, 2])
    P.freeze()
    P.values[:] = [2.0, 3.0, 4.0, 0.5, -1.0]
    A = SparseBuilder((1, 3))
    A.add("a", [0], [0])
    A.freeze()
    q = rng.normal(size=3)
    qp = QPData(P, q, A, np.zeros(1), np.ones(1))
    dense = np.array([[2.0, 0, 0.5], [0, 3.0, -1.0], [0.5, -1.0, 4.0]])
    np.testing.assert_array_equal(qp.full_P().toarray(), dense)
    z = rng.normal(size=3)
    assert qp.objective(z) == pytest.approx(0.5 * z @ dense @ z + q @ z, rel=1e-14)


# ---------------------------------------------------------------------------------------------
# the controller's QP over a flight
# ---------------------------------------------------------------------------------------------
class Spy:
    """Counts calls of an OSQP method (wrapping the original) and keeps their keyword arguments."""

    def __init__(self, original):
        self.original = original
        self.calls = []

    def __call__(self, solver, *args, **kw):
        self.calls.append((id(solver), args, kw))
        return self.original(solver, *args, **kw)


class RawProxy:
    """Stands in for OSQP's extension object (``OSQP._solver``) and logs its data updates."""

    def __init__(self, raw, log):
        self._raw, self._log = raw, log

    def __getattr__(self, name):
        attr = getattr(self._raw, name)
        if name in ("update_data_vec", "update_data_mat"):
            def logged(*a, **k):
                self._log.append((name, k))
                return attr(*a, **k)
            return logged
        return attr


def spy_data_updates(solver):
    """Log every data update that reaches OSQP, through ``OSQP.update`` or the extension object
    directly (the backend may use either): a list of ``(name, kwargs)``."""
    log = []
    public = solver.update

    def update(**kw):
        log.append(("update", kw))
        return public(**kw)

    solver.update = update
    if getattr(solver, "_solver", None) is not None:
        solver._solver = RawProxy(solver._solver, log)
    return log


def matrix_values(kw, which):
    return kw.get(which + "x", kw.get(which + "_x"))


@pytest.mark.parametrize("mission_name", ["reference_mission", "small_mission"])
def test_pattern_is_fixed_setup_once_update_every_step(request, monkeypatch, mission_name):
    mission = request.getfixturevalue(mission_name)
    setup = Spy(osqp.OSQP.setup)
    monkeypatch.setattr(osqp.OSQP, "setup", lambda self, *a, **k: setup(self, *a, **k))
    ctrl = LingerMPC(mission, 10.0, MPCSettings(horizon=20))
    assert len(setup.calls) == 1
    log = spy_data_updates(ctrl.backend._solver)
    P0, A0 = ctrl.qp.P.matrix(), ctrl.qp.A.matrix()
    nnzA, nnzP = ctrl.qp.A.nnz, ctrl.qp.P.nnz
    assert A0.nnz == nnzA and P0.nnz == nnzP and A0.shape == (ctrl.n_con, ctrl.n_var)
    steps = 50
    n_ko_active = 0
    seen = 0
    for k, (t, x, out, ms) in enumerate(fly_model(ctrl, mission, steps)):
        assert out.info.result.status.ok
        P, A = ctrl.qp.P.matrix(), ctrl.qp.A.matrix()
        for M, M0 in ((P, P0), (A, A0)):
            np.testing.assert_array_equal(M.indices, M0.indices)
            np.testing.assert_array_equal(M.indptr, M0.indptr)
            assert M.nnz == M0.nnz
        new = log[seen:]
        seen = len(log)
        assert new, f"step {k}: no data update reached OSQP"
        # this step's vectors and A values went to OSQP, with the fixed pattern's lengths
        names = {n for n, _ in new}
        vec = [kw for n, kw in new if n in ("update", "update_data_vec")]
        assert vec and all({"q", "l", "u"} <= set(kw) for kw in vec), names
        Ax = [matrix_values(kw, "A") for _, kw in new if matrix_values(kw, "A") is not None]
        assert Ax and all(len(a) == nnzA for a in Ax)
        np.testing.assert_array_equal(Ax[-1], ctrl.qp.A.data())
        for _, kw in new:
            Px = matrix_values(kw, "P")
            if Px is not None:
                assert len(Px) == nnzP
        r0 = ctrl.rows["ko"][0]
        n_ko_active += np.isfinite(ctrl.qp.l[r0:r0 + ctrl.settings.keepout_rows]).any()
    assert len(setup.calls) == 1, "OSQP setup must not run again during the flight"
    # a second controller gets its own (single) setup
    LingerMPC(mission, 10.0, MPCSettings(horizon=10))
    assert len(setup.calls) == 2
    assert n_ko_active > 0, "the flight must exercise keep-out rows for the pattern check to mean anything"


def test_structural_masks_drop_only_exact_zeros(reference_mission, rng):
    ctrl = LingerMPC(reference_mission, 10.0, MPCSettings(horizon=10))
    mA, mB = ctrl._maskA, ctrl._maskB
    assert mA.shape == (NDX, NDX) and mB.shape == (NDX, ctrl.nu)
    # a full linearization at random states (ordinary, large rates, identity attitude, zero input,
    # saturated input): outside the masks every entry is exactly 0
    n = 400
    x = np.zeros((n, 13))
    x[:, 0:3] = rng.normal(scale=10.0, size=(n, 3))
    x[:, 3:7] = quat_normalize(rng.normal(size=(n, 4)))
    x[:, 7:10] = rng.normal(scale=0.3, size=(n, 3))
    x[:, 10:13] = rng.normal(scale=0.3, size=(n, 3)) * rng.choice([0.0, 1.0, 10.0], size=(n, 1))
    x[::7, 3:7] = [0.0, 0.0, 0.0, 1.0]
    u = rng.uniform(0, 0.5, (n, ctrl.nu)) * rng.choice([0.0, 1.0], size=(n, 1))
    u[::5] = ctrl.f_max
    _, A, B = ctrl.dyn.linearize(x, u)
    assert np.all(A[:, ~mA] == 0.0), "A has a non-zero entry outside its structural mask"
    assert np.all(B[:, ~mB] == 0.0), "B has a non-zero entry outside its structural mask"
    # A's mask is not trivially full (RK4 of dt couples every input into every state: B is full)
    assert (~mA).sum() > 0
    # each mask entry is non-zero somewhere (nothing reserved for nothing)
    assert np.all(np.any(A != 0.0, axis=0)[mA]) and np.all(np.any(B != 0.0, axis=0)[mB])
    # derived from the structure, not from draws: the same for the same model
    mA2, mB2 = _structural_mask(ctrl.dyn)
    np.testing.assert_array_equal(mA2, mA)
    np.testing.assert_array_equal(mB2, mB)


def test_structural_mask_follows_the_model_and_a_stale_mask_is_refused(reference_mission, monkeypatch):
    """Issue 9, item 6: the mask came from three random draws and values outside it were dropped
    without a word. Now it is derived from the equations (a thruster through the centre of mass
    has zero columns in the rotational rows, the position/velocity diagonal blocks are diagonal),
    and a mask that misses a non-zero of the linearization stops the construction."""
    from qpmpc.dynamics import Dynamics, RigidBodyModel
    from qpmpc import mpc as mpc_mod

    M = np.zeros((6, 3))
    M[0:3, 0] = [1.0, 0.0, 0.0]             # through the centre of mass: no torque
    M[0:3, 1] = [0.0, 1.0, 0.0]
    M[3:6, 1] = np.cross([0.1, 0.0, 0.0], [0.0, 1.0, 0.0])
    M[0:3, 2] = [0.0, 0.0, -1.0]
    M[3:6, 2] = np.cross([0.0, 0.1, 0.05], [0.0, 0.0, -1.0])
    dyn = Dynamics(RigidBodyModel(10.0, np.array([[0.2, 0.01, 0.0], [0.01, 0.3, 0.0], [0.0, 0.0, 0.25]]), M), 0.1)
    mA, mB = _structural_mask(dyn)
    assert not mB[np.r_[3:6, 9:12], 0].any() and mB[np.r_[0:3, 6:9], 0].all()
    assert mB[:, 1:].all()
    np.testing.assert_array_equal(mA[0:3, 0:3], np.eye(3, dtype=bool))
    np.testing.assert_array_equal(mA[0:3, 6:9], np.eye(3, dtype=bool))
    np.testing.assert_array_equal(mA[6:9, 6:9], np.eye(3, dtype=bool))
    assert not mA[9:12, :9].any() and not mA[3:6, 0:3].any() and not mA[3:6, 6:9].any()
    rng = np.random.default_rng(3)
    x = np.c_[rng.normal(size=(200, 3)), quat_normalize(rng.normal(size=(200, 4))), rng.normal(size=(200, 6)) * 0.3]
    _, A, B = dyn.linearize(x, rng.uniform(0, 1, (200, 3)))
    assert np.all(A[:, ~mA] == 0.0) and np.all(B[:, ~mB] == 0.0)
    assert np.all(np.any(A != 0.0, axis=0)[mA]) and np.all(np.any(B != 0.0, axis=0)[mB])

    # a stale mask (one entry missing) is refused at construction, not silently truncated
    real = mpc_mod._structural_mask

    def stale(d):
        a, b = real(d)
        a = a.copy()
        a[0, 3] = False                     # dr+/dtheta is not zero
        return a, b

    monkeypatch.setattr(mpc_mod, "_structural_mask", stale)
    with pytest.raises(RuntimeError, match="outside the structural mask"):
        LingerMPC(reference_mission, 10.0, MPCSettings(horizon=5))


def test_dynamics_block_values_are_the_linearization(small_mission):
    """After a step the A values of the dynamics rows are -A_k / -B_k (masked) of the RK4 model
    at the linearization trajectory: re-assembled from the pattern, dense A_k matches."""
    ctrl = LingerMPC(small_mission, 10.0, MPCSettings(horizon=6))
    x0 = np.r_[small_mission.points[0].r, small_mission.points[0].q, 0.01, 0.0, 0.0, 0.0, 0.02, 0.0]
    xb = ctrl.schedule.states(ctrl.knot_times)
    xb[0] = x0
    ub = np.full((ctrl.N, ctrl.nu), 0.05)
    ctrl._xbar, ctrl._ubar, ctrl._t_plan = xb.copy(), ub.copy(), 0.0
    captured = {}
    orig = ctrl.backend.solve

    def solve():
        captured["A"] = ctrl.qp.A.matrix().toarray()
        return orig()

    ctrl.backend.solve = solve
    ctrl._iterate(x0, 0.0, 0.0, 0)
    _, Ak, Bk = ctrl.dyn.linearize(xb[:-1], ub)
    A = captured["A"]
    d0 = ctrl.rows["dyn"][0]
    for k in range(ctrl.N):
        rows = slice(d0 + k * NDX, d0 + (k + 1) * NDX)
        np.testing.assert_allclose(A[rows, ctrl.ix(k):ctrl.ix(k) + NDX], -Ak[k], rtol=0, atol=0)
        np.testing.assert_allclose(A[rows, ctrl.iu(k):ctrl.iu(k) + ctrl.nu], -Bk[k], rtol=0, atol=0)
        np.testing.assert_array_equal(A[rows, ctrl.ix(k + 1):ctrl.ix(k + 1) + NDX], np.eye(NDX))
