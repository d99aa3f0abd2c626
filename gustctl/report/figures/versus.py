"""``versus:AXIS`` figures: the optimality gap and the cost against one case or hardware axis.

A study asks for ``versus:gust_ratio`` (or any of :data:`VERSUS_AXES`). Runs are
grouped by every other axis: one column of panels per group (gap above, cost
below), one line per controller setting, mean over seeds with error bars of one
standard deviation. Axis values that are not numbers (continuous sampling, an
unbounded actuator) sit one step right of the largest number, labelled so.
"""

from __future__ import annotations

import math
import textwrap
from typing import Any, Callable

import numpy as np

from ...study.spec import VERSUS_AXES
from ..results import REFERENCES
from ..tables import setting
from .context import FigureContext
from .layout import (NONE_COLOR, OPTIMAL_COLOR, FigureBlock, axes_grid, empty, label, legend_right, log_axis,
                     mpl_text, new_figure)


__all__ = ["versus", "versus_builder", "VERSUS_AXES", "AXIS_LABELS", "MAX_GROUPS"]

#: Axis -> (axis label with unit, short name for group titles, text for a non-numeric value).
AXIS_LABELS: dict[str, tuple[str, str, str]] = {
    "gust_ratio": ("gust ratio GR [-]", "GR", ""),
    "gust_width": ("gust width $W/c$ [chords]", "W/c", ""),
    "pitch_axis": (r"pitch axis $x_C/c$ [chords from the leading edge]", "x_C/c", ""),
    "noise_cl": (r"$C_L$ sensor noise $\sigma$ [-]", "σ C_L", ""),
    "noise_theta": (r"$\theta$ sensor noise $\sigma$ [rad]", "σ θ", ""),
    "noise_theta_dot": (r"$\dot\theta$ sensor noise $\sigma$ [rad/s]", "σ θ̇", ""),
    "sample_rate": ("sample rate [Hz]", "rate", "cont."),
    "u_max": (r"actuator bound $u_\mathrm{max}$ [rad/s$^2$]", "u_max", "∞"),
    "delay_samples": ("actuator delay [samples]", "delay", ""),
}
#: Axes of the case (the references vary along these too).
_CASE_AXES = ("gust_ratio", "gust_width", "pitch_axis")
#: What else tells two runs apart: grouping keys besides the plotted axis.
_GROUP_AXES = VERSUS_AXES + tuple(a for a in ("noise_theta", "noise_theta_dot", "gust") if a not in VERSUS_AXES)
#: Groups (columns of panels) per page, and pages per figure.
MAX_GROUPS, MAX_PAGES = 4, 2


def _value(row: dict[str, Any], axis: str) -> Any:
    """The row's value on ``axis``: a float, or None for continuous sampling / an unbounded actuator."""
    if axis in _CASE_AXES:
        return float(row[axis])
    if axis == "gust":
        return str(row.get("gust", ""))
    v = setting(row, axis)
    if axis == "delay_samples":
        return float(v or 0)
    return None if v is None else float(v)


def _fmt(axis: str, v: Any) -> str:
    if v is None:
        return {"sample_rate": "continuous", "u_max": "unbounded"}.get(axis, "—")
    return v if isinstance(v, str) else f"{v:g}"


def versus_builder(axis: str) -> Callable[[FigureContext], list[FigureBlock]]:
    """The builder of ``versus:AXIS`` (``ValueError`` for an axis not in :data:`VERSUS_AXES`)."""
    if axis not in VERSUS_AXES:
        raise ValueError(f"unknown axis {axis!r} for a versus figure (valid: {', '.join(VERSUS_AXES)})")

    def build(ctx: FigureContext) -> list[FigureBlock]:
        return versus(ctx, axis)

    build.__name__ = f"versus_{axis}"
    return build


def versus(ctx: FigureContext, axis: str) -> list[FigureBlock]:
    """Optimality gap and cost against ``axis``, one column per group of the other axes."""
    name = AXIS_LABELS[axis][0]
    title = f"Scores versus {axis.replace('_', ' ')}"
    key = f"versus-{axis}"
    groups: dict[tuple, dict[str, list[dict]]] = {}
    refs: dict[str, dict[str, dict]] = {}
    others = [a for a in _GROUP_AXES if a != axis]
    for row in ctx.results.rows:
        if row["controller"] in REFERENCES:
            refs.setdefault(row["case"], {})[row["controller"]] = row
            continue
        g = tuple(_value(row, a) for a in others)
        groups.setdefault(g, {}).setdefault(row["controller"], []).append(row)
    groups = {g: v for g, v in groups.items()
              if len({_value(r, axis) for rs in v.values() for r in rs}) > 1}
    if not groups:
        return [empty(key, title, f"no controller is run at more than one value of {axis} with everything else "
                                  "equal")]
    # Group titles name only the axes that tell the groups apart; the rest go into the caption.
    varying = [j for j, a in enumerate(others) if len({g[j] for g in groups}) > 1]
    fixed = [j for j in range(len(others)) if j not in varying]
    sample = next(iter(groups))
    fixed_txt = ", ".join(f"{AXIS_LABELS.get(others[j], ('', others[j], ''))[1]} = {_fmt(others[j], sample[j])}"
                          for j in fixed)
    notes: list[str] = []
    keys = list(groups)
    if len(keys) > MAX_GROUPS * MAX_PAGES:
        more = len(keys) - MAX_GROUPS * MAX_PAGES
        notes.append(f"{more} further group{'s' if more > 1 else ''} of runs not drawn (the scores are in the tables)")
        keys = keys[:MAX_GROUPS * MAX_PAGES]
    pages = [keys[i:i + MAX_GROUPS] for i in range(0, len(keys), MAX_GROUPS)]
    ranked = "optimality_gap" in ctx.results.metrics
    gap_key = "optimality_gap" if ranked else "cost_ratio"
    gap_label = r"optimality gap $J/J_\mathrm{bound}$ [-]" if ranked else r"cost ratio $J/J^*$ [-]"
    blocks = []
    from matplotlib.lines import Line2D

    for n, page in enumerate(pages):
        ncols = len(page)
        height = 5.6
        fig, gs = new_figure(height, 2, ncols, legend=2.0, hspace=0.75)
        axes = axes_grid(fig, gs, 2, ncols)
        handles: dict[str, Any] = {}
        for j, g in enumerate(page):
            per_ctrl = groups[g]
            all_x = sorted({_value(r, axis) for rs in per_ctrl.values() for r in rs},
                           key=lambda v: (v is None, v or 0.0))
            place, ticks, logx = _positions(axis, all_x)
            for ax, metric in ((axes[0, j], gap_key), (axes[1, j], "cost")):
                for lab, rs in per_ctrl.items():
                    pts = sorted(((place(_value(r, axis)), r.get(metric, math.nan), r.get(metric + "_std") or 0.0)
                                  for r in rs), key=lambda p: p[0])
                    pts = [p for p in pts if math.isfinite(p[1]) and p[1] > 0]
                    if not pts:
                        continue
                    x, y, e = (np.array(v, float) for v in zip(*pts))
                    color = ctx.colors.get(lab, "0.4")
                    yerr = np.vstack([np.minimum(e, 0.9 * y), e]) if np.any(e > 0) else None
                    ax.errorbar(x, y, yerr=yerr, color=color, marker="o", ms=4, capsize=2.5, lw=1.3)
                    handles.setdefault(lab, Line2D([], [], color=color, marker="o", ms=4, label=label(lab)))
                if metric == "cost" and axis in _CASE_AXES:
                    _references(ax, axis, per_ctrl, refs, place)
                elif metric == gap_key:
                    ax.axhline(1.0, color=OPTIMAL_COLOR, ls="--", lw=0.8)
                if logx:
                    ax.set_xscale("log")
                _y_scale(ax)
                _ticks(ax, ticks)
                ax.set_xlabel(name if ax is axes[1, j] else "")
            axes[0, j].set_ylabel(gap_label if j == 0 else "")
            axes[1, j].set_ylabel(r"cost $J$ [s]" if j == 0 else "")
            group_txt = "\n".join(textwrap.wrap(", ".join(
                f"{AXIS_LABELS.get(others[i], ('', others[i], ''))[1]} = {_fmt(others[i], g[i])}" for i in varying),
                width=max(24, 96 // ncols)))
            metric = "optimality gap" if ranked else "cost ratio"
            axes[0, j].set_title(mpl_text(f"{group_txt}\n{metric}" if group_txt else metric), fontsize=7.5)
            axes[1, j].set_title("cost", fontsize=8.5)
        legend = list(handles.values())
        legend.append(Line2D([], [], color=OPTIMAL_COLOR, ls="--", lw=0.8,
                             label="matched bound (gap 1)" if ranked else "J* (ratio 1)"))
        if axis in _CASE_AXES:
            legend += [Line2D([], [], color=OPTIMAL_COLOR, ls="--", lw=1.0, marker="s", ms=3,
                              label="$J^*$ of the paper"),
                       Line2D([], [], color=NONE_COLOR, ls=":", lw=1.1, marker="s", ms=3, label="$J_0$ uncontrolled")]
        legend_right(axes[0, ncols - 1], legend, ncol=1 if len(legend) <= 16 else 2)
        what = ("the optimality gap J / J_bound (J_bound: the optimum with the run's own sample rate, actuator "
                "bound and terminal state; 1 is the best any controller on that hardware can do)" if ranked else
                "the cost ratio J / J* (these results predate the matched bounds)")
        caption = (f"Top: {what}; bottom: the cost J, both against the {axis.replace('_', ' ')}, one line per "
                   "controller setting, mean over seeds with error bars of one standard deviation. Columns: groups "
                   "of runs equal in every other axis" + (f" (all: {fixed_txt})" if fixed_txt else "") + ".")
        if axis in _CASE_AXES:
            caption += " Bottom, also: J* of the paper's problem (dashed) and J0 of the uncontrolled wing (dotted)."
        if axis in ("sample_rate", "u_max"):
            caption += (" Continuous sampling and the unbounded actuator are drawn one step right of the largest "
                        "value.")
        k = key if len(pages) == 1 else f"{key}-{n + 1}"
        t = title if len(pages) == 1 else f"{title} ({n + 1} of {len(pages)})"
        blocks.append(FigureBlock(k, t, caption, fig, height, notes if n == 0 else []))
    return blocks


def _positions(axis: str, values: list[Any]) -> tuple[Callable[[Any], float], list[tuple[float, str]], bool]:
    """Where each axis value sits: ``(place, ticks, log)``; None one step right of the largest number."""
    nums = [v for v in values if v is not None]
    logx = bool(nums) and min(nums) > 0 and max(nums) / min(nums) >= 10
    if not nums:
        top = 1.0
    elif logx:
        top = max(nums) * (max(nums) / min(nums)) ** (1 / max(len(nums) - 1, 1))
    else:
        top = max(nums) + ((max(nums) - min(nums)) / max(len(nums) - 1, 1) or 1.0)

    def place(v: Any) -> float:
        return top if v is None else float(v)

    ticks = [(place(v), f"{v:g}" if v is not None else AXIS_LABELS[axis][2] or "—") for v in values]
    return place, ticks, logx


def _y_scale(ax) -> None:
    """Log scale when the drawn values span a decade or more (costs), else linear (gaps of 1 to 3)."""
    ys = [y for line in ax.get_lines() for y in np.asarray(line.get_ydata(), float) if np.isfinite(y) and y > 0]
    if ys and max(ys) / min(ys) >= 10:
        ax.set_yscale("log")
        log_axis(ax.yaxis)


def _ticks(ax, ticks: list[tuple[float, str]]) -> None:
    """Ticks at the axis values (when there are at most eight), labelled with them."""
    from matplotlib.ticker import FixedFormatter, FixedLocator, NullLocator

    if len(ticks) > 8:
        return
    ax.xaxis.set_major_locator(FixedLocator([p for p, _ in ticks]))
    ax.xaxis.set_major_formatter(FixedFormatter([t for _, t in ticks]))
    ax.xaxis.set_minor_locator(NullLocator())


def _references(ax, axis: str, per_ctrl: dict[str, list[dict]], refs: dict[str, dict[str, dict]], place) -> None:
    """J* of the paper and J0 along a case axis, from the cases of the group's runs."""
    cases = {r["case"]: r for rs in per_ctrl.values() for r in rs}
    for ref, style in (("optimal", dict(color=OPTIMAL_COLOR, ls="--", lw=1.0)),
                       ("none", dict(color=NONE_COLOR, ls=":", lw=1.1))):
        pts = sorted((place(_value(r, axis)), refs[c][ref]["cost"]) for c, r in cases.items()
                     if ref in refs.get(c, {}) and math.isfinite(refs[c][ref].get("cost", math.nan)))
        if pts:
            x, y = zip(*pts)
            ax.plot(x, y, marker="s", ms=3, **style)
