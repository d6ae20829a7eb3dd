"""Fault identification on MuJoCo flights: each thruster stuck on, one stuck off, a scale, nominal.

Flies ``missions/gateway.yaml`` as a flyby (monitor off unless ``--monitor``) and records what the
controller's health estimate (qpmpc/health.py, qpmpc/identify.py) held at every step. Reports, per
flight: the time from the fault's onset to the correct hypothesis, the thrusters declared failed
(the controller's mask) and when, whether a healthy thruster was declared failed, and whether the
canceller of a stuck-on thruster was. Declarations after the propellant tank ran dry (a
stuck-on thruster can empty it) are listed but not counted as false: no thruster gives thrust then;
the fastest the vehicle coasts after that is reported.

    .venv/bin/python benchmarks/identify_sweep.py [--max-time S] [--monitor] [--only on|off|scale|nominal]
"""

from __future__ import annotations

import argparse
import json
import sys
import time

import numpy as np

from qpmpc import health
from sim.files import load_mission
from sim.flight import FlightConfig, fly

RATE = 10.0


def run(mission, kind, j, fail_at, max_time, monitor, scale=0.5):
    log = []
    orig = health.ThrusterHealthEstimator.update

    def update(self, x_prev, u_prev, x, pred=None, **kw):  # (kw: the step's dt since the estimator took one)
        failed = orig(self, x_prev, u_prev, x, pred=pred, **kw)
        log.append((self.fault_estimate(), np.flatnonzero(failed).tolist()))
        return failed

    health.ThrusterHealthEstimator.update = update
    try:
        cfg = FlightConfig(mode="flyby", fail=() if j is None else (j,), fail_kind=kind, fail_at=fail_at,
                           fail_scale=scale, monitor=monitor, max_time=max_time, timing=False)
        tic = time.perf_counter()
        res = fly(mission, cfg)
        wall = time.perf_counter() - tic
    finally:
        health.ThrusterHealthEstimator.update = orig
    want = None if j is None else ("on" if kind == "on" else "off" if kind == "off" else "scale")
    t_ok = None
    first_failed: dict[int, float] = {}
    for k, (fe, failed) in enumerate(log):
        t = (k + 1) / RATE  # the estimate after the measurement at t (first residual at 0.1 s)
        for i in failed:
            first_failed.setdefault(int(i), round(t, 2))
        got = fe.get(str(j), "") if j is not None else ""
        if want and t_ok is None and t >= fail_at and got.split(":")[0] == want:
            t_ok = round(t - fail_at, 2)
    s = res.summary
    # with an empty tank no thruster gives thrust: "off" is then the truth, not a false alarm
    empty = s.get("propellant_empty_at_s")
    ever_failed = set(first_failed)
    before = {i for i, t in first_failed.items() if empty is None or t <= empty}
    healthy_failed = sorted(before - ({j} if kind == "off" and j is not None else set()))
    M = np.array(mission.vehicle.allocation)
    canceller = None
    if kind == "on" and j is not None:
        cos = (M.T @ M[:, j]) / (np.linalg.norm(M, axis=0) * np.linalg.norm(M[:, j]))
        canceller = int(np.argmin(cos))
    return {"kind": kind, "thruster": j, "fail_at": fail_at, "t_identified_s": t_ok,
            "final_estimate": log[-1][0] if log else {}, "declared_failed": sorted(ever_failed),
            "first_declared_s": {str(i): t for i, t in sorted(first_failed.items())}, "tank_empty_at_s": empty,
            "healthy_declared_failed": healthy_failed, "canceller": canceller,
            "canceller_declared_failed": canceller in before if canceller is not None else None,
            "monitor_suspected": (s.get("monitor") or {}).get("suspected"),
            "collided": s.get("collided"), "completed": s.get("completed"),
            "speed_after_empty_max_mps": _speed_after(res.rows, empty), "min_clearance_m": s.get("min_clearance_m"),
            "wall_s": round(wall, 1)}


def _speed_after(rows, t_empty):
    """[m/s] the fastest the vehicle moved after the tank ran dry (None: it did not): with no
    thrust left it coasts at that speed."""
    if t_empty is None:
        return None
    v = [float(np.linalg.norm(np.asarray(r[8:11], dtype=float))) for r in rows if r[0] >= t_empty]
    return round(max(v), 4) if v else None


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--max-time", type=float, default=None, help="flight time limit [s] (default: the whole route)")
    ap.add_argument("--monitor", action="store_true")
    ap.add_argument("--only", choices=["on", "off", "scale", "nominal"])
    ap.add_argument("--out", default=None, help="write the rows as JSON here")
    a = ap.parse_args(argv)
    mission = load_mission("missions/gateway.yaml")
    n = mission.vehicle.n_thrusters
    cases = []
    if a.only in (None, "nominal"):
        cases.append(("on", None, 0.0))
    if a.only in (None, "off"):
        cases.append(("off", 0, 0.0))
    if a.only in (None, "scale"):
        cases.append(("scale", 0, 20.0))
    if a.only in (None, "on"):
        cases += [("on", j, 20.0) for j in range(n)]
    rows = []
    for kind, j, fail_at in cases:
        r = run(mission, kind, j, fail_at, a.max_time, a.monitor)
        rows.append(r)
        print(json.dumps(r), flush=True)
    on = [r for r in rows if r["kind"] == "on" and r["thruster"] is not None]
    if on:
        ts = [r["t_identified_s"] for r in on]
        found = [t for t in ts if t is not None]
        p95 = round(float(np.percentile(found, 95)), 2) if len(found) == len(ts) else None
        print(f"stuck on: identified {len(found)}/{len(ts)}, onset->'on' p95 {p95} s, max {max(found) if found else None} s; "
              f"canceller declared failed in {sum(bool(r['canceller_declared_failed']) for r in on)}; "
              f"healthy declared failed in {sum(bool(r['healthy_declared_failed']) for r in rows)} of {len(rows)} flights")
    if a.out:
        with open(a.out, "w") as f:
            json.dump(rows, f, indent=1)
    bad = any(r["healthy_declared_failed"] for r in rows) or any(r.get("canceller_declared_failed") for r in on)
    return 1 if bad else 0


if __name__ == "__main__":
    sys.exit(main())
