"""Small synthetic outputs of ``qpmpc run``, ``campaign`` and ``bench`` for the report and figure
tests: written in milliseconds, in the contract's formats, with known figures.

The flights move along the first leg of missions/gateway.yaml (so the reference mission gives
their geometry); the faulted one has its fault at 5.0 s, the monitor trigger at 5.3 s, brakes
and holds from 8.0 s.
"""

from __future__ import annotations

import csv
import json
from pathlib import Path

import numpy as np

REPO = Path(__file__).resolve().parents[1]
MISSION = REPO / "missions" / "gateway.yaml"
P0 = np.array([0.5, -4.3, 7.4])
P1 = np.array([-1.0, -3.05, -1.85])
Q0 = [0.0, 0.0, 0.7071068, 0.7071068]
N_THR = 12
T_FAULT, T_TRIGGER, T_HOLD = 5.0, 5.3, 8.0


def summary(**over) -> dict:
    s = {
        "mission": "gateway-inspection", "mode": "flyby", "completed": False, "collided": False,
        "inspect_time_s": 20.0, "lateral_dev_mean_m": 0.001, "lateral_dev_max_m": 0.002, "impulse_Ns": 2.0,
        "propellant_kg": 0.0051, "min_clearance_m": 1.2, "keepout_violation_m": 0.0, "keepin_violation_m": 0.0,
        "speed_max_mps": 0.2, "control_rate_hz": 10.0, "step_ms": {"p50": 3.0, "p99": 6.0, "max": 9.0},
        "qp_failures": 0,
        "monitor": {"enabled": True, "triggered": False, "t_trigger_s": None, "reason": None,
                    "check_ms": {"n": 201, "p50": 2.0, "p99": 4.0, "max": 5.0}},
        "failed_thrusters": [], "fail_at_s": None, "fail_kind": None, "sim_time_s": 20.0, "horizon": 20,
    }
    for k, v in over.items():
        if v is _DROP:
            s.pop(k, None)
        else:
            s[k] = v
    return s


_DROP = object()
DROP = _DROP


def write_run(d: Path, *, faulted: bool = False, monitor: bool = True, T: float = 20.0, summary_over: dict | None = None,
              qp_fail_at: tuple = (), force_nan_at: tuple = ()) -> Path:
    """A run folder: summary.json, trajectory.csv, events.json."""
    d.mkdir(parents=True, exist_ok=True)
    dt = 0.1
    t = np.round(np.arange(0.0, T + 1e-9, dt), 10)
    u = (P1 - P0) / np.linalg.norm(P1 - P0)
    speed = np.full(len(t), 0.2)
    speed[t < 1.0] = 0.2 * t[t < 1.0]
    state = ["nominal"] * len(t)
    if faulted:
        brake = (t >= T_TRIGGER) & (t < T_HOLD)
        speed[brake] = 0.2 * (T_HOLD - t[brake]) / (T_HOLD - T_TRIGGER)
        speed[t >= T_HOLD] = 0.0
        for k, tk in enumerate(t):
            if tk >= T_HOLD:
                state[k] = "hold"
            elif tk >= T_TRIGGER:
                state[k] = "brake"
    s = np.concatenate([[0.0], np.cumsum(speed[:-1] * dt)])
    pos = P0 + s[:, None] * u
    vel = speed[:, None] * u
    cols = ["t", "x", "y", "z", "qx", "qy", "qz", "qw", "vx", "vy", "vz", "wx", "wy", "wz"] + \
           [f"f{i}" for i in range(N_THR)] + ["clearance", "lateral_dev", "state", "qp_status", "step_ms"]
    rows = []
    rng = np.random.default_rng(7)
    for k in range(len(t)):
        f = np.clip(rng.normal(0.1, 0.05, N_THR), 0.0, 0.5)
        if faulted and t[k] >= T_FAULT:
            f[3] = 0.5   # thruster 3 stuck on
        if k in force_nan_at:
            f[0] = float("nan")
        latched = state[k] != "nominal"
        qp = "" if latched else ("max_iterations" if k in qp_fail_at else "solved")
        rows.append([float(t[k]), *pos[k], *Q0, *vel[k], 0.0, 0.0, 0.001, *f, 1.2 + 0.3 * np.cos(0.1 * t[k]), 0.001,
                     state[k], qp, "" if latched else 3.0])
    with open(d / "trajectory.csv", "w", newline="") as fh:
        w = csv.writer(fh)
        w.writerow(cols)
        for r in rows:
            w.writerow([f"{v:.9g}" if isinstance(v, float) else v for v in r])
    over = dict(summary_over or {})
    mon = {"enabled": monitor, "triggered": False, "t_trigger_s": None, "reason": None,
           "check_ms": {"n": len(t), "p50": 2.0, "p99": 4.0, "max": 5.0}}
    events = []
    if faulted:
        over.setdefault("failed_thrusters", [3])
        over.setdefault("fail_at_s", T_FAULT)
        over.setdefault("fail_kind", "on")
        if monitor:
            mon.update(triggered=True, t_trigger_s=T_TRIGGER, reason="residual")
            events = [{"t": T_TRIGGER, "reason": "residual", "figures": {"residual_ratio": 5.0}},
                      {"t": 6.1, "reason": "plan_keep_in", "figures": {"latched": True}}]
    if qp_fail_at:
        over.setdefault("qp_failures", len(qp_fail_at))
    over.setdefault("monitor", mon)
    over.setdefault("sim_time_s", float(t[-1]))
    over.setdefault("inspect_time_s", float(t[-1]))
    (d / "summary.json").write_text(json.dumps(summary(**over), indent=2))
    (d / "events.json").write_text(json.dumps(events))
    return d


CAMPAIGN_COLS = ["flight", "seed", "mode", "thrusters", "onset_s", "kind", "monitor", "stoppable", "held", "triggered",
                 "t_trigger_s", "reason", "completed", "collided", "inspect_time_s", "lateral_dev_mean_m", "lateral_dev_max_m",
                 "impulse_Ns", "propellant_kg", "min_clearance_m", "keepout_violation_m", "keepin_violation_m",
                 "speed_max_mps", "qp_failures", "sim_time_s", "wall_s"]


def campaign_row(i: int, monitor: bool, **over) -> dict:
    r = {"flight": i, "seed": 11, "mode": "flyby", "thrusters": "0 2", "onset_s": 12.5, "kind": "off", "monitor": monitor,
         "stoppable": True, "held": monitor, "triggered": monitor, "t_trigger_s": 13.0 if monitor else "", "reason": "residual" if monitor else "",
         "completed": False, "collided": False, "inspect_time_s": 57.5, "lateral_dev_mean_m": 0.05, "lateral_dev_max_m": 0.2,
         "impulse_Ns": 10.0, "propellant_kg": 0.025, "min_clearance_m": 1.0 - 0.01 * i, "keepout_violation_m": 0.0,
         "keepin_violation_m": 0.0, "speed_max_mps": 0.25, "qp_failures": 0, "sim_time_s": 57.5, "wall_s": 5.0}
    r.update(over)
    return r


def write_campaign(d: Path, rows: list | None = None, *, n: int = 10, stated: list | None = None) -> Path:
    d.mkdir(parents=True, exist_ok=True)
    if rows is None:
        rows = [campaign_row(i, m) for i in range(n) for m in (True, False)]
    cols = list(CAMPAIGN_COLS) + list(dict.fromkeys(k for r in rows for k in r if k not in CAMPAIGN_COLS))
    with open(d / "campaign.csv", "w", newline="") as fh:
        w = csv.DictWriter(fh, fieldnames=cols, restval="")
        w.writeheader()
        for r in rows:
            w.writerow(r)
    if stated is None:
        stated = []
        for m in (True, False):
            rs = [r for r in rows if r["monitor"] is m]
            stated.append({"monitor": m, "seed": 11, "runs": len(rs), "completed": sum(r["completed"] for r in rs),
                           "held": sum(r["held"] for r in rs), "collided": sum(r["collided"] for r in rs),
                           "keepout_violations": sum(r["keepout_violation_m"] > 0 for r in rs)})
    (d / "campaign.json").write_text(json.dumps(stated, indent=2))
    return d


def write_bench(d: Path, p99: float = 8.0) -> Path:
    d.mkdir(parents=True, exist_ok=True)
    rows = [{"horizon": h, "solver": "osqp", "n_keepouts": 2, "step_ms_p50": 0.4 * h, "step_ms_p99": p99 * h / 20,
             "solve_ms_p50": 0.2 * h, "steps": 50, "config": "reference", "step_ms_max": p99 * h / 15, "converged": 1.0,
             "machine": {"cpu": "test", "cpu_count": 2}} for h in (10, 20, 40)]
    (d / "bench.json").write_text(json.dumps(rows, indent=2))
    return d


def write_junit(path: Path, *, failing: str | None = None) -> Path:
    files = ["test_geometry", "test_mpc", "test_world", "test_monitor", "test_flight", "test_fallback", "test_reach",
             "test_forced_faults", "test_campaign", "test_qp", "test_solvers", "test_plant"]
    cases = []
    for f in files:
        for k in range(2):
            body = "<failure message='boom'>assert 0</failure>" if failing == f and k == 0 else ""
            cases.append(f"<testcase classname='tests.{f}' name='test_{k}' time='0.01'>{body}</testcase>")
    path.write_text("<?xml version='1.0' encoding='utf-8'?><testsuites><testsuite name='pytest' tests='%d'>%s</testsuite></testsuites>"
                    % (len(cases), "".join(cases)))
    return path
