"""``qpmpc bench``: wall time of one controller step against the horizon (see ../shared/CONTRACT.md).

For every horizon and solver the reference mission is flown closed-loop with the controller's
own RK4 model as the plant (no MuJoCo: deterministic, and the plant costs nothing), first
``WARMUP_STEPS`` steps untimed, then ``--steps`` timed steps. Every step is timed from outside
(``perf_counter`` around ``controller.step``) and its :class:`qpmpc.plan.StepInfo` split is kept
(linearize, build, solve). Per configuration one row of medians and 99th percentiles.

A second configuration, ``corridor-8-keepouts`` (:func:`corridor_mission`), measures the
issue's target "horizon 20, up to 8 keep-outs in reach, tube on" honestly: a straight route lined
with small spheres so that at least 8 keep-out ellipsoids are within ``keepout_reach`` of the
predicted positions on every timed step (their true distance is computed, outside the timed
region, and reported as ``n_keepouts_in_reach_p50`` / ``_min``).

The bench checks the runs it times: ``converged`` is the fraction of timed steps whose QP was
SOLVED (after the controller's re-checks); a configuration below 1.0 is flagged in the table.

Output: ``DIR/bench.json`` (a list of rows, the contract keys first), ``DIR/bench.md`` (the same
as a table, the machine, the ratios ``step_ms_p50(h) / step_ms_p50(h0)`` with ``h0`` the smallest
horizon, 10 by default). Exit status 0 (2 for bad options or an invalid mission).
"""

from __future__ import annotations

import gc
import importlib
import importlib.util
import json
import math
import os
import platform
import sys
import time
from pathlib import Path

import numpy as np

from qpmpc import Body, Ellipsoid, InspectionPoint, Limits, Mission, Mode, Sphere, Station
from qpmpc.dynamics import Dynamics, RigidBodyModel
from qpmpc.geometry import nearest_boundary_points
from qpmpc.mpc import LingerMPC, MPCSettings
from qpmpc.plan import SolveStatus

REPO = Path(__file__).resolve().parents[1]
DEFAULT_MISSION = "missions/gateway.yaml"
WARMUP_STEPS = 20
RATE_HZ = 10.0
CORRIDOR_CONFIG = "corridor-8-keepouts"
CORRIDOR_HORIZON = 20

CONTRACT_KEYS = ("horizon", "solver", "n_keepouts", "step_ms_p50", "step_ms_p99", "solve_ms_p50", "steps")


# --------------------------------------------------------------------------------------------
# missions
# --------------------------------------------------------------------------------------------
def resolve_mission_path(arg: str | None) -> tuple[Path | None, str]:
    """The mission file to fly: ``arg`` (or the default) relative to the cwd, then to the repo.

    Returns ``(path, label)``; ``path`` is None when the *default* file is nowhere to be found (the
    caller falls back to the built-in reference mission). An explicit ``arg`` that does not exist
    is returned as given, so the loader reports it.
    """
    name = arg or DEFAULT_MISSION
    for cand in (Path(name), REPO / name):
        if cand.is_file():
            return cand, str(cand)
    if arg is None:
        return None, "builtin:gateway-inspection"
    return Path(name), name


def load_bench_mission(arg: str | None) -> tuple[Mission, str]:
    """The mission (``sim.files.load_mission``) and a label; raises ``sim.files.InputError``."""
    from .files import load_mission
    from .table import REFERENCE_ROUTE  # when missions/gateway.yaml is nowhere: the packaged copy

    path, label = resolve_mission_path(arg)
    return load_mission(path if path is not None else REFERENCE_ROUTE), label


def corridor_mission(vehicle, *, length: float = 12.0, ring_spacing: float = 3.0, ring_radius: float = 1.7,
                     sphere_radius: float = 0.15, per_ring: int = 4) -> Mission:
    """A straight 3-point linger route lined with rings of small spheres (the 8-keep-out case).

    The route runs along +x from the origin; every ``ring_spacing`` metres ``per_ring`` sphere
    bodies sit ``ring_radius`` from the axis (rings rotated by half a step alternately). Each
    keep-out ellipsoid is the sphere grown by the vehicle radius and 0.05 m, so its surface is
    ``ring_radius - sphere_radius - vehicle.radius - 0.05`` from the axis (1.2 m with the
    defaults, outside the 1.0 m keep-in tube): the rows are in the QP but the route is free.
    With ``keepout_reach = 3`` m, 8 to 12 ellipsoids (2 or 3 rings) are within reach of any point of the route.
    """
    bodies = []
    grow = sphere_radius + vehicle.radius + 0.05
    xs = np.arange(-ring_spacing, length + 2 * ring_spacing, ring_spacing)
    for i, x in enumerate(xs):
        for j in range(per_ring):
            ang = 2 * np.pi * (j + 0.5 * (i % 2)) / per_ring
            c = np.array([x, ring_radius * np.cos(ang), ring_radius * np.sin(ang)])
            ident = np.array([0.0, 0.0, 0.0, 1.0])
            bodies.append(Body(f"s{i}_{j}", Sphere(sphere_radius), c, ident, Ellipsoid(c, np.full(3, grow), ident)))
    station = Station("corridor", tuple(bodies))
    q = np.array([0.0, 0.0, 0.0, 1.0])
    half = 0.5 * length
    # arrival times: ~0.2 m/s plus ramps; the schedule delays them if they are too short
    pts = (InspectionPoint(0.0, 0.0, [0.0, 0.0, 0.0], q, 1.0),
           InspectionPoint(half / 0.2 + 5.0, 2.0, [half, 0.0, 0.0], q, 1.0),
           InspectionPoint(2 * (half / 0.2 + 5.0) + 2.0, 2.0, [length, 0.0, 0.0], q, 1.0))
    return Mission("corridor-8-keepouts", Mode.LINGER, pts, station, vehicle, Limits(vehicle.v_max, vehicle.w_max))


def start_state(mission: Mission) -> np.ndarray:
    """At rest at the first inspection point with its attitude (the contract's start)."""
    p0 = mission.points[0]
    return np.r_[p0.r, p0.q, np.zeros(6)]


# --------------------------------------------------------------------------------------------
# closed loop with the model as the plant
# --------------------------------------------------------------------------------------------
def model_plant(mission: Mission, rate_hz: float = RATE_HZ) -> Dynamics:
    """The qpmpc RK4 model of the mission's vehicle, stepped once per control period."""
    return Dynamics(RigidBodyModel.from_vehicle(mission.vehicle), 1.0 / rate_hz)


def fly_model(controller, mission: Mission, n_steps: int, *, rate_hz: float = RATE_HZ, x0=None, t0: float = 0.0):
    """Closed loop ``controller -> RK4 model -> controller``; yields ``(t, x, out, step_ms)``.

    ``x`` is the measured state the step was given, ``out`` its :class:`ControlOutput` and
    ``step_ms`` the wall time of ``controller.step`` measured around the call.
    """
    plant = model_plant(mission, rate_hz)
    x = start_state(mission) if x0 is None else np.array(x0, dtype=float)
    dt = 1.0 / rate_hz
    for k in range(n_steps):
        t = t0 + k * dt
        tic = time.perf_counter()
        out = controller.step(x, t)
        ms = 1e3 * (time.perf_counter() - tic)
        yield t, x, out, ms
        x = plant.step(x, out.u)


def keepout_rows_in_use(controller) -> int:
    """Keep-out rows with a finite bound at the first stage of the QP just solved."""
    K = controller.settings.keepout_rows
    if K == 0:
        return 0
    r0 = controller.rows["ko"][0]
    return int(np.isfinite(controller.qp.l[r0:r0 + K]).sum())


def ellipsoids_in_reach(ellipsoids, positions: np.ndarray, reach: float) -> int:
    """How many ellipsoids are truly within ``reach`` [m] of any of ``positions`` (exact distance)."""
    E, M = len(ellipsoids), len(positions)
    if E == 0:
        return 0
    P = np.repeat(positions, E, axis=0)
    e = np.tile(np.arange(E), M)
    ps, _, inside = nearest_boundary_points(P, ellipsoids.centers[e], ellipsoids.rotations[e], ellipsoids.semi_axes[e])
    d = np.where(inside, 0.0, np.linalg.norm(P - ps, axis=1)).reshape(M, E).min(axis=0)
    return int(np.sum(d <= reach))


# --------------------------------------------------------------------------------------------
# monitor (optional: safety.monitor is someone else's module)
# --------------------------------------------------------------------------------------------
def monitor_factory():
    """``safety.monitor.Monitor`` if it can be imported, else None."""
    try:
        if importlib.util.find_spec("safety.monitor") is None:
            return None
        return importlib.import_module("safety.monitor").Monitor
    except Exception:  # noqa: BLE001 - a half-written module must not break the bench
        return None


def _make_monitor(Monitor, mission: Mission, rate_hz: float):
    keep_in = [(p.r, p.r_in) for p in mission.points]
    return Monitor(mission.station, mission.vehicle, 1.0 / rate_hz, keep_in=keep_in)


# --------------------------------------------------------------------------------------------
# one configuration
# --------------------------------------------------------------------------------------------
def _pct(a, q) -> float:
    a = np.asarray(a, dtype=float)
    a = a[np.isfinite(a)]
    return float(np.percentile(a, q)) if a.size else float("nan")


def _make_controller(mission: Mission, horizon: int, solver: str, rate_hz: float):
    if mission.mode is Mode.FLYBY:
        from qpmpc.flyby import FlybyMPC, FlybySettings

        return FlybyMPC(mission, rate_hz, FlybySettings(horizon=int(horizon), solver=solver))
    return LingerMPC(mission, rate_hz, MPCSettings(horizon=int(horizon), solver=solver))


def bench_config(mission: Mission, horizon: int, solver: str, steps: int, *, config: str = "reference",
                 warmup: int = WARMUP_STEPS, rate_hz: float = RATE_HZ, monitor_cls=None) -> dict:
    """Fly ``warmup + steps`` steps and return the row of this configuration."""
    ctrl = _make_controller(mission, horizon, solver, rate_hz)
    reach = ctrl.settings.keepout_reach
    monitor = None
    monitor_error = None
    if monitor_cls is not None:
        try:
            monitor = _make_monitor(monitor_cls, mission, rate_hz)
        except Exception as exc:  # noqa: BLE001
            monitor_error = f"{type(exc).__name__}: {exc}"
    rec = {k: [] for k in ("step", "solve", "lin", "build", "outside", "iters", "rows", "reach", "mon", "slack", "update", "python")}
    n_solved = 0
    saturated = 0
    fail0 = ctrl.qp_failures
    flown = []  # (t, x, plan, info, u_prev) of every step, replayed to the monitor afterwards
    u_prev = None
    gc.collect()
    # the controller alone in the loop with the plant: its own step time, caches as it leaves them
    for k, (t, x, out, ms) in enumerate(fly_model(ctrl, mission, warmup + steps, rate_hz=rate_hz)):
        info = out.info
        flown.append((t, x, out.plan, info, u_prev))
        u_prev = out.u
        if k < warmup:
            fail0 = ctrl.qp_failures  # failures of the untimed steps are not counted
            continue
        solve_ms = info.result.solve_ms
        rec["step"].append(ms)
        rec["solve"].append(solve_ms)
        rec["lin"].append(info.linearize_ms)
        rec["build"].append(info.build_ms)
        rec["outside"].append(ms - solve_ms)
        rec["update"].append(getattr(info, "qp_update_ms", 0.0))
        rec["python"].append(ms - solve_ms - getattr(info, "qp_update_ms", 0.0))
        rec["iters"].append(info.result.iterations)
        rec["rows"].append(keepout_rows_in_use(ctrl))
        rec["reach"].append(ellipsoids_in_reach(ctrl.ellipsoids, out.plan.positions[1:], reach))
        rec["slack"].append(max((v for g, v in info.slack.items() if g in ("box", "keep_out", "keep_in")), default=float("nan")))
        n_solved += info.result.status is SolveStatus.SOLVED
        saturated += bool(info.slack.get("keep_out_rows_saturated", False))
    # the monitor on the same steps (it only observes, so replaying the flight gives the same calls)
    mon_triggered = False
    if monitor is not None:
        for k, (t, x, plan, info, up) in enumerate(flown):
            try:
                tic = time.perf_counter()
                monitor.check(t, x, plan, info, up)
                mon_ms = 1e3 * (time.perf_counter() - tic)
                mon_triggered = mon_triggered or bool(getattr(monitor, "latched", False))
            except Exception as exc:  # noqa: BLE001
                monitor_error, monitor, mon_ms = f"{type(exc).__name__}: {exc}", None, float("nan")
            if k >= warmup:
                rec["mon"].append(mon_ms)
            if monitor is None:
                break
    # and the same flight once more with the monitor run between the controller's steps, as on
    # board: the step then starts with caches the monitor has used (reported separately)
    inter = []
    if monitor_cls is not None and monitor_error is None:
        ctrl2 = _make_controller(mission, horizon, solver, rate_hz)
        mon2 = _make_monitor(monitor_cls, mission, rate_hz)
        u_prev = None
        gc.collect()
        for k, (t, x, out, ms) in enumerate(fly_model(ctrl2, mission, warmup + steps, rate_hz=rate_hz)):
            try:
                mon2.check(t, x, out.plan, out.info, u_prev)
            except Exception:  # noqa: BLE001 - reported by the replay above
                break
            u_prev = out.u
            if k >= warmup:
                inter.append(ms)
    n = len(rec["step"])
    # n_keepouts: keep-out rows in the QP on the median step (median of the per-step counts)
    order = np.argsort(rec["step"])
    row = {
        "horizon": int(horizon),
        "solver": solver,
        "n_keepouts": int(np.median(rec["rows"])),
        "step_ms_p50": _pct(rec["step"], 50),
        "step_ms_p99": _pct(rec["step"], 99),
        "solve_ms_p50": _pct(rec["solve"], 50),
        "steps": n,
        "config": config,
        # the flight class of the suite (sim/bench_suite.py) this configuration is the start of
        "class": {"reference": "linger-nominal", CORRIDOR_CONFIG: CORRIDOR_CONFIG}.get(config, config),
        "mission": mission.name,
        "linearize_ms_p50": _pct(rec["lin"], 50),
        "build_ms_p50": _pct(rec["build"], 50),
        "outside_solve_ms_p50": _pct(rec["outside"], 50),
        "qp_update_ms_p50": _pct(rec["update"], 50),
        "outside_osqp_ms_p50": _pct(rec["python"], 50),
        "step_ms_max": float(np.max(rec["step"])),
        "iterations_p50": _pct(rec["iters"], 50),
        "qp_failures": int(ctrl.qp_failures - fail0),
        "converged": n_solved / n if n else 0.0,
        "n_keepouts_median_step": int(rec["rows"][order[n // 2]]),
        "n_keepouts_in_reach_p50": _pct(rec["reach"], 50),
        "n_keepouts_in_reach_min": int(np.min(rec["reach"])),
        "keepout_rows": int(ctrl.settings.keepout_rows),
        "keepout_rows_saturated_frac": saturated / n if n else 0.0,
        "tube": True,
        "tube_sides": int(ctrl.settings.tube_sides),
        "slack_max": float(np.nanmax(rec["slack"])) if n else float("nan"),
        "warmup_steps": int(warmup),
        "control_rate_hz": float(rate_hz),
        "n_var": int(ctrl.n_var),
        "n_con": int(ctrl.n_con),
        "nnz_A": int(ctrl.qp.A.nnz),
        "nnz_P": int(ctrl.qp.P.nnz),
    }
    if monitor_cls is not None:
        row["monitor_ms_p50"] = _pct(rec["mon"], 50) if rec["mon"] else None
        row["monitor_ms_p99"] = _pct(rec["mon"], 99) if rec["mon"] else None
        row["monitor_triggered"] = mon_triggered
        row["step_ms_p50_monitor_interleaved"] = _pct(inter, 50) if inter else None
        row["step_ms_p99_monitor_interleaved"] = _pct(inter, 99) if inter else None
        if monitor_error:
            row["monitor_error"] = monitor_error
    return row


# --------------------------------------------------------------------------------------------
# machine, ratios, output
# --------------------------------------------------------------------------------------------
def _version(mod: str) -> str | None:
    try:
        from importlib.metadata import version

        return version(mod)
    except Exception:  # noqa: BLE001
        try:
            return getattr(importlib.import_module(mod), "__version__", None)
        except Exception:  # noqa: BLE001
            return None


def cpu_model() -> str:
    """The CPU's model name (/proc/cpuinfo), or what the platform module says."""
    cpu = platform.processor() or ""
    try:
        with open("/proc/cpuinfo") as f:
            for line in f:
                if line.startswith("model name"):
                    return line.split(":", 1)[1].strip()
    except OSError:
        pass
    return cpu


def machine_info() -> dict:
    try:
        affinity = len(os.sched_getaffinity(0))
    except (AttributeError, OSError):
        affinity = None
    try:
        load = [round(v, 2) for v in os.getloadavg()]
    except (AttributeError, OSError):
        load = None
    return {
        "platform": platform.platform(), "machine": platform.machine(), "cpu": cpu_model(),
        "cpu_count": os.cpu_count(), "cpu_affinity": affinity, "loadavg": load,
        "python": platform.python_version(),
        "numpy": _version("numpy"), "scipy": _version("scipy"), "osqp": _version("osqp"),
        "clarabel": _version("clarabel"), "qpsolvers": _version("qpsolvers"),
    }


def add_ratios(rows: list[dict]) -> None:
    """``step_ratio`` = step_ms_p50(h) / step_ms_p50(h0) within each (config, solver), h0 smallest;
    ``step_ratio_per_h`` divides that by h / h0 (1.0 = exactly linear growth)."""
    groups: dict = {}
    for r in rows:
        groups.setdefault((r["config"], r["solver"]), []).append(r)
    for grp in groups.values():
        base = min(grp, key=lambda r: r["horizon"])
        for r in grp:
            r["ratio_base_horizon"] = base["horizon"]
            r["step_ratio"] = r["step_ms_p50"] / base["step_ms_p50"]
            r["step_ratio_per_h"] = r["step_ratio"] / (r["horizon"] / base["horizon"])


def _f(v, nd=2) -> str:
    if v is None:
        return "-"
    if isinstance(v, float):
        return "nan" if not math.isfinite(v) else f"{v:.{nd}f}"
    return str(v)


def table_markdown(rows: list[dict]) -> str:
    has_mon = any("monitor_ms_p50" in r for r in rows)
    head = ["config", "solver", "N", "keep-outs (rows / in reach)", "step p50 ms", "step p99 ms", "solve p50",
            "linearize p50", "build p50", "outside solve p50", "OSQP update p50", "outside OSQP p50", "iters p50", "converged", "failures", "ratio", "ratio / (h/h0)"]
    if has_mon:
        head += ["monitor p50 ms", "monitor p99 ms", "step p50 / p99 ms, monitor between steps"]
    lines = ["| " + " | ".join(head) + " |", "|" + "---|" * len(head)]
    for r in rows:
        conv = _f(r["converged"], 3) + ("" if r["converged"] == 1.0 else " **NOT CONVERGED**")
        cells = [r["config"], r["solver"], str(r["horizon"]), f"{r['n_keepouts']} / {_f(r['n_keepouts_in_reach_p50'], 0)}",
                 _f(r["step_ms_p50"]), _f(r["step_ms_p99"]), _f(r["solve_ms_p50"]), _f(r["linearize_ms_p50"]),
                 _f(r["build_ms_p50"]), _f(r["outside_solve_ms_p50"]), _f(r.get("qp_update_ms_p50")),
                 _f(r.get("outside_osqp_ms_p50")), _f(r["iterations_p50"], 0), conv,
                 str(r["qp_failures"]), _f(r.get("step_ratio")), _f(r.get("step_ratio_per_h"))]
        if has_mon:
            cells += [_f(r.get("monitor_ms_p50"), 3), _f(r.get("monitor_ms_p99"), 3),
                      f"{_f(r.get('step_ms_p50_monitor_interleaved'))} / {_f(r.get('step_ms_p99_monitor_interleaved'))}"]
        lines.append("| " + " | ".join(cells) + " |")
    return "\n".join(lines)


def write_outputs(rows: list[dict], machine: dict, out: Path, notes: list[str]) -> None:
    out.mkdir(parents=True, exist_ok=True)
    full = [{**r, "machine": machine} for r in rows]
    with open(out / "bench.json", "w") as f:
        json.dump(full, f, indent=2)
    md = ["# qpmpc bench", "",
          "Wall time of one controller step (`LingerMPC.step`), closed loop with the RK4 model as the plant, "
          f"{RATE_HZ:g} Hz, after {rows[0]['warmup_steps'] if rows else WARMUP_STEPS} untimed warm-up steps. "
          "`ratio` = step p50 / step p50 at the smallest horizon of the same config and solver; "
          "`ratio / (h/h0)` = 1 means linear growth, < 1 sub-linear. `keep-outs`: rows in the QP on the median "
          "step / ellipsoids truly within reach (median). `outside solve` = step minus backend solve; "
          "`OSQP update` = the backend's update() (OSQP copies the values, re-equilibrates and refactors its KKT matrix); "
          "`outside OSQP` = the controller's own Python work (step minus solve minus update). "
          "The controller is timed alone in the loop with the plant; the monitor is timed on a replay of the "
          "same steps, and the last column times the same flight flown again with the monitor run between "
          "the controller's steps (as on board: the step then starts with caches the monitor has used).", "",
          table_markdown(rows), "",
          "Machine: " + ", ".join(f"{k}={v}" for k, v in machine.items()), ""]
    md += [f"- {n}" for n in notes]
    (out / "bench.md").write_text("\n".join(md) + "\n")


def _parse_horizons(text: str, problems: list) -> list[int]:
    out = []
    for part in str(text).split(","):
        part = part.strip()
        if not part:
            continue
        try:
            h = int(part)
        except ValueError:
            problems.append(f"error: (command line): --horizons: '{part}' is not an integer")
            continue
        if not 2 <= h <= 400:
            problems.append(f"error: (command line): --horizons: {h} is outside [2, 400]")
            continue
        if h not in out:
            out.append(h)
    if not out and not problems:
        problems.append("error: (command line): --horizons: no horizon given")
    return out


def _parse_solvers(text: str, problems: list) -> list[str]:
    from qpmpc.solvers import BACKENDS

    out = []
    for part in str(text).split(","):
        part = part.strip().lower()
        if not part:
            continue
        if part not in BACKENDS:
            problems.append(f"error: (command line): --solvers: unknown solver '{part}' (expected {', '.join(sorted(BACKENDS))})")
            continue
        if part not in out:
            out.append(part)
    if not out and not problems:
        problems.append("error: (command line): --solvers: no solver given")
    return out


FLYBY_CONFIG = "reference-flyby"
FLYBY_HORIZON = 20


def run_bench(mission: Mission, horizons: list[int], solvers: list[str], steps: int, *, corridor: bool = True, flyby: bool = True,
              warmup: int = WARMUP_STEPS, log=print) -> list[dict]:
    """All rows: every (solver, horizon) on ``mission``, then the corridor row per solver."""
    mon = monitor_factory()
    rows = []
    for solver in solvers:
        for h in horizons:
            r = bench_config(mission, h, solver, steps, warmup=warmup, monitor_cls=mon)
            log(f"  {r['config']:<20} {solver:<8} N={h:<3} step p50 {r['step_ms_p50']:7.2f} ms  p99 {r['step_ms_p99']:7.2f} ms  "
                f"solve p50 {r['solve_ms_p50']:6.2f} ms  converged {r['converged']:.3f}")
            rows.append(r)
        if corridor:
            cm = corridor_mission(mission.vehicle)
            r = bench_config(cm, CORRIDOR_HORIZON, solver, steps, config=CORRIDOR_CONFIG, warmup=warmup, monitor_cls=mon)
            log(f"  {r['config']:<20} {solver:<8} N={CORRIDOR_HORIZON:<3} step p50 {r['step_ms_p50']:7.2f} ms  p99 {r['step_ms_p99']:7.2f} ms  "
                f"in reach >= {r['n_keepouts_in_reach_min']}  converged {r['converged']:.3f}")
            rows.append(r)
        if flyby:
            r = bench_config(mission.with_mode(Mode.FLYBY), FLYBY_HORIZON, solver, steps, config=FLYBY_CONFIG,
                             warmup=warmup, monitor_cls=mon)
            r["class"] = "flyby-nominal"
            log(f"  {r['config']:<20} {solver:<8} N={FLYBY_HORIZON:<3} step p50 {r['step_ms_p50']:7.2f} ms  p99 {r['step_ms_p99']:7.2f} ms  "
                f"solve p50 {r['solve_ms_p50']:6.2f} ms  converged {r['converged']:.3f}")
            rows.append(r)
    add_ratios(rows)
    for r in rows:  # flyby's step against linger's at the same horizon and solver (issue: within 1.3x)
        if r["config"] == FLYBY_CONFIG:
            lin = [q for q in rows if q["config"] == "reference" and q["solver"] == r["solver"] and q["horizon"] == r["horizon"]]
            if lin:
                r["step_ratio_to_linger"] = r["step_ms_p50"] / lin[0]["step_ms_p50"]
    return rows


def add_arguments(b) -> None:
    """Arguments of ``qpmpc bench``."""
    b.add_argument("--out", default=None, help="output folder (default runs/bench; with --from: that folder)")
    b.add_argument("--horizons", default="10,20,40,80")
    b.add_argument("--steps", type=int, default=200)
    b.add_argument("--mission", default=None)
    b.add_argument("--solvers", default="osqp")
    # the problem-set suite (sim/bench_suite.py, sim/bench_solvers.py, docs/bench.md)
    b.add_argument("--suite", action="store_true",
                   help="fly every class whole, record its QPs and run every available QP solver on them")
    b.add_argument("--suite-steps", dest="suite_steps", type=int, default=None,
                   help="QPs recorded per class, evenly spaced over the flight (default 16)")
    b.add_argument("--from", dest="from_dir", default=None,
                   help="with --suite: run the solvers on the problems stored in DIR (no flights)")
    b.add_argument("--max-time", dest="max_time", type=float, default=None,
                   help="with --suite: cap every flight at this many seconds (default: whole flights)")
    b.add_argument("--classes", default=None, help="with --suite: comma-separated classes (default all)")
    b.add_argument("--suite-solvers", dest="suite_solvers", default=None,
                   help="with --suite: comma-separated solvers (default every available one, and osqp-native)")
    b.add_argument("--suite-backend", dest="suite_backend", default=None,
                   help="with --suite: the controller's QP backend in the flights (osqp, piqp or clarabel; "
                        "default: each mission's own, i.e. its controller: {solver: ...} or osqp)")

def bench_main(args) -> int:
    from .files import InputError

    if getattr(args, "suite", False) or getattr(args, "from_dir", None) is not None:
        from .bench_suite import DEFAULT_SUITE_STEPS, suite_main

        if getattr(args, "suite_steps", None) is None:
            args.suite_steps = DEFAULT_SUITE_STEPS
        return suite_main(args)
    problems: list[str] = []
    suite_only = [f for f, v in (("--suite-steps", getattr(args, "suite_steps", None)), ("--max-time", getattr(args, "max_time", None)),
                                 ("--classes", getattr(args, "classes", None)), ("--suite-solvers", getattr(args, "suite_solvers", None)),
                                 ("--suite-backend", getattr(args, "suite_backend", None)))
                  if v is not None]
    for f in suite_only:
        problems.append(f"error: (command line): {f}: only with --suite")
    horizons = _parse_horizons(getattr(args, "horizons", "10,20,40,80"), problems)
    solvers = _parse_solvers(getattr(args, "solvers", "osqp"), problems)
    steps = getattr(args, "steps", 200)
    if not isinstance(steps, int) or steps < 1:
        problems.append(f"error: (command line): --steps: must be an integer >= 1, got {steps}")
    if problems:
        print("\n".join(problems), file=sys.stderr)
        return 2
    try:
        mission, label = load_bench_mission(getattr(args, "mission", None))
    except InputError as exc:
        print(exc.format(), file=sys.stderr)
        return 2
    if mission.mode is not Mode.LINGER:
        mission = mission.with_mode(Mode.LINGER)
    out = Path(getattr(args, "out", None) or "runs/bench")
    machine = machine_info()
    print(f"qpmpc bench: {label} ({len(mission.station.bodies)} bodies), horizons {horizons}, solvers {solvers}, "
          f"{steps} timed steps after {WARMUP_STEPS} warm-up, {machine['cpu_count']} CPUs")
    rows = run_bench(mission, horizons, solvers, steps)
    notes = []
    if monitor_factory() is None:
        notes.append("safety.monitor is not importable: monitor timing skipped")
    bad = [r for r in rows if r["converged"] < 1.0]
    for r in bad:
        notes.append(f"WARNING: {r['config']} {r['solver']} N={r['horizon']}: only {r['converged']:.3f} of the timed steps "
                     f"converged ({r['qp_failures']} QP failures): its times are not those of solved steps")
    for r in rows:
        if r["config"] == CORRIDOR_CONFIG and r["n_keepouts_in_reach_min"] < 8:
            notes.append(f"WARNING: {CORRIDOR_CONFIG}: only {r['n_keepouts_in_reach_min']} ellipsoids in reach on some step")
    write_outputs(rows, machine, out, notes)
    print()
    print(table_markdown(rows))
    print()
    for (cfg, solver) in dict.fromkeys((r["config"], r["solver"]) for r in rows):
        grp = [r for r in rows if r["config"] == cfg and r["solver"] == solver]
        if len(grp) > 1:
            print(f"ratios {cfg}/{solver}: " + ", ".join(
                f"N={r['horizon']}: {r['step_ratio']:.2f} (per h {r['step_ratio_per_h']:.2f})" for r in grp))
    for r in rows:
        if "step_ratio_to_linger" in r:
            print(f"flyby / linger step p50 at N={r['horizon']} ({r['solver']}): {r['step_ratio_to_linger']:.2f}")
    for n in notes:
        print(n)
    print(f"results in {out}/ (bench.json, bench.md)")
    return 0


main = bench_main
