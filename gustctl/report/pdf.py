"""The PDF report, written with matplotlib's PDF backend only (no system libraries).

Pages, in order: the study and its summary (the best controller per case and
hardware), the leading figures (the frontier), the provenance, controllers,
hardware and parameters, failed cases, the score tables (text, so that the numbers
can be searched and extracted), then one page per further figure group, figures
as vector graphics.
Every page carries "page i of n".

Text pages are laid out by :class:`_Flow`, a small cursor-based typesetter on
A4-landscape figures: headings, wrapped paragraphs and tables that break across
pages with their header repeated.
"""

from __future__ import annotations

import datetime as _dt
import textwrap
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Sequence

from .. import __version__
from ..fileio import atomic_path
from .figures import (CAPTION_PITCH, CAPTION_SIZE, LEADING, MARGIN_X, PAGE_SIZE, TITLE_HEIGHT, FigureBlock,
                      caption_lines, mpl_text, text_width)
from .results import StudyResults
from .tables import (HARDWARE_HEAD, SUMMARY_HEAD, SUMMARY_LEGEND_TEXT, ScoreTable, controller_defaults,
                     controller_settings, default_sample_rate_text, hardware_rows, parameter_rows, requirement_cell,
                     run_rows, score_legend, shared_requirement, summary_cells, summary_rows)

__all__ = ["write_pdf"]

_W, _H = PAGE_SIZE
_TOP, _BOTTOM = 0.55, 0.6          # text area margins [in]
_BEST_BG, _FLAG_BG, _HEAD_BG = "#e3f4e1", "#fdf0d5", "#eef1f4"


def _width(s: str, size: float, bold: bool = False) -> float:
    """Approximate width of plain text [in] at ``size`` points."""
    return text_width(s, size, bold)


@dataclass
class _Cell:
    text: str
    sub: str | None = None          # second line (± std)
    bold: bool = False
    bg: str | None = None
    swatch: Any = None


class _Flow:
    """Typesets text pages onto matplotlib figures (units: inches from the top-left)."""

    def __init__(self, header: str, *, title_page: bool = True, start: tuple[Any, float] | None = None) -> None:
        self.header = header
        self.title_page = title_page          # a title page carries no running header
        self.pages: list[Any] = []
        self.y = 0.0
        if start is None:
            self._new_page()
        else:                                 # continue on a page already drawn (a figure's), at y [in]
            self.fig, self.y = start
            self.pages.append(self.fig)

    # -- pages
    def _new_page(self) -> None:
        from matplotlib.figure import Figure

        self.fig = Figure(figsize=PAGE_SIZE)
        self.pages.append(self.fig)
        self.y = _TOP
        if len(self.pages) > 1 or not self.title_page:
            self._text(MARGIN_X, 0.32, self.header, 7.5, color="0.45")

    def need(self, h: float) -> None:
        if self.y + h > _H - _BOTTOM and self.y > _TOP + 0.01:
            self._new_page()

    def _text(self, x: float, y: float, s: str, size: float, **kw) -> None:
        self.fig.text(x / _W, 1 - y / _H, s, fontsize=size, va="baseline", **kw)

    def _rect(self, x: float, y: float, w: float, h: float, color: Any, **kw) -> None:
        from matplotlib.patches import Rectangle

        self.fig.add_artist(Rectangle((x / _W, 1 - (y + h) / _H), w / _W, h / _H, transform=self.fig.transFigure,
                                      facecolor=color, edgecolor=kw.pop("edgecolor", "none"), lw=0.4, **kw))

    def _hline(self, x0: float, x1: float, y: float, lw: float = 0.5, color: str = "0.6") -> None:
        from matplotlib.lines import Line2D

        self.fig.add_artist(Line2D([x0 / _W, x1 / _W], [1 - y / _H] * 2, transform=self.fig.transFigure, lw=lw,
                                   color=color))

    # -- blocks
    def space(self, h: float) -> None:
        self.y += h

    def heading(self, s: str, size: float = 13, keep: float = 0.6) -> None:
        self.need(size / 72 * 1.6 + keep)
        self.y += size / 72 * 1.25
        self._text(MARGIN_X, self.y, mpl_text(s), size, weight="bold")
        self.y += size / 72 * 0.55

    def paragraph(self, s: str, size: float = 9, color: str = "black", indent: float = 0.0) -> None:
        width = _W - 2 * MARGIN_X - indent
        chars = max(20, int(width / (_width("abcdefghij klmnopqrstuvwxyz", size) / 27)))
        for para in str(s).split("\n"):
            for line in textwrap.wrap(para, chars) or [""]:
                self.need(size / 72 * 1.4)
                self.y += size / 72 * 1.4
                self._text(MARGIN_X + indent, self.y, mpl_text(line), size, color=color)
        self.y += size / 72 * 0.4

    def table(self, header: Sequence[_Cell], rows: Sequence[Sequence[_Cell]], *, size: float = 7.5,
              align: Sequence[str] | None = None, max_widths: Sequence[float | None] | None = None,
              caption: str | None = None) -> None:
        """A table; wraps cells of columns with a maximum width; breaks across pages."""
        n = len(header)
        align = list(align or ["left"] * n)
        max_widths = list(max_widths or [None] * n)
        pad = 0.07
        avail = _W - 2 * MARGIN_X
        for _ in range(4):                        # shrink the font until the table fits the page width
            widths = []
            for j in range(n):
                w = max([_width(part, size, True) for part in header[j].text.split("\n")]
                        + [max(_width(r[j].text, size, r[j].bold), _width(r[j].sub or "", size * 0.85))
                           + (0.16 if r[j].swatch is not None else 0.0) for r in rows])
                widths.append(w + 2 * pad)
            if max_widths:
                widths = [min(w, m) if m else w for w, m in zip(widths, max_widths)]
            # No column narrower than its longest word (a cell wraps between words, never inside one).
            words = [max([_width(x, size, True) for x in header[j].text.split()]
                         + [_width(x, size, r[j].bold) for r in rows for x in r[j].text.split()] + [0.0])
                     + 2 * pad + (0.16 if any(r[j].swatch is not None for r in rows) else 0.0) for j in range(n)]
            widths = [max(w, m) for w, m in zip(widths, words)]
            if sum(widths) <= avail or size <= 5.5:
                break
            size = max(5.5, size * avail / sum(widths))
        if sum(widths) > avail:                   # still too wide: take the excess from the wrapping columns
            slack = [max(w - m, 0.0) for w, m in zip(widths, words)]
            excess = sum(widths) - avail
            if sum(slack) > 0:
                widths = [w - excess * sl / sum(slack) if excess < sum(slack) else m
                          for w, sl, m in zip(widths, slack, words)]
        line = size / 72 * 1.3

        def wrap(text: str, w: float, bold: bool) -> list[str]:
            if _width(text, size, bold) <= w - 2 * pad:
                return [text]
            chars = max(8, int((w - 2 * pad) / (_width("abcdefghijklmnopqrstuvwxyz", size, bold) / 26)))
            # At spaces only: never inside a word (the column is at least its longest word wide).
            return textwrap.wrap(text, chars, break_long_words=False, break_on_hyphens=False) or [""]

        head_lines = [h.text.split("\n") for h in header]
        head_h = line * max(len(x) for x in head_lines) + 0.06

        def draw_header() -> None:
            x = MARGIN_X
            self._rect(MARGIN_X, self.y, sum(widths), head_h, _HEAD_BG)
            for j, h in enumerate(header):
                for k, part in enumerate(head_lines[j]):
                    yy = self.y + line * (k + 1) - 0.02
                    xx = x + pad if align[j] == "left" else x + widths[j] - pad
                    self._text(xx, yy, mpl_text(part), size, weight="bold",
                               ha="left" if align[j] == "left" else "right",
                               color="black" if k == 0 else "0.35")
                x += widths[j]
            self.y += head_h
            self._hline(MARGIN_X, MARGIN_X + sum(widths), self.y, lw=0.9, color="0.4")

        self.need(head_h + 2 * line + (0.25 if caption else 0))
        if caption:
            self.y += size / 72 * 1.5
            self._text(MARGIN_X, self.y, mpl_text(caption), size + 1.5, weight="bold")
            self.y += 0.08
        draw_header()
        for r in rows:
            cells = [wrap(c.text, w, c.bold) for c, w in zip(r, widths)]
            n_lines = max(len(c) + (1 if r[j].sub else 0) for j, c in enumerate(cells))
            h = line * n_lines + 0.05
            if self.y + h > _H - _BOTTOM:
                self._new_page()
                draw_header()
            x = MARGIN_X
            for j, c in enumerate(r):
                if c.bg:
                    self._rect(x, self.y, widths[j], h, c.bg)
                xx = x + pad if align[j] == "left" else x + widths[j] - pad
                if c.swatch is not None:
                    self._rect(x + pad, self.y + line - size / 72 * 0.8, 0.1, 0.1, c.swatch, edgecolor="0.3")
                    xx += 0.16
                for k, part in enumerate(cells[j]):
                    self._text(xx, self.y + line * (k + 1) - 0.01, mpl_text(part), size,
                               weight="bold" if c.bold else "normal", ha="left" if align[j] == "left" else "right")
                if c.sub:
                    self._text(xx, self.y + line * (len(cells[j]) + 1) - 0.02, mpl_text(c.sub), size * 0.85,
                               color="0.35", ha="left" if align[j] == "left" else "right")
                x += widths[j]
            self.y += h
            self._hline(MARGIN_X, MARGIN_X + sum(widths), self.y, lw=0.3, color="0.75")
        self.y += 0.12


    def score_table(self, t: ScoreTable, colors: dict[str, Any], size: float = 7.2,
                    min_widths: Sequence[int] | None = None) -> None:
        """A score table in a monospaced font, one text object per line.

        Numbers line up exactly and a table costs a few dozen text objects instead of
        one per cell; best values get a green background and a bold overlay at their
        exact character position.
        """
        header, rows, align = _score_cells(t)
        n = len(header)
        gap = 2
        widths = _column_chars(header, rows)
        if min_widths is not None and len(min_widths) == n:     # the same columns line up across tables
            widths = [max(w, m) for w, m in zip(widths, min_widths)]
        avail = _W - 2 * MARGIN_X - 0.2
        em = _MONO_ADVANCE
        total = sum(widths) + gap * (n - 1)
        size = min(size, avail / (total * em) * 72)
        cw = em * size / 72                       # character width [in]
        line = size / 72 * 1.32
        swatch = 0.16
        x0 = MARGIN_X + swatch
        offsets, pos = [], 0
        for w in widths:
            offsets.append(pos)
            pos += w + gap
        table_w = total * cw + swatch

        def fmt(cells: list[str]) -> str:
            return (" " * gap).join(c.ljust(w) if a == "left" else c.rjust(w)
                                    for c, w, a in zip(cells, widths, align)).rstrip()

        n_head = max(len(h) for h in header)
        head_h = line * n_head + 0.05

        def draw_header() -> None:
            self._rect(MARGIN_X, self.y, table_w, head_h, _HEAD_BG)
            for k in range(n_head):
                cells = [h[k] if k < len(h) else "" for h in header]
                self._text(x0, self.y + line * (k + 1) - 0.02, mpl_text(fmt(cells)), size, family="monospace",
                           weight="bold" if k == 0 else "normal", color="black" if k == 0 else "0.35")
            self.y += head_h
            self._hline(MARGIN_X, MARGIN_X + table_w, self.y, lw=0.9, color="0.4")

        caption = "  ·  ".join(x for x in (t.title, t.sensors, t.seeds_note) if x)
        n_lines = 2 if t.seeded else 1
        row_h = line * n_lines + 0.04
        self.need(0.3 + head_h + min(len(rows), 4) * row_h)
        self.y += 0.2
        self._text(MARGIN_X, self.y, mpl_text(caption), 9, weight="bold")
        self.y += 0.07
        draw_header()
        for i, r in enumerate(rows):
            if self.y + row_h > _H - _BOTTOM:
                self._new_page()
                draw_header()
            if i in t.flagged:
                self._rect(MARGIN_X, self.y, table_w, row_h, _FLAG_BG)
            self._rect(MARGIN_X + 0.03, self.y + line - size / 72 * 0.9, 0.1, 0.1,
                       colors.get(t.rows[i]["controller"], "0.6"), edgecolor="0.3")
            base = self.y + line - 0.015
            plain = []
            for j, c in enumerate(r):
                text = c.text.ljust(widths[j]) if align[j] == "left" else c.text.rjust(widths[j])
                if c.bold:
                    self._rect(x0 + (offsets[j] - 0.4) * cw, self.y, (widths[j] + 0.8) * cw, row_h, _BEST_BG)
                    self._text(x0 + offsets[j] * cw, base, mpl_text(text), size, family="monospace", weight="bold")
                    text = " " * widths[j]
                plain.append(text)
            self._text(x0, base, mpl_text((" " * gap).join(plain).rstrip()), size, family="monospace")
            if t.seeded:
                subs = [(c.sub or "") for c in r]
                self._text(x0, base + line, mpl_text(fmt(subs)), size, family="monospace", color="0.35")
            self.y += row_h
            self._hline(MARGIN_X, MARGIN_X + table_w, self.y, lw=0.3, color="0.75")
        self.y += 0.1


#: Advance width of DejaVu Sans Mono [em] (every glyph, regular and bold).
_MONO_ADVANCE = 0.6021


def _column_chars(header: list[list[str]], rows: list[list[_Cell]]) -> list[int]:
    """Width of each column of a monospaced table [characters]."""
    return [max([len(x) for x in header[j]] + [max(len(r[j].text), len(r[j].sub or "")) for r in rows])
            for j in range(len(header))]


def _score_cells(t: ScoreTable) -> tuple[list[list[str]], list[list[_Cell]], list[str]]:
    """Header lines per column, cells per row, alignment per column of a score table."""
    header = [["controller"], ["rank"], ["requirement"]]
    for c in t.columns:
        header.append([c.text_label, f"[{c.unit}]"] if c.unit else [c.text_label])
    rows = []
    for i, row in enumerate(t.rows):
        text, detail, _ = requirement_cell(row)
        cells = [_Cell(row["controller"]), _Cell(t.rank_text(i), bold=i in t.best.get("gap", ())),
                 _Cell(text, sub=detail or None)]
        for c in t.columns:
            main, std = t.cell(i, c.key)
            mark = t.mark(i, c.key)
            cells.append(_Cell(main + mark, sub=std, bold=i in t.best.get(c.key, ())))
        rows.append(cells)
    align = ["left", "right", "left"] + ["right" for _ in header[3:]]
    return header, rows, align


def _text_pages(results: StudyResults, tables: list[ScoreTable], colors: dict[str, Any], *,
                split: bool = False) -> tuple[list[Any], list[Any]]:
    """The text pages as (summary pages, detail pages).

    With ``split`` the details start on a page of their own (leading figures go
    between); otherwise they follow the summary on its page and the first list holds
    every text page.
    """
    flow = _summary(results, tables)
    lead = flow.pages
    if split:
        flow = _Flow(f"{results.name} · gustctl study report", title_page=False)
    _details(flow, results, tables, colors)
    return (lead, flow.pages) if split else (flow.pages, [])


def _summary(results: StudyResults, tables: list[ScoreTable]) -> "_Flow":
    """The title page: the study and, per case and hardware, the best controller and its margin."""
    name = results.name
    flow = _Flow(f"{name} · gustctl study report")
    flow.y = 0.35
    flow._text(MARGIN_X, flow.y + 0.1, "GUSTCTL STUDY REPORT", 8, color="0.4")
    flow.heading(name, size=18, keep=0.3)
    desc = str(results.study.get("description", "")).strip()
    if desc:
        flow.paragraph(" ".join(desc.split()), size=10)
    flow.heading("Summary", 12)
    flow.paragraph(default_sample_rate_text(results), size=9)
    rows = summary_rows(tables, results)
    if rows:
        shared = shared_requirement(rows)
        if shared:
            flow.paragraph(f"Requirement (every run): {shared}.", size=9)
        flow.paragraph(SUMMARY_LEGEND_TEXT, size=8.5, color="0.25")
        flow.space(0.1)
        head = [h if h != "hardware" or shared else "hardware; requirement" for h in SUMMARY_HEAD]
        flow.table([_Cell(h) for h in head], [[_Cell(x, bold=j == 2) for j, x in
                                               enumerate(summary_cells(r, shared_requirement=bool(shared)))]
                                              for r in rows],
                   size=7, align=["left"] * len(SUMMARY_HEAD), max_widths=[1.5, 1.5, 1.1, 2.0, 2.0, 1.8, 2.1])
    elif any(not t.is_reference(i) for t in tables for i in range(len(t.rows))):
        flow.paragraph("No table ranks controllers: every compared row failed or lacks its requirement optimum "
                       "(see the failures).", size=9, color="#7a4f00")
    else:
        flow.paragraph("The study compares no controllers (references only).", size=9)
    return flow


def _details(flow: "_Flow", results: StudyResults, tables: list[ScoreTable], colors: dict[str, Any]) -> None:
    """Provenance, controllers, hardware, parameters, failures, metrics, then the score tables."""
    flow.heading("Run", 12)
    flow.table([_Cell("what"), _Cell("value")], [[_Cell(k), _Cell(v)] for k, v in run_rows(results)],
               size=8, max_widths=[None, 8.5])
    flow.heading("Controllers", 12)
    entries = controller_settings(results)
    flow.table([_Cell("label"), _Cell("controller"), _Cell("settings that differ from the controller's defaults")],
               [[_Cell(c.label, swatch=colors.get(c.label, "0.6")), _Cell(c.name), _Cell(c.changed)]
                for c in entries], size=8, max_widths=[3.0, 1.5, 6.0])
    defaults = dict(controller_defaults(results))
    if defaults:
        flow.paragraph("Every other setting of an entry is its controller's default:", size=8.5, color="0.25")
        flow.table([_Cell("controller"), _Cell("defaults")], [[_Cell(n), _Cell(d)] for n, d in defaults.items()],
                   size=7.5, max_widths=[1.5, 8.0])
    hw = hardware_rows(results)
    if hw:
        flow.heading("Hardware", 12)
        flow.paragraph("Every sensor and actuator setting of the compared runs. " + default_sample_rate_text(results),
                       size=8.5, color="0.25")
        flow.table([_Cell(h) for h in HARDWARE_HEAD], [[_Cell(x) for x in r] for r in hw], size=8,
                   max_widths=[3.0] + [None] * (len(HARDWARE_HEAD) - 1))
    preset = results.study.get("preset", results.run.get("preset", "?"))
    flow.heading(f"Model parameters (preset {preset})", 12)
    flow.table([_Cell("parameter"), _Cell("value"), _Cell("unit"), _Cell("provenance")],
               [[_Cell(a), _Cell(b), _Cell(c), _Cell(d)] for a, b, c, d in parameter_rows(results)],
               size=8, max_widths=[None, None, None, 6.5])
    if results.failures:
        flow.heading(f"Failed cases ({len(results.failures)})", 12)
        flow.paragraph("These tasks raised or did not converge; their rows are missing from the score tables and "
                       "figures. The rest of the study completed.", size=9)
        flow.table([_Cell(x) for x in ("group", "case", "controller", "seed", "failed", "error")],
                   [[_Cell(str(f.get(k, ""))) for k in ("group", "case", "controller", "seed", "failed", "error")]
                    for f in results.failures], size=7.5, max_widths=[1.3, 2.4, 1.6, 0.5, 1.1, 4.0])
    if tables:
        flow.heading("Metrics", 12)
        flow.table([_Cell("column"), _Cell("unit"), _Cell("definition")],
                   [[_Cell(c.text_label), _Cell(c.unit), _Cell(c.description)] for c in tables[0].columns],
                   size=8, max_widths=[None, None, 7.5])

    flow._new_page()
    flow.heading("Scores", 14, keep=0.3)
    flow.paragraph(score_legend(tables), size=8.5, color="0.25")
    common: dict[tuple, list[int]] = {}
    for t in tables:
        header, rows, _ = _score_cells(t)
        key = tuple(map(tuple, header))
        widths = _column_chars(header, rows)
        common[key] = [max(a, b) for a, b in zip(common.get(key, widths), widths)]
    group = None
    for t in tables:
        if t.group != group:
            group = t.group
            flow.heading(group, 12, keep=1.0)
        flow.score_table(t, colors, min_widths=common[tuple(map(tuple, _score_cells(t)[0]))])


def _figure_page(block: FigureBlock, number: int, header: str) -> list[Any]:
    """The block's figure with page title and caption (and its table, continued on further pages if
    long); a text page when there is no figure."""
    fig = block.figure
    if fig is None:
        from matplotlib.figure import Figure

        fig = Figure(figsize=PAGE_SIZE)
        height = 0.0
    else:
        height = block.content_height
    fig.text(MARGIN_X / _W, 1 - 0.32 / _H, mpl_text(header), fontsize=7.5, color="0.45", va="baseline")
    fig.text(MARGIN_X / _W, 1 - (TITLE_HEIGHT - 0.15) / _H, mpl_text(f"Figure {number}: {block.title}"),
             fontsize=13, weight="bold", va="baseline")
    y = TITLE_HEIGHT + height + 0.2                 # inches from the top: the caption under the drawing
    lines = caption_lines(block)
    for k, (line, color) in enumerate(lines):
        fig.text(MARGIN_X / _W, 1 - (y + CAPTION_PITCH * k) / _H, mpl_text(line), fontsize=CAPTION_SIZE,
                 va="baseline", color=color)
    if not block.table:
        return [fig]
    head, rows = block.table                         # the figure's numbers, under its caption
    flow = _Flow(header, title_page=False, start=(fig, y + CAPTION_PITCH * len(lines) - 0.1))
    flow.table([_Cell(h) for h in head], [[_Cell(str(x)) for x in r] for r in rows], size=7.5)
    return flow.pages


def write_pdf(results: StudyResults, tables: list[ScoreTable], blocks: list[FigureBlock],
              colors: dict[str, Any], path: str | Path) -> int:
    """Write the PDF report to ``path`` (atomically); returns the number of pages.

    Figure pages are vector graphics (matplotlib's PDF backend, TrueType fonts
    embedded so that the text can be extracted).
    """
    from matplotlib.backends.backend_pdf import PdfPages

    path = Path(path)
    header = f"{results.name} · gustctl study report"
    lead = [b for b in blocks if b.key.split("-")[0] in LEADING]
    rest = [b for b in blocks if b not in lead]
    summary, details = _text_pages(results, tables, colors, split=bool(lead))
    pages = (summary + [p for n, b in enumerate(lead, 1) for p in _figure_page(b, n, header)] + details
             + [p for n, b in enumerate(rest, len(lead) + 1) for p in _figure_page(b, n, header)])
    total = len(pages)
    now = _dt.datetime.now(_dt.timezone.utc)
    meta = {"Title": f"{results.name}: gustctl study report", "Creator": f"gustctl {__version__}",
            "Subject": "gust-encounter study: scores against the optimum and figures", "CreationDate": now}
    with atomic_path(path) as tmp, PdfPages(tmp, metadata=meta) as pdf:
        for i, fig in enumerate(pages, 1):
            fig.text(0.5, 0.25 / _H, f"page {i} of {total}", ha="center", fontsize=8, color="0.35")
            pdf.savefig(fig)
    return total
