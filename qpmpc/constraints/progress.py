"""Flyby progress bound: ``s_k <= path length`` (a bound row, not re-checked after the solve)."""

from __future__ import annotations

import numpy as np

from ..dynamics import NDX
from ..layout import Layout, RowGroup
from ..qp import QPData, SparseBuilder
from .base import Constraint, StepContext


class ProgressBounds(Constraint):
    """Owns the rows ``prog`` (one per stage k = 1..N on the progress ``s_k``)."""

    def __init__(self, path_length: float):
        self.path_length = path_length

    def row_groups(self, N, nd, nuu):
        return [RowGroup("prog", N, 1, "bound")]

    def declare(self, lay: Layout, A: SparseBuilder) -> None:
        p0 = lay.rows["prog"][0]
        A.add("prog", p0 + np.arange(lay.N), lay.ix(np.arange(1, lay.N + 1)) + NDX)

    def bind(self, lay: Layout, qp: QPData) -> None:
        qp.A.values[qp.A.blocks["prog"]] = 1.0
        r0, r1 = lay.rows["prog"]
        self._u = qp.u[r0:r1]

    def update(self, ctx: StepContext) -> None:
        self._u[:] = self.path_length - ctx.sbar[1:]
