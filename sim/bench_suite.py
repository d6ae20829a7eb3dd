"""``qpmpc bench --suite``, part 1: whole flights of every class, their QPs and their step times.

Every class (:data:`CLASSES`) is one whole flight, closed loop with the controller's own RK4
model as the plant (sim/bench.py's ``model_plant``), at 10 Hz, horizon 20. Thruster faults are a
model-plant fault implemented here (:class:`FaultyModelPlant`): from ``fail_at`` the failed
thrusters give 0 N (``off``) or their full ``f_max`` (``on``) whatever the command; the
controller is not told (its own health estimate may infer stuck-off thrusters, as in
``qpmpc run``). There is no runtime monitor in these flights, so a faulty flight is flown to its
end and every one of its QPs is a QP the controller really had to solve.

A flight ends when the mission is complete (every point passed in order, at rest within 0.1 m of
the last one and, in linger mode, its last linger done) or at its time limit (linger: the
schedule's end + 30 s; flyby: route length / (0.5 v_max) + 30 s; ``--max-time`` caps both).

Each class is flown twice, deterministically (no time limit in the solver, a fixed-step model):

1. **timed**: nothing but the controller and the plant; every step's wall time (``perf_counter``
   around ``controller.step``) and its split (linearize, build, OSQP ``update()``, OSQP
   ``solve()``, the rest = our own Python) is a sample (``steps.csv`` / ``steps.parquet``);
2. **recorded**: the same flight with ``controller.record_qp`` set on the chosen steps only: the
   QP of ``--suite-steps`` steps, evenly spaced over the flight (step indices
   ``round(linspace(0, S - 1, K))`` of the S steps flown) is written as a problem file. The
   second flight must repeat the first (same steps, same OSQP iteration counts on the recorded
   steps); a difference is reported in the manifest (``replay_mismatch``).

Problem files (``DIR/problems/<class>/<class>-s<step>.npz``): see :func:`osqp_to_qpsolvers` for
the conversion and docs/bench.md for the keys. ``qpsolvers.Problem.load(path)`` reads them.
"""

from __future__ import annotations

import csv
import gc
import json
import math
import time
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
import scipy.sparse as sp

from qpmpc import Mission, Mode
from qpmpc.settings import SOLVERS

from .bench import (
    DEFAULT_MISSION,
    RATE_HZ,
    REPO,
    corridor_mission,
    keepout_rows_in_use,
    load_bench_mission,
    model_plant,
    start_state,
)

SUITE_HORIZON = 20
DEFAULT_SUITE_STEPS = 16
BUDGET_MS = (12.5, 100.0)  # the paper's >80 Hz controller, and our 10 Hz control period


@dataclass(frozen=True)
class FlightClass:
    """One class of the problem set: a mission, a mode and a fault."""

    name: str
    mission: str  # a mission file relative to the repository, "corridor" (sim.bench.corridor_mission) or "corridor-binding"
    mode: str
    fail: tuple[int, ...] = ()
    fail_kind: str = "off"
    fail_at: float = 0.0
    description: str = ""
    #: controller settings of the class, as (name, value) pairs (a ``--suite-backend`` or other
    #: override of the whole run wins over them)
    settings: tuple = ()


CLASSES: tuple[FlightClass, ...] = (
    FlightClass("linger-nominal", "missions/gateway.yaml", "linger", description="reference route, linger, no fault"),
    FlightClass("flyby-nominal", "missions/gateway.yaml", "flyby", description="reference route, flyby, no fault"),
    FlightClass("flyby-1-off", "missions/gateway.yaml", "flyby", (0,), "off",
                description="flyby, thruster 0 stuck off from t = 0 (the table's flyby-1-failure)"),
    FlightClass("flyby-4-off", "missions/gateway.yaml", "flyby", (0, 2, 7, 9), "off",
                description="flyby, thrusters 0, 2, 7, 9 stuck off from t = 0 (the table's flyby-4-failures)"),
    FlightClass("flyby-1-on", "missions/gateway.yaml", "flyby", (0,), "on",
                description="flyby, thruster 0 stuck on (full thrust) from t = 0"),
    FlightClass("corridor-8-keepouts", "corridor", "linger",
                description="straight 12 m route lined with small spheres: 8 keep-out rows in the QP at every stage"),
    FlightClass("corridor-8-binding", "corridor-binding", "linger",
                description="the same corridor shifted 1.35 m sideways: every other ring's keep-out cuts 0.25 m into the "
                            "straight route, tracked as it is (reference_clearance 0), so the plan bends round it "
                            "with keep-out rows active",
                settings=(("reference_clearance", 0.0),)),
    FlightClass("corridor-8-bent", "corridor-binding", "linger",
                description="the binding corridor with the controller's default reference, bent round the keep-outs "
                            "(MPCSettings.reference_clearance): the same route, keep-out rows in reach but hardly "
                            "binding"),
    FlightClass("corridor-8-flyby", "corridor-binding", "flyby",
                description="the binding corridor flown in flyby mode, its path bent round the keep-outs "
                            "(MPCSettings.reference_clearance; on the straight path the plan stops dead before "
                            "the first keep-out)"),
    FlightClass("outpost-linger", "missions/outpost.yaml", "linger",
                description="a different station (missions/outpost-station.yaml), linger, no fault"),
    FlightClass("small-vehicle-linger", "missions/gateway-small-vehicle.yaml", "linger",
                description="reference route flown by the 4 kg vehicle of missions/small-inspector.yaml, linger"),
)
CLASS_NAMES = tuple(c.name for c in CLASSES)


# --------------------------------------------------------------------------------------------
# missions and the faulty model plant
# --------------------------------------------------------------------------------------------
def class_mission(fc: FlightClass) -> Mission:
    """The mission of a class, in the class's mode (raises ``sim.files.InputError``)."""
    if fc.mission in ("corridor", "corridor-binding"):
        from .files import load_vehicle

        m = corridor_mission(load_vehicle("default"))
        if fc.mission == "corridor-binding":
            m = binding_corridor_mission(m)
    else:
        # the working folder's missions/ first, then the checkout beside the package (as
        # `qpmpc bench --mission`); the reference route falls back to the packaged copy. It read
        # REPO / mission only, which a plain pip install does not have: the suite stopped at once
        m, _ = load_bench_mission(None if fc.mission == DEFAULT_MISSION else fc.mission)
    return m if m.mode.value == fc.mode else m.with_mode(fc.mode)


def binding_corridor_mission(corridor: Mission, offset: float = 1.35) -> Mission:
    """``corridor`` (sim.bench.corridor_mission) with every body moved ``offset`` [m] along -y.

    With the defaults (rings of radius 1.7 m, keep-out radius 0.5 m, margin 0.1 m) the spheres at
    +y of every other ring then sit 0.35 m from the straight route: their keep-outs cut 0.25 m
    into it, and the plan has to bend round them (inside the 1 m keep-in tube), keep-out rows
    active; the route's points stay clear of every keep-out.
    """
    from qpmpc import Body, Ellipsoid, Station

    shift = np.array([0.0, -float(offset), 0.0])
    bodies = tuple(Body(b.name, b.shape, b.center + shift, b.q,
                        Ellipsoid(b.keep_out.center + shift, b.keep_out.semi_axes, b.keep_out.q))
                   for b in corridor.station.bodies)
    return Mission("corridor-8-binding", corridor.mode, corridor.points, Station("corridor-binding", bodies),
                   corridor.vehicle, corridor.limits)


class FaultyModelPlant:
    """The controller's RK4 model as the plant, with stuck-off / stuck-on thrusters from ``fail_at``."""

    def __init__(self, mission: Mission, rate_hz: float, fail=(), kind: str = "off", fail_at: float = 0.0):
        if kind not in ("off", "on"):
            raise ValueError(f"fail_kind must be 'off' or 'on', got {kind!r}")
        n = mission.vehicle.n_thrusters
        bad = [i for i in fail if not 0 <= int(i) < n]
        if bad:
            raise ValueError(f"thrusters {bad} do not exist (the vehicle has {n})")
        self.dyn = model_plant(mission, rate_hz)
        self.f_max = np.asarray(mission.vehicle.f_max, dtype=float)
        self.fail = np.array(sorted(set(int(i) for i in fail)), dtype=int)
        self.kind = kind
        self.fail_at = float(fail_at)

    def applied(self, u: np.ndarray, t: float) -> np.ndarray:
        u = np.clip(np.asarray(u, dtype=float), 0.0, self.f_max)
        if self.fail.size and t >= self.fail_at - 1e-12:
            u = u.copy()
            u[self.fail] = 0.0 if self.kind == "off" else self.f_max[self.fail]
        return u

    def step(self, x: np.ndarray, u: np.ndarray, t: float) -> np.ndarray:
        return self.dyn.step(x, self.applied(u, t))


def make_suite_controller(mission: Mission, horizon: int = SUITE_HORIZON, rate_hz: float = RATE_HZ, **overrides):
    if mission.solver is not None:  # the mission file's controller: {solver: ...}; an override wins
        overrides.setdefault("solver", mission.solver)
    if mission.mode is Mode.FLYBY:
        from qpmpc.flyby import FlybyMPC, FlybySettings

        return FlybyMPC(mission, rate_hz, FlybySettings(horizon=int(horizon), **overrides))
    from qpmpc.mpc import LingerMPC, MPCSettings

    return LingerMPC(mission, rate_hz, MPCSettings(horizon=int(horizon), **overrides))


def flight_time_limit(mission: Mission, controller, max_time: float | None) -> float:
    if mission.mode is Mode.LINGER:
        limit = float(controller.schedule.t_end + 30.0)
    else:
        limit = float(mission.route_length / (0.5 * mission.limits.v_max) + 30.0)
    return min(limit, float(max_time)) if max_time is not None else limit


class _Completion:
    """The contract's completion rule (as sim/flight.py applies it), step by step."""

    def __init__(self, mission: Mission, controller):
        self.P = mission.positions
        self.r_in = np.array([p.r_in for p in mission.points])
        self.passed = 1
        self.done_at = None
        self.linger_end = float(controller.schedule.t_end) if mission.mode is Mode.LINGER else None

    def update(self, t: float, x: np.ndarray) -> bool:
        """True when the flight is over (complete and, in linger, its last linger done)."""
        P = self.P
        while self.passed < len(P) and np.linalg.norm(x[0:3] - P[self.passed]) <= min(0.25, self.r_in[self.passed]):
            self.passed += 1
        if self.done_at is None and self.passed == len(P) and np.linalg.norm(x[7:10]) < 0.01 \
                and np.linalg.norm(x[0:3] - P[-1]) <= 0.1:
            self.done_at = t
        return self.done_at is not None and (self.linger_end is None or t >= self.linger_end)


# --------------------------------------------------------------------------------------------
# one flight
# --------------------------------------------------------------------------------------------
SAMPLE_COLUMNS = ("class", "step", "t", "step_ms", "step_cpu_ms", "linearize_ms", "build_ms", "qp_update_ms", "solve_ms", "python_ms",
                  "iterations", "status", "keepout_rows", "slack_max", "believed_failed", "recorded")


@dataclass
class Flight:
    """What one timed flight gave: per-step samples and its outcome."""

    cls: FlightClass
    mission: Mission
    samples: list = field(default_factory=list)  # dicts with SAMPLE_COLUMNS
    completed: bool = False
    sim_time_s: float = 0.0
    wall_s: float = 0.0
    qp_failures: int = 0
    max_iter: int = 0
    n_var: int = 0
    n_con: int = 0
    solver: str = "osqp"  #: the controller's QP backend


def fly_class(fc: FlightClass, *, max_time: float | None = None, rate_hz: float = RATE_HZ, horizon: int = SUITE_HORIZON,
              record_steps=None, on_record=None, mission: Mission | None = None, overrides: dict | None = None,
              fly_on: bool = False) -> Flight:
    """Fly one class closed loop. With ``record_steps`` (a set of step indices) the controller's
    ``record_qp`` hook is set on those steps only and ``on_record(step, QPRecord)`` gets each QP;
    the flight stops after the last of them unless ``fly_on``. Samples of recorded steps carry
    ``recorded = True`` (the hook's copies are inside their step time)."""
    mission = mission or class_mission(fc)
    ctrl = make_suite_controller(mission, horizon, rate_hz, **{**dict(fc.settings), **(overrides or {})})
    plant = FaultyModelPlant(mission, rate_hz, fc.fail, fc.fail_kind, fc.fail_at)
    done = _Completion(mission, ctrl)
    limit = flight_time_limit(mission, ctrl, max_time)
    dt = 1.0 / rate_hz
    n_steps = int(math.ceil(limit / dt - 1e-9)) + 1
    fl = Flight(fc, mission, n_var=int(ctrl.n_var), n_con=int(ctrl.n_con), max_iter=int(ctrl.settings.max_iter),
                solver=str(ctrl.backend.name))
    x = start_state(mission)
    last = max(record_steps) if record_steps else None
    gc.collect()
    wall0 = time.perf_counter()
    for k in range(n_steps):
        t = k * dt
        hook = None
        if record_steps is not None:
            if k > last and not fly_on:
                break
            if k in record_steps:
                hook = (lambda rec, k=k: on_record(k, rec))
            ctrl.record_qp = hook
        c0 = time.thread_time()
        tic = time.perf_counter()
        out = ctrl.step(x, t)
        ms = 1e3 * (time.perf_counter() - tic)
        cpu_ms = 1e3 * (time.thread_time() - c0)
        info = out.info
        res = info.result
        upd = float(getattr(info, "qp_update_ms", 0.0))
        slack = [v for g, v in info.slack.items() if g in ("box", "keep_out", "keep_in")]
        fl.samples.append({
            "class": fc.name, "step": k, "t": round(t, 6), "step_ms": ms, "step_cpu_ms": cpu_ms, "linearize_ms": float(info.linearize_ms),
            "build_ms": float(info.build_ms), "qp_update_ms": upd, "solve_ms": float(res.solve_ms),
            "python_ms": ms - float(res.solve_ms) - upd, "iterations": int(res.iterations), "status": res.status.value,
            "keepout_rows": keepout_rows_in_use(ctrl), "slack_max": max(slack) if slack else float("nan"),
            "believed_failed": " ".join(str(int(i)) for i in getattr(info, "believed_failed", ()) or ()),
            "recorded": hook is not None,
        })
        x = plant.step(x, out.u, t)
        if not np.all(np.isfinite(x)):
            break
        if done.update(t, x):
            fl.completed = True
            break
    fl.wall_s = time.perf_counter() - wall0
    fl.sim_time_s = len(fl.samples) * dt
    fl.qp_failures = int(ctrl.qp_failures)
    return fl


def flight_steps(mission: Mission, max_time: float | None = None, rate_hz: float = RATE_HZ,
                 horizon: int = SUITE_HORIZON) -> int:
    """The number of steps of a flight that runs to its time limit."""
    ctrl = make_suite_controller(mission, horizon, rate_hz)
    return math.ceil(flight_time_limit(mission, ctrl, max_time) / (1.0 / rate_hz) - 1e-9) + 1


def chosen_steps(n_steps: int, k: int) -> list[int]:
    """``k`` step indices evenly spaced over ``n_steps`` steps (first and last included)."""
    if n_steps <= 0 or k <= 0:
        return []
    return sorted(set(int(round(v)) for v in np.linspace(0, n_steps - 1, min(k, n_steps))))


# --------------------------------------------------------------------------------------------
# problem files
# --------------------------------------------------------------------------------------------
def osqp_to_qpsolvers(P_upper: sp.csc_matrix, q: np.ndarray, A: sp.csc_matrix, l: np.ndarray, u: np.ndarray):
    """``min 1/2 z'Pz + q'z s.t. l <= Az <= u`` (OSQP's form) as qpsolvers' ``(P, q, G, h, A, b, lb, ub)``.

    The conversion, row by row of the OSQP form (entries that are stored but zero are ignored
    for the classification only; no value is changed):

    * ``P`` = the upper triangle plus its strict part transposed (full symmetric);
    * a row with both bounds infinite (a reserved row not in use this step) is dropped;
    * a row with one non-zero ``a`` on variable ``j``: ``l/a <= z_j <= u/a`` (bounds swapped when
      ``a < 0``), intersected into ``lb`` / ``ub`` (unbounded variables get -inf / +inf);
    * a row with ``l == u`` (finite): an equality row of ``A z = b``;
    * any other row: ``a z <= u`` as a row of ``G z <= h`` if ``u`` is finite and ``-a z <= -l``
      if ``l`` is finite;
    * a row with no non-zero entry is dropped if ``l <= 0 <= u`` (else kept as ``G`` rows, so
      the problem stays infeasible as it was).

    Returns the tuple and a dict of row counts.
    """
    P_upper = sp.csc_matrix(P_upper)
    Pf = (P_upper + sp.triu(P_upper, k=1).T).tocsc()
    Ar = sp.csr_matrix(A)
    n = Ar.shape[1]
    Az = Ar.copy()
    Az.eliminate_zeros()
    nnz = np.diff(Az.indptr)
    fl, fu = np.isfinite(l), np.isfinite(u)
    free = ~fl & ~fu
    empty = (nnz == 0) & ~free
    keep_empty = empty & ((fl & (l > 0)) | (fu & (u < 0)))
    single = (nnz == 1) & ~free
    lb = np.full(n, -np.inf)
    ub = np.full(n, np.inf)
    for r in np.nonzero(single)[0]:
        j = Az.indices[Az.indptr[r]]
        a = Az.data[Az.indptr[r]]
        lo, hi = (l[r] / a, u[r] / a) if a > 0 else (u[r] / a, l[r] / a)
        lb[j] = max(lb[j], lo)
        ub[j] = min(ub[j], hi)
    rest = ~free & ~single & (~empty | keep_empty)
    eq = rest & fl & fu & (l == u)
    ineq = rest & ~eq
    up = ineq & fu
    lo_ = ineq & fl
    G = sp.vstack([Ar[up], -Ar[lo_]]).tocsc()
    h = np.concatenate([u[up], -l[lo_]])
    Aeq = Ar[eq].tocsc()
    b = l[eq].copy()
    counts = {"rows": int(A.shape[0]), "dropped_free": int(free.sum()), "bounds_from_rows": int(single.sum()),
              "equalities": int(eq.sum()), "inequality_rows": int(G.shape[0]),
              "dropped_empty": int((empty & ~keep_empty).sum())}
    return (Pf, np.asarray(q, float), G, h, Aeq, b, lb, ub), counts


def _csc_arrays(prefix: str, M) -> dict:
    M = sp.csc_matrix(M)
    return {f"{prefix}_data": M.data, f"{prefix}_indices": M.indices.astype(np.int32),
            f"{prefix}_indptr": M.indptr.astype(np.int32), f"{prefix}_shape": np.array(M.shape, dtype=np.int64)}


def csc_from(npz, prefix: str) -> sp.csc_matrix:
    return sp.csc_matrix((npz[f"{prefix}_data"], npz[f"{prefix}_indices"], npz[f"{prefix}_indptr"]),
                         shape=tuple(int(v) for v in npz[f"{prefix}_shape"]))


def save_problem(path: Path, rec) -> dict:
    """Write one recorded QP (a :class:`qpmpc.qp.QPRecord`); returns its manifest fields."""
    (P, q, G, h, A, b, lb, ub), counts = osqp_to_qpsolvers(rec.P, rec.q, rec.A, rec.l, rec.u)
    n = P.shape[0]
    arrays = {
        # qpsolvers.Problem.load() reads these (dense, as qpsolvers' own Problem.save writes them)
        "P": P.toarray(), "q": q, "G": G.toarray(), "h": h, "A": A.toarray(), "b": b, "lb": lb, "ub": ub,
        # the raw OSQP form, exactly as the controller's backend saw it (P upper triangle)
        **_csc_arrays("osqp_P", rec.P), **_csc_arrays("osqp_A", rec.A), "osqp_l": rec.l, "osqp_u": rec.u,
        # the warm start the controller gave the backend and the backend's answer (empty = none)
        "z_warm": np.zeros(0) if rec.z_warm is None else rec.z_warm,
        "y_warm": np.zeros(0) if rec.y_warm is None else rec.y_warm,
        "z": np.zeros(0) if rec.z is None else rec.z, "y": np.zeros(0) if rec.y is None else rec.y,
        "t": np.array(rec.t), "iterations": np.array(rec.iterations), "status": np.array(rec.status),
    }
    path.parent.mkdir(parents=True, exist_ok=True)
    np.savez_compressed(path, **arrays)
    return {"t": float(rec.t), "n": int(n), "m": int(rec.A.shape[0]), "nnz": int(rec.A.nnz + rec.P.nnz),
            "nnz_A": int(rec.A.nnz), "nnz_P": int(rec.P.nnz), "n_eq": int(A.shape[0]), "n_ineq": int(G.shape[0]),
            "warm": rec.z_warm is not None, "osqp_iterations": int(rec.iterations), "osqp_status": rec.status,
            "conversion": counts}


@dataclass
class StoredProblem:
    """One problem file read back: the raw OSQP form and the qpsolvers form (sparse)."""

    path: Path
    cls: str
    step: int
    P_upper: sp.csc_matrix
    q: np.ndarray
    A: sp.csc_matrix
    l: np.ndarray
    u: np.ndarray
    z_warm: np.ndarray | None
    y_warm: np.ndarray | None
    z_ctrl: np.ndarray | None
    osqp_iterations: int

    def qpsolvers_problem(self):
        from qpsolvers import Problem

        (P, q, G, h, A, b, lb, ub), _ = osqp_to_qpsolvers(self.P_upper, self.q, self.A, self.l, self.u)
        return Problem(P, q, G if G.shape[0] else None, h if G.shape[0] else None,
                       A if A.shape[0] else None, b if A.shape[0] else None, lb, ub)


def load_problem(path: Path, cls: str = "", step: int = -1) -> StoredProblem:
    with np.load(path, allow_pickle=False) as f:
        def opt(k):
            v = f[k]
            return v if v.size else None
        return StoredProblem(Path(path), cls, step, csc_from(f, "osqp_P"), f["q"], csc_from(f, "osqp_A"), f["osqp_l"],
                             f["osqp_u"], opt("z_warm"), opt("y_warm"), opt("z"), int(f["iterations"]))


# --------------------------------------------------------------------------------------------
# the closed-loop rows, samples and figure
# --------------------------------------------------------------------------------------------
def _pct(a, q) -> float:
    a = np.asarray(a, dtype=float)
    a = a[np.isfinite(a)]
    return float(np.percentile(a, q)) if a.size else float("nan")


def flight_row(fl: Flight, horizon: int) -> dict:
    """The flight's bench.json row: times over the steps not recorded (a recorded step's time
    includes the hook's copies), everything else over every step."""
    s = fl.samples
    timed = [r for r in s if not r.get("recorded")]
    col = {k: np.array([r[k] for r in timed], dtype=float) for k in
           ("step_ms", "step_cpu_ms", "linearize_ms", "build_ms", "qp_update_ms", "solve_ms", "python_ms")}
    col.update({k: np.array([r[k] for r in s], dtype=float) for k in ("iterations", "keepout_rows")})
    status = [r["status"] for r in s]
    n = len(s)
    st = col["step_ms"]
    row = {
        "horizon": int(horizon), "solver": fl.solver, "n_keepouts": int(np.median(col["keepout_rows"])) if n else 0,
        "step_ms_p50": _pct(st, 50), "step_ms_p99": _pct(st, 99), "solve_ms_p50": _pct(col["solve_ms"], 50), "steps": n,
        "timed_steps": len(timed),
        "class": fl.cls.name, "step_ms_max": float(np.max(st)) if st.size else float("nan"),
        "config": "suite", "mission": fl.mission.name, "mode": fl.mission.mode.value,
        "fail": list(fl.cls.fail), "fail_kind": fl.cls.fail_kind if fl.cls.fail else None,
        "class_settings": dict(fl.cls.settings),
        "completed": fl.completed, "sim_time_s": fl.sim_time_s, "wall_s": fl.wall_s,
        "realtime_factor": fl.sim_time_s / fl.wall_s if fl.wall_s > 0 else float("nan"),
        "step_cpu_ms_p50": _pct(col["step_cpu_ms"], 50), "step_cpu_ms_p99": _pct(col["step_cpu_ms"], 99),
        "step_cpu_ms_max": float(np.max(col["step_cpu_ms"])) if st.size else float("nan"),
        "solve_ms_p99": _pct(col["solve_ms"], 99), "solve_ms_max": float(np.max(col["solve_ms"])) if st.size else float("nan"),
        "linearize_ms_p50": _pct(col["linearize_ms"], 50), "build_ms_p50": _pct(col["build_ms"], 50),
        "qp_update_ms_p50": _pct(col["qp_update_ms"], 50), "python_ms_p50": _pct(col["python_ms"], 50),
        "outside_osqp_ms_p50": _pct(col["python_ms"], 50),
        "outside_solve_ms_p50": _pct(st - col["solve_ms"], 50),
        "iterations_p50": _pct(col["iterations"], 50), "iterations_p99": _pct(col["iterations"], 99),
        "iterations_max": int(np.max(col["iterations"])) if n else 0,
        "iteration_budget": fl.max_iter, "steps_at_iteration_budget": int(np.sum(col["iterations"] >= fl.max_iter)),
        "qp_failures": fl.qp_failures, "converged": (sum(x == "solved" for x in status) / n) if n else 0.0,
        "steps_over_12.5ms": int(np.sum(st > BUDGET_MS[0])), "steps_over_100ms": int(np.sum(st > BUDGET_MS[1])),
        "n_var": fl.n_var, "n_con": fl.n_con, "control_rate_hz": RATE_HZ,
    }
    return row


def write_samples(flights: list[Flight], out: Path, header: dict) -> list[str]:
    """``steps.csv`` (a ``#`` comment line with the run's record, then the header) and ``steps.parquet``."""
    rows = [r for fl in flights for r in fl.samples]
    written = []
    with open(out / "steps.csv", "w", newline="") as f:
        f.write("# " + json.dumps(header, sort_keys=True) + "\n")
        w = csv.DictWriter(f, fieldnames=list(SAMPLE_COLUMNS))
        w.writeheader()
        for r in rows:
            w.writerow(r)
    written.append("steps.csv")
    try:
        import pyarrow as pa
        import pyarrow.parquet as pq
    except ImportError:
        return written
    table = pa.table({k: [r[k] for r in rows] for k in SAMPLE_COLUMNS})
    table = table.replace_schema_metadata({"qpmpc": json.dumps(header, sort_keys=True)})
    pq.write_table(table, out / "steps.parquet")
    written.append("steps.parquet")
    return written


def plot_step_cdf(flights: list[Flight], path: Path, header: dict) -> bool:
    """Cumulative distribution of the step time per class, the 12.5 ms and 100 ms budgets marked."""
    try:
        import matplotlib

        matplotlib.use("Agg")
        import matplotlib.pyplot as plt
    except ImportError:
        return False
    fig, axes = plt.subplots(1, 2, figsize=(12, 5), dpi=110, sharey=True)
    for ax, key, what in zip(axes, ("step_ms", "step_cpu_ms"),
                             ("wall time", "CPU time of the thread (robust to other load)"), strict=True):
        for fl in flights:
            st = np.sort([r[key] for r in fl.samples])
            if st.size:
                ax.step(st, np.arange(1, st.size + 1) / st.size, where="post", label=f"{fl.cls.name} ({st.size})")
        for b, lab in zip(BUDGET_MS, ("12.5 ms (80 Hz)", "100 ms (10 Hz period)"), strict=True):
            ax.axvline(b, color="k", ls="--" if b < 50 else ":", lw=1)
            ax.text(b, 0.02, " " + lab, rotation=90, va="bottom", fontsize=8)
        ax.set_xscale("log")
        ax.set_xlabel(f"controller step, {what} [ms] (log)")
        ax.set_ylim(0, 1.0)
        ax.grid(True, which="both", alpha=0.3)
    axes[0].set_ylabel("fraction of steps")
    axes[0].legend(fontsize=7, loc="lower right")
    m = header.get("machine", {})
    fig.suptitle(f"qpmpc bench --suite: step time per class, horizon {header.get('horizon')}; "
                 f"{m.get('cpu', '')}, {m.get('cpu_count')} CPUs, load {m.get('loadavg')}, {header.get('started_utc', '')}",
                 fontsize=8)
    fig.tight_layout()
    fig.savefig(path)
    plt.close(fig)
    return True


# --------------------------------------------------------------------------------------------
# the run record and the command
# --------------------------------------------------------------------------------------------
def run_header(argv_command: str, **extra) -> dict:
    """Machine, versions, load average, the command line and the time: carried by every output."""
    import datetime
    import subprocess

    from .bench import _version, machine_info

    m = machine_info()
    for mod in ("qpsolvers", "osqp", "clarabel", "proxsuite", "piqp", "highspy", "daqp", "qpalm", "pyarrow", "matplotlib"):
        m[mod] = _version(mod)
    try:
        commit = subprocess.run(["git", "-C", str(REPO), "rev-parse", "--short", "HEAD"], capture_output=True, text=True,
                                timeout=5).stdout.strip() or None
        dirty = subprocess.run(["git", "-C", str(REPO), "status", "--porcelain", "--untracked-files=no", "--", "qpmpc", "sim",
                                "safety"], capture_output=True, text=True, timeout=5).stdout.split("\n")
        dirty = [ln[3:] for ln in dirty if ln.strip()]
    except (OSError, subprocess.SubprocessError):
        commit, dirty = None, None
    return {"command": argv_command, "machine": m, "git_commit": commit, "git_modified": dirty,
            "started_utc": datetime.datetime.now(datetime.timezone.utc).strftime("%Y-%m-%dT%H:%M:%SZ"), **extra}


def _command_line(args) -> str:
    import shlex
    import sys

    argv = getattr(args, "_argv", None) or sys.argv[1:]
    return "qpmpc " + " ".join(shlex.quote(a) for a in argv) if argv else "qpmpc bench --suite"


def parse_classes(text: str | None, problems: list) -> list[FlightClass]:
    if not text:
        return list(CLASSES)
    out = []
    for part in str(text).split(","):
        part = part.strip()
        if not part:
            continue
        found = [c for c in CLASSES if c.name == part]
        if not found:
            problems.append(f"error: (command line): --classes: unknown class '{part}' (expected {', '.join(CLASS_NAMES)})")
        elif found[0] not in out:
            out.append(found[0])
    if not out and not problems:
        problems.append("error: (command line): --classes: no class given")
    return out


def parse_suite_solvers(text: str | None, problems: list) -> list[str]:
    from .bench_solvers import available_solvers

    avail = available_solvers() + ["osqp-native"]
    if not text or text == "all":
        return avail
    out = []
    for part in str(text).split(","):
        part = part.strip().lower()
        if not part:
            continue
        if part not in avail:
            problems.append(f"error: (command line): --suite-solvers: solver '{part}' is not available here "
                            f"(available: {', '.join(avail)})")
        elif part not in out:
            out.append(part)
    return out


def record_suite(classes: list[FlightClass], out: Path, k_steps: int, header: dict, *, max_time: float | None = None,
                 log=print, overrides: dict | None = None) -> tuple[list[Flight], list[dict], list[dict]]:
    """Fly every class (``overrides``: MPCSettings overrides of every flight, e.g. the backend);
    write the problems and their manifest.

    The first flight records the steps evenly spaced over the longest flight possible (to its time
    limit). If it ran to that limit, those are the steps wanted and it is the only flight (the
    recorded steps are left out of its time statistics). If it ended earlier (completed), a second,
    identical flight records the steps evenly spaced over the steps actually flown, and its
    iteration counts there are compared with the first flight's."""
    flights, rows, entries = [], [], []
    pdir = out / "problems"
    for fc in classes:
        mission = class_mission(fc)
        n_max = flight_steps(mission, max_time)
        got: dict[int, object] = {}
        fl = fly_class(fc, max_time=max_time, mission=mission, record_steps=set(chosen_steps(n_max, k_steps)),
                       on_record=got.__setitem__, fly_on=True, overrides=overrides)
        steps = chosen_steps(len(fl.samples), k_steps)
        mismatch = []
        if len(fl.samples) < n_max:
            got = {}
            fl2 = fly_class(fc, max_time=max_time, mission=mission, record_steps=set(steps), on_record=got.__setitem__,
                            overrides=overrides)
            mismatch = [k for k in steps if k >= len(fl2.samples) or fl2.samples[k]["iterations"] != fl.samples[k]["iterations"]]
        for k in steps:
            if k not in got:
                continue
            rel = Path(fc.name) / f"{fc.name}-s{k:05d}.npz"
            meta = save_problem(pdir / rel, got[k])
            entries.append({"class": fc.name, "mission": mission.name, "class_settings": dict(fc.settings),
                            "file": str(rel), "step": int(k), **meta,
                            "replay_iterations_match": k not in mismatch})
        row = flight_row(fl, SUITE_HORIZON)
        row["problems_recorded"] = len(got)
        row["replay_mismatch_steps"] = mismatch
        rows.append(row)
        flights.append(fl)
        log(f"  {fc.name:<22} {row['steps']:5d} steps ({'completed' if fl.completed else 'time limit'}) in {fl.wall_s:6.1f} s: "
            f"step p50 {row['step_ms_p50']:6.2f} p99 {row['step_ms_p99']:7.2f} max {row['step_ms_max']:7.2f} ms, "
            f"iters p50 {row['iterations_p50']:.0f} p99 {row['iterations_p99']:.0f} max {row['iterations_max']}, "
            f"{len(got)} QPs recorded")
    manifest = {"run": header, "suite_steps": k_steps,
                "subsampling": "per class, the QPs of steps round(linspace(0, S - 1, K)) of the S steps flown "
                               "(K = --suite-steps); a flight that completed before its time limit is flown a "
                               "second time, identically, to record them",
                "conversion": "see sim.bench_suite.osqp_to_qpsolvers and docs/bench.md",
                "problems": entries}
    pdir.mkdir(parents=True, exist_ok=True)
    (pdir / "manifest.json").write_text(json.dumps(manifest, indent=1, default=str))
    return flights, rows, entries


def load_manifest(folder: Path) -> tuple[dict, list[StoredProblem]]:
    """``folder`` is a suite output (with ``problems/manifest.json``) or its ``problems`` folder."""
    folder = Path(folder)
    pdir = folder / "problems" if (folder / "problems" / "manifest.json").is_file() else folder
    man = json.loads((pdir / "manifest.json").read_text())
    probs = [load_problem(pdir / e["file"], e["class"], int(e["step"])) for e in man["problems"]]
    return man, probs


def suite_markdown(rows: list[dict], header: dict) -> str:
    head = ["class", "mission", "steps", "completed", "step p50", "p99", "max", "> 12.5 ms", "CPU p50", "CPU p99", "solve p50", "solve p99",
            "linearize p50", "build p50", "OSQP update p50", "own Python p50", "iters p50", "p99", "max", "at budget",
            "QP failures", "x real time"]
    cap = header.get("max_time_s")
    lines = ["# qpmpc bench --suite: the closed loop " + (f"over the first {cap:g} s of every flight" if cap else "over whole flights"), "",
             f"Command: `{header['command']}`  ", f"Started {header['started_utc']}, commit {header.get('git_commit')}.  ",
             "Machine: " + ", ".join(f"{k}={v}" for k, v in header["machine"].items()), "",
             f"Horizon {SUITE_HORIZON}, {RATE_HZ:g} Hz, RK4 model as the plant, OSQP. Times in ms (wall time of "
             "`controller.step`, every step of the flight; `CPU` = the thread's CPU time of the step, which other "
             "processes on the machine do not inflate). `own Python` = step - OSQP solve - OSQP update. Figures "
             "are comparable only within one run (docs/bench.md).", "",
             "| " + " | ".join(head) + " |", "|" + "---|" * len(head)]
    f = lambda v, nd=2: "nan" if v is None or (isinstance(v, float) and not math.isfinite(v)) else (f"{v:.{nd}f}" if isinstance(v, float) else str(v))  # noqa: E731
    for r in rows:
        lines.append("| " + " | ".join([r["class"], r["mission"], str(r["steps"]), str(r["completed"]), f(r["step_ms_p50"]),
                                        f(r["step_ms_p99"]), f(r["step_ms_max"]), str(r["steps_over_12.5ms"]),
                                        f(r["step_cpu_ms_p50"]), f(r["step_cpu_ms_p99"]), f(r["solve_ms_p50"]),
                                        f(r["solve_ms_p99"]), f(r["linearize_ms_p50"]), f(r["build_ms_p50"]),
                                        f(r["qp_update_ms_p50"]), f(r["python_ms_p50"]), f(r["iterations_p50"], 0),
                                        f(r["iterations_p99"], 0), str(r["iterations_max"]), str(r["steps_at_iteration_budget"]),
                                        str(r["qp_failures"]), f(r["realtime_factor"], 1)]) + " |")
    return "\n".join(lines) + "\n"


def suite_main(args) -> int:
    """``qpmpc bench --suite [--from DIR]``."""
    import sys

    from .bench_solvers import aggregate, run_solvers, write_solver_outputs
    from .files import InputError

    problems: list[str] = []
    k_steps = getattr(args, "suite_steps", DEFAULT_SUITE_STEPS)
    if not isinstance(k_steps, int) or k_steps < 1:
        problems.append(f"error: (command line): --suite-steps: must be an integer >= 1, got {k_steps}")
    max_time = getattr(args, "max_time", None)
    if max_time is not None and not (isinstance(max_time, (int, float)) and math.isfinite(max_time) and max_time > 0):
        problems.append(f"error: (command line): --max-time: must be a number > 0 [s], got {max_time}")
    classes = parse_classes(getattr(args, "classes", None), problems)
    solvers = parse_suite_solvers(getattr(args, "suite_solvers", None), problems)
    src = getattr(args, "from_dir", None)
    backend = getattr(args, "suite_backend", None)
    if backend is not None and backend not in SOLVERS:
        problems.append(f"error: (command line): --suite-backend: expected one of {', '.join(SOLVERS)}, got {backend!r}")
    elif backend is not None and src is not None:
        problems.append("error: (command line): --suite-backend: not with --from (no flights)")
    if src is not None and not (Path(src) / "problems" / "manifest.json").is_file() and not (Path(src) / "manifest.json").is_file():
        problems.append(f"error: {src}: --from: no problems/manifest.json there (a `qpmpc bench --suite` output folder)")
    if problems:
        print("\n".join(problems), file=sys.stderr)
        return 2
    out = Path(getattr(args, "out", None) or (src if src is not None else "runs/bench"))
    t_start = time.perf_counter()
    header = run_header(_command_line(args), horizon=SUITE_HORIZON, control_rate_hz=RATE_HZ, max_time_s=max_time,
                        controller_backend=backend or "the mission's (osqp unless its file says otherwise)")
    if src is None:
        print(f"qpmpc bench --suite: {len(classes)} classes, " + (f"flights capped at {max_time:g} s" if max_time else "whole flights") + ", "
              f"{k_steps} QPs per class; solvers {', '.join(solvers)}; out {out}/")
        out.mkdir(parents=True, exist_ok=True)
        try:
            flights, rows, _ = record_suite(classes, out, k_steps, header, max_time=max_time,
                                            overrides={"solver": backend} if backend else None)
        except InputError as exc:
            print(exc.format(), file=sys.stderr)
            return 2
        header_loop = {**header, "flights_wall_s": round(time.perf_counter() - t_start, 1)}
        full = [{**r, "machine": header["machine"], "run": header_loop} for r in rows]
        (out / "bench.json").write_text(json.dumps(full, indent=2, default=str))
        (out / "bench.md").write_text(suite_markdown(rows, header_loop))
        write_samples(flights, out, header_loop)
        plot_step_cdf(flights, out / "step_cdf.png", header_loop)
        src_dir = out
    else:
        src_dir = Path(src)
    man, probs = load_manifest(src_dir)
    header["problems_from"] = str(src_dir)
    header["problems_recorded_by"] = man.get("run", {}).get("command")
    print(f"solvers on {len(probs)} stored problems from {src_dir}/problems:")
    solves = run_solvers(probs, solvers)
    rows_s = aggregate(solves)
    header["wall_s"] = round(time.perf_counter() - t_start, 1)
    try:
        import os

        header["loadavg_end"] = [round(v, 2) for v in os.getloadavg()]
    except OSError:
        pass
    write_solver_outputs(rows_s, solves, out, header)
    print()
    print("\n".join(l for l in (out / "solvers.md").read_text().splitlines() if l.startswith("|"))[:6000])
    print(f"results in {out}/ ({'bench.json, bench.md, steps.csv, steps.parquet, step_cdf.png, problems/, ' if src is None else ''}"
          f"solvers.json, solvers.md, solves.json); {header['wall_s']:.0f} s")
    return 0
