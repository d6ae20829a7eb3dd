"""Fault identification (qpmpc/identify.py, qpmpc/health.py) against the faults that fooled the
old effectiveness estimate: a stuck-on thruster whose opposite ("canceller") got declared failed.

Open loop on the controller's own RK4 model as the plant (fast), with seeded commands; the
MuJoCo sweep of the 12 stuck-on flights is benchmarks/identify_sweep.py and the slow test at the end.
"""

from __future__ import annotations

import numpy as np
import pytest

from qpmpc.dynamics import Dynamics, RigidBodyModel, make_state
from qpmpc.health import ThrusterHealthEstimator
from qpmpc.identify import FaultIdentifier, IdentificationError

DT = 0.1


@pytest.fixture(scope="module")
def model(ref_vehicle):
    return RigidBodyModel.from_vehicle(ref_vehicle)


def _canceller(M, j):
    cos = (M.T @ M[:, j]) / (np.linalg.norm(M, axis=0) * np.linalg.norm(M[:, j]))
    return int(np.argmin(cos))


def _commands(rng, n, f_max, k, density=0.3):
    """Seeded sparse commands, as a controller sends them (most thrusters idle)."""
    u = rng.uniform(0.0, f_max, size=(k, n))
    return np.where(rng.random((k, n)) < density, u, 0.0)


def _fly(model, commands, fault, *, onset=0, plant_model=None, x0=None, est=None, adapt=None):
    """Open loop: the model predicts, a faulted copy flies. ``fault(u) -> u_true``.
    ``adapt(k, u) -> u`` may change the command from the onset on (a controller reacting).
    Returns the estimator and the per-step (fault_estimate, failed) history."""
    dyn = Dynamics(model, DT)
    plant = Dynamics(plant_model or model, DT)
    est = est or ThrusterHealthEstimator(dyn, DT)
    x = make_state([0, 0, 0], [0, 0, 0, 1]) if x0 is None else x0
    hist = []
    for k, u in enumerate(commands):
        if adapt is not None and k >= onset:
            u = adapt(k, u)
        u_true = fault(u) if k >= onset else u
        x1 = plant.step(x, u_true)
        failed = est.update(x, u, x1).copy()
        hist.append((est.fault_estimate(), failed))
        x = x1
    _fly.last_x = x
    return est, hist


@pytest.mark.parametrize("j", range(12))
def test_stuck_on_is_identified_and_its_canceller_never_declared_failed(model, j):
    M = np.asarray(model.allocation)
    c = _canceller(M, j)
    assert np.allclose(M[:, c], -M[:, j])  # the reference layout: opposite pairs
    rng = np.random.default_rng(100 + j)
    U = _commands(rng, 12, 0.5, 60)

    def stuck(u):
        v = u.copy()
        v[j] = 0.5
        return v

    # after the onset the "controller" leans on the canceller: from step 25 it commands it to
    # exactly f_max - u_j, the one command under which "canceller off" fits as well as "j on"
    def adapt(k, u):
        v = u.copy()
        if k >= 25:
            v[j] = 0.0
            v[c] = 0.5
        return v

    est, hist = _fly(model, U[:24], stuck, onset=20, adapt=adapt)
    assert est.fault_estimate() == {str(j): "on"} and est.estimate()[j].confidence > 0.99
    est, more = _fly(model, U[24:], stuck, onset=0, adapt=lambda k, u: adapt(k + 24, u), est=est,
                     x0=_fly.last_x)
    hist += more
    first = next(k for k, (fe, _) in enumerate(hist) if fe.get(str(j)) == "on")
    assert 20 <= first <= 23, first  # within 4 steps of the onset (confirm = 3)
    assert all(fe == {} for fe, _ in hist[:20])
    assert all(fe == {str(j): "on"} for fe, _ in hist[first:]), hist[first:]
    assert not any(f.any() for _, f in hist)  # nothing in the failed mask, ever
    e = est.estimate()[j]
    assert e.kind == "on" and abs(e.value - 0.5) < 1e-3
    # the last window (all after step 25) cannot tell "j on" from "c off": the confidence says so,
    # and the estimate the onset settled is held
    assert 0.3 < e.confidence < 0.7
    assert est.stuck_on[j] and est.stuck_on.sum() == 1
    assert np.isnan(est.eta[j]) and np.all(np.delete(est.eta, j) == 1.0)


def test_the_old_bug_case_stuck_on_with_the_canceller_never_commanded(model):
    """T7 on while the canceller T5 sits idle: the old estimate turned the residual into a negative
    effectiveness of T5 and declared it failed. Held commands, coasting, then a burn."""
    U = np.zeros((50, 12))
    U[30:, 0] = 0.2
    U[30:, 8] = 0.1

    def stuck(u):
        v = u.copy()
        v[7] = 0.5
        return v

    _, hist = _fly(model, U, stuck, onset=10)
    assert hist[-1][0] == {"7": "on"}
    assert not any(f.any() for _, f in hist)


def test_stuck_off_from_the_start_is_identified_off_and_masked(model):
    rng = np.random.default_rng(7)
    U = _commands(rng, 12, 0.5, 40)
    U[:, 3] = rng.uniform(0.1, 0.5, 40)  # thruster 3 is commanded: its absence shows

    def off(u):
        v = u.copy()
        v[3] = 0.0
        return v

    est, hist = _fly(model, U, off)
    first = next(k for k, (fe, _) in enumerate(hist) if fe.get("3") == "off")
    assert first <= 3
    assert hist[-1][0] == {"3": "off"}
    assert np.flatnonzero(hist[-1][1]).tolist() == [3]
    assert all(set(np.flatnonzero(f)) <= {3} for _, f in hist)
    assert est.eta[3] == 0.0 and est.estimate()[3].confidence > 0.99


def test_a_thrust_scale_is_identified_with_its_value(model):
    rng = np.random.default_rng(11)
    U = _commands(rng, 12, 0.5, 50)
    U[:, 0] = rng.uniform(0.05, 0.5, 50)

    def half(u):
        v = u.copy()
        v[0] *= 0.5
        return v

    est, hist = _fly(model, U, half, onset=10)
    e = est.estimate()
    assert set(e) == {0} and e[0].kind == "scale"
    assert abs(e[0].value - 0.5) < 0.02
    assert est.fault_estimate()["0"].startswith("scale:0.5")
    assert not any(f.any() for _, f in hist)  # scaled, not failed
    assert abs(est.eta[0] - 0.5) < 0.02


def test_nominal_commands_identify_nothing(model):
    rng = np.random.default_rng(3)
    U = _commands(rng, 12, 0.5, 80, density=0.5)
    est, hist = _fly(model, U, lambda u: u)
    assert all(fe == {} for fe, _ in hist)
    assert not any(f.any() for _, f in hist)
    assert est.vehicle_estimate() == {}
    np.testing.assert_allclose(est.eta, 1.0)


@pytest.mark.parametrize("mass_scale", [0.9, 1.1])
def test_a_mass_mismatch_is_a_mass_factor_not_thruster_faults(model, mass_scale):
    rng = np.random.default_rng(5)
    U = _commands(rng, 12, 0.5, 60, density=0.5)
    heavy = RigidBodyModel(model.mass * mass_scale, model.inertia, model.allocation)
    est, hist = _fly(model, U, lambda u: u, plant_model=heavy)
    assert est.estimate() == {}
    assert not any(f.any() for _, f in hist)
    v = est.vehicle_estimate()
    assert "mass_scale" in v and abs(v["mass_scale"].value - mass_scale) < 0.01


def test_an_idle_thruster_needs_excitation_and_its_failure_shows_once_commanded(model):
    rng = np.random.default_rng(9)
    U = _commands(rng, 12, 0.5, 60)
    U[:, 4] = 0.0
    U[40:, 4] = 0.3  # excited from step 40

    def off(u):
        v = u.copy()
        v[4] = 0.0
        return v

    dyn = Dynamics(model, DT)
    est = ThrusterHealthEstimator(dyn, DT)
    est, hist = _fly(model, U[:40], off, est=est)
    assert est.needs_excitation()[4]  # never commanded: cannot be judged
    assert hist[-1][0] == {} and not hist[-1][1].any()
    x = make_state([0, 0, 0], [0, 0, 0, 1])
    plant = Dynamics(model, DT)
    for u in U[40:]:
        x1 = plant.step(x, off(u))
        failed = est.update(x, u, x1)
        x = x1
    assert np.flatnonzero(failed).tolist() == [4]
    assert not est.needs_excitation()[4]


def test_a_failed_thruster_stays_identified_when_no_longer_commanded(model):
    """The controller stops commanding a thruster it plans without; the estimate carries it."""
    rng = np.random.default_rng(13)
    U = _commands(rng, 12, 0.5, 70)
    U[:20, 2] = 0.4
    U[20:, 2] = 0.0

    def off(u):
        v = u.copy()
        v[2] = 0.0
        return v

    est, hist = _fly(model, U, off)
    assert hist[-1][0] == {"2": "off"} and np.flatnonzero(hist[-1][1]).tolist() == [2]
    assert np.isnan(est.estimate()[2].confidence)  # carried: no evidence in the window


def test_a_thruster_that_works_again_is_given_back(model):
    """Off for 20 steps (a valve stuck, then freed), then commanded and delivering: the estimate
    returns it; the mask is the current judgement, not a latch."""
    rng = np.random.default_rng(17)
    U = _commands(rng, 12, 0.5, 80)
    U[:, 3] = rng.uniform(0.1, 0.5, 80)

    def off(u):
        v = u.copy()
        v[3] = 0.0
        return v

    est, hist = _fly(model, U[:20], off)
    assert hist[-1][0] == {"3": "off"} and np.flatnonzero(hist[-1][1]).tolist() == [3]
    est, hist = _fly(model, U[20:], lambda u: u, est=est, x0=_fly.last_x)
    assert hist[-1][0] == {} and not hist[-1][1].any()
    back = next(k for k, (_, f) in enumerate(hist) if not f.any())
    assert all(not f.any() for _, f in hist[back:])  # and it stays given back


def test_four_stuck_off(model):
    rng = np.random.default_rng(17)
    dead = [0, 2, 7, 9]
    U = _commands(rng, 12, 0.5, 40, density=0.6)
    U[:, dead] = rng.uniform(0.1, 0.5, (40, 4))

    def off(u):
        v = u.copy()
        v[dead] = 0.0
        return v

    _, hist = _fly(model, U, off)
    assert hist[-1][0] == {str(i): "off" for i in dead}
    assert np.flatnonzero(hist[-1][1]).tolist() == dead


def test_a_thruster_held_off_is_not_renamed_on_when_another_one_is_found_dead(model):
    """The table's four-failure flight with recovery (0, 2, 7, 9 off from the start): the
    controller had named 0 off and stopped commanding it; the fallback's first burn fired dead
    thruster 2 (opposite to 0), and that lone onset step named "0 on", displacing "0 off"; the
    next step kept "2 off" and the recovery certified a vehicle with dead thruster 0 healthy.
    Every step must keep 0 off, and 2 must be found too."""
    rng = np.random.default_rng(5)
    dead = [0, 2]
    A = _commands(rng, 12, 0.5, 20)
    A[:, 0] = rng.uniform(0.1, 0.5, 20)
    A[:, 2] = 0.0
    B = _commands(rng, 12, 0.5, 12)  # the plan without 0; 2 not commanded yet
    B[:, dead] = 0.0
    burn = np.zeros((1, 12))
    burn[0, [1, 2, 5, 6, 8, 11]] = 0.5  # the fallback's first braking command in that flight
    C = _commands(rng, 12, 0.5, 12)
    C[:, 0] = 0.0
    C[:, 2] = rng.uniform(0.1, 0.5, 12)
    U = np.vstack([A, B, burn, C])

    def off(u):
        v = u.copy()
        v[dead] = 0.0
        return v

    _, hist = _fly(model, U, off)
    assert hist[19][0] == {"0": "off"}
    for k in range(19, len(U)):
        assert hist[k][0].get("0") == "off", (k, hist[k][0])
    assert hist[-1][0] == {"0": "off", "2": "off"}


@pytest.mark.parametrize("dead", [0, 5, 9])
def test_a_dead_thruster_first_commanded_does_not_name_its_opposite_stuck_on(model, dead):
    """Recovery campaign row 62 (0 and 9 off, the controller not told): the first step that
    commanded dead thruster 0 in earnest was an onset, and that lone step, where only stuck-on
    hypotheses are open, named its opposite "2 on" (the same residual). Thruster 2 was then
    doubted, no pulse could be cancelled with 0 dead, and it was certified off with the vehicle.
    The dead one must be named within two steps, its opposite never (the opposite idle
    throughout, as in that flight)."""
    M = np.asarray(model.allocation)
    opp = _canceller(M, dead)
    rng = np.random.default_rng(40 + dead)
    U = _commands(rng, 12, 0.5, 40)
    U[:, opp] = 0.0
    U[:20, dead] = 0.0
    U[20:, dead] = rng.uniform(0.2, 0.5, 20)

    def off(u):
        v = u.copy()
        v[dead] = 0.0
        return v

    _, hist = _fly(model, U, off)
    assert all(fe == {} for fe, _ in hist[:20])
    assert all(str(opp) not in fe for fe, _ in hist), [fe for fe, _ in hist if str(opp) in fe]
    first = next(k for k, (fe, _) in enumerate(hist) if fe.get(str(dead)) == "off")
    assert first <= 21, first
    assert all(fe == {str(dead): "off"} for fe, _ in hist[first:]), hist[first:]


def test_a_stuck_on_onset_while_its_opposite_works_is_still_named_on(model):
    """The other side of the rule above: 3 stuck on from step 20 while its opposite (1) has been
    commanded all along and kept working. Nothing about 1 is new at the onset, so the lone step
    names "3 on" at once."""
    rng = np.random.default_rng(8)
    U = _commands(rng, 12, 0.5, 30)
    U[:, 1] = rng.uniform(0.1, 0.3, 30)
    U[:, 3] = 0.0

    def stuck(u):
        v = u.copy()
        v[3] = 0.5
        return v

    _, hist = _fly(model, U, stuck, onset=20)
    assert all(fe == {} for fe, _ in hist[:20])
    assert hist[20][0] == {"3": "on"}, hist[20][0]
    assert all(fe == {"3": "on"} for fe, _ in hist[20:]), hist[20:]


def test_reset_forgets(model):
    U = np.full((10, 12), 0.0)
    est, _ = _fly(model, U, lambda u: np.where(np.arange(12) == 1, 0.5, u))
    assert est.fault_estimate() == {"1": "on"}
    est.reset()
    assert est.fault_estimate() == {} and not est.failed.any()


def test_bad_arguments_name_the_argument(model):
    with pytest.raises(IdentificationError, match="allocation"):
        FaultIdentifier(np.zeros((5, 3)), 1.0, np.eye(3), DT)
    with pytest.raises(IdentificationError, match="mass"):
        FaultIdentifier(model.allocation, -1.0, model.inertia, DT)
    with pytest.raises(IdentificationError, match="window"):
        FaultIdentifier(model.allocation, model.mass, model.inertia, DT, window=0)
    fi = FaultIdentifier(model.allocation, model.mass, model.inertia, DT)
    x = make_state([0, 0, 0], [0, 0, 0, 1])
    with pytest.raises(IdentificationError, match="u_prev"):
        fi.update(x, np.zeros(3), x, x)
    # a non-finite step is skipped, not folded in
    bad = x.copy()
    bad[0] = np.nan
    assert fi.update(x, np.zeros(12), bad, x) == () and fi.rows == 0


def _agree(vehicle, model, U, fault, onset, steps_after=8):
    """Feed the same residual steps to the monitor's isolator and to the controller's estimate;
    return both explanations ``{thruster: kind}`` at the end."""
    from safety.monitor import FaultIsolator

    iso = FaultIsolator(vehicle, DT)
    dyn = Dynamics(model, DT)
    est = ThrusterHealthEstimator(dyn, DT)
    x = make_state([0, 0, 0], [0, 0, 0, 1])
    suspected: dict = {}
    for k, u in enumerate(U[:onset + steps_after]):
        x1 = dyn.step(x, fault(u) if k >= onset else u)
        res = iso.update(x, u, x1, DT, prior=suspected)
        if res.suspects:
            suspected = dict(res.suspects)
        est.update(x, u, x1)
        x = x1
    mine = {j: e.kind for j, e in est.estimate().items()}
    return suspected, mine


@pytest.mark.parametrize("j", range(12))
def test_the_monitor_isolator_and_the_controller_estimate_agree_on_stuck_on(ref_vehicle, model, j):
    rng = np.random.default_rng(200 + j)
    U = _commands(rng, 12, 0.5, 30)

    def stuck(u):
        v = u.copy()
        v[j] = 0.5
        return v

    monitor, controller = _agree(ref_vehicle, model, U, stuck, onset=10)
    assert monitor == controller == {j: "on"}


@pytest.mark.parametrize("frac", [0.15, 0.3, 0.5, 0.85])
@pytest.mark.parametrize("j", range(12))
def test_a_stuck_on_fault_that_begins_inside_a_step_never_names_its_canceller(ref_vehicle, model, j, frac):
    """Faults begin inside a control step: over the onset step the stuck-on thruster pushed for
    only ``frac`` of the period, which no constant-force hypothesis explains. Census flights
    (stuck on at a random time, the controller answering with the canceller from the next step)
    had the controller plan without the canceller, and the monitor's isolator hand it to the
    fallback as off: "canceller off" fitted the partial step plus the full ones better than
    "j on". Neither may name any healthy thruster off at any step, and both end at "j on"."""
    from safety import margins as mg
    from safety.monitor import FaultIsolator

    M = np.asarray(model.allocation)
    c = _canceller(M, j)
    rng = np.random.default_rng(400 + j)
    U = _commands(rng, 12, 0.5, 24, density=0.4)
    onset = 14
    # from the step after the onset the "controller" answers the new residual with the canceller
    # (what the MPC did in the census flights: its command to the canceller doubled)
    U[onset + 1:, c] = np.minimum(0.5, U[onset + 1:, c] + 0.25)
    iso = FaultIsolator(ref_vehicle, DT)
    dyn = Dynamics(model, DT)
    est = ThrusterHealthEstimator(dyn, DT)
    x = make_state([0, 0, 0], [0, 0, 0, 1])
    suspected: dict = {}
    for k, u in enumerate(U):
        v = u.copy()
        v[j] = 0.5
        if k < onset:
            x1 = dyn.step(x, u)
        elif k == onset:
            x1 = dyn.step(dyn.step(x, u, (1 - frac) * DT), v, frac * DT)
        else:
            x1 = dyn.step(x, v)
        res = iso.update(x, u, x1, DT, prior=suspected)
        if res.run >= mg.RESIDUAL_CONSECUTIVE:  # what the monitor adopts (safety/monitor.py)
            suspected = dict(res.suspects)
        failed = est.update(x, u, x1)
        assert not failed.any(), (k, np.flatnonzero(failed))
        assert not any(kind == "off" for kind in suspected.values()), (k, suspected)
        x = x1
    assert suspected == {j: "on"}
    assert {i: e.kind for i, e in est.estimate().items()} == {j: "on"}


@pytest.mark.parametrize("dead", [(3,), (0, 2, 7, 9)])
def test_the_monitor_isolator_and_the_controller_estimate_agree_on_stuck_off(ref_vehicle, model, dead):
    rng = np.random.default_rng(300 + len(dead))
    U = _commands(rng, 12, 0.5, 30, density=0.6)
    U[:, list(dead)] = rng.uniform(0.1, 0.5, (30, len(dead)))

    def off(u):
        v = u.copy()
        v[list(dead)] = 0.0
        return v

    monitor, controller = _agree(ref_vehicle, model, U, off, onset=10)
    assert monitor == controller == {i: "off" for i in dead}


@pytest.mark.parametrize("j, canceller", [(7, 5), (0, 2), (3, 1)])
def test_mujoco_stuck_on_the_issue_12_cases(reference_mission, j, canceller):
    """Issue 12's measured cases (T7 on -> T5 declared off; T0 -> T2; T3 -> T1), on the MuJoCo
    plant: the stuck-on thruster is identified "on" within 1 s and nothing is declared failed.
    Through benchmarks/identify_sweep.py, so CI also keeps that script working (2 s a flight; it
    was marked slow, deselected by default, and the script raised unnoticed once the estimator
    took a ``dt``)."""
    import importlib.util
    from pathlib import Path

    path = Path(__file__).resolve().parents[1] / "benchmarks" / "identify_sweep.py"
    spec = importlib.util.spec_from_file_location("identify_sweep", path)
    sweep = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(sweep)

    r = sweep.run(reference_mission, "on", j, 20.0, 35.0, monitor=False)
    assert r["canceller"] == canceller
    assert r["t_identified_s"] is not None and r["t_identified_s"] <= 1.0, r
    assert r["declared_failed"] == [] and not r["canceller_declared_failed"], r
    assert r["final_estimate"] == {str(j): "on"}, r


@pytest.mark.parametrize("mass_scale, inertia_scale", [(2.0, 0.5), (0.5, 2.0), (1.9, 0.55)])
def test_campaign_corner_mass_and_inertia_are_factors_not_faults(model, mass_scale, inertia_scale):
    """The campaign disperses plant mass and inertia over 0.5..2 of the model's."""
    for seed in range(3):
        rng = np.random.default_rng(seed)
        U = _commands(rng, 12, 0.5, 80, density=0.5)
        plant = RigidBodyModel(model.mass * mass_scale, model.inertia * inertia_scale, model.allocation)
        est, hist = _fly(model, U, lambda u: u, plant_model=plant)
        assert not any(f.any() for _, f in hist), seed
        assert est.estimate() == {}, seed
        v = est.vehicle_estimate()
        assert abs(v["mass_scale"].value - mass_scale) < 0.02 * mass_scale
        assert abs(v["inertia_scale"].value - inertia_scale) < 0.02 * inertia_scale


def test_a_same_direction_pair_off_is_not_an_infinite_mass(model):
    """Only T4 and T5 (both +y) commanded and both dead: an unbounded mass factor would explain
    it with one parameter; factors stay within mass_range, so the pair is identified off."""
    U = np.zeros((30, 12))
    U[:, 4] = U[:, 5] = np.linspace(0.1, 0.4, 30)

    def off(u):
        v = u.copy()
        v[[4, 5]] = 0.0
        return v

    est, hist = _fly(model, U, off, onset=5)
    assert est.fault_estimate() == {"4": "off", "5": "off"}
    assert np.flatnonzero(hist[-1][1]).tolist() == [4, 5]


@pytest.mark.parametrize("j", [7, 0, 3])
def test_closed_loop_mpc_on_the_model_plant_keeps_the_canceller(ref_vehicle, j):
    """The MPC flying the RK4 model with thruster j stuck on from 1 s (it fights the wrench with
    the canceller): its estimate says "j on", and it never plans without a thruster."""
    from qpmpc import (
        Body,
        Ellipsoid,
        InspectionPoint,
        Limits,
        Mission,
        Mode,
        Sphere,
        Station,
    )
    from qpmpc.mpc import LingerMPC, MPCSettings
    from sim.bench import start_state

    ident = np.array([0.0, 0.0, 0.0, 1.0])
    ball = Body("ball", Sphere(1.0), np.zeros(3), ident, Ellipsoid(np.zeros(3), [1.4, 1.4, 1.4], ident))
    pts = (InspectionPoint(0.0, 0.0, [3.0, 0.0, 0.0], ident, 0.5), InspectionPoint(8.0, 0.0, [3.0, 0.6, 0.0], ident, 0.5))
    mission = Mission("short", Mode.LINGER, pts, Station("ball", (ball,)), ref_vehicle, Limits(0.2, 0.1))
    ctrl = LingerMPC(mission, 10.0, MPCSettings(horizon=10))
    plant = Dynamics(RigidBodyModel.from_vehicle(ref_vehicle), DT)
    x = start_state(mission)
    first = None
    for k in range(40):
        out = ctrl.step(x, DT * k)
        assert out.info.believed_failed == (), (k, out.info.believed_failed)
        u = np.array(out.u, dtype=float)
        if k >= 10:
            u[j] = ref_vehicle.f_max[j]
        x = plant.step(x, u)
        if first is None and ctrl.estimator.fault_estimate() == {str(j): "on"}:
            first = k
    assert first is not None and first <= 13, first
    assert ctrl.estimator.fault_estimate() == {str(j): "on"}
    assert not ctrl.inferred_failed.any()
