r"""Linger mode's time-parameterized reference through the inspection points.

Each leg ``i -> i+1`` departs at ``t_i + t_l_i`` and is flown along the straight segment with a
trapezoidal speed profile (acceleration ``a_ref``, cruise speed chosen so the leg ends at
``t_{i+1}``); the attitude is slerped with the same normalized progress. Where the operator's
time cannot be met within the limits (speed along the leg, body rate, acceleration), the arrival
is moved to the earliest feasible time and every later time shifts with it; the delays are
reported in :attr:`LingerSchedule.delays`.

Speeds are bounded per component (the contract's box), so the speed allowed along a unit
direction ``d`` is ``v_max / max_i |d_i|``; the reference uses a fraction ``speed_factor`` of it
to leave the MPC room to correct errors.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from .mission import Mission
from .rotation import quat_error, quat_exp, quat_mul


@dataclass(frozen=True)
class Leg:
    t_dep: float  #: departure [s]
    t_arr: float  #: arrival [s]
    p0: np.ndarray
    p1: np.ndarray
    q0: np.ndarray
    q1: np.ndarray
    v_cruise: float  #: [m/s]
    t_acc: float  #: duration of the acceleration ramp [s]
    rotvec: np.ndarray  #: body rotation vector from q0 to q1 [rad]

    @property
    def length(self) -> float:
        return float(np.linalg.norm(self.p1 - self.p0))


class LingerSchedule:
    """Reference states ``x_ref(t)`` for linger mode, built once from a mission.

    Args:
        mission: the checked mission.
        a_ref: acceleration of the reference profile [m/s^2] (well below what the thrusters give).
        speed_factor: fraction of the speed limit along each leg the reference may use.
        rate_factor: fraction of ``w_max`` the reference body rate may use.
        points, limits: fly these points with these limits instead of the mission's (a re-timed
            rest of the schedule, :meth:`LingerMPC.resume <qpmpc.mpc.LingerMPC>`).
    """

    def __init__(self, mission: Mission, *, a_ref: float = 0.03, speed_factor: float = 0.85, rate_factor: float = 0.7,
                 points=None, limits=None):
        pts = mission.points if points is None else tuple(points)
        lim = mission.limits if limits is None else limits
        self.points = pts
        legs: list[Leg] = []
        delays = []
        shift = 0.0
        t_prev_arr = pts[0].t
        for i in range(len(pts) - 1):
            p0, p1 = pts[i].r, pts[i + 1].r
            d = p1 - p0
            L = float(np.linalg.norm(d))
            v_lim = speed_factor * lim.v_max / float(np.max(np.abs(d / L)))
            rot = quat_error(pts[i + 1].q, pts[i].q)
            ang = float(np.linalg.norm(rot))
            t_dep = t_prev_arr + pts[i].t_l
            T_req = pts[i + 1].t + shift - t_dep
            # the slowest admissible profile: speed and rate both within limits
            if ang > 1e-9:
                # peak rate = ang * v_c / L per norm; bound the largest component
                comp = float(np.max(np.abs(rot))) / ang
                v_lim = min(v_lim, rate_factor * lim.w_max / (comp * ang) * L)
            T_min = L / v_lim + v_lim / a_ref
            T = max(T_req, T_min)
            # cruise speed for duration T: L = v (T - v / a)
            disc = (a_ref * T) ** 2 - 4.0 * a_ref * L
            v_c = 0.5 * (a_ref * T - np.sqrt(max(disc, 0.0)))
            v_c = min(v_c, v_lim)
            t_acc = v_c / a_ref
            legs.append(Leg(t_dep, t_dep + T, p0, p1, pts[i].q, pts[i + 1].q, v_c, t_acc, rot))
            delay = T - T_req
            delays.append(max(delay, 0.0))
            shift += max(delay, 0.0)
            t_prev_arr = t_dep + T
        self.legs = tuple(legs)
        self.delays = tuple(delays)
        self.arrivals = tuple([pts[0].t] + [leg.t_arr for leg in legs])
        self.departures = tuple(leg.t_dep for leg in legs)
        self.t_end = t_prev_arr + pts[-1].t_l
        A = {
            "t_dep": np.array([g.t_dep for g in legs]), "t_arr": np.array([g.t_arr for g in legs]),
            "L": np.array([g.length for g in legs]), "v_c": np.array([g.v_cruise for g in legs]),
            "t_acc": np.array([g.t_acc for g in legs]), "p0": np.array([g.p0 for g in legs]),
            "dir": np.array([(g.p1 - g.p0) / g.length for g in legs]), "q0": np.array([g.q0 for g in legs]),
            "rotvec": np.array([g.rotvec for g in legs]),
        }
        self._arrivals = np.array(self.arrivals[1:])
        self._next_dep = np.r_[np.array(self.departures[1:]), np.inf]
        self._departures = np.array(self.departures)
        acc = np.divide(A["v_c"], A["t_acc"], out=np.zeros_like(A["v_c"]), where=A["t_acc"] > 0)
        # every per-leg number in one row, so a batch of times gathers its legs' data in one take:
        # t_dep, duration T, L, v_c, t_acc, acc, p0 (3), dir (3), q0 (4), rotvec (3)
        self._pack = np.hstack([A["t_dep"][:, None], (A["t_arr"] - A["t_dep"])[:, None], A["L"][:, None],
                                A["v_c"][:, None], A["t_acc"][:, None], acc[:, None], A["p0"], A["dir"],
                                A["q0"], A["rotvec"]])

    @property
    def total_delay(self) -> float:
        return float(sum(self.delays))

    def leg_index(self, t: np.ndarray) -> np.ndarray:
        """Index of the leg in progress (or being waited for) at each time, shape like ``t``."""
        return np.clip(np.searchsorted(self._departures, t, side="right") - 1, 0, len(self.legs) - 1)

    def holding(self, t: np.ndarray, li: np.ndarray | None = None) -> np.ndarray:
        """True where the reference is at rest at a point (lingering, or after the last arrival).

        ``li``: the times' :meth:`leg_index`, when the caller has it already.
        """
        t = np.asarray(t, dtype=float)
        if li is None:
            li = self.leg_index(t)
        return (t < self.legs[0].t_dep) | ((t >= self._arrivals[li]) & (t < self._next_dep[li]))

    def states(self, t: np.ndarray, li: np.ndarray | None = None) -> np.ndarray:
        """Reference 13-states at times ``t`` (1-D array) [r, q, v, w], vectorized.

        ``li``: the times' :meth:`leg_index`, when the caller has it already.
        """
        t = np.atleast_1d(np.asarray(t, dtype=float))
        if li is None:
            li = self.leg_index(t)
        g = self._pack.take(li, axis=0).T  # (20, n): one row per leg quantity
        tdep, T, L, vc, tacc, acc = g[0], g[1], g[2], g[3], g[4], g[5]
        tau = np.clip(t - tdep, 0.0, T)
        # three phases of the trapezoidal speed profile: accelerate, cruise, brake
        ph_acc = tau < tacc
        ph_brk = tau > T - tacc
        rem = T - tau
        s = np.where(ph_acc, 0.5 * acc * tau**2,
                     np.where(ph_brk, L - 0.5 * acc * rem**2, 0.5 * acc * tacc**2 + vc * (tau - tacc)))
        v = np.where(ph_acc, acc * tau, np.where(ph_brk, acc * rem, vc))
        d = g[9:12].T
        rot = g[16:19].T
        out = np.empty((len(t), 13))
        out[:, 0:3] = g[6:9].T + s[:, None] * d
        out[:, 3:7] = quat_mul(g[12:16].T, quat_exp((s / L)[:, None] * rot))
        out[:, 7:10] = d * v[:, None]
        out[:, 10:13] = rot * (v / L)[:, None]  # body rate of the slerp (constant axis in B)
        return out
