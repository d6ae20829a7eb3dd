r"""Sequentially linearized MPC (real-time iteration) on a fixed-sparsity QP.

Each control step:

1. **shift** the previous plan to the new time (interpolated, so the knot spacing may differ
   from the control period), giving the linearization trajectory ``(xbar_k, ubar_k)``;
2. **linearize** the RK4 dynamics along it in error-state form (analytic Jacobians, batched);
3. **build**: write the values of the QP over deviations ``z = (dx_0..dx_N, du_0..du_{N-1},
   slacks)``: dynamics ``dx_{k+1} = A_k dx_k + B_k du_k + d_k`` (``d_k`` the defect
   ``f(xbar_k, ubar_k) (-) xbar_{k+1}``), hard thrust bounds, soft velocity/rate boxes, tangent
   half-spaces of the keep-out ellipsoids and inscribed-polygon rows of the keep-in tube;
4. **solve** with the warm-started backend, **check** what it returned (status, finiteness,
   hard constraints re-evaluated), and read back the plan ``x_k = xbar_k (+) dx_k``,
   ``u_k = ubar_k + du_k``. A failed step keeps the shifted previous plan and counts a failure.

The pattern of ``P`` and ``A`` is fixed at construction; a row not in use this step keeps its
entries and gets bounds ``(-inf, +inf)``. Loop invariant: ``self._xbar`` / ``self._ubar`` always
hold the plan the next step shifts from.

Soft constraints use one non-negative slack per group (``box``, ``keep_out``, ``keep_in``) and
stage with a large linear weight (exact penalty: zero slack whenever the hard problem is
feasible) and a strong quadratic one (``slack_l2 = 1e5``) that conditions OSQP's iterations
(docs/architecture.md, "Soft constraints").

Public API contract (every misuse raises :class:`~qpmpc.errors.InvalidArgumentError`, naming the
argument): ``t`` must be a finite real number, never decreasing from one step to the next (a
repeated ``t`` re-solves at the same time); ``x`` must be 13 real numbers. A measured state that is
not usable (non-finite entries, or a quaternion whose norm is off 1 by more than
:data:`QUAT_NORM_TOL`) is treated as a sensor fault, not a misuse: a failed step
(``SolveStatus.NON_FINITE``) that sends the shifted previous plan's command (zero thrust before
any plan). A forward jump longer than the horizon's span re-initializes the plan from the mode's
reference (as on the first step), so a step's work is bounded whatever ``t``.
"""

from __future__ import annotations

import math
import time
from dataclasses import dataclass, field

import numpy as np

from ._checks import argument_number
from .dynamics import NDX, Dynamics, RigidBodyModel, state_error, state_retract
from .errors import InvalidArgumentError
from .geometry import (
    TUBE_REACH,
    EllipsoidSet,
    Polyline,
    keepout_halfspaces,
    select_keepouts,
    tube_rows,
)
from .mission import Mission
from .plan import Plan, SolveResult, SolveStatus, StepInfo
from .qp import QPData, QPRecord, SparseBuilder
from .rotation import quat_error, quat_exp, quat_mul, quat_normalize
from .solvers import make_backend

INF = np.inf
GROUPS = ("box", "keep_out", "keep_in")
_CHECKABLE = (SolveStatus.SOLVED, SolveStatus.MAX_ITER, SolveStatus.TIME_LIMIT, SolveStatus.SOLVED_INACCURATE)
#: knot spacing [s] when ``MPCSettings.dt`` is None (the horizon's length is N times this)
DEFAULT_KNOT_DT = 0.1
#: the control rates the controller accepts [Hz] (each tested on a model flight,
#: tests/test_mpc_api.py); the knots keep their spacing, the rate only sets how often it solves
MIN_RATE_HZ = 1.0
MAX_RATE_HZ = 200.0
#: a measured quaternion whose norm is off 1 by more than this is refused (a failed step)
QUAT_NORM_TOL = 1e-3
#: tolerance of the re-check of the soft rows (velocity/rate boxes [m/s, rad/s], keep-out and
#: keep-in rows [m]) on a returned solution, their slack included: absolute, no relative part
SOFT_ROW_TOL = 1e-3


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
        solver: "osqp" or "clarabel".
        osqp_rho: OSQP's initial ADMM step ``rho`` (``solver_settings`` may override it). Few
            solves here reach OSQP's first rho adaptation (50 iterations), so the initial value is
            the one used: 0.5 takes the reference linger flight from 35 to 25 iterations a step
            (median) and the binding keep-out case from p90 ~1600 to ~360 (OSQP's default is 0.1).
        estimate_health: infer failed (stuck-off) thrusters from one-step residuals and stop
            planning with them (qpmpc/health.py); the controller is never told of a fault.
    """

    horizon: int = 20
    dt: float | None = None
    dt_growth: float = 1.0
    dt_max: float = 2.0
    keepout_margin: float = 0.10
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

    def __post_init__(self):
        _check_settings(self, _SETTINGS_RANGES)


#: every numeric setting of :class:`MPCSettings`: (low, low excluded, integer); no upper bounds
#: but the horizon's (its memory grows as N^2 in the pattern)
_SETTINGS_RANGES = {
    "horizon": (2, False, True), "dt_growth": (1.0, False, False), "dt_max": (0.0, True, False),
    "keepout_margin": (0.0, False, False), "keepout_rows": (0, False, True), "keepout_reach": (0.0, False, False),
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
    if st.solver not in ("osqp", "clarabel"):
        raise InvalidArgumentError(f"{name}.solver", f"expected 'osqp' or 'clarabel', got {st.solver!r}")
    if not isinstance(st.solver_settings, dict):
        raise InvalidArgumentError(f"{name}.solver_settings", f"expected a dict, got {st.solver_settings!r}")
    if not isinstance(st.estimate_health, (bool, np.bool_)):
        raise InvalidArgumentError(f"{name}.estimate_health", f"expected True or False, got {st.estimate_health!r}")


@dataclass(frozen=True)
class ControlOutput:
    """What one step returns: the command to apply, the plan and the step record."""

    u: np.ndarray
    plan: Plan
    info: StepInfo


def _structural_mask(dyn: Dynamics) -> tuple[np.ndarray, np.ndarray]:
    """Entries of ``A``, ``B`` (error state, one RK4 step) that the model's structure lets be non-zero.

    From the equations (docs/architecture.md, "The model"): the rotational part ``(dtheta, dw)``
    depends on neither position nor velocity, and the input reaches it only through
    ``b = J^-1 M_tau u``; the velocity depends on the attitude, the rate (through the attitude
    within the step) and both ``a = M_F u / m`` and ``b``; ``dr+/dr = I``, ``dr+/dv = h I`` and
    ``dv+/dv = I`` exactly (diagonal). Column ``i`` of ``B`` is therefore zero in the rotational
    rows iff thruster ``i`` makes no torque, and in the translational rows iff it makes neither
    force nor torque. Every other entry of a block is taken as non-zero (a superset: an entry
    that happens to vanish keeps its place, which costs nothing but a stored zero).
    """
    I3 = np.eye(3, dtype=bool)
    F3 = np.ones((3, 3), dtype=bool)
    mA = np.zeros((NDX, NDX), bool)
    # rows (dr, dth, dv, dw) x columns (dr, dth, dv, dw)
    layout = {(0, 0): I3, (0, 1): F3, (0, 2): I3, (0, 3): F3,
              (1, 1): F3, (1, 3): F3,
              (2, 1): F3, (2, 2): I3, (2, 3): F3,
              (3, 3): F3}
    for (bi, bj), blk in layout.items():
        mA[3 * bi:3 * bi + 3, 3 * bj:3 * bj + 3] = blk
    torque = np.any(dyn.JinvMt != 0.0, axis=0)
    force = np.any(dyn.MF_m != 0.0, axis=0)
    mB = np.zeros((NDX, dyn.n_u), bool)
    mB[np.r_[0:3, 6:9]] = (force | torque)[None]
    mB[np.r_[3:6, 9:12]] = torque[None]
    return mA, mB


def _check_mask(dyn: Dynamics, mA: np.ndarray, mB: np.ndarray, rng: np.random.Generator, draws: int = 4) -> None:
    """Raise if a linearization at random states and inputs has a non-zero outside the mask
    (values outside the pattern would otherwise be dropped without a word)."""
    x = np.concatenate([rng.normal(size=(draws, 3)), quat_normalize(rng.normal(size=(draws, 4))),
                        rng.normal(size=(draws, 3)), rng.normal(scale=0.3, size=(draws, 3))], axis=1)
    u = rng.uniform(0.1, 1.0, (draws, dyn.n_u))
    _, A, B = dyn.linearize(x, u)
    out_a = np.any(A[:, ~mA] != 0.0)
    out_b = np.any(B[:, ~mB] != 0.0)
    if out_a or out_b:
        raise RuntimeError("the model's Jacobians have non-zeros outside the structural mask "
                           f"({'A' if out_a else ''}{'B' if out_b else ''}): the mask is out of date with qpmpc/dynamics.py")


class SequentialMPC:
    """Common machinery of the linger and flyby controllers (fixed-pattern QP, RTI loop).

    Subclasses provide the reference-dependent pieces: :meth:`_stage_cost`, :meth:`_tube_segments`
    and :meth:`_box_limits` (and, for flyby, extra states and inputs).
    """

    n_s = 0  # extra states (flyby progress)
    n_vs = 0  # extra inputs (flyby progress speed)

    def __init__(self, mission: Mission, control_rate_hz: float = 10.0, settings: MPCSettings | None = None,
                 *, model_vehicle=None):
        from .vehicle import Vehicle

        _check_mission(mission)
        rate = argument_number("control_rate_hz", control_rate_hz, low=MIN_RATE_HZ, high=MAX_RATE_HZ)
        if settings is not None and not isinstance(settings, MPCSettings):
            raise InvalidArgumentError("settings", f"expected MPCSettings (or None), got {type(settings).__name__}")
        if model_vehicle is not None and not isinstance(model_vehicle, Vehicle):
            raise InvalidArgumentError("model_vehicle", f"expected a qpmpc.Vehicle (or None), got {type(model_vehicle).__name__}")
        self.mission = mission
        self.settings = settings or MPCSettings()
        st = self.settings
        self.control_dt = 1.0 / rate
        # the knots keep their length in seconds whatever the rate, and are never finer than the
        # control period (the time a command is held)
        self.dt = max(float(st.dt) if st.dt is not None else DEFAULT_KNOT_DT, self.control_dt)
        self.N = int(st.horizon)
        self.knot_dt = np.minimum(self.dt * st.dt_growth ** np.arange(self.N), max(st.dt_max, self.dt))
        self.uniform = bool(np.all(self.knot_dt == self.dt))
        self._knot_times = np.r_[0.0, np.cumsum(self.knot_dt)]
        veh = model_vehicle or mission.vehicle
        self.vehicle = veh
        self.dyn = Dynamics(RigidBodyModel.from_vehicle(veh), self.dt)
        self.nu = veh.n_thrusters
        self.f_max = veh.f_max.copy()
        #: what set_health was told (True = usable); kept by reset()
        self.told_healthy = np.ones(self.nu, dtype=bool)
        #: the mask the QP plans with: told and not inferred failed
        self.health = np.ones(self.nu, dtype=bool)
        self.v_max = mission.limits.v_max
        self.w_max = mission.limits.w_max
        self.path = Polyline(mission.positions, np.array([p.r_in for p in mission.points]))
        self.ellipsoids = EllipsoidSet.from_ellipsoids(mission.station.keep_outs)
        self.qp_failures = 0  #: steps whose QP was not solved to tolerance
        self.qp_inexact = 0  #: of those, budget-terminated plans that passed the re-check and were used
        #: optional callable given a :class:`~qpmpc.qp.QPRecord` after every solve (benchmarks, C export)
        self.record_qp = None
        self._build_layout()
        # the QP data the backend was set up with (OSQP's scaling depends on it): reset() restores it
        self._qp0 = (self.qp.P.values.copy(), self.qp.A.values.copy(), self.qp.q.copy(), self.qp.l.copy(), self.qp.u.copy())
        self.backend = make_backend(st.solver, self.qp, **self._backend_settings())
        if st.time_limit or st.max_iter:
            self.backend.set_limits(max_iter=st.max_iter, time_limit=st.time_limit or None)
        self._xbar: np.ndarray | None = None
        self._x_ext: np.ndarray | None = None
        self._ubar: np.ndarray | None = None
        self._sbar: np.ndarray | None = None
        self._t_plan: float | None = None
        self._z_prev: np.ndarray | None = None
        self._y_prev: np.ndarray | None = None
        self._z_warm: np.ndarray | None = None
        self._y_warm: np.ndarray | None = None
        self._u_prev = np.zeros(self.nu)
        self._x_prev: np.ndarray | None = None
        self._last_fail: ControlOutput | None = None
        self.estimator = None
        if self.settings.estimate_health:
            from .health import ThrusterHealthEstimator

            self.estimator = ThrusterHealthEstimator(self.dyn, self.control_dt)
        self.inferred_failed = np.zeros(self.nu, dtype=bool)

    # ------------------------------------------------------------------------------------------
    # layout
    # ------------------------------------------------------------------------------------------
    def _build_layout(self):
        st, N, nu = self.settings, self.N, self.nu
        nd = NDX + self.n_s
        nuu = nu + self.n_vs
        # keep-in rows per stage: the polygon's sides and the two axial rows (geometry.tube_rows)
        K, m = st.keepout_rows, st.tube_sides + 2
        self.n_tube = m
        self.nd, self.nuu = nd, nuu
        # variable offsets
        self.ix = lambda k: k * nd
        ou = (N + 1) * nd
        self.iu = lambda k: ou + k * nuu
        osl = ou + N * nuu
        self.isl = lambda k, g: osl + 3 * (k - 1) + g  # stages 1..N, group index g
        n = osl + 3 * N
        # row offsets
        rows = {}
        r = 0
        for name, cnt in (("init", nd), ("dyn", N * nd), ("thrust", N * nuu), ("box", N * 12),
                          ("ko", N * K), ("tube", N * m), ("slack", 3 * N), ("prog", N * self.n_s)):
            rows[name] = (r, r + cnt)
            r += cnt
        self.rows = rows
        mrows = r
        self.n_var, self.n_con = n, mrows
        A = SparseBuilder((mrows, n))
        mA, mB = _structural_mask(self.dyn)
        _check_mask(self.dyn, mA, mB, np.random.default_rng(12345))
        self._maskA, self._maskB = mA, mB
        ai, aj = np.nonzero(mA)
        bi, bj = np.nonzero(mB)
        r0 = rows["init"][0]
        A.add("init", r0 + np.arange(nd), self.ix(0) + np.arange(nd))
        d0 = rows["dyn"][0]
        kk = np.arange(N)
        A.add("dyn_next", (d0 + kk[:, None] * nd + np.arange(nd)[None]).ravel(), (self.ix(kk + 1)[:, None] + np.arange(nd)[None]).ravel())
        A.add("dyn_A", (d0 + kk[:, None] * nd + ai[None]).ravel(), (self.ix(kk)[:, None] + aj[None]).ravel())
        A.add("dyn_B", (d0 + kk[:, None] * nd + bi[None]).ravel(), (self.iu(kk)[:, None] + bj[None]).ravel())
        if self.n_s:
            A.add("dyn_s", d0 + kk * nd + NDX, self.ix(kk) + NDX)
            A.add("dyn_vs", d0 + kk * nd + NDX, self.iu(kk) + nu)
        t0 = rows["thrust"][0]
        A.add("thrust", (t0 + kk[:, None] * nuu + np.arange(nuu)[None]).ravel(), (self.iu(kk)[:, None] + np.arange(nuu)[None]).ravel())
        b0 = rows["box"][0]
        st_idx = np.concatenate([np.arange(6, 9), np.arange(6, 9), np.arange(9, 12), np.arange(9, 12)])
        kk1 = np.arange(1, N + 1)
        brow = b0 + (kk1[:, None] - 1) * 12 + np.arange(12)[None]
        A.add("box_x", brow.ravel(), (self.ix(kk1)[:, None] + st_idx[None]).ravel())
        A.add("box_s", brow.ravel(), np.repeat(self.isl(kk1, 0), 12))
        if K:
            k0 = rows["ko"][0]
            krow = k0 + (kk1[:, None] - 1) * K + np.arange(K)[None]  # (N, K)
            A.add("ko_x", np.repeat(krow.ravel(), 3), (np.repeat(self.ix(kk1), K * 3).reshape(N, K, 3) + np.arange(3)).ravel())
            A.add("ko_s", krow.ravel(), np.repeat(self.isl(kk1, 1), K))
        m0 = rows["tube"][0]
        trow = m0 + (kk1[:, None] - 1) * m + np.arange(m)[None]
        A.add("tube_x", np.repeat(trow.ravel(), 3), (np.repeat(self.ix(kk1), m * 3).reshape(N, m, 3) + np.arange(3)).ravel())
        A.add("tube_s", trow.ravel(), np.repeat(self.isl(kk1, 2), m))
        s0 = rows["slack"][0]
        A.add("slack", s0 + np.arange(3 * N), osl + np.arange(3 * N))
        if self.n_s:
            p0 = rows["prog"][0]
            A.add("prog", p0 + np.arange(N), self.ix(kk1) + NDX)
        A.freeze()
        # constant values
        V = A.values
        V[A.blocks["init"]] = 1.0
        V[A.blocks["dyn_next"]] = 1.0
        V[A.blocks["thrust"]] = 1.0
        V[A.blocks["box_x"]] = 1.0
        V[A.blocks["box_s"]] = np.tile(np.r_[-np.ones(3), np.ones(3), -np.ones(3), np.ones(3)], N)
        V[A.blocks["tube_s"]] = -1.0
        if K:
            V[A.blocks["ko_s"]] = 1.0
        V[A.blocks["slack"]] = 1.0
        if self.n_s:
            V[A.blocks["dyn_s"]] = -1.0
            V[A.blocks["dyn_vs"]] = -self.knot_dt
            V[A.blocks["prog"]] = 1.0
        # cost pattern
        P = SparseBuilder((n, n), upper=True)
        self._build_cost_pattern(P)
        P.freeze()
        self._fill_constant_cost(P)
        l = np.full(mrows, -INF)
        u = np.full(mrows, INF)
        l[rows["slack"][0]:rows["slack"][1]] = 0.0
        self.qp = QPData(P, np.zeros(n), A, l, u)
        self._A_csc = A.matrix()
        # rows whose satisfaction is re-checked after each solve (hard constraints): init, dyn and
        # thrust (contiguous from row 0) and the slack signs
        if not (rows["init"][0] == 0 and rows["dyn"][0] == rows["init"][1] and rows["thrust"][0] == rows["dyn"][1]):
            raise RuntimeError("layout: the hard rows must come first")  # a layout edit broke _check
        self._hard_eq_end = rows["thrust"][1]
        if not (rows["box"][0] == rows["thrust"][1] and rows["ko"][0] == rows["box"][1] and rows["tube"][0] == rows["ko"][1]):
            raise RuntimeError("layout: the soft rows must follow the hard rows")
        self._soft_end = rows["tube"][1]
        self._prepare_buffers()

    def _prepare_buffers(self):
        """Per-step work arrays and views, so a step writes values in place and allocates little."""
        N, nu, nd, nuu = self.N, self.nu, self.nd, self.nuu
        rows, l, u, q = self.rows, self.qp.l, self.qp.u, self.qp.q

        def blk(arr, name, per):
            r0, r1 = rows[name]
            return arr[r0:r1].reshape(-1, per) if per else arr[r0:r1]

        # views into the QP's bound and gradient vectors (writing them writes the QP)
        self._l_init, self._u_init = blk(l, "init", 0), blk(u, "init", 0)
        self._l_dyn, self._u_dyn = blk(l, "dyn", nd), blk(u, "dyn", nd)
        self._l_thr, self._u_thr = blk(l, "thrust", nuu), blk(u, "thrust", nuu)
        self._l_box, self._u_box = blk(l, "box", 12), blk(u, "box", 12)
        self._l_ko, self._u_tube = blk(l, "ko", 0), blk(u, "tube", 0)
        self._q_x = q[: (N + 1) * nd].reshape(N + 1, nd)
        o = (N + 1) * nd
        self._q_u = q[o: o + N * nuu].reshape(N, nuu)
        self._slack_sl = slice(self.isl(1, 0), self.isl(1, 0) + 3 * N)
        self._q_slack = q[self._slack_sl]
        self._thr_lo = np.zeros((N, nuu))
        self._thr_hi = np.zeros((N, nuu))
        # one batched linearization per step: the N stages, the plan's extension past its end, and
        # the one-step prediction of the measured state (for the health estimate)
        self._lin_x = np.empty((N + 2, 13))
        self._lin_u = np.empty((N + 2, nu))
        self._lin_h = np.r_[self.knot_dt, self.knot_dt[-1], self.control_dt]
        # the warm start's shift: slacks (3 columns per stage, in stage order) move one stage
        # earlier, duals one row block earlier
        src = self._shift_map_rows()
        self._y_src = np.maximum(src, 0)
        self._y_valid = (src >= 0).astype(float)

    def _build_cost_pattern(self, P: SparseBuilder):
        N, nuu, nu = self.N, self.nuu, self.nu
        kk1 = np.arange(1, N + 1)
        P.add("x_diag", (self.ix(kk1)[:, None] + np.arange(NDX)[None]).ravel(), (self.ix(kk1)[:, None] + np.arange(NDX)[None]).ravel())
        kk = np.arange(N)
        ud = (self.iu(kk)[:, None] + np.arange(nuu)[None]).ravel()
        P.add("u_diag", ud, ud)
        if N > 1:
            a = (self.iu(kk[:-1])[:, None] + np.arange(nu)[None]).ravel()
            b = (self.iu(kk[1:])[:, None] + np.arange(nu)[None]).ravel()
            P.add("du_off", a, b)
        sl = self.isl(1, 0) + np.arange(3 * N)
        P.add("slack", sl, sl)

    def _fill_constant_cost(self, P: SparseBuilder):
        st, N, nu, nuu = self.settings, self.N, self.nu, self.nuu
        w = np.r_[np.full(3, float(st.q_pos)), np.full(3, st.q_att), np.full(3, st.q_vel), np.full(3, st.q_rate)]
        W = np.tile(w, (N, 1))
        W[-1] *= st.terminal_factor
        self._W = W
        P.values[P.blocks["x_diag"]] = W.ravel()
        ud = np.zeros((N, nuu))
        ud[:, :nu] = st.r_u + st.r_du * np.r_[np.full(N - 1, 2.0), 1.0][:, None]
        P.values[P.blocks["u_diag"]] = ud.ravel()
        if "du_off" in P.blocks:
            P.values[P.blocks["du_off"]] = -st.r_du
        P.values[P.blocks["slack"]] = st.slack_l2

    def _shift_map_rows(self) -> np.ndarray:
        src = -np.ones(self.n_con, dtype=int)
        for name, per in (("dyn", self.nd), ("thrust", self.nuu), ("box", 12), ("ko", self.settings.keepout_rows),
                          ("tube", self.n_tube), ("slack", 3), ("prog", self.n_s)):
            r0, r1 = self.rows[name]
            if per == 0:
                continue
            idx = np.arange(r0, r1 - per)
            src[idx] = idx + per
        return src

    def _backend_settings(self) -> dict:
        st = self.settings
        if st.solver == "osqp":
            return {"rho": st.osqp_rho, **st.solver_settings}
        return dict(st.solver_settings)

    # ------------------------------------------------------------------------------------------
    # public API
    # ------------------------------------------------------------------------------------------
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

    @property
    def believed_failed(self) -> tuple:
        """Indices of the thrusters the controller plans without (told or inferred), ascending."""
        return tuple(int(i) for i in np.flatnonzero(~self.health))

    @property
    def knot_times(self) -> np.ndarray:
        """Offsets of the knots from the plan's start [s], shape ``(N + 1,)``."""
        return self._knot_times

    def reset(self):
        """Forget the plan, the warm start, the solver's internal state and the health estimate.

        What :meth:`set_health` was told is kept (a thruster told failed stays failed); what the
        estimate inferred is forgotten. The backend is set up afresh (its last iterate and adapted
        rho would otherwise make the first solves differ from a new controller's); this is the
        only ``setup()`` after construction and never happens inside ``step``.
        """
        st = self.settings
        qp = self.qp
        qp.P.values[:], qp.A.values[:] = self._qp0[0], self._qp0[1]
        qp.q[:], qp.l[:], qp.u[:] = self._qp0[2], self._qp0[3], self._qp0[4]
        self.backend = make_backend(st.solver, self.qp, **self._backend_settings())
        if st.time_limit or st.max_iter:
            self.backend.set_limits(max_iter=st.max_iter, time_limit=st.time_limit or None)
        self._xbar = self._ubar = self._sbar = None
        self._x_ext = None
        self._t_plan = None
        self._z_prev = self._y_prev = None
        self._z_warm = self._y_warm = None
        self._u_prev = np.zeros(self.nu)
        self._x_prev = None
        self._last_fail = None
        self.qp_failures = 0
        self.qp_inexact = 0
        if self.estimator is not None:
            self.estimator.reset()
        self.inferred_failed[:] = False
        self.health = self.told_healthy.copy()

    def step(self, x, t) -> ControlOutput:
        """One control step from the measured 13-state ``x`` at time ``t`` [s].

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
        x = self._check_state_shape(x)
        problem = self._state_problem(x)
        if problem:
            if self._xbar is not None:
                self._shift_blind(t)
            self._x_prev = None  # no residual across an unusable measurement
            return self._fail_step(t, t_start, SolveResult(SolveStatus.NON_FINITE, message=problem))
        self._shift(x, t)
        info = None
        for it in range(self.settings.sqp_iterations):
            out = self._iterate(x, t, t_start, it)
            if out is None:
                return self._last_fail
            info = out
        u0 = self._ubar[0, :self.nu]
        u0 = np.clip(u0, 0.0, self.f_max * self.health)
        self._u_prev = u0
        self._x_prev = x.copy()
        plan = self._current_plan(t)
        return ControlOutput(u0.copy(), plan, info)

    def _check_time(self, t) -> float:
        t = argument_number("t", t)
        if self._t_plan is not None and t < self._t_plan:
            raise InvalidArgumentError("t", f"time went backwards: {t!r} s after a step at {self._t_plan!r} s "
                                            "(call reset() to start again)")
        return t

    def _check_state_shape(self, x) -> np.ndarray:
        try:
            if isinstance(x, (str, bytes)):
                raise TypeError
            arr = np.asarray(x, dtype=float)
        except (TypeError, ValueError, OverflowError):
            raise InvalidArgumentError("x", f"expected 13 numbers [r, q, v, w], got {x!r}") from None
        if arr.shape != (13,):
            raise InvalidArgumentError("x", f"expected 13 numbers [r, q, v, w], got shape {arr.shape}")
        return arr

    @staticmethod
    def _state_problem(x: np.ndarray) -> str | None:
        """Why a measured state cannot be used (None if it can)."""
        if not math.isfinite(float(x.sum())):
            return "measured state has non-finite entries"
        nq = math.sqrt(float(x[3:7] @ x[3:7]))
        if abs(nq - 1.0) > QUAT_NORM_TOL:
            return f"measured quaternion has norm {nq:.6g} (off 1 by more than {QUAT_NORM_TOL:g})"
        return None

    # ------------------------------------------------------------------------------------------
    # internals
    # ------------------------------------------------------------------------------------------
    def _current_plan(self, t: float) -> Plan:
        return Plan(t, self.dt, self._xbar.copy(), self._ubar[:, :self.nu].copy(),
                    None if self._sbar is None else self._sbar.copy(), self._knot_times.copy())

    def _initial_guess(self, x: np.ndarray, t: float):
        """Linearization trajectory for the first step: the mode's reference from ``x``."""
        xs = np.tile(x, (self.N + 1, 1))
        return xs, np.zeros((self.N, self.nuu)), None

    def _shift(self, x: np.ndarray, t: float):
        if self._xbar is not None and t - self._t_plan > self._knot_times[-1]:
            # a jump past the plan's end: nothing of the old plan is left to shift (and shifting
            # would integrate once per knot of the gap). Start again from the reference, keeping
            # the health estimate; no residual across the gap.
            self._xbar = None
            self._z_prev = self._y_prev = None
            self._x_prev = None
            self._xbar, self._ubar, self._sbar = self._restart_guess(x, t)
            self._x_ext = None
            self._t_plan = t
            self._z_warm = self._y_warm = None
            return
        if self._xbar is None:
            self._xbar, self._ubar, self._sbar = self._initial_guess(x, t)
            self._x_ext = None
            self._t_plan = t
            self._z_warm = self._y_warm = None
            return
        n_shift = self._shift_plan(t)
        if self._z_prev is not None and n_shift == 1:
            # the previous deviations are already folded into xbar/ubar: the new QP's
            # solution is near zero except for the slacks, which shift with the stages
            self._z_warm = np.zeros(self.n_var)
            self._z_warm[self._slack_sl][:-3] = self._z_prev[self._slack_sl][3:]
            self._y_warm = self._y_prev[self._y_src] * self._y_valid
        else:
            self._z_warm = self._y_warm = None

    def _restart_guess(self, x: np.ndarray, t: float):
        """Linearization trajectory after a jump past the plan's end: the mode's first-step guess."""
        return self._initial_guess(x, t)

    def _shift_plan(self, t: float) -> int:
        """Move the plan to start at ``t``: an index shift on uniform knots, else a resample.

        Returns the number of whole knots shifted (0 when resampled).
        """
        shift = (t - self._t_plan) / self.dt
        n_shift = int(round(shift))
        if self.uniform and abs(shift - n_shift) < 1e-6:
            for _ in range(max(n_shift, 0)):
                xb, ub = self._xbar, self._ubar
                x_end = self._x_ext if (self._x_ext is not None and n_shift == 1) else self.dyn.step(xb[-1], ub[-1, :self.nu])
                self._xbar = np.vstack([xb[1:], x_end])
                self._ubar = np.vstack([ub[1:], ub[-1:]])
                if self._sbar is not None:
                    self._sbar = np.r_[self._sbar[1:], self._sbar[-1] + self.dt * ub[-1, self.nu]]
        else:
            self._xbar, self._ubar, self._sbar = self._resample(t - self._t_plan)
            n_shift = 0
        self._t_plan = t
        return n_shift

    def _resample(self, delta: float):
        """The previous plan at the new knots ``delta + knot_times`` (interpolated, extended).

        States are interpolated linearly (slerp for the attitude), inputs are piecewise
        constant, and beyond the old plan's end it is extended with its last input.
        """
        xb, ub = self._xbar, self._ubar
        tau_old = self._knot_times
        tau_new = delta + self._knot_times
        X = [xb]
        T = [tau_old]
        U = [ub]
        x_last, t_last, h = xb[-1], tau_old[-1], self.knot_dt[-1]
        first = True
        while t_last < tau_new[-1] + 1e-9:
            x_last = self._x_ext if (first and self._x_ext is not None) else self.dyn.step(x_last, ub[-1, :self.nu], h)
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
        if self._sbar is not None:
            sx = np.r_[self._sbar, self._sbar[-1] + np.cumsum(np.full(len(T) - len(tau_old), h)) * ub[-1, self.nu]]
            sb = sx[i0] + a[:, 0] * (sx[i0 + 1] - sx[i0])
        return out, uu, sb

    def _iterate(self, x: np.ndarray, t: float, t_start: float, it: int):
        st, N, nu, nd = self.settings, self.N, self.nu, self.nd
        qp = self.qp
        tl0 = time.perf_counter()
        xb, ub = self._xbar, self._ubar
        # one batched linearization: the N stages, the plan's extension past its end (reused by the
        # next shift), and on the first iteration the one-step prediction of the measured state
        # from the previous measurement and command (for the thruster health estimate)
        predict = it == 0 and self.estimator is not None and self._x_prev is not None
        n_lin = N + 2 if predict else N + 1
        X, U = self._lin_x, self._lin_u
        X[:N + 1] = xb
        U[:N] = ub[:, :nu]
        U[N] = ub[-1, :nu]
        if predict:
            X[N + 1] = self._x_prev
            U[N + 1] = self._u_prev
        xf_all, A_all, B_all = self.dyn.linearize(X[:n_lin], U[:n_lin], self._lin_h[:n_lin])
        Ak, Bk = A_all[:N], B_all[:N]
        self._ext_lin = (xf_all[N], A_all[N], B_all[N])
        self._x_ext = xf_all[N]
        if predict:
            failed = self.estimator.update(self._x_prev, self._u_prev, x, pred=xf_all[N + 1])
            if np.any(failed & ~self.inferred_failed):
                self.inferred_failed = failed.copy()
                self.health = self.health & ~failed
        tk = t + self._knot_times[1:]
        ref = self._reference_states(tk)
        # every error state of the step in one call: the initial-state error x (-) xbar_0, the
        # dynamics defects f(xbar_k, ubar_k) (-) xbar_{k+1}, and (linger) xbar_k (-) ref_k
        if ref is None:
            E = state_error(np.concatenate([x[None], xf_all[:N]]), xb)
        else:
            E = state_error(np.concatenate([x[None], xf_all[:N], xb[1:]]), np.concatenate([xb, ref]))
        tl1 = time.perf_counter()
        A = qp.A
        V = A.values
        blk = A.blocks
        V[blk["dyn_A"]] = -Ak[:, self._maskA].ravel()
        V[blk["dyn_B"]] = -Bk[:, self._maskB].ravel()
        # initial state and dynamics (equalities): dx_0 = e0, dx_{k+1} - A dx_k - B du_k = d_k
        l_init = self._l_init
        l_init[:NDX] = E[0]
        ld = self._l_dyn
        ld[:, :NDX] = E[1:N + 1]
        if self.n_s:
            l_init[NDX] = self._s_measured(x) - self._sbar[0]
            ld[:, NDX] = self._sbar[:-1] + self.knot_dt * ub[:, nu] - self._sbar[1:]
        self._u_init[:] = l_init
        self._u_dyn[:] = ld
        # thrust (hard) and progress speed
        lo, hi = self._thr_lo, self._thr_hi
        hi[:, :nu] = self.f_max * self.health
        if self.n_vs:
            lo[:, nu], hi[:, nu] = self._vs_bounds()
        np.subtract(lo, ub, out=self._l_thr)
        np.subtract(hi, ub, out=self._u_thr)
        # velocity and rate boxes (soft; the infinite halves are constant)
        vlim, wlim = self._box_limits(tk)
        lb, ubx = self._l_box, self._u_box
        vb, wb = xb[1:, 7:10], xb[1:, 10:13]
        vl = vlim[:, None]
        wl = wlim[:, None]
        ubx[:, 0:3] = vl - vb
        lb[:, 3:6] = -vl - vb
        ubx[:, 6:9] = wl - wb
        lb[:, 9:12] = -wl - wb
        pbar = xb[1:, 0:3]
        # keep-out half-spaces (soft)
        K = st.keepout_rows
        n_inside = 0
        ko_saturated = False
        if K:
            idx, ko_saturated = select_keepouts(pbar, self.ellipsoids, K, st.keepout_reach)
            G, h, active, inside = keepout_halfspaces(pbar, self.ellipsoids, idx, st.keepout_margin)
            n_inside = int(inside.sum())
            V[blk["ko_x"]] = G.ravel()
            self._l_ko[:] = np.where(active, h - np.einsum("nki,ni->nk", G, pbar), -INF).ravel()
        # keep-in tube (soft)
        seg = self._tube_segments(tk, pbar)
        D, e = tube_rows(pbar, seg, self.path, st.tube_sides, shrink=st.tube_guard, reach=st.tube_reach)
        V[blk["tube_x"]] = D.ravel()
        self._u_tube[:] = (e - np.einsum("nki,ni->nk", D, pbar)).ravel()
        # progress bounds (flyby)
        if self.n_s:
            r0, r1 = self.rows["prog"]
            qp.u[r0:r1] = self.path_length - self._sbar[1:]
        # cost
        Px = self._stage_cost(tk, xb, ub, None if ref is None else E[N + 1:])
        Ax = A.data()
        tu0 = time.perf_counter()
        problem = self.backend.update(Px=Px, Ax=Ax)
        update_ms = 1e3 * (time.perf_counter() - tu0)  # OSQP's own work: copying and refactoring the KKT
        if problem is not None:
            return self._record_fail(x, t, t_start, SolveResult(SolveStatus.ERROR, message=problem), tl1 - tl0, time.perf_counter() - tl1)
        if self._z_warm is not None:
            self.backend.warm_start(self._z_warm, self._y_warm)
        elif self._z_prev is not None:
            self.backend.warm_start(np.zeros(self.n_var), self._y_prev)
        try:
            z, y, res = self.backend.solve()
        except Exception as exc:  # a backend must not take the controller down
            z, y = None, None
            res = SolveResult(SolveStatus.ERROR, message=f"{type(exc).__name__}: {exc}")
        t_after = time.perf_counter()
        if self.record_qp is not None:
            self._record_qp(t, z, y, res)
        build_ms = 1e3 * (t_after - tl1) - res.solve_ms - update_ms
        res, usable = self._check(z, res, Ax)
        if not usable:
            return self._record_fail(x, t, t_start, res, tl1 - tl0, build_ms / 1e3)
        if not res.status.ok:
            # stopped by the iteration budget (or inaccurate) but finite and within the hard
            # rows: a usable, suboptimal plan. Not solved to tolerance, so it still counts.
            self.qp_failures += 1
            self.qp_inexact += 1
        # read the plan back: the N + 1 knots and, corrected to first order for the new last knot
        # and input, the extension past the end, retracted in one call
        no = (N + 1) * nd
        dX = z[:no].reshape(N + 1, nd)
        dU = z[no: no + N * self.nuu].reshape(N, self.nuu)
        xe, Ae, Be = self._ext_lin
        Xr = np.concatenate([xb, xe[None]])
        dR = np.concatenate([dX[:, :NDX], (Ae @ dX[N, :NDX] + Be @ dU[N - 1, :nu])[None]])
        Xn = state_retract(Xr, dR)
        self._xbar = Xn[:N + 1]
        self._x_ext = Xn[N + 1]
        self._ubar = ub + dU
        np.clip(self._ubar[:, :nu], 0.0, self.f_max * self.health, out=self._ubar[:, :nu])
        if self.n_s:
            self._sbar = self._sbar + dX[:, NDX]
        self._z_prev, self._y_prev = z, y
        self._z_warm = None
        smax = z[self._slack_sl].reshape(N, 3).max(axis=0)
        slack = {g: max(float(smax[i]), 0.0) for i, g in enumerate(GROUPS)}
        slack["keep_out_rows_saturated"] = bool(ko_saturated)
        slack["keep_out_inside"] = n_inside
        total = 1e3 * (time.perf_counter() - t_start)
        return StepInfo(res, False, slack, 1e3 * (tl1 - tl0), build_ms, total, it + 1, update_ms, self.believed_failed)

    def _record_qp(self, t: float, z, y, res: SolveResult) -> None:
        """Hand the QP just solved, its warm start and its answer to ``self.record_qp``."""
        zw, yw = self._z_warm, self._y_warm
        if zw is None and self._z_prev is not None:  # the warm start _iterate gave the backend
            zw, yw = np.zeros(self.n_var), self._y_prev
        qp = self.qp
        self.record_qp(QPRecord(float(t), qp.P.matrix(), qp.q.copy(), qp.A.matrix(), qp.l.copy(), qp.u.copy(),
                                None if zw is None else np.array(zw), None if yw is None else np.array(yw),
                                None if z is None else np.array(z), None if y is None else np.array(y),
                                res.status.value, int(res.iterations)))

    def _check(self, z: np.ndarray, res: SolveResult, Ax: np.ndarray) -> tuple[SolveResult, bool]:
        """Re-check what the backend returned: ``(result, usable)``.

        SOLVED results and budget-terminated ones (MAX_ITER, TIME_LIMIT, SOLVED_INACCURATE) are
        usable only if finite and within tolerance on every row that is flown:

        * the hard rows (initial state, dynamics, thrust bounds; 1e-3 absolute plus 1e-3 relative
          to the bound) and the slack signs (1e-3);
        * the soft rows, slack included: velocity and rate boxes, keep-out half-spaces and keep-in
          rows, within :data:`SOFT_ROW_TOL` (1e-3 m or m/s, absolute). The slack a plan used is
          reported in ``StepInfo.slack`` for the monitor to judge.

        Anything else is not usable (a failed step: the shifted previous plan is flown).
        """
        if res.status not in _CHECKABLE:
            return res, False
        if z is None or z.shape != (self.n_var,) or not math.isfinite(float(z.sum())):
            return SolveResult(SolveStatus.NON_FINITE, res.iterations, res.primal_residual, res.dual_residual, res.objective, res.solve_ms, "non-finite solution"), False
        self._A_csc.data[:] = Ax
        Az = self._A_csc @ z
        l, u = self.qp.l, self.qp.u
        h1 = self._hard_eq_end
        a, lo, hi = Az[:h1], l[:h1], u[:h1]
        viol = np.maximum(lo - a, a - hi)
        tol = 1e-3 + 1e-3 * np.maximum(np.abs(lo), np.abs(hi))
        s0, s1 = self.rows["slack"]
        vs = -Az[s0:s1]
        # soft rows (box .. tube, contiguous after the hard rows): one side is infinite
        r1 = self._soft_end
        sa = Az[h1:r1]
        sv = np.maximum(l[h1:r1] - sa, sa - u[h1:r1])
        worst = max(float((viol - tol).max()), float(vs.max()) - 1e-3, float(sv.max()) - SOFT_ROW_TOL)
        if not worst > 0.0 and math.isfinite(worst):
            return res, True
        bad_hard = int((viol > tol).sum() + (vs > 1e-3).sum())
        bad_soft = int((sv > SOFT_ROW_TOL).sum())
        worst_v = max(float(viol.max()), float(vs.max()), float(sv.max()))
        return SolveResult(SolveStatus.CONSTRAINT_VIOLATION, res.iterations, res.primal_residual, res.dual_residual,
                           res.objective, res.solve_ms,
                           f"{bad_hard} hard and {bad_soft} soft rows violated, worst {worst_v:.3g}"), False

    def _record_fail(self, x: np.ndarray | None, t, t_start, res: SolveResult, lin_s: float, build_s: float):
        """A failed step: keep the shifted previous plan (already in ``_xbar``/``_ubar``), drop the
        warm start and send the plan's first command. ``x`` is the step's measurement (None if it
        was unusable): the next step's health residual pairs it with this command."""
        self.qp_failures += 1
        self._z_prev = self._y_prev = None
        self._z_warm = self._y_warm = None
        total = 1e3 * (time.perf_counter() - t_start)
        info = StepInfo(res, True, {g: float("nan") for g in GROUPS}, 1e3 * lin_s, 1e3 * build_s, total, 1,
                        believed_failed=self.believed_failed)
        u0 = np.clip(np.nan_to_num(self._ubar[0, :self.nu], nan=0.0), 0.0, self.f_max * self.health)
        self._u_prev = u0
        self._x_prev = None if x is None else x.copy()
        self._last_fail = ControlOutput(u0.copy(), self._current_plan(t), info)

    def _fail_step(self, t, t_start, res):
        """A step whose measured state is unusable (never a residual from it)."""
        if self._xbar is None:  # nothing to fall back on yet: no thrust
            self.qp_failures += 1
            self._u_prev = np.zeros(self.nu)
            self._x_prev = None
            info = StepInfo(res, True, {g: float("nan") for g in GROUPS}, 0.0, 0.0, 1e3 * (time.perf_counter() - t_start), 1,
                            believed_failed=self.believed_failed)
            return ControlOutput(np.zeros(self.nu), Plan(t, self.dt, np.full((self.N + 1, 13), np.nan),
                                                         np.zeros((self.N, self.nu)), offsets=self._knot_times.copy()), info)
        self._record_fail(None, t, t_start, res, 0.0, 0.0)
        return self._last_fail

    def _shift_blind(self, t: float):
        """Shift the previous plan to ``t`` without a measurement (a bad state was given).

        Past the plan's end there is nothing to shift: the plan is dropped (zero thrust until a
        usable state re-initializes it)."""
        if t - self._t_plan > self._knot_times[-1]:
            self._xbar = self._ubar = self._sbar = None
            self._t_plan = t
            self._x_ext = None
            self._z_prev = self._y_prev = None
            self._z_warm = self._y_warm = None
            return
        self._shift_plan(t)
        self._x_ext = None
        self._z_warm = self._y_warm = None

    # ---- hooks ---------------------------------------------------------------------------------
    def _box_limits(self, tk: np.ndarray):
        return np.full(len(tk), self.v_max), np.full(len(tk), self.w_max)

    def _tube_segments(self, tk: np.ndarray, pbar: np.ndarray) -> np.ndarray:
        _, seg, _ = self.path.distance(pbar)
        return seg

    def _reference_states(self, tk: np.ndarray) -> np.ndarray | None:
        """The reference 13-states at the stage times, if the mode tracks one (else None)."""
        return None

    def _stage_cost(self, tk: np.ndarray, xb: np.ndarray, ub: np.ndarray, err: np.ndarray | None):
        """Write the gradient ``q`` (and return new ``P`` values, or None if constant).

        ``err``: ``xbar_k (-) ref_k`` for k = 1..N when :meth:`_reference_states` gave a reference.
        """
        raise NotImplementedError

    def _input_gradient(self, ub: np.ndarray) -> np.ndarray:
        """Gradient of the input cost at ``ubar`` (R u + c + rate terms with u_{-1} = last applied)."""
        st, nu = self.settings, self.nu
        U = ub[:, :nu]
        # r_du sum_k |u_k - u_{k-1}|^2 with u_{-1} the last command: interior stages see both
        # neighbours, the last one only its predecessor
        g = (st.r_u + 2.0 * st.r_du) * U + st.c_u
        g[0] -= st.r_du * self._u_prev
        g[1:] -= st.r_du * U[:-1]
        g[:-1] -= st.r_du * U[1:]
        g[-1] -= st.r_du * U[-1]
        return g


class LingerMPC(SequentialMPC):
    """Linger mode: track the timed reference, hold ``t_l`` at each point, stop at the last one."""

    def __init__(self, mission: Mission, control_rate_hz: float = 10.0, settings: MPCSettings | None = None, **kw):
        from .reference import LingerSchedule

        _check_mission(mission)
        self.schedule = LingerSchedule(mission)
        self._leg_cache: tuple[np.ndarray | None, np.ndarray | None] = (None, None)
        super().__init__(mission, control_rate_hz, settings, **kw)

    def _legs(self, tk: np.ndarray) -> np.ndarray:
        """The schedule's leg index at the stage times (computed once per step for the same ``tk``)."""
        t_cached, li = self._leg_cache
        if t_cached is not tk:
            li = self.schedule.leg_index(tk)
            self._leg_cache = (tk, li)
        return li

    def _initial_guess(self, x, t):
        xs = self.schedule.states(t + self.knot_times)
        xs[0] = x
        return xs, np.zeros((self.N, self.nuu)), None

    def _restart_guess(self, x, t):
        # the vehicle need not be where the schedule is after a jump: hold where it is (zero
        # defects) and let the tracking cost pull it to the reference
        return np.tile(x, (self.N + 1, 1)), np.zeros((self.N, self.nuu)), None

    def _reference_states(self, tk):
        return self.schedule.states(tk, self._legs(tk))

    def _box_limits(self, tk):
        hold = self.schedule.holding(tk, self._legs(tk))
        v = np.where(hold, self.settings.hold_speed, self.v_max)
        return v, np.full(len(tk), self.w_max)

    def _tube_segments(self, tk, pbar):
        leg = self._legs(tk)
        prev = np.maximum(leg - 1, 0)
        _, d_leg = self.path.project(pbar, leg)
        _, d_prev = self.path.project(pbar, prev)
        return np.where(d_prev < d_leg, prev, leg)

    def _stage_cost(self, tk, xb, ub, err):
        nu = self.nu
        # the knot-0 rows of q stay zero: dx_0 is fixed by the initial-state rows
        np.multiply(self._W, err, out=self._q_x[1:, :NDX])
        self._q_u[:, :nu] = self._input_gradient(ub)
        self._q_slack[:] = self.settings.slack_l1
        # P is constant in linger mode
