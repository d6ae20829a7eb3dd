"""Run time and planned coverage of ``qpmpc plan`` for station bodies (issue 15's "< 60 s a module").

    .venv/bin/python benchmarks/plan_runtime.py                          # the six Gateway modules
    .venv/bin/python benchmarks/plan_runtime.py --station missions/mesh_station/station.yaml HAB_A

Writes ``DIR/plan.json`` (default ``runs/plan-bench``): one row per body with the wall and CPU time
of planning (loading excluded), the number of points, the route length and the coverage of the
planned poses measured on 4000 independent surface samples. CPU time is given beside wall time
because the machine may be shared.
"""

from __future__ import annotations

import argparse
import json
import os
import sys
import time

GATEWAY_MODULES = ("PPE", "HALO", "LUNAR_I_HAB", "ESPRIT_LUNAR_VIEW", "CREW_SCIENCE_AIRLOCK", "ORION_CSM")


def main(argv=None) -> int:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("bodies", nargs="*", default=list(GATEWAY_MODULES))
    p.add_argument("--station", default="gateway")
    p.add_argument("--vehicle", default="default")
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--out", default=os.path.join("runs", "plan-bench"))
    a = p.parse_args(argv)
    from sim.autonomy.coverage import CoverageModel, camera_of
    from sim.autonomy.plan import PlanSettings, load_station_any, plan_inspection
    from sim.files import load_vehicle

    vehicle = load_vehicle(a.vehicle)
    cam = camera_of(vehicle)
    station = load_station_any(a.station, vehicle.radius)
    rows = []
    for body in a.bodies:
        w0, c0 = time.perf_counter(), time.process_time()
        plan = plan_inspection(station, body, vehicle.radius, cam, (vehicle.v_max, vehicle.w_max), PlanSettings(seed=a.seed))
        wall, cpu = time.perf_counter() - w0, time.process_time() - c0
        cov = CoverageModel(station, body, cam, 4000, a.seed + 1).measure(plan.positions, plan.quats)
        row = {"body": body, "station": a.station, "wall_s": round(wall, 2), "cpu_s": round(cpu, 2),
               "points": len(plan.positions), "covering_points": int(plan.chosen.sum()),
               "route_m": round(plan.length_m, 2), "planned_coverage": round(cov.fraction, 4),
               "inspectable_m2": round(cov.inspectable_area_m2, 2), "dropped": plan.dropped}
        rows.append(row)
        print(f"{body:22s} wall {wall:6.1f} s  cpu {cpu:6.1f} s  {row['points']:3d} points  route {plan.length_m:5.1f} m  "
              f"coverage {100 * cov.fraction:5.1f}% of {cov.inspectable_area_m2:.1f} m^2")
    os.makedirs(a.out, exist_ok=True)
    with open(os.path.join(a.out, "plan.json"), "w") as fh:
        json.dump(rows, fh, indent=1)
    return 0


if __name__ == "__main__":
    sys.exit(main())
