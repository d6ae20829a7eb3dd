"""The closed loop: plant -> monitor -> controller (or fallback) -> plant, with logs and outputs.

One control step (period ``1 / rate``):

1. ``x = plant.state()`` (contract conventions);
2. unless the monitor has latched: ``out = controller.step(x, t)`` (timed: this is ``step_ms``);
3. the monitor checks the measured state, the new plan and the solve record; on a trigger it
   latches and the stop-and-hold fallback's command replaces the MPC's *this same step*;
4. ``plant.apply(u); plant.advance()``; one row of ``trajectory.csv``.

The run ends at mission completion, at ``max_time``, or once a latched hold has kept the vehicle
at rest for ``HOLD_END_S``.
"""

from __future__ import annotations

import csv
import json
import math
import sys
import time
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from qpmpc.mission import Mission, Mode
from qpmpc.mpc import LingerMPC, MPCSettings

from . import metrics
from .plant import FaultSpec, Plant

HOLD_END_S = 20.0  #: a latched hold at rest this long ends the run [s]


@dataclass
class FlightConfig:
    """Options of one flight (the ``qpmpc run`` flags)."""

    mode: str | None = None
    fail: tuple[int, ...] = ()
    fail_at: float = 0.0
    fail_kind: str = "off"
    monitor: bool = True
    seed: int = 0
    max_time: float | None = None
    rate_hz: float = 10.0
    horizon: int | None = None
    progress: bool = False
    tell_controller: bool = False  # the paper's failures are unknown to the controller
    # the monitor's wall-clock deadline check makes a flight depend on the host's load; off by
    # default in simulation (the MPC's iteration budget is the deterministic deadline)
    wall_clock_deadline: bool = False
    mpc_overrides: dict = field(default_factory=dict)


@dataclass
class FlightResult:
    summary: dict
    columns: list
    rows: list
    events: list


def make_controller(mission: Mission, cfg: FlightConfig):
    st = dict(cfg.mpc_overrides)
    if cfg.horizon is not None:
        st["horizon"] = cfg.horizon
    if mission.mode is Mode.LINGER:
        return LingerMPC(mission, cfg.rate_hz, MPCSettings(**st))
    from qpmpc.flyby import FlybyMPC, FlybySettings

    return FlybyMPC(mission, cfg.rate_hz, FlybySettings(**st))


def make_monitor(mission: Mission, cfg: FlightConfig):
    if not cfg.monitor:
        return None
    from safety.monitor import Monitor

    keep_in = [(p.r, p.r_in) for p in mission.points]
    return Monitor(mission.station, mission.vehicle, 1.0 / cfg.rate_hz, keep_in=keep_in,
                   check_deadline=cfg.wall_clock_deadline)


def default_max_time(mission: Mission, controller) -> float:
    if mission.mode is Mode.LINGER:
        return float(controller.schedule.t_end + 60.0)
    return float(mission.route_length / (0.5 * mission.limits.v_max) + 60.0)


class _Progress:
    def __init__(self, enabled: bool, total: float, label: str):
        self.enabled = enabled and sys.stderr.isatty()
        self.total = total
        self.label = label
        self.last = 0.0

    def update(self, t: float, extra: str = ""):
        if not self.enabled:
            return
        now = time.monotonic()
        if now - self.last < 0.2:
            return
        self.last = now
        frac = min(t / self.total, 1.0) if self.total > 0 else 1.0
        bar = "#" * int(30 * frac)
        sys.stderr.write(f"\r{self.label} [{bar:<30}] {t:6.1f}/{self.total:.0f} s {extra}   ")
        sys.stderr.flush()

    def close(self):
        if self.enabled:
            sys.stderr.write("\n")


def fly(mission: Mission, cfg: FlightConfig) -> FlightResult:
    """Fly ``mission`` closed-loop in the MuJoCo plant and measure it."""
    if cfg.mode:
        mission = mission.with_mode(cfg.mode)
    veh = mission.vehicle
    n = veh.n_thrusters
    controller = make_controller(mission, cfg)
    faults = ()
    if cfg.fail:
        faults = (FaultSpec(tuple(cfg.fail), cfg.fail_at, cfg.fail_kind),)
    plant = Plant(veh, mission.station, control_rate_hz=cfg.rate_hz, faults=faults, seed=cfg.seed)
    p0 = mission.points[0]
    x0 = np.r_[p0.r, p0.q, np.zeros(6)]
    plant.reset(x0)
    monitor = make_monitor(mission, cfg)
    max_time = cfg.max_time if cfg.max_time is not None else default_max_time(mission, controller)
    dt = 1.0 / cfg.rate_hz
    n_steps = int(math.ceil(max_time / dt - 1e-9))
    cols = ["t", "x", "y", "z", "qx", "qy", "qz", "qw", "vx", "vy", "vz", "wx", "wy", "wz"] + [f"f{i}" for i in range(n)] + \
           ["clearance", "lateral_dev", "state", "qp_status", "step_ms"]
    rows, times, states = [], [], []
    step_ms = []
    progress = _Progress(cfg.progress, max_time, f"{mission.name} ({mission.mode.value})")
    u_prev = None
    plan = None
    info = None
    held_since = None
    trig = None
    P = mission.positions
    radii = np.array([pt.r_in for pt in mission.points])
    summ_pass = 1
    completed_at = None
    for k in range(n_steps + 1):
        t = plant.t
        x = plant.state()
        latched = monitor is not None and monitor.latched
        state_label = "hold" if latched else "nominal"
        qp_status = ""
        ms = float("nan")
        if not latched:
            tic = time.perf_counter()
            out = controller.step(x, t)
            ms = 1e3 * (time.perf_counter() - tic)
            step_ms.append(ms)
            u, plan, info = out.u, out.plan, out.info
            qp_status = info.result.status.value
            if info.used_previous_plan:
                state_label = "degraded"
        if monitor is not None:
            verdict = monitor.check(t, x, None if latched else plan, None if latched else info, u_prev)
            if monitor.latched:
                if not latched:
                    trig = (t, verdict)
                u = monitor.command(x)
                state_label = monitor.state
        u = np.asarray(u, dtype=float)
        # the log row: state at t, the thrust applied over [t, t + dt)
        plant.apply(u)
        plant.advance()
        applied = plant.mean_forces
        sent = plant.command  # what the vehicle's computer sent (after sanitizing), not what a faulty thruster gave
        pos = x[None, 0:3]
        clr = float(metrics.sphere_clearance(mission, pos)[0])
        lat = float(metrics.polyline_distance(P, radii, pos)[0][0])
        rows.append([t, *x.tolist(), *applied.tolist(), clr, lat, state_label, qp_status, ms])
        times.append(t)
        states.append(x)
        u_prev = sent
        progress.update(t, state_label)
        # completion and end conditions
        while summ_pass < len(P) and np.linalg.norm(x[0:3] - P[summ_pass]) <= min(0.25, radii[summ_pass]):
            summ_pass += 1
        speed = float(np.linalg.norm(x[7:10]))
        if completed_at is None and summ_pass == len(P) and speed < 0.01 and np.linalg.norm(x[0:3] - P[-1]) <= 0.1:
            completed_at = t
        # linger mode keeps holding the last point for its t_l (the hold is part of the mission)
        if completed_at is not None and (mission.mode is not Mode.LINGER or t >= controller.schedule.t_end):
            break
        if monitor is not None and monitor.latched:
            if speed < 0.01 and monitor.state == "hold":
                held_since = t if held_since is None else held_since
                if t - held_since >= HOLD_END_S:
                    break
            else:
                held_since = None
    progress.close()
    times = np.array(times)
    states = np.array(states)
    s = metrics.summarize(mission, times, states)
    t_end = completed_at if completed_at is not None else float(times[-1])
    upto = times <= t_end + 1e-9
    clear = np.array([r[cols.index("clearance")] for r in rows])
    ko = metrics.keepout_depth(mission, states[:, 0:3])
    arr = np.array(step_ms) if step_ms else np.array([np.nan])
    summary = {
        "mission": mission.name,
        "mode": mission.mode.value,
        "completed": completed_at is not None,
        "collided": bool(np.any(clear <= 0.0)),
        "inspect_time_s": float(t_end),
        "lateral_dev_mean_m": float(np.mean(s["lateral"][upto])),
        "lateral_dev_max_m": float(np.max(s["lateral"][upto])),
        "impulse_Ns": float(plant.impulse_Ns),
        "propellant_kg": float(plant.propellant_kg),
        "min_clearance_m": float(np.min(clear)),
        "keepout_violation_m": float(np.max(ko)),
        "keepin_violation_m": float(np.max(s["keepin_excess"])),
        "speed_max_mps": float(np.max(s["speed"])),
        "control_rate_hz": float(cfg.rate_hz),
        "step_ms": {"p50": float(np.nanpercentile(arr, 50)), "p99": float(np.nanpercentile(arr, 99)), "max": float(np.nanmax(arr))},
        "qp_failures": int(controller.qp_failures),
        "qp_inexact_used": int(getattr(controller, "qp_inexact", 0)),
        "monitor": {
            "enabled": monitor is not None,
            "triggered": trig is not None,
            "t_trigger_s": None if trig is None else float(trig[0]),
            "reason": None if trig is None else trig[1].reason,
        },
        "failed_thrusters": list(cfg.fail),
        "controller_inferred_failed": [int(i) for i in np.nonzero(getattr(controller, "inferred_failed", np.zeros(0, bool)))[0]],
        "fail_at_s": float(cfg.fail_at) if cfg.fail else None,
        "fail_kind": cfg.fail_kind if cfg.fail else None,
        "points_passed": len(s["passed_at"]),
        "passed_at_s": s["passed_at"],
        "route_length_m": mission.route_length,
        "horizon": controller.N,
        "sim_time_s": float(times[-1]),
    }
    if trig is not None:
        summary["monitor"]["figures"] = _jsonable(trig[1].figures)
    if monitor is not None:
        summary["monitor"]["check_ms"] = monitor.cost()
        summary["monitor"]["suspected"] = {str(k): v for k, v in monitor.suspected.items()}
    if mission.mode is Mode.LINGER:
        summary["holds"] = _holds(mission, controller, times, states)
        summary["schedule_delay_s"] = float(controller.schedule.total_delay)
    else:
        floor = metrics.route_floor_impulse(mission, t_end)
        summary["impulse_floor_Ns"] = floor
        summary["impulse_over_floor"] = float(plant.impulse_Ns / floor)
    events = [] if monitor is None else _jsonable(list(getattr(monitor, "events", [])))
    return FlightResult(summary, cols, rows, events)


def _holds(mission, controller, times, states):
    """Largest distance from each point over its scheduled hold window."""
    sch = controller.schedule
    out = []
    for i, pt in enumerate(mission.points):
        if pt.t_l <= 0:
            continue
        t0 = sch.arrivals[i]
        t1 = t0 + pt.t_l
        m = (times >= t0) & (times <= t1)
        dev = float(np.max(np.linalg.norm(states[m, 0:3] - pt.r, axis=1))) if np.any(m) else None
        out.append({"point": i, "t_start_s": float(t0), "t_end_s": float(t1), "max_dev_m": dev})
    return out


def _jsonable(v):
    if isinstance(v, dict):
        return {str(k): _jsonable(x) for k, x in v.items()}
    if isinstance(v, (list, tuple)):
        return [_jsonable(x) for x in v]
    if isinstance(v, np.ndarray):
        return _jsonable(v.tolist())
    if isinstance(v, (np.floating, float)):
        f = float(v)
        return f if math.isfinite(f) else None
    if isinstance(v, (np.integer,)):
        return int(v)
    if isinstance(v, (np.bool_,)):
        return bool(v)
    if hasattr(v, "__dict__") and not isinstance(v, type):
        return _jsonable(vars(v))
    return v


def write_outputs(result: FlightResult, out: Path):
    out.mkdir(parents=True, exist_ok=True)
    with open(out / "summary.json", "w") as f:
        json.dump(_jsonable(result.summary), f, indent=2)
    with open(out / "trajectory.csv", "w", newline="") as f:
        w = csv.writer(f)
        w.writerow(result.columns)
        for r in result.rows:
            w.writerow([f"{v:.9g}" if isinstance(v, float) else v for v in r])
    with open(out / "events.json", "w") as f:
        json.dump(_jsonable(result.events), f, indent=2)


def parse_fail(text: str, n: int, problems: list) -> tuple[int, ...]:
    if not text:
        return ()
    out = []
    for part in text.split(","):
        part = part.strip()
        try:
            i = int(part)
        except ValueError:
            problems.append(f"error: (command line): --fail: '{part}' is not a thruster index")
            continue
        if not 0 <= i < n:
            problems.append(f"error: (command line): --fail: thruster {i} does not exist (the vehicle has {n}: 0 .. {n - 1})")
            continue
        if i in out:
            problems.append(f"error: (command line): --fail: thruster {i} is listed twice")
            continue
        out.append(i)
    return tuple(out)


def add_arguments(r) -> None:
    """Arguments of ``qpmpc run``."""
    r.add_argument("mission")
    r.add_argument("--mode", choices=["flyby", "linger"])
    r.add_argument("--fail", default="", help="comma-separated thruster indices that fail, e.g. 0,2,7,9")
    r.add_argument("--fail-at", type=float, default=0.0, help="fault onset [s]")
    r.add_argument("--fail-kind", choices=["off", "on"], default="off")
    r.add_argument("--no-monitor", action="store_true")
    r.add_argument("--seed", type=int, default=0)
    r.add_argument("--max-time", type=float, default=None, help="simulated time limit [s]")
    r.add_argument("--out", default=None)
    r.add_argument("--rate", type=float, default=None, help="control rate [Hz] (default 10)")
    r.add_argument("--horizon", type=int, default=None)
    r.add_argument("--wall-clock-deadline", action="store_true",
                   help="let the monitor judge controller step times against the period (host-dependent)")

def run_main(args) -> int:
    from .files import load_mission

    mission = load_mission(args.mission, mode=args.mode)  # InputError -> exit 2 in sim.cli
    problems = []
    fail = parse_fail(args.fail, mission.vehicle.n_thrusters, problems)
    if not (math.isfinite(args.fail_at) and args.fail_at >= 0):
        problems.append(f"error: (command line): --fail-at: must be a finite time >= 0 [s], got {args.fail_at}")
    if args.max_time is not None and not (math.isfinite(args.max_time) and args.max_time > 0):
        problems.append(f"error: (command line): --max-time: must be a finite time > 0 [s], got {args.max_time}")
    if args.rate is not None and not (math.isfinite(args.rate) and 1.0 <= args.rate <= 200.0):
        problems.append(f"error: (command line): --rate: must be within [1, 200] Hz, got {args.rate}")
    if args.horizon is not None and not 2 <= args.horizon <= 400:
        problems.append(f"error: (command line): --horizon: must be within [2, 400], got {args.horizon}")
    if problems:
        print("\n".join(problems), file=sys.stderr)
        return 2
    cfg = FlightConfig(mode=args.mode, fail=fail, fail_at=args.fail_at, fail_kind=args.fail_kind,
                       monitor=not args.no_monitor, seed=args.seed, max_time=args.max_time,
                       rate_hz=args.rate or 10.0, horizon=args.horizon, progress=True,
                       wall_clock_deadline=args.wall_clock_deadline)
    result = fly(mission, cfg)
    out = Path(args.out) if args.out else Path("runs") / mission.name
    write_outputs(result, out)
    s = result.summary
    print(f"{s['mission']} ({s['mode']}): completed={s['completed']} collided={s['collided']} "
          f"time={s['inspect_time_s']:.1f}s lateral mean={s['lateral_dev_mean_m']:.4f}m max={s['lateral_dev_max_m']:.4f}m "
          f"impulse={s['impulse_Ns']:.2f}Ns clearance={s['min_clearance_m']:.3f}m keep-out={s['keepout_violation_m']:.3g}m "
          f"keep-in={s['keepin_violation_m']:.3g}m step p50={s['step_ms']['p50']:.2f}ms p99={s['step_ms']['p99']:.2f}ms "
          f"qp_failures={s['qp_failures']} monitor={'triggered: ' + str(s['monitor']['reason']) if s['monitor']['triggered'] else ('on' if s['monitor']['enabled'] else 'off')}")
    print(f"results in {out}/ (summary.json, trajectory.csv, events.json)")
    return 0


main = run_main
