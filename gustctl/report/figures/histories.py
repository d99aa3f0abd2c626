"""Time histories: u, theta, theta_dot and C_L of every controller of a case against its yardstick.

One column per score table (:func:`~gustctl.report.tables.score_tables`: a case, a hardware and a
requirement), four rows: the pitch acceleration ``u`` (the command; with an actuator lag also the
acceleration the wing felt, thin), the pitch ``theta``, its rate ``theta_dot`` and the lift ``C_L``.
The requirement optimum of the table (the ``optimal`` row, the yardstick every row divides by) is
black dashed; the actuator's bound ``|u| <= u_max`` and the requirement's envelope
(``|theta - theta_ref| <= theta_max``, ``|theta_dot| <= theta_dot_max``) are drawn as grey bands'
edges; the terminal box at ``t_f`` as a bar.
"""

from __future__ import annotations

import math
from typing import Any

import numpy as np

from ..results import REFERENCES
from ..tables import score_tables
from .context import FigureContext
from .layout import (FigureBlock, axes_grid, decorate, empty, gust_handles, label, legend_right, mpl_text, new_figure,
                     paged, ref_line, t_end)
from .lift import panel_title

__all__ = ["histories", "MAX_COLUMNS"]

#: Tables (columns) per page, and pages per figure.
MAX_COLUMNS, MAX_PAGES = 4, 2

_ROWS = (("u", r"$u$ [rad/s$^2$]"), ("theta", r"$\theta$ [rad]"), ("theta_dot", r"$\dot\theta$ [rad/s]"),
         ("cl", r"$C_L$ [-]"))


def _limits(t, key: str, theta_ref: float) -> list[float]:
    """The drawn limits of row ``key`` in table ``t``: the actuator's bound and the requirement's
    envelope, as absolute values (none where they are not set)."""
    rows = [r for r in t.rows if r["controller"] not in REFERENCES] or t.rows
    r = rows[0]
    req = r.get("requirement_settings") or {}
    if key == "u" and r.get("u_max") is not None:
        return [-float(r["u_max"]), float(r["u_max"])]
    if key == "theta" and req.get("theta_max") is not None and math.isfinite(theta_ref):
        return [theta_ref - float(req["theta_max"]), theta_ref + float(req["theta_max"])]
    if key == "theta_dot" and req.get("theta_dot_max") is not None:
        return [-float(req["theta_dot_max"]), float(req["theta_dot_max"])]
    return []


def histories(ctx: FigureContext) -> list[FigureBlock]:
    """u, theta, theta_dot and C_L against time, one column per case, hardware and requirement."""
    from matplotlib.lines import Line2D

    title = "Time histories against the yardstick optimum"
    tables = [t for t in score_tables(ctx.results) if any(r["controller"] not in REFERENCES for r in t.rows)]
    if not tables:
        return [empty("histories", title, "the study has no feedback rows")]
    notes: list[str] = []
    most = MAX_COLUMNS * MAX_PAGES
    if len(tables) > most:
        notes.append(f"{len(tables) - most} further case and hardware tables not drawn (their scores are in "
                     "the tables)")
        tables = tables[:most]
    theta_ref = float(ctx.params.get("theta_ref", math.nan))
    case_of = {c.case: c for c in ctx.cases}
    pages = [tables[i:i + MAX_COLUMNS] for i in range(0, len(tables), MAX_COLUMNS)]
    blocks = []
    for n, page in enumerate(pages):
        ncols = len(page)
        titles = [panel_title(case_of[t.case], ctx.gust, t, width=128 // ncols) for t in page]
        lines = max(s.count("\n") + 1 for s in titles)
        height = 6.4
        fig, gs = new_figure(height, len(_ROWS), ncols, legend=2.3, hspace=0.55, title_lines=lines)
        axes = axes_grid(fig, gs, len(_ROWS), ncols, sharex_col=True)
        handles: dict[str, Any] = {}
        lagged = False
        for j, t in enumerate(page):
            c = case_of[t.case]
            trajs = []
            for r in t.rows:
                lab = r["controller"]
                if lab == "none":
                    continue                      # the uncontrolled wing: its pitch is flat, its lift in "lift"
                tr = ctx.traj(r["trajectories"][0], notes)
                trajs.append(tr)
                if tr is None:
                    continue
                st = ctx.style(lab)
                style = st.line(lw=1.4, marker="") if lab == "optimal" else st.line(lw=1.1)
                for i, (key, _) in enumerate(_ROWS):
                    y = getattr(tr, key)
                    st.plot_history(axes[i, j], tr.t_star, y, **style)
                    if key == "u" and tr.a is not None:
                        lagged = True
                        axes[i, j].plot(tr.t_star, tr.a, color=st.color, lw=0.6, alpha=0.7)
                name = "requirement optimum (yardstick)" if lab == "optimal" else lab
                handles.setdefault(lab, st.handle(label(name, 34), lw=style["lw"], marker=style["marker"]))
            end = t_end(trajs)
            for i, (key, ylab) in enumerate(_ROWS):
                ax = axes[i, j]
                for lim in _limits(t, key, theta_ref):
                    ax.axhline(lim, color="0.45", lw=0.9, ls=(0, (6, 3)), zorder=1)
                if key == "cl":
                    ref_line(ax, ctx.cl_ref)
                decorate(ax, c.gust_width, ylab if j == 0 else "", xlabel=i == len(_ROWS) - 1, t_end=end)
            axes[0, j].set_title(mpl_text(titles[j]), fontsize=8.5)
        legend = list(handles.values())
        legend.append(Line2D([], [], color="0.45", lw=0.9, ls=(0, (6, 3)), label="actuator bound, envelope"))
        if lagged:
            legend.append(Line2D([], [], color="0.3", lw=0.6, label="u felt by the wing (after the lag)"))
        legend += gust_handles()
        legend_right(axes[0, ncols - 1], legend, ncol=1 if len(legend) <= 16 else 2)
        caption = ("Pitch acceleration u (the applied command), pitch θ, pitch rate θ̇ and lift C_L of every "
                   "controller of a case, hardware and requirement (first seed; the true state, not the "
                   "measurement), with the table's yardstick, the requirement optimum through the same actuator, "
                   "black dashed. Grey dashed: the actuator's bound and the requirement's envelope where they are "
                   "set; C_L,ref dotted.")
        if lagged:
            caption += " With an actuator lag the thin line of each colour is the acceleration the wing felt."
        key, ttl = paged("histories", title, n, len(pages))
        blocks.append(FigureBlock(key, ttl, caption, fig, height, notes if n == 0 else []))
    return blocks
