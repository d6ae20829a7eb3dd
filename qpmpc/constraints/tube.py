"""Keep-in tube rows (soft, slack group ``keep_in``): an inscribed polygon around the route.

Per stage, :func:`~qpmpc.geometry.tube_rows` gives ``m = sides + 2`` rows ``D p <= e``: the
polygon's sides around the segment the stage is on and two axial rows (the window of
``tube_reach`` around its prediction).
"""

from __future__ import annotations

import numpy as np

from ..geometry import Polyline, tube_rows
from ..layout import Layout, RowGroup
from ..qp import QPData, SparseBuilder
from .base import Constraint, StepContext, staged_entries


class KeepInTube(Constraint):
    """Owns the rows ``tube`` (``sides + 2`` per stage k = 1..N on the stage's position).

    Args:
        path: the route; sides, guard, reach: ``MPCSettings.tube_sides`` / ``tube_guard`` /
            ``tube_reach``; segments: ``ctx -> (N,)`` the segment each stage is on (mode hook).
    """

    def __init__(self, path: Polyline, sides: int, guard: float, reach: float, segments):
        self.path = path
        self.sides = int(sides)
        self.m = self.sides + 2
        self.guard = guard
        self.reach = reach
        self.segments = segments

    def row_groups(self, N, nd, nuu):
        return [RowGroup("tube", N * self.m, self.m, "soft")]

    def declare(self, lay: Layout, A: SparseBuilder) -> None:
        A.add("tube_x", *staged_entries(lay, "tube", np.arange(3)))
        kk1 = np.arange(1, lay.N + 1)
        A.add("tube_s", lay.stage_rows("tube").ravel(), np.repeat(lay.isl(kk1, lay.slack_index("keep_in")), self.m))

    def bind(self, lay: Layout, qp: QPData) -> None:
        qp.A.values[qp.A.blocks["tube_s"]] = -1.0
        self._V, self._blk = qp.A.values, qp.A.blocks["tube_x"]
        r0, r1 = lay.rows["tube"]
        self._u = qp.u[r0:r1]

    def update(self, ctx: StepContext) -> None:
        pbar = ctx.pbar
        seg = self.segments(ctx)
        D, e = tube_rows(pbar, seg, self.path, self.sides, shrink=self.guard, reach=self.reach)
        self._V[self._blk] = D.ravel()
        self._u[:] = (e - np.einsum("nki,ni->nk", D, pbar)).ravel()
