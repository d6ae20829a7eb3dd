"""What one controller step hands back: the solve record and the plan read off the solution."""

from __future__ import annotations

import enum
from dataclasses import dataclass, field

import numpy as np


class SolveStatus(enum.Enum):
    """Outcome of one QP solve, after the controller's own checks of what the solver returned.

    Only SOLVED counts as solved to tolerance. SOLVED_INACCURATE, MAX_ITER and TIME_LIMIT are
    not, and are counted in ``qp_failures``; their iterate is nevertheless *flown* when it passes
    the controller's re-check (finite; every hard row and every soft row, slack included, within
    tolerance: ``SequentialMPC._check``), and then ``StepInfo.used_previous_plan`` is False and
    ``StepInfo.slack`` holds its slack. An iterate that fails the re-check becomes NON_FINITE or
    CONSTRAINT_VIOLATION and the shifted previous plan is flown instead.
    """

    SOLVED = "solved"  #: solved to tolerance and re-checked
    SOLVED_INACCURATE = "solved_inaccurate"  #: solver says inaccurate; flown only if it passes the re-check
    MAX_ITER = "max_iter"  #: iteration budget exhausted; flown only if it passes the re-check
    TIME_LIMIT = "time_limit"  #: time budget exhausted; flown only if it passes the re-check
    PRIMAL_INFEASIBLE = "primal_infeasible"
    DUAL_INFEASIBLE = "dual_infeasible"
    NON_FINITE = "non_finite"  #: the solution (or the measured state) had NaN/inf entries or was unusable
    CONSTRAINT_VIOLATION = "constraint_violation"  #: re-check of the hard or soft rows failed
    ERROR = "error"  #: the backend raised or returned an unknown status

    @property
    def ok(self) -> bool:
        return self is SolveStatus.SOLVED

    @property
    def message(self) -> str:
        return _MESSAGES[self]


_MESSAGES = {
    SolveStatus.SOLVED: "solved to tolerance; constraints re-checked",
    SolveStatus.SOLVED_INACCURATE: "the solver stopped with an inaccurate solution (flown only if it passes the re-check)",
    SolveStatus.MAX_ITER: "the iteration limit was reached",
    SolveStatus.TIME_LIMIT: "the time limit was reached",
    SolveStatus.PRIMAL_INFEASIBLE: "the QP is primal infeasible",
    SolveStatus.DUAL_INFEASIBLE: "the QP is dual infeasible (unbounded)",
    SolveStatus.NON_FINITE: "the solution has non-finite entries",
    SolveStatus.CONSTRAINT_VIOLATION: "the solution violates the hard or soft rows beyond tolerance",
    SolveStatus.ERROR: "the backend failed",
}


@dataclass(frozen=True)
class SolveResult:
    """One QP solve: status, iterations, residuals and time spent inside the backend."""

    status: SolveStatus
    iterations: int = 0
    primal_residual: float = float("nan")
    dual_residual: float = float("nan")
    objective: float = float("nan")
    solve_ms: float = 0.0
    message: str = ""
    #: the backend's own status when the controller's re-check replaced it (NON_FINITE or
    #: CONSTRAINT_VIOLATION of an iterate the backend called SOLVED, or one stopped by its
    #: budget); None when the status is the backend's
    claimed: SolveStatus | None = None


@dataclass(frozen=True)
class Plan:
    """A predicted trajectory.

    Attributes:
        t0: time of the first knot [s].
        dt: knot spacing [s].
        states: ``(N + 1, 13)`` predicted states ``[r, q, v, w]`` (r, v in S; q B->S scalar last).
        inputs: ``(N, n)`` thruster forces [N].
        progress: ``(N + 1,)`` path progress [m] (flyby), else ``None``.
        offsets: ``(N + 1,)`` knot times from ``t0`` [s] when the knots are not evenly spaced.
    """

    t0: float
    dt: float
    states: np.ndarray
    inputs: np.ndarray
    progress: np.ndarray | None = None
    offsets: np.ndarray | None = None

    @property
    def horizon(self) -> int:
        return len(self.inputs)

    @property
    def positions(self) -> np.ndarray:
        return self.states[:, 0:3]

    @property
    def times(self) -> np.ndarray:
        """Knot times [s]."""
        if self.offsets is not None:
            return self.t0 + self.offsets
        return self.t0 + self.dt * np.arange(len(self.states))


@dataclass(frozen=True)
class StepInfo:
    """Record of one controller step (everything the monitor and the logs need).

    Attributes:
        result: the QP solve (after re-checks).
        used_previous_plan: the QP failed and the shifted previous plan was used instead.
        slack: largest slack used per constraint group [m or m/s], ``"box"``, ``"keep_out"``,
            ``"keep_in"``, for every flown plan (also an inexact one: MAX_ITER, TIME_LIMIT,
            SOLVED_INACCURATE); NaN when ``used_previous_plan``. Also
            ``"keep_out_rows_saturated"`` (bool: some stage had more ellipsoids within reach than
            reserved rows, the farthest were left out) and ``"keep_out_inside"`` (rows whose
            prediction was inside its ellipsoid).
        linearize_ms, build_ms, total_ms: wall time of the parts of the step [ms];
            ``result.solve_ms`` is the backend's solve and ``qp_update_ms`` its ``update()`` (OSQP
            copies the new values and refactors its KKT matrix there), so the controller's own
            Python work is ``total_ms - result.solve_ms - qp_update_ms``.
        sqp_iterations: QP solves done this step.
        believed_failed: thrusters the controller plans without this step (told with
            ``set_health`` or inferred by its own estimate), in index order. The monitor reads
            it: what the controller believes must reach the safety chain.
    """

    result: SolveResult
    used_previous_plan: bool = False
    slack: dict = field(default_factory=dict)
    linearize_ms: float = 0.0
    build_ms: float = 0.0
    total_ms: float = 0.0
    sqp_iterations: int = 1
    qp_update_ms: float = 0.0
    believed_failed: tuple = ()
