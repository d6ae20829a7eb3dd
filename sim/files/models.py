"""The three file formats as pydantic v2 models: structure, keys, kinds and ranges of values.

Each model forbids unknown keys and reports every problem at once, each with its field path. The
value checks are not written twice: the validators call the same range table
(:mod:`qpmpc.ranges`) and checks (:mod:`qpmpc._checks`, :func:`qpmpc.vehicle.inertia_problem`)
that the ``qpmpc`` value objects run in ``__post_init__``; the bounds also go into the JSON
Schemas (:mod:`sim.files.schema`), so an editor flags what ``qpmpc check`` would.

What needs several fields or other files (the thrusters' allocation, inertia against mass and
radius, keep-outs against shapes, points against the station, times in order) is checked after
these models, by building the ``qpmpc`` objects.
"""

from __future__ import annotations

import math
import re
import types
import typing
from typing import Annotated, Any, Literal, Union

from pydantic import BaseModel, BeforeValidator, ConfigDict, Field
from pydantic_core import PydanticCustomError

from qpmpc import InvalidModelError, ranges
from qpmpc._checks import finite_matrix, finite_vector, unit_quaternion

from ._yaml import _kind as kind  # one wording of a value's kind for the reader and the models
from qpmpc.ranges import Range
from qpmpc.vehicle import direction, inertia_problem

MAX_BODIES = 128              # bodies in a station
MAX_THRUSTERS = 64
MAX_POINTS = 500              # inspection points in a mission
MAX_NAME = 100                # characters in a name
MISSION_NAME = re.compile(r"[A-Za-z0-9][A-Za-z0-9._-]*\Z")   # it names the output directory
IDENTITY = (0.0, 0.0, 0.0, 1.0)


def _fail(message: str):
    return PydanticCustomError("qpmpc_value", "{message}", {"message": message})


def short(v, n: int = 60) -> str:
    r = repr(v)
    return r if len(r) <= n else r[: n - 3] + "..."




# --------------------------------------------------------------------------------------------
# value types
# --------------------------------------------------------------------------------------------

def _number_check(rng: Range):
    def check(v):
        if isinstance(v, bool) or not isinstance(v, (int, float)):
            raise _fail(f"expected a number, got {kind(v)} {short(v)}")
        try:
            x = float(v)
        except OverflowError:
            raise _fail("must be finite, got an integer too large for a float") from None
        if not math.isfinite(x):
            raise _fail(f"must be finite, got {x}")
        why = rng.problem(x)
        if why is not None:
            raise _fail(why)
        return x
    return check


def _bounds(rng: Range) -> dict:
    return {"gt" if rng.lo_open else "ge": rng.lo, "lt" if rng.hi_open else "le": rng.hi}


def Number(rng: Range, description: str):
    """A finite number in ``rng``; YAML ints are accepted (and become floats)."""
    # the constraints come first, on the float itself, so that they reach the JSON Schema; the
    # validator (our wording, the same check) runs before them
    return Annotated[float, Field(description=f"{description} [{rng.unit}], in {rng.text()}".replace(" [], ", ", "),
                                  **_bounds(rng)),
                     BeforeValidator(_number_check(rng))]


def _vector_check(n: int, rng: Range | None, *, unit_quat: bool = False, nonzero: bool = False):
    def check(v):
        try:
            arr = unit_quaternion("", v) if unit_quat else finite_vector("", v, n)
            if nonzero:
                direction("", arr)
        except InvalidModelError as e:
            raise _fail(e.problem) from None
        if rng is not None:
            try:
                ranges.ranged_vector("", arr, rng)
            except InvalidModelError as e:
                raise _fail(e.problem) from None
        return [float(x) for x in arr]
    return check


def Vector(n: int, rng: Range | None, description: str, **kw):
    item = Annotated[float, Field(**_bounds(rng))] if rng is not None else float
    return Annotated[list[item], Field(min_length=n, max_length=n, description=description),
                     BeforeValidator(_vector_check(n, rng, **kw))]


Position = Vector(3, ranges.COORDINATE, "m, [x, y, z], each coordinate in [-1e4, 1e4]")
Quaternion = Annotated[list[Annotated[float, Field(ge=-1.0 - 1e-6, le=1.0 + 1e-6)]],
                       Field(min_length=4, max_length=4,
                             description="unit quaternion [qx, qy, qz, qw] (scalar last), |norm - 1| <= 1e-6, "
                                         "never normalized"),
                       BeforeValidator(_vector_check(4, None, unit_quat=True))]
Direction = Vector(3, None, "a direction [x, y, z] in B, any non-zero length (normalized)", nonzero=True)
SizeVector = Vector(3, ranges.SIZE, "m, [lx, ly, lz], full edge lengths, each in [1e-3, 1e4]")
SemiAxes = Vector(3, ranges.SEMI_AXIS, "m, semi-axes along the local x, y, z, each in [1e-3, 1e5]")


def _inertia_check(v):
    try:
        J = finite_matrix("", v, (3, 3))
    except InvalidModelError as e:
        raise _fail(e.problem) from None
    why = inertia_problem(J)
    if why is not None:
        raise _fail(why)
    return [[float(x) for x in row] for row in J]


Inertia = Annotated[list[Annotated[list[float], Field(min_length=3, max_length=3)]],
                    Field(min_length=3, max_length=3,
                          description="kg m^2, 3x3 about the centre of mass in B: symmetric, positive definite, "
                                      "principal moments obey the triangle inequality and lie in "
                                      "[1e-3, 1] x mass x radius^2"),
                    BeforeValidator(_inertia_check)]


def _name_check(pattern: re.Pattern | None):
    def check(v):
        if not isinstance(v, str):
            raise _fail(f"expected a string, got {kind(v)} {short(v)}")
        if not v.strip() or len(v) > MAX_NAME or not v.isprintable():
            raise _fail(f"expected a non-empty single-line name of at most {MAX_NAME} characters, got {short(v)}")
        if pattern is not None and not pattern.match(v):
            raise _fail("may contain only letters, digits, '.', '_' and '-' and must start with a letter or digit "
                        f"(it names the output directory), got {short(v)}")
        return v
    return check


Name = Annotated[str, Field(min_length=1, max_length=MAX_NAME, description="a non-empty single-line name"),
                 BeforeValidator(_name_check(None))]
MissionName = Annotated[str, Field(min_length=1, max_length=MAX_NAME, pattern=r"^[A-Za-z0-9][A-Za-z0-9._-]*$",
                                   description="letters, digits, '.', '_', '-'; names the output directory"),
                        BeforeValidator(_name_check(MISSION_NAME))]


def _reference_check(what: str, builtins: tuple):
    def check(v):
        if not isinstance(v, str) or not v.strip():
            raise _fail(f"expected a built-in {what} name ({', '.join(builtins)}) or a path relative to this file, "
                        f"got {kind(v)} {short(v)}")
        return v
    return check


# --------------------------------------------------------------------------------------------
# models
# --------------------------------------------------------------------------------------------

class _Model(BaseModel):
    model_config = ConfigDict(extra="forbid", strict=True, frozen=True, hide_input_in_errors=True)


class LimitsModel(_Model):
    """Default bounds on each component of the velocity and of the body rate."""

    v_max: Number(ranges.SPEED, "bound on each component of the velocity in S")
    w_max: Number(ranges.RATE, "bound on each component of the body rate")


class MissionLimitsModel(_Model):
    """The mission's bounds; a missing one comes from the vehicle file."""

    v_max: Number(ranges.SPEED, "bound on each component of the velocity in S") | None = None
    w_max: Number(ranges.RATE, "bound on each component of the body rate") | None = None


class ControllerModel(_Model):
    """The mission's choice of controller options; a missing one keeps the controller's default."""

    solver: Annotated[Literal["osqp", "osqp+piqp", "piqp", "clarabel"], Field(
        description="QP backend (MPCSettings.solver): osqp (the default), osqp+piqp (OSQP, and PIQP on a QP "
                    "OSQP has not solved in 200 iterations), piqp (interior point: more time per nominal step, "
                    "bounded iterations under faults and binding keep-outs) or clarabel (cross-check); "
                    "osqp+piqp and piqp need the piqp package")] | None = None


class ThrusterModel(_Model):
    """A unidirectional thruster: a force in [0, f_max] along ``direction``, applied at ``position``."""

    position: Vector(3, ranges.COORDINATE, "m, point of application in B")
    direction: Direction
    f_max: Number(ranges.FORCE, "largest force")


class CameraModel(_Model):
    """The inspection sensor."""

    boresight: Direction
    fov_deg: Number(ranges.FOV_DEG, "full cone angle")
    range: Vector(2, ranges.CAMERA_RANGE, "m, [near, far], 0 < near < far <= 1e4")


class VehicleFile(_Model):
    """A qpmpc vehicle file (shared/CONTRACT.md, "Vehicle file"; docs/files.md)."""

    model_config = ConfigDict(title="qpmpc vehicle file")
    name: Name
    mass: Number(ranges.MASS, "mass of the whole vehicle, propellant included")
    inertia: Inertia
    radius: Number(ranges.VEHICLE_RADIUS, "radius of the sphere about the centre of mass that encloses the vehicle")
    isp: Number(ranges.ISP, "specific impulse")
    limits: LimitsModel
    thrusters: Annotated[list[ThrusterModel], Field(min_length=1, max_length=MAX_THRUSTERS,
                                                    description="thruster i is input u[i], in this order")]
    propellant_mass: Number(ranges.PROPELLANT, "propellant in the tank, part of `mass`") | None = None
    camera: CameraModel | None = None


class EllipsoidModel(_Model):
    """The planner's keep-out ellipsoid."""

    center: Position
    semi_axes: SemiAxes
    q: Quaternion = IDENTITY


class _BodyBase(_Model):
    name: Name
    center: Position
    q: Quaternion = IDENTITY
    keep_out: EllipsoidModel | None = None




class SphereBody(_BodyBase):
    shape: Literal["sphere"]
    radius: Number(ranges.SIZE, "radius")


class CylinderBody(_BodyBase):
    shape: Literal["cylinder"]
    radius: Number(ranges.SIZE, "radius")
    length: Number(ranges.SIZE, "length end to end, along local z")


class CapsuleBody(_BodyBase):
    shape: Literal["capsule"]
    radius: Number(ranges.SIZE, "radius")
    length: Number(ranges.SIZE, "length of the straight part, along local z")


class BoxBody(_BodyBase):
    shape: Literal["box"]
    size: SizeVector


class MeshBody(_Model):
    """A triangle mesh body (issue 15; built by ``sim.autonomy``): one keep-out or several."""

    name: Name
    shape: Literal["mesh"]
    file: Annotated[str, Field(min_length=1, max_length=4096,
                               description="an STL, OBJ or PLY file, relative to the station file")]
    center: Position
    q: Quaternion = IDENTITY
    scale: Annotated[float, Field(gt=0.0, le=1e3, allow_inf_nan=False, description="factor applied to the mesh's coordinates")] = 1.0
    keep_out: EllipsoidModel | Annotated[list[EllipsoidModel], Field(min_length=1, max_length=64)] | None = None


SHAPE_MODELS = {"sphere": SphereBody, "cylinder": CylinderBody, "capsule": CapsuleBody, "box": BoxBody, "mesh": MeshBody}
BodyModel = Annotated[SphereBody | CylinderBody | CapsuleBody | BoxBody | MeshBody, Field(discriminator="shape")]


class StationFile(_Model):
    """A qpmpc station file (shared/CONTRACT.md, "Station file"; docs/files.md)."""

    model_config = ConfigDict(title="qpmpc station file")
    name: Name
    bodies: Annotated[list[BodyModel], Field(min_length=1, max_length=MAX_BODIES)]


class PointModel(_Model):
    """An inspection point: the paper's x_ins = [t, t_l | r | q] plus the keep-in radius."""

    t: Number(ranges.TIME, "arrival time (required in linger mode, ignored in flyby)") | None = None
    t_l: Number(ranges.DURATION, "linger time") = 0.0
    r: Position
    q: Quaternion
    r_in: Number(ranges.SIZE, "keep-in radius here, larger than the vehicle radius")


class MissionFile(_Model):
    """A qpmpc mission file (shared/CONTRACT.md, "Mission file"; docs/files.md)."""

    model_config = ConfigDict(title="qpmpc mission file")
    name: MissionName
    station: Annotated[str, Field(min_length=1, description="a built-in station name (gateway) or a path relative "
                                                            "to this file, inside its folder"),
                       BeforeValidator(_reference_check("station", ("gateway",)))]
    vehicle: Annotated[str, Field(min_length=1, description="a built-in vehicle name (default) or a path relative "
                                                            "to this file, inside its folder"),
                       BeforeValidator(_reference_check("vehicle", ("default",)))]
    mode: Literal["flyby", "linger"]
    limits: MissionLimitsModel | None = None
    controller: ControllerModel | None = None
    inspection_points: Annotated[list[PointModel], Field(min_length=2, max_length=MAX_POINTS)]
    targets: Annotated[list[Name], Field(max_length=MAX_BODIES, description="bodies this mission inspects")] = []


# --------------------------------------------------------------------------------------------
# errors -> (field path, message)
# --------------------------------------------------------------------------------------------

def _key_text(k: str) -> str:
    """A key from the file in a field path: escaped, at most 40 characters."""
    s = "".join(c if c.isprintable() else c.encode("unicode_escape").decode("ascii") for c in k)
    return s if len(s) <= 40 else s[:37] + "..."


def _is_union(tp) -> bool:
    return typing.get_origin(tp) is Union or isinstance(tp, types.UnionType)


def _unwrap(tp):
    """The model or list item type inside Annotated / Optional / list annotations."""
    while True:
        if typing.get_origin(tp) is Annotated:
            tp = typing.get_args(tp)[0]
        elif _is_union(tp):
            args = [a for a in typing.get_args(tp) if a is not type(None)]
            if len(args) != 1:
                return tp
            tp = args[0]
        else:
            return tp


def _walk(root: type, loc: tuple) -> tuple[list[str], type | None]:
    """The field path of ``loc`` (union tags dropped) and the model at its end, if any."""
    path: list[str] = []
    cur: Any = root
    for el in loc:
        tp = _unwrap(cur) if cur is not None else None
        if isinstance(el, int):
            path.append(f"[{el}]")
            cur = typing.get_args(tp)[0] if tp is not None and typing.get_origin(tp) is list else None
            continue
        if tp is not None and _is_union(tp) and el in SHAPE_MODELS:
            cur = SHAPE_MODELS[el]  # the discriminated union's tag: not a field
            continue
        path.append(_key_text(str(el)))
        if isinstance(tp, type) and issubclass(tp, BaseModel) and el in tp.model_fields:
            cur = tp.model_fields[el].annotation
        else:
            cur = None
    model = _unwrap(cur) if cur is not None else None
    return path, model if isinstance(model, type) and issubclass(model, BaseModel) else None


def _join(parts: list[str]) -> str:
    out = ""
    for p in parts:
        out += p if p.startswith("[") or not out else "." + p
    return out


def translate(root: type, err: dict, doc) -> tuple[str, str]:
    """One pydantic error as ``(field path, message)`` in the project's wording."""
    loc = tuple(err["loc"])
    typ = err["type"]
    ctx = err.get("ctx") or {}
    path, _ = _walk(root, loc)
    value = _value_at(doc, loc)
    if typ == "qpmpc_value":
        return _join(path), ctx["message"]
    if typ == "missing":
        return _join(path), "required key is missing"
    if typ == "extra_forbidden":
        _, parent = _walk(root, loc[:-1])
        allowed = ", ".join(parent.model_fields) if parent is not None else ""
        return _join(path), f"unknown key (expected one of: {allowed})" if allowed else "unknown key"
    if typ in ("model_type", "model_attributes_type", "dict_type"):
        return _join(path), f"expected a mapping, got {kind(value)}"
    if typ == "list_type":
        return _join(path), f"expected a list, got {kind(value)}"
    if typ in ("string_type", "string_sub_type"):
        return _join(path), f"expected a string, got {kind(value)} {short(value)}"
    if typ in ("float_type", "int_type", "float_parsing"):
        return _join(path), f"expected a number, got {kind(value)} {short(value)}"
    if typ == "literal_error":
        return _join(path), f"expected {ctx.get('expected', '').replace(chr(39), '')}, got {short(value)}"
    if typ == "union_tag_invalid":
        return _join(path + ["shape"]), (f"expected one of {', '.join(SHAPE_MODELS)}, got {short(ctx.get('tag'))}")
    if typ == "union_tag_not_found":
        return _join(path + ["shape"]), f"required key is missing (one of {', '.join(SHAPE_MODELS)})"
    if typ == "too_long":
        return _join(path), f"at most {ctx.get('max_length')} entries are accepted, got {ctx.get('actual_length')}"
    if typ == "too_short":
        n = ctx.get("min_length")
        one, many = _NOUNS.get(str(loc[-1]), ("entry", "entries"))
        count = {1: "one", 2: "two"}.get(n, str(n))
        return _join(path), (f"at least {count} {one if n == 1 else many} {'is' if n == 1 else 'are'} needed, "
                             f"got {ctx.get('actual_length')}")
    if typ in ("greater_than", "greater_than_equal", "less_than", "less_than_equal"):
        op = {"greater_than": ">", "greater_than_equal": ">=", "less_than": "<", "less_than_equal": "<="}[typ]
        bound = next(iter(ctx.values()), "")
        return _join(path), f"must be {op} {bound}, got {short(value)}"
    return _join(path) or "(top level)", err.get("msg", "invalid")


_NOUNS = {"inspection_points": ("inspection point", "inspection points"), "bodies": ("body", "bodies"),
          "thrusters": ("thruster", "thrusters")}


def _value_at(doc, loc):
    node = doc
    for el in loc:
        if isinstance(node, dict) and not isinstance(el, int) and el in node or isinstance(node, list) and isinstance(el, int) and 0 <= el < len(node):
            node = node[el]
        elif isinstance(node, dict) and isinstance(el, str) and el in SHAPE_MODELS:
            continue
        else:
            return None
    return node
