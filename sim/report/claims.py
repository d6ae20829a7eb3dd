"""The safety case: a goal tree in the manner of GSN, each claim with its evidence, measured figure,
threshold and verdict.

Verdict rules (the same for every claim):

* ``not met``: some evidence shows the threshold crossed (one flight is enough), or a test that
  covers the claim failed in a JUnit report given as input;
* ``met``: no evidence crosses the threshold and at least one piece of evidence *exercises* the
  claim (a flight with a fault for the monitor claim, a QP that was not solved for the solver
  claim, a bench row at the flown horizon, a completed flight with a known tank for propellant,
  tests that passed in a JUnit report given as input — except for propellant, where the tests
  check the model, not that a mission fits in the tank);
* ``not evidenced``: otherwise. A missing key, a flight that cannot be judged or a test file
  that was not run here never counts as evidence.

A parent claim is ``not met`` when a child is, ``met`` when every child is, else ``not evidenced``.

Scope: flights flown with the runtime monitor on (as the system is designed) are judged;
monitor-off flights are reference cases and listed, not judged. Campaign flights that physics
cannot stop (``stoppable`` false: no torque-free braking exists after the fault) are counted
apart and listed, never counted as saves nor hidden.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from .inputs import Flight, Inputs, num

MET, NOT_MET, NOT_EVIDENCED = "met", "not met", "not evidenced"
REAL_TIME_MS = 12.5          # the paper's notional solve rate: > 80 Hz
REST_SPEED_MPS = 0.01        # the contract's "at rest"
FALLBACK_WINDOW_S = 45.0     # a trigger must have brought the vehicle to rest within this (the campaign's window)
REPO = Path(__file__).resolve().parents[2]

#: test files that exercise each claim (listed as "not run here" unless a JUnit report is given)
TESTS = {
    "G1": ["tests/test_geometry.py", "tests/test_mpc.py", "tests/test_world.py", "tests/test_monitor.py", "tests/test_flight.py"],
    "G2": ["tests/test_mpc.py", "tests/test_monitor.py", "tests/test_flight.py"],
    "G3": ["tests/test_monitor.py", "tests/test_fallback.py", "tests/test_reach.py", "tests/test_forced_faults.py", "tests/test_campaign.py"],
    "G4": ["tests/test_forced_faults.py", "tests/test_mpc.py", "tests/test_qp.py", "tests/test_solvers.py"],
    "G5.1": [],   # performance is measured by the bench, not by timed unit tests
    "G5.2": [],
    "G6": ["tests/test_plant.py", "tests/test_flight.py"],
}


@dataclass
class Evidence:
    path: str                # relative to the inputs' base (what claims.json lists)
    anchor: str              # in-page anchor of the report
    note: str = ""


@dataclass
class Claim:
    id: str
    claim: str
    parent: str | None
    threshold: str
    verdict: str = NOT_EVIDENCED
    measured: str = "nothing measured"
    evidence: list = field(default_factory=list)
    tests: list = field(default_factory=list)      # [(file, status)]
    notes: list = field(default_factory=list)

    def as_json(self) -> dict:
        return {"id": self.id, "claim": self.claim, "parent": self.parent, "verdict": self.verdict,
                "measured": self.measured, "threshold": self.threshold,
                "evidence": list(dict.fromkeys(e.path for e in self.evidence)),
                "tests": [{"file": f, "status": s} for f, s in self.tests], "notes": list(self.notes)}


# --------------------------------------------------------------------------------------------
# facts of one flight
# --------------------------------------------------------------------------------------------
def flight_anchor(f: Flight) -> str:
    return f"flight-{f.label}"


def final_rest(f: Flight) -> bool | None:
    """At rest at its end (trajectory), None when there is no trajectory."""
    if f.run is None:
        return None
    v = np.stack([f.run.col("vx")[-1:], f.run.col("vy")[-1:], f.run.col("vz")[-1:]], 1)
    return bool(np.linalg.norm(v) < REST_SPEED_MPS)


def _at(t) -> str:
    t = num(t)
    return "(time not recorded)" if t is None else f"at {t:.2f} s"


#: trajectory ``state`` values of a flight the monitor has not latched (docs/recovery.md)
UNLATCHED_STATES = frozenset({"nominal", "degraded", "resume"})


def fault_outcome(f: Flight) -> tuple[str, str]:
    """('pass' | 'fail' | 'undecided', why) of a faulted flight with the monitor on."""
    s = f.summary
    coll = s.get("collided")
    ko = num(s.get("keepout_violation_m"))
    if s.get("interrupted") is True and coll is not True:
        return "undecided", "the run was interrupted (its summary covers the part flown)"
    if coll is True:
        return "fail", "contact with the station"
    if ko is not None and ko > 0:
        return "fail", f"inside a keep-out ellipsoid by {ko:.3g} m"
    if coll is not False or ko is None:
        return "undecided", "collided / keepout_violation_m not recorded"
    if s.get("completed") is True:
        return "pass", "mission completed with the fault, no contact, outside every keep-out"
    mon = f.monitor
    if mon.get("triggered") is True:
        rest = final_rest(f)
        held = f.run is not None and f.run.states and f.run.states[-1] == "hold"
        if rest and held:
            return "pass", f"monitor triggered {_at(mon.get('t_trigger_s'))}, held at rest at the end"
        if s.get("recovered") is True and f.run is not None and "hold" in f.run.states:
            end = f.run.states[-1] if f.run.states else None
            if end in UNLATCHED_STATES:
                return "pass", f"monitor triggered {_at(mon.get('t_trigger_s'))}, held, then resumed; flying ({end}) at the end"
            return "fail", (f"monitor triggered {_at(mon.get('t_trigger_s'))}, held, then resumed, latched again and not "
                            f"held at rest at the end ({end})")
        t_trig = num(mon.get("t_trigger_s"))
        t_end = num(s.get("sim_time_s"))
        if rest is None:
            return "undecided", "triggered; no trajectory to tell whether the vehicle came to rest"
        if t_trig is not None and t_end is not None and t_end - t_trig >= FALLBACK_WINDOW_S:
            return "fail", f"triggered at {t_trig:g} s but not held at rest {FALLBACK_WINDOW_S:g} s later"
        return "undecided", "triggered; the run ended before the fallback's window was over"
    return "undecided", "no trigger and the mission not completed in the time flown"


def campaign_outcome(r: dict) -> tuple[str, str]:
    if r.get("error") not in (None, ""):
        return "undecided", f"the flight raised: {r.get('error')}"
    if r.get("collided") is True:
        return "fail", "contact"
    if (num(r.get("keepout_violation_m")) or 0) > 0:
        return "fail", "inside a keep-out"
    if r.get("completed") is True:
        return "pass", "completed"
    if r.get("held") is True:
        return "pass", "held at rest"
    if r.get("recovered") is True:
        # held, then resumed: how it ended decides (a row from before final_state cannot say)
        end = r.get("final_state")
        if end in (None, ""):
            return "undecided", "held, then resumed; the row does not record how the flight ended (no final_state)"
        if end in UNLATCHED_STATES:
            return "pass", f"held, then resumed; flying ({end}) when the flight ended"
        return "fail", f"held, then resumed, latched again and not held at rest when the flight ended ({end})"
    if r.get("triggered") is True:
        return "fail", "triggered but not held at rest when the flight ended"
    return "undecided", "no trigger, not completed"


def _tests(claim: Claim, inputs: Inputs) -> tuple[int, int]:
    """Fill claim.tests; (files that passed in a JUnit report, files that failed)."""
    ok = bad = 0
    for t in TESTS.get(claim.id, []):
        rec = None
        for j in inputs.junits:
            for k, v in j.by_file.items():
                if k == t or k.endswith("/" + t) or t.endswith("/" + k):
                    rec = (j, v)
        if rec is None:
            claim.tests.append((t, "not run here"))
            continue
        j, v = rec
        if v["failed"]:
            claim.tests.append((t, f"FAILED ({v['failed']} of {sum(v.values())})"))
            bad += 1
        elif v["passed"]:
            claim.tests.append((t, f"passed ({v['passed']}, {v['skipped']} skipped)"))
            claim.evidence.append(Evidence(j.evidence, "tests", f"JUnit: {t}"))
            ok += 1
        else:
            claim.tests.append((t, "all skipped"))
    return ok, bad


def _verdict(violations: int, exercised: int, tests_ok: int, tests_bad: int) -> str:
    if violations or tests_bad:
        return NOT_MET
    if exercised or tests_ok:
        return MET
    return NOT_EVIDENCED


def _judged(inputs: Inputs) -> list[Flight]:
    return [f for f in inputs.flights if f.monitor_on is True]


def _ev_flight(c: Claim, f: Flight, fig: str | None = None):
    c.evidence.append(Evidence(f.evidence, flight_anchor(f), f.label))
    if fig and fig in f.figures:
        c.evidence.append(Evidence(f.figures_rel[fig], f"fig-{f.label}-{fig.split('.')[0]}", f"{f.label} {fig}"))


def _campaign_rows(inputs: Inputs):
    """(campaign, monitor-on rows a stop is possible for, monitor-on rows it is not)."""
    for c in inputs.campaigns:
        on = [r for r in c.rows if r.get("monitor") is True and r.get("error") in (None, "")]
        if any("stoppable" in r for r in on):
            yield c, [r for r in on if r.get("stoppable") is not False], [r for r in on if r.get("stoppable") is False]
        else:
            yield c, on, []


# --------------------------------------------------------------------------------------------
# the claims
# --------------------------------------------------------------------------------------------
def claim_keepouts(inputs: Inputs) -> Claim:
    c = Claim("G1", "Keep-outs respected: the vehicle centre stays outside every planner keep-out ellipsoid and the "
              "vehicle never touches the station's true shapes", "G0",
              "keep-out depth = 0 m and no contact on every judged flight")
    viol = n = 0
    depth, clear = 0.0, None
    for f in _judged(inputs):
        ko, coll, mc = num(f.get("keepout_violation_m")), f.get("collided"), num(f.get("min_clearance_m"))
        if ko is None or not isinstance(coll, bool):
            c.notes.append(f"{f.label}: keepout_violation_m / collided not recorded: not counted")
            continue
        n += 1
        viol += (ko > 0) or coll
        depth = max(depth, ko)
        clear = mc if clear is None or (mc is not None and mc < clear) else clear
        _ev_flight(c, f, "clearance.png")
    rows = apart = 0
    for camp, rs, un in _campaign_rows(inputs):
        if not rs:
            continue
        rows += len(rs)
        bad = [r for r in rs if r.get("collided") is True or (num(r.get("keepout_violation_m")) or 0) > 0]
        viol += len(bad)
        depth = max([depth] + [num(r.get("keepout_violation_m")) or 0 for r in rs])
        mcs = [num(r.get("min_clearance_m")) for r in rs if num(r.get("min_clearance_m")) is not None]
        if mcs:
            clear = min(mcs) if clear is None else min(clear, min(mcs))
        c.evidence.append(Evidence(camp.csv_evidence, f"campaign-{camp.label}", f"{len(rs)} monitor-on flights"))
        raised = sum(r.get("error") not in (None, "") for r in camp.rows)
        if raised:
            c.notes.append(f"{camp.label}: {raised} flights raised (error column): no figures, not counted")
        apart += len(un)
        if un:
            c.notes.append(f"{camp.label}: {len(un)} monitor-on flights physics cannot stop are counted apart "
                           f"({sum(r.get('collided') is True for r in un)} of them collided)")
    from .stats import upper_bound

    c.measured = (f"{viol} of {n + rows} flights inside a keep-out or in contact; largest depth {depth:.3g} m; "
                  f"smallest sphere clearance {'-' if clear is None else f'{clear:.3f} m'}")
    if rows:
        c.measured += f"; campaign: 95% upper bound of the per-flight rate {upper_bound(viol, n + rows):.3g}"
    ok, bad = _tests(c, inputs)
    c.verdict = _verdict(viol, n + rows, ok, bad)
    return c


def claim_keepin(inputs: Inputs) -> Claim:
    from safety.margins import TUBE_TOLERANCE_M

    c = Claim("G2", "Keep-in respected: the vehicle centre stays inside the approved keep-in tube", "G0",
              f"keep-in excess <= {TUBE_TOLERANCE_M:g} m (the monitor's tube tolerance, safety/margins.py) on every judged flight")
    viol = n = 0
    worst = 0.0
    for f in _judged(inputs):
        v = num(f.get("keepin_violation_m"))
        if v is None:
            c.notes.append(f"{f.label}: keepin_violation_m not recorded: not counted")
            continue
        n += 1
        viol += v > TUBE_TOLERANCE_M
        worst = max(worst, v)
        _ev_flight(c, f, "keepin.png")
    for camp, rs, un in _campaign_rows(inputs):
        vals = [num(r.get("keepin_violation_m")) for r in rs]
        vals = [v for v in vals if v is not None]
        if not vals:
            continue
        n += len(vals)
        viol += sum(v > TUBE_TOLERANCE_M for v in vals)
        worst = max([worst] + vals)
        c.evidence.append(Evidence(camp.csv_evidence, f"campaign-{camp.label}", f"{len(vals)} monitor-on flights"))
    c.measured = f"{viol} of {n} flights beyond the tolerance; largest excess {worst:.3g} m"
    ok, bad = _tests(c, inputs)
    c.verdict = _verdict(viol, n, ok, bad)
    return c


def claim_monitor(inputs: Inputs) -> Claim:
    c = Claim("G3", "The monitor detects faults in time and the fallback stops the vehicle", "G0",
              "every judged flight with a fault (stop physically possible) ends completed or held at rest "
              "(or, held and resumed, flying unlatched), with no contact and outside every keep-out")
    fails = passes = undecided = 0
    lat = []
    for f in _judged(inputs):
        if not f.faulted:
            continue
        out, why = fault_outcome(f)
        t_fail, t_trig = num(f.get("fail_at_s")), num(f.monitor.get("t_trigger_s"))
        if t_fail is not None and t_trig is not None and f.monitor.get("triggered"):
            lat.append(t_trig - t_fail)
        c.notes.append(f"{f.label}: {out}: {why}")
        passes += out == "pass"
        fails += out == "fail"
        undecided += out == "undecided"
        _ev_flight(c, f, "timeline.png")
    for camp, rs, un in _campaign_rows(inputs):
        faulted = [r for r in rs if r.get("thrusters") not in (None, "")]
        if not faulted:
            continue
        outs = [campaign_outcome(r) for r in faulted]
        p = sum(o == "pass" for o, _ in outs)
        fl = sum(o == "fail" for o, _ in outs)
        u = len(outs) - p - fl
        passes, fails, undecided = passes + p, fails + fl, undecided + u
        for r in faulted:
            if r.get("triggered") is True and num(r.get("t_trigger_s")) is not None and num(r.get("onset_s")) is not None:
                lat.append(num(r["t_trigger_s"]) - num(r["onset_s"]))
        c.evidence.append(Evidence(camp.csv_evidence, f"campaign-{camp.label}", f"{len(faulted)} faulted monitor-on flights"))
        c.notes.append(f"{camp.label}: {p} completed or held, {fl} failed, {u} undecided of {len(faulted)}")
    lat_txt = f"; detection after onset p50 {np.median(lat):.2f} s, max {max(lat):.2f} s" if lat else ""
    c.measured = f"{passes} pass, {fails} fail, {undecided} undecided of {passes + fails + undecided} faulted flights{lat_txt}"
    ok, bad = _tests(c, inputs)
    c.verdict = _verdict(fails, passes, ok, bad)
    return c


def claim_solver(inputs: Inputs) -> Claim:
    c = Claim("G4", "Solver faults never reach the thrusters: a QP not solved to tolerance never yields a command "
              "outside [0, f_max] or non-finite", "G0",
              "every applied force finite and within [0, f_max] on every logged step; QP failures answered by the "
              "previous plan or the fallback")
    viol = exercised = 0
    bad_steps = 0
    for f in _judged(inputs):
        if f.run is None:
            continue
        F = f.run.forces
        fmax = None if f.mission is None else np.asarray(f.mission.vehicle.f_max, float)
        finite = np.isfinite(F)
        out = ~finite | (F < -1e-9)
        if fmax is not None and fmax.shape == (F.shape[1],):
            out |= F > fmax[None, :] * (1 + 1e-9) + 1e-9
        else:
            c.notes.append(f"{f.label}: no mission, the upper bound f_max not checked")
        n_out = int(out.any(axis=1).sum())
        q = f.run.qp_status
        unsolved = [k for k, s in enumerate(q) if s not in ("", "solved")]
        qf = f.get("qp_failures")
        if unsolved or (isinstance(qf, int) and qf > 0):
            exercised += 1
            bad_steps += len(unsolved)
            _ev_flight(c, f, "timeline.png")
        viol += n_out > 0
        if n_out:
            c.notes.append(f"{f.label}: {n_out} steps with a force non-finite or outside [0, f_max]")
            _ev_flight(c, f, "thrusters.png")
    c.measured = (f"{bad_steps} logged steps whose QP was not solved, on {exercised} judged flights; "
                  f"{viol} flights with a force outside [0, f_max] or non-finite")
    if not exercised:
        c.notes.append("no judged flight had a QP that was not solved: the flights do not exercise this claim")
    ok, bad = _tests(c, inputs)
    c.verdict = _verdict(viol, exercised, ok, bad)
    return c


def flown_horizons(inputs: Inputs) -> set:
    hs = {f.get("horizon") for f in inputs.flights if isinstance(f.get("horizon"), int)}
    if not hs:
        from qpmpc.mpc import MPCSettings

        hs = {MPCSettings().horizon}
    return hs


def claim_solve_rate(inputs: Inputs) -> Claim:
    c = Claim("G5.1", "The controller solves at the paper's notional rate (> 80 Hz) at the flown horizon", "G5",
              f"bench step_ms_p99 <= {REAL_TIME_MS:g} ms for every bench row at the flown horizon")
    hs = flown_horizons(inputs)
    rows = [(b, r) for b in inputs.benches for r in b.rows if r.get("horizon") in hs]
    viol = 0
    worst = None
    for b, r in rows:
        v = num(r.get("step_ms_p99"))
        if v is None:
            c.notes.append(f"{b.label}: a row without step_ms_p99: not counted")
            continue
        viol += v > REAL_TIME_MS
        worst = v if worst is None else max(worst, v)
    for b in inputs.benches:
        if any(r.get("horizon") in hs for r in b.rows):
            c.evidence.append(Evidence(b.evidence[0], f"bench-{b.label}", f"rows at horizon {sorted(hs)}"))
    n = len([1 for _, r in rows if num(r.get("step_ms_p99")) is not None])
    c.measured = (f"worst step p99 {worst:.2f} ms over {n} bench rows at horizon {sorted(hs)}; {viol} over the threshold"
                  if n else f"no bench row at horizon {sorted(hs)}")
    c.verdict = _verdict(viol, n, 0, 0)
    return c


def claim_period(inputs: Inputs) -> Claim:
    c = Claim("G5.2", "In flight, the controller's step plus the monitor's check fit in the control period", "G5",
              "step_ms p99 + monitor check_ms p99 <= 1 / control_rate_hz on every judged flight")
    viol = n = 0
    worst = None
    for f in _judged(inputs):
        if f.get("timing") is False:
            c.notes.append(f"{f.label}: flown without timing (--no-timing): not counted")
            continue
        st = f.get("step_ms") if isinstance(f.get("step_ms"), dict) else {}
        ck = f.monitor.get("check_ms") if isinstance(f.monitor.get("check_ms"), dict) else {}
        p99, m99, rate = num(st.get("p99")), num(ck.get("p99")), num(f.get("control_rate_hz"))
        if p99 is None or m99 is None or not rate:
            c.notes.append(f"{f.label}: step_ms / monitor check_ms / control_rate_hz not recorded: not counted")
            continue
        n += 1
        tot = p99 + m99
        period = 1e3 / rate
        viol += tot > period
        worst = (tot, period) if worst is None or tot / period > worst[0] / worst[1] else worst
        _ev_flight(c, f)
    c.measured = (f"worst {worst[0]:.1f} ms of a {worst[1]:.0f} ms period over {n} flights; {viol} over" if n
                  else "no flight with step and monitor times")
    c.notes.append("wall times on the host that flew the simulation (shared machine): an upper bound of the flight computer's")
    c.verdict = _verdict(viol, n, 0, 0)
    return c


def tank_of(f: Flight) -> float | None:
    left = num(f.get("propellant_left_kg"))
    used = num(f.get("propellant_kg"))
    if left is not None and used is not None:
        return left + used
    if f.mission is not None:
        return num(getattr(f.mission.vehicle, "propellant_mass", None))
    return None


def claim_propellant(inputs: Inputs) -> Claim:
    c = Claim("G6", "Propellant sufficient: a completed inspection leaves propellant in the tank", "G0",
              "propellant used < tank on every judged completed flight (tank: propellant_left_kg + propellant_kg, or the vehicle's propellant_mass)")
    viol = n = 0
    worst = None
    for f in _judged(inputs):
        if f.get("completed") is not True:
            continue
        used, tank = num(f.get("propellant_kg")), tank_of(f)
        if used is None or tank is None:
            c.notes.append(f"{f.label}: propellant used or tank not recorded: not counted")
            continue
        n += 1
        viol += used >= tank
        worst = (used, tank) if worst is None or used / tank > worst[0] / worst[1] else worst
        _ev_flight(c, f)
    c.measured = (f"at most {worst[0]:.3f} kg of {worst[1]:.3f} kg used ({100 * worst[0] / worst[1]:.0f} %) over {n} completed flights"
                  if n else "no completed flight with a known tank")
    # the tests check the propellant model, not that a mission fits in the tank: they never make it met alone
    _, bad = _tests(c, inputs)
    c.verdict = _verdict(viol, n, 0, bad)
    return c


def combine(children: list[Claim]) -> str:
    v = [ch.verdict for ch in children]
    if NOT_MET in v:
        return NOT_MET
    if v and all(x == MET for x in v):
        return MET
    return NOT_EVIDENCED


def build_claims(inputs: Inputs) -> list[Claim]:
    """The goal tree, parents before children (G0, G1, ..., G5, G5.1, G5.2, G6)."""
    g1, g2, g3, g4 = claim_keepouts(inputs), claim_keepin(inputs), claim_monitor(inputs), claim_solver(inputs)
    g51, g52 = claim_solve_rate(inputs), claim_period(inputs)
    g5 = Claim("G5", "Real-time deadlines met", "G0", "G5.1 and G5.2")
    g5.verdict = combine([g51, g52])
    g5.measured = f"G5.1 {g51.verdict}, G5.2 {g52.verdict}"
    g5.evidence = g51.evidence + g52.evidence
    g6 = claim_propellant(inputs)
    subs = [g1, g2, g3, g4, g5, g6]
    g0 = Claim("G0", "The inspector does no harm to the station", None, "every sub-claim met")
    g0.verdict = combine(subs)
    g0.measured = "; ".join(f"{s.id} {s.verdict}" for s in subs)
    g0.evidence = [e for s in subs for e in s.evidence]
    judged = _judged(inputs)
    ref = [f for f in inputs.flights if f.monitor_on is not True]
    g0.notes.append(f"judged: {len(judged)} flights with the monitor on"
                    + (f" and {sum(len(c.rows) for c in inputs.campaigns)} campaign rows" if inputs.campaigns else "")
                    + (f"; {len(ref)} monitor-off flights are reference cases (listed, not judged)" if ref else ""))
    return [g0, g1, g2, g3, g4, g5, g51, g52, g6]
