"""qpmpc/mpc.py public API under misuse and at its edges (issue 9, "Found by running the command
line"): every misuse raises InvalidArgumentError naming the argument; bad measured states are
failed steps; time jumps are bounded, time going backwards is refused; the horizon keeps its length
in seconds over the accepted control rates; an interrupt is never a solver failure; the health the
controller was told survives reset(); a failed step keeps the health residual's pairing."""

from __future__ import annotations

import math
import os
import signal
import subprocess
import sys
import textwrap
import time
from types import SimpleNamespace

import numpy as np
import pytest
from _helpers import hold_off, sigint_as_terminal

from qpmpc.dynamics import Dynamics, RigidBodyModel
from qpmpc.errors import InvalidArgumentError, QpmpcError
from qpmpc.flyby import FlybyMPC, FlybySettings
from qpmpc.mission import InspectionPoint, Limits, Mission, Mode
from qpmpc.mpc import DEFAULT_KNOT_DT, MAX_RATE_HZ, MIN_RATE_HZ, LingerMPC, MPCSettings
from qpmpc.plan import SolveResult, SolveStatus
from qpmpc.solvers import OSQP_SIGINT, _osqp_result
from qpmpc.station import Body, Ellipsoid, Sphere, Station
from sim.bench import start_state

IDENT = np.array([0.0, 0.0, 0.0, 1.0])


@pytest.fixture(scope="module")
def short_mission(ref_vehicle):
    """A sphere station (radius 1 m) and two points 0.6 m apart, arrival at t = 8 s."""
    ball = Body("ball", Sphere(1.0), np.zeros(3), IDENT, Ellipsoid(np.zeros(3), [1.4, 1.4, 1.4], IDENT))
    pts = (InspectionPoint(0.0, 0.0, [3.0, 0.0, 0.0], IDENT, 0.5), InspectionPoint(8.0, 0.0, [3.0, 0.6, 0.0], IDENT, 0.5))
    return Mission("short", Mode.LINGER, pts, Station("ball", (ball,)), ref_vehicle, Limits(0.2, 0.1))


@pytest.fixture
def ctrl(short_mission):
    return LingerMPC(short_mission, 10.0, MPCSettings(horizon=10))


def _steps(ctrl, mission, n, rate_hz=10.0, plant=None, x=None, t0=0.0):
    plant = plant or Dynamics(RigidBodyModel.from_vehicle(mission.vehicle), 1.0 / rate_hz)
    x = start_state(mission) if x is None else x
    out = None
    for k in range(n):
        out = ctrl.step(x, t0 + k / rate_hz)
        x = plant.step(x, out.u)
    return x, out


# ---------------------------------------------------------------------------------------------
# misuse raises InvalidArgumentError naming the argument
# ---------------------------------------------------------------------------------------------
@pytest.mark.parametrize("t", [float("nan"), float("inf"), -float("inf"), None, "x", "0.1", True, [0.1], 10**400])
def test_step_refuses_a_bad_time(ctrl, short_mission, t):
    with pytest.raises(InvalidArgumentError, match=r"^t: ") as e:
        ctrl.step(start_state(short_mission), t)
    assert e.value.argument == "t"
    assert isinstance(e.value, QpmpcError) and isinstance(e.value, ValueError)


@pytest.mark.parametrize("x", ["hello", None, np.zeros(12), np.zeros(14), np.zeros((13, 1)), [[1.0] * 13], [1.0] * 12 + ["a"],
                               {"r": 1}])
def test_step_refuses_a_state_that_is_not_13_numbers(ctrl, x):
    with pytest.raises(InvalidArgumentError, match=r"^x: expected 13 numbers"):
        ctrl.step(x, 0.0)


def test_time_going_backwards_is_refused_and_a_repeated_time_is_a_re_solve(ctrl, short_mission):
    x, out = _steps(ctrl, short_mission, 3)
    with pytest.raises(InvalidArgumentError, match="time went backwards"):
        ctrl.step(x, 0.1)
    again = ctrl.step(x, 0.2)                # the last step's time: solved again at the same time
    assert again.info.result.status is SolveStatus.SOLVED and again.plan.t0 == 0.2
    ctrl.reset()
    assert ctrl.step(start_state(short_mission), 0.0).info.result.status is SolveStatus.SOLVED


@pytest.mark.parametrize("field, value", [
    ("horizon", 1), ("horizon", float("nan")), ("horizon", "x"), ("horizon", 2.5), ("horizon", True), ("horizon", 10**6),
    ("dt", 0.0), ("dt", float("nan")), ("dt", "0.1"), ("dt_growth", 0.5), ("dt_max", -1.0),
    ("q_pos", -1.0), ("q_att", float("nan")), ("q_vel", float("inf")), ("q_rate", -0.1), ("r_u", -0.5), ("c_u", -1e-3),
    ("r_du", -2.0), ("terminal_factor", -1.0), ("slack_l1", 0.0), ("slack_l2", -1.0), ("hold_speed", 0.0),
    ("keepout_margin", -0.1), ("keepout_rows", -1), ("keepout_rows", 1.5), ("keepout_reach", float("nan")),
    ("tube_sides", 2), ("tube_guard", -0.01), ("tube_reach", 0.0), ("sqp_iterations", 0), ("max_iter", -1),
    ("time_limit", -1.0), ("osqp_rho", 0.0), ("solver", "gurobi"), ("solver_settings", "fast"), ("estimate_health", "yes"),
])
def test_settings_refuse_bad_values_naming_the_field(field, value):
    """Issue 9: a negative weight reached OSQP as ``OSQPException: 4`` with a C-level LDL error;
    ``horizon = nan | "x"`` raised builtin errors."""
    with pytest.raises(InvalidArgumentError, match=rf"^MPCSettings\.{field}: "):
        MPCSettings(**{field: value})


@pytest.mark.parametrize("field, value", [("q_contour", -1.0), ("a_brake", 0.0), ("v_cruise", float("nan")),
                                          ("a_accel", -0.1), ("max_cut", 0.0), ("horizon", 1)])
def test_flyby_settings_refuse_bad_values(field, value):
    with pytest.raises(InvalidArgumentError, match=rf"^FlybySettings\.{field}: "):
        FlybySettings(**{field: value})


@pytest.mark.parametrize("cls", [LingerMPC, FlybyMPC])
def test_constructor_refuses_a_bad_mission_rate_or_settings(short_mission, cls):
    with pytest.raises(InvalidArgumentError, match="^mission: expected a qpmpc.Mission, got NoneType"):
        cls(None)
    for rate in (0, -10.0, float("nan"), float("inf"), "10", None, MAX_RATE_HZ * 1.01, MIN_RATE_HZ / 2):
        with pytest.raises(InvalidArgumentError, match="^control_rate_hz: "):
            cls(short_mission, rate)
    with pytest.raises(InvalidArgumentError, match="^settings: "):
        cls(short_mission, 10.0, {"horizon": 10})
    with pytest.raises(InvalidArgumentError, match="^model_vehicle: "):
        cls(short_mission, 10.0, model_vehicle="default")


def test_set_health_refuses_a_bad_mask(ctrl):
    for bad in (np.ones(ctrl.nu - 1, bool), "all", np.full(ctrl.nu, 0.5), np.full(ctrl.nu, 2)):
        with pytest.raises(InvalidArgumentError, match="^healthy: "):
            ctrl.set_health(bad)


# ---------------------------------------------------------------------------------------------
# time jumps
# ---------------------------------------------------------------------------------------------
class _BoundedCalls:
    """Wraps a Dynamics method and fails after ``limit`` calls (an unbounded loop fails fast)."""

    def __init__(self, fn, limit):
        self.fn, self.limit, self.calls = fn, limit, 0

    def __call__(self, *a, **k):
        self.calls += 1
        if self.calls > self.limit:
            raise AssertionError(f"more than {self.limit} model evaluations in one step")
        return self.fn(*a, **k)


@pytest.mark.parametrize("jump", [1e3, 1e9])
@pytest.mark.parametrize("uniform", [True, False])
def test_a_large_forward_jump_does_bounded_work_and_reinitializes(short_mission, jump, uniform):
    """Issue 9: ``step(x, 1e9)`` after steps at 0 and 0.1 ran past 300 s (the shift integrated
    once per period of the gap). Now it re-initializes from the reference: a handful of model
    calls, a solved step, and the plan starts at the new time."""
    st = MPCSettings(horizon=10) if uniform else MPCSettings(horizon=10, dt=0.3)
    ctrl = LingerMPC(short_mission, 10.0, st)
    x, _ = _steps(ctrl, short_mission, 2)
    ctrl.dyn.step = _BoundedCalls(ctrl.dyn.step, 50)
    out = ctrl.step(x, 0.1 + jump)
    assert out.info.result.status is SolveStatus.SOLVED and not out.info.used_previous_plan
    assert out.plan.t0 == 0.1 + jump
    assert np.all(np.isfinite(out.plan.states)) and np.all((out.u >= 0) & (out.u <= ctrl.f_max))
    # the schedule is over: the plan heads for the last point (it was 0.6 m away)
    assert out.plan.states[-1, 1] > x[1] + 1e-3
    # and bad states across a jump are bounded too
    xb = x.copy()
    xb[0] = np.nan
    out = ctrl.step(xb, 0.1 + 2 * jump)
    assert out.info.used_previous_plan and np.all(out.u == 0.0)


# ---------------------------------------------------------------------------------------------
# the control rate only sets how often the QP is solved
# ---------------------------------------------------------------------------------------------
def test_knot_spacing_keeps_the_horizon_in_seconds(short_mission):
    """Issue 9: at ``--rate 200`` the 20-knot horizon was 0.1 s long and the vehicle never moved."""
    for rate in (10.0, 20.0, 100.0, 200.0):
        c = LingerMPC(short_mission, rate, MPCSettings(horizon=20))
        assert c.dt == DEFAULT_KNOT_DT and c.knot_times[-1] == pytest.approx(2.0)
    for rate in (1.0, 2.0, 5.0):          # a knot is never shorter than the time a command is held
        c = LingerMPC(short_mission, rate, MPCSettings(horizon=20))
        assert c.dt == pytest.approx(1.0 / rate)


RATES = [1.0, 2.0, 5.0, 10.0, 20.0, 50.0, 100.0, 200.0]


@pytest.mark.parametrize("rate", [pytest.param(r, marks=pytest.mark.slow) if r >= 50.0 else r for r in RATES])
def test_short_model_flight_completes_over_the_accepted_rate_range(short_mission, rate):
    """The whole accepted range, 1 .. 200 Hz: the 0.6 m leg is flown and the vehicle is at rest
    within 0.05 m of the last point by t = 14 s (arrival scheduled at 8 s), inside the tube."""
    ctrl = LingerMPC(short_mission, rate, MPCSettings(horizon=20))
    plant = Dynamics(RigidBodyModel.from_vehicle(short_mission.vehicle), 1.0 / rate)
    x = start_state(short_mission)
    n = int(round(14.0 * rate))
    lateral = 0.0
    fails = 0
    for k in range(n):
        out = ctrl.step(x, k / rate)
        fails += out.info.used_previous_plan
        x = plant.step(x, out.u)
        lateral = max(lateral, abs(x[0] - 3.0), abs(x[2]))
    assert np.linalg.norm(x[0:3] - short_mission.points[-1].r) < 0.05, x[0:3]
    assert np.linalg.norm(x[7:10]) < 0.01
    assert lateral < 0.1 and fails == 0


def test_at_200_hz_the_vehicle_gets_moving(short_mission):
    """The fast share of the 200 Hz case (the whole flight is in the slow suite): in the first
    2 s the vehicle follows the reference along the leg (at 200 Hz with 20 knots of one control
    period it stayed put)."""
    ctrl = LingerMPC(short_mission, 200.0, MPCSettings(horizon=20))
    x, out = _steps(ctrl, short_mission, 400, rate_hz=200.0)
    ref = ctrl.schedule.states(np.array([2.0]))[0]
    assert x[1] > 0.5 * ref[1] > 0.01 and abs(x[7 + 1]) > 0.01


# ---------------------------------------------------------------------------------------------
# Ctrl-C
# ---------------------------------------------------------------------------------------------
def test_osqp_interrupted_status_is_a_keyboard_interrupt_not_a_failure():
    info = SimpleNamespace(status_val=OSQP_SIGINT, status="interrupted", iter=7, prim_res=0.0, dual_res=0.0, obj_val=0.0)
    with pytest.raises(KeyboardInterrupt):
        _osqp_result(info, 1.0)
    solved = _osqp_result(SimpleNamespace(status_val=1, status="solved", iter=7, prim_res=0.0, dual_res=0.0, obj_val=0.0), 1.0)
    assert solved.status is SolveStatus.SOLVED


def test_interrupt_during_the_solve_leaves_step_as_keyboard_interrupt(ctrl, short_mission):
    """Issue 9: OSQP caught SIGINT, the step became SolveStatus.ERROR and the monitor latched a
    fake fault. An interrupted solve now raises KeyboardInterrupt out of step(), uncounted."""
    x, _ = _steps(ctrl, short_mission, 3)
    raw = ctrl.backend._raw
    real = raw.solve if raw is not None else None

    class Interrupted:
        def __getattr__(self, name):
            return getattr(raw, name)

        def solve(self):
            real()

        @property
        def info(self):
            i = raw.info
            return SimpleNamespace(status_val=OSQP_SIGINT, status="interrupted", iter=i.iter, prim_res=i.prim_res,
                                   dual_res=i.dual_res, obj_val=i.obj_val)

    ctrl.backend._solver._solver = Interrupted()
    before = ctrl.qp_failures
    with pytest.raises(KeyboardInterrupt):
        ctrl.step(x, 0.3)
    assert ctrl.qp_failures == before


_SIGINT_CHILD = textwrap.dedent("""
    import signal, sys
    import numpy as np
    signal.signal(signal.SIGINT, signal.default_int_handler)   # even if started with SIGINT ignored
    sys.path.insert(0, {tests!r})
    from conftest import _small_mission
    from sim.files import load_vehicle
    from qpmpc.mpc import LingerMPC, MPCSettings
    from sim.bench import start_state
    m = _small_mission(load_vehicle("default"))
    # a solve that runs for minutes: no termination test, a huge iteration budget
    ctrl = LingerMPC(m, 10.0, MPCSettings(horizon=20, max_iter=10**9, solver_settings={{"check_termination": 0}}))
    print("solving", flush=True)
    try:
        out = ctrl.step(start_state(m), 0.0)
    except KeyboardInterrupt:
        print("interrupted", ctrl.qp_failures, flush=True)
        sys.exit(130)
    print("STEP_RETURNED", out.info.result.status.value, out.info.result.message, flush=True)
    sys.exit(3)
""")


def test_sigint_inside_osqp_is_an_interrupt_never_a_failed_step(tmp_path):
    """A real SIGINT while OSQP is solving (its own handler catches it and returns "interrupted";
    before the fix the step came back as a solver error, which the monitor latched as a fault):
    step() raises KeyboardInterrupt, nothing is counted as a failure."""
    script = tmp_path / "child.py"
    script.write_text(_SIGINT_CHILD.format(tests=os.path.dirname(__file__)))
    p = subprocess.Popen([sys.executable, str(script)], stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True,
                         cwd=os.path.dirname(os.path.dirname(__file__)), preexec_fn=sigint_as_terminal)
    try:
        assert p.stdout.readline().strip() == "solving"
        time.sleep(1.0)                           # well inside the endless solve
        p.send_signal(signal.SIGINT)
        out, err = p.communicate(timeout=60)
    finally:
        if p.poll() is None:
            p.kill()
            p.communicate()
    assert p.returncode == 130, (p.returncode, out, err[-2000:])
    assert out.strip().splitlines()[-1] == "interrupted 0", out


# ---------------------------------------------------------------------------------------------
# health: told vs inferred, failed steps keep the residual's pairing
# ---------------------------------------------------------------------------------------------
def test_reset_keeps_what_set_health_was_told(ctrl, short_mission):
    h = np.ones(ctrl.nu, bool)
    h[[2, 7]] = False
    ctrl.set_health(h)
    hold_off(ctrl, 4)                        # as if the estimate had inferred thruster 4
    x, out = _steps(ctrl, short_mission, 3)
    assert out.info.believed_failed == (2, 4, 7)
    ctrl.reset()
    assert ctrl.believed_failed == (2, 7)     # told: kept; inferred: forgotten
    x, out = _steps(ctrl, short_mission, 3)
    assert out.info.believed_failed == (2, 7)
    assert np.all(out.u[[2, 7]] == 0.0) and np.all(out.plan.inputs[:, [2, 7]] == 0.0)


def test_believed_failed_reports_what_the_estimate_inferred(short_mission):
    """A stuck-off pair on the plant, never told: once the estimate declares them failed, every
    StepInfo (solved or failed) lists them."""
    ctrl = LingerMPC(short_mission, 10.0, MPCSettings(horizon=10))
    model = RigidBodyModel.from_vehicle(short_mission.vehicle)
    M = np.array(model.allocation, dtype=float)
    # thrusters pushing along +y in the body frame (the leg's direction) fail at t = 1 s
    dead = np.flatnonzero(M[1] > 0.5)
    assert dead.size >= 1
    broken = Dynamics(RigidBodyModel(model.mass, model.inertia, np.where(np.isin(np.arange(M.shape[1]), dead), 0.0, M)), 0.1)
    healthy = Dynamics(model, 0.1)
    x = start_state(short_mission)
    seen = ()
    for k in range(80):
        out = ctrl.step(x, 0.1 * k)
        assert out.info.believed_failed == ctrl.believed_failed
        seen = out.info.believed_failed
        x = (broken if k >= 10 else healthy).step(x, out.u)
        if seen:
            break
    assert seen and set(seen) <= set(dead.tolist()), (seen, dead)
    # a failed step reports it too
    ctrl.backend.solve = lambda: (None, None, SolveResult(SolveStatus.ERROR, message="fake"))
    out = ctrl.step(x, 0.1 * (k + 1))
    assert out.info.used_previous_plan and out.info.believed_failed == seen


@pytest.mark.parametrize("failure", ["solver", "measurement"])
def test_failed_steps_keep_the_health_residual_paired(short_mission, failure):
    """Issue 9, item 4: a failed step updated the command but not the state the next residual
    starts from, so it paired x(k-2) with u(k-1): two forced failures on a perfect plant pushed an
    effectiveness estimate to 1.106. On the controller's own RK4 model as the plant, no estimate
    moves from 1."""
    ctrl = LingerMPC(short_mission, 10.0, MPCSettings(horizon=10))
    plant = Dynamics(RigidBodyModel.from_vehicle(short_mission.vehicle), 0.1)
    x = start_state(short_mission)
    real = ctrl.backend.solve
    fail_at = {15, 16}
    n_fail = 0
    for k in range(40):
        xm = x
        if k in fail_at:
            if failure == "solver":
                ctrl.backend.solve = lambda: (None, None, SolveResult(SolveStatus.ERROR, message="forced"))
            else:
                xm = x.copy()
                xm[3:7] = 0.0                      # an unusable measurement
        out = ctrl.step(xm, 0.1 * k)
        ctrl.backend.solve = real
        n_fail += out.info.used_previous_plan
        x = plant.step(x, out.u)
    assert n_fail == 2
    assert ctrl.estimator.H.diagonal().max() > 1e-6   # the thrusters were commanded: estimates informed
    np.testing.assert_allclose(ctrl.estimator.eta, 1.0, atol=1e-6)
    assert ctrl.believed_failed == ()


def test_a_non_unit_quaternion_on_the_first_step_sends_no_thrust(short_mission):
    ctrl = LingerMPC(short_mission, 10.0, MPCSettings(horizon=10))
    x = start_state(short_mission)
    x[3:7] = [0.0, 0.0, 0.0, 2.0]
    out = ctrl.step(x, 0.0)
    assert out.info.used_previous_plan and out.info.result.status is SolveStatus.NON_FINITE
    assert "quaternion" in out.info.result.message and np.all(out.u == 0.0)
    assert math.isnan(out.info.slack["keep_in"])


def test_steep_taper_flies_without_keep_in_slack(ref_vehicle):
    """Issue 9, item 2: a taper from 0.35 m to 3.0 m over 1 m gave the stages near the narrow end
    a negative apothem (radius at the projection less slope x 0.5), so the keep-in slack was forced
    on every step. With the rows valid over each stage's window the leg is flown with none."""
    ball = Body("ball", Sphere(0.5), np.array([0.0, 0.0, -3.0]), IDENT, Ellipsoid(np.array([0.0, 0.0, -3.0]), [0.9, 0.9, 0.9], IDENT))
    pts = (InspectionPoint(0.0, 0.0, [3.0, 0.0, 0.0], IDENT, 0.35), InspectionPoint(10.0, 0.0, [3.0, 1.0, 0.0], IDENT, 3.0))
    mission = Mission("taper", Mode.LINGER, pts, Station("ball", (ball,)), ref_vehicle, Limits(0.2, 0.1))
    ctrl = LingerMPC(mission, 10.0, MPCSettings(horizon=20))
    plant = Dynamics(RigidBodyModel.from_vehicle(ref_vehicle), 0.1)
    x = start_state(mission)
    worst = 0.0
    for k in range(130):
        out = ctrl.step(x, 0.1 * k)
        assert not out.info.used_previous_plan
        worst = max(worst, out.info.slack["keep_in"])
        x = plant.step(x, out.u)
    assert worst <= 1e-6, f"keep-in slack {worst:.3g} m"
    assert np.linalg.norm(x[0:3] - pts[1].r) < 0.05
