"""Figures of one flight, drawn from what ``qpmpc run`` wrote (``summary.json``, ``trajectory.csv``,
``events.json``) and the mission (for the station, the keep-outs and the tube).

:func:`write_flight_figures` writes into the run folder:

============== ===============================================================================
file            shows
============== ===============================================================================
clearance.png   sphere clearance to the true shapes against time, with the monitor's triggers
                (``safety.margins``); distance of the centre outside the nearest keep-out
                ellipsoid, with the planner's margin (``MPCSettings().keepout_margin``)
keepin.png      lateral deviation from the path against the keep-in radius, the planner's
                inscribed polygon and the monitor's tolerance
limits.png      largest velocity component and speed against ``v_max``; largest body-rate
                component against ``w_max``
thrusters.png   applied force of each thruster against time (heat map); failed ones marked
timeline.png    controller / monitor state against time, QP steps not solved, and the events
                (fault onset, monitor trigger, every later monitor event, first hold)
view3d.png      3-D view: true shapes, keep-out ellipsoids, keep-in tube and the flown path
view3d.html     the same 3-D view, interactive (plotly, the library embedded: opens offline)
============== ===============================================================================

Every figure marks the same event times (:func:`flight_events`), which the report also prints.
The monitor's margins are read from ``safety.margins`` and the planner's from
``qpmpc.mpc.MPCSettings`` (their defaults: a flight with other settings is not recorded in the
summary).
"""

from __future__ import annotations

import csv
import json
import math
import os
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from .files import InputError, Problem
from .metrics import ellipsoid_distance  # signed distance to an ellipsoid (also sim.figures.ellipsoid_distance)

#: PNG files written by :func:`write_flight_figures`, in reading order, with their captions.
_LINES = " (vertical lines: fault onset red dashed, monitor trigger orange, later monitor events grey, hold purple)"
FIGURES = {
    "timeline.png": "controller and monitor state, QP steps not solved, and events",
    "clearance.png": "clearance to the true shapes and distance outside the keep-out ellipsoids, with margins" + _LINES,
    "keepin.png": "lateral deviation against the keep-in radius" + _LINES,
    "limits.png": "speed and body rate against their limits" + _LINES,
    "thrusters.png": "applied force of each thruster" + _LINES,
    "view3d.png": "true shapes, keep-out ellipsoids, keep-in tube and the flown path",
}
INTERACTIVE = "view3d.html"

REQUIRED_COLUMNS = ("t", "x", "y", "z", "qx", "qy", "qz", "qw", "vx", "vy", "vz", "wx", "wy", "wz", "state")
STATE_COLORS = {"nominal": "#4c9a2a", "degraded": "#e0b000", "brake": "#d9480f", "turn": "#f08c00",
                "hold": "#c92a2a", "identify": "#7048e8", "resume": "#1c7ed6", "recover": "#1c7ed6"}
_DPI = 72
_MAX_PLOT_POINTS = 1500     # time series are thinned to this many samples for drawing
_MAX_3D_POINTS = 600        # the flown path in the interactive view


# --------------------------------------------------------------------------------------------
# reading a run folder
# --------------------------------------------------------------------------------------------
@dataclass
class Run:
    """A run folder as read: the summary, the trajectory's columns and the monitor's events."""

    path: Path
    summary: dict
    columns: dict          # numeric columns: name -> (T,) float array
    states: list           # the ``state`` column
    qp_status: list        # the ``qp_status`` column ("" while latched), or [] when not logged
    events: list           # events.json: [{"t", "reason", "figures"}]
    thrusters: int = 0
    extra: dict = field(default_factory=dict)

    @property
    def t(self) -> np.ndarray:
        return self.columns["t"]

    def col(self, name: str) -> np.ndarray | None:
        return self.columns.get(name)

    @property
    def forces(self) -> np.ndarray:
        return np.stack([self.columns[f"f{i}"] for i in range(self.thrusters)], axis=1) if self.thrusters else np.zeros((len(self.t), 0))


def _read_json(path: Path, problems: list, what: str):
    try:
        with open(path, encoding="utf-8") as f:
            return json.load(f)
    except FileNotFoundError:
        problems.append(Problem(str(path), "(file)", f"missing: a {what} has this file"))
    except (OSError, UnicodeDecodeError) as exc:
        problems.append(Problem(str(path), "(file)", f"cannot be read: {exc}"))
    except json.JSONDecodeError as exc:
        problems.append(Problem(str(path), f"(line {exc.lineno})", f"not valid JSON: {exc.msg}"))
    return None


def read_run(run_dir) -> Run:
    """Read a ``qpmpc run`` folder; :class:`sim.files.InputError` naming the file and field when it is not one."""
    d = Path(run_dir)
    problems: list = []
    if not d.is_dir():
        raise InputError([Problem(str(d), "(folder)", "not a folder" if d.exists() else "no such folder")])
    summary = _read_json(d / "summary.json", problems, "run folder")
    if summary is not None and not isinstance(summary, dict):
        problems.append(Problem(str(d / "summary.json"), "(top level)", f"expected an object, got {type(summary).__name__}"))
        summary = None
    if summary is not None:
        for key, types in (("mission", str), ("completed", bool)):
            if key not in summary:
                problems.append(Problem(str(d / "summary.json"), key, "missing"))
            elif not isinstance(summary[key], types):
                problems.append(Problem(str(d / "summary.json"), key, f"expected {types.__name__}, got {type(summary[key]).__name__}"))
    events = []
    if (d / "events.json").exists():
        ev = _read_json(d / "events.json", problems, "run folder")
        if ev is not None and not isinstance(ev, list):
            problems.append(Problem(str(d / "events.json"), "(top level)", f"expected a list, got {type(ev).__name__}"))
        elif ev is not None:
            for i, e in enumerate(ev):
                if not isinstance(e, dict):
                    problems.append(Problem(str(d / "events.json"), f"[{i}]", f"expected an object, got {type(e).__name__}"))
                elif _num(e.get("t")) is not None:  # an event at a non-finite time (written as null) has no place on a timeline
                    events.append(e)
    traj = d / "trajectory.csv"
    if not traj.exists() and (d / "trajectory.csv.gz").is_file():
        traj = d / "trajectory.csv.gz"  # a compressed copy (docs/evidence keeps its trajectories so)
    columns, states, qp_status, n_thr = _read_trajectory(traj, problems)
    if problems:
        raise InputError(problems)
    return Run(d, summary, columns, states, qp_status, events, n_thr)


def _read_trajectory(path: Path, problems: list):
    try:
        if path.suffix == ".gz":
            import gzip

            f = gzip.open(path, "rt", newline="", encoding="utf-8")
        else:
            f = open(path, newline="", encoding="utf-8")
    except FileNotFoundError:
        problems.append(Problem(str(path), "(file)", "missing: a run folder has this file"))
        return {}, [], [], 0
    except OSError as exc:
        problems.append(Problem(str(path), "(file)", f"cannot be read: {exc}"))
        return {}, [], [], 0
    with f:
        try:
            rows = list(csv.reader(f))
        except (csv.Error, UnicodeDecodeError, OSError, EOFError) as exc:  # OSError/EOFError: a damaged .gz
            problems.append(Problem(str(path), "(file)", f"not a CSV file: {exc}"))
            return {}, [], [], 0
    if not rows:
        problems.append(Problem(str(path), "(header)", "empty file"))
        return {}, [], [], 0
    head = rows[0]
    n0 = len(problems)
    for c in REQUIRED_COLUMNS:
        if c not in head:
            problems.append(Problem(str(path), c, "missing column"))
    n_thr = 0
    while f"f{n_thr}" in head:
        n_thr += 1
    if n_thr == 0:
        problems.append(Problem(str(path), "f0", "missing column (applied thruster forces f0 .. f{n-1})"))
    if len(rows) < 2:
        problems.append(Problem(str(path), "(rows)", "no data rows"))
    if len(problems) > n0:
        return {}, [], [], 0
    body = rows[1:]
    text_cols = {"state", "qp_status", "reason", "fault_estimate"}
    columns = {}
    idx = {c: i for i, c in enumerate(head)}
    for k, r in enumerate(body):
        if len(r) != len(head):
            problems.append(Problem(str(path), f"(row {k + 2})", f"{len(r)} fields, the header has {len(head)}"))
            return {}, [], [], 0
    for c, i in idx.items():
        if c in text_cols:
            continue
        try:
            columns[c] = np.array([float(r[i]) if r[i] != "" else np.nan for r in body])
        except ValueError:
            bad = next(k for k, r in enumerate(body) if not _is_float(r[i]))
            problems.append(Problem(str(path), c, f"row {bad + 2}: not a number: {body[bad][i][:40]!r}"))
    t = columns.get("t")
    if t is not None and (not np.all(np.isfinite(t)) or np.any(np.diff(t) < 0)):
        problems.append(Problem(str(path), "t", "times must be finite and non-decreasing"))
    states = [r[idx["state"]] for r in body]
    qp = [r[idx["qp_status"]] for r in body] if "qp_status" in idx else []
    return columns, states, qp, n_thr


def _is_float(s: str) -> bool:
    try:
        float(s)
        return True
    except ValueError:
        return s == ""


def mission_path_of(run: Run) -> Path | None:
    """The mission file a run recorded (``mission_file`` / ``mission_path`` in summary.json), if it exists."""
    for key in ("mission_file", "mission_path", "mission_source"):
        v = run.summary.get(key)
        if isinstance(v, str) and v:
            for cand in (Path(v), run.path / v):
                if cand.is_file():
                    return cand
    return None


def load_run_mission(run: Run, mission=None):
    """The mission of ``run``: ``mission`` (a Mission or a path) if given, else the recorded file, else None.

    The mode is the one flown (``summary["mode"]``)."""
    from .files import load_mission

    if mission is None:
        p = mission_path_of(run)
        if p is None:
            return None
        mission = p
    if isinstance(mission, (str, os.PathLike)):
        mission = load_mission(mission, mode=run.summary.get("mode"))
    mode = run.summary.get("mode")
    if mode and getattr(mission.mode, "value", mode) != mode:
        mission = mission.with_mode(mode)
    return mission


# --------------------------------------------------------------------------------------------
# events: the same times in every figure and in the report's text
# --------------------------------------------------------------------------------------------
@dataclass(frozen=True)
class FlightEvent:
    t: float
    kind: str      # fault | trigger | monitor | hold | resume | end
    label: str


def _num(v) -> float | None:
    return float(v) if isinstance(v, (int, float)) and not isinstance(v, bool) and math.isfinite(v) else None


def flight_events(run: Run) -> list[FlightEvent]:
    """Fault onset, monitor trigger, later monitor events, first hold and any resume, in time order."""
    s = run.summary
    out = []
    failed = s.get("failed_thrusters") or []
    t_fail = _num(s.get("fail_at_s"))
    if failed and t_fail is not None:
        kind = s.get("fail_kind") or "off"
        scale = s.get("fail_scale")
        what = f"scale {scale}" if kind == "scale" and scale is not None else f"stuck {kind}"
        out.append(FlightEvent(t_fail, "fault", f"fault onset: thruster{'s' if len(failed) > 1 else ''} "
                                                f"{', '.join(map(str, failed))} {what}"))
    mon = s.get("monitor") if isinstance(s.get("monitor"), dict) else {}
    t_trig = _num(mon.get("t_trigger_s"))
    if mon.get("triggered") and t_trig is not None:
        out.append(FlightEvent(t_trig, "trigger", f"monitor trigger: {mon.get('reason')}"))
    for e in run.events:
        te = _num(e.get("t"))
        if te is None or (t_trig is not None and abs(te - t_trig) < 1e-9 and e.get("reason") == mon.get("reason")):
            continue
        out.append(FlightEvent(te, "monitor", f"monitor event: {e.get('reason')}"))
    t = run.t
    st = run.states
    first_hold = next((k for k, v in enumerate(st) if v == "hold"), None)
    if first_hold is not None:
        out.append(FlightEvent(float(t[first_hold]), "hold", "hold (vehicle braked, holding)"))
        resume = next((k for k in range(first_hold, len(st)) if st[k] == "nominal"), None)
        if resume is not None:
            out.append(FlightEvent(float(t[resume]), "resume", "nominal flight resumed"))
    out.sort(key=lambda e: e.t)
    return out


_EVENT_STYLE = {"fault": ("#c92a2a", "--"), "trigger": ("#e8590c", "-"), "monitor": ("#868e96", ":"),
                "hold": ("#5f3dc4", "-."), "resume": ("#1c7ed6", "-.")}


def _mark_events(ax, events, *, labels=False):
    for e in events:
        c, ls = _EVENT_STYLE.get(e.kind, ("k", ":"))
        ax.axvline(e.t, color=c, ls=ls, lw=1.1, alpha=0.9, label=(e.label if labels else None))


# --------------------------------------------------------------------------------------------
# geometry helpers
# --------------------------------------------------------------------------------------------
def _keepouts(body):
    ko = body.keep_out
    if isinstance(ko, (list, tuple)):
        return list(ko)
    extra = getattr(body, "keep_outs", None)
    if isinstance(extra, (list, tuple)) and extra:
        return list(extra)
    return [ko]


def keepout_distance(mission, p: np.ndarray) -> np.ndarray:
    """Smallest signed distance of the centre to any keep-out ellipsoid's surface, per point."""
    best = np.full(len(p), np.inf)
    for b in mission.station.bodies:
        for e in _keepouts(b):
            best = np.minimum(best, ellipsoid_distance(p, e.center, e.rotation, e.semi_axes))
    return best


def _unit_sphere(nu=16, nv=10):
    u = np.linspace(0, 2 * np.pi, nu)
    v = np.linspace(0, np.pi, nv)
    return np.cos(u)[:, None] * np.sin(v)[None], np.sin(u)[:, None] * np.sin(v)[None], np.ones_like(u)[:, None] * np.cos(v)[None]


def shape_grid(body, nu=20):
    """The true shape's surface as a list of ``(X, Y, Z)`` grids in S (for surfaces and meshes)."""
    from qpmpc.station import Box, Capsule, Cylinder, Sphere

    s = body.shape
    R, c = body.rotation, body.center
    grids = []
    u = np.linspace(0, 2 * np.pi, nu)
    if isinstance(s, Sphere):
        x, y, z = _unit_sphere(nu, nu // 2)
        grids.append((s.radius * x, s.radius * y, s.radius * z))
    elif isinstance(s, (Cylinder, Capsule)):
        h = 0.5 * s.length
        zz = np.array([-h, h])
        grids.append((s.radius * np.cos(u)[:, None] * np.ones(2), s.radius * np.sin(u)[:, None] * np.ones(2), np.ones(nu)[:, None] * zz))
        if isinstance(s, Capsule):
            for sgn in (-1.0, 1.0):
                v = np.linspace(0, np.pi / 2, 5)
                grids.append((s.radius * np.cos(u)[:, None] * np.cos(v), s.radius * np.sin(u)[:, None] * np.cos(v),
                              sgn * (h + s.radius * np.sin(v)[None] * np.ones((nu, 1)))))
        else:
            rr = np.array([0.0, s.radius])
            for sgn in (-1.0, 1.0):
                grids.append((np.cos(u)[:, None] * rr, np.sin(u)[:, None] * rr, np.full((nu, 2), sgn * h)))
    elif isinstance(s, Box):
        hx, hy, hz = 0.5 * np.asarray(s.size, float)
        g = np.array([-1.0, 1.0])
        A, B = np.meshgrid(g, g, indexing="ij")
        for axis in range(3):
            for sgn in (-1.0, 1.0):
                pts = [None, None, None]
                others = [i for i in range(3) if i != axis]
                pts[axis] = np.full((2, 2), sgn)
                pts[others[0]], pts[others[1]] = A, B
                grids.append((pts[0] * hx, pts[1] * hy, pts[2] * hz))
    else:
        return []
    out = []
    for X, Y, Z in grids:
        P = np.stack([X, Y, Z], -1) @ R.T + c
        out.append((P[..., 0], P[..., 1], P[..., 2]))
    return out


def shape_mesh(body):
    """``(vertices, faces)`` of the true shape: a triangulated :func:`shape_grid`, or the body's own mesh."""
    verts = getattr(body.shape, "vertices", None)
    faces = getattr(body.shape, "faces", None)
    if verts is not None and faces is not None:
        V = np.asarray(verts, float) * float(getattr(body.shape, "scale", 1.0))
        return V @ body.rotation.T + body.center, np.asarray(faces, int)
    Vs, Fs, n0 = [], [], 0
    for X, Y, Z in shape_grid(body):
        V, F = _grid_triangles(X, Y, Z)
        Vs.append(V)
        Fs.append(F + n0)
        n0 += len(V)
    if not Vs:
        return np.zeros((0, 3)), np.zeros((0, 3), int)
    return np.concatenate(Vs), np.concatenate(Fs)


def _grid_triangles(X, Y, Z):
    nu, nv = X.shape
    V = np.stack([X.ravel(), Y.ravel(), Z.ravel()], 1)
    i, j = np.meshgrid(np.arange(nu - 1), np.arange(nv - 1), indexing="ij")
    a = (i * nv + j).ravel()
    b = a + nv
    F = np.concatenate([np.stack([a, b, a + 1], 1), np.stack([a + 1, b, b + 1], 1)])
    return V, F


def ellipsoid_grid(e, nu=18, nv=10):
    x, y, z = _unit_sphere(nu, nv)
    P = np.stack([x, y, z], -1) * np.asarray(e.semi_axes) @ e.rotation.T + e.center
    return P[..., 0], P[..., 1], P[..., 2]


def tube_grids(mission, nu=16):
    """Frustum surfaces of the keep-in tube along each leg (radius interpolated linearly)."""
    P = mission.positions
    radii = [p.r_in for p in mission.points]
    u = np.linspace(0, 2 * np.pi, nu)
    out = []
    for k in range(len(P) - 1):
        a, b = P[k], P[k + 1]
        d = b - a
        L = np.linalg.norm(d)
        if L < 1e-9:
            continue
        ax = d / L
        ref = np.array([1.0, 0, 0]) if abs(ax[0]) < 0.9 else np.array([0, 1.0, 0])
        e1 = np.cross(ax, ref)
        e1 /= np.linalg.norm(e1)
        e2 = np.cross(ax, e1)
        ring = np.cos(u)[:, None] * e1 + np.sin(u)[:, None] * e2
        G = np.stack([a + radii[k] * ring, b + radii[k + 1] * ring], 1)  # (nu, 2, 3)
        out.append((G[..., 0], G[..., 1], G[..., 2]))
    return out


def _thin(n: int, m: int) -> np.ndarray:
    return np.arange(n) if n <= m else np.unique(np.linspace(0, n - 1, m).round().astype(int))


# --------------------------------------------------------------------------------------------
# the figures
# --------------------------------------------------------------------------------------------
def _plt():
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    return plt


def _title(run: Run) -> str:
    s = run.summary
    fail = s.get("failed_thrusters") or []
    fault = f", thrusters {','.join(map(str, fail))} {s.get('fail_kind')} at {s.get('fail_at_s')} s" if fail else ", no fault"
    mon = s.get("monitor") if isinstance(s.get("monitor"), dict) else {}
    return f"{s.get('mission')} ({s.get('mode')}{fault}, monitor {'on' if mon.get('enabled') else 'off'})"


def _save(fig, path: Path) -> Path:
    fig.savefig(path, dpi=_DPI)
    _plt().close(fig)
    return path


def fig_clearance(run: Run, mission, events, path: Path) -> Path:
    from qpmpc.mpc import MPCSettings
    from safety import margins

    plt = _plt()
    t = run.t
    k = _thin(len(t), _MAX_PLOT_POINTS)
    n_ax = 2 if mission is not None else 1
    fig, axes = plt.subplots(n_ax, 1, figsize=(9, 2.7 * n_ax + 0.6), sharex=True, squeeze=False)
    ax = axes[0, 0]
    clr = run.col("clearance")
    if clr is None and mission is not None:
        from .metrics import sphere_clearance

        clr = sphere_clearance(mission, np.stack([run.col("x"), run.col("y"), run.col("z")], 1))
    if clr is not None:
        ax.plot(t[k], clr[k], color="#1c7ed6", lw=1.3, label=f"sphere clearance (true shapes), min {float(np.nanmin(clr)):.3f} m")
        ax.axhline(margins.MONITOR_CLEARANCE_M, color="#e8590c", ls="--", lw=1, label=f"monitor trigger {margins.MONITOR_CLEARANCE_M:g} m (state, braking path)")
        if margins.PLAN_CLEARANCE_M != margins.MONITOR_CLEARANCE_M:
            ax.axhline(margins.PLAN_CLEARANCE_M, color="#f08c00", ls=":", lw=1, label=f"monitor plan trigger {margins.PLAN_CLEARANCE_M:g} m")
        ax.axhline(0.0, color="k", lw=1.2, label="contact")
        lo = min(0.0, float(np.nanmin(clr))) - 0.1
        ax.set_ylim(lo, max(float(np.nanmax(clr)) * 1.05, 0.5))
    ax.set_ylabel("clearance [m]")
    _mark_events(ax, events)
    ax.legend(fontsize=7, loc="upper right")
    ax.grid(alpha=0.3)
    ax.set_title(_title(run), fontsize=9)
    if mission is not None:
        ax = axes[1, 0]
        pos = np.stack([run.col("x"), run.col("y"), run.col("z")], 1)[k]
        dko = keepout_distance(mission, pos)
        margin = MPCSettings().keepout_margin
        ax.plot(t[k], dko, color="#2b8a3e", lw=1.3, label=f"centre outside nearest keep-out ellipsoid, min {float(np.nanmin(dko)):.3f} m")
        ax.axhline(margin, color="#5f3dc4", ls="--", lw=1, label=f"planner keep-out margin {margin:g} m (MPCSettings)")
        ax.axhline(0.0, color="k", lw=1.2, label="ellipsoid surface")
        ax.set_ylim(min(-0.1, float(np.nanmin(dko)) - 0.1), max(float(np.nanmax(dko)) * 1.05, 0.5))
        ax.set_ylabel("keep-out distance [m]")
        _mark_events(ax, events)
        ax.legend(fontsize=7, loc="upper right")
        ax.grid(alpha=0.3)
    axes[-1, 0].set_xlabel("t [s]")
    fig.tight_layout()
    return _save(fig, path)


def fig_keepin(run: Run, mission, events, path: Path) -> Path:
    from qpmpc.mpc import MPCSettings
    from safety import margins

    from .metrics import polyline_distance

    plt = _plt()
    t = run.t
    k = _thin(len(t), _MAX_PLOT_POINTS)
    fig, ax = plt.subplots(figsize=(9, 3.4))
    pos = np.stack([run.col("x"), run.col("y"), run.col("z")], 1)[k]
    lat = run.col("lateral_dev")
    rad = None
    if mission is not None:
        radii = np.array([p.r_in for p in mission.points])
        lat_m, rad = polyline_distance(mission.positions, radii, pos)
        lat = lat_m
    else:
        lat = lat[k] if lat is not None else None
    if lat is not None:
        ax.plot(t[k], lat, color="#1c7ed6", lw=1.3, label=f"lateral deviation (centre to path), max {float(np.nanmax(lat)):.3g} m")
    if rad is not None:
        m = MPCSettings().tube_sides
        ax.plot(t[k], rad, color="k", lw=1.2, label="keep-in radius r_in")
        ax.plot(t[k], rad * math.cos(math.pi / m), color="#5f3dc4", ls=":", lw=1, label=f"planner: inscribed {m}-gon")
        ax.plot(t[k], rad + margins.TUBE_TOLERANCE_M, color="#e8590c", ls="--", lw=1,
                label=f"monitor trigger r_in + {margins.TUBE_TOLERANCE_M:g} m")
    elif lat is None:
        ax.text(0.5, 0.5, "no lateral deviation logged and no mission", transform=ax.transAxes, ha="center")
    ax.set_ylim(bottom=0.0)
    ax.set_xlabel("t [s]")
    ax.set_ylabel("distance [m]")
    _mark_events(ax, events)
    ax.legend(fontsize=7, loc="center right")
    ax.grid(alpha=0.3)
    ax.set_title(_title(run), fontsize=9)
    fig.tight_layout()
    return _save(fig, path)


def _limits(run: Run, mission):
    if mission is not None:
        return float(mission.limits.v_max), float(mission.limits.w_max)
    lim = run.summary.get("limits") if isinstance(run.summary.get("limits"), dict) else {}
    return _num(lim.get("v_max")), _num(lim.get("w_max"))


def fig_limits(run: Run, mission, events, path: Path) -> Path:
    plt = _plt()
    t = run.t
    k = _thin(len(t), _MAX_PLOT_POINTS)
    v = np.stack([run.col("vx"), run.col("vy"), run.col("vz")], 1)[k]
    w = np.stack([run.col("wx"), run.col("wy"), run.col("wz")], 1)[k]
    v_max, w_max = _limits(run, mission)
    fig, (a1, a2) = plt.subplots(2, 1, figsize=(9, 5.2), sharex=True)
    a1.plot(t[k], np.abs(v).max(axis=1), color="#1c7ed6", lw=1.3, label="largest |velocity component| (S)")
    a1.plot(t[k], np.linalg.norm(v, axis=1), color="#74c0fc", lw=1, label="speed")
    a2.plot(t[k], np.abs(w).max(axis=1), color="#2b8a3e", lw=1.3, label="largest |body-rate component| (B)")
    if v_max is not None:
        a1.axhline(v_max, color="#c92a2a", ls="--", lw=1, label=f"v_max {v_max:g} m/s (per component)")
    if w_max is not None:
        a2.axhline(w_max, color="#c92a2a", ls="--", lw=1, label=f"w_max {w_max:g} rad/s (per component)")
    a1.set_ylabel("m/s")
    a2.set_ylabel("rad/s")
    a2.set_xlabel("t [s]")
    for a in (a1, a2):
        a.set_ylim(bottom=0.0)
        _mark_events(a, events)
        a.legend(fontsize=7, loc="upper right")
        a.grid(alpha=0.3)
    a1.set_title(_title(run), fontsize=9)
    fig.tight_layout()
    return _save(fig, path)


def fig_thrusters(run: Run, mission, events, path: Path) -> Path:
    plt = _plt()
    t = run.t
    F = run.forces
    n = F.shape[1]
    f_max = float(np.max(mission.vehicle.f_max)) if mission is not None else max(float(np.nanmax(F)) if F.size else 1.0, 1e-9)
    # bin time into at most ~600 columns (mean force per bin) so the image stays small
    nb = min(len(t), 600)
    edges = np.linspace(0, len(t), nb + 1).astype(int)
    img = np.stack([F[a:b].mean(axis=0) if b > a else np.zeros(n) for a, b in zip(edges[:-1], edges[1:])], 1)
    fig, ax = plt.subplots(figsize=(9, 0.25 * n + 1.6))
    dt = float(np.median(np.diff(t))) if len(t) > 1 else 0.1
    im = ax.imshow(img, aspect="auto", origin="lower", cmap="viridis", vmin=0, vmax=f_max, interpolation="nearest",
                   extent=(float(t[0]), float(t[-1]) + dt, -0.5, n - 0.5))
    ax.set_yticks(range(n))
    failed = set(run.summary.get("failed_thrusters") or [])
    ax.set_yticklabels([f"T{i}" + (" (failed)" if i in failed else "") for i in range(n)], fontsize=7)
    for lab in ax.get_yticklabels():
        if "failed" in lab.get_text():
            lab.set_color("#c92a2a")
    _mark_events(ax, events)
    cb = fig.colorbar(im, ax=ax, pad=0.01)
    cb.set_label("applied force [N]")
    ax.set_xlabel("t [s]")
    ax.set_title("applied thruster forces (as the plant gave them)", fontsize=9)
    fig.tight_layout()
    return _save(fig, path)


def state_segments(t: np.ndarray, states: list) -> list[tuple[float, float, str]]:
    """``(t_start, t_end, state)`` runs of the state column (each step lasts until the next row)."""
    if not states:
        return []
    dt = float(np.median(np.diff(t))) if len(t) > 1 else 0.1
    out = []
    a = 0
    for k in range(1, len(states) + 1):
        if k == len(states) or states[k] != states[a]:
            t_end = float(t[k]) if k < len(states) else float(t[-1]) + dt
            out.append((float(t[a]), t_end, states[a]))
            a = k
    return out


def fig_timeline(run: Run, mission, events, path: Path) -> Path:
    plt = _plt()
    from matplotlib.patches import Patch

    t = run.t
    segs = state_segments(t, run.states)
    fig, ax = plt.subplots(figsize=(9, 3.4))
    seen = {}
    for a, b, s in segs:
        c = STATE_COLORS.get(s, "#adb5bd")
        ax.broken_barh([(a, b - a)], (1.0, 0.8), facecolors=c)
        seen[s] = c
    if run.qp_status:
        bad = [float(t[k]) for k, q in enumerate(run.qp_status) if q not in ("", "solved")]
        if bad:
            ax.vlines(bad, -0.05, 0.3, color="#495057", lw=0.8)
    passed = [float(v) for v in (run.summary.get("passed_at_s") or []) if _num(v) is not None]
    if passed:
        ax.plot(passed, [0.6] * len(passed), "kv", ms=6)
        for i, tp in enumerate(passed):
            ax.text(tp, 0.75, f"P{i}", fontsize=6, ha="center")
    if run.qp_status:
        n_bad = sum(q not in ("", "solved") for q in run.qp_status)
        ax.text(float(t[0]), 0.1, f" {n_bad} steps with the QP not solved", fontsize=7, va="center", color="#495057")
    if not events:
        ax.text(0.5, -0.9, "no fault, no monitor event", transform=ax.get_yaxis_transform(), fontsize=8, ha="center", color="#495057")
    ax.set_yticks([0.1, 0.6, 1.4])
    ax.set_yticklabels(["QP not solved", "points passed", "state"])
    ax.set_ylim(-2.0, 2.0)
    dt = float(np.median(np.diff(t))) if len(t) > 1 else 0.1
    ax.set_xlim(float(t[0]), float(t[-1]) + dt)
    handles = [Patch(color=c, label=s) for s, c in seen.items()]
    for i, e in enumerate(events):
        c, ls = _EVENT_STYLE.get(e.kind, ("k", ":"))
        ax.axvline(e.t, color=c, ls=ls, lw=1.2)
        ax.text(e.t, -0.4 - 0.33 * (i % 5), f" {e.t:.1f} s {e.label}", color=c, fontsize=7, va="center",
                ha="left" if e.t < 0.7 * t[-1] else "right")
    ax.legend(handles=handles, fontsize=7, loc="upper right", ncol=max(1, len(handles)))
    ax.set_xlabel("t [s]")
    ax.set_title(_title(run), fontsize=9)
    fig.tight_layout()
    return _save(fig, path)


def _path_colors(states):
    return [STATE_COLORS.get(s, "#adb5bd") for s in states]


def fig_view3d(run: Run, mission, events, path: Path) -> Path:
    plt = _plt()
    fig = plt.figure(figsize=(8.5, 7))
    # drawn in call order (shapes, then tube, then the path on top) so the flown path is never hidden
    ax = fig.add_subplot(111, projection="3d", computed_zorder=False)
    ax.view_init(elev=22, azim=-110)
    pos = np.stack([run.col("x"), run.col("y"), run.col("z")], 1)
    if mission is not None:
        for b in mission.station.bodies:
            for X, Y, Z in shape_grid(b, nu=16):
                ax.plot_surface(X, Y, Z, color="0.6", alpha=0.55, linewidth=0, shade=True, axlim_clip=True)
            verts = getattr(b.shape, "vertices", None)
            if verts is not None and getattr(b.shape, "faces", None) is not None:
                V, F = shape_mesh(b)
                ax.plot_trisurf(V[:, 0], V[:, 1], V[:, 2], triangles=F, color="0.6", alpha=0.55, linewidth=0, axlim_clip=True)
            for e in _keepouts(b):
                X, Y, Z = ellipsoid_grid(e, 14, 8)
                ax.plot_wireframe(X, Y, Z, color="#e03131", lw=0.3, alpha=0.35, axlim_clip=True)
        for X, Y, Z in tube_grids(mission, 12):
            ax.plot_surface(X, Y, Z, color="#4dabf7", alpha=0.12, linewidth=0)
        P = mission.positions
        ax.plot(P[:, 0], P[:, 1], P[:, 2], "k--", lw=0.8)
        ax.scatter(P[:, 0], P[:, 1], P[:, 2], color="k", s=12)
    k = _thin(len(pos), _MAX_PLOT_POINTS)
    segs = state_segments(run.t[k], [run.states[i] for i in k])
    tk = run.t[k]
    for a, b, s in segs:
        m = (tk >= a - 1e-9) & (tk <= b + 1e-9)
        q = pos[k][m]
        ax.plot(q[:, 0], q[:, 1], q[:, 2], color=STATE_COLORS.get(s, "#adb5bd"), lw=2.5, label=None)
    # zoom on the flight: the flown path and the inspection points, plus a few metres around
    focus = [pos] + ([mission.positions] if mission is not None else [])
    allp = np.concatenate(focus)
    lo, hi = allp.min(axis=0) - 3.0, allp.max(axis=0) + 3.0
    ax.set_xlim(lo[0], hi[0])
    ax.set_ylim(lo[1], hi[1])
    ax.set_zlim(lo[2], hi[2])
    ax.set_box_aspect(hi - lo)
    ax.set_xlabel("x [m]")
    ax.set_ylabel("y [m]")
    ax.set_zlabel("z [m]")
    ax.set_title(_title(run) + "\ngrey: true shapes, red: keep-out ellipsoids, blue: keep-in tube, path coloured by state", fontsize=8)
    fig.tight_layout()
    return _save(fig, path)


def plotly_view3d(run: Run, mission, *, max_points: int = _MAX_3D_POINTS):
    """The interactive 3-D view as a plotly Figure (path thinned to ``max_points``)."""
    import plotly.graph_objects as go

    traces = []
    if mission is not None:
        for i, b in enumerate(mission.station.bodies):
            V, F = shape_mesh(b)
            if len(F):
                traces.append(go.Mesh3d(x=_r(V[:, 0]), y=_r(V[:, 1]), z=_r(V[:, 2]), i=F[:, 0], j=F[:, 1], k=F[:, 2],
                                        color="#adb5bd", opacity=1.0, flatshading=True, name=b.name,
                                        legendgroup="shapes", showlegend=(i == 0), hoverinfo="name"))
        for i, b in enumerate(mission.station.bodies):
            for e in _keepouts(b):
                X, Y, Z = ellipsoid_grid(e, 16, 9)
                V, F = _grid_triangles(X, Y, Z)
                traces.append(go.Mesh3d(x=_r(V[:, 0]), y=_r(V[:, 1]), z=_r(V[:, 2]), i=F[:, 0], j=F[:, 1], k=F[:, 2],
                                        color="#e03131", opacity=0.12, name="keep-out ellipsoids", legendgroup="ko",
                                        showlegend=(i == 0), hoverinfo="name"))
        for i, (X, Y, Z) in enumerate(tube_grids(mission, 16)):
            V, F = _grid_triangles(X, Y, Z)
            traces.append(go.Mesh3d(x=_r(V[:, 0]), y=_r(V[:, 1]), z=_r(V[:, 2]), i=F[:, 0], j=F[:, 1], k=F[:, 2],
                                    color="#4dabf7", opacity=0.10, name="keep-in tube", legendgroup="tube",
                                    showlegend=(i == 0), hoverinfo="name"))
        P = mission.positions
        traces.append(go.Scatter3d(x=_r(P[:, 0]), y=_r(P[:, 1]), z=_r(P[:, 2]), mode="markers+lines", name="inspection points",
                                   line=dict(color="black", dash="dash", width=2), marker=dict(size=3, color="black")))
    pos = np.stack([run.col("x"), run.col("y"), run.col("z")], 1)
    k = _thin(len(pos), max_points)
    tk = run.t[k]
    for a, b, s in state_segments(tk, [run.states[i] for i in k]):
        m = (tk >= a - 1e-9) & (tk <= b + 1e-9)
        q = pos[k][m]
        traces.append(go.Scatter3d(x=_r(q[:, 0]), y=_r(q[:, 1]), z=_r(q[:, 2]), mode="lines", name=f"flown: {s}",
                                   line=dict(color=STATE_COLORS.get(s, "#adb5bd"), width=5), legendgroup=s,
                                   text=[f"t={v:.1f} s" for v in tk[m]], hoverinfo="text"))
    fig = go.Figure(traces)
    # zoom on the flight (path and inspection points + 3 m); the station beyond is clipped
    focus = np.concatenate([pos] + ([mission.positions] if mission is not None else []))
    lo, hi = focus.min(axis=0) - 3.0, focus.max(axis=0) + 3.0
    span = hi - lo
    axes = {f"{a}axis": dict(range=[float(lo[i]), float(hi[i])], title=f"{a} [m]") for i, a in enumerate("xyz")}
    camera = dict(eye=dict(x=0.5, y=-1.5, z=0.6))   # from -y, as the PNG: the route side of the station
    fig.update_layout(scene=dict(aspectmode="manual", aspectratio=dict(zip("xyz", (span / span.max()).tolist())),
                                 camera=camera, **axes),
                      margin=dict(l=0, r=0, t=30, b=0), height=560, title=dict(text=_title(run), font=dict(size=12)),
                      legend=dict(font=dict(size=10)))
    return fig


def _r(a):
    return np.round(np.asarray(a, float), 3)


def write_flight_figures(run_dir, mission=None, *, interactive: bool = True) -> list[Path]:
    """Write the flight's figures (the PNGs of :data:`FIGURES`, and ``view3d.html``) into ``run_dir``.

    ``mission``: a :class:`qpmpc.Mission` or a mission file; when None, the file recorded in
    summary.json (if any). Without a mission the figures that need the station or the tube show
    what the logs alone give. Returns the paths written.
    """
    run = read_run(run_dir)
    mission = load_run_mission(run, mission)
    events = flight_events(run)
    d = Path(run_dir)
    makers = {"timeline.png": fig_timeline, "clearance.png": fig_clearance, "keepin.png": fig_keepin,
              "limits.png": fig_limits, "thrusters.png": fig_thrusters, "view3d.png": fig_view3d}
    out = [makers[name](run, mission, events, d / name) for name in FIGURES]
    if interactive:
        fig = plotly_view3d(run, mission)
        html = fig.to_html(full_html=True, include_plotlyjs=True)
        (d / INTERACTIVE).write_text(html, encoding="utf-8")
        out.append(d / INTERACTIVE)
    return out
