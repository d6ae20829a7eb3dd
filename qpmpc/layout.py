"""Where everything sits in the controller's QP: one frozen object, built once per controller.

The decision vector is ``z = (dx_0 .. dx_N, du_0 .. du_{N-1}, slacks)``: ``nd`` numbers per
knot (the 12-number error state, plus the flyby progress), ``nuu`` per input stage (the thrusts,
plus the flyby progress speed) and ``G`` slacks per stage 1..N, one per *slack group*
(``box``, ``keep_out``, ``keep_in``, then those of any registered constraint that asks for one).

The rows are named groups, each owned by one constraint object (qpmpc/constraints/). Their
order is fixed by what they are, so the post-solve check (qpmpc/check.py) reads contiguous
slices:

1. **hard** rows (initial state, dynamics, thrust bounds, hard extras): ``[0, hard_end)``;
2. **soft** rows (velocity/rate boxes, keep-out, keep-in, soft extras): ``[hard_end, soft_end)``;
3. the **slack** sign rows ``0 <= s``: ``[soft_end, slack_end)``;
4. **bound** rows that are not re-checked (the flyby progress bound).

Within a kind, groups keep the order they were registered in. A group is ``per`` rows per
stage (0: not staged, like the initial state); the dual warm start shifts each staged group by
``per`` rows.
"""

from __future__ import annotations

from dataclasses import dataclass
from types import MappingProxyType

import numpy as np

#: the slack groups every controller has (one slack each per stage), in this order
BASE_SLACK_GROUPS = ("box", "keep_out", "keep_in")
#: row kinds in the order they are laid out
KINDS = ("hard", "soft", "slack", "bound")


@dataclass(frozen=True)
class RowGroup:
    """A named block of rows: ``count`` rows, ``per`` of them per stage (0: not staged)."""

    name: str
    count: int
    per: int
    kind: str


@dataclass(frozen=True)
class Layout:
    """Sizes and offsets of the QP (variables and rows). Build with :meth:`build`.

    Attributes:
        N: knots; nd: numbers per knot; nu: thrusters; nuu: numbers per input stage.
        n_s: extra state numbers per knot (flyby progress: 1).
        slack_groups: the slack group names, in column order within a stage.
        rows: group name -> ``(first row, end row)``.
        per_stage: group name -> rows per stage (0: not staged).
        n_var, n_con: number of variables and rows.
        hard_end, soft_end, slack_end: ends of the hard, soft and slack-sign rows.
    """

    N: int
    nd: int
    nu: int
    nuu: int
    n_s: int
    slack_groups: tuple
    rows: MappingProxyType
    per_stage: MappingProxyType
    n_var: int
    n_con: int
    hard_end: int
    soft_end: int
    slack_end: int

    @classmethod
    def build(cls, N: int, nd: int, nu: int, nuu: int, n_s: int, slack_groups, groups) -> Layout:
        """Lay out ``groups`` (:class:`RowGroup`, in registration order) by kind."""
        slack_groups = tuple(slack_groups)
        if len(set(slack_groups)) != len(slack_groups):
            raise ValueError(f"slack groups must be distinct, got {slack_groups}")
        groups = list(groups) + [RowGroup("slack", len(slack_groups) * N, len(slack_groups), "slack")]
        rows, per, ends = {}, {}, {}
        r = 0
        for kind in KINDS:
            for g in groups:
                if g.kind not in KINDS:
                    raise ValueError(f"row group {g.name}: kind {g.kind!r} is not one of {KINDS}")
                if g.kind != kind:
                    continue
                if g.name in rows:
                    raise ValueError(f"two row groups are named {g.name!r}")
                rows[g.name] = (r, r + g.count)
                per[g.name] = g.per
                r += g.count
            ends[kind] = r
        n_var = (N + 1) * nd + N * nuu + len(slack_groups) * N
        return cls(N, nd, nu, nuu, n_s, slack_groups, MappingProxyType(rows), MappingProxyType(per), n_var, r,
                   ends["hard"], ends["soft"], ends["slack"])

    # ---- variable offsets (k may be an integer array) -------------------------------------------
    @property
    def n_slack(self) -> int:
        """Slack variables per stage."""
        return len(self.slack_groups)

    @property
    def u_offset(self) -> int:
        return (self.N + 1) * self.nd

    @property
    def slack_offset(self) -> int:
        return self.u_offset + self.N * self.nuu

    def ix(self, k):
        """Column of the first number of knot ``k``'s state deviation."""
        return k * self.nd

    def iu(self, k):
        """Column of the first number of input stage ``k``'s deviation."""
        return self.u_offset + k * self.nuu

    def isl(self, k, g):
        """Column of stage ``k``'s (1..N) slack of group index ``g``."""
        return self.slack_offset + self.n_slack * (k - 1) + g

    def slack_index(self, group: str) -> int:
        """Index of a slack group within a stage."""
        return self.slack_groups.index(group)

    @property
    def slack_slice(self) -> slice:
        """All slack columns (stage-major)."""
        return slice(self.slack_offset, self.slack_offset + self.n_slack * self.N)

    def stage_rows(self, name: str) -> np.ndarray:
        """Rows of a staged group as an ``(N, per)`` array (stage 1..N along the first axis)."""
        r0, _ = self.rows[name]
        p = self.per_stage[name]
        return r0 + np.arange(self.N)[:, None] * p + np.arange(p)[None]

    def dual_shift_source(self) -> np.ndarray:
        """For each row, the row of the previous QP whose dual it inherits when the plan shifts
        one knot (-1: none): a staged group's rows move one stage (``per`` rows) earlier."""
        src = -np.ones(self.n_con, dtype=int)
        for name, (r0, r1) in self.rows.items():
            p = self.per_stage[name]
            if p == 0:
                continue
            idx = np.arange(r0, r1 - p)
            src[idx] = idx + p
        return src
