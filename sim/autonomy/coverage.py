r"""Camera coverage of a station body, as the contract defines it.

*Inspectable* surface: a surface point whose outward normal, out to the camera's nearest range,
meets no *other* body (faces docked against another module are not inspectable).

*Seen* from a camera pose (position ``c``, boresight ``b`` in S): the point ``p`` lies within the
camera's range (``near <= |p - c| <= far``) and field of view (the angle between ``b`` and
``p - c`` at most half the full cone angle), faces the camera (``n . (c - p) > 0``), and the line
of sight ``p -> c`` meets no station body (the target included; ray casting against the true
geometry, :mod:`sim.autonomy.raycast`).

Coverage = (area of the inspectable samples seen from at least one pose) / (inspectable area),
with area-weighted random samples (:mod:`sim.autonomy.surface`, seeded), so its sampling error is
about ``sqrt(f (1 - f) / n)`` for ``n`` inspectable samples.
"""

from __future__ import annotations

import csv
import math
from dataclasses import dataclass

import numpy as np

from qpmpc.errors import InvalidModelError
from qpmpc.rotation import quat_to_rot
from qpmpc.station import Body, Station

from .raycast import segments_blocked
from .surface import SurfaceSamples, sample_surface

#: default number of surface samples per body, and the lift of a sample off its surface before a
#: ray leaves it [m] (keeps the ray from hitting the surface it starts on)
N_SAMPLES = 4000
LIFT_M = 1e-6


@dataclass(frozen=True)
class CameraSpec:
    """The inspection camera: ``boresight`` (unit, in B), full cone ``fov_deg``, ``near``/``far`` [m]."""

    boresight: np.ndarray
    fov_deg: float
    near: float
    far: float

    def __post_init__(self):
        b = np.asarray(self.boresight, float)
        if b.shape != (3,) or not np.all(np.isfinite(b)) or abs(np.linalg.norm(b) - 1.0) > 1e-6:
            raise InvalidModelError("camera.boresight", f"expected a unit 3-vector, got {b.tolist()}")
        if not 0 < self.fov_deg < 180:
            raise InvalidModelError("camera.fov_deg", f"expected a number in (0, 180), got {self.fov_deg!r}")
        if not 0 <= self.near < self.far or not math.isfinite(self.far):
            raise InvalidModelError("camera.range", f"expected 0 <= near < far (finite), got [{self.near}, {self.far}]")
        object.__setattr__(self, "boresight", b)

    @property
    def cos_half(self) -> float:
        return math.cos(math.radians(0.5 * self.fov_deg))


#: the built-in default vehicle's camera (contract, "Vehicle file: propellant and camera")
DEFAULT_CAMERA = CameraSpec(np.array([1.0, 0.0, 0.0]), 60.0, 0.5, 5.0)


def camera_of(vehicle) -> CameraSpec:
    """The camera of a :class:`qpmpc.Vehicle` (its ``camera`` when the loader provides one, with
    ``boresight``, ``fov_deg`` and ``range`` or ``near``/``far``), else the contract's default."""
    cam = getattr(vehicle, "camera", None)
    if cam is None:
        return DEFAULT_CAMERA
    if isinstance(cam, CameraSpec):
        return cam
    rng = getattr(cam, "range", None)
    near, far = (rng[0], rng[1]) if rng is not None else (cam.near, cam.far)
    return CameraSpec(np.asarray(cam.boresight, float), float(cam.fov_deg), float(near), float(far))


def body_named(station: Station, name: str) -> Body:
    for b in station.bodies:
        if b.name == name:
            return b
    raise InvalidModelError("targets", f"no body named {name!r} in station {station.name!r} "
                                       f"(bodies: {', '.join(b.name for b in station.bodies)})")


def blocked_by_any(bodies, p0: np.ndarray, p1: np.ndarray, t0: float = 0.0) -> np.ndarray:
    """Whether each segment ``p0[i] -> p1[i]`` meets any of ``bodies``."""
    hit = np.zeros(len(p0), bool)
    for b in bodies:
        rest = ~hit
        if not rest.any():
            break
        hit[rest] = segments_blocked(b, p0[rest], np.broadcast_to(p1, p0.shape)[rest], t0)
    return hit


def inspectable_mask(station: Station, target: Body, s: SurfaceSamples, near: float) -> np.ndarray:
    """Samples whose outward normal, out to ``near`` [m] (at least 1 mm), meets no other body."""
    others = [b for b in station.bodies if b.name != target.name]
    start = s.points + LIFT_M * s.normals
    return ~blocked_by_any(others, start, s.points + max(near, 1e-3) * s.normals)


def visible_from(station: Station, s: SurfaceSamples, cam: CameraSpec, position, q, todo=None) -> np.ndarray:
    """Samples seen from one camera pose (vehicle at ``position`` in S, attitude ``q`` B->S scalar
    last); only the samples in ``todo`` (a mask) are tested, the rest are False."""
    c = np.asarray(position, float)
    b = quat_to_rot(np.asarray(q, float)) @ cam.boresight
    d = s.points - c
    dist = np.linalg.norm(d, axis=1)
    ok = (dist >= cam.near) & (dist <= cam.far)
    ok &= d @ b >= cam.cos_half * dist
    ok &= np.einsum("ij,ij->i", s.normals, -d) > 0
    if todo is not None:
        ok &= todo
    idx = np.flatnonzero(ok)
    if len(idx):
        start = s.points[idx] + LIFT_M * s.normals[idx]
        ok[idx] = ~blocked_by_any(station.bodies, start, np.broadcast_to(c, start.shape))
    return ok


@dataclass(frozen=True)
class Coverage:
    """Coverage of one body: ``fraction`` of its inspectable area seen, the areas [m^2] and counts."""

    body: str
    fraction: float
    inspectable_area_m2: float
    seen_area_m2: float
    samples: int
    inspectable_samples: int
    poses: int


class CoverageModel:
    """The samples of one target body and their inspectability, reused across many poses."""

    def __init__(self, station: Station, target: str, cam: CameraSpec, n: int = N_SAMPLES, seed: int = 0):
        self.station = station
        self.target = body_named(station, target)
        self.cam = cam
        self.samples = sample_surface(self.target, n, seed)
        self.inspectable = inspectable_mask(station, self.target, self.samples, cam.near)

    def seen(self, positions, quats, todo=None) -> np.ndarray:
        """Samples seen from at least one of the poses (inspectable ones only)."""
        positions = np.atleast_2d(np.asarray(positions, float))
        quats = np.atleast_2d(np.asarray(quats, float))
        seen = np.zeros(len(self.inspectable), bool)
        want = self.inspectable.copy() if todo is None else self.inspectable & todo
        for p, q in zip(positions, quats):
            if not (want & ~seen).any():
                break
            seen |= visible_from(self.station, self.samples, self.cam, p, q, want & ~seen)
        return seen

    def measure(self, positions, quats) -> Coverage:
        seen = self.seen(positions, quats)
        n = len(self.inspectable)
        k = int(self.inspectable.sum())
        a = self.samples.area / n
        return Coverage(self.target.name, float(seen.sum() / k) if k else 0.0, k * a, float(seen.sum()) * a, n, k,
                        len(np.atleast_2d(positions)))


def coverage(station: Station, target: str, cam: CameraSpec, positions, quats, n: int = N_SAMPLES,
             seed: int = 0) -> Coverage:
    """Coverage of body ``target`` from camera poses (positions ``(k, 3)`` in S, quaternions
    ``(k, 4)`` B->S scalar last)."""
    return CoverageModel(station, target, cam, n, seed).measure(positions, quats)


def read_trajectory_poses(path: str) -> tuple[np.ndarray, np.ndarray]:
    """Positions and quaternions (scalar last) of every row of a ``trajectory.csv``."""
    with open(path, newline="") as fh:
        rows = list(csv.DictReader(fh))
    if not rows:
        raise InvalidModelError("trajectory", f"{path} has no rows")
    missing = [k for k in ("x", "y", "z", "qx", "qy", "qz", "qw") if k not in rows[0]]
    if missing:
        raise InvalidModelError("trajectory", f"{path} lacks the columns {missing}")
    pos = np.array([[float(r["x"]), float(r["y"]), float(r["z"])] for r in rows])
    quat = np.array([[float(r["qx"]), float(r["qy"]), float(r["qz"]), float(r["qw"])] for r in rows])
    return pos, quat


def flight_coverage(mission, cols, rows, n: int = N_SAMPLES, seed: int = 0) -> dict:
    """``{target: fraction}`` for each of ``mission.targets`` (``summary.json`` key ``coverage``),
    from the poses of a flight's trajectory rows (columns named by ``cols``)."""
    targets = tuple(getattr(mission, "targets", ()) or ())
    if not targets or not len(rows):
        return {}
    ix = [cols.index(k) for k in ("x", "y", "z", "qx", "qy", "qz", "qw")]
    a = np.asarray([[float(r[i]) for i in ix] for r in rows])
    cam = camera_of(mission.vehicle)
    return {t: CoverageModel(mission.station, t, cam, n, seed).measure(a[:, :3], a[:, 3:]).fraction for t in targets}
