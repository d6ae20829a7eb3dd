r"""Thruster effectiveness estimation inside the controller (the controller is never *told*).

Each step the measured state is compared with the model's one-step prediction from the previous
measured state and the command that was sent. For small errors the velocity and body-rate
residual is linear in the per-thruster effectiveness error ``delta = eta - 1``:

.. math:: \rho_k = \begin{bmatrix} v - \hat v \\ \omega - \hat\omega \end{bmatrix}
          \approx \Delta t \begin{bmatrix} R(q) M_F / m \\ J^{-1} M_\tau \end{bmatrix}
          \mathrm{diag}(u_{k-1})\, \delta = G_k \delta

and ``delta`` is estimated by exponentially forgotten least squares with a small ridge toward 0
(healthy). A thruster whose effectiveness stays below ``threshold`` while it has been commanded
enough to tell (``excitation``) for ``confirm`` consecutive steps is declared failed; the
controller then plans without it. Only stuck-off and weak thrusters are handled here; a stuck-on
thruster shows as effectiveness above 1 and is left to the runtime monitor.
"""

from __future__ import annotations

import math

import numpy as np

from .dynamics import Dynamics
from .rotation import quat_to_rot


class ThrusterHealthEstimator:
    """Recursive estimate of each thruster's effectiveness from one-step residuals.

    Args:
        dynamics: the controller's model (its ``step`` gives the prediction).
        dt: control period [s].
        forgetting: exponential forgetting factor per step (0 < f <= 1).
        ridge: regularization toward "healthy" [N^2 s^2 units of the normal matrix].
        threshold: effectiveness below which a thruster is suspected [-].
        excitation: smallest information (normal-matrix diagonal) to judge a thruster.
        confirm: consecutive suspect steps before a thruster is declared failed.
    """

    def __init__(self, dynamics: Dynamics, dt: float, *, forgetting: float = 0.97, ridge: float = 1e-8,
                 threshold: float = 0.4, excitation: float = 2e-7, confirm: int = 3):
        self.dyn = dynamics
        self.dt = float(dt)
        n = dynamics.n_u
        self.n = n
        self.forgetting = forgetting
        self.ridge = ridge
        self.threshold = threshold
        self.excitation = excitation
        self.confirm = confirm
        self.H = np.zeros((n, n))
        self.g = np.zeros(n)
        self.eta = np.ones(n)
        self.count = np.zeros(n, dtype=int)
        self.failed = np.zeros(n, dtype=bool)
        self._Gw = dynamics.JinvMt * self.dt  # rate rows (constant)
        self._GF = dynamics.MF_m * self.dt  # force rows in B (rotated each step)
        self._G = np.empty((6, n))
        self._ridge_eye = ridge * np.eye(n)

    def reset(self):
        self.H[:] = 0.0
        self.g[:] = 0.0
        self.eta[:] = 1.0
        self.count[:] = 0
        self.failed[:] = False

    def update(self, x_prev: np.ndarray, u_prev: np.ndarray, x_now: np.ndarray, pred: np.ndarray | None = None) -> np.ndarray:
        """Fold in one step; returns the mask of thrusters declared failed (latching).

        ``pred`` is the model's prediction ``f(x_prev, u_prev)`` over one control period when the
        caller has it already (the MPC computes it in its batched linearization).
        """
        if not (math.isfinite(float(x_prev.sum() + u_prev.sum() + x_now.sum()))):
            return self.failed
        if pred is None:
            pred = self.dyn.step(x_prev, u_prev, self.dt)
        rho = x_now[7:13] - pred[7:13]
        G = self._G
        G[:3] = quat_to_rot(x_prev[3:7]) @ self._GF
        G[3:] = self._Gw
        G *= u_prev[None, :]
        f = self.forgetting
        self.H *= f
        self.H += G.T @ G
        self.g *= f
        self.g += G.T @ rho
        Hd = np.diag(self.H)
        delta = np.linalg.solve(self.H + self._ridge_eye, self.g)
        self.eta = 1.0 + delta
        judged = Hd >= self.excitation
        suspect = judged & (self.eta < self.threshold) & ~self.failed
        self.count = np.where(suspect, self.count + 1, np.where(judged, 0, self.count))
        newly = self.count >= self.confirm
        if np.any(newly):
            self.failed |= newly
            # a failed thruster no longer informs the fit of the others
            self.H[newly, :] = 0.0
            self.H[:, newly] = 0.0
            self.g[newly] = 0.0
        return self.failed
