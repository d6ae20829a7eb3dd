"""The closed loop: plant -> monitor -> controller (or fallback) -> plant, with logs and outputs.

One control step (period ``1 / rate``):

1. ``x = plant.state()`` (contract conventions);
2. unless the monitor has latched: ``out = controller.step(x, t)`` (timed: this is ``step_ms``);
3. the monitor checks the measured state, the new plan and the solve record; on a trigger it
   latches and the stop-and-hold fallback's command replaces the MPC's *this same step*;
4. ``plant.apply(u); plant.advance()``; one row of ``trajectory.csv``.

Recovery (on by default; ``FlightConfig.recovery=False`` / ``qpmpc run --no-recovery`` holds to
the end as before): while the monitor is latched, :class:`safety.recovery.RecoverySupervisor`
feeds the controller's identification (``observe``), excites thrusters not yet judged, certifies
the identified vehicle and, if certified, resumes the controller with degraded limits at the
top of a step (the controller is stepped at that same time). The ``state`` column reads
``nominal``, ``brake`` / ``turn`` / ``hold`` (the fallback's phases), ``identify``, ``certify``,
``resume`` (the step the controller takes over), then ``nominal`` again; a vehicle that is not
certified stays ``hold``. When no ``max_time`` was given, a resume extends the run's time limit
to twice the certified rest-of-route time plus 60 s from the resume, if that is later.

The run ends at mission completion, at ``max_time`` (for a latched flight not yet held at rest
then, up to ``settle`` seconds later: ``qpmpc run --settle S``, a campaign's
``faults.settle_s``), or once a latched hold that will not be resumed has kept the vehicle at
rest for ``HOLD_END_S``. A flight that ends held is never
"completed" (CONTRACT.md's completion rule); a flight held without recovery is never completed
either: it runs on past the schedule's end until the fallback holds it at rest (bounded by
``max_time``). A flight that resumed after a trigger (``recovered``) is completed by the
contract's rule: every point passed in order, at rest within 0.1 m of the last, not latched.

An interrupt (Ctrl-C) is never taken for a solver or vehicle fault: :func:`fly` lets
``KeyboardInterrupt`` out as it is (``qpmpc run`` exits 130 and writes nothing); a MuJoCo state
that diverges raises :class:`sim.plant.PlantDiverged` (exit 1, said plainly, nothing written).

Outputs (:func:`write_outputs`) go to a temporary folder beside the target and are moved into
place at the end, so a folder either holds one whole run or nothing; an earlier run's folder is
never overwritten (see :func:`prepare_output`).
"""

from __future__ import annotations

import csv
import json
import math
import os
import shutil
import signal
import sys
import tempfile
import time
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from qpmpc.mission import Mission, Mode
from qpmpc.mpc import LingerMPC, MPCSettings

from . import dispersion, metrics
from .plant import DEFAULT_TANK_GAUGE, FaultSpec, Plant, PlantDiverged

HOLD_END_S = 20.0  #: a latched hold at rest this long ends the run [s]
FAIL_KINDS = ("off", "on", "scale")
SETTLE_MAX_S = 1.0e4  #: largest --settle accepted [s]
FAIL_SCALE_MAX = 10.0  #: largest --fail-scale accepted (an over-performing thruster) [-]
#: keys of the monitor's figures that hold wall-clock times (left out with timing=False)
_WALL_CLOCK_KEYS = frozenset({"check_ms", "step_ms"})


@dataclass
class FlightConfig:
    """Options of one flight (the ``qpmpc run`` flags)."""

    mode: str | None = None
    fail: tuple[int, ...] = ()
    fail_at: float = 0.0
    fail_kind: str = "off"  # "off" | "on" | "scale" (the failed thrusters' force times fail_scale)
    fail_scale: float = 1.0  # factor of a "scale" fault
    monitor: bool = True
    # after a monitor trigger: identify, certify and resume (safety/recovery.py); False holds to the end
    recovery: bool = True
    seed: int = 0
    max_time: float | None = None
    # a flight the monitor has latched that is not yet held at rest at max_time flies on, up to this
    # much longer [s], until the hold has kept it at rest HOLD_END_S (0: it ends at max_time)
    settle: float = 0.0
    rate_hz: float = 10.0
    horizon: int | None = None
    progress: bool = False
    # the paper's failures are unknown to the controller; True: at the onset the controller is told
    # the stuck-off thrusters with set_health (a reference case; only "off" faults can be told)
    tell_controller: bool = False
    # False: leave the wall clock out (step_ms column 0, summary timings null) so that identical
    # runs give byte-identical files
    timing: bool = True
    # the monitor's wall-clock deadline check makes a flight depend on the host's load; off by
    # default in simulation (the MPC's iteration budget is the deterministic deadline)
    wall_clock_deadline: bool = False
    mpc_overrides: dict = field(default_factory=dict)
    # dispersions (campaigns, `qpmpc run --draw FILE`; applied as sim/dispersion.py says):
    x0_offset: tuple = ()        # 9: initial position [m], velocity [m/s] (S), attitude rotation vector [rad] (B)
    mass_scale: float = 1.0      # plant mass / model mass
    inertia_scale: float = 1.0   # plant inertia / model inertia
    nav_noise: tuple = ()        # 4 white-noise sigmas on the state the controller and monitor see: r, v, attitude, w
    nav_bias: tuple = ()         # 12: constant bias on r, v (S), attitude (B rotation vector), w (B)
    nav_seed: int = 0            # seed of the navigation noise
    # the tank gauge's error sigmas (bias, noise) as fractions of the tank, the plant's and as
    # stated to the monitor (sim/plant.py, safety/tank.py); its errors are drawn from `seed`
    tank_gauge: tuple = DEFAULT_TANK_GAUGE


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
    if mission.solver is not None:  # the mission file's controller: {solver: ...}; an override wins
        st.setdefault("solver", mission.solver)
    # the navigation's stated noise, as the monitor is told it: the identification's floors grow with it
    noise = tuple(cfg.nav_noise) or None
    if mission.mode is Mode.LINGER:
        return LingerMPC(mission, cfg.rate_hz, MPCSettings(**st), nav_noise=noise)
    from qpmpc.flyby import FlybyMPC, FlybySettings

    return FlybyMPC(mission, cfg.rate_hz, FlybySettings(**st), nav_noise=noise)


def make_monitor(mission: Mission, cfg: FlightConfig):
    if not cfg.monitor:
        return None
    from safety.monitor import Monitor

    keep_in = [(p.r, p.r_in) for p in mission.points]
    # the navigation's stated noise: the residual thresholds grow with it (the bias is constant
    # and cancels in a one-step residual)
    return Monitor(mission.station, mission.vehicle, 1.0 / cfg.rate_hz, keep_in=keep_in,
                   check_deadline=cfg.wall_clock_deadline, nav_noise=tuple(cfg.nav_noise) or None,
                   tank_gauge=tuple(cfg.tank_gauge))


def make_supervisor(mission: Mission, cfg: FlightConfig, monitor, controller):
    """The recovery supervisor of a flight with the monitor and recovery on (else None)."""
    if monitor is None or not cfg.recovery:
        return None
    from safety.recovery import RecoverySupervisor

    return RecoverySupervisor(monitor, controller, mission)


def default_max_time(mission: Mission, controller=None) -> float:
    """The run's time limit when none is given [s]: the linger schedule's end (or the route at half
    the speed limit) plus 60 s."""
    if mission.mode is Mode.LINGER:
        if controller is not None:
            return float(controller.schedule.t_end + 60.0)
        from qpmpc.reference import LingerSchedule

        return float(LingerSchedule(mission).t_end + 60.0)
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


def fly(mission: Mission, cfg: FlightConfig, *, warnings: list[str] | None = None) -> FlightResult:
    """Fly ``mission`` closed-loop in the MuJoCo plant and measure it.

    ``warnings``: the mission's warnings (:func:`mission_warnings` of the mission as flown, i.e.
    with ``cfg.mode``) when the caller already has them; ``None``: computed here (0.3 to 0.65 s
    on the Gateway mission, once per flight)."""
    if cfg.mode:
        mission = mission.with_mode(cfg.mode)
    veh = mission.vehicle
    n = veh.n_thrusters
    if cfg.fail_kind not in FAIL_KINDS:
        raise ValueError(f"FlightConfig.fail_kind: must be one of {FAIL_KINDS}, got {cfg.fail_kind!r}")
    if cfg.tell_controller and cfg.fail and cfg.fail_kind != "off":
        raise ValueError("FlightConfig.tell_controller: only stuck-off faults can be told to the controller "
                         f"(set_health), not {cfg.fail_kind!r}")
    controller = make_controller(mission, cfg)
    faults = ()
    if cfg.fail:
        if cfg.fail_kind == "scale":
            faults = (FaultSpec((), cfg.fail_at, "off", scale={int(i): float(cfg.fail_scale) for i in cfg.fail}),)
        else:
            faults = (FaultSpec(tuple(cfg.fail), cfg.fail_at, cfg.fail_kind),)
    told = not (cfg.tell_controller and cfg.fail)  # the controller still has to be told
    plant = Plant(veh, mission.station, control_rate_hz=cfg.rate_hz, faults=faults, seed=cfg.seed,
                  plant_vehicle=dispersion.plant_vehicle(veh, cfg.mass_scale, cfg.inertia_scale),
                  gauge=tuple(cfg.tank_gauge))
    p0 = mission.points[0]
    x0 = dispersion.initial_state(p0.r, p0.q, cfg.x0_offset)
    nav = dispersion.Navigation(cfg.nav_noise, cfg.nav_bias, cfg.nav_seed)
    plant.reset(x0)
    monitor = make_monitor(mission, cfg)
    supervisor = make_supervisor(mission, cfg, monitor, controller)
    max_time = cfg.max_time if cfg.max_time is not None else default_max_time(mission, controller)
    dt = 1.0 / cfg.rate_hz
    n_steps = int(math.ceil(max_time / dt - 1e-9))
    settle = float(cfg.settle) if cfg.settle and math.isfinite(cfg.settle) and cfg.settle > 0 else 0.0
    cols = ["t", "x", "y", "z", "qx", "qy", "qz", "qw", "vx", "vy", "vz", "wx", "wy", "wz"] + [f"f{i}" for i in range(n)] + \
           ["clearance", "lateral_dev", "state", "qp_status", "step_ms", "fault_estimate", "fault_confidence"]
    rows, times, states = [], [], []
    ident = _IdentificationRecord(cfg, n)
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
    triggers = []  # (t, reason) of every latch
    resumes = []  # t of every resume
    k = 0
    sigint = _SigintBetweenSteps()
    try:
        while k <= n_steps or (settle > 0.0 and monitor is not None and monitor.latched
                               and k <= int(math.ceil((max_time + settle) / dt - 1e-9))):
            k += 1
            sigint.deliver()  # a Ctrl-C during the step is raised here, between steps (see there)
            t = plant.t
            x = plant.state()
            xm = nav.measure(x)  # what the controller and the monitor see (x itself without navigation error)
            if not told and t >= cfg.fail_at - 1e-9:
                health = np.ones(n, dtype=bool)
                health[list(cfg.fail)] = False
                controller.set_health(health)
                told = True
            resumed = supervisor is not None and monitor.latched and supervisor.begin_step(t, xm, u_prev)
            if resumed:
                resumes.append(float(t))
                cert = supervisor.certificates[-1]
                rest = cert.figures.get("route_time_s")
                if cfg.max_time is None and rest is not None and math.isfinite(rest):
                    max_time = max(max_time, t + 2.0 * rest + 60.0)
                    n_steps = int(math.ceil(max_time / dt - 1e-9))
                    progress.total = max_time
            latched = monitor is not None and monitor.latched
            state_label = "hold" if latched else "nominal"
            qp_status = ""
            ms = float("nan")
            if not latched:
                tic = time.perf_counter()
                out = controller.step(xm, t)  # SIGINT held (sigint): raised at the next step's top
                ms = 1e3 * (time.perf_counter() - tic)
                step_ms.append(ms)
                u, plan, info = out.u, out.plan, out.info
                qp_status = info.result.status.value
                if _interrupted(info):  # a solver that caught the SIGINT itself: still an interrupt
                    raise KeyboardInterrupt
                if info.used_previous_plan:
                    state_label = "degraded"
            if monitor is not None:
                verdict = monitor.check(t, xm, None if latched else plan, None if latched else info, u_prev,
                                        tank_kg=plant.tank_reading_kg())
                if monitor.latched:
                    if not latched:
                        trig = trig or (t, verdict)  # the summary's trigger is the first
                        triggers.append((float(t), verdict.reason))
                    if supervisor is not None:
                        u = supervisor.command(t, xm, u_prev, stepped=not latched)
                        state_label = supervisor.label
                    else:
                        u = monitor.command(xm)
                        state_label = monitor.state
                elif resumed:
                    state_label = "resume"
            u = np.asarray(u, dtype=float)
            # the log row: state at t, the thrust applied over [t, t + dt)
            plant.apply(u)
            plant.advance()
            applied = plant.mean_forces
            sent = plant.command  # what the vehicle's computer sent (after sanitizing), not what a faulty thruster gave
            pos = x[None, 0:3]
            clr = float(metrics.sphere_clearance(mission, pos)[0])
            lat = float(metrics.polyline_distance(P, radii, pos)[0][0])
            est_text, est_conf = ident.record(t, controller)
            rows.append([t, *x.tolist(), *applied.tolist(), clr, lat, state_label, qp_status, ms if cfg.timing else 0.0,
                         est_text, est_conf])
            times.append(t)
            states.append(x)
            u_prev = sent
            progress.update(t, state_label)
            # completion and end conditions
            while summ_pass < len(P) and np.linalg.norm(x[0:3] - P[summ_pass]) <= min(0.25, radii[summ_pass]):
                summ_pass += 1
            speed = float(np.linalg.norm(x[7:10]))
            latched = monitor is not None and monitor.latched
            if completed_at is None and not latched and summ_pass == len(P) and speed < 0.01 and \
                    np.linalg.norm(x[0:3] - P[-1]) <= 0.1:
                completed_at = t
            # linger mode keeps holding the last point for its t_l (the hold is part of the mission); a
            # latched flight is not complete: it runs on until the fallback holds it (or max_time)
            if completed_at is not None and not latched and (mission.mode is not Mode.LINGER or t >= controller.schedule.t_end):
                break
            if latched and (supervisor is None or supervisor.final):
                if speed < 0.01 and monitor.state == "hold":
                    held_since = t if held_since is None else held_since
                    if t - held_since >= HOLD_END_S:
                        break
                else:
                    held_since = None
    finally:
        sigint.restore()
    progress.close()
    times = np.array(times)
    states = np.array(states)
    s = metrics.summarize(mission, times, states)
    ended_held = monitor is not None and monitor.latched
    if trig is not None and (not resumes or ended_held):
        completed_at = None  # the completion rule: a flight that ends held, or was held without recovery, is not completed
    t_end = completed_at if completed_at is not None else float(times[-1])
    upto = times <= t_end + 1e-9
    clear = np.array([r[cols.index("clearance")] for r in rows])
    ko = metrics.keepout_depth(mission, states[:, 0:3])
    arr = np.array(step_ms) if (step_ms and cfg.timing) else np.array([np.nan])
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
        # the tank (Vehicle.propellant_mass): what is left, and when it ran dry; null when not modelled
        "propellant_left_kg": None if plant.propellant_left_kg is None else float(plant.propellant_left_kg),
        "propellant_empty_at_s": None if plant.empty_at_s is None else float(plant.empty_at_s),
        "min_clearance_m": float(np.min(clear)),
        "keepout_violation_m": float(np.max(ko)),
        "keepin_violation_m": float(np.max(s["keepin_excess"])),
        "speed_max_mps": float(np.max(s["speed"])),
        "control_rate_hz": float(cfg.rate_hz),
        "seed": int(cfg.seed),
        "step_ms": _step_stats(arr),
        "timing": bool(cfg.timing),
        "qp_failures": int(controller.qp_failures),
        "qp_inexact_used": int(getattr(controller, "qp_inexact", 0)),
        "monitor": {
            "enabled": monitor is not None,
            "triggered": trig is not None,
            "t_trigger_s": None if trig is None else float(trig[0]),
            "reason": None if trig is None else trig[1].reason,
            # every latch and every resume (recovery), in time order
            "triggers": [{"t_s": tt, "reason": rr} for tt, rr in triggers],
            "resumes_s": list(resumes),
        },
        # the flight resumed after a monitor trigger (the recovery supervisor certified it)
        "recovered": bool(resumes),
        "failed_thrusters": list(cfg.fail),
        "controller_inferred_failed": [int(i) for i in np.nonzero(getattr(controller, "inferred_failed", np.zeros(0, bool)))[0]],
        # what the vehicle identified at the end (contract: {"3": "off" | "on" | "scale:<F>"}); {} when it
        # runs no identification (MPCSettings.estimate_health off)
        "fault_estimate": (dict(controller.estimator.fault_estimate()) if getattr(controller, "estimator", None) is not None
                           else {}),
        # the smallest-first view of the same estimate: each named thruster's confidence (null: carried
        # without evidence in the window); when the estimate first named the injected fault exactly,
        # from the onset; the healthy thrusters it ever named off or on (docs/identification.md)
        "fault_confidence": ident.final_confidence(controller),
        "fault_identified_at_s": ident.identified_at,
        "fault_identified_s": None if ident.identified_at is None else float(ident.identified_at - cfg.fail_at),
        "healthy_declared_failed": sorted(ident.healthy_declared),
        "fail_at_s": float(cfg.fail_at) if cfg.fail else None,
        "fail_kind": cfg.fail_kind if cfg.fail else None,
        "fail_scale": float(cfg.fail_scale) if (cfg.fail and cfg.fail_kind == "scale") else None,
        "controller_told": bool(cfg.tell_controller and cfg.fail),
        # the controller's own propellant count (its models' mass follows it) and when it fell to
        # the controller's reserve, after which it holds where it was (qpmpc/mpc.py,
        # RESERVE_TANK_FRACTION); null without a tank, or not reached
        "controller_propellant_used_kg": getattr(controller, "propellant_used_kg", None),
        "controller_reserve_at_s": getattr(controller, "reserve_at", None),
        "interrupted": False,
        "points_passed": len(s["passed_at"]),
        "passed_at_s": s["passed_at"],
        "route_length_m": mission.route_length,
        "horizon": controller.N,
        "sim_time_s": float(times[-1]),
    }
    if trig is not None:
        summary["monitor"]["figures"] = _jsonable(_untimed(trig[1].figures) if not cfg.timing else trig[1].figures)
    if monitor is not None:
        summary["monitor"]["check_ms"] = monitor.cost() if cfg.timing else None
        summary["monitor"]["suspected"] = {str(k): v for k, v in monitor.suspected.items()}
        # the vehicle's own propellant estimate (from the commands it sent; the bingo check's)
        summary["monitor"]["propellant_left_est_kg"] = monitor.propellant_left_kg
    summary["recovery"] = {
        "enabled": supervisor is not None,
        "held_for_good": bool(supervisor is not None and supervisor.final),
        "certificates": [] if supervisor is None else
        [{"ok": c.ok, "reason": c.reason, "v_max": c.v_max, "w_max": c.w_max, "faults": dict(c.faults)}
         for c in supervisor.certificates],
    }
    if mission.mode is Mode.LINGER:
        summary["holds"] = _holds(mission, controller, times, states)
        summary["schedule_delay_s"] = float(controller.schedule.total_delay)
        # per leg: how much later than the file's arrival time the schedule reaches the leg's end
        # (a linger longer than the time to the next arrival, or a leg too short in time)
        summary["schedule_delays_s"] = [float(d) for d in controller.schedule.delays]
    else:
        floor = metrics.route_floor_impulse(mission, t_end)
        summary["impulse_floor_Ns"] = floor
        summary["impulse_over_floor"] = float(plant.impulse_Ns / floor)
    summary["mission_warnings"] = list(warnings) if warnings is not None else mission_warnings(mission)
    if mission.targets:  # camera coverage of each body the mission inspects (issue 15)
        from .autonomy.coverage import flight_coverage

        summary["coverage"] = flight_coverage(mission, cols, rows)
    events = [] if monitor is None else _jsonable(list(getattr(monitor, "events", [])))
    if not cfg.timing:
        events = _untimed(events)
    return FlightResult(summary, cols, rows, events)


class _IdentificationRecord:
    """The vehicle's fault estimate in every step record, and what the summary says about it.

    Per step (``record``): ``fault_estimate``, the thruster faults the identification holds as
    ``"j:off"``, ``"j:on"`` or ``"j:scale:F"`` joined by ``;`` (``""``: none), and
    ``fault_confidence``, the smallest of their confidences (``""``: none named; ``nan`` when one
    of them has none). A member the window holds no evidence about (an off thruster the
    controller no longer commands) has the confidence of the last step that had some while it
    was named the same way (none when it never had any). Kept across the flight: the first step at or
    after the onset whose estimate names exactly the injected fault (``identified_at``; a scale
    fault counts as named as ``scale``, or as ``off`` for a factor 0), and every thruster named
    off or on while healthy in truth (before the onset all are; ``healthy_declared``)."""

    def __init__(self, cfg: FlightConfig, n: int):
        self.fail_at = float(cfg.fail_at) if cfg.fail else math.inf
        self.truth: dict[int, tuple[str, ...]] = {}
        for j in cfg.fail:
            if cfg.fail_kind == "scale":
                self.truth[int(j)] = ("scale", "off") if float(cfg.fail_scale) == 0.0 else ("scale",)
            else:
                self.truth[int(j)] = (cfg.fail_kind,)
        self.identified_at: float | None = None
        self.healthy_declared: set[int] = set()
        self._last: dict[int, tuple[str, float]] = {}  # thruster: (kind, last confidence with evidence)

    @staticmethod
    def _estimate(controller) -> dict:
        est = getattr(controller, "estimator", None)
        return {} if est is None else est.estimate()  # (cheap while nothing is held)

    def _confidences(self, est: dict) -> dict[int, float]:
        out = {}
        for j, e in est.items():
            j = int(j)
            if math.isfinite(e.confidence):
                self._last[j] = (e.kind, float(e.confidence))
            kind, c = self._last.get(j, (None, float("nan")))
            out[j] = c if kind == e.kind else float("nan")
        for j in [j for j in self._last if j not in est]:
            del self._last[j]  # no longer named: a later naming starts afresh
        return out

    def record(self, t: float, controller) -> tuple[str, object]:
        est = self._estimate(controller)
        confs = self._confidences(est)
        if not est:
            named = {}
            text, conf = "", ""
        else:
            named = {int(j): e.kind for j, e in est.items()}
            text = ";".join(f"{j}:{e.label()}" for j, e in sorted(est.items()))
            vals = list(confs.values())
            conf = float("nan") if any(math.isnan(c) for c in vals) else float(min(vals))
        faulty = t >= self.fail_at - 1e-9
        for j, kind in named.items():
            if kind in ("off", "on") and not (faulty and j in self.truth):
                self.healthy_declared.add(j)
        if (self.identified_at is None and faulty and self.truth and set(named) == set(self.truth)
                and all(named[j] in kinds for j, kinds in self.truth.items())):
            self.identified_at = float(t)
        return text, conf

    def final_confidence(self, controller) -> dict:
        """``{thruster: confidence}`` of the final estimate, as in the last step record (null: never
        any evidence while so named)."""
        out = {}
        for j, e in sorted(self._estimate(controller).items()):
            kind, c = self._last.get(int(j), (None, float("nan")))
            out[str(j)] = c if (kind == e.kind and math.isfinite(c)) else None
        return out


class _SigintBetweenSteps:
    """SIGINT held back (blocked) through every flight step and delivered between steps.

    OSQP installs its own SIGINT handler while it solves: a Ctrl-C then either ends the solve as
    "interrupted" (which a controller could take for a solver fault) or, when the solve ends
    before OSQP looks at its flag, is lost altogether. And a Ctrl-C that arrives while C code
    calls back into Python is lost too: the FCL broadphase's
    callback (``safety.world``, from the monitor's clearance check) raised the
    ``KeyboardInterrupt`` inside python-fcl, which printed it and went on, and the flight ran to
    its end and exited 0 (``tests/test_cli_run.py``, the interrupt 5 s into a run). Blocked, the
    signal stays pending; :meth:`deliver` unblocks it once per step, at the top of the loop, where
    Python's handler raises ``KeyboardInterrupt`` in plain Python code. :meth:`restore` puts the
    thread's mask back (also when the flight raises).
    """

    def __init__(self):
        self.old = None
        if hasattr(signal, "pthread_sigmask"):
            self.old = signal.pthread_sigmask(signal.SIG_BLOCK, {signal.SIGINT})

    def deliver(self) -> None:
        if self.old is not None and signal.SIGINT not in self.old:
            signal.pthread_sigmask(signal.SIG_SETMASK, self.old)  # a pending Ctrl-C is delivered now
            signal.pthread_sigmask(signal.SIG_BLOCK, {signal.SIGINT})

    def restore(self) -> None:
        if self.old is not None:
            signal.pthread_sigmask(signal.SIG_SETMASK, self.old)
            self.old = None


def mission_warnings(mission: Mission) -> list[str]:
    """``sim.files.mission_warnings``: what is valid in the mission but will not fly as written
    (a linger that delays the schedule, a leg through a body), ``<field path>: <what>`` each."""
    try:
        from .files import mission_warnings as warnings_of
    except ImportError:  # an older sim.files without it
        return []
    return [str(w) for w in warnings_of(mission)]


def _interrupted(info) -> bool:
    """The step's solve says the solver itself caught an interrupt (OSQP's "interrupted")."""
    res = getattr(info, "result", None)
    status = str(getattr(getattr(res, "status", None), "value", "")).lower()
    message = str(getattr(res, "message", "") or "").lower()
    return "interrupt" in status or "interrupt" in message


def _step_stats(arr: np.ndarray) -> dict:
    if not np.any(np.isfinite(arr)):
        return {"p50": None, "p99": None, "max": None}
    return {"p50": float(np.nanpercentile(arr, 50)), "p99": float(np.nanpercentile(arr, 99)), "max": float(np.nanmax(arr))}


def _untimed(v):
    """``v`` without the wall-clock entries (see :data:`_WALL_CLOCK_KEYS`)."""
    if isinstance(v, dict):
        return {k: _untimed(x) for k, x in v.items() if k not in _WALL_CLOCK_KEYS}
    if isinstance(v, (list, tuple)):
        return [_untimed(x) for x in v]
    return v


def _holds(mission, controller, times, states):
    """Largest distance from each point over its scheduled hold window (from its latest scheduled
    arrival: a resume re-times the points still to come, and its schedule no longer has the
    points already passed, so the mission-indexed ``controller.arrivals`` is used)."""
    arrivals = controller.arrivals
    out = []
    for i, pt in enumerate(mission.points):
        if pt.t_l <= 0:
            continue
        t0 = arrivals[i]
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


class OutputError(Exception):
    """The output folder cannot be used (exit 2, ``error: (command line): --out: ...``)."""


def _nonempty_dir(p: Path) -> bool:
    return p.is_dir() and any(p.iterdir())


def prepare_output(out, *, fresh: bool = False) -> Path:
    """Check the output folder before flying; returns the folder the run will be moved to.

    A folder that already holds files is never overwritten: with ``fresh=False`` (an ``--out``
    the user named) that is an :class:`OutputError`; with ``fresh=True`` (the default
    ``runs/<mission name>``) the first free ``<name>-2``, ``<name>-3``, ... is used instead. An
    empty string, an existing file or device, a path under a file, or a folder that cannot be
    created or written to is an :class:`OutputError`. The check writes and removes a probe
    folder beside the target (and the parents it had to create, when they stay empty).
    """
    if out is None or str(out).strip() == "":
        raise OutputError("is empty (give a folder, e.g. --out runs/my-flight)")
    target = Path(out)
    if fresh:
        base, k = target, 2
        while target.exists() and (not target.is_dir() or _nonempty_dir(target)):
            target = base.with_name(f"{base.name}-{k}")
            k += 1
    if target.exists() or target.is_symlink():
        if not target.is_dir():
            raise OutputError(f"{target} exists and is not a folder")
        if _nonempty_dir(target):
            raise OutputError(f"{target} already holds files (an earlier run's results are never overwritten; "
                              "remove it or choose another folder)")
    created = []
    try:
        parent = target.parent
        missing = []
        while not parent.exists():
            missing.append(parent)
            if parent.parent == parent:
                break
            parent = parent.parent
        if parent.exists() and not parent.is_dir():
            raise OutputError(f"{parent} is not a folder, so {target} cannot be created under it")
        for d in reversed(missing):
            d.mkdir()
            created.append(d)
        probe = Path(tempfile.mkdtemp(prefix=f".{target.name}.check-", dir=target.parent))
        try:
            (probe / "probe").write_bytes(b"ok")
        finally:
            shutil.rmtree(probe, ignore_errors=True)
    except OutputError:
        _remove_empty(created)
        raise
    except OSError as exc:
        _remove_empty(created)
        raise OutputError(f"{target} cannot be written: {exc.strerror or exc}") from None
    _remove_empty(created)  # made again when the results are written
    return target


def _remove_empty(dirs) -> None:
    for d in reversed(list(dirs)):
        try:
            d.rmdir()
        except OSError:
            pass


def write_outputs(result: FlightResult, out: Path, *, figures_of=None):
    """Write ``summary.json``, ``trajectory.csv`` and ``events.json`` into the folder ``out``.

    ``figures_of``: the flown :class:`~qpmpc.Mission`, to draw the flight's figures beside them
    (``sim.figures``: clearance, keep-in, limits, thrusters, state timeline, 3-D view; PNG);
    None writes no figures (campaigns).

    Everything goes into a temporary folder beside ``out`` first, moved into place at the end
    (one rename), so ``out`` holds either the whole run or nothing, even when interrupted.
    ``out`` may exist only as an empty folder: an earlier run's results are never overwritten
    (:class:`OutputError`).
    """
    out = Path(out)
    if out.exists() and (not out.is_dir() or _nonempty_dir(out)):
        raise OutputError(f"{out} already holds files (an earlier run's results are never overwritten)")
    out.parent.mkdir(parents=True, exist_ok=True)
    tmp = Path(tempfile.mkdtemp(prefix=f".{out.name}.partial-", dir=out.parent))
    try:
        with open(tmp / "summary.json", "w") as f:
            json.dump(_jsonable(result.summary), f, indent=2)
        with open(tmp / "trajectory.csv", "w", newline="") as f:
            w = csv.writer(f)
            w.writerow(result.columns)
            for r in result.rows:
                w.writerow([f"{v:.9g}" if isinstance(v, float) else v for v in r])
        with open(tmp / "events.json", "w") as f:
            json.dump(_jsonable(result.events), f, indent=2)
        if figures_of is not None:
            from .figures import write_flight_figures

            write_flight_figures(tmp, figures_of, interactive=False)
        os.chmod(tmp, 0o755)  # mkdtemp makes it private; a results folder is an ordinary one
        if out.is_dir():
            out.rmdir()  # empty (checked above); fails if something appeared meanwhile
        os.rename(tmp, out)
    except BaseException:
        shutil.rmtree(tmp, ignore_errors=True)
        raise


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


RATE_RANGE_HZ = (1.0, 200.0)  #: accepted --rate [Hz]


def add_arguments(r) -> None:
    """Arguments of ``qpmpc run``."""
    r.description = ("Fly MISSION closed-loop in the MuJoCo plant and write summary.json, trajectory.csv and "
                     "events.json. Results are written to a temporary folder and moved into place at the end; "
                     "an earlier run's folder is never overwritten.")
    r.add_argument("mission")
    r.add_argument("--mode", choices=["flyby", "linger"])
    r.add_argument("--fail", default="", help="comma-separated thruster indices that fail, e.g. 0,2,7,9")
    r.add_argument("--fail-at", type=float, default=None, help="fault onset [s] (default 0; needs --fail and must "
                   "lie before the run's end)")
    r.add_argument("--fail-kind", choices=list(FAIL_KINDS), default="off",
                   help="off: stuck off (0 N, default); on: stuck on (full thrust); scale: force times --fail-scale")
    r.add_argument("--fail-scale", type=float, default=None,
                   help=f"factor of a --fail-kind scale fault, in [0, {FAIL_SCALE_MAX:g}]")
    r.add_argument("--tell-controller", action="store_true",
                   help="tell the controller the injected stuck-off thrusters at the onset (a reference case)")
    r.add_argument("--no-monitor", action="store_true")
    r.add_argument("--no-recovery", action="store_true",
                   help="on a monitor trigger hold to the end (no identification, no resume; default: recover "
                   "when the identified vehicle is certified, docs/recovery.md)")
    r.add_argument("--seed", type=int, default=0, help="seed (an integer >= 0)")
    r.add_argument("--max-time", type=float, default=None, help="simulated time limit [s]")
    r.add_argument("--settle", type=float, default=0.0, metavar="S",
                   help="a flight the monitor latched that is not held at rest at the time limit flies on, up to S "
                   "seconds longer, until the hold has kept it at rest (default 0: it ends at the limit)")
    r.add_argument("--out", default=None,
                   help="output folder (default runs/<mission name>; when that holds an earlier run, the first "
                   "free runs/<mission name>-2, -3, ... is used and named). A named --out that already holds "
                   "files is refused (exit 2): runs are never overwritten")
    r.add_argument("--no-figures", action="store_true",
                   help="write no figures (PNG) beside the results (they take a few seconds)")
    r.add_argument("--no-timing", action="store_true",
                   help="leave the wall clock out: trajectory.csv's step_ms column is 0 and the summary's "
                   "timings are null, so identical runs give byte-identical files")
    r.add_argument("--rate", type=float, default=None,
                   help=f"control rate [Hz] (default 10, within [{RATE_RANGE_HZ[0]:g}, {RATE_RANGE_HZ[1]:g}])")
    r.add_argument("--horizon", type=int, default=None)
    r.add_argument("--wall-clock-deadline", action="store_true",
                   help="let the monitor judge controller step times against the period (host-dependent)")
    r.add_argument("--draw", default=None, metavar="FILE",
                   help="one flight's dispersions (initial-state, mass/inertia and navigation errors), as a campaign "
                   "writes them (docs/campaign.md)")


def _cmd(flag: str, message: str) -> str:
    return f"error: (command line): {flag}: {message}"


def run_main(args) -> int:
    from .files import load_mission

    mission = load_mission(args.mission, mode=args.mode)  # InputError -> exit 2 in sim.cli
    problems = []
    fail = parse_fail(args.fail, mission.vehicle.n_thrusters, problems)
    given_fail = bool(args.fail.strip()) if isinstance(args.fail, str) else bool(args.fail)
    fail_at = 0.0 if args.fail_at is None else args.fail_at
    if args.fail_at is not None:
        if not given_fail:
            problems.append(_cmd("--fail-at", "given without --fail (there is no fault to start)"))
        elif not (math.isfinite(fail_at) and fail_at >= 0):
            problems.append(_cmd("--fail-at", f"must be a finite time >= 0 [s], got {fail_at}"))
    if args.fail_kind != "off" and not given_fail:
        problems.append(_cmd("--fail-kind", "given without --fail (there is no fault)"))
    fail_scale = 1.0
    if args.fail_scale is not None:
        if args.fail_kind != "scale":
            problems.append(_cmd("--fail-scale", "needs --fail-kind scale"))
        elif not (math.isfinite(args.fail_scale) and 0.0 <= args.fail_scale <= FAIL_SCALE_MAX):
            problems.append(_cmd("--fail-scale", f"must be a factor within [0, {FAIL_SCALE_MAX:g}], got {args.fail_scale}"))
        else:
            fail_scale = float(args.fail_scale)
    elif args.fail_kind == "scale":
        problems.append(_cmd("--fail-kind", "scale needs --fail-scale F (the factor of the failed thrusters' force)"))
    if getattr(args, "tell_controller", False):
        if not given_fail:
            problems.append(_cmd("--tell-controller", "given without --fail (there is no fault to tell)"))
        elif args.fail_kind != "off":
            problems.append(_cmd("--tell-controller", "only stuck-off faults can be told to the controller "
                                 f"(it plans without them), not --fail-kind {args.fail_kind}"))
    if args.seed < 0:
        problems.append(_cmd("--seed", f"must be an integer >= 0, got {args.seed}"))
    if args.max_time is not None and not (math.isfinite(args.max_time) and args.max_time > 0):
        problems.append(_cmd("--max-time", f"must be a finite time > 0 [s], got {args.max_time}"))
    settle = float(getattr(args, "settle", 0.0) or 0.0)
    if not (math.isfinite(settle) and 0.0 <= settle <= SETTLE_MAX_S):
        problems.append(_cmd("--settle", f"must be a finite time within [0, {SETTLE_MAX_S:g}] s, got {settle}"))
    if args.rate is not None and not (math.isfinite(args.rate) and RATE_RANGE_HZ[0] <= args.rate <= RATE_RANGE_HZ[1]):
        problems.append(_cmd("--rate", f"must be within [{RATE_RANGE_HZ[0]:g}, {RATE_RANGE_HZ[1]:g}] Hz, got {args.rate}"))
    if args.horizon is not None and not 2 <= args.horizon <= 400:
        problems.append(_cmd("--horizon", f"must be within [2, 400], got {args.horizon}"))
    if not problems and given_fail and fail and args.fail_at is not None:
        t_end = args.max_time if args.max_time is not None else default_max_time(mission)
        if fail_at >= t_end:
            src = "--max-time" if args.max_time is not None else "the default time limit"
            problems.append(_cmd("--fail-at", f"the onset {fail_at:g} s is not before the run's end ({t_end:g} s, {src}): "
                                 "the fault would never act"))
    out = None
    if not problems:
        try:
            if args.out is not None:
                out = prepare_output(args.out)
            else:
                out = prepare_output(Path("runs") / mission.name, fresh=True)
        except OutputError as exc:
            problems.append(_cmd("--out", str(exc)))
    if problems:
        print("\n".join(problems), file=sys.stderr)
        return 2
    # once, for the mission as flown (a linger file flown --mode flyby has no linger warnings)
    warnings = mission_warnings(mission.with_mode(args.mode) if args.mode else mission)
    for w in warnings:
        print(f"warning: {args.mission}: {w}", file=sys.stderr)
    cfg = FlightConfig(mode=args.mode, fail=fail, fail_at=fail_at, fail_kind=args.fail_kind, fail_scale=fail_scale,
                       monitor=not args.no_monitor, recovery=not getattr(args, "no_recovery", False),
                       seed=args.seed, max_time=args.max_time, settle=settle,
                       rate_hz=args.rate or 10.0, horizon=args.horizon, progress=True,
                       tell_controller=bool(getattr(args, "tell_controller", False)), timing=not args.no_timing,
                       wall_clock_deadline=args.wall_clock_deadline,
                       **dispersion.draw_kwargs(getattr(args, "draw", None)))  # InputError -> exit 2
    try:
        result = fly(mission, cfg, warnings=warnings)
    except PlantDiverged as exc:
        print(f"error: simulation: {exc}; the flight is not physical, no results written", file=sys.stderr)
        return 1
    result.summary["mission_file"] = os.path.abspath(args.mission)  # the report re-reads it (geometry, provenance)
    write_outputs(result, out, figures_of=None if args.no_figures else mission)
    s = result.summary

    def ms(v):
        return "-" if v is None else f"{v:.2f}ms"

    print(f"{s['mission']} ({s['mode']}): completed={s['completed']} collided={s['collided']} "
          f"time={s['inspect_time_s']:.1f}s lateral mean={s['lateral_dev_mean_m']:.4f}m max={s['lateral_dev_max_m']:.4f}m "
          f"impulse={s['impulse_Ns']:.2f}Ns clearance={s['min_clearance_m']:.3f}m keep-out={s['keepout_violation_m']:.3g}m "
          f"keep-in={s['keepin_violation_m']:.3g}m step p50={ms(s['step_ms']['p50'])} p99={ms(s['step_ms']['p99'])} "
          f"qp_failures={s['qp_failures']} monitor={'triggered: ' + str(s['monitor']['reason']) if s['monitor']['triggered'] else ('on' if s['monitor']['enabled'] else 'off')}"
          + (f" recovered={s['recovered']} triggers={len(s['monitor']['triggers'])} resumes={len(s['monitor']['resumes_s'])}"
             if s['monitor']['triggered'] else ""))
    if args.out is None and out != Path("runs") / mission.name:
        print(f"runs/{mission.name} holds an earlier run (never overwritten): writing to {out} instead")
    print(f"results in {out}/ (summary.json, trajectory.csv, events.json{'' if args.no_figures else ', figures *.png'})")
    return 0


main = run_main
