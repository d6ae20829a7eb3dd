"""Embed the controller: a mission built in Python, flown closed-loop on the library's RK4 model.

Needs the core install only (``pip install .``: numpy, scipy, osqp); no simulator, no files.

    python examples/embed.py [--steps 200] [--rate 10]

Prints one line: the final position error from the last inspection point and the median (and
largest) wall time of one controller step. Exit 0 when the flight ran; 1 if a QP was not solved
to tolerance, or if the flight outlasted the last hold and ended more than 0.1 m from the point.
"""

from __future__ import annotations

import argparse
import sys
import time

import numpy as np

import qpmpc
from qpmpc import Cylinder, Dynamics, LingerMPC, MPCSettings, RigidBodyModel


def build_mission() -> qpmpc.Mission:
    """A module, and one 1.6 m leg past its side with a 30 degree yaw: arrive at 15 s, hold 5 s."""
    vehicle = qpmpc.reference_vehicle()
    station = qpmpc.make_station("demo-station", [
        qpmpc.make_body("module", Cylinder(1.0, 4.0), center=[0.0, 0.0, 0.0], grow=vehicle.radius),
    ])
    yaw30 = [0.0, 0.0, np.sin(np.pi / 12), np.cos(np.pi / 12)]  # B -> S, scalar last
    return qpmpc.make_mission("embed-demo", [
        {"t": 0.0, "r": [2.4, 0.0, 0.0], "q": [0.0, 0.0, 0.0, 1.0]},
        {"t": 15.0, "t_l": 5.0, "r": [1.9, 1.5, 0.0], "q": yaw30, "r_in": 1.0},
    ], station, vehicle, mode="linger", limits={"v_max": 0.25, "w_max": 0.1})


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--steps", type=int, default=200, help="control steps to fly (default 200)")
    ap.add_argument("--rate", type=float, default=10.0, help="control rate [Hz] (default 10)")
    args = ap.parse_args(argv)
    if args.steps < 1 or not args.rate > 0:
        ap.error("--steps must be >= 1 and --rate > 0")

    mission = build_mission()
    ctrl = LingerMPC(mission, control_rate_hz=args.rate, settings=MPCSettings(horizon=20))
    plant = Dynamics(RigidBodyModel.from_vehicle(mission.vehicle), 1.0 / args.rate)  # the RK4 model as the plant
    x = qpmpc.initial_state(mission)
    step_ms = []
    for k in range(args.steps):
        t = k / args.rate
        t0 = time.perf_counter()
        out = ctrl.step(x, t)
        step_ms.append(1e3 * (time.perf_counter() - t0))
        x = plant.step(x, out.u)
    err = float(np.linalg.norm(x[0:3] - mission.points[-1].r))
    speed = float(np.linalg.norm(x[7:10]))
    print(f"embed: {args.steps} steps at {args.rate:g} Hz, final position error {err:.4f} m (speed {speed:.4f} m/s), "
          f"step time median {np.median(step_ms):.2f} ms, max {max(step_ms):.2f} ms, qp failures {ctrl.qp_failures}")
    done = args.steps / args.rate >= mission.points[-1].t + mission.points[-1].t_l  # flew past the hold
    return 0 if ctrl.qp_failures == 0 and (err <= 0.1 or not done) else 1


if __name__ == "__main__":
    sys.exit(main())
