"""How often the stop-and-hold fallback stops the vehicle from random states, per fault set.

The campaign samples the states the monitor hands over in; this samples the fallback alone, on the
controller's RK4 rigid-body model (``qpmpc.dynamics``, 1 ms steps), from seeded random attitudes,
velocity directions and small body rates, with the failed thrusters known from the start. A
state counts as stopped when after ``--seconds`` the fallback is in ``hold`` and the speed is
under 0.01 m/s. Reports per fault set: the stopped fraction, the travel (median, max) and the
time to first rest (median of those that got there).

    .venv/bin/python benchmarks/fallback_stops.py                       # 7 sets x 20 states
    .venv/bin/python benchmarks/fallback_stops.py --states 50 --sets 4,7,8,9 --out runs/fallback-stops

Writes ``DIR/fallback_stops.json`` and ``DIR/fallback_stops.md`` with ``--out``.
"""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parent.parent
if str(ROOT) not in sys.path:
    sys.path.insert(0, str(ROOT))

from qpmpc.builders import reference_vehicle  # noqa: E402
from qpmpc.dynamics import Dynamics, RigidBodyModel  # noqa: E402
from safety.fallback import HOLD_SPEED_MPS, StopAndHold  # noqa: E402
from safety.reach import capability  # noqa: E402

#: fault sets of the seed-2027 campaign's hard rows (two torque axes, or torque axes with no clean
#: turn): 236, 802, 984, 1462, 272, 1528 and 394
DEFAULT_SETS = "4,7,8,9;3,8,9,11;0,3,4,8;3,4,7,10;1,2,3,9;0,1,8,10;8,9,11;3,5,8,9;5,7,8,9"
DT = 0.1


def fly(vehicle, failed, x0, seconds: float):
    """The fallback from ``x0`` with ``failed`` off (and known): (stopped, travel, t_rest or None, fallback)."""
    h = np.ones(vehicle.n_thrusters, dtype=bool)
    h[list(failed)] = False
    plant = Dynamics(RigidBodyModel.from_vehicle(vehicle), DT / 10)
    fb = StopAndHold(vehicle, DT, h)
    x, travel, t_rest = x0.copy(), 0.0, None
    for k in range(int(round(seconds / DT))):
        u = fb.step(x)
        u[list(failed)] = 0.0
        for _ in range(10):
            x = plant.step(x, u)
        travel = max(travel, float(np.linalg.norm(x[0:3] - x0[0:3])))
        if t_rest is None and np.linalg.norm(x[7:10]) < HOLD_SPEED_MPS:
            t_rest = (k + 1) * DT
    stopped = fb.phase == "hold" and float(np.linalg.norm(x[7:10])) < HOLD_SPEED_MPS
    return stopped, travel, t_rest, fb


def states(seed: int, n: int, speed: float, rate_sigma: float):
    rng = np.random.default_rng(seed)
    for _ in range(n):
        q = rng.normal(size=4)
        q /= np.linalg.norm(q)
        v = rng.normal(size=3)
        v *= speed / np.linalg.norm(v)
        w = rng.normal(size=3) * rate_sigma
        yield np.r_[np.zeros(3), q, v, w]


def main(argv=None) -> int:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--states", type=int, default=20, help="random states per fault set (default 20)")
    p.add_argument("--seed", type=int, default=11, help="seed of the states (default 11)")
    p.add_argument("--speed", type=float, default=0.25, help="[m/s] speed of every state (default 0.25)")
    p.add_argument("--rate", type=float, default=0.02, help="[rad/s] sigma of the body rate per axis (default 0.02)")
    p.add_argument("--seconds", type=float, default=60.0, help="[s] flown per state (default 60)")
    p.add_argument("--sets", default=DEFAULT_SETS, help="fault sets, ';'-separated, thrusters ','-separated")
    p.add_argument("--out", default=None, help="folder for fallback_stops.json and .md")
    a = p.parse_args(argv)
    if a.states < 1 or not (a.speed > 0) or not (a.seconds > 0) or a.rate < 0:
        p.error("--states >= 1, --speed > 0, --seconds > 0, --rate >= 0")
    vehicle = reference_vehicle()
    try:
        sets = [tuple(int(i) for i in s.split(",")) for s in a.sets.split(";") if s.strip()]
    except ValueError:
        p.error(f"--sets: expected e.g. '4,7,8,9;3,8,9,11', got {a.sets!r}")
    for s in sets:
        if any(not 0 <= i < vehicle.n_thrusters for i in s):
            p.error(f"--sets: thruster index out of 0..{vehicle.n_thrusters - 1} in {s}")
    rows = []
    for failed in sets:
        h = np.ones(vehicle.n_thrusters, dtype=bool)
        h[list(failed)] = False
        cap = capability(vehicle, h, None)
        res = [fly(vehicle, failed, x0, a.seconds) for x0 in states(a.seed, a.states, a.speed, a.rate)]
        travel = [r[1] for r in res]
        rest = [r[2] for r in res if r[2] is not None]
        row = {"failed": list(failed), "torque_axes": list(cap.torque_axes), "clean_torque_axes": list(cap.clean_torque_axes),
               "states": a.states, "stopped": int(sum(r[0] for r in res)),
               "travel_median_m": float(np.median(travel)), "travel_max_m": float(np.max(travel)),
               "rest_median_s": float(np.median(rest)) if rest else None,
               "coupled_turns": int(sum(r[3].coupled_turns for r in res))}
        rows.append(row)
        print(f"{','.join(map(str, failed)):>10}  torque axes {row['torque_axes']}  stopped {row['stopped']:>3}/{a.states}"
              f"  travel median {row['travel_median_m']:.2f} m, max {row['travel_max_m']:.2f} m"
              f"  rest median {row['rest_median_s'] if rest else float('nan'):.1f} s", flush=True)
    if a.out:
        out = Path(a.out)
        out.mkdir(parents=True, exist_ok=True)
        setup = {k: getattr(a, k) for k in ("states", "seed", "speed", "rate", "seconds")}
        (out / "fallback_stops.json").write_text(json.dumps({"setup": setup, "rows": rows}, indent=2) + "\n")
        lines = ["| failed | torque axes | stopped | travel median [m] | travel max [m] | rest median [s] |",
                 "|---|---|---|---|---|---|"]
        for r in rows:
            rest = "-" if r["rest_median_s"] is None else f"{r['rest_median_s']:.1f}"
            lines.append(f"| {', '.join(map(str, r['failed']))} | {r['torque_axes']} | {r['stopped']}/{r['states']} "
                         f"| {r['travel_median_m']:.2f} | {r['travel_max_m']:.2f} | {rest} |")
        (out / "fallback_stops.md").write_text(f"Setup: {json.dumps(setup)}\n\n" + "\n".join(lines) + "\n")
    return 0


if __name__ == "__main__":
    sys.exit(main())
