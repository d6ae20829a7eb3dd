"""Between inspection points the attitude is a preference when thrusters have failed (issue 12):
the flyby turns its reference there so the remaining thrusters can push along the leg, both
modes lower the attitude weight between points, and the points keep their attitude."""

from __future__ import annotations

import numpy as np
import pytest
from _helpers import IDENT, ball_mission

from qpmpc.costs import ATT_BETWEEN
from qpmpc.dynamics import Dynamics, RigidBodyModel
from qpmpc.flyby import CAPABILITY_CONE, FlybyMPC, FlybySettings
from qpmpc.mission import Mode
from qpmpc.mpc import LingerMPC, MPCSettings
from qpmpc.rotation import quat_error, quat_to_rot
from qpmpc.turning import TurnedPath, force_capability
from sim.bench import start_state

DT = 0.1


@pytest.fixture(scope="module")
def mission(ref_vehicle):
    """Three points; the first leg has a body +x component (thruster 0's push, with 0 failed no
    zero-torque push remains along it at the points' attitude)."""
    return ball_mission(ref_vehicle, [(0.0, 0.0, [3.0, 0.0, 0.0]), (20.0, 2.0, [3.8, 1.2, 0.0]), (40.0, 2.0, [3.8, 1.2, 1.2])],
                        name="turn", mode=Mode.FLYBY, r_in=0.6, limits=(0.2, 0.12))


def _failed0(n):
    h = np.ones(n, dtype=bool)
    h[0] = False
    return h


def test_with_thruster_0_failed_the_first_leg_is_pushable_only_turned(mission):
    """The turned references (``FlybySettings.turned_references``, off by default)."""
    ctrl = FlybyMPC(mission, 10.0, FlybySettings(horizon=12, turned_references=True))
    M = np.asarray(ctrl.dyn.model.allocation)
    lo, hi = np.zeros(ctrl.nu), ctrl.f_max * _failed0(ctrl.nu)
    d = mission.positions[1] - mission.positions[0]
    d /= np.linalg.norm(d)
    assert force_capability(M, lo, hi, d[None])[0] < 1e-9          # at the point attitude: no push along it
    assert type(ctrl.bpath) is not TurnedPath and ctrl.cost.att_between == 1.0
    ctrl.set_health(_failed0(ctrl.nu))
    p = ctrl.bpath
    assert isinstance(p, TurnedPath) and ctrl.cost.att_between == ctrl.settings.att_between
    assert np.linalg.norm(p.turns[0], axis=1).max() > 0.05  # the first leg is turned
    # on the leg's first half the turned reference lets the remaining thrusters push along it
    # (speeding up), on its second half along the next corner's change of direction
    s_a = p.s_points[0] + 0.3 * (p.s_points[1] - p.s_points[0])
    s_b = p.s_points[0] + 0.7 * (p.s_points[1] - p.s_points[0])
    corner = (mission.positions[2] - mission.positions[1]) / np.linalg.norm(mission.positions[2] - mission.positions[1]) - d
    for s, want in ((s_a, d), (s_b, corner)):
        b = quat_to_rot(p.attitude(np.array([s]))[0]).T @ want
        b0 = quat_to_rot(p.quats[0]).T @ want
        # (within the cone the planner's tracking absorbs: no direction with a body x part is
        # exactly pushable without thruster 0)
        assert force_capability(M, lo, hi, b[None], CAPABILITY_CONE)[0] > 0.2 * force_capability(M, np.zeros(ctrl.nu), ctrl.f_max, b0[None])[0]
        if want is d:   # unturned, speeding up along the leg is not pushable even within the cone
            assert force_capability(M, lo, hi, b0[None], CAPABILITY_CONE)[0] < 1e-9
    s_mid = 0.5 * (p.s_points[0] + p.s_points[1])
    # at the points the reference is the point's attitude
    for i, q in enumerate(p.quats):
        assert np.linalg.norm(quat_error(p.attitude(np.array([p.s_points[i]]))[0], q)) < 1e-9
    # the attitude weight is full at the points and lowered mid-leg
    w = p.between_weight(np.array([p.s_points[1] - 0.01, s_mid]))
    assert w[0] == 0.0 and w[1] == 1.0
    # restoring the thruster restores the plain path and weight
    ctrl.set_health(np.ones(ctrl.nu, dtype=bool))
    assert type(ctrl.bpath) is not TurnedPath and ctrl.cost.att_between == 1.0


def test_by_default_the_flyby_lowers_the_attitude_weight_between_points_and_turns_no_reference(mission):
    ctrl = FlybyMPC(mission, 10.0, FlybySettings(horizon=12))
    assert ctrl.settings.att_between == 0.1 and not ctrl.settings.turned_references
    ctrl.set_health(_failed0(ctrl.nu))
    p = ctrl.bpath
    assert isinstance(p, TurnedPath) and ctrl.cost.att_between == 0.1
    assert not np.any(p.turns) and not np.any(p.slow)
    s = np.linspace(0.0, p.length, 400)
    base = FlybyMPC(mission, 10.0, FlybySettings(horizon=12)).bpath
    np.testing.assert_allclose(p.attitude(s), base.attitude(s), atol=1e-12)  # the reference is the plain one
    np.testing.assert_allclose(p.position(s), base.position(s))
    s_mid = 0.5 * (p.s_points[0] + p.s_points[1])
    w = p.between_weight(np.array([p.s_points[1] - 0.01, s_mid]))
    assert w[0] == 0.0 and w[1] == 1.0  # full weight at the point, lowered mid-leg
    ctrl.set_health(np.ones(ctrl.nu, dtype=bool))
    assert type(ctrl.bpath) is not TurnedPath and ctrl.cost.att_between == 1.0


@pytest.mark.parametrize("field, value", [("att_between", 0.0), ("att_between", 1.5), ("att_between", float("nan")),
                                          ("turned_references", "yes")])
def test_flyby_attitude_settings_are_checked(field, value):
    from qpmpc.errors import InvalidArgumentError

    with pytest.raises(InvalidArgumentError, match=field):
        FlybySettings(**{field: value})


def test_flyby_with_a_failed_thruster_keeps_the_points_attitude(mission):
    """Default settings: at rest at the first point no zero-torque push along the leg remains,
    and the planner turns the vehicle by itself at the lowered weight."""
    ctrl = FlybyMPC(mission, 10.0, FlybySettings(horizon=12))
    ctrl.set_health(_failed0(ctrl.nu))
    m = RigidBodyModel.from_vehicle(mission.vehicle)
    M = np.array(m.allocation)
    M[:, 0] = 0.0
    plant = Dynamics(RigidBodyModel(m.mass, m.inertia, M), DT)
    x = start_state(mission)
    P = mission.positions
    best = np.full(len(P), np.inf)
    att_at = np.zeros(len(P))
    turned = 0.0
    for k in range(900):
        out = ctrl.step(x, DT * k)
        x = plant.step(x, out.u)
        d = np.linalg.norm(P - x[0:3], axis=1)
        for i in np.flatnonzero(d < best):
            best[i] = d[i]
            att_at[i] = np.linalg.norm(quat_error(x[3:7], mission.points[i].q))
        turned = max(turned, float(np.linalg.norm(quat_error(x[3:7], IDENT))))
        if ctrl._s_anchor >= ctrl.path_length - 0.02 and np.linalg.norm(x[7:10]) < 0.01:
            break
    assert ctrl._s_anchor >= ctrl.path_length - 0.02, ("did not finish", k, ctrl._s_anchor)
    assert np.all(best[1:] < 0.15), best
    assert np.all(att_at[1:] < 0.1), att_at          # the points keep their attitude
    assert turned > 0.15                              # and it turned between them


def test_linger_lowers_the_attitude_weight_only_while_moving(ref_vehicle):
    mission = ball_mission(ref_vehicle, [(0.0, 1.0, [3.0, 0.0, 0.0]), (8.0, 1.0, [3.0, 0.6, 0.0])], name="short")
    ctrl = LingerMPC(mission, 10.0, MPCSettings(horizon=20))
    x = start_state(mission)
    ctrl.step(x, 0.0)
    blk = ctrl.qp.P.blocks["x_diag"]
    full = ctrl.qp.P.values[blk].reshape(ctrl.N, 12)[:, 3:6].copy()
    ctrl.set_health(_failed0(ctrl.nu))
    assert ctrl.cost.att_between == ATT_BETWEEN
    ctrl.step(x, 0.1)                                   # stages 0.2 .. 2.1 s: lingering until 1 s
    W = ctrl.qp.P.values[blk].reshape(ctrl.N, 12)[:, 3:6]
    tk = 0.1 + ctrl.knot_times[1:]
    hold = ctrl.schedule.holding(tk)
    assert hold.any() and (~hold).any()
    np.testing.assert_allclose(W[hold], full[hold])
    np.testing.assert_allclose(W[~hold], ATT_BETWEEN * full[~hold])
    ctrl.set_health(np.ones(ctrl.nu, dtype=bool))
    ctrl.step(x, 0.2)
    np.testing.assert_allclose(ctrl.qp.P.values[blk].reshape(ctrl.N, 12)[:, 3:6], full)


@pytest.mark.parametrize("case", ["healthy", "off0", "off0279", "on3", "on0_on1_rest_off"])
@pytest.mark.parametrize("cone", [0.0, 0.05])
def test_force_capability_in_one_lp_equals_one_lp_per_direction(ref_vehicle, case, cone):
    """The block-diagonal LP gives each direction its own optimum, and an infeasible direction
    (stuck-on thrust that cannot be cancelled) still gives 0 through the per-direction path."""
    from qpmpc.turning import _force_capability_each, sphere_directions

    M = np.asarray(ref_vehicle.allocation)
    n = M.shape[1]
    f = np.asarray(ref_vehicle.f_max, dtype=float)
    lo, hi = np.zeros(n), f.copy()
    if case == "off0":
        hi[0] = 0.0
    elif case == "off0279":
        hi[[0, 2, 7, 9]] = 0.0
    elif case == "on3":
        lo[3] = f[3]
    elif case == "on0_on1_rest_off":  # nothing can cancel: every direction infeasible
        hi[:] = 0.0
        lo[[0, 1]] = hi[[0, 1]] = f[[0, 1]]
    dirs = sphere_directions(60)
    one = force_capability(M, lo, hi, dirs, cone)
    each = _force_capability_each(M, lo, hi, dirs, cone)
    assert one.shape == (60,)
    np.testing.assert_allclose(one, each, rtol=1e-7, atol=1e-9)
    if case == "healthy":
        assert np.all(one > 0.1)
    if case == "on0_on1_rest_off":
        assert np.all(one == 0.0)
