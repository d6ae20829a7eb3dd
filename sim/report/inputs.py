"""Reading the report's inputs: run folders, ``table``, ``campaign`` and ``bench`` outputs, JUnit XML.

A folder is told by the files in it: ``summary.json`` (a run), ``table.json``, ``campaign.json`` /
``campaign.csv``, ``bench.json`` / ``solvers.json``; a folder with none of them whose direct
sub-folders are outputs is read as those (e.g. ``runs/``). A table folder's sub-folders that hold
run outputs (one per case) are read as the table's flights. A file ending in ``.xml`` is a JUnit
report (``pytest --junitxml``). Anything else is an input error: ``error: <path>: <field>: <what>``.

Keys are read defensively: the producers grow new keys (and may lack old ones); a missing key
is ``None`` here, and the claims treat it as "not evidenced", never as met.
"""

from __future__ import annotations

import csv
import gzip
import json
import math
import os
import xml.etree.ElementTree as ET
import zlib
from dataclasses import dataclass, field
from pathlib import Path

from ..figures import Run, read_run
from ..files import InputError, Problem


@dataclass
class Flight:
    """One flight, from a run folder or a row of ``table.json``."""

    label: str                 # unique in the report, used in anchors and file names
    summary: dict
    evidence: str              # the file that holds its summary (relative to the inputs' base)
    run: Run | None = None     # the run folder, when there is one (trajectory, events)
    case: str | None = None    # the table case
    source: str = "run"        # run | table
    figures: dict = field(default_factory=dict)  # PNG name -> Path
    figures_rel: dict = field(default_factory=dict)  # PNG name -> evidence path (relative to the inputs' base)
    plotly: object | None = None                  # the 3-D view: plotly figure JSON (or a Figure)
    mission: object | None = None
    mission_file: Path | None = None

    @property
    def monitor(self) -> dict:
        m = self.summary.get("monitor")
        return m if isinstance(m, dict) else {}

    @property
    def monitor_on(self) -> bool | None:
        v = self.monitor.get("enabled")
        return v if isinstance(v, bool) else None

    @property
    def faulted(self) -> bool:
        return bool(self.summary.get("failed_thrusters"))

    def get(self, key, default=None):
        return self.summary.get(key, default)


@dataclass
class Campaign:
    path: Path
    label: str
    rows: list                 # campaign.csv rows, typed
    summary: list              # campaign.json entries (one per monitor setting)
    csv_evidence: str | None
    json_evidence: str | None
    parquet: bool = False
    setup: dict = field(default_factory=dict)   # campaign-setup.json (mission file, seed, runs), when written


@dataclass
class Bench:
    path: Path
    label: str
    rows: list                 # bench.json
    solvers: list              # solvers.json rows ([] when absent)
    evidence: list


@dataclass
class Junit:
    path: Path
    evidence: str
    by_file: dict              # "tests/test_x.py" -> {"passed": n, "failed": n, "skipped": n}


@dataclass
class Inputs:
    base: Path                 # evidence paths are relative to this folder
    flights: list = field(default_factory=list)
    tables: list = field(default_factory=list)     # (label, Path, rows)
    campaigns: list = field(default_factory=list)
    benches: list = field(default_factory=list)
    junits: list = field(default_factory=list)
    files_read: list = field(default_factory=list)  # every input file read (for provenance hashes)
    given: list = field(default_factory=list)       # the inputs as named on the command line

    def rel(self, p) -> str:
        return os.path.relpath(Path(p).resolve(), self.base).replace(os.sep, "/")


MARKERS = ("summary.json", "table.json", "campaign.json", "campaign.csv", "campaign.csv.gz", "bench.json", "solvers.json")


def _kind(d: Path) -> str | None:
    if (d / "summary.json").is_file():
        return "run"
    if (d / "table.json").is_file():
        return "table"
    if (d / "campaign.json").is_file() or _campaign_csv(d) is not None:
        return "campaign"
    if (d / "bench.json").is_file() or (d / "solvers.json").is_file():
        return "bench"
    return None


def _json(path: Path, problems: list, expect=None):
    try:
        with open(path, encoding="utf-8") as f:
            doc = json.load(f)
    except OSError as exc:
        problems.append(Problem(str(path), "(file)", f"cannot be read: {exc.strerror or exc}"))
        return None
    except UnicodeDecodeError:
        problems.append(Problem(str(path), "(file)", "not UTF-8 text"))
        return None
    except json.JSONDecodeError as exc:
        problems.append(Problem(str(path), f"(line {exc.lineno})", f"not valid JSON: {exc.msg}"))
        return None
    if expect is not None and not isinstance(doc, expect):
        names = expect.__name__ if isinstance(expect, type) else " or ".join(t.__name__ for t in expect)
        problems.append(Problem(str(path), "(top level)", f"expected a {names}, got {type(doc).__name__}"))
        return None
    return doc


def _cell(v: str):
    if v == "":
        return None
    if v in ("True", "true"):
        return True
    if v in ("False", "false"):
        return False
    try:
        if v.lstrip("-").isdigit():
            return int(v)
        f = float(v)
        return f
    except ValueError:
        return v


CAMPAIGN_COLUMNS = ("monitor", "collided", "keepout_violation_m", "min_clearance_m")


def _campaign_csv(d: Path) -> Path | None:
    """A campaign folder's rows: ``campaign.csv`` as ``qpmpc campaign`` writes it, else its gzip
    ``campaign.csv.gz`` (how a large campaign is kept as evidence); ``None`` when neither exists."""
    for name in ("campaign.csv", "campaign.csv.gz"):
        if (d / name).is_file():
            return d / name
    return None


def read_campaign_csv(path: Path, problems: list) -> list:
    """The typed rows of a ``campaign.csv`` (or of its gzip, a name ending in ``.gz``); bad
    content is a :class:`Problem` naming the file, the row and the field, and gives ``[]``."""
    try:
        if path.name.endswith(".gz"):
            with gzip.open(path, "rt", newline="", encoding="utf-8") as f:
                rows = list(csv.DictReader(f))
        else:
            with open(path, newline="", encoding="utf-8") as f:
                rows = list(csv.DictReader(f))
    except (gzip.BadGzipFile, EOFError, zlib.error) as exc:
        problems.append(Problem(str(path), "(file)", f"not a complete gzip file: {exc}"))
        return []
    except OSError as exc:
        problems.append(Problem(str(path), "(file)", f"cannot be read: {exc.strerror or exc}"))
        return []
    except (csv.Error, UnicodeDecodeError) as exc:
        problems.append(Problem(str(path), "(file)", f"not a CSV file: {exc}"))
        return []
    if not rows:
        problems.append(Problem(str(path), "(rows)", "no flights"))
        return []
    n0 = len(problems)
    for c in CAMPAIGN_COLUMNS:
        if c not in rows[0]:
            problems.append(Problem(str(path), c, "missing column"))
    if len(problems) > n0:
        return []
    out = []
    for k, r in enumerate(rows):
        if None in r or any(v is None for v in r.values()):
            problems.append(Problem(str(path), f"(row {k + 2})", "the number of fields differs from the header"))
            return []
        t = {key: _cell(v) for key, v in r.items()}
        if not isinstance(t["monitor"], bool):
            problems.append(Problem(str(path), f"monitor (row {k + 2})", "must be True or False"))
            return []
        if t.get("error") not in (None, ""):
            out.append(t)  # a flight that raised: its figures are empty (never counted, listed apart)
            continue
        if not isinstance(t["collided"], bool):
            problems.append(Problem(str(path), f"collided (row {k + 2})", "must be True or False"))
            return []
        for c in ("keepout_violation_m", "min_clearance_m"):
            if not isinstance(t[c], (int, float)) or isinstance(t[c], bool):
                problems.append(Problem(str(path), f"{c} (row {k + 2})", f"not a number: {r[c]!r}"))
                return []
        out.append(t)
    return out


def read_junit(path: Path, problems: list) -> dict:
    try:
        root = ET.parse(path).getroot()
    except OSError as exc:
        problems.append(Problem(str(path), "(file)", f"cannot be read: {exc.strerror or exc}"))
        return {}
    except ET.ParseError as exc:
        problems.append(Problem(str(path), "(file)", f"not valid XML: {exc}"))
        return {}
    cases = list(root.iter("testcase"))
    if root.tag not in ("testsuites", "testsuite") or not cases:
        problems.append(Problem(str(path), "(top level)", "not a JUnit report (no testsuite with testcase elements)"))
        return {}
    out: dict = {}
    for c in cases:
        f = c.get("file")
        if not f:
            cls = c.get("classname") or ""
            parts = cls.split(".")
            mods = [p for p in parts if p.startswith("test_")]
            f = "/".join(parts[: parts.index(mods[0]) + 1]) + ".py" if mods else cls
        f = f.replace(os.sep, "/")
        d = out.setdefault(f, {"passed": 0, "failed": 0, "skipped": 0})
        if c.find("failure") is not None or c.find("error") is not None:
            d["failed"] += 1
        elif c.find("skipped") is not None:
            d["skipped"] += 1
        else:
            d["passed"] += 1
    return out


def _expand(p: Path, problems: list) -> list[tuple[str, Path]]:
    if p.is_file():
        if p.suffix.lower() == ".xml":
            return [("junit", p)]
        problems.append(Problem(str(p), "(input)", "not a folder (a run, table, campaign or bench output) nor a JUnit .xml file"))
        return []
    if not p.is_dir():
        problems.append(Problem(str(p), "(input)", "no such folder"))
        return []
    k = _kind(p)
    if k is not None:
        return [(k, p)]
    subs = sorted(q for q in p.iterdir() if q.is_dir() and _kind(q) is not None)
    if subs:
        return [(_kind(q), q) for q in subs]
    problems.append(Problem(str(p), "(input)", "not a run, table, campaign or bench output: none of " + ", ".join(MARKERS)))
    return []


def _unique(label: str, used: set) -> str:
    base = "".join(c if c.isalnum() or c in "-_.+" else "-" for c in label) or "input"
    lab, i = base, 2
    while lab in used:
        lab, i = f"{base}-{i}", i + 1
    used.add(lab)
    return lab


def load_inputs(paths) -> Inputs:
    """Read every input; :class:`InputError` with every problem found."""
    problems: list = []
    found = []
    for p in paths:
        found += _expand(Path(p), problems)
    if problems:
        raise InputError(problems)
    roots = [q.resolve() for _, q in found]
    base = Path(os.path.commonpath([r.parent for r in roots]))
    inp = Inputs(base=base, given=[str(p) for p in paths])
    used: set = set()
    for kind, q in found:
        try:
            if kind == "run":
                _add_run(inp, q, used, problems)
            elif kind == "table":
                _add_table(inp, q, used, problems)
            elif kind == "campaign":
                _add_campaign(inp, q, used, problems)
            elif kind == "bench":
                _add_bench(inp, q, used, problems)
            else:
                _add_junit(inp, q, problems)
        except InputError as exc:
            problems += exc.problems
    if problems:
        raise InputError(problems)
    return inp


def _add_run(inp: Inputs, q: Path, used: set, problems: list, *, label=None, case=None):
    run = read_run(q)  # InputError naming file and field
    inp.files_read += [q / n for n in ("summary.json", "trajectory.csv", "trajectory.csv.gz", "events.json") if (q / n).is_file()]
    lab = _unique(label or q.name, used)
    fl = Flight(lab, run.summary, inp.rel(q / "summary.json"), run=run, case=case or run.summary.get("case"), source="run")
    for name in ("timeline.png", "clearance.png", "keepin.png", "limits.png", "thrusters.png", "view3d.png"):
        if (q / name).is_file():
            fl.figures[name] = q / name
    inp.flights.append(fl)


def _add_table(inp: Inputs, q: Path, used: set, problems: list):
    path = q / "table.json"
    rows = _json(path, problems, list)
    if rows is None:
        return
    good = []
    for i, r in enumerate(rows):
        if not isinstance(r, dict):
            problems.append(Problem(str(path), f"[{i}]", f"expected an object, got {type(r).__name__}"))
            continue
        if not isinstance(r.get("case"), str):
            problems.append(Problem(str(path), f"[{i}].case", "missing or not a string"))
            continue
        if not isinstance(r.get("monitor"), dict):
            problems.append(Problem(str(path), f"[{i}].monitor", "missing or not an object"))
            continue
        good.append(r)
    if len(good) != len(rows):
        return
    inp.files_read.append(path)
    tlabel = _unique(q.name, used)
    inp.tables.append((tlabel, q, rows))
    # per-case run folders beside table.json (when the table writes them): full flights
    sub = {d.name: d for d in q.iterdir() if d.is_dir() and (d / "summary.json").is_file()}
    for r in rows:
        case = r["case"]
        d = sub.get(case) or sub.get(case.replace("+", "_"))
        if d is not None:
            _add_run(inp, d, used, problems, label=f"{tlabel}-{case}", case=case)
            inp.flights[-1].source = "table"
        else:
            inp.flights.append(Flight(_unique(f"{tlabel}-{case}", used), r, f"{inp.rel(path)}#{case}", case=case, source="table"))


def _add_campaign(inp: Inputs, q: Path, used: set, problems: list):
    rows, summary = [], []
    csv_ev = json_ev = None
    rows_file = _campaign_csv(q)
    if rows_file is not None:
        rows = read_campaign_csv(rows_file, problems)
        csv_ev = inp.rel(rows_file)
        inp.files_read.append(rows_file)
    if (q / "campaign.json").is_file():
        doc = _json(q / "campaign.json", problems, (list, dict))
        if isinstance(doc, dict):
            doc = [doc] if "runs" in doc else [v for v in doc.values() if isinstance(v, dict)]
        for i, e in enumerate(doc or []):
            if not isinstance(e, dict):
                problems.append(Problem(str(q / "campaign.json"), f"[{i}]", f"expected an object, got {type(e).__name__}"))
            elif not isinstance(e.get("runs"), int):
                problems.append(Problem(str(q / "campaign.json"), f"[{i}].runs", "missing or not an integer"))
            else:
                summary.append(e)
        json_ev = inp.rel(q / "campaign.json")
        inp.files_read.append(q / "campaign.json")
    setup = {}
    if (q / "campaign-setup.json").is_file():
        doc = _json(q / "campaign-setup.json", problems, dict)
        setup = doc or {}
        inp.files_read.append(q / "campaign-setup.json")
    inp.campaigns.append(Campaign(q, _unique(q.name, used), rows, summary, csv_ev, json_ev, (q / "campaign.parquet").is_file(), setup))


def _add_bench(inp: Inputs, q: Path, used: set, problems: list):
    rows, solvers, ev = [], [], []
    if (q / "bench.json").is_file():
        doc = _json(q / "bench.json", problems, list)
        for i, r in enumerate(doc or []):
            if not isinstance(r, dict):
                problems.append(Problem(str(q / "bench.json"), f"[{i}]", f"expected an object, got {type(r).__name__}"))
                continue
            for key in ("horizon", "solver", "step_ms_p99"):
                if key not in r:
                    problems.append(Problem(str(q / "bench.json"), f"[{i}].{key}", "missing"))
            v = r.get("step_ms_p99")
            if v is not None and not isinstance(v, (int, float)):
                problems.append(Problem(str(q / "bench.json"), f"[{i}].step_ms_p99", f"not a number: {v!r}"))
            rows.append(r)
        ev.append(inp.rel(q / "bench.json"))
        inp.files_read.append(q / "bench.json")
    if (q / "solvers.json").is_file():
        doc = _json(q / "solvers.json", problems, list)
        solvers = [r for r in (doc or []) if isinstance(r, dict)]
        if doc is not None and len(solvers) != len(doc):
            problems.append(Problem(str(q / "solvers.json"), "(top level)", "every row must be an object"))
        ev.append(inp.rel(q / "solvers.json"))
        inp.files_read.append(q / "solvers.json")
    inp.benches.append(Bench(q, _unique(q.name, used), rows, solvers, ev))


def _add_junit(inp: Inputs, q: Path, problems: list):
    by = read_junit(q, problems)
    if by:
        inp.junits.append(Junit(q, inp.rel(q), by))
        inp.files_read.append(q)


def num(v) -> float | None:
    """A finite number, or None (missing, null, bool, NaN, text)."""
    if isinstance(v, bool) or not isinstance(v, (int, float)):
        return None
    return float(v) if math.isfinite(v) else None
