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
through the same :class:`~qpmpc.mpc.SequentialMPC` machinery: the cost is the
:class:`~qpmpc.costs.Contouring` strategy, the progress bound ``s_k <= length`` the
:class:`~qpmpc.constraints.ProgressBounds` constraint, and the progress dynamics rows belong to
:class:`~qpmpc.constraints.DynamicsRows`.

The virtual progress is re-anchored each step to the measured position's projection on the
path, clipped so that it never decreases and never runs ahead of the plan.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from .constraints import ProgressBounds
from .costs import Contouring
from .errors import InvalidArgumentError
from .geometry import EllipsoidSet
from .mission import Mission
from .mpc import SequentialMPC
from .path import BlendedPath
from .settings import _SETTINGS_RANGES, MPCSettings, _check_mission, _check_settings

#: after a hold, the progress is searched from this far behind where it stood [m]
RESUME_BACK_M = 1.0
#: the path's attitude is re-planned at most this often [s] (_degradation_changed)
PATH_REBUILD_S = 1.0
#: a point counts as reached (a turned path then turns at once after it) this close [m]
POINT_REACHED_M = 0.02
#: a push within this fraction (per component) of the wanted direction counts as along it. 0:
#: exactly along it. (0.15 gives the four-off vehicle turns, but the one-off RK4-model flyby took
#: 253 s with it against 188 s without: the turned references it allows are followed less well.)
CAPABILITY_CONE = 0.0
#: body directions of the force-capability grid the turned attitude is chosen on
CAPABILITY_DIRECTIONS = 200
#: a vehicle on a leg (thrusters believed failed off) slower than this [m/s] for this long [s]
#: has stalled: where the leg cannot be pushed along from the reference attitude it gets a
#: departure turn, as a resume from rest does (judged once per leg)
STALL_SPEED_MPS = 0.05
STALL_S = 3.0
#: ... and only with at most this many thrusters believed failed off. On the 200-draw recovery
#: campaign (seed 2026) flown whole with no limit, row 96 (0, 1, 6 off) flew on after a resume
#: at twice its certificate's burn, latched, ran its tank dry in the fallback's stop after bingo
#: and drifted 45 m out of the tube; with the limit it ends held at rest inside it (the other
#: three- and four-off draws outside the tube there are so with the limit too: not the turn's).
#: The resumed burn and the bingo reserve are the causes (docs/recovery.md)
STALL_MAX_OFF = 2
#: the contract's passing radius: a point is passed once the vehicle comes within
#: min(POINT_PASS_RADIUS_M, r_in) of it (shared/CONTRACT.md, the completion rule)...
POINT_PASS_RADIUS_M = 0.25
#: ...and a corner blend cuts a point by at most this fraction of it (the rest is tracking room)
POINT_CUT_FRACTION = 0.8


@dataclass(frozen=True)
class FlybySettings(MPCSettings):
    """MPCC tuning (on top of :class:`MPCSettings`).

    Attributes:
        q_contour, q_lag: weights of the contouring and lag errors [1/m^2].
        q_prog: reward per metre of progress.
        r_vs: weight pulling the progress speed toward the speed-limit profile.
        max_cut: how far a corner blend may cut a corner [m], capped at each point at
            ``POINT_CUT_FRACTION`` of ``min(POINT_PASS_RADIUS_M, r_in)`` so that the path passes
            every point within the contract's passing radius (a small vehicle's narrow tube
            included: r_in need only exceed the vehicle's radius). It is one geometry for every
            flight, healthy or not: the path is never re-shaped mid-flight (the progress is
            measured along it). The default 0.1 is half the cap on the reference route (r_in
            1 m). The cap itself (0.2, session 22) flew the table's one-off flight faster
            (missions/gateway.yaml, MuJoCo, thruster 0 stuck off from t = 0: 170.0 s, 46.99 N s
            against 176.5 s, 49.47 N s) but the recovery campaign worse: one off 30 of 32
            completed against 32 (draws 38 and 140, thrusters 6 and 7 off at 31 and 39 s,
            latched on keep-in slack at WP3's 151-degree corner and every resume beside it
            latched at once), and draw 328 (4, 5, 6, 11 off) 0.086 m into a keep-out. With 0.1
            38 and 140 complete (189.4 and 188.0 s) and 328 ends held with no keep-out
            violation (keep-in 0.208 m, as at cebe902; docs/recovery.md, session 23).
        a_brake: deceleration the speed-limit profile plans with [m/s^2].
        a_lat: lateral acceleration allowed on the corner blends [m/s^2].
        v_cruise: largest progress speed [m/s] (the velocity box may allow more along diagonals).
        a_accel: if set, the speed-limit profile also ramps up at this rate [m/s^2] from rest.
        end_zone: stages within this of the path's end hold the velocity at rest [m].
        osqp_rho: OSQP's initial rho; flyby keeps OSQP's default 0.1 (larger values lengthen its
            worst solves: max 140 iterations at 0.1, 290-400 at 0.3-0.7 on the reference route).
        att_between: with thrusters believed failed off, the attitude weight mid-leg is this
            fraction of the full one (ramping back to full at each point): between the points
            the attitude is a preference, and the planner turns the vehicle where its remaining
            thrusters need it. In (0, 1].
        turned_references: with thrusters believed failed off, also turn the attitude reference
            between the points (qpmpc/turning.py) to where the remaining thrusters push along
            the leg with zero torque, and pass points whose corner needs a large turn slowly.
            Off by default: on the RK4 model of missions/gateway.yaml (monitor off, every single
            stuck-off thruster, 8 pairs and 0, 2, 7, 9) the planner turning by itself at
            ``att_between`` 0.1 completed 14 of 21 flights against 10 of 21 with the turned
            references at 0.25, and with thruster 0 off in 176.4 s and 49.5 N s against 192.4 s
            and 65.8 N s (docs/architecture.md, "Between inspection points").
        departure_turns: on :meth:`FlybyMPC.resume` with thrusters believed failed off, when the
            remaining thrusters cannot push along the path where the vehicle resumes at the
            reference attitude there, turn the reference by the smallest body rotation after
            which they can (:func:`qpmpc.turning.departure_turn`), in full over the first half
            of the rest of the leg and ramped out by three quarters of it. At rest the planner
            cannot find that turn by itself (no thrust, so no coupling from attitude to
            translation in its linearization): without it such a resume never leaves. The same
            on a stall on a leg (slower than ``STALL_SPEED_MPS`` for ``STALL_S``, once per leg).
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
    att_between: float = 0.1
    turned_references: bool = False
    departure_turns: bool = True

    def __post_init__(self):
        _check_settings(self, _FLYBY_RANGES)
        if self.a_accel is not None:
            _check_settings_value(self, "a_accel")
        from ._checks import argument_number

        argument_number(f"{type(self).__name__}.att_between", self.att_between, low=0.0, low_open=True, high=1.0)
        for name in ("turned_references", "departure_turns"):
            if not isinstance(getattr(self, name), (bool, np.bool_)):
                raise InvalidArgumentError(f"{type(self).__name__}.{name}",
                                           f"expected True or False, got {getattr(self, name)!r}")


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
        self.bpath = self._blended_path(mission, settings, mission.limits.v_max, mission.limits.w_max,
                                        EllipsoidSet.from_ellipsoids(mission.station.keep_outs))
        self.path_length = self.bpath.length
        self._s_anchor = 0.0
        self._s_resume: float | None = None
        self._nominal_capability = None
        #: the departure turn of the last resume or stall (TurnedPath.departure), kept across path
        #: rebuilds
        self._departure = None
        #: the leg (index of its first point) a stall's departure turn was last judged for, and
        #: (leg, since when [s]) the vehicle has been slower than STALL_SPEED_MPS on it, or None
        self._departure_leg = -1
        self._stall_since: tuple[int, float] | None = None
        #: set_stop_speeds: the progress speed's cap [m/s], and the end approach as a velocity box
        #: the progress speed is capped by ``(distances short of the end [m], per-component
        #: limits [m/s])``; None where unset
        self._stop_cruise: float | None = None
        self._end_box: tuple | None = None
        self._path_dirty = False
        self._path_built_at: float | None = None
        super().__init__(mission, control_rate_hz, settings, **kw)

    @staticmethod
    def _path_kw(mission, settings, v_max, w_max, keepouts=None) -> dict:
        # the path is bent round the keep-outs as linger's reference is (reference_clearance)
        bend = settings.bend_distance > 0.0 and keepouts is not None and len(keepouts) > 0
        r_in = np.array([p.r_in for p in mission.points])
        cuts = np.minimum(settings.max_cut, POINT_CUT_FRACTION * np.minimum(POINT_PASS_RADIUS_M, r_in))
        return dict(points=mission.positions, quats=np.array([p.q for p in mission.points]),
                    radii=r_in, max_cut=cuts,
                    v_max=v_max, w_max=w_max, a_brake=settings.a_brake,
                    a_lat=settings.a_lat, v_cruise=settings.v_cruise, a_accel=settings.a_accel,
                    keepouts=keepouts if bend else None,
                    clearance=settings.bend_distance if bend else 0.0)

    @classmethod
    def _blended_path(cls, mission, settings, v_max, w_max, keepouts=None) -> BlendedPath:
        return BlendedPath(**cls._path_kw(mission, settings, v_max, w_max, keepouts))

    def _rebuild_path(self) -> None:
        """The path the plans follow: the plain blended path, or with failed (off) thrusters the
        same geometry with the attitude weight lowered between the points to
        ``settings.att_between`` (a preference there; full at the points, which keep their
        attitude), and with ``settings.turned_references`` also the attitude reference turned
        between them where the remaining thrusters need it to push the way the leg asks
        (qpmpc/turning.py). (A stuck-on or scaled thruster is planned through the model; the
        body-fixed stuck wrench is best kept where the plan cancels it, so the attitude is not
        freed for it.)"""
        kw = self._path_kw(self.mission, self.settings, self.v_max, self.w_max, self.ellipsoids)
        if self._stop_cruise is not None:
            kw["v_cruise"] = min(kw["v_cruise"], self._stop_cruise)
        if self._end_box is not None:
            kw["end_box"] = self._end_box
        if np.any(~self.health):
            from .turning import TurnedPath

            base = BlendedPath(**kw)
            if self.settings.turned_references:
                from .turning import choose_turns, slow_points

                cap, nom = self._capabilities()
                slow = slow_points(base, cap, nom)
                self.bpath = TurnedPath(choose_turns(base, cap, nom, exact=cap.exact, slow=slow), slow, **kw)
            else:  # no turns: the weight ramp alone (the planner turns by itself)
                self.bpath = TurnedPath(np.zeros((len(base.points) - 1, 9, 3)), None, **kw)
            self.bpath.departure = self._departure
            self.cost.att_between = self.settings.att_between
        else:
            self.bpath = BlendedPath(**kw)
            self.cost.att_between = 1.0
        self.cost.bpath = self.bpath

    def _capabilities(self):
        """The zero-torque force capability of the thrusters the plans use, and the nominal
        vehicle's (cached), on the ``CAPABILITY_DIRECTIONS`` grid (qpmpc/turning.py)."""
        from .turning import Capability

        if self._nominal_capability is None:
            self._nominal_capability = Capability(self.dyn.model.allocation, np.zeros(self.nu), self.f_max,
                                                  CAPABILITY_DIRECTIONS)
        cap = Capability(self.plan_dyn.model.allocation, self._u_lo, self._u_hi, CAPABILITY_DIRECTIONS, CAPABILITY_CONE)
        return cap, self._nominal_capability

    def _departure_turn(self, s0: float, direction: np.ndarray | None = None):
        """``TurnedPath.departure`` for a resume, or a stall on a leg, at progress ``s0``
        (``FlybySettings.departure_turns``): the push wanted along ``direction`` (default the
        path's tangent at ``s0``; on a stall, the leg's, not the corner blend's), at
        the reference attitude there without an earlier departure turn. None when none is needed
        (or none exists: then the planner is left to itself)."""
        from .rotation import quat_to_rot
        from .turning import TurnedPath, departure_turn

        bp = self.bpath
        if not isinstance(bp, TurnedPath):  # every thruster believed healthy: nothing to turn for
            return None
        sp = bp.s_points
        ahead = sp[sp > s0 + 1e-9]
        s_next = float(ahead[0]) if ahead.size else self.path_length
        rest = s_next - s0
        if rest < 1e-3:
            return None
        d = bp.tangent(np.array([s0]))[0] if direction is None else np.asarray(direction, dtype=float)
        prev, bp.departure = bp.departure, None  # judged from the reference without an earlier turn
        try:
            R = quat_to_rot(bp.attitude(np.array([s0]))[0])
        finally:
            bp.departure = prev
        cap, nom = self._capabilities()
        delta = departure_turn(R.T @ d, cap, nom, exact=cap.exact)
        if delta is None or not np.any(delta):
            return None
        return (float(s0), float(s0 + 0.5 * rest), float(s0 + 0.75 * rest), np.asarray(delta, dtype=float))

    # ---- the QP's parts ---------------------------------------------------------------------
    def _constraints(self):
        return super()._constraints() + [ProgressBounds(self.path_length)]

    def _cost(self):
        return Contouring(self.settings, self.bpath, self.knot_dt)

    # ---- hooks -------------------------------------------------------------------------------
    def _initial_guess(self, x, t):
        xs = np.tile(x, (self.N + 1, 1))
        if self._s_resume is not None:  # resume(): the progress it found
            self._s_anchor, self._s_resume = self._s_resume, None
        else:  # the first step (anchor 0), or a restart after a jump: near the last progress
            self._s_anchor = self._project(x[0:3], self._s_anchor)
        return xs, np.zeros((self.N, self.nuu)), np.full(self.N + 1, self._s_anchor)

    def _resume_mode(self, x, t):
        """Progress after a hold: the nearest point of the path to the vehicle, searched from
        ``RESUME_BACK_M`` behind the last progress up to the next inspection point not yet passed
        (the vehicle may have drifted or braked past where the progress stood; it never skips a
        point it has not passed and never goes back to the start). With thrusters believed failed
        off, the reference may turn first (``FlybySettings.departure_turns``)."""
        s_prev = self._s_anchor
        sp = self.bpath.s_points
        ahead = sp[sp > s_prev + 1e-9]
        s_hi = float(ahead[0]) if ahead.size else self.path_length
        s_lo = max(s_prev - RESUME_BACK_M, 0.0)
        s = np.linspace(s_lo, s_hi, max(int(np.ceil((s_hi - s_lo) / 0.005)) + 1, 2))
        d = np.linalg.norm(self.bpath.position(s) - x[0:3], axis=1)
        self._s_resume = float(s[int(np.argmin(d))])
        self._s_anchor = self._s_resume
        # leaving from rest: a turn first where the path cannot be pushed along (departure_turns)
        self._departure = self._departure_turn(self._s_resume) if self.settings.departure_turns else None
        if hasattr(self.bpath, "departure"):  # a TurnedPath (thrusters believed failed off)
            self.bpath.departure = self._departure

    def set_stop_speeds(self, cruise=None, distances=None, speeds=None) -> None:
        """Speeds a degraded vehicle's stop was certified for, as norms of the velocity (the
        velocity box of :meth:`set_limits` bounds each component, so along a diagonal it lets the
        speed reach sqrt(3) times its limit, and a stop judged at the limit comes out too short).
        ``cruise`` [m/s] caps the progress speed everywhere. ``distances``, ``speeds``: at
        ``distances[i]`` [m] short of the path's end the speed at most ``speeds[i]`` [m/s]
        (interpolated; no cap from them beyond the last distance): the progress speed there is
        capped to what a velocity box of ``speeds / sqrt(3)`` per component allows along the path
        (every velocity in that box, whatever its direction, is within the speed), which leaves
        the plan's lateral and attitude corrections room below the speed. The velocity box itself
        is not tightened: on recovery draws 4 and 78 of seed 2026 (2 thrusters off) a box at the
        profile made OSQP stop at its iteration budget on consecutive steps near the end (held on
        ``qp_failures``), where the progress cap alone brought both in. A recovery supervisor
        passes the speeds whose stop by its own stop models fits (safety/recovery.py): the
        profile's braking at ``a_brake`` alone brings a vehicle whose stop needs a turn first in
        too fast for that stop. All None removes the caps. Raises
        :class:`~qpmpc.errors.InvalidArgumentError` unless ``cruise`` is None or a number > 0,
        and the profile is None or two finite sequences of one length >= 2, the distances
        increasing from >= 0 and the speeds >= 0."""
        from ._checks import argument_number

        c = None if cruise is None else argument_number("cruise", cruise, low=0.0, low_open=True)
        box = None
        if distances is not None or speeds is not None:
            try:
                d = np.asarray(distances, dtype=float).reshape(-1)
                v = np.asarray(speeds, dtype=float).reshape(-1)
            except (TypeError, ValueError):
                raise InvalidArgumentError("distances, speeds", "expected two sequences of numbers") from None
            if d.shape != v.shape or d.size < 2:
                raise InvalidArgumentError("distances, speeds",
                                           f"expected two sequences of one length >= 2, got {d.size} and {v.size}")
            if not (np.all(np.isfinite(d)) and np.all(np.isfinite(v))) or d[0] < 0 or np.any(np.diff(d) <= 0) \
                    or np.any(v < 0):
                raise InvalidArgumentError("distances, speeds",
                                           "distances must be finite and increasing from >= 0, speeds finite and >= 0")
            box = (d.copy(), v / np.sqrt(3.0))
        same_box = (box is None and self._end_box is None) or (
            box is not None and self._end_box is not None and all(np.array_equal(a, b) for a, b in zip(box, self._end_box)))
        if c == self._stop_cruise and same_box:
            return
        self._stop_cruise, self._end_box = c, box
        self._limits_changed()

    @property
    def stop_speeds(self):
        """What :meth:`set_stop_speeds` set: ``(cruise, distances, speeds)`` (None where unset)."""
        if self._end_box is None:
            return self._stop_cruise, None, None
        return self._stop_cruise, self._end_box[0].copy(), self._end_box[1] * np.sqrt(3.0)

    def _limits_changed(self):
        """The progress-speed profile with the new limits (same geometry: the blends do not depend on them)."""
        self._rebuild_path()

    def _degradation_changed(self):
        """Re-plan the path's attitude (at most once per ``PATH_REBUILD_S``: it solves a few hundred
        small LPs, and an estimate that changes on consecutive steps must not make consecutive
        slow steps; a change in between is taken at the next allowed step)."""
        self._path_dirty = True
        t = self.traj.t_plan
        if self.traj.xbar is None or t is None or self._path_built_at is None or t - self._path_built_at >= PATH_REBUILD_S:
            self._rebuild_now(t)

    def _rebuild_now(self, t) -> None:
        self._rebuild_path()
        self._path_dirty = False
        self._path_built_at = t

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
        t = self.traj.t_plan
        if self._path_dirty and t is not None and (self._path_built_at is None or t - self._path_built_at >= PATH_REBUILD_S):
            self._rebuild_now(t)
        if hasattr(self.bpath, "reached"):
            self.bpath.reached = int(np.searchsorted(self.bpath.s_points, s0 + POINT_REACHED_M, side="right")) - 1
            if self.settings.departure_turns:
                self._stall_departure(x, s0)
        return s0

    def _stall_departure(self, x: np.ndarray, s0: float) -> None:
        """A departure turn for a stall on a leg: slower than ``STALL_SPEED_MPS`` for ``STALL_S``
        after its first point (thrusters believed failed off). Out of a point whose attitude was
        held, where the leg cannot be pushed along from it, the planner coasts on what speed it
        has and never turns by itself (no thrust, no coupling from attitude to translation in
        its linearization): row 140 of the recovery campaign (7 off) coasted 200 s at 0.035 m/s
        out of WP3. The push is wanted along the leg (the corner blend's tangent at the point is
        not where it goes), from the leg's first point at the earliest. Judged once per leg:
        judging again after each further stall completed 5 of the 12 crawling recovery draws
        against 7 (docs/recovery.md). Passing a point at speed needs none (turns at every point
        cost the one-off table flight 3 s). Not with more than ``STALL_MAX_OFF`` thrusters
        believed off."""
        bp = self.bpath
        r = int(bp.reached)
        t = self.traj.t_plan
        if (t is None or not 0 <= r <= len(bp.s_points) - 2 or r <= self._departure_leg
                or int(np.count_nonzero(~self.health)) > STALL_MAX_OFF
                or float(np.linalg.norm(x[7:10])) >= STALL_SPEED_MPS
                or s0 >= float(bp.s_points[r + 1]) - POINT_REACHED_M):
            self._stall_since = None
            return
        if self._stall_since is None or self._stall_since[0] != r:
            self._stall_since = (r, float(t))
            return
        if float(t) - self._stall_since[1] < STALL_S:
            return
        self._departure_leg = r
        self._stall_since = None
        P = bp.points
        leg = (P[r + 1] - P[r]) / np.linalg.norm(P[r + 1] - P[r])
        # from the point at the earliest (the progress may still stand a hair short of it)
        got = self._departure_turn(max(s0, float(bp.s_points[r])), leg)
        if got is not None:
            self._departure = got
            bp.departure = got

    def _speed_bounds(self, ctx):
        """Bounds of the progress speed per stage: ``[0, speed_limit(sbar_k)]`` (``[0, 0]``
        holding on the propellant reserve: the progress stands where it is)."""
        if self.holding_on_reserve:
            return 0.0, np.zeros(len(ctx.sbar) - 1)
        return 0.0, np.minimum(self.bpath.speed_limit(ctx.sbar[:-1]), self._speed_caps(ctx.tk))

    def _box_limits(self, tk):
        s = self._sbar[1:]
        end = (s >= self.path_length - self.settings.end_zone) | self.holding_on_reserve
        return np.where(end, self.settings.hold_speed, self._v_box(tk)), np.full(len(tk), self.w_max)
