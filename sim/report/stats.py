"""Campaign statistics: counts per monitor setting (and per fault class), Clopper-Pearson bounds,
the worst flights and the command that reproduces each.

Counts are recomputed from ``campaign.csv`` (one row per flight); the figures ``campaign.json``
states are compared with them, and a difference is reported (never silently preferred).
"""

from __future__ import annotations

import shlex
from dataclasses import dataclass, field

from scipy.stats import beta

from .inputs import Campaign, num

CONFIDENCE = 0.95


def clopper_pearson(k: int, n: int, confidence: float = CONFIDENCE) -> tuple[float, float]:
    """Two-sided exact binomial interval of a proportion ``k / n``."""
    if n <= 0:
        return (0.0, 1.0)
    a = 1.0 - confidence
    lo = 0.0 if k == 0 else float(beta.ppf(a / 2, k, n - k + 1))
    hi = 1.0 if k == n else float(beta.ppf(1 - a / 2, k + 1, n - k))
    return lo, hi


def upper_bound(k: int, n: int, confidence: float = CONFIDENCE) -> float:
    """One-sided exact (Clopper-Pearson) upper bound of a proportion ``k / n``."""
    if n <= 0:
        return 1.0
    return 1.0 if k == n else float(beta.ppf(confidence, k + 1, n - k))


@dataclass
class Rate:
    name: str
    k: int
    n: int

    @property
    def p(self) -> float | None:
        return self.k / self.n if self.n else None

    @property
    def interval(self) -> tuple[float, float]:
        return clopper_pearson(self.k, self.n)

    @property
    def upper(self) -> float:
        return upper_bound(self.k, self.n)


@dataclass
class Group:
    """The flights of one monitor setting (and fault class): counts and rates."""

    monitor: bool
    fault_class: str | None
    rows: list
    rates: dict = field(default_factory=dict)
    stated: dict = field(default_factory=dict)      # campaign.json's figures for this group
    mismatches: list = field(default_factory=list)  # (key, stated, recomputed)


def _is_true(v) -> bool:
    return v is True


def group_rates(rows: list) -> dict:
    n = len(rows)
    st = [r for r in rows if r.get("stoppable") is True]
    out = {
        "completed": Rate("completed", sum(_is_true(r.get("completed")) for r in rows), n),
        "triggered": Rate("monitor triggered", sum(_is_true(r.get("triggered")) for r in rows), n),
        "held": Rate("held at rest", sum(_is_true(r.get("held")) for r in rows), n),
        "collided": Rate("collided", sum(_is_true(r.get("collided")) for r in rows), n),
        "keepout_violation": Rate("inside a keep-out", sum((num(r.get("keepout_violation_m")) or 0) > 0 for r in rows), n),
    }
    if any("stoppable" in r for r in rows):
        out["collided_stoppable"] = Rate("collided (stop possible)", sum(_is_true(r.get("collided")) for r in st), len(st))
        out["keepout_violation_stoppable"] = Rate("inside a keep-out (stop possible)",
                                                  sum((num(r.get("keepout_violation_m")) or 0) > 0 for r in st), len(st))
    return out


def campaign_groups(c: Campaign) -> list[Group]:
    """One group per monitor setting, then one per (monitor setting, fault class) when classes are recorded."""
    out = []
    for mon in (True, False):
        rs = [r for r in c.rows if r.get("monitor") is mon]
        if not rs:
            continue
        g = Group(mon, None, rs, group_rates(rs))
        stated = next((e for e in c.summary if e.get("monitor") is mon), None)
        if stated is not None:
            g.stated = stated
            for key, rate in (("runs", None), ("completed", "completed"), ("held", "held"), ("collided", "collided"),
                              ("keepout_violations", "keepout_violation")):
                v = stated.get(key)
                mine = len(rs) if rate is None else g.rates[rate].k
                if isinstance(v, int) and v != mine:
                    g.mismatches.append((key, v, mine))
            for key, rate in (("collided_p95_upper", "collided"), ("keepout_violation_p95_upper", "keepout_violation")):
                v = num(stated.get(key))
                if v is not None and abs(v - g.rates[rate].upper) > 1e-6:
                    g.mismatches.append((key, v, round(g.rates[rate].upper, 6)))
        out.append(g)
        classes = sorted({str(r.get("fault_class")) for r in rs if r.get("fault_class") not in (None, "")})
        for fc in classes:
            sub = [r for r in rs if str(r.get("fault_class")) == fc]
            out.append(Group(mon, fc, sub, group_rates(sub)))
    return out


def stated_without_rows(c: Campaign) -> list[Group]:
    """Groups from campaign.json alone (no campaign.csv): its counts, no per-flight detail."""
    out = []
    for e in c.summary:
        mon = e.get("monitor")
        n = e.get("runs")
        if not isinstance(mon, bool) or not isinstance(n, int):
            continue
        g = Group(mon, None, [], {}, stated=e)
        for key, name in (("completed", "completed"), ("held", "held"), ("collided", "collided"),
                          ("keepout_violations", "keepout_violation")):
            if isinstance(e.get(key), int):
                g.rates[name] = Rate(name.replace("_", " "), e[key], n)
        out.append(g)
    return out


def severity(r: dict) -> tuple:
    """Sort key, worst first: contact, then keep-out depth, then keep-in excess, then clearance."""
    return (not _is_true(r.get("collided")), -(num(r.get("keepout_violation_m")) or 0.0),
            -(num(r.get("keepin_violation_m")) or 0.0), num(r.get("min_clearance_m")) if num(r.get("min_clearance_m")) is not None else 1e9)


def reproduce_command(r: dict, mission_file: str | None) -> tuple[str, bool]:
    """(the ``qpmpc run`` line of a campaign row, recorded?) — the row's ``command`` when it has one."""
    cmd = r.get("command")
    if isinstance(cmd, str) and cmd.strip():
        return cmd, True
    from ..campaign import AFTER_ONSET_S

    parts = ["qpmpc", "run", mission_file or "MISSION.yaml"]
    if r.get("mode"):
        parts += ["--mode", str(r["mode"])]
    thr = r.get("thrusters")
    if thr not in (None, ""):
        parts += ["--fail", ",".join(str(thr).split())]
        if num(r.get("onset_s")) is not None:
            parts += ["--fail-at", f"{num(r['onset_s']):g}"]
        if r.get("kind"):
            parts += ["--fail-kind", str(r["kind"])]
        if r.get("kind") == "scale" and r.get("scale") is not None:
            parts += ["--fail-scale", str(r["scale"])]
    if r.get("monitor") is False:
        parts.append("--no-monitor")
    if r.get("seed") is not None:
        parts += ["--seed", str(r["seed"])]
    if num(r.get("onset_s")) is not None:
        parts += ["--max-time", f"{num(r['onset_s']) + AFTER_ONSET_S:g}"]
    return " ".join(shlex.quote(p) for p in parts), False


def worst_flights(c: Campaign, per_setting: int = 5) -> list[dict]:
    out = []
    for mon in (True, False):
        rs = sorted((r for r in c.rows if r.get("monitor") is mon), key=severity)
        out += rs[:per_setting]
    return out
