"""Pitch-axis figure: where to pitch (paper Fig. 7).

Pitch axes are ordered from the leading edge to mid-chord, so they take a
sequential colour map rather than the qualitative controller colours.
"""

from __future__ import annotations

from typing import Any

import numpy as np

from ..results import CaseInfo
from .context import FigureContext
from .layout import (FigureBlock, axes_grid, clip_spikes, decorate, empty, gust_handles, legend_right,
                     new_figure, t_end)

__all__ = ["pitch_axis"]


def _pitch_axis_colors(axes: list[float]) -> dict[float, Any]:
    """Pitch axes are ordered (leading edge to mid-chord): a sequential map, dark to light."""
    import matplotlib

    cmap = matplotlib.colormaps["plasma"]
    n = max(len(axes) - 1, 1)
    return {xc: cmap(0.78 * i / n) for i, xc in enumerate(axes)}


def pitch_axis(ctx: FigureContext) -> list[FigureBlock]:
    """Optimal u and theta about each pitch axis, one column per gust case run about several axes (paper Fig. 7).

    Gust cases (GR, W, profile) with the most pitch axes come first, then by GR and W;
    at most four are drawn.
    """
    title = "Optimal manoeuvres about different pitch axes (cf. paper Fig. 7)"
    combos: dict[tuple, list[CaseInfo]] = {}
    for c in ctx.cases:
        combos.setdefault((c.gust_ratio, c.gust_width, c.gust), []).append(c)
    combos = {k: sorted(v, key=lambda c: c.pitch_axis) for k, v in combos.items() if len(v) > 1}
    if not combos:
        return [empty("pitch_axis", title, "no case is run about more than one pitch axis")]
    keys = sorted(combos, key=lambda k: (-len(combos[k]), k))
    notes: list[str] = []
    if len(keys) > 4:
        notes.append(f"{len(keys) - 4} further gust cases with several pitch axes are not drawn")
        keys = keys[:4]
    all_axes = sorted({c.pitch_axis for k in keys for c in combos[k]})
    colors = _pitch_axis_colors(all_axes)
    if len(keys) == 1:                         # one gust case: u and theta side by side
        height = 3.4
        fig, gs = new_figure(height, 1, 2)
        pairs = [(fig.add_subplot(gs[0, 0]), fig.add_subplot(gs[0, 1]))]
    else:
        height = 5.6
        fig, gs = new_figure(height, 2, len(keys), hspace=0.4)
        grid = axes_grid(fig, gs, 2, len(keys), sharex_col=True)
        pairs = [(grid[0, j], grid[1, j]) for j in range(len(keys))]
    for j, (k, (ax_u, ax_th)) in enumerate(zip(keys, pairs)):
        cs = combos[k]
        trajs = [ctx.traj(c.optimum, notes) for c in cs]
        series = []
        for c, tr in zip(cs, trajs):
            if tr is None:
                continue
            ax_u.plot(tr.t_star, tr.u, color=colors[c.pitch_axis])
            ax_th.plot(tr.t_star, np.degrees(tr.theta), color=colors[c.pitch_axis])
            series.append((f"x_C = {c.pitch_axis:g}c", tr.t_star, tr.u))
        side = len(keys) == 1
        decorate(ax_u, k[1], r"$u = \ddot\theta$ [rad/s$^2$]" if j == 0 else "", xlabel=side,
                  t_end=t_end(trajs))
        decorate(ax_th, k[1], r"$\theta$ [deg]" if (j == 0 or side) else "", t_end=t_end(trajs))
        ax_u.axhline(0.0, color="0.5", lw=0.6)
        case = f"GR = {k[0]:g}, W = {k[1]:g}c" + ("" if k[2] == ctx.gust else f", {k[2]}")
        ax_u.set_title(f"(a) pitch acceleration, {case}" if side else case)
        if side:
            ax_th.set_title("(b) pitch angle")
        note = clip_spikes(ax_u, series, "u", "rad/s²")
        if note:
            notes.append(f"{case}: {note}")
    from matplotlib.lines import Line2D

    handles = [Line2D([], [], color=colors[xc], label=f"$x_C$ = {xc:g}c") for xc in all_axes]
    legend_right(pairs[-1][1] if len(keys) == 1 else pairs[-1][0], handles + gust_handles(), title="pitch axis")
    caption = ("Optimal pitch acceleration and pitch angle for each pitch axis x_C (chords from the leading edge). "
               "Read for: mid-chord pitching (no added-mass feed-through) needs the largest u, leading-edge "
               "pitching the smallest, with a phase lag.")
    return [FigureBlock("pitch_axis", title, caption, fig, height, notes)]
