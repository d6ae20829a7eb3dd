"""The camera pointing cone (qpmpc/constraints/pointing.py), the worked example of a new constraint:
its row against finite differences of the true boresight angle, the margin's bound on the
linearization error, and model flights that stay inside the cone (soft and hard)."""

from __future__ import annotations

import numpy as np
import pytest

from qpmpc.constraints import PointingCone
from qpmpc.dynamics import state_retract
from qpmpc.errors import InvalidArgumentError
from qpmpc.flyby import FlybyMPC, FlybySettings
from qpmpc.mpc import LingerMPC, MPCSettings
from qpmpc.rotation import quat_exp, quat_mul, quat_normalize, quat_to_rot
from sim.bench import fly_model

# the small mission starts at (2.6, 0, 0) looking along +x; a camera on the body's -x axis looks
# at the drum's centre there. The first leg's reference yaws 45 degrees, which would take the
# camera 45 degrees off the centre: the cone (15 degrees) has to turn the vehicle against it.
TARGET = np.zeros(3)
BORESIGHT = np.array([-1.0, 0.0, 0.0])
HALF_ANGLE = np.radians(15.0)


def true_angle(x: np.ndarray, target=TARGET, b=BORESIGHT) -> float:
    d = target - x[0:3]
    d = d / np.linalg.norm(d)
    return float(np.arccos(np.clip(d @ quat_to_rot(x[3:7]) @ (b / np.linalg.norm(b)), -1.0, 1.0)))


def test_angle_row_matches_finite_differences_and_the_margin_covers_the_linearization():
    rng = np.random.default_rng(3)
    cone = PointingCone(TARGET, HALF_ANGLE, BORESIGHT)
    q = quat_normalize(rng.normal(size=(6, 4)))
    p = rng.normal(scale=3.0, size=(6, 3))
    chat, theta, ok = cone.angle_rows(q, p)
    assert ok.all()
    eps = 1e-6
    for n in range(6):
        x = np.r_[p[n], q[n], np.zeros(6)]
        assert theta[n] == pytest.approx(true_angle(x), abs=1e-12)
        grad = np.zeros(3)
        for i in range(3):
            e = np.zeros(12)
            e[3 + i] = eps
            grad[i] = (true_angle(state_retract(x, e)) - true_angle(state_retract(x, -e))) / (2 * eps)
        # the row is chat^T dtheta >= theta - alpha: chat is minus the angle's gradient, a unit vector
        np.testing.assert_allclose(chat[n], -grad, rtol=0, atol=1e-7)
        assert np.linalg.norm(chat[n]) == pytest.approx(1.0, abs=1e-12)
    # near the cone's edge, a deviation within the margin's bound never leaves the true cone
    # when the row holds: theta(dth) <= thetabar - chat.dth + |dth|^2 cot(theta) / 2
    mu = cone.margin
    bound = np.sqrt(2 * mu * np.tan(HALF_ANGLE))
    worst = -np.inf
    for _ in range(400):
        qb = quat_normalize(rng.normal(size=4))
        # a position whose target direction is at the tightened edge, thetabar = alpha - mu + noise
        R = quat_to_rot(qb)
        axis = R @ BORESIGHT
        perp = np.cross(axis, rng.normal(size=3))
        perp /= np.linalg.norm(perp)
        tb = cone.alpha_eff + rng.uniform(-0.05, 0.0)
        d = np.cos(tb) * axis + np.sin(tb) * perp
        pb = TARGET - 2.0 * d
        ch, th, _ = cone.angle_rows(qb[None], pb[None])
        dth = rng.normal(size=3)
        dth *= rng.uniform(0.0, bound) / np.linalg.norm(dth)
        if ch[0] @ dth < th[0] - cone.alpha_eff:  # the row does not hold: not flown
            continue
        x = state_retract(np.r_[pb, qb, np.zeros(6)], np.r_[np.zeros(3), dth, np.zeros(6)])
        worst = max(worst, true_angle(x) - HALF_ANGLE)
    assert worst <= 0.0, worst


def test_off_by_default_and_one_registration_adds_its_rows_and_slack(small_mission):
    plain = LingerMPC(small_mission, 10.0, MPCSettings(horizon=8))
    assert "pointing" not in plain.rows and "pointing" not in plain.layout.slack_groups
    cone = PointingCone(TARGET, HALF_ANGLE, BORESIGHT)
    ctrl = LingerMPC(small_mission, 10.0, MPCSettings(horizon=8), constraints=[cone])
    r0, r1 = ctrl.rows["pointing"]
    assert r1 - r0 == ctrl.N
    assert ctrl.layout.hard_end <= r0 and r1 <= ctrl.layout.soft_end  # re-checked as a soft row
    assert ctrl.layout.slack_groups == ("box", "keep_out", "keep_in", "pointing")
    assert ctrl.n_var == plain.n_var + ctrl.N and ctrl.n_con == plain.n_con + 2 * ctrl.N
    # the default rows sit where they did (the layout appends the new group within its kind)
    for g in ("init", "dyn", "thrust", "box", "ko", "tube"):
        assert ctrl.rows[g] == plain.rows[g]
    hard = LingerMPC(small_mission, 10.0, MPCSettings(horizon=8),
                     constraints=[PointingCone(TARGET, HALF_ANGLE, BORESIGHT, soft=False)])
    _, h1 = hard.rows["pointing"]
    assert h1 <= hard.layout.hard_end and hard.n_var == plain.n_var
    assert hard.layout.slack_groups == plain.layout.slack_groups


@pytest.mark.parametrize("soft", [True, False])
def test_model_flight_keeps_the_boresight_inside_the_cone(small_mission, soft):
    """20 s of the first leg on the RK4 model: without the cone the camera swings 25+ degrees off
    the target; with it the true boresight angle never exceeds 15 degrees, every plan is used
    and the flight still follows the route."""
    steps = 200
    free = LingerMPC(small_mission, 10.0, MPCSettings(horizon=20))
    free_max = max(true_angle(x) for _, x, _, _ in fly_model(free, small_mission, steps))
    assert free_max > HALF_ANGLE + np.radians(10.0)
    cone = PointingCone(TARGET, HALF_ANGLE, BORESIGHT, soft=soft)
    ctrl = LingerMPC(small_mission, 10.0, MPCSettings(horizon=20), constraints=[cone])
    angles, lateral = [], []
    for t, x, out, _ in fly_model(ctrl, small_mission, steps):
        assert not out.info.used_previous_plan, (t, out.info.result)
        angles.append(true_angle(x))
        lateral.append(ctrl.path.distance(x[None, 0:3])[0][0])
        if soft:
            assert out.info.slack["pointing"] < 1e-4
    assert max(angles) <= HALF_ANGLE
    assert max(angles) > cone.alpha_eff - np.radians(0.5)  # the cone was reached (it did something)
    assert max(lateral) < 0.3


def test_flyby_takes_the_cone_too(reference_mission):
    from qpmpc import Mode

    m = reference_mission.with_mode(Mode.FLYBY)
    x0 = np.r_[m.points[0].r, m.points[0].q, np.zeros(6)]
    # look at a point 5 m ahead of the start along the body's +x axis, within a 20 degree cone
    target = m.points[0].r + 5.0 * quat_to_rot(m.points[0].q) @ np.array([1.0, 0.0, 0.0])
    cone = PointingCone(target, np.radians(20.0))
    ctrl = FlybyMPC(m, 10.0, FlybySettings(horizon=12), constraints=[cone])
    for _, x, out, _ in fly_model(ctrl, m, 30, x0=x0):
        assert not out.info.used_previous_plan
        assert true_angle(x, target, np.array([1.0, 0.0, 0.0])) <= np.radians(20.0)
    assert "pointing" in out.info.slack and np.isfinite(out.info.slack["pointing_angle_max"])


@pytest.mark.parametrize("kw, field", [
    ({"target": [0, 0]}, "target"), ({"target": [0, 0, np.nan]}, "target"),
    ({"half_angle": 0.0}, "half_angle"), ({"half_angle": 2.0}, "half_angle"),
    ({"boresight": [0, 0, 0]}, "boresight"), ({"margin": 0.5}, "margin"), ({"margin": -0.1}, "margin"),
    ({"soft": 1}, "soft"), ({"name": "two words"}, "name"),
])
def test_bad_arguments_are_refused_by_name(kw, field):
    args = {"target": TARGET, "half_angle": 0.3, **kw}
    with pytest.raises(InvalidArgumentError, match=field):
        PointingCone(args.pop("target"), args.pop("half_angle"), **args)


def test_controller_refuses_a_non_constraint(small_mission):
    with pytest.raises(InvalidArgumentError, match=r"constraints\[0\]"):
        LingerMPC(small_mission, 10.0, MPCSettings(horizon=5), constraints=["cone"])


def test_quaternion_helpers_used_here_agree():
    # state_retract's attitude is qbar * Exp(dtheta) (body frame), the convention the row assumes
    q = quat_normalize(np.array([0.1, -0.3, 0.2, 0.9]))
    dth = np.array([0.01, -0.02, 0.03])
    x = state_retract(np.r_[np.zeros(3), q, np.zeros(6)], np.r_[np.zeros(3), dth, np.zeros(6)])
    np.testing.assert_allclose(x[3:7], quat_mul(q, quat_exp(dth)), rtol=0, atol=1e-15)


def test_a_violated_one_sided_hard_row_is_caught_by_the_recheck(small_mission):
    """A hard row with an infinite side gets the relative tolerance of its finite side only (with
    the two-sided rule its tolerance would be infinite and nothing would ever be caught)."""
    from qpmpc.plan import SolveResult, SolveStatus

    cone = PointingCone(TARGET, HALF_ANGLE, BORESIGHT, soft=False)
    ctrl = LingerMPC(small_mission, 10.0, MPCSettings(horizon=10), constraints=[cone])
    for _, _, out, _ in fly_model(ctrl, small_mission, 60):
        pass
    assert not out.info.used_previous_plan
    z, Ax = ctrl.traj.z_prev, ctrl.qp.A.data()
    l, u = ctrl.qp.l.copy(), ctrl.qp.u.copy()
    r0, r1 = ctrl.rows["pointing"]
    a = ctrl.qp.A.matrix() @ z
    k = r0 + int(np.argmax(np.isfinite(l[r0:r1])))
    res = SolveResult(SolveStatus.SOLVED)
    assert ctrl.check(z, res, Ax, l, u)[1]
    l[k] = a[k] + 0.01  # the row now asks 10 mrad more than the solution gives
    got, usable = ctrl.check(z, res, Ax, l, u)
    assert not usable and got.status is SolveStatus.CONSTRAINT_VIOLATION and got.message.startswith("1 hard")
