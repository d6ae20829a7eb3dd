r"""The recovery supervisor: after a monitor latch, identify the vehicle, certify it, fly on.

On-board logic (imports ``qpmpc`` value objects and ``safety``, never ``sim``; it never uses the
MPC's constraint code to judge the MPC: certification is :mod:`safety.reach`'s own LPs). States:

=============  ==================================================================================
``nominal``    the controller flies; the monitor checks every step
``hold``       the monitor latched: the stop-and-hold fallback brakes and holds (as without
               recovery). The controller is not stepped; every step it is fed the measured state
               and the command actually sent (``controller.observe(x, t, u_sent)``), so its
               identification keeps running. A hold that cannot be certified stays here.
``identify``   at rest in the fallback's hold: thrusters the identification cannot judge yet
               (``controller.needs_excitation()``), and every thruster called failed since the
               latch (by the identification, the controller or the monitor) that the estimate
               now calls healthy, get a short pulse each, with the healthy
               thrusters cancelling its wrench (a healthy vehicle does not move; a thruster that
               does not fire shows in the residual), only far from every body; until the
               estimate (``controller.estimator.fault_estimate()``) has not changed for
               ``RECOVERY_STABLE_S`` (at least ``RECOVERY_IDENTIFY_MIN_S``; at most
               ``RECOVERY_IDENTIFY_TIMEOUT_S``, then stay held)
``certify``    one step: :meth:`RecoverySupervisor.certify` judges the identified vehicle
``resume``     the step the controller takes over again: ``controller.set_limits(v_max, w_max)``,
               ``controller.resume(x, t)``, ``monitor.resume(t, faults)``; then ``nominal``
=============  ==================================================================================

Certification (all must hold, else the vehicle stays held; every outcome is an event):

* fewer than ``RECOVERY_MAX_RESUMES`` resumes so far, and the latch was not a ``bingo``;
* at rest, inside the keep-in tube;
* the identified vehicle (stuck-off thrusters off, stuck-on ones at their force, a thrust factor
  below ``RECOVERY_SCALE_AS_OFF`` counted as off, and every thruster the monitor itself suspects
  off, or the controller plans without (``believed_failed``), counted off too) can hold an equilibrium and stop from every body direction of motion,
  allowing attitude turns (:func:`safety.reach.can_stop` over the 74 table directions); a
  thruster the monitor suspects stuck **on** that the identification does not call on is a
  disagreement: held;
* degraded limits: ``w_max`` no more than what the turn capability stops within
  ``RECOVERY_RATE_STOP_RAD``; ``v_max`` the largest speed (at most the mission's) whose stop in
  every direction (:func:`safety.reach.stop_models`, turns included) fits within the tube's
  narrowest radius less ``STOP_INSIDE_M`` and ``RECOVERY_LATERAL_ALLOWANCE_M``, the room the
  monitor's ``cannot_stop`` check allows; at least ``RECOVERY_MIN_SPEED_MPS``;
* propellant (when the tank is modelled): the vehicle's own estimate
  (:attr:`safety.monitor.Monitor.propellant_left_kg`, from the commands it sent, or the tank
  gauge's lower bound when that is less) less the bingo reserve covers the rest of the route:
  the larger of :func:`route_impulse` plus the unexplained flow the gauge measures
  (:attr:`~safety.monitor.Monitor.leak_N`, and what earlier resumes accepted) over the time the
  rest takes, and the vehicle's own mean thrust so far (the gauge's when it says more went)
  times that time. The reserve budgets the same flow through its hold.

**Rest-of-route impulse** (:func:`route_impulse`, conservative): every remaining leg (the one the
vehicle is on counts whole) is flown as a start from rest to ``v_max`` and a stop, in the
costliest direction (``m v_max`` twice, times :attr:`safety.reach.ThrustCost.per_impulse`), plus
one rest-to-rest turn per leg at ``w_max`` (``2 J_max w_max`` of angular impulse through the
shortest moment arm), both times ``RECOVERY_ROUTE_FACTOR``; plus, with a stuck-on thruster, its
continuous burn and its canceller's (:attr:`ThrustCost.hold_thrust`) over the time the rest takes
(the remaining length at ``v_max``, a start and a stop per leg at the best deceleration, and the
remaining lingers).
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np
from scipy.optimize import lsq_linear

from qpmpc.health import cancelled_pulse
from qpmpc.vehicle import G0

from . import margins as mg
from .monitor import Event, Monitor, propellant_reserve_kg
from .reach import _DIRS, _REG, can_stop, capability, shortest_arm, stop_models, thrust_cost

STATES = ("nominal", "hold", "identify", "certify", "resume")


@dataclass(frozen=True)
class Certificate:
    """The outcome of :meth:`RecoverySupervisor.certify`.

    Attributes:
        ok: certified (the flight may resume).
        reason: ``"certified"`` or why not (a sentence).
        v_max, w_max: the degraded limits [m/s], [rad/s] (``nan`` when not reached).
        faults: the identified vehicle handed to the monitor (``{thruster: "off" | "on" |
            "scale:<F>"}``).
        figures: what was measured (propellant, impulse estimate, stop room, ...).
        unverified: thrusters called failed since the latch, called healthy now, that no pulse
            has shown working (none could be cancelled, or the vehicle was too near a body):
            counted off here, in ``faults`` and, at the resume, told to the controller
            (``set_health``) so that the plan, the monitor and the certificate agree.
        end_profile: ``(distances, speeds)``: at each distance [m] short of the route's end the
            largest speed [m/s] whose stop by every one of the certificate's stop models (turns
            first included) ends there, out to where it reaches ``sqrt(3) v_max``; handed with
            ``v_max`` to a flyby controller at the resume (``set_stop_speeds``), so that it holds
            the speed itself (not only each velocity component) to ``v_max`` and comes in to the
            last point slowly enough for the monitor's ``cannot_stop`` check there (the stop
            may end at most ``TUBE_TOLERANCE_M`` past it, which is then the margin).
    """

    ok: bool
    reason: str
    v_max: float = float("nan")
    w_max: float = float("nan")
    faults: dict = field(default_factory=dict)
    figures: dict = field(default_factory=dict)
    unverified: tuple = ()
    end_profile: tuple | None = None


def route_impulse(vehicle, points, r, v_max: float, w_max: float, healthy, stuck_on, *,
                  factor: float = mg.RECOVERY_ROUTE_FACTOR) -> dict:
    """Conservative impulse [N s] (of thrust, as the tank burns it) to fly the rest of the route
    from position ``r`` (see the module notes). ``points``: the inspection points (``.r``, and
    ``.t_l`` when lingering). Returns ``{"impulse_Ns", "time_s", "legs", "length_m"}``."""
    P = np.array([np.asarray(p.r, dtype=float) for p in points])
    r = np.asarray(r, dtype=float)
    if len(P) < 2:
        return {"impulse_Ns": 0.0, "time_s": 0.0, "legs": 0, "length_m": 0.0}
    a, b = P[:-1], P[1:]
    ab = b - a
    L2 = np.maximum(np.einsum("ij,ij->i", ab, ab), 1e-300)
    tau = np.clip(np.einsum("ij,ij->i", r[None] - a, ab) / L2, 0.0, 1.0)
    d = np.linalg.norm(r[None] - (a + tau[:, None] * ab), axis=1)
    k = int(len(d) - 1 - np.argmin(d[::-1]))  # the leg the vehicle is on (ties: the later one)
    if k == len(P) - 2 and tau[k] >= 1.0 - 1e-9:
        return {"impulse_Ns": 0.0, "time_s": 0.0, "legs": 0, "length_m": 0.0}
    proj = a[k] + tau[k] * ab[k]
    length = float(np.linalg.norm(b[k] - proj) + np.linalg.norm(r - proj)
                   + sum(np.linalg.norm(ab[j]) for j in range(k + 1, len(ab))))
    legs = len(P) - 1 - k
    cost = thrust_cost(vehicle, healthy, stuck_on)
    cap = capability(vehicle, healthy, stuck_on)
    if not (math.isfinite(cost.per_impulse) and cap.best[1] > 0):
        return {"impulse_Ns": math.inf, "time_s": math.inf, "legs": legs, "length_m": length}
    m = float(vehicle.mass)
    translation = legs * 2.0 * m * v_max * cost.per_impulse
    arm = shortest_arm(vehicle, cap.healthy)
    J_max = float(np.max(np.linalg.eigvalsh(np.asarray(vehicle.inertia))))
    attitude = legs * 2.0 * J_max * w_max / arm if arm is not None else math.inf
    a_best = cap.best[1] * mg.REACH_DECEL_FACTOR
    lingers = sum(float(getattr(p, "t_l", 0.0) or 0.0) for p in points[k + 1:])
    time_s = length / v_max + legs * 2.0 * v_max / a_best + lingers
    impulse = factor * (translation + attitude) + cost.hold_thrust * time_s
    return {"impulse_Ns": float(impulse), "time_s": float(time_s), "legs": int(legs), "length_m": length}


class RecoverySupervisor:
    """Drives a latched flight through identify and certify back to nominal flight (or holds).

    Args:
        monitor: the flight's :class:`~safety.monitor.Monitor` (its fallback holds the vehicle).
        controller: the flight's controller: ``observe(x, t, u_sent)``, ``needs_excitation()``,
            ``estimator.fault_estimate()`` / ``estimator.estimate()``, ``set_limits(v_max=,
            w_max=)``, ``resume(x, t)`` (a controller without ``resume`` is never resumed).
        mission: the mission (its points, tube radii and limits).
        max_resumes: resumes allowed in the flight.

    Use: every step, :meth:`begin_step` first (it performs a certified resume: then step the
    controller); after the monitor's check, when the monitor is latched,
    :meth:`command` (the command to send; ``stepped``: the controller was stepped this very step,
    i.e. the monitor latched now). :attr:`label` is the step's ``state`` for the log.
    """

    def __init__(self, monitor: Monitor, controller, mission, *, max_resumes: int = mg.RECOVERY_MAX_RESUMES):
        if not isinstance(monitor, Monitor):
            raise TypeError(f"monitor: expected a safety Monitor, got {type(monitor).__name__}")
        if isinstance(max_resumes, bool) or not isinstance(max_resumes, int) or max_resumes < 0:
            raise ValueError(f"max_resumes: must be an integer >= 0, got {max_resumes!r}")
        self.monitor = monitor
        self.controller = controller
        self.mission = mission
        self.vehicle = monitor.vehicle
        self.max_resumes = int(max_resumes)
        self.v_max0 = float(mission.limits.v_max)
        self.w_max0 = float(mission.limits.w_max)
        self.dt = monitor.dt
        self.state = "nominal"
        self.final = False  #: held for good (not certified, bingo, timeout, resume limit)
        self.resumes: list[float] = []
        self.certificates: list[Certificate] = []
        self.errors = 0  #: controller calls that raised (counted, never propagated)
        self._label = "nominal"
        self._pending: Certificate | None = None
        self._doubted: set[int] = set()  #: thrusters called failed since the latch (see _note_doubts)
        self._transfer_axis: int | None = None  #: the axis the last despin moved momentum off (None: plain)
        self._reset_identify()

    # ---- log --------------------------------------------------------------------------------
    @property
    def label(self) -> str:
        """The step's ``state`` column: ``nominal``; while latched the fallback's phase
        (``brake``, ``turn``) and then ``hold``; ``identify``, ``certify``; ``resume`` on the
        step the controller takes over."""
        return self._label

    def _event(self, t: float, reason: str, state: str, figures: dict) -> None:
        self.monitor.events.append(Event(float(t), reason, dict(figures), state=state))

    # ---- per step ---------------------------------------------------------------------------
    def begin_step(self, t: float, x, u_sent_prev=None) -> bool:
        """Perform a resume certified at the previous step; True when the controller is in
        charge again from this step on (step it now, at this ``t``). ``u_sent_prev``: the
        command sent over ``[t - dt, t)`` (folded into the identification first)."""
        if self._pending is None or not self.monitor.latched:
            if not self.monitor.latched:
                self._label = "nominal"
            return False
        cert, self._pending = self._pending, None
        try:
            if u_sent_prev is not None and hasattr(self.controller, "observe"):
                # the last held step: folded in here, so the controller's step at this same t
                # forms no residual of its own
                self.controller.observe(np.asarray(x, dtype=float), float(t), np.asarray(u_sent_prev, dtype=float))
            self.controller.set_limits(v_max=cert.v_max, w_max=cert.w_max)
            if hasattr(self.controller, "set_stop_speeds"):  # a flyby controller: the speed itself
                d, v = cert.end_profile if cert.end_profile is not None else (None, None)
                self.controller.set_stop_speeds(cert.v_max, d, v)
            if cert.unverified:
                told = getattr(self.controller, "told_healthy", None)
                told = np.ones(self.vehicle.n_thrusters, dtype=bool) if told is None else np.array(told, dtype=bool)
                told[list(cert.unverified)] = False
                self.controller.set_health(told)
            self.controller.resume(np.asarray(x, dtype=float), float(t))
        except Exception as exc:  # noqa: BLE001 - a controller that cannot resume: stay held
            self.errors += 1
            self._hold_for_good(t, f"the controller could not resume: {type(exc).__name__}: {exc}")
            return False
        self.monitor.resume(t, cert.faults, rate_limit=cert.w_max)
        self.resumes.append(float(t))
        self.state = "nominal"
        self._label = "resume"
        self._event(t, "recovery_resume", "resume", {"v_max": cert.v_max, "w_max": cert.w_max, "faults": dict(cert.faults),
                                                     "resume": len(self.resumes)})
        return True

    def command(self, t: float, x, u_sent_prev, *, stepped: bool = False) -> np.ndarray:
        """The command while the monitor is latched: the fallback's, plus an excitation pulse
        while identifying. Feeds the controller's identification (unless it was stepped at this
        ``t``) and advances the states."""
        x = np.asarray(x, dtype=float)
        if self.state in ("nominal", "resume"):
            self._latched(t)
        if not stepped and u_sent_prev is not None and hasattr(self.controller, "observe"):
            try:
                self.controller.observe(x, float(t), np.asarray(u_sent_prev, dtype=float))
            except Exception:  # noqa: BLE001 - identification is best effort here; the hold is not
                self.errors += 1
        self._note_doubts()
        u = self.monitor.command(x)
        fb_phase = self.monitor.state
        if self.final:
            self._label = "hold" if fb_phase == "hold" else fb_phase
            return u
        if self.state == "hold":
            self._label = fb_phase
            if "bingo" in self.monitor.latched_reasons:
                self._hold_for_good(t, "bingo: the propellant left is the reserve for a stop and a hold")
                return u
            speed = float(np.linalg.norm(x[7:10])) if x.shape == (13,) and np.all(np.isfinite(x)) else math.inf
            if fb_phase == "hold" and speed < mg.RECOVERY_REST_SPEED_MPS:
                self.state = "identify"
                self._reset_identify()
                self._t_identify = float(t)
                self._event(t, "recovery_identify", "identify", {"estimate": self._estimate_key_dict(),
                                                                 "speed_mps": speed})
            else:
                return u
        if self.state == "identify":
            return self._identify(t, x, u)
        return u

    # ---- transitions --------------------------------------------------------------------------
    def _latched(self, t: float) -> None:
        self.state = "hold"
        self._pending = None
        self._doubted.clear()
        self._note_doubts()  # the beliefs at the latch, before this step's observe can change them
        trig = self.monitor.trigger
        self._event(t, "recovery_hold", "hold", {"trigger": None if trig is None else trig.reason,
                                                  "resumes_so_far": len(self.resumes)})
        if len(self.resumes) >= self.max_resumes:
            self._hold_for_good(t, f"resume limit: {len(self.resumes)} resumes already (at most {self.max_resumes})")
        elif trig is not None and trig.reason in mg.RECOVERY_NO_RESUME_REASONS:
            self._hold_for_good(t, f"{trig.reason}: never resumed")

    def _hold_for_good(self, t: float, why: str, figures: dict | None = None) -> None:
        self.final = True
        self.state = "hold"
        self._pending = None
        self._event(t, "recovery_held", "hold", dict(figures or {}, why=why))

    def _reset_identify(self) -> None:
        self._t_identify = math.nan
        self._pulsed: set[int] = set()
        self._verified: set[int] = set()  #: thrusters a pulse was sent to in this identification
        self._pulse: np.ndarray | None = None
        self._pulse_left = 0
        self._quiet_left = 0
        self._est_key = None
        self._t_est = math.nan
        self._despinning = False

    def _failed_now(self) -> set[int]:
        """Thrusters someone calls failed now: the identification (off, on or scaled), the
        controller's ``believed_failed``, the monitor's suspects."""
        out = {int(i) for i, e in self._estimate().items() if getattr(e, "kind", None) in ("off", "on", "scale")}
        try:
            out.update(int(j) for j in (getattr(self.controller, "believed_failed", ()) or ()))
        except Exception:  # noqa: BLE001
            self.errors += 1
        out.update(int(j) for j in self.monitor.suspected)
        return out

    def _note_doubts(self) -> None:
        """Remember every thruster called failed since the latch: one the identification later
        calls healthy is pulsed before a certificate counts on it (a dropped belief is not
        evidence: the table's four-failure flight once certified dead thruster 0 healthy after a
        partial step renamed it)."""
        self._doubted.update(j for j in self._failed_now() if 0 <= j < self.vehicle.n_thrusters)

    def _estimate(self) -> dict:
        est = getattr(self.controller, "estimator", None)
        if est is None:
            return {}
        try:
            return dict(est.estimate())
        except Exception:  # noqa: BLE001
            self.errors += 1
            return {}

    def _estimate_key_dict(self) -> dict:
        est = getattr(self.controller, "estimator", None)
        if est is None:
            return {}
        try:
            return {str(k): v for k, v in est.fault_estimate().items()}
        except Exception:  # noqa: BLE001
            self.errors += 1
            return {}

    def _needs_excitation(self) -> np.ndarray:
        n = self.vehicle.n_thrusters
        f = getattr(self.controller, "needs_excitation", None)
        if f is None:
            est = getattr(self.controller, "estimator", None)
            f = getattr(est, "needs_excitation", None)
        if f is None:
            return np.zeros(n, dtype=bool)
        try:
            m = np.asarray(f(), dtype=bool).reshape(-1)
        except Exception:  # noqa: BLE001
            self.errors += 1
            return np.zeros(n, dtype=bool)
        return m if m.shape == (n,) else np.zeros(n, dtype=bool)

    def _identify(self, t: float, x: np.ndarray, u_fb: np.ndarray) -> np.ndarray:
        self._label = "identify"
        key = tuple(sorted(self._estimate_key_dict().items()))
        if key != self._est_key:
            self._est_key, self._t_est = key, float(t)
        u = u_fb
        if self._pulse_left > 0:
            u = np.clip(u_fb + self._pulse, 0.0, self.vehicle.f_max)
            self._pulse_left -= 1
            if self._pulse_left == 0:
                self._quiet_left = mg.RECOVERY_QUIET_STEPS
            return u
        if self._quiet_left > 0:
            self._quiet_left -= 1
            return u
        want = [int(j) for j in np.flatnonzero(self._needs_excitation()) if int(j) not in self._pulsed]
        failed = self._failed_now()
        want += [j for j in sorted(self._doubted) if j not in failed and j not in self._pulsed and j not in want]
        waiting = False
        if want:
            far = self.monitor.world.clearance(x[0:3], self.vehicle.radius).distance >= mg.RECOVERY_EXCITE_CLEARANCE_M
            still = self._still(x)
            patient = t - self._t_identify < mg.RECOVERY_UNCANCELLED_WAIT_S
            for j in want:
                pulse = self._pulse_for(j) if far else None
                steps, extra = mg.RECOVERY_PULSE_STEPS, {}
                if pulse is None and far:
                    if not still and patient:
                        waiting = True  # an uncancelled pulse waits for the hold to settle
                        continue
                    got = self._uncancelled_pulse_for(j, x) if still else None
                    if got is not None:
                        pulse, extra = got
                        steps = 1
                self._pulsed.add(j)
                if pulse is None:
                    return u
                self._verified.add(j)
                self._pulse, self._pulse_left = pulse, steps - 1
                self._event(t, "recovery_excite", "identify", {"thruster": j, "pulse_N": float(pulse[j]),
                                                               "cancel": {str(i): float(v) for i, v in enumerate(pulse)
                                                                          if i != j and v > 1e-6}, **extra})
                if self._pulse_left == 0:
                    self._quiet_left = mg.RECOVERY_QUIET_STEPS
                return np.clip(u_fb + pulse, 0.0, self.vehicle.f_max)
        waited = t - self._t_identify
        w_lim = self._rate_limit()
        rate = float(np.linalg.norm(x[10:13]))
        if rate > w_lim and waited < mg.RECOVERY_IDENTIFY_TIMEOUT_S:
            ud = self._despin(x, w_lim)
            if ud is not None:
                if not self._despinning:
                    self._despinning = True
                    self._event(t, "recovery_despin", "identify", {"rate_radps": rate, "rate_limit_radps": w_lim,
                                                                   "blocked_axis": self._transfer_axis})
                return ud
            return u
        if waited >= mg.RECOVERY_IDENTIFY_TIMEOUT_S:
            self._hold_for_good(t, f"identification did not settle within {mg.RECOVERY_IDENTIFY_TIMEOUT_S:g} s",
                                {"estimate": dict(key)})
            return u
        if waited >= mg.RECOVERY_IDENTIFY_MIN_S and t - self._t_est >= mg.RECOVERY_STABLE_S and not waiting:
            self.state = "certify"
            self._label = "certify"
            cert = self.certify(t, x)
            self.certificates.append(cert)
            if cert.ok:
                self._pending = cert
                self._event(t, "recovery_certified", "certify", {"v_max": cert.v_max, "w_max": cert.w_max,
                                                                 "faults": dict(cert.faults), **cert.figures})
            else:
                self._hold_for_good(t, cert.reason, dict(cert.figures, faults=dict(cert.faults)))
        return u

    def _identified_masks(self) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """``(usable, stuck_on, stuck force)`` under the current estimate (the monitor's
        assumptions too: what it leaves out stays out)."""
        n = self.vehicle.n_thrusters
        usable = self.monitor.healthy_mask.copy()
        stuck = self.monitor.stuck_on_mask.copy()
        force = np.where(stuck, self.vehicle.f_max, 0.0)
        for i, e in self._estimate().items():
            i = int(i)
            if getattr(e, "kind", None) == "off":
                usable[i] = False
            elif getattr(e, "kind", None) == "on":
                usable[i] = False
                stuck[i] = True
                force[i] = min(float(e.value), float(self.vehicle.f_max[i])) if float(e.value) > 0 else float(self.vehicle.f_max[i])
        return usable & ~stuck, stuck, force if n else force

    def _rate_limit(self) -> float:
        """The body-rate limit a resume under the current estimate would get (see certify)."""
        usable, stuck, _ = self._identified_masks()
        cap = capability(self.vehicle, usable, stuck)
        alpha = cap.alpha if cap.alpha > 0 else cap.coupled_alpha
        if alpha <= 0:
            return self.w_max0
        return min(self.w_max0, math.sqrt(2.0 * mg.REACH_DECEL_FACTOR * alpha * mg.RECOVERY_RATE_STOP_RAD))

    def _despin(self, x: np.ndarray, w_lim: float) -> np.ndarray | None:
        """A despin command: the rate damped (``J w / RECOVERY_DESPIN_TIME_S``) with torque
        first and the velocity damped second (``m v / RECOVERY_DESPIN_VEL_TIME_S``, force rows
        weighted ``RECOVERY_DESPIN_FORCE_WEIGHT`` per N against 1/0.12 per N m), the coupled
        force this gives accepted. Where the fallback's hold cannot damp a rotation (no clean
        torque: its hold gives force first and spins the vehicle up) this brings the rate down to
        the resume limit at a few cm/s of drift. Only far from every body, inside the tube, slow
        and near the hold point; None otherwise (the fallback's command stands). A spin that no
        torque can stop (its axis blocked that way) is moved onto the other axes first
        (:meth:`_transfer_target`)."""
        mon, veh = self.monitor, self.vehicle
        r, v, w = x[0:3], x[7:10], x[10:13]
        if float(np.linalg.norm(v)) > mg.RECOVERY_DESPIN_MAX_SPEED_MPS:
            return None
        if mon.world.clearance(r, veh.radius).distance < mg.RECOVERY_EXCITE_CLEARANCE_M:
            return None
        if mon.keep_in is not None and float(mon.keep_in.violation(r)) > -mg.RECOVERY_LATERAL_ALLOWANCE_M:
            return None
        r_hold = mon.fallback.r_hold
        if r_hold is not None and float(np.linalg.norm(r - r_hold)) > mg.RECOVERY_DESPIN_MAX_DRIFT_M:
            return None
        usable, stuck, force = self._identified_masks()
        cols = np.flatnonzero(usable)
        if len(cols) == 0:
            return None
        M = np.asarray(veh.allocation, dtype=float)
        q = x[3:7] / np.linalg.norm(x[3:7])
        from qpmpc.rotation import quat_to_rot

        R = quat_to_rot(q)
        J = np.asarray(veh.inertia, dtype=float)
        F_B = R.T @ (-veh.mass * v / mg.RECOVERY_DESPIN_VEL_TIME_S)
        tau = -J @ w / mg.RECOVERY_DESPIN_TIME_S + np.cross(w, J @ w)
        transfer = self._transfer_target(w, J, usable, w_lim)
        self._transfer_axis = None if transfer is None else transfer[0]
        if transfer is not None:
            i, H_star = transfer
            tau = -(J @ w - H_star) / mg.RECOVERY_DESPIN_TIME_S + np.cross(w, J @ w)
            tau[i] = 0.0  # the blocked axis: its momentum goes through the gyroscopic term alone
        demand = np.r_[F_B, tau] - M[:, stuck] @ force[stuck]
        D = np.r_[np.full(3, mg.RECOVERY_DESPIN_FORCE_WEIGHT), np.full(3, 1.0 / 0.12)]
        # with the fallback's small pull toward low thrust: without it the least-squares answer is
        # not unique wherever two thrusters' wrenches cancel, and it fired such pairs for nothing
        # (linger campaign seed 77, row 42, 3 and 5 off: 4 + 6 and 9 + 11 at 0.2 N each, 0.9 N
        # of thrust for a minute while despinning)
        A = np.vstack([D[:, None] * M[:, cols], math.sqrt(_REG) * np.eye(cols.size)])
        sol = lsq_linear(A, np.r_[D * demand, np.zeros(cols.size)], bounds=(0.0, veh.f_max[cols]))
        if not sol.success:
            return None
        u = np.zeros(veh.n_thrusters)
        u[cols] = np.clip(sol.x, 0.0, veh.f_max[cols])
        return u

    def _transfer_target(self, w: np.ndarray, J: np.ndarray, usable: np.ndarray,
                         w_lim: float | None = None) -> tuple[int, np.ndarray] | None:
        """A spin about a body axis ``i`` whose stopping torque sign nothing gives (both
        thrusters of it dead: 8 and 11 for +x) cannot be damped by torque. Euler's equations
        still move it: ``dH_i/dt = tau_i + (H x J^-1 H)_i``, for a diagonal inertia
        ``H_j H_k (1/J_k - 1/J_j)``. The answer ``(i, H*)``: the body momentum to hold, the
        blocked axis's own plus ``J_jj`` and ``J_kk`` times ``RECOVERY_TRANSFER_RATE_RADPS`` on
        the other two axes, the signs whose gyroscopic term takes ``H_i`` toward zero fastest
        (ties to the present signs). Only when exactly one spinning axis is blocked, the other
        two have torque both ways, and the term is not negligible (``J_jj`` != ``J_kk``);
        until the blocked rate is below ``RECOVERY_TRANSFER_EXIT`` of the resume limit or
        changes sign, and only where the term would take ``H_i`` to zero within
        ``RECOVERY_IDENTIFY_TIMEOUT_S``. "Free" and "blocked" count torque with force allowed
        (:attr:`safety.reach.Capability.torque_support` of the ``usable`` thrusters: 0 off still
        gives +y torque, through 3 and its -x push): where the plain despin can stop the spin at
        all it is left to. ``w_lim``: the resume rate limit (:meth:`_rate_limit` when None).
        None otherwise (the plain despin)."""
        if w_lim is None:
            w_lim = self._rate_limit()
        sup = capability(self.vehicle, usable).torque_support  # +x, +y, +z, -x, -y, -z
        top = float(sup.max())
        if top <= 0.0:
            return None
        open_ = sup > mg.RECOVERY_BLOCKED_TORQUE_FRACTION * top
        # stopping w_i > 0 needs torque about -e_i (index i + 3), w_i < 0 about +e_i (index i)
        blocked = [i for i in range(3) if abs(w[i]) > mg.RECOVERY_TRANSFER_EXIT * w_lim
                   and not open_[i + 3 if w[i] > 0 else i]]
        if len(blocked) != 1:
            return None
        i = blocked[0]
        j, k = (i + 1) % 3, (i + 2) % 3
        if not (open_[[j, j + 3]].all() and open_[[k, k + 3]].all()):
            return None
        H = J @ w
        Jinv = np.linalg.inv(J)
        best, best_rate = None, 0.0
        for sj in (1.0, -1.0):
            for sk in (1.0, -1.0):
                Hs = H.copy()
                Hs[j] = sj * J[j, j] * mg.RECOVERY_TRANSFER_RATE_RADPS
                Hs[k] = sk * J[k, k] * mg.RECOVERY_TRANSFER_RATE_RADPS
                rate = -math.copysign(1.0, H[i]) * float(np.cross(Hs, Jinv @ Hs)[i])
                # ties to the signs the vehicle has now (no reversal of a transfer under way)
                rate_key = rate + 1e-12 * (sj * H[j] + sk * H[k])
                if rate_key > best_rate:
                    best, best_rate = Hs, rate_key
        if best is None or best_rate * mg.RECOVERY_IDENTIFY_TIMEOUT_S < abs(H[i]):
            return None  # it would not be done within the identification's time
        return i, best

    def _pulse_for(self, j: int) -> np.ndarray | None:
        """``RECOVERY_PULSE_N`` on thruster ``j`` plus the thrust of the others (believed
        healthy, at most half their force) that cancels its wrench exactly with the least thrust
        (an LP); None when it cannot be cancelled."""
        return cancelled_pulse(self.vehicle.allocation, self._pulse_usable(), j, mg.RECOVERY_PULSE_N,
                               0.5 * self.vehicle.f_max)

    def _pulse_usable(self) -> np.ndarray:
        """Thrusters a pulse's cancel may use: the monitor's healthy ones less what the estimate
        calls off or on."""
        usable = self.monitor.healthy_mask.copy()
        for i, e in self._estimate().items():
            if getattr(e, "kind", None) in ("off", "on"):
                usable[int(i)] = False
        return usable

    def _still(self, x: np.ndarray) -> bool:
        """Near rest: slower than ``RECOVERY_UNCANCELLED_MAX_SPEED_MPS`` and turning slower than
        ``RECOVERY_UNCANCELLED_MAX_RATE_RADPS`` (an uncancelled pulse is only given from here)."""
        return bool(np.all(np.isfinite(x))
                    and float(np.linalg.norm(x[7:10])) < mg.RECOVERY_UNCANCELLED_MAX_SPEED_MPS
                    and float(np.linalg.norm(x[10:13])) < mg.RECOVERY_UNCANCELLED_MAX_RATE_RADPS)

    def _uncancelled_pulse_for(self, j: int, x: np.ndarray) -> tuple[np.ndarray, dict] | None:
        """For a thruster whose wrench the believed-healthy others cannot cancel exactly:
        ``RECOVERY_UNCANCELLED_PULSE_N`` on ``j`` for one step, plus the others' least-squares
        answer (at most half their force, with the fallback's pull toward low thrust) to the
        opposite of its wrench, and the figures of what is left (the disturbance the hold then
        takes out: ``residual_dv_mps``, ``residual_dw_radps`` over the step). None when even
        that is not possible (no force at all on ``j``, a non-finite answer) or when the
        disturbance would exceed twice the pulse's own (then the cancel made it worse)."""
        veh = self.vehicle
        if not (0 <= j < veh.n_thrusters) or float(veh.f_max[j]) <= 0.0:
            return None
        usable = self._pulse_usable()
        usable[j] = False
        M = np.asarray(veh.allocation, dtype=float)
        f = min(mg.RECOVERY_UNCANCELLED_PULSE_N, float(veh.f_max[j]))
        w_j = M[:, j] * f
        D = np.r_[np.ones(3), np.full(3, 1.0 / 0.12)]  # N against N m through a 0.12 m arm
        p = np.zeros(veh.n_thrusters)
        p[j] = f
        cols = np.flatnonzero(usable)
        if cols.size:
            A = np.vstack([D[:, None] * M[:, cols], math.sqrt(_REG) * np.eye(cols.size)])
            sol = lsq_linear(A, np.r_[-D * w_j, np.zeros(cols.size)], bounds=(0.0, 0.5 * veh.f_max[cols]))
            if sol.success and np.all(np.isfinite(sol.x)):
                c = np.clip(sol.x, 0.0, 0.5 * veh.f_max[cols])
                p[cols] = np.where(c >= 1e-4, c, 0.0)  # the regularized answer's dust is not a command
        net = M @ p
        if not np.all(np.isfinite(net)) or float(np.linalg.norm(D * net)) > 2.0 * float(np.linalg.norm(D * w_j)):
            return None
        dt = float(self.dt)
        J = np.asarray(veh.inertia, dtype=float)
        dv = float(np.linalg.norm(net[0:3])) * dt / float(veh.mass)
        dw = float(np.linalg.norm(np.linalg.solve(J, net[3:6]))) * dt
        return p, {"uncancelled": True, "residual_dv_mps": dv, "residual_dw_radps": dw}

    # ---- certification ------------------------------------------------------------------------
    def certify(self, t: float, x) -> Certificate:
        """Judge the identified vehicle (module notes); never raises."""
        try:
            return self._certify(t, np.asarray(x, dtype=float))
        except Exception as exc:  # noqa: BLE001 - a certification that fails to run does not certify
            self.errors += 1
            return Certificate(False, f"certification raised {type(exc).__name__}: {exc}")

    def _certify(self, t: float, x: np.ndarray) -> Certificate:
        mon, veh = self.monitor, self.vehicle
        n = veh.n_thrusters
        fig: dict = {}
        if len(self.resumes) >= self.max_resumes:
            return Certificate(False, f"resume limit ({self.max_resumes})")
        if "bingo" in mon.latched_reasons:
            return Certificate(False, "bingo: the propellant left is the reserve for a stop and a hold")
        if not hasattr(self.controller, "resume") or not hasattr(self.controller, "set_limits"):
            return Certificate(False, "the controller cannot resume (no resume/set_limits)")
        if x.shape != (13,) or not np.all(np.isfinite(x)):
            return Certificate(False, "no usable state")
        speed = float(np.linalg.norm(x[7:10]))
        rate = float(np.linalg.norm(x[10:13]))
        fig["speed_mps"], fig["rate_radps"] = speed, rate
        if speed >= mg.RECOVERY_RESUME_SPEED_MPS:
            return Certificate(False, f"not at rest ({speed:.3g} m/s)", figures=fig)
        if mon.keep_in is not None:
            tv = float(mon.keep_in.violation(x[0:3]))
            fig["tube_violation_m"] = tv
            if tv > 0.0:
                return Certificate(False, f"outside the keep-in tube by {tv:.3g} m", figures=fig)
        # the identified vehicle
        est = self._estimate()
        faults: dict[str, str] = {}
        healthy = mon.base_healthy
        stuck = np.zeros(n, dtype=bool)
        for j, e in est.items():
            j = int(j)
            if e.kind == "off":
                faults[str(j)] = "off"
                healthy[j] = False
            elif e.kind == "on":
                faults[str(j)] = "on"
                healthy[j] = False
                stuck[j] = True
            elif e.kind == "scale":
                faults[str(j)] = f"scale:{float(e.value):.3g}"
                if float(e.value) < mg.RECOVERY_SCALE_AS_OFF:
                    healthy[j] = False
        for j in getattr(self.controller, "believed_failed", ()) or ():
            healthy[int(j)] = False  # the controller plans without them (told, or inferred and latched)
        unverified = tuple(sorted(self._doubted - self._failed_now() - self._verified))
        for j in unverified:
            faults[str(j)] = "off"
            healthy[j] = False
        if unverified:
            fig["unverified_off"] = list(unverified)
        for j, kind in mon.suspected.items():
            if kind == "on" and not stuck[j]:
                return Certificate(False, f"disagreement: the monitor suspects thruster {j} stuck on, the identification "
                                   f"does not ({faults or 'healthy'})", faults=faults, figures=fig)
            if kind == "off":
                healthy[j] = False
        fig["healthy"] = [int(i) for i in np.flatnonzero(healthy)]
        fig["stuck_on"] = [int(i) for i in np.flatnonzero(stuck)]
        cap = capability(veh, healthy, stuck)
        if not cap.equilibrium:
            return Certificate(False, "no equilibrium: the healthy thrusters cannot cancel the stuck-on wrench",
                               faults=faults, figures=fig)
        if not all(can_stop(veh, healthy, stuck, 0.1 * d) for d in _DIRS):
            return Certificate(False, "cannot stop in every direction (turns allowed)", faults=faults, figures=fig)
        # degraded limits
        alpha = cap.alpha if cap.alpha > 0 else cap.coupled_alpha
        if alpha <= 0:
            return Certificate(False, "no torque of both signs about every axis: the attitude cannot be controlled",
                               faults=faults, figures=fig)
        w_max = min(self.w_max0, math.sqrt(2.0 * mg.REACH_DECEL_FACTOR * alpha * mg.RECOVERY_RATE_STOP_RAD))
        if rate > w_max:
            return Certificate(False, f"turning at {rate:.3g} rad/s, above the rate limit {w_max:.3g} rad/s",
                               faults=faults, figures=fig)
        models = stop_models(veh, healthy, stuck, rate=w_max)
        if models is None:
            return Certificate(False, "no stop in some direction (stop model)", faults=faults, figures=fig)
        room = float(np.min(mon.keep_in.radii)) if mon.keep_in is not None else 1.0
        room = room - mg.STOP_INSIDE_M - mg.RECOVERY_LATERAL_ALLOWANCE_M
        latency = self.dt + mg.REACH_EXTRA_LATENCY_S
        v_stop = min(m.speed_for(room, latency) for m in models)
        v_max = min(self.v_max0, v_stop)
        # the end approach: the speed whose stop fits the distance left, out to where the
        # velocity box (sqrt(3) v_max at most along a diagonal) is the tighter limit; spaced
        # quadratically (the speed grows like a square root of the distance near the end)
        far = max(m.distance(math.sqrt(3.0) * v_max, latency) for m in models)
        dist = far * np.linspace(0.0, 1.0, mg.RECOVERY_END_PROFILE_POINTS) ** 2
        end_profile = (dist, np.array([min(m.speed_for(float(r), latency) for m in models) for r in dist]))
        fig["end_profile_m"] = far
        fig.update({"stop_room_m": room, "v_stop_mps": v_stop, "stop_strategies": sorted({m.strategy for m in models}),
                    "turn_alpha_radps2": alpha})
        if v_max < mg.RECOVERY_MIN_SPEED_MPS:
            return Certificate(False, f"the degraded speed limit {v_max:.3g} m/s is below {mg.RECOVERY_MIN_SPEED_MPS:g} m/s",
                               v_max, w_max, faults, fig)
        # propellant: the vehicle's own estimate
        route = route_impulse(veh, self.mission.points, x[0:3], v_max, w_max, healthy, stuck)
        # what the vehicle has really been burning: its own mean thrust so far, over the time the
        # rest takes (a degraded vehicle's attitude and coupling corrections burn all along)
        elapsed = t - mon.t_first if mon.t_first is not None else 0.0
        rate = mon.impulse_used_est_Ns / elapsed if elapsed > 0 else 0.0
        measured = rate * route["time_s"]
        # a flow the tank gauge measures and no identified fault explains (an opposite pair stuck
        # on has no signature in the motion; safety/tank.py) burns through the rest of the route
        leak = mon.leak_N + mon.leak_accepted_N
        need_Ns = max(route["impulse_Ns"] + leak * route["time_s"], measured)
        fig.update({"route_impulse_Ns": need_Ns, "route_model_Ns": route["impulse_Ns"], "route_measured_Ns": measured,
                    "mean_thrust_N": rate, "leak_N": leak, "route_time_s": route["time_s"], "route_legs": route["legs"],
                    "route_length_m": route["length_m"]})
        left = mon.propellant_left_kg
        if left is not None:
            reserve = propellant_reserve_kg(veh, healthy, stuck, v_max, leak_N=leak)
            need = need_Ns / (veh.isp * G0)
            fig.update({"propellant_left_est_kg": left, "reserve_kg": reserve, "route_propellant_kg": need})
            if not left - reserve >= need:
                return Certificate(False, f"propellant: {left:.4g} kg left (estimate), the rest of the route needs "
                                   f"{need:.4g} kg plus a {reserve:.4g} kg reserve", v_max, w_max, faults, fig)
        return Certificate(True, "certified", float(v_max), float(w_max), faults, fig, unverified, end_profile)
