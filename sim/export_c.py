"""``qpmpc export-c MISSION --out DIR``: the controller's QP as C, by OSQP's code generation.

The controller solves one QP per step whose sparsity pattern is fixed when it is built (see
``qpmpc/qp.py``); only the values of ``P``, ``q``, ``A``, ``l`` and ``u`` change. That is exactly
what OSQP's embedded mode 2 (``OSQP.codegen(..., parameters='matrices')``) generates code for: a
static workspace (no allocation) whose matrix values and vectors are updated each step.

The command

1. loads the mission and flies a short closed loop (``--steps``, default 40) of its controller on
   the library's RK4 model, recording every QP with the controller's ``record_qp`` hook;
2. sets up a Python OSQP solver exactly as the controller's backend was (the QP data it was built
   with, the same settings) and generates C code from it into ``DIR/osqp/``;
3. replays the recorded QPs on that Python solver in two passes (the controller's own settings,
   then tight tolerances from the initial ``rho``) and writes the QPs, the warm starts, the
   controller's in-flight answers and the tight-pass answers to ``DIR/qp_data.bin``;
4. writes the demo ``DIR/qpmpc_qp_demo.c`` (from ``sim/data/``), ``DIR/build.sh`` (the system C
   compiler) and ``DIR/export.json`` (dimensions, settings, figures).

``DIR/build.sh`` builds ``DIR/qpmpc_qp_demo``; running it replays the same two passes in C and
prints as its last line ``max_rel_diff=<float>`` (pass 2). See docs/export-c.md.
"""

from __future__ import annotations

import json
import shutil
import stat
import struct
import sys
import tempfile
import time
import warnings
from dataclasses import dataclass
from importlib import resources
from pathlib import Path

import numpy as np

from qpmpc import initial_state
from qpmpc.dynamics import Dynamics, RigidBodyModel
from qpmpc.mission import Mission, Mode
from qpmpc.qp import QPRecord

MAGIC = b"QPMPCQP1"
#: floor of the denominator of the relative difference (a QP whose answer is all but zero)
REL_FLOOR = 1e-9
#: tolerances of the comparison pass (OSQP's eps_abs and eps_rel) and its iteration budget
TIGHT_EPS = 1e-9
TIGHT_MAX_ITER = 100000
DEMO = "qpmpc_qp_demo"

BUILD_SH = """#!/bin/sh
# Builds the demo with the system C compiler (override with CC=...): the OSQP code generated for
# the controller's QP (osqp/), its static workspace (osqp/workspace.c) and the demo program.
set -eu
cd "$(dirname "$0")"
CC="${CC:-cc}"
$CC ${CFLAGS:--O2} -I osqp/inc/public -I osqp/inc/private -I osqp \\
    -o qpmpc_qp_demo qpmpc_qp_demo.c osqp/workspace.c osqp/src/*.c -lm
echo "built $(pwd)/qpmpc_qp_demo"
"""


class ExportError(Exception):
    """The export could not be made: ``where`` (the file, or ``(command line)``), ``field`` and
    the problem, printed as the contract's one error line."""

    def __init__(self, message: str, where: str = "(export)", field: str = "(export)"):
        self.where, self.field, self.message = where, field, message
        super().__init__(message)

    def format(self) -> str:
        return f"error: {self.where}: {self.field}: {self.message}"


@dataclass
class Recording:
    """What a short flight gave: the QPs and the controller's solver set-up."""

    records: list[QPRecord]
    setup: tuple  # (P, q, A, l, u) the controller's backend was set up with
    settings: dict  # the OSQP settings of that set-up, max_iter included
    controller: str


def make_controller(mission: Mission, rate_hz: float, horizon: int | None):
    """The mission's controller (as ``qpmpc run`` builds it), without importing the simulator."""
    st = {} if horizon is None else {"horizon": int(horizon)}
    if mission.mode is Mode.LINGER:
        from qpmpc.mpc import LingerMPC, MPCSettings

        return LingerMPC(mission, rate_hz, MPCSettings(**st))
    from qpmpc.flyby import FlybyMPC, FlybySettings

    return FlybyMPC(mission, rate_hz, FlybySettings(**st))


def osqp_settings(ctrl) -> dict:
    """The OSQP settings the controller's backend runs with (set-up settings and iteration budget)."""
    backend = ctrl.backend
    if getattr(backend, "name", None) != "osqp":
        raise ExportError(f"the controller's QP backend is {getattr(backend, 'name', '?')}, not OSQP: nothing to export")
    settings = dict(backend.settings)
    if ctrl.settings.max_iter:
        settings["max_iter"] = int(ctrl.settings.max_iter)
    if ctrl.settings.time_limit:
        raise ExportError("the controller has a time limit; the generated code has no clock (set time_limit 0)")
    return settings


def record_flight(mission: Mission, steps: int, rate_hz: float = 10.0, horizon: int | None = None) -> Recording:
    """Fly ``steps`` control steps of the mission's controller on the RK4 model, recording each QP."""
    ctrl = make_controller(mission, rate_hz, horizon)
    qp = ctrl.qp
    setup = (qp.P.matrix(), qp.q.copy(), qp.A.matrix(), qp.l.copy(), qp.u.copy())  # before the first step
    settings = osqp_settings(ctrl)
    records: list[QPRecord] = []
    ctrl.record_qp = records.append
    plant = Dynamics(RigidBodyModel.from_vehicle(mission.vehicle), 1.0 / rate_hz)
    x = initial_state(mission)
    for k in range(steps):
        out = ctrl.step(x, k / rate_hz)
        x = plant.step(x, out.u)
    if not records:
        raise ExportError("the flight recorded no QP")
    P0, A0 = records[0].P, records[0].A
    for r in records:
        if not (np.array_equal(r.P.indptr, P0.indptr) and np.array_equal(r.P.indices, P0.indices)
                and np.array_equal(r.A.indptr, A0.indptr) and np.array_equal(r.A.indices, A0.indices)):
            raise ExportError(f"the QP at t = {r.t:.3f} s has another sparsity pattern: the pattern must be fixed")
    return Recording(records, setup, settings, type(ctrl).__name__)


def _solver(setup, settings):
    import osqp

    s = osqp.OSQP()
    P, q, A, l, u = setup
    setup_settings = {k: v for k, v in settings.items() if k != "max_iter"}
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        s.setup(P, q, A, l, u, **setup_settings)
    s.update_settings(max_iter=int(settings["max_iter"]))  # as the controller's set_limits
    return s


def _replay(s, rows) -> tuple[list, list]:
    """Update, warm start and solve each QP in turn, as the controller's backend did."""
    xs, iters = [], []
    for r in rows:
        s.update(q=r["q"], l=r["l"], u=r["u"])
        s.update(Px=r["Px"], Ax=r["Ax"])
        if r["has_warm"]:
            s.warm_start(x=r["xw"], y=r["yw"])
        res = s.solve(raise_error=False)
        if int(res.info.status_val) != 1:
            raise ExportError(f"the Python OSQP re-solve of the QP at t = {r['t']:.3f} s ended {res.info.status}")
        xs.append(np.array(res.x))
        iters.append(int(res.info.iter))
    return xs, iters


def rel_diff(z: np.ndarray, ref: np.ndarray) -> float:
    """``max|z - ref| / max(max|ref|, REL_FLOOR)``: the relative difference the demo reports."""
    return float(np.max(np.abs(z - ref)) / max(float(np.max(np.abs(ref))), REL_FLOOR))


def export(rec: Recording, out: Path) -> dict:
    """Generate the code, the data file, the demo and its build script into the folder ``out``."""
    import osqp

    inf = 1e30  # OSQP_INFTY: OSQP.update clips to it, so the data file carries the clipped bounds
    n, m = rec.setup[0].shape[0], rec.setup[2].shape[0]
    rows = []
    for r in rec.records:
        has_warm = r.z_warm is not None
        rows.append({
            "t": r.t, "Px": r.P.data.astype(float), "q": r.q, "Ax": r.A.data.astype(float),
            "l": np.maximum(r.l, -inf), "u": np.minimum(r.u, inf), "has_warm": has_warm,
            "xw": np.asarray(r.z_warm, float) if has_warm else np.zeros(n),
            "yw": np.asarray(r.y_warm, float) if has_warm and r.y_warm is not None else np.zeros(m),
            "z_flight": np.asarray(r.z, float) if r.z is not None else None,
        })
    s = _solver(rec.setup, rec.settings)
    gen = out / "osqp"
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        s.codegen(str(gen), parameters="matrices", extension_name=None, force_rewrite=True)
    (gen / "emosqp.c").unlink(missing_ok=True)  # OSQP's sample main; the demo is ours
    # pass 1: the controller's settings, from the set-up state the generated workspace holds
    t0 = time.perf_counter()
    flight_x, flight_it = _replay(s, rows)
    # pass 2: tight tolerances from the initial rho, the same sequence
    s.update_settings(eps_abs=TIGHT_EPS, eps_rel=TIGHT_EPS, max_iter=TIGHT_MAX_ITER)
    s.update_settings(rho=float(rec.settings["rho"]))
    tight_x, tight_it = _replay(s, rows)
    py_s = time.perf_counter() - t0
    flight_vs_ctrl = max((rel_diff(x, r["z_flight"]) for x, r in zip(flight_x, rows) if r["z_flight"] is not None),
                         default=float("nan"))
    tight_vs_flight = max((rel_diff(r["z_flight"], x) for x, r in zip(tight_x, rows) if r["z_flight"] is not None),
                          default=float("nan"))
    P0, A0 = rec.records[0].P, rec.records[0].A
    st = rec.settings
    with open(out / "qp_data.bin", "wb") as f:
        f.write(MAGIC)
        f.write(struct.pack("<8i", n, m, P0.nnz, A0.nnz, len(rows), int(st["max_iter"]), TIGHT_MAX_ITER, 0))
        f.write(struct.pack("<5d", float(st["rho"]), float(st["eps_abs"]), float(st["eps_rel"]), TIGHT_EPS, TIGHT_EPS))
        for a in (P0.indptr, P0.indices, A0.indptr, A0.indices):
            f.write(np.asarray(a, "<i4").tobytes())
        for r, zt in zip(rows, tight_x):
            zf = r["z_flight"]
            f.write(struct.pack("<d2i", float(r["t"]), int(r["has_warm"]), int(zf is not None)))
            for a in (r["Px"], r["q"], r["Ax"], r["l"], r["u"], r["xw"], r["yw"], zf if zf is not None else np.zeros(n), zt):
                f.write(np.asarray(a, "<f8").tobytes())
    with resources.as_file(resources.files("sim").joinpath("data", f"{DEMO}.c")) as src:
        shutil.copyfile(src, out / f"{DEMO}.c")
    build = out / "build.sh"
    build.write_text(BUILD_SH)
    build.chmod(build.stat().st_mode | stat.S_IXUSR | stat.S_IXGRP | stat.S_IXOTH)
    info = {
        "controller": rec.controller, "osqp_version": osqp.__version__, "n": int(n), "m": int(m),
        "nnz_P": int(P0.nnz), "nnz_A": int(A0.nnz), "qps": len(rows),
        "flight_settings": {k: (v if isinstance(v, (bool, int, float, str)) else str(v)) for k, v in st.items()},
        "tight_settings": {"eps_abs": TIGHT_EPS, "eps_rel": TIGHT_EPS, "max_iter": TIGHT_MAX_ITER},
        "python": {
            "flight_replay_vs_controller_rel_diff": flight_vs_ctrl,
            "controller_vs_tight_rel_diff": tight_vs_flight,
            "flight_iterations_p50": float(np.median(flight_it)),
            "tight_iterations_p50": float(np.median(tight_it)),
            "replay_s": py_s,
        },
        "rel_diff": "max|z_C - z_Py| / max(max|z_Py|, %g), the largest over the QPs" % REL_FLOOR,
    }
    (out / "export.json").write_text(json.dumps(info, indent=2) + "\n")
    return info


def _prepare_out(out: Path) -> None:
    """``out`` may be new or an empty folder; an earlier export is never overwritten."""
    if out.exists() and (not out.is_dir() or any(out.iterdir())):
        raise ExportError(f"{out} exists and is not an empty folder (an earlier export is never overwritten)",
                          "(command line)", "--out")
    parent = out.parent if out.parent != Path("") else Path(".")
    try:
        parent.mkdir(parents=True, exist_ok=True)
        tempfile.TemporaryFile(dir=parent).close()
    except OSError as exc:
        raise ExportError(f"{out} cannot be written: {exc.strerror or exc}", "(command line)", "--out") from None


def add_arguments(p) -> None:
    """Arguments of ``qpmpc export-c``."""
    p.add_argument("mission", help="mission file")
    p.add_argument("--out", required=True, help="folder to write (new or empty)")
    p.add_argument("--mode", choices=("flyby", "linger"), default=None, help="overrides the file's mode")
    p.add_argument("--steps", type=int, default=40, help="control steps of the recorded flight (default 40)")
    p.add_argument("--horizon", type=int, default=None, help="MPC horizon (default: the controller's)")


def main(args) -> int:
    from .files import load_mission

    if args.steps < 1 or args.steps > 10000:
        print(f"error: (command line): --steps: must be an integer in [1, 10000], got {args.steps}", file=sys.stderr)
        return 2
    if args.horizon is not None and not 2 <= args.horizon <= 200:
        print(f"error: (command line): --horizon: must be an integer in [2, 200], got {args.horizon}", file=sys.stderr)
        return 2
    mission = load_mission(args.mission, mode=args.mode)  # InputError: exit 2 in sim.cli
    out = Path(args.out)
    try:
        _prepare_out(out)
        rec = record_flight(mission, args.steps, horizon=args.horizon)
        tmp = Path(tempfile.mkdtemp(prefix=f".{out.name}.export-", dir=out.parent if str(out.parent) else "."))
        try:
            info = export(rec, tmp)
            if out.exists():
                out.rmdir()  # empty (checked above)
            tmp.rename(out)
        except BaseException:
            shutil.rmtree(tmp, ignore_errors=True)
            raise
    except ExportError as exc:
        if exc.where == "(export)":
            exc.where = str(args.mission)
        print(exc.format(), file=sys.stderr)
        return 2
    except OSError as exc:
        print(f"error: (command line): --out: {out} cannot be written: {exc.strerror or exc}", file=sys.stderr)
        return 2
    py = info["python"]
    print(f"exported {info['controller']}'s QP (n = {info['n']}, m = {info['m']}, nnz(P) = {info['nnz_P']}, "
          f"nnz(A) = {info['nnz_A']}) with OSQP {info['osqp_version']} code generation to {out}/osqp")
    print(f"recorded {info['qps']} QPs from a {args.steps}-step flight on the RK4 model; Python replay matches the "
          f"controller's answers to {py['flight_replay_vs_controller_rel_diff']:.2e} relative")
    print(f"build and run: {out}/build.sh && {out}/{DEMO}   (last line: max_rel_diff=...)")
    return 0
