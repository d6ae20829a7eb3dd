"""``qpmpc campaign``: a seeded Monte Carlo of fault-injected flights, with and without the monitor.

Flight ``i`` of a campaign with seed ``S`` draws its fault from ``numpy.random.default_rng([S, i])``
(so a flight can be re-flown alone, and the same fault is flown with the monitor on and off):
two in three flights get 1 to 4 thrusters stuck off, the others 1 or 2 stuck on, at an onset
uniform in ``[ONSET_MIN_S, ONSET_MAX_S]``. Each flight runs until completion, a held stop, or
``onset + AFTER_ONSET_S``.

For every flight the campaign records whether physics still allows a stop at the fault onset
(``safety.reach.can_stop`` on the body-frame velocity then, with the failed thrusters removed and
any stuck-on ones' force and torque to cancel). Flights physics cannot stop are counted apart:
never hidden, never counted as saves.
"""

from __future__ import annotations

import csv
import json
import sys
import time
from concurrent.futures import ProcessPoolExecutor, as_completed
from pathlib import Path

import numpy as np

ONSET_MIN_S = 5.0
ONSET_MAX_S = 60.0
AFTER_ONSET_S = 45.0

SCALARS = ["completed", "collided", "inspect_time_s", "lateral_dev_mean_m", "lateral_dev_max_m", "impulse_Ns",
            "propellant_kg", "min_clearance_m", "keepout_violation_m", "keepin_violation_m", "speed_max_mps",
            "qp_failures", "sim_time_s"]


def draw_fault(seed: int, i: int, n_thrusters: int) -> dict:
    rng = np.random.default_rng([seed, i])
    if rng.uniform() < 2.0 / 3.0:
        kind, k = "off", int(rng.integers(1, 5))
    else:
        kind, k = "on", int(rng.integers(1, 3))
    thr = sorted(int(j) for j in rng.choice(n_thrusters, size=k, replace=False))
    onset = float(np.round(rng.uniform(ONSET_MIN_S, ONSET_MAX_S), 1))
    return {"thrusters": thr, "kind": kind, "onset": onset}


def _fly_one(job):
    mission_path, mode, i, seed, fault, monitor = job
    from qpmpc.rotation import quat_to_rot
    from safety.reach import can_stop

    from .files import load_mission
    from .flight import FlightConfig, fly

    mission = load_mission(mission_path)
    cfg = FlightConfig(mode=mode, fail=tuple(fault["thrusters"]), fail_at=fault["onset"], fail_kind=fault["kind"],
                       monitor=monitor, seed=seed, max_time=fault["onset"] + AFTER_ONSET_S)
    t0 = time.perf_counter()
    res = fly(mission, cfg)
    wall = time.perf_counter() - t0
    # physics: can the vehicle still stop from its state at the onset?
    times = np.array([r[0] for r in res.rows])
    k = int(np.searchsorted(times, fault["onset"] - 1e-9))
    k = min(k, len(res.rows) - 1)
    row = res.rows[k]
    q = np.array(row[4:8])
    v = np.array(row[8:11])
    v_body = quat_to_rot(q).T @ v
    n = mission.vehicle.n_thrusters
    healthy = np.ones(n, dtype=bool)
    stuck_on = np.zeros(n, dtype=bool)
    if fault["kind"] == "off":
        healthy[fault["thrusters"]] = False
    else:
        stuck_on[fault["thrusters"]] = True
        healthy[fault["thrusters"]] = False
    try:
        stoppable = bool(can_stop(mission.vehicle, healthy, stuck_on, v_body))
    except ValueError:
        stoppable = False
    s = res.summary
    mon = s["monitor"]
    states = [r[res.columns.index("state")] for r in res.rows]
    held = bool(mon["triggered"]) and states[-1] == "hold" and float(np.linalg.norm(np.array(res.rows[-1][8:11]))) < 0.01
    out = {"flight": i, "seed": seed, "mode": s["mode"], "thrusters": " ".join(map(str, fault["thrusters"])),
           "onset_s": fault["onset"], "kind": fault["kind"], "monitor": monitor, "stoppable": stoppable, "held": held,
           "triggered": bool(mon["triggered"]), "t_trigger_s": mon["t_trigger_s"], "reason": mon["reason"],
           "wall_s": round(wall, 2)}
    out.update({key: s[key] for key in SCALARS})
    return out


def add_arguments(m) -> None:
    """Arguments of ``qpmpc campaign``."""
    m.add_argument("mission")
    m.add_argument("--runs", type=int, required=True)
    m.add_argument("--seed", type=int, default=0)
    m.add_argument("--workers", type=int, default=1)
    m.add_argument("--out", default=None)
    m.add_argument("--mode", choices=["flyby", "linger"], default=None, help="overrides the mission file's mode")

def campaign_main(args) -> int:
    from .files import load_mission

    mission = load_mission(args.mission, mode=getattr(args, "mode", None))  # InputError -> exit 2 in sim.cli
    problems = []
    if args.runs < 1:
        problems.append(f"error: (command line): --runs: must be >= 1, got {args.runs}")
    if args.workers < 1:
        problems.append(f"error: (command line): --workers: must be >= 1, got {args.workers}")
    mode = getattr(args, "mode", None)
    if problems:
        print("\n".join(problems), file=sys.stderr)
        return 2
    out = Path(args.out) if args.out else Path("runs") / f"{mission.name}-campaign"
    out.mkdir(parents=True, exist_ok=True)
    n = mission.vehicle.n_thrusters
    jobs = []
    for i in range(args.runs):
        fault = draw_fault(args.seed, i, n)
        for monitor in (True, False):
            jobs.append((str(args.mission), mode, i, args.seed, fault, monitor))
    rows = []
    tty = sys.stderr.isatty()
    t0 = time.monotonic()
    with ProcessPoolExecutor(max_workers=args.workers) as ex:
        futs = [ex.submit(_fly_one, j) for j in jobs]
        for k, f in enumerate(as_completed(futs)):
            rows.append(f.result())
            if not tty and ((k + 1) % 20 == 0 or k + 1 == len(jobs)):
                print(f"campaign: {k + 1}/{len(jobs)} flights, {time.monotonic() - t0:.0f} s", file=sys.stderr, flush=True)
            if tty:
                done = k + 1
                bar = "#" * int(30 * done / len(jobs))
                sys.stderr.write(f"\rcampaign [{bar:<30}] {done}/{len(jobs)} flights, {time.monotonic() - t0:.0f} s   ")
                sys.stderr.flush()
    if tty:
        sys.stderr.write("\n")
    rows.sort(key=lambda r: (r["flight"], not r["monitor"]))
    cols = ["flight", "seed", "mode", "thrusters", "onset_s", "kind", "monitor", "stoppable", "held", "triggered",
            "t_trigger_s", "reason"] + SCALARS + ["wall_s"]
    with open(out / "campaign.csv", "w", newline="") as f:
        w = csv.DictWriter(f, fieldnames=cols)
        w.writeheader()
        for r in rows:
            w.writerow(r)
    summary = []
    for monitor in (True, False):
        rs = [r for r in rows if r["monitor"] == monitor]
        st = [r for r in rs if r["stoppable"]]
        summary.append({
            "monitor": monitor, "seed": args.seed, "runs": len(rs),
            "completed": sum(r["completed"] for r in rs),
            "held": sum(r["held"] for r in rs),
            "collided": sum(r["collided"] for r in rs),
            "keepout_violations": sum(r["keepout_violation_m"] > 0 for r in rs),
            "stoppable": len(st),
            "unstoppable": len(rs) - len(st),
            "collided_stoppable": sum(r["collided"] for r in st),
            "keepout_violations_stoppable": sum(r["keepout_violation_m"] > 0 for r in st),
            "collided_unstoppable": sum(r["collided"] for r in rs if not r["stoppable"]),
            "min_clearance_m": min(r["min_clearance_m"] for r in rs),
        })
    with open(out / "campaign.json", "w") as f:
        json.dump(summary, f, indent=2)
    for s in summary:
        print(f"monitor {'on ' if s['monitor'] else 'off'}: {s['runs']} flights, completed {s['completed']}, held {s['held']}, "
              f"collided {s['collided']} (of the {s['stoppable']} stoppable: {s['collided_stoppable']}; of the "
              f"{s['unstoppable']} unstoppable: {s['collided_unstoppable']}), keep-out violations {s['keepout_violations']} "
              f"(stoppable: {s['keepout_violations_stoppable']}), min clearance {s['min_clearance_m']:.3f} m")
    print(f"results in {out}/ (campaign.csv, campaign.json)")
    return 0


main = campaign_main
