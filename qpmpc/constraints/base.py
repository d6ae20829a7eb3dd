"""The one interface every constraint of the controller's QP implements.

In the manner of mink's ``Limit.compute_qp_inequalities`` (a limit turns the current
configuration into ``G dq <= h``), but for a fixed-pattern QP: a constraint owns named row groups
of ``l <= A z <= u`` and, in ``A``, named blocks of entries. It

1. **declares** them once, when the controller is built:

   * :meth:`Constraint.row_groups` -- its rows (:class:`~qpmpc.layout.RowGroup`: name, count,
     rows per stage, kind ``hard`` / ``soft`` / ``bound``); :attr:`Constraint.slack_group` -- the
     name of the slack it uses, if it is soft and wants its own (the base groups ``box``,
     ``keep_out`` and ``keep_in`` always exist);
   * :meth:`Constraint.declare` -- its entries of ``A`` (``SparseBuilder.add``);
   * :meth:`Constraint.bind` -- once the pattern is frozen: its constant values and the views
     into ``A.values``, ``l`` and ``u`` it will write;

2. **writes its values each step** through one method, :meth:`Constraint.update`, given the
   step's :class:`StepContext` (the linearization, the stage times, the predicted positions).
   A row it does not use this step gets bounds ``(-inf, +inf)``; its entries keep their place.

The controller never looks inside: it lays the groups out (qpmpc/layout.py), calls ``declare``
and ``bind`` once and ``update`` every step, in registration order, and the post-solve check
(qpmpc/check.py) re-checks the hard and soft rows by kind. docs/extending.md walks through adding
one (the camera pointing cone of qpmpc/constraints/pointing.py).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from ..layout import Layout, RowGroup
from ..qp import QPData, SparseBuilder

INF = np.inf


@dataclass
class StepContext:
    """What one step knows when the constraint values are written (arrays are not copies).

    Attributes:
        t: the step's time [s]; tk: the stage times ``t + knot offsets`` for k = 1..N.
        x: the measured 13-state.
        xb, ub: the linearization trajectory: states ``(N + 1, 13)`` (knot 0 .. N) and inputs
            ``(N, nuu)`` (thrusts, then the flyby progress speed).
        pbar: predicted positions of stages 1..N, ``xb[1:, 0:3]``.
        Ak, Bk: error-state Jacobians of the N stages (``(N, 12, 12)``, ``(N, 12, nu)``).
        E: error states of the step: row 0 ``x (-) xbar_0``, rows 1..N the dynamics defects
            ``f(xbar_k, ubar_k) (-) xbar_{k+1}``, then (linger) ``xbar_k (-) ref_k`` for k = 1..N.
        sbar: the plan's progress (flyby; None in linger mode); s0: the measured progress anchor.
        health: the thruster mask the QP plans with; u_prev: the last applied command.
        u_low, u_high: ``(nu,)`` bounds of the planned thrusts (None: ``0`` and ``f_max * health``);
            a thruster identified stuck on at ``F`` has both at ``F`` (a known, fixed input).
    """

    t: float
    tk: np.ndarray
    x: np.ndarray
    xb: np.ndarray
    ub: np.ndarray
    pbar: np.ndarray
    Ak: np.ndarray
    Bk: np.ndarray
    E: np.ndarray
    sbar: np.ndarray | None
    s0: float | None
    health: np.ndarray
    u_prev: np.ndarray
    u_low: np.ndarray | None = None
    u_high: np.ndarray | None = None


class Constraint:
    """Base class: one group of rows of the QP (see the module doc for the life cycle).

    Subclasses set :attr:`slack_group` (None: hard, or soft on a base group) and implement the
    four methods. ``info`` (a dict, optional) is merged into ``StepInfo.slack`` after each step.
    """

    #: name of this constraint's own slack group (None: no slack of its own)
    slack_group: str | None = None
    #: telemetry merged into ``StepInfo.slack`` each step (keys are this constraint's own)
    info: dict | None = None

    def row_groups(self, N: int, nd: int, nuu: int) -> list[RowGroup]:
        """The rows this constraint owns (called once, before the layout exists)."""
        raise NotImplementedError

    def declare(self, lay: Layout, A: SparseBuilder) -> None:
        """Add this constraint's blocks of entries to the (not yet frozen) pattern of ``A``."""
        raise NotImplementedError

    def bind(self, lay: Layout, qp: QPData) -> None:
        """Write the constant values and keep the views :meth:`update` writes into."""
        raise NotImplementedError

    def update(self, ctx: StepContext) -> None:
        """Write this step's values (entries of ``A`` and bounds ``l``, ``u``) in place."""
        raise NotImplementedError


def staged_entries(lay: Layout, name: str, cols_per_stage: np.ndarray, knots: np.ndarray | None = None):
    """Entries ``(rows, cols)`` of a staged group whose every row at stage k = 1..N touches the
    columns ``ix(k) + cols_per_stage`` (``(per, c)`` or ``(c,)`` for all rows alike), row-major."""
    rows = lay.stage_rows(name)  # (N, per)
    N, per = rows.shape
    kk = np.arange(1, N + 1) if knots is None else knots
    c = np.asarray(cols_per_stage)
    if c.ndim == 1:
        c = np.broadcast_to(c, (per, c.size))
    cols = lay.ix(kk)[:, None, None] + c[None]
    return np.repeat(rows.ravel(), c.shape[1]), cols.ravel()
