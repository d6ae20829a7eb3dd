"""``qpmpc check FILE`` and the warnings about missions that are valid but will not fly as written."""

from __future__ import annotations

import math
import os
import sys

import numpy as np

from qpmpc import Box, Capsule, Cylinder, Mission, Mode, Sphere, Station, Vehicle

from ..metrics import polyline_distance
from ._errors import Problem, clean
from ._load import (
    BUILTIN_STATIONS,
    BUILTIN_VEHICLES,
    MissionInfo,
    Problems,
    StationInfo,
    _read,
    builtin,
    default_vehicle,
    load_mission_into,
    load_station_into,
    load_vehicle_into,
    quiet,
)

# --------------------------------------------------------------------------------------------
# warnings
# --------------------------------------------------------------------------------------------


def _segment_distance(body, a: np.ndarray, b: np.ndarray) -> tuple[float, float]:
    """Smallest signed distance from the segment ``a -> b`` to the body's true shape, and where
    (the fraction along the segment). The signed distance to a convex shape is convex, so along a
    segment it has one minimum: golden-section search to 1e-9 of the segment."""
    lo, hi = 0.0, 1.0
    g = (np.sqrt(5.0) - 1.0) / 2.0

    def f(s):
        return float(body.signed_distance(a + s * (b - a)))

    x1, x2 = hi - g * (hi - lo), lo + g * (hi - lo)
    f1, f2 = f(x1), f(x2)
    for _ in range(60):
        if f1 <= f2:
            hi, x2, f2 = x2, x1, f1
            x1 = hi - g * (hi - lo)
            f1 = f(x1)
        else:
            lo, x1, f1 = x1, x2, f2
            x2 = lo + g * (hi - lo)
            f2 = f(x2)
    cands = [(f(0.0), 0.0), (f(1.0), 1.0), (f1, x1), (f2, x2)]
    return min(cands)


def _bounding_radius(shape) -> float:
    """The radius of a ball about the body's centre that holds its shape (infinite for a shape
    of another kind, e.g. a mesh of sim.autonomy: its legs are always searched)."""
    if isinstance(shape, Sphere):
        return float(shape.radius)
    if isinstance(shape, Capsule):
        return float(shape.radius + 0.5 * shape.length)
    if isinstance(shape, Cylinder):
        return float(np.hypot(shape.radius, 0.5 * shape.length))
    if isinstance(shape, Box):
        return float(0.5 * np.linalg.norm(shape.size))
    return float("inf")


def mission_warnings(mission: Mission) -> list[str]:
    """What is valid but will not fly as written, one ``<field path>: <what>`` string each:

    * linger mode: a linger time that ends after the next point's arrival time (the schedule
      slips by at least the difference);
    * any mode: a leg (the straight segment between two consecutive points) that passes through a
      station body's true shape, or closer to it than the vehicle radius (the planner must leave
      the straight line, within the keep-in tube, or fail).

    ``qpmpc check`` prints them as ``warning: <file>: <field path>: <what>`` on stderr (exit 0);
    a flight can report them in its summary.
    """
    out: list[str] = []
    pts = mission.points
    if mission.mode is Mode.LINGER:
        for i in range(len(pts) - 1):
            a, b = pts[i], pts[i + 1]
            end = a.t + a.t_l
            if end > b.t:
                out.append(f"inspection_points[{i}].t_l: the linger of {a.t_l:g} s ends at t = {end:g} s, after the "
                           f"arrival time {b.t:g} s of inspection_points[{i + 1}]: the schedule is delayed by at "
                           f"least {end - b.t:g} s")
    rho = mission.vehicle.radius
    for i in range(len(pts) - 1):
        a, b = pts[i].r, pts[i + 1].r
        for body in mission.station.bodies:
            # the shape lies in its bounding ball: a leg that clears the ball by the vehicle radius
            # clears the shape (and gives no warning); the search below is then not needed
            # (a zero-length leg is at an infinite distance for polyline_distance: searched)
            c, _ = polyline_distance(np.array([a, b]), np.zeros(2), np.asarray(body.center, float)[None])
            if math.isfinite(float(c[0])) and float(c[0]) - _bounding_radius(body.shape) >= rho:
                continue
            d, s = _segment_distance(body, a, b)
            if d < 0.0:
                out.append(f"inspection_points[{i + 1}]: the leg from inspection_points[{i}] passes through body "
                           f"'{body.name}' ({-d:.3f} m deep, {s * 100:.0f}% along the leg): the vehicle must leave "
                           "the straight line")
            elif d < rho:
                out.append(f"inspection_points[{i + 1}]: the leg from inspection_points[{i}] passes {d:.3f} m from "
                           f"body '{body.name}' ({s * 100:.0f}% along the leg), closer than the vehicle radius "
                           f"{rho:g} m: the vehicle must leave the straight line")
    return out


# --------------------------------------------------------------------------------------------
# qpmpc check
# --------------------------------------------------------------------------------------------

def _kind_of(doc: dict) -> str | None:
    for key, kind in (("inspection_points", "mission"), ("bodies", "station"), ("thrusters", "vehicle")):
        if key in doc:
            return kind
    return None


def _shape_counts(station: Station) -> str:
    names = {Sphere: "sphere", Cylinder: "cylinder", Capsule: "capsule", Box: "box"}
    counts: dict = {}
    for b in station.bodies:
        k = names.get(type(b.shape), "mesh")
        counts[k] = counts.get(k, 0) + 1
    return ", ".join(f"{n} {k}{'es' if k in ('box', 'mesh') and n != 1 else ('s' if n != 1 else '')}" for k, n in counts.items())


def _g(x: float) -> str:
    return f"{x:.4g}"


def _station_lines(s: Station, info: StationInfo) -> list[str]:
    out = [f"{len(s.bodies)} bodies ({_shape_counts(s)})"]
    if info.derived:
        out.append(f"{info.derived} keep-out ellipsoids derived (shape grown by {_g(info.grow)} m)")
    if info.given:
        out.append(f"{info.given} keep-out ellipsoids given in the file (each checked to enclose its shape grown "
                   f"by {_g(info.grow)} m)")
    for b in s.bodies:
        if hasattr(b.shape, "faces"):  # a mesh body (issue 15): its ellipsoids and the volume they add
            from sim.autonomy.keepouts import describe_keep_outs

            out.append(describe_keep_outs(b, info.grow))
    return out


def _vehicle_line(v: Vehicle) -> str:
    ev = np.linalg.eigvalsh(v.inertia)
    lo, hi = float(v.f_max.min()), float(v.f_max.max())
    fmax = _g(lo) if lo == hi else f"{_g(lo)}..{_g(hi)}"
    extra = ""
    if v.propellant_mass is not None:
        extra += f", propellant {_g(v.propellant_mass)} kg"
    if v.camera is not None:
        c = v.camera
        extra += (f", camera along [{', '.join(_g(x) for x in c.boresight)}] ({_g(c.fov_deg)} deg, "
                  f"{_g(c.range[0])}..{_g(c.range[1])} m)")
    return (f"mass {_g(v.mass)} kg, principal inertia [{', '.join(_g(e) for e in ev)}] kg m^2, radius {_g(v.radius)} m, "
            f"isp {_g(v.isp)} s, {v.n_thrusters} thrusters (f_max {fmax} N; "
            f"rank 6, positively spanning), default limits v_max {_g(v.v_max)} m/s, w_max {_g(v.w_max)} rad/s{extra}")


def _say(text: str) -> None:
    print(clean(text, 2000))


def _summary_mission(m: Mission, path: str, info: MissionInfo) -> None:
    pts = m.positions
    _say(f"{path}: valid mission '{m.name}'")
    times = [p.t for p in m.points]
    linger = sum(p.t_l for p in m.points)
    timing = (f", arrivals t = {_g(times[0])}..{_g(times[-1])} s, lingering {_g(linger)} s in all"
              if m.mode is Mode.LINGER else " (arrival and linger times ignored)")
    _say(f"  mode {m.mode.value}, {len(m.points)} inspection points, route length {m.route_length:.2f} m{timing}")
    _say(f"  limits: v_max {_g(m.limits.v_max)} m/s, w_max {_g(m.limits.w_max)} rad/s")
    _say(f"  vehicle '{m.vehicle.name}' ({info.vehicle_ref}): {_vehicle_line(m.vehicle)}")
    _say(f"  station '{m.station.name}' ({info.station_ref}): " + "; ".join(_station_lines(m.station, info.station)))
    if m.targets:
        _say(f"  targets: {', '.join(m.targets)}")
    dist = np.stack([b.signed_distance(pts) for b in m.station.bodies])      # (bodies, points)
    lvl = np.stack([b.keep_out.level(pts) for b in m.station.bodies])
    bi, pi = np.unravel_index(np.argmin(dist), dist.shape)
    bk, pk = np.unravel_index(np.argmin(lvl), lvl.shape)
    _say(f"  closest approach at the points: inspection_points[{pi}] is {dist[bi, pi]:.2f} m from the surface of "
         f"'{m.station.bodies[bi].name}'; lowest keep-out level {lvl[bk, pk]:.3f} (inspection_points[{pk}], "
         f"'{m.station.bodies[bk].name}'; > 1 is outside)")


def add_arguments(p) -> None:
    """Arguments of ``qpmpc check``."""
    p.add_argument("file", help="a mission, station or vehicle file (or a built-in name: gateway, default)")


def check_main(args) -> int:
    """``qpmpc check FILE``: 0 and a summary on stdout if valid (warnings on stderr), 2 and error
    lines on stderr if not."""
    with quiet():
        return _check(args)


def _check(args) -> int:
    path = os.fspath(args.file)
    problems: list = []
    source, display = path, path
    builtin_kind = None
    if not os.path.lexists(path) and path in BUILTIN_STATIONS:
        source, display, builtin_kind = builtin(BUILTIN_STATIONS, path), f"builtin:{path}", "station"
    elif not os.path.lexists(path) and path in BUILTIN_VEHICLES:
        source, display, builtin_kind = builtin(BUILTIN_VEHICLES, path), f"builtin:{path}", "vehicle"
    p = Problems(display, problems)
    doc = _read(source, display, p)
    kind = None
    if doc is not None:
        kind = builtin_kind or _kind_of(doc)
        if kind is None:
            p.add("(top level)", "cannot tell the kind of file: a mission has `inspection_points`, a station "
                                 "`bodies`, a vehicle `thrusters`")
    if kind == "mission":
        info = MissionInfo()
        m = load_mission_into(path, problems, None, info, doc=doc)
        if m is not None:
            _summary_mission(m, path, info)
            for w in mission_warnings(m):
                print(f"warning: {clean(path, 300)}: {clean(w, 500)}", file=sys.stderr)
            return 0
    elif kind == "station":
        info_s = StationInfo()
        grow = default_vehicle().radius
        s = load_station_into(source, problems, grow, info_s, display=display, doc=doc)
        if s is not None:
            _say(f"{display}: valid station '{s.name}'")
            _say("  " + "; ".join(_station_lines(s, info_s)))
            _say(f"  (keep-outs use the radius {_g(grow)} m of the built-in vehicle 'default'; "
                 "in a mission they use that mission's vehicle radius)")
            lo = np.min([b.keep_out.center - np.max(b.keep_out.semi_axes) for b in s.bodies], axis=0)
            hi = np.max([b.keep_out.center + np.max(b.keep_out.semi_axes) for b in s.bodies], axis=0)
            _say(f"  extent of the keep-outs (bounding box, m): x {lo[0]:.2f}..{hi[0]:.2f}, "
                 f"y {lo[1]:.2f}..{hi[1]:.2f}, z {lo[2]:.2f}..{hi[2]:.2f}")
            return 0
    elif kind == "vehicle":
        v = load_vehicle_into(source, problems, display=display, doc=doc)
        if v is not None:
            _say(f"{display}: valid vehicle '{v.name}'")
            _say("  " + _vehicle_line(v))
            return 0
    if not problems:  # pragma: no cover - every failing path above records a problem
        problems.append(Problem(display, "(file)", "invalid"))
    for prob in problems:
        print(prob.format(), file=sys.stderr)
    return 2


main = check_main
