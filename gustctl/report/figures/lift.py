"""Lift figure: the lift coefficient of every controller in every case and sensor set-up.

One panel per score table (:func:`~gustctl.report.tables.score_tables`), so the
figure and the tables show the same runs.
"""

from __future__ import annotations

import textwrap
from typing import Any

import numpy as np

from ...study.spec import truth_text
from ..results import REFERENCES, CaseInfo
from ..tables import score_tables, setting
from .context import FigureContext
from .layout import (FigureBlock, MAX_PANELS, axes_grid, decorate, empty, grid_shape, gust_handles, label, legend_right,
                     mpl_text, new_figure, paged, ref_line, t_end)

__all__ = ["lift", "panel_title"]


def lift(ctx: FigureContext) -> list[FigureBlock]:
    """Lift of every controller, one panel per score table (case and sensor set-up), 12 panels a page."""
    title = "Lift of each controller"
    seen, panels = set(), []
    for t in score_tables(ctx.results):
        ident = (t.case, t.sensors, tuple(r["controller"] for r in t.rows))
        if ident not in seen:
            seen.add(ident)
            panels.append(t)
    if not panels:
        return [empty("lift", title, "the study has no scored rows")]
    from matplotlib.lines import Line2D

    chunks = [panels[i:i + MAX_PANELS] for i in range(0, len(panels), MAX_PANELS)]
    blocks = []
    case_of = {c.case: c for c in ctx.cases}
    for n, chunk in enumerate(chunks):
        rows, cols = grid_shape(len(chunk))
        titles = [panel_title(case_of[t.case], ctx.gust, t, width=128 // cols) for t in chunk]
        lines = max(t.count("\n") + 1 for t in titles)
        height = min((2.5 if rows > 1 else 3.2) * rows + 0.15 * lines + 0.2, 6.4)
        fig, gs = new_figure(height, rows, cols, hspace=0.75 + 0.15 * lines, title_lines=lines, legend=2.3)
        axes = axes_grid(fig, gs, rows, cols).ravel()
        notes: list[str] = []
        handles: dict[str, Any] = {}
        clipped = False
        for ax, t, title_text in zip(axes, chunk, titles):
            c = case_of[t.case]
            trajs, compared = [], []
            for r in t.rows:
                lab = r["controller"]
                tr = ctx.traj(r["trajectories"][0], notes)
                trajs.append(tr)
                if tr is None:
                    continue
                st = ctx.style(lab)
                style = (st.line(lw=1.3, marker="") if lab in REFERENCES else st.line(lw=1.1))
                st.plot_history(ax, tr.t_star, tr.cl, **style)
                handles.setdefault(lab, st.handle(label(lab, 34), lw=style["lw"],
                                                  marker=style["marker"]))
                if lab != "none":
                    compared.append(tr.cl)
            ref_line(ax, ctx.cl_ref)
            if len(compared) > 1:                  # zoom on the controlled runs; the uncontrolled one may clip
                lo = min(float(np.min(v)) for v in compared)
                hi = max(float(np.max(v)) for v in compared)
                pad = 0.12 * max(hi - lo, 0.02)
                full = [tr for tr in trajs if tr is not None]
                if any(np.max(tr.cl) > hi + pad or np.min(tr.cl) < lo - pad for tr in full):
                    clipped = True
                ax.set_ylim(lo - pad, hi + pad)
            r, col = divmod(list(axes).index(ax), cols)
            decorate(ax, c.gust_width, r"$C_L$ [-]" if col == 0 else "", xlabel=r == rows - 1 or
                      list(axes).index(ax) + cols >= len(chunk), t_end=t_end(trajs))
            ax.set_title(mpl_text(title_text), fontsize=8.5)
        for ax in axes[len(chunk):]:
            ax.set_visible(False)
        hs = list(handles.values()) + [Line2D([], [], color="0.35", ls=":", lw=0.9,
                                              label=r"$C_{L,\mathrm{ref}}$")] + gust_handles()
        legend_right(axes[cols - 1], hs, ncol=1 if len(hs) <= 22 else 2)
        caption = ("Lift coefficient of every controller in every case and sensor set-up (first seed where there "
                   "are several; true lift, not the measurement). Uncontrolled blue, optimal black dashed, "
                   "C_L,ref dotted; each controller entry its own colour, marker and dashes (a swept entry "
                   "shaded light to dark as the swept value grows), so lines drawn over each other stay apart.")
        if clipped:
            caption += " The vertical axis is zoomed on the controlled runs, so the uncontrolled lift is clipped."
        key, t = paged("lift", title, n, len(chunks))
        blocks.append(FigureBlock(key, t, caption, fig, height, notes))
    return blocks


def panel_title(c: CaseInfo, default_gust: str, t, width: int = 60) -> str:
    """``GR 0.5, W = 3c, x_C = 0.25c`` with the profile if unusual and a line for noisy sensors, each
    line wrapped at ``width`` characters (the panel's width) at spaces and between a gust's options."""
    title = f"GR {c.gust_ratio:g}, W = {c.gust_width:g}c, x_C = {c.pitch_axis:g}c"
    if c.gust != default_gust:
        title += ", " + c.gust.replace(":", ": ").replace(",", ", ")
    lines = [title]
    if c.truth:
        lines.append(truth_text(c.truth))
    rows = [r for r in t.rows if r["controller"] not in REFERENCES]
    if rows:                     # the hardware's label (every field not at its default)
        lines.append(str(rows[0]["hardware"]).replace("<=", "≤"))
    return "\n".join(part for line in lines for part in textwrap.wrap(line, width, break_long_words=False))
