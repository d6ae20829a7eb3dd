"""``campaign.csv`` (appended and flushed row by row as flights finish) and ``campaign.parquet``.

Every column has a type (:data:`COLUMNS`); a cell is written as ``repr`` of its value (floats
round-trip exactly), ``True``/``False`` for booleans and the empty string for a missing value
(a flight that raised has no outcome). :func:`read_rows` parses a file back into typed rows and
ignores a last line cut short by a kill, so an interrupted campaign's file can always be resumed.
At the end (and after every resume) the file is rewritten sorted by ``index`` and the Parquet
copy is written from the same typed rows, so a resumed campaign's files equal an uninterrupted
one's except for the wall-clock column ``wall_s``.
"""

from __future__ import annotations

import csv
import io
import math
import os
from pathlib import Path

from .draws import draw_columns

#: the summary.json scalars of each flight
SCALARS = [("completed", bool), ("collided", bool), ("inspect_time_s", float), ("lateral_dev_mean_m", float),
           ("lateral_dev_max_m", float), ("impulse_Ns", float), ("propellant_kg", float), ("min_clearance_m", float),
           ("keepout_violation_m", float), ("keepin_violation_m", float), ("speed_max_mps", float),
           ("qp_failures", int), ("sim_time_s", float)]

_DRAW_TYPES = {"fault_class": str, "thrusters": str, "kind": str, "nav_seed": int}

#: what the vehicle identified and whether it resumed (issue 12; added after the first campaigns):
#: ``recovered`` and ``points_passed`` from summary.json, ``fault_estimate`` the final estimate as
#: ``j:kind`` (``j:scale:F``) separated by spaces, ``fault_identified_s`` the time from the onset to
#: the first step whose estimate named exactly the injected fault (empty: never),
#: ``healthy_declared_failed`` the thrusters named off or on while healthy (space-separated)
IDENTIFICATION = [("recovered", bool), ("points_passed", int), ("fault_estimate", str), ("fault_identified_s", float),
                  ("healthy_declared_failed", str)]
#: how the flight ended (session 16): ``final_state``, the last step's ``state`` in trajectory.csv
#: (``nominal``, ``degraded`` or ``resume``: flying, the monitor not latched; otherwise latched:
#: ``brake``, ``turn``, ``hold``, ``identify``, ...). A recovered flight is judged by it: held,
#: then resumed, says nothing about a second latch the flight never came back from.
ENDING = [("final_state", str)]

COLUMNS: list[tuple[str, type]] = (
    [("index", int), ("flight", int), ("seed", int), ("mode", str), ("monitor", bool)]
    + [(c, _DRAW_TYPES.get(c, float)) for c in draw_columns()]
    + [("stoppable", bool), ("held", bool), ("triggered", bool), ("t_trigger_s", float), ("reason", str)]
    + SCALARS
    + [("error", str), ("command", str), ("wall_s", float)]
    + IDENTIFICATION
    + ENDING
)
NAMES = [c for c, _ in COLUMNS]
TYPES = dict(COLUMNS)
#: the header of a campaign from before IDENTIFICATION (read with those cells empty; --resume
#: rewrites such a file in the current form before appending: :func:`upgrade`)
_NAMES_BEFORE_IDENTIFICATION = [c for c in NAMES if c not in dict(IDENTIFICATION) and c not in dict(ENDING)]
#: the header of a campaign from before ENDING (sessions 15): the same
_NAMES_BEFORE_ENDING = [c for c in NAMES if c not in dict(ENDING)]
#: the older headers, with the columns they lack
_OLDER = {tuple(_NAMES_BEFORE_IDENTIFICATION): IDENTIFICATION + ENDING, tuple(_NAMES_BEFORE_ENDING): ENDING}
#: columns that depend on the host (left out when comparing campaigns)
WALL_CLOCK = ("wall_s",)


def _cell(v) -> str:
    if v is None:
        return ""
    if isinstance(v, bool):
        return "True" if v else "False"
    if isinstance(v, float):
        return repr(v) if math.isfinite(v) else ("nan" if math.isnan(v) else ("inf" if v > 0 else "-inf"))
    return str(v)


def _parse(name: str, text: str):
    if text == "":
        return "" if name in ("error", "command") else None
    t = TYPES[name]
    if t is bool:
        if text not in ("True", "False"):
            raise ValueError(f"{name}: {text!r} is not True/False")
        return text == "True"
    if t is int:
        return int(text)
    if t is float:
        return float(text)
    return text


def format_row(row: dict) -> str:
    """One CSV line (with its newline) of ``row``."""
    buf = io.StringIO()
    csv.writer(buf, lineterminator="\n").writerow([_cell(row.get(c)) for c in NAMES])
    return buf.getvalue()


def header() -> str:
    buf = io.StringIO()
    csv.writer(buf, lineterminator="\n").writerow(NAMES)
    return buf.getvalue()


class RowWriter:
    """Appends rows to ``campaign.csv``, one flushed line per finished flight."""

    def __init__(self, path: Path):
        self.path = Path(path)
        new = not self.path.exists() or self.path.stat().st_size == 0
        self._f = open(self.path, "a", newline="")  # noqa: SIM115 - open for the whole campaign, closed by close()
        if new:
            self._f.write(header())
            self._f.flush()

    def append(self, row: dict) -> None:
        self._f.write(format_row(row))
        self._f.flush()

    def close(self) -> None:
        if not self._f.closed:
            self._f.flush()
            os.fsync(self._f.fileno())
            self._f.close()


class CorruptCampaign(Exception):
    """``campaign.csv`` is not a campaign's file (another header, or a row that does not parse)."""


def read_rows(path: Path, *, repair: bool = False) -> list[dict]:
    """The typed rows of a ``campaign.csv``. A last line without its newline (a kill while writing)
    is ignored, and with ``repair=True`` cut off the file; a row seen twice keeps its first copy."""
    path = Path(path)
    if not path.exists():
        return []
    data = path.read_bytes()
    if not data:
        return []
    end = data.rfind(b"\n") + 1
    if end < len(data) and repair:
        with open(path, "r+b") as f:
            f.truncate(end)
    lines = data[:end].decode("utf-8")
    reader = csv.reader(io.StringIO(lines, newline=""))
    try:
        head = next(reader)
    except StopIteration:
        return []
    if tuple(head) in _OLDER:
        names, missing = head, {c: None for c, _ in _OLDER[tuple(head)]}  # an older campaign's file
    elif head == NAMES:
        names, missing = NAMES, {}
    else:
        raise CorruptCampaign(f"{path}: its header is not this version's campaign columns")
    rows, seen = [], set()
    for k, cells in enumerate(reader, start=2):
        if len(cells) != len(names):
            raise CorruptCampaign(f"{path}: line {k} has {len(cells)} cells, expected {len(names)}")
        try:
            row = {c: _parse(c, v) for c, v in zip(names, cells)}
        except ValueError as exc:
            raise CorruptCampaign(f"{path}: line {k}: {exc}") from None
        row.update(missing)
        if row["index"] in seen:
            continue
        seen.add(row["index"])
        rows.append(row)
    return rows


def upgrade(path: Path) -> bool:
    """Rewrite a ``campaign.csv`` from before :data:`IDENTIFICATION` or :data:`ENDING` in the
    current form (those cells empty), so that rows appended to it match its header; whether it did."""
    path = Path(path)
    if not path.exists() or not path.stat().st_size:
        return False
    with open(path, newline="") as f:
        head = next(csv.reader(f), None)
    if head is None or tuple(head) not in _OLDER:
        return False
    write_sorted(path, read_rows(path))
    return True


def write_sorted(path: Path, rows: list[dict]) -> None:
    """Rewrite ``campaign.csv`` sorted by ``index`` (a temporary file moved into place)."""
    path = Path(path)
    tmp = path.with_name(path.name + ".tmp")
    with open(tmp, "w", newline="") as f:
        f.write(header())
        f.writelines(format_row(r) for r in sorted(rows, key=lambda r: r["index"]))
        f.flush()
        os.fsync(f.fileno())
    os.replace(tmp, path)


def write_parquet(path: Path, rows: list[dict]) -> None:
    """``campaign.parquet``: the same rows, typed columns (nullable), sorted by ``index``."""
    import pyarrow as pa
    import pyarrow.parquet as pq

    arrow = {bool: pa.bool_(), int: pa.int64(), float: pa.float64(), str: pa.string()}
    rows = sorted(rows, key=lambda r: r["index"])
    schema = pa.schema([(c, arrow[t]) for c, t in COLUMNS])
    table = pa.table({c: pa.array([r.get(c) for r in rows], type=arrow[t]) for c, t in COLUMNS}, schema=schema)
    tmp = Path(path).with_name(Path(path).name + ".tmp")
    pq.write_table(table, tmp)
    os.replace(tmp, path)
