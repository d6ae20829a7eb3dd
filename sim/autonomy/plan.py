r"""``qpmpc plan BODY --station S --vehicle V [--mode flyby|linger] --out MISSION.yaml``.

Turns "inspect this body" into a mission file, in five steps:

1. **Candidate poses.** Anchor points are drawn on the body's inspectable surface (area-weighted,
   seeded); for each, camera positions at ``standoff`` from the anchor along its outward normal
   and along the normal tilted by ``tilt_deg`` four ways, the boresight pointing back at the
   anchor. A candidate is kept when the vehicle there clears the true geometry by its radius plus
   ``margin`` and lies outside every keep-out ellipsoid widened by ``keepout_margin``; otherwise it
   is pushed out along its direction (up to the camera's far range) until it does. Candidates
   closer than ``spacing`` to a kept one are dropped.
2. **Coverage by greedy set cover.** Each candidate sees a set of surface samples (the contract's
   rule, :mod:`sim.autonomy.coverage`); the candidate that adds the most unseen area is taken
   until ``goal`` of the inspectable area is seen or no candidate adds ``min_gain`` (the classical
   greedy ``(1 + ln n)``-approximation of the minimum set cover).
3. **A roadmap.** All kept candidates are nodes; each is joined to its ``neighbours`` nearest
   within ``edge_max`` when the segment between them clears the true geometry by the vehicle radius plus ``margin`` and
   stays outside the widened keep-outs (sampled every ``step`` metres). Shortest paths (Dijkstra)
   give the travel cost between chosen poses; unreachable chosen poses are dropped (and counted).
4. **A short route.** The chosen poses are ordered by nearest neighbour from every start, the
   shortest kept, then improved by 2-opt (an open path); each leg is expanded into its roadmap
   path, so every leg of the mission is a checked roadmap edge.
5. **Tube radii and timing.** Each leg's keep-in radius is the free space around it (the least
   clearance along it minus the vehicle radius and ``margin``), clipped to
   ``[r_in_min, r_in_max]``; a point takes the smaller radius of its two legs, so the linearly
   interpolated tube never exceeds either. Linger arrival times allow for the leg at
   ``0.8 v_max`` or the turn at ``0.6 w_max`` (whichever is slower) plus 5 s.

The planned coverage is then measured again on independent surface samples and printed.
"""

from __future__ import annotations

import itertools
import logging
import math
import os
import sys
import time
from dataclasses import dataclass

import numpy as np
from scipy.sparse import coo_matrix
from scipy.sparse.csgraph import shortest_path
from scipy.spatial import cKDTree

from qpmpc.errors import QpmpcError
from qpmpc.rotation import rot_to_quat
from qpmpc.station import Station

from .coverage import CameraSpec, CoverageModel, camera_of, visible_from
from .meshbody import body_keep_outs

log = logging.getLogger(__name__)


@dataclass(frozen=True)
class PlanSettings:
    """Tuning of the planner (see the module docstring for each step). Lengths in m."""

    standoff: float = 2.0
    tilt_deg: float = 35.0
    anchors: int = 260
    samples: int = 3000
    goal: float = 0.97
    min_gain: float = 0.002
    margin: float = 0.3
    keepout_margin: float = 0.1
    spacing: float = 0.4
    edge_max: float = 3.5
    neighbours: int = 14
    step: float = 0.1
    r_in_min: float = 0.4
    r_in_max: float = 1.0
    linger_s: float = 3.0
    seed: int = 0


@dataclass(frozen=True)
class Plan:
    """A planned route: positions ``(k, 3)`` in S, attitudes ``(k, 4)`` (B->S, scalar last), keep-in
    radii, arrival and linger times, which points were chosen for coverage (the rest are transit
    nodes), and the figures measured on the way."""

    positions: np.ndarray
    quats: np.ndarray
    r_in: np.ndarray
    t: np.ndarray
    t_l: np.ndarray
    chosen: np.ndarray
    planned_coverage: float
    dropped: int
    candidates: int
    length_m: float


# --------------------------------------------------------------------------------------------
# Geometry helpers
# --------------------------------------------------------------------------------------------

def all_keep_outs(station: Station) -> list:
    return [e for b in station.bodies for e in body_keep_outs(b)]


def _bound(body) -> tuple[np.ndarray, float]:
    """A sphere (centre, radius) that holds the body: its keep-outs hold the body grown."""
    kos = body_keep_outs(body)
    return body.center, max(float(np.linalg.norm(e.center - body.center) + e.semi_axes.max()) for e in kos)


def free_mask(station: Station, keep_outs, X: np.ndarray, clearance: float, ko_margin: float) -> np.ndarray:
    """Points ``X`` (in S) at least ``clearance`` from the true geometry and outside every keep-out
    whose semi-axes are widened by ``ko_margin``. Each body and keep-out is evaluated only at the
    points inside a bounding sphere around it (the rest are clear of it by construction)."""
    ok = np.ones(len(X), bool)
    for b in station.bodies:
        c, R = _bound(b)
        near = np.flatnonzero(ok & (np.sum((X - c) ** 2, axis=1) < (R + clearance) ** 2))
        if len(near):
            ok[near] = b.signed_distance(X[near]) >= clearance
    for e in keep_outs:
        R = float(e.semi_axes.max()) + ko_margin
        near = np.flatnonzero(ok & (np.sum((X - e.center) ** 2, axis=1) < R * R))
        if len(near):
            local = (X[near] - e.center) @ e.rotation
            ok[near] = np.sum((local / (e.semi_axes + ko_margin)) ** 2, axis=1) > 1.0
    return ok


def _segment_samples(A: np.ndarray, B: np.ndarray, step: float) -> tuple[np.ndarray, np.ndarray]:
    """Sample points of the segments ``A[i] -> B[i]`` (ends included) and the segment of each."""
    L = np.linalg.norm(B - A, axis=1)
    k = np.maximum(2, np.ceil(L / step).astype(int) + 1)
    seg = np.repeat(np.arange(len(A)), k)
    start = np.repeat(np.cumsum(k) - k, k)
    tau = (np.arange(k.sum()) - start) / np.repeat(k - 1, k)
    return A[seg] + tau[:, None] * (B - A)[seg], seg


def segments_free(station: Station, keep_outs, A, B, clearance, ko_margin, step) -> np.ndarray:
    X, seg = _segment_samples(A, B, step)
    ok = free_mask(station, keep_outs, X, clearance, ko_margin)
    return np.bincount(seg, weights=~ok, minlength=len(A)) == 0


def segments_clearance(station: Station, A, B, step, cap: float = 10.0) -> np.ndarray:
    """Least distance from the true geometry along each segment (sampled every ``step``), or
    ``cap`` [m] when larger."""
    X, seg = _segment_samples(A, B, step)
    d = np.full(len(X), cap)
    for b in station.bodies:
        c, R = _bound(b)
        near = np.flatnonzero(np.sum((X - c) ** 2, axis=1) < (R + cap) ** 2)
        if len(near):
            d[near] = np.minimum(d[near], b.signed_distance(X[near]))
    out = np.full(len(A), cap)
    np.minimum.at(out, seg, d)
    return out


def look_quaternion(b: np.ndarray) -> np.ndarray:
    """B->S attitude (scalar last) with body +x along ``b`` and body +z along station +z projected
    orthogonal to it (station +x when ``b`` is within ~8 deg of z), as the reference route."""
    x = b / np.linalg.norm(b)
    up = np.array([0.0, 0.0, 1.0])
    if abs(x @ up) > 0.99:
        up = np.array([1.0, 0.0, 0.0])
    z = up - (up @ x) * x
    z /= np.linalg.norm(z)
    return rot_to_quat(np.column_stack([x, np.cross(z, x), z]))


def _tangents(n: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    a = np.where(np.abs(n[:, 2:3]) < 0.9, np.array([[0.0, 0.0, 1.0]]), np.array([[1.0, 0.0, 0.0]]))
    t1 = np.cross(n, a)
    t1 /= np.linalg.norm(t1, axis=1, keepdims=True)
    return t1, np.cross(n, t1)


# --------------------------------------------------------------------------------------------
# Planning steps
# --------------------------------------------------------------------------------------------

def candidate_poses(model: CoverageModel, keep_outs, radius: float, s: PlanSettings, rng):
    """(positions, boresights) of the kept candidates (step 1)."""
    st, cam = model.station, model.cam
    idx = np.flatnonzero(model.inspectable)
    if not len(idx):
        return np.zeros((0, 3)), np.zeros((0, 3))
    anchors = rng.choice(idx, size=min(s.anchors, len(idx)), replace=False)
    P, N = model.samples.points[anchors], model.samples.normals[anchors]
    t1, t2 = _tangents(N)
    c, si = math.cos(math.radians(s.tilt_deg)), math.sin(math.radians(s.tilt_deg))
    dirs = [N] + [c * N + si * t for t in (t1, -t1, t2, -t2)]
    P_all = np.vstack([P] * len(dirs))
    D_all = np.vstack(dirs)
    pos = np.full(P_all.shape, np.nan)
    todo = np.ones(len(P_all), bool)
    d = max(s.standoff, cam.near + 0.05)
    while todo.any() and d <= cam.far - 0.05:
        X = P_all[todo] + d * D_all[todo]
        ok = free_mask(st, keep_outs, X, radius + s.margin, s.keepout_margin)
        where = np.flatnonzero(todo)[ok]
        pos[where] = X[ok]
        todo[where] = False
        d += 0.25
    keep = ~np.isnan(pos[:, 0])
    pos, look = pos[keep], P_all[keep] - pos[keep]
    # thin out: a candidate within `spacing` of an earlier kept one adds little
    order = rng.permutation(len(pos))
    tree = cKDTree(pos)
    taken = np.zeros(len(pos), bool)
    dead = np.zeros(len(pos), bool)
    for i in order:
        if dead[i]:
            continue
        taken[i] = True
        dead[tree.query_ball_point(pos[i], s.spacing)] = True
    pos, look = pos[taken], look[taken]
    return pos, look / np.linalg.norm(look, axis=1, keepdims=True)


def greedy_cover(sees: np.ndarray, goal: float, min_gain: float) -> list[int]:
    """Greedy set cover on the boolean matrix ``sees`` (candidates x samples) (step 2)."""
    n = sees.shape[1]
    covered = np.zeros(n, bool)
    chosen: list[int] = []
    if n == 0:
        return chosen
    S = sees.astype(np.int32)
    while covered.mean() < goal:
        gain = S @ (~covered).astype(np.int32)
        j = int(np.argmax(gain))
        if gain[j] < max(1, min_gain * n):
            break
        chosen.append(j)
        covered |= sees[j]
    return chosen


def _open_path_length(order, D) -> float:
    return float(sum(D[order[i], order[i + 1]] for i in range(len(order) - 1)))


def order_route(D: np.ndarray) -> list[int]:
    """A short open path through all nodes of the cost matrix ``D``: nearest neighbour from every
    start (the shortest kept), then 2-opt until no reversal shortens it (step 4)."""
    k = len(D)
    if k <= 2:
        return list(range(k))
    best = None
    for s0 in range(k):
        order, left = [s0], set(range(k)) - {s0}
        while left:
            last = order[-1]
            nxt = min(left, key=lambda j: D[last, j])
            order.append(nxt)
            left.remove(nxt)
        L = _open_path_length(order, D)
        if best is None or L < best[0]:
            best = (L, order)
    order = best[1]
    improved = True
    while improved:
        improved = False
        for i in range(k - 1):
            for j in range(i + 1, k):
                # reverse order[i..j]; open path: the edges (i-1, i) and (j, j+1) change
                a = D[order[i - 1], order[i]] if i > 0 else 0.0
                b = D[order[j], order[j + 1]] if j < k - 1 else 0.0
                a2 = D[order[i - 1], order[j]] if i > 0 else 0.0
                b2 = D[order[i], order[j + 1]] if j < k - 1 else 0.0
                if a2 + b2 < a + b - 1e-9:
                    order[i:j + 1] = order[i:j + 1][::-1]
                    improved = True
    return order


def _shortcut(station, kos, pos, route, chosen: set, clearance: float, s: PlanSettings) -> np.ndarray:
    """String pulling: from each kept point, skip the longest run of transit points for which the
    direct segment (at most ``2 edge_max`` long) is free; covering points are never skipped."""
    out = [0]
    i = 0
    while i < len(route) - 1:
        j = i + 1
        k = i + 2
        while k < len(route) and route[k - 1] not in chosen:
            a, b = pos[route[i]][None], pos[route[k]][None]
            if np.linalg.norm(b - a) > 2 * s.edge_max:
                break
            if segments_free(station, kos, a, b, clearance, s.keepout_margin, s.step)[0]:
                j = k
            k += 1
        out.append(j)
        i = j
    kept = route[out]
    # drop consecutive duplicates (a path through the same node twice)
    return kept[np.r_[True, kept[1:] != kept[:-1]]]


def _angle(q0, q1) -> float:
    return 2.0 * math.acos(min(1.0, abs(float(np.dot(q0, q1)))))


def plan_inspection(station: Station, target: str, radius: float, cam: CameraSpec, limits: tuple[float, float],
                    s: PlanSettings = PlanSettings()) -> Plan:
    """Plan a route that covers body ``target`` (steps 1 to 5 of the module docstring).

    Args:
        station: the station (true shapes and keep-outs, these grown by ``radius``).
        target: name of the body to inspect.
        radius: the vehicle's enclosing-sphere radius [m].
        cam: the vehicle's camera.
        limits: ``(v_max, w_max)`` [m/s, rad/s] for the linger timing.
    """
    rng = np.random.default_rng(s.seed)
    model = CoverageModel(station, target, cam, s.samples, s.seed)
    kos = all_keep_outs(station)
    pos, look = candidate_poses(model, kos, radius, s, rng)
    if len(pos) == 0:
        raise ValueError(f"no free camera pose sees {target!r}: every candidate collides or lies in a keep-out")
    quats = np.array([look_quaternion(b) for b in look])
    want = model.inspectable
    sees = np.zeros((len(pos), len(want)), bool)
    for i in range(len(pos)):
        sees[i] = visible_from(station, model.samples, cam, pos[i], quats[i], want)
    cover_idx = greedy_cover(sees[:, want], s.goal, s.min_gain)

    # roadmap over all kept candidates
    tree = cKDTree(pos)
    dk, nb = tree.query(pos, k=min(s.neighbours + 1, len(pos)), distance_upper_bound=s.edge_max)
    rows = np.repeat(np.arange(len(pos)), nb.shape[1])
    cols, dd = nb.ravel(), dk.ravel()
    sel = np.isfinite(dd) & (cols != rows)
    pairs = np.unique(np.sort(np.column_stack([rows[sel], cols[sel]]), axis=1), axis=0)
    ok = segments_free(station, kos, pos[pairs[:, 0]], pos[pairs[:, 1]], radius + s.margin, s.keepout_margin, s.step) \
        if len(pairs) else np.zeros(0, bool)
    e = pairs[ok]
    w = np.linalg.norm(pos[e[:, 0]] - pos[e[:, 1]], axis=1)
    G = coo_matrix((np.concatenate([w, w]), (np.concatenate([e[:, 0], e[:, 1]]), np.concatenate([e[:, 1], e[:, 0]]))),
                   shape=(len(pos), len(pos))).tocsr()
    chosen = list(cover_idx)
    dist, pred = shortest_path(G, method="D", directed=False, indices=chosen, return_predecessors=True)
    # keep the largest group of chosen poses that reach each other
    reach = np.isfinite(dist[:, chosen])
    best_row = int(np.argmax(reach.sum(axis=1)))
    keep = np.flatnonzero(reach[best_row])
    dropped = len(chosen) - len(keep)
    chosen = [chosen[i] for i in keep]
    dist, pred = dist[keep], pred[keep]
    D = dist[:, chosen]
    order = order_route(D)

    route: list[int] = [chosen[order[0]]]
    for a, b in itertools.pairwise(order):
        path, node = [], chosen[b]
        while node != chosen[a]:
            path.append(node)
            node = pred[a, node]
        route.extend(path[::-1])
    route_arr = _shortcut(station, kos, pos, np.array(route), set(chosen), radius + s.margin, s)
    P, Q = pos[route_arr], quats[route_arr]
    is_chosen = np.isin(route_arr, chosen)

    # tube radii
    clear = segments_clearance(station, P[:-1], P[1:], s.step / 2) - radius - s.margin
    r_leg = np.clip(clear, s.r_in_min, s.r_in_max)
    r_in = np.empty(len(P))
    r_in[0], r_in[-1] = r_leg[0], r_leg[-1]
    r_in[1:-1] = np.minimum(r_leg[:-1], r_leg[1:])

    # timing
    v_max, w_max = limits
    t_l = np.where(is_chosen, s.linger_s, 0.0)
    t_l[0] = 0.0
    t = np.zeros(len(P))
    for i in range(1, len(P)):
        L = float(np.linalg.norm(P[i] - P[i - 1]))
        need = max(L / (0.8 * v_max), _angle(Q[i - 1], Q[i]) / (0.6 * w_max)) + 5.0
        t[i] = math.ceil((t[i - 1] + t_l[i - 1] + need) * 10.0) / 10.0
    planned = float(sees[np.array(chosen)][:, want].any(axis=0).mean()) if chosen else 0.0
    length = float(np.sum(np.linalg.norm(np.diff(P, axis=0), axis=1)))
    return Plan(P, Q, r_in, t, t_l, is_chosen, planned, dropped, len(pos), length)


# --------------------------------------------------------------------------------------------
# Mission file
# --------------------------------------------------------------------------------------------

def _num(x: float, nd: int = 4) -> str:
    s = f"{x:.{nd}f}".rstrip("0").rstrip(".")
    return "0.0" if s in ("-0", "0", "") else (s if "." in s else s + ".0")


def mission_text(name: str, station_ref: str, vehicle_ref: str, mode: str, target: str, plan: Plan,
                 header: list[str]) -> str:
    lines = [f"# {h}" for h in header]
    lines += [f"name: {name}", f"station: {station_ref}", f"vehicle: {vehicle_ref}", f"mode: {mode}",
              f"targets: [{target}]", "inspection_points:"]
    for i in range(len(plan.positions)):
        r = ", ".join(_num(v) for v in plan.positions[i])
        q = ", ".join(_num(v, 9) for v in plan.quats[i] / np.linalg.norm(plan.quats[i]))
        tag = "cover" if plan.chosen[i] else "transit"
        lines.append(f"  - {{t: {_num(plan.t[i], 1)}, t_l: {_num(plan.t_l[i], 1)}, r: [{r}], q: [{q}], "
                     f"r_in: {_num(plan.r_in[i], 3)}}}   # {i}: {tag}")
    return "\n".join(lines) + "\n"


def _reference_for(source: str, builtins, out_dir: str) -> str:
    if source in builtins:
        return source
    return os.path.relpath(os.path.abspath(source), os.path.abspath(out_dir) or ".")


# --------------------------------------------------------------------------------------------
# Command line
# --------------------------------------------------------------------------------------------

def add_arguments(p) -> None:
    p.add_argument("body", metavar="BODY", help="name of the station body to inspect")
    p.add_argument("--station", default="gateway", help="a built-in station name or a station file (default gateway)")
    p.add_argument("--vehicle", default="default", help="a built-in vehicle name or a vehicle file (default default)")
    p.add_argument("--mode", choices=("flyby", "linger"), default="linger", help="mission mode written (default linger)")
    p.add_argument("--out", required=True, help="the mission file to write")
    p.add_argument("--standoff", type=float, default=PlanSettings.standoff,
                   help=f"camera distance to the surface point it looks at [m] (default {PlanSettings.standoff})")
    p.add_argument("--goal", type=float, default=PlanSettings.goal,
                   help=f"fraction of the inspectable area the chosen poses should see (default {PlanSettings.goal})")
    p.add_argument("--seed", type=int, default=0, help="seed of the surface samples and candidates (default 0)")


def _arg_problem(field: str, message: str):
    from sim.files import InputError, Problem

    return InputError([Problem("(command line)", field, message)])


def load_station_any(source: str, grow: float) -> Station:
    """A station file or built-in, with ``shape: mesh`` bodies when it has any (before the main
    loader reads meshes, they go through :func:`sim.autonomy.mesh_station.load_station_with_meshes`)."""
    from sim.files import BUILTIN_STATIONS, InputError, load_station, read_yaml

    if source not in BUILTIN_STATIONS and os.path.isfile(source):
        try:
            doc = read_yaml(source)
        except InputError:  # load_station below reports it
            doc = None
        bodies = doc.get("bodies") if isinstance(doc, dict) else None
        if isinstance(bodies, list) and any(isinstance(b, dict) and b.get("shape") == "mesh" for b in bodies):
            try:
                return load_station(source, grow=grow)
            except InputError:  # a loader without mesh bodies: read them here
                from .mesh_station import load_station_with_meshes

                return load_station_with_meshes(source, grow)
    return load_station(source, grow=grow)


def main(args) -> int:
    from sim.files import BUILTIN_STATIONS, BUILTIN_VEHICLES, load_mission, load_vehicle

    t0 = time.perf_counter()
    if not (0.0 < args.goal <= 1.0):
        raise _arg_problem("--goal", f"expected a fraction in (0, 1], got {args.goal}")
    vehicle = load_vehicle(args.vehicle)
    cam = camera_of(vehicle)
    if not (cam.near <= args.standoff <= cam.far):
        raise _arg_problem("--standoff", f"expected a distance within the camera range [{cam.near}, {cam.far}] m, "
                                         f"got {args.standoff}")
    station = load_station_any(args.station, vehicle.radius)
    names = [b.name for b in station.bodies]
    if args.body not in names:
        raise _arg_problem("BODY", f"no body named {args.body!r} in station {station.name!r} (bodies: {', '.join(names)})")
    out_dir = os.path.dirname(args.out) or "."
    if not os.path.isdir(out_dir):
        raise _arg_problem("--out", f"no such directory: {out_dir}")
    settings = PlanSettings(standoff=args.standoff, goal=args.goal, seed=args.seed)
    try:
        plan = plan_inspection(station, args.body, vehicle.radius, cam, (vehicle.v_max, vehicle.w_max), settings)
    except ValueError as exc:
        raise _arg_problem("BODY", str(exc)) from None
    # independent check of the planned poses on fresh samples
    check = CoverageModel(station, args.body, cam, 4000, args.seed + 1).measure(plan.positions, plan.quats)
    dt = time.perf_counter() - t0
    name = f"plan-{args.body.lower().replace('_', '-')}"
    header = [
        (f"Generated by: qpmpc plan {args.body} --station {args.station} --vehicle {args.vehicle} --mode {args.mode} "
         f"--standoff {args.standoff} --goal {args.goal} --seed {args.seed}"),
        "Method (sim/autonomy/plan.py): candidate poses at the standoff (normal and 4 tilted directions, pushed out of",
        "the keep-outs), greedy set cover of the inspectable surface, roadmap + Dijkstra between poses, nearest",
        "neighbour + 2-opt order, tube radii from the free space around each leg.",
        (f"Planned coverage of {args.body}: {100 * check.fraction:.1f}% of {check.inspectable_area_m2:.1f} m^2 "
         f"inspectable ({check.inspectable_samples} independent samples); {int(plan.chosen.sum())} covering + "
         f"{int((~plan.chosen).sum())} transit points, route {plan.length_m:.1f} m."),
    ]
    text = mission_text(name, _reference_for(args.station, BUILTIN_STATIONS, out_dir),
                        _reference_for(args.vehicle, BUILTIN_VEHICLES, out_dir), args.mode, args.body, plan, header)
    tmp = args.out + ".tmp"
    with open(tmp, "w") as fh:
        fh.write(text)
    from .meshbody import MeshBody

    try:
        load_mission(tmp)  # the file must be a valid mission, or it is not written
    except QpmpcError as exc:  # sim.files.InputError or a value object's own check
        if not any(isinstance(b, MeshBody) for b in station.bodies):
            os.unlink(tmp)
            print(f"internal error: the planned mission does not load: {exc}", file=sys.stderr)
            return 1
        log.warning("the mission loader does not read this mesh station (%s); the mission is written unchecked", exc)
    os.replace(tmp, args.out)
    print(f"plan {args.body}: {len(plan.positions)} points ({int(plan.chosen.sum())} covering), route {plan.length_m:.1f} m, "
          f"planned coverage {100 * check.fraction:.1f}% of the inspectable surface, "
          f"{plan.candidates} candidates, {plan.dropped} unreachable dropped, {dt:.1f} s -> {args.out}")
    return 0
