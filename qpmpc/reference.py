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

import math
from dataclasses import dataclass

import numpy as np

from .geometry import EllipsoidSet, push_out_of_keepouts, segment_distance_lower_bound
from .mission import Mission
from .rotation import quat_error, quat_exp, quat_mul

#: the bend of the reference round a keep-out (:func:`bend_round_keepouts`): the shift is
#: smoothed over time with a Gaussian of this standard deviation [s] (truncated at 3 sigma)...
BEND_SIGMA_S = 1.0
#: ...on a grid of absolute times this far apart [s] (so every step sees the same bend)
BEND_GRID_S = 0.1
#: a point is moved across its leg by at most this many times the normal move it needs (a leg
#: aimed at an ellipsoid's centre has no sideways way round: the final projection decides)
BEND_LATERAL_MAX = 3.0
#: the bend fades out over this distance [m] toward each end of a leg: an inspection point is
#: where the operator wants the vehicle, and one may lie in a keep-out's clearance shell (outside
#: the ellipsoid is all ``qpmpc check`` asks); there the keep-out rows alone keep the plan out
BEND_POINT_RAMP_M = 0.5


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

    def directions(self, t: np.ndarray, li: np.ndarray | None = None) -> np.ndarray:
        """Unit direction ``(n, 3)`` of the leg in progress (or waited for) at each time."""
        if li is None:
            li = self.leg_index(np.atleast_1d(np.asarray(t, dtype=float)))
        return self._pack[li, 9:12]

    def leg_clearance(self, ellipsoids: EllipsoidSet) -> np.ndarray:
        """A lower bound [m] on the distance of each leg's segment from the nearest ellipsoid.

        In an ellipsoid's own scaled coordinates (the unit ball) the segment's distance from the
        origin is ``s``; every point of the segment is then at least ``a_min (s - 1)`` from the
        ellipsoid (:meth:`~qpmpc.geometry.EllipsoidSet.distance_lower_bound`). The reference
        stays on its leg's segment (at rest at its ends), so a leg whose bound is at least the
        bend's clearance needs no bend anywhere. Computed once per ellipsoid set and kept.
        """
        cached = getattr(self, "_leg_clearance", None)
        if cached is not None and cached[0] is ellipsoids:
            return cached[1]
        lb = segment_distance_lower_bound(np.array([g.p0 for g in self.legs]).reshape(-1, 3),
                                          np.array([g.p1 for g in self.legs]).reshape(-1, 3), ellipsoids)
        self._leg_clearance = (ellipsoids, lb)
        return lb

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


def bend_round_keepouts(schedule: LingerSchedule, tk: np.ndarray, xs: np.ndarray, ellipsoids: EllipsoidSet,
                        clearance: float) -> np.ndarray:
    """The reference states ``xs`` (the schedule's at the times ``tk``) bent round the keep-outs.

    Where the schedule's straight legs come nearer than ``clearance`` [m] to a keep-out ellipsoid
    (or cut into it), the reference is moved out, so that the tracking cost pulls toward a path
    the keep-out rows allow. Tracking the straight line instead prices those rows at hundreds
    and OSQP needs up to its whole budget (docs/bench.md, "The binding keep-out case").

    1. On a grid of absolute times (``BEND_GRID_S`` apart, reaching 3 ``BEND_SIGMA_S`` beyond
       the knots) each reference position gets the move that takes it ``clearance`` out
       (:func:`~qpmpc.geometry.push_out_of_keepouts`), turned across its leg: the component
       along the leg is dropped and the rest lengthened so the move still clears the ellipsoid
       to first order (at most ``BEND_LATERAL_MAX`` times). A move along the leg changes the
       reference's timing, not its path: it made the reference speed 0.43 m/s against the 0.3
       m/s box and its acceleration 0.7 m/s^2.
    2. The moves are smoothed over time (Gaussian, ``BEND_SIGMA_S``): the plain projection
       enters a sphere's shell at a kink that asks for more lateral acceleration than the
       thrusters have.
    3. The smoothed path is projected out again (smoothing lowers the peak), so every grid
       point keeps ``clearance``, ``BEND_POINT_RAMP_M`` or more along its leg from both ends.

    Toward the ends of a leg the moves fade to zero (``BEND_POINT_RAMP_M``, steps 1 and 3, the
    final move scaled by the fade): the reference is exactly at an inspection point when it is
    there, even where the point lies in a keep-out's clearance shell.

    The velocity reference takes the moves' rate of change; positions and velocities at the
    knots are interpolated from the grid. The bend depends on absolute time only, not on where
    the horizon starts, so consecutive steps track the same bent reference; each grid point is
    computed once and kept (:class:`_Bend`). Returns ``xs`` itself, unchanged, when every leg the
    grid touches keeps ``clearance`` from every ellipsoid (:meth:`LingerSchedule.leg_clearance`,
    a bound computed once), or when nothing moves: a route that keeps clear costs two leg
    lookups a step.
    """
    tk = np.asarray(tk, dtype=float)
    if clearance <= 0.0 or not len(ellipsoids) or len(tk) < 2:
        return xs
    H = BEND_GRID_S
    r = _bend_radius()
    legs = schedule.leg_index(np.array([tk[0] - (r + 2) * H, tk[-1] + (r + 2) * H]))
    if schedule.leg_clearance(ellipsoids)[legs[0]:legs[1] + 1].min() >= clearance:
        return xs
    bend = getattr(schedule, "_bend", None)
    if bend is None or bend.ellipsoids is not ellipsoids or bend.clearance != clearance:
        bend = schedule._bend = _Bend(schedule, ellipsoids, clearance)
    # the knots' grid cells, one more each side: the velocity at the last knot is a central
    # difference of moves, one of them a step beyond it
    F = np.arange(math.floor(tk[0] / H) - 1, math.ceil(tk[-1] / H) + 2)
    d = bend.moves(F)
    if not d.any():
        return xs
    g = F * H
    vd = np.gradient(d, g, axis=0)
    out = np.array(xs, dtype=float, copy=True)
    for i in range(3):
        out[:, i] += np.interp(tk, g, d[:, i])
        out[:, 7 + i] += np.interp(tk, g, vd[:, i])
    return out


def across_direction(d: np.ndarray, u: np.ndarray) -> np.ndarray:
    """Moves ``d`` ``(n, 3)`` turned across the unit directions of travel ``u`` ``(n, 3)``.

    The component along ``u`` is dropped and the rest lengthened so the move still clears as far
    along its own direction as ``d`` did (to first order: ``|d| / cos`` of the angle between ``d``
    and the plane normal to ``u``), at most ``BEND_LATERAL_MAX`` times ``|d|``. A move with
    nothing across ``u`` (aimed along the travel) is kept as it is.
    """
    dl = d - np.sum(d * u, axis=1, keepdims=True) * u
    nd2 = np.sum(d * d, axis=1)
    nl2 = np.sum(dl * dl, axis=1)
    across = (nd2 > 0.0) & (nl2 > 1e-12 * nd2)
    f = np.sqrt(nd2 / np.where(across, nl2, 1.0))
    return np.where(across[:, None], dl * (f * np.minimum(f, BEND_LATERAL_MAX))[:, None], d)


def _bend_radius() -> int:
    """The smoothing kernel's half-width in grid steps (3 sigma)."""
    return int(round(3.0 * BEND_SIGMA_S / BEND_GRID_S))


def _bend_kernel() -> np.ndarray:
    r = _bend_radius()
    k = np.arange(-r, r + 1) * BEND_GRID_S
    w = np.exp(-0.5 * (k / BEND_SIGMA_S) ** 2)
    return w / w.sum()


class _Bend:
    """The bend's moves per grid index (time ``i * BEND_GRID_S``), computed once each and kept.

    Every quantity of a grid point depends on absolute time only (the raw move on the schedule's
    position there, the final one on the raw moves within the kernel's reach), so a step computes
    only the grid points it has not seen: about one a step at 10 Hz. Kept on the schedule it was
    made for (a re-timed schedule is a new object, with a new bend)."""

    def __init__(self, schedule: LingerSchedule, ellipsoids: EllipsoidSet, clearance: float):
        self.schedule = schedule
        self.ellipsoids = ellipsoids
        self.clearance = float(clearance)
        self.w = _bend_kernel()
        self.r = _bend_radius()
        self.pos: dict[int, np.ndarray] = {}      # the schedule's position at the grid point
        self.raw: dict[int, np.ndarray] = {}      # step 1: the move across the leg
        self.fin: dict[int, np.ndarray] = {}      # steps 2-3: smoothed, projected again
        self.fade: dict[int, float] = {}          # 0 at the leg's ends, 1 from BEND_POINT_RAMP_M in

    def _raw(self, idx: np.ndarray) -> None:
        missing = np.array([i for i in idx.tolist() if i not in self.raw], dtype=int)
        if not missing.size:
            return
        sch = self.schedule
        g = missing * BEND_GRID_S
        li = sch.leg_index(g)
        p0 = sch.states(g, li)[:, 0:3]
        d = push_out_of_keepouts(p0, self.ellipsoids, self.clearance) - p0
        u = sch.directions(g, li)
        d = across_direction(d, u)
        # faded toward the leg's ends: zero at the points (holding there included)
        L = sch._pack[li, 2]
        along = np.sum((p0 - sch._pack[li, 6:9]) * u, axis=1)
        fade = np.clip(np.minimum(along, L - along) / BEND_POINT_RAMP_M, 0.0, 1.0)
        d = d * fade[:, None]
        for j, i in enumerate(missing.tolist()):
            self.pos[i] = p0[j]
            self.raw[i] = d[j]
            self.fade[i] = fade[j]

    def moves(self, F: np.ndarray) -> np.ndarray:
        """The final moves ``(len(F), 3)`` at the grid indices ``F`` (consecutive)."""
        missing = [i for i in F.tolist() if i not in self.fin]
        if missing:
            lo, hi = min(missing) - self.r, max(missing) + self.r
            span = np.arange(lo, hi + 1)
            self._raw(span)
            R = np.array([self.raw[i] for i in span.tolist()])                 # (len(span), 3)
            m = np.array(missing) - lo                                          # centre rows in span
            win = R[m[:, None] - self.r + np.arange(2 * self.r + 1)[None, :]]   # (len(missing), 2r+1, 3)
            sm = np.einsum("k,mki->mi", self.w, win)
            p0 = np.array([self.pos[i] for i in missing])
            fade = np.array([self.fade[i] for i in missing])[:, None]
            fin = np.where(np.any(sm != 0.0, axis=1)[:, None],
                           fade * (push_out_of_keepouts(p0 + sm, self.ellipsoids, self.clearance) - p0), 0.0)
            for j, i in enumerate(missing):
                self.fin[i] = fin[j]
        return np.array([self.fin[i] for i in F.tolist()])
