"""The controllers' settings (:class:`MPCSettings`; flyby's extend it in qpmpc/flyby.py) and
their validation: every misuse raises :class:`~qpmpc.errors.InvalidArgumentError` naming the field."""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from ._checks import argument_number
from .errors import InvalidArgumentError
from .geometry import TUBE_REACH
from .mission import MISSION_SOLVERS, Mission

#: knot spacing [s] when ``MPCSettings.dt`` is None (the horizon's length is N times this)
DEFAULT_KNOT_DT = 0.1
#: the control rates the controller accepts [Hz] (each tested on a model flight,
#: tests/test_mpc_api.py); the knots keep their spacing, the rate only sets how often it solves
MIN_RATE_HZ = 1.0
MAX_RATE_HZ = 200.0
#: the QP backends ``MPCSettings.solver`` names (qpmpc/solvers.py); "piqp" needs the optional piqp package
SOLVERS = MISSION_SOLVERS


@dataclass(frozen=True)
class MPCSettings:
    """Tuning of the controller. Units: s, m, N, rad.

    Attributes:
        horizon: number of knots ``N`` (2 .. 500).
        dt: spacing of the first knots [s]; None: :data:`DEFAULT_KNOT_DT` (0.1 s), so the horizon
            keeps its length in seconds whatever the control rate (the rate only sets how often
            the QP is solved; knots finer than the control period are never used: the spacing is
            at least the control period, the time a command is held).
        dt_growth, dt_max: knot ``k`` spans ``min(dt * dt_growth**k, dt_max)`` [s]; a growth above
            1 gives fine knots where the command is decided and coarse ones far ahead, so a
            horizon of 20 knots can see the next corner (non-uniform knots are resampled by
            interpolation when the plan is shifted).
        keepout_margin: distance the plan keeps outside each keep-out ellipsoid [m]; larger
            than the monitor's trigger margin (safety/margins.py) so nominal plans never trip it.
        reference_clearance: the plans' reference is kept this far [m] beyond ``keepout_margin``
            from every keep-out ellipsoid where the route's legs come nearer: linger's timed
            reference (:func:`qpmpc.reference.bend_round_keepouts`) and flyby's path
            (``BlendedPath(keepouts=...)``) are bent round them, so a leg that cuts a keep-out is
            tracked round it instead of into the keep-out rows. 0: the reference is the
            schedule's straight legs. On the bench suite's binding corridor (linger) 0.05 takes
            OSQP from 18 steps at its 2000-iteration budget (p99 2000) to none (p99 45); in flyby
            the straight path is a dead end there (the plan stops before the first keep-out) and
            the bent one completes (docs/bench.md, "The binding keep-out case").
        keepout_rows: reserved keep-out rows per stage (the largest number of ellipsoids in reach).
        keepout_reach: an ellipsoid enters the QP when its distance from the horizon's span is
            below this [m].
        tube_sides: ``m`` of the inscribed polygon of the keep-in tube.
        tube_guard: the polygon's radius is reduced by this [m] to cover motion between knots.
        tube_reach: half-width [m] of the axial window over which a stage's keep-in rows hold
            (around its prediction; qpmpc/geometry.py ``tube_rows``): the polygon's radius is
            the smallest keep-in radius over the window, so steep tapers stay non-empty.
        q_pos, q_att, q_vel, q_rate: diagonal state weights; ``terminal_factor`` scales Q_N.
        r_u: quadratic input weight; c_u: linear input weight (rewards low impulse: u >= 0, so
            sum(u) is the thrust magnitude); r_du: input-rate weight.
        Every weight must be finite and >= 0 (a negative one would make the QP non-convex).
        slack_l1, slack_l2: exact-penalty weight (> 0) and conditioning weight of the slacks. The
            strong quadratic term matters for OSQP: with a large L1 weight alone the slack-bound
            duals make ADMM crawl (~800 iterations a step here); with it, ~25.
        hold_speed: velocity bound at stages where the reference is at rest [m/s]. A guard, not
            the mechanism: the tracking cost brings the vehicle to rest. Bounds much tighter than
            this are active during every arrival and make OSQP need 10-30x more iterations.
        sqp_iterations: QP solves per step (1 = real-time iteration).
        max_iter, time_limit: per-solve guards of the backend (time in s, 0 = none). The
            iteration budget is the deterministic stand-in for the step's deadline (about 50 ms
            of OSQP at N = 20 here); a solve that exhausts it is a failed step.
        solver: the QP backend: "osqp" (the default: fastest on nominal steps, warm-started),
            "osqp+piqp" (OSQP, and PIQP on a QP OSQP has not solved in 200 iterations: nominal
            steps at OSQP's speed, the worst ones bounded; ``solver_settings`` ``fallback_after``
            changes the 200), "piqp" (interior point, optional package: a few more milliseconds a step but 12 to 20
            iterations whatever the fault or binding keep-out; no time limit, ``time_limit``
            must be 0) or "clarabel" (a rebuilt-every-step cross-check). A mission file chooses
            it with ``controller: {solver: piqp}`` (docs/files.md).
        osqp_rho: OSQP's initial ADMM step ``rho`` (``solver_settings`` may override it; OSQP's
            adapted rho is put back to it before a solve whose predecessor adapted it with
            ``solver_settings = {"reset_rho": True}``, the default of "osqp+piqp": qpmpc/solvers.py,
            "rho across solves"). Few
            solves here reach OSQP's first rho adaptation (50 iterations), so the initial value is
            the one used: 0.5 takes the reference linger flight from 35 to 25 iterations a step
            (median) and the binding keep-out case from p90 ~1600 to ~360 (OSQP's default is 0.1).
        estimate_health: infer failed (stuck-off) thrusters from one-step residuals and stop
            planning with them (qpmpc/health.py); the controller is never told of a fault.
        probe_after_fault: once the identification holds a thruster failed, briefly fire each
            thruster it cannot judge yet (never commanded since: ``needs_excitation``) with the
            others cancelling its wrench (no net force or torque on a healthy vehicle), one at a
            time, so that a second thruster that failed at the same time shows in the residual
            before the controller or the monitor has to rely on it. Without it, campaign seed 77
            (linger, 3 and 5 off at 16.4 s) cruised 40 s along body +x with thruster 3 (-x)
            never fired; the monitor judged the stop with it, the fallback braked on it and hit
            HALO.
    """

    horizon: int = 20
    dt: float | None = None
    dt_growth: float = 1.0
    dt_max: float = 2.0
    keepout_margin: float = 0.10
    reference_clearance: float = 0.05
    keepout_rows: int = 8
    keepout_reach: float = 3.0
    tube_sides: int = 8
    tube_guard: float = 0.02
    tube_reach: float = TUBE_REACH
    q_pos: float = 200.0
    q_att: float = 20.0
    q_vel: float = 40.0
    q_rate: float = 20.0
    terminal_factor: float = 5.0
    r_u: float = 0.5
    c_u: float = 0.05
    r_du: float = 2.0
    slack_l1: float = 1e3
    slack_l2: float = 1e5
    hold_speed: float = 0.02
    sqp_iterations: int = 1
    max_iter: int = 2000
    time_limit: float = 0.0
    solver: str = "osqp"
    osqp_rho: float = 0.5
    solver_settings: dict = field(default_factory=dict)
    estimate_health: bool = True
    probe_after_fault: bool = True

    def __post_init__(self):
        _check_settings(self, _SETTINGS_RANGES)

    @property
    def bend_distance(self) -> float:
        """How far [m] the bent reference keeps from the keep-out ellipsoids:
        ``keepout_margin + reference_clearance``, or 0 when ``reference_clearance`` is 0 (no bend)."""
        return self.keepout_margin + self.reference_clearance if self.reference_clearance > 0.0 else 0.0


#: every numeric setting of :class:`MPCSettings`: (low, low excluded, integer); no upper bounds
#: but the horizon's (its memory grows as N^2 in the pattern)
_SETTINGS_RANGES = {
    "horizon": (2, False, True), "dt_growth": (1.0, False, False), "dt_max": (0.0, True, False),
    "keepout_margin": (0.0, False, False), "reference_clearance": (0.0, False, False),
    "keepout_rows": (0, False, True), "keepout_reach": (0.0, False, False),
    "tube_sides": (3, False, True), "tube_guard": (0.0, False, False), "tube_reach": (0.0, True, False),
    "q_pos": (0.0, False, False), "q_att": (0.0, False, False), "q_vel": (0.0, False, False),
    "q_rate": (0.0, False, False), "terminal_factor": (0.0, False, False), "r_u": (0.0, False, False),
    "c_u": (0.0, False, False), "r_du": (0.0, False, False), "slack_l1": (0.0, True, False),
    "slack_l2": (0.0, False, False), "hold_speed": (0.0, True, False), "sqp_iterations": (1, False, True),
    "max_iter": (0, False, True), "time_limit": (0.0, False, False), "osqp_rho": (0.0, True, False),
}
MAX_HORIZON = 500


def _check_mission(mission) -> None:
    if not isinstance(mission, Mission):
        raise InvalidArgumentError("mission", f"expected a qpmpc.Mission, got {type(mission).__name__}")


def _check_settings(st, ranges: dict) -> None:
    """Refuse bad settings with :class:`InvalidArgumentError` naming the field (weights must be
    finite and non-negative: a negative one makes the QP non-convex, which OSQP reports only as an
    exception code and a C-level factorization error)."""
    name = type(st).__name__
    for f, (low, low_open, integer) in ranges.items():
        argument_number(f"{name}.{f}", getattr(st, f), low=low, low_open=low_open, integer=integer,
                        high=MAX_HORIZON if f == "horizon" else None)
    if st.dt is not None:
        argument_number(f"{name}.dt", st.dt, low=0.0, low_open=True)
    if st.solver not in SOLVERS:
        raise InvalidArgumentError(f"{name}.solver", f"expected one of {', '.join(map(repr, SOLVERS))}, got {st.solver!r}")
    if st.solver == "piqp" and st.time_limit:
        raise InvalidArgumentError(f"{name}.time_limit", "PIQP takes no time limit (0 = none); its guard is max_iter")
    if not isinstance(st.solver_settings, dict):
        raise InvalidArgumentError(f"{name}.solver_settings", f"expected a dict, got {st.solver_settings!r}")
    for flag in ("estimate_health", "probe_after_fault"):
        if not isinstance(getattr(st, flag), (bool, np.bool_)):
            raise InvalidArgumentError(f"{name}.{flag}", f"expected True or False, got {getattr(st, flag)!r}")
