"""``qpmpc campaign``: a seeded Monte Carlo of dispersed, fault-injected flights, monitor on and off.

Layout (``docs/campaign.md`` tells the user's side):

* :mod:`.draws` - what each flight flies: today's fault-only draws, or a dispersions file
  (faults, initial state, mass/inertia mismatch, navigation error) with stratified classes and a
  Latin hypercube;
* :mod:`.engines` - where: local processes (default) or Dask (``--scheduler ADDRESS|local``);
* :mod:`.flights` - one flight: its job, its ``qpmpc run`` command, its row;
* :mod:`.output` - ``campaign.csv`` appended and flushed row by row, ``campaign.parquet``;
* :mod:`.statistics` - ``campaign.json`` with Clopper-Pearson bounds, per monitor setting and
  fault class;
* :mod:`.progress` - a bar with the time left on a terminal, plain lines in logs.

Output folder ``DIR``: ``campaign-setup.json`` (what ``--resume`` needs), ``campaign.csv``,
``draws/<flight>.yaml`` (a dispersed flight's draw file, for its command), ``flights/<index>/``
(summary, trajectory and events of each flight that collided, entered a keep-out, left the tube,
ended held or triggered the monitor), and at the end ``campaign.parquet`` and ``campaign.json``. An interrupted
campaign (Ctrl-C: exit 130) keeps its rows and has no ``campaign.json``; ``--resume DIR`` flies
the rest.
"""

from __future__ import annotations

import hashlib
import json
import math
import os
import shutil
import sys
from pathlib import Path

from .draws import AFTER_ONSET_S, ONSET_MAX_S, ONSET_MIN_S, draw_fault  # noqa: F401 (public)

SETUP = "campaign-setup.json"
SETUP_VERSION = 1
#: ``--monitor``: the monitor settings flown for each draw
MONITOR_SETTINGS = {"both": (True, False), "on": (True,), "off": (False,)}
MAX_RUNS = 1_000_000


def add_arguments(m) -> None:
    """Arguments of ``qpmpc campaign``."""
    m.description = ("A seeded Monte Carlo of fault-injected (and, with --dispersions, dispersed) flights, each flown "
                     "with the monitor on and off (--monitor on|off: one setting). Rows are appended to DIR/campaign.csv as flights finish; "
                     "--resume DIR flies only the missing ones.")
    m.add_argument("mission", nargs="?", help="mission file (not needed with --resume)")
    m.add_argument("--runs", type=int, default=None, help="number of draws (each flown monitor on and off, or as --monitor says)")
    m.add_argument("--seed", type=int, default=None, help="campaign seed, an integer >= 0 (default 0)")
    m.add_argument("--workers", type=int, default=1,
                   help="worker processes (local processes, or the Dask LocalCluster); capped at the flights to fly")
    m.add_argument("--scheduler", default=None, metavar="ADDRESS|local",
                   help="run on a Dask distributed cluster: a scheduler address (tcp://host:8786), or 'local' for "
                   "a LocalCluster of --workers processes started here")
    m.add_argument("--dispersions", default=None, metavar="FILE",
                   help="YAML file of dispersions: fault classes, initial state, mass/inertia and navigation errors "
                   "(docs/campaign.md); default: today's fault-only draws")
    m.add_argument("--resume", default=None, metavar="DIR", help="complete the campaign in DIR (flies the missing flights)")
    m.add_argument("--out", default=None, help="output folder (default runs/<mission name>-campaign); must not hold a campaign")
    m.add_argument("--mode", choices=["flyby", "linger"], default=None, help="overrides the mission file's mode")
    m.add_argument("--recovery", action="store_const", const=True, default=None,
                   help="monitor-on flights resume after a trigger when the recovery supervisor certifies the vehicle "
                   "(qpmpc run's default) and fly to the mission's time limit; without it they hold to the end of a "
                   "fault-safety window (onset + 45 s)")
    m.add_argument("--monitor", choices=list(MONITOR_SETTINGS), default=None,
                   help="the monitor settings flown for each draw: both (default), on, or off (e.g. --monitor on "
                   "for a large campaign about the monitor's own claims; the rows keep their indices)")


def _cmd(flag: str, message: str) -> str:
    return f"error: (command line): {flag}: {message}"


def _sha256(path) -> str:
    return hashlib.sha256(Path(path).read_bytes()).hexdigest()


def _check_writable(out: Path) -> str | None:
    """Why ``out`` cannot be a campaign folder (None if it can); creates it when missing."""
    if out.exists() and not out.is_dir():
        return f"{out} exists and is not a folder"
    try:
        out.mkdir(parents=True, exist_ok=True)
        probe = out / ".write-check"
        probe.write_bytes(b"ok")
        probe.unlink()
    except OSError as exc:
        return f"{out} cannot be written: {exc.strerror or exc}"
    return None


def _setup(args, problems: list):
    """The campaign's fixed setup (new, or read back for --resume), or None after adding problems."""
    from .draws import Dispersions, spec_document

    if args.resume is not None:
        out = Path(args.resume)
        sp = out / SETUP
        if not sp.is_file():
            problems.append(_cmd("--resume", f"{out} holds no campaign ({SETUP} is missing)"))
            return None
        try:
            setup = json.loads(sp.read_text())
            if setup.get("version") != SETUP_VERSION:
                raise ValueError(f"version {setup.get('version')!r}")
        except (OSError, ValueError) as exc:
            problems.append(_cmd("--resume", f"{sp} cannot be read: {exc}"))
            return None
        setup.setdefault("monitor", "both")  # campaigns from before --monitor flew both
        setup.setdefault("recovery", False)  # and before --recovery, held
        given = {"mission": args.mission and os.path.abspath(args.mission), "runs": args.runs, "seed": args.seed,
                 "mode": args.mode, "monitor": getattr(args, "monitor", None), "recovery": getattr(args, "recovery", None)}
        for key, v in given.items():
            if v is not None and v != setup[key]:
                problems.append(_cmd(f"--{key}" if key != "mission" else "MISSION",
                                     f"{v} differs from the campaign being resumed ({setup[key]})"))
        if args.out is not None and os.path.abspath(args.out) != os.path.abspath(args.resume):
            problems.append(_cmd("--out", "not with --resume (the campaign's folder is DIR)"))
        if args.dispersions is not None:
            from .draws import load_dispersions

            stored = setup["dispersions_spec"]  # normalized: a campaign from before a field was added has its default
            stored = None if stored is None else spec_document(Dispersions.model_validate(stored))
            if spec_document(load_dispersions(args.dispersions)) != stored:
                problems.append(_cmd("--dispersions", "differs from the dispersions of the campaign being resumed"))
        if os.path.exists(setup["mission"]) and _sha256(setup["mission"]) != setup["mission_sha256"]:
            problems.append(_cmd("--resume", f"the mission file {setup['mission']} changed since the campaign started"))
        setup["out"] = str(out)
        setup["spec"] = None if setup["dispersions_spec"] is None else Dispersions.model_validate(setup["dispersions_spec"])
        return setup
    if args.mission is None:
        problems.append(_cmd("MISSION", "a mission file is needed (or --resume DIR)"))
    if args.runs is None:
        problems.append(_cmd("--runs", "the number of draws is needed (or --resume DIR)"))
    elif not 1 <= args.runs <= MAX_RUNS:
        problems.append(_cmd("--runs", f"must be within [1, {MAX_RUNS}], got {args.runs}"))
    seed = 0 if args.seed is None else args.seed
    if seed < 0:
        problems.append(_cmd("--seed", f"must be an integer >= 0, got {seed}"))
    if problems:
        return None
    spec = None
    if args.dispersions is not None:
        from .draws import load_dispersions

        spec = load_dispersions(args.dispersions)  # InputError -> exit 2
    return {"version": SETUP_VERSION, "mission": os.path.abspath(args.mission), "mode": args.mode,
            "mission_sha256": _sha256(args.mission) if os.path.isfile(args.mission) else None,
            "runs": int(args.runs), "seed": int(seed), "monitor": getattr(args, "monitor", None) or "both",
            "recovery": bool(getattr(args, "recovery", None)),
            "dispersions": None if args.dispersions is None else os.path.abspath(args.dispersions),
            "dispersions_spec": spec_document(spec), "out": args.out, "spec": spec}


def main(args) -> int:
    from sim.files import load_mission

    from . import output, statistics
    from .draws import Sampler, check_against_vehicle, write_draw_file
    from .engines import cpu_count, make_engine
    from .flights import Job, command, fly_job, row_index
    from .progress import Progress

    problems: list[str] = []
    if args.workers < 1:
        problems.append(_cmd("--workers", f"must be >= 1, got {args.workers}"))
    if args.scheduler is not None and not args.scheduler.strip():
        problems.append(_cmd("--scheduler", "is empty (give a scheduler address, or 'local')"))
    setup = _setup(args, problems)
    if problems:
        print("\n".join(problems), file=sys.stderr)
        return 2
    mission = load_mission(setup["mission"], mode=setup["mode"])  # InputError -> exit 2 in sim.cli
    if setup["mission_sha256"] is None:
        setup["mission_sha256"] = _sha256(setup["mission"])
    spec = setup.pop("spec")
    n_thr = mission.vehicle.n_thrusters
    if spec is not None:
        check_against_vehicle(spec, n_thr, setup["dispersions"] or "(dispersions)")
    out = Path(setup["out"]) if setup["out"] else Path("runs") / f"{mission.name}-campaign"
    resume = args.resume is not None
    if not resume and ((out / SETUP).exists() or (out / "campaign.csv").exists()):
        print(_cmd("--out", f"{out} already holds a campaign (never overwritten): complete it with --resume {out}, "
                   "or choose another folder"), file=sys.stderr)
        return 2
    existed = out.exists()
    why = _check_writable(out)
    if why:
        print(_cmd("--resume" if resume else "--out", why), file=sys.stderr)
        return 2
    csv_path = out / "campaign.csv"
    try:
        done = {r["index"] for r in output.read_rows(csv_path, repair=True)}
        output.upgrade(csv_path)  # an older campaign's file gets the identification columns (empty) first
    except output.CorruptCampaign as exc:
        print(_cmd("--resume", str(exc)), file=sys.stderr)
        return 2

    runs, seed = setup["runs"], setup["seed"]
    sampler = Sampler(spec, seed, runs, n_thr)
    settings = MONITOR_SETTINGS[setup["monitor"]]
    mission_arg = setup["mission"]
    jobs, draw_files = [], []
    for i in range(runs):
        draw = sampler.draw(i)
        draw_file = None
        if draw.dispersed:
            path = out / "draws" / f"{i}.yaml"
            if any(row_index(i, mon) not in done for mon in settings) or not path.exists():
                draw_files.append((draw, path))
            draw_file = str(path.resolve())
        for monitor in settings:
            idx = row_index(i, monitor)
            if idx in done:
                continue
            rerun = str((out / "flights" / str(idx) / "rerun").resolve())
            recovery = bool(setup["recovery"]) and monitor
            jobs.append(Job(idx, monitor, draw, seed, command(mission_arg, mission.mode.value, draw, monitor, seed,
                                                              draw_file, rerun, recovery=recovery), recovery=recovery))

    interrupted = False
    if jobs:
        workers = args.workers
        if workers > len(jobs):
            print(f"campaign: --workers {workers} capped at {len(jobs)}, the number of flights to fly", file=sys.stderr)
            workers = len(jobs)
        if args.scheduler is None and workers > cpu_count():
            print(f"campaign: {workers} workers on {cpu_count()} cores: flights share the cores", file=sys.stderr)
        if resume:
            print(f"campaign: resuming {out}: {len(done)} flights done, {len(jobs)} to fly", file=sys.stderr)
        try:
            engine = make_engine(args.scheduler, workers)
        except BaseException as exc:  # a scheduler that cannot be reached is the user's input
            if not existed and not any(out.iterdir()):
                out.rmdir()  # nothing written for a campaign that never started
            if isinstance(exc, (KeyboardInterrupt, SystemExit)):
                raise
            print(_cmd("--scheduler", f"cannot start or reach {args.scheduler}: {type(exc).__name__}: {exc}"),
                  file=sys.stderr)
            return 2
        progress = None
        writer = None
        try:
            if not resume:
                setup_doc = {k: v for k, v in setup.items() if k != "out"}
                tmp = out / (SETUP + ".tmp")
                tmp.write_text(json.dumps(setup_doc, indent=2))
                os.replace(tmp, out / SETUP)
            for draw, path in draw_files:
                path.parent.mkdir(exist_ok=True)
                write_draw_file(draw, path)
            for stale in ("campaign.json", "campaign.parquet"):
                if (out / stale).exists():
                    (out / stale).unlink()  # they would not describe the rows while flights are missing
            writer = output.RowWriter(csv_path)
            print(f"campaign: {len(jobs)} flights on {engine.describe()}", file=sys.stderr, flush=True)
            progress = Progress(len(jobs))
            from sim.flight import write_outputs

            for job, (row, result) in engine.run(fly_job, mission, jobs):
                if result is not None:  # the flight's files first: a row always has its files
                    fdir = out / "flights" / str(job.index)
                    if fdir.exists():
                        shutil.rmtree(fdir)  # the same flight's, from a session stopped before its row
                    write_outputs(result, fdir)
                writer.append(row)
                progress.update(row)
        except KeyboardInterrupt:
            interrupted = True
        finally:
            engine.close()
            if writer is not None:
                writer.close()
            if progress is not None:
                progress.close()
        if interrupted:
            n = len(output.read_rows(csv_path))
            print(f"interrupted: {n} of {len(settings) * runs} flights kept in {csv_path}; no campaign.json written. "
                  f"Resume with: qpmpc campaign --resume {out}", file=sys.stderr)
            return 130

    rows = output.read_rows(csv_path)
    expected = {row_index(i, m) for i in range(runs) for m in settings}
    missing = expected - {r["index"] for r in rows}
    if missing:  # cannot happen unless the file was edited meanwhile
        print(f"internal error: {len(missing)} flights missing from {csv_path}; run --resume {out}", file=sys.stderr)
        return 1
    rows = [r for r in rows if r["index"] in expected]
    output.write_sorted(csv_path, rows)
    output.write_parquet(out / "campaign.parquet", rows)
    summary = statistics.summarize(rows, seed=seed, runs=runs, recovery=bool(setup["recovery"]))
    from ..report.provenance import run_record

    record = run_record()  # of the checkout and machine writing this (a resume may have flown rows elsewhere)
    for g in summary:
        g["provenance"] = record
    tmp = out / "campaign.json.tmp"
    tmp.write_text(json.dumps(_finite(summary), indent=2, allow_nan=False))
    os.replace(tmp, out / "campaign.json")
    for g in summary:
        print(statistics.describe(g))
    errors = sum(g["errors"] for g in summary)
    if errors:
        print(f"campaign: {errors} flights raised an error (their rows say which; see the 'error' column)", file=sys.stderr)
    print(f"results in {out}/ (campaign.csv, campaign.parquet, campaign.json)")
    return 0


def _finite(v):
    """``v`` with non-finite floats as None (JSON has no NaN)."""
    if isinstance(v, dict):
        return {k: _finite(x) for k, x in v.items()}
    if isinstance(v, list):
        return [_finite(x) for x in v]
    if isinstance(v, float) and not math.isfinite(v):
        return None
    return v


campaign_main = main
