"""``qpmpc table``: the paper's four cases (and the monitor-on rows) flown on the reference mission.

Writes ``DIR/table.json`` (one row per case: the summary.json keys of that flight and the
paper's figures under ``paper``), ``DIR/table.md``, ``DIR/trajectories.png`` and one run folder per
case, ``DIR/<case>/`` (``summary.json``, ``trajectory.csv``, ``events.json`` and, unless
``--no-figures``, the flight's figures: what ``qpmpc run`` writes), so ``qpmpc report DIR`` can show
each flight's state timeline and decide from the trajectory whether a held vehicle came to rest.
Flights run in parallel over two processes; each is deterministic.

As with ``qpmpc run``, an earlier table is never overwritten: a named ``--out`` that holds files is
an error (exit 2); the default ``runs/table`` moves on to the first free ``runs/table-2``, ... .
"""

from __future__ import annotations

import json
import sys
from concurrent.futures import ProcessPoolExecutor
from pathlib import Path

import numpy as np

# Albee et al., "Architecting Autonomy for Safe Microgravity Free-Flyer Inspection", IEEE Aerospace 2025
PAPER = {
    "flyby-nominal": {"lateral_dev_mean_m": 0.025, "impulse_Ns": 10.29, "inspect_time_s": 165.6, "collided": False},
    "linger-nominal": {"lateral_dev_mean_m": 0.10, "impulse_Ns": 53.98, "inspect_time_s": 192.0, "collided": False},
    "flyby-1-failure": {"lateral_dev_mean_m": 0.065, "collided": False},
    "flyby-4-failures": {"lateral_dev_mean_m": 0.55, "collided": True},
}

CASES = {
    "flyby-nominal": dict(mode="flyby"),
    "linger-nominal": dict(mode="linger"),
    "flyby-1-failure": dict(mode="flyby", fail=(0,)),
    "flyby-4-failures": dict(mode="flyby", fail=(0, 2, 7, 9)),
}


#: the paper's reference route as the package ships it: a byte copy of the checkout's
#: ``missions/gateway.yaml`` (tests/test_table.py keeps them equal). Looked up beside the package
#: it was not there in a plain (non-editable) install, and ``qpmpc table`` then showed no paper
#: figures at all, silently
REFERENCE_ROUTE = Path(__file__).resolve().parent / "data" / "reference-route.yaml"


def default_mission_path() -> Path:
    here = Path.cwd() / "missions" / "gateway.yaml"
    if here.exists():
        return here
    return REFERENCE_ROUTE


def _fingerprint(mission) -> tuple:
    """What the paper's figures depend on: the route (every point's t, t_l, r, q, r_in), the
    station's true shapes and the vehicle, rounded to 1e-9."""
    def rnd(a):
        return tuple(np.round(np.asarray(a, dtype=float).ravel(), 9).tolist())

    pts = tuple((rnd([p.t, p.t_l]), rnd(p.r), rnd(p.q), rnd([p.r_in])) for p in mission.points)
    bodies = tuple((b.name, type(b.shape).__name__, rnd(b.center), rnd(b.q),
                    rnd([getattr(b.shape, k) for k in ("radius", "length", "size") if hasattr(b.shape, k)] or [0.0]))
                   for b in mission.station.bodies)
    v = mission.vehicle
    veh = (rnd([v.mass, v.radius]), rnd(v.inertia), rnd(v.f_max), rnd(v.allocation))
    return pts, bodies, veh


def is_reference_route(mission) -> bool:
    """Whether ``mission`` flies the paper's reference route: the content of the project's
    ``missions/gateway.yaml`` (route, station, vehicle; the mode and name may differ). Only then
    are the paper's figures shown beside ours."""
    from .files import load_mission

    try:
        return _fingerprint(load_mission(REFERENCE_ROUTE)) == _fingerprint(mission)
    except Exception:  # noqa: BLE001 - a comparison that cannot be made is not a match
        return False


def case_folder(name: str, monitor: bool) -> str:
    """The run folder of a case inside the table's folder (the case's name: ``flyby-nominal+monitor``)."""
    return name + ("+monitor" if monitor else "")


def _fly_case(job):
    name, kw, monitor, mission_path, max_time, out, figures = job
    import os

    from .files import load_mission
    from .flight import FlightConfig, fly, write_outputs

    mission = load_mission(mission_path)
    cfg = FlightConfig(monitor=monitor, max_time=max_time, **kw)
    res = fly(mission, cfg)
    res.summary["mission_file"] = os.path.abspath(mission_path)
    res.summary["case"] = case_folder(name, monitor)
    write_outputs(res, Path(out) / case_folder(name, monitor), figures_of=mission if figures else None)
    pos = np.array([r[1:4] for r in res.rows])
    states = [r[res.columns.index("state")] for r in res.rows]
    return name, monitor, res.summary, pos, states


def add_arguments(t) -> None:
    """Arguments of ``qpmpc table``."""
    t.add_argument("--out", default=None,
                   help="output folder (default runs/table; when that holds an earlier table, the first free "
                   "runs/table-2, -3, ... is used). A named --out that already holds files is an error")
    t.add_argument("--mission", default=None)
    t.add_argument("--no-figures", action="store_true", help="write no per-flight figures (faster)")


def table_main(args) -> int:
    from .files import load_mission

    mission_path = Path(args.mission) if args.mission else default_mission_path()
    mission = load_mission(mission_path)  # InputError -> exit 2 in sim.cli
    from .flight import OutputError, prepare_output

    try:
        out = prepare_output(args.out, fresh=False) if args.out is not None else prepare_output(Path("runs") / "table", fresh=True)
    except OutputError as exc:
        print(f"error: (command line): --out: {exc}", file=sys.stderr)
        return 2
    if args.out is None and out != Path("runs") / "table":
        print(f"runs/table holds an earlier table (never overwritten): writing to {out} instead", file=sys.stderr)
    out.mkdir(parents=True, exist_ok=True)
    jobs = []
    for name, kw in CASES.items():
        for monitor in (False, True):
            jobs.append((name, kw, monitor, str(mission_path), 330.0 if "failure" in name else None, str(out),
                         not getattr(args, "no_figures", False)))
    results = []
    with ProcessPoolExecutor(max_workers=2) as ex:
        for i, r in enumerate(ex.map(_fly_case, jobs)):
            results.append(r)
            name, monitor, s, _, _ = r
            print(f"[{i + 1}/{len(jobs)}] {name}{'+monitor' if monitor else ''}: completed={s['completed']} "
                  f"collided={s['collided']} lateral={s['lateral_dev_mean_m']:.4f} m impulse={s['impulse_Ns']:.2f} N s", file=sys.stderr)
    reference = is_reference_route(mission)
    if not reference:
        print(f"note: {mission_path} is not the reference route (missions/gateway.yaml): the paper's figures are "
              "not shown beside its numbers", file=sys.stderr)
    rows = []
    for name, monitor, s, _, _ in results:
        row = {"case": name + ("+monitor" if monitor else ""), **s, "paper": PAPER[name] if reference else None}
        rows.append(row)
    with open(out / "table.json", "w") as f:
        from .flight import _jsonable

        json.dump(_jsonable(rows), f, indent=2)
    (out / "table.md").write_text(render_markdown(rows, None if reference else str(mission_path)))
    try:
        plot_trajectories(mission, results, out / "trajectories.png")
    except Exception as exc:  # the figure is a convenience; the table stands without it
        print(f"warning: figure not written: {type(exc).__name__}: {exc}", file=sys.stderr)
    print((out / "table.md").read_text())
    print(f"results in {out}/ (table.json, table.md, trajectories.png, and a run folder per case)")
    return 0


def _f(v, fmt="{:.3f}"):
    if v is None:
        return "-"
    if isinstance(v, bool):
        return "yes" if v else "no"
    return fmt.format(v)


def render_markdown(rows, other_mission: str | None = None) -> str:
    """The table; ``other_mission``: the path of a mission that is not the reference route (its
    rows carry no paper figures, and the header says so)."""
    if other_mission is None:
        head = [
            "# Paper cases on the reference Gateway route",
            "",
            "Ours: `qpmpc table` on `missions/gateway.yaml` (41.31 m, 7 points, r_in = 1.0 m, vehicle radius 0.3 m). "
            "Paper: Albee et al., IEEE Aerospace 2025 (41.32 m route, same radius and tube). "
            "Failed thrusters are stuck off from t = 0 and not told to the controller.",
        ]
    else:
        head = [
            f"# The paper's four cases flown on `{other_mission}`",
            "",
            "This is not the paper's reference route (`missions/gateway.yaml`), so the paper's figures do not apply "
            "and are not shown (\"-\" in the paper columns). "
            "Failed thrusters are stuck off from t = 0 and not told to the controller.",
        ]
    lines = head + [
        "",
        "| case | completed | collided | lateral mean [m] (paper) | lateral max [m] | impulse [N s] (paper) | floor [N s] | impulse / floor | time [s] (paper) | min clearance [m] | keep-out viol. [m] | keep-in viol. [m] | step p50 / p99 [ms] | monitor |",
        "|---|---|---|---|---|---|---|---|---|---|---|---|---|---|",
    ]
    for r in rows:
        p = r["paper"] or {}
        mon = r["monitor"]
        mtxt = "off" if not mon["enabled"] else (f"triggered at {mon['t_trigger_s']:.1f} s: {mon['reason']}" if mon["triggered"] else "on, quiet")
        lines.append(
            f"| {r['case']} | {_f(r['completed'])} | {_f(r['collided'])} (paper: {_f(p.get('collided'))}) | "
            f"{_f(r['lateral_dev_mean_m'], '{:.4f}')} ({_f(p.get('lateral_dev_mean_m'))}) | {_f(r['lateral_dev_max_m'])} | "
            f"{_f(r['impulse_Ns'], '{:.2f}')} ({_f(p.get('impulse_Ns'), '{:.2f}')}) | {_f(r.get('impulse_floor_Ns'), '{:.2f}')} | "
            f"{_f(r.get('impulse_over_floor'), '{:.2f}')} | {_f(r['inspect_time_s'], '{:.1f}')} ({_f(p.get('inspect_time_s'), '{:.1f}')}) | "
            f"{_f(r['min_clearance_m'])} | {_f(r['keepout_violation_m'], '{:.3g}')} | {_f(r['keepin_violation_m'], '{:.3g}')} | "
            f"{_f(r['step_ms']['p50'], '{:.2f}')} / {_f(r['step_ms']['p99'], '{:.2f}')} | {mtxt} |")
    lines += [
        "",
        "The impulse floor (flyby rows) is the point-mass impulse to start, turn at every corner and stop at the "
        "constant speed route length / inspect time: `m v (2 + sum 2 sin(theta_i / 2))`. Our thrusters push along body "
        "axes, so a force off those axes costs its L1 norm in thrust, not its length: no vehicle of this layout can "
        "reach the floor exactly.",
        "",
    ]
    return "\n".join(lines)


def plot_trajectories(mission, results, path: Path):
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    from qpmpc.station import Box, Capsule, Cylinder

    views = [(0, 1, "x [m]", "y [m]", "top (x-y)"), (0, 2, "x [m]", "z [m]", "side (x-z)"), (1, 2, "y [m]", "z [m]", "end (y-z)")]
    fig, axes = plt.subplots(1, 3, figsize=(18, 6.5))
    P = mission.positions
    lo = P.min(axis=0) - 4.0
    hi = P.max(axis=0) + 4.0
    t = np.linspace(0, 2 * np.pi, 60)
    sph = np.stack(np.meshgrid(np.linspace(0, np.pi, 12), np.linspace(0, 2 * np.pi, 24)), -1).reshape(-1, 2)
    unit = np.stack([np.sin(sph[:, 0]) * np.cos(sph[:, 1]), np.sin(sph[:, 0]) * np.sin(sph[:, 1]), np.cos(sph[:, 0])], -1)
    colors = plt.rcParams["axes.prop_cycle"].by_key()["color"]
    for ax, (i, j, xl, yl, title) in zip(axes, views):
        for b in mission.station.bodies:
            R = b.rotation
            # sample the true shape's surface and draw its projected hull as a filled patch
            if isinstance(b.shape, Box):
                c = np.array(np.meshgrid([-1, 1], [-1, 1], [-1, 1])).reshape(3, -1).T * 0.5 * b.shape.size
            elif isinstance(b.shape, (Cylinder, Capsule)):
                h = 0.5 * b.shape.length + (b.shape.radius if isinstance(b.shape, Capsule) else 0.0)
                c = np.concatenate([np.stack([b.shape.radius * np.cos(t), b.shape.radius * np.sin(t), np.full_like(t, s)], -1) for s in (-h, h)])
            else:
                c = unit * b.shape.radius
            w = b.center + c @ R.T
            _hull_patch(ax, w[:, [i, j]], "0.6", 0.55)
            e = b.keep_out
            we = e.center + (unit * e.semi_axes) @ e.rotation.T
            _hull_patch(ax, we[:, [i, j]], "tab:red", 0.0, edge=True)
        # tube outline (projected): the polyline and its radius
        radii = [p.r_in for p in mission.points]
        for k in range(len(P) - 1):
            a, bpt = P[k][[i, j]], P[k + 1][[i, j]]
            ax.plot([a[0], bpt[0]], [a[1], bpt[1]], color="k", lw=0.8, ls="--")
            d = bpt - a
            if np.linalg.norm(d) > 1e-9:
                nrm = np.array([-d[1], d[0]]) / np.linalg.norm(d)
                for sgn in (-1.0, 1.0):
                    e0 = a + sgn * radii[k] * nrm
                    e1 = bpt + sgn * radii[k + 1] * nrm
                    ax.plot([e0[0], e1[0]], [e0[1], e1[1]], color="tab:blue", lw=0.5, alpha=0.5)
        ax.scatter(P[:, i], P[:, j], color="k", s=18, zorder=5)
        for k, (name, monitor, s, pos, states) in enumerate(results):
            lab = name + ("+monitor" if monitor else "")
            ax.plot(pos[:, i], pos[:, j], color=colors[k % len(colors)], lw=1.2, label=lab, ls="-" if not monitor else ":")
            hold = [n for n, st in enumerate(states) if st == "hold"]
            if hold:
                ax.scatter(pos[hold[0], i], pos[hold[0], j], marker="x", color=colors[k % len(colors)], s=50, zorder=6)
        ax.set_xlim(lo[i], hi[i])
        ax.set_ylim(lo[j], hi[j])
        ax.set_aspect("equal")
        ax.set_xlabel(xl)
        ax.set_ylabel(yl)
        ax.set_title(title)
    axes[0].legend(fontsize=7, loc="best")
    fig.suptitle("Flown trajectories (grey: true station shapes; red: keep-out ellipsoids; dashed: inspection path; "
                 "thin blue: keep-in tube outline; x: monitor latched)")
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)


def _hull_patch(ax, pts, color, alpha, edge=False):
    from matplotlib.patches import Polygon
    from scipy.spatial import ConvexHull

    try:
        hull = ConvexHull(pts)
    except Exception:
        return
    poly = pts[hull.vertices]
    if edge:
        ax.add_patch(Polygon(poly, closed=True, fill=False, ec=color, lw=0.6, alpha=0.7))
    else:
        ax.add_patch(Polygon(poly, closed=True, fc=color, ec="0.3", lw=0.4, alpha=alpha))


main = table_main
