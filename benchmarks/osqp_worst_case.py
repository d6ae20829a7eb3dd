#!/usr/bin/env python
"""Why OSQP slows down under faults and binding keep-outs: experiments on recorded QPs.

Two parts, both on the benchmark suite's classes (sim/bench_suite.py):

* ``replay``: every problem of a suite folder (``qpmpc bench --suite`` output, or recorded here:
  the ``--worst`` steps with the most OSQP iterations of each flight plus ``--even`` evenly
  spaced ones) solved again by OSQP in the controller's own form, setup afresh, warm-started
  with the controller's primal and dual warm start, under each variant of :data:`VARIANTS`
  (settings, or a change of the problem such as the slack weight). Per class and variant:
  iterations p50 / p90 / max and the fraction solved within the controller's budget (2000).
  A fresh setup does not carry the rho the controller's OSQP had adapted on earlier steps, so
  the baseline's iterations differ from the flight's; both are printed.
* ``closed``: whole flights (or ``--max-time`` long) of the classes with ``MPCSettings``
  overrides (:data:`CLOSED_LOOP`): iterations p50 / p99 / max, steps at the budget, step p99.

Usage::

    .venv/bin/python benchmarks/osqp_worst_case.py replay --classes flyby-1-off,corridor-8-keepouts --max-time 120 --out runs/osqp-worst
    .venv/bin/python benchmarks/osqp_worst_case.py replay --from runs/bench-suite
    .venv/bin/python benchmarks/osqp_worst_case.py closed --classes flyby-1-off --max-time 120
    .venv/bin/python benchmarks/osqp_worst_case.py persist --classes corridor-8-binding

``persist``: the same flights with the controller's OSQP as it is (set up once, ``update()`` and
warm start every step), with its rho set back to the initial value before every solve, and with a
fresh setup every step: which of OSQP's carried-over state (rho, scaling) makes the difference.

Writes ``DIR/replay.json`` / ``DIR/closed.json`` and prints the tables (docs/bench.md quotes them).
"""

from __future__ import annotations

import argparse
import json
import math
import sys
import time
from pathlib import Path

import numpy as np

REPO = Path(__file__).resolve().parents[1]
if str(REPO) not in sys.path:
    sys.path.insert(0, str(REPO))


def _slack_l2(factor: float):
    """Scale the slacks' quadratic weight (the last 3N diagonal entries of P) by ``factor``."""

    def tf(p, n_slack):
        P = p.P_upper.copy().tocsc()
        d = P.diagonal()
        idx = np.arange(P.shape[0] - n_slack, P.shape[0])
        P.setdiag(np.r_[d[:-n_slack], d[idx] * factor])
        return P, p.q, p.A, p.l, p.u
    return tf


def _unpin(eps: float):
    """Turn single-variable rows with l == u (a thruster believed dead: 0 <= du - ... <= 0) into
    a box of width ``eps`` (OSQP gives l == u rows a 1e3 x larger rho)."""

    def tf(p, n_slack):
        A = p.A.tocsr()
        nnz = np.diff(A.indptr)
        pin = (nnz == 1) & np.isfinite(p.l) & (p.l == p.u)
        u = p.u.copy()
        u[pin] = u[pin] + eps
        return p.P_upper, p.q, p.A, p.l, u
    return tf


#: name -> (settings overrides of the controller's OSQP settings, problem transform or None, warm)
VARIANTS = {
    "controller (rho 0.5, warm x,y)": ({}, None, "xy"),
    "cold": ({}, None, None),
    "warm x only": ({}, None, "x"),
    "rho 0.1 (OSQP default)": ({"rho": 0.1}, None, "xy"),
    "rho 2": ({"rho": 2.0}, None, "xy"),
    "rho 5": ({"rho": 5.0}, None, "xy"),
    "adaptive_rho_interval 25": ({"adaptive_rho_interval": 25}, None, "xy"),
    "adaptive_rho_interval 10": ({"adaptive_rho_interval": 10}, None, "xy"),
    "adaptive_rho_tolerance 2": ({"adaptive_rho_tolerance": 2.0}, None, "xy"),
    "scaling 0": ({"scaling": 0}, None, "xy"),
    "scaling 25": ({"scaling": 25}, None, "xy"),
    "slack_l2 x 0.01 (1e3)": ({}, _slack_l2(0.01), "xy"),
    "slack_l2 x 0.1 (1e4)": ({}, _slack_l2(0.1), "xy"),
    "pinned rows -> [0, 1e-6]": ({}, _unpin(1e-6), "xy"),
}

#: closed-loop MPCSettings overrides to compare (name -> overrides)
CLOSED_LOOP = {
    "controller": {},
    "rho 2": {"osqp_rho": 2.0},
    "adaptive_rho_interval 25": {"solver_settings": {"adaptive_rho_interval": 25}},
    "rho 2 + interval 25": {"osqp_rho": 2.0, "solver_settings": {"adaptive_rho_interval": 25}},
    "slack_l2 1e4": {"slack_l2": 1e4},
}


def solve_variant(p, settings: dict, transform, warm: str | None, n_slack: int) -> tuple[int, str]:
    import warnings

    import osqp

    P, q, A, l, u = transform(p, n_slack) if transform else (p.P_upper, p.q, p.A, p.l, p.u)
    inf = osqp.constant("OSQP_INFTY")
    s = osqp.OSQP()
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        s.setup(P, q, A, np.maximum(l, -inf), np.minimum(u, inf), **settings)
        if warm and p.z_warm is not None:
            s.warm_start(x=p.z_warm, y=p.y_warm if warm == "xy" else None)
        r = s.solve(raise_error=False)
    return int(r.info.iter), str(r.info.status)


def record(classes, max_time, worst: int, even: int, out: Path):
    """Fly each class (timed pass), then record its ``worst`` + ``even`` steps' QPs."""
    from sim import bench_suite as bs

    probs = []
    for fc in classes:
        m = bs.class_mission(fc)
        fl = bs.fly_class(fc, max_time=max_time, mission=m)
        it = np.array([s["iterations"] for s in fl.samples])
        pick = set(np.argsort(-it, kind="stable")[:worst].tolist()) | set(bs.chosen_steps(len(it), even))
        got = {}
        bs.fly_class(fc, max_time=max_time, mission=m, record_steps=pick, on_record=got.__setitem__)
        for k in sorted(got):
            path = out / "problems" / fc.name / f"{fc.name}-s{k:05d}.npz"
            bs.save_problem(path, got[k])
            p = bs.load_problem(path, fc.name, k)
            p.flight_iterations = int(it[k])
            p.worst = k in set(np.argsort(-it, kind="stable")[:worst].tolist())
            probs.append(p)
        print(f"  {fc.name}: {len(it)} steps, flight iterations p50 {np.median(it):.0f} max {it.max()}, recorded {len(got)}",
              flush=True)
    return probs


def replay(probs, n_slack: int = 60) -> list[dict]:
    from sim.bench_solvers import native_settings

    base = native_settings()
    rows = []
    classes = list(dict.fromkeys(p.cls for p in probs))
    for name, (ov, tf, warm) in VARIANTS.items():
        st = {**base, **ov}
        res = [(p, *solve_variant(p, st, tf, warm, n_slack)) for p in probs]
        for cls in classes + ["all"]:
            r = [(p, i, s) for p, i, s in res if cls == "all" or p.cls == cls]
            its = np.array([i for _, i, _ in r])
            solved = np.mean([s == "solved" for _, _, s in r])
            w = [i for p, i, _ in r if getattr(p, "worst", False)]
            rows.append({"variant": name, "class": cls, "problems": len(r), "iters_p50": float(np.median(its)),
                         "iters_p90": float(np.percentile(its, 90)), "iters_max": int(its.max()), "solved": float(solved),
                         "worst_steps_iters_p50": float(np.median(w)) if w else None,
                         "flight_iters_p50": float(np.median([p.osqp_iterations for p, _, _ in r]))})
        a = [x for x in rows if x["variant"] == name and x["class"] == "all"][0]
        print(f"  {name:<32} all: iters p50 {a['iters_p50']:6.0f} p90 {a['iters_p90']:6.0f} max {a['iters_max']:5d} "
              f"solved {a['solved']:.3f}", flush=True)
    return rows


def closed(classes, max_time) -> list[dict]:
    from sim import bench_suite as bs

    rows = []
    for fc in classes:
        m = bs.class_mission(fc)
        for name, ov in CLOSED_LOOP.items():
            fl = bs.fly_class(fc, max_time=max_time, mission=m, overrides=ov)
            it = np.array([s["iterations"] for s in fl.samples])
            st = np.array([s["step_ms"] for s in fl.samples])
            row = {"class": fc.name, "variant": name, "overrides": ov, "steps": len(it), "completed": fl.completed,
                   "iters_p50": float(np.median(it)), "iters_p99": float(np.percentile(it, 99)), "iters_max": int(it.max()),
                   "at_budget": int((it >= fl.max_iter).sum()), "step_ms_p50": float(np.median(st)),
                   "step_ms_p99": float(np.percentile(st, 99)), "step_ms_max": float(st.max()), "qp_failures": fl.qp_failures}
            rows.append(row)
            print(f"  {fc.name:<22} {name:<26} steps {row['steps']:5d} {'done' if fl.completed else 'limit'} iters p50 "
                  f"{row['iters_p50']:5.0f} p99 {row['iters_p99']:6.0f} max {row['iters_max']:5d} at budget {row['at_budget']:4d} "
                  f"step p50 {row['step_ms_p50']:6.2f} p99 {row['step_ms_p99']:7.2f} ms failures {row['qp_failures']}", flush=True)
    return rows


class _Persist:
    """Wraps the controller's OSQP backend: ``mode`` "as is" (only observes), "reset rho" (rho set
    back to the controller's initial value before every solve), "reset rho if adapted" (only when
    the last solve changed it), "clamp rho F" (set back when it has drifted more than a factor F
    from the initial value) or "fresh setup" (a new OSQP set up on every step's data, as the
    replay does). Records rho before and after every solve."""

    def __init__(self, ctrl, mode: str):
        from qpmpc.solvers import OsqpBackend

        self.ctrl, self.mode, self.inner = ctrl, mode, ctrl.backend
        self.rho0 = ctrl.backend.settings["rho"]
        self.OsqpBackend = OsqpBackend
        self.rho_before, self.rho_after = [], []
        self._rho = self.rho0
        self.resets = 0

    def update(self, *, Px=None, Ax=None):
        if self.mode == "fresh setup":
            limits = dict(max_iter=self.ctrl.settings.max_iter)
            self.inner = self.OsqpBackend(self.ctrl.qp, **self.ctrl._backend_settings())
            self.inner.set_limits(**limits)
            self._rho = self.rho0
        return self.inner.update(Px=Px, Ax=Ax)

    def warm_start(self, x, y):
        self.inner.warm_start(x, y)

    def set_limits(self, **kw):
        self.inner.set_limits(**kw)

    def solve(self):
        clamp = self.mode.startswith("clamp rho ")
        hi = float(self.mode.split()[-1]) if clamp else math.inf
        if self.mode == "reset rho" or (self.mode == "reset rho if adapted" and self._rho != self.rho0) or \
                (clamp and not self.rho0 / hi <= self._rho <= self.rho0 * hi):
            self.inner._solver.update_settings(rho=self.rho0)
            self._rho = self.rho0
            self.resets += 1
        self.rho_before.append(self._rho)
        z, y, res = self.inner.solve()
        raw = self.inner._raw
        if raw is not None:
            self._rho = float(raw.info.rho_estimate) if int(raw.info.rho_updates) else self._rho
        self.rho_after.append(self._rho)
        return z, y, res


def persist(classes, max_time, modes=("as is", "reset rho", "fresh setup"), overrides=None) -> list[dict]:
    """Closed loop: the controller's persistent OSQP against a rho reset and a fresh setup per step."""
    from sim import bench_suite as bs

    rows = []
    for fc in classes:
        m = bs.class_mission(fc)
        for mode in modes:
            holder = {}

            def make(mission, horizon=bs.SUITE_HORIZON, rate_hz=bs.RATE_HZ, _mode=mode, **ov):
                c = make_orig(mission, horizon, rate_hz, **ov)
                c.backend = holder["w"] = _Persist(c, _mode)
                return c

            make_orig = bs.make_suite_controller
            bs.make_suite_controller = make
            try:
                fl = bs.fly_class(fc, max_time=max_time, mission=m, overrides=overrides)
            finally:
                bs.make_suite_controller = make_orig
            it = np.array([s["iterations"] for s in fl.samples])
            w = holder["w"]
            rb = np.array(w.rho_before)
            st = np.array([x["step_cpu_ms"] for x in fl.samples])
            slack = np.array([x["slack_max"] for x in fl.samples], dtype=float)
            row = {"class": fc.name, "mode": mode, "overrides": overrides or {}, "rho_resets": w.resets,
                   "slack_max_m": float(np.nanmax(slack)), "steps_slack_over_1cm": int(np.sum(slack > 0.01)),
                   "step_cpu_ms_p50": float(np.median(st)), "step_cpu_ms_p99": float(np.percentile(st, 99)), "steps": len(it), "iters_p50": float(np.median(it)),
                   "iters_p90": float(np.percentile(it, 90)), "iters_p99": float(np.percentile(it, 99)), "iters_max": int(it.max()),
                   "at_budget": int((it >= fl.max_iter).sum()), "qp_failures": fl.qp_failures,
                   "rho_at_solve_p50": float(np.median(rb)), "rho_at_solve_min": float(rb.min()), "rho_at_solve_max": float(rb.max())}
            rows.append(row)
            print(f"  {fc.name:<22} {mode:<12} steps {row['steps']:5d} iters p50 {row['iters_p50']:5.0f} p90 {row['iters_p90']:6.0f} "
                  f"p99 {row['iters_p99']:6.0f} max {row['iters_max']:5d} at budget {row['at_budget']:4d} failures {row['qp_failures']:4d} "
                  f"rho at solve p50 {row['rho_at_solve_p50']:.3g} [{row['rho_at_solve_min']:.3g}, {row['rho_at_solve_max']:.3g}] "
                  f"resets {w.resets} CPU p50 {row['step_cpu_ms_p50']:.2f} p99 {row['step_cpu_ms_p99']:.2f} ms "
                  f"slack max {row['slack_max_m']:.3f} (> 1 cm on {row['steps_slack_over_1cm']} steps) {overrides or ''}", flush=True)
    return rows


def table(rows, keys, head) -> str:
    out = ["| " + " | ".join(head) + " |", "|" + "---|" * len(head)]
    for r in rows:
        out.append("| " + " | ".join(str(r[k]) if not isinstance(r[k], float) else f"{r[k]:.3g}" for k in keys) + " |")
    return "\n".join(out)


def main(argv=None) -> int:
    from sim import bench_suite as bs

    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("part", choices=("replay", "closed", "persist"))
    ap.add_argument("--classes", default="flyby-1-off,flyby-4-off,flyby-1-on,corridor-8-keepouts,linger-nominal")
    ap.add_argument("--max-time", type=float, default=None)
    ap.add_argument("--worst", type=int, default=8)
    ap.add_argument("--even", type=int, default=8)
    ap.add_argument("--from", dest="from_dir", default=None)
    ap.add_argument("--out", default="runs/osqp-worst")
    ap.add_argument("--modes", default="as is,reset rho,fresh setup", help="persist: OSQP modes")
    ap.add_argument("--overrides", default=None, help="persist: MPCSettings overrides as JSON (an object, or a list of them)")
    a = ap.parse_args(argv)
    problems: list[str] = []
    classes = bs.parse_classes(a.classes, problems)
    if problems:
        print("\n".join(problems), file=sys.stderr)
        return 2
    out = Path(a.out)
    out.mkdir(parents=True, exist_ok=True)
    header = bs.run_header("python benchmarks/osqp_worst_case.py " + " ".join(argv if argv is not None else sys.argv[1:]))
    t0 = time.perf_counter()
    if a.part == "replay":
        if a.from_dir:
            _, probs = bs.load_manifest(Path(a.from_dir))
            probs = [p for p in probs if p.cls in {c.name for c in classes}]
        else:
            probs = record(classes, a.max_time, a.worst, a.even, out)
        rows = replay(probs)
        (out / "replay.json").write_text(json.dumps({"run": header, "rows": rows}, indent=1, default=str))
        print(table(rows, ["variant", "class", "problems", "iters_p50", "iters_p90", "iters_max", "solved", "worst_steps_iters_p50",
                           "flight_iters_p50"],
                    ["variant", "class", "problems", "iters p50", "p90", "max", "solved", "worst steps p50", "flight p50"]))
    elif a.part == "persist":
        ovs = json.loads(a.overrides) if a.overrides else [None]
        rows = []
        for ov in (ovs if isinstance(ovs, list) else [ovs]):
            rows += persist(classes, a.max_time, tuple(a.modes.split(",")), ov)
        (out / "persist.json").write_text(json.dumps({"run": header, "rows": rows}, indent=1, default=str))
        print(table(rows, ["class", "mode", "overrides", "steps", "iters_p50", "iters_p90", "iters_p99", "iters_max", "at_budget", "qp_failures",
                           "rho_at_solve_p50", "rho_at_solve_min", "rho_at_solve_max"],
                    ["class", "OSQP", "MPCSettings", "steps", "iters p50", "p90", "p99", "max", "at budget", "QP failures", "rho at solve p50",
                     "min", "max"]))
    else:
        rows = closed(classes, a.max_time)
        (out / "closed.json").write_text(json.dumps({"run": header, "rows": rows}, indent=1, default=str))
        print(table(rows, ["class", "variant", "steps", "completed", "iters_p50", "iters_p99", "iters_max", "at_budget",
                           "step_ms_p50", "step_ms_p99", "step_ms_max", "qp_failures"],
                    ["class", "variant", "steps", "completed", "iters p50", "p99", "max", "at budget", "step p50 ms", "p99",
                     "max", "QP failures"]))
    print(f"{time.perf_counter() - t0:.0f} s; results in {out}/")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
