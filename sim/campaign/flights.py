"""One campaign flight: its job, its ``qpmpc run`` command, and the row it becomes.

Rows: flight ``i`` (the draw) is flown twice, monitor on and off, as rows ``index = 2 i`` and
``2 i + 1``. :func:`fly_job` runs in a worker; it never lets a flight's exception out (the row
carries it in ``error`` and the campaign goes on), but an interrupt (``KeyboardInterrupt``) is
not an ``Exception`` and is never recorded as a flight's error.

For every flight the row records whether physics still allows a stop at the fault onset
(``safety.reach.can_stop`` on the true body-frame velocity then, with the stuck-off thrusters
removed, any stuck-on ones' force and torque to cancel, and a thruster scaled to 0 counted as
off; a scaled thruster that still gives thrust counts as able to thrust).
"""

from __future__ import annotations

import shlex
import time
from dataclasses import dataclass

import numpy as np

from .draws import FlightDraw


def row_index(flight: int, monitor: bool) -> int:
    return 2 * flight + (0 if monitor else 1)


@dataclass(frozen=True)
class Job:
    index: int
    monitor: bool
    draw: FlightDraw
    seed: int
    command: str
    recovery: bool = False  #: resume after a trigger when certified, to the mission's time limit (--recovery)


def command(mission_path: str, mode: str, draw: FlightDraw, monitor: bool, seed: int, draw_file: str | None,
            out: str, *, recovery: bool = False) -> str:
    """The ``qpmpc run`` line that flies this flight alone (``--no-timing``: the kept
    ``trajectory.csv`` and the re-flown one are then byte-identical). ``recovery`` (monitor on
    only): no ``--no-recovery`` and no ``--max-time`` (the mission's limit, extended at a resume)."""
    argv = ["qpmpc", "run", mission_path, "--mode", mode]
    if draw.kind != "none":
        argv += ["--fail", ",".join(map(str, draw.thrusters)), "--fail-at", repr(float(draw.onset_s)),
                 "--fail-kind", draw.kind]
        if draw.kind == "scale":
            argv += ["--fail-scale", repr(float(draw.scale))]
    if not monitor:
        argv.append("--no-monitor")
    elif not recovery:
        argv.append("--no-recovery")  # a fault-safety window (onset + 45 s): held, not resumed (flight_config)
    argv += ["--seed", str(seed)]
    if not (recovery and monitor):
        argv += ["--max-time", repr(float(draw.max_time_s))]
        if monitor and draw.settle_s > 0:
            argv += ["--settle", repr(float(draw.settle_s))]
    if draw_file is not None:
        argv += ["--draw", draw_file]
    argv += ["--no-timing", "--out", out]
    return shlex.join(argv)


def flight_config(job: Job):
    """The :class:`sim.flight.FlightConfig` of a job (what ``qpmpc run`` builds from the command)."""
    from sim.flight import FlightConfig

    d = job.draw
    fault = d.kind != "none"
    recov = bool(job.recovery and job.monitor)
    return FlightConfig(fail=tuple(d.thrusters) if fault else (), fail_at=float(d.onset_s) if fault else 0.0,
                        fail_kind=d.kind if fault else "off", fail_scale=float(d.scale) if d.kind == "scale" else 1.0,
                        monitor=job.monitor, recovery=recov, seed=job.seed,
                        max_time=None if recov else float(d.max_time_s),
                        settle=float(d.settle_s) if (job.monitor and not recov) else 0.0, timing=False,
                        **d.flight_kwargs())


def _stoppable(mission, draw: FlightDraw, res) -> bool:
    from qpmpc.rotation import quat_to_rot
    from safety.reach import can_stop

    times = np.array([r[0] for r in res.rows])
    k = min(int(np.searchsorted(times, draw.onset_s - 1e-9)), len(res.rows) - 1)
    row = res.rows[k]
    v_body = quat_to_rot(np.array(row[4:8], dtype=float)).T @ np.array(row[8:11], dtype=float)
    n = mission.vehicle.n_thrusters
    healthy = np.ones(n, dtype=bool)
    stuck_on = np.zeros(n, dtype=bool)
    thr = list(draw.thrusters)
    if draw.kind == "off" or (draw.kind == "scale" and draw.scale == 0.0):
        healthy[thr] = False
    elif draw.kind == "on":
        healthy[thr] = False
        stuck_on[thr] = True
    try:
        return bool(can_stop(mission.vehicle, healthy, stuck_on, v_body))
    except ValueError:
        return False


def _outcome(mission, job: Job, res) -> dict:
    from .output import SCALARS

    s = res.summary
    mon = s["monitor"]
    last = res.rows[-1]
    state = last[res.columns.index("state")]
    held = bool(mon["triggered"]) and state == "hold" and float(np.linalg.norm(np.array(last[8:11], dtype=float))) < 0.01
    out = {"stoppable": _stoppable(mission, job.draw, res), "held": held, "triggered": bool(mon["triggered"]),
           "t_trigger_s": mon["t_trigger_s"], "reason": mon["reason"]}
    for key, typ in SCALARS:
        v = s[key]
        out[key] = None if v is None else typ(v)
    est = s.get("fault_estimate") or {}
    out.update({"recovered": bool(s.get("recovered")), "points_passed": int(s.get("points_passed") or 0),
                "fault_estimate": " ".join(f"{j}:{k}" for j, k in sorted(est.items(), key=lambda kv: int(kv[0]))),
                "fault_identified_s": s.get("fault_identified_s"),
                "healthy_declared_failed": " ".join(str(j) for j in s.get("healthy_declared_failed") or []),
                "final_state": str(state)})
    return out


def kept(row: dict) -> bool:
    """Flights whose files are kept: collided, in a keep-out, out of the tube, ended held, or
    triggered the monitor (a trigger not followed by a hold at rest within the flight is the
    evidence a reviewer asks for first: the report's "triggered but not held" verdict)."""
    if row["error"]:
        return False
    return bool(row["collided"] or (row["keepout_violation_m"] or 0) > 0 or (row["keepin_violation_m"] or 0) > 0
                or row["held"] or row["triggered"])


def fly_job(mission, job: Job):
    """Fly one job: ``(row, FlightResult or None)``; the result only for a flight to keep."""
    from sim.flight import fly

    from .output import NAMES

    d = job.draw
    row = dict.fromkeys(NAMES)  # a flight that raises has no outcome: None (an empty cell)
    row.update({"index": job.index, "flight": d.flight, "seed": job.seed, "mode": mission.mode.value,
                "monitor": job.monitor, **d.columns(), "error": "", "command": job.command})
    t0 = time.perf_counter()
    res = None
    try:
        res = fly(mission, flight_config(job))
        row.update(_outcome(mission, job, res))
    except Exception as exc:  # noqa: BLE001 - a flight that raises is a row with its error (KeyboardInterrupt is not an Exception)
        text = " ".join(f"{type(exc).__name__}: {exc}".split())
        row["error"] = text[:500] or type(exc).__name__
        res = None
    row["wall_s"] = round(time.perf_counter() - t0, 3)
    return row, (res if res is not None and kept(row) else None)
