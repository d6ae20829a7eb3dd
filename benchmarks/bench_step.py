#!/usr/bin/env python
"""Controller step-time benchmark as a script: the same as ``qpmpc bench`` (sim/bench.py).

    python benchmarks/bench_step.py --out runs/bench [--horizons 10,20,40,80] [--steps 200]
                                    [--mission missions/gateway.yaml] [--solvers osqp,clarabel]

See benchmarks/README.md for what is measured and how to read it.
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

try:
    from sim.bench import bench_main
except ImportError:  # run from a checkout without the package installed
    sys.path.insert(0, str(Path(__file__).resolve().parents[1]))
    from sim.bench import bench_main


def main(argv=None) -> int:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--out", default="runs/bench", help="output directory (bench.json, bench.md)")
    p.add_argument("--horizons", default="10,20,40,80", help="comma-separated horizons (knots)")
    p.add_argument("--steps", type=int, default=200, help="timed controller steps per configuration")
    p.add_argument("--mission", default=None, help="mission file (default missions/gateway.yaml)")
    p.add_argument("--solvers", default="osqp", help="osqp, clarabel or osqp,clarabel")
    return bench_main(p.parse_args(argv))


if __name__ == "__main__":
    sys.exit(main())
