r"""The cost of the controller's QP, as strategies: linger tracking and flyby contouring.

A cost owns the pattern of ``P`` (upper triangle) and the gradient ``q``. Like a constraint it
declares its pattern once (:meth:`Cost.declare`), writes its constant values once
(:meth:`Cost.bind`) and each step writes ``q`` in place and returns new ``P`` values (CSC data)
or None if ``P`` is constant (:meth:`Cost.update`). Both costs share the input terms
(:func:`input_gradient`: ``r_u |u|^2 + c_u sum(u) + r_du sum |u_k - u_{k-1}|^2`` with ``u_{-1}``
the last applied command) and the slack terms (``slack_l1 s + slack_l2 s^2`` for every slack).
"""

from __future__ import annotations

import numpy as np

from .constraints.base import StepContext
from .dynamics import NDX
from .layout import Layout
from .qp import QPData, SparseBuilder
from .rotation import quat_error


#: linger mode, with thrusters failed: the attitude weight on the stages where the reference moves
#: is this fraction of the full one (issue 12: there the attitude is a preference; the points keep
#: theirs). Flyby has its own, ``FlybySettings.att_between``.
ATT_BETWEEN = 0.25


def input_gradient(st, U: np.ndarray, u_prev: np.ndarray) -> np.ndarray:
    """Gradient of the input cost at the thrusts ``U`` ``(N, nu)`` (R u + c + rate terms)."""
    # r_du sum_k |u_k - u_{k-1}|^2 with u_{-1} the last command: interior stages see both
    # neighbours, the last one only its predecessor
    g = (st.r_u + 2.0 * st.r_du) * U + st.c_u
    g[0] -= st.r_du * u_prev
    g[1:] -= st.r_du * U[:-1]
    g[:-1] -= st.r_du * U[1:]
    g[-1] -= st.r_du * U[-1]
    return g


def _input_diagonal(st, N: int, nu: int, nuu: int) -> np.ndarray:
    ud = np.zeros((N, nuu))
    ud[:, :nu] = st.r_u + st.r_du * np.r_[np.full(N - 1, 2.0), 1.0][:, None]
    return ud


class Cost:
    """Base class of the cost strategies (see the module doc)."""

    def declare(self, lay: Layout, P: SparseBuilder) -> None:
        raise NotImplementedError

    def bind(self, lay: Layout, qp: QPData) -> None:
        raise NotImplementedError

    def reference(self, tk: np.ndarray) -> np.ndarray | None:
        """Reference 13-states at the stage times if the cost tracks one (their errors from the
        plan arrive as ``ctx.E[N + 1:]``), else None."""
        return None

    def update(self, ctx: StepContext):
        raise NotImplementedError


class LingerTracking(Cost):
    """``sum_k |xbar_k (-) ref_k + dx_k|^2_W`` (W diagonal, x terminal_factor at k = N) plus the
    input and slack terms. ``P`` is constant; only ``q`` changes.

    Args:
        settings: the controller's :class:`~qpmpc.mpc.MPCSettings`; reference: ``tk -> (N, 13)``.
        moving: ``tk -> (N,) bool``, the stages where the reference moves between points (where
            :attr:`att_between` below 1 lowers the attitude weight); None: never lowered.
    """

    def __init__(self, settings, reference, moving=None):
        self.settings = settings
        self._reference = reference
        self._moving = moving
        #: factor of the attitude weight on the stages between points (1: full everywhere)
        self.att_between = 1.0
        self._relaxed = False

    def reference(self, tk):
        return self._reference(tk)

    def declare(self, lay: Layout, P: SparseBuilder) -> None:
        N, nuu, nu = lay.N, lay.nuu, lay.nu
        kk1 = np.arange(1, N + 1)
        P.add("x_diag", (lay.ix(kk1)[:, None] + np.arange(NDX)[None]).ravel(), (lay.ix(kk1)[:, None] + np.arange(NDX)[None]).ravel())
        kk = np.arange(N)
        ud = (lay.iu(kk)[:, None] + np.arange(nuu)[None]).ravel()
        P.add("u_diag", ud, ud)
        if N > 1:
            a = (lay.iu(kk[:-1])[:, None] + np.arange(nu)[None]).ravel()
            b = (lay.iu(kk[1:])[:, None] + np.arange(nu)[None]).ravel()
            P.add("du_off", a, b)
        sl = lay.slack_offset + np.arange(lay.n_slack * N)
        P.add("slack", sl, sl)

    def bind(self, lay: Layout, qp: QPData) -> None:
        st, N, nu, nuu = self.settings, lay.N, lay.nu, lay.nuu
        P = qp.P
        w = np.r_[np.full(3, float(st.q_pos)), np.full(3, st.q_att), np.full(3, st.q_vel), np.full(3, st.q_rate)]
        W = np.tile(w, (N, 1))
        W[-1] *= st.terminal_factor
        self.W = W
        P.values[P.blocks["x_diag"]] = W.ravel()
        P.values[P.blocks["u_diag"]] = _input_diagonal(st, N, nu, nuu).ravel()
        if "du_off" in P.blocks:
            P.values[P.blocks["du_off"]] = -st.r_du
        P.values[P.blocks["slack"]] = st.slack_l2
        self._P, self._blk_x = P, P.blocks["x_diag"]
        q = qp.q
        self._q_x = q[: (N + 1) * lay.nd].reshape(N + 1, lay.nd)
        o = lay.u_offset
        self._q_u = q[o: o + N * nuu].reshape(N, nuu)
        self._q_slack = q[lay.slack_slice]
        self._N, self._nu = N, nu

    def update(self, ctx: StepContext):
        # the knot-0 rows of q stay zero: dx_0 is fixed by the initial-state rows
        W, Px = self.W, None
        if self.att_between < 1.0 and self._moving is not None:
            W = self.W.copy()
            W[self._moving(ctx.tk), 3:6] *= self.att_between
            self._P.values[self._blk_x] = W.ravel()
            self._relaxed = True
            Px = self._P.data()
        elif self._relaxed:
            self._P.values[self._blk_x] = self.W.ravel()
            self._relaxed = False
            Px = self._P.data()
        np.multiply(W, ctx.E[self._N + 1:], out=self._q_x[1:, :NDX])
        self._q_u[:, :self._nu] = input_gradient(self.settings, ctx.ub[:, :self._nu], ctx.u_prev)
        self._q_slack[:] = self.settings.slack_l1
        # P is constant in linger mode unless the attitude weight is lowered between points
        return Px


class Contouring(Cost):
    r"""Flyby MPCC cost (qpmpc/flyby.py): contouring and lag errors ``e^T W e`` with
    ``W = q_c I - (q_c - q_l) t t^T`` at the predicted progress, the path's attitude and the
    velocity ``t v_s`` tracked, the progress speed pulled to the speed limit and rewarded, plus
    the input and slack terms. ``P``'s position and position-progress blocks change every step.

    Args:
        settings: :class:`~qpmpc.flyby.FlybySettings`; bpath: the blended path; knot_dt: ``(N,)``.
    """

    def __init__(self, settings, bpath, knot_dt: np.ndarray):
        self.settings = settings
        self.bpath = bpath
        self.knot_dt = knot_dt
        #: factor of the attitude weight between the points (1: everywhere full). Below 1 (with
        #: failed thrusters, qpmpc/turning.py) the weight ramps from full at each point (within
        #: the path's ``hold``) to this factor mid-leg: there the attitude is a preference.
        self.att_between = 1.0
        self._relaxed = False

    def declare(self, lay: Layout, P: SparseBuilder) -> None:
        N, nuu, nu = lay.N, lay.nuu, lay.nu
        kk1 = np.arange(1, N + 1)
        diag = np.r_[np.arange(3, NDX), NDX]  # attitude, velocity, rate, progress
        P.add("x_diag", (lay.ix(kk1)[:, None] + diag[None]).ravel(), (lay.ix(kk1)[:, None] + diag[None]).ravel())
        iu, ju = np.triu_indices(3)
        P.add("pos_blk", (lay.ix(kk1)[:, None] + iu[None]).ravel(), (lay.ix(kk1)[:, None] + ju[None]).ravel())
        P.add("pos_s", (lay.ix(kk1)[:, None] + np.arange(3)[None]).ravel(), np.repeat(lay.ix(kk1) + NDX, 3))
        kk = np.arange(N)
        ud = (lay.iu(kk)[:, None] + np.arange(nuu)[None]).ravel()
        P.add("u_diag", ud, ud)
        a = (lay.iu(kk[:-1])[:, None] + np.arange(nu)[None]).ravel()
        b = (lay.iu(kk[1:])[:, None] + np.arange(nu)[None]).ravel()
        P.add("du_off", a, b)
        sl = lay.slack_offset + np.arange(lay.n_slack * N)
        P.add("slack", sl, sl)
        self._triu = (iu, ju)

    def bind(self, lay: Layout, qp: QPData) -> None:
        st, N, nu = self.settings, lay.N, lay.nu
        P = qp.P
        wt = np.ones(N)
        wt[-1] = st.terminal_factor
        self._wt = wt
        w = np.r_[np.full(3, st.q_att), np.full(3, st.q_vel), np.full(3, st.q_rate), st.q_lag]
        self._Wd = w[None, :] * wt[:, None]
        P.values[P.blocks["x_diag"]] = self._Wd.ravel()
        ud = _input_diagonal(st, N, nu, lay.nuu)
        ud[:, nu] = st.r_vs
        P.values[P.blocks["u_diag"]] = ud.ravel()
        P.values[P.blocks["du_off"]] = -st.r_du
        P.values[P.blocks["slack"]] = st.slack_l2
        self._P, self._q = P, qp.q
        self._blk_pos, self._blk_ps = P.blocks["pos_blk"], P.blocks["pos_s"]
        self._blk_x = P.blocks["x_diag"]
        self._lay = lay

    def _state_weights(self, sb: np.ndarray) -> np.ndarray:
        """Per-stage weights of (attitude, velocity, rate, lag) this step (``P``'s diagonal written)."""
        if self.att_between < 1.0 and hasattr(self.bpath, "between_weight"):
            Wd = self._Wd.copy()
            Wd[:, 0:3] *= (1.0 - (1.0 - self.att_between) * self.bpath.between_weight(sb))[:, None]
            self._P.values[self._blk_x] = Wd.ravel()
            self._relaxed = True
            return Wd
        if self._relaxed:
            self._P.values[self._blk_x] = self._Wd.ravel()
            self._relaxed = False
        return self._Wd

    def update(self, ctx: StepContext):
        lay = self._lay
        st, N, nu, nd, nuu = self.settings, lay.N, lay.nu, lay.nd, lay.nuu
        xb, ub, sbar = ctx.xb, ctx.ub, ctx.sbar
        sb = sbar[1:]
        gam, tan, _ = self.bpath._eval(sb)
        pbar = xb[1:, 0:3]
        e0 = pbar - gam
        qc, ql = st.q_contour, st.q_lag
        wt = self._wt
        # W = qc I - (qc - ql) t t^T, per stage
        W = qc * np.eye(3)[None] - (qc - ql) * tan[:, :, None] * tan[:, None, :]
        W *= wt[:, None, None]
        iu, ju = self._triu
        P = self._P
        P.values[self._blk_pos] = W[:, iu, ju].ravel()
        P.values[self._blk_ps] = (-ql * wt[:, None] * tan).ravel()
        q = self._q
        qx = np.zeros((N + 1, nd))
        qx[1:, 0:3] = np.einsum("nij,nj->ni", W, e0)
        qx[1:, NDX] = -ql * wt * np.einsum("ni,ni->n", tan, e0)
        vs = ub[:, nu]
        qref = self.bpath.attitude(sb)
        wref = self.bpath.attitude_rate(sb, vs)
        Wd = self._state_weights(sb)
        qx[1:, 3:6] = Wd[:, 0:3] * quat_error(xb[1:, 3:7], qref)
        qx[1:, 6:9] = Wd[:, 3:6] * (xb[1:, 7:10] - tan * vs[:, None])
        qx[1:, 9:12] = Wd[:, 6:9] * (xb[1:, 10:13] - wref)
        q[: (N + 1) * nd] = qx.ravel()
        gu = np.zeros((N, nuu))
        gu[:, :nu] = input_gradient(st, ub[:, :nu], ctx.u_prev)
        # progress reward, shaped: -q_prog dt v_s plus r_vs/2 (v_s - vlim(sbar))^2, whose
        # unconstrained optimum sits at the speed limit, so the limit's bound row is rarely
        # active (a linear reward pressing on an active bound makes ADMM crawl, as with slacks)
        gu[:, nu] = st.r_vs * (vs - self.bpath.speed_limit(sbar[:-1])) - st.q_prog * self.knot_dt
        o = lay.u_offset
        q[o: o + N * nuu] = gu.ravel()
        q[lay.slack_slice] = st.slack_l1
        return P.data()
