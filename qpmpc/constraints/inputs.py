"""Thrust bounds (hard): ``0 <= ubar + du <= f_max * health`` (a thruster identified stuck on at
``F``: ``ubar + du = F``, a known input), and the flyby progress speed's."""

from __future__ import annotations

import numpy as np

from ..layout import Layout, RowGroup
from ..qp import QPData, SparseBuilder
from .base import Constraint, StepContext


class InputBounds(Constraint):
    """Owns the rows ``thrust`` (``nuu`` per stage, hard): one row per input number.

    Args:
        f_max: thruster force limits [N]; a thruster the health mask drops gets ``[0, 0]``.
        speed_bounds: flyby only, ``ctx -> (low, high)`` of the progress speed per stage.
    """

    def __init__(self, f_max: np.ndarray, speed_bounds=None):
        self.f_max = f_max
        self.speed_bounds = speed_bounds

    def row_groups(self, N, nd, nuu):
        return [RowGroup("thrust", N * nuu, nuu, "hard")]

    def declare(self, lay: Layout, A: SparseBuilder) -> None:
        N, nuu = lay.N, lay.nuu
        kk = np.arange(N)
        t0 = lay.rows["thrust"][0]
        A.add("thrust", (t0 + kk[:, None] * nuu + np.arange(nuu)[None]).ravel(), (lay.iu(kk)[:, None] + np.arange(nuu)[None]).ravel())

    def bind(self, lay: Layout, qp: QPData) -> None:
        qp.A.values[qp.A.blocks["thrust"]] = 1.0
        r0, r1 = lay.rows["thrust"]
        self._l, self._u = qp.l[r0:r1].reshape(-1, lay.nuu), qp.u[r0:r1].reshape(-1, lay.nuu)
        self._lo = np.zeros((lay.N, lay.nuu))
        self._hi = np.zeros((lay.N, lay.nuu))
        self._nu = lay.nu

    def update(self, ctx: StepContext) -> None:
        nu = self._nu
        lo, hi = self._lo, self._hi
        if ctx.u_high is None:
            hi[:, :nu] = self.f_max * ctx.health
            lo[:, :nu] = 0.0
        else:
            hi[:, :nu] = ctx.u_high
            lo[:, :nu] = ctx.u_low
        if self.speed_bounds is not None:
            lo[:, nu], hi[:, nu] = self.speed_bounds(ctx)
        np.subtract(lo, ctx.ub, out=self._l)
        np.subtract(hi, ctx.ub, out=self._u)
