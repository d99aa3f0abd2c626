"""Sweep figures: a controller setting swept against the optimum (paper Fig. 8 and beyond).

A sweep is a ``[[controllers]]`` entry with a list-valued setting; its members share
a sequential colour map, light to dark as the setting grows. In the score panels a run that misses
its requirement is the report's miss marker (:data:`~.layout.MISS_MARKER`) in its line's colour.
"""

from __future__ import annotations

import math

import numpy as np

from ..results import REFERENCES
from ..tables import setting
from .context import FigureContext
from .layout import (MARKERS, MISS_CAPTION, OPTIMAL_COLOR, FigureBlock, clip_spikes, decorate, empty, gust_handles,
                     label, legend_right, log_axis, miss_handle, misses, new_figure, ref_line, scored_line, t_end)

__all__ = ["gain_sweep", "sweeps", "traced_first", "MAX_TRACED", "WITHIN"]

#: Set-ups of a sweep drawn as time histories (the others appear in the score panels only).
MAX_TRACED = 3


def traced_first(setups: dict[tuple, list[dict]]) -> list[tuple]:
    """Set-ups ``(case, noise_cl, sample_rate, ...)`` in the order their time histories are chosen.

    The most complete first (the most swept members scored there), then noise-free
    before noisy, then in study order - so a failed run does not put a case up front.
    """
    index = {s: i for i, s in enumerate(setups)}
    return sorted(setups, key=lambda s: (-len({r["controller"] for r in setups[s]}), s[1], index[s]))


def sweeps(ctx: FigureContext) -> list[tuple[str, str, list[dict]]]:
    """Swept controller groups: (group label, swept setting, members sorted by value)."""
    groups: dict[str, list[dict]] = {}
    for c in ctx.results.study.get("controllers", []):
        if c.get("sweep"):
            groups.setdefault(str(c.get("group") or c["label"]), []).append(c)
    out = []
    for g, members in groups.items():
        key = next((k for k, v in members[0]["sweep"].items()
                    if isinstance(v, (int, float)) and not isinstance(v, bool)), None)
        if key is None:
            continue
        members = [m for m in members if key in m["sweep"]]
        out.append((g, key, sorted(members, key=lambda m: m["sweep"][key])))
    return out


def gain_sweep(ctx: FigureContext) -> list[FigureBlock]:
    """One page per swept controller: time histories of up to three set-ups, scores against the swept value.

    Set-ups (case, noise, sample rate) are ranked by :func:`traced_first`; the first
    :data:`MAX_TRACED` get time histories, every set-up gets a line in the score panels.
    """
    title = "Proportional feedback converging to the optimum (cf. paper Fig. 8)"
    found = sweeps(ctx)
    if not found:
        return [empty("gain_sweep", title, "the study sweeps no controller setting")]
    blocks = []
    for n, (group, key, members) in enumerate(found):
        labels = [str(m["label"]) for m in members]
        value = {str(m["label"]): float(m["sweep"][key]) for m in members}
        setups: dict[tuple, list[dict]] = {}
        refs: dict[str, dict[str, dict]] = {}
        for row in ctx.results.rows:
            if row["controller"] in labels:
                setups.setdefault((row["case"], row["noise_cl"], row["hardware_key"]), []).append(row)
            elif row["controller"] in REFERENCES:
                refs.setdefault(row["case"], {})[row["controller"]] = row
        if not setups:
            blocks.append(empty(f"gain_sweep-{n}", title, f"no scored runs of {group!r}"))
            continue
        case_of = {c.case: c for c in ctx.cases}
        order = traced_first(setups)
        traced = sorted(order[:MAX_TRACED],
                        key=lambda s: (case_of[s[0]].gust_ratio, case_of[s[0]].gust_width, s[1]))
        order = traced + order[MAX_TRACED:]
        notes: list[str] = []
        if len(order) > MAX_TRACED:
            more = len(order) - MAX_TRACED
            notes.append(f"time histories of {more} further case{'s' if more > 1 else ''} "
                         f"{'are' if more > 1 else 'is'} not drawn (the scores are)")
        nt = len(traced)
        if nt == 1:                            # (a) lift and (b) u side by side, scores below
            height = 5.4
            fig, gs = new_figure(height, 2, 6, wspace=0.62, hspace=0.75)
        else:                                  # lift above u for each case, scores below
            height = 6.4
            fig, gs = new_figure(height, 3, 6, height_ratios=[1.0, 1.0, 1.1], wspace=0.62, hspace=0.72)
        span = 6 // nt
        last_ax = None
        letters = "abcdefghijkl"
        for j, s in enumerate(traced):
            c = case_of[s[0]]
            if nt == 1:
                ax_cl, ax_u = fig.add_subplot(gs[0, 0:3]), fig.add_subplot(gs[0, 3:6])
            else:
                ax_cl = fig.add_subplot(gs[0, j * span:(j + 1) * span])
                ax_u = fig.add_subplot(gs[1, j * span:(j + 1) * span], sharex=ax_cl)
                ax_cl.tick_params(labelbottom=False)
            rows = {r["controller"]: r for r in setups[s]}
            trajs, series = [], []
            for lab in labels:
                if lab in rows:
                    tr = ctx.traj(rows[lab]["trajectories"][0], notes)
                    trajs.append(tr)
                    if tr is not None:
                        st = ctx.style(lab).line(lw=1.1, marker="")     # one family: shades, no markers
                        ax_cl.plot(tr.t_star, tr.cl, **st)
                        ax_u.plot(tr.t_star, tr.u, **st)
                        series.append((lab, tr.t_star, tr.u))
            opt = ctx.traj(c.optimum, notes)
            if opt is not None:
                ax_cl.plot(opt.t_star, opt.cl, color=OPTIMAL_COLOR, ls="--", lw=1.6)
                ax_u.plot(opt.t_star, opt.u, color=OPTIMAL_COLOR, ls="--", lw=1.6)
            ref_line(ax_cl, ctx.cl_ref)
            end = t_end(trajs + [opt])
            decorate(ax_cl, c.gust_width, r"$C_L$ [-]" if j == 0 else "", xlabel=nt == 1, t_end=end)
            decorate(ax_u, c.gust_width, r"$u = \ddot\theta$ [rad/s$^2$]" if (j == 0 or nt == 1) else "",
                      t_end=end)
            if opt is not None:
                series.append(("optimal", opt.t_star, opt.u))
            note = clip_spikes(ax_u, series, "u", "rad/s²")
            if note:
                notes.append(f"{c.title}: {note}")
            sens = "" if not s[1] else f", noise σ = {s[1]:g}"
            # Letters run along the lift row, then the u row, then the scores: unique in the figure.
            ax_cl.set_title(f"({letters[j]}) lift, {c.title.split(', x_C')[0]}{sens}")
            ax_u.set_title(f"({letters[nt + j]}) pitch acceleration")
            last_ax = ax_u if nt == 1 else ax_cl
        from matplotlib.lines import Line2D

        handles = [Line2D([], [], color=ctx.colors[lab], ls=ctx.style(lab).dashes, label=f"{key} = {value[lab]:g}")
                   for lab in labels]
        handles += [Line2D([], [], color=OPTIMAL_COLOR, ls="--", lw=1.6, label="optimal")] + gust_handles()
        legend_right(last_ax, handles, title=label(group), ncol=1 if len(handles) <= 12 else 2)

        # Summary panels: one line per case; the miss marker where a run misses the requirement.
        xs = [value[lab] for lab in labels]
        logx = min(xs) > 0 and max(xs) / min(xs) >= 10
        sc = [f"({letters[2 * nt + i]})" for i in range(3)]        # the score panels' letters
        metrics = [("gap", sc[0] + r" gap $J/J_\mathrm{req}$ [-]", True),
                   ("cost_ratio_paper", sc[1] + " $J/J^*$ of the paper's problem [-]", True),
                   ("u_distance", sc[2] + r" $\|u-u^*\|/\|u^*\|$ [-]", True)]
        sum_row = 1 if nt == 1 else 2
        sum_axes = [fig.add_subplot(gs[sum_row, 2 * i:2 * i + 2]) for i in range(3)]
        by_gr = len({case_of[o[0]].gust_ratio for o in order}) == len(order) > 1
        flagged_any = False
        case_handles: dict[str, Line2D] = {}
        for ci, s in enumerate(order):
            rows = {r["controller"]: r for r in setups[s]}
            c = case_of[s[0]]
            # Lines here are cases, not controllers: gust-ratio colours, or greys (controller colours
            # mean controllers in every figure), each case its own marker.
            color = "0.25" if len(order) == 1 else ctx.gr_colors[c.gust_ratio] if by_gr \
                else str(round(0.1 + 0.55 * ci / max(len(order) - 1, 1), 2))
            marker = MARKERS[ci % len(MARKERS)]
            lab_case = c.title.split(", x_C")[0] + ("" if not s[1] else f", σ = {s[1]:g}")
            for ax, (m, ylabel, logy) in zip(sum_axes, metrics):
                pts = [(value[lab], rows[lab][m], rows[lab].get(m + "_std", 0.0), misses(rows[lab]))
                       for lab in labels if lab in rows and math.isfinite(rows[lab].get(m, math.nan))]
                if not pts:
                    continue
                x, y, e, flag = (np.array(v) for v in zip(*pts))
                if logy:
                    keep = y > 0
                    x, y, e, flag = x[keep], y[keep], e[keep], flag[keep]
                case_handles.setdefault(lab_case, Line2D([], [], color=color, lw=1.2, marker=marker, ms=4,
                                                         label=label(lab_case, 36)))
                yerr = e if np.any(e > 0) else None
                flagged_any |= scored_line(ax, x, y, flag.astype(bool), dict(color=color, marker=marker, ms=4),
                                           yerr=yerr, ecolor=color, capsize=2, lw=1.2, elinewidth=0.8) is not None
        for ax, (m, ylabel, logy) in zip(sum_axes, metrics):
            if logx:
                ax.set_xscale("log")
                log_axis(ax.xaxis)
            if logy:
                ax.set_yscale("log")
                log_axis(ax.yaxis)
            if m != "u_distance":                  # the optimum scores 1 on both (u* is 0 away from itself)
                ax.axhline(1.0, color=OPTIMAL_COLOR, lw=0.8, ls="--")
            ax.set_xlabel(_sweep_label(members[0].get("name", ""), key))
            ax.set_title(ylabel)
        legend_handles = list(case_handles.values())
        legend_handles.append(Line2D([], [], color=OPTIMAL_COLOR, ls="--", lw=0.8, label="optimum"))
        if flagged_any:
            legend_handles.append(miss_handle("misses the\nrequirement"))
        legend_right(sum_axes[2], legend_handles)
        scores = (f"{sc[0]}-{sc[2]} scores: the gap J / J_req (J_req: the requirement optimum through the run's "
                  "actuator, one per case and hardware), J / J* of the paper's problem (fixed terminal state, "
                  "unbounded, continuous: below 1 only by missing the fixed end; not a ranking) and the distance of u "
                  "from the paper's optimal u*." + (" " + MISS_CAPTION if flagged_any else ""))
        traces = (f"({letters[0]}) lift and ({letters[1]}) pitch acceleration" if nt == 1 else
                  f"({letters[0]})-({letters[nt - 1]}) lift and ({letters[nt]})-({letters[2 * nt - 1]}) pitch "
                  "acceleration, one column per case,")
        caption = (f"{group}: {key} swept over {', '.join(f'{v:g}' for v in xs)}. {traces} "
                   "of each setting (shades of one hue, light to dark as the setting grows) with the optimum dashed; "
                   + scores + _within_caption(setups, labels, value, case_of, key))
        suffix = "" if len(found) == 1 else f"-{n}"
        t = title if len(found) == 1 else f"{title}: {group}"
        blocks.append(FigureBlock(f"gain_sweep{suffix}", t, caption, fig, height, notes))
    return blocks


#: The distance ||u - u*|| / ||u*|| below which a swept controller "reaches" the optimum.
WITHIN = 0.05


def _within_caption(setups, labels, value, case_of, key) -> str:
    """Sentence naming, per case, the smallest swept value from which ||u - u*||/||u*|| <= 5 %."""
    parts = []
    for s, rows in setups.items():
        by_label = {str(r["controller"]): r for r in rows}
        pts = sorted((value[lab], by_label[lab]["u_distance"]) for lab in labels if lab in by_label)
        first = None
        for i, (v, _) in enumerate(pts):
            if all(d <= WITHIN for _, d in pts[i:]):
                first = v
                break
        name = case_of[s[0]].title.split(", x_C")[0] + ("" if not s[1] else f", σ = {s[1]:g}")
        parts.append(f"{name}: from {key} = {first:g}" if first is not None else f"{name}: not reached")
    return f" u within {WITHIN:.0%} of u* (and staying there): " + "; ".join(parts) + "."


def _sweep_label(controller: str, key: str) -> str:
    """Axis label of a swept setting, with its unit where the report knows it."""
    units = {("proportional", "gain"): r"gain $K$ [rad/s$^2$ per unit $C_L$]"}
    return units.get((controller, key), label(key))
