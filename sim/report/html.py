"""``index.html``: one self-contained file. PNGs are embedded as base64 ``data:`` URIs, plotly.js is
embedded once (inline), every link is an in-page anchor: the page opens with no network.

The interactive 3-D views are stored as JSON in the page and drawn when their ``<details>`` is
opened (the first flight's is open on load), so that a page of many flights does not start a
WebGL context per flight at once.
"""

from __future__ import annotations

import base64
import html
import json
from pathlib import Path

from ..figures import FIGURES
from .claims import MET, NOT_EVIDENCED, NOT_MET, flight_anchor
from .trace import INFO

_VCLASS = {MET: "met", NOT_MET: "notmet", NOT_EVIDENCED: "noev", INFO: "info"}

CSS = """
body{font-family:system-ui,-apple-system,'Segoe UI',Roboto,sans-serif;margin:0;color:#212529;background:#f8f9fa;line-height:1.4}
header{background:#1b2a41;color:#fff;padding:18px 28px}header h1{margin:0 0 6px 0;font-size:24px}
header .sub{opacity:.85;font-size:13px}
nav{background:#fff;border-bottom:1px solid #dee2e6;padding:8px 28px;font-size:14px;position:sticky;top:0;z-index:5}
nav a{margin-right:16px;color:#1c7ed6;text-decoration:none}
main{padding:8px 28px 40px 28px;max-width:1400px}
section{background:#fff;border:1px solid #dee2e6;border-radius:6px;padding:10px 18px;margin:14px 0}
h2{font-size:19px;border-bottom:1px solid #e9ecef;padding-bottom:4px}h3{font-size:16px;margin:14px 0 6px}
table{border-collapse:collapse;font-size:13px;margin:6px 0}th,td{border:1px solid #dee2e6;padding:3px 7px;text-align:left;vertical-align:top}
th{background:#f1f3f5}code{font-size:12px;background:#f1f3f5;padding:1px 4px;border-radius:3px;word-break:break-all}
.v{display:inline-block;padding:1px 8px;border-radius:10px;font-weight:600;font-size:12px;white-space:nowrap}
.v.met{background:#d3f9d8;color:#2b8a3e}.v.notmet{background:#ffe3e3;color:#c92a2a}.v.noev{background:#fff3bf;color:#8f6b00}.v.info{background:#e7f5ff;color:#1864ab}
.gsn,.gsn ul{list-style:none;padding-left:26px;margin:0}.gsn{padding-left:0}
.gsn li{position:relative;margin:8px 0}
.gsn ul li::before{content:'';position:absolute;left:-16px;top:-8px;border-left:2px solid #adb5bd;border-bottom:2px solid #adb5bd;width:12px;height:26px}
.goal{border:2px solid #495057;border-radius:4px;padding:6px 10px;background:#fff;display:inline-block;max-width:1100px}
.goal.met{border-color:#2b8a3e}.goal.notmet{border-color:#c92a2a}.goal.noev{border-color:#e0b000}
.goal .id{font-weight:700;margin-right:6px}.goal .meta{font-size:12px;color:#495057;margin-top:3px}
.ev{font-size:12px;margin-top:3px}.ev a{margin-right:8px}
.fig{margin:8px 0}.fig img{max-width:100%;border:1px solid #e9ecef}.fig .cap{font-size:12px;color:#495057}
.figs{display:grid;grid-template-columns:repeat(auto-fill,minmax(560px,1fr));gap:10px}
.events li{font-size:14px}.events .t{font-weight:700;font-family:monospace}
details{margin:6px 0}summary{cursor:pointer;color:#1c7ed6}
.note{font-size:12px;color:#495057}.plot3d{width:100%;height:560px}
.top{font-size:15px;margin:6px 0}
"""

JS = """
function qpmpcRender(id){var el=document.getElementById(id);if(!el||el.dataset.done)return;
var spec=JSON.parse(document.getElementById(id+'-data').textContent);
Plotly.newPlot(el,spec.data,spec.layout,{responsive:true,displaylogo:false});el.dataset.done='1';}
document.querySelectorAll('details.view3d').forEach(function(d){
d.addEventListener('toggle',function(){if(d.open)qpmpcRender(d.dataset.plot);});
if(d.open)qpmpcRender(d.dataset.plot);});
"""


def e(x) -> str:
    return html.escape("" if x is None else str(x), quote=True)


def badge(v: str) -> str:
    return f'<span class="v {_VCLASS.get(v, "info")}">{e(v)}</span>'


def _img(path: Path, alt: str, ident: str) -> str:
    data = base64.b64encode(Path(path).read_bytes()).decode("ascii")
    return f'<img id="{e(ident)}" alt="{e(alt)}" src="data:image/png;base64,{data}">'


def _ev_links(evidence) -> str:
    seen, parts = set(), []
    for ev in evidence:
        if (ev.path, ev.anchor) in seen:
            continue
        seen.add((ev.path, ev.anchor))
        parts.append(f'<a href="#{e(ev.anchor)}" title="{e(ev.note)}"><code>{e(ev.path)}</code></a>')
    return " ".join(parts) if parts else "<em>none</em>"


def _claim_node(c, children, by_parent) -> str:
    kids = by_parent.get(c.id, [])
    tests = ""
    if c.tests:
        tests = '<div class="ev">tests: ' + ", ".join(f"<code>{e(f)}</code> ({e(s)})" for f, s in c.tests) + "</div>"
    notes = ""
    if c.notes:
        notes = "<details><summary>notes</summary><ul>" + "".join(f'<li class="note">{e(n)}</li>' for n in c.notes) + "</ul></details>"
    inner = "".join(_claim_node(k, children, by_parent) for k in kids)
    return (f'<li id="claim-{e(c.id)}"><div class="goal {_VCLASS[c.verdict]}"><span class="id">{e(c.id)}</span>{e(c.claim)} '
            f'{badge(c.verdict)}<div class="meta"><b>measured:</b> {e(c.measured)}<br><b>threshold:</b> {e(c.threshold)}</div>'
            f'<div class="ev"><b>evidence:</b> {_ev_links(c.evidence)}</div>{tests}{notes}</div>'
            + (f"<ul>{inner}</ul>" if inner else "") + "</li>")


def _claims(rep) -> str:
    by_parent = {}
    for c in rep.claims:
        by_parent.setdefault(c.parent, []).append(c)
    roots = by_parent.get(None, [])
    rules = ("<p class='note'>Verdicts: <b>not met</b> when any evidence crosses the threshold (or a covering test failed in "
             "a JUnit report given as input); <b>met</b> when none does and at least one piece of evidence exercises the claim; "
             "otherwise <b>not evidenced</b> (a missing figure, a flight that cannot be judged or a test file not run here "
             "never counts). A parent is met only when every child is. Flights with the monitor off are reference cases, "
             "not judged.</p>")
    return ('<section id="claims"><h2>Claims (goal tree)</h2>' + rules + '<ul class="gsn">'
            + "".join(_claim_node(r, None, by_parent) for r in roots) + "</ul></section>")


def _requirements(rep) -> str:
    rows = []
    for r in rep.requirements:
        rows.append(f"<tr><td>{e(r.id)}</td><td>{e(r.requirement)}</td><td>{e(r.threshold)}</td><td>{e(r.measured)}</td>"
                    f"<td>{badge(r.verdict)}</td><td>{_ev_links(r.evidence)}</td>"
                    f"<td>{_claim_link(r.claim)}</td></tr>")
    return ('<section id="requirements"><h2>Requirements traceability</h2><p class="note">The notional requirements of '
            'Albee et al., IEEE Aerospace 2025, and the Table 1 cases, against what was measured (<b>info</b>: a '
            'comparison with the paper\'s figure, no requirement).</p><table><tr><th>id</th><th>requirement</th>'
            '<th>threshold</th><th>measured</th><th>verdict</th><th>evidence</th><th>claim</th></tr>'
            + "".join(rows) + "</table></section>")


def _claim_link(cid) -> str:
    return f'<a href="#claim-{e(cid)}">{e(cid)}</a>' if cid else ""


def _pct(x) -> str:
    return "-" if x is None else f"{100 * x:.2f} %"


def _campaigns(rep) -> str:
    if not rep.campaigns:
        return '<section id="campaigns"><h2>Campaign statistics</h2><p>No campaign among the inputs.</p></section>'
    out = ['<section id="campaigns"><h2>Campaign statistics</h2><p class="note">Proportions with their exact '
           '(Clopper-Pearson) 95 % interval and one-sided 95 % upper bound, recomputed from campaign.csv.</p>']
    for s in rep.campaigns:
        out.append(f'<h3 id="campaign-{e(s.label)}">{e(s.label)}</h3><div class="ev">evidence: '
                   + " ".join(f"<code>{e(p)}</code>" for p in s.evidence) + f"</div><div class='ev'>command: <code>{e(s.command)}</code></div>")
        keys = list(dict.fromkeys(k for g in s.groups for k in g.rates))
        names = {k: rt.name for g in s.groups for k, rt in g.rates.items()}
        out.append("<p class='note'>Each cell: count / flights, rate, exact 95 % interval, one-sided 95 % upper bound.</p>"
                   "<table><tr><th>monitor</th><th>fault class</th><th>flights</th>" + "".join(f"<th>{e(names[k])}</th>" for k in keys) + "</tr>")
        for g in s.groups:
            cells = []
            for k in keys:
                rt = g.rates.get(k)
                if rt is None:
                    cells.append("<td>-</td>")
                    continue
                lo, hi = rt.interval
                cells.append(f"<td><b>{rt.k} / {rt.n}</b> ({_pct(rt.p)})<br><span class='note'>{_pct(lo)} .. {_pct(hi)}; "
                             f"&le; {_pct(rt.upper)}</span></td>")
            out.append(f"<tr><td>{'on' if g.monitor else 'off'}</td><td>{e(g.fault_class or 'all')}</td>"
                       f"<td>{len(g.rows) or g.stated.get('runs')}</td>{''.join(cells)}</tr>")
        out.append("</table>")
        for g in s.groups:
            for key, stated, mine in g.mismatches:
                out.append(f"<p class='note'><b>campaign.json differs from campaign.csv</b> (monitor {'on' if g.monitor else 'off'}): "
                           f"{e(key)} = {e(stated)} stated, {e(mine)} counted.</p>")
        if s.worst:
            out.append("<h3>Worst flights</h3><p class='note'>Per monitor setting, worst first: contact, then keep-out depth, "
                       "keep-in excess, smallest clearance.</p><table><tr><th>flight</th><th>monitor</th><th>fault</th>"
                       "<th>stop possible</th><th>outcome</th><th>collided</th><th>keep-out depth [m]</th><th>keep-in excess [m]</th>"
                       "<th>min clearance [m]</th><th>reproduce</th></tr>")
            for r, cmd, rec in s.worst:
                fault = f"{r.get('thrusters')} {r.get('kind')} at {r.get('onset_s')} s"
                outc = "completed" if r.get("completed") is True else ("held" if r.get("held") is True else
                                                                      ("triggered" if r.get("triggered") is True else "-"))
                out.append(f"<tr><td>{e(r.get('flight', r.get('index')))}</td><td>{'on' if r.get('monitor') else 'off'}</td>"
                           f"<td>{e(fault)}</td><td>{e(r.get('stoppable', '-'))}</td><td>{e(outc)}</td><td>{e(r.get('collided'))}</td>"
                           f"<td>{e(_g(r.get('keepout_violation_m')))}</td><td>{e(_g(r.get('keepin_violation_m')))}</td>"
                           f"<td>{e(_g(r.get('min_clearance_m')))}</td><td><code>{e(cmd)}</code>{'' if rec else ' <span class=note>(rebuilt from the row)</span>'}</td></tr>")
            out.append("</table>")
    out.append("</section>")
    return "".join(out)


def _g(v, fmt="{:.4g}") -> str:
    if isinstance(v, bool) or v is None:
        return "-" if v is None else str(v)
    if isinstance(v, (int, float)):
        return fmt.format(v)
    return str(v)


def _benches(rep) -> str:
    from .claims import REAL_TIME_MS

    if not rep.inputs.benches:
        return '<section id="bench"><h2>Benchmarks</h2><p>No bench output among the inputs.</p></section>'
    out = ['<section id="bench"><h2>Benchmarks</h2>']
    for b in rep.inputs.benches:
        out.append(f'<h3 id="bench-{e(b.label)}">{e(b.label)}</h3><div class="ev">evidence: '
                   + " ".join(f"<code>{e(p)}</code>" for p in b.evidence) + "</div>")
        if b.rows:
            out.append("<table><tr><th>config</th><th>solver</th><th>N</th><th>keep-outs</th><th>step p50 [ms]</th>"
                       f"<th>step p99 [ms] (&le; {REAL_TIME_MS:g})</th><th>step max [ms]</th><th>solve p50 [ms]</th><th>converged</th><th>steps</th></tr>")
            for r in b.rows:
                p99 = r.get("step_ms_p99")
                cls = "" if not isinstance(p99, (int, float)) else (" style='background:#ffe3e3'" if p99 > REAL_TIME_MS else " style='background:#ebfbee'")
                out.append(f"<tr><td>{e(r.get('config', '-'))}</td><td>{e(r.get('solver'))}</td><td>{e(r.get('horizon'))}</td>"
                           f"<td>{e(r.get('n_keepouts'))}</td><td>{e(_g(r.get('step_ms_p50')))}</td><td{cls}>{e(_g(p99))}</td>"
                           f"<td>{e(_g(r.get('step_ms_max')))}</td><td>{e(_g(r.get('solve_ms_p50')))}</td>"
                           f"<td>{e(_g(r.get('converged')))}</td><td>{e(r.get('steps'))}</td></tr>")
            out.append("</table>")
        if b.solvers:
            keys = ["solver", "class", "problems", "success_rate", "shifted_gm_ms", "p50_ms", "p99_ms", "max_ms", "iters_p50", "warm_start"]
            out.append("<table><tr>" + "".join(f"<th>{k}</th>" for k in keys) + "</tr>")
            for r in b.solvers:
                out.append("<tr>" + "".join(f"<td>{e(_g(r.get(k)))}</td>" for k in keys) + "</tr>")
            out.append("</table>")
    out.append("</section>")
    return "".join(out)


_SUMMARY_KEYS = [("completed", None), ("collided", None), ("inspect_time_s", "{:.1f}"), ("min_clearance_m", "{:.3f}"),
                 ("keepout_violation_m", "{:.3g}"), ("keepin_violation_m", "{:.3g}"), ("lateral_dev_mean_m", "{:.4f}"),
                 ("lateral_dev_max_m", "{:.3f}"), ("speed_max_mps", "{:.3f}"), ("impulse_Ns", "{:.2f}"),
                 ("propellant_kg", "{:.4f}"), ("propellant_left_kg", "{:.4f}"), ("qp_failures", None), ("recovered", None),
                 ("interrupted", None), ("schedule_delay_s", "{:.1f}"), ("horizon", None), ("control_rate_hz", "{:g}")]


def flight_facts(f) -> list[tuple[str, str]]:
    s = f.summary
    out = []
    for k, fmt in _SUMMARY_KEYS:
        if k in s:
            v = s[k]
            out.append((k, _g(v, fmt) if fmt else _g(v)))
    st = s.get("step_ms") if isinstance(s.get("step_ms"), dict) else None
    if st:
        out.append(("step_ms p50 / p99 / max", " / ".join(_g(st.get(k), "{:.2f}") for k in ("p50", "p99", "max"))))
    mon = f.monitor
    if mon:
        out.append(("monitor", "off" if not mon.get("enabled") else (f"triggered at {_g(mon.get('t_trigger_s'), '{:.2f}')} s: {mon.get('reason')}"
                                                                     if mon.get("triggered") else "on, no trigger")))
    fail = s.get("failed_thrusters") or []
    out.append(("fault", f"thrusters {fail} {s.get('fail_kind')} at {_g(s.get('fail_at_s'), '{:.2f}')} s" if fail else "none"))
    if isinstance(s.get("fault_estimate"), dict):
        out.append(("fault_estimate", json.dumps(s["fault_estimate"])))
    return out


def event_sentence(ev) -> str:
    return f"{ev.t:.1f} s: {ev.label}"


def _flights(rep, plot_ids: list) -> str:
    fl = rep.inputs.flights
    if not fl:
        return '<section id="flights"><h2>Flights</h2><p>No flight among the inputs.</p></section>'
    out = ['<section id="flights"><h2>Flights</h2><table><tr><th>flight</th><th>case</th><th>monitor</th><th>fault</th>'
           '<th>completed</th><th>collided</th><th>min clearance [m]</th><th>events</th></tr>']
    for f in fl:
        fail = f.get("failed_thrusters") or []
        t = rep.flight_text[f.label]
        out.append(f"<tr><td><a href='#{flight_anchor(f)}'>{e(f.label)}</a></td><td>{e(f.case or '-')}</td>"
                   f"<td>{'on' if f.monitor_on else 'off'}</td><td>{e(', '.join(map(str, fail)) or '-')}</td>"
                   f"<td>{e(f.get('completed'))}</td><td>{e(f.get('collided'))}</td><td>{e(_g(f.get('min_clearance_m'), '{:.3f}'))}</td>"
                   f"<td>{e('; '.join(event_sentence(x) for x in t.events) or '-')}</td></tr>")
    out.append("</table>")
    first = True
    for f in fl:
        t = rep.flight_text[f.label]
        out.append(f'<h3 id="{flight_anchor(f)}">{e(f.label)}</h3><div class="ev">evidence: <code>{e(f.evidence)}</code>'
                   f"{' (trajectory.csv, events.json beside it)' if f.run is not None else ' (summary only: no trajectory)'}</div>"
                   f"<div class='ev'>command: <code>{e(t.command)}</code>{'' if t.recorded else ' <span class=note>(rebuilt from the summary)</span>'}</div>")
        if t.events:
            out.append("<p><b>Events</b> (the same times as on the state timeline):</p><ul class='events'>"
                       + "".join(f"<li><span class='t'>{x.t:.1f} s</span> {e(x.label)}</li>" for x in t.events) + "</ul>")
        elif f.run is not None:
            out.append("<p>No fault, no monitor event.</p>")
        out.append("<table>" + "".join(f"<tr><th>{e(k)}</th><td>{e(v)}</td></tr>" for k, v in flight_facts(f)) + "</table>")
        if f.figures:
            out.append("<div class='figs'>")
            for name, cap in FIGURES.items():
                if name in f.figures:
                    ident = f"fig-{f.label}-{name.split('.')[0]}"
                    out.append(f"<div class='fig'>{_img(f.figures[name], cap, ident)}<div class='cap'>{e(name)}: {e(cap)} "
                               f"(<code>{e(f.figures_rel.get(name, ''))}</code>)</div></div>")
            out.append("</div>")
        if f.plotly is not None:
            pid = f"plot3d-{f.label}"
            plot_ids.append(pid)
            spec = (f.plotly if isinstance(f.plotly, str) else f.plotly.to_json()).replace("</", "<\\/")
            out.append(f"<details class='view3d' data-plot='{e(pid)}'{' open' if first else ''}><summary>interactive 3-D view "
                       f"(drag to rotate)</summary><div id='{e(pid)}' class='plot3d js-view3d'></div>"
                       f"<script type='application/json' id='{e(pid)}-data'>{spec}</script></details>")
            first = False
    out.append("</section>")
    return "".join(out)


def _tests(rep) -> str:
    if not rep.inputs.junits:
        return ('<section id="tests"><h2>Tests</h2><p>No JUnit report among the inputs: the test files a claim names are '
                '"not run here" and count as no evidence. Pass one as an input (<code>pytest --junitxml=FILE</code>).</p></section>')
    out = ['<section id="tests"><h2>Tests</h2>']
    for j in rep.inputs.junits:
        out.append(f"<div class='ev'>evidence: <code>{e(j.evidence)}</code></div><table><tr><th>test file</th><th>passed</th>"
                   "<th>failed</th><th>skipped</th></tr>" + "".join(
                       f"<tr><td><code>{e(f)}</code></td><td>{v['passed']}</td><td>{v['failed']}</td><td>{v['skipped']}</td></tr>"
                       for f, v in sorted(j.by_file.items())) + "</table>")
    out.append("</section>")
    return "".join(out)


def _provenance(rep) -> str:
    p = rep.provenance
    git = p["git"]
    gtxt = f"{git['commit']}{' (working tree modified)' if git.get('dirty') else ''}" if git.get("commit") else f"not available: {git.get('why')}"
    rows = [("package", f"{p['package']} {p['version']}"), ("git commit", gtxt), ("date (UTC)", p["date_utc"]),
            ("machine", ", ".join(f"{k}={v}" for k, v in p["machine"].items())), ("report command", p["report_command"]),
            ("inputs", ", ".join(p["inputs"])), ("evidence paths relative to", p["inputs_base"])]
    if p.get("bench_machine"):
        rows.append(("bench machine", ", ".join(f"{k}={v}" for k, v in p["bench_machine"].items())))
    out = ['<section id="provenance"><h2>Provenance</h2><table>'
           + "".join(f"<tr><th>{e(k)}</th><td>{e(v) if k != 'report command' else '<code>' + e(v) + '</code>'}</td></tr>" for k, v in rows) + "</table>"]
    out.append("<h3>Mission, station and vehicle files</h3>")
    if p["model_files"]:
        out.append("<table><tr><th>role</th><th>file</th><th>sha256</th></tr>" + "".join(
            f"<tr><td>{e(m['role'])}</td><td><code>{e(m['path'])}</code></td><td><code>{e(m['sha256'])}</code></td></tr>" for m in p["model_files"]) + "</table>")
    else:
        out.append("<p>No mission file known (none recorded by the inputs and no <code>--mission</code>).</p>")
    out.append("<h3>Command lines of the inputs</h3><table><tr><th>input</th><th>command</th></tr>" + "".join(
        f"<tr><td><code>{e(c['input'])}</code></td><td><code>{e(c['command'])}</code>{'' if c['recorded'] else ' <span class=note>(rebuilt)</span>'}</td></tr>"
        for c in p["input_commands"]) + "</table>")
    out.append("<h3>Input files read</h3><table><tr><th>file</th><th>bytes</th><th>sha256</th></tr>" + "".join(
        f"<tr><td><code>{e(m['path'])}</code></td><td>{m['bytes']}</td><td><code>{e(m['sha256'])}</code></td></tr>" for m in p["input_files"]) + "</table>")
    if rep.notes:
        out.append("<h3>Notes</h3><ul>" + "".join(f"<li class='note'>{e(n)}</li>" for n in rep.notes) + "</ul>")
    out.append("</section>")
    return "".join(out)


def render_html(rep) -> str:
    g0 = rep.claims[0]
    plot_ids: list = []
    flights = _flights(rep, plot_ids)
    plotly_js = ""
    if plot_ids:
        from plotly.offline import get_plotlyjs

        plotly_js = "<script>" + get_plotlyjs() + "</script><script>" + JS + "</script>"
    counts = {v: sum(c.verdict == v for c in rep.claims[1:]) for v in (MET, NOT_MET, NOT_EVIDENCED)}
    git = rep.provenance["git"].get("commit") or "no git commit"
    head = (f"<header><h1>qpmpc safety-case report</h1><div class='sub'>{e(rep.provenance['package'])} {e(rep.provenance['version'])}"
            f" · commit {e(git[:12])} · {e(rep.provenance['date_utc'])} · {len(rep.inputs.flights)} flights, "
            f"{len(rep.inputs.campaigns)} campaigns, {len(rep.inputs.benches)} benchmarks</div></header>"
            "<nav><a href='#claims'>Claims</a><a href='#requirements'>Requirements</a><a href='#campaigns'>Campaigns</a>"
            "<a href='#bench'>Benchmarks</a><a href='#flights'>Flights</a><a href='#tests'>Tests</a>"
            "<a href='#provenance'>Provenance</a></nav>")
    top = (f"<p class='top'><b>{e(g0.id)} {e(g0.claim)}:</b> {badge(g0.verdict)} — sub-claims: {counts[MET]} met, "
           f"{counts[NOT_MET]} not met, {counts[NOT_EVIDENCED]} not evidenced.</p>")
    body = "<main>" + top + _claims(rep) + _requirements(rep) + _campaigns(rep) + _benches(rep) + flights + _tests(rep) + _provenance(rep) + "</main>"
    return ("<!DOCTYPE html><html lang='en'><head><meta charset='utf-8'><title>qpmpc safety-case report</title>"
            f"<meta name='viewport' content='width=device-width, initial-scale=1'><style>{CSS}</style></head><body>"
            + head + body + plotly_js + "</body></html>")
