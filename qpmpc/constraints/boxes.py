"""Velocity and body-rate boxes (soft, slack group ``box``): ``|v_i| <= v_lim``, ``|w_i| <= w_lim``."""

from __future__ import annotations

import numpy as np

from ..layout import Layout, RowGroup
from ..qp import QPData, SparseBuilder
from .base import Constraint, StepContext, staged_entries

#: the 12 rows of a stage: (v <= +, v >= -, w <= +, w >= -) on the state numbers
_STATE = np.concatenate([np.arange(6, 9), np.arange(6, 9), np.arange(9, 12), np.arange(9, 12)])
#: the slack's sign per row: ``v - s <= lim`` and ``v + s >= -lim``
_SLACK_SIGN = np.r_[-np.ones(3), np.ones(3), -np.ones(3), np.ones(3)]


class VelocityRateBoxes(Constraint):
    """Owns the rows ``box`` (12 per stage k = 1..N, soft on the ``box`` slack).

    Args:
        limits: ``ctx -> (v_lim, w_lim)``, each ``(N,)`` [m/s], [rad/s] (the mode's hook: linger
            holds at ``hold_speed`` where the reference is at rest, flyby near the path's end).
    """

    def __init__(self, limits):
        self.limits = limits

    def row_groups(self, N, nd, nuu):
        return [RowGroup("box", N * 12, 12, "soft")]

    def declare(self, lay: Layout, A: SparseBuilder) -> None:
        rows, cols = staged_entries(lay, "box", _STATE[:, None])
        A.add("box_x", rows, cols)
        kk1 = np.arange(1, lay.N + 1)
        A.add("box_s", lay.stage_rows("box").ravel(), np.repeat(lay.isl(kk1, lay.slack_index("box")), 12))

    def bind(self, lay: Layout, qp: QPData) -> None:
        V = qp.A.values
        V[qp.A.blocks["box_x"]] = 1.0
        V[qp.A.blocks["box_s"]] = np.tile(_SLACK_SIGN, lay.N)
        r0, r1 = lay.rows["box"]
        self._l, self._u = qp.l[r0:r1].reshape(-1, 12), qp.u[r0:r1].reshape(-1, 12)

    def update(self, ctx: StepContext) -> None:
        # the infinite halves are constant
        vlim, wlim = self.limits(ctx)
        lb, ubx = self._l, self._u
        xb = ctx.xb
        vb, wb = xb[1:, 7:10], xb[1:, 10:13]
        vl = vlim[:, None]
        wl = wlim[:, None]
        ubx[:, 0:3] = vl - vb
        lb[:, 3:6] = -vl - vb
        ubx[:, 6:9] = wl - wb
        lb[:, 9:12] = -wl - wb
