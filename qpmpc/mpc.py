r"""Sequentially linearized MPC (real-time iteration) on a fixed-sparsity QP.

Each control step:

1. **shift** the previous plan to the new time (qpmpc/trajectory.py: an index shift, or a
   resample when the knot spacing differs from the control period), giving the linearization
   trajectory ``(xbar_k, ubar_k)``;
2. **linearize** the RK4 dynamics along it in error-state form (analytic Jacobians, batched);
3. **write** the QP over deviations ``z = (dx_0..dx_N, du_0..du_{N-1}, slacks)`` (qpmpc/layout.py):
   each constraint object (qpmpc/constraints/) writes its rows -- dynamics
   ``dx_{k+1} = A_k dx_k + B_k du_k + d_k`` (``d_k`` the defect ``f(xbar_k, ubar_k) (-) xbar_{k+1}``),
   hard thrust bounds, soft velocity/rate boxes, tangent half-spaces of the keep-out ellipsoids,
   inscribed-polygon rows of the keep-in tube, the flyby progress bound, and any registered extra
   (e.g. the camera pointing cone) -- and the cost strategy (qpmpc/costs.py) writes ``q``, ``P``;
4. **solve** with the warm-started backend, **check** what it returned (qpmpc/check.py), and read
   back the plan ``x_k = xbar_k (+) dx_k``, ``u_k = ubar_k + du_k``. A failed step keeps the
   shifted previous plan and counts a failure.

The pattern of ``P`` and ``A`` is fixed at construction; a row not in use this step keeps its
entries and gets bounds ``(-inf, +inf)``.

Soft constraints use one non-negative slack per group (``box``, ``keep_out``, ``keep_in``, and one
per extra soft constraint that asks for its own) and stage with a large linear weight (exact
penalty: zero slack whenever the hard problem is feasible) and a strong quadratic one
(``slack_l2 = 1e5``) that conditions OSQP's iterations (docs/architecture.md, "Soft constraints").

Public API contract (every misuse raises :class:`~qpmpc.errors.InvalidArgumentError`, naming the
argument): ``t`` must be a finite real number, never decreasing from one step to the next (a
repeated ``t`` re-solves at the same time); ``x`` must be 13 real numbers. A measured state that is
not usable (non-finite entries, or a quaternion whose norm is off 1 by more than
:data:`QUAT_NORM_TOL`) is treated as a sensor fault, not a misuse: a failed step
(``SolveStatus.NON_FINITE``) that sends the shifted previous plan's command (zero thrust before
any plan). A forward jump longer than the horizon's span re-initializes the plan from the mode's
reference (as on the first step), so a step's work is bounded whatever ``t``.

A recovery supervisor flies the vehicle while it holds: :meth:`SequentialMPC.observe` folds those
measurements and commands into the identification, :meth:`~SequentialMPC.set_limits` sets
degraded limits and :meth:`~SequentialMPC.resume` plans again from where the vehicle is
(docs/architecture.md, "The recovery supervisor's interface"). The plan uses what was identified
(stuck-on forces as fixed inputs, thrust scales in ``B``, mass and inertia factors; same page).
"""

from __future__ import annotations

import math
import time
from dataclasses import dataclass

import numpy as np

from ._checks import argument_number
from .check import SOFT_ROW_TOL, SolutionCheck
from .constraints import (
    Constraint,
    DynamicsRows,
    InputBounds,
    KeepInTube,
    KeepOutRows,
    SlackSigns,
    StepContext,
    VelocityRateBoxes,
)
from .constraints.dynamics import structural_mask as _structural_mask
from .costs import ATT_BETWEEN, Cost, LingerTracking
from .dynamics import NDX, Dynamics, RigidBodyModel, state_error
from .errors import InvalidArgumentError
from .geometry import EllipsoidSet, Polyline
from .layout import BASE_SLACK_GROUPS, Layout
from .mission import Mission
from .plan import Plan, SolveResult, SolveStatus, StepInfo
from .qp import QPData, QPRecord, SparseBuilder
from .reference import bend_round_keepouts
from .settings import (  # noqa: F401 - re-exported: the settings' historical home
    _SETTINGS_RANGES,
    DEFAULT_KNOT_DT,
    MAX_HORIZON,
    MAX_RATE_HZ,
    MIN_RATE_HZ,
    MPCSettings,
    _check_mission,
    _check_settings,
)
from .solvers import make_backend
from .trajectory import Trajectory
from .vehicle import G0

__all__ = ["QUAT_NORM_TOL", "SOFT_ROW_TOL", "ControlOutput", "LingerMPC", "MPCSettings", "SequentialMPC"]

GROUPS = BASE_SLACK_GROUPS  #: the slack groups every controller has (its historical name)
#: a measured quaternion whose norm is off 1 by more than this is refused (a failed step)
QUAT_NORM_TOL = 1e-3
#: a one-step residual for the identification spans at most this many control periods (a longer
#: gap between two measurements is not paired: the command was not held over it as one step)
MAX_RESIDUAL_PERIODS = 3.0
#: the planning model is rebuilt when an identified factor (thrust scale, mass, inertia) or a
#: stuck-on force moves by more than this fraction from the value it was built with
FAULT_MODEL_TOL = 0.02
#: with the vehicle's tank modelled (``Vehicle.propellant_mass``) the model's mass follows the
#: propellant the controller counts as burned (:attr:`SequentialMPC.propellant_used_kg`): the
#: models are rebuilt when it has moved by more than this fraction of the full mass (20 g of the
#: reference 10 kg: every 8 s of a stuck-on thruster and its canceller, 1 N)
MASS_FOLLOW_TOL = 0.002
#: The controller's own propellant reserve (with the tank modelled). A flight the monitor does
#: not watch must not fly its tank dry at speed: when what its count leaves
#: (``tank - propellant_used_kg``) falls to the reserve, the controller stops where it is and
#: holds there for good (:attr:`SequentialMPC.reserve_at`). The reserve is ``r0 + r1 |v|``
#: (:meth:`SequentialMPC._reserve_terms`): ``RESERVE_TANK_FRACTION`` of the tank; a stop from the
#: measured speed, ``RESERVE_STOP_FACTOR`` times ``m |v|`` of thrust (along a body diagonal the
#: reference layout spends sqrt(3) N s of thrust per N s of impulse); and, with a thruster
#: identified stuck on, its force and the least thrust of the usable thrusters that cancels its
#: wrench (:meth:`SequentialMPC.cancel_thrust_n`) over the stop (``|v| / RESERVE_DECEL_MPS2``),
#: the end of the body's rotation (``|w| / RESERVE_ANG_DECEL_RADPS2``) and ``RESERVE_EXTRA_S``
#: of hold on top (the 60 s the monitor's bingo also counts, safety/margins.py, which keeps 5 %
#: of the tank on top: smaller than the monitor's bingo by design, so a monitored flight is held
#: by the monitor first and flies as before).
RESERVE_TANK_FRACTION = 0.01
RESERVE_STOP_FACTOR = 2.0
RESERVE_DECEL_MPS2 = 0.05
RESERVE_ANG_DECEL_RADPS2 = 0.05
RESERVE_EXTRA_S = 60.0
#: The controller flies no faster than the speed whose stop's share of the reserve, times
#: ``RESERVE_SPEED_MARGIN``, fits in what its count leaves beyond the rest of the reserve
#: (:meth:`SequentialMPC.propellant_speed_cap`, at least the hold speed): the reserve is then
#: reached slow, where its stop is cheap. Without the cap and with the stuck-on force counted
#: alone, a flyby with thruster 7 stuck on at 20 s (monitor off) was at 0.27 m/s when the
#: reserve was reached 4.2 s before the tank ran dry. Its stop took 3.5 N of thrust for 0.4 N of
#: braking, and it drifted into the station at 0.10 m/s (thrusters 7 and 9 stuck on,
#: benchmarks/identify_sweep.py, session 24). With the canceller and the cap but a 20 s hold, 7's
#: reserve was reached at a corner at 0.13 m/s and 0.2 rad/s. The hold burned the 29 N s left
#: without stopping the spin, and the vehicle drifted into the station at 0.034 m/s. With 60 s
#: the reserve is reached in cruise and all 12 are at rest when the tank runs dry (session 25).
RESERVE_SPEED_MARGIN = 2.0
#: a probe pulse (MPCSettings.probe_after_fault): this fraction of the thruster's force, for
#: PROBE_STEPS control steps, then PROBE_QUIET_STEPS without one (the residual of one thruster at
#: a time); the supervisor's excitation at rest uses the same size (0.25 N of 0.5 N, 2 steps)
PROBE_FRACTION = 0.5
PROBE_STEPS = 2
PROBE_QUIET_STEPS = 3


@dataclass(frozen=True)
class ControlOutput:
    """What one step returns: the command to apply, the plan and the step record."""

    u: np.ndarray
    plan: Plan
    info: StepInfo


class SequentialMPC:
    """Common machinery of the linger and flyby controllers (fixed-pattern QP, RTI loop).

    It owns no rows itself: the constraint objects (:meth:`_constraints`, plus any given as
    ``constraints=``) and the cost strategy (:meth:`_cost`) do. Subclasses provide those and the
    mode's hooks (:meth:`_initial_guess`, :meth:`_box_limits`, :meth:`_tube_segments`).

    Args:
        mission, control_rate_hz, settings: what to fly, how often to solve [Hz], the tuning.
        model_vehicle: the vehicle the model uses (default the mission's; a mismatch case).
        constraints: extra :class:`~qpmpc.constraints.base.Constraint` objects to register
            (e.g. :class:`~qpmpc.constraints.pointing.PointingCone`); none by default.
    """

    n_s = 0  # extra states (flyby progress)
    n_vs = 0  # extra inputs (flyby progress speed)

    def __init__(self, mission: Mission, control_rate_hz: float = 10.0, settings: MPCSettings | None = None,
                 *, model_vehicle=None, constraints=(), nav_noise=None):
        from .health import nav_noise_floors
        from .vehicle import Vehicle

        _check_mission(mission)
        rate = argument_number("control_rate_hz", control_rate_hz, low=MIN_RATE_HZ, high=MAX_RATE_HZ)
        if settings is not None and not isinstance(settings, MPCSettings):
            raise InvalidArgumentError("settings", f"expected MPCSettings (or None), got {type(settings).__name__}")
        if model_vehicle is not None and not isinstance(model_vehicle, Vehicle):
            raise InvalidArgumentError("model_vehicle", f"expected a qpmpc.Vehicle (or None), got {type(model_vehicle).__name__}")
        extra = tuple(constraints)
        for i, c in enumerate(extra):
            if not isinstance(c, Constraint):
                raise InvalidArgumentError(f"constraints[{i}]", f"expected a qpmpc.constraints.Constraint, got {type(c).__name__}")
        self.mission = mission
        self.settings = st = settings or MPCSettings()
        self.control_dt = 1.0 / rate
        # the navigation's stated white-noise sigmas (position m, velocity m/s, attitude rad, rate
        # rad/s): the identification's residual floors grow with them (qpmpc/health.py)
        self._noise_floors = nav_noise_floors(nav_noise, self.control_dt)
        # the knots keep their length in seconds whatever the rate, and are never finer than the
        # control period (the time a command is held)
        self.dt = max(float(st.dt) if st.dt is not None else DEFAULT_KNOT_DT, self.control_dt)
        self.N = N = int(st.horizon)
        self.knot_dt = np.minimum(self.dt * st.dt_growth ** np.arange(N), max(st.dt_max, self.dt))
        self.uniform = bool(np.all(self.knot_dt == self.dt))
        self.vehicle = veh = model_vehicle or mission.vehicle
        self.dyn = Dynamics(RigidBodyModel.from_vehicle(veh), self.dt)
        self._mass_full = float(veh.mass)
        self._tank_kg = None if veh.propellant_mass is None else float(veh.propellant_mass)
        self._burn_per_Ns = 1.0 / (float(veh.isp) * G0)
        #: propellant burned [kg] as the controller counts it: every command it sent or observed
        #: (``step``'s and ``observe``'s pairing), a thruster identified stuck on at its identified
        #: force instead, at most the tank. The planning and identification models' mass is the
        #: full vehicle's less this (to ``MASS_FOLLOW_TOL``). None: the vehicle does not model its
        #: tank, and the mass stays the vehicle's.
        self.propellant_used_kg: float | None = None if self._tank_kg is None else 0.0
        #: the time [s] the count fell to the controller's reserve (``RESERVE_TANK_FRACTION``):
        #: from then on it stops and holds at ``reserve_hold`` (position and attitude where it
        #: was then); None: not reached (or no tank modelled)
        self.reserve_at: float | None = None
        self.reserve_hold: np.ndarray | None = None
        #: [m/s] the speed the propellant count allows (:meth:`propellant_speed_cap`; inf without
        #: a tank), set each step with the reserve check
        self.speed_cap = math.inf
        self._cap_from = (math.inf, 0.0)  # (measured speed [m/s], its time [s]) of the last check
        self._cancel_cache: tuple | None = None
        self.nu = veh.n_thrusters
        self.f_max = veh.f_max.copy()
        self.nd, self.nuu = NDX + self.n_s, self.nu + self.n_vs
        #: what set_health was told (True = usable); kept by reset()
        self.told_healthy = np.ones(self.nu, dtype=bool)
        #: the mask the QP plans with: told and not inferred failed
        self.health = np.ones(self.nu, dtype=bool)
        self.inferred_failed = np.zeros(self.nu, dtype=bool)
        self.v_max, self.w_max = mission.limits.v_max, mission.limits.w_max
        self.path = Polyline(mission.positions, np.array([p.r_in for p in mission.points]))
        self.ellipsoids = EllipsoidSet.from_ellipsoids(mission.station.keep_outs)
        self.qp_failures = 0  #: steps whose QP was not solved to tolerance
        self.qp_inexact = 0  #: of those, budget-terminated plans that passed the re-check and were used
        #: optional callable given a :class:`~qpmpc.qp.QPRecord` after every solve (benchmarks, C export)
        self.record_qp = None
        # the QP: constraints and cost declare their pattern once, then write values every step
        self.constraints = self._constraints() + [SlackSigns()] + list(extra)
        self.cost = self._cost()
        self._build_qp()
        self.traj = Trajectory(self.dyn, self.knot_dt, self.dt, self.uniform, self.control_dt, self.layout)
        self._knot_times = self.traj.knot_times
        # the QP data the backend was set up with (OSQP's scaling depends on it): reset() restores it
        self._qp0 = (self.qp.P.values.copy(), self.qp.A.values.copy(), self.qp.q.copy(), self.qp.l.copy(), self.qp.u.copy())
        self._new_backend()
        self._u_prev = np.zeros(self.nu)
        #: the command the input-rate cost pairs with: the last one sent, less a probe pulse
        self._u_rate_prev = np.zeros(self.nu)
        self._probe_reset()
        self._x_prev: np.ndarray | None = None
        self._t_prev: float | None = None  # time of _x_prev (the identification's pairing)
        self._t_last: float | None = None  # latest time given to step / observe / resume
        self._t_stepped: float | None = None  # latest time given to step
        # the planning model: the nominal one until the identification names a fault
        self.plan_dyn = self.dyn
        self._fault_key: tuple = ((), (), False, False)
        self.stuck_on_force = np.zeros(self.nu)  #: identified stuck-on force [N] (0: not stuck on)
        self.thrust_scale = np.ones(self.nu)  #: identified thrust factor the plan's B uses
        self.mass_scale = 1.0  #: identified true / model mass the plan uses
        self.inertia_scale = 1.0  #: identified true / model inertia the plan uses
        self._u_lo = np.zeros(self.nu)
        self._u_hi = self.f_max.copy()
        self._degradation_key = None
        self.estimator = None
        if st.estimate_health:
            from .health import ThrusterHealthEstimator

            self.estimator = ThrusterHealthEstimator(self.dyn, self.control_dt, **self._noise_floors)

    # ---- the QP's parts ------------------------------------------------------------------------
    def _constraints(self) -> list[Constraint]:
        """The mode's constraint objects, in registration order (the default set)."""
        st = self.settings
        self._dyn_rows = DynamicsRows(self.dyn, self.knot_dt, _structural_mask(self.dyn))
        return [self._dyn_rows,
                InputBounds(self.f_max, self._speed_bounds if self.n_vs else None),
                VelocityRateBoxes(lambda ctx: self._box_limits(ctx.tk)),
                KeepOutRows(self.ellipsoids, st.keepout_rows, st.keepout_reach, st.keepout_margin),
                KeepInTube(self.path, st.tube_sides, st.tube_guard, st.tube_reach,
                           lambda ctx: self._tube_segments(ctx.tk, ctx.pbar))]

    def _cost(self) -> Cost:
        raise NotImplementedError

    def _build_qp(self) -> None:
        """Lay out the rows, let every part declare its pattern, freeze it, bind the values."""
        N, cons = self.N, self.constraints
        groups = [g for c in cons for g in c.row_groups(N, self.nd, self.nuu)]
        slack_groups = BASE_SLACK_GROUPS + tuple(c.slack_group for c in cons if c.slack_group is not None)
        self.layout = lay = Layout.build(N, self.nd, self.nu, self.nuu, self.n_s, slack_groups, groups)
        self.rows = dict(lay.rows)
        self.n_var, self.n_con = lay.n_var, lay.n_con
        self.n_tube = self.settings.tube_sides + 2
        self.ix, self.iu, self.isl = lay.ix, lay.iu, lay.isl
        A = SparseBuilder((lay.n_con, lay.n_var))
        for c in cons:
            c.declare(lay, A)
        A.freeze()
        P = SparseBuilder((lay.n_var, lay.n_var), upper=True)
        self.cost.declare(lay, P)
        P.freeze()
        self.qp = QPData(P, np.zeros(lay.n_var), A, np.full(lay.n_con, -np.inf), np.full(lay.n_con, np.inf))
        for c in cons:
            c.bind(lay, self.qp)
        self.cost.bind(lay, self.qp)
        one_sided = any(g.kind == "hard" and g.name not in ("init", "dyn", "thrust") for g in groups)
        self.check = SolutionCheck(lay, A, one_sided_hard=one_sided)
        self._slack_groups = lay.slack_groups
        self._reporting = [c for c in cons if c.info is not None]

    def _new_backend(self) -> None:
        st = self.settings
        opts = {"rho": st.osqp_rho, **st.solver_settings} if st.solver in ("osqp", "osqp+piqp") else dict(st.solver_settings)
        self.backend = make_backend(st.solver, self.qp, **opts)
        if st.time_limit or st.max_iter:
            self.backend.set_limits(max_iter=st.max_iter, time_limit=st.time_limit or None)

    # ---- public API ----------------------------------------------------------------------------
    def set_health(self, healthy) -> None:
        """Tell the controller which thrusters work (``False`` = known failed, forced to 0 N).

        What it is told is kept (also by :meth:`reset`); the QP plans with the told mask less the
        thrusters its own estimate has inferred failed.
        """
        h = np.asarray(healthy)
        if h.shape != (self.nu,) or h.dtype.kind not in "bui" or not np.all((h == 0) | (h == 1)):
            raise InvalidArgumentError("healthy", f"expected {self.nu} booleans (True = usable), got {np.asarray(healthy).tolist()!r}")
        self.told_healthy = h.astype(bool)
        self.health = self.told_healthy & ~self.inferred_failed
        self._refresh_bounds()

    @property
    def believed_failed(self) -> tuple:
        """Indices of the thrusters the controller plans without (told or inferred), ascending."""
        return tuple(int(i) for i in np.flatnonzero(~self.health))

    @property
    def knot_times(self) -> np.ndarray:
        """Offsets of the knots from the plan's start [s], shape ``(N + 1,)``."""
        return self._knot_times

    # ---- what a recovery supervisor uses ---------------------------------------------------------
    def observe(self, x, t, u_sent) -> None:
        """The controller was not stepped this period: fold in the measurement anyway.

        ``x`` is the measured 13-state at ``t`` [s] and ``u_sent`` the command that was sent over
        ``[t - dt, t)`` (by the fallback or a supervisor). The identification gets the one-step
        residual from the previous measurement (of a step or an observe) under ``u_sent``, exactly
        as :meth:`step` forms it, and ``(x, t, u_sent)`` become what the next ``step`` /
        ``observe`` pairs with: a ``step`` at a later time pairs the last observed state with the
        last observed command unless it is given ``u_sent=`` (what was really sent since); a
        ``step`` at the same ``t`` forms no residual (the pair was folded in here). An unusable
        ``x`` (non-finite, quaternion norm off) forms no residual and is not paired with.
        The plan is left as it is (:meth:`resume` forgets it).

        Raises :class:`~qpmpc.errors.InvalidArgumentError` for a ``t`` that is not finite or is
        earlier than the latest step / observe, an ``x`` that is not 13 numbers, or a ``u_sent``
        that is not ``n`` finite forces within ``[0, f_max]``.
        """
        t = self._check_time(t)
        x = _check_state_shape(x)
        u = self._check_command(u_sent, "u_sent")
        self._t_last = t
        if _state_problem(x):
            self._x_prev, self._t_prev, self._u_prev = None, t, u
            self._u_rate_prev = u
            return
        gap = self._pairing(t)
        self._u_prev = self._u_rate_prev = u
        if gap is not None:
            self._identify(x, gap, None)
        self._check_reserve(x, t)
        self._x_prev, self._t_prev = x.copy(), t

    def needs_excitation(self) -> np.ndarray:
        """``(n,)`` bool: thrusters whose off/scale state the identification cannot judge yet
        (not commanded enough recently); all False without an estimator."""
        if self.estimator is None:
            return np.zeros(self.nu, dtype=bool)
        return np.asarray(self.estimator.needs_excitation(), dtype=bool).copy()

    @property
    def fault_estimate(self) -> dict:
        """The identification's ``{"3": "off" | "on" | "scale:<F>"}`` (``{}`` without an estimator)."""
        return {} if self.estimator is None else dict(self.estimator.fault_estimate())

    @property
    def limits(self) -> tuple[float, float]:
        """The velocity and body-rate limits the plans use ``(v_max, w_max)`` [m/s, rad/s]."""
        return self.v_max, self.w_max

    def set_limits(self, v_max=None, w_max=None) -> None:
        """Degraded limits for the following plans: each velocity component [m/s] and body rate
        [rad/s]. ``None`` keeps that limit as it is; a value must be a finite number > 0 and not
        above the mission's (:class:`~qpmpc.errors.InvalidArgumentError` otherwise). Pass the
        mission's values to restore them. Flyby's progress-speed profile is rebuilt with them."""
        lim = self.mission.limits
        v = self.v_max if v_max is None else argument_number("v_max", v_max, low=0.0, low_open=True, high=lim.v_max)
        w = self.w_max if w_max is None else argument_number("w_max", w_max, low=0.0, low_open=True, high=lim.w_max)
        if (v, w) != (self.v_max, self.w_max):
            self.v_max, self.w_max = v, w
            self._limits_changed()

    def resume(self, x, t) -> None:
        """Plan again from the measured state ``x`` at ``t`` after a hold.

        Forgets the plan and its warm start, not the identification nor what :meth:`set_health`
        was told (nor :meth:`set_limits`). Flyby: the progress continues from the vehicle's
        projection on the path near the last progress (never back to the start, never past an
        inspection point not yet passed). Linger: the rest of the schedule is re-timed from ``t``
        (the arrivals still to come shift by the time spent since the last step, and later if the
        leg from where the vehicle is cannot be flown in time; ``schedule.delays``). The next
        :meth:`step` may be at ``t``. Raises :class:`~qpmpc.errors.InvalidArgumentError` for a bad
        ``t`` or an ``x`` that is not a usable 13-state.
        """
        t = self._check_time(t)
        x = _check_state_shape(x)
        problem = _state_problem(x)
        if problem:
            raise InvalidArgumentError("x", f"cannot resume from it: {problem}")
        x = x.copy()
        x[3:7] /= np.linalg.norm(x[3:7])
        self.traj.clear()
        self._resume_mode(x, t)
        self._t_last = t

    def reset(self):
        """Forget the plan, the warm start, the solver's internal state and the health estimate.

        What :meth:`set_health` was told is kept (a thruster told failed stays failed); what the
        estimate inferred is forgotten. The backend is set up afresh (its last iterate and adapted
        rho would otherwise make the first solves differ from a new controller's); this is the
        only ``setup()`` after construction and never happens inside ``step``.
        """
        qp = self.qp
        qp.P.values[:], qp.A.values[:] = self._qp0[0], self._qp0[1]
        qp.q[:], qp.l[:], qp.u[:] = self._qp0[2], self._qp0[3], self._qp0[4]
        self._new_backend()
        self.traj.clear()
        self._u_prev = np.zeros(self.nu)
        self._u_rate_prev = np.zeros(self.nu)
        self._probe_reset()
        self._x_prev = None
        self._t_prev = self._t_last = self._t_stepped = None
        self.qp_failures = 0
        self.qp_inexact = 0
        if self.estimator is not None:
            self.estimator.reset()
        self.inferred_failed[:] = False
        self.health = self.told_healthy.copy()
        if self.propellant_used_kg is not None:  # a new controller's full tank
            self.propellant_used_kg = 0.0
            self.reserve_at, self.reserve_hold = None, None
            self.speed_cap = math.inf
            self._cap_from = (math.inf, 0.0)
            self._follow_mass(self._mass_full)
        self._set_fault_model(np.zeros(self.nu), np.ones(self.nu), 1.0, 1.0)
        self._refresh_bounds()

    def step(self, x, t, u_sent=None) -> ControlOutput:
        """One control step from the measured 13-state ``x`` at time ``t`` [s].

        ``u_sent``: the command really sent since the previous step / observe, when it was not
        the one that returned (a supervisor's); it is what the identification's residual and the
        input-rate cost pair with (default: the last command returned or observed).

        Raises :class:`~qpmpc.errors.InvalidArgumentError` for a ``t`` that is not a finite real
        number or is earlier than the previous step's, and for an ``x`` that is not 13 real
        numbers. Non-finite entries or a quaternion norm off 1 by more than
        :data:`QUAT_NORM_TOL` make a failed step instead (a sensor fault: the shifted previous
        plan's command, status ``NON_FINITE``). A jump forward by more than the horizon's span
        re-initializes the plan from the reference (the work per step stays bounded).
        An interrupt (SIGINT) during the solve is raised as ``KeyboardInterrupt``.
        """
        t_start = time.perf_counter()
        t = self._check_time(t)
        x = _check_state_shape(x)
        if u_sent is not None:
            self._u_prev = self._u_rate_prev = self._check_command(u_sent, "u_sent")
        self._t_last = self._t_stepped = t
        problem = _state_problem(x)
        if problem:
            return self._blind_step(t, t_start, SolveResult(SolveStatus.NON_FINITE, message=problem))
        self._shift(x, t)
        info = None
        for it in range(self.settings.sqp_iterations):
            info = self._iterate(x, t, t_start, it)
            if isinstance(info, ControlOutput):  # a failed solve: the shifted previous plan
                return info
        u0 = self._command(self.traj.ubar[0, :self.nu])
        u_send = self._probe(u0)
        self._u_prev, self._u_rate_prev = u_send, u0
        self._x_prev, self._t_prev = x.copy(), t
        return ControlOutput(u_send.copy(), self.traj.plan(t, self.dt), info)

    # ---- probing thrusters the identification cannot judge (MPCSettings.probe_after_fault) -----
    def _probe_reset(self) -> None:
        self._probe_known: frozenset = frozenset()  # the believed-failed set the queue was made for
        self._probe_queue: list[int] = []
        self._probe_done: set[int] = set()
        self._probe_pulse: np.ndarray | None = None
        self._probe_left = 0
        self._probe_quiet = 0
        #: probe pulses fired (each: PROBE_STEPS steps of one thruster, wrench-cancelled)
        self.probes = 0

    def _probe(self, u: np.ndarray) -> np.ndarray:
        """``u`` plus a probe pulse where one is due (see ``MPCSettings.probe_after_fault``)."""
        if not self.settings.probe_after_fault or self.estimator is None:
            return u
        known = frozenset(self.believed_failed)
        if known - self._probe_known:  # a new fault: every thruster not judged since gets a probe
            self._probe_known = known
            need = self.needs_excitation()
            self._probe_queue = [int(j) for j in np.flatnonzero(need & self.health & (self.stuck_on_force <= 0))
                                 if int(j) not in self._probe_done]
        if self._probe_left > 0:
            out = u + self._probe_pulse
            if np.all(out <= self.f_max * self.health + 1e-12):
                self._probe_left -= 1
                if self._probe_left == 0:
                    self._probe_quiet = PROBE_QUIET_STEPS
                return out
            self._probe_left, self._probe_quiet = 0, PROBE_QUIET_STEPS  # no room: the rest of it is dropped
            return u
        if self._probe_quiet > 0:
            self._probe_quiet -= 1
            return u
        from .health import cancelled_pulse

        while self._probe_queue:
            j = self._probe_queue.pop(0)
            self._probe_done.add(j)
            if not self.health[j]:
                continue
            p = cancelled_pulse(self.dyn.model.allocation, self.health & (self.stuck_on_force <= 0), j,
                                PROBE_FRACTION * float(self.f_max[j]), PROBE_FRACTION * self.f_max)
            if p is None or np.any(u + p > self.f_max * self.health + 1e-12):
                continue
            self._probe_pulse, self._probe_left = p, PROBE_STEPS - 1
            self.probes += 1
            if self._probe_left == 0:
                self._probe_quiet = PROBE_QUIET_STEPS
            return u + p
        return u

    def _check_time(self, t) -> float:
        t = argument_number("t", t)
        last = self._t_last if self._t_last is not None else self.traj.t_plan
        if self.traj.t_plan is not None and last is not None:
            last = max(last, self.traj.t_plan)
        if last is not None and t < last:
            raise InvalidArgumentError("t", f"time went backwards: {t!r} s after a step at {last!r} s "
                                            "(call reset() to start again)")
        return t

    def _check_command(self, u, name: str) -> np.ndarray:
        try:
            if isinstance(u, (str, bytes)):
                raise TypeError
            arr = np.array(u, dtype=float)
        except (TypeError, ValueError, OverflowError):
            raise InvalidArgumentError(name, f"expected {self.nu} thruster forces [N], got {u!r}") from None
        if arr.shape != (self.nu,) or not np.all(np.isfinite(arr)):
            raise InvalidArgumentError(name, f"expected {self.nu} finite thruster forces [N], got {np.asarray(u).tolist()!r}")
        if np.any(arr < -1e-6) or np.any(arr > self.f_max + 1e-6):
            raise InvalidArgumentError(name, f"forces must be within [0, f_max] per thruster, got {arr.tolist()!r}")
        return np.clip(arr, 0.0, self.f_max)

    # ---- the identification and the planning model it gives ------------------------------------
    def _pairing(self, t: float) -> float | None:
        """The residual's span ``t - t_prev`` [s] if the previous measurement pairs with ``t``
        (the identification's residual and the propellant count are formed over it)."""
        if (self.estimator is None and self.propellant_used_kg is None) or self._x_prev is None or self._t_prev is None:
            return None
        gap = t - self._t_prev
        if not gap > 1e-9 or gap > MAX_RESIDUAL_PERIODS * self.control_dt * (1.0 + 1e-9):
            return None
        return gap

    def _identify(self, x: np.ndarray, gap: float, pred) -> bool:
        """Fold one residual (previous measurement and command -> ``x`` over ``gap``) into the
        estimate; update the mask and the planning model. True if the planning model changed."""
        lighter = self._count_burn(gap)
        if self.estimator is None:
            return lighter
        failed = self.estimator.update(self._x_prev, self._u_prev, x, pred=pred, dt=gap)
        if not np.array_equal(failed, self.inferred_failed):  # the identification's judgement, both ways
            self.inferred_failed = failed
            self.health = self.told_healthy & ~self.inferred_failed
        changed = self._set_fault_model(*self.estimator.parameters())
        self._refresh_bounds()
        return changed or lighter

    def _count_burn(self, gap: float) -> bool:
        """Add the propellant of the command held over the last ``gap`` [s] (a thruster
        identified stuck on at its force) to :attr:`propellant_used_kg`; when the mass it leaves
        has moved by more than ``MASS_FOLLOW_TOL`` from the model's, rebuild the models with it.
        True if they were rebuilt. (Without it a stuck-on thruster fought by its canceller, 1 N
        for 110 s, left the models 4 % heavier than the vehicle; the residual that mismatch gave
        restarted the identification's window while the canceller was commanded at full thrust
        throughout, where "canceller off" fits as well as "stuck on" and is cheaper: the
        canceller was named off and the controller stopped using it, 15 s before the tank ran
        dry; the 12 stuck-on flights of benchmarks/identify_sweep.py, thrusters 2 and 3.)"""
        if self.propellant_used_kg is None:
            return False
        f = np.where(self.stuck_on_force > 0.0, self.stuck_on_force, self._u_prev)
        self.propellant_used_kg = min(self.propellant_used_kg + float(np.sum(f)) * float(gap) * self._burn_per_Ns,
                                      self._tank_kg)
        m_now = self._mass_full - self.propellant_used_kg
        if abs(m_now - float(self.dyn.model.mass)) <= MASS_FOLLOW_TOL * self._mass_full:
            return False
        self._follow_mass(m_now)
        return True

    def cancel_thrust_n(self) -> float:
        """[N] the least total thrust of the usable thrusters (healthy, not stuck on) that cancels
        the wrench of the thrusters identified stuck on (an LP over the planning model's
        allocation, no upper bounds); 0 with none stuck on, and all the usable thrust when nothing
        cancels it."""
        on = self.stuck_on_force > 0.0
        if not on.any():
            return 0.0
        usable = self.health & ~on
        M = np.asarray(self.plan_dyn.model.allocation, dtype=float)
        key = (self.stuck_on_force.tobytes(), usable.tobytes(), M.tobytes())  # what the LP reads
        if self._cancel_cache is not None and self._cancel_cache[0] == key:
            return self._cancel_cache[1]
        from scipy.optimize import linprog

        cols = np.flatnonzero(usable)
        cancel = float(np.sum(self.f_max[cols]))
        # without upper bounds: an identified force a hair above f_max (0.52 N of 0.5) still
        # costs its canceller about as much (the bounded LP has no solution then)
        if len(cols):
            res = linprog(np.ones(len(cols)), A_eq=M[:, cols], b_eq=-M[:, on] @ self.stuck_on_force[on],
                          bounds=(0.0, None), method="highs")
            if res.status == 0:
                cancel = float(np.sum(np.maximum(res.x, 0.0)))
        self._cancel_cache = (key, cancel)
        return cancel

    def _reserve_terms(self, w: float = 0.0) -> tuple[float, float]:
        """The controller's reserve as ``r0 + r1 |v|`` [kg, kg s/m] at the body rate ``|w|``
        [rad/s] (see ``RESERVE_TANK_FRACTION``)."""
        burn = float(np.sum(self.stuck_on_force)) + self.cancel_thrust_n()  # [N] while stuck on
        r0 = RESERVE_TANK_FRACTION * self._tank_kg + burn * (RESERVE_EXTRA_S + w / RESERVE_ANG_DECEL_RADPS2) * self._burn_per_Ns
        r1 = (RESERVE_STOP_FACTOR * float(self.dyn.model.mass) + burn / RESERVE_DECEL_MPS2) * self._burn_per_Ns
        return r0, r1

    def propellant_reserve_kg(self, x: np.ndarray) -> float | None:
        """The controller's reserve [kg] at the measured state ``x`` (see ``RESERVE_TANK_FRACTION``);
        None without a tank."""
        if self._tank_kg is None:
            return None
        x = np.asarray(x, dtype=float)
        r0, r1 = self._reserve_terms(float(np.linalg.norm(x[10:13])))
        return r0 + r1 * float(np.linalg.norm(x[7:10]))

    def propellant_speed_cap(self) -> float:
        """[m/s] the speed the controller may fly with what its count leaves: the largest whose
        reserve, its stop's share ``RESERVE_SPEED_MARGIN`` times, fits in it, at least the hold speed (with
        ``v_max`` and the flyby's speed profile, the plans' velocity and progress-speed limits;
        ``inf`` without a tank)."""
        if self._tank_kg is None or self.propellant_used_kg is None:
            return math.inf
        r0, r1 = self._reserve_terms()
        left = self._tank_kg - self.propellant_used_kg
        v = (left - r0) / (RESERVE_SPEED_MARGIN * r1)
        return float(max(v, self.settings.hold_speed))

    def _speed_caps(self, tk: np.ndarray):
        """The tank's speed limit per stage ``(N,)``: from the measured speed down to
        :attr:`speed_cap` at ``RESERVE_DECEL_MPS2`` (a cap that fell below the speed is reached
        as the reserve's stop would, not at stage 1: the soft box's slack made OSQP's solution
        inaccurate, and the monitor latched on QP failures); ``inf`` (a scalar) without a tank.
        The velocity boxes take it as they take ``v_max`` (per component), the flyby's progress
        speed as its bound."""
        if not math.isfinite(self.speed_cap):
            return math.inf
        v0, t0 = self._cap_from
        return np.maximum(self.speed_cap, v0 - RESERVE_DECEL_MPS2 * (np.asarray(tk, dtype=float) - t0))

    def _v_box(self, tk: np.ndarray):
        """The velocity box away from holds per stage: ``v_max`` lowered to the tank's
        :meth:`_speed_caps` (a scalar ``v_max`` without a tank)."""
        return np.minimum(self.v_max, self._speed_caps(tk))

    def _check_reserve(self, x: np.ndarray, t: float) -> bool:
        """Latch :attr:`reserve_at` when the count has fallen to the reserve (True the step it
        does); set :attr:`speed_cap`."""
        if self.propellant_used_kg is None or self.reserve_at is not None or not np.all(np.isfinite(x)):
            return False
        self.speed_cap = self.propellant_speed_cap()
        self._cap_from = (float(np.linalg.norm(x[7:10])), float(t))
        if self._tank_kg - self.propellant_used_kg > self.propellant_reserve_kg(x):
            return False
        self.reserve_at = float(t)
        hold = x.copy()
        hold[3:7] /= np.linalg.norm(hold[3:7])
        hold[7:13] = 0.0
        self.reserve_hold = hold
        return True

    @property
    def holding_on_reserve(self) -> bool:
        """The controller has reached its propellant reserve and holds where it was then."""
        return self.reserve_hold is not None

    def _follow_mass(self, mass: float) -> None:
        """Rebuild the nominal model with ``mass`` (inertia and allocation as they are: the
        tank is at the centre of mass), the identification's with it, and the planning model."""
        m = self.dyn.model
        if float(m.mass) == float(mass):
            return
        self.dyn = Dynamics(RigidBodyModel(float(mass), np.asarray(m.inertia), np.asarray(m.allocation)), self.dt)
        if self.estimator is not None:
            self.estimator.set_dynamics(self.dyn)
        self._fault_key = None  # rebuild the planning model from the new nominal one
        self._set_fault_model(self.stuck_on_force, self.thrust_scale, self.mass_scale, self.inertia_scale)

    def _set_fault_model(self, on_force, scale, mass_scale, inertia_scale) -> bool:
        """Plan with the identified vehicle: the thrust scales in ``B``, the mass and inertia
        factors in the model, the stuck-on forces as fixed inputs. Rebuilt only when a member
        appears or goes, or a value moves by more than :data:`FAULT_MODEL_TOL`."""
        on_force = np.asarray(on_force, dtype=float)
        scale = np.asarray(scale, dtype=float)
        key = (tuple(np.flatnonzero(on_force > 0)), tuple(np.flatnonzero(scale != 1.0)), mass_scale != 1.0, inertia_scale != 1.0)

        def moved(a, b):
            return np.any(np.abs(np.asarray(a) - np.asarray(b)) > FAULT_MODEL_TOL * np.maximum(np.abs(b), 1e-9))

        if key == self._fault_key and not (moved(on_force, self.stuck_on_force) or moved(scale, self.thrust_scale)
                                           or moved(mass_scale, self.mass_scale) or moved(inertia_scale, self.inertia_scale)):
            return False
        self._fault_key = key
        self.stuck_on_force = on_force.copy()
        self.thrust_scale = scale.copy()
        self.mass_scale, self.inertia_scale = float(mass_scale), float(inertia_scale)
        nominal = not (any(key[:2]) or key[2] or key[3])
        if nominal:
            self.plan_dyn = self.dyn
        else:
            m = self.dyn.model
            self.plan_dyn = Dynamics(RigidBodyModel(m.mass * self.mass_scale, np.asarray(m.inertia) * self.inertia_scale,
                                                    np.asarray(m.allocation) * self.thrust_scale[None, :]), self.dt)
        self.traj.dyn = self.plan_dyn
        self._on_fault_model()
        return True

    def _on_fault_model(self) -> None:
        """Hook: the planning model changed (the costs' weights may depend on it)."""

    def _refresh_bounds(self) -> None:
        """The thrust bounds the QP plans with: ``[0, f_max]`` for a usable thruster, ``[0, 0]``
        for one known or identified off, ``[F, F]`` for one identified stuck on at ``F`` (its
        wrench is known and cannot be commanded away: a fixed input, so its cost terms are
        constant and do not shape the plan)."""
        hi = self.f_max * self.health
        lo = np.zeros(self.nu)
        on = self.stuck_on_force > 0
        hi[on] = lo[on] = self.stuck_on_force[on]
        self._u_lo, self._u_hi = lo, hi
        tr = self.traj
        if tr.ubar is not None:
            np.clip(tr.ubar[:, :self.nu], lo, hi, out=tr.ubar[:, :self.nu])
        key = (lo.tobytes(), hi.tobytes(), self._fault_key, self.thrust_scale.tobytes())
        if key != self._degradation_key:
            first = self._degradation_key is None
            self._degradation_key = key
            if not first or self.degraded:
                self._degradation_changed()

    def _degradation_changed(self) -> None:
        """Hook: the usable thrusters or the planning model changed (flyby re-plans its attitude)."""

    @property
    def degraded(self) -> bool:
        """True once the plan uses fewer or different thrusters than the nominal vehicle's."""
        return bool(np.any(~self.health) or np.any(self.stuck_on_force > 0) or np.any(self.thrust_scale != 1.0))

    def _command(self, u_plan: np.ndarray) -> np.ndarray:
        """The command sent for the plan's first input: within ``[0, f_max]``, 0 for a thruster
        planned without, and 0 for one stuck on (its force is the plan's fixed input, not a
        command). A scaled thruster's planned input is already its command (the scale is in
        the plan's ``B``), so it delivers what the plan assumed."""
        u = np.clip(u_plan, 0.0, self.f_max * self.health)
        u[self.stuck_on_force > 0] = 0.0
        return u

    # ---- one step ------------------------------------------------------------------------------
    def _shift(self, x: np.ndarray, t: float) -> None:
        """The linearization trajectory for this step (first step, jump past the end, or shift)."""
        tr = self.traj
        if tr.xbar is not None and t - tr.t_plan > self._knot_times[-1]:
            # a jump past the plan's end: nothing of the old plan is left to shift (and shifting
            # would integrate once per knot of the gap). Start again from the reference, keeping
            # the health estimate; no residual across the gap (_pairing: too long), unless observe()
            # kept the pairing fresh.
            tr.clear()
            tr.start(self._restart_guess(x, t), t)
        elif tr.xbar is None:
            tr.start(self._initial_guess(x, t), t)
            self._refresh_bounds()
        else:
            tr.shift_warm_start(tr.shift(t))

    def _iterate(self, x: np.ndarray, t: float, t_start: float, it: int):
        """One QP: linearize, write, solve, check, read back. Returns the step's
        :class:`StepInfo`, or the failed step's :class:`ControlOutput`."""
        N, tr = self.N, self.traj
        tl0 = time.perf_counter()
        xb, ub = tr.xbar, tr.ubar
        # on the first iteration also the one-step prediction of the measured state from the
        # previous measurement and command (for the thruster health estimate)
        # (the batched prediction is the nominal model's: only while the plan uses it, over one period)
        gap = self._pairing(t) if it == 0 else None
        batched = gap is not None and self.plan_dyn is self.dyn and abs(gap - self.control_dt) <= 1e-6 * self.control_dt
        xf_all, Ak, Bk = tr.linearize((self._x_prev, self._u_prev) if batched else None)
        if gap is not None and self._identify(x, gap, xf_all[N + 1] if batched else None):
            # the planning model changed: linearize with it (inputs projected on its bounds)
            xf_all, Ak, Bk = tr.linearize(None)
            xb, ub = tr.xbar, tr.ubar
        if it == 0:
            self._check_reserve(x, t)
        tk = t + self._knot_times[1:]
        ref = self.cost.reference(tk)
        # every error state of the step in one call: the initial-state error x (-) xbar_0, the
        # dynamics defects f(xbar_k, ubar_k) (-) xbar_{k+1}, and (linger) xbar_k (-) ref_k
        if ref is None:
            E = state_error(np.concatenate([x[None], xf_all[:N]]), xb)
        else:
            E = state_error(np.concatenate([x[None], xf_all[:N], xb[1:]]), np.concatenate([xb, ref]))
        tl1 = time.perf_counter()
        ctx = StepContext(t, tk, x, xb, ub, xb[1:, 0:3], Ak, Bk, E, tr.sbar,
                          self._s_measured(x) if self.n_s else None, self.health, self._u_rate_prev,
                          self._u_lo, self._u_hi)
        for c in self.constraints:
            c.update(ctx)
        Px = self.cost.update(ctx)
        Ax = self.qp.A.data()
        tu0 = time.perf_counter()
        problem = self.backend.update(Px=Px, Ax=Ax)
        update_ms = 1e3 * (time.perf_counter() - tu0)  # OSQP's own work: copying and refactoring the KKT
        if problem is not None:
            return self._failed(x, t, t_start, SolveResult(SolveStatus.ERROR, message=problem), tl1 - tl0, time.perf_counter() - tl1)
        zw, yw = tr.warm_start_for(self.backend)
        try:
            z, y, res = self.backend.solve()
        except Exception as exc:  # noqa: BLE001 - a backend must not take the controller down
            z, y = None, None
            res = SolveResult(SolveStatus.ERROR, message=f"{type(exc).__name__}: {exc}")
        t_after = time.perf_counter()
        if self.record_qp is not None:
            self._record(t, zw, yw, z, y, res)
        build_ms = 1e3 * (t_after - tl1) - res.solve_ms - update_ms
        res, usable = self.check(z, res, Ax, self.qp.l, self.qp.u)
        if not usable:
            return self._failed(x, t, t_start, res, tl1 - tl0, build_ms / 1e3)
        if not res.status.ok:
            # stopped by the iteration budget (or inaccurate) but finite and within the hard
            # rows: a usable, suboptimal plan. Not solved to tolerance, so it still counts.
            self.qp_failures += 1
            self.qp_inexact += 1
        tr.read_back(z, y, self._u_hi, self._u_lo)
        smax = z[self.layout.slack_slice].reshape(N, self.layout.n_slack).max(axis=0)
        slack = {g: max(float(smax[i]), 0.0) for i, g in enumerate(self._slack_groups)}
        for c in self._reporting:
            slack.update(c.info)
        total = 1e3 * (time.perf_counter() - t_start)
        return StepInfo(res, False, slack, 1e3 * (tl1 - tl0), build_ms, total, it + 1, update_ms, self.believed_failed)

    def _record(self, t: float, zw, yw, z, y, res: SolveResult) -> None:
        """Hand the QP just solved, its warm start and its answer to ``self.record_qp``."""
        qp = self.qp
        self.record_qp(QPRecord(float(t), qp.P.matrix(), qp.q.copy(), qp.A.matrix(), qp.l.copy(), qp.u.copy(),
                                None if zw is None else np.array(zw), None if yw is None else np.array(yw),
                                None if z is None else np.array(z), None if y is None else np.array(y),
                                res.status.value, int(res.iterations)))

    # ---- failed steps --------------------------------------------------------------------------
    def _failed(self, x: np.ndarray | None, t, t_start, res: SolveResult, lin_s: float, build_s: float) -> ControlOutput:
        """A failed step: keep the shifted previous plan, drop the warm start and send the plan's
        first command (no thrust before any plan). ``x`` is the step's measurement (None if it was
        unusable): the next step's health residual pairs it with this command."""
        self.qp_failures += 1
        tr = self.traj
        tr.forget_warm_start()
        total = 1e3 * (time.perf_counter() - t_start)
        info = StepInfo(res, True, {g: float("nan") for g in self._slack_groups}, 1e3 * lin_s, 1e3 * build_s, total, 1,
                        believed_failed=self.believed_failed)
        self._x_prev = None if x is None else x.copy()
        self._t_prev = t
        if tr.xbar is None:  # nothing to fall back on yet: no thrust
            self._u_prev = np.zeros(self.nu)
            self._u_rate_prev = self._u_prev
            return ControlOutput(np.zeros(self.nu), Plan(t, self.dt, np.full((self.N + 1, 13), np.nan),
                                                         np.zeros((self.N, self.nu)), offsets=self._knot_times.copy()), info)
        u0 = self._command(np.nan_to_num(tr.ubar[0, :self.nu], nan=0.0))
        self._u_prev = self._u_rate_prev = u0
        return ControlOutput(u0.copy(), tr.plan(t, self.dt), info)

    def _blind_step(self, t: float, t_start: float, res: SolveResult) -> ControlOutput:
        """A step whose measured state is unusable: shift the previous plan without a measurement
        (past its end there is nothing to shift: dropped, zero thrust until a usable state
        re-initializes it) and fail; never a health residual from it."""
        tr = self.traj
        if tr.xbar is not None:
            if t - tr.t_plan > self._knot_times[-1]:
                tr.drop(t)
            else:
                tr.shift(t)
                tr.x_ext = None
                tr.z_warm = tr.y_warm = None
        return self._failed(None, t, t_start, res, 0.0, 0.0)

    # ---- mode hooks ----------------------------------------------------------------------------
    def _initial_guess(self, x: np.ndarray, t: float):
        """Linearization trajectory ``(xs, us, ss)`` for the first step: the mode's reference from ``x``."""
        return np.tile(x, (self.N + 1, 1)), np.zeros((self.N, self.nuu)), None

    def _restart_guess(self, x: np.ndarray, t: float):
        """Linearization trajectory after a jump past the plan's end: the mode's first-step guess."""
        return self._initial_guess(x, t)

    def _box_limits(self, tk: np.ndarray):
        """Velocity and rate limits at the stage times ``(N,)``, ``(N,)``."""
        v = self.settings.hold_speed if self.holding_on_reserve else self._v_box(tk)
        return np.broadcast_to(v, (len(tk),)).astype(float), np.full(len(tk), self.w_max)

    def _tube_segments(self, tk: np.ndarray, pbar: np.ndarray) -> np.ndarray:
        """The route segment each stage's keep-in rows are built around."""
        _, seg, _ = self.path.distance(pbar)
        return seg

    def _limits_changed(self) -> None:
        """Hook: :meth:`set_limits` changed ``v_max`` / ``w_max`` (the boxes read them each step)."""

    def _resume_mode(self, x: np.ndarray, t: float) -> None:
        """Hook of :meth:`resume`: the mode's own state (progress, schedule) after the plan is cleared."""

    # ---- the plan's state under its historical names (tests and tools read them) ---------------
    _xbar = property(lambda self: self.traj.xbar, lambda self, v: setattr(self.traj, "xbar", v))
    _ubar = property(lambda self: self.traj.ubar, lambda self, v: setattr(self.traj, "ubar", v))
    _sbar = property(lambda self: self.traj.sbar, lambda self, v: setattr(self.traj, "sbar", v))
    _t_plan = property(lambda self: self.traj.t_plan, lambda self, v: setattr(self.traj, "t_plan", v))
    _z_prev = property(lambda self: self.traj.z_prev)
    _maskA = property(lambda self: self._dyn_rows.maskA)
    _maskB = property(lambda self: self._dyn_rows.maskB)


def _copy_schedule(sch):
    import copy

    return copy.copy(sch)


def _check_state_shape(x) -> np.ndarray:
    try:
        if isinstance(x, (str, bytes)):
            raise TypeError
        arr = np.asarray(x, dtype=float)
    except (TypeError, ValueError, OverflowError):
        raise InvalidArgumentError("x", f"expected 13 numbers [r, q, v, w], got {x!r}") from None
    if arr.shape != (13,):
        raise InvalidArgumentError("x", f"expected 13 numbers [r, q, v, w], got shape {arr.shape}")
    return arr


def _state_problem(x: np.ndarray) -> str | None:
    """Why a measured state cannot be used (None if it can)."""
    if not math.isfinite(float(x.sum())):
        return "measured state has non-finite entries"
    nq = math.sqrt(float(x[3:7] @ x[3:7]))
    if abs(nq - 1.0) > QUAT_NORM_TOL:
        return f"measured quaternion has norm {nq:.6g} (off 1 by more than {QUAT_NORM_TOL:g})"
    return None


class LingerMPC(SequentialMPC):
    """Linger mode: track the timed reference, hold ``t_l`` at each point, stop at the last one."""

    def __init__(self, mission: Mission, control_rate_hz: float = 10.0, settings: MPCSettings | None = None, **kw):
        from .reference import LingerSchedule

        _check_mission(mission)
        self.schedule = LingerSchedule(mission)
        self._leg_cache: tuple[np.ndarray | None, np.ndarray | None] = (None, None)
        # the mission point each point of the current schedule is (-1: where a resume started),
        # and the latest scheduled arrival of every mission point (for the per-leg delays)
        self._sched_index = list(range(len(mission.points)))
        self._arrivals = np.array(self.schedule.arrivals, dtype=float)
        super().__init__(mission, control_rate_hz, settings, **kw)

    def _resume_mode(self, x, t):
        """Re-time the rest of the schedule from ``t``.

        The hold began at the last step. The point the vehicle was flying to (or lingering at)
        is the target: flown to from where the vehicle is, asked to arrive at its scheduled time
        plus the delay (later if that leg cannot be flown in time within the current limits); a
        linger interrupted by the hold is finished after it. Every later arrival shifts by the
        delay too. ``schedule.delays`` stays one number per mission leg: the growth of the
        arrival's lateness over the leg, so ``total_delay`` is the last arrival's lateness."""
        from .mission import InspectionPoint, Limits
        from .reference import LingerSchedule

        sch = self.schedule
        t_hold = self._t_stepped if self._t_stepped is not None else t
        delay = max(t - t_hold, 0.0)
        nleg = len(sch.legs)
        th = np.array([t_hold])
        li = int(sch.leg_index(th)[0])
        pts, idx = sch.points, self._sched_index
        if t_hold < sch.legs[0].t_dep:
            target, remaining = 0, sch.legs[0].t_dep - t_hold
        elif bool(sch.holding(th, np.array([li]))[0]):
            target = li + 1
            remaining = (sch.legs[li + 1].t_dep if li + 1 < nleg else sch.t_end) - t_hold
        else:
            target, remaining = li + 1, None
        p = pts[target]
        if remaining is None and float(np.linalg.norm(x[0:3] - p.r)) < 1e-3:
            remaining = p.t_l  # on the point already: just linger
        if remaining is not None:
            remaining = max(float(remaining), 0.0)
            new_pts = [InspectionPoint(t, remaining, p.r, p.q, p.r_in)]
            new_idx = [idx[target]]
        else:
            new_pts = [InspectionPoint(t, 0.0, x[0:3], x[3:7], p.r_in),
                       InspectionPoint(sch.arrivals[target] + delay, p.t_l, p.r, p.q, p.r_in)]
            new_idx = [-1, idx[target]]
        for k in range(target + 1, len(pts)):
            q = pts[k]
            new_pts.append(InspectionPoint(sch.arrivals[k] + delay, q.t_l, q.r, q.q, q.r_in))
            new_idx.append(idx[k])
        if len(new_pts) < 2:
            # lingering at the last point: only the end moves
            new = _copy_schedule(sch)
            new.t_end = t + remaining
        else:
            new = LingerSchedule(self.mission, points=new_pts, limits=Limits(self.v_max, self.w_max))
            for k, m in enumerate(new_idx):
                if m >= 0 and not (k == 0 and remaining is not None):  # a point already reached keeps its arrival
                    self._arrivals[m] = new.arrivals[k]
        lateness = self._arrivals - np.array([q.t for q in self.mission.points])
        new.delays = tuple(float(d) for d in np.diff(lateness))
        self.schedule = new
        self._sched_index = new_idx if len(new_pts) >= 2 else idx
        self._leg_cache = (None, None)

    @property
    def arrivals(self) -> tuple[float, ...]:
        """Each mission point's scheduled arrival [s], indexed like ``mission.points``: the file's
        schedule (with its delays) at first, after a :meth:`resume` the re-timed one for the points
        still to come (a point already reached keeps its arrival). ``schedule.arrivals`` is the
        current schedule's own, which after a resume starts where the vehicle resumed."""
        return tuple(float(a) for a in self._arrivals)

    def _cost(self) -> Cost:
        return LingerTracking(self.settings, self._reference_states,
                              lambda tk: np.zeros(len(tk), dtype=bool) if self.holding_on_reserve
                              else ~self.schedule.holding(tk, self._legs(tk)))

    def _degradation_changed(self):
        """With failed (off) thrusters the attitude between the points is a preference: its weight
        is lowered on the stages where the reference moves (lingering keeps it)."""
        self.cost.att_between = ATT_BETWEEN if np.any(~self.health) else 1.0

    def _legs(self, tk: np.ndarray) -> np.ndarray:
        """The schedule's leg index at the stage times (computed once per step for the same ``tk``)."""
        t_cached, li = self._leg_cache
        if t_cached is not tk:
            li = self.schedule.leg_index(tk)
            self._leg_cache = (tk, li)
        return li

    def _initial_guess(self, x, t):
        xs = self._reference_states(t + self.knot_times)
        xs[0] = x
        return xs, np.zeros((self.N, self.nuu)), None

    def _restart_guess(self, x, t):
        # the vehicle need not be where the schedule is after a jump: hold where it is (zero
        # defects) and let the tracking cost pull it to the reference
        return np.tile(x, (self.N + 1, 1)), np.zeros((self.N, self.nuu)), None

    def _reference_states(self, tk):
        """The schedule's states at ``tk``, bent round the keep-outs by ``reference_clearance``
        (:func:`~qpmpc.reference.bend_round_keepouts`; the schedule's own where the route keeps
        clear, as the reference Gateway route does)."""
        if self.holding_on_reserve:  # at rest where the reserve was reached (reserve_at)
            return np.tile(self.reserve_hold, (len(tk), 1))
        xs = self.schedule.states(tk, self._legs(tk))
        c = self.settings.bend_distance
        return bend_round_keepouts(self.schedule, tk, xs, self.ellipsoids, c) if c > 0.0 else xs

    def _box_limits(self, tk):
        hold = self.schedule.holding(tk, self._legs(tk)) | self.holding_on_reserve
        v = np.where(hold, self.settings.hold_speed, self._v_box(tk))
        return v, np.full(len(tk), self.w_max)

    def _tube_segments(self, tk, pbar):
        leg = self._legs(tk)
        prev = np.maximum(leg - 1, 0)
        _, d_leg = self.path.project(pbar, leg)
        _, d_prev = self.path.project(pbar, prev)
        return np.where(d_prev < d_leg, prev, leg)
