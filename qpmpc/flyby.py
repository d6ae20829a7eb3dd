r"""Flyby mode: model predictive contouring control (MPCC) through the inspection points.

The state gains the path progress ``s`` [m] and the input a virtual progress speed ``v_s``
[m/s] (``s_{k+1} = s_k + dt_k v_s``, ``0 <= v_s <= speed_limit(s)``). With ``gamma`` the blended
path (qpmpc/path.py) and ``t`` its unit tangent at the predicted progress ``sbar``:

.. math::
    e = p - \gamma(\bar s) - t (s - \bar s), \qquad e_l = t^T e, \qquad e_c = (I - t t^T) e

Both are linear in ``(p, s)``, so ``q_c |e_c|^2 + q_l e_l^2 = e^T W e`` with
``W = q_c I - (q_c - q_l) t t^T`` is quadratic: its Hessian blocks ``W`` (position),
``-q_l t`` (position-progress) and ``q_l`` (progress) are rewritten every step (``Px``). The cost
also rewards progress (``-q_prog dt_k v_s``), tracks the path's attitude and the velocity
``t v_s``, and keeps every input, keep-out, keep-in, thrust and velocity term of linger mode,
through the same :class:`~qpmpc.mpc.SequentialMPC` machinery.

The virtual progress is re-anchored each step to the measured position's projection on the
path, clipped so that it never decreases and never runs ahead of the plan.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from .dynamics import NDX
from .errors import InvalidArgumentError
from .mission import Mission
from .mpc import (
    _SETTINGS_RANGES,
    MPCSettings,
    SequentialMPC,
    _check_mission,
    _check_settings,
)
from .path import BlendedPath
from .qp import SparseBuilder
from .rotation import quat_error


@dataclass(frozen=True)
class FlybySettings(MPCSettings):
    """MPCC tuning (on top of :class:`MPCSettings`).

    Attributes:
        q_contour, q_lag: weights of the contouring and lag errors [1/m^2].
        q_prog: reward per metre of progress.
        r_vs: weight pulling the progress speed toward the speed-limit profile.
        max_cut: how far a corner blend may cut a corner [m].
        a_brake: deceleration the speed-limit profile plans with [m/s^2].
        a_lat: lateral acceleration allowed on the corner blends [m/s^2].
        v_cruise: largest progress speed [m/s] (the velocity box may allow more along diagonals).
        a_accel: if set, the speed-limit profile also ramps up at this rate [m/s^2] from rest.
        end_zone: stages within this of the path's end hold the velocity at rest [m].
        osqp_rho: OSQP's initial rho; flyby keeps OSQP's default 0.1 (larger values lengthen its
            worst solves: max 140 iterations at 0.1, 290-400 at 0.3-0.7 on the reference route).
    """

    dt: float | None = 0.3
    q_contour: float = 400.0
    q_lag: float = 100.0
    q_prog: float = 1.0
    r_vs: float = 50.0
    q_pos: float = 0.0
    q_vel: float = 20.0
    max_cut: float = 0.10
    a_brake: float = 0.07
    a_lat: float = 0.10
    v_cruise: float = 0.27
    a_accel: float | None = None
    end_zone: float = 0.02
    osqp_rho: float = 0.1

    def __post_init__(self):
        _check_settings(self, _FLYBY_RANGES)
        if self.a_accel is not None:
            _check_settings_value(self, "a_accel")


_FLYBY_RANGES = {**_SETTINGS_RANGES, "q_contour": (0.0, False, False), "q_lag": (0.0, False, False),
                 "q_prog": (0.0, False, False), "r_vs": (0.0, False, False), "max_cut": (0.0, True, False),
                 "a_brake": (0.0, True, False), "a_lat": (0.0, True, False), "v_cruise": (0.0, True, False),
                 "end_zone": (0.0, False, False)}


def _check_settings_value(st, name: str) -> None:
    from ._checks import argument_number

    argument_number(f"{type(st).__name__}.{name}", getattr(st, name), low=0.0, low_open=True)


class FlybyMPC(SequentialMPC):
    """Flyby controller: contouring and lag errors versus progress, no stops until the last point."""

    n_s = 1
    n_vs = 1

    def __init__(self, mission: Mission, control_rate_hz: float = 10.0, settings: FlybySettings | None = None, **kw):
        _check_mission(mission)
        if settings is not None and not isinstance(settings, FlybySettings):
            raise InvalidArgumentError("settings", f"expected FlybySettings (or None), got {type(settings).__name__}")
        settings = settings or FlybySettings()
        self.bpath = BlendedPath(mission.positions, np.array([p.q for p in mission.points]),
                                 np.array([p.r_in for p in mission.points]), max_cut=settings.max_cut,
                                 v_max=mission.limits.v_max, w_max=mission.limits.w_max, a_brake=settings.a_brake,
                                 a_lat=settings.a_lat, v_cruise=settings.v_cruise, a_accel=settings.a_accel)
        self.path_length = self.bpath.length
        self._s_anchor = 0.0
        super().__init__(mission, control_rate_hz, settings, **kw)

    # ---- layout ------------------------------------------------------------------------------
    def _build_cost_pattern(self, P: SparseBuilder):
        N, nuu, nu = self.N, self.nuu, self.nu
        kk1 = np.arange(1, N + 1)
        diag = np.r_[np.arange(3, NDX), NDX]  # attitude, velocity, rate, progress
        P.add("x_diag", (self.ix(kk1)[:, None] + diag[None]).ravel(), (self.ix(kk1)[:, None] + diag[None]).ravel())
        iu, ju = np.triu_indices(3)
        P.add("pos_blk", (self.ix(kk1)[:, None] + iu[None]).ravel(), (self.ix(kk1)[:, None] + ju[None]).ravel())
        P.add("pos_s", (self.ix(kk1)[:, None] + np.arange(3)[None]).ravel(), np.repeat(self.ix(kk1) + NDX, 3))
        kk = np.arange(N)
        ud = (self.iu(kk)[:, None] + np.arange(nuu)[None]).ravel()
        P.add("u_diag", ud, ud)
        a = (self.iu(kk[:-1])[:, None] + np.arange(nu)[None]).ravel()
        b = (self.iu(kk[1:])[:, None] + np.arange(nu)[None]).ravel()
        P.add("du_off", a, b)
        sl = self.isl(1, 0) + np.arange(3 * N)
        P.add("slack", sl, sl)
        self._triu = (iu, ju)

    def _fill_constant_cost(self, P: SparseBuilder):
        st, N, nu = self.settings, self.N, self.nu
        wt = np.ones(N)
        wt[-1] = st.terminal_factor
        self._wt = wt
        w = np.r_[np.full(3, st.q_att), np.full(3, st.q_vel), np.full(3, st.q_rate), st.q_lag]
        self._Wd = w[None, :] * wt[:, None]
        P.values[P.blocks["x_diag"]] = self._Wd.ravel()
        ud = np.zeros((N, self.nuu))
        ud[:, :nu] = st.r_u + st.r_du * np.r_[np.full(N - 1, 2.0), 1.0][:, None]
        ud[:, nu] = st.r_vs
        P.values[P.blocks["u_diag"]] = ud.ravel()
        P.values[P.blocks["du_off"]] = -st.r_du
        P.values[P.blocks["slack"]] = st.slack_l2

    # ---- hooks -------------------------------------------------------------------------------
    def _initial_guess(self, x, t):
        xs = np.tile(x, (self.N + 1, 1))
        self._s_anchor = self._project(x[0:3], 0.0)
        return xs, np.zeros((self.N, self.nuu)), np.full(self.N + 1, self._s_anchor)

    def _project(self, p: np.ndarray, s_guess: float, window: float = 0.6) -> float:
        s = np.clip(s_guess + np.linspace(-window, window, 121), 0.0, self.path_length)
        d = np.linalg.norm(self.bpath.position(s) - p, axis=1)
        return float(s[int(np.argmin(d))])

    def _s_measured(self, x: np.ndarray) -> float:
        """Progress anchor: projection of the measured position, monotone, never ahead of the plan."""
        sb0 = float(self._sbar[0])
        proj = self._project(x[0:3], sb0)
        s0 = min(max(proj, self._s_anchor), max(sb0, self._s_anchor))
        self._s_anchor = s0
        return s0

    def _vs_bounds(self):
        return 0.0, self.bpath.speed_limit(self._sbar[:-1])

    def _box_limits(self, tk):
        s = self._sbar[1:]
        end = s >= self.path_length - self.settings.end_zone
        return np.where(end, self.settings.hold_speed, self.v_max), np.full(len(tk), self.w_max)

    def _stage_cost(self, tk, xb, ub, err):
        st, N, nu, nd = self.settings, self.N, self.nu, self.nd
        sb = self._sbar[1:]
        gam, tan, _ = self.bpath._eval(sb)
        pbar = xb[1:, 0:3]
        e0 = pbar - gam
        qc, ql = st.q_contour, st.q_lag
        wt = self._wt
        # W = qc I - (qc - ql) t t^T, per stage
        W = qc * np.eye(3)[None] - (qc - ql) * tan[:, :, None] * tan[:, None, :]
        W *= wt[:, None, None]
        iu, ju = self._triu
        P = self.qp.P
        P.values[P.blocks["pos_blk"]] = W[:, iu, ju].ravel()
        P.values[P.blocks["pos_s"]] = (-ql * wt[:, None] * tan).ravel()
        q = self.qp.q
        qx = np.zeros((N + 1, nd))
        qx[1:, 0:3] = np.einsum("nij,nj->ni", W, e0)
        qx[1:, NDX] = -ql * wt * np.einsum("ni,ni->n", tan, e0)
        vs = ub[:, nu]
        qref = self.bpath.attitude(sb)
        wref = self.bpath.attitude_rate(sb, vs)
        qx[1:, 3:6] = self._Wd[:, 0:3] * quat_error(xb[1:, 3:7], qref)
        qx[1:, 6:9] = self._Wd[:, 3:6] * (xb[1:, 7:10] - tan * vs[:, None])
        qx[1:, 9:12] = self._Wd[:, 6:9] * (xb[1:, 10:13] - wref)
        q[: (N + 1) * nd] = qx.ravel()
        gu = np.zeros((N, self.nuu))
        gu[:, :nu] = self._input_gradient(ub)
        # progress reward, shaped: -q_prog dt v_s plus r_vs/2 (v_s - vlim(sbar))^2, whose
        # unconstrained optimum sits at the speed limit, so the limit's bound row is rarely
        # active (a linear reward pressing on an active bound makes ADMM crawl, as with slacks)
        gu[:, nu] = st.r_vs * (vs - self.bpath.speed_limit(self._sbar[:-1])) - st.q_prog * self.knot_dt
        o = (N + 1) * nd
        q[o: o + N * self.nuu] = gu.ravel()
        q[self.isl(1, 0): self.isl(1, 0) + 3 * N] = st.slack_l1
        return P.data()
