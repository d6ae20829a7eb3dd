"""Inspection points and missions: what the ground operator asks the vehicle to fly."""

from __future__ import annotations

import enum
from dataclasses import dataclass

import numpy as np

from . import ranges
from ._checks import finite_vector, unit_quaternion
from .errors import InvalidModelError
from .ranges import ranged, ranged_vector
from .station import Station
from .vehicle import Vehicle


class Mode(str, enum.Enum):
    """``linger``: timed arrival and hold at each point; ``flyby``: contouring, no stops."""

    FLYBY = "flyby"
    LINGER = "linger"


@dataclass(frozen=True)
class Limits:
    """Box bounds: each component of the velocity in S [m/s] and of the body rate [rad/s], both in
    (0, 10]."""

    v_max: float
    w_max: float

    def __post_init__(self):
        object.__setattr__(self, "v_max", ranged("v_max", self.v_max, ranges.SPEED))
        object.__setattr__(self, "w_max", ranged("w_max", self.w_max, ranges.RATE))


@dataclass(frozen=True)
class InspectionPoint:
    """The paper's ``x_ins = [t, t_l | r | q]`` plus the keep-in radius.

    Attributes:
        t: desired arrival time [s] (linger mode).
        t_l: linger time [s] (linger mode).
        r: position in S [m].
        q: attitude B -> S, scalar last.
        r_in: keep-in tube radius here [m], linearly interpolated to the next point.

    Ranges (:mod:`qpmpc.ranges`): ``t`` and ``t_l`` in [0, 1e6] s, each coordinate of ``r`` in
    [-1e4, 1e4] m, ``r_in`` in [1e-3, 1e4] m.
    """

    t: float
    t_l: float
    r: np.ndarray
    q: np.ndarray
    r_in: float

    def __post_init__(self):
        object.__setattr__(self, "t", ranged("t", self.t, ranges.TIME))
        object.__setattr__(self, "t_l", ranged("t_l", self.t_l, ranges.DURATION))
        object.__setattr__(self, "r", ranged_vector("r", finite_vector("r", self.r, 3), ranges.COORDINATE))
        object.__setattr__(self, "q", unit_quaternion("q", self.q))
        object.__setattr__(self, "r_in", ranged("r_in", self.r_in, ranges.SIZE))


#: the QP backends a mission may ask for (qpmpc.settings.SOLVERS; that module imports this one)
MISSION_SOLVERS = ("osqp", "osqp+piqp", "piqp", "clarabel")


@dataclass(frozen=True)
class Mission:
    """A checked mission: points in order, the station, the vehicle, the mode and the limits.

    ``targets`` names the station bodies this mission inspects (for camera coverage); empty by
    default. ``solver`` is the QP backend the mission asks for (``MPCSettings.solver``: "osqp",
    "osqp+piqp", "piqp" or "clarabel"; a mission file's ``controller: {solver: ...}``), None for the
    controller settings' default; the sim's controller factories (``qpmpc fly``, ``qpmpc bench``)
    apply it, a controller built directly takes its settings as given.
    """

    name: str
    mode: Mode
    points: tuple[InspectionPoint, ...]
    station: Station
    vehicle: Vehicle
    limits: Limits
    targets: tuple[str, ...] = ()
    solver: str | None = None

    def __post_init__(self):
        try:
            object.__setattr__(self, "mode", Mode(self.mode))
        except ValueError:
            raise InvalidModelError("mode", f"expected flyby or linger, got {self.mode!r}") from None
        for f, cls in (("station", Station), ("vehicle", Vehicle), ("limits", Limits)):
            if not isinstance(getattr(self, f), cls):
                raise InvalidModelError(f, f"expected a {cls.__name__}, got {type(getattr(self, f)).__name__}")
        if isinstance(self.targets, str):
            raise InvalidModelError("targets", f"expected a list of body names, got the string {self.targets!r}")
        targets = tuple(self.targets)
        names = {b.name for b in self.station.bodies}
        for i, t in enumerate(targets):
            if not isinstance(t, str) or t not in names:
                raise InvalidModelError(f"targets[{i}]", f"{t!r} is not a body of station '{self.station.name}' "
                                                         f"(bodies: {', '.join(sorted(names))})")
            if t in targets[:i]:
                raise InvalidModelError(f"targets[{i}]", f"{t!r} is named twice")
        object.__setattr__(self, "targets", targets)
        if self.solver is not None and self.solver not in MISSION_SOLVERS:
            raise InvalidModelError("controller.solver", f"expected one of {', '.join(MISSION_SOLVERS)}, got {self.solver!r}")
        pts = tuple(self.points)
        object.__setattr__(self, "points", pts)
        for i, p in enumerate(pts):
            if not isinstance(p, InspectionPoint):
                raise InvalidModelError(f"inspection_points[{i}]", f"expected an InspectionPoint, got {type(p).__name__}")
        if len(pts) < 2:
            raise InvalidModelError("inspection_points", f"at least two inspection points are needed, got {len(pts)}")
        for i in range(1, len(pts)):
            if np.linalg.norm(pts[i].r - pts[i - 1].r) < 1e-6:
                raise InvalidModelError(f"inspection_points[{i}].r", f"duplicates the previous point {pts[i - 1].r.tolist()}")
        if self.mode is Mode.LINGER:
            for i in range(1, len(pts)):
                if not pts[i].t > pts[i - 1].t:
                    raise InvalidModelError(f"inspection_points[{i}].t", f"arrival times must increase strictly in linger mode ({pts[i].t} after {pts[i - 1].t})")
        rho = self.vehicle.radius
        # all points against each body at once (hundreds of points x bodies stay fast); the
        # first problem in point-major order is reported, as a point-by-point loop would
        P = np.array([p.r for p in pts])
        levels = np.array([np.min([e.level(P) for e in (getattr(b, "keep_outs", ()) or (b.keep_out,))], axis=0)
                           for b in self.station.bodies])                            # (bodies, points)
        dists = np.array([b.signed_distance(P) for b in self.station.bodies])
        for i, p in enumerate(pts):
            if p.r_in <= rho:
                raise InvalidModelError(f"inspection_points[{i}].r_in", f"must be larger than the vehicle radius {rho}, got {p.r_in}")
            if not (np.any(levels[:, i] < 1.0) or np.any(dists[:, i] < rho)):
                continue
            for j, b in enumerate(self.station.bodies):
                lvl = float(levels[j, i])
                if lvl < 1.0:
                    raise InvalidModelError(f"inspection_points[{i}].r", f"lies inside the keep-out ellipsoid of body '{b.name}' (level {lvl:.3f} < 1)")
                d = float(dists[j, i])
                if d < rho:
                    raise InvalidModelError(f"inspection_points[{i}].r", f"is {d:.3f} m from body '{b.name}', closer than the vehicle radius {rho}")

    @property
    def positions(self) -> np.ndarray:
        return np.array([p.r for p in self.points])

    @property
    def route_length(self) -> float:
        return float(np.sum(np.linalg.norm(np.diff(self.positions, axis=0), axis=1)))

    def with_mode(self, mode: Mode | str) -> Mission:
        return Mission(self.name, Mode(mode), self.points, self.station, self.vehicle, self.limits, self.targets, self.solver)
