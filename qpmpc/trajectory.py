"""The plan the controller linearizes about, and its shifting and resampling from step to step.

:class:`Trajectory` holds the linearization trajectory ``(xbar_k, ubar_k)`` (and the flyby
progress ``sbar_k``), the time it starts at, the plan's one-knot extension past its end, and the
warm start of the next QP. Each step the controller

1. **shifts** it to the new time (:meth:`Trajectory.shift`): an index shift on uniform knots
   when the time moved by whole knots, else a resample at the new knot times (states linear,
   attitude slerp, inputs piecewise constant, extended past the end with the last input);
2. **linearizes** the model along it in one batched call (:meth:`Trajectory.linearize`: the N
   stages, the extension, and optionally the one-step prediction of the measured state);
3. after a usable solve, **reads back** the new plan ``x_k = xbar_k (+) dx_k``,
   ``u_k = ubar_k + du_k`` (:meth:`Trajectory.read_back`).

Loop invariant: ``xbar`` / ``ubar`` always hold the plan the next step shifts from (a failed step
leaves the shifted previous plan in place).
"""

from __future__ import annotations

import numpy as np

from .dynamics import NDX, Dynamics, state_retract
from .layout import Layout
from .plan import Plan
from .rotation import quat_error, quat_exp, quat_mul


class Trajectory:
    """The plan and its warm start (see the module doc).

    Args:
        dyn: the model; knot_dt: knot spacings ``(N,)`` [s]; dt: the first spacing [s];
        uniform: whether every spacing is ``dt``; control_dt: the control period [s] (the health
        prediction's step); lay: the QP layout (for the warm start and the read-back).
    """

    def __init__(self, dyn: Dynamics, knot_dt: np.ndarray, dt: float, uniform: bool, control_dt: float, lay: Layout):
        self.dyn = dyn
        self.knot_dt = knot_dt
        self.knot_times = np.r_[0.0, np.cumsum(knot_dt)]
        self.dt = dt
        self.uniform = uniform
        self.lay = lay
        self.N, self.nu = lay.N, lay.nu
        N, nu = self.N, self.nu
        # one batched linearization per step: the N stages, the plan's extension past its end, and
        # the one-step prediction of the measured state (for the health estimate)
        self._lin_x = np.empty((N + 2, 13))
        self._lin_u = np.empty((N + 2, nu))
        self._lin_h = np.r_[knot_dt, knot_dt[-1], control_dt]
        # the warm start's shift: slacks (G columns per stage, in stage order) move one stage
        # earlier, duals one row block earlier
        src = lay.dual_shift_source()
        self._y_src = np.maximum(src, 0)
        self._y_valid = (src >= 0).astype(float)
        self.clear()

    def clear(self) -> None:
        """Forget the plan and the warm start."""
        self.xbar: np.ndarray | None = None
        self.ubar: np.ndarray | None = None
        self.sbar: np.ndarray | None = None
        self.x_ext: np.ndarray | None = None
        self.ext_lin = None
        self.t_plan: float | None = None
        self.z_prev = self.y_prev = None
        self.z_warm = self.y_warm = None

    # ---- starting and shifting ----------------------------------------------------------------
    def start(self, guess, t: float) -> None:
        """Start from ``guess = (xs, us, ss)`` at ``t`` (no warm start for the first solve)."""
        self.xbar, self.ubar, self.sbar = guess
        self.x_ext = None
        self.t_plan = t
        self.z_warm = self.y_warm = None

    def drop(self, t: float) -> None:
        """No plan left (a blind step past the plan's end)."""
        self.clear()
        self.t_plan = t

    def forget_warm_start(self) -> None:
        self.z_prev = self.y_prev = None
        self.z_warm = self.y_warm = None

    def shift(self, t: float) -> int:
        """Move the plan to start at ``t``: an index shift on uniform knots, else a resample.

        Returns the number of whole knots shifted (0 when resampled).
        """
        shift = (t - self.t_plan) / self.dt
        n_shift = round(shift)
        if self.uniform and abs(shift - n_shift) < 1e-6:
            nu = self.nu
            for _ in range(max(n_shift, 0)):
                xb, ub = self.xbar, self.ubar
                x_end = self.x_ext if (self.x_ext is not None and n_shift == 1) else self.dyn.step(xb[-1], ub[-1, :nu])
                self.xbar = np.vstack([xb[1:], x_end])
                self.ubar = np.vstack([ub[1:], ub[-1:]])
                if self.sbar is not None:
                    self.sbar = np.r_[self.sbar[1:], self.sbar[-1] + self.dt * ub[-1, nu]]
        else:
            self.xbar, self.ubar, self.sbar = self.resample(t - self.t_plan)
            n_shift = 0
        self.t_plan = t
        return n_shift

    def shift_warm_start(self, n_shift: int) -> None:
        """After a one-knot shift the previous deviations are already folded into xbar/ubar: the
        new QP's solution is near zero except for the slacks, which shift with the stages, and the
        duals shift by row blocks. Any other shift starts cold."""
        if self.z_prev is not None and n_shift == 1:
            lay = self.lay
            sl, G = lay.slack_slice, lay.n_slack
            self.z_warm = np.zeros(lay.n_var)
            self.z_warm[sl][:-G] = self.z_prev[sl][G:]
            self.y_warm = self.y_prev[self._y_src] * self._y_valid
        else:
            self.z_warm = self.y_warm = None

    def resample(self, delta: float):
        """The plan at the new knots ``delta + knot_times`` (interpolated, extended).

        States are interpolated linearly (slerp for the attitude), inputs are piecewise
        constant, and beyond the old plan's end it is extended with its last input.
        """
        xb, ub = self.xbar, self.ubar
        nu = self.nu
        tau_old = self.knot_times
        tau_new = delta + self.knot_times
        X = [xb]
        T = [tau_old]
        U = [ub]
        x_last, t_last, h = xb[-1], tau_old[-1], self.knot_dt[-1]
        first = True
        while t_last < tau_new[-1] + 1e-9:
            x_last = self.x_ext if (first and self.x_ext is not None) else self.dyn.step(x_last, ub[-1, :nu], h)
            first = False
            t_last = t_last + h
            X.append(x_last[None])
            T.append([t_last])
            U.append(ub[-1:])
        X = np.vstack(X)
        T = np.concatenate(T)
        U = np.vstack(U)
        i0 = np.clip(np.searchsorted(T, tau_new, side="right") - 1, 0, len(T) - 2)
        a = ((tau_new - T[i0]) / (T[i0 + 1] - T[i0]))[:, None]
        x0, x1 = X[i0], X[i0 + 1]
        out = x0 + a * (x1 - x0)
        out[:, 3:7] = quat_mul(x0[:, 3:7], quat_exp(a * quat_error(x1[:, 3:7], x0[:, 3:7])))
        uu = U[i0[:-1]]
        sb = None
        if self.sbar is not None:
            sx = np.r_[self.sbar, self.sbar[-1] + np.cumsum(np.full(len(T) - len(tau_old), h)) * ub[-1, nu]]
            sb = sx[i0] + a[:, 0] * (sx[i0 + 1] - sx[i0])
        return out, uu, sb

    # ---- linearization and read-back ----------------------------------------------------------
    def linearize(self, prediction=None):
        """``(xf, Ak, Bk)`` along the plan, in one batched call with the extension past its end
        (kept for the read-back and the next shift) and, if ``prediction = (x_prev, u_prev)``
        is given, the one-step prediction of the measurement (``xf[N + 1]``)."""
        N, nu = self.N, self.nu
        xb, ub = self.xbar, self.ubar
        n_lin = N + 2 if prediction is not None else N + 1
        X, U = self._lin_x, self._lin_u
        X[:N + 1] = xb
        U[:N] = ub[:, :nu]
        U[N] = ub[-1, :nu]
        if prediction is not None:
            X[N + 1] = prediction[0]
            U[N + 1] = prediction[1]
        xf_all, A_all, B_all = self.dyn.linearize(X[:n_lin], U[:n_lin], self._lin_h[:n_lin])
        self.ext_lin = (xf_all[N], A_all[N], B_all[N])
        self.x_ext = xf_all[N]
        return xf_all, A_all[:N], B_all[:N]

    def read_back(self, z: np.ndarray, y: np.ndarray, u_high: np.ndarray, u_low=0.0) -> None:
        """Take the QP's solution: the N + 1 knots and, corrected to first order for the new last
        knot and input, the extension past the end, retracted in one call; thrusts clipped to
        ``[u_low, u_high]``. The solution becomes the next warm start's source."""
        lay = self.lay
        N, nu, nd = self.N, self.nu, lay.nd
        xb, ub = self.xbar, self.ubar
        no = (N + 1) * nd
        dX = z[:no].reshape(N + 1, nd)
        dU = z[no: no + N * lay.nuu].reshape(N, lay.nuu)
        xe, Ae, Be = self.ext_lin
        Xr = np.concatenate([xb, xe[None]])
        dR = np.concatenate([dX[:, :NDX], (Ae @ dX[N, :NDX] + Be @ dU[N - 1, :nu])[None]])
        Xn = state_retract(Xr, dR)
        self.xbar = Xn[:N + 1]
        self.x_ext = Xn[N + 1]
        self.ubar = ub + dU
        np.clip(self.ubar[:, :nu], u_low, u_high, out=self.ubar[:, :nu])
        if self.sbar is not None:
            self.sbar = self.sbar + dX[:, NDX]
        self.z_prev, self.y_prev = z, y
        self.z_warm = None

    def warm_start_for(self, backend) -> tuple:
        """Give the backend its warm start; returns ``(z_warm, y_warm)`` as given (None: cold)."""
        if self.z_warm is not None:
            backend.warm_start(self.z_warm, self.y_warm)
            return self.z_warm, self.y_warm
        if self.z_prev is not None:
            zw = np.zeros(self.lay.n_var)
            backend.warm_start(zw, self.y_prev)
            return zw, self.y_prev
        return None, None

    def plan(self, t: float, dt: float) -> Plan:
        """The current plan as the :class:`~qpmpc.plan.Plan` a step returns (copies)."""
        return Plan(t, dt, self.xbar.copy(), self.ubar[:, :self.nu].copy(),
                    None if self.sbar is None else self.sbar.copy(), self.knot_times.copy())
