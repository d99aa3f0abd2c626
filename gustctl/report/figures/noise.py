"""Noise figure: controllers scored against the level of C_L sensor noise.

Rows of a noisy set-up hold the mean over its seeds; error bars are one standard
deviation. The noise-free optimum is the yardstick (dashed). A set-up that misses its requirement
is the report's miss marker (:data:`~.layout.MISS_MARKER`) on its controller's line.
"""

from __future__ import annotations

import math
from typing import Any

import numpy as np

from ...hardware import FIELD_NAMES
from ..results import REFERENCES
from ..tables import setting
from .context import FigureContext
from .layout import (MISS_CAPTION, OPTIMAL_COLOR, FigureBlock, axes_grid, decorate, empty, gust_handles, label,
                     legend_right, miss_handle, misses, new_figure, ref_line, scored_line, t_end, value_ticks)

__all__ = ["noise"]


def noise(ctx: FigureContext) -> list[FigureBlock]:
    """Scores against the C_L sensor noise, one row per noisy set-up (first three), and the lift at the highest level."""
    title = "Scores versus sensor noise"
    labels = [lab for lab in ctx.results.controller_labels if lab not in REFERENCES]
    setups: dict[tuple, dict[str, list[dict]]] = {}
    refs: dict[str, dict[str, dict]] = {}
    for row in ctx.results.rows:
        if row["controller"] in REFERENCES:
            refs.setdefault(row["case"], {})[row["controller"]] = row
        else:
            # Everything but the C_L noise fixed: the case and every other hardware field.
            key = (row["case"], *(setting(row, k) for k in FIELD_NAMES if k != "noise_cl"))
            setups.setdefault(key, {}).setdefault(row["controller"], []).append(row)
    setups = {k: v for k, v in setups.items()
              if any(len({setting(r, "noise_cl") for r in rs}) > 1 or any(setting(r, "noise_cl") > 0 for r in rs)
                     for rs in v.values())}
    if not setups:
        return [empty("noise", title, "no controller is run with sensor noise")]
    case_of = {c.case: c for c in ctx.cases}
    keys = list(setups)
    notes: list[str] = []
    if len(keys) > 3:
        more = len(keys) - 3
        notes.append(f"{more} further case{'s' if more > 1 else ''} not drawn (the scores are in the tables)")
        keys = keys[:3]
    height = min(2.6 * len(keys) + 0.3, 6.4)
    fig, gs = new_figure(height, len(keys), 4)
    axes = axes_grid(fig, gs, len(keys), 4)
    metrics = [("gap", r"gap $J/J_\mathrm{req}$ [-]"), ("peak_lift_error", r"max $|C_L-C_{L,\mathrm{ref}}|$ [-]"),
               ("rms_u", r"RMS $u$ [rad/s$^2$]")]
    from matplotlib.lines import Line2D

    handles: dict[str, Any] = {}
    missed = False
    for i, k in enumerate(keys):
        c = case_of[k[0]]
        per_ctrl = setups[k]
        all_noise = sorted({setting(r, "noise_cl") for rs in per_ctrl.values() for r in rs})
        logx = all_noise[0] > 0 and all_noise[-1] / all_noise[0] >= 5
        opt_row = refs.get(k[0], {}).get("optimal")
        for ax, (m, ylabel) in zip(axes[i, :3], metrics):
            for lab in labels:
                rs = sorted(per_ctrl.get(lab, []), key=lambda r: setting(r, "noise_cl"))
                pts = [(setting(r, "noise_cl"), r[m], r.get(m + "_std", 0.0), misses(r)) for r in rs
                       if math.isfinite(r.get(m, math.nan))]
                if not pts:
                    continue
                x, y, e, miss = (np.array(v) for v in zip(*pts))
                st = ctx.style(lab)
                missed |= scored_line(ax, x, y, miss.astype(bool), st.points(), yerr=e, capsize=3,
                                      lw=1.3) is not None
                handles.setdefault(lab, st.handle(label(lab, 34), points=True))
            if m == "gap":                     # the requirement optimum scores 1
                ax.axhline(1.0, color=OPTIMAL_COLOR, ls="--", lw=0.9)
            elif opt_row is not None and math.isfinite(opt_row.get(m, math.nan)):
                ax.axhline(opt_row[m], color=OPTIMAL_COLOR, ls="--", lw=0.9)
            if logx:
                ax.set_xscale("log")
            value_ticks(ax.xaxis, all_noise)
            ax.set_xlabel(r"$C_L$ sensor noise $\sigma$ [-]")
            ax.set_ylabel(ylabel)
        rate = "".join((f", sampled at {k[1]:g} Hz" if k[1] else "",
                        f", |u| ≤ {k[2]:g} rad/s²" if k[2] is not None else "",
                        f", delay {k[3]:g}" if k[3] else ""))
        axes[i, 0].set_title(f"{c.title}{rate}")
        # Lift at the highest noise level, first seed.
        ax = axes[i, 3]
        sigma = all_noise[-1]
        trajs = []
        for lab in labels:
            rs = [r for r in per_ctrl.get(lab, []) if setting(r, "noise_cl") == sigma]
            if rs:
                tr = ctx.traj(rs[0]["trajectories"][0], notes)
                trajs.append(tr)
                if tr is not None:
                    ctx.style(lab).plot_history(ax, tr.t_star, tr.cl, lw=1.0)
        if opt_row is not None:
            tr = ctx.traj(c.optimum, notes)
            trajs.append(tr)
            if tr is not None:
                ax.plot(tr.t_star, tr.cl, color=OPTIMAL_COLOR, lw=1.0, ls="--")
        ref_line(ax, ctx.cl_ref)
        decorate(ax, c.gust_width, r"$C_L$ [-]", t_end=t_end(trajs))
        seed = next((r["seeds"][0] for rs in per_ctrl.values() for r in rs if r.get("seeds")), 0)
        ax.set_title(f"lift at σ = {sigma:g} (seed {seed})")
    hs = list(handles.values()) + [Line2D([], [], color=OPTIMAL_COLOR, ls="--", lw=0.9,
                                          label="optimum (noise-free)")]
    hs += ([miss_handle()] if missed else []) + gust_handles()
    legend_right(axes[0, 3], hs)
    first_txt = ("gap J / J_req (1 = the requirement optimum: the optimum through the run's actuator subject to "
                 "the requirement; dashed)")
    caption = ("Mean over the seeds with error bars of one standard deviation, against the standard deviation of "
               f"the C_L sensor noise: {first_txt}, peak lift error, "
               "RMS pitch acceleration; dashed: the noise-free optimum." + (" " + MISS_CAPTION if missed else "")
               + " Right: the lift of each controller at the highest noise level (true lift, not the measurement).")
    return [FigureBlock("noise", title, caption, fig, height, notes)]
