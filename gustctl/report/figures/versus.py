"""``versus:AXIS`` figures: the gap to the requirement optimum and the cost against one case, hardware, truth or
controller-setting axis.

A study asks for ``versus:gust_ratio`` (or any of :data:`VERSUS_AXES`), ``versus:truth_tau1``
(any ``truth_NAME`` column: the model parameter of the wing that flew), or
``versus:gain`` (a controller setting a ``[[controllers]]`` entry sweeps). Runs are grouped by
every other axis (the truth columns among them): one column of panels per group (gap above,
cost below), mean over seeds with error bars of one standard deviation. Along a case or truth
axis there is one line per controller label; along a setting, one line per controller group
that sweeps it (x the swept value), and the controllers that do not sweep it are drawn as
horizontal reference lines in the same panels (same hardware, case and truth), with open markers. A
run that misses its requirement is drawn with the report's miss marker (:data:`~.layout.MISS_MARKER`,
on top of its line, in place of its own marker): its gap can fall below 1, bought by the miss. Axis
values that are not numbers (continuous sampling, an unbounded actuator) sit one step right of the largest
number, labelled so. Along a truth axis the design model's value is marked (dotted vertical),
``J*`` is the design model's optimum and ``J0`` the uncontrolled truth.
"""

from __future__ import annotations

import math
import textwrap
from typing import Any, Callable

import numpy as np

from ...hardware import FIELD_NAMES
from ...hardware import FIELDS as HARDWARE_FIELDS
from ...hardware import field as hardware_field
from ...study.spec import TRUTH_PARAMETERS, TRUTH_PREFIX, VERSUS_AXES
from ..results import REFERENCES
from ..tables import setting
from .context import FigureContext
from .layout import (MISS_CAPTION, NONE_COLOR, OPTIMAL_COLOR, FigureBlock, axes_grid, empty, label, legend_right,
                     log_axis, miss_handle, misses, mpl_text, new_figure, paged, scored_line)


__all__ = ["versus", "versus_setting", "versus_builder", "VERSUS_AXES", "AXIS_LABELS", "TRUTH_LABELS", "MAX_GROUPS",
           "axis_labels", "is_truth_axis"]

#: Axis -> (axis label with unit, short name for group titles, text for a non-numeric value).
AXIS_LABELS: dict[str, tuple[str, str, str]] = {
    "gust_ratio": ("gust ratio GR [-]", "GR", ""),
    "gust_width": ("gust width $W/c$ [chords]", "W/c", ""),
    "pitch_axis": (r"pitch axis $x_C/c$ [chords from the leading edge]", "x_C/c", ""),
    # every hardware field (gustctl.hardware.FIELDS): its heading, its name, how its absence reads
    **{f.name: (f.heading, f.name, f.absent) for f in HARDWARE_FIELDS},
}
#: Truth parameter -> (symbol, unit) for axis labels (``truth_tau1``).
TRUTH_LABELS: dict[str, tuple[str, str]] = {
    "tau1": (r"$\tau_1$", "s"), "tau2": (r"$\tau_2$", "s"), "a1": ("$a_1$", "1/rad"), "a2": ("$a_2$", "1/rad"),
    "alpha0": (r"$\alpha_0$", "rad"), "sigma": (r"$\sigma$", "rad"), "q_ref": (r"$q_\mathrm{ref}$", "-"),
    "chord": ("chord $c$", "m"), "speed": ("speed $U$", "m/s"), "pitch_axis": ("pitch axis $x_C/c$", "chords"),
}
#: Axes of the case (the references vary along these too).
_CASE_AXES = ("gust_ratio", "gust_width", "pitch_axis")
#: What else tells two runs apart: grouping keys besides the plotted axis.
_GROUP_AXES = VERSUS_AXES + tuple(a for a in ("noise_theta", "noise_theta_dot", "gust") if a not in VERSUS_AXES)
#: Groups (columns of panels) per page, and pages per figure.
MAX_GROUPS, MAX_PAGES = 4, 2


def is_truth_axis(axis: str) -> bool:
    """Whether ``axis`` is a truth column ``truth_NAME`` (NAME in :data:`TRUTH_PARAMETERS`)."""
    return axis.startswith(TRUTH_PREFIX) and axis[len(TRUTH_PREFIX):] in TRUTH_PARAMETERS


def axis_labels(axis: str) -> tuple[str, str, str]:
    """``(axis label with unit, short name for group titles, text for a non-numeric value)``."""
    if axis in AXIS_LABELS:
        return AXIS_LABELS[axis]
    if is_truth_axis(axis):
        name = axis[len(TRUTH_PREFIX):]
        sym, unit = TRUTH_LABELS.get(name, (name, "SI"))
        return (f"truth {sym} [{unit}]", f"truth {name}", "")
    return (axis, axis, "")


def _truth_axes(rows: list[dict[str, Any]]) -> tuple[str, ...]:
    """The truth columns the rows carry, in :data:`TRUTH_PARAMETERS` order."""
    present = {k for r in rows for k in r if is_truth_axis(k)}
    return tuple(TRUTH_PREFIX + n for n in TRUTH_PARAMETERS if TRUTH_PREFIX + n in present)


def _value(row: dict[str, Any], axis: str) -> Any:
    """The row's value on ``axis``: a float, or None for continuous sampling / an unbounded actuator."""
    if axis in _CASE_AXES:
        return float(row[axis])
    if is_truth_axis(axis):
        v = row.get(axis)
        return None if v is None else float(v)
    if axis == "gust":
        return str(row.get("gust", ""))
    v = setting(row, axis)
    if axis == "delay_samples":
        return float(v or 0)
    return None if v is None else float(v)


def _fmt(axis: str, v: Any) -> str:
    if v is None:
        return hardware_field(axis).absent if axis in FIELD_NAMES else "—"
    return v if isinstance(v, str) else f"{v:g}"


def versus_builder(axis: str) -> Callable[[FigureContext], list[FigureBlock]]:
    """The builder of ``versus:AXIS``: an axis of :data:`VERSUS_AXES`, ``truth_NAME``, or a
    setting of a registered controller (the figure says so if no controller of the study sweeps it).

    Raises
    ------
    ValueError
        For ``truth_NAME`` with NAME not in :data:`TRUTH_PARAMETERS`, or any other axis.
    """
    if axis.startswith(TRUTH_PREFIX) and not is_truth_axis(axis):
        raise ValueError(f"unknown truth axis {axis!r} for a versus figure (valid: "
                         f"{', '.join(TRUTH_PREFIX + n for n in TRUTH_PARAMETERS)})")
    if axis not in VERSUS_AXES and not is_truth_axis(axis):
        settings = _controller_settings()
        if axis not in settings:
            raise ValueError(f"unknown axis {axis!r} for a versus figure (valid: {', '.join(VERSUS_AXES)}, "
                             f"truth_NAME or a controller setting: {', '.join(settings)})")

    def build(ctx: FigureContext) -> list[FigureBlock]:
        if axis in VERSUS_AXES or is_truth_axis(axis):
            return versus(ctx, axis)
        return versus_setting(ctx, axis)

    build.__name__ = f"versus_{axis}"
    return build


def versus(ctx: FigureContext, axis: str) -> list[FigureBlock]:
    """Optimality gap and cost against ``axis``, one column per group of the other axes."""
    name = axis_labels(axis)[0]
    truth_axis = is_truth_axis(axis)
    with_refs = axis in _CASE_AXES or truth_axis         # J* and J0 vary along it (J0: the truth's)
    title = f"Scores versus {axis.replace('_', ' ')}"
    key = f"versus-{axis}"
    groups: dict[tuple, dict[str, list[dict]]] = {}
    refs: dict[str, dict[str, dict]] = {}
    others = [a for a in _GROUP_AXES + _truth_axes(ctx.results.rows) if a != axis]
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
    fixed_txt = ", ".join(f"{axis_labels(others[j])[1]} = {_fmt(others[j], sample[j])}" for j in fixed)
    notes: list[str] = []
    keys = list(groups)
    pages = _pages(keys, notes)
    design = _design_value(ctx, axis) if truth_axis else None
    gap_key = "gap"
    gap_label = r"gap $J/J_\mathrm{req}$ [-]"
    blocks = []
    from matplotlib.lines import Line2D

    for n, page in enumerate(pages):
        ncols, height = len(page), 5.6
        fig, axes, titles = _page_figure(page, others, varying, height, legend=2.0)
        handles: dict[str, Any] = {}
        missed = False
        for j, g in enumerate(page):
            per_ctrl = groups[g]
            all_x = sorted({_value(r, axis) for rs in per_ctrl.values() for r in rs},
                           key=lambda v: (v is None, v or 0.0))
            place, ticks, logx = _positions(axis, all_x)
            for ax, metric in ((axes[0, j], gap_key), (axes[1, j], "cost")):
                for lab, rs in per_ctrl.items():
                    pts = sorted(((place(_value(r, axis)), r.get(metric, math.nan), r.get(metric + "_std") or 0.0,
                                   misses(r)) for r in rs), key=lambda p: p[0])
                    pts = [p for p in pts if math.isfinite(p[1]) and p[1] > 0]
                    if not pts:
                        continue
                    x, y, e = (np.array(v, float) for v in list(zip(*pts))[:3])
                    st = ctx.style(lab)
                    yerr = np.vstack([np.minimum(e, 0.9 * y), e]) if np.any(e > 0) else None
                    missed |= scored_line(ax, x, y, [p[3] for p in pts], st.points(), yerr=yerr, capsize=2.5,
                                          lw=1.3) is not None
                    handles.setdefault(lab, st.handle(label(lab, 34), points=True))
                if metric == "cost" and with_refs:
                    _references(ax, axis, per_ctrl, refs, place)
                elif metric == gap_key:
                    ax.axhline(1.0, color=OPTIMAL_COLOR, ls="--", lw=0.8)
                if design is not None:
                    ax.axvline(design, color="0.55", ls=":", lw=0.9, zorder=0)
                if logx:
                    ax.set_xscale("log")
                _y_scale(ax)
                _ticks(ax, ticks)
                ax.set_xlabel(_wrap_label(name, ncols) if ax is axes[1, j] else "")
            axes[0, j].set_ylabel(gap_label if j == 0 else "")
            axes[1, j].set_ylabel(r"cost $J$ [s]" if j == 0 else "")
            if titles[j]:
                axes[0, j].set_title(mpl_text(titles[j]), fontsize=8.5)
            axes[1, j].set_title("cost", fontsize=8.5)
        legend = list(handles.values())
        legend.append(Line2D([], [], color=OPTIMAL_COLOR, ls="--", lw=0.8,
                             label="requirement optimum (gap 1)"))
        if missed:
            legend.append(miss_handle())
        if with_refs:
            legend += [Line2D([], [], color=OPTIMAL_COLOR, ls="--", lw=1.0, marker="s", ms=3,
                              label="$J^*$ of the paper" + (" (design)" if truth_axis else "")),
                       Line2D([], [], color=NONE_COLOR, ls=":", lw=1.1, marker="s", ms=3,
                              label="$J_0$ uncontrolled" + (" (truth)" if truth_axis else ""))]
        if design is not None:
            legend.append(Line2D([], [], color="0.55", ls=":", lw=0.9, label="design model's value"))
        legend_right(axes[0, ncols - 1], legend, ncol=1 if len(legend) <= 16 else 2)
        what = ("the gap J / J_req (J_req: the optimum through the run's actuator subject to the requirement, one "
                "per case and hardware; 1 is the best any controller that meets the requirement can do)")
        caption = (f"Top: {what}; bottom: the cost J, both against the {axis.replace('_', ' ')}, one line per "
                   "controller setting, mean over seeds with error bars of one standard deviation. Columns: groups "
                   "of runs equal in every other axis" + (f" (all: {fixed_txt})" if fixed_txt else "") + "."
                   + (" " + MISS_CAPTION if missed else "") + _noise_note(others, varying))
        if axis in _CASE_AXES:
            caption += " Bottom, also: J* of the paper's problem (dashed) and J0 of the uncontrolled wing (dotted)."
        if truth_axis:
            caption += (" Every controller is designed on the design model (its value dotted) and flies the truth; "
                        "the requirement optimum is the optimum on the truth, so the gap stays >= 1 for runs that "
                        "meet the requirement. Bottom, also: J* of "
                        "the design model's optimum (dashed) and J0 of the uncontrolled truth (dotted).")
        if axis in FIELD_NAMES and any(_value(r, axis) is None for g in page for rs in groups[g].values()
                                       for r in rs):
            side = "left of the smallest" if hardware_field(axis).absent_side == "left" else "right of the largest"
            caption += f" {axis} {hardware_field(axis).absent} (the effect absent) is drawn one step {side} value."
        k, t = paged(key, title, n, len(pages))
        blocks.append(FigureBlock(k, t, caption, fig, height, notes if n == 0 else []))
    return blocks


def _wrap_label(text: str, ncols: int) -> str:
    """An axis label broken at spaces to fit one of ``ncols`` columns of panels (mathtext has none inside)."""
    return "\n".join(textwrap.wrap(text, width=max(18, 84 // ncols), break_long_words=False))


def _design_value(ctx: FigureContext, axis: str) -> float | None:
    """The design model's value of a truth parameter (the study's model), or None if it varies
    with the case (the pitch axis) or is not recorded."""
    name = axis[len(TRUTH_PREFIX):]
    v = (ctx.results.run.get("params") or {}).get(name)
    if name == "pitch_axis" or isinstance(v, bool) or not isinstance(v, (int, float)):
        return None
    return float(v)


def _positions(axis: str, values: list[Any]) -> tuple[Callable[[Any], float], list[tuple[float, str]], bool]:
    """Where each axis value sits: ``(place, ticks, log)``; None (the effect absent) one step right of
    the largest number, or left of the smallest for a field whose absence is its zero (a lag)."""
    nums = [v for v in values if v is not None]
    logx = bool(nums) and min(nums) > 0 and max(nums) / min(nums) >= 10
    left = axis in FIELD_NAMES and hardware_field(axis).absent_side == "left"
    if not nums:
        top = 1.0
    elif logx:
        ratio = (max(nums) / min(nums)) ** (1 / max(len(nums) - 1, 1))
        top = min(nums) / ratio if left else max(nums) * ratio
    else:
        step = (max(nums) - min(nums)) / max(len(nums) - 1, 1) or 1.0
        top = min(nums) - step if left else max(nums) + step

    def place(v: Any) -> float:
        return top if v is None else float(v)

    ticks = [(place(v), f"{v:g}" if v is not None else axis_labels(axis)[2] or "—") for v in values]
    return place, ticks, logx


def _pages(keys: list, notes: list[str]) -> list[list]:
    """The groups in pages of :data:`MAX_GROUPS` columns, at most :data:`MAX_PAGES` (a note says how
    many more are left out)."""
    if len(keys) > MAX_GROUPS * MAX_PAGES:
        more = len(keys) - MAX_GROUPS * MAX_PAGES
        notes.append(f"{more} further group{'s' if more > 1 else ''} of runs not drawn (the scores are in the tables)")
        keys = keys[:MAX_GROUPS * MAX_PAGES]
    return [keys[i:i + MAX_GROUPS] for i in range(0, len(keys), MAX_GROUPS)]


def _page_figure(page: list, others: list[str], varying: list[int], height: float, *, legend: float):
    """A page of gap (top) and cost (bottom) panels, one column per group, room for its titles."""
    titles = [_group_title(others, varying, g, len(page)) for g in page]
    fig, gs = new_figure(height, 2, len(page), legend=legend, hspace=0.75, title_lines=_title_lines(titles))
    return fig, axes_grid(fig, gs, 2, len(page)), titles


#: The sensor-noise axes, named together in a column's title ("noise-free" or "noisy, σ C_L = 0.01").
_NOISE_AXES = ("noise_cl", "noise_theta", "noise_theta_dot")


def _group_title(others: list[str], varying: list[int], g: tuple, ncols: int) -> str:
    """The title naming what sets a column's runs apart (the axes that vary between columns), short
    enough for its column: the three sensor noises are said together, the hardware table has each."""
    parts = [f"{axis_labels(others[i])[1]} = {_fmt(others[i], g[i])}" for i in varying
             if others[i] not in _NOISE_AXES]
    noise = {others[i]: g[i] for i in varying if others[i] in _NOISE_AXES}
    if noise:
        first = next(((a, v) for a, v in noise.items() if v), None)
        parts.append("noise-free" if first is None else
                     f"noisy, {axis_labels(first[0])[1]} = {_fmt(first[0], first[1])}")
    return "\n".join(textwrap.wrap(", ".join(parts), width=max(26, 120 // ncols)))


def _noise_note(others: list[str], varying: list[int]) -> str:
    """The caption's sentence for columns titled by their noise (when the noises tell columns apart)."""
    if not any(others[i] in _NOISE_AXES for i in varying):
        return ""
    return (" A column titled noisy names its lift-sensor noise; its θ and θ̇ encoder noises are in the "
            "hardware table.")


def _title_lines(titles: list[str]) -> int:
    """Lines of the tallest top-row title."""
    return max((t.count("\n") + 1 for t in titles if t), default=1)


def _y_scale(ax) -> None:
    """Log scale when the drawn values span a decade or more (costs); from 3x to a decade also log,
    ticked at 1, 2, 5 x 10^n (a gap from 1 to 6: the small gaps would crowd on a linear axis);
    else linear (gaps of 1 to 3)."""
    from matplotlib.ticker import FuncFormatter, LogLocator, NullLocator

    ys = [y for line in ax.get_lines() for y in np.asarray(line.get_ydata(), float) if np.isfinite(y) and y > 0]
    span = max(ys) / min(ys) if ys else 1.0
    if span >= 10:
        ax.set_yscale("log")
        log_axis(ax.yaxis)
    elif span >= 3:
        ax.set_yscale("log")
        ax.yaxis.set_major_locator(LogLocator(subs=(1.0, 2.0, 5.0)))
        ax.yaxis.set_major_formatter(FuncFormatter(lambda v, _pos: f"{v:g}"))
        ax.yaxis.set_minor_locator(NullLocator())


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


def _controller_settings() -> list[str]:
    """The settings of every registered controller, sorted (the ``versus:SETTING`` axes)."""
    from ...controllers.registry import available_controllers

    names: set[str] = set()
    for cls in available_controllers().values():
        try:
            names.update(cls.setting_names())
        except TypeError:                       # a plugin whose __init__ hides its settings
            continue
    return sorted(names)


def _setting_label(ctx: FigureContext, setting: str) -> str:
    """``"gain [-]"``: the setting's name with the unit its controller documents."""
    from ...controllers.registry import available_controllers

    registry = available_controllers()
    for c in ctx.results.study.get("controllers", []):
        if setting in (c.get("sweep") or {}) and c.get("name") in registry:
            try:
                info = {s.name: s for s in registry[c["name"]].describe_settings()}
            except Exception:  # noqa: BLE001 - a plugin's docstring must not lose the figure
                break
            if setting in info:
                return f"{setting} [{info[setting].unit or '-'}]"
    return setting


def versus_setting(ctx: FigureContext, setting: str) -> list[FigureBlock]:
    """Optimality gap and cost against a swept controller setting (module notes).

    One line per controller group that sweeps ``setting`` (and per value of its other swept
    settings), x the swept value; controllers that do not sweep it are horizontal reference
    lines (dashed, their mean; shaded one standard deviation over seeds) in the same panels.
    """
    from matplotlib.lines import Line2D

    title = f"Scores versus the controller setting {setting}"
    key = f"versus-{setting}"
    entries = {str(c.get("label")): c for c in ctx.results.study.get("controllers", [])}
    rows = [r for r in ctx.results.rows if r["controller"] not in REFERENCES]
    others = [a for a in _GROUP_AXES + _truth_axes(ctx.results.rows) if a != setting]
    # panel -> {"lines": {line key: [(x, row)]}, "flat": {label: row}}
    panels: dict[tuple, dict[str, dict]] = {}
    for row in rows:
        entry = entries.get(row["controller"], {})
        sweep = entry.get("sweep") or {}
        p = panels.setdefault(tuple(_value(row, a) for a in others), {"lines": {}, "flat": {}})
        v = sweep.get(setting)
        if isinstance(v, (int, float)) and not isinstance(v, bool):
            rest = tuple(sorted((k, str(x)) for k, x in sweep.items() if k != setting))
            p["lines"].setdefault((str(entry.get("group") or row["controller"]), rest), []).append((float(v), row))
        else:
            p["flat"][row["controller"]] = row
    panels = {g: p for g, p in panels.items() if any(len({x for x, _ in pts}) > 1 for pts in p["lines"].values())}
    if not panels:
        return [empty(key, title, f"no controller of the study sweeps {setting!r} over more than one value "
                                  "(a list-valued setting of a [[controllers]] entry)")]
    varying = [j for j, a in enumerate(others) if len({g[j] for g in panels}) > 1]
    sample = next(iter(panels))
    fixed_txt = ", ".join(f"{axis_labels(others[j])[1]} = {_fmt(others[j], sample[j])}"
                          for j in range(len(others)) if j not in varying)
    keys = list(panels)
    notes: list[str] = []
    pages = _pages(keys, notes)
    gap_label = r"gap $J/J_\mathrm{req}$ [-]"
    xlabel = _setting_label(ctx, setting)
    blocks = []
    for n, page in enumerate(pages):
        ncols, height = len(page), 5.6
        fig, axes, titles = _page_figure(page, others, varying, height, legend=2.2)
        handles: dict[str, Any] = {}
        missed = False
        for j, g in enumerate(page):
            p = panels[g]
            all_x = sorted({x for pts in p["lines"].values() for x, _ in pts})
            place, ticks, logx = _positions(setting, all_x)
            # A sweep from 0 over a decade or more (a preview of 0 to 4 chords): logarithmic above
            # the smallest positive value, linear below, so that the small values do not crowd.
            positive = [x for x in all_x if x > 0]
            symlog = positive[0] if (not logx and 0.0 in all_x and len(positive) > 1
                                     and positive[-1] / positive[0] >= 8) else None
            for ax, metric in ((axes[0, j], "gap"), (axes[1, j], "cost")):
                for (group, rest), pts in p["lines"].items():
                    data = sorted(((x, r.get(metric, math.nan), r.get(metric + "_std") or 0.0, misses(r))
                                   for x, r in pts), key=lambda d: d[0])
                    data = [d for d in data if math.isfinite(d[1]) and d[1] > 0]
                    if not data:
                        continue
                    x, y, e = (np.array(v, float) for v in list(zip(*data))[:3])
                    st = ctx.group_styles.get(group) or ctx.style(pts[0][1]["controller"])
                    name = group + ("" if not rest else " " + " ".join(f"{k}={v}" for k, v in rest))
                    yerr = np.vstack([np.minimum(e, 0.9 * y), e]) if np.any(e > 0) else None
                    missed |= scored_line(ax, x, y, [d[3] for d in data], st.points(), yerr=yerr, capsize=2.5,
                                          lw=1.4) is not None
                    handles.setdefault(name, st.handle(label(f"{name}, {setting} swept", 40), points=True))
                # Fixed controllers: horizontal lines, each with its own dashes and open markers at
                # staggered swept values, so that two lines at the same height both show; a fixed
                # controller that misses carries the miss marker there instead.
                xs_line = np.array([place(x) for x in all_x], float)
                for k, (lab, r) in enumerate(p["flat"].items()):
                    y, e = r.get(metric, math.nan), r.get(metric + "_std") or 0.0
                    if not (math.isfinite(y) and y > 0):
                        continue
                    st = ctx.style(lab)
                    missed |= scored_line(ax, xs_line, np.full(xs_line.size, y), misses(r),
                                          st.points(ms=5, mfc="white", mew=1.1), at=slice(k % 2, None, 2),
                                          lw=1.2) is not None
                    if e > 0:
                        ax.axhspan(max(y - e, 0.1 * y), y + e, color=st.color, alpha=0.12, lw=0)
                    handles.setdefault("flat:" + lab, st.handle(label(f"{lab} (fixed)", 40), points=True,
                                                                mfc="white", mew=1.1, ms=5))
                if metric == "gap":
                    ax.axhline(1.0, color=OPTIMAL_COLOR, ls=":", lw=0.8)
                if logx:
                    ax.set_xscale("log")
                elif symlog:
                    ax.set_xscale("symlog", linthresh=symlog, linscale=0.6)
                    ax.set_xlim(-0.4 * symlog, all_x[-1] * 1.25)      # no empty negative half
                _y_scale(ax)
                _ticks(ax, ticks)
                ax.set_xlabel(_wrap_label(mpl_text(xlabel), ncols) if ax is axes[1, j] else "")
            axes[0, j].set_ylabel(gap_label if j == 0 else "")
            axes[1, j].set_ylabel(r"cost $J$ [s]" if j == 0 else "")
            if titles[j]:
                axes[0, j].set_title(mpl_text(titles[j]), fontsize=8.5)
            axes[1, j].set_title("cost", fontsize=8.5)
        legend = list(handles.values())
        legend.append(Line2D([], [], color=OPTIMAL_COLOR, ls=":", lw=0.8, label="requirement optimum (gap 1)"))
        if missed:
            legend.append(miss_handle())
        legend_right(axes[0, ncols - 1], legend, ncol=1 if len(legend) <= 16 else 2)
        caption = (f"Top: the gap J / J_req (J_req: the optimum through the run's actuator subject to the "
                   "requirement, one per case and hardware); bottom: the cost J, both against the controller setting "
                   f"{setting}: one line per controller that sweeps it (mean over seeds, error bars one standard "
                   "deviation), the controllers that do not as horizontal lines, each with its own dashes and open "
                   "markers (staggered, so that two at the same height both show; shaded: one standard "
                   "deviation). Columns: groups of runs equal in every case, truth and hardware axis"
                   + (f" (all: {fixed_txt})" if fixed_txt else "") + "."
                   + (" " + MISS_CAPTION + " A fixed controller that misses carries it in place of its open "
                      "markers." if missed else "") + _noise_note(others, varying))
        k, t = paged(key, title, n, len(pages))
        blocks.append(FigureBlock(k, t, caption, fig, height, notes if n == 0 else []))
    return blocks
