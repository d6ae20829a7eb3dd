"""QP backends behind one interface: OSQP (warm-started, fixed pattern), PIQP (interior point,
fixed pattern) and Clarabel (via qpsolvers).

A backend is set up once with a :class:`~qpmpc.qp.QPData` and then, each step, told the new
values. OSQP keeps its factorization workspace and only receives ``update(q, l, u, Px, Ax)``;
PIQP (``MPCSettings.solver = "piqp"``, an optional dependency) keeps its sparse solver and
receives the same values split into its form (equality rows, two-sided rows, variable bounds);
Clarabel (an interior-point method, no warm start) is rebuilt from the same data each solve and
serves as an independent cross-check.

Known OSQP trap handled here: ``OSQP.update`` ignores the C layer's error code, so an update with
``l > u`` or non-finite data is silently dropped and the *previous* problem is solved again. The
backend therefore checks the data itself before every update and reports ``ERROR`` instead.

OSQP's private extension object. With the osqp versions in :data:`OSQP_PRIVATE_API_VERSIONS`
(1.x; 1.1.3 tested) the backend calls the extension object ``OSQP._solver`` directly:
``update_data_vec`` / ``update_data_mat`` return the C layer's exit flag (the public
``OSQP.update()`` discards it), and ``solve()`` / ``info`` / ``solution`` skip the wrapper's
per-call copy of the info into a new namespace. Measured with osqp 1.1.3 on the reference
mission's QP at N = 20 after 30 steps (``backend.update()`` and a one-iteration ``backend.solve()``
with ``_use_raw`` toggled, min of 7 x 500 calls, shared 2-core host): a vector update 36.8 us private vs
69.9 us public, a one-iteration solve 346.9 us vs 405.8 us, i.e. the public API costs ~90 us a
step more (over the 50 us budget). Any other version, or an extension object without those
methods, gets the public API (the fallback branch below); ``tests/test_solvers.py`` checks that
the private path is the one in use with the pinned version and gives the public path's answer.

**rho across solves** (``reset_rho``: off in ``"osqp"``, on in ``"osqp+piqp"``). OSQP adapts its ADMM step ``rho`` during a
solve, and an OSQP that is set up once and only ``update()``-d starts the next solve at the rho
the last one ended with. After a hard QP (a binding keep-out, a fault) that rho is far from what
the next, usually easy, QP needs (the binding corridor drifted to 256, 500x the 0.5 set), and the
QPs after it ran long. The backend therefore puts rho back to its initial value
(``update_rho``, one extra factorization) before a solve whose predecessor adapted it; a solve
that did not adapt costs nothing extra. Measured (100 s of each bench suite class, one process,
rho carried -> reset): binding corridor 18 -> 5 steps at the 2000-iteration budget, nominal
flyby iterations p99 105 -> 65, stuck-on flyby 165 -> 115, linger classes unchanged; the flyby
with four thrusters off gets worse, 17 -> 27 steps at the budget (there the adapted rho, ~38x
the initial 0.1, was the better start), and so does the small binding keep-out flight of
tests/test_mpc.py (max 1130 -> 2000 iterations, one step at the budget). Mixed, so plain OSQP
keeps its rho unless asked (``solver_settings={"reset_rho": True}``); with the fallback below,
which takes over the QPs the reset makes slow, it is on (docs/bench.md, "The worst case").

**The fallback** (``fallback="piqp"``, ``fallback_after`` iterations, default 200; the backend
``"osqp+piqp"``; off in plain ``"osqp"``). Even with the reset, ADMM needs hundreds to thousands of iterations on the QPs whose
soft rows bind at the exact penalty's price (duals ~1e3 next to ~1e-2 elsewhere); an interior
point method needs 12 to 20 whatever the QP. With a fallback, OSQP's own iteration limit is
``fallback_after`` and a QP it has not solved by then is finished by PIQP on the same data (a
setup on the first use, an ``update`` after that); the result carries both iteration counts and
the answer is PIQP's. Nominal steps never reach it (25 to 40 iterations), so they keep OSQP's
speed, and the worst step is bounded by ``fallback_after`` OSQP iterations plus one PIQP solve.
The default 200 is the break-even point (a rent-or-buy rule: stop renting when the rent paid
equals the price): one PIQP solve costs about as much as 150 (linger) to 250 (flyby) OSQP
iterations at N = 20, so no step costs more than about twice what the better of the two would
have cost on it; at 100, flyby steps that OSQP finishes in 105 to 235 iterations were sent to
PIQP and got slower (flyby-nominal CPU p99 7.9 -> 14.2 ms). Hard QPs come in runs (a bend round
a keep-out, a fault, for seconds), so after a fallback the next ``fallback_hold`` QPs (default 10,
1 s at 10 Hz) go to PIQP directly, without OSQP's 200 iterations first, and OSQP is not updated
meanwhile (it gets the whole QP when it takes over again). Measured (100 s of each suite class,
one process, CPU time of the step): binding corridor p99 48.7 -> 12.1 ms and 5 -> 0 steps at the
budget, flyby with four thrusters off p99 112 -> 21 ms and 27 -> 0, the nominal classes' median
unchanged (docs/bench.md, "The worst case").
"""

from __future__ import annotations

import math
import time
import warnings

import numpy as np
import scipy.sparse as sp

from .errors import SolverError
from .plan import SolveResult, SolveStatus
from .qp import QPData

_OSQP_STATUS = {
    1: SolveStatus.SOLVED,
    2: SolveStatus.SOLVED_INACCURATE,
    3: SolveStatus.PRIMAL_INFEASIBLE,
    4: SolveStatus.PRIMAL_INFEASIBLE,
    5: SolveStatus.DUAL_INFEASIBLE,
    6: SolveStatus.DUAL_INFEASIBLE,
    7: SolveStatus.MAX_ITER,
    8: SolveStatus.TIME_LIMIT,
}
#: osqp major versions whose private extension object (``OSQP._solver``) the backend calls directly
OSQP_PRIVATE_API_VERSIONS = ("1.",)

#: OSQP's status when it caught SIGINT itself during the solve ("interrupted"): never a solver
#: failure, always re-raised as KeyboardInterrupt (osqp 1.x: ``OSQP_SIGINT`` = 10)
OSQP_SIGINT = 10

#: OSQP's own initial rho when the settings give none
OSQP_DEFAULT_RHO = 0.1
#: whether OsqpBackend puts rho back to its initial value after a solve that adapted it (plain
#: OSQP: off, the measured effect is mixed; the "osqp+piqp" backend: on)
DEFAULT_RESET_RHO = False
#: OSQP iterations after which the fallback backend (if any) takes over the QP
DEFAULT_FALLBACK_AFTER = 200
#: QPs after a fallback that go to the fallback directly (1 s at 10 Hz)
DEFAULT_FALLBACK_HOLD = 10

DEFAULT_OSQP_SETTINGS = dict(
    eps_abs=1e-4,
    eps_rel=1e-4,
    eps_prim_inf=1e-5,
    eps_dual_inf=1e-5,
    max_iter=4000,
    polishing=False,
    warm_starting=True,
    adaptive_rho=True,
    check_termination=5,
    verbose=False,
    scaling=10,
)


def _data_problem(qp: QPData, Px: np.ndarray | None, Ax: np.ndarray | None) -> str | None:
    # one reduction per array: a sum is finite iff every entry is (inf - inf and NaN propagate),
    # and ``l <= u`` is False wherever either bound is NaN; the details are worked out only on failure
    total = float(qp.q.sum())
    if Px is not None:
        total += float(Px.sum())
    if Ax is not None:
        total += float(Ax.sum())
    if math.isfinite(total) and (qp.l <= qp.u).all():
        return None
    if not math.isfinite(float(qp.q.sum())):
        return "q has non-finite entries"
    if Px is not None and not math.isfinite(float(Px.sum())):
        return "P has non-finite entries"
    if Ax is not None and not math.isfinite(float(Ax.sum())):
        return "A has non-finite entries"
    if np.isnan(qp.l).any() or np.isnan(qp.u).any():
        return "bounds have NaN entries"
    bad = np.nonzero(~(qp.l <= qp.u))[0]
    return f"lower bound above upper bound in rows {bad[:5].tolist()}"


class OsqpBackend:
    """OSQP with a fixed pattern: ``setup`` once, then ``update`` + warm start every step."""

    name = "osqp"

    def __init__(self, qp: QPData, **settings):
        import osqp

        self.qp = qp
        settings = dict(settings)
        #: ours, not OSQP's: put rho back to its initial value before a solve when the previous
        #: solve adapted it (module doc, "rho across solves")
        self.reset_rho = bool(settings.pop("reset_rho", DEFAULT_RESET_RHO))
        #: ours: a second backend ("piqp") that finishes a QP OSQP has not solved within
        #: ``fallback_after`` iterations (module doc, "The fallback")
        self.fallback = settings.pop("fallback", None)
        self.fallback_after = settings.pop("fallback_after", DEFAULT_FALLBACK_AFTER)
        if self.fallback not in (None, "piqp"):
            raise SolverError(f"OSQP fallback: expected None or 'piqp', got {self.fallback!r}")
        if isinstance(self.fallback_after, bool) or not isinstance(self.fallback_after, (int, np.integer)) \
                or self.fallback_after < 1:
            raise SolverError(f"OSQP fallback_after: expected an integer >= 1 (iterations), got {self.fallback_after!r}")
        if self.fallback is not None:
            try:
                import piqp  # noqa: F401
            except ImportError:
                raise SolverError("OSQP fallback 'piqp' needs the piqp package (pip install piqp)") from None
        self._fb = None
        self._fb_data = (None, None)
        self.fallbacks = 0  #: solves finished by the fallback backend
        #: after a fallback, the next ``fallback_hold`` QPs go to the fallback directly (hard QPs
        #: come in runs: the same binding geometry or fault for seconds)
        self.fallback_hold = settings.pop("fallback_hold", DEFAULT_FALLBACK_HOLD)
        if isinstance(self.fallback_hold, bool) or not isinstance(self.fallback_hold, (int, np.integer)) or self.fallback_hold < 0:
            raise SolverError(f"OSQP fallback_hold: expected an integer >= 0 (QPs), got {self.fallback_hold!r}")
        self.held = 0  #: QPs the fallback solved without OSQP (within a hold)
        self._hold_left = 0
        self._osqp_stale = False
        self.settings = {**DEFAULT_OSQP_SETTINGS, **settings}
        self._max_iter = int(self.settings["max_iter"])  # the budget; OSQP's own limit is below it with a fallback
        if self.fallback is not None:
            self.settings["max_iter"] = min(self._max_iter, int(self.fallback_after))
        self.rho0 = float(self.settings.get("rho", OSQP_DEFAULT_RHO))
        self.rho_resets = 0  #: solves that started from rho0 again because the previous one adapted it
        self._rho_adapted = False
        self._solver = osqp.OSQP()
        problem = _data_problem(qp, qp.P.data(), qp.A.data())
        if problem:
            raise SolverError(f"cannot set up OSQP: {problem}")
        with warnings.catch_warnings():
            warnings.simplefilter("ignore")
            self._solver.setup(qp.P.matrix(), qp.q, qp.A.matrix(), qp.l, qp.u, **self.settings)
        self.n = qp.P.shape[0]
        self.m = qp.A.shape[0]
        self._inf = float(self._solver.constant("OSQP_INFTY"))
        self._l = np.empty(self.m)
        self._u = np.empty(self.m)
        raw = getattr(self._solver, "_solver", None)
        version = str(getattr(osqp, "__version__", ""))
        self._use_raw = (version.startswith(OSQP_PRIVATE_API_VERSIONS) and raw is not None
                         and all(hasattr(raw, a) for a in ("update_data_vec", "update_data_mat", "update_rho", "solve", "info",
                                                           "solution")))

    @property
    def _raw(self):
        """OSQP's extension object (osqp >= 1.0), or None: its update calls return the C layer's
        exit flag, which the public ``OSQP.update()`` discards, and its ``solve()`` skips the
        wrapper's per-call copies of the info into new namespaces."""
        return self._solver._solver if self._use_raw else None

    def update(self, *, Px: np.ndarray | None = None, Ax: np.ndarray | None = None) -> str | None:
        """Push the current q, l, u (and P, A values if given). Returns a problem or None."""
        problem = _data_problem(self.qp, Px, Ax)
        if problem:
            return problem
        if self.fallback is not None:
            self._fb_data = (Px, Ax)
            if self._hold_left > 0:  # the fallback keeps the QP this step: OSQP is told later
                self._osqp_stale = True
                return None
        return self._push(Px, Ax)

    def _push(self, Px: np.ndarray | None, Ax: np.ndarray | None) -> str | None:
        """Hand the current data to OSQP (all of it after steps it was not told of)."""
        if self._osqp_stale:
            Px = self.qp.P.data() if Px is None else Px
            Ax = self.qp.A.data() if Ax is None else Ax
            self._osqp_stale = False
        raw = self._raw
        if raw is None:  # not the osqp>=1.0 Python interface we know: use the public call
            kw = {"q": self.qp.q, "l": self.qp.l, "u": self.qp.u}
            if Px is not None:
                kw["Px"] = Px
            if Ax is not None:
                kw["Ax"] = Ax
            self._solver.update(**kw)
            return None
        # infinities are clipped to OSQP_INFTY as OSQP.update() would
        l = np.maximum(self.qp.l, -self._inf, out=self._l)
        u = np.minimum(self.qp.u, self._inf, out=self._u)
        flag = raw.update_data_vec(q=self.qp.q, l=l, u=u)
        if flag:
            return f"OSQP rejected the vector update (exit flag {flag})"
        if Px is not None or Ax is not None:
            flag = raw.update_data_mat(P_x=Px, P_i=None, A_x=Ax, A_i=None)
            if flag:
                return f"OSQP rejected the matrix update (exit flag {flag})"
        return None

    def warm_start(self, x: np.ndarray | None, y: np.ndarray | None):
        self._solver.warm_start(x=x, y=y)

    def set_limits(self, *, max_iter: int | None = None, time_limit: float | None = None):
        kw = {}
        if max_iter is not None:
            self._max_iter = int(max_iter)
            # with a fallback, OSQP stops at fallback_after and the fallback finishes the QP
            kw["max_iter"] = self.settings["max_iter"] = \
                min(int(max_iter), int(self.fallback_after)) if self.fallback else int(max_iter)
            if self._fb is not None:
                self._fb.set_limits(max_iter=max(self._max_iter - int(self.fallback_after), 1))
        if time_limit is not None:
            kw["time_limit"] = float(time_limit)
        if kw:
            self._solver.update_settings(**kw)

    def solve(self) -> tuple[np.ndarray, np.ndarray, SolveResult]:
        t0 = time.perf_counter()
        if self._hold_left > 0:
            self._hold_left -= 1
            held = self._fallback_solve(t0)
            if held is not None:
                self.held += 1
                return held
            problem = self._push(*self._fb_data)  # the fallback failed: OSQP after all
            if problem is not None:
                return np.full(self.n, np.nan), np.full(self.m, np.nan), SolveResult(SolveStatus.ERROR, message=problem)
        raw = self._raw
        try:
            if self._rho_adapted and self.reset_rho:
                if raw is not None:
                    raw.update_rho(self.rho0)
                else:
                    self._solver.update_settings(rho=self.rho0)
                self.rho_resets += 1
                self._rho_adapted = False
            if raw is not None:
                raw.solve()
                info = raw.info
                x, y = raw.solution.x, raw.solution.y  # copies owned by the caller
            else:
                res = self._solver.solve(raise_error=False)
                info, x, y = res.info, res.x, res.y
        except Exception as exc:  # a backend failure is a result, not a crash
            return np.full(self.n, np.nan), np.full(self.m, np.nan), SolveResult(SolveStatus.ERROR, message=str(exc),
                                                                                  solve_ms=1e3 * (time.perf_counter() - t0))
        ms = 1e3 * (time.perf_counter() - t0)
        # osqp's rho_updates counts this solve's adaptations (the manual reset is not one)
        if int(getattr(info, "rho_updates", 0)) > 0:
            self._rho_adapted = True
        res = _osqp_result(info, ms)
        if self.fallback is not None and res.status in (SolveStatus.MAX_ITER, SolveStatus.SOLVED_INACCURATE):
            return self._finish(x, y, res, t0)
        return x, y, res

    def _fallback_solve(self, t0: float):
        """The fallback backend on the current QP: ``(z, y, result)``, or None if it did not solve it."""
        if self._fb is None:
            self._fb = PiqpBackend(self.qp)
            self._fb.set_limits(max_iter=max(self._max_iter - int(self.fallback_after), 1))
        Px, Ax = self._fb_data
        problem = self._fb.update(Px=self.qp.P.data() if Px is None else Px, Ax=self.qp.A.data() if Ax is None else Ax)
        if problem is not None:
            return None
        zf, yf, rf = self._fb.solve()
        if not rf.status.ok:
            return None
        ms = 1e3 * (time.perf_counter() - t0)
        return zf, yf, SolveResult(rf.status, rf.iterations, rf.primal_residual, rf.dual_residual, rf.objective, ms,
                                   f"{rf.message} in {rf.iterations} (held after a fallback)")

    def _finish(self, x, y, res: SolveResult, t0: float):
        """The fallback backend on the same QP (OSQP stopped at ``fallback_after`` iterations).
        Its answer if it solved the QP (iterations: OSQP's plus the fallback's), else OSQP's; the
        next ``fallback_hold`` QPs then go to the fallback directly."""
        out = self._fallback_solve(t0)
        if out is None:
            return x, y, res
        zf, yf, rf = out
        self.fallbacks += 1
        self._hold_left = int(self.fallback_hold)
        return zf, yf, SolveResult(rf.status, res.iterations + rf.iterations, rf.primal_residual, rf.dual_residual,
                                   rf.objective, rf.solve_ms, f"osqp stopped at {res.iterations} iterations ({res.message}); "
                                                              f"{rf.message.replace(' (held after a fallback)', '')}")


def _osqp_result(info, ms: float) -> SolveResult:
    """OSQP's info as a :class:`SolveResult`; OSQP's "interrupted" status raises KeyboardInterrupt.

    OSQP installs its own SIGINT handler for the length of a solve and, on Ctrl-C, returns with
    the status "interrupted" instead of letting Python see the signal. That is the user stopping
    the program, not a solver fault, so it leaves ``step()`` as the interrupt it was.
    """
    code = int(info.status_val)
    if code == OSQP_SIGINT:
        raise KeyboardInterrupt(f"OSQP was interrupted ({info.status})")
    status = _OSQP_STATUS.get(code, SolveStatus.ERROR)
    return SolveResult(status, int(info.iter), float(info.prim_res), float(info.dual_res), float(info.obj_val), ms,
                       str(info.status))

#: PIQP's settings in the controller (its defaults otherwise): tolerances well below what the
#: controller's re-check needs (an interior-point method's iterations hardly depend on them:
#: 12 to 18 on the stored problem set at 1e-5 or 1e-8), including the duality gap's: at PIQP's
#: default 1e-8 / 1e-9 some flyby QPs (objective ~1e-2, residuals 1e-12) never meet the gap
#: test and run to the iteration limit (49 of the 1617 steps of flyby-nominal; 15 iterations
#: at 1e-6, tests/data/piqp_gap_stall.npz); one thread (the controller's budget is one core)
DEFAULT_PIQP_SETTINGS = dict(eps_abs=1e-6, eps_rel=1e-6, eps_duality_gap_abs=1e-6, eps_duality_gap_rel=1e-6,
                             verbose=False, num_threads=1)
_PIQP_STATUS = {1: SolveStatus.SOLVED, -1: SolveStatus.MAX_ITER, -2: SolveStatus.PRIMAL_INFEASIBLE,
                -3: SolveStatus.DUAL_INFEASIBLE}


class PiqpBackend:
    """PIQP's sparse solver (a proximal interior-point method) with a fixed pattern.

    PIQP's form is ``min 1/2 z'Pz + c'z  s.t.  A z = b,  h_l <= G z <= h_u,  x_l <= z <= x_u``.
    The controller's rows ``l <= A z <= u`` are split once, at setup: rows with ``l == u`` go to
    PIQP's equalities, rows with one entry in the pattern (a thrust bound, a slack sign) become
    the variable's bounds (divided by the coefficient), every other row is a two-sided row of
    ``G``. A row with both bounds infinite (a reserved keep-out row not in use) is written as
    ``-1 <= 0 z <= 1`` (its values set to zero for the step), which PIQP would otherwise warn
    about and zero itself. The split depends on which rows are equalities, so the solver is set
    up on the first :meth:`update` and set up again only when that set changes (a thruster
    believed dead pins its bound rows to ``l = u = 0``: they become equalities) or a bound row's
    coefficient becomes zero; :attr:`setups` counts the setups. Every other step is one PIQP
    ``update`` with the new values (no allocation in PIQP). An interior-point method takes no
    warm start (:meth:`warm_start` is a no-op) and PIQP no time limit. The duals are returned in
    OSQP's convention (``P z + q + A' y = 0``, ``y > 0`` on an active upper bound).
    """

    name = "piqp"

    def __init__(self, qp: QPData, **settings):
        try:
            import piqp
        except ImportError:
            raise SolverError("the 'piqp' QP backend needs the piqp package (pip install piqp)") from None
        self._piqp = piqp
        self.qp = qp
        self.settings = {**DEFAULT_PIQP_SETTINGS, **settings}
        probe = piqp.SparseSolver().settings
        unknown = sorted(k for k in self.settings if k.startswith("_") or not hasattr(probe, k))
        if unknown:
            raise SolverError(f"unknown PIQP setting(s) {unknown}")
        kkt = self.settings.get("kkt_solver")
        if isinstance(kkt, str):
            if kkt not in piqp.KKTSolver.__members__:
                raise SolverError(f"unknown PIQP kkt_solver {kkt!r}; expected one of {sorted(piqp.KKTSolver.__members__)}")
            self.settings["kkt_solver"] = piqp.KKTSolver.__members__[kkt]
        problem = _data_problem(qp, qp.P.data(), qp.A.data())
        if problem:
            raise SolverError(f"cannot set up PIQP: {problem}")
        self.n = qp.P.shape[0]
        self.m = qp.A.shape[0]
        A = qp.A.matrix()
        # the pattern's entries of each row (explicit zeros included), in CSR order, as indices
        # into the CSC data array
        csc_pos = sp.csc_matrix((np.arange(1, A.nnz + 1, dtype=float), A.indices, A.indptr), shape=A.shape).tocsr()
        self._pos_csr = csc_pos
        self._row_ptr = csc_pos.indptr
        self._row_cols = csc_pos.indices
        self._row_pos = (csc_pos.data - 1).astype(np.int64)
        self._P = qp.P.matrix()
        self._solver = None
        self._eq = None
        self.setups = 0  #: PIQP setups so far (the first update, then only when the row split changes)

    # ---- the row split ---------------------------------------------------------------------
    def _split(self, eq: np.ndarray, Ax: np.ndarray) -> None:
        """Equality, bound and two-sided rows for the equality set ``eq``, and the gathers."""
        count = np.diff(self._row_ptr)
        first = self._row_ptr[:-1]
        single = (count == 1) & ~eq
        cand = np.flatnonzero(single)
        cols = self._row_cols[first[cand]]
        pos = self._row_pos[first[cand]]
        keep = Ax[pos] != 0.0
        _, uniq = np.unique(cols, return_index=True)  # one bound row per variable; others stay rows
        keep &= np.isin(np.arange(len(cand)), uniq)
        self._b_rows, self._b_cols, self._b_pos = cand[keep], cols[keep], pos[keep]
        bound = np.zeros(self.m, dtype=bool)
        bound[self._b_rows] = True
        self._eq = eq.copy()
        self._g = ~eq & ~bound
        self._eq_rows = np.flatnonzero(eq)
        self._g_rows = np.flatnonzero(self._g)
        self._Aeq, self._ieq = self._rows_csc(self._eq_rows)
        self._G, self._ig = self._rows_csc(self._g_rows)
        self._g_entry_row = self._G.indices  # row of G (0-based within G) of each G entry

    def _rows_csc(self, rows: np.ndarray):
        """The pattern of the rows ``rows`` of A as CSC, and its data's gather from A's data."""
        sub = self._pos_csr[rows].tocsc()  # values: CSC position + 1 (> 0, so none is dropped)
        sub.sort_indices()
        M = sp.csc_matrix((np.zeros(sub.nnz), sub.indices.copy(), sub.indptr.copy()), shape=sub.shape)
        return M, (sub.data - 1).astype(np.int64)

    def _values(self, Ax: np.ndarray):
        """PIQP's data for the current q, l, u and ``Ax``."""
        qp = self.qp
        l, u = qp.l, qp.u
        np.take(Ax, self._ieq, out=self._Aeq.data)
        np.take(Ax, self._ig, out=self._G.data)
        b = l[self._eq_rows]
        hl = l[self._g_rows]
        hu = u[self._g_rows]
        free = np.isinf(hl) & np.isinf(hu)
        if free.any():
            self._G.data[free[self._g_entry_row]] = 0.0
            hl[free] = -1.0
            hu[free] = 1.0
        a = self._b_coef = Ax[self._b_pos]
        lo = l[self._b_rows] / a
        hi = u[self._b_rows] / a
        neg = a < 0
        lo[neg], hi[neg] = hi[neg], lo[neg].copy()
        xl = np.full(self.n, -np.inf)
        xu = np.full(self.n, np.inf)
        xl[self._b_cols] = lo
        xu[self._b_cols] = hi
        return b, hl, hu, xl, xu

    def _setup(self, eq: np.ndarray, Px: np.ndarray, Ax: np.ndarray) -> str | None:
        self._split(eq, Ax)
        np.copyto(self._P.data, Px)
        b, hl, hu, xl, xu = self._values(Ax)
        solver = self._piqp.SparseSolver()
        for k, v in self.settings.items():
            setattr(solver.settings, k, v)
        try:
            solver.setup(self._P, self.qp.q, self._Aeq, b, self._G, hl, hu, xl, xu)
        except Exception as exc:  # noqa: BLE001 - a backend failure is a result
            self._solver = None
            return f"PIQP setup failed: {exc}"
        self._solver = solver
        self.setups += 1
        return None

    # ---- the backend interface -------------------------------------------------------------
    def update(self, *, Px: np.ndarray | None = None, Ax: np.ndarray | None = None) -> str | None:
        """Push the current q, l, u (and P, A values if given). Returns a problem or None."""
        problem = _data_problem(self.qp, Px, Ax)
        if problem:
            return problem
        qp = self.qp
        Ax = qp.A.data() if Ax is None else Ax
        Px = self._P.data if Px is None else Px
        eq = np.isfinite(qp.l) & (qp.l == qp.u)
        if self._solver is None or not np.array_equal(eq, self._eq) or not Ax[self._b_pos].all():
            return self._setup(eq, Px, Ax)
        np.copyto(self._P.data, Px)
        b, hl, hu, xl, xu = self._values(Ax)
        try:
            self._solver.update(P=self._P, c=qp.q, A=self._Aeq, b=b, G=self._G, h_l=hl, h_u=hu, x_l=xl, x_u=xu)
        except Exception as exc:  # noqa: BLE001
            return f"PIQP rejected the update: {exc}"
        return None

    def warm_start(self, x, y):
        """No-op: an interior-point method starts from its own central point."""

    def set_limits(self, *, max_iter: int | None = None, time_limit: float | None = None):
        if time_limit:
            raise SolverError("PIQP takes no time limit (use max_iter)")
        if max_iter is not None:
            self.settings["max_iter"] = int(max_iter)
            if self._solver is not None:
                self._solver.settings.max_iter = int(max_iter)

    def solve(self) -> tuple[np.ndarray, np.ndarray, SolveResult]:
        t0 = time.perf_counter()
        nan = (np.full(self.n, np.nan), np.full(self.m, np.nan))
        if self._solver is None:
            problem = self.update(Px=self.qp.P.data(), Ax=self.qp.A.data())
            if problem:
                return *nan, SolveResult(SolveStatus.ERROR, message=problem, solve_ms=1e3 * (time.perf_counter() - t0))
            t0 = time.perf_counter()
        try:
            status = self._solver.solve()
        except Exception as exc:  # noqa: BLE001 - a backend failure is a result, not a crash
            return *nan, SolveResult(SolveStatus.ERROR, message=str(exc), solve_ms=1e3 * (time.perf_counter() - t0))
        ms = 1e3 * (time.perf_counter() - t0)
        r = self._solver.result
        info = r.info
        x = np.array(r.x)
        y = np.zeros(self.m)
        y[self._eq_rows] = r.y
        y[self._g_rows] = np.asarray(r.z_u) - np.asarray(r.z_l)
        zb = np.asarray(r.z_bu) - np.asarray(r.z_bl)
        y[self._b_rows] = zb[self._b_cols] / self._b_coef
        code = int(status.value) if hasattr(status, "value") else int(status)
        st = _PIQP_STATUS.get(code, SolveStatus.ERROR)
        return x, y, SolveResult(st, int(info.iter), float(info.primal_res), float(info.dual_res), float(info.primal_obj), ms,
                                 f"piqp {getattr(status, 'name', status)}")


class ClarabelBackend:
    """Clarabel through qpsolvers: an interior-point cross-check (no warm start, rebuilt per solve)."""

    name = "clarabel"

    def __init__(self, qp: QPData, **settings):
        import qpsolvers  # noqa: F401  (fail early if missing)

        self.qp = qp
        self.settings = settings
        self.n = qp.P.shape[0]
        self.m = qp.A.shape[0]

    def update(self, *, Px=None, Ax=None) -> str | None:
        return _data_problem(self.qp, Px, Ax)

    def warm_start(self, x, y):
        pass

    def set_limits(self, *, max_iter=None, time_limit=None):
        if max_iter is not None:
            self.settings["max_iter"] = int(max_iter)
        if time_limit is not None:
            self.settings["time_limit"] = float(time_limit)

    def solve(self) -> tuple[np.ndarray, np.ndarray, SolveResult]:
        import scipy.sparse as sp
        from qpsolvers import Problem, solve_problem

        qp = self.qp
        A = qp.A.matrix().tocsr()
        l, u = qp.l, qp.u
        eq = np.isfinite(l) & np.isfinite(u) & (np.abs(u - l) <= 1e-12)
        up = ~eq & np.isfinite(u)
        lo = ~eq & np.isfinite(l)
        G = sp.vstack([A[up], -A[lo]]).tocsc()
        h = np.concatenate([u[up], -l[lo]])
        prob = Problem(qp.full_P(), qp.q, G, h, A[eq].tocsc(), l[eq])
        t0 = time.perf_counter()
        try:
            sol = solve_problem(prob, solver="clarabel", **self.settings)
        except Exception as exc:
            return np.full(self.n, np.nan), np.full(self.m, np.nan), SolveResult(SolveStatus.ERROR, message=str(exc))
        ms = 1e3 * (time.perf_counter() - t0)
        if not sol.found or sol.x is None:
            return np.full(self.n, np.nan), np.full(self.m, np.nan), SolveResult(SolveStatus.ERROR, solve_ms=ms, message="clarabel: not found")
        # multipliers in OSQP's convention: y > 0 on active upper bounds, < 0 on lower
        y = np.zeros(self.m)
        nu_, nl_ = int(up.sum()), int(lo.sum())
        if sol.z is not None and len(sol.z) == nu_ + nl_:
            y[up] += sol.z[:nu_]
            y[lo] -= sol.z[nu_:]
        if sol.y is not None and len(sol.y) == int(eq.sum()):
            y[eq] = sol.y
        try:
            pr, dr = float(sol.primal_residual()), float(sol.dual_residual())
        except ValueError:  # qpsolvers cannot form a residual of an empty block
            Az = qp.A.matrix() @ sol.x
            pr = float(np.max(np.maximum(np.maximum(l - Az, Az - u), 0.0))) if self.m else 0.0
            dr = float("nan")
        return sol.x, y, SolveResult(SolveStatus.SOLVED, 0, pr, dr, float(qp.objective(sol.x)), ms, "clarabel solved")


class OsqpPiqpBackend(OsqpBackend):
    """OSQP with PIQP as its fallback (``MPCSettings.solver = "osqp+piqp"``; module doc, "The fallback")."""

    name = "osqp+piqp"

    def __init__(self, qp: QPData, **settings):
        settings.setdefault("fallback", "piqp")
        settings.setdefault("reset_rho", True)  # measured with it (docs/bench.md)
        if settings["fallback"] != "piqp":
            raise SolverError(f"the 'osqp+piqp' backend falls back to piqp, got fallback={settings['fallback']!r}")
        super().__init__(qp, **settings)


BACKENDS = {"osqp": OsqpBackend, "osqp+piqp": OsqpPiqpBackend, "piqp": PiqpBackend, "clarabel": ClarabelBackend}


def make_backend(name: str, qp: QPData, **settings):
    try:
        cls = BACKENDS[name]
    except KeyError:
        raise SolverError(f"unknown QP backend {name!r}; expected one of {sorted(BACKENDS)}") from None
    return cls(qp, **settings)
