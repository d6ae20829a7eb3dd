"""Keep-out rows (soft, slack group ``keep_out``): tangent half-spaces of the nearest ellipsoids.

``K`` rows per stage are reserved; each step :func:`~qpmpc.geometry.select_keepouts` picks, per
stage, the ellipsoids within reach of the horizon (the nearest ``K`` if more), and
:func:`~qpmpc.geometry.keepout_halfspaces` writes ``n^T p >= n^T p_s + margin`` at the nearest
boundary point ``p_s`` of each. Unused rows get ``l = -inf``.
"""

from __future__ import annotations

import numpy as np

from ..geometry import EllipsoidSet, keepout_halfspaces, select_keepouts
from ..layout import Layout, RowGroup
from ..qp import QPData, SparseBuilder
from .base import INF, Constraint, StepContext, staged_entries


class KeepOutRows(Constraint):
    """Owns the rows ``ko`` (``K`` per stage k = 1..N on the stage's position).

    ``info`` after a step: ``keep_out_rows_saturated`` (some stage had more than ``K`` in reach)
    and ``keep_out_inside`` (predicted positions inside an ellipsoid).
    """

    def __init__(self, ellipsoids: EllipsoidSet, rows_per_stage: int, reach: float, margin: float):
        self.ellipsoids = ellipsoids
        self.K = int(rows_per_stage)
        self.reach = reach
        self.margin = margin
        self.info = {"keep_out_rows_saturated": False, "keep_out_inside": 0}

    def row_groups(self, N, nd, nuu):
        return [RowGroup("ko", N * self.K, self.K, "soft")]

    def declare(self, lay: Layout, A: SparseBuilder) -> None:
        if not self.K:
            return
        A.add("ko_x", *staged_entries(lay, "ko", np.arange(3)))
        kk1 = np.arange(1, lay.N + 1)
        A.add("ko_s", lay.stage_rows("ko").ravel(), np.repeat(lay.isl(kk1, lay.slack_index("keep_out")), self.K))

    def bind(self, lay: Layout, qp: QPData) -> None:
        if not self.K:
            return
        qp.A.values[qp.A.blocks["ko_s"]] = 1.0
        self._V, self._blk = qp.A.values, qp.A.blocks["ko_x"]
        r0, r1 = lay.rows["ko"]
        self._l = qp.l[r0:r1]

    def update(self, ctx: StepContext) -> None:
        if not self.K:
            self.info = {"keep_out_rows_saturated": False, "keep_out_inside": 0}
            return
        pbar = ctx.pbar
        idx, saturated = select_keepouts(pbar, self.ellipsoids, self.K, self.reach)
        G, h, active, inside = keepout_halfspaces(pbar, self.ellipsoids, idx, self.margin)
        self._V[self._blk] = G.ravel()
        self._l[:] = np.where(active, h - np.einsum("nki,ni->nk", G, pbar), -INF).ravel()
        self.info = {"keep_out_rows_saturated": bool(saturated), "keep_out_inside": int(inside.sum())}
