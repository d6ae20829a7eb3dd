#!/usr/bin/env python
"""Closed loop of the bench suite's classes under one controller configuration: iteration counts.

Flies each class (sim/bench_suite.py: the controller's RK4 model as the plant, deterministic) with
``MPCSettings`` overrides (e.g. ``{"solver": "piqp"}`` or an OSQP setting) and prints, per class,
the solver's iterations p50 / p99 / max, the steps at the iteration budget, the QP failures and the
step's CPU time p50 / p99 (the thread's CPU time: on a shared machine the wall time is not
comparable, the iterations are, across runs and machines with the same versions).

Usage::

    .venv/bin/python benchmarks/backend_compare.py --classes corridor-8-binding,flyby-4-off --label before
    .venv/bin/python benchmarks/backend_compare.py --overrides '{"solver": "piqp"}' --label piqp --out runs/backend-compare
    .venv/bin/python benchmarks/backend_compare.py --config 'carried={"solver_settings": {"reset_rho": false}}' \
        --config 'reset={}' --config 'piqp={"solver": "piqp"}'

``--config LABEL=JSON`` (repeatable) flies every class under each configuration in turn, class by
class, in one process (the same code for all of them; on a shared machine the CPU times of one
class's configurations are then minutes apart, not a whole run apart).

Appends one JSON row per class and configuration to ``DIR/rows.jsonl`` (with the label,
overrides, commit and load).
"""

from __future__ import annotations

import argparse
import json
import os
import subprocess
import sys
import time
from pathlib import Path

import numpy as np

REPO = Path(__file__).resolve().parents[1]
if str(REPO) not in sys.path:
    sys.path.insert(0, str(REPO))


def fly(fc, max_time, overrides) -> dict:
    from sim import bench_suite as bs

    fl = bs.fly_class(fc, max_time=max_time, overrides=overrides)
    it = np.array([s["iterations"] for s in fl.samples])
    cpu = np.array([s["step_cpu_ms"] for s in fl.samples])
    py = np.array([s["step_ms"] - s["solve_ms"] for s in fl.samples])
    return {"class": fc.name, "steps": len(it), "completed": bool(fl.completed),
            "iters_p50": float(np.median(it)), "iters_p99": float(np.percentile(it, 99)), "iters_max": int(it.max()),
            "at_budget": int((it >= fl.max_iter).sum()), "qp_failures": int(fl.qp_failures),
            "step_cpu_ms_p50": float(np.median(cpu)), "step_cpu_ms_p99": float(np.percentile(cpu, 99)),
            "step_cpu_ms_max": float(cpu.max()), "outside_solve_ms_p50": float(np.median(py))}


def main(argv=None) -> int:
    from sim import bench_suite as bs

    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--classes", default=",".join(bs.CLASS_NAMES))
    ap.add_argument("--max-time", type=float, default=None)
    ap.add_argument("--overrides", default="{}", help="MPCSettings overrides as a JSON object")
    ap.add_argument("--label", default="")
    ap.add_argument("--config", action="append", default=[], help="LABEL=JSON overrides (repeatable)")
    ap.add_argument("--out", default="runs/backend-compare")
    a = ap.parse_args(argv)
    problems: list[str] = []
    classes = bs.parse_classes(a.classes, problems)
    try:
        overrides = json.loads(a.overrides)
    except json.JSONDecodeError as exc:
        problems.append(f"error: --overrides: not JSON ({exc})")
        overrides = None
    if overrides is not None and not isinstance(overrides, dict):
        problems.append("error: --overrides: expected a JSON object")
    configs = [(a.label, overrides)]
    if a.config:
        configs = []
        for c in a.config:
            label, sep, text = c.partition("=")
            try:
                ov = json.loads(text) if sep else None
            except json.JSONDecodeError as exc:
                problems.append(f"error: --config {c!r}: not JSON ({exc})")
                continue
            if not label or not isinstance(ov, dict):
                problems.append(f"error: --config {c!r}: expected LABEL={{...}} (a JSON object)")
                continue
            configs.append((label, ov))
    if problems:
        print("\n".join(problems), file=sys.stderr)
        return 2
    out = Path(a.out)
    out.mkdir(parents=True, exist_ok=True)
    commit = subprocess.run(["git", "-C", str(REPO), "rev-parse", "--short", "HEAD"], capture_output=True, text=True, check=False).stdout.strip()
    for fc in classes:
        for label, ov in configs:
            _run(fc, label, ov, a.max_time, commit, out)
    return 0


def _run(fc, label, overrides, max_time, commit, out: Path) -> None:
    """Fly one class under one configuration; append and print its row."""
    load = os.getloadavg()
    t0 = time.time()
    row = {"label": label, "overrides": overrides, "commit": commit, "loadavg": load, **fly(fc, max_time, overrides)}
    row["wall_s"] = time.time() - t0
    with open(out / "rows.jsonl", "a") as f:
        f.write(json.dumps(row) + "\n")
    print(f"{label:<14} {row['class']:<22} steps {row['steps']:5d} iters p50 {row['iters_p50']:5.0f} p99 {row['iters_p99']:6.0f} "
          f"max {row['iters_max']:5d} at budget {row['at_budget']:4d} failures {row['qp_failures']:4d} "
          f"CPU p50 {row['step_cpu_ms_p50']:6.2f} p99 {row['step_cpu_ms_p99']:7.2f} max {row['step_cpu_ms_max']:7.2f} ms "
          f"(load {load[0]:.1f})", flush=True)


if __name__ == "__main__":
    raise SystemExit(main())
