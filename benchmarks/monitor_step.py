#!/usr/bin/env python
"""The runtime monitor's step against the controller's, on a nominal flyby (issue 11).

    python benchmarks/monitor_step.py [--mission missions/gateway.yaml] [--steps 900] [--repeats 3]

Flies the mission in flyby mode closed-loop with the controller's own RK4 model as the plant
(deterministic, no MuJoCo), as ``sim.flight`` builds the controller and the monitor (10 Hz, the
mission's settings, the wall-clock deadline off). In that flight the controller's step and the
monitor's :meth:`~safety.monitor.Monitor.check` are timed around each call (the monitor right
after the controller's step, as on board). Then the recorded steps are replayed ``--repeats``
times to a fresh monitor each (it only observes, so a replay gives the same calls) and timed
again. Prints the medians per step (wall ``perf_counter`` and CPU ``process_time``) and the
ratio of the monitor's median to the controller's (issue 11: <= 0.5). The first ``--warmup``
steps are not counted.
"""

from __future__ import annotations

import argparse
import gc
import statistics
import sys
import time
from pathlib import Path

import numpy as np

try:
    import sim  # noqa: F401
except ImportError:  # run from a checkout without the package installed
    sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from qpmpc.mission import Mode  # noqa: E402
from sim.bench import model_plant, resolve_mission_path, start_state  # noqa: E402
from sim.files import load_mission  # noqa: E402
from sim.flight import FlightConfig, make_controller, make_monitor  # noqa: E402


def _timed(f, *args):
    w0, c0 = time.perf_counter(), time.process_time()
    out = f(*args)
    return out, 1e3 * (time.perf_counter() - w0), 1e3 * (time.process_time() - c0)


def main(argv=None) -> int:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--mission", default=None, help="mission file (default missions/gateway.yaml)")
    p.add_argument("--steps", type=int, default=900, help="control steps flown (10 Hz)")
    p.add_argument("--warmup", type=int, default=20, help="first steps not counted")
    p.add_argument("--repeats", type=int, default=3, help="replays of the recorded steps to the monitor")
    a = p.parse_args(argv)
    if a.steps <= a.warmup or a.repeats < 0 or a.warmup < 0:
        p.error("need --steps > --warmup >= 0 and --repeats >= 0")
    path, label = resolve_mission_path(a.mission)
    if path is None:
        p.error("no mission file found (give --mission)")
    mission = load_mission(path).with_mode(Mode.FLYBY)
    cfg = FlightConfig(mode="flyby", timing=True)
    ctrl = make_controller(mission, cfg)
    mon = make_monitor(mission, cfg)
    plant = model_plant(mission, cfg.rate_hz)
    dt = 1.0 / cfg.rate_hz

    x = start_state(mission)
    u_prev = None
    flown = []
    c_wall, c_cpu, m_wall, m_cpu = [], [], [], []
    latched_at = None
    gc.collect()
    for k in range(a.steps):
        t = k * dt
        out, cw, cc = _timed(ctrl.step, x, t)
        _, mw, mc = _timed(mon.check, t, x, out.plan, out.info, u_prev)
        if latched_at is None and mon.latched:
            latched_at = t
        flown.append((t, x, out.plan, out.info, u_prev))
        if k >= a.warmup:
            c_wall.append(cw), c_cpu.append(cc), m_wall.append(mw), m_cpu.append(mc)
        u_prev = out.u
        x = plant.step(x, out.u)

    rep_wall, rep_cpu = [], []
    for _ in range(a.repeats):
        m2 = make_monitor(mission, cfg)
        w, c = [], []
        gc.collect()
        for k, (t, xk, plan, info, up) in enumerate(flown):
            _, mw, mc = _timed(m2.check, t, xk, plan, info, up)
            if k >= a.warmup:
                w.append(mw), c.append(mc)
        rep_wall.append(statistics.median(w))
        rep_cpu.append(statistics.median(c))

    med = statistics.median
    n = len(c_wall)
    print(f"mission {label} (flyby), {a.steps} steps at {cfg.rate_hz:g} Hz, {n} counted; monitor latched: "
          f"{'no' if latched_at is None else f'at {latched_at:.1f} s'}")
    print(f"controller step     median {med(c_wall):7.3f} ms wall  {med(c_cpu):7.3f} ms cpu   "
          f"p99 {float(np.percentile(c_wall, 99)):7.3f} ms wall")
    print(f"monitor check       median {med(m_wall):7.3f} ms wall  {med(m_cpu):7.3f} ms cpu   "
          f"p99 {float(np.percentile(m_wall, 99)):7.3f} ms wall   (in the loop)")
    if rep_wall:
        print(f"monitor check       median {med(rep_wall):7.3f} ms wall  {med(rep_cpu):7.3f} ms cpu   "
              f"(replayed {a.repeats}x: median of the per-replay medians)")
    print(f"ratio monitor / controller (medians, in the loop): {med(m_wall) / med(c_wall):.3f} wall, "
          f"{med(m_cpu) / med(c_cpu):.3f} cpu   (issue 11 target <= 0.5)")
    return 0


if __name__ == "__main__":
    sys.exit(main())
