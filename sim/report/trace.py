"""Requirements traceability: the paper's notional requirements against what was measured.

Albee et al., "Architecting Autonomy for Safe Microgravity Free-Flyer Inspection" (IEEE
Aerospace 2025) state the inspector's notional requirements: velocity and body-rate limits
(per component, the mission's ``limits``), a standoff from the station (no contact, outside the
keep-outs), a solve rate above 80 Hz, propellant within the tank, and the four Table 1 cases
(flyby nominal, linger nominal, flyby with 1 and with 4 thruster failures). Each row here names
its requirement, threshold, the figure measured, the evidence and a verdict under the rules of
:mod:`sim.report.claims` (``info`` marks a comparison with the paper that is no requirement).
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from ..table import PAPER
from .claims import (
    MET,
    NOT_EVIDENCED,
    NOT_MET,
    REAL_TIME_MS,
    Evidence,
    flight_anchor,
    flown_horizons,
    tank_of,
)
from .inputs import Inputs, num

INFO = "info"


@dataclass
class Requirement:
    id: str
    requirement: str
    threshold: str
    measured: str
    verdict: str
    evidence: list = field(default_factory=list)
    claim: str | None = None   # the claim it supports

    def as_json(self) -> dict:
        return {"id": self.id, "requirement": self.requirement, "threshold": self.threshold, "measured": self.measured,
                "verdict": self.verdict, "claim": self.claim, "evidence": list(dict.fromkeys(e.path for e in self.evidence))}


def _limits(f):
    if f.mission is not None:
        return float(f.mission.limits.v_max), float(f.mission.limits.w_max)
    lim = f.get("limits") if isinstance(f.get("limits"), dict) else {}
    return num(lim.get("v_max")), num(lim.get("w_max"))


def _rate_limit(inputs: Inputs, which: str) -> Requirement:
    name = "velocity" if which == "v" else "body rate"
    unit = "m/s" if which == "v" else "rad/s"
    cols = ("vx", "vy", "vz") if which == "v" else ("wx", "wy", "wz")
    viol = n = 0
    worst = None
    ev = []
    unknown = []
    for f in inputs.flights:
        if f.monitor_on is not True:
            continue
        lim = _limits(f)[0 if which == "v" else 1]
        if lim is None:
            unknown.append(f.label)
            continue
        if f.run is not None:
            m = float(np.max(np.abs(np.stack([f.run.col(c) for c in cols], 1))))
        elif which == "v" and num(f.get("speed_max_mps")) is not None and num(f.get("speed_max_mps")) <= lim:
            m = num(f.get("speed_max_mps"))  # the speed bounds every component
        else:
            unknown.append(f.label)
            continue
        n += 1
        viol += m > lim * (1 + 1e-6)
        worst = (m, lim) if worst is None or m / lim > worst[0] / worst[1] else worst
        ev.append(Evidence(f.evidence, flight_anchor(f), f.label))
        if "limits.png" in f.figures_rel:
            ev.append(Evidence(f.figures_rel["limits.png"], f"fig-{f.label}-limits", f"{f.label} limits.png"))
    meas = (f"largest component {worst[0]:.4f} {unit} against {worst[1]:g} {unit} over {n} flights; {viol} over" if n
            else "no flight with the components and the limit")
    if unknown:
        meas += f" (not judged: {', '.join(unknown[:4])}{' ...' if len(unknown) > 4 else ''})"
    return Requirement("R1" if which == "v" else "R2", f"{name} limit, each component (S for velocity, B for body rate)",
                       f"|{which}_i| <= {which}_max of the mission", meas,
                       NOT_MET if viol else (MET if n else NOT_EVIDENCED), ev, "G0")


def build_requirements(inputs: Inputs, claims: list) -> list[Requirement]:
    by = {c.id: c for c in claims}
    out = [_rate_limit(inputs, "v"), _rate_limit(inputs, "w")]
    g1 = by["G1"]
    out.append(Requirement("R3", "standoff: no contact with the true shapes, centre outside every keep-out ellipsoid",
                           g1.threshold, g1.measured, g1.verdict, g1.evidence, "G1"))
    g51 = by["G5.1"]
    out.append(Requirement("R4", "solve rate > 80 Hz (a controller step within 12.5 ms)", g51.threshold, g51.measured,
                           g51.verdict, g51.evidence, "G5.1"))
    g6 = by["G6"]
    out.append(Requirement("R5", "propellant: the inspection within the tank", g6.threshold, g6.measured, g6.verdict, g6.evidence, "G6"))
    out += table_cases(inputs)
    out.append(_identification(inputs))
    return out


def _declared(v) -> list[str]:
    """The thrusters of a ``healthy_declared_failed`` value: a summary's list, or a campaign
    cell (space separated; a single index parses as a number)."""
    if v is None:
        return []
    if isinstance(v, (list, tuple)):
        return [str(j) for j in v]
    return str(v).split()


def _identification(inputs: Inputs) -> Requirement:
    """R7 (issue 12): no healthy thruster named failed by the identification, in any flight
    (nominal or faulted, monitor on or off) or campaign row that records it; and the time from the
    onset to the estimate naming the injected fault. Flights and rows from before the record
    (no ``healthy_declared_failed``) are not judged, and said so."""
    viol, n, ev, bad, times, faulted, unrecorded = 0, 0, [], [], [], 0, 0
    for f in inputs.flights:
        if "healthy_declared_failed" not in f.summary:
            unrecorded += 1
            continue
        n += 1
        named = _declared(f.get("healthy_declared_failed"))
        if named:
            viol += 1
            bad.append(f"{f.label} ({' '.join(named)})")
        if f.get("failed_thrusters"):
            faulted += 1
            t = num(f.get("fault_identified_s"))
            if t is not None:
                times.append(t)
        ev.append(Evidence(f.evidence, flight_anchor(f), f.label))
    for camp in inputs.campaigns:
        rec = [r for r in camp.rows if r.get("recovered") is not None and r.get("error") in (None, "")]
        unrecorded += sum(1 for r in camp.rows if r.get("recovered") is None)
        if not rec:
            continue
        for r in rec:
            n += 1
            named = _declared(r.get("healthy_declared_failed"))
            if named:
                viol += 1
                if len(bad) < 8:
                    bad.append(f"{camp.label} row {r.get('index')} ({' '.join(named)})")
            if r.get("thrusters") not in (None, ""):
                faulted += 1
                t = num(r.get("fault_identified_s"))
                if t is not None:
                    times.append(t)
        ev.append(Evidence(camp.csv_evidence, f"campaign-{camp.label}", f"{len(rec)} flights with the identification record"))
    if n:
        meas = f"{viol} of {n} flights named a healthy thruster off or on"
        if bad:
            meas += ": " + ", ".join(bad) + (" ..." if viol > len(bad) else "")
        if times:
            meas += (f"; the injected fault named exactly in {len(times)} of {faulted} faulted flights, "
                     f"{float(np.percentile(times, 95)):.1f} s after the onset at the 95th percentile "
                     f"(median {float(np.median(times)):.1f} s, max {max(times):.1f} s)")
        elif faulted:
            meas += f"; the injected fault never named exactly in the {faulted} faulted flights"
    else:
        meas = "no flight records what its identification named"
    if unrecorded:
        meas += f" (not judged: {unrecorded} flights or rows from before the record)"
    return Requirement("R7", "identification: no healthy thruster declared failed (issue 12)",
                       "healthy_declared_failed empty on every flight and campaign row that records it", meas,
                       NOT_MET if viol else (MET if n else NOT_EVIDENCED), ev, "G3")


def infer_case(f) -> str | None:
    """The Table 1 case a flight is (``sim.table.CASES``: mode and thrusters stuck off from t = 0, not told), or None.

    Only flights of the reference mission (its name) qualify."""
    from ..table import CASES

    s = f.summary
    if s.get("mission") != "gateway-inspection" or s.get("controller_told") is True:
        return None
    fail = tuple(s.get("failed_thrusters") or ())
    if fail and (num(s.get("fail_at_s")) != 0.0 or (s.get("fail_kind") or "off") != "off"):
        return None
    for name, kw in CASES.items():
        if kw["mode"] == s.get("mode") and tuple(kw.get("fail", ())) == fail:
            return name
    return None


def table_cases(inputs: Inputs) -> list[Requirement]:
    """The paper's Table 1 cases: ours (monitor on, and the monitor-off reference) against the paper's figures."""
    out = []
    cases = {}
    for f in inputs.flights:
        case = f.case.replace("+monitor", "") if f.case else infer_case(f)
        if case:
            cases.setdefault(case, []).append(f)
    for i, (case, paper) in enumerate(PAPER.items()):
        fl = cases.get(case, [])
        on = [f for f in fl if f.monitor_on is True]
        off = [f for f in fl if f.monitor_on is False]
        rid = f"R6.{i + 1}"
        if not fl:
            out.append(Requirement(rid, f"Table 1 case {case}", "flown", "not flown in these inputs", NOT_EVIDENCED))
            continue
        ev = [Evidence(f.evidence, flight_anchor(f), f.label) for f in fl]
        # the requirement: with the monitor on, no contact; nominal and 1-failure cases complete
        must_complete = paper.get("collided") is False
        bad, txt = 0, []
        for f in on:
            coll = f.get("collided")
            comp = f.get("completed")
            txt.append(f"{f.label}: completed {comp}, collided {coll}")
            bad += coll is not False
            if must_complete:
                bad += comp is not True
        verdict = NOT_MET if bad else (MET if on else NOT_EVIDENCED)
        thr = "monitor on: no contact" + (", mission completed" if must_complete else "")
        out.append(Requirement(rid, f"Table 1 case {case}", thr, "; ".join(txt) or "no monitor-on flight", verdict, ev, "G0"))
        # comparisons with the paper's figures (no requirement: shown as info)
        for key, unit in (("lateral_dev_mean_m", "m"), ("impulse_Ns", "N s"), ("inspect_time_s", "s"), ("collided", "")):
            if key not in paper:
                continue
            ours = ", ".join(f"{'monitor on' if f.monitor_on else 'monitor off'} {_fmt(f.get(key))}" for f in on + off)
            out.append(Requirement(f"{rid}.{key}", f"  {case}: {key} against the paper", f"paper {_fmt(paper[key])} {unit}".strip(),
                                   ours or "-", INFO, ev, None))
    return out


def _fmt(v) -> str:
    if isinstance(v, bool):
        return "yes" if v else "no"
    if isinstance(v, float):
        return f"{v:.4g}"
    return "-" if v is None else str(v)


def horizon_text(inputs: Inputs) -> str:
    return ", ".join(map(str, sorted(flown_horizons(inputs))))


__all__ = ["Requirement", "build_requirements", "REAL_TIME_MS", "tank_of"]
