"""``qpmpc plan`` (sim.autonomy.plan): set cover, route order, and a planned mission that covers."""

import numpy as np
import pytest

from qpmpc.rotation import quat_to_rot
from qpmpc.station import Body, Cylinder, Sphere, Station, enclosing_ellipsoid
from sim.autonomy import plan as P
from sim.autonomy.coverage import DEFAULT_CAMERA, CoverageModel
from sim.cli import main as cli

I = np.array([0.0, 0.0, 0.0, 1.0])


def _body(name, shape, center):
    c = np.asarray(center, float)
    return Body(name, shape, c, I, enclosing_ellipsoid(shape, c, I, 0.3))


def test_greedy_cover_takes_the_largest_gain_first_and_stops_at_the_goal():
    sees = np.array([[1, 1, 1, 0, 0, 0],
                     [0, 0, 0, 1, 1, 0],
                     [1, 0, 0, 1, 0, 0],
                     [0, 0, 0, 0, 0, 1]], bool)
    assert P.greedy_cover(sees, 1.0, 0.0) == [0, 1, 3]
    assert P.greedy_cover(sees, 0.8, 0.0) == [0, 1]
    assert P.greedy_cover(np.zeros((2, 4), bool), 1.0, 0.0) == []


def test_order_route_finds_the_straight_line_through_shuffled_points():
    x = np.random.default_rng(0).permutation(10).astype(float)
    D = np.abs(x[:, None] - x[None, :])
    order = P.order_route(D)
    assert sorted(order) == list(range(10))
    assert P._open_path_length(order, D) == pytest.approx(9.0)


def test_look_quaternion_points_body_x_along_the_boresight_with_z_up():
    for b in ([0.0, 1.0, 0.0], [1.0, -1.0, 0.5], [0.0, 0.0, -1.0]):
        b = np.array(b) / np.linalg.norm(b)
        R = quat_to_rot(P.look_quaternion(b))
        np.testing.assert_allclose(R[:, 0], b, atol=1e-12)
        np.testing.assert_allclose(R.T @ R, np.eye(3), atol=1e-12)
        if abs(b[2]) < 0.9:
            assert R[2, 2] > 0  # body +z has a positive station-z component


@pytest.fixture(scope="module")
def planned():
    st = Station("test", (_body("MOD", Cylinder(1.0, 3.0), (0, 0, 0)), _body("BALL", Sphere(0.8), (0, 0, 3.2))))
    settings = P.PlanSettings(anchors=120, samples=1500, goal=0.95)
    return st, P.plan_inspection(st, "MOD", 0.3, DEFAULT_CAMERA, (0.3, 0.15), settings), settings


def test_the_planned_poses_cover_the_target_on_fresh_samples(planned):
    st, plan, _ = planned
    cov = CoverageModel(st, "MOD", DEFAULT_CAMERA, 3000, seed=11).measure(plan.positions, plan.quats)
    assert cov.fraction >= 0.9
    assert plan.planned_coverage >= 0.95
    # the ball is 0.9 m above the top cap, beyond the camera's 0.5 m near range: the whole
    # cylinder is inspectable
    assert cov.inspectable_area_m2 == pytest.approx(2 * np.pi * 1.0 * 3.0 + 2 * np.pi, rel=0.01)


def test_every_point_and_leg_is_free_and_the_tubes_fit(planned):
    st, plan, s = planned
    kos = P.all_keep_outs(st)
    assert P.free_mask(st, kos, plan.positions, 0.3 + s.margin, s.keepout_margin).all()
    A, B = plan.positions[:-1], plan.positions[1:]
    assert P.segments_free(st, kos, A, B, 0.3 + s.margin, s.keepout_margin, s.step).all()
    clear = P.segments_clearance(st, A, B, s.step / 2)
    r_leg = np.minimum(plan.r_in[:-1], plan.r_in[1:])
    # where a tube is wider than the minimum, it keeps the vehicle clear of the true geometry
    wide = r_leg > s.r_in_min + 1e-9
    assert np.all(clear[wide] - r_leg[wide] >= 0.3 + s.margin - 1e-6)
    assert np.all((plan.r_in >= s.r_in_min) & (plan.r_in <= s.r_in_max))
    assert np.all(np.diff(plan.t) > 0)
    assert plan.chosen.sum() >= 3


def test_qpmpc_plan_writes_a_mission_that_loads(tmp_path, capsys):
    from sim.files import load_mission

    out = tmp_path / "ppe.yaml"
    assert cli(["plan", "PPE", "--out", str(out), "--mode", "flyby"]) == 0
    m = load_mission(str(out))
    assert m.targets == ("PPE",)
    assert m.mode.value == "flyby"
    assert len(m.points) >= 4
    said = capsys.readouterr().out
    cov = float(said.split("planned coverage ")[1].split("%")[0])
    assert cov >= 90.0


def test_qpmpc_plan_refuses_bad_arguments(tmp_path, capsys):
    assert cli(["plan", "NOT_A_MODULE", "--out", str(tmp_path / "x.yaml")]) == 2
    err = capsys.readouterr().err
    assert err.startswith("error: (command line): BODY: no body named 'NOT_A_MODULE'")
    assert cli(["plan", "HALO", "--out", str(tmp_path / "x.yaml"), "--standoff", "9"]) == 2
    assert "--standoff" in capsys.readouterr().err
    assert cli(["plan", "HALO", "--out", str(tmp_path / "nodir" / "x.yaml")]) == 2
    assert "--out" in capsys.readouterr().err
    assert not (tmp_path / "x.yaml").exists()
