"""Putting a report together: inputs -> missions and figures -> claims, requirements, statistics,
provenance -> the writers.
"""

from __future__ import annotations

import json
import multiprocessing as mp
import os
import shlex
import shutil
import time
from dataclasses import dataclass, field
from pathlib import Path

from .. import figures as F
from ..files import InputError
from .claims import Claim, build_claims
from .inputs import Inputs, load_inputs, num
from .provenance import build_provenance, display_path, run_command
from .stats import (
    Group,
    campaign_groups,
    reproduce_command,
    stated_without_rows,
    worst_flights,
)
from .trace import Requirement, build_requirements


@dataclass
class CampaignSection:
    label: str
    evidence: list
    groups: list[Group]
    worst: list[tuple[dict, str, bool]]   # (row, command, recorded?)
    command: str
    from_rows: bool


@dataclass
class FlightText:
    events: list            # FlightEvent
    command: str
    recorded: bool


@dataclass
class Report:
    inputs: Inputs
    claims: list[Claim]
    requirements: list[Requirement]
    campaigns: list[CampaignSection]
    flight_text: dict       # label -> FlightText
    provenance: dict
    notes: list = field(default_factory=list)
    build_s: float = 0.0


def _mission_for(flight, default_file: Path | None, cache: dict, notes: list):
    path = F.mission_path_of(flight.run) if flight.run is not None else None
    if path is None and isinstance(flight.get("mission_file"), str) and Path(flight.get("mission_file")).is_file():
        path = Path(flight.get("mission_file"))
    path = path or default_file
    if path is None:
        return None, None
    key = (str(Path(path).resolve()), flight.get("mode"))
    if key not in cache:
        from ..files import load_mission

        cache[key] = load_mission(path, mode=flight.get("mode"))  # InputError -> exit 2
    m = cache[key]
    if m.name != flight.get("mission"):
        notes.append(f"{flight.label}: flown mission '{flight.get('mission')}' is not the mission file's '{m.name}' "
                     f"({path}): geometry not used for this flight")
        return None, None
    return m, Path(path)


def build(paths, out: Path | None, *, mission_file=None, argv=None, figures: bool = True) -> Report:
    """Read ``paths`` and build the report's content; figures missing from run folders go to ``out/figures``."""
    t0 = time.perf_counter()
    inputs = load_inputs(paths)
    default = Path(mission_file) if mission_file else None
    if default is not None and not default.is_file():
        raise InputError([F.Problem(str(default), "(file)", "no such mission file (--mission)")])
    notes: list = []
    cache: dict = {}
    # --mission first: a recorded copy of it elsewhere (the checkout a flight was flown in) is
    # then listed under this checkout's path (build_provenance lists one file per content)
    mission_files: list[Path] = [default] if default is not None else []
    for f in inputs.flights:
        f.mission, f.mission_file = _mission_for(f, default, cache, notes)
        if f.mission_file is not None and f.mission_file not in mission_files:
            mission_files.append(f.mission_file)
    for c in inputs.campaigns:
        m = c.setup.get("mission")
        if isinstance(m, str) and Path(m).is_file() and Path(m) not in mission_files:
            mission_files.append(Path(m))
    if any(f.mission is None for f in inputs.flights):
        notes.append("flights without a mission file (recorded or --mission): figures show the logs alone; limits, tank "
                     "and f_max from the summary where recorded")
    # figures: the run folder's own, else drawn into out/figures/<label>/
    flight_text = {}
    for f in inputs.flights:
        mf = str(f.mission_file) if f.mission_file else None  # as recorded (see _campaign_command)
        cmd, rec = run_command(f, mf)
        flight_text[f.label] = FlightText(F.flight_events(f.run) if f.run is not None else [], cmd, rec)
    if figures:
        _all_figures([f for f in inputs.flights if f.run is not None], out, inputs)
    claims = build_claims(inputs)
    reqs = build_requirements(inputs, claims)
    camps = []
    for c in inputs.campaigns:
        groups = campaign_groups(c) if c.rows else stated_without_rows(c)
        cmf = str(c.setup["mission"]) if isinstance(c.setup.get("mission"), str) else (display_path(default) if default else None)
        worst = [(r, *reproduce_command(r, cmf)) for r in worst_flights(c)]
        camps.append(CampaignSection(c.label, [e for e in (c.csv_evidence, c.json_evidence) if e], groups, worst,
                                     _campaign_command(c, default), bool(c.rows)))
    prov = build_provenance(inputs, list(argv or []), mission_files)
    prov["input_commands"] = _input_commands(inputs, flight_text, camps, default)
    rep = Report(inputs, claims, reqs, camps, flight_text, prov, notes)
    rep.build_s = time.perf_counter() - t0
    return rep


_MAKERS = {"timeline.png": F.fig_timeline, "clearance.png": F.fig_clearance, "keepin.png": F.fig_keepin,
           "limits.png": F.fig_limits, "thrusters.png": F.fig_thrusters, "view3d.png": F.fig_view3d}
_JOBS: list = []   # (flight, folder) of the figures to draw; read by forked workers


def _draw(k: int):
    """Draw job ``k``'s missing figures and its interactive view: ({name: path}, plotly JSON)."""
    f, d = _JOBS[k]
    made = {}
    missing = [n for n in F.FIGURES if n not in f.figures]
    if missing and d is not None:
        d.mkdir(parents=True, exist_ok=True)
        events = F.flight_events(f.run)
        for name in missing:
            made[name] = _MAKERS[name](f.run, f.mission, events, d / name)
    return made, F.plotly_view3d(f.run, f.mission).to_json()


def _all_figures(flights, out: Path | None, inputs: Inputs):
    """Figures missing from the run folders go to ``out/figures/<label>/``; two processes when there are several."""
    global _JOBS
    _JOBS = [(f, out / "figures" / f.label if out is not None else None) for f in flights]
    try:
        results = None
        workers = min(2, os.cpu_count() or 1, len(_JOBS))
        if workers > 1 and "fork" in mp.get_all_start_methods():
            try:
                with mp.get_context("fork").Pool(workers) as pool:
                    results = pool.map(_draw, range(len(_JOBS)))
            except (OSError, mp.ProcessError):
                results = None   # no second process here: draw them in this one
        if results is None:
            results = [_draw(k) for k in range(len(_JOBS))]
    finally:
        _JOBS = []
    for f, (made, spec) in zip(flights, results):
        f.figures.update(made)
        f.plotly = spec
        for name, p in f.figures.items():
            f.figures_rel[name] = inputs.rel(p)


def _campaign_command(c, default) -> str:
    r = c.rows[0] if c.rows else {}
    st = c.setup
    seed = st.get("seed", r.get("seed") if c.rows else next((e.get("seed") for e in c.summary if "seed" in e), None))
    n = st.get("runs") or (len({r.get("flight") for r in c.rows}) if c.rows else next((e.get("runs") for e in c.summary), None))
    # a recorded path is shown as recorded: made relative to the working folder it would read
    # differently from one checkout to another (a table flown in /work/main showed
    # "missions/gateway.yaml" there and "/work/main/missions/gateway.yaml" in a clone)
    mission = str(st["mission"]) if isinstance(st.get("mission"), str) else (display_path(default) if default else "MISSION.yaml")
    parts = ["qpmpc", "campaign", mission, "--runs", str(n)]
    if seed is not None:
        parts += ["--seed", str(seed)]
    mode = st.get("mode") or r.get("mode")
    if mode:
        parts += ["--mode", str(mode)]
    if isinstance(st.get("dispersions"), str):
        parts += ["--dispersions", st["dispersions"]]
    return " ".join(shlex.quote(p) for p in parts)


def _input_commands(inputs: Inputs, flight_text, camps, default) -> list[dict]:
    out = []
    for label, path, rows in inputs.tables:
        out.append({"input": inputs.rel(path), "command": "qpmpc table --out " + shlex.quote(display_path(path))
                    + (f" --mission {shlex.quote(display_path(default))}" if default else ""), "recorded": False})
    for f in inputs.flights:
        if f.source == "run" and f.run is not None:
            t = flight_text[f.label]
            out.append({"input": inputs.rel(f.run.path), "command": t.command + f" --out {shlex.quote(display_path(f.run.path))}"
                        if not t.recorded else t.command, "recorded": t.recorded})
    for c, sec in zip(inputs.campaigns, camps):
        out.append({"input": inputs.rel(c.path), "command": sec.command + f" --out {shlex.quote(display_path(c.path))}", "recorded": False})
    for b in inputs.benches:
        hs = sorted({r.get("horizon") for r in b.rows if r.get("config", "reference") == "reference" and isinstance(r.get("horizon"), int)})
        steps = next((r.get("steps") for r in b.rows if isinstance(r.get("steps"), int)), None)
        solvers = sorted({str(r.get("solver")) for r in b.rows if r.get("solver")})
        parts = ["qpmpc", "bench"] + (["--horizons", ",".join(map(str, hs))] if hs else []) + \
                (["--steps", str(steps)] if steps else []) + (["--solvers", ",".join(solvers)] if solvers else []) + \
                (["--suite"] if b.solvers else []) + ["--out", display_path(b.path)]
        out.append({"input": inputs.rel(b.path), "command": " ".join(shlex.quote(p) for p in parts), "recorded": False})
    return out


def claims_json(rep: Report) -> list[dict]:
    return [c.as_json() for c in rep.claims]


def write_report(rep: Report, out: Path, *, html: bool = True, markdown: bool = True) -> list[Path]:
    from .html import render_html
    from .markdown import render_markdown

    out.mkdir(parents=True, exist_ok=True)
    written = []
    if markdown:
        # the markdown links figures inside DIR: copy those that live in the run folders
        for f in rep.inputs.flights:
            for name, p in f.figures.items():
                dst = out / "figures" / f.label / name
                if Path(p).resolve() != dst.resolve():
                    dst.parent.mkdir(parents=True, exist_ok=True)
                    shutil.copyfile(p, dst)
        (out / "report.md").write_text(render_markdown(rep, figure_dir="figures"), encoding="utf-8")
        written.append(out / "report.md")
    with open(out / "claims.json", "w", encoding="utf-8") as fh:
        json.dump(claims_json(rep), fh, indent=2)
    written.append(out / "claims.json")
    with open(out / "requirements.json", "w", encoding="utf-8") as fh:
        json.dump([r.as_json() for r in rep.requirements], fh, indent=2)
    written.append(out / "requirements.json")
    if html:
        (out / "index.html").write_text(render_html(rep), encoding="utf-8")
        written.append(out / "index.html")
    return written


__all__ = ["build", "write_report", "Report", "claims_json", "num"]
