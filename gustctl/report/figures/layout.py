"""Page geometry, styling and the drawing helpers every figure family shares.

A figure is drawn on an A4-landscape :class:`matplotlib.figure.Figure` whose axes
fill a content rectangle below the page title (:func:`new_figure`), so the PDF
writer adds title, caption and page number around it and the HTML writer crops
the same drawing to :func:`content_bbox`.

Time axes follow the conventions of ``docs/problem.md`` ("Units and conventions"):
convective time ``t* = U t / c``, the gust region shaded from ``t* = 0`` to
``W/c``, the trailing-edge exit ``t* = 1 + W/c`` dashed (:func:`decorate`).
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from ...plotting import mark_gust

__all__ = ["FigureBlock", "PAGE_SIZE", "MARGIN_X", "TITLE_HEIGHT", "FOOT_HEIGHT", "STYLE", "T_LABEL",
           "NONE_COLOR", "OPTIMAL_COLOR", "PALETTE", "MAX_PANELS", "mpl_text", "label", "new_figure",
           "axes_grid", "grid_shape", "content_bbox", "log_axis", "value_ticks", "thin_ticks", "decorate",
           "gust_handles", "ref_line", "legend_right", "t_end", "clip_spikes", "empty"]

#: A4 landscape [in].
PAGE_SIZE = (11.69, 8.27)
#: Page margins and title band [in].
MARGIN_X, TITLE_HEIGHT, FOOT_HEIGHT = 0.45, 0.75, 1.05
#: Matplotlib settings for every report figure and page.
STYLE = {
    "font.size": 9, "axes.titlesize": 9.5, "axes.titlelocation": "left", "axes.labelsize": 9,
    "legend.fontsize": 8, "legend.frameon": False, "xtick.labelsize": 8, "ytick.labelsize": 8,
    "lines.linewidth": 1.4, "axes.grid": True, "grid.alpha": 0.3, "grid.linewidth": 0.6,
    "axes.spines.top": False, "axes.spines.right": False, "pdf.fonttype": 42, "figure.dpi": 120,
    "savefig.dpi": 120,
}

T_LABEL = r"convective time $t^* = Ut/c$ [chords]"
#: The uncontrolled wing blue and the optimum black, as in the paper.
NONE_COLOR, OPTIMAL_COLOR = "tab:blue", "black"
#: Qualitative colours for controllers that are not part of a sweep.
PALETTE = ("tab:orange", "tab:green", "tab:red", "tab:purple", "tab:brown", "tab:pink", "tab:olive",
           "tab:cyan", "tab:gray")
#: Panels per page in figures with one panel per case.
MAX_PANELS = 12


@dataclass
class FigureBlock:
    """One figure group: a PDF page and an HTML ``<figure>``.

    Attributes
    ----------
    key : str
        Figure kind (``open_loop``, ...), with a suffix when a kind has several blocks.
    title : str
        Heading (plain text).
    caption : str
        What is shown and how to read it (plain text).
    figure : matplotlib.figure.Figure or None
        None when there is nothing to draw; ``notes`` say why.
    content_height : float
        Height of the drawing [in] (the content rectangle of the page).
    notes : list of str
        Problems met while drawing (missing trajectories, omitted panels).
    """

    key: str
    title: str
    caption: str
    figure: Any = None
    content_height: float = 3.0
    notes: list[str] = field(default_factory=list)


def empty(key: str, title: str, why: str) -> FigureBlock:
    """A block with nothing drawn and the reason as its note."""
    return FigureBlock(key=key, title=title, caption="", figure=None, notes=[f"Nothing to draw: {why}."])


def mpl_text(s: Any) -> str:
    """A user string made safe for matplotlib: ``$`` would start mathtext."""
    return str(s).replace("\\", "\\\\").replace("$", r"\$")


def label(s: Any, n: int = 30) -> str:
    """A user string for a legend or axis: mathtext-safe, cut to ``n`` characters."""
    s = str(s)
    return mpl_text(s if len(s) <= n else s[: n - 1] + "…")


# ---- page geometry ---------------------------------------------------------------------------
def new_figure(height: float, nrows: int, ncols: int, *, legend: float = 1.75, wspace: float = 0.62,
               hspace: float = 0.68, height_ratios=None, title_lines: int = 1):
    """A page-sized figure and a GridSpec filling its content rectangle.

    Margins are fixed in inches (room for tick labels, axis labels, panel titles of
    ``title_lines`` lines above the top row, and a legend column on the right) instead of a
    layout engine, which would cost more than drawing the figure.
    """
    from matplotlib.figure import Figure

    w, h = PAGE_SIZE
    height = min(height, h - TITLE_HEIGHT - FOOT_HEIGHT)
    fig = Figure(figsize=PAGE_SIZE)
    left, right = MARGIN_X + 0.62, w - MARGIN_X - legend
    top, bottom = h - TITLE_HEIGHT - 0.26 - 0.13 * (max(1, title_lines) - 1), h - TITLE_HEIGHT - height + 0.45
    pw = (right - left - (ncols - 1) * wspace) / ncols
    ph = (top - bottom - (nrows - 1) * hspace) / nrows
    gs = fig.add_gridspec(nrows, ncols, left=left / w, right=right / w, top=top / h, bottom=bottom / h,
                          wspace=wspace / pw, hspace=hspace / ph, height_ratios=height_ratios)
    return fig, gs


def axes_grid(fig, gs, nrows: int, ncols: int, *, sharex_col: bool = False) -> np.ndarray:
    """``nrows x ncols`` axes on ``gs``; with ``sharex_col`` inner rows hide their x tick labels."""
    axes = np.empty((nrows, ncols), dtype=object)
    for i in range(nrows):
        for j in range(ncols):
            share = axes[0, j] if (sharex_col and i > 0) else None
            axes[i, j] = fig.add_subplot(gs[i, j], sharex=share)
            if sharex_col and i < nrows - 1:
                axes[i, j].tick_params(labelbottom=False)
    return axes


def grid_shape(n: int, max_cols: int = 4) -> tuple[int, int]:
    """Rows and columns for ``n`` panels, at most ``max_cols`` per row."""
    cols = min(n, max_cols)
    return -(-n // cols), cols


def content_bbox(height: float):
    """The drawing's bounding box on the page [in], for cropping the HTML image."""
    from matplotlib.transforms import Bbox

    w, h = PAGE_SIZE
    height = min(height, h - TITLE_HEIGHT - FOOT_HEIGHT)
    return Bbox([[MARGIN_X - 0.05, h - TITLE_HEIGHT - height - 0.02], [w - MARGIN_X + 0.05, h - TITLE_HEIGHT + 0.04]])


# ---- axes and ticks ----------------------------------------------------------------------------
_SUPERSCRIPT = str.maketrans("-0123456789", "⁻⁰¹²³⁴⁵⁶⁷⁸⁹")


def log_axis(axis) -> None:
    """Log scale with ``10ⁿ`` tick labels in plain text (mathtext labels are slow to lay out)."""
    from matplotlib.ticker import FuncFormatter, NullFormatter

    def fmt(v, _pos):
        if v <= 0:
            return ""
        e = math.log10(v)
        if abs(e - round(e)) > 1e-9:
            return ""
        e = int(round(e))
        return {0: "1", 1: "10"}.get(e, "10" + str(e).translate(_SUPERSCRIPT))

    axis.set_major_formatter(FuncFormatter(fmt))
    axis.set_minor_formatter(NullFormatter())


def value_ticks(axis, values: list[float]) -> None:
    """Ticks at exactly the given values, labelled ``%g`` (a few swept levels)."""
    from matplotlib.ticker import FixedLocator, FuncFormatter, NullLocator

    if len(values) > 8:
        return
    axis.set_major_locator(FixedLocator(values))
    axis.set_major_formatter(FuncFormatter(lambda v, _pos: f"{v:g}"))
    axis.set_minor_locator(NullLocator())


def thin_ticks(fig) -> None:
    """At most 5-6 major ticks per linear axis and a few minor ticks per decade on log axes.

    Each tick is several artists; with matplotlib's defaults the ticks cost more to
    draw than the data.
    """
    from matplotlib.ticker import AutoLocator, LogLocator, MaxNLocator

    for ax in fig.axes:
        for axis, n in ((ax.xaxis, 6), (ax.yaxis, 5)):
            if axis.get_scale() == "log":
                if isinstance(axis.get_minor_locator(), LogLocator):
                    axis.set_minor_locator(LogLocator(subs=(2.0, 5.0)))
            elif isinstance(axis.get_major_locator(), AutoLocator):      # not ticks a builder chose
                axis.set_major_locator(MaxNLocator(nbins=n, steps=[1, 2, 2.5, 5, 10]))


# ---- time axes -------------------------------------------------------------------------------
def decorate(ax, width: float, ylabel: str, *, xlabel: bool = True, t_end: float | None = None) -> None:
    """A ``t*`` axis: gust region and trailing-edge exit marked, labels, limits ``[0, t_end]``."""
    mark_gust(ax, width, label=False)
    if xlabel:
        ax.set_xlabel(T_LABEL)
    ax.set_ylabel(ylabel)
    if t_end is not None:
        ax.set_xlim(0.0, t_end)


def t_end(trajs) -> float | None:
    """The latest final ``t*`` of the trajectories that could be read (None if none)."""
    ends = [float(tr.t_star[-1]) for tr in trajs if tr is not None]
    return max(ends) if ends else None


def gust_handles():
    """Legend entries for the gust region and the trailing-edge exit."""
    from matplotlib.lines import Line2D
    from matplotlib.patches import Patch

    return [Patch(color="0.88", label="gust region (LE in gust)"),
            Line2D([], [], color="0.3", ls="--", lw=1.0, label="trailing-edge exit")]


def ref_line(ax, cl_ref: float, label: bool = False) -> None:
    """The dotted ``C_L,ref`` line (when the results know it)."""
    if math.isfinite(cl_ref):
        ax.axhline(cl_ref, color="0.35", lw=0.9, ls=":", label=r"$C_{L,\mathrm{ref}}$" if label else None)


def legend_right(ax, handles=None, title: str | None = None, ncol: int = 1) -> None:
    """A legend in the column right of ``ax``."""
    if handles is None:
        handles, _ = ax.get_legend_handles_labels()
    ax.legend(handles=handles, loc="upper left", bbox_to_anchor=(1.02, 1.0), borderaxespad=0.0,
              title=title, title_fontsize=8, ncol=ncol)


def clip_spikes(ax, series: list[tuple[str, np.ndarray, np.ndarray]], what: str, unit: str) -> str | None:
    """Zoom the y axis past isolated spikes (a few samples far outside the rest).

    ``series`` holds ``(label, t_star, y)``. Returns a note naming each clipped line,
    its extreme value and where it occurs, or None when nothing is clipped.
    """
    data = [y[np.isfinite(y)] for _, _, y in series if y.size]
    if not data:
        return None
    allv = np.concatenate(data)
    lo, hi = np.percentile(allv, [0.5, 99.5])
    span = max(hi - lo, 1e-12)
    if float(allv.max()) - float(allv.min()) <= 2.5 * span:
        return None
    pad = 0.12 * span
    ax.set_ylim(lo - pad, hi + pad)
    clipped = []
    for name, t, y in series:
        out = np.flatnonzero((y > hi + pad) | (y < lo - pad))
        if not out.size:
            continue
        k = out[np.argmax(np.abs(y[out]))]
        steps = np.diff(t)[np.minimum(out, t.size - 2)]
        clipped.append(f"{name}: {out.size} sample{'s' if out.size > 1 else ''} off the axis, up to "
                       f"{what} = {y[k]:.4g} {unit} at t* = {t[k]:.3g}, on grid steps as short as "
                       f"Δt* = {steps.min():.1g}")
    return ("the axis is zoomed past isolated spikes (" + "; ".join(clipped) + ")") if clipped else None
