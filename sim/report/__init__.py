"""``qpmpc report INPUT... --out DIR``: the safety-case report of run, table, campaign and bench outputs.

Writes ``DIR/index.html`` (self-contained: figures embedded, plotly inline, no external link),
``DIR/report.md`` (figures in ``DIR/figures/``), ``DIR/claims.json`` and ``DIR/requirements.json``.
``--markdown-only FILE`` writes the Markdown alone to ``FILE`` (without figure links), e.g.
``docs/results.md`` from committed inputs. See docs/report.md.

Modules: :mod:`.inputs` (reading and checking the inputs), :mod:`.claims` (the goal tree and its
verdict rules), :mod:`.trace` (requirements traceability), :mod:`.stats` (campaign statistics,
Clopper-Pearson bounds, worst flights), :mod:`.provenance`, :mod:`.build` (putting it together),
:mod:`.html` and :mod:`.markdown` (the writers).
"""

from __future__ import annotations

import sys
from pathlib import Path


def add_arguments(p) -> None:
    """Arguments of ``qpmpc report``."""
    p.add_argument("inputs", nargs="+", help="run folders, table / campaign / bench output folders, JUnit .xml files")
    p.add_argument("--out", default=None, help="report folder (index.html, report.md, claims.json)")
    p.add_argument("--mission", default=None,
                   help="mission file of flights that do not record theirs (geometry for the figures, limits, tank)")
    p.add_argument("--markdown-only", default=None, metavar="FILE",
                   help="write only the Markdown report to FILE (no figure links), e.g. docs/results.md")


def main(args) -> int:
    import os
    import time

    from .build import build, write_report

    t0, c0 = time.perf_counter(), os.times()

    if not args.out and not args.markdown_only:
        print("error: (command line): --out: required (or --markdown-only FILE)", file=sys.stderr)
        return 2
    argv = list(sys.argv[2:]) if len(sys.argv) > 2 and sys.argv[1] == "report" else None
    if argv is None:
        argv = list(args.inputs) + (["--out", args.out] if args.out else []) + \
               (["--mission", args.mission] if args.mission else []) + \
               (["--markdown-only", args.markdown_only] if args.markdown_only else [])
    out = Path(args.out) if args.out else None
    try:
        if out is not None:
            out.mkdir(parents=True, exist_ok=True)
    except OSError as exc:
        print(f"error: {out}: (folder): cannot be created: {exc.strerror or exc}", file=sys.stderr)
        return 2
    rep = build(args.inputs, out, mission_file=args.mission, argv=argv, figures=out is not None)  # InputError -> exit 2
    if args.markdown_only:
        from .markdown import render_markdown

        md = Path(args.markdown_only)
        md.parent.mkdir(parents=True, exist_ok=True)
        md.write_text(render_markdown(rep, figure_dir=None), encoding="utf-8")
        print(f"markdown in {md}")
    if out is not None:
        write_report(rep, out)
        size = (out / "index.html").stat().st_size
        c1 = os.times()
        cpu = (c1.user - c0.user) + (c1.system - c0.system) + (c1.children_user - c0.children_user) + \
              (c1.children_system - c0.children_system)
        print(f"report in {out}/ (index.html {size / 1e6:.1f} MB, report.md, claims.json, requirements.json); "
              f"{len(rep.inputs.flights)} flights in {time.perf_counter() - t0:.1f} s ({cpu:.1f} s of CPU)")
    g0 = rep.claims[0]
    print(f"{g0.id} {g0.claim}: {g0.verdict}")
    for c in rep.claims[1:]:
        print(f"  {c.id} {c.verdict}: {c.claim.split(':')[0]} -- {c.measured}")
    return 0
