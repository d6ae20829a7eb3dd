"""``campaign.json``: counts per monitor setting and per fault class, with exact upper bounds.

For a count ``k`` of events among ``n`` flights, the bound is the exact one-sided 95%
Clopper-Pearson upper limit of the event's probability: the ``p`` with
``P(X <= k | n, p) = 0.05``, i.e. ``beta.ppf(0.95, k + 1, n - k)`` (1 when ``k = n``; ``None``
when ``n = 0``). With no event in ``n`` flights it is ``1 - 0.05 ** (1 / n)`` (about ``3 / n``:
0.30% at 1000 flights).

The claim populations: a flight physics could not stop at the fault onset
(``stoppable = False``) is counted apart, never hidden and never a save; the bounds named in the
contract (``collided_p95_upper``, ``keepout_violation_p95_upper``) are over the *stoppable*
flights. A flight that raised (``error``) has no outcome: it is counted in ``errors``, kept in
the stoppable population, and counted as an event in every bound (the worst case), so an error
can never make a bound look better.
"""

from __future__ import annotations

CONFIDENCE = 0.95


def cp_upper(k: int, n: int, confidence: float = CONFIDENCE):
    """Exact one-sided Clopper-Pearson upper bound of a probability from ``k`` events in ``n`` trials."""
    if n <= 0:
        return None
    if not 0 <= k <= n:
        raise ValueError(f"k = {k} events is not within 0 .. n = {n}")
    if k == n:
        return 1.0
    from scipy.stats import beta

    return float(beta.ppf(confidence, k + 1, n - k))


def _flag(r, key):
    return bool(r.get(key)) if r.get("error") == "" else False


def _positive(r, key):
    v = r.get(key)
    return r.get("error") == "" and v is not None and v > 0


def group_figures(rows: list[dict]) -> dict:
    """The counts and bounds of one group of rows (a monitor setting, or a class within it)."""
    ok = [r for r in rows if r["error"] == ""]
    err = [r for r in rows if r["error"] != ""]
    st = [r for r in ok if r["stoppable"]]
    un = [r for r in ok if not r["stoppable"]]
    n_all, n_st = len(rows), len(st) + len(err)
    c = {
        "runs": n_all,
        "flown": len(ok),
        "errors": len(err),
        "completed": sum(_flag(r, "completed") for r in rows),
        "held": sum(_flag(r, "held") for r in rows),
        "triggered": sum(_flag(r, "triggered") for r in rows),
        "collided": sum(_flag(r, "collided") for r in rows),
        "keepout_violations": sum(_positive(r, "keepout_violation_m") for r in rows),
        "keepin_violations": sum(_positive(r, "keepin_violation_m") for r in rows),
        "stoppable": len(st),
        "unstoppable": len(un),
        "completed_stoppable": sum(_flag(r, "completed") for r in st),
        "collided_stoppable": sum(_flag(r, "collided") for r in st),
        "keepout_violations_stoppable": sum(_positive(r, "keepout_violation_m") for r in st),
        "keepin_violations_stoppable": sum(_positive(r, "keepin_violation_m") for r in st),
        "collided_unstoppable": sum(_flag(r, "collided") for r in un),
        "keepout_violations_unstoppable": sum(_positive(r, "keepout_violation_m") for r in un),
        "min_clearance_m": min((r["min_clearance_m"] for r in ok), default=None),
    }
    e = len(err)
    # every count's bound; errors count as events (worst case) and belong to the stoppable population
    bounds = {key: cp_upper(c[key] + e, n_all)
              for key in ("completed", "held", "triggered", "collided", "keepout_violations", "keepin_violations")}
    for key in ("collided", "keepout_violations", "keepin_violations"):
        bounds[f"{key}_stoppable"] = cp_upper(c[f"{key}_stoppable"] + e, n_st)
    for key in ("collided", "keepout_violations"):
        bounds[f"{key}_unstoppable"] = cp_upper(c[f"{key}_unstoppable"], len(un))
    c["collided_p95_upper"] = cp_upper(c["collided_stoppable"] + e, n_st)
    c["keepout_violation_p95_upper"] = cp_upper(c["keepout_violations_stoppable"] + e, n_st)
    c["keepin_violation_p95_upper"] = cp_upper(c["keepin_violations_stoppable"] + e, n_st)
    # what a recovery campaign is for: the share of the stoppable draws that finished the route
    c["completed_stoppable_fraction"] = c["completed_stoppable"] / n_st if n_st else None
    c.update(_identification(ok))
    c["p95_upper"] = bounds
    return c


def _identification(ok: list[dict]) -> dict:
    """What the vehicle identified (the IDENTIFICATION columns; every figure ``None`` for rows from
    a campaign that did not record them): ``faulted`` flights (a fault drawn), ``identified``
    (the estimate named exactly the injected fault at some step), the time from the onset to
    that step (p50, p95, max, over the identified), and ``healthy_declared_failed`` (flights in
    which a healthy thruster was named off or on)."""
    import numpy as np

    rec = [r for r in ok if r.get("recovered") is not None]  # (every recorded flight has it True or False)
    if not rec:
        return {"faulted": None, "identified": None, "identified_s_p50": None, "identified_s_p95": None,
                "identified_s_max": None, "healthy_declared_failed": None}
    faulted = [r for r in rec if (r.get("thrusters") or "").strip()]
    ts = np.array([r["fault_identified_s"] for r in faulted if r.get("fault_identified_s") is not None], dtype=float)
    return {"faulted": len(faulted), "identified": int(ts.size),
            "identified_s_p50": float(np.percentile(ts, 50)) if ts.size else None,
            "identified_s_p95": float(np.percentile(ts, 95)) if ts.size else None,
            "identified_s_max": float(ts.max()) if ts.size else None,
            "healthy_declared_failed": sum(bool((r.get("healthy_declared_failed") or "").strip()) for r in rec)}


def summarize(rows: list[dict], *, seed: int, runs: int, interrupted: bool = False,
              recovery: bool = False) -> list[dict]:
    """``campaign.json``: one object per monitor setting flown (monitor on first). ``recovery``:
    the monitor-on flights could resume after a trigger (``--recovery``)."""
    out = []
    for monitor in (True, False):
        rs = [r for r in rows if r["monitor"] == monitor]
        if not rs:
            continue
        g = {"monitor": monitor, "seed": seed, "draws": runs, "confidence": CONFIDENCE,
             "interrupted": interrupted, "recovery": bool(recovery and monitor)}
        g.update(group_figures(rs))
        classes = sorted({r["fault_class"] for r in rs})
        g["by_class"] = {k: group_figures([r for r in rs if r["fault_class"] == k]) for k in classes}
        out.append(g)
    return out


def describe(g: dict) -> str:
    """One line for the terminal."""
    def pct(p):
        return "-" if p is None else f"{100 * p:.3g}%"

    mc = g["min_clearance_m"]
    return (f"monitor {'on ' if g['monitor'] else 'off'}: {g['runs']} flights, completed {g['completed']}, held {g['held']}, "
            f"collided {g['collided']} (of the {g['stoppable']} stoppable: {g['collided_stoppable']}, 95% upper bound "
            f"{pct(g['collided_p95_upper'])}; of the {g['unstoppable']} unstoppable: {g['collided_unstoppable']}), "
            f"keep-out violations {g['keepout_violations']} (stoppable: {g['keepout_violations_stoppable']}, bound "
            f"{pct(g['keepout_violation_p95_upper'])}), keep-in violations {g['keepin_violations']}, errors {g['errors']}, "
            f"min clearance {'-' if mc is None else f'{mc:.3f} m'}"
            + (f", recovery on: completed {g['completed_stoppable']} of the {g['stoppable']} stoppable" if g.get("recovery") else "")
            + (f", identified {g['identified']} of {g['faulted']} faults (p95 {g['identified_s_p95']:.1f} s after the onset), "
               f"healthy thrusters named failed in {g['healthy_declared_failed']}"
               if g.get("faulted") and g.get("identified_s_p95") is not None else ""))


__all__ = ["CONFIDENCE", "cp_upper", "describe", "group_figures", "summarize"]
