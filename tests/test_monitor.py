"""The runtime monitor: its triggers, the latch, the residual fault isolation, and its own cost."""

import math

import numpy as np
import pytest

from qpmpc.dynamics import Dynamics, RigidBodyModel
from qpmpc.plan import Plan, SolveResult, SolveStatus, StepInfo
from qpmpc.rotation import rot_to_quat
from qpmpc.station import Body, Box, Cylinder, Station, enclosing_ellipsoid
from qpmpc.vehicle import Thruster, Vehicle
from safety import margins
from safety.monitor import KeepIn, Monitor

# /work/shared/reference/freeflyer.yaml: T0..T11 positions [m] and force directions, 0.5 N each
_POS = [(-0.17, 0, 0.12), (-0.17, 0, -0.12), (0.17, 0, 0.12), (0.17, 0, -0.12), (0.12, -0.17, 0), (-0.12, -0.17, 0),
        (0.12, 0.17, 0), (-0.12, 0.17, 0), (0, 0.12, -0.17), (0, -0.12, -0.17), (0, 0.12, 0.17), (0, -0.12, 0.17)]
_DIR = [(1, 0, 0)] * 2 + [(-1, 0, 0)] * 2 + [(0, 1, 0)] * 2 + [(0, -1, 0)] * 2 + [(0, 0, 1)] * 2 + [(0, 0, -1)] * 2
DT = 0.1
SUB = 5
ID = np.array([0, 0, 0, 1.0])


@pytest.fixture(scope="module")
def vehicle():
    thr = tuple(Thruster(np.array(p, float), np.array(d, float), 0.5) for p, d in zip(_POS, _DIR))
    return Vehicle("ref_inspector_10kg", 10.0, np.diag([0.1989, 0.1850, 0.2104]), 0.3, 40.0, thr, 0.3, 0.15)


def _body(name, shape, center, q=ID):
    c = np.asarray(center, float)
    return Body(name, shape, c, np.asarray(q, float), enclosing_ellipsoid(shape, c, np.asarray(q, float), 0.3))


@pytest.fixture(scope="module")
def station():
    """A wall (box, face at x = 4.9) and a module (cylinder along x) 6 m off the route."""
    return Station("test", (_body("wall", Box(np.array([0.2, 6.0, 6.0])), [5.0, 0.0, 0.0]),
                            _body("module", Cylinder(1.5, 6.0), [0.0, 6.0, 0.0], rot_to_quat(np.array([[0, 0, 1], [0, 1, 0], [-1, 0, 0.0]])))))


def _solved(total_ms=5.0, **slack):
    return StepInfo(SolveResult(SolveStatus.SOLVED, solve_ms=1.0), slack={"keep_out": 0.0, "keep_in": 0.0, **slack}, total_ms=total_ms)


def _plan(dyn, x, t, us):
    return Plan(t, DT, dyn.rollout(x, us), us)


def _state(r, v=(0, 0, 0), q=ID, w=(0, 0, 0)):
    return np.r_[r, q, v, w].astype(float)


# ---- nominal: no trigger --------------------------------------------------------------------------

def test_nominal_straight_plan_far_from_the_station_does_not_trigger(vehicle, station):
    dyn = Dynamics(RigidBodyModel.from_vehicle(vehicle), DT)
    keep = [([-4.0, -2.0, 0.0], 1.0), ([3.0, -2.0, 0.0], 1.0)]
    mon = Monitor(station, vehicle, DT, keep_in=keep)
    x = _state([-4.0, -2.0, 0.0])
    u_prev = None
    for k in range(120):
        t = k * DT
        # accelerate gently along +x for 2 s, then coast: a plan like the MPC's, 30 knots
        us = np.zeros((30, 12))
        us[: max(0, 20 - k), [0, 1]] = 0.05
        plan = _plan(dyn, x, t, us)
        v = mon.check(t, x, plan, _solved(), u_prev)
        assert v.ok, (k, v.reason, v.figures)
        u_prev = us[0]
        x = dyn.step(x, u_prev)
    assert not mon.latched and mon.events == []
    assert v.figures["clearance_m"] > 1.0 and v.figures["plan_clearance_m"] > 1.0
    assert v.figures["tube_violation_m"] < 0
    c = mon.cost()
    assert c["n"] == 120 and c["p50"] > 0


# ---- geometry triggers ---------------------------------------------------------------------------

def test_plan_through_a_body_triggers_plan_clearance(vehicle, station):
    mon = Monitor(station, vehicle, DT)
    x = _state([0.0, 0.0, 0.0], v=[0.05, 0, 0])
    states = np.tile(x, (31, 1))
    states[:, 0] = np.linspace(0.0, 6.0, 31)  # straight through the wall at x = 4.9 .. 5.1
    plan = Plan(0.0, DT, states, np.zeros((30, 12)))
    v = mon.check(0.0, x, plan, _solved(), None)
    assert not v.ok and v.reason == "plan_clearance"
    assert v.figures["plan_clearance_m"] < 0 and v.figures["plan_clearance_body"] == "wall"
    assert v.figures["clearance_m"] > 4.0  # the vehicle itself is far from it


def test_heading_at_a_wall_fast_triggers_reachability_in_time(vehicle, station):
    plant = Dynamics(RigidBodyModel.from_vehicle(vehicle), DT / SUB)
    mon = Monitor(station, vehicle, DT)
    x = _state([1.0, 0.0, 0.0], v=[0.3, 0.0, 0.0])
    u = np.zeros(12)
    trig = None
    for k in range(200):
        v = mon.check(k * DT, x, None, None, u if k else None)
        if not v.ok:
            trig = v
            break
        for _ in range(SUB):
            x = plant.step(x, u)
    assert trig is not None and trig.reason == "reachability"
    assert trig.figures["clearance_m"] > margins.MONITOR_CLEARANCE_M
    # the fallback, handed over at the trigger, stops outside the margin
    clear = []
    for k in range(150):
        u = mon.command(x)
        for _ in range(SUB):
            x = plant.step(x, u)
        clear.append(mon.world.clearance(x[0:3], vehicle.radius).distance)
    assert min(clear) > margins.MONITOR_CLEARANCE_M
    assert np.linalg.norm(x[7:10]) < 0.01
    assert mon.state == "hold"


def test_measured_clearance_triggers(vehicle, station):
    mon = Monitor(station, vehicle, DT)
    v = mon.check(0.0, _state([4.9 - 0.3 - 0.02, 0, 0]), None, None, None)
    assert v.reason == "clearance" and v.figures["clearance_m"] == pytest.approx(0.02)


def test_keep_in_tube(vehicle, station):
    keep = KeepIn([([-4.0, -2.0, 0.0], 1.0), ([0.0, -2.0, 0.0], 0.5)])
    assert keep.violation([-2.0, -2.0, 0.75]) == pytest.approx(0.0, abs=1e-12)  # radius 0.75 midway
    mon = Monitor(station, vehicle, DT, keep_in=keep)
    assert mon.check(0.0, _state([-2.0, -2.0, 0.8]), None, None, None).ok  # 5 cm out: tolerated
    mon.reset()
    v = mon.check(0.1, _state([-2.0, -2.0, 0.9]), None, None, None)
    assert v.reason == "keep_in" and v.figures["tube_violation_m"] == pytest.approx(0.15)


# ---- solver health --------------------------------------------------------------------------------

def test_consecutive_qp_failures_slack_and_deadline(vehicle, station):
    far = _state([-4.0, -2.0, 0.0])
    failed = StepInfo(SolveResult(SolveStatus.MAX_ITER), used_previous_plan=True, total_ms=5.0)
    mon = Monitor(station, vehicle, DT)
    for k in range(margins.MAX_CONSECUTIVE_QP_FAILURES - 1):
        assert mon.check(k * DT, far, None, failed, None).ok
    assert mon.check(1.0, far, None, _solved(), None).ok  # a solved step resets the run
    for k in range(margins.MAX_CONSECUTIVE_QP_FAILURES - 1):
        assert mon.check(2.0 + k * DT, far, None, failed, None).ok
    assert mon.check(3.0, far, None, failed, None).reason == "qp_failures"

    # an iterate stopped by its budget that the controller's re-check refused is a slow solve:
    # counted in the streak, never an invalid answer at once; a SOLVED claim refused is invalid
    for claimed in (SolveStatus.MAX_ITER, SolveStatus.TIME_LIMIT, SolveStatus.SOLVED_INACCURATE):
        slow = StepInfo(SolveResult(SolveStatus.CONSTRAINT_VIOLATION, 2000, claimed=claimed), used_previous_plan=True, total_ms=5.0)
        mon = Monitor(station, vehicle, DT)
        for k in range(margins.MAX_CONSECUTIVE_QP_FAILURES - 1):
            v = mon.check(k * DT, far, None, slow, None)
            assert v.ok and v.figures["qp_status"] == f"constraint_violation ({claimed.value})"
        assert mon.check(1.0, far, None, slow, None).reason == "qp_failures"
    for claimed in (SolveStatus.SOLVED, None):
        bad = StepInfo(SolveResult(SolveStatus.CONSTRAINT_VIOLATION, 20, claimed=claimed), used_previous_plan=True, total_ms=5.0)
        assert Monitor(station, vehicle, DT).check(0.0, far, None, bad, None).reason == "qp_invalid"
    nonfinite = StepInfo(SolveResult(SolveStatus.NON_FINITE, 2000, claimed=SolveStatus.MAX_ITER), used_previous_plan=True, total_ms=5.0)
    assert Monitor(station, vehicle, DT).check(0.0, far, None, nonfinite, None).reason == "qp_invalid"

    mon = Monitor(station, vehicle, DT)
    assert mon.check(0.0, far, None, _solved(keep_out=0.5 * margins.SLACK_TOL), None).ok
    assert mon.check(0.1, far, None, _solved(keep_out=2 * margins.SLACK_TOL), None).reason == "slack_keep_out"
    mon = Monitor(station, vehicle, DT)
    assert mon.check(0.0, far, None, _solved(keep_in=float("nan")), None).reason == "slack_keep_in"

    mon = Monitor(station, vehicle, DT)
    late = DT * 1e3 * margins.DEADLINE_FACTOR * 1.5
    for k in range(margins.MAX_CONSECUTIVE_DEADLINE_MISSES - 1):
        assert mon.check(k * DT, far, None, _solved(total_ms=late), None).ok
    assert mon.check(1.0, far, None, _solved(total_ms=late), None).reason == "deadline"


# ---- robustness: never raises, triggers at once ------------------------------------------------------

@pytest.mark.parametrize("case", ["nan_state", "short_state", "nan_input", "big_input", "nan_plan", "raises"])
def test_bad_inputs_and_internal_errors_trigger_within_one_call(vehicle, station, monkeypatch, case):
    mon = Monitor(station, vehicle, DT)
    x = _state([-4.0, -2.0, 0.0])
    u = np.zeros(12)
    plan = None
    expected = {"nan_state": "non_finite_state", "short_state": "non_finite_state", "nan_input": "non_finite_input",
                "big_input": "input_out_of_bounds", "nan_plan": "non_finite_plan"}.get(case)
    if case == "nan_state":
        x[8] = np.nan
    elif case == "short_state":
        x = x[:10]
    elif case == "nan_input":
        u[3] = np.nan
    elif case == "big_input":
        u[3] = 2.0
    elif case == "nan_plan":
        states = np.tile(x, (5, 1))
        states[2, 0] = np.inf
        plan = Plan(0.0, DT, states, np.zeros((4, 12)))
    elif case == "raises":
        def boom(*a, **k):
            raise RuntimeError("fcl exploded")
        monkeypatch.setattr(mon.world, "clearance", boom)
    v = mon.check(0.0, x, plan, None, u)
    assert not v.ok and mon.latched
    if case == "raises":
        assert v.reason.startswith("monitor_error:") and "fcl exploded" in v.reason
        assert mon.errors == 1
    else:
        assert v.reason == expected
    assert mon.trigger.t == 0.0 and mon.events[0].reason == v.reason
    cmd = mon.command(x if case != "short_state" else np.full(13, np.nan))
    assert np.all(np.isfinite(cmd)) and np.all(cmd >= 0) and np.all(cmd <= vehicle.f_max)


def test_latch_holds_until_reset(vehicle, station):
    mon = Monitor(station, vehicle, DT)
    far = _state([-4.0, -2.0, 0.0])
    with pytest.raises(RuntimeError):
        mon.command(far)
    assert mon.check(0.0, far, None, None, None).ok
    bad = mon.check(0.1, _state([4.9 - 0.3 - 0.01, 0, 0]), None, None, None)
    assert bad.reason == "clearance"
    for k in range(5):
        v = mon.check(0.2 + k * DT, far, None, _solved(), np.zeros(12))
        assert not v.ok and v.reason == "clearance" and v.figures["now"] is None
    assert len(mon.events) == 1 and mon.trigger.t == pytest.approx(0.1)
    assert mon.state in ("brake", "hold")
    mon.reset()
    assert not mon.latched and mon.check(1.0, far, None, None, None).ok
    assert len(mon.events) == 1  # the log is kept


# ---- residual: detection and isolation -----------------------------------------------------------

def _fly_with_fault(vehicle, station, failed, steps=40, onset=10, seed=0, kind="off"):
    """Commands like an MPC's: a slow push along +x on T0/T1 plus small seeded corrections on
    every thruster; the plant loses (or sticks on) ``failed`` at step ``onset``."""
    rng = np.random.default_rng(seed)
    plant = Dynamics(RigidBodyModel.from_vehicle(vehicle), DT / SUB)
    mon = Monitor(station, vehicle, DT)
    x = _state([-4.0, -2.0, 0.0])
    u_prev = None
    for k in range(steps):
        v = mon.check(k * DT, x, None, None, u_prev)
        if not v.ok:
            return mon, k, v
        u = rng.uniform(0.0, 0.12, 12)
        u[[0, 1]] += 0.2
        u[list(failed)] = np.maximum(u[list(failed)], 0.15)  # the failed ones are in use
        ua = u.copy()
        if k >= onset:
            ua[list(failed)] = 0.0 if kind == "off" else vehicle.f_max[list(failed)]
        for _ in range(SUB):
            x = plant.step(x, ua)
        u_prev = u
    return mon, None, None


@pytest.mark.parametrize("thruster", [1, 4, 9, 11])
def test_residual_flags_and_identifies_a_stuck_off_thruster(vehicle, station, thruster):
    mon, k, v = _fly_with_fault(vehicle, station, (thruster,))
    assert v is not None and v.reason == "residual"
    # the onset is felt in the check of step 11; RESIDUAL_CONSECUTIVE exceedances later it fires
    assert k <= 11 + margins.RESIDUAL_CONSECUTIVE
    assert mon.suspected == {thruster: "off"}
    assert not mon.healthy_mask[thruster] and mon.healthy_mask.sum() == 11
    assert not mon.fallback.healthy[thruster]


def test_residual_identifies_a_stuck_on_thruster(vehicle, station):
    mon, k, v = _fly_with_fault(vehicle, station, (6,), kind="on")
    assert v is not None and v.reason == "residual"
    assert mon.suspected == {6: "on"}
    assert mon.stuck_on_mask[6] and mon.fallback.stuck_on[6]


def test_residual_identifies_four_failures(vehicle, station):
    mon, k, v = _fly_with_fault(vehicle, station, (0, 2, 7, 9))
    assert v is not None and v.reason == "residual"
    assert mon.suspected == {0: "off", 2: "off", 7: "off", 9: "off"}


def test_no_residual_trigger_without_fault(vehicle, station):
    mon, k, v = _fly_with_fault(vehicle, station, (), steps=60)
    assert v is None and not mon.latched


# ---- cost on a 26-body station ----------------------------------------------------------------------

def _gateway26():
    """The approximate Gateway of the reference geometry: 6 modules, 16 ROSA panels, 4 ESM wings."""

    def along(axis):
        z = np.asarray(axis, float)
        x = np.cross([0, 1, 0], z) if abs(z[1]) < 0.9 else np.cross(z, [1, 0, 0])
        x /= np.linalg.norm(x)
        return rot_to_quat(np.column_stack([x, np.cross(z, x), z]))

    mods = [("PPE", (-6.05, 0, 0), (1, 0, 0), 1.5, 4.5), ("HALO", (0, 0, 0), (1, 0, 0), 1.5, 7.0),
            ("LUNAR_I_HAB", (7.25, 0, 0), (1, 0, 0), 2.2, 6.5), ("ESPRIT", (0.5, 0, 5.2), (0, 0, 1), 2.3, 6.4),
            ("AIRLOCK", (7.25, 5.2, 0), (0, 1, 0), 1.5, 5.0), ("ORION", (14.65, 0, 0), (1, 0, 0), 2.5, 7.3)]
    bodies = [_body(n, Cylinder(r, L), c, along(a)) for n, c, a, r, L in mods]
    panel = Box(np.array([3.5, 5.5, 0.1]))
    for side, sgn in (("PORT", -1), ("STBD", 1)):
        for k, y in enumerate((5.75, 11.25, 16.75, 22.25)):
            for tag, x in (("A", -7.8), ("F", -4.3)):
                bodies.append(_body(f"ROSA_{side}_{k}{tag}", panel, [x, sgn * y, 0.0]))
    wing = Box(np.array([2.0, 7.0, 0.05]))
    for k, (c, wxyz) in enumerate([((16.3, 4.243, 4.243), (0.92388, 0.382683, 0, 0)), ((16.3, -4.243, 4.243), (0.382683, 0.92388, 0, 0)),
                                   ((16.3, -4.243, -4.243), (-0.382683, 0.92388, 0, 0)), ((16.3, 4.243, -4.243), (-0.92388, 0.382683, 0, 0))]):
        q = np.array([wxyz[1], wxyz[2], wxyz[3], wxyz[0]])
        bodies.append(_body(f"ESM_WING_{k}", wing, c, q / np.linalg.norm(q)))
    return Station("gateway26", tuple(bodies))


def test_cost_per_check_on_a_26_body_station(vehicle):
    st = _gateway26()
    assert len(st.bodies) == 26
    dyn = Dynamics(RigidBodyModel.from_vehicle(vehicle), DT)
    # 1.7 m under HALO and PPE, along the stack
    keep = [([-6.0, 0.0, -3.5], 1.0), ([6.0, 0.0, -3.5], 1.0)]
    mon = Monitor(st, vehicle, DT, keep_in=keep)
    x = _state([-6.0, 0.0, -3.5], v=[0.2, 0, 0])
    u_prev = None
    for k in range(150):
        us = np.zeros((30, 12))
        plan = _plan(dyn, x, k * DT, us)
        v = mon.check(k * DT, x, plan, _solved(), u_prev)
        assert v.ok, (k, v.reason)
        u_prev = us[0]
        x = dyn.step(x, u_prev)
    c = mon.cost()
    print(f"\nmonitor check on 26 bodies: p50 {c['p50']:.2f} ms, p99 {c['p99']:.2f} ms, max {c['max']:.2f} ms")
    assert c["p50"] < 20.0  # generous: a sanity bound, the figure itself is reported
    assert math.isfinite(c["p99"])


def test_independent_of_the_mpc_and_the_simulator():
    """The safety package imports neither the MPC's constraint/QP code, OSQP, sim nor MuJoCo."""
    import subprocess
    import sys

    code = ("import sys, safety.monitor, safety.fallback, safety.reach, safety.world, safety.margins; "
            "bad = [m for m in sys.modules if m.split('.')[0] in ('sim', 'mujoco', 'osqp') "
            "or m in ('qpmpc.mpc', 'qpmpc.qp', 'qpmpc.geometry', 'qpmpc.solvers', 'qpmpc.flyby')]; "
            "print(bad); sys.exit(1 if bad else 0)")
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=60)
    assert out.returncode == 0, out.stdout + out.stderr


# ---- stuck on: parsimony, the fallback's own commands, closed loop -----------------------------------

@pytest.mark.parametrize("u1", [0.0, 0.02, 0.06])
def test_isolator_prefers_a_single_stuck_on_thruster_over_an_on_off_pair(vehicle, u1):
    """T3 stuck on while T1 (its exact opposite) is commanded small or zero: only {3: on}; T1's
    failure is not needed to explain the residual."""
    from safety.monitor import FaultIsolator

    rng = np.random.default_rng(3)
    iso = FaultIsolator(vehicle, DT)
    plant = Dynamics(RigidBodyModel.from_vehicle(vehicle), DT / SUB)
    x = _state([0.0, 0.0, 0.0], v=[0.1, 0, 0])
    for k in range(8):
        u = rng.uniform(0.0, 0.05, 12)
        u[1] = u1
        u[3] = 0.0 if k % 2 else 0.03
        ua = u.copy()
        ua[3] = vehicle.f_max[3]
        xn = x
        for _ in range(SUB):
            xn = plant.step(xn, ua)
        res = iso.update(x, u, xn, DT)
        x = xn
        assert res.exceeded
        assert res.suspects == {3: "on"}, (k, res.suspects)


def test_isolator_keeps_a_stuck_on_hypothesis_under_the_fallbacks_cancelling_command(vehicle):
    """The fallback cancels T3 (stuck on, commanded 0) with T1 at full thrust: "T3 on" and "T1 off"
    then give the very same residual. The hypothesis held is kept; without it, the one under
    which an equilibrium exists is chosen, never the pair."""
    from safety.monitor import FaultIsolator

    iso = FaultIsolator(vehicle, DT)
    plant = Dynamics(RigidBodyModel.from_vehicle(vehicle), DT / SUB)
    x = _state([0.0, 0.0, 0.0])
    u = np.zeros(12)
    u[1] = vehicle.f_max[1]
    for k in range(8):
        ua = u.copy()
        ua[3] = vehicle.f_max[3]
        xn = x
        for _ in range(SUB):
            xn = plant.step(xn, ua)
        res = iso.update(x, u, xn, DT, prior={3: "on"})
        x = xn
        assert res.suspects == {3: "on"}, (k, res.suspects)
    # a wrong held pair (T1 suspected off, so not commanded) under which nothing can cancel T3
    iso.reset()
    u = np.zeros(12)
    for k in range(4):
        ua = u.copy()
        ua[3] = vehicle.f_max[3]
        xn = x
        for _ in range(SUB):
            xn = plant.step(xn, ua)
        res = iso.update(x, u, xn, DT, prior={3: "on", 1: "off"})
        x = xn
    assert res.suspects == {3: "on"}


def _iso_steps(vehicle, iso, U, plant_fault, prior, x=None):
    plant = Dynamics(RigidBodyModel.from_vehicle(vehicle), DT / SUB)
    x = _state([0.0, 0.0, 0.0]) if x is None else x
    out = []
    for u in U:
        ua = plant_fault(np.array(u, dtype=float))
        xn = x
        for _ in range(SUB):
            xn = plant.step(xn, ua)
        out.append(iso.update(x, np.array(u, dtype=float), xn, DT, prior=prior))
        x = xn
    return out


def test_a_held_stuck_on_suspicion_the_nominal_model_refutes_is_dropped(vehicle):
    """Census row 598: 6 and 7 died while commanded at full thrust, the same residual as 4 and 5
    stuck on, and the isolator named "4, 5 on". Once the fallback stopped commanding 6 and 7,
    nothing accelerated: the nominal model explained every step, no residual run started, and
    the wrong suspicion was held to the end (5 m out of the tube). The held hypothesis predicts
    1 N it never sees: after RESIDUAL_CONSECUTIVE such steps both members are refuted."""
    from safety import margins as mg
    from safety.monitor import FaultIsolator

    iso = FaultIsolator(vehicle, DT)
    U = np.zeros((6, 12))
    U[:, 0] = U[:, 1] = 0.02  # small commands elsewhere, 4 to 7 not commanded

    def dead67(u):
        u[[6, 7]] = 0.0
        return u

    res = _iso_steps(vehicle, iso, U, dead67, {4: "on", 5: "on"})
    assert all(not r.exceeded and r.suspects == {} for r in res)
    k = mg.RESIDUAL_CONSECUTIVE
    assert [r.refuted for r in res[:k - 1]] == [()] * (k - 1)
    assert res[k - 1].refuted == (4, 5)


def test_a_true_stuck_on_or_an_idle_off_suspicion_is_never_refuted(vehicle):
    """The refutation only judges steps the nominal model explains, and only members whose own
    predicted deviation is large: a thruster really stuck on (cancelled or not) leaves a residual
    or matches its prediction, and an off thruster that is not commanded predicts nothing."""
    from safety.monitor import FaultIsolator

    iso = FaultIsolator(vehicle, DT)
    U = np.zeros((8, 12))
    U[:, 1] = vehicle.f_max[1]  # the fallback cancelling T3 with T1

    def on3(u):
        u[3] = vehicle.f_max[3]
        return u

    res = _iso_steps(vehicle, iso, U, on3, {3: "on"})
    assert all(r.refuted == () for r in res)
    iso.reset()
    U = np.zeros((8, 12))
    U[:, 0] = 0.05

    def off2(u):
        u[2] = 0.0
        return u

    res = _iso_steps(vehicle, iso, U, off2, {2: "off"})  # 2 never commanded: no evidence either way
    assert all(r.refuted == () and not r.exceeded for r in res)
    iso.reset()
    U[:, 2] = 0.3  # 2 commanded and firing: the off suspicion is refuted

    res = _iso_steps(vehicle, iso, U, lambda u: u, {2: "off"})
    assert res[-1].refuted == (2,)


def test_the_monitor_drops_a_refuted_suspicion_and_tells_the_fallback(vehicle, station):
    """T3 fires at full thrust for 4 steps (latched, "3 on" suspected, the fallback cancels it
    with T1), then stops (a valve that closes again): the fallback's cancelling command now
    moves the vehicle exactly as the nominal model says, the suspicion predicts it should not,
    and it is dropped; the fallback then plans with T3 again."""
    from safety.monitor import Monitor

    mon = Monitor(station, vehicle, DT, check_deadline=False)
    plant = Dynamics(RigidBodyModel.from_vehicle(vehicle), DT / SUB)
    x = _state([0.0, 0.0, 0.0])
    u = np.zeros(12)
    seen = []
    for k in range(14):
        mon.check(k * DT, x, None, None, u if k else None)
        seen.append(dict(mon.suspected))
        u = mon.command(x) if mon.latched else np.zeros(12)
        ua = u.copy()
        if k < 4:
            ua[3] = vehicle.f_max[3]
        xn = x
        for _ in range(SUB):
            xn = plant.step(xn, ua)
        x = xn
    assert mon.latched and mon.trigger.reason == "residual"
    assert {3: "on"} in seen
    assert seen[-1] == {} and not mon.fallback.stuck_on.any() and mon.fallback.healthy[3]


def test_stuck_on_thruster_closed_loop_monitor_and_fallback_stop(vehicle, station):
    """RK4 plant, T3 stuck on at full thrust from t = 0 while coasting at 0.2 m/s: the residual
    triggers within a few steps with {3: on} only, and the fallback (T1 cancelling T3) stops the
    vehicle and holds it within a few metres."""
    plant = Dynamics(RigidBodyModel.from_vehicle(vehicle), DT / SUB)
    mon = Monitor(station, vehicle, DT)
    v0 = 0.2 * np.array([0.6, -0.48, 0.64])
    x0 = _state([-4.0, -2.0, 0.0], v=v0)
    x = x0.copy()
    u_prev = None
    k_trigger = None
    speeds, dist = [], []
    for k in range(450):
        v = mon.check(k * DT, x, None, None, u_prev)
        if mon.latched and k_trigger is None:
            k_trigger = k
            assert v.reason == "residual"
        u = mon.command(x) if mon.latched else np.zeros(12)
        ua = u.copy()
        ua[3] = vehicle.f_max[3]
        for _ in range(SUB):
            x = plant.step(x, ua)
        u_prev = u
        speeds.append(float(np.linalg.norm(x[7:10])))
        # distance from the straight line the vehicle was on
        d = x[0:3] - x0[0:3]
        dist.append(float(np.linalg.norm(d - (d @ v0) / (v0 @ v0) * v0)))
    assert k_trigger is not None and k_trigger <= 1 + margins.RESIDUAL_CONSECUTIVE
    assert mon.suspected == {3: "on"}
    assert mon.fallback.stuck_on[3] and mon.fallback.healthy[1]
    speeds = np.array(speeds)
    assert np.all(speeds[400:] < 0.01), speeds[400:].max()  # at rest within 40 s, and stays
    assert max(dist) < 3.0
    assert mon.state == "hold"
    assert np.linalg.norm(x[0:3] - mon.fallback.r_hold) < 0.05


# ---- issue 9: every flown plan's slack; the controller's belief; a stop that cannot be made -------

@pytest.mark.parametrize("status", [SolveStatus.SOLVED, SolveStatus.MAX_ITER, SolveStatus.SOLVED_INACCURATE,
                                    SolveStatus.TIME_LIMIT])
@pytest.mark.parametrize("group", ["keep_out", "keep_in"])
def test_the_slack_of_every_flown_plan_is_judged(vehicle, station, status, group):
    """A budget-stopped plan that passed the controller's re-check is flown: its slack counts."""
    far = _state([-4.0, -2.0, 0.0])
    slack = {"keep_out": 0.0, "keep_in": 0.0, group: 0.2}
    flown = StepInfo(SolveResult(status), used_previous_plan=False, slack=slack, total_ms=5.0)
    v = Monitor(station, vehicle, DT).check(0.0, far, None, flown, None)
    assert v.reason == f"slack_{group}" and v.figures[f"slack_{group}"] == 0.2


def test_a_step_that_flies_the_previous_plan_is_not_judged_on_slack(vehicle, station):
    far = _state([-4.0, -2.0, 0.0])
    old = StepInfo(SolveResult(SolveStatus.MAX_ITER), used_previous_plan=True,
                   slack={"keep_out": float("nan"), "keep_in": float("nan")}, total_ms=5.0)
    v = Monitor(station, vehicle, DT).check(0.0, far, None, old, None)
    assert v.ok and "slack_keep_in" not in v.figures


def _coasting_keep_in():
    # the 2-point linger mission: points [3, 0, 0] -> [3, 1, 0], r_in 1 m
    return [([3.0, 0.0, 0.0], 1.0), ([3.0, 1.0, 0.0], 1.0)]


def _believing(*failed):
    return StepInfo(SolveResult(SolveStatus.SOLVED), slack={"keep_out": 0.0, "keep_in": 0.0}, total_ms=5.0,
                    believed_failed=tuple(failed))


def test_the_controllers_belief_reaches_the_monitor_and_the_fallback(vehicle, station):
    mon = Monitor(station, vehicle, DT, keep_in=_coasting_keep_in())
    x = _state([3.0, 0.2, 0.0])
    v = mon.check(0.0, x, None, _believing(6, 7), None)
    assert v.ok and v.figures["believed_failed"] == [6, 7]
    assert np.flatnonzero(~mon.healthy_mask).tolist() == [6, 7]
    mon.check(0.1, _state([3.0, 0.2, 1.5]), None, _believing(6, 7), None)  # outside the tube: latch
    assert mon.latched
    assert np.flatnonzero(~mon.fallback.healthy).tolist() == [6, 7]
    assert np.all(mon.command(_state([3.0, 0.2, 1.5], v=(0, 0.05, 0)))[[6, 7]] == 0)
    # malformed entries of the field are ignored, not a crash
    mon = Monitor(station, vehicle, DT, keep_in=_coasting_keep_in())
    v = mon.check(0.0, x, None, _believing(6, "x", 99, -1, 2.5, True), None)
    assert v.ok and v.figures["believed_failed"] == [6]


def test_a_vehicle_that_cannot_stop_before_the_last_point_triggers_at_once(vehicle, station):
    """The coasting case at the onset: 0.29 m short of the last point at 0.116 m/s along +y, with
    the -y thrusters (6, 7) believed failed, it needs a turn first and stops ~0.5 m further."""
    x = _state([3.0, 0.709, 0.0], v=(0.0, 0.116, 0.0))
    mon = Monitor(station, vehicle, DT, keep_in=_coasting_keep_in())
    assert mon.check(0.0, x, None, _believing(), None).ok  # every thruster: a straight 0.1 m stop
    mon = Monitor(station, vehicle, DT, keep_in=_coasting_keep_in())
    v = mon.check(0.0, x, None, _believing(6, 7), None)
    assert v.reason == "cannot_stop" and v.figures["cannot_stop"] == "last_point"
    assert v.figures["stop_strategy"] == "turn_first"
    assert 0.29 + margins.TUBE_TOLERANCE_M < v.figures["stop_distance_m"] < 1.29  # inside the tube's end cap
    # the same suspicion from the monitor's own isolation counts alike
    mon = Monitor(station, vehicle, DT, keep_in=_coasting_keep_in())
    mon.suspected = {6: "off", 7: "off"}
    assert mon.check(0.0, x, None, None, None).reason == "cannot_stop"


def test_a_vehicle_that_would_brake_out_of_the_tube_triggers(vehicle, station):
    """Drifting toward the tube's wall (+z, 0.65 m off the axis) with the -z thrusters believed
    failed (with them the straight stop, 0.1 m, ends more than ``STOP_INSIDE_M`` inside)."""
    x = _state([3.0, 0.5, 0.65], v=(0.0, 0.0, 0.116))
    mon = Monitor(station, vehicle, DT, keep_in=_coasting_keep_in())
    assert mon.check(0.0, x, None, _believing(), None).ok
    mon = Monitor(station, vehicle, DT, keep_in=_coasting_keep_in())
    v = mon.check(0.0, x, None, _believing(10, 11), None)
    assert v.reason == "cannot_stop" and v.figures["cannot_stop"] == "keep_in"
    # when no stop is known at all (every thruster believed failed: no straight brake, no turn,
    # not even with coupled thrusters) it hands over at once (before: no verdict, and the
    # coasting path was only swept for clearance; see tests/test_no_clean_stop.py)
    mon = Monitor(station, vehicle, DT, keep_in=_coasting_keep_in())
    v = mon.check(0.0, _state([3.0, 0.5, 0.0], v=(0.0, 0.05, 0.0)), None, _believing(*range(12)), None)
    assert v.figures["stop_strategy"] == "none" and v.reason == "cannot_stop" and v.figures["cannot_stop"] == "no_stop"


def test_the_judged_stop_must_end_the_margin_inside_the_tube(vehicle, station):
    """``cannot_stop`` fires once the judged stop comes closer than ``STOP_INSIDE_M`` to the tube's
    edge, not only once it leaves the tube by the tolerance: the fallback's real stop goes further
    (linger census row 208). Sampled on both sides of the boundary, and where the old rule would
    still have said ok (the stop inside the tube, and outside it within the tolerance)."""
    from safety.reach import braking

    v = (0.0, 0.0, 0.116)  # toward the wall (+z), every thruster healthy: a straight stop
    probe = braking(vehicle, _state([3.0, 0.5, 0.0], v=v), DT)
    assert probe.strategy == "straight" and probe.distance > 0.01
    edge = 1.0 - probe.distance  # the start from which the stop ends exactly at the wall

    def verdict(end_inside):  # the stop ends ``end_inside`` m inside the wall (< 0: outside)
        mon = Monitor(station, vehicle, DT, keep_in=_coasting_keep_in())
        return mon.check(0.0, _state([3.0, 0.5, edge - end_inside], v=v), None, _believing(), None)

    for end_inside in (margins.STOP_INSIDE_M + 0.01, 0.5):
        assert verdict(end_inside).ok
    for end_inside in (margins.STOP_INSIDE_M - 0.01, 0.1, 0.0, -0.05, -margins.TUBE_TOLERANCE_M + 0.01):
        out = verdict(end_inside)
        assert out.reason == "cannot_stop" and out.figures["cannot_stop"] == "keep_in", end_inside
        assert out.figures["stop_strategy"] == "straight"

    # the plan's end keeps the benefit of the doubt by the tolerance, not by the margin (recovery
    # draw 0 of seed 2026 latched passing a corner with the margin there too): a plan ending where
    # its stop ends inside the tube, or outside within the tolerance, lets the state within the
    # margin fly on; one whose stop leaves by more does not
    x = _state([3.0, 0.5, edge - 0.1], v=v)

    def with_plan(end_inside):
        xe = _state([3.0, 0.5, edge - end_inside], v=v)
        plan = Plan(0.0, DT, np.repeat(xe[None], 21, axis=0), np.zeros((20, 12)))
        mon = Monitor(station, vehicle, DT, keep_in=_coasting_keep_in())
        return mon.check(0.0, x, plan, _believing(), None)

    for end_inside in (0.1, 0.0, -margins.TUBE_TOLERANCE_M + 0.01):
        assert with_plan(end_inside).ok, end_inside
    for end_inside in (-margins.TUBE_TOLERANCE_M - 0.01, -0.3):
        out = with_plan(end_inside)
        assert out.reason == "cannot_stop" and out.figures["cannot_stop"] == "keep_in", end_inside


def _straight_plan(x0, v_end, stop_at=None, n=20):
    """A plan of n knots from x0 along +y, at constant speed (coasting) or braking to rest at ``stop_at``."""
    st = np.repeat(x0[None], n + 1, axis=0)
    y0, v0 = x0[1], x0[8]
    if stop_at is None:
        st[:, 1] = y0 + v0 * DT * np.arange(n + 1)
    else:
        s = np.linspace(0.0, 1.0, n + 1)
        st[:, 1] = y0 + (stop_at - y0) * (2 * s - s * s)
        st[:, 8] = v0 * (1 - s)
    return Plan(0.0, DT, st, np.zeros((n, 12)))


def test_a_plan_that_stops_in_time_gets_the_benefit_of_the_doubt(vehicle, station):
    """The same state as the coasting case: a plan that coasts on triggers cannot_stop, a plan that
    brakes to rest at the last point does not (the MPC knows its own thrusters)."""
    x = _state([3.0, 0.709, 0.0], v=(0.0, 0.116, 0.0))
    mon = Monitor(station, vehicle, DT, keep_in=_coasting_keep_in())
    v = mon.check(0.0, x, _straight_plan(x, 0.116), _believing(6, 7), None)
    assert v.reason == "cannot_stop" and v.figures["plan_stop_distance_m"] > 0.3
    mon = Monitor(station, vehicle, DT, keep_in=_coasting_keep_in())
    v = mon.check(0.0, x, _straight_plan(x, 0.0, stop_at=1.0), _believing(6, 7), None)
    assert v.ok, v.reason


def test_keep_in_leg_is_the_nearest_segment():
    k = KeepIn([([0.0, 0, 0], 1.0), ([4.0, 0, 0], 1.0), ([4.0, 4.0, 0], 1.0)])
    assert k.leg([1.0, 0.3, 0]) == 0 and k.leg([4.2, 3.0, 0]) == 1 and k.leg([4.0, 0.0, 0]) == 1
    assert KeepIn([([0.0, 0, 0], 1.0)]).leg([1.0, 0, 0]) == -1


def _guard_puts_4_back(mon, plant, x, t0, steps, *, trip_at, latch_at=None):
    """Fly ``mon``'s fallback with thruster 4 dead in ``plant`` from ``x`` at ``t0``: latched at
    step ``latch_at`` (``None``: latched already), the runaway guard trips at ``trip_at`` (as when
    the speed rises under the fallback, see StopAndHold._guard: 4 is back in use and the fallback
    brakes anew). Returns (4 was put back and not suspected then, the step the fallback dropped it
    again after the isolator named it off, or None)."""
    u_prev, put_back, dropped = None, None, None
    for j in range(steps):
        tj = t0 + j * DT
        if j == latch_at:
            mon._latch(tj, "qp_failures", {})  # latched (any reason), without 4
            assert mon.latched and not mon.fallback.healthy[4]
        mon.check(tj, x, None, None, u_prev)
        u = np.zeros(12)
        if mon.latched:
            if j == trip_at:
                mon.fallback.guard_trips += 1
                mon.fallback.set_health(np.ones(12, bool))
                mon.fallback.reset()
            u = mon.command(x)
            if j == trip_at:
                put_back = bool(mon.fallback.healthy[4]) and 4 not in mon.suspected
            if put_back and dropped is None and mon.suspected.get(4) == "off" and not mon.fallback.healthy[4]:
                dropped = j
        ua = u.copy()
        ua[4] = 0.0  # 4 is dead
        for _ in range(SUB):
            x = plant.step(x, ua)
        u_prev = u
    return put_back, dropped


def test_a_thruster_the_guard_put_back_goes_out_again_when_the_isolator_names_it_off(vehicle, station):
    """The runaway guard puts suspected-off thrusters back when the speed rises under the
    fallback; failures nobody has named yet fool it (linger census seed 2028, row 22: 1, 3, 5,
    10 off, the guard put 5 back, and the hold kept commanding 5 after the isolator had named it
    off again, 0.26 m into a keep-out). The isolator's suspicion after the trip is new evidence:
    the fallback drops the thruster again."""
    mon, k, v = _fly_with_fault(vehicle, station, (4,))
    assert v is not None and v.reason == "residual" and mon.suspected == {4: "off"}
    assert not mon.fallback.healthy[4]
    plant = Dynamics(RigidBodyModel.from_vehicle(vehicle), DT / SUB)
    # moving along -y: stopping needs +y (thrusters 4 and 5)
    x = _state([-4.0, -2.0, 0.0], v=(0.0, -0.03, 0.0))
    mon.fallback.reset()
    put_back, dropped = _guard_puts_4_back(mon, plant, x, (k + 1) * DT, 120, trip_at=5)
    assert put_back
    assert dropped is not None, "the isolator named 4 off again but the fallback kept using it"
    assert not mon.fallback.healthy[4] and mon.suspected.get(4) == "off"


def test_a_thruster_identified_off_at_a_resume_that_the_guard_put_back_can_be_named_off_again(vehicle, station):
    """Recovery campaign draw 170 (0, 1, 4 off, identified so at two resumes): latched a third
    time, the runaway guard put all three back in use, and the residual predicted them with the
    identified (off) vehicle, so their not answering the hold's commands was explained every step:
    the isolator never named them again, and the hold commanded them for 245 s without coming to
    rest, spun up to 0.84 rad/s and burned the tank dry. Put back, a thruster is predicted as
    commanded: the isolator names it off again and the fallback drops it."""
    mon, k, v = _fly_with_fault(vehicle, station, (4,))
    assert v is not None and v.reason == "residual" and mon.suspected == {4: "off"}
    t = (k + 1) * DT
    mon.resume(t, {4: "off"})  # identified off, certified
    assert mon.known == {4: ("off", 0.0)} and not mon.latched
    plant = Dynamics(RigidBodyModel.from_vehicle(vehicle), DT / SUB)
    x = _state([-4.0, -2.0, 0.0], v=(0.0, -0.03, 0.0))  # stopping needs +y (thrusters 4 and 5)
    put_back, dropped = _guard_puts_4_back(mon, plant, x, t + DT, 150, trip_at=8, latch_at=2)
    assert put_back
    assert dropped is not None, "4 (identified off, put back by the guard) was never named off again"
    assert not mon.fallback.healthy[4]
    # put back by the guard, 4 is predicted as commanded until the next resume
    assert mon.effective_command(np.full(12, 0.1))[4] == pytest.approx(0.1)
