"""qpmpc/layout.py: rows laid out by kind whatever the registration order, the column offsets,
and the dual warm start's shift; and every part of the controller behind its own object."""

from __future__ import annotations

import numpy as np
import pytest

from qpmpc.layout import Layout, RowGroup


def test_rows_are_laid_out_by_kind_in_registration_order():
    groups = [RowGroup("soft_a", 6, 2, "soft"), RowGroup("init", 4, 0, "hard"), RowGroup("prog", 3, 1, "bound"),
              RowGroup("dyn", 12, 4, "hard"), RowGroup("soft_b", 3, 1, "soft")]
    lay = Layout.build(3, 4, 2, 3, 0, ("box", "extra"), groups)
    assert list(lay.rows) == ["init", "dyn", "soft_a", "soft_b", "slack", "prog"]
    assert lay.rows["init"] == (0, 4) and lay.rows["dyn"] == (4, 16)
    assert lay.hard_end == 16 and lay.soft_end == 25 and lay.rows["slack"] == (25, 31) and lay.slack_end == 31
    assert lay.n_con == 34 and lay.n_var == 4 * 4 + 3 * 3 + 2 * 3
    assert lay.ix(2) == 8 and lay.iu(1) == 16 + 3 and lay.isl(2, 1) == 16 + 9 + 2 + 1
    np.testing.assert_array_equal(lay.stage_rows("soft_a"), [[16, 17], [18, 19], [20, 21]])
    assert lay.slack_slice == slice(25, 31)


def test_dual_shift_moves_each_staged_group_one_stage():
    lay = Layout.build(3, 4, 2, 2, 0, ("box",), [RowGroup("init", 4, 0, "hard"), RowGroup("dyn", 12, 4, "hard"),
                                                 RowGroup("s", 6, 2, "soft")])
    src = lay.dual_shift_source()
    assert np.all(src[0:4] == -1)                        # the initial state is not staged
    np.testing.assert_array_equal(src[4:12], np.arange(8, 16))
    assert np.all(src[12:16] == -1)                      # the last stage has nothing to inherit
    np.testing.assert_array_equal(src[16:20], np.arange(18, 22))
    np.testing.assert_array_equal(src[22:24], [23, 24])  # slack signs: one per stage (G = 1)
    assert src[24] == -1


@pytest.mark.parametrize("groups, slack, msg", [
    ([RowGroup("a", 1, 0, "hard"), RowGroup("a", 1, 0, "soft")], ("box",), "two row groups"),
    ([RowGroup("a", 1, 0, "firm")], ("box",), "kind"),
    ([], ("box", "box"), "distinct"),
])
def test_bad_layouts_are_refused(groups, slack, msg):
    with pytest.raises(ValueError, match=msg):
        Layout.build(2, 4, 2, 2, 0, slack, groups)


def test_layout_is_frozen():
    lay = Layout.build(2, 4, 2, 2, 0, ("box",), [RowGroup("init", 4, 0, "hard")])
    with pytest.raises(AttributeError):
        lay.N = 5
    with pytest.raises(TypeError):
        lay.rows["x"] = (0, 1)


def test_controller_parts_are_the_objects(small_mission):
    from qpmpc.check import SolutionCheck
    from qpmpc.constraints import (DynamicsRows, InputBounds, KeepInTube, KeepOutRows, SlackSigns,
                                   VelocityRateBoxes)
    from qpmpc.costs import LingerTracking
    from qpmpc.mpc import LingerMPC, MPCSettings
    from qpmpc.trajectory import Trajectory

    ctrl = LingerMPC(small_mission, 10.0, MPCSettings(horizon=6))
    assert [type(c) for c in ctrl.constraints] == [DynamicsRows, InputBounds, VelocityRateBoxes, KeepOutRows,
                                                   KeepInTube, SlackSigns]
    assert isinstance(ctrl.cost, LingerTracking) and isinstance(ctrl.traj, Trajectory)
    assert isinstance(ctrl.check, SolutionCheck)
    assert list(ctrl.rows) == ["init", "dyn", "thrust", "box", "ko", "tube", "slack"]
