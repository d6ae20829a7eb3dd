"""Loading: strict YAML -> pydantic models -> the ``qpmpc`` value objects, every problem as a line."""

from __future__ import annotations

import contextlib
import importlib.resources
import os
import warnings
from dataclasses import dataclass
from functools import lru_cache

import numpy as np
from pydantic import ValidationError

from qpmpc import (
    Body,
    Box,
    Capsule,
    Cylinder,
    Ellipsoid,
    InspectionPoint,
    InvalidModelError,
    Limits,
    Mission,
    Mode,
    Sphere,
    Station,
    Thruster,
    Vehicle,
)
from qpmpc.station import enclosing_ellipsoid, keep_out_shortfall
from qpmpc.vehicle import Camera

from . import models
from ._errors import InputError, Problem
from ._yaml import read_document

MAX_DERIVED_SHAPES = 16       # distinct shapes whose keep-out is derived (a box takes up to ~50 ms)
MAX_PROBLEMS = 50             # lines reported per file; the rest are counted
#: a given keep-out may fall short of the grown shape by at most this much [m] (rounding)
KEEP_OUT_TOLERANCE = 1e-9

BUILTIN_STATIONS = {"gateway": "gateway.yaml"}
BUILTIN_VEHICLES = {"default": "default.yaml"}


@contextlib.contextmanager
def quiet():
    """No numpy/scipy warnings on stderr while checking hostile numbers (stderr is for error lines)."""
    with warnings.catch_warnings(), np.errstate(all="ignore"):
        warnings.simplefilter("ignore")
        yield


class Problems:
    """Collects the problems of one file (at most MAX_PROBLEMS lines, then a count)."""

    def __init__(self, file: str, sink: list):
        self.file = file
        self.sink = sink
        self.count = 0
        self._summary: Problem | None = None

    def add(self, field: str, message: str) -> None:
        self.count += 1
        if self.count <= MAX_PROBLEMS:
            self.sink.append(Problem(self.file, field or "(top level)", message))
            return
        if self._summary is not None:
            self.sink.remove(self._summary)
        self._summary = Problem(self.file, "(file)", f"{self.count - MAX_PROBLEMS} more problems not shown")
        self.sink.append(self._summary)

    def model(self, err: InvalidModelError, prefix: str = "") -> None:
        e = err.prefixed(prefix)
        self.add(e.field, e.problem)

    def validate(self, model: type, doc: dict):
        """``model.model_validate(doc)``, or None after adding every error."""
        try:
            return model.model_validate(doc)
        except ValidationError as exc:
            for err in exc.errors(include_url=False, include_input=False):
                self.add(*models.translate(model, err, doc))
            return None


def _read(source, display: str, p: Problems) -> dict | None:
    doc, field, problem = read_document(source)
    if doc is None:
        p.add(field, problem)
    return doc


def read_yaml(path) -> dict:
    """The top-level mapping of a YAML file read with the strict rules, or :class:`InputError`."""
    problems: list = []
    doc = _read(os.fspath(path), os.fspath(path), Problems(os.fspath(path), problems))
    if doc is None:
        raise InputError(problems)
    return doc


# --------------------------------------------------------------------------------------------
# Built-ins and references
# --------------------------------------------------------------------------------------------

def builtin(table: dict, name: str):
    return importlib.resources.files("sim").joinpath("data").joinpath(table[name])


def resolve(source, builtins: dict):
    """(readable source, display name, builtin name or None) of a built-in name or a path."""
    if isinstance(source, str) and source in builtins:
        return builtin(builtins, source), f"builtin:{source}", source
    if isinstance(source, (str, os.PathLike)):
        path = os.fspath(source)
        return path, path, None
    return source, str(source), None  # an importlib.resources Traversable


def reference(p: Problems, value: str, field: str, builtins: dict, base: tuple, what: str):
    """(source, display) of a built-in name or a path relative to the mission file, or None.

    Absolute paths and paths that leave the mission's folder (``..``, or a symbolic link that
    points out of it) are refused. ``base`` is (the mission file's directory, as the user named it)."""
    if value in builtins:
        return value, f"builtin:{value}"
    names = ", ".join(builtins)
    if os.path.isabs(value) or value.startswith("~"):
        p.add(field, f"not a built-in {what} ({names}) and not a path relative to this file: absolute paths "
                     f"are refused ({models.short(value)})")
        return None
    root = os.path.realpath(base[0])
    path = os.path.normpath(os.path.join(base[0], value))
    shown = os.path.normpath(os.path.join(base[1], value))
    real = os.path.realpath(path)
    if os.path.commonpath([root, real]) != root or os.path.commonpath([base[0], path]) != os.path.normpath(base[0]):
        p.add(field, f"not a built-in {what} ({names}) and the path leaves the mission file's folder: refused "
                     f"({models.short(value)})")
        return None
    if not os.path.exists(path):
        p.add(field, f"not a built-in {what} ({names}) and no such file: {shown}")
        return None
    if not os.path.isfile(path):
        p.add(field, f"not a built-in {what} ({names}) and is not a regular file: {shown}")
        return None
    return path, shown


# --------------------------------------------------------------------------------------------
# Vehicle
# --------------------------------------------------------------------------------------------

@lru_cache(maxsize=1)
def default_vehicle() -> Vehicle:
    return load_vehicle("default")


def _vehicle_from(doc: dict, p: Problems) -> Vehicle | None:
    m = p.validate(models.VehicleFile, doc)
    if m is None:
        return None
    try:
        thrusters = []
        for i, t in enumerate(m.thrusters):
            try:
                thrusters.append(Thruster(t.position, t.direction, t.f_max))
            except InvalidModelError as e:
                raise e.prefixed(f"thrusters[{i}]") from None
        try:
            camera = Camera(m.camera.boresight, m.camera.fov_deg, tuple(m.camera.range)) if m.camera else None
        except InvalidModelError as e:
            raise e.prefixed("camera") from None
        return Vehicle(m.name, m.mass, m.inertia, m.radius, m.isp, thrusters, m.limits.v_max, m.limits.w_max,
                       m.propellant_mass, camera)
    except InvalidModelError as e:
        p.model(e)
        return None


def load_vehicle(source="default") -> Vehicle:
    """A :class:`qpmpc.Vehicle` from a vehicle file or a built-in name (``default``).

    Raises:
        InputError: every problem found, one per line.
    """
    problems: list = []
    with quiet():
        v = load_vehicle_into(source, problems)
    if v is None:
        raise InputError(problems)
    return v


def load_vehicle_into(source, problems: list, display: str | None = None, doc: dict | None = None) -> Vehicle | None:
    src, disp, _ = resolve(source, BUILTIN_VEHICLES)
    p = Problems(display or disp, problems)
    if doc is None:
        doc = _read(src, p.file, p)
    if doc is None:
        return None
    v = _vehicle_from(doc, p)
    return v if p.count == 0 else None


# --------------------------------------------------------------------------------------------
# Station
# --------------------------------------------------------------------------------------------

_derived_cache: dict = {}


def _shape_key(shape) -> tuple:
    if isinstance(shape, Box):
        return ("box", *map(float, shape.size))
    if isinstance(shape, Sphere):
        return ("sphere", shape.radius)
    return (type(shape).__name__, shape.radius, shape.length)


def derive_keep_out(shape, center, q, grow: float) -> Ellipsoid:
    """:func:`qpmpc.station.enclosing_ellipsoid`, memoized on (shape, grow): the semi-axes do not
    depend on the pose, and a station repeats shapes (solar array panels)."""
    key = (_shape_key(shape), float(grow))
    axes = _derived_cache.get(key)
    if axes is None:
        e = enclosing_ellipsoid(shape, center, q, grow)
        if len(_derived_cache) > 512:
            _derived_cache.clear()
        _derived_cache[key] = e.semi_axes
        return e
    return Ellipsoid(center, axes, q)


@dataclass
class StationInfo:
    derived: int = 0
    given: int = 0
    grow: float = 0.0


def _shape(b) -> object:
    if b.shape == "sphere":
        return Sphere(b.radius)
    if b.shape == "cylinder":
        return Cylinder(b.radius, b.length)
    if b.shape == "capsule":
        return Capsule(b.radius, b.length)
    return Box(b.size)


def _station_from(doc: dict, p: Problems, grow: float, info: StationInfo) -> Station | None:
    m = p.validate(models.StationFile, doc)
    if m is None:
        return None
    shapes = [_shape(b) for b in m.bodies]
    new_shapes = {(_shape_key(s), float(grow)) for s, b in zip(shapes, m.bodies) if b.keep_out is None}
    new_shapes -= set(_derived_cache)
    if len(new_shapes) > MAX_DERIVED_SHAPES:
        p.add("bodies", f"{len(new_shapes)} distinct shapes need a derived keep-out ellipsoid, at most "
                        f"{MAX_DERIVED_SHAPES} are derived per file: give `keep_out` explicitly for some bodies")
        return None
    bodies = []
    for i, (b, shape) in enumerate(zip(m.bodies, shapes)):
        path = f"bodies[{i}].keep_out"
        if b.keep_out is None:
            try:
                keep_out = derive_keep_out(shape, b.center, b.q, grow)
            except InvalidModelError as e:
                p.add(path, f"cannot derive a keep-out ellipsoid for this shape ({e}): give `keep_out` explicitly")
                continue
            info.derived += 1
        else:
            k = b.keep_out
            keep_out = Ellipsoid(k.center, k.semi_axes, k.q)
            short, where = keep_out_shortfall(shape, b.center, b.q, keep_out, grow)
            if short > KEEP_OUT_TOLERANCE * (1.0 + float(np.max(keep_out.semi_axes))):
                p.add(path, f"does not enclose body '{b.name}' grown by the vehicle radius {grow:g} m: the grown "
                            f"{b.shape} reaches {short:.4g} m outside it (near [{', '.join(f'{x:.3f}' for x in where)}] "
                            "in S); enlarge it, or leave `keep_out` out to have one derived")
                continue
            info.given += 1
        bodies.append(Body(b.name, shape, b.center, b.q, keep_out))
    if p.count:
        return None
    info.grow = float(grow)
    try:
        return Station(m.name, tuple(bodies))
    except InvalidModelError as e:
        p.model(e)
        return None


def load_station(source="gateway", grow: float | None = None) -> Station:
    """A :class:`qpmpc.Station` from a station file or a built-in name (``gateway``).

    Bodies without ``keep_out`` get one derived by :func:`qpmpc.station.enclosing_ellipsoid`,
    enclosing the shape grown by ``grow`` [m] (default: the built-in default vehicle's radius);
    a given ``keep_out`` must enclose the shape grown by ``grow``.

    Raises:
        InputError: every problem found, one per line.
    """
    problems: list = []
    with quiet():
        s = load_station_into(source, problems, grow, StationInfo())
    if s is None:
        raise InputError(problems)
    return s


def load_station_into(source, problems: list, grow, info: StationInfo, display: str | None = None,
                      doc: dict | None = None) -> Station | None:
    if grow is None:
        grow = default_vehicle().radius
    if isinstance(grow, bool) or not isinstance(grow, (int, float)) or not np.isfinite(grow) or not 0 <= grow <= 10:
        raise InvalidModelError("grow", f"must be a number in [0, 10] (the vehicle radius, m), got {grow!r}")
    src, disp, _ = resolve(source, BUILTIN_STATIONS)
    p = Problems(display or disp, problems)
    if doc is None:
        doc = _read(src, p.file, p)
    if doc is None:
        return None
    if _has_mesh(doc):  # `shape: mesh` bodies (issue 15): the same schema, then built by sim.autonomy
        from sim.autonomy.mesh_station import load_station_with_meshes

        if p.validate(models.StationFile, doc) is None:
            return None

        base = os.path.dirname(os.fspath(src)) if isinstance(src, (str, os.PathLike)) else "."
        try:
            s = load_station_with_meshes(src, grow, doc=doc, display=p.file, base_dir=base)
        except InputError as e:
            problems.extend(e.problems)
            return None
        info.grow = float(grow)
        return s
    s = _station_from(doc, p, grow, info)
    return s if p.count == 0 else None


def _has_mesh(doc) -> bool:
    bodies = doc.get("bodies") if isinstance(doc, dict) else None
    return isinstance(bodies, list) and any(isinstance(b, dict) and b.get("shape") == "mesh" for b in bodies)


# --------------------------------------------------------------------------------------------
# Mission
# --------------------------------------------------------------------------------------------

@dataclass
class MissionInfo:
    station_ref: str = ""
    vehicle_ref: str = ""
    station: StationInfo | None = None


def _mission_from(doc: dict, p: Problems, base: tuple, mode_override, info: MissionInfo) -> Mission | None:
    problems = p.sink
    m = p.validate(models.MissionFile, doc)
    mode = None
    if mode_override is not None:
        try:
            mode = Mode(mode_override)
        except ValueError:
            p.add("mode", f"expected flyby or linger, got {models.short(mode_override)}")
    elif m is not None:
        mode = Mode(m.mode)
    elif doc.get("mode") in ("flyby", "linger"):
        mode = Mode(doc["mode"])
    if mode is Mode.LINGER and isinstance(doc.get("inspection_points"), list):
        for i, pt in enumerate(doc["inspection_points"][: models.MAX_POINTS]):
            if isinstance(pt, dict) and pt.get("t") is None:
                p.add(f"inspection_points[{i}].t", "required in linger mode (the arrival time)")

    # the files it names, even when the mission itself has problems (they are reported too)
    vehicle = station = None
    ref = doc.get("vehicle")
    vref = reference(p, ref, "vehicle", BUILTIN_VEHICLES, base, "vehicle") if isinstance(ref, str) and ref.strip() else None
    if vref is not None:
        info.vehicle_ref = vref[1]
        vehicle = load_vehicle_into(vref[0], problems, display=vref[1])
    ref = doc.get("station")
    sref = reference(p, ref, "station", BUILTIN_STATIONS, base, "station") if isinstance(ref, str) and ref.strip() else None
    if sref is not None:
        info.station_ref = sref[1]
        info.station = StationInfo()
        station = load_station_into(sref[0], problems, vehicle.radius if vehicle is not None else None,
                                    info.station, display=sref[1])
    if m is None or p.count or vehicle is None or station is None or mode is None:
        return None
    lim = m.limits or models.MissionLimitsModel()
    limits = Limits(lim.v_max if lim.v_max is not None else vehicle.v_max,
                    lim.w_max if lim.w_max is not None else vehicle.w_max)
    points = tuple(InspectionPoint(pt.t if pt.t is not None else 0.0, pt.t_l, pt.r, pt.q, pt.r_in)
                   for pt in m.inspection_points)
    try:
        return Mission(m.name, mode, points, station, vehicle, limits, tuple(m.targets),
                       m.controller.solver if m.controller is not None else None)
    except InvalidModelError as e:
        p.model(e)
        return None


def load_mission(path, mode: Mode | str | None = None) -> Mission:
    """A :class:`qpmpc.Mission` from a mission file; ``station``/``vehicle`` are built-in names or
    paths relative to the mission file (inside its folder). ``mode`` (flyby|linger) overrides the
    file's, before the checks (so a flyby file flown in linger mode is checked for its arrival times).

    Raises:
        InputError: every problem found (in the mission file and the files it names).
    """
    problems: list = []
    with quiet():
        m = load_mission_into(path, problems, mode, MissionInfo())
    if m is None:
        raise InputError(problems)
    return m


def load_mission_into(path, problems: list, mode, info: MissionInfo, doc: dict | None = None) -> Mission | None:
    path = os.fspath(path)
    p = Problems(path, problems)
    if doc is None:
        doc = _read(path, path, p)
    if doc is None:
        return None
    base = (os.path.dirname(os.path.abspath(path)), os.path.dirname(path))
    m = _mission_from(doc, p, base, mode, info)
    return m if p.count == 0 and m is not None else None
