"""Build vehicles, stations and missions in Python, without files (no PyYAML, no simulator).

The mission file of ``sim`` is one way to describe a mission; on board, or in a notebook, the same
objects can be built directly. These helpers add what the file loader adds: a keep-out ellipsoid
derived for a body that has none, the limits taken from the vehicle when the mission gives none,
the vehicle at rest at the first inspection point. Everything is checked by the data types
themselves (:class:`~qpmpc.errors.InvalidModelError` names the field and the problem).

>>> from qpmpc import builders
>>> mission = builders.simple_mission()                  # a small station and three points
>>> x0 = builders.initial_state(mission)                 # at rest at the first point

A mission of your own::

    station = builders.make_station("my-station", [
        builders.make_body("core", Cylinder(1.0, 4.0), center=[0, 0, 0]),
    ])
    mission = builders.make_mission("survey", [
        {"t": 0.0, "r": [2.6, 0.0, 0.0]},
        {"t": 30.0, "t_l": 2.0, "r": [0.0, 2.6, 0.0], "q": [0, 0, 0.3826834, 0.9238795]},
    ], station)                                          # vehicle: the reference inspector

The reference vehicle here is the built-in ``default`` vehicle of the files
(``sim/data/default.yaml``); a test keeps the two equal.
"""

from __future__ import annotations

from collections.abc import Iterable, Mapping, Sequence

import numpy as np

from ._checks import finite_vector, unit_quaternion
from .errors import InvalidModelError
from .mission import InspectionPoint, Limits, Mission, Mode
from .station import Body, Box, Capsule, Cylinder, Ellipsoid, Shape, Sphere, Station, enclosing_ellipsoid
from .vehicle import Camera, Thruster, Vehicle

__all__ = [
    "REFERENCE_VEHICLE_NAME", "initial_state", "make_body", "make_mission", "make_point", "make_station",
    "reference_vehicle", "simple_mission", "simple_station",
]

IDENTITY = (0.0, 0.0, 0.0, 1.0)

#: the name of the built-in ``default`` vehicle (the project's reference inspector)
REFERENCE_VEHICLE_NAME = "ref_inspector_10kg"

# The reference inspector, as in sim/data/default.yaml (provenance there and in
# shared/reference/freeflyer.yaml): 10 kg, 0.3 m sphere, Isp 40 s, 12 thrusters of 0.5 N in
# force/torque pairs on a 0.34 m cube with a 0.12 m moment arm, in the reference order T0..T11.
_REF_THRUSTERS = (
    ((-0.17, 0.0, 0.12), (1.0, 0.0, 0.0)),
    ((-0.17, 0.0, -0.12), (1.0, 0.0, 0.0)),
    ((0.17, 0.0, 0.12), (-1.0, 0.0, 0.0)),
    ((0.17, 0.0, -0.12), (-1.0, 0.0, 0.0)),
    ((0.12, -0.17, 0.0), (0.0, 1.0, 0.0)),
    ((-0.12, -0.17, 0.0), (0.0, 1.0, 0.0)),
    ((0.12, 0.17, 0.0), (0.0, -1.0, 0.0)),
    ((-0.12, 0.17, 0.0), (0.0, -1.0, 0.0)),
    ((0.0, 0.12, -0.17), (0.0, 0.0, 1.0)),
    ((0.0, -0.12, -0.17), (0.0, 0.0, 1.0)),
    ((0.0, 0.12, 0.17), (0.0, 0.0, -1.0)),
    ((0.0, -0.12, 0.17), (0.0, 0.0, -1.0)),
)


def reference_vehicle() -> Vehicle:
    """The project's reference inspector (the files' built-in ``default`` vehicle): 0.5 kg of its
    10 kg are propellant, and its camera looks along body +x (60 degree cone, 0.5 to 5 m)."""
    thrusters = tuple(Thruster(np.array(p), np.array(d), 0.5) for p, d in _REF_THRUSTERS)
    inertia = np.diag([0.1989, 0.185, 0.2104])
    camera = Camera(np.array([1.0, 0.0, 0.0]), 60.0, (0.5, 5.0))
    return Vehicle(REFERENCE_VEHICLE_NAME, 10.0, inertia, 0.3, 40.0, thrusters, v_max=0.3, w_max=0.15,
                   propellant_mass=0.5, camera=camera)


def make_body(name: str, shape: Shape, center=(0.0, 0.0, 0.0), q=IDENTITY, keep_out: Ellipsoid | None = None,
              *, grow: float = 0.3) -> Body:
    """A station body; without ``keep_out``, the smallest axis-aligned ellipsoid that encloses the
    shape grown by ``grow`` [m] (the vehicle radius, so the vehicle *centre* is kept outside it),
    as the file loader derives it (:func:`qpmpc.station.enclosing_ellipsoid`).

    Args:
        name: the body's name (unique in its station).
        shape: a :class:`~qpmpc.station.Sphere`, :class:`~qpmpc.station.Cylinder`,
            :class:`~qpmpc.station.Capsule` or :class:`~qpmpc.station.Box`.
        center: position in S [m].
        q: body-local -> S, scalar last (cylinder and capsule axes are local z).
        keep_out: the planner's ellipsoid, or None to derive one.
        grow: the margin the derived ellipsoid adds around the shape [m].
    """
    if not isinstance(name, str) or not name:
        raise InvalidModelError("name", f"expected a non-empty string, got {name!r}")
    if not isinstance(shape, (Sphere, Cylinder, Capsule, Box)):
        raise InvalidModelError("shape", f"expected a Sphere, Cylinder, Capsule or Box, got {type(shape).__name__}")
    if not (isinstance(grow, (int, float)) and np.isfinite(grow) and grow >= 0):
        raise InvalidModelError("grow", f"must be a finite number >= 0 [m], got {grow!r}")
    center = finite_vector("center", center, 3)
    q = unit_quaternion("q", q)
    if keep_out is None:
        keep_out = enclosing_ellipsoid(shape, center, q, float(grow))
    elif not isinstance(keep_out, Ellipsoid):
        raise InvalidModelError("keep_out", f"expected an Ellipsoid or None, got {type(keep_out).__name__}")
    return Body(name, shape, center, q, keep_out)


def make_station(name: str, bodies: Iterable[Body]) -> Station:
    """A station from its bodies (see :func:`make_body`)."""
    bodies = tuple(bodies)
    for i, b in enumerate(bodies):
        if not isinstance(b, Body):
            raise InvalidModelError(f"bodies[{i}]", f"expected a Body, got {type(b).__name__}")
    return Station(name, bodies)


_POINT_KEYS = ("t", "t_l", "r", "q", "r_in")


def make_point(r, q=IDENTITY, *, t: float = 0.0, t_l: float = 0.0, r_in: float = 1.0) -> InspectionPoint:
    """One inspection point: position ``r`` in S [m], attitude ``q`` (B -> S, scalar last),
    arrival time ``t`` and linger time ``t_l`` [s] (linger mode), keep-in radius ``r_in`` [m]."""
    return InspectionPoint(t, t_l, r, q, r_in)


def _point(i: int, p) -> InspectionPoint:
    if isinstance(p, InspectionPoint):
        return p
    if not isinstance(p, Mapping):
        raise InvalidModelError(f"inspection_points[{i}]", f"expected an InspectionPoint or a mapping, got {type(p).__name__}")
    unknown = sorted(set(p) - set(_POINT_KEYS))
    if unknown:
        raise InvalidModelError(f"inspection_points[{i}]", f"unknown keys {unknown} (known: {', '.join(_POINT_KEYS)})")
    if "r" not in p:
        raise InvalidModelError(f"inspection_points[{i}].r", "is required")
    try:
        return make_point(p["r"], p.get("q", IDENTITY), t=p.get("t", 0.0), t_l=p.get("t_l", 0.0), r_in=p.get("r_in", 1.0))
    except InvalidModelError as e:
        raise e.prefixed(f"inspection_points[{i}]") from None


def make_mission(name: str, points: Sequence, station: Station, vehicle: Vehicle | None = None,
                 mode: Mode | str = Mode.LINGER, limits: Limits | Mapping | None = None,
                 targets: Iterable[str] = ()) -> Mission:
    """A checked mission, as a mission file would give it.

    Args:
        name: the mission's name.
        points: :class:`~qpmpc.mission.InspectionPoint` objects or mappings with the mission
            file's keys (``r`` required; ``q`` defaults to the identity, ``t`` and ``t_l`` to 0,
            ``r_in`` to 1 m).
        station: see :func:`make_station`.
        vehicle: defaults to :func:`reference_vehicle`.
        mode: ``"linger"`` or ``"flyby"``.
        limits: a :class:`~qpmpc.mission.Limits`, a mapping ``{"v_max": .., "w_max": ..}``, or
            None for the vehicle's own limits.
        targets: names of the station bodies the mission inspects (camera coverage).
    """
    if not isinstance(name, str) or not name:
        raise InvalidModelError("name", f"expected a non-empty string, got {name!r}")
    if not isinstance(station, Station):
        raise InvalidModelError("station", f"expected a Station, got {type(station).__name__}")
    vehicle = reference_vehicle() if vehicle is None else vehicle
    if not isinstance(vehicle, Vehicle):
        raise InvalidModelError("vehicle", f"expected a Vehicle, got {type(vehicle).__name__}")
    try:
        mode = Mode(mode)
    except ValueError:
        raise InvalidModelError("mode", f"expected one of {', '.join(m.value for m in Mode)}, got {mode!r}") from None
    if limits is None:
        limits = Limits(vehicle.v_max, vehicle.w_max)
    elif isinstance(limits, Mapping):
        unknown = sorted(set(limits) - {"v_max", "w_max"})
        if unknown:
            raise InvalidModelError("limits", f"unknown keys {unknown} (known: v_max, w_max)")
        try:
            limits = Limits(limits.get("v_max", vehicle.v_max), limits.get("w_max", vehicle.w_max))
        except InvalidModelError as e:
            raise e.prefixed("limits") from None
    elif not isinstance(limits, Limits):
        raise InvalidModelError("limits", f"expected Limits, a mapping or None, got {type(limits).__name__}")
    if isinstance(points, (str, bytes)) or not isinstance(points, Iterable):
        raise InvalidModelError("inspection_points", f"expected a sequence of points, got {type(points).__name__}")
    pts = tuple(_point(i, p) for i, p in enumerate(points))
    if isinstance(targets, str):
        raise InvalidModelError("targets", f"expected a list of body names, got the string {targets!r}")
    return Mission(name, mode, pts, station, vehicle, limits, tuple(targets))


def initial_state(mission: Mission) -> np.ndarray:
    """The 13-state ``[r, q, v, w]`` the mission starts from: at rest at the first point, with its attitude."""
    p = mission.points[0]
    return np.concatenate([p.r, p.q, np.zeros(6)])


def simple_station(grow: float = 0.3) -> Station:
    """A small station in pure Python: a cylindrical module (radius 1 m, 4 m long, axis z) and a
    spherical tank (radius 0.5 m) beside it, keep-outs derived for a vehicle of radius ``grow``."""
    return make_station("simple-station", [
        make_body("module", Cylinder(1.0, 4.0), center=(0.0, 0.0, 0.0), grow=grow),
        make_body("tank", Sphere(0.5), center=(0.0, 3.4, 0.0), grow=grow),
    ])


def simple_mission(mode: Mode | str = Mode.LINGER, vehicle: Vehicle | None = None) -> Mission:
    """Three points around :func:`simple_station` for the reference vehicle (15-20 s per leg)."""
    vehicle = reference_vehicle() if vehicle is None else vehicle
    quarter = (0.0, 0.0, float(np.sin(np.pi / 4)), float(np.cos(np.pi / 4)))  # +90 deg about z
    return make_mission("simple-survey", [
        {"t": 0.0, "r": [2.4, 0.0, 0.0], "q": IDENTITY, "r_in": 1.0},
        {"t": 20.0, "t_l": 2.0, "r": [1.4, 2.0, 0.0], "q": quarter, "r_in": 1.0},
        {"t": 35.0, "t_l": 2.0, "r": [1.6, 3.4, 0.8], "q": quarter, "r_in": 0.8},
    ], simple_station(vehicle.radius), vehicle, mode)
