"""Figures of merit of a flight, judged against the true geometry and the mission's path.

Everything here is computed from the logged states alone (never from the controller's own
constraint code), so the figures are evidence about the flight, not about the plan.
"""

from __future__ import annotations

import numpy as np

from qpmpc.mission import Mission
from qpmpc.station import Body, Box, Capsule, Cylinder, Sphere, Station


def polyline_distance(points: np.ndarray, radii: np.ndarray, p: np.ndarray):
    """Distance of each ``p`` (``(M, 3)``) to the polyline, and the keep-in radius at the nearest point.

    All segments at once; on a tie the earlier segment's radius (as a scan keeping the first strict
    minimum); a degenerate segment (zero length) is never the nearest, as in that scan."""
    points = np.asarray(points, dtype=float)
    radii = np.asarray(radii, dtype=float)
    p = np.asarray(p, dtype=float)
    a, b = points[:-1], points[1:]
    if len(a) == 0:
        return np.full(len(p), np.inf), np.zeros(len(p))
    d = b - a                                                   # (S, 3)
    rel = p[None, :, :] - a[:, None, :]                         # (S, M, 3)
    with np.errstate(invalid="ignore", divide="ignore"):
        num = np.matmul(rel, d[:, :, None])[..., 0]             # (S, M): (p - a) @ d per segment
        den = np.array([float(e @ e) for e in d])[:, None]
        tau = np.clip(num / den, 0.0, 1.0).T                    # (M, S)
    dist = np.linalg.norm(p[:, None, :] - (a[None] + tau[..., None] * d[None]), axis=2)
    dist = np.where(np.isnan(dist), np.inf, dist)
    k = np.argmin(dist, axis=1)                                 # the first of equal minima
    m = np.arange(len(p))
    best = dist[m, k]
    t = tau[m, k]
    rad = np.where(best < np.inf, (1 - t) * radii[:-1][k] + t * radii[1:][k], 0.0)
    return best, rad


def _nearest_boundary(y: np.ndarray, a2: np.ndarray, lo: np.ndarray, hi: np.ndarray) -> np.ndarray:
    """Nearest boundary points ``y_i a_i^2 / (a_i^2 + lam)`` of points ``y`` (ellipsoid frame), with
    ``lam`` the root in ``[lo, hi]`` of ``sum a_i^2 y_i^2 / (a_i^2 + lam)^2 - 1``, decreasing there
    (``lam > 0`` outside, in ``(-a_min^2, 0]`` inside); found by bisection."""
    for _ in range(100):
        # g decreases in lam: g > 0 means the root lies to the right
        mid = 0.5 * (lo + hi)
        g = np.sum(a2 * y**2 / (a2 + mid[:, None]) ** 2, axis=1) - 1.0
        lo = np.where(g > 0, mid, lo)
        hi = np.where(g > 0, hi, mid)
    lam = 0.5 * (lo + hi)
    return y * a2 / (a2 + lam[:, None])


def ellipsoid_depth(p: np.ndarray, center: np.ndarray, R: np.ndarray, a: np.ndarray) -> np.ndarray:
    """Depth [m] of points inside an ellipsoid (distance to its boundary), 0 outside."""
    y = (p - center) @ R
    lvl = np.sum((y / a) ** 2, axis=1)
    depth = np.zeros(len(p))
    ins = np.nonzero(lvl < 1.0)[0]
    if ins.size == 0:
        return depth
    a2 = a**2
    yi = y[ins]
    ys = _nearest_boundary(yi, a2, np.full(ins.size, -a2.min() * (1 - 1e-12)), np.zeros(ins.size))
    depth[ins] = np.linalg.norm(ys - yi, axis=1)
    return depth


def ellipsoid_distance(p: np.ndarray, center, R, a) -> np.ndarray:
    """Signed Euclidean distance [m] of points ``p`` (``(M, 3)``) to an ellipsoid's surface (< 0 inside)."""
    y = (np.asarray(p, float) - center) @ R
    a = np.asarray(a, float)
    a2 = a**2
    outside = np.sum((y / a) ** 2, axis=1) >= 1.0
    lo = np.where(outside, 0.0, -a2.min() * (1 - 1e-12))
    hi = np.where(outside, np.linalg.norm(y, axis=1) * a.max() + 1e-12, 0.0)
    d = np.linalg.norm(_nearest_boundary(y, a2, lo, hi) - y, axis=1)
    return np.where(outside, d, -d)


def keepout_depth(mission: Mission, p: np.ndarray) -> np.ndarray:
    """Largest depth inside any keep-out ellipsoid, per point."""
    out = np.zeros(len(p))
    for e in mission.station.keep_outs:  # every ellipsoid of every body (several for a mesh body)
        out = np.maximum(out, ellipsoid_depth(p, e.center, e.rotation, e.semi_axes))
    return out


class _StationDistance:
    """``Station.signed_distance`` for all bodies at once: the primitive bodies grouped by shape
    kind into arrays (the formulas of ``qpmpc.station.shape_signed_distance``, batched), any other
    body (a mesh, or a body class with its own ``signed_distance``) through its own method."""

    def __init__(self, station: Station):
        groups: dict[type, list] = {Sphere: [], Capsule: [], Cylinder: [], Box: []}
        self.others = []
        for b in station.bodies:
            kind = type(b.shape)
            if kind in groups and type(b).signed_distance is Body.signed_distance:
                groups[kind].append(b)
            else:
                self.others.append(b)
        self.groups = []
        for kind, bodies in groups.items():
            if not bodies:
                continue
            C = np.array([np.asarray(b.center, dtype=float) for b in bodies])          # (K, 3)
            R = np.array([np.asarray(b.rotation, dtype=float) for b in bodies])        # (K, 3, 3)
            if kind is Box:
                par = np.array([0.5 * np.asarray(b.shape.size, dtype=float) for b in bodies])[:, None, :]
            elif kind is Sphere:
                par = np.array([b.shape.radius for b in bodies], dtype=float)[:, None]
            else:
                par = (np.array([b.shape.radius for b in bodies], dtype=float)[:, None],
                       np.array([0.5 * b.shape.length for b in bodies], dtype=float)[:, None])
            self.groups.append((kind, C, R, par))

    def __call__(self, p: np.ndarray) -> np.ndarray:
        p = np.asarray(p, dtype=float)
        P = p.reshape(-1, 3)
        parts = []
        for kind, C, R, par in self.groups:
            local = np.matmul(P[None, :, :] - C[:, None, :], R)                      # (K, M, 3)
            if kind is Sphere:
                parts.append(np.linalg.norm(local, axis=-1) - par)
            elif kind is Capsule:
                r, h = par
                q = local.copy()
                q[..., 2] = local[..., 2] - np.clip(local[..., 2], -h, h)
                parts.append(np.linalg.norm(q, axis=-1) - r)
            elif kind is Cylinder:
                r, h = par
                d = np.stack([np.linalg.norm(local[..., :2], axis=-1) - r, np.abs(local[..., 2]) - h], -1)
                parts.append(_box_like(d))
            else:  # Box
                parts.append(_box_like(np.abs(local) - par))
        for b in self.others:
            parts.append(np.asarray(b.signed_distance(P), dtype=float).reshape(1, -1))
        return np.min(np.concatenate(parts, axis=0), axis=0).reshape(p.shape[:-1])


def _box_like(d: np.ndarray) -> np.ndarray:
    return np.linalg.norm(np.maximum(d, 0.0), axis=-1) + np.minimum(np.max(d, axis=-1), 0.0)


_DISTANCES: dict[int, tuple] = {}  # id(station) -> (station, _StationDistance), the last few stations


def station_signed_distance(station: Station, p: np.ndarray) -> np.ndarray:
    """``station.signed_distance(p)`` (smallest signed distance [m] to any body, < 0 inside one),
    computed for all bodies at once; the arrays are built once per station."""
    if type(station).signed_distance is not Station.signed_distance:
        return station.signed_distance(p)
    hit = _DISTANCES.get(id(station))
    if hit is None or hit[0] is not station:
        if len(_DISTANCES) >= 8:
            _DISTANCES.pop(next(iter(_DISTANCES)))
        hit = _DISTANCES[id(station)] = (station, _StationDistance(station))
    return hit[1](p)


def sphere_clearance(mission: Mission, p: np.ndarray) -> np.ndarray:
    """Distance from the vehicle sphere's surface to the nearest body (negative if overlapping)."""
    return station_signed_distance(mission.station, p) - mission.vehicle.radius


def route_floor_impulse(mission: Mission, inspect_time: float) -> float:
    """The point-mass impulse floor of the route at constant speed (issue #4).

    ``m v (2 + sum_i 2 sin(theta_i / 2))`` with ``v`` = route length / inspect time and
    ``theta_i`` the turning angle at each interior point.
    """
    P = mission.positions
    d = np.diff(P, axis=0)
    d /= np.linalg.norm(d, axis=1, keepdims=True)
    cosang = np.clip(np.sum(d[:-1] * d[1:], axis=1), -1.0, 1.0)
    theta = np.arccos(cosang)
    v = mission.route_length / inspect_time
    return float(mission.vehicle.mass * v * (2.0 + np.sum(2.0 * np.sin(theta / 2.0))))


def summarize(mission: Mission, times: np.ndarray, states: np.ndarray, *, pass_radius: float = 0.25):
    """Path-following figures of a logged flight (``states``: ``(T, 13)`` at ``times``).

    A point counts as passed once the vehicle centre has come within ``min(pass_radius, r_in)``
    of it, in order. The mission is complete at the first time every point has been passed and
    the vehicle is at rest (speed < 0.01 m/s) within 0.1 m of the last one.
    """
    P = mission.positions
    radii = np.array([pt.r_in for pt in mission.points])
    pos = states[:, 0:3]
    speed = np.linalg.norm(states[:, 7:10], axis=1)
    lat, rad = polyline_distance(P, radii, pos)
    nxt = 1  # the vehicle starts at point 0
    passed_at = [float(times[0])]
    completed_at = None
    for k in range(len(times)):
        while nxt < len(P) and np.linalg.norm(pos[k] - P[nxt]) <= min(pass_radius, radii[nxt]):
            passed_at.append(float(times[k]))
            nxt += 1
        if nxt == len(P) and speed[k] < 0.01 and np.linalg.norm(pos[k] - P[-1]) <= 0.1:
            completed_at = float(times[k])
            break
    return {
        "lateral": lat,
        "keepin_excess": np.maximum(lat - rad, 0.0),
        "speed": speed,
        "passed_at": passed_at,
        "completed_at": completed_at,
    }
