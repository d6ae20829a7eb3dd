r"""Stop-and-hold: the fallback controller the monitor hands over to. No MPC, no OSQP.

Each step computes a desired body wrench and allocates it over the healthy thrusters.

Phases (from :meth:`StopAndHold.reset` on):

``turn``  when braking in the current attitude is weak and a turn is shorter
          (:func:`safety.reach.braking` with ``axis_turns``; turns are planned only about axes
          with *clean* torque, i.e. of both signs at zero net force): the rate follows the
          profile the braking plan assumed, :math:`\omega_d = -\hat\theta \min(\omega_{max},
          \sqrt{2 \cdot 0.8\, \alpha |\theta|}, |\theta| / (3 \Delta t))` (``omega_max =
          FALLBACK_MAX_RATE_RADPS``, ``alpha`` the plan's angular acceleration), with
          :math:`\tau = J (\omega_d - \omega) / (2 \Delta t) + \omega \times J \omega`, zero
          force, torque prioritised; done within ``TURN_DONE_RAD`` and ``TURN_DONE_RATE_RADPS``.
          A turn whose error fell by less than ``TURN_STALL_RAD`` over ``GUARD_STALL_STEPS``
          steps (its torque is not there) is planned anew with the health known then, at most
          ``MAX_TURN_STALLS`` times, then the brake takes over (``turn_stalls``).
``brake`` force :math:`F = -m \min(a, |v|/\Delta t)\, \hat v` with ``a`` the larger of the LP
          deceleration along the current body direction and the best one (saturating; the
          ``|v|/dt`` cap makes the last step dead-beat instead of chattering).
``hold``  entered at ``|v| < HOLD_SPEED_MPS``: the position is latched; if it is closer to a body
          than ``FALLBACK_STANDOFF_M`` (needs a world) it is first moved out along the outward
          normal of the nearest body. Then
          :math:`F = m k_d (\mathrm{sat}_{v_a}(-\tfrac{k_p}{k_d} e_r) - v)` (a PD law in S whose
          approach speed is capped at ``FALLBACK_APPROACH_SPEED_MPS``). Without torque-free
          force along every body direction the approach is capped at ``HOLD_SPEED_MPS``, a
          back-away follows the way out only, and once the speed exceeds ``HOLD_PUMP_FACTOR``
          times the hold speed the hold damps the velocity only (``hold_pumps``): the PD given
          along the directions left, which turn with the body, can pump the speed up. Damping
          only, it asks at least ``HOLD_CREEP_FACTOR`` times ``FORCED_MIN_N`` against the
          velocity (dead-beat capped), so no drift is left at the deadband's edge. A hold that
          drifts at or above the hold speed asking for more than ``FORCED_MIN_N`` and commands no
          thrust at all for ``HOLD_STALL_STEPS`` steps (nothing pushes along the demand in this
          attitude, and the body does not turn) brakes anew, with the turns the braking model
          plans, and latches a new hold where it stops (``hold_rebrakes``, at most
          ``MAX_HOLD_REBRAKES`` per reset).

Attitude, in every phase: :math:`\tau = J(-k_q\, \delta\theta - k_\omega \omega) + \omega \times
J\omega` (``delta theta`` the body-frame rotation vector from the latched or turned attitude)
when clean torque exists about every axis; otherwise rate damping only,
:math:`\tau = -k_\omega J \omega`, and only when the allocated torque removes rotational energy
(a PD law with one-sided torques pumps a rotation up).

Allocation in two stages. (1) The force demand alone is fitted with the torque rows weighted 100
times (``_PRIORITY``): the closest force the thrusters give *without* torque. (2) That force and
the attitude torque are fitted with the force rows weighted 100 times (force prioritised over
torque when both cannot be met). Only when less than half of a demand above ``FORCED_MIN_N`` can
be given torque-free (coupled thrusters after failures) and no clean turn helps is the raw
demand fitted with force priority, accepting the rotation it causes: stopping the translation
comes first. Each fit is non-negative least squares (``scipy.optimize.nnls``) over the healthy
columns with a small regularization toward low thrust, and bounded least squares
(``scipy.optimize.lsq_linear``) when the NNLS solution exceeds ``f_max``; the stuck-on
thrusters' wrench is subtracted from the demand first. The command is clipped to
``[0, f_max]``, non-healthy thrusters are set to 0, and a malformed or non-finite state (or
any internal error) gives the zero command.

Coupled turns (no straight brake and no clean turn helps, or the force-priority brake stalled;
never with a thruster assumed stuck on): with torque of both signs about all three axes, one turn
about any axis, pointing the push direction and flown at the rate cap that
:meth:`StopAndHold._coupled_push` chooses with the turn's own pushes (``COUPLED_RATES_RADPS``),
aimed at the velocity they will leave; a turn that starts above ``COUPLED_REAIM_SPEED_MPS`` is
re-aimed at the velocity every step while it stays above (never again once below), asking
for braking force at the low weight there (below it, the force its couples give is mostly across
the slow velocity and turns it with the body, so it is asked for only once the body faces the
velocity: where the brake's torque-free fit gives at least ``TORQUE_FREE_FIT`` of its
demand, over the turn's last ``COUPLED_SLOW_PUSH_END_RAD``). With it about two principal axes only (e.g. 3, 8,
9, 11 off), an **axis-pair turn** (:func:`safety.reach.axis_pair_turn`), only after a stalled brake: a leg
about the first axis, then one about the second, re-aimed at the velocity every step (its own
spin-up moves it), each capped at ``FALLBACK_PAIR_MAX_RATE_RADPS`` and planned with the pushes
the coupled legs make (:func:`safety.reach.pair_turn_pushes`); about the third axis only the
rate is damped and neither its error nor its rate holds the turn up, and no braking force is
asked for (the
few pushes there are mostly across the velocity and turned it with the body). A coupled turn
that does not converge in ``COUPLED_TURN_TIME_FACTOR`` times its model time (plus
``COUPLED_TURN_EXTRA_STEPS``) gives way to the brake, and one during which the speed falls under
``HOLD_SPEED_MPS`` ends there (its purpose, a push against the velocity, is met) and the hold is
latched; one during which a thruster is named off
starts the fallback anew (the turn may have needed it).

A spin along the velocity: a brake with nothing pushing against the velocity, the body spinning
faster than ``PRECESS_MIN_RATE_RADPS`` about an axis within ``PRECESS_DONE_RAD`` of it, tilts the
angular momentum away from the velocity with clean torque first (``precessions``): the velocity
is fixed in a body spinning about it, and the pushes there average to nothing.

Runaway guard: when the speed rose on each of the last ``GUARD_STEPS`` steps while braking or
turning (or above 1.5 x the hold's approach cap), or braking stalled (``GUARD_STALL_STEPS`` brake
steps with less than ``GUARD_STALL_DECEL_MPS2`` of deceleration), the thrusters left out only on
suspicion of being off (``relax_mask`` of :meth:`StopAndHold.set_health`) are put back in use,
stuck-on ones stay out, and braking starts anew (``guard_trips``). A stalled force-priority
brake looks for a coupled (or axis-pair) turn first; when that search found none, the next stall
goes on to the relaxing (with nothing to relax, the search is made again at each stall). Before
that, a stalled brake whose commands were not delivered (the velocity change they should have
made did not come) sets the thrusters it commanded aside as dead (``dead``, ``dead_trips``):
thrusters that failed off before the controller or the monitor named them.

Cost: one LP per braking step (~1 ms); the first step, and a re-planned turn (at most
``MAX_REPLANS``), search turns about the clean axes: up to ~50 LPs (~70 ms) after failures.
"""

from __future__ import annotations

import math

import numpy as np
from scipy.optimize import lsq_linear, nnls

from qpmpc.rotation import quat_error, quat_exp, quat_mul, quat_to_rot
from qpmpc.vehicle import Vehicle

from . import margins
from .reach import _F_SCALE, _PRIORITY, _REG, _TAU_SCALE  # the allocation weights (shared with torque_byproduct)
from .reach import (_any_normal, braking, capability, health_masks, max_deceleration, shortest_arm, torque_byproduct,
                    turn_time)

HOLD_SPEED_MPS = 0.01  #: [m/s] speed under which braking ends and the hold point is latched
TURN_DONE_RAD = 0.05  #: [rad] attitude error that ends the turn phase
TURN_DONE_RATE_RADPS = 0.03  #: [rad/s] body rate that ends the turn phase
TURN_ALPHA_FRACTION = 0.8  #: of the plan's angular acceleration the turn's deceleration profile uses
FORCED_MIN_N = 0.02  #: [N] smallest unmet force demand for which a rotation is accepted to give it
MAX_REPLANS = 5  #: turns re-planned at most while braking (when nothing pushes against v any more)
GUARD_STEPS = 10  #: steps of rising speed under the fallback that trip the runaway guard
GUARD_RISE_MPS2 = 0.002  #: [m/s^2] smallest acceleration away that counts as rising
#: braking that has stalled also trips the guard: over this many steps of the brake phase the
#: speed fell by less than GUARD_STALL_DECEL_MPS2 (a healthy brake is ~0.1 m/s^2, the weakest
#: certified one ~0.1 too; a vehicle left with too few thrusters by a wrong estimate coasts)
GUARD_STALL_STEPS = 30
GUARD_STALL_DECEL_MPS2 = 0.005
#: a stalled brake with nothing left to put back: the thrusters it commanded on average above
#: this force [N] over the stalled window gave nothing and are set aside as dead (at most
#: DEAD_TRIPS times); a thruster that failed off before anyone could tell (the controller and
#: the monitor's isolator had not named it) otherwise kept the brake commanding it, and the
#: vehicle coasted at 0.25 m/s for 40 s, 5 m out of the tube (campaign draw 130 of seed 2026)
DEAD_MIN_N = 0.05
DEAD_TRIPS = 3
DEAD_DELIVERED = 0.3  #: of the commanded velocity change, what a working brake delivers at least
#: a coupled turn (no clean turn, no straight brake: see _start) that has not converged after this
#: many times the braking model's turn time, plus COUPLED_TURN_EXTRA_STEPS, is given up for the
#: force-priority brake
COUPLED_TURN_TIME_FACTOR = 2.0
COUPLED_TURN_EXTRA_STEPS = 50
#: of the best zero-torque deceleration, what a direction a coupled turn may point against the
#: velocity has at least (the turn's own pushes choose among them: StopAndHold._coupled_push)
COUPLED_PUSH_FRACTION = 0.5
#: [rad/s] the rate caps a coupled turn chooses from (with its push direction): its pushes grow
#: with its rate, so a slow vehicle turns slowly
COUPLED_RATES_RADPS = (0.5, 0.35, 0.25, 0.15, 0.1, 0.06, 0.04)
COUPLED_AIM_PASSES = 3  #: fixed-point passes aiming a coupled turn where its pushes will have moved the velocity
#: [s] a coupled turn's plan charges the speed its push will not meet after it this long of coasting
COUPLED_MISS_S = 10.0
#: [m/s] above this a coupled turn's target follows the velocity and the turn asks for braking force
COUPLED_REAIM_SPEED_MPS = 0.1
#: of a force demand, what the torque-free fit (the allocation's stage 1) must give along it for
#: the demand to count as given without torque: below it the brake turns or accepts a rotation;
#: under COUPLED_REAIM_SPEED_MPS a coupled turn asks for braking force only at or above it
TORQUE_FREE_FIT = 0.5
COUPLED_SLOW_PUSH_END_RAD = 0.3  #: [rad] and only over the turn's last this much (see StopAndHold._step)
#: a coupled turn ends when the speed exceeds this factor of its speed at the start (of the larger
#: of that and the speed its own planned pushes take it to, for a turn started under
#: COUPLED_REAIM_SPEED_MPS: StopAndHold._begin_coupled), plus the slack
COUPLED_SPEED_GROWTH = 1.25
COUPLED_SPEED_SLACK_MPS = 0.02
MAX_COUPLED_TURNS = 5  #: coupled turns at most per reset (each after a stalled force-priority brake)
#: a turn about clean axes whose attitude error fell by less than this [rad] over GUARD_STALL_STEPS
#: steps (while still more than 2 TURN_DONE_RAD from its target) makes no progress: it is planned
#: anew with the health known now, at most MAX_TURN_STALLS times per reset, then the brake takes over
TURN_STALL_RAD = 0.1
MAX_TURN_STALLS = 2
#: [m] a hold without torque-free force along every direction moves to a backed-away hold point
#: until this close to it, and then damps the velocity only (see the hold in StopAndHold._step)
BACKED_AWAY_DONE_M = 0.05
#: a hold without torque-free force along every direction that exceeds this factor of the hold
#: speed damps the velocity only from then on (see the hold in StopAndHold._step)
HOLD_PUMP_FACTOR = 1.5
#: a hold that damps the velocity only asks at least this factor of FORCED_MIN_N against the
#: velocity while the speed is larger than that force's velocity change in one step (~0.2 mm/s)
HOLD_CREEP_FACTOR = 1.05
#: a hold that drifted at or above HOLD_SPEED_MPS on each of the last HOLD_STALL_STEPS steps while
#: it asked for more than FORCED_MIN_N and commanded less than HOLD_NO_PUSH_N of thrust in all is
#: not holding: nothing pushes there in this attitude, and it does not turn (draw 386 of
#: the recovery campaign, 2, 3, 6, 10 off: 0.0129 m/s with no thrust at all for 1000 s). It brakes
#: anew from there (``hold_rebrakes``: the braking model plans its turns), at most
#: MAX_HOLD_REBRAKES times per reset
HOLD_STALL_STEPS = 100
HOLD_NO_PUSH_N = 0.005
MAX_HOLD_REBRAKES = 3
#: a brake with nothing to push against the velocity, the body spinning faster than this [rad/s]
#: about an axis within PRECESS_DONE_RAD of the velocity, tilts the spin with clean torque first
PRECESS_MIN_RATE_RADPS = 0.2
PRECESS_DONE_RAD = math.radians(35.0)


def _byproduct_along(byp: np.ndarray, axis: np.ndarray) -> np.ndarray | None:
    """The body force [N per N m] that comes with torque about the body ``axis``, from the
    per-principal-axis table of :func:`safety.reach.torque_byproduct` (weighted by the axis'
    components); ``None`` when some needed sign of torque is not there."""
    out = np.zeros(3)
    for i in range(3):
        c = float(axis[i])
        if abs(c) < 1e-9:
            continue
        row = byp[i if c > 0 else i + 3]
        if not np.all(np.isfinite(row)):
            return None
        out += abs(c) * row
    return out


def _has_coupled_turn(cap) -> bool:
    """A turn with coupled thrusters exists: torque of both signs about every axis, or about two
    principal axes (an axis-pair turn), and some zero-torque force to brake with after it."""
    return cap.best[1] > 0 and (cap.coupled_alpha > 0 or len(cap.torque_axes) == 2)


class StopAndHold:
    """Brake to rest, then hold position and attitude, over the healthy thrusters only.

    Args:
        vehicle: the vehicle (allocation matrix, mass, inertia, ``f_max``).
        dt: control period [s].
        healthy_mask: ``(n,)`` booleans, False for thrusters known or suspected failed
            (``None``: all healthy).
        stuck_on_mask: ``(n,)`` booleans, True for thrusters stuck at full thrust (their wrench
            is compensated); ``None``: none.
        world: an object with ``clearance(p, radius)`` and ``normal(p, radius)`` (a
            :class:`safety.world.FclWorld`) to back away from close bodies; ``None``: no back-away.
        standoff: hold no closer than this sphere clearance [m].
        translation_bandwidth: [rad/s] natural frequency of the hold PD (critically damped).
        attitude_bandwidth: [rad/s] natural frequency of the attitude PD (critically damped).
    """

    def __init__(self, vehicle: Vehicle, dt: float, healthy_mask=None, *, stuck_on_mask=None, world=None,
                 standoff: float = margins.FALLBACK_STANDOFF_M, translation_bandwidth: float = 0.3,
                 attitude_bandwidth: float = 0.8):
        if not isinstance(vehicle, Vehicle):
            raise TypeError(f"vehicle: expected a qpmpc Vehicle, got {type(vehicle).__name__}")
        if not (isinstance(dt, (int, float)) and math.isfinite(dt) and dt > 0):
            raise ValueError(f"dt: must be a finite number > 0 [s], got {dt!r}")
        for name, val in (("standoff", standoff), ("translation_bandwidth", translation_bandwidth),
                          ("attitude_bandwidth", attitude_bandwidth)):
            if not (math.isfinite(val) and val >= 0 and (val > 0 or name == "standoff")):
                raise ValueError(f"{name}: must be a finite number > 0, got {val!r}")
        self.vehicle = vehicle
        self.dt = float(dt)
        self.world = world
        self.standoff = float(standoff)
        w_t, w_a = float(translation_bandwidth), float(attitude_bandwidth)
        self.kp, self.kd = w_t * w_t, 2.0 * w_t
        self.kq, self.kw = w_a * w_a, 2.0 * w_a
        self.J = np.array(vehicle.inertia, dtype=float)
        self.M = np.array(vehicle.allocation, dtype=float)
        self.f_max = vehicle.f_max
        self.errors = 0  #: steps that raised inside (their command was zero)
        self.guard_trips = 0  #: times the runaway guard put suspected-off thrusters back in use
        self.dead = np.zeros(vehicle.n_thrusters, dtype=bool)  #: set aside by a stalled brake (kept)
        self.dead_trips = 0  #: times a stalled brake set commanded thrusters aside
        self.turn_stalls = 0  #: clean turns that made no progress and were planned anew (or braked)
        self.hold_pumps = 0  #: holds without torque-free force everywhere that sped up and then damped only
        self.hold_rebrakes = 0  #: holds that did not hold (HOLD_STALL_STEPS) and braked anew
        self.precessions = 0  #: brake steps that tilted a spin about the velocity (see _precess)
        self._cmd_window: list[np.ndarray] = []
        self.phase, self._coupled = "idle", False  # (reset() below sets every reference)
        self.healthy = np.ones(vehicle.n_thrusters, dtype=bool)
        self.stuck_on = np.zeros(vehicle.n_thrusters, dtype=bool)
        self.set_health(healthy_mask, stuck_on_mask)
        self.reset()

    # ---- configuration --------------------------------------------------------------------------
    def set_health(self, healthy_mask=None, stuck_on_mask=None, *, relax_mask=None) -> None:
        """Change which thrusters may be used (e.g. when the monitor isolates a new failure).

        ``relax_mask``: thrusters left out on *suspicion* of being off (not known failed); the
        runaway guard may put them back in use (``None``: none).

        Raises:
            ValueError: a mask of the wrong length.
        """
        h, s = health_masks(self.vehicle, healthy_mask, stuck_on_mask)
        _, r = health_masks(self.vehicle, None, relax_mask)
        h = h & ~self.dead  # what a stalled brake showed gives nothing stays aside
        changed = not np.array_equal(h, self.healthy) or not np.array_equal(s, self.stuck_on)
        self.healthy, self.stuck_on = h, s
        self._relax = r & ~h & ~s
        self._cols = np.flatnonzero(h)
        self._stuck_wrench = self.M[:, s] @ self.f_max[s]
        if s.any() and self._coupled and self.phase == "turn":
            # a thruster stuck on was named during a coupled turn (the turn was planned without
            # its wrench): end the turn, brake with the compensation
            self.phase = "brake"
            self._coupled = False
            self._pair_next, self._pair_free = None, None
            self.coupled_aborts += 1
        elif changed and self._coupled and self.phase == "turn":
            # a thruster named off during a coupled turn: the turn it planned may need it (a
            # turn about all three axes becomes one about two, which it never finishes: campaign
            # seed 2027, row 984): start anew with what is left
            self.phase = "idle"
            self._coupled = False
            self._pair_next, self._pair_free = None, None
        if changed:
            self._no_coupled = False  # (what the thrusters left allow is looked for anew)
        self._speeds: list[float] = []
        self._brake_speeds: list[float] = []
        self._cmd_window = []

    def reset(self) -> None:
        """Forget the latched references: the next :meth:`step` starts braking anew."""
        self.phase = "idle"
        self.q_ref: np.ndarray | None = None
        self.r_hold: np.ndarray | None = None
        self.backed_away_m = 0.0
        self._back_dir = np.zeros(3)
        self._back_steps = 0  # > 0: moving to a backed-away hold point, at most this many more steps
        self._damp_only = False  # this hold damps the velocity only (it pumped: see the hold in _step)
        self._hold_unmet: list[bool] = []  # the hold's recent steps: drifting, asking, no thrust (HOLD_STALL_STEPS)
        self._hold_asks = False  # this step is the hold's, at or above the hold speed, asking > FORCED_MIN_N
        self._rebrakes = 0  # holds braked anew since this reset
        self.steps = 0
        self.forced_steps = 0  #: steps whose force needed torque (a rotation was accepted)
        self._replans = 0
        self._turn_alpha = 0.0
        self.coupled_turns = 0  #: turns made with coupled thrusters (no clean turn could help)
        self._coupled = False  # the current turn is one of them
        self.coupled_timeouts = 0  #: coupled turns given up (not converged in time)
        self.coupled_aborts = 0  #: coupled turns ended because their force kept raising the speed
        self.coupled_rests = 0  #: coupled turns ended because the vehicle came to rest during them
        self._stalls = 0  # clean turns without progress since this reset
        self._turn_errs: list[float] = []  # the current clean turn's recent attitude errors [rad]
        self._want_coupled = False
        self._no_coupled = False  # a stalled brake's coupled turn was looked for and none was found
        self._forced_at_stall = -1
        self._coupled_dir = np.zeros(3)
        self._coupled_rate = margins.FALLBACK_MAX_RATE_RADPS  # the current coupled turn's rate cap
        self._reaim = False  # the current coupled turn follows the velocity (it started fast, and is still)
        self._coupled_speed_ref = 0.0  # [m/s] what the coupled turn's speed guard counts from
        self._turn_steps = 0
        self._turn_limit = 0
        self._pair_next: tuple | None = None  # the second leg (axis, angle, alpha) of an axis-pair turn
        self._pair_free: int | None = None  # an axis-pair turn's third axis (set while one is flown)
        self._leg_axis: np.ndarray | None = None  # the second leg's body axis (set from its start on)

    # ---- control ----------------------------------------------------------------------------------
    def step(self, x) -> np.ndarray:
        """The thruster command ``(n,)`` [N] for state ``x`` (13: r, q B->S scalar last, v in S,
        w in B). Always finite, in ``[0, f_max]``, 0 on non-healthy thrusters; the zero command
        when ``x`` is malformed or non-finite."""
        n = self.vehicle.n_thrusters
        try:
            x = np.asarray(x, dtype=float)
        except (TypeError, ValueError):
            return np.zeros(n)
        if x.shape != (13,) or not np.all(np.isfinite(x)):
            return np.zeros(n)
        qn = float(np.linalg.norm(x[3:7]))
        if not qn > 1e-6:
            return np.zeros(n)
        try:
            self._guard(float(np.linalg.norm(x[7:10])))
            u = self._step(x, x[3:7] / qn)
        except Exception:  # noqa: BLE001 - the last line of defence returns a command, always
            self.errors += 1
            u = np.zeros(n)
        u = np.where(np.isfinite(u), u, 0.0)
        u = np.clip(u, 0.0, self.f_max)
        u[~self.healthy] = 0.0
        if self.phase == "hold":  # did the hold's demand get any thrust? (_hold_stalled)
            self._hold_unmet.append(self._hold_asks and not float(np.sum(u)) > HOLD_NO_PUSH_N)
            if len(self._hold_unmet) > HOLD_STALL_STEPS:
                self._hold_unmet.pop(0)
        if self.phase == "brake":  # what this command should do to the velocity (S), for the stall test
            R = quat_to_rot(x[3:7] / qn)
            dv = R @ (self.M[:3] @ u + self._stuck_wrench[:3]) * (self.dt / self.vehicle.mass)
            self._cmd_window.append((u.copy(), dv, x[7:10].copy()))
            if len(self._cmd_window) > GUARD_STALL_STEPS + 1:
                self._cmd_window.pop(0)
        else:
            self._cmd_window.clear()
        return u

    def _guard(self, speed: float) -> None:
        """Runaway guard: the speed rose on each of the last ``GUARD_STEPS`` steps while braking
        or turning (or above anything the hold commands), or braking stalled (over
        ``GUARD_STALL_STEPS`` steps of the brake phase the speed fell by less than
        ``GUARD_STALL_DECEL_MPS2``): the health assumed is wrong, most likely a thruster
        suspected off that is needed to cancel a stuck-on one, or thrusters a wrong estimate
        left out. Put the suspected-off thrusters back in use (the stuck-on ones stay out) and
        brake anew."""
        self._speeds.append(speed)
        if len(self._speeds) > GUARD_STEPS + 1:
            self._speeds.pop(0)
        if self.phase == "brake":
            self._brake_speeds.append(speed)
            if len(self._brake_speeds) > GUARD_STALL_STEPS + 1:
                self._brake_speeds.pop(0)
        else:
            self._brake_speeds.clear()
        b = self._brake_speeds
        stalled = (len(b) > GUARD_STALL_STEPS and speed >= HOLD_SPEED_MPS
                   and b[0] - b[-1] < GUARD_STALL_DECEL_MPS2 * GUARD_STALL_STEPS * self.dt)
        if stalled and self._set_aside_dead():
            return
        if (stalled and self.phase == "brake" and not self.stuck_on.any() and self.forced_steps > self._forced_at_stall
                and self.coupled_turns < MAX_COUPLED_TURNS and not (self._no_coupled and self._relax.any())
                and _has_coupled_turn(capability(self.vehicle, self.healthy, self.stuck_on))):
            # before taking back what an estimate left out: a stalled force-priority brake turns
            # with coupled thrusters first (a wrong estimate that leaves no coupled turn either
            # goes to the relaxing below at once)
            self._forced_at_stall = self.forced_steps
            self._want_coupled = True  # the next _step turns with coupled thrusters (see _start)
            self._brake_speeds.clear()
            return
        if not self._relax.any():
            return
        if len(self._speeds) <= GUARD_STEPS and not stalled:
            return
        s = np.array(self._speeds)
        rising = len(s) > GUARD_STEPS and bool(np.all(np.diff(s) > GUARD_RISE_MPS2 * self.dt))
        fast = speed > HOLD_SPEED_MPS + 1.5 * margins.FALLBACK_APPROACH_SPEED_MPS
        if self._coupled and self.phase == "turn" and not stalled:
            # A coupled turn's own force may raise the speed for a while (the guard's ten rising
            # steps would take the estimate back in the middle of every turn); it has its own
            # time limit, and it ends when the speed grows past what its start and its plan
            # explain (a stuck-on thruster nobody named, say): then brake, and the guard judges
            # as before.
            if speed > COUPLED_SPEED_GROWTH * self._coupled_speed_ref + COUPLED_SPEED_SLACK_MPS:
                self.phase = "brake"
                self._coupled = False
                self._pair_next, self._pair_free = None, None
                self.coupled_aborts += 1
                self._speeds.clear()
            return
        if stalled or (rising and (self.phase in ("brake", "turn") or fast)):
            h = (self.healthy | self._relax) & ~self.stuck_on
            self.guard_trips += 1
            self.set_health(h, self.stuck_on)
            self.reset()

    def _set_aside_dead(self) -> bool:
        """A stalled brake: did the thrusters it commanded give what they were asked? Over the
        stalled window the velocity change the commands should have made (``E``, in S, with the
        stuck-on wrench) is compared with the measured one (``D``). When less than
        ``DEAD_DELIVERED`` of it came (``D.E < DEAD_DELIVERED |E|^2``, ``|E|`` > 0.01 m/s), the
        thrusters commanded on average above ``DEAD_MIN_N`` failed off before anyone named them:
        set them aside (kept across :meth:`set_health`) and brake anew with the others. Not when
        none would be left, nor more than ``DEAD_TRIPS`` times. A brake whose thrusters push but
        cannot decelerate along the velocity (a wrong estimate left too few) is not this case:
        the guard's relaxing is. Returns whether thrusters were set aside."""
        w = self._cmd_window
        if self.dead_trips >= DEAD_TRIPS or len(w) < GUARD_STALL_STEPS:
            return False
        E = np.sum([dv for _, dv, _ in w[:-1]], axis=0)
        D = w[-1][2] - w[0][2]
        if not float(np.linalg.norm(E)) > 0.01 or float(D @ E) >= DEAD_DELIVERED * float(E @ E):
            return False
        mean = np.mean([u for u, _, _ in w], axis=0)
        new = (mean > DEAD_MIN_N) & self.healthy
        if not new.any() or not (self.healthy & ~new).any():
            return False
        self.dead_trips += 1
        self.dead = self.dead | new
        self.set_health(self.healthy & ~new, self.stuck_on, relax_mask=self._relax & ~new)
        self.reset()
        return True

    def _step(self, x: np.ndarray, q: np.ndarray) -> np.ndarray:
        self.steps += 1
        r, v, w = x[0:3], x[7:10], x[10:13]
        m = self.vehicle.mass
        R = quat_to_rot(q)
        speed = float(np.linalg.norm(v))
        if self.phase == "hold" and self._hold_stalled():
            self._rebrakes += 1
            self.hold_rebrakes += 1
            self._start(x, q, speed)  # (at or above the hold speed: braking, with the turns it plans)
        if self.phase == "idle":
            self._start(x, q, speed)
        elif self._want_coupled:
            self._want_coupled = False
            self._start(x, q, speed, coupled=True, pair=True)
        if self.phase == "turn" and self._coupled and self._pair_free is None and self._reaim:
            # re-aimed every step: the turn's own force moves the velocity it turns against
            # (not when slow: the target would chase the small velocity's every change; and
            # never again in this turn once slow: re-aimed each time the speed crossed the
            # threshold, the target jumped from the aimed to the current velocity, 1.3 rad,
            # when the turn was 0.04 rad from done, and the turn circled)
            if speed >= COUPLED_REAIM_SPEED_MPS:
                self.q_ref = self._coupled_target(q, v / speed)
            else:
                self._reaim = False
        elif self.phase == "turn" and self._pair_free is not None and self._leg_axis is not None:
            # an axis-pair turn's second leg is re-aimed every step: the couples that spin it up
            # push the body, and the velocity they move is the one the push must meet (campaign
            # seed 2027, row 236: aimed once at 0.02 m/s along body y, the x leg's spin-up with
            # thruster 11 pushed along -z and the leg ended 70 degrees off the velocity)
            aimed = self._aim_about(self._leg_axis, q, v, speed)
            if aimed is not None:
                self.q_ref = quat_mul(q, quat_exp(aimed * self._leg_axis))
        if self.phase == "turn":
            err = quat_error(q, self.q_ref)
            self._turn_steps += 1
            err_t, w_t = err, w
            if self._pair_free is not None:
                # an axis-pair turn: nothing can turn the body about the third axis (torque of one
                # sign at most), so neither its error nor its rate is this turn's to remove
                keep = np.arange(3) != self._pair_free
                err_t, w_t = err[keep], w[keep]
            if np.linalg.norm(err_t) < TURN_DONE_RAD and np.linalg.norm(w_t) < TURN_DONE_RATE_RADPS:
                if self._pair_next is not None:
                    self._second_leg(q, v, speed)
                else:
                    self.phase = "brake"
            elif self._coupled and self._turn_steps > self._turn_limit:
                self.phase = "brake"  # a coupled turn that does not converge: brake as before
                self._pair_next, self._pair_free = None, None
                self.coupled_timeouts += 1
            elif not self._coupled and self._turn_stalled(float(np.linalg.norm(err_t))):
                # A turn about clean axes that makes no progress: its torque is not there (the
                # thrusters it was planned with were named off since, or are dead and nobody has
                # named them). It had no time limit: in the census at c77636b rows 162 (0, 3, 6
                # off), 1642, 1536 and 1946 sat in one such turn for 40 s at 0.2-0.27 m/s, rotating
                # at 0.03 rad/s or less, and left the tube by 5 to 10 m. Plan anew with the health
                # known now; after MAX_TURN_STALLS, brake (its stall test finds dead thrusters).
                self.turn_stalls += 1
                self._stalls += 1
                if self._stalls <= MAX_TURN_STALLS:
                    self._start(x, q, speed)
                else:
                    self.phase = "brake"
        if self.phase == "turn" and self._coupled and speed < HOLD_SPEED_MPS:
            # A coupled turn (or axis-pair turn) is flown to point a push against the velocity;
            # the force it asks for on the way has brought the vehicle to rest, so its purpose is
            # met. Turning on spends couples whose pushes set the vehicle moving again: on the RK4
            # model with 6 and 8 off (benchmarks/fallback_stops.py), a turn went on at 0.35 rad/s
            # after the speed had reached 0.005 m/s, its deceleration pushed the vehicle to
            # 0.04 m/s, and it then cycled between turns and re-aims at 0.07 to 0.1 m/s for a
            # minute (the campaign census's "triggered, not held" rows end this way). End it here
            # and latch the hold below, which damps the rate.
            self.phase = "brake"
            self._coupled = False
            self._pair_next, self._pair_free = None, None
            self.coupled_rests += 1
        if self.phase == "brake" and speed < HOLD_SPEED_MPS:
            self._latch_hold(r)

        cap = capability(self.vehicle, self.healthy, self.stuck_on)
        if cap.alpha > 0 or self.phase == "turn":  # a turn is only planned about clean axes
            dth = quat_error(q, self.q_ref)
            tau = self.J @ (-self.kq * dth - self.kw * w) + np.cross(w, self.J @ w)
        else:
            # Without torque of both signs at zero force about every axis, an attitude PD pumps
            # energy into a rotation (it only acts on the half-cycles it can); damp the rate only,
            # and keep only torque that removes rotational energy (checked after allocation).
            tau = -self.kw * (self.J @ w)
        if self.phase == "turn":
            F_turn = np.zeros(3)
            if self._coupled and speed >= COUPLED_REAIM_SPEED_MPS and self._pair_free is None:
                # a coupled turn's torque comes with force: ask for braking force at the low
                # weight, so what force there is goes against the velocity where it can. Not
                # when slow: the force the allocation finds is then mostly across the velocity
                # and turns it with the body (0.4 N across 0.08 m/s turns the velocity at
                # 0.5 rad/s, the turn's own rate), so the push direction never catches -v: on
                # the RK4 model with 6 and 8 off the turn circled for a minute at 0.07 to
                # 0.1 m/s (benchmarks/fallback_stops.py, 13 of 20 states stopped; 20 of 20
                # without that force below this speed, the same speed the turn stops re-aiming at)
                F_turn = self._brake_demand(R, v, speed, cap)
            elif self._coupled and self._pair_free is None:
                # Slow, but the body has turned a push against the velocity already: where the
                # brake's own test passes (its torque-free fit gives at least half of its demand,
                # so the force is along -v, not across it), ask for it as above. Without it the
                # turn spent its last seconds slowing its rotation at the speed it had: census
                # seed 2028, row 448 (2, 5, 8, 9 off), 3.3 s at 0.098 m/s with thrusters 0 and 1
                # already facing the velocity, 0.10 m into a keep-out (0 with it); on
                # benchmarks/fallback_stops.py the travel of the three sets with coupled turns
                # about all three axes fell (median 0.80 / 0.81 / 0.98 -> 0.72 / 0.78 / 0.84 m,
                # max 1.27 / 1.45 / 1.67 -> 1.09 / 1.36 / 1.43 m).
                # Only over the turn's last COUPLED_SLOW_PUSH_END_RAD: the turn is aimed at the
                # velocity its own pushes will leave, and braking earlier changes that velocity,
                # so the turn ends aimed at one that is gone (a first version braked wherever the
                # body swept past the velocity: census seed 2027, row 824, 7, 8, 9 off, braked at
                # the start of a turn, ended it off the velocity, and turned and braked for 50 s,
                # 0.21 m into a keep-out, clearance 0.094 m, where it had been held at 43.7 s).
                if float(np.linalg.norm(quat_error(q, self.q_ref))) < COUPLED_SLOW_PUSH_END_RAD:
                    F_turn = self._aligned_brake(R, v, speed, cap)
            # (not in an axis-pair turn: its few push directions are mostly across the velocity
            # while it turns, and that force turned the velocity with the body: campaign seed
            # 2027, row 394, 8, 9, 11 off, each turn took off only a third of the speed)
            # about a clean axis: torque without force; torque first either way
            return self.allocate(np.concatenate([F_turn, self._turn_torque(q, w)]), force_first=False)
        if self.phase == "brake":
            vhat = v / speed
            a = max_deceleration(self.vehicle, -(R.T @ vhat), self.healthy, self.stuck_on)
            tilt = self._precess(R, v, w, speed, cap, a)
            if tilt is not None:
                return tilt
            # ask at least the best the vehicle has; the zero-torque projection keeps what it can
            F_S = -m * min(max(a, cap.best[1]), speed / self.dt) * vhat
        else:  # hold
            e = r - self.r_hold
            v_des = -(self.kp / self.kd) * e
            v_cap = margins.FALLBACK_APPROACH_SPEED_MPS
            if not float(np.min(cap.accel)) > 0.0:
                # No torque-free force along some body direction (any stuck-off thruster of the
                # reference layout): the position PD can only be given along the directions
                # that remain, and they turn with the body. Pushing toward the hold point along
                # them can pump the speed up: in the linger census (seed 2028) row 2 (0, 2, 3
                # off, turning at 0.058 rad/s) the hold took 0.008 m/s to 0.15 m/s and went into
                # the station; 10 of 82 slow random holds on the RK4 model exceeded 0.02 m/s
                # within two minutes, up to 0.21 m/s. So: approach at the hold speed only, back
                # away from a close body along the way out only, and once the speed exceeds
                # HOLD_PUMP_FACTOR times the hold speed, damp the velocity only for the rest of
                # this hold (hold_pumps; the closest torque-free force to -v never adds kinetic
                # energy). Where the PD works (with the forced, coupled pushes of the stage
                # below) the position is still held: 0, 2, 7, 9 off to a few cm.
                v_cap = HOLD_SPEED_MPS
                out = self._back_dir
                if not self._damp_only and speed > HOLD_PUMP_FACTOR * HOLD_SPEED_MPS:
                    self._damp_only = True
                    self.hold_pumps += 1
                if self._back_steps > 0 and float(e @ out) > -BACKED_AWAY_DONE_M:
                    self._back_steps = 0  # backed away
                if self._damp_only:
                    v_des = np.zeros(3)
                elif self._back_steps > 0:  # (out of time: what it could do, it did)
                    self._back_steps -= 1
                    # along the way out only, and not while moving back in
                    v_des = out * (-float(e @ out)) * (self.kp / self.kd)
                    if float(v @ out) < -0.2 * HOLD_SPEED_MPS:
                        v_des = np.zeros(3)
            vn = float(np.linalg.norm(v_des))
            if vn > v_cap:
                v_des *= v_cap / vn
            F_S = m * self.kd * (v_des - v)
            if self._damp_only:
                # A damping demand under FORCED_MIN_N is given only where the torque-free fit
                # gives it, and with no position term nothing else ever grows it: a drift
                # whose direction the torque-free force never reaches (0, 2, 7, 9 off, spinning)
                # went on at the speed whose demand is FORCED_MIN_N, 3.3 mm/s, for good: the
                # table's four-failure flight at 8b75f3c drifted 0.3 m in 90 s of its final
                # hold, 0.05 m into a keep-out. So the demand is raised to HOLD_CREEP_FACTOR
                # times FORCED_MIN_N (a push against v, dead-beat capped: it never adds kinetic
                # energy) while that much takes no more than the speed there is.
                fn = float(np.linalg.norm(F_S))
                f_min = HOLD_CREEP_FACTOR * FORCED_MIN_N
                if 0.0 < fn < f_min <= m * speed / self.dt:
                    F_S *= f_min / fn
        self._hold_asks = (self.phase == "hold" and speed >= HOLD_SPEED_MPS
                           and float(np.linalg.norm(F_S)) > FORCED_MIN_N)
        F_B = R.T @ F_S
        # Stage 1: the force closest to the demand that needs no torque (torque rows dominate).
        # Stage 2: that force first, then what is left for the attitude torque. A force that
        # would need torque (coupled thruster pairs after failures) is so not bought with a spin
        # that the remaining thrusters might be unable to stop.
        u0, F_ok, need, along = self._torque_free_fit(F_B)
        if need > FORCED_MIN_N and along < TORQUE_FREE_FIT * need * need:
            # Less than half of the demand can be given without torque.
            if self.phase == "brake" and cap.clean_torque_axes and self._replans < MAX_REPLANS:
                self._replans += 1  # a clean turn may point a better direction against v
                self._start(x, q, speed)
                if self.phase == "turn":
                    return self.allocate(np.concatenate([np.zeros(3), self._turn_torque(q, w)]), force_first=False)
            # Otherwise stopping (or holding) the translation comes first, even at the price of
            # a rotation: a spinning vehicle at rest is safer than one drifting into a module.
            self.forced_steps += 1
            return self.allocate(np.concatenate([F_B, tau]), force_first=True)
        u = self.allocate(np.concatenate([F_ok, tau]), force_first=True)
        if cap.alpha <= 0 and float((self.M[3:] @ u + self._stuck_wrench[3:]) @ w) > 0:
            u = u0  # the attitude part would add rotational energy: give the force alone
        return u

    def _brake_demand(self, R: np.ndarray, v: np.ndarray, speed: float, cap) -> np.ndarray:
        """The body force that brakes ``v`` at the best zero-torque deceleration (dead-beat on the
        last step), as a coupled turn asks for it."""
        return R.T @ (-self.vehicle.mass * min(cap.best[1], speed / self.dt) * (v / speed))

    def _torque_free_fit(self, F_B: np.ndarray) -> tuple[np.ndarray, np.ndarray, float, float]:
        """Stage 1 of the allocation for the body force ``F_B``: ``(u0, F_ok, |F_B|, F_ok . F_B)``,
        the command closest to it that needs no torque (torque rows dominate) and its force."""
        u0 = self.allocate(np.concatenate([F_B, np.zeros(3)]), force_first=False)
        F_ok = self.M[:3] @ u0 + self._stuck_wrench[:3]
        return u0, F_ok, float(np.linalg.norm(F_B)), float(F_ok @ F_B)

    def _aligned_brake(self, R: np.ndarray, v: np.ndarray, speed: float, cap) -> np.ndarray:
        """The braking demand against ``v`` when the thrusters give at least ``TORQUE_FREE_FIT``
        of it without torque in the current attitude (the brake's own test), else zero."""
        F_B = self._brake_demand(R, v, speed, cap)
        _, _, need, along = self._torque_free_fit(F_B)
        if need > 0.0 and along >= TORQUE_FREE_FIT * need * need:
            return F_B
        return np.zeros(3)

    def _precess(self, R: np.ndarray, v: np.ndarray, w: np.ndarray, speed: float, cap,
                 decel: float) -> np.ndarray | None:
        """The brake's command while the body spins about an axis near the velocity and nothing
        pushes against it (``decel``, the zero-torque deceleration along ``-v`` [m/s^2], under a
        quarter of the best): clean torque that tilts the angular momentum away from the velocity
        (``precessions``), or ``None`` when that is not the case.

        Census (seed 2027) row 272, 1, 2, 3, 9 off: the brake left the body spinning at 1 rad/s
        about x, the velocity (0.02 m/s) along x, and no thruster pushes along body -x. A spin
        about the velocity keeps the velocity fixed in the body: the pushes there turn with the
        body and average to nothing; a turn or despin with coupled thrusters costs more
        speed than there is. Clean torque across the spin tilts it (torque about z: 4 + 7, 5 +
        6, no net force); as the body turns about its spin, the command follows the needed
        direction where the clean axes allow. Once the spin is ``PRECESS_DONE_RAD`` away from
        the velocity, the velocity turns in the body and the brake's pushes meet it."""
        wn = float(np.linalg.norm(w))
        if wn < PRECESS_MIN_RATE_RADPS or not cap.clean_torque_axes:
            return None
        L = R @ (self.J @ w)
        Lhat = L / float(np.linalg.norm(L))
        vhat = v / speed
        c = float(Lhat @ vhat)
        if abs(c) < math.cos(PRECESS_DONE_RAD):
            return None
        if decel > 0.25 * cap.best[1]:
            return None  # something pushes against the velocity: brake
        d = vhat - c * Lhat
        n = float(np.linalg.norm(d))
        d = d / n if n > 1e-9 else _any_normal(Lhat)
        tau_B = R.T @ (-math.copysign(1.0, c) * d) * float(np.max(cap.clean_torque))
        self.precessions += 1
        return self.allocate(np.concatenate([np.zeros(3), tau_B]), force_first=True)

    def _turn_torque(self, q: np.ndarray, w: np.ndarray) -> np.ndarray:
        """Body torque of the turn: rate-capped deceleration profile toward ``q_ref`` (module notes)."""
        dth = quat_error(q, self.q_ref)
        if self._pair_free is not None:
            dth[self._pair_free] = 0.0  # (see below)
        ang = float(np.linalg.norm(dth))
        if self._turn_alpha <= 0:  # no plan figure: the attitude PD
            return self.J @ (-self.kq * dth - self.kw * w) + np.cross(w, self.J @ w)
        w_des = np.zeros(3)
        if ang > 1e-12:
            cap_rate = margins.FALLBACK_PAIR_MAX_RATE_RADPS if self._pair_free is not None else margins.FALLBACK_MAX_RATE_RADPS
            if self._coupled and self._pair_free is None:
                cap_rate = min(cap_rate, self._coupled_rate)
            rate = min(cap_rate, math.sqrt(2.0 * TURN_ALPHA_FRACTION * self._turn_alpha * ang),
                       ang / (3.0 * self.dt))
            w_des = -dth / ang * rate
        if self._pair_free is not None:
            # an axis-pair turn: about the third axis only damp the rate (torque of one sign
            # there: a PD on its error would pump a rotation up that nothing can stop)
            c = self._pair_free
            w_des[c] = 0.0
            tau = self.J @ ((w_des - w) / (2.0 * self.dt)) + np.cross(w, self.J @ w)
            tau[c] = -self.J[c, c] * w[c] / (2.0 * self.dt)
            return tau
        return self.J @ ((w_des - w) / (2.0 * self.dt)) + np.cross(w, self.J @ w)

    def _turn_stalled(self, err: float) -> bool:
        """Record the current clean turn's attitude error [rad]; whether over the last
        ``GUARD_STALL_STEPS`` steps it fell by less than ``TURN_STALL_RAD`` while still more than
        ``2 TURN_DONE_RAD`` from the target."""
        e = self._turn_errs
        e.append(err)
        if len(e) <= GUARD_STALL_STEPS:
            return False
        e0 = e.pop(0)
        return err > 2.0 * TURN_DONE_RAD and e0 - err < TURN_STALL_RAD

    def _start(self, x: np.ndarray, q: np.ndarray, speed: float, coupled: bool = False, pair: bool = False) -> None:
        self.q_ref = q.copy()
        self._turn_errs = []
        self._turn_alpha = 0.0
        self._coupled = False
        self._pair_next, self._pair_free, self._leg_axis = None, None, None
        if speed < HOLD_SPEED_MPS:
            self._latch_hold(x[0:3])
            return
        if coupled:
            # The force-priority brake (nothing pushes against v without torque in this attitude,
            # no clean turn brings a direction that does) has stalled: the body spins, the force
            # turns with it and the velocity only rotates (campaign seed 2027, 0, 4, 5, 9 off at
            # 0.27 m/s: 0.07 m/s after 5 s, still 0.055 m/s after 60 s, into PPE). Turn with
            # coupled thrusters (torque of both signs, with some net force) until the best
            # zero-torque direction points against v, then brake along it.
            bc = braking(self.vehicle, x, self.dt, self.healthy, self.stuck_on, decel_factor=1.0,
                         coupled_turns=True, pair_turns=pair)
            if bc.strategy == "coupled_turn":
                self._begin_coupled(x, q, speed, bc, self._coupled_push(x, q, speed, float(bc.turn_alpha),
                                                                        np.array(bc.body_direction, float)))
                return
            if bc.strategy == "axis_pair_turn" and self._pair_despin_dv(x) < speed:
                # torque of both signs about two principal axes only: turn about the first, then
                # about the second (re-aimed at the velocity then), then brake along the direction
                self._coupled_dir = np.array(bc.body_direction, dtype=float)
                self.q_ref = quat_mul(q, quat_exp(bc.turn_angle * bc.turn_axis))
                self._turn_alpha = float(bc.turn_alpha)
                self._pair_next = (np.array(bc.turn_axis2, dtype=float), float(bc.turn_angle2), float(bc.turn_alpha2))
                self._pair_free = 3 - int(np.argmax(np.abs(bc.turn_axis))) - int(np.argmax(np.abs(bc.turn_axis2)))
                self.phase = "turn"
                self._coupled = True
                self._coupled_speed_ref = float(speed)
                self._turn_steps = 0
                self._turn_limit = self._leg_limit(bc.turn_angle, float(np.linalg.norm(x[10:13])), bc.turn_alpha)
                self.coupled_turns += 1
                return
            # none that helps from here (a despin that costs more speed than it takes off, say):
            # with estimates the guard may take back, the next stall of the brake goes on to that
            # (census row 1122: the healthy 9 named off by the controller, each stall looked for
            # a coupled turn, found none and braked on at 0.04 m/s to the end, 4.3 m out of the
            # tube); without, the search is made again at each stall (the state changes: an
            # axis-pair turn refused for its despin now may be flown later)
            self._no_coupled = self._no_coupled or pair  # (the stall's search: with axis-pair turns)
            self.phase = "brake"
            return
        b = braking(self.vehicle, x, self.dt, self.healthy, self.stuck_on, decel_factor=1.0, axis_turns=True)
        if b.strategy == "none" and not self.stuck_on.any():
            self._start(x, q, speed, coupled=True)
            return
        if b.strategy == "turn_first":
            self.q_ref = quat_mul(q, quat_exp(b.turn_angle * b.turn_axis))
            self._turn_alpha = float(b.turn_alpha)
            self.phase = "turn"
        else:
            self.phase = "brake"

    def _begin_coupled(self, x: np.ndarray, q: np.ndarray, speed: float, bc, plan) -> None:
        """Start the coupled turn of braking model ``bc`` on ``plan`` (of :meth:`_coupled_push`)."""
        self._coupled_dir, self._coupled_rate, aim, explained = plan
        self.q_ref = self._coupled_target(q, aim)
        self._reaim = speed >= COUPLED_REAIM_SPEED_MPS
        self._turn_alpha = float(bc.turn_alpha)
        self.phase = "turn"
        self._coupled = True
        # A slow turn (torque alone, no braking force asked for) is judged against the speed its
        # own pushes explain: its spin-up's push comes first, and the speed rises before the
        # spin-down's takes part of it back (census row 1640, 4, 6, 8, 10 off: counted from the
        # start speed alone, the guard aborted the turn from 0.022 m/s at 0.047, and each new
        # plan from the faster state pushed more, 0.11 m/s into a keep-out). A fast one asks for
        # braking force and follows the velocity, which the plan does not model: judged against
        # its start (census rows 172 and 1422, 2, 6, 9, 11 off: judged against the plan, a turn
        # from 0.27 m/s ran on to 0.345 m/s instead of handing over to the brake, 0.34 m out of
        # the tube)
        self._coupled_speed_ref = float(speed) if self._reaim else max(float(speed), float(explained))
        # the model's turn time is for a half turn at the coupled acceleration; a turn the
        # thrusters left cannot finish (the needed torque sign is gone about its axis, or the
        # velocity keeps moving the target) gives up after this
        self._turn_steps = 0
        # (a slower rate cap than the model's takes longer)
        t_model = max(float(bc.turn_time), float(turn_time(math.pi, float(np.linalg.norm(x[10:13])),
                                                           float(bc.turn_alpha), rate_max=self._coupled_rate)))
        self._turn_limit = int(COUPLED_TURN_TIME_FACTOR * t_model / self.dt) + COUPLED_TURN_EXTRA_STEPS
        self.coupled_turns += 1

    def _coupled_push(self, x: np.ndarray, q: np.ndarray, speed: float, alpha: float,
                      default: np.ndarray) -> tuple[np.ndarray, float, np.ndarray, float]:
        """A coupled turn's plan: ``(D, rate cap, aim, explained)``, the body direction it points
        against the velocity, its rate cap [rad/s], the velocity direction (S) it aims at, and
        the largest speed [m/s] its pushes take the vehicle to on the way (after the spin-up's
        push, and at the end; the turn's speed guard allows for it). Of the
        table directions with at least ``COUPLED_PUSH_FRACTION`` of the best zero-torque
        deceleration and the rate caps ``COUPLED_RATES_RADPS``, the pair with the shortest stop:
        the turn (the shortest rotation onto the aim) at its rate, with the pushes its spin-up
        and spin-down give (:func:`safety.reach.torque_byproduct`: the least force that comes
        with each torque) at the attitudes they are given at, then braking what it meets of the
        speed left and ``COUPLED_MISS_S`` of coasting for the rest. The aim is where those
        pushes leave the velocity (``COUPLED_AIM_PASSES`` fixed-point passes from the velocity
        now). ``default`` (the braking model's best direction, at the full rate) when no table
        direction has a turn.

        The best direction alone (the first version) ignored those pushes. Census row 1146
        (3, 5, 8, 9 off) coasted at 0.026 m/s along body -z: the turn onto the best direction
        was about x, whose torque only thrusters 10 and 11 give, both pushing along -z, along
        the velocity; each turn took the speed to 0.08 m/s, each brake back to 0.026 m/s, for
        ever. Without the aim (90fdcbc), census row 142 (4, 5, 9, 11 off) turned from 0.02 m/s
        onto the velocity before its pushes, which took it to 0.1 m/s, again and again, into
        HALO."""
        cap = capability(self.vehicle, self.healthy, self.stuck_on)
        byp = torque_byproduct(self.vehicle, self.healthy)
        m = self.vehicle.mass
        v = x[7:10]
        R = quat_to_rot(q)
        d_B = -(R.T @ v) / speed
        w = float(np.linalg.norm(x[10:13]))
        best, choice = math.inf, (default, margins.FALLBACK_MAX_RATE_RADPS, v / speed, speed)

        def turn(D, aim_B):
            """The shortest rotation taking body ``D`` onto ``aim_B``: (angle, axis, R at its end,
            the pushes' velocity change per rad/s of peak rate, the spin-up's alone), or None."""
            ang = math.acos(min(max(float(D @ aim_B), -1.0), 1.0))
            axis = np.cross(D, aim_B)
            n = float(np.linalg.norm(axis))
            axis = axis / n if n > 1e-9 else _any_normal(D)
            up, down = _byproduct_along(byp, axis), _byproduct_along(byp, -axis)
            if up is None or down is None:
                return None
            R_end = R @ quat_to_rot(quat_exp(ang * axis))
            k = float(axis @ self.J @ axis) / m
            return ang, R_end, (R @ up + R_end @ down) * k, (R @ up) * k

        for D, a in zip(cap.directions, cap.accel):
            if not a >= COUPLED_PUSH_FRACTION * cap.best[1]:
                continue
            for cap_rate in COUPLED_RATES_RADPS:
                # aimed where the velocity will be when the turn ends (its pushes move it): a few
                # fixed-point passes from the velocity now
                aim = d_B
                plan = None
                for _ in range(COUPLED_AIM_PASSES):
                    plan = turn(D, aim)
                    if plan is None:
                        break
                    ang, R_end, push, push_up = plan
                    peak = min(cap_rate, math.sqrt(TURN_ALPHA_FRACTION * alpha * ang))
                    v_after = v + push * peak
                    s_after = float(np.linalg.norm(v_after))
                    if s_after < 1e-9:
                        break
                    aim = -(R.T @ v_after) / s_after
                if plan is None:
                    continue
                # (ang, R_end, v_after, s_after: of the last pass)
                along = -float((R_end @ D) @ v_after)  # what the push meets; the rest coasts on
                across = float(np.linalg.norm(v_after + along * (R_end @ D)))
                t = float(turn_time(ang, w, alpha, rate_max=cap_rate))
                dist = (0.5 * (speed + s_after) * t + max(along, 0.0) ** 2 / (2.0 * a)
                        + (across + max(-along, 0.0)) * COUPLED_MISS_S)
                if dist < best:
                    aim_S = -(R @ aim)
                    explained = max(s_after, float(np.linalg.norm(v + push_up * peak)))
                    best, choice = dist, (np.array(D, float), float(cap_rate), aim_S / float(np.linalg.norm(aim_S)),
                                          explained)
        return choice

    def _coupled_target(self, q: np.ndarray, vhat: np.ndarray) -> np.ndarray:
        """The attitude, nearest ``q``, at which the coupled turn's push direction (body) points
        against ``vhat`` (S)."""
        D = self._coupled_dir
        d_B = -(quat_to_rot(q).T @ vhat)
        ang = math.acos(min(max(float(D @ d_B), -1.0), 1.0))
        axis = np.cross(D, d_B)
        n = float(np.linalg.norm(axis))
        if n > 1e-12:
            axis = axis / n
        elif ang < 1e-6:
            return q.copy()  # already there
        else:
            axis = _any_normal(D)  # opposite: any axis normal to D
        return quat_mul(q, quat_exp(ang * axis))

    def _pair_despin_dv(self, x: np.ndarray) -> float:
        """[m/s] What stopping the body rate costs in speed in an axis-pair turn: every couple
        about its two axes pushes too, ``|J w| / arm`` N s with ``arm`` the shortest moment arm
        of the healthy thrusters (an upper estimate: both legs' rates are stopped by couples
        whose forces do not cancel). A turn that costs more than the speed it is to take off
        is not started (campaign seed 2027, row 1528: despinning 1.1 rad/s took the speed from
        0.02 to 0.19 m/s)."""
        arm = shortest_arm(self.vehicle, self.healthy)
        if arm is None:
            return math.inf
        return float(np.linalg.norm(self.J @ x[10:13])) / arm / float(self.vehicle.mass)

    def _leg_limit(self, angle: float, w: float, alpha: float) -> int:
        """Steps after which a coupled turn (leg) that has not converged is given up."""
        t = turn_time(abs(float(angle)), w, max(float(alpha), 1e-9), margins.FALLBACK_PAIR_MAX_RATE_RADPS)
        return int(COUPLED_TURN_TIME_FACTOR * t / self.dt) + COUPLED_TURN_EXTRA_STEPS

    def _second_leg(self, q: np.ndarray, v: np.ndarray, speed: float) -> None:
        """The first leg of an axis-pair turn is done: turn about the second axis by the angle
        that brings the push direction closest to ``-v`` now (the first leg's coupled forces
        moved the velocity), ``argmax_t (Rot(u, t) D) . d_B`` in closed form."""
        u, angle, alpha = self._pair_next
        self._pair_next = None
        self._leg_axis = u
        aimed = self._aim_about(u, q, v, speed)
        if aimed is not None:
            angle = aimed
        self.q_ref = quat_mul(q, quat_exp(angle * u))
        self._turn_alpha = alpha
        self._turn_steps = 0
        self._turn_limit = self._leg_limit(angle, 0.0, alpha)

    def _aim_about(self, u: np.ndarray, q: np.ndarray, v: np.ndarray, speed: float) -> float | None:
        """The angle [rad] about body axis ``u`` that brings the push direction closest to
        ``-v``, ``argmax_t (Rot(u, t) D) . d_B`` in closed form; ``None`` when slow or when no
        angle is better than another."""
        if speed < HOLD_SPEED_MPS:
            return None
        d = -(quat_to_rot(q).T @ (v / speed))
        D = self._coupled_dir
        a = float(D @ d) - float(u @ D) * float(u @ d)
        b = float(np.cross(u, D) @ d)
        return math.atan2(b, a) if math.hypot(a, b) > 1e-9 else None

    def _hold_stalled(self) -> bool:
        """The hold has not held: on each of the last ``HOLD_STALL_STEPS`` steps the speed was at
        least ``HOLD_SPEED_MPS``, the hold asked for more than ``FORCED_MIN_N`` and its command
        was less than ``HOLD_NO_PUSH_N`` of thrust in all; and fewer than ``MAX_HOLD_REBRAKES`` holds
        braked anew since the last reset."""
        e = self._hold_unmet
        return len(e) >= HOLD_STALL_STEPS and self._rebrakes < MAX_HOLD_REBRAKES and all(e)

    def _latch_hold(self, r: np.ndarray) -> None:
        self.phase = "hold"
        self._hold_unmet = []
        p = np.array(r, dtype=float)
        rho = self.vehicle.radius
        if self.world is not None and self.standoff > 0:
            start = p.copy()
            for _ in range(4):  # a few passes: moving out from one body may approach another
                c = float(self.world.clearance(p, rho).distance)
                if c >= self.standoff - 1e-6:
                    break
                p = p + self.world.normal(p, rho) * (self.standoff - c)
            self.backed_away_m = float(np.linalg.norm(p - start))
        self._back_steps = 0
        if self.backed_away_m > BACKED_AWAY_DONE_M:
            self._back_dir = (p - start) / self.backed_away_m
            # at the hold speed, the way out twice over plus a minute
            self._back_steps = int(math.ceil((2.0 * self.backed_away_m / HOLD_SPEED_MPS + 60.0) / self.dt))
        self.r_hold = p

    # ---- allocation --------------------------------------------------------------------------------
    def allocate(self, wrench, *, force_first: bool = True) -> np.ndarray:
        """Thrust ``(n,)`` [N] over the healthy thrusters that best gives the body wrench
        ``[F_B; tau_B]`` (stuck-on contribution compensated), the prioritised part weighted
        ``_PRIORITY`` times. Non-healthy entries are 0."""
        n = self.vehicle.n_thrusters
        u = np.zeros(n)
        cols = self._cols
        if cols.size == 0:
            return u
        W = np.asarray(wrench, dtype=float) - self._stuck_wrench
        wf, wt = (_PRIORITY, 1.0) if force_first else (1.0, _PRIORITY)
        D = np.array([wf / _F_SCALE] * 3 + [wt / _TAU_SCALE] * 3)
        A = np.vstack([D[:, None] * self.M[:, cols], math.sqrt(_REG) * np.eye(cols.size)])
        b = np.concatenate([D * W, np.zeros(cols.size)])
        fmax = self.f_max[cols]
        sol, _ = nnls(A, b)
        if np.any(sol > fmax * (1 + 1e-9)):
            sol = lsq_linear(A, b, bounds=(np.zeros(cols.size), fmax), method="bvls").x
        u[cols] = sol
        return u
