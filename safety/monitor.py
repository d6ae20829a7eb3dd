r"""The runtime safety monitor: independent checks of every control step, a latch, and the fallback.

Independent of the MPC: the monitor reads only value objects (Station, Vehicle, Plan, StepInfo),
judges clearance against the *true* shapes through FCL (never the planner's ellipsoids or
half-spaces), computes the keep-in tube distance itself from the inspection points, and predicts
one step with ``qpmpc.dynamics.Dynamics`` only to form the model residual. No OSQP.

Each :meth:`Monitor.check` runs, in order of severity (the first failing one is the reason):

=====================  ===================================================================
``non_finite_state``   the measured state has NaN/inf entries (or a wrong shape)
``invalid_attitude``   ``| |q| - 1 | > QUAT_NORM_TOL``
``non_finite_input``   the previous command has NaN/inf entries (or a wrong shape)
``input_out_of_bounds`` the previous command is outside ``[0, f_max]`` by more than ``INPUT_BOUND_TOL_N``
``non_finite_plan``    the plan's states or inputs have NaN/inf entries
``clearance``          measured sphere clearance < ``MONITOR_CLEARANCE_M``
``reachability``       the braking path (stop from here with the healthy thrusters) comes
                       closer than ``MONITOR_CLEARANCE_M``
``cannot_stop``        braking from here with the thrusters believed healthy (neither suspected
                       by the monitor nor believed failed by the controller) would come closer
                       than ``STOP_INSIDE_M`` to the keep-in tube's edge, or stop past the last
                       inspection point by more than ``TUBE_TOLERANCE_M``; with no straight
                       brake and no clean turn, the stop a turn with coupled thrusters gives is
                       judged, and when there is none either (no stop known at all) it
                       triggers at once (``no_stop``)
``plan_clearance``     the plan's predicted sweep comes closer than ``PLAN_CLEARANCE_M``
``slack_keep_out``,    a flown plan (solved, or stopped by its budget and passed by the
``slack_keep_in``      controller's re-check) used more than ``SLACK_TOL`` of slack on a safety group
``keep_in``            the vehicle centre is more than ``TUBE_TOLERANCE_M`` outside the tube
``plan_keep_in``       a predicted centre is more than ``TUBE_TOLERANCE_M`` outside the tube
``residual``           the model residual exceeded its threshold ``RESIDUAL_CONSECUTIVE``
                       steps in a row
``qp_invalid``         the QP's answer was unusable: non-finite, violating its hard rows,
                       infeasible, or the backend failed (at once, no streak needed). An
                       iterate stopped by its budget that fails the controller's re-check is
                       a slow solve (``SolveResult.claimed``): counted for ``qp_failures``
``qp_failures``        ``MAX_CONSECUTIVE_QP_FAILURES`` consecutive unsolved QPs
``deadline``           ``MAX_CONSECUTIVE_DEADLINE_MISSES`` consecutive steps over
                       ``DEADLINE_FACTOR`` periods
``bingo``              the propellant left (the count's, or the tank gauge's lower bound when
                       less) is down to a stop from the current speed, a hold and a margin
``propellant_unaccounted`` the tank gauge says more propellant is gone than the vehicle
                       counted, beyond its noise (:mod:`safety.tank`: an opposite pair stuck
                       on, a leak); the flow is then budgeted in the bingo reserve and, at a
                       resume, counted
``monitor_error: ..``  a check raised: counted as a trigger, never propagated
=====================  ===================================================================

The first trigger latches the monitor (an :class:`Event` with time, reason and figures); from
then on :meth:`Monitor.command` gives the stop-and-hold command, until :meth:`Monitor.reset`.
"""

from __future__ import annotations

import math
import time
from dataclasses import dataclass, field

import numpy as np

from qpmpc.dynamics import Dynamics, RigidBodyModel, state_error
from qpmpc.health import nav_noise_sigmas
from qpmpc.plan import Plan, StepInfo
from qpmpc.rotation import quat_to_rot
from qpmpc.station import Station
from qpmpc.vehicle import G0, Vehicle

from . import margins as mg
from .fallback import StopAndHold
from .reach import Braking, _lp_max, _norm, braking, capability, health_masks, thrust_cost
from .tank import PropellantBalance, gauge_sigmas
from .world import FclWorld


@dataclass(frozen=True)
class Verdict:
    """Outcome of one check: ``ok``, the reason when not (a short key, see module table), and
    the figures measured (floats, strings; for logs)."""

    ok: bool
    reason: str | None
    figures: dict = field(default_factory=dict)


@dataclass(frozen=True)
class Event:
    """A trigger, or a recovery transition: time [s], reason and the figures at that step.
    ``state``: for a recovery transition, the supervisor's state it enters
    (:mod:`safety.recovery`); ``None`` for the monitor's own triggers."""

    t: float
    reason: str
    figures: dict
    state: str | None = None


# ---- keep-in tube ---------------------------------------------------------------------------------

class KeepIn:
    """The keep-in tube around the polyline through the inspection points, radius linearly
    interpolated along each segment.

    Args:
        points: a sequence of ``(position, r_in)`` pairs, or of objects with attributes ``r``
            and ``r_in`` (e.g. ``qpmpc.InspectionPoint``), at least one.

    Raises:
        ValueError: malformed, non-finite or non-positive entries.
    """

    def __init__(self, points):
        pos, rad = [], []
        for i, p in enumerate(points):
            if hasattr(p, "r") and hasattr(p, "r_in"):
                r, ri = p.r, p.r_in
            else:
                try:
                    r, ri = p
                except (TypeError, ValueError):
                    raise ValueError(f"keep_in[{i}]: expected (position, r_in) or an object with .r and .r_in, got {p!r}") from None
            r = np.asarray(r, dtype=float)
            ri = float(ri)
            if r.shape != (3,) or not np.all(np.isfinite(r)):
                raise ValueError(f"keep_in[{i}].r: expected a finite 3-vector [m], got {np.asarray(r).tolist()}")
            if not (math.isfinite(ri) and ri > 0):
                raise ValueError(f"keep_in[{i}].r_in: must be a finite number > 0 [m], got {ri}")
            pos.append(r)
            rad.append(ri)
        if not pos:
            raise ValueError("keep_in: at least one point is needed")
        self.positions = np.array(pos)
        self.radii = np.array(rad)
        # the tube is fixed: read-only arrays, and the per-segment quantities of every query once
        self.positions.setflags(write=False)
        self.radii.setflags(write=False)
        self._a = self.positions[:-1]
        self._ab = self.positions[1:] - self._a
        self._L2 = np.maximum(np.einsum("ij,ij->i", self._ab, self._ab), 1e-300)
        self._r0 = self.radii[:-1][None]
        self._r1 = self.radii[1:][None]

    def leg(self, p) -> int:
        """Index of the segment nearest to the point ``p`` (the leg the vehicle is on; -1 for a
        single-point tube). Ties go to the later segment (at a corner: the next leg)."""
        if len(self.positions) < 2:
            return -1
        p = np.asarray(p, dtype=float).reshape(3)
        a, ab, L2 = self._a, self._ab, self._L2
        tau = np.minimum(np.maximum(np.einsum("ij,ij->i", p[None] - a, ab) / L2, 0.0), 1.0)  # clip to [0, 1]
        d = np.linalg.norm(p[None] - (a + tau[:, None] * ab), axis=1)
        return int(len(d) - 1 - np.argmin(d[::-1]))

    def violation(self, p) -> np.ndarray:
        """Distance [m] of each point ``p`` (``(..., 3)``) outside the tube (< 0 inside): the
        smallest over segments of the distance to the segment minus the radius interpolated at
        the projection."""
        p = np.asarray(p, dtype=float)
        flat = p.reshape(-1, 3)
        a = self._a
        if len(a) == 0:  # a single point: a sphere
            out = np.linalg.norm(flat - self.positions[0], axis=1) - self.radii[0]
            return out.reshape(p.shape[:-1])
        ab, L2 = self._ab, self._L2
        tau = np.minimum(np.maximum(np.einsum("pij,ij->pi", flat[:, None, :] - a[None], ab) / L2, 0.0), 1.0)
        proj = a[None] + tau[..., None] * ab[None]
        d = np.linalg.norm(flat[:, None, :] - proj, axis=2)
        r = (1 - tau) * self._r0 + tau * self._r1
        return np.min(d - r, axis=1).reshape(p.shape[:-1])


# ---- model residual and fault isolation ------------------------------------------------------------

@dataclass(frozen=True)
class Residual:
    """One residual evaluation.

    Attributes:
        error: ``(12,)`` error state ``x_meas (-) f(x_prev, u_prev)``.
        ratio: largest component ratio to its threshold (> 1: exceeded).
        exceeded: ``ratio > 1``.
        run: consecutive exceeding steps so far.
        suspects: ``{thruster: "off" | "on"}`` best explanation of the current run (may be empty).
        refuted: members of the held hypothesis (``prior``) the data contradicts: the nominal
            model explained each of the last ``RESIDUAL_CONSECUTIVE`` steps, and the held
            hypothesis, which predicted these members' own deviation beyond the threshold on each
            of them, did not (see :meth:`FaultIsolator.update`).
    """

    error: np.ndarray
    ratio: float
    exceeded: bool
    run: int
    suspects: dict
    refuted: tuple = ()


class FaultIsolator:
    r"""Residual test and identification of failed thrusters from it.

    Over one step the velocity residual of a thruster deviation ``du`` is, to first order,
    :math:`\Delta v = \Delta t\, R M_F du / m`, :math:`\Delta\omega = \Delta t\, J^{-1} M_\tau du`.
    A stuck-off thruster has ``du_i = -u_i`` (its command), a stuck-on one ``du_i = f_max - u_i``
    (visible even when commanded 0; a thruster commanded ~0 cannot show as off). For the current
    run of exceeding steps (at most ``RESIDUAL_WINDOW``), the residuals and these per-thruster
    signatures are stacked (normalized by the thresholds) and the most parsimonious explanation
    is taken: the fewest hypotheses (exhaustive singles and pairs, a beam beyond, up to
    ``RESIDUAL_MAX_FAULTS``) that bring the misfit to the noise floor (plus the model's relative
    error on their own effect); ties go to a set under which an equilibrium exists. The
    hypothesis held so far (``prior``) is kept while it explains as well, less refuted members;
    held members without evidence either way are carried over unless they make an equilibrium
    impossible; and a set without an equilibrium is never returned when a simpler one that
    explains about as much has one. Because a hypothesis fixes the *amount* of the deviation
    from the command, an off thruster and an opposite thruster stuck on are told apart as soon as
    the commands vary. The run's first step is the fault's onset, inside which it began: there a
    set explains a fraction in [0, 1] of its signature (fitted per set). Two thrusters stuck on
    whose wrenches cancel are named off (the same residual at every command).
    """

    def __init__(self, vehicle: Vehicle, dt: float, nav_noise=None):
        self.vehicle = vehicle
        self.dt = float(dt)
        self.dyn = Dynamics(RigidBodyModel.from_vehicle(vehicle), dt)
        self.MF_m = vehicle.allocation[:3] / vehicle.mass
        self.Ja = np.linalg.inv(vehicle.inertia) @ vehicle.allocation[3:]
        self.f_max = vehicle.f_max
        self._eq_cache: dict[tuple, bool] = {}
        #: ``(4,)`` stated navigation noise sigmas (position m, velocity m/s, attitude rad, rate rad/s)
        self.nav_noise = nav_noise_sigmas(nav_noise)
        self.reset()

    def thresholds(self, dt: float, a_cmd: float, al_cmd: float) -> tuple[float, float, float, float]:
        """The residual thresholds ``(position m, attitude rad, velocity m/s, rate rad/s)`` of one
        step of ``dt`` with commanded accelerations ``a_cmd`` [m/s^2], ``al_cmd`` [rad/s^2].

        Without navigation noise: the floors of :mod:`safety.margins`. With stated sigmas
        ``(s_r, s_v, s_q, s_w)`` (white, per axis, afresh each step), the residual of one step
        ``x_k (-) f(x_{k-1}, u)`` carries the noise of two measurements: per axis
        ``sqrt(2) s_v`` in velocity (plus ``sqrt 2 s_q a_cmd dt`` from the attitude that turns the
        thrust), ``sqrt(2 s_r^2 + (dt s_v)^2)`` in position, ``sqrt(2 s_q^2 + (dt s_w)^2)`` in
        attitude and ``sqrt(2) s_w`` in rate; ``RESIDUAL_NOISE_SIGMAS`` of each is added to its
        floor (the norm of a 3-vector of such noise exceeds 5 sigma with probability ~1e-5 per
        step, and three steps in a row are needed).
        """
        k = mg.RESIDUAL_NOISE_SIGMAS
        s_r, s_v, s_q, s_w = self.nav_noise
        r2 = math.sqrt(2.0)
        thr_r = mg.RESIDUAL_POS_M + k * math.sqrt(2 * s_r * s_r + (dt * s_v) ** 2)
        thr_q = mg.RESIDUAL_ATT_RAD + k * math.sqrt(2 * s_q * s_q + (dt * s_w) ** 2)
        thr_v = dt * (mg.RESIDUAL_ACCEL_MPS2 + mg.RESIDUAL_MODEL_REL_ERR * a_cmd) + k * (r2 * s_v + r2 * s_q * a_cmd * dt)
        thr_w = dt * (mg.RESIDUAL_ANG_ACCEL_RADPS2 + mg.RESIDUAL_MODEL_REL_ERR * al_cmd) + k * r2 * s_w
        return thr_r, thr_q, thr_v, thr_w

    def reset(self) -> None:
        self._run: list[tuple[np.ndarray, np.ndarray, np.ndarray]] = []
        self._run_onset = False  # the run's first step is its onset (not popped off the window)
        self._contra: list[set] = []  # consecutive steps the held hypothesis mispredicted (members named)

    def update(self, x_prev: np.ndarray, u_prev: np.ndarray, x: np.ndarray, dt: float, prior=None) -> Residual:
        """One residual step; ``prior``: the hypothesis held so far (``{thruster: "off" | "on"}``),
        kept while it explains the run as well as the best fresh one (see :meth:`_isolate`).

        A held hypothesis is also tested on the steps the nominal model explains: its members'
        deviations (stuck on: ``f_max - u``; off: ``-u``) are predicted, and a member whose own
        predicted deviation exceeds half the threshold on each of ``RESIDUAL_CONSECUTIVE``
        consecutive steps on which the hypothesis as a whole mispredicts by more than the
        threshold is ``refuted``. Without it a wrong stuck-on suspicion outlived every step
        that showed it wrong: census row 598 (6 and 7 off at f_max, the same residual as 4 and 5
        stuck on) was held with "4, 5 on", the fallback stopped cancelling them, nothing
        accelerated, the nominal model explained every step, so no run ever started, and the
        vehicle drifted 5 m out of the tube, unable to brake along -y without 6 and 7.)"""
        x_pred = self.dyn.step(np.asarray(x_prev, float), np.asarray(u_prev, float), dt)
        e = state_error(np.asarray(x, float), x_pred)
        a_cmd = _norm(self.MF_m @ u_prev)
        al_cmd = _norm(self.Ja @ u_prev)
        thr_r, thr_q, thr_v, thr_w = self.thresholds(dt, a_cmd, al_cmd)
        ratio = max(_norm(e[0:3]) / thr_r, _norm(e[3:6]) / thr_q, _norm(e[6:9]) / thr_v, _norm(e[9:12]) / thr_w)
        exceeded = ratio > 1.0
        suspects: dict = {}
        if exceeded:
            G, y = self._normalized(x_prev, e, dt, thr_v, thr_w)
            if not self._run:
                self._run_onset = True
            self._run.append((y, G * (-u_prev), G * (self.f_max - u_prev)))
            if len(self._run) > mg.RESIDUAL_WINDOW:
                self._run.pop(0)
                self._run_onset = False
            suspects = self._isolate(prior)
            self._contra.clear()
        else:
            self._run.clear()
        refuted: tuple = ()
        if not exceeded and prior:
            refuted = self._refute(x_prev, u_prev, e, dt, thr_v, thr_w, prior)
        elif not exceeded:
            self._contra.clear()
        return Residual(e, ratio, exceeded, len(self._run), suspects, refuted)

    def _normalized(self, x_prev, e, dt, thr_v, thr_w) -> tuple[np.ndarray, np.ndarray]:
        """``(G, y)``: the per-thruster velocity and rate signatures ``(6, n)`` of one newton over
        the step and the step's residual ``(6,)``, both in threshold units."""
        R = quat_to_rot(x_prev[3:7] / np.linalg.norm(x_prev[3:7]))
        G = np.vstack([dt * (R @ self.MF_m) / thr_v, dt * self.Ja / thr_w])
        return G, np.concatenate([e[6:9] / thr_v, e[9:12] / thr_w])

    def _refute(self, x_prev, u_prev, e, dt, thr_v, thr_w, prior) -> tuple:
        """The held hypothesis on a step the nominal model explains (see :meth:`update`)."""
        G, y = self._normalized(x_prev, e, dt, thr_v, thr_w)
        n = self.vehicle.n_thrusters
        total = np.zeros(6)
        big = set()
        for i, kind in prior.items():
            i = int(i)
            if not 0 <= i < n:
                continue
            du = (self.f_max[i] - u_prev[i]) if kind == "on" else -u_prev[i]
            sig = G[:, i] * du
            total += sig
            if max(_norm(sig[0:3]), _norm(sig[3:6])) > 0.5:
                big.add(i)
        miss = y - total
        if max(_norm(miss[0:3]), _norm(miss[3:6])) > 1.0 and big:
            self._contra.append(big)
        else:
            self._contra.clear()
            return ()
        del self._contra[:-mg.RESIDUAL_CONSECUTIVE]
        if len(self._contra) < mg.RESIDUAL_CONSECUTIVE:
            return ()
        return tuple(sorted(set.intersection(*self._contra)))

    def _isolate(self, prior=None) -> dict:
        n = self.vehicle.n_thrusters
        N = 2 * n
        # The run's first step is its onset (unless the window has moved past it). A fault begins
        # inside a step, so over the onset step a stuck thruster acted for an unknown fraction
        # phi of it: there a hypothesis set explains phi times its signature, phi in [0, 1]
        # fitted per set. Fitted at the full amount, a stuck-on thruster's partial first step
        # made "its opposite off" fit better than "it on" (census flights: the fallback was told
        # to do without the very thruster that cancels the stuck one); left out, the full steps
        # after it, where the controller already leans on the canceller, cannot tell the two
        # apart. The onset step, before any reaction, can: its direction, not its amount.
        full = self._run[1:] if self._run_onset else self._run
        if full:
            Y = np.concatenate([r[0] for r in full])
            # hypothesis h < n: thruster h stuck off; h >= n: thruster h - n stuck on
            E = np.hstack([np.vstack([r[1] for r in full]), np.vstack([r[2] for r in full])])
            G = E.T @ E
            c = E.T @ Y
            y2 = float(Y @ Y)
        else:
            G, c, y2 = np.zeros((N, N)), np.zeros(N), 0.0
        if self._run_onset:
            y0, off0, on0 = self._run[0]
            E0 = np.hstack([off0, on0])
            G0, c0, y02 = E0.T @ E0, E0.T @ y0, float(y0 @ y0)
        else:
            G0, c0, y02 = np.zeros((N, N)), np.zeros(N), 0.0
        d = np.diag(G).copy()
        d0 = np.diag(G0).copy()
        k = len(self._run)
        valid = d + d0 > 1e-12  # a thruster never commanded gives no evidence of being off
        rel2 = mg.RESIDUAL_MODEL_REL_ERR ** 2

        def onset(a, b):
            """Misfit and phi of the onset step for signature . residual ``a``, signature^2 ``b``."""
            phi = np.clip(np.divide(a, b, out=np.zeros_like(a), where=b > 1e-12), 0.0, 1.0)
            return y02 - 2.0 * phi * a + phi * phi * b, phi

        def misfit(S) -> float:
            if not S:
                return y2 + y02
            i = list(S)
            m0, _ = onset(np.array([c0[i].sum()]), np.array([G0[np.ix_(i, i)].sum()]))
            return float(y2 - 2 * c[i].sum() + G[np.ix_(i, i)].sum() + m0[0])

        def explained(S, r=None) -> bool:
            # down to the noise floor, plus the model's relative error on the faults' own effect
            i = list(S)
            if i:
                b0 = float(G0[np.ix_(i, i)].sum())
                _, phi = onset(np.array([c0[i].sum()]), np.array([b0]))
                e = float(G[np.ix_(i, i)].sum()) + float(phi[0]) ** 2 * b0
            else:
                e = 0.0
            return (misfit(S) if r is None else r) <= 0.25 * k + rel2 * e

        # ---- parsimonious search: the fewest hypotheses that explain the residual (a beam per
        # number of faults; the first level and the pairs are exhaustive)
        levels: list[list[tuple[float, tuple]]] = [[(y2 + y02, ())]]
        beam = [()]
        for _ in range(mg.RESIDUAL_MAX_FAULTS):
            cand: dict[tuple, float] = {}
            for S in beam:
                used = {h % n for h in S}
                i = list(S)
                base = y2 - 2 * c[i].sum() + G[np.ix_(i, i)].sum() if S else y2
                cross = G[i].sum(axis=0) if S else np.zeros(N)
                a0 = (c0[i].sum() if S else 0.0) + c0
                b0 = (G0[np.ix_(i, i)].sum() if S else 0.0) + d0 + 2 * (G0[i].sum(axis=0) if S else 0.0)
                gain = base - 2 * c + d + 2 * cross + onset(a0, b0)[0]  # misfit of S + {h}
                for h in np.flatnonzero(valid):
                    if h % n in used:
                        continue
                    T = tuple(sorted(S + (int(h),)))
                    cand[T] = float(gain[h])
            if not cand:
                break
            # misfits equal to rounding (an opposite pair both off and both on have one
            # signature) go to the lower ids, the off hypotheses, not to floating-point noise
            lvl = sorted((round(r, 6), T) for T, r in cand.items())
            levels.append(lvl)
            beam = [T for _, T in lvl[:N]]
        # smallest number of faults whose best explains; ties (within a noise unit) broken for
        # the hypotheses under which the vehicle can still hold an equilibrium
        choice: tuple | None = None
        for lvl in levels[1:]:
            ok = [(r, T) for r, T in lvl if explained(T, r)]
            if ok:
                r0 = ok[0][0]
                tied = [T for r, T in ok if r <= r0 + k]
                choice = next((T for T in tied if self._equilibrium(T)), tied[0])
                break
        if choice is None:
            # nothing explains down to the floor: add faults while each removes most of what is
            # left and beats one noise unit per step
            choice = ()
            r_prev = y2 + y02
            for lvl in levels[1:]:
                r, T = lvl[0]
                if not (r_prev - r > k and r <= 0.5 * r_prev):
                    break
                choice, r_prev = T, r
        fresh = choice
        # ---- the hypothesis held so far: kept while it explains as well (the fallback's own
        # commands often make a stuck-on thruster and its opposite stuck off look the same), less
        # any member the data refute
        P = tuple(sorted(int(i) if kind == "off" else int(i) + n for i, kind in (prior or {}).items()
                         if 0 <= int(i) < n))
        if P:
            S = list(P)
            for h in list(S):
                if len(S) > 0 and misfit([g for g in S if g != h]) < misfit(S) - k:
                    S.remove(h)  # including it makes the fit worse: refuted
            S = tuple(S)
            if S and explained(S) and misfit(S) <= misfit(fresh) + k:
                choice = S
            # a held member with no evidence either way (not commanded in this run) stays
            for h in P:
                if h in choice or any(g % n == h % n for g in choice) or valid[h]:
                    continue
                T = tuple(sorted(choice + (h,)))
                if self._equilibrium(T) or not self._equilibrium(choice):
                    choice = T
        # never hold a hypothesis without an equilibrium when a simpler one that explains about
        # as much has one: the fallback can only stop under the latter
        if choice and not self._equilibrium(choice):
            r_c = misfit(choice)
            for lvl in levels[1:len(choice) + 1]:
                alt = next((T for r, T in lvl if self._equilibrium(T) and (explained(T, r) or r <= r_c + k)), None)
                if alt is not None:
                    choice = alt
                    break
        # two thrusters stuck on whose wrenches cancel have the signature of the two off (the
        # same residual at every command): name such pairs off, one answer for one residual
        on = [h - n for h in choice if h >= n]
        W = self.vehicle.allocation * self.f_max
        scale = float(np.max(np.abs(W))) or 1.0
        for a in on:
            for b in on:
                if a < b and np.max(np.abs(W[:, a] + W[:, b])) <= 1e-9 * scale and a + n in choice and b + n in choice:
                    choice = tuple(sorted((set(choice) - {a + n, b + n}) | {a, b}))
        return {h % n: ("off" if h < n else "on") for h in sorted(choice, key=lambda h: h % n)}

    def _equilibrium(self, S) -> bool:
        """The stuck-on wrench of hypothesis set ``S`` can be cancelled by the other thrusters."""
        key = tuple(sorted(S))
        hit = self._eq_cache.get(key)
        if hit is None:
            n = self.vehicle.n_thrusters
            lo, hi = np.zeros(n), self.f_max.copy()
            for h in key:
                if h < n:
                    hi[h] = 0.0
                else:
                    lo[h - n] = hi[h - n] = self.f_max[h - n]
            # a feasibility LP, solved and accepted as linprog would (safety.reach._lp_max)
            hit = self._eq_cache[key] = _lp_max(np.zeros(n), self.vehicle.allocation, np.zeros(6),
                                                list(zip(lo, hi))) is not None
        return hit


# ---- the monitor -----------------------------------------------------------------------------------

class Monitor:
    """Checks every control step, latches on the first trigger and then commands stop-and-hold.

    Args:
        station: the station (true shapes).
        vehicle: the vehicle.
        dt: control period [s].
        keep_in: the tube, as accepted by :class:`KeepIn` (the inspection points with their
            ``r_in``); ``None``: no tube checks.
        healthy_mask: thrusters known failed before the flight (``None``: all healthy).
        world: an :class:`FclWorld` of ``station`` to share (built here when ``None``).
        check_deadline: judge the step's wall time against the period (on board: yes). A
            simulation on a shared host turns this off to stay deterministic; the controller's
            iteration budget then stands in for the deadline (an exhausted budget is a failed QP).
        nav_noise: the navigation's stated noise sigmas ``(position m, velocity m/s, attitude
            rad, rate rad/s)``, white per axis; the residual thresholds grow with it
            (:meth:`FaultIsolator.thresholds`). ``None``: an exact state.
        tank_gauge: the tank gauge's stated error sigmas ``(bias, noise)``, as fractions of the
            full tank, when the vehicle reads its tank (:meth:`check`'s ``tank_kg``; :mod:`safety.tank`); ``None``: no gauge
            (readings are then ignored). Needs a modelled tank (``vehicle.propellant_mass``).
    """

    def __init__(self, station: Station, vehicle: Vehicle, dt: float, *, keep_in=None, healthy_mask=None,
                 world: FclWorld | None = None, check_deadline: bool = True, nav_noise=None, tank_gauge=None):
        if not isinstance(vehicle, Vehicle):
            raise TypeError(f"vehicle: expected a qpmpc Vehicle, got {type(vehicle).__name__}")
        if not (isinstance(dt, (int, float)) and math.isfinite(dt) and dt > 0):
            raise ValueError(f"dt: must be a finite number > 0 [s], got {dt!r}")
        self.station = station
        self.vehicle = vehicle
        self.dt = float(dt)
        self.check_deadline = bool(check_deadline)
        self.world = world if world is not None else FclWorld(station)
        self.keep_in = None if keep_in is None else (keep_in if isinstance(keep_in, KeepIn) else KeepIn(keep_in))
        self._base_healthy, _ = health_masks(vehicle, healthy_mask, None)
        self.isolator = FaultIsolator(vehicle, dt, nav_noise)
        self.fallback = StopAndHold(vehicle, dt, self._base_healthy, world=self.world)
        capability(vehicle, self._base_healthy)  # ~0.1 s of LPs, here rather than in the first check
        self.events: list[Event] = []
        #: every latch (the first is :attr:`trigger` until a resume) and every resume time [s]
        self.triggers: list[Event] = []
        self.resumes: list[float] = []
        self.check_ms: list[float] = []
        self.errors = 0
        #: [N s] the vehicle's own count of the thrust it used: the commands it sent, plus the
        #: force of thrusters known or suspected stuck on (a command-based estimate, never the
        #: plant's; it over-counts a commanded thruster that is off, which is conservative)
        self.impulse_used_Ns = 0.0
        #: time of the first check [s] (the propellant count's start)
        self.t_first: float | None = None
        #: the tank gauge against the count (None: no gauge or no tank)
        self.balance: PropellantBalance | None = None
        if tank_gauge is not None and vehicle.propellant_mass is not None:
            bias, noise = gauge_sigmas(tank_gauge, "tank_gauge")
            tank = float(vehicle.propellant_mass)
            self.balance = PropellantBalance(tank, bias * tank, noise * tank, self.dt)
        #: [N] the unexplained flow accepted at the resumes (counted as burnt from then on)
        self.leak_accepted_N = 0.0
        #: the certified body-rate limit after a resume (stops judged after a turn from it)
        self.rate_limit: float | None = None
        self.reset()

    # ---- state ------------------------------------------------------------------------------------
    def reset(self) -> None:
        """Unlatch and forget the run counters, suspected faults and the fallback's references.
        The event list and the timing record are kept (they are the flight's log)."""
        self.latched = False
        self.trigger: Event | None = None
        self.suspected: dict[int, str] = {}
        #: faults accepted at a :meth:`resume` (the identified vehicle): ``{thruster: (kind, value)}``
        #: with kind ``"off"`` (value 0), ``"on"`` (the stuck force [N]) or ``"scale"`` (the factor)
        self.known: dict[int, tuple[str, float]] = {}
        #: thrusters the controller plans without (``StepInfo.believed_failed``: told or inferred)
        self.believed_failed: frozenset[int] = frozenset()
        self._x_prev: np.ndarray | None = None
        self._t_prev: float | None = None
        self._qp_fail = 0
        self._late = 0
        self._latched_reasons: set[str] = set()
        self._guard_restored: set[int] = set()
        self.isolator.reset()
        self.fallback.set_health(self._base_healthy)
        self._guard_seen = self.fallback.guard_trips
        self.fallback.reset()

    @property
    def healthy_mask(self) -> np.ndarray:
        """Thrusters assumed usable: not known failed (before the flight, or off or stuck on in
        the health accepted at a resume), not suspected (off or on) by the monitor, and not
        believed failed by the controller."""
        h = self._base_healthy.copy()
        for i in self.suspected:
            h[i] = False
        for i, (kind, _) in self.known.items():
            if kind in ("off", "on"):
                h[i] = False
        for i in self.believed_failed:
            h[i] = False
        return h

    @property
    def stuck_on_mask(self) -> np.ndarray:
        s = np.zeros(self.vehicle.n_thrusters, dtype=bool)
        for i, kind in self.suspected.items():
            s[i] = kind == "on"
        for i, (kind, _) in self.known.items():
            s[i] = s[i] or kind == "on"
        return s

    @property
    def latched_reasons(self) -> frozenset:
        """Every reason seen since the current latch (the trigger's and later ones)."""
        return frozenset(self._latched_reasons)

    # ---- propellant -------------------------------------------------------------------------------
    @property
    def propellant_left_kg(self) -> float | None:
        """The vehicle's own estimate of the propellant left [kg]: the tank minus
        :attr:`impulse_used_Ns` over ``isp g0``, or, when the tank gauge says less, what the
        gauge says the tank holds at least (:attr:`safety.tank.PropellantBalance.lower_left_kg`);
        ``None`` when the tank is not modelled."""
        tank = self.vehicle.propellant_mass
        if tank is None:
            return None
        left = float(tank - self.impulse_used_Ns / (self.vehicle.isp * G0))
        low = self.balance.lower_left_kg if self.balance is not None else None
        return left if low is None else min(left, low)

    @property
    def impulse_used_est_Ns(self) -> float:
        """The thrust used so far [N s]: :attr:`impulse_used_Ns`, or what the tank gauge says is
        gone when that is more (an unexplained burn)."""
        used = self.impulse_used_Ns
        if self.balance is not None and self.balance.reading_kg is not None:
            used = max(used, (self.balance.tank_kg - self.balance.reading_kg) * self.vehicle.isp * G0)
        return float(used)

    @property
    def leak_N(self) -> float:
        """The unexplained flow the tank gauge measures now, as thrust [N] (0 without a gauge):
        the flow the count misses, on top of :attr:`leak_accepted_N` (already counted)."""
        if self.balance is None:
            return 0.0
        return float(self.balance.rate_kg_s * self.vehicle.isp * G0)

    def propellant_reserve_kg(self, speed: float) -> float:
        """What a stop from ``speed`` [m/s] and a hold must keep in the tank [kg] (the bingo
        level) with the health assumed now: :func:`propellant_reserve_kg`, with the unexplained
        flow (:attr:`leak_N`, :attr:`leak_accepted_N`) burning through the hold."""
        return propellant_reserve_kg(self.vehicle, self.healthy_mask, self.stuck_on_mask, speed,
                                     leak_N=self.leak_N + self.leak_accepted_N)

    @property
    def base_healthy(self) -> np.ndarray:
        """Thrusters not known failed before the flight (the constructor's ``healthy_mask``)."""
        return self._base_healthy.copy()

    def _count_propellant(self, u_sent: np.ndarray, h: float) -> None:
        on = self.stuck_on_mask
        burn = float(np.sum(np.minimum(np.maximum(u_sent, 0.0), self.vehicle.f_max)[~on]))  # clip
        for i in np.flatnonzero(on):
            kind, value = self.known.get(int(i), ("on", float(self.vehicle.f_max[i])))
            burn += float(value) if kind == "on" else float(self.vehicle.f_max[i])
        for i, (kind, value) in self.known.items():  # a thruster known to give F times its command burns that
            if kind == "scale" and not on[i]:
                burn += (float(value) - 1.0) * float(min(max(u_sent[i], 0.0), self.vehicle.f_max[i]))
        self.impulse_used_Ns += (burn + self.leak_accepted_N) * h

    def effective_command(self, u: np.ndarray) -> np.ndarray:
        """What the thrusters give for the command ``u`` under the known faults (off 0, stuck on
        their force, scaled times their factor): the residual's prediction uses it."""
        ue = np.array(u, dtype=float)
        for i, (kind, value) in self.known.items():
            if kind == "off" and i in self._guard_restored:
                # The runaway guard put it back in use: it is predicted as commanded, so the
                # residual can judge it anew (predicted off, its not answering the fallback's
                # commands explained every step, and the isolator could never name it again:
                # recovery campaign draw 170, 0, 1, 4 off and identified so at two resumes, the
                # guard put all three back, and the hold commanded them for 245 s without coming
                # to rest, spun up to 0.84 rad/s and burned the tank dry)
                continue
            ue[i] = 0.0 if kind == "off" else (value if kind == "on" else ue[i] * value)
        return ue

    # ---- recovery ---------------------------------------------------------------------------------
    def resume(self, t: float, faults=None, *, rate_limit: float | None = None) -> None:
        """Unlatch after a recovery supervisor certified the vehicle (:mod:`safety.recovery`).

        Clears the latch and every transient window (the residual run and the isolator's
        window, the suspected set, the QP-failure and deadline runs, the reasons seen while
        latched) and resets the fallback; keeps the event list, :attr:`triggers`, the timings and
        the propellant count, and can latch again at the next check. ``faults``: the identified
        vehicle, ``{thruster: "off" | "on" | "scale:<F>"}`` (the contract's ``fault_estimate``,
        keys int or str), or values with ``.kind`` and ``.value``
        (:class:`qpmpc.identify.Estimate`); from now on reachability, the fallback and the
        residual's prediction use it (a stuck-on thruster's force is predicted, an off one is not
        counted on). The monitor still judges every step on its own. From the first resume on,
        stops are judged with turns by coupled thrusters allowed
        (:func:`safety.reach.braking` ``coupled_turns``), the certification's model;
        ``rate_limit``: the certified body-rate limit [rad/s] such a turn first stops.

        Raises:
            RuntimeError: the monitor is not latched.
            ValueError: a malformed ``faults`` entry (names it).
        """
        if not self.latched:
            raise RuntimeError("Monitor.resume: the monitor is not latched (nothing to resume from)")
        known = _parse_faults(faults, self.vehicle)
        self.latched = False
        self.trigger = None
        self.suspected = {}
        self.known = known
        if rate_limit is not None:
            if not (isinstance(rate_limit, (int, float)) and math.isfinite(rate_limit) and rate_limit > 0):
                raise ValueError(f"rate_limit: must be a finite number > 0 [rad/s], got {rate_limit!r}")
            self.rate_limit = float(rate_limit)
        self._qp_fail = 0
        self._late = 0
        self._latched_reasons = set()
        self._guard_restored = set()
        self.isolator.reset()
        self.fallback.set_health(self.healthy_mask, self.stuck_on_mask)
        self._guard_seen = self.fallback.guard_trips
        self.fallback.reset()
        if self.balance is not None:
            # the flow the gauge measured while held is the vehicle's now: count it, judge anew
            self.leak_accepted_N += self.leak_N
            self.balance.rebaseline()
        self.resumes.append(float(t))

    @property
    def state(self) -> str:
        """``"nominal"``, or while latched the fallback phase (``"brake"``, ``"turn"``, ``"hold"``)."""
        if not self.latched:
            return "nominal"
        return "brake" if self.fallback.phase == "idle" else self.fallback.phase

    def cost(self) -> dict:
        """Wall time of :meth:`check` so far [ms]: ``{"n", "p50", "p99", "max"}``."""
        if not self.check_ms:
            return {"n": 0, "p50": float("nan"), "p99": float("nan"), "max": float("nan")}
        a = np.array(self.check_ms)
        return {"n": int(a.size), "p50": float(np.median(a)), "p99": float(np.percentile(a, 99)), "max": float(a.max())}

    # ---- the check -------------------------------------------------------------------------------
    def check(self, t: float, x, plan: Plan | None = None, info: StepInfo | None = None,
              u_applied_prev=None, tank_kg: float | None = None) -> Verdict:
        """Run every check for the step at time ``t`` [s] with measured state ``x``, the plan and
        step record the controller produced (or ``None``), and the command applied over the
        previous period (what was *sent*, not the faulty plant's actual forces; ``None`` at the
        first step); ``tank_kg``: the tank gauge's reading now [kg] (``None``: none this step).
        Never raises.

        Returns:
            the verdict of this step; while latched always ``ok=False`` with the latched reason
            (``figures["now"]`` holds this step's own reason, if any).
        """
        t0 = time.perf_counter()
        if self.t_first is None and isinstance(t, (int, float)) and math.isfinite(t):
            self.t_first = float(t)
        try:
            reasons, figures = self._check(t, x, plan, info, u_applied_prev, tank_kg)
        except Exception as exc:  # noqa: BLE001 - the monitor must never take the loop down
            self.errors += 1
            reasons, figures = [f"monitor_error: {type(exc).__name__}: {exc}"], {}
            self._x_prev, self._t_prev = None, None  # do not build a residual on a broken step
        ms = (time.perf_counter() - t0) * 1e3
        self.check_ms.append(ms)
        figures["check_ms"] = ms
        figures["reasons"] = list(reasons)
        reason = reasons[0] if reasons else None
        tt = float(t) if isinstance(t, (int, float)) and math.isfinite(t) else float("nan")
        if reason is not None and not self.latched:
            self._latch(tt, reason, figures)
        elif reason is not None and reason not in self._latched_reasons:
            self._latched_reasons.add(reason)
            self.events.append(Event(tt, reason, dict(figures, latched=True)))
        if self.latched:
            figures["now"] = reason
            return Verdict(False, self.trigger.reason, figures)
        return Verdict(True, None, figures)

    def _latch(self, t: float, reason: str, figures: dict) -> None:
        self.latched = True
        self.trigger = Event(t, reason, dict(figures))
        self.events.append(self.trigger)
        self.triggers.append(self.trigger)
        self._latched_reasons.add(reason)
        self._update_fallback_health()
        self.fallback.reset()

    def _update_fallback_health(self) -> None:
        relax = np.zeros(self.vehicle.n_thrusters, dtype=bool)
        for i, kind in self.suspected.items():
            relax[i] = kind == "off" and self._base_healthy[i]
        for i in self.believed_failed:  # an estimate too: the runaway guard may take it back
            relax[i] = relax[i] or (self._base_healthy[i] and i not in self.suspected)
        for i, (kind, _) in self.known.items():  # identified off: an estimate the guard may take back
            relax[i] = relax[i] or (kind == "off" and self._base_healthy[i])
        healthy = self.healthy_mask
        for i in self._guard_restored:
            # The runaway guard took these back: they stay in use against the estimates that had
            # left them out (the controller's belief, the health accepted at a resume), but not
            # against the isolator naming one off again. A guard trip clears the off suspicions,
            # so such a suspicion is new evidence, from the fallback's own commands to it. The
            # guard is fooled by failures nobody has named yet: in the linger census (seed 2028,
            # row 22, 1, 3, 5 and 10 off) the speed rose under the fallback because 1, 3 and 10
            # were dead too; the guard put 5 back, and the hold kept commanding 5 and 1 after the
            # isolator had named them off again, coasting 37 s at 0.05 m/s, 0.26 m into a keep-out.
            if self.suspected.get(i) == "off":
                continue
            healthy[i] = healthy[i] or (relax[i] and not self.stuck_on_mask[i])
        if any(kind == "on" for kind in self.suspected.values()):
            # The monitor's own isolation names a thruster stuck on: what the controller believes
            # failed was formed without knowing that, and its typical error is exactly the
            # canceller of the stuck-on thruster named off (campaign seed 2027, row 8: 0 and 9
            # stuck on at 5.8 s, the controller named 2 and 11 off one step later, and the
            # fallback, without them, could not cancel the stuck wrench and drifted 0.31 m into
            # the module). The fallback gets those thrusters back; the isolator's own suspicions
            # and the health known before the flight or at a resume still hold.
            for i in self.believed_failed:
                if self._base_healthy[i] and i not in self.suspected and i not in self.known:
                    healthy[i] = True
        self.fallback.set_health(healthy, self.stuck_on_mask, relax_mask=relax)
        self._guard_seen = self.fallback.guard_trips

    def _check(self, t, x, plan, info, u_prev, tank_kg=None) -> tuple[list[str], dict]:
        reasons: list[str] = []
        fig: dict = {}
        n = self.vehicle.n_thrusters
        rho = self.vehicle.radius

        # -- inputs --------------------------------------------------------------------------------
        xa = _as_array(x)
        if xa is None or xa.shape != (13,) or not np.all(np.isfinite(xa)):
            self._x_prev = None
            return ["non_finite_state"], fig
        qn = _norm(xa[3:7])
        fig["quat_norm"] = qn
        if abs(qn - 1.0) > mg.QUAT_NORM_TOL:
            reasons.append("invalid_attitude")
        ua = None
        if u_prev is not None:
            ua = _as_array(u_prev)
            if ua is None or ua.shape != (n,) or not np.all(np.isfinite(ua)):
                reasons.append("non_finite_input")
                ua = None
            elif np.any(ua < -mg.INPUT_BOUND_TOL_N) or np.any(ua > self.vehicle.f_max + mg.INPUT_BOUND_TOL_N):
                reasons.append("input_out_of_bounds")
        plan_ok = plan is not None
        if plan is not None:
            st, ip = _as_array(getattr(plan, "states", None)), _as_array(getattr(plan, "inputs", None))
            if st is None or st.ndim != 2 or st.shape[1] != 13 or not np.all(np.isfinite(st)) or ip is None or not np.all(np.isfinite(ip)):
                reasons.append("non_finite_plan")
                plan_ok = False

        # -- what the controller believes failed (it plans without them) -------------------------
        if info is not None:
            believed = _believed(getattr(info, "believed_failed", ()), n)
            if believed != self.believed_failed:
                self.believed_failed = believed
                if self.latched:
                    self._update_fallback_health()
        fig["believed_failed"] = sorted(self.believed_failed)

        # -- geometry now and on the way to a stop ------------------------------------------------
        r = xa[0:3]
        c = self.world.clearance(r, rho)
        fig["clearance_m"], fig["clearance_body"] = c.distance, c.body
        if c.distance < mg.MONITOR_CLEARANCE_M:
            reasons.append("clearance")
        if "invalid_attitude" in reasons:  # nothing that needs the attitude can be judged
            self._x_prev = None
            return _ordered(reasons), fig
        xs = xa.copy()
        xs[3:7] /= qn
        # the per-axis turn search (tens of LPs) only runs with weak straight braking, i.e. after
        # failures are known; skipped once latched, when the verdict no longer matters
        # after a resume, stops are judged with the model the certification used (turns with coupled
        # thrusters allowed, at the certified rate limit): the one the degraded limits were chosen for
        b = braking(self.vehicle, xs, self.dt + mg.REACH_EXTRA_LATENCY_S, self.healthy_mask, self.stuck_on_mask,
                    axis_turns=not self.latched, coupled_turns=bool(self.resumes), rate_limit=self.rate_limit)
        fig["stop_strategy"], fig["stop_distance_m"] = b.strategy, b.distance
        if b.strategy != "at_rest":
            sw = self.world.swept_clearance(b.path(r), rho)
            fig["brake_clearance_m"], fig["brake_clearance_body"] = sw.distance, sw.body
            if sw.distance < mg.MONITOR_CLEARANCE_M:
                reasons.append("reachability")
        else:
            fig["brake_clearance_m"] = c.distance
        if self.keep_in is not None and not self.latched:
            bs = b
            if b.strategy == "none" and not self.resumes:
                # no straight or clean-turn stop: judge the stop a coupled turn gives (the model a
                # resumed flight is judged by), and hand over at once when there is none at all
                bs = braking(self.vehicle, xs, self.dt + mg.REACH_EXTRA_LATENCY_S, self.healthy_mask,
                             self.stuck_on_mask, axis_turns=False, coupled_turns=True, rate_limit=self.rate_limit)
                fig["coupled_stop_distance_m"] = bs.distance
            where = "no_stop" if bs.strategy == "none" else self._stop_outside(r, bs)
            if where is not None and plan_ok:
                # the controller's plan gets the benefit of the doubt: only when its own end
                # state cannot stop where it must either (it coasts on, or brakes too late) is
                # it a plan that cannot stop; a plan that turns a corner or brakes in time is
                # judged by the other checks. Its end is judged by the tube's tolerance, not by
                # STOP_INSIDE_M: the margin is for the stop the fallback flies from *here*, and
                # the plan's end is where the controller means to be (with the margin there too,
                # recovery draw 0 of seed 2026, 7 off, latched passing WP3, stopped 0.82 m into
                # its end ball and never resumed; it completed before)
                xe = np.asarray(plan.states, float)[-1].copy()
                qe = float(np.linalg.norm(xe[3:7]))
                if qe > 0:
                    xe[3:7] /= qe
                    be = braking(self.vehicle, xe, self.dt + mg.REACH_EXTRA_LATENCY_S, self.healthy_mask,
                                 self.stuck_on_mask, axis_turns=True, coupled_turns=bs is not b or bool(self.resumes),
                                 rate_limit=self.rate_limit)
                    fig["plan_stop_distance_m"] = be.distance
                    if be.strategy != "none" and self._stop_outside(xe[0:3], be, inside=-mg.TUBE_TOLERANCE_M) is None:
                        where = None
            if where is not None:
                fig["cannot_stop"] = where
                reasons.append("cannot_stop")

        if plan_ok:
            pos = np.asarray(plan.states, float)[:, 0:3]
            sw = self.world.swept_clearance(pos, rho)
            fig["plan_clearance_m"], fig["plan_clearance_body"] = sw.distance, sw.body
            if sw.distance < mg.PLAN_CLEARANCE_M:
                reasons.append("plan_clearance")

        # -- solver health --------------------------------------------------------------------------
        if info is not None:
            status = getattr(getattr(info, "result", None), "status", None)
            solved = bool(getattr(status, "ok", False))
            self._qp_fail = 0 if solved else self._qp_fail + 1
            fig["qp_failures_run"] = self._qp_fail
            # a solver that returns garbage (non-finite, violating its own hard rows, infeasible,
            # or failing outright) is not a slow solver: hold now rather than after a streak
            claimed = getattr(getattr(getattr(info, "result", None), "claimed", None), "value", None)
            if getattr(status, "value", None) in _INVALID_QP and not (
                    status.value == "constraint_violation" and claimed in _BUDGET_QP):
                fig["qp_status"] = status.value
                reasons.append("qp_invalid")
            elif claimed in _BUDGET_QP:
                # a solve stopped by its budget whose iterate failed the controller's re-check:
                # slow, not garbage (the shifted previous plan is flown); it counts in the streak.
                # Judged invalid at once, it latched census rows 598 and 1966 one to four seconds
                # after an onset the controller was flying through (2000 iterations, 0.02-0.035
                # primal residual), and the fallback's stop from 0.26 m/s left the tube by 1.69 m
                fig["qp_status"] = f"{status.value} ({claimed})"
            # every plan that is flown is judged: solved, and also one stopped by its budget
            # (max_iter, time_limit, solved_inaccurate) that passed the controller's re-check; a
            # step that fell back on the previous plan flies a plan judged when it was new
            flown = not bool(getattr(info, "used_previous_plan", False)) and \
                getattr(status, "value", None) not in _INVALID_QP
            if flown:
                slack = getattr(info, "slack", None) or {}
                for group in ("keep_out", "keep_in"):
                    try:
                        s = float(slack.get(group, 0.0))
                    except (TypeError, ValueError):
                        s = float("nan")
                    fig[f"slack_{group}"] = s
                    if not (s <= mg.SLACK_TOL):  # NaN counts as used
                        reasons.append(f"slack_{group}")
                if "keep_out_rows_saturated" in slack:
                    fig["keep_out_rows_saturated"] = bool(slack["keep_out_rows_saturated"])
            total_ms = float(getattr(info, "total_ms", 0.0))
            late = self.check_deadline and not (total_ms <= self.dt * 1e3 * mg.DEADLINE_FACTOR)
            self._late = self._late + 1 if late else 0
            fig["step_ms"], fig["deadline_misses_run"] = total_ms, self._late

        # -- keep-in tube ---------------------------------------------------------------------------
        if self.keep_in is not None:
            tv = float(self.keep_in.violation(r))
            fig["tube_violation_m"] = tv
            if tv > mg.TUBE_TOLERANCE_M:
                reasons.append("keep_in")
            if plan_ok:
                pts = _resample(np.asarray(plan.states, float)[:, 0:3], 0.05)
                ptv = float(np.max(self.keep_in.violation(pts)))
                fig["plan_tube_violation_m"] = ptv
                if ptv > mg.TUBE_TOLERANCE_M:
                    reasons.append("plan_keep_in")

        # -- model residual and fault isolation -------------------------------------------------
        tf = float(t)
        if ua is not None and self._t_prev is not None and 0 < tf - self._t_prev <= 10 * self.dt:
            self._count_propellant(ua, tf - self._t_prev)
        if self._x_prev is not None and ua is not None and self._t_prev is not None:
            h = tf - self._t_prev
            if 0 < h <= 10 * self.dt:
                res = self.isolator.update(self._x_prev, self.effective_command(ua), xs, h, prior=self.suspected)
                fig["residual_ratio"], fig["residual_run"] = res.ratio, res.run
                if res.run >= mg.RESIDUAL_CONSECUTIVE:
                    # the isolator's current best explanation replaces the held one (it keeps the
                    # held one while that explains as well, and members without evidence either way)
                    if res.suspects != self.suspected:
                        self.suspected = dict(res.suspects)
                        if self.latched:  # tell the fallback what it may (no longer) use
                            self._update_fallback_health()
                    reasons.append("residual")
                elif res.refuted:
                    # the nominal model explained the last steps and the held suspicion did not:
                    # those members go (the residual judges them anew if they misbehave again)
                    fig["refuted"] = [int(i) for i in res.refuted]
                    self.suspected = {i: kind for i, kind in self.suspected.items() if int(i) not in res.refuted}
                    if self.latched:
                        self._update_fallback_health()
        fig["suspected"] = dict(self.suspected)
        self._x_prev, self._t_prev = xs, tf

        # -- propellant: the tank gauge against the count (safety/tank.py) ----------------------
        if self.balance is not None and tank_kg is not None:
            reading = float(tank_kg) if isinstance(tank_kg, (int, float, np.floating)) else float("nan")
            self.balance.update(tf, reading, self.impulse_used_Ns / (self.vehicle.isp * G0))
            fig["tank_gauge_kg"] = reading
            un = self.balance.unaccounted_kg
            if un is not None:
                fig["propellant_unaccounted_kg"], fig["leak_N"] = un, self.leak_N
                if self.balance.alarm:
                    reasons.append("propellant_unaccounted")

        # -- propellant: bingo (the vehicle's own estimate down to a stop, a hold and a margin) ---
        left = self.propellant_left_kg
        if left is not None:
            reserve = self.propellant_reserve_kg(_norm(xs[7:10]))
            fig["propellant_left_est_kg"], fig["bingo_reserve_kg"] = left, reserve
            if left <= reserve:
                reasons.append("bingo")

        if self._qp_fail >= mg.MAX_CONSECUTIVE_QP_FAILURES:
            reasons.append("qp_failures")
        if self._late >= mg.MAX_CONSECUTIVE_DEADLINE_MISSES:
            reasons.append("deadline")
        return _ordered(reasons), fig

    def _stop_outside(self, r: np.ndarray, b: Braking, inside: float = mg.STOP_INSIDE_M) -> str | None:
        """Where a stop from ``r`` along braking ``b`` ends up unacceptably: ``"keep_in"`` (the
        braking path comes closer than ``inside`` to the tube's edge; ``inside < 0``: leaves it
        by more than ``-inside``), ``"last_point"`` (on the last leg, the stop lies more than
        ``TUBE_TOLERANCE_M`` past the last inspection point, along that leg), or ``None``. ``b`` with no stop (``strategy == "none"``) has no path
        to judge here: the caller first tries the coupled-turn stop and calls a vehicle with
        none either ``no_stop`` (it used to give no verdict, and only the coasting path's sweep
        for clearance judged it: too late, see tests/test_no_clean_stop.py)."""
        if b.strategy in ("at_rest", "none") or not math.isfinite(b.distance):
            return None
        path = b.path(r)
        pts = _resample(path, 0.05)
        if float(np.max(self.keep_in.violation(pts))) > -inside:
            return "keep_in"
        P = self.keep_in.positions
        if len(P) >= 2:
            a, e = P[-2], P[-1]
            L = float(np.linalg.norm(e - a))
            if L > 1e-9 and self.keep_in.leg(r) == len(P) - 2:
                d = (e - a) / L
                if float((path[-1] - e) @ d) > mg.TUBE_TOLERANCE_M:
                    return "last_point"
        return None

    # ---- the fallback ---------------------------------------------------------------------------
    def command(self, x) -> np.ndarray:
        """The stop-and-hold command ``(n,)`` [N] for state ``x`` while latched (finite, within
        bounds, zero on thrusters assumed failed; zero for a non-finite state).

        Raises:
            RuntimeError: the monitor is not latched (the controller is in charge).
        """
        if not self.latched:
            raise RuntimeError("Monitor.command: the monitor has not triggered; the controller is in charge")
        try:
            u = self.fallback.step(x)
        except Exception:  # noqa: BLE001 - StopAndHold.step already guards; belt and braces
            self.errors += 1
            return np.zeros(self.vehicle.n_thrusters)
        if self.fallback.guard_trips != self._guard_seen:
            # the vehicle kept speeding up under the fallback: it has put the suspected-off
            # thrusters back in use; forget those suspicions so the residual can judge them anew
            self._guard_seen = self.fallback.guard_trips
            self._guard_restored |= {int(i) for i in np.flatnonzero(self.fallback.healthy)}
            self.suspected = {i: kind for i, kind in self.suspected.items() if kind == "on"}
        return u


_ORDER = ["non_finite_state", "invalid_attitude", "non_finite_input", "input_out_of_bounds", "non_finite_plan",
          "clearance", "reachability", "cannot_stop", "plan_clearance", "slack_keep_out", "slack_keep_in", "keep_in",
          "plan_keep_in", "residual", "qp_invalid", "qp_failures", "deadline", "bingo",
          "propellant_unaccounted"]

#: QP outcomes that mean the solver's answer is unusable (qpmpc.plan.SolveStatus values), as opposed
#: to a solve stopped by its budget (max_iter, time_limit, solved_inaccurate), which only counts
_INVALID_QP = frozenset({"non_finite", "constraint_violation", "error", "primal_infeasible", "dual_infeasible"})
#: the budget statuses: a ``constraint_violation`` the controller's re-check made of one of these
#: (``SolveResult.claimed``) is a slow solve, counted in the streak, not an invalid answer
_BUDGET_QP = frozenset({"max_iter", "time_limit", "solved_inaccurate"})


def propellant_reserve_kg(vehicle: Vehicle, healthy, stuck_on, speed: float, *, leak_N: float = 0.0) -> float:
    """The bingo reserve [kg]: ``m |v| c`` (``c`` :attr:`~safety.reach.ThrustCost.per_impulse`
    of this health: thrust per unit of braking impulse in the costliest direction) plus
    ``(hold thrust + BINGO_HOLD_THRUST_N + leak_N) BINGO_HOLD_S`` (a stuck-on thruster and its
    canceller burn at rest, and so does a flow the tank gauge measures and nothing explains),
    over ``isp g0``, plus ``BINGO_MARGIN_FRACTION`` of the tank (0 when the tank is not
    modelled)."""
    tank = vehicle.propellant_mass or 0.0
    c = thrust_cost(vehicle, healthy, stuck_on)
    stop = vehicle.mass * max(float(speed), 0.0) * (c.per_impulse if math.isfinite(c.per_impulse) else 0.0)
    hold_n = (c.hold_thrust if math.isfinite(c.hold_thrust) else float(np.sum(vehicle.f_max))) + mg.BINGO_HOLD_THRUST_N
    hold_n += max(float(leak_N), 0.0) if math.isfinite(leak_N) else float(np.sum(vehicle.f_max))
    return float((stop + hold_n * mg.BINGO_HOLD_S) / (vehicle.isp * G0) + mg.BINGO_MARGIN_FRACTION * tank)


def _parse_faults(faults, vehicle: Vehicle) -> dict[int, tuple[str, float]]:
    """``Monitor.resume``'s ``faults`` as ``{thruster: (kind, value)}`` (see there)."""
    n = vehicle.n_thrusters
    out: dict[int, tuple[str, float]] = {}
    if faults is None:
        return out
    if not isinstance(faults, dict):
        raise ValueError(f"faults: expected a dict {{thruster: 'off' | 'on' | 'scale:<F>'}}, got {type(faults).__name__}")
    for key, v in faults.items():
        try:
            i = int(key)
        except (TypeError, ValueError):
            raise ValueError(f"faults[{key!r}]: not a thruster index") from None
        if str(i) != str(key).strip() or not 0 <= i < n:
            raise ValueError(f"faults[{key!r}]: thruster index must be within 0 .. {n - 1}")
        if hasattr(v, "kind") and hasattr(v, "value"):
            kind, value = str(v.kind), float(v.value)
        elif isinstance(v, str) and v in ("off", "on"):
            kind, value = v, 0.0
        elif isinstance(v, str) and v.startswith("scale:"):
            kind = "scale"
            try:
                value = float(v[6:])
            except ValueError:
                raise ValueError(f"faults[{key!r}]: {v!r} is not 'scale:<factor>'") from None
        else:
            raise ValueError(f"faults[{key!r}]: expected 'off', 'on' or 'scale:<F>', got {v!r}")
        if kind == "off":
            value = 0.0
        elif kind == "on":
            if not (math.isfinite(value) and value > 0):
                value = float(vehicle.f_max[i])  # the contract's "on" carries no force: full thrust
            value = min(value, float(vehicle.f_max[i]))
        elif kind == "scale":
            if not (math.isfinite(value) and value >= 0):
                raise ValueError(f"faults[{key!r}]: a scale factor must be finite and >= 0, got {value}")
        else:
            raise ValueError(f"faults[{key!r}]: unknown kind {kind!r} (expected off, on or scale)")
        out[i] = (kind, value)
    return out


def _believed(value, n: int) -> frozenset:
    """The controller's ``believed_failed`` as a set of valid thruster indices (others dropped)."""
    out = set()
    try:
        items = list(value or ())
    except TypeError:
        return frozenset()
    for i in items:
        if isinstance(i, (bool, np.bool_)):
            continue
        try:
            k = int(i)
        except (TypeError, ValueError):
            continue
        if k == i and 0 <= k < n:
            out.add(k)
    return frozenset(out)


def _ordered(reasons: list[str]) -> list[str]:
    return sorted(dict.fromkeys(reasons), key=lambda r: _ORDER.index(r) if r in _ORDER else len(_ORDER))


def _as_array(a) -> np.ndarray | None:
    if a is None:
        return None
    try:
        return np.asarray(a, dtype=float)
    except (TypeError, ValueError):
        return None


def _resample(pts: np.ndarray, h: float) -> np.ndarray:
    """Points along the polyline ``pts`` at arc-length spacing <= ``h``, both ends included."""
    seg = np.linalg.norm(np.diff(pts, axis=0), axis=1)
    cum = np.concatenate([[0.0], np.cumsum(seg)])
    if cum[-1] <= 0:
        return pts[:1]
    s = np.linspace(0.0, cum[-1], int(math.ceil(cum[-1] / h)) + 1)
    return np.stack([np.interp(s, cum, pts[:, i]) for i in range(3)], axis=1)
