"""``qpmpc report``: inputs, verdict rules, statistics, provenance and the self-contained outputs.

Synthetic run, campaign and bench folders written by the tests (tests/_report_data.py)."""

from __future__ import annotations

import json
import re
from pathlib import Path

import pytest
from _report_data import (
    DROP,
    MISSION,
    T_FAULT,
    T_HOLD,
    T_TRIGGER,
    campaign_row,
    write_bench,
    write_campaign,
    write_junit,
    write_run,
)

from sim.cli import main as cli
from sim.report.build import build
from sim.report.stats import clopper_pearson, reproduce_command, upper_bound

VERDICTS = {"met", "not met", "not evidenced"}


def _claims(rep):
    return {c.id: c for c in rep.claims}


def _report(tmp_path, *paths, mission=MISSION, out="rep", figures=False):
    return build([str(p) for p in paths], tmp_path / out, mission_file=str(mission) if mission else None, argv=["x"],
                 figures=figures)


@pytest.fixture(scope="module")
def full(tmp_path_factory):
    """A nominal run, a faulted run, a monitor-off run, a campaign, a bench, a JUnit report; the CLI's outputs."""
    tmp_path = tmp_path_factory.mktemp("full")
    runs = tmp_path / "in"
    write_run(runs / "nominal", T=12.0)
    write_run(runs / "faulted", faulted=True, T=30.0)
    write_run(runs / "nomon", monitor=False, T=8.0)
    write_campaign(runs / "camp")
    write_bench(runs / "bench")
    write_junit(runs / "junit.xml")
    out = tmp_path / "rep"
    args = ["report", *(str(runs / n) for n in ("nominal", "faulted", "nomon", "camp", "bench", "junit.xml")),
            "--mission", str(MISSION), "--out", str(out)]
    assert cli(args) == 0
    return runs, out


def test_outputs_and_claims_json(full):
    runs, out = full
    for name in ("index.html", "report.md", "claims.json", "requirements.json"):
        assert (out / name).is_file(), name
    claims = json.loads((out / "claims.json").read_text())
    ids = [c["id"] for c in claims]
    assert ids[0] == "G0" and {"G1", "G2", "G3", "G4", "G5", "G6"} <= set(ids)
    for c in claims:
        assert set(c) >= {"id", "claim", "parent", "verdict", "measured", "threshold", "evidence"}
        assert c["verdict"] in VERDICTS
        assert (c["parent"] is None) == (c["id"] == "G0")
        if c["verdict"] == "met":
            assert c["evidence"], f"{c['id']} is met without evidence"
        for p in c["evidence"]:  # paths relative to the inputs' base (the folder holding them)
            assert (runs / p.split("#")[0]).exists(), p
    by = {c["id"]: c for c in claims}
    assert by["G1"]["verdict"] == "met" and by["G3"]["verdict"] == "met"
    # tests passed in the JUnit report count as evidence, with the report as the path
    assert "junit.xml" in by["G4"]["evidence"] and by["G4"]["verdict"] == "met"
    # the nominal run does not complete: propellant is not evidenced, so the top claim is not met... nor met
    assert by["G6"]["verdict"] == "not evidenced"
    assert by["G0"]["verdict"] == "not evidenced"


def test_html_is_self_contained(full):
    _, out = full
    page = (out / "index.html").read_text()
    assert "<script src" not in page and "<link" not in page
    # the markup outside the scripts (plotly.js's own string literals are no links of the page)
    html = re.sub(r"<script[^>]*>.*?</script>", "", page, flags=re.S)
    assert not re.search(r"<(script|img|link|iframe)[^>]*\s(src|href)=['\"](?!data:|#)", html, re.I)
    hrefs = re.findall(r"<a [^>]*href=['\"]([^'\"]*)", html)
    assert hrefs and all(h.startswith("#") for h in hrefs)
    ids = set(re.findall(r"\sid=['\"]([^'\"]+)", html))
    missing = {h[1:] for h in hrefs} - ids
    assert not missing, f"links to nothing: {sorted(missing)[:5]}"
    imgs = re.findall(r"<img [^>]*src=['\"]data:image/png;base64,", html)
    assert len(imgs) == 2 * 6 + 6   # three runs, six figures each
    assert html.count("class='view3d'") == 3 and "Plotly.newPlot" in page


def test_fault_times_in_text_and_timeline(full):
    _, out = full
    md = (out / "report.md").read_text()
    html = (out / "index.html").read_text()
    for t, what in ((T_FAULT, "fault onset: thruster 3 stuck on"), (T_TRIGGER, "monitor trigger: residual"), (T_HOLD, "hold")):
        assert f"- {t:.1f} s: {what}" in md
        assert f"<span class='t'>{t:.1f} s</span> {what}" in html
    # the timeline figure of that flight is drawn from the same events
    assert (out / "figures" / "faulted" / "timeline.png").is_file()


def test_report_md_links_its_figures(full):
    _, out = full
    md = (out / "report.md").read_text()
    links = re.findall(r"!\[[^\]]*\]\(([^)]+)\)", md)
    assert links and all((out / p).is_file() for p in links)


def test_missing_key_is_not_evidenced_never_met(tmp_path):
    d = write_run(tmp_path / "run", summary_over={"keepout_violation_m": DROP, "keepin_violation_m": DROP})
    c = _claims(_report(tmp_path, d))
    assert c["G1"].verdict == "not evidenced"
    assert c["G2"].verdict == "not evidenced"
    assert any("not recorded" in n for n in c["G1"].notes)


def test_claims_without_evidence(tmp_path):
    c = _claims(_report(tmp_path, write_bench(tmp_path / "bench"), mission=None))
    for cid in ("G1", "G2", "G3", "G4", "G5.2", "G6"):
        assert c[cid].verdict == "not evidenced", cid
        assert all(s == "not run here" for _, s in c[cid].tests)
    assert c["G5.1"].verdict == "met"          # bench at the default horizon 20: p99 8 ms <= 12.5 ms
    assert c["G0"].verdict == "not evidenced"


def test_slow_bench_is_not_met(tmp_path):
    c = _claims(_report(tmp_path, write_bench(tmp_path / "bench", p99=20.0), mission=None))
    assert c["G5.1"].verdict == "not met" and c["G5"].verdict == "not met" and c["G0"].verdict == "not met"


def test_one_collision_in_a_campaign_is_not_met(tmp_path):
    rows = [campaign_row(i, m) for i in range(5) for m in (True, False)]
    rows[4]["collided"] = True                   # flight 2, monitor on
    c = _claims(_report(tmp_path, write_campaign(tmp_path / "camp", rows)))
    assert c["G1"].verdict == "not met" and c["G3"].verdict == "not met" and c["G0"].verdict == "not met"
    assert "1 of 5 flights" in c["G1"].measured


def test_unstoppable_flights_are_counted_apart(tmp_path):
    rows = [campaign_row(i, m) for i in range(5) for m in (True, False)]
    rows[4].update(collided=True, stoppable=False, held=False)
    c = _claims(_report(tmp_path, write_campaign(tmp_path / "camp", rows)))
    assert c["G1"].verdict == "met"
    assert "0 of 4 flights" in c["G1"].measured
    assert any("physics cannot stop" in n and "1 of them collided" in n for n in c["G1"].notes)


def test_keepin_excess_beyond_tolerance_is_not_met(tmp_path):
    d = write_run(tmp_path / "run", summary_over={"keepin_violation_m": 0.25})
    assert _claims(_report(tmp_path, d))["G2"].verdict == "not met"


def test_monitor_off_flights_are_not_judged(tmp_path):
    d = write_run(tmp_path / "run", monitor=False, summary_over={"collided": True, "keepout_violation_m": 0.3})
    c = _claims(_report(tmp_path, d))
    assert c["G1"].verdict == "not evidenced"
    assert any("reference cases" in n for n in c["G0"].notes)


def test_solver_faults_handled_is_met_and_a_bad_force_is_not(tmp_path):
    good = write_run(tmp_path / "good", qp_fail_at=(20, 21))
    c = _claims(_report(tmp_path, good, out="r1"))
    assert c["G4"].verdict == "met" and "2 logged steps" in c["G4"].measured
    bad = write_run(tmp_path / "bad", qp_fail_at=(20,), force_nan_at=(20,))
    c = _claims(_report(tmp_path, bad, out="r2"))
    assert c["G4"].verdict == "not met"


def test_failed_test_in_junit_is_not_met(tmp_path):
    j = write_junit(tmp_path / "j.xml", failing="test_fallback")
    c = _claims(_report(tmp_path, j, mission=None))
    assert c["G3"].verdict == "not met"
    assert any(f == "tests/test_fallback.py" and s.startswith("FAILED") for f, s in c["G3"].tests)
    assert c["G1"].verdict == "met"   # its tests passed


def test_propellant_met_on_a_completed_flight(tmp_path):
    d = write_run(tmp_path / "run", summary_over={"completed": True, "propellant_left_kg": 0.4949})
    c = _claims(_report(tmp_path, d))
    assert c["G6"].verdict == "met" and "of 0.500 kg" in c["G6"].measured
    d2 = write_run(tmp_path / "run2", summary_over={"completed": True, "propellant_kg": 0.5, "propellant_left_kg": 0.0})
    assert _claims(_report(tmp_path, d2, out="r2"))["G6"].verdict == "not met"


def test_faulted_run_without_rest_after_the_window_fails(tmp_path):
    d = write_run(tmp_path / "run", faulted=True, T=60.0)
    csv = (d / "trajectory.csv").read_text().replace(",hold,", ",brake,")
    (d / "trajectory.csv").write_text(csv)
    c = _claims(_report(tmp_path, d))
    assert c["G3"].verdict == "not met"


def test_clopper_pearson():
    n = 200
    assert upper_bound(0, n) == pytest.approx(1 - 0.05 ** (1 / n), rel=1e-9)
    lo, hi = clopper_pearson(0, n)
    assert lo == 0.0 and hi == pytest.approx(1 - 0.025 ** (1 / n), rel=1e-9)
    lo, hi = clopper_pearson(n, n)
    assert hi == 1.0 and lo == pytest.approx(0.025 ** (1 / n), rel=1e-9)
    lo, hi = clopper_pearson(7, 50)
    assert lo < 7 / 50 < hi and upper_bound(7, 50) < hi
    # symmetric: the interval of k / n mirrors that of (n - k) / n
    lo2, hi2 = clopper_pearson(43, 50)
    assert lo == pytest.approx(1 - hi2) and hi == pytest.approx(1 - lo2)


def test_campaign_statistics_and_worst_flights(tmp_path):
    rows = [campaign_row(i, m) for i in range(6) for m in (True, False)]
    rows[3].update(collided=True, min_clearance_m=-0.01)        # flight 1, monitor off
    rows[10]["command"] = "qpmpc run m.yaml --fail 0,2 --seed 11"   # flight 5, monitor on
    c = write_campaign(tmp_path / "camp", rows)
    rep = _report(tmp_path, c)
    sec = rep.campaigns[0]
    on = next(g for g in sec.groups if g.monitor and g.fault_class is None)
    off = next(g for g in sec.groups if not g.monitor and g.fault_class is None)
    assert on.rates["collided"].k == 0 and on.rates["collided"].n == 6
    assert off.rates["collided"].k == 1
    assert not on.mismatches and not off.mismatches
    worst_off = [r for r, _, _ in sec.worst if r["monitor"] is False]
    assert worst_off[0]["flight"] == 1
    cmds = {(r["flight"], r["monitor"]): (cmd, rec) for r, cmd, rec in sec.worst}
    assert cmds[(5, True)] == ("qpmpc run m.yaml --fail 0,2 --seed 11", True)
    cmd, rec = cmds[(1, False)]
    assert not rec and "--fail 0,2" in cmd and "--fail-at 12.5" in cmd and "--no-monitor" in cmd and "--seed 11" in cmd


def test_campaign_json_that_disagrees_is_reported(tmp_path):
    rows = [campaign_row(i, m) for i in range(3) for m in (True, False)]
    stated = [{"monitor": True, "runs": 3, "completed": 0, "held": 3, "collided": 1, "keepout_violations": 0},
              {"monitor": False, "runs": 3, "completed": 0, "held": 0, "collided": 0, "keepout_violations": 0}]
    rep = _report(tmp_path, write_campaign(tmp_path / "camp", rows, stated=stated))
    on = next(g for g in rep.campaigns[0].groups if g.monitor)
    assert ("collided", 1, 0) in on.mismatches


def test_fault_classes_are_grouped(tmp_path):
    rows = [campaign_row(i, m, fault_class="off-1" if i % 2 else "on-2") for i in range(4) for m in (True, False)]
    rep = _report(tmp_path, write_campaign(tmp_path / "camp", rows))
    classes = {(g.monitor, g.fault_class): len(g.rows) for g in rep.campaigns[0].groups}
    assert classes[(True, "off-1")] == 2 and classes[(True, "on-2")] == 2 and classes[(True, None)] == 4


def test_reproduce_command_of_a_row():
    cmd, rec = reproduce_command(campaign_row(3, False, thrusters=7, kind="on", onset_s=20.0), "missions/gateway.yaml")
    assert not rec
    assert cmd == ("qpmpc run missions/gateway.yaml --mode flyby --fail 7 --fail-at 20 --fail-kind on --no-monitor "
                   "--seed 11 --max-time 65")


def test_provenance(full):
    runs, out = full
    md = (out / "report.md").read_text()
    import hashlib

    sha = hashlib.sha256(MISSION.read_bytes()).hexdigest()
    assert sha in md
    assert re.search(r"\| vehicle \| `[^`]*default\.yaml` \| `[0-9a-f]{64}` \|", md)
    assert re.search(r"\| station \| `[^`]*gateway\.yaml` \| `[0-9a-f]{64}` \|", md)
    assert "report command: `qpmpc report" in md
    assert "qpmpc run " in md and "qpmpc bench" in md and "qpmpc campaign" in md
    digest = hashlib.sha256((runs / "nominal" / "summary.json").read_bytes()).hexdigest()
    assert "| `nominal/summary.json` |" in md and digest in md


def test_markdown_only(tmp_path):
    d = write_run(tmp_path / "in" / "run")
    md = tmp_path / "docs" / "results.md"
    assert cli(["report", str(d), "--mission", str(MISSION), "--markdown-only", str(md)]) == 0
    text = md.read_text()
    assert text.startswith("# qpmpc safety-case report") and "Do not edit by hand" in text
    assert "![" not in text
    assert not (tmp_path / "docs" / "index.html").exists()


def test_table_input(tmp_path):
    t = tmp_path / "table"
    t.mkdir()
    rows = []
    for case, coll in (("flyby-nominal", False), ("flyby-nominal+monitor", False), ("flyby-4-failures", True),
                       ("flyby-4-failures+monitor", False)):
        s = json.loads((write_run(tmp_path / "tmp" / case) / "summary.json").read_text())
        s.update(case=case, collided=coll, completed="4-failures" not in case, paper={})
        s["monitor"]["enabled"] = case.endswith("+monitor")
        rows.append(s)
    (t / "table.json").write_text(json.dumps(rows))
    rep = _report(tmp_path, t)
    assert len(rep.inputs.flights) == 4 and all(f.run is None for f in rep.inputs.flights)
    req = {r.id: r for r in rep.requirements}
    assert req["R6.1"].verdict == "met"          # flyby-nominal: completed, no contact
    assert req["R6.4"].verdict == "met"          # 4 failures with the monitor: no contact
    assert req["R6.2"].verdict == "not evidenced"  # linger not flown
    assert all(e.path.startswith("table/table.json#") for e in req["R6.1"].evidence)


def _mk(p, folder, name=None, text=""):
    d = p / folder
    if name is None:
        d.mkdir()
        return d
    if folder:
        d.mkdir()
    (d / name).write_text(text)
    return d if folder else d / name


@pytest.mark.parametrize("setup, field, what", [
    (lambda p: p / "nope", "(input)", "no such folder"),
    (lambda p: _mk(p, "empty"), "(input)", "not a run, table, campaign or bench output"),
    (lambda p: _mk(p, "b", "bench.json", "[{"), "(line 1)", "not valid JSON"),
    (lambda p: _mk(p, "b", "bench.json", '[{"horizon": 20, "solver": "osqp"}]'), "[0].step_ms_p99", "missing"),
    (lambda p: _mk(p, "t", "table.json", '{"case": 1}'), "(top level)", "expected a list"),
    (lambda p: _mk(p, "c", "campaign.csv", "a,b\n1,2\n"), "monitor", "missing column"),
    (lambda p: _mk(p, "", "x.txt", "hi"), "(input)", "not a folder"),
])
def test_invalid_inputs_exit_2(tmp_path, capsys, setup, field, what):
    p = setup(tmp_path)
    assert cli(["report", str(p), "--out", str(tmp_path / "rep")]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert err and all(l.startswith("error: ") for l in err)
    assert any(f": {field}: " in l and what in l for l in err), err
    assert not (tmp_path / "rep" / "index.html").exists()


def test_invalid_run_names_the_file(tmp_path, capsys):
    d = write_run(tmp_path / "run")
    (d / "summary.json").write_text('{"mission": "m"}')
    assert cli(["report", str(d), "--out", str(tmp_path / "rep")]) == 2
    err = capsys.readouterr().err
    assert f"error: {d / 'summary.json'}: completed: missing" in err


def test_out_or_markdown_required(tmp_path, capsys):
    d = write_run(tmp_path / "run")
    assert cli(["report", str(d)]) == 2
    assert "--out" in capsys.readouterr().err


def test_a_folder_of_runs(tmp_path):
    write_run(tmp_path / "runs" / "a")
    write_run(tmp_path / "runs" / "b", faulted=True)
    rep = _report(tmp_path, tmp_path / "runs")
    assert sorted(f.label for f in rep.inputs.flights) == ["a", "b"]
    assert rep.inputs.flights[0].evidence == "a/summary.json"


def test_figures_of_the_run_folder_are_reused(tmp_path):
    from sim.figures import write_flight_figures

    d = write_run(tmp_path / "run")
    write_flight_figures(d, MISSION, interactive=False)
    rep = _report(tmp_path, d, figures=True)
    f = rep.inputs.flights[0]
    assert all(Path(p).parent == d for p in f.figures.values())
    assert f.figures_rel["timeline.png"] == "run/timeline.png"
    assert not (tmp_path / "rep" / "figures" / "run").exists()


def test_triggered_but_not_held_fails_unless_recovered(tmp_path):
    rows = [campaign_row(i, m) for i in range(3) for m in (True, False)]
    rows[0].update(held=False)                     # flight 0, monitor on: triggered, never at rest
    c = _claims(_report(tmp_path, write_campaign(tmp_path / "c1", rows), out="r1"))
    assert c["G3"].verdict == "not met"
    rows[0].update(recovered=True, final_state="nominal")  # ... unless it held, resumed and flew on
    c = _claims(_report(tmp_path, write_campaign(tmp_path / "c2", rows), out="r2"))
    assert c["G3"].verdict == "met"
    # resumed, latched again and still moving at the end (recovery campaign row 270 at dde25dc: the
    # tank ran dry in a resumed flight and it coasted out of the tube): not a pass
    rows[0].update(final_state="brake")
    c = _claims(_report(tmp_path, write_campaign(tmp_path / "c3", rows), out="r3"))
    assert c["G3"].verdict == "not met"
    rows[0].update(final_state=None)  # a row from before final_state cannot tell: undecided, not a pass
    c = _claims(_report(tmp_path, write_campaign(tmp_path / "c4", rows), out="r4"))
    assert any("2 completed or held, 0 failed, 1 undecided of 3" in n for n in c["G3"].notes), c["G3"].notes


def test_run_folders_of_the_table_cases_are_recognised(tmp_path):
    nominal = write_run(tmp_path / "a", summary_over={"completed": True})
    fault_later = write_run(tmp_path / "b", faulted=True)            # thruster 3 stuck on at 5 s: no Table 1 case
    rep = _report(tmp_path, nominal, fault_later)
    req = {r.id: r for r in rep.requirements}
    assert req["R6.1"].verdict == "met" and req["R6.1"].evidence[0].path == "a/summary.json"
    assert all(r.verdict == "not evidenced" for k, r in req.items() if k in ("R6.2", "R6.3", "R6.4"))


def test_table_with_per_case_run_folders(tmp_path):
    t = tmp_path / "table"
    d = write_run(t / "flyby-nominal+monitor", summary_over={"completed": True})
    s = json.loads((d / "summary.json").read_text())
    rows = [dict(s, case="flyby-nominal+monitor", paper={}),
            dict(s, case="flyby-nominal", paper={}, monitor=dict(s["monitor"], enabled=False))]
    (t / "table.json").write_text(json.dumps(rows))
    rep = _report(tmp_path, t)
    by = {f.case: f for f in rep.inputs.flights}
    assert by["flyby-nominal+monitor"].run is not None and by["flyby-nominal+monitor"].evidence == "table/flyby-nominal+monitor/summary.json"
    assert by["flyby-nominal"].run is None and by["flyby-nominal"].evidence == "table/table.json#flyby-nominal"


def test_a_campaign_row_of_a_flight_that_raised_is_read_and_kept_apart(tmp_path):
    # campaign rows of flights that raised carry their error and empty figures (sim/campaign/flights.py)
    from sim.report.inputs import read_campaign_csv

    path = tmp_path / "campaign.csv"
    path.write_text("index,monitor,collided,keepout_violation_m,min_clearance_m,error\n"
                    "0,True,False,0.0,1.07,\n"
                    "1,False,,,,RuntimeError: solver exploded\n", encoding="utf-8")
    problems: list = []
    rows = read_campaign_csv(path, problems)
    assert problems == []
    assert [r["index"] for r in rows] == [0, 1]
    assert rows[1]["error"] == "RuntimeError: solver exploded"
    # a row without an error still needs a real verdict
    path.write_text("index,monitor,collided,keepout_violation_m,min_clearance_m,error\n0,True,,0.0,1.07,\n", encoding="utf-8")
    problems = []
    assert read_campaign_csv(path, problems) == []
    assert [p.format() for p in problems] == [f"error: {path}: collided (row 2): must be True or False"]


def test_a_gzipped_campaign_is_read_as_the_plain_one(tmp_path, capsys):
    # large campaigns are kept as evidence gzipped (docs/evidence/campaign1030/campaign.csv.gz)
    import gzip
    import shutil

    rows = [campaign_row(i, m) for i in range(6) for m in (True, False)]
    rows[3].update(collided=True, min_clearance_m=-0.01)  # flight 1, monitor off
    rows[4].update(collided=True, min_clearance_m=-0.02)  # flight 2, monitor on: G1 not met
    plain = write_campaign(tmp_path / "plain", rows)
    packed = tmp_path / "packed"
    shutil.copytree(plain, packed)
    with open(plain / "campaign.csv", "rb") as f, gzip.open(packed / "campaign.csv.gz", "wb") as g:
        shutil.copyfileobj(f, g)
    (packed / "campaign.csv").unlink()
    a, b = _report(tmp_path, plain, out="ra"), _report(tmp_path, packed, out="rb")
    for x, y in zip(a.campaigns[0].groups, b.campaigns[0].groups):
        assert (x.monitor, x.fault_class) == (y.monitor, y.fault_class)
        assert {k: (r.k, r.n) for k, r in x.rates.items()} == {k: (r.k, r.n) for k, r in y.rates.items()}
        assert not y.mismatches
    assert _claims(b)["G1"].verdict == "not met" and _claims(a)["G1"].measured == _claims(b)["G1"].measured
    # the gzip alone, without campaign.json, is still a campaign folder
    (packed / "campaign.json").unlink()
    assert _claims(_report(tmp_path, packed, out="rc"))["G1"].verdict == "not met"
    # a truncated gzip is an input error naming the file, not a traceback
    data = (packed / "campaign.csv.gz").read_bytes()
    (packed / "campaign.csv.gz").write_bytes(data[: len(data) // 2])
    assert cli(["report", str(packed), "--out", str(tmp_path / "rd")]) == 2
    err = capsys.readouterr().err
    assert "campaign.csv.gz" in err and "gzip" in err and "Traceback" not in err


def test_identification_requirement_counts_a_healthy_thruster_named_failed(tmp_path):
    # R7 (issue 12): judged only where the flight or row records the identification
    old = write_run(tmp_path / "old")  # no healthy_declared_failed: from before the record
    r7 = {r.id: r for r in _report(tmp_path, old, out="r0").requirements}["R7"]
    assert r7.verdict == "not evidenced" and "not judged: 1" in r7.measured
    good = write_run(tmp_path / "good", faulted=True, summary_over={
        "healthy_declared_failed": [], "fault_identified_s": 0.4, "failed_thrusters": [3]})
    r7 = {r.id: r for r in _report(tmp_path, good, out="r1").requirements}["R7"]
    assert r7.verdict == "met" and "0 of 1 flights" in r7.measured and "1 of 1 faulted" in r7.measured
    rows = [campaign_row(i, m) for i in range(3) for m in (True, False)]
    for k, r in enumerate(rows):
        r.update(index=k, recovered=False, healthy_declared_failed="", fault_identified_s="", thrusters="")
    rows[2].update(healthy_declared_failed="5 7", thrusters="3", fault_identified_s=2.5)
    camp = write_campaign(tmp_path / "camp", rows)
    r7 = {r.id: r for r in _report(tmp_path, good, camp, out="r2").requirements}["R7"]
    assert r7.verdict == "not met" and "1 of 7 flights" in r7.measured and "row 2 (5 7)" in r7.measured
    assert "2 of 2 faulted" in r7.measured


def test_a_copy_of_the_mission_elsewhere_is_listed_once(tmp_path):
    # a campaign's setup records the mission where it was flown (another checkout): the same file
    # by content must not add a row to the provenance, or the page depends on the checkout
    import shutil

    from sim.report.inputs import load_inputs
    from sim.report.provenance import build_provenance

    here = Path(__file__).resolve().parents[1] / "missions" / "gateway.yaml"
    elsewhere = tmp_path / "other-checkout" / "gateway.yaml"
    elsewhere.parent.mkdir()
    shutil.copy(here, elsewhere)
    inputs = load_inputs([str(Path(__file__).resolve().parents[1] / "docs" / "evidence" / "bench")])
    prov = build_provenance(inputs, [], [here, elsewhere])
    missions = [m for m in prov["model_files"] if m["role"] == "mission"]
    assert len(missions) == 1
    elsewhere.write_text(elsewhere.read_text() + "\n# changed\n")
    prov = build_provenance(inputs, [], [here, elsewhere])
    assert len([m for m in prov["model_files"] if m["role"] == "mission"]) == 2
