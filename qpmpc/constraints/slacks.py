"""The slack sign rows ``0 <= s`` (one per slack variable): laid out by qpmpc/layout.py, whose
entries and constant bound this writes. Nothing changes from step to step."""

from __future__ import annotations

import numpy as np

from ..layout import Layout
from ..qp import QPData, SparseBuilder
from .base import Constraint, StepContext


class SlackSigns(Constraint):
    """Owns the entries of the ``slack`` rows (the layout adds the group itself)."""

    def row_groups(self, N, nd, nuu):
        return []

    def declare(self, lay: Layout, A: SparseBuilder) -> None:
        s0, s1 = lay.rows["slack"]
        A.add("slack", s0 + np.arange(s1 - s0), lay.slack_offset + np.arange(s1 - s0))

    def bind(self, lay: Layout, qp: QPData) -> None:
        qp.A.values[qp.A.blocks["slack"]] = 1.0
        s0, s1 = lay.rows["slack"]
        qp.l[s0:s1] = 0.0

    def update(self, ctx: StepContext) -> None:
        return None
