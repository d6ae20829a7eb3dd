"""``qpmpc bench --suite``, part 2: every available QP solver on the stored problems.

Every solver qpsolvers finds here (``qpsolvers.available_solvers``) is run through
``qpsolvers.solve_problem`` on every stored problem (sim/bench_suite.py writes them), cold and,
where the solver takes an initial guess through qpsolvers (``initvals``), warm-started from the
primal warm start the controller itself gave OSQP on that step. ``daqp`` is a dense solver: it
gets the same problem with dense matrices. Besides, ``osqp-native`` replays each problem in the
controller's own form and settings (``l <= A z <= u``, qpmpc.solvers.DEFAULT_OSQP_SETTINGS with the
controller's ``rho`` and iteration budget), warm-started with the controller's primal *and* dual
warm start.

Conventions (those of qpsolvers_benchmark, with our tolerances):

* **time**: wall time around ``solve_problem`` (qpsolvers' conversion, the solver's setup and
  its solve; for ``osqp-native`` setup + warm start + solve), one solve per problem;
* **success**: the solve returned within the time limit a finite ``x`` with
  primal residual <= ``TOL["primal"]`` (largest violation of the problem's *own* rows
  ``l <= A z <= u``, absolute, computed by us from ``x``), dual residual <= ``TOL["dual"]`` and
  duality gap <= ``TOL["gap"]`` (qpsolvers' ``Solution.dual_residual`` / ``duality_gap`` on the
  converted problem, from the duals the solver returned). The solver's own status is recorded but
  not used (HiGHS, e.g., flags slightly infeasible answers as errors and still returns them);
* **shifted geometric mean** of the solve time with shift ``SHIFT_MS`` = 10 ms, a failed solve
  counted at the time limit (as qpbenchmark does); p50 / p99 / max are over all solves of the row,
  failed ones at their measured time.
"""

from __future__ import annotations

import json
import math
import time
import warnings
from pathlib import Path

import numpy as np
import scipy.sparse as sp

TIME_LIMIT_S = 1.0
SHIFT_MS = 10.0
TOL = {"primal": 1e-3, "dual": 1e-3, "gap": 1e-3}

#: per-solver settings passed to qpsolvers (written into every row); tolerances of the
#: first-order solvers are set two decades below the verification tolerances, the interior-point
#: and active-set solvers run at their (tighter) defaults
SOLVER_SETTINGS: dict[str, dict] = {
    "osqp": {"eps_abs": 1e-5, "eps_rel": 0.0, "max_iter": 20000, "time_limit": TIME_LIMIT_S, "polishing": False},
    "clarabel": {"time_limit": TIME_LIMIT_S},
    # ProxQP takes no time limit: its outer iterations are capped instead (a stuck-on-thruster QP
    # otherwise runs for minutes)
    "proxqp": {"eps_abs": 1e-5, "eps_rel": 0.0, "max_iter": 1000},
    "piqp": {},
    "highs": {"time_limit": TIME_LIMIT_S},
    "daqp": {},
    "qpalm": {"eps_abs": 1e-5, "eps_rel": 0.0, "max_time": TIME_LIMIT_S},
    "qpoases": {"time_limit": TIME_LIMIT_S},
    "scs": {"eps_abs": 1e-5, "eps_rel": 0.0, "time_limit_secs": TIME_LIMIT_S},
}
DENSE_ONLY = {"daqp", "quadprog", "qpoases", "cvxopt"}
#: solvers whose qpsolvers interface uses ``initvals`` (qpsolvers 4.x; clarabel, piqp and highs ignore it)
WARM_CAPABLE = {"osqp", "proxqp", "qpalm", "daqp", "scs", "qpoases", "gurobi", "mosek", "cvxopt"}


def available_solvers() -> list[str]:
    import qpsolvers

    return sorted(qpsolvers.available_solvers)


def primal_residual_rows(A: sp.csc_matrix, l: np.ndarray, u: np.ndarray, z: np.ndarray) -> float:
    """Largest violation of ``l <= A z <= u`` (absolute, inf-norm; 0 when all rows hold)."""
    Az = A @ z
    with np.errstate(invalid="ignore"):
        v = np.maximum(np.nan_to_num(l - Az, nan=0.0, neginf=0.0), np.nan_to_num(Az - u, nan=0.0, neginf=0.0))
    return float(max(v.max(initial=0.0), 0.0))


def _dense(problem):
    from qpsolvers import Problem

    d = lambda M: None if M is None else (M.toarray() if sp.issparse(M) else M)  # noqa: E731
    return Problem(d(problem.P), problem.q, d(problem.G), problem.h, d(problem.A), problem.b, problem.lb, problem.ub)


def _finite(x) -> bool:
    return x is not None and np.all(np.isfinite(x))


def solve_one(sp_, solver: str, warm: bool, problem=None) -> dict:
    """One solve of a :class:`sim.bench_suite.StoredProblem`; the per-solve record."""
    from qpsolvers import solve_problem

    rec = {"solver": solver, "warm_start": warm, "class": sp_.cls, "step": sp_.step, "file": sp_.path.name}
    if solver == "osqp-native":
        return {**rec, **_solve_native(sp_, warm)}
    problem = problem if problem is not None else sp_.qpsolvers_problem()
    if solver in DENSE_ONLY:
        problem = _dense(problem)
    kw = dict(SOLVER_SETTINGS.get(solver, {}))
    init = sp_.z_warm if warm else None
    err = None
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        t0 = time.perf_counter()
        try:
            sol = solve_problem(problem, solver, initvals=init, **kw)
        except Exception as exc:  # noqa: BLE001 - a solver failure is a result
            sol, err = None, f"{type(exc).__name__}: {exc}"
        ms = 1e3 * (time.perf_counter() - t0)
    rec["ms"] = ms
    x = None if sol is None else sol.x
    if not _finite(x) or np.shape(x) != (sp_.q.size,):
        rec.update(found=False, primal=float("nan"), dual=float("nan"), gap=float("nan"), iterations=None,
                   status=err or "no solution", success=False)
        return rec
    prim = primal_residual_rows(sp_.A, sp_.l, sp_.u, x)
    try:
        dual = float(sol.dual_residual())
    except Exception:  # noqa: BLE001 - duals missing or malformed
        dual = float("nan")
    try:
        gap = abs(float(sol.duality_gap()))
    except Exception:  # noqa: BLE001
        gap = float("nan")
    rec.update(found=bool(sol.found), primal=prim, dual=dual, gap=gap, iterations=_iterations(sol),
               status="found" if sol.found else "not found", objective=float(0.5 * x @ (problem.P @ x) + problem.q @ x))
    rec["success"] = bool(ms <= 1e3 * TIME_LIMIT_S and prim <= TOL["primal"] and dual <= TOL["dual"] and gap <= TOL["gap"])
    return rec


def _iterations(sol):
    ex = getattr(sol, "extras", None) or {}
    info = ex.get("info")
    for obj, key in ((info, "iter"), (info, "iter_count"), (ex, "iterations"), (ex, "iter")):
        v = getattr(obj, key, None) if obj is not None and not isinstance(obj, dict) else (obj or {}).get(key)
        if v is not None:
            try:
                return int(v)
            except (TypeError, ValueError):
                pass
    res = ex.get("results")  # proxqp
    if res is not None and hasattr(res, "info"):
        return int(getattr(res.info, "iter", 0) or getattr(res.info, "iter_ext", 0))
    return None


def native_settings() -> dict:
    from qpmpc.mpc import MPCSettings
    from qpmpc.solvers import DEFAULT_OSQP_SETTINGS

    st = MPCSettings()
    return {**DEFAULT_OSQP_SETTINGS, "rho": st.osqp_rho, "max_iter": st.max_iter}


def _solve_native(sp_, warm: bool, settings: dict | None = None) -> dict:
    import osqp

    s = settings or native_settings()
    l = np.maximum(sp_.l, -osqp.constant("OSQP_INFTY"))
    u = np.minimum(sp_.u, osqp.constant("OSQP_INFTY"))
    solver = osqp.OSQP()
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        t0 = time.perf_counter()
        solver.setup(sp_.P_upper, sp_.q, sp_.A, l, u, **s)
        t1 = time.perf_counter()
        if warm and sp_.z_warm is not None:
            solver.warm_start(x=sp_.z_warm, y=sp_.y_warm)
        res = solver.solve(raise_error=False)
        t2 = time.perf_counter()
    x, y = res.x, res.y
    out = {"ms": 1e3 * (t2 - t0), "solve_only_ms": 1e3 * (t2 - t1), "iterations": int(res.info.iter),
           "status": str(res.info.status)}
    if not _finite(x):
        out.update(found=False, primal=float("nan"), dual=float("nan"), gap=float("nan"), success=False)
        return out
    P = (sp_.P_upper + sp.triu(sp_.P_upper, k=1).T).tocsc()
    prim = primal_residual_rows(sp_.A, sp_.l, sp_.u, x)
    dual = float(np.abs(P @ x + sp_.q + sp_.A.T @ y).max()) if _finite(y) else float("nan")
    # OSQP's duality gap: x'Px + q'x + sum of the support function of [l, u] at y
    yl = np.where(y < 0, y * np.where(np.isfinite(sp_.l), sp_.l, 0.0), 0.0)
    yu = np.where(y > 0, y * np.where(np.isfinite(sp_.u), sp_.u, 0.0), 0.0)
    gap = float(abs(x @ (P @ x) + sp_.q @ x + yl.sum() + yu.sum())) if _finite(y) else float("nan")
    out.update(found=int(res.info.status_val) == 1, primal=prim, dual=dual, gap=gap,
               objective=float(0.5 * x @ (P @ x) + sp_.q @ x))
    out["success"] = bool(out["ms"] <= 1e3 * TIME_LIMIT_S and prim <= TOL["primal"] and dual <= TOL["dual"] and gap <= TOL["gap"])
    return out


def shifted_geometric_mean(ms, shift: float = SHIFT_MS) -> float:
    a = np.asarray(ms, dtype=float)
    return float(np.exp(np.mean(np.log(a + shift))) - shift) if a.size else float("nan")


def _p(a, q):
    a = np.asarray([v for v in a if v is not None and math.isfinite(v)], dtype=float)
    return float(np.percentile(a, q)) if a.size else None


def aggregate(solves: list[dict]) -> list[dict]:
    """One row per (solver, warm_start, class), plus ``class = "all"`` per (solver, warm_start)."""
    rows = []
    keys = list(dict.fromkeys((s["solver"], s["warm_start"]) for s in solves))
    classes = list(dict.fromkeys(s["class"] for s in solves))
    for solver, warm in keys:
        for cls in classes + ["all"]:
            grp = [s for s in solves if s["solver"] == solver and s["warm_start"] == warm and (cls == "all" or s["class"] == cls)]
            if not grp:
                continue
            ok = [s["success"] for s in grp]
            t_gm = [s["ms"] if s["success"] else 1e3 * TIME_LIMIT_S for s in grp]
            ms = [s["ms"] for s in grp]
            its = [s.get("iterations") for s in grp]
            row = {
                "solver": solver, "class": cls, "problems": len(grp), "success_rate": float(np.mean(ok)),
                "shifted_gm_ms": shifted_geometric_mean(t_gm), "p50_ms": _p(ms, 50), "p99_ms": _p(ms, 99), "max_ms": max(ms),
                "iters_p50": _p(its, 50), "warm_start": warm,
                "settings": native_settings() if solver == "osqp-native" else SOLVER_SETTINGS.get(solver, {}),
                "iters_p99": _p(its, 99), "iters_max": max((i for i in its if i is not None), default=None),
                "primal_residual_p50": _p([s["primal"] for s in grp], 50), "primal_residual_max": _p([s["primal"] for s in grp], 100),
                "dual_residual_p50": _p([s["dual"] for s in grp], 50), "dual_residual_max": _p([s["dual"] for s in grp], 100),
                "duality_gap_p50": _p([s["gap"] for s in grp], 50), "duality_gap_max": _p([s["gap"] for s in grp], 100),
                "solver_found_rate": float(np.mean([bool(s.get("found")) for s in grp])),
                "within_12.5ms_rate": float(np.mean([s["success"] and s["ms"] <= 12.5 for s in grp])),
                "within_100ms_rate": float(np.mean([s["success"] and s["ms"] <= 100.0 for s in grp])),
                "time_limit_s": TIME_LIMIT_S, "tolerances": dict(TOL), "shift_ms": SHIFT_MS,
            }
            rows.append(row)
    return rows


def run_solvers(problems: list, solvers: list[str], *, log=print) -> list[dict]:
    """Every solver (cold, and warm where it can) on every problem; the per-solve records."""
    solves = []
    for solver in solvers:
        t0 = time.perf_counter()
        n_before = len(solves)
        warm_modes = (False, True) if (solver in WARM_CAPABLE or solver == "osqp-native") else (False,)
        for p in problems:
            prob = p.qpsolvers_problem() if solver != "osqp-native" else None
            for warm in warm_modes:
                if warm and p.z_warm is None:
                    continue  # the flight's first QP had no warm start: only its cold solve counts
                solves.append(solve_one(p, solver, warm, prob))
        done = solves[n_before:]
        log(f"  {solver:<12} {len(done):4d} solves in {time.perf_counter() - t0:6.1f} s, "
            f"success {np.mean([s['success'] for s in done]) if done else float('nan'):.3f}")
    return solves


def _f(v, nd=2):
    if v is None:
        return "-"
    if isinstance(v, float):
        return "nan" if not math.isfinite(v) else (f"{v:.{nd}e}" if (v != 0 and abs(v) < 1e-2) else f"{v:.{nd}f}")
    return str(v)


def solvers_markdown(rows: list[dict], header: dict) -> str:
    lines = ["# qpmpc bench --suite: QP solvers on the recorded problems", "",
             f"Command: `{header.get('command')}`  ", f"Started {header.get('started_utc')}; problems from `{header.get('problems_from')}`.  ",
             "Machine: " + ", ".join(f"{k}={v}" for k, v in header.get("machine", {}).items()), "",
             f"Success = returned within {TIME_LIMIT_S:g} s a finite x with primal residual <= {TOL['primal']:g} "
             f"(the problem's own rows l <= Az <= u, checked by us), dual residual <= {TOL['dual']:g} and duality gap "
             f"<= {TOL['gap']:g} (qpsolvers' residuals of the solver's duals); the solver's status is not used. "
             f"Shifted geometric mean: shift {SHIFT_MS:g} ms, failures at the time limit. Times are wall time around "
             "the solver call (setup included). Warm = started from the controller's own warm start of that step "
             "(primal through qpsolvers; primal and dual for osqp-native).", ""]
    classes = list(dict.fromkeys(r["class"] for r in rows if r["class"] != "all")) + ["all"]
    configs = list(dict.fromkeys((r["solver"], r["warm_start"]) for r in rows))
    by = {(r["solver"], r["warm_start"], r["class"]): r for r in rows}
    lines += ["## Success rate / shifted geometric mean [ms], per class", "",
              "| solver | warm | " + " | ".join(classes) + " |", "|---|---|" + "---|" * len(classes)]
    for s, w in configs:
        cells = []
        for c in classes:
            r = by.get((s, w, c))
            cells.append("-" if r is None else f"{r['success_rate']:.2f} / {_f(r['shifted_gm_ms'], 1)}")
        lines.append(f"| {s} | {'warm' if w else 'cold'} | " + " | ".join(cells) + " |")
    lines += ["", "## All problems", "",
              "| solver | warm | problems | success | shifted GM ms | p50 ms | p99 ms | max ms | iters p50 | iters max | "
              "primal res p50 | dual res p50 | gap p50 | within 12.5 ms | within 100 ms |",
              "|---|---|---|---|---|---|---|---|---|---|---|---|---|---|---|"]
    for s, w in configs:
        r = by.get((s, w, "all"))
        if r is None:
            continue
        lines.append(f"| {s} | {'warm' if w else 'cold'} | {r['problems']} | {r['success_rate']:.3f} | {_f(r['shifted_gm_ms'])} | "
                     f"{_f(r['p50_ms'])} | {_f(r['p99_ms'])} | {_f(r['max_ms'])} | {_f(r['iters_p50'], 0)} | {_f(r['iters_max'])} | "
                     f"{_f(r['primal_residual_p50'])} | {_f(r['dual_residual_p50'])} | {_f(r['duality_gap_p50'])} | "
                     f"{r['within_12.5ms_rate']:.3f} | {r['within_100ms_rate']:.3f} |")
    lines += ["", "Settings: " + json.dumps({s: (native_settings() if s == "osqp-native" else SOLVER_SETTINGS.get(s, {}))
                                                for s, _ in configs}, default=str), ""]
    return "\n".join(lines)


def write_solver_outputs(rows: list[dict], solves: list[dict], out: Path, header: dict) -> None:
    out.mkdir(parents=True, exist_ok=True)
    with open(out / "solvers.json", "w") as f:
        json.dump([{**r, "run": header} for r in rows], f, indent=1, default=str)
    with open(out / "solves.json", "w") as f:
        json.dump({"run": header, "solves": solves}, f, default=str)
    (out / "solvers.md").write_text(solvers_markdown(rows, header))
