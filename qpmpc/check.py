"""The post-solve check: is what the backend returned a plan the vehicle may fly?

SOLVED results and budget-terminated ones (MAX_ITER, TIME_LIMIT, SOLVED_INACCURATE) are usable
only if finite and within tolerance on every row that is flown (the row kinds of
qpmpc/layout.py):

* the **hard** rows (initial state, dynamics, thrust bounds, any hard extra): 1e-3 absolute plus
  1e-3 relative to the finite bound, and the slack signs (1e-3);
* the **soft** rows, slack included (velocity and rate boxes, keep-out half-spaces, keep-in rows,
  any soft extra), within :data:`SOFT_ROW_TOL` (absolute). The slack a plan used is reported in
  ``StepInfo.slack`` for the monitor to judge.

Anything else is not usable (a failed step: the shifted previous plan is flown).
"""

from __future__ import annotations

import math

import numpy as np

from .layout import Layout
from .plan import SolveResult, SolveStatus
from .qp import SparseBuilder

#: statuses whose solution is re-checked (the others are failures outright)
CHECKABLE = (SolveStatus.SOLVED, SolveStatus.MAX_ITER, SolveStatus.TIME_LIMIT, SolveStatus.SOLVED_INACCURATE)
#: tolerance of the re-check of the soft rows (velocity/rate boxes [m/s, rad/s], keep-out and
#: keep-in rows [m]) on a returned solution, their slack included: absolute, no relative part
SOFT_ROW_TOL = 1e-3
#: hard rows: absolute and relative tolerance; slack signs: absolute
HARD_ABS_TOL = 1e-3
HARD_REL_TOL = 1e-3
SLACK_SIGN_TOL = 1e-3


class SolutionCheck:
    """Re-evaluates ``A z`` against ``l``, ``u`` by row kind. Call it with ``(z, res, Ax, l, u)``.

    Args:
        lay: the layout; A: the frozen pattern of ``A`` (its CSC indices are reused).
        one_sided_hard: some hard row has an infinite side (a hard extra constraint): the
            relative tolerance then uses the finite side only.
    """

    def __init__(self, lay: Layout, A: SparseBuilder, one_sided_hard: bool = False):
        self.n_var = lay.n_var
        self._A_csc = A.matrix()
        self._hard_end = lay.hard_end
        self._soft_end = lay.soft_end
        self._slack = lay.rows["slack"]
        self._one_sided = one_sided_hard

    def __call__(self, z: np.ndarray, res: SolveResult, Ax: np.ndarray, l: np.ndarray, u: np.ndarray) -> tuple[SolveResult, bool]:
        """``(result, usable)``: ``result`` is ``res`` or the reason the solution is refused."""
        if res.status not in CHECKABLE:
            return res, False
        if z is None or z.shape != (self.n_var,) or not math.isfinite(float(z.sum())):
            return SolveResult(SolveStatus.NON_FINITE, res.iterations, res.primal_residual, res.dual_residual, res.objective, res.solve_ms,
                               "non-finite solution", claimed=res.status), False
        self._A_csc.data[:] = Ax
        Az = self._A_csc @ z
        h1 = self._hard_end
        a, lo, hi = Az[:h1], l[:h1], u[:h1]
        viol = np.maximum(lo - a, a - hi)
        mag = np.maximum(np.abs(lo), np.abs(hi))
        if self._one_sided:
            mag = np.where(np.isfinite(mag), mag, np.minimum(np.abs(lo), np.abs(hi)))
        tol = HARD_ABS_TOL + HARD_REL_TOL * mag
        s0, s1 = self._slack
        vs = -Az[s0:s1]
        # soft rows (contiguous after the hard rows): one side is infinite
        r1 = self._soft_end
        sa = Az[h1:r1]
        sv = np.maximum(l[h1:r1] - sa, sa - u[h1:r1])
        worst = max(float((viol - tol).max()), float(vs.max()) - SLACK_SIGN_TOL, float(sv.max()) - SOFT_ROW_TOL)
        if not worst > 0.0 and math.isfinite(worst):
            return res, True
        bad_hard = int((viol > tol).sum() + (vs > SLACK_SIGN_TOL).sum())
        bad_soft = int((sv > SOFT_ROW_TOL).sum())
        worst_v = max(float(viol.max()), float(vs.max()), float(sv.max()))
        return SolveResult(SolveStatus.CONSTRAINT_VIOLATION, res.iterations, res.primal_residual, res.dual_residual,
                           res.objective, res.solve_ms,
                           f"{bad_hard} hard and {bad_soft} soft rows violated, worst {worst_v:.3g}", claimed=res.status), False
