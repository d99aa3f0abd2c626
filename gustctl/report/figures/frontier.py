"""Frontier figure: the cost of landing near theta_ref, and where each controller sits.

For each case and hardware the study stores the frontier of the tolerance family
(``docs/problem.md``, "The family of problems a bound needs"): the optimum ``J*(eps)``
with ``|theta(tf) - theta_ref| <= eps_theta``, eps log-spaced from 0 (the fixed end;
for continuous, unbounded hardware the paper's J*) to the free end's error. Drawn as
J against the terminal error reached, log-log, with every controller's runs as
points: a point on the curve is as good as any controller that lands there. The
requirement's terminal tolerance is drawn as the edge of a shaded band, the runs that miss the
requirement (beyond it, or missing its rate or envelope) with the report's miss marker
(:data:`~.layout.MISS_MARKER`), and the requirement optimum, the yardstick every row of the case and
hardware divides by, as a diamond.
"""

from __future__ import annotations

import math
from typing import Any

import numpy as np

from ...study.spec import truth_text
from ..results import REFERENCES
from .context import FigureContext
from .layout import (MAX_PANELS, MISS_CAPTION, NONE_COLOR, OPTIMAL_COLOR, FigureBlock, axes_grid, empty, grid_shape,
                     label, legend_right, log_axis, miss_handle, misses, mpl_text, new_figure, paged, plot_misses)

__all__ = ["frontier", "FRONTIER_COLOR"]

FRONTIER_COLOR = "0.25"
_X_LABEL = r"terminal pitch error $|\theta(t_f)-\theta_\mathrm{ref}|$ [rad]"
_Y_LABEL = r"cost $J$ [s]"


def _positive(values) -> list[float]:
    return [float(v) for v in values if v is not None and math.isfinite(float(v)) and float(v) > 0]


def frontier(ctx: FigureContext) -> list[FigureBlock]:
    """One log-log panel per stored frontier (case and hardware), 12 panels a page."""
    title = "Trade-off: cost against terminal pitch error, and the optimal frontier"
    stored = ctx.frontiers
    if not stored:
        return [empty("frontier", title, "these results store no frontiers (a study run before the tolerance "
                                         "family was computed; run it again)")]
    case_of = {c.case: c for c in ctx.cases}
    refs: dict[str, dict[str, dict]] = {}
    runs: dict[tuple[str, str], list[dict]] = {}
    yardsticks: dict[tuple[str, str], dict] = {}
    for row in ctx.results.rows:
        if row["controller"] == "optimal" and row.get("requirement_bound") is not None:
            yardsticks[(row["case"], row["hardware_key"])] = row
        elif row["controller"] in REFERENCES:
            refs.setdefault(row["case"], {})[row["controller"]] = row
        else:
            runs.setdefault((row["case"], row["hardware_key"]), []).append(row)
    order = {c.case: i for i, c in enumerate(ctx.cases)}
    panels = sorted((f for f in stored if f.get("case") in case_of), key=lambda f: order[f["case"]])
    notes: list[str] = []
    unknown = sorted({str(f.get("case")) for f in stored if f.get("case") not in case_of})
    if unknown:
        notes.append(f"frontiers of cases without scored rows not drawn: {', '.join(unknown)}")
    if not panels:
        return [empty("frontier", title, "no stored frontier belongs to a scored case")]
    drawn = {(f["case"], f["hardware_key"]) for f in panels}
    orphans = sorted(f"{k[0]} ({rs[0]['hardware']})" for k, rs in runs.items() if k not in drawn)
    if orphans:
        notes.append("runs on hardware without a stored frontier are not drawn: " + "; ".join(orphans))
    from matplotlib.lines import Line2D

    chunks = [panels[i:i + MAX_PANELS] for i in range(0, len(panels), MAX_PANELS)]
    blocks = []
    for n, chunk in enumerate(chunks):
        nrows, ncols = grid_shape(len(chunk), max_cols=3)
        height = min(3.0 * nrows + 0.3, 6.4)
        fig, gs = new_figure(height, nrows, ncols, legend=2.1, hspace=0.9,
                             title_lines=2 if any(case_of[f["case"]].truth for f in chunk) else 1)
        axes = axes_grid(fig, gs, nrows, ncols).ravel()
        handles: dict[str, Any] = {}
        floor_used = missed = False
        for k, (ax, f) in enumerate(zip(axes, chunk)):
            c = case_of[f["case"]]
            hw = str(f.get("hardware", ""))
            rows = runs.get((f["case"], f["hardware_key"]), [])
            on_floor, panel_missed = _panel(ctx, ax, f, rows, refs.get(f["case"], {}), handles,
                                            yardsticks.get((f["case"], f["hardware_key"])))
            floor_used, missed = floor_used or on_floor, missed or panel_missed
            row_i, col = divmod(k, ncols)
            ax.set_xlabel(_X_LABEL if row_i == nrows - 1 or k + ncols >= len(chunk) else "")
            ax.set_ylabel(_Y_LABEL if col == 0 else "")
            ax.set_title(mpl_text(f"GR {c.gust_ratio:g}, W = {c.gust_width:g}c, x_C = {c.pitch_axis:g}c"
                                  + (f", {c.gust}" if c.gust != ctx.gust else "")
                                  + (f"\n{truth_text(c.truth)}" if c.truth else "")), fontsize=8.5)
            if hw:                          # the hardware in the empty lower-left corner (the curve falls)
                ax.text(0.03, 0.05, label(hw, 44), transform=ax.transAxes, fontsize=7.5, color="0.2",
                        bbox=dict(boxstyle="round,pad=0.25", fc="white", ec="0.75", lw=0.5), zorder=6)
        for ax in axes[len(chunk):]:
            ax.set_visible(False)
        from matplotlib.patches import Patch

        legend = [Line2D([], [], color=FRONTIER_COLOR, lw=1.6, label="optimal frontier $J^*(\\varepsilon)$"),
                  Line2D([], [], color=FRONTIER_COLOR, ls="none", marker="*", ms=9,
                         label="$\\varepsilon = 0$: fixed end"),
                  Line2D([], [], color=OPTIMAL_COLOR, ls="none", marker="D", ms=6, mfc="white",
                         label="requirement optimum $J_\\mathrm{req}$"),
                  Patch(fc=_MISS_COLOR, ec="none", label="beyond the requirement's\ntolerance (+ resolution)"),
                  Line2D([], [], color=OPTIMAL_COLOR, ls="--", lw=0.9, label="$J^*$ of the paper"),
                  Line2D([], [], color=NONE_COLOR, ls=":", lw=1.1, label="$J_0$ uncontrolled"),
                  Line2D([], [], color="0.5", ls="-.", lw=0.9, label="free-end error")]
        if missed:
            legend.append(miss_handle("a run that misses\nthe requirement"))
        legend += list(handles.values())
        legend_right(axes[ncols - 1], legend, ncol=1 if len(legend) <= 16 else 2)
        caption = ("For each case and hardware, the optimal frontier J*(ε): the least cost of any control through "
                   "that actuator (sample rate, bound, rate limit, lag) that ends with |θ(tf) − θ_ref| ≤ ε, ε log-spaced from 0 "
                   "(star: the fixed end) to the error of the free end (dash-dotted). Shaded: terminal errors beyond "
                   "the requirement's tolerance plus its resolution (what a run must be within to meet it); the diamond is the requirement optimum J_req, the yardstick of every "
                   "controller of the panel (it meets the whole requirement, θ̇(tf) and any envelope included, so it "
                   "can lie above the frontier). Points: each controller's runs at the terminal error they reached "
                   "and their cost J, the mean over seeds with error bars of one standard deviation for noisy rows. "
                   + (MISS_CAPTION + " " if missed else "")
                   + "Dashed: J* of the paper's problem; dotted: J0 of the uncontrolled wing. Log-log axes.")
        if floor_used:
            caption += (" Errors below the axis (zero to round-off, as at ε = 0) are drawn on its left edge, "
                        "with open markers for runs that meet the requirement.")
        key, t = paged("frontier", title, n, len(chunks))
        blocks.append(FigureBlock(key, t, caption, fig, height, notes if n == 0 else []))
    return blocks


def _panel(ctx: FigureContext, ax, f: dict, rows: list[dict], refs: dict[str, dict],
           handles: dict[str, Any], yardstick: dict | None = None) -> tuple[bool, bool]:
    """One case and hardware; returns whether some value sits on the axis floor, and whether some run
    drawn misses the requirement."""
    from matplotlib.lines import Line2D

    cost = np.asarray(f.get("cost", []), float)
    err = np.abs(np.asarray(f.get("theta_error", []), float))
    eps = np.asarray(f.get("eps_theta", []), float)
    if cost.shape != err.shape:                 # a malformed entry loses its curve, not the figure
        cost = err = np.array([])
    free = f.get("free_theta_error")
    pts = [(abs(float(r.get("terminal_theta_error", math.nan))), float(r.get("terminal_theta_error_std") or 0.0),
            float(r.get("cost", math.nan)), float(r.get("cost_std") or 0.0), r) for r in rows]
    pts = [p for p in pts if math.isfinite(p[0]) and math.isfinite(p[2]) and p[2] > 0]
    xs = _positive(list(err) + [p[0] for p in pts] + [free])
    floor = (min(xs) / 4.0) if xs else 1e-8
    floor_used = missed = False
    ok = np.isfinite(cost) & np.isfinite(err) & (cost > 0)
    if ok.any():
        order = np.argsort(err[ok], kind="stable")
        x, y = np.maximum(err[ok][order], floor), cost[ok][order]
        floor_used |= bool(np.any(err[ok] < floor))
        ax.plot(x, y, color=FRONTIER_COLOR, lw=1.6, zorder=2)
        ax.plot(x, y, color=FRONTIER_COLOR, ls="none", marker=".", ms=3, zorder=2)
        zero = np.flatnonzero(ok & (eps == 0)) if eps.size == cost.size else np.array([], int)
        end = zero[0] if zero.size else int(np.flatnonzero(ok)[np.argmin(err[ok])])
        ax.plot(max(err[end], floor), cost[end], color=FRONTIER_COLOR, marker="*", ms=10, ls="none", zorder=4)
    paper = _paper_cost(refs, rows, yardstick)
    if paper is not None and math.isfinite(paper) and paper > 0:
        ax.axhline(paper, color=OPTIMAL_COLOR, ls="--", lw=0.9, zorder=1)
    tol = _terminal_tol(yardstick if yardstick is not None else (rows[0] if rows else {}))
    if tol is not None:
        ax.axvspan(max(tol, floor), 1e3, color=_MISS_COLOR, lw=0, zorder=0)
        ax.axvline(max(tol, floor), color="#b4482f", lw=0.9, zorder=1)
    if yardstick is not None and _positive([yardstick.get("cost")]):
        xr = abs(float(yardstick.get("terminal_theta_error") or 0.0))
        floor_used |= xr < floor
        ax.plot(max(xr, floor), float(yardstick["cost"]), color=OPTIMAL_COLOR, marker="D", ms=6, mfc="white",
                ls="none", zorder=6)
    j0 = refs.get("none", {}).get("cost")
    if j0 is not None and math.isfinite(j0) and j0 > 0:
        ax.axhline(j0, color=NONE_COLOR, ls=":", lw=1.1, zorder=1)
    if free is not None and math.isfinite(float(free)) and float(free) > 0:
        ax.axvline(float(free), color="0.5", ls="-.", lw=0.9, zorder=1)
    for x, xe, y, ye, r in pts:
        lab = r["controller"]
        color = ctx.colors.get(lab, "0.4")
        on_floor = x < floor
        floor_used |= on_floor
        xp = max(x, floor)
        # Error bars on log axes: the lower arm stops short of zero.
        xerr = [[min(xe, 0.9 * xp)], [xe]] if xe > 0 and not on_floor else None
        yerr = [[min(ye, 0.9 * y)], [ye]] if ye > 0 else None
        miss = misses(r)
        missed |= miss
        # A miss keeps its error bars; its point is the miss marker (drawn alone, on top).
        ax.errorbar([xp], [y], xerr=xerr, yerr=yerr, color=color, marker="none" if miss else "o", ms=5,
                    capsize=2.5, lw=0.9, mfc="white" if on_floor else color, mec=color, ls="none", zorder=5)
        plot_misses(ax, [xp], [y], [miss], color)
        handles.setdefault(lab, Line2D([], [], color=color, marker="o", ms=5, ls="none", label=label(lab)))
    ax.set_xscale("log")
    ax.set_yscale("log")
    log_axis(ax.xaxis)
    log_axis(ax.yaxis)
    lo = floor / 1.6
    hi = max(xs) * 3.0 if xs else None
    ax.set_xlim(left=lo, right=hi)
    return floor_used, missed


_MISS_COLOR = "#f6ddd6"


def _terminal_tol(row: dict) -> float | None:
    """The ``|theta(tf) - theta_ref|`` a row's requirement is judged at [rad]: its tolerance plus the
    resolution (None: free end or unknown)."""
    from ...requirement import Requirement

    settings = row.get("requirement_settings") or {}
    tol = settings.get("terminal_tol")
    if not (isinstance(tol, (list, tuple)) and tol and tol[0] is not None and float(tol[0]) > 0):
        return None
    try:
        return float(Requirement.from_mapping(settings).judged_limits()["terminal_theta"])
    except ValueError:                            # settings this gustctl cannot read: the bare tolerance
        return float(tol[0])


def _paper_cost(refs: dict[str, dict], rows: list[dict], yardstick: dict | None) -> float | None:
    """``J*`` of the paper's problem: the case's paper optimum row, else any row's ``J / cost_ratio_paper``."""
    paper = refs.get("optimal", {}).get("cost")
    if paper is not None:
        return paper
    for r in [*([yardstick] if yardstick else []), *rows]:
        j, ratio = r.get("cost"), r.get("cost_ratio_paper")
        if j is not None and ratio and math.isfinite(float(ratio)) and float(ratio) > 0:
            return float(j) / float(ratio)
    return None
