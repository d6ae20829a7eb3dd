"""Mission, station and vehicle files: strict YAML, pydantic models, built-ins, ``qpmpc check``.

The formats are fixed by ``shared/CONTRACT.md`` and described as implemented in ``docs/files.md``.
Three layers:

* :mod:`sim.files._yaml` reads a file by strict rules pydantic cannot enforce (regular files only,
  size, tags, duplicate keys, depth, bounded alias expansion, YAML 1.2 numbers);
* :mod:`sim.files.models` (pydantic v2) checks structure, keys, kinds and ranges of values, all
  problems at once with field paths, and publishes the JSON Schemas (:mod:`sim.files.schema`);
* the loaders build the ``qpmpc`` value objects, whose own checks (the thrusters' allocation,
  inertia against mass and radius, points against the station, ...) are reported the same way;
  and keep-outs given in a station file are checked to enclose their shape grown by the vehicle
  radius.

Every problem becomes one ``error: <file>: <field path>: <what is wrong>`` line.

Public API:
    load_vehicle(source), load_station(source, grow=None), load_mission(path, mode=None),
    read_yaml(path), mission_warnings(mission), InputError, Problem, derive_keep_out,
    check_main(args) / main(args), add_arguments(parser), BUILTIN_STATIONS, BUILTIN_VEHICLES,
    StrictLoader, MAX_* caps.
"""

from __future__ import annotations

import importlib

from ._errors import InputError, Problem

#: public name -> submodule, imported on first use (``from sim.files import InputError`` stays
#: cheap: no YAML, no pydantic, for the commands that only catch it)
_LAZY = {
    "add_arguments": "_check", "check_main": "_check", "main": "_check", "mission_warnings": "_check",
    "BUILTIN_STATIONS": "_load", "BUILTIN_VEHICLES": "_load", "KEEP_OUT_TOLERANCE": "_load",
    "MAX_DERIVED_SHAPES": "_load", "MAX_PROBLEMS": "_load", "derive_keep_out": "_load", "load_mission": "_load",
    "load_station": "_load", "load_vehicle": "_load", "read_yaml": "_load", "_builtin": "_load",
    "MAX_DEPTH": "_yaml", "MAX_FILE_BYTES": "_yaml", "MAX_NODES": "_yaml", "StrictLoader": "_yaml",
    "MAX_BODIES": "models", "MAX_NAME": "models", "MAX_POINTS": "models", "MAX_THRUSTERS": "models",
}
_RENAMED = {"_builtin": "builtin"}


def __getattr__(name: str):
    module = _LAZY.get(name)
    if module is None:
        raise AttributeError(f"module 'sim.files' has no attribute {name!r}")
    value = getattr(importlib.import_module(f".{module}", __name__), _RENAMED.get(name, name))
    globals()[name] = value
    return value


def __dir__():
    return sorted(set(globals()) | set(_LAZY))


__all__ = [
    "BUILTIN_STATIONS",
    "BUILTIN_VEHICLES",
    "KEEP_OUT_TOLERANCE",
    "MAX_BODIES",
    "MAX_DEPTH",
    "MAX_DERIVED_SHAPES",
    "MAX_FILE_BYTES",
    "MAX_NAME",
    "MAX_NODES",
    "MAX_POINTS",
    "MAX_PROBLEMS",
    "MAX_THRUSTERS",
    "InputError",
    "Problem",
    "StrictLoader",
    "add_arguments",
    "check_main",
    "derive_keep_out",
    "load_mission",
    "load_station",
    "load_vehicle",
    "main",
    "mission_warnings",
    "read_yaml",
]
