"""The HTML report: one self-contained file (inline CSS, figures as base64 PNG, no scripts).

Every string that comes from the study or its results (names, descriptions,
labels, settings, plugin names, error messages, parameter provenance) passes
through :func:`html.escape`; only the fixed markup of this module is not escaped.
"""

from __future__ import annotations

import base64
import datetime as _dt
import html
from typing import Any, Iterable

from .. import __version__
from .figures import FigureBlock
from .results import StudyResults
from .figures import LEADING
from .tables import (HARDWARE_HEAD, SUMMARY_HEAD, SUMMARY_LEGEND_TEXT, ControllerSettings, ScoreTable, SummaryRow,
                     controller_settings, default_sample_rate_text, hardware_rows, parameter_rows, requirement_cell,
                     run_rows, score_legend, shared_requirement, summary_cells, summary_rows)

__all__ = ["render_html"]

_CSS = """
:root { --fg: #1d2125; --muted: #5c6670; --rule: #d5dae0; --best: #e3f4e1; --flag: #fdf0d5; --bad: #b3261e; }
* { box-sizing: border-box; }
body { margin: 0; color: var(--fg); background: #fff; line-height: 1.45;
       font: 15px/1.45 system-ui, -apple-system, "Segoe UI", Roboto, "DejaVu Sans", sans-serif; }
main { max-width: 1480px; margin: 0 auto; padding: 1.2rem 1.4rem 3rem; }
h1 { font-size: 1.7rem; margin: 0.2rem 0 0.3rem; overflow-wrap: break-word; }
h2 { font-size: 1.3rem; margin: 2.2rem 0 0.6rem; padding-bottom: 0.2rem; border-bottom: 2px solid var(--rule); }
h3 { font-size: 1.08rem; margin: 1.6rem 0 0.4rem; }
h4 { font-size: 0.98rem; margin: 1.1rem 0 0.3rem; font-weight: 600; }
p { margin: 0.4rem 0; }
.kicker { color: var(--muted); font-size: 0.9rem; letter-spacing: 0.03em; text-transform: uppercase; margin: 0; }
.desc { max-width: 60rem; white-space: pre-line; }
.muted, .unit { color: var(--muted); }
.unit { font-weight: normal; font-size: 0.85em; white-space: nowrap; }
nav { margin: 0.8rem 0 0; font-size: 0.95rem; }
nav a { margin-right: 1.1rem; }
a { color: #0b57a4; }
.scroll { overflow-x: auto; margin: 0.3rem 0 0.6rem; max-width: 100%; }
table { border-collapse: collapse; font-size: 0.86rem; }
table.scores { font-size: 0.78rem; }
table.scores th, table.scores td { padding: 0.2rem 0.32rem; }
table.scores th.ctrl { min-width: 7rem; max-width: 13rem; }
th, td { padding: 0.22rem 0.45rem; border-bottom: 1px solid var(--rule); vertical-align: top; text-align: left;
         overflow-wrap: normal; word-break: normal; hyphens: manual; }
table.hardware td, table.hardware th { white-space: nowrap; }
table.hardware td:first-child { white-space: normal; min-width: 14em; }
table.controllers td.settings { min-width: 18rem; }
details.all-settings { margin-top: 0.15rem; color: var(--muted); font-size: 0.92em; }
details.all-settings summary { cursor: pointer; }
thead th { border-bottom: 2px solid #9aa5b1; vertical-align: bottom; background: #f6f8fa; }
td.num, th.num { text-align: right; font-variant-numeric: tabular-nums; white-space: nowrap; }
td.missed { color: var(--bad); }
td.num .std { display: block; color: var(--muted); font-size: 0.85em; }
td.best { background: var(--best); font-weight: 700; }
tr.flagged td { background: var(--flag); }
tr.flagged td.best { background: var(--best); }
tr.ref td:first-child { font-style: italic; }
.swatch { display: inline-block; width: 0.8em; height: 0.8em; border-radius: 2px; margin-right: 0.4em;
          vertical-align: -0.05em; border: 1px solid rgba(0,0,0,.25); }
.legend { font-size: 0.88rem; color: var(--muted); max-width: 62rem; }
.grid2 { display: grid; grid-template-columns: minmax(0, 1fr) minmax(0, 1.3fr); gap: 0 2rem; }
@media (max-width: 980px) { .grid2 { grid-template-columns: minmax(0, 1fr); } }
.kv th { white-space: nowrap; font-weight: 600; background: none; }
table.params td:first-child, table.params td:nth-child(3) { white-space: nowrap; }
.wrap { overflow-wrap: normal; }
.failures { border-left: 4px solid var(--bad); background: #fcefee; padding: 0.5rem 1rem 0.7rem; margin: 1rem 0; }
.failures h2 { border: 0; margin-top: 0.4rem; color: var(--bad); }
.failures td.error { font-family: ui-monospace, "DejaVu Sans Mono", monospace; font-size: 0.82rem; }
figure { margin: 1.2rem 0 2rem; }
figure img { display: block; max-width: 100%; height: auto; }
figcaption { font-size: 0.9rem; color: #333; max-width: 68rem; margin-top: 0.3rem; }
.note { color: #7a4f00; font-size: 0.88rem; }
footer { margin-top: 3rem; font-size: 0.82rem; color: var(--muted); border-top: 1px solid var(--rule);
         padding-top: 0.6rem; }
"""


def _e(s: Any) -> str:
    return html.escape(str(s), quote=True)


def _css_color(c: Any) -> str:
    from matplotlib.colors import to_hex

    return to_hex(c)


def _breakable(s: Any) -> str:
    """Escaped text that may break after a path separator (a long path wraps between its parts, never
    inside a word)."""
    return _e(s).replace("/", "/<wbr>")


def _kv_table(rows: Iterable[tuple[str, str]], cls: str = "kv") -> str:
    body = "".join(f"<tr><th>{_e(k)}</th><td class='wrap'>{_breakable(v)}</td></tr>" for k, v in rows)
    return f"<div class='scroll'><table class='{cls}'><tbody>{body}</tbody></table></div>"


def _table(head: list[str], rows: Iterable[Iterable[str]], cls: str = "") -> str:
    """A plain table of escaped text."""
    h = "".join(f"<th>{_e(x)}</th>" for x in head)
    b = "".join("<tr>" + "".join(f"<td class='wrap'>{_e(x)}</td>" for x in r) + "</tr>" for r in rows)
    return f"<div class='scroll'><table class='{cls}'><thead><tr>{h}</tr></thead><tbody>{b}</tbody></table></div>"


def _score_table(t: ScoreTable, colors: dict[str, Any], idx: int) -> str:
    head = ["<th scope='col'>controller</th>",
            "<th class='num' scope='col' title='1 = best among the controllers that meet the requirement; "
            "= marks a tie the seeds do not separate'>rank</th>",
            f"<th scope='col' title='{_e(t.requirement)}'>requirement</th>"]
    for c in t.columns:
        unit = f"<br><span class='unit'>[{_e(c.unit)}]</span>" if c.unit else ""
        # c.html_label is fixed markup of tables.py, not user text.
        head.append(f"<th class='num' scope='col' title='{_e(c.description)}'>{c.html_label}{unit}</th>")
    body = []
    for i, row in enumerate(t.rows):
        label = row["controller"]
        cls = " ".join(x for x in ("ref" if t.is_reference(i) else "", "flagged" if i in t.flagged else "") if x)
        sw = f"<span class='swatch' style='background:{_css_color(colors.get(label, '#999'))}'></span>"
        cells = [f"<th scope='row' class='ctrl' title='{_e(row.get('spec', ''))}'>{sw}{_e(label)}</th>"]
        best_rank = i in t.best.get("gap", ())
        cells.append(f"<td class='num{' best' if best_rank else ''}'>{_e(t.rank_text(i))}</td>")
        text, detail, met = requirement_cell(row)
        detail_html = f"<span class='std'>{_e(detail)}</span>" if detail else ""
        cells.append(f"<td class='{'met' if met else 'missed' if met is not None else ''} wrap'>{_e(text)}"
                     f"{detail_html}</td>")
        for c in t.columns:
            main, std = t.cell(i, c.key)
            mark = t.mark(i, c.key)
            best = i in t.best.get(c.key, ())
            std_html = f"<span class='std'>{_e(std)}</span>" if std else ""
            cells.append(f"<td class='num{' best' if best else ''}'>{_e(main)}{mark}{std_html}</td>")
        body.append(f"<tr class='{cls}' data-controller='{_e(label)}'>{''.join(cells)}</tr>")
    sens = "".join(f" <span class='muted'>· {_e(x)}</span>" for x in (t.sensors, t.requirement and
                                                                      "requirement " + t.requirement, t.seeds_note) if x)
    return (f"<h4 id='scores-{idx}'>{_e(t.title)}{sens}</h4>"
            f"<div class='scroll'><table class='scores' data-case='{_e(t.case)}' data-group='{_e(t.group)}'>"
            f"<thead><tr>{''.join(head)}</tr></thead><tbody>{''.join(body)}</tbody></table></div>")


def _figure(block: FigureBlock, png: tuple[bytes, int, int] | None, number: int) -> str:
    notes = "".join(f"<p class='note'>Note: {_e(n)}</p>" for n in block.notes)
    img = ""
    if png is not None:
        data, w, h = png
        # Shown at half the pixel size (HTML_DPI = 2 x 96): 1 CSS inch per figure inch, sharp on high-DPI screens.
        img = (f"<img src='data:image/png;base64,{base64.b64encode(data).decode('ascii')}' "
               f"width='{round(w / 2)}' height='{round(h / 2)}' alt='{_e(block.title)}'>")
    cap = f"<figcaption><b>Figure {number}.</b> {_e(block.caption)}</figcaption>" if block.caption else ""
    if block.table:
        head, rows = block.table
        cap += _table(head, rows, cls="figure-table")
    kind = block.key.split("-")[0]
    return (f"<figure id='fig-{_e(block.key)}' class='figure kind-{_e(kind)}' data-kind='{_e(kind)}'>"
            f"<h3>Figure {number}: {_e(block.title)}</h3>"
            f"{img}{cap}{notes}</figure>")


def _controllers_table(rows: list[ControllerSettings], colors: dict[str, Any]) -> str:
    """Label, controller and the settings that differ from its defaults; every setting one click away."""
    body = []
    for c in rows:
        sw = f"<span class='swatch' style='background:{_css_color(colors.get(c.label, '#999'))}'></span>"
        more = ("" if c.full == c.changed else
                f"<details class='all-settings'><summary>all {c.n_settings} settings</summary>{_e(c.full)}"
                "</details>")
        body.append(f"<tr data-controller='{_e(c.label)}'><td>{sw}{_e(c.label)}</td><td>{_e(c.name)}</td>"
                    f"<td class='settings'>{_e(c.changed)}{more}</td></tr>")
    return ("<h3>Controllers</h3><p class='legend'>Each entry's settings that differ from its controller's "
            "defaults; every setting, defaults included, one click away.</p><div class='scroll'>"
            "<table class='controllers'><thead><tr><th>label</th><th>controller</th><th>settings</th></tr>"
            f"</thead><tbody>{''.join(body)}</tbody></table></div>")


def _summary(results: StudyResults, tables: list[ScoreTable]) -> str:
    """The opening section (left open for the leading figures): per case and hardware, the best controller."""
    rows: list[SummaryRow] = summary_rows(tables, results)
    out = ["<section id='summary'><h2>Summary</h2>", f"<p>{_e(default_sample_rate_text(results))}</p>"]
    if rows:
        shared = shared_requirement(rows)
        if shared:
            out.append(f"<p class='requirement'><b>Requirement</b> (every run): {_e(shared)}.</p>")
        out.append(f"<p class='legend'>{_e(SUMMARY_LEGEND_TEXT)}</p>")
        head = "".join(f"<th>{_e(h if h != 'hardware' or shared else 'hardware; requirement')}</th>"
                       for h in SUMMARY_HEAD)
        body = "".join("<tr>" + "".join(f"<td class='{'best' if j == 2 and r.winners else 'wrap'}'>{_e(x)}</td>"
                                        for j, x in enumerate(summary_cells(r, shared_requirement=bool(shared))))
                       + "</tr>" for r in rows)
        out.append(f"<div class='scroll'><table class='summary'><thead><tr>{head}</tr></thead>"
                   f"<tbody>{body}</tbody></table></div>")
    elif any(not t.is_reference(i) for t in tables for i in range(len(t.rows))):
        out.append("<p class='note'>No table ranks controllers: every compared row failed or lacks its "
                   "requirement optimum (see the failures).</p>")
    else:
        out.append("<p class='muted'>The study compares no controllers (references only).</p>")
    return "".join(out)


def render_html(results: StudyResults, tables: list[ScoreTable], blocks: list[FigureBlock],
                pngs: dict[str, tuple[bytes, int, int]], colors: dict[str, Any]) -> str:
    """The report as one HTML document.

    Parameters
    ----------
    results : StudyResults
    tables : list of ScoreTable
    blocks : list of FigureBlock
    pngs : dict
        Figure key -> ``(png bytes, width px, height px)``.
    colors : dict
        Controller label -> matplotlib colour (the swatches match the figures).

    Returns
    -------
    str
    """
    name = results.name
    desc = str(results.study.get("description", "")).strip()
    run = results.run
    parts = [f"<!DOCTYPE html><html lang='en'><head><meta charset='utf-8'>"
             f"<meta name='viewport' content='width=device-width, initial-scale=1'>"
             f"<title>{_e(name)} · gustctl study report</title><style>{_CSS}</style></head><body><main>"]
    parts.append(f"<header><p class='kicker'>gustctl study report</p><h1>{_e(name)}</h1>"
                 + (f"<p class='desc'>{_e(desc)}</p>" if desc else "")
                 + f"<p class='muted'>gustctl {_e(run.get('gustctl_version', '?'))} · run {_e(run.get('date', '?'))}"
                 f" · {len(results.rows)} scored rows in {len(tables)} tables"
                 f" · {len(results.failures)} failed</p>")
    nav = ["<a href='#summary'>Summary</a>", "<a href='#run'>Run and parameters</a>",
           "<a href='#scores'>Scores</a>", "<a href='#figures'>Figures</a>"]
    if results.failures:
        nav.insert(0, f"<a href='#failures'>Failures ({len(results.failures)})</a>")
    parts.append(f"<nav>{''.join(nav)}</nav></header>")
    lead = [b for b in blocks if b.key.split("-")[0] in LEADING]
    rest = [b for b in blocks if b not in lead]
    parts.append(_summary(results, tables))
    for n, b in enumerate(lead, 1):
        parts.append(_figure(b, pngs.get(b.key), n))
    parts.append("</section>")

    if results.failures:
        rows = [(f.get("group", ""), f.get("case", ""), f.get("controller", ""), f.get("seed", ""),
                 f.get("failed", ""), f.get("error", "")) for f in results.failures]
        body = "".join("<tr>" + "".join(f"<td class='{'error wrap' if j == 5 else 'wrap'}'>{_e(x)}</td>"
                                        for j, x in enumerate(r)) + "</tr>" for r in rows)
        parts.append("<section id='failures' class='failures'><h2>Failed cases</h2>"
                     "<p>These tasks raised or did not converge; their rows are missing from the score tables "
                     "and figures. The rest of the study completed.</p><div class='scroll'><table>"
                     "<thead><tr><th>group</th><th>case</th><th>controller</th><th>seed</th><th>failed</th>"
                     f"<th>error</th></tr></thead><tbody>{body}</tbody></table></div></section>")

    parts.append("<section id='run'><h2>Run and parameters</h2><div class='grid2'><div>"
                 "<h3>Run</h3>" + _kv_table(run_rows(results)) + "</div><div>")
    preset = results.study.get("preset", run.get("preset", "?"))
    parts.append(f"<h3>Model parameters <span class='muted'>(preset {_e(preset)})</span></h3>"
                 + _table(["parameter", "value", "unit", "provenance"], parameter_rows(results), cls="params"))
    parts.append("</div></div>")
    parts.append(_controllers_table(controller_settings(results), colors))
    hw = hardware_rows(results)
    if hw:
        parts.append("<h3>Hardware</h3><p class='legend'>Every sensor and actuator setting of the compared runs; "
                     f"{_e(default_sample_rate_text(results))}</p>" + _table(HARDWARE_HEAD, hw, cls="hardware"))
    parts.append("</section>")

    parts.append("<section id='scores'><h2>Scores</h2>")
    metric_rows = [(c.html_label, c.unit, c.description) for c in (tables[0].columns if tables else [])]
    parts.append(f"<p class='legend'>{_e(score_legend(tables))} Hover a header for its definition.</p>")
    parts.append("<details><summary class='legend'>Metric definitions</summary><div class='scroll'><table>"
                 "<thead><tr><th>column</th><th>unit</th><th>definition</th></tr></thead><tbody>"
                 + "".join(f"<tr><td>{lab}</td><td>{_e(u)}</td><td>{_e(d)}</td></tr>" for lab, u, d in metric_rows)
                 + "</tbody></table></div></details>")
    group = None
    for i, t in enumerate(tables):
        if t.group != group:
            group = t.group
            parts.append(f"<h3>{_e(group)}</h3>")
        parts.append(_score_table(t, colors, i))
    parts.append("</section>")

    parts.append("<section id='figures'><h2>Figures</h2>")
    if not rest:
        parts.append("<p class='muted'>The study asks for no further figures.</p>" if lead else
                     "<p class='muted'>The study asks for no figures.</p>")
    for n, b in enumerate(rest, len(lead) + 1):
        parts.append(_figure(b, pngs.get(b.key), n))
    parts.append("</section>")
    now = _dt.datetime.now(_dt.timezone.utc).isoformat(timespec="seconds")
    parts.append(f"<footer>Written by gustctl {_e(__version__)} <code>report</code> at {_e(now)} from "
                 f"<code>results.json</code> and the stored trajectories of {_e(results.path.resolve())}; "
                 "nothing was recomputed. Conventions: convective time t* = U t / c; shaded, the gust region "
                 "(t* = 0 to W/c); dashed, the trailing-edge exit (t* = 1 + W/c).</footer>")
    parts.append("</main></body></html>\n")
    return "".join(parts)
