"""Provenance of a report: package version, git commit, sha256 of every mission, station and vehicle
file (and of every input file read), the machine, the date and the command lines.
"""

from __future__ import annotations

import datetime as _dt
import hashlib
import os
import platform
import shlex
import subprocess
import sys
from pathlib import Path

from .inputs import Inputs, num

REPO = Path(__file__).resolve().parents[2]


def display_path(p) -> str:
    """``p`` relative to the working folder when inside it (reports stay the same from one checkout to another)."""
    try:
        rp = Path(p).resolve()
        rel = rp.relative_to(Path.cwd().resolve())
        return str(rel).replace(os.sep, "/") or "."
    except (ValueError, OSError):
        return str(p)


def sha256(path) -> str:
    h = hashlib.sha256()
    with open(path, "rb") as f:
        for chunk in iter(lambda: f.read(1 << 20), b""):
            h.update(chunk)
    return h.hexdigest()


def package_version() -> str:
    try:
        from importlib.metadata import version

        return version("freeflyer-qpmpc")
    except Exception:  # noqa: BLE001 - not installed as a distribution
        return "unknown (not installed)"


def git_commit(repo: Path = REPO) -> dict:
    """``{"commit", "dirty"}`` of the checkout the code runs from, or ``{"commit": None, "why"}``."""
    try:
        out = subprocess.run(["git", "-C", str(repo), "rev-parse", "HEAD"], capture_output=True, text=True, timeout=10)
        if out.returncode != 0:
            return {"commit": None, "why": "not a git checkout"}
        st = subprocess.run(["git", "-C", str(repo), "status", "--porcelain", "--untracked-files=no"],
                            capture_output=True, text=True, timeout=20)
        return {"commit": out.stdout.strip(), "dirty": bool(st.stdout.strip()) if st.returncode == 0 else None}
    except (OSError, subprocess.SubprocessError) as exc:
        return {"commit": None, "why": f"git not available: {type(exc).__name__}"}


def machine() -> dict:
    from sim.bench import cpu_model

    return {"platform": platform.platform(), "machine": platform.machine(), "cpu": cpu_model(), "cpu_count": os.cpu_count(),
            "python": platform.python_version(), "host": platform.node()}


def run_record(repo: Path = REPO) -> dict:
    """What a campaign's results were flown with: the checkout (:func:`git_commit`), the machine
    (:func:`machine`) and the versions of the packages a flight's numbers depend on: the same
    commit can fly differently on another machine (docs/evidence/COMMITS.md). No load or time:
    the same checkout on the same machine writes the same record."""
    from sim.bench import _version

    return {"package": package_version(), **git_commit(repo), "machine": machine(),
            "versions": {m: _version(m) for m in ("numpy", "scipy", "osqp", "mujoco", "python-fcl", "pyarrow")}}


def model_files(mission_file: Path) -> list[tuple[str, Path]]:
    """``(role, path)`` of a mission file and the station, vehicle and mesh files it names (built-ins included)."""
    from ..files import BUILTIN_STATIONS, BUILTIN_VEHICLES, InputError, read_yaml

    out = [("mission", mission_file)]
    try:
        m = read_yaml(mission_file)
    except InputError:
        return out
    data = Path(__file__).resolve().parents[1] / "data"
    for role, table in (("station", BUILTIN_STATIONS), ("vehicle", BUILTIN_VEHICLES)):
        ref = m.get(role)
        if not isinstance(ref, str):
            continue
        p = data / table[ref] if ref in table else (mission_file.parent / ref)
        if p.is_file():
            out.append((role, p))
            if role == "station":
                try:
                    st = read_yaml(p)
                except InputError:
                    continue
                for b in st.get("bodies") or []:
                    if isinstance(b, dict) and isinstance(b.get("file"), str) and (p.parent / b["file"]).is_file():
                        out.append(("station mesh", p.parent / b["file"]))
    return out


def run_command(f, mission_file: str | None) -> tuple[str, bool]:
    """(the ``qpmpc run`` line of a flight, recorded?) — summary's ``command`` when present, else rebuilt."""
    s = f.summary
    if isinstance(s.get("command"), str) and s["command"].strip():
        return s["command"], True
    if f.source == "table" and f.case:
        return "qpmpc table" + (f" --mission {shlex.quote(mission_file)}" if mission_file else ""), False
    parts = ["qpmpc", "run", mission_file or "MISSION.yaml", "--mode", str(s.get("mode"))]
    fail = s.get("failed_thrusters") or []
    if fail:
        parts += ["--fail", ",".join(map(str, fail))]
        if num(s.get("fail_at_s")) is not None:
            parts += ["--fail-at", f"{num(s['fail_at_s']):g}"]
        if s.get("fail_kind"):
            parts += ["--fail-kind", str(s["fail_kind"])]
    if f.monitor.get("enabled") is False:
        parts.append("--no-monitor")
    if isinstance(s.get("seed"), int):
        parts += ["--seed", str(s["seed"])]
    if s.get("completed") is not True and num(s.get("sim_time_s")) is not None:
        parts += ["--max-time", f"{num(s['sim_time_s']):g}"]
    if isinstance(s.get("horizon"), int) and s["horizon"] != 20:
        parts += ["--horizon", str(s["horizon"])]
    rate = num(s.get("control_rate_hz"))
    if rate is not None and rate != 10.0:
        parts += ["--rate", f"{rate:g}"]
    return " ".join(shlex.quote(p) for p in parts), False


def build_provenance(inputs: Inputs, argv: list[str], mission_files: list[Path]) -> dict:
    files = []
    seen = set()
    for mf in mission_files:
        for role, p in model_files(mf):
            # once per file and per content: a campaign's recorded mission that is a copy of the
            # --mission file elsewhere (the checkout it was flown in) is the same input, and the
            # page stays the same in any checkout
            h = sha256(p)
            if p.resolve() in seen or (role, h) in seen:
                continue
            seen.update({p.resolve(), (role, h)})
            files.append({"role": role, "path": display_path(p), "sha256": h})
    inputs_hashed = [{"path": inputs.rel(p), "sha256": sha256(p), "bytes": p.stat().st_size} for p in inputs.files_read]
    bench_machine = next((r.get("machine") for b in inputs.benches for r in b.rows if isinstance(r.get("machine"), dict)), None)
    return {
        "package": "freeflyer-qpmpc", "version": package_version(), "git": git_commit(),
        "date_utc": _dt.datetime.now(_dt.timezone.utc).replace(microsecond=0).isoformat(),
        "machine": machine(), "bench_machine": bench_machine,
        "report_command": "qpmpc report " + " ".join(shlex.quote(a) for a in argv) if argv else " ".join(map(shlex.quote, sys.argv)),
        "inputs_base": display_path(inputs.base), "inputs": list(inputs.given),
        "model_files": files, "input_files": inputs_hashed,
    }
