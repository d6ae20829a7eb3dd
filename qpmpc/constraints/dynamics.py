"""Initial-state and dynamics rows (hard equalities) of the error-state QP.

``dx_0 = x (-) xbar_0`` and ``dx_{k+1} - A_k dx_k - B_k du_k = d_k`` with ``d_k`` the defect
``f(xbar_k, ubar_k) (-) xbar_{k+1}``; in flyby mode also ``s_0 = s_measured`` and
``s_{k+1} = s_k + dt_k v_s,k`` (the progress state). Only the entries the model's structure lets
be non-zero are in the pattern (:func:`structural_mask`), checked against the model once.
"""

from __future__ import annotations

import numpy as np

from ..dynamics import NDX, Dynamics
from ..layout import Layout, RowGroup
from ..qp import QPData, SparseBuilder
from ..rotation import quat_normalize
from .base import Constraint, StepContext


def structural_mask(dyn: Dynamics) -> tuple[np.ndarray, np.ndarray]:
    """Entries of ``A``, ``B`` (error state, one RK4 step) that the model's structure lets be non-zero.

    From the equations (docs/architecture.md, "The model"): the rotational part ``(dtheta, dw)``
    depends on neither position nor velocity, and the input reaches it only through
    ``b = J^-1 M_tau u``; the velocity depends on the attitude, the rate (through the attitude
    within the step) and both ``a = M_F u / m`` and ``b``; ``dr+/dr = I``, ``dr+/dv = h I`` and
    ``dv+/dv = I`` exactly (diagonal). Column ``i`` of ``B`` is therefore zero in the rotational
    rows iff thruster ``i`` makes no torque, and in the translational rows iff it makes neither
    force nor torque. Every other entry of a block is taken as non-zero (a superset: an entry
    that happens to vanish keeps its place, which costs nothing but a stored zero).
    """
    I3 = np.eye(3, dtype=bool)
    F3 = np.ones((3, 3), dtype=bool)
    mA = np.zeros((NDX, NDX), bool)
    # rows (dr, dth, dv, dw) x columns (dr, dth, dv, dw)
    layout = {(0, 0): I3, (0, 1): F3, (0, 2): I3, (0, 3): F3,
              (1, 1): F3, (1, 3): F3,
              (2, 1): F3, (2, 2): I3, (2, 3): F3,
              (3, 3): F3}
    for (bi, bj), blk in layout.items():
        mA[3 * bi:3 * bi + 3, 3 * bj:3 * bj + 3] = blk
    torque = np.any(dyn.JinvMt != 0.0, axis=0)
    force = np.any(dyn.MF_m != 0.0, axis=0)
    mB = np.zeros((NDX, dyn.n_u), bool)
    mB[np.r_[0:3, 6:9]] = (force | torque)[None]
    mB[np.r_[3:6, 9:12]] = torque[None]
    return mA, mB


def check_mask(dyn: Dynamics, mA: np.ndarray, mB: np.ndarray, rng: np.random.Generator, draws: int = 4) -> None:
    """Raise if a linearization at random states and inputs has a non-zero outside the mask
    (values outside the pattern would otherwise be dropped without a word)."""
    x = np.concatenate([rng.normal(size=(draws, 3)), quat_normalize(rng.normal(size=(draws, 4))),
                        rng.normal(size=(draws, 3)), rng.normal(scale=0.3, size=(draws, 3))], axis=1)
    u = rng.uniform(0.1, 1.0, (draws, dyn.n_u))
    _, A, B = dyn.linearize(x, u)
    out_a = np.any(A[:, ~mA] != 0.0)
    out_b = np.any(B[:, ~mB] != 0.0)
    if out_a or out_b:
        raise RuntimeError("the model's Jacobians have non-zeros outside the structural mask "
                           f"({'A' if out_a else ''}{'B' if out_b else ''}): the mask is out of date with qpmpc/dynamics.py")


class DynamicsRows(Constraint):
    """Owns the rows ``init`` (``nd``) and ``dyn`` (``nd`` per stage), both hard equalities.

    Args:
        dyn: the model; knot_dt: the knot spacings ``(N,)`` [s] (flyby: the progress step).
        mask: ``(mA, mB)``, the structural mask (default :func:`structural_mask`, checked once).
    """

    def __init__(self, dyn: Dynamics, knot_dt: np.ndarray, mask=None):
        self.dyn = dyn
        self.knot_dt = knot_dt
        if mask is None:
            mask = structural_mask(dyn)
        self.maskA, self.maskB = mask
        check_mask(dyn, self.maskA, self.maskB, np.random.default_rng(12345))

    def row_groups(self, N, nd, nuu):
        return [RowGroup("init", nd, 0, "hard"), RowGroup("dyn", N * nd, nd, "hard")]

    def declare(self, lay: Layout, A: SparseBuilder) -> None:
        N, nd, nu = lay.N, lay.nd, lay.nu
        ai, aj = np.nonzero(self.maskA)
        bi, bj = np.nonzero(self.maskB)
        r0 = lay.rows["init"][0]
        A.add("init", r0 + np.arange(nd), lay.ix(0) + np.arange(nd))
        d0 = lay.rows["dyn"][0]
        kk = np.arange(N)
        A.add("dyn_next", (d0 + kk[:, None] * nd + np.arange(nd)[None]).ravel(), (lay.ix(kk + 1)[:, None] + np.arange(nd)[None]).ravel())
        A.add("dyn_A", (d0 + kk[:, None] * nd + ai[None]).ravel(), (lay.ix(kk)[:, None] + aj[None]).ravel())
        A.add("dyn_B", (d0 + kk[:, None] * nd + bi[None]).ravel(), (lay.iu(kk)[:, None] + bj[None]).ravel())
        if lay.n_s:
            A.add("dyn_s", d0 + kk * nd + NDX, lay.ix(kk) + NDX)
            A.add("dyn_vs", d0 + kk * nd + NDX, lay.iu(kk) + nu)

    def bind(self, lay: Layout, qp: QPData) -> None:
        A = qp.A
        V = A.values
        V[A.blocks["init"]] = 1.0
        V[A.blocks["dyn_next"]] = 1.0
        if lay.n_s:
            V[A.blocks["dyn_s"]] = -1.0
            V[A.blocks["dyn_vs"]] = -self.knot_dt
        self._V = V
        self._blk_A, self._blk_B = A.blocks["dyn_A"], A.blocks["dyn_B"]
        i0, i1 = lay.rows["init"]
        d0, d1 = lay.rows["dyn"]
        self._l_init, self._u_init = qp.l[i0:i1], qp.u[i0:i1]
        self._l_dyn, self._u_dyn = qp.l[d0:d1].reshape(-1, lay.nd), qp.u[d0:d1].reshape(-1, lay.nd)
        self._N, self._nu, self._n_s = lay.N, lay.nu, lay.n_s

    def update(self, ctx: StepContext) -> None:
        N = self._N
        V = self._V
        V[self._blk_A] = -ctx.Ak[:, self.maskA].ravel()
        V[self._blk_B] = -ctx.Bk[:, self.maskB].ravel()
        # dx_0 = e0, dx_{k+1} - A dx_k - B du_k = d_k
        l_init = self._l_init
        l_init[:NDX] = ctx.E[0]
        ld = self._l_dyn
        ld[:, :NDX] = ctx.E[1:N + 1]
        if self._n_s:
            sb = ctx.sbar
            l_init[NDX] = ctx.s0 - sb[0]
            ld[:, NDX] = sb[:-1] + self.knot_dt * ctx.ub[:, self._nu] - sb[1:]
        self._u_init[:] = l_init
        self._u_dyn[:] = ld
