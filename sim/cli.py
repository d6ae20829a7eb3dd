"""The ``qpmpc`` command line (see ../shared/CONTRACT.md): check, run, bench, table, campaign.

Each sub-command lives in its own module and is imported only when used, so ``qpmpc check``
starts quickly. Invalid input exits 2 with ``error: <file>: <field>: <problem>`` lines; an
unexpected internal error exits 1 with one line, never a traceback (set ``QPMPC_DEBUG=1`` to see
it).
"""

from __future__ import annotations

import argparse
import logging
import os
import sys

from .files import InputError


def _build_parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(prog="qpmpc", description="Safe free-flyer inspection: MPC, safety monitor, MuJoCo simulator.")
    sub = p.add_subparsers(dest="command", required=True)

    c = sub.add_parser("check", help="validate a mission, station or vehicle file")
    c.add_argument("file")

    r = sub.add_parser("run", help="fly a mission closed-loop in the MuJoCo plant")
    r.add_argument("mission")
    r.add_argument("--mode", choices=["flyby", "linger"])
    r.add_argument("--fail", default="", help="comma-separated thruster indices that fail, e.g. 0,2,7,9")
    r.add_argument("--fail-at", type=float, default=0.0, help="fault onset [s]")
    r.add_argument("--fail-kind", choices=["off", "on"], default="off")
    r.add_argument("--no-monitor", action="store_true")
    r.add_argument("--seed", type=int, default=0)
    r.add_argument("--max-time", type=float, default=None, help="simulated time limit [s]")
    r.add_argument("--out", default=None)
    r.add_argument("--rate", type=float, default=None, help="control rate [Hz] (default 10)")
    r.add_argument("--horizon", type=int, default=None)
    r.add_argument("--wall-clock-deadline", action="store_true",
                   help="let the monitor judge controller step times against the period (host-dependent)")

    b = sub.add_parser("bench", help="measure controller step times")
    b.add_argument("--out", default="runs/bench")
    b.add_argument("--horizons", default="10,20,40,80")
    b.add_argument("--steps", type=int, default=200)
    b.add_argument("--mission", default=None)
    b.add_argument("--solvers", default="osqp")

    t = sub.add_parser("table", help="fly the paper's cases and write the comparison table")
    t.add_argument("--out", default="runs/table")
    t.add_argument("--mission", default=None)

    m = sub.add_parser("campaign", help="seeded Monte Carlo of fault-injected flights")
    m.add_argument("mission")
    m.add_argument("--runs", type=int, required=True)
    m.add_argument("--seed", type=int, default=0)
    m.add_argument("--workers", type=int, default=1)
    m.add_argument("--out", default=None)
    m.add_argument("--mode", choices=["flyby", "linger"], default=None, help="overrides the mission file's mode")
    return p


def main(argv: list[str] | None = None) -> int:
    logging.basicConfig(level=os.environ.get("QPMPC_LOG", "WARNING"), format="%(levelname)s %(name)s: %(message)s")
    args = _build_parser().parse_args(argv)
    try:
        if args.command == "check":
            from .files import check_main
            return check_main(args)
        if args.command == "run":
            from .flight import run_main
            return run_main(args)
        if args.command == "bench":
            from .bench import bench_main
            return bench_main(args)
        if args.command == "table":
            from .table import table_main
            return table_main(args)
        if args.command == "campaign":
            from .campaign import campaign_main
            return campaign_main(args)
    except InputError as exc:  # invalid input of any command: one line per problem, exit 2
        print(exc.format(), file=sys.stderr)
        return 2
    except KeyboardInterrupt:
        print("interrupted", file=sys.stderr)
        return 130
    except Exception as exc:  # the last line of defence: one line, exit 1
        if os.environ.get("QPMPC_DEBUG"):
            raise
        print(f"internal error: {type(exc).__name__}: {exc}", file=sys.stderr)
        return 1
    return 1


if __name__ == "__main__":
    sys.exit(main())
