"""One self-contained HTML page: figures as base64 PNG, tables, claims and verdicts."""

from __future__ import annotations

import base64
import html
import json

from ..io import atomic_path

CSS = """
body{font-family:sans-serif;max-width:1150px;margin:1em auto;color:#222}
h1{font-size:1.5em} h2{border-bottom:1px solid #ccc;padding-bottom:.2em;margin-top:2em}
table{border-collapse:collapse;margin:.6em 0;font-size:.85em}
td,th{border:1px solid #bbb;padding:.2em .5em;text-align:left;vertical-align:top}
th{background:#eee} img{max-width:100%;border:1px solid #ddd}
figure{margin:1em 0} figcaption{font-size:.85em;color:#444}
.reproduced{background:#d8f5d0} .differs{background:#fde2c8} .not-run{background:#e4e4e4}
.quick{color:#b00;font-weight:bold} .claim{font-style:italic} pre{white-space:pre-wrap;margin:0}
"""


def _fmt(v):
    if v is None:
        return ""
    if isinstance(v, float):
        return f"{v:.4g}"
    if isinstance(v, (dict, list)):
        return json.dumps(v, default=str, indent=None)[:600]
    return str(v)


def _table(tab) -> str:
    rows = tab["rows"]
    cols = list(rows[0])
    head = "".join(f"<th>{html.escape(c)}</th>" for c in cols)
    body = "".join("<tr>" + "".join(f"<td>{html.escape(_fmt(r[c]))}</td>" for c in cols)
                   + "</tr>" for r in rows)
    return (f"<table class='data'><caption>{html.escape(tab['title'])}</caption><tr>{head}</tr>"
            f"{body}</table>")


def _claims(claims) -> str:
    """The claims' table: each ``ClaimResult`` with its expected, measured and verdict."""
    rows = []
    for c in claims:
        rows.append(
            f"<tr class='{c.verdict}'><td>{html.escape(c.id)}</td>"
            f"<td>{html.escape(c.claim)}</td><td><pre>{html.escape(_fmt(c.expected))}</pre>"
            f"</td><td><pre>{html.escape(_fmt(c.measured))}</pre></td>"
            f"<td><b>{c.verdict}</b>{' (quick)' if c.quick else ''}"
            f"<br>{html.escape(c.reason or '')}</td></tr>")
    return ("<table class='claims'><tr><th>id</th><th>claim</th><th>expected</th>"
            "<th>measured</th><th>verdict</th></tr>" + "".join(rows) + "</table>")


def write_html(path, ids, studies, figure_specs, figures, tables, claims, runs, manifest,
               certified=None):
    parts = ["<!DOCTYPE html><html><head><meta charset='utf-8'>",
             "<title>flexcontact: reproduction of RR-6739 Section 8</title>",
             f"<style>{CSS}</style></head><body>",
             "<h1>Reproduction of RR-6739, Section 8 (flexcontact "
             f"{html.escape(str(manifest['flexcontact_version']))})</h1>"]
    if manifest.get("quick"):
        parts.append("<p class='quick'>QUICK RUN: shortened simulations (--quick); the "
                     "numbers are not the reproduction's.</p>")
    v = manifest["verdicts"]
    parts.append(f"<p>Claims: {v['reproduced']} reproduced, {v['differs']} differ, "
                 f"{v['not-run']} not run.</p>")
    parts.append("<table><tr><th>run</th><th>what</th><th>simulated (s)</th><th>status</th>"
                 "</tr>" + "".join(
                     f"<tr><td>{html.escape(rid)}</td><td>{html.escape(r.spec.label)}</td>"
                     f"<td>{r.config['t_final']:g}{' (quick)' if r.quick else ''}</td>"
                     f"<td>{html.escape(r.status)}</td></tr>" for rid, r in runs.items())
                 + "</table>")
    for sid in ids:
        st = studies[sid]
        parts.append(f"<h2 id='s{sid}'>Section {sid}: {html.escape(st.title)}</h2>")
        parts.append(f"<p class='claim'>The report: {html.escape(st.report_claim)}</p>")
        for num in st.figures:
            if num not in figures:
                parts.append(f"<p>Figure {num}: not drawn (its runs were not simulated).</p>")
                continue
            data = base64.b64encode(figures[num].read_bytes()).decode("ascii")
            cap = figure_specs[num].caption
            parts.append(f"<figure id='fig{num}'><img alt='Figure {num}' "
                         f"src='data:image/png;base64,{data}'><figcaption>Figure {num} (ours): "
                         f"{html.escape(cap)}</figcaption></figure>")
        for num in st.tables:
            if num in tables:
                parts.append(_table(tables[num]))
        parts.append(_claims([c for c in claims if c.section == sid]))
    if certified is not None:
        parts.append("<h2 id='certified'>The certified design beside the report's</h2>")
        parts.append("<p>The claims above are the report's design (its (22)-(24), (34) and "
                     "law switches as written). The same runs under "
                     "<code>design = \"certified\"</code> (V continuous at every switch "
                     "outside the impacts; docs/theory.md): tracking of the tip against its "
                     "desired signal after round 1, V(tau_0) of the floor transitions, the "
                     "impacts and Proposition 2, whose (b) is checked above the "
                     "discretization floor measured with the run at h/2 "
                     "(docs/stability.md).</p>")
        parts.append(_table(certified))
    parts.append("</body></html>")
    with atomic_path(path, ".html") as tmp:
        tmp.write_text("\n".join(parts))
