r"""Camera pointing cone: the body boresight stays within a cone around the direction to a target.

With ``b`` the boresight in the body frame (unit), ``p_t`` the target point and, at stage k, the
predicted attitude ``Rbar_k`` and position ``pbar_k``, the direction to the target is
``d_k = (p_t - pbar_k) / |p_t - pbar_k|`` and the boresight's angle from it is
``theta_k = acos(d_k^T R(q_k) b)``; the cone is ``theta_k <= alpha``. With
``q = qbar * Exp(dtheta)`` (the controller's error state), ``R(q) b = Rbar (b + dtheta x b) +
O(|dtheta|^2)``, so ``d cos(theta) = c_k^T dtheta`` with ``c_k = b x (Rbar_k^T d_k)``, whose norm is
exactly ``sin(thetabar_k)``: ``d theta = -chat_k^T dtheta`` with the unit vector
``chat_k = c_k / sin(thetabar_k)``. The row, linear in ``dtheta_k`` and in radians (scaled like
the rate rows, whatever the angle), is

.. math::
    \hat c_k^T \delta\theta_k + s_k \ge \bar\theta_k - (\alpha - \mu)

(``s_k >= 0`` the slack when soft). The direction ``d_k`` is taken at the predicted position (the
row does not move the vehicle to point; it turns it). A stage whose boresight is on the target
line (``sin(thetabar) < 1e-6``, far inside the cone) or within 1 mm of the target gets no row.
The linearization drops a second-order term, ``|dtheta|^2 cot(theta) / 2`` at most: the margin
``mu`` [rad] tightens the cone so that a solve's deviation ``|dtheta| <= sqrt(2 mu tan(alpha))``
(0.10 rad for 15 degrees and the default 0.02 rad) still keeps the true boresight inside
``alpha``. tests/test_pointing.py checks the row against finite differences of the true angle,
this bound over random deviations, and model flights that stay inside the cone.

This is the worked example of docs/extending.md: one class, registered with
``LingerMPC(..., constraints=[PointingCone(...)])`` (or ``FlybyMPC``); it is off unless given.
"""

from __future__ import annotations

import numpy as np

from ..errors import InvalidArgumentError
from ..layout import Layout, RowGroup
from ..qp import QPData, SparseBuilder
from ..rotation import quat_to_rot
from .base import INF, Constraint, StepContext, staged_entries

#: below this distance [m] to the target the direction is undefined and the stage's row is off
MIN_TARGET_DISTANCE = 1e-3


def _vector3(name: str, v) -> np.ndarray:
    try:
        a = np.asarray(v, dtype=float)
    except (TypeError, ValueError):
        raise InvalidArgumentError(name, f"expected 3 numbers, got {v!r}") from None
    if a.shape != (3,) or not np.all(np.isfinite(a)):
        raise InvalidArgumentError(name, f"expected 3 finite numbers, got {v!r}")
    return a


class PointingCone(Constraint):
    """Keep the body axis ``boresight`` within ``half_angle`` [rad] of the direction to ``target``.

    Args:
        target: the point to look at, in the station frame [m].
        half_angle: the cone's half-angle [rad], in (0, pi/2).
        boresight: the camera axis in the body frame (normalized here; default +x).
        margin: the cone is tightened by this [rad], in [0, half_angle), to cover the linearization
            (module doc).
        soft: True (default): rows with their own slack group ``name`` (exact penalty, as the
            keep-out rows); False: hard rows (a start outside the cone makes the QP infeasible).
        name: the row group's (and slack group's) name, so two cones can coexist.

    ``info`` after a step: ``<name>_angle_max``, the largest predicted boresight angle from the
    target direction over stages 1..N [rad] (before the solve).
    """

    def __init__(self, target, half_angle: float, boresight=(1.0, 0.0, 0.0), *, margin: float = 0.02,
                 soft: bool = True, name: str = "pointing"):
        from .._checks import argument_number

        self.target = _vector3("target", target)
        b = _vector3("boresight", boresight)
        nb = float(np.linalg.norm(b))
        if nb < 1e-9:
            raise InvalidArgumentError("boresight", f"expected a non-zero axis, got {boresight!r}")
        self.boresight = b / nb
        self.half_angle = argument_number("half_angle", half_angle, low=0.0, low_open=True, high=np.pi / 2)
        self.margin = argument_number("margin", margin, low=0.0)
        if not self.margin < self.half_angle:
            raise InvalidArgumentError("margin", f"must be below half_angle ({self.half_angle!r} rad), got {margin!r}")
        if not isinstance(soft, (bool, np.bool_)):
            raise InvalidArgumentError("soft", f"expected True or False, got {soft!r}")
        if not isinstance(name, str) or not name.isidentifier():
            raise InvalidArgumentError("name", f"expected an identifier, got {name!r}")
        self.soft = bool(soft)
        self.name = name
        self.slack_group = name if self.soft else None
        #: the tightened half-angle the rows hold [rad]
        self.alpha_eff = self.half_angle - self.margin
        self.info = {f"{name}_angle_max": float("nan")}

    def row_groups(self, N, nd, nuu):
        return [RowGroup(self.name, N, 1, "soft" if self.soft else "hard")]

    def declare(self, lay: Layout, A: SparseBuilder) -> None:
        A.add(f"{self.name}_th", *staged_entries(lay, self.name, np.arange(3, 6)))
        if self.soft:
            kk1 = np.arange(1, lay.N + 1)
            A.add(f"{self.name}_s", lay.stage_rows(self.name).ravel(), lay.isl(kk1, lay.slack_index(self.name)))

    def bind(self, lay: Layout, qp: QPData) -> None:
        if self.soft:
            qp.A.values[qp.A.blocks[f"{self.name}_s"]] = 1.0
        self._V, self._blk = qp.A.values, qp.A.blocks[f"{self.name}_th"]
        r0, r1 = lay.rows[self.name]
        self._l = qp.l[r0:r1]

    def rows_at(self, q: np.ndarray, p: np.ndarray):
        """``(c, cos_bar, ok)`` at attitudes ``q`` ``(n, 4)`` and positions ``p`` ``(n, 3)``: the
        gradient of the boresight cosine in ``dtheta`` ``(n, 3)``, the cosine ``(n,)`` and whether
        the direction to the target is defined."""
        R = quat_to_rot(q)
        rel = self.target - p
        dist = np.linalg.norm(rel, axis=1)
        ok = dist > MIN_TARGET_DISTANCE
        d = rel / np.where(ok, dist, 1.0)[:, None]
        cos_bar = np.einsum("ni,nij,j->n", d, R, self.boresight)
        c = np.cross(self.boresight, np.einsum("nji,nj->ni", R, d))
        return c, cos_bar, ok

    def angle_rows(self, q: np.ndarray, p: np.ndarray):
        """``(chat, theta, ok)``: the row's coefficients on ``dtheta`` ``(n, 3)`` (minus the
        angle's gradient, a unit vector), the boresight angle ``(n,)`` [rad] and whether the
        stage gets a row."""
        c, cos_bar, ok = self.rows_at(q, p)
        theta = np.arccos(np.clip(cos_bar, -1.0, 1.0))
        sn = np.sin(theta)
        ok = ok & (sn > 1e-6)
        return c / np.where(ok, sn, 1.0)[:, None], theta, ok

    def update(self, ctx: StepContext) -> None:
        chat, theta, ok = self.angle_rows(ctx.xb[1:, 3:7], ctx.pbar)
        self._V[self._blk] = chat.ravel()
        self._l[:] = np.where(ok, theta - self.alpha_eff, -INF)
        ang = theta[ok]
        self.info = {f"{self.name}_angle_max": float(ang.max()) if ang.size else float("nan")}
