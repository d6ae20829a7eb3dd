"""Mission, station and vehicle files: safe YAML, the contract's formats, built-ins, ``qpmpc check``.

The formats are fixed by ``shared/CONTRACT.md`` and described as implemented in ``docs/files.md``.
This module only reads and maps: every check on the *values* lives in the ``qpmpc`` value objects
(:class:`qpmpc.Vehicle`, :class:`qpmpc.Station`, :class:`qpmpc.Mission`, ...), whose
:class:`qpmpc.InvalidModelError` are turned into ``error: <file>: <field path>: <problem>`` lines.
What is checked here is what only a file has: YAML safety, keys (missing, unknown, duplicate),
which kind of thing a value is (mapping, list, string), names and references to other files.

Public API:
    load_vehicle(source), load_station(source, grow=None), load_mission(path, mode=None),
    read_yaml(path), InputError, Problem, check_main(args), BUILTIN_STATIONS, BUILTIN_VEHICLES.
"""

from __future__ import annotations

import contextlib
import importlib.resources
import os
import re
import sys
import warnings
from dataclasses import dataclass
from functools import lru_cache

import numpy as np
import yaml
from yaml.constructor import SafeConstructor
from yaml.events import (AliasEvent, CollectionStartEvent, DocumentStartEvent, MappingEndEvent, MappingStartEvent,
                         NodeEvent, ScalarEvent, SequenceEndEvent, SequenceStartEvent, StreamEndEvent)
from yaml.nodes import ScalarNode

from qpmpc import (Body, Box, Capsule, Cylinder, Ellipsoid, InspectionPoint, InvalidModelError, Limits, Mission,
                   Mode, QpmpcError, Sphere, Station, Thruster, Vehicle)
from qpmpc.station import enclosing_ellipsoid

try:  # libyaml's parser: the same events as PyYAML's, ten times faster (1 MiB in ~0.2 s)
    from yaml._yaml import CParser as _CParser
except ImportError:  # pragma: no cover - PyYAML built without libyaml
    _CParser = None

# --------------------------------------------------------------------------------------------
# Safety caps (documented in docs/files.md)
# --------------------------------------------------------------------------------------------

MAX_FILE_BYTES = 1 << 20      # 1 MiB, checked before parsing
MAX_DEPTH = 20                # nesting of YAML collections
MAX_BODIES = 128              # bodies in a station
MAX_DERIVED_SHAPES = 16       # distinct shapes whose keep-out is derived (a box takes up to ~50 ms)
MAX_THRUSTERS = 64
MAX_POINTS = 500              # inspection points in a mission
MAX_NAME = 100                # characters in a name

BUILTIN_STATIONS = {"gateway": "gateway.yaml"}
BUILTIN_VEHICLES = {"default": "default.yaml"}

_IDENTITY = [0.0, 0.0, 0.0, 1.0]
_MISSION_NAME = re.compile(r"[A-Za-z0-9][A-Za-z0-9._-]*\Z")   # it names the output directory


# --------------------------------------------------------------------------------------------
# Errors
# --------------------------------------------------------------------------------------------

@dataclass(frozen=True)
class Problem:
    """One thing wrong with an input file.

    Attributes:
        file: the file as the user named it (or ``builtin:<name>``).
        field: path of the field, e.g. ``thrusters[2].f_max``; ``(file)`` for problems with the
            file itself (unreadable, not YAML), ``(top level)`` for its overall structure.
        message: what is wrong.
    """

    file: str
    field: str
    message: str

    def format(self) -> str:
        return f"error: {_clean(self.file, 300)}: {_clean(self.field, 200)}: {_clean(self.message, 500)}"


class InputError(QpmpcError):
    """Invalid input: one or more :class:`Problem` (exit status 2 at the command line)."""

    def __init__(self, problems):
        self.problems = list(problems)
        super().__init__(self.format())

    def format(self) -> str:
        """One ``error: <file>: <field path>: <what is wrong>`` line per problem."""
        return "\n".join(p.format() for p in self.problems)


def _clean(text, limit: int) -> str:
    """One printable line: control characters escaped, long texts shortened, never empty."""
    s = "".join(c if c.isprintable() else c.encode("unicode_escape").decode("ascii") for c in str(text))
    if len(s) > limit:
        s = s[: limit - 3] + "..."
    return s or "''"


@contextlib.contextmanager
def _quiet():
    """No numpy/scipy warnings on stderr while checking hostile numbers (stderr is for error lines)."""
    with warnings.catch_warnings(), np.errstate(all="ignore"):
        warnings.simplefilter("ignore")
        yield


class _Problems:
    """Collects problems for one file."""

    def __init__(self, file: str, sink: list):
        self.file = file
        self.sink = sink

    def add(self, field: str, message: str) -> None:
        self.sink.append(Problem(self.file, field or "(top level)", message))

    def model(self, err: InvalidModelError, prefix: str = "") -> None:
        e = err.prefixed(prefix)
        self.add(e.field, e.problem)


# --------------------------------------------------------------------------------------------
# Safe YAML
# --------------------------------------------------------------------------------------------

class _Reject(yaml.YAMLError):
    def __init__(self, field: str, message: str, mark=None):
        if mark is not None:
            message = f"{message} (line {mark.line + 1}, column {mark.column + 1})"
        super().__init__(message)
        self.field = field
        self.message = message


class StrictLoader(yaml.SafeLoader):
    """``yaml.SafeLoader`` for hostile input: no tags, no anchors or aliases, no duplicate keys.

    * any explicit tag (``!x``, ``!!python/object``, even ``!!str`` and ``!``) is an error;
    * anchors (``&a``) and aliases (``*a``) are errors, so alias bombs cannot expand;
    * duplicate mapping keys and non-string keys are errors;
    * collections nest at most ``MAX_DEPTH`` deep;
    * plain scalars resolve as in YAML 1.1 except: timestamps, ``=`` and the merge key ``<<``
      stay strings, and floats may be written without a dot or exponent sign (``1e-3``, ``2E5``).

    ``yaml.load(text, Loader=StrictLoader)`` works; :func:`read_yaml` applies the same rules in
    one pass over libyaml's events (fast, and it knows each value's field path for messages).
    """

    def __init__(self, stream):
        super().__init__(stream)
        self._depth = 0

    def compose_node(self, parent, index):
        event = self.peek_event()
        _check_event(event, "")
        if isinstance(event, CollectionStartEvent):
            self._depth += 1
            if self._depth > MAX_DEPTH:
                raise _Reject("", f"collections nested more than {MAX_DEPTH} deep", event.start_mark)
            try:
                return super().compose_node(parent, index)
            finally:
                self._depth -= 1
        return super().compose_node(parent, index)

    def construct_mapping(self, node, deep=False):
        seen = {}
        for key_node, _ in node.value:
            key = self.construct_object(key_node, deep=True)
            if not isinstance(key, str):
                raise _Reject("", f"mapping keys must be strings, got {key!r}", key_node.start_mark)
            if key in seen:
                raise _Reject("", f"duplicate key {key!r} at line {key_node.start_mark.line + 1} "
                                  f"(first at line {seen[key] + 1})")
            seen[key] = key_node.start_mark.line
        return super().construct_mapping(node, deep=deep)


def _setup_resolvers():
    drop = {"tag:yaml.org,2002:timestamp", "tag:yaml.org,2002:value", "tag:yaml.org,2002:merge",
            "tag:yaml.org,2002:float"}
    StrictLoader.yaml_implicit_resolvers = {
        ch: [(tag, rx) for tag, rx in lst if tag not in drop]
        for ch, lst in yaml.SafeLoader.yaml_implicit_resolvers.items()
    }
    StrictLoader.add_implicit_resolver(
        "tag:yaml.org,2002:float",
        re.compile(r"""^(?:[-+]?(?:[0-9][0-9_]*)\.[0-9_]*(?:[eE][-+]?[0-9]+)?
                    |[-+]?(?:[0-9][0-9_]*)(?:[eE][-+]?[0-9]+)
                    |\.[0-9][0-9_]*(?:[eE][-+]?[0-9]+)?
                    |[-+]?\.[0-9][0-9_]*(?:[eE][-+]?[0-9]+)?
                    |[-+]?[0-9][0-9_]*(?::[0-5]?[0-9])+\.[0-9_]*
                    |[-+]?\.(?:inf|Inf|INF)
                    |\.(?:nan|NaN|NAN))$""", re.X),
        list("-+0123456789."))


_setup_resolvers()

_SCALARS = {
    "tag:yaml.org,2002:null": SafeConstructor.construct_yaml_null,
    "tag:yaml.org,2002:bool": SafeConstructor.construct_yaml_bool,
    "tag:yaml.org,2002:int": SafeConstructor.construct_yaml_int,
    "tag:yaml.org,2002:float": SafeConstructor.construct_yaml_float,
    "tag:yaml.org,2002:str": SafeConstructor.construct_yaml_str,
}


def _check_event(event, field: str) -> None:
    if isinstance(event, AliasEvent):
        raise _Reject(field, f"YAML aliases (*{event.anchor}) are not allowed", event.start_mark)
    if isinstance(event, NodeEvent) and event.anchor is not None:
        raise _Reject(field, f"YAML anchors (&{event.anchor}) are not allowed", event.start_mark)
    if isinstance(event, (ScalarEvent, CollectionStartEvent)) and event.tag is not None:
        raise _Reject(field, f"explicit YAML tags ({event.tag}) are not allowed", event.start_mark)


def _join(path: str, key: str) -> str:
    return f"{path}.{key}" if path else key


_PLAIN_INT = re.compile(r"[-+]?(?:0|[1-9][0-9]*)\Z")
_PLAIN_FLOAT = re.compile(r"[-+]?[0-9]+(?:\.[0-9]*(?:[eE][-+]?[0-9]+)?|[eE][-+]?[0-9]+)\Z")


def _here(stack) -> str:
    """Field path of the value the next event starts."""
    if not stack:
        return ""
    container, path, pending, _ = stack[-1]
    if type(container) is list:
        return f"{path}[{len(container)}]"
    return path if pending is None else _join(path, pending)


def _parse(text: str):
    """The single YAML document in ``text`` as plain Python data (``None`` if there is none).

    One pass over the parser's events with the :class:`StrictLoader` rules, iterative (no
    recursion), building dicts, lists and scalars; the common plain numbers take a fast path
    that gives the same values as the resolver.
    """
    rules = StrictLoader("")  # resolver and scalar constructors; its own parser is the fallback
    get_event = _CParser(text).get_event if _CParser is not None else StrictLoader(text).get_event
    first_chars = rules.yaml_implicit_resolvers
    root = None
    stack = []  # frames: [container, path, pending key or None, {key: line}]
    documents = 0
    while True:
        ev = get_event()
        t = type(ev)
        if t is ScalarEvent:
            if ev.anchor is not None or ev.tag is not None:
                _check_event(ev, _here(stack))
            v = ev.value
            if not ev.implicit[0]:                      # quoted: always a string
                value = v
            elif v and v[0] not in first_chars:         # plain, cannot be anything but a string
                value = v
            elif _PLAIN_INT.match(v) and len(v) < 300:
                value = int(v)
            elif _PLAIN_FLOAT.match(v):
                value = float(v)
            else:
                tag = rules.resolve(ScalarNode, v, ev.implicit)
                try:
                    value = _SCALARS[tag](rules, ScalarNode(tag, v, ev.start_mark, ev.end_mark))
                except (ValueError, OverflowError):
                    raise _Reject(_here(stack), f"cannot read the {tag.rsplit(':', 1)[-1]} {v[:40]!r}",
                                  ev.start_mark) from None
        elif t is MappingStartEvent or t is SequenceStartEvent:
            here = _here(stack)
            _check_event(ev, here)
            if len(stack) >= MAX_DEPTH:
                raise _Reject(here, f"collections nested more than {MAX_DEPTH} deep", ev.start_mark)
            stack.append([{} if t is MappingStartEvent else [], here, None, {}])
            continue
        elif t is MappingEndEvent or t is SequenceEndEvent:
            value = stack.pop()[0]
        elif t is AliasEvent:
            _check_event(ev, _here(stack))
        elif t is DocumentStartEvent:
            documents += 1
            if documents > 1:
                raise _Reject("", "more than one YAML document in the file", ev.start_mark)
            continue
        elif t is StreamEndEvent:
            return root
        else:
            continue  # stream start, document end
        # attach the finished value
        if not stack:
            root = value
            continue
        frame = stack[-1]
        container = frame[0]
        if type(container) is list:
            container.append(value)
        elif frame[2] is None:  # a key
            if type(value) is not str:
                raise _Reject(frame[1] or "(top level)",
                              f"mapping keys must be strings, got {_kind(value)} {_short(value)}", ev.start_mark)
            line = ev.start_mark.line
            if value in frame[3]:
                raise _Reject(_join(frame[1], value),
                              f"duplicate key at line {line + 1} (first at line {frame[3][value] + 1})")
            frame[3][value] = line
            frame[2] = value
        else:
            container[frame[2]] = value
            frame[2] = None


def _read_bytes(source) -> bytes:
    """At most MAX_FILE_BYTES + 1 bytes of a path or an importlib.resources Traversable."""
    opener = source.open if hasattr(source, "open") and not isinstance(source, str) else lambda m: open(source, m)
    with opener("rb") as fh:
        return fh.read(MAX_FILE_BYTES + 1)


def _read_document(source, display: str, problems: list):
    """The parsed top-level mapping of a file, or None after adding problems."""
    p = _Problems(display, problems)
    try:
        data = _read_bytes(source)
    except FileNotFoundError:
        p.add("(file)", "no such file")
        return None
    except IsADirectoryError:
        p.add("(file)", "is a directory, not a file")
        return None
    except OSError as exc:
        p.add("(file)", f"cannot read the file: {exc.strerror or exc}")
        return None
    if len(data) > MAX_FILE_BYTES:
        p.add("(file)", f"larger than {MAX_FILE_BYTES} bytes (1 MiB): refused")
        return None
    try:
        text = data.decode("utf-8")
    except UnicodeDecodeError as exc:
        p.add("(file)", f"not valid UTF-8 text (byte 0x{data[exc.start]:02x} at offset {exc.start})")
        return None
    if text.startswith("\ufeff"):
        text = text[1:]
    try:
        doc = _parse(text)
    except _Reject as exc:
        p.add(exc.field or "(file)", exc.message)
        return None
    except yaml.reader.ReaderError as exc:
        p.add("(file)", f"not YAML: character {exc.character!r} at position {exc.position} is not allowed")
        return None
    except yaml.MarkedYAMLError as exc:
        where = f" (line {exc.problem_mark.line + 1}, column {exc.problem_mark.column + 1})" if exc.problem_mark else ""
        ctx = f" {exc.context}:" if exc.context else ""
        p.add("(file)", f"not valid YAML:{ctx} {exc.problem}{where}")
        return None
    except yaml.YAMLError as exc:
        p.add("(file)", f"not valid YAML: {exc}")
        return None
    if doc is None:
        p.add("(file)", "the file is empty (no YAML document)")
        return None
    if not isinstance(doc, dict):
        p.add("(top level)", f"expected a mapping of keys to values, got {_kind(doc)}")
        return None
    return doc


def read_yaml(path) -> dict:
    """The top-level mapping of a YAML file read with the strict rules, or :class:`InputError`."""
    problems: list = []
    doc = _read_document(os.fspath(path), os.fspath(path), problems)
    if doc is None:
        raise InputError(problems)
    return doc


# --------------------------------------------------------------------------------------------
# Structure helpers
# --------------------------------------------------------------------------------------------

def _kind(v) -> str:
    if isinstance(v, dict):
        return "a mapping"
    if isinstance(v, list):
        return "a list"
    if isinstance(v, str):
        return "a string"
    if isinstance(v, bool):
        return "a boolean"
    if v is None:
        return "nothing (null)"
    if isinstance(v, (int, float)):
        return "a number"
    return type(v).__name__


def _short(v) -> str:
    r = repr(v)
    return r if len(r) <= 60 else r[:57] + "..."


def _mapping(p: _Problems, value, path: str, required, optional=()) -> dict | None:
    """``value`` if it is a mapping; unknown and missing keys are added as problems."""
    if not isinstance(value, dict):
        p.add(path, f"expected a mapping, got {_kind(value)}")
        return None
    allowed = tuple(required) + tuple(optional)
    for k in value:
        if k not in allowed:
            p.add(_join(path, k), f"unknown key (expected one of: {', '.join(allowed)})")
    for k in required:
        if k not in value:
            p.add(_join(path, k), "required key is missing")
    return value


def _list(p: _Problems, value, path: str, cap: int) -> list | None:
    if not isinstance(value, list):
        p.add(path, f"expected a list, got {_kind(value)}")
        return None
    if len(value) > cap:
        p.add(path, f"at most {cap} entries are accepted, got {len(value)}")
        return None
    return value


def _name(p: _Problems, value, path: str, pattern=None) -> str | None:
    if not isinstance(value, str):
        p.add(path, f"expected a string, got {_kind(value)} {_short(value)}")
        return None
    if not value.strip() or len(value) > MAX_NAME or not value.isprintable():
        p.add(path, f"expected a non-empty single-line name of at most {MAX_NAME} characters, got {_short(value)}")
        return None
    if pattern is not None and not pattern.match(value):
        p.add(path, f"may contain only letters, digits, '.', '_' and '-' and must start with a letter or digit "
                    f"(it names the output directory), got {_short(value)}")
        return None
    return value


def _build(p: _Problems, cls, given: dict, good: dict | None, prefix: str, complete: bool = True):
    """``cls(**given)``, or None after reporting its InvalidModelError.

    The checks stay in the value objects; to report as many problems as possible in one pass, a
    failed build is retried with one given field at a time and known valid values (``good``) for
    all the others, which names every field that is wrong by itself. With ``complete=False``
    (some fields are missing or already failed) only that field-by-field pass is made.
    """
    first = None
    if complete:
        try:
            return cls(**given)
        except InvalidModelError as e:
            first = e
    errs = []
    if good is not None:
        for name, value in given.items():
            try:
                cls(**{**good, name: value})
            except InvalidModelError as e:
                errs.append(e)
    if first is not None and (first.field, first.problem) not in {(e.field, e.problem) for e in errs}:
        errs.append(first)
    for e in errs:
        p.model(e, prefix)
    return None


# --------------------------------------------------------------------------------------------
# Built-ins and references
# --------------------------------------------------------------------------------------------

def _builtin(table: dict, name: str):
    return importlib.resources.files("sim").joinpath("data").joinpath(table[name])


def _resolve(source, builtins: dict):
    """(readable source, display name, builtin name or None) of a built-in name or a path."""
    if isinstance(source, str) and source in builtins:
        return _builtin(builtins, source), f"builtin:{source}", source
    if isinstance(source, (str, os.PathLike)):
        path = os.fspath(source)
        return path, path, None
    return source, str(source), None  # an importlib.resources Traversable


# --------------------------------------------------------------------------------------------
# Vehicle
# --------------------------------------------------------------------------------------------

_VEHICLE_KEYS = ("name", "mass", "inertia", "radius", "isp", "limits", "thrusters")
_THRUSTER_GOOD = {"position": [0.0, 0.0, 0.0], "direction": [1.0, 0.0, 0.0], "f_max": 1.0}


@lru_cache(maxsize=1)
def _default_vehicle() -> Vehicle:
    return load_vehicle("default")


def _good_vehicle_fields() -> dict | None:
    try:
        v = _default_vehicle()
    except InputError:  # pragma: no cover - the built-in is tested
        return None
    return {"name": v.name, "mass": v.mass, "inertia": v.inertia, "radius": v.radius, "isp": v.isp,
            "thrusters": v.thrusters, "v_max": v.v_max, "w_max": v.w_max}


def _present(m: dict, keys) -> dict:
    return {k: m[k] for k in keys if k in m}


def _vehicle_from(doc: dict, p: _Problems, builtin: str | None) -> Vehicle | None:
    m = _mapping(p, doc, "", _VEHICLE_KEYS)
    name = _name(p, m.get("name"), "name") if "name" in m else None
    lim = _mapping(p, m["limits"], "limits", ("v_max", "w_max")) if "limits" in m else None
    thrusters, ok = [], True
    raw = _list(p, m["thrusters"], "thrusters", MAX_THRUSTERS) if "thrusters" in m else None
    if raw is None:
        ok = False
    else:
        for i, t in enumerate(raw):
            path = f"thrusters[{i}]"
            tm = _mapping(p, t, path, ("position", "direction", "f_max"))
            if tm is None:
                ok = False
                continue
            given = _present(tm, _THRUSTER_GOOD)
            thr = _build(p, Thruster, given, _THRUSTER_GOOD, path, complete=len(given) == 3)
            ok = ok and thr is not None
            thrusters.append(thr)
    given = _present(m, ("mass", "inertia", "radius", "isp"))
    given.update(_present(lim or {}, ("v_max", "w_max")))
    complete = ok and name is not None and len(given) == 6
    if complete:
        given.update(name=name, thrusters=tuple(thrusters))
    good = None if builtin else _good_vehicle_fields()
    return _build(p, Vehicle, given, good, "", complete=complete)


def load_vehicle(source="default") -> Vehicle:
    """A :class:`qpmpc.Vehicle` from a vehicle file or a built-in name (``default``).

    Raises:
        InputError: every problem found, one per line.
    """
    problems: list = []
    with _quiet():
        v = _load_vehicle(source, problems)
    if v is None:
        raise InputError(problems)
    return v


def _load_vehicle(source, problems: list, display: str | None = None, doc: dict | None = None) -> Vehicle | None:
    src, disp, builtin = _resolve(source, BUILTIN_VEHICLES)
    disp = display or disp
    if doc is None:
        doc = _read_document(src, disp, problems)
    if doc is None:
        return None
    n = len(problems)
    v = _vehicle_from(doc, _Problems(disp, problems), builtin)
    return v if len(problems) == n else None


# --------------------------------------------------------------------------------------------
# Station
# --------------------------------------------------------------------------------------------

_SHAPES = {
    "sphere": (Sphere, ("radius",), {"radius": 1.0}),
    "cylinder": (Cylinder, ("radius", "length"), {"radius": 1.0, "length": 1.0}),
    "capsule": (Capsule, ("radius", "length"), {"radius": 1.0, "length": 1.0}),
    "box": (Box, ("size",), {"size": [1.0, 1.0, 1.0]}),
}
_SHAPE_KEYS = ("radius", "length", "size")
_ELLIPSOID_GOOD = {"center": [0.0, 0.0, 0.0], "semi_axes": [1.0, 1.0, 1.0], "q": _IDENTITY}
_BODY_GOOD = {"name": "body", "shape": None, "center": [0.0, 0.0, 0.0], "q": _IDENTITY, "keep_out": None}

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
class _StationInfo:
    derived: int = 0
    given: int = 0
    grow: float = 0.0


def _station_from(doc: dict, p: _Problems, grow: float, info: _StationInfo) -> Station | None:
    m = _mapping(p, doc, "", ("name", "bodies"))
    name = _name(p, m["name"], "name") if "name" in m else None
    raw = _list(p, m["bodies"], "bodies", MAX_BODIES) if "bodies" in m else None
    if raw is None:
        return None
    bodies, pending, ok, new_shapes = [], [], name is not None, set()
    for i, b in enumerate(raw):
        path = f"bodies[{i}]"
        if not isinstance(b, dict):
            p.add(path, f"expected a mapping, got {_kind(b)}")
            ok = False
            continue
        kind = b.get("shape")
        spec = _SHAPES.get(kind) if isinstance(kind, str) else None
        shape_keys = spec[1] if spec else tuple(k for k in _SHAPE_KEYS if k in b)
        bm = _mapping(p, b, path, ("name", "shape", "center") + shape_keys, ("q", "keep_out"))
        if "shape" in bm and spec is None:
            p.add(_join(path, "shape"), f"expected one of {', '.join(_SHAPES)}, got {_short(kind)}")
        bname = _name(p, bm["name"], _join(path, "name")) if "name" in bm else None
        shape = None
        if spec is not None:
            given = _present(bm, spec[1])
            shape = _build(p, spec[0], given, spec[2], path, complete=len(given) == len(spec[1]))
        given = {"q": _IDENTITY, **_present(bm, ("center", "q"))}
        body = _build(p, Body, {**_BODY_GOOD, **given}, _BODY_GOOD, path, complete="center" in bm)
        keep_out = None
        if "keep_out" in bm:
            km = _mapping(p, bm["keep_out"], _join(path, "keep_out"), ("center", "semi_axes"), ("q",))
            if km is not None:
                given = {"q": _IDENTITY, **_present(km, ("center", "semi_axes", "q"))}
                keep_out = _build(p, Ellipsoid, given, _ELLIPSOID_GOOD, _join(path, "keep_out"),
                                  complete="center" in km and "semi_axes" in km)
        if bname is None or shape is None or body is None or ("keep_out" in bm and keep_out is None):
            ok = False
            continue
        if keep_out is None:
            key = (_shape_key(shape), float(grow))
            if key not in _derived_cache:
                new_shapes.add(key)
        pending.append((path, bname, shape, body, keep_out))
    if not ok:
        return None
    if len(new_shapes) > MAX_DERIVED_SHAPES:
        p.add("bodies", f"{len(new_shapes)} distinct shapes need a derived keep-out ellipsoid, at most "
                        f"{MAX_DERIVED_SHAPES} are derived per file: give `keep_out` explicitly for some bodies")
        return None
    for path, bname, shape, body, keep_out in pending:
        if keep_out is None:
            try:
                keep_out = derive_keep_out(shape, body.center, body.q, grow)
            except InvalidModelError as e:
                p.add(_join(path, "keep_out"), f"cannot derive a keep-out ellipsoid for this shape ({e}): "
                                              "give `keep_out` explicitly")
                ok = False
                continue
            info.derived += 1
        else:
            info.given += 1
        bodies.append(Body(bname, shape, body.center, body.q, keep_out))
    if not ok:
        return None
    info.grow = float(grow)
    return _build(p, Station, {"name": name, "bodies": tuple(bodies)}, None, "")


def load_station(source="gateway", grow: float | None = None) -> Station:
    """A :class:`qpmpc.Station` from a station file or a built-in name (``gateway``).

    Bodies without ``keep_out`` get one derived by :func:`qpmpc.station.enclosing_ellipsoid`,
    enclosing the shape grown by ``grow`` [m] (default: the built-in default vehicle's radius).

    Raises:
        InputError: every problem found, one per line.
    """
    problems: list = []
    with _quiet():
        s = _load_station(source, problems, grow, _StationInfo())
    if s is None:
        raise InputError(problems)
    return s


def _load_station(source, problems: list, grow, info: _StationInfo, display: str | None = None,
                  doc: dict | None = None) -> Station | None:
    if grow is None:
        grow = _default_vehicle().radius
    if isinstance(grow, bool) or not isinstance(grow, (int, float)) or not np.isfinite(grow) or grow < 0:
        raise ValueError(f"grow must be a finite number >= 0 (the vehicle radius), got {grow!r}")
    src, disp, _ = _resolve(source, BUILTIN_STATIONS)
    disp = display or disp
    if doc is None:
        doc = _read_document(src, disp, problems)
    if doc is None:
        return None
    n = len(problems)
    s = _station_from(doc, _Problems(disp, problems), grow, info)
    return s if len(problems) == n else None


# --------------------------------------------------------------------------------------------
# Mission
# --------------------------------------------------------------------------------------------

_MISSION_KEYS = ("name", "station", "vehicle", "mode", "inspection_points")
_POINT_KEYS = ("t", "t_l", "r", "q", "r_in")
_POINT_GOOD = {"t": 0.0, "t_l": 0.0, "r": [0.0, 0.0, 0.0], "q": _IDENTITY, "r_in": 1.0}


@dataclass
class _MissionInfo:
    station_ref: str = ""
    vehicle_ref: str = ""
    station: _StationInfo | None = None


def _reference(p: _Problems, value, field: str, builtins: dict, base: tuple, what: str):
    """(source, display) of a built-in name or a path relative to the mission file, or None.

    ``base`` is (the mission file's directory, the same as the user named it) for messages."""
    if not isinstance(value, str) or not value.strip():
        p.add(field, f"expected a built-in {what} name ({', '.join(builtins)}) or a path relative to this file, "
                     f"got {_kind(value)} {_short(value)}")
        return None
    if value in builtins:
        return value, f"builtin:{value}"
    path = os.path.normpath(os.path.join(base[0], value))
    shown = os.path.normpath(os.path.join(base[1], value))
    if not os.path.isfile(path):
        why = "is not a file" if os.path.exists(path) else "no such file"
        p.add(field, f"not a built-in {what} ({', '.join(builtins)}) and {why}: {shown}")
        return None
    return path, shown


def _mission_from(doc: dict, p: _Problems, base: tuple, mode_override, info: _MissionInfo) -> Mission | None:
    problems = p.sink
    n0 = len(problems)
    m = _mapping(p, doc, "", _MISSION_KEYS, ("limits",))
    name = _name(p, m["name"], "name", _MISSION_NAME) if "name" in m else None
    mode = None
    raw_mode = mode_override if mode_override is not None else m.get("mode")
    if mode_override is not None or "mode" in m:
        if isinstance(raw_mode, Mode):
            mode = raw_mode
        elif isinstance(raw_mode, str) and raw_mode in {x.value for x in Mode}:
            mode = Mode(raw_mode)
        else:
            p.add("mode", f"expected flyby or linger, got {_short(raw_mode)}")

    vehicle = station = None
    vref = _reference(p, m["vehicle"], "vehicle", BUILTIN_VEHICLES, base, "vehicle") if "vehicle" in m else None
    if vref is not None:
        info.vehicle_ref = vref[1]
        vehicle = _load_vehicle(vref[0], problems, display=vref[1])
    sref = _reference(p, m["station"], "station", BUILTIN_STATIONS, base, "station") if "station" in m else None
    if sref is not None:
        info.station_ref = sref[1]
        info.station = _StationInfo()
        grow = vehicle.radius if vehicle is not None else None
        station = _load_station(sref[0], problems, grow, info.station, display=sref[1])

    limits = None
    if "limits" in m:
        lm = _mapping(p, m["limits"], "limits", (), ("v_max", "w_max"))
        if lm is not None:
            given = {k: lm[k] for k in ("v_max", "w_max") if k in lm}
            if vehicle is not None:
                given = {"v_max": vehicle.v_max, "w_max": vehicle.w_max, **given}
            if len(given) == 2:
                limits = _build(p, Limits, given, {"v_max": 1.0, "w_max": 1.0}, "limits")
            else:  # no vehicle to take the defaults from: still check what is there
                for k, v in given.items():
                    _build(p, Limits, {"v_max": 1.0, "w_max": 1.0, k: v}, None, "limits")
    elif vehicle is not None:
        limits = Limits(vehicle.v_max, vehicle.w_max)

    points = []
    raw = _list(p, m["inspection_points"], "inspection_points", MAX_POINTS) if "inspection_points" in m else None
    for i, pt in enumerate(raw or []):
        path = f"inspection_points[{i}]"
        needs_t = mode is Mode.LINGER
        pm = _mapping(p, pt, path, ("r", "q", "r_in"), ("t", "t_l"))
        if pm is None:
            continue
        complete = all(k in pm for k in ("r", "q", "r_in"))
        if needs_t and "t" not in pm:
            p.add(_join(path, "t"), "required in linger mode (the arrival time)")
            complete = False
        given = {"t": 0.0, "t_l": 0.0, **_present(pm, _POINT_KEYS)}
        points.append(_build(p, InspectionPoint, given, _POINT_GOOD, path, complete=complete))

    if len(problems) > n0 or any(x is None for x in (name, mode, vehicle, station, limits, raw)):
        return None
    try:
        return Mission(name, mode, tuple(points), station, vehicle, limits)
    except InvalidModelError as e:
        p.model(e)
        return None


def load_mission(path, mode: Mode | str | None = None) -> Mission:
    """A :class:`qpmpc.Mission` from a mission file; ``station``/``vehicle`` are built-in names or
    paths relative to the mission file. ``mode`` (flyby|linger) overrides the file's, before the
    checks (so a flyby file flown in linger mode is checked for its arrival times).

    Raises:
        InputError: every problem found (in the mission file and the files it names).
    """
    problems: list = []
    with _quiet():
        m = _load_mission(path, problems, mode, _MissionInfo())
    if m is None:
        raise InputError(problems)
    return m


def _load_mission(path, problems: list, mode, info: _MissionInfo, doc: dict | None = None) -> Mission | None:
    path = os.fspath(path)
    if doc is None:
        doc = _read_document(path, path, problems)
    if doc is None:
        return None
    n = len(problems)
    base = (os.path.dirname(os.path.abspath(path)), os.path.dirname(path))
    m = _mission_from(doc, _Problems(path, problems), base, mode, info)
    return m if len(problems) == n and m is not None else None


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
        k = names[type(b.shape)]
        counts[k] = counts.get(k, 0) + 1
    return ", ".join(f"{n} {k}{'es' if k == 'box' and n != 1 else ('s' if n != 1 else '')}" for k, n in counts.items())


def _g(x: float) -> str:
    return f"{x:.4g}"


def _station_lines(s: Station, info: _StationInfo) -> list[str]:
    out = [f"{len(s.bodies)} bodies ({_shape_counts(s)})"]
    if info.derived:
        out.append(f"{info.derived} keep-out ellipsoids derived (shape grown by {_g(info.grow)} m)")
    if info.given:
        out.append(f"{info.given} keep-out ellipsoids given in the file (taken as given)")
    return out


def _vehicle_line(v: Vehicle) -> str:
    ev = np.linalg.eigvalsh(v.inertia)
    lo, hi = float(v.f_max.min()), float(v.f_max.max())
    fmax = _g(lo) if lo == hi else f"{_g(lo)}..{_g(hi)}"
    return (f"mass {_g(v.mass)} kg, principal inertia [{', '.join(_g(e) for e in ev)}] kg m^2, radius {_g(v.radius)} m, "
            f"isp {_g(v.isp)} s, {v.n_thrusters} thrusters (f_max {fmax} N; "
            f"rank 6, positively spanning), default limits v_max {_g(v.v_max)} m/s, w_max {_g(v.w_max)} rad/s")


def _say(text: str) -> None:
    print(_clean(text, 2000))


def _summary_mission(m: Mission, path: str, info: _MissionInfo) -> None:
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
    dist = np.stack([b.signed_distance(pts) for b in m.station.bodies])      # (bodies, points)
    lvl = np.stack([b.keep_out.level(pts) for b in m.station.bodies])
    bi, pi = np.unravel_index(np.argmin(dist), dist.shape)
    bk, pk = np.unravel_index(np.argmin(lvl), lvl.shape)
    _say(f"  closest approach at the points: inspection_points[{pi}] is {dist[bi, pi]:.2f} m from the surface of "
         f"'{m.station.bodies[bi].name}'; lowest keep-out level {lvl[bk, pk]:.3f} (inspection_points[{pk}], "
         f"'{m.station.bodies[bk].name}'; > 1 is outside)")


def add_arguments(p) -> None:
    """Arguments of ``qpmpc check``."""
    p.add_argument("file")

def check_main(args) -> int:
    """``qpmpc check FILE``: 0 and a summary on stdout if valid, 2 and error lines on stderr if not."""
    with _quiet():
        return _check(args)


def _check(args) -> int:
    path = os.fspath(args.file)
    problems: list = []
    source, display = path, path
    builtin_kind = None
    if not os.path.exists(path) and path in BUILTIN_STATIONS:
        source, display, builtin_kind = _builtin(BUILTIN_STATIONS, path), f"builtin:{path}", "station"
    elif not os.path.exists(path) and path in BUILTIN_VEHICLES:
        source, display, builtin_kind = _builtin(BUILTIN_VEHICLES, path), f"builtin:{path}", "vehicle"
    doc = _read_document(source, display, problems)
    kind = None
    if doc is not None:
        kind = builtin_kind or _kind_of(doc)
        if kind is None:
            problems.append(Problem(display, "(top level)", "cannot tell the kind of file: a mission has "
                                    "`inspection_points`, a station `bodies`, a vehicle `thrusters`"))
    if kind == "mission":
        info = _MissionInfo()
        m = _load_mission(path, problems, None, info, doc=doc)
        if m is not None:
            _summary_mission(m, path, info)
            return 0
    elif kind == "station":
        info_s = _StationInfo()
        grow = _default_vehicle().radius
        s = _load_station(source, problems, grow, info_s, display=display, doc=doc)
        if s is not None:
            _say(f"{display}: valid station '{s.name}'")
            _say("  " + "; ".join(_station_lines(s, info_s)))
            if info_s.derived:
                _say(f"  (derived keep-outs use the radius {_g(grow)} m of the built-in vehicle 'default'; "
                     "in a mission they use that mission's vehicle radius)")
            lo = np.min([b.keep_out.center - np.max(b.keep_out.semi_axes) for b in s.bodies], axis=0)
            hi = np.max([b.keep_out.center + np.max(b.keep_out.semi_axes) for b in s.bodies], axis=0)
            _say(f"  extent of the keep-outs (bounding box, m): x {lo[0]:.2f}..{hi[0]:.2f}, "
                 f"y {lo[1]:.2f}..{hi[1]:.2f}, z {lo[2]:.2f}..{hi[2]:.2f}")
            return 0
    elif kind == "vehicle":
        v = _load_vehicle(source, problems, display=display, doc=doc)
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
