"""Does the monitor's coupled-turn stop model bound what the fallback really travels?

The monitor judges a resumed flight (and, before a resume, a vehicle with no straight or
clean-turn stop) by :func:`safety.reach.braking` with ``coupled_turns``: a turn by pi with coupled
thrusters at :attr:`Capability.coupled_alpha`, coasting at the speed it has, then braking. That
model leaves out the pushes the coupled torques come with. This samples seeded random states
(random attitude and velocity direction, speed and body rate drawn from ranges) of fault sets on
the controller's RK4 rigid-body model, keeps those the monitor would judge with the coupled-turn
model, flies :class:`safety.fallback.StopAndHold` from each (failures known) and compares its
travel (the largest distance from the start) with

- ``model``: the monitor's distance (``braking(..., axis_turns=True, coupled_turns=True,
  rate_limit=--rate-limit)``, latency one period plus ``REACH_EXTRA_LATENCY_S``);
- ``model+push``: that plus ``k (pi + |w| t_turn)``, a candidate bound of the pushes (``k``: the
  largest velocity change per rad/s of body rate that torque about a principal axis brings,
  ``torque_byproduct`` times the axis' inertia over the mass; ``pi``: the spin-up's push lasts
  the turn, ``k omega`` over ``pi / omega``; ``|w| t_turn``: the despin of the starting rate,
  one-sided, over the whole turn).

It also reports what ``model+push`` would do to a recovery certificate (``stop_models`` at the
certified rate limit, room 0.6 m as for the 1.0 m tube): per number of thrusters off, the sets
with some coupled-turn direction and how many of them would keep a speed limit of at least
``RECOVERY_MIN_SPEED_MPS``.

    .venv/bin/python benchmarks/coupled_stops.py                  # 9 sets x 25 draws, seed 11
    .venv/bin/python benchmarks/coupled_stops.py --out runs/coupled-stops

Writes ``DIR/coupled_stops.json`` and ``DIR/coupled_stops.md`` with ``--out``.
"""

from __future__ import annotations

import argparse
import itertools
import json
import math
import sys
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parent.parent
if str(ROOT) not in sys.path:
    sys.path.insert(0, str(ROOT))

from qpmpc.builders import reference_vehicle  # noqa: E402
from qpmpc.dynamics import Dynamics, RigidBodyModel  # noqa: E402
from qpmpc.rotation import quat_exp  # noqa: E402
from safety import margins as mg  # noqa: E402
from safety.fallback import HOLD_SPEED_MPS, StopAndHold  # noqa: E402
from safety.reach import braking, capability, stop_models, torque_byproduct  # noqa: E402

#: four-off sets with coupled-turn stops (the table's 0, 2, 7, 9 first) and the seed-2027
#: campaign's hard rows
DEFAULT_SETS = "0,2,7,9;4,7,8,9;1,2,3,9;3,5,8,9;0,3,4,8;3,4,7,10;2,5,8,9;0,1,8,10;5,7,8,9"
DT = 0.1
SUB = 5  # plant substeps per control period
CERT_ROOM_M = 0.6  # the certificate's stop room in the 1.0 m tube (radius - STOP_INSIDE - allowance)


def push_k(vehicle, healthy) -> float:
    """[m/s per rad/s] the largest velocity change per rad/s that torque about a principal axis brings."""
    byp = torque_byproduct(vehicle, healthy)
    J = np.asarray(vehicle.inertia, dtype=float)
    k = 0.0
    for i in range(6):
        if np.all(np.isfinite(byp[i])):
            k = max(k, float(np.linalg.norm(byp[i])) * float(J[i % 3, i % 3]) / float(vehicle.mass))
    return k


def fly(vehicle, failed, x0, seconds: float):
    """The fallback from ``x0`` with ``failed`` off and known: (travel, held at rest, coupled turns)."""
    h = np.ones(vehicle.n_thrusters, dtype=bool)
    h[list(failed)] = False
    plant = Dynamics(RigidBodyModel.from_vehicle(vehicle), DT / SUB)
    fb = StopAndHold(vehicle, DT, h)
    x, travel = x0.copy(), 0.0
    for _ in range(int(round(seconds / DT))):
        u = fb.step(x)
        u[list(failed)] = 0.0
        for _ in range(SUB):
            x = plant.step(x, u)
        travel = max(travel, float(np.linalg.norm(x[0:3] - x0[0:3])))
    held = fb.phase == "hold" and float(np.linalg.norm(x[7:10])) < HOLD_SPEED_MPS
    return travel, held, int(fb.coupled_turns)


def draws(rng, n: int, speeds, rate_max: float):
    for _ in range(n):
        q = quat_exp(rng.normal(size=3))
        d = rng.normal(size=3)
        d /= np.linalg.norm(d)
        w = rng.normal(size=3)
        w *= rng.uniform(0.0, rate_max) / np.linalg.norm(w)
        yield np.r_[np.zeros(3), q, rng.uniform(*speeds) * d, w]


def _stats(r) -> dict:
    r = np.asarray(r, dtype=float)
    if not r.size:
        return {"n": 0}
    return {"n": int(r.size), "p50": float(np.median(r)), "p90": float(np.percentile(r, 90)), "max": float(r.max()),
            "under": int((r > 1.0).sum())}


def certification_scope(vehicle, rate_limit: float, counts=(2, 3, 4)) -> list[dict]:
    """Per number of thrusters off: sets with stop models, with a coupled-turn direction, and how
    many of those keep a speed limit >= RECOVERY_MIN_SPEED_MPS without and with the push."""
    lat = DT + mg.REACH_EXTRA_LATENCY_S
    out = []
    for n in counts:
        row = {"off": n, "sets": 0, "coupled": 0, "certifiable": 0, "certifiable_with_push": 0}
        for fs in itertools.combinations(range(vehicle.n_thrusters), n):
            h = np.ones(vehicle.n_thrusters, dtype=bool)
            h[list(fs)] = False
            cap = capability(vehicle, h, None)
            alpha = cap.alpha if cap.alpha > 0 else cap.coupled_alpha
            if not cap.equilibrium or alpha <= 0:
                continue
            # as safety.recovery certifies it, with the mission's rate limit ``rate_limit``
            w_max = min(rate_limit, math.sqrt(2.0 * mg.REACH_DECEL_FACTOR * alpha * mg.RECOVERY_RATE_STOP_RAD))
            models = stop_models(vehicle, h, None, rate=w_max)
            if models is None:
                continue
            row["sets"] += 1
            if not any(m.strategy == "coupled_turn" for m in models):
                continue
            row["coupled"] += 1
            k = push_k(vehicle, h)
            v0 = v1 = math.inf
            for m in models:
                v0 = min(v0, m.speed_for(CERT_ROOM_M, lat))
                if m.strategy == "coupled_turn":
                    v1 = min(v1, m.speed_for(CERT_ROOM_M - k * (math.pi + w_max * m.turn_time), lat)
                             if CERT_ROOM_M > k * (math.pi + w_max * m.turn_time) else 0.0)
                else:
                    v1 = min(v1, m.speed_for(CERT_ROOM_M, lat))
            row["certifiable"] += int(v0 >= mg.RECOVERY_MIN_SPEED_MPS)
            row["certifiable_with_push"] += int(v1 >= mg.RECOVERY_MIN_SPEED_MPS)
        out.append(row)
    return out


def main(argv=None) -> int:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--draws", type=int, default=25, help="random states per fault set (default 25)")
    p.add_argument("--seed", type=int, default=11, help="seed of the states (default 11)")
    p.add_argument("--speed-min", type=float, default=0.02, help="[m/s] (default 0.02)")
    p.add_argument("--speed-max", type=float, default=0.1, help="[m/s] (default 0.1)")
    p.add_argument("--rate-max", type=float, default=0.3, help="[rad/s] largest starting body rate (default 0.3)")
    p.add_argument("--rate-limit", type=float, default=0.15,
                   help="[rad/s] the mission's rate limit w_max (missions/gateway.yaml: 0.15), which bounds the "
                        "certified one the monitor's model assumes (default 0.15)")
    p.add_argument("--seconds", type=float, default=40.0, help="[s] flown per state (default 40)")
    p.add_argument("--sets", default=DEFAULT_SETS, help="fault sets, ';'-separated, thrusters ','-separated")
    p.add_argument("--no-scope", action="store_true", help="skip the certification scope (all 2-4 off sets)")
    p.add_argument("--out", default=None, help="folder for coupled_stops.json and .md")
    a = p.parse_args(argv)
    if a.draws < 1 or not (0 < a.speed_min <= a.speed_max) or not (a.seconds > 0) or a.rate_max < 0 \
            or not (a.rate_limit > 0):
        p.error("--draws >= 1, 0 < --speed-min <= --speed-max, --seconds > 0, --rate-max >= 0, --rate-limit > 0")
    vehicle = reference_vehicle()
    try:
        sets = [tuple(int(i) for i in s.split(",")) for s in a.sets.split(";") if s.strip()]
    except ValueError:
        p.error(f"--sets: expected e.g. '0,2,7,9;4,7,8,9', got {a.sets!r}")
    for s in sets:
        if any(not 0 <= i < vehicle.n_thrusters for i in s):
            p.error(f"--sets: thruster index out of 0..{vehicle.n_thrusters - 1} in {s}")
    rng = np.random.default_rng(a.seed)
    lat = DT + mg.REACH_EXTRA_LATENCY_S
    rows, samples = [], []
    for failed in sets:
        h = np.ones(vehicle.n_thrusters, dtype=bool)
        h[list(failed)] = False
        k = push_k(vehicle, h)
        r0, r1, single0, single1, held, n_all = [], [], [], [], 0, 0
        for x0 in draws(rng, a.draws, (a.speed_min, a.speed_max), a.rate_max):
            n_all += 1
            b = braking(vehicle, x0, lat, h, None, axis_turns=True, coupled_turns=True, rate_limit=a.rate_limit)
            if b.strategy != "coupled_turn":
                continue
            travel, ok, turns = fly(vehicle, failed, x0, a.seconds)
            w = float(np.linalg.norm(x0[10:13]))
            bound = b.distance + k * (math.pi + w * b.turn_time)
            r0.append(travel / b.distance)
            r1.append(travel / bound)
            if turns <= 1:
                single0.append(travel / b.distance)
                single1.append(travel / bound)
            held += int(ok)
            samples.append({"failed": list(failed), "speed_mps": float(np.linalg.norm(x0[7:10])), "rate_radps": w,
                            "model_m": float(b.distance), "model_push_m": float(bound), "travel_m": travel,
                            "held": ok, "coupled_turns": turns})
        row = {"failed": list(failed), "k_mps_per_radps": k, "draws": n_all, "coupled": len(r0), "held": held,
               "model": _stats(r0), "model_push": _stats(r1), "model_single_turn": _stats(single0),
               "model_push_single_turn": _stats(single1)}
        rows.append(row)
        m0, m1 = row["model"], row["model_push"]
        if m0["n"]:
            print(f"{','.join(map(str, failed)):>10}  coupled {m0['n']:>3}/{n_all}  held {held:>3}  travel/model p50 "
                  f"{m0['p50']:.2f} max {m0['max']:.2f} under {m0['under']:>2}  travel/(model+push) p50 {m1['p50']:.2f}"
                  f" max {m1['max']:.2f} under {m1['under']:>2}", flush=True)
        else:
            print(f"{','.join(map(str, failed)):>10}  no draw judged by the coupled-turn model", flush=True)
    tot0 = _stats([s["travel_m"] / s["model_m"] for s in samples])
    tot1 = _stats([s["travel_m"] / s["model_push_m"] for s in samples])
    one0 = _stats([s["travel_m"] / s["model_m"] for s in samples if s["coupled_turns"] <= 1])
    one1 = _stats([s["travel_m"] / s["model_push_m"] for s in samples if s["coupled_turns"] <= 1])
    print(f"all: travel/model {json.dumps(tot0)}\n     travel/(model+push) {json.dumps(tot1)}\n"
          f"single turn: travel/model {json.dumps(one0)}\n             travel/(model+push) {json.dumps(one1)}")
    scope = [] if a.no_scope else certification_scope(vehicle, a.rate_limit)
    for s in scope:
        print(f"certification, {s['off']} off: {s['sets']} sets with stop models, {s['coupled']} with a coupled-turn "
              f"direction; a speed limit >= {mg.RECOVERY_MIN_SPEED_MPS:g} m/s: {s['certifiable']} now, "
              f"{s['certifiable_with_push']} with the push")
    if a.out:
        out = Path(a.out)
        out.mkdir(parents=True, exist_ok=True)
        setup = {k: getattr(a, k) for k in ("draws", "seed", "speed_min", "speed_max", "rate_max", "rate_limit",
                                            "seconds", "sets")}
        (out / "coupled_stops.json").write_text(json.dumps(
            {"setup": setup, "rows": rows, "all": {"model": tot0, "model_push": tot1},
             "single_turn": {"model": one0, "model_push": one1}, "certification_scope": scope,
             "samples": samples}, indent=2) + "\n")
        lines = ["| failed | k [m/s per rad/s] | judged coupled | held | travel/model p50 / max (under) | "
                 "travel/(model+push) p50 / max (under) |", "|---|---|---|---|---|---|"]
        for r in rows:
            m0, m1 = r["model"], r["model_push"]
            if not m0["n"]:
                lines.append(f"| {', '.join(map(str, r['failed']))} | {r['k_mps_per_radps']:.3f} | 0/{r['draws']} | - | - | - |")
                continue
            lines.append(f"| {', '.join(map(str, r['failed']))} | {r['k_mps_per_radps']:.3f} | {m0['n']}/{r['draws']} "
                         f"| {r['held']} | {m0['p50']:.2f} / {m0['max']:.2f} ({m0['under']}) "
                         f"| {m1['p50']:.2f} / {m1['max']:.2f} ({m1['under']}) |")
        if scope:
            lines += ["", "| off | sets with stop models | with a coupled-turn direction | certifiable now | with the push |",
                      "|---|---|---|---|---|"]
            lines += [f"| {s['off']} | {s['sets']} | {s['coupled']} | {s['certifiable']} | {s['certifiable_with_push']} |"
                      for s in scope]
        (out / "coupled_stops.md").write_text(f"Setup: {json.dumps(setup)}\n\n" + "\n".join(lines) + "\n")
    return 0


if __name__ == "__main__":
    sys.exit(main())
