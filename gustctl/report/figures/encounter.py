"""Encounter figures: the uncontrolled wing and the optimal manoeuvres over the gust grid.

Paper Figs. 2-6: the grid is the study's gust-ratio x gust-width cases of its main
gust profile and pitch axis (:class:`~.context.FigureContext`); lines are coloured
by gust ratio, panels split by gust width.
"""

from __future__ import annotations

from typing import Callable

import numpy as np

from .context import FigureContext, by_width, middle
from .layout import (NONE_COLOR, OPTIMAL_COLOR, FigureBlock, axes_grid, clip_spikes, decorate, empty, grid_shape,
                     gust_handles, legend_right, new_figure, ref_line, t_end)

__all__ = ["open_loop", "optimal_cl", "optimal_u", "states", "per_width_panels"]


def open_loop(ctx: FigureContext) -> list[FigureBlock]:
    """Uncontrolled encounters of the grid at one gust width, one line per gust ratio (paper Fig. 2).

    The width shown is the middle of the grid's widths (the paper's 3c of 1c, 3c, 5c).
    """
    title = "Uncontrolled encounters (cf. paper Fig. 2)"
    if not ctx.grid:
        return [empty("open_loop", title, "the study has no cases")]
    width = middle(c.gust_width for c in ctx.grid)
    sel = sorted((c for c in ctx.grid if c.gust_width == width), key=lambda c: c.gust_ratio)
    notes: list[str] = []
    fig, gs = new_figure(3.3, 1, 3)
    axes = axes_grid(fig, gs, 1, 3).ravel()
    trajs = []
    for c in sel:
        tr = ctx.traj(c.baseline, notes)
        trajs.append(tr)
        if tr is None:
            continue
        kw = dict(color=ctx.gr_colors[c.gust_ratio])
        axes[0].plot(tr.t_star, tr.cl, **kw)
        axes[1].plot(tr.t_star, tr.q, **kw)
        axes[2].plot(tr.t_star, np.degrees(tr.alpha_eff), **kw)
    end = t_end(trajs)
    for ax, ylab, sub in zip(axes, [r"$C_L$ [-]", r"$q$ [-]", r"$\alpha_\mathrm{eff}$ [deg]"],
                             ["(a) lift coefficient", "(b) GK separation state $q$",
                              "(c) effective angle of attack"]):
        decorate(ax, width, ylab, t_end=end)
        ax.set_title(sub)
    ref_line(axes[0], ctx.cl_ref)
    from matplotlib.lines import Line2D

    legend_right(axes[2], ctx.gr_handles([c.gust_ratio for c in sel]) + gust_handles()
                  + [Line2D([], [], color="0.35", ls=":", lw=0.9, label=r"$C_{L,\mathrm{ref}}$")])
    grs = ", ".join(f"{c.gust_ratio:g}" for c in sel)
    caption = (f"The non-manoeuvring wing (θ held at θ_ref) in {ctx.gust} gusts of width W = {width:g}c, "
               f"pitch axis x_C = {ctx.axis:g}c, gust ratios GR = {grs}: (a) lift coefficient, (b) GK "
               "separation state q, (c) effective angle of attack. Shaded: the gust region (leading edge "
               "inside the gust, t* = 0 to W/c); dashed: the trailing edge leaves the gust (t* = 1 + W/c); "
               "dotted: C_L,ref.")
    return [FigureBlock("open_loop", title, caption, fig, 3.3, notes)]


def optimal_cl(ctx: FigureContext) -> list[FigureBlock]:
    """Lift with and without the optimal manoeuvre, one column per gust width (paper Fig. 3).

    Each width is shown at its strongest gust ratio (where the two differ most).
    """
    title = "Lift with and without the optimal manoeuvre (cf. paper Fig. 3)"
    if not ctx.grid:
        return [empty("optimal_cl", title, "the study has no cases")]
    widths = by_width(ctx.grid)
    sel = [max(cs, key=lambda c: c.gust_ratio) for cs in widths.values()]
    notes: list[str] = []
    if len(sel) > 4:
        notes.append(f"only the first four of {len(sel)} gust widths are drawn")
        sel = sel[:4]
    height = 5.4
    fig, gs = new_figure(height, 2, len(sel), hspace=0.38, height_ratios=[1.5, 1.0])
    axes = axes_grid(fig, gs, 2, len(sel), sharex_col=True)
    for j, c in enumerate(sel):
        tr0, tr1 = ctx.traj(c.baseline, notes), ctx.traj(c.optimum, notes)
        top, zoom = axes[0, j], axes[1, j]
        if tr0 is not None:
            top.plot(tr0.t_star, tr0.cl, color=NONE_COLOR, label="no manoeuvre")
        if tr1 is not None:
            top.plot(tr1.t_star, tr1.cl, color=OPTIMAL_COLOR, label="optimal manoeuvre")
            zoom.plot(tr1.t_star, tr1.cl - ctx.cl_ref, color=OPTIMAL_COLOR)
        ref_line(top, ctx.cl_ref, label=True)
        zoom.axhline(0.0, color="0.35", lw=0.9, ls=":")
        end = t_end([tr0, tr1])
        decorate(top, c.gust_width, r"$C_L$ [-]" if j == 0 else "", xlabel=False, t_end=end)
        decorate(zoom, c.gust_width, r"$C_L - C_{L,\mathrm{ref}}$ [-]" if j == 0 else "", t_end=end)
        top.set_title(f"({'abcd'[j]}) W = {c.gust_width:g}c, GR = {c.gust_ratio:g}")
        zoom.set_title("optimal manoeuvre, magnified")
    legend_right(axes[0, -1], axes[0, 0].get_legend_handles_labels()[0] + gust_handles())
    caption = (f"Top: lift coefficient of the non-manoeuvring wing (blue) and of the optimally pitching wing "
               f"(black) for each gust width at its strongest gust ratio, x_C = {ctx.axis:g}c. Bottom: the optimal "
               "manoeuvre's lift error C_L - C_L,ref on a magnified scale. The optimum holds C_L near C_L,ref "
               "(dotted) through the gust and after the trailing edge exits (dashed).")
    return [FigureBlock("optimal_cl", title, caption, fig, height, notes)]


def per_width_panels(ctx: FigureContext, quantity: Callable, ylabel: str, key: str, title: str, caption: str,
                     height: float = 3.3, clip: tuple[str, str] | None = None) -> list[FigureBlock]:
    """One panel per gust width of the grid with ``quantity(trajectory)`` of each optimum, coloured by GR.

    With ``clip = (name, unit)`` the axis is zoomed past isolated spikes and a note says so.
    """
    if not ctx.grid:
        return [empty(key, title, "the study has no cases")]
    widths = by_width(ctx.grid)
    notes: list[str] = []
    rows, cols = grid_shape(len(widths))
    height = min(height * rows, 6.4)
    fig, gs = new_figure(height, rows, cols)
    axes = axes_grid(fig, gs, rows, cols).ravel()
    letters = "abcdefghijklmnop"
    for i, (ax, (w, cs)) in enumerate(zip(axes, widths.items())):
        trajs, series = [], []
        for c in cs:
            tr = ctx.traj(c.optimum, notes)
            trajs.append(tr)
            if tr is not None:
                y = quantity(tr)
                ax.plot(tr.t_star, y, color=ctx.gr_colors[c.gust_ratio])
                series.append((f"GR {c.gust_ratio:g}", tr.t_star, y))
        decorate(ax, w, ylabel, t_end=t_end(trajs))
        note = clip_spikes(ax, series, *clip) if clip else None
        if note:
            notes.append(f"W = {w:g}c: {note}")
        ax.axhline(0.0, color="0.5", lw=0.6)
        ax.set_title(f"({letters[i % 16]}) W = {w:g}c")
    for ax in axes[len(widths):]:
        ax.set_visible(False)
    grs = sorted({c.gust_ratio for c in ctx.grid})
    legend_right(axes[len(widths) - 1], ctx.gr_handles(grs) + gust_handles())
    return [FigureBlock(key, title, caption, fig, height, notes)]


def optimal_u(ctx: FigureContext) -> list[FigureBlock]:
    """Optimal pitch acceleration of every grid case, one panel per gust width (paper Fig. 4)."""
    caption = (f"Optimal pitch acceleration u = θ̈ for every gust ratio (colour) and gust width (panel), "
               f"x_C = {ctx.axis:g}c. Read for: pitch down, then up (u negative, positive, negative), scaling "
               "with GR, a cusp when the trailing edge exits (dashed), largest for the narrowest gust.")
    return per_width_panels(ctx, lambda tr: tr.u, r"$u = \ddot\theta$ [rad/s$^2$]", "optimal_u",
                             "Optimal pitch acceleration (cf. paper Fig. 4)", caption, clip=("u", "rad/s²"))


def states(ctx: FigureContext) -> list[FigureBlock]:
    """States of the optimal manoeuvres of the grid, one column per gust width (paper Figs. 5 and 6)."""
    title = "States of the optimal manoeuvres (cf. paper Figs. 5 and 6)"
    if not ctx.grid:
        return [empty("states", title, "the study has no cases")]
    widths = by_width(ctx.grid)
    if len(widths) > 4:
        widths = dict(list(widths.items())[:4])
    notes = [] if len(by_width(ctx.grid)) <= 4 else ["only the first four gust widths are drawn"]
    quantities = [(lambda tr: np.degrees(tr.theta), r"$\theta$ [deg]"),
                  (lambda tr: np.degrees(tr.theta_dot), r"$\dot\theta$ [deg/s]"),
                  (lambda tr: tr.q, r"$q$ [-]"),
                  (lambda tr: np.degrees(tr.alpha_eff), r"$\alpha_\mathrm{eff}$ [deg]")]
    height = 6.4
    fig, gs = new_figure(height, 4, len(widths), hspace=0.3)
    axes = axes_grid(fig, gs, 4, len(widths), sharex_col=True)
    for j, (w, cs) in enumerate(widths.items()):
        trajs = [ctx.traj(c.optimum, notes) for c in cs]
        for i, (fn, ylabel) in enumerate(quantities):
            ax = axes[i, j]
            for c, tr in zip(cs, trajs):
                if tr is not None:
                    ax.plot(tr.t_star, fn(tr), color=ctx.gr_colors[c.gust_ratio], lw=1.2)
            decorate(ax, w, ylabel if j == 0 else "", xlabel=i == 3, t_end=t_end(trajs))
            if i == 0:
                ax.set_title(f"W = {w:g}c")
    grs = sorted({c.gust_ratio for c in ctx.grid})
    legend_right(axes[0, -1], ctx.gr_handles(grs) + gust_handles())
    caption = (f"Optimal manoeuvres for every gust ratio (colour) and gust width (column), x_C = {ctx.axis:g}c: "
               "pitch angle θ, pitch rate θ̇ and GK state q (paper Fig. 5), and the effective angle of attack "
               "α_eff (paper Fig. 6). The pitch rate mirrors α_eff; q barely moves until the leading edge "
               "leaves a narrow gust.")
    return [FigureBlock("states", title, caption, fig, height, notes)]
