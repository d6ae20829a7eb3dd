"""JSON Schemas of the mission, station and vehicle files, generated from the pydantic models.

The committed files ``sim/data/{mission,station,vehicle}.schema.json`` are what this module
writes; a test regenerates them and compares. To regenerate after changing a model::

    python -m sim.files.schema            # writes sim/data/*.schema.json

An editor with a YAML language server validates a file against one of them when its first line
names it, e.g. ``# yaml-language-server: $schema=../sim/data/mission.schema.json``.

The schemas carry what one file can say about itself (keys, kinds, ranges, shapes of lists);
what needs several values or other files (the allocation's rank, inertia against mass and radius,
points against the station, keep-outs against their shapes) only ``qpmpc check`` knows.
"""

from __future__ import annotations

import json
import sys
from pathlib import Path

from . import models

DATA = Path(__file__).resolve().parents[1] / "data"
SCHEMAS = {"mission": models.MissionFile, "station": models.StationFile, "vehicle": models.VehicleFile}


def schema(kind: str) -> dict:
    """The JSON Schema (draft 2020-12) of one file kind."""
    s = SCHEMAS[kind].model_json_schema(mode="validation")
    return {"$schema": "https://json-schema.org/draft/2020-12/schema", **s}


def text(kind: str) -> str:
    """The schema as the committed file holds it."""
    return json.dumps(schema(kind), indent=2, sort_keys=True) + "\n"


def write(folder: Path = DATA) -> list[Path]:
    out = []
    for kind in SCHEMAS:
        p = Path(folder) / f"{kind}.schema.json"
        p.write_text(text(kind))
        out.append(p)
    return out


if __name__ == "__main__":  # pragma: no cover - a maintenance command
    for p in write(Path(sys.argv[1]) if len(sys.argv) > 1 else DATA):
        print(p)
