"""Slow holds with failed thrusters, with and without the hold's rebrake.

The fallback's hold (``safety.fallback``) is latched under the hold speed, and with three or four
thrusters off it can be left drifting where nothing pushes. A hold that drifts at or above the
hold speed with no thrust at all for ``HOLD_STALL_STEPS`` brakes anew (the rebrake, session 24).
This flies the fallback alone on the controller's RK4 rigid-body model (``qpmpc.dynamics``, 10 ms
steps), from seeded slow states: a random attitude, a drift of U(4, 12) mm/s in a random
direction, body rates N(0, 0.1) rad/s per axis, with the failed thrusters known from the start.
Each state is flown twice, once with the rebrake and once with it off (``MAX_HOLD_REBRAKES`` = 0,
which is the fallback before it). Reports per fault set and variant:

- the largest speed;
- the largest speed over the last 30 s;
- the travel from the start, median and max;
- the number of states still above 5 mm/s at the end;
- the rebrakes made.

    .venv/bin/python benchmarks/slow_holds.py                       # 14 sets x 6 states, 150 s
    .venv/bin/python benchmarks/slow_holds.py --sets "3,8,9;6,8,9" --seconds 400 --out runs/slow-holds

Writes ``DIR/slow_holds.json`` and ``DIR/slow_holds.md`` with ``--out``.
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

import safety.fallback as fallback  # noqa: E402
from qpmpc.builders import reference_vehicle  # noqa: E402
from qpmpc.dynamics import Dynamics, RigidBodyModel  # noqa: E402
from qpmpc.rotation import quat_exp  # noqa: E402

#: three- and four-off sets of the campaigns' held rows (draws 386 and 170 of the recovery
#: campaign among them) and of the hold survey in docs/safety.md
DEFAULT_SETS = ("3,8,9;6,8,9;4,6,7;0,2,3;0,1,9;8,9,10;2,3,6,10;0,1,4;4,5,9,11;0,2,7,9;2,8,9;0,1,6,7;"
                "1,8,9;3,5,8,9")
DT = 0.1
SUB = 10


def states(failed, n: int, seed: int) -> list[np.ndarray]:
    rng = np.random.default_rng([seed, *failed])
    out = []
    for _ in range(n):
        q = quat_exp(rng.normal(size=3))
        d = rng.normal(size=3)
        v = rng.uniform(0.004, 0.012) * d / np.linalg.norm(d)
        out.append(np.r_[0.0, 0.0, 0.0, q, v, 0.1 * rng.normal(size=3)])
    return out


def fly(vehicle, failed, x0, seconds: float, rebrakes: int) -> dict:
    """The fallback from ``x0`` with ``failed`` off (and known), the rebrake allowed ``rebrakes``
    times per reset: its speeds and travel."""
    saved = fallback.MAX_HOLD_REBRAKES
    fallback.MAX_HOLD_REBRAKES = rebrakes
    try:
        h = np.ones(vehicle.n_thrusters, dtype=bool)
        h[list(failed)] = False
        plant = Dynamics(RigidBodyModel.from_vehicle(vehicle), DT / SUB)
        fb = fallback.StopAndHold(vehicle, DT, h)
        x = x0.copy()
        speed, travel = [], []
        for _ in range(int(round(seconds / DT))):
            u = fb.step(x)
            u[list(failed)] = 0.0
            for _ in range(SUB):
                x = plant.step(x, u)
            speed.append(float(np.linalg.norm(x[7:10])))
            travel.append(float(np.linalg.norm(x[0:3] - x0[0:3])))
    finally:
        fallback.MAX_HOLD_REBRAKES = saved
    last = int(round(30.0 / DT))
    return {"peak_mps": max(speed), "last30_mps": max(speed[-last:]), "end_mps": speed[-1],
            "travel_m": max(travel), "rebrakes": fb.hold_rebrakes, "phase": fb.phase}


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--sets", default=DEFAULT_SETS, help="fault sets, ';'-separated (default: %(default)s)")
    ap.add_argument("--states", type=int, default=6, help="seeded states per set (default 6)")
    ap.add_argument("--seconds", type=float, default=150.0, help="flown per state (default 150)")
    ap.add_argument("--seed", type=int, default=24)
    ap.add_argument("--out", default=None, help="folder for slow_holds.json and slow_holds.md")
    a = ap.parse_args(argv)
    if a.states < 1 or not a.seconds > 30.0:
        ap.error("--states must be >= 1 and --seconds > 30")
    try:
        sets = [tuple(int(c) for c in s.split(",")) for s in a.sets.split(";") if s.strip()]
    except ValueError:
        ap.error(f"--sets: expected ';'-separated lists of thruster numbers, got {a.sets!r}")
    vehicle = reference_vehicle()
    rows, samples = [], []
    for failed in sets:
        row = {"failed": list(failed)}
        for name, n in (("rebrake", fallback.MAX_HOLD_REBRAKES), ("without", 0)):
            got = [fly(vehicle, failed, x0, a.seconds, n) for x0 in states(failed, a.states, a.seed)]
            for j, g in enumerate(got):
                samples.append({"failed": list(failed), "state": j, "variant": name, **g})
            tr = [g["travel_m"] for g in got]
            row[name] = {"peak_mps": max(g["peak_mps"] for g in got),
                         "last30_mps": max(g["last30_mps"] for g in got),
                         "moving_at_end": sum(g["end_mps"] > 0.005 for g in got),
                         "travel_median_m": float(np.median(tr)), "travel_max_m": max(tr),
                         "rebrakes": sum(g["rebrakes"] for g in got)}
        rows.append(row)
        w, r = row["without"], row["rebrake"]
        print(f"{','.join(map(str, failed)):>10}  without: peak {w['peak_mps']:.4f}  last 30 s {w['last30_mps']:.4f}  "
              f"moving {w['moving_at_end']}  travel {w['travel_median_m']:.2f}/{w['travel_max_m']:.2f} m | "
              f"rebrake: peak {r['peak_mps']:.4f}  last 30 s {r['last30_mps']:.4f}  moving {r['moving_at_end']}  "
              f"travel {r['travel_median_m']:.2f}/{r['travel_max_m']:.2f} m  rebrakes {r['rebrakes']}", flush=True)
    if a.out:
        out = Path(a.out)
        out.mkdir(parents=True, exist_ok=True)
        setup = {"states": a.states, "seconds": a.seconds, "seed": a.seed, "dt": DT, "substeps": SUB,
                 "max_hold_rebrakes": fallback.MAX_HOLD_REBRAKES}
        (out / "slow_holds.json").write_text(json.dumps({"setup": setup, "rows": rows, "samples": samples}, indent=1))
        lines = [f"Setup: {a.states} states per set, {a.seconds:g} s each, seed {a.seed}, RK4 at {DT / SUB:g} s.", "",
                 "| failed | variant | peak [m/s] | last 30 s [m/s] | moving at end | travel median / max [m] | rebrakes |",
                 "|---|---|---|---|---|---|---|"]
        for row in rows:
            for name in ("without", "rebrake"):
                r = row[name]
                lines.append(f"| {', '.join(map(str, row['failed']))} | {name} | {r['peak_mps']:.4f} | "
                             f"{r['last30_mps']:.4f} | {r['moving_at_end']} | {r['travel_median_m']:.2f} / "
                             f"{r['travel_max_m']:.2f} | {r['rebrakes']} |")
        (out / "slow_holds.md").write_text("\n".join(lines) + "\n")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
